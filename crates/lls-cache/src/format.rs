//! Byte-level constants and little helpers of the cache format.
//!
//! `cache-format.md` at the repository root is the contract; this module is
//! its transcription. Every offset here is relative to the start of the file
//! (or of a header / table entry) and every integer is little-endian.

use lls_core::baked::{Baked, BakedFrame};
use lls_core::records::{
    BvhNode, CellEmitter, CellFar, CellInfo, CutAggregate, CutEntry, Emitter, KdNode, Material,
    PackedPartial, Ssp, TriPack, Triangle, Vpl,
};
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

/// Declares the array sections once, in file order (after `meta`): the
/// [`Sec`] variants, the name and record type of each, how the writer takes
/// their bytes from a [`Baked`] and how the reader borrows them back. Adding
/// a section is one line here (plus its record checks in `validate.rs` and
/// its row in `cache-format.md`).
macro_rules! array_sections {
    ($($variant:ident $field:ident: $ty:ty),* $(,)?) => {
        /// The sections of the format, in the order the writer lays
        /// them out.
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub(crate) enum Sec {
            Meta = 0,
            $($variant),*
        }

        /// Number of sections of the format.
        pub(crate) const N_SECTIONS: usize = 1 $(+ { let _ = stringify!($field); 1 })*;

        /// Name and element size of each section, indexed by [`Sec`].
        pub(crate) const SECTIONS: [(&str, u32); N_SECTIONS] = [
            ("meta", 1),
            $((stringify!($field), size_of::<$ty>() as u32)),*
        ];

        /// The bytes of every array section of `b`, in file order.
        pub(crate) fn array_bytes<'a>(b: &Baked<'a>) -> [&'a [u8]; N_SECTIONS - 1] {
            [$(bytemuck::cast_slice::<$ty, u8>(b.$field)),*]
        }

        /// Borrows every array section in place through `src` and pairs
        /// them with `frame`.
        pub(crate) fn borrow_arrays<'a, S: SectionSource<'a>>(
            frame: BakedFrame,
            src: &S,
        ) -> Result<Baked<'a>, S::Error> {
            Ok(Baked {
                $($field: src.view::<$ty>(Sec::$variant)?,)*
                frame,
            })
        }
    };
}

/// Where [`borrow_arrays`] finds a section's records.
pub(crate) trait SectionSource<'a> {
    /// Why a section cannot be borrowed.
    type Error;
    /// The records of section `s`.
    fn view<T: bytemuck::Pod>(&self, s: Sec) -> Result<&'a [T], Self::Error>;
}

array_sections! {
    Triangles triangles: Triangle,
    TriMaterial tri_material: u32,
    Materials materials: Material,
    BvhNodes bvh_nodes: BvhNode,
    BvhTris bvh_tris: TriPack,
    Emitters emitters: Emitter,
    Vpls vpls: Vpl,
    CutAggregates cut_aggregates: CutAggregate,
    Ssps ssps: Ssp,
    KdNodes kd_nodes: KdNode,
    Cells cells: CellInfo,
    CellCuts cell_cuts: CutEntry,
    CellPartials cell_partials: PackedPartial,
    CellEmitters cell_emitters: CellEmitter,
    CellFar cell_far: CellFar,
    PartialBlocks partial_blocks: u32,
    PartialWithin partial_within: u8,
    CellSeen cell_seen: f64,
    EmitterGroups emitter_groups: u32,
    PartialBases partial_bases: u32,
    PartialWide partial_wide: u32,
}

const _: () = {
    // The format document promises these sizes; a change is a format change.
    assert!(SECTIONS[Sec::BvhNodes as usize].1 == 256);
    assert!(SECTIONS[Sec::BvhTris as usize].1 == 160);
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

#[cfg(test)]
mod tests {
    use super::{N_SECTIONS, SECTIONS};
    use crate::FORMAT_VERSION;

    /// The contract at the repository root.
    fn contract() -> String {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../cache-format.md");
        std::fs::read_to_string(path).expect("cache-format.md beside the workspace")
    }

    /// `cache-format.md` states the version, the writer's section count and
    /// every section's number, name and record size as this module does, so
    /// that the contract cannot drift from the code.
    #[test]
    fn the_contract_states_this_version_and_its_sections() {
        let doc = contract();
        let version = format!("Format version: `{FORMAT_VERSION}`.");
        assert!(doc.contains(&version), "cache-format.md lacks {version:?}");
        let count = format!("(the writer: {N_SECTIONS})");
        assert!(doc.contains(&count), "cache-format.md lacks {count:?}");
        let required = format!("All {N_SECTIONS} sections above are present");
        assert!(
            doc.contains(&required),
            "cache-format.md lacks {required:?}"
        );
        let layout =
            format!("The version-{FORMAT_VERSION} writer lays out exactly {N_SECTIONS} sections");
        assert!(doc.contains(&layout), "cache-format.md lacks {layout:?}");
        let first = format!("64 + {N_SECTIONS}·64 = {}", 64 + 64 * N_SECTIONS);
        assert!(doc.contains(&first), "cache-format.md lacks {first:?}");
        let later = format!("version-{FORMAT_VERSION} writer may add sections");
        assert!(doc.contains(&later), "cache-format.md lacks {later:?}");
        let heading = format!("### Sections of version {FORMAT_VERSION}");
        let table = doc
            .split(&heading)
            .nth(1)
            .unwrap_or_else(|| panic!("cache-format.md lacks {heading:?}"));
        // The rows of that table: `| # | `name` | type | size | ...`.
        let rows: Vec<(usize, String, u32)> = table
            .lines()
            .skip_while(|l| !l.starts_with('|'))
            .take_while(|l| l.starts_with('|'))
            .filter_map(|l| {
                let cells: Vec<&str> = l.split('|').map(str::trim).collect();
                let number = cells.get(1)?.parse().ok()?;
                let name = cells.get(2)?.trim_matches('`').to_string();
                let size = cells.get(4)?.parse().ok()?;
                Some((number, name, size))
            })
            .collect();
        let want: Vec<(usize, String, u32)> = SECTIONS
            .iter()
            .enumerate()
            .map(|(i, &(name, size))| (i, name.to_string(), size))
            .collect();
        assert_eq!(rows, want, "the sections table of cache-format.md");
    }
}
