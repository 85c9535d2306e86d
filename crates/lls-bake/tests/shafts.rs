//! Accelerated visibility (group culling and clearing, occluder cache,
//! shaft queries) must give exactly the light sets of a brute-force bake,
//! which traces every ray through the BVH.

use lls_bake::progress::Silent;
use lls_bake::{BakeParams, bake};
use lls_core::obj::load_obj;
use std::path::Path;

fn check(scene: &str, params: BakeParams) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(scene);
    let (scene, _) = load_obj(&path).expect("load scene");
    let a = bake(
        &scene,
        &BakeParams {
            brute_force: false,
            ..params.clone()
        },
        &Silent,
    )
    .unwrap();
    let b = bake(
        &scene,
        &BakeParams {
            brute_force: true,
            ..params
        },
        &Silent,
    )
    .unwrap();
    assert_eq!(a.vpls, b.vpls);
    assert_eq!(a.ssps, b.ssps);
    assert!(a.figures["shaft_queries"] > 0.0, "shafts were not used");
    assert_eq!(b.figures["shaft_queries"], 0.0);
    let mut differ = 0;
    for (i, (ca, cb)) in a.cells.iter().zip(&b.cells).enumerate() {
        let sets = |o: &lls_bake::BakeOutput, c: &lls_core::records::CellInfo| {
            let cut = &o.cell_cuts[c.cut_first as usize..(c.cut_first + c.n_cut) as usize];
            (cut.to_vec(), o.partials_of(c))
        };
        if ca != cb || sets(&a, ca) != sets(&b, cb) {
            differ += 1;
            if differ < 5 {
                eprintln!("cell {i}: accelerated {ca:?} vs brute force {cb:?}");
            }
        }
    }
    assert_eq!(differ, 0, "{differ} of {} cells differ", a.cells.len());
    assert_eq!(a.cells, b.cells);
    assert_eq!(a.cell_cuts, b.cell_cuts);
    assert_eq!(a.cell_partials, b.cell_partials);
    assert_eq!(a.partial_bases, b.partial_bases);
    assert_eq!(a.partial_wide, b.partial_wide);
    assert_eq!(a.cut_aggregates, b.cut_aggregates);
}

#[test]
fn accelerated_equals_brute_force_on_the_cornell_box() {
    check(
        "scenes/cornell-box/cornell.obj",
        BakeParams {
            light_paths: Some(128),
            cells: 1024,
            cell_samples: 16,
            ..BakeParams::default()
        },
    );
}

#[test]
fn accelerated_equals_brute_force_in_the_office() {
    check(
        "scenes/office-floor/office-floor.obj",
        BakeParams {
            light_paths: Some(200),
            cells: 1500,
            cell_samples: 12,
            ..BakeParams::default()
        },
    );
}
