//! `exp` over a slice, written so that the compiler vectorises it (SSE2 at the baseline
//! target, two lanes; no branches in the main loop). Used where the query screening
//! takes hundreds of thousands of kernel and GMM exponentials per query
//! (`PreferenceModel::score_block`); everything else keeps libm's `exp`.
//!
//! Method (Cody and Waite's reduction): `exp(x) = 2^n exp(r)` with `n = round(x / ln 2)`
//! and `r = x - n ln 2` in `[-ln 2 / 2, ln 2 / 2]`, `n ln 2` subtracted in two parts
//! (`LN2_HI` has trailing zero bits, so `n LN2_HI` is exact for `|n| < 2^11`); `exp(r)` is
//! its Taylor polynomial to degree 13 (the remainder `r^14 / 14!` is below `5e-18`),
//! `1 + (r + r^2 P(r))` with `P` by Horner's rule. `n` is rounded by adding and
//! subtracting `1.5 * 2^52`, whose low mantissa bits then hold `n`, and `2^n` is applied
//! as two powers of two built from their bits (`2^n1 2^(n - n1)`, `n1` about `n / 2`), so
//! that results in the subnormal range are rounded once, as libm's are. Arguments are
//! clamped to `[-746, 710]` first: below, `exp` is 0, above, infinite; NaN stays NaN.
//! On the arguments tested (`tests` below) every result is within 1 ulp of libm's; in
//! practice most have the same bits.

/// `log2(e)`.
const LOG2E: f64 = std::f64::consts::LOG2_E;
/// The leading bits of `ln 2` (its low 21 mantissa bits are zero).
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
/// `ln 2 - LN2_HI`.
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
/// `1.5 * 2^52`: adding it rounds to an integer held in the low mantissa bits.
const SHIFTER: f64 = 6_755_399_441_055_744.0;
/// Arguments are clamped to `[MIN_ARG, MAX_ARG]`: `exp(-746)` rounds to 0 and `exp(710)`
/// overflows, as every argument beyond them does.
const MIN_ARG: f64 = -746.0;
/// See [`MIN_ARG`].
const MAX_ARG: f64 = 710.0;
/// `1 / k!` for `k = 2..=13`.
const INV_FACT: [f64; 12] = [
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `exp(x)` without branches (see the module's documentation).
#[inline(always)]
fn exp_one(x: f64) -> f64 {
    let x = x.clamp(MIN_ARG, MAX_ARG);
    let t = x * LOG2E + SHIFTER;
    let n = t - SHIFTER;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = INV_FACT[11];
    for c in INV_FACT[..11].iter().rev() {
        p = p * r + c;
    }
    let e = 1.0 + (r + r * r * p);
    // n and n1 ~ n / 2 from the low bits of t and t1 (|n| <= 1077, so both halves are
    // within the normal exponents)
    let t1 = n * 0.5 + SHIFTER;
    let bits = SHIFTER.to_bits() as i64;
    let k = (t.to_bits() as i64).wrapping_sub(bits);
    let k1 = (t1.to_bits() as i64).wrapping_sub(bits);
    let pow2 = |k: i64| f64::from_bits((k.wrapping_add(1023) as u64) << 52);
    e * pow2(k1) * pow2(k.wrapping_sub(k1))
}

/// Replaces every `x` of `xs` by `exp(x)` (see the module's documentation for the
/// accuracy).
pub(crate) fn exp_in_place(xs: &mut [f64]) {
    for v in xs.iter_mut() {
        *v = exp_one(*v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Distance in units in the last place between two finite positive values.
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    fn max_ulps(xs: &[f64]) -> u64 {
        let mut ys = xs.to_vec();
        exp_in_place(&mut ys);
        xs.iter()
            .zip(&ys)
            .map(|(x, y)| ulps(x.exp(), *y))
            .max()
            .unwrap()
    }

    #[test]
    fn within_one_ulp_of_libm_on_random_arguments() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        // the last range reaches the subnormal results (below -708.4) and the largest
        for (lo, hi) in [
            (-1.0, 1.0),
            (-40.0, 0.0),
            (-745.1, 709.78),
            (-745.1, -700.0),
        ] {
            let xs: Vec<f64> = (0..200_000).map(|_| r.random_range(lo..hi)).collect();
            assert!(max_ulps(&xs) <= 1, "range {lo}..{hi}");
        }
    }

    #[test]
    fn within_one_ulp_at_the_reduction_boundaries_and_exact_at_zero() {
        // around the half-integer multiples of ln 2, where n changes
        let ln2 = std::f64::consts::LN_2;
        let xs: Vec<f64> = (-1075..1024)
            .flat_map(|k| {
                let b = (k as f64 + 0.5) * ln2;
                [b, b.next_up(), b.next_down()]
            })
            .filter(|x| (-745.1..=709.78).contains(x))
            .collect();
        assert!(max_ulps(&xs) <= 1);
        let mut one = [0.0, -0.0];
        exp_in_place(&mut one);
        assert_eq!(one, [1.0, 1.0]);
    }

    #[test]
    fn zero_infinity_and_nan_where_libm_has_them() {
        let xs = [
            -745.2,
            -746.0,
            -1e4,
            f64::NEG_INFINITY,
            709.79,
            710.0,
            1e4,
            f64::INFINITY,
        ];
        let mut ys = xs;
        exp_in_place(&mut ys);
        for (x, y) in xs.iter().zip(&ys) {
            assert_eq!(x.exp().to_bits(), y.to_bits(), "exp({x})");
        }
        let mut nan = [f64::NAN, 1.0];
        exp_in_place(&mut nan);
        assert!(nan[0].is_nan());
        assert!(ulps(nan[1], 1f64.exp()) <= 1);
    }
}
