//! [`Probit`], the paper's confidence-scaled probit (Eq. 1, 5).

use super::base::{Average, Likelihood, Outcome, Terms};
use crate::normal;

/// The paper's confidence-scaled probit: `p(a preferred) = Phi((f_a - f_b) / u)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Probit;

/// `ln Phi(z)` and its derivatives.
pub(crate) fn probit_terms(z: f64) -> Terms {
    let (log_p, r, d) = normal::log_cdf_and_derivatives(z);
    // D = r (z + r), r' = -D  =>  D' = -D (z + r) + r (1 - D)
    let w_slope = -d * (z + r) + r * (1.0 - d);
    Terms {
        log_p,
        g: r,
        w: d,
        w_slope,
    }
}

/// `E Phi((s y - shift) / u)` over `y ~ N(m, v)`, `s = +-1`: `Phi((s m - shift) / t)`
/// with `t = sqrt(u^2 + v)`.
pub(crate) fn probit_average(sign: f64, shift: f64, m: f64, v: f64, u: f64) -> Average {
    let t = (u * u + v.max(0.0)).sqrt();
    let (log_z, r, d) = normal::log_cdf_and_derivatives((sign * m - shift) / t);
    Average {
        log_z,
        d1: sign * r / t,
        d2: -d / (t * t),
    }
}

impl Likelihood for Probit {
    fn name(&self) -> &'static str {
        "probit"
    }

    fn win(&self, z: f64) -> Terms {
        probit_terms(z)
    }

    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        match outcome {
            Outcome::First => Some(normal::log_cdf(z)),
            Outcome::Second => Some(normal::log_cdf(-z)),
            Outcome::Tie => None,
        }
    }

    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        match outcome {
            Outcome::First => Some(probit_average(1.0, 0.0, m, v, u)),
            Outcome::Second => Some(probit_average(-1.0, 0.0, m, v, u)),
            Outcome::Tie => None,
        }
    }

    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        crate::acquisition::information_gain(dmu, g, u)
    }

    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        crate::acquisition::answer_precision(dmu, g, u)
    }
}
