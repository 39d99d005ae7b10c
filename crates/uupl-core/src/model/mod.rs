//! [`PreferenceModel`]: the UUPL reward model a controller talks to, one file per job.
//!
//! | file | job |
//! |---|---|
//! | `mod.rs` | the model's data, its accessors and the helpers every part shares |
//! | `build.rs` | configuration: constructors, builders, setters and their checks |
//! | `answers.rs` | adding answers: the dimension rule, the point store, pairs and counts |
//! | `matrices.rs` | the kernel in the space Newton runs in (pair `C`, point `K`, sparse `Phi`) |
//! | `fit.rs` | the Newton driver: warm starts, restarts, atomic updates |
//! | `predict.rs` | the posterior at new points: means, variances, the GMM factor |
//! | `query.rs` | the next question: acquisition goals over candidates and the box search |
//! | `typed.rs` | a typed space: its points' checks and the search of its lattice and choices |
//! | `best.rs` | the best point: the argmax of the posterior mean or of a lower bound, and the probability that it is the best |
//! | `hyperparameters/` | the evidence, its gradients, the fitter and the lengthscale hypotheses |
//! | `population.rs` | the population prior: the pooled fit, its summary, a new participant's model and its deviation |
//! | `file.rs` | the versioned JSON file |
//!
//! Options the model holds ([`crate::hyperparameters`], [`crate::acquisition`],
//! [`crate::laplace`]) are leaves: they take plain facts, never the model.

use std::collections::HashMap;

use faer::{Mat, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::acquisition::{AcquisitionScale, QueryOptions};
use crate::ep;
use crate::error::{Result, UuplError};
use crate::gmm::GmmScaling;
use crate::hyperparameters::{
    EvidenceApproximation, HyperparameterOptions, HyperparameterReport, NoiseFit,
};
use crate::inducing::LowRank;
use crate::kernel::{Kernel, Rbf};
use crate::laplace::{self, FitReport, LaplaceState, NewtonOptions, Problem, SolverSpace};
use crate::levels::{check_answer_noise, Level, UncertaintyLevels};
use crate::likelihood::{AnyLikelihood, Likelihood, Outcome, PairAnswers};
use crate::linalg;
use crate::normal::gaussian_norm;
use crate::points::{check_bounds, outside_bounds, same_point, PointStore, Points};
use crate::space::Space;

mod answers;
pub(crate) mod best;
mod build;
pub(crate) mod file;
mod fit;
mod goals;
mod hyperparameters;
mod matrices;
mod population;
mod predict;
pub(crate) mod query;
mod typed;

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

impl Comparison {
    /// The answer about the ordered pair `(winner, loser)`: `winner` preferred, or (for a
    /// tie) no preference between the two.
    #[must_use]
    pub fn answer(&self) -> crate::Answer {
        if self.tie {
            crate::Answer::no_preference(self.level)
        } else {
            crate::Answer::first(self.level)
        }
    }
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
    /// The typed feature space, if the model has one ([`with_space`](Self::with_space)):
    /// its points are the space's coordinates, and every call refuses any other point.
    space: Option<Space>,
    /// When and how the lengthscales are fitted.
    evidence: HyperparameterOptions,
    /// The latest hyperparameter fit.
    hyperparameter_report: Option<HyperparameterReport>,
    /// Why the latest scheduled fit did not run, if it did not.
    scheduled_fit_error: Option<String>,
    /// Level scales by group, for a model that pools people with different levels (a
    /// population's pooled model); `None` everywhere else. Not stored in model files.
    pub(crate) pair_levels: Option<std::sync::Arc<PairLevels>>,
}

/// The level scales of each group of answers in a pooled model: a pair whose winner has
/// coordinate `coordinate` equal to `g` reads `scales[g]` instead of the model's levels
/// (every pair of a population's pooled model lies within one person, whose index is its
/// points' last coordinate).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PairLevels {
    /// The coordinate that holds the group index.
    pub coordinate: usize,
    /// Each group's effective scales (answer noise included).
    pub scales: Vec<[f64; 4]>,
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

    /// The answer likelihood.
    pub fn likelihood(&self) -> AnyLikelihood {
        self.likelihood
    }

    /// The box of the inputs, if set.
    pub fn bounds(&self) -> Option<&[(f64, f64)]> {
        self.bounds.as_deref()
    }

    /// The typed feature space, if the model has one.
    pub fn space(&self) -> Option<&Space> {
        self.space.as_ref()
    }

    /// Hyperparameter-learning settings.
    pub fn hyperparameter_options(&self) -> HyperparameterOptions {
        self.evidence
    }

    /// Dimension of the feature space, once known: the model learns it once, from its
    /// bounds, its space, an ARD kernel or its first answer, and refuses points of any
    /// other dimension in every call (the one dimension rule).
    pub fn dim(&self) -> Option<usize> {
        (self.store.dim > 0)
            .then_some(self.store.dim)
            .or_else(|| self.kernel.dim())
            .or_else(|| self.bounds.as_ref().map(Vec::len))
            .or_else(|| self.space.as_ref().map(Space::dim))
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

    /// The facts of the answers the hyperparameter options decide by ([`AnswerFacts`](crate::hyperparameters::AnswerFacts)).
    #[must_use]
    pub fn answer_facts(&self) -> crate::hyperparameters::AnswerFacts {
        crate::hyperparameters::AnswerFacts {
            fixes_scale: self.likelihood.fixes_scale(),
            points: self.store.len(),
            pairs: self.pairs.len(),
        }
    }

    /// The latest hyperparameter fit, if any.
    pub fn hyperparameter_report(&self) -> Option<&HyperparameterReport> {
        self.hyperparameter_report.as_ref()
    }

    /// Why the latest scheduled hyperparameter fit (after [`add`](Self::add) with a
    /// fitting schedule) did not run or failed, or `None` if it succeeded. Such a fit
    /// keeps the answers and the previous kernel; the scheduled ones are skipped above
    /// [`SCHEDULED_EP_WORK_LIMIT`], where one would take seconds on every answer.
    pub fn scheduled_fit_error(&self) -> Option<&str> {
        self.scheduled_fit_error.as_deref()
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
}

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
