//! Partial files of a sharded bake (`docs/shard-format.md` is the
//! contract): one shard's first-pass light sets with everything that ties
//! them to their bake, written atomically and validated on read, and the
//! check that a set of parts belongs together.

use std::collections::BTreeMap;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use lls_core::records::CellInfo;
use lls_core::shard::{FirstPassCell, FirstPassPartial, FirstPassRecords, FullEntry};
use xxhash_rust::xxh3::Xxh3;

use crate::format::{ENDIAN_MARKER, META_LIMIT};
use crate::write::{create_temp, sync_dir};

/// The eight bytes every partial file starts with.
const PART_MAGIC: [u8; 8] = *b"LLSSHARD";
/// The partial-file format version this build writes and reads.
pub const PART_VERSION: u32 = 4;
/// Size of the header.
const HEADER: usize = 64;
/// Alignment of the record arrays (after the metadata).
const RECORD_ALIGN: u64 = 8;

/// Header field offsets.
mod hdr {
    pub const MAGIC: usize = 0;
    pub const VERSION: usize = 8;
    pub const ENDIAN: usize = 12;
    pub const FILE_SIZE: usize = 16;
    pub const META_LEN: usize = 24;
    pub const CELLS: usize = 32;
    pub const FULL: usize = 40;
    pub const PARTIAL: usize = 48;
    pub const CHECKSUM: usize = 56;
}

/// What ties a shard's part to its bake: the program, the scene, every
/// parameter, the shard, and what every shard computes the same before the
/// light sets. Stored bincode-2 encoded (serde, standard configuration),
/// fields in this order.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PartMeta {
    /// The program that wrote the part, e.g. `"lls 0.1.0"`.
    pub producer: String,
    /// File name of the OBJ (the merged cache's `scene_name`).
    pub scene_name: String,
    /// The OBJ's path when the shard ran (where the merge finds the scene
    /// unless told otherwise).
    pub scene_path: String,
    /// Content hash of the scene files ([`crate::hash_files`]).
    pub scene_hash: u64,
    /// Every bake parameter by name (its flag), as exact text.
    pub params: BTreeMap<String, String>,
    /// This shard's index, `< shard_count`.
    pub shard_index: u32,
    /// The number of shards of the bake.
    pub shard_count: u32,
    /// The bake's cells (coverage cells included); cell `c` is in shard
    /// `c % shard_count`.
    pub cells: u64,
    /// The bake's VPLs.
    pub vpls: u64,
    /// Hash of the BVH, VPLs, cells and samples the shard computed.
    pub inputs_hash: u64,
    /// The first pass's counters over this shard's cells, by name.
    pub counters: BTreeMap<String, u64>,
}

/// A partial file read back: its metadata and its cells' first-pass sets.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    /// Where it was read from.
    pub path: PathBuf,
    /// What ties it to its bake.
    pub meta: PartMeta,
    /// Its cells' first-pass sets.
    pub records: FirstPassRecords,
}

/// Why a partial file cannot be written or read, or a set of parts cannot
/// be merged; each Display is one line that names the part.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PartError {
    /// An operating-system call failed.
    #[error("{}: cannot {op}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What was being done.
        op: &'static str,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The file is shorter than its header says, or than a header.
    #[error("{}: truncated shard part: {detail}", path.display())]
    Truncated {
        /// The file concerned.
        path: PathBuf,
        /// What is cut off.
        detail: String,
    },
    /// The file is not a partial file.
    #[error("{}: not an lls shard part ({detail})", path.display())]
    Foreign {
        /// The file concerned.
        path: PathBuf,
        /// What it looks like instead.
        detail: &'static str,
    },
    /// The part was written by a newer lls.
    #[error("{}: shard part format version {found} was written by a newer lls; this build reads {PART_VERSION}", path.display())]
    NewerVersion {
        /// The file concerned.
        path: PathBuf,
        /// The version in the file.
        found: u32,
    },
    /// The part has an older, unsupported version.
    #[error("{}: shard part format version {found}, this build reads {PART_VERSION}", path.display())]
    UnsupportedVersion {
        /// The file concerned.
        path: PathBuf,
        /// The version in the file.
        found: u32,
    },
    /// The header is malformed or the file longer than it says.
    #[error("{}: corrupt shard part: {detail}", path.display())]
    Corrupt {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The bytes do not match the checksum.
    #[error("{}: checksum mismatch (the shard part is damaged)", path.display())]
    Checksum {
        /// The file concerned.
        path: PathBuf,
    },
    /// The metadata does not decode (or cannot be encoded, on write).
    #[error("{}: shard part metadata: {detail}", path.display())]
    Meta {
        /// The file concerned.
        path: PathBuf,
        /// The decoder's complaint.
        detail: String,
    },
    /// A record is inconsistent with the metadata or out of its domain.
    #[error("{}: bad shard part record: {detail}", path.display())]
    BadRecord {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The part is not of the same bake as the first part.
    #[error("{}: not from the same bake as {}: {detail}", path.display(), first.display())]
    Mismatch {
        /// The offending part.
        path: PathBuf,
        /// The first part, which the others are compared with.
        first: PathBuf,
        /// What differs.
        detail: String,
    },
    /// Two parts are the same shard.
    #[error("{}: shard {index}/{count} given twice (also {})", path.display(), other.display())]
    Duplicate {
        /// The second part of the shard.
        path: PathBuf,
        /// The first part of the shard.
        other: PathBuf,
        /// The shard.
        index: u32,
        /// The number of shards.
        count: u32,
    },
    /// A shard has no part.
    #[error("shard {index}/{count} missing: no part given is shard {index} (of {given} given, the first {})", first.display())]
    Missing {
        /// The missing shard.
        index: u32,
        /// The number of shards.
        count: u32,
        /// Parts given.
        given: usize,
        /// The first part given.
        first: PathBuf,
    },
    /// No part was given.
    #[error("no shard parts given")]
    NoParts,
}

/// The number of cells of shard `index` of `count` among `cells`.
fn shard_cells(cells: u64, index: u32, count: u32) -> u64 {
    cells
        .saturating_sub(u64::from(index))
        .div_ceil(u64::from(count.max(1)))
}

/// `x` rounded up to a multiple of [`RECORD_ALIGN`].
fn align8(x: u64) -> Option<u64> {
    x.checked_add(RECORD_ALIGN - 1)
        .map(|y| y & !(RECORD_ALIGN - 1))
}

/// The file size the header's counts give, or `None` on overflow.
fn layout_size(meta_len: u64, cells: u64, full: u64, partial: u64) -> Option<u64> {
    let arrays = cells
        .checked_mul(size_of::<FirstPassCell>() as u64)?
        .checked_add(full.checked_mul(size_of::<FullEntry>() as u64)?)?
        .checked_add(partial.checked_mul(size_of::<FirstPassPartial>() as u64)?)?;
    (HEADER as u64)
        .checked_add(align8(meta_len)?)?
        .checked_add(arrays)
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    a.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(a)
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Checks `records` against `meta`: the shard's cells exactly, in order;
/// entry counts that add up; VPL indices in range and increasing within a
/// cell; finite values; zero reserved fields.
fn validate(path: &Path, meta: &PartMeta, r: &FirstPassRecords) -> Result<(), PartError> {
    let bad = |detail: String| {
        Err(PartError::BadRecord {
            path: path.to_path_buf(),
            detail,
        })
    };
    if meta.shard_count == 0 || meta.shard_index >= meta.shard_count {
        return bad(format!(
            "shard {}/{} (the index must be below the count)",
            meta.shard_index, meta.shard_count
        ));
    }
    if meta.cells > u64::from(u32::MAX) || meta.vpls > u64::from(u32::MAX) {
        return bad(format!(
            "{} cells, {} VPLs: too many",
            meta.cells, meta.vpls
        ));
    }
    let want = shard_cells(meta.cells, meta.shard_index, meta.shard_count);
    if r.cells.len() as u64 != want {
        return bad(format!(
            "{} cells, but shard {}/{} of {} cells has {want}",
            r.cells.len(),
            meta.shard_index,
            meta.shard_count,
            meta.cells
        ));
    }
    let (mut f, mut p) = (0u64, 0u64);
    for (k, c) in r.cells.iter().enumerate() {
        let expect = u64::from(meta.shard_index) + k as u64 * u64::from(meta.shard_count);
        if u64::from(c.cell) != expect {
            return bad(format!(
                "cell record {k} is cell {}, expected {expect}",
                c.cell
            ));
        }
        if c.reserved != 0 {
            return bad(format!("cell {}: reserved field {}", c.cell, c.reserved));
        }
        if !info_finite(&c.info) {
            return bad(format!("cell {}: a header value is not finite", c.cell));
        }
        let fe = f + u64::from(c.n_full);
        let pe = p + u64::from(c.n_partial);
        if fe > r.full.len() as u64 || pe > r.partial.len() as u64 {
            return bad(format!("cell {}: entries run past the end", c.cell));
        }
        let full = &r.full[f as usize..fe as usize];
        let partial = &r.partial[p as usize..pe as usize];
        let in_order = |ids: &mut dyn Iterator<Item = u32>| -> Result<(), String> {
            let mut last: Option<u32> = None;
            for v in ids {
                if u64::from(v) >= meta.vpls {
                    return Err(format!("vpl index {v} out of range ({} VPLs)", meta.vpls));
                }
                if last.is_some_and(|l| l >= v) {
                    return Err(format!("vpl {v} out of order"));
                }
                last = Some(v);
            }
            Ok(())
        };
        if let Err(e) = in_order(&mut full.iter().map(|e| e.vpl)) {
            return bad(format!("cell {} fully visible: {e}", c.cell));
        }
        if let Err(e) = in_order(&mut partial.iter().map(|e| e.vpl)) {
            return bad(format!("cell {} partly visible: {e}", c.cell));
        }
        if !full.iter().all(|e| e.contribution.is_finite())
            || !partial.iter().all(|e| e.visible.is_finite())
        {
            return bad(format!("cell {}: an entry value is not finite", c.cell));
        }
        (f, p) = (fe, pe);
    }
    if f != r.full.len() as u64 || p != r.partial.len() as u64 {
        return bad("entries left over after the last cell".into());
    }
    Ok(())
}

fn info_finite(i: &CellInfo) -> bool {
    [i.full_total, i.radius, i.clamp]
        .iter()
        .all(|x| x.is_finite())
}

/// The metadata's bytes.
fn encode_meta(path: &Path, meta: &PartMeta) -> Result<Vec<u8>, PartError> {
    let bytes = bincode::serde::encode_to_vec(meta, bincode::config::standard()).map_err(|e| {
        PartError::Meta {
            path: path.to_path_buf(),
            detail: format!("cannot encode: {e}"),
        }
    })?;
    if bytes.len() > META_LIMIT {
        return Err(PartError::Meta {
            path: path.to_path_buf(),
            detail: format!("encodes to {} bytes, more than {META_LIMIT}", bytes.len()),
        });
    }
    Ok(bytes)
}

/// Writes one shard's part to `path` atomically (a temp file beside it,
/// fsynced, renamed over `path`, the folder fsynced; on any error nothing
/// new is left at `path`) and returns its size. The records are validated
/// against `meta` first with the reader's checks, so a part that was
/// written always reads back. The bytes depend only on the contents.
pub fn write_part(
    path: &Path,
    meta: &PartMeta,
    records: &FirstPassRecords,
) -> Result<u64, PartError> {
    validate(path, meta, records)?;
    let meta_bytes = encode_meta(path, meta)?;
    let pad = (align8(meta_bytes.len() as u64).unwrap_or(0) - meta_bytes.len() as u64) as usize;
    let cells: &[u8] = bytemuck::cast_slice(&records.cells);
    let full: &[u8] = bytemuck::cast_slice(&records.full);
    let partial: &[u8] = bytemuck::cast_slice(&records.partial);
    let size = layout_size(
        meta_bytes.len() as u64,
        records.cells.len() as u64,
        records.full.len() as u64,
        records.partial.len() as u64,
    )
    .ok_or_else(|| PartError::Corrupt {
        path: path.to_path_buf(),
        detail: "too large".into(),
    })?;
    let mut header = [0u8; HEADER];
    header[hdr::MAGIC..hdr::MAGIC + 8].copy_from_slice(&PART_MAGIC);
    header[hdr::VERSION..hdr::VERSION + 4].copy_from_slice(&PART_VERSION.to_le_bytes());
    header[hdr::ENDIAN..hdr::ENDIAN + 4].copy_from_slice(&ENDIAN_MARKER.to_le_bytes());
    for (at, v) in [
        (hdr::FILE_SIZE, size),
        (hdr::META_LEN, meta_bytes.len() as u64),
        (hdr::CELLS, records.cells.len() as u64),
        (hdr::FULL, records.full.len() as u64),
        (hdr::PARTIAL, records.partial.len() as u64),
    ] {
        header[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }
    let zeros = [0u8; RECORD_ALIGN as usize];
    let body: [&[u8]; 5] = [&meta_bytes, &zeros[..pad], cells, full, partial];
    let mut h = Xxh3::new();
    h.update(&header[..hdr::CHECKSUM]);
    for b in body {
        h.update(b);
    }
    header[hdr::CHECKSUM..].copy_from_slice(&h.digest().to_le_bytes());

    let io_err = |op: &'static str| {
        move |source: io::Error| PartError::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    };
    let file_name = path.file_name().ok_or_else(|| PartError::Io {
        path: path.to_path_buf(),
        op: "write shard part to",
        source: io::Error::new(io::ErrorKind::InvalidInput, "the path has no file name"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let (tmp, file) = create_temp(&dir, file_name).map_err(io_err("create a temp file beside"))?;
    let written = (|| -> io::Result<()> {
        let mut w = BufWriter::with_capacity(1 << 20, file);
        w.write_all(&header)?;
        for b in body {
            w.write_all(b)?;
        }
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err("write")(e));
    }
    if let Err(e) = sync_dir(&dir) {
        let _ = std::fs::remove_file(path);
        return Err(PartError::Io {
            path: dir,
            op: "fsync the folder of the new shard part",
            source: e,
        });
    }
    Ok(size)
}

/// Reads and validates the part at `path`: magic, version, endianness,
/// sizes, checksum, metadata, and every record against the metadata.
pub fn read_part(path: &Path) -> Result<Part, PartError> {
    let bytes = std::fs::read(path).map_err(|source| PartError::Io {
        path: path.to_path_buf(),
        op: "read",
        source,
    })?;
    parse(path, &bytes)
}

/// Reads and validates the part at `path` as [`read_part`] does, and keeps
/// only its metadata (checking a set of parts before loading them).
pub fn read_part_meta(path: &Path) -> Result<PartMeta, PartError> {
    read_part(path).map(|p| p.meta)
}

/// Validates and decodes the bytes of a part (`path` names it in errors).
pub fn parse(path: &Path, b: &[u8]) -> Result<Part, PartError> {
    let p = || path.to_path_buf();
    let truncated = |detail: String| PartError::Truncated { path: p(), detail };
    let corrupt = |detail: String| PartError::Corrupt { path: p(), detail };
    if b.is_empty() {
        return Err(truncated("empty file".into()));
    }
    let n = b.len().min(8);
    if b[..n] != PART_MAGIC[..n] {
        let detail = if b.starts_with(b"LLSCACHE") {
            "it is an lls cache; merge takes the parts `bake --shard` wrote"
        } else {
            "bad magic"
        };
        return Err(PartError::Foreign { path: p(), detail });
    }
    if b.len() < HEADER {
        return Err(truncated(format!(
            "{} bytes, shorter than the {HEADER}-byte header",
            b.len()
        )));
    }
    let version = le_u32(b, hdr::VERSION);
    if version > PART_VERSION {
        return Err(PartError::NewerVersion {
            path: p(),
            found: version,
        });
    }
    if version < PART_VERSION {
        return Err(PartError::UnsupportedVersion {
            path: p(),
            found: version,
        });
    }
    let endian = le_u32(b, hdr::ENDIAN);
    if endian != ENDIAN_MARKER {
        return Err(corrupt(format!("endianness marker {endian:#010x}")));
    }
    let size = le_u64(b, hdr::FILE_SIZE);
    if (b.len() as u64) < size {
        return Err(truncated(format!(
            "{} bytes, but the header says {size}",
            b.len()
        )));
    }
    if (b.len() as u64) > size {
        return Err(corrupt(format!(
            "{} bytes, longer than the {size} the header says",
            b.len()
        )));
    }
    let meta_len = le_u64(b, hdr::META_LEN);
    let (nc, nf, np) = (
        le_u64(b, hdr::CELLS),
        le_u64(b, hdr::FULL),
        le_u64(b, hdr::PARTIAL),
    );
    if meta_len > META_LIMIT as u64 {
        return Err(corrupt(format!("metadata of {meta_len} bytes")));
    }
    if layout_size(meta_len, nc, nf, np) != Some(size) {
        return Err(corrupt(format!(
            "{nc} cells, {nf} + {np} entries and {meta_len} bytes of metadata do not make {size} bytes"
        )));
    }
    let mut h = Xxh3::new();
    h.update(&b[..hdr::CHECKSUM]);
    h.update(&b[HEADER..]);
    if h.digest() != le_u64(b, hdr::CHECKSUM) {
        return Err(PartError::Checksum { path: p() });
    }
    // Sizes are checked: these ranges are inside the file.
    let meta_end = HEADER + meta_len as usize;
    let cells_at = HEADER + align8(meta_len).unwrap_or(0) as usize;
    let full_at = cells_at + nc as usize * size_of::<FirstPassCell>();
    let partial_at = full_at + nf as usize * size_of::<FullEntry>();
    let config = bincode::config::standard().with_limit::<META_LIMIT>();
    let (meta, used): (PartMeta, usize) =
        bincode::serde::decode_from_slice(&b[HEADER..meta_end], config).map_err(|e| {
            PartError::Meta {
                path: p(),
                detail: format!("does not decode: {e}"),
            }
        })?;
    if used as u64 != meta_len {
        return Err(PartError::Meta {
            path: p(),
            detail: format!("{} bytes left over after decoding", meta_len - used as u64),
        });
    }
    if b[meta_end..cells_at].iter().any(|&x| x != 0) {
        return Err(corrupt("non-zero padding after the metadata".into()));
    }
    let records = FirstPassRecords {
        cells: bytemuck::pod_collect_to_vec(&b[cells_at..full_at]),
        full: bytemuck::pod_collect_to_vec(&b[full_at..partial_at]),
        partial: bytemuck::pod_collect_to_vec(&b[partial_at..]),
    };
    validate(path, &meta, &records)?;
    Ok(Part {
        path: p(),
        meta,
        records,
    })
}

/// Checks that `parts` (path and metadata of each) are the shards of one
/// bake: the same program, scene, parameters, shard count, cells, VPLs and
/// inputs as the first, and every shard exactly once. The error names the
/// offending part (or the missing shard).
pub fn check_parts(parts: &[(PathBuf, PartMeta)]) -> Result<(), PartError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(PartError::NoParts);
    };
    let mut seen: Vec<Option<&Path>> = vec![None; first.shard_count as usize];
    for (path, m) in parts {
        if let Some(detail) = difference(first, m) {
            return Err(PartError::Mismatch {
                path: path.clone(),
                first: first_path.clone(),
                detail,
            });
        }
        // Same count as the first, and validated on read: the index is in
        // range.
        let slot = &mut seen[m.shard_index as usize];
        if let Some(other) = slot {
            return Err(PartError::Duplicate {
                path: path.clone(),
                other: other.to_path_buf(),
                index: m.shard_index,
                count: m.shard_count,
            });
        }
        *slot = Some(path);
    }
    if let Some(index) = seen.iter().position(Option::is_none) {
        return Err(PartError::Missing {
            index: index as u32,
            count: first.shard_count,
            given: parts.len(),
            first: first_path.clone(),
        });
    }
    Ok(())
}

/// How part `m` differs from `first` in what must be the same, if it does.
fn difference(first: &PartMeta, m: &PartMeta) -> Option<String> {
    if m.producer != first.producer {
        return Some(format!("made by {}, not {}", m.producer, first.producer));
    }
    if m.scene_hash != first.scene_hash || m.scene_name != first.scene_name {
        return Some(format!(
            "scene {} (hash {:016x}), not {} (hash {:016x})",
            m.scene_name, m.scene_hash, first.scene_name, first.scene_hash
        ));
    }
    for (k, v) in &first.params {
        match m.params.get(k) {
            Some(w) if w == v => {}
            Some(w) => return Some(format!("{k} {w}, not {v}")),
            None => return Some(format!("no {k}")),
        }
    }
    if let Some(k) = m.params.keys().find(|k| !first.params.contains_key(*k)) {
        return Some(format!("has {k}, which the first has not"));
    }
    if m.shard_count != first.shard_count {
        return Some(format!(
            "one of {} shards, not {}",
            m.shard_count, first.shard_count
        ));
    }
    if (m.cells, m.vpls, m.inputs_hash) != (first.cells, first.vpls, first.inputs_hash) {
        return Some(format!(
            "{} cells and {} VPLs (inputs {:016x}), not {} and {} ({:016x}): baked by a build that rounds differently?",
            m.cells, m.vpls, m.inputs_hash, first.cells, first.vpls, first.inputs_hash
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lls-part-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn meta(index: u32, count: u32) -> PartMeta {
        PartMeta {
            producer: "lls test".into(),
            scene_name: "box.obj".into(),
            scene_path: "/x/box.obj".into(),
            scene_hash: 7,
            params: [("--cells", "5"), ("--seed", "1")]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            shard_index: index,
            shard_count: count,
            cells: 5,
            vpls: 10,
            inputs_hash: 99,
            counters: [("shadow_rays".to_string(), 12u64)].into_iter().collect(),
        }
    }

    /// Shard `index` of `count` over 5 cells, each with a few entries.
    fn records(index: u32, count: u32) -> FirstPassRecords {
        let mut r = FirstPassRecords::default();
        for c in (index..5).step_by(count as usize) {
            r.cells.push(FirstPassCell {
                cell: c,
                n_full: 2,
                n_partial: 1,
                reserved: 0,
                info: CellInfo {
                    n_samples: 3,
                    radius: 0.5,
                    ..CellInfo::default()
                },
            });
            r.full.push(FullEntry {
                vpl: c,
                contribution: 1.5,
            });
            r.full.push(FullEntry {
                vpl: c + 2,
                contribution: 0.5,
            });
            r.partial.push(FirstPassPartial {
                vpl: 9,
                visible: 0.25,
            });
        }
        r
    }

    fn listing(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_part_reads_back_as_written_and_only_its_bytes_count() {
        let dir = scratch("roundtrip");
        let path = dir.join("a.part");
        let (m, r) = (meta(1, 2), records(1, 2));
        let size = write_part(&path, &m, &r).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len() as u64, size);
        assert_eq!(&bytes[..8], b"LLSSHARD");
        let back = read_part(&path).unwrap();
        assert_eq!(back.meta, m);
        assert_eq!(back.records, r);
        // The same contents give the same bytes; no temp file is left.
        write_part(&dir.join("b.part"), &m, &r).unwrap();
        assert_eq!(std::fs::read(dir.join("b.part")).unwrap(), bytes);
        assert_eq!(listing(&dir), ["a.part", "b.part"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn damaged_parts_fail_with_a_named_cause() {
        let dir = scratch("damage");
        let path = dir.join("a.part");
        write_part(&path, &meta(0, 2), &records(0, 2)).unwrap();
        let good = std::fs::read(&path).unwrap();
        let err = |b: &[u8]| parse(Path::new("x.part"), b).unwrap_err().to_string();
        assert_eq!(err(&[]), "x.part: truncated shard part: empty file");
        assert!(err(&good[..5]).starts_with("x.part: truncated shard part"));
        for cut in [40, 64, good.len() - 1] {
            assert!(
                err(&good[..cut]).contains("truncated"),
                "{}",
                err(&good[..cut])
            );
        }
        assert!(err(b"LLSCACHE and more").contains("it is an lls cache"));
        assert!(err(b"hello, world").ends_with("not an lls shard part (bad magic)"));
        let mut v = good.clone();
        v[hdr::VERSION] = PART_VERSION as u8 + 1;
        let newer = format!("version {} was written by a newer lls", PART_VERSION + 1);
        assert!(err(&v).contains(&newer));
        v[hdr::VERSION] = 0;
        let older = format!("format version 0, this build reads {PART_VERSION}");
        assert!(err(&v).contains(&older));
        // Every single-byte change past the version is caught.
        for i in 12..good.len() {
            let mut v = good.clone();
            v[i] ^= 0x10;
            let e = err(&v);
            assert!(e.starts_with("x.part: "), "byte {i}: {e}");
        }
        let mut long = good.clone();
        long.push(0);
        assert!(err(&long).contains("longer than"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn records_that_do_not_match_the_shard_are_refused_before_writing() {
        let dir = scratch("refuse");
        let path = dir.join("a.part");
        let m = meta(0, 2);
        let mut r = records(0, 2);
        r.cells[1].cell = 3;
        let e = write_part(&path, &m, &r).unwrap_err().to_string();
        assert!(e.contains("cell record 1 is cell 3, expected 2"), "{e}");
        let mut r = records(0, 2);
        r.full[1].vpl = 10;
        let e = write_part(&path, &m, &r).unwrap_err().to_string();
        assert!(e.contains("vpl index 10 out of range"), "{e}");
        let mut r = records(0, 2);
        r.full.swap(0, 1);
        let e = write_part(&path, &m, &r).unwrap_err().to_string();
        assert!(e.contains("out of order"), "{e}");
        let e = write_part(&path, &m, &records(1, 2))
            .unwrap_err()
            .to_string();
        assert!(e.contains("2 cells, but shard 0/2 of 5 cells has 3"), "{e}");
        assert_eq!(listing(&dir), Vec::<String>::new());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn parts_must_be_one_bake_each_shard_once() {
        let p = |s: &str| PathBuf::from(s);
        let set = |ms: Vec<PartMeta>| -> Vec<(PathBuf, PartMeta)> {
            ms.into_iter()
                .enumerate()
                .map(|(i, m)| (p(&format!("{i}.part")), m))
                .collect()
        };
        check_parts(&set(vec![meta(1, 3), meta(0, 3), meta(2, 3)])).unwrap();
        let err = |ms| check_parts(&set(ms)).unwrap_err().to_string();
        assert_eq!(
            err(vec![meta(0, 3), meta(2, 3)]),
            "shard 1/3 missing: no part given is shard 1 (of 2 given, the first 0.part)"
        );
        assert_eq!(
            err(vec![meta(0, 2), meta(1, 2), meta(1, 2)]),
            "2.part: shard 1/2 given twice (also 1.part)"
        );
        let mut other = meta(1, 2);
        other.params.insert("--cells".into(), "6".into());
        assert_eq!(
            err(vec![meta(0, 2), other]),
            "1.part: not from the same bake as 0.part: --cells 6, not 5"
        );
        let mut other = meta(1, 2);
        other.scene_hash = 8;
        assert!(
            err(vec![meta(0, 2), other])
                .starts_with("1.part: not from the same bake as 0.part: scene box.obj")
        );
        assert!(err(vec![meta(0, 2), meta(1, 3)]).contains("one of 3 shards, not 2"));
        let mut other = meta(1, 2);
        other.inputs_hash = 1;
        assert!(err(vec![meta(0, 2), other]).contains("rounds differently"));
        assert_eq!(
            check_parts(&[]).unwrap_err().to_string(),
            "no shard parts given"
        );
    }
}
