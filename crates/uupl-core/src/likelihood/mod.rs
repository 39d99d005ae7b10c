//! Answer likelihoods: how probable each answer is given the latent gap of its pair.
//!
//! An answer about the ordered pair `(a, b)` at level `l` has one of up to three
//! outcomes ([`Outcome`]): `a` preferred, `b` preferred, or (for likelihoods that allow
//! it) no preference. Every likelihood here is a function of the *standardised gap*
//! `z = (f_a - f_b) / u_l`, with the level's scale `u_l` the standard deviation of the
//! person's answer noise:
//!
//! `p(a preferred) = F(z)`, `p(b preferred) = F(-z)`, `p(no preference) = T(z)`.
//!
//! A [`Likelihood`] gives `ln F` (and `ln T`) with their first three derivatives in `z`;
//! everything else (Newton, the Laplace evidence and its gradient, the EP site updates,
//! the information gain of a query, the answer precision of the default acquisition) is
//! built from those, and from Gaussian averages of them that a likelihood may give in
//! closed form ([`Likelihood::average`]; the default integrates numerically).
//!
//! Four are built in, chosen at run time through [`AnyLikelihood`]:
//!
//! | likelihood | `F(z)` | `T(z)` | notes |
//! |---|---|---|---|
//! | [`Probit`] | `Phi(z)` | - | the paper's (Eq. 1, 5); the default |
//! | [`Logistic`] | `sigma(pi z / sqrt 3)` | - | Bradley-Terry with noise sd `u`; plain `sigma(f_a - f_b)` is `u = pi / sqrt 3` |
//! | [`OrderedProbit`] | `Phi(z - k)` | `Phi(k - z) - Phi(-k - z)` | ties: no preference when the noisy gap falls within `k` noise sd of 0 |
//! | [`Graded`] | `Phi((c_(l-1) - z) / w) - Phi((c_l - z) / w)` at level `l` | - | the level says how large the gap is; unit levels |
//!
//! All four are log-concave in `z`, which the solver relies on (its curvature
//! `w = -d^2 ln p / dz^2` is never negative).
//!
//! Per pair, the answers are counted by level and outcome (`PairAnswers`, in `pair.rs`),
//! so all answers about one pair form one function of its gap, `sum n ln p`: at most
//! twelve terms (four levels, three outcomes) however many answers it holds;
//! contradicting answers add curvature instead of cancelling in a matrix (see
//! [`crate::laplace`]).
//!
//! One family per file: `base.rs` (the trait and its quadrature defaults), `probit.rs`,
//! `logistic.rs`, `ordered_probit.rs`, `graded.rs`, `quadrature.rs` (the rules), `pair.rs`.
//! **Adding a likelihood** is a new file with one `impl Likelihood` (the functions of `z`)
//! and, in this file, one variant of [`AnyLikelihood`] with its line in the dispatch macro
//! and the registry ([`AnyLikelihood::NAMES`], [`AnyLikelihood::from_name`],
//! [`AnyLikelihood::all_defaults`]); `tests.rs` runs the derivative and average checks on
//! every variant of [`AnyLikelihood::all_defaults`].

mod base;
mod graded;
mod logistic;
mod ordered_probit;
mod pair;
mod probit;
mod quadrature;
#[cfg(test)]
mod tests;

pub use base::{
    numerical_average, numerical_information_gain, Average, Likelihood, Outcome, Terms,
};
pub use graded::{Graded, DEFAULT_GRADED_CUTS, DEFAULT_GRADED_WIDTH, GRADED_WIDTH_RANGE};
pub use logistic::Logistic;
pub use ordered_probit::{OrderedProbit, DEFAULT_TIE_BAND, TIE_BAND_RANGE};
pub(crate) use pair::PairAnswers;
pub use probit::Probit;

use crate::error::{Result, UuplError};
use crate::levels::Level;

/// A likelihood chosen at run time (bindings, model files); see the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(tag = "kind", rename_all = "snake_case"))]
pub enum AnyLikelihood {
    /// [`Probit`], the paper's and the default.
    #[default]
    Probit,
    /// [`Logistic`] (Bradley-Terry).
    Logistic,
    /// [`OrderedProbit`] (ties).
    OrderedProbit(OrderedProbit),
    /// [`Graded`] (the level as the size of the gap).
    Graded(Graded),
}

/// `$e` with `$l` bound to the likelihood inside `$self` (an [`AnyLikelihood`]), one arm
/// per variant, so that the solver's calls dispatch statically and inline: every method of
/// [`Likelihood`] for [`AnyLikelihood`] is one line through here.
macro_rules! dispatch {
    ($self:expr, $l:ident => $e:expr) => {
        match $self {
            AnyLikelihood::Probit => {
                let $l = &Probit;
                $e
            }
            AnyLikelihood::Logistic => {
                let $l = &Logistic;
                $e
            }
            AnyLikelihood::OrderedProbit($l) => $e,
            AnyLikelihood::Graded($l) => $e,
        }
    };
}

impl AnyLikelihood {
    /// The names [`from_name`](Self::from_name) reads, one per kind (the bindings'
    /// `likelihood=` values).
    pub const NAMES: [&'static str; 4] = ["probit", "logistic", "ordered_probit", "graded"];

    /// The likelihood called `name`, with its default parameters: `"probit"`,
    /// `"logistic"` (or `"bradley_terry"`), `"ordered_probit"` (or `"ties"`) or
    /// `"graded"`. Parameters are set on the value ([`with_tie_band`](Self::with_tie_band)).
    ///
    /// ```
    /// use uupl_core::{AnyLikelihood, Likelihood};
    /// let l = AnyLikelihood::from_name("ordered_probit")?.with_tie_band(1.5)?;
    /// assert_eq!((l.name(), l.tie_band()), ("ordered_probit", Some(1.5)));
    /// assert!(AnyLikelihood::from_name("probit")?.with_tie_band(1.0).is_err());
    /// assert!(AnyLikelihood::from_name("cauchy").is_err());
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "probit" => Ok(Self::Probit),
            "logistic" | "bradley_terry" => Ok(Self::Logistic),
            "ordered_probit" | "ties" => Ok(Self::OrderedProbit(OrderedProbit::default())),
            "graded" => Ok(Self::Graded(Graded::default())),
            _ => Err(UuplError::InvalidParameter {
                name: "likelihood",
                reason: format!(
                    "unknown likelihood {name:?}; expected one of {}",
                    Self::NAMES.map(|n| format!("{n:?}")).join(", ")
                ),
            }),
        }
    }

    /// The same likelihood with the "no preference" band `band` ([`OrderedProbit::new`]);
    /// an error for a likelihood without a band.
    pub fn with_tie_band(self, band: f64) -> Result<Self> {
        match self {
            Self::OrderedProbit(_) => Ok(Self::OrderedProbit(OrderedProbit::new(band)?)),
            other => Err(UuplError::InvalidParameter {
                name: "tie_band",
                reason: format!("the {} likelihood has no tie band", other.name()),
            }),
        }
    }

    /// The same likelihood with graded cuts `c_0 > c_1 > c_2 > 0` and answer noise
    /// `width` ([`Graded::new`], e.g. a person's from [`crate::calibrate_graded`]); an
    /// error for a likelihood without cuts.
    ///
    /// ```
    /// use uupl_core::{AnyLikelihood, Graded};
    /// let l = AnyLikelihood::from_name("graded")?.with_graded(Graded::new([0.8, 0.4, 0.1], 0.2)?)?;
    /// assert_eq!(l.graded().map(|g| g.cuts()), Some([0.8, 0.4, 0.1]));
    /// assert!(AnyLikelihood::from_name("probit")?.with_graded(Graded::default()).is_err());
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn with_graded(self, graded: Graded) -> Result<Self> {
        match self {
            Self::Graded(_) => Ok(Self::Graded(graded)),
            other => Err(UuplError::InvalidParameter {
                name: "graded_cuts",
                reason: format!(
                    "the {} likelihood has no graded cuts (they need likelihood \"graded\")",
                    other.name()
                ),
            }),
        }
    }

    /// The graded likelihood's cuts and width, for the graded likelihood.
    #[must_use]
    pub fn graded(&self) -> Option<Graded> {
        match self {
            Self::Graded(g) => Some(*g),
            _ => None,
        }
    }

    /// One of each kind with its default parameters (what the tests run on).
    #[must_use]
    pub fn all_defaults() -> Vec<Self> {
        vec![
            Self::Probit,
            Self::Logistic,
            Self::OrderedProbit(OrderedProbit::default()),
            Self::Graded(Graded::default()),
        ]
    }

    /// The likelihood the acquisition scores candidate pairs with: itself, except the
    /// ordered probit and the graded likelihood, whose queries are scored by the probit's
    /// information about the preference's *direction* (at the acquisition scale: `u_1`,
    /// 1 prior standard deviation with a graded model's unit levels).
    ///
    /// Why: a tie band is sharp (a few noise sd wide at small `u`), and the three-outcome
    /// information gain rewards pairs whose gap sits on the band's edge, where "tie" and
    /// "win" are equally likely, whatever the function looks like elsewhere, and the
    /// queries fill with ties (`docs/decisions/2026-12-16-ties.md`). The three-outcome
    /// gain stays available as [`Likelihood::information_gain`].
    ///
    /// The graded likelihood's eight outcomes (side and level) fail the same way: their
    /// information is largest where the gap sits on a level's cut
    /// (`docs/decisions/2026-12-18-graded-default.md`).
    #[must_use]
    pub fn for_queries(&self) -> Self {
        match self {
            Self::OrderedProbit(_) | Self::Graded(_) => Self::Probit,
            other => *other,
        }
    }

    /// The tie band, for the likelihoods that have one.
    #[must_use]
    pub fn tie_band(&self) -> Option<f64> {
        match self {
            Self::OrderedProbit(o) => Some(o.band()),
            _ => None,
        }
    }
}

impl Likelihood for AnyLikelihood {
    fn name(&self) -> &'static str {
        dispatch!(self, l => l.name())
    }
    fn allows_ties(&self) -> bool {
        dispatch!(self, l => l.allows_ties())
    }
    fn fixes_scale(&self) -> bool {
        dispatch!(self, l => l.fixes_scale())
    }
    // the solver's inner loop: static dispatch, so the probit's terms inline
    #[inline]
    fn win(&self, z: f64) -> Terms {
        dispatch!(self, l => l.win(z))
    }
    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        dispatch!(self, l => l.log_prob(outcome, z))
    }
    fn tie(&self, z: f64) -> Option<Terms> {
        dispatch!(self, l => l.tie(z))
    }
    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        dispatch!(self, l => l.average(outcome, m, v, u))
    }
    #[inline]
    fn level_terms(&self, outcome: Outcome, level: Level, z: f64) -> Option<Terms> {
        dispatch!(self, l => l.level_terms(outcome, level, z))
    }
    fn level_log_prob(&self, outcome: Outcome, level: Level, z: f64) -> Option<f64> {
        dispatch!(self, l => l.level_log_prob(outcome, level, z))
    }
    fn level_average(
        &self,
        outcome: Outcome,
        level: Level,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        dispatch!(self, l => l.level_average(outcome, level, m, v, u))
    }
    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        dispatch!(self, l => l.information_gain(dmu, g, u))
    }
    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        dispatch!(self, l => l.answer_precision(dmu, g, u))
    }
}
