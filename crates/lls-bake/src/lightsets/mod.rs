//! Local light sets: per cell, which VPLs are fully, partly or not visible.
//!
//! For every cell and VPL, each of the cell's sample points where the two
//! face each other (the point is in front of the VPL and the VPL in front
//! of the point's side) casts a shadow ray:
//!
//! - visible from all of them: **fully visible**; render adds it without a
//!   shadow ray. Its expected contribution, the mean over *all* the cell's
//!   samples of `luminance(flux) * G` (with `G` clamped at a small distance
//!   relative to the scene, so a VPL touching the cell cannot take all the
//!   weight), drives render's importance sampling;
//! - visible from some: **partly visible**, with the visible fraction;
//!   render shadow-tests it;
//! - visible from none (or facing none of the samples): **invisible**, not
//!   stored; render skips it.
//!
//! Each cell's fully visible entries carry an inclusive CDF over
//! `E_i + 0.01 * mean(E)`: the small uniform share keeps every fully visible
//! VPL's probability above zero, so sampling stays unbiased even where the
//! samples under-estimate a VPL.
//!
//! Here: [`classify`], the whole phase. Its parts: `cell` classifies one
//! cell (and finds the verdicts fast), `occluders` holds what a cell knows
//! of its occluders, `order` the VPLs' Morton order and clusters, `dilate`
//! widens the sets by the neighbours', `entries` builds a cell's stored
//! entries.

mod cell;
mod cut;
mod dilate;
mod entries;
mod occluders;
mod order;
#[cfg(test)]
mod testing;

pub use cut::{CLAMP_NEIGHBOURS, MAX_CLAMP, MIN_CLAMP};
pub use dilate::NEIGHBOURS;
pub use order::{CLUSTER, Cluster, clusters, in_spatial_order, spatial_order};

use crate::cells::{CellSet, SidePoint};
use crate::tree::LightTree;
use crate::{BakeParams, Progress};
use glam::Vec3;
use lls_core::bvh::Tracer;
use lls_core::cells::CELL_REACH;
use lls_core::records::{CellInfo, CutEntry, PartialEntry, Vpl};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// The geometry-term clamp of the importance weights, relative to the scene
/// radius.
pub const IMPORTANCE_CLAMP: f32 = 1e-2;

/// Share of the uniform component in each cell's importance distribution.
pub const UNIFORM_SHARE: f32 = 0.01;

/// The classified light sets and their figures.
#[derive(Default)]
pub struct LightSets {
    /// One header per cell.
    pub cells: Vec<CellInfo>,
    /// All cells' cuts, cell after cell.
    pub cuts: Vec<CutEntry>,
    /// All cells' partly visible VPLs, cell after cell.
    pub partials: Vec<PartialEntry>,
    /// Fully visible (cell, VPL) pairs the cuts stand for.
    pub cut_vpls: u64,
    /// The light tree the cuts index.
    pub tree: LightTree,
    /// Shadow rays resolved (one per facing sample point and VPL).
    pub shadow_rays: u64,
    /// Of those, rays traced through the BVH one by one.
    pub traversals: u64,
    /// Shaft queries that resolved a (cell, VPL) pair's rays.
    pub shaft_queries: u64,
    /// Shaft queries that found too many triangles (rays traced instead).
    pub shaft_overflows: u64,
    /// Ray–triangle tests against shaft candidates.
    pub tri_tests: u64,
    /// VPL clusters culled whole for a cell (behind all its samples).
    pub cluster_culls: u64,
    /// VPL clusters found invisible whole by one cached occluder.
    pub cluster_blocks: u64,
    /// Capsule queries for whole clusters (can anything block them?).
    pub cluster_shafts: u64,
    /// VPL clusters no triangle can block (filed without a ray).
    pub cluster_clears: u64,
    /// VPLs found invisible by one cached occluder, without a ray.
    pub vpl_blocks: u64,
    /// (cell, VPL) pairs found fully visible.
    pub pairs_full: u64,
    /// (cell, VPL) pairs found partly visible.
    pub pairs_partial: u64,
    /// (cell, VPL) pairs found invisible after shadow rays.
    pub pairs_occluded: u64,
    /// (cell, VPL) pairs culled without a ray (facing away at every sample).
    pub pairs_culled: u64,
    /// Fully visible pairs made partly visible by a neighbour (dilation).
    pub pairs_demoted: u64,
    /// Invisible pairs made partly visible by a neighbour (dilation).
    pub pairs_added: u64,
    /// Cells with too few samples to get a light set.
    pub cells_without_set: u64,
}

impl LightSets {
    /// Adds the light-set figures to a bake summary.
    pub fn add_stats(&self, stats: &mut BTreeMap<String, f64>) {
        let pairs = (self.pairs_full + self.pairs_partial + self.pairs_occluded + self.pairs_culled)
            .max(1) as f64;
        stats.insert("shadow_rays".into(), self.shadow_rays as f64);
        stats.insert("ray_traversals".into(), self.traversals as f64);
        stats.insert("shaft_queries".into(), self.shaft_queries as f64);
        stats.insert("shaft_overflows".into(), self.shaft_overflows as f64);
        stats.insert("shaft_triangle_tests".into(), self.tri_tests as f64);
        stats.insert("cluster_culls".into(), self.cluster_culls as f64);
        stats.insert("cluster_blocks".into(), self.cluster_blocks as f64);
        stats.insert("cluster_shafts".into(), self.cluster_shafts as f64);
        stats.insert("cluster_clears".into(), self.cluster_clears as f64);
        stats.insert("vpl_blocks".into(), self.vpl_blocks as f64);
        stats.insert("pairs_full".into(), self.pairs_full as f64);
        stats.insert("pairs_partial".into(), self.pairs_partial as f64);
        stats.insert(
            "pairs_invisible".into(),
            (self.pairs_occluded + self.pairs_culled) as f64,
        );
        stats.insert("pairs_culled".into(), self.pairs_culled as f64);
        stats.insert("share_full".into(), self.pairs_full as f64 / pairs);
        stats.insert("share_partial".into(), self.pairs_partial as f64 / pairs);
        stats.insert(
            "share_invisible".into(),
            (self.pairs_occluded + self.pairs_culled) as f64 / pairs,
        );
        stats.insert("cells_without_set".into(), self.cells_without_set as f64);
        stats.insert("pairs_demoted".into(), self.pairs_demoted as f64);
        stats.insert("pairs_added".into(), self.pairs_added as f64);
        stats.insert("cut_entries".into(), self.cuts.len() as f64);
        stats.insert("partial_entries".into(), self.partials.len() as f64);
        stats.insert("cut_vpls".into(), self.cut_vpls as f64);
    }
}

/// A partly visible VPL of a cell as classification finds it: its index and
/// the fraction of the cell's facing samples that see it (0 for one added
/// by dilation, 1 for one demoted by it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Partial {
    pub vpl: u32,
    pub visible: f32,
}

/// One cell's classification (before dilation) and its counters.
#[derive(Default)]
struct CellResult {
    /// The header; `first`, `n_full`, `n_partial` and `full_total` are
    /// filled when the entries are built.
    info: CellInfo,
    /// Fully visible VPLs with their expected contributions, by VPL index.
    full_set: Vec<(u32, f32)>,
    /// Partly visible VPLs with their visible fractions, by VPL index.
    partial_set: Vec<Partial>,
    /// The counters of [`LightSets`] (`full`, `partial`, `occluded` and
    /// `culled` count pairs).
    rays: u64,
    traversals: u64,
    shaft_queries: u64,
    shaft_overflows: u64,
    tri_tests: u64,
    cluster_culls: u64,
    cluster_blocks: u64,
    cluster_shafts: u64,
    cluster_clears: u64,
    vpl_blocks: u64,
    full: u64,
    partial: u64,
    occluded: u64,
    culled: u64,
}

impl LightSets {
    /// Adds one cell's counters.
    fn count(&mut self, r: &CellResult) {
        self.shadow_rays += r.rays;
        self.traversals += r.traversals;
        self.shaft_queries += r.shaft_queries;
        self.shaft_overflows += r.shaft_overflows;
        self.tri_tests += r.tri_tests;
        self.cluster_culls += r.cluster_culls;
        self.cluster_blocks += r.cluster_blocks;
        self.cluster_shafts += r.cluster_shafts;
        self.cluster_clears += r.cluster_clears;
        self.vpl_blocks += r.vpl_blocks;
        self.pairs_full += r.full;
        self.pairs_partial += r.partial;
        self.pairs_occluded += r.occluded;
        self.pairs_culled += r.culled;
    }
}

/// Classifies every VPL for every cell, then dilates the sets (if
/// `params.dilate`) and builds the cells' entries.
///
/// `vpls` must be in Morton order ([`in_spatial_order`]; the bake's VPLs
/// are, see [`crate::vpl::generate`]): the cells visit them in that order in
/// [`Cluster`]s of consecutive ones, and the entries store their indices.
/// With `params.brute_force` every ray is traced through the BVH; the
/// light sets are the same either way.
pub fn classify(
    tracer: &Tracer,
    vpls: &[Vpl],
    cells: &CellSet,
    scene_radius: f32,
    params: &BakeParams,
    progress: &dyn Progress,
) -> LightSets {
    debug_assert!(in_spatial_order(vpls), "the VPLs are not in Morton order");
    let n = cells.ssps.len();
    progress.phase("light sets", n as u64);
    let dmin = IMPORTANCE_CLAMP * scene_radius;
    let groups = order::cluster_levels(&clusters(vpls));
    let inputs = cell::Inputs {
        tracer,
        brute_force: params.brute_force,
        vpls,
        groups: &groups,
        cells,
        dmin2: dmin * dmin,
        min_samples: params.min_cell_samples,
    };
    let results: Vec<CellResult> = (0..n)
        .into_par_iter()
        .map(|c| {
            let r = cell::classify_cell(&inputs, c);
            progress.tick(1);
            r
        })
        .collect();
    progress.done();

    let widened = if params.dilate {
        dilate::dilate(&results, cells, vpls)
    } else {
        Vec::new()
    };
    progress.phase("cuts", n as u64);
    let tree = LightTree::build(vpls, params.seed);
    let finished: Vec<(CellInfo, Vec<CutEntry>, Vec<PartialEntry>, u64)> = (0..n)
        .into_par_iter()
        .map(|c| {
            let r = &results[c];
            let (full, partial) = match widened.get(c) {
                Some(w) => (&w.full, &w.partial),
                None => (&r.full_set, &r.partial_set),
            };
            let out = finish_cell(
                &tree,
                vpls,
                cells,
                c,
                r.info,
                full,
                partial,
                scene_radius,
                params,
            );
            progress.tick(1);
            out
        })
        .collect();
    progress.done();
    let mut sets = LightSets::default();
    for (c, r) in results.iter().enumerate() {
        if r.info.n_samples == 0 {
            sets.cells_without_set += 1;
        }
        if let Some(w) = widened.get(c) {
            sets.pairs_demoted += w.demoted;
            sets.pairs_added += w.added;
        }
        sets.count(r);
    }
    for (mut info, cut, partial, covered) in finished {
        info.cut_first = sets.cuts.len() as u32;
        info.partial_first = sets.partials.len() as u32;
        sets.cuts.extend_from_slice(&cut);
        sets.partials.extend_from_slice(&partial);
        sets.cells.push(info);
        sets.cut_vpls += covered;
    }
    sets.tree = tree;
    sets
}

/// Cell `c`'s clamp distance, cut and entries from its final sets.
#[allow(
    clippy::too_many_arguments,
    reason = "one cell's sets and the bake's context"
)]
fn finish_cell(
    tree: &LightTree,
    vpls: &[Vpl],
    cells: &CellSet,
    c: usize,
    mut info: CellInfo,
    full: &[(u32, f32)],
    partial: &[Partial],
    scene_radius: f32,
    params: &BakeParams,
) -> (CellInfo, Vec<CutEntry>, Vec<PartialEntry>, u64) {
    let ssp = Vec3::from(cells.ssps[c].pos);
    let ids: Vec<u32> = full.iter().map(|f| f.0).collect();
    (info.clamp, info.light_clamp) = cut::cell_clamps(ssp, vpls, &ids, partial, scene_radius);
    if info.n_samples == 0 {
        return (info, Vec::new(), Vec::new(), 0);
    }
    let lo = cells.offsets[c] as usize;
    let hi = cells.offsets[c + 1] as usize;
    let mut pts: Vec<SidePoint> = std::iter::once(cells.ssp_points[c])
        .chain(cells.samples[lo..hi].iter().copied())
        .collect();
    let n_samples = pts.len();
    // The cut must hold wherever render uses the cell: up to its reach from
    // the SSP, beyond the samples.
    pts.extend(cut::reach_points(
        &cells.ssp_points[c],
        CELL_REACH * info.radius,
    ));
    let clamps = cut::Clamps {
        reflect2: info.clamp * info.clamp,
        light2: info.light_clamp * info.light_clamp,
        lights: vpls.partition_point(|v| v.kind == lls_core::records::VPL_ON_LIGHT) as u32,
    };
    let cut = cut::build_cut(tree, vpls, &pts, &ids, &clamps, params.cut_error);
    let geometry = cut::mean_geometry(vpls, &pts[..n_samples], partial, &clamps);
    let (cut_entries, partials) = entries::cell_entries(&cut, partial, &geometry, vpls, &mut info);
    (info, cut_entries, partials, ids.len() as u64)
}
