//! # lls-render
//!
//! The second stage of lls: shades frames from a mapped cache, never
//! recomputing what the bake stored.
//!
//! - [`Renderer`] borrows every array of a [`Baked`] view (a mapped cache's,
//!   or a bake's in memory) and shades a camera's frame in one of three [`Mode`]s: `lls` (local light
//!   sets), `all-vpls` (classic instant radiosity, every VPL shadow-tested)
//!   and `path` (an unbiased path tracer, the ground truth).
//! - [`walk`] reads walkthrough files and interpolates cameras along them.
//!
//! Every pixel's random numbers come from a counter-based generator keyed by
//! (seed, frame, pixel), so an image does not depend on the thread count and
//! a frame rendered alone equals the same frame of a whole walkthrough.
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![allow(
    clippy::neg_cmp_op_on_partial_ord,
    reason = "`!(x > 0.0)` rejects NaN together with the non-positive values, on purpose"
)]

mod budget;
mod cutsum;
mod direct;
mod gather;
mod path;
pub mod shade;
mod vpltree;
pub mod walk;

use lls_core::baked::{Baked, BakedFrame};
use lls_core::bvh::{BvhError, Tracer};
use lls_core::camera::Camera;
use lls_core::cells::{CellRule, KdTree};
use lls_core::image::Image;
pub use lls_core::light::{
    CLAMP_VISIBLE_TARGET, DEFAULT_CLAMP_SCALE, MAX_CLAMP_FACTOR, clamp_factor,
};
use lls_core::progress::Progress;
use lls_core::records::{
    CellEmitter, CellFar, CellInfo, CellPartials, CutAggregate, CutEntry, Emitter, Material,
    PackedPartial, VPL_ON_LIGHT, Vpl,
};
use lls_core::sampling::{OwenSobol, Rng};
use rayon::prelude::*;
use serde::Serialize;

/// How a frame is shaded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Local light sets: fully visible VPLs without shadow rays (optionally
    /// importance-sampled), partly visible ones shadow-tested, invisible ones
    /// skipped.
    Lls,
    /// Every VPL shadow-tested: classic instant radiosity.
    AllVpls,
    /// Unbiased path tracing with next-event estimation.
    Path,
}

impl Mode {
    /// The name used on the command line and in stats files.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Lls => "lls",
            Mode::AllVpls => "all-vpls",
            Mode::Path => "path",
        }
    }
}

/// Options of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Shading mode.
    pub mode: Mode,
    /// Samples (primary rays) per pixel.
    pub spp: u32,
    /// Seed of the per-pixel generators.
    pub seed: u64,
    /// Importance samples drawn from a cell's fully visible VPLs; 0 adds
    /// them all.
    pub is_samples: u32,
    /// Expected shadow rays per shading point toward partly visible VPLs
    /// (and toward all VPLs where no cell fits), drawn by contribution and
    /// weighted to stay unbiased; 0 tests every one.
    pub shadow_rays: u32,
    /// Singularity clamp of the VPL modes: `None` uses each point's cell's
    /// clamp distance (times `clamp_scale`); `Some(k)` uses `k` times the
    /// scene radius everywhere (0 switches the clamp off).
    pub clamp: Option<f32>,
    /// Factor on the cells' clamp distances ([`DEFAULT_CLAMP_SCALE`] by
    /// default; `render` picks [`default_clamp_scale`] of its `--spp`).
    pub clamp_scale: f32,
    /// Widen each cell's reflector clamp further by [`clamp_factor`] of
    /// the VPLs it sees (`render --fixed-clamp-scale` turns it off).
    pub adaptive_clamp: bool,
    /// Longest path in `path` mode, in bounces (Russian roulette ends most
    /// paths much sooner).
    pub max_depth: u32,
    /// Compensate the clamp's bias with gather rays (see
    /// [`RenderOptions::gather_is_samples`]); `false` is classic clamped
    /// instant radiosity.
    pub compensate: bool,
    /// Importance samples of the fully visible VPLs where a compensation
    /// gather ray lands (0: all).
    pub gather_is_samples: u32,
    /// Expected shadow rays where a compensation gather ray lands (0: all).
    pub gather_shadow_rays: u32,
    /// Emitter samples (next-event estimation) per camera hit, where the
    /// cache takes direct light from the emitters (`bake --direct
    /// emitters`); at least 1 there.
    pub light_samples: u32,
    /// Emitter samples where a compensation gather ray lands.
    pub gather_light_samples: u32,
    /// Draw emitters a cell sees whole (every VPL on them fully visible)
    /// without shadow rays (`render --test-every-emitter` turns it off).
    pub skip_whole_emitters: bool,
    /// Scale the shadow rays toward a cell's partly visible VPLs at each
    /// point by their share of its VPL light (`shadow_rays` and
    /// `gather_shadow_rays` are then the most a point draws; `render
    /// --fixed-shadow-rays` turns it off): see `gather::share_rays`.
    pub follow_share: bool,
    /// Sum the cells' far cut nodes through their far fields where they
    /// apply (`render --no-far-field` sums every node).
    pub far_field: bool,
    /// Where a camera sample's first decisions come from.
    pub sampler: Sampler,
}

/// Where the first decisions of a camera sample (its position in the
/// pixel, its emitter samples and gather ray at the camera hit, the path
/// tracer's first bounce) draw their numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sampler {
    /// Independent numbers from each pixel's counter-based generator.
    Random,
    /// Owen-scrambled Sobol points in screen-space order
    /// ([`OwenSobol`]): stratified within each pixel and across
    /// neighbouring pixels, so their errors cancel. Measured at 4 spp, block
    /// rel_rmse against converged references: see BENCHMARKS.md.
    Sobol,
}

impl RenderOptions {
    /// The VPL budget at camera hits.
    pub(crate) fn primary_budget(&self) -> gather::Budget {
        gather::Budget {
            is_samples: self.is_samples,
            shadow_rays: self.shadow_rays,
            stored_cdfs: false,
            follow_share: self.follow_share,
            far_field: self.far_field,
        }
    }

    /// The VPL budget where compensation gather rays land: their points
    /// lie in cells all over the scene, a few per cell, so they draw by the
    /// CDFs the cache stores rather than build a cell's sampling tables
    /// for a few draws.
    pub(crate) fn gather_budget(&self) -> gather::Budget {
        gather::Budget {
            is_samples: self.gather_is_samples,
            shadow_rays: self.gather_shadow_rays,
            stored_cdfs: true,
            follow_share: self.follow_share,
            far_field: self.far_field,
        }
    }
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            mode: Mode::Lls,
            spp: 1,
            seed: 1,
            is_samples: 0,
            shadow_rays: DEFAULT_SHADOW_RAYS,
            clamp: None,
            clamp_scale: DEFAULT_CLAMP_SCALE,
            adaptive_clamp: true,
            max_depth: 1000,
            compensate: true,
            gather_is_samples: DEFAULT_GATHER_IS_SAMPLES,
            gather_shadow_rays: DEFAULT_GATHER_SHADOW_RAYS,
            light_samples: DEFAULT_LIGHT_SAMPLES,
            gather_light_samples: DEFAULT_GATHER_LIGHT_SAMPLES,
            skip_whole_emitters: true,
            follow_share: true,
            far_field: true,
            sampler: Sampler::Sobol,
        }
    }
}

/// Default expected shadow rays per shading point toward partly visible
/// VPLs (chosen from the measured time/error front; see BENCHMARKS.md).
pub const DEFAULT_SHADOW_RAYS: u32 = 12;

/// Default importance samples where a compensation gather ray lands.
/// Measured at 4 spp over three render seeds (block rel_rmse against the
/// converged references, 64 / 16): Cornell box 0.0221, 0.0227, 0.0226 /
/// 0.0220, 0.0229, 0.0225; office 0.0379, 0.0416, 0.0392 / 0.0372, 0.0402,
/// 0.0394; Sibenik 0.0303, 0.0306, 0.0301 / 0.0306, 0.0300, 0.0303 (what
/// the gather hits' cuts add is weighted by the clamp's share, and the
/// strongest nodes are taken with certainty): the Cornell frame in 0.92x
/// the CPU time, the others unchanged (their cuts are near 16 nodes).
pub const DEFAULT_GATHER_IS_SAMPLES: u32 = 16;

/// Default expected shadow rays where a compensation gather ray lands.
/// Measured at 4 spp over three render seeds (block rel_rmse, 8 / 4):
/// office floor 0.0491 / 0.0497, Cornell box 0.0228 / 0.0228, Sibenik
/// 0.0299 / 0.0300, for 11 % less frame time on the office (640x480, 1
/// spp: 4.52 s / 4.01 s), where gather rays land most (2.7 per camera hit).
pub const DEFAULT_GATHER_SHADOW_RAYS: u32 = 4;

/// Up to this many samples per pixel the default clamp scale is
/// [`DEFAULT_CLAMP_SCALE`]; see [`default_clamp_scale`].
pub const CLAMP_SCALE_SPP: u32 = 4;

/// The default factor on the cells' clamp distances for frames of `spp`
/// samples per pixel: [`DEFAULT_CLAMP_SCALE`] up to [`CLAMP_SCALE_SPP`],
/// then growing as `(spp / 4)^(1/4)` (2.83 at 16 spp, 4 at 64, 5.66 at
/// 256). A wider clamp trades the structure of one VPL set, which more
/// samples leave as it is, for gather-ray noise, which they average away,
/// so the best scale grows with the samples; with it, `--spp` alone makes
/// lls converge. Measured at 128x96–128x128 against converged references
/// (block rel_rmse, render seconds on a busy machine), scales 2 / 3 / 4 /
/// 6: at 16 spp, Cornell box 0.0155 / 0.0146 / 0.0152 / 0.0207 in 2.5 /
/// 2.7 / 3.7 / 5.6 s, office floor 0.0247 / 0.0224 / 0.0218 / 0.0237 in
/// 2.9 / 4.1 / 5.0 / 7.3 s, Sibenik 0.0175 / 0.0175 / 0.0166 / 0.0178; at
/// 64 spp, Cornell 0.0137 / 0.0113 / 0.0095 / 0.0111 in 8.8 / 10.3 / 13.1
/// / 21.7 s, office 0.0199 / 0.0167 / 0.0165 / 0.0147 in 11.5 / 14.7 /
/// 18.3 / 28.7 s, Sibenik 0.0142 / 0.0128 / 0.0117 / 0.0116 in 10.3 /
/// 12.5 / 17.1 / 28.4 s: at 64 spp the scale of 4 costs 1.5–1.7x the time
/// of 2 for 0.69x, 0.83x and 0.82x the error, where twice the samples at
/// 2 buy almost nothing (0.0139 at 64 spp against 0.0158 at 16 on the
/// Cornell box).
pub fn default_clamp_scale(spp: u32) -> f32 {
    let ratio = f64::from(spp.max(CLAMP_SCALE_SPP)) / f64::from(CLAMP_SCALE_SPP);
    (f64::from(DEFAULT_CLAMP_SCALE) * ratio.powf(0.25)) as f32
}

/// Default emitter samples per camera hit.
pub const DEFAULT_LIGHT_SAMPLES: u32 = 4;

/// Default emitter samples where a compensation gather ray lands: the
/// direct light there is most of what a gather ray brings back, and one
/// sample of it was the speckle on surfaces beside lit floors. Measured at 4
/// spp (block rel_rmse, 1 / 4 / 8 / 16 samples): office floor 0.0702 /
/// 0.0645 / 0.0665 / 0.0654, Sibenik 0.0384 / 0.0361 / 0.0364 / 0.0370,
/// Cornell box 0.0418 / 0.0411 / 0.0420 / 0.0406, at +1 to +14 shadow rays
/// per pixel for 4.
pub const DEFAULT_GATHER_LIGHT_SAMPLES: u32 = 4;

/// Counters of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Camera rays.
    pub primary_rays: u64,
    /// Shadow rays (VPL tests, fallbacks, next-event estimation).
    pub shadow_rays: u64,
    /// VPL contributions evaluated.
    pub vpl_evaluations: u64,
    /// Shading points with no usable cell (shaded with all VPLs, tested).
    pub fallback_points: u64,
    /// Shading points that found a cell.
    pub cell_points: u64,
    /// Of those, points whose own cell had no usable light set and which
    /// borrowed a neighbouring cell's.
    pub borrowed_cells: u64,
    /// Samples dropped because they were not finite (should stay 0).
    pub nonfinite_samples: u64,
    /// Compensation gather rays traced.
    pub gather_rays: u64,
    /// Of those, rays that landed closer than the clamp distance.
    pub gather_hits: u64,
    /// Emitter samples drawn (next-event estimation).
    pub light_samples: u64,
    /// Of the shadow rays, those toward emitter samples.
    pub light_shadow_rays: u64,
    /// Cells' cuts decoded into the 8-wide sum's packs (once per thread
    /// and cell while the cell stays in the thread's slots).
    pub cut_decodes: u64,
    /// Points whose cell's far cut nodes were summed through its far field.
    pub far_points: u64,
    /// Sampling tables made (a cell's partly visible VPLs' or cut's, once
    /// per thread while the cell stays in the thread's slots).
    pub table_builds: u64,
    /// Where the time of camera samples went (summed over threads).
    pub time: TimeSplit,
    /// Whether the current camera sample's parts are timed (one sample in
    /// [`TIMED_EVERY`]: reading the clock costs about as much as a few
    /// VPL evaluations, and a frame reads it millions of times).
    #[serde(skip)]
    timing: bool,
    /// Camera samples shaded since the counters started (one tile's): the
    /// first of every [`TIMED_EVERY`] was timed, and
    /// [`Counters::finish_timing`] scales their split up to all of them.
    #[serde(skip)]
    samples: u64,
}

/// One camera sample in this many is timed (see [`Counters`]'s `time`):
/// a tile's split is its timed samples' split scaled by the ratio of all
/// its samples to them, an estimate of where its time went (the samples
/// timed are evenly spread over the tile's pixels and samples).
pub const TIMED_EVERY: u64 = 8;

/// Thread time of a frame's camera samples by part, summed over threads:
/// the frame's wall time is about their sum over the thread count.
/// Estimated from one sample in [`TIMED_EVERY`] of each tile.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TimeSplit {
    /// Tracing the camera rays.
    pub primary: std::time::Duration,
    /// The VPL estimate at camera hits: the cut's sum and the partly
    /// visible VPLs' shadow rays (all VPLs in all-vpls mode).
    pub light_sets: std::time::Duration,
    /// Emitter samples at camera hits (their shadow rays included).
    pub direct: std::time::Duration,
    /// The compensation's gather rays and all the shading where they land.
    pub gather: std::time::Duration,
    /// Of `light_sets` and `gather`, the fully visible sums (the cells'
    /// cuts, summed or importance-sampled) at every shading point.
    pub full_sum: std::time::Duration,
}

impl TimeSplit {
    fn scaled(&self, f: f64) -> TimeSplit {
        TimeSplit {
            primary: self.primary.mul_f64(f),
            light_sets: self.light_sets.mul_f64(f),
            direct: self.direct.mul_f64(f),
            gather: self.gather.mul_f64(f),
            full_sum: self.full_sum.mul_f64(f),
        }
    }

    fn add(&mut self, o: &TimeSplit) {
        self.primary += o.primary;
        self.light_sets += o.light_sets;
        self.direct += o.direct;
        self.gather += o.gather;
        self.full_sum += o.full_sum;
    }
}

impl Counters {
    /// The clock's time now, if the current camera sample is timed.
    #[inline]
    pub(crate) fn clock(&self) -> Option<std::time::Instant> {
        self.timing.then(std::time::Instant::now)
    }

    /// Starts camera sample number `self.samples`: timed or not.
    #[inline]
    fn start_sample(&mut self) {
        self.timing = self.samples.is_multiple_of(TIMED_EVERY);
        self.samples += 1;
    }

    /// Scales the timed samples' split up to all the samples shaded.
    fn finish_timing(&mut self) {
        let timed = self.samples.div_ceil(TIMED_EVERY);
        if timed > 0 {
            self.time = self.time.scaled(self.samples as f64 / timed as f64);
        }
        self.timing = false;
        self.samples = 0;
    }

    fn add(&mut self, o: &Counters) {
        self.primary_rays += o.primary_rays;
        self.shadow_rays += o.shadow_rays;
        self.vpl_evaluations += o.vpl_evaluations;
        self.fallback_points += o.fallback_points;
        self.cell_points += o.cell_points;
        self.borrowed_cells += o.borrowed_cells;
        self.nonfinite_samples += o.nonfinite_samples;
        self.gather_rays += o.gather_rays;
        self.gather_hits += o.gather_hits;
        self.light_samples += o.light_samples;
        self.light_shadow_rays += o.light_shadow_rays;
        self.cut_decodes += o.cut_decodes;
        self.far_points += o.far_points;
        self.table_builds += o.table_builds;
        self.time.add(&o.time);
    }
}

/// Why a renderer could not be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    /// The cached BVH does not index its arrays consistently.
    #[error(transparent)]
    Bvh(#[from] BvhError),
}

/// Marks the random stream of shading (the camera's is the frame number).
const SHADING_STREAM: u64 = 1 << 63;

/// A renderer over the arrays of one mapped cache.
pub struct Renderer<'a> {
    pub(crate) tracer: Tracer<'a>,
    pub(crate) tri_material: &'a [u32],
    pub(crate) materials: &'a [Material],
    pub(crate) emitters: &'a [Emitter],
    /// The emitters' groups (the first emitter of each), what the cells'
    /// emitter tables index.
    pub(crate) emitter_groups: &'a [u32],
    pub(crate) emitter_power: f32,
    pub(crate) vpls: &'a [Vpl],
    pub(crate) kd: KdTree<'a>,
    pub(crate) aggregates: &'a [CutAggregate],
    pub(crate) cells: &'a [CellInfo],
    pub(crate) cuts: &'a [CutEntry],
    pub(crate) partials: &'a [PackedPartial],
    pub(crate) partial_bases: &'a [u32],
    pub(crate) partial_wide: &'a [u32],
    pub(crate) cell_emitters: &'a [CellEmitter],
    pub(crate) cell_far: &'a [CellFar],
    pub(crate) partial_blocks: &'a [u32],
    pub(crate) partial_within: &'a [u8],
    pub(crate) rule: CellRule,
    pub(crate) frame: BakedFrame,
    /// The VPLs `0..lights` are on lights (the bake stores them first).
    pub(crate) lights: u32,
    /// Per cell, the factor [`clamp_factor`] gives its reflectors' clamp
    /// (from the VPLs the cell sees); then the fallback points'.
    pub(crate) clamp_factors: Vec<f32>,
    /// The VPLs in packs of four, for the points that test every VPL.
    pub(crate) vpl_packs: cutsum::VplPacks,
    /// The light tree over the VPLs a fallback point gathers (those on
    /// reflectors where direct light comes from the emitters, else all),
    /// built at the first fallback point: such points draw their budget
    /// down it ([`vpltree`]).
    pub(crate) vpl_tree: std::sync::OnceLock<vpltree::VplTree>,
    /// Gatherers' states kept from one frame (and one run of tiles) to the
    /// next, with the options they were made for: a walkthrough's frames
    /// see mostly the same cells, whose sampling tables and decoded cuts
    /// are then built once. A state only makes shading faster, never
    /// changes a pixel ([`gather::GatherState`]).
    states: StatePool,
}

/// [`Renderer`]'s idle gatherers' states and the options they hold tables
/// for.
#[derive(Default)]
struct StatePool {
    inner: std::sync::Mutex<PoolInner>,
}

#[derive(Default)]
struct PoolInner {
    /// The options the idle states were made for.
    opts: Option<RenderOptions>,
    /// Bumped whenever the options change: a state taken before does not
    /// come back.
    generation: u64,
    idle: Vec<gather::GatherState>,
}

impl StatePool {
    /// Makes the pool's states those of `opts`, dropping any made for
    /// other options; returns the generation they belong to.
    fn prepare(&self, opts: &RenderOptions) -> u64 {
        let Ok(mut p) = self.inner.lock() else {
            return u64::MAX;
        };
        if p.opts.as_ref() != Some(opts) {
            p.opts = Some(opts.clone());
            p.generation += 1;
            p.idle.clear();
        }
        p.generation
    }
}

/// A gatherer's state taken from a [`StatePool`] for one run of tiles and
/// put back when the run ends (unless the pool's options changed
/// meanwhile).
struct Pooled<'p> {
    state: Option<gather::GatherState>,
    generation: u64,
    pool: &'p StatePool,
}

impl<'p> Pooled<'p> {
    /// An idle state of `pool` of `generation`, or a new one.
    fn take(pool: &'p StatePool, generation: u64) -> Pooled<'p> {
        let idle = match pool.inner.lock() {
            Ok(mut p) if p.generation == generation => p.idle.pop(),
            _ => None,
        };
        Pooled {
            state: Some(idle.unwrap_or_else(gather::GatherState::new)),
            generation,
            pool,
        }
    }

    fn state(&mut self) -> &mut gather::GatherState {
        self.state.get_or_insert_with(gather::GatherState::new)
    }
}

impl Drop for Pooled<'_> {
    fn drop(&mut self) {
        if let (Some(st), Ok(mut p)) = (self.state.take(), self.pool.inner.lock())
            && p.generation == self.generation
        {
            p.idle.push(st);
        }
    }
}

/// A cell's cut and partly visible entries (empty where a corrupted range
/// would not fit; the cache's validation rules that out).
pub(crate) fn cell_sets<'a>(
    c: &CellInfo,
    cuts: &'a [CutEntry],
    (partials, bases, wide): (&'a [PackedPartial], &'a [u32], &'a [u32]),
) -> (&'a [CutEntry], CellPartials<'a>) {
    let cut = (c.cut_first as usize)..(c.cut_first as usize).saturating_add(c.n_cut as usize);
    (
        cuts.get(cut).unwrap_or(&[]),
        CellPartials::of_cell(c, partials, bases, wide),
    )
}

impl<'a> Renderer<'a> {
    /// Borrows everything from `baked` (whose indices a cache checked when
    /// it opened; the BVH's are checked here).
    pub fn new(baked: Baked<'a>) -> Result<Self, RenderError> {
        let tracer = Tracer::new(baked.bvh_nodes, baked.bvh_tris, baked.triangles)?;
        // How many VPLs each cell's points see, as the bake counted them
        // for the far field (which holds only at these clamps).
        let visible = baked.cell_seen;
        let mut clamp_factors: Vec<f32> = visible.iter().map(|&v| clamp_factor(v)).collect();
        // Fallback points: the cells' mean.
        let mean = visible.iter().sum::<f64>() / visible.len().max(1) as f64;
        clamp_factors.push(clamp_factor(mean));
        Ok(Renderer {
            tracer,
            tri_material: baked.tri_material,
            materials: baked.materials,
            emitters: baked.emitters,
            emitter_groups: baked.emitter_groups,
            emitter_power: baked.emitters.iter().map(|e| e.power).sum(),
            vpls: baked.vpls,
            kd: KdTree::new(baked.kd_nodes, baked.ssps),
            aggregates: baked.cut_aggregates,
            cells: baked.cells,
            cuts: baked.cell_cuts,
            partials: baked.cell_partials,
            partial_bases: baked.partial_bases,
            partial_wide: baked.partial_wide,
            cell_emitters: baked.cell_emitters,
            cell_far: baked.cell_far,
            partial_blocks: baked.partial_blocks,
            partial_within: baked.partial_within,
            rule: baked.frame.rule,
            frame: baked.frame,
            lights: baked.vpls.partition_point(|v| v.kind == VPL_ON_LIGHT) as u32,
            clamp_factors,
            vpl_packs: cutsum::VplPacks::new(baked.vpls),
            vpl_tree: std::sync::OnceLock::new(),
            states: StatePool::default(),
        })
    }

    /// Bytes the renderer holds beside the view it borrows (what
    /// [`Renderer::new`] derives from it, and the light tree its fallback
    /// points may build, at its largest): for a frame's memory estimate.
    pub fn derived_bytes(&self) -> u64 {
        let gathered = self.vpls.len().saturating_sub(self.first_gathered_vpl());
        (std::mem::size_of_val(self.clamp_factors.as_slice())
            + self.vpl_packs.bytes()
            + self.kd.derived_bytes()
            + vpltree::VplTree::bytes_for(gathered)) as u64
    }

    /// Mean over the cells of the factor [`clamp_factor`] gives their
    /// reflectors' clamp.
    pub fn mean_clamp_factor(&self) -> f64 {
        let n = self.cells.len();
        let s: f64 = self.clamp_factors[..n].iter().map(|&f| f64::from(f)).sum();
        if n == 0 { 1.0 } else { s / n as f64 }
    }

    /// Number of VPLs in the cache.
    pub fn vpl_count(&self) -> usize {
        self.vpls.len()
    }

    /// Does direct light come from emitter sampling (`bake --direct
    /// emitters`) rather than from the VPLs on lights?
    pub fn direct_from_emitters(&self) -> bool {
        self.frame.direct_from_emitters
    }

    /// Number of cells in the cache.
    pub fn cell_count(&self) -> usize {
        self.cells.len()
    }

    /// Renders one frame. `frame` keys the random numbers, so frame `f` of
    /// a walkthrough is the same whether rendered alone or in sequence.
    /// `progress` hears of the frame as a phase whose units are tiles.
    ///
    /// The frame is shaded in tiles of [`TILE`] x [`TILE`] pixels, so that
    /// the cells, sampling tables and occluders a thread's pixels share
    /// stay in its caches; a pixel's value does not depend on the order.
    pub fn render(
        &self,
        camera: &Camera,
        opts: &RenderOptions,
        frame: u64,
        progress: &dyn Progress,
    ) -> Frame {
        let w = camera.width();
        let h = camera.height();
        let (tw, th) = (w.div_ceil(TILE), h.div_ceil(TILE));
        progress.phase(&format!("frame {frame}"), u64::from(tw) * u64::from(th));
        // The kept states' tables are for the options they were made with.
        let generation = self.states.prepare(opts);
        let tiles: Vec<(Vec<[f32; 3]>, Vec<bool>, Counters)> = (0..tw * th)
            .into_par_iter()
            // The gatherers' state (occluder memo, tables) only makes them
            // faster, never changes a result, so it may be per thread and
            // kept from frame to frame.
            .map_init(
                || Pooled::take(&self.states, generation),
                |pooled, t| {
                    let st = pooled.state();
                    let mut c = Counters::default();
                    let mut pixels = Vec::with_capacity((TILE * TILE) as usize);
                    let mut lit = Vec::with_capacity((TILE * TILE) as usize);
                    for (x, y) in tile_pixels(t, w, h) {
                        let (l, emitter) = self.pixel(camera, opts, frame, x, y, &mut c, st);
                        pixels.push(l);
                        lit.push(emitter);
                    }
                    c.finish_timing();
                    progress.tick(1);
                    (pixels, lit, c)
                },
            )
            .collect();
        progress.done();
        let mut image = Image::new(w, h);
        let mut emitter_pixels = vec![false; image.pixels.len()];
        let mut counters = Counters::default();
        for (t, (pixels, lit, c)) in (0..).zip(tiles) {
            for ((x, y), (l, e)) in tile_pixels(t, w, h).zip(pixels.into_iter().zip(lit)) {
                let i = y as usize * w as usize + x as usize;
                image.pixels[i] = l;
                emitter_pixels[i] = e;
            }
            counters.add(&c);
        }
        Frame {
            image,
            emitter_pixels,
            counters,
        }
    }

    /// Pixel `(x, y)` of frame `frame`: its mean radiance over its camera
    /// samples, and whether one of them saw the front of an emitter.
    #[allow(
        clippy::too_many_arguments,
        reason = "the frame's inputs, the pixel and the gatherer's state"
    )]
    fn pixel(
        &self,
        camera: &Camera,
        opts: &RenderOptions,
        frame: u64,
        x: u32,
        y: u32,
        c: &mut Counters,
        st: &mut gather::GatherState,
    ) -> ([f32; 3], bool) {
        let w = camera.width();
        let pixel = u64::from(y) * u64::from(w) + u64::from(x);
        // Camera jitter and shading draw from separate streams, so that
        // settings which draw more or fewer shading numbers still see the
        // same pixel positions.
        let mut cam_rng = Rng::new(opts.seed, frame, pixel);
        let mut rng = Rng::new(opts.seed, frame | SHADING_STREAM, pixel);
        let mut sum = [0.0f64; 3];
        let mut emitter = false;
        for k in 0..opts.spp {
            let q = (opts.sampler == Sampler::Sobol)
                .then(|| OwenSobol::screen(opts.seed, frame | SHADING_STREAM, x, y, opts.spp, k));
            let (u, v) = shade::draw2(q.as_ref(), shade::PAIR_CAMERA, &mut cam_rng);
            let (o, d) = camera.ray(x, y, u, v);
            c.primary_rays += 1;
            c.start_sample();
            let s = self.radiance(o, d, opts, &mut rng, q.as_ref(), c, st);
            emitter |= s.emitter;
            if s.l.iter().all(|v| v.is_finite()) {
                for (acc, v) in sum.iter_mut().zip(s.l) {
                    *acc += f64::from(v.max(0.0));
                }
            } else {
                c.nonfinite_samples += 1;
            }
        }
        let inv = 1.0 / f64::from(opts.spp.max(1));
        (sum.map(|s| (s * inv) as f32), emitter)
    }
}

/// Side of the square tiles a frame is shaded in, in pixels.
pub const TILE: u32 = 16;

/// The pixels of tile `t` of a `w` x `h` frame, row by row: tiles of
/// [`TILE`] x [`TILE`] numbered row by row, those on the right and bottom
/// edges cut to the frame. Shading and assembly both walk it.
fn tile_pixels(t: u32, w: u32, h: u32) -> impl Iterator<Item = (u32, u32)> {
    let tw = w.div_ceil(TILE).max(1);
    let (x0, y0) = ((t % tw) * TILE, (t / tw) * TILE);
    let (x1, y1) = ((x0 + TILE).min(w), (y0 + TILE).min(h));
    (y0..y1).flat_map(move |y| (x0..x1).map(move |x| (x, y)))
}

/// A rendered frame.
pub struct Frame {
    /// The image (linear RGB radiance).
    pub image: Image,
    /// Per pixel (row-major, like the image): did a primary ray see the
    /// front of an emitter? Such pixels are the emitter's own radiance in
    /// every mode, so comparisons leave them out.
    pub emitter_pixels: Vec<bool>,
    /// The frame's counters.
    pub counters: Counters,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_split_is_the_timed_samples_scaled_to_all() {
        // A tile of 20 samples, each "taking" 1 ms of primary rays: 3 are
        // timed (samples 0, 8, 16), and the split is scaled by 20 / 3.
        let mut c = Counters::default();
        let mut timed = 0;
        for _ in 0..20 {
            c.start_sample();
            if c.clock().is_some() {
                timed += 1;
                c.time.primary += std::time::Duration::from_millis(1);
            }
        }
        assert_eq!(timed, 3);
        c.finish_timing();
        let ms = c.time.primary.as_secs_f64() * 1e3;
        assert!((ms - 20.0).abs() < 1e-6, "{ms}");
        // The next tile starts afresh, untimed until its first sample.
        assert!(c.clock().is_none());
        c.start_sample();
        assert!(c.clock().is_some());
    }

    #[test]
    fn a_cell_sees_the_vpls_of_its_cut_nodes_and_its_partly_visible_fractions() {
        // Ten VPLs; internal node 10 + 2 covers VPLs 4..8.
        let vpls = vec![Vpl::default(); 10];
        let mut internal = vec![CutAggregate::default(); 9];
        internal[2] = CutAggregate {
            first: 4,
            count: 4,
            ..CutAggregate::default()
        };
        // The cut: leaf 9 and internal node 12 (the indices a bake stores).
        let cuts = [
            CutEntry { node: 9, cdf: 0.5 },
            CutEntry { node: 12, cdf: 1.0 },
        ];
        let (mut partials, mut bases, mut wide) = (Vec::new(), Vec::new(), Vec::new());
        lls_core::records::pack_partials(
            &[
                lls_core::records::PartialEntry::new(0, 0.25, 0.0),
                lls_core::records::PartialEntry::new(1, 0.5, 0.0),
            ],
            &mut partials,
            &mut bases,
            &mut wide,
        );
        let cell = CellInfo {
            cut_first: 0,
            n_cut: 2,
            partial_first: 0,
            n_partial: 2,
            ..CellInfo::default()
        };
        let (cut, partial) = cell_sets(&cell, &cuts, (&partials, &bases, &wide));
        let partial: Vec<lls_core::records::PartialEntry> = partial.iter().collect();
        assert_eq!(partial.len(), 2);
        let v = lls_core::light::cell_seen_vpls(cut, &partial, vpls.len(), &internal);
        // The fractions as stored: 16384 and 32768 of 65535.
        assert_eq!(v, 1.0 + 4.0 + (16384.0 + 32768.0) / 65535.0);
    }

    #[test]
    fn the_tiles_cover_every_pixel_once() {
        for (w, h) in [
            (1u32, 1u32),
            (16, 16),
            (17, 3),
            (37, 21),
            (640, 480),
            (5, 40),
        ] {
            let tiles = w.div_ceil(TILE) * h.div_ceil(TILE);
            let mut seen = vec![0u32; (w * h) as usize];
            for t in 0..tiles {
                let px: Vec<(u32, u32)> = tile_pixels(t, w, h).collect();
                assert!(!px.is_empty() && px.len() <= (TILE * TILE) as usize);
                // Row by row within the tile.
                assert!(px.windows(2).all(|p| (p[0].1, p[0].0) < (p[1].1, p[1].0)));
                for (x, y) in px {
                    assert!(x < w && y < h, "{w}x{h} tile {t}: ({x}, {y})");
                    seen[(y * w + x) as usize] += 1;
                }
            }
            assert!(seen.iter().all(|&n| n == 1), "{w}x{h}");
        }
    }

    #[test]
    fn the_default_clamp_scale_grows_with_the_samples_past_four() {
        for spp in [1, 2, 3, 4] {
            assert_eq!(default_clamp_scale(spp), DEFAULT_CLAMP_SCALE);
        }
        assert!((default_clamp_scale(64) - 2.0 * DEFAULT_CLAMP_SCALE).abs() < 1e-6);
        assert!((default_clamp_scale(16) - 2.0f32.sqrt() * DEFAULT_CLAMP_SCALE).abs() < 1e-6);
        let mut last = 0.0;
        for spp in (1..5000).step_by(7) {
            let k = default_clamp_scale(spp);
            assert!(k.is_finite() && k >= last, "{spp}: {k}");
            last = k;
        }
        assert!(default_clamp_scale(u32::MAX).is_finite());
    }

    #[test]
    fn clamp_factor_widens_only_where_points_see_few_vpls() {
        // At and above the target: no widening; never below 1.
        assert_eq!(clamp_factor(CLAMP_VISIBLE_TARGET), 1.0);
        assert_eq!(clamp_factor(1e9), 1.0);
        // Below: one over the square root, up to the cap.
        let f = clamp_factor(CLAMP_VISIBLE_TARGET / 4.0);
        assert!((f - 2.0).abs() < 1e-6, "{f}");
        assert_eq!(clamp_factor(1e-3), MAX_CLAMP_FACTOR as f32);
        // Monotone in between.
        let mut last = f32::INFINITY;
        for k in 1..200 {
            let f = clamp_factor(f64::from(k) * 5.0);
            assert!(f <= last && (1.0..=MAX_CLAMP_FACTOR as f32).contains(&f));
            last = f;
        }
        // A cell that sees nothing, or garbage, is left alone.
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let f = clamp_factor(v);
            assert!(
                f.is_finite() && (1.0..=MAX_CLAMP_FACTOR as f32).contains(&f),
                "{v}: {f}"
            );
        }
    }
}
