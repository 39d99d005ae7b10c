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
//! **The answer noise** `sigma` ([`PreferenceModel::set_answer_noise`](crate::PreferenceModel::set_answer_noise): every level read
//! as `sqrt(u_l^2 + sigma^2)`) is one more coordinate of the same fit when
//! [`HyperparameterOptions::answer_noise`] says so ([`NoiseFit`]; by default only with many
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
//! unit cube is the model's bounds ([`PreferenceModel::with_bounds`](crate::PreferenceModel::with_bounds)) or, without bounds,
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

use crate::error::{Result, UuplError};

/// What the options need to know of a model's answers: plain facts, so that the options
/// never see the model ([`crate::PreferenceModel::answer_facts`] gives them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AnswerFacts {
    /// Whether the likelihood fixes the scale of `f` ([`crate::Likelihood::fixes_scale`]:
    /// the graded one).
    pub fixes_scale: bool,
    /// Distinct points the answers compare.
    pub points: usize,
    /// Distinct pairs the answers are about.
    pub pairs: usize,
}

/// Unit-cube lengthscales are kept in `[exp(LOG_RANGE.0), exp(LOG_RANGE.1)]` (0.001 to
/// 1000 box widths).
pub const LOG_RANGE: (f64, f64) = (-6.907_755_278_982_137, 6.907_755_278_982_137);

/// Scheduled fits try the restarts on the first fit and whenever the number of answers
/// reaches a multiple of this; in between they start from the previous optimum only.
pub const EXPLORE_EVERY: usize = 10;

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
/// ([`HyperparameterOptions::answer_noise`]): `sigma / sd ~ |N(0, scale^2)|` with `sd` the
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
/// ([`HyperparameterOptions::answer_noise`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum NoiseFit {
    /// Never: it stays as set ([`PreferenceModel::set_answer_noise`](crate::PreferenceModel::set_answer_noise); 0 unless set).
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

    /// The prior the noise is fitted under for answers with these `facts`, or `None` if
    /// it is not fitted.
    #[must_use]
    pub fn prior_for(&self, facts: AnswerFacts) -> Option<NoisePrior> {
        // the graded likelihood carries its own answer noise (its width); a level-scale
        // noise would stretch its cuts instead
        if facts.fixes_scale {
            return None;
        }
        match *self {
            NoiseFit::Off => None,
            NoiseFit::On(p) => Some(p),
            NoiseFit::Auto(p) => {
                let (points, pairs) = (facts.points, facts.pairs);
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
    #[must_use]
    pub fn log_density(&self, log_v: f64) -> (f64, f64) {
        let z = (log_v - self.loc) / self.scale;
        (-0.5 * z * z, -z / self.scale)
    }
}

/// Whether the kernel's prior variance `v` is fitted with the lengthscales
/// ([`HyperparameterOptions::variance`]).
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
/// let mut m = PreferenceModel::default_for(&[(0.0, 1.0)])?;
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

    /// The prior the variance is fitted under for answers with these `facts`, or `None`
    /// if it is not fitted.
    #[must_use]
    pub fn prior_for(&self, facts: AnswerFacts) -> Option<VariancePrior> {
        match *self {
            VarianceFit::Off => None,
            VarianceFit::Auto(p) => facts.fixes_scale.then_some(p),
        }
    }
}

/// When the model refits its lengthscales.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum FitSchedule {
    /// Never on its own; [`PreferenceModel::fit_hyperparameters`](crate::PreferenceModel::fit_hyperparameters) still works.
    Fixed,
    /// After every [`add`](crate::PreferenceModel::add) or [`add_many`](crate::PreferenceModel::add_many).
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
    /// [`PreferenceModel::log_evidence`](crate::PreferenceModel::log_evidence) reports): biased towards long lengthscales
    /// when answers are sharp (small `u_l`).
    Laplace,
}

/// Settings of hyperparameter learning.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct HyperparameterOptions {
    /// When to refit.
    pub schedule: FitSchedule,
    /// The prior on unit-cube lengthscales (`None`: maximum likelihood, not advised with
    /// few answers).
    pub prior: Option<LengthscalePrior>,
    /// Starts besides the warm start from the current lengthscales: first the best two
    /// local minima of the cost along nine quantiles of the prior's shared
    /// log-lengthscale (-2 to 2 standard deviations, scanned once per exploring fit:
    /// the evidence can have a flat and a wiggly basin), then draws from the prior
    /// (seeded by the number of answers). An explicit
    /// [`fit_hyperparameters`](crate::PreferenceModel::fit_hyperparameters) tries them all; a
    /// scheduled fit tries them on the first fit and every [`EXPLORE_EVERY`] answers.
    pub restarts: usize,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// The evidence approximation (default EP).
    #[cfg_attr(feature = "serde", serde(default))]
    pub approximation: EvidenceApproximation,
    /// Whether the answer noise `sigma` ([`PreferenceModel::answer_noise`](crate::PreferenceModel::answer_noise)) is fitted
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

impl Default for HyperparameterOptions {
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

impl HyperparameterOptions {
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

    /// The prior the answer noise is fitted under for answers with these `facts` (`None`:
    /// not fitted): [`NoiseFit::prior_for`], and never with the Laplace evidence (which has
    /// no noise gradient; [`validate`](Self::validate) refuses [`NoiseFit::On`] with it).
    #[must_use]
    pub fn noise_prior_for(&self, facts: AnswerFacts) -> Option<NoisePrior> {
        if self.approximation != EvidenceApproximation::Ep {
            return None;
        }
        self.answer_noise.prior_for(facts)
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

/// What a hyperparameter fit found.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct HyperparameterReport {
    /// The fitted lengthscales in the model's units (one, or one per dimension).
    pub lengthscales: Vec<f64>,
    /// The same in unit-cube units (divided by the box widths).
    pub unit_lengthscales: Vec<f64>,
    /// The answer noise `sigma` after the fit (fitted when
    /// [`HyperparameterOptions::noise_prior_for`] gives a prior, else the model's own).
    #[cfg_attr(feature = "serde", serde(default))]
    pub answer_noise: f64,
    /// The kernel's prior variance after the fit (fitted when
    /// [`HyperparameterOptions::variance`] fits it for the model's likelihood, else the
    /// kernel's own).
    #[cfg_attr(feature = "serde", serde(default = "unit_variance"))]
    pub variance: f64,
    /// `ln Z` at the fitted lengthscales, in the fit's approximation
    /// ([`HyperparameterOptions::approximation`]).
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

/// Offsets of the acquisition's lengthscale hypotheses
/// ([`PreferenceModel::acquisition_hypotheses`](crate::PreferenceModel::acquisition_hypotheses)) from the fit, in standard deviations of
/// the prior's shared log-lengthscale. Each costs the acquisition one model's scoring per
/// query; five offsets were not distinguishably better
/// (`docs/decisions/2026-12-17-query-hypotheses.md`).
pub const HEDGE_STEPS: [f64; 3] = [-1.0, 0.0, 1.0];

/// Where the hedge ([`HEDGE_STEPS`]) of [`QueryGoal::Learn`](crate::QueryGoal::Learn)'s acquisition is centred,
/// in standard deviations of the prior's shared log-lengthscale from the fit: one below
/// it, so that the hypotheses are the fit and two shorter ones (`exp(-2 s)`, `exp(-s)`,
/// `1` times the fitted lengthscales, weighted 0.27, 0.45, 0.27). The other goals keep
/// the hedge centred on the fit
/// ([`PreferenceModel::acquisition_hypotheses_for`](crate::PreferenceModel::acquisition_hypotheses_for) says why).
///
/// Why below: on answers to actively chosen pairs the fit is biased towards long
/// lengthscales (the pairs were chosen where a smooth function is unsure, and their
/// answers rarely contradict it), so the lengthscales that predict best lie below it more
/// often than above. A hedge that leans short asks the pairs that would show shorter
/// structure, and the fit then sees it. Chosen among 0, -0.5 and -1 on
/// `benchmarks/functions.py`'s seeds 0-19 and checked on 20-39
/// (`docs/decisions/2026-12-24-hedge-leans-short.md`).
pub const HEDGE_CENTRE: f64 = -1.0;

/// Lengthscale hypotheses ([`PreferenceModel::lengthscale_hypotheses`](crate::PreferenceModel::lengthscale_hypotheses)) whose posterior
/// weight is below this share of the total are dropped, and the rest renormalised (when
/// the acquisition used these weights, each hypothesis cost a full acquisition per
/// query).
pub const PROFILE_MIN_WEIGHT: f64 = 0.01;
