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
/// [`SolverSpace::Auto`] iterates in point space when the distinct pairs number at least
/// this many times the unique points (see [`SolverSpace::resolve`] for the measurement).
pub const POINT_SPACE_RATIO: usize = 2;
/// ... and at least this many distinct pairs (below it both spaces take well under a
/// millisecond and pair space keeps today's results bit for bit).
pub const POINT_SPACE_MIN_PAIRS: usize = 64;

/// Largest dense matrix Newton builds: `P x P` in pair space, `M x M` in point space.
/// One such matrix of doubles is 2 GiB, and a fit holds about three.
pub const MAX_DENSE_DIM: usize = 16_384;

/// Refuses a dense matrix of dimension `n` above [`MAX_DENSE_DIM`] before it is
/// allocated.
pub(crate) fn check_dense(what: &'static str, n: usize) -> Result<()> {
    if n > MAX_DENSE_DIM {
        return Err(UuplError::TooLarge {
            what,
            size: n,
            limit: MAX_DENSE_DIM,
            reason: "the solver's dense matrices would not fit in memory",
        });
    }
    Ok(())
}

/// [`SolverSpace::Auto`] switches to the sparse model when the dense space it would pick
/// has more than this many dimensions. Measured on this project's 2-core machine
/// (`cargo run --release -p uupl-sim --example items`): 2,000 answers between 4,000
/// distinct points take 0.98 s in pair space and 0.05 s sparse (126 inducing points);
/// the dense cost grows as the cube, so at 4,096 pairs one fit takes about 8 s and
/// 400 MB, against 0.1 s sparse.
pub const AUTO_SPARSE_FROM: usize = 4096;
/// The most inducing points [`SolverSpace::Auto`] gives the sparse model (fewer when
/// they explain the kernel first, see [`crate::inducing`]).
pub const DEFAULT_INDUCING: usize = 512;

/// The space Newton iterates in (see the [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum SolverSpace {
    /// Chosen from the data by [`resolve`](Self::resolve): point space when the answers
    /// concentrate on few items, pair space otherwise (active learning, where every
    /// question brings new points).
    #[default]
    Auto,
    /// Pair space: `beta` in `R^P`; the matrices are `P x P` for `P` distinct pairs.
    Pair,
    /// Point space: `a` in `R^M` with `f = K a`; the matrices are `M x M` for `M` unique
    /// points, and the answers enter in `O(P)` per iteration.
    Point,
    /// The sparse model: at most `inducing` inducing points chosen among the unique
    /// points by greedy variance ([`crate::inducing`]), the kernel replaced by its
    /// low-rank part `K ~ Phi Phi^T` (subset of regressors for the mode), and predictions
    /// with the DTC variance, which adds back the prior variance the inducing points do
    /// not explain. Newton iterates on `v` in `R^m`, `f = Phi v`, with `m x m` matrices
    /// and `O(P m^2)` work per iteration. Equal to the exact model when the inducing
    /// points explain the kernel (see [`crate::inducing`]).
    Sparse {
        /// The most inducing points (at least 1).
        inducing: usize,
    },
}

impl SolverSpace {
    /// The space used for `points` unique points and `pairs` distinct compared pairs:
    /// as set, and for `Auto` point space when `pairs >= POINT_SPACE_RATIO * points` and
    /// `pairs >= POINT_SPACE_MIN_PAIRS`, else pair space; and the sparse model with
    /// [`DEFAULT_INDUCING`] points when that dense space would have more than
    /// [`AUTO_SPARSE_FROM`] dimensions.
    ///
    /// One pair-space iteration costs a `P x P` Cholesky (`P^3 / 3`); one point-space
    /// iteration a pivoted Cholesky of `W`, the product `R K R^T` and a Cholesky, about
    /// `3 M^3`. Measured on this project's 2-core machine (`cargo bench -p uupl-core
    /// --bench posterior -- space`) the two are equally fast near `P = 2 M`.
    pub fn resolve(self, points: usize, pairs: usize) -> SolverSpace {
        match self {
            SolverSpace::Auto => {
                let (space, dim) =
                    if pairs >= POINT_SPACE_MIN_PAIRS && pairs >= POINT_SPACE_RATIO * points {
                        (SolverSpace::Point, points)
                    } else {
                        (SolverSpace::Pair, pairs)
                    };
                if dim > AUTO_SPARSE_FROM {
                    SolverSpace::Sparse {
                        inducing: DEFAULT_INDUCING,
                    }
                } else {
                    space
                }
            }
            s => s,
        }
    }

    /// `"auto"`, `"pair"`, `"point"` or `"sparse"`.
    pub fn name(self) -> &'static str {
        match self {
            SolverSpace::Auto => "auto",
            SolverSpace::Pair => "pair",
            SolverSpace::Point => "point",
            SolverSpace::Sparse { .. } => "sparse",
        }
    }
}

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
    /// Where Newton iterates ([`SolverSpace::Auto`]). Both spaces give the same mode,
    /// predictions and evidence up to rounding.
    #[cfg_attr(feature = "serde", serde(default))]
    pub space: SolverSpace,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        Self {
            tolerance: DEFAULT_TOLERANCE,
            max_iterations: DEFAULT_MAX_ITERATIONS,
            space: SolverSpace::Auto,
        }
    }
}

impl NewtonOptions {
    pub(crate) fn validate(&self) -> Result<()> {
        crate::error::check_positive("tolerance", self.tolerance)?;
        if self.space == (SolverSpace::Sparse { inducing: 0 }) {
            return Err(UuplError::InvalidParameter {
                name: "inducing",
                reason: "the sparse model needs at least 1 inducing point".into(),
            });
        }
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
    /// The space Newton iterated in: [`SolverSpace::Pair`], [`SolverSpace::Point`] or
    /// [`SolverSpace::Sparse`] (with the number of inducing points used).
    pub space: SolverSpace,
}

/// The problem Newton solves: the kernel of its space, the answers and the scales.
pub(crate) struct Problem<'a> {
    /// Pair space: `C = A K A^T` (`P x P`); point space: `K` (`M x M`); sparse:
    /// `Phi` (`M x m`).
    pub matrix: &'a Mat<f64>,
    /// [`SolverSpace::Pair`], [`SolverSpace::Point`] or [`SolverSpace::Sparse`].
    pub space: SolverSpace,
    /// One entry per distinct pair (a row of `C`).
    pub pairs: &'a [PairAnswers],
    /// `u_1 .. u_4`.
    pub u: [f64; 4],
    /// How probable each answer is at a given gap.
    pub likelihood: &'a AnyLikelihood,
}

/// The Laplace approximation at a fixed iterate.
#[derive(Debug, Clone)]
pub(crate) struct LaplaceState {
    /// Pair space: the iterate `beta` (equal to `g(C beta)` at the mode, up to null-space
    /// components of `C`). Point space: `g(y)` at the returned mode, the pair-space
    /// weights of the same mode (`f = K A^T beta` to the solver's tolerance).
    pub beta: Vec<f64>,
    /// Point space: the iterate `a`, `f = K a`, one entry per unique point (equal to
    /// `A^T g` at the mode). Sparse: the whitened weights `v`, `f = Phi v`. Empty in pair
    /// space.
    pub a: Vec<f64>,
    /// The gaps `y = A f` of the pairs (compensated where that mattered).
    pub y: Vec<f64>,
    /// Pair space: `S = W^{1/2}`. Empty in point space.
    pub s: Vec<f64>,
    /// Point space: `R` (`rank x M`) with `R^T R = A^T W A`. Sparse: `U` (`rank x m`)
    /// with `U^T U = I - H^{-1}`. Empty in pair space.
    pub r: Mat<f64>,
    /// Lower Cholesky factor of `B = I + S C S` (pair space), `I + R K R^T` (point) or
    /// `H = I + Phi^T A^T W A Phi` (sparse).
    pub l: Mat<f64>,
    /// Report of the fit that produced the state.
    pub report: FitReport,
}

/// Everything Newton needs at one iterate `x` (`beta` or `a`).
struct Iterate {
    /// `X x` for the space's matrix `X`: the gaps in pair space, `f` in point space.
    kx: Vec<f64>,
    /// Point space: the gaps `A f`. Empty in pair space, where they are `kx`.
    gaps: Vec<f64>,
    g: Vec<f64>,
    w: Vec<f64>,
    obj: f64,
    /// Sum of the magnitudes of the terms of `obj`: the scale of its rounding error.
    obj_scale: f64,
}

impl Problem<'_> {
    /// Length of the iterate: `P`, `M` or `m`.
    pub(crate) fn n(&self) -> usize {
        match self.space {
            SolverSpace::Sparse { .. } => self.matrix.ncols(),
            _ => self.matrix.nrows(),
        }
    }

    fn pair(&self) -> bool {
        self.space == SolverSpace::Pair
    }

    fn sparse(&self) -> bool {
        matches!(self.space, SolverSpace::Sparse { .. })
    }

    /// The gaps of an iterate: `kx` itself in pair space, else the stored gaps.
    fn gaps<'b>(&self, kx: &'b [f64], gaps: &'b [f64]) -> &'b [f64] {
        if self.pair() {
            kx
        } else {
            gaps
        }
    }

    /// `Psi` and its magnitude scale at `(x, X x)`; fills `g` and `w` (per pair).
    fn psi_and_derivatives(
        &self,
        x: &[f64],
        kx: &[f64],
        gaps: &[f64],
        g: &mut [f64],
        w: &mut [f64],
    ) -> (f64, f64) {
        let (mut obj, mut scale) = (0.0, 0.0);
        if self.pair() {
            let (beta, y) = (x, kx);
            for (p, pair) in self.pairs.iter().enumerate() {
                let t = pair.terms(self.likelihood, y[p], &self.u);
                let quad = 0.5 * beta[p] * y[p];
                obj += t.log_p - quad;
                scale += t.log_p.abs() + quad.abs();
                g[p] = t.g;
                w[p] = t.w;
            }
            return (obj, scale);
        }
        for (p, pair) in self.pairs.iter().enumerate() {
            let t = pair.terms(self.likelihood, gaps[p], &self.u);
            obj += t.log_p;
            scale += t.log_p.abs();
            g[p] = t.g;
            w[p] = t.w;
        }
        for (xi, fi) in x.iter().zip(kx) {
            let quad = 0.5 * xi * fi;
            obj -= quad;
            scale += quad.abs();
        }
        (obj, scale)
    }

    /// `Psi` at `(x, X x)` (the same sums as [`Self::psi_and_derivatives`]).
    fn psi(&self, x: &[f64], kx: &[f64], gaps: &[f64]) -> f64 {
        if self.pair() {
            let (beta, y) = (x, kx);
            return self
                .pairs
                .iter()
                .enumerate()
                .map(|(p, pair)| pair.log_p(self.likelihood, y[p], &self.u) - 0.5 * beta[p] * y[p])
                .sum();
        }
        let mut obj = 0.0;
        for (p, pair) in self.pairs.iter().enumerate() {
            obj += pair.log_p(self.likelihood, gaps[p], &self.u);
        }
        for (xi, fi) in x.iter().zip(kx) {
            obj -= 0.5 * xi * fi;
        }
        obj
    }

    /// Point and sparse space: `kx` and the gaps at `x` from `f = X x` computed with
    /// compensated sums.
    fn fresh(&self, x: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let mut f = vec![0.0; self.matrix.nrows()];
        linalg::matvec_compensated(self.matrix.as_ref(), x, &mut f);
        let gaps = self.pairs.iter().map(|p| f[p.lo] - f[p.hi]).collect();
        let kx = if self.sparse() { x.to_vec() } else { f };
        (kx, gaps)
    }

    /// The rounding test of [`Self::at`] from the magnitudes `|X| |x|`.
    fn noisy(&self, mag: &[f64], w: &[f64]) -> bool {
        mag.iter()
            .zip(w)
            .any(|(m, w)| f64::EPSILON * m * w.sqrt() > GAP_NOISE)
    }

    /// The iterate at `x`, with `X x` computed afresh. Pair space: in working precision
    /// when the rounding error of every gap is below [`GAP_NOISE`] of its posterior
    /// standard deviation (`eps (|C| |beta|)_p sqrt(w_p)`), else with compensated sums
    /// (cycles of sharp contradicting answers, where large weights cancel). Point and
    /// sparse space: always compensated ([`Self::fresh`]); with many answers the test
    /// fires on nearly every iterate there, and it would cost a second pass over the
    /// likelihood.
    fn at(&self, x: &[f64]) -> Iterate {
        let n = self.n();
        let np = self.pairs.len();
        if !self.pair() {
            // point and sparse space: `f` with compensated sums always (an `M x M` or
            // `M x m` product, cheap next to the `O(P)` likelihood, which is then
            // evaluated once instead of twice whenever the magnitude test would fire)
            let (kx, gaps) = self.fresh(x);
            let (mut g, mut w) = (vec![0.0; np], vec![0.0; np]);
            let (obj, obj_scale) = self.psi_and_derivatives(x, &kx, &gaps, &mut g, &mut w);
            return Iterate {
                kx,
                gaps,
                g,
                w,
                obj,
                obj_scale,
            };
        }
        let rows = self.matrix.nrows();
        // `f` (pair space: the gaps) and the magnitudes that bound its rounding error
        let (mut f, mut mag) = (vec![0.0; rows], vec![0.0; rows]);
        linalg::matvec_with_magnitude(self.matrix.as_ref(), x, &mut f, &mut mag);
        let (gaps, mut kx) = (Vec::new(), f);
        let (mut g, mut w) = (vec![0.0; np], vec![0.0; np]);
        let (mut obj, mut obj_scale) = self.psi_and_derivatives(x, &kx, &gaps, &mut g, &mut w);
        if self.noisy(&mag, &w) {
            linalg::matvec_compensated(self.matrix.as_ref(), x, &mut kx);
            (obj, obj_scale) = self.psi_and_derivatives(x, &kx, &gaps, &mut g, &mut w);
        }
        debug_assert_eq!(kx.len(), n);
        Iterate {
            kx,
            gaps,
            g,
            w,
            obj,
            obj_scale,
        }
    }
}

/// The error of a failed Cholesky factorisation of `B`, with the largest curvature.
fn b_error(e: UuplError, what: &'static str, max_curvature: f64) -> UuplError {
    match e {
        UuplError::Numerical { reason, .. } => UuplError::Numerical {
            what,
            reason: format!(
                "{reason}; the curvature reached {max_curvature:.3e} (scales u far below the \
                 prior standard deviation of the compared gaps)"
            ),
        },
        e => e,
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
    linalg::cholesky_lower_in_place(&mut b).map_err(|e| {
        let max = s.iter().fold(0.0f64, |m, v| m.max(v * v));
        b_error(e, "Cholesky factorisation of I + S C S", max)
    })?;
    Ok(b)
}

/// `R` (`rank x M`) with `R^T R = W = A^T diag(w) A`, the curvature of the likelihood in
/// point space: `W` is a weighted graph Laplacian (assembled in `O(P)`), positive
/// semi-definite with the constants in its null space (one per connected set of items),
/// so it is factored by a pivoted Cholesky that stops at its numerical rank. `ends` are
/// the pairs' `(lo, hi)` with `lo < hi`, one weight `w` each (Newton's curvatures, or
/// EP's site precisions).
pub(crate) fn curvature_factor(
    m: usize,
    ends: impl Iterator<Item = (usize, usize)>,
    w: &[f64],
) -> Result<Mat<f64>> {
    let mut wm = Mat::<f64>::zeros(m, m);
    for ((lo, hi), &wp) in ends.zip(w) {
        // lo < hi: (hi, lo) is in the lower triangle, the only one read
        wm[(lo, lo)] += wp;
        wm[(hi, hi)] += wp;
        wm[(hi, lo)] -= wp;
    }
    linalg::psd_factor(wm)
}

/// `B = I + R K R^T` and its Cholesky factor (lower triangle; `w` only names the largest
/// curvature in the error).
pub(crate) fn factor_point_b(k: &Mat<f64>, r: &Mat<f64>, w: &[f64]) -> Result<Mat<f64>> {
    let rk = linalg::product(r.as_ref(), k.as_ref());
    let mut b = linalg::product(rk.as_ref(), r.transpose());
    for i in 0..b.nrows() {
        b[(i, i)] += 1.0;
    }
    linalg::cholesky_lower_in_place(&mut b).map_err(|e| {
        let max = w.iter().fold(0.0f64, |m, v| m.max(*v));
        b_error(e, "Cholesky factorisation of I + R K R^T", max)
    })?;
    Ok(b)
}

/// Factorisation, Newton direction and decrement at one iterate.
struct Direction {
    s: Vec<f64>,
    r: Mat<f64>,
    l: Mat<f64>,
    delta: Vec<f64>,
    c_delta: Vec<f64>,
    /// `lambda^2`, clamped at 0; infinite if it could not be computed.
    lambda2: f64,
}

fn finite_or_inf(lambda2: f64, obj: f64) -> f64 {
    // rounding can make it slightly negative; a non-finite decrement or objective
    // (overflow) never counts as converged
    if lambda2.is_finite() && obj.is_finite() {
        lambda2.max(0.0)
    } else {
        f64::INFINITY
    }
}

fn direction(problem: &Problem<'_>, x: &[f64], it: &Iterate) -> Result<Direction> {
    match problem.space {
        SolverSpace::Point => return point_direction(problem, x, it),
        SolverSpace::Sparse { .. } => return sparse_direction(problem, x, it),
        _ => {}
    }
    let (c, beta) = (problem.matrix, x);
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
        r: Mat::zeros(0, 0),
        l,
        delta,
        c_delta,
        lambda2: finite_or_inf(lambda2, it.obj),
    })
}

/// Point space: `e = A^T g - a`, `delta = e - R^T B^{-1} R K e` (R&W Alg. 3.1 with
/// `W^{1/2}` replaced by `R`; `(K^{-1} + W)^{-1} = K - K R^T B^{-1} R K` needs only
/// `W = R^T R`), `lambda^2 = e^T K delta`.
fn point_direction(problem: &Problem<'_>, a: &[f64], it: &Iterate) -> Result<Direction> {
    let k = problem.matrix;
    let m = a.len();
    let mut e: Vec<f64> = a.iter().map(|v| -v).collect();
    for (pair, g) in problem.pairs.iter().zip(&it.g) {
        e[pair.lo] += g;
        e[pair.hi] -= g;
    }
    let r = curvature_factor(m, problem.pairs.iter().map(|p| (p.lo, p.hi)), &it.w)?;
    let l = factor_point_b(k, &r, &it.w)?;
    let mut ke = vec![0.0; m];
    linalg::matvec(k.as_ref(), &e, &mut ke);
    let mut t = vec![0.0; r.nrows()];
    linalg::matvec(r.as_ref(), &ke, &mut t);
    linalg::solve_llt_vec(&l, &mut t);
    let mut rt_t = vec![0.0; m];
    linalg::matvec(r.transpose(), &t, &mut rt_t);
    let delta: Vec<f64> = e.iter().zip(&rt_t).map(|(e, v)| e - v).collect();
    let mut c_delta = vec![0.0; m];
    linalg::matvec(k.as_ref(), &delta, &mut c_delta);
    let lambda2: f64 = e.iter().zip(&c_delta).map(|(a, b)| a * b).sum();
    Ok(Direction {
        s: Vec::new(),
        r,
        l,
        delta,
        c_delta,
        lambda2: finite_or_inf(lambda2, it.obj),
    })
}

/// Sparse: `e = Phi^T A^T g - v`, `H = I + Phi^T A^T W A Phi`, `delta = H^{-1} e`,
/// `lambda^2 = e^T delta` (the point-space step with `K` replaced by `Phi Phi^T`, in the
/// whitened coordinates `v`).
fn sparse_direction(problem: &Problem<'_>, v: &[f64], it: &Iterate) -> Result<Direction> {
    let phi = problem.matrix;
    let mut atg = vec![0.0; phi.nrows()];
    for (pair, g) in problem.pairs.iter().zip(&it.g) {
        atg[pair.lo] += g;
        atg[pair.hi] -= g;
    }
    let mut e = vec![0.0; v.len()];
    linalg::matvec_transposed(phi.as_ref(), &atg, &mut e);
    for (e, v) in e.iter_mut().zip(v) {
        *e -= v;
    }
    let l = sparse_h(phi, problem.pairs, &it.w)?;
    let mut delta = e.clone();
    linalg::solve_llt_vec(&l, &mut delta);
    let lambda2: f64 = e.iter().zip(&delta).map(|(a, b)| a * b).sum();
    Ok(Direction {
        s: Vec::new(),
        r: Mat::zeros(0, 0),
        l,
        c_delta: delta.clone(),
        delta,
        lambda2: finite_or_inf(lambda2, it.obj),
    })
}

/// Pairs per block when `G^T D G` is accumulated (bounds the temporary to
/// `SPARSE_BLOCK x m`).
const SPARSE_BLOCK: usize = 4096;

/// The Cholesky factor of `H = I + G^T D G`, `G = A Phi`, accumulated over blocks of
/// pairs (`O(P m^2)`; eigenvalues `>= 1`, so it always factors).
fn sparse_h(phi: &Mat<f64>, pairs: &[PairAnswers], w: &[f64]) -> Result<Mat<f64>> {
    let m = phi.ncols();
    let mut h = Mat::<f64>::zeros(m, m);
    for (block, wb) in pairs.chunks(SPARSE_BLOCK).zip(w.chunks(SPARSE_BLOCK)) {
        let gb = Mat::<f64>::from_fn(block.len(), m, |p, j| {
            wb[p].sqrt() * (phi[(block[p].lo, j)] - phi[(block[p].hi, j)])
        });
        linalg::gram_add(h.as_mut(), gb.as_ref());
    }
    for i in 0..m {
        h[(i, i)] += 1.0;
    }
    linalg::cholesky_lower_in_place(&mut h).map_err(|e| {
        let max = w.iter().fold(0.0f64, |m, v| m.max(*v));
        b_error(e, "Cholesky factorisation of I + G^T W G (sparse)", max)
    })?;
    Ok(h)
}

/// `U` (`rank x m`) with `U^T U = I - H^{-1}` for the lower Cholesky factor `l` of `H`:
/// the variance the answers explain in whitened coordinates, so that the DTC variance
/// is `k(x, x) - |U phi(x)|^2`.
fn sparse_reduction(l: &Mat<f64>) -> Result<Mat<f64>> {
    let m = l.nrows();
    let mut x = Mat::<f64>::from_fn(m, m, |i, j| if i == j { 1.0 } else { 0.0 });
    linalg::solve_lower(l.as_ref(), x.as_mut(), faer::Par::Seq);
    let hinv = linalg::product(x.transpose(), x.as_ref());
    let s = Mat::<f64>::from_fn(m, m, |i, j| {
        let v = -0.5 * (hinv[(i, j)] + hinv[(j, i)]);
        if i == j {
            1.0 + v
        } else {
            v
        }
    });
    linalg::psd_factor(s)
}

/// Runs damped Newton from `x0` (`beta` in pair space, `a` in point space); returns the
/// state at the last iterate, with `converged = false` if the tolerance was not met
/// within the iteration cap (or the line search could not make progress).
pub(crate) fn fit(
    problem: &Problem<'_>,
    x0: Vec<f64>,
    opts: &NewtonOptions,
) -> Result<LaplaceState> {
    debug_assert!(problem.space != SolverSpace::Auto);
    debug_assert_eq!(x0.len(), problem.n());
    let tol2 = opts.tolerance * opts.tolerance;
    let mut x = x0;
    let (mut iterations, mut halvings) = (0, 0);
    let mut x_try = vec![0.0; x.len()];
    let mut kx_try = vec![0.0; x.len()];
    // A converged iterate that is not far below the tolerance gets further full steps
    // while they keep halving the decrement (quadratic convergence makes one usually
    // enough); at the rounding floor the best converged iterate is kept.
    let mut best: Option<(Vec<f64>, Iterate, Direction)> = None;
    let mut polish = 0;
    // point and sparse space: the accepted trial, reused as the next iterate
    let mut pending: Option<Iterate> = None;
    let (x, it, dir) = loop {
        let it = pending.take().unwrap_or_else(|| problem.at(&x));
        let dir = match direction(problem, &x, &it) {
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
                let next: Vec<f64> = x.iter().zip(&dir.delta).map(|(b, d)| b + d).collect();
                best = Some((std::mem::replace(&mut x, next), it, dir));
                continue;
            }
            break (x, it, dir);
        }
        if iterations >= opts.max_iterations {
            break (x, it, dir);
        }
        iterations += 1;
        // Armijo on Psi; a change within Psi's own rounding noise counts as no change, so
        // steps near the mode are never refused because of rounding.
        let slack = 64.0 * f64::EPSILON * (it.obj_scale + 1.0);
        let mut step = 1.0;
        let mut stuck = false;
        loop {
            for k in 0..x.len() {
                x_try[k] = x[k] + step * dir.delta[k];
            }
            let obj_try = if problem.pair() {
                for k in 0..x.len() {
                    kx_try[k] = it.kx[k] + step * dir.c_delta[k];
                }
                problem.psi(&x_try, &kx_try, &[])
            } else {
                // the whole iterate at the trial: one likelihood pass serves the test and,
                // if the step is taken, the next iteration
                let trial = problem.at(&x_try);
                let obj = trial.obj;
                pending = Some(trial);
                obj
            };
            if obj_try >= it.obj + 1e-4 * step * dir.lambda2 - slack {
                break;
            }
            pending = None;
            step *= 0.5;
            halvings += 1;
            if step < MIN_STEP {
                stuck = true;
                break;
            }
        }
        if stuck {
            break (x, it, dir);
        }
        std::mem::swap(&mut x, &mut x_try);
    };
    let report = FitReport {
        iterations,
        residual: dir.lambda2.sqrt(),
        log_posterior: it.obj,
        step_halvings: halvings,
        restarted: false,
        converged: dir.lambda2 <= tol2,
        space: problem.space,
    };
    let gaps = problem.gaps(&it.kx, &it.gaps).to_vec();
    let (beta, a) = if problem.pair() {
        (x, Vec::new())
    } else {
        (it.g, x)
    };
    let r = if problem.sparse() {
        sparse_reduction(&dir.l)?
    } else {
        dir.r
    };
    Ok(LaplaceState {
        beta,
        a,
        y: gaps,
        s: dir.s,
        r,
        l: dir.l,
        report,
    })
}

/// The state at a given iterate without iterating (used after deserialization);
/// exactly what [`fit`] returns when it stops at `x`.
pub(crate) fn state_at(
    problem: &Problem<'_>,
    x: Vec<f64>,
    opts: &NewtonOptions,
) -> Result<LaplaceState> {
    fit(
        problem,
        x,
        &NewtonOptions {
            max_iterations: 0,
            ..*opts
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

/// Laplace approximation of the log marginal likelihood (R&W Eq. 3.32):
/// `ln Z ~ Psi - ln|B| / 2`, with `|B| = |I + S C S| = |I + K A^T W A| = |I + R K R^T|`
/// in either space.
pub(crate) fn log_evidence(state: &LaplaceState) -> f64 {
    let n = state.l.nrows();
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
    debug_assert_eq!(problem.space, SolverSpace::Pair);
    let c = problem.matrix;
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
