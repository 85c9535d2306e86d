//! The reference path tracer: next-event estimation on the emitters and
//! cosine-sampled bounces combined by multiple importance sampling, Russian
//! roulette after three bounces.

use crate::shade::Shading;
use crate::shade::{PAIR_PATH_BOUNCE, PAIR_PATH_LIGHT, PAIR_PATH_LIGHT_POINT, draw2};
use crate::{Counters, Renderer};
use lls_core::ray::{SurfacePoint, offset_ray_origin};
use lls_core::sampling::{OwenSobol, Rng, cosine_hemisphere, orthonormal_basis, uniform_triangle};
use lls_core::scene::{cdf_step, emitter_of_triangle, sample_emitter};
use std::f32::consts::PI;

impl Renderer<'_> {
    /// Unbiased path tracing from shading point `s`: at every vertex,
    /// next-event estimation on the emitters and a cosine-sampled bounce,
    /// the two combined by multiple importance sampling (power heuristic) so
    /// that emitters close to the shading point (corners, a white furnace)
    /// cost no infinite variance; Russian roulette after three bounces. `q`
    /// gives the first vertex's draws.
    pub(crate) fn path(
        &self,
        s: &Shading,
        max_depth: u32,
        rng: &mut Rng,
        q: Option<&OwenSobol>,
        c: &mut Counters,
    ) -> [f32; 3] {
        let mut l = [0.0f32; 3];
        let mut beta = [1.0f32; 3];
        let mut s = *s;
        for depth in 0..max_depth {
            let first = q.filter(|_| depth == 0);
            let ne = self.sample_light(&s, rng, first, c);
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
            let (u1, u2) = draw2(first, PAIR_PATH_BOUNCE, rng);
            let lw = cosine_hemisphere(u1, u2);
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
        match emitter_of_triangle(self.emitters, tri) {
            Some(i) if self.emitters[i].area > 0.0 => self.emitter_prob(i) / self.emitters[i].area,
            _ => 0.0,
        }
    }

    /// Probability that [`sample_emitter`] picks emitter `i`: the step of
    /// the stored CDF, so densities match the sampling exactly.
    pub(crate) fn emitter_prob(&self, i: usize) -> f32 {
        cdf_step(self.emitters, i, |e| e.cdf)
    }

    /// Direct light at `s` from one point drawn on the emitters by power,
    /// MIS-weighted against cosine sampling, without the surface's `Kd`
    /// (the caller multiplies it in).
    fn sample_light(
        &self,
        s: &Shading,
        rng: &mut Rng,
        q: Option<&OwenSobol>,
        c: &mut Counters,
    ) -> [f32; 3] {
        let u = match q {
            Some(q) => q.pair(PAIR_PATH_LIGHT).0,
            None => rng.next_f32(),
        };
        let (t1, t2) = draw2(q, PAIR_PATH_LIGHT_POINT, rng);
        let (b0, b1, b2) = uniform_triangle(t1, t2);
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
        if !self.tracer.visible_between(&s.point, &y) {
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
