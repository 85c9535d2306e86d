//! Bad input through the real binaries: a corpus of broken OBJ/MTL files
//! for `bake`, damaged caches for `render`, broken camera and path files,
//! and a bake killed (SIGKILL) or starved of disk (RLIMIT_FSIZE). Every
//! case must end with exit code 1 (never a panic's 101), exactly one
//! `error:` line naming the file (and line, where there is one), and no
//! cache left behind.

mod common;

use common::*;
use lls_cache::{Cache, OpenOptions};
use std::path::{Path, PathBuf};
use std::process::Command;

const CORNELL: &str = "scenes/cornell-box/cornell.obj";
const CORNELL_CAM: &str = "scenes/cornell-box/camera.json";
const OFFICE: &str = "scenes/office-floor/office-floor.obj";

fn path(rel: &str) -> PathBuf {
    root().join(rel)
}

/// A quick Cornell cache in `dir`.
fn small_cache(dir: &Path) -> PathBuf {
    let c = dir.join("good.llsc");
    ok(&bake(&[
        s(&path(CORNELL)),
        "-o",
        s(&c),
        "--light-paths",
        "64",
        "--cells",
        "256",
        "--cell-samples",
        "8",
    ]));
    c
}

/// Counter-based 64-bit hash of `i` (SplitMix64: the project's mixer over
/// `i` plus the golden-ratio increment).
fn mix(i: u64) -> u64 {
    lls_core::sampling::mix64(i.wrapping_add(0x9e37_79b9_7f4a_7c15))
}

/// Bakes `scene` and asserts a clean failure mentioning `needle` and that no
/// cache was written.
fn bake_fails(dir: &Path, scene: &Path, needle: &str) -> String {
    let out = dir.join("x.llsc");
    let o = bake(&[
        s(scene),
        "-o",
        s(&out),
        "--light-paths",
        "16",
        "--cells",
        "64",
    ]);
    fails_with(&o, needle);
    assert_eq!(repeated_cause(&o), None);
    assert!(!out.exists(), "a failed bake left {}", out.display());
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn broken_scenes_fail_cleanly_naming_file_and_line() {
    let d = scratch("bad-obj");
    let cornell = std::fs::read_to_string(path(CORNELL)).unwrap();
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    let w = |name: &str, bytes: &[u8]| -> PathBuf {
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };

    // Garbage bytes (a counter-based byte soup, invalid UTF-8 on line 1).
    let soup: Vec<u8> = (0..4096u64).map(|i| (mix(i) >> 56) as u8).collect();
    let mut garbage = vec![0xffu8];
    garbage.extend_from_slice(&soup);
    bake_fails(
        &d,
        &w("garbage.obj", &garbage),
        "garbage.obj:1: not valid UTF-8",
    );
    // Printable garbage: no statement it knows, so no faces.
    bake_fails(
        &d,
        &w("junk.obj", b"%%% @@@ !!!\nhello world\n42\n"),
        "junk.obj: empty scene",
    );
    // Truncated mid-line: a vertex with two coordinates (line 6 of the
    // Cornell OBJ is `v 552.8 0 0`), and a face cut to two vertices.
    let cut = cornell.find("v 552.8 0 0").unwrap() + "v 552.8 0".len();
    bake_fails(
        &d,
        &w("cut_v.obj", &cornell.as_bytes()[..cut]),
        "cut_v.obj:6",
    );
    let cut = cornell.find("f 1 2 3 4").unwrap() + "f 1 2".len();
    bake_fails(
        &d,
        &w("cut_f.obj", &cornell.as_bytes()[..cut]),
        "cut_f.obj:10",
    );
    // Huge and negative indices.
    bake_fails(
        &d,
        &w("huge.obj", format!("{tri}f 1 2 99999999999\n").as_bytes()),
        "huge.obj:4",
    );
    bake_fails(
        &d,
        &w("neg.obj", format!("{tri}f 1 2 -4\n").as_bytes()),
        "neg.obj:4",
    );
    bake_fails(
        &d,
        &w("zero.obj", format!("{tri}f 0 1 2\n").as_bytes()),
        "zero.obj:4",
    );
    // Non-finite coordinates, and one that overflows f32.
    for (name, v) in [
        ("nan.obj", "nan"),
        ("inf.obj", "inf"),
        ("minf.obj", "-inf"),
        ("big.obj", "1e39"),
    ] {
        let text = format!("v 0 0 0\nv 1 {v} 0\nv 0 1 0\nf 1 2 3\n");
        bake_fails(&d, &w(name, text.as_bytes()), &format!("{name}:2"));
    }
    // Non-UTF-8 bytes on line 3.
    let mut bytes = b"v 0 0 0\nv 1 0 0\nv 0 1 ".to_vec();
    bytes.extend_from_slice(&[0xc3, 0x28, b'\n']);
    bytes.extend_from_slice(b"f 1 2 3\n");
    bake_fails(&d, &w("latin.obj", &bytes), "latin.obj:3");
    // Empty file.
    bake_fails(&d, &w("empty.obj", b""), "empty.obj: empty scene");
    // A directory, and a missing file.
    let dir_obj = d.join("folder.obj");
    std::fs::create_dir_all(&dir_obj).unwrap();
    bake_fails(&d, &dir_obj, "folder.obj: is a directory");
    bake_fails(&d, &d.join("nowhere.obj"), "nowhere.obj");
    // A missing MTL: a warning naming it, grey material, so no light.
    let err = bake_fails(
        &d,
        &w(
            "nomtl.obj",
            format!("mtllib gone.mtl\nusemtl light\n{tri}f 1 2 3\n").as_bytes(),
        ),
        "no light",
    );
    assert!(
        err.lines()
            .any(|l| l.contains("warning:") && l.contains("gone.mtl")),
        "no warning about the missing MTL: {err}"
    );
    assert!(
        err.contains("nomtl.obj"),
        "error does not name the scene: {err}"
    );
    // Negative Ke (MTL line 3), NaN Kd, an MTL that is a directory, a
    // non-UTF-8 MTL.
    let mtl_case = |name: &str, mtl: &[u8]| -> PathBuf {
        let m = d.join(format!("{name}.mtl"));
        std::fs::write(&m, mtl).unwrap();
        w(
            &format!("{name}.obj"),
            format!("mtllib {name}.mtl\nusemtl l\n{tri}f 1 2 3\n").as_bytes(),
        )
    };
    bake_fails(
        &d,
        &mtl_case("negke", b"newmtl l\nKd 0.5 0.5 0.5\nKe -1 0 0\n"),
        "negke.mtl:3",
    );
    bake_fails(
        &d,
        &mtl_case("nankd", b"newmtl l\nKd nan 0.5 0.5\nKe 1 1 1\n"),
        "nankd.mtl:2",
    );
    bake_fails(
        &d,
        &mtl_case("latinmtl", b"newmtl l\nKe 1 1 1 \xe9\n"),
        "latinmtl.mtl:2",
    );
    std::fs::create_dir_all(d.join("mtldir.mtl")).unwrap();
    bake_fails(
        &d,
        &w(
            "mtldir.obj",
            format!("mtllib mtldir.mtl\nusemtl l\n{tri}f 1 2 3\n").as_bytes(),
        ),
        "mtldir.mtl",
    );
}

#[test]
fn bad_output_paths_fail_cleanly() {
    let d = scratch("bad-out");
    // Into a missing folder, and onto an existing folder.
    let o = bake(&[
        s(&path(CORNELL)),
        "-o",
        s(&d.join("no/such/c.llsc")),
        "--light-paths",
        "8",
        "--cells",
        "32",
    ]);
    fails_with(&o, "c.llsc");
    let folder = d.join("taken.llsc");
    std::fs::create_dir_all(&folder).unwrap();
    let o = bake(&[
        s(&path(CORNELL)),
        "-o",
        s(&folder),
        "--light-paths",
        "8",
        "--cells",
        "32",
    ]);
    fails_with(&o, "taken.llsc");
    assert!(folder.is_dir());
    // No temp file left beside either.
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temp files left: {left:?}");
}

/// Renders `cache` expecting a clean failure mentioning `needle`.
fn render_fails(cache: &Path, out: &Path, needle: &str) {
    let o = render(&[
        s(cache),
        "--camera",
        s(&path(CORNELL_CAM)),
        "-o",
        s(out),
        "--width",
        "8",
        "--height",
        "8",
    ]);
    fails_with(&o, needle);
    assert_eq!(repeated_cause(&o), None);
}

#[test]
fn damaged_caches_fail_cleanly() {
    let d = scratch("bad-cache");
    let good = small_cache(&d);
    let bytes = std::fs::read(&good).unwrap();
    let out = d.join("o.exr");
    let cache = Cache::open(&good, &OpenOptions::default()).unwrap();
    let sections = cache.sections();
    assert_eq!(sections.len(), 22);
    drop(cache);

    // Truncation at every section boundary, in each section's middle, and
    // at the header's and table's field boundaries.
    let mut cuts: Vec<(String, usize)> = [8, 12, 32, 56, 63, 64, 65, 64 + 64 * 15 - 1]
        .iter()
        .map(|&c| (format!("header{c}"), c))
        .collect();
    for sec in &sections {
        let (o, l) = (sec.offset as usize, sec.length as usize);
        cuts.push((format!("{}_start", sec.name), o));
        cuts.push((format!("{}_mid", sec.name), o + l / 2));
        cuts.push((format!("{}_end", sec.name), o + l));
    }
    let mut n = 0;
    for (name, at) in &cuts {
        if *at == 0 || *at >= bytes.len() {
            continue;
        }
        let p = d.join(format!("cut_{name}.llsc"));
        std::fs::write(&p, &bytes[..*at]).unwrap();
        render_fails(&p, &out, &format!("cut_{name}.llsc"));
        n += 1;
    }
    assert!(n >= 40, "only {n} truncations");

    // A few dozen single-bit flips at counter-based positions.
    for i in 0..36u64 {
        let h = mix(1000 + i);
        let at = (h % bytes.len() as u64) as usize;
        let mut b = bytes.clone();
        b[at] ^= 1 << ((h >> 32) % 8);
        let p = d.join(format!("flip{i}_{at}.llsc"));
        std::fs::write(&p, &b).unwrap();
        render_fails(&p, &out, &format!("flip{i}_{at}.llsc"));
    }

    // Zero length; other formats: an OBJ and a PNG.
    let empty = d.join("zero.llsc");
    std::fs::write(&empty, b"").unwrap();
    render_fails(&empty, &out, "zero.llsc: empty");
    render_fails(&path(CORNELL), &out, "not an lls cache");
    let png = d.join("frame.png");
    ok(&render(&[
        s(&good),
        "--camera",
        s(&path(CORNELL_CAM)),
        "-o",
        s(&out),
        "--width",
        "8",
        "--height",
        "8",
        "--png",
        s(&png),
    ]));
    read_image(&out);
    render_fails(&png, &out, "not an lls cache");
    // A folder.
    let folder = d.join("folder.llsc");
    std::fs::create_dir_all(&folder).unwrap();
    render_fails(&folder, &out, "folder.llsc");

    // A newer (and an older) format version: the version field (offset 8)
    // is checked before the header checksum (cache-format.md, validation
    // steps 3 and 6), so the patched file needs no re-sealed checksum to
    // reach that check. A re-sealed newer version is covered by
    // crates/lls-cache/tests/corruption.rs (`version_and_endianness`).
    let v = lls_cache::FORMAT_VERSION;
    for (v, needle) in [
        (v + 1, "newer lls".to_string()),
        (v - 1, format!("format version {}", v - 1)),
    ] {
        let mut b = bytes.clone();
        b[8..12].copy_from_slice(&v.to_le_bytes());
        let p = d.join(format!("v{v}.llsc"));
        std::fs::write(&p, &b).unwrap();
        render_fails(&p, &out, &needle);
    }
    // Byte-swapped endianness marker.
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&0x0102_0304u32.to_be_bytes());
    let p = d.join("big_endian.llsc");
    std::fs::write(&p, &b).unwrap();
    render_fails(&p, &out, "big-endian");
}

/// Renders with camera JSON `text`, expecting a failure naming `needle`.
fn camera_fails(cache: &Path, dir: &Path, i: usize, text: &str, needle: &str) {
    let cam = dir.join(format!("cam{i}.json"));
    std::fs::write(&cam, text).unwrap();
    let o = render(&[s(cache), "--camera", s(&cam), "-o", s(&dir.join("o.exr"))]);
    fails_with(&o, needle);
    fails_with(&o, &format!("cam{i}.json"));
    assert_eq!(repeated_cause(&o), None);
}

#[test]
fn bad_cameras_fail_naming_the_key() {
    let d = scratch("bad-camera");
    let cache = small_cache(&d);
    let cases: &[(&str, &str)] = &[
        (
            r#"{"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40}"#,
            "`eye` is missing",
        ),
        (
            r#"{"eye":[0,0,0],"up":[0,1,0],"fov_y_deg":40}"#,
            "`target` is missing",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,-1,0],"fov_y_deg":40}"#,
            "`up`: is missing, and the default [0.0, 1.0, 0.0] is parallel",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov":40,"fov_y_deg":50}"#,
            "`fov`: 40 differs from fov_y_deg 50",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0]}"#,
            "`fov_y_deg` is missing",
        ),
        (
            r#"{"eye":"abc","target":[0,0,1],"up":[0,1,0],"fov_y_deg":40}"#,
            "`eye`",
        ),
        (
            r#"{"eye":[0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40}"#,
            "`eye`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":"40"}"#,
            "`fov_y_deg`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,0],"fov_y_deg":40}"#,
            "`up`: is the zero vector",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,0,-3],"fov_y_deg":40}"#,
            "`up`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":0}"#,
            "`fov_y_deg`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":180}"#,
            "`fov_y_deg`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":-10}"#,
            "`fov_y_deg`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40,"width":-5}"#,
            "`width`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40,"width":0}"#,
            "`width`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40,"height":4294967295}"#,
            "`height`",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40,"zoom":2}"#,
            "zoom",
        ),
        (
            r#"{"eye":[0,0,0],"target":[0,0,0],"up":[0,1,0],"fov_y_deg":40}"#,
            "`target`",
        ),
        (
            r#"{"eye":[0,0,1e39],"target":[0,0,1],"up":[0,1,0],"fov_y_deg":40}"#,
            "`eye`",
        ),
        (r#"[1,2,3]"#, "object"),
        (r#"{"eye":[0,0,0],"#, "json"),
        ("", "json"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        camera_fails(&cache, &d, i, text, needle);
    }
    // A missing camera file.
    let o = render(&[
        s(&cache),
        "--camera",
        s(&d.join("gone.json")),
        "-o",
        s(&d.join("o.exr")),
    ]);
    fails_with(&o, "gone.json");
}

const KEY0: &str = r#"{"t": 0.0, "eye": [278, 273, -800], "target": [278, 273, 0], "up": [0, 1, 0], "fov_y_deg": 39.3}"#;
const KEY1: &str = r#"{"t": 1.0, "eye": [278, 273, -700], "target": [278, 273, 0], "up": [0, 1, 0], "fov_y_deg": 39.3}"#;

/// Renders walkthrough `text`; returns the output.
fn walk(cache: &Path, dir: &Path, name: &str, text: &str) -> std::process::Output {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    render(&[
        s(cache),
        "--path",
        s(&p),
        "--out-dir",
        s(&dir.join("walk")),
        "--width",
        "8",
        "--height",
        "8",
    ])
}

fn path_cases() -> Vec<(&'static str, String, &'static str)> {
    vec![
        ("zero_frames.json", format!(r#"{{"frames": 0, "keyframes": [{KEY0}, {KEY1}]}}"#), "frames"),
        ("decreasing.json", format!(r#"{{"frames": 4, "keyframes": [{KEY1}, {KEY0}]}}"#), "keyframes[1].t"),
        ("equal_t.json", format!(r#"{{"frames": 4, "keyframes": [{KEY0}, {KEY0}]}}"#), "keyframes[1].t"),
        ("no_keys.json", r#"{"frames": 4, "keyframes": []}"#.to_string(), "keyframes"),
        ("no_frames.json", format!(r#"{{"keyframes": [{KEY0}, {KEY1}]}}"#), "frames"),
        ("unknown.json", format!(r#"{{"frames": 4, "keyframes": [{KEY0}, {KEY1}], "speed": 2}}"#), "speed"),
        ("neg_frames.json", format!(r#"{{"frames": -1, "keyframes": [{KEY0}, {KEY1}]}}"#), "-1"),
        (
            "key_no_fov.json",
            format!(r#"{{"frames": 4, "keyframes": [{{"t": 0.0, "eye": [278, 273, -800], "target": [278, 273, 0], "up": [0, 1, 0]}}, {KEY1}]}}"#),
            "fov_y_deg",
        ),
        (
            "key_up.json",
            format!(r#"{{"frames": 4, "keyframes": [{{"t": 0.0, "eye": [278, 273, -800], "target": [278, 273, 0], "up": [0, 0, 1], "fov_y_deg": 39.3}}, {KEY1}]}}"#),
            "keyframes[0]: camera key `up`",
        ),
        (
            // Frame 1 of 3 sits at t = 0.5, where the eye meets the target.
            "swing.json",
            r#"{"frames": 3, "keyframes": [{"t": 0.0, "eye": [0,0,0], "target": [0,0,1], "up": [0,1,0], "fov_y_deg": 40}, {"t": 1.0, "eye": [0,0,1], "target": [0,0,0], "up": [0,1,0], "fov_y_deg": 40}]}"#.to_string(),
            "frame 1 (interpolated)",
        ),
    ]
}

#[test]
fn bad_paths_fail_naming_the_key() {
    let d = scratch("bad-path");
    let cache = small_cache(&d);
    for (name, text, needle) in path_cases() {
        let o = walk(&cache, &d, name, &text);
        fails_with(&o, needle);
        fails_with(&o, name);
    }
    let o = render(&[
        s(&cache),
        "--path",
        s(&d.join("gone.json")),
        "--out-dir",
        s(&d.join("walk")),
    ]);
    fails_with(&o, "gone.json");
}

/// An error says its cause once. Found repeated (anyhow's `{:#}` prints a
/// thiserror variant's `source` after a Display that already contains it):
/// path JSON errors (`lls_render::walk::PathError::{Io, Json, Camera}`) and
/// cache write errors (`lls_cache::CacheError::Io`). Every other error line
/// of this suite is checked too.
#[test]
fn error_causes_are_not_repeated() {
    let d = scratch("bad-repeat");
    let cache = small_cache(&d);
    let mut outputs = Vec::new();
    for (name, text, _) in path_cases() {
        outputs.push(walk(&cache, &d, name, &text));
    }
    outputs.push(render(&[
        s(&cache),
        "--path",
        s(&d.join("gone.json")),
        "--out-dir",
        s(&d.join("walk")),
    ]));
    outputs.push(render(&[
        s(&cache),
        "--camera",
        s(&d.join("gone.json")),
        "-o",
        s(&d.join("o.exr")),
    ]));
    outputs.push(render(&[
        s(&cache),
        "--camera",
        s(&path(CORNELL_CAM)),
        "-o",
        s(&d.join("no/o.exr")),
    ]));
    outputs.push(render(&[
        s(&d.join("gone.llsc")),
        "--camera",
        s(&path(CORNELL_CAM)),
        "-o",
        s(&d.join("o.exr")),
    ]));
    outputs.push(bake(&[
        s(&path(CORNELL)),
        "-o",
        s(&d.join("no/c.llsc")),
        "--light-paths",
        "8",
        "--cells",
        "32",
    ]));
    outputs.push(bake(&[s(&d.join("gone.obj")), "-o", s(&d.join("c.llsc"))]));
    let repeated: Vec<String> = outputs.iter().filter_map(repeated_cause).collect();
    for o in &outputs {
        assert_eq!(o.status.code(), Some(1));
    }
    assert!(
        repeated.is_empty(),
        "{} of {} error lines repeat their cause:\n{}",
        repeated.len(),
        outputs.len(),
        repeated.join("\n")
    );
}

/// Files in `dir` whose names end in `.tmp`.
fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

/// SIGKILL during a long bake: no cache appears at the target, and a cache
/// already there survives byte for byte and still opens.
#[test]
fn bake_killed_mid_run_leaves_no_or_the_old_cache() {
    let d = scratch("bad-kill");
    let old = small_cache(&d);
    let old_bytes = std::fs::read(&old).unwrap();
    let fresh = d.join("fresh.llsc");
    for target in [&old, &fresh] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_bake"))
            .args([s(&path(OFFICE)), "-o", s(target), "--light-paths", "100000"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_secs(1));
        assert!(
            child.try_wait().unwrap().is_none(),
            "the bake ended within 1 s: the test needs a longer one"
        );
        child.kill().unwrap(); // SIGKILL on Unix.
        let status = child.wait().unwrap();
        assert!(!status.success());
        // Killed before writing (the bake is still classifying at 1 s).
        assert!(temp_files(&d).is_empty(), "{:?}", temp_files(&d));
    }
    assert!(!fresh.exists(), "a killed bake left {}", fresh.display());
    assert!(
        std::fs::read(&old).unwrap() == old_bytes,
        "the old cache changed"
    );
    Cache::open(&old, &OpenOptions::default()).unwrap();
}

/// A disk that fills mid-write (RLIMIT_FSIZE of 512 KiB via `ulimit -f`,
/// SIGXFSZ ignored so the write fails with EFBIG): one clean error, no
/// cache and no temp file left, and an old cache at the target survives.
#[test]
fn bake_out_of_space_leaves_nothing() {
    let d = scratch("bad-full");
    let old = small_cache(&d);
    let old_bytes = std::fs::read(&old).unwrap();
    assert!(old_bytes.len() < 512 * 1024, "{} bytes", old_bytes.len());
    let fresh = d.join("fresh.llsc");
    for target in [&fresh, &old] {
        let o = Command::new("sh")
            .arg("-c")
            .arg(r#"trap '' XFSZ; ulimit -f 1024 && exec "$0" "$@""#)
            .arg(env!("CARGO_BIN_EXE_bake"))
            .args([
                s(&path(CORNELL)),
                "-o",
                s(target),
                "--light-paths",
                "2000",
                "--cells",
                "256",
                "--cell-samples",
                "8",
            ])
            .output()
            .unwrap();
        fails_with(&o, target.file_name().unwrap().to_str().unwrap());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.to_lowercase().contains("too large"), "{err}");
        assert!(temp_files(&d).is_empty(), "{:?}", temp_files(&d));
    }
    assert!(!fresh.exists(), "a failed bake left {}", fresh.display());
    assert!(
        std::fs::read(&old).unwrap() == old_bytes,
        "the old cache changed"
    );
    Cache::open(&old, &OpenOptions::default()).unwrap();
}

#[test]
fn an_emitter_facing_away_from_the_scene_is_warned_of() {
    // A floor and, above it, a light whose front (counter-clockwise) side
    // faces up, away from the floor: the bake succeeds, but says so before
    // its long phases; the same light turned over gets no warning.
    let d = scratch("facing-away");
    let scene = |name: &str, light: &str| -> PathBuf {
        let obj = d.join(format!("{name}.obj"));
        std::fs::write(
            d.join(format!("{name}.mtl")),
            "newmtl floor\nKd 0.5 0.5 0.5\nnewmtl lamp\nKd 0 0 0\nKe 10 10 10\n",
        )
        .unwrap();
        std::fs::write(
            &obj,
            format!(
                "mtllib {name}.mtl\nv -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\n\
                 v -0.2 1 -0.2\nv 0.2 1 -0.2\nv 0.2 1 0.2\nv -0.2 1 0.2\n\
                 usemtl floor\nf 1 4 3 2\nusemtl lamp\n{light}\n"
            ),
        )
        .unwrap();
        obj
    };
    let run = |obj: &Path| {
        let o = bake(&[
            s(obj),
            "-o",
            s(&obj.with_extension("llsc")),
            "--light-paths",
            "64",
            "--cells",
            "64",
        ]);
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let away = run(&scene("away", "f 5 8 7 6"));
    assert!(
        away.lines().any(|l| l.contains("warning:")
            && l.contains("away.obj")
            && l.contains("face the scene")),
        "no warning about the emitter facing away: {away}"
    );
    let toward = run(&scene("toward", "f 5 6 7 8"));
    assert!(
        !toward.contains("face the scene"),
        "a warning for an emitter that faces the floor: {toward}"
    );
}
