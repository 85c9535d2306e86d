//! Damaged, foreign, stale and hand-edited files: each opens to the expected
//! error and never panics.

mod common;

use common::{
    Rng, entries, entry_field, entry_index, reseal_all, reseal_header, scratch, synthetic,
    touch_everything, wr_u32, wr_u64,
};
use lls_cache::{Cache, CacheError, FORMAT_VERSION, OpenOptions};

fn no_verify() -> OpenOptions {
    OpenOptions {
        verify_checksums: false,
        expected_scene_hash: None,
    }
}

/// A well-formed cache file's bytes for `seed`.
fn good_bytes(seed: u64) -> Vec<u8> {
    let dir = scratch(&format!("good-{seed}"));
    let path = dir.join("c.llsc");
    synthetic(seed).write(&path).unwrap();
    let b = std::fs::read(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    b
}

/// Writes `bytes` to a file and opens it.
fn open_bytes(
    dir: &std::path::Path,
    bytes: &[u8],
    opts: &OpenOptions,
) -> Result<Cache, CacheError> {
    let path = dir.join("t.llsc");
    std::fs::write(&path, bytes).unwrap();
    Cache::open(&path, opts)
}

/// What a flip of byte `at` must be reported as.
fn check_flip(b: &[u8], at: usize, err: &CacheError) {
    let table_end = 64 + 64 * common::section_count(b);
    let ok = match at {
        0..8 => matches!(err, CacheError::BadMagic { .. }),
        8..12 => matches!(
            err,
            CacheError::NewerVersion { .. } | CacheError::UnsupportedVersion { .. }
        ),
        12..16 => matches!(
            err,
            CacheError::WrongEndian { .. } | CacheError::Corrupt { .. }
        ),
        16..56 => matches!(
            err,
            CacheError::Corrupt { .. }
                | CacheError::Truncated { .. }
                | CacheError::HeaderChecksum { .. }
        ),
        _ if at < table_end => matches!(err, CacheError::HeaderChecksum { .. }),
        _ => match entries(b)
            .iter()
            .find(|e| e.offset as usize <= at && at < (e.offset + e.length) as usize)
        {
            Some(e) => matches!(err, CacheError::Checksum { section, .. } if *section == e.name),
            None => matches!(err, CacheError::Corrupt { detail, .. } if detail.contains("padding")),
        },
    };
    assert!(ok, "flip at {at}: unexpected error {err}");
}

#[test]
fn every_single_byte_flip_is_detected() {
    for seed in [1, 4, 8] {
        let good = good_bytes(seed);
        let mut r = Rng::new(seed, 99);
        for at in 0..good.len() {
            let mut b = good.clone();
            b[at] ^= 1 + r.below(255) as u8;
            let err = Cache::from_bytes(&b, &OpenOptions::default()).unwrap_err();
            check_flip(&good, at, &err);
            // Without checksums a flip may go unnoticed, but never panics,
            // and whatever opens is still index-safe.
            if let Ok(c) = Cache::from_bytes(&b, &no_verify()) {
                touch_everything(&c);
            }
        }
    }
}

#[test]
fn random_flips_through_files() {
    let dir = scratch("flips");
    let good = good_bytes(2);
    for i in 0..300u64 {
        let mut r = Rng::new(i, 7);
        let mut b = good.clone();
        let n = 1 + r.below(4);
        for _ in 0..n {
            let at = r.below(b.len() as u64) as usize;
            b[at] ^= 1 + r.below(255) as u8;
        }
        let res = open_bytes(&dir, &b, &OpenOptions::default());
        assert!(res.is_err() || b == good, "iteration {i}");
        if n == 1 {
            let at = (0..b.len()).find(|&k| b[k] != good[k]).unwrap();
            check_flip(&good, at, &res.unwrap_err());
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn truncation_at_every_boundary_and_random_offsets() {
    let dir = scratch("trunc");
    let good = good_bytes(5);
    let mut cuts: Vec<usize> = vec![0, 1, 7, 8, 12, 63, 64, 65, 64 + 12 * 64 - 1, 64 + 12 * 64];
    for e in entries(&good) {
        for d in [-1i64, 0, 1] {
            cuts.push((e.offset as i64 + d) as usize);
            cuts.push((e.offset as i64 + e.length as i64 + d) as usize);
        }
    }
    let mut r = Rng::new(5, 3);
    cuts.extend((0..200).map(|_| r.below(good.len() as u64) as usize));
    cuts.retain(|&c| c < good.len());
    for (k, &cut) in cuts.iter().enumerate() {
        let b = &good[..cut];
        for opts in [OpenOptions::default(), no_verify()] {
            // Half through files, half in memory.
            let res = if k % 2 == 0 {
                open_bytes(&dir, b, &opts)
            } else {
                Cache::from_bytes(b, &opts)
            };
            let err = res.unwrap_err();
            if cut == 0 {
                assert!(matches!(err, CacheError::Empty { .. }), "{err}");
            } else {
                assert!(
                    matches!(err, CacheError::Truncated { .. }),
                    "cut at {cut}: {err}"
                );
            }
        }
    }
    // The message names the cut section when one is cut.
    let vpls = &entries(&good)[entry_index(&good, "vpls")];
    let err = Cache::from_bytes(&good[..vpls.offset as usize + 1], &no_verify()).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("truncated: section `vpls` ends at") && msg.contains("but file is"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn empty_and_foreign_files() {
    let dir = scratch("foreign");
    let err = open_bytes(&dir, b"", &OpenOptions::default()).unwrap_err();
    assert!(matches!(err, CacheError::Empty { .. }));
    assert!(err.to_string().ends_with("t.llsc: empty file"), "{err}");
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x10\0\0\0\x10\x08\x02\0\0\0\x90\x91h6";
    let err = open_bytes(&dir, png, &OpenOptions::default()).unwrap_err();
    assert!(matches!(err, CacheError::BadMagic { .. }));
    assert!(
        err.to_string()
            .ends_with("t.llsc: not an lls cache (bad magic)"),
        "{err}"
    );
    let mut big_png = png.to_vec();
    big_png.resize(4096, 0);
    assert!(matches!(
        open_bytes(&dir, &big_png, &OpenOptions::default()),
        Err(CacheError::BadMagic { .. })
    ));
    assert!(matches!(
        open_bytes(&dir, b"hi", &OpenOptions::default()),
        Err(CacheError::BadMagic { .. })
    ));
    let err = Cache::open(&dir.join("missing.llsc"), &OpenOptions::default()).unwrap_err();
    assert!(matches!(err, CacheError::Io { op: "open", .. }), "{err}");
    let err = Cache::open(&dir, &OpenOptions::default()).unwrap_err();
    assert!(
        matches!(err, CacheError::Corrupt { .. } | CacheError::Io { .. }),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn version_and_endianness() {
    let good = good_bytes(1);
    let mut b = good.clone();
    let newer = FORMAT_VERSION + 1;
    wr_u32(&mut b, 8, newer);
    reseal_header(&mut b);
    let err = Cache::from_bytes(&b, &OpenOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::NewerVersion {
                found,
                supported: FORMAT_VERSION,
                ..
            } if found == newer
        ),
        "{err}"
    );
    assert!(err.to_string().contains(&format!(
        "format version {newer} was written by a newer lls; this build reads {FORMAT_VERSION}"
    )));
    wr_u32(&mut b, 8, 0);
    reseal_header(&mut b);
    let err = Cache::from_bytes(&b, &OpenOptions::default()).unwrap_err();
    assert!(
        matches!(err, CacheError::UnsupportedVersion { found: 0, .. }),
        "{err}"
    );
    assert!(err.to_string().ends_with(&format!(
        "format version 0, this build reads {FORMAT_VERSION}: bake it again"
    )));
    let mut b = good.clone();
    b[12..16].copy_from_slice(&[1, 2, 3, 4]);
    reseal_header(&mut b);
    let err = Cache::from_bytes(&b, &OpenOptions::default()).unwrap_err();
    assert!(matches!(err, CacheError::WrongEndian { .. }), "{err}");
}

#[test]
fn stale_scene_hash() {
    let o = synthetic(6);
    let dir = scratch("stale");
    let path = dir.join("cache.llsc");
    o.write(&path).unwrap();
    let opts = |h| OpenOptions {
        verify_checksums: true,
        expected_scene_hash: Some(h),
    };
    assert!(Cache::open(&path, &opts(o.meta.scene_hash)).is_ok());
    let err = Cache::open(&path, &opts(o.meta.scene_hash ^ 1)).unwrap_err();
    assert!(matches!(err, CacheError::Stale { .. }), "{err}");
    assert!(
        err.to_string().ends_with(
            "cache.llsc: stale: scene hash differs (cache baked from a different cornell.obj)"
        ),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn table_edits_hit_their_checks() {
    let good = good_bytes(3);
    let vpls = entry_index(&good, "vpls");
    let ssps = entry_index(&good, "ssps");
    let e = entries(&good);
    let open = |b: &[u8]| Cache::from_bytes(b, &OpenOptions::default()).unwrap_err();

    // Element size halved with a consistent count: wrong record size.
    let mut b = good.clone();
    wr_u32(&mut b, entry_field(vpls, 40), 28);
    wr_u64(&mut b, entry_field(vpls, 32), e[vpls].count * 2);
    reseal_header(&mut b);
    let err = open(&b);
    assert!(
        matches!(
            err,
            CacheError::ElementSize {
                section: "vpls",
                found: 28,
                expected: 56,
                ..
            }
        ),
        "{err}"
    );

    // Count inconsistent with length.
    let mut b = good.clone();
    wr_u64(&mut b, entry_field(vpls, 32), e[vpls].count + 1);
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));

    // A second `vpls` and no `ssps`.
    let mut b = good.clone();
    b[entry_field(ssps, 0)..entry_field(ssps, 16)].copy_from_slice(b"vpls\0\0\0\0\0\0\0\0\0\0\0\0");
    reseal_header(&mut b);
    assert!(matches!(
        open(&b),
        CacheError::DuplicateSection {
            section: "vpls",
            ..
        }
    ));

    // An unknown name instead of `ssps`: ignored, so `ssps` is missing.
    let mut b = good.clone();
    b[entry_field(ssps, 0)..entry_field(ssps, 16)].copy_from_slice(b"ssps_v2\0\0\0\0\0\0\0\0\0");
    reseal_header(&mut b);
    let err = open(&b);
    assert!(
        matches!(
            err,
            CacheError::MissingSection {
                section: "ssps",
                ..
            }
        ),
        "{err}"
    );

    // A malformed name.
    let mut b = good.clone();
    b[entry_field(ssps, 0)] = b'S';
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));

    // Misaligned offset.
    let mut b = good.clone();
    wr_u64(&mut b, entry_field(vpls, 16), e[vpls].offset + 4);
    reseal_header(&mut b);
    let err = open(&b);
    assert!(
        matches!(err, CacheError::Corrupt { ref detail, .. } if detail.contains("aligned")),
        "{err}"
    );

    // Overlapping sections.
    let mut b = good.clone();
    wr_u64(&mut b, entry_field(ssps, 16), e[vpls].offset);
    reseal_header(&mut b);
    let err = open(&b);
    assert!(
        matches!(err, CacheError::Corrupt { ref detail, .. } if detail.contains("overlap")),
        "{err}"
    );

    // A section pointing into the header.
    let mut b = good.clone();
    wr_u64(&mut b, entry_field(ssps, 16), 64);
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));

    // Offset + length overflowing u64.
    let mut b = good.clone();
    wr_u64(&mut b, entry_field(vpls, 16), u64::MAX - 63);
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));

    // Absurd section count.
    let mut b = good.clone();
    wr_u32(&mut b, 24, u32::MAX);
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));

    // Declared file size wrong either way.
    let mut b = good.clone();
    wr_u64(&mut b, 32, good.len() as u64 + 64);
    reseal_header(&mut b);
    assert!(matches!(open(&b), CacheError::Truncated { .. }));
    let mut b = good.clone();
    b.extend_from_slice(&[0; 64]);
    assert!(matches!(open(&b), CacheError::Corrupt { .. }));
}

#[test]
fn empty_sections_may_sit_at_any_aligned_offset_in_the_file() {
    let good = good_bytes(4);
    let vpls = entry_index(&good, "vpls");
    assert_eq!(entries(&good)[vpls].count, 0);
    for (offset, ok) in [
        (0, true),
        (64, true),
        (good.len() as u64, true),
        (good.len() as u64 + 64, false),
        (8, false),
    ] {
        let mut b = good.clone();
        wr_u64(&mut b, entry_field(vpls, 16), offset);
        reseal_header(&mut b);
        let res = Cache::from_bytes(&b, &OpenOptions::default());
        assert_eq!(res.is_ok(), ok, "offset {offset}: {:?}", res.err());
        if let Ok(c) = res {
            assert!(c.baked().vpls.is_empty());
        }
    }
}

#[test]
fn record_edits_hit_index_validation() {
    let good = good_bytes(2);
    let e = entries(&good);
    let section = |name: &str| e[entry_index(&good, name)].clone();
    let open = |b: &[u8]| Cache::from_bytes(b, &OpenOptions::default()).unwrap_err();
    // The error of `good` with `bytes` written at `at`, resealed.
    let edited = |at: usize, bytes: &[u8]| {
        let mut b = good.clone();
        b[at..at + bytes.len()].copy_from_slice(bytes);
        reseal_all(&mut b);
        open(&b)
    };
    // Is `err` a bad record of `section` at `index` whose message says `what`?
    let bad_record = |err: &CacheError, section: &str, index: usize, what: &str| {
        matches!(
            err,
            CacheError::BadRecord { section: s, index: i, .. }
                if *s == section && *i as usize == index
        ) && err.to_string().contains(what)
    };

    // cell_partials[1] decoding to VPL 65535: every block's base 0 (not
    // wide), entry 1's `vpl_low` 65535 (its bytes 0..2; entries are 6
    // bytes).
    let ce = section("cell_partials");
    let pb = section("partial_bases");
    assert!(ce.count > 2);
    let mut b = good.clone();
    for k in 0..pb.count as usize {
        wr_u32(&mut b, pb.offset as usize + 4 * k, 0);
    }
    b[ce.offset as usize + 6..ce.offset as usize + 8].copy_from_slice(&65535u16.to_le_bytes());
    reseal_all(&mut b);
    let err = open(&b);
    assert!(
        err.to_string()
            .contains("vpl index 65535 out of range in cell_partials[1] (`vpls` has "),
        "{err}"
    );

    // A wide block whose indices run past `partial_wide`, and one whose
    // stored index is out of range.
    let pw = section("partial_wide");
    assert!(pw.count > 0, "the synthetic cache has wide blocks");
    let err = edited(
        pb.offset as usize,
        &(0x8000_0000u32 | 0x7fff_fff0).to_le_bytes(),
    );
    assert!(
        bad_record(&err, "partial_bases", 0, "runs past partial_wide"),
        "{err}"
    );
    let err = edited(pw.offset as usize, &99999u32.to_le_bytes());
    assert!(
        err.to_string()
            .contains("vpl index 99999 out of range in partial_wide[0] (`vpls` has "),
        "{err}"
    );

    // cell_cuts[1].node = 99999.
    let cc = section("cell_cuts");
    assert!(cc.count > 2);
    let mut b = good.clone();
    wr_u32(&mut b, cc.offset as usize + 8, 99999);
    reseal_all(&mut b);
    let err = open(&b);
    assert!(
        err.to_string()
            .contains("node index 99999 out of range in cell_cuts[1] (`cut_aggregates` has "),
        "{err}"
    );

    // A cut aggregate past the VPLs, of one VPL, or with an infinite
    // normal sum (count at byte 16, the sums from 20).
    let ln = section("cut_aggregates");
    assert!(ln.count > 0);
    // (what the message says, byte offset in the record, bytes written)
    let cases: [(&str, usize, &[u8]); 3] = [
        ("past the", 16, &99999u32.to_le_bytes()),
        ("fewer than 2", 16, &1u32.to_le_bytes()),
        ("non-finite", 20, &f32::INFINITY.to_le_bytes()),
    ];
    for (what, field, bytes) in cases {
        let err = edited(ln.offset as usize + field, bytes);
        assert!(bad_record(&err, "cut_aggregates", 0, what), "{what}: {err}");
    }

    // A BVH pack lane naming a triangle that does not exist (lane 1 of
    // pack 0: the lane indices follow the 144 bytes of vertices).
    let packs = section("bvh_tris");
    assert!(packs.count > 0);
    let mut b = good.clone();
    wr_u32(&mut b, packs.offset as usize + 144 + 4, 777_777);
    reseal_all(&mut b);
    let err = open(&b);
    assert!(
        err.to_string()
            .contains("triangle index 777777 out of range in bvh_tris[0] (`triangles` has "),
        "{err}"
    );

    // kd axis 4.
    let kd = section("kd_nodes");
    let mut b = good.clone();
    wr_u32(&mut b, kd.offset as usize + 4, 4);
    reseal_all(&mut b);
    assert!(matches!(
        open(&b),
        CacheError::BadRecord {
            section: "kd_nodes",
            index: 0,
            ..
        }
    ));

    // A far field claiming more entries than its cell's cut, a NaN in its
    // expansion, a negative reach.
    let cf = section("cell_far");
    for (at, bytes, what) in [
        (0usize, u32::MAX.to_le_bytes(), "near and"),
        (16, f32::NAN.to_le_bytes(), "non-finite value NaN"),
        (8, (-1.0f32).to_le_bytes(), "far_clear -1"),
    ] {
        let err = edited(cf.offset as usize + 376 + at, &bytes);
        assert!(bad_record(&err, "cell_far", 1, what), "{what}: {err}");
    }

    // A cell's block CDF (cache format 9, fixed point) that is not
    // strictly increasing from above 0 or does not end at exactly
    // u32::MAX; and a block range past the section.
    let o = synthetic(2);
    let (ci, cell) = o
        .cells
        .iter()
        .enumerate()
        .find(|(_, c)| c.n_partial > 16)
        .expect("a cell with two blocks or more");
    let first = cell.block_first as usize;
    let last = first + cell.n_partial.div_ceil(16) as usize - 1;
    let pb = section("partial_blocks");
    assert_eq!(pb.count as usize, o.partial_blocks.len());
    // (value index, value written, what the message says, the index it names)
    for (at, value, what, index) in [
        (first, 0u32, "block CDF value 0 after 0", first),
        (
            first,
            o.partial_blocks[first + 1],
            "strictly increasing",
            first + 1,
        ),
        (
            last,
            u32::MAX - 1,
            "exactly 4294967295 at a cell's last block",
            last,
        ),
        (first, u32::MAX, "block CDF value", first + 1),
    ] {
        let err = edited(pb.offset as usize + 4 * at, &value.to_le_bytes());
        assert!(
            bad_record(&err, "partial_blocks", index, what),
            "{what}: {err}"
        );
    }
    // A within-block weight of 0 (cache format 11): its entry could never
    // be drawn.
    let pw = section("partial_within");
    assert_eq!(pw.count as usize, o.cell_partials.len());
    let at = cell.partial_first as usize + 3;
    let err = edited(pw.offset as usize + at, &[0]);
    assert!(
        bad_record(&err, "partial_within", at, "within-block weight 0"),
        "{err}"
    );
    // A cell's count of seen VPLs that is NaN or negative (cache format 12).
    let cs = section("cell_seen");
    assert_eq!(cs.count as usize, o.cells.len());
    for (x, what) in [(f64::NAN, "seen VPLs NaN"), (-1.0, "seen VPLs -1")] {
        let err = edited(cs.offset as usize + 8 * ci, &x.to_le_bytes());
        assert!(bad_record(&err, "cell_seen", ci, what), "{what}: {err}");
    }
    // Emitter groups (cache format 13) that do not start at emitter 0, or
    // a cell's emitter entry naming a group past them.
    let eg = section("emitter_groups");
    assert_eq!(eg.count as usize, o.emitter_groups.len());
    let err = edited(eg.offset as usize, &1u32.to_le_bytes());
    assert!(
        bad_record(&err, "emitter_groups", 0, "first emitter 1 (expected 0"),
        "{err}"
    );
    let ce = section("cell_emitters");
    let err = edited(ce.offset as usize, &(eg.count as u32).to_le_bytes());
    assert!(err.to_string().contains("emitter group index"), "{err}");
    let cells = section("cells");
    let err = edited(
        cells.offset as usize + 64 * ci + 60,
        &(pb.count as u32).to_le_bytes(),
    );
    assert!(err.to_string().contains("block range end"), "{err}");

    // A NaN in a VPL.
    let v = section("vpls");
    let mut b = good.clone();
    b[v.offset as usize + 56..v.offset as usize + 60].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal_all(&mut b);
    assert!(matches!(
        open(&b),
        CacheError::BadRecord {
            section: "vpls",
            index: 1,
            ..
        }
    ));

    // A partly visible entry whose geometry term (bfloat16, bytes 4..6 of
    // the 6-byte entry) is infinite, then negative.
    let ce = section("cell_partials");
    for (bits, what) in [(0x7f80u16, "inf"), (0xbf80u16, "-1")] {
        let err = edited(ce.offset as usize + 6 + 4, &bits.to_le_bytes());
        let what = format!("geometry {what} is not finite");
        assert!(bad_record(&err, "cell_partials", 1, &what), "{err}");
    }

    // A cell whose range overflows u32 arithmetic.
    let cells = section("cells");
    let mut b = good.clone();
    wr_u32(&mut b, cells.offset as usize, u32::MAX);
    wr_u32(&mut b, cells.offset as usize + 4, u32::MAX);
    reseal_all(&mut b);
    let err = open(&b);
    assert!(
        matches!(
            err,
            CacheError::IndexOutOfRange {
                section: "cells",
                index: 0,
                ..
            }
        ),
        "{err}"
    );

    // One cell fewer than SSPs (verification off: the dropped bytes become
    // non-zero padding, which verification would report first).
    let mut b = good.clone();
    let i = entry_index(&good, "cells");
    wr_u64(
        &mut b,
        entry_field(i, 24),
        cells.length - size_of::<lls_core::records::CellInfo>() as u64,
    );
    wr_u64(&mut b, entry_field(i, 32), cells.count - 1);
    reseal_all(&mut b);
    assert!(
        matches!(open(&b), CacheError::Corrupt { ref detail, .. } if detail.contains("padding"))
    );
    let err = Cache::from_bytes(&b, &no_verify()).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::CountMismatch { a: "kd_nodes", .. }
                | CacheError::CountMismatch { a: "cells", .. }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("count"), "{err}");

    // Metadata that does not decode: the first string claims a huge length.
    let m = section("meta");
    let mut b = good.clone();
    b[m.offset as usize] = 253;
    reseal_all(&mut b);
    let err = open(&b);
    assert!(matches!(err, CacheError::Meta { .. }), "{err}");
}

#[test]
fn writer_refuses_inconsistent_contents() {
    let dir = scratch("refuse");
    let path = dir.join("c.llsc");
    let mut o = synthetic(1);
    o.tri_material[0] = o.materials.len() as u32;
    let err = o.write(&path).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::IndexOutOfRange {
                section: "tri_material",
                index: 0,
                ..
            }
        ),
        "{err}"
    );
    let mut o = synthetic(1);
    o.cells.pop();
    let err = o.write(&path).unwrap_err();
    assert!(matches!(err, CacheError::CountMismatch { .. }), "{err}");
    let mut o = synthetic(1);
    o.frame.rule.max_dist = f32::INFINITY;
    let err = o.write(&path).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::BadRecord {
                section: "meta",
                ..
            }
        ),
        "{err}"
    );
    let mut o = synthetic(1);
    o.vpls[0].pos[1] = f32::NAN;
    let err = o.write(&path).unwrap_err();
    assert!(
        matches!(
            err,
            CacheError::BadRecord {
                section: "vpls",
                index: 0,
                ..
            }
        ),
        "{err}"
    );
    assert!(!path.exists());
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        0,
        "no temp files left"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
