//! Shading: VPL gathering (with and without local light sets) and the
//! reference path tracer.
//!
//! Conventions (those of the reference renderer, see the README): surfaces
//! are Lambertian on both sides with reflectance `Kd`; emitters radiate `Ke`
//! from their front face only. A VPL with flux `F` and normal `n_v` sends
//! intensity `F max(0, cos_v) / pi`, so it adds
//!
//! ```text
//! L = Kd / pi * F / pi * cos_x * cos_v / max(d^2, d_min^2)
//! ```
//!
//! at a point at distance `d`, where `d_min = clamp * scene_radius` is the
//! scale-invariant singularity clamp (0 switches it off).

use crate::{Counters, Mode, RenderOptions, Renderer};
use glam::Vec3;
use lls_core::bvh::Tracer;
use lls_core::cells::CELL_REACH;
use lls_core::light::Coupling;
use lls_core::ray::{Segment, SurfacePoint, offset_ray_origin};
use lls_core::records::{CellEntry, VPL_ON_LIGHT, Vpl};
use lls_core::sampling::{Rng, cosine_hemisphere, orthonormal_basis, uniform_triangle};
use lls_core::scene::sample_emitter;
use std::f32::consts::PI;

const INV_PI2: f32 = 1.0 / (PI * PI);

/// One camera sample: its radiance, and whether it saw an emitter's front.
pub(crate) struct Sample {
    pub l: [f32; 3],
    pub emitter: bool,
}

/// A shading point: where, which side, and its reflectance.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shading {
    pub point: SurfacePoint,
    /// Unit normal of the side being shaded (toward the viewer).
    pub n: Vec3,
    pub kd: [f32; 3],
}

/// Unshadowed contribution of VPL `v` at `s` (RGB radiance), or `None`
/// where the two do not face each other.
#[inline]
pub(crate) fn vpl_contribution(v: &Vpl, s: &Shading, dmin2: f32) -> Option<[f32; 3]> {
    let g =
        Coupling::new(s.point.p, s.n, Vec3::from(v.pos), Vec3::from(v.normal)).geometry(dmin2)?;
    if !g.is_finite() {
        return None;
    }
    let k = g * INV_PI2;
    Some([
        s.kd[0] * v.flux[0] * k,
        s.kd[1] * v.flux[1] * k,
        s.kd[2] * v.flux[2] * k,
    ])
}

/// The clamped geometry term between VPL `v` and the receiver `(p, n)`, 0
/// where they do not face each other.
#[inline(always)]
fn geometry_at(v: &Vpl, p: Vec3, n: Vec3, dmin2: f32) -> f32 {
    Coupling::new(p, n, Vec3::from(v.pos), Vec3::from(v.normal))
        .geometry(dmin2)
        .unwrap_or(0.0)
}

/// Adds `c * s` to an f64 accumulator: a pixel may sum hundreds of
/// thousands of VPL contributions, and f32 sums drift by 1e-4 there.
#[inline]
fn add(acc: &mut [f64; 3], c: [f32; 3], s: f32) {
    acc[0] += f64::from(c[0] * s);
    acc[1] += f64::from(c[1] * s);
    acc[2] += f64::from(c[2] * s);
}

#[inline]
fn to_f32(acc: [f64; 3]) -> [f32; 3] {
    acc.map(|x| x as f32)
}

/// Working state of the VPL gatherers, one per worker thread: the last
/// occluder found for each VPL (direct-mapped), the scratch lists of
/// shadow-ray candidates, and recent cells' sampling tables.
///
/// Neighbouring pixels' shadow rays toward one VPL are usually blocked by
/// the same triangle, which is tested before a BVH traversal. A hit is a
/// hit, so the verdicts are those of tracing every ray, and a table is a
/// function of its cell: the state changes how fast a pixel is shaded,
/// never its value, so images do not depend on how rows are scheduled.
pub(crate) struct GatherState {
    slots: Vec<(u32, u32)>,
    cands: Vec<Candidate>,
    weights: Vec<f32>,
    probs: Vec<f32>,
    /// Inclusion probabilities of recently sampled cells' fully visible
    /// VPLs, direct-mapped by cell: neighbouring pixels mostly share a cell.
    tables: Vec<Table>,
}

/// Inclusion probabilities of one cell's fully visible VPLs for a number of
/// draws, and their running sums.
#[derive(Default)]
struct Table {
    key: Option<(usize, u32)>,
    p: Vec<f32>,
    cum: Vec<f64>,
}

/// Deepest recursion of the bias compensation (Russian roulette ends it
/// long before in any scene with albedo below one; this bounds a white
/// furnace).
const MAX_COMPENSATION_DEPTH: u32 = 64;

/// How many VPLs a gather evaluates: importance samples among the fully
/// visible (0: all) and expected shadow rays among the rest (0: all).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Budget {
    pub is_samples: u32,
    pub shadow_rays: u32,
    /// Only the VPLs on lights (direct light); final gathering estimates the
    /// rest.
    pub lights_only: bool,
}

/// Slots of [`GatherState`]'s table cache.
const TABLE_SLOTS: usize = 256;

/// Added to `f (1 - f)`, the spread of a partly visible VPL's visibility
/// over its cell, when choosing which to shadow-test: the bake's fraction
/// comes from a few samples (and is 0 or 1 for VPLs widened in by
/// dilation), so no candidate is treated as certain. The value had the
/// lowest error of 0–0.25 on the office and Cornell box (BENCHMARKS.md).
const VISIBILITY_SPREAD: f32 = 0.05;

/// A VPL that needs a shadow ray: its index, unshadowed contribution and
/// the visibility the bake measured for it (0 where none is known).
#[derive(Clone, Copy, Debug)]
struct Candidate {
    vpl: u32,
    c: [f32; 3],
    f: f32,
}

const MEMO_SLOTS: usize = 1024;

/// Compatible cells a point without a usable cell of its own may borrow
/// a light set from (the nearest first).
const BORROW_CELLS: usize = 4;

impl GatherState {
    pub(crate) fn new() -> Self {
        GatherState {
            slots: vec![(u32::MAX, 0); MEMO_SLOTS],
            cands: Vec::new(),
            weights: Vec::new(),
            probs: Vec::new(),
            tables: (0..TABLE_SLOTS).map(|_| Table::default()).collect(),
        }
    }

    /// Is VPL `v` (index `vi`) unblocked from surface point `p`?
    #[inline]
    fn visible(&mut self, tracer: &Tracer, p: &SurfacePoint, v: &Vpl, vi: u32) -> bool {
        let Some(seg) = Segment::between(
            p,
            Vec3::from(v.pos),
            Vec3::from(v.pos_err),
            Vec3::from(v.normal),
        ) else {
            return true;
        };
        let slot = vi as usize % MEMO_SLOTS;
        let (key, t) = self.slots[slot];
        if key == vi
            && tracer
                .triangles()
                .get(t as usize)
                .is_some_and(|tri| seg.blocked_by(tri))
        {
            return false;
        }
        match tracer.occluder(&seg) {
            Some(t) => {
                self.slots[slot] = (vi, t);
                false
            }
            None => true,
        }
    }
}

/// Inclusion probabilities for at most `budget` expected draws among
/// weights `w` (proportional to weight, capped at 1, the cap's excess
/// handed on to the rest: "water filling"), written into `p`. Every
/// positive weight gets a positive probability.
pub(crate) fn inclusion_probabilities(w: &[f32], budget: u32, p: &mut Vec<f32>) {
    p.clear();
    let n = budget as usize;
    if n == 0 || w.len() <= n {
        p.resize(w.len(), 1.0);
        return;
    }
    // -1 marks an item not (yet) at probability 1.
    p.resize(w.len(), -1.0);
    let mut left = n as f64;
    let mut rest: f64 = w.iter().map(|&x| f64::from(x.max(0.0))).sum();
    for _ in 0..16 {
        if !(rest > 0.0) || !(left > 0.0) {
            break;
        }
        let scale = left / rest;
        let mut changed = false;
        for (pi, &x) in p.iter_mut().zip(w) {
            let x = f64::from(x.max(0.0));
            if *pi < 0.0 && x * scale >= 1.0 {
                *pi = 1.0;
                left -= 1.0;
                rest -= x;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let scale = if rest > 0.0 && left > 0.0 {
        left / rest
    } else {
        0.0
    };
    for (pi, &x) in p.iter_mut().zip(w) {
        if *pi < 0.0 {
            *pi = (f64::from(x.max(0.0)) * scale).min(1.0) as f32;
        }
    }
}

/// Systematic sampling: calls `take(i, p_i)` for the items whose share of
/// the line `[0, sum p)` holds one of the points `u, u + 1, u + 2, ...`, so
/// that item `i` is taken with probability exactly `p_i` (each at most 1)
/// from a single uniform `u` in `[0, 1)`, and the number taken is within
/// one of `sum p`.
pub(crate) fn systematic(p: &[f32], u: f32, mut take: impl FnMut(usize, f32)) {
    let mut next = f64::from(u);
    let mut cum = 0.0f64;
    for (i, &pi) in p.iter().enumerate() {
        if !(pi > 0.0) {
            continue;
        }
        cum += f64::from(pi.min(1.0));
        if next < cum {
            take(i, pi.min(1.0));
            next += 1.0;
        }
    }
}

/// The running sums of `p` (each clamped to `[0, 1]`, NaN as 0), as
/// [`systematic`] accumulates them.
pub(crate) fn running_sums(p: &[f32], cum: &mut Vec<f64>) {
    cum.clear();
    let mut acc = 0.0f64;
    for &pi in p {
        if pi > 0.0 {
            acc += f64::from(pi.min(1.0));
        }
        cum.push(acc);
    }
}

/// [`systematic`] with the running sums precomputed ([`running_sums`]):
/// the same items, found by stepping from one point to the next instead of
/// adding up every probability.
pub(crate) fn systematic_in(p: &[f32], cum: &[f64], u: f32, mut take: impl FnMut(usize, f32)) {
    let total = cum.last().copied().unwrap_or(0.0);
    let mut next = f64::from(u);
    let mut i = 0usize;
    while next < total {
        // The first item whose running sum passes `next`; the points
        // increase, so the search walks on from the last one.
        while cum.get(i).is_some_and(|&c| c <= next) {
            i += 1;
        }
        let Some(&pi) = p.get(i) else { break };
        take(i, pi.min(1.0));
        next += 1.0;
    }
}

impl Renderer<'_> {
    fn material(&self, tri: u32) -> ([f32; 3], [f32; 3]) {
        let m = self
            .tri_material
            .get(tri as usize)
            .and_then(|&m| self.materials.get(m as usize))
            .copied()
            .unwrap_or_default();
        (m.kd, m.ke)
    }

    /// Radiance arriving along the camera ray `o + t d`.
    pub(crate) fn radiance(
        &self,
        o: Vec3,
        d: Vec3,
        opts: &RenderOptions,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> Sample {
        let Some(hit) = self.tracer.closest_hit(o, d, f32::INFINITY) else {
            return Sample {
                l: [0.0; 3],
                emitter: false,
            };
        };
        let p = hit.point;
        let (kd, ke) = self.material(p.triangle);
        let front = p.ng.dot(d) < 0.0;
        let mut l = if front { ke } else { [0.0; 3] };
        let n = if front { p.ng } else { -p.ng };
        let s = Shading { point: p, n, kd };
        let dmin = opts.clamp * self.scene_radius;
        let g = match opts.mode {
            Mode::Lls | Mode::AllVpls if opts.final_gather > 0 => {
                self.final_gather(&s, dmin, opts, rng, c, st)
            }
            Mode::Lls | Mode::AllVpls => {
                let mut g = self.vpl_radiance(&s, opts.primary_budget(), dmin, opts, rng, c, st);
                if opts.compensate {
                    let r = self.compensation(&s, dmin, 0, opts, rng, c, st);
                    for k in 0..3 {
                        g[k] += r[k];
                    }
                }
                g
            }
            Mode::Path => self.path(&s, opts.max_depth, rng, c),
        };
        for k in 0..3 {
            l[k] += g[k];
        }
        Sample {
            l,
            emitter: front && ke.iter().any(|&k| k > 0.0),
        }
    }

    /// The VPL estimate of the radiance leaving `s` (toward its side), with
    /// the geometry term clamped at distance `dmin`: through the point's
    /// local light set in `lls` mode, over every VPL in `all-vpls` mode.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn vpl_radiance(
        &self,
        s: &Shading,
        budget: Budget,
        dmin: f32,
        opts: &RenderOptions,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let dmin2 = dmin * dmin;
        match opts.mode {
            Mode::AllVpls => self.gather_all(s, budget, dmin2, rng, c, st),
            _ => self.gather_lls(s, budget, dmin2, rng, c, st),
        }
    }

    /// Final gathering: direct light from the VPLs on lights (clamped at
    /// `dmin`), the rest from `opts.final_gather` cosine-sampled rays, each
    /// adding `Kd(x) L(y)` for the radiance `y` reflects (its own VPL
    /// estimate and compensation), and, where `y` is an emitter closer than
    /// `dmin`, the share `w(d) Le(y)` the clamp took from direct light.
    fn final_gather(
        &self,
        s: &Shading,
        dmin: f32,
        opts: &RenderOptions,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let direct = Budget {
            lights_only: true,
            ..opts.primary_budget()
        };
        let mut g = self.vpl_radiance(s, direct, dmin, opts, rng, c, st);
        let n = opts.final_gather;
        let (t, b) = orthonormal_basis(s.n);
        for _ in 0..n {
            let lw = cosine_hemisphere(rng.next_f32(), rng.next_f32());
            let dir = (t * lw.x + b * lw.y + s.n * lw.z).normalize();
            let x = s.point.p;
            let o = offset_ray_origin(x, s.point.p_err, s.n, dir);
            c.gather_rays += 1;
            let Some(hit) = self.tracer.closest_hit(o, dir, f32::INFINITY) else {
                continue;
            };
            c.gather_hits += 1;
            let y = hit.point;
            let (kd_y, ke_y) = self.material(y.triangle);
            let front = y.ng.dot(dir) < 0.0;
            let mut lo = [0.0f32; 3];
            let d2 = (y.p - x).length_squared();
            let w = 1.0 - d2 / (dmin * dmin);
            if front && w > 0.0 && opts.compensate {
                for k in 0..3 {
                    lo[k] += ke_y[k] * w;
                }
            }
            let sy = Shading {
                point: y,
                n: if front { y.ng } else { -y.ng },
                kd: kd_y,
            };
            let lr = self.vpl_radiance(&sy, opts.gather_budget(), dmin, opts, rng, c, st);
            for k in 0..3 {
                lo[k] += lr[k];
            }
            if opts.compensate {
                let q = kd_y[0].max(kd_y[1]).max(kd_y[2]).min(0.95);
                if rng.next_f32() < q {
                    let r = self.compensation(&sy, dmin, 1, opts, rng, c, st);
                    for k in 0..3 {
                        lo[k] += r[k] / q;
                    }
                }
            }
            for k in 0..3 {
                g[k] += s.kd[k] * lo[k] / n as f32;
            }
        }
        g
    }

    /// Bias compensation of the clamp (Kollig & Keller 2004): the energy the
    /// clamped geometry term drops, `G max(0, 1 - d^2 / dmin^2)` for every
    /// pair of points closer than `dmin`, estimated by one cosine-sampled
    /// gather ray no longer than `dmin`. Where it hits `y` at distance `d`,
    /// it adds `Kd(x) w(d) L(y -> x)` with `w(d) = 1 - d^2 / dmin^2`, where
    /// `L(y -> x)` is `y`'s emission (its front face) plus the radiance it
    /// reflects: its own VPL estimate (through its own cell, with the
    /// gather budget) and, by Russian roulette, its own compensation. The
    /// sum of the clamped VPL estimate and this term has the unclamped
    /// estimate's expectation, whatever `dmin`.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn compensation(
        &self,
        s: &Shading,
        dmin: f32,
        depth: u32,
        opts: &RenderOptions,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let (u1, u2) = (rng.next_f32(), rng.next_f32());
        if !(dmin > 0.0) || depth >= MAX_COMPENSATION_DEPTH {
            return [0.0; 3];
        }
        let (t, b) = orthonormal_basis(s.n);
        let lw = cosine_hemisphere(u1, u2);
        let dir = (t * lw.x + b * lw.y + s.n * lw.z).normalize();
        let x = s.point.p;
        let o = offset_ray_origin(x, s.point.p_err, s.n, dir);
        c.gather_rays += 1;
        // The origin's offset is far below dmin; hits beyond dmin weigh 0.
        let reach = dmin + (o - x).length() * 2.0;
        let Some(hit) = self.tracer.closest_hit(o, dir, reach) else {
            return [0.0; 3];
        };
        let y = hit.point;
        let d2 = (y.p - x).length_squared();
        let w = 1.0 - d2 / (dmin * dmin);
        if !(w > 0.0) {
            return [0.0; 3];
        }
        c.gather_hits += 1;
        let (kd_y, ke_y) = self.material(y.triangle);
        let front = y.ng.dot(dir) < 0.0;
        let mut lo = if front { ke_y } else { [0.0; 3] };
        let n_y = if front { y.ng } else { -y.ng };
        let sy = Shading {
            point: y,
            n: n_y,
            kd: kd_y,
        };
        let lr = self.vpl_radiance(&sy, opts.gather_budget(), dmin, opts, rng, c, st);
        for k in 0..3 {
            lo[k] += lr[k];
        }
        // The reflected radiance at y lacks its own clamped share too: go on
        // with probability q (its albedo), weighted by 1/q.
        let q = kd_y[0].max(kd_y[1]).max(kd_y[2]).min(0.95);
        if rng.next_f32() < q {
            let r = self.compensation(&sy, dmin, depth + 1, opts, rng, c, st);
            for k in 0..3 {
                lo[k] += r[k] / q;
            }
        }
        [
            s.kd[0] * lo[0] * w,
            s.kd[1] * lo[1] * w,
            s.kd[2] * lo[2] * w,
        ]
    }

    /// Every VPL, each shadow-tested (classic instant radiosity); with a
    /// `budget`, about that many of them, drawn by contribution.
    pub(crate) fn gather_all(
        &self,
        s: &Shading,
        budget: Budget,
        dmin2: f32,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let mut acc = [0.0f64; 3];
        st.cands.clear();
        for (i, v) in self.vpls.iter().enumerate() {
            if budget.lights_only && v.kind != VPL_ON_LIGHT {
                continue;
            }
            c.vpl_evaluations += 1;
            if let Some(contrib) = vpl_contribution(v, s, dmin2) {
                st.cands.push(Candidate {
                    vpl: i as u32,
                    c: contrib,
                    f: 0.0,
                });
            }
        }
        self.shadow_test(s, budget.shadow_rays, rng, c, st, &mut acc);
        to_f32(acc)
    }

    /// Adds the shadowed contributions of `st.cands` to `acc`: each one
    /// tested, or with a `budget` about that many tested, each with
    /// probability `p` proportional to its contribution (capped at 1) and
    /// weighted by `1/p`, chosen by systematic sampling. The estimate is
    /// unbiased with respect to testing them all, and it uses the bake's
    /// visibility `f` as a control variate: `c f` is added for every
    /// candidate and `c (V - f) / p` for each tested one, so that where the
    /// bake's fraction is right, the untested ones cost no noise.
    fn shadow_test(
        &self,
        s: &Shading,
        budget: u32,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        let cands = std::mem::take(&mut st.cands);
        if budget == 0 || cands.len() <= budget as usize {
            for k in &cands {
                c.shadow_rays += 1;
                if st.visible(&self.tracer, &s.point, &self.vpls[k.vpl as usize], k.vpl) {
                    add(acc, k.c, 1.0);
                }
            }
        } else {
            let mut weights = std::mem::take(&mut st.weights);
            let mut probs = std::mem::take(&mut st.probs);
            weights.clear();
            weights.extend(cands.iter().map(|k| {
                (k.c[0] + k.c[1] + k.c[2]) * (k.f * (1.0 - k.f) + VISIBILITY_SPREAD).sqrt()
            }));
            inclusion_probabilities(&weights, budget, &mut probs);
            for k in &cands {
                add(acc, k.c, k.f);
            }
            systematic(&probs, rng.next_f32(), |i, p| {
                let k = &cands[i];
                c.shadow_rays += 1;
                let vis = st.visible(&self.tracer, &s.point, &self.vpls[k.vpl as usize], k.vpl);
                let v = if vis { 1.0 } else { 0.0 };
                add(acc, k.c, (v - k.f) / p);
            });
            st.weights = weights;
            st.probs = probs;
        }
        st.cands = cands;
    }

    /// Can cell `i` shade a point at distance `d` from its SSP: it has a
    /// light set, and the point lies within its sampled extent (beyond it
    /// the sets say nothing)?
    fn usable(&self, i: u32, d: f32) -> bool {
        self.cells
            .get(i as usize)
            .is_some_and(|cell| cell.n_samples > 0 && d <= CELL_REACH * cell.radius)
    }

    /// The cell of a shading point: its own (the nearest compatible SSP's)
    /// if usable, else the nearest of the next few compatible cells that is
    /// (a cell too small to hold a light set borrows its neighbour's); `None`
    /// where none is.
    pub(crate) fn cell_of(&self, s: &Shading, c: &mut Counters) -> Option<usize> {
        let i = self.kd.nearest_compatible(s.point.p, s.n, &self.rule)?;
        let d = |i: u32| {
            self.kd
                .ssp(i as usize)
                .map_or(f32::INFINITY, |x| (s.point.p - Vec3::from(x.pos)).length())
        };
        if self.usable(i, d(i)) {
            return Some(i as usize);
        }
        let mut near = Vec::with_capacity(BORROW_CELLS);
        self.kd
            .k_nearest_compatible(s.point.p, s.n, &self.rule, BORROW_CELLS, &mut near);
        let j = near
            .iter()
            .map(|&(_, j)| j)
            .find(|&j| self.usable(j, d(j)))?;
        c.borrowed_cells += 1;
        Some(j as usize)
    }

    /// Local light sets: fully visible VPLs without shadow rays (all, or
    /// `is_samples` drawn by expected contribution), partly visible ones
    /// shadow-tested (all, or `shadow_rays` of them by contribution),
    /// invisible ones skipped; all VPLs where no cell fits.
    pub(crate) fn gather_lls(
        &self,
        s: &Shading,
        budget: Budget,
        dmin2: f32,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let Some(ci) = self.cell_of(s, c) else {
            c.fallback_points += 1;
            return self.gather_all(s, budget, dmin2, rng, c, st);
        };
        c.cell_points += 1;
        let cell = self.cells[ci];
        let first = cell.first as usize;
        let nf = cell.n_full as usize;
        let np = cell.n_partial as usize;
        let Some(set) = self.entries.get(first..first + nf + np) else {
            c.fallback_points += 1;
            return self.gather_all(s, budget, dmin2, rng, c, st);
        };
        let (full, partial) = set.split_at(nf);
        let mut acc = [0.0f64; 3];
        let m = budget.is_samples as usize;
        if m == 0 || m >= nf || budget.lights_only {
            c.vpl_evaluations += full.len() as u64;
            self.sum_unshadowed(s, full, dmin2, budget.lights_only, &mut acc);
        } else {
            self.sample_full(s, ci, full, budget.is_samples, dmin2, rng, c, st, &mut acc);
        }
        st.cands.clear();
        for e in partial {
            c.vpl_evaluations += 1;
            let Some(v) = self.vpl(e) else { continue };
            if budget.lights_only && v.kind != VPL_ON_LIGHT {
                continue;
            }
            if let Some(contrib) = vpl_contribution(v, s, dmin2) {
                st.cands.push(Candidate {
                    vpl: e.vpl,
                    c: contrib,
                    f: e.value,
                });
            }
        }
        self.shadow_test(s, budget.shadow_rays, rng, c, st, &mut acc);
        to_f32(acc)
    }

    /// Adds the unshadowed contributions of `entries` at `s` to `acc`,
    /// summed in f32 over short runs and in f64 across them.
    fn sum_unshadowed(
        &self,
        s: &Shading,
        entries: &[CellEntry],
        dmin2: f32,
        lights_only: bool,
        acc: &mut [f64; 3],
    ) {
        let p = s.point.p;
        let n = s.n;
        let k = [s.kd[0] * INV_PI2, s.kd[1] * INV_PI2, s.kd[2] * INV_PI2];
        for run in entries.chunks(64) {
            // Four independent lanes, so that the sums do not wait on each
            // other and the arithmetic vectorises.
            let mut lanes = [[0.0f32; 4]; 3];
            let mut quads = run.chunks_exact(4);
            for q in &mut quads {
                // Gathered into lanes (structure of arrays), so that the four
                // geometry terms are computed side by side.
                let mut pos = [[0.0f32; 4]; 3];
                let mut nv = [[0.0f32; 4]; 3];
                let mut fl = [[0.0f32; 4]; 3];
                for l in 0..4 {
                    let v = self
                        .vpl(&q[l])
                        .filter(|v| !lights_only || v.kind == VPL_ON_LIGHT)
                        .copied()
                        .unwrap_or_default();
                    for j in 0..3 {
                        pos[j][l] = v.pos[j];
                        nv[j][l] = v.normal[j];
                        fl[j][l] = v.flux[j];
                    }
                }
                for l in 0..4 {
                    let y = Vec3::new(pos[0][l], pos[1][l], pos[2][l]);
                    let ny = Vec3::new(nv[0][l], nv[1][l], nv[2][l]);
                    let g = Coupling::new(p, n, y, ny).geometry(dmin2).unwrap_or(0.0);
                    for j in 0..3 {
                        lanes[j][l] += fl[j][l] * g;
                    }
                }
            }
            let mut sum = lanes.map(|x| (x[0] + x[1]) + (x[2] + x[3]));
            let rest = quads.remainder().iter().filter_map(|e| self.vpl(e));
            for v in rest.filter(|v| !lights_only || v.kind == VPL_ON_LIGHT) {
                let g = geometry_at(v, p, n, dmin2);
                for (s, f) in sum.iter_mut().zip(v.flux) {
                    *s += f * g;
                }
            }
            if sum.iter().all(|x| x.is_finite()) {
                for j in 0..3 {
                    acc[j] += f64::from(sum[j] * k[j]);
                }
            } else {
                // An overflowing run: add its finite terms one by one.
                for e in run {
                    let v = self
                        .vpl(e)
                        .filter(|v| !lights_only || v.kind == VPL_ON_LIGHT);
                    if let Some(contrib) = v.and_then(|v| vpl_contribution(v, s, dmin2)) {
                        add(acc, contrib, 1.0);
                    }
                }
            }
        }
    }

    /// Adds an unbiased estimate of the fully visible VPLs' sum from about
    /// `m` of them: each is taken with a probability proportional to its
    /// expected contribution in the cell (capped at 1, so the strongest are
    /// always taken and cost no noise) and weighted by its inverse; the
    /// draws are systematic (one random offset, evenly spaced).
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    fn sample_full(
        &self,
        s: &Shading,
        cell: usize,
        full: &[CellEntry],
        m: u32,
        dmin2: f32,
        rng: &mut Rng,
        c: &mut Counters,
        st: &mut GatherState,
        acc: &mut [f64; 3],
    ) {
        let mut weights = std::mem::take(&mut st.weights);
        let table = &mut st.tables[cell % TABLE_SLOTS];
        if table.key != Some((cell, m)) {
            weights.clear();
            let mut lo = 0.0f32;
            for e in full {
                weights.push((e.value - lo).max(0.0));
                lo = e.value;
            }
            inclusion_probabilities(&weights, m, &mut table.p);
            running_sums(&table.p, &mut table.cum);
            table.key = Some((cell, m));
        }
        st.weights = weights;
        let table = &st.tables[cell % TABLE_SLOTS];
        // Summed locally (in registers), then added to the pixel's total.
        let mut sum = [0.0f32; 3];
        let mut evals = 0u64;
        systematic_in(&table.p, &table.cum, rng.next_f32(), |i, p| {
            evals += 1;
            if let Some(contrib) = self
                .vpl(&full[i])
                .and_then(|v| vpl_contribution(v, s, dmin2))
            {
                let w = 1.0 / p;
                for k in 0..3 {
                    sum[k] += contrib[k] * w;
                }
            }
        });
        c.vpl_evaluations += evals;
        if sum.iter().all(|x| x.is_finite()) {
            add(acc, sum, 1.0);
        }
    }

    fn vpl(&self, e: &CellEntry) -> Option<&Vpl> {
        self.vpls.get(e.vpl as usize)
    }

    /// Unbiased path tracing from shading point `s`: at every vertex,
    /// next-event estimation on the emitters and a cosine-sampled bounce,
    /// the two combined by multiple importance sampling (power heuristic) so
    /// that emitters close to the shading point (corners, a white furnace)
    /// cost no infinite variance; Russian roulette after three bounces.
    pub(crate) fn path(
        &self,
        s: &Shading,
        max_depth: u32,
        rng: &mut Rng,
        c: &mut Counters,
    ) -> [f32; 3] {
        let mut l = [0.0f32; 3];
        let mut beta = [1.0f32; 3];
        let mut s = *s;
        for depth in 0..max_depth {
            let ne = self.sample_light(&s, rng, c);
            for k in 0..3 {
                l[k] += beta[k] * s.kd[k] * ne[k];
            }
            // Diffuse bounce: f cos / pdf = Kd.
            for (b, kd) in beta.iter_mut().zip(s.kd) {
                *b *= kd;
            }
            if depth >= 3 {
                let q = beta[0].max(beta[1]).max(beta[2]).min(0.95);
                if !(rng.next_f32() < q) {
                    break;
                }
                for b in &mut beta {
                    *b /= q;
                }
            }
            if !(beta[0].max(beta[1]).max(beta[2]) > 0.0) {
                break;
            }
            let (t, b) = orthonormal_basis(s.n);
            let lw = cosine_hemisphere(rng.next_f32(), rng.next_f32());
            let dir = (t * lw.x + b * lw.y + s.n * lw.z).normalize();
            let o = offset_ray_origin(s.point.p, s.point.p_err, s.n, dir);
            let Some(hit) = self.tracer.closest_hit(o, dir, f32::INFINITY) else {
                break;
            };
            let p = hit.point;
            let (kd, ke) = self.material(p.triangle);
            let cy = -p.ng.dot(dir);
            if cy > 0.0 && ke.iter().any(|&k| k > 0.0) {
                // Emission found by the bounce, weighted against the chance
                // that next-event estimation would have drawn it.
                let pdf_b = lw.z / PI;
                let pdf_l = self.light_pdf_area(p.triangle) * hit.t * hit.t / cy;
                let w = mis(pdf_b, pdf_l);
                if w.is_finite() {
                    for k in 0..3 {
                        l[k] += beta[k] * ke[k] * w;
                    }
                }
            }
            let n = if cy > 0.0 { p.ng } else { -p.ng };
            s = Shading { point: p, n, kd };
        }
        l
    }

    /// Area density with which [`Renderer::sample_light`] draws points of
    /// triangle `tri` (0 if it is not an emitter).
    fn light_pdf_area(&self, tri: u32) -> f32 {
        let i = self.emitters.partition_point(|e| e.triangle < tri);
        match self.emitters.get(i) {
            Some(e) if e.triangle == tri && e.area > 0.0 => self.emitter_prob(i) / e.area,
            _ => 0.0,
        }
    }

    /// Probability that [`sample_emitter`] picks emitter `i`: the step of
    /// the stored CDF, so densities match the sampling exactly.
    fn emitter_prob(&self, i: usize) -> f32 {
        let hi = self.emitters.get(i).map_or(0.0, |e| e.cdf);
        let lo = if i == 0 {
            0.0
        } else {
            self.emitters[i - 1].cdf
        };
        (hi - lo).max(0.0)
    }

    /// Direct light at `s` from one point drawn on the emitters by power,
    /// MIS-weighted against cosine sampling, without the surface's `Kd`
    /// (the caller multiplies it in).
    fn sample_light(&self, s: &Shading, rng: &mut Rng, c: &mut Counters) -> [f32; 3] {
        let u = rng.next_f32();
        let (b0, b1, b2) = uniform_triangle(rng.next_f32(), rng.next_f32());
        if self.emitters.is_empty() || !(self.emitter_power > 0.0) {
            return [0.0; 3];
        }
        let ei = sample_emitter(self.emitters, u).min(self.emitters.len() - 1);
        let e = &self.emitters[ei];
        let Some(tri) = self.tracer.triangles().get(e.triangle as usize) else {
            return [0.0; 3];
        };
        let y = SurfacePoint::from_barycentric(tri, e.triangle, b0, b1, b2);
        let w = y.p - s.point.p;
        let d2 = w.length_squared();
        let d = d2.sqrt();
        let cx = s.n.dot(w) / d;
        let cy = -y.ng.dot(w) / d;
        if !(cx > 0.0 && cy > 0.0 && d2 > 0.0) {
            return [0.0; 3];
        }
        c.shadow_rays += 1;
        if !self.tracer.visible(&s.point, y.p, y.p_err, y.ng) {
            return [0.0; 3];
        }
        let (_, ke) = self.material(e.triangle);
        let pdf_l = self.emitter_prob(ei) / e.area * d2 / cy;
        let pdf_b = cx / PI;
        let k = cx / PI * mis(pdf_l, pdf_b) / pdf_l;
        if !k.is_finite() {
            return [0.0; 3];
        }
        [ke[0] * k, ke[1] * k, ke[2] * k]
    }
}

/// The power heuristic's weight of a sample drawn with density `a` against
/// a second strategy of density `b`.
#[inline]
fn mis(a: f32, b: f32) -> f32 {
    let a2 = a * a;
    a2 / (a2 + b * b)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random weights in (0, 1], a few of them huge.
    fn weights(n: usize) -> Vec<f32> {
        let mut rng = Rng::new(7, 0, n as u64);
        (0..n)
            .map(|i| {
                let w = rng.next_f32().max(1e-6);
                if i % 17 == 3 { w * 1e4 } else { w }
            })
            .collect()
    }

    #[test]
    fn inclusion_probabilities_spend_the_budget_and_cap_at_one() {
        let mut p = Vec::new();
        for (n, budget) in [(100, 10u32), (1000, 64), (50, 49), (7, 3)] {
            let w = weights(n);
            inclusion_probabilities(&w, budget, &mut p);
            assert_eq!(p.len(), n);
            let sum: f64 = p.iter().map(|&x| f64::from(x)).sum();
            assert!(
                (sum - f64::from(budget)).abs() < 1e-3,
                "n {n} budget {budget}: sum {sum}"
            );
            assert!(p.iter().all(|&x| x > 0.0 && x <= 1.0), "{p:?}");
            // The huge weights are certain; the rest proportional.
            if n >= 100 {
                for i in (3..n).step_by(17) {
                    assert_eq!(p[i], 1.0, "item {i}");
                }
            }
            let free: Vec<(f32, f32)> = p
                .iter()
                .zip(&w)
                .filter(|x| *x.0 < 1.0)
                .map(|(&a, &b)| (a, b))
                .collect();
            if let Some(&(p0, w0)) = free.first() {
                for &(pi, wi) in &free {
                    assert!(
                        (pi / wi - p0 / w0).abs() <= 1e-4 * (p0 / w0),
                        "not proportional"
                    );
                }
            }
        }
        // No budget, or a budget above the count: everything, certainly.
        for budget in [0u32, 100, 1000] {
            inclusion_probabilities(&weights(100), budget, &mut p);
            assert!(p.iter().all(|&x| x == 1.0));
        }
        // Zero weights are never drawn; all-zero weights draw nothing.
        inclusion_probabilities(&[0.0, 1.0, 0.0, 1.0, 2.0], 2, &mut p);
        assert_eq!(p[0], 0.0);
        assert_eq!(p[2], 0.0);
        inclusion_probabilities(&[0.0; 8], 2, &mut p);
        assert!(p.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn systematic_sampling_takes_each_item_with_its_probability() {
        let mut p = Vec::new();
        inclusion_probabilities(&weights(40), 9, &mut p);
        let n = 200_000;
        let mut hits = vec![0u32; p.len()];
        for j in 0..n {
            let u = (j as f32 + 0.5) / n as f32;
            let mut taken = 0;
            systematic(&p, u, |i, pi| {
                assert_eq!(pi, p[i]);
                hits[i] += 1;
                taken += 1;
            });
            assert!((8..=10).contains(&taken), "{taken} draws for a budget of 9");
        }
        for (i, &h) in hits.iter().enumerate() {
            let f = f64::from(h) / f64::from(n);
            assert!(
                (f - f64::from(p[i])).abs() < 1e-4,
                "item {i}: {f} vs {}",
                p[i]
            );
        }
        // The precomputed-sums variant takes the same items.
        let mut cum = Vec::new();
        running_sums(&p, &mut cum);
        for j in 0..1000 {
            let u = (j as f32 + 0.25) / 1000.0;
            let (mut a, mut b) = (Vec::new(), Vec::new());
            systematic(&p, u, |i, _| a.push(i));
            systematic_in(&p, &cum, u, |i, _| b.push(i));
            assert_eq!(a, b, "u {u}");
        }
        // Unbiased: the mean of sum_taken x_i / p_i is sum x_i.
        let x: Vec<f64> = (0..p.len()).map(|i| (i as f64).sin().abs() + 0.1).collect();
        let mut est = 0.0f64;
        for j in 0..n {
            let u = (j as f32 + 0.5) / n as f32;
            systematic(&p, u, |i, pi| est += x[i] / f64::from(pi));
        }
        let sum: f64 = x.iter().sum();
        assert!((est / f64::from(n) / sum - 1.0).abs() < 1e-3);
    }

    #[test]
    fn contribution_is_finite_near_and_at_the_vpl() {
        let v = Vpl {
            pos: [0.0, 1.0, 0.0],
            pos_err: [0.0; 3],
            normal: [0.0, -1.0, 0.0],
            flux: [1.0; 3],
            kind: 1,
            triangle: 0,
        };
        for d in [1.0f32, 1e-3, 1e-10, 1e-30, 0.0] {
            let s = Shading {
                point: SurfacePoint {
                    p: Vec3::new(0.0, 1.0 - d, 0.0),
                    p_err: Vec3::ZERO,
                    ng: Vec3::Y,
                    triangle: 0,
                },
                n: Vec3::Y,
                kd: [0.5; 3],
            };
            for dmin2 in [0.0f32, 1e-4] {
                if let Some(c) = vpl_contribution(&v, &s, dmin2) {
                    assert!(c.iter().all(|x| x.is_finite() && *x >= 0.0), "d {d}: {c:?}");
                    if dmin2 > 0.0 {
                        // Bounded by Kd F / (pi^2 dmin^2).
                        assert!(c[0] <= 0.5 / (PI * PI * dmin2) * 1.0001);
                    }
                }
            }
        }
    }
}
