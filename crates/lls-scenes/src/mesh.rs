//! An indexed triangle mesh with integer millimetre vertices.
//!
//! Vertices are deduplicated by exact position, so faces built from the same
//! corner points share vertices and meet without cracks. Every face is given
//! with the normal its front side must have; the builder winds it
//! counter-clockwise as seen from that side, so orientation cannot be got
//! wrong by hand.

use std::collections::HashMap;
use std::fmt::Write as _;

/// A point in integer millimetres.
pub type P = [i64; 3];

/// A diffuse material with optional one-sided emission.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// The `newmtl` name.
    pub name: String,
    /// Diffuse reflectance.
    pub kd: [f64; 3],
    /// Emitted radiance (zero for non-emitters).
    pub ke: [f64; 3],
}

/// An indexed triangle mesh in millimetres, faces tagged by material.
#[derive(Clone, Debug, Default)]
pub struct Mesh {
    /// Vertex positions, in first-use order.
    pub positions: Vec<P>,
    lookup: HashMap<P, u32>,
    /// The materials, in MTL order.
    pub materials: Vec<Material>,
    /// Triangles: material index and 0-based vertex indices, counter-clockwise
    /// from the front.
    pub tris: Vec<(usize, [u32; 3])>,
}

/// `(b - a) x (c - a)` in integers.
pub fn cross3(a: P, b: P, c: P) -> P {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

fn dot(a: P, b: P) -> i64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Formats integer millimetres as metres with exactly three decimals.
pub fn metres(mm: i64) -> String {
    let sign = if mm < 0 { "-" } else { "" };
    let a = mm.unsigned_abs();
    format!("{sign}{}.{:03}", a / 1000, a % 1000)
}

impl Mesh {
    /// Adds a material and returns its index.
    pub fn material(&mut self, name: &str, kd: [f64; 3], ke: [f64; 3]) -> usize {
        self.materials.push(Material {
            name: name.to_owned(),
            kd,
            ke,
        });
        self.materials.len() - 1
    }

    /// The index of the vertex at `p`, adding it if new.
    pub fn vertex(&mut self, p: P) -> u32 {
        if let Some(&i) = self.lookup.get(&p) {
            return i;
        }
        let i = self.positions.len() as u32;
        self.positions.push(p);
        self.lookup.insert(p, i);
        i
    }

    /// Adds triangle `a b c` wound so that its front normal points along
    /// `normal` (only the sign of the dot product matters). A triangle with
    /// zero area is skipped.
    pub fn tri(&mut self, mat: usize, a: P, b: P, c: P, normal: P) {
        let n = cross3(a, b, c);
        let d = dot(n, normal);
        if d == 0 && n == [0, 0, 0] {
            return;
        }
        let (b, c) = if d >= 0 { (b, c) } else { (c, b) };
        let ia = self.vertex(a);
        let ib = self.vertex(b);
        let ic = self.vertex(c);
        self.tris.push((mat, [ia, ib, ic]));
    }

    /// Adds the planar quad `a b c d` (corners in cyclic order, either way
    /// round) as two triangles facing `normal`.
    pub fn quad(&mut self, mat: usize, q: [P; 4], normal: P) {
        self.tri(mat, q[0], q[1], q[2], normal);
        self.tri(mat, q[0], q[2], q[3], normal);
    }

    /// Adds a convex planar polygon (vertices in cyclic order, collinear
    /// points on its edges allowed) as a fan around the interior point
    /// `centre`, so that edge points are shared without T-junctions.
    pub fn fan(&mut self, mat: usize, centre: P, ring: &[P], normal: P) {
        for k in 0..ring.len() {
            let a = ring[k];
            let b = ring[(k + 1) % ring.len()];
            self.tri(mat, centre, a, b, normal);
        }
    }

    /// Adds the closed axis-aligned box `[min, max]` facing outwards; face
    /// materials in the order `-x +x -y +y -z +z`.
    pub fn boxed(&mut self, mats: [usize; 6], min: P, max: P) {
        let c = |x: bool, y: bool, z: bool| -> P {
            [
                if x { max[0] } else { min[0] },
                if y { max[1] } else { min[1] },
                if z { max[2] } else { min[2] },
            ]
        };
        let (f, t) = (false, true);
        self.quad(
            mats[0],
            [c(f, f, f), c(f, t, f), c(f, t, t), c(f, f, t)],
            [-1, 0, 0],
        );
        self.quad(
            mats[1],
            [c(t, f, f), c(t, t, f), c(t, t, t), c(t, f, t)],
            [1, 0, 0],
        );
        self.quad(
            mats[2],
            [c(f, f, f), c(t, f, f), c(t, f, t), c(f, f, t)],
            [0, -1, 0],
        );
        self.quad(
            mats[3],
            [c(f, t, f), c(t, t, f), c(t, t, t), c(f, t, t)],
            [0, 1, 0],
        );
        self.quad(
            mats[4],
            [c(f, f, f), c(t, f, f), c(t, t, f), c(f, t, f)],
            [0, 0, -1],
        );
        self.quad(
            mats[5],
            [c(f, f, t), c(t, f, t), c(t, t, t), c(f, t, t)],
            [0, 0, 1],
        );
    }

    /// Light fixtures: a closed box per `(min, max)` whose bottom face
    /// (normal `-y`) emits `ke` with material `emitter` (index 1), the
    /// other faces `light_housing` (index 0), both Kd 0.8.
    pub fn fixtures(boxes: &[(P, P)], emitter: &str, ke: [f64; 3]) -> Mesh {
        let mut m = Mesh::default();
        let housing = m.material("light_housing", [0.8, 0.8, 0.8], [0.0; 3]);
        let light = m.material(emitter, [0.8, 0.8, 0.8], ke);
        for &(min, max) in boxes {
            m.boxed(
                [housing, housing, light, housing, housing, housing],
                min,
                max,
            );
        }
        m
    }

    /// The front normal (unnormalised, integer) of triangle `k`.
    pub fn normal(&self, k: usize) -> P {
        let t = self.tris[k].1;
        cross3(
            self.positions[t[0] as usize],
            self.positions[t[1] as usize],
            self.positions[t[2] as usize],
        )
    }

    /// The vertex lines (`v x y z` in metres) and the faces grouped by
    /// material (`usemtl` then `f` lines), with face indices offset by
    /// `offset` (the number of vertices already in the file).
    pub fn obj_body(&self, offset: usize) -> String {
        let mut s = String::with_capacity(self.positions.len() * 32 + self.tris.len() * 24);
        for p in &self.positions {
            let _ = writeln!(s, "v {} {} {}", metres(p[0]), metres(p[1]), metres(p[2]));
        }
        for (m, mat) in self.materials.iter().enumerate() {
            let mut first = true;
            for (tm, t) in &self.tris {
                if *tm != m {
                    continue;
                }
                if first {
                    let _ = writeln!(s, "usemtl {}", mat.name);
                    first = false;
                }
                let i = |k: usize| t[k] as usize + 1 + offset;
                let _ = writeln!(s, "f {} {} {}", i(0), i(1), i(2));
            }
        }
        s
    }

    /// The MTL text of the materials (`newmtl`, `Kd`, `Ke`).
    pub fn mtl(&self) -> String {
        let mut s = String::new();
        for m in &self.materials {
            let _ = writeln!(s, "newmtl {}", m.name);
            let _ = writeln!(s, "Kd {:.4} {:.4} {:.4}", m.kd[0], m.kd[1], m.kd[2]);
            let _ = writeln!(s, "Ke {:.4} {:.4} {:.4}", m.ke[0], m.ke[1], m.ke[2]);
            s.push('\n');
        }
        s
    }

    /// Directed edges that do not have exactly one opposite partner: empty
    /// for a closed, consistently oriented, edge-manifold surface.
    pub fn open_edges(&self) -> Vec<(u32, u32)> {
        let mut count: HashMap<(u32, u32), i32> = HashMap::new();
        for (_, t) in &self.tris {
            for k in 0..3 {
                *count.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        let mut bad: Vec<(u32, u32)> = count
            .iter()
            .filter(|&(&(a, b), &n)| n != 1 || count.get(&(b, a)).copied() != Some(1))
            .map(|(&e, _)| e)
            .collect();
        bad.sort_unstable();
        bad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_is_closed_and_faces_outwards() {
        let mut m = Mesh::default();
        let a = m.material("a", [0.5; 3], [0.0; 3]);
        m.boxed([a; 6], [0, 0, 0], [1000, 500, 2000]);
        assert_eq!(m.positions.len(), 8);
        assert_eq!(m.tris.len(), 12);
        assert!(m.open_edges().is_empty());
        let centre = [500.0, 250.0, 1000.0];
        for k in 0..m.tris.len() {
            let n = m.normal(k);
            let p = m.positions[m.tris[k].1[0] as usize];
            let out: f64 = (0..3)
                .map(|i| n[i] as f64 * (p[i] as f64 - centre[i]))
                .sum();
            assert!(out > 0.0, "triangle {k} faces inwards");
        }
    }

    #[test]
    fn faces_follow_the_requested_normal_and_fans_share_edge_points() {
        let mut m = Mesh::default();
        let a = m.material("a", [0.5; 3], [0.0; 3]);
        // A square with an extra point on one edge, facing +y then -y.
        let ring = [
            [0, 0, 0],
            [500, 0, 0],
            [1000, 0, 0],
            [1000, 0, 1000],
            [0, 0, 1000],
        ];
        m.fan(a, [500, 0, 500], &ring, [0, 1, 0]);
        m.fan(a, [500, 0, 500], &ring, [0, -1, 0]);
        assert_eq!(m.tris.len(), 10);
        for k in 0..5 {
            assert!(m.normal(k)[1] > 0);
            assert!(m.normal(k + 5)[1] < 0);
        }
        assert_eq!(m.positions.len(), 6);
        // One side alone is open along its rim.
        let mut one = Mesh::default();
        one.fan(a, [500, 0, 500], &ring, [0, 1, 0]);
        assert_eq!(one.open_edges().len(), 5);
    }

    #[test]
    fn metres_are_exact() {
        assert_eq!(metres(0), "0.000");
        assert_eq!(metres(1500), "1.500");
        assert_eq!(metres(-75), "-0.075");
        assert_eq!(metres(-15_300), "-15.300");
    }

    #[test]
    fn obj_body_offsets_indices_and_groups_by_material() {
        let mut m = Mesh::default();
        let a = m.material("a", [0.5; 3], [0.0; 3]);
        let b = m.material("b", [0.5; 3], [1.0; 3]);
        m.tri(b, [0, 0, 0], [1000, 0, 0], [0, 1000, 0], [0, 0, 1]);
        m.tri(a, [0, 0, 0], [1000, 0, 0], [0, 0, 1000], [0, 1, 0]);
        let s = m.obj_body(10);
        let usemtl: Vec<&str> = s.lines().filter(|l| l.starts_with("usemtl")).collect();
        assert_eq!(usemtl, ["usemtl a", "usemtl b"]);
        assert!(s.contains("f 11 12 13"), "{s}");
        assert!(s.contains("f 11 14 12"), "{s}");
    }
}
