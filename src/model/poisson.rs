//! Poisson log-likelihood and the normalised likelihood `p*` of eq. 10, in log space.
//!
//! `ln Pois(m; I)` uses Loader's saddle-point form (the one R's `dpois` uses):
//! `-stirlerr(m) - bd0(m, I) - ln(2 pi m) / 2`. Unlike `m ln I - I - lnGamma(m + 1)` it does not
//! cancel two numbers of size `m ln m`, so `p*` stays exact for counts up to 1e7 and beyond.

use std::f64::consts::PI;

/// `ln(n!) - ((n + 1/2) ln n - n + ln(2 pi) / 2)`, the error of Stirling's formula, for an integer n.
fn stirling_error(n: f64) -> f64 {
    const S0: f64 = 1.0 / 12.0;
    const S1: f64 = 1.0 / 360.0;
    const S2: f64 = 1.0 / 1260.0;
    const S3: f64 = 1.0 / 1680.0;
    const S4: f64 = 1.0 / 1188.0;
    if n <= 15.0 {
        if n < 1.0 {
            return 0.0;
        }
        // Small n: the direct form is exact enough (both terms are O(1)).
        return statrs::function::gamma::ln_gamma(n + 1.0) - (n + 0.5) * n.ln() + n
            - 0.5 * (2.0 * PI).ln();
    }
    let nn = n * n;
    if n > 500.0 {
        (S0 - S1 / nn) / n
    } else if n > 80.0 {
        (S0 - (S1 - S2 / nn) / nn) / n
    } else if n > 35.0 {
        (S0 - (S1 - (S2 - S3 / nn) / nn) / nn) / n
    } else {
        (S0 - (S1 - (S2 - (S3 - S4 / nn) / nn) / nn) / nn) / n
    }
}

/// `x ln(x / mean) + mean - x`, the deviance term, without cancellation when x is close to mean.
fn deviance_term(x: f64, mean: f64) -> f64 {
    if (x - mean).abs() < 0.1 * (x + mean) {
        let mut v = (x - mean) / (x + mean);
        let mut sum = (x - mean) * v;
        let mut ej = 2.0 * x * v;
        v *= v;
        for j in 1..1000 {
            ej *= v;
            let next = sum + ej / f64::from(2 * j + 1);
            if next == sum {
                return next;
            }
            sum = next;
        }
        sum
    } else {
        x * (x / mean).ln() + mean - x
    }
}

/// Smallest expected count used anywhere: keeps `ln I` finite when a model predicts nothing.
pub const MIN_EXPECTED: f64 = 1e-12;

/// `ln Pois(m; mean)` for a non-negative integer count `m`.
pub fn ln_poisson(m: f64, mean: f64) -> f64 {
    let mean = mean.max(MIN_EXPECTED);
    if m < 1.0 {
        return -mean;
    }
    -stirling_error(m) - deviance_term(m, mean) - 0.5 * (2.0 * PI * m).ln()
}

/// `ln p*(m | I) = ln Pois(m; I) - ln Pois(floor(I); I)` (eq. 10): 0 at the mode, never above 0.
pub fn ln_pstar(m: f64, mean: f64) -> f64 {
    let mean = mean.max(MIN_EXPECTED);
    let mode = floor_positive(mean);
    if m == mode {
        return 0.0;
    }
    (ln_poisson(m, mean) - ln_poisson(mode, mean)).min(0.0)
}

/// `p*(m | I)` of eq. 10.
pub fn pstar(m: f64, mean: f64) -> f64 {
    ln_pstar(m, mean).exp()
}

/// `p*` with a relative model error `alpha`: the Poisson variance `I` is widened to
/// `I (1 + alpha^2 I)`, so `ln p*` is divided by `1 + alpha^2 I`.
///
/// Why: `p*` alone has width `sqrt(I)`, so a 10 % error scores ~0 at 1,500 counts but ~0.8 at
/// 50 counts. A detector's calibration (efficiency, dead time, geometry) is rarely better than
/// a few per cent, so `c_k` judges a candidate against that error as well as against counting
/// noise. `alpha = 0` is the paper's exact `p*`.
pub fn pstar_with_model_error(m: f64, mean: f64, alpha: f64) -> f64 {
    let mean = mean.max(MIN_EXPECTED);
    (ln_pstar(m, mean) / (1.0 + alpha * alpha * mean)).exp()
}

/// `ln(n!)` for integer n: a table for small n, Stirling's series (with its error term) above.
#[derive(Debug, Clone)]
pub struct LnFactorial {
    table: Vec<f64>,
}

impl LnFactorial {
    /// Table entries for `0..size`.
    ///
    /// `ln k` of a multiple of 2, 3, 5 or 7 is `ln p + ln (k / p)`, a sum of two entries
    /// already made: libm's `ln` is called only for the 23 % of `k` prime to all four. Each
    /// entry is within an ulp of libm's. (65,536 entries with a call each took 0.47 ms, a
    /// tenth of a Table-I run; this way 0.29 ms, about half of it faulting in the 512 KB.)
    pub fn new(size: usize) -> Self {
        const SMALL_PRIMES: [usize; 4] = [2, 3, 5, 7];
        let size = size.max(1);
        let mut ln_k = vec![0.0; size];
        for k in 2..size {
            ln_k[k] = match SMALL_PRIMES.iter().find(|&&p| k % p == 0 && k > p) {
                Some(&p) => ln_k[p] + ln_k[k / p],
                None => (k as f64).ln(),
            };
        }
        // In place: a second table-sized buffer is another 512 KB of fresh pages to fault in.
        let mut acc = 0.0;
        for l in &mut ln_k {
            acc += *l;
            *l = acc;
        }
        LnFactorial { table: ln_k }
    }

    /// The table of `0..16384` the filter uses, built once per process: built per filter
    /// it was 0.4 ms and 512 KB at every outer-loop iteration and every estimate snapshot.
    /// Counts and means above it take Stirling's series, as exact. (A table of 65,536 cost
    /// 0.29 ms to build, about half of it faulting in its 512 KB; this one 0.06 ms, and
    /// 0.08-0.1 ms as the first thing a process does. A replay whose counts reach 149,000
    /// ran as fast with either, measured.)
    pub fn shared() -> &'static LnFactorial {
        static TABLE: std::sync::OnceLock<LnFactorial> = std::sync::OnceLock::new();
        TABLE.get_or_init(|| LnFactorial::new(1 << 14))
    }

    /// `ln k!` for `k` in `0..len`.
    pub fn table(&self) -> &[f64] {
        &self.table
    }

    #[inline]
    pub fn get(&self, n: f64) -> f64 {
        if n < self.table.len() as f64 {
            self.table[n as usize]
        } else {
            (n + 0.5) * n.ln() - n + 0.5 * (2.0 * PI).ln() + stirling_error(n)
        }
    }
}

/// `ln p*(m | I)` for the hot loop: `(m - f) ln I - ln m! + ln f!` with `f = floor(I)`.
/// `ln_m_factorial` is computed once per reading. Agrees with `ln_pstar` to ~1e-9 relative.
#[inline]
pub fn ln_pstar_fast(m: f64, ln_m_factorial: f64, mean: f64, ln_fact: &LnFactorial) -> f64 {
    let mean = mean.max(MIN_EXPECTED);
    ln_pstar_given_ln_mean(m, ln_m_factorial, mean, mean.ln(), ln_fact)
}

/// `ln_pstar_fast` with `ln I` given, so a caller can take the logarithms of a whole block
/// of means at once (vectorised). `mean` must be at least `MIN_EXPECTED`.
#[inline]
pub fn ln_pstar_given_ln_mean(
    m: f64,
    ln_m_factorial: f64,
    mean: f64,
    ln_mean: f64,
    ln_fact: &LnFactorial,
) -> f64 {
    let mode = floor_positive(mean);
    ((m - mode) * ln_mean - ln_m_factorial + ln_fact.get(mode)).min(0.0)
}

/// `x.floor()` for `x > 0`, in float operations only: on baseline x86-64 (no SSE4.1)
/// `floor` is a libm call (4 % of the filter's time at 1e6 particles), and a truncating
/// cast through `u64` has no vector form below AVX-512 (it kept the weighing's last loop
/// scalar). Adding 2^52 rounds to the nearest integer, one less if that is above `x`.
/// From 2^52 on every f64 is whole.
#[inline(always)]
pub fn floor_positive(x: f64) -> f64 {
    if x < TWO_52 { floor_below_2_52(x) } else { x }
}

/// `floor_positive` for `0 <= x < 2^52`, where the caller has bounded `x` already (a grid
/// cell's coordinate: without the test, 24 million fewer instructions on a 1e5 survey).
#[inline(always)]
pub fn floor_below_2_52(x: f64) -> f64 {
    let nearest = (x + TWO_52) - TWO_52;
    nearest - if nearest > x { 1.0 } else { 0.0 }
}

/// 2^52: the float from which every f64 is whole, and to which adding a whole number below
/// it puts that number in the low mantissa bits.
const TWO_52: f64 = 4_503_599_627_370_496.0;

/// A whole number `0 <= w < 2^32` held as a float, as a `u32`: the low bits of `w + 2^52`.
/// A float's `as` cast saturates, in a sequence of instructions per value (7 a particle
/// where the weighing reads its ln-factorial row, callgrind); this is an add and a move,
/// and vectorises.
#[inline(always)]
pub fn whole_to_u32(w: f64) -> u32 {
    (w + TWO_52).to_bits() as u32
}

/// Poisson deviance of a count `y` against its mean `mu`: `2 (y ln(y / mu) - (y - mu))`,
/// 0 for a perfect prediction; the held-out score of `radloc predict`.
pub fn deviance(y: f64, mu: f64) -> f64 {
    let mu = mu.max(1e-9);
    let term = if y > 0.0 { y * (y / mu).ln() } else { 0.0 };
    2.0 * (term - (y - mu))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_whole_float_below_two_to_the_32_reads_as_its_u32() {
        for w in [0u32, 1, 2, 3, 1_023, 16_384, 1 << 31, u32::MAX] {
            assert_eq!(whole_to_u32(f64::from(w)), w);
        }
    }

    #[test]
    fn floor_positive_is_the_floor_of_every_positive_float() {
        let mut x = MIN_EXPECTED;
        let mut cases = vec![0.5, 1.0, 1.5, 2.5, 3.0 - 1e-15, 1e6 + 0.5, 4.5e15, 1e300];
        for k in [
            1.0,
            2.0,
            1e3,
            16383.0,
            16384.0,
            2f64.powi(51),
            2f64.powi(52),
        ] {
            cases.extend([
                k,
                f64::from_bits(k.to_bits() - 1),
                f64::from_bits(k.to_bits() + 1),
            ]);
        }
        while x < 1e17 {
            cases.push(x);
            x *= 1.37;
        }
        for x in cases {
            assert_eq!(floor_positive(x), x.floor(), "{x:e}");
        }
    }

    fn ln_poisson_direct(m: u64, mean: f64) -> f64 {
        m as f64 * mean.ln() - mean - statrs::function::factorial::ln_factorial(m)
    }

    #[test]
    fn ln_poisson_matches_the_textbook_formula_at_small_counts() {
        for &(m, mean) in &[
            (0u64, 0.5),
            (1, 0.5),
            (3, 2.7),
            (10, 12.0),
            (40, 33.3),
            (200, 180.0),
        ] {
            let got = ln_poisson(m as f64, mean);
            let want = ln_poisson_direct(m, mean);
            assert!(
                (got - want).abs() < 1e-9,
                "m={m} mean={mean}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn pmf_sums_to_one() {
        let mean = 37.4;
        let total: f64 = (0..400).map(|m| ln_poisson(m as f64, mean).exp()).sum();
        assert!((total - 1.0).abs() < 1e-12, "{total}");
    }

    #[test]
    fn pstar_is_one_at_the_floor_of_the_mean() {
        for &mean in &[1e-9f64, 0.3, 1.0, 4.5, 99.99, 1500.2, 1e7 + 0.5] {
            assert_eq!(pstar(mean.floor(), mean), 1.0, "mean={mean}");
        }
    }

    #[test]
    fn pstar_never_exceeds_one_and_is_finite_over_the_whole_range() {
        let means = [1e-9, 1e-3, 0.5, 1.0, 7.0, 1e3, 1e5, 1e7];
        let counts = [0.0, 1.0, 2.0, 10.0, 1e3, 1e5, 1e7];
        for &mean in &means {
            for &m in &counts {
                let lp = ln_pstar(m, mean);
                assert!(lp.is_finite(), "ln p*({m}|{mean}) = {lp}");
                assert!(lp <= 0.0, "ln p*({m}|{mean}) = {lp}");
                let p = pstar(m, mean);
                assert!((0.0..=1.0).contains(&p) && p.is_finite());
            }
        }
    }

    #[test]
    fn pstar_is_exact_near_the_mode_at_large_counts() {
        // Gaussian limit: ln p*(I + z sqrt(I) | I) ~ -z^2/2 for large I.
        let mean: f64 = 1e7;
        let m = (mean + 2.0 * mean.sqrt()).round();
        let lp = ln_pstar(m, mean);
        assert!((lp + 2.0).abs() < 0.01, "{lp}");
        // One count off the mode at 1e7 is almost free, and the value must say so.
        let lp1 = ln_pstar(mean + 1.0, mean);
        assert!(lp1 < 0.0 && lp1 > -1e-6, "{lp1}");
    }

    #[test]
    fn the_ln_factorial_table_matches_the_gamma_function() {
        let table = LnFactorial::new(1 << 16);
        for k in [0u64, 1, 2, 3, 10, 170, 1000, 4097, 30_000, 65_535] {
            let want = statrs::function::factorial::ln_factorial(k);
            let got = table.get(k as f64);
            assert!(
                (got - want).abs() <= 1e-13 * want.max(1.0),
                "ln {k}! = {want}, table {got}"
            );
        }
        // Past the table, Stirling's series takes over without a step.
        let (last, next) = (table.get(65_535.0), table.get(65_536.0));
        assert!((next - last - 65_536f64.ln()).abs() < 1e-9, "{last} {next}");
    }

    #[test]
    fn fast_pstar_agrees_with_the_exact_form() {
        let table = LnFactorial::new(1024);
        for &mean in &[1e-9, 0.7, 12.3, 999.5, 1024.5, 5e4, 3e6] {
            for &m in &[0.0, 1.0, 13.0, 1000.0, 1030.0, 5e4, 3e6 + 7.0] {
                let exact = ln_pstar(m, mean);
                let fast = ln_pstar_fast(m, table.get(m), mean, &table);
                let tol = 1e-9 * exact.abs().max(1.0) + 1e-7;
                assert!(
                    (exact - fast).abs() <= tol,
                    "m={m} mean={mean}: {exact} vs {fast}"
                );
            }
        }
    }

    #[test]
    fn model_error_widens_pstar_at_high_counts_only() {
        let exact = pstar(1650.0, 1500.0);
        let widened = pstar_with_model_error(1650.0, 1500.0, 0.1);
        assert!(exact < 1e-3, "{exact}");
        assert!(widened > 0.5, "{widened}");
        let low_exact = pstar(55.0, 50.0);
        let low_widened = pstar_with_model_error(55.0, 50.0, 0.1);
        assert!((low_widened - low_exact).abs() < 0.15);
        assert_eq!(pstar_with_model_error(1650.0, 1500.0, 0.0), exact);
    }
}
