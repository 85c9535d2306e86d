//! A structure-aware fuzz loop over `Cache::open`.
//!
//! Mutated caches (random flips, truncations, extensions, splices, and edits
//! of header, table and record fields, many re-sealed with correct checksums
//! so they reach the deeper checks) go through `Cache::open` from a file, with
//! checksum verification on and off. Every input must open to `Ok` or a
//! clean `Err`; every `Ok` is then walked the way render indexes it. The
//! randomness is counter-based (seed, iteration); set `LLS_FUZZ_ITERS` for
//! longer runs (default 20000) and `LLS_FUZZ_SEED` for another sequence.

mod common;

use std::collections::BTreeMap;

use common::{
    ENTRY, HEADER, Rng, reseal_all, reseal_header, scratch, synthetic, touch_everything, wr_u32,
    wr_u64,
};
use lls_cache::{Cache, OpenOptions};

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Values that tend to sit on boundaries.
fn interesting(r: &mut Rng, len: u64) -> u64 {
    let vals = [
        0,
        1,
        2,
        3,
        4,
        63,
        64,
        65,
        len.saturating_sub(1),
        len,
        len + 1,
        len + 64,
        u32::MAX as u64,
        u32::MAX as u64 + 1,
        u64::MAX,
        u64::MAX - 63,
        1 << 63,
    ];
    if r.below(4) == 0 {
        r.next()
    } else {
        vals[r.below(vals.len() as u64) as usize]
    }
}

/// Applies one random mutation; returns its kind.
fn mutate(r: &mut Rng, b: &mut Vec<u8>, others: &[Vec<u8>]) -> &'static str {
    let len = b.len() as u64;
    match r.below(9) {
        0 => {
            for _ in 0..1 + r.below(8) {
                let at = r.below(b.len() as u64) as usize;
                b[at] ^= 1 + r.below(255) as u8;
            }
            "flip"
        }
        1 => {
            for _ in 0..1 + r.below(4) {
                let at = r.below(b.len() as u64) as usize;
                b[at] ^= 1 << r.below(8);
            }
            reseal_all(b);
            "flip+reseal"
        }
        2 => {
            b.truncate(r.below(len) as usize);
            "truncate"
        }
        3 => {
            let fields = [
                (8, 4),
                (12, 4),
                (16, 4),
                (20, 4),
                (24, 4),
                (28, 4),
                (32, 8),
                (40, 8),
                (48, 8),
            ];
            let (at, w) = fields[r.below(fields.len() as u64) as usize];
            let v = interesting(r, len);
            if w == 4 {
                wr_u32(b, at, v as u32)
            } else {
                wr_u64(b, at, v)
            }
            reseal_header(b);
            "header field"
        }
        4 => {
            let n = common::section_count(b).min(12);
            let i = r.below(n as u64) as usize;
            let fields = [(16, 8), (24, 8), (32, 8), (40, 4), (44, 4), (56, 8), (0, 1)];
            let (f, w) = fields[r.below(fields.len() as u64) as usize];
            let at = HEADER + i * ENTRY + f;
            let v = interesting(r, len);
            match w {
                8 => wr_u64(b, at, v),
                4 => wr_u32(b, at, v as u32),
                _ => b[at + r.below(16) as usize] = v as u8,
            }
            if r.below(2) == 0 {
                reseal_all(b)
            } else {
                reseal_header(b)
            }
            "table field"
        }
        5 => {
            // A u32 inside some section's records: indices, counts, float bits.
            let start = (HEADER + 12 * ENTRY) as u64;
            let at = (start + r.below(len - start)) & !3;
            let v = match r.below(3) {
                0 => interesting(r, 1 << 20) as u32,
                1 => f32::NAN.to_bits(),
                _ => r.below(64) as u32,
            };
            if at + 4 <= len {
                wr_u32(b, at as usize, v);
            }
            reseal_all(b);
            "record field"
        }
        6 => {
            let extra = 1 + r.below(200) as usize;
            b.extend((0..extra).map(|_| if r.below(2) == 0 { 0 } else { r.next() as u8 }));
            if r.below(2) == 0 {
                let n = b.len() as u64;
                wr_u64(b, 32, n);
            }
            reseal_all(b);
            "extend"
        }
        7 => {
            let src = &others[r.below(others.len() as u64) as usize];
            let n = 1 + r.below(256) as usize;
            let from = r.below(src.len().saturating_sub(n) as u64 + 1) as usize;
            let to = r.below(b.len().saturating_sub(n) as u64 + 1) as usize;
            let n = n.min(src.len() - from).min(b.len() - to);
            b[to..to + n].copy_from_slice(&src[from..from + n]);
            if r.below(2) == 0 {
                reseal_all(b);
            }
            "splice"
        }
        _ => {
            // Swap two table entries' offsets (sections now alias or overlap).
            let n = common::section_count(b).min(12);
            let (i, j) = (r.below(n as u64) as usize, r.below(n as u64) as usize);
            let (ai, aj) = (HEADER + i * ENTRY + 16, HEADER + j * ENTRY + 16);
            let (x, y) = (common::rd_u64(b, ai), common::rd_u64(b, aj));
            wr_u64(b, ai, y);
            wr_u64(b, aj, x);
            reseal_all(b);
            "swap offsets"
        }
    }
}

/// The variant name of an error (its Debug up to the first brace).
fn variant(e: &lls_cache::CacheError) -> String {
    let d = format!("{e:?}");
    d.split([' ', '{', '(']).next().unwrap_or("").to_string()
}

#[test]
fn fuzz_cache_open() {
    let iters = env_u64("LLS_FUZZ_ITERS", 20_000);
    let seed = env_u64("LLS_FUZZ_SEED", 0x11C5);
    let dir = scratch("fuzz");
    let bases: Vec<Vec<u8>> = [0u64, 2, 4, 9]
        .iter()
        .map(|&s| {
            let p = dir.join(format!("base{s}.llsc"));
            synthetic(s).write(&p).unwrap();
            std::fs::read(&p).unwrap()
        })
        .collect();
    let target = dir.join("input.llsc");
    let mut executions = 0u64;
    let mut opened = 0u64;
    let mut by_kind: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    let mut by_error: BTreeMap<String, u64> = BTreeMap::new();
    for i in 0..iters {
        let mut r = Rng::new(seed, i);
        let mut b = bases[r.below(bases.len() as u64) as usize].clone();
        let rounds = 1 + r.below(3);
        let mut kind = "";
        for _ in 0..rounds {
            if b.len() < 2 * HEADER + 12 * ENTRY {
                break;
            }
            kind = mutate(&mut r, &mut b, &bases);
        }
        // A fresh inode each time: rewriting a truncated file in place makes
        // ext4 flush it on close (auto_da_alloc), which costs milliseconds.
        let _ = std::fs::remove_file(&target);
        std::fs::write(&target, &b).unwrap();
        let opts = OpenOptions {
            verify_checksums: r.below(4) != 0,
            expected_scene_hash: None,
        };
        let res = Cache::open(&target, &opts);
        executions += 1;
        let slot = by_kind.entry(kind).or_default();
        slot.0 += 1;
        match res {
            Ok(c) => {
                opened += 1;
                slot.1 += 1;
                std::hint::black_box(touch_everything(&c));
            }
            Err(e) => {
                let msg = e.to_string();
                assert!(
                    !msg.contains('\n') && msg.starts_with(target.to_str().unwrap()),
                    "{msg}"
                );
                *by_error.entry(variant(&e)).or_default() += 1;
            }
        }
    }
    println!("fuzz_reader: {executions} executions, {opened} opened Ok");
    for (k, (n, ok)) in &by_kind {
        println!("  mutation {k:<14} {n:>9} inputs, {ok:>7} opened");
    }
    for (k, n) in &by_error {
        println!("  error {k:<20} {n:>9}");
    }
    assert_eq!(executions, iters);
    // The structure-aware mutations reach the record checks.
    if iters >= 1000 {
        for v in [
            "Checksum",
            "HeaderChecksum",
            "Truncated",
            "Corrupt",
            "IndexOutOfRange",
            "BadRecord",
        ] {
            assert!(
                by_error.contains_key(v),
                "no input reached {v}: {by_error:?}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
