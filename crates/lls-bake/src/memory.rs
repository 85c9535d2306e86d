//! Memory known before it is spent: an estimate of a bake's peak resident
//! memory from the scene and the parameters, made before anything large is
//! allocated, so that `bake` can refuse a job that cannot fit instead of
//! dying on a failed allocation halfway through.
//!
//! The bake's phases run one after another and keep what they make, so the
//! peak is the scene and BVH, plus the largest of: the VPL phase's
//! temporaries; the VPLs plus the cell phase's temporaries; the VPLs, the
//! cells and the light-set phase's vectors. Each is a count times the bytes
//! the code keeps per item, Vec growth included:
//!
//! - VPLs: `light_paths` x the expected path length, `1 + q + q^2 + ...`
//!   up to `max_bounces` terms with `q` the largest albedo (Russian roulette
//!   continues with probability `max(Kd)`), with a margin for chance;
//! - cells: `cells` (plus the coverage cells, at most 1/8 + 16 more) x
//!   `cell_samples` sample points;
//! - light sets: cells x VPLs x the share of (cell, VPL) pairs a cell keeps
//!   (fully or partly visible). That share depends on the scene's
//!   occlusion (30 % in the Cornell box, about 1 % on the office floor), so
//!   it is measured by a small probe: the first [`PROBE_PATHS`] light paths
//!   and the first [`PROBE_CELLS`] SSPs of the bake itself (the same
//!   counter-based draws), one shadow ray per facing (SSP, VPL) pair. The
//!   estimate keeps twice the probe's share plus 2 % (partly visible pairs
//!   seen by other samples than the SSP, dilation, the probe's own noise).

use crate::cells::line_hits;
use crate::lightsets::Shard;
use crate::{BakeParams, bounding_sphere, streams, vpl};
use lls_core::bvh::{Tracer, build_bvh};
use lls_core::light::Coupling;
use lls_core::progress::Silent;
use lls_core::records::{CellInfo, Emitter, KdNode, LightNode, Ssp, Triangle, Vpl};
use lls_core::scene::Scene;
use rayon::prelude::*;

/// Light paths of the visibility probe.
pub const PROBE_PATHS: u64 = 128;
/// SSPs of the visibility probe.
pub const PROBE_CELLS: usize = 256;

/// The process's own footprint: code, runtime, thread stacks touched.
const BASE: u64 = 24 << 20;
/// Scene bytes per triangle kept (triangle, material index) and left by the
/// OBJ loader (its vertex, index and face arrays).
const SCENE_PER_TRIANGLE: u64 = 160;
/// BVH bytes per triangle, at the build's peak (obvhs' build arrays).
const BVH_PER_TRIANGLE: u64 = 400;
/// VPL-phase bytes per VPL at its peak: the per-chunk vectors (grown by
/// doubling), their concatenation, the Morton keys and the reordered copy.
const VPL_PHASE: u64 = 4 * size_of::<Vpl>() as u64 + 16;
/// Sample point (`SidePoint`): position, error bound, normals, triangle.
const SAMPLE: u64 = 52;
/// Cell-phase bytes per sample point at its peak: the line hits (grown up to
/// twice the wanted count), their owners, the sort order and the grouped copy.
const CELL_PHASE_PER_SAMPLE: u64 = 2 * SAMPLE + 8 + 1 + 16 + SAMPLE;
/// Cell bytes kept per cell: SSP, its point, kd node, offset.
const CELL: u64 = size_of::<Ssp>() as u64 + SAMPLE + size_of::<KdNode>() as u64 + 4;
/// Light-set bytes per kept (cell, VPL) pair at the phase's peak: the first
/// pass's sets (grown by doubling), the dilated copy, the cell's entries and
/// the gathered output (grown by doubling).
const PER_PAIR: u64 = 16 + 12 + 8 + 12;
/// Light-set bytes per cell besides its pairs: its first-pass result, its
/// dilated sets, its finished entries and its header.
const PER_CELL_SETS: u64 = 192 + 64 + 88 + size_of::<CellInfo>() as u64;

/// Which part of a bake an estimate is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Job {
    /// The whole bake on one machine.
    Whole,
    /// One shard: the first pass over its cells, written as a part.
    Shard(Shard),
    /// The merge of a sharded bake, whose parts hold this many first-pass
    /// entries (fully and partly visible pairs) in all.
    Merge {
        /// The parts' entries, summed.
        entries: u64,
    },
}

/// What a bake is expected to hold at its peak, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryEstimate {
    /// Expected VPLs (an upper estimate).
    pub vpls: u64,
    /// Cells, coverage cells included (an upper bound).
    pub cells: u64,
    /// Sample points.
    pub samples: u64,
    /// The probe's share of (cell, VPL) pairs visible.
    pub probe_share: f64,
    /// Kept (cell, VPL) pairs the estimate allows for.
    pub pairs: u64,
    /// Bytes of the scene and its BVH.
    pub scene_bytes: u64,
    /// Bytes of the VPL phase at its peak.
    pub vpl_bytes: u64,
    /// Bytes of the cell phase at its peak (VPLs kept included).
    pub cell_bytes: u64,
    /// Bytes of the light-set phase at its peak (VPLs and cells included).
    pub lightset_bytes: u64,
    /// The estimated peak resident memory of the whole process.
    pub peak: u64,
}

/// What dominates an estimate, to tell the user which flags to lower.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dominant {
    /// The scene and its BVH.
    Scene,
    /// The VPLs.
    Vpls,
    /// The cells' sample points.
    Samples,
    /// The light sets.
    LightSets,
}

impl MemoryEstimate {
    /// Which part of the estimate is largest.
    pub fn dominant(&self) -> Dominant {
        let samples = self.samples * SAMPLE;
        let vpls = self.vpl_bytes.max(self.vpls * size_of::<Vpl>() as u64);
        let sets = self.pairs * PER_PAIR;
        let parts = [
            (self.scene_bytes, Dominant::Scene),
            (vpls, Dominant::Vpls),
            (samples, Dominant::Samples),
            (sets, Dominant::LightSets),
        ];
        parts
            .iter()
            .max_by_key(|p| p.0)
            .map_or(Dominant::Scene, |p| p.1)
    }

    /// The `bake` flags that lower the dominant part.
    pub fn flags_to_lower(&self) -> &'static str {
        match self.dominant() {
            Dominant::Scene => "a smaller scene (its triangles and BVH alone do not fit)",
            Dominant::Vpls => "--light-paths (or --max-bounces)",
            Dominant::Samples => "--cell-samples or --cells",
            Dominant::LightSets => "--cells or --light-paths",
        }
    }
}

/// The expected number of VPLs of `params` in `scene`, an upper estimate:
/// `light_paths` times the expected path length with the largest albedo
/// as the roulette's continuation probability, plus a margin for chance,
/// and never more than one VPL per path and bounce.
pub fn expected_vpls(scene: &Scene, params: &BakeParams) -> u64 {
    let q = scene
        .materials
        .iter()
        .map(|m| m.kd.iter().fold(0.0f32, |a, &b| a.max(b)))
        .fold(0.0f32, f32::max)
        .clamp(0.0, 1.0);
    let q = f64::from(q);
    let mut len = 1.0;
    let mut term = 1.0;
    for _ in 0..params.max_bounces {
        term *= q;
        len += term;
        if term < 1e-9 {
            break;
        }
    }
    let paths = params.light_paths as f64;
    let expected = paths * len;
    let most = paths * (1.0 + f64::from(params.max_bounces));
    let margin = 1.05 * expected + 8.0 * expected.sqrt() + 64.0;
    margin.min(most).ceil() as u64
}

/// The share of (SSP, VPL) pairs of the bake that face each other and see
/// each other, from its first [`PROBE_PATHS`] light paths and first
/// [`PROBE_CELLS`] SSPs (1 where the probe finds none).
pub fn probe_share(scene: &Scene, tracer: &Tracer, emitters: &[Emitter], params: &BakeParams) -> f64 {
    let (center, radius) = bounding_sphere(scene);
    let mut vpls = Vec::new();
    for i in 0..PROBE_PATHS.min(params.light_paths) {
        vpl::trace_path(scene, emitters, tracer, params, i, &mut vpls);
    }
    let want = PROBE_CELLS.min(params.cells as usize);
    let (ssps, _) = line_hits(
        tracer,
        center,
        radius,
        params.seed,
        streams::SSP_LINES,
        want,
        &Silent,
    );
    let pairs = (ssps.len() * vpls.len()) as u64;
    if pairs == 0 {
        return 1.0;
    }
    let seen: u64 = ssps
        .par_iter()
        .map(|s| {
            vpls.iter()
                .filter(|v| {
                    let (p, n) = (glam::Vec3::from(v.pos), glam::Vec3::from(v.normal));
                    Coupling::new(s.point.p, s.normal, p, n).facing()
                        && tracer.visible(&s.point, p, glam::Vec3::from(v.pos_err), n)
                })
                .count() as u64
        })
        .sum();
    seen as f64 / pairs as f64
}

/// The estimated peak resident memory of a whole bake of `scene` with
/// `params` ([`Job::Whole`]); see [`memory_estimate_for`].
pub fn memory_estimate(scene: &Scene, params: &BakeParams) -> MemoryEstimate {
    memory_estimate_for(scene, params, Job::Whole)
}

/// The estimated peak resident memory of `job` (see the module doc). It
/// builds the scene's BVH for the visibility probe (small next to what it
/// guards) and allocates nothing that grows with the parameters.
pub fn memory_estimate_for(scene: &Scene, params: &BakeParams, job: Job) -> MemoryEstimate {
    let tris = scene.triangles.len() as u64;
    let scene_bytes = tris * (SCENE_PER_TRIANGLE + BVH_PER_TRIANGLE)
        + (scene.materials.len() * 24) as u64
        + tris * size_of::<Triangle>() as u64;
    let vpls = expected_vpls(scene, params);
    let cells = u64::from(params.cells) + u64::from(params.cells) / 8 + 16;
    let samples = u64::from(params.cells) * u64::from(params.cell_samples.saturating_sub(1));
    let probe = match job {
        Job::Merge { .. } => 0.0,
        _ => {
            let bvh = build_bvh(&scene.triangles);
            let emitters = scene.emitters();
            match Tracer::new(&bvh.nodes, &bvh.prim_indices, &scene.triangles) {
                Ok(t) if !emitters.is_empty() => probe_share(scene, &t, &emitters, params),
                _ => 1.0,
            }
        }
    };
    let share = (2.0 * probe + 0.02).min(1.0);
    let all_pairs = (cells as f64 * vpls as f64 * share).ceil() as u64;
    let (pairs, set_cells) = match job {
        Job::Whole => (all_pairs, cells),
        Job::Shard(s) => (
            all_pairs.div_ceil(u64::from(s.count())),
            cells.div_ceil(u64::from(s.count())),
        ),
        Job::Merge { entries } => (entries.saturating_mul(2), cells),
    };
    let vpl_kept = vpls * size_of::<Vpl>() as u64;
    let vpl_bytes = vpls.saturating_mul(VPL_PHASE);
    let cell_kept = samples.saturating_mul(SAMPLE) + cells * CELL;
    let cell_bytes = vpl_kept
        + samples.saturating_mul(CELL_PHASE_PER_SAMPLE)
        + cells * CELL;
    let sets = match job {
        // A shard keeps its cells' first-pass sets (grown by doubling) and
        // their records for the part file.
        Job::Shard(_) => pairs.saturating_mul(16 + 8) + set_cells * (192 + 48),
        _ => {
            pairs.saturating_mul(PER_PAIR)
                + set_cells * PER_CELL_SETS
                + 2 * vpls * size_of::<LightNode>() as u64
        }
    };
    let lightset_bytes = vpl_kept + cell_kept + sets + (1 << 20);
    let peak = BASE + scene_bytes + vpl_bytes.max(cell_bytes).max(lightset_bytes);
    MemoryEstimate {
        vpls,
        cells,
        samples,
        probe_share: probe,
        pairs,
        scene_bytes,
        vpl_bytes,
        cell_bytes,
        lightset_bytes,
        peak,
    }
}
