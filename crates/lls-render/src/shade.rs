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
//! at a point at distance `d`, where `d_min` is the singularity clamp: the
//! point's cell's clamp distance (which follows the density of the VPLs the
//! cell sees), or `--clamp` times the scene radius. What the clamp drops
//! is put back by the compensation gather rays (`Renderer::compensation`).
//!
//! The gathering itself is in `crate::gather`, the path tracer in
//! `crate::path`.

use crate::direct::Nee;
use crate::gather::GatherState;
use crate::{Counters, Mode, RenderOptions, Renderer};
use glam::Vec3;
use lls_core::light::Clamps;
use lls_core::light::Coupling;
use lls_core::ray::{SurfacePoint, offset_ray_origin};
use lls_core::records::Vpl;
use lls_core::sampling::{OwenSobol, Rng, cosine_hemisphere, orthonormal_basis};
use std::f32::consts::PI;
use std::time::{Duration, Instant};

pub(crate) const INV_PI2: f32 = 1.0 / (PI * PI);

/// Dimension pairs of a camera sample's [`OwenSobol`] points: its
/// position in the pixel.
pub(crate) const PAIR_CAMERA: u32 = 0;
/// The compensation gather ray's direction at the camera hit.
pub(crate) const PAIR_GATHER: u32 = 1;
/// The camera hit's emitter draws: the offset of their stratified
/// selection (first coordinate).
pub(crate) const PAIR_LIGHT_OFFSET: u32 = 2;
/// Where the camera hit's gather ray lands: the offset of its emitter
/// draws (first coordinate) and its Russian roulette (second).
pub(crate) const PAIR_GATHER_HIT: u32 = 22;
/// Where the camera hit's gather ray lands: its emitter draw `k`'s point
/// (pairs `PAIR_GATHER_LIGHT_POINT + k`, as for [`PAIR_LIGHT_POINT`]).
pub(crate) const PAIR_GATHER_LIGHT_POINT: u32 = 23;
/// The path tracer's first bounce.
pub(crate) const PAIR_PATH_BOUNCE: u32 = 3;
/// The path tracer's first emitter draw: selection (first coordinate).
pub(crate) const PAIR_PATH_LIGHT: u32 = 4;
/// The path tracer's first emitter draw: the point on the triangle.
pub(crate) const PAIR_PATH_LIGHT_POINT: u32 = 5;
/// The camera hit's emitter draw `k`: the point on the triangle (pairs
/// `PAIR_LIGHT_POINT + k` for `k <` [`QMC_LIGHT_SAMPLES`]; later draws use
/// the pixel's generator).
pub(crate) const PAIR_LIGHT_POINT: u32 = 6;
/// Emitter draws per camera hit that take low-discrepancy points.
pub(crate) const QMC_LIGHT_SAMPLES: u32 = 16;

/// A shading point's emitter draws' low-discrepancy points: the camera
/// sample's points, the pair of the selection's offset and the first
/// pair of the draws' points on their triangles.
#[derive(Clone, Copy)]
pub(crate) struct LightPoints<'q> {
    pub q: &'q OwenSobol,
    pub offset: u32,
    pub point: u32,
}

impl<'q> LightPoints<'q> {
    /// The camera hit's.
    pub fn camera(q: &'q OwenSobol) -> Self {
        LightPoints {
            q,
            offset: PAIR_LIGHT_OFFSET,
            point: PAIR_LIGHT_POINT,
        }
    }

    /// Where the camera hit's gather ray lands.
    pub fn gather(q: &'q OwenSobol) -> Self {
        LightPoints {
            q,
            offset: PAIR_GATHER_HIT,
            point: PAIR_GATHER_LIGHT_POINT,
        }
    }
}

/// Two numbers for dimension pair `pair`: from the camera sample's
/// low-discrepancy points where it has them, else from `rng`.
#[inline]
pub(crate) fn draw2(q: Option<&OwenSobol>, pair: u32, rng: &mut Rng) -> (f32, f32) {
    match q {
        Some(q) => q.pair(pair),
        None => (rng.next_f32(), rng.next_f32()),
    }
}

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
    contribution_of(v, s, g)
}

/// [`vpl_contribution`] from VPL `v`'s clamped geometry term `g` at `s`
/// (`None` where `g` is not finite).
#[inline]
pub(crate) fn contribution_of(v: &Vpl, s: &Shading, g: f32) -> Option<[f32; 3]> {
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

/// Adds `c * s` to an f64 accumulator: a pixel may sum hundreds of
/// thousands of VPL contributions, and f32 sums drift by 1e-4 there.
#[inline]
pub(crate) fn add(acc: &mut [f64; 3], c: [f32; 3], s: f32) {
    acc[0] += f64::from(c[0] * s);
    acc[1] += f64::from(c[1] * s);
    acc[2] += f64::from(c[2] * s);
}

#[inline]
pub(crate) fn to_f32(acc: [f64; 3]) -> [f32; 3] {
    acc.map(|x| x as f32)
}

/// Deepest recursion of the bias compensation (Russian roulette ends it
/// long before in any scene with albedo below one; this bounds a white
/// furnace).
const MAX_COMPENSATION_DEPTH: u32 = 64;

impl Renderer<'_> {
    pub(crate) fn material(&self, tri: u32) -> ([f32; 3], [f32; 3]) {
        let m = self
            .tri_material
            .get(tri as usize)
            .and_then(|&m| self.materials.get(m as usize))
            .copied()
            .unwrap_or_default();
        (m.kd, m.ke)
    }

    /// Radiance arriving along the camera ray `o + t d`; `q` holds the
    /// camera sample's low-discrepancy points (`--sampler sobol`).
    #[allow(
        clippy::too_many_arguments,
        reason = "the ray, the sample's two sources of numbers and the gatherer's state"
    )]
    pub(crate) fn radiance(
        &self,
        o: Vec3,
        d: Vec3,
        opts: &RenderOptions,
        rng: &mut Rng,
        q: Option<&OwenSobol>,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> Sample {
        let t0 = c.clock();
        let hit = self.tracer.closest_hit(o, d, f32::INFINITY);
        let t1 = c.clock();
        c.time.primary += between(t0, t1);
        let Some(hit) = hit else {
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
        let g = match opts.mode {
            Mode::Lls | Mode::AllVpls => {
                let (mut g, clamps, cell) =
                    self.vpl_radiance(&s, opts.primary_budget(), opts, rng, c, st);
                let t2 = c.clock();
                c.time.light_sets += between(t1, t2);
                let nee = self
                    .frame
                    .direct_from_emitters
                    .then(|| self.nee(cell, opts.light_samples, opts));
                if let Some(nee) = &nee {
                    let reach2 = if opts.compensate {
                        gather_reach2(&clamps, 0)
                    } else {
                        0.0
                    };
                    let d = self.direct(&s, nee, reach2, rng, q.map(LightPoints::camera), c);
                    for k in 0..3 {
                        g[k] += d[k];
                    }
                }
                let t3 = c.clock();
                c.time.direct += between(t2, t3);
                if opts.compensate {
                    let r = self.compensation(&s, &clamps, nee.as_ref(), 0, opts, rng, q, c, st);
                    for k in 0..3 {
                        g[k] += r[k];
                    }
                    c.time.gather += between(t3, c.clock());
                }
                g
            }
            Mode::Path => self.path(&s, opts.max_depth, rng, q, c),
        };
        for k in 0..3 {
            l[k] += g[k];
        }
        Sample {
            l,
            emitter: front && ke.iter().any(|&k| k > 0.0),
        }
    }

    /// Bias compensation of the clamp (Kollig & Keller 2004): the energy the
    /// clamped geometry term drops, `G max(0, 1 - d^2 / dmin^2)` for every
    /// pair of points closer than `dmin`, estimated by one cosine-sampled
    /// gather ray no longer than the longer of the point's two clamp
    /// distances (one for the VPLs on reflectors, one for those on lights:
    /// see [`Clamps`]). Where it hits `y` at distance `d`, it adds
    /// `Kd(x) (w_l(d) Le(y) + w_r(d) Lr(y))` with `w(d) = max(0, 1 - d^2 /
    /// dmin^2)` for each kind's `dmin`: `Le(y)` is `y`'s emission (its front
    /// face), which the VPLs on lights stand for, `Lr(y)` the radiance it
    /// reflects, which the VPLs on reflectors stand for: its own VPL
    /// estimate (through its own cell, with the gather budget) and, by
    /// Russian roulette, its own compensation. The sum of the clamped VPL
    /// estimate and this term has the unclamped estimate's expectation,
    /// whatever the clamps.
    ///
    /// Where direct light comes from emitter sampling (`nee`), the VPLs on
    /// lights are not gathered and there is nothing of theirs to
    /// compensate: the ray is instead the second strategy of the point's
    /// direct light, `Kd(x) Le(y) w_b(y)` for an emitter hit closer than the
    /// ray's reach (see [`crate::direct`]), and `Lr(y)` includes `y`'s own
    /// direct light.
    #[allow(
        clippy::too_many_arguments,
        reason = "the gatherer's state, passed down"
    )]
    pub(crate) fn compensation(
        &self,
        s: &Shading,
        clamps: &Clamps,
        nee: Option<&Nee>,
        depth: u32,
        opts: &RenderOptions,
        rng: &mut Rng,
        q: Option<&OwenSobol>,
        c: &mut Counters,
        st: &mut GatherState,
    ) -> [f32; 3] {
        let (u1, u2) = draw2(q, PAIR_GATHER, rng);
        let reach2 = gather_reach2(clamps, depth);
        if !(reach2 > 0.0) {
            return [0.0; 3];
        }
        let dmax = clamps.max();
        let (t, b) = orthonormal_basis(s.n);
        let lw = cosine_hemisphere(u1, u2);
        let dir = (t * lw.x + b * lw.y + s.n * lw.z).normalize();
        let x = s.point.p;
        let o = offset_ray_origin(x, s.point.p_err, s.n, dir);
        c.gather_rays += 1;
        // The origin's offset is far below the clamps; hits beyond weigh 0.
        let reach = dmax + (o - x).length() * 2.0;
        let Some(hit) = self.tracer.closest_hit(o, dir, reach) else {
            return [0.0; 3];
        };
        let y = hit.point;
        let d2 = (y.p - x).length_squared();
        let weight = |dmin: f32| (1.0 - d2 / (dmin * dmin)).max(0.0);
        let w_reflect = weight(clamps.reflect);
        let (kd_y, ke_y) = self.material(y.triangle);
        let front = y.ng.dot(dir) < 0.0;
        let emits = front && ke_y.iter().any(|&k| k > 0.0);
        // The emission's weight: against the emitter draws, or the clamp's
        // share of the VPLs on lights.
        let w_light = match nee {
            Some(nee) if emits && d2 < reach2 => {
                let cx = lw.z;
                let cy = -y.ng.dot(dir);
                self.gather_emitter_weight(nee, y.triangle, d2, cx, cy)
            }
            Some(_) => 0.0,
            None if emits => weight(clamps.light),
            None => 0.0,
        };
        if !(w_light > 0.0 || w_reflect > 0.0) {
            return [0.0; 3];
        }
        c.gather_hits += 1;
        let mut out = [0.0f32; 3];
        if w_light > 0.0 {
            for k in 0..3 {
                out[k] += s.kd[k] * ke_y[k] * w_light;
            }
        }
        if !(w_reflect > 0.0) {
            return out;
        }
        let n_y = if front { y.ng } else { -y.ng };
        let sy = Shading {
            point: y,
            n: n_y,
            kd: kd_y,
        };
        let (mut lr, clamps_y, cell_y) =
            self.vpl_radiance(&sy, opts.gather_budget(), opts, rng, c, st);
        let nee_y = nee.map(|_| self.nee(cell_y, opts.gather_light_samples, opts));
        if let Some(nee_y) = &nee_y {
            let lp = q.map(LightPoints::gather);
            let d = self.direct(&sy, nee_y, gather_reach2(&clamps_y, depth + 1), rng, lp, c);
            for k in 0..3 {
                lr[k] += d[k];
            }
        }
        // The reflected radiance at y lacks its own clamped share too: go on
        // with probability q (its albedo), weighted by 1/q.
        let q_y = kd_y[0].max(kd_y[1]).max(kd_y[2]).min(0.95);
        let u = match q {
            Some(q) => q.pair(PAIR_GATHER_HIT).1,
            None => rng.next_f32(),
        };
        if u < q_y {
            let r = self.compensation(
                &sy,
                &clamps_y,
                nee_y.as_ref(),
                depth + 1,
                opts,
                rng,
                None,
                c,
                st,
            );
            for k in 0..3 {
                lr[k] += r[k] / q_y;
            }
        }
        for k in 0..3 {
            out[k] += s.kd[k] * lr[k] * w_reflect;
        }
        out
    }
}

/// The time from `a` to `b` where both were read (a timed sample, see
/// [`Counters::clock`]), else zero.
#[inline]
pub(crate) fn between(a: Option<Instant>, b: Option<Instant>) -> Duration {
    match (a, b) {
        (Some(a), Some(b)) => b - a,
        _ => Duration::ZERO,
    }
}

/// The squared reach of a compensation gather ray at recursion `depth`
/// from a point with `clamps`: the longer clamp distance, 0 past
/// [`MAX_COMPENSATION_DEPTH`] (no ray).
pub(crate) fn gather_reach2(clamps: &Clamps, depth: u32) -> f32 {
    let d = clamps.max();
    if d > 0.0 && depth < MAX_COMPENSATION_DEPTH {
        d * d
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
