//! The VPLs' spatial order, and the clusters classification visits them in.
//!
//! The bake stores its VPLs in Morton order of position
//! ([`crate::vpl::generate`] returns them so): consecutive VPLs are close in
//! space, so a cell's recent occluders likely block the next VPL too, runs
//! of [`CLUSTER`] of them make tight [`Cluster`] balls, and consecutive
//! entries of every light set (sorted by VPL index) run through space,
//! which lets render's systematic sampling stratify them.

use glam::Vec3;
use lls_core::records::{VPL_ON_LIGHT, Vpl};

/// A run of consecutive VPLs (in their Morton order), with a ball around
/// them.
#[derive(Clone, Copy, Debug)]
pub struct Cluster {
    /// First VPL of the run.
    pub start: u32,
    /// End of the run (excluded).
    pub end: u32,
    /// Centre of the ball holding the VPLs and their error bounds.
    pub center: [f32; 3],
    /// Radius of that ball.
    pub radius: f32,
    /// Lowest coordinates of the VPLs' positions (the positions alone, as
    /// the facing test reads them).
    pub lo: [f32; 3],
    /// Highest coordinates of their positions.
    pub hi: [f32; 3],
    /// Lowest components of their unit normals.
    pub n_lo: [f32; 3],
    /// Highest components of their unit normals.
    pub n_hi: [f32; 3],
}

/// VPLs per cluster.
pub const CLUSTER: usize = 16;

/// Groups consecutive VPLs (in Morton order, see [`spatial_order`]) into
/// clusters of [`CLUSTER`] (the last one may be shorter).
pub fn clusters(vpls: &[Vpl]) -> Vec<Cluster> {
    vpls.chunks(CLUSTER)
        .enumerate()
        .map(|(i, ch)| {
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            let mut n_lo = Vec3::splat(f32::INFINITY);
            let mut n_hi = Vec3::splat(f32::NEG_INFINITY);
            for v in ch {
                lo = lo.min(Vec3::from(v.pos));
                hi = hi.max(Vec3::from(v.pos));
                n_lo = n_lo.min(Vec3::from(v.normal));
                n_hi = n_hi.max(Vec3::from(v.normal));
            }
            let c = (lo + hi) * 0.5;
            let r = ch
                .iter()
                .map(|v| {
                    (Vec3::from(v.pos) - c).length() + 8.0 * Vec3::from(v.pos_err).max_element()
                })
                .fold(0.0f32, f32::max);
            // Round the radius up a little: the f32 sums above are inexact.
            let r = r * (1.0 + 1e-5) + c.abs().max_element() * 1e-6;
            let start = (i * CLUSTER) as u32;
            Cluster {
                start,
                end: start + ch.len() as u32,
                center: c.to_array(),
                radius: r,
                lo: lo.to_array(),
                hi: hi.to_array(),
                n_lo: n_lo.to_array(),
                n_hi: n_hi.to_array(),
            }
        })
        .collect()
}

/// The clusters' hierarchy: level 0 is `clusters`, each next level the
/// pairs of consecutive groups of the one below (an odd last group alone),
/// each with a ball holding both of its halves' balls, up to one group of
/// every VPL. A cell tests a whole group at once before its halves.
pub fn cluster_levels(clusters: &[Cluster]) -> Vec<Vec<Cluster>> {
    let mut levels = vec![clusters.to_vec()];
    while levels.last().is_some_and(|l| l.len() > 1) {
        let below = levels.last().map(Vec::as_slice).unwrap_or(&[]);
        let next = below
            .chunks(2)
            .map(|pair| match pair {
                [a, b] => enclose(a, b),
                [a] => *a,
                _ => unreachable!("chunks of two"),
            })
            .collect();
        levels.push(next);
    }
    levels
}

/// The group of two adjacent groups, with a ball holding both balls.
fn enclose(a: &Cluster, b: &Cluster) -> Cluster {
    let (ca, cb) = (Vec3::from(a.center), Vec3::from(b.center));
    let d = (cb - ca).length();
    let (center, radius) = if d + b.radius <= a.radius {
        (ca, a.radius)
    } else if d + a.radius <= b.radius {
        (cb, b.radius)
    } else {
        let r = (d + a.radius + b.radius) * 0.5;
        let c = if d > 0.0 {
            ca + (cb - ca) * ((r - a.radius) / d)
        } else {
            ca
        };
        (c, r)
    };
    // Round the radius up a little for the f32 arithmetic.
    let radius = radius * (1.0 + 1e-5) + center.abs().max_element() * 1e-6;
    let min = |x: [f32; 3], y: [f32; 3]| Vec3::from(x).min(Vec3::from(y)).to_array();
    let max = |x: [f32; 3], y: [f32; 3]| Vec3::from(x).max(Vec3::from(y)).to_array();
    Cluster {
        start: a.start,
        end: b.end,
        center: center.to_array(),
        radius,
        lo: min(a.lo, b.lo),
        hi: max(a.hi, b.hi),
        n_lo: min(a.n_lo, b.n_lo),
        n_hi: max(a.n_hi, b.n_hi),
    }
}

/// The VPLs' order keys: the kind (on lights first) in the top bit, then
/// the Morton key: positions quantised to 21 bits per axis over the VPLs'
/// bounding box, the bits interleaved (x lowest).
fn morton_keys(vpls: &[Vpl]) -> impl Iterator<Item = u64> + '_ {
    let mut lo = Vec3::splat(f32::INFINITY);
    let mut hi = Vec3::splat(f32::NEG_INFINITY);
    for v in vpls {
        lo = lo.min(Vec3::from(v.pos));
        hi = hi.max(Vec3::from(v.pos));
    }
    let ext = (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
    let spread = |x: u32| {
        let mut x = u64::from(x) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f_0000_0000_ffff;
        x = (x | (x << 16)) & 0x1f_0000_ff00_00ff;
        x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
        x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
        x = (x | (x << 2)) & 0x1249_2492_4924_9249;
        x
    };
    vpls.iter().map(move |v| {
        let q = ((Vec3::from(v.pos) - lo) / ext * 2_097_151.0)
            .clamp(Vec3::ZERO, Vec3::splat(2_097_151.0));
        let on_light = u64::from(v.kind != VPL_ON_LIGHT) << 63;
        on_light | spread(q.x as u32) | (spread(q.y as u32) << 1) | (spread(q.z as u32) << 2)
    })
}

/// The order the bake stores its VPLs in: the VPLs on lights first, then
/// those on reflectors, each run in Morton order (a Morton curve over all
/// the VPLs' bounding box; ties keep the input order): `vpls[order[0]]`
/// comes first. Render clamps the two kinds apart, so no light-tree node a
/// cut uses mixes them.
pub fn spatial_order(vpls: &[Vpl]) -> Vec<u32> {
    let mut keyed: Vec<(u64, u32)> = morton_keys(vpls).zip(0u32..).collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Are the VPLs in Morton order (is [`spatial_order`] the identity)?
pub fn in_spatial_order(vpls: &[Vpl]) -> bool {
    morton_keys(vpls).is_sorted()
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_level_tiles_the_vpls_and_holds_the_level_below() {
        let mut r = rng(2);
        let v: Vec<Vpl> = (0..1000).map(|_| random_vpl(&mut r, 10.0)).collect();
        let v = in_order(&v);
        let cl = clusters(&v);
        let levels = cluster_levels(&cl);
        assert_eq!(levels.last().map(Vec::len), Some(1));
        for (k, level) in levels.iter().enumerate() {
            assert_eq!(level.first().map(|g| g.start), Some(0));
            assert_eq!(level.last().map(|g| g.end), Some(1000));
            assert!(level.windows(2).all(|w| w[0].end == w[1].start));
            if k == 0 {
                continue;
            }
            for (i, g) in level.iter().enumerate() {
                for h in levels[k - 1][2 * i..(2 * i + 2).min(levels[k - 1].len())].iter() {
                    let d = (Vec3::from(g.center) - Vec3::from(h.center)).length();
                    assert!(d + h.radius <= g.radius, "level {k} group {i}");
                    assert!(Vec3::from(h.lo).cmpge(Vec3::from(g.lo)).all());
                    assert!(Vec3::from(h.hi).cmple(Vec3::from(g.hi)).all());
                    assert!(Vec3::from(h.n_lo).cmpge(Vec3::from(g.n_lo)).all());
                    assert!(Vec3::from(h.n_hi).cmple(Vec3::from(g.n_hi)).all());
                }
            }
        }
    }

    use super::*;
    use crate::lightsets::testing::{random_vpl, rng};

    fn in_order(v: &[Vpl]) -> Vec<Vpl> {
        spatial_order(v)
            .into_iter()
            .map(|i| v[i as usize])
            .collect()
    }

    /// The reference Morton key of a quantised point: bit `b` of axis `a`
    /// goes to bit `3 b + a`, one at a time.
    fn interleave(q: [u32; 3]) -> u64 {
        let mut key = 0u64;
        for b in 0..21 {
            for (a, &x) in q.iter().enumerate() {
                key |= u64::from((x >> b) & 1) << (3 * b + a);
            }
        }
        key
    }

    #[test]
    fn spatial_order_is_a_permutation_in_morton_order() {
        let mut r = rng(1);
        let vpls: Vec<Vpl> = (0..2000).map(|_| random_vpl(&mut r, 10.0)).collect();
        let order = spatial_order(&vpls);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert!(
            seen.iter().copied().eq(0..vpls.len() as u32),
            "not a permutation"
        );
        // The reference keys, with the same quantisation over the box.
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        for v in &vpls {
            lo = lo.min(Vec3::from(v.pos));
            hi = hi.max(Vec3::from(v.pos));
        }
        let key = |v: &Vpl| {
            let q = ((Vec3::from(v.pos) - lo) / (hi - lo) * 2_097_151.0)
                .clamp(Vec3::ZERO, Vec3::splat(2_097_151.0));
            interleave([q.x as u32, q.y as u32, q.z as u32])
        };
        for w in order.windows(2) {
            let (a, b) = (key(&vpls[w[0] as usize]), key(&vpls[w[1] as usize]));
            assert!((a, w[0]) < (b, w[1]), "{w:?}: keys {a:x} then {b:x}");
        }
        let sorted: Vec<Vpl> = order.iter().map(|&i| vpls[i as usize]).collect();
        assert!(in_spatial_order(&sorted));
        assert!(!in_spatial_order(&vpls));
        // Sorted input: the identity.
        assert!(
            spatial_order(&sorted)
                .iter()
                .copied()
                .eq(0..vpls.len() as u32)
        );
    }

    #[test]
    fn the_cube_corners_come_in_z_order() {
        // Corner (x, y, z) of the unit cube is number x + 2 y + 4 z on the
        // curve; given in reverse, with a duplicate of the first corner.
        let mut r = rng(2);
        let mut corner = |i: u32| {
            let mut v = random_vpl(&mut r, 1.0);
            v.pos = [(i & 1) as f32, ((i >> 1) & 1) as f32, (i >> 2) as f32];
            v
        };
        let mut vpls: Vec<Vpl> = (0..8).rev().map(&mut corner).collect();
        vpls.push(corner(0));
        // Ties keep the input order.
        assert_eq!(spatial_order(&vpls), [7, 8, 6, 5, 4, 3, 2, 1, 0]);
    }

    #[test]
    fn clusters_cover_the_vpls_in_runs_and_contain_them() {
        let mut r = rng(3);
        for (n, scale) in [
            (1usize, 1.0f32),
            (16, 1e-3),
            (17, 1.0),
            (1000, 100.0),
            (333, 1e4),
        ] {
            let mut vpls: Vec<Vpl> = (0..n).map(|_| random_vpl(&mut r, scale)).collect();
            for v in vpls.iter_mut().step_by(3) {
                v.pos_err = [0.0; 3]; // the radius must hold the point itself
            }
            let order = spatial_order(&vpls);
            let vpls: Vec<Vpl> = order.iter().map(|&i| vpls[i as usize]).collect();
            let cl = clusters(&vpls);
            assert_eq!(cl.len(), n.div_ceil(CLUSTER));
            let mut next = 0;
            for c in &cl {
                assert_eq!(c.start, next);
                assert!(c.end > c.start && c.end - c.start <= CLUSTER as u32);
                next = c.end;
                let center = Vec3::from(c.center).as_dvec3();
                for v in &vpls[c.start as usize..c.end as usize] {
                    // The boxes hold the positions and normals themselves.
                    let (p, n) = (Vec3::from(v.pos), Vec3::from(v.normal));
                    assert!(p.cmpge(Vec3::from(c.lo)).all() && p.cmple(Vec3::from(c.hi)).all());
                    assert!(n.cmpge(Vec3::from(c.n_lo)).all() && n.cmple(Vec3::from(c.n_hi)).all());
                    // The VPL and its error box, in exact arithmetic.
                    let err = Vec3::from(v.pos_err).as_dvec3().length();
                    let d = (Vec3::from(v.pos).as_dvec3() - center).length() + err;
                    assert!(
                        d <= f64::from(c.radius),
                        "{d} > {} ({n}, {scale})",
                        c.radius
                    );
                }
            }
            assert_eq!(next as usize, n);
        }
    }
}
