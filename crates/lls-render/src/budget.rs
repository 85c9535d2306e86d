//! Budgeted sampling of a set of terms: inclusion probabilities that
//! spend about a given number of draws (capped at one, "water filling"),
//! and systematic sampling that takes each item with exactly its
//! probability from one uniform number. The shadow-ray budget and the
//! importance sampling of a cell's cut both use them.

use lls_core::light::BLOCK_CDF_ONE;

/// Inclusion probabilities for at most `budget` expected draws among
/// weights `w` (proportional to weight, capped at 1, the cap's excess
/// handed on to the rest: "water filling"), written into `p`. Every
/// positive weight gets a positive probability.
pub(crate) fn inclusion_probabilities(w: &[f32], budget: u32, p: &mut Vec<f32>) {
    p.clear();
    let n = budget as usize;
    if n == 0 || w.len() <= n {
        p.resize(w.len(), 1.0);
        return;
    }
    let mut left = n as f64;
    // The sum and the largest weight in one pass: where even the largest
    // stays below the cap, no pass of the loop below would cap anything
    // (`x * scale` grows with `x`), and every item gets `x * scale`
    // straight away, as the loop's last step would give it.
    let (mut rest, largest) = w.iter().fold((0.0f64, 0.0f64), |(s, m), &x| {
        let x = f64::from(x.max(0.0));
        (s + x, m.max(x))
    });
    if rest > 0.0 && largest * (left / rest) < 1.0 {
        let scale = left / rest;
        p.extend(
            w.iter()
                .map(|&x| (f64::from(x.max(0.0)) * scale).min(1.0) as f32),
        );
        return;
    }
    // -1 marks an item not (yet) at probability 1.
    p.resize(w.len(), -1.0);
    for _ in 0..16 {
        if !(rest > 0.0) || !(left > 0.0) {
            break;
        }
        let scale = left / rest;
        let mut changed = false;
        for (pi, &x) in p.iter_mut().zip(w) {
            let x = f64::from(x.max(0.0));
            if *pi < 0.0 && x * scale >= 1.0 {
                *pi = 1.0;
                left -= 1.0;
                rest -= x;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let scale = if rest > 0.0 && left > 0.0 {
        left / rest
    } else {
        0.0
    };
    for (pi, &x) in p.iter_mut().zip(w) {
        if *pi < 0.0 {
            *pi = (f64::from(x.max(0.0)) * scale).min(1.0) as f32;
        }
    }
}

/// Systematic sampling: calls `take(i, p_i)` for the items whose share of
/// the line `[0, sum p)` holds one of the points `u, u + 1, u + 2, ...`, so
/// that item `i` is taken with probability exactly `p_i` (each at most 1)
/// from a single uniform `u` in `[0, 1)`, and the number taken is within
/// one of `sum p`.
pub(crate) fn systematic(p: &[f32], u: f32, mut take: impl FnMut(usize, f32)) {
    let mut next = f64::from(u);
    let mut cum = 0.0f64;
    for (i, &pi) in p.iter().enumerate() {
        if !(pi > 0.0) {
            continue;
        }
        cum += f64::from(pi.min(1.0));
        if next < cum {
            take(i, pi.min(1.0));
            next += 1.0;
        }
    }
}

/// Items per block of [`running_sums`].
pub(crate) const SUM_BLOCK: usize = 16;

/// The running sums of `p` (each clamped to `[0, 1]`, NaN as 0), as
/// [`systematic`] accumulates them, at the end of every block of
/// [`SUM_BLOCK`] items (and of the last, shorter one): a table of a
/// sixteenth of the items' size, which stays in cache where the draws
/// search it.
pub(crate) fn running_sums(p: &[f32], cum: &mut Vec<f64>) {
    cum.clear();
    let mut acc = 0.0f64;
    for block in p.chunks(SUM_BLOCK) {
        for &pi in block {
            acc = add_clamped(acc, pi);
        }
        cum.push(acc);
    }
}

/// `acc + p` with `p` clamped to `[0, 1]` and NaN or non-positive `p`
/// adding nothing: the one step of every running sum here.
#[inline(always)]
fn add_clamped(acc: f64, p: f32) -> f64 {
    if p > 0.0 {
        acc + f64::from(p.min(1.0))
    } else {
        acc
    }
}

/// [`systematic`] with the block sums precomputed ([`running_sums`]): the
/// same items (the sums within a block are redone from the previous
/// block's in the same order, so they are bit for bit [`systematic`]'s),
/// found by a binary search among the blocks, from the last one on, and a
/// scan of one block instead of adding up every probability.
pub(crate) fn systematic_in(p: &[f32], cum: &[f64], u: f32, mut take: impl FnMut(usize, f32)) {
    let total = cum.last().copied().unwrap_or(0.0);
    let mut next = f64::from(u);
    let mut b = 0usize;
    while next < total {
        // The first block whose sum passes `next`; the points increase, so
        // the search goes on from the last one.
        b += cum
            .get(b..)
            .map_or(0, |rest| rest.partition_point(|&c| c <= next));
        let first = b * SUM_BLOCK;
        let Some(block) = p.get(first..(first + SUM_BLOCK).min(p.len())) else {
            break;
        };
        let mut acc = if b == 0 { 0.0 } else { cum[b - 1] };
        let mut found = None;
        for (k, &pi) in block.iter().enumerate() {
            acc = add_clamped(acc, pi);
            if next < acc {
                found = Some(first + k);
                break;
            }
        }
        // A block whose sum passes `next` holds the item (the same sums);
        // none found could only be a table not made from `p`.
        let Some(i) = found else { break };
        take(i, p[i].min(1.0));
        next += 1.0;
    }
}

/// Draws `m` items with replacement by an inclusive CDF over `n` items
/// (`cdf(i)` in `f64`, non-decreasing, exactly 1 at the last), at the systematic
/// points `(q + u) / m`, `q < m`: calls `take(i, p_i)` for each draw, `p_i =
/// cdf(i) - cdf(i - 1)` the item's probability per draw. Each point is
/// uniform on its stratum, so `sum_draws x_i / (m p_i)` is an unbiased
/// estimate of the sum of `x` over the items of positive probability (an
/// item whose step is 0 is never drawn). `u` is uniform in `[0, 1)`, an
/// `f64`, so that the probabilities are the CDF's steps to 2^-53, however
/// small. Each point costs a binary search; nothing is built.
pub(crate) fn cdf_draws(
    n: usize,
    cdf: impl Fn(usize) -> f64,
    m: u32,
    u: f64,
    mut take: impl FnMut(usize, f64),
) {
    systematic_points(n, &cdf, m, u, |i, _| {
        let below = if i == 0 { 0.0 } else { cdf(i - 1) };
        take(i, cdf(i) - below);
    });
}

/// The search of [`cdf_draws`] and [`block_draws`]: for each systematic
/// point `t = (q + u) / m`, `q < m`, the first item `i` whose inclusive
/// `cdf(i)` passes `t` (a binary search from the previous point's item
/// on: the points increase), passed to `visit(i, t)`; stops at a point no
/// item's CDF passes (only a CDF that does not end at 1).
fn systematic_points(
    n: usize,
    cdf: impl Fn(usize) -> f64,
    m: u32,
    u: f64,
    mut visit: impl FnMut(usize, f64),
) {
    let mut i = 0usize;
    for q in 0..m {
        let t = (f64::from(q) + u) / f64::from(m);
        let (mut lo, mut hi) = (i, n);
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if cdf(mid) <= t {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        i = lo;
        if i >= n {
            break;
        }
        visit(i, t);
    }
}

/// Draws `m` items by a two-level table: a block by the inclusive,
/// strictly increasing fixed-point `cdf` over the blocks (in units of
/// `1 / BLOCK_CDF_ONE`, exactly [`BLOCK_CDF_ONE`] at the last), at the
/// systematic points `(q + u) / m` as [`cdf_draws`] draws, then an item of
/// that block by `pick(b, r)`, `r` in `[0, 1)` where the point falls within
/// the block's step, which returns the item and its probability within the
/// block (the item whose share of the block's weights holds `r`: the
/// points stay systematic over the items, so that an item whose
/// probability is at most `1 / m` is drawn at most once). Calls `take(i,
/// p)` for each draw, `p` the item's probability per draw, `(cdf[b] -
/// cdf[b - 1]) / BLOCK_CDF_ONE p_within`, so that `sum_draws x_i / (m p_i)`
/// is an unbiased estimate of `sum_i x_i`. The cost is that of the blocks
/// drawn, not of the items.
pub(crate) fn block_draws(
    cdf: &[u32],
    m: u32,
    u: f64,
    mut pick: impl FnMut(usize, f64) -> Option<(usize, f64)>,
    mut take: impl FnMut(usize, f64),
) {
    let one = f64::from(BLOCK_CDF_ONE);
    let at = |b: usize| f64::from(cdf[b]) / one;
    systematic_points(cdf.len(), at, m, u, |b, t| {
        let below = if b == 0 { 0.0 } else { at(b - 1) };
        let pb = at(b) - below;
        let r = ((t - below) / pb).clamp(0.0, 1.0 - f64::EPSILON);
        if let Some((i, within)) = pick(b, r) {
            take(i, pb * within);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use lls_core::sampling::Rng;

    /// Deterministic pseudo-random weights in (0, 1], a few of them huge.
    fn weights(n: usize) -> Vec<f32> {
        let mut rng = Rng::new(7, 0, n as u64);
        (0..n)
            .map(|i| {
                let w = rng.next_f32().max(1e-6);
                if i % 17 == 3 { w * 1e4 } else { w }
            })
            .collect()
    }

    #[test]
    fn inclusion_probabilities_spend_the_budget_and_cap_at_one() {
        let mut p = Vec::new();
        for (n, budget) in [(100, 10u32), (1000, 64), (50, 49), (7, 3)] {
            let w = weights(n);
            inclusion_probabilities(&w, budget, &mut p);
            assert_eq!(p.len(), n);
            let sum: f64 = p.iter().map(|&x| f64::from(x)).sum();
            assert!(
                (sum - f64::from(budget)).abs() < 1e-3,
                "n {n} budget {budget}: sum {sum}"
            );
            assert!(p.iter().all(|&x| x > 0.0 && x <= 1.0), "{p:?}");
            // The huge weights are certain; the rest proportional.
            if n >= 100 {
                for i in (3..n).step_by(17) {
                    assert_eq!(p[i], 1.0, "item {i}");
                }
            }
            let free: Vec<(f32, f32)> = p
                .iter()
                .zip(&w)
                .filter(|x| *x.0 < 1.0)
                .map(|(&a, &b)| (a, b))
                .collect();
            if let Some(&(p0, w0)) = free.first() {
                for &(pi, wi) in &free {
                    assert!(
                        (pi / wi - p0 / w0).abs() <= 1e-4 * (p0 / w0),
                        "not proportional"
                    );
                }
            }
        }
        // No budget, or a budget above the count: everything, certainly.
        for budget in [0u32, 100, 1000] {
            inclusion_probabilities(&weights(100), budget, &mut p);
            assert!(p.iter().all(|&x| x == 1.0));
        }
        // Zero weights are never drawn; all-zero weights draw nothing.
        inclusion_probabilities(&[0.0, 1.0, 0.0, 1.0, 2.0], 2, &mut p);
        assert_eq!(p[0], 0.0);
        assert_eq!(p[2], 0.0);
        inclusion_probabilities(&[0.0; 8], 2, &mut p);
        assert!(p.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn cdf_draws_take_each_item_with_its_step() {
        // Steps of a CDF with a zero step (item 2, never drawn) and one
        // wider than a stratum (item 0, drawn several times per call).
        let cdf = [0.4f32, 0.55, 0.55, 0.9, 1.0];
        let x = [2.0f64, 0.5, 7.0, 1.5, 0.25];
        let want: f64 = x
            .iter()
            .enumerate()
            .filter(|&(i, _)| i != 2)
            .map(|(_, v)| v)
            .sum();
        for m in [1u32, 3, 4, 16] {
            let runs = 10_000;
            let mut est = 0.0f64;
            let mut hits = [0u32; 5];
            for j in 0..runs {
                let u = (f64::from(j) + 0.5) / f64::from(runs);
                let mut draws = 0;
                cdf_draws(
                    cdf.len(),
                    |i| f64::from(cdf[i]),
                    m,
                    u,
                    |i, p| {
                        let lo = if i == 0 { 0.0 } else { f64::from(cdf[i - 1]) };
                        assert_eq!(p, f64::from(cdf[i]) - lo);
                        est += x[i] / (f64::from(m) * p);
                        hits[i] += 1;
                        draws += 1;
                    },
                );
                assert_eq!(draws, m);
            }
            assert_eq!(hits[2], 0);
            let mean = est / f64::from(runs);
            assert!((mean / want - 1.0).abs() < 1e-3, "m {m}: {mean} vs {want}");
        }
    }

    #[test]
    fn block_draws_are_unbiased_and_take_each_item_with_its_probability() {
        use lls_core::records::PARTIAL_BLOCK as B;
        for (n, m) in [
            (1usize, 1u32),
            (15, 3),
            (16, 1),
            (17, 4),
            (100, 4),
            (333, 12),
        ] {
            // Uneven weights; a block CDF from some other weights (any
            // strictly increasing CDF keeps the draws unbiased).
            let w: Vec<f32> = (0..n)
                .map(|i| (i as f32 * 0.37).sin().abs() + 0.2)
                .collect();
            let nb = n.div_ceil(B);
            let mut cdf = Vec::new();
            let mut acc = 0.0f64;
            let stored: Vec<f64> = (0..nb).map(|b| 1.0 + (b % 3) as f64).collect();
            let total: f64 = stored.iter().sum();
            for (b, s) in stored.iter().enumerate() {
                acc += s;
                cdf.push(if b + 1 == nb {
                    BLOCK_CDF_ONE
                } else {
                    (acc / total * f64::from(BLOCK_CDF_ONE)) as u32
                });
            }
            let x: Vec<f64> = (0..n).map(|i| (i as f64).sin().abs() + 0.05).collect();
            let exact: f64 = x.iter().sum();
            let mut hits = vec![0.0f64; n];
            let mut want = vec![0.0f64; n];
            for (b, block) in w.chunks(B).enumerate() {
                let one = f64::from(BLOCK_CDF_ONE);
                let lo = if b == 0 {
                    0.0
                } else {
                    f64::from(cdf[b - 1]) / one
                };
                let pb = f64::from(cdf[b]) / one - lo;
                let sum: f64 = block.iter().map(|&v| f64::from(v)).sum();
                for (k, &v) in block.iter().enumerate() {
                    want[b * B + k] = pb * f64::from(v) / sum;
                }
            }
            let runs = 40_000;
            let mut est = 0.0f64;
            for j in 0..runs {
                let u = (f64::from(j) + 0.5) / f64::from(runs);
                let mut draws = 0;
                let mut drawn = vec![0u32; n];
                block_draws(
                    &cdf,
                    m,
                    u,
                    |b, r| {
                        assert!((0.0..1.0).contains(&r), "{r}");
                        let block = &w[b * B..(b * B + B).min(n)];
                        let sum: f64 = block.iter().map(|&v| f64::from(v)).sum();
                        let mut t = r * sum;
                        for (k, &v) in block.iter().enumerate() {
                            t -= f64::from(v);
                            if t < 0.0 || k + 1 == block.len() {
                                return Some((b * B + k, f64::from(v) / sum));
                            }
                        }
                        None
                    },
                    |i, p| {
                        assert!((p - want[i]).abs() <= 1e-6 * want[i], "item {i}: {p}");
                        hits[i] += 1.0;
                        est += x[i] / (f64::from(m) * p);
                        draws += 1;
                        drawn[i] += 1;
                    },
                );
                assert_eq!(draws, m, "n {n}");
                // The points are systematic over the items too: an item of
                // probability at most 1 / m is drawn at most once.
                for i in 0..n {
                    if f64::from(m) * want[i] <= 1.0 - 1e-9 {
                        assert!(drawn[i] <= 1, "n {n} m {m}: item {i} drawn {}", drawn[i]);
                    }
                }
            }
            let mean = est / f64::from(runs);
            assert!(
                (mean / exact - 1.0).abs() < 0.01,
                "n {n} m {m}: {mean} vs {exact}"
            );
            // Each item's share of the draws, within five standard
            // deviations of its probability.
            let draws = f64::from(runs) * f64::from(m);
            for i in 0..n {
                let f = hits[i] / draws;
                let sigma = (want[i] / draws).sqrt();
                assert!(
                    (f - want[i]).abs() < 5.0 * sigma,
                    "item {i}: {f} vs {}",
                    want[i]
                );
            }
        }
    }

    #[test]
    fn systematic_sampling_takes_each_item_with_its_probability() {
        let mut p = Vec::new();
        inclusion_probabilities(&weights(40), 9, &mut p);
        let n = 200_000;
        let mut hits = vec![0u32; p.len()];
        for j in 0..n {
            let u = (j as f32 + 0.5) / n as f32;
            let mut taken = 0;
            systematic(&p, u, |i, pi| {
                assert_eq!(pi, p[i]);
                hits[i] += 1;
                taken += 1;
            });
            assert!((8..=10).contains(&taken), "{taken} draws for a budget of 9");
        }
        for (i, &h) in hits.iter().enumerate() {
            let f = f64::from(h) / f64::from(n);
            assert!(
                (f - f64::from(p[i])).abs() < 1e-4,
                "item {i}: {f} vs {}",
                p[i]
            );
        }
        // The block-sums variant takes the same items, whatever the
        // number of items against the block size (zero weights included).
        let mut cum = Vec::new();
        for (n, budget) in [
            (40, 9),
            (1, 1),
            (15, 3),
            (16, 5),
            (17, 5),
            (33, 32),
            (1000, 16),
        ] {
            let mut w = weights(n);
            for x in w.iter_mut().step_by(7) {
                *x = 0.0;
            }
            let mut p = Vec::new();
            inclusion_probabilities(&w, budget, &mut p);
            running_sums(&p, &mut cum);
            assert_eq!(cum.len(), n.div_ceil(SUM_BLOCK));
            for j in 0..1000 {
                let u = (j as f32 + 0.25) / 1000.0;
                let (mut a, mut b) = (Vec::new(), Vec::new());
                systematic(&p, u, |i, pi| a.push((i, pi)));
                systematic_in(&p, &cum, u, |i, pi| b.push((i, pi)));
                assert_eq!(a, b, "n {n} budget {budget} u {u}");
            }
        }
        // Unbiased: the mean of sum_taken x_i / p_i is sum x_i.
        let x: Vec<f64> = (0..p.len()).map(|i| (i as f64).sin().abs() + 0.1).collect();
        let mut est = 0.0f64;
        for j in 0..n {
            let u = (j as f32 + 0.5) / n as f32;
            systematic(&p, u, |i, pi| est += x[i] / f64::from(pi));
        }
        let sum: f64 = x.iter().sum();
        assert!((est / f64::from(n) / sum - 1.0).abs() < 1e-3);
    }
}
