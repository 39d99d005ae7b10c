//! [`Logistic`]: Bradley-Terry answers with the probit's meaning of `u`.

use super::base::{Likelihood, Terms};

/// `pi / sqrt(3)`: the logistic distribution with this scale factor has unit variance.
pub(crate) const LOGISTIC_SCALE: f64 = 1.813_799_364_234_217_8;

/// Bradley-Terry / logistic answers with the same meaning of `u` as the probit (the
/// standard deviation of the answer noise): `p(a preferred) = sigma(pi z / sqrt 3)`.
/// The classic `sigma(f_a - f_b)` is the level scale `u = pi / sqrt 3 ~ 1.81`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Logistic;

impl Likelihood for Logistic {
    fn name(&self) -> &'static str {
        "logistic"
    }

    fn win(&self, z: f64) -> Terms {
        let c = LOGISTIC_SCALE;
        let x = c * z;
        // ln sigma(x) = -softplus(-x); sigma(x) and sigma(-x) without overflow
        let log_p = if x > 0.0 {
            -(-x).exp().ln_1p()
        } else {
            x - x.exp().ln_1p()
        };
        let (sp, sm) = if x > 0.0 {
            let e = (-x).exp();
            (1.0 / (1.0 + e), e / (1.0 + e))
        } else {
            let e = x.exp();
            (e / (1.0 + e), 1.0 / (1.0 + e))
        };
        let w = c * c * sp * sm;
        Terms {
            log_p,
            g: c * sm,
            w,
            w_slope: c * w * (sm - sp),
        }
    }
}
