//! [`ModelParams`]: every setting of a [`PreferenceModel`] in one value, checked once,
//! and the one place where the defaults are decided.
//!
//! Build the parameters with chained setters (none can fail), [`check`](ModelParams::check)
//! them (every rule of the model is applied here, and every default is resolved), then
//! [`build`](ValidModelParams::build) the model, which cannot fail any more (linfa's
//! `ParamGuard` pattern). Rust callers and the Python constructor
//! (`uupl.PreferenceModel(...)`) go through this one path, so the two cannot drift.
//!
//! The defaults, and what decides them:
//!
//! | setting | default |
//! |---|---|
//! | kernel width | [`ModelParams::centred`]: ARD, at the lengthscale prior's centre of the `bounds` or of the `space`'s widths ([`LengthscalePrior::centre`]); [`ModelParams::new`]: the kernel's own |
//! | inputs | `bounds`, a box; or a typed `space` ([`Space`], [`ModelParams::typed`]), whose categorical features the kernel reads as choices ([`Mixed`]) |
//! | likelihood | [`Graded`](crate::Graded) for a centred kernel when nothing asks for the probit's scales (no `levels`, no tie band, no answer noise of `Fit` or a number); the paper's [`Probit`](crate::Probit) otherwise |
//! | levels | unit levels under a likelihood that fixes the scale of `f` (the graded one); [`UncertaintyLevels::design`] of the kernel otherwise |
//! | hyperparameter schedule | every answer for a centred kernel, fixed for a kernel with its own width |
//! | GMM scaling | [`GmmScaling::default`] |
//! | answer noise | [`AnswerNoise::Auto`] (fitted only with many answers over few items) |
//! | variance fit | [`VarianceFit::default`] (fitted only where the answers fix the scale of `f`) |
//! | acquisition scale, Newton, initial random pairs | [`AcquisitionScale::default`], [`NewtonOptions::default`], [`QueryOptions::default`] |
//!
//! ```
//! use uupl_core::{AnyLikelihood, Likelihood, ModelParams, Rbf};
//! let box_ = [(0.0, 1.0), (20.0, 80.0)];
//! // the default model: graded answers, ARD lengthscales (and variance) fitted in the box
//! let params = ModelParams::default().bounds(&box_).check()?;
//! assert_eq!(params.likelihood().name(), "graded");
//! let model = params.build();
//! assert_eq!(model.dim(), Some(2));
//! // the paper's model: its probit with the designed levels, fitted in the same box
//! let paper = ModelParams::default().bounds(&box_).likelihood(AnyLikelihood::Probit).build()?;
//! assert_eq!(paper.likelihood().name(), "probit");
//! // a kernel of your own, kept as it is
//! let fixed = ModelParams::new(Rbf::from_gamma(0.5)?).build()?;
//! assert!(fixed.dim().is_none());
//! // a mistake is found by check(), before anything is built
//! assert!(ModelParams::default().check().is_err()); // a centred kernel needs bounds
//! # Ok::<(), uupl_core::UuplError>(())
//! ```

use crate::acquisition::{AcquisitionScale, QueryOptions};
use crate::error::{Result, UuplError};
use crate::gmm::GmmScaling;
use crate::hyperparameters::{
    FitSchedule, HyperparameterOptions, LengthscalePrior, NoiseFit, NoisePrior, VarianceFit,
};
use crate::kernel::{Kernel, Mixed, Rbf};
use crate::laplace::NewtonOptions;
use crate::levels::UncertaintyLevels;
use crate::likelihood::{AnyLikelihood, Likelihood};
use crate::model::PreferenceModel;
use crate::space::Space;

/// The person's own answer noise `sigma` on top of the levels, and whether it is fitted
/// ([`PreferenceModel::set_answer_noise`], [`NoiseFit`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum AnswerNoise {
    /// 0, fitted with the lengthscales only when there are many answers over few items
    /// ([`NoiseFit::Auto`]). The default.
    #[default]
    Auto,
    /// Fitted with every fit of the lengthscales, from 0 ([`NoiseFit::On`]).
    Fit,
    /// This value (`sigma >= 0`, units of `f`), never fitted; `Fixed(0.0)` is the paper's
    /// model.
    Fixed(f64),
}

impl AnswerNoise {
    /// The starting value and when it is fitted.
    fn resolve(self) -> (f64, NoiseFit) {
        match self {
            AnswerNoise::Auto => (0.0, NoiseFit::default()),
            AnswerNoise::Fit => (0.0, NoiseFit::On(NoisePrior::default())),
            AnswerNoise::Fixed(sigma) => (sigma, NoiseFit::Off),
        }
    }

    /// Whether this asks for the probit's level scales (a noise to fit, or a number).
    fn asks_for_probit(self) -> bool {
        match self {
            AnswerNoise::Auto => false,
            AnswerNoise::Fit => true,
            AnswerNoise::Fixed(sigma) => sigma != 0.0,
        }
    }
}

/// Where the kernel's lengthscales come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Width {
    /// The kernel's own.
    Given,
    /// ARD at the lengthscale prior's centre of the bounds (the family and variance are
    /// the kernel's).
    Centred,
}

/// Every setting of a [`PreferenceModel`], unchecked: set what you need, then
/// [`check`](Self::check) (see the [module](self) for the defaults).
#[derive(Debug, Clone, PartialEq)]
#[must_use]
pub struct ModelParams<K: Kernel = Rbf> {
    kernel: K,
    width: Width,
    bounds: Option<Vec<(f64, f64)>>,
    space: Option<Space>,
    levels: Option<UncertaintyLevels>,
    likelihood: Option<AnyLikelihood>,
    tie_band: Option<f64>,
    graded: Option<crate::Graded>,
    gmm: Option<GmmScaling>,
    schedule: Option<FitSchedule>,
    initial_random: Option<usize>,
    acquisition: AcquisitionScale,
    newton: NewtonOptions,
    answer_noise: AnswerNoise,
    variance: VarianceFit,
}

impl Default for ModelParams<Rbf> {
    /// The default model's parameters: an RBF kernel [`centred`](ModelParams::centred)
    /// (it needs [`bounds`](ModelParams::bounds)).
    fn default() -> Self {
        Self::centred(Rbf::from_lengthscale(1.0).expect("a unit lengthscale is valid"))
    }
}

impl<K: Kernel> ModelParams<K> {
    /// Parameters around `kernel` as it is: its lengthscales are kept (and fixed unless
    /// [`hyperparameters`](Self::hyperparameters) schedules fits).
    pub fn new(kernel: K) -> Self {
        Self::with_width(kernel, Width::Given)
    }

    /// Parameters around `kernel`'s family and variance, its lengthscales started as ARD
    /// at the lengthscale prior's centre of the [`bounds`](Self::bounds) (needed) and
    /// fitted after every answer unless [`hyperparameters`](Self::hyperparameters) says
    /// otherwise: the default model's kernel.
    pub fn centred(kernel: K) -> Self {
        Self::with_width(kernel, Width::Centred)
    }

    fn with_width(kernel: K, width: Width) -> Self {
        Self {
            kernel,
            width,
            bounds: None,
            space: None,
            levels: None,
            likelihood: None,
            tie_band: None,
            graded: None,
            gmm: Some(GmmScaling::default()),
            schedule: None,
            initial_random: None,
            acquisition: AcquisitionScale::default(),
            newton: NewtonOptions::default(),
            answer_noise: AnswerNoise::default(),
            variance: VarianceFit::default(),
        }
    }

    /// The box of the inputs, one `(lo, hi)` per dimension in the user's units
    /// ([`PreferenceModel::with_bounds`]).
    pub fn bounds(mut self, bounds: &[(f64, f64)]) -> Self {
        self.bounds = Some(bounds.to_vec());
        self
    }

    /// The typed feature space ([`Space`]), in place of [`bounds`](Self::bounds): the
    /// model's dimension is its number of features, the lengthscale prior's unit cube is
    /// its [`widths`](Space::widths) (a centred kernel starts there), the kernel reads its
    /// categorical features as such ([`Kernel::with_categorical`]: an [`AnyKernel`](crate::AnyKernel) or a
    /// [`Mixed`] kernel; [`typed`](ModelParams::typed) builds one), and
    /// queries, [`best`](PreferenceModel::best) and every check use its points
    /// ([`PreferenceModel::with_space`]). Everything else is decided as with bounds.
    pub fn space(mut self, space: Space) -> Self {
        self.space = Some(space);
        self
    }

    /// The uncertainty factors of the four levels (giving them makes the default
    /// likelihood the probit's).
    pub fn levels(mut self, levels: UncertaintyLevels) -> Self {
        self.levels = Some(levels);
        self
    }

    /// The answer likelihood ([`AnyLikelihood`]).
    pub fn likelihood(mut self, likelihood: AnyLikelihood) -> Self {
        self.likelihood = Some(likelihood);
        self
    }

    /// The "no preference" band of an ordered-probit likelihood
    /// ([`AnyLikelihood::with_tie_band`]); with no likelihood set, the probit's.
    pub fn tie_band(mut self, band: f64) -> Self {
        self.tie_band = Some(band);
        self
    }

    /// The cuts and answer noise of a graded likelihood
    /// ([`AnyLikelihood::with_graded`], e.g. a person's from
    /// [`crate::calibrate_graded`]); with no likelihood set, the graded one.
    pub fn graded(mut self, graded: crate::Graded) -> Self {
        self.graded = Some(graded);
        self
    }

    /// The GMM scaling of the variance; `None` switches it off.
    pub fn gmm(mut self, gmm: Option<GmmScaling>) -> Self {
        self.gmm = gmm;
        self
    }

    /// When the lengthscales are refitted.
    pub fn hyperparameters(mut self, schedule: FitSchedule) -> Self {
        self.schedule = Some(schedule);
        self
    }

    /// How many uniform random pairs `next_query` asks before it asks actively
    /// ([`QueryOptions::initial_random`]).
    pub fn initial_random(mut self, pairs: usize) -> Self {
        self.initial_random = Some(pairs);
        self
    }

    /// Which `u` enters the acquisition.
    pub fn acquisition(mut self, scale: AcquisitionScale) -> Self {
        self.acquisition = scale;
        self
    }

    /// Newton's tolerance, iteration cap and solver space.
    pub fn newton(mut self, newton: NewtonOptions) -> Self {
        self.newton = newton;
        self
    }

    /// The person's own answer noise and whether it is fitted.
    pub fn answer_noise(mut self, noise: AnswerNoise) -> Self {
        self.answer_noise = noise;
        self
    }

    /// Whether the kernel's variance is fitted with the lengthscales.
    pub fn variance(mut self, variance: VarianceFit) -> Self {
        self.variance = variance;
        self
    }

    /// Resolves every default and applies every rule of the model: an error names the
    /// first setting that is wrong, and nothing is built.
    pub fn check(self) -> Result<ValidModelParams<K>> {
        if self.space.is_some() && self.bounds.is_some() {
            return Err(UuplError::InvalidParameter {
                name: "space",
                reason: "give bounds or a space, not both: a space holds its features' bounds"
                    .into(),
            });
        }
        let kernel = match (self.width, &self.space) {
            (Width::Given, None) => self.kernel,
            (Width::Given, Some(space)) => self.kernel.with_categorical(&space.categorical())?,
            (Width::Centred, Some(space)) => self
                .kernel
                .with_ard_lengthscales(&LengthscalePrior::default().centre(&space.prior_box())?)?
                .with_categorical(&space.categorical())?,
            (Width::Centred, None) => {
                let Some(bounds) = &self.bounds else {
                    return Err(UuplError::InvalidParameter {
                        name: "bounds",
                        reason: "a kernel without a width needs bounds, the box of the inputs \
                                 ([[lo, hi], ...] in your units) to start its lengthscales \
                                 at the prior's centre, or give the kernel a lengthscale"
                            .into(),
                    });
                };
                self.kernel
                    .with_ard_lengthscales(&LengthscalePrior::default().centre(bounds)?)?
            }
        };
        let probit_asked =
            self.levels.is_some() || self.tie_band.is_some() || self.answer_noise.asks_for_probit();
        let likelihood = match (self.likelihood, self.graded) {
            (Some(l), Some(g)) => l.with_graded(g)?,
            (None, Some(g)) => AnyLikelihood::Graded(g),
            (Some(l), None) => l,
            (None, None) if self.width == Width::Centred && !probit_asked => {
                AnyLikelihood::Graded(crate::Graded::default())
            }
            (None, None) => AnyLikelihood::Probit,
        };
        let likelihood = match self.tie_band {
            Some(band) => likelihood.with_tie_band(band)?,
            None => likelihood,
        };
        let levels = match self.levels {
            Some(l) => l,
            // a likelihood that fixes the scale of f (graded) reads its cuts in the units
            // of f: unit levels
            None if likelihood.fixes_scale() => UncertaintyLevels::constant(1.0)?,
            None => UncertaintyLevels::design(&kernel)?,
        };
        let schedule = self.schedule.unwrap_or(match self.width {
            Width::Given => FitSchedule::Fixed,
            Width::Centred => FitSchedule::EveryAnswer,
        });
        let (noise, noise_fit) = self.answer_noise.resolve();
        let mut model = PreferenceModel::new(kernel, levels)
            .with_likelihood(likelihood)?
            .with_gmm(self.gmm)?
            .with_acquisition(self.acquisition)?
            .with_newton(self.newton)?
            .with_hyperparameter_options(HyperparameterOptions {
                schedule,
                answer_noise: noise_fit,
                variance: self.variance,
                ..HyperparameterOptions::default()
            })?;
        if noise != 0.0 {
            model.set_answer_noise(noise)?;
        }
        if let Some(b) = &self.bounds {
            model = model.with_bounds(b)?;
        }
        if let Some(space) = self.space {
            model = model.with_space(space)?;
        }
        if let Some(k) = self.initial_random {
            model = model.with_query_options(QueryOptions {
                initial_random: k,
                ..QueryOptions::default()
            })?;
        }
        model.validate()?;
        Ok(ValidModelParams { model })
    }

    /// [`check`](Self::check), then [`build`](ValidModelParams::build).
    pub fn build(self) -> Result<PreferenceModel<K>> {
        Ok(self.check()?.build())
    }
}

/// Checked [`ModelParams`], every default resolved: read what was decided, then
/// [`build`](Self::build), which cannot fail.
#[derive(Debug, Clone)]
pub struct ValidModelParams<K: Kernel = Rbf> {
    /// The model the parameters describe, built (without answers) while checking them.
    model: PreferenceModel<K>,
}

impl<K: Kernel> ValidModelParams<K> {
    /// The kernel, with the lengthscales it starts from.
    #[must_use]
    pub fn kernel(&self) -> &K {
        self.model.kernel()
    }

    /// The likelihood decided on.
    #[must_use]
    pub fn likelihood(&self) -> AnyLikelihood {
        self.model.likelihood()
    }

    /// The levels decided on.
    #[must_use]
    pub fn levels(&self) -> &UncertaintyLevels {
        self.model.levels()
    }

    /// The hyperparameter options decided on.
    #[must_use]
    pub fn hyperparameter_options(&self) -> HyperparameterOptions {
        self.model.hyperparameter_options()
    }

    /// The model, with no answers yet.
    #[must_use]
    pub fn build(self) -> PreferenceModel<K> {
        self.model
    }
}

impl ModelParams<Mixed<Rbf>> {
    /// The default model's parameters in the typed feature space `space`:
    /// [`ModelParams::default`] with a [`Mixed`] RBF kernel (which reads the space's
    /// categorical features) and [`space`](ModelParams::space) in place of the bounds.
    ///
    /// ```
    /// use uupl_core::{Feature, Kernel, ModelParams, Space};
    /// let space = Space::new(vec![
    ///     Feature::continuous("speed", 0.2, 1.5),
    ///     Feature::binary("lights"),
    ///     Feature::categorical("voice", &["calm", "cheerful", "neutral"]),
    /// ])?;
    /// let params = ModelParams::typed(space).check()?;
    /// assert_eq!(params.kernel().categorical(), &[false, false, true]);
    /// assert_eq!(params.kernel().log_lengthscales().len(), 3); // one per feature
    /// assert_eq!(params.build().dim(), Some(3));
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn typed(space: Space) -> Self {
        let base = Rbf::from_lengthscale(1.0).expect("a unit lengthscale is valid");
        Self::centred(Mixed::new(base, &[]).expect("an RBF kernel is a stationary base"))
            .space(space)
    }
}

impl PreferenceModel<Mixed<Rbf>> {
    /// The default model in the typed feature space `space`: [`ModelParams::typed`],
    /// the same model as Python's `uupl.PreferenceModel(space=...)` (the default model
    /// of [`default_for`](PreferenceModel::default_for) with the space in place of the
    /// bounds, and the categorical features read by the [`Mixed`] kernel).
    pub fn default_in(space: Space) -> crate::Result<Self> {
        ModelParams::typed(space).build()
    }
}

impl PreferenceModel<Rbf> {
    /// The default model for inputs in the box `bounds` (user's units):
    /// [`ModelParams::default`] with these bounds, the same model as Python's
    /// `uupl.PreferenceModel(bounds=...)`. An ARD RBF kernel started at the lengthscale
    /// prior's centre, the graded answer model ([`Graded`](crate::Graded): each level
    /// read as the size of the gap) with unit levels, the GMM scaling, and the
    /// lengthscales and variance fitted after every answer. Not the paper's likelihood:
    /// that is [`paper_for`](Self::paper_for); `docs/model.md` says why the default reads
    /// levels as gap sizes.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// m.add(&[0.5, 50.0], &[0.9, 70.0], Level::Uncertain).unwrap();
    /// let fit = m.hyperparameter_report().unwrap();
    /// assert_eq!(fit.lengthscales.len(), 2);
    /// let (a, b) = m.next_query_with(None, 0).unwrap();
    /// assert!((0.0..=1.0).contains(&a[0]) && (20.0..=80.0).contains(&b[1]));
    /// ```
    pub fn default_for(bounds: &[(f64, f64)]) -> crate::Result<Self> {
        ModelParams::default().bounds(bounds).build()
    }

    /// The paper's model in the box `bounds`: [`default_for`](Self::default_for) with the
    /// paper's probit likelihood and its designed levels (rising branch) instead of the
    /// graded answer model; the lengthscales are fitted after every answer (the variance is
    /// not identifiable under designed levels and stays 1). As Python's
    /// `uupl.PreferenceModel(bounds=..., likelihood="probit")`.
    pub fn paper_for(bounds: &[(f64, f64)]) -> crate::Result<Self> {
        ModelParams::default()
            .bounds(bounds)
            .likelihood(AnyLikelihood::Probit)
            .build()
    }
}
