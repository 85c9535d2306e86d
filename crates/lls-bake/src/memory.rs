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
//! - VPLs: `light_paths` x the VPLs per path of the probe (below), with a
//!   margin for chance;
//! - cells: `cells` (plus the coverage cells, at most 1/8 + 16 more) x
//!   `cell_samples` sample points;
//! - light sets: cells x VPLs x the share of (cell, VPL) pairs a cell keeps
//!   (fully or partly visible). That share depends on the scene's
//!   occlusion (30 % in the Cornell box, about 1 % on the office floor), so
//!   it is measured by a small probe: the first [`PROBE_PATHS`] light paths
//!   and the first [`PROBE_CELLS`] SSPs of the bake itself (the same
//!   counter-based draws), where a facing (SSP, VPL) pair counts if the VPL
//!   is seen from the SSP or from one of its [`PROBE_NEIGHBOURS`] nearest
//!   compatible SSPs (as a cell keeps what its samples see partly and what
//!   dilation adds from its neighbours' sets). The estimate keeps 1.5 times
//!   that share plus 1.5 % of all pairs (see `SHARE_FACTOR`).

use crate::cells::{SidePoint, line_hits};
use crate::lightsets::Shard;
use crate::{BakeParams, bounding_sphere, streams, vpl};
use lls_core::bvh::{Tracer, build_bvh};
use lls_core::cells::{CellRule, KdTree, build_kdtree};
use lls_core::light::Coupling;
use lls_core::progress::Silent;
use lls_core::records::{CellInfo, Emitter, KdNode, LightNode, Ssp, Triangle, Vpl};
use lls_core::scene::Scene;
use rayon::prelude::*;

/// Light paths of the visibility probe.
pub const PROBE_PATHS: u64 = 256;
/// SSPs of the visibility probe.
pub const PROBE_CELLS: usize = 256;

/// The process's own footprint: code, runtime, thread stacks touched.
const BASE: u64 = 24 << 20;
/// Scene bytes per triangle kept (triangle, material index) and left by the
/// OBJ loader (its vertex, index and face arrays).
const SCENE_PER_TRIANGLE: u64 = 160;
/// BVH bytes per triangle, at the build's peak (the builder's references,
/// bins and the nodes and packs it lays out).
const BVH_PER_TRIANGLE: u64 = 400;
/// Planar-patch bytes per triangle kept through the light sets' first pass
/// (`lightsets::patches`: a patch's triangles and boundary edges in its
/// plane's coordinates, at most 72 + 3 x 72 bytes a triangle of a patch,
/// and the triangle's patch index); the build's own arrays come and go
/// before the sets grow.
const PATCHES_PER_TRIANGLE: u64 = 300;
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
/// pass's sets, the dilated copy, the cell's entries and the gathered
/// output. Measured: the default bakes' peak resident set over their kept
/// pairs (fully and partly visible, dilation's added), everything else
/// included, is 20.4 bytes on the Cornell box, 26.3 on the office floor
/// and 26.7 on Sibenik.
const PER_PAIR: u64 = 28;
/// A shard's bytes per kept pair: its first-pass sets and their records.
const SHARD_PER_PAIR: u64 = 20;
/// The kept share of pairs is at most this times the probe's near share
/// ([`Probe::near_share`]) plus [`SHARE_MARGIN`] (the pairs seen from a
/// cell's samples and its neighbours' but from none of the SSPs, the
/// probe's noise). Measured on the default bakes, near share against kept
/// share: Cornell box 0.275 / 0.299, office floor 0.0136 / 0.0332,
/// Sibenik 0.148 / 0.213 (the SSPs' own shares, 0.264, 0.0047 and 0.064,
/// were 1.1x, 7.1x and 3.3x short), so the rule's 0.428, 0.0354 and 0.237
/// hold 1.43x, 1.07x and 1.11x what is kept.
const SHARE_FACTOR: f64 = 1.5;
/// See [`SHARE_FACTOR`].
const SHARE_MARGIN: f64 = 0.015;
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
    /// entries (fully and partly visible pairs) in all, of this many VPLs
    /// and cells (the parts say).
    Merge {
        /// The parts' entries, summed.
        entries: u64,
        /// The bake's VPLs.
        vpls: u64,
        /// The bake's cells.
        cells: u64,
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
    /// The probe's share of (cell, VPL) pairs visible from the cell's SSP
    /// or its neighbours' ([`Probe::near_share`]).
    pub probe_near_share: f64,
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
    /// The parts of the estimate, largest first, with the `bake` flags that
    /// lower each.
    fn terms(&self) -> [(u64, Dominant, &'static [&'static str]); 4] {
        let mut t = [
            (self.scene_bytes, Dominant::Scene, &[][..]),
            (
                self.vpl_bytes.max(self.vpls * size_of::<Vpl>() as u64),
                Dominant::Vpls,
                &["--light-paths", "--max-bounces"][..],
            ),
            (
                self.samples.saturating_mul(SAMPLE),
                Dominant::Samples,
                &["--cell-samples", "--cells"][..],
            ),
            (
                self.pairs.saturating_mul(PER_PAIR),
                Dominant::LightSets,
                &["--cells", "--light-paths"][..],
            ),
        ];
        t.sort_by_key(|b| std::cmp::Reverse(b.0));
        t
    }

    /// Which part of the estimate is largest.
    pub fn dominant(&self) -> Dominant {
        self.terms()[0].1
    }

    /// The `bake` flags to lower so that the bake fits in `limit` bytes:
    /// those of every part that alone exceeds it (of the largest part if
    /// none does), the flag that lowers most of them first, e.g.
    /// `--light-paths (or --cells, --max-bounces)`.
    pub fn flags_to_lower(&self, limit: u64) -> String {
        let terms = self.terms();
        let over: Vec<_> = terms.iter().filter(|t| t.0 > limit).collect();
        let over = if over.is_empty() {
            vec![&terms[0]]
        } else {
            over
        };
        // Flags in order of first appearance, with how many parts each
        // lowers.
        let mut flags: Vec<(&str, usize)> = Vec::new();
        for t in &over {
            for &f in t.2 {
                match flags.iter_mut().find(|x| x.0 == f) {
                    Some(x) => x.1 += 1,
                    None => flags.push((f, 1)),
                }
            }
        }
        // Stable: ties keep the order of the largest part first.
        flags.sort_by_key(|b| std::cmp::Reverse(b.1));
        match flags.split_first() {
            None => "the scene's size (its triangles and BVH alone do not fit)".to_string(),
            Some((first, [])) => first.0.to_string(),
            Some((first, rest)) => {
                let rest: Vec<&str> = rest.iter().map(|f| f.0).collect();
                format!("{} (or {})", first.0, rest.join(", "))
            }
        }
    }
}

/// The expected number of VPLs of `params`, an upper estimate: the
/// probe's VPLs per path (its paths are the bake's first ones) times
/// `light_paths` (the bake's, resolved: see [`resolved_light_paths`]),
/// plus a margin for chance, and never more than one VPL per path and
/// bounce.
pub fn expected_vpls(params: &BakeParams, light_paths: u64, vpls_per_path: f64) -> u64 {
    let paths = light_paths as f64;
    let expected = paths * vpls_per_path;
    let most = paths * (1.0 + f64::from(params.max_bounces));
    let margin = 1.1 * expected + 8.0 * expected.sqrt() + 64.0;
    margin.min(most).ceil() as u64
}

/// What the probe found: the VPLs per light path, and the share of (SSP,
/// VPL) pairs that face and see each other.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Probe {
    /// VPLs per light path over the probe's paths.
    pub vpls_per_path: f64,
    /// Share of the probe's (SSP, VPL) pairs visible (1 where it has none).
    pub share: f64,
    /// Share of the probe's (SSP, VPL) pairs where the VPL faces the SSP
    /// and is seen from it or from one of its [`PROBE_NEIGHBOURS`] nearest
    /// compatible SSPs (1 where it has none): what a cell keeps, its
    /// samples' partly visible VPLs and its dilation by its neighbours'
    /// sets included.
    pub near_share: f64,
}

/// Neighbouring SSPs the probe also sees from (the cells whose sets a
/// cell's dilation adds: [`crate::lightsets::NEIGHBOURS`]).
pub const PROBE_NEIGHBOURS: usize = crate::lightsets::NEIGHBOURS;

/// [`PROBE_PATHS`] of the bake's light paths, spread over its index range, and its first [`PROBE_CELLS`]
/// SSPs (the same counter-based draws as the bake's): VPLs per path, and
/// the share of (SSP, VPL) pairs that face each other and see each other.
pub fn probe(
    scene: &Scene,
    tracer: &Tracer,
    emitters: &[Emitter],
    params: &BakeParams,
    light_paths: u64,
) -> Probe {
    let (center, radius) = bounding_sphere(scene);
    let mut vpls = Vec::new();
    // Spread over the whole index range: consecutive paths leave the same
    // emitter (see `vpl`), and the probe should see them all.
    let probe_paths = PROBE_PATHS.min(light_paths);
    let traced = BakeParams {
        light_paths: Some(light_paths),
        ..params.clone()
    };
    for k in 0..probe_paths {
        let i = (u128::from(k) * u128::from(light_paths) / u128::from(probe_paths)) as u64;
        vpl::trace_path(scene, emitters, tracer, &traced, i, &mut vpls);
    }
    // All the bake's SSPs (the same draws; a line per SSP or so, cheap
    // beside the bake), of which the first are the probe's.
    let (all, _) = line_hits(
        tracer,
        center,
        radius,
        params.seed,
        streams::SSP_LINES,
        params.cells as usize,
        &Silent,
    );
    let ssps = &all[..PROBE_CELLS.min(all.len())];
    let paths = PROBE_PATHS.min(light_paths).max(1);
    let vpls_per_path = vpls.len() as f64 / paths as f64;
    let pairs = (ssps.len() * vpls.len()) as u64;
    if pairs == 0 {
        return Probe {
            vpls_per_path,
            share: 1.0,
            near_share: 1.0,
        };
    }
    // Each probe SSP's neighbours as dilation finds them: the nearest
    // compatible SSPs in the kd-tree over all of them (itself among them).
    let all_ssps = crate::cells::ssps_of(&all);
    let kd_nodes = build_kdtree(&all_ssps);
    let tree = KdTree::new(&kd_nodes, &all_ssps);
    let rule = CellRule {
        normal_cos: params.normal_cos,
        plane_slope: params.plane_slope,
        max_dist: f32::INFINITY,
    };
    let visible = |s: &SidePoint, v: &Vpl| {
        let n = glam::Vec3::from(v.normal);
        tracer.visible(
            &s.point,
            glam::Vec3::from(v.pos),
            glam::Vec3::from(v.pos_err),
            n,
        )
    };
    let facing = |s: &SidePoint, v: &Vpl| {
        let (p, n) = (glam::Vec3::from(v.pos), glam::Vec3::from(v.normal));
        Coupling::new(s.point.p, s.normal, p, n).facing()
    };
    let (seen, near): (u64, u64) = ssps
        .par_iter()
        .enumerate()
        .map(|(i, s)| {
            let mut found = Vec::new();
            tree.k_nearest_compatible(s.point.p, s.normal, &rule, PROBE_NEIGHBOURS + 1, &mut found);
            let neighbours: Vec<&SidePoint> = found
                .iter()
                .filter(|&&(_, j)| j as usize != i)
                .take(PROBE_NEIGHBOURS)
                .map(|&(_, j)| &all[j as usize])
                .collect();
            let (mut seen, mut near) = (0u64, 0u64);
            for v in vpls.iter().filter(|v| facing(s, v)) {
                if visible(s, v) {
                    seen += 1;
                    near += 1;
                } else if neighbours.iter().any(|o| facing(o, v) && visible(o, v)) {
                    near += 1;
                }
            }
            (seen, near)
        })
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    Probe {
        vpls_per_path,
        share: seen as f64 / pairs as f64,
        near_share: near as f64 / pairs as f64,
    }
}

/// The number of light paths a bake with `params` traces: the given one,
/// or the automatic budget's choice (the same pilot the bake runs).
pub fn resolved_light_paths(
    scene: &Scene,
    emitters: &[Emitter],
    tracer: &Tracer,
    params: &BakeParams,
) -> u64 {
    params.light_paths.unwrap_or_else(|| {
        let (center, radius) = bounding_sphere(scene);
        crate::budget::light_paths(scene, emitters, tracer, center, radius, params).light_paths
    })
}

/// The estimated peak resident memory of a whole bake of `scene` with
/// `params` ([`Job::Whole`]); see [`memory_estimate_for`].
pub fn memory_estimate(scene: &Scene, params: &BakeParams) -> MemoryEstimate {
    memory_estimate_for(scene, params, Job::Whole)
}

/// The estimated peak resident memory of `job` (see the module doc). It
/// builds the scene's BVH for the probe (small next to what it guards) and
/// allocates nothing that grows with the parameters.
pub fn memory_estimate_for(scene: &Scene, params: &BakeParams, job: Job) -> MemoryEstimate {
    let tris = scene.triangles.len() as u64;
    let scene_bytes = tris * (SCENE_PER_TRIANGLE + BVH_PER_TRIANGLE + PATCHES_PER_TRIANGLE)
        + (scene.materials.len() * 24) as u64
        + tris * size_of::<Triangle>() as u64;
    let cell_bound = u64::from(params.cells) + u64::from(params.cells) / 8 + 16;
    let samples = u64::from(params.cells) * u64::from(params.cell_samples.saturating_sub(1));
    let (vpls, cells, (share, near_share), pairs, set_cells) = match job {
        Job::Merge {
            entries,
            vpls,
            cells,
        } => (vpls, cells, (0.0, 0.0), entries + entries / 8, cells),
        Job::Whole | Job::Shard(_) => {
            let bvh = build_bvh(&scene.triangles);
            let emitters = scene.emitters();
            let (p, light_paths) = match Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles) {
                Ok(t) if !emitters.is_empty() => {
                    let n = resolved_light_paths(scene, &emitters, &t, params);
                    (probe(scene, &t, &emitters, params, n), n)
                }
                // No light: the bake fails before it allocates anything.
                _ => (
                    Probe {
                        vpls_per_path: 0.0,
                        share: 0.0,
                        near_share: 0.0,
                    },
                    0,
                ),
            };
            let vpls = expected_vpls(params, light_paths, p.vpls_per_path);
            // Cells of only their SSP have no light set below
            // `min_cell_samples` 2 (the `--cell-samples 1` bakes).
            let no_sets = params.cell_samples <= 1 && params.min_cell_samples > 1;
            let kept = if no_sets {
                0.0
            } else {
                (SHARE_FACTOR * p.near_share + SHARE_MARGIN).min(1.0)
            };
            let pairs = (cell_bound as f64 * vpls as f64 * kept).ceil() as u64;
            match job {
                Job::Shard(s) => {
                    let n = u64::from(s.count());
                    (
                        vpls,
                        cell_bound,
                        (p.share, p.near_share),
                        pairs.div_ceil(n),
                        cell_bound.div_ceil(n),
                    )
                }
                _ => (vpls, cell_bound, (p.share, p.near_share), pairs, cell_bound),
            }
        }
    };
    let vpl_kept = vpls * size_of::<Vpl>() as u64;
    let vpl_bytes = vpls.saturating_mul(VPL_PHASE);
    let cell_kept = samples.saturating_mul(SAMPLE) + cells * CELL;
    let cell_bytes = vpl_kept + samples.saturating_mul(CELL_PHASE_PER_SAMPLE) + cells * CELL;
    let sets = match job {
        // A shard keeps its cells' first-pass sets (grown by doubling) and
        // their records for the part file.
        Job::Shard(_) => pairs.saturating_mul(SHARD_PER_PAIR) + set_cells * (192 + 48),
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
        probe_share: share,
        probe_near_share: near_share,
        pairs,
        scene_bytes,
        vpl_bytes,
        cell_bytes,
        lightset_bytes,
        peak,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::obj::load_obj;
    use std::path::PathBuf;

    fn scene(rel: &str) -> Scene {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(rel);
        load_obj(&p).unwrap().0
    }

    /// The estimate bounds the peak resident set of real bakes, measured
    /// with `/usr/bin/time -v target/release/bake SCENE -o X --light-paths
    /// P --cells C --cell-samples K` (maximum resident set size, KiB), and
    /// is not wildly above it.
    #[test]
    fn the_estimate_bounds_measured_peaks() {
        const CORNELL: &str = "scenes/cornell-box/cornell.obj";
        const OFFICE: &str = "scenes/office-floor/office-floor.obj";
        let cases: [(&str, u64, u32, u32, u64); 9] = [
            (CORNELL, 256, 2048, 25, 24_540),
            (CORNELL, 1024, 8192, 25, 211_160),
            (CORNELL, 1_000_000, 64, 1, 536_548),
            (CORNELL, 64, 2048, 200, 72_132),
            ("tests/data/room.obj", 256, 2048, 25, 30_992),
            (
                "scenes/office-floor/office-floor.obj",
                400,
                12_500,
                25,
                53_392,
            ),
            // The default bakes of 2026-12-23 (their VmHWM): the Cornell
            // box at its automatic budget and twice it, the office floor.
            (CORNELL, 6127, 8192, 25, 1_129_980),
            (CORNELL, 12_254, 8192, 25, 2_116_696),
            (OFFICE, 16_430, 8192, 25, 700_508),
        ];
        for (path, light_paths, cells, cell_samples, peak_kb) in cases {
            let params = BakeParams {
                light_paths: Some(light_paths),
                cells,
                cell_samples,
                ..BakeParams::default()
            };
            let est = memory_estimate(&scene(path), &params);
            let peak = peak_kb * 1024;
            let ratio = est.peak as f64 / peak as f64;
            eprintln!(
                "{path} {light_paths}/{cells}/{cell_samples}: estimate {} KiB, measured {peak_kb} KiB ({ratio:.2}x)",
                est.peak / 1024
            );
            assert!(
                (1.0..6.0).contains(&ratio),
                "{path} {light_paths}/{cells}/{cell_samples}: estimate {} for a measured peak of {peak} ({ratio:.2}x): {est:?}",
                est.peak
            );
        }
    }

    #[test]
    fn shards_need_less_and_merges_count_what_the_parts_hold() {
        let s = scene("scenes/cornell-box/cornell.obj");
        let params = BakeParams {
            light_paths: Some(1024),
            cells: 100_000,
            ..BakeParams::default()
        };
        let whole = memory_estimate(&s, &params);
        let shard = memory_estimate_for(&s, &params, Job::Shard(Shard::new(0, 4).unwrap()));
        assert!(shard.pairs * 4 >= whole.pairs && shard.pairs < whole.pairs / 3);
        assert!(shard.peak < whole.peak);
        let merge = memory_estimate_for(
            &s,
            &params,
            Job::Merge {
                entries: 1000,
                vpls: 3000,
                cells: 100_000,
            },
        );
        assert_eq!(
            (merge.vpls, merge.cells, merge.pairs),
            (3000, 100_000, 1125)
        );
        // What to lower: what alone does not fit.
        let huge = BakeParams {
            light_paths: Some(4_000_000_000),
            ..BakeParams::default()
        };
        let e = memory_estimate(&s, &huge);
        assert_eq!(e.dominant(), Dominant::LightSets);
        assert_eq!(
            e.flags_to_lower(8 << 30),
            "--light-paths (or --cells, --max-bounces)"
        );
        let e = memory_estimate(
            &s,
            &BakeParams {
                cell_samples: 100_000,
                ..BakeParams::default()
            },
        );
        assert_eq!(e.flags_to_lower(8 << 30), "--cell-samples (or --cells)");
        assert!(e.peak > 100 << 30, "{e:?}");
    }

    #[test]
    fn expected_vpls_follow_the_probe_within_their_bounds() {
        let p = BakeParams {
            max_bounces: 2,
            ..BakeParams::default()
        };
        let v = expected_vpls(&p, 10_000, 2.0);
        assert!((22_000..24_000).contains(&v), "{v}");
        // Never more than one VPL per path and bounce.
        assert_eq!(expected_vpls(&p, 10_000, 3.0), 30_000);
    }
}
