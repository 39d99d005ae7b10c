//! The paper's adaptive query rule (Sec. IV-C, apple pick-and-place study).
//!
//! After `initial` answers, compute the mean unified variance `Var(x) / G(x)^2` over
//! probe points of the feature space and its relative drop from the prior,
//! `1 - mean Var'(x) / mean k(x, x)`. While the drop is below `threshold`, ask `batch`
//! more answers and check again, up to `max_queries`. Because the GMM scaling shrinks the
//! variance less after uncertain answers, an uncertain person is asked more often.
//!
//! ```
//! use uupl_core::{AdaptiveStop, Level, PreferenceModel, Points, Rbf, UncertaintyLevels};
//!
//! let kernel = Rbf::from_gamma(0.5)?;
//! let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
//! let rule = AdaptiveStop::default();
//! let probe = AdaptiveStop::probe_box(&[(-5.0, 5.0)], 256, 0)?;
//! let probe = Points::new(&probe, 1)?;
//! let mut step = 0;
//! loop {
//!     let drop = AdaptiveStop::variance_drop(&model, probe)?;
//!     if !rule.should_ask_more(model.len(), drop) {
//!         break;
//!     }
//!     let (a, b) = model.next_query(&[(-5.0, 5.0)], step)?;
//!     let (w, l) = if a[0].abs() < b[0].abs() { (a, b) } else { (b, a) };
//!     model.add(&w, &l, Level::Confident)?;
//!     step += 1;
//! }
//! assert!(model.len() >= rule.initial() && model.len() <= rule.max_queries());
//! assert_eq!((model.len() - rule.initial()) % rule.batch(), 0);
//! # Ok::<(), uupl_core::UuplError>(())
//! ```

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, UuplError};
use crate::kernel::Kernel;
use crate::model::PreferenceModel;
use crate::points::{check_bounds, Points};

/// Largest number of values [`AdaptiveStop::probe_box`] draws (800 MB of `f64`).
pub const MAX_PROBE_VALUES: usize = 100_000_000;

/// Default relative variance drop at which querying stops.
pub const DEFAULT_VARIANCE_DROP: f64 = 0.5;

/// The adaptive stopping rule: `initial` answers, then batches of `batch` while the
/// relative drop of the mean unified variance is below `threshold`, at most `max_queries`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct AdaptiveStop {
    initial: usize,
    batch: usize,
    threshold: f64,
    max_queries: usize,
}

impl Default for AdaptiveStop {
    /// The paper's 20 answers, batches of 5, drop [`DEFAULT_VARIANCE_DROP`], at most 100.
    fn default() -> Self {
        Self {
            initial: 20,
            batch: 5,
            threshold: DEFAULT_VARIANCE_DROP,
            max_queries: 100,
        }
    }
}

impl AdaptiveStop {
    /// A rule; needs `batch >= 1`, `initial <= max_queries` and `0 < threshold < 1`.
    pub fn new(initial: usize, batch: usize, threshold: f64, max_queries: usize) -> Result<Self> {
        if batch == 0 {
            return Err(UuplError::InvalidParameter {
                name: "batch",
                reason: "must be at least 1".into(),
            });
        }
        if initial > max_queries {
            return Err(UuplError::InvalidParameter {
                name: "max_queries",
                reason: format!("{max_queries} is below initial = {initial}"),
            });
        }
        if !(threshold > 0.0 && threshold < 1.0) {
            return Err(UuplError::InvalidParameter {
                name: "threshold",
                reason: format!("a relative drop must lie in (0, 1), got {threshold}"),
            });
        }
        Ok(Self {
            initial,
            batch,
            threshold,
            max_queries,
        })
    }

    /// Answers collected before the first check.
    #[must_use]
    pub fn initial(&self) -> usize {
        self.initial
    }

    /// Answers added per round while the drop is too small.
    #[must_use]
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Relative drop of the mean unified variance at which querying stops.
    #[must_use]
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// Hard cap on the number of answers.
    #[must_use]
    pub fn max_queries(&self) -> usize {
        self.max_queries
    }

    /// `n` probe points drawn uniformly in the box (row major, `n * bounds.len()`
    /// values, at most [`MAX_PROBE_VALUES`]), deterministic for a `seed`.
    pub fn probe_box(bounds: &[(f64, f64)], n: usize, seed: u64) -> Result<Vec<f64>> {
        check_bounds(bounds)?;
        if n == 0 {
            return Err(UuplError::Empty {
                what: "probe points",
            });
        }
        match n.checked_mul(bounds.len()) {
            Some(v) if v <= MAX_PROBE_VALUES => {}
            _ => {
                return Err(UuplError::InvalidParameter {
                    name: "n",
                    reason: format!(
                        "{n} points of dimension {} exceed {MAX_PROBE_VALUES} values",
                        bounds.len()
                    ),
                })
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ok((0..n * bounds.len())
            .map(|k| {
                let (lo, hi) = bounds[k % bounds.len()];
                rng.random_range(lo..hi)
            })
            .collect())
    }

    /// Mean unified variance over `probe` (the prior variance for an empty model).
    pub fn mean_unified_variance<K: Kernel>(
        model: &PreferenceModel<K>,
        probe: Points<'_>,
    ) -> Result<f64> {
        if probe.is_empty() {
            return Err(UuplError::Empty {
                what: "probe points",
            });
        }
        if model.is_empty() {
            return Ok(Self::prior_variance(model, probe));
        }
        let p = model.predict(probe)?;
        let v = p.unified_variance();
        Ok(v.iter().sum::<f64>() / v.len() as f64)
    }

    fn prior_variance<K: Kernel>(model: &PreferenceModel<K>, probe: Points<'_>) -> f64 {
        let k = model.kernel();
        (0..probe.len())
            .map(|i| k.eval(probe.row(i), probe.row(i)))
            .sum::<f64>()
            / probe.len() as f64
    }

    /// Relative drop `1 - mean Var'(x) / mean k(x, x)` over `probe` (0 for an empty
    /// model).
    pub fn variance_drop<K: Kernel>(model: &PreferenceModel<K>, probe: Points<'_>) -> Result<f64> {
        let now = Self::mean_unified_variance(model, probe)?;
        let prior = Self::prior_variance(model, probe);
        if prior.is_nan() || prior <= 0.0 {
            return Err(UuplError::Numerical {
                what: "variance drop",
                reason: format!("prior variance over the probe points is {prior}"),
            });
        }
        Ok(1.0 - now / prior)
    }

    /// Whether the rule looks at the variance after `answers` answers (at `initial`,
    /// `initial + batch`, ... below `max_queries`); elsewhere the drop is not needed.
    #[must_use]
    pub fn is_check_point(&self, answers: usize) -> bool {
        answers >= self.initial
            && answers < self.max_queries
            && (answers - self.initial) % self.batch == 0
    }

    /// Whether to ask another query after `answers` answers when the current drop is
    /// `drop`: always below `initial`, never at `max_queries`, inside a batch always, and
    /// at a batch boundary while `drop < threshold`.
    #[must_use]
    pub fn should_ask_more(&self, answers: usize, drop: f64) -> bool {
        if answers < self.initial {
            return true;
        }
        if answers >= self.max_queries {
            return false;
        }
        if (answers - self.initial) % self.batch != 0 {
            return true;
        }
        // NaN never stops early: it counts as "not yet dropped".
        drop.is_nan() || drop < self.threshold
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Level, Rbf, UncertaintyLevels};

    #[test]
    fn rule_follows_initial_batches_and_cap() {
        let r = AdaptiveStop::new(20, 5, 0.4, 40).unwrap();
        assert!(r.should_ask_more(0, 0.99));
        assert!(r.should_ask_more(19, 0.99));
        assert!(!r.should_ask_more(20, 0.4));
        assert!(r.should_ask_more(20, 0.39));
        assert!(r.should_ask_more(21, 0.99)); // inside a batch
        assert!(!r.should_ask_more(25, 0.5));
        assert!(!r.should_ask_more(40, 0.0)); // the cap
        assert!(r.should_ask_more(20, f64::NAN));
        let checks: Vec<usize> = (0..50).filter(|&n| r.is_check_point(n)).collect();
        assert_eq!(checks, vec![20, 25, 30, 35]);
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert!(AdaptiveStop::new(20, 0, 0.5, 40).is_err());
        assert!(AdaptiveStop::new(50, 5, 0.5, 40).is_err());
        assert!(AdaptiveStop::new(20, 5, 1.0, 40).is_err());
        assert!(AdaptiveStop::new(20, 5, f64::NAN, 40).is_err());
        assert!(AdaptiveStop::probe_box(&[(1.0, 0.0)], 10, 0).is_err());
        assert!(AdaptiveStop::probe_box(&[(0.0, 1.0)], 0, 0).is_err());
        assert!(AdaptiveStop::probe_box(&[], 10, 0).is_err());
        assert!(AdaptiveStop::probe_box(&[(-1e308, 1e308)], 10, 0).is_err());
        assert!(AdaptiveStop::probe_box(&[(0.0, 1.0); 2], usize::MAX / 2 + 1, 0).is_err());
        assert!(AdaptiveStop::probe_box(&[(0.0, 1.0)], MAX_PROBE_VALUES + 1, 0).is_err());
    }

    fn model_after(level: Level, n: usize) -> PreferenceModel {
        let k = Rbf::from_gamma(0.5).unwrap();
        let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
        for i in 0..n {
            let x = -4.0 + 8.0 * i as f64 / n as f64;
            m.add(&[x], &[x + 0.7], level).unwrap();
        }
        m
    }

    #[test]
    fn drop_is_zero_at_prior_and_larger_for_confident_answers() {
        let probe = AdaptiveStop::probe_box(&[(-5.0, 5.0)], 200, 3).unwrap();
        let probe = Points::new(&probe, 1).unwrap();
        assert_eq!(
            AdaptiveStop::variance_drop(&model_after(Level::Uncertain, 0), probe).unwrap(),
            0.0
        );
        let sure =
            AdaptiveStop::variance_drop(&model_after(Level::VeryConfident, 12), probe).unwrap();
        let unsure =
            AdaptiveStop::variance_drop(&model_after(Level::VeryUncertain, 12), probe).unwrap();
        assert!(
            sure > unsure && unsure > 0.0 && sure < 1.0,
            "{sure} {unsure}"
        );
        // More answers never raise the variance in this design.
        let more =
            AdaptiveStop::variance_drop(&model_after(Level::VeryConfident, 24), probe).unwrap();
        assert!(more >= sure, "{more} {sure}");
    }

    #[test]
    fn mean_variance_matches_predict_by_hand() {
        let m = model_after(Level::Confident, 6);
        let probe = [-3.0, 0.5, 2.0];
        let pts = Points::new(&probe, 1).unwrap();
        let p = m.predict(pts).unwrap();
        let by_hand: f64 = (0..3)
            .map(|i| p.variance[i] / (p.g[i] * p.g[i]))
            .sum::<f64>()
            / 3.0;
        let got = AdaptiveStop::mean_unified_variance(&m, pts).unwrap();
        assert!((got - by_hand).abs() < 1e-14);
    }
}
