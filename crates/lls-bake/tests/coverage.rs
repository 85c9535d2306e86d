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
            let partial = &out.cell_partials
                [c.partial_first as usize..(c.partial_first + c.n_partial) as usize];
            let want = cell_seen_vpls(cut, partial, out.vpls.len(), &out.cut_aggregates);
            assert_eq!(out.cell_seen[i], want, "cell {i}");
            some += usize::from(want > 0.0);
        }
        assert!(4 * some > out.cells.len(), "{some} cells see VPLs");
    }
}
