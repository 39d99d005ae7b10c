//! The population model: a prior for a new participant from the answers of earlier ones.
//!
//! **The model.** Person `i`'s reward is `f_i = g + h_i`: a shared function
//! `g ~ GP(0, k_g)` and a per-person deviation `h_i ~ GP(0, k_h)`, independent across
//! people, with `k_g = v_g k_0` and `k_h = v_h k_0'` for unit-variance kernels of the
//! earlier participants' family: `k_0` with the shared function's lengthscales, `k_0'`
//! with the deviations'. Pooled, the earlier answers are one preference problem over the points `(x, i)` with
//! the multi-task kernel
//!
//! `k((x, i), (x', j)) = k_g(x, x') + [i == j] k_h(x, x')`,
//!
//! solved by the project's one Laplace posterior ([`crate::laplace`], through a
//! [`PreferenceModel`] over the points `(x, i)`). The split `v_g / (v_g + v_h)` and the
//! total `v_g + v_h` are fitted by the pooled Laplace evidence (a golden-section search
//! of the split, a three-point search of the total, then the split again: about 20
//! Laplace fits, no gradient). So are the lengthscales, before that: a common factor
//! ([`LENGTHSCALE_FACTORS`]) on the geometric mean of the earlier participants' fitted
//! lengthscales (each fitted to one person's few answers; the pooled answers tell them
//! better), then the deviations' factor relative to the
//! shared function's ([`DEVIATION_LENGTHSCALE_FACTORS`]), each candidate scored by the
//! pooled evidence after a short search of the split and total, and kept only if its
//! full search beats the geometric mean's (about 100 Laplace fits in all). The shared function is the task `i = -1`: the
//! cross-covariance of `g(z)` and `f_i(x)` is `k_g(z, x)`, so the pooled model's own
//! prediction at `(z, -1)` is the posterior of `g`.
//!
//! **The prior of a new participant** is `f = g + h` with `g` at its population
//! posterior: `f = m + u`, `u ~ GP(0, Sigma_g + s k_h)`, where `m` and `Sigma_g` are the
//! posterior mean and covariance of `g`. They are summarised on `m_Z` inducing points `Z`
//! chosen among the pooled points by greedy variance ([`crate::inducing`], on `k_g`):
//! with `phi(x) = L_Z^{-1} k_g(Z, x)`, `K_ZZ = L_Z L_Z^T`, the posterior mean `mu_Z` and
//! covariance `S_Z` of `g(Z)`,
//!
//! `m(x) = phi(x)^T L_Z^{-1} mu_Z`,
//! `Sigma_g(x, x') = k_g(x, x') - phi(x)^T (I - L_Z^{-1} S_Z L_Z^{-T}) phi(x')`
//!
//! (the projected process: exact when `Z` spans the pooled points, as it does when they
//! number at most `m_Z`; elsewhere `g` keeps prior variance the inducing points do not
//! explain). This is [`PopulationKernel`], one [`Kernel`] whose
//! [`prior_mean`](Kernel::prior_mean) is `m`: the new participant's model is the ordinary
//! [`PreferenceModel`], its likelihood reading each pair's gap with the offset
//! `m(a) - m(b)`, and its queries see the prior's covariance (so the information gain is
//! small where the population already knows `g` and people agree). It costs
//! `O(m_Z^2)` per kernel value, whatever the size of the population.
//!
//! **What the new participant's model fits**: only how they deviate from the
//! population, `f = alpha g + h` with `h ~ GP(0, s k_0')`: the weight `alpha` of the
//! shared function and the deviation's scale `s`, on grids under priors centred on a
//! member of the population (`alpha = 1`, `s = v_h`), by the model's Laplace evidence
//! ([`PreferenceModel::fit_deviation`]). The lengthscales and `Sigma_g` stay the
//! population's: twenty people's answers fix the lengthscales far better than one
//! person's first ten. The two numbers are what a person unlike the others needs: when
//! their answers contradict `m`, the evidence lowers `alpha` (to 0 or below) and grows
//! `s`, and their own deviation takes over.

use crate::error::{Result, UuplError};
use crate::kernel::{AnyKernel, Kernel};
use crate::model::PreferenceModel;

/// Most inducing points of a population prior ([`PopulationOptions::inducing`]).
pub const DEFAULT_POPULATION_INDUCING: usize = 64;
/// The grid of a common factor on the earlier models' lengthscales (their geometric
/// mean), for the shared function and the deviations alike, fitted by the pooled
/// evidence: each earlier model fitted its lengthscales to one person's few answers, the
/// pooled answers tell them better.
pub const LENGTHSCALE_FACTORS: [f64; 5] = [0.125, 0.25, 0.5, 1.0, 2.0];
/// The grid of the deviations' lengthscales relative to the shared function's, fitted
/// by the pooled evidence after [`LENGTHSCALE_FACTORS`] (people may differ from the
/// population more smoothly, or less, than the shared function varies).
pub const DEVIATION_LENGTHSCALE_FACTORS: [f64; 5] = [0.5, 1.0, 2.0, 4.0, 8.0];
/// The grid of the deviation scale, in multiples of the population's `v_h`.
pub const DEVIATION_SCALE_GRID: [f64; 8] = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0];
/// The grid of the weight `alpha` of the shared function in a person's reward
/// (`f = alpha g + h`): following the population, half of it, not at all, or against it.
pub const POPULATION_WEIGHT_GRID: [f64; 5] = [-1.0, -0.5, 0.0, 0.5, 1.0];
/// Standard deviation of the normal prior of `alpha`, centred on 1 (a member of the
/// population): `alpha = 0` costs 2 nats of evidence, `alpha = -1` 8.
pub const POPULATION_WEIGHT_PRIOR_SD: f64 = 0.5;
/// Standard deviation of the log-normal prior of the deviation scale (centred on the
/// population's `v_h`): a factor of `e^1.5 ~ 4.5` is one standard deviation.
pub const DEVIATION_SCALE_PRIOR_SD: f64 = 1.5;

/// How a population is fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PopulationOptions {
    /// The most inducing points of the prior ([`DEFAULT_POPULATION_INDUCING`]).
    pub inducing: usize,
    /// Fit the split and the total variance by the evidence (`true`, the default), or
    /// keep `split` and the participants' mean variance.
    pub fit: bool,
    /// The split `v_g / (v_g + v_h)` when it is not fitted, and the start otherwise.
    pub split: f64,
    /// With `fit`, also fit the lengthscales by the pooled evidence (`true`, the
    /// default): a common factor on the earlier models' lengthscales
    /// ([`LENGTHSCALE_FACTORS`]), then the deviations' relative to the shared function's
    /// ([`DEVIATION_LENGTHSCALE_FACTORS`]); `false` keeps the earlier models' geometric
    /// mean for both.
    pub lengthscales: bool,
}

impl Default for PopulationOptions {
    fn default() -> Self {
        Self {
            inducing: DEFAULT_POPULATION_INDUCING,
            fit: true,
            split: 0.5,
            lengthscales: true,
        }
    }
}

/// What the population fit found.
#[derive(Debug, Clone, PartialEq)]
pub struct PopulationReport {
    /// `v_g`, the shared function's prior variance.
    pub shared_variance: f64,
    /// `v_h`, the prior variance of each person's deviation.
    pub deviation_variance: f64,
    /// The shared function's lengthscales (one per dimension).
    pub lengthscales: Vec<f64>,
    /// The deviations' lengthscales (one per dimension).
    pub deviation_lengthscales: Vec<f64>,
    /// The pooled Laplace log evidence at the fitted split.
    pub log_evidence: f64,
    /// Pooled Laplace fits the search took.
    pub evaluations: usize,
    /// The number of inducing points of the prior.
    pub inducing: usize,
    /// Earlier participants.
    pub people: usize,
    /// Their answers, in all.
    pub answers: usize,
}

/// The population's summary at a set of points.
#[derive(Debug, Clone, PartialEq)]
pub struct PopulationSummary {
    /// The posterior mean of the shared function `g`.
    pub mean: Vec<f64>,
    /// The posterior standard deviation of `g` (how well the population knows it).
    pub sd: Vec<f64>,
    /// The spread across people: the root mean square over the earlier participants of
    /// their posterior mean deviation `h_i(x)` (small where people agree).
    pub spread: Vec<f64>,
    /// `sqrt(v_h)`: the prior standard deviation of one person's deviation.
    pub deviation_sd: f64,
}

/// `k_g(x, x') + [i == j] k_h(x, x')` over points `(x, i)` (the task `i` as the last
/// coordinate; `i = -1` is the shared function `g` itself, correlated with every task
/// through `k_g` only), with `k_g = shared * base` and `k_h = deviation *
/// deviation_base`: the two unit-variance kernels are of one family and may differ in
/// their lengthscales (the deviation's are the shared ones times one factor, see
/// [`MultiTask::with_log_lengthscales`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct MultiTask {
    /// The shared function's unit-variance kernel.
    pub base: AnyKernel,
    /// The deviations' unit-variance kernel.
    pub deviation_base: AnyKernel,
    pub shared: f64,
    pub deviation: f64,
    pub dim: usize,
}

impl MultiTask {
    /// Whether `a` and `b` are points of the same earlier person (not of `g`).
    fn same_person(&self, a: &[f64], b: &[f64]) -> bool {
        let (i, j) = (a[self.dim], b[self.dim]);
        i >= 0.0 && i == j
    }

    /// `ln(l_h / l_g)` per dimension: how much longer the deviations' lengthscales are.
    fn deviation_offset(&self) -> Vec<f64> {
        let (g, h) = (
            self.base.log_lengthscales(),
            self.deviation_base.log_lengthscales(),
        );
        g.iter().zip(&h).map(|(g, h)| h - g).collect()
    }
}

impl Kernel for MultiTask {
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let d = self.dim;
        let mut v = self.shared * self.base.eval(&a[..d], &b[..d]);
        if self.same_person(a, b) {
            v += self.deviation * self.deviation_base.eval(&a[..d], &b[..d]);
        }
        v
    }
    /// The gradient in the shared log-lengthscales, the deviations' moving with them
    /// (their ratio fixed).
    fn eval_with_gradient(&self, a: &[f64], b: &[f64], grad: &mut [f64]) -> f64 {
        let d = self.dim;
        let mut g = vec![0.0; grad.len()];
        let mut v = self.shared * self.base.eval_with_gradient(&a[..d], &b[..d], &mut g);
        for (t, s) in grad.iter_mut().zip(&g) {
            *t += self.shared * s;
        }
        if self.same_person(a, b) {
            g.iter_mut().for_each(|s| *s = 0.0);
            v += self.deviation
                * self
                    .deviation_base
                    .eval_with_gradient(&a[..d], &b[..d], &mut g);
            for (t, s) in grad.iter_mut().zip(&g) {
                *t += self.deviation * s;
            }
        }
        v
    }
    fn variance(&self) -> f64 {
        self.shared + self.deviation
    }
    fn dim(&self) -> Option<usize> {
        Some(self.dim + 1)
    }
    fn normalised_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        self.base.normalised_sq_dist(&a[..self.dim], &b[..self.dim])
    }
    fn correlation_at(&self, r2: f64) -> f64 {
        self.base.correlation_at(r2)
    }
    /// The shared function's log-lengthscales.
    fn log_lengthscales(&self) -> Vec<f64> {
        self.base.log_lengthscales()
    }
    /// Sets the shared log-lengthscales; the deviations' keep their ratio to them.
    fn with_log_lengthscales(&self, log_l: &[f64]) -> Result<Self> {
        let offset = self.deviation_offset();
        let dev: Vec<f64> = if offset.len() == log_l.len() {
            log_l.iter().zip(&offset).map(|(l, o)| l + o).collect()
        } else {
            let o = offset.first().copied().unwrap_or(0.0);
            log_l.iter().map(|l| l + o).collect()
        };
        Ok(Self {
            base: self.base.with_log_lengthscales(log_l)?,
            deviation_base: self.deviation_base.with_log_lengthscales(&dev)?,
            ..self.clone()
        })
    }
    fn with_signal_variance(&self, variance: f64) -> Result<Self> {
        crate::error::check_positive("variance", variance)?;
        let t = variance / self.variance();
        Ok(Self {
            shared: self.shared * t,
            deviation: self.deviation * t,
            ..self.clone()
        })
    }
    /// Sets the shared lengthscales; the deviations' keep their ratio to them.
    fn with_ard_lengthscales(&self, lengthscales: &[f64]) -> Result<Self> {
        let offset = self.deviation_offset();
        let o = |j: usize| offset.get(j).or(offset.first()).copied().unwrap_or(0.0);
        let dev: Vec<f64> = lengthscales
            .iter()
            .enumerate()
            .map(|(j, l)| l * o(j).exp())
            .collect();
        Ok(Self {
            base: self.base.with_ard_lengthscales(lengthscales)?,
            deviation_base: self.deviation_base.with_ard_lengthscales(&dev)?,
            ..self.clone()
        })
    }
    fn kind(&self) -> String {
        "multi_task".into()
    }
    fn validate(&self) -> Result<()> {
        self.base.validate()?;
        self.deviation_base.validate()?;
        crate::error::check_positive("shared variance", self.shared.max(f64::MIN_POSITIVE))?;
        if !(self.deviation >= 0.0 && self.deviation.is_finite()) {
            return Err(UuplError::NonPositive {
                name: "deviation variance",
                value: self.deviation,
            });
        }
        Ok(())
    }
}

/// The prior of a new participant: the population's posterior of the shared function
/// (mean and covariance, summarised on inducing points) plus a per-person deviation at a
/// scale of its own; see the [module docs](self).
///
/// `k(x, x') = s k_0(x, x') + v_g k_0(x, x') - (R phi(x))^T (R phi(x'))` with
/// `R^T R = I - L_Z^{-1} S_Z L_Z^{-T}`, and [`prior_mean`](Kernel::prior_mean)
/// `m(x) = phi(x)^T a`, `a = L_Z^{-1} mu_Z`.
#[derive(Debug, Clone)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct PopulationKernel {
    /// `k_h` at the participant's scale `s` (its variance).
    deviation: AnyKernel,
    /// `v_h`, the deviation variance the population fitted.
    population_scale: f64,
    /// `k_g` (variance `v_g`).
    shared: AnyKernel,
    /// Dimension of the points.
    dim: usize,
    /// The inducing points `Z`, row by row (`m x dim`).
    inducing: Vec<f64>,
    /// `L_Z`, row-major lower triangle (`m x m`).
    chol: Vec<f64>,
    /// `a = L_Z^{-1} mu_Z`.
    mean_weights: Vec<f64>,
    /// `R` (`rank x m`, row-major).
    reduction: Vec<f64>,
    /// Rows of `R`.
    rank: usize,
    /// `alpha`: how much of the population's shared function this person follows
    /// (`f = alpha g + h`; 1 for a member of the population, fitted with `s`).
    #[cfg_attr(feature = "serde", serde(default = "one"))]
    weight: f64,
    /// Which shared part this is, for the per-thread cache of `R phi(x)` (not stored:
    /// a kernel read from a file gets a new one).
    #[cfg_attr(feature = "serde", serde(skip, default = "next_id"))]
    id: u64,
}

#[cfg(feature = "serde")]
fn one() -> f64 {
    1.0
}

/// A new id for a shared part (a population's posterior of `g`).
fn next_id() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

/// Points whose `R phi(x)` and `m(x)` one thread keeps (cleared when full).
const CACHE_POINTS: usize = 8192;

/// One thread's `(R phi(x), m(x))` of recently seen points of one shared part: a query
/// search or a kernel matrix meets every stored point many times, and `phi(x)` costs
/// `m_Z` kernel values and a triangular solve.
#[derive(Default)]
struct FeatureCache {
    id: u64,
    map: std::collections::HashMap<Vec<u64>, std::rc::Rc<(Vec<f64>, f64)>>,
}

thread_local! {
    static CACHE: std::cell::RefCell<FeatureCache> = std::cell::RefCell::new(FeatureCache::default());
}

impl PartialEq for PopulationKernel {
    /// Equal parts and weight (the cache id is not part of the kernel).
    fn eq(&self, other: &Self) -> bool {
        self.deviation == other.deviation
            && self.population_scale == other.population_scale
            && self.shared == other.shared
            && self.dim == other.dim
            && self.inducing == other.inducing
            && self.chol == other.chol
            && self.mean_weights == other.mean_weights
            && self.reduction == other.reduction
            && self.rank == other.rank
            && self.weight == other.weight
    }
}

impl PopulationKernel {
    /// The number of inducing points.
    #[must_use]
    pub fn inducing_count(&self) -> usize {
        self.mean_weights.len()
    }

    /// The inducing points, row by row.
    #[must_use]
    pub fn inducing_points(&self) -> &[f64] {
        &self.inducing
    }

    /// The deviation kernel `k_h` at the participant's scale.
    #[must_use]
    pub fn deviation(&self) -> &AnyKernel {
        &self.deviation
    }

    /// The shared kernel `k_g`.
    #[must_use]
    pub fn shared(&self) -> &AnyKernel {
        &self.shared
    }

    /// `phi(x) = L_Z^{-1} k_g(Z, x)`.
    fn features(&self, x: &[f64]) -> Vec<f64> {
        let m = self.mean_weights.len();
        let d = self.dim;
        let mut phi: Vec<f64> = (0..m)
            .map(|j| self.shared.eval(x, &self.inducing[j * d..(j + 1) * d]))
            .collect();
        for i in 0..m {
            let row = &self.chol[i * m..i * m + i];
            let t: f64 = row.iter().zip(&phi[..i]).map(|(l, p)| l * p).sum();
            phi[i] = (phi[i] - t) / self.chol[i * m + i];
        }
        phi
    }

    /// `R phi(x)`.
    fn reduced(&self, phi: &[f64]) -> Vec<f64> {
        let m = phi.len();
        (0..self.rank)
            .map(|r| {
                self.reduction[r * m..(r + 1) * m]
                    .iter()
                    .zip(phi)
                    .map(|(a, b)| a * b)
                    .sum()
            })
            .collect()
    }

    /// `(R phi(x), m(x) / alpha)` of a point, from this thread's cache when it has them.
    fn point_terms(&self, x: &[f64]) -> std::rc::Rc<(Vec<f64>, f64)> {
        let key: Vec<u64> = x.iter().map(|v| v.to_bits()).collect();
        CACHE.with(|c| {
            let mut c = c.borrow_mut();
            if c.id != self.id || c.map.len() >= CACHE_POINTS {
                c.map.clear();
                c.id = self.id;
            }
            if let Some(t) = c.map.get(&key) {
                return t.clone();
            }
            let phi = self.features(x);
            let mean = phi.iter().zip(&self.mean_weights).map(|(p, a)| p * a).sum();
            let t = std::rc::Rc::new((self.reduced(&phi), mean));
            c.map.insert(key, t.clone());
            t
        })
    }

    /// `Sigma_g(a, b)`: the shared part of the covariance, before the weight.
    fn shared_part(&self, a: &[f64], b: &[f64]) -> f64 {
        let ra = self.point_terms(a);
        let red: f64 = if a == b {
            ra.0.iter().map(|v| v * v).sum()
        } else {
            let rb = self.point_terms(b);
            ra.0.iter().zip(&rb.0).map(|(x, y)| x * y).sum()
        };
        self.shared.eval(a, b) - red
    }

    /// `alpha`, the weight of the shared function ([`Kernel::with_population_weight`]).
    #[must_use]
    pub fn weight(&self) -> f64 {
        self.weight
    }

    /// Builds the prior from its parts (checked by [`Kernel::validate`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn from_parts(
        base: &AnyKernel,
        deviation_base: &AnyKernel,
        shared_variance: f64,
        deviation_variance: f64,
        dim: usize,
        inducing: Vec<f64>,
        chol: Vec<f64>,
        mean_weights: Vec<f64>,
        reduction: Vec<f64>,
        rank: usize,
    ) -> Result<Self> {
        let k = Self {
            deviation: deviation_base.with_signal_variance(deviation_variance)?,
            population_scale: deviation_variance,
            shared: base.with_signal_variance(shared_variance)?,
            dim,
            inducing,
            chol,
            mean_weights,
            reduction,
            rank,
            weight: 1.0,
            id: next_id(),
        };
        k.validate()?;
        Ok(k)
    }
}

impl Kernel for PopulationKernel {
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.deviation.eval(a, b) + self.weight * self.weight * self.shared_part(a, b)
    }
    /// The gradient of the deviation's lengthscales only (the shared part is fixed).
    fn eval_with_gradient(&self, a: &[f64], b: &[f64], grad: &mut [f64]) -> f64 {
        self.deviation.eval_with_gradient(a, b, grad)
            + self.weight * self.weight * self.shared_part(a, b)
    }
    fn variance(&self) -> f64 {
        self.deviation.variance() + self.weight * self.weight * self.shared.variance()
    }
    fn dim(&self) -> Option<usize> {
        Some(self.dim)
    }
    fn normalised_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        self.deviation.normalised_sq_dist(a, b)
    }
    fn correlation_at(&self, r2: f64) -> f64 {
        self.deviation.correlation_at(r2)
    }
    fn log_lengthscales(&self) -> Vec<f64> {
        self.deviation.log_lengthscales()
    }
    fn with_log_lengthscales(&self, log_l: &[f64]) -> Result<Self> {
        Ok(Self {
            deviation: self.deviation.with_log_lengthscales(log_l)?,
            ..self.clone()
        })
    }
    /// The deviation's scale `s` (the population's part is fixed).
    fn with_signal_variance(&self, variance: f64) -> Result<Self> {
        Ok(Self {
            deviation: self.deviation.with_signal_variance(variance)?,
            ..self.clone()
        })
    }
    fn with_ard_lengthscales(&self, lengthscales: &[f64]) -> Result<Self> {
        Ok(Self {
            deviation: self.deviation.with_ard_lengthscales(lengthscales)?,
            ..self.clone()
        })
    }
    fn kind(&self) -> String {
        "population".into()
    }
    fn validate(&self) -> Result<()> {
        let bad = |reason: String| UuplError::InvalidParameter {
            name: "population kernel",
            reason,
        };
        self.deviation.validate()?;
        self.shared.validate()?;
        if matches!(
            self.deviation,
            AnyKernel::Population(_) | AnyKernel::Mixed(_)
        ) || matches!(self.shared, AnyKernel::Population(_) | AnyKernel::Mixed(_))
        {
            return Err(bad("its parts must be RBF or Matern kernels".into()));
        }
        crate::error::check_positive("population deviation variance", self.population_scale)?;
        let m = self.mean_weights.len();
        if self.dim == 0 || m == 0 {
            return Err(bad(
                "needs a dimension and at least one inducing point".into()
            ));
        }
        if self.inducing.len() != m * self.dim
            || self.chol.len() != m * m
            || self.reduction.len() != self.rank * m
            || self.rank > m
        {
            return Err(bad(format!(
                "inconsistent shapes: {m} inducing points of dimension {}, {} inducing \
                 coordinates, {} Cholesky entries, {} reduction entries of rank {}",
                self.dim,
                self.inducing.len(),
                self.chol.len(),
                self.reduction.len(),
                self.rank
            )));
        }
        let all = self
            .inducing
            .iter()
            .chain(&self.chol)
            .chain(&self.mean_weights)
            .chain(&self.reduction);
        if let Some(v) = all.copied().chain([self.weight]).find(|v| !v.is_finite()) {
            return Err(bad(format!("holds a non-finite value ({v})")));
        }
        if let Some(i) = (0..m).find(|&i| self.chol[i * m + i] <= 0.0) {
            return Err(bad(format!("Cholesky pivot {i} is not positive")));
        }
        if let Some(d) = self.deviation.dim().filter(|&d| d != self.dim) {
            return Err(bad(format!(
                "the deviation kernel has dimension {d}, the prior {}",
                self.dim
            )));
        }
        Ok(())
    }
    fn prior_mean(&self, x: &[f64]) -> f64 {
        self.weight * self.point_terms(x).1
    }
    fn deviation_scale(&self) -> Option<(f64, f64)> {
        Some((self.deviation.variance(), self.population_scale))
    }
    fn population_weight(&self) -> Option<f64> {
        Some(self.weight)
    }
    fn with_population_weight(&self, weight: f64) -> Result<Self> {
        if !weight.is_finite() {
            return Err(UuplError::NonFinite {
                what: "population weight",
                index: 0,
                value: weight,
            });
        }
        Ok(Self {
            weight,
            ..self.clone()
        })
    }
}

/// A fitted population: the pooled hierarchical model of earlier participants, its
/// fit, and the prior it gives a new participant ([`PopulationKernel`]).
///
/// ```
/// use uupl_core::{AnyKernel, Level, PreferenceModel, Population, PopulationOptions, Rbf};
/// use uupl_core::UncertaintyLevels;
/// let bounds = [(0.0, 1.0), (0.0, 1.0)];
/// // every participant's model (and the new one) of one kind: an ARD RBF, fixed levels
/// let fresh = || -> Result<PreferenceModel<AnyKernel>, uupl_core::UuplError> {
///     let k: AnyKernel = Rbf::ard_from_lengthscales(&[0.4, 0.4])?.into();
///     PreferenceModel::new(k, UncertaintyLevels::new([0.2, 0.4, 0.8, 1.6])?).with_bounds(&bounds)
/// };
/// let taste = |x: &[f64]| -(x[0] - 0.7).powi(2) - (x[1] - 0.3).powi(2);
/// let mut people = Vec::new();
/// for p in 0..3u64 {
///     let mut m = fresh()?;
///     for q in 0..6u64 {
///         let (a, b) = m.next_query_with(None, 10 * p + q)?;
///         let (w, l) = if taste(&a) >= taste(&b) { (a, b) } else { (b, a) };
///         m.add(&w, &l, Level::Confident)?;
///     }
///     people.push(m);
/// }
/// let refs: Vec<&PreferenceModel<AnyKernel>> = people.iter().collect();
/// let pop = Population::from_models(&refs, &PopulationOptions::default())?;
/// let new = fresh()?.with_population(&pop)?;
/// assert!(new.prior_mean_at(&[0.7, 0.3]) > new.prior_mean_at(&[0.0, 1.0]));
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Population {
    pub(crate) pooled: PreferenceModel<MultiTask>,
    pub(crate) prior: PopulationKernel,
    pub(crate) report: PopulationReport,
    pub(crate) bounds: Option<Vec<(f64, f64)>>,
    pub(crate) likelihood: crate::likelihood::AnyLikelihood,
}

impl Population {
    /// The prior a new participant starts from.
    #[must_use]
    pub fn prior(&self) -> &PopulationKernel {
        &self.prior
    }

    /// What the fit found.
    #[must_use]
    pub fn report(&self) -> &PopulationReport {
        &self.report
    }

    /// The dimension of the points.
    #[must_use]
    pub fn dim(&self) -> usize {
        self.prior.dim
    }

    /// The box shared by the earlier participants' models, if they had one.
    #[must_use]
    pub fn bounds(&self) -> Option<&[(f64, f64)]> {
        self.bounds.as_deref()
    }

    /// The answer likelihood of the earlier participants (and of a new one).
    #[must_use]
    pub fn likelihood(&self) -> crate::likelihood::AnyLikelihood {
        self.likelihood
    }
}
