//! What every answer likelihood is: the outcomes of an answer, the terms of `ln p` in the
//! standardised gap, their Gaussian averages, and the [`Likelihood`] trait whose defaults
//! compute averages and information by quadrature ([`super::quadrature`]).

use super::quadrature::{gaussian_quadrature, information_bits};

pub use crate::answer::Outcome;
use crate::levels::Level;

/// `ln p` of one outcome at standardised gap `z` and its derivatives in `z`:
/// `g = d ln p / dz`, the curvature `w = -d^2 ln p / dz^2 >= 0` and its slope
/// `w' = dw / dz`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terms {
    /// `ln p`.
    pub log_p: f64,
    /// `d ln p / dz`.
    pub g: f64,
    /// `-d^2 ln p / dz^2` (never negative for a log-concave likelihood).
    pub w: f64,
    /// `d w / dz` (the third derivative of `-ln p`).
    pub w_slope: f64,
}

impl Terms {
    /// The terms of `z -> ln p(-z)`: the other side of a symmetric likelihood.
    #[must_use]
    pub fn reflected(self) -> Self {
        Self {
            log_p: self.log_p,
            g: -self.g,
            w: self.w,
            w_slope: -self.w_slope,
        }
    }
}

/// The Gaussian average `Z(m) = E[p(outcome | y, u)]` over a gap `y ~ N(m, v)`, and the
/// derivatives of `ln Z` in the mean: the moments of the tilted distribution
/// `p(outcome | y) N(y; m, v) / Z` are `m + v d1` and `v + v^2 d2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Average {
    /// `ln Z`.
    pub log_z: f64,
    /// `d ln Z / dm`.
    pub d1: f64,
    /// `d^2 ln Z / dm^2` (never positive for a log-concave likelihood).
    pub d2: f64,
}

/// An answer likelihood as a function of the standardised gap `z = (f_a - f_b) / u`
/// (see the [module docs](crate::likelihood)).
pub trait Likelihood: std::fmt::Debug + Send + Sync {
    /// A short name (`"probit"`, `"logistic"`, `"ordered_probit"`).
    fn name(&self) -> &'static str;

    /// Whether "no preference" is an outcome.
    fn allows_ties(&self) -> bool {
        false
    }

    /// Whether the answers fix the scale of `f`: the level is read as the size of the gap
    /// against fixed cuts ([`Graded`](crate::Graded)), not only as the sharpness of the choice. Then the
    /// kernel's variance is identifiable and fitted
    /// ([`VarianceFit`](crate::hyperparameters::VarianceFit)), the levels are unit scales, and a
    /// level-scale answer noise would stretch the cuts, so it is refused. The default,
    /// `false`, is the probit family, whose levels are multiples of the prior standard
    /// deviation.
    fn fixes_scale(&self) -> bool {
        false
    }

    /// `ln F(z)`, the log-probability that `a` is preferred, with its derivatives.
    fn win(&self, z: f64) -> Terms;

    /// `ln T(z)` of a tie, an even function of `z`; `None` if ties are not an outcome.
    fn tie(&self, _z: f64) -> Option<Terms> {
        None
    }

    /// `ln p` of `outcome` at `z` alone (line searches and entropies need no
    /// derivatives); `None` for a tie if ties are not an outcome.
    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        self.terms(outcome, z).map(|t| t.log_p)
    }

    /// The terms of `outcome` given at `level` at `z = y / u_l`. Every likelihood but [`Graded`](crate::Graded) reads an
    /// answer alike at every level (the level enters only through its scale `u_l`), so
    /// the default ignores `level`.
    fn level_terms(&self, outcome: Outcome, _level: Level, z: f64) -> Option<Terms> {
        self.terms(outcome, z)
    }

    /// `ln p` of `outcome` given at level index `level` (see
    /// [`level_terms`](Self::level_terms)).
    fn level_log_prob(&self, outcome: Outcome, _level: Level, z: f64) -> Option<f64> {
        self.log_prob(outcome, z)
    }

    /// The Gaussian average of `outcome` given at level index `level` (see
    /// [`level_terms`](Self::level_terms) and [`average`](Self::average)).
    fn level_average(
        &self,
        outcome: Outcome,
        _level: Level,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        self.average(outcome, m, v, u)
    }

    /// The outcomes the likelihood gives probability to.
    fn outcomes(&self) -> &'static [Outcome] {
        if self.allows_ties() {
            &[Outcome::First, Outcome::Second, Outcome::Tie]
        } else {
            &[Outcome::First, Outcome::Second]
        }
    }

    /// The terms of `outcome` at `z`; `None` for a tie if ties are not an outcome.
    fn terms(&self, outcome: Outcome, z: f64) -> Option<Terms> {
        match outcome {
            Outcome::First => Some(self.win(z)),
            Outcome::Second => Some(self.win(-z).reflected()),
            Outcome::Tie => self.tie(z),
        }
    }

    /// `E[p(outcome | y, u)]` over `y ~ N(m, v)` and the derivatives of its log in `m`
    /// ([`Average`]). The default integrates numerically ([`numerical_average`]); the
    /// probit family overrides it with closed forms.
    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        numerical_average(self, outcome, m, v, u)
    }

    /// Mutual information (bits) between the answer at scale `u` and the gap
    /// `y ~ N(dmu, g)`: `H(E p) - E H(p)` over the outcomes. The default is exact up to
    /// quadrature; the probit gives the paper's form (Houlsby's approximation of the
    /// second term, Eq. 15-18).
    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        numerical_information_gain(self, dmu, g, u)
    }

    /// The expected precision one answer adds to the gap under the Gaussian
    /// (moment-matching) update, `rho = -sum_o P_o d2_o`: after the answer the gap's
    /// variance is about `g - rho g^2` (used by the default acquisition,
    /// [`crate::acquisition::predictive_information`]).
    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        let g = g.max(0.0);
        self.outcomes()
            .iter()
            .filter_map(|&o| self.average(o, dmu, g, u))
            .map(|a| -a.log_z.exp() * a.d2)
            .sum::<f64>()
            .max(0.0)
    }
}

/// [`Likelihood::average`] by quadrature over `y ~ N(m, v)`: `Z`, `dZ/dm = E[p t] / sd`
/// and `d^2 Z / dm^2 = E[p (t^2 - 1)] / v`; for `v = 0` the likelihood itself at `m / u`.
pub fn numerical_average<L: Likelihood + ?Sized>(
    lik: &L,
    outcome: Outcome,
    m: f64,
    v: f64,
    u: f64,
) -> Option<Average> {
    let v = v.max(0.0);
    if v <= 1e-300 {
        let t = lik.terms(outcome, m / u)?;
        return Some(Average {
            log_z: t.log_p,
            d1: t.g / u,
            d2: -t.w / (u * u),
        });
    }
    lik.terms(outcome, 0.0)?;
    let sd = v.sqrt();
    let (mut z0, mut z1, mut z2) = (0.0, 0.0, 0.0);
    gaussian_quadrature(m, v, u, |t, w| {
        if let Some(terms) = lik.terms(outcome, (m + sd * t) / u) {
            let p = w * terms.log_p.exp();
            z0 += p;
            z1 += p * t;
            z2 += p * (t * t - 1.0);
        }
    });
    let d1 = z1 / (z0 * sd);
    Some(Average {
        log_z: z0.ln(),
        d1,
        d2: z2 / (z0 * v) - d1 * d1,
    })
}

/// [`Likelihood::information_gain`] by quadrature: `H(E p) - E H(p)` in bits.
pub fn numerical_information_gain<L: Likelihood + ?Sized>(
    lik: &L,
    dmu: f64,
    g: f64,
    u: f64,
) -> f64 {
    let g = g.max(0.0);
    if g <= 1e-300 {
        return 0.0;
    }
    let outcomes = lik.outcomes();
    let mut mean_p = vec![0.0; outcomes.len()];
    let mut cond = 0.0;
    let sd = g.sqrt();
    gaussian_quadrature(dmu, g, u, |t, w| {
        let z = (dmu + sd * t) / u;
        // each outcome's log-probability once per node, for both entropies
        let mut entropy = 0.0;
        for (k, &o) in outcomes.iter().enumerate() {
            if let Some(log_p) = lik.log_prob(o, z) {
                let p = log_p.exp();
                mean_p[k] += w * p;
                if p > 0.0 {
                    entropy -= p * log_p;
                }
            }
        }
        cond += w * entropy;
    });
    information_bits(&mean_p, cond)
}
