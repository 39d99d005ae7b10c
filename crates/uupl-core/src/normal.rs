//! The standard normal distribution, computed stably in the tails.
//!
//! The Laplace posterior needs `ln Phi(z)`, the inverse Mills ratio `r(z) = phi(z) / Phi(z)`
//! and the curvature `D(z) = r (z + r)` for `z` far into the left tail (an answer that
//! contradicts the current model strongly gives `z = -40` and worse). There `Phi(z)`
//! underflows, so for `z < -MILLS_SWITCH` everything is computed from the Mills ratio's
//! continued fraction `Phi(-x) / phi(x) = 1 / (x + 1/(x + 2/(x + 3/(x + ...))))`, written as
//! `r(-x) = x + T(x)` with `T(x) = 1 / (x + 2/(x + 3/(x + ...)))`. Then `z + r = T` needs no
//! subtraction, so `D` keeps full relative precision.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// `ln(sqrt(2 pi))`.
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
/// Below `-MILLS_SWITCH` the continued fraction is used instead of `erfc`.
const MILLS_SWITCH: f64 = 8.0;
/// Depth of the continued fraction (converged to machine precision for `x >= 8`).
const MILLS_DEPTH: usize = 80;

/// Standard normal density `phi(z)`.
#[must_use]
pub fn pdf(z: f64) -> f64 {
    (-0.5 * z * z - LN_SQRT_2PI).exp()
}

/// Standard normal CDF `Phi(z)`, accurate in relative terms in both tails.
#[must_use]
pub fn cdf(z: f64) -> f64 {
    if z < 0.0 {
        0.5 * libm::erfc(-z * FRAC_1_SQRT_2)
    } else {
        1.0 - 0.5 * libm::erfc(z * FRAC_1_SQRT_2)
    }
}

/// `T(x) = 1 / (x + 2/(x + 3/(x + ...)))`, evaluated backwards, for `x >= MILLS_SWITCH`.
fn mills_tail(x: f64) -> f64 {
    let mut t = 0.0;
    for k in (2..=MILLS_DEPTH).rev() {
        t = k as f64 / (x + t);
    }
    1.0 / (x + t)
}

/// `ln Phi(z)`, finite for every finite `z` (e.g. `ln Phi(-40) = -804.608...`).
#[must_use]
pub fn log_cdf(z: f64) -> f64 {
    if z > 0.0 {
        (-0.5 * libm::erfc(z * FRAC_1_SQRT_2)).ln_1p()
    } else if z >= -MILLS_SWITCH {
        (0.5 * libm::erfc(-z * FRAC_1_SQRT_2)).ln()
    } else {
        // Phi(-x) = phi(x) / (x + T(x))
        let x = -z;
        -0.5 * x * x - LN_SQRT_2PI - (x + mills_tail(x)).ln()
    }
}

/// Inverse Mills ratio `r(z) = phi(z) / Phi(z)`: the derivative of `ln Phi(z)`.
#[must_use]
pub fn inv_mills(z: f64) -> f64 {
    if z >= -MILLS_SWITCH {
        pdf(z) / cdf(z)
    } else {
        -z + mills_tail(-z)
    }
}

/// `r(z)` and `D(z) = r(z) (z + r(z)) = -d^2/dz^2 ln Phi(z)`, which lies in `(0, 1)`.
#[must_use]
pub fn inv_mills_and_curvature(z: f64) -> (f64, f64) {
    if z >= -MILLS_SWITCH {
        let r = pdf(z) / cdf(z);
        (r, r * (z + r))
    } else {
        let t = mills_tail(-z);
        let r = -z + t;
        (r, r * t)
    }
}

/// `(ln Phi(z), r(z), D(z))` from one evaluation of `erfc` (or of the continued
/// fraction): the same values as [`log_cdf`] and [`inv_mills_and_curvature`], for the
/// solver's inner loop.
#[must_use]
pub fn log_cdf_and_derivatives(z: f64) -> (f64, f64, f64) {
    if z >= -MILLS_SWITCH {
        let (c, log_c) = if z > 0.0 {
            let t = 0.5 * libm::erfc(z * FRAC_1_SQRT_2);
            (1.0 - t, (-t).ln_1p())
        } else {
            let c = 0.5 * libm::erfc(-z * FRAC_1_SQRT_2);
            (c, c.ln())
        };
        let r = pdf(z) / c;
        (log_c, r, r * (z + r))
    } else {
        let x = -z;
        let t = mills_tail(x);
        let r = x + t;
        (-0.5 * x * x - LN_SQRT_2PI - r.ln(), r, r * t)
    }
}

/// Binary entropy in bits, `h(p) = -p log2 p - (1-p) log2 (1-p)`, with `h(0) = h(1) = 0`.
#[must_use]
pub fn binary_entropy_bits(p: f64) -> f64 {
    let term = |q: f64| if q > 0.0 { -q * q.log2() } else { 0.0 };
    term(p) + term(1.0 - p)
}

/// A standard normal draw (Box-Muller).
pub(crate) fn sample(rng: &mut impl rand::Rng) -> f64 {
    // Box-Muller; 1 - u lies in (0, 1], so its log is finite
    let u: f64 = rng.random();
    let v: f64 = rng.random();
    (-2.0 * (1.0 - u).ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// Normalising constant of an isotropic `d`-dimensional Gaussian density of width `s`:
/// `(2 pi s^2)^(-d/2)`.
#[must_use]
pub fn gaussian_norm(dim: usize, s: f64) -> f64 {
    (2.0 * PI * s * s).powf(-(dim as f64) / 2.0)
}

#[cfg(test)]
#[allow(clippy::excessive_precision, clippy::approx_constant)]
mod tests {

    #[test]
    fn combined_evaluation_equals_the_separate_functions_bit_for_bit() {
        let mut z = -60.0;
        while z < 12.0 {
            let (lc, r, d) = log_cdf_and_derivatives(z);
            assert_eq!(lc.to_bits(), log_cdf(z).to_bits(), "ln Phi at {z}");
            let (r2, d2) = inv_mills_and_curvature(z);
            assert_eq!(
                (r.to_bits(), d.to_bits()),
                (r2.to_bits(), d2.to_bits()),
                "r, D at {z}"
            );
            z += 0.0137;
        }
        for z in [-8.0, 0.0, -0.0, 8.0, -1e6, 40.0] {
            let (lc, r, d) = log_cdf_and_derivatives(z);
            assert_eq!(lc.to_bits(), log_cdf(z).to_bits(), "{z}");
            assert_eq!((r, d), inv_mills_and_curvature(z), "{z}");
        }
    }

    use super::*;

    /// (z, ln Phi(z), r(z), D(z)) from mpmath at 50 digits, written to 17 significant digits.
    const REFERENCE: &[(f64, f64, f64, f64)] = &[
        (
            -40.0,
            -804.608_442_013_753_8,
            40.024_968_847_207_26,
            0.999_377_331_621_408_6,
        ),
        (
            -20.0,
            -203.917_155_371_097_26,
            20.049_753_068_527_85,
            0.997_536_738_384_947_8,
        ),
        (
            -8.5,
            -39.197_396_428_217_67,
            8.614_595_320_165_173,
            0.987_192_308_807_727_9,
        ),
        (
            -8.0,
            -35.013_437_159_914_55,
            8.121_368_112_236_113,
            0.985_675_116_556_659_1,
        ),
        (
            -5.0,
            -15.064_998_393_988_726,
            5.186_503_967_125_842,
            0.967_303_565_382_887_8,
        ),
        (
            -3.0,
            -6.607_726_221_510_35,
            3.283_098_654_930_436_5,
            0.929_440_813_214_731_9,
        ),
        (
            -1.0,
            -1.841_021_645_009_263_5,
            1.525_135_276_160_981_2,
            0.800_902_334_429_651_2,
        ),
        (
            0.0,
            -0.693_147_180_559_945_3,
            0.797_884_560_802_865_4,
            0.636_619_772_367_581_3,
        ),
        (
            0.5,
            -0.368_946_415_288_656_4,
            0.509_160_433_837_033_5,
            0.513_824_564_303_632_9,
        ),
        (
            3.0,
            -0.001_350_809_964_748_193_8,
            0.004_437_839_042_125_664,
            0.013_333_211_541_740_806,
        ),
        (
            10.0,
            -7.619_853_024_160_526e-24,
            7.694_598_626_706_419e-23,
            7.694_598_626_706_419e-22,
        ),
    ];

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    #[test]
    fn matches_high_precision_reference() {
        for &(z, lc, r, d) in REFERENCE {
            assert!(rel(log_cdf(z), lc) < 1e-13, "log_cdf({z}) = {}", log_cdf(z));
            assert!(rel(inv_mills(z), r) < 1e-13, "r({z}) = {}", inv_mills(z));
            let (r2, d2) = inv_mills_and_curvature(z);
            assert_eq!(r2, inv_mills(z));
            assert!(rel(d2, d) < 1e-11, "D({z}) = {d2}, want {d}");
        }
    }

    #[test]
    fn continuous_across_the_switch() {
        let below = -MILLS_SWITCH - 1e-12;
        let above = -MILLS_SWITCH + 1e-12;
        assert!(rel(log_cdf(below), log_cdf(above)) < 1e-11);
        assert!(rel(inv_mills(below), inv_mills(above)) < 1e-11);
        let (_, d1) = inv_mills_and_curvature(below);
        let (_, d2) = inv_mills_and_curvature(above);
        assert!(rel(d1, d2) < 1e-10);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for &z in &[-60.0, -40.0, -12.0, -8.0, -4.0, -1.0, 0.0, 1.5, 4.0] {
            let h = 1e-5 * (1.0 + f64::abs(z));
            let fd1 = (log_cdf(z + h) - log_cdf(z - h)) / (2.0 * h);
            assert!(
                rel(fd1, inv_mills(z)) < 1e-7,
                "d/dz ln Phi at {z}: {fd1} vs {}",
                inv_mills(z)
            );
            let fd2 = -(inv_mills(z + h) - inv_mills(z - h)) / (2.0 * h);
            let (_, d) = inv_mills_and_curvature(z);
            assert!(rel(fd2, d) < 1e-6, "D at {z}: {fd2} vs {d}");
        }
    }

    #[test]
    fn curvature_in_open_unit_interval() {
        let mut z = -200.0;
        while z < 30.0 {
            let (_, d) = inv_mills_and_curvature(z);
            assert!(d > 0.0 && d < 1.0, "D({z}) = {d}");
            z += 0.37;
        }
    }

    #[test]
    fn entropy_limits() {
        assert_eq!(binary_entropy_bits(0.0), 0.0);
        assert_eq!(binary_entropy_bits(1.0), 0.0);
        assert!((binary_entropy_bits(0.5) - 1.0).abs() < 1e-15);
        assert!((binary_entropy_bits(0.2) - binary_entropy_bits(0.8)).abs() < 1e-15);
    }
}
