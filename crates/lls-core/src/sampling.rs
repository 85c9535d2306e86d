//! Counter-based random numbers, Owen-scrambled Sobol points and sample
//! warps.
//!
//! Every random number in lls is a pure function of a few integers: a seed,
//! a stream (what the number is for) and an index (which item it is for).
//! [`hash3`] mixes them; [`Rng`] turns one such triple into a sequence by
//! hashing an internal counter too. Nothing depends on thread scheduling.
//!
//! [`OwenSobol`] gives randomised low-discrepancy points (Owen-scrambled 2D
//! Sobol points, one independently shuffled sequence per dimension pair),
//! and the warps map unit-square samples to the hemisphere, sphere and
//! triangle.

use glam::Vec3;

/// The largest `f32` below one, `1 - 2^-24`.
pub const ONE_MINUS_EPSILON_F32: f32 = 1.0 - f32::EPSILON / 2.0;

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// A strong 64-bit bijective mixer (the splitmix64 / Stafford "Mix13"
/// finaliser): every input bit affects every output bit.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hashes a `(seed, stream, index)` triple to 64 well-mixed bits.
///
/// Each word is folded in through a bijective mixer, so for a fixed prefix the
/// map from the last word to the hash is a bijection: distinct indices never
/// collide within one `(seed, stream)`.
#[inline]
pub fn hash3(seed: u64, stream: u64, index: u64) -> u64 {
    let h = mix64(seed.wrapping_add(GOLDEN));
    let h = mix64(h ^ stream.wrapping_add(0x6A09_E667_F3BC_C909));
    mix64(h ^ index.wrapping_add(0xBB67_AE85_84CA_A73B))
}

/// A counter-based random number generator.
///
/// Its key is derived from `(seed, stream, index)` and each call hashes the
/// key with an internal counter, so two generators built from the same triple
/// produce the same sequence wherever and whenever they run.
#[derive(Clone, Debug)]
pub struct Rng {
    key0: u64,
    key1: u64,
    counter: u64,
}

impl Rng {
    /// Creates the generator for one `(seed, stream, index)` triple.
    pub fn new(seed: u64, stream: u64, index: u64) -> Rng {
        let key0 = hash3(seed, stream, index);
        Rng {
            key0,
            key1: mix64(key0 ^ 0x3C6E_F372_FE94_F82B),
            counter: 0,
        }
    }

    /// Returns 64 uniformly distributed bits and advances the counter.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let c = self.counter;
        self.counter = self.counter.wrapping_add(1);
        mix64(mix64(self.key0 ^ c.wrapping_mul(GOLDEN)).wrapping_add(self.key1))
    }

    /// Returns a uniform `f32` in `[0, 1)` (a multiple of `2^-24`, never 1).
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Returns a uniform `f64` in `[0, 1)` (a multiple of `2^-53`, never 1).
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// An orthonormal basis `(t, b)` completing the unit vector `n` so that
/// `(t, b, n)` is right-handed (Duff et al. 2017, "Building an Orthonormal
/// Basis, Revisited": branchless, no singularity).
pub fn orthonormal_basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    let t = Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x);
    let bt = Vec3::new(b, sign + n.y * n.y * a, -n.y);
    (t, bt)
}

/// Clamps a unit-square coordinate into `[0, 1]`, mapping NaN to 0.
#[inline]
fn unit(u: f32) -> f32 {
    if u > 0.0 { u.min(1.0) } else { 0.0 }
}

/// Cosine-weighted direction on the hemisphere around local `+z`
/// (pdf `cos(theta) / pi`), through the concentric disk mapping
/// (Shirley and Chiu 1997).
pub fn cosine_hemisphere(u1: f32, u2: f32) -> Vec3 {
    let ox = 2.0 * unit(u1) - 1.0;
    let oy = 2.0 * unit(u2) - 1.0;
    if ox == 0.0 && oy == 0.0 {
        return Vec3::Z;
    }
    let (r, theta) = if ox.abs() > oy.abs() {
        (ox, std::f32::consts::FRAC_PI_4 * (oy / ox))
    } else {
        (
            oy,
            std::f32::consts::FRAC_PI_2 - std::f32::consts::FRAC_PI_4 * (ox / oy),
        )
    };
    let x = r * theta.cos();
    let y = r * theta.sin();
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    Vec3::new(x, y, z)
}

/// Uniformly distributed direction on the unit sphere (pdf `1 / (4 pi)`).
pub fn uniform_sphere(u1: f32, u2: f32) -> Vec3 {
    let z = 1.0 - 2.0 * unit(u1);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * std::f32::consts::PI * unit(u2);
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Barycentrics `(b0, b1, b2)` of a point uniformly distributed over a
/// triangle's area, from two unit-square coordinates.
///
/// Uses the low-distortion square-to-triangle map of Heitz (2019, as in
/// pbrt-v4). `b1` and `b2` are rounded down to multiples of `2^-24`, so
/// `b0 = 1 - b1 - b2` and the sum `b0 + b1 + b2` are exact: all three are in
/// `[0, 1]` and add up to exactly 1.
pub fn uniform_triangle(u1: f32, u2: f32) -> (f32, f32, f32) {
    let u1 = unit(u1);
    let u2 = unit(u2);
    let (b1, b2) = if u1 < u2 {
        let b1 = u1 / 2.0;
        (b1, u2 - b1)
    } else {
        let b2 = u2 / 2.0;
        (u1 - b2, b2)
    };
    const SCALE: f32 = (1u32 << 24) as f32;
    let q1 = (b1 * SCALE).floor().max(0.0);
    let q2 = (b2 * SCALE).floor().max(0.0).min(SCALE - q1);
    let b1 = q1 / SCALE;
    let b2 = q2 / SCALE;
    (1.0 - b1 - b2, b1, b2)
}

/// Nested uniform (Owen) scrambling of the bits of `x` keyed by `seed`: bit
/// `k` is flipped by a function of `seed` and the bits above it, so values
/// that share their top `j` bits still share them after (aligned blocks of
/// `2^k` values map onto aligned blocks). Burley (2020), "Practical
/// Hash-based Owen Scrambling", with the Laine-Karras permutation run on
/// the reversed bits.
#[inline]
pub fn owen_scramble(x: u32, seed: u32) -> u32 {
    let mut v = x.reverse_bits();
    v = v.wrapping_add(seed);
    v ^= v.wrapping_mul(0x6c50_b47c);
    v ^= v.wrapping_mul(0xb82f_1e52);
    v ^= v.wrapping_mul(0xc7af_e638);
    v ^= v.wrapping_mul(0x8d22_f6e6);
    v.reverse_bits()
}

/// The first two dimensions of the Sobol sequence at `index` (van der
/// Corput and the Pascal-matrix dimension), as 32-bit fractions: a
/// (0, 2)-sequence, so every aligned block of `2^k` consecutive indices is
/// a (0, k, 2)-net (one point in each of the `2^k` elementary intervals of
/// every shape).
///
/// The second dimension is the XOR of the generator columns of the index's
/// set bits (column `k + 1` is column `k` XOR itself shifted right once);
/// it is taken a byte of the index at a time from `SOBOL2_BYTES`, the
/// same bits as the bit-by-bit loop (`sobol2_bits_loop`, the tests'
/// reference) in a fraction of the time.
#[inline]
pub fn sobol2_bits(index: u32) -> (u32, u32) {
    (index.reverse_bits(), by_bytes(&SOBOL2_BYTES, index))
}

/// Per byte `k` of an index and value `b` of that byte, the XOR of the
/// second Sobol dimension's generator columns `8k .. 8k + 8` that `b`
/// selects ([`sobol2_bits`]).
const SOBOL2_BYTES: [[u32; 256]; 4] = byte_tables(&sobol_columns(1, 0, &[1]));

/// Byte tables of Sobol dimension 3 ([`sobol4_bits`]).
const SOBOL3_BYTES: [[u32; 256]; 4] = byte_tables(&sobol_columns(2, 1, &[1, 3]));
/// Byte tables of Sobol dimension 4 ([`sobol4_bits`]).
const SOBOL4_BYTES: [[u32; 256]; 4] = byte_tables(&sobol_columns(3, 1, &[1, 3, 1]));

/// The 32 generator columns of a Sobol dimension from its primitive
/// polynomial (degree `s`, inner coefficients `a`, most significant first)
/// and initial direction numbers `m` (Joe and Kuo 2008, the table
/// `new-joe-kuo-6.21201`): `v_k = m_k 2^(32-k)` for `k <= s`, then
/// `v_k = v_(k-s) ^ (v_(k-s) >> s) ^ XOR_j a_j v_(k-j)`.
const fn sobol_columns(s: usize, a: u32, m: &[u32]) -> [u32; 32] {
    let mut v = [0u32; 32];
    let mut k = 0;
    while k < 32 {
        if k < s {
            v[k] = m[k] << (31 - k);
        } else {
            let mut x = v[k - s] ^ (v[k - s] >> s);
            let mut j = 1;
            while j < s {
                if (a >> (s - 1 - j)) & 1 == 1 {
                    x ^= v[k - j];
                }
                j += 1;
            }
            v[k] = x;
        }
        k += 1;
    }
    v
}

/// Per byte `k` of an index and value `b` of that byte, the XOR of the
/// columns `8k .. 8k + 8` that `b` selects.
const fn byte_tables(cols: &[u32; 32]) -> [[u32; 256]; 4] {
    let mut t = [[0u32; 256]; 4];
    let mut byte = 0;
    while byte < 4 {
        let mut b = 0;
        while b < 256 {
            let mut y = 0u32;
            let mut j = 0;
            while j < 8 {
                if (b >> j) & 1 == 1 {
                    y ^= cols[8 * byte + j];
                }
                j += 1;
            }
            t[byte][b] = y;
            b += 1;
        }
        byte += 1;
    }
    t
}

#[inline]
fn by_bytes(t: &[[u32; 256]; 4], index: u32) -> u32 {
    let b = index.to_le_bytes();
    t[0][b[0] as usize] ^ t[1][b[1] as usize] ^ t[2][b[2] as usize] ^ t[3][b[3] as usize]
}

/// The first four dimensions of the Sobol sequence at `index`, as 32-bit
/// fractions: every aligned block of `2^k` consecutive indices is a
/// (3, k, 4)-net, so a decision that depends on all four at once (where a
/// light path leaves its emitter *and* in which direction: whether it
/// goes through a window) is stratified jointly, not only in each pair.
#[inline]
pub fn sobol4_bits(index: u32) -> [u32; 4] {
    let (x, y) = sobol2_bits(index);
    [
        x,
        y,
        by_bytes(&SOBOL3_BYTES, index),
        by_bytes(&SOBOL4_BYTES, index),
    ]
}

/// [`sobol2_bits`]'s second dimension bit by bit: the reference its byte
/// tables are checked against.
#[cfg(test)]
fn sobol2_bits_loop(index: u32) -> u32 {
    let mut y = 0u32;
    let mut v = 1u32 << 31;
    let mut i = index;
    while i != 0 {
        if i & 1 == 1 {
            y ^= v;
        }
        i >>= 1;
        v ^= v >> 1;
    }
    y
}

/// Owen-scrambled 2D Sobol points, one sequence per dimension pair: the
/// points of one item (a camera sample, a light path) at its `index` in a
/// sequence keyed by `key`.
///
/// Each pair's sequence has its indices shuffled by a nested uniform
/// scramble of their own (so that the pairs are independent; Burley 2020),
/// which maps aligned blocks of `2^k` indices onto aligned blocks: every
/// aligned run of `2^k` items is, in every pair, a (0, k, 2)-net. Every
/// point is uniform on `[0, 1)^2` by itself (Owen scrambling), so an
/// estimate that uses them is as unbiased as with independent numbers.
#[derive(Clone, Copy, Debug)]
pub struct OwenSobol {
    key: u64,
    index: u32,
}

impl OwenSobol {
    /// The points of item `index` of the sequences keyed by `key`. Past
    /// 2^32 items the indices wrap: the points stay uniform, only their
    /// stratification weakens.
    pub fn new(key: u64, index: u64) -> OwenSobol {
        OwenSobol {
            key,
            index: index as u32,
        }
    }

    /// The points of sample `s` (of `spp`) of pixel `(x, y)`, in
    /// screen-space order (Ahmed and Wonka 2020, "Screen-Space Blue-Noise
    /// Diffusion of Monte Carlo Sampling Error via Hierarchical Ordering of
    /// Pixels"), keyed by `(seed, stream)` (a frame's own): the index is
    /// `morton(x, y) * spp + s`, so for a power-of-two `spp` a pixel's
    /// samples and a `2^k x 2^k` block's samples are aligned runs, stratified
    /// within the pixel and across the block, and the errors of
    /// neighbouring pixels cancel instead of adding.
    pub fn screen(seed: u64, stream: u64, x: u32, y: u32, spp: u32, s: u32) -> OwenSobol {
        let index = morton2(x, y).wrapping_mul(u64::from(spp)) + u64::from(s);
        OwenSobol::new(hash3(seed, stream, 0x5CA7_7E2E), index)
    }

    /// The point of dimension pair `pair`, in `[0, 1)^2` (multiples of
    /// `2^-24`).
    #[inline]
    pub fn pair(&self, pair: u32) -> (f32, f32) {
        let h = mix64(self.key ^ u64::from(pair).wrapping_mul(GOLDEN));
        let shuffled = owen_scramble(self.index, h as u32);
        let (x, y) = sobol2_bits(shuffled);
        let x = owen_scramble(x, (h >> 32) as u32);
        let y = owen_scramble(y, mix64(h) as u32);
        const SCALE: f32 = 1.0 / (1u32 << 24) as f32;
        ((x >> 8) as f32 * SCALE, (y >> 8) as f32 * SCALE)
    }

    /// The point of 4D sequence `quad` (a sequence of its own, apart from
    /// every [`pair`](Self::pair)'s), in `[0, 1)^4`: one shuffle of the
    /// index for all four coordinates, so they are stratified jointly
    /// ([`sobol4_bits`]), not as two independent pairs. Each coordinate is
    /// uniform by itself.
    #[inline]
    pub fn quad(&self, quad: u32) -> [f32; 4] {
        let h = mix64(self.key ^ u64::from(quad).wrapping_mul(GOLDEN) ^ QUAD_KEY);
        let shuffled = owen_scramble(self.index, h as u32);
        let bits = sobol4_bits(shuffled);
        let mut k = h;
        const SCALE: f32 = 1.0 / (1u32 << 24) as f32;
        bits.map(|b| {
            k = mix64(k);
            (owen_scramble(b, k as u32) >> 8) as f32 * SCALE
        })
    }
}

/// Keeps [`OwenSobol::quad`]'s scrambles apart from [`OwenSobol::pair`]'s.
const QUAD_KEY: u64 = 0x0A4D_5EED_0000_0004;

/// Interleaves the bits of `x` and `y` (`x` in the even bits): the Morton
/// (Z-order) index of a pixel, under which every aligned `2^k x 2^k` block
/// of pixels is a run of `4^k` consecutive indices.
#[inline]
pub fn morton2(x: u32, y: u32) -> u64 {
    fn spread(v: u32) -> u64 {
        let mut v = u64::from(v);
        v = (v | (v << 16)) & 0x0000_FFFF_0000_FFFF;
        v = (v | (v << 8)) & 0x00FF_00FF_00FF_00FF;
        v = (v | (v << 4)) & 0x0F0F_0F0F_0F0F_0F0F;
        v = (v | (v << 2)) & 0x3333_3333_3333_3333;
        v = (v | (v << 1)) & 0x5555_5555_5555_5555;
        v
    }
    spread(x) | (spread(y) << 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sobol2_byte_tables_equal_the_bit_loop() {
        let mut r = Rng::new(5, 0, 0);
        let edge = [0u32, 1, 2, 3, 255, 256, 65535, 65536, 1 << 31, u32::MAX];
        for i in edge
            .into_iter()
            .chain((0..100_000).map(|_| r.next_u64() as u32))
        {
            assert_eq!(sobol2_bits(i).1, sobol2_bits_loop(i), "index {i}");
            assert_eq!(sobol2_bits(i).0, i.reverse_bits());
        }
    }

    #[test]
    fn hash3_depends_on_every_word() {
        let base = hash3(1, 2, 3);
        assert_eq!(base, hash3(1, 2, 3));
        assert_ne!(base, hash3(0, 2, 3));
        assert_ne!(base, hash3(1, 3, 3));
        assert_ne!(base, hash3(1, 2, 4));
        // Swapping words must change the hash.
        assert_ne!(hash3(1, 2, 3), hash3(2, 1, 3));
        assert_ne!(hash3(1, 2, 3), hash3(1, 3, 2));
    }

    #[test]
    fn hash3_avalanche() {
        // Flipping one input bit flips about half the output bits.
        let mut total = 0u64;
        let mut n = 0u64;
        for i in 0..64u64 {
            for bit in 0..64 {
                let a = hash3(7, 11, i);
                let b = hash3(7, 11, i ^ (1 << bit));
                total += (a ^ b).count_ones() as u64;
                n += 1;
            }
        }
        let mean = total as f64 / n as f64;
        assert!((mean - 32.0).abs() < 0.5, "mean flipped bits {mean}");
    }

    #[test]
    fn rng_is_deterministic_and_streams_differ() {
        let mut a = Rng::new(42, 1, 5);
        let mut b = Rng::new(42, 1, 5);
        let xs: Vec<u64> = (0..100).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..100).map(|_| b.next_u64()).collect();
        assert_eq!(xs, ys);
        let mut c = Rng::new(42, 2, 5);
        let zs: Vec<u64> = (0..100).map(|_| c.next_u64()).collect();
        assert_ne!(xs, zs);
        let mut d = Rng::new(42, 1, 6);
        assert_ne!(xs[0], d.next_u64());
        // A clone continues the same sequence.
        let mut e = Rng::new(9, 9, 9);
        e.next_u64();
        let mut f = e.clone();
        assert_eq!(e.next_u64(), f.next_u64());
    }

    /// Chi-square statistic of `n` samples over `bins` equal bins.
    fn chi_square(samples: impl Iterator<Item = f64>, bins: usize) -> f64 {
        let mut counts = vec![0u64; bins];
        let mut n = 0u64;
        for x in samples {
            assert!((0.0..1.0).contains(&x), "sample {x} out of [0,1)");
            counts[((x * bins as f64) as usize).min(bins - 1)] += 1;
            n += 1;
        }
        let expected = n as f64 / bins as f64;
        counts
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum()
    }

    #[test]
    fn rng_uniformity_chi_square() {
        // 99 degrees of freedom: the 99.9% quantile is about 148.2.
        let mut rng = Rng::new(1234, 0, 0);
        let chi = chi_square((0..200_000).map(|_| rng.next_f32() as f64), 100);
        assert!(chi < 148.2, "f32 chi-square {chi}");
        let mut rng = Rng::new(1234, 1, 0);
        let chi = chi_square((0..200_000).map(|_| rng.next_f64()), 100);
        assert!(chi < 148.2, "f64 chi-square {chi}");
        // Across indices (first draw of many generators), as bake uses them.
        let chi = chi_square(
            (0..200_000u64).map(|i| Rng::new(5, 3, i).next_f32() as f64),
            100,
        );
        assert!(chi < 148.2, "cross-index chi-square {chi}");
    }

    #[test]
    fn rng_pairs_are_uniform_in_2d() {
        // Consecutive pairs over a 16x16 grid: 255 dof, 99.9% quantile ~ 330.5.
        let mut rng = Rng::new(77, 0, 0);
        let bins = 16usize;
        let mut counts = vec![0u64; bins * bins];
        let n = 256_000;
        for _ in 0..n {
            let x = (rng.next_f32() * bins as f32) as usize;
            let y = (rng.next_f32() * bins as f32) as usize;
            counts[y * bins + x] += 1;
        }
        let e = n as f64 / (bins * bins) as f64;
        let chi: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        assert!(chi < 330.5, "2-D chi-square {chi}");
    }

    #[test]
    fn next_f32_never_one() {
        // The largest possible output is 1 - 2^-24.
        let top = (u64::MAX >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
        assert!(top < 1.0);
        assert_eq!(top, ONE_MINUS_EPSILON_F32);
        let top64 = (u64::MAX >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        assert!(top64 < 1.0);
    }

    #[test]
    fn onb_is_orthonormal_and_right_handed() {
        let mut rng = Rng::new(1, 2, 3);
        let mut normals: Vec<Vec3> = (0..2000)
            .map(|_| uniform_sphere(rng.next_f32(), rng.next_f32()))
            .collect();
        normals.extend([Vec3::Z, -Vec3::Z, Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y]);
        normals.push(Vec3::new(0.0, 1e-20, -1.0).normalize());
        for n in normals {
            let (t, b) = orthonormal_basis(n);
            assert!((t.length() - 1.0).abs() < 1e-5, "{n} {t}");
            assert!((b.length() - 1.0).abs() < 1e-5, "{n} {b}");
            assert!(t.dot(n).abs() < 1e-5 && b.dot(n).abs() < 1e-5 && t.dot(b).abs() < 1e-5);
            assert!((t.cross(b) - n).length() < 1e-5, "not right-handed at {n}");
        }
    }

    #[test]
    fn cosine_hemisphere_moments() {
        // For pdf cos(theta)/pi: E[z] = 2/3, E[z^2] = 1/2, E[x] = E[y] = 0,
        // E[x^2] = E[y^2] = 1/4.
        let n = 200_000;
        let mut sums = [0.0f64; 5];
        let mut rng = Rng::new(8, 0, 0);
        for _ in 0..n {
            let d = cosine_hemisphere(rng.next_f32(), rng.next_f32());
            assert!(d.z >= 0.0);
            assert!((d.length() - 1.0).abs() < 1e-5);
            let (x, y, z) = (d.x as f64, d.y as f64, d.z as f64);
            for (s, v) in sums.iter_mut().zip([z, z * z, x, y, x * x]) {
                *s += v;
            }
        }
        let m: Vec<f64> = sums.iter().map(|s| s / n as f64).collect();
        // Standard errors are ~0.0005 to 0.001; allow about 5 sigma.
        assert!((m[0] - 2.0 / 3.0).abs() < 0.003, "E[z] {}", m[0]);
        assert!((m[1] - 0.5).abs() < 0.003, "E[z^2] {}", m[1]);
        assert!(
            m[2].abs() < 0.005 && m[3].abs() < 0.005,
            "E[x] {} E[y] {}",
            m[2],
            m[3]
        );
        assert!((m[4] - 0.25).abs() < 0.003, "E[x^2] {}", m[4]);
    }

    #[test]
    fn cosine_hemisphere_histogram_matches_pdf() {
        // cos^2(theta) of a cosine-distributed direction is uniform on [0,1).
        let mut rng = Rng::new(9, 0, 0);
        let chi = chi_square(
            (0..100_000).map(|_| {
                let d = cosine_hemisphere(rng.next_f32(), rng.next_f32());
                ((d.z as f64) * (d.z as f64)).min(1.0 - 1e-12)
            }),
            50,
        );
        // 49 dof, 99.9% quantile ~ 85.4.
        assert!(chi < 85.4, "chi-square {chi}");
    }

    #[test]
    fn uniform_sphere_moments() {
        let mut rng = Rng::new(10, 0, 0);
        let n = 100_000;
        let mut mean = glam::DVec3::ZERO;
        let mut zz = 0.0f64;
        for _ in 0..n {
            let d = uniform_sphere(rng.next_f32(), rng.next_f32());
            assert!((d.length() - 1.0).abs() < 1e-5);
            mean += d.as_dvec3();
            zz += (d.z as f64).powi(2);
        }
        mean /= n as f64;
        assert!(mean.length() < 0.01, "mean {mean}");
        assert!((zz / n as f64 - 1.0 / 3.0).abs() < 0.005);
    }

    #[test]
    fn uniform_triangle_sums_exactly_to_one_and_is_uniform() {
        let mut rng = Rng::new(11, 0, 0);
        // Sub-triangle counts: split the triangle into 4 congruent parts by its
        // edge midpoints; each must get a quarter.
        let mut counts = [0u64; 4];
        let n = 200_000;
        let edge_cases = [
            (0.0, 0.0),
            (ONE_MINUS_EPSILON_F32, ONE_MINUS_EPSILON_F32),
            (1.0, 1.0),
            (0.0, 1.0),
            (1.0, 0.0),
            (f32::NAN, 0.5),
            (-3.0, 7.0),
        ];
        for (u1, u2) in edge_cases {
            let (b0, b1, b2) = uniform_triangle(u1, u2);
            assert_eq!(b0 + b1 + b2, 1.0, "({u1},{u2}) -> {b0} {b1} {b2}");
            assert!(b0 >= 0.0 && b1 >= 0.0 && b2 >= 0.0);
        }
        for _ in 0..n {
            let (b0, b1, b2) = uniform_triangle(rng.next_f32(), rng.next_f32());
            assert_eq!(b0 + b1 + b2, 1.0);
            assert_eq!(b0, 1.0 - b1 - b2);
            assert!(
                (0.0..=1.0).contains(&b0) && (0.0..=1.0).contains(&b1) && (0.0..=1.0).contains(&b2)
            );
            let k = if b0 > 0.5 {
                0
            } else if b1 > 0.5 {
                1
            } else if b2 > 0.5 {
                2
            } else {
                3
            };
            counts[k] += 1;
        }
        let e = n as f64 / 4.0;
        let chi: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        // 3 dof, 99.9% quantile ~ 16.3.
        assert!(chi < 16.3, "counts {counts:?}");
    }

    #[test]
    fn owen_scramble_keeps_aligned_blocks_together() {
        for seed in [0u32, 1, 0xDEAD_BEEF] {
            let mut seen = std::collections::BTreeSet::new();
            for x in 0..4096u32 {
                let y = owen_scramble(x << 20, seed);
                let z = owen_scramble((x << 20) | 0xF_FFFF, seed);
                // Values sharing their top k bits still share them.
                for k in [1u32, 4, 8, 12] {
                    assert_eq!(y >> (32 - k), z >> (32 - k), "seed {seed} x {x} k {k}");
                }
                seen.insert(y >> 20);
            }
            // A bijection of the top 12 bits.
            assert_eq!(seen.len(), 4096);
        }
    }

    #[test]
    fn sobol2_starts_as_the_textbook_sequence() {
        let f = |b: u32| f64::from(b) / 4294967296.0;
        let pts: Vec<(f64, f64)> = (0..4).map(sobol2_bits).map(|(x, y)| (f(x), f(y))).collect();
        assert_eq!(
            pts,
            vec![(0.0, 0.0), (0.5, 0.5), (0.25, 0.75), (0.75, 0.25)]
        );
    }

    #[test]
    fn sobol4_starts_as_joe_and_kuos_sequence() {
        // Dimensions 1-4 of the Joe-Kuo table in binary (not Gray-code)
        // order: v = 1/2, 1/4, 1/8 / 1/2, 3/4, 5/8 / 1/2, 3/4, 3/8 / 1/2,
        // 3/4, 1/8.
        let f = |b: u32| f64::from(b) / 4294967296.0;
        let pts: Vec<[f64; 4]> = (0..8).map(|i| sobol4_bits(i).map(f)).collect();
        assert_eq!(pts[1], [0.5, 0.5, 0.5, 0.5]);
        assert_eq!(pts[2], [0.25, 0.75, 0.75, 0.75]);
        assert_eq!(pts[3], [0.75, 0.25, 0.25, 0.25]);
        assert_eq!(pts[4], [0.125, 0.625, 0.375, 0.125]);
        assert_eq!(pts[6], [0.375, 0.375, 0.625, 0.875]);
        for i in 0..1000 {
            assert_eq!(sobol4_bits(i)[1], sobol2_bits_loop(i));
        }
    }

    /// Every aligned block of `2^m` quad points is a (3, m, 4)-net: each
    /// elementary box of volume `2^(3-m)` holds 8 points, in every shape;
    /// and its first two coordinates are a (0, m, 2)-net.
    #[test]
    fn quad_blocks_are_nets() {
        let m = 7u32;
        let n = 1u32 << m;
        for block in 0..2u32 {
            let pts: Vec<[f32; 4]> = (0..n)
                .map(|i| OwenSobol::new(11, u64::from(block * n + i)).quad(0))
                .collect();
            let k = m - 3;
            for a in 0..=k {
                for b in 0..=k - a {
                    for c in 0..=k - a - b {
                        let d = k - a - b - c;
                        let mut boxes = std::collections::BTreeMap::new();
                        for q in &pts {
                            let key = [a, b, c, d]
                                .iter()
                                .zip(q)
                                .map(|(&e, &x)| (x * (1u32 << e) as f32) as u32)
                                .collect::<Vec<_>>();
                            *boxes.entry(key).or_insert(0u32) += 1;
                        }
                        assert!(
                            boxes.len() == 1 << k && boxes.values().all(|&c| c == 8),
                            "block {block} shape {a} {b} {c} {d}"
                        );
                    }
                }
            }
            for shape in 0..=m {
                let mut cells = vec![0u32; n as usize];
                for q in &pts {
                    let cx = (q[0] * (1u32 << shape) as f32) as u32;
                    let cy = (q[1] * (1u32 << (m - shape)) as f32) as u32;
                    cells[(cx * (1 << (m - shape)) + cy) as usize] += 1;
                }
                assert!(cells.iter().all(|&c| c == 1), "block {block} shape {shape}");
            }
        }
    }

    /// Every aligned block of `2^m` points, scrambled or not, is a
    /// (0, m, 2)-net: one point in each elementary interval of area `2^-m`.
    #[test]
    fn screen_sobol_blocks_are_nets() {
        for m in [2u32, 4, 6] {
            let n = 1u32 << m;
            for block in 0..3u32 {
                for pair in 0..3 {
                    for shape in 0..=m {
                        let mut cells = vec![0u32; n as usize];
                        for i in 0..n {
                            let q = OwenSobol::new(7, u64::from(block * n + i)).pair(pair);
                            let cx = (q.0 * (1u32 << shape) as f32) as u32;
                            let cy = (q.1 * (1u32 << (m - shape)) as f32) as u32;
                            cells[(cx * (1 << (m - shape)) + cy) as usize] += 1;
                        }
                        assert!(
                            cells.iter().all(|&c| c == 1),
                            "m {m} block {block} pair {pair} shape {shape}"
                        );
                    }
                }
            }
        }
    }

    /// A 4x4 block of pixels at 4 spp is 64 consecutive indices.
    #[test]
    fn morton_blocks_are_runs() {
        let mut idx: Vec<u64> = (0..4)
            .flat_map(|y| (0..4).map(move |x| morton2(8 + x, 4 + y)))
            .collect();
        idx.sort();
        assert!(idx.windows(2).all(|w| w[1] == w[0] + 1));
        assert_eq!(idx[0] % 16, 0);
        assert_eq!(morton2(1, 0), 1);
        assert_eq!(morton2(0, 1), 2);
        assert_eq!(morton2(u32::MAX, u32::MAX), u64::MAX);
    }

    /// Scrambled points are uniform one by one: over many scramblings, one
    /// index's point falls in each quadrant equally often, and the pairs
    /// are independent of each other.
    #[test]
    fn screen_sobol_points_are_uniform_and_pairs_independent() {
        let mut counts = [0u32; 16];
        let n = 16000;
        for seed in 0..n {
            let q = OwenSobol::screen(seed, 3, 5, 9, 4, 1);
            let (a, b) = q.pair(0);
            let (c2, _) = q.pair(1);
            let k = (a * 2.0) as usize * 8 + (b * 2.0) as usize * 4 + (c2 * 4.0) as usize;
            counts[k] += 1;
        }
        let e = n as f64 / 16.0;
        let chi: f64 = counts.iter().map(|&c| (f64::from(c) - e).powi(2) / e).sum();
        // 15 dof, 99.9% quantile ~ 37.7.
        assert!(chi < 37.7, "counts {counts:?}");
    }
}
