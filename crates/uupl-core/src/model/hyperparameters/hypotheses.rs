//! Lengthscale hypotheses: the evidence's posterior of their common scale (a
//! diagnostic), and the hedge the acquisition averages over.

use super::objective::Objective;
use crate::acquisition::QueryGoal;
use crate::hyperparameters::*;
use crate::model::*;

/// Offsets of the [`scale_profile`] grid, in standard deviations of the prior's shared
/// log-lengthscale: -2 to 2 in steps of 1, which covers 95% of the prior.
const PROFILE_STEPS: [f64; 5] = [-2.0, -1.0, 0.0, 1.0, 2.0];

/// The posterior of the common scale of the lengthscales around the model's current
/// kernel: `ln Z + ln p` (the fit's objective) at the lengthscales multiplied by `exp(s
/// t)` for `t` in [`PROFILE_STEPS`], `s` the prior's shared standard deviation (1
/// without a prior), normalised to weights. Returns `(factor, weight)` pairs, factor 1
/// (the current kernel) included whatever its weight, the others only with at least
/// [`PROFILE_MIN_WEIGHT`]; the weights sum to 1.
///
pub(crate) fn scale_profile<K: Kernel>(
    model: &PreferenceModel<K>,
    opts: &HyperparameterOptions,
) -> Result<Vec<(f64, f64)>> {
    if model.is_empty() {
        return Err(UuplError::Empty {
            what: "answers (a lengthscale posterior needs at least one)",
        });
    }
    opts.validate()?;
    let objective = Objective::new(model, opts);
    let mut theta = objective.base.log_lengthscales();
    // the noise and the variance stay where the model has them
    theta.extend(objective.noise.map(|_| model.answer_noise() / objective.sd));
    theta.extend(objective.variance.map(|_| model.kernel().variance().ln()));
    let n = objective.lengthscales();
    let step = opts.prior.map_or(1.0, |p| p.scale);
    // outward from the current kernel, so that each EP run starts from its neighbour's
    // sites
    let order = [2usize, 3, 4, 1, 0];
    let mut costs = [f64::INFINITY; PROFILE_STEPS.len()];
    let mut centre_sites = Vec::new();
    for &j in &order {
        if j == 1 {
            // the other side starts from the centre's sites
            *objective.sites.borrow_mut() = std::mem::take(&mut centre_sites);
        }
        let shifted: Vec<f64> = theta
            .iter()
            .enumerate()
            .map(|(i, t)| {
                if i < n {
                    t + step * PROFILE_STEPS[j]
                } else {
                    *t
                }
            })
            .collect();
        // a hypothesis whose evidence cannot be computed gets no weight
        costs[j] = objective
            .evaluate(&shifted)
            .map_or(f64::INFINITY, |(c, _)| c);
        if j == 2 {
            centre_sites = objective.sites.borrow().clone();
        }
    }
    let centre = costs[2];
    if !centre.is_finite() {
        return Err(UuplError::InvalidParameter {
            name: "lengthscales",
            reason: "the evidence at the current lengthscales is not finite".into(),
        });
    }
    let low = costs.iter().copied().fold(f64::INFINITY, f64::min);
    let raw: Vec<f64> = costs.iter().map(|c| (low - c).exp()).collect();
    let total: f64 = raw.iter().sum();
    let kept: Vec<(f64, f64)> = PROFILE_STEPS
        .iter()
        .zip(&raw)
        .filter(|(t, w)| **t == 0.0 || **w >= PROFILE_MIN_WEIGHT * total)
        .map(|(t, w)| ((step * t).exp(), *w))
        .collect();
    let kept_total: f64 = kept.iter().map(|(_, w)| w).sum();
    Ok(kept.into_iter().map(|(f, w)| (f, w / kept_total)).collect())
}

impl<K: Kernel> PreferenceModel<K> {
    /// The posterior of the common scale of the lengthscales, as `(factor, weight)`
    /// pairs: each the posterior weight (fit objective `ln Z + ln p`, normalised) of the
    /// current lengthscales multiplied by `factor`, on a grid from `exp(-2 s)` to `exp(2
    /// s)` for the prior's shared standard deviation `s`; factor 1 always, the others
    /// with at least [`PROFILE_MIN_WEIGHT`]. Errors, and changes nothing, on a model
    /// without answers. A diagnostic: the acquisition hedges with
    /// [`acquisition_hypotheses`](Self::acquisition_hypotheses) instead.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let h = m.lengthscale_hypotheses().unwrap();
    /// assert!(h.iter().any(|&(factor, _)| factor == 1.0));
    /// assert!((h.iter().map(|&(_, w)| w).sum::<f64>() - 1.0).abs() < 1e-12);
    /// ```
    pub fn lengthscale_hypotheses(&self) -> Result<Vec<(f64, f64)>> {
        scale_profile(self, &self.hyperparameter_options())
    }

    /// The lengthscale hypotheses the acquisition of the model's goal
    /// ([`QueryOptions::goal`](crate::QueryOptions::goal)) averages over, as
    /// `(factor, weight)` pairs (the current lengthscales multiplied by `factor`; the
    /// weights sum to 1); [`acquisition_hypotheses_for`](Self::acquisition_hypotheses_for)
    /// gives them for any goal.
    ///
    /// When the model fits its lengthscales (a schedule other than
    /// [`FitSchedule::Fixed`]), [`QueryOptions::average_lengthscales`] is on, it holds
    /// answers and a fit would run ([`SCHEDULED_EP_WORK_LIMIT`]): the factors
    /// `exp((t + c) s)` for `t` in [`HEDGE_STEPS`] (-1, 0, 1) and `c` = [`HEDGE_CENTRE`]
    /// (-1) for [`QueryGoal::Learn`] (0 for the other goals), `s` the prior's shared
    /// standard deviation (1 without a prior), weighted by the prior's density of the
    /// step, `exp(-t^2 / 2)` (0.27, 0.45, 0.27). For `Learn` that is the fit itself
    /// (factor 1) and two shorter hypotheses, the prior's spread around a centre one
    /// standard deviation below the fit ([`HEDGE_CENTRE`] says why); for the other goals
    /// the spread around the fit. Otherwise the current kernel alone.
    ///
    /// Why not the evidence's weights ([`lengthscale_hypotheses`](Self::lengthscale_hypotheses)):
    /// on answers to actively chosen pairs the evidence is biased towards long
    /// lengthscales (the pairs were chosen where a smooth function is unsure, and its
    /// answers rarely contradict one), and it puts under 1% on the shorter hypotheses
    /// exactly when they are needed (`docs/decisions/2026-12-17-query-hypotheses.md`).
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// assert_eq!(m.acquisition_hypotheses(), vec![(1.0, 1.0)]); // no answers yet
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let h = m.acquisition_hypotheses();
    /// assert_eq!(h.len(), 3);
    /// assert!((h.iter().map(|&(_, w)| w).sum::<f64>() - 1.0).abs() < 1e-12);
    /// ```
    ///
    /// [`QueryOptions::average_lengthscales`]: crate::QueryOptions::average_lengthscales
    /// [`SCHEDULED_EP_WORK_LIMIT`]: crate::SCHEDULED_EP_WORK_LIMIT
    #[must_use]
    pub fn acquisition_hypotheses(&self) -> Vec<(f64, f64)> {
        self.acquisition_hypotheses_for(self.query_options().goal)
    }

    /// [`acquisition_hypotheses`](Self::acquisition_hypotheses) for `goal`: centred
    /// [`HEDGE_CENTRE`] below the fit for [`QueryGoal::Learn`], on the fit (`e^-s`, 1,
    /// `e^s`) for [`QueryGoal::Best`] and [`QueryGoal::InformationGain`].
    ///
    /// Why not for `Best`: it asks near the predicted optimum, where the whole box's
    /// short structure matters less, and the lean cost it regret on `functions.py` (20
    /// seeds, 25 functions: 0.129 against 0.113 centred on the fit). `InformationGain`,
    /// the paper's criterion, keeps the hedge it was measured with.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel, QueryGoal};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let learn = m.acquisition_hypotheses_for(QueryGoal::Learn);
    /// let best = m.acquisition_hypotheses_for(QueryGoal::Best);
    /// assert!(learn.iter().all(|&(f, _)| f <= 1.0));
    /// assert!(best.iter().any(|&(f, _)| f > 1.0));
    /// ```
    #[must_use]
    pub fn acquisition_hypotheses_for(&self, goal: QueryGoal) -> Vec<(f64, f64)> {
        let options = self.hyperparameter_options();
        let averaged = self.query_options().average_lengthscales
            && options.schedule != FitSchedule::Fixed
            && !self.is_empty()
            && self.ep_work() <= crate::SCHEDULED_EP_WORK_LIMIT;
        if !averaged {
            return vec![(1.0, 1.0)];
        }
        let step = options.prior.map_or(1.0, |p| p.scale);
        let centre = goal.rule().hedge_centre();
        let raw: Vec<f64> = HEDGE_STEPS.iter().map(|t| (-0.5 * t * t).exp()).collect();
        let total: f64 = raw.iter().sum();
        HEDGE_STEPS
            .iter()
            .zip(&raw)
            .map(|(t, w)| ((step * (t + centre)).exp(), w / total))
            .collect()
    }
}
