//! Covariance functions (the GP prior, paper Sec. III-B "Kernel").

use crate::error::{check_finite, check_positive, Result, UuplError};

/// A stationary covariance function `k(x, y)` between points of `R^d`.
///
/// Implementations must be symmetric bit for bit (`eval(a, b) == eval(b, a)`) so that
/// incremental and from-scratch builds of the same model agree exactly.
pub trait Kernel: Clone + Send + Sync + std::fmt::Debug {
    /// `k(a, b)`. Both slices have the same length.
    fn eval(&self, a: &[f64], b: &[f64]) -> f64;

    /// The prior variance `k(x, x)` (constant for a stationary kernel).
    fn variance(&self) -> f64;

    /// Dimension fixed by the kernel (per-dimension lengthscales), or `None` if any works.
    fn dim(&self) -> Option<usize>;

    /// Kernel correlation `k(x, y) / variance` of two points at squared distance `sq_dist`
    /// along the diagonal direction `(1, ..., 1) / sqrt(d)`. The level design uses it to
    /// place its reference pair.
    fn correlation_at(&self, sq_dist: f64) -> f64;

    /// Checks the hyperparameters (used after deserialization).
    fn validate(&self) -> Result<()>;
}

/// How an [`Rbf`] kernel scales distances.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum RbfScales {
    /// One `gamma` for every dimension: `exp(-gamma ||x - y||^2)`.
    Isotropic(f64),
    /// One `gamma_i` per dimension (ARD): `exp(-sum_i gamma_i (x_i - y_i)^2)`.
    Ard(Vec<f64>),
}

/// The radial basis function kernel `k(x, y) = v exp(-gamma ||x - y||^2)`.
///
/// `gamma = 1 / (2 l^2)` for a lengthscale `l`. With [`RbfScales::Ard`] every dimension has
/// its own `gamma_i`. The paper uses `v = 1`.
///
/// ```
/// use uupl_core::{Kernel, Rbf};
/// let k = Rbf::from_gamma(0.5)?.with_variance(2.0)?;
/// assert!((k.eval(&[0.0, 0.0], &[1.0, 1.0]) - 2.0 * (-1.0f64).exp()).abs() < 1e-15);
/// let l = Rbf::from_lengthscale(1.0)?; // gamma = 0.5
/// assert_eq!(l.eval(&[0.0], &[1.0]), k.eval(&[0.0], &[1.0]) / 2.0);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Rbf {
    variance: f64,
    scales: RbfScales,
}

impl Rbf {
    /// Isotropic kernel with `gamma > 0` and variance 1.
    pub fn from_gamma(gamma: f64) -> Result<Self> {
        check_positive("gamma", gamma)?;
        Ok(Self {
            variance: 1.0,
            scales: RbfScales::Isotropic(gamma),
        })
    }

    /// Isotropic kernel with lengthscale `l > 0` (`gamma = 1 / (2 l^2)`) and variance 1.
    pub fn from_lengthscale(lengthscale: f64) -> Result<Self> {
        check_positive("lengthscale", lengthscale)?;
        Self::from_gamma(0.5 / (lengthscale * lengthscale))
    }

    /// ARD kernel with one `gamma_i > 0` per dimension and variance 1.
    pub fn ard_from_gammas(gammas: &[f64]) -> Result<Self> {
        if gammas.is_empty() {
            return Err(UuplError::Empty { what: "gammas" });
        }
        for &g in gammas {
            check_positive("gamma", g)?;
        }
        Ok(Self {
            variance: 1.0,
            scales: RbfScales::Ard(gammas.to_vec()),
        })
    }

    /// ARD kernel with one lengthscale `l_i > 0` per dimension and variance 1.
    pub fn ard_from_lengthscales(lengthscales: &[f64]) -> Result<Self> {
        for &l in lengthscales {
            check_positive("lengthscale", l)?;
        }
        let g: Vec<f64> = lengthscales.iter().map(|l| 0.5 / (l * l)).collect();
        Self::ard_from_gammas(&g)
    }

    /// Sets the prior variance `v > 0`.
    pub fn with_variance(mut self, variance: f64) -> Result<Self> {
        check_positive("variance", variance)?;
        self.variance = variance;
        Ok(self)
    }

    /// The distance scaling.
    #[must_use]
    pub fn scales(&self) -> &RbfScales {
        &self.scales
    }

    /// Per-dimension `gamma`s for dimension `d` (the isotropic value repeated).
    #[must_use]
    pub fn gammas(&self, d: usize) -> Vec<f64> {
        match &self.scales {
            RbfScales::Isotropic(g) => vec![*g; d],
            RbfScales::Ard(g) => g.clone(),
        }
    }

    /// Scaled squared distance `sum_i gamma_i (a_i - b_i)^2`.
    #[inline]
    fn scaled_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        match &self.scales {
            RbfScales::Isotropic(g) => {
                g * a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>()
            }
            RbfScales::Ard(gs) => a
                .iter()
                .zip(b)
                .zip(gs)
                .map(|((x, y), g)| g * (x - y) * (x - y))
                .sum(),
        }
    }
}

impl Kernel for Rbf {
    #[inline]
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.variance * (-self.scaled_sq_dist(a, b)).exp()
    }

    fn variance(&self) -> f64 {
        self.variance
    }

    fn dim(&self) -> Option<usize> {
        match &self.scales {
            RbfScales::Isotropic(_) => None,
            RbfScales::Ard(g) => Some(g.len()),
        }
    }

    fn correlation_at(&self, sq_dist: f64) -> f64 {
        let mean_gamma = match &self.scales {
            RbfScales::Isotropic(g) => *g,
            RbfScales::Ard(g) => g.iter().sum::<f64>() / g.len() as f64,
        };
        (-mean_gamma * sq_dist).exp()
    }

    fn validate(&self) -> Result<()> {
        check_positive("variance", self.variance)?;
        match &self.scales {
            RbfScales::Isotropic(g) => check_positive("gamma", *g),
            RbfScales::Ard(gs) => {
                if gs.is_empty() {
                    return Err(UuplError::Empty { what: "gammas" });
                }
                check_finite("gammas", gs)?;
                gs.iter().try_for_each(|&g| check_positive("gamma", g))
            }
        }
    }
}

/// A kernel pinned to zero at a reference point `x0` (Biyik et al. 2024):
/// `k_0(x, y) = k(x, y) - k(x, x0) k(y, x0) / k(x0, x0)`.
///
/// The GP under `k_0` is the GP under `k` conditioned on `f(x0) = 0`, which removes the
/// shift invariance of preference data; the prior variance is 0 at `x0`. The level design
/// ([`Kernel::correlation_at`], [`Kernel::variance`]) uses the unpinned kernel.
///
/// ```
/// use uupl_core::{Kernel, Pinned, Rbf};
/// let k = Pinned::new(Rbf::from_gamma(0.5)?, vec![0.0, 0.0])?;
/// assert_eq!(k.eval(&[0.0, 0.0], &[0.0, 0.0]), 0.0);
/// assert!(k.eval(&[3.0, 3.0], &[3.0, 3.0]) > 0.99);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Pinned<K> {
    inner: K,
    x0: Vec<f64>,
}

impl<K: Kernel> Pinned<K> {
    /// Pins `inner` at `x0` (finite, of the kernel's dimension if it fixes one).
    pub fn new(inner: K, x0: Vec<f64>) -> Result<Self> {
        let k = Self { inner, x0 };
        k.validate()?;
        Ok(k)
    }

    /// The reference point.
    #[must_use]
    pub fn x0(&self) -> &[f64] {
        &self.x0
    }

    /// The unpinned kernel.
    #[must_use]
    pub fn inner(&self) -> &K {
        &self.inner
    }
}

impl<K: Kernel> Kernel for Pinned<K> {
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let k00 = self.inner.eval(&self.x0, &self.x0);
        self.inner.eval(a, b) - self.inner.eval(a, &self.x0) * self.inner.eval(b, &self.x0) / k00
    }

    fn variance(&self) -> f64 {
        self.inner.variance()
    }

    fn dim(&self) -> Option<usize> {
        Some(self.x0.len())
    }

    fn correlation_at(&self, sq_dist: f64) -> f64 {
        self.inner.correlation_at(sq_dist)
    }

    fn validate(&self) -> Result<()> {
        self.inner.validate()?;
        if self.x0.is_empty() {
            return Err(UuplError::Empty { what: "x0" });
        }
        check_finite("x0", &self.x0)?;
        if let Some(d) = self.inner.dim() {
            if d != self.x0.len() {
                return Err(UuplError::DimensionMismatch {
                    what: "x0",
                    expected: d,
                    got: self.x0.len(),
                });
            }
        }
        Ok(())
    }
}

/// Contract every kernel must satisfy; call it from each kernel's tests.
#[cfg(test)]
pub(crate) fn check_kernel_contract<K: Kernel>(k: &K, d: usize) {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let pts: Vec<Vec<f64>> = (0..12)
        .map(|_| (0..d).map(|_| rng.random_range(-2.0..2.0)).collect())
        .collect();
    for a in &pts {
        assert!(
            k.eval(a, a) <= k.variance() * (1.0 + 1e-15),
            "k(x, x) is at most the variance"
        );
        for b in &pts {
            assert_eq!(k.eval(a, b).to_bits(), k.eval(b, a).to_bits(), "symmetry");
            // Cauchy-Schwarz
            assert!(k.eval(a, b).powi(2) <= k.eval(a, a) * k.eval(b, b) * (1.0 + 1e-12) + 1e-300);
        }
    }
    // positive semi-definite: Cholesky of K + tiny ridge succeeds, smallest pivot >= 0
    let n = pts.len();
    let m = faer::Mat::from_fn(n, n, |i, j| {
        k.eval(&pts[i], &pts[j]) + if i == j { 1e-12 } else { 0.0 }
    });
    assert!(
        m.llt(faer::Side::Lower).is_ok(),
        "kernel matrix must be PSD"
    );
    k.validate().unwrap();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rbf_contract() {
        check_kernel_contract(&Rbf::from_gamma(0.5).unwrap(), 2);
        check_kernel_contract(
            &Rbf::from_lengthscale(0.3)
                .unwrap()
                .with_variance(3.0)
                .unwrap(),
            4,
        );
        check_kernel_contract(&Rbf::ard_from_lengthscales(&[0.5, 2.0, 1.0]).unwrap(), 3);
    }

    #[test]
    fn stationary_rbf_has_constant_variance() {
        let k = Rbf::from_gamma(0.7).unwrap().with_variance(2.5).unwrap();
        for x in [[0.0, 0.0], [1.0, -3.0], [10.0, 4.0]] {
            assert_eq!(k.eval(&x, &x), 2.5);
        }
    }

    #[test]
    fn pinned_contract_and_zero_at_x0() {
        let k = Pinned::new(Rbf::from_gamma(0.5).unwrap(), vec![0.5, -0.5]).unwrap();
        check_kernel_contract(&k, 2);
        assert_eq!(k.eval(&[0.5, -0.5], &[0.5, -0.5]), 0.0);
        assert!(k.eval(&[0.5, -0.5], &[1.0, 2.0]).abs() < 1e-16);
        assert!(Pinned::new(Rbf::from_gamma(0.5).unwrap(), vec![]).is_err());
        assert!(Pinned::new(Rbf::from_gamma(0.5).unwrap(), vec![f64::NAN]).is_err());
        assert!(Pinned::new(Rbf::ard_from_gammas(&[1.0, 1.0]).unwrap(), vec![0.0]).is_err());
    }

    #[test]
    fn rbf_formula() {
        let k = Rbf::ard_from_gammas(&[0.5, 2.0])
            .unwrap()
            .with_variance(1.5)
            .unwrap();
        let want = 1.5 * (-(0.5 * 1.0 + 2.0 * 0.25f64)).exp();
        assert!((k.eval(&[0.0, 0.0], &[1.0, 0.5]) - want).abs() < 1e-15);
        let l = Rbf::from_lengthscale(2.0).unwrap();
        assert_eq!(l.scales(), &RbfScales::Isotropic(0.125));
        assert_eq!(l.correlation_at(2.0), (-0.25f64).exp());
    }

    #[test]
    fn rbf_rejects_bad_hyperparameters() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                Rbf::from_gamma(bad),
                Err(UuplError::NonPositive { name: "gamma", .. })
            ));
            assert!(matches!(
                Rbf::from_lengthscale(bad),
                Err(UuplError::NonPositive { .. })
            ));
            assert!(Rbf::from_gamma(1.0).unwrap().with_variance(bad).is_err());
            assert!(Rbf::ard_from_gammas(&[1.0, bad]).is_err());
        }
        assert!(matches!(
            Rbf::ard_from_gammas(&[]),
            Err(UuplError::Empty { .. })
        ));
    }
}
