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

use crate::cells::{CellSet, SidePoint};
use crate::shaft::ShaftQuery;
use crate::{BakeParams, Progress};
use glam::{DVec3, Vec3};
use lls_core::bvh::Tracer;
use lls_core::cells::{CellRule, KdTree};
use lls_core::ray::{Fan, FanBase, FanOrigins, FanRay, FanTriangle, Segment};
use lls_core::records::{CellEntry, CellInfo, Triangle, Vpl};
use lls_core::scene::luminance;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// The geometry-term clamp of the importance weights, relative to the scene
/// radius.
pub const IMPORTANCE_CLAMP: f32 = 1e-2;

/// Share of the uniform component in each cell's importance distribution.
pub const UNIFORM_SHARE: f32 = 0.01;

/// The classified light sets and their figures.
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

#[derive(Default)]
struct CellResult {
    info: CellInfo,
    /// Fully visible VPLs with their expected contributions, by VPL index.
    full_set: Vec<(u32, f32)>,
    /// Partly visible VPLs with their visible fractions, by VPL index.
    partial_set: Vec<CellEntry>,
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

/// Classifies every VPL for every cell.
pub fn classify(
    tracer: &Tracer,
    shaft: Option<&ShaftQuery>,
    vpls: &[Vpl],
    cells: &CellSet,
    scene_radius: f32,
    params: &BakeParams,
    progress: &dyn Progress,
) -> LightSets {
    let n = cells.ssps.len();
    progress.phase("light sets", n as u64);
    let dmin = IMPORTANCE_CLAMP * scene_radius;
    let dmin2 = dmin * dmin;
    let order = spatial_order(vpls);
    let clusters = clusters(vpls, &order);
    // The VPLs in that order, so that each cell reads them front to back.
    let sorted: Vec<Vpl> = order.iter().map(|&j| vpls[j as usize]).collect();
    let results: Vec<CellResult> = (0..n)
        .into_par_iter()
        .map(|c| {
            let r = classify_cell(
                tracer, shaft, &sorted, &order, &clusters, cells, c, dmin2, params,
            );
            progress.tick(1);
            r
        })
        .collect();
    progress.done();

    let widened = if params.dilate {
        dilate(&results, cells, vpls)
    } else {
        Vec::new()
    };
    let total: usize = results
        .iter()
        .map(|r| r.full_set.len() + r.partial_set.len())
        .sum();
    let mut entries = Vec::with_capacity(total);
    let mut infos = Vec::with_capacity(n);
    let mut sets = LightSets {
        cells: Vec::new(),
        entries: Vec::new(),
        shadow_rays: 0,
        traversals: 0,
        shaft_queries: 0,
        shaft_overflows: 0,
        tri_tests: 0,
        cluster_culls: 0,
        cluster_blocks: 0,
        vpl_blocks: 0,
        pairs_full: 0,
        pairs_partial: 0,
        pairs_occluded: 0,
        pairs_culled: 0,
        pairs_demoted: 0,
        pairs_added: 0,
        cells_without_set: 0,
    };
    for (c, r) in results.into_iter().enumerate() {
        let mut info = r.info;
        info.first = entries.len() as u32;
        if info.n_samples == 0 {
            sets.cells_without_set += 1;
        }
        let cell = match widened.get(c) {
            Some((full, partial, demoted, added)) => {
                sets.pairs_demoted += demoted;
                sets.pairs_added += added;
                cell_entries(full, partial, &mut info)
            }
            None => cell_entries(&r.full_set, &r.partial_set, &mut info),
        };
        entries.extend_from_slice(&cell);
        infos.push(info);
        sets.shadow_rays += r.rays;
        sets.traversals += r.traversals;
        sets.shaft_queries += r.shaft_queries;
        sets.shaft_overflows += r.shaft_overflows;
        sets.tri_tests += r.tri_tests;
        sets.cluster_culls += r.cluster_culls;
        sets.cluster_blocks += r.cluster_blocks;
        sets.vpl_blocks += r.vpl_blocks;
        sets.pairs_full += r.full;
        sets.pairs_partial += r.partial;
        sets.pairs_occluded += r.occluded;
        sets.pairs_culled += r.culled;
    }
    sets.cells = infos;
    sets.entries = entries;
    sets
}

/// Most triangles a shaft may collect before the cell's rays go through the
/// BVH one by one instead.
const SHAFT_LIMIT: usize = 48;

/// Are all three vertices of `tri` behind or on the plane through `p` with
/// normal `n`? (Computed in f64: the products of f32 inputs are exact.)
#[inline]
fn behind_or_on(tri: &Triangle, p: Vec3, n: Vec3) -> bool {
    tri.v.iter().all(|v| {
        let d = (f64::from(v[0]) - f64::from(p.x)) * f64::from(n.x)
            + (f64::from(v[1]) - f64::from(p.y)) * f64::from(n.y)
            + (f64::from(v[2]) - f64::from(p.z)) * f64::from(n.z);
        d <= 0.0
    })
}

/// A candidate occluder's plane, for a cheap conservative side test.
struct Plane {
    tri: u32,
    n: DVec3,
    c: f64,
    /// 1e-5 times the normal's length.
    margin: f64,
    /// Largest coordinate magnitude of the triangle.
    scale: f64,
}

impl Plane {
    fn of(tri: u32, t: &Triangle) -> Plane {
        let v =
            t.v.map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
        let n = (v[1] - v[0]).cross(v[2] - v[0]);
        let scale = v[0].abs().max(v[1].abs()).max(v[2].abs()).max_element();
        Plane {
            tri,
            n,
            c: n.dot(v[0]),
            margin: 1e-5 * n.length(),
            scale,
        }
    }

    /// Are `a` and `b` both clearly on the same side of the plane? "Clearly"
    /// is 1e-5 of the coordinates' magnitude (`scale` bounds those of `a`
    /// and `b`): far above the offsets that turn the points into a ray's
    /// ends (a few ulps) and the rounding of these products.
    #[inline]
    fn one_side(&self, a: DVec3, b: DVec3, scale: f64) -> bool {
        let m = self.margin * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let sa = self.n.dot(a) - self.c;
        let sb = self.n.dot(b) - self.c;
        (sa > m && sb > m) || (sa < -m && sb < -m)
    }
}

/// The last few triangles that blocked a ray of one cell, most recent
/// first. Which triangles it holds changes only how fast a verdict is found,
/// never the verdict: a triangle that crosses a ray blocks it.
#[derive(Default)]
struct OccluderCache {
    /// The occluders, in no particular order (they stay in place).
    slots: Vec<Blocker>,
    /// Indices into `slots`, most recent first.
    order: Vec<u8>,
}

/// Size of the per-cell occluder cache.
const OCCLUDER_CACHE: usize = 8;

/// Occluders tried ray by ray (the first few of the cache).
const RAY_CACHE: usize = 4;

/// A ball: every point within `r` of `c`.
#[derive(Clone, Copy, Debug)]
struct Ball {
    c: DVec3,
    r: f64,
}

/// A cached occluder with its plane and edges, for the ball-to-ball test.
#[derive(Clone, Copy, Debug)]
struct Blocker {
    tri: u32,
    /// Unit normal and offset of the plane, and the signed distance of the
    /// cell's ball's centre.
    m: DVec3,
    c: f64,
    fa: f64,
    /// Inward unit normals of the edges, in the plane, and their offsets.
    g: [DVec3; 3],
    h: [f64; 3],
    /// Largest coordinate magnitude of the vertices.
    scale: f64,
    ok: bool,
    /// The triangle prepared for the cell's fans, and for the rays of pair
    /// `fan_pair` (0: none yet).
    base: FanBase,
    fan: Option<FanTriangle>,
    fan_pair: u64,
}

impl Blocker {
    /// The occluder `tri` (triangle `t`) of the cell whose shadow rays
    /// start in `ball_a`, from `origins`.
    fn new(tri: u32, t: &Triangle, ball_a: &Ball, origins: &FanOrigins) -> Blocker {
        let v =
            t.v.map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
        let n = (v[1] - v[0]).cross(v[2] - v[0]);
        let len = n.length();
        let m = n / len;
        let mut g = [DVec3::ZERO; 3];
        let mut h = [0.0; 3];
        let mut ok = len > 0.0 && len.is_finite();
        for i in 0..3 {
            let e = v[(i + 1) % 3] - v[i];
            let gi = m.cross(e);
            let gl = gi.length();
            ok &= gl > 0.0;
            g[i] = gi / gl;
            h[i] = g[i].dot(v[i]);
        }
        let c = m.dot(v[0]);
        Blocker {
            tri,
            m,
            c,
            fa: m.dot(ball_a.c) - c,
            g,
            h,
            scale: v[0].abs().max(v[1].abs()).max(v[2].abs()).max_element(),
            ok,
            base: origins.triangle(t),
            fan: None,
            fan_pair: 0,
        }
    }

    /// Does the triangle cross every segment from a point of `a` to a point
    /// of `b`? Conservative: the two balls lie strictly on opposite sides of
    /// the plane, and the region where such segments can cross it lies
    /// inside the triangle: a segment from `a.c + u` to `b.c + w` crossing at
    /// ratio `l` does so within `(1-l)|u| + l|w|` of the centre line's point
    /// at `l`, and `l` is bounded by the balls' distances to the plane.
    /// Every margin is 1e-5 of the coordinates' magnitude (far above the
    /// rounding of the ray tests). `a` must be the cell's ball the occluder
    /// was made for.
    #[inline]
    fn blocks_balls(&self, a: &Ball, b: &Ball, scale: f64) -> bool {
        if !self.ok {
            return false;
        }
        let eps = 1e-5 * self.scale.max(scale).max(f64::MIN_POSITIVE);
        let fa = self.fa;
        let fb = self.m.dot(b.c) - self.c;
        // Orient so that `a` is on the positive side.
        let (fa, fb) = if fa > 0.0 { (fa, -fb) } else { (-fa, fb) };
        // Now both fa and fb must be positive: a above, b below.
        let (ra, rb) = (a.r + eps, b.r + eps);
        if !(fa > ra && fb > rb) {
            return false;
        }
        self.covers(a, b, fa, fb, ra, rb, eps)
    }

    /// The rest of [`Blocker::blocks_balls`], for balls on opposite sides
    /// (most occluders fail before, cheaply, so this is kept out of line).
    #[inline(never)]
    #[allow(
        clippy::too_many_arguments,
        reason = "the values blocks_balls already computed"
    )]
    fn covers(&self, a: &Ball, b: &Ball, fa: f64, fb: f64, ra: f64, rb: f64, eps: f64) -> bool {
        // Crossing ratio along a -> b for x in a, y in b: fx / (fx + fy).
        let lmin = (fa - ra) / ((fa - ra) + (fb + rb));
        let lmax = (fa + ra) / ((fa + ra) + (fb - rb));
        for l in [lmin, lmax] {
            // Segments with crossing ratio l cross within (1-l) r_a + l r_b
            // of the centre line's point at l; the region is the hull of
            // the two extreme discs, and the triangle is convex.
            let r = (1.0 - l) * a.r + l * b.r + eps;
            let q = a.c + (b.c - a.c) * l;
            let q = q - self.m * (self.m.dot(q) - self.c);
            for i in 0..3 {
                if !(self.g[i].dot(q) - self.h[i] >= r) {
                    return false;
                }
            }
        }
        true
    }
}

impl OccluderCache {
    fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    fn len(&self) -> usize {
        self.order.len().min(RAY_CACHE)
    }

    /// The `i`-th most recent occluder.
    #[inline]
    fn item(&mut self, i: usize) -> &mut Blocker {
        &mut self.slots[usize::from(self.order[i])]
    }

    /// Makes the `i`-th most recent occluder the most recent.
    #[inline]
    fn bump(&mut self, i: usize) {
        // `rotate_right` on a few bytes, without its call and memmove.
        let x = self.order[i];
        for j in (0..i).rev() {
            self.order[j + 1] = self.order[j];
        }
        self.order[0] = x;
    }

    /// Does one of the first [`RAY_CACHE`] occluders block `seg`?
    fn blocks(&mut self, seg: &Segment, tris: &[Triangle]) -> bool {
        for i in 0..self.len() {
            let t = self.item(i).tri;
            if tris.get(t as usize).is_some_and(|tri| seg.blocked_by(tri)) {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// [`OccluderCache::blocks`] for a ray of the fan of pair `pair` (a
    /// number no other pair of the cell uses): the same verdicts, in the
    /// same order, with the same reordering, decided by the fan's test
    /// where it is certain and by the exact test on `seg()` elsewhere.
    fn blocks_fan(
        &mut self,
        ray: &FanRay,
        fan: &Fan,
        pair: u64,
        tris: &[Triangle],
        seg: &mut dyn FnMut() -> Option<Segment>,
    ) -> bool {
        for i in 0..self.len() {
            let b = self.item(i);
            let Some(tri) = tris.get(b.tri as usize) else {
                continue;
            };
            if b.fan_pair != pair {
                b.fan = fan.prepare(&b.base);
                b.fan_pair = pair;
            }
            let hit = match b.fan.as_ref().and_then(|f| f.blocks(ray)) {
                Some(hit) => hit,
                None => seg().is_some_and(|sg| sg.blocked_by(tri)),
            };
            if hit {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// Does one occluder block every segment from `a` to `b`?
    fn blocks_balls(&mut self, a: &Ball, b: &Ball, scale: f64) -> bool {
        for i in 0..self.order.len() {
            if self.item(i).blocks_balls(a, b, scale) {
                self.bump(i);
                return true;
            }
        }
        false
    }

    /// Makes `t` (triangle `tri`) the most recent occluder of the cell
    /// whose rays start in `ball_a`, from `origins`.
    fn insert(&mut self, t: u32, tri: &Triangle, ball_a: &Ball, origins: &FanOrigins) {
        if let Some(i) =
            (0..self.order.len()).position(|i| self.slots[usize::from(self.order[i])].tri == t)
        {
            self.bump(i);
            return;
        }
        let b = Blocker::new(t, tri, ball_a, origins);
        // When full, the least recent one makes room.
        let slot = match self.order.pop_if(|_| self.slots.len() == OCCLUDER_CACHE) {
            Some(slot) => {
                self.slots[usize::from(slot)] = b;
                slot
            }
            None => {
                self.slots.push(b);
                (self.slots.len() - 1) as u8
            }
        };
        self.order.insert(0, slot);
    }
}

/// A run of VPLs consecutive in [`spatial_order`], with a ball around them.
#[derive(Clone, Copy, Debug)]
pub struct Cluster {
    /// Range in the spatial order.
    pub start: u32,
    /// End of the range (excluded).
    pub end: u32,
    /// Centre of the ball holding the VPLs and their error bounds.
    pub center: [f32; 3],
    /// Radius of that ball.
    pub radius: f32,
}

/// VPLs per cluster.
const CLUSTER: usize = 16;

/// Groups the spatially ordered VPLs into clusters of [`CLUSTER`].
pub fn clusters(vpls: &[Vpl], order: &[u32]) -> Vec<Cluster> {
    order
        .chunks(CLUSTER)
        .enumerate()
        .map(|(i, ch)| {
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            for &j in ch {
                lo = lo.min(Vec3::from(vpls[j as usize].pos));
                hi = hi.max(Vec3::from(vpls[j as usize].pos));
            }
            let c = (lo + hi) * 0.5;
            let r = ch
                .iter()
                .map(|&j| {
                    let v = &vpls[j as usize];
                    (Vec3::from(v.pos) - c).length() + 8.0 * Vec3::from(v.pos_err).max_element()
                })
                .fold(0.0f32, f32::max);
            // Round the radius up a little: the f32 sums above are inexact.
            let r = r * (1.0 + 1e-5) + c.abs().max_element() * 1e-6;
            let start = (i * CLUSTER) as u32;
            Cluster {
                start,
                end: start + ch.len() as u32,
                center: c.to_array(),
                radius: r,
            }
        })
        .collect()
}

/// An order of the VPLs in which consecutive ones are close in space (a
/// Morton curve over the scene's box), so that a cell's recent occluders
/// likely block the next VPL too.
pub fn spatial_order(vpls: &[Vpl]) -> Vec<u32> {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for v in vpls {
        lo = lo.min(Vec3::from(v.pos));
        hi = hi.max(Vec3::from(v.pos));
    }
    let ext = (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
    let spread = |x: u32| {
        let mut x = u64::from(x) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f_0000_0000_ffff;
        x = (x | (x << 16)) & 0x1f_0000_ff00_00ff;
        x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
        x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
        x = (x | (x << 2)) & 0x1249_2492_4924_9249;
        x
    };
    let mut keyed: Vec<(u64, u32)> = vpls
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let q = ((Vec3::from(v.pos) - lo) / ext * 2_097_151.0)
                .clamp(Vec3::ZERO, Vec3::splat(2_097_151.0));
            let key = spread(q.x as u32) | (spread(q.y as u32) << 1) | (spread(q.z as u32) << 2);
            (key, i as u32)
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Classifies the VPLs for cell `c`; `sorted[k]` is VPL `order[k]`.
#[allow(
    clippy::too_many_arguments,
    reason = "one cell's whole context, passed once per cell"
)]
#[allow(
    clippy::needless_range_loop,
    reason = "a ray's index addresses three parallel arrays and its lazy segment"
)]
fn classify_cell(
    tracer: &Tracer,
    shaft: Option<&ShaftQuery>,
    sorted: &[Vpl],
    order: &[u32],
    clusters: &[Cluster],
    cells: &CellSet,
    c: usize,
    dmin2: f32,
    params: &BakeParams,
) -> CellResult {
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
    let mut out = CellResult {
        info: CellInfo {
            radius,
            ..CellInfo::default()
        },
        ..CellResult::default()
    };
    if (pts.len() as u32) < params.min_cell_samples.max(1) {
        return out;
    }
    let k = pts.len() as f32;
    let mut full: Vec<(u32, f32)> = Vec::new();
    let mut partial: Vec<CellEntry> = Vec::new();
    let mut facing_idx: Vec<u32> = Vec::with_capacity(pts.len());
    // The samples' positions and side normals, for the facing test.
    let cols: Vec<(f32, f32, f32, f32, f32, f32)> = pts
        .iter()
        .map(|x| {
            let (p, n) = (x.point.p, x.normal);
            (p.x, p.y, p.z, n.x, n.y, n.z)
        })
        .collect();
    let mut facing: Vec<bool> = Vec::with_capacity(pts.len());
    let mut segs: Vec<Option<Option<Segment>>> = Vec::with_capacity(pts.len());
    let mut blocked: Vec<bool> = Vec::with_capacity(pts.len());
    let mut cands: Vec<u32> = Vec::new();
    let mut shaft_stack: Vec<u32> = Vec::new();
    let mut planes: Vec<Plane> = Vec::new();
    let mut cache = OccluderCache::default();
    let tris = tracer.triangles();
    let accelerate = shaft.is_some();
    // Consecutive crowded shaft queries of this cell.
    let mut crowded = 0u32;
    // Capsule radius: the cell's extent plus what the ray offsets may add.
    let err_c = pts
        .iter()
        .map(|x| x.point.p_err.max_element())
        .fold(0.0f32, f32::max);
    let cell_scale = pts
        .iter()
        .map(|x| f64::from(x.point.p.abs().max_element()))
        .fold(0.0f64, f64::max);
    // The ball that holds every shadow ray's first end: the samples and
    // their ray offsets.
    let ball_a = Ball {
        c: ssp.as_dvec3(),
        r: f64::from(radius) + 4.0 * f64::from(err_c) * 3f64.sqrt(),
    };
    // The sample points as the origins of the fans of shadow rays toward
    // each VPL.
    let origins = FanOrigins::new(pts.iter().map(|x| &x.point));
    let mut fan_rays: Vec<Option<FanRay>> = Vec::with_capacity(pts.len());
    let mut fan_tris: Vec<Option<Option<FanTriangle>>> = Vec::new();
    // Numbers the (cell, VPL) pairs whose fans the occluder cache prepared.
    let mut pair = 0u64;
    for cl in clusters {
        let members = &order[cl.start as usize..cl.end as usize];
        if accelerate {
            // A cluster behind every sample's tangent plane: all culled.
            let cc = Vec3::from(cl.center);
            if pts
                .iter()
                .all(|x| x.normal.dot(cc - x.point.p) + cl.radius <= 0.0)
            {
                out.culled += members.len() as u64;
                out.cluster_culls += 1;
                continue;
            }
            // One recent occluder that blocks every segment from the cell
            // to the cluster: all invisible.
            let ball_b = Ball {
                c: cc.as_dvec3(),
                r: f64::from(cl.radius),
            };
            if cache.blocks_balls(&ball_a, &ball_b, cell_scale) {
                out.occluded += members.len() as u64;
                out.cluster_blocks += 1;
                continue;
            }
        }
        let in_order = &sorted[cl.start as usize..cl.end as usize];
        for (&j, v) in members.iter().zip(in_order) {
            let pv = Vec3::from(v.pos);
            let pair_scale = cell_scale.max(f64::from(pv.abs().max_element()));
            let nv = Vec3::from(v.normal);
            let ev = Vec3::from(v.pos_err);
            if accelerate {
                let ball_v = Ball {
                    c: pv.as_dvec3(),
                    r: 4.0 * f64::from(ev.max_element()) * 3f64.sqrt(),
                };
                if cache.blocks_balls(&ball_a, &ball_v, pair_scale) {
                    out.occluded += 1;
                    out.vpl_blocks += 1;
                    continue;
                }
            }
            // Which samples face the VPL and it them: the side test
            // `n . w > 0 && -nv . w > 0` with `w = pv - p`, column by column
            // and without branches (so that it vectorises), then gathered.
            facing.clear();
            facing.extend(cols.iter().map(|&(px, py, pz, nx, ny, nz)| {
                let w = Vec3::new(pv.x - px, pv.y - py, pv.z - pz);
                let a = nx * w.x + ny * w.y + nz * w.z;
                let b = nv.x * w.x + nv.y * w.y + nv.z * w.z;
                a > 0.0 && -b > 0.0
            }));
            facing_idx.clear();
            facing_idx.extend(
                facing
                    .iter()
                    .enumerate()
                    .filter(|&(_, &f)| f)
                    .map(|(i, _)| i as u32),
            );
            if facing_idx.is_empty() {
                out.culled += 1;
                continue;
            }
            let facing = facing_idx.len() as u32;
            out.rays += u64::from(facing);
            // Segments are made only when a ray is actually tested.
            segs.clear();
            segs.resize(facing_idx.len(), None);
            let seg = |segs: &mut Vec<Option<Option<Segment>>>, r: usize| -> Option<Segment> {
                *segs[r].get_or_insert_with(|| {
                    Segment::between(&pts[facing_idx[r] as usize].point, pv, ev, nv)
                })
            };
            blocked.clear();
            blocked.resize(facing_idx.len(), false);
            let mut unknown = facing_idx.len();
            // The pair's rays as a fan toward the VPL: most triangle tests
            // are decided without building the ray (the same verdicts).
            fan_rays.clear();
            let fan = if accelerate {
                let fan = Fan::new(&origins, pv, ev, nv);
                fan_rays.extend(facing_idx.iter().map(|&i| fan.ray(i as usize)));
                pair += 1;
                Some(fan)
            } else {
                fan_rays.resize(facing_idx.len(), None);
                None
            };

            // 1. Recent occluders of this cell: tried on the first ray, and on
            //    all of them only if they block that one (a cheap bet that
            //    costs a visible pair at most a few triangle tests).
            if accelerate && !cache.is_empty() {
                for r in 0..facing_idx.len() {
                    let hit = match (fan_rays[r].as_ref(), &fan) {
                        // A fan ray's segment exists, so it is counted alike.
                        (Some(fr), Some(fan)) => {
                            out.tri_tests += cache.len() as u64;
                            cache.blocks_fan(fr, fan, pair, tris, &mut || seg(&mut segs, r))
                        }
                        _ => {
                            let Some(sg) = seg(&mut segs, r) else {
                                continue;
                            };
                            out.tri_tests += cache.len() as u64;
                            cache.blocks(&sg, tris)
                        }
                    };
                    if hit {
                        blocked[r] = true;
                        unknown -= 1;
                    } else if r == 0 {
                        break;
                    }
                }
            }

            // 2. One shaft query for the rest, unless the shaft is crowded.
            if unknown > 0 {
                // Skip the shaft while this cell's recent shafts were all
                // crowded (retrying every 16th time).
                let try_shaft = crowded < 4 || crowded.is_multiple_of(16);
                let shaft_ok = match shaft.filter(|_| try_shaft) {
                    Some(q) => {
                        let margin = 4.0 * (err_c + ev.max_element()) + radius * 1e-4;
                        let ok = q.collect_with(
                            ssp,
                            pv,
                            radius + margin,
                            SHAFT_LIMIT,
                            &mut cands,
                            &mut shaft_stack,
                        );
                        if ok {
                            // Triangles behind or on the VPL's plane cannot block
                            // a ray that arrives at it from the front.
                            cands.retain(|&t| !behind_or_on(&tris[t as usize], pv, nv));
                            planes.clear();
                            planes.extend(cands.iter().map(|&t| Plane::of(t, &tris[t as usize])));
                            fan_tris.clear();
                            fan_tris.resize(planes.len(), None);
                            out.shaft_queries += 1;
                            crowded = 0;
                        } else {
                            out.shaft_overflows += 1;
                            crowded += 1;
                        }
                        ok
                    }
                    None => {
                        crowded += 1;
                        false
                    }
                };
                // An empty shaft: every remaining ray is visible.
                let rays_needed = !(shaft_ok && planes.is_empty());
                let pv64 = pv.as_dvec3();
                for r in 0..facing_idx.len() {
                    if blocked[r] || !rays_needed {
                        continue;
                    }
                    let x = &pts[facing_idx[r] as usize];
                    let hit = if shaft_ok {
                        let x64 = x.point.p.as_dvec3();
                        let mut found = None;
                        for (pl, ft) in planes.iter().zip(fan_tris.iter_mut()) {
                            // A ray whose ends stay clearly on one side of the
                            // triangle's plane cannot cross it (the margin covers
                            // the ends' offsets); a triangle behind or on the
                            // sample's tangent plane cannot block a ray that
                            // leaves the point to the front.
                            let tri = &tris[pl.tri as usize];
                            if pl.one_side(x64, pv64, pair_scale)
                                || behind_or_on(tri, x.point.p, x.normal)
                            {
                                continue;
                            }
                            let hit = match (fan_rays[r].as_ref(), &fan) {
                                (Some(fr), Some(fan)) => {
                                    out.tri_tests += 1;
                                    match ft.get_or_insert_with(|| fan.triangle(tri)) {
                                        Some(f) => f.blocks(fr),
                                        None => None,
                                    }
                                    .unwrap_or_else(|| {
                                        seg(&mut segs, r).is_some_and(|sg| sg.blocked_by(tri))
                                    })
                                }
                                _ => {
                                    let Some(sg) = seg(&mut segs, r) else { break };
                                    out.tri_tests += 1;
                                    sg.blocked_by(tri)
                                }
                            };
                            if hit {
                                found = Some(pl.tri);
                                break;
                            }
                        }
                        found
                    } else {
                        // The occluder of this pair's previous ray likely
                        // blocks this one too.
                        if let (Some(fr), Some(fan)) = (fan_rays[r].as_ref(), &fan) {
                            // A fan ray's segment exists: counted alike.
                            out.tri_tests += cache.len() as u64;
                            if cache.blocks_fan(fr, fan, pair, tris, &mut || seg(&mut segs, r)) {
                                blocked[r] = true;
                                continue;
                            }
                        }
                        let Some(sg) = seg(&mut segs, r) else {
                            continue;
                        };
                        if accelerate && fan_rays[r].is_none() {
                            out.tri_tests += cache.len() as u64;
                            if cache.blocks(&sg, tris) {
                                blocked[r] = true;
                                continue;
                            }
                        }
                        out.traversals += 1;
                        tracer.occluder(&sg)
                    };
                    if let Some(t) = hit {
                        blocked[r] = true;
                        if accelerate {
                            cache.insert(t, &tris[t as usize], &ball_a, &origins);
                        }
                    }
                }
            }

            let mut visible = 0u32;
            let mut e = 0.0f32;
            let lum = luminance(v.flux);
            for (r, &i) in facing_idx.iter().enumerate() {
                if blocked[r] {
                    continue;
                }
                let x = &pts[i as usize];
                visible += 1;
                let w = pv - x.point.p;
                let cx = x.normal.dot(w);
                let cv = -nv.dot(w);
                let d2 = w.length_squared();
                e += lum * cx * cv / (d2 * d2.max(dmin2));
            }
            if visible == 0 {
                out.occluded += 1;
            } else if visible == facing {
                out.full += 1;
                let e = e / k;
                full.push((j, if e.is_finite() { e } else { 0.0 }));
            } else {
                out.partial += 1;
                partial.push(CellEntry {
                    vpl: j,
                    value: visible as f32 / facing as f32,
                });
            }
        }
    }
    // The sets are stored in VPL order, whatever order they were found in.
    full.sort_unstable_by_key(|f| f.0);
    partial.sort_unstable_by_key(|e| e.vpl);
    out.full_set = full;
    out.partial_set = partial;
    out.info.n_samples = pts.len() as u32;
    out
}

/// Builds a cell's entries from its (VPL-sorted) sets: the fully visible
/// ones with their importance CDF, then the partly visible ones.
fn cell_entries(full: &[(u32, f32)], partial: &[CellEntry], info: &mut CellInfo) -> Vec<CellEntry> {
    let total: f32 = full.iter().map(|f| f.1).sum();
    let mean = if full.is_empty() {
        0.0
    } else {
        total / full.len() as f32
    };
    let floor = if mean > 0.0 {
        UNIFORM_SHARE * mean
    } else {
        1.0
    };
    let wsum: f64 = full.iter().map(|f| f64::from(f.1 + floor)).sum();
    let mut acc = 0.0f64;
    let nf = full.len();
    let mut entries = Vec::with_capacity(nf + partial.len());
    for (i, &(vpl, e)) in full.iter().enumerate() {
        acc += f64::from(e + floor);
        let cdf = if i + 1 == nf {
            1.0
        } else {
            (acc / wsum).min(1.0) as f32
        };
        entries.push(CellEntry { vpl, value: cdf });
    }
    entries.extend_from_slice(partial);
    info.n_full = nf as u32;
    info.n_partial = partial.len() as u32;
    info.full_total = total;
    entries
}

/// A cell's sets after [`dilate`]: fully visible (with expected
/// contributions), partly visible, and how many pairs were demoted from fully
/// visible and added from invisible.
type Widened = (Vec<(u32, f32)>, Vec<CellEntry>, u64, u64);

/// Neighbours consulted by [`dilate`].
pub const NEIGHBOURS: usize = 6;

/// Widens each cell's sets by its neighbours' (the nearest compatible SSPs
/// that have a set): a VPL a neighbour sees but this cell's samples did not
/// (though at least one faces it) becomes partly visible here (its light may
/// reach part of this cell that no sample fell in), and a fully visible VPL that is partly visible from a
/// neighbour becomes partly visible (a shadow edge may cross this cell). Both
/// turn a sampling miss into shadow rays instead of missing light or a leak.
/// Reads only the first-pass sets, so the result does not depend on order.
fn dilate(results: &[CellResult], cells: &CellSet, vpls: &[Vpl]) -> Vec<Widened> {
    let tree = KdTree::new(&cells.kd_nodes, &cells.ssps);
    (0..results.len())
        .into_par_iter()
        .map(|c| {
            let r = &results[c];
            if r.info.n_samples == 0 {
                return (Vec::new(), Vec::new(), 0, 0);
            }
            let s = &cells.ssps[c];
            let mut near = Vec::new();
            let rule = CellRule {
                max_dist: 2.0 * r.info.radius.max(cells.rule.max_dist * 0.25),
                ..cells.rule
            };
            tree.k_nearest_compatible(
                Vec3::from(s.pos),
                Vec3::from(s.normal),
                &rule,
                NEIGHBOURS + 1,
                &mut near,
            );
            let mut seen: Vec<u32> = Vec::new(); // VPLs some neighbour sees
            let mut shadowed: Vec<u32> = Vec::new(); // partly visible from some neighbour
            for &(_, i) in &near {
                let o = &results[i as usize];
                if i as usize == c || o.info.n_samples == 0 {
                    continue;
                }
                seen.extend(o.full_set.iter().map(|f| f.0));
                seen.extend(o.partial_set.iter().map(|e| e.vpl));
                shadowed.extend(o.partial_set.iter().map(|e| e.vpl));
            }
            seen.sort_unstable();
            seen.dedup();
            shadowed.sort_unstable();
            shadowed.dedup();
            let not_full = shadowed;
            let mut full = Vec::with_capacity(r.full_set.len());
            let mut partial = r.partial_set.clone();
            let mut demoted = 0u64;
            for &f in &r.full_set {
                if not_full.binary_search(&f.0).is_ok() {
                    partial.push(CellEntry {
                        vpl: f.0,
                        value: 1.0,
                    });
                    demoted += 1;
                } else {
                    full.push(f);
                }
            }
            let mut added = 0u64;
            // The cell's sample points, to skip VPLs that face none of them
            // (they cannot light this cell wherever its samples fell).
            let lo = cells.offsets[c] as usize;
            let hi = cells.offsets[c + 1] as usize;
            let faces_cell = |v: u32| {
                let Some(vpl) = vpls.get(v as usize) else {
                    return false;
                };
                let pv = Vec3::from(vpl.pos);
                let nv = Vec3::from(vpl.normal);
                std::iter::once(&cells.ssp_points[c])
                    .chain(&cells.samples[lo..hi])
                    .any(|x| {
                        let w = pv - x.point.p;
                        x.normal.dot(w) > 0.0 && -nv.dot(w) > 0.0
                    })
            };
            for &v in &seen {
                let known = r.full_set.binary_search_by_key(&v, |x| x.0).is_ok()
                    || r.partial_set.binary_search_by_key(&v, |e| e.vpl).is_ok();
                if !known && faces_cell(v) {
                    partial.push(CellEntry { vpl: v, value: 0.0 });
                    added += 1;
                }
            }
            partial.sort_unstable_by_key(|e| e.vpl);
            (full, partial, demoted, added)
        })
        .collect()
}
