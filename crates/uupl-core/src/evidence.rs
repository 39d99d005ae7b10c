//! Hyperparameter learning: the kernel's lengthscales by maximising the Laplace evidence
//! plus a log-normal prior, with L-BFGS (argmin) on log-lengthscales and analytic
//! gradients.
//!
//! **What is fitted.** The lengthscales, one per dimension for an ARD kernel or one
//! shared. The signal variance is not fitted where it is not identifiable: under
//! designed or calibrated levels the scales `u_l` are multiples of the prior standard
//! deviation, and scaling `f` and every `u_l` together leaves the likelihood unchanged,
//! so the variance only fixes the units in which the posterior mean is reported (1 by
//! default). Under the graded likelihood ([`Graded`](crate::Graded)) the cuts fix the
//! scale of `f`, and the variance is fitted with the lengthscales ([`VarianceFit`], a
//! log-normal prior [`VariancePrior`] of median 1); left at 1 there, a utility with
//! smaller gaps than a unit-variance prior expects is explained by longer lengthscales.
//! Its gradient is `d ln Z / d ln v = sum_ij S_ij C_ij`, the evidence's sensitivity `S`
//! contracted with the covariance itself (every kernel value scales with `v`). The
//! levels themselves do not depend on the lengthscales
//! ([`LevelDesign`](crate::LevelDesign) places its reference pair in
//! lengthscale-normalised distance), and the GMM width is in lengthscales too, so both
//! keep their meaning while the lengthscales move.
//!
//! **The answer noise** `sigma` ([`PreferenceModel::set_answer_noise`]: every level read
//! as `sqrt(u_l^2 + sigma^2)`) is one more coordinate of the same fit when
//! [`EvidenceOptions::answer_noise`] says so ([`NoiseFit`]; by default only with many
//! answers over few items), under a half-normal prior ([`NoisePrior`]). Its EP gradient
//! at the fixed point is `sum_i (d ln Zhat_i / d u_i) sigma / u_i` over the answers'
//! tilted normalisers at their cavities.
//!
//! **The prior** ([`LengthscalePrior`]) is log-normal in unit-cube coordinates, centred
//! where the level design is meaningful: the median lengthscale is `sqrt(d / 12)` box
//! widths, at which two uniform random points of the box are on average `r^2 = 2`
//! lengthscales apart, the distance of the design's reference pair. A shared
//! log-lengthscale has standard deviation 1; an ARD kernel's dimensions deviate from it
//! with standard deviation 0.5, so they separate only as far as the answers say. The
//! unit cube is the model's bounds ([`PreferenceModel::with_bounds`]) or, without bounds,
//! the bounding box of the compared points. The dimension-scaled prior of Hvarfner et al.
//! (2024), BoTorch's default for regression, is [`LengthscalePrior::hvarfner`]: its
//! median is 4.1 sqrt(d) box widths, where the designed levels describe no pair of the
//! box, and with a few dozen noisy comparisons the fit then ran to the flat-function
//! limit (`docs/hyperparameters.md` has the numbers).
//!
//! **The objective** is `ln Z(theta) + ln p(theta)` over `theta = ln l` (a MAP estimate in
//! log-lengthscale space). `ln Z` is by default the expectation-propagation evidence
//! ([`EvidenceApproximation::Ep`]): the Laplace evidence charges sharp answers (small
//! `u_l`, as the designed levels give uncertain answers) about `ln(C_kk / u^2) / 2` nats
//! each, more the shorter the lengthscales, which drives its maximum to the flat
//! function where every answer is a coin flip; EP is exact for a lone answer. Its
//! gradient is exact at the EP fixed point and costs one `O(P^3)` factorisation; the
//! posterior the model predicts with stays the paper's Laplace approximation. With
//! [`EvidenceApproximation::Laplace`] the objective is the Laplace evidence, with
//! `d ln Z / d theta` from one `O(P^3)` sensitivity matrix per evaluation, the implicit
//! dependence of the mode included. Log-lengthscales are kept within [`LOG_RANGE`] of the
//! unit cube by a quadratic penalty.

use std::cell::RefCell;

use argmin::core::{CostFunction, Executor, Gradient, State, TerminationReason};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::acquisition::QueryGoal;
use crate::error::{Result, UuplError};
use crate::kernel::Kernel;
use crate::likelihood::Likelihood;
use crate::model::PreferenceModel;

/// Unit-cube lengthscales are kept in `[exp(LOG_RANGE.0), exp(LOG_RANGE.1)]` (0.001 to
/// 1000 box widths).
pub const LOG_RANGE: (f64, f64) = (-6.907_755_278_982_137, 6.907_755_278_982_137);

/// L-BFGS stops when the gradient norm of the objective (nats per unit of `ln l`) is
/// below this: a step of 0.01 in `ln l` then changes the objective by about 1e-5 nats.
const GRADIENT_TOLERANCE: f64 = 1e-3;
/// ... or when an iteration changes the objective by less than this (nats), far below
/// any difference the data can tell between lengthscales. Against 1e-7 it saves 4 of 31
/// evaluations on the N = 200 6-D bench and moves its fitted lengthscales by at most
/// 3e-4 (relative).
const COST_TOLERANCE: f64 = 1e-4;

/// Scheduled fits try the restarts on the first fit and whenever the number of answers
/// reaches a multiple of this; in between they start from the previous optimum only.
pub const EXPLORE_EVERY: usize = 10;

/// Weight of the quadratic penalty outside [`LOG_RANGE`] (per squared log unit).
const PENALTY: f64 = 1e3;

/// The log-normal prior on unit-cube lengthscales: a shared log-lengthscale
/// `t ~ N(loc + loc_per_ln_dim * ln d, scale^2)` and, for an ARD kernel, each
/// dimension's `ln l_i = t + delta_i` with `delta_i ~ N(0, ard_scale^2)` (`ard_scale =
/// None`: independent `ln l_i ~ N(loc + loc_per_ln_dim * ln d, scale^2)`).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LengthscalePrior {
    /// Mean of `ln l` in one dimension.
    pub loc: f64,
    /// Growth of the mean with `ln d`.
    pub loc_per_ln_dim: f64,
    /// Standard deviation of the shared `ln l`.
    pub scale: f64,
    /// Standard deviation of each dimension's `ln l` around the shared one (ARD
    /// kernels); `None` makes the dimensions independent.
    #[cfg_attr(feature = "serde", serde(default))]
    pub ard_scale: Option<f64>,
}

impl Default for LengthscalePrior {
    /// The design-centred prior: `loc = -ln(12) / 2`, `loc_per_ln_dim = 1/2`, so the
    /// median unit-cube lengthscale is `sqrt(d / 12)`, where two uniform random points of
    /// the box are on average `r^2 = 2` lengthscales apart: the distance of the level
    /// design's reference pair ([`crate::LevelDesign`]), so that the designed levels
    /// describe the pairs the box actually holds. `scale = 1` (a factor `e` per standard
    /// deviation) and `ard_scale = 0.5` (dimensions differ by a factor 1.65 per standard
    /// deviation unless the answers say more). See `docs/hyperparameters.md` for why not
    /// [`hvarfner`](Self::hvarfner) and what was measured.
    fn default() -> Self {
        Self {
            loc: -0.5 * 12f64.ln(),
            loc_per_ln_dim: 0.5,
            scale: 1.0,
            ard_scale: Some(0.5),
        }
    }
}

impl LengthscalePrior {
    /// Hvarfner, Hellsten and Nardi (2024), BoTorch's default for GP regression:
    /// independent `ln l_i ~ N(sqrt(2) + ln(d) / 2, 3)`. Its median lengthscale is
    /// `4.1 sqrt(d)` box widths; with a few dozen noisy comparisons the evidence then
    /// runs to the flat-function limit (measured in `docs/hyperparameters.md`).
    #[must_use]
    pub fn hvarfner() -> Self {
        Self {
            loc: std::f64::consts::SQRT_2,
            loc_per_ln_dim: 0.5,
            scale: 3f64.sqrt(),
            ard_scale: None,
        }
    }

    /// The prior mean of `ln l` (unit cube) in dimension `d`.
    #[must_use]
    pub fn mean(&self, d: usize) -> f64 {
        self.loc + self.loc_per_ln_dim * (d.max(1) as f64).ln()
    }

    /// The lengthscales at the prior's centre (`exp` of [`mean`](Self::mean) box widths),
    /// one per dimension of `bounds`, in the units of `bounds`: the starting point of an
    /// ARD kernel that is to be fitted. An error names bad bounds (empty, non-finite, or
    /// `lo >= hi`).
    ///
    /// ```
    /// use uupl_core::LengthscalePrior;
    /// let l = LengthscalePrior::default().centre(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// assert!((l[1] / l[0] - 60.0).abs() < 1e-9);
    /// assert!(LengthscalePrior::default().centre(&[(1.0, 0.0)]).is_err());
    /// ```
    pub fn centre(&self, bounds: &[(f64, f64)]) -> Result<Vec<f64>> {
        crate::points::check_bounds(bounds)?;
        let unit = self.mean(bounds.len()).exp();
        Ok(bounds.iter().map(|(lo, hi)| unit * (hi - lo)).collect())
    }

    /// `ln p(theta)` up to its normalising constant, and its gradient, for unit-cube
    /// log-lengthscales `theta` (one shared entry, or one per dimension) in dimension `d`.
    #[must_use]
    pub fn log_density(&self, theta: &[f64], d: usize) -> (f64, Vec<f64>) {
        let mu = self.mean(d);
        let s2 = self.scale * self.scale;
        let delta: Vec<f64> = theta.iter().map(|t| t - mu).collect();
        match self.ard_scale {
            Some(a) if theta.len() > 1 => {
                // covariance s2 11^T + a^2 I; inverse (I - kappa 11^T) / a^2
                let a2 = a * a;
                let kappa = s2 / (a2 + theta.len() as f64 * s2);
                let sum: f64 = delta.iter().sum();
                let sq: f64 = delta.iter().map(|x| x * x).sum();
                let value = -0.5 * (sq - kappa * sum * sum) / a2;
                (
                    value,
                    delta.iter().map(|x| -(x - kappa * sum) / a2).collect(),
                )
            }
            _ => {
                let value = delta.iter().map(|x| -0.5 * x * x / s2).sum();
                (value, delta.iter().map(|x| -x / s2).collect())
            }
        }
    }

    fn validate(&self) -> Result<()> {
        let finite = self.loc.is_finite() && self.loc_per_ln_dim.is_finite();
        let ard_ok = self.ard_scale.is_none_or(|a| a > 0.0 && a.is_finite());
        if !(finite && ard_ok && self.scale > 0.0 && self.scale.is_finite()) {
            return Err(UuplError::InvalidParameter {
                name: "lengthscale prior",
                reason: format!(
                    "need finite loc and loc_per_ln_dim, scale > 0 and ard_scale > 0, got {self:?}"
                ),
            });
        }
        Ok(())
    }
}

/// The half-normal prior on the answer noise `sigma` when it is fitted
/// ([`EvidenceOptions::answer_noise`]): `sigma / sd ~ |N(0, scale^2)|` with `sd` the
/// kernel's prior standard deviation, so `ln p = -(sigma / sd)^2 / (2 scale^2)`. A
/// half-normal keeps the paper's noiseless reading of the levels (`sigma = 0`) unless
/// the answers contradict each other more than the levels allow; see
/// `docs/hyperparameters.md` for the scale and what it was measured on.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct NoisePrior {
    /// The half-normal's scale, in prior standard deviations of `f`.
    pub scale: f64,
}

impl Default for NoisePrior {
    /// `scale = 0.1`: an answer noise of `0.3` prior standard deviations (above the
    /// designed "uncertain" scale, `u_3 = 0.077`, and near the "confident" one, `u_2 =
    /// 0.22`) costs 4.5 nats of prior, which a few dozen answers that only a noisy person
    /// gives can pay and a consistent session cannot.
    fn default() -> Self {
        Self { scale: 0.1 }
    }
}

impl NoisePrior {
    fn validate(&self) -> Result<()> {
        if !(self.scale > 0.0 && self.scale.is_finite()) {
            return Err(UuplError::InvalidParameter {
                name: "answer noise prior",
                reason: format!("need a finite scale > 0, got {}", self.scale),
            });
        }
        Ok(())
    }
}

/// Whether the answer noise is fitted with the lengthscales
/// ([`EvidenceOptions::answer_noise`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum NoiseFit {
    /// Never: it stays as set ([`PreferenceModel::set_answer_noise`]; 0 unless set).
    Off,
    /// With every fit of the lengthscales, under this prior.
    On(NoisePrior),
    /// Where the answers can tell noise from a wiggly function: when there are many
    /// answers over few items, by Newton's point-space rule (distinct pairs at least
    /// [`POINT_SPACE_RATIO`](crate::laplace::POINT_SPACE_RATIO) times the points, and at
    /// least [`POINT_SPACE_MIN_PAIRS`](crate::laplace::POINT_SPACE_MIN_PAIRS)), under
    /// this prior; otherwise as [`Off`](Self::Off). Active-learning sessions, where
    /// every answer brings new points, keep the paper's noiseless model. The default.
    Auto(NoisePrior),
}

impl Default for NoiseFit {
    fn default() -> Self {
        NoiseFit::Auto(NoisePrior::default())
    }
}

impl NoiseFit {
    /// [`Off`](Self::Off): what a model file written before the answer noise existed
    /// holds.
    #[must_use]
    pub fn off() -> Self {
        NoiseFit::Off
    }

    /// The prior the noise is fitted under for `model`'s answers now, or `None` if it is
    /// not fitted.
    #[must_use]
    pub fn prior_for<K: Kernel>(&self, model: &PreferenceModel<K>) -> Option<NoisePrior> {
        // the graded likelihood carries its own answer noise (its width); a level-scale
        // noise would stretch its cuts instead
        if model.likelihood().fixes_scale() {
            return None;
        }
        match *self {
            NoiseFit::Off => None,
            NoiseFit::On(p) => Some(p),
            NoiseFit::Auto(p) => {
                let (points, pairs) = (model.points().len(), model.pair_count());
                let many = pairs >= crate::laplace::POINT_SPACE_MIN_PAIRS
                    && pairs >= crate::laplace::POINT_SPACE_RATIO * points;
                many.then_some(p)
            }
        }
    }

    fn prior(&self) -> Option<NoisePrior> {
        match *self {
            NoiseFit::Off => None,
            NoiseFit::On(p) | NoiseFit::Auto(p) => Some(p),
        }
    }
}

/// A fitted answer noise is kept within `NOISE_MAX` prior standard deviations of `f`
/// (by the same kind of quadratic penalty as [`LOG_RANGE`]): beyond it no answer says
/// anything.
pub const NOISE_MAX: f64 = 10.0;

/// A fitted prior variance is kept within `[exp(VARIANCE_LOG_RANGE.0),
/// exp(VARIANCE_LOG_RANGE.1)]` (1e-4 to 1e4) by the same kind of quadratic penalty as
/// [`LOG_RANGE`].
pub const VARIANCE_LOG_RANGE: (f64, f64) = (-9.210_340_371_976_184, 9.210_340_371_976_184);

/// The log-normal prior on the kernel's prior variance `v` when it is fitted
/// ([`VarianceFit`]): `ln v ~ N(loc, scale^2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VariancePrior {
    /// Mean of `ln v`.
    pub loc: f64,
    /// Standard deviation of `ln v`.
    pub scale: f64,
}

impl Default for VariancePrior {
    /// `loc = 0`, `scale = 1`: median `v = 1`, the variance at which the graded
    /// likelihood's default cuts are derived from the level design
    /// ([`DEFAULT_GRADED_CUTS`](crate::likelihood::DEFAULT_GRADED_CUTS)), and a factor
    /// `e` per standard deviation (as the lengthscale prior's shared scale). Chosen
    /// before any run; not tuned.
    fn default() -> Self {
        Self {
            loc: 0.0,
            scale: 1.0,
        }
    }
}

impl VariancePrior {
    fn validate(&self) -> Result<()> {
        if !(self.loc.is_finite() && self.scale > 0.0 && self.scale.is_finite()) {
            return Err(UuplError::InvalidParameter {
                name: "variance prior",
                reason: format!(
                    "need a finite loc and a finite scale > 0, got loc {} and scale {}",
                    self.loc, self.scale
                ),
            });
        }
        Ok(())
    }

    /// `ln p(ln v)` up to its constant, and its derivative in `ln v`.
    fn log_density(&self, log_v: f64) -> (f64, f64) {
        let z = (log_v - self.loc) / self.scale;
        (-0.5 * z * z, -z / self.scale)
    }
}

/// Whether the kernel's prior variance `v` is fitted with the lengthscales
/// ([`EvidenceOptions::variance`]).
///
/// Under the probit-type likelihoods with designed or calibrated levels the scales `u_l`
/// are multiples of the prior standard deviation, and scaling `f` and every `u_l`
/// together changes no answer's probability: `v` is not identifiable and stays as set.
/// The graded likelihood ([`Graded`](crate::Graded)) reads each level as an interval of
/// the gap with fixed cuts, which fixes the scale of `f`; there `v` is the utility's
/// amplitude in those units, and left at 1 it is confounded with the lengthscales (a
/// utility whose gaps are smaller than a unit-variance prior expects is explained by
/// longer lengthscales instead). `docs/hyperparameters.md` has what was measured.
///
/// ```
/// use uupl_core::{Kernel, Level, PreferenceModel};
///
/// // the default model (graded answers, unit levels) fitting in the box [0, 1]
/// let mut m = PreferenceModel::fitted(&[(0.0, 1.0)])?;
/// // the person likes larger x: steps of 0.05 are "very uncertain", of 0.6 "confident"
/// for i in 0..12 {
///     let x = 0.08 * i as f64;
///     m.add(&[x + 0.05], &[x], Level::VeryUncertain)?;
///     if x >= 0.6 {
///         m.add(&[x], &[x - 0.6], Level::Confident)?;
///     }
/// }
/// let report = m.fit_hyperparameters()?;
/// assert_eq!(report.variance, m.kernel().variance());
/// assert!(report.variance != 1.0);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum VarianceFit {
    /// Never: it stays as the kernel has it.
    Off,
    /// Where the answers fix the scale of `f` (the graded likelihood), under this prior;
    /// otherwise as [`Off`](Self::Off). The default.
    Auto(VariancePrior),
}

impl Default for VarianceFit {
    fn default() -> Self {
        VarianceFit::Auto(VariancePrior::default())
    }
}

impl VarianceFit {
    /// [`Off`](Self::Off): what a model file written before the variance fit existed
    /// holds.
    #[must_use]
    pub fn off() -> Self {
        VarianceFit::Off
    }

    /// The prior the variance is fitted under for `model` now, or `None` if it is not
    /// fitted.
    #[must_use]
    pub fn prior_for<K: Kernel>(&self, model: &PreferenceModel<K>) -> Option<VariancePrior> {
        match *self {
            VarianceFit::Off => None,
            VarianceFit::Auto(p) => model.likelihood().fixes_scale().then_some(p),
        }
    }
}

/// When the model refits its lengthscales.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum FitSchedule {
    /// Never on its own; [`PreferenceModel::fit_hyperparameters`] still works.
    Fixed,
    /// After every [`add`](PreferenceModel::add) or [`add_many`](PreferenceModel::add_many).
    EveryAnswer,
    /// Whenever the number of answers reaches a multiple of `k` (`k >= 1`).
    Every(usize),
}

/// Which approximation of the evidence the lengthscales are fitted by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum EvidenceApproximation {
    /// Expectation propagation (moment matching per answer, see the module
    /// documentation): close to the exact evidence for sharp answers too. The default.
    #[default]
    Ep,
    /// The Laplace approximation at the posterior mode (what
    /// [`PreferenceModel::log_evidence`] reports): biased towards long lengthscales
    /// when answers are sharp (small `u_l`).
    Laplace,
}

/// Settings of hyperparameter learning.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EvidenceOptions {
    /// When to refit.
    pub schedule: FitSchedule,
    /// The prior on unit-cube lengthscales (`None`: maximum likelihood, not advised with
    /// few answers).
    pub prior: Option<LengthscalePrior>,
    /// Starts besides the warm start from the current lengthscales: first the prior's
    /// centre, then 1.5 prior standard deviations below it, then draws from the prior
    /// (seeded by the number of answers). An explicit
    /// [`fit_hyperparameters`](PreferenceModel::fit_hyperparameters) tries them all; a
    /// scheduled fit tries them on the first fit and every [`EXPLORE_EVERY`] answers.
    pub restarts: usize,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// The evidence approximation (default EP).
    #[cfg_attr(feature = "serde", serde(default))]
    pub approximation: EvidenceApproximation,
    /// Whether the answer noise `sigma` ([`PreferenceModel::answer_noise`]) is fitted
    /// with the lengthscales, and under which prior (EP only; default
    /// [`NoiseFit::Auto`]: only with many answers over few items).
    #[cfg_attr(feature = "serde", serde(default = "NoiseFit::off"))]
    pub answer_noise: NoiseFit,
    /// Whether the kernel's prior variance is fitted with the lengthscales (default
    /// [`VarianceFit::Auto`]: only where the answers fix the scale of `f`, the graded
    /// likelihood).
    #[cfg_attr(feature = "serde", serde(default = "VarianceFit::off"))]
    pub variance: VarianceFit,
}

impl Default for EvidenceOptions {
    /// Fit after every answer, default prior, 2 restarts, 20 iterations, EP, the answer
    /// noise [`NoiseFit::Auto`], the variance [`VarianceFit::Auto`].
    fn default() -> Self {
        Self {
            schedule: FitSchedule::EveryAnswer,
            prior: Some(LengthscalePrior::default()),
            restarts: 2,
            max_iterations: 20,
            approximation: EvidenceApproximation::Ep,
            answer_noise: NoiseFit::default(),
            variance: VarianceFit::default(),
        }
    }
}

impl EvidenceOptions {
    /// Options that never refit on their own.
    #[must_use]
    pub fn fixed() -> Self {
        Self {
            schedule: FitSchedule::Fixed,
            ..Self::default()
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<()> {
        if let FitSchedule::Every(0) = self.schedule {
            return Err(UuplError::InvalidParameter {
                name: "schedule",
                reason: "Every(k) needs k >= 1".into(),
            });
        }
        if self.max_iterations == 0 {
            return Err(UuplError::InvalidParameter {
                name: "max_iterations",
                reason: "need at least 1 L-BFGS iteration".into(),
            });
        }
        if let Some(p) = &self.prior {
            p.validate()?;
        }
        if let Some(n) = &self.answer_noise.prior() {
            n.validate()?;
        }
        if let VarianceFit::Auto(p) = &self.variance {
            p.validate()?;
        }
        if matches!(self.answer_noise, NoiseFit::On(_))
            && self.approximation != EvidenceApproximation::Ep
        {
            return Err(UuplError::InvalidParameter {
                name: "answer_noise",
                reason: "fitting the answer noise needs the EP evidence".into(),
            });
        }
        Ok(())
    }

    /// The prior the answer noise is fitted under for `model`'s answers now (`None`: not
    /// fitted): [`NoiseFit::prior_for`], and never with the Laplace evidence (which has
    /// no noise gradient; [`validate`](Self::validate) refuses [`NoiseFit::On`] with it).
    #[must_use]
    pub fn noise_prior_for<K: Kernel>(&self, model: &PreferenceModel<K>) -> Option<NoisePrior> {
        if self.approximation != EvidenceApproximation::Ep {
            return None;
        }
        self.answer_noise.prior_for(model)
    }

    /// Whether going from `before` to `after` answers triggers a refit.
    #[must_use]
    pub fn due(&self, before: usize, after: usize) -> bool {
        match self.schedule {
            FitSchedule::Fixed => false,
            FitSchedule::EveryAnswer => after > before,
            FitSchedule::Every(k) => after / k.max(1) > before / k.max(1),
        }
    }
}

impl<K: Kernel> PreferenceModel<K> {
    /// The recommended model for inputs in the box `bounds` (user's units): `kernel`, the
    /// graded answer model ([`Graded`](crate::Graded): each level read as the size of
    /// the gap) with unit levels, the GMM scaling, and its lengthscales and variance
    /// fitted after every answer with the default priors ([`EvidenceOptions::default`]).
    /// `kernel`'s lengthscales and variance are only the first starting point.
    ///
    /// Not the paper's likelihood: that is [`with_designed_levels`](Self::with_designed_levels).
    /// Why the default reads the levels as gap sizes (held-out functions with a noisy
    /// answerer, Table I with fitted hyperparameters) is in `docs/hyperparameters.md`,
    /// "The default answer model".
    pub fn with_fitting(kernel: K, bounds: &[(f64, f64)]) -> Result<Self> {
        PreferenceModel::new(kernel, crate::UncertaintyLevels::constant(1.0)?)
            .with_likelihood(crate::AnyLikelihood::Graded(crate::Graded::default()))?
            .with_bounds(bounds)?
            .with_evidence(EvidenceOptions::default())
    }

    /// The paper's model in the box `bounds`, fitting as [`with_fitting`](Self::with_fitting)
    /// does: `kernel`, the paper's probit likelihood with the designed levels (rising
    /// branch), the GMM scaling, lengthscales fitted after every answer (the variance is
    /// not identifiable under designed levels and stays the kernel's).
    pub fn with_designed_levels(kernel: K, bounds: &[(f64, f64)]) -> Result<Self> {
        let levels = crate::UncertaintyLevels::design(&kernel)?;
        PreferenceModel::new(kernel, levels)
            .with_bounds(bounds)?
            .with_evidence(EvidenceOptions::default())
    }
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
    /// let mut m = PreferenceModel::fitted(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let h = m.lengthscale_hypotheses().unwrap();
    /// assert!(h.iter().any(|&(factor, _)| factor == 1.0));
    /// assert!((h.iter().map(|&(_, w)| w).sum::<f64>() - 1.0).abs() < 1e-12);
    /// ```
    pub fn lengthscale_hypotheses(&self) -> Result<Vec<(f64, f64)>> {
        scale_profile(self, &self.evidence_options())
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
    /// exactly when they are needed. Measured in `docs/hyperparameters.md`.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel};
    /// let mut m = PreferenceModel::fitted(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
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
    /// let mut m = PreferenceModel::fitted(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let learn = m.acquisition_hypotheses_for(QueryGoal::Learn);
    /// let best = m.acquisition_hypotheses_for(QueryGoal::Best);
    /// assert!(learn.iter().all(|&(f, _)| f <= 1.0));
    /// assert!(best.iter().any(|&(f, _)| f > 1.0));
    /// ```
    #[must_use]
    pub fn acquisition_hypotheses_for(&self, goal: QueryGoal) -> Vec<(f64, f64)> {
        let options = self.evidence_options();
        let averaged = self.query_options().average_lengthscales
            && options.schedule != FitSchedule::Fixed
            && !self.is_empty()
            && self.ep_work() <= crate::SCHEDULED_EP_WORK_LIMIT;
        if !averaged {
            return vec![(1.0, 1.0)];
        }
        let step = options.prior.map_or(1.0, |p| p.scale);
        let centre = if goal == QueryGoal::Learn {
            HEDGE_CENTRE
        } else {
            0.0
        };
        let raw: Vec<f64> = HEDGE_STEPS.iter().map(|t| (-0.5 * t * t).exp()).collect();
        let total: f64 = raw.iter().sum();
        HEDGE_STEPS
            .iter()
            .zip(&raw)
            .map(|(t, w)| ((step * (t + centre)).exp(), w / total))
            .collect()
    }
}

impl PreferenceModel<crate::Rbf> {
    /// The default model for inputs in the box `bounds` (user's units): an ARD RBF
    /// kernel starting at the prior's centre ([`LengthscalePrior::centre`]), the graded
    /// answer model with unit levels, the GMM scaling, lengthscales and variance fitted
    /// after every answer ([`with_fitting`](Self::with_fitting)). The same model as
    /// Python's `uupl.PreferenceModel(bounds=...)`. The paper's likelihood with designed
    /// levels: [`fitted_with_designed_levels`](Self::fitted_with_designed_levels).
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel};
    /// let mut m = PreferenceModel::fitted(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// m.add(&[0.5, 50.0], &[0.9, 70.0], Level::Uncertain).unwrap();
    /// let fit = m.hyperparameter_report().unwrap();
    /// assert_eq!(fit.lengthscales.len(), 2);
    /// let (a, b) = m.next_query_with(None, 0).unwrap();
    /// assert!((0.0..=1.0).contains(&a[0]) && (20.0..=80.0).contains(&b[1]));
    /// ```
    pub fn fitted(bounds: &[(f64, f64)]) -> Result<Self> {
        Self::with_fitting(Self::centred_kernel(bounds)?, bounds)
    }

    /// [`fitted`](Self::fitted) with the paper's probit likelihood and designed levels
    /// instead of the graded answer model ([`with_designed_levels`](Self::with_designed_levels)):
    /// the default model before 2026-12-18, as Python's
    /// `uupl.PreferenceModel(bounds=..., likelihood="probit")`.
    pub fn fitted_with_designed_levels(bounds: &[(f64, f64)]) -> Result<Self> {
        Self::with_designed_levels(Self::centred_kernel(bounds)?, bounds)
    }

    /// The ARD RBF kernel at the lengthscale prior's centre for the box `bounds`.
    fn centred_kernel(bounds: &[(f64, f64)]) -> Result<crate::Rbf> {
        crate::Rbf::ard_from_lengthscales(&LengthscalePrior::default().centre(bounds)?)
    }
}

/// What a hyperparameter fit found.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct HyperparameterReport {
    /// The fitted lengthscales in the model's units (one, or one per dimension).
    pub lengthscales: Vec<f64>,
    /// The same in unit-cube units (divided by the box widths).
    pub unit_lengthscales: Vec<f64>,
    /// The answer noise `sigma` after the fit (fitted when
    /// [`EvidenceOptions::noise_prior_for`] gives a prior, else the model's own).
    #[cfg_attr(feature = "serde", serde(default))]
    pub answer_noise: f64,
    /// The kernel's prior variance after the fit (fitted when
    /// [`EvidenceOptions::variance`] fits it for the model's likelihood, else the
    /// kernel's own).
    #[cfg_attr(feature = "serde", serde(default = "unit_variance"))]
    pub variance: f64,
    /// `ln Z` at the fitted lengthscales, in the fit's approximation
    /// ([`EvidenceOptions::approximation`]).
    pub log_evidence: f64,
    /// `ln p(theta)` of the prior (0 without one), up to its normalising constant.
    pub log_prior: f64,
    /// L-BFGS iterations over all starts.
    pub iterations: usize,
    /// Evidence evaluations (Laplace fits) over all starts.
    pub evaluations: usize,
    /// Starts tried (the warm start and the restarts, less any restart at a point that
    /// is already a start).
    pub starts: usize,
    /// Whether the best start stopped on L-BFGS's gradient or cost tolerance (rather than
    /// its iteration cap or a failed line search).
    pub converged: bool,
}

#[cfg(feature = "serde")]
fn unit_variance() -> f64 {
    1.0
}

/// `(theta, cost, gradient)` of one evaluation.
type Evaluation = (Vec<f64>, f64, Vec<f64>);

/// The objective `-(ln Z + ln p)` on a working copy of the model, over `theta`: the
/// log-lengthscales, then (when the answer noise is fitted) `s = sigma / sd`, the noise in
/// prior standard deviations (the evidence is even in `s`, so its sign does not matter),
/// then (when the variance is fitted) `ln v`.
struct Objective<K: Kernel> {
    model: RefCell<PreferenceModel<K>>,
    base: K,
    /// `ln` of the unit-cube widths, one per lengthscale parameter.
    log_widths: Vec<f64>,
    dim: usize,
    prior: Option<LengthscalePrior>,
    /// The prior of the answer noise when it is fitted.
    noise: Option<NoisePrior>,
    /// The prior of the kernel's variance when it is fitted.
    variance: Option<VariancePrior>,
    /// The kernel's prior standard deviation (the unit of `s`).
    sd: f64,
    approximation: EvidenceApproximation,
    /// EP site parameters of the last evaluation (warm start of the next).
    sites: RefCell<Vec<(f64, f64)>>,
    evaluations: RefCell<usize>,
    /// The last evaluation.
    last: RefCell<Option<Evaluation>>,
    /// The best evaluation so far: `theta`, its cost and its `ln Z`.
    best: RefCell<Option<(Vec<f64>, f64, f64)>>,
}

impl<K: Kernel> Objective<K> {
    /// The objective on a working copy of `model`, around its current kernel.
    fn new(model: &PreferenceModel<K>, opts: &EvidenceOptions) -> Self {
        let base = model.kernel().clone();
        let (log_widths, dim) = log_widths(model);
        let sd = base.variance().sqrt();
        Objective {
            model: RefCell::new(model.clone()),
            base,
            log_widths,
            dim,
            prior: opts.prior,
            noise: opts.noise_prior_for(model),
            variance: opts.variance.prior_for(model),
            sd,
            approximation: opts.approximation,
            sites: RefCell::new(Vec::new()),
            evaluations: RefCell::new(0),
            last: RefCell::new(None),
            best: RefCell::new(None),
        }
    }

    /// The number of lengthscale parameters (the rest of `theta` is the noise).
    fn lengthscales(&self) -> usize {
        self.log_widths.len()
    }

    /// The index of `ln v` in `theta`, when the variance is fitted.
    fn variance_index(&self) -> Option<usize> {
        self.variance
            .map(|_| self.lengthscales() + usize::from(self.noise.is_some()))
    }

    /// The kernel at (clamped) `theta`.
    fn kernel_at(&self, clamped: &[f64]) -> Result<K> {
        let kernel = self
            .base
            .with_log_lengthscales(&clamped[..self.lengthscales()])?;
        match self.variance_index() {
            Some(i) => kernel.with_signal_variance(clamped[i].exp()),
            None => Ok(kernel),
        }
    }

    /// The fitted answer noise `sigma` at `theta` (the model's own when not fitted).
    fn sigma(&self, theta: &[f64]) -> Option<f64> {
        self.noise
            .map(|_| theta[self.lengthscales()].abs().min(NOISE_MAX) * self.sd)
    }

    /// `theta` with its unit-cube values moved into [`LOG_RANGE`] and its noise within
    /// [`NOISE_MAX`].
    fn clamped(&self, theta: &[f64]) -> Vec<f64> {
        let n = self.lengthscales();
        let mut out: Vec<f64> = theta[..n]
            .iter()
            .zip(self.unit(theta))
            .map(|(t, u)| t - u + u.clamp(LOG_RANGE.0, LOG_RANGE.1))
            .collect();
        if self.noise.is_some() {
            out.push(theta[n].clamp(-NOISE_MAX, NOISE_MAX));
        }
        if let Some(i) = self.variance_index() {
            out.push(theta[i].clamp(VARIANCE_LOG_RANGE.0, VARIANCE_LOG_RANGE.1));
        }
        out
    }

    /// The unit-cube log-lengthscales of `theta`.
    fn unit(&self, theta: &[f64]) -> Vec<f64> {
        theta
            .iter()
            .zip(&self.log_widths)
            .map(|(t, w)| t - w)
            .collect()
    }

    /// Cost and gradient at `theta` (cached for the last point).
    fn evaluate(&self, theta: &[f64]) -> Result<(f64, Vec<f64>)> {
        if let Some((t, c, g)) = &*self.last.borrow() {
            if t.as_slice() == theta {
                return Ok((*c, g.clone()));
            }
        }
        if theta.iter().any(|t| !t.is_finite()) {
            return Err(UuplError::InvalidParameter {
                name: "log_lengthscales",
                reason: "L-BFGS produced a non-finite step".into(),
            });
        }
        // the evidence at the point clamped into range, plus a quadratic penalty outside it
        let n = self.lengthscales();
        let unit = self.unit(&theta[..n]);
        let clamped = self.clamped(theta);
        let kernel = self.kernel_at(&clamped)?;
        *self.evaluations.borrow_mut() += 1;
        let (ln_z, grad_z, noise_grad, variance_grad) = {
            let mut m = self.model.borrow_mut();
            if let Some(sigma) = self.sigma(&clamped) {
                m.set_answer_noise_unfitted(sigma);
            }
            let warm = self.sites.borrow().clone();
            let e = match self.approximation {
                EvidenceApproximation::Laplace => {
                    m.replace_kernel(kernel)?;
                    m.evidence_and_gradient(self.approximation, None, None)?
                }
                EvidenceApproximation::Ep => {
                    let k = m.replace_kernel_unfitted(kernel)?;
                    m.evidence_and_gradient(self.approximation, Some(&warm), Some(&k))?
                }
            };
            *self.sites.borrow_mut() = e.sites;
            (e.log_evidence, e.gradient, e.noise_slope, e.variance_slope)
        };
        let mut value = ln_z;
        let mut grad = grad_z;
        if let Some(p) = &self.prior {
            let (lp, gp) = p.log_density(&self.unit(&clamped[..n]), self.dim);
            value += lp;
            for (g, d) in grad.iter_mut().zip(gp) {
                *g += d;
            }
        }
        for (j, u) in unit.iter().enumerate() {
            let excess = u - u.clamp(LOG_RANGE.0, LOG_RANGE.1);
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                grad[j] = -2.0 * PENALTY * excess;
            }
        }
        if let Some(prior) = &self.noise {
            // d ln Z / d s = sd sign(s) d ln Z / d sigma at sigma = |s| sd
            let s = clamped[n];
            let dz = noise_grad.unwrap_or(0.0) * self.sd * s.signum();
            value -= 0.5 * s * s / (prior.scale * prior.scale);
            let mut g = dz - s / (prior.scale * prior.scale);
            let excess = theta[n] - s;
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                g = -2.0 * PENALTY * excess;
            }
            grad.push(g);
        }
        if let (Some(prior), Some(i)) = (&self.variance, self.variance_index()) {
            let (lp, dp) = prior.log_density(clamped[i]);
            value += lp;
            let mut g = variance_grad + dp;
            let excess = theta[i] - clamped[i];
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                g = -2.0 * PENALTY * excess;
            }
            grad.push(g);
        }
        let cost = -value;
        let cgrad: Vec<f64> = grad.iter().map(|g| -g).collect();
        let better = self
            .best
            .borrow()
            .as_ref()
            .is_none_or(|(_, c, _)| cost < *c);
        if better && cost.is_finite() {
            *self.best.borrow_mut() = Some((theta.to_vec(), cost, ln_z));
        }
        *self.last.borrow_mut() = Some((theta.to_vec(), cost, cgrad.clone()));
        Ok((cost, cgrad))
    }
}

/// `ln` of the unit-cube widths, one per lengthscale parameter of `model`'s kernel (their
/// mean for an isotropic kernel), and the input dimension.
fn log_widths<K: Kernel>(model: &PreferenceModel<K>) -> (Vec<f64>, usize) {
    let widths = model.unit_widths();
    let dim = widths.len();
    let logs = if model.kernel().log_lengthscales().len() == 1 {
        vec![widths.iter().map(|w| w.ln()).sum::<f64>() / dim as f64]
    } else {
        widths.iter().map(|w| w.ln()).collect()
    };
    (logs, dim)
}

/// Whether two starts are the same point (to 1e-9 in every log-lengthscale).
fn same_start(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-9)
}

fn to_argmin(e: UuplError) -> argmin::core::Error {
    argmin::core::Error::msg(e.to_string())
}

/// The factor `c` of the coordinates `y = theta / c` that L-BFGS runs in: `|g0|^(-1/2)`
/// for a start whose gradient norm `|g0|` (nats per unit of the log parameters) exceeds
/// 1, else 1. L-BFGS's first step is a unit step along the gradient, which in `theta` is
/// `c^2 g0`: at most about one unit of every log parameter. Unscaled, a start at
/// gradient 75 (the variance's slope of a 200-answer graded fit) stepped 75 nats in
/// `ln variance`, and the line search spent evaluations coming back. From the second
/// step on L-BFGS scales its steps by the curvature it has seen, which a uniform factor
/// does not change.
///
/// The factor is rounded to a power of two, so that `theta -> y -> theta` is exact and
/// the start's evaluation, cached by its exact `theta`, is not repeated.
fn first_step_scale(g0: f64) -> f64 {
    if g0.is_finite() && g0 > 1.0 {
        (-0.5 * g0.log2()).round().exp2()
    } else {
        1.0
    }
}

/// The objective in the coordinates `y = theta / scale` ([`first_step_scale`]).
struct Scaled<'o, K: Kernel> {
    objective: &'o Objective<K>,
    scale: f64,
}

impl<K: Kernel> Scaled<'_, K> {
    fn evaluate(&self, y: &[f64]) -> Result<(f64, Vec<f64>)> {
        let theta: Vec<f64> = y.iter().map(|v| v * self.scale).collect();
        let (c, g) = self.objective.evaluate(&theta)?;
        Ok((c, g.iter().map(|g| g * self.scale).collect()))
    }
}

impl<K: Kernel> CostFunction for Scaled<'_, K> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, y: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        self.evaluate(y).map(|(c, _)| c).map_err(to_argmin)
    }
}

impl<K: Kernel> Gradient for Scaled<'_, K> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, y: &Vec<f64>) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        self.evaluate(y).map(|(_, g)| g).map_err(to_argmin)
    }
}

/// Fits the lengthscales of `model` (see the module documentation); on success the model
/// holds the fitted kernel and its posterior. Called by
/// [`PreferenceModel::fit_hyperparameters`].
///
/// With `explore` the restarts of `opts` are tried besides the warm start; without it only
/// the warm start (scheduled fits between [`EXPLORE_EVERY`] answers).
pub(crate) fn fit<K: Kernel>(
    model: &mut PreferenceModel<K>,
    opts: &EvidenceOptions,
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
    let variance = opts.variance.prior_for(model);
    let warm_variance = variance.map(|_| model.kernel().variance().ln());
    let restart_variance = variance.map(|p| p.loc);
    let mut theta0 = model.kernel().log_lengthscales();
    theta0.extend(warm_noise);
    theta0.extend(warm_variance);
    let (log_widths, dim) = log_widths(model);
    let mut starts = vec![theta0.clone()];
    let centre = opts.prior.unwrap_or_default().mean(dim);
    let spread = opts.prior.unwrap_or_default().scale;
    let mut rng = ChaCha8Rng::seed_from_u64(model.len() as u64);
    for r in 0..if explore { opts.restarts } else { 0 } {
        let mut start: Vec<f64> = log_widths
            .iter()
            .map(|w| {
                // the prior's centre, then 1.5 standard deviations shorter (where
                // wiggly functions are explained), then draws from the prior
                let z = match r {
                    0 => 0.0,
                    1 => -1.5,
                    _ => crate::normal::sample(&mut rng),
                };
                w + (centre + spread * z).clamp(LOG_RANGE.0 + 1.0, LOG_RANGE.1 - 1.0)
            })
            .collect();
        start.extend(restart_noise);
        start.extend(restart_variance);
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

/// The noise coordinate of a fit's warm start and of its restarts, when the noise is
/// fitted: the model's current noise in prior standard deviations for the warm start
/// (the prior's scale while it is 0: at `s = 0` the evidence is flat in `s`, and L-BFGS
/// would never leave it), the prior's scale for the restarts, so that a noise the warm
/// start has shrunk towards 0 can grow again when later answers contradict each other.
fn noise_starts<K: Kernel>(
    model: &PreferenceModel<K>,
    opts: &EvidenceOptions,
) -> (Option<f64>, Option<f64>) {
    let Some(p) = opts.noise_prior_for(model) else {
        return (None, None);
    };
    let s = model.answer_noise() / model.kernel().variance().sqrt();
    (Some(if s > 0.0 { s } else { p.scale }), Some(p.scale))
}

/// The outcome of one L-BFGS run of [`fit`].
struct StartRun {
    /// The best point the run evaluated, its cost and its `ln Z`.
    theta: Vec<f64>,
    cost: f64,
    log_evidence: f64,
    iterations: usize,
    /// Whether the run stopped on a tolerance (not its cap or a failed line search).
    converged: bool,
}

/// One L-BFGS run of `objective` from `start`. The start's own evidence is evaluated
/// first, so that a run whose line search fails still reports the start; an error only
/// when not even the start can be evaluated.
fn run_start<K: Kernel>(
    objective: &Objective<K>,
    start: &[f64],
    max_iterations: usize,
) -> Result<StartRun> {
    let (_, g0) = objective.evaluate(start)?;
    let g0 = g0.iter().map(|g| g * g).sum::<f64>().sqrt();
    let scale = first_step_scale(g0);
    let linesearch = MoreThuenteLineSearch::new();
    let solver = LBFGS::new(linesearch, 7)
        .with_tolerance_grad(GRADIENT_TOLERANCE * scale)
        .and_then(|s| s.with_tolerance_cost(COST_TOLERANCE))
        .map_err(|e| UuplError::InvalidParameter {
            name: "L-BFGS",
            reason: e.to_string(),
        })?;
    let scaled = Scaled { objective, scale };
    let y0: Vec<f64> = start.iter().map(|t| t / scale).collect();
    let run = Executor::new(scaled, solver)
        .configure(|s| s.param(y0).max_iters(max_iterations as u64))
        .run();
    let (iterations, converged) = run.map_or((0, false), |res| {
        (
            res.state().get_iter() as usize,
            matches!(
                res.state().get_termination_reason(),
                Some(TerminationReason::SolverConverged)
            ),
        )
    });
    let (theta, cost, log_evidence) =
        objective
            .best
            .borrow()
            .clone()
            .ok_or(UuplError::InvalidParameter {
                name: "hyperparameters",
                reason: "the start's evidence is not finite".into(),
            })?;
    Ok(StartRun {
        theta,
        cost,
        log_evidence,
        iterations,
        converged,
    })
}

/// Offsets of the [`scale_profile`] grid, in standard deviations of the prior's shared
/// log-lengthscale: -2 to 2 in steps of 1, which covers 95% of the prior.
const PROFILE_STEPS: [f64; 5] = [-2.0, -1.0, 0.0, 1.0, 2.0];

/// Offsets of the acquisition's lengthscale hypotheses
/// ([`PreferenceModel::acquisition_hypotheses`]) from the fit, in standard deviations of
/// the prior's shared log-lengthscale. Each costs the acquisition one model's scoring per
/// query; the five offsets -2..2 (weights 0.05 at +-2) cost 1.6 times as much and were
/// not distinguishably better (tabletop, 48 trials: r 0.940 against 0.931 for these
/// three, about the noise of 48 trials; thermal 0.985 and 0.984; four `functions.py`
/// functions, 10 seeds: 0.703 and 0.728).
pub const HEDGE_STEPS: [f64; 3] = [-1.0, 0.0, 1.0];

/// Where the hedge ([`HEDGE_STEPS`]) of [`QueryGoal::Learn`]'s acquisition is centred,
/// in standard deviations of the prior's shared log-lengthscale from the fit: one below
/// it, so that the hypotheses are the fit and two shorter ones (`exp(-2 s)`, `exp(-s)`,
/// `1` times the fitted lengthscales, weighted 0.27, 0.45, 0.27). The other goals keep
/// the hedge centred on the fit
/// ([`PreferenceModel::acquisition_hypotheses_for`] says why).
///
/// Why below: on answers to actively chosen pairs the fit is biased towards long
/// lengthscales (the pairs were chosen where a smooth function is unsure, and their
/// answers rarely contradict it; `docs/hyperparameters.md`, "Where the deficit comes
/// from"), so the lengthscales that predict best lie below it more often than above.
/// A hedge that leans short asks the pairs that would show shorter structure, and the
/// fit then sees it. Measured on `benchmarks/functions.py` (25 functions, 40 seeds, 40
/// answers; seeds 0-19 chose it, 20-39 checked it): mean r 0.7185 against 0.7140 for the
/// hedge centred on the fit, and active queries above random pairs in 2-6 D and level
/// in 1-D (3-D +0.007 against -0.004, 6-D +0.038 against +0.013). Chosen between 0,
/// -0.5 and -1 only.
pub const HEDGE_CENTRE: f64 = -1.0;

/// Lengthscale hypotheses ([`PreferenceModel::lengthscale_hypotheses`]) whose posterior
/// weight is below this share of the total are dropped, and the rest renormalised (when
/// the acquisition used these weights, each hypothesis cost a full acquisition per
/// query).
pub const PROFILE_MIN_WEIGHT: f64 = 0.01;

/// The posterior of the common scale of the lengthscales around the model's current
/// kernel: `ln Z + ln p` (the fit's objective) at the lengthscales multiplied by `exp(s
/// t)` for `t` in [`PROFILE_STEPS`], `s` the prior's shared standard deviation (1
/// without a prior), normalised to weights. Returns `(factor, weight)` pairs, factor 1
/// (the current kernel) included whatever its weight, the others only with at least
/// [`PROFILE_MIN_WEIGHT`]; the weights sum to 1.
///
pub(crate) fn scale_profile<K: Kernel>(
    model: &PreferenceModel<K>,
    opts: &EvidenceOptions,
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

#[cfg(test)]
mod tests {
    use super::first_step_scale;

    #[test]
    fn the_first_step_is_about_one_log_unit_and_the_scaling_is_exact() {
        for g0 in [1.5, 2.0, 7.3, 75.6, 109.4, 1261.5, 1e6] {
            let c = first_step_scale(g0);
            // a power of two
            assert_eq!(c.log2().fract(), 0.0, "{g0}");
            // the first step c^2 g0 lies within a factor 2 of one log unit
            let step = c * c * g0;
            assert!((0.5..=2.0).contains(&step), "{g0}: {step}");
            for t in [-6.9, -1.847, -0.347, 0.0, 0.3, 1.6, 6.9] {
                assert_eq!((t / c) * c, t, "{g0} {t}");
            }
        }
        // small, zero and non-finite gradients leave the coordinates alone
        for g0 in [0.0, 0.3, 1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(first_step_scale(g0), 1.0, "{g0}");
        }
    }
}
