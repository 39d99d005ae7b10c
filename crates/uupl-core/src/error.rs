//! The one error type of `uupl-core`.

use thiserror::Error;

/// Everything that can go wrong in `uupl-core`.
///
/// Variants carry the offending values as fields so callers (and the Python bindings) can
/// report them precisely. No function of this crate panics on bad input; it returns one of
/// these instead.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum UuplError {
    /// A coordinate or value is NaN or infinite.
    #[error("{what} contains a non-finite value ({value}) at index {index}")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Flat index of the bad entry.
        index: usize,
        /// The bad value.
        value: f64,
    },
    /// A point or array has the wrong number of dimensions / entries.
    #[error("{what} has dimension {got}, expected {expected}")]
    DimensionMismatch {
        /// Which argument.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Length that was given.
        got: usize,
    },
    /// Two batch arguments disagree in their number of rows.
    #[error("{what} has {got} rows but {other} has {expected}")]
    LengthMismatch {
        /// Which argument.
        what: &'static str,
        /// Its number of rows.
        got: usize,
        /// The argument it must match.
        other: &'static str,
        /// That argument's number of rows.
        expected: usize,
    },
    /// A confidence level outside `1..=4`.
    #[error(
        "confidence level must be 1, 2, 3 or 4 (very confident .. very uncertain), got {level}"
    )]
    InvalidLevel {
        /// The level that was given.
        level: i64,
    },
    /// A comparison of a point with itself.
    #[error("comparison {index} compares a point with itself (winner and loser are identical)")]
    SelfComparison {
        /// Index of the comparison in the batch.
        index: usize,
    },
    /// A hyperparameter that must be positive and finite is not.
    #[error("{name} must be positive and finite, got {value}")]
    NonPositive {
        /// Parameter name.
        name: &'static str,
        /// The value that was given.
        value: f64,
    },
    /// A parameter violates a documented constraint.
    #[error("invalid {name}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Box bounds with `lo >= hi` (or non-finite, or too wide) in some dimension.
    #[error(
        "bounds for dimension {dim} are invalid: lo = {lo:?}, hi = {hi:?} (need finite lo < hi with a finite width)"
    )]
    InvalidBounds {
        /// The dimension.
        dim: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// An empty input where at least one entry is needed.
    #[error("{what} is empty")]
    Empty {
        /// Which argument.
        what: &'static str,
    },
    /// A serialized model of a format version this build does not know.
    #[error("unknown {format} format version {found} (this build reads version {supported})")]
    UnknownVersion {
        /// The format name.
        format: &'static str,
        /// Version found in the input.
        found: u64,
        /// Version this build reads.
        supported: u64,
    },
    /// The input is not a valid serialized model.
    #[error("cannot read serialized model: {0}")]
    Format(String),
    /// Newton's method on the Laplace mode did not converge.
    #[error("Laplace mode did not converge after {iterations} Newton iterations (residual {residual:e}, tolerance {tolerance:e})")]
    NotConverged {
        /// Iterations performed.
        iterations: usize,
        /// Final residual `max |alpha - r|`.
        residual: f64,
        /// Tolerance that was asked for.
        tolerance: f64,
    },
    /// The data would need more memory than the model holds (checked before allocating).
    #[error("{what}: {size} exceeds the limit of {limit} ({reason})")]
    TooLarge {
        /// What was counted.
        what: &'static str,
        /// How many there would be.
        size: usize,
        /// The most the model holds.
        limit: usize,
        /// Why the limit exists.
        reason: &'static str,
    },
    /// A feature of a [`Space`](crate::Space) declared wrongly: an empty name, bounds out of
    /// order, fewer than two choices, a name used twice, labels that do not match the
    /// choices, ...
    #[error("feature {feature:?}: {reason}")]
    InvalidFeature {
        /// The feature's name.
        feature: String,
        /// What is wrong with its declaration.
        reason: String,
    },
    /// A value that is not one of its feature's values: outside the bounds, not a whole
    /// number, not one of the choices.
    #[error("{what}: feature {feature:?} {reason}")]
    OutsideSpace {
        /// Which point (`"winner"`, `"X[3]"`, ...).
        what: String,
        /// The feature's name.
        feature: String,
        /// Which values the feature takes, and what was given.
        reason: String,
    },
    /// A point of an answer outside the model's bounds (a model with bounds and no typed
    /// space; a space refuses its own with [`UuplError::OutsideSpace`]). Only answers are
    /// checked: predictions, [`best`](crate::PreferenceModel::best) among candidates and
    /// the information scores take any finite point.
    #[error(
        "{what}: feature {feature} is {value:?}, outside the model's bounds [{lo:?}, {hi:?}] \
         (answers must lie in the bounds)"
    )]
    OutsideBounds {
        /// Which point (`"winner"`, `"losers[3]"`, ...).
        what: String,
        /// The feature's index (0-based).
        feature: usize,
        /// The value that was given.
        value: f64,
        /// The feature's lower bound.
        lo: f64,
        /// The feature's upper bound.
        hi: f64,
    },
    /// A value of the wrong kind for its feature: a number for a categorical feature, a
    /// choice for a continuous one, a boolean for a number (the Python bindings raise a
    /// `TypeError`).
    #[error("{what}: feature {feature:?} takes {expected}, got {got}")]
    FeatureType {
        /// Which point.
        what: String,
        /// The feature's name.
        feature: String,
        /// The kind of value the feature takes.
        expected: String,
        /// What was given.
        got: String,
    },
    /// A root finder or optimiser could not bracket / find a solution.
    #[error("{what}: {reason}")]
    Numerical {
        /// Which computation.
        what: &'static str,
        /// What happened.
        reason: String,
    },
}

/// `Result` with [`UuplError`].
pub type Result<T> = std::result::Result<T, UuplError>;

/// Checks that every value of `xs` is finite.
pub(crate) fn check_finite(what: &'static str, xs: &[f64]) -> Result<()> {
    match xs.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(UuplError::NonFinite {
            what,
            index,
            value: xs[index],
        }),
        None => Ok(()),
    }
}

/// Checks that `value` is positive and finite.
pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(UuplError::NonPositive { name, value })
    }
}
