//! Cells from global lines.
//!
//! A global line is a uniformly distributed random line through the scene's
//! bounding sphere: a uniform direction and a uniform point on the disk
//! across the sphere perpendicular to it. Every intersection along the line
//! is kept, so the hits are uniformly dense per unit area on every surface,
//! and each hit samples the side of the surface that faces where the line
//! came from (both sides get hits, from lines of opposite directions).
//!
//! The first hits become the SSPs (one per cell) and the kd-tree is built
//! over them; further hits, drawn from an independent stream of lines, are
//! assigned to their nearest compatible SSP by the same lookup render uses
//! ([`lls_core::cells::KdTree::nearest_compatible`]) and become the cell's
//! sample points, with the SSP itself. Sample hits that no SSP accepts
//! (surfaces the SSP lines missed) make extra SSPs, so every sampled
//! surface has a cell.

use crate::{BakeParams, Progress, streams};
use glam::Vec3;
use lls_core::bvh::{Hit, Tracer};
use lls_core::cells::{CellRule, KdTree, build_kdtree};
use lls_core::ray::SurfacePoint;
use lls_core::records::{KdNode, Ssp};
use lls_core::sampling::{Rng, orthonormal_basis, uniform_sphere};
use lls_core::scene::{Scene, triangle_area};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// A surface point on a chosen side: where it is, with its error bound, and
/// the unit normal of the side it samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SidePoint {
    /// The point, its error bound, geometric normal and triangle.
    pub point: SurfacePoint,
    /// Unit normal of the sampled side.
    pub normal: Vec3,
}

/// The SSP records of `points`, point `i` the SSP of cell `i`.
pub(crate) fn ssps_of(points: &[SidePoint]) -> Vec<Ssp> {
    points
        .iter()
        .enumerate()
        .map(|(i, s)| Ssp {
            pos: s.point.p.to_array(),
            normal: s.normal.to_array(),
            triangle: s.point.triangle,
            cell: i as u32,
        })
        .collect()
}

/// The cells: SSPs, their kd-tree and every cell's sample points.
pub struct CellSet {
    /// One SSP per cell.
    pub ssps: Vec<Ssp>,
    /// The SSPs' surface points (for shadow rays from the SSP itself).
    pub ssp_points: Vec<SidePoint>,
    /// The kd-tree over `ssps`.
    pub kd_nodes: Vec<KdNode>,
    /// The assignment rule used (and to be used by render).
    pub rule: CellRule,
    /// `samples[offsets[c]..offsets[c+1]]` are cell `c`'s extra sample
    /// points (the SSP not included).
    pub offsets: Vec<u32>,
    /// The sample points, grouped by cell.
    pub samples: Vec<SidePoint>,
    /// Sample hits no compatible SSP accepted.
    pub unassigned: u64,
    /// SSPs added (beyond the requested count) on surfaces the first SSPs
    /// missed; they are the last cells.
    pub coverage_cells: u64,
    /// Global lines cast for SSPs and for samples.
    pub lines: u64,
}

impl CellSet {
    /// Number of sample points of cell `c`, its SSP included.
    pub fn sample_count(&self, c: usize) -> u32 {
        self.offsets[c + 1] - self.offsets[c] + 1
    }

    /// Adds the cell figures to a bake summary.
    pub fn add_stats(&self, stats: &mut BTreeMap<String, f64>) {
        let n = self.ssps.len();
        let counts: Vec<u32> = (0..n).map(|c| self.sample_count(c)).collect();
        let sum: u64 = counts.iter().map(|&c| u64::from(c)).sum();
        stats.insert("cells".into(), n as f64);
        stats.insert("samples_per_cell_mean".into(), sum as f64 / n.max(1) as f64);
        stats.insert(
            "samples_per_cell_min".into(),
            counts.iter().copied().min().unwrap_or(0) as f64,
        );
        stats.insert(
            "samples_per_cell_max".into(),
            counts.iter().copied().max().unwrap_or(0) as f64,
        );
        stats.insert("samples_unassigned".into(), self.unassigned as f64);
        stats.insert("cells_for_coverage".into(), self.coverage_cells as f64);
        stats.insert("global_lines".into(), self.lines as f64);
        stats.insert("cell_max_dist".into(), f64::from(self.rule.max_dist));
    }
}

/// All hits of global line `i` of `stream`, each with the side facing the
/// line's origin.
#[allow(
    clippy::too_many_arguments,
    reason = "the line's full key (seed, stream, index) and the scene's sphere"
)]
fn global_line(
    tracer: &Tracer,
    center: Vec3,
    radius: f32,
    seed: u64,
    stream: u64,
    i: u64,
    hits: &mut Vec<Hit>,
    out: &mut Vec<SidePoint>,
) {
    let mut rng = Rng::new(seed, stream, i);
    let d = uniform_sphere(rng.next_f32(), rng.next_f32());
    let (t, b) = orthonormal_basis(d);
    let r = radius * 1.0001;
    let rho = r * rng.next_f32().sqrt();
    let phi = std::f32::consts::TAU * rng.next_f32();
    let o = center + t * (rho * phi.cos()) + b * (rho * phi.sin()) - d * r;
    hits.clear();
    tracer.all_hits(o, d, 0.0, 2.0 * r, hits);
    for h in hits.iter() {
        let ng = h.point.ng;
        let normal = if ng.dot(d) > 0.0 { -ng } else { ng };
        out.push(SidePoint {
            point: h.point,
            normal,
        });
    }
}

/// Casts global lines of `stream` in index order, in parallel batches, until
/// at least `want` hits are found (or a line budget runs out: an empty or
/// tiny scene). Returns the first `want` hits and the number of lines cast.
pub(crate) fn line_hits(
    tracer: &Tracer,
    center: Vec3,
    radius: f32,
    seed: u64,
    stream: u64,
    want: usize,
    progress: &dyn Progress,
) -> (Vec<SidePoint>, u64) {
    let mut out: Vec<SidePoint> = Vec::with_capacity(want);
    let mut next = 0u64;
    let mut batch = 4096u64;
    // A line that hits nothing costs little; stop after 64x the lines the
    // wanted count would need at one hit per line.
    let budget = (want as u64).saturating_mul(64).max(1 << 20);
    while out.len() < want && next < budget {
        let got: Vec<Vec<SidePoint>> = (0..batch.div_ceil(256))
            .into_par_iter()
            .map(|c| {
                let mut hits = Vec::new();
                let mut pts = Vec::new();
                let lo = next + c * 256;
                for i in lo..(lo + 256).min(next + batch) {
                    global_line(tracer, center, radius, seed, stream, i, &mut hits, &mut pts);
                }
                pts
            })
            .collect();
        let before = out.len();
        for g in got {
            out.extend(g);
        }
        progress.tick((out.len().min(want) - before.min(want)) as u64);
        next += batch;
        batch = (batch * 2).min(1 << 18);
    }
    out.truncate(want);
    (out, next)
}

/// Builds the cells: SSPs, kd-tree, the rule, and each cell's samples.
pub fn build(
    scene: &Scene,
    tracer: &Tracer,
    center: Vec3,
    radius: f32,
    params: &BakeParams,
    progress: &dyn Progress,
) -> CellSet {
    let n = params.cells as usize;
    progress.phase("ssps", n as u64);
    let (ssp_points, lines_a) = line_hits(
        tracer,
        center,
        radius,
        params.seed,
        streams::SSP_LINES,
        n,
        progress,
    );
    progress.done();
    let ssps = ssps_of(&ssp_points);
    let kd_nodes = build_kdtree(&ssps);

    // Mean spacing of SSPs over both sides of every surface.
    let area: f64 = scene
        .triangles
        .iter()
        .map(|t| f64::from(triangle_area(t)))
        .sum();
    let spacing = ((2.0 * area) / (std::f64::consts::PI * ssps.len().max(1) as f64)).sqrt();
    let rule = CellRule {
        normal_cos: params.normal_cos,
        plane_slope: params.plane_slope,
        max_dist: (spacing * f64::from(params.max_dist_spacings)) as f32,
    };

    let extra = ssps.len() * (params.cell_samples as usize).saturating_sub(1);
    progress.phase("samples", extra as u64);
    let (raw, lines_b) = line_hits(
        tracer,
        center,
        radius,
        params.seed,
        streams::SAMPLE_LINES,
        extra,
        progress,
    );
    let tree = KdTree::new(&kd_nodes, &ssps);
    let mut owner: Vec<Option<u32>> = raw
        .par_iter()
        .map(|s| tree.nearest_compatible(s.point.p, s.normal, &rule))
        .collect();
    // Surfaces no SSP covers (a narrow face that no SSP line happened to
    // hit, such as a door jamb or a table leg at high cell counts) still
    // get sample hits, which no cell accepts: such hits, in line order,
    // become extra SSPs wherever none of the extra ones accepts them yet,
    // and the samples are assigned again, so that every sampled surface has
    // a cell and render does not fall back to testing every VPL there.
    let mut ssps = ssps;
    let mut ssp_points = ssp_points;
    let mut kd_nodes = kd_nodes;
    let first_extra = ssps.len();
    let is_ssp = add_coverage_ssps(&raw, &owner, &rule, &mut ssps, &mut ssp_points);
    let coverage_cells = (ssps.len() - first_extra) as u64;
    if coverage_cells > 0 {
        kd_nodes = build_kdtree(&ssps);
        let tree = KdTree::new(&kd_nodes, &ssps);
        owner = raw
            .par_iter()
            .zip(&is_ssp)
            .map(|(s, &own)| {
                if own {
                    None
                } else {
                    tree.nearest_compatible(s.point.p, s.normal, &rule)
                }
            })
            .collect();
    }
    progress.done();
    let (offsets, samples) = group_by_cell(&raw, &owner, ssps.len());
    let unassigned = (raw.len() - samples.len()) as u64 - coverage_cells;
    CellSet {
        ssps,
        ssp_points,
        kd_nodes,
        rule,
        offsets,
        samples,
        unassigned,
        coverage_cells,
        lines: lines_a + lines_b,
    }
}

/// Makes extra SSPs of the sample hits `raw` that no cell accepts (`owner`
/// is `None`), in line order, wherever none of the extra ones accepts them
/// yet (at most `ssps.len() / 8 + 16`); returns which hits became SSPs.
fn add_coverage_ssps(
    raw: &[SidePoint],
    owner: &[Option<u32>],
    rule: &CellRule,
    ssps: &mut Vec<Ssp>,
    ssp_points: &mut Vec<SidePoint>,
) -> Vec<bool> {
    let mut is_ssp = vec![false; raw.len()];
    let first_extra = ssps.len();
    let cap = ssps.len() / 8 + 16;
    for (i, s) in raw.iter().enumerate() {
        if owner[i].is_some() || ssps.len() - first_extra >= cap {
            continue;
        }
        let covered = ssps[first_extra..].iter().any(|x| {
            rule.accepts(s.point.p, s.normal, Vec3::from(x.pos), Vec3::from(x.normal))
                .is_some()
        });
        if !covered {
            is_ssp[i] = true;
            ssps.push(Ssp {
                pos: s.point.p.to_array(),
                normal: s.normal.to_array(),
                triangle: s.point.triangle,
                cell: ssps.len() as u32,
            });
            ssp_points.push(*s);
        }
    }
    is_ssp
}

/// The sample hits `raw` grouped by their cell `owner` (of `cells`; `None`:
/// none): per-cell counts summed into `offsets`, and the hits sorted by
/// (cell, line index), so that line order is kept within a cell.
fn group_by_cell(
    raw: &[SidePoint],
    owner: &[Option<u32>],
    cells: usize,
) -> (Vec<u32>, Vec<SidePoint>) {
    let mut offsets = vec![0u32; cells + 1];
    for c in owner.iter().flatten() {
        offsets[*c as usize + 1] += 1;
    }
    for c in 0..cells {
        offsets[c + 1] += offsets[c];
    }
    let mut order: Vec<(u32, usize)> = owner
        .iter()
        .enumerate()
        .filter_map(|(i, o)| o.map(|c| (c, i)))
        .collect();
    order.sort_unstable();
    let samples = order.iter().map(|&(_, i)| raw[i]).collect();
    (offsets, samples)
}
