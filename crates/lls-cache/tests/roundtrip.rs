//! Round trips: what is written is what is read, byte-identically.

mod common;

use common::{Owned, scratch, synthetic};
use lls_cache::{Baked, Cache, FORMAT_VERSION, OpenOptions, write_cache};

fn assert_same(cache: &Cache, o: &Owned) {
    assert_eq!(cache.meta(), &o.meta);
    let c = cache.baked();
    assert_eq!(c.frame, o.frame);
    assert_eq!(c.triangles, &o.triangles[..]);
    assert_eq!(c.tri_material, &o.tri_material[..]);
    assert_eq!(c.materials, &o.materials[..]);
    assert_eq!(c.bvh_nodes, &o.bvh_nodes[..]);
    assert_eq!(c.bvh_tris, &o.bvh_tris[..]);
    assert_eq!(c.emitters, &o.emitters[..]);
    assert_eq!(c.vpls, &o.vpls[..]);
    assert_eq!(c.ssps, &o.ssps[..]);
    assert_eq!(c.kd_nodes, &o.kd_nodes[..]);
    assert_eq!(c.cells, &o.cells[..]);
    assert_eq!(c.cut_aggregates, &o.cut_aggregates[..]);
    assert_eq!(c.cell_cuts, &o.cell_cuts[..]);
    assert_eq!(c.cell_partials, &o.cell_partials[..]);
    assert_eq!(c.partial_bases, &o.partial_bases[..]);
    assert_eq!(c.partial_wide, &o.partial_wide[..]);
}

#[test]
fn round_trip_many_seeds() {
    let dir = scratch("roundtrip");
    for seed in 0..40 {
        let o = synthetic(seed);
        let path = dir.join(format!("c{seed}.llsc"));
        let size = o.write(&path).unwrap();
        assert_eq!(size, std::fs::metadata(&path).unwrap().len());
        let c = Cache::open(&path, &OpenOptions::default()).unwrap();
        assert_eq!(c.file_size(), size);
        assert_eq!(c.path(), path);
        assert_same(&c, &o);
        // The in-memory reader agrees.
        let m = Cache::from_bytes(&std::fs::read(&path).unwrap(), &OpenOptions::default()).unwrap();
        assert_same(&m, &o);
        // Opening without checksum verification gives the same arrays.
        let fast = Cache::open(
            &path,
            &OpenOptions {
                verify_checksums: false,
                expected_scene_hash: Some(o.meta.scene_hash),
            },
        )
        .unwrap();
        assert_same(&fast, &o);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn zero_copy_arrays_point_into_the_mapping() {
    let dir = scratch("zerocopy");
    let o = synthetic(3);
    let path = dir.join("c.llsc");
    o.write(&path).unwrap();
    let c = Cache::open(&path, &OpenOptions::default()).unwrap();
    // Every array starts at its section's offset from one base address and
    // is 64-byte aligned there (the map itself is page aligned).
    let base = c.baked().triangles.as_ptr() as usize - c.sections()[1].offset as usize;
    assert_eq!(base % 4096, 0);
    let ptrs = [
        c.baked().triangles.as_ptr() as usize,
        c.baked().tri_material.as_ptr() as usize,
        c.baked().materials.as_ptr() as usize,
        c.baked().bvh_nodes.as_ptr() as usize,
        c.baked().bvh_tris.as_ptr() as usize,
        c.baked().emitters.as_ptr() as usize,
        c.baked().vpls.as_ptr() as usize,
        c.baked().cut_aggregates.as_ptr() as usize,
        c.baked().ssps.as_ptr() as usize,
        c.baked().kd_nodes.as_ptr() as usize,
        c.baked().cells.as_ptr() as usize,
        c.baked().cell_cuts.as_ptr() as usize,
        c.baked().cell_partials.as_ptr() as usize,
    ];
    for (k, p) in ptrs.into_iter().enumerate() {
        let s = &c.sections()[k + 1];
        if s.count > 0 {
            assert_eq!(p - base, s.offset as usize, "section {}", s.name);
            assert_eq!(p % 64, 0);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn identical_contents_give_identical_bytes() {
    let dir = scratch("identical");
    for seed in [0, 4, 9] {
        let a = dir.join("a.llsc");
        let b = dir.join("sub_b.llsc");
        let o = synthetic(seed);
        o.write(&a).unwrap();
        // A separately built but equal value, written to another name.
        let o2 = synthetic(seed);
        o2.write(&b).unwrap();
        let (ba, bb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(ba, bb);
        // Re-writing from an opened cache reproduces the file too.
        let c = Cache::open(&a, &OpenOptions::default()).unwrap();
        let again = dir.join("again.llsc");
        write_cache(&again, c.meta(), &c.baked()).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), ba);
        // And a different seed gives different bytes.
        synthetic(seed + 1).write(&b).unwrap();
        assert_ne!(std::fs::read(&b).unwrap(), ba);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn documented_layout_holds() {
    let o = synthetic(7);
    let dir = scratch("layout");
    let path = dir.join("c.llsc");
    o.write(&path).unwrap();
    let b = std::fs::read(&path).unwrap();
    assert_eq!(&b[..8], b"LLSCACHE");
    assert_eq!(common::rd_u32(&b, 8), FORMAT_VERSION);
    assert_eq!(&b[12..16], &[4, 3, 2, 1]);
    assert_eq!(common::rd_u32(&b, 16), 64);
    assert_eq!(common::rd_u32(&b, 20), 64);
    assert_eq!(common::section_count(&b), 22);
    assert_eq!(common::rd_u64(&b, 32), b.len() as u64);
    assert_eq!(common::rd_u64(&b, 40), 64);
    let names: Vec<_> = common::entries(&b).into_iter().map(|e| e.name).collect();
    assert_eq!(
        names,
        [
            "meta",
            "triangles",
            "tri_material",
            "materials",
            "bvh_nodes",
            "bvh_tris",
            "emitters",
            "vpls",
            "cut_aggregates",
            "ssps",
            "kd_nodes",
            "cells",
            "cell_cuts",
            "cell_partials",
            "cell_emitters",
            "cell_far",
            "partial_blocks",
            "partial_within",
            "cell_seen",
            "emitter_groups",
            "partial_bases",
            "partial_wide"
        ]
    );
    let c = Cache::open(&path, &OpenOptions::default()).unwrap();
    let mut prev_end: u64 = 64 + 22 * 64;
    for (e, s) in common::entries(&b).iter().zip(c.sections()) {
        assert_eq!(
            (e.offset, e.length, e.count, e.elem),
            (s.offset, s.length, s.count, s.element_size)
        );
        assert_eq!(e.offset % 64, 0);
        assert_eq!(
            e.offset,
            prev_end.next_multiple_of(64),
            "sections are packed in order"
        );
        assert_eq!(
            s.checksum,
            xxhash_rust::xxh3::xxh3_64(&b[e.offset as usize..(e.offset + e.length) as usize])
        );
        prev_end = e.offset + e.length;
    }
    assert_eq!(b.len() as u64, prev_end.next_multiple_of(64));
    // The metadata is plain bincode 2 (standard configuration) of the
    // fields cache-format.md lists, in its order.
    #[derive(serde::Deserialize)]
    struct DocumentedMeta {
        producer: String,
        scene_name: String,
        scene_hash: u64,
        seed: u64,
        light_paths: u64,
        max_bounces: u32,
        cells: u32,
        cell_samples: u32,
        cut_error: f32,
        normal_cos: f32,
        plane_slope: f32,
        cell_max_dist: f32,
        cell_reach: f32,
        scene_center: [f32; 3],
        scene_radius: f32,
        fallback_clamp: f32,
        fallback_light_clamp: f32,
        direct_from_emitters: bool,
        stats: std::collections::BTreeMap<String, f64>,
    }
    let m = &common::entries(&b)[0];
    let (d, used): (DocumentedMeta, usize) = bincode::serde::decode_from_slice(
        &b[m.offset as usize..(m.offset + m.length) as usize],
        bincode::config::standard(),
    )
    .unwrap();
    assert_eq!(used as u64, m.length);
    let meta = lls_cache::CacheMeta {
        producer: d.producer,
        scene_name: d.scene_name,
        scene_hash: d.scene_hash,
        seed: d.seed,
        light_paths: d.light_paths,
        max_bounces: d.max_bounces,
        cells: d.cells,
        cell_samples: d.cell_samples,
        cut_error: d.cut_error,
        stats: d.stats,
    };
    assert_eq!(meta, o.meta);
    let f = o.frame;
    assert_eq!(
        (d.normal_cos, d.plane_slope, d.cell_max_dist),
        (f.rule.normal_cos, f.rule.plane_slope, f.rule.max_dist)
    );
    assert_eq!(
        (d.cell_reach, d.scene_center, d.scene_radius),
        (f.cell_reach, f.scene_center, f.scene_radius)
    );
    assert_eq!(
        (
            d.fallback_clamp,
            d.fallback_light_clamp,
            d.direct_from_emitters
        ),
        (
            f.fallback_clamp,
            f.fallback_light_clamp,
            f.direct_from_emitters
        )
    );
    let text = c.describe();
    assert!(
        text.contains("cornell.obj")
            && text.contains("cell_partials")
            && text.contains("bake_seconds"),
        "{text}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn empty_arrays_are_legal() {
    let o = synthetic(4);
    assert!(o.vpls.is_empty());
    let empty = Baked {
        triangles: &[],
        tri_material: &[],
        materials: &[],
        bvh_nodes: &[],
        bvh_tris: &[],
        emitters: &[],
        vpls: &[],
        cut_aggregates: &[],
        ssps: &[],
        kd_nodes: &[],
        cells: &[],
        cell_cuts: &[],
        cell_partials: &[],
        cell_emitters: &[],
        cell_far: &[],
        partial_blocks: &[],
        partial_within: &[],
        cell_seen: &[],
        emitter_groups: &[],
        partial_bases: &[],
        partial_wide: &[],
        frame: o.frame,
    };
    let dir = scratch("empty");
    let path = dir.join("c.llsc");
    write_cache(&path, &o.meta, &empty).unwrap();
    let c = Cache::open(&path, &OpenOptions::default()).unwrap();
    assert!(
        c.baked().vpls.is_empty()
            && c.baked().triangles.is_empty()
            && c.baked().cell_cuts.is_empty()
    );
    assert_eq!(c.meta(), &o.meta);
    std::fs::remove_dir_all(&dir).unwrap();
}
