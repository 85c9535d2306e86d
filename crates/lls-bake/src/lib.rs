//! # lls-bake
//!
//! The precompute stage of lls. [`bake`] turns a loaded scene into the arrays
//! the cache stores:
//!
//! 1. **VPLs** ([`vpl`]): light paths from the emitters (Keller 1997), one VPL
//!    on the light per path plus one per diffuse bounce.
//! 2. **Cells** ([`cells`]): surface sampling points (SSPs) from uniformly
//!    distributed global lines, a kd-tree over them, and further global-line
//!    hits assigned to their cell as the cell's sample points.
//! 3. **Local light sets** ([`lightsets`]): every cell shadow-tests every VPL
//!    that can reach it from each of its sample points and files it as fully
//!    visible (with its expected contribution, for importance sampling),
//!    partly visible (with its visibility fraction) or invisible.
//!
//! The output depends only on the scene, the [`BakeParams`] and the seed:
//! every random number is drawn from a counter-based generator keyed by the
//! item it belongs to, and parallel results are gathered in item order, so
//! the cache is byte-identical at any thread count.
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "`!(x > 0.0)` rejects NaN together with the non-positive values, on purpose"
)]

pub mod cells;
pub mod lightsets;
pub mod shaft;
pub mod vpl;

use lls_core::baked::{Baked, BakedFrame};
use lls_core::bvh::{BvhData, BvhError, Tracer, build_bvh};
use lls_core::records::{CellEntry, CellInfo, Emitter, KdNode, Ssp, Vpl};
use lls_core::scene::Scene;
use std::collections::BTreeMap;
use std::time::Instant;

pub use lls_core::progress::{self, Progress};

/// Streams of the counter-based generator, one per kind of random decision,
/// so that changing one phase's sample count never shifts another's numbers.
pub mod streams {
    /// Light paths (beyond the Halton dimensions).
    pub const LIGHT_PATH: u64 = 1;
    /// Global lines that seed the cells (SSPs).
    pub const SSP_LINES: u64 = 2;
    /// Global lines that give each cell its sample points.
    pub const SAMPLE_LINES: u64 = 3;
}

/// What the bake is asked to do. The defaults are the measured ones that the
/// README and `bake --help` document.
#[derive(Clone, Debug, PartialEq)]
pub struct BakeParams {
    /// Number of light paths; each deposits one VPL on a light and one per
    /// diffuse bounce.
    pub light_paths: u64,
    /// Most reflector VPLs per light path (Russian roulette on albedo ends
    /// most paths sooner).
    pub max_bounces: u32,
    /// Number of cells (SSPs).
    pub cells: u32,
    /// Mean number of sample points per cell, the SSP itself included.
    pub cell_samples: u32,
    /// A cell with fewer sample points than this has no local light set:
    /// render shadow-tests every VPL there.
    pub min_cell_samples: u32,
    /// Seed of every random decision.
    pub seed: u64,
    /// Cell compatibility: minimum cosine between normals.
    pub normal_cos: f32,
    /// Cell compatibility: maximum offset from the SSP's tangent plane, as a
    /// fraction of the distance.
    pub plane_slope: f32,
    /// Cell compatibility: maximum distance to the SSP, in multiples of the
    /// mean SSP spacing `sqrt(2 * area / (pi * cells))`.
    pub max_dist_spacings: f32,
    /// Accelerate the visibility tests: cull VPL clusters behind a cell,
    /// try the cell's recent occluders first, and resolve a cell's rays
    /// toward a VPL against the triangles of one shaft query instead of
    /// tracing each through the BVH. The light sets are the same either way
    /// (a test checks it); `false` traces every ray, to measure the gain.
    pub shafts: bool,
    /// Widen each cell's sets by its neighbours' (see
    /// [`lightsets::NEIGHBOURS`]): VPLs a neighbour sees, or does not see
    /// fully, become partly visible, so that a sampling miss costs shadow
    /// rays instead of missing light or a leak.
    pub dilate: bool,
}

impl Default for BakeParams {
    fn default() -> Self {
        BakeParams {
            light_paths: 1024,
            max_bounces: 16,
            cells: 8192,
            cell_samples: 25,
            min_cell_samples: 4,
            seed: 1,
            normal_cos: 0.8,
            plane_slope: 0.5,
            max_dist_spacings: 6.0,
            shafts: true,
            dilate: true,
        }
    }
}

/// Why a bake failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BakeError {
    /// The scene has no emitter.
    #[error("no light: no material has Ke > 0")]
    NoLight,
    /// The scene has no triangle.
    #[error("empty scene: no triangles")]
    EmptyScene,
    /// A parameter is out of range.
    #[error("bad parameter {name}: {why}")]
    BadParam {
        /// The parameter (its command-line name).
        name: &'static str,
        /// What is wrong with it.
        why: String,
    },
    /// The BVH could not be used (an internal error: the bake built it).
    #[error(transparent)]
    Bvh(#[from] BvhError),
}

/// Everything a bake produces: the arrays the cache stores (beside the
/// scene's own, see [`BakeOutput::baked`]), and figures.
pub struct BakeOutput {
    /// The BVH over the scene's triangles.
    pub bvh: BvhData,
    /// Emitting triangles with their power CDF.
    pub emitters: Vec<Emitter>,
    /// Virtual point lights, in Morton order of position.
    pub vpls: Vec<Vpl>,
    /// Surface sampling points, one per cell.
    pub ssps: Vec<Ssp>,
    /// The flat kd-tree over `ssps`.
    pub kd_nodes: Vec<KdNode>,
    /// One header per cell.
    pub cells: Vec<CellInfo>,
    /// The cells' local light sets.
    pub cell_entries: Vec<CellEntry>,
    /// The cell rule (render must use the same) and the bounding sphere.
    pub frame: BakedFrame,
    /// Summary figures by name: counts and shares, which depend only on the
    /// inputs (they go into the cache).
    pub figures: BTreeMap<String, f64>,
    /// Seconds per phase, by phase name (`bvh`, `vpls`, `cells`,
    /// `lightsets`): they vary run to run, so they stay out of the cache.
    pub timings: BTreeMap<&'static str, f64>,
}

impl BakeOutput {
    /// The bake's arrays with those of `scene` (which it was baked from), as
    /// the one view the cache writes and render reads.
    pub fn baked<'a>(&'a self, scene: &'a Scene) -> Baked<'a> {
        Baked {
            triangles: &scene.triangles,
            tri_material: &scene.tri_material,
            materials: &scene.materials,
            bvh_nodes: &self.bvh.nodes,
            bvh_tris: &self.bvh.packs,
            emitters: &self.emitters,
            vpls: &self.vpls,
            ssps: &self.ssps,
            kd_nodes: &self.kd_nodes,
            cells: &self.cells,
            cell_entries: &self.cell_entries,
            frame: self.frame,
        }
    }
}

/// The scene's bounding sphere (centre of the box, half its diagonal), never
/// of zero radius.
pub fn bounding_sphere(scene: &Scene) -> (glam::Vec3, f32) {
    let (lo, hi) = scene.bounds();
    let c = (lo + hi) * 0.5;
    let r = ((hi - lo) * 0.5).length();
    let r = if r > 0.0 && r.is_finite() {
        r
    } else {
        c.abs().max_element().max(1.0) * 1e-3
    };
    (c, r)
}

/// Runs the whole precompute. `progress` receives phase starts, ticks and
/// ends (see [`Progress`]).
pub fn bake(
    scene: &Scene,
    params: &BakeParams,
    progress: &dyn Progress,
) -> Result<BakeOutput, BakeError> {
    if scene.triangles.is_empty() {
        return Err(BakeError::EmptyScene);
    }
    check_params(params)?;
    let emitters = scene.emitters();
    if emitters.is_empty() {
        return Err(BakeError::NoLight);
    }
    let mut stats = BTreeMap::new();
    let mut timings = BTreeMap::new();

    let t = Instant::now();
    progress.phase("bvh", 1);
    let bvh = build_bvh(&scene.triangles);
    progress.done();
    timings.insert("bvh", t.elapsed().as_secs_f64());
    let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles)?;
    let (center, radius) = bounding_sphere(scene);

    let t = Instant::now();
    let vpls = vpl::generate(scene, &emitters, &tracer, params, progress);
    // Stored in Morton order: consecutive VPLs are close in space, and so
    // are consecutive entries of every light set (sorted by VPL index),
    // which lets render's systematic sampling stratify them over space.
    let vpls: Vec<_> = lightsets::spatial_order(&vpls)
        .into_iter()
        .map(|i| vpls[i as usize])
        .collect();
    timings.insert("vpls", t.elapsed().as_secs_f64());
    let on_light = vpls
        .iter()
        .filter(|v| v.kind == lls_core::records::VPL_ON_LIGHT)
        .count();
    stats.insert("vpls".into(), vpls.len() as f64);
    stats.insert("vpls_on_lights".into(), on_light as f64);
    stats.insert("vpls_bounced".into(), (vpls.len() - on_light) as f64);

    let t = Instant::now();
    let cellset = cells::build(scene, &tracer, center, radius, params, progress);
    timings.insert("cells", t.elapsed().as_secs_f64());
    cellset.add_stats(&mut stats);

    let t = Instant::now();
    let shaft = shaft::ShaftQuery::new(tracer);
    let sets = lightsets::classify(
        &tracer,
        params.shafts.then_some(&shaft),
        &vpls,
        &cellset,
        radius,
        params,
        progress,
    );
    timings.insert("lightsets", t.elapsed().as_secs_f64());
    sets.add_stats(&mut stats);

    Ok(BakeOutput {
        bvh,
        emitters,
        vpls,
        ssps: cellset.ssps,
        kd_nodes: cellset.kd_nodes,
        cells: sets.cells,
        cell_entries: sets.entries,
        frame: BakedFrame {
            rule: cellset.rule,
            scene_center: center.to_array(),
            scene_radius: radius,
        },
        figures: stats,
        timings,
    })
}

fn check_params(p: &BakeParams) -> Result<(), BakeError> {
    let bad = |name, why: &str| {
        Err(BakeError::BadParam {
            name,
            why: why.to_string(),
        })
    };
    if p.light_paths == 0 {
        return bad("--light-paths", "must be at least 1");
    }
    if p.light_paths > (1 << 32) {
        return bad("--light-paths", "must be at most 2^32");
    }
    if p.cells == 0 {
        return bad("--cells", "must be at least 1");
    }
    if p.cell_samples == 0 {
        return bad("--cell-samples", "must be at least 1");
    }
    if u64::from(p.cells) * u64::from(p.cell_samples) > 1 << 31 {
        return bad("--cell-samples", "cells x cell samples must be below 2^31");
    }
    if !(p.normal_cos > -1.0 && p.normal_cos <= 1.0) {
        return bad("--normal-cos", "must be in (-1, 1]");
    }
    if !(p.plane_slope >= 0.0 && p.plane_slope.is_finite()) {
        return bad("--plane-slope", "must be finite and >= 0");
    }
    if !(p.max_dist_spacings > 0.0 && p.max_dist_spacings.is_finite()) {
        return bad("--max-dist", "must be finite and > 0");
    }
    Ok(())
}
