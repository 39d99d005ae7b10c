//! [`OrderedProbit`]: the probit with a "no preference" band (ties).

use super::base::{Average, Likelihood, Outcome, Terms};
use super::probit::{probit_average, probit_terms};
use super::quadrature::LN_SQRT_2PI;
use crate::error::{Result, UuplError};
use crate::normal;
use std::f64::consts::LN_2;

/// Smallest and largest tie band of [`OrderedProbit`], in noise standard deviations.
pub const TIE_BAND_RANGE: (f64, f64) = (0.01, 10.0);

/// The documented default tie band of [`OrderedProbit`]: two noise standard deviations,
/// so a person with no real preference (gap 0) says "no preference" with probability
/// `2 Phi(2) - 1 ~ 0.95`, and a gap of one band picks the better side half the time.
///
/// Chosen by what the answer means, not fitted: "no preference" should be what a person
/// who sees no difference almost always says. (The first default, 0.5, gave only 38 %.)
pub const DEFAULT_TIE_BAND: f64 = 2.0;

/// Ordered probit with a "no preference" band (ties): the person perceives the gap with
/// Gaussian noise of sd `u` and says "no preference" when the perceived standardised gap
/// lies within `band` of 0, so `p(a preferred) = Phi(z - band)` and
/// `p(tie) = Phi(band - z) - Phi(-band - z)`.
///
/// The band is in noise standard deviations, so it narrows with the level: a confident
/// "no preference" pins the gap down harder than an uncertain one. With `band -> 0` it is
/// the [`Probit`](crate::Probit) and ties never happen.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct OrderedProbit {
    band: f64,
}

impl OrderedProbit {
    /// A tie band of `band` noise standard deviations, within [`TIE_BAND_RANGE`].
    pub fn new(band: f64) -> Result<Self> {
        let (lo, hi) = TIE_BAND_RANGE;
        if !(band.is_finite() && (lo..=hi).contains(&band)) {
            return Err(UuplError::InvalidParameter {
                name: "tie_band",
                reason: format!("must lie in [{lo}, {hi}] noise standard deviations, got {band}"),
            });
        }
        Ok(Self { band })
    }

    /// The band, in noise standard deviations.
    #[must_use]
    pub fn band(&self) -> f64 {
        self.band
    }
}

impl Default for OrderedProbit {
    fn default() -> Self {
        Self {
            band: DEFAULT_TIE_BAND,
        }
    }
}

/// `ln(1 - e^x)` for `x < 0`.
fn log1mexp(x: f64) -> f64 {
    if x > -LN_2 {
        (-x.exp_m1()).ln()
    } else {
        (-x.exp()).ln_1p()
    }
}

/// `ln T(z)` with `T(z) = Phi(k - z) - Phi(-k - z)`, and its derivatives.
///
/// For `|z| < k` the band straddles the mean and `T >= Phi(k) - 1/2`, so the ratios
/// `phi(a) / T` and `phi(b) / T` (`a = k - z`, `b = -k - z`) are bounded and the direct
/// formulas are exact. Outside, `T = Phi(a) (1 - R)` with `R = Phi(b) / Phi(a) < 1`
/// (written for `z >= k`, the other side by symmetry): `ln Phi(a)` carries the probit's
/// stable tail terms and `ln(1 - R)` is a small correction far out, so the curvature
/// keeps its precision where the direct formula would cancel (`z = 40`).
pub(crate) fn tie_terms(z: f64, k: f64) -> Terms {
    if z < 0.0 {
        return tie_terms(-z, k).reflected();
    }
    let (a, b) = (k - z, -k - z);
    if z < k {
        let log_t = (-(normal::cdf(b) + normal::cdf(-a))).ln_1p();
        let ra = (-0.5 * a * a - LN_SQRT_2PI - log_t).exp();
        let rb = (-0.5 * b * b - LN_SQRT_2PI - log_t).exp();
        let t1 = rb - ra;
        let t2 = b * rb - a * ra;
        let t3 = (1.0 - a * a) * ra - (1.0 - b * b) * rb;
        let third = t3 - 3.0 * t1 * t2 + 2.0 * t1 * t1 * t1;
        return Terms {
            log_p: log_t,
            g: t1,
            w: t1 * t1 - t2,
            w_slope: -third,
        };
    }
    // h(z) = ln Phi(a(z)), da/dz = -1
    let pa = probit_terms(a);
    let pb = probit_terms(b);
    let (h1, h2, h3) = (-pa.g, -pa.w, pa.w_slope);
    // rho = ln Phi(b) - ln Phi(a) < 0 and its derivatives
    let rho = pb.log_p - pa.log_p;
    let (r1, r2, r3) = (-pb.g + pa.g, -pb.w + pa.w, pb.w_slope - pa.w_slope);
    // q = ln(1 - e^rho), s = e^rho / (1 - e^rho)
    let q = log1mexp(rho);
    let s = 1.0 / (-rho).exp_m1();
    let q1 = -s * r1;
    let q2 = -s * r2 - s * (1.0 + s) * r1 * r1;
    let q3 =
        -s * r3 - 3.0 * s * (1.0 + s) * r1 * r2 - s * (1.0 + s) * (1.0 + 2.0 * s) * r1 * r1 * r1;
    Terms {
        log_p: pa.log_p + q,
        g: h1 + q1,
        w: -(h2 + q2),
        w_slope: -(h3 + q3),
    }
}

impl Likelihood for OrderedProbit {
    fn name(&self) -> &'static str {
        "ordered_probit"
    }

    fn allows_ties(&self) -> bool {
        true
    }

    fn win(&self, z: f64) -> Terms {
        probit_terms(z - self.band)
    }

    fn tie(&self, z: f64) -> Option<Terms> {
        Some(tie_terms(z, self.band))
    }

    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        let shift = self.band * u;
        let t = (u * u + v.max(0.0)).sqrt();
        Some(match outcome {
            Outcome::First => probit_average(1.0, shift, m, v, u),
            Outcome::Second => probit_average(-1.0, shift, m, v, u),
            // E[Phi((shift - y) / u) - Phi((-shift - y) / u)] is T at m / t with band
            // shift / t
            Outcome::Tie => {
                let tt = tie_terms(m / t, shift / t);
                Average {
                    log_z: tt.log_p,
                    d1: tt.g / t,
                    d2: -tt.w / (t * t),
                }
            }
        })
    }
}
