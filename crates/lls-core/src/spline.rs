//! The uniform Catmull–Rom spline of camera walkthroughs, one definition for
//! the renderer (`f32`, `lls-render`'s `walk.rs`) and the scene generators
//! that check the paths it will follow (`f64`, `lls-scenes`' `view.rs`).

use std::ops::{Add, Mul, Sub};

/// Uniform Catmull–Rom between `b` (`s = 0`) and `c` (`s = 1`), with `a`
/// and `d` the neighbouring control points:
/// `0.5 (2b + (c - a) s + (2a - 5b + 4c - d) s^2 + (3b - a - 3c + d) s^3)`,
/// evaluated in exactly this order (left to right, no fused operations), so
/// that the result is the same bits in every caller.
#[inline]
pub fn catmull_rom<T>(a: T, b: T, c: T, d: T, s: T) -> T
where
    T: Copy + Add<Output = T> + Sub<Output = T> + Mul<Output = T> + From<f32>,
{
    let k = |x: f32| T::from(x);
    let s2 = s * s;
    let s3 = s2 * s;
    k(0.5)
        * (k(2.0) * b
            + (c - a) * s
            + (k(2.0) * a - k(5.0) * b + k(4.0) * c - d) * s2
            + (k(3.0) * b - a - k(3.0) * c + d) * s3)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two definitions this one replaced, verbatim.
    fn reference_f32(a: f32, b: f32, c: f32, d: f32, s: f32) -> f32 {
        let s2 = s * s;
        let s3 = s2 * s;
        0.5 * (2.0 * b
            + (c - a) * s
            + (2.0 * a - 5.0 * b + 4.0 * c - d) * s2
            + (3.0 * b - a - 3.0 * c + d) * s3)
    }

    fn reference_f64(a: f64, b: f64, c: f64, d: f64, s: f64) -> f64 {
        let s2 = s * s;
        let s3 = s2 * s;
        0.5 * (2.0 * b
            + (c - a) * s
            + (2.0 * a - 5.0 * b + 4.0 * c - d) * s2
            + (3.0 * b - a - 3.0 * c + d) * s3)
    }

    #[test]
    fn passes_through_the_middle_points_and_matches_the_old_bits() {
        assert_eq!(catmull_rom(0.0f32, 1.0, 3.0, 4.0, 0.0), 1.0);
        assert_eq!(catmull_rom(0.0f32, 1.0, 3.0, 4.0, 1.0), 3.0);
        assert_eq!(catmull_rom(0.0f64, 1.0, 3.0, 4.0, 1.0), 3.0);
        let mut rng = crate::sampling::Rng::new(1, 2, 3);
        for _ in 0..100_000 {
            let v: [f64; 5] = std::array::from_fn(|_| (rng.next_f64() - 0.5) * 2e3);
            let s = rng.next_f64();
            let w = v.map(|x| x as f32);
            assert_eq!(
                catmull_rom(w[0], w[1], w[2], w[3], s as f32).to_bits(),
                reference_f32(w[0], w[1], w[2], w[3], s as f32).to_bits()
            );
            assert_eq!(
                catmull_rom(v[0], v[1], v[2], v[3], s).to_bits(),
                reference_f64(v[0], v[1], v[2], v[3], s).to_bits()
            );
        }
    }
}
