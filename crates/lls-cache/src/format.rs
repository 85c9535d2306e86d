//! Byte-level constants and little helpers of the cache format.
//!
//! `cache-format.md` at the repository root is the contract; this module is
//! its transcription. Every offset here is relative to the start of the file
//! (or of a header / table entry) and every integer is little-endian.

use xxhash_rust::xxh3::Xxh3;

/// The eight bytes every cache starts with.
pub(crate) const MAGIC: [u8; 8] = *b"LLSCACHE";
/// Written as a little-endian `u32`; read back as `0x04030201` by a reader
/// of the other endianness.
pub(crate) const ENDIAN_MARKER: u32 = 0x0102_0304;
/// Size of the fixed file header.
pub(crate) const HEADER_SIZE: usize = 64;
/// Size of one section-table entry.
pub(crate) const ENTRY_SIZE: usize = 64;
/// Alignment of every section's offset.
pub(crate) const ALIGN: u64 = 64;
/// Most sections a reader accepts (a bound on the table it will parse).
pub(crate) const MAX_SECTIONS: u32 = 256;
/// Width of the NUL-padded section name field.
pub(crate) const NAME_LEN: usize = 16;
/// Largest metadata section a reader decodes (bincode allocation limit).
pub(crate) const META_LIMIT: usize = 16 << 20;

/// Header field offsets.
pub(crate) mod hdr {
    /// `[u8; 8]` magic.
    pub const MAGIC: usize = 0;
    /// `u32` format version.
    pub const VERSION: usize = 8;
    /// `u32` endianness marker.
    pub const ENDIAN: usize = 12;
    /// `u32` header size (64).
    pub const HEADER_SIZE: usize = 16;
    /// `u32` table entry size (64).
    pub const ENTRY_SIZE: usize = 20;
    /// `u32` number of sections.
    pub const SECTION_COUNT: usize = 24;
    /// `u32` flags (0).
    pub const FLAGS: usize = 28;
    /// `u64` total file size.
    pub const FILE_SIZE: usize = 32;
    /// `u64` offset of the section table (64).
    pub const TABLE_OFFSET: usize = 40;
    /// `u64` reserved (0).
    pub const RESERVED: usize = 48;
    /// `u64` xxh3-64 of header bytes `0..56` followed by the section table.
    pub const CHECKSUM: usize = 56;
}

/// Section-table entry field offsets.
pub(crate) mod ent {
    /// `[u8; 16]` name, ASCII, NUL-padded.
    pub const NAME: usize = 0;
    /// `u64` offset of the section in the file.
    pub const OFFSET: usize = 16;
    /// `u64` length of the section in bytes.
    pub const LENGTH: usize = 24;
    /// `u64` number of elements.
    pub const COUNT: usize = 32;
    /// `u32` size of one element in bytes.
    pub const ELEM_SIZE: usize = 40;
    /// `u32` flags (0).
    pub const FLAGS: usize = 44;
    /// `u64` xxh3-64 of the section bytes.
    pub const CHECKSUM: usize = 48;
    /// `u64` reserved (0).
    pub const RESERVED: usize = 56;
}

/// The sections of format version 1, in the order the writer lays them out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Sec {
    Meta = 0,
    Triangles,
    TriMaterial,
    Materials,
    BvhNodes,
    BvhPrims,
    Emitters,
    Vpls,
    Ssps,
    KdNodes,
    Cells,
    CellEntries,
}

/// Number of sections in format version 1.
pub(crate) const N_SECTIONS: usize = 12;

/// Name and element size of each section, indexed by [`Sec`].
pub(crate) const SECTIONS: [(&str, u32); N_SECTIONS] = [
    ("meta", 1),
    ("triangles", size_of::<lls_core::records::Triangle>() as u32),
    ("tri_material", size_of::<u32>() as u32),
    ("materials", size_of::<lls_core::records::Material>() as u32),
    (
        "bvh_nodes",
        size_of::<obvhs::cwbvh::node::CwBvhNode>() as u32,
    ),
    ("bvh_prims", size_of::<u32>() as u32),
    ("emitters", size_of::<lls_core::records::Emitter>() as u32),
    ("vpls", size_of::<lls_core::records::Vpl>() as u32),
    ("ssps", size_of::<lls_core::records::Ssp>() as u32),
    ("kd_nodes", size_of::<lls_core::records::KdNode>() as u32),
    ("cells", size_of::<lls_core::records::CellInfo>() as u32),
    (
        "cell_entries",
        size_of::<lls_core::records::CellEntry>() as u32,
    ),
];

const _: () = {
    // The format document promises these sizes; a change is a format change.
    assert!(SECTIONS[Sec::BvhNodes as usize].1 == 80);
    assert!(SECTIONS[Sec::Vpls as usize].1 == 56);
    let mut i = 0;
    while i < N_SECTIONS {
        assert!(SECTIONS[i].0.len() <= NAME_LEN);
        i += 1;
    }
};

impl Sec {
    /// The section's name in the table.
    pub(crate) fn name(self) -> &'static str {
        SECTIONS[self as usize].0
    }
}

/// `x` rounded up to a multiple of [`ALIGN`], or `None` on overflow.
pub(crate) fn align_up(x: u64) -> Option<u64> {
    x.checked_add(ALIGN - 1).map(|y| y & !(ALIGN - 1))
}

/// Little-endian `u32` at `at` of a fixed 64-byte block.
pub(crate) fn le_u32(b: &[u8; 64], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

/// Little-endian `u64` at `at` of a fixed 64-byte block.
pub(crate) fn le_u64(b: &[u8; 64], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Stores a little-endian `u32` at `at`.
pub(crate) fn put_u32(b: &mut [u8; 64], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// Stores a little-endian `u64` at `at`.
pub(crate) fn put_u64(b: &mut [u8; 64], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

/// The header checksum: xxh3-64 of header bytes `0..56` followed by the
/// whole section table.
pub(crate) fn header_checksum(header: &[u8; 64], table: &[u8]) -> u64 {
    let mut h = Xxh3::new();
    h.update(&header[..hdr::CHECKSUM]);
    h.update(table);
    h.digest()
}

/// The checksum of one section's bytes.
pub(crate) fn section_checksum(bytes: &[u8]) -> u64 {
    xxhash_rust::xxh3::xxh3_64(bytes)
}
