//! A light tree over every VPL, for the shading points no cell serves (a
//! small face that no cell's samples reached): they draw their shadow-ray
//! budget of VPLs down the tree instead of weighing every VPL of the scene.
//!
//! Such a point used to evaluate the unshadowed contribution of every VPL
//! (100k on the office floor) to draw its dozen: 0.26 % of the office's
//! points took about 7 % of its frame, and a scene of many small objects
//! would have spent most of its frame there. Down the tree a draw costs
//! two node weights per level and the exact weights of one leaf's VPLs
//! ([`LEAF`]), so a point's work is bounded by its budget, not by the VPL
//! count (stochastic light trees: Estevez and Kulla 2018, Conty Estevez
//! and Kulla 2018).
//!
//! The tree splits the VPLs in their index order, which is the bake's
//! Morton order, so each node's VPLs lie close together (at the widest
//! step near the middle of a run: [`split`]). A
//! node's weight at a receiver is its flux luminance times bounds on the
//! receiver's cosine toward the node's ball and on its VPLs' cosines
//! toward the receiver (from a cone about their normals), over the
//! squared distance to the node's centre (at least half its radius and
//! the clamp distance: a heuristic, as in the papers, not a bound); it is 0
//! only where the node's box lies wholly behind the receiver's tangent
//! plane or the receiver behind every one of its VPLs, where none of them
//! can light it. A draw descends by the children's weights, carrying its
//! uniform number down (rescaled at each choice) and picks a leaf's VPL by
//! its exact unshadowed contribution; its probability is the product of
//! the choices (a draw may end in a leaf none of whose VPLs lights the
//! point: it adds nothing). Every VPL that lights the point has a
//! positive probability, so `sum_draws f V / (m p)` is unbiased for the
//! shadowed sum over all VPLs, whatever the weights' quality (which sets
//! only the noise), but for one approximation: a node whose box lies
//! within a millionth of its distance of the receiver's tangent plane is
//! left out, its VPLs lying on that plane up to rounding (their cosine,
//! and so their light, is at most a millionth of what they would give
//! facing the point; a floor's VPLs at a point on the floor would
//! otherwise take most of its draws).

use glam::Vec3;
use lls_core::light::{Clamps, Coupling};
use lls_core::records::Vpl;
use lls_core::scene::luminance;

/// Most VPLs in a leaf: a draw weighs a leaf's VPLs exactly.
pub(crate) const LEAF: usize = 8;

/// A node: the VPLs `start..end`, their bounding box and flux luminance.
#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    power: f32,
    /// A cone holding its VPLs' normals: unit axis and half-angle (π
    /// where they spread over every direction).
    axis: Vec3,
    spread: f32,
    start: u32,
    end: u32,
    /// The first of its two children (the second follows); 0: a leaf.
    child: u32,
}

/// Where to split `vpls` (more than [`LEAF`] of them, in the bake's
/// Morton order) into two runs: after the widest step between consecutive
/// VPLs in their middle half. A run of Morton order jumps across the
/// scene where a high bit of the code changes (from one wall to the
/// next); a split at the middle would leave such a jump inside a node,
/// whose box would then span both places.
fn split(vpls: &[Vpl]) -> usize {
    let n = vpls.len();
    let (first, last) = ((n / 4).max(1), (n - n / 4).min(n - 1));
    let mut best = (-1.0f32, n / 2);
    for k in first..=last {
        let step = (Vec3::from(vpls[k].pos) - Vec3::from(vpls[k - 1].pos)).length_squared();
        if step > best.0 {
            best = (step, k);
        }
    }
    best.1
}

/// The cone holding the cones `a` and `b` (axis, half-angle).
fn merge_cones(a: (Vec3, f32), b: (Vec3, f32)) -> (Vec3, f32) {
    use std::f32::consts::PI;
    if a.1 >= PI || b.1 >= PI {
        return (Vec3::Z, PI);
    }
    let Some(axis) = (a.0 + b.0).try_normalize() else {
        return (Vec3::Z, PI);
    };
    let reach = |c: (Vec3, f32)| axis.dot(c.0).clamp(-1.0, 1.0).acos() + c.1;
    (axis, (reach(a).max(reach(b)) + 1e-4).min(PI))
}

/// The cone about the normals of `vpls` (their mean direction, and the
/// widest angle from it, a little wider for rounding).
fn normal_cone(vpls: &[Vpl]) -> (Vec3, f32) {
    let sum: Vec3 = vpls.iter().map(|v| Vec3::from(v.normal)).sum();
    let Some(axis) = sum.try_normalize() else {
        return (Vec3::Z, std::f32::consts::PI);
    };
    let least = vpls
        .iter()
        .map(|v| axis.dot(Vec3::from(v.normal).normalize_or_zero()))
        .fold(1.0f32, f32::min);
    (
        axis,
        (least.clamp(-1.0, 1.0).acos() + 1e-4).min(std::f32::consts::PI),
    )
}

/// The tree over the VPLs `first..` (see the module doc).
#[derive(Debug)]
pub(crate) struct VplTree {
    nodes: Vec<Node>,
}

/// One VPL drawn down the tree: its index and its probability per draw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Drawn {
    pub vpl: u32,
    pub p: f64,
}

impl VplTree {
    /// The most bytes the tree over `n` VPLs can take: a run of more than
    /// [`LEAF`] splits into runs of at least a quarter of it, so a leaf
    /// holds at least two VPLs and the tree has fewer than `n` nodes.
    pub(crate) fn bytes_for(n: usize) -> usize {
        n * std::mem::size_of::<Node>()
    }

    /// The tree over `vpls[first..]` (empty where there are none).
    pub(crate) fn new(vpls: &[Vpl], first: usize) -> VplTree {
        let mut t = VplTree { nodes: Vec::new() };
        let first = first.min(vpls.len());
        if first < vpls.len() {
            t.nodes.push(Node {
                lo: Vec3::ZERO,
                hi: Vec3::ZERO,
                power: 0.0,
                axis: Vec3::Z,
                spread: 0.0,
                start: 0,
                end: 0,
                child: 0,
            });
            t.fill(vpls, 0, first, vpls.len());
        }
        t
    }

    /// Makes node `i` the node of `vpls[start..end]`, children first.
    fn fill(&mut self, vpls: &[Vpl], i: usize, start: usize, end: usize) {
        let mut node = Node {
            lo: Vec3::splat(f32::INFINITY),
            hi: Vec3::splat(f32::NEG_INFINITY),
            power: 0.0,
            axis: Vec3::Z,
            spread: 0.0,
            start: start as u32,
            end: end as u32,
            child: 0,
        };
        if end - start <= LEAF {
            (node.axis, node.spread) = normal_cone(&vpls[start..end]);
            for v in &vpls[start..end] {
                let p = Vec3::from(v.pos);
                node.lo = node.lo.min(p);
                node.hi = node.hi.max(p);
                node.power += luminance(v.flux);
            }
        } else {
            let c = self.nodes.len();
            let spare = self.nodes[i];
            self.nodes.push(spare);
            self.nodes.push(spare);
            let mid = split(&vpls[start..end]) + start;
            self.fill(vpls, c, start, mid);
            self.fill(vpls, c + 1, mid, end);
            let (a, b) = (self.nodes[c], self.nodes[c + 1]);
            node.lo = a.lo.min(b.lo);
            node.hi = a.hi.max(b.hi);
            node.power = a.power + b.power;
            (node.axis, node.spread) = merge_cones((a.axis, a.spread), (b.axis, b.spread));
            node.child = c as u32;
        }
        self.nodes[i] = node;
    }

    /// The weight of node `k` at the receiver `(x, n)` (see the module
    /// doc): positive wherever one of its VPLs may light the receiver.
    fn weight(&self, k: usize, x: Vec3, n: Vec3, dmin2: f32) -> f64 {
        let node = &self.nodes[k];
        let c = 0.5 * (node.lo + node.hi);
        // The ball about the box's centre through its corners, a little
        // wider than the rounding of its half diagonal.
        let half = 0.5 * (node.hi - node.lo);
        let r = half.length() * (1.0 + 1e-5);
        let w = c - x;
        // The box's farthest reach in front of the tangent plane. Within
        // a millionth of the distance of it, the node's VPLs lie on the
        // plane up to rounding: their cosines, and light, are at most that
        // share of what they would give facing the point, and they are
        // left out (a floor's VPLs at a point on the floor would otherwise
        // draw most of its rays).
        let d = w.length();
        let front = n.dot(w) + n.abs().dot(half);
        if !(front > 1e-6 * (d + r)) || !(node.power > 0.0) {
            return 0.0;
        }
        let cos_bound = if d <= r {
            1.0
        } else {
            let cos_t = (n.dot(w) / d).clamp(-1.0, 1.0);
            let sin_a = (r / d).min(1.0);
            let cos_a = (1.0 - sin_a * sin_a).max(0.0).sqrt();
            if cos_t >= cos_a {
                1.0
            } else {
                let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
                // Rounding could take a grazing node's bound to 0 while
                // its ball is partly in front: keep it positive.
                (cos_t * cos_a + sin_t * sin_a).max(1e-4)
            }
        };
        // No cosine toward the box exceeds its reach in front of the plane
        // over its distance.
        let dmin_r = d - r;
        let cos_bound = if dmin_r > 0.0 {
            cos_bound.min((front / dmin_r).max(1e-6))
        } else {
            cos_bound
        };
        // The VPLs' side: a member's normal is within `spread` of the
        // axis, its direction to the receiver within `asin(r / d)` of the
        // centre's, so its cosine is at most that of what is left of the
        // angle between the axis and the centre's direction.
        let cos_v = if d <= r {
            1.0
        } else {
            let beta = (node.axis.dot(-w) / d).clamp(-1.0, 1.0).acos();
            let alpha = (r / d).min(1.0).asin();
            let left = beta - node.spread - alpha;
            if left <= 0.0 {
                1.0
            } else if left >= std::f32::consts::FRAC_PI_2 + 1e-3 {
                return 0.0;
            } else {
                left.cos().max(1e-4)
            }
        };
        // The distance: to the centre, but at least half the radius (the
        // distance to the ball would make every node that holds the point
        // weigh `power / clamp^2` against its sibling's `power / d^2`,
        // however little of its power lies near the point).
        let dc = f64::from(d.max(0.5 * r));
        let den = (dc * dc).max(f64::from(dmin2)).max(f64::MIN_POSITIVE);
        let wgt = f64::from(node.power) * f64::from(cos_bound) * f64::from(cos_v) / den;
        if wgt.is_finite() { wgt } else { f64::MAX / 4.0 }
    }

    /// Draws one VPL for the receiver `(x, n)` with the uniform number `u`
    /// in `[0, 1)`; `None` where no VPL of the tree lights it (or the draw
    /// ends in a leaf none of whose VPLs does: its VPLs then add nothing).
    /// `evals` counts the VPLs whose contributions were weighed.
    pub(crate) fn draw(
        &self,
        vpls: &[Vpl],
        x: Vec3,
        n: Vec3,
        clamps: &Clamps,
        u: f64,
        evals: &mut u64,
    ) -> Option<Drawn> {
        if self.nodes.is_empty() {
            return None;
        }
        // The descent's clamp: the smaller of the two kinds' (a larger
        // weight only where a node holds VPLs on lights).
        let dmin2 = clamps.reflect.min(clamps.light).powi(2);
        if !(self.weight(0, x, n, dmin2) > 0.0) {
            return None;
        }
        let (mut k, mut u, mut p) = (0usize, u, 1.0f64);
        loop {
            let node = self.nodes[k];
            if node.child == 0 {
                return self.pick(vpls, &node, x, n, clamps, u, p, evals);
            }
            let c = node.child as usize;
            let (a, b) = (self.weight(c, x, n, dmin2), self.weight(c + 1, x, n, dmin2));
            let total = a + b;
            if !(total > 0.0) {
                return None;
            }
            let pa = a / total;
            if u < pa {
                u /= pa;
                p *= pa;
                k = c;
            } else {
                u = (u - pa) / (1.0 - pa);
                p *= 1.0 - pa;
                k = c + 1;
            }
            u = u.clamp(0.0, 1.0 - f64::EPSILON);
        }
    }

    /// A leaf's VPL by its exact unshadowed contribution (luminance).
    #[allow(
        clippy::too_many_arguments,
        reason = "the descent's state, passed down"
    )]
    fn pick(
        &self,
        vpls: &[Vpl],
        node: &Node,
        x: Vec3,
        n: Vec3,
        clamps: &Clamps,
        u: f64,
        p: f64,
        evals: &mut u64,
    ) -> Option<Drawn> {
        let mut w = [0.0f64; LEAF];
        let mut total = 0.0f64;
        let range = node.start as usize..node.end as usize;
        *evals += range.len() as u64;
        for (slot, (i, v)) in w.iter_mut().zip(range.clone().zip(&vpls[range.clone()])) {
            let g = Coupling::new(x, n, Vec3::from(v.pos), Vec3::from(v.normal))
                .geometry(clamps.sq(i as u32))
                .filter(|g| g.is_finite())
                .unwrap_or(0.0);
            *slot = f64::from(luminance(v.flux)) * f64::from(g);
            total += *slot;
        }
        if !(total > 0.0) || !total.is_finite() {
            return None;
        }
        let target = u * total;
        let mut acc = 0.0;
        let mut last = None;
        for (k, &wk) in w.iter().enumerate().take(range.len()) {
            if wk <= 0.0 {
                continue;
            }
            last = Some(k);
            acc += wk;
            if target < acc {
                break;
            }
        }
        // Rounding can leave `target` past the last sum: the last VPL of
        // positive weight then takes it.
        let k = last?;
        Some(Drawn {
            vpl: (node.start as usize + k) as u32,
            p: p * w[k] / total,
        })
    }

    /// The probability per draw of VPL `i` at the receiver `(x, n)`: the
    /// product of the descent's choices toward it (for tests).
    #[cfg(test)]
    fn probability(&self, vpls: &[Vpl], i: u32, x: Vec3, n: Vec3, clamps: &Clamps) -> f64 {
        let dmin2 = clamps.reflect.min(clamps.light).powi(2);
        if self.nodes.is_empty() || !(self.weight(0, x, n, dmin2) > 0.0) {
            return 0.0;
        }
        let (mut k, mut p) = (0usize, 1.0f64);
        loop {
            let node = self.nodes[k];
            if node.child == 0 {
                let mut w = Vec::new();
                for j in node.start..node.end {
                    let v = &vpls[j as usize];
                    let g = Coupling::new(x, n, Vec3::from(v.pos), Vec3::from(v.normal))
                        .geometry(clamps.sq(j))
                        .unwrap_or(0.0);
                    w.push(f64::from(luminance(v.flux)) * f64::from(g));
                }
                let total: f64 = w.iter().sum();
                if !(total > 0.0) {
                    return 0.0;
                }
                return p * w[(i - node.start) as usize] / total;
            }
            let c = node.child as usize;
            let (a, b) = (self.weight(c, x, n, dmin2), self.weight(c + 1, x, n, dmin2));
            if !(a + b > 0.0) {
                return 0.0;
            }
            if i < self.nodes[c].end {
                p *= a / (a + b);
                k = c;
            } else {
                p *= b / (a + b);
                k = c + 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::records::VPL_ON_REFLECTOR;
    use lls_core::sampling::Rng;

    /// `n` VPLs on the six walls of a 4 x 3 x 4 room, facing in, grouped
    /// by wall and ordered along it (as the bake's Morton order keeps
    /// neighbours together).
    fn vpls(n: usize, seed: u64) -> Vec<Vpl> {
        let mut rng = Rng::new(seed, 0, 0);
        let size = Vec3::new(4.0, 3.0, 4.0);
        let mut out: Vec<(usize, u32, Vpl)> = (0..n)
            .map(|k| {
                let wall = k % 6;
                let (axis, high) = (wall / 2, wall % 2 == 1);
                let mut p = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * size;
                p[axis] = if high { size[axis] } else { 0.0 };
                let mut nrm = Vec3::ZERO;
                nrm[axis] = if high { -1.0 } else { 1.0 };
                let v = Vpl {
                    pos: p.to_array(),
                    pos_err: [1e-6; 3],
                    normal: nrm.to_array(),
                    flux: [rng.next_f32(), rng.next_f32(), rng.next_f32() * 0.5],
                    kind: VPL_ON_REFLECTOR,
                    triangle: 0,
                };
                // The Morton code of its place on the wall.
                let q = |c: usize| (p[c] / size[c] * 1023.0) as u32;
                let (a, b) = (q((axis + 1) % 3), q((axis + 2) % 3));
                let code = (0..10).fold(0u32, |m, bit| {
                    m | ((a >> bit) & 1) << (2 * bit) | ((b >> bit) & 1) << (2 * bit + 1)
                });
                (wall, code, v)
            })
            .collect();
        out.sort_by_key(|e| (e.0, e.1));
        out.into_iter().map(|(_, _, v)| v).collect()
    }

    fn unshadowed(v: &Vpl, x: Vec3, n: Vec3, clamps: &Clamps, i: u32) -> f64 {
        let g = Coupling::new(x, n, Vec3::from(v.pos), Vec3::from(v.normal))
            .geometry(clamps.sq(i))
            .unwrap_or(0.0);
        f64::from(luminance(v.flux)) * f64::from(g)
    }

    const CLAMPS: Clamps = Clamps {
        reflect: 0.05,
        light: 0.05,
        lights: 0,
    };

    /// The VPLs that light a receiver have positive probabilities, the
    /// others none, they sum to at most 1, and every VPL drawn is one of them with the
    /// probability the descent gives it.
    #[test]
    fn every_vpl_that_lights_the_point_has_a_positive_probability() {
        let v = vpls(1000, 3);
        let tree = VplTree::new(&v, 0);
        let mut rng = Rng::new(9, 1, 0);
        for _ in 0..20 {
            let x = Vec3::new(
                rng.next_f32() * 4.0,
                rng.next_f32() * 3.0,
                rng.next_f32() * 4.0,
            );
            let n = Vec3::new(
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
                rng.next_f32() - 0.5,
            )
            .normalize_or(Vec3::Y);
            let mut sum = 0.0;
            for (i, vi) in v.iter().enumerate() {
                let f = unshadowed(vi, x, n, &CLAMPS, i as u32);
                let p = tree.probability(&v, i as u32, x, n, &CLAMPS);
                if f > 0.0 {
                    assert!(p > 0.0, "VPL {i} lights the point with probability 0");
                } else {
                    assert_eq!(p, 0.0, "VPL {i} lights nothing but may be drawn");
                }
                sum += p;
            }
            // The rest of the mass: draws that end in a leaf none of whose
            // VPLs lights the point (they add nothing).
            assert!(sum > 0.5 && sum <= 1.0 + 1e-9, "probabilities sum to {sum}");
            let mut evals = 0;
            for q in 0..64 {
                let u = (f64::from(q) + 0.5) / 64.0;
                let Some(d) = tree.draw(&v, x, n, &CLAMPS, u, &mut evals) else {
                    continue;
                };
                let p = tree.probability(&v, d.vpl, x, n, &CLAMPS);
                assert!((d.p - p).abs() <= 1e-12 * p, "drawn p {} against {p}", d.p);
            }
            assert!(evals <= 64 * LEAF as u64);
        }
    }

    /// The estimate `f / p` of one draw is unbiased for the sum over every
    /// VPL: its mean over stratified numbers is that sum.
    #[test]
    fn draws_are_unbiased_for_the_sum_over_every_vpl() {
        let v = vpls(5000, 11);
        let tree = VplTree::new(&v, 100);
        let x = Vec3::new(1.0, 0.0, 2.5);
        let n = Vec3::Y;
        let exact: f64 = (100..v.len())
            .map(|i| unshadowed(&v[i], x, n, &CLAMPS, i as u32))
            .sum();
        let m = 200_000;
        let mut evals = 0;
        let (mut sum, mut sq) = (0.0, 0.0);
        let mut rng = Rng::new(4, 2, 0);
        for _ in 0..m {
            let mut y = 0.0;
            if let Some(d) = tree.draw(&v, x, n, &CLAMPS, rng.next_f64(), &mut evals) {
                assert!(d.vpl >= 100, "drew a VPL before the tree's first");
                y = unshadowed(&v[d.vpl as usize], x, n, &CLAMPS, d.vpl) / d.p;
            }
            sum += y;
            sq += y * y;
        }
        let mean = sum / f64::from(m);
        // The estimate's standard error, from the draws themselves: the
        // mean must lie within five of them of the exact sum.
        let se = ((sq / f64::from(m) - mean * mean).max(0.0) / f64::from(m)).sqrt();
        assert!(se < 0.01 * exact, "standard error {se} of {exact}");
        assert!(
            (mean - exact).abs() < 5.0 * se,
            "estimate {mean} against the exact {exact} (standard error {se})"
        );
    }

    /// A receiver that every VPL lies behind draws nothing.
    #[test]
    fn nothing_behind_the_receiver_is_drawn() {
        let v = vpls(300, 5);
        let tree = VplTree::new(&v, 0);
        let mut evals = 0;
        // Below the floor, facing down: every VPL is behind it.
        let x = Vec3::new(2.0, -1.0, 2.0);
        assert_eq!(tree.draw(&v, x, -Vec3::Y, &CLAMPS, 0.3, &mut evals), None);
        assert_eq!(evals, 0);
        assert!(
            VplTree::new(&v, 300)
                .draw(&v, x, Vec3::Y, &CLAMPS, 0.3, &mut evals)
                .is_none()
        );
    }
}
