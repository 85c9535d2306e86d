//! Random inputs for lls-core's unit tests, drawn from the project's
//! counter-based [`Rng`] (one generator for the whole crate: tests build it
//! with `Rng::new(seed, 0, 0)`), plus the few shapes they need.

use glam::Vec3;

use crate::sampling::{Rng, uniform_sphere};

/// Shapes drawn from an [`Rng`].
pub(crate) trait Draws {
    /// Uniform in `[a, b)`.
    fn range(&mut self, a: f32, b: f32) -> f32;
    /// A point with each coordinate uniform in `[a, b)`.
    fn vec(&mut self, a: f32, b: f32) -> Vec3;
    /// A uniformly distributed unit vector.
    fn dir(&mut self) -> Vec3;
}

impl Draws for Rng {
    fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * self.next_f32()
    }

    fn vec(&mut self, a: f32, b: f32) -> Vec3 {
        let x = self.range(a, b);
        let y = self.range(a, b);
        let z = self.range(a, b);
        Vec3::new(x, y, z)
    }

    fn dir(&mut self) -> Vec3 {
        let u1 = self.next_f32();
        let u2 = self.next_f32();
        uniform_sphere(u1, u2)
    }
}
