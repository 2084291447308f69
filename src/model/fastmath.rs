//! `ln` and `exp` for the filter's per-particle loops, written branch-free so the compiler
//! vectorises them over a slice (libm's are calls, one value at a time: 25 % of the update at
//! 1e6 particles, measured). Both agree with the standard library to a few ulp over the
//! ranges the filter uses (tests below), so they change no result that matters.

const LN_2: f64 = std::f64::consts::LN_2;
/// `1.5 * 2^52`: adding it rounds a float of magnitude below 2^51 to an integer, which then
/// sits in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// `ln x` for positive, finite, normal `x` (other inputs give an unspecified value, never a
/// panic). Reduction to `m` in `[sqrt(1/2), sqrt(2))`, then `2 atanh((m-1)/(m+1))` as an odd
/// series in `s`, `|s| < 0.172`, to 2e-16.
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    let bits = x.to_bits();
    // Exponent field as a float without an int-to-float conversion (none is vectorised).
    let exponent = f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - 4_503_599_627_370_496.0;
    let mantissa = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = mantissa > std::f64::consts::SQRT_2;
    let m = if big { 0.5 * mantissa } else { mantissa };
    let e = exponent - 1023.0 + if big { 1.0 } else { 0.0 };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0
        + s2 * (1.0 / 3.0
            + s2 * (1.0 / 5.0
                + s2 * (1.0 / 7.0
                    + s2 * (1.0 / 9.0
                        + s2 * (1.0 / 11.0
                            + s2 * (1.0 / 13.0
                                + s2 * (1.0 / 15.0
                                    + s2 * (1.0 / 17.0 + s2 * (1.0 / 19.0 + s2 / 21.0)))))))));
    e * LN_2 + 2.0 * s * series
}

/// `exp x`, 0 below -708 (where `exp` leaves the normal range), for `x <= 709`. Reduction
/// by `k ln 2`, `|r| <= ln 2 / 2`, then a degree-13 Taylor polynomial, to 3e-16.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let x_in = x.clamp(-708.0, 709.0);
    let shifted = x_in * std::f64::consts::LOG2_E + ROUND_MAGIC;
    let k = shifted - ROUND_MAGIC;
    // ln 2 in two parts, so `x - k ln 2` loses nothing for |k| up to 1024.
    let r = (x_in - k * 0.693_147_180_369_123_8) - k * 1.908_214_929_270_587_7e-10;
    let mut p = 1.0 / 6_227_020_800.0;
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    // 2^k from the rounded integer in the low bits of `shifted`: (k + 1023) << 52.
    let two_k = f64::from_bits((shifted.to_bits().wrapping_add(1023)) << 52);
    if x < -708.0 { 0.0 } else { p * two_k }
}

/// `ln u` in `f32` for positive, finite, normal `u` (the jitter's uniforms, `2^-24..=1`),
/// as `ln` above: `u = 2^e m` with `m` in `[sqrt(1/2), sqrt(2))`, then
/// `2 atanh((m-1)/(m+1))` as an odd series in `s`, `|s| < 0.172`, whose first omitted term
/// is below 3e-9 of the sum. Twice the lanes of `ln` per register, for draws that need no more.
#[inline(always)]
pub fn ln_f32(u: f32) -> f32 {
    let bits = u.to_bits();
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = mantissa > std::f32::consts::SQRT_2;
    let m = if big { 0.5 * mantissa } else { mantissa };
    let e = ((bits >> 23) as i32 - 127 + i32::from(big)) as f32;
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 / 9.0)));
    e * std::f32::consts::LN_2 + 2.0 * s * series
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b.abs().max(1e-300)).abs()
    }

    #[test]
    fn ln_agrees_with_std_from_tiny_to_huge_means() {
        let mut x = 1e-12;
        while x < 1e15 {
            for f in [1.0, 1.1, 1.414, 1.4143, 2.0 - 1e-12, 3.7] {
                let v = x * f;
                let (got, want) = (ln(v), v.ln());
                assert!(
                    (got - want).abs() <= 4e-16 * want.abs().max(1.0),
                    "ln({v}) = {got}, std {want}"
                );
            }
            x *= 3.3;
        }
        assert_eq!(ln(1.0), 0.0);
    }

    #[test]
    fn exp_agrees_with_std_and_underflows_to_zero() {
        let mut x = -707.9;
        while x < 709.0 {
            let (got, want) = (exp(x), x.exp());
            assert!(rel(got, want) <= 1e-15, "exp({x}) = {got}, std {want}");
            x += 0.37;
        }
        for x in [0.0, 1e-300, -1e-9, 0.5, -0.5, 1.0] {
            assert!(rel(exp(x), x.exp()) <= 4e-16, "exp({x})");
        }
        assert_eq!(exp(-709.5), 0.0);
        assert_eq!(exp(-1e9), 0.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
    }

    #[test]
    fn ln_f32_matches_the_standard_library_over_the_jitters_uniforms() {
        // Every power of two the uniforms reach, the points either side of the sqrt(2)
        // switch, and a sweep.
        let switch = std::f32::consts::SQRT_2 / 2.0;
        let mut cases: Vec<f32> = (0..=24).map(|k| 0.5f32.powi(k)).collect();
        cases.extend([
            switch.next_down(),
            switch,
            switch.next_up(),
            1.0f32.next_down(),
        ]);
        cases.extend((1..=100_000).map(|i| i as f32 / 100_000.0));
        for u in cases {
            let exact = f64::from(u).ln();
            let got = f64::from(ln_f32(u));
            assert!(
                (got - exact).abs() <= 2e-7 * exact.abs().max(1.0),
                "ln {u}: {got} vs {exact}"
            );
        }
    }
}
