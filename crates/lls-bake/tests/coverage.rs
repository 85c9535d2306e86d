//! Every surface that global lines sample gets a cell: sample hits that no
//! SSP accepts (narrow faces the SSP lines missed) become extra SSPs.

use lls_bake::progress::Silent;
use lls_bake::{BakeParams, bake};
use lls_core::Vec3;
use lls_core::cells::{CellRule, KdTree};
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
