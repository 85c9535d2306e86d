//! Direct light by emitter sampling (next-event estimation), where the
//! bake left the VPLs on lights out of the light sets (`bake --direct
//! emitters`, the default).
//!
//! At a shading point `x`, `n` points are drawn on the emitters: the
//! emitter from a mixture of the point's cell's emitter table (the emitter
//! groups whose VPLs the cell sees, by their expected contribution there,
//! then an emitter of the group by power) and, with weight [`DEFENSIVE`],
//! the global power distribution (so that an emitter the cell's samples
//! missed is still drawn: the estimate stays unbiased), the point
//! uniformly on its triangle. Each adds
//!
//! ```text
//! Kd / pi * Le(y) cos_x cos_y / d^2 * V(x, y) / (n p_A(y)) * w_l(y)
//! ```
//!
//! with `p_A` the area density of the draw. Emitters close to `x` (the
//! ceiling beside a lamp, a corner) make that noisy, so the compensation
//! gather ray (cosine-sampled, no longer than the point's clamp distance
//! `r`, see [`crate::shade`]) is a second strategy for them: where it hits
//! the front of an emitter closer than `r`, it adds `Kd Le(y) w_b(y)`. The
//! weights are the power heuristic, `w_l = (n p_l)^2 / ((n p_l)^2 +
//! p_b^2)` and `w_b = 1 - w_l`, with `p_l` and `p_b` the solid-angle
//! densities of the two strategies and `p_b = 0` beyond `r` (where the
//! gather ray does not reach): together they count every emitter point
//! once.
//!
//! Where the bake found every VPL on an emitter fully visible from the
//! cell, render trusts that and draws without shadow rays, as it does for
//! fully visible VPLs (`--test-every-emitter` tests them too; measured on
//! the three scenes: the same block error within 0.0001, 8 fewer shadow
//! rays per pixel on the Cornell box).

use crate::gather::CellOf;
use crate::shade::Shading;
use crate::shade::{LightPoints, QMC_LIGHT_SAMPLES};
use crate::{Counters, Mode, RenderOptions, Renderer};
use lls_core::ray::SurfacePoint;
use lls_core::records::CellEmitter;
use lls_core::sampling::{Rng, uniform_triangle};
use lls_core::scene::{
    cdf_step, emitter_of_triangle, group_of, group_range, sample_cdf, sample_emitter,
};
use std::f32::consts::PI;

/// Share of the global power distribution in the emitter draws of a point
/// whose cell has an emitter table.
pub const DEFENSIVE: f32 = 0.1;

/// How a shading point draws its emitter samples: its cell's emitter table
/// (empty: the global power distribution alone), how many samples, and
/// whether the table's `whole` verdicts may skip shadow rays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Nee<'t> {
    pub table: &'t [CellEmitter],
    pub samples: u32,
    pub skip_whole: bool,
}

impl Renderer<'_> {
    /// The emitter sampling of a point shaded through `cell` with `samples`
    /// draws.
    pub(crate) fn nee(&self, cell: CellOf, samples: u32, opts: &RenderOptions) -> Nee<'_> {
        let table = match (opts.mode, cell.index()) {
            (Mode::Lls, Some(i)) => self.cells.get(i).map_or(&[][..], |c| {
                self.cell_emitters
                    .get(c.emitter_first as usize..(c.emitter_first + c.n_emitters) as usize)
                    .unwrap_or(&[])
            }),
            _ => &[],
        };
        Nee {
            table,
            samples,
            skip_whole: opts.skip_whole_emitters,
        }
    }

    /// Probability that one draw of `nee` picks emitter `ei`, and whether
    /// the cell sees it whole.
    pub(crate) fn pick_prob(&self, nee: &Nee, ei: usize) -> (f32, bool) {
        let global = self.emitter_prob(ei);
        if nee.table.is_empty() {
            return (global, false);
        }
        let g = group_of(self.emitter_groups, ei);
        let j = nee.table.partition_point(|e| (e.group as usize) < g);
        let (local, whole) = match nee.table.get(j) {
            Some(e) if e.group as usize == g => {
                let step = cdf_step(nee.table, j, |e| e.cdf);
                (step * self.within_group(g, ei), e.whole == 1)
            }
            _ => (0.0, false),
        };
        ((1.0 - DEFENSIVE) * local + DEFENSIVE * global, whole)
    }

    /// Probability that [`Renderer::draw_in_group`] picks emitter `ei` of
    /// group `g`: its share of the group's power (exactly 1 for a group of
    /// one).
    fn within_group(&self, g: usize, ei: usize) -> f32 {
        let (r, lo, hi) = self.group_span(g);
        if r.len() == 1 {
            return if r.start == ei { 1.0 } else { 0.0 };
        }
        let share = hi - lo;
        if share > 0.0 && r.contains(&ei) {
            self.emitter_prob(ei) / share
        } else {
            0.0
        }
    }

    /// An emitter of group `g` drawn by power with `w` in `[0, 1)`: the
    /// global power CDF's search within the group's range of it.
    fn draw_in_group(&self, g: usize, w: f32) -> usize {
        let (r, lo, hi) = self.group_span(g);
        if r.len() <= 1 {
            return r.start;
        }
        let target = lo + w * (hi - lo);
        r.start + sample_cdf(&self.emitters[r.clone()], target, |e| e.cdf)
    }

    /// Group `g`'s emitters and the global power CDF just before and at
    /// its last one (0 for an empty group or at the start).
    fn group_span(&self, g: usize) -> (std::ops::Range<usize>, f32, f32) {
        let r = group_range(self.emitter_groups, g, self.emitters.len());
        let cdf_at = |k: Option<usize>| k.map_or(0.0, |k| self.emitters[k].cdf);
        let (lo, hi) = (cdf_at(r.start.checked_sub(1)), cdf_at(r.end.checked_sub(1)));
        (r, lo, hi)
    }

    /// Direct light at `s` (reflected toward its side, `Kd` included) from
    /// `nee.samples` emitter draws, stratified over the selection (one
    /// random offset), MIS-weighted against a gather ray that reaches
    /// `reach2` (squared distance; 0: no gather ray). `lp`, where given,
    /// holds the offset and the first draws' points on their triangles.
    pub(crate) fn direct(
        &self,
        s: &Shading,
        nee: &Nee,
        reach2: f32,
        rng: &mut Rng,
        lp: Option<LightPoints>,
        c: &mut Counters,
    ) -> [f32; 3] {
        let n = nee.samples;
        if n == 0 || self.emitters.is_empty() || !(self.emitter_power > 0.0) {
            return [0.0; 3];
        }
        let x = s.point.p;
        let u0 = match lp {
            Some(lp) => lp.q.pair(lp.offset).0,
            None => rng.next_f32(),
        };
        let mut acc = [0.0f64; 3];
        for k in 0..n {
            let u = ((k as f32 + u0) / n as f32).min(lls_core::sampling::ONE_MINUS_EPSILON_F32);
            let (t1, t2) = match lp {
                Some(lp) if k < QMC_LIGHT_SAMPLES => lp.q.pair(lp.point + k),
                _ => (rng.next_f32(), rng.next_f32()),
            };
            let (b0, b1, b2) = uniform_triangle(t1, t2);
            c.light_samples += 1;
            let ei = if nee.table.is_empty() {
                sample_emitter(self.emitters, u)
            } else if u < DEFENSIVE {
                sample_emitter(self.emitters, u / DEFENSIVE)
            } else {
                let v = (u - DEFENSIVE) / (1.0 - DEFENSIVE);
                let j = sample_cdf(nee.table, v, |e| e.cdf);
                // Where `v` fell within the entry's step picks the group's
                // emitter (the draws stay stratified).
                let lo = j.checked_sub(1).map_or(0.0, |k| nee.table[k].cdf);
                let step = nee.table[j].cdf - lo;
                let w = if step > 0.0 { (v - lo) / step } else { 0.0 };
                let w = w.clamp(0.0, lls_core::sampling::ONE_MINUS_EPSILON_F32);
                self.draw_in_group(nee.table[j].group as usize, w)
            };
            let Some(e) = self.emitters.get(ei) else {
                continue;
            };
            let Some(tri) = self.tracer.triangles().get(e.triangle as usize) else {
                continue;
            };
            let y = SurfacePoint::from_barycentric(tri, e.triangle, b0, b1, b2);
            let w = y.p - x;
            let d2 = w.length_squared();
            let d = d2.sqrt();
            let cx = s.n.dot(w) / d;
            let cy = -y.ng.dot(w) / d;
            if !(cx > 0.0 && cy > 0.0 && d2 > 0.0) {
                continue;
            }
            let (pick, whole) = self.pick_prob(nee, ei);
            if !(nee.skip_whole && whole) {
                c.shadow_rays += 1;
                c.light_shadow_rays += 1;
                if !self.tracer.visible_between(&s.point, &y) {
                    continue;
                }
            }
            let (_, ke) = self.material(e.triangle);
            // Solid-angle densities of this draw and of the gather ray.
            let pdf_l = n as f32 * pick / e.area * d2 / cy;
            let pdf_b = if d2 < reach2 { cx / PI } else { 0.0 };
            let weight = pdf_l * pdf_l / (pdf_l * pdf_l + pdf_b * pdf_b);
            let f = cx / PI * weight / pdf_l;
            if !f.is_finite() {
                continue;
            }
            for j in 0..3 {
                acc[j] += f64::from(ke[j] * f);
            }
        }
        [
            s.kd[0] * acc[0] as f32,
            s.kd[1] * acc[1] as f32,
            s.kd[2] * acc[2] as f32,
        ]
    }

    /// The gather ray's share of an emitter it hit at `y` (triangle `tri`,
    /// squared distance `d2`, cosines `cx` at the shading point and `cy` at
    /// the emitter) against the shading point's emitter draws `nee`: the
    /// power heuristic's `w_b`.
    pub(crate) fn gather_emitter_weight(
        &self,
        nee: &Nee,
        tri: u32,
        d2: f32,
        cx: f32,
        cy: f32,
    ) -> f32 {
        let pdf_b = cx / PI;
        let pdf_l = match emitter_of_triangle(self.emitters, tri) {
            Some(ei) if self.emitter_power > 0.0 => {
                let e = &self.emitters[ei];
                let (pick, _) = self.pick_prob(nee, ei);
                nee.samples as f32 * pick / e.area * d2 / cy
            }
            _ => 0.0,
        };
        let w = pdf_b * pdf_b / (pdf_b * pdf_b + pdf_l * pdf_l);
        if w.is_finite() { w } else { 0.0 }
    }
}
