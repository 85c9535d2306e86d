//! # lls-scenes
//!
//! Deterministic generators for the project's test scenes, written as
//! Wavefront OBJ + MTL text with `Kd` (diffuse reflectance) and `Ke`
//! (one-sided emitted radiance from the front face, the side from which the
//! vertices wind counter-clockwise). Y is up.
//!
//! - [`office`]: `office-floor`, a high-occlusion, many-light interior: a grid
//!   of rooms joined by doorways, furniture, and one area light per room.
//! - [`sibenik`]: `sibenik-lights`, the public Sibenik cathedral with a row
//!   of small emitting fixtures added in the nave.
//! - [`sponza`]: `sponza-lights`, the public Dabrovic Sponza atrium (geometry
//!   only) with a stone material and light fixtures under its arcades.
//! - [`source`]: an original scene read as text and parsed for the checks.
//! - [`mesh`]: the indexed mesh builder (integer millimetre vertices, shared
//!   at edges, faces oriented towards a required normal).
//! - [`view`]: camera and walkthrough JSON, and the renderer's Catmull-Rom
//!   interpolation for checking paths.
//! - [`geom`]: small exact-enough geometric predicates used by the checks.
//!
//! Every generator is a pure function of its parameters: the same parameters
//! give the same bytes. Randomness is counter-based ([`hash`]).
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod geom;
pub mod mesh;
pub mod office;
pub mod sibenik;
pub mod source;
pub mod sponza;
pub mod view;

use std::path::{Path, PathBuf};

/// Why a scene could not be generated. The message is one line naming the
/// file, line or parameter at fault.
#[derive(Debug, thiserror::Error)]
pub enum GenError {
    /// An input file could not be read.
    #[error("{}: cannot read: {message}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// An output file or folder could not be written.
    #[error("{}: cannot write: {message}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// An input OBJ/MTL statement is malformed.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Line (1-based).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A generator parameter is out of range.
    #[error("parameter `{key}`: {message}")]
    Param {
        /// The parameter.
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A generated element (light, camera, path) collides with the geometry.
    #[error("{what}: {message}")]
    Placement {
        /// The element.
        what: String,
        /// What is wrong.
        message: String,
    },
}

/// A counter-based 64-bit hash of `(seed, stream, index)` (SplitMix64
/// finaliser over a mixed key): the only source of randomness.
pub fn hash(seed: u64, stream: u64, index: u64) -> u64 {
    let mut x = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03))
        .wrapping_add(index.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7))
        .wrapping_add(0x632B_E59B_D9B4_E019);
    for _ in 0..2 {
        x ^= x >> 30;
        x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x ^= x >> 27;
        x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^= x >> 31;
    }
    x
}

/// A uniform number in `[0, 1)` from [`hash`].
pub fn uniform(seed: u64, stream: u64, index: u64) -> f64 {
    (hash(seed, stream, index) >> 11) as f64 / (1u64 << 53) as f64
}

/// Writes `text` to `dir/name`, creating `dir` if needed.
pub fn write_file(dir: &Path, name: &str, text: &[u8]) -> Result<(), GenError> {
    std::fs::create_dir_all(dir).map_err(|e| GenError::Write {
        path: dir.to_owned(),
        message: e.to_string(),
    })?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| GenError::Write {
        path,
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_is_a_function_of_its_counters() {
        assert_eq!(hash(1, 2, 3), hash(1, 2, 3));
        assert_ne!(hash(1, 2, 3), hash(1, 2, 4));
        assert_ne!(hash(1, 2, 3), hash(1, 3, 3));
        assert_ne!(hash(1, 2, 3), hash(2, 2, 3));
        // Roughly uniform: the mean of many draws is near 1/2.
        let n = 10_000;
        let mean: f64 = (0..n).map(|i| uniform(7, 0, i)).sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.02, "{mean}");
        assert!((0..n).all(|i| (0.0..1.0).contains(&uniform(7, 1, i))));
    }
}
