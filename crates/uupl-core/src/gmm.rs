//! The uncertainty-weighted Gaussian mixture (paper Sec. III-C, Eq. 12-14).
//!
//! `G(x) = 1 + sum_i sum_{k=1,2} w(l_i) N(x; x_i^(k), s^2 I)` over every answered
//! comparison `i` and both of its points, with normalised `d`-dimensional densities and
//! weights `w_1 > w_2 > w_3 > w_4 > 0` (a confident answer shrinks the variance more).
//! Distances and densities are in the kernel's lengthscale-normalised coordinates
//! `x_i / l_i` ([`Kernel::normalised_sq_dist`](crate::Kernel::normalised_sq_dist)), so
//! the width `s` is in lengthscales and `G` does not depend on the units of the inputs.
//! The unified moments are `Var'(x) = Var(x) / G(x)^2` and
//! `Cov'(x_a, x_b) = Cov(x_a, x_b) / (G(x_a) G(x_b))`.

use crate::error::{check_positive, Result, UuplError};
use crate::levels::Level;

/// Default weights `w_1..w_4`.
pub const DEFAULT_GMM_WEIGHTS: [f64; 4] = [1.0, 0.8, 0.5, 0.3];
/// Default width `s` of each mixture component, in lengthscales (the prototype of
/// `paper-notes.md` used 0.63 with a unit lengthscale).
pub const DEFAULT_GMM_WIDTH: f64 = 0.63;
/// The widths `s` a [`GmmScaling`] takes, in lengthscales: a component narrower than a
/// thousandth of a lengthscale is a spike no prediction point meets, one wider than a
/// thousand lengthscales a constant (and their normalising constants leave the range of
/// `f64` within a few dimensions).
pub const GMM_WIDTH_RANGE: (f64, f64) = (1e-3, 1e3);
/// Largest normalising constant `(2 pi s^2)^(-d/2)` of a component: above it (narrow
/// components in many dimensions) the density is capped, and so is `G - 1`, so that `G` stays finite.
/// No width in [`GMM_WIDTH_RANGE`] reaches it below 115 dimensions.
pub const MAX_GMM_NORM: f64 = 1e300;

/// Parameters of the uncertainty-weighted GMM scaling of the predictive variance.
///
/// ```
/// use uupl_core::{GmmScaling, Level};
/// let g = GmmScaling::default();
/// assert_eq!(g.weight(Level::VeryConfident), 1.0);
/// assert!(GmmScaling::new([1.0, 1.0, 0.5, 0.1], 0.5).is_err()); // weights must decrease
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GmmScaling {
    weights: [f64; 4],
    width: f64,
}

impl Default for GmmScaling {
    /// Weights [`DEFAULT_GMM_WEIGHTS`], width [`DEFAULT_GMM_WIDTH`].
    fn default() -> Self {
        Self {
            weights: DEFAULT_GMM_WEIGHTS,
            width: DEFAULT_GMM_WIDTH,
        }
    }
}

impl GmmScaling {
    /// Weights `w_1 > w_2 > w_3 > w_4 > 0` and width `s` in [`GMM_WIDTH_RANGE`]
    /// (lengthscales).
    pub fn new(weights: [f64; 4], width: f64) -> Result<Self> {
        let g = Self { weights, width };
        g.validate()?;
        Ok(g)
    }

    pub(crate) fn validate(&self) -> Result<()> {
        check_positive("gmm width", self.width)?;
        let (lo, hi) = GMM_WIDTH_RANGE;
        if !(lo..=hi).contains(&self.width) {
            return Err(UuplError::InvalidParameter {
                name: "gmm width",
                reason: format!(
                    "must lie in {lo:e}..={hi:e} lengthscales, got {:e}",
                    self.width
                ),
            });
        }
        let w = self.weights;
        if !(w.iter().all(|x| x.is_finite()) && w[3] > 0.0 && w.windows(2).all(|p| p[0] > p[1])) {
            return Err(UuplError::InvalidParameter {
                name: "gmm weights",
                reason: format!("need w1 > w2 > w3 > w4 > 0, got {w:?}"),
            });
        }
        Ok(())
    }

    /// Weight of an answer at `level`.
    #[must_use]
    pub fn weight(&self, level: Level) -> f64 {
        self.weights[level.index()]
    }

    /// All four weights.
    #[must_use]
    pub fn weights(&self) -> [f64; 4] {
        self.weights
    }

    /// Component width `s`.
    #[must_use]
    pub fn width(&self) -> f64 {
        self.width
    }
}
