//! The validating, memory-mapped cache reader.

use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};

use bytemuck::Pod;
use lls_core::records::{CellEntry, CellInfo, Emitter, KdNode, Material, Ssp, Triangle, Vpl};
use obvhs::cwbvh::node::CwBvhNode;

use crate::format::{
    ALIGN, ENDIAN_MARKER, ENTRY_SIZE, HEADER_SIZE, MAGIC, MAX_SECTIONS, META_LIMIT, N_SECTIONS,
    NAME_LEN, SECTIONS, Sec, ent, hdr, header_checksum, le_u32, le_u64, section_checksum,
};
use crate::mmap::Map;
use crate::validate::validate_contents;
use crate::{CacheContents, CacheError, CacheMeta, FORMAT_VERSION, OpenOptions, SectionInfo};

/// A memory-mapped, validated cache. The record accessors borrow the mapped
/// bytes in place; nothing is copied. `Cache` is `Send + Sync`.
#[derive(Debug)]
pub struct Cache {
    path: PathBuf,
    backing: Backing,
    meta: CacheMeta,
    sections: Vec<SectionInfo>,
    /// Byte range of each format-1 section, indexed by [`Sec`].
    ranges: [Range<usize>; N_SECTIONS],
}

/// Where the bytes of an open cache live.
#[derive(Debug)]
enum Backing {
    /// A memory-mapped file.
    Map(Map),
    /// An owned copy (from [`Cache::from_bytes`]), stored as `u64`s so that
    /// it is at least as aligned as every record type.
    Owned(Vec<u64>, usize),
}

impl Backing {
    fn bytes(&self) -> &[u8] {
        match self {
            Backing::Map(m) => m.bytes(),
            Backing::Owned(words, len) => {
                let all: &[u8] = bytemuck::cast_slice(words);
                all.get(..*len).unwrap_or(all)
            }
        }
    }
}

impl Cache {
    /// Maps and validates the cache at `path`.
    ///
    /// Validation, in order: non-empty; magic; format version (a newer one
    /// is [`CacheError::NewerVersion`]); endianness marker; fixed header
    /// fields; the section table lies inside the file; the header checksum;
    /// every section lies inside the file (overflow-checked), is 64-byte
    /// aligned, has `count * element_size == length`, and overlaps neither
    /// the header, the table nor another section; the declared file size
    /// equals the real one; every required section is present exactly once
    /// with the element size of its record type; when
    /// [`OpenOptions::verify_checksums`], all padding is zero and every
    /// section matches its checksum; the metadata decodes;
    /// [`OpenOptions::expected_scene_hash`] matches; and the record checks:
    /// counts agree (`tri_material`/`triangles`, `ssps`/`kd_nodes`/`cells`),
    /// every stored index is in range (material, triangle, cell, SSP, VPL,
    /// cell entry ranges), kd axes are `0..=3`, VPL kinds are known, and every
    /// `f32` field of every record is finite.
    ///
    /// Hence after `Ok`, indexing an array with an index read from another
    /// cannot panic. (BVH child indices are checked by
    /// `lls_core::bvh::Tracer::new`, not here.)
    pub fn open(path: &Path, opts: &OpenOptions) -> Result<Cache, CacheError> {
        let io = |op, source| CacheError::Io {
            path: path.to_path_buf(),
            op,
            source,
        };
        let file = std::fs::File::open(path).map_err(|e| io("open", e))?;
        let md = file.metadata().map_err(|e| io("stat", e))?;
        if !md.is_file() {
            return Err(CacheError::Corrupt {
                path: path.to_path_buf(),
                detail: "not a regular file".into(),
            });
        }
        if md.len() == 0 {
            return Err(CacheError::Empty {
                path: path.to_path_buf(),
            });
        }
        let map = Map::new(&file).map_err(|e| io("memory-map", e))?;
        let parsed = parse(path, map.bytes(), opts)?;
        Ok(Cache::assemble(
            path.to_path_buf(),
            Backing::Map(map),
            parsed,
        ))
    }

    /// Validates a cache held in memory (copied into an aligned buffer), as
    /// [`Cache::open`] does for a file; errors name the file `<memory>`.
    pub fn from_bytes(bytes: &[u8], opts: &OpenOptions) -> Result<Cache, CacheError> {
        let mut words = vec![0u64; bytes.len().div_ceil(8)];
        bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        let backing = Backing::Owned(words, bytes.len());
        let path = crate::memory_path();
        let parsed = parse(path, backing.bytes(), opts)?;
        Ok(Cache::assemble(path.to_path_buf(), backing, parsed))
    }

    fn assemble(path: PathBuf, backing: Backing, p: Parsed) -> Cache {
        Cache {
            path,
            backing,
            meta: p.meta,
            sections: p.sections,
            ranges: p.ranges,
        }
    }

    fn slice<T: Pod>(&self, s: Sec) -> &[T] {
        let bytes = self
            .backing
            .bytes()
            .get(self.ranges[s as usize].clone())
            .unwrap_or(&[]);
        // `parse` checked that this cast succeeds (alignment and length).
        bytemuck::try_cast_slice(bytes).unwrap_or(&[])
    }

    /// The file this cache was opened from (`<memory>` for
    /// [`Cache::from_bytes`]).
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// The decoded metadata.
    pub fn meta(&self) -> &CacheMeta {
        &self.meta
    }
    /// Size of the file in bytes.
    pub fn file_size(&self) -> u64 {
        self.backing.bytes().len() as u64
    }
    /// Scene triangles.
    pub fn triangles(&self) -> &[Triangle] {
        self.slice(Sec::Triangles)
    }
    /// Material index of each triangle; each is `< materials().len()`.
    pub fn tri_material(&self) -> &[u32] {
        self.slice(Sec::TriMaterial)
    }
    /// Materials.
    pub fn materials(&self) -> &[Material] {
        self.slice(Sec::Materials)
    }
    /// CWBVH nodes (child indices not validated here).
    pub fn bvh_nodes(&self) -> &[CwBvhNode] {
        self.slice(Sec::BvhNodes)
    }
    /// CWBVH primitive indices; each is `< triangles().len()`.
    pub fn bvh_prims(&self) -> &[u32] {
        self.slice(Sec::BvhPrims)
    }
    /// Emitters.
    pub fn emitters(&self) -> &[Emitter] {
        self.slice(Sec::Emitters)
    }
    /// Virtual point lights.
    pub fn vpls(&self) -> &[Vpl] {
        self.slice(Sec::Vpls)
    }
    /// Surface sampling points.
    pub fn ssps(&self) -> &[Ssp] {
        self.slice(Sec::Ssps)
    }
    /// kd-tree nodes over the SSPs.
    pub fn kd_nodes(&self) -> &[KdNode] {
        self.slice(Sec::KdNodes)
    }
    /// Cell headers.
    pub fn cells(&self) -> &[CellInfo] {
        self.slice(Sec::Cells)
    }
    /// Local light set entries.
    pub fn cell_entries(&self) -> &[CellEntry] {
        self.slice(Sec::CellEntries)
    }
    /// All records as one borrowed [`CacheContents`] (e.g. to re-write them).
    pub fn contents(&self) -> CacheContents<'_> {
        CacheContents {
            meta: &self.meta,
            triangles: self.triangles(),
            tri_material: self.tri_material(),
            materials: self.materials(),
            bvh_nodes: self.bvh_nodes(),
            bvh_prims: self.bvh_prims(),
            emitters: self.emitters(),
            vpls: self.vpls(),
            ssps: self.ssps(),
            kd_nodes: self.kd_nodes(),
            cells: self.cells(),
            cell_entries: self.cell_entries(),
        }
    }
    /// The section table, in file order.
    pub fn sections(&self) -> Vec<SectionInfo> {
        self.sections.clone()
    }

    /// A human-readable, multi-line summary: metadata, section table, stats.
    pub fn describe(&self) -> String {
        let m = &self.meta;
        let mut s = String::new();
        // Writing to a String cannot fail.
        let _ = writeln!(
            s,
            "{}: lls cache, format version {FORMAT_VERSION}, {} bytes",
            self.path.display(),
            self.file_size()
        );
        let _ = writeln!(s, "  producer      {}", m.producer);
        let _ = writeln!(
            s,
            "  scene         {} (hash {:016x})",
            m.scene_name, m.scene_hash
        );
        let _ = writeln!(
            s,
            "  bake          seed {}, {} light paths, max bounces {}, {} cells x {} samples",
            m.seed, m.light_paths, m.max_bounces, m.cells, m.cell_samples
        );
        let _ = writeln!(
            s,
            "  cell rule     normal cos {}, plane slope {}, max dist {}",
            m.normal_cos, m.plane_slope, m.cell_max_dist
        );
        let [x, y, z] = m.scene_center;
        let _ = writeln!(
            s,
            "  bounds        centre ({x}, {y}, {z}), radius {}",
            m.scene_radius
        );
        let _ = writeln!(
            s,
            "  {:<16} {:>12} {:>14} {:>6} {:>12}  checksum",
            "section", "offset", "length", "elem", "count"
        );
        for sec in &self.sections {
            let _ = writeln!(
                s,
                "  {:<16} {:>12} {:>14} {:>6} {:>12}  {:016x}",
                sec.name, sec.offset, sec.length, sec.element_size, sec.count, sec.checksum
            );
        }
        for (k, v) in &m.stats {
            let _ = writeln!(s, "  stat {k} = {v}");
        }
        s
    }
}

/// What [`parse`] found.
struct Parsed {
    meta: CacheMeta,
    sections: Vec<SectionInfo>,
    ranges: [Range<usize>; N_SECTIONS],
}

/// Validates `bytes` as a cache (see [`Cache::open`] for the checks).
fn parse(path: &Path, bytes: &[u8], opts: &OpenOptions) -> Result<Parsed, CacheError> {
    let corrupt = |detail: String| CacheError::Corrupt {
        path: path.to_path_buf(),
        detail,
    };
    let truncated = |detail: String| CacheError::Truncated {
        path: path.to_path_buf(),
        detail,
    };
    let file_len = bytes.len() as u64;
    if bytes.is_empty() {
        return Err(CacheError::Empty {
            path: path.to_path_buf(),
        });
    }
    let Some(header) = bytes.first_chunk::<HEADER_SIZE>() else {
        let n = bytes.len().min(MAGIC.len());
        return Err(if bytes[..n] == MAGIC[..n] {
            truncated(format!(
                "file is {file_len} bytes, shorter than the {HEADER_SIZE}-byte header"
            ))
        } else {
            CacheError::BadMagic {
                path: path.to_path_buf(),
            }
        });
    };
    if header[..MAGIC.len()] != MAGIC {
        return Err(CacheError::BadMagic {
            path: path.to_path_buf(),
        });
    }
    // The version sits at a fixed offset in every format version; nothing
    // after it is interpreted before the version is known to be ours.
    let version = le_u32(header, hdr::VERSION);
    if version != FORMAT_VERSION {
        let (found, supported) = (version, FORMAT_VERSION);
        let path = path.to_path_buf();
        return Err(if version > FORMAT_VERSION {
            CacheError::NewerVersion {
                path,
                found,
                supported,
            }
        } else {
            CacheError::UnsupportedVersion {
                path,
                found,
                supported,
            }
        });
    }
    let marker = le_u32(header, hdr::ENDIAN);
    if marker == ENDIAN_MARKER.swap_bytes() {
        return Err(CacheError::WrongEndian {
            path: path.to_path_buf(),
            marker,
        });
    }
    if marker != ENDIAN_MARKER {
        return Err(corrupt(format!("bad endianness marker {marker:#010x}")));
    }
    let fixed = [
        (
            "header size",
            u64::from(le_u32(header, hdr::HEADER_SIZE)),
            HEADER_SIZE as u64,
        ),
        (
            "table entry size",
            u64::from(le_u32(header, hdr::ENTRY_SIZE)),
            ENTRY_SIZE as u64,
        ),
        ("header flags", u64::from(le_u32(header, hdr::FLAGS)), 0),
        (
            "section table offset",
            le_u64(header, hdr::TABLE_OFFSET),
            HEADER_SIZE as u64,
        ),
        ("reserved header field", le_u64(header, hdr::RESERVED), 0),
    ];
    for (what, found, expected) in fixed {
        if found != expected {
            return Err(corrupt(format!("{what} is {found}, expected {expected}")));
        }
    }
    let n_sections = le_u32(header, hdr::SECTION_COUNT);
    if n_sections == 0 || n_sections > MAX_SECTIONS {
        return Err(corrupt(format!(
            "section count {n_sections}, expected 1..={MAX_SECTIONS}"
        )));
    }
    // Bounded by MAX_SECTIONS, so this cannot overflow.
    let table_end = HEADER_SIZE + n_sections as usize * ENTRY_SIZE;
    let Some(table) = bytes.get(HEADER_SIZE..table_end) else {
        return Err(truncated(format!(
            "section table ends at {table_end} but file is {file_len} bytes"
        )));
    };
    if header_checksum(header, table) != le_u64(header, hdr::CHECKSUM) {
        return Err(CacheError::HeaderChecksum {
            path: path.to_path_buf(),
        });
    }

    // Parse the table entries.
    let mut sections = Vec::with_capacity(n_sections as usize);
    let mut slots: [Option<usize>; N_SECTIONS] = [None; N_SECTIONS];
    for (i, chunk) in table.chunks_exact(ENTRY_SIZE).enumerate() {
        let Some(e) = chunk.first_chunk::<ENTRY_SIZE>() else {
            return Err(corrupt(format!("section table entry {i} is short")));
        };
        let name = entry_name(&e[ent::NAME..ent::NAME + NAME_LEN])
            .ok_or_else(|| corrupt(format!("section table entry {i} has a malformed name")))?;
        let info = SectionInfo {
            name: name.to_owned(),
            offset: le_u64(e, ent::OFFSET),
            length: le_u64(e, ent::LENGTH),
            element_size: le_u32(e, ent::ELEM_SIZE),
            count: le_u64(e, ent::COUNT),
            checksum: le_u64(e, ent::CHECKSUM),
        };
        if le_u32(e, ent::FLAGS) != 0 || le_u64(e, ent::RESERVED) != 0 {
            return Err(corrupt(format!(
                "section `{name}` has non-zero reserved fields"
            )));
        }
        let end = info
            .offset
            .checked_add(info.length)
            .ok_or_else(|| corrupt(format!("section `{name}`: offset + length overflows")))?;
        if end > file_len {
            return Err(truncated(format!(
                "section `{name}` ends at {end} but file is {file_len} bytes"
            )));
        }
        if !info.offset.is_multiple_of(ALIGN) {
            return Err(corrupt(format!(
                "section `{name}` at offset {} is not {ALIGN}-byte aligned",
                info.offset
            )));
        }
        if info.element_size == 0
            || info.count.checked_mul(u64::from(info.element_size)) != Some(info.length)
        {
            return Err(corrupt(format!(
                "section `{name}`: count {} x element size {} is not its length {}",
                info.count, info.element_size, info.length
            )));
        }
        if let Some(k) = SECTIONS.iter().position(|&(n, _)| n == name) {
            let (known, expected) = SECTIONS[k];
            if slots[k].is_some() {
                return Err(CacheError::DuplicateSection {
                    path: path.to_path_buf(),
                    section: known,
                });
            }
            if info.element_size != expected {
                return Err(CacheError::ElementSize {
                    path: path.to_path_buf(),
                    section: known,
                    found: info.element_size,
                    expected,
                });
            }
            slots[k] = Some(i);
        }
        sections.push(info);
    }
    let declared = le_u64(header, hdr::FILE_SIZE);
    if declared > file_len {
        return Err(truncated(format!(
            "header says the file is {declared} bytes but it is {file_len}"
        )));
    }
    if declared < file_len {
        return Err(corrupt(format!(
            "{} bytes after the declared end of the file at {declared}",
            file_len - declared
        )));
    }
    let mut ranges: [Range<usize>; N_SECTIONS] = Default::default();
    for (k, slot) in slots.iter().enumerate() {
        let Some(i) = *slot else {
            return Err(CacheError::MissingSection {
                path: path.to_path_buf(),
                section: SECTIONS[k].0,
            });
        };
        let s = &sections[i];
        // Both ends are <= file_len == bytes.len(), so they fit in usize.
        ranges[k] = s.offset as usize..(s.offset + s.length) as usize;
    }

    // No two non-empty regions overlap; remember the gaps for the padding check.
    let mut regions: Vec<(u64, u64, &str)> = sections
        .iter()
        .filter(|s| s.length > 0)
        .map(|s| (s.offset, s.offset + s.length, s.name.as_str()))
        .collect();
    regions.push((0, table_end as u64, "header"));
    regions.sort_unstable();
    for w in regions.windows(2) {
        if let [(_, a_end, a), (b_start, _, b)] = *w
            && b_start < a_end
        {
            return Err(corrupt(format!("sections `{a}` and `{b}` overlap")));
        }
    }

    if opts.verify_checksums {
        let mut gaps = Vec::with_capacity(regions.len() + 1);
        let mut at = 0u64;
        for &(start, end, _) in &regions {
            gaps.push(at..start);
            at = end;
        }
        gaps.push(at..file_len);
        for gap in gaps {
            let pad = bytes
                .get(gap.start as usize..gap.end as usize)
                .unwrap_or(&[]);
            if let Some(p) = pad.iter().position(|&b| b != 0) {
                return Err(corrupt(format!(
                    "non-zero padding byte at offset {}",
                    gap.start + p as u64
                )));
            }
        }
        for s in &sections {
            let sb = bytes
                .get(s.offset as usize..(s.offset + s.length) as usize)
                .unwrap_or(&[]);
            if section_checksum(sb) != s.checksum {
                return Err(CacheError::Checksum {
                    path: path.to_path_buf(),
                    section: s.name.clone(),
                });
            }
        }
    }

    // Decode the metadata.
    let meta_bytes = &bytes[ranges[Sec::Meta as usize].clone()];
    let config = bincode::config::standard().with_limit::<META_LIMIT>();
    let (meta, used): (CacheMeta, usize) = bincode::serde::decode_from_slice(meta_bytes, config)
        .map_err(|e| CacheError::Meta {
            path: path.to_path_buf(),
            detail: format!("does not decode: {e}"),
        })?;
    if used != meta_bytes.len() {
        return Err(CacheError::Meta {
            path: path.to_path_buf(),
            detail: format!("{} bytes left over after decoding", meta_bytes.len() - used),
        });
    }
    if let Some(expected) = opts.expected_scene_hash
        && expected != meta.scene_hash
    {
        return Err(CacheError::Stale {
            path: path.to_path_buf(),
            scene_name: meta.scene_name.clone(),
            expected,
            found: meta.scene_hash,
        });
    }

    // Borrow the arrays (checking the in-memory alignment) and validate records.
    fn view<'b, T: Pod>(
        path: &Path,
        bytes: &'b [u8],
        ranges: &[Range<usize>; N_SECTIONS],
        s: Sec,
    ) -> Result<&'b [T], CacheError> {
        let b = bytes.get(ranges[s as usize].clone()).unwrap_or(&[]);
        bytemuck::try_cast_slice(b).map_err(|e| CacheError::Corrupt {
            path: path.to_path_buf(),
            detail: format!("section `{}` cannot be borrowed in place: {e:?}", s.name()),
        })
    }
    let contents = CacheContents {
        meta: &meta,
        triangles: view(path, bytes, &ranges, Sec::Triangles)?,
        tri_material: view(path, bytes, &ranges, Sec::TriMaterial)?,
        materials: view(path, bytes, &ranges, Sec::Materials)?,
        bvh_nodes: view(path, bytes, &ranges, Sec::BvhNodes)?,
        bvh_prims: view(path, bytes, &ranges, Sec::BvhPrims)?,
        emitters: view(path, bytes, &ranges, Sec::Emitters)?,
        vpls: view(path, bytes, &ranges, Sec::Vpls)?,
        ssps: view(path, bytes, &ranges, Sec::Ssps)?,
        kd_nodes: view(path, bytes, &ranges, Sec::KdNodes)?,
        cells: view(path, bytes, &ranges, Sec::Cells)?,
        cell_entries: view(path, bytes, &ranges, Sec::CellEntries)?,
    };
    validate_contents(path, &contents)?;
    Ok(Parsed {
        meta,
        sections,
        ranges,
    })
}

/// The name in a 16-byte NUL-padded field: 1 to 16 bytes of `[a-z0-9_]`
/// followed only by NULs.
fn entry_name(field: &[u8]) -> Option<&str> {
    let len = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    let (name, rest) = field.split_at(len);
    let ok = !name.is_empty()
        && name
            .iter()
            .all(|&b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
        && rest.iter().all(|&b| b == 0);
    if ok {
        std::str::from_utf8(name).ok()
    } else {
        None
    }
}
