//! The population model's parts that need the model's insides: the pooled fit over
//! the points `(x, i)`, the prior's summary on inducing points, a new participant's model
//! with the prior, and the fit of its deviation from the population (see [`crate::population`]).

use super::*;
use crate::hyperparameters::FitSchedule;
use crate::kernel::AnyKernel;
use crate::population::{
    MultiTask, Population, PopulationKernel, PopulationOptions, PopulationReport,
    PopulationSummary, DEVIATION_LENGTHSCALE_FACTORS, DEVIATION_SCALE_GRID,
    DEVIATION_SCALE_PRIOR_SD, LENGTHSCALE_FACTORS, POPULATION_WEIGHT_GRID,
    POPULATION_WEIGHT_PRIOR_SD,
};

fn invalid(name: &'static str, reason: String) -> UuplError {
    UuplError::InvalidParameter { name, reason }
}

/// The unit-variance kernel of the pooled fit: the first model's family with the
/// geometric mean of every model's lengthscales, per dimension.
fn base_kernel(models: &[&PreferenceModel<AnyKernel>], dim: usize) -> Result<AnyKernel> {
    let mut sum = vec![0.0; dim];
    for m in models {
        let ll = m.kernel().log_lengthscales();
        for (j, s) in sum.iter_mut().enumerate() {
            *s += if ll.len() == dim { ll[j] } else { ll[0] };
        }
    }
    let lengths: Vec<f64> = sum
        .iter()
        .map(|s| (s / models.len() as f64).exp())
        .collect();
    models[0]
        .kernel()
        .with_ard_lengthscales(&lengths)?
        .with_signal_variance(1.0)
}

impl Population {
    /// Fits the population of the earlier participants' models `models` (their answers,
    /// kernels and bounds; see the [module docs](crate::population)).
    ///
    /// Refused, with the argument named: an empty list, a model without answers, models
    /// of different dimensions, kernel families (RBF, each Matern), bounds or likelihoods, models with a typed space or a
    /// population prior of their own, and `options.inducing == 0` or a split outside
    /// `(0, 1)`.
    pub fn from_models(
        models: &[&PreferenceModel<AnyKernel>],
        options: &PopulationOptions,
    ) -> Result<Self> {
        if models.is_empty() {
            return Err(UuplError::Empty { what: "models" });
        }
        if options.inducing == 0 {
            return Err(invalid("inducing", "must be at least 1".into()));
        }
        if !(options.split > 0.0 && options.split < 1.0) {
            return Err(invalid(
                "split",
                format!("must lie in (0, 1), got {}", options.split),
            ));
        }
        let first = models[0];
        let dim = first
            .dim()
            .ok_or_else(|| invalid("models", "model 0 has no dimension yet".into()))?;
        for (i, m) in models.iter().enumerate() {
            if m.is_empty() {
                return Err(invalid("models", format!("model {i} has no answers")));
            }
            if m.dim() != Some(dim) {
                return Err(invalid(
                    "models",
                    format!(
                        "model {i} has dimension {}, model 0 has {dim}",
                        m.dim().unwrap_or(0)
                    ),
                ));
            }
            if m.space().is_some() {
                return Err(invalid(
                    "models",
                    format!("model {i} has a typed space; a population needs models in a box"),
                ));
            }
            if matches!(m.kernel(), AnyKernel::Population(_) | AnyKernel::Mixed(_)) {
                return Err(invalid(
                    "models",
                    format!(
                        "model {i} has a {} kernel; a population is fitted from RBF or Matern models",
                        m.kernel().kind()
                    ),
                ));
            }
            // the unit kernels are model 0's family with the averaged lengthscales: a
            // model of another family would be read as if it were of model 0's
            if m.kernel().kind() != first.kernel().kind() {
                return Err(invalid(
                    "models",
                    format!(
                        "model {i} has a {} kernel, model 0 a {} kernel; a population pools \
                         models of one kernel family",
                        m.kernel().kind(),
                        first.kernel().kind()
                    ),
                ));
            }
            if m.bounds() != first.bounds() {
                return Err(invalid(
                    "models",
                    format!(
                        "model {i} has bounds {:?}, model 0 has {:?}",
                        m.bounds(),
                        first.bounds()
                    ),
                ));
            }
            if m.likelihood() != first.likelihood() {
                return Err(invalid(
                    "models",
                    format!(
                        "model {i} has the {:?} likelihood, model 0 the {:?} likelihood",
                        m.likelihood(),
                        first.likelihood()
                    ),
                ));
            }
        }
        let base0 = base_kernel(models, dim)?;
        let total0 = (models
            .iter()
            .map(|m| m.kernel().variance().ln())
            .sum::<f64>()
            / models.len() as f64)
            .exp();
        // the two unit kernels: k_0 with the shared lengthscales, and with the deviations'
        let kernel_at = |(base, dev): &(AnyKernel, AnyKernel), split: f64, total: f64| MultiTask {
            base: base.clone(),
            deviation_base: dev.clone(),
            shared: split * total,
            deviation: (1.0 - split) * total,
            dim,
        };
        let bases0 = (base0.clone(), base0.clone());
        let mut pooled =
            PreferenceModel::new(kernel_at(&bases0, options.split, total0), first.levels)
                .with_likelihood(first.likelihood())?
                .with_gmm(None)?
                .with_hyperparameter_options(HyperparameterOptions {
                    schedule: FitSchedule::Fixed,
                    ..HyperparameterOptions::default()
                })?
                .with_newton(NewtonOptions {
                    space: SolverSpace::Auto,
                    ..first.newton()
                })?;
        pooled.answer_noise = first.answer_noise;
        // each person's answers are read with that person's own levels (and answer noise):
        // calibrated participants differ in what "confident" means
        let own: Vec<[f64; 4]> = models
            .iter()
            .map(|m| m.effective_levels().as_array())
            .collect();
        if own.iter().any(|u| *u != own[0]) {
            pooled.pair_levels = Some(std::sync::Arc::new(super::PairLevels {
                coordinate: dim,
                scales: own,
            }));
        }
        let (mut winners, mut losers, mut levels, mut ties) = (vec![], vec![], vec![], vec![]);
        for (i, m) in models.iter().enumerate() {
            for c in m.comparisons() {
                for (out, p) in [(&mut winners, c.winner), (&mut losers, c.loser)] {
                    out.extend_from_slice(m.store.get(p));
                    out.push(i as f64);
                }
                levels.push(c.level);
                ties.push(c.tie);
            }
        }
        let answers = levels.len();
        pooled.add_answers(
            Points::new(&winners, dim + 1)?,
            Points::new(&losers, dim + 1)?,
            &levels,
            &ties,
        )?;
        let mut evaluations = 0;
        let mut evidence = |m: &mut PreferenceModel<MultiTask>,
                            base: &(AnyKernel, AnyKernel),
                            split: f64,
                            total: f64| {
            evaluations += 1;
            m.atomically(|m| m.replace_kernel(kernel_at(base, split, total)))
                .and_then(|_| m.log_evidence())
                .unwrap_or(f64::NEG_INFINITY)
        };
        // the split and total for one pair of unit kernels: a golden section of the split
        // in logit (`steps`), then the total, then (`twice`) the split again
        let mut search = |m: &mut PreferenceModel<MultiTask>,
                          base: &(AnyKernel, AnyKernel),
                          steps: usize,
                          twice: bool| {
            let (mut split, mut total) = (options.split, total0);
            let mut best = evidence(m, base, split, total);
            if options.fit {
                for round in 0..(1 + usize::from(twice)) {
                    let (s, e) = golden_logit(|s| evidence(m, base, s, total), steps);
                    if e > best {
                        (split, best) = (s, e);
                    }
                    if round == 0 {
                        for t in [0.5 * total, 2.0 * total] {
                            let e = evidence(m, base, split, t);
                            if e > best {
                                (total, best) = (t, e);
                            }
                        }
                    }
                }
            }
            (split, total, best)
        };
        let scaled = |factor: f64| -> Result<AnyKernel> {
            let ll: Vec<f64> = base0
                .log_lengthscales()
                .iter()
                .map(|l| l + factor.ln())
                .collect();
            base0.with_log_lengthscales(&ll)
        };
        let mut bases = bases0.clone();
        if options.fit && options.lengthscales {
            // the lengthscales by the pooled evidence: a common factor on the earlier
            // models' (each fitted to one person's few answers), then the deviations'
            // factor relative to the shared function's, each on a grid scored with a
            // short search of the split and total
            let mut best = f64::NEG_INFINITY;
            for c in LENGTHSCALE_FACTORS {
                let k = scaled(c)?;
                let cand = (k.clone(), k);
                let (_, _, e) = search(&mut pooled, &cand, 5, false);
                if e > best {
                    (best, bases) = (e, cand);
                }
            }
            let shared = bases.0.clone();
            let ll = shared.log_lengthscales();
            for r in DEVIATION_LENGTHSCALE_FACTORS {
                if r == 1.0 {
                    continue;
                }
                let dev = shared
                    .with_log_lengthscales(&ll.iter().map(|l| l + r.ln()).collect::<Vec<_>>())?;
                let cand = (shared.clone(), dev);
                let (_, _, e) = search(&mut pooled, &cand, 5, false);
                if e > best {
                    (best, bases) = (e, cand);
                }
            }
        }
        let (mut split, mut total, best) = search(&mut pooled, &bases, 8, true);
        if bases != bases0 {
            // the short searches chose other lengthscales: keep them only if their full
            // search beats the earlier models' own (so the fit never lowers the evidence)
            let (s0, t0, e0) = search(&mut pooled, &bases0, 8, true);
            if e0 >= best {
                (split, total, bases) = (s0, t0, bases0.clone());
            }
        }
        pooled.replace_kernel(kernel_at(&bases, split, total))?;
        let log_evidence = pooled.log_evidence()?;
        let prior = shared_prior(
            &pooled,
            &bases,
            split * total,
            (1.0 - split) * total,
            options,
        )?;
        let lengthscales = bases.0.log_lengthscales().iter().map(|l| l.exp()).collect();
        let deviation_lengthscales = bases.1.log_lengthscales().iter().map(|l| l.exp()).collect();
        let report = PopulationReport {
            shared_variance: split * total,
            deviation_variance: (1.0 - split) * total,
            lengthscales,
            deviation_lengthscales,
            log_evidence,
            evaluations,
            inducing: prior.inducing_count(),
            people: models.len(),
            answers,
        };
        Ok(Population {
            pooled,
            prior,
            report,
            bounds: first.bounds.clone(),
            likelihood: first.likelihood(),
        })
    }

    /// The population's summary at the points `x` (see [`PopulationSummary`]): the
    /// posterior mean and standard deviation of the shared function and the spread of the
    /// earlier participants around it.
    pub fn summary(&self, x: Points<'_>) -> Result<PopulationSummary> {
        let d = self.dim();
        if x.dim() != d {
            return Err(UuplError::DimensionMismatch {
                what: "x",
                expected: d,
                got: x.dim(),
            });
        }
        let n = x.len();
        let task = |i: f64| -> Vec<f64> {
            (0..n)
                .flat_map(|r| x.row(r).iter().copied().chain([i]))
                .collect()
        };
        let g = self.pooled.predict(Points::new(&task(-1.0), d + 1)?)?;
        let mut sq = vec![0.0; n];
        for i in 0..self.report.people {
            let f = self
                .pooled
                .predict_mean(Points::new(&task(i as f64), d + 1)?)?;
            for ((s, fi), gi) in sq.iter_mut().zip(&f).zip(&g.mean) {
                *s += (fi - gi) * (fi - gi);
            }
        }
        let people = self.report.people as f64;
        Ok(PopulationSummary {
            mean: g.mean,
            sd: g.variance.iter().map(|v| v.sqrt()).collect(),
            spread: sq.iter().map(|s| (s / people).sqrt()).collect(),
            deviation_sd: self.report.deviation_variance.sqrt(),
        })
    }
}

/// Golden-section search of `f` over the split in `(0.02, 0.98)`, in logit coordinates;
/// returns the best split seen and its value.
fn golden_logit(mut f: impl FnMut(f64) -> f64, steps: usize) -> (f64, f64) {
    let sigmoid = |t: f64| 1.0 / (1.0 + (-t).exp());
    let logit = |p: f64| (p / (1.0 - p)).ln();
    let (mut lo, mut hi) = (logit(0.02), logit(0.98));
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let mut a = hi - r * (hi - lo);
    let mut b = lo + r * (hi - lo);
    let (mut fa, mut fb) = (f(sigmoid(a)), f(sigmoid(b)));
    let mut best = if fa >= fb { (a, fa) } else { (b, fb) };
    for _ in 0..steps {
        if fa >= fb {
            hi = b;
            (b, fb) = (a, fa);
            a = hi - r * (hi - lo);
            fa = f(sigmoid(a));
        } else {
            lo = a;
            (a, fa) = (b, fb);
            b = lo + r * (hi - lo);
            fb = f(sigmoid(b));
        }
        for (t, v) in [(a, fa), (b, fb)] {
            if v > best.1 {
                best = (t, v);
            }
        }
    }
    (sigmoid(best.0), best.1)
}

/// The posterior of `g` summarised on inducing points chosen among the pooled points by
/// greedy variance under `k_g` (see [`crate::population`]).
fn shared_prior(
    pooled: &PreferenceModel<MultiTask>,
    (base, deviation_base): &(AnyKernel, AnyKernel),
    shared: f64,
    deviation: f64,
    options: &PopulationOptions,
) -> Result<PopulationKernel> {
    let d = pooled.kernel.dim;
    let kg = MultiTask {
        base: base.clone(),
        deviation_base: deviation_base.clone(),
        shared,
        deviation: 0.0,
        dim: d,
    };
    let lr = LowRank::select(&kg, &pooled.store, options.inducing);
    let m = lr.len();
    let mut z = Vec::with_capacity(m * (d + 1));
    for &p in &lr.pivots {
        z.extend_from_slice(&pooled.store.get(p)[..d]);
        z.push(-1.0);
    }
    let rows: Vec<&[f64]> = z.chunks(d + 1).collect();
    // the posterior of g(Z): mean mu, covariance K_ZZ - V^T V (V from the pooled
    // Laplace state, see PreferenceModel::project)
    pooled.ensure_fitted()?;
    let (mu, v) = pooled.project(&rows);
    let inducing: Vec<f64> = z.chunks(d + 1).flat_map(|r| r[..d].to_vec()).collect();
    // the inducing points' own Cholesky factor under k_g (lr.l, in the greedy order)
    let l = &lr.l;
    let mut chol = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..=i {
            chol[i * m + j] = l[(i, j)];
        }
    }
    // a = L^{-1} mu; I - L^{-1} S L^{-T} = U^T U with U^T = L^{-1} V^T: a Gram matrix,
    // positive semi-definite however ill-conditioned K_ZZ is
    let mut a = mu.clone();
    forward(&chol, m, &mut a);
    let mut ut = Mat::<f64>::from_fn(m, v.nrows(), |i, j| v[(j, i)]);
    linalg::solve_lower(l.as_ref(), ut.as_mut(), Par::Seq);
    let gram = linalg::product(ut.as_ref(), ut.transpose());
    let dmat = Mat::<f64>::from_fn(m, m, |i, j| 0.5 * (gram[(i, j)] + gram[(j, i)]));
    let r = linalg::psd_factor(dmat)?;
    let rank = r.nrows();
    let mut reduction = vec![0.0; rank * m];
    for i in 0..rank {
        for j in 0..m {
            reduction[i * m + j] = r[(i, j)];
        }
    }
    PopulationKernel::from_parts(
        base,
        deviation_base,
        shared,
        deviation,
        d,
        inducing,
        chol,
        a,
        reduction,
        rank,
    )
}

/// Solves `L x = b` in place for a row-major lower triangle.
fn forward(l: &[f64], m: usize, b: &mut [f64]) {
    for i in 0..m {
        let t: f64 = (0..i).map(|j| l[i * m + j] * b[j]).sum();
        b[i] = (b[i] - t) / l[i * m + i];
    }
}

impl PreferenceModel<AnyKernel> {
    /// This model (still without answers) with the population's prior: its kernel
    /// becomes the [`PopulationKernel`] (the population's lengthscales, its posterior of
    /// the shared function and the deviation at the population's scale), and the
    /// scheduled hyperparameter fits fit only the person's deviation from it
    /// ([`fit_deviation`](Self::fit_deviation)).
    ///
    /// Refused: a model with answers, a typed space, another dimension, other bounds or
    /// another likelihood than the population's.
    pub fn with_population(mut self, population: &Population) -> Result<Self> {
        if !self.is_empty() {
            return Err(invalid(
                "population",
                format!(
                    "the model already has {} answers; set the population first",
                    self.len()
                ),
            ));
        }
        if self.space.is_some() {
            return Err(invalid(
                "population",
                "a model with a typed space cannot take a population prior yet".into(),
            ));
        }
        let d = population.dim();
        if let Some(own) = self.dim().filter(|&own| own != d) {
            return Err(UuplError::DimensionMismatch {
                what: "population",
                expected: own,
                got: d,
            });
        }
        if let (Some(own), Some(theirs)) = (self.bounds(), population.bounds()) {
            if own != theirs {
                return Err(invalid(
                    "population",
                    format!("the population's bounds {theirs:?} differ from the model's {own:?}"),
                ));
            }
        }
        if self.likelihood != population.likelihood() {
            return Err(invalid(
                "population",
                format!(
                    "the population was fitted with the {:?} likelihood, the model has {:?}",
                    population.likelihood(),
                    self.likelihood
                ),
            ));
        }
        if self.bounds.is_none() {
            self.bounds = population.bounds.clone();
        }
        self.kernel = AnyKernel::Population(Box::new(population.prior().clone()));
        Ok(self)
    }
}

impl<K: Kernel> PreferenceModel<K> {
    /// The prior mean `m(x)` of the model's kernel ([`Kernel::prior_mean`]: the
    /// population's posterior mean for a population prior, else 0).
    pub fn prior_mean_at(&self, x: &[f64]) -> f64 {
        self.kernel.prior_mean(x)
    }

    /// Fits this person's deviation from a population prior: the weight `alpha` of the
    /// shared function (`f = alpha g + h`) on [`POPULATION_WEIGHT_GRID`] and the
    /// deviation scale `s` on [`DEVIATION_SCALE_GRID`] (multiples of the population's
    /// `v_h`), every pair scored by the model's Laplace log evidence plus the priors
    /// `alpha ~ N(1, POPULATION_WEIGHT_PRIOR_SD^2)` and `ln(s / v_h) ~ N(0,
    /// DEVIATION_SCALE_PRIOR_SD^2)`; keeps the best and returns `(alpha, s)`. Atomic.
    /// Refused for a kernel without a population.
    pub fn fit_deviation(&mut self) -> Result<(f64, f64)> {
        let (Some((current, base)), Some(weight)) = (
            self.kernel.deviation_scale(),
            self.kernel.population_weight(),
        ) else {
            return Err(invalid(
                "kernel",
                format!("a {} kernel has no population prior", self.kernel.kind()),
            ));
        };
        if self.is_empty() {
            return Ok((weight, current));
        }
        self.atomically(|m| {
            let mut best = ((weight, current), f64::NEG_INFINITY);
            for alpha in POPULATION_WEIGHT_GRID {
                let za = (alpha - 1.0) / POPULATION_WEIGHT_PRIOR_SD;
                let with_alpha = m.kernel.with_population_weight(alpha)?;
                for factor in DEVIATION_SCALE_GRID {
                    let s = base * factor;
                    let k = with_alpha.with_signal_variance(s)?;
                    if m.replace_kernel(k).is_err() {
                        continue;
                    }
                    let zs = factor.ln() / DEVIATION_SCALE_PRIOR_SD;
                    let score = m.log_evidence()? - 0.5 * (za * za + zs * zs);
                    if score > best.1 {
                        best = ((alpha, s), score);
                    }
                }
            }
            let ((alpha, s), _) = best;
            let k = m
                .kernel
                .with_population_weight(alpha)?
                .with_signal_variance(s)?;
            m.replace_kernel(k)?;
            Ok((alpha, s))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{Matern, Nu, Rbf};
    use crate::population::PopulationOptions;

    const BOUNDS: [(f64, f64); 2] = [(0.0, 1.0), (0.0, 1.0)];

    /// A fixed-kernel probit model in the unit square (no GMM, no fitting).
    fn plain() -> PreferenceModel<AnyKernel> {
        let k: AnyKernel = Rbf::ard_from_lengthscales(&[0.4, 0.4]).unwrap().into();
        PreferenceModel::new(k, UncertaintyLevels::new([0.2, 0.4, 0.8, 1.6]).unwrap())
            .with_likelihood(AnyLikelihood::Probit)
            .unwrap()
            .with_gmm(None)
            .unwrap()
            .with_bounds(&BOUNDS)
            .unwrap()
            .with_hyperparameter_options(HyperparameterOptions::fixed())
            .unwrap()
    }

    /// A person answering `n` pseudo-random pairs by `taste` (seeded).
    fn person(taste: impl Fn(&[f64]) -> f64, n: usize, seed: u64) -> PreferenceModel<AnyKernel> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = plain();
        for _ in 0..n {
            let a: Vec<f64> = (0..2).map(|_| rng.random::<f64>()).collect();
            let b: Vec<f64> = (0..2).map(|_| rng.random::<f64>()).collect();
            let gap = taste(&a) - taste(&b);
            let level = if gap.abs() > 0.3 {
                Level::VeryConfident
            } else {
                Level::Uncertain
            };
            let (w, l) = if gap >= 0.0 { (&a, &b) } else { (&b, &a) };
            m.add(w, l, level).unwrap();
        }
        m
    }

    fn shared_taste(x: &[f64]) -> f64 {
        -(x[0] - 0.7).powi(2) * 3.0 - (x[1] - 0.3).powi(2) * 3.0
    }

    /// Solves `a x = b` (dense Gaussian elimination with partial pivoting).
    fn solve(a: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
        let n = b.len();
        let mut m: Vec<Vec<f64>> = a
            .iter()
            .zip(b)
            .map(|(r, v)| r.iter().copied().chain([*v]).collect())
            .collect();
        for c in 0..n {
            let p = (c..n)
                .max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))
                .unwrap();
            m.swap(c, p);
            for r in 0..n {
                if r != c {
                    let f = m[r][c] / m[c][c];
                    for k in c..=n {
                        m[r][k] -= f * m[c][k];
                    }
                }
            }
        }
        (0..n).map(|i| m[i][n] / m[i][i]).collect()
    }

    #[test]
    fn prior_matches_dense_textbook_laplace() {
        // two people, four answers each: 16 pooled points, fewer than the inducing cap,
        // so the prior is the exact posterior of g
        let people = [
            person(shared_taste, 4, 1),
            person(|x| shared_taste(x) + x[0], 4, 2),
        ];
        let refs: Vec<_> = people.iter().collect();
        let opts = PopulationOptions {
            fit: false,
            split: 0.6,
            ..PopulationOptions::default()
        };
        let pop = Population::from_models(&refs, &opts).unwrap();
        check_prior_against_dense(&pop.pooled, pop.prior());
        // and with the deviations' lengthscales three times the shared function's
        let mut pooled = pop.pooled.clone();
        let k = pooled.kernel.clone();
        let ll: Vec<f64> = k
            .base
            .log_lengthscales()
            .iter()
            .map(|l| l + 3f64.ln())
            .collect();
        let long = MultiTask {
            deviation_base: k.base.with_log_lengthscales(&ll).unwrap(),
            ..k.clone()
        };
        pooled.replace_kernel(long.clone()).unwrap();
        let bases = (long.base.clone(), long.deviation_base.clone());
        let prior = shared_prior(&pooled, &bases, long.shared, long.deviation, &opts).unwrap();
        let dev = prior.deviation().log_lengthscales();
        assert!((dev[0] - ll[0]).abs() < 1e-12, "{dev:?} vs {ll:?}");
        check_prior_against_dense(&pooled, &prior);
    }

    /// The prior's mean and shared covariance against the dense Laplace formulas of the
    /// pooled model: the mode's stationarity, then `E[g(z)] = k_z^T K^{-1} f` and
    /// `Cov = k_g(a, b) - k_a^T K^{-1} k_b + k_a^T K^{-1} Sigma_f K^{-1} k_b`.
    /// The pooled model's dense kernel matrix over its stored points.
    fn pooled_kernel_matrix(pooled: &PreferenceModel<MultiTask>) -> Vec<Vec<f64>> {
        let n = pooled.store.len();
        let pts: Vec<&[f64]> = (0..n).map(|i| pooled.store.get(i)).collect();
        pts.iter()
            .map(|a| pts.iter().map(|b| pooled.kernel.eval(a, b)).collect())
            .collect()
    }

    fn check_prior_against_dense(pooled: &PreferenceModel<MultiTask>, prior: &PopulationKernel) {
        let n = pooled.store.len();
        let pts: Vec<&[f64]> = (0..n).map(|i| pooled.store.get(i)).collect();
        let kern = &pooled.kernel;
        let kmat = pooled_kernel_matrix(pooled);
        let f = pooled.latent_mode().unwrap();
        // the mode's stationarity, f = K A^T g, and the curvature W = A^T diag(w) A
        let u = pooled.effective_levels().as_array();
        let mut atg = vec![0.0; n];
        let mut w = vec![vec![0.0; n]; n];
        for p in &pooled.pairs {
            let t = p.terms(&pooled.likelihood, f[p.lo] - f[p.hi], &u);
            atg[p.lo] += t.g;
            atg[p.hi] -= t.g;
            for (i, j, s) in [
                (p.lo, p.lo, 1.0),
                (p.hi, p.hi, 1.0),
                (p.lo, p.hi, -1.0),
                (p.hi, p.lo, -1.0),
            ] {
                w[i][j] += s * t.w;
            }
        }
        for i in 0..n {
            let kg: f64 = (0..n).map(|j| kmat[i][j] * atg[j]).sum();
            assert!(
                (kg - f[i]).abs() < 1e-6,
                "stationarity at {i}: {kg} vs {}",
                f[i]
            );
        }
        // Sigma_f = (K^{-1} + W)^{-1} = K (I + W K)^{-1}
        let iwk: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        let v: f64 = (0..n).map(|k| w[i][k] * kmat[k][j]).sum();
                        v + f64::from(u8::from(i == j))
                    })
                    .collect()
            })
            .collect();
        let kinv_f = solve(&kmat, &f);
        let tests: [[f64; 2]; 3] = [[0.1, 0.9], [0.55, 0.45], [0.95, 0.05]];
        let kg_of = |z: &[f64]| -> Vec<f64> {
            let za = [z[0], z[1], -1.0];
            pts.iter().map(|x| kern.eval(&za, x)).collect()
        };
        let shared = prior.shared();
        for za in &tests {
            let kz = kg_of(za);
            let mean: f64 = kz.iter().zip(&kinv_f).map(|(a, b)| a * b).sum();
            let got = prior.prior_mean(za);
            assert!((got - mean).abs() < 1e-6, "mean at {za:?}: {got} vs {mean}");
            for zb in &tests {
                let kzb = kg_of(zb);
                // k_g(a, b) - kz^T K^{-1} kzb + kz^T K^{-1} Sigma_f K^{-1} kzb
                let kinv_b = solve(&kmat, &kzb);
                let t = solve(&iwk, &kinv_b); // (I + W K)^{-1} K^{-1} kzb
                let sig_t: Vec<f64> = (0..n)
                    .map(|i| (0..n).map(|j| kmat[i][j] * t[j]).sum())
                    .collect();
                let kinv_a = solve(&kmat, &kz);
                let quad1: f64 = kinv_a.iter().zip(&kzb).map(|(a, b)| a * b).sum();
                let quad2: f64 = kinv_a.iter().zip(&sig_t).map(|(a, b)| a * b).sum();
                let want = shared.eval(za, zb) - quad1 + quad2;
                let got = prior.eval(za, zb) - prior.deviation().eval(za, zb);
                assert!(
                    (got - want).abs() < 1e-6,
                    "cov {za:?} {zb:?}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn each_person_is_read_with_their_own_levels() {
        // a calibrated participant whose levels are sharper than the others'
        let mut sharp = person(|x| shared_taste(x) - x[1], 12, 7);
        sharp
            .set_levels(UncertaintyLevels::new([0.05, 0.1, 0.2, 0.4]).unwrap())
            .unwrap();
        let people = [
            person(shared_taste, 12, 5),
            sharp,
            person(|x| shared_taste(x) + x[0], 12, 9),
        ];
        let refs: Vec<_> = people.iter().collect();
        let opts = PopulationOptions {
            fit: false,
            split: 0.6,
            ..PopulationOptions::default()
        };
        let pop = Population::from_models(&refs, &opts).unwrap();
        let pooled = &pop.pooled;
        let n = pooled.store.len();
        let kmat = pooled_kernel_matrix(pooled);
        let f = pooled.latent_mode().unwrap();
        let own: Vec<[f64; 4]> = people
            .iter()
            .map(|m| m.effective_levels().as_array())
            .collect();
        // the mode's stationarity f = K A^T g, with g from the textbook likelihood terms
        // under the levels `levels_of(person)`; the person is the points' last coordinate
        let residual = |levels_of: &dyn Fn(usize) -> [f64; 4]| -> f64 {
            let mut atg = vec![0.0; n];
            for p in &pooled.pairs {
                let mut plain = p.clone();
                plain.scales = None;
                let who = pooled.store.get(p.lo)[2] as usize;
                assert_eq!(pooled.store.get(p.hi)[2] as usize, who);
                let t = plain.terms(&pooled.likelihood, f[p.lo] - f[p.hi], &levels_of(who));
                atg[p.lo] += t.g;
                atg[p.hi] -= t.g;
            }
            (0..n)
                .map(|i| ((0..n).map(|j| kmat[i][j] * atg[j]).sum::<f64>() - f[i]).abs())
                .fold(0.0, f64::max)
        };
        let right = residual(&|who| own[who]);
        assert!(
            right < 1e-6,
            "stationarity with each person's levels: {right}"
        );
        // not vacuous: the first person's levels for everyone give another mode
        let first = residual(&|_| own[0]);
        assert!(first > 1e-3, "the first person's levels fit too: {first}");
        // people with the same levels keep the model's own path
        let same = Population::from_models(&[&people[0], &people[2]], &opts).unwrap();
        assert!(same.pooled.pair_levels.is_none());
        assert!(pop.pooled.pair_levels.is_some());
    }

    #[test]
    fn multi_task_with_two_lengthscales_matches_its_formula_and_gradient() {
        let rbf = |l: [f64; 2]| -> AnyKernel { Rbf::ard_from_lengthscales(&l).unwrap().into() };
        let k = MultiTask {
            base: rbf([0.3, 0.5]),
            deviation_base: rbf([0.9, 2.0]),
            shared: 0.7,
            deviation: 0.4,
            dim: 2,
        };
        let se = |a: &[f64], b: &[f64], l: [f64; 2]| -> f64 {
            let r2: f64 = (0..2).map(|j| ((a[j] - b[j]) / l[j]).powi(2)).sum();
            (-0.5 * r2).exp()
        };
        let (a, b, g) = ([0.1, 0.8, 1.0], [0.4, 0.2, 1.0], [0.4, 0.2, -1.0]);
        let same = 0.7 * se(&a, &b, [0.3, 0.5]) + 0.4 * se(&a, &b, [0.9, 2.0]);
        assert!((k.eval(&a, &b) - same).abs() < 1e-12);
        // another person, or the shared function: the shared part only
        assert!((k.eval(&a, &g) - 0.7 * se(&a, &g, [0.3, 0.5])).abs() < 1e-12);
        let other = [0.4, 0.2, 2.0];
        assert!((k.eval(&a, &other) - 0.7 * se(&a, &other, [0.3, 0.5])).abs() < 1e-12);
        // the gradient in the shared log-lengthscales, the deviations' moving with them
        for (x, y) in [(a, b), (a, other)] {
            let mut grad = [0.0; 2];
            let v = k.eval_with_gradient(&x, &y, &mut grad);
            assert!((v - k.eval(&x, &y)).abs() < 1e-12);
            let ll = k.log_lengthscales();
            for j in 0..2 {
                let h = 1e-6;
                let mut up = ll.clone();
                up[j] += h;
                let mut down = ll.clone();
                down[j] -= h;
                let fd = (k.with_log_lengthscales(&up).unwrap().eval(&x, &y)
                    - k.with_log_lengthscales(&down).unwrap().eval(&x, &y))
                    / (2.0 * h);
                assert!((grad[j] - fd).abs() < 1e-7, "grad {j}: {} vs {fd}", grad[j]);
            }
        }
        // moving the shared lengthscales keeps the deviations' ratio to them
        let moved = k.with_ard_lengthscales(&[0.6, 0.25]).unwrap();
        let dev: Vec<f64> = moved
            .deviation_base
            .log_lengthscales()
            .iter()
            .map(|l| l.exp())
            .collect();
        assert!(
            (dev[0] - 1.8).abs() < 1e-9 && (dev[1] - 1.0).abs() < 1e-9,
            "{dev:?}"
        );
    }

    #[test]
    fn fitting_the_lengthscales_never_lowers_the_pooled_evidence() {
        // people who share a narrow bump, each with few answers: their own models cannot
        // tell its width, the pooled answers can
        let narrow = |x: &[f64]| -> f64 {
            -((x[0] - 0.6).powi(2) + (x[1] - 0.4).powi(2)) / (2.0 * 0.1f64.powi(2))
        };
        let people: Vec<_> = (0..6)
            .map(|i| person(|x| narrow(x).exp() + 0.3 * i as f64 * x[0], 8, 40 + i))
            .collect();
        let refs: Vec<_> = people.iter().collect();
        let fixed = PopulationOptions {
            lengthscales: false,
            ..PopulationOptions::default()
        };
        let kept = Population::from_models(&refs, &fixed).unwrap();
        let fitted = Population::from_models(&refs, &PopulationOptions::default()).unwrap();
        let (e0, e1) = (kept.report().log_evidence, fitted.report().log_evidence);
        // (the same search from another warm start may differ in the solver tolerance)
        assert!(
            e1 >= e0 - 1e-6 * e0.abs().max(1.0),
            "fitted {e1} < kept {e0}"
        );
        assert!(fitted.report().evaluations > kept.report().evaluations);
        // kept: both are the earlier models' geometric mean
        assert_eq!(
            kept.report().lengthscales,
            kept.report().deviation_lengthscales
        );
        // the prior's deviation kernel has the fitted deviations' lengthscales
        let dev: Vec<f64> = fitted
            .prior()
            .deviation()
            .log_lengthscales()
            .iter()
            .map(|l| l.exp())
            .collect();
        for (a, b) in dev.iter().zip(&fitted.report().deviation_lengthscales) {
            assert!((a - b).abs() < 1e-9 * b, "{dev:?}");
        }
    }

    #[test]
    fn identical_people_give_a_tight_prior() {
        let one = person(shared_taste, 15, 7);
        let people: Vec<_> = (0..8).map(|_| one.clone()).collect();
        let refs: Vec<_> = people.iter().collect();
        let fitted = Population::from_models(&refs, &PopulationOptions::default()).unwrap();
        let fr = fitted.report();
        assert!(
            fr.deviation_variance < 0.1 * fr.shared_variance,
            "split with the lengthscales fitted: v_g {} v_h {}",
            fr.shared_variance,
            fr.deviation_variance
        );
        // the sd comparison below needs one prior kernel for both populations: the
        // earlier model's own lengthscales (the lengthscale fit would give the eight
        // copies and the one person different ones)
        let same_kernel = PopulationOptions {
            lengthscales: false,
            ..PopulationOptions::default()
        };
        let pop = Population::from_models(&refs, &same_kernel).unwrap();
        let r = pop.report();
        assert!(
            r.deviation_variance < 0.1 * r.shared_variance,
            "split: v_g {} v_h {}",
            r.shared_variance,
            r.deviation_variance
        );
        let x = [0.2, 0.8, 0.7, 0.3, 0.5, 0.5];
        let s = pop.summary(Points::new(&x, 2).unwrap()).unwrap();
        // eight copies of the same answers: the shared function is known better than from
        // one person, and nobody deviates
        let single = Population::from_models(&[&one], &same_kernel).unwrap();
        let s1 = single.summary(Points::new(&x, 2).unwrap()).unwrap();
        let (v8, v1) = (r.shared_variance, single.report().shared_variance);
        for i in 0..3 {
            // the posterior sd of g relative to its prior sd
            let (rel8, rel1) = (s.sd[i] / v8.sqrt(), s1.sd[i] / v1.sqrt());
            assert!(rel8 < rel1, "sd {i}: {rel8} vs {rel1}");
            assert!(
                s.spread[i] < 0.05 * s.sd[i].max(0.1),
                "spread {i}: {}",
                s.spread[i]
            );
        }
        assert!(s.mean[1] > s.mean[0]);
    }

    #[test]
    fn a_single_person_population_reproduces_their_model() {
        let one = person(shared_taste, 12, 3);
        let opts = PopulationOptions {
            fit: false,
            split: 0.5,
            ..PopulationOptions::default()
        };
        let pop = Population::from_models(&[&one], &opts).unwrap();
        // the pooled kernel of one person is their own (same lengthscales, total variance
        // 1), so their pooled function is their own model's posterior
        let grid: Vec<f64> = (0..25)
            .flat_map(|i| [(i % 5) as f64 / 4.0, (i / 5) as f64 / 4.0])
            .collect();
        let own = one.predict(Points::new(&grid, 2).unwrap()).unwrap();
        let task: Vec<f64> = grid.chunks(2).flat_map(|r| [r[0], r[1], 0.0]).collect();
        let pooled = pop.pooled.predict(Points::new(&task, 3).unwrap()).unwrap();
        for i in 0..25 {
            assert!((own.mean[i] - pooled.mean[i]).abs() < 1e-6);
            assert!((own.variance[i] - pooled.variance[i]).abs() < 1e-6);
        }
        // and the new participant's prior mean is half of it (the shared half)
        let new = plain().with_population(&pop).unwrap();
        for (i, x) in grid.chunks(2).enumerate() {
            assert!((new.prior_mean_at(x) - 0.5 * own.mean[i]).abs() < 1e-6);
        }
    }

    #[test]
    fn a_new_participant_starts_from_the_population_and_round_trips() {
        let people: Vec<_> = (0..5)
            .map(|i| person(|x| shared_taste(x) + 0.2 * x[1] * i as f64, 12, 10 + i))
            .collect();
        let refs: Vec<_> = people.iter().collect();
        let pop = Population::from_models(&refs, &PopulationOptions::default()).unwrap();
        let opts = HyperparameterOptions {
            schedule: FitSchedule::EveryAnswer,
            ..HyperparameterOptions::fixed()
        };
        let mut new = plain()
            .with_hyperparameter_options(opts)
            .unwrap()
            .with_population(&pop)
            .unwrap();
        // before any answer it predicts the population's mean
        let p = new
            .predict(Points::new(&[0.7, 0.3, 0.0, 1.0], 2).unwrap())
            .unwrap();
        assert!(p.mean[0] > p.mean[1] + 0.1, "{:?}", p.mean);
        // a person with the opposite taste: the deviation's scale grows
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..12 {
            let a: Vec<f64> = (0..2).map(|_| rng.random::<f64>()).collect();
            let b: Vec<f64> = (0..2).map(|_| rng.random::<f64>()).collect();
            let (w, l) = if shared_taste(&a) <= shared_taste(&b) {
                (&a, &b)
            } else {
                (&b, &a)
            };
            new.add(w, l, Level::VeryConfident).unwrap();
        }
        assert!(
            new.scheduled_fit_error().is_none(),
            "{:?}",
            new.scheduled_fit_error()
        );
        // the opposite person follows the population negatively, or not at all
        let alpha = new.kernel().population_weight().unwrap();
        assert!(alpha <= 0.0, "alpha {alpha}");
        let p = new
            .predict(Points::new(&[0.7, 0.3, 0.0, 1.0], 2).unwrap())
            .unwrap();
        assert!(p.mean[0] < p.mean[1], "{:?}", p.mean);
        // the file keeps the prior and the model bit for bit
        let text = new.to_json();
        let back = PreferenceModel::<AnyKernel>::from_json(&text).unwrap();
        assert_eq!(back.to_json(), text);
        let q = back
            .predict(Points::new(&[0.7, 0.3, 0.0, 1.0], 2).unwrap())
            .unwrap();
        assert_eq!(p, q);
        // a version 7 file cannot hold a population prior
        let old = text.replace("\"version\":8", "\"version\":7");
        let err = PreferenceModel::<AnyKernel>::from_json(&old).unwrap_err();
        assert!(err.to_string().contains("population"), "{err}");
        // an explicit lengthscale fit is refused with the reason
        let err = new.fit_hyperparameters().unwrap_err();
        assert!(err.to_string().contains("deviation"), "{err}");
    }

    #[test]
    fn bad_populations_are_refused_with_the_problem_named() {
        let err = Population::from_models(&[], &PopulationOptions::default()).unwrap_err();
        assert!(err.to_string().contains("models"), "{err}");
        let a = person(shared_taste, 4, 1);
        let empty = plain();
        let err =
            Population::from_models(&[&a, &empty], &PopulationOptions::default()).unwrap_err();
        assert!(err.to_string().contains("model 1 has no answers"), "{err}");
        let mut other = plain().with_bounds(&[(0.0, 2.0), (0.0, 1.0)]).unwrap();
        other
            .add(&[0.1, 0.1], &[0.5, 0.5], Level::Confident)
            .unwrap();
        let err =
            Population::from_models(&[&a, &other], &PopulationOptions::default()).unwrap_err();
        assert!(err.to_string().contains("bounds"), "{err}");
        let k3: AnyKernel = Rbf::ard_from_lengthscales(&[0.4; 3]).unwrap().into();
        let mut three =
            PreferenceModel::new(k3, UncertaintyLevels::new([0.2, 0.4, 0.8, 1.6]).unwrap())
                .with_likelihood(AnyLikelihood::Probit)
                .unwrap();
        three
            .add(&[0.1, 0.1, 0.1], &[0.5, 0.5, 0.5], Level::Confident)
            .unwrap();
        let err =
            Population::from_models(&[&a, &three], &PopulationOptions::default()).unwrap_err();
        assert!(err.to_string().contains("dimension"), "{err}");
        // regression: a Matern model among RBF ones was read as an RBF one (the family
        // was model 0's, so the list's order decided it)
        let k: AnyKernel = Matern::new(Nu::FiveHalves, 0.4).unwrap().into();
        let mut matern =
            PreferenceModel::new(k, UncertaintyLevels::new([0.2, 0.4, 0.8, 1.6]).unwrap())
                .with_likelihood(AnyLikelihood::Probit)
                .unwrap()
                .with_bounds(&BOUNDS)
                .unwrap();
        matern
            .add(&[0.1, 0.1], &[0.5, 0.5], Level::Confident)
            .unwrap();
        for models in [[&a, &matern], [&matern, &a]] {
            let err = Population::from_models(&models, &PopulationOptions::default()).unwrap_err();
            assert!(err.to_string().contains("kernel family"), "{err}");
        }
        let bad = PopulationOptions {
            split: 1.5,
            ..PopulationOptions::default()
        };
        assert!(Population::from_models(&[&a], &bad)
            .unwrap_err()
            .to_string()
            .contains("split"));
        let pop = Population::from_models(&[&a], &PopulationOptions::default()).unwrap();
        assert!(pop
            .summary(Points::new(&[0.1, 0.2, 0.3], 3).unwrap())
            .is_err());
        // a model with answers, or of another dimension, cannot take the prior
        let err = a.clone().with_population(&pop).unwrap_err();
        assert!(err.to_string().contains("already has"), "{err}");
        let fresh3: AnyKernel = Rbf::ard_from_lengthscales(&[0.4; 3]).unwrap().into();
        let m3 = PreferenceModel::new(
            fresh3,
            UncertaintyLevels::new([0.2, 0.4, 0.8, 1.6]).unwrap(),
        )
        .with_likelihood(AnyLikelihood::Probit)
        .unwrap();
        assert!(m3.with_population(&pop).is_err());
    }
}
