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
mod dilate;
mod entries;
mod occluders;
mod order;
#[cfg(test)]
mod testing;

pub use dilate::NEIGHBOURS;
pub use order::{CLUSTER, Cluster, clusters, in_spatial_order, spatial_order};

use crate::cells::CellSet;
use crate::{BakeParams, Progress};
use lls_core::bvh::Tracer;
use lls_core::records::{CellEntry, CellInfo, Vpl};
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
    /// All cells' entries, cell after cell.
    pub entries: Vec<CellEntry>,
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
        stats.insert("cell_entries".into(), self.entries.len() as f64);
    }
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
    partial_set: Vec<CellEntry>,
    /// The counters of [`LightSets`] (`full`, `partial`, `occluded` and
    /// `culled` count pairs).
    rays: u64,
    traversals: u64,
    shaft_queries: u64,
    shaft_overflows: u64,
    tri_tests: u64,
    cluster_culls: u64,
    cluster_blocks: u64,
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
    let clusters = clusters(vpls);
    let inputs = cell::Inputs {
        tracer,
        brute_force: params.brute_force,
        vpls,
        clusters: &clusters,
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
    let total: usize = results
        .iter()
        .map(|r| r.full_set.len() + r.partial_set.len())
        .sum();
    let mut sets = LightSets {
        cells: Vec::with_capacity(n),
        entries: Vec::with_capacity(total),
        ..LightSets::default()
    };
    for (c, r) in results.into_iter().enumerate() {
        let mut info = r.info;
        info.first = sets.entries.len() as u32;
        if info.n_samples == 0 {
            sets.cells_without_set += 1;
        }
        let cell = match widened.get(c) {
            Some(w) => {
                sets.pairs_demoted += w.demoted;
                sets.pairs_added += w.added;
                entries::cell_entries(&w.full, &w.partial, &mut info)
            }
            None => entries::cell_entries(&r.full_set, &r.partial_set, &mut info),
        };
        sets.entries.extend_from_slice(&cell);
        sets.cells.push(info);
        sets.count(&r);
    }
    sets
}
