//! Configuration: constructors, builders and setters, each checked before it changes
//! anything.

use super::*;

/// A likelihood that fixes the scale of `f` ([`Likelihood::fixes_scale`], the graded
/// one) carries its own answer noise (its width): a level-scale answer noise (set, or
/// always fitted) would stretch its cuts instead, so the two are refused together.
pub(super) fn check_graded_noise(
    likelihood: &AnyLikelihood,
    sigma: f64,
    options: &HyperparameterOptions,
) -> Result<()> {
    let always = matches!(options.answer_noise, NoiseFit::On(_));
    if likelihood.fixes_scale() && (sigma != 0.0 || always) {
        return Err(UuplError::InvalidParameter {
            name: "answer_noise",
            reason: format!(
                "the {} likelihood's answer noise is its width (Graded::new); a \
                 level-scale answer noise would stretch its cuts: keep it 0 and \
                 unfitted (\"auto\" or \"fixed\")",
                likelihood.name()
            ),
        });
    }
    Ok(())
}

/// A likelihood that fixes the scale of `f` (the graded one) reads level `l` as the
/// interval `[c_{l+1} u_l, c_l u_l)` of the gap: only one common scale `u` makes the four
/// intervals tile the gap, so that the eight outcomes' probabilities sum to 1. Unequal
/// scales (the paper's designed levels, or calibrated ones, which are probit scales)
/// would leave gaps no answer explains, or count some twice, so they are refused.
pub(super) fn check_graded_levels(
    likelihood: &AnyLikelihood,
    levels: &UncertaintyLevels,
) -> Result<()> {
    let u = levels.as_array();
    if likelihood.fixes_scale() && u.iter().any(|&x| x != u[0]) {
        return Err(UuplError::InvalidParameter {
            name: "levels",
            reason: format!(
                "the {} likelihood reads each level as an interval of one gap scale, so \
                 its four scales must be equal (UncertaintyLevels::constant), got {u:?}; \
                 designed or calibrated levels are probit scales: use them with the \
                 probit likelihood",
                likelihood.name()
            ),
        });
    }
    Ok(())
}

impl<K: Kernel> PreferenceModel<K> {
    /// A model with the default GMM scaling, acquisition scale and Newton settings.
    pub fn new(kernel: K, levels: UncertaintyLevels) -> Self {
        let dim = kernel.dim().unwrap_or(0);
        Self {
            kernel,
            levels,
            answer_noise: 0.0,
            likelihood: AnyLikelihood::Probit,
            gmm: Some(GmmScaling::default()),
            acquisition: AcquisitionScale::default(),
            newton: NewtonOptions::default(),
            query: QueryOptions::default(),
            store: PointStore::new(dim),
            comparisons: Vec::new(),
            pairs: Vec::new(),
            pair_index: HashMap::new(),
            c: Mat::zeros(0, 0),
            k: Mat::zeros(0, 0),
            low_rank: None,
            state: None,
            mean_weights: Vec::new(),
            gmm_mass: Vec::new(),
            bounds: None,
            space: None,
            evidence: HyperparameterOptions::fixed(),
            hyperparameter_report: None,
            scheduled_fit_error: None,
            pair_levels: None,
        }
    }

    /// Sets the box of the inputs, one `(lo, hi)` per dimension, in the user's units.
    ///
    /// The model keeps points in these units, and its kernel's lengthscales are in them
    /// too; the box defines the unit cube in which the lengthscale prior is stated
    /// ([`evidence`](crate::hyperparameters)) and is the default box of
    /// [`next_query_with`](Self::next_query_with). Points outside it are allowed (it is a
    /// scale, not a constraint on the data).
    pub fn with_bounds(mut self, bounds: &[(f64, f64)]) -> Result<Self> {
        check_bounds(bounds)?;
        if self.space.is_some() {
            return Err(UuplError::InvalidParameter {
                name: "bounds",
                reason: "this model has a space, which holds its features' bounds".into(),
            });
        }
        self.check_dims(&[("bounds", bounds.len())])?;
        if self.store.dim == 0 {
            self.store = PointStore::new(bounds.len());
        }
        self.bounds = Some(bounds.to_vec());
        Ok(self)
    }

    /// Sets the typed feature space ([`Space`]) of a model without answers or bounds: the
    /// model's dimension is the number of features, its points are the space's
    /// coordinates ([`Space::encode`]), the lengthscale prior's unit cube is the space's
    /// [`widths`](Space::widths), [`next_query`](Self::next_query_with) and
    /// [`best`](Self::best) search only the space's points, and every call refuses a point
    /// that is not one, naming the feature. The kernel must read the space's categorical
    /// features as such ([`Kernel::categorical`]; [`ModelParams::space`](crate::ModelParams::space)
    /// arranges it).
    ///
    /// ```
    /// use uupl_core::{Feature, Level, PreferenceModel, Space};
    /// let space = Space::new(vec![
    ///     Feature::continuous("speed", 0.2, 1.5),
    ///     Feature::categorical("voice", &["calm", "cheerful", "neutral"]),
    /// ])?;
    /// let mut m = PreferenceModel::default_in(space)?;
    /// m.add(&[0.5, 2.0], &[1.0, 0.0], Level::Confident)?;
    /// assert!(m.add(&[0.5, 2.5], &[1.0, 0.0], Level::Confident).is_err()); // not a choice
    /// let (a, b) = m.next_query_with(None, 0)?;
    /// assert!(m.space().unwrap().check("a", &a).is_ok() && a != b);
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn with_space(mut self, space: Space) -> Result<Self> {
        if !self.is_empty() || self.bounds.is_some() {
            return Err(UuplError::InvalidParameter {
                name: "space",
                reason: "a space is set on a model without answers or bounds (the space \
                         holds its features' bounds)"
                    .into(),
            });
        }
        self.check_dims(&[("space", space.dim())])?;
        let wanted = space.categorical();
        let read = self.kernel.categorical();
        let reads = |j: usize| read.get(j).copied().unwrap_or(false);
        if let Some(j) = (0..space.dim()).find(|&j| wanted[j] != reads(j)) {
            let f = &space.features()[j];
            return Err(UuplError::InvalidParameter {
                name: "kernel",
                reason: format!(
                    "feature {:?} is {}, and the {} kernel reads coordinate {j} as {}: build \
                     the kernel with_categorical(&space.categorical())",
                    f.name(),
                    f.kind().name(),
                    self.kernel.kind(),
                    if reads(j) { "categorical" } else { "ordered" }
                ),
            });
        }
        self.store = PointStore::new(space.dim());
        self.space = Some(space);
        Ok(self)
    }

    /// Sets the answer likelihood ([`AnyLikelihood`]; the default is the paper's
    /// [`Probit`](crate::likelihood::Probit)) and refits the answers already recorded.
    /// Errors, and changes nothing, when recorded ties have no outcome in `likelihood`
    /// or the refit fails.
    ///
    /// ```
    /// use uupl_core::{AnyLikelihood, Level, PreferenceModel, Rbf, UncertaintyLevels};
    /// let kernel = Rbf::from_gamma(0.5)?;
    /// let levels = UncertaintyLevels::design(&kernel)?;
    /// let mut model = PreferenceModel::new(kernel, levels)
    ///     .with_likelihood(AnyLikelihood::from_name("ordered_probit")?)?;
    /// model.add(&[1.0, 0.0], &[-1.0, 0.0], Level::Confident)?;
    /// model.add_tie(&[1.0, 0.0], &[0.9, 0.1], Level::Uncertain)?;
    /// assert_eq!(model.comparisons().iter().filter(|c| c.tie).count(), 1);
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn with_likelihood(mut self, likelihood: AnyLikelihood) -> Result<Self> {
        self.set_likelihood(likelihood)?;
        Ok(self)
    }

    /// Changes the answer likelihood and refits (see
    /// [`with_likelihood`](Self::with_likelihood)).
    pub fn set_likelihood(&mut self, likelihood: AnyLikelihood) -> Result<FitReport> {
        check_graded_noise(&likelihood, self.answer_noise, &self.evidence)?;
        check_graded_levels(&likelihood, &self.levels)?;
        if !likelihood.allows_ties() && self.comparisons.iter().any(|c| c.tie) {
            return Err(UuplError::InvalidParameter {
                name: "likelihood",
                reason: format!(
                    "the model holds \"no preference\" answers, which the {} likelihood \
                     cannot explain",
                    likelihood.name()
                ),
            });
        }
        self.atomically(|m| {
            m.likelihood = likelihood;
            let warm = m.current_warm();
            m.refit(warm)
        })
    }

    /// Sets when and how the lengthscales are fitted ([`HyperparameterOptions`]; the default of
    /// [`new`](Self::new) is [`HyperparameterOptions::fixed`]).
    pub fn with_hyperparameter_options(mut self, options: HyperparameterOptions) -> Result<Self> {
        self.set_hyperparameter_options(options)?;
        Ok(self)
    }

    /// Changes the hyperparameter-learning settings (from the next answer on).
    pub fn set_hyperparameter_options(&mut self, options: HyperparameterOptions) -> Result<()> {
        options.validate()?;
        check_graded_noise(&self.likelihood, self.answer_noise, &options)?;
        self.evidence = options;
        Ok(())
    }

    /// Sets the GMM scaling (`None` switches it off: the variance is the raw Laplace one).
    pub fn with_gmm(mut self, gmm: Option<GmmScaling>) -> Result<Self> {
        if let Some(g) = &gmm {
            g.validate()?;
        }
        self.gmm = gmm;
        self.recompute_gmm_mass();
        Ok(self)
    }

    /// Sets which `u` enters the information gain.
    pub fn with_acquisition(mut self, scale: AcquisitionScale) -> Result<Self> {
        scale.validate()?;
        self.acquisition = scale;
        Ok(self)
    }

    /// Sets Newton's tolerance and iteration cap.
    pub fn with_newton(mut self, newton: NewtonOptions) -> Result<Self> {
        newton.validate()?;
        self.newton = newton;
        Ok(self)
    }

    /// Sets the box search of [`next_query`](Self::next_query).
    pub fn with_query_options(mut self, query: QueryOptions) -> Result<Self> {
        self.set_query_options(query)?;
        Ok(self)
    }

    /// Replaces the query settings (goal, search, initial random pairs, repeats); an
    /// invalid setting is an error that changes nothing.
    pub fn set_query_options(&mut self, query: QueryOptions) -> Result<()> {
        query.validate()?;
        self.query = query;
        Ok(())
    }

    /// Checks that the model's configuration lies where the solver is accurate: every
    /// scale `u_l` within [`SCALE_RANGE`](crate::levels::SCALE_RANGE) prior standard
    /// deviations of the kernel. [`add`](Self::add), [`set_levels`](Self::set_levels),
    /// [`set_hyperparameters`](Self::set_hyperparameters) and `from_json` check this
    /// before changing anything; call it to check a freshly built model.
    pub fn validate(&self) -> Result<()> {
        self.levels.check_for(&self.kernel)?;
        check_answer_noise(self.answer_noise, &self.kernel)?;
        check_graded_noise(&self.likelihood, self.answer_noise, &self.evidence)?;
        check_graded_levels(&self.likelihood, &self.levels)
    }

    /// Replaces the uncertainty factors (e.g. after calibration) and refits, warm started
    /// from the current mode. On an error the old levels and fit stay. A graded model
    /// (the default of [`default_for`](Self::default_for)) takes only levels with one common scale:
    /// calibrated levels are probit scales, for a model built with them
    /// ([`paper_for`](Self::paper_for) and `set_levels`).
    pub fn set_levels(&mut self, levels: UncertaintyLevels) -> Result<FitReport> {
        levels.validate()?;
        levels.check_for(&self.kernel)?;
        check_graded_levels(&self.likelihood, &levels)?;
        self.atomically(|m| {
            m.levels = levels;
            let warm = m.current_warm();
            m.refit(warm)
        })
    }

    /// Sets the answer noise `sigma >= 0` (units of `f`, like the `u_l`) and refits, warm
    /// started from the current mode: every answer at level `l` is then read as a probit
    /// of scale `sqrt(u_l^2 + sigma^2)`, the person's own noise on top of what the level
    /// says (see [`evidence`](crate::hyperparameters) for fitting it). On an error (a negative or
    /// non-finite `sigma`, or one above [`SCALE_RANGE`](crate::levels::SCALE_RANGE) prior
    /// standard deviations) nothing changes.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel, Rbf, UncertaintyLevels};
    /// let k = Rbf::from_lengthscale(0.5)?;
    /// let levels = UncertaintyLevels::design(&k)?;
    /// let mut m = PreferenceModel::new(k, levels);
    /// m.add(&[0.0], &[1.0], Level::VeryUncertain)?;
    /// m.set_answer_noise(0.3)?;
    /// let u4 = m.effective_levels().u(Level::VeryUncertain);
    /// assert!((u4 - levels.u(Level::VeryUncertain).hypot(0.3)).abs() < 1e-15);
    /// assert!(m.set_answer_noise(-1.0).is_err());
    /// assert_eq!(m.answer_noise(), 0.3);
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn set_answer_noise(&mut self, sigma: f64) -> Result<FitReport> {
        check_answer_noise(sigma, &self.kernel)?;
        check_graded_noise(&self.likelihood, sigma, &self.evidence)?;
        self.atomically(|m| {
            m.answer_noise = sigma;
            let warm = m.current_warm();
            m.refit(warm)
        })
    }

    /// Sets the answer noise without refitting (the evidence objective refits itself).
    pub(crate) fn set_answer_noise_unfitted(&mut self, sigma: f64) {
        self.answer_noise = sigma;
    }

    /// Changes Newton's settings in place (takes effect at the next fit).
    pub fn set_newton(&mut self, newton: NewtonOptions) -> Result<()> {
        newton.validate()?;
        self.newton = newton;
        Ok(())
    }

    /// Changes which `u` enters the information gain.
    pub fn set_acquisition(&mut self, scale: AcquisitionScale) -> Result<()> {
        scale.validate()?;
        self.acquisition = scale;
        Ok(())
    }

    /// Replaces kernel and levels (e.g. during evidence maximisation) and refits, warm
    /// started from the current mode. On an error the old kernel, levels and fit stay.
    pub fn set_hyperparameters(
        &mut self,
        kernel: K,
        levels: UncertaintyLevels,
    ) -> Result<FitReport> {
        kernel.validate()?;
        levels.validate()?;
        if let (Some(d), Some(k)) = (self.dim(), kernel.dim()) {
            if d != k {
                return Err(UuplError::DimensionMismatch {
                    what: "kernel",
                    expected: d,
                    got: k,
                });
            }
        }
        levels.check_for(&kernel)?;
        self.atomically(|m| {
            m.kernel = kernel;
            m.levels = levels;
            m.build_matrices(0, 0)?;
            let warm = Warm::pair(m.current_warm().beta);
            m.refit(warm)
        })
    }
}
