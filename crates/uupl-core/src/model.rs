//! [`PreferenceModel`]: the UUPL reward model a controller talks to.

use std::collections::HashMap;

use faer::{Mat, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::acquisition::{AcquisitionScale, QueryOptions};
use crate::ep;
use crate::error::{Result, UuplError};
use crate::evidence::{self, EvidenceApproximation, EvidenceOptions, HyperparameterReport};
use crate::gmm::GmmScaling;
use crate::inducing::LowRank;
use crate::kernel::{Kernel, Rbf};
use crate::laplace::{self, FitReport, LaplaceState, NewtonOptions, Problem, SolverSpace};
use crate::levels::{check_answer_noise, Level, UncertaintyLevels};
use crate::likelihood::{AnyLikelihood, Likelihood, Outcome, PairAnswers};
use crate::linalg;
use crate::normal::gaussian_norm;
use crate::points::{check_bounds, same_point, PointStore, Points};

/// A likelihood that fixes the scale of `f` ([`Likelihood::fixes_scale`], the graded
/// one) carries its own answer noise (its width): a level-scale answer noise (set, or
/// always fitted) would stretch its cuts instead, so the two are refused together.
fn check_graded_noise(
    likelihood: &AnyLikelihood,
    sigma: f64,
    evidence: &EvidenceOptions,
) -> Result<()> {
    let always = matches!(evidence.answer_noise, evidence::NoiseFit::On(_));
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
fn check_graded_levels(likelihood: &AnyLikelihood, levels: &UncertaintyLevels) -> Result<()> {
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

/// The evidence of the answers with its derivatives, as the hyperparameter fit needs
/// them.
pub(crate) struct EvidenceWithGradient {
    /// `ln Z`.
    pub log_evidence: f64,
    /// `d ln Z / d ln l`, one entry per log-lengthscale.
    pub gradient: Vec<f64>,
    /// EP site parameters (empty for Laplace).
    pub sites: Vec<(f64, f64)>,
    /// `d ln Z / d sigma` of the answer noise; EP only.
    pub noise_slope: Option<f64>,
    /// `d ln Z / d ln v` of the kernel's prior variance: every kernel value scales with
    /// `v`, so it is the sensitivity contracted with the covariance itself.
    pub variance_slope: f64,
}

/// `sum_ij a_ij b_ij` of two matrices of the same shape.
fn frobenius(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    (0..a.ncols())
        .map(|j| {
            a.col_as_slice(j)
                .iter()
                .zip(b.col_as_slice(j))
                .map(|(x, y)| x * y)
                .sum::<f64>()
        })
        .sum()
}

/// Points per block in batched prediction (each block is one triangular solve).
const BLOCK: usize = 256;

/// One answered query: the point at index `winner` was preferred to the point at index
/// `loser` with confidence `level` (indices into [`PreferenceModel::points`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Comparison {
    /// Index of the preferred point.
    pub winner: usize,
    /// Index of the other point.
    pub loser: usize,
    /// The confidence level of the answer.
    pub level: Level,
    /// "No preference": neither point was preferred (`winner` and `loser` are then just
    /// the order the pair was shown in). Only for a likelihood with ties.
    pub tie: bool,
}

/// Predictive moments at a batch of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Posterior mean `k_x^T A^T beta` (Eq. 10, in pair space).
    pub mean: Vec<f64>,
    /// Raw Laplace predictive variance (standard form, R&W Eq. 3.24).
    pub variance: Vec<f64>,
    /// The GMM factor `G(x)` (all ones when GMM scaling is off).
    pub g: Vec<f64>,
}

impl Prediction {
    /// Unified variance `Var / G^2` (Eq. 14); equals [`Prediction::variance`] without GMM.
    #[must_use]
    pub fn unified_variance(&self) -> Vec<f64> {
        self.variance
            .iter()
            .zip(&self.g)
            .map(|(v, g)| v / (g * g))
            .collect()
    }
}

/// Mean and covariance of a pair of points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairPrediction {
    /// `[mu_a, mu_b]`.
    pub mean: [f64; 2],
    /// `[[Var_a, Cov_ab], [Cov_ab, Var_b]]`, unified or raw as asked.
    pub cov: [[f64; 2]; 2],
}

/// Gaussian-process reward model learned from comparisons with confidence levels
/// (uncertainty-unified preference learning).
///
/// It stores unique points (exact repeats share an index, see [`Points`]), the answered
/// comparisons, and the Laplace posterior at the mode, refitted by warm-started Newton
/// after every [`add`](Self::add). Before any answer it predicts the prior.
///
/// ```
/// use uupl_core::{Level, PreferenceModel, Rbf, UncertaintyLevels, Points};
/// let kernel = Rbf::from_gamma(0.5)?;
/// let levels = UncertaintyLevels::design(&kernel)?;
/// let mut model = PreferenceModel::new(kernel, levels);
/// model.add(&[1.0, 0.0], &[-1.0, 0.0], Level::Confident)?;
/// let p = model.predict(Points::new(&[1.0, 0.0, -1.0, 0.0], 2)?)?;
/// assert!(p.mean[0] > p.mean[1]);
/// let (a, b) = model.next_query(&[(-2.0, 2.0), (-2.0, 2.0)], 0)?;
/// assert_eq!((a.len(), b.len()), (2, 2));
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone)]
pub struct PreferenceModel<K: Kernel = Rbf> {
    kernel: K,
    levels: UncertaintyLevels,
    /// The person's answer noise `sigma` on top of every level's scale (in the units of
    /// `f`, like the `u_l`): the solver reads level `l` as `sqrt(u_l^2 + sigma^2)`.
    answer_noise: f64,
    likelihood: AnyLikelihood,
    gmm: Option<GmmScaling>,
    acquisition: AcquisitionScale,
    newton: NewtonOptions,
    query: QueryOptions,
    store: PointStore,
    comparisons: Vec<Comparison>,
    /// The distinct compared pairs, in order of first appearance, with their answers.
    pairs: Vec<PairAnswers>,
    /// `(lo, hi)` -> index into `pairs`.
    pair_index: HashMap<(usize, usize), usize>,
    /// Kernel in pair space, `C = A K A^T` (gap covariances; no scales `u` in it); empty
    /// while Newton iterates in point space.
    c: Mat<f64>,
    /// Kernel matrix `K` of the unique points while Newton iterates in point space;
    /// empty in pair space.
    k: Mat<f64>,
    /// The sparse model's inducing points and low-rank factor (sparse space only).
    low_rank: Option<LowRank>,
    state: Option<LaplaceState>,
    /// `A^T beta`, one weight per unique point.
    mean_weights: Vec<f64>,
    /// Sum of GMM weights of the comparison endpoints at each unique point.
    gmm_mass: Vec<f64>,
    /// The box of the inputs in the user's units: the unit cube of the lengthscale prior
    /// and the default box of [`next_query`](Self::next_query_with).
    bounds: Option<Vec<(f64, f64)>>,
    /// When and how the lengthscales are fitted.
    evidence: EvidenceOptions,
    /// The latest hyperparameter fit.
    hyperparameter_report: Option<HyperparameterReport>,
    /// Why the latest scheduled fit did not run, if it did not.
    scheduled_fit_error: Option<String>,
}

/// Most EP work per sweep (answers x distinct pairs^2) an explicit
/// [`fit_hyperparameters`](PreferenceModel::fit_hyperparameters) takes on. Measured: 1000
/// answers over 100 items (950 pairs, 9e8) took 30 s.
pub const EP_WORK_LIMIT: usize = 2_000_000_000;
/// The same for the fits scheduled after answers (about 3 s at the limit).
pub const SCHEDULED_EP_WORK_LIMIT: usize = 100_000_000;

/// Largest `Phi` of the sparse model, in entries (`M x m` doubles: 2 GiB, the crate's
/// [`MAX_CELLS`](crate::limits::MAX_CELLS)).
pub const MAX_SPARSE_CELLS: usize = crate::limits::MAX_CELLS;

/// Most answers one model holds (about 50 bytes each, twice during an atomic add).
pub const MAX_ANSWERS: usize = 20_000_000;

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
            evidence: EvidenceOptions::fixed(),
            hyperparameter_report: None,
            scheduled_fit_error: None,
        }
    }

    /// Sets the box of the inputs, one `(lo, hi)` per dimension, in the user's units.
    ///
    /// The model keeps points in these units, and its kernel's lengthscales are in them
    /// too; the box defines the unit cube in which the lengthscale prior is stated
    /// ([`evidence`](crate::evidence)) and is the default box of
    /// [`next_query_with`](Self::next_query_with). Points outside it are allowed (it is a
    /// scale, not a constraint on the data).
    pub fn with_bounds(mut self, bounds: &[(f64, f64)]) -> Result<Self> {
        check_bounds(bounds)?;
        self.check_dims(&[("bounds", bounds.len())])?;
        if self.store.dim == 0 {
            self.store = PointStore::new(bounds.len());
        }
        self.bounds = Some(bounds.to_vec());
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

    /// The answer likelihood.
    pub fn likelihood(&self) -> AnyLikelihood {
        self.likelihood
    }

    /// Sets when and how the lengthscales are fitted ([`EvidenceOptions`]; the default of
    /// [`new`](Self::new) is [`EvidenceOptions::fixed`]).
    pub fn with_evidence(mut self, options: EvidenceOptions) -> Result<Self> {
        self.set_evidence_options(options)?;
        Ok(self)
    }

    /// The box of the inputs, if set.
    pub fn bounds(&self) -> Option<&[(f64, f64)]> {
        self.bounds.as_deref()
    }

    /// Hyperparameter-learning settings.
    pub fn evidence_options(&self) -> EvidenceOptions {
        self.evidence
    }

    /// Changes the hyperparameter-learning settings (from the next answer on).
    pub fn set_evidence_options(&mut self, options: EvidenceOptions) -> Result<()> {
        options.validate()?;
        check_graded_noise(&self.likelihood, self.answer_noise, &options)?;
        self.evidence = options;
        Ok(())
    }

    /// The latest hyperparameter fit, if any.
    pub fn hyperparameter_report(&self) -> Option<&HyperparameterReport> {
        self.hyperparameter_report.as_ref()
    }

    /// Fits the kernel's lengthscales now (see [`evidence`](crate::evidence)) and refits
    /// the posterior. Errors, and changes nothing, on a model without answers.
    ///
    /// ```
    /// use uupl_core::{EvidenceOptions, Level, PreferenceModel, Rbf, UncertaintyLevels};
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

    /// Why the latest scheduled hyperparameter fit (after [`add`](Self::add) with a
    /// fitting schedule) did not run or failed, or `None` if it succeeded. Such a fit
    /// keeps the answers and the previous kernel; the scheduled ones are skipped above
    /// [`SCHEDULED_EP_WORK_LIMIT`], where one would take seconds on every answer.
    pub fn scheduled_fit_error(&self) -> Option<&str> {
        self.scheduled_fit_error.as_deref()
    }

    /// Runs [`evidence::fit`] atomically and records its report; refuses a fit whose EP
    /// work per sweep exceeds `limit`.
    fn fit_and_record(&mut self, explore: bool, limit: usize) -> Result<HyperparameterReport> {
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
            let report = evidence::fit(m, &options, explore)?;
            m.hyperparameter_report = Some(report.clone());
            Ok(report)
        })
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

    /// The widths of the unit cube of the lengthscale prior: the bounds, or the bounding
    /// box of the compared points (1 along a dimension where they do not spread).
    pub(crate) fn unit_widths(&self) -> Vec<f64> {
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

    /// Swaps in a kernel with other lengthscales and rebuilds `C` without refitting the
    /// Laplace mode (for EP evidence evaluations on a working copy; the copy's posterior
    /// is stale until [`replace_kernel`](Self::replace_kernel)).
    ///
    /// Returns the kernel matrix of the stored points, from which `C` was gathered (the
    /// evidence gradient reuses its values).
    pub(crate) fn replace_kernel_unfitted(&mut self, kernel: K) -> Result<Mat<f64>> {
        if self.solver_space() == SolverSpace::Point {
            // EP runs in point space on K itself
            self.kernel = kernel;
            self.k = self.point_kernel();
            return Ok(self.k.clone());
        }
        laplace::check_dense("distinct compared pairs (EP evidence)", self.pairs.len())?;
        self.kernel = kernel;
        let k = self.point_kernel();
        // C_ab = (k(w_b, w_a) - k(w_b, l_a)) - (k(l_b, w_a) - k(l_b, l_a)), in the order
        // extend_c sums, so that both give the same C bit for bit
        let n = self.pairs.len();
        let mut c = Mat::zeros(n, n);
        for (b, pb) in self.pairs.iter().enumerate() {
            // k is symmetric bit for bit: read the two columns of b's points
            let (kl, kh) = (k.col_as_slice(pb.lo), k.col_as_slice(pb.hi));
            for (a, pa) in self.pairs.iter().enumerate().skip(b) {
                let v = (kl[pa.lo] - kl[pa.hi]) - (kh[pa.lo] - kh[pa.hi]);
                c[(a, b)] = v;
                c[(b, a)] = v;
            }
        }
        self.c = c;
        Ok(k)
    }

    /// The kernel matrix of the stored points (both triangles).
    fn point_kernel(&self) -> Mat<f64> {
        let n = self.store.len();
        let kernel = &self.kernel;
        // serial: a few milliseconds at most, and between EP runs a thread pool's wake-up
        // costs more than it saves on two cores (measured)
        let mut k = Mat::zeros(n, n);
        for b in 0..n {
            let xb = self.store.get(b);
            for a in b..n {
                let v = kernel.eval(self.store.get(a), xb);
                k[(a, b)] = v;
                k[(b, a)] = v;
            }
        }
        k
    }

    /// Swaps in a kernel with other lengthscales (same family and variance) and refits
    /// warm. Not atomic: callers wrap it.
    pub(crate) fn replace_kernel(&mut self, kernel: K) -> Result<FitReport> {
        self.kernel = kernel;
        self.build_matrices(0, 0)?;
        // a new kernel means new inducing points: start from the pair weights
        let warm = Warm::pair(self.current_warm().beta);
        self.refit(warm)
    }

    /// Runs the scheduled hyperparameter fit after answers were added; if it fails the
    /// model keeps the answers and its previous kernel.
    fn scheduled_fit(&mut self, before: usize) {
        if self.evidence.due(before, self.len()) {
            let every = evidence::EXPLORE_EVERY;
            let explore =
                self.hyperparameter_report.is_none() || self.len() / every > before / every;
            // a failed fit keeps the answers and the previous kernel (atomic)
            self.scheduled_fit_error = self
                .fit_and_record(explore, SCHEDULED_EP_WORK_LIMIT)
                .err()
                .map(|e| e.to_string());
        }
    }

    /// Sets the GMM scaling (`None` switches it off: the variance is the raw Laplace one).
    #[must_use]
    pub fn with_gmm(mut self, gmm: Option<GmmScaling>) -> Self {
        self.gmm = gmm;
        self.recompute_gmm_mass();
        self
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

    /// The kernel.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }

    /// The uncertainty factors.
    pub fn levels(&self) -> &UncertaintyLevels {
        &self.levels
    }

    /// The answer noise `sigma` (0 unless set or fitted; see
    /// [`set_answer_noise`](Self::set_answer_noise)).
    pub fn answer_noise(&self) -> f64 {
        self.answer_noise
    }

    /// The scales the solver reads for the four levels: `sqrt(u_l^2 + sigma^2)` with
    /// `sigma` the [`answer_noise`](Self::answer_noise) (the levels themselves when it is
    /// 0).
    pub fn effective_levels(&self) -> UncertaintyLevels {
        self.levels.with_noise(self.answer_noise)
    }

    /// The GMM scaling, if on.
    pub fn gmm(&self) -> Option<&GmmScaling> {
        self.gmm.as_ref()
    }

    /// The acquisition scale choice.
    pub fn acquisition(&self) -> AcquisitionScale {
        self.acquisition
    }

    /// Newton settings.
    pub fn newton(&self) -> NewtonOptions {
        self.newton
    }

    /// Box-search settings.
    pub fn query_options(&self) -> QueryOptions {
        self.query
    }

    /// Dimension of the feature space, once known: the model learns it once, from its
    /// bounds, an ARD kernel or its first answer, and refuses points of any other
    /// dimension in every call (the one dimension rule).
    pub fn dim(&self) -> Option<usize> {
        (self.store.dim > 0)
            .then_some(self.store.dim)
            .or_else(|| self.kernel.dim())
            .or_else(|| self.bounds.as_ref().map(Vec::len))
    }

    /// The dimension rule for one call's point sets `(name, dimension)`: each must have
    /// the model's dimension or, while the model has none, the first set's. Returns it.
    pub(crate) fn check_dims(&self, sets: &[(&'static str, usize)]) -> Result<usize> {
        let Some(&(_, first)) = sets.first() else {
            return Err(UuplError::Empty { what: "points" });
        };
        let expected = self.dim().unwrap_or(first);
        for &(what, got) in sets {
            if got != expected {
                return Err(UuplError::DimensionMismatch {
                    what,
                    expected,
                    got,
                });
            }
        }
        Ok(expected)
    }

    /// The unique points, in order of first appearance (winner before loser).
    pub fn points(&self) -> Points<'_> {
        Points::trusted(&self.store.coords, self.store.dim.max(1))
    }

    /// The answered comparisons.
    pub fn comparisons(&self) -> &[Comparison] {
        &self.comparisons
    }

    /// Number of answered comparisons.
    pub fn len(&self) -> usize {
        self.comparisons.len()
    }

    /// Whether no comparison has been answered.
    pub fn is_empty(&self) -> bool {
        self.comparisons.is_empty()
    }

    /// Report of the latest fit (a trivial converged report before any answer).
    pub fn fit_report(&self) -> FitReport {
        self.state.as_ref().map(|s| s.report).unwrap_or(FitReport {
            iterations: 0,
            residual: 0.0,
            log_posterior: 0.0,
            step_halvings: 0,
            restarted: false,
            converged: true,
            space: self.solver_space(),
        })
    }

    /// The MAP latent values `f` at the unique points.
    pub fn latent_mode(&self) -> Result<Vec<f64>> {
        if self.is_empty() {
            return Ok(Vec::new());
        }
        let pts: Vec<&[f64]> = (0..self.store.len()).map(|i| self.store.get(i)).collect();
        self.ensure_fitted()?;
        Ok(pts.iter().map(|p| self.mean_at(p)).collect())
    }

    /// `alpha` in comparison space: `r(z_c)` of each answer at the mode, so that
    /// `f = K A^T alpha` with the `N x M` answer matrix `A` (`1/u_c` entries), the
    /// paper's Eq. 10. Computed from the pair-space mode, in the order of
    /// [`comparisons`](Self::comparisons).
    pub fn alpha(&self) -> Vec<f64> {
        let Some(state) = &self.state else {
            return Vec::new();
        };
        let y = &state.y;
        let scales = self.effective_levels();
        self.comparisons
            .iter()
            .map(|c| {
                let (p, sign) = self.pair_of(c);
                let outcome = if c.tie { Outcome::Tie } else { Outcome::First };
                self.likelihood
                    .level_terms(outcome, c.level.index(), sign * y[p] / scales.u(c.level))
                    .map_or(0.0, |t| t.g)
            })
            .collect()
    }

    /// `beta` in pair space (`f = K A^T beta` with `A` the pair difference matrix), one
    /// entry per distinct compared pair in order of first appearance.
    pub fn pair_weights(&self) -> &[f64] {
        self.state
            .as_ref()
            .map(|s| s.beta.as_slice())
            .unwrap_or(&[])
    }

    /// The number of distinct compared pairs.
    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }

    /// The distinct compared pairs `(lo, hi)` (point indices, `lo < hi`), in the order of
    /// [`pair_weights`](Self::pair_weights).
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        self.pairs.iter().map(|p| (p.lo, p.hi)).collect()
    }

    /// The `u` that [`information_gain`](Self::information_gain) uses now.
    pub fn acquisition_u(&self) -> f64 {
        self.acquisition.resolve(
            &self.effective_levels(),
            self.comparisons.iter().map(|c| c.level),
        )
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

    // ----- adding data ---------------------------------------------------------------

    /// Records "`winner` is preferred to `loser`, with confidence `level`" and refits.
    ///
    /// Errors, and changes nothing, on non-finite coordinates, a dimension mismatch, a
    /// point compared with itself, scales outside the accurate range, or a fit that does
    /// not converge (raise `max_iterations` with [`set_newton`](Self::set_newton) and add
    /// the answer again).
    pub fn add(&mut self, winner: &[f64], loser: &[f64], level: Level) -> Result<FitReport> {
        let w = Points::single("winner", winner)?;
        let l = Points::single("loser", loser)?;
        self.add_many(w, l, &[level])
    }

    /// Records "no preference between `a` and `b`, with confidence `level`" and refits.
    /// Needs a likelihood with ties ([`with_likelihood`](Self::with_likelihood), e.g.
    /// [`OrderedProbit`](crate::likelihood::OrderedProbit)); otherwise an error that says
    /// so, and nothing changes. The other errors are those of [`add`](Self::add).
    pub fn add_tie(&mut self, a: &[f64], b: &[f64], level: Level) -> Result<FitReport> {
        let pa = Points::single("a", a)?;
        let pb = Points::single("b", b)?;
        self.add_answers(pa, pb, &[level], &[true])
    }

    /// Records a batch of answers (row `i` of `winners` beat row `i` of `losers` with
    /// `levels[i]`) and refits once. All rows are checked before anything changes, and a
    /// batch whose fit fails is not recorded.
    pub fn add_many(
        &mut self,
        winners: Points<'_>,
        losers: Points<'_>,
        levels: &[Level],
    ) -> Result<FitReport> {
        self.add_answers(winners, losers, levels, &vec![false; levels.len()])
    }

    /// Records a batch of answers where `ties[i]` marks row `i` as "no preference"
    /// (the rows of `winners` and `losers` are then just the two options) and refits
    /// once; otherwise as [`add_many`](Self::add_many).
    pub fn add_answers(
        &mut self,
        winners: Points<'_>,
        losers: Points<'_>,
        levels: &[Level],
        ties: &[bool],
    ) -> Result<FitReport> {
        let n = levels.len();
        if ties.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "ties",
                got: ties.len(),
                other: "levels",
                expected: n,
            });
        }
        if let Some(index) = ties.iter().position(|&t| t) {
            if !self.likelihood.allows_ties() {
                return Err(UuplError::InvalidParameter {
                    name: "tie",
                    reason: format!(
                        "answer {index} is \"no preference\", which the {} likelihood has no \
                         outcome for; use a likelihood with ties (\"ordered_probit\")",
                        self.likelihood.name()
                    ),
                });
            }
        }
        if winners.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "winners",
                got: winners.len(),
                other: "levels",
                expected: n,
            });
        }
        if losers.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "losers",
                got: losers.len(),
                other: "levels",
                expected: n,
            });
        }
        if n == 0 {
            return Ok(self.fit_report());
        }
        if self.len() + n > MAX_ANSWERS {
            return Err(UuplError::TooLarge {
                what: "answers",
                size: self.len() + n,
                limit: MAX_ANSWERS,
                reason: "a model holds at most this many answers in memory",
            });
        }
        let dim = self.check_dims(&[("winners", winners.dim()), ("losers", losers.dim())])?;
        if let Some(index) = (0..n).find(|&i| same_point(winners.row(i), losers.row(i))) {
            return Err(UuplError::SelfComparison { index });
        }
        self.validate()?;
        self.atomically(|m| {
            if m.store.dim == 0 {
                m.store = PointStore::new(dim);
            }
            let (old_pairs, old_points) = (m.pairs.len(), m.store.len());
            for (i, (&level, &tie)) in levels.iter().zip(ties).enumerate() {
                let winner = m.store.intern(winners.row(i));
                let loser = m.store.intern(losers.row(i));
                m.record(Comparison {
                    winner,
                    loser,
                    level,
                    tie,
                });
            }
            m.recompute_gmm_mass();
            m.build_matrices(old_pairs, old_points)?;
            let warm = m.warm_start(old_pairs);
            let before = m.len() - n;
            m.refit(warm)?;
            m.scheduled_fit(before);
            Ok(m.fit_report())
        })
    }

    /// The pair of a recorded comparison and the sign of its gap `y = f_lo - f_hi` seen
    /// from the winner.
    fn pair_of(&self, c: &Comparison) -> (usize, f64) {
        let p = self.pair_index[&pair_key(c)];
        (p, if c.winner < c.loser { 1.0 } else { -1.0 })
    }

    /// Appends a comparison and counts it in its pair.
    fn record(&mut self, c: Comparison) {
        let key = pair_key(&c);
        let next = self.pairs.len();
        let p = *self.pair_index.entry(key).or_insert(next);
        if p == next {
            self.pairs.push(PairAnswers::new(c.winner, c.loser));
        }
        self.pairs[p].record(c.winner, c.level.index(), c.tie);
        self.comparisons.push(c);
    }

    /// Runs `f` on the model and keeps its changes only if it succeeds: a call that
    /// returns an error leaves the model exactly as it was, and so does one that panics
    /// (a bug: the model is restored, then the panic goes on to the caller, where the
    /// Python bindings turn it into `NumericalError`).
    fn atomically<T>(&mut self, f: impl FnOnce(&mut Self) -> Result<T>) -> Result<T> {
        let saved = self.clone();
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(self))) {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => {
                *self = saved;
                Err(e)
            }
            Err(panic) => {
                *self = saved;
                std::panic::resume_unwind(panic)
            }
        }
    }

    /// Replaces the uncertainty factors (e.g. after calibration) and refits, warm started
    /// from the current mode. On an error the old levels and fit stay. A graded model
    /// (the default of [`fitted`](Self::fitted)) takes only levels with one common scale:
    /// calibrated levels are probit scales, for a model built with them
    /// ([`with_designed_levels`](Self::with_designed_levels) and `set_levels`).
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
    /// says (see [`evidence`](crate::evidence) for fitting it). On an error (a negative or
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

    /// Runs Newton again from the current mode with the current settings (after
    /// [`set_newton`](Self::set_newton)); a converged model takes at most the few
    /// polishing steps of [`FitReport::iterations`].
    pub fn fit(&mut self) -> Result<FitReport> {
        self.atomically(|m| {
            let warm = m.current_warm();
            m.refit(warm)
        })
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

    fn current_warm(&self) -> Warm {
        match &self.state {
            Some(s) => Warm {
                beta: s.beta.clone(),
                a: s.a.clone(),
                a_space: s.report.space,
            },
            None => Warm::pair(vec![0.0; self.pairs.len()]),
        }
    }

    /// Starting point after pairs `old_pairs..` were added: the previous mode for the old
    /// pairs (whose answers may have grown) and 0 for each new one; in point space the
    /// previous `a` and 0 for each new point. (Starting a new pair at the exact maximiser
    /// of `Psi` along its coordinate was measured in comparison space: no fewer Newton
    /// iterations.)
    fn warm_start(&mut self, old_pairs: usize) -> Warm {
        let Some(state) = self.state.take() else {
            return Warm::pair(vec![0.0; self.pairs.len()]);
        };
        let (mut beta, mut a) = (state.beta, state.a);
        beta.truncate(old_pairs);
        beta.resize(self.pairs.len(), 0.0);
        if state.report.space == SolverSpace::Point {
            // new points are appended, so the old ones keep their indices
            a.resize(self.store.len(), 0.0);
        } else {
            // the sparse weights belong to the old inducing points
            a.clear();
        }
        Warm {
            beta,
            a,
            a_space: state.report.space,
        }
    }

    /// The sparse model's inducing points, when the model is fitted in
    /// [`SolverSpace::Sparse`]: their indices into [`points`](Self::points), in the order
    /// the greedy selection took them, and the largest prior variance they leave
    /// unexplained at a stored point (`max_i k(x_i, x_i) - |phi(x_i)|^2`; 0 would be the
    /// exact model).
    pub fn inducing_points(&self) -> Option<(Vec<usize>, f64)> {
        self.sparse_factor()
            .map(|lr| (lr.pivots.clone(), lr.residual))
    }

    /// The space Newton iterates in for the current data.
    pub fn solver_space(&self) -> SolverSpace {
        self.newton
            .space
            .resolve(self.store.len(), self.pairs.len())
    }

    /// Brings the matrix of the current space up to date after points `old_points..`
    /// and pairs `old_pairs..` were added (0, 0: rebuild, after a kernel change), and
    /// drops the other space's. Refuses, before allocating, a matrix larger than
    /// [`MAX_DENSE_DIM`](crate::laplace::MAX_DENSE_DIM).
    fn build_matrices(&mut self, old_pairs: usize, old_points: usize) -> Result<()> {
        match self.solver_space() {
            SolverSpace::Point => {
                laplace::check_dense("unique points (point-space Newton)", self.store.len())?;
                self.c = Mat::zeros(0, 0);
                self.low_rank = None;
                self.extend_k(old_points);
            }
            SolverSpace::Sparse { inducing } => {
                laplace::check_dense("inducing points (sparse model)", inducing)?;
                let cells = self
                    .store
                    .len()
                    .saturating_mul(inducing.min(self.store.len()));
                if cells > MAX_SPARSE_CELLS {
                    return Err(UuplError::TooLarge {
                        what: "unique points x inducing points (sparse model)",
                        size: cells,
                        limit: MAX_SPARSE_CELLS,
                        reason: "the factor Phi of the sparse model would not fit in memory",
                    });
                }
                self.c = Mat::zeros(0, 0);
                self.k = Mat::zeros(0, 0);
                self.low_rank = Some(LowRank::select(&self.kernel, &self.store, inducing));
            }
            _ => {
                self.low_rank = None;
                laplace::check_dense(
                    "distinct compared pairs (pair-space Newton)",
                    self.pairs.len(),
                )?;
                self.k = Mat::zeros(0, 0);
                self.extend_c(old_pairs);
            }
        }
        Ok(())
    }

    /// The matrices are those of the current space and data (rebuilt if the space
    /// changed, e.g. after [`set_newton`](Self::set_newton)).
    fn ensure_matrices(&mut self) -> Result<()> {
        let current = match self.solver_space() {
            SolverSpace::Point => self.k.nrows() == self.store.len(),
            SolverSpace::Sparse { .. } => self
                .low_rank
                .as_ref()
                .is_some_and(|l| l.phi.nrows() == self.store.len()),
            _ => self.c.nrows() == self.pairs.len(),
        };
        if current {
            Ok(())
        } else {
            self.build_matrices(0, 0)
        }
    }

    /// Rebuilds `K` keeping the block of the first `from` points; entry `(a, b)`,
    /// `a >= b`, is `k(x_a, x_b)` as in [`point_kernel`](Self::point_kernel).
    fn extend_k(&mut self, from: usize) {
        let n = self.store.len();
        let from = from.min(self.k.nrows());
        let kernel = &self.kernel;
        let store = &self.store;
        let rows: Vec<Vec<f64>> = map_range(from, n, |a| {
            let xa = store.get(a);
            (0..=a).map(|b| kernel.eval(xa, store.get(b))).collect()
        });
        let mut k = Mat::zeros(n, n);
        for j in 0..from {
            k.col_as_slice_mut(j)[..from].copy_from_slice(&self.k.col_as_slice(j)[..from]);
        }
        for (a, row) in (from..n).zip(rows) {
            for (b, v) in row.into_iter().enumerate() {
                k[(a, b)] = v;
                k[(b, a)] = v;
            }
        }
        self.k = k;
    }

    fn problem(&self) -> Problem<'_> {
        match self.solver_space() {
            SolverSpace::Point => self.problem_with(&self.k, SolverSpace::Point),
            SolverSpace::Sparse { .. } => {
                let lr = self
                    .low_rank
                    .as_ref()
                    .expect("the sparse factor is built before a fit");
                self.problem_with(&lr.phi, SolverSpace::Sparse { inducing: lr.len() })
            }
            _ => self.problem_with(&self.c, SolverSpace::Pair),
        }
    }

    fn problem_with<'a>(&'a self, matrix: &'a Mat<f64>, space: SolverSpace) -> Problem<'a> {
        Problem {
            matrix,
            space,
            pairs: &self.pairs,
            u: self.effective_levels().as_array(),
            likelihood: &self.likelihood,
        }
    }

    /// `C`, borrowed when the model iterates in pair space, else built (for the EP
    /// evidence and the evidence gradients, which work in pair space).
    fn pair_matrix(&self) -> Result<std::borrow::Cow<'_, Mat<f64>>> {
        if self.c.nrows() == self.pairs.len() {
            return Ok(std::borrow::Cow::Borrowed(&self.c));
        }
        laplace::check_dense(
            "distinct compared pairs (pair-space evidence)",
            self.pairs.len(),
        )?;
        Ok(std::borrow::Cow::Owned(self.gather_c(&Mat::zeros(0, 0), 0)))
    }

    /// The current mode in pair space: `C` and the Laplace state at `beta` (the model's
    /// own when it iterates in pair space). `None` before any answer.
    fn pair_view(&self) -> Result<Option<PairView<'_>>> {
        use std::borrow::Cow;
        let Some(state) = &self.state else {
            return Ok(None);
        };
        if state.report.space != SolverSpace::Point {
            return Ok(Some((Cow::Borrowed(&self.c), Cow::Borrowed(state))));
        }
        let c = self.pair_matrix()?;
        let pair = laplace::state_at(
            &self.problem_with(&c, SolverSpace::Pair),
            state.beta.clone(),
            &self.newton,
        )?;
        Ok(Some((c, Cow::Owned(pair))))
    }

    /// Newton from `warm`, and once more from the prior mean if that fails; installs the
    /// result only if it converged.
    fn refit(&mut self, warm: Warm) -> Result<FitReport> {
        if self.comparisons.is_empty() {
            self.state = None;
            self.mean_weights.clear();
            return Ok(self.fit_report());
        }
        self.ensure_matrices()?;
        let space = self.solver_space();
        let warm = self.start_in(space, warm);
        let can_restart = warm.iter().any(|&b| b != 0.0);
        let first = laplace::fit(&self.problem(), warm, &self.newton);
        let state = match first {
            Ok(s) if s.report.converged || !can_restart => s,
            Err(e) if !can_restart => return Err(e),
            first => {
                let n = match space {
                    SolverSpace::Point => self.store.len(),
                    _ => self.pairs.len(),
                };
                let cold = vec![0.0; n];
                let mut second = laplace::fit(&self.problem(), cold, &self.newton)?;
                second.report.restarted = true;
                match first {
                    Ok(f) => {
                        second.report.iterations += f.report.iterations;
                        second.report.step_halvings += f.report.step_halvings;
                        if second.report.converged || second.report.residual < f.report.residual {
                            second
                        } else {
                            f
                        }
                    }
                    Err(_) => second,
                }
            }
        };
        let report = state.report;
        if report.converged {
            self.install(state);
            Ok(report)
        } else {
            Err(self.not_converged(&report))
        }
    }

    /// The iterate of `space` that `warm` describes: `beta` in pair space; in point space
    /// `a` when it has one entry per point, else `A^T beta` (the same `f`).
    ///
    /// Sparse: `v` when `warm` holds sparse weights of as many inducing points, else
    /// `Phi^T A^T beta` (at the mode `v = Phi^T A^T g` and `beta = g`, so a converged
    /// mode converts exactly).
    fn start_in(&self, space: SolverSpace, warm: Warm) -> Vec<f64> {
        let at_beta = |beta: &[f64]| {
            let mut a = vec![0.0; self.store.len()];
            for (p, b) in self.pairs.iter().zip(beta) {
                a[p.lo] += b;
                a[p.hi] -= b;
            }
            a
        };
        match space {
            SolverSpace::Point
                if warm.a_space == SolverSpace::Point && warm.a.len() == self.store.len() =>
            {
                warm.a
            }
            SolverSpace::Point => at_beta(&warm.beta),
            SolverSpace::Sparse { .. } => {
                let lr = self
                    .low_rank
                    .as_ref()
                    .expect("the sparse factor is built before a fit");
                if matches!(warm.a_space, SolverSpace::Sparse { .. }) && warm.a.len() == lr.len() {
                    return warm.a;
                }
                let a = at_beta(&warm.beta);
                let mut v = vec![0.0; lr.len()];
                linalg::matvec_transposed(lr.phi.as_ref(), &a, &mut v);
                v
            }
            _ => warm.beta,
        }
    }

    fn install(&mut self, state: LaplaceState) {
        self.mean_weights = if state.report.space == SolverSpace::Point {
            state.a.clone()
        } else if let (SolverSpace::Sparse { .. }, Some(lr)) = (state.report.space, &self.low_rank)
        {
            // mean(x) = phi(x)^T v = k_Z(x)^T L^{-T} v: weights on the inducing points
            let m = lr.len();
            let mut wz = state.a.clone();
            for i in (0..m).rev() {
                let mut t = wz[i];
                for j in i + 1..m {
                    t -= lr.l[(j, i)] * wz[j];
                }
                wz[i] = t / lr.l[(i, i)];
            }
            let mut w = vec![0.0; self.store.len()];
            for (&p, v) in lr.pivots.iter().zip(wz) {
                w[p] = v;
            }
            w
        } else {
            let mut w = vec![0.0; self.store.len()];
            for (p, &b) in self.pairs.iter().zip(&state.beta) {
                w[p.lo] += b;
                w[p.hi] -= b;
            }
            w
        };
        self.state = Some(state);
    }

    fn not_converged(&self, r: &FitReport) -> UuplError {
        UuplError::NotConverged {
            iterations: r.iterations,
            residual: r.residual,
            tolerance: self.newton.tolerance,
        }
    }

    fn ensure_fitted(&self) -> Result<()> {
        match &self.state {
            Some(s) if !s.report.converged => Err(self.not_converged(&s.report)),
            _ => Ok(()),
        }
    }

    fn recompute_gmm_mass(&mut self) {
        let mut mass = vec![0.0; self.store.len()];
        if let Some(g) = &self.gmm {
            for c in &self.comparisons {
                mass[c.winner] += g.weight(c.level);
                mass[c.loser] += g.weight(c.level);
            }
        }
        self.gmm_mass = mass;
    }

    /// Rebuilds `C` keeping the block of the first `from` pairs.
    ///
    /// Entry `C[a, b]` (`a >= b`) is computed in one canonical order so that `C` is bitwise
    /// symmetric and identical however the model was built (incrementally or from a file).
    fn extend_c(&mut self, from: usize) {
        self.c = self.gather_c(&self.c, from);
    }

    /// `C` for the current pairs, copying the block of the first `from` pairs from `old`.
    fn gather_c(&self, old: &Mat<f64>, from: usize) -> Mat<f64> {
        let n = self.pairs.len();
        let from = from.min(old.nrows());
        let ends: Vec<(&[f64], &[f64])> = self
            .pairs
            .iter()
            .map(|p| (self.store.get(p.lo), self.store.get(p.hi)))
            .collect();
        let kernel = &self.kernel;
        let entry = |a: usize, b: usize| {
            let ((pw, pl), (qw, ql)) = (ends[b], ends[a]);
            (kernel.eval(pw, qw) - kernel.eval(pw, ql))
                - (kernel.eval(pl, qw) - kernel.eval(pl, ql))
        };
        let rows: Vec<Vec<f64>> = map_range(from, n, |k| (0..=k).map(|j| entry(k, j)).collect());
        let mut c = Mat::zeros(n, n);
        for j in 0..from {
            c.col_as_slice_mut(j)[..from].copy_from_slice(&old.col_as_slice(j)[..from]);
        }
        for (k, row) in (from..n).zip(rows) {
            for (j, v) in row.into_iter().enumerate() {
                c[(k, j)] = v;
                c[(j, k)] = v;
            }
        }
        c
    }

    // ----- prediction ----------------------------------------------------------------

    fn check_query_points(&self, what: &'static str, x: &Points<'_>) -> Result<()> {
        self.check_dims(&[(what, x.dim())])?;
        self.ensure_fitted()
    }

    fn mean_at(&self, x: &[f64]) -> f64 {
        if let Some(lr) = self.sparse_factor() {
            return lr
                .pivots
                .iter()
                .map(|&m| self.mean_weights[m] * self.kernel.eval(x, self.store.get(m)))
                .sum();
        }
        self.mean_weights
            .iter()
            .enumerate()
            .map(|(m, w)| w * self.kernel.eval(x, self.store.get(m)))
            .sum()
    }

    /// The low-rank factor the current state was fitted with (sparse space only).
    fn sparse_factor(&self) -> Option<&LowRank> {
        match self.state.as_ref()?.report.space {
            SolverSpace::Sparse { .. } => self.low_rank.as_ref(),
            _ => None,
        }
    }

    /// `G(x)` of the uncertainty-weighted GMM (1 without GMM or data).
    fn g_at(&self, x: &[f64]) -> f64 {
        match self.gmm_terms(x.len()) {
            None => 1.0,
            Some((s2, norm)) => {
                let sum: f64 = self
                    .gmm_mass
                    .iter()
                    .enumerate()
                    .map(|(m, &w)| {
                        let r2 = self.kernel.normalised_sq_dist(x, self.store.get(m));
                        w * (-r2 / s2).exp()
                    })
                    .sum();
                1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM)
            }
        }
    }

    /// `(2 s^2, normalising constant)` of the GMM's components, or `None` when `G = 1`
    /// (no GMM or no answers). The mixture is a density over the lengthscale-normalised
    /// coordinates `x_i / l_i`.
    fn gmm_terms(&self, dim: usize) -> Option<(f64, f64)> {
        let g = self.gmm.as_ref()?;
        if self.comparisons.is_empty() {
            return None;
        }
        let norm = gaussian_norm(dim, g.width()).min(crate::gmm::MAX_GMM_NORM);
        Some((2.0 * g.width() * g.width(), norm))
    }

    /// Means and `V = L^{-1} S A k_X` (pairs x n; point space: `L^{-1} R k_X`, rank x n)
    /// for a block of points.
    fn project(&self, xs: &[&[f64]]) -> (Vec<f64>, Mat<f64>) {
        let (means, v, _) = self.project_with(xs, false);
        (means, v)
    }

    /// [`project`](Self::project), and with `with_g` also `G(x)` of each point (else an
    /// empty vector); the dense solvers take `G`'s distances from the kernel's.
    fn project_with(&self, xs: &[&[f64]], with_g: bool) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let gmm = if with_g {
            self.gmm_terms(xs.first().map_or(0, |x| x.len()))
        } else {
            None
        };
        let g_of = |xs: &[&[f64]]| -> Vec<f64> {
            if with_g {
                xs.iter().map(|x| self.g_at(x)).collect()
            } else {
                Vec::new()
            }
        };
        let Some(state) = &self.state else {
            return (vec![0.0; xs.len()], Mat::zeros(0, xs.len()), g_of(xs));
        };
        if let Some(lr) = self.sparse_factor() {
            // DTC: var = k(x, x) - |U phi(x)|^2, phi(x) = L_Z^{-1} k_Z(x)
            let mut feats = Mat::<f64>::zeros(lr.len(), xs.len());
            let mut means = Vec::with_capacity(xs.len());
            for (col, x) in xs.iter().enumerate() {
                let kz = feats.col_as_slice_mut(col);
                let mut mean = 0.0;
                for (k, &p) in kz.iter_mut().zip(&lr.pivots) {
                    *k = self.kernel.eval(x, self.store.get(p));
                    mean += *k * self.mean_weights[p];
                }
                means.push(mean);
                lr.features(kz);
            }
            let v = linalg::product(state.r.as_ref(), feats.as_ref());
            return (means, v, g_of(xs));
        }
        let point = state.report.space == SolverSpace::Point;
        let mut means = Vec::with_capacity(xs.len());
        let npts = self.store.len();
        // pair space: S A k_x row by row; point space: the k_x as columns, then R K_X
        let mut v = Mat::<f64>::zeros(if point { 0 } else { self.pairs.len() }, xs.len());
        let mut kxs = Mat::<f64>::zeros(if point { npts } else { 0 }, xs.len());
        let mut kx = vec![0.0; npts];
        let mut gs = Vec::with_capacity(if with_g { xs.len() } else { 0 });
        for (col, x) in xs.iter().enumerate() {
            let mut mean = 0.0;
            match gmm {
                Some((s2, norm)) => {
                    let mut sum = 0.0;
                    for (m, k) in kx.iter_mut().enumerate() {
                        let (kv, r2) = self.kernel.eval_and_sq_dist(x, self.store.get(m));
                        *k = kv;
                        mean += kv * self.mean_weights[m];
                        sum += self.gmm_mass[m] * (-r2 / s2).exp();
                    }
                    gs.push(1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM));
                }
                None => {
                    for (m, k) in kx.iter_mut().enumerate() {
                        *k = self.kernel.eval(x, self.store.get(m));
                        mean += *k * self.mean_weights[m];
                    }
                    if with_g {
                        gs.push(1.0);
                    }
                }
            }
            means.push(mean);
            if point {
                kxs.col_as_slice_mut(col).copy_from_slice(&kx);
            } else {
                for (p, pair) in self.pairs.iter().enumerate() {
                    v[(p, col)] = state.s[p] * (kx[pair.lo] - kx[pair.hi]);
                }
            }
        }
        if point {
            v = linalg::product(state.r.as_ref(), kxs.as_ref());
        }
        linalg::solve_lower(state.l.as_ref(), v.as_mut(), Par::Seq);
        (means, v, gs)
    }

    fn predict_block(&self, xs: &[&[f64]]) -> Vec<(f64, f64, f64)> {
        let (means, v, g) = self.project_with(xs, true);
        xs.iter()
            .enumerate()
            .map(|(i, x)| {
                let col = v.col(i);
                let reduction: f64 = (0..v.nrows()).map(|c| col[c] * col[c]).sum();
                let var = (self.kernel.eval(x, x) - reduction).max(0.0);
                (means[i], var, g[i])
            })
            .collect()
    }

    /// Mean, raw variance and `G(x)` at each point of `x`.
    pub fn predict(&self, x: Points<'_>) -> Result<Prediction> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        let out = map_blocks(&rows, |b| self.predict_block(b));
        let mut p = Prediction {
            mean: Vec::with_capacity(out.len()),
            variance: Vec::new(),
            g: Vec::new(),
        };
        for (m, v, g) in out {
            p.mean.push(m);
            p.variance.push(v);
            p.g.push(g);
        }
        Ok(p)
    }

    /// Posterior mean only.
    pub fn predict_mean(&self, x: Points<'_>) -> Result<Vec<f64>> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        Ok(map_blocks(&rows, |b| {
            b.iter().map(|p| self.mean_at(p)).collect()
        }))
    }

    /// `G(x)` at each point (ones when GMM scaling is off).
    pub fn gmm_factor(&self, x: Points<'_>) -> Result<Vec<f64>> {
        self.check_query_points("x", &x)?;
        Ok((0..x.len()).map(|i| self.g_at(x.row(i))).collect())
    }

    /// Mean and full covariance (`n x n`, row major) at the points of `x`; unified
    /// (`Cov / (G G^T)`) when `unified` and GMM scaling is on. `n^2` above
    /// [`MAX_CELLS`](crate::limits::MAX_CELLS) is refused with
    /// [`UuplError::TooLarge`] before anything is allocated.
    pub fn predict_cov(&self, x: Points<'_>, unified: bool) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_query_points("x", &x)?;
        crate::limits::check_cells("predict_cov: points x points", x.len(), x.len())?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        let (means, v) = self.project(&rows);
        let g: Vec<f64> = rows
            .iter()
            .map(|r| if unified { self.g_at(r) } else { 1.0 })
            .collect();
        let n = rows.len();
        let mut cov = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let (ci, cj) = (v.col(i), v.col(j));
                let red: f64 = (0..v.nrows()).map(|c| ci[c] * cj[c]).sum();
                let val = (self.kernel.eval(rows[i], rows[j]) - red) / (g[i] * g[j]);
                cov[i * n + j] = val;
                cov[j * n + i] = val;
            }
        }
        Ok((means, cov))
    }

    /// Mean and covariance of the pair `(a, b)`.
    pub fn predict_pair(&self, a: &[f64], b: &[f64], unified: bool) -> Result<PairPrediction> {
        let pa = Points::single("xa", a)?;
        let pb = Points::single("xb", b)?;
        self.check_dims(&[("xa", pa.dim()), ("xb", pb.dim())])?;
        let mut both = a.to_vec();
        both.extend_from_slice(b);
        let (mean, cov) = self.predict_cov(Points::new(&both, a.len())?, unified)?;
        Ok(PairPrediction {
            mean: [mean[0], mean[1]],
            cov: [[cov[0], cov[1]], [cov[2], cov[3]]],
        })
    }
}

/// `C` and the Laplace state of the current mode in pair space, borrowed or built.
type PairView<'a> = (
    std::borrow::Cow<'a, Mat<f64>>,
    std::borrow::Cow<'a, LaplaceState>,
);

/// A starting point for Newton: pair-space weights, and point-space weights when the
/// previous fit iterated in point space (empty otherwise).
#[derive(Debug, Clone, Default)]
struct Warm {
    beta: Vec<f64>,
    /// The iterate of `a_space` (point or sparse weights), possibly empty.
    a: Vec<f64>,
    a_space: SolverSpace,
}

impl Warm {
    fn pair(beta: Vec<f64>) -> Self {
        Self {
            beta,
            a: Vec::new(),
            a_space: SolverSpace::Pair,
        }
    }
}

/// `(lo, hi)`: the unordered pair of a comparison's points.
fn pair_key(c: &Comparison) -> (usize, usize) {
    (c.winner.min(c.loser), c.winner.max(c.loser))
}

/// `f` over `from..to`, in parallel when the `parallel` feature is on.
fn map_range<T: Send>(from: usize, to: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        if to.saturating_sub(from) > 64 {
            return (from..to)
                .into_par_iter()
                .map(|i| {
                    linalg::clear_upper_simd();
                    f(i)
                })
                .collect();
        }
    }
    (from..to).map(f).collect()
}

/// Applies `f` to blocks of [`BLOCK`] items and concatenates, in parallel when allowed.
fn map_blocks<I: Sync, T: Send>(items: &[I], f: impl Fn(&[I]) -> Vec<T> + Sync) -> Vec<T> {
    map_blocks_of(items, BLOCK, f)
}

/// [`map_blocks`] with blocks of `block` items.
pub(crate) fn map_blocks_of<I: Sync, T: Send>(
    items: &[I],
    block: usize,
    f: impl Fn(&[I]) -> Vec<T> + Sync,
) -> Vec<T> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        if items.len() > block {
            return items
                .par_chunks(block)
                .flat_map_iter(|b| {
                    // a worker's vector registers may be dirty from faer kernels it ran
                    // (see linalg::clear_upper_simd)
                    linalg::clear_upper_simd();
                    f(b)
                })
                .collect();
        }
    }
    items.chunks(block).flat_map(f).collect()
}

impl<K: Kernel> PreferenceModel<K> {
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

    /// The Laplace approximation of the log marginal likelihood of the answers,
    /// `ln p(D | theta) ~ Psi(f_hat) - ln|I + K W| / 2` (0 before any answer).
    pub fn log_evidence(&self) -> Result<f64> {
        self.ensure_fitted()?;
        Ok(self.state.as_ref().map_or(0.0, laplace::log_evidence))
    }
}

impl<K: Kernel> PreferenceModel<K> {
    /// Gradient of [`log_evidence`](Self::log_evidence) with respect to the kernel's
    /// log-lengthscales ([`Kernel::log_lengthscales`]: one entry for an isotropic kernel,
    /// one per dimension for ARD), the implicit dependence of the mode included. Zeros
    /// before any answer.
    pub fn log_evidence_gradient(&self) -> Result<Vec<f64>> {
        Ok(self.laplace_gradients()?.0)
    }

    /// The Laplace evidence's `(d ln Z / d ln l, d ln Z / d ln v)`.
    fn laplace_gradients(&self) -> Result<(Vec<f64>, f64)> {
        self.ensure_fitted()?;
        let np = self.kernel.log_lengthscales().len();
        let Some((c, state)) = self.pair_view()? else {
            return Ok((vec![0.0; np], 0.0));
        };
        let sens = laplace::evidence_sensitivity(&self.problem_with(&c, SolverSpace::Pair), &state);
        Ok((
            self.gradient_from_sensitivity(&sens, None),
            frobenius(&sens, &c),
        ))
    }

    /// The evidence of the answers under `approximation`: Laplace (what
    /// [`log_evidence`](Self::log_evidence) gives) or EP (what the lengthscales are
    /// fitted by, see [`crate::evidence`]); 0 before any answer.
    pub fn log_evidence_with(&self, approximation: EvidenceApproximation) -> Result<f64> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .log_evidence)
    }

    /// The gradient of [`log_evidence_with`](Self::log_evidence_with) with respect to the
    /// kernel's log-lengthscales.
    pub fn log_evidence_gradient_with(
        &self,
        approximation: EvidenceApproximation,
    ) -> Result<Vec<f64>> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .gradient)
    }

    /// `d ln Z / d ln v` of [`log_evidence_with`](Self::log_evidence_with) in the
    /// kernel's prior variance `v` (every kernel value scales with `v`). What the
    /// variance fit of [`crate::evidence::VarianceFit`] follows.
    pub fn log_evidence_variance_gradient(
        &self,
        approximation: EvidenceApproximation,
    ) -> Result<f64> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .variance_slope)
    }

    /// `d ln Z / d sigma` of the EP evidence in the [`answer_noise`](Self::answer_noise)
    /// `sigma` (0 at `sigma = 0`, where the evidence is even in `sigma`). Only the EP
    /// evidence has it: the Laplace one gives an error.
    pub fn log_evidence_noise_gradient(&self, approximation: EvidenceApproximation) -> Result<f64> {
        self.evidence_and_gradient(approximation, None, None)?
            .noise_slope
            .ok_or(UuplError::InvalidParameter {
                name: "approximation",
                reason: "the answer-noise gradient is computed for the EP evidence only".into(),
            })
    }

    /// `(ln Z, d ln Z / d ln l, EP site parameters)` under `approximation`; EP starts
    /// from `warm` site parameters when given, and its gradient reads kernel values from
    /// `point_kernel` (the stored points' kernel matrix; built here when not given). The
    /// Laplace branch needs a fitted model.
    pub(crate) fn evidence_and_gradient(
        &self,
        approximation: EvidenceApproximation,
        warm: Option<&[(f64, f64)]>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Result<EvidenceWithGradient> {
        match approximation {
            EvidenceApproximation::Laplace => {
                let (gradient, variance_slope) = self.laplace_gradients()?;
                Ok(EvidenceWithGradient {
                    log_evidence: self.log_evidence()?,
                    gradient,
                    sites: Vec::new(),
                    noise_slope: None,
                    variance_slope,
                })
            }
            EvidenceApproximation::Ep => {
                if self.pairs.is_empty() {
                    let np = self.kernel.log_lengthscales().len();
                    return Ok(EvidenceWithGradient {
                        log_evidence: 0.0,
                        gradient: vec![0.0; np],
                        sites: Vec::new(),
                        noise_slope: Some(0.0),
                        variance_slope: 0.0,
                    });
                }
                if self.solver_space() == SolverSpace::Point && self.k.nrows() == self.store.len() {
                    let pairs: Vec<(usize, usize)> =
                        self.pairs.iter().map(|p| (p.lo, p.hi)).collect();
                    let e = ep::evidence_points(
                        &self.k,
                        &pairs,
                        &self.ep_sites(),
                        &self.likelihood,
                        warm,
                    )?;
                    let grad = self.gradient_from_point_sensitivity(
                        &e.sensitivity,
                        point_kernel.or(Some(&self.k)),
                    );
                    return Ok(EvidenceWithGradient {
                        log_evidence: e.log_evidence,
                        gradient: grad,
                        variance_slope: frobenius(&e.sensitivity, &self.k),
                        sites: e.sites,
                        noise_slope: Some(self.answer_noise * e.scale_slope),
                    });
                }
                let c = self.pair_matrix()?;
                let e = ep::evidence(&c, &self.ep_sites(), &self.likelihood, warm)?;
                // without the caller's kernel matrix, the stored points' one, so that the
                // gradient of every caller takes the same path (for radial kernels,
                // Kernel::radial_slope)
                let own;
                let point_kernel = match point_kernel {
                    Some(k) => k,
                    None => {
                        own = self.point_kernel();
                        &own
                    }
                };
                let grad = self.gradient_from_sensitivity(&e.sensitivity, Some(point_kernel));
                Ok(EvidenceWithGradient {
                    log_evidence: e.log_evidence,
                    gradient: grad,
                    variance_slope: frobenius(&e.sensitivity, &c),
                    sites: e.sites,
                    noise_slope: Some(self.answer_noise * e.scale_slope),
                })
            }
        }
    }

    /// Every answer as an EP site on its pair's gap `f_lo - f_hi`.
    fn ep_sites(&self) -> Vec<ep::Site> {
        let u = self.effective_levels().as_array();
        let mut sites = Vec::with_capacity(self.comparisons.len());
        for (p, pair) in self.pairs.iter().enumerate() {
            for (n, l, outcome) in pair.cells() {
                for _ in 0..n {
                    sites.push(ep::Site {
                        pair: p,
                        outcome,
                        u: u[l],
                        level: l,
                    });
                }
            }
        }
        sites
    }

    /// `d ln Z / d ln l` from a pair-space sensitivity `M` (`d ln Z = sum M_pq dC_pq`);
    /// kernel values come from `point_kernel` when given (no exponentials).
    fn gradient_from_sensitivity(
        &self,
        sens: &Mat<f64>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Vec<f64> {
        // d ln Z = sum_pq M_pq dC_pq with C = A K A^T: contract with Q = A^T M A over points
        let (npairs, npts) = (self.pairs.len(), self.store.len());
        let mut r = Mat::<f64>::zeros(npairs, npts);
        for (q, pair) in self.pairs.iter().enumerate() {
            for p in 0..npairs {
                r[(p, pair.lo)] += sens[(p, q)];
                r[(p, pair.hi)] -= sens[(p, q)];
            }
        }
        // Q = A^T R a column at a time: R's column read in order, Q's written within one
        // column (each entry sums its pairs in the same order as row by row would)
        let mut qm = Mat::<f64>::zeros(npts, npts);
        for b in 0..npts {
            let rb = r.col_as_slice(b);
            let qb = qm.col_as_slice_mut(b);
            for (p, pair) in self.pairs.iter().enumerate() {
                qb[pair.lo] += rb[p];
                qb[pair.hi] -= rb[p];
            }
        }
        self.gradient_from_point_sensitivity(&qm, point_kernel)
    }

    /// `d ln Z / d ln l` from a symmetric point-space sensitivity `Q` (`d ln Z = sum
    /// Q_ab dK_ab`; every sensitivity here is symmetric, and so is `A^T M A` of a symmetric
    /// pair-space one): each off-diagonal entry of the lower triangle counts twice.
    fn gradient_from_point_sensitivity(
        &self,
        qm: &Mat<f64>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Vec<f64> {
        let np = self.kernel.log_lengthscales().len();
        let npts = self.store.len();
        let kernel = &self.kernel;
        let radial = kernel.radial_slope(1.0, 1.0).is_some() && self.spread_is_finite();
        if let Some(k) = point_kernel.filter(|_| radial) {
            return self.radial_gradient(qm, k);
        }
        let mut grad = vec![0.0; np];
        let mut dk = vec![0.0; np];
        for b in 0..npts {
            let xb = self.store.get(b);
            // the lower triangle down its columns (reading across rows misses the cache)
            let col = qm.col_as_slice(b);
            for a in b..npts {
                let w = if a == b { col[a] } else { 2.0 * col[a] };
                if w == 0.0 {
                    continue;
                }
                dk.iter_mut().for_each(|x| *x = 0.0);
                let xa = self.store.get(a);
                match point_kernel {
                    Some(k) => kernel.gradient_from_value(xa, xb, k[(a, b)], &mut dk),
                    None => {
                        kernel.eval_with_gradient(xa, xb, &mut dk);
                    }
                }
                for (g, d) in grad.iter_mut().zip(&dk) {
                    *g += w * d;
                }
            }
        }
        grad
    }

    /// Whether every squared coordinate spread of the stored points, in lengthscales, is
    /// finite, so that [`radial_gradient`](Self::radial_gradient)'s sums of
    /// `s_ab (x_aj - x_bj)^2` cannot meet `0 * inf` (points some 1e154 lengthscales
    /// apart take the per-entry path, whose kernel gradients are 0 there).
    fn spread_is_finite(&self) -> bool {
        let theta = self.kernel.log_lengthscales();
        let n = self.store.len();
        (0..self.store.dim).all(|j| {
            let column = (0..n).map(|a| self.store.get(a)[j]);
            let (lo, hi, sum) = column.fold(
                (f64::INFINITY, f64::NEG_INFINITY, 0.0),
                |(lo, hi, sum), x| (lo.min(x), hi.max(x), sum + x),
            );
            let spread = hi - lo;
            let w = (-2.0 * theta[if theta.len() == 1 { 0 } else { j }]).exp();
            n == 0 || (sum.is_finite() && (spread * spread * w).is_finite())
        })
    }

    /// [`gradient_from_point_sensitivity`](Self::gradient_from_point_sensitivity) for a
    /// kernel with a [`Kernel::radial_slope`], from its matrix `k` of the stored points:
    /// `d ln Z / d ln l_j = sum_ab Q_ab s_ab (x_aj - x_bj)^2 / l_j^2`, one column of the
    /// lower triangle at a time over coordinates stored by dimension (centred, so that
    /// the squared differences lose nothing to large offsets).
    fn radial_gradient(&self, qm: &Mat<f64>, k: &Mat<f64>) -> Vec<f64> {
        let kernel = &self.kernel;
        let theta = kernel.log_lengthscales();
        let npts = self.store.len();
        let d = self.store.dim;
        let inv_l2: Vec<f64> = (0..d)
            .map(|j| (-2.0 * theta[if theta.len() == 1 { 0 } else { j }]).exp())
            .collect();
        let coords: Vec<Vec<f64>> = (0..d)
            .map(|j| {
                let col: Vec<f64> = (0..npts).map(|a| self.store.get(a)[j]).collect();
                let mean = col.iter().sum::<f64>() / npts.max(1) as f64;
                col.iter().map(|x| x - mean).collect()
            })
            .collect();
        let mut acc = vec![0.0; d];
        let mut r2 = vec![0.0; npts];
        let mut c = vec![0.0; npts];
        for b in 0..npts {
            let rows = b + 1..npts;
            let r2 = &mut r2[rows.clone()];
            r2.iter_mut().for_each(|x| *x = 0.0);
            for (xs, w) in coords.iter().zip(&inv_l2) {
                let xb = xs[b];
                for (r, xa) in r2.iter_mut().zip(&xs[rows.clone()]) {
                    *r += (xa - xb) * (xa - xb) * w;
                }
            }
            let (q, kb) = (
                &qm.col_as_slice(b)[rows.clone()],
                &k.col_as_slice(b)[rows.clone()],
            );
            let c = &mut c[rows.clone()];
            for (((ci, qi), ki), ri) in c.iter_mut().zip(q).zip(kb).zip(r2.iter()) {
                // each off-diagonal entry of the symmetric Q counts twice
                *ci = 2.0 * qi * kernel.radial_slope(*ki, *ri).unwrap_or(0.0);
            }
            for (xs, a) in coords.iter().zip(acc.iter_mut()) {
                let xb = xs[b];
                // four running sums, so that the additions do not wait on each other
                let mut lanes = [0.0; 4];
                let xa = &xs[rows.clone()];
                let (cc, xc) = (c.chunks_exact(4), xa.chunks_exact(4));
                let (cr, xr) = (cc.remainder(), xc.remainder());
                for (c4, x4) in cc.zip(xc) {
                    for l in 0..4 {
                        lanes[l] += c4[l] * (x4[l] - xb) * (x4[l] - xb);
                    }
                }
                for (ci, xi) in cr.iter().zip(xr) {
                    lanes[0] += ci * (xi - xb) * (xi - xb);
                }
                *a += (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
            }
        }
        let per_dim: Vec<f64> = acc.iter().zip(&inv_l2).map(|(a, w)| a * w).collect();
        if theta.len() == 1 {
            vec![per_dim.iter().sum()]
        } else {
            per_dim
        }
    }

    /// `d ln Z / d ln s` for a common factor `s` on all four scales `u_l` (Chu &
    /// Ghahramani's noise level, `u = sqrt(2) sigma`). Scaling every `u` by `s` is the same
    /// model as scaling `K` by `1 / s^2`, so this is the kernel-variance derivative with
    /// `dC = -2 C`. 0 before any answer.
    pub fn log_evidence_scale_derivative(&self) -> Result<f64> {
        self.ensure_fitted()?;
        let Some((c, state)) = self.pair_view()? else {
            return Ok(0.0);
        };
        let sens = laplace::evidence_sensitivity(&self.problem_with(&c, SolverSpace::Pair), &state);
        let n = self.pairs.len();
        Ok((0..n)
            .map(|j| (0..n).map(|i| -2.0 * sens[(i, j)] * c[(i, j)]).sum::<f64>())
            .sum())
    }
}

#[cfg(feature = "serde")]
mod file;
mod query;
pub use query::REPEAT_RADIUS;

#[cfg(feature = "serde")]
pub use file::{MODEL_FORMAT, MODEL_VERSION};
