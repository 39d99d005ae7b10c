//! Baseline 2, Benavoli & Azzimonti 2024: the noise-free ("exact") preference likelihood.
//!
//! Baselines 1 (Chu & Ghahramani 2005) and 3 (Biyik et al. 2024) use
//! [`uupl_core::PreferenceModel`] itself ([`crate::study`]); Baseline 2 needs a posterior
//! of its own, and it is the one place in the project that factors a (jittered) kernel
//! matrix, which is why it lives here and not in `uupl-core`.
//!
//! With `f ~ N(0, K)` at the unique points and the likelihood `prod_c 1[f_w > f_l]`, the
//! posterior is a Gaussian truncated to a polytope. It is sampled with linear elliptical
//! slice sampling (LinESS, Gessner, Kanjilal & Hennig 2020): in whitened coordinates
//! `f = L x` (`K + jitter I = L L^T`) the constraints are `g_c . x > 0`; an ellipse
//! `x cos t + nu sin t` through the current point meets each half-space in an arc
//! `|t - phi_c| < pi/2`, so the feasible part of the ellipse is an interval around `t = 0`
//! and `t` is drawn uniformly from it — every sample is feasible, nothing is rejected.
//! Prediction uses the sample mean: `E[f(x*)] = k*^T K^{-1} mean(f)`.

use std::collections::HashMap;

use faer::{Mat, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uupl_core::{Kernel, Level, Points, PreferenceModel, Result, UncertaintyLevels, UuplError};

/// The lower Cholesky factor of the symmetric positive definite `a` (zeros above).
fn cholesky_lower(a: &Mat<f64>) -> Result<Mat<f64>> {
    let llt = a.llt(faer::Side::Lower).map_err(|e| UuplError::Numerical {
        what: "Cholesky factorisation of the jittered kernel matrix",
        reason: format!("{e:?}"),
    })?;
    Ok(llt.L().to_owned())
}

/// Solves `L X = rhs` in place.
fn solve_lower(l: MatRef<'_, f64>, rhs: MatMut<'_, f64>) {
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, rhs, Par::Seq);
}

/// The compared points, deduplicated as [`PreferenceModel`] does (every coordinate equal
/// as an `f64`, `-0.0` equal to `0.0`).
#[derive(Debug, Clone, Default)]
struct PointStore {
    dim: usize,
    coords: Vec<f64>,
    lookup: HashMap<Vec<u64>, usize>,
}

fn key(p: &[f64]) -> Vec<u64> {
    p.iter().map(|&x| (x + 0.0).to_bits()).collect()
}

impl PointStore {
    fn new(dim: usize) -> Self {
        Self {
            dim,
            ..Self::default()
        }
    }

    fn len(&self) -> usize {
        self.coords.len().checked_div(self.dim).unwrap_or(0)
    }

    fn get(&self, i: usize) -> &[f64] {
        &self.coords[i * self.dim..(i + 1) * self.dim]
    }

    fn find(&self, p: &[f64]) -> Option<usize> {
        self.lookup.get(&key(p)).copied()
    }

    /// Index of `p`, inserting it if new.
    fn intern(&mut self, p: &[f64]) -> usize {
        if let Some(i) = self.find(p) {
            return i;
        }
        let i = self.len();
        self.coords.extend(p.iter().map(|&x| x + 0.0));
        self.lookup.insert(key(p), i);
        i
    }
}

/// Default number of kept samples.
pub const DEFAULT_SAMPLES: usize = 1000;
/// Default number of discarded initial samples.
pub const DEFAULT_BURN_IN: usize = 200;
/// Relative jitter added to the kernel matrix before its Cholesky factorisation.
const JITTER: f64 = 1e-8;

/// Standard normal sample (Box-Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// LinESS on `N(0, I)` restricted to `{x : g_c . x > 0 for every row c of g}`, from the
/// strictly feasible `x0`; returns `samples` draws after `burn_in` discarded ones.
pub fn liness(
    g: &Mat<f64>,
    x0: Vec<f64>,
    samples: usize,
    burn_in: usize,
    seed: u64,
) -> Result<Vec<Vec<f64>>> {
    let (n, m) = (g.nrows(), g.ncols());
    if x0.len() != m {
        return Err(UuplError::DimensionMismatch {
            what: "x0",
            expected: m,
            got: x0.len(),
        });
    }
    let dot = |c: usize, v: &[f64]| (0..m).map(|j| g[(c, j)] * v[j]).sum::<f64>();
    if let Some(c) = (0..n).find(|&c| dot(c, &x0) <= 0.0) {
        return Err(UuplError::Numerical {
            what: "LinESS",
            reason: format!("start violates constraint {c}"),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = x0;
    let mut out = Vec::with_capacity(samples);
    let half_pi = std::f64::consts::FRAC_PI_2;
    for it in 0..burn_in + samples {
        let nu: Vec<f64> = (0..m).map(|_| gauss(&mut rng)).collect();
        let (mut lo, mut hi) = (-std::f64::consts::PI, std::f64::consts::PI);
        for c in 0..n {
            let (p, q) = (dot(c, &x), dot(c, &nu));
            let phi = q.atan2(p); // in (-pi/2, pi/2) because p > 0
            lo = lo.max(phi - half_pi);
            hi = hi.min(phi + half_pi);
        }
        // shrink by a hair so rounding cannot land exactly on a boundary
        let width = hi - lo;
        let t = lo + width * (1e-9 + (1.0 - 2e-9) * rng.random::<f64>());
        let (ct, st) = (t.cos(), t.sin());
        let cand: Vec<f64> = x.iter().zip(&nu).map(|(a, b)| a * ct + b * st).collect();
        if (0..n).all(|c| dot(c, &cand) > 0.0) {
            x = cand;
        }
        if it >= burn_in {
            out.push(x.clone());
        }
    }
    Ok(out)
}

/// Baseline 2: the exact (noise-free) preference likelihood with a truncated-Gaussian
/// posterior sampled by [`liness`].
///
/// ```
/// use uupl_core::{Points, Rbf};
/// use uupl_sim::baselines::ExactPreferenceModel;
/// let mut m = ExactPreferenceModel::new(Rbf::from_gamma(0.5)?, 400, 100);
/// m.add(&[1.0], &[0.0])?;
/// m.add(&[2.0], &[1.0])?;
/// m.fit(0)?;
/// let mean = m.predict_mean(Points::new(&[0.0, 1.0, 2.0], 1)?)?;
/// assert!(mean[2] > mean[1] && mean[1] > mean[0]);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone)]
pub struct ExactPreferenceModel<K: Kernel> {
    kernel: K,
    store: PointStore,
    comparisons: Vec<(usize, usize)>,
    samples: usize,
    burn_in: usize,
    /// `K^{-1} mean(f)` at the unique points.
    weights: Vec<f64>,
    /// Sample mean of `f` at the unique points.
    f_mean: Vec<f64>,
    /// Cholesky factor of the (jittered) kernel matrix of the unique points.
    chol: Mat<f64>,
    /// Sample covariance of the whitened samples `x` (`f = L x`).
    x_cov: Mat<f64>,
}

impl<K: Kernel> ExactPreferenceModel<K> {
    /// A model drawing `samples` posterior samples after `burn_in` discarded ones.
    pub fn new(kernel: K, samples: usize, burn_in: usize) -> Self {
        let dim = kernel.dim().unwrap_or(0);
        Self {
            kernel,
            store: PointStore::new(dim),
            comparisons: Vec::new(),
            samples: samples.max(1),
            burn_in,
            weights: Vec::new(),
            f_mean: Vec::new(),
            chol: Mat::zeros(0, 0),
            x_cov: Mat::zeros(0, 0),
        }
    }

    /// Records "`winner` is preferred to `loser`" (call [`fit`](Self::fit) afterwards).
    pub fn add(&mut self, winner: &[f64], loser: &[f64]) -> Result<()> {
        let w = Points::single("winner", winner)?;
        let l = Points::single("loser", loser)?;
        if w.dim() != l.dim() || (self.store.dim > 0 && self.store.dim != w.dim()) {
            let expected = if self.store.dim > 0 {
                self.store.dim
            } else {
                w.dim()
            };
            return Err(UuplError::DimensionMismatch {
                what: "loser",
                expected,
                got: l.dim(),
            });
        }
        if key(winner) == key(loser) {
            return Err(UuplError::SelfComparison { index: 0 });
        }
        if self.store.dim == 0 {
            self.store = PointStore::new(w.dim());
        }
        let (i, j) = (self.store.intern(winner), self.store.intern(loser));
        self.comparisons.push((i, j));
        Ok(())
    }

    /// Number of comparisons.
    pub fn len(&self) -> usize {
        self.comparisons.len()
    }

    /// Whether there are no comparisons.
    pub fn is_empty(&self) -> bool {
        self.comparisons.is_empty()
    }

    /// Sample mean of `f` at the unique points (after [`fit`](Self::fit)).
    pub fn latent_mean(&self) -> &[f64] {
        &self.f_mean
    }

    /// Samples the posterior. The start is the mode of a sharp probit model (`u = 1e-2`,
    /// then `1e-3`), which satisfies consistent answers; contradictory answers (a cycle)
    /// have no feasible point and give an error.
    pub fn fit(&mut self, seed: u64) -> Result<()> {
        let m = self.store.len();
        if self.comparisons.is_empty() {
            self.weights.clear();
            self.f_mean.clear();
            return Ok(());
        }
        let pts = |i: usize| self.store.get(i);
        let mut kmat = Mat::from_fn(m, m, |i, j| self.kernel.eval(pts(i), pts(j)));
        let jitter = JITTER * (0..m).map(|i| kmat[(i, i)]).fold(0.0, f64::max).max(1e-300);
        for i in 0..m {
            kmat[(i, i)] += jitter;
        }
        let l = cholesky_lower(&kmat)?;
        let f0 = self.feasible_start()?;
        let mut x0 = Mat::from_fn(m, 1, |i, _| f0[i]);
        solve_lower(l.as_ref(), x0.as_mut());
        let g = Mat::from_fn(self.comparisons.len(), m, |c, j| {
            let (w, lo) = self.comparisons[c];
            l[(w, j)] - l[(lo, j)]
        });
        let draws = liness(
            &g,
            (0..m).map(|i| x0[(i, 0)]).collect(),
            self.samples,
            self.burn_in,
            seed,
        )?;
        let mut xbar = vec![0.0; m];
        for d in &draws {
            for (a, b) in xbar.iter_mut().zip(d) {
                *a += b / draws.len() as f64;
            }
        }
        // f_mean = L xbar, weights = K^{-1} f_mean = L^{-T} xbar
        self.f_mean = (0..m)
            .map(|i| (0..=i).map(|j| l[(i, j)] * xbar[j]).sum())
            .collect();
        let mut w = xbar.clone();
        for i in (0..m).rev() {
            let s: f64 = (i + 1..m).map(|j| l[(j, i)] * w[j]).sum();
            w[i] = (w[i] - s) / l[(i, i)];
        }
        self.weights = w;
        let denom = (draws.len() as f64 - 1.0).max(1.0);
        let mut cov = Mat::<f64>::zeros(m, m);
        for d in &draws {
            for j in 0..m {
                let dj = d[j] - xbar[j];
                for i in 0..m {
                    cov[(i, j)] += (d[i] - xbar[i]) * dj / denom;
                }
            }
        }
        self.x_cov = cov;
        self.chol = l;
        Ok(())
    }

    fn feasible_start(&self) -> Result<Vec<f64>> {
        let d = self.store.dim;
        for u in [1e-2, 1e-3] {
            let mut probit =
                PreferenceModel::new(self.kernel.clone(), UncertaintyLevels::constant(u)?)
                    .with_gmm(None)?;
            let w: Vec<f64> = self
                .comparisons
                .iter()
                .flat_map(|&(i, _)| self.store.get(i).to_vec())
                .collect();
            let lo: Vec<f64> = self
                .comparisons
                .iter()
                .flat_map(|&(_, j)| self.store.get(j).to_vec())
                .collect();
            let lv = vec![Level::Confident; self.comparisons.len()];
            if probit
                .add_many(Points::new(&w, d)?, Points::new(&lo, d)?, &lv)
                .is_err()
            {
                continue;
            }
            // the probit model's latent values, moved to this store's order
            let mode = probit.latent_mode()?;
            let pts = probit.points();
            let mut f = vec![0.0; self.store.len()];
            for (r, v) in mode.iter().enumerate() {
                if let Some(i) = self.store.find(pts.row(r)) {
                    f[i] = *v;
                }
            }
            if self.comparisons.iter().all(|&(i, j)| f[i] > f[j]) {
                return Ok(f);
            }
        }
        Err(UuplError::Numerical {
            what: "exact preference likelihood",
            reason: "no point satisfies every comparison (the answers contradict each other)"
                .into(),
        })
    }

    /// Posterior mean and variance at each point of `x` from the samples:
    /// `Var f(x) = k(x, x) - b^T b + b^T Cov(x_samples) b`, `b = L^{-1} k_x`.
    pub fn predict(&self, x: Points<'_>) -> Result<(Vec<f64>, Vec<f64>)> {
        let mean = self.predict_mean(x)?;
        let m = self.store.len();
        let var = (0..x.len())
            .map(|r| {
                let p = x.row(r);
                let prior = self.kernel.eval(p, p);
                if self.weights.is_empty() {
                    return prior;
                }
                let mut b = Mat::from_fn(m, 1, |i, _| self.kernel.eval(p, self.store.get(i)));
                solve_lower(self.chol.as_ref(), b.as_mut());
                let btb: f64 = (0..m).map(|i| b[(i, 0)] * b[(i, 0)]).sum();
                let quad: f64 = (0..m)
                    .map(|i| {
                        b[(i, 0)] * (0..m).map(|j| self.x_cov[(i, j)] * b[(j, 0)]).sum::<f64>()
                    })
                    .sum();
                (prior - btb + quad).max(0.0)
            })
            .collect();
        Ok((mean, var))
    }

    /// Posterior mean at each point of `x` (the prior mean 0 before any answer).
    pub fn predict_mean(&self, x: Points<'_>) -> Result<Vec<f64>> {
        if self.store.dim > 0 && x.dim() != self.store.dim {
            return Err(UuplError::DimensionMismatch {
                what: "x",
                expected: self.store.dim,
                got: x.dim(),
            });
        }
        Ok((0..x.len())
            .map(|r| {
                self.weights
                    .iter()
                    .enumerate()
                    .map(|(m, w)| w * self.kernel.eval(x.row(r), self.store.get(m)))
                    .sum()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uupl_core::Rbf;

    /// Rejection sampling from N(0, K) on three points with f0 > f1 > f2.
    #[test]
    fn liness_samples_are_feasible_and_match_rejection_sampling() {
        let k = Rbf::from_gamma(0.5).unwrap();
        let pts = [[0.0], [0.7], [1.9]];
        let kmat = Mat::from_fn(3, 3, |i, j| k.eval(&pts[i], &pts[j]));
        let l = cholesky_lower(&kmat).unwrap();
        let cons = [(0usize, 1usize), (1, 2)];
        let g = Mat::from_fn(2, 3, |c, j| l[(cons[c].0, j)] - l[(cons[c].1, j)]);
        // a feasible start: f = (1, 0, -1) in whitened coordinates
        let mut x0 = Mat::from_fn(3, 1, |i, _| [1.0, 0.0, -1.0][i]);
        solve_lower(l.as_ref(), x0.as_mut());
        let draws = liness(&g, (0..3).map(|i| x0[(i, 0)]).collect(), 60_000, 500, 1).unwrap();
        let f = |x: &[f64]| -> Vec<f64> {
            (0..3)
                .map(|i| (0..=i).map(|j| l[(i, j)] * x[j]).sum())
                .collect()
        };
        let mut mean = [0.0; 3];
        for d in &draws {
            let fd = f(d);
            assert!(fd[0] > fd[1] && fd[1] > fd[2], "infeasible sample {fd:?}");
            for i in 0..3 {
                mean[i] += fd[i] / draws.len() as f64;
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (mut rmean, mut kept) = ([0.0; 3], 0usize);
        while kept < 60_000 {
            let x: Vec<f64> = (0..3).map(|_| gauss(&mut rng)).collect();
            let fd = f(&x);
            if fd[0] > fd[1] && fd[1] > fd[2] {
                kept += 1;
                for i in 0..3 {
                    rmean[i] += fd[i];
                }
            }
        }
        for i in 0..3 {
            rmean[i] /= kept as f64;
            assert!(
                (mean[i] - rmean[i]).abs() < 0.03,
                "coordinate {i}: LinESS {} vs rejection {}",
                mean[i],
                rmean[i]
            );
        }
    }

    /// Mean and variance of f(x0) under f(x0) > f(x1), against rejection sampling.
    #[test]
    fn predictive_moments_match_rejection_sampling() {
        let k = Rbf::from_gamma(0.5).unwrap();
        let mut m = ExactPreferenceModel::new(k.clone(), 40_000, 500);
        m.add(&[0.0], &[1.2]).unwrap();
        m.fit(5).unwrap();
        let probe = [0.0, 1.2, 0.6, 6.0];
        let (mean, var) = m.predict(Points::new(&probe, 1).unwrap()).unwrap();
        // rejection sampling of (f(0), f(1.2), f(0.6), f(6)) from the prior
        let pts = [[0.0], [1.2], [0.6], [6.0]];
        let kmat = Mat::from_fn(4, 4, |i, j| {
            k.eval(&pts[i], &pts[j]) + if i == j { 1e-10 } else { 0.0 }
        });
        let l = cholesky_lower(&kmat).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (mut s1, mut s2, mut n) = ([0.0; 4], [0.0; 4], 0.0);
        while n < 60_000.0 {
            let z: Vec<f64> = (0..4).map(|_| gauss(&mut rng)).collect();
            let f: Vec<f64> = (0..4)
                .map(|i| (0..=i).map(|j| l[(i, j)] * z[j]).sum())
                .collect();
            if f[0] > f[1] {
                n += 1.0;
                for i in 0..4 {
                    s1[i] += f[i];
                    s2[i] += f[i] * f[i];
                }
            }
        }
        for i in 0..4 {
            let (rm, rv) = (s1[i] / n, s2[i] / n - (s1[i] / n).powi(2));
            assert!(
                (mean[i] - rm).abs() < 0.03,
                "point {i}: mean {} vs {rm}",
                mean[i]
            );
            assert!(
                (var[i] - rv).abs() < 0.03,
                "point {i}: var {} vs {rv}",
                var[i]
            );
        }
    }

    #[test]
    fn exact_model_orders_answers_and_rejects_cycles() {
        let mut m = ExactPreferenceModel::new(Rbf::from_gamma(0.5).unwrap(), 300, 50);
        for i in 0..5 {
            m.add(&[i as f64 + 1.0], &[i as f64]).unwrap();
        }
        m.fit(3).unwrap();
        assert_eq!(m.latent_mean().len(), 6);
        // every comparison holds for the posterior mean at the data: f(i + 1) > f(i)
        let at = m
            .predict_mean(Points::new(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0], 1).unwrap())
            .unwrap();
        assert!(at.windows(2).all(|w| w[1] > w[0]), "{at:?}");
        // a cycle a > b > c > a has no feasible point
        let mut c = ExactPreferenceModel::new(Rbf::from_gamma(0.5).unwrap(), 100, 10);
        c.add(&[0.0], &[1.0]).unwrap();
        c.add(&[1.0], &[2.0]).unwrap();
        c.add(&[2.0], &[0.0]).unwrap();
        assert!(matches!(c.fit(0), Err(UuplError::Numerical { .. })));
        assert!(c.add(&[0.0], &[0.0]).is_err());
        assert!(c.add(&[f64::NAN], &[0.0]).is_err());
    }
}
