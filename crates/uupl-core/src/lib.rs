//! # uupl-core
//!
//! Uncertainty-unified preference learning (UUPL, RSS 2025): a Gaussian-process reward
//! model learned from pairwise comparisons that carry the person's confidence.
//!
//! | piece | paper | here |
//! |---|---|---|
//! | confidence levels and probit scales `Phi((f_w - f_l) / u_l)` | Eq. 1, 5 | [`Level`], [`UncertaintyLevels`] |
//! | answer likelihoods: the paper's probit, logistic (Bradley-Terry), ties | Eq. 1, 5 | [`likelihood`], [`AnyLikelihood`] |
//! | level design from the `Delta f_Lap(u)` curve | Sec. III-C, Fig. 4 | [`LevelDesign`], [`GapCurve`] |
//! | user calibration | Algorithm 1 | [`calibrate()`] |
//! | RBF kernel (isotropic or ARD) | Sec. III-B | [`Rbf`], [`Kernel`] |
//! | Laplace posterior (Newton in pair space, decrement-checked) | Eq. 7-11 | [`PreferenceModel`], [`laplace`] |
//! | uncertainty-weighted GMM | Eq. 12-14 | [`GmmScaling`] |
//! | information-gain queries | Eq. 15-18 | [`acquisition`], [`PreferenceModel::next_query`] |
//! | adaptive query count (variance drop) | Sec. IV-C | [`AdaptiveStop`] |
//!
//! The controller loop a robot would run:
//!
//! ```
//! use uupl_core::{Level, PreferenceModel, Points, Rbf, UncertaintyLevels};
//!
//! let kernel = Rbf::from_gamma(0.5)?;
//! let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
//! let bounds = [(-5.0, 5.0), (-5.0, 5.0)];
//! let reward = |x: &[f64]| -(x[0] - 1.0).powi(2) - x[1].powi(2); // the person's taste
//! for step in 0..10 {
//!     let (a, b) = model.next_query(&bounds, step)?;
//!     let (ra, rb) = (reward(&a), reward(&b));
//!     let level = if (ra - rb).abs() > 5.0 { Level::VeryConfident } else { Level::Uncertain };
//!     let (winner, loser) = if ra >= rb { (&a, &b) } else { (&b, &a) };
//!     model.add(winner, loser, level)?;
//! }
//! let p = model.predict(Points::new(&[1.0, 0.0, -4.0, 4.0], 2)?)?;
//! assert!(p.mean[0] > p.mean[1]);
//! # Ok::<(), uupl_core::UuplError>(())
//! ```
//!
//! Numerics: `ln Phi` and the inverse Mills ratio are computed stably far into the left
//! tail ([`normal`]); the posterior never inverts the kernel matrix and needs no jitter,
//! even when a pair is compared many times or answers contradict each other (all answers
//! about one pair form one likelihood term); the only dense factorisation is the Cholesky
//! of `B = I + S A K A^T S` over the distinct pairs, whose eigenvalues are at least 1. A
//! fit counts as converged only when the Newton decrement (the distance from the exact
//! mode in posterior standard deviations) is below the tolerance, and a call that fails
//! leaves the model as it was. Scales `u` must lie within [`SCALE_RANGE`] prior standard
//! deviations of the kernel.
#![warn(missing_docs)]
// Index loops mirror the formulas (C[k, j], u_l, q_l) and are clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod acquisition;
pub mod answer;
pub mod calibrate;
mod ep;
mod error;
pub mod gmm;
pub mod hyperparameters;
pub mod inducing;
pub mod kernel;
pub mod laplace;
pub mod levels;
pub mod likelihood;
pub mod limits;
mod linalg;
mod model;
pub mod normal;
pub mod params;
mod points;
pub mod population;
pub mod space;
pub mod stopping;
mod vexp;

pub use acquisition::{
    expected_best_utility, information_gain, AcquisitionScale, QueryGoal, QueryOptions,
};
pub use answer::{Answer, Outcome};
pub use calibrate::{
    calibrate, calibrate_graded, Calibration, CalibrationReport, GradedCalibration,
    GRADED_CALIBRATION_PRIOR_SD,
};
pub use error::{Result, UuplError};
pub use gmm::GmmScaling;
pub use hyperparameters::{
    EvidenceApproximation, FitSchedule, HyperparameterOptions, HyperparameterReport,
    LengthscalePrior, NoiseFit, NoisePrior, VarianceFit, VariancePrior, HEDGE_CENTRE, HEDGE_STEPS,
    NOISE_MAX, VARIANCE_LOG_RANGE,
};
pub use kernel::{AnyKernel, Kernel, Lengthscales, Matern, Mixed, Nu, Pinned, Rbf, RbfScales};
pub use laplace::{FitReport, NewtonOptions, SolverSpace, MAX_DENSE_DIM};
pub use levels::{
    check_answer_noise, delta_f_lap, scale_bounds, Branch, GapCurve, Level, LevelDesign,
    UncertaintyLevels, SCALE_RANGE,
};
pub use likelihood::{AnyLikelihood, Graded, Likelihood, Logistic, OrderedProbit, Probit};
pub use limits::MAX_CELLS;
pub use model::best::{
    Best, BestGoal, BEST_COMPETITORS, BEST_ENUMERATE, BEST_SAMPLES, BEST_SCREEN, BEST_STARTS,
    LOWER_BOUND_Z,
};
#[cfg(feature = "serde")]
pub use model::file::{MODEL_FORMAT, MODEL_VERSION};
pub use model::query::REPEAT_RADIUS;
pub use model::MAX_SPARSE_CELLS;
pub use model::{
    Comparison, PairPrediction, Prediction, PreferenceModel, EP_WORK_LIMIT, MAX_ANSWERS,
    SCHEDULED_EP_WORK_LIMIT,
};
pub use params::{AnswerNoise, ModelParams, ValidModelParams};
pub use points::{check_bounds, Points, BOUNDS_TOLERANCE_ULPS};
pub use population::{
    Population, PopulationKernel, PopulationOptions, PopulationReport, PopulationSummary,
};
pub use space::{Feature, FeatureKind, Space, Value};
pub use stopping::AdaptiveStop;
