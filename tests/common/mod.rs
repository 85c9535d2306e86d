//! Helpers shared by the end-to-end tests: run the real binaries, and check
//! every image any test renders for NaN, Inf and negative values.

#![allow(dead_code, reason = "each test binary uses a different subset")]

use lls_core::image::Image;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = root().join("target").join("e2e").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create scratch folder");
    d
}

/// Runs `bake` with `args`.
pub fn bake(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bake"))
        .args(args)
        .output()
        .expect("run bake")
}

/// Runs `render` with `args`.
pub fn render(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_render"))
        .args(args)
        .output()
        .expect("run render")
}

/// Asserts a run succeeded, showing its output otherwise.
pub fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "failed ({:?}):\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Asserts a run failed cleanly: exit code 1 (not a panic's 101), a single
/// `error:` line on stderr that contains `needle`.
pub fn fails_with(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "exit code; stderr: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line expected: {err}");
    assert!(
        lines[0].to_lowercase().contains(&needle.to_lowercase()),
        "error should mention {needle:?}: {err}"
    );
}

/// Reads an EXR a test rendered, asserting no pixel is NaN, Inf or negative:
/// the one place every rendered image of the suite is checked.
pub fn read_image(p: &Path) -> Image {
    let img = Image::read_exr(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(
        img.is_finite_nonneg(),
        "{}: NaN, Inf or negative pixel",
        p.display()
    );
    img
}

/// Reads a stats JSON file.
pub fn read_json(p: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// `s` as a path argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The `error:` line of a failed run if it says its cause twice, as in
/// `a.json: cannot read: No such file (os error 2): No such file (os error
/// 2)`: some `": "` splits it into a head that ends with the tail (of at
/// least 8 characters). `None` when the message says it once.
pub fn repeated_cause(o: &Output) -> Option<String> {
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err.lines().find(|l| l.contains("error:"))?;
    let msg = line.split_once("error: ").map_or(line, |(_, m)| m);
    let repeated = msg.match_indices(": ").any(|(i, _)| {
        let (head, tail) = (&msg[..i], &msg[i + 2..]);
        tail.len() >= 8 && head.ends_with(tail)
    });
    repeated.then(|| line.to_string())
}
