//! Standard normals in bulk, for the jitter of resampled particles.
//!
//! Drawing them one at a time (`rand_distr`'s ziggurat on one xoshiro stream) was a fifth of
//! the update at 1e6 particles (measured): each draw waits on the previous state and
//! branches on a table. Here `LANES` xoshiro256++ streams step in lockstep, so each step is
//! a few vector instructions, and the uniforms become normals by Box-Muller, whose `ln`,
//! `sqrt` and polynomials vectorise too. There are no branches and no fused multiply-adds,
//! so every CPU gives the same bits.
//!
//! Choice: Box-Muller in `f32`. A jitter needs no more: 24-bit uniforms cut the tails at
//! 5.8 sigma (a draw beyond it has odds of 7e-9), and the normals are good to 1e-7. One
//! 64-bit step gives both uniforms of a pair, and the `ln`, `sqrt` and polynomials run on
//! twice the lanes a register holds in `f64`: the draws took about half the jitter in `f64`.

use crate::model::fastmath;

/// Streams stepped together: one AVX-512 register of u64, two AVX2 ones.
const LANES: usize = 8;

/// Normals one call of `next_batch` makes.
pub const BATCH: usize = 2 * LANES;

/// `LANES` xoshiro256++ generators, state word by word.
#[derive(Debug, Clone)]
pub struct Normals {
    s: [[u64; LANES]; 4],
    /// xoshiro's two rotations as shift pairs, `[23, 41, 45, 19]`, hidden from the
    /// optimiser (`Normals::new`).
    shifts: [u32; 4],
}

impl Normals {
    /// Streams seeded from `seed` through SplitMix64, so that near seeds give unrelated
    /// states (as xoshiro's authors recommend).
    pub fn new(seed: u64) -> Normals {
        let mut x = seed;
        let mut split_mix = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        let mut s = [[0u64; LANES]; 4];
        for lane in 0..LANES {
            for word in &mut s {
                word[lane] = split_mix();
            }
        }
        // A rotation the compiler can see (`rotate_left`, or shifts whose amounts add up to
        // 64) becomes one `rol` per lane below AVX-512, each moved out of its vector register
        // and back: 32 a batch. With the amounts opaque, the shifts stay in vector registers.
        let shifts = std::hint::black_box([23, 41, 45, 19]);
        Normals { s, shifts }
    }

    /// One xoshiro256++ step of every stream.
    #[inline(always)]
    fn next_u64s(&mut self) -> [u64; LANES] {
        let [s0, s1, s2, s3] = &mut self.s;
        let [a, b, c, d] = self.shifts;
        let mut out = [0u64; LANES];
        for l in 0..LANES {
            let sum = s0[l].wrapping_add(s3[l]);
            out[l] = ((sum << a) | (sum >> b)).wrapping_add(s0[l]);
            let t = s1[l] << 17;
            s2[l] ^= s0[l];
            s3[l] ^= s1[l];
            s1[l] ^= s2[l];
            s0[l] ^= s3[l];
            s2[l] ^= t;
            s3[l] = (s3[l] << c) | (s3[l] >> d);
        }
        out
    }

    /// `BATCH` independent standard normals.
    ///
    /// Box-Muller on a quarter circle: with `r = sqrt(-2 ln u1)` and the angle uniform on
    /// `[0, pi/2)`, `(r cos, r sin)` with an independent random sign on each is the
    /// full-circle pair (the four sign choices are the four quadrants), and the quarter
    /// needs only the polynomials of `sin` and `cos` on `[-pi/4, pi/4]`, no reduction.
    #[inline(always)]
    pub fn next_batch(&mut self) -> [f64; BATCH] {
        let words = self.next_u64s();
        // Each type's work in a loop of its own: the words' halves narrowed to `u32`, the
        // `f32` arithmetic, the widening to `f64`. In one loop the widest type set the
        // vector width, and the `f32` arithmetic ran four lanes to a register at AVX2, half
        // of what one holds (the jitter's share of a 1e5 replay 18.7 -> 16.3 %, perf).
        let mut high = [0u32; LANES];
        let mut low = [0u32; LANES];
        for ((h, l), &w) in high.iter_mut().zip(&mut low).zip(&words) {
            (*h, *l) = ((w >> 32) as u32, w as u32);
        }
        let mut cos_side = [0.0f32; LANES];
        let mut sin_side = [0.0f32; LANES];
        for l in 0..LANES {
            // 24 bits each, from the two halves: u1 in (0, 1], so ln u1 is finite; u2 in
            // [0, 1). Through `i32`, whose conversion to `f32` is one vector instruction.
            let (high, low) = (high[l], low[l]);
            let u1 = ((high >> 8) as i32 + 1) as f32 * (1.0 / (1u32 << 24) as f32);
            let u2 = (low >> 8) as i32 as f32 * (1.0 / (1u32 << 24) as f32);
            let r = (-2.0 * fastmath::ln_f32(u1)).sqrt();
            // The quarter-circle angle is phi + pi/4, phi in [-pi/4, pi/4).
            let phi = (u2 - 0.5) * std::f32::consts::FRAC_PI_2;
            let (sin, cos) = sin_cos_quarter(phi);
            let (cos_q, sin_q) = (
                (cos - sin) * std::f32::consts::FRAC_1_SQRT_2,
                (cos + sin) * std::f32::consts::FRAC_1_SQRT_2,
            );
            // Signs from the two low bits of the low half, which u2 does not use.
            let sign = |bit: u32| f32::from_bits(((low >> bit) & 1) << 31 | 1f32.to_bits());
            cos_side[l] = sign(0) * r * cos_q;
            sin_side[l] = sign(1) * r * sin_q;
        }
        let mut out = [0.0; BATCH];
        for (o, &v) in out.iter_mut().zip(cos_side.iter().chain(&sin_side)) {
            *o = f64::from(v);
        }
        out
    }

    /// Step past the normals that drawing `count` of them in whole batches would give: the
    /// state a stream has after them, without the Box-Muller work.
    pub fn skip(&mut self, count: usize) {
        for _ in 0..count.div_ceil(BATCH) {
            self.next_u64s();
        }
    }

    /// Fill `out` with standard normals (a last partial batch is cut short). Inlined, so
    /// that a caller compiled for wide vectors (the jitter) draws with them: the lanes are
    /// only a few instructions at AVX-512.
    #[inline(always)]
    pub fn fill(&mut self, out: &mut [f64]) {
        for part in out.chunks_mut(BATCH) {
            let batch = self.next_batch();
            part.copy_from_slice(&batch[..part.len()]);
        }
    }
}

/// `(sin x, cos x)` for `|x| <= pi/4` in `f32`: Taylor series to `x^9` and `x^10` (Horner
/// in `x^2`), whose first omitted terms are below 2e-9 there.
#[inline(always)]
fn sin_cos_quarter(x: f32) -> (f32, f32) {
    let y = x * x;
    let mut s = 1.0 / 362_880.0;
    for k in [-1.0 / 5_040.0, 1.0 / 120.0, -1.0 / 6.0, 1.0] {
        s = s * y + k;
    }
    let mut c = -1.0 / 3_628_800.0;
    for k in [1.0 / 40_320.0, -1.0 / 720.0, 1.0 / 24.0, -0.5, 1.0] {
        c = c * y + k;
    }
    (x * s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipping_whole_batches_leaves_the_stream_where_drawing_them_would() {
        let (mut drawn, mut skipped) = (Normals::new(17), Normals::new(17));
        let mut first = [0.0; 3 * BATCH];
        drawn.fill(&mut first);
        skipped.skip(3 * BATCH);
        let (mut a, mut b) = ([0.0; 40], [0.0; 40]);
        drawn.fill(&mut a);
        skipped.fill(&mut b);
        assert_eq!(a, b);
        assert_ne!(a[..BATCH], first[..BATCH]);
    }

    #[test]
    fn sin_and_cos_match_the_standard_library_on_the_quarter() {
        for i in 0..=1000 {
            let x = -std::f32::consts::FRAC_PI_4 + i as f32 * std::f32::consts::FRAC_PI_2 / 1000.0;
            let (s, c) = sin_cos_quarter(x);
            let exact = f64::from(x);
            assert!((f64::from(s) - exact.sin()).abs() < 2e-7, "sin {x}: {s}");
            assert!((f64::from(c) - exact.cos()).abs() < 2e-7, "cos {x}: {c}");
        }
    }

    fn draws(n: usize, seed: u64) -> Vec<f64> {
        let mut out = vec![0.0; n];
        Normals::new(seed).fill(&mut out);
        out
    }

    #[test]
    fn the_draws_are_standard_normal() {
        use statrs::distribution::{ContinuousCDF, Normal};
        let n = 400_000;
        let mut z = draws(n, 17);
        let moment = |k: i32| z.iter().map(|v| v.powi(k)).sum::<f64>() / n as f64;
        assert!(moment(1).abs() < 0.01, "mean {}", moment(1));
        assert!((moment(2) - 1.0).abs() < 0.01, "variance {}", moment(2));
        assert!(moment(3).abs() < 0.03, "skew {}", moment(3));
        assert!((moment(4) - 3.0).abs() < 0.06, "kurtosis {}", moment(4));
        // Kolmogorov-Smirnov against the normal CDF: 1.63 / sqrt(n) is its 1 % level.
        z.sort_unstable_by(f64::total_cmp);
        let phi = Normal::standard();
        let ks = z
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let f = phi.cdf(v);
                (f - i as f64 / n as f64)
                    .abs()
                    .max(((i + 1) as f64 / n as f64 - f).abs())
            })
            .fold(0.0, f64::max);
        assert!(ks < 1.63 / (n as f64).sqrt(), "KS distance {ks}");
        // The tails are there: 4-sigma draws at their rate (2 * 3.17e-5 of all).
        let beyond_4 = z.iter().filter(|v| v.abs() > 4.0).count();
        assert!((10..=45).contains(&beyond_4), "{beyond_4} beyond 4 sigma");
    }

    #[test]
    fn the_draws_are_uncorrelated_within_and_across_batches() {
        let n = 200_000;
        let z = draws(n, 5);
        let corr = |lag: usize| {
            let m = n - lag;
            (0..m).map(|i| z[i] * z[i + lag]).sum::<f64>() / m as f64
        };
        // Lag LANES pairs each Box-Muller cosine with its sine; BATCH is the same stream's
        // next step.
        for lag in [1, LANES, BATCH, 3 * BATCH] {
            assert!(corr(lag).abs() < 0.01, "lag {lag}: {}", corr(lag));
        }
        // The squares too (a Box-Muller pair shares its radius).
        let sq = |lag: usize| {
            let m = n - lag;
            (0..m)
                .map(|i| (z[i] * z[i] - 1.0) * (z[i + lag] * z[i + lag] - 1.0))
                .sum::<f64>()
                / m as f64
                / 2.0
        };
        assert!(
            sq(LANES).abs() < 0.02,
            "squares at lag {LANES}: {}",
            sq(LANES)
        );
    }

    #[test]
    fn each_lane_is_the_reference_xoshiro256_plus_plus() {
        use rand::{Rng, SeedableRng};
        let mut lanes = Normals::new(11);
        let mut reference: Vec<_> = (0..LANES)
            .map(|l| {
                let mut seed = [0u8; 32];
                for (w, word) in lanes.s.iter().enumerate() {
                    seed[8 * w..8 * w + 8].copy_from_slice(&word[l].to_le_bytes());
                }
                rand_xoshiro::Xoshiro256PlusPlus::from_seed(seed)
            })
            .collect();
        for _ in 0..5 {
            let got = lanes.next_u64s();
            for (l, r) in reference.iter_mut().enumerate() {
                assert_eq!(got[l], r.next_u64(), "lane {l}");
            }
        }
    }

    #[test]
    fn seeds_give_different_streams_and_the_same_seed_the_same() {
        assert_eq!(draws(100, 3), draws(100, 3));
        assert_ne!(draws(100, 3), draws(100, 4));
    }
}
