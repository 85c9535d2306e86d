//! Random inputs for the light-set modules' tests, from the project's
//! counter-based generator.

use super::occluders::Ball;
use crate::cells::SidePoint;
use glam::Vec3;
use lls_core::ray::SurfacePoint;
use lls_core::records::{VPL_ON_REFLECTOR, Vpl};
use lls_core::sampling::{Rng, uniform_sphere};

/// The generator of test `seed` (its own stream, far from the bake's).
pub fn rng(seed: u64) -> Rng {
    Rng::new(seed, 0x7e57, 0)
}

/// Uniform in `[lo, hi)`.
pub fn uniform(r: &mut Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * r.next_f32()
}

/// Uniform in the cube `[-scale, scale)^3`.
pub fn point(r: &mut Rng, scale: f32) -> Vec3 {
    Vec3::new(
        uniform(r, -scale, scale),
        uniform(r, -scale, scale),
        uniform(r, -scale, scale),
    )
}

/// A uniform unit vector.
pub fn direction(r: &mut Rng) -> Vec3 {
    uniform_sphere(r.next_f32(), r.next_f32())
}

/// A point of the ball `b`: mostly on its surface, where the extreme
/// segments between two balls start.
pub fn in_ball(r: &mut Rng, b: &Ball) -> Vec3 {
    let s = if r.next_f32() < 0.75 {
        1.0
    } else {
        r.next_f64().cbrt()
    };
    (b.center + direction(r).as_dvec3() * (b.radius * s)).as_vec3()
}

/// Largest coordinate magnitude of the points of the balls `a` and `b`
/// (the `scale` the ball-to-ball tests take).
pub fn scale(a: &Ball, b: &Ball) -> f64 {
    (a.center.abs().max_element() + a.radius).max(b.center.abs().max_element() + b.radius)
}

/// A VPL at a uniform point of the cube `[-scale, scale)^3`, with a uniform
/// normal and an error bound of the size of a few ulps of `scale`.
pub fn random_vpl(r: &mut Rng, scale: f32) -> Vpl {
    let pos = point(r, scale);
    Vpl {
        pos: pos.to_array(),
        pos_err: Vec3::splat(scale * 1e-6 * r.next_f32()).to_array(),
        normal: direction(r).to_array(),
        flux: [1.0; 3],
        kind: VPL_ON_REFLECTOR,
        triangle: 0,
    }
}

/// A sample point at `p` (exact, on triangle 0) seen from the side `n`.
pub fn side_point(p: Vec3, n: Vec3) -> SidePoint {
    SidePoint {
        point: SurfacePoint {
            p,
            p_err: Vec3::ZERO,
            ng: n,
            triangle: 0,
        },
        normal: n,
    }
}
