//! A counter-based mutation fuzzer over the OBJ/MTL loader.
//!
//! Every iteration starts from the Cornell box OBJ and MTL, applies a few
//! mutations (byte flips, inserted tokens such as `nan`, `-0`, `1e39`, huge
//! or negative indices, truncation, duplicated, deleted or swapped lines,
//! CRLF line ends, raw non-UTF-8 bytes), writes both files into a scratch
//! folder and loads them with [`load_obj`] inside `catch_unwind`. A panic
//! fails the test, naming the iteration and saving the input. Every `Ok`
//! scene is checked for what the loader promises: finite vertices, material
//! indices in range, non-negative finite emission.
//!
//! The random numbers are counter-based (seed, iteration, draw), so an
//! iteration is reproduced by its number alone. `LLS_FUZZ_ITERS` sets the
//! number of iterations (default 5000), `LLS_FUZZ_SEED` the sequence.

use lls_core::obj::load_obj;
use lls_core::sampling::Rng;
use std::path::{Path, PathBuf};

const OBJ: &str = include_str!("../../../scenes/cornell-box/cornell.obj");
const MTL: &str = include_str!("../../../scenes/cornell-box/cornell.mtl");

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The fuzzer's stream of the project's counter-based generator: draw `k`
/// of iteration `iter` comes from `Rng::new(seed, FUZZ_STREAM, iter)`,
/// independent of every other iteration.
const FUZZ_STREAM: u64 = 0x6c6c_735f_6f62_6a21;

/// Bounded draws.
trait Below {
    /// Uniform in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize;
}

impl Below for Rng {
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Tokens that sit on the loader's edges.
const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "infinity",
    "-0",
    "-0.0",
    "0",
    "1e39",
    "-1e39",
    "3.5e38",
    "1e-45",
    "1e-320",
    "0x10",
    "1e",
    ".",
    "-",
    "+",
    "99999999999",
    "-99999999999",
    "18446744073709551616",
    "-9223372036854775809",
    "4294967296",
    "2147483648",
    "-2147483649",
    "-1",
    "-64",
    "-65",
    "65",
    "1/2/3",
    "1//2",
    "1/",
    "/1",
    "//",
    "/",
    "f",
    "v",
    "vt",
    "vn",
    "o",
    "g",
    "s",
    "l 1 2",
    "p 1",
    "usemtl",
    "usemtl light",
    "usemtl nosuch",
    "mtllib",
    "mtllib .",
    "mtllib ..",
    "mtllib nosuch.mtl",
    "mtllib cornell.obj",
    "mtllib cornell.mtl cornell.mtl",
    "newmtl",
    "newmtl light",
    "Kd",
    "Ke",
    "Ke -1 0 0",
    "Ke nan 0 0",
    "Kd 2 -1 0.5",
    "map_Kd x.png",
    "illum 2",
    "#",
    "\\",
    "\t",
    "\0",
    "\u{feff}",
    "é",
    "\r",
    "\n",
    "\r\n",
    "f 1 2 99999999999",
    "f -1 -2 -3",
    "f -999 1 2",
    "f 0 1 2",
    "f 1 1 1",
    "f 1 2",
    "f 1",
    "v 1 2",
    "v 1 2 3 4",
    "v 1 2 3 4 5 6 7",
    "v nan nan nan",
    "v 1e39 0 0",
];

/// Byte positions of the starts of lines.
fn line_starts(b: &[u8]) -> Vec<usize> {
    let mut v = vec![0];
    v.extend(
        b.iter()
            .enumerate()
            .filter(|(_, c)| **c == b'\n')
            .map(|(i, _)| i + 1)
            .filter(|&i| i < b.len()),
    );
    v
}

/// The line containing byte `at`, as a range.
fn line_at(b: &[u8], start: usize) -> std::ops::Range<usize> {
    let end = b[start..]
        .iter()
        .position(|&c| c == b'\n')
        .map_or(b.len(), |p| start + p + 1);
    start..end
}

/// Ranges of whitespace-separated tokens.
fn tokens(b: &[u8]) -> Vec<std::ops::Range<usize>> {
    let mut v = Vec::new();
    let mut i = 0;
    while i < b.len() {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        let s = i;
        while i < b.len() && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i > s {
            v.push(s..i);
        }
    }
    v
}

/// Applies one mutation to `b`; returns its name.
fn mutate(r: &mut Rng, b: &mut Vec<u8>) -> &'static str {
    if b.is_empty() {
        let t = TOKENS[r.below(TOKENS.len())];
        b.extend_from_slice(t.as_bytes());
        return "insert-into-empty";
    }
    match r.below(11) {
        0 => {
            let at = r.below(b.len());
            b[at] ^= 1 << r.below(8);
            "bit-flip"
        }
        1 => {
            let at = r.below(b.len());
            b[at] = r.next_u64() as u8;
            "byte-set"
        }
        2 => {
            // Insert a token at a random byte, padded with spaces half the time.
            let at = r.below(b.len() + 1);
            let t = TOKENS[r.below(TOKENS.len())];
            let ins = if r.below(2) == 0 {
                format!(" {t} ")
            } else {
                t.to_string()
            };
            b.splice(at..at, ins.bytes());
            "insert-token"
        }
        3 => {
            // Replace a whole token (a number, an index, a keyword).
            let toks = tokens(b);
            if toks.is_empty() {
                return "replace-token-none";
            }
            let range = toks[r.below(toks.len())].clone();
            let t = TOKENS[r.below(TOKENS.len())];
            b.splice(range, t.bytes());
            "replace-token"
        }
        4 => {
            // Truncate, often mid-line.
            let at = r.below(b.len());
            b.truncate(at);
            "truncate"
        }
        5 => {
            let starts = line_starts(b);
            let l = line_at(b, starts[r.below(starts.len())]);
            let copy = b[l.clone()].to_vec();
            let times = 1 + r.below(3);
            for _ in 0..times {
                b.splice(l.end..l.end, copy.iter().copied());
            }
            "duplicate-line"
        }
        6 => {
            let starts = line_starts(b);
            let l = line_at(b, starts[r.below(starts.len())]);
            b.drain(l);
            "delete-line"
        }
        7 => {
            // CRLF line ends, everywhere or on some lines; sometimes bare CR.
            let all = r.below(2) == 0;
            let cr_only = r.below(4) == 0;
            let mut out = Vec::with_capacity(b.len() * 2);
            for &c in b.iter() {
                if c == b'\n' && (all || r.below(3) == 0) {
                    out.push(b'\r');
                    if !cr_only {
                        out.push(b'\n');
                    }
                } else {
                    out.push(c);
                }
            }
            *b = out;
            "crlf"
        }
        8 => {
            // Raw bytes, invalid UTF-8 among them.
            let at = r.below(b.len() + 1);
            let n = 1 + r.below(4);
            let bytes: Vec<u8> = (0..n)
                .map(|_| [0xff, 0xfe, 0xc3, 0x80, 0xe2, 0x00, 0x7f][r.below(7)])
                .collect();
            b.splice(at..at, bytes);
            "raw-bytes"
        }
        9 => {
            // Swap two lines.
            let starts = line_starts(b);
            let a = line_at(b, starts[r.below(starts.len())]);
            let c = line_at(b, starts[r.below(starts.len())]);
            let (x, y) = if a.start <= c.start { (a, c) } else { (c, a) };
            if x.end <= y.start {
                let mut out = b[..x.start].to_vec();
                out.extend_from_slice(&b[y.clone()]);
                out.extend_from_slice(&b[x.end..y.start]);
                out.extend_from_slice(&b[x.clone()]);
                out.extend_from_slice(&b[y.end..]);
                *b = out;
            }
            "swap-lines"
        }
        _ => {
            // A face index (a token after `f`) turned huge, negative or zero.
            let toks = tokens(b);
            let idx: Vec<_> = toks
                .windows(2)
                .filter(|w| &b[w[0].clone()] == b"f")
                .map(|w| w[1].clone())
                .collect();
            if idx.is_empty() {
                return "face-index-none";
            }
            let range = idx[r.below(idx.len())].clone();
            let vals = [
                "0",
                "-1",
                "-61",
                "-65",
                "65",
                "99999999999",
                "-99999999999",
                "4294967297",
                "9223372036854775807",
                "-9223372036854775808",
                "1/0",
                "1/1/1",
            ];
            b.splice(range, vals[r.below(vals.len())].bytes());
            "face-index"
        }
    }
}

/// The scratch folder: in RAM (`/dev/shm`) where there is one, since the
/// loop rewrites two files per iteration; else under the target folder.
/// `LLS_FUZZ_DIR` overrides it.
fn scratch() -> PathBuf {
    let base = match std::env::var_os("LLS_FUZZ_DIR") {
        Some(d) => PathBuf::from(d),
        None if Path::new("/dev/shm").is_dir() => PathBuf::from("/dev/shm"),
        None => PathBuf::from(env!("CARGO_TARGET_TMPDIR")),
    };
    let d = base.join(format!("lls_fuzz_obj_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create the scratch folder");
    d
}

/// What the loader promises about a scene it accepted.
fn check_ok(scene: &lls_core::scene::Scene) -> Result<(), String> {
    if scene.triangles.is_empty() {
        return Err("Ok with no triangles".into());
    }
    if scene.tri_material.len() != scene.triangles.len() {
        return Err("tri_material length differs from triangles".into());
    }
    for (i, t) in scene.triangles.iter().enumerate() {
        if t.v.iter().flatten().any(|c| !c.is_finite()) {
            return Err(format!("triangle {i} has a non-finite vertex"));
        }
    }
    for &m in &scene.tri_material {
        if m as usize >= scene.materials.len() {
            return Err(format!("material index {m} out of range"));
        }
    }
    for (i, m) in scene.materials.iter().enumerate() {
        if m.ke.iter().any(|c| !(c.is_finite() && *c >= 0.0)) {
            return Err(format!("material {i} has Ke {:?}", m.ke));
        }
        if m.kd
            .iter()
            .any(|c| !(c.is_finite() && (0.0..=1.0).contains(c)))
        {
            return Err(format!("material {i} has Kd {:?}", m.kd));
        }
    }
    Ok(())
}

#[test]
fn obj_loader_never_panics_on_mutated_cornell() {
    let iters = env_u64("LLS_FUZZ_ITERS", 5000);
    let seed = env_u64("LLS_FUZZ_SEED", 1);
    let dir = scratch();
    let obj_path = dir.join("cornell.obj");
    let mtl_path = dir.join("cornell.mtl");
    let dir_text = dir.display().to_string();
    let (mut oks, mut errs) = (0u64, 0u64);
    let mut kinds: std::collections::BTreeMap<&str, u64> = Default::default();
    let t0 = std::time::Instant::now();
    let mut load_s = 0.0;
    for it in 0..iters {
        let mut r = Rng::new(seed, FUZZ_STREAM, it);
        let mut obj = OBJ.as_bytes().to_vec();
        let mut mtl = MTL.as_bytes().to_vec();
        // Which files to mutate: mostly the OBJ, sometimes the MTL or both.
        let target = r.below(4);
        let n = 1 + r.below(4);
        for _ in 0..n {
            let b = match target {
                0 => &mut mtl,
                1 => {
                    if r.below(2) == 0 {
                        &mut obj
                    } else {
                        &mut mtl
                    }
                }
                _ => &mut obj,
            };
            *kinds.entry(mutate(&mut r, b)).or_default() += 1;
        }
        std::fs::write(&obj_path, &obj).expect("write the OBJ");
        std::fs::write(&mtl_path, &mtl).expect("write the MTL");
        let tl = std::time::Instant::now();
        let result = std::panic::catch_unwind(|| load_obj(&obj_path));
        load_s += tl.elapsed().as_secs_f64();
        match result {
            Ok(Ok((scene, _))) => {
                if let Err(why) = check_ok(&scene) {
                    let keep = dir.join(format!("bad_{it}"));
                    let _ = std::fs::create_dir_all(&keep);
                    let _ = std::fs::write(keep.join("cornell.obj"), &obj);
                    let _ = std::fs::write(keep.join("cornell.mtl"), &mtl);
                    panic!(
                        "iteration {it} (seed {seed}): accepted a bad scene: {why}; input kept in {}",
                        keep.display()
                    );
                }
                oks += 1;
            }
            Ok(Err(e)) => {
                let msg = e.to_string();
                assert!(
                    !msg.contains('\n'),
                    "iteration {it}: error message spans lines: {msg:?}"
                );
                // The message names the OBJ or MTL at fault: a file in the
                // scratch folder, or an absolute `mtllib` path as written.
                assert!(
                    msg.contains(dir_text.as_str()) || msg.starts_with('/'),
                    "iteration {it}: error does not name the file: {msg}"
                );
                errs += 1;
            }
            Err(_) => {
                let keep = dir.join(format!("panic_{it}"));
                let _ = std::fs::create_dir_all(&keep);
                let _ = std::fs::write(keep.join("cornell.obj"), &obj);
                let _ = std::fs::write(keep.join("cornell.mtl"), &mtl);
                panic!(
                    "iteration {it} (seed {seed}): load_obj panicked; input kept in {}",
                    keep.display()
                );
            }
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "fuzz_obj: {iters} iterations (seed {seed}) in {secs:.1} s ({:.0}/s, {load_s:.1} s loading): {oks} loaded, {errs} clean errors; mutations {kinds:?}",
        iters as f64 / secs.max(1e-9)
    );
    // The mutations must reach both outcomes, or the fuzzer tests nothing.
    if iters >= 1000 {
        assert!(
            oks > 0 && errs > 0,
            "only one outcome: {oks} ok, {errs} err"
        );
    }
}
