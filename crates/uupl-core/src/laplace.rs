//! The Laplace posterior (paper Sec. III-C, Eq. 7-11; Rasmussen & Williams Alg. 3.1/3.2).
//!
//! With `N` comparisons `c = (i, j, u_c)` over `M` unique points, `A` is the `N x M`
//! difference matrix (`A[c,i] = 1/u_c`, `A[c,j] = -1/u_c`), `z = A f`, and the
//! log-posterior is `sum_c ln Phi(z_c) - f^T K^{-1} f / 2`.
//!
//! At the mode `f = K A^T r(z)`, so the mode lies in the range of `K A^T`. Writing
//! `f = K A^T alpha` turns the problem into an `N`-dimensional one with the kernel in
//! comparison space `C = A K A^T`:
//!
//! `Psi(alpha) = sum_c ln Phi((C alpha)_c) - alpha^T C alpha / 2`,
//!
//! which is concave and needs neither `K^{-1}` nor jitter (repeated points simply share
//! an index). Newton's step, with `D = diag(r (z + r))`, `S = D^{1/2}`,
//! `B = I + S C S = L L^T` (eigenvalues `>= 1`, so Cholesky always succeeds), and
//! `beta = D z + r`, is
//!
//! `alpha_new = (I + D C)^{-1} beta = beta - S B^{-1} S C beta`,
//!
//! damped by a backtracking line search on `Psi`. Its fixed point is exactly
//! `alpha = r(C alpha)`, so the residual `max_c |alpha_c - r_c|` measures convergence.
//!
//! Prediction at `x`: mean `k_x^T A^T alpha`; covariance
//! `k(x, y) - v_x^T v_y` with `v_x = L^{-1} S A k_x` (R&W Eq. 3.24, the standard Laplace
//! covariance; the paper's Eq. 11 as printed is not, see the project notes).

use faer::Mat;

use crate::error::{Result, UuplError};
use crate::linalg;
use crate::normal;

/// Default convergence tolerance on `max |alpha - r|`.
pub const DEFAULT_TOLERANCE: f64 = 1e-10;
/// Default cap on Newton iterations.
pub const DEFAULT_MAX_ITERATIONS: usize = 100;

/// Newton settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct NewtonOptions {
    /// Stop when `max_c |alpha_c - r_c| <= tolerance * max(1, max_c |alpha_c|)`
    /// ([`DEFAULT_TOLERANCE`]). The mode equation `f = K A^T r` then holds to that bound
    /// times the largest absolute row sum of `K A^T` (Newton converges quadratically, so
    /// the last step usually lands far below it). The scale keeps the test attainable in
    /// floating point when very sharp scales `u_l` make some `alpha_c` large.
    ///
    /// Newton also stops when the residual has stagnated (it fell by less than half in an
    /// iteration) below the rounding floor `4 eps ||C||_inf max(1, max |alpha|)` of
    /// `z = C alpha`, and a residual below that floor counts as converged: sharp scales
    /// and contradicting answers about the same pair make `C` so large that no `alpha` in
    /// floating point meets an absolute `1e-10`.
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
    /// Newton iterations taken (0 if the start already satisfied the tolerance).
    pub iterations: usize,
    /// Final residual `max_c |alpha_c - r_c|`.
    pub residual: f64,
    /// Log of the unnormalised posterior at the mode, `Psi`.
    pub log_posterior: f64,
    /// Line-search step halvings over all iterations.
    pub step_halvings: usize,
    /// Whether the tolerance was met (or the residual stagnated at the rounding floor,
    /// see [`NewtonOptions::tolerance`]).
    pub converged: bool,
}

/// The Laplace approximation at a fixed `alpha` in comparison space.
#[derive(Debug, Clone)]
pub(crate) struct LaplaceState {
    /// `alpha` (equal to `r` at the mode).
    pub alpha: Vec<f64>,
    /// `S = D^{1/2}` at `alpha`.
    pub s: Vec<f64>,
    /// Lower Cholesky factor of `B = I + S C S`.
    pub l: Mat<f64>,
    /// Report of the fit that produced `alpha`.
    pub report: FitReport,
}

fn psi(z: &[f64], alpha: &[f64]) -> f64 {
    z.iter()
        .zip(alpha)
        .map(|(&zc, &ac)| normal::log_cdf(zc) - 0.5 * ac * zc)
        .sum()
}

/// `max(1, max_c |alpha_c|)`: the scale of the convergence test.
fn alpha_scale(alpha: &[f64]) -> f64 {
    alpha.iter().fold(1.0, |m: f64, a| m.max(a.abs()))
}

/// Largest absolute row sum of `c` (symmetric, so the column sums).
fn inf_norm(c: &Mat<f64>) -> f64 {
    (0..c.ncols())
        .map(|j| c.col_as_slice(j).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

fn residual(z: &[f64], alpha: &[f64]) -> f64 {
    z.iter()
        .zip(alpha)
        .map(|(&zc, &ac)| (ac - normal::inv_mills(zc)).abs())
        .fold(0.0, f64::max)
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
    linalg::cholesky_lower_in_place(&mut b)?;
    Ok(b)
}

/// Curvature factor `S = sqrt(D)` at `z`.
fn sqrt_curvature(z: &[f64]) -> Vec<f64> {
    z.iter()
        .map(|&zc| normal::inv_mills_and_curvature(zc).1.sqrt())
        .collect()
}

/// Runs Newton from `alpha0` on the comparison-space kernel `c`; returns the state at the
/// mode. On non-convergence returns the last iterate's state with `converged = false`.
pub(crate) fn fit(c: &Mat<f64>, alpha0: Vec<f64>, opts: &NewtonOptions) -> Result<LaplaceState> {
    let n = alpha0.len();
    debug_assert_eq!(c.nrows(), n);
    let mut alpha = alpha0;
    let mut z = vec![0.0; n];
    linalg::matvec(c.as_ref(), &alpha, &mut z);
    let (mut r, mut d) = (vec![0.0; n], vec![0.0; n]);
    let curvature = |z: &[f64], r: &mut [f64], d: &mut [f64]| {
        for k in 0..n {
            (r[k], d[k]) = normal::inv_mills_and_curvature(z[k]);
        }
    };
    let max_abs_diff = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    curvature(&z, &mut r, &mut d);
    let mut obj = psi(&z, &alpha);
    let mut res = max_abs_diff(&alpha, &r);
    let (mut iterations, mut halvings) = (0, 0);
    let (mut beta, mut t, mut delta, mut cdelta) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let (mut z_try, mut alpha_try) = (vec![0.0; n], vec![0.0; n]);
    let floor = 4.0 * f64::EPSILON * inf_norm(c);
    let mut stagnated = false;
    while res > opts.tolerance * alpha_scale(&alpha)
        && !stagnated
        && iterations < opts.max_iterations
    {
        iterations += 1;
        let s: Vec<f64> = d.iter().map(|v| v.sqrt()).collect();
        let l = factor_b(c, &s)?;
        for k in 0..n {
            beta[k] = d[k] * z[k] + r[k];
        }
        linalg::matvec(c.as_ref(), &beta, &mut t);
        for k in 0..n {
            t[k] *= s[k];
        }
        linalg::solve_llt_vec(&l, &mut t);
        for k in 0..n {
            delta[k] = beta[k] - s[k] * t[k] - alpha[k];
        }
        linalg::matvec(c.as_ref(), &delta, &mut cdelta);
        // directional derivative of Psi along delta: (r - alpha) . (C delta) >= 0
        let slope: f64 = (0..n).map(|k| (r[k] - alpha[k]) * cdelta[k]).sum();
        let slack = 8.0 * f64::EPSILON * (obj.abs() + 1.0);
        let mut step = 1.0;
        loop {
            for k in 0..n {
                alpha_try[k] = alpha[k] + step * delta[k];
                z_try[k] = z[k] + step * cdelta[k];
            }
            let obj_try = psi(&z_try, &alpha_try);
            if obj_try >= obj + 1e-4 * step * slope - slack || step < 1e-12 {
                obj = obj_try;
                break;
            }
            step *= 0.5;
            halvings += 1;
        }
        std::mem::swap(&mut alpha, &mut alpha_try);
        std::mem::swap(&mut z, &mut z_try);
        curvature(&z, &mut r, &mut d);
        let previous = res;
        res = max_abs_diff(&alpha, &r);
        stagnated = res <= floor * alpha_scale(&alpha) && res > 0.5 * previous;
    }
    // the state at the mode, from z recomputed without accumulated updates
    linalg::matvec(c.as_ref(), &alpha, &mut z);
    curvature(&z, &mut r, &mut d);
    let s: Vec<f64> = d.iter().map(|v| v.sqrt()).collect();
    let l = factor_b(c, &s)?;
    let res = max_abs_diff(&alpha, &r);
    let scale = alpha_scale(&alpha);
    let report = FitReport {
        iterations,
        residual: res,
        log_posterior: psi(&z, &alpha),
        step_halvings: halvings,
        // The recomputed `z = C alpha` may differ from the iterated one by rounding.
        converged: res <= opts.tolerance.max(floor) * scale,
    };
    Ok(LaplaceState {
        alpha,
        s,
        l,
        report,
    })
}

/// Rebuilds the state at a given `alpha` without iterating (used after deserialization).
pub(crate) fn state_at(
    c: &Mat<f64>,
    alpha: Vec<f64>,
    opts: &NewtonOptions,
) -> Result<LaplaceState> {
    let n = alpha.len();
    let mut z = vec![0.0; n];
    linalg::matvec(c.as_ref(), &alpha, &mut z);
    let res = residual(&z, &alpha);
    let s = sqrt_curvature(&z);
    let l = factor_b(c, &s)?;
    let scale = alpha_scale(&alpha);
    let floor = 4.0 * f64::EPSILON * inf_norm(c);
    let report = FitReport {
        iterations: 0,
        residual: res,
        log_posterior: psi(&z, &alpha),
        step_halvings: 0,
        converged: res <= opts.tolerance.max(floor) * scale,
    };
    Ok(LaplaceState {
        alpha,
        s,
        l,
        report,
    })
}

/// Log-likelihood `sum_c ln Phi((f_i - f_j) / u_c)` of latent values `f` at the unique
/// points, its gradient `A^T r` and its Hessian `-A^T D A` (row-major `M x M`), for
/// comparisons `(winner, loser, u)`.
///
/// The solver works in comparison space and never forms these; they are exposed for
/// checks and for methods built on the same likelihood (e.g. evidence maximisation).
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
        let (r, d) = normal::inv_mills_and_curvature(z);
        value += normal::log_cdf(z);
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

/// Laplace approximation of the log marginal likelihood (R&W Eq. 3.32) in comparison
/// space: `ln Z ~ Psi(alpha) - ln|B| / 2`, with `|B| = |I + S C S| = |I + K W|`.
pub(crate) fn log_evidence(state: &LaplaceState) -> f64 {
    let n = state.alpha.len();
    let logdet: f64 = (0..n).map(|i| state.l[(i, i)].ln()).sum();
    state.report.log_posterior - logdet
}

/// `d ln Z / d theta` for a hyperparameter `theta` with `dC = dC/dtheta` (R&W Sec. 5.5.1,
/// moved to comparison space). At the mode `Psi` is stationary in `alpha`, so its total
/// derivative is the explicit one, `(r - alpha/2)^T dC alpha`; `ln|I + D C|` changes
/// through `dC` and through `D(z)` with `dz = (I + C D)^{-1} dC alpha` (implicit
/// differentiation of `alpha = r(C alpha)`).
pub(crate) fn log_evidence_derivative(c: &Mat<f64>, state: &LaplaceState, dc: &Mat<f64>) -> f64 {
    let n = state.alpha.len();
    let alpha = &state.alpha;
    let s = &state.s;
    let mut z = vec![0.0; n];
    linalg::matvec(c.as_ref(), alpha, &mut z);
    let mut w = vec![0.0; n];
    linalg::matvec(dc.as_ref(), alpha, &mut w);
    let mut g_psi = 0.0;
    let mut dprime = vec![0.0; n];
    for k in 0..n {
        let (r, d) = normal::inv_mills_and_curvature(z[k]);
        g_psi += (r - 0.5 * alpha[k]) * w[k];
        dprime[k] = -d * (z[k] + r) + r * (1.0 - d);
    }
    // P = S B^{-1} S
    let mut linv = Mat::<f64>::identity(n, n);
    linalg::solve_lower(state.l.as_ref(), linv.as_mut(), faer::Par::Seq);
    let binv = linv.transpose() * &linv;
    let p = Mat::from_fn(n, n, |i, j| s[i] * binv[(i, j)] * s[j]);
    let tr_p_dc: f64 = (0..n)
        .map(|i| (0..n).map(|j| p[(i, j)] * dc[(j, i)]).sum::<f64>())
        .sum();
    // diag(C - C P C) and dz = w - C P w
    let pc = &p * c;
    let pw: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| p[(i, j)] * w[j]).sum())
        .collect();
    let mut cpw = vec![0.0; n];
    linalg::matvec(c.as_ref(), &pw, &mut cpw);
    let mut implicit = 0.0;
    for k in 0..n {
        let cm_kk = c[(k, k)] - (0..n).map(|j| c[(k, j)] * pc[(j, k)]).sum::<f64>();
        implicit += dprime[k] * (w[k] - cpw[k]) * cm_kk;
    }
    g_psi - 0.5 * (tr_p_dc + implicit)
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
