//! [`Mixed`]: the kernel of a typed feature space ([`Space`](crate::Space)), a stationary
//! kernel over the ordered coordinates times one exchangeable factor per categorical one.

use super::{check_finite, Kernel, Result, UuplError};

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
        })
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
        self.base.variance() * self.base.correlation_at(r2) * prod
    }

    fn eval_with_gradient(&self, a: &[f64], b: &[f64], grad: &mut [f64]) -> f64 {
        let (r2, prod, _) = self.parts(a, b);
        let ordered = self.base.variance() * self.base.correlation_at(r2);
        let value = ordered * prod;
        // ordered coordinates: d k / d ln l_j = s (a_j - b_j)^2 / l_j^2 times the choices'
        // factor; nothing when that is 0 (at distances whose squares may overflow)
        let slope = self.base.radial_slope(ordered, r2).unwrap_or(0.0) * prod;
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
            grad[self.slot(c)] += ordered * others * self.drho[self.slot(c)];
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
        (
            self.base.variance() * self.base.correlation_at(r2) * prod,
            r2 + cat,
        )
    }

    /// The base kernel's correlation at squared distance `r2`: along one ordered
    /// coordinate, or across one categorical coordinate at `r2 = 1 / l_c^2`.
    fn correlation_at(&self, r2: f64) -> f64 {
        self.base.correlation_at(r2)
    }

    fn log_lengthscales(&self) -> Vec<f64> {
        self.base.log_lengthscales()
    }

    fn with_log_lengthscales(&self, log_l: &[f64]) -> Result<Self> {
        Mixed::new(self.base.with_log_lengthscales(log_l)?, &self.categorical)
    }

    fn with_signal_variance(&self, variance: f64) -> Result<Self> {
        Mixed::new(self.base.with_signal_variance(variance)?, &self.categorical)
    }

    fn with_ard_lengthscales(&self, lengthscales: &[f64]) -> Result<Self> {
        Mixed::new(
            self.base.with_ard_lengthscales(lengthscales)?,
            &self.categorical,
        )
    }

    fn kind(&self) -> String {
        format!("mixed({})", self.base.kind())
    }

    fn validate(&self) -> Result<()> {
        let again = Mixed::new(self.base.clone(), &self.categorical)?;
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

    fn with_categorical(&self, categorical: &[bool]) -> Result<Self> {
        Mixed::new(self.base.clone(), categorical)
    }
}

#[cfg(feature = "serde")]
mod serde_impl {
    //! `{"kind": "mixed", "base": <kernel>, "categorical": [...]}`, the tag written by the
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
    }

    #[derive(Deserialize)]
    #[serde(deny_unknown_fields)]
    struct In<K> {
        #[serde(default)]
        kind: Option<String>,
        base: K,
        categorical: Vec<bool>,
    }

    impl<K: Kernel + Serialize> Serialize for Mixed<K> {
        fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
            Out {
                kind: "mixed",
                base: &self.base,
                categorical: &self.categorical,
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
            Mixed::new(f.base, &f.categorical).map_err(serde::de::Error::custom)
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
                out.push((b.with_categorical(&mask).unwrap(), mask.clone()));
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
        for bad in [
            r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"ard":[1.0]}},"categorical":[false,true]}"#,
            r#"{"kind":"mixed","base":{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[]},"categorical":[true]}"#,
            r#"{"kind":"mixed","base":{"kind":"rbf","variance":1.0,"scales":{"isotropic":1.0}},"categorical":[true],"x":1}"#,
        ] {
            assert!(serde_json::from_str::<AnyKernel>(bad).is_err(), "{bad}");
        }
    }
}
