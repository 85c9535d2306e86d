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
//! Here: [`classify`], the whole phase, in two steps a sharded bake runs
//! apart: [`first_pass`] (each cell on its own, the expensive part; a shard
//! does its [`Shard`]'s cells) and [`finish`] (dilation, which needs every
//! cell's first pass, and the cuts). Its parts: `cell` classifies one
//! cell (and finds the verdicts fast), `occluders` holds what a cell knows
//! of its occluders, `order` the VPLs' Morton order and clusters, `dilate`
//! widens the sets by the neighbours', `entries` builds a cell's stored
//! entries.

mod cell;
mod cut;
mod dilate;
mod entries;
mod far;
mod occluders;
mod order;
mod patches;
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
use lls_core::light::{
    Clamps, DEFAULT_CLAMP_SCALE, NearBound, clamp_factor, partial_sampling, seen_vpls,
    vpl_luminances, vpl_positions,
};
use lls_core::records::{
    CellEmitter, CellFar, CellInfo, CutAggregate, CutEntry, Emitter, PartialEntry, VPL_ON_LIGHT,
    Vpl,
};
use lls_core::shard::{FirstPassCell, FirstPassPartial, FirstPassRecords, FullEntry};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};

/// The geometry-term clamp of the importance weights, relative to the scene
/// radius.
pub const IMPORTANCE_CLAMP: f32 = 1e-2;

/// A [`CutAggregate`]'s size in 32-bit words (its bytes are its key).
const AGGREGATE_WORDS: usize = size_of::<CutAggregate>() / 4;

/// Cells finished at a time (see [`finish`]).
const FINISH_CHUNK: usize = 1024;

pub use lls_core::light::UNIFORM_SHARE;

/// The classified light sets and their figures.
#[derive(Default)]
pub struct LightSets {
    /// One header per cell.
    pub cells: Vec<CellInfo>,
    /// All cells' cuts, cell after cell.
    pub cuts: Vec<CutEntry>,
    /// All cells' partly visible VPLs, cell after cell.
    pub partials: Vec<PartialEntry>,
    /// All cells' emitter entries, cell after cell (none with
    /// `--direct vpls`).
    pub emitters: Vec<CellEmitter>,
    /// Each cell's far field.
    pub cell_far: Vec<CellFar>,
    /// Every cell's block CDF over its partly visible entries
    /// (`CellInfo::block_first`), cell after cell.
    pub blocks: Vec<u32>,
    /// Every cell's partly visible entries' within-block weights
    /// (`lls_core::light::partial_within`), entry for entry beside
    /// [`LightSets::partials`].
    pub within: Vec<u8>,
    /// How many VPLs each cell's points see by its stored sets
    /// (`lls_core::light::seen_vpls`: what render widens its clamp by).
    pub seen: Vec<f64>,
    /// Cut nodes the far fields stand for.
    pub far_nodes: u64,
    /// Fully visible (cell, VPL) pairs the cuts stand for.
    pub cut_vpls: u64,
    /// The aggregate nodes the cuts index (node `|vpls| + i` is
    /// `aggregates[i]`), cell after cell.
    pub aggregates: Vec<CutAggregate>,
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
        stats.insert("far_nodes".into(), self.far_nodes as f64);
        stats.insert(
            "far_cells".into(),
            self.cell_far.iter().filter(|f| f.n_far > 0).count() as f64,
        );
        stats.insert("partial_entries".into(), self.partials.len() as f64);
        stats.insert("partial_blocks".into(), self.blocks.len() as f64);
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

/// The first pass's counters (the [`LightSets`] figures that the per-cell
/// classification finds), summed over a set of cells. Integer sums, so a
/// sharded bake's merge adds its parts' to exactly the one-machine figures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// [`LightSets::shadow_rays`].
    pub shadow_rays: u64,
    /// [`LightSets::traversals`].
    pub traversals: u64,
    /// [`LightSets::shaft_queries`].
    pub shaft_queries: u64,
    /// [`LightSets::shaft_overflows`].
    pub shaft_overflows: u64,
    /// [`LightSets::tri_tests`].
    pub tri_tests: u64,
    /// [`LightSets::cluster_culls`].
    pub cluster_culls: u64,
    /// [`LightSets::cluster_blocks`].
    pub cluster_blocks: u64,
    /// [`LightSets::cluster_shafts`].
    pub cluster_shafts: u64,
    /// [`LightSets::cluster_clears`].
    pub cluster_clears: u64,
    /// [`LightSets::vpl_blocks`].
    pub vpl_blocks: u64,
    /// [`LightSets::pairs_full`].
    pub pairs_full: u64,
    /// [`LightSets::pairs_partial`].
    pub pairs_partial: u64,
    /// [`LightSets::pairs_occluded`].
    pub pairs_occluded: u64,
    /// [`LightSets::pairs_culled`].
    pub pairs_culled: u64,
}

impl Counters {
    /// Every counter with its name (the names partial files store).
    pub fn fields(&self) -> [(&'static str, u64); 14] {
        [
            ("shadow_rays", self.shadow_rays),
            ("traversals", self.traversals),
            ("shaft_queries", self.shaft_queries),
            ("shaft_overflows", self.shaft_overflows),
            ("tri_tests", self.tri_tests),
            ("cluster_culls", self.cluster_culls),
            ("cluster_blocks", self.cluster_blocks),
            ("cluster_shafts", self.cluster_shafts),
            ("cluster_clears", self.cluster_clears),
            ("vpl_blocks", self.vpl_blocks),
            ("pairs_full", self.pairs_full),
            ("pairs_partial", self.pairs_partial),
            ("pairs_occluded", self.pairs_occluded),
            ("pairs_culled", self.pairs_culled),
        ]
    }

    /// The counters from their [`Counters::fields`] names; `None` when one
    /// is missing or an unknown name is present.
    pub fn from_fields(map: &BTreeMap<String, u64>) -> Option<Counters> {
        let mut c = Counters::default();
        if map.len() != c.fields().len() {
            return None;
        }
        let get = |k: &str| map.get(k).copied();
        c.shadow_rays = get("shadow_rays")?;
        c.traversals = get("traversals")?;
        c.shaft_queries = get("shaft_queries")?;
        c.shaft_overflows = get("shaft_overflows")?;
        c.tri_tests = get("tri_tests")?;
        c.cluster_culls = get("cluster_culls")?;
        c.cluster_blocks = get("cluster_blocks")?;
        c.cluster_shafts = get("cluster_shafts")?;
        c.cluster_clears = get("cluster_clears")?;
        c.vpl_blocks = get("vpl_blocks")?;
        c.pairs_full = get("pairs_full")?;
        c.pairs_partial = get("pairs_partial")?;
        c.pairs_occluded = get("pairs_occluded")?;
        c.pairs_culled = get("pairs_culled")?;
        Some(c)
    }

    /// Adds one cell's counters.
    fn add_cell(&mut self, r: &CellResult) {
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

    /// Adds another set of cells' counters (saturating: parts read from
    /// files cannot make it overflow).
    pub fn add(&mut self, o: &Counters) {
        let sum = |a: &mut u64, b: u64| *a = a.saturating_add(b);
        sum(&mut self.shadow_rays, o.shadow_rays);
        sum(&mut self.traversals, o.traversals);
        sum(&mut self.shaft_queries, o.shaft_queries);
        sum(&mut self.shaft_overflows, o.shaft_overflows);
        sum(&mut self.tri_tests, o.tri_tests);
        sum(&mut self.cluster_culls, o.cluster_culls);
        sum(&mut self.cluster_blocks, o.cluster_blocks);
        sum(&mut self.cluster_shafts, o.cluster_shafts);
        sum(&mut self.cluster_clears, o.cluster_clears);
        sum(&mut self.vpl_blocks, o.vpl_blocks);
        sum(&mut self.pairs_full, o.pairs_full);
        sum(&mut self.pairs_partial, o.pairs_partial);
        sum(&mut self.pairs_occluded, o.pairs_occluded);
        sum(&mut self.pairs_culled, o.pairs_culled);
    }
}

/// Which cells a shard of a sharded bake classifies: cell `c` belongs to
/// shard `c % count` (interleaved, so every shard gets a like mix of
/// cheap and expensive cells, and of the coverage cells, which come last).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    index: u32,
    count: u32,
}

impl Shard {
    /// The whole bake: one shard of one.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count` (`index < count`, `count >= 1`).
    pub fn new(index: u32, count: u32) -> Option<Shard> {
        (index < count).then_some(Shard { index, count })
    }

    /// Its index.
    pub fn index(self) -> u32 {
        self.index
    }

    /// The number of shards.
    pub fn count(self) -> u32 {
        self.count
    }

    /// Its cells among `n`, in increasing order.
    pub fn cells(self, n: usize) -> impl Iterator<Item = usize> {
        (self.index as usize..n).step_by(self.count as usize)
    }
}

/// The first pass of [`classify`] over some cells (a [`Shard`]'s, or all):
/// each cell's fully and partly visible VPLs as its own samples found them,
/// before dilation, and the counters. What a shard of a sharded bake
/// computes and stores ([`FirstPass::to_records`]); the merge puts the
/// shards' together ([`FirstPass::merge`]) and [`finish`]es them.
#[derive(Default)]
pub struct FirstPass {
    /// The cells, increasing.
    cells: Vec<u32>,
    /// Their results, in the same order.
    results: Vec<CellResult>,
    /// The counters summed over them.
    counters: Counters,
}

/// Why first-pass records cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct RecordsError(String);

impl FirstPass {
    /// The cells it covers, increasing.
    pub fn cells(&self) -> &[u32] {
        &self.cells
    }

    /// The counters summed over its cells.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Its cells' sets as plain records (for a partial file).
    pub fn to_records(&self) -> FirstPassRecords {
        let mut out = FirstPassRecords {
            cells: Vec::with_capacity(self.cells.len()),
            full: Vec::with_capacity(self.results.iter().map(|r| r.full_set.len()).sum()),
            partial: Vec::with_capacity(self.results.iter().map(|r| r.partial_set.len()).sum()),
        };
        for (&cell, r) in self.cells.iter().zip(&self.results) {
            out.cells.push(FirstPassCell {
                cell,
                n_full: r.full_set.len() as u32,
                n_partial: r.partial_set.len() as u32,
                reserved: 0,
                info: r.info,
            });
            out.full.extend(
                r.full_set
                    .iter()
                    .map(|&(vpl, contribution)| FullEntry { vpl, contribution }),
            );
            out.partial
                .extend(r.partial_set.iter().map(|p| FirstPassPartial {
                    vpl: p.vpl,
                    visible: p.visible,
                }));
        }
        out
    }

    /// The first pass that `records` and `counters` describe (read back from
    /// a partial file, which validated them; inconsistent records are an
    /// error, never a panic).
    pub fn from_records(
        records: &FirstPassRecords,
        counters: Counters,
    ) -> Result<FirstPass, RecordsError> {
        let mut out = FirstPass {
            cells: Vec::with_capacity(records.cells.len()),
            results: Vec::with_capacity(records.cells.len()),
            counters,
        };
        let (mut f, mut p) = (0usize, 0usize);
        for c in &records.cells {
            let full = f
                .checked_add(c.n_full as usize)
                .and_then(|end| records.full.get(f..end))
                .ok_or_else(|| {
                    RecordsError(format!("cell {}: full entries past the end", c.cell))
                })?;
            let partial = p
                .checked_add(c.n_partial as usize)
                .and_then(|end| records.partial.get(p..end))
                .ok_or_else(|| {
                    RecordsError(format!("cell {}: partial entries past the end", c.cell))
                })?;
            f += full.len();
            p += partial.len();
            out.cells.push(c.cell);
            out.results.push(CellResult {
                info: c.info,
                full_set: full.iter().map(|e| (e.vpl, e.contribution)).collect(),
                partial_set: partial
                    .iter()
                    .map(|p| Partial {
                        vpl: p.vpl,
                        visible: p.visible,
                    })
                    .collect(),
                ..CellResult::default()
            });
        }
        if f != records.full.len() || p != records.partial.len() {
            return Err(RecordsError("entries left over after the last cell".into()));
        }
        Ok(out)
    }

    /// The first passes of disjoint sets of cells (the shards of one bake)
    /// as one over cells `0..n`, which they must cover exactly once.
    pub fn merge(parts: Vec<FirstPass>, n: usize) -> Result<FirstPass, RecordsError> {
        let mut results: Vec<Option<CellResult>> = (0..n).map(|_| None).collect();
        let mut counters = Counters::default();
        for part in parts {
            counters.add(&part.counters);
            for (c, r) in part.cells.into_iter().zip(part.results) {
                let slot = results
                    .get_mut(c as usize)
                    .ok_or_else(|| RecordsError(format!("cell {c} out of range (of {n})")))?;
                if slot.replace(r).is_some() {
                    return Err(RecordsError(format!("cell {c} appears twice")));
                }
            }
        }
        let results = results
            .into_iter()
            .enumerate()
            .map(|(c, r)| r.ok_or_else(|| RecordsError(format!("cell {c} missing"))))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(FirstPass {
            cells: (0..n as u32).collect(),
            results,
            counters,
        })
    }
}

/// Classifies every VPL for every cell, then dilates the sets (if
/// `params.dilate`) and builds the cells' entries: [`first_pass`] over all
/// cells, then [`finish`].
///
/// `vpls` must be in Morton order ([`in_spatial_order`]; the bake's VPLs
/// are, see [`crate::vpl::generate`]): the cells visit them in that order in
/// [`Cluster`]s of consecutive ones, and the entries store their indices.
/// With `params.brute_force` every ray is traced through the BVH; the
/// light sets are the same either way.
pub fn classify(
    tracer: &Tracer,
    vpls: &[Vpl],
    emitters: (&[Emitter], &[u32]),
    cells: &CellSet,
    scene_radius: f32,
    params: &BakeParams,
    progress: &dyn Progress,
) -> LightSets {
    let first = first_pass(
        tracer,
        vpls,
        cells,
        scene_radius,
        params,
        Shard::ALL,
        progress,
    );
    match finish(first, vpls, emitters, cells, scene_radius, params, progress) {
        Ok(sets) => sets,
        Err(never) => unreachable!("a whole first pass covers every cell: {never}"),
    }
}

/// The expensive, per-cell part of [`classify`] for `shard`'s cells: each
/// cell's VPLs classified from its own samples (in parallel, gathered in
/// cell order).
pub fn first_pass(
    tracer: &Tracer,
    vpls: &[Vpl],
    cells: &CellSet,
    scene_radius: f32,
    params: &BakeParams,
    shard: Shard,
    progress: &dyn Progress,
) -> FirstPass {
    debug_assert!(in_spatial_order(vpls), "the VPLs are not in Morton order");
    let ids: Vec<u32> = shard.cells(cells.ssps.len()).map(|c| c as u32).collect();
    progress.phase("light sets", ids.len() as u64);
    let dmin = IMPORTANCE_CLAMP * scene_radius;
    let groups = order::cluster_levels(&clusters(vpls));
    let patches = patches::Patches::build(tracer.triangles());
    let inputs = cell::Inputs {
        tracer,
        brute_force: params.brute_force,
        vpls,
        groups: &groups,
        cells,
        patches: &patches,
        dmin2: dmin * dmin,
        min_samples: params.min_cell_samples,
    };
    let results: Vec<CellResult> = ids
        .par_iter()
        .map(|&c| {
            let r = cell::classify_cell(&inputs, c as usize);
            progress.tick(1);
            r
        })
        .collect();
    progress.done();
    let mut counters = Counters::default();
    for r in &results {
        counters.add_cell(r);
    }
    FirstPass {
        cells: ids,
        results,
        counters,
    }
}

/// The rest of [`classify`] from every cell's [`first_pass`]: dilation (if
/// `params.dilate`; it reads every cell's neighbours' first pass), the
/// light tree and each cell's clamp, cut and entries. Fails if `first`
/// does not cover every cell of `cells`.
pub fn finish(
    first: FirstPass,
    vpls: &[Vpl],
    (emitters, groups): (&[Emitter], &[u32]),
    cells: &CellSet,
    scene_radius: f32,
    params: &BakeParams,
    progress: &dyn Progress,
) -> Result<LightSets, RecordsError> {
    let n = cells.ssps.len();
    if first.results.len() != n || first.cells.iter().zip(0u32..).any(|(&a, b)| a != b) {
        return Err(RecordsError(format!(
            "the first pass covers {} of the {n} cells",
            first.results.len()
        )));
    }
    let results = first.results;
    let widened = if params.dilate {
        dilate::dilate(&results, cells, vpls)
    } else {
        Vec::new()
    };
    progress.phase("cuts", n as u64);
    let tree = LightTree::build(vpls, params.seed);
    let direct = params
        .direct_from_emitters
        .then(|| entries::EmitterMap::new(vpls, emitters, groups));
    let vpl_lum = vpl_luminances(vpls);
    let vpl_pos = vpl_positions(vpls);
    let mut sets = LightSets::default();
    for (c, r) in results.iter().enumerate() {
        if r.info.n_samples == 0 {
            sets.cells_without_set += 1;
        }
        if let Some(w) = widened.get(c) {
            sets.pairs_demoted += w.demoted;
            sets.pairs_added += w.added;
        }
    }
    sets.count(&first.counters);
    let n_vpls = vpls.len() as u32;
    // Aggregates are stored once however many cells' cuts hold them: by
    // their bytes, which are all render reads of them (looked up, never
    // iterated, so the map's order does not reach the output).
    let mut stored: HashMap<[u32; AGGREGATE_WORDS], u32> = HashMap::new();
    // Cells are finished in parallel a chunk at a time and gathered in
    // cell order, so that only one chunk's entries wait to be gathered.
    for start in (0..n).step_by(FINISH_CHUNK) {
        let finished: Vec<FinishedCell> = (start..(start + FINISH_CHUNK).min(n))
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
                    direct.as_ref(),
                    (&vpl_lum, &vpl_pos),
                );
                progress.tick(1);
                out
            })
            .collect();
        for (
            mut info,
            cut,
            aggregates,
            partial,
            emitters,
            (covered, seen),
            far,
            (blocks, within),
        ) in finished
        {
            info.cut_first = sets.cuts.len() as u32;
            let index: Vec<u32> = aggregates
                .iter()
                .map(|a| {
                    let next = sets.aggregates.len() as u32;
                    let i = *stored.entry(bytemuck::cast(*a)).or_insert(next);
                    if i == next {
                        sets.aggregates.push(*a);
                    }
                    n_vpls + i
                })
                .collect();
            sets.cuts.extend(cut.iter().map(|e| CutEntry {
                node: match e.node.checked_sub(n_vpls) {
                    Some(k) => index[k as usize],
                    None => e.node,
                },
                ..*e
            }));
            info.partial_first = sets.partials.len() as u32;
            info.emitter_first = sets.emitters.len() as u32;
            info.block_first = sets.blocks.len() as u32;
            sets.partials.extend_from_slice(&partial);
            sets.blocks.extend_from_slice(&blocks);
            sets.within.extend_from_slice(&within);
            sets.emitters.extend_from_slice(&emitters);
            sets.cells.push(info);
            sets.cut_vpls += covered;
            sets.seen.push(seen);
            sets.far_nodes += u64::from(far.n_far);
            sets.cell_far.push(far);
        }
    }
    progress.done();
    Ok(sets)
}

impl LightSets {
    /// Sets the first pass's counters.
    fn count(&mut self, c: &Counters) {
        self.shadow_rays = c.shadow_rays;
        self.traversals = c.traversals;
        self.shaft_queries = c.shaft_queries;
        self.shaft_overflows = c.shaft_overflows;
        self.tri_tests = c.tri_tests;
        self.cluster_culls = c.cluster_culls;
        self.cluster_blocks = c.cluster_blocks;
        self.cluster_shafts = c.cluster_shafts;
        self.cluster_clears = c.cluster_clears;
        self.vpl_blocks = c.vpl_blocks;
        self.pairs_full = c.pairs_full;
        self.pairs_partial = c.pairs_partial;
        self.pairs_occluded = c.pairs_occluded;
        self.pairs_culled = c.pairs_culled;
    }
}

/// One cell's header, cut (its aggregates numbered from `|vpls|`), the
/// aggregates, partly visible entries, emitter entries, the number of
/// fully visible VPLs its cut stands for and how many VPLs its points
/// see, its far field and the block CDF and within-block weights of its
/// partly visible entries.
type FinishedCell = (
    CellInfo,
    Vec<CutEntry>,
    Vec<CutAggregate>,
    Vec<PartialEntry>,
    Vec<CellEmitter>,
    (u64, f64),
    CellFar,
    (Vec<u32>, Vec<u8>),
);

/// Cell `c`'s clamp distance, cut and entries from its final sets; with
/// `direct` (`--direct emitters`), the VPLs on lights go into the cell's
/// emitter entries instead of its cut and partly visible entries. `vpl_lum`
/// and `vpl_pos` are every VPL's flux luminance and position (for the
/// block CDF of its partly visible entries).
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
    direct: Option<&entries::EmitterMap>,
    (vpl_lum, vpl_pos): (&[f32], &[[f32; 3]]),
) -> FinishedCell {
    let ssp = Vec3::from(cells.ssps[c].pos);
    let ids: Vec<u32> = full.iter().map(|f| f.0).collect();
    (info.clamp, info.light_clamp) =
        cut::cell_clamps(ssp, vpls, &ids, partial, scene_radius, direct.is_some());
    info.cut_scale = 1.0;
    if info.n_samples == 0 {
        return (
            info,
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            (0, 0.0),
            CellFar::default(),
            (Vec::new(), Vec::new()),
        );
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
    let clamps = Clamps {
        reflect: info.clamp,
        light: info.light_clamp,
        lights: vpls.partition_point(|v| v.kind == VPL_ON_LIGHT) as u32,
    };
    let geometry = cut::mean_geometry(vpls, &pts[..n_samples], partial, &clamps);
    // Both sets are sorted by VPL, and the VPLs on lights come first.
    let (lit_full, lit_partial) = match direct {
        Some(_) => (
            full.partition_point(|f| f.0 < clamps.lights),
            partial.partition_point(|e| e.vpl < clamps.lights),
        ),
        None => (0, 0),
    };
    let cut = cut::build_cut(
        tree,
        vpls,
        &pts,
        &ids[lit_full..],
        &clamps,
        params.cut_error,
        params.seed,
    );
    info.cut_scale = cut.scale;
    // The far field, for the clamp render uses at its default scale (the
    // cell's clamp widened as render widens it: `clamp_factor` of the VPLs
    // the cell's stored sets say it sees, counted as render counts them).
    let visible = seen_vpls(
        (ids.len() - lit_full) as u64,
        partial[lit_partial..]
            .iter()
            .map(|e| PartialEntry::new(e.vpl, e.visible, 0.0).visible_q),
    );
    let clamp = info.clamp * DEFAULT_CLAMP_SCALE * clamp_factor(visible);
    let far = far::far_field(
        &cut.nodes,
        vpls,
        &cut.aggregates,
        &cells.ssp_points[c],
        CELL_REACH * info.radius,
        clamp,
        clamps.lights,
        &pts,
        f64::from(params.cut_error) * far::CUT_ERROR_SHARE,
    );
    let nodes: Vec<cut::CutNode> = far.order.iter().map(|&i| cut.nodes[i]).collect();
    let (cut_entries, partials) = entries::cell_entries(
        &nodes,
        &partial[lit_partial..],
        &geometry[lit_partial..],
        vpls,
        &mut info,
    );
    let emitters = match direct {
        Some(map) => map.cell_emitters(
            &full[..lit_full],
            &partial[..lit_partial],
            &geometry[..lit_partial],
            vpls,
        ),
        None => Vec::new(),
    };
    info.n_emitters = emitters.len() as u32;
    // The partly visible entries' block CDF, from the weights render's
    // tables give them at its default clamps (any positive values would
    // keep render's draws unbiased; these make a block's probability its
    // share of the table's).
    let near = NearBound {
        vpl_pos,
        center: ssp,
        radius: CELL_REACH * info.radius,
        clamps: Clamps {
            reflect: clamp,
            light: info.light_clamp.min(clamp),
            lights: clamps.lights,
        },
    };
    let (mut blocks, mut within) = (Vec::new(), Vec::new());
    partial_sampling(&partials, vpl_lum, Some(&near), &mut blocks, &mut within);
    let covered = (ids.len() - lit_full) as u64;
    (
        info,
        cut_entries,
        cut.aggregates,
        partials,
        emitters,
        (covered, visible),
        far.record,
        (blocks, within),
    )
}
