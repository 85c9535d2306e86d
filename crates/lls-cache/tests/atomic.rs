//! Atomic writes: failures leave nothing at the target and no temp files.

mod common;

use common::{scratch, synthetic};
use lls_cache::{Cache, CacheError, OpenOptions};

fn listing(dir: &std::path::Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn missing_directory_fails_cleanly() {
    let dir = scratch("missingdir");
    let path = dir.join("no").join("such").join("c.llsc");
    let err = synthetic(1).write(&path).unwrap_err();
    assert!(matches!(err, CacheError::Io { .. }), "{err}");
    assert!(err.to_string().contains("c.llsc"), "{err}");
    assert!(!path.exists());
    assert_eq!(listing(&dir), Vec::<String>::new());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn parent_that_is_a_file_fails_cleanly() {
    let dir = scratch("parentfile");
    let parent = dir.join("plain");
    std::fs::write(&parent, b"x").unwrap();
    let path = parent.join("c.llsc");
    let err = synthetic(1).write(&path).unwrap_err();
    assert!(matches!(err, CacheError::Io { .. }), "{err}");
    assert_eq!(std::fs::read(&parent).unwrap(), b"x");
    assert_eq!(listing(&dir), ["plain"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn target_that_is_a_directory_fails_after_writing_and_cleans_up() {
    // Everything is written and fsynced, then the rename over a non-empty
    // directory fails: the temp file must go.
    let dir = scratch("targetdir");
    let target = dir.join("c.llsc");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep"), b"k").unwrap();
    let err = synthetic(2).write(&target).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::Io {
                op: "rename temp file over",
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(listing(&dir), ["c.llsc"]);
    assert_eq!(listing(&target), ["keep"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[cfg(target_os = "linux")]
#[test]
fn unwritable_directory_fails_cleanly() {
    // /proc/self accepts no new files, even for root.
    let path = std::path::Path::new("/proc/self/lls-cache-test.llsc");
    let err = synthetic(1).write(path).unwrap_err();
    assert!(matches!(err, CacheError::Io { .. }), "{err}");
    assert!(!path.exists());
}

#[cfg(unix)]
#[test]
fn read_only_directory_fails_or_writes_cleanly() {
    use std::os::unix::fs::PermissionsExt;
    let dir = scratch("readonly");
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o555)).unwrap();
    let path = dir.join("c.llsc");
    let res = synthetic(1).write(&path);
    // Root ignores the mode bits; either way no temp file may be left.
    let can_write = std::fs::File::create(dir.join("probe")).is_ok();
    let _ = std::fs::remove_file(dir.join("probe"));
    if can_write {
        assert!(res.is_ok());
        assert_eq!(listing(&dir), ["c.llsc"]);
        assert!(Cache::open(&path, &OpenOptions::default()).is_ok());
    } else {
        assert!(matches!(res, Err(CacheError::Io { .. })));
        assert_eq!(listing(&dir), Vec::<String>::new());
    }
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn overwrite_replaces_and_an_open_map_keeps_the_old_contents() {
    let dir = scratch("overwrite");
    let path = dir.join("c.llsc");
    let a = synthetic(1);
    let b = synthetic(2);
    a.write(&path).unwrap();
    let old = Cache::open(&path, &OpenOptions::default()).unwrap();
    b.write(&path).unwrap();
    // The rename left the mapped inode intact.
    assert_eq!(old.baked().vpls, &a.vpls[..]);
    let new = Cache::open(&path, &OpenOptions::default()).unwrap();
    assert_eq!(new.baked().vpls, &b.vpls[..]);
    assert_eq!(listing(&dir), ["c.llsc"]);
    // A relative path (no directory part) works too.
    let rel = std::path::Path::new("lls-cache-relative-test.llsc");
    let cwd_dir = scratch("relative");
    std::env::set_current_dir(&cwd_dir).unwrap();
    a.write(rel).unwrap();
    assert!(Cache::open(rel, &OpenOptions::default()).is_ok());
    assert_eq!(listing(&cwd_dir), ["lls-cache-relative-test.llsc"]);
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&cwd_dir).unwrap();
}
