//! The scene model: a triangle soup with one diffuse material per triangle,
//! and the power distribution over its emitting triangles.

use glam::{DVec3, Vec3};

pub use crate::records::{Emitter, Material, Triangle};

/// Rec. 709 luminance `0.2126 r + 0.7152 g + 0.0722 b` of a linear RGB colour.
#[inline]
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// Twice the area vector `(v1 - v0) x (v2 - v0)` of a triangle, in `f64`.
fn cross_f64(t: &Triangle) -> DVec3 {
    let p0 = Vec3::from(t.v[0]).as_dvec3();
    let p1 = Vec3::from(t.v[1]).as_dvec3();
    let p2 = Vec3::from(t.v[2]).as_dvec3();
    (p1 - p0).cross(p2 - p0)
}

/// Area of a triangle (computed in `f64`, rounded to `f32`).
pub fn triangle_area(t: &Triangle) -> f32 {
    (0.5 * cross_f64(t).length()) as f32
}

/// Unit geometric normal `normalize((v1 - v0) x (v2 - v0))` (computed in
/// `f64`), or the zero vector for a degenerate (zero-area) triangle.
pub fn triangle_normal(t: &Triangle) -> Vec3 {
    let c = cross_f64(t);
    let len = c.length();
    if len > 0.0 && len.is_finite() {
        (c / len).as_vec3()
    } else {
        Vec3::ZERO
    }
}

/// The reflectance of a material that names none: a face without a
/// (known) material, a material without `Kd`. 0.8 grey, the default of the
/// reference renderer (`../shared/reference/mitsuba/ref_render.py`, its
/// `--default-kd`; Blender's too), so that a scene with a missing MTL file
/// or a misspelt `usemtl` renders as it does there.
pub const DEFAULT_KD: [f32; 3] = [0.8, 0.8, 0.8];

/// The grey material used where a face names no (known) material.
pub const DEFAULT_MATERIAL: Material = Material {
    kd: DEFAULT_KD,
    ke: [0.0, 0.0, 0.0],
};

/// A loaded scene: triangles with a material index each.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// All triangles, in file order (faces fan-triangulated).
    pub triangles: Vec<Triangle>,
    /// Material index of each triangle (same length as `triangles`).
    pub tri_material: Vec<u32>,
    /// The materials.
    pub materials: Vec<Material>,
    /// Material names (same length as `materials`).
    pub material_names: Vec<String>,
}

impl Scene {
    /// Axis-aligned bounding box `(min, max)` of all vertices; `(0, 0)` for a
    /// scene without triangles.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        if self.triangles.is_empty() {
            return (Vec3::ZERO, Vec3::ZERO);
        }
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for t in &self.triangles {
            for v in t.v {
                let p = Vec3::from(v);
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        (lo, hi)
    }

    /// The emitting triangles: those whose material has `luminance(Ke) > 0`
    /// and whose area is positive, in triangle order, with
    /// `power = area * pi * luminance(Ke)` and an inclusive power CDF whose last
    /// entry is exactly 1. Empty if nothing emits.
    pub fn emitters(&self) -> Vec<Emitter> {
        let mut out = Vec::new();
        let mut powers = Vec::new();
        for (i, t) in self.triangles.iter().enumerate() {
            let lum = luminance(self.material_of(i as u32).ke);
            if !(lum > 0.0 && lum.is_finite()) {
                continue;
            }
            let area = 0.5 * cross_f64(t).length();
            let area_f32 = area as f32;
            if !(area_f32 > 0.0 && area_f32.is_finite()) {
                continue;
            }
            let power = area * std::f64::consts::PI * lum as f64;
            powers.push(power);
            out.push(Emitter {
                triangle: i as u32,
                area: area_f32,
                power: (power as f32).min(f32::MAX),
                cdf: 0.0,
            });
        }
        let total: f64 = powers.iter().sum();
        let mut acc = 0.0f64;
        for (e, p) in out.iter_mut().zip(&powers) {
            acc += p;
            e.cdf = ((acc / total) as f32).min(1.0);
        }
        if let Some(last) = out.last_mut() {
            last.cdf = 1.0;
        }
        out
    }

    /// The material of triangle `tri` ([`DEFAULT_MATERIAL`] if `tri` or its
    /// material index is out of range, which a loaded scene never has).
    pub fn material_of(&self, tri: u32) -> &Material {
        self.tri_material
            .get(tri as usize)
            .and_then(|&m| self.materials.get(m as usize))
            .unwrap_or(&DEFAULT_MATERIAL)
    }
}

/// Expected VPLs on lights that close an emitter group ([`emitter_groups`]).
pub const GROUP_VPLS: f64 = 16.0;

/// Largest extent of an emitter group (the diagonal of its triangles' box),
/// relative to the scene's bounding radius ([`emitter_groups`]).
pub const GROUP_EXTENT: f32 = 0.05;

/// The emitter groups of `emitters` (sorted by triangle, as
/// [`Scene::emitters`] makes them) for a bake of `light_paths` light paths
/// in a scene of bounding radius `radius`: the first emitter of each
/// group, groups being runs of consecutive emitters.
///
/// A cell's emitter table weighs what it learned from the VPLs on lights
/// (one per light path, drawn by power), so a table entry must cover
/// enough emitter power to hold some: where an emitter is a finely
/// tessellated mesh, most of its triangles hold no VPL, and a table per
/// triangle would leave them to the defensive share of the draws. A group
/// therefore gathers consecutive emitters (a mesh's triangles are mostly
/// stored next to their neighbours) until it holds [`GROUP_VPLS`] expected
/// VPLs (`light_paths` times its share of the power), but never spans more
/// than [`GROUP_EXTENT`] of `radius`, so that its triangles lie together.
/// An emitter that alone holds that many is a group of its own, which is
/// every emitter of a scene lit by a few large triangles.
pub fn emitter_groups(
    emitters: &[Emitter],
    triangles: &[crate::records::Triangle],
    light_paths: u64,
    radius: f32,
) -> Vec<u32> {
    let mut firsts = Vec::new();
    let max_extent2 = f64::from(GROUP_EXTENT * radius).powi(2);
    let paths = light_paths as f64;
    // The open group's expected VPLs and box.
    let mut expected = 0.0f64;
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for (i, e) in emitters.iter().enumerate() {
        let share = f64::from(cdf_step(emitters, i, |e| e.cdf));
        let (tlo, thi) =
            triangles
                .get(e.triangle as usize)
                .map_or((DVec3::ZERO, DVec3::ZERO), |t| {
                    let [a, b, c] = t.v.map(|v| Vec3::from(v).as_dvec3());
                    (a.min(b).min(c), a.max(b).max(c))
                });
        let (nlo, nhi) = (lo.min(tlo), hi.max(thi));
        let open = !firsts.is_empty()
            && expected < GROUP_VPLS
            && (nhi - nlo).length_squared() <= max_extent2;
        if open {
            expected += paths * share;
            (lo, hi) = (nlo, nhi);
        } else {
            firsts.push(i as u32);
            expected = paths * share;
            (lo, hi) = (tlo, thi);
        }
    }
    firsts
}

/// The group (index into `groups`, [`emitter_groups`]'s firsts) that holds
/// emitter `i`.
#[inline]
pub fn group_of(groups: &[u32], i: usize) -> usize {
    groups
        .partition_point(|&f| f as usize <= i)
        .saturating_sub(1)
}

/// The emitters of group `g` of `groups` (firsts) among `n` emitters.
#[inline]
pub fn group_range(groups: &[u32], g: usize, n: usize) -> std::ops::Range<usize> {
    let first = groups.get(g).map_or(n, |&f| f as usize).min(n);
    let end = groups.get(g + 1).map_or(n, |&f| f as usize).clamp(first, n);
    first..end
}

/// Picks an emitter in proportion to its power: the index of the first
/// emitter whose `cdf > u` (binary search), for `u` in `[0, 1)`.
///
/// Always in range for a non-empty slice (the last index for `u >= 1` or NaN
/// clamps to a valid one); returns 0 for an empty slice, which callers must
/// not index.
pub fn sample_emitter(emitters: &[Emitter], u: f32) -> usize {
    sample_cdf(emitters, u, |e| e.cdf)
}

/// The index `u` draws from `items` by their inclusive CDF `cdf` (the first
/// whose `cdf > u`, binary search); in range for a non-empty slice, 0 for
/// an empty one. [`sample_emitter`] is this over the emitters' power CDF.
pub fn sample_cdf<T>(items: &[T], u: f32, cdf: impl Fn(&T) -> f32) -> usize {
    let i = items.partition_point(|e| cdf(e) <= u);
    i.min(items.len().saturating_sub(1))
}

/// Probability that [`sample_cdf`] draws item `i`: the step of the
/// inclusive CDF there (0 out of range), so densities match the sampling
/// exactly.
pub fn cdf_step<T>(items: &[T], i: usize, cdf: impl Fn(&T) -> f32) -> f32 {
    let hi = items.get(i).map_or(0.0, &cdf);
    let lo = match i.checked_sub(1) {
        Some(j) => items.get(j).map_or(0.0, &cdf),
        None => 0.0,
    };
    (hi - lo).max(0.0)
}

/// The index of the emitter on triangle `tri` in `emitters` (sorted by
/// triangle, as [`Scene::emitters`] makes them), if that triangle emits.
pub fn emitter_of_triangle(emitters: &[Emitter], tri: u32) -> Option<usize> {
    let i = emitters.partition_point(|e| e.triangle < tri);
    emitters
        .get(i)
        .is_some_and(|e| e.triangle == tri)
        .then_some(i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{ONE_MINUS_EPSILON_F32, Rng};

    fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Triangle {
        Triangle { v: [a, b, c] }
    }

    /// Emitters of equal power on `tris` (sorted by triangle, as
    /// `Scene::emitters` makes them).
    fn equal_emitters(n: usize) -> Vec<Emitter> {
        (0..n)
            .map(|i| Emitter {
                triangle: i as u32,
                area: 1.0,
                power: 1.0,
                cdf: if i + 1 == n {
                    1.0
                } else {
                    (i + 1) as f32 / n as f32
                },
            })
            .collect()
    }

    #[test]
    fn emitter_groups_gather_small_neighbours_and_keep_large_ones_apart() {
        // A strip of 1000 small triangles side by side (0.01 wide), then
        // one far away.
        let mut tris: Vec<Triangle> = (0..1000)
            .map(|i| {
                let x = i as f32 * 0.01;
                tri([x, 0.0, 0.0], [x + 0.01, 0.0, 0.0], [x, 0.01, 0.0])
            })
            .collect();
        tris.push(tri([50.0, 0.0, 0.0], [50.01, 0.0, 0.0], [50.0, 0.01, 0.0]));
        let emitters = equal_emitters(tris.len());
        let radius = 100.0;
        // Many light paths: every emitter expects 17, a group each.
        let lone = emitter_groups(&emitters, &tris, 17 * 1001, radius);
        assert_eq!(lone, (0..1001).collect::<Vec<u32>>());
        // 8.5 expected a triangle: pairs, each with 17.
        let pairs = emitter_groups(&emitters, &tris, 8508, radius);
        assert_eq!(pairs.len(), 501);
        assert!(pairs.iter().enumerate().all(|(g, &f)| f == 2 * g as u32));
        // Few paths: groups grow until the extent limit (0.05 of the
        // radius, 5.0 here: about 500 triangles of the strip), and the far
        // triangle is never joined to the strip.
        let few = emitter_groups(&emitters, &tris, 10, radius);
        assert_eq!(few[0], 0);
        assert!(few.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(*few.last().unwrap(), 1000, "{few:?}");
        assert!(few.len() >= 3, "{few:?}");
        for w in few.windows(2) {
            let (lo, hi) = (w[0] as usize, w[1] as usize - 1);
            let span = tris[hi].v[1][0] - tris[lo].v[0][0];
            assert!(span <= 0.05 * radius + 1e-3, "{lo}..={hi}: {span}");
        }
        // Every emitter in exactly the group whose range holds it.
        for groups in [&lone, &pairs, &few] {
            for i in 0..emitters.len() {
                let g = group_of(groups, i);
                assert!(group_range(groups, g, emitters.len()).contains(&i));
            }
            let total: usize = (0..groups.len())
                .map(|g| group_range(groups, g, emitters.len()).len())
                .sum();
            assert_eq!(total, emitters.len());
        }
        assert!(emitter_groups(&[], &tris, 100, radius).is_empty());
    }

    #[test]
    fn luminance_weights() {
        assert_eq!(luminance([1.0, 0.0, 0.0]), 0.2126);
        assert_eq!(luminance([0.0, 1.0, 0.0]), 0.7152);
        assert_eq!(luminance([0.0, 0.0, 1.0]), 0.0722);
        assert!((luminance([1.0, 1.0, 1.0]) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn area_and_normal() {
        let t = tri([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0]);
        assert_eq!(triangle_area(&t), 3.0);
        assert_eq!(triangle_normal(&t), Vec3::Z);
        // Reversed winding flips the normal.
        let r = tri(t.v[0], t.v[2], t.v[1]);
        assert_eq!(triangle_normal(&r), -Vec3::Z);
        // Degenerate: repeated vertex and collinear points.
        let d = tri([1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [2.0, 0.0, 0.0]);
        assert_eq!(triangle_area(&d), 0.0);
        assert_eq!(triangle_normal(&d), Vec3::ZERO);
        let c = tri([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]);
        assert_eq!(triangle_normal(&c), Vec3::ZERO);
        // A tiny triangle keeps a unit normal.
        let s = tri([0.0, 0.0, 0.0], [1e-20, 0.0, 0.0], [0.0, 1e-20, 0.0]);
        assert!((triangle_normal(&s) - Vec3::Z).length() < 1e-6);
    }

    fn scene_with_lights() -> Scene {
        let mut s = Scene {
            materials: vec![
                Material {
                    kd: [0.5; 3],
                    ke: [0.0; 3],
                },
                Material {
                    kd: [0.5; 3],
                    ke: [1.0, 1.0, 1.0],
                },
                Material {
                    kd: [0.5; 3],
                    ke: [3.0, 3.0, 3.0],
                },
            ],
            material_names: vec!["grey".into(), "l1".into(), "l3".into()],
            ..Default::default()
        };
        let unit = tri([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let big = tri([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]);
        let degenerate = tri([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]);
        for (t, m) in [(unit, 0), (unit, 1), (big, 2), (degenerate, 1), (big, 1)] {
            s.triangles.push(t);
            s.tri_material.push(m);
        }
        s
    }

    #[test]
    fn emitter_powers_and_cdf() {
        let s = scene_with_lights();
        let e = s.emitters();
        let tris: Vec<u32> = e.iter().map(|e| e.triangle).collect();
        assert_eq!(tris, vec![1, 2, 4]);
        let pi = std::f32::consts::PI;
        let lum1 = luminance([1.0; 3]);
        let lum3 = luminance([3.0; 3]);
        assert!((e[0].power - 0.5 * pi * lum1).abs() < 1e-5);
        assert!((e[1].power - 2.0 * pi * lum3).abs() < 1e-4);
        assert!((e[2].power - 2.0 * pi * lum1).abs() < 1e-5);
        // Brute-force CDF.
        let total: f32 = e.iter().map(|e| e.power).sum();
        let mut acc = 0.0;
        for x in &e {
            acc += x.power;
            assert!((x.cdf - acc / total).abs() < 1e-6);
        }
        assert_eq!(e.last().unwrap().cdf, 1.0);
        assert!(e.windows(2).all(|w| w[0].cdf <= w[1].cdf));
        assert_eq!(s.bounds(), (Vec3::ZERO, Vec3::new(2.0, 2.0, 0.0)));
    }

    #[test]
    fn no_emitters_is_empty() {
        let mut s = scene_with_lights();
        s.materials[1].ke = [0.0; 3];
        s.materials[2].ke = [0.0; 3];
        assert!(s.emitters().is_empty());
        assert_eq!(sample_emitter(&[], 0.5), 0);
        assert_eq!(Scene::default().bounds(), (Vec3::ZERO, Vec3::ZERO));
    }

    #[test]
    fn cdf_steps_and_triangle_lookup() {
        let e: Vec<Emitter> = [(2u32, 0.25f32), (5, 0.25), (9, 1.0)]
            .iter()
            .map(|&(triangle, cdf)| Emitter {
                triangle,
                cdf,
                ..Emitter::default()
            })
            .collect();
        let step = |i| cdf_step(&e, i, |e| e.cdf);
        assert_eq!((step(0), step(1), step(2), step(3)), (0.25, 0.0, 0.75, 0.0));
        // A zero step is never drawn.
        assert_eq!(sample_cdf(&e, 0.25, |e| e.cdf), 2);
        assert_eq!(emitter_of_triangle(&e, 5), Some(1));
        assert_eq!(emitter_of_triangle(&e, 9), Some(2));
        assert_eq!(emitter_of_triangle(&e, 4), None);
        assert_eq!(emitter_of_triangle(&e, 10), None);
        assert_eq!(emitter_of_triangle(&[], 0), None);
    }

    #[test]
    fn sample_emitter_in_range_and_proportional() {
        let s = scene_with_lights();
        let e = s.emitters();
        assert_eq!(sample_emitter(&e, 0.0), 0);
        assert_eq!(sample_emitter(&e, ONE_MINUS_EPSILON_F32), e.len() - 1);
        assert_eq!(sample_emitter(&e, 1.0), e.len() - 1);
        assert_eq!(sample_emitter(&e, f32::NAN), 0);
        assert_eq!(sample_emitter(&e, -1.0), 0);
        assert_eq!(sample_emitter(&e, e[0].cdf), 1);
        let mut counts = vec![0u64; e.len()];
        let mut rng = Rng::new(3, 0, 0);
        let n = 100_000;
        for _ in 0..n {
            counts[sample_emitter(&e, rng.next_f32())] += 1;
        }
        let total: f32 = e.iter().map(|e| e.power).sum();
        for (c, x) in counts.iter().zip(&e) {
            let expect = x.power / total;
            let got = *c as f32 / n as f32;
            assert!((got - expect).abs() < 0.01, "got {got} expected {expect}");
        }
        // A single emitter is always chosen.
        assert_eq!(sample_emitter(&e[..1], 0.999), 0);
    }

    #[test]
    fn material_of_out_of_range_is_default() {
        let s = scene_with_lights();
        assert_eq!(*s.material_of(2), s.materials[2]);
        assert_eq!(*s.material_of(99), DEFAULT_MATERIAL);
    }
}
