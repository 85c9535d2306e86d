//! Light-set classification benchmark at the cell density of a large bake.
//!
//! Bake time depends on the cells' size (a bigger cell's shafts are more
//! crowded), so a bake with fewer cells is not a faithful small copy of a
//! big one. This builds the VPLs (as the bake does, in Morton order) and
//! *all* the cells of the given configuration, then classifies only every
//! `STRIDE`-th cell (no dilation), and prints the time, the counters and a
//! hash of the light sets (which must not change when the classification is
//! sped up).
//!
//! `cargo run --release -p lls-bake --example lsbench -- SCENE.obj LIGHT_PATHS CELLS CELL_SAMPLES STRIDE`
//! (for example `scenes/office-floor/office-floor.obj 4200 150000 25 16`).

use lls_bake::cells::CellSet;
use lls_bake::progress::Silent;
use lls_bake::{BakeParams, bounding_sphere, cells, lightsets, vpl};
use lls_core::bvh::{Tracer, build_bvh};
use lls_core::obj::load_obj;
use std::collections::BTreeMap;
use std::hash::{DefaultHasher, Hash, Hasher};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 6 {
        eprintln!("usage: lsbench SCENE.obj LIGHT_PATHS CELLS CELL_SAMPLES STRIDE");
        std::process::exit(2);
    }
    let num = |i: usize| -> u64 { args[i].parse().expect("a number") };
    let (scene, _) = load_obj(std::path::Path::new(&args[1])).expect("load scene");
    let params = BakeParams {
        light_paths: Some(num(2)),
        cells: num(3) as u32,
        cell_samples: num(4) as u32,
        dilate: false,
        ..BakeParams::default()
    };
    let stride = num(5).max(1) as usize;
    let bvh = build_bvh(&scene.triangles);
    let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles).expect("bvh");
    let (center, radius) = bounding_sphere(&scene);
    let emitters = scene.emitters();
    let vpls = vpl::generate(&scene, &emitters, &tracer, &params, &Silent);
    let all = cells::build(&scene, &tracer, center, radius, &params, &Silent);
    let mut sub = CellSet {
        ssps: Vec::new(),
        ssp_points: Vec::new(),
        kd_nodes: Vec::new(),
        rule: all.rule,
        offsets: vec![0],
        samples: Vec::new(),
        unassigned: 0,
        coverage_cells: 0,
        lines: 0,
    };
    for c in (0..all.ssps.len()).step_by(stride) {
        sub.ssps.push(all.ssps[c]);
        sub.ssp_points.push(all.ssp_points[c]);
        let (lo, hi) = (all.offsets[c] as usize, all.offsets[c + 1] as usize);
        sub.samples.extend_from_slice(&all.samples[lo..hi]);
        sub.offsets.push(sub.samples.len() as u32);
    }
    let t = Instant::now();
    let groups = lls_core::scene::emitter_groups(
        &emitters,
        &scene.triangles,
        params.light_paths.unwrap_or(0),
        radius,
    );
    let sets = lightsets::classify(
        &tracer,
        &vpls,
        (&emitters, &groups),
        &sub,
        radius,
        &params,
        &Silent,
    );
    let secs = t.elapsed().as_secs_f64();
    let mut h = DefaultHasher::new();
    for c in &sets.cells {
        bytemuck::bytes_of(c).hash(&mut h);
    }
    for e in &sets.cuts {
        bytemuck::bytes_of(e).hash(&mut h);
    }
    for e in &sets.partials {
        bytemuck::bytes_of(e).hash(&mut h);
    }
    let mut stats = BTreeMap::new();
    sets.add_stats(&mut stats);
    println!(
        "{} vpls, {} of {} cells, light sets {secs:.2} s, hash {:016x}",
        vpls.len(),
        sub.ssps.len(),
        all.ssps.len(),
        h.finish()
    );
    for (k, v) in &stats {
        println!("  {k} {v}");
    }
}
