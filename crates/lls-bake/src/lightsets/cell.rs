//! Classifying one cell: every VPL fully, partly or not visible from the
//! cell's sample points.
//!
//! Per VPL, each sample point that faces it (and that it faces) casts a
//! shadow ray. Unless the bake is brute force, the verdicts are found as
//! cheaply as possible without changing them, cluster by cluster of VPLs:
//!
//! 1. a cluster behind every sample is culled whole, and a cluster (or one
//!    VPL) that a recent occluder of the cell blocks ball to ball is
//!    invisible whole ([`super::occluders`]);
//! 2. the cell's recent occluders are tried on the first ray, and on all of
//!    them if they block that one;
//! 3. one shaft query collects the triangles near the SSP→VPL segment, and
//!    the remaining rays are tested against those alone (or, when the shaft
//!    is crowded, traced through the BVH after the recent occluders).
//!
//! The triangle tests of a pair's rays are decided, where that is certain,
//! by the rays' [`Fan`] toward the VPL; a ray's [`Segment`] is built only
//! where a test needs it.

use super::CellResult;
use super::Partial;
use super::occluders::{Ball, OccluderCache, Plane, behind_or_on};
use super::order::Cluster;
use super::patches::Patches;
use crate::cells::{CellSet, SidePoint};
use glam::{DVec3, Vec3};
use lls_core::bvh::Tracer;
use lls_core::light::Coupling;
use lls_core::ray::{Fan, FanOrigins, FanRay, FanTriangle, Segment};
use lls_core::records::{CellInfo, Triangle, Vpl};
use lls_core::scene::luminance;

/// How many times the error bounds of a sample's and a VPL's positions
/// (along each one's normal) each must lie in front of the other's tangent
/// plane for the bake to shadow-test the pair. Nearer to coplanar, the
/// sign of their facing is the positions' rounding: a sample on the top of
/// a ceiling and a VPL under it, "facing" each other by one ulp, whose rays
/// run along the ceiling's triangles, which the shortcuts rule out (they
/// lie on the ends' planes) while the watertight test may hit one by
/// rounding, so that the verdict could differ from a brute-force bake's
/// (measured: once in 153 million pairs on the office floor). Their light
/// is nothing (both cosines at the rounding's size), but such pairs were
/// 7 % of the Cornell box's fully visible pairs and 90 % of the office
/// floor's (the outer skin's cells "seeing" the VPLs inside).
const FACING_ERRORS: f32 = 2.0;

/// Most triangles a shaft may collect before the cell's rays go through the
/// BVH one by one instead.
const SHAFT_LIMIT: usize = 48;

/// What every cell's classification reads.
pub(super) struct Inputs<'a> {
    /// The scene's BVH and triangles.
    pub tracer: &'a Tracer<'a>,
    /// Trace every ray through the BVH: no shaft queries, no occluder
    /// cache, no cluster culling (the same sets, slower; for measurement).
    pub brute_force: bool,
    /// The VPLs, in Morton order.
    pub vpls: &'a [Vpl],
    /// The VPLs' clusters and the groups of them, level by level (level 0
    /// the clusters, see `order::cluster_levels`).
    pub groups: &'a [Vec<Cluster>],
    /// The cells and their sample points.
    pub cells: &'a CellSet,
    /// The scene's planar patches (the occluder cache's blockers).
    pub patches: &'a Patches,
    /// The squared distance at which the geometry term is clamped.
    pub dmin2: f32,
    /// Fewest sample points a cell needs for a light set.
    pub min_samples: u32,
}

/// Classifies every VPL for cell `c`.
pub(super) fn classify_cell(inputs: &Inputs, c: usize) -> CellResult {
    let cell = CellPoints::new(inputs.cells, c);
    if (cell.pts.len() as u32) < inputs.min_samples.max(1) {
        return CellResult {
            info: CellInfo {
                radius: cell.radius,
                ..CellInfo::default()
            },
            ..CellResult::default()
        };
    }
    let mut classifier = CellClassifier::new(inputs, &cell);
    if let Some(top) = inputs.groups.len().checked_sub(1) {
        for i in 0..inputs.groups[top].len() {
            classifier.classify_group(top, i);
        }
    }
    classifier.finish()
}

/// A value built the first time it is needed.
#[derive(Clone, Copy, Debug)]
enum Lazy<T> {
    NotBuilt,
    Built(T),
}

impl<T> Lazy<T> {
    /// The value, built by `build` if it is not yet.
    #[inline]
    fn get_or_build(&mut self, build: impl FnOnce() -> T) -> &mut T {
        if let Lazy::NotBuilt = self {
            *self = Lazy::Built(build());
        }
        match self {
            Lazy::Built(v) => v,
            Lazy::NotBuilt => unreachable!("built above"),
        }
    }
}

/// A sample point as [`CellClassifier::find_facing`] reads it.
#[derive(Clone, Copy, Debug)]
struct SampleCol {
    p: Vec3,
    n: Vec3,
    /// [`facing_error`] of `p`'s error bound.
    err: f32,
}

/// A bound on [`FACING_ERRORS`] times how far the error bound `e` of a
/// position can move it along a unit normal (`|n| . e <= sqrt 3 max(e)`):
/// a pair's least height above each other's planes is the sum of its two
/// ends'.
#[inline]
fn facing_error(e: Vec3) -> f32 {
    FACING_ERRORS * 3f32.sqrt() * e.max_element()
}

/// One cell's sample points and the bounds all its shadow rays share.
struct CellPoints {
    /// The SSP, then the other sample points.
    pts: Vec<SidePoint>,
    /// The sample points' positions, side normals and error bounds, for
    /// the facing test.
    cols: Vec<SampleCol>,
    /// Number of sample points (the divisor of expected contributions).
    n_points: f32,
    /// The SSP's position.
    ssp: Vec3,
    /// Largest distance from the SSP to a sample point.
    radius: f32,
    /// Largest error bound of a sample point's position.
    err: f32,
    /// Largest coordinate magnitude of a sample point.
    scale: f64,
    /// The ball that holds every shadow ray's first end: the samples and
    /// their ray offsets.
    ball: Ball,
    /// Per sample point, the ball that holds its shadow rays' first ends.
    point_balls: Vec<Ball>,
    /// The sample points as the origins of the fans of shadow rays toward
    /// each VPL.
    origins: FanOrigins,
}

impl CellPoints {
    fn new(cells: &CellSet, c: usize) -> CellPoints {
        let lo = cells.offsets[c] as usize;
        let hi = cells.offsets[c + 1] as usize;
        let mut pts: Vec<SidePoint> = Vec::with_capacity(hi - lo + 1);
        pts.push(cells.ssp_points[c]);
        pts.extend_from_slice(&cells.samples[lo..hi]);
        let ssp = pts[0].point.p;
        let radius = pts
            .iter()
            .map(|s| (s.point.p - ssp).length())
            .fold(0.0f32, f32::max);
        let cols = pts
            .iter()
            .map(|x| SampleCol {
                p: x.point.p,
                n: x.normal,
                err: facing_error(x.point.p_err),
            })
            .collect();
        // Capsule radius: the cell's extent plus what the ray offsets may add.
        let err = pts
            .iter()
            .map(|x| x.point.p_err.max_element())
            .fold(0.0f32, f32::max);
        let scale = pts
            .iter()
            .map(|x| f64::from(x.point.p.abs().max_element()))
            .fold(0.0f64, f64::max);
        let ball = Ball {
            center: ssp.as_dvec3(),
            radius: f64::from(radius) + 4.0 * f64::from(err) * 3f64.sqrt(),
        };
        let origins = FanOrigins::new(pts.iter().map(|x| &x.point));
        let point_balls = pts
            .iter()
            .map(|x| Ball {
                center: x.point.p.as_dvec3(),
                radius: 4.0 * f64::from(x.point.p_err.max_element()) * 3f64.sqrt(),
            })
            .collect();
        CellPoints {
            point_balls,
            n_points: pts.len() as f32,
            pts,
            cols,
            ssp,
            radius,
            err,
            scale,
            ball,
            origins,
        }
    }
}

/// The VPL a cell's rays currently go to.
struct Target {
    /// Its index.
    index: u32,
    /// Position, in f32 and f64.
    pos: Vec3,
    pos64: DVec3,
    /// Normal.
    normal: Vec3,
    /// Error bound of the position.
    err: Vec3,
    /// Flux.
    flux: [f32; 3],
    /// Largest coordinate magnitude of the cell's points and the VPL.
    scale: f64,
}

impl Target {
    fn new(index: u32, v: &Vpl, cell: &CellPoints) -> Target {
        let pos = Vec3::from(v.pos);
        Target {
            index,
            pos,
            pos64: pos.as_dvec3(),
            normal: Vec3::from(v.normal),
            err: Vec3::from(v.pos_err),
            flux: v.flux,
            scale: cell.scale.max(f64::from(pos.abs().max_element())),
        }
    }

    /// A ball around the VPL that holds the ends of the rays toward it.
    fn ball(&self) -> Ball {
        Ball {
            center: self.pos64,
            radius: 4.0 * f64::from(self.err.max_element()) * 3f64.sqrt(),
        }
    }
}

/// The shadow rays of one (cell, VPL) pair: the sample points that face the
/// VPL, and each ray's segment, built the first time a test needs it.
#[derive(Default)]
struct PairRays {
    /// Indices of the facing sample points; ray `r` leaves `samples[r]`.
    samples: Vec<u32>,
    segs: Vec<Lazy<Option<Segment>>>,
}

impl PairRays {
    fn len(&self) -> usize {
        self.samples.len()
    }

    /// Forgets the previous pair's segments.
    fn reset(&mut self) {
        self.segs.clear();
        self.segs.resize(self.samples.len(), Lazy::NotBuilt);
    }

    /// Ray `r`'s segment (`None`: it meets nothing), from `pts`.
    #[inline]
    fn segment(&mut self, r: usize, pts: &[SidePoint], vpl: &Target) -> Option<Segment> {
        let from = &pts[self.samples[r] as usize].point;
        *self.segs[r].get_or_build(|| Segment::between(from, vpl.pos, vpl.err, vpl.normal))
    }
}

/// The triangles one shaft query found for a pair, and the cell's record of
/// crowded shafts.
#[derive(Default)]
struct ShaftState {
    /// The candidate triangles, and the traversal stack that found them.
    cands: Vec<u32>,
    stack: Vec<u32>,
    /// The candidates' planes.
    planes: Vec<Plane>,
    /// The candidates prepared for the pair's fan, built on first use.
    fan_tris: Vec<Lazy<Option<FanTriangle>>>,
    /// Consecutive crowded shaft queries of this cell.
    crowded: u32,
    /// Consecutive groups of this cell found obstructed (or not tried).
    clear_misses: u32,
}

/// Classifies the VPLs for one cell; scratch space is reused from pair to
/// pair.
struct CellClassifier<'a> {
    inputs: &'a Inputs<'a>,
    cell: &'a CellPoints,
    tris: &'a [Triangle],
    /// Trace every ray through the BVH (no shaft, cache or culling).
    brute_force: bool,
    cache: OccluderCache<'a>,

    /// Per sample point: does it face the current VPL (and the VPL it)?
    facing: Vec<bool>,
    rays: PairRays,
    /// Per ray: found blocked.
    blocked: Vec<bool>,
    /// Per ray: the fan's ray (`None` where the fan cannot decide).
    fan_rays: Vec<Option<FanRay>>,
    shaft: ShaftState,
    /// Numbers the (cell, VPL) pairs whose fans the occluder cache prepared.
    pair: u64,
    out: CellResult,
}

impl<'a> CellClassifier<'a> {
    fn new(inputs: &'a Inputs<'a>, cell: &'a CellPoints) -> Self {
        let n = cell.pts.len();
        CellClassifier {
            inputs,
            cell,
            tris: inputs.tracer.triangles(),
            brute_force: inputs.brute_force,
            cache: OccluderCache::default(),

            facing: Vec::with_capacity(n),
            rays: PairRays {
                samples: Vec::with_capacity(n),
                segs: Vec::with_capacity(n),
            },
            blocked: Vec::with_capacity(n),
            fan_rays: Vec::with_capacity(n),
            shaft: ShaftState::default(),
            pair: 0,
            out: CellResult {
                info: CellInfo {
                    radius: cell.radius,
                    ..CellInfo::default()
                },
                ..CellResult::default()
            },
        }
    }

    /// The result, once every cluster is classified.
    fn finish(mut self) -> CellResult {
        // The VPLs were visited in index order: the sets are stored so.
        debug_assert!(self.out.full_set.is_sorted_by_key(|f| f.0));
        debug_assert!(self.out.partial_set.is_sorted_by_key(|e| e.vpl));
        self.out.info.n_samples = self.cell.pts.len() as u32;
        self.out
    }

    /// Classifies group `i` of level `level` (level 0: a cluster): whole,
    /// where it is culled, blocked or unobstructed, else its halves, and a
    /// cluster's VPLs one by one.
    fn classify_group(&mut self, level: usize, i: usize) {
        let cl = self.inputs.groups[level][i];
        if !self.brute_force && self.skip_cluster(&cl) {
            return;
        }
        let vpls = self.inputs.vpls;
        let members = &vpls[cl.start as usize..cl.end as usize];
        if !self.brute_force && self.unobstructed(&cl, members) {
            self.out.cluster_clears += 1;
            for (j, v) in (cl.start..cl.end).zip(members) {
                self.file_unobstructed(j, v);
            }
            return;
        }
        if level > 0 {
            let below = self.inputs.groups[level - 1].len();
            for k in 2 * i..(2 * i + 2).min(below) {
                self.classify_group(level - 1, k);
            }
            return;
        }
        for (j, v) in (cl.start..cl.end).zip(members) {
            self.classify_vpl(j, v);
        }
    }

    /// Can no triangle block any shadow ray from the cell to the cluster's
    /// VPLs? One capsule query around the segment from the SSP to the
    /// cluster's centre, as wide as both balls, collects every triangle that
    /// may (conservatively); each is then ruled out for every pair at once:
    /// both balls clearly on one side of its plane, or it lies behind or on
    /// every member VPL's plane (it cannot block a ray arriving at the VPL
    /// from the front), or behind or on every sample's tangent plane (it
    /// cannot block a ray leaving a sample to the front) — the per-ray
    /// tests of [`CellClassifier::shaft_occluder`], made for all rays.
    fn unobstructed(&mut self, cl: &Cluster, members: &[Vpl]) -> bool {
        // Where this cell's recent groups were all obstructed (a cell in a
        // room of many), try only every 16th: the query costs more than
        // it saves there.
        let misses = self.shaft.clear_misses;
        if misses >= 4 && !misses.is_multiple_of(16) {
            self.shaft.clear_misses += 1;
            return false;
        }
        let clear = self.query_unobstructed(cl, members);
        self.shaft.clear_misses = if clear { 0 } else { misses + 1 };
        clear
    }

    /// The query of [`CellClassifier::unobstructed`].
    fn query_unobstructed(&mut self, cl: &Cluster, members: &[Vpl]) -> bool {
        let cell = self.cell;
        let center = Vec3::from(cl.center);
        let ball = Ball {
            center: center.as_dvec3(),
            radius: f64::from(cl.radius),
        };
        let err = members
            .iter()
            .map(|v| Vec3::from(v.pos_err).max_element())
            .fold(0.0f32, f32::max);
        let margin = 4.0 * (cell.err + err) + (cell.radius + cl.radius) * 1e-4;
        let s = &mut self.shaft;
        self.out.cluster_shafts += 1;
        let ok = self.inputs.tracer.triangles_near_segment(
            cell.ssp,
            center,
            cell.radius + cl.radius + margin,
            SHAFT_LIMIT,
            &mut s.cands,
            &mut s.stack,
        );
        if !ok {
            return false;
        }
        let scale = cell
            .scale
            .max(f64::from(center.abs().max_element() + cl.radius));
        let tris = self.tris;
        s.cands.iter().all(|&t| {
            let tri = &tris[t as usize];
            Plane::of(t, tri).balls_one_side(&cell.ball, &ball, scale)
                || members
                    .iter()
                    .all(|v| behind_or_on(tri, Vec3::from(v.pos), Vec3::from(v.normal)))
                || cell
                    .pts
                    .iter()
                    .all(|x| behind_or_on(tri, x.point.p, x.normal))
        })
    }

    /// Files VPL `index` (`v`) of an unobstructed cluster: every facing
    /// sample sees it, as its rays would have found.
    fn file_unobstructed(&mut self, index: u32, v: &Vpl) {
        let vpl = Target::new(index, v, self.cell);
        self.find_facing(&vpl);
        let n = self.rays.len();
        if n == 0 {
            self.out.culled += 1;
            return;
        }
        self.out.rays += n as u64;
        self.blocked.clear();
        self.blocked.resize(n, false);
        self.tally(&vpl);
    }

    /// Is the whole cluster invisible: behind every sample's tangent plane
    /// (culled), or behind one recent occluder that blocks every segment
    /// from the cell to it?
    fn skip_cluster(&mut self, cl: &Cluster) -> bool {
        let n = u64::from(cl.end - cl.start);
        let center = Vec3::from(cl.center);
        if self
            .cell
            .pts
            .iter()
            .all(|x| x.normal.dot(center - x.point.p) + cl.radius <= 0.0)
            || self.faces_none(cl)
        {
            self.out.culled += n;
            self.out.cluster_culls += 1;
            return true;
        }
        let ball = Ball {
            center: center.as_dvec3(),
            radius: f64::from(cl.radius),
        };
        if self
            .cache
            .blocks_balls(&self.cell.ball, &ball, self.cell.scale)
            || self
                .cache
                .blocks_from_each(&self.cell.point_balls, &ball, self.cell.scale)
        {
            self.out.occluded += n;
            self.out.cluster_blocks += 1;
            return true;
        }
        false
    }

    /// Does no sample face any VPL of the cluster, by
    /// [`CellClassifier::find_facing`]'s test? Its bounds over the
    /// cluster's boxes: at each sample, the largest `cos_x = n_x . (v - x)`
    /// over the position box, or the largest `cos_v = n_v . (x - v)` over
    /// the position and normal boxes, plus a bound on the `f32` rounding
    /// of those products (`1e-6 sum |n_i| (|v_i| + |x_i|)`, four times
    /// `gamma_4`), is at most the sample's own facing error, the least of
    /// the test's thresholds. A ball behind every sample is the common
    /// case; this one also takes the VPLs on the cell's own plane (other
    /// rooms' floors, seen from a floor), and those that face away.
    fn faces_none(&self, cl: &Cluster) -> bool {
        let d = |a: [f32; 3]| Vec3::from(a).as_dvec3();
        let (lo, hi, n_lo, n_hi) = (d(cl.lo), d(cl.hi), d(cl.n_lo), d(cl.n_hi));
        let v_abs = lo.abs().max(hi.abs());
        let n_abs = n_lo.abs().max(n_hi.abs());
        self.cell.cols.iter().all(|x| {
            let (p, n) = (x.p.as_dvec3(), x.n.as_dvec3());
            let err = f64::from(x.err);
            let reach = v_abs + p.abs();
            let (a, b) = (lo - p, hi - p);
            let cos_x = (n * a).max(n * b).element_sum();
            if cos_x + 1e-6 * n.abs().dot(reach) <= err {
                return true;
            }
            let (a, b) = (p - hi, p - lo);
            let cos_v = (n_lo * a)
                .max(n_lo * b)
                .max(n_hi * a)
                .max(n_hi * b)
                .element_sum();
            cos_v + 1e-6 * n_abs.dot(reach) <= err
        })
    }

    /// Classifies VPL `index` (`v`) for the cell.
    fn classify_vpl(&mut self, index: u32, v: &Vpl) {
        let cell = self.cell;
        let vpl = Target::new(index, v, cell);
        // Facing first: most VPLs a cell's clusters did not cull face none
        // of its samples, and the facing test (vectorised) is far cheaper
        // than trying the cached occluders on them.
        self.find_facing(&vpl);
        let n = self.rays.len();
        if n == 0 {
            self.out.culled += 1;
            return;
        }
        if !self.brute_force && self.cache.blocks_balls(&cell.ball, &vpl.ball(), vpl.scale) {
            self.out.occluded += 1;
            self.out.vpl_blocks += 1;
            return;
        }
        self.out.rays += n as u64;
        self.rays.reset();
        self.blocked.clear();
        self.blocked.resize(n, false);
        // The pair's rays as a fan toward the VPL: most triangle tests are
        // decided without building the ray (the same verdicts).
        self.fan_rays.clear();
        let fan = if self.brute_force {
            self.fan_rays.resize(n, None);
            None
        } else {
            let fan = Fan::new(&cell.origins, vpl.pos, vpl.err, vpl.normal);
            let samples = &self.rays.samples;
            self.fan_rays
                .extend(samples.iter().map(|&i| fan.ray(i as usize)));
            self.pair += 1;
            Some(fan)
        };
        let mut unknown = n;
        if !self.brute_force && !self.cache.is_empty() {
            unknown -= self.try_recent_occluders(fan.as_ref(), &vpl);
        }
        if unknown > 0 {
            let shaft_ok = self.query_shaft(&vpl);
            // An empty shaft: every remaining ray is visible.
            if !(shaft_ok && self.shaft.planes.is_empty()) {
                self.resolve_rays(shaft_ok, fan.as_ref(), &vpl);
            }
        }
        self.tally(&vpl);
    }

    /// Which samples face the VPL and it them, each lying in front of the
    /// other's tangent plane by more than [`FACING_ERRORS`] times the two
    /// positions' error bounds ([`facing_error`]; [`Coupling`]'s cosines
    /// are those heights), sample by sample and without branches (so that
    /// it vectorises), then gathered into the pair's rays.
    fn find_facing(&mut self, vpl: &Target) {
        let (pv, nv) = (vpl.pos, vpl.normal);
        let ev = facing_error(vpl.err);
        self.facing.clear();
        self.facing.extend(self.cell.cols.iter().map(|x| {
            let c = Coupling::new(x.p, x.n, pv, nv);
            let least = x.err + ev;
            c.cos_x > least && c.cos_v > least
        }));
        self.rays.samples.clear();
        self.rays.samples.extend(
            self.facing
                .iter()
                .enumerate()
                .filter(|&(_, &f)| f)
                .map(|(i, _)| i as u32),
        );
    }

    /// The cell's recent occluders, tried on the first ray, and on
    /// all of them only if they block that one (a cheap bet that costs a
    /// visible pair at most a few triangle tests). Returns how many rays
    /// they blocked.
    fn try_recent_occluders(&mut self, fan: Option<&Fan>, vpl: &Target) -> usize {
        let pts = &self.cell.pts;
        let mut found = 0;
        for r in 0..self.rays.len() {
            let hit = match (self.fan_rays[r].as_ref(), fan) {
                // A fan ray's segment exists, so it is counted alike.
                (Some(fr), Some(fan)) => {
                    self.out.tri_tests += self.cache.len() as u64;
                    let seg = &mut || self.rays.segment(r, pts, vpl);
                    self.cache.blocks_fan(fr, fan, self.pair, self.tris, seg)
                }
                _ => {
                    let Some(sg) = self.rays.segment(r, pts, vpl) else {
                        continue;
                    };
                    self.out.tri_tests += self.cache.len() as u64;
                    self.cache.blocks(&sg, self.tris)
                }
            };
            if hit {
                self.blocked[r] = true;
                found += 1;
            } else if r == 0 {
                break;
            }
        }
        found
    }

    /// One shaft query for the pair's remaining rays, unless this
    /// cell's recent shafts were all crowded (retrying every 16th time).
    /// Returns whether the shaft holds every triangle that may block them
    /// (then in `self.shaft.planes`).
    fn query_shaft(&mut self, vpl: &Target) -> bool {
        let s = &mut self.shaft;
        let try_shaft = s.crowded < 4 || s.crowded.is_multiple_of(16);
        if self.inputs.brute_force || !try_shaft {
            s.crowded += 1;
            return false;
        }
        let cell = self.cell;
        let margin = 4.0 * (cell.err + vpl.err.max_element()) + cell.radius * 1e-4;
        let radius = cell.radius + margin;
        let ok = self.inputs.tracer.triangles_near_segment(
            cell.ssp,
            vpl.pos,
            radius,
            SHAFT_LIMIT,
            &mut s.cands,
            &mut s.stack,
        );
        if ok {
            // Triangles behind or on the VPL's plane cannot block a ray
            // that arrives at it from the front.
            let tris = self.tris;
            s.cands
                .retain(|&t| !behind_or_on(&tris[t as usize], vpl.pos, vpl.normal));
            s.planes.clear();
            s.planes
                .extend(s.cands.iter().map(|&t| Plane::of(t, &tris[t as usize])));
            s.fan_tris.clear();
            s.fan_tris.resize(s.planes.len(), Lazy::NotBuilt);
            self.out.shaft_queries += 1;
            s.crowded = 0;
        } else {
            self.out.shaft_overflows += 1;
            s.crowded += 1;
        }
        ok
    }

    /// Every ray not yet found blocked, against the shaft's
    /// triangles where `shaft_ok`, else through the BVH; a ray's occluder
    /// becomes the cell's most recent one.
    fn resolve_rays(&mut self, shaft_ok: bool, fan: Option<&Fan>, vpl: &Target) {
        for r in 0..self.rays.len() {
            if self.blocked[r] {
                continue;
            }
            let hit = if shaft_ok {
                self.shaft_occluder(r, fan, vpl)
            } else {
                self.traced_occluder(r, fan, vpl)
            };
            if let Some(t) = hit {
                self.blocked[r] = true;
                if !self.brute_force {
                    let cell = self.cell;
                    let patch = self.inputs.patches.of(t);
                    self.cache
                        .insert(t, &self.tris[t as usize], patch, &cell.ball, &cell.origins);
                }
            }
        }
    }

    /// The first of the shaft's triangles that blocks ray `r`.
    #[inline]
    fn shaft_occluder(&mut self, r: usize, fan: Option<&Fan>, vpl: &Target) -> Option<u32> {
        let pts = &self.cell.pts;
        let x = &pts[self.rays.samples[r] as usize];
        let x64 = x.point.p.as_dvec3();
        let fan_ray = self.fan_rays[r].as_ref();
        for (pl, ft) in self.shaft.planes.iter().zip(self.shaft.fan_tris.iter_mut()) {
            // A ray whose ends stay clearly on one side of the triangle's
            // plane cannot cross it (the margin covers the ends' offsets); a
            // triangle behind or on the sample's tangent plane cannot block
            // a ray that leaves the point to the front.
            let tri = &self.tris[pl.tri as usize];
            if pl.one_side(x64, vpl.pos64, vpl.scale) || behind_or_on(tri, x.point.p, x.normal) {
                continue;
            }
            let hit = match (fan_ray, fan) {
                (Some(fr), Some(fan)) => {
                    self.out.tri_tests += 1;
                    match ft.get_or_build(|| fan.triangle(tri)) {
                        Some(f) => f.blocks(fr),
                        None => None,
                    }
                    .unwrap_or_else(|| {
                        self.rays
                            .segment(r, pts, vpl)
                            .is_some_and(|sg| sg.blocked_by(tri))
                    })
                }
                _ => {
                    let Some(sg) = self.rays.segment(r, pts, vpl) else {
                        break;
                    };
                    self.out.tri_tests += 1;
                    sg.blocked_by(tri)
                }
            };
            if hit {
                return Some(pl.tri);
            }
        }
        None
    }

    /// Ray `r` without a shaft: the cell's recent occluders first (the
    /// occluder of this pair's previous ray likely blocks this one too; a
    /// hit marks the ray blocked and returns `None`), then the BVH's
    /// occluder.
    fn traced_occluder(&mut self, r: usize, fan: Option<&Fan>, vpl: &Target) -> Option<u32> {
        let pts = &self.cell.pts;
        if let (Some(fr), Some(fan)) = (self.fan_rays[r].as_ref(), fan) {
            // A fan ray's segment exists: counted alike.
            self.out.tri_tests += self.cache.len() as u64;
            let seg = &mut || self.rays.segment(r, pts, vpl);
            if self.cache.blocks_fan(fr, fan, self.pair, self.tris, seg) {
                self.blocked[r] = true;
                return None;
            }
        }
        let sg = self.rays.segment(r, pts, vpl)?;
        if !self.brute_force && self.fan_rays[r].is_none() {
            self.out.tri_tests += self.cache.len() as u64;
            if self.cache.blocks(&sg, self.tris) {
                self.blocked[r] = true;
                return None;
            }
        }
        self.out.traversals += 1;
        self.inputs.tracer.occluder(&sg)
    }

    /// Files the VPL by its rays' verdicts: fully visible (with its expected
    /// contribution, the mean over all the cell's samples of the clamped
    /// `luminance(flux) * G`), partly visible (with the visible fraction),
    /// or invisible.
    fn tally(&mut self, vpl: &Target) {
        let pts = &self.cell.pts;
        let dmin2 = self.inputs.dmin2;
        let facing = self.rays.len() as u32;
        let mut visible = 0u32;
        let mut e = 0.0f32;
        let lum = luminance(vpl.flux);
        for (r, &i) in self.rays.samples.iter().enumerate() {
            if self.blocked[r] {
                continue;
            }
            let x = &pts[i as usize];
            visible += 1;
            let c = Coupling::new(x.point.p, x.normal, vpl.pos, vpl.normal);
            e += lum * c.cos_x * c.cos_v / c.clamped_den(dmin2);
        }
        if visible == 0 {
            self.out.occluded += 1;
        } else if visible == facing {
            self.out.full += 1;
            let e = e / self.cell.n_points;
            let e = if e.is_finite() { e } else { 0.0 };
            self.out.full_set.push((vpl.index, e));
        } else {
            self.out.partial += 1;
            self.out.partial_set.push(Partial {
                vpl: vpl.index,
                visible: visible as f32 / facing as f32,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lightsets::order::{clusters, spatial_order};
    use crate::lightsets::testing::{direction, rng, uniform};
    use lls_core::bvh::build_bvh;
    use lls_core::ray::SurfacePoint;
    use lls_core::records::Ssp;

    /// A floor (z = 0, seen from above) under a roof over its half x < 0
    /// (z = 2, one triangle).
    fn scene() -> Vec<Triangle> {
        vec![
            Triangle {
                v: [[-5.0, -5.0, 0.0], [5.0, -5.0, 0.0], [5.0, 5.0, 0.0]],
            },
            Triangle {
                v: [[-5.0, -5.0, 0.0], [5.0, 5.0, 0.0], [-5.0, 5.0, 0.0]],
            },
            Triangle {
                v: [[0.0, -20.0, 2.0], [0.0, 20.0, 2.0], [-20.0, 0.0, 2.0]],
            },
        ]
    }

    fn floor_point(x: f32, y: f32) -> SidePoint {
        SidePoint {
            point: SurfacePoint {
                p: Vec3::new(x, y, 0.0),
                p_err: Vec3::splat(1e-6),
                ng: Vec3::Z,
                triangle: 0,
            },
            normal: Vec3::Z,
        }
    }

    /// A floor point whose side normal leans toward +x (as if on a bump),
    /// so that it faces away from a VPL high above the roof's edge.
    fn leaning_point(x: f32, y: f32) -> SidePoint {
        SidePoint {
            normal: Vec3::new(0.95, 0.0, 0.3).normalize(),
            ..floor_point(x, y)
        }
    }

    /// One cell on the floor: its SSP at (0.25, 0) and samples across the
    /// roof's edge, the last one leaning.
    fn cell_set() -> CellSet {
        let mut samples: Vec<SidePoint> = [(-1.0, 0.0), (-0.5, 0.3), (0.5, -0.2)]
            .map(|(x, y)| floor_point(x, y))
            .to_vec();
        samples.push(leaning_point(1.0, 0.1));
        let ssps = vec![Ssp {
            pos: [0.25, 0.0, 0.0],
            normal: [0.0, 0.0, 1.0],
            triangle: 0,
            cell: 0,
        }];
        CellSet {
            kd_nodes: lls_core::cells::build_kdtree(&ssps),
            ssps,
            ssp_points: vec![floor_point(0.25, 0.0)],
            rule: lls_core::cells::CellRule {
                normal_cos: 0.8,
                plane_slope: 0.5,
                max_dist: 4.0,
            },
            offsets: vec![0, samples.len() as u32],
            samples,
            unassigned: 0,
            coverage_cells: 0,
            lines: 0,
        }
    }

    fn vpl(pos: Vec3, normal: Vec3, flux: f32) -> Vpl {
        Vpl {
            pos: pos.to_array(),
            pos_err: [1e-6; 3],
            normal: normal.to_array(),
            flux: [flux; 3],
            ..Vpl::default()
        }
    }

    /// The cell classified with and without acceleration.
    fn classify_both(tris: &[Triangle], vpls: &[Vpl], cells: &CellSet) -> [CellResult; 2] {
        let bvh = build_bvh(tris);
        let tracer = Tracer::new(&bvh.nodes, &bvh.packs, tris).unwrap();
        let groups = crate::lightsets::order::cluster_levels(&clusters(vpls));
        let patches = Patches::build(tris);
        [false, true].map(|brute_force| {
            let inputs = Inputs {
                tracer: &tracer,
                brute_force,
                vpls,
                groups: &groups,
                cells,
                patches: &patches,
                dmin2: 0.01,
                min_samples: 4,
            };
            classify_cell(&inputs, 0)
        })
    }

    #[test]
    fn pairs_coplanar_within_their_errors_are_not_shadow_tested() {
        // The floor cell (points with error bounds of 1e-6) and VPLs on the
        // floor's plane facing down, from under it: "in front" of the
        // points by less than the errors, or by far more.
        let tris = scene();
        let cells = cell_set();
        let given = [
            vpl(Vec3::new(3.0, 0.0, 1e-6), -Vec3::Z, 1.0), // within the errors
            vpl(Vec3::new(3.0, 1.0, -1e-6), Vec3::Z, 2.0), // within them, the other side
            vpl(Vec3::new(3.0, 0.0, 0.05), -Vec3::Z, 3.0), // clearly above
        ];
        let order = spatial_order(&given);
        let vpls: Vec<Vpl> = order.iter().map(|&i| given[i as usize]).collect();
        let index = |flux: f32| vpls.iter().position(|v| v.flux[0] == flux).unwrap() as u32;
        for r in classify_both(&tris, &vpls, &cells) {
            let seen: Vec<u32> = r.full_set.iter().map(|f| f.0).collect();
            assert_eq!(seen, vec![index(3.0)], "{:?}", r.full_set);
            assert!(r.partial_set.is_empty());
            assert_eq!(r.culled, 2);
        }
    }

    #[test]
    fn clusters_on_the_cells_plane_or_facing_away_are_culled_whole() {
        // VPLs on the floor's own plane facing up (other rooms' floors, seen
        // from a floor), and VPLs over the floor facing up, away from it:
        // no sample faces any of them, and the clusters' boxes show it
        // without a VPL's own facing test.
        let mut r = rng(21);
        let tris = scene();
        let cells = cell_set();
        let given: Vec<Vpl> = (0..128)
            .map(|i| {
                let z = if i % 2 == 0 {
                    0.0
                } else {
                    uniform(&mut r, 0.5, 1.5)
                };
                let p = Vec3::new(uniform(&mut r, -4.0, 4.0), uniform(&mut r, -4.0, 4.0), z);
                vpl(p, Vec3::Z, 1.0)
            })
            .collect();
        let order = spatial_order(&given);
        let vpls: Vec<Vpl> = order.iter().map(|&i| given[i as usize]).collect();
        let [fast, brute] = classify_both(&tris, &vpls, &cells);
        assert_eq!((fast.culled, brute.culled), (128, 128));
        assert!(fast.full_set.is_empty() && fast.partial_set.is_empty());
        assert_eq!(fast.rays, 0);
        // Whole clusters (eight of sixteen, or groups of them), not VPLs.
        assert!(
            fast.cluster_culls >= 1 && fast.cluster_culls <= 8,
            "{}",
            fast.cluster_culls
        );
    }

    #[test]
    fn a_cell_files_each_vpl_by_its_rays() {
        let tris = scene();
        let cells = cell_set();
        // Flux tells the VPLs apart after sorting.
        let given = [
            // Rays from x < 0 hit the roof; the leaning point faces away.
            vpl(Vec3::new(0.0, 0.0, 3.0), -Vec3::Z, 1.0),
            vpl(Vec3::new(4.0, 0.0, 0.5), -Vec3::X, 2.0), // under the roof's height: all see it
            vpl(Vec3::new(0.0, 0.0, 3.0), Vec3::Z, 3.0),  // faces away
            vpl(Vec3::new(-3.0, 0.0, 3.0), -Vec3::Z, 4.0), // behind the roof from everywhere
            vpl(Vec3::new(0.0, 0.0, -1.0), Vec3::Z, 5.0), // under the floor
        ];
        let order = spatial_order(&given);
        let vpls: Vec<Vpl> = order.iter().map(|&i| given[i as usize]).collect();
        let index = |flux: f32| vpls.iter().position(|v| v.flux[0] == flux).unwrap() as u32;
        for r in classify_both(&tris, &vpls, &cells) {
            assert_eq!(r.info.n_samples, 5);
            assert_eq!(r.info.radius, 1.25);
            // Fully visible, with the mean clamped contribution over the
            // five samples.
            let pts: Vec<SidePoint> = [cells.ssp_points[0]]
                .into_iter()
                .chain(cells.samples.iter().copied())
                .collect();
            let pv = Vec3::new(4.0, 0.0, 0.5);
            let e: f32 = pts
                .iter()
                .map(|x| {
                    let w = pv - x.point.p;
                    let g =
                        x.normal.dot(w) * w.x / (w.length_squared() * w.length_squared().max(0.01));
                    2.0 * g / 5.0
                })
                .sum();
            assert_eq!(r.full_set.len(), 1);
            assert_eq!(r.full_set[0].0, index(2.0));
            assert!(
                (r.full_set[0].1 - e).abs() <= 1e-6 * e,
                "{:?} vs {e}",
                r.full_set
            );
            // Seen from the SSP and the sample at x = 0.5, of the four
            // samples that face it.
            assert_eq!(
                r.partial_set,
                [Partial {
                    vpl: index(1.0),
                    visible: 2.0 / 4.0
                }]
            );
            // Rays from the facing points only (the one behind the roof may
            // be blocked ball to ball, without rays).
            assert_eq!(r.rays, 4 + 5 + 4 - 4 * r.vpl_blocks);
            assert_eq!((r.full, r.partial, r.occluded, r.culled), (1, 1, 1, 2));
        }
    }

    #[test]
    fn acceleration_changes_no_verdict_of_a_cell() {
        // Many VPLs: anywhere, under the floor (whole clusters culled), high
        // over the roof (blocked whole by a cached occluder) and over its
        // edge (partly visible), so that every shortcut is taken.
        let mut r = rng(20);
        let tris = scene();
        let cells = cell_set();
        let mut at = |x: (f32, f32), y: (f32, f32), z: (f32, f32)| {
            let p = Vec3::new(
                uniform(&mut r, x.0, x.1),
                uniform(&mut r, y.0, y.1),
                uniform(&mut r, z.0, z.1),
            );
            (p, direction(&mut r), uniform(&mut r, 0.5, 1.0))
        };
        let given: Vec<Vpl> = (0..800)
            .map(|i| {
                let (p, n, flux) = match i % 4 {
                    0 => at((-4.0, 4.0), (-4.0, 4.0), (-1.0, 4.0)),
                    1 => at((-4.0, 4.0), (-4.0, 4.0), (-3.0, -1.0)),
                    2 => at((-4.5, -3.0), (-1.0, 1.0), (3.5, 4.0)),
                    _ => at((-1.5, 1.5), (-1.0, 1.0), (2.5, 4.0)),
                };
                let n = if i % 4 >= 2 { -Vec3::Z } else { n };
                vpl(p, n, flux)
            })
            .collect();
        let order = spatial_order(&given);
        let vpls: Vec<Vpl> = order.iter().map(|&i| given[i as usize]).collect();
        let [fast, brute] = classify_both(&tris, &vpls, &cells);
        assert_eq!(fast.full_set, brute.full_set);
        assert_eq!(fast.partial_set, brute.partial_set);
        assert_eq!((fast.full, fast.partial), (brute.full, brute.partial));
        assert_eq!(fast.occluded + fast.culled, brute.occluded + brute.culled);
        assert_eq!(fast.full + fast.partial + fast.occluded + fast.culled, 800);
        assert!(
            fast.full > 50 && fast.partial > 50 && fast.occluded > 100,
            "{:?}",
            { (fast.full, fast.partial, fast.occluded, fast.culled) }
        );
        // The shortcuts were taken, and not by brute force.
        let shortcuts = (fast.cluster_culls, fast.cluster_blocks, fast.vpl_blocks);
        assert!(
            shortcuts.0 > 0 && shortcuts.1 + shortcuts.2 > 0,
            "{shortcuts:?}"
        );
        assert!(fast.shaft_queries > 0 && fast.traversals < brute.traversals);
        assert_eq!(
            brute.shaft_queries + brute.cluster_culls + brute.vpl_blocks,
            0
        );
        assert_eq!(brute.traversals, brute.rays);
    }
}
