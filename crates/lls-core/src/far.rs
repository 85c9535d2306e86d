//! The far field of a cell's cut: the summed terms of the cut nodes far
//! from the cell, as a second-order Taylor expansion about the cell's
//! centre, so that a shading point evaluates them in a few dozen
//! multiply-adds instead of one term per node.
//!
//! A node at `p` with flux-weighted normal sum `M` (per colour channel)
//! lights a receiver at `x` with normal `n` through
//! `max(0, n.w) max(0, -M.w) / (q max(q, dmin^2))`, `w = p - x`, `q = |w|^2`.
//! Where both cosines are positive and `q >= dmin^2` at every point that
//! uses the cell, that is `n . g(w)` with `g(w) = w (-M.w) / q^2`: linear in
//! the normal, smooth in the position. The far field stores, per channel,
//! the sum over the far nodes of `g`, its Jacobian and its Hessian at the
//! cell's centre `c`; at `x = c + d`,
//! `G(x) = G0 + J d + 1/2 H[d, d]` and the far terms' sum is `n . G(x)`.

use glam::Vec3;

/// A shading point uses its cell's far field only where its normal's
/// cosine with the SSP's is at least this ([`crate::records::CellFar`]).
pub const PLANE_COS: f32 = 1.0 - 1e-5;

/// ... and where it lies within this fraction of the cell's reach of the
/// SSP's plane.
pub const PLANE_TOL: f32 = 1e-4;

/// Floats of one channel: `G0` (3), `J` (3x3, row-major: `J[i][j] =
/// dG_i/dx_j`) and the Hessian folded with its factors (3x6: per component,
/// the coefficients of `d0^2, d0 d1, d0 d2, d1^2, d1 d2, d2^2`).
pub const CHANNEL_FLOATS: usize = 3 + 9 + 18;

/// The far field of one cell: [`CHANNEL_FLOATS`] floats per colour
/// channel about a centre the cell record names.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FarField {
    /// Per channel: `G0`, `J`, the folded Hessian.
    pub coef: [[f32; CHANNEL_FLOATS]; 3],
}

impl Default for FarField {
    fn default() -> Self {
        FarField {
            coef: [[0.0; CHANNEL_FLOATS]; 3],
        }
    }
}

/// The far field being summed, in `f64`.
#[derive(Clone, Debug)]
pub struct FarSum {
    center: [f64; 3],
    coef: [[f64; CHANNEL_FLOATS]; 3],
}

/// A 3x3 matrix, row-major.
type Mat3 = [[f64; 3]; 3];

/// `g(w) = w s / q^p` with `s = -M.w` (`p` 2 beyond the clamp, 1 within
/// it), its Jacobian in `w` and its Hessian in `w` (`t[i][j][k] = d^2 g_i /
/// dw_j dw_k`).
fn g_derivatives(w: [f64; 3], m: [f64; 3], p: i32) -> ([f64; 3], Mat3, [Mat3; 3]) {
    let q = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let s = -(m[0] * w[0] + m[1] * w[1] + m[2] * w[2]);
    let pf = f64::from(p);
    let a0 = q.powi(-p);
    let a1 = a0 / q;
    let a2 = a1 / q;
    let kd = |a: usize, b: usize| if a == b { 1.0 } else { 0.0 };
    let g = std::array::from_fn(|i| w[i] * s * a0);
    let d = std::array::from_fn(|i| {
        std::array::from_fn(|j| (kd(i, j) * s - w[i] * m[j]) * a0 - 2.0 * pf * s * w[i] * w[j] * a1)
    });
    let t = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            std::array::from_fn(|k| {
                -2.0 * pf * s * a1 * (kd(i, j) * w[k] + kd(i, k) * w[j] + kd(j, k) * w[i])
                    + 2.0 * pf * a1 * w[i] * (w[k] * m[j] + w[j] * m[k])
                    - (kd(i, j) * m[k] + kd(i, k) * m[j]) * a0
                    + 4.0 * pf * (pf + 1.0) * s * a2 * w[i] * w[j] * w[k]
            })
        })
    });
    (g, d, t)
}

/// The symmetric index pairs of the folded Hessian, and each one's factor
/// (1/2 on the diagonal, 1 off it: the Taylor term's 1/2 and the pair's
/// two orderings).
const PAIRS: [(usize, usize, f64); 6] = [
    (0, 0, 0.5),
    (0, 1, 1.0),
    (0, 2, 1.0),
    (1, 1, 0.5),
    (1, 2, 1.0),
    (2, 2, 0.5),
];

impl FarSum {
    /// An empty far field about `center`.
    pub fn new(center: Vec3) -> FarSum {
        FarSum {
            center: [center.x, center.y, center.z].map(f64::from),
            coef: [[0.0; CHANNEL_FLOATS]; 3],
        }
    }

    /// Adds the node at `pos` with flux-weighted normal sums
    /// `flux_normal[c]`, beyond the clamp (`n . g`).
    pub fn add(&mut self, pos: [f32; 3], flux_normal: &[[f32; 3]; 3]) {
        self.add_term(pos, flux_normal, 2, 1.0);
    }

    /// Adds the node at `pos` with flux-weighted normal sums
    /// `flux_normal[c]` within the clamp distance `clamp` of every point:
    /// its term there is `(n.w) (-M.w) / (q clamp^2)`.
    pub fn add_clamped(&mut self, pos: [f32; 3], flux_normal: &[[f32; 3]; 3], clamp: f32) {
        let c = f64::from(clamp);
        self.add_term(pos, flux_normal, 1, 1.0 / (c * c));
    }

    /// Adds `scale` times the node's `n . w s / q^p`.
    fn add_term(&mut self, pos: [f32; 3], flux_normal: &[[f32; 3]; 3], p: i32, scale: f64) {
        let w: [f64; 3] = std::array::from_fn(|a| f64::from(pos[a]) - self.center[a]);
        for (c, fc) in flux_normal.iter().enumerate() {
            let m = fc.map(|x| f64::from(x) * scale);
            let (g, d, t) = g_derivatives(w, m, p);
            let out = &mut self.coef[c];
            for i in 0..3 {
                out[i] += g[i];
                // x = c + d moves w by -d: dG/dx = -dg/dw; the second
                // derivative keeps its sign.
                for j in 0..3 {
                    out[3 + 3 * i + j] -= d[i][j];
                }
                for (k, &(a, b, f)) in PAIRS.iter().enumerate() {
                    out[12 + 6 * i + k] += f * t[i][a][b];
                }
            }
        }
    }

    /// The far terms' sum at `x` with normal `n` from the `f64` sums (the
    /// tests' reference for [`FarField::eval`], which is what the bake checks
    /// and render evaluates).
    #[cfg(test)]
    fn eval(&self, x: Vec3, n: Vec3) -> [f64; 3] {
        let d: [f64; 3] = std::array::from_fn(|a| f64::from(x[a]) - self.center[a]);
        let n = [n.x, n.y, n.z].map(f64::from);
        let mono = PAIRS.map(|(a, b, _)| d[a] * d[b]);
        self.coef.map(|co| {
            (0..3)
                .map(|i| {
                    let lin: f64 = (0..3).map(|j| co[3 + 3 * i + j] * d[j]).sum();
                    let quad: f64 = (0..6).map(|k| co[12 + 6 * i + k] * mono[k]).sum();
                    n[i] * (co[i] + lin + quad)
                })
                .sum()
        })
    }

    /// The stored (`f32`) far field.
    pub fn to_field(&self) -> FarField {
        FarField {
            coef: self.coef.map(|c| c.map(|x| x as f32)),
        }
    }
}

impl FarField {
    /// The far terms' sum (per channel) at `x = center + d` with normal
    /// `n`, in `f32`.
    #[inline]
    pub fn eval(&self, d: Vec3, n: Vec3) -> [f32; 3] {
        let mono = [
            d.x * d.x,
            d.x * d.y,
            d.x * d.z,
            d.y * d.y,
            d.y * d.z,
            d.z * d.z,
        ];
        self.coef.map(|co| {
            let mut acc = 0.0f32;
            for i in 0..3 {
                let mut gi =
                    co[i] + co[3 + 3 * i] * d.x + co[4 + 3 * i] * d.y + co[5 + 3 * i] * d.z;
                for (k, m) in mono.iter().enumerate() {
                    gi += co[12 + 6 * i + k] * m;
                }
                acc += n[i] * gi;
            }
            acc
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The unclamped term of a node at `p` (normal sum `m`) at `(x, n)`.
    fn term(p: [f64; 3], m: [f64; 3], x: [f64; 3], n: [f64; 3]) -> f64 {
        let w: [f64; 3] = std::array::from_fn(|a| p[a] - x[a]);
        let q: f64 = w.iter().map(|v| v * v).sum();
        let cx: f64 = (0..3).map(|a| n[a] * w[a]).sum();
        let cv: f64 = -(0..3).map(|a| m[a] * w[a]).sum::<f64>();
        cx.max(0.0) * cv.max(0.0) / (q * q)
    }

    #[test]
    fn the_derivatives_match_finite_differences() {
        let w = [0.7, -2.1, 3.3];
        let m = [0.2, 0.9, -1.4];
        for p in [1, 2] {
            let (g, d, t) = g_derivatives(w, m, p);
            let h = 1e-5;
            for j in 0..3 {
                let mut wp = w;
                let mut wm = w;
                wp[j] += h;
                wm[j] -= h;
                let (gp, dp, _) = g_derivatives(wp, m, p);
                let (gm, dm, _) = g_derivatives(wm, m, p);
                for i in 0..3 {
                    let fd = (gp[i] - gm[i]) / (2.0 * h);
                    assert!(
                        (fd - d[i][j]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "d[{i}][{j}]"
                    );
                    for k in 0..3 {
                        let fd2 = (dp[i][k] - dm[i][k]) / (2.0 * h);
                        assert!(
                            (fd2 - t[i][k][j]).abs() < 1e-5 * (1.0 + fd2.abs()),
                            "t[{i}][{k}][{j}]: {fd2} vs {}",
                            t[i][k][j]
                        );
                    }
                }
            }
            assert!(g.iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn the_expansion_is_second_order_accurate() {
        // Nodes above a floor cell at the origin, facing down.
        let nodes: Vec<([f32; 3], [[f32; 3]; 3])> = (0..20)
            .map(|i| {
                let a = i as f32 * 0.7;
                let p = [8.0 * a.cos(), 10.0 + (i % 3) as f32, 8.0 * a.sin()];
                let m = [0.1 * a.sin(), -1.0 - 0.05 * i as f32, 0.1];
                (p, [m, [m[0] * 0.5, m[1] * 0.5, m[2] * 0.5], m])
            })
            .collect();
        let mut far = FarSum::new(Vec3::ZERO);
        for (p, m) in &nodes {
            far.add(*p, m);
        }
        let field = far.to_field();
        let n = Vec3::Y;
        let mut worst = [0.0f64; 2];
        for (k, r) in [0.5f32, 0.25].into_iter().enumerate() {
            for s in 0..8 {
                let a = s as f32 * 0.785;
                let x = Vec3::new(r * a.cos(), 0.0, r * a.sin());
                let exact: f64 = nodes
                    .iter()
                    .map(|(p, m)| {
                        term(
                            p.map(f64::from),
                            m[0].map(f64::from),
                            [x.x, x.y, x.z].map(f64::from),
                            [0.0, 1.0, 0.0],
                        )
                    })
                    .sum();
                let got = far.eval(x, n)[0];
                let got32 = f64::from(field.eval(x, n)[0]);
                assert!((got32 - got).abs() <= 1e-5 * exact, "{got32} vs {got}");
                worst[k] = worst[k].max((got - exact).abs() / exact);
            }
        }
        // Third order: half the radius, an eighth of the error.
        assert!(worst[0] < 1e-3, "{worst:?}");
        assert!(worst[1] < worst[0] / 6.0, "{worst:?}");
    }
}
