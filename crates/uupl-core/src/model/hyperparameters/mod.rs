//! Fitting the hyperparameters of a model: the lengthscales (and, where the options say
//! so, the answer noise and the kernel's variance) by maximising the evidence plus the
//! priors of [`crate::hyperparameters`], with L-BFGS (`objective.rs`); the evidence and its
//! gradients (`evidence.rs`); the lengthscale hypotheses the acquisition averages over
//! (`hypotheses.rs`).

use super::*;
use crate::hyperparameters::{
    HyperparameterOptions, HyperparameterReport, EXPLORE_EVERY, LOG_RANGE,
};
use objective::{log_widths, noise_starts, run_start, same_start, Objective, StartRun};

mod evidence;
mod hypotheses;
mod objective;

/// Fits the lengthscales of `model` (see the module documentation); on success the model
/// holds the fitted kernel and its posterior. Called by
/// [`PreferenceModel::fit_hyperparameters`].
///
/// With `explore` the restarts of `opts` are tried besides the warm start; without it only
/// the warm start (scheduled fits between [`EXPLORE_EVERY`] answers).
pub(crate) fn fit<K: Kernel>(
    model: &mut PreferenceModel<K>,
    opts: &HyperparameterOptions,
    explore: bool,
) -> Result<HyperparameterReport> {
    if model.is_empty() {
        return Err(UuplError::Empty {
            what: "answers (a hyperparameter fit needs at least one)",
        });
    }
    opts.validate()?;
    let (warm_noise, restart_noise) = noise_starts(model, opts);
    // the variance: warm from the model's, restarts from the prior's median
    let variance = opts.variance.prior_for(model.answer_facts());
    let warm_variance = variance.map(|_| model.kernel().variance().ln());
    let restart_variance = variance.map(|p| p.loc);
    let mut theta0 = model.kernel().log_lengthscales();
    theta0.extend(warm_noise);
    theta0.extend(warm_variance);
    // the kernel's shape parameters (a mixed kernel's logit w): warm from the model's,
    // restarts from the prior's centre (w = 1/2)
    let warm_shape = model.kernel().shape_parameters();
    theta0.extend(&warm_shape);
    let (log_widths, dim) = log_widths(model);
    let mut starts = vec![theta0.clone()];
    let centre = opts.prior.unwrap_or_default().mean(dim);
    let spread = opts.prior.unwrap_or_default().scale;
    let mut rng = ChaCha8Rng::seed_from_u64(model.len() as u64);
    let at = |z: f64| -> Vec<f64> {
        let mut start: Vec<f64> = log_widths
            .iter()
            .map(|w| w + (centre + spread * z).clamp(LOG_RANGE.0 + 1.0, LOG_RANGE.1 - 1.0))
            .collect();
        start.extend(restart_noise);
        start.extend(restart_variance);
        start.extend(std::iter::repeat_n(0.0, warm_shape.len()));
        start
    };
    let restarts = if explore { opts.restarts } else { 0 };
    // the first two restarts descend from the basins a scan of the prior's quantiles
    // finds (`scan_basins`), the others from draws from the prior
    let basins = if restarts > 0 {
        scan_basins(&Objective::new(model, opts), &at)
    } else {
        Vec::new()
    };
    for r in 0..restarts {
        let start = match basins.get(r) {
            Some(z) if r < 2 => at(*z),
            _ => at(crate::normal::sample(&mut rng)),
        };
        // a restart where a start already is (a model still at the prior's centre, as
        // every first fit is) would repeat that run exactly: skip it
        if !starts.iter().any(|s| same_start(s, &start)) {
            starts.push(start);
        }
    }
    // every start on its own working copy, in parallel: the runs are independent, so
    // the result does not depend on the number of threads
    let runs = crate::model::map_blocks_of(&starts, 1, |s| {
        let own = Objective::new(model, opts);
        vec![run_start(&own, &s[0], opts.max_iterations).map(|r| (r, own))]
    });
    let mut iterations = 0;
    let mut evaluations = 0;
    let mut last_error = None;
    let mut best: Option<(StartRun, Objective<K>)> = None;
    for run in runs {
        match run {
            Ok((r, own)) => {
                iterations += r.iterations;
                evaluations += *own.evaluations.borrow();
                // the first of equal optima, as a sequential run would keep
                if best.as_ref().is_none_or(|(b, _)| r.cost < b.cost) {
                    best = Some((r, own));
                }
            }
            Err(e) => last_error = Some(e),
        }
    }
    let Some((best, objective)) = best else {
        return Err(last_error.unwrap_or(UuplError::InvalidParameter {
            name: "hyperparameters",
            reason: "no start could be evaluated".into(),
        }));
    };
    let theta = best.theta;
    let clamped = objective.clamped(&theta);
    let n = objective.lengthscales();
    let kernel = objective.kernel_at(&clamped)?;
    let sigma = objective.sigma(&clamped);
    // the caller restores the model if this fails
    if let Some(sigma) = sigma {
        model.set_answer_noise_unfitted(sigma);
    }
    model.replace_kernel(kernel)?;
    let mut log_prior = opts
        .prior
        .map_or(0.0, |p| p.log_density(&objective.unit(&clamped), dim).0);
    if let (Some(p), Some(s)) = (objective.noise, clamped.get(n)) {
        log_prior -= 0.5 * s * s / (p.scale * p.scale);
    }
    if let (Some(p), Some(i)) = (objective.variance, objective.variance_index()) {
        log_prior += p.log_density(clamped[i]).0;
    }
    let i0 = objective.shape_index();
    for t in &clamped[i0..i0 + objective.shape] {
        log_prior += Objective::<K>::shape_log_prior(*t).0;
    }
    Ok(HyperparameterReport {
        lengthscales: clamped[..n].iter().map(|t| t.exp()).collect(),
        unit_lengthscales: objective.unit(&clamped).iter().map(|t| t.exp()).collect(),
        answer_noise: model.answer_noise(),
        variance: model.kernel().variance(),
        // the evidence of the best evaluation, which is the model's now (a fresh EP run
        // from cold sites reaches the same fixed point, at a tenth of the fit's time)
        log_evidence: best.log_evidence,
        log_prior,
        iterations,
        evaluations,
        starts: starts.len(),
        converged: best.converged,
    })
}

/// The prior quantiles (in standard deviations of the shared log-lengthscale) that an
/// exploring fit scans before it descends.
const SCAN: [f64; 9] = [-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0];

/// The starts an exploring fit descends from, best first: the local minima of the cost
/// (minus log evidence minus log prior) along the prior's quantiles [`SCAN`] of the shared
/// log-lengthscale, every dimension at its prior centre (`at(z)` is the start at `z`).
///
/// Why: the evidence over the lengthscale can have two basins, a flat function that calls
/// the answers' structure noise and a wiggly one that explains it. L-BFGS's first step,
/// about one log unit, can cross from a narrow basin into the other, so descending from a
/// fixed point finds the basin the step lands in, not the better one (measured on a
/// Sim 1 trial: from the prior's centre and from 1.5 standard deviations below it the fit
/// ended at the flat basin, log posterior -20.74, while the wiggly one a third of a log
/// unit away has -20.27; `docs/decisions/2026-12-25-lengthscale-basins.md`). A scan of
/// nine quantiles, nine evidence evaluations at each exploring fit, finds both basins;
/// points whose evidence cannot be evaluated are left out.
fn scan_basins<K: Kernel>(objective: &Objective<K>, at: &dyn Fn(f64) -> Vec<f64>) -> Vec<f64> {
    let costs: Vec<Option<f64>> = SCAN
        .iter()
        .map(|&z| {
            objective
                .evaluate(&at(z))
                .ok()
                .map(|(c, _)| c)
                .filter(|c| c.is_finite())
        })
        .collect();
    let mut minima: Vec<(f64, f64)> = (0..SCAN.len())
        .filter_map(|i| {
            let c = costs[i]?;
            let lower = |j: Option<usize>| {
                j.and_then(|j| costs.get(j).copied().flatten())
                    .is_none_or(|n| c <= n)
            };
            (lower(i.checked_sub(1)) && lower(Some(i + 1))).then_some((c, SCAN[i]))
        })
        .collect();
    minima.sort_by(|a, b| a.0.total_cmp(&b.0));
    minima.into_iter().map(|(_, z)| z).collect()
}

impl<K: Kernel> PreferenceModel<K> {
    /// Fits the kernel's lengthscales now (see [`evidence`](crate::hyperparameters)) and refits
    /// the posterior. Errors, and changes nothing, on a model without answers.
    ///
    /// ```
    /// use uupl_core::{HyperparameterOptions, Level, PreferenceModel, Rbf, UncertaintyLevels};
    /// let kernel = Rbf::ard_from_lengthscales(&[1.0, 1.0])?;
    /// let mut m = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?)
    ///     .with_bounds(&[(0.0, 1.0), (20.0, 80.0)])?;
    /// for i in 0..12 {
    ///     let (a, b) = (0.08 * i as f64, 0.08 * (11 - i) as f64);
    ///     let (xa, xb) = ([a, 25.0 + 4.0 * i as f64], [b, 70.0 - 3.0 * i as f64]);
    ///     let (w, l) = if xa[0] > xb[0] { (xa, xb) } else { (xb, xa) }; // likes x0
    ///     m.add(&w, &l, Level::Confident)?;
    /// }
    /// let report = m.fit_hyperparameters()?;
    /// assert_eq!(report.lengthscales.len(), 2);
    /// assert!(report.log_evidence.is_finite());
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    ///
    /// The EP evidence costs about `answers x P^2` per sweep for `P` distinct pairs, over
    /// some 50 evaluations; a fit above [`EP_WORK_LIMIT`] is refused with
    /// [`UuplError::TooLarge`] (minutes of work: fix the kernel, or fit on a subset of
    /// the answers).
    pub fn fit_hyperparameters(&mut self) -> Result<HyperparameterReport> {
        self.fit_and_record(true, EP_WORK_LIMIT)
    }

    /// Runs [`fit`] atomically and records its report; refuses a fit whose EP
    /// work per sweep exceeds `limit`.
    pub(super) fn fit_and_record(
        &mut self,
        explore: bool,
        limit: usize,
    ) -> Result<HyperparameterReport> {
        if self.kernel.deviation_scale().is_some() {
            return Err(UuplError::InvalidParameter {
                name: "kernel",
                reason: "a model with a population prior fits only its deviation from \
                         the population (fit_deviation), with the population's lengthscales"
                    .into(),
            });
        }
        if self.evidence.approximation == EvidenceApproximation::Ep {
            let work = self.ep_work();
            if work > limit {
                return Err(UuplError::TooLarge {
                    what: "EP evidence work per sweep (answers x dimension^2)",
                    size: work,
                    limit,
                    reason: "fitting the lengthscales would take minutes; fix them \
                             (hyperparameters=\"fixed\") or fit on a subset of the answers",
                });
            }
        }
        let options = self.evidence;
        self.atomically(|m| {
            let report = fit(m, &options, explore)?;
            m.hyperparameter_report = Some(report.clone());
            Ok(report)
        })
    }

    /// Runs the scheduled hyperparameter fit after answers were added; if it fails the
    /// model keeps the answers and its previous kernel.
    pub(super) fn scheduled_fit(&mut self, before: usize) {
        if self.kernel.deviation_scale().is_some() {
            // a population prior: only the person's deviation from it is fitted
            if self.evidence.due(before, self.len()) {
                self.scheduled_fit_error = self.fit_deviation().err().map(|e| e.to_string());
            }
            return;
        }
        if self.evidence.due(before, self.len()) {
            let every = EXPLORE_EVERY;
            let explore =
                self.hyperparameter_report.is_none() || self.len() / every > before / every;
            // a failed fit keeps the answers and the previous kernel (atomic)
            self.scheduled_fit_error = self
                .fit_and_record(explore, SCHEDULED_EP_WORK_LIMIT)
                .err()
                .map(|e| e.to_string());
        }
    }

    /// The work of one EP sweep: every answer updates the posterior covariance of the
    /// space EP runs in, `M x M` in point space and `P x P` otherwise.
    pub(crate) fn ep_work(&self) -> usize {
        let dim = match self.solver_space() {
            SolverSpace::Point => self.store.len(),
            _ => self.pairs.len(),
        };
        self.comparisons
            .len()
            .saturating_mul(dim)
            .saturating_mul(dim)
    }

    /// The widths of the unit cube of the lengthscale prior: the space's
    /// ([`Space::widths`]), the bounds, or the bounding box of the compared points (1 along
    /// a dimension where they do not spread).
    pub(crate) fn unit_widths(&self) -> Vec<f64> {
        if let Some(space) = &self.space {
            return space.widths();
        }
        if let Some(b) = &self.bounds {
            return b.iter().map(|(lo, hi)| hi - lo).collect();
        }
        let d = self.store.dim.max(1);
        (0..d)
            .map(|i| {
                let (lo, hi) = (0..self.store.len())
                    .map(|m| self.store.get(m)[i])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                        (lo.min(x), hi.max(x))
                    });
                let w = hi - lo;
                if w > 0.0 && w.is_finite() {
                    w
                } else {
                    1.0
                }
            })
            .collect()
    }
}
