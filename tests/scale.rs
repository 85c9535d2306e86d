//! Scale (issue 13) through the real binaries: thread counts that follow
//! the job's allocation, memory estimated and refused before it is spent,
//! and sharded bakes whose merge writes the one-machine cache byte for byte.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const CORNELL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/scenes/cornell-box/cornell.obj"
);
const CORNELL_CAM: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/scenes/cornell-box/camera.json"
);

/// A small bake's flags.
const SMALL: [&str; 6] = [
    "--light-paths",
    "64",
    "--cells",
    "256",
    "--cell-samples",
    "8",
];

/// Runs `bin` with `args` under `sh -c 'ulimit -v KB; exec ...'`.
fn under_ulimit_v(kb: u64, bin: &str, args: &[&str]) -> Output {
    let mut script = format!("ulimit -v {kb} && exec \"$0\"");
    for i in 1..=args.len() {
        script.push_str(&format!(" \"${i}\""));
    }
    Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg(bin)
        .args(args)
        .output()
        .expect("run sh")
}

#[test]
fn absurd_thread_counts_are_refused_at_once() {
    let d = scratch("scale-threads");
    let out = d.join("x.llsc");
    let t = Instant::now();
    let o = bake(&[CORNELL, "-o", s(&out), "-j", "10000"]);
    fails_with(&o, "-j 10000: more than 4x the");
    assert!(String::from_utf8_lossy(&o.stderr).contains("ask for at most"));
    let o = render(&[
        s(&out),
        "--camera",
        CORNELL_CAM,
        "-o",
        "x.exr",
        "-j",
        "10000",
    ]);
    fails_with(&o, "-j 10000: more than 4x the");
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    assert!(!out.exists());
    // The default and the limit follow the CPU affinity (as under Slurm).
    if Command::new("taskset").arg("-V").output().is_ok() {
        let o = Command::new("taskset")
            .args([
                "-c",
                "0",
                env!("CARGO_BIN_EXE_bake"),
                CORNELL,
                "-o",
                s(&out),
            ])
            .args(["-j", "5"])
            .output()
            .unwrap();
        fails_with(&o, "-j 5: more than 4x the 1 CPU this job may use");
        let stats = d.join("s.json");
        let o = Command::new("taskset")
            .args([
                "-c",
                "0",
                env!("CARGO_BIN_EXE_bake"),
                CORNELL,
                "-o",
                s(&out),
            ])
            .args(SMALL)
            .args(["--stats", s(&stats)])
            .output()
            .unwrap();
        ok(&o);
        assert_eq!(read_json(&stats)["threads"], 1.0);
    }
}

#[test]
fn bakes_that_cannot_fit_fail_before_allocating() {
    let d = scratch("scale-memory");
    let out = d.join("x.llsc");
    let cases = [
        (["--light-paths", "4000000000"], "lower --light-paths (or"),
        (
            ["--cell-samples", "100000"],
            "lower --cell-samples (or --cells)",
        ),
    ];
    for (flags, needle) in cases {
        let t = Instant::now();
        let mut args = vec![CORNELL, "-o", s(&out), "--max-memory", "8G"];
        args.extend(flags);
        let o = bake(&args);
        fails_with(&o, needle);
        fails_with(&o, "more than the 8.00 GiB allowed by --max-memory 8G");
        assert!(t.elapsed() < Duration::from_secs(20), "{:?}", t.elapsed());
        assert!(!out.exists());
        // Under an 8 GB address-space limit (ulimit -v) without the flag:
        // the same refusal, not an abort on a failed allocation.
        if cfg!(target_os = "linux") {
            let mut args = vec![CORNELL, "-o", s(&out)];
            args.extend(flags);
            let o = under_ulimit_v(8_000_000, env!("CARGO_BIN_EXE_bake"), &args);
            fails_with(&o, needle);
            assert!(!out.exists());
        }
    }
    let o = bake(&[CORNELL, "-o", s(&out), "--max-memory", "lots"]);
    fails_with(&o, "--max-memory lots: unknown unit");
    // A bake that fits runs, says what it expected and what it used.
    let stats = d.join("s.json");
    let mut args = vec![
        CORNELL,
        "-o",
        s(&out),
        "--max-memory",
        "1G",
        "--stats",
        s(&stats),
    ];
    args.extend(SMALL);
    let o = bake(&args);
    ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("memory: estimated peak"));
    let st = read_json(&stats);
    let (est, peak) = (
        st["memory_estimate_bytes"].as_f64().unwrap(),
        st["peak_resident_bytes"].as_f64().unwrap(),
    );
    assert!(peak > 0.0 && est >= peak, "estimate {est} < peak {peak}");
}

#[test]
fn frames_that_cannot_fit_fail_before_rendering() {
    let d = scratch("scale-render-memory");
    let cache = d.join("c.llsc");
    let mut args = vec![CORNELL, "-o", s(&cache)];
    args.extend(SMALL);
    ok(&bake(&args));
    let exr = d.join("x.exr");
    let o = render(&[
        s(&cache),
        "--camera",
        CORNELL_CAM,
        "-o",
        s(&exr),
        "--width",
        "16384",
        "--height",
        "16384",
        "--max-memory",
        "1G",
    ]);
    fails_with(&o, "lower --width and --height");
    // The estimate counts what the renderer derives from the cache too
    // (the VPLs' packs, the kd-tree's normal boxes, the light tree at its
    // largest).
    fails_with(&o, "derived from it");
    assert!(!exr.exists());
    let o = render(&[
        s(&cache),
        "--camera",
        CORNELL_CAM,
        "-o",
        s(&exr),
        "--width",
        "16",
        "--height",
        "16",
        "--max-memory",
        "1G",
    ]);
    ok(&o);
    read_image(&exr);
}

/// Bakes shard `i` of `n` into `dir/p{i}.part` with `flags`.
fn shard(dir: &Path, i: u32, n: u32, flags: &[&str]) -> PathBuf {
    let part = dir.join(format!("p{i}.part"));
    let spec = format!("{i}/{n}");
    let mut args = vec![CORNELL, "-o", s(&part), "--shard", &spec, "-j", "1"];
    args.extend(flags);
    ok(&bake(&args));
    part
}

fn merge(parts: &[&Path], out: &Path) -> Output {
    let mut args = vec!["merge"];
    args.extend(parts.iter().map(|p| s(p)));
    args.extend(["-o", s(out)]);
    bake(&args)
}

#[test]
fn a_sharded_bake_merges_to_the_one_machine_cache() {
    let d = scratch("scale-shards");
    let flags = ["--light-paths", "128", "--cells", "1024"];
    let one = d.join("one.llsc");
    let mut args = vec![CORNELL, "-o", s(&one), "-j", "2"];
    args.extend(flags);
    ok(&bake(&args));
    let parts: Vec<PathBuf> = (0..3).map(|i| shard(&d, i, 3, &flags)).collect();
    let merged = d.join("merged.llsc");
    // Any order.
    ok(&merge(&[&parts[2], &parts[0], &parts[1]], &merged));
    assert!(
        std::fs::read(&one).unwrap() == std::fs::read(&merged).unwrap(),
        "the merged cache differs from the one-machine bake"
    );
    let c = Command::new("cmp").arg(&one).arg(&merged).status();
    if let Ok(status) = c {
        assert!(status.success(), "cmp");
    }
}

#[test]
fn bad_shard_sets_fail_naming_the_part_and_write_nothing() {
    let d = scratch("scale-bad-shards");
    let p: Vec<PathBuf> = (0..3).map(|i| shard(&d, i, 3, &SMALL)).collect();
    let out = d.join("out.llsc");
    let fails = |parts: &[&Path], needle: &str| {
        let o = merge(parts, &out);
        fails_with(&o, needle);
        assert_eq!(repeated_cause(&o), None);
        assert!(!out.exists(), "a failed merge left {}", out.display());
    };
    let name = |p: &Path| s(p).to_string();
    fails(&[&p[0], &p[2]], "shard 1/3 missing");
    fails(
        &[&p[0], &p[1], &p[2], &p[1]],
        &format!(
            "{}: shard 1/3 given twice (also {})",
            name(&p[1]),
            name(&p[1])
        ),
    );
    // A part of another bake (another seed), of another shard count.
    let other = d.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let mut flags = SMALL.to_vec();
    flags.extend(["--seed", "2"]);
    let seed2 = shard(&other, 1, 3, &flags);
    fails(
        &[&p[0], &seed2, &p[2]],
        &format!(
            "{}: not from the same bake as {}: --seed 2, not 1",
            name(&seed2),
            name(&p[0])
        ),
    );
    let of2 = shard(&other, 0, 2, &SMALL);
    fails(&[&p[0], &p[1], &of2], "one of 2 shards, not 3");
    // Damaged, foreign and missing files.
    let bytes = std::fs::read(&p[1]).unwrap();
    let cut = d.join("cut.part");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    fails(
        &[&p[0], &cut, &p[2]],
        &format!("{}: truncated shard part", name(&cut)),
    );
    let mut flipped = bytes.clone();
    let at = flipped.len() - 3;
    flipped[at] ^= 1;
    let flip = d.join("flip.part");
    std::fs::write(&flip, &flipped).unwrap();
    fails(
        &[&p[0], &flip, &p[2]],
        &format!("{}: checksum mismatch", name(&flip)),
    );
    let mut newer = bytes.clone();
    newer[8] = 9;
    let new = d.join("new.part");
    std::fs::write(&new, &newer).unwrap();
    fails(
        &[&p[0], &new, &p[2]],
        "format version 9 was written by a newer lls",
    );
    let cache = d.join("c.llsc");
    let mut args = vec![CORNELL, "-o", s(&cache)];
    args.extend(SMALL);
    ok(&bake(&args));
    fails(&[&p[0], &cache, &p[2]], "it is an lls cache");
    fails(
        &[&p[0], Path::new(CORNELL), &p[2]],
        "not an lls shard part (bad magic)",
    );
    let gone = d.join("gone.part");
    fails(
        &[&p[0], &gone, &p[2]],
        &format!("{}: cannot read", name(&gone)),
    );
    let o = bake(&["merge", "-o", s(&out)]);
    assert_eq!(o.status.code(), Some(2), "clap's usage error");
    // A wrong --shard.
    let o = bake(&[CORNELL, "-o", s(&out), "--shard", "3/3"]);
    fails_with(&o, "--shard 3/3: I must be below N");
    // And the good set merges.
    ok(&merge(&[&p[0], &p[1], &p[2]], &out));
}
