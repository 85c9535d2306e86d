//! Every surface that global lines sample gets a cell: sample hits that no
//! SSP accepts (narrow faces the SSP lines missed) become extra SSPs.

use lls_bake::progress::Silent;
use lls_bake::{BakeParams, bake};
use lls_core::Vec3;
use lls_core::cells::{CellRule, KdTree};
use lls_core::light::cell_seen_vpls;
use lls_core::obj::load_obj;
use std::path::Path;

#[test]
fn every_sampled_surface_has_a_cell() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/office-floor/office-floor.obj");
    let (scene, _) = load_obj(&path).expect("load scene");
    let params = BakeParams {
        light_paths: Some(8),
        cells: 40_000,
        cell_samples: 4,
        ..BakeParams::default()
    };
    let out = bake(&scene, &params, &Silent).unwrap();
    let added = out.figures["cells_for_coverage"];
    println!(
        "added {added}, unassigned {}",
        out.figures["samples_unassigned"]
    );
    // Narrow faces (door jambs, table legs) are missed at this density.
    assert!(added > 0.0, "no coverage cells: {:?}", out.figures);
    assert_eq!(out.figures["samples_unassigned"], 0.0);
    assert_eq!(out.ssps.len(), params.cells as usize + added as usize);
    assert_eq!(out.cells.len(), out.ssps.len());
    // The added SSPs are indexed like the others and found by the lookup.
    let rule: CellRule = out.frame.rule;
    let tree = KdTree::new(&out.kd_nodes, &out.ssps);
    for (i, s) in out.ssps.iter().enumerate().skip(params.cells as usize) {
        assert_eq!(s.cell as usize, i);
        let found = tree.nearest_compatible(Vec3::from(s.pos), Vec3::from(s.normal), &rule);
        assert_eq!(
            found,
            Some(i as u32),
            "added SSP {i} is not its own nearest"
        );
    }
}

/// The count of seen VPLs the bake stores per cell (cache format 12's
/// `cell_seen`, which render widens the clamp by and the far field was
/// chosen for) is the one the cell's stored sets give: its cut's nodes'
/// VPLs plus its partly visible entries' stored fractions, on a room with
/// emitter sampling (the VPLs on lights left out of the sets) and without.
#[test]
fn the_stored_seen_counts_are_the_stored_sets() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/cornell-box/cornell.obj");
    let (scene, _) = load_obj(&path).expect("load scene");
    for direct_from_emitters in [true, false] {
        let params = BakeParams {
            light_paths: Some(64),
            cells: 256,
            cell_samples: 8,
            direct_from_emitters,
            ..BakeParams::default()
        };
        let out = bake(&scene, &params, &Silent).unwrap();
        assert_eq!(out.cell_seen.len(), out.cells.len());
        let mut some = 0;
        for (i, c) in out.cells.iter().enumerate() {
            let cut = &out.cell_cuts[c.cut_first as usize..(c.cut_first + c.n_cut) as usize];
            let partial = out.partials_of(c);
            let want = cell_seen_vpls(cut, &partial, out.vpls.len(), &out.cut_aggregates);
            assert_eq!(out.cell_seen[i], want, "cell {i}");
            some += usize::from(want > 0.0);
        }
        assert!(4 * some > out.cells.len(), "{some} cells see VPLs");
    }
}

/// The emitter groups the bake stores (cache format 13) are
/// `emitter_groups`' for its light paths, and the cells' emitter tables
/// index them: on the Cornell box with its light split into 1,152
/// triangles, far more than the VPLs on it, the groups gather neighbouring
/// triangles, and a group is `whole` in a cell only where every VPL on it
/// is fully visible there.
#[test]
fn the_cells_emitter_tables_are_over_groups_of_neighbouring_emitters() {
    let dir = std::env::temp_dir().join(format!("lls-groups-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/cornell-box");
    std::fs::copy(src.join("cornell.mtl"), dir.join("cornell.mtl")).unwrap();
    let text = std::fs::read_to_string(src.join("cornell.obj")).unwrap();
    // The light (the last object, its vertices and `f 61 62 63 64` after
    // `usemtl light`: 343..213 x 227..332 at y 548.7) as 24 x 24 squares of
    // two triangles.
    let (head, _) = text.split_once("usemtl light").unwrap();
    let mut obj = format!("{head}usemtl light\n");
    let n = 24;
    let base = head.lines().filter(|l| l.starts_with("v ")).count();
    for j in 0..=n {
        for i in 0..=n {
            let x = 343.0 - 130.0 * i as f64 / n as f64;
            let z = 227.0 + 105.0 * j as f64 / n as f64;
            obj.push_str(&format!("v {x} 548.7 {z}\n"));
        }
    }
    let at = |i: usize, j: usize| base + 1 + j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            // As `f 61 62 63 64` (v61 = (343, 227), v62 = (343, 332)): +z,
            // then -x.
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j));
            obj.push_str(&format!("f {a} {b} {c}\nf {a} {c} {d}\n"));
        }
    }
    let path = dir.join("cornell-fine.obj");
    std::fs::write(&path, obj).unwrap();
    let (scene, _) = load_obj(&path).expect("load scene");
    let params = BakeParams {
        light_paths: Some(256),
        cells: 256,
        cell_samples: 8,
        ..BakeParams::default()
    };
    let out = bake(&scene, &params, &Silent).unwrap();
    assert_eq!(out.emitters.len(), 2 * n * n);
    let want = lls_core::scene::emitter_groups(
        &out.emitters,
        &scene.triangles,
        out.light_paths,
        out.frame.scene_radius,
    );
    assert_eq!(out.emitter_groups, want);
    // 256 VPLs on 1,152 triangles: groups of several.
    assert!(
        out.emitter_groups.len() * 4 < out.emitters.len(),
        "{} groups",
        out.emitter_groups.len()
    );
    let mut entries = 0;
    let mut whole = 0;
    for c in &out.cells {
        let table =
            &out.cell_emitters[c.emitter_first as usize..(c.emitter_first + c.n_emitters) as usize];
        assert!(table.windows(2).all(|w| w[0].group < w[1].group));
        for e in table {
            assert!((e.group as usize) < out.emitter_groups.len());
            entries += 1;
            whole += e.whole as usize;
        }
    }
    assert!(entries > 0 && whole > 0, "{entries} entries, {whole} whole");
    std::fs::remove_dir_all(&dir).ok();
}
