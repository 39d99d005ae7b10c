//! Gaussian quadrature for the likelihoods' averages: Gauss-Legendre rules on the
//! standard normal, split where a likelihood changes fastest, and the information of
//! an answer from its outcome probabilities. Pure functions of numbers: the likelihoods
//! ([`super::base`]) call them.

use std::f64::consts::{LN_2, PI};
use std::sync::OnceLock;

/// `ln(sqrt(2 pi))`.
pub(crate) const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// Gauss-Legendre nodes and weights on `[-1, 1]` (Newton on the three-term recurrence).
pub(crate) fn legendre_rule() -> &'static [(f64, f64)] {
    const N: usize = 24;
    static RULE: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    RULE.get_or_init(|| {
        (0..N)
            .map(|i| {
                let mut x = (PI * (i as f64 + 0.75) / (N as f64 + 0.5)).cos();
                let mut dp = 1.0;
                for _ in 0..100 {
                    let (mut p0, mut p1) = (1.0, x);
                    for k in 2..=N {
                        let kf = k as f64;
                        let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
                        p0 = p1;
                        p1 = p2;
                    }
                    dp = N as f64 * (x * p1 - p0) / (x * x - 1.0);
                    let dx = p1 / dp;
                    x -= dx;
                    if dx.abs() < 1e-16 {
                        break;
                    }
                }
                (x, 2.0 / ((1.0 - x * x) * dp * dp))
            })
            .collect()
    })
}

/// `sum w_i h(t_i) phi(t_i)` over `t` in `[-10, 10]` (standard normal units): composite
/// Gauss-Legendre with breaks where the standardised gap `z = (m + sqrt(v) t) / u` crosses
/// the points where a likelihood changes fastest, so a sharp likelihood under a wide
/// Gaussian (or the reverse) is resolved.
pub(crate) fn gaussian_quadrature(m: f64, v: f64, u: f64, h: impl FnMut(f64, f64)) {
    const Z_BREAKS: [f64; 9] = [-30.0, -10.0, -4.0, -1.5, 0.0, 1.5, 4.0, 10.0, 30.0];
    let sd = v.sqrt();
    let mut breaks = vec![-10.0, 10.0];
    if sd > 0.0 {
        breaks.extend(
            Z_BREAKS
                .iter()
                .map(|zb| (zb * u - m) / sd)
                .filter(|t| t.abs() < 10.0),
        );
    }
    standard_normal_quadrature(breaks, h);
}

/// Gauss-Legendre of `E[h(t)]`, `t ~ N(0, 1)`, on `[-10, 10]` split at `breaks` (each
/// inside, unsorted): `h(t, weight)` is called at every node.
pub(crate) fn standard_normal_quadrature(mut breaks: Vec<f64>, mut h: impl FnMut(f64, f64)) {
    breaks.sort_by(f64::total_cmp);
    for w in breaks.windows(2) {
        let (lo, hi) = (w[0], w[1]);
        if hi - lo < 1e-12 {
            continue;
        }
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        for &(x, wt) in legendre_rule() {
            let t = mid + half * x;
            h(t, half * wt * (-0.5 * t * t - LN_SQRT_2PI).exp());
        }
    }
}

/// `H(mean p) - E H(p)` in bits from the (unnormalised) quadrature sums of the outcome
/// probabilities and of the conditional entropy.
pub(crate) fn information_bits(mean_p: &[f64], cond: f64) -> f64 {
    let total: f64 = mean_p.iter().sum();
    let marginal: f64 = mean_p
        .iter()
        .map(|&p| p / total)
        .filter(|&p| p > 0.0)
        .map(|p| -p * p.ln())
        .sum();
    ((marginal - cond / total) / LN_2).max(0.0)
}
