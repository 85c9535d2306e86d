//! # lls-cache
//!
//! The precompute cache that `bake` writes and `render` maps: the only crate
//! that knows its byte layout (the contract is `cache-format.md` at the
//! repository root).
//!
//! - [`write_cache`] lays the arrays of a [`Baked`] view out as 64-byte
//!   aligned little-endian sections behind a checksummed header and section
//!   table, with the [`CacheMeta`] beside them, and writes the file
//!   atomically.
//! - [`Cache::open`] memory-maps a cache, validates everything a later
//!   consumer indexes with (structure, checksums, counts, every stored index),
//!   and then hands the arrays back in place as a [`Baked`] view
//!   ([`Cache::baked`]), without copying.
//!
//! - [`write_part`] and [`read_part`] do the same for a sharded bake's
//!   *partial files* (one shard's first-pass light sets,
//!   `docs/shard-format.md`), and [`check_parts`] checks that a set of
//!   them is the shards of one bake.
//!
//! After a successful open, indexing one array with an index stored in
//! another (for example `vpls[cell_entries[i].vpl]`) cannot go out of range;
//! see [`Cache::open`] for the full list of guarantees.
#![deny(missing_docs)]
#![deny(unsafe_code)]

#[cfg(not(target_endian = "little"))]
compile_error!(
    "lls-cache stores and maps raw little-endian arrays; big-endian targets are not supported"
);

mod format;
mod meta;
mod mmap;
mod part;
mod read;
mod validate;
mod write;

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

pub use part::{
    PART_VERSION, Part, PartError, PartMeta, check_parts, read_part, read_part_meta, write_part,
};
pub use read::Cache;
pub use write::write_cache;

pub use lls_core::baked::{Baked, BakedFrame};

/// The cache format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 14;

/// Where a cache comes from: the program, scene and bake parameters that
/// made it, and the bake's deterministic summary figures. Stored, together
/// with the [`Baked::frame`], bincode-2 encoded (serde) in the `meta`
/// section (its field order is in `cache-format.md`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CacheMeta {
    /// The program that wrote the cache, e.g. `"lls 0.1.0"`.
    pub producer: String,
    /// File name of the OBJ the cache was baked from.
    pub scene_name: String,
    /// Content hash of all scene files (OBJ and MTLs), see [`hash_files`].
    pub scene_hash: u64,
    /// The bake's random seed.
    pub seed: u64,
    /// Number of light paths traced.
    pub light_paths: u64,
    /// Longest light path, in bounces.
    pub max_bounces: u32,
    /// Number of cells requested.
    pub cells: u32,
    /// Visibility sample points per cell.
    pub cell_samples: u32,
    /// The cut error bound the cells' cuts were built with (0: exact, every
    /// fully visible VPL its own entry).
    pub cut_error: f32,
    /// Bake summary figures: counts and shares, never timings (a
    /// `BTreeMap`, so the encoding is deterministic).
    pub stats: BTreeMap<String, f64>,
}

/// How [`Cache::open`] validates.
#[derive(Clone, Debug)]
pub struct OpenOptions {
    /// Verify the xxh3 checksum of every section and that all padding is
    /// zero (reads the whole file once). Default: `true`. Structural and index
    /// validation happen either way.
    pub verify_checksums: bool,
    /// When set, a cache whose [`CacheMeta::scene_hash`] differs is refused
    /// with [`CacheError::Stale`].
    pub expected_scene_hash: Option<u64>,
}

impl Default for OpenOptions {
    fn default() -> Self {
        OpenOptions {
            verify_checksums: true,
            expected_scene_hash: None,
        }
    }
}

/// One entry of the section table (see [`Cache::sections`] and
/// [`Cache::describe`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SectionInfo {
    /// Section name, e.g. `"vpls"`.
    pub name: String,
    /// Offset of the section's first byte in the file.
    pub offset: u64,
    /// Length in bytes.
    pub length: u64,
    /// Size of one element in bytes (1 for the metadata).
    pub element_size: u32,
    /// Number of elements.
    pub count: u64,
    /// xxh3-64 of the section's bytes.
    pub checksum: u64,
}

/// Everything that can go wrong writing, opening or hashing; the Display of
/// each is one line naming the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CacheError {
    /// An operating-system call failed.
    #[error("{}: cannot {op}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// What was being done, e.g. `"open"`, `"rename temp file over"`.
        op: &'static str,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file has no bytes at all.
    #[error("{}: empty file", path.display())]
    Empty {
        /// The file concerned.
        path: PathBuf,
    },
    /// The file does not start with the cache magic.
    #[error("{}: not an lls cache (bad magic)", path.display())]
    BadMagic {
        /// The file concerned.
        path: PathBuf,
    },
    /// The cache was written by a newer lls.
    #[error("{}: format version {found} was written by a newer lls; this build reads {supported}", path.display())]
    NewerVersion {
        /// The file concerned.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// [`FORMAT_VERSION`].
        supported: u32,
    },
    /// The cache has an older, no longer supported version.
    #[error("{}: format version {found}, this build reads {supported}: bake it again", path.display())]
    UnsupportedVersion {
        /// The file concerned.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// [`FORMAT_VERSION`].
        supported: u32,
    },
    /// The cache was written on a big-endian machine.
    #[error("{}: endianness marker {marker:#010x}: written big-endian, this build reads little-endian caches", path.display())]
    WrongEndian {
        /// The file concerned.
        path: PathBuf,
        /// The marker as read.
        marker: u32,
    },
    /// The header or section table does not match its checksum.
    #[error("{}: header checksum mismatch (header or section table damaged)", path.display())]
    HeaderChecksum {
        /// The file concerned.
        path: PathBuf,
    },
    /// The file is shorter than its header or a section says.
    #[error("{}: truncated: {detail}", path.display())]
    Truncated {
        /// The file concerned.
        path: PathBuf,
        /// Which part is cut off, e.g. "section `vpls` ends at 123456 but file is 1000 bytes".
        detail: String,
    },
    /// The header or section table is malformed (bad field, overlap, misalignment, padding).
    #[error("{}: corrupt: {detail}", path.display())]
    Corrupt {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A section the format requires is not in the table.
    #[error("{}: required section `{section}` is missing", path.display())]
    MissingSection {
        /// The file concerned.
        path: PathBuf,
        /// The missing section.
        section: &'static str,
    },
    /// A section appears more than once in the table.
    #[error("{}: section `{section}` appears more than once", path.display())]
    DuplicateSection {
        /// The file concerned.
        path: PathBuf,
        /// The repeated section.
        section: &'static str,
    },
    /// A section's element size is not the size of its record type.
    #[error("{}: section `{section}` has element size {found}, this build expects {expected}", path.display())]
    ElementSize {
        /// The file concerned.
        path: PathBuf,
        /// The section.
        section: &'static str,
        /// Element size in the table.
        found: u32,
        /// Size of the record type.
        expected: u32,
    },
    /// A section's bytes do not match its checksum.
    #[error("{}: checksum mismatch in section `{section}`", path.display())]
    Checksum {
        /// The file concerned.
        path: PathBuf,
        /// The damaged section.
        section: String,
    },
    /// The metadata section does not decode (or cannot be encoded, on write).
    #[error("{}: metadata: {detail}", path.display())]
    Meta {
        /// The file concerned.
        path: PathBuf,
        /// The decoder's complaint.
        detail: String,
    },
    /// The cache was baked from different scene files.
    #[error("{}: stale: scene hash differs (cache baked from a different {scene_name})", path.display())]
    Stale {
        /// The file concerned.
        path: PathBuf,
        /// The scene name stored in the cache.
        scene_name: String,
        /// The hash the caller expected.
        expected: u64,
        /// The hash stored in the cache.
        found: u64,
    },
    /// Two sections whose counts must agree do not.
    #[error("{}: section `{a}` count {a_count} but `{b}` count {b_count}", path.display())]
    CountMismatch {
        /// The file concerned.
        path: PathBuf,
        /// First section.
        a: &'static str,
        /// Its count.
        a_count: u64,
        /// Second section.
        b: &'static str,
        /// Its count.
        b_count: u64,
    },
    /// A stored index points past the end of the array it indexes.
    #[error("{}: {field} {value} out of range in {section}[{index}] (`{target}` has {limit})", path.display())]
    IndexOutOfRange {
        /// The file concerned.
        path: PathBuf,
        /// Section of the record holding the index.
        section: &'static str,
        /// Position of that record.
        index: u64,
        /// Which index, e.g. `"vpl index"`.
        field: &'static str,
        /// The stored value.
        value: u64,
        /// The section it indexes.
        target: &'static str,
        /// That section's count.
        limit: u64,
    },
    /// A record holds a value outside its domain (a NaN or infinity, an
    /// unknown kind or axis).
    #[error("{}: bad record {section}[{index}]: {detail}", path.display())]
    BadRecord {
        /// The file concerned.
        path: PathBuf,
        /// The section.
        section: &'static str,
        /// Position of the record.
        index: u64,
        /// What is wrong.
        detail: String,
    },
}

/// xxh3-64 over the bytes of the files in order, each prefixed by its length
/// as a little-endian `u64`: the content hash of a scene (OBJ, then its MTLs).
///
/// Reordering, renaming or moving bytes between files changes the hash.
pub fn hash_files(paths: &[PathBuf]) -> Result<u64, CacheError> {
    let mut hasher = xxhash_rust::xxh3::Xxh3::new();
    for path in paths {
        let io = |op, source| CacheError::Io {
            path: path.clone(),
            op,
            source,
        };
        let mut file = std::fs::File::open(path).map_err(|e| io("open", e))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(|e| io("read", e))?;
        hasher.update(&(bytes.len() as u64).to_le_bytes());
        hasher.update(&bytes);
    }
    Ok(hasher.digest())
}

/// Display helper for the path of an in-memory cache.
pub(crate) fn memory_path() -> &'static Path {
    Path::new("<memory>")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lls-cache-lib-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn hash_files_depends_on_content_order_and_boundaries() {
        let dir = tmp_dir("hash");
        let a = dir.join("a");
        let b = dir.join("b");
        std::fs::write(&a, b"abc").unwrap();
        std::fs::write(&b, b"def").unwrap();
        let ab = hash_files(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(ab, hash_files(&[a.clone(), b.clone()]).unwrap());
        assert_ne!(ab, hash_files(&[b.clone(), a.clone()]).unwrap());
        // Moving a byte across the file boundary changes the hash.
        std::fs::write(&a, b"abcd").unwrap();
        std::fs::write(&b, b"ef").unwrap();
        assert_ne!(ab, hash_files(&[a.clone(), b.clone()]).unwrap());
        // The hash is the documented one: length-prefixed xxh3-64.
        let mut expect = Vec::new();
        expect.extend_from_slice(&4u64.to_le_bytes());
        expect.extend_from_slice(b"abcd");
        expect.extend_from_slice(&2u64.to_le_bytes());
        expect.extend_from_slice(b"ef");
        assert_eq!(
            hash_files(&[a, b]).unwrap(),
            xxhash_rust::xxh3::xxh3_64(&expect)
        );
        let missing = hash_files(&[dir.join("missing")]).unwrap_err();
        assert!(
            matches!(missing, CacheError::Io { op: "open", .. }),
            "{missing}"
        );
        assert!(missing.to_string().contains("missing"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cache_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Cache>();
        check::<CacheError>();
    }

    #[test]
    fn open_options_default_verifies() {
        let o = OpenOptions::default();
        assert!(o.verify_checksums);
        assert_eq!(o.expected_scene_hash, None);
    }
}
