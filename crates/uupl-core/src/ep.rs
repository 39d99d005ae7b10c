//! Expectation propagation (EP) for the evidence of the answers: the criterion the
//! lengthscales are fitted by ([`crate::hyperparameters`]). The posterior the model predicts
//! with stays the paper's Laplace approximation; EP only scores hyperparameters.
//!
//! **Why not the Laplace evidence.** The designed levels give some answers a very sharp
//! likelihood (the rising branch gives "very uncertain" `u_4 ~ 0.008` prior standard
//! deviations). For such a near-step `Phi(y / u)` the Laplace evidence is far too low:
//! its `-ln|I + K W| / 2` term charges about `ln(C_kk / u^2) / 2` nats per answer, while
//! the exact evidence of a lone answer is `Phi(0) = 1/2` whatever `C_kk`. The charge grows
//! as the lengthscales shrink (larger gap variances `C_kk`), so maximising the Laplace
//! evidence drives the lengthscales to the flat-function limit, where every answer is a
//! coin flip. EP matches the first two moments of each answer's tilted distribution and
//! is exact for a lone answer; its evidence peaks at lengthscales that predict well (see
//! `docs/hyperparameters.md` for the measurements).
//!
//! **The algorithm** (Rasmussen & Williams 2006, Sec. 3.6, Alg. 3.5, in pair space).
//! The latent gaps `y = A f` of the `P` distinct pairs have prior `N(0, C)`. Every answer
//! `i` is a site `Phi(s_i y_p / u_i)` on its pair's gap (`s_i = +1` when the pair's first
//! point won), approximated by `exp(-tau_i y_p^2 / 2 + nu_i y_p)`. Sequential sweeps
//! update one site at a time by a rank-one change of the posterior covariance. The
//! changes are collected and applied 32 at a time by one matrix product on the lower
//! triangle (a site reads its column of the current covariance from the stored lower
//! triangle and the pending changes); every 16 sweeps on long runs the covariance is
//! recomputed from `B = I + S^{1/2} C S^{1/2}` (`S = diag(sum of tau on each pair)`) for
//! stability, and at the end only `B` is factored afresh (for `ln|B|` and the gradient).
//! Probit sites are log-concave, so every `tau_i >= 0` and `B` is positive definite.
//!
//! **The evidence and its gradient.** With the cavities `N(m_i, v_i)` at convergence,
//!
//! `ln Z = sum_i [ln Phi(z_i) + ln(1 + v_i tau_i) / 2 - (m_i / v_i + nu_i)^2 /
//! (2 (1 / v_i + tau_i)) + m_i^2 / (2 v_i)] - ln|B| / 2 + nu^T Sigma nu / 2`,
//!
//! and at the EP fixed point `d ln Z = sum M_pq dC_pq` with
//! `M = (b b^T - S^{1/2} B^{-1} S^{1/2}) / 2`, `b = nu - S^{1/2} B^{-1} S^{1/2} C nu`
//! (R&W Eq. 5.27): the same contraction as the Laplace sensitivity.

use faer::Mat;

use crate::error::{Result, UuplError};
use crate::likelihood::{AnyLikelihood, Likelihood, Outcome};
use crate::linalg;

/// Sweeps at most.
const MAX_SWEEPS: usize = 200;
/// A sweep that changes no site's `tau` or `nu` by more than this (relative to
/// `max(1, |value|)`) ends the iteration. On the N = 200 6-D bench, 1e-3 runs 17% fewer
/// sweeps than 1e-4 and fits the same lengthscales to four digits (objective -49.885455
/// at both); 1e-4 had saved a quarter of the sweeps of 1e-6.
const TOLERANCE: f64 = 1e-3;
/// The posterior is recomputed from scratch every this many sweeps (in pair space only
/// `B`'s factor at the end; point space recomputes it there too).
const RECOMPUTE_EVERY: usize = 16;
/// Rank-one updates of the posterior covariance collected before one matrix product
/// applies them.
const BLOCK: usize = 32;

/// One answer as an EP site: `p(outcome | y_pair / u)` under the model's likelihood.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Site {
    /// Index of the pair (row of `C`).
    pub pair: usize,
    /// The answer, seen from the pair's first (smaller) point.
    pub outcome: Outcome,
    /// The answer's scale `u_l`.
    pub u: f64,
    /// The answer's level (read only by level-aware likelihoods,
    /// [`Likelihood::level_average`]).
    pub level: crate::levels::Level,
}

/// What [`evidence`] found.
#[derive(Debug, Clone)]
pub(crate) struct EpEvidence {
    /// `ln Z_EP`.
    pub log_evidence: f64,
    /// `M` with `d ln Z = sum M_pq dC_pq`.
    pub sensitivity: Mat<f64>,
    /// `sum_i (d ln Zhat_i / d u_i) / u_i` over the sites at their cavities: with every
    /// site's scale `u_i = sqrt(u_l^2 + sigma^2)`, `d ln Z / d sigma = sigma *
    /// scale_slope` (at the fixed point only the explicit dependence remains).
    pub scale_slope: f64,
    /// The converged site parameters `(tau_i, nu_i)`, to warm-start the next call.
    pub sites: Vec<(f64, f64)>,
    /// Sweeps run (read by the tests).
    #[cfg_attr(not(test), allow(dead_code))]
    pub sweeps: usize,
}

/// The posterior in pair space for given site totals: `L` (Cholesky factor of `B`),
/// the square roots `S^{1/2}` of the totals, `Sigma`, `mu`.
struct Posterior {
    l: Mat<f64>,
    sq: Vec<f64>,
    sigma: Mat<f64>,
    mu: Vec<f64>,
}

impl Posterior {
    /// `X^T X` for `X = L^{-1} S^{1/2}`, which [`finish`] reads (the sweeps need only
    /// `Sigma`): `X` is lower triangular, `L^{-1}` with its columns scaled.
    fn xtx(&self) -> Mat<f64> {
        let n = self.sq.len();
        let mut x = Mat::<f64>::zeros(n, n);
        faer::linalg::triangular_inverse::invert_lower_triangular(
            x.as_mut(),
            self.l.as_ref(),
            faer::Par::Seq,
        );
        linalg::clear_upper_simd();
        for (j, s) in self.sq.iter().enumerate() {
            x.col_as_slice_mut(j)[j..].iter_mut().for_each(|v| *v *= s);
        }
        linalg::lower_gram(&x)
    }
}

/// `(L, S^{1/2})`: the Cholesky factor of `B = I + S^{1/2} C S^{1/2}` for site totals
/// `tau`.
fn factor_b(c: &Mat<f64>, tau: &[f64]) -> Result<(Mat<f64>, Vec<f64>)> {
    let n = tau.len();
    let sq: Vec<f64> = tau.iter().map(|t| t.max(0.0).sqrt()).collect();
    let mut b = Mat::<f64>::from_fn(n, n, |i, j| {
        sq[i] * c[(i, j)] * sq[j] + if i == j { 1.0 } else { 0.0 }
    });
    linalg::cholesky_lower_in_place(&mut b).map_err(|_| UuplError::Numerical {
        what: "EP",
        reason: "I + S^1/2 C S^1/2 is not positive definite".into(),
    })?;
    // the factor's upper triangle is left as it was: clear it
    for j in 1..n {
        b.col_as_slice_mut(j)[..j].iter_mut().for_each(|v| *v = 0.0);
    }
    Ok((b, sq))
}

fn posterior(c: &Mat<f64>, tau: &[f64], nu: &[f64]) -> Result<Posterior> {
    let n = tau.len();
    let (l, sq) = factor_b(c, tau)?;
    // V = L^{-1} S^{1/2} C by one solve;  Sigma = C - V^T V
    let mut v = Mat::<f64>::from_fn(n, n, |i, j| sq[i] * c[(i, j)]);
    linalg::solve_lower(l.as_ref(), v.as_mut(), faer::Par::Seq);
    let (sigma, mu) = covariance_and_mean(c, &v, nu);
    Ok(Posterior { l, sq, sigma, mu })
}

/// `Sigma = prior - V^T V` and `mu = Sigma h`: the posterior of either space from
/// `V = L^{-1} S^{1/2} C` (pair) or `L^{-1} R K` (point).
fn covariance_and_mean(prior: &Mat<f64>, v: &Mat<f64>, h: &[f64]) -> (Mat<f64>, Vec<f64>) {
    let mut sigma = prior.clone();
    linalg::symmetric_product_add(sigma.as_mut(), v.transpose(), v.as_ref(), -1.0);
    let mut mu = vec![0.0; prior.nrows()];
    linalg::matvec(sigma.as_ref(), h, &mut mu);
    (sigma, mu)
}

/// The starting site parameters: `warm` when it has one per site, else zeros.
fn initial_params(sites: &[Site], warm: Option<&[(f64, f64)]>) -> Vec<(f64, f64)> {
    match warm {
        Some(w) if w.len() == sites.len() => w.to_vec(),
        _ => vec![(0.0, 0.0); sites.len()],
    }
}

/// The site totals `(tau, nu)` on each of `pairs` pairs.
fn totals(sites: &[Site], params: &[(f64, f64)], pairs: usize) -> (Vec<f64>, Vec<f64>) {
    let (mut tau, mut nu) = (vec![0.0; pairs], vec![0.0; pairs]);
    for (s, (t, v)) in sites.iter().zip(params) {
        tau[s.pair] += t;
        nu[s.pair] += v;
    }
    (tau, nu)
}

/// The EP posterior at the fixed point, in the terms [`finish`] reads: `marginals` the
/// `(mean, variance)` of each pair's gap, `l` the Cholesky factor of `B`, `x` as in
/// [`covariance_and_mean`], `prior` the space's prior covariance, `h` the site means
/// lifted to the space and `mu` the posterior mean there.
struct FixedPoint<'a> {
    marginals: Vec<(f64, f64)>,
    l: &'a Mat<f64>,
    /// `X^T X`.
    xtx: Mat<f64>,
    prior: &'a Mat<f64>,
    h: &'a [f64],
    mu: &'a [f64],
}

/// `ln Z` from the cavities at the fixed point, and the sensitivity
/// `M = (b b^T - X^T X) / 2`, `b = h - X^T X prior h` (R&W Eq. 5.27; the same formula in
/// both spaces).
fn finish(
    lik: &AnyLikelihood,
    sites: &[Site],
    params: Vec<(f64, f64)>,
    fp: FixedPoint<'_>,
    sweeps: usize,
) -> Result<EpEvidence> {
    let mut log_z = 0.0;
    let mut scale_slope = 0.0;
    for (i, site) in sites.iter().enumerate() {
        let (mean, var) = fp.marginals[site.pair];
        let (ti, vi) = params[i];
        let Some((m, v)) = cavity(mean, var, ti, vi) else {
            return Err(UuplError::Numerical {
                what: "EP",
                reason: "a cavity variance is not positive".into(),
            });
        };
        let (lz, _, _) = site_update(lik, site, m, v);
        scale_slope += log_average_scale_slope(lik, site, m, v) / site.u;
        log_z += lz + 0.5 * (v * ti).ln_1p() - 0.5 * (m / v + vi).powi(2) / (1.0 / v + ti)
            + 0.5 * m * m / v;
    }
    let log_det_half: f64 = (0..fp.l.nrows()).map(|k| fp.l[(k, k)].ln()).sum();
    let quad: f64 = fp.h.iter().zip(fp.mu).map(|(a, b)| a * b).sum();
    log_z += -log_det_half + 0.5 * quad;
    let n = fp.prior.nrows();
    let r = fp.xtx;
    let mut ch = vec![0.0; n];
    linalg::matvec(fp.prior.as_ref(), fp.h, &mut ch);
    let mut rch = vec![0.0; n];
    linalg::matvec(r.as_ref(), &ch, &mut rch);
    let b: Vec<f64> = fp.h.iter().zip(&rch).map(|(a, x)| a - x).collect();
    let sensitivity = Mat::from_fn(n, n, |i, j| 0.5 * (b[i] * b[j] - r[(i, j)]));
    if !log_z.is_finite() {
        return Err(UuplError::Numerical {
            what: "EP",
            reason: "the evidence is not finite".into(),
        });
    }
    Ok(EpEvidence {
        log_evidence: log_z,
        sensitivity,
        scale_slope,
        sites: params,
        sweeps,
    })
}

/// Relative step of the central difference in [`log_average_scale_slope`].
const SCALE_STEP: f64 = 1e-4;

/// `d ln Zhat / d u` of a site with cavity `(m, v)`, by a central difference of the
/// likelihood's Gaussian average in its scale (closed form for the probit family,
/// deterministic quadrature otherwise, so the difference is smooth): relative error about
/// `SCALE_STEP^2`. 0 where either side cannot be evaluated.
fn log_average_scale_slope(lik: &AnyLikelihood, site: &Site, m: f64, v: f64) -> f64 {
    let h = SCALE_STEP * site.u;
    let at = |u: f64| {
        lik.level_average(site.outcome, site.level, m, v, u)
            .map(|a| a.log_z)
    };
    match (at(site.u + h), at(site.u - h)) {
        (Some(a), Some(b)) if a.is_finite() && b.is_finite() => (a - b) / (2.0 * h),
        _ => 0.0,
    }
}

/// `sigma -= U[:, ..m] diag(k[..m]) U[:, ..m]^T` (one matrix product) on the lower
/// triangle, the only one the sweeps read ([`lower_column`]).
fn fold(sigma: &mut Mat<f64>, u: &Mat<f64>, k: &[f64], m: usize) {
    if m == 0 {
        return;
    }
    let n = sigma.nrows();
    let uk = Mat::<f64>::from_fn(n, m, |i, j| u[(i, j)] * k[j]);
    linalg::lower_product_add(
        sigma.as_mut(),
        uk.as_ref(),
        u.as_ref().subcols(0, m).transpose(),
        -1.0,
    );
}

/// Column `p` of a symmetric matrix from its lower triangle: row `p` left of the
/// diagonal, column `p` from it down.
fn lower_column(sigma: &Mat<f64>, p: usize, col: &mut [f64]) {
    for (i, c) in col[..p].iter_mut().enumerate() {
        *c = sigma[(p, i)];
    }
    col[p..].copy_from_slice(&sigma.col_as_slice(p)[p..]);
}

/// The cavity `(m, v)` of site `i` (parameters `(tau_i, nu_i)`) on a pair with
/// posterior mean `mu` and variance `s2`; `None` if it is not a proper Gaussian.
fn cavity(mu: f64, s2: f64, tau_i: f64, nu_i: f64) -> Option<(f64, f64)> {
    let tc = 1.0 / s2 - tau_i;
    if !(tc > 0.0 && tc.is_finite()) {
        return None;
    }
    let v = 1.0 / tc;
    Some(((mu / s2 - nu_i) * v, v))
}

/// `(ln Zhat, new tau, new nu)` of a site with cavity `(m, v)`: the tilted moments
/// `m + v d1` and `v + v^2 d2` from the likelihood's Gaussian average.
fn site_update(lik: &AnyLikelihood, site: &Site, m: f64, v: f64) -> (f64, f64, f64) {
    let Some(a) = lik.level_average(site.outcome, site.level, m, v, site.u) else {
        // an outcome the likelihood does not have is refused when the answer is added
        return (f64::NEG_INFINITY, 0.0, 0.0);
    };
    let mean = m + v * a.d1;
    let var = v + v * v * a.d2;
    let log_z = a.log_z;
    let var = var.max(v * 1e-300).max(f64::MIN_POSITIVE);
    let tau = (1.0 / var - 1.0 / v).max(0.0);
    let nu = mean / var - m / v;
    (log_z, tau, nu)
}

/// The EP evidence of `sites` under the pair-space prior `N(0, c)`, starting from
/// `warm` site parameters when given (one `(tau, nu)` per site).
pub(crate) fn evidence(
    c: &Mat<f64>,
    sites: &[Site],
    lik: &AnyLikelihood,
    warm: Option<&[(f64, f64)]>,
) -> Result<EpEvidence> {
    let n = c.nrows();
    let mut params = initial_params(sites, warm);
    let (mut tau, mut nu) = totals(sites, &params, n);
    let mut post = posterior(c, &tau, &nu)?;
    let mut sweeps = 0;
    let mut col = vec![0.0; n];
    // the rank-one changes of Sigma since it was last written: Sigma = sigma - U diag(k) U^T
    // (U's columns are the columns of Sigma at each update); they are folded into sigma by
    // one matrix product every BLOCK updates, so a site costs O(P BLOCK) plus its share of
    // the product instead of an O(P^2) pass over the whole matrix
    let block = BLOCK.min(n.max(1));
    let mut u = Mat::<f64>::zeros(n, block);
    let mut ks = vec![0.0; block];
    let mut pending = 0;
    while sweeps < MAX_SWEEPS {
        sweeps += 1;
        let mut change: f64 = 0.0;
        for (i, site) in sites.iter().enumerate() {
            let p = site.pair;
            // the current column p of Sigma
            lower_column(&post.sigma, p, &mut col);
            for j in 0..pending {
                let w = ks[j] * u[(p, j)];
                if w != 0.0 {
                    for (x, uj) in col.iter_mut().zip(u.col_as_slice(j)) {
                        *x -= w * uj;
                    }
                }
            }
            let (ti, vi) = params[i];
            let Some((m, v)) = cavity(post.mu[p], col[p], ti, vi) else {
                continue;
            };
            let (_, t_new, v_new) = site_update(lik, site, m, v);
            let (dt, dv) = (t_new - ti, v_new - vi);
            change = change
                .max(dt.abs() / ti.abs().max(1.0))
                .max(dv.abs() / vi.abs().max(1.0));
            params[i] = (t_new, v_new);
            tau[p] += dt;
            nu[p] += dv;
            // Sigma <- Sigma - k s s^T with s = Sigma_:p, k = dt / (1 + dt s_p); and
            // mu = Sigma nu follows in O(P): mu' = mu - k (s^T nu_old) s + dv (1 - k s_p) s
            let k = dt / (1.0 + dt * col[p]);
            let s_nu: f64 = col.iter().zip(&nu).map(|(a, b)| a * b).sum::<f64>() - col[p] * dv;
            let coef = -k * s_nu + dv * (1.0 - k * col[p]);
            for (m, c) in post.mu.iter_mut().zip(&col) {
                *m += coef * c;
            }
            if k != 0.0 {
                u.col_as_slice_mut(pending).copy_from_slice(&col);
                ks[pending] = k;
                pending += 1;
                if pending == block {
                    fold(&mut post.sigma, &u, &ks, pending);
                    pending = 0;
                }
            }
        }
        fold(&mut post.sigma, &u, &ks, pending);
        pending = 0;
        (tau, nu) = totals(sites, &params, n);
        // on long runs Sigma and mu are recomputed from B now and then (undoing the
        // updates' rounding)
        if change <= TOLERANCE {
            // the swept Sigma and mu are the posterior of the final sites (every update
            // was an exact rank-one change, and the drift of a few sweeps is far below
            // the tolerance); ln|B| and X^T X need only B's factor afresh
            (post.l, post.sq) = factor_b(c, &tau)?;
            break;
        }
        if sweeps % RECOMPUTE_EVERY == 0 || sweeps == MAX_SWEEPS {
            post = posterior(c, &tau, &nu)?;
        }
    }
    let marginals = (0..n).map(|p| (post.mu[p], post.sigma[(p, p)])).collect();
    let fp = FixedPoint {
        marginals,
        l: &post.l,
        xtx: post.xtx(),
        prior: c,
        h: &nu,
        mu: &post.mu,
    };
    finish(lik, sites, params, fp, sweeps)
}

/// The EP posterior in point space: `L` (Cholesky factor of `B = I + R K R^T` with
/// `R^T R = A^T diag(tau) A`), `X = L^{-1} R`, `Sigma = K - (X K)^T (X K)` and
/// `mu = Sigma h`, `h = A^T nu`.
struct PointPosterior {
    l: Mat<f64>,
    x: Mat<f64>,
    sigma: Mat<f64>,
    mu: Vec<f64>,
}

/// `A^T v` for the pairs `(lo, hi)`.
fn lift(m: usize, pairs: &[(usize, usize)], v: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; m];
    for (&(lo, hi), x) in pairs.iter().zip(v) {
        out[lo] += x;
        out[hi] -= x;
    }
    out
}

fn point_posterior(
    k: &Mat<f64>,
    pairs: &[(usize, usize)],
    tau: &[f64],
    nu: &[f64],
) -> Result<PointPosterior> {
    let m = k.nrows();
    let r = crate::laplace::curvature_factor(m, pairs.iter().copied(), tau)?;
    let l = crate::laplace::factor_point_b(k, &r, tau).map_err(|_| UuplError::Numerical {
        what: "EP",
        reason: "I + R K R^T is not positive definite".into(),
    })?;
    let mut x = r;
    linalg::solve_lower(l.as_ref(), x.as_mut(), faer::Par::Seq);
    let v = linalg::product(x.as_ref(), k.as_ref());
    let (sigma, mu) = covariance_and_mean(k, &v, &lift(m, pairs, nu));
    Ok(PointPosterior { l, x, sigma, mu })
}

/// The EP evidence of `sites` in point space: the prior `f ~ N(0, k)` over the unique
/// points and every site on its pair's gap `f_lo - f_hi` (`pairs[site.pair]`). The same
/// fixed point and evidence as [`evidence`] on `C = A K A^T`, at `O(M^2)` per site
/// instead of `O(P^2)`: the solver's choice when the answers outnumber the items. The
/// sensitivity is `M x M` with `d ln Z = sum M_ij dK_ij`:
/// `M = (b b^T - X^T X) / 2`, `b = h - X^T X K h` (R&W Eq. 5.27 with `S^{1/2}`
/// replaced by `R`).
pub(crate) fn evidence_points(
    k: &Mat<f64>,
    pairs: &[(usize, usize)],
    sites: &[Site],
    lik: &AnyLikelihood,
    warm: Option<&[(f64, f64)]>,
) -> Result<EpEvidence> {
    let (m, np) = (k.nrows(), pairs.len());
    let mut params = initial_params(sites, warm);
    let (mut tau, mut nu) = totals(sites, &params, np);
    let mut post = point_posterior(k, pairs, &tau, &nu)?;
    let mut h = lift(m, pairs, &nu);
    let mut sweeps = 0;
    let mut s = vec![0.0; m];
    while sweeps < MAX_SWEEPS {
        sweeps += 1;
        let mut change: f64 = 0.0;
        for (i, site) in sites.iter().enumerate() {
            let (lo, hi) = pairs[site.pair];
            // s = Sigma a_p, the gap's covariance with every point
            for (j, sj) in s.iter_mut().enumerate() {
                *sj = post.sigma[(j, lo)] - post.sigma[(j, hi)];
            }
            let s2 = s[lo] - s[hi];
            let (ti, vi) = params[i];
            let Some((mc, vc)) = cavity(post.mu[lo] - post.mu[hi], s2, ti, vi) else {
                continue;
            };
            let (_, t_new, v_new) = site_update(lik, site, mc, vc);
            let (dt, dv) = (t_new - ti, v_new - vi);
            change = change
                .max(dt.abs() / ti.abs().max(1.0))
                .max(dv.abs() / vi.abs().max(1.0));
            params[i] = (t_new, v_new);
            tau[site.pair] += dt;
            nu[site.pair] += dv;
            // Sigma <- Sigma - kk s s^T; mu' = mu + (dv (1 - kk s2) - kk s^T h_old) s
            let kk = dt / (1.0 + dt * s2);
            let s_h: f64 = s.iter().zip(&h).map(|(a, b)| a * b).sum();
            h[lo] += dv;
            h[hi] -= dv;
            let coef = dv * (1.0 - kk * s2) - kk * s_h;
            for (mu, sj) in post.mu.iter_mut().zip(&s) {
                *mu += coef * sj;
            }
            if kk != 0.0 {
                for j in 0..m {
                    let f = kk * s[j];
                    if f != 0.0 {
                        for (x, si) in post.sigma.col_as_slice_mut(j).iter_mut().zip(&s) {
                            *x -= f * si;
                        }
                    }
                }
            }
        }
        (tau, nu) = totals(sites, &params, np);
        h = lift(m, pairs, &nu);
        let converged = change <= TOLERANCE;
        if converged || sweeps % RECOMPUTE_EVERY == 0 || sweeps == MAX_SWEEPS {
            post = point_posterior(k, pairs, &tau, &nu)?;
        }
        if converged {
            break;
        }
    }
    let marginals = pairs
        .iter()
        .map(|&(lo, hi)| {
            let var = post.sigma[(lo, lo)] + post.sigma[(hi, hi)] - 2.0 * post.sigma[(lo, hi)];
            (post.mu[lo] - post.mu[hi], var)
        })
        .collect();
    let fp = FixedPoint {
        marginals,
        l: &post.l,
        xtx: {
            let mut r = Mat::<f64>::zeros(m, m);
            linalg::symmetric_product_add(r.as_mut(), post.x.transpose(), post.x.as_ref(), 1.0);
            r
        },
        prior: k,
        h: &h,
        mu: &post.mu,
    };
    finish(lik, sites, params, fp, sweeps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normal;

    fn site(pair: usize, sign: f64, u: f64) -> Site {
        let outcome = if sign > 0.0 {
            Outcome::First
        } else {
            Outcome::Second
        };
        Site {
            pair,
            outcome,
            u,
            level: crate::levels::Level::VeryConfident,
        }
    }

    fn evidence(c: &Mat<f64>, sites: &[Site], warm: Option<&[(f64, f64)]>) -> Result<EpEvidence> {
        super::evidence(c, sites, &AnyLikelihood::Probit, warm)
    }

    #[test]
    fn one_answer_is_exact() {
        // the exact evidence of one answer is Phi(0) = 1/2 for any gap variance and u
        for (cv, u) in [(2.0, 0.01), (0.3, 1.0), (50.0, 1e-3)] {
            let c = Mat::from_fn(1, 1, |_, _| cv);
            let e = evidence(&c, &[site(0, 1.0, u)], None).unwrap();
            assert!(
                (e.log_evidence - 0.5f64.ln()).abs() < 1e-10,
                "{}",
                e.log_evidence
            );
        }
    }

    #[test]
    fn two_answers_on_one_pair_match_quadrature() {
        // Z = int N(y | 0, c) Phi(y / u1) Phi(s y / u2) dy by the trapezoid rule
        for (cv, u1, u2, s) in [
            (1.5f64, 0.3, 0.7, 1.0),
            (1.5, 0.3, 0.7, -1.0),
            (4.0, 0.05, 1.0, -1.0),
        ] {
            let sd: f64 = cv.sqrt();
            let (lo, hi, k) = (-12.0 * sd, 12.0 * sd, 200_000);
            let h = (hi - lo) / k as f64;
            let exact: f64 = (0..=k)
                .map(|j| {
                    let y = lo + h * j as f64;
                    let w = if j == 0 || j == k { 0.5 } else { 1.0 };
                    w * normal::pdf(y / sd) / sd * normal::cdf(y / u1) * normal::cdf(s * y / u2)
                })
                .sum::<f64>()
                * h;
            let c = Mat::from_fn(1, 1, |_, _| cv);
            let e = evidence(&c, &[site(0, 1.0, u1), site(0, s, u2)], None).unwrap();
            // EP is not exact for two sites; agreeing and contradicting answers both close
            let err = (e.log_evidence - exact.ln()).abs();
            assert!(
                err < 0.05,
                "c = {cv}, s = {s}: EP {} vs {}",
                e.log_evidence,
                exact.ln()
            );
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        // three pairs with correlated gaps; d ln Z / d t for C(t) = C0 + t D
        let c0 = Mat::from_fn(3, 3, |i, j| {
            [[2.0, 0.8, -0.3], [0.8, 1.5, 0.4], [-0.3, 0.4, 1.0]][i][j]
        });
        let d = Mat::from_fn(3, 3, |i, j| {
            [[0.5, 0.1, 0.2], [0.1, -0.3, 0.05], [0.2, 0.05, 0.4]][i][j]
        });
        let sites = [
            site(0, 1.0, 0.2),
            site(1, -1.0, 0.05),
            site(2, 1.0, 1.0),
            site(0, -1.0, 0.7),
        ];
        let at = |t: f64| evidence(&(&c0 + &d * t), &sites, None).unwrap();
        let e = at(0.0);
        let analytic: f64 = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| e.sensitivity[(i, j)] * d[(i, j)])
            .sum();
        let h = 1e-5;
        let fd = (at(h).log_evidence - at(-h).log_evidence) / (2.0 * h);
        assert!(
            (analytic - fd).abs() < 1e-5 * (1.0 + fd.abs()),
            "{analytic} vs {fd}"
        );
    }

    #[test]
    fn blocked_updates_keep_the_gradient_exact_on_a_larger_problem() {
        // 40 pairs and 70 answers (more than one block of updates per sweep, some pairs
        // answered twice, some contradicted); C(t) = C0 + t C1 with two kernel Gram
        // matrices of the pairs' gaps, so C stays positive definite
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let n = 40;
        let pts: Vec<[f64; 4]> = (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.0..1.0)))
            .collect();
        let gram = |l: f64| {
            let k = |a: &[f64; 2], b: &[f64; 2]| {
                (-((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)) / (2.0 * l * l)).exp()
            };
            Mat::from_fn(n, n, |i, j| {
                let (pi, pj) = (&pts[i], &pts[j]);
                let (wi, li) = ([pi[0], pi[1]], [pi[2], pi[3]]);
                let (wj, lj) = ([pj[0], pj[1]], [pj[2], pj[3]]);
                k(&wi, &wj) - k(&wi, &lj) - k(&li, &wj) + k(&li, &lj)
            })
        };
        let (c0, c1) = (gram(0.3), gram(0.8));
        let scales = [0.05, 0.3, 1.0];
        let sites: Vec<Site> = (0..70)
            .map(|i| {
                site(
                    i % n,
                    if rng.random_bool(0.7) { 1.0 } else { -1.0 },
                    scales[i % 3],
                )
            })
            .collect();
        let at = |t: f64| evidence(&(&c0 + &c1 * t), &sites, None).unwrap();
        let e = at(0.0);
        assert!(e.log_evidence.is_finite() && e.sweeps >= 2);
        let analytic: f64 = (0..n)
            .flat_map(|i| (0..n).map(move |j| (i, j)))
            .map(|(i, j)| e.sensitivity[(i, j)] * c1[(i, j)])
            .sum();
        let h = 1e-3;
        let fd = (at(h).log_evidence - at(-h).log_evidence) / (2.0 * h);
        assert!(
            (analytic - fd).abs() < 1e-3 * (1.0 + fd.abs()),
            "{analytic} vs {fd}"
        );
        // the warm start from the fixed point stays there
        let warm = evidence(&c0, &sites, Some(&e.sites)).unwrap();
        assert!((warm.log_evidence - e.log_evidence).abs() < 1e-6);
    }

    #[test]
    fn warm_start_reaches_the_same_fixed_point_sooner() {
        let c = Mat::from_fn(2, 2, |i, j| if i == j { 2.0 } else { 0.9 });
        let sites = [site(0, 1.0, 0.1), site(1, -1.0, 0.3), site(0, 1.0, 0.5)];
        let cold = evidence(&c, &sites, None).unwrap();
        let warm = evidence(&c, &sites, Some(&cold.sites)).unwrap();
        assert!((cold.log_evidence - warm.log_evidence).abs() < 1e-8);
        assert!(
            warm.sweeps <= 2 && warm.sweeps < cold.sweeps,
            "{} {}",
            warm.sweeps,
            cold.sweeps
        );
    }

    #[test]
    fn point_space_ep_matches_pair_space_ep() {
        // 6 points, 9 pairs (more pairs than points, one point never compared twice),
        // 20 answers with contradictions; C = A K A^T
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let m = 6;
        let xs: Vec<[f64; 2]> = (0..m)
            .map(|_| [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)])
            .collect();
        let kern = |l: f64| {
            Mat::from_fn(m, m, |i, j| {
                let d2 = (xs[i][0] - xs[j][0]).powi(2) + (xs[i][1] - xs[j][1]).powi(2);
                (-d2 / (2.0 * l * l)).exp()
            })
        };
        let pairs = [
            (0, 1),
            (0, 2),
            (1, 2),
            (2, 3),
            (3, 4),
            (1, 4),
            (0, 4),
            (2, 4),
            (4, 5),
        ];
        let scales = [0.05, 0.3, 1.0, 0.01];
        let sites: Vec<Site> = (0..20)
            .map(|i| {
                site(
                    i % pairs.len(),
                    if rng.random_bool(0.7) { 1.0 } else { -1.0 },
                    scales[i % 4],
                )
            })
            .collect();
        let pair_c = |k: &Mat<f64>| {
            Mat::from_fn(pairs.len(), pairs.len(), |a, b| {
                let ((p, q), (r, s)) = (pairs[a], pairs[b]);
                k[(p, r)] - k[(p, s)] - k[(q, r)] + k[(q, s)]
            })
        };
        let (k0, k1) = (kern(0.4), kern(0.9));
        let pt = super::evidence_points(&k0, &pairs, &sites, &AnyLikelihood::Probit, None).unwrap();
        let pr = evidence(&pair_c(&k0), &sites, None).unwrap();
        assert!(
            (pt.log_evidence - pr.log_evidence).abs() < 1e-6 * (1.0 + pr.log_evidence.abs()),
            "{} vs {}",
            pt.log_evidence,
            pr.log_evidence
        );
        // d ln Z along K(t) = K0 + t K1: point sensitivity against finite differences
        let at = |t: f64| {
            super::evidence_points(
                &(&k0 + &k1 * t),
                &pairs,
                &sites,
                &AnyLikelihood::Probit,
                None,
            )
            .unwrap()
            .log_evidence
        };
        let analytic: f64 = (0..m)
            .flat_map(|i| (0..m).map(move |j| (i, j)))
            .map(|(i, j)| pt.sensitivity[(i, j)] * k1[(i, j)])
            .sum();
        let h = 1e-4;
        let fd = (at(h) - at(-h)) / (2.0 * h);
        assert!(
            (analytic - fd).abs() < 1e-4 * (1.0 + fd.abs()),
            "{analytic} vs {fd}"
        );
    }
}
