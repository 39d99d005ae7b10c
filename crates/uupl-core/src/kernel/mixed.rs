//! [`Mixed`]: the kernel of a typed feature space ([`Space`](crate::Space)), a stationary
//! kernel over the ordered coordinates times one exchangeable factor per categorical one.

use super::{check_finite, Kernel, Result, UuplError};

/// The fitted additive share stays within `[MIX_MIN, 1 - MIX_MIN]` (its logit within
/// about +-6.9), so that it remains a fitted parameter.
pub const MIX_MIN: f64 = 1e-3;

/// The scale of the normal prior on `logit w` in the evidence fit (centred at `w = 1/2`):
/// shares between 0.05 and 0.95 within two standard deviations.
pub const MIX_PRIOR_SCALE: f64 = 1.5;

/// The kernel of a typed feature space: a stationary kernel `k = v phi(r^2)` ([`Rbf`](crate::Rbf) or
/// [`Matern`](crate::Matern), isotropic or ARD) over the ordered coordinates, times one
/// exchangeable factor per categorical coordinate whose choices differ:
///
/// `k(a, b) = v phi(sum_{j ordered} (a_j - b_j)^2 / l_j^2) prod_{c categorical, a_c != b_c} phi(1 / l_c^2)`.
///
/// A categorical coordinate holds the index of a choice and is only compared for
/// equality: two different choices of feature `c` correlate `rho_c = phi(1 / l_c^2)`, the
/// base kernel's correlation at one lengthscale `l_c`, whichever two they are (the
/// exchangeable, or Hamming, kernel). Each factor `rho_c + (1 - rho_c) [a_c = b_c]` is
/// positive semi-definite (a constant plus a multiple of the identity of the choices),
/// and so is the product. Under the RBF the product is the RBF of the one-hot encoding of
/// every categorical feature with its coordinates `1 / sqrt 2` apart: the encoding the
/// model never materialises.
///
/// The categorical lengthscales are the base kernel's lengthscales at the categorical
/// coordinates, so [`log_lengthscales`](Kernel::log_lengthscales) carries them with the
/// ordered ones and the evidence fit moves them all (their derivative is
/// `d k / d ln l_c = k drho_c / rho_c` with `drho_c = d rho_c / d ln l_c`); an isotropic
/// base shares one lengthscale among all coordinates.
///
/// ```
/// use uupl_core::{Kernel, Mixed, Rbf};
/// // coordinate 0 ordered, coordinate 1 a categorical feature's choice index
/// let k = Mixed::new(Rbf::ard_from_lengthscales(&[1.0, 0.5])?, &[false, true])?;
/// let same = k.eval(&[0.0, 2.0], &[1.0, 2.0]);
/// let other = k.eval(&[0.0, 2.0], &[1.0, 0.0]);
/// assert!((same - (-0.5f64).exp()).abs() < 1e-15);               // only the distance in x_0
/// assert!((other - (-0.5f64 - 0.5 / 0.25).exp()).abs() < 1e-15);  // times rho = exp(-1 / (2 l^2))
/// // which two choices differ does not matter
/// assert_eq!(other, k.eval(&[0.0, 2.0], &[1.0, 1.0]));
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Mixed<K> {
    base: K,
    categorical: Vec<bool>,
    /// `1 / l^2` of each of the base's lengthscales (one shared, or one per coordinate).
    inv_l2: Vec<f64>,
    /// `rho = phi(1 / l^2)`: the correlation of two different choices, per lengthscale.
    rho: Vec<f64>,
    /// `d rho / d ln l`, per lengthscale.
    drho: Vec<f64>,
    /// The additive share `w` in `[0, 1]` ([`with_mix`](Mixed::with_mix)); 0 is the
    /// product kernel.
    mix: f64,
}

impl<K: Kernel> Mixed<K> {
    /// `base` over every coordinate, the coordinates flagged in `categorical` compared
    /// only for equality. `base` must be stationary of the form `v phi(r^2)` (RBF or
    /// Matern; [`Kernel::radial_slope`] defined), read no categorical coordinates itself,
    /// and, if it fixes its dimension, have one per flag. An empty `categorical` reads
    /// every coordinate by distance (the base kernel's values, computed by this formula).
    pub fn new(base: K, categorical: &[bool]) -> Result<Self> {
        base.validate()?;
        if base.radial_slope(1.0, 1.0).is_none() || !base.categorical().is_empty() {
            return Err(UuplError::InvalidParameter {
                name: "kernel",
                reason: format!(
                    "a mixed kernel needs a stationary base v phi(r^2) (RBF or Matern), got a \
                     {} kernel",
                    base.kind()
                ),
            });
        }
        if let Some(d) = base.dim() {
            if !categorical.is_empty() && d != categorical.len() {
                return Err(UuplError::DimensionMismatch {
                    what: "categorical flags",
                    expected: d,
                    got: categorical.len(),
                });
            }
        }
        let inv_l2: Vec<f64> = base
            .log_lengthscales()
            .iter()
            .map(|t| (-2.0 * t).exp())
            .collect();
        check_finite("1 / lengthscale^2", &inv_l2)?;
        let rho: Vec<f64> = inv_l2.iter().map(|&q| base.correlation_at(q)).collect();
        let drho: Vec<f64> = rho
            .iter()
            .zip(&inv_l2)
            .map(|(&r, &q)| base.radial_slope(r, q).unwrap_or(0.0) * q)
            .collect();
        Ok(Self {
            base,
            categorical: categorical.to_vec(),
            inv_l2,
            rho,
            drho,
            mix: 0.0,
        })
    }

    /// The same kernel with additive share `w` in `[0, 1]`:
    /// `k = v [(1 - w) phi P + w (phi + P) / 2]`, with `phi` the ordered coordinates'
    /// correlation and `P` the product of the categorical factors (see [`Mixed`]). `w = 0`
    /// is the product kernel; `w > 0` adds a function of the ordered features shared by
    /// every choice and an effect of the choices that does not depend on the ordered
    /// features (BoTorch's `k_ord + k_cat + k_ord k_cat`, with its two scales tied so that
    /// `k(x, x) = v`). Without categorical coordinates `w` has no effect.
    ///
    /// A share strictly between 0 and 1 is fitted by the evidence with the lengthscales
    /// (as `logit w`, [`Kernel::shape_parameters`], under a normal prior of scale
    /// [`MIX_PRIOR_SCALE`]); `w = 0` and `w = 1` are kept as they are. The typed model's
    /// default is the product (`w = 0`): `docs/space.md` has the measurement that kept it.
    ///
    /// ```
    /// use uupl_core::{Kernel, Mixed, Rbf};
    /// let k = Mixed::new(Rbf::ard_from_lengthscales(&[1.0, 0.5])?, &[false, true])?;
    /// let add = k.with_mix(0.5)?;
    /// let (phi, rho) = ((-0.5f64).exp(), (-2.0f64).exp());
    /// let v = add.eval(&[0.0, 2.0], &[1.0, 0.0]);
    /// assert!((v - (0.5 * phi * rho + 0.25 * (phi + rho))).abs() < 1e-15);
    /// assert_eq!(add.shape_parameters(), vec![0.0]); // logit 1/2, fitted
    /// assert!(k.shape_parameters().is_empty());      // the product is kept
    /// assert!(k.with_mix(1.5).is_err());
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn with_mix(&self, w: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&w) {
            return Err(UuplError::InvalidParameter {
                name: "mix",
                reason: format!("a mixed kernel's additive share is in [0, 1], got {w}"),
            });
        }
        let mut out = self.clone();
        out.mix = w;
        Ok(out)
    }

    /// Whether the evidence fit moves the additive share: `0 < w < 1` and some
    /// coordinate categorical.
    fn fits_mix(&self) -> bool {
        self.mix > 0.0 && self.mix < 1.0 && self.categorical.iter().any(|&c| c)
    }

    /// The additive share `w` ([`with_mix`](Mixed::with_mix)).
    #[must_use]
    pub fn mix(&self) -> f64 {
        self.mix
    }

    /// The weight of `phi P` and of `phi` and `P` alone: `(1 - w, w / 2)`, or `(1, 0)`
    /// without categorical coordinates (where `P = 1` and the sum would be a constant).
    #[inline]
    fn weights(&self) -> (f64, f64) {
        if self.mix == 0.0 || !self.categorical.iter().any(|&c| c) {
            (1.0, 0.0)
        } else {
            (1.0 - self.mix, 0.5 * self.mix)
        }
    }

    /// `k` from the ordered correlation `phi` and the categorical product `prod`.
    #[inline]
    fn combine(&self, phi: f64, prod: f64) -> f64 {
        let (wp, wa) = self.weights();
        if wa == 0.0 {
            self.base.variance() * phi * prod
        } else {
            self.base.variance() * (wp * phi * prod + wa * (phi + prod))
        }
    }

    /// `d k / d w` at `(a, b)`: `v [(phi + P) / 2 - phi P]` (0 without categorical
    /// coordinates), what the evidence fit of `w` contracts with its sensitivity.
    #[must_use]
    pub fn mix_derivative(&self, a: &[f64], b: &[f64]) -> f64 {
        if !self.categorical.iter().any(|&c| c) {
            return 0.0;
        }
        let (r2, prod, _) = self.parts(a, b);
        let phi = self.base.correlation_at(r2);
        self.base.variance() * (0.5 * (phi + prod) - phi * prod)
    }

    /// The base kernel (its lengthscales are also the categorical ones).
    pub fn base(&self) -> &K {
        &self.base
    }

    /// The index into the lengthscales of coordinate `j`.
    #[inline]
    fn slot(&self, j: usize) -> usize {
        if self.inv_l2.len() == 1 {
            0
        } else {
            j
        }
    }

    #[inline]
    fn is_categorical(&self, j: usize) -> bool {
        self.categorical.get(j).copied().unwrap_or(false)
    }

    /// `(r^2 of the ordered coordinates, product of rho over the categorical coordinates
    /// that differ, r^2 of the categorical coordinates that differ)`.
    #[inline]
    fn parts(&self, a: &[f64], b: &[f64]) -> (f64, f64, f64) {
        let (mut r2, mut prod, mut cat) = (0.0, 1.0, 0.0);
        for (j, (x, y)) in a.iter().zip(b).enumerate() {
            let s = self.slot(j);
            if self.is_categorical(j) {
                if x != y {
                    prod *= self.rho[s];
                    cat += self.inv_l2[s];
                }
            } else {
                r2 += (x - y) * (x - y) * self.inv_l2[s];
            }
        }
        (r2, prod, cat)
    }
}

impl<K: Kernel> Kernel for Mixed<K> {
    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let (r2, prod, _) = self.parts(a, b);
        self.combine(self.base.correlation_at(r2), prod)
    }

    fn eval_with_gradient(&self, a: &[f64], b: &[f64], grad: &mut [f64]) -> f64 {
        let (r2, prod, _) = self.parts(a, b);
        let phi = self.base.correlation_at(r2);
        let ordered = self.base.variance() * phi;
        let value = self.combine(phi, prod);
        let (wp, wa) = self.weights();
        // ordered coordinates: d k / d ln l_j = s (a_j - b_j)^2 / l_j^2 times what
        // multiplies phi ((1 - w) P + w / 2); nothing when that is 0 (at distances whose
        // squares may overflow)
        let slope = self.base.radial_slope(ordered, r2).unwrap_or(0.0) * (wp * prod + wa);
        // what multiplies P: v ((1 - w) phi + w / 2)
        let cat_factor = self.base.variance() * (wp * phi + wa);
        let differing: Vec<usize> = (0..a.len())
            .filter(|&j| self.is_categorical(j) && a[j] != b[j])
            .collect();
        for j in 0..a.len() {
            if self.is_categorical(j) {
                continue;
            }
            if slope != 0.0 {
                let d = a[j] - b[j];
                grad[self.slot(j)] += slope * d * d * self.inv_l2[self.slot(j)];
            }
        }
        // a differing categorical coordinate: the other factors times d rho_c / d ln l_c
        for &c in &differing {
            let others: f64 = differing
                .iter()
                .filter(|&&o| o != c)
                .map(|&o| self.rho[self.slot(o)])
                .product();
            grad[self.slot(c)] += cat_factor * others * self.drho[self.slot(c)];
        }
        value
    }

    fn variance(&self) -> f64 {
        self.base.variance()
    }

    fn dim(&self) -> Option<usize> {
        if self.categorical.is_empty() {
            self.base.dim()
        } else {
            Some(self.categorical.len())
        }
    }

    /// The squared distance of the one-hot encoding in lengthscales: the ordered
    /// coordinates' `sum (a_j - b_j)^2 / l_j^2` plus `1 / l_c^2` for each categorical
    /// coordinate whose choices differ.
    fn normalised_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        let (r2, _, cat) = self.parts(a, b);
        r2 + cat
    }

    fn eval_and_sq_dist(&self, a: &[f64], b: &[f64]) -> (f64, f64) {
        let (r2, prod, cat) = self.parts(a, b);
        (self.combine(self.base.correlation_at(r2), prod), r2 + cat)
    }

    /// The base kernel's correlation at squared distance `r2`: along one ordered
    /// coordinate, or across one categorical coordinate at `r2 = 1 / l_c^2`.
    ///
    /// With an additive share `w` that is `(1 - w / 2) phi(r2) + w / 2`, the same along
    /// either kind of coordinate.
    fn correlation_at(&self, r2: f64) -> f64 {
        let (wp, wa) = self.weights();
        let phi = self.base.correlation_at(r2);
        if wa == 0.0 {
            phi
        } else {
            (wp + wa) * phi + wa
        }
    }

    fn log_lengthscales(&self) -> Vec<f64> {
        self.base.log_lengthscales()
    }

    fn with_log_lengthscales(&self, log_l: &[f64]) -> Result<Self> {
        Mixed::new(self.base.with_log_lengthscales(log_l)?, &self.categorical)?.with_mix(self.mix)
    }

    fn with_signal_variance(&self, variance: f64) -> Result<Self> {
        Mixed::new(self.base.with_signal_variance(variance)?, &self.categorical)?.with_mix(self.mix)
    }

    fn with_ard_lengthscales(&self, lengthscales: &[f64]) -> Result<Self> {
        Mixed::new(
            self.base.with_ard_lengthscales(lengthscales)?,
            &self.categorical,
        )?
        .with_mix(self.mix)
    }

    fn kind(&self) -> String {
        format!("mixed({})", self.base.kind())
    }

    fn validate(&self) -> Result<()> {
        let again = Mixed::new(self.base.clone(), &self.categorical)?.with_mix(self.mix)?;
        if again.inv_l2 != self.inv_l2 {
            return Err(UuplError::InvalidParameter {
                name: "kernel",
                reason: "a mixed kernel's derived lengthscales do not match its base".into(),
            });
        }
        Ok(())
    }

    fn categorical(&self) -> &[bool] {
        &self.categorical
    }

    /// `[logit w]` of the additive share when `0 < w < 1` and some coordinate is
    /// categorical; empty otherwise (`w = 0`, the product kernel, and `w = 1` are kept).
    fn shape_parameters(&self) -> Vec<f64> {
        if self.fits_mix() {
            vec![(self.mix / (1.0 - self.mix)).ln()]
        } else {
            Vec::new()
        }
    }

    fn with_shape_parameters(&self, shape: &[f64]) -> Result<Self> {
        let expected = usize::from(self.fits_mix());
        if shape.len() != expected {
            return Err(UuplError::DimensionMismatch {
                what: "shape parameters",
                expected,
                got: shape.len(),
            });
        }
        match shape.first() {
            None => Ok(self.clone()),
            Some(&t) => {
                check_finite("logit of the additive share", &[t])?;
                // kept strictly inside (0, 1), where it stays fitted
                let w = (1.0 / (1.0 + (-t).exp())).clamp(MIX_MIN, 1.0 - MIX_MIN);
                self.with_mix(w)
            }
        }
    }

    /// `d k / d logit w = w (1 - w) d k / d w`.
    fn shape_gradient(&self, a: &[f64], b: &[f64], grad: &mut [f64]) {
        if self.fits_mix() {
            grad[0] += self.mix * (1.0 - self.mix) * self.mix_derivative(a, b);
        }
    }

    fn with_categorical(&self, categorical: &[bool]) -> Result<Self> {
        Mixed::new(self.base.clone(), categorical)?.with_mix(self.mix)
    }
}

#[cfg(feature = "serde")]
mod serde_impl {
    //! `{"kind": "mixed", "base": <kernel>, "categorical": [...], "mix": w}` (`mix` written
    //! only when it is not 0, and read as 0 when absent, so files of the product kernel
    //! are unchanged), the tag written by the
    //! kernel itself (an [`AnyKernel`](crate::AnyKernel) and a `Mixed<Rbf>` file look
    //! alike) and optional on reading (an `AnyKernel` reads it first); the derived values
    //! are recomputed on reading (and the whole checked by [`Mixed::new`]).
    use super::*;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize)]
    struct Out<'a, K> {
        kind: &'static str,
        base: &'a K,
        categorical: &'a [bool],
        #[serde(skip_serializing_if = "is_zero")]
        mix: f64,
    }

    #[allow(clippy::trivially_copy_pass_by_ref)]
    fn is_zero(w: &f64) -> bool {
        *w == 0.0
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct In<K> {
        #[serde(default)]
        kind: Option<String>,
        base: K,
        categorical: Vec<bool>,
        /// Absent in files written before the additive share existed: the product kernel.
        #[serde(default)]
        mix: f64,
    }

    impl<K: Kernel + Serialize> Serialize for Mixed<K> {
        fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
            Out {
                kind: "mixed",
                base: &self.base,
                categorical: &self.categorical,
                mix: self.mix,
            }
            .serialize(s)
        }
    }

    impl<'de, K: Kernel + Deserialize<'de>> Deserialize<'de> for Mixed<K> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
            let f = In::<K>::deserialize(d)?;
            if let Some(kind) = f.kind.filter(|k| k != "mixed") {
                return Err(serde::de::Error::custom(format!(
                    "a mixed kernel's kind is \"mixed\", got {kind:?}"
                )));
            }
            Mixed::new(f.base, &f.categorical)
                .and_then(|k| k.with_mix(f.mix))
                .map_err(serde::de::Error::custom)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{check_kernel_contract, check_kernel_contract_on, AnyKernel, Matern, Nu};
    use super::*;
    use crate::Rbf;
    use rand::{Rng, SeedableRng};

    /// Points whose categorical coordinates are choice indices 0..4 (so that equal
    /// choices are common), the others in [-2, 2].
    fn points(categorical: &[bool], n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                categorical
                    .iter()
                    .map(|&c| {
                        if c {
                            f64::from(rng.random_range(0..4u8))
                        } else {
                            rng.random_range(-2.0..2.0)
                        }
                    })
                    .collect()
            })
            .collect()
    }

    fn mixed_kernels() -> Vec<(AnyKernel, Vec<bool>)> {
        let masks = [
            vec![false, true],
            vec![false, true, false, true],
            vec![true, false, true],
        ];
        let mut out = Vec::new();
        for mask in masks {
            let d = mask.len();
            let ls: Vec<f64> = (0..d).map(|i| 0.4 + 0.5 * i as f64).collect();
            let bases: Vec<AnyKernel> = vec![
                Rbf::ard_from_lengthscales(&ls).unwrap().into(),
                Rbf::from_lengthscale(0.8)
                    .unwrap()
                    .with_variance(2.0)
                    .unwrap()
                    .into(),
                Matern::ard(Nu::Half, &ls).unwrap().into(),
                Matern::ard(Nu::ThreeHalves, &ls)
                    .unwrap()
                    .with_variance(1.5)
                    .unwrap()
                    .into(),
                Matern::new(Nu::FiveHalves, 0.7).unwrap().into(),
            ];
            for b in bases {
                let k = b.with_categorical(&mask).unwrap();
                // the product, a fitted additive share and the fully additive kernel
                for w in [0.0, 0.35, 1.0] {
                    let AnyKernel::Mixed(m) = &k else {
                        unreachable!("a flagged coordinate makes a mixed kernel")
                    };
                    out.push((
                        AnyKernel::Mixed(Box::new(m.with_mix(w).unwrap())),
                        mask.clone(),
                    ));
                }
            }
        }
        out
    }

    #[test]
    fn mixed_kernels_pass_the_contract_on_random_choices() {
        for (k, mask) in mixed_kernels() {
            assert!(matches!(k, AnyKernel::Mixed(_)), "{k:?}");
            assert_eq!(k.categorical(), mask.as_slice());
            let d = mask.len();
            // random reals in the categorical coordinates (every choice differs) and
            // choice indices (equal choices are common): symmetry, PSD, gradients
            check_kernel_contract(&k, d);
            for seed in 0..4 {
                check_kernel_contract_on(&k, d, &points(&mask, 16, seed));
            }
        }
    }

    /// The additive share: `d k / d logit w` against central differences on random
    /// choices, the formula, and its range.
    #[test]
    fn the_additive_share_is_the_formula_and_its_gradient_matches_differences() {
        for (k, mask) in mixed_kernels() {
            let AnyKernel::Mixed(m) = &k else {
                unreachable!()
            };
            let t = m.shape_parameters();
            let pts = points(&mask, 10, 3);
            if !(m.mix() > 0.0 && m.mix() < 1.0) {
                assert!(t.is_empty(), "w = {} is kept", m.mix());
                assert!(m.with_shape_parameters(&[0.0]).is_err());
                continue;
            }
            assert_eq!(t.len(), 1);
            let (kp, km) = (
                m.with_shape_parameters(&[t[0] + 1e-5]).unwrap(),
                m.with_shape_parameters(&[t[0] - 1e-5]).unwrap(),
            );
            for a in &pts {
                for b in &pts {
                    let mut g = [0.0];
                    m.shape_gradient(a, b, &mut g);
                    let fd = (kp.eval(a, b) - km.eval(a, b)) / 2e-5;
                    assert!((g[0] - fd).abs() < 1e-8 * (1.0 + fd.abs()), "{g:?} vs {fd}");
                    // k = v [(1 - w) phi P + w (phi + P) / 2] from the product kernel's parts
                    let product = m.with_mix(0.0).unwrap();
                    let additive = m.with_mix(1.0).unwrap();
                    let w = m.mix();
                    let want = (1.0 - w) * product.eval(a, b) + w * additive.eval(a, b);
                    assert!((m.eval(a, b) - want).abs() < 1e-14 * (1.0 + want.abs()));
                }
            }
            // the share round-trips through its logit and keeps away from 0 and 1
            let back = m.with_shape_parameters(&t).unwrap();
            assert!((back.mix() - m.mix()).abs() < 1e-14);
            assert!(m.with_shape_parameters(&[1e3]).unwrap().mix() < 1.0);
            assert!(m.with_shape_parameters(&[f64::NAN]).is_err());
            assert!(m.with_shape_parameters(&[]).is_err());
        }
        let rbf = Rbf::from_lengthscale(1.0).unwrap();
        let m = Mixed::new(rbf.clone(), &[false, true]).unwrap();
        for bad in [-0.1, 1.1, f64::NAN] {
            assert!(m.with_mix(bad).is_err(), "{bad}");
        }
        // without categorical coordinates the share changes nothing and is not fitted
        let plain = Mixed::new(rbf.clone(), &[false, false])
            .unwrap()
            .with_mix(0.5)
            .unwrap();
        assert!(plain.shape_parameters().is_empty());
        assert_eq!(
            plain.eval(&[0.1, 0.2], &[0.7, 0.3]),
            rbf.eval(&[0.1, 0.2], &[0.7, 0.3])
        );
    }

    #[test]
    fn the_rbf_product_is_the_rbf_of_the_one_hot_encoding() {
        // x = (x0, c1, x2, c3), c1 and c3 choice indices of 3 and 4 choices
        let ls = [0.7, 0.4, 1.3, 2.1];
        let mask = [false, true, false, true];
        let k = Mixed::new(
            Rbf::ard_from_lengthscales(&ls)
                .unwrap()
                .with_variance(1.7)
                .unwrap(),
            &mask,
        )
        .unwrap();
        let counts = [1usize, 3, 1, 4];
        // the dense textbook computation: one-hot coordinates 1/sqrt(2) apart per choice,
        // an ordinary ARD RBF over all of them
        let encode = |x: &[f64]| -> (Vec<f64>, Vec<f64>) {
            let (mut z, mut l) = (Vec::new(), Vec::new());
            for j in 0..4 {
                if mask[j] {
                    for c in 0..counts[j] {
                        z.push(if x[j] as usize == c {
                            std::f64::consts::FRAC_1_SQRT_2
                        } else {
                            0.0
                        });
                        l.push(ls[j]);
                    }
                } else {
                    z.push(x[j]);
                    l.push(ls[j]);
                }
            }
            (z, l)
        };
        let pts = points(&mask, 20, 9)
            .into_iter()
            .map(|mut p| {
                p[1] = p[1].min(2.0);
                p
            })
            .collect::<Vec<_>>();
        for a in &pts {
            for b in &pts {
                let (za, l) = encode(a);
                let (zb, _) = encode(b);
                let r2: f64 = za
                    .iter()
                    .zip(&zb)
                    .zip(&l)
                    .map(|((x, y), l)| ((x - y) / l).powi(2))
                    .sum();
                let want = 1.7 * (-0.5 * r2).exp();
                assert!((k.eval(a, b) - want).abs() < 1e-14, "{a:?} {b:?}");
                assert!((k.normalised_sq_dist(a, b) - r2).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_matern_product_is_the_formula() {
        let nu = Nu::ThreeHalves;
        let ls = [0.6, 0.9, 1.4];
        let mask = [false, true, false];
        let k = Mixed::new(Matern::ard(nu, &ls).unwrap(), &mask).unwrap();
        let phi = |r2: f64| {
            let t = (3.0 * r2).sqrt();
            (1.0 + t) * (-t).exp()
        };
        for a in points(&mask, 10, 1) {
            for b in points(&mask, 10, 2) {
                let r2 = ((a[0] - b[0]) / ls[0]).powi(2) + ((a[2] - b[2]) / ls[2]).powi(2);
                let rho = if a[1] == b[1] {
                    1.0
                } else {
                    phi(1.0 / (ls[1] * ls[1]))
                };
                assert!((k.eval(&a, &b) - phi(r2) * rho).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn construction_rules() {
        let rbf = Rbf::ard_from_lengthscales(&[1.0, 1.0]).unwrap();
        assert!(Mixed::new(rbf.clone(), &[false, true, true]).is_err());
        let pinned = crate::Pinned::new(rbf.clone(), vec![0.0, 0.0]).unwrap();
        assert!(Mixed::new(pinned.clone(), &[false, true]).is_err());
        // plain kernels refuse categorical coordinates, and keep themselves without any
        assert!(rbf.with_categorical(&[false, true]).is_err());
        assert!(pinned.with_categorical(&[true, false]).is_err());
        assert_eq!(rbf.with_categorical(&[false, false]).unwrap(), rbf);
        // no nesting: a mixed kernel is not a stationary base
        let m = Mixed::new(AnyKernel::from(rbf.clone()), &[false, true]).unwrap();
        assert!(Mixed::new(AnyKernel::Mixed(Box::new(m.clone())), &[false, true]).is_err());
        // the flags move with with_categorical, the lengthscales with the base
        let m2 = m.with_categorical(&[true, false]).unwrap();
        assert_eq!(m2.categorical(), &[true, false]);
        let back = m.with_log_lengthscales(&[0.3, -0.2]).unwrap();
        for (x, y) in back.log_lengthscales().iter().zip([0.3, -0.2]) {
            assert!((x - y).abs() < 1e-15);
        }
        assert_eq!(back.categorical(), m.categorical());
        assert_eq!(m.kind(), "mixed(rbf)");
        // an empty mask is the base kernel read by this formula
        let plain = Mixed::new(rbf.clone(), &[]).unwrap();
        let (a, b) = ([0.1, 0.4], [0.9, -0.3]);
        assert!((plain.eval(&a, &b) - rbf.eval(&a, &b)).abs() < 1e-15);
    }

    #[cfg(feature = "serde")]
    #[test]
    fn mixed_kernels_round_trip_through_json() {
        for (k, _) in mixed_kernels() {
            let s = serde_json::to_string(&k).unwrap();
            assert!(s.contains("\"kind\":\"mixed\""), "{s}");
            let back: AnyKernel = serde_json::from_str(&s).unwrap();
            assert_eq!(back, k);
        }
        // a file of the product kernel has no "mix" (as before the share existed) and
        // reads as the product; a share is written and read back
        let old = r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[false,true]}"#;
        let k: AnyKernel = serde_json::from_str(old).unwrap();
        let AnyKernel::Mixed(m) = &k else {
            unreachable!()
        };
        assert_eq!(m.mix(), 0.0);
        assert_eq!(serde_json::to_string(&k).unwrap(), old);
        let with = serde_json::to_string(&m.with_mix(0.25).unwrap()).unwrap();
        assert!(with.ends_with(r#""mix":0.25}"#), "{with}");
        for bad in [
            r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[true],"mix":1.5}"#,
            r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"ard":[1.0]}},"categorical":[false,true]}"#,
            r#"{"kind":"mixed","base":{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[]},"categorical":[true]}"#,
            r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[true],"x":1}"#,
        ] {
            assert!(serde_json::from_str::<AnyKernel>(bad).is_err(), "{bad}");
        }
    }
}
