//! The atomic cache writer.

use std::ffi::OsString;
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::format::{
    ALIGN, ENDIAN_MARKER, ENTRY_SIZE, HEADER_SIZE, MAGIC, N_SECTIONS, NAME_LEN, SECTIONS, align_up,
    array_bytes, ent, hdr, header_checksum, put_u32, put_u64, section_checksum,
};
use crate::validate::validate_contents;
use crate::{Baked, CacheError, CacheMeta, FORMAT_VERSION};

/// The points of a write at which the test hook may inject a failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Stage {
    /// The temp file has been created.
    Created,
    /// Section `i` (and what precedes it) has been handed to the writer.
    Section(usize),
    /// The temp file has been flushed and fsynced.
    Synced,
    /// The temp file has been renamed over the target.
    Renamed,
}

/// Writes `meta` and the arrays of `baked` to `path` atomically and returns
/// the file size in bytes.
///
/// The arrays are validated first with the same record checks
/// [`Cache::open`](crate::Cache::open) performs, so a cache that was written
/// always opens. The bytes go to a uniquely named temp file in the target's
/// directory, which is flushed and fsynced, renamed over `path`, and then the
/// directory is fsynced. On any error the temp file is removed and nothing
/// new is left at `path` (a previous file there survives every failure
/// before the rename). The output bytes depend only on `contents`: no
/// timestamps, no temp names.
pub fn write_cache(path: &Path, meta: &CacheMeta, baked: &Baked) -> Result<u64, CacheError> {
    write_with_hook(path, meta, baked, &mut |_| Ok(()))
}

/// [`write_cache`] with a hook called at each [`Stage`]; an error from the
/// hook is treated like an I/O error at that point.
pub(crate) fn write_with_hook(
    path: &Path,
    meta: &CacheMeta,
    baked: &Baked,
    hook: &mut dyn FnMut(Stage) -> io::Result<()>,
) -> Result<u64, CacheError> {
    let bytes = encode(path, meta, baked)?;
    let file_size = bytes.file_size;
    let io_err = |op: &'static str| {
        move |source: io::Error| CacheError::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    };

    let file_name = path.file_name().ok_or_else(|| CacheError::Io {
        path: path.to_path_buf(),
        op: "write cache to",
        source: io::Error::new(io::ErrorKind::InvalidInput, "the path has no file name"),
    })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };

    let (tmp_path, file) =
        create_temp(&dir, file_name).map_err(io_err("create a temp file beside"))?;
    let written = (|| -> Result<(), CacheError> {
        hook(Stage::Created).map_err(io_err("write temp file for"))?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        bytes
            .write_to(&mut w, hook)
            .map_err(io_err("write temp file for"))?;
        let file = w
            .into_inner()
            .map_err(|e| io_err("write temp file for")(e.into_error()))?;
        file.sync_all().map_err(io_err("fsync temp file for"))?;
        drop(file);
        hook(Stage::Synced).map_err(io_err("fsync temp file for"))?;
        std::fs::rename(&tmp_path, path).map_err(io_err("rename temp file over"))
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp_path);
        return Err(e);
    }

    // The rename happened: make it durable. If that fails the caller is told,
    // and, as promised, nothing is left at `path`.
    let synced = hook(Stage::Renamed).and_then(|()| sync_dir(&dir));
    if let Err(source) = synced {
        let _ = std::fs::remove_file(path);
        return Err(CacheError::Io {
            path: dir,
            op: "fsync directory of the new cache",
            source,
        });
    }
    Ok(file_size)
}

/// Creates a new, uniquely named temp file in `dir`.
pub(crate) fn create_temp(dir: &Path, file_name: &std::ffi::OsStr) -> io::Result<(PathBuf, File)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let pid = std::process::id();
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let mut name = OsString::from(".");
        name.push(file_name);
        name.push(format!(".{pid}.{n}.tmp"));
        let tmp = dir.join(name);
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < u64::MAX => continue,
            Err(e) => return Err(e),
        }
    }
}

/// Fsyncs a directory so a rename in it is durable.
#[cfg(unix)]
pub(crate) fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Directories cannot be opened for fsync here; the rename is as durable as
/// the platform makes it.
#[cfg(not(unix))]
pub(crate) fn sync_dir(_dir: &Path) -> io::Result<()> {
    Ok(())
}

/// A cache encoded in memory except for the (borrowed) record arrays.
pub(crate) struct Encoded<'a> {
    /// The 64-byte header.
    header: [u8; HEADER_SIZE],
    /// The section table.
    table: Vec<u8>,
    /// Every section's offset and bytes, in file order; the first is the
    /// metadata, which `meta` owns.
    sections: Vec<(u64, Section<'a>)>,
    /// The encoded metadata.
    meta: Vec<u8>,
    /// Total size of the file.
    pub(crate) file_size: u64,
}

/// Where a section's bytes live.
#[derive(Clone, Copy)]
enum Section<'a> {
    /// The encoded metadata.
    Meta,
    /// A borrowed record array.
    Array(&'a [u8]),
}

/// Validates `baked` and lays it out with `meta`.
pub(crate) fn encode<'a>(
    path: &Path,
    meta: &CacheMeta,
    baked: &Baked<'a>,
) -> Result<Encoded<'a>, CacheError> {
    validate_contents(path, baked)?;
    let meta = crate::meta::encode(path, meta, &baked.frame)?;
    Ok(Encoded::build(meta, array_bytes(baked)))
}

impl<'a> Encoded<'a> {
    fn build(meta: Vec<u8>, arrays: [&'a [u8]; N_SECTIONS - 1]) -> Encoded<'a> {
        let table_len = N_SECTIONS * ENTRY_SIZE;
        let mut table = vec![0u8; table_len];
        let mut sections = Vec::with_capacity(N_SECTIONS);
        // In-memory slice lengths fit in u64 and their sum cannot overflow it
        // on any real address space, so plain arithmetic is exact here.
        let mut at = (HEADER_SIZE + table_len) as u64;
        let all = std::iter::once((Section::Meta, meta.as_slice()))
            .chain(arrays.into_iter().map(|a| (Section::Array(a), a)));
        for (i, (section, bytes)) in all.enumerate() {
            let (name, elem) = SECTIONS[i];
            let mut e = [0u8; ENTRY_SIZE];
            e[ent::NAME..ent::NAME + name.len()].copy_from_slice(name.as_bytes());
            debug_assert!(name.len() <= NAME_LEN);
            put_u64(&mut e, ent::OFFSET, at);
            put_u64(&mut e, ent::LENGTH, bytes.len() as u64);
            put_u64(&mut e, ent::COUNT, bytes.len() as u64 / u64::from(elem));
            put_u32(&mut e, ent::ELEM_SIZE, elem);
            put_u64(&mut e, ent::CHECKSUM, section_checksum(bytes));
            table[i * ENTRY_SIZE..(i + 1) * ENTRY_SIZE].copy_from_slice(&e);
            sections.push((at, section));
            at = align_up(at + bytes.len() as u64).unwrap_or(u64::MAX);
        }
        let file_size = at;
        let mut header = [0u8; HEADER_SIZE];
        header[hdr::MAGIC..hdr::MAGIC + 8].copy_from_slice(&MAGIC);
        put_u32(&mut header, hdr::VERSION, FORMAT_VERSION);
        put_u32(&mut header, hdr::ENDIAN, ENDIAN_MARKER);
        put_u32(&mut header, hdr::HEADER_SIZE, HEADER_SIZE as u32);
        put_u32(&mut header, hdr::ENTRY_SIZE, ENTRY_SIZE as u32);
        put_u32(&mut header, hdr::SECTION_COUNT, N_SECTIONS as u32);
        put_u64(&mut header, hdr::FILE_SIZE, file_size);
        put_u64(&mut header, hdr::TABLE_OFFSET, HEADER_SIZE as u64);
        let sum = header_checksum(&header, &table);
        put_u64(&mut header, hdr::CHECKSUM, sum);
        Encoded {
            header,
            table,
            sections,
            meta,
            file_size,
        }
    }

    /// Writes the whole file, zero padding included, calling `hook` after
    /// each section.
    pub(crate) fn write_to(
        &self,
        w: &mut impl Write,
        hook: &mut dyn FnMut(Stage) -> io::Result<()>,
    ) -> io::Result<()> {
        const ZEROS: [u8; ALIGN as usize] = [0; ALIGN as usize];
        w.write_all(&self.header)?;
        w.write_all(&self.table)?;
        let mut at = (HEADER_SIZE + self.table.len()) as u64;
        for (i, &(offset, section)) in self.sections.iter().enumerate() {
            let pad = offset - at;
            w.write_all(&ZEROS[..pad as usize])?;
            let bytes = match section {
                Section::Meta => self.meta.as_slice(),
                Section::Array(a) => a,
            };
            w.write_all(bytes)?;
            at = offset + bytes.len() as u64;
            hook(Stage::Section(i))?;
        }
        w.write_all(&ZEROS[..(self.file_size - at) as usize])?;
        Ok(())
    }

    /// The whole file as one buffer.
    #[cfg(test)]
    pub(crate) fn to_vec(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(self.file_size as usize);
        // Writing to a Vec cannot fail.
        let _ = self.write_to(&mut v, &mut |_| Ok(()));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Cache, CacheMeta, OpenOptions};
    use lls_core::records::{CellInfo, KdNode, Material, Ssp, Triangle};

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("lls-cache-unit-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn meta() -> CacheMeta {
        CacheMeta {
            producer: "test".into(),
            scene_name: "box.obj".into(),
            scene_hash: 42,
            seed: 1,
            light_paths: 10,
            max_bounces: 2,
            cells: 1,
            cell_samples: 4,
            cut_error: 0.0,
            stats: Default::default(),
        }
    }

    struct Arrays {
        meta: CacheMeta,
        tris: Vec<Triangle>,
        mats: Vec<Material>,
        ssps: Vec<Ssp>,
        kd: Vec<KdNode>,
        cells: Vec<CellInfo>,
        far: Vec<lls_core::records::CellFar>,
        seen: Vec<f64>,
    }

    fn arrays(n_tri: usize) -> Arrays {
        Arrays {
            meta: meta(),
            tris: vec![Triangle::default(); n_tri],
            mats: vec![Material::default()],
            ssps: vec![Ssp::default()],
            kd: vec![KdNode { ssp: 0, axis: 3 }],
            cells: vec![CellInfo::default()],
            far: vec![lls_core::records::CellFar::default()],
            seen: vec![0.0],
        }
    }

    fn contents<'a>(a: &'a Arrays, tri_material: &'a [u32]) -> Baked<'a> {
        Baked {
            triangles: &a.tris,
            tri_material,
            materials: &a.mats,
            bvh_nodes: &[],
            bvh_tris: &[],
            emitters: &[],
            vpls: &[],
            ssps: &a.ssps,
            kd_nodes: &a.kd,
            cells: &a.cells,
            cut_aggregates: &[],
            cell_cuts: &[],
            cell_partials: &[],
            cell_emitters: &[],
            cell_far: &a.far,
            partial_blocks: &[],
            partial_within: &[],
            cell_seen: &a.seen,
            emitter_groups: &[],
            partial_bases: &[],
            partial_wide: &[],
            frame: crate::BakedFrame {
                rule: lls_core::cells::CellRule {
                    normal_cos: 0.5,
                    plane_slope: 0.25,
                    max_dist: 0.75,
                },
                cell_reach: 1.5,
                scene_center: [0.0; 3],
                scene_radius: 1.0,
                fallback_clamp: 0.05,
                fallback_light_clamp: 0.02,
                direct_from_emitters: false,
            },
        }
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
    fn encoded_bytes_equal_the_file_and_reopen() {
        let a = arrays(3);
        let tm = [0u32; 3];
        let c = contents(&a, &tm);
        let dir = scratch("enc");
        let path = dir.join("x.llsc");
        let size = write_cache(&path, &a.meta, &c).unwrap();
        let bytes = encode(&path, &a.meta, &c).unwrap().to_vec();
        assert_eq!(bytes.len() as u64, size);
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        assert_eq!(size % ALIGN, 0);
        let back = Cache::from_bytes(&bytes, &OpenOptions::default()).unwrap();
        assert_eq!(back.baked().triangles.len(), 3);
        assert_eq!(listing(&dir), ["x.llsc"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A failure injected at every stage leaves no temp file, and the old
    /// cache at the target survives every failure before the rename.
    #[test]
    fn injected_failures_leave_nothing_behind() {
        let dir = scratch("faults");
        let path = dir.join("c.llsc");
        let old = arrays(1);
        let old_tm = [0u32];
        write_cache(&path, &old.meta, &contents(&old, &old_tm)).unwrap();
        let old_bytes = std::fs::read(&path).unwrap();

        let new = arrays(5);
        let new_tm = [0u32; 5];
        let stages = [Stage::Created, Stage::Synced, Stage::Renamed]
            .into_iter()
            .chain((0..N_SECTIONS).map(Stage::Section));
        for fail_at in stages {
            let mut seen = Vec::new();
            let err = write_with_hook(&path, &new.meta, &contents(&new, &new_tm), &mut |s| {
                seen.push(s);
                if s == fail_at {
                    Err(io::Error::other("injected"))
                } else {
                    Ok(())
                }
            })
            .unwrap_err();
            assert!(seen.contains(&fail_at));
            assert!(matches!(err, CacheError::Io { .. }), "{err}");
            assert!(err.to_string().contains("injected"), "{err}");
            if fail_at == Stage::Renamed {
                // The rename happened but could not be made durable: the
                // promise is that nothing is left at the target.
                assert_eq!(listing(&dir), Vec::<String>::new());
                write_cache(&path, &old.meta, &contents(&old, &old_tm)).unwrap();
            } else {
                assert_eq!(listing(&dir), ["c.llsc"], "failure at {fail_at:?}");
                assert_eq!(std::fs::read(&path).unwrap(), old_bytes);
            }
        }
        // Without a failure the new cache replaces the old one.
        write_with_hook(&path, &new.meta, &contents(&new, &new_tm), &mut |_| Ok(())).unwrap();
        assert_eq!(listing(&dir), ["c.llsc"]);
        let c = Cache::open(&path, &OpenOptions::default()).unwrap();
        assert_eq!(c.baked().triangles.len(), 5);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn invalid_contents_are_refused_before_any_file_exists() {
        let dir = scratch("refuse");
        let path = dir.join("c.llsc");
        let a = arrays(2);
        let tm = [0u32, 1];
        let err = write_cache(&path, &a.meta, &contents(&a, &tm)).unwrap_err();
        assert!(
            err.to_string()
                .ends_with("material index 1 out of range in tri_material[1] (`materials` has 1)"),
            "{err}"
        );
        assert_eq!(listing(&dir), Vec::<String>::new());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
