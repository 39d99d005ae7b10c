//! The Laplace posterior (paper Sec. III-C, Eq. 7-11; Rasmussen & Williams Alg. 3.1/3.2),
//! solved in *pair space*.
//!
//! The answers touch the latent values `f` (at the `M` unique points) only through the
//! gaps `y = A f` of the `P` distinct pairs that were compared (`A[p, lo] = 1`,
//! `A[p, hi] = -1`; see [`crate::likelihood`] for the per-pair log-likelihood `l_p`, its
//! derivative `g_p` and curvature `w_p`). The log-posterior is
//! `sum_p l_p(y_p) - f^T K^{-1} f / 2`.
//!
//! At the mode `f = K A^T g`, so the mode lies in the range of `K A^T`. Writing
//! `f = K A^T beta` turns the problem into a `P`-dimensional one with the kernel in pair
//! space `C = A K A^T` (entries are prior covariances of gaps: no `1/u` in them):
//!
//! `Psi(beta) = sum_p l_p((C beta)_p) - beta^T C beta / 2`.
//!
//! `Psi` is concave, and strictly concave in `f`; it needs neither `K^{-1}` nor jitter.
//! Newton's step for the fixed point `beta = g(C beta)`, with `W = diag(w)`, `S = W^{1/2}`
//! and `B = I + S C S = L L^T` (eigenvalues `>= 1`, so Cholesky succeeds), is
//!
//! `delta = (I + W C)^{-1} e = e - S B^{-1} S C e`, `e = g - beta`,
//!
//! damped by a backtracking line search on `Psi` whose acceptance test allows for the
//! rounding noise of `Psi` itself.
//!
//! **Convergence** is measured by the Newton decrement `lambda`, with
//! `lambda^2 = e^T C (I + W C)^{-1} e = grad^T (K^{-1} + A^T W A)^{-1} grad` for the
//! gradient `grad = A^T g - K^{-1} f` of the log-posterior in `f`: it is the distance of
//! the iterate from the mode measured in posterior standard deviations (to second order),
//! whatever the scales `u` and the kernel. A fit is converged when `lambda <= tolerance`;
//! the reported residual is `lambda` at the returned iterate, computed with that
//! iterate's own factorisation. Components of `beta` in the null space of `C` (cycles of
//! pairs) change neither `f` nor any prediction.
//!
//! Prediction at `x`: mean `k_x^T A^T beta`; covariance `k(x, y) - v_x^T v_y` with
//! `v_x = L^{-1} S A k_x` (R&W Eq. 3.24, the standard Laplace covariance; the paper's
//! Eq. 11 as printed is not, see the project notes).

use faer::Mat;

use crate::error::{Result, UuplError};
use crate::likelihood::{AnyLikelihood, PairAnswers};
use crate::linalg;

/// Default bound on the Newton decrement (posterior standard deviations).
pub const DEFAULT_TOLERANCE: f64 = 1e-6;
/// Default cap on Newton iterations.
pub const DEFAULT_MAX_ITERATIONS: usize = 100;
/// Smallest line-search step before Newton reports that it cannot make progress.
const MIN_STEP: f64 = 1.0 / (1u64 << 40) as f64;
/// Rounding error of the gaps, in posterior standard deviations, above which they are
/// recomputed with compensated sums.
const GAP_NOISE: f64 = 1e-11;
/// Full steps taken after convergence while they keep improving the decrement.
const MAX_POLISH: usize = 3;

/// Newton settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct NewtonOptions {
    /// Stop when the Newton decrement `lambda` (the distance from the mode in posterior
    /// standard deviations, see the [module docs](self)) is at most `tolerance`
    /// ([`DEFAULT_TOLERANCE`]). Newton converges quadratically, so the last step usually
    /// lands far below it.
    pub tolerance: f64,
    /// Give up (with [`UuplError::NotConverged`]) after this many iterations
    /// ([`DEFAULT_MAX_ITERATIONS`]).
    pub max_iterations: usize,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        Self {
            tolerance: DEFAULT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
        }
    }
}

impl NewtonOptions {
    pub(crate) fn validate(&self) -> Result<()> {
        crate::error::check_positive("tolerance", self.tolerance)?;
        if self.max_iterations == 0 {
            return Err(UuplError::InvalidParameter {
                name: "max_iterations",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

/// What a fit did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    /// Newton iterations taken, counting up to three polishing steps after the tolerance
    /// was met (also when a polishing step was discarded) and a cold restart's iterations
    /// (0 if the start was already converged far below the tolerance).
    pub iterations: usize,
    /// The Newton decrement at the returned mode: its distance from the exact mode in
    /// posterior standard deviations.
    pub residual: f64,
    /// Log of the unnormalised posterior at the mode, `Psi`.
    pub log_posterior: f64,
    /// Line-search step halvings over all iterations.
    pub step_halvings: usize,
    /// Whether the warm start failed and Newton was restarted from the prior mean.
    pub restarted: bool,
    /// Whether `residual <= tolerance`.
    pub converged: bool,
}

/// The problem Newton solves: the pair-space kernel, the answers and the scales.
pub(crate) struct Problem<'a> {
    /// `C = A K A^T` (`P x P`).
    pub c: &'a Mat<f64>,
    /// One entry per row of `C`.
    pub pairs: &'a [PairAnswers],
    /// `u_1 .. u_4`.
    pub u: [f64; 4],
    /// How probable each answer is at a given gap.
    pub likelihood: &'a AnyLikelihood,
}

/// The Laplace approximation at a fixed `beta` in pair space.
#[derive(Debug, Clone)]
pub(crate) struct LaplaceState {
    /// `beta` (equal to `g(C beta)` at the mode, up to null-space components of `C`).
    pub beta: Vec<f64>,
    /// The gaps `y = C beta` the state was computed from (compensated where that mattered).
    pub y: Vec<f64>,
    /// `S = W^{1/2}` at `beta`.
    pub s: Vec<f64>,
    /// Lower Cholesky factor of `B = I + S C S`.
    pub l: Mat<f64>,
    /// Report of the fit that produced `beta`.
    pub report: FitReport,
}

/// Everything Newton needs at one iterate.
struct Iterate {
    y: Vec<f64>,
    g: Vec<f64>,
    w: Vec<f64>,
    obj: f64,
    /// Sum of the magnitudes of the terms of `obj`: the scale of its rounding error.
    obj_scale: f64,
}

impl Problem<'_> {
    fn n(&self) -> usize {
        self.pairs.len()
    }

    /// `Psi` and its magnitude scale at `(beta, y)`; fills `g` and `w`.
    fn psi_and_derivatives(
        &self,
        beta: &[f64],
        y: &[f64],
        g: &mut [f64],
        w: &mut [f64],
    ) -> (f64, f64) {
        let (mut obj, mut scale) = (0.0, 0.0);
        for (p, pair) in self.pairs.iter().enumerate() {
            let t = pair.terms(self.likelihood, y[p], &self.u);
            let quad = 0.5 * beta[p] * y[p];
            obj += t.log_p - quad;
            scale += t.log_p.abs() + quad.abs();
            g[p] = t.g;
            w[p] = t.w;
        }
        (obj, scale)
    }

    /// `Psi` at `(beta, y)` (the same sum as [`Self::psi_and_derivatives`]).
    fn psi(&self, beta: &[f64], y: &[f64]) -> f64 {
        self.pairs
            .iter()
            .enumerate()
            .map(|(p, pair)| pair.log_p(self.likelihood, y[p], &self.u) - 0.5 * beta[p] * y[p])
            .sum()
    }

    /// The iterate at `beta`, with `y = C beta` computed afresh: in working precision when
    /// its rounding error is below [`GAP_NOISE`] posterior standard deviations of every
    /// gap (`eps (|C| |beta|)_p sqrt(w_p)`), else with compensated sums (cycles of sharp
    /// contradicting answers, where large `beta` cancel).
    fn at(&self, beta: &[f64]) -> Iterate {
        let n = self.n();
        let (mut y, mut mag) = (vec![0.0; n], vec![0.0; n]);
        linalg::matvec_with_magnitude(self.c.as_ref(), beta, &mut y, &mut mag);
        let (mut g, mut w) = (vec![0.0; n], vec![0.0; n]);
        let (mut obj, mut obj_scale) = self.psi_and_derivatives(beta, &y, &mut g, &mut w);
        let noisy = mag
            .iter()
            .zip(&w)
            .any(|(m, w)| f64::EPSILON * m * w.sqrt() > GAP_NOISE);
        if noisy {
            linalg::matvec_compensated(self.c.as_ref(), beta, &mut y);
            (obj, obj_scale) = self.psi_and_derivatives(beta, &y, &mut g, &mut w);
        }
        Iterate {
            y,
            g,
            w,
            obj,
            obj_scale,
        }
    }
}

/// `B = I + S C S` and its Cholesky factor.
fn factor_b(c: &Mat<f64>, s: &[f64]) -> Result<Mat<f64>> {
    let n = s.len();
    let mut b = Mat::zeros(n, n);
    for j in 0..n {
        let sj = s[j];
        // only the lower triangle is read by the factorisation
        let (cj, bj) = (&c.col_as_slice(j)[j..], &mut b.col_as_slice_mut(j)[j..]);
        for ((bij, cij), si) in bj.iter_mut().zip(cj).zip(&s[j..]) {
            *bij = si * cij * sj;
        }
        bj[0] += 1.0;
    }
    linalg::cholesky_lower_in_place(&mut b).map_err(|e| match e {
        UuplError::Numerical { reason, .. } => UuplError::Numerical {
            what: "Cholesky factorisation of I + S C S",
            reason: format!(
                "{reason}; the curvature reached {:.3e} (scales u far below the prior \
                 standard deviation of the compared gaps)",
                s.iter().fold(0.0f64, |m, v| m.max(v * v))
            ),
        },
        e => e,
    })?;
    Ok(b)
}

/// Factorisation, Newton direction and decrement at one iterate.
struct Direction {
    s: Vec<f64>,
    l: Mat<f64>,
    delta: Vec<f64>,
    c_delta: Vec<f64>,
    /// `lambda^2`, clamped at 0; infinite if it could not be computed.
    lambda2: f64,
}

fn direction(c: &Mat<f64>, beta: &[f64], it: &Iterate) -> Result<Direction> {
    let n = beta.len();
    let s: Vec<f64> = it.w.iter().map(|v| v.sqrt()).collect();
    let l = factor_b(c, &s)?;
    let e: Vec<f64> = it.g.iter().zip(beta).map(|(g, b)| g - b).collect();
    // delta = e - S B^{-1} S C e
    let mut t = vec![0.0; n];
    linalg::matvec(c.as_ref(), &e, &mut t);
    for k in 0..n {
        t[k] *= s[k];
    }
    linalg::solve_llt_vec(&l, &mut t);
    let delta: Vec<f64> = (0..n).map(|k| e[k] - s[k] * t[k]).collect();
    let mut c_delta = vec![0.0; n];
    linalg::matvec(c.as_ref(), &delta, &mut c_delta);
    let lambda2: f64 = e.iter().zip(&c_delta).map(|(a, b)| a * b).sum();
    Ok(Direction {
        s,
        l,
        delta,
        c_delta,
        // rounding can make it slightly negative; a non-finite decrement or objective
        // (overflow) never counts as converged
        lambda2: if lambda2.is_finite() && it.obj.is_finite() {
            lambda2.max(0.0)
        } else {
            f64::INFINITY
        },
    })
}

/// Runs damped Newton from `beta0`; returns the state at the last iterate, with
/// `converged = false` if the tolerance was not met within the iteration cap (or the line
/// search could not make progress).
pub(crate) fn fit(
    problem: &Problem<'_>,
    beta0: Vec<f64>,
    opts: &NewtonOptions,
) -> Result<LaplaceState> {
    debug_assert_eq!(problem.c.nrows(), problem.n());
    debug_assert_eq!(beta0.len(), problem.n());
    let tol2 = opts.tolerance * opts.tolerance;
    let mut beta = beta0;
    let (mut iterations, mut halvings) = (0, 0);
    let mut beta_try = vec![0.0; beta.len()];
    let mut y_try = vec![0.0; beta.len()];
    // A converged iterate that is not far below the tolerance gets further full steps
    // while they keep halving the decrement (quadratic convergence makes one usually
    // enough); at the rounding floor the best converged iterate is kept.
    let mut best: Option<(Vec<f64>, Iterate, Direction)> = None;
    let mut polish = 0;
    let (beta, it, dir) = loop {
        let it = problem.at(&beta);
        let dir = match direction(problem.c, &beta, &it) {
            Ok(d) => d,
            // a polishing step that cannot be factored: keep the converged iterate
            Err(e) => match best.take() {
                Some(b) => break b,
                None => return Err(e),
            },
        };
        if let Some(b) = best.take() {
            if dir.lambda2 > 0.25 * b.2.lambda2 {
                break b; // no longer improving: keep the converged iterate
            }
        }
        if dir.lambda2 <= tol2 {
            let improvable = dir.lambda2 > 1e-12 * tol2
                && polish < MAX_POLISH
                && iterations < opts.max_iterations;
            if improvable {
                iterations += 1;
                polish += 1;
                let next: Vec<f64> = beta.iter().zip(&dir.delta).map(|(b, d)| b + d).collect();
                best = Some((std::mem::replace(&mut beta, next), it, dir));
                continue;
            }
            break (beta, it, dir);
        }
        if iterations >= opts.max_iterations {
            break (beta, it, dir);
        }
        iterations += 1;
        // Armijo on Psi; a change within Psi's own rounding noise counts as no change, so
        // steps near the mode are never refused because of rounding.
        let slack = 64.0 * f64::EPSILON * (it.obj_scale + 1.0);
        let mut step = 1.0;
        let mut stuck = false;
        loop {
            for k in 0..beta.len() {
                beta_try[k] = beta[k] + step * dir.delta[k];
                y_try[k] = it.y[k] + step * dir.c_delta[k];
            }
            let obj_try = problem.psi(&beta_try, &y_try);
            if obj_try >= it.obj + 1e-4 * step * dir.lambda2 - slack {
                break;
            }
            step *= 0.5;
            halvings += 1;
            if step < MIN_STEP {
                stuck = true;
                break;
            }
        }
        if stuck {
            break (beta, it, dir);
        }
        std::mem::swap(&mut beta, &mut beta_try);
    };
    let report = FitReport {
        iterations,
        residual: dir.lambda2.sqrt(),
        log_posterior: it.obj,
        step_halvings: halvings,
        restarted: false,
        converged: dir.lambda2 <= tol2,
    };
    Ok(LaplaceState {
        beta,
        y: it.y,
        s: dir.s,
        l: dir.l,
        report,
    })
}

/// The state at a given `beta` without iterating (used after deserialization); exactly
/// what [`fit`] returns when it stops at `beta`.
pub(crate) fn state_at(
    problem: &Problem<'_>,
    beta: Vec<f64>,
    opts: &NewtonOptions,
) -> Result<LaplaceState> {
    fit(
        problem,
        beta,
        &NewtonOptions {
            tolerance: opts.tolerance,
            max_iterations: 0,
        },
    )
}

/// Log-likelihood `sum_c ln Phi((f_i - f_j) / u_c)` of latent values `f` at the unique
/// points, its gradient `A^T r` and its Hessian `-A^T D A` (row-major `M x M`), for
/// comparisons `(winner, loser, u)`.
///
/// The solver works in pair space and never forms these; they are exposed for checks and
/// for methods built on the same likelihood.
pub fn log_likelihood_derivatives(
    f: &[f64],
    comparisons: &[(usize, usize, f64)],
) -> (f64, Vec<f64>, Vec<f64>) {
    let m = f.len();
    let mut value = 0.0;
    let mut grad = vec![0.0; m];
    let mut hess = vec![0.0; m * m];
    for &(i, j, u) in comparisons {
        let z = (f[i] - f[j]) / u;
        let (r, d) = crate::normal::inv_mills_and_curvature(z);
        value += crate::normal::log_cdf(z);
        grad[i] += r / u;
        grad[j] -= r / u;
        let h = d / (u * u);
        hess[i * m + i] -= h;
        hess[j * m + j] -= h;
        hess[i * m + j] += h;
        hess[j * m + i] += h;
    }
    (value, grad, hess)
}

/// Laplace approximation of the log marginal likelihood (R&W Eq. 3.32) in pair space:
/// `ln Z ~ Psi(beta) - ln|B| / 2`, with `|B| = |I + S C S| = |I + K A^T W A|`.
pub(crate) fn log_evidence(state: &LaplaceState) -> f64 {
    let n = state.beta.len();
    let logdet: f64 = (0..n).map(|i| state.l[(i, i)].ln()).sum();
    state.report.log_posterior - logdet
}

/// The symmetric `P x P` matrix `M` with `d ln Z = sum_ij M_ij dC_ij` for every
/// symmetric change `dC` of the pair kernel (R&W Sec. 5.5.1, moved to pair space).
///
/// At the mode `Psi` is stationary in `beta`, so its total derivative is the explicit one,
/// `(g - beta/2)^T dC beta`. `ln|I + W C|` changes through `dC`, giving `tr(P dC) / 2` with
/// `P = S B^{-1} S`, and through `W(y)` with `dy = (I - C P) dC beta` (implicit
/// differentiation of `beta = g(C beta)`), giving `b^T dC beta / 2` with
/// `b = (I - P C) a`, `a_k = w'(y_k) (C - C P C)_kk`. So
/// `M = sym((g - beta/2 - b/2) beta^T) - P / 2`. One `O(P^3)` computation serves every
/// hyperparameter; each derivative is then an `O(P^2)` sum.
pub(crate) fn evidence_sensitivity(problem: &Problem<'_>, state: &LaplaceState) -> Mat<f64> {
    let c = problem.c;
    let n = state.beta.len();
    let (beta, s, y) = (&state.beta, &state.s, &state.y);
    // X = L^{-1} S and P = X^T X = S B^{-1} S. The gaps' posterior variance is
    // (C - C P C)_kk = (1 - (B^{-1})_kk) / s_k^2 = (1 - P_kk / s_k^2) / s_k^2, which
    // cancels when s_k^2 C_kk is small; there it is computed as C_kk - |(X C)_:k|^2.
    let mut x = Mat::<f64>::from_fn(n, n, |i, j| if i == j { s[i] } else { 0.0 });
    linalg::solve_lower(state.l.as_ref(), x.as_mut(), faer::Par::Seq);
    let mut p = Mat::<f64>::zeros(n, n);
    faer::linalg::matmul::matmul(
        p.as_mut(),
        faer::Accum::Replace,
        x.transpose(),
        x.as_ref(),
        1.0,
        faer::Par::Seq,
    );
    linalg::clear_upper_simd();
    let mut a = vec![0.0; n];
    let mut h = vec![0.0; n];
    let mut xc = vec![0.0; n];
    for (k, pair) in problem.pairs.iter().enumerate() {
        let s2 = s[k] * s[k];
        let post_var = if s2 * c[(k, k)] > 1e-3 {
            (1.0 - p[(k, k)] / s2) / s2
        } else {
            linalg::matvec(x.as_ref(), c.col_as_slice(k), &mut xc);
            c[(k, k)] - xc.iter().map(|t| t * t).sum::<f64>()
        };
        let lik = problem.likelihood;
        a[k] = pair.curvature_slope(lik, y[k], &problem.u) * post_var;
        h[k] = pair.terms(lik, y[k], &problem.u).g - 0.5 * beta[k];
    }
    // b = a - P C a
    let mut ca = vec![0.0; n];
    linalg::matvec(c.as_ref(), &a, &mut ca);
    let mut pca = vec![0.0; n];
    linalg::matvec(p.as_ref(), &ca, &mut pca);
    for k in 0..n {
        h[k] -= 0.5 * (a[k] - pca[k]);
    }
    Mat::from_fn(n, n, |i, j| {
        0.5 * (h[i] * beta[j] + h[j] * beta[i]) - 0.5 * p[(i, j)]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn likelihood_derivatives_match_finite_differences() {
        // comparison 2 has z = -40: an answer that contradicts f strongly
        let f = [0.3, -0.2, 1.1, -2.9];
        let comps = [
            (0, 1, 0.5),
            (1, 2, 2.0),
            (1, 2, 0.1),
            (0, 3, 0.7),
            (3, 2, 0.1),
        ];
        let (_, g, h) = log_likelihood_derivatives(&f, &comps);
        let z_min = comps
            .iter()
            .map(|&(i, j, u)| (f[i] - f[j]) / u)
            .fold(f64::INFINITY, f64::min);
        assert!(
            z_min <= -40.0,
            "test must reach the far tail, z_min = {z_min}"
        );
        let m = f.len();
        for k in 0..m {
            let eps = 1e-6;
            let mut fp = f;
            let mut fm = f;
            fp[k] += eps;
            fm[k] -= eps;
            let (vp, gp, _) = log_likelihood_derivatives(&fp, &comps);
            let (vm, gm, _) = log_likelihood_derivatives(&fm, &comps);
            let fd = (vp - vm) / (2.0 * eps);
            assert!(
                (fd - g[k]).abs() < 1e-6 * (1.0 + g[k].abs()),
                "grad {k}: {fd} vs {}",
                g[k]
            );
            for l in 0..m {
                let fdh = (gp[l] - gm[l]) / (2.0 * eps);
                assert!(
                    (fdh - h[l * m + k]).abs() < 1e-5 * (1.0 + h[l * m + k].abs()),
                    "hess {l},{k}: {fdh} vs {}",
                    h[l * m + k]
                );
            }
        }
    }
}
