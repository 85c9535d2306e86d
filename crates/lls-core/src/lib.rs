//! # lls-core
//!
//! The ground floor of lls: everything both stages (`bake` and `render`) need
//! and nothing either owns alone.
//!
//! - [`baked`]: [`baked::Baked`], one borrowed view of everything a bake
//!   produces, which the cache writes and hands back and render shades from.
//! - [`records`]: the plain-data (`#[repr(C)]`, [`bytemuck::Pod`]) records that
//!   the cache stores and that render reads in place from the mapped file.
//! - [`scene`] and [`obj`]: the scene model (triangles, diffuse `Kd`, one-sided
//!   `Ke` emission) and a validating Wavefront OBJ/MTL loader.
//! - [`ray`] and [`bvh`]: watertight ray–triangle intersection, floating-point
//!   error bounds and robust ray spawning, and closest-hit / occlusion
//!   queries over an 8-wide BVH that can live in borrowed (mapped) memory.
//! - [`cells`]: the flat kd-tree over surface sampling points and the side-
//!   and normal-aware cell lookup shared by bake and render.
//! - [`light`]: the VPL geometry term and facing test, one definition for
//!   bake and render.
//! - [`camera`]: the camera JSON format and pinhole ray generation.
//! - [`image`]: linear RGB images, EXR and PNG output, error metrics.
//! - [`sampling`]: counter-based random numbers, Halton sequences, warps.
//! - [`spline`]: the Catmull–Rom interpolation of camera walkthroughs.
//! - [`shard`]: the plain-data records of a sharded bake's partial files
//!   (one shard's first-pass light sets).
//! - [`report`]: one-line error reports for the binaries.
//! - [`progress`]: the interface long work reports its progress to.
#![deny(missing_docs)]
#![forbid(unsafe_code)]

pub mod baked;
pub mod bvh;
pub mod camera;
pub mod cells;
pub mod far;
pub mod image;
pub mod light;
pub mod obj;
pub mod progress;
pub mod ray;
pub mod records;
pub mod report;
pub mod sampling;
pub mod scene;
pub mod shard;
pub mod spline;
#[cfg(test)]
mod test_draws;

pub use glam::Vec3;
