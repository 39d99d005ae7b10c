//! What each query goal asks by: one [`Goal`] implementation per [`QueryGoal`], so that
//! the scoring of candidate pairs (`query.rs`) and the acquisition's lengthscale hedge
//! (`hyperparameters/hypotheses.rs`) ask the goal instead of matching on it.
//!
//! **Adding a goal** is a variant of [`QueryGoal`] (its name in `QueryGoal::name` and
//! `from_name`), a struct here implementing [`Goal`], and its line in [`QueryGoal::rule`]:
//! that match has no catch-all arm, so a new variant does not compile until it has a rule.

use crate::acquisition::{
    expected_best_utility, information_from_precision, variance_reduction_from_precision, QueryGoal,
};
use crate::hyperparameters::HEDGE_CENTRE;
use crate::likelihood::{AnyLikelihood, Likelihood};

/// What a score measured at reference points is ([`Learn`]'s, and the model's
/// `predictive_information` and `expected_variance_reduction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ReferenceMeasure {
    /// The share of their variance the answer is expected to remove (what `Learn` asks by).
    VarianceReduction,
    /// The information (bits) about them.
    Information,
}

impl ReferenceMeasure {
    /// The measure for an answer of precision `rho` about a gap with covariances `c` with
    /// the reference points and their variances `v`.
    pub(crate) fn of(self, rho: f64, c: &[f64], v: &[f64]) -> f64 {
        match self {
            Self::VarianceReduction => variance_reduction_from_precision(rho, c, v),
            Self::Information => information_from_precision(rho, c, v),
        }
    }
}

/// The unified moments of one candidate pair `(a, b)` that a goal scores it by.
pub(crate) struct PairMoments<'r> {
    /// The posterior means of `f(a)` and `f(b)`.
    pub mu: (f64, f64),
    /// The unified variance of the gap `f(a) - f(b)`.
    pub g: f64,
    /// The `u` the acquisition assumes for the answer.
    pub u: f64,
    /// The likelihood queries are scored with ([`AnyLikelihood::for_queries`]).
    pub likelihood: &'r AnyLikelihood,
    /// For a goal that [`needs_reference`](Goal::needs_reference): the gap's unified
    /// covariances with the reference points, their raw variances, and the measure.
    pub reference: Option<(&'r [f64], &'r [f64], ReferenceMeasure)>,
}

/// How one query goal scores a candidate pair and searches the box.
pub(crate) trait Goal: Sync {
    /// Whether the score is measured at reference points (spread over the box, or the
    /// candidates' own points among candidates).
    fn needs_reference(&self) -> bool;

    /// Whether the box search refines its best screened pairs by a pattern search
    /// ([`QueryOptions::refine_starts`](crate::QueryOptions::refine_starts)).
    fn refines(&self) -> bool;

    /// Where the acquisition's lengthscale hedge is centred, in prior standard deviations
    /// of the shared log-lengthscale from the fit
    /// ([`PreferenceModel::acquisition_hypotheses_for`](crate::PreferenceModel::acquisition_hypotheses_for)).
    fn hedge_centre(&self) -> f64;

    /// The score of one pair (larger is better).
    fn score(&self, pair: &PairMoments<'_>) -> f64;
}

/// [`QueryGoal::Learn`]: the share of the variance at the reference points the answer is
/// expected to remove (or, asked by the model's measures, the information about them).
pub(crate) struct Learn;

impl Goal for Learn {
    fn needs_reference(&self) -> bool {
        true
    }
    fn refines(&self) -> bool {
        false
    }
    fn hedge_centre(&self) -> f64 {
        HEDGE_CENTRE
    }
    fn score(&self, p: &PairMoments<'_>) -> f64 {
        match p.reference {
            Some((c, v, measure)) => {
                let rho = p.likelihood.answer_precision(p.mu.0 - p.mu.1, p.g, p.u);
                measure.of(rho, c, v)
            }
            // no reference points to measure at: what the answer tells about the pair
            None => InformationGain.score(p),
        }
    }
}

/// [`QueryGoal::InformationGain`]: the paper's Eq. 15-18, what the answer tells about `f`
/// at the two queried points.
pub(crate) struct InformationGain;

impl Goal for InformationGain {
    fn needs_reference(&self) -> bool {
        false
    }
    fn refines(&self) -> bool {
        true
    }
    fn hedge_centre(&self) -> f64 {
        0.0
    }
    fn score(&self, p: &PairMoments<'_>) -> f64 {
        p.likelihood.information_gain(p.mu.0 - p.mu.1, p.g, p.u)
    }
}

/// [`QueryGoal::Best`]: the expected utility of the better option (EUBO, noiseless).
pub(crate) struct Best;

impl Goal for Best {
    fn needs_reference(&self) -> bool {
        false
    }
    fn refines(&self) -> bool {
        true
    }
    fn hedge_centre(&self) -> f64 {
        0.0
    }
    fn score(&self, p: &PairMoments<'_>) -> f64 {
        expected_best_utility(p.mu.0, p.mu.1, p.g, 0.0)
    }
}

impl QueryGoal {
    /// The rule of this goal: the one place a [`QueryGoal`] is matched on.
    pub(crate) fn rule(self) -> &'static dyn Goal {
        match self {
            QueryGoal::Learn => &Learn,
            QueryGoal::InformationGain => &InformationGain,
            QueryGoal::Best => &Best,
        }
    }
}
