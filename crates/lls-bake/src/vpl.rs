//! Virtual point lights from light paths (Keller 1997, Instant Radiosity).
//!
//! Path `i` of `N` picks an emitting triangle by power, by systematic
//! sampling of the power CDF (`u_i = (i + U) / N`, one offset `U` per
//! seed: each emitter gets its expected share of the paths within one, and
//! its paths are consecutive indices), and a uniform point on it, stores a
//! VPL there that carries the emitted power, then leaves it along a
//! cosine-distributed direction and deposits a VPL at every diffuse hit,
//! continuing surely while its throughput is at least
//! [`ROULETTE_THROUGHPUT`] of the light's flux and with Russian roulette
//! below; past [`DEEP_BOUNCES`] bounces the roulette lets at most
//! [`DEEP_SURVIVAL`] of the paths on, so that paths end where surfaces
//! reflect (nearly) all light too, without a cut at a fixed depth (a cut
//! at 16 bounces left an open white box 3.5 % too dark; `max_bounces`
//! only bounds the work). Flux is normalised by the number of *paths*, so
//! the estimate stays unbiased however many VPLs a path leaves.
//!
//! The point, the directions and the roulette draws of an emitter's paths
//! are Owen-scrambled Sobol points ([`OwenSobol`], one dimension pair per
//! decision, but the point and the leaving direction as one 4D point)
//! indexed by the path's rank among that emitter's paths: each
//! light's paths, however few (a room's lamp on a floor of a hundred
//! rooms gets a few dozen), leave it stratified over its area and its
//! directions jointly, so the light a room receives (through a window,
//! say, where a path's fate depends on both) varies little between VPL
//! sets. Past [`SOBOL_BOUNCES`] bounces they draw from a counter-based
//! generator.
//!
//! Flux convention (see [`Vpl`]): a VPL sends intensity
//! `flux * max(0, cos) / pi` toward a direction at angle `cos` from its
//! normal. For an on-light VPL at a point drawn with area density
//! `p_e / A_e`, `flux = pi * Ke * A_e / (p_e * N)`; a reflector VPL's flux
//! is the power arriving along the path times the surface's `Kd`.

use crate::{BakeParams, Progress, lightsets, streams};
use glam::Vec3;
use lls_core::bvh::Tracer;
use lls_core::ray::{SurfacePoint, offset_ray_origin};
use lls_core::records::{Emitter, VPL_ON_LIGHT, VPL_ON_REFLECTOR, Vpl};
use lls_core::sampling::{
    OwenSobol, Rng, cosine_hemisphere, hash3, orthonormal_basis, uniform_triangle,
};
use lls_core::scene::{Scene, luminance, sample_emitter};
use rayon::prelude::*;
use std::f32::consts::PI;

/// Share of its light's flux below which a light path's VPLs meet Russian
/// roulette (see `trace_path`).
pub const ROULETTE_THROUGHPUT: f32 = 0.25;

/// Bounces after which a light path goes on with probability at most
/// [`DEEP_SURVIVAL`], whatever its throughput.
pub const DEEP_BOUNCES: u32 = 16;

/// The most a light path's roulette lets through past [`DEEP_BOUNCES`].
pub const DEEP_SURVIVAL: f32 = 0.9;

/// Bounces whose roulette and direction take Sobol points (later ones
/// draw from the path's counter-based generator).
pub const SOBOL_BOUNCES: u32 = 32;

/// Which emitter each light path leaves, by systematic sampling of the
/// power CDF: path `i` of `n` draws `u_i = (i + U) / n`, with one offset
/// `U` per seed.
pub(crate) struct PathPlan<'e> {
    emitters: &'e [Emitter],
    n: u64,
    offset: f64,
}

impl<'e> PathPlan<'e> {
    pub(crate) fn new(emitters: &'e [Emitter], n: u64, seed: u64) -> Self {
        let bits = hash3(seed, streams::LIGHT_PATH, u64::MAX);
        PathPlan {
            emitters,
            n: n.max(1),
            offset: (bits >> 11) as f64 / (1u64 << 53) as f64,
        }
    }

    /// The emitter path `i` leaves (non-decreasing in `i`).
    fn emitter(&self, i: u64) -> usize {
        let u = ((i as f64 + self.offset) / self.n as f64) as f32;
        sample_emitter(
            self.emitters,
            u.min(lls_core::sampling::ONE_MINUS_EPSILON_F32),
        )
    }

    /// The emitter path `i` leaves and the path's rank among its paths.
    fn emitter_and_rank(&self, i: u64) -> (usize, u64) {
        let e = self.emitter(i);
        // The first path of emitter e: paths are in CDF order.
        let (mut lo, mut hi) = (0u64, i);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.emitter(mid) < e {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        (e, i - lo)
    }
}

/// The per-path sample source: the emitter's Sobol points at the path's
/// rank, then a counter-based stream keyed by the path index.
struct PathSampler {
    sobol: OwenSobol,
    rng: Rng,
}

impl PathSampler {
    fn new(index: u64, seed: u64, emitter: usize, rank: u64) -> Self {
        PathSampler {
            sobol: OwenSobol::new(hash3(seed, streams::LIGHT_PATH, emitter as u64), rank),
            rng: Rng::new(seed, streams::LIGHT_PATH, index),
        }
    }

    /// The point on the emitter and the direction leaving it, stratified
    /// together: which of a light's paths get through an opening (a
    /// window, a door) depends on both at once, and with the two pairs
    /// stratified only one by one the share that does varied by several
    /// percent between VPL sets.
    fn point_and_leave(&self) -> ((f32, f32), (f32, f32)) {
        let [a, b, c, d] = self.sobol.quad(0);
        ((a, b), (c, d))
    }

    /// Bounce `b`'s roulette draw and direction.
    fn bounce(&mut self, b: u32) -> (f32, (f32, f32)) {
        if b < SOBOL_BOUNCES {
            (self.sobol.pair(2 + 2 * b).0, self.sobol.pair(3 + 2 * b))
        } else {
            let r = self.rng.next_f32();
            (r, (self.rng.next_f32(), self.rng.next_f32()))
        }
    }
}

/// Generates the VPLs of `params.light_paths` light paths (1 if `None`: the
/// bake resolves it first), in Morton order
/// of position ([`lightsets::spatial_order`]): consecutive VPLs are close in
/// space, which the light-set classification relies on, and so are
/// consecutive entries of every light set (sorted by VPL index), which lets
/// render's systematic sampling stratify them over space.
pub fn generate(
    scene: &Scene,
    emitters: &[Emitter],
    tracer: &Tracer,
    params: &BakeParams,
    progress: &dyn Progress,
) -> Vec<Vpl> {
    let n = params.light_paths.unwrap_or(1);
    progress.phase("vpls", n);
    let chunk = 4096u64;
    let chunks: Vec<Vec<Vpl>> = (0..n.div_ceil(chunk))
        .into_par_iter()
        .map(|c| {
            let mut out = Vec::new();
            let end = ((c + 1) * chunk).min(n);
            for i in c * chunk..end {
                trace_path(scene, emitters, tracer, params, i, &mut out);
            }
            progress.tick(end - c * chunk);
            out
        })
        .collect();
    progress.done();
    let vpls = chunks.concat();
    lightsets::spatial_order(&vpls)
        .into_iter()
        .map(|i| vpls[i as usize])
        .collect()
}

fn scale(c: [f32; 3], s: f32) -> [f32; 3] {
    [c[0] * s, c[1] * s, c[2] * s]
}

fn mul(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

/// Appends the VPLs of light path `i` to `out`.
pub(crate) fn trace_path(
    scene: &Scene,
    emitters: &[Emitter],
    tracer: &Tracer,
    params: &BakeParams,
    i: u64,
    out: &mut Vec<Vpl>,
) {
    if emitters.is_empty() {
        return;
    }
    let paths = params.light_paths.unwrap_or(1);
    let (e, rank) = PathPlan::new(emitters, paths, params.seed).emitter_and_rank(i);
    let mut s = PathSampler::new(i, params.seed, e, rank);
    let em = &emitters[e];
    let total_power: f32 = emitters.iter().map(|e| e.power).sum();
    let p_e = em.power / total_power;
    if !(p_e > 0.0) {
        return;
    }
    let tri_index = em.triangle;
    let tri = &scene.triangles[tri_index as usize];
    let ((u1, u2), leave) = s.point_and_leave();
    let (b0, b1, b2) = uniform_triangle(u1, u2);
    let sp = SurfacePoint::from_barycentric(tri, tri_index, b0, b1, b2);
    let ke = scene.material_of(tri_index).ke;
    let flux = scale(ke, PI * em.area / (p_e * paths as f32));
    if !flux.iter().all(|c| c.is_finite()) {
        return;
    }
    out.push(Vpl {
        pos: sp.p.to_array(),
        pos_err: sp.p_err.to_array(),
        normal: sp.ng.to_array(),
        flux,
        kind: VPL_ON_LIGHT,
        triangle: tri_index,
    });

    // Leave the light with a cosine lobe about its front normal: the power
    // carried is the VPL's flux (cosine sampling cancels the lobe).
    let mut beta = flux;
    let light_lum = luminance(flux);
    let mut n = sp.ng;
    let mut dir = local_to_world(n, cosine_hemisphere(leave.0, leave.1));
    let mut origin = offset_ray_origin(sp.p, sp.p_err, n, dir);
    for bounce in 0..params.max_bounces {
        let Some(hit) = tracer.closest_hit(origin, dir, f32::INFINITY) else {
            break;
        };
        let p = hit.point;
        n = if p.ng.dot(dir) > 0.0 { -p.ng } else { p.ng };
        let kd = scene.material_of(p.triangle).kd;
        let vflux = mul(beta, kd);
        if !(luminance(vflux) > 0.0) || !vflux.iter().all(|c| c.is_finite()) {
            break;
        }
        out.push(Vpl {
            pos: p.p.to_array(),
            pos_err: p.p_err.to_array(),
            normal: n.to_array(),
            flux: vflux,
            kind: VPL_ON_REFLECTOR,
            triangle: p.triangle,
        });
        if bounce + 1 == params.max_bounces {
            break;
        }
        // Russian roulette on the throughput: a path goes on surely while
        // its VPLs carry at least ROULETTE_THROUGHPUT of the light's flux,
        // then with probability q, its survivors carrying beta * Kd / q (at
        // that share). Roulette on the albedo from the first bounce makes
        // the number of VPLs a light's paths leave, and so the light a
        // room receives, vary by tens of percent between VPL sets.
        let mut q = (luminance(vflux) / (ROULETTE_THROUGHPUT * light_lum)).min(1.0);
        if bounce + 1 >= DEEP_BOUNCES {
            q = q.min(DEEP_SURVIVAL);
        }
        let (r, (u1, u2)) = s.bounce(bounce);
        if r >= q {
            break;
        }
        beta = scale(vflux, 1.0 / q);
        dir = local_to_world(n, cosine_hemisphere(u1, u2));
        origin = offset_ray_origin(p.p, p.p_err, n, dir);
    }
}

/// Turns a local direction (z up) into world space about unit normal `n`.
pub fn local_to_world(n: Vec3, l: Vec3) -> Vec3 {
    let (t, b) = orthonormal_basis(n);
    (t * l.x + b * l.y + n * l.z).normalize()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use lls_core::bvh::build_bvh;
    use lls_core::records::{Material, Triangle};

    /// The quad `a b c d` as two triangles, `a b c` and `a c d`.
    fn quad(a: [f32; 3], b: [f32; 3], c: [f32; 3], d: [f32; 3]) -> [Triangle; 2] {
        [Triangle { v: [a, b, c] }, Triangle { v: [a, c, d] }]
    }

    /// A closed unit cube room, faces inward, with a given albedo, and an
    /// emitter quad on the ceiling.
    pub(crate) fn furnace_box(kd: f32, ke: f32) -> Scene {
        let mut tris = Vec::new();
        let mut mats = Vec::new();
        // Inward-facing faces of [0,1]^3.
        let faces = [
            quad([0., 0., 0.], [1., 0., 0.], [1., 0., 1.], [0., 0., 1.]), // floor, +y? check below
            quad([0., 1., 0.], [0., 1., 1.], [1., 1., 1.], [1., 1., 0.]),
            quad([0., 0., 0.], [0., 0., 1.], [0., 1., 1.], [0., 1., 0.]),
            quad([1., 0., 0.], [1., 1., 0.], [1., 1., 1.], [1., 0., 1.]),
            quad([0., 0., 0.], [0., 1., 0.], [1., 1., 0.], [1., 0., 0.]),
            quad([0., 0., 1.], [1., 0., 1.], [1., 1., 1.], [0., 1., 1.]),
        ];
        for f in faces {
            for t in f {
                // Orient inward: the normal must point toward the centre.
                let v = t.v.map(Vec3::from);
                let ng = (v[1] - v[0]).cross(v[2] - v[0]);
                let c = (v[0] + v[1] + v[2]) / 3.0;
                let t = if ng.dot(Vec3::splat(0.5) - c) > 0.0 {
                    t
                } else {
                    Triangle {
                        v: [t.v[0], t.v[2], t.v[1]],
                    }
                };
                tris.push(t);
                mats.push(0);
            }
        }
        Scene {
            triangles: tris,
            tri_material: mats,
            materials: vec![Material {
                kd: [kd; 3],
                ke: [ke; 3],
            }],
            material_names: vec!["m".into()],
        }
    }

    /// The VPLs of `params` in [`furnace_box`]`(kd, 1.0)`.
    fn furnace_vpls(kd: f32, params: &BakeParams) -> Vec<Vpl> {
        let scene = furnace_box(kd, 1.0);
        let emitters = scene.emitters();
        let bvh = build_bvh(&scene.triangles);
        let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles).unwrap();
        generate(&scene, &emitters, &tracer, params, &crate::progress::Silent)
    }

    /// The red flux of the VPLs of `kind`, summed.
    fn flux_of(vpls: &[Vpl], kind: u32) -> f64 {
        vpls.iter()
            .filter(|v| v.kind == kind)
            .map(|v| f64::from(v.flux[0]))
            .sum()
    }

    #[test]
    fn furnace_flux_is_conserved() {
        // In a closed box where every surface emits Ke and reflects Kd, the
        // VPL flux per bounce is the emitted power times Kd^k, so the total
        // is power * 1/(1-Kd) in expectation.
        let kd = 0.5;
        let params = BakeParams {
            light_paths: Some(20000),
            max_bounces: 64,
            ..BakeParams::default()
        };
        let vpls = furnace_vpls(kd, &params);
        let emitted = flux_of(&vpls, VPL_ON_LIGHT);
        let total_area = 6.0;
        let power = std::f64::consts::PI * total_area;
        assert!((emitted / power - 1.0).abs() < 1e-3, "emitted {emitted}");
        let reflected = flux_of(&vpls, VPL_ON_REFLECTOR);
        let kd = f64::from(kd);
        let expect = power * kd / (1.0 - kd);
        assert!(
            (reflected / expect - 1.0).abs() < 0.03,
            "reflected {reflected} expected {expect}"
        );
        // Reflector VPLs face into the box.
        for v in &vpls {
            let n = Vec3::from(v.normal);
            let p = Vec3::from(v.pos);
            assert!(n.dot(Vec3::splat(0.5) - p) > 0.0);
        }
    }

    #[test]
    fn paths_in_a_nearly_white_furnace_are_not_cut_short() {
        // Kd = 0.95: the VPLs carry power * Kd / (1 - Kd) in all, most of
        // it past 16 bounces (0.95^16 = 44 % of it). The default bake's
        // paths reach it; a cut at 16 bounces falls 44 % short.
        let kd = 0.95;
        let reflected = |max_bounces: u32| {
            let params = BakeParams {
                light_paths: Some(20000),
                max_bounces,
                ..BakeParams::default()
            };
            flux_of(&furnace_vpls(kd, &params), VPL_ON_REFLECTOR)
        };
        let power = std::f64::consts::PI * 6.0;
        let expect = power * f64::from(kd) / (1.0 - f64::from(kd));
        let full = reflected(BakeParams::default().max_bounces);
        assert!(
            (full / expect - 1.0).abs() < 0.03,
            "reflected {full} expected {expect}"
        );
        let cut = reflected(16);
        assert!(cut / expect < 0.6, "cut at 16: {cut} of {expect}");
    }

    #[test]
    fn same_seed_same_vpls_other_seed_differs() {
        let scene = furnace_box(0.5, 1.0);
        let emitters = scene.emitters();
        let bvh = build_bvh(&scene.triangles);
        let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles).unwrap();
        let p1 = BakeParams {
            light_paths: Some(300),
            ..BakeParams::default()
        };
        let a = generate(&scene, &emitters, &tracer, &p1, &crate::progress::Silent);
        let b = generate(&scene, &emitters, &tracer, &p1, &crate::progress::Silent);
        assert_eq!(a, b);
        // In the order the light-set classification relies on.
        assert!(lightsets::in_spatial_order(&a));
        let p2 = BakeParams { seed: 2, ..p1 };
        let c = generate(&scene, &emitters, &tracer, &p2, &crate::progress::Silent);
        assert_ne!(a, c);
    }

    /// How many of `paths` light paths from a 4 m square light 3 m from a
    /// wall go through a 2 m square window in it (the VPLs they leave on a
    /// reflector behind it; the wall absorbs): one count per seed.
    fn through_window(paths: u64, seeds: std::ops::Range<u64>) -> Vec<f64> {
        let mut triangles = Vec::new();
        let mut tri_material = Vec::new();
        let mut add = |q: [Triangle; 2], m: u32| {
            triangles.extend(q);
            tri_material.extend([m, m]);
        };
        // The light at z = 0, its front side toward +z.
        add(
            quad([-2., -2., 0.], [2., -2., 0.], [2., 2., 0.], [-2., 2., 0.]),
            0,
        );
        // The wall at z = 3 around the window |x|, |y| < 1, black.
        let (w, h) = (1.0f32, 20f32);
        add(
            quad([-h, -h, 3.], [h, -h, 3.], [h, -w, 3.], [-h, -w, 3.]),
            1,
        );
        add(quad([-h, w, 3.], [h, w, 3.], [h, h, 3.], [-h, h, 3.]), 1);
        add(
            quad([-h, -w, 3.], [-w, -w, 3.], [-w, w, 3.], [-h, w, 3.]),
            1,
        );
        add(quad([w, -w, 3.], [h, -w, 3.], [h, w, 3.], [w, w, 3.]), 1);
        // What the window's paths reach, at z = 4.
        add(quad([-h, -h, 4.], [h, -h, 4.], [h, h, 4.], [-h, h, 4.]), 2);
        let scene = Scene {
            triangles,
            tri_material,
            materials: vec![
                Material {
                    kd: [0.0; 3],
                    ke: [1.0; 3],
                },
                Material {
                    kd: [0.0; 3],
                    ke: [0.0; 3],
                },
                Material {
                    kd: [1.0; 3],
                    ke: [0.0; 3],
                },
            ],
            material_names: vec!["light".into(), "wall".into(), "back".into()],
        };
        let emitters = scene.emitters();
        let bvh = build_bvh(&scene.triangles);
        let tracer = Tracer::new(&bvh.nodes, &bvh.packs, &scene.triangles).unwrap();
        seeds
            .map(|seed| {
                let params = BakeParams {
                    light_paths: Some(paths),
                    max_bounces: 1,
                    seed,
                    ..BakeParams::default()
                };
                let vpls = generate(
                    &scene,
                    &emitters,
                    &tracer,
                    &params,
                    &crate::progress::Silent,
                );
                vpls.iter().filter(|v| v.kind == VPL_ON_REFLECTOR).count() as f64
            })
            .collect()
    }

    #[test]
    fn the_paths_through_a_window_vary_little_between_vpl_sets() {
        // Whether a path gets through depends on where it leaves the light
        // and in which direction at once. With the two stratified jointly
        // (one 4D point), the count varies far less between seeds than
        // with independent samples: binomial, sqrt(n p (1 - p)). Measured
        // over 24 seeds: sd 7.4 against the binomial 17.8 (the point and
        // the direction as two pairs, each stratified alone: 17.6).
        let n = 4096u64;
        let counts = through_window(n, 0..24);
        let mean = counts.iter().sum::<f64>() / counts.len() as f64;
        let var =
            counts.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (counts.len() - 1) as f64;
        let p = mean / n as f64;
        let binomial = (n as f64 * p * (1.0 - p)).sqrt();
        assert!(p > 0.002 && p < 0.2, "{p}");
        assert!(
            var.sqrt() < 0.5 * binomial,
            "sd {} against binomial {binomial} (mean {mean})",
            var.sqrt()
        );
    }
}
