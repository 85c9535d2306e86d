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
use lls_core::ray::{Segment, SurfacePoint, offset_ray_origin};
use lls_core::records::{CellEntry, Vpl};
use lls_core::sampling::{Rng, cosine_hemisphere, orthonormal_basis, uniform_triangle};
use lls_core::scene::sample_emitter;
use std::f32::consts::PI;

const INV_PI2: f32 = 1.0 / (PI * PI);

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
    let w = Vec3::from(v.pos) - s.point.p;
    let d2 = w.length_squared();
    let cx = s.n.dot(w);
    let cv = -Vec3::from(v.normal).dot(w);
    if !(cx > 0.0 && cv > 0.0 && d2 > 0.0) {
        return None;
    }
    let g = cx * cv / (d2 * d2.max(dmin2));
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
fn add(acc: &mut [f64; 3], c: [f32; 3], s: f32) {
    acc[0] += f64::from(c[0] * s);
    acc[1] += f64::from(c[1] * s);
    acc[2] += f64::from(c[2] * s);
}

#[inline]
fn to_f32(acc: [f64; 3]) -> [f32; 3] {
    acc.map(|x| x as f32)
}

/// The last occluder found for each VPL (direct-mapped), per image row:
/// neighbouring pixels' shadow rays toward one VPL are usually blocked by
/// the same triangle, which is tested before a BVH traversal. A hit is a
/// hit, so the verdicts are those of tracing every ray; and the memo lives
/// in one row, so images do not depend on how rows are scheduled.
pub(crate) struct OccluderMemo {
    slots: Vec<(u32, u32)>,
}

const MEMO_SLOTS: usize = 1024;

impl OccluderMemo {
    pub(crate) fn new() -> Self {
        OccluderMemo {
            slots: vec![(u32::MAX, 0); MEMO_SLOTS],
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
        memo: &mut OccluderMemo,
    ) -> [f32; 3] {
        let Some(hit) = self.tracer.closest_hit(o, d, f32::INFINITY) else {
            return [0.0; 3];
        };
        let p = hit.point;
        let (kd, ke) = self.material(p.triangle);
        let front = p.ng.dot(d) < 0.0;
        let mut l = if front { ke } else { [0.0; 3] };
        let n = if front { p.ng } else { -p.ng };
        let s = Shading { point: p, n, kd };
        let dmin = opts.clamp * self.scene_radius;
        let dmin2 = dmin * dmin;
        let g = match opts.mode {
            Mode::Lls => self.gather_lls(&s, opts.is_samples, dmin2, rng, c, memo),
            Mode::AllVpls => self.gather_all(&s, dmin2, c, memo),
            Mode::Path => self.path(&s, opts.max_depth, rng, c),
        };
        for k in 0..3 {
            l[k] += g[k];
        }
        l
    }

    /// Every VPL, each shadow-tested (classic instant radiosity).
    pub(crate) fn gather_all(
        &self,
        s: &Shading,
        dmin2: f32,
        c: &mut Counters,
        memo: &mut OccluderMemo,
    ) -> [f32; 3] {
        let mut acc = [0.0f64; 3];
        for (i, v) in self.vpls.iter().enumerate() {
            c.vpl_evaluations += 1;
            if let Some(contrib) = vpl_contribution(v, s, dmin2) {
                c.shadow_rays += 1;
                if memo.visible(&self.tracer, &s.point, v, i as u32) {
                    add(&mut acc, contrib, 1.0);
                }
            }
        }
        to_f32(acc)
    }

    /// The cell of a shading point, if it has a usable light set.
    pub(crate) fn cell_of(&self, s: &Shading) -> Option<usize> {
        let i = self.kd.nearest_compatible(s.point.p, s.n, &self.rule)? as usize;
        let cell = self.cells.get(i)?;
        if cell.n_samples == 0 {
            return None;
        }
        // Beyond the cell's sampled extent the sets say nothing.
        let ssp = Vec3::from(self.kd.ssp(i)?.pos);
        if (s.point.p - ssp).length() > 1.5 * cell.radius {
            return None;
        }
        Some(i)
    }

    /// Local light sets: fully visible VPLs without shadow rays (all, or
    /// `is_samples` drawn by expected contribution), partly visible ones
    /// shadow-tested, invisible ones skipped; all VPLs where no cell fits.
    pub(crate) fn gather_lls(
        &self,
        s: &Shading,
        is_samples: u32,
        dmin2: f32,
        rng: &mut Rng,
        c: &mut Counters,
        memo: &mut OccluderMemo,
    ) -> [f32; 3] {
        let Some(ci) = self.cell_of(s) else {
            c.fallback_points += 1;
            return self.gather_all(s, dmin2, c, memo);
        };
        c.cell_points += 1;
        let cell = self.cells[ci];
        let first = cell.first as usize;
        let nf = cell.n_full as usize;
        let np = cell.n_partial as usize;
        let Some(set) = self.entries.get(first..first + nf + np) else {
            c.fallback_points += 1;
            return self.gather_all(s, dmin2, c, memo);
        };
        let (full, partial) = set.split_at(nf);
        let mut acc = [0.0f64; 3];
        let m = is_samples as usize;
        if m == 0 || m >= nf {
            for e in full {
                c.vpl_evaluations += 1;
                if let Some(contrib) = self.vpl(e).and_then(|v| vpl_contribution(v, s, dmin2)) {
                    add(&mut acc, contrib, 1.0);
                }
            }
        } else {
            // Stratified draws from the cell's importance table.
            let inv_m = 1.0 / m as f32;
            for j in 0..m {
                let u = (j as f32 + rng.next_f32()) * inv_m;
                let (i, p) = sample_cdf(full, u);
                if !(p > 0.0) {
                    continue;
                }
                c.vpl_evaluations += 1;
                if let Some(contrib) = self
                    .vpl(&full[i])
                    .and_then(|v| vpl_contribution(v, s, dmin2))
                {
                    add(&mut acc, contrib, inv_m / p);
                }
            }
        }
        for e in partial {
            c.vpl_evaluations += 1;
            let Some(v) = self.vpl(e) else { continue };
            if let Some(contrib) = vpl_contribution(v, s, dmin2) {
                c.shadow_rays += 1;
                if memo.visible(&self.tracer, &s.point, v, e.vpl) {
                    add(&mut acc, contrib, 1.0);
                }
            }
        }
        to_f32(acc)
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

/// Draws from a cell's importance table: the first entry whose inclusive CDF
/// exceeds `u`, and that entry's probability.
pub(crate) fn sample_cdf(full: &[CellEntry], u: f32) -> (usize, f32) {
    let n = full.len();
    let i = full.partition_point(|e| e.value <= u).min(n - 1);
    let lo = if i == 0 { 0.0 } else { full[i - 1].value };
    (i, full[i].value - lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(w: &[f32]) -> Vec<CellEntry> {
        let total: f32 = w.iter().sum();
        let mut acc = 0.0;
        w.iter()
            .enumerate()
            .map(|(i, x)| {
                acc += x;
                CellEntry {
                    vpl: i as u32,
                    value: if i + 1 == w.len() { 1.0 } else { acc / total },
                }
            })
            .collect()
    }

    #[test]
    fn cdf_sampling_is_unbiased_for_a_sum() {
        // Estimating sum(f) with draws from the table: E[f(i)/p(i)] = sum(f).
        let w = [1.0, 3.0, 0.5, 5.5];
        let f = [2.0f64, 1.0, 7.0, 0.25];
        let t = table(&w);
        let n = 100_000;
        let mut est = 0.0f64;
        for j in 0..n {
            let u = (j as f32 + 0.5) / n as f32;
            let (i, p) = sample_cdf(&t, u);
            est += f[i] / f64::from(p);
        }
        est /= n as f64;
        let sum: f64 = f.iter().sum();
        assert!((est / sum - 1.0).abs() < 1e-3, "{est} vs {sum}");
    }

    #[test]
    fn cdf_edges_stay_in_range() {
        let t = table(&[1.0, 0.0, 1.0]);
        assert_eq!(sample_cdf(&t, 0.0).0, 0);
        let (i, p) = sample_cdf(&t, 0.999_999_9);
        assert_eq!(i, 2);
        assert!(p > 0.0);
        // A zero-weight entry is never drawn.
        for j in 0..1000 {
            let (i, _) = sample_cdf(&t, j as f32 / 1000.0);
            assert_ne!(i, 1);
        }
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
