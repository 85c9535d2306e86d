//! The validating, memory-mapped cache reader.

use std::fmt::Write as _;
use std::ops::Range;
use std::path::{Path, PathBuf};

use bytemuck::Pod;

use crate::format::{
    ALIGN, ENDIAN_MARKER, ENTRY_SIZE, HEADER_SIZE, MAGIC, MAX_SECTIONS, N_SECTIONS, NAME_LEN,
    SECTIONS, Sec, SectionSource, borrow_arrays, ent, hdr, header_checksum, le_u32, le_u64,
    section_checksum,
};
use crate::mmap::Map;
use crate::validate::validate_contents;
use crate::{Baked, BakedFrame, CacheError, CacheMeta, FORMAT_VERSION, OpenOptions, SectionInfo};

/// A memory-mapped, validated cache. [`Cache::baked`] borrows the mapped
/// bytes in place; nothing is copied. `Cache` is `Send + Sync`.
#[derive(Debug)]
pub struct Cache {
    path: PathBuf,
    backing: Backing,
    meta: CacheMeta,
    frame: BakedFrame,
    sections: Vec<SectionInfo>,
    /// Byte range of each format-1 section, indexed by [`Sec`].
    ranges: [Range<usize>; N_SECTIONS],
}

/// 64 bytes, 64-byte aligned: the unit of an owned cache copy.
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(64))]
struct Block([u8; 64]);

/// Where the bytes of an open cache live.
#[derive(Debug)]
enum Backing {
    /// A memory-mapped file.
    Map(Map),
    /// An owned copy (from [`Cache::from_bytes`]), stored in 64-byte blocks
    /// so that it is as aligned as a mapped file's sections.
    Owned(Vec<Block>, usize),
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
    /// cannot panic. (BVH child and pack references, and the packs'
    /// vertices, are checked by `lls_core::bvh::Tracer::new`, not here.)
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
        let mut words = vec![Block([0; 64]); bytes.len().div_ceil(64)];
        bytemuck::cast_slice_mut::<Block, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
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
            frame: p.frame,
            sections: p.sections,
            ranges: p.ranges,
        }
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
    /// Every array of the cache, borrowed in place from the mapping, with
    /// the bake's frame. [`Cache::open`] validated them: every index stored
    /// in one array is in range of the array it indexes.
    pub fn baked(&self) -> Baked<'_> {
        let src = Ranges {
            bytes: self.backing.bytes(),
            ranges: &self.ranges,
        };
        match borrow_arrays(self.frame, &src) {
            Ok(baked) => baked,
            Err(never) => match never {},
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
        let f = &self.frame;
        let _ = writeln!(
            s,
            "  cell rule     normal cos {}, plane slope {}, max dist {}",
            f.rule.normal_cos, f.rule.plane_slope, f.rule.max_dist
        );
        let [x, y, z] = f.scene_center;
        let _ = writeln!(
            s,
            "  bounds        centre ({x}, {y}, {z}), radius {}",
            f.scene_radius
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
    frame: BakedFrame,
    sections: Vec<SectionInfo>,
    ranges: [Range<usize>; N_SECTIONS],
}

/// Sections borrowed from byte ranges that `parse` has checked (for
/// [`Cache::baked`]); a range that did not cast would give an empty array.
struct Ranges<'a, 'r> {
    bytes: &'a [u8],
    ranges: &'r [Range<usize>; N_SECTIONS],
}

impl<'a> SectionSource<'a> for Ranges<'a, '_> {
    type Error = std::convert::Infallible;
    fn view<T: Pod>(&self, s: Sec) -> Result<&'a [T], Self::Error> {
        let b = self
            .bytes
            .get(self.ranges[s as usize].clone())
            .unwrap_or(&[]);
        Ok(bytemuck::try_cast_slice(b).unwrap_or(&[]))
    }
}

/// Sections borrowed from their byte ranges, naming the file on failure.
struct Checked<'a, 'r> {
    path: &'r Path,
    bytes: &'a [u8],
    ranges: &'r [Range<usize>; N_SECTIONS],
}

impl<'a> SectionSource<'a> for Checked<'a, '_> {
    type Error = CacheError;
    fn view<T: Pod>(&self, s: Sec) -> Result<&'a [T], CacheError> {
        let b = self
            .bytes
            .get(self.ranges[s as usize].clone())
            .unwrap_or(&[]);
        bytemuck::try_cast_slice(b).map_err(|e| CacheError::Corrupt {
            path: self.path.to_path_buf(),
            detail: format!("section `{}` cannot be borrowed in place: {e:?}", s.name()),
        })
    }
}

/// Validates `bytes` as a cache (see [`Cache::open`] for the checks, in
/// the order they are made).
fn parse(path: &Path, bytes: &[u8], opts: &OpenOptions) -> Result<Parsed, CacheError> {
    let f = Faults { path };
    let header = f.header(bytes)?;
    let table = f.table(bytes, header)?;
    let (sections, slots) = f.entries(table, bytes.len() as u64)?;
    f.declared_size(header, bytes.len() as u64)?;
    let ranges = f.ranges(&sections, &slots)?;
    let regions = f.regions(&sections, table.len() + HEADER_SIZE)?;
    let (meta, frame) = if opts.verify_checksums {
        f.padding(bytes, &regions)?;
        // The checksums on a thread of their own, beside the contents'
        // checks (which are safe on any bytes: they are all a reader
        // without checksums has); a checksum's fault is reported before any
        // other, as if the checksums had come first.
        let (sums, rest) = std::thread::scope(|scope| {
            let sums = scope.spawn(|| f.checksums(bytes, &sections));
            let rest = contents(path, bytes, opts, &ranges);
            (sums.join(), rest)
        });
        match sums {
            Ok(sums) => sums?,
            Err(panic) => std::panic::resume_unwind(panic),
        }
        rest?
    } else {
        contents(path, bytes, opts, &ranges)?
    };
    Ok(Parsed {
        meta,
        frame,
        sections,
        ranges,
    })
}

/// The steps of [`parse`] after the checksums: the metadata, the scene
/// hash, the arrays and their contents.
fn contents(
    path: &Path,
    bytes: &[u8],
    opts: &OpenOptions,
    ranges: &[Range<usize>; N_SECTIONS],
) -> Result<(CacheMeta, BakedFrame), CacheError> {
    let (meta, frame) = crate::meta::decode(path, &bytes[ranges[Sec::Meta as usize].clone()])?;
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
    let src = Checked {
        path,
        bytes,
        ranges,
    };
    let baked = borrow_arrays(frame, &src)?;
    validate_contents(path, &baked)?;
    Ok((meta, frame))
}

/// The error builders and checks of [`parse`], bound to one file.
struct Faults<'p> {
    path: &'p Path,
}

impl Faults<'_> {
    fn corrupt(&self, detail: String) -> CacheError {
        CacheError::Corrupt {
            path: self.path.to_path_buf(),
            detail,
        }
    }

    fn truncated(&self, detail: String) -> CacheError {
        CacheError::Truncated {
            path: self.path.to_path_buf(),
            detail,
        }
    }

    /// The fixed header: present, our magic, version and endianness, and
    /// its fixed fields.
    fn header<'b>(&self, bytes: &'b [u8]) -> Result<&'b [u8; HEADER_SIZE], CacheError> {
        let file_len = bytes.len() as u64;
        if bytes.is_empty() {
            return Err(CacheError::Empty {
                path: self.path.to_path_buf(),
            });
        }
        let Some(header) = bytes.first_chunk::<HEADER_SIZE>() else {
            let n = bytes.len().min(MAGIC.len());
            return Err(if bytes[..n] == MAGIC[..n] {
                self.truncated(format!(
                    "file is {file_len} bytes, shorter than the {HEADER_SIZE}-byte header"
                ))
            } else {
                CacheError::BadMagic {
                    path: self.path.to_path_buf(),
                }
            });
        };
        if header[..MAGIC.len()] != MAGIC {
            return Err(CacheError::BadMagic {
                path: self.path.to_path_buf(),
            });
        }
        // The version sits at a fixed offset in every format version; nothing
        // after it is interpreted before the version is known to be ours.
        let version = le_u32(header, hdr::VERSION);
        if version != FORMAT_VERSION {
            let (found, supported) = (version, FORMAT_VERSION);
            let path = self.path.to_path_buf();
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
                path: self.path.to_path_buf(),
                marker,
            });
        }
        if marker != ENDIAN_MARKER {
            return Err(self.corrupt(format!("bad endianness marker {marker:#010x}")));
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
                return Err(self.corrupt(format!("{what} is {found}, expected {expected}")));
            }
        }
        Ok(header)
    }

    /// The section table: a sane entry count, inside the file, and the
    /// header checksum over header and table.
    fn table<'b>(
        &self,
        bytes: &'b [u8],
        header: &[u8; HEADER_SIZE],
    ) -> Result<&'b [u8], CacheError> {
        let n_sections = le_u32(header, hdr::SECTION_COUNT);
        if n_sections == 0 || n_sections > MAX_SECTIONS {
            return Err(self.corrupt(format!(
                "section count {n_sections}, expected 1..={MAX_SECTIONS}"
            )));
        }
        // Bounded by MAX_SECTIONS, so this cannot overflow.
        let table_end = HEADER_SIZE + n_sections as usize * ENTRY_SIZE;
        let Some(table) = bytes.get(HEADER_SIZE..table_end) else {
            return Err(self.truncated(format!(
                "section table ends at {table_end} but file is {} bytes",
                bytes.len()
            )));
        };
        if header_checksum(header, table) != le_u64(header, hdr::CHECKSUM) {
            return Err(CacheError::HeaderChecksum {
                path: self.path.to_path_buf(),
            });
        }
        Ok(table)
    }

    /// Every table entry ([`Faults::entry`]), and where each section the
    /// format knows is: at most once, with the element size of its record
    /// type (checked entry by entry, in table order).
    fn entries(
        &self,
        table: &[u8],
        file_len: u64,
    ) -> Result<(Vec<SectionInfo>, [Option<usize>; N_SECTIONS]), CacheError> {
        let mut sections = Vec::with_capacity(table.len() / ENTRY_SIZE);
        let mut slots: [Option<usize>; N_SECTIONS] = [None; N_SECTIONS];
        for (i, chunk) in table.chunks_exact(ENTRY_SIZE).enumerate() {
            let info = self.entry(i, chunk, file_len)?;
            if let Some(k) = SECTIONS.iter().position(|&(n, _)| n == info.name) {
                let (known, expected) = SECTIONS[k];
                if slots[k].is_some() {
                    return Err(CacheError::DuplicateSection {
                        path: self.path.to_path_buf(),
                        section: known,
                    });
                }
                if info.element_size != expected {
                    return Err(CacheError::ElementSize {
                        path: self.path.to_path_buf(),
                        section: known,
                        found: info.element_size,
                        expected,
                    });
                }
                slots[k] = Some(i);
            }
            sections.push(info);
        }
        Ok((sections, slots))
    }

    /// Table entry `i`: a well-formed name, zero reserved fields, inside the
    /// file, aligned, and `count * element_size == length`.
    fn entry(&self, i: usize, chunk: &[u8], file_len: u64) -> Result<SectionInfo, CacheError> {
        let Some(e) = chunk.first_chunk::<ENTRY_SIZE>() else {
            return Err(self.corrupt(format!("section table entry {i} is short")));
        };
        let name = entry_name(&e[ent::NAME..ent::NAME + NAME_LEN])
            .ok_or_else(|| self.corrupt(format!("section table entry {i} has a malformed name")))?;
        let info = SectionInfo {
            name: name.to_owned(),
            offset: le_u64(e, ent::OFFSET),
            length: le_u64(e, ent::LENGTH),
            element_size: le_u32(e, ent::ELEM_SIZE),
            count: le_u64(e, ent::COUNT),
            checksum: le_u64(e, ent::CHECKSUM),
        };
        if le_u32(e, ent::FLAGS) != 0 || le_u64(e, ent::RESERVED) != 0 {
            return Err(self.corrupt(format!("section `{name}` has non-zero reserved fields")));
        }
        let end = info
            .offset
            .checked_add(info.length)
            .ok_or_else(|| self.corrupt(format!("section `{name}`: offset + length overflows")))?;
        if end > file_len {
            return Err(self.truncated(format!(
                "section `{name}` ends at {end} but file is {file_len} bytes"
            )));
        }
        if !info.offset.is_multiple_of(ALIGN) {
            return Err(self.corrupt(format!(
                "section `{name}` at offset {} is not {ALIGN}-byte aligned",
                info.offset
            )));
        }
        if info.element_size == 0
            || info.count.checked_mul(u64::from(info.element_size)) != Some(info.length)
        {
            return Err(self.corrupt(format!(
                "section `{name}`: count {} x element size {} is not its length {}",
                info.count, info.element_size, info.length
            )));
        }
        Ok(info)
    }

    /// The header's file size is the real one.
    fn declared_size(&self, header: &[u8; HEADER_SIZE], file_len: u64) -> Result<(), CacheError> {
        let declared = le_u64(header, hdr::FILE_SIZE);
        if declared > file_len {
            return Err(self.truncated(format!(
                "header says the file is {declared} bytes but it is {file_len}"
            )));
        }
        if declared < file_len {
            return Err(self.corrupt(format!(
                "{} bytes after the declared end of the file at {declared}",
                file_len - declared
            )));
        }
        Ok(())
    }

    /// The byte range of every required section (each must be present).
    fn ranges(
        &self,
        sections: &[SectionInfo],
        slots: &[Option<usize>; N_SECTIONS],
    ) -> Result<[Range<usize>; N_SECTIONS], CacheError> {
        let mut ranges: [Range<usize>; N_SECTIONS] = Default::default();
        for (k, slot) in slots.iter().enumerate() {
            let Some(i) = *slot else {
                return Err(CacheError::MissingSection {
                    path: self.path.to_path_buf(),
                    section: SECTIONS[k].0,
                });
            };
            let s = &sections[i];
            // Both ends are <= the file's length, so they fit in usize.
            ranges[k] = s.offset as usize..(s.offset + s.length) as usize;
        }
        Ok(ranges)
    }

    /// The non-empty regions (header and table, then every section), sorted,
    /// after checking that no two overlap.
    fn regions<'s>(
        &self,
        sections: &'s [SectionInfo],
        table_end: usize,
    ) -> Result<Vec<(u64, u64, &'s str)>, CacheError> {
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
                return Err(self.corrupt(format!("sections `{a}` and `{b}` overlap")));
            }
        }
        Ok(regions)
    }

    /// Every byte outside the (sorted) regions is zero.
    fn padding(&self, bytes: &[u8], regions: &[(u64, u64, &str)]) -> Result<(), CacheError> {
        let mut gaps = Vec::with_capacity(regions.len() + 1);
        let mut at = 0u64;
        for &(start, end, _) in regions {
            gaps.push(at..start);
            at = end;
        }
        gaps.push(at..bytes.len() as u64);
        for gap in gaps {
            let pad = bytes
                .get(gap.start as usize..gap.end as usize)
                .unwrap_or(&[]);
            if let Some(p) = pad.iter().position(|&b| b != 0) {
                return Err(self.corrupt(format!(
                    "non-zero padding byte at offset {}",
                    gap.start + p as u64
                )));
            }
        }
        Ok(())
    }

    /// Every section matches its checksum.
    fn checksums(&self, bytes: &[u8], sections: &[SectionInfo]) -> Result<(), CacheError> {
        for s in sections {
            let sb = bytes
                .get(s.offset as usize..(s.offset + s.length) as usize)
                .unwrap_or(&[]);
            if section_checksum(sb) != s.checksum {
                return Err(CacheError::Checksum {
                    path: self.path.to_path_buf(),
                    section: s.name.clone(),
                });
            }
        }
        Ok(())
    }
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
