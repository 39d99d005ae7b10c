//! [`PreferenceModel`]: the UUPL reward model a controller talks to.

use faer::{Mat, Par};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::acquisition::{information_gain, AcquisitionScale, QueryOptions};
use crate::error::{Result, UuplError};
use crate::gmm::GmmScaling;
use crate::kernel::{Kernel, Rbf};
use crate::laplace::{self, FitReport, LaplaceState, NewtonOptions};
use crate::levels::{Level, UncertaintyLevels};
use crate::linalg;
use crate::normal::gaussian_norm;
use crate::points::{check_bounds, same_point, PointStore, Points};

/// Points per block in batched prediction (each block is one triangular solve).
const BLOCK: usize = 256;

/// One answered query: the point at index `winner` was preferred to the point at index
/// `loser` with confidence `level` (indices into [`PreferenceModel::points`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Comparison {
    /// Index of the preferred point.
    pub winner: usize,
    /// Index of the other point.
    pub loser: usize,
    /// The confidence level of the answer.
    pub level: Level,
}

/// Predictive moments at a batch of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// Posterior mean `k_x^T A^T alpha` (Eq. 10).
    pub mean: Vec<f64>,
    /// Raw Laplace predictive variance (standard form, R&W Eq. 3.24).
    pub variance: Vec<f64>,
    /// The GMM factor `G(x)` (all ones when GMM scaling is off).
    pub g: Vec<f64>,
}

impl Prediction {
    /// Unified variance `Var / G^2` (Eq. 14); equals [`Prediction::variance`] without GMM.
    #[must_use]
    pub fn unified_variance(&self) -> Vec<f64> {
        self.variance
            .iter()
            .zip(&self.g)
            .map(|(v, g)| v / (g * g))
            .collect()
    }
}

/// Mean and covariance of a pair of points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairPrediction {
    /// `[mu_a, mu_b]`.
    pub mean: [f64; 2],
    /// `[[Var_a, Cov_ab], [Cov_ab, Var_b]]`, unified or raw as asked.
    pub cov: [[f64; 2]; 2],
}

/// Gaussian-process reward model learned from comparisons with confidence levels
/// (uncertainty-unified preference learning).
///
/// It stores unique points (exact repeats share an index, see [`Points`]), the answered
/// comparisons, and the Laplace posterior at the mode, refitted by warm-started Newton
/// after every [`add`](Self::add). Before any answer it predicts the prior.
///
/// ```
/// use uupl_core::{Level, PreferenceModel, Rbf, UncertaintyLevels, Points};
/// let kernel = Rbf::from_gamma(0.5)?;
/// let levels = UncertaintyLevels::design(&kernel)?;
/// let mut model = PreferenceModel::new(kernel, levels);
/// model.add(&[1.0, 0.0], &[-1.0, 0.0], Level::Confident)?;
/// let p = model.predict(Points::new(&[1.0, 0.0, -1.0, 0.0], 2)?)?;
/// assert!(p.mean[0] > p.mean[1]);
/// let (a, b) = model.next_query(&[(-2.0, 2.0), (-2.0, 2.0)], 0)?;
/// assert_eq!((a.len(), b.len()), (2, 2));
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone)]
pub struct PreferenceModel<K: Kernel = Rbf> {
    kernel: K,
    levels: UncertaintyLevels,
    gmm: Option<GmmScaling>,
    acquisition: AcquisitionScale,
    newton: NewtonOptions,
    query: QueryOptions,
    store: PointStore,
    comparisons: Vec<Comparison>,
    /// Kernel in comparison space, `C = A K A^T`.
    c: Mat<f64>,
    state: Option<LaplaceState>,
    /// `A^T alpha`, one weight per unique point.
    mean_weights: Vec<f64>,
    /// Sum of GMM weights of the comparison endpoints at each unique point.
    gmm_mass: Vec<f64>,
}

impl<K: Kernel> PreferenceModel<K> {
    /// A model with the default GMM scaling, acquisition scale and Newton settings.
    pub fn new(kernel: K, levels: UncertaintyLevels) -> Self {
        let dim = kernel.dim().unwrap_or(0);
        Self {
            kernel,
            levels,
            gmm: Some(GmmScaling::default()),
            acquisition: AcquisitionScale::default(),
            newton: NewtonOptions::default(),
            query: QueryOptions::default(),
            store: PointStore::new(dim),
            comparisons: Vec::new(),
            c: Mat::zeros(0, 0),
            state: None,
            mean_weights: Vec::new(),
            gmm_mass: Vec::new(),
        }
    }

    /// Sets the GMM scaling (`None` switches it off: the variance is the raw Laplace one).
    #[must_use]
    pub fn with_gmm(mut self, gmm: Option<GmmScaling>) -> Self {
        self.gmm = gmm;
        self.recompute_gmm_mass();
        self
    }

    /// Sets which `u` enters the information gain.
    pub fn with_acquisition(mut self, scale: AcquisitionScale) -> Result<Self> {
        scale.validate()?;
        self.acquisition = scale;
        Ok(self)
    }

    /// Sets Newton's tolerance and iteration cap.
    pub fn with_newton(mut self, newton: NewtonOptions) -> Result<Self> {
        newton.validate()?;
        self.newton = newton;
        Ok(self)
    }

    /// Sets the box search of [`next_query`](Self::next_query).
    pub fn with_query_options(mut self, query: QueryOptions) -> Result<Self> {
        query.validate()?;
        self.query = query;
        Ok(self)
    }

    /// The kernel.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }

    /// The uncertainty factors.
    pub fn levels(&self) -> &UncertaintyLevels {
        &self.levels
    }

    /// The GMM scaling, if on.
    pub fn gmm(&self) -> Option<&GmmScaling> {
        self.gmm.as_ref()
    }

    /// The acquisition scale choice.
    pub fn acquisition(&self) -> AcquisitionScale {
        self.acquisition
    }

    /// Newton settings.
    pub fn newton(&self) -> NewtonOptions {
        self.newton
    }

    /// Box-search settings.
    pub fn query_options(&self) -> QueryOptions {
        self.query
    }

    /// Dimension of the feature space, once known (from the kernel or the first answer).
    pub fn dim(&self) -> Option<usize> {
        (self.store.dim > 0).then_some(self.store.dim)
    }

    /// The unique points, in order of first appearance (winner before loser).
    pub fn points(&self) -> Points<'_> {
        Points::trusted(&self.store.coords, self.store.dim.max(1))
    }

    /// The answered comparisons.
    pub fn comparisons(&self) -> &[Comparison] {
        &self.comparisons
    }

    /// Number of answered comparisons.
    pub fn len(&self) -> usize {
        self.comparisons.len()
    }

    /// Whether no comparison has been answered.
    pub fn is_empty(&self) -> bool {
        self.comparisons.is_empty()
    }

    /// Report of the latest fit (a trivial converged report before any answer).
    pub fn fit_report(&self) -> FitReport {
        self.state.as_ref().map(|s| s.report).unwrap_or(FitReport {
            iterations: 0,
            residual: 0.0,
            log_posterior: 0.0,
            step_halvings: 0,
            converged: true,
        })
    }

    /// The MAP latent values `f` at the unique points.
    pub fn latent_mode(&self) -> Result<Vec<f64>> {
        if self.is_empty() {
            return Ok(Vec::new());
        }
        let pts: Vec<&[f64]> = (0..self.store.len()).map(|i| self.store.get(i)).collect();
        self.ensure_fitted()?;
        Ok(pts.iter().map(|p| self.mean_at(p)).collect())
    }

    /// `alpha` in comparison space (`r(z)` at the mode; `f = K A^T alpha`).
    pub fn alpha(&self) -> &[f64] {
        self.state
            .as_ref()
            .map(|s| s.alpha.as_slice())
            .unwrap_or(&[])
    }

    /// The `u` that [`information_gain`](Self::information_gain) uses now.
    pub fn acquisition_u(&self) -> f64 {
        self.acquisition
            .resolve(&self.levels, self.comparisons.iter().map(|c| c.level))
    }

    // ----- adding data ---------------------------------------------------------------

    /// Records "`winner` is preferred to `loser`, with confidence `level`" and refits.
    ///
    /// Errors (and changes nothing) on non-finite coordinates, a dimension mismatch or a
    /// point compared with itself. If Newton does not converge the answer is kept, the
    /// error is returned, and predictions fail until [`fit`](Self::fit) succeeds.
    pub fn add(&mut self, winner: &[f64], loser: &[f64], level: Level) -> Result<FitReport> {
        let w = Points::single("winner", winner)?;
        let l = Points::single("loser", loser)?;
        self.add_many(w, l, &[level])
    }

    /// Records a batch of answers (row `i` of `winners` beat row `i` of `losers` with
    /// `levels[i]`) and refits once. All rows are checked before anything changes.
    pub fn add_many(
        &mut self,
        winners: Points<'_>,
        losers: Points<'_>,
        levels: &[Level],
    ) -> Result<FitReport> {
        let n = levels.len();
        if winners.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "winners",
                got: winners.len(),
                other: "levels",
                expected: n,
            });
        }
        if losers.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "losers",
                got: losers.len(),
                other: "levels",
                expected: n,
            });
        }
        if n == 0 {
            return Ok(self.fit_report());
        }
        let dim = self.check_dim("winners", winners.dim())?;
        self.check_dim("losers", losers.dim())?;
        if let Some(index) = (0..n).find(|&i| same_point(winners.row(i), losers.row(i))) {
            return Err(UuplError::SelfComparison { index });
        }
        if self.store.dim == 0 {
            self.store = PointStore::new(dim);
        }
        let old_n = self.comparisons.len();
        for (i, &level) in levels.iter().enumerate() {
            let winner = self.store.intern(winners.row(i));
            let loser = self.store.intern(losers.row(i));
            self.comparisons.push(Comparison {
                winner,
                loser,
                level,
            });
        }
        self.recompute_gmm_mass();
        self.extend_c(old_n);
        let warm = self.warm_start(old_n);
        self.refit(warm)
    }

    /// Replaces the uncertainty factors (e.g. after calibration) and refits from scratch.
    pub fn set_levels(&mut self, levels: UncertaintyLevels) -> Result<FitReport> {
        levels.validate()?;
        self.levels = levels;
        self.extend_c(0);
        self.state = None;
        self.refit(vec![0.0; self.comparisons.len()])
    }

    /// Runs Newton again, starting from the current iterate (continues a fit that hit the
    /// iteration cap, e.g. after [`set_newton`](Self::set_newton)).
    pub fn fit(&mut self) -> Result<FitReport> {
        let warm = self
            .state
            .take()
            .map(|s| s.alpha)
            .unwrap_or_else(|| vec![0.0; self.len()]);
        self.refit(warm)
    }

    /// Changes Newton's settings in place (takes effect at the next fit).
    pub fn set_newton(&mut self, newton: NewtonOptions) -> Result<()> {
        newton.validate()?;
        self.newton = newton;
        Ok(())
    }

    /// Changes which `u` enters the information gain.
    pub fn set_acquisition(&mut self, scale: AcquisitionScale) -> Result<()> {
        scale.validate()?;
        self.acquisition = scale;
        Ok(())
    }

    /// Starting point after comparisons `old_n..` were added: the previous mode for the old
    /// ones and 0 for each new one. (Starting a new one at `r(z)` of the predicted gap, or
    /// at the exact maximiser of `Psi` along its coordinate, was measured: no fewer Newton
    /// iterations.)
    fn warm_start(&mut self, old_n: usize) -> Vec<f64> {
        let mut alpha = self.state.take().map(|s| s.alpha).unwrap_or_default();
        alpha.truncate(old_n);
        let n = self.comparisons.len();
        alpha.resize(n, 0.0);
        alpha
    }

    fn check_dim(&self, what: &'static str, got: usize) -> Result<usize> {
        match self.dim() {
            Some(expected) if expected != got => Err(UuplError::DimensionMismatch {
                what,
                expected,
                got,
            }),
            _ => Ok(got),
        }
    }

    fn refit(&mut self, warm: Vec<f64>) -> Result<FitReport> {
        if self.comparisons.is_empty() {
            self.state = None;
            self.mean_weights.clear();
            return Ok(self.fit_report());
        }
        let state = laplace::fit(&self.c, warm, &self.newton)?;
        let report = state.report;
        self.install(state);
        if report.converged {
            Ok(report)
        } else {
            Err(self.not_converged())
        }
    }

    fn install(&mut self, state: LaplaceState) {
        let mut w = vec![0.0; self.store.len()];
        for (c, &a) in self.comparisons.iter().zip(&state.alpha) {
            let t = a / self.levels.u(c.level);
            w[c.winner] += t;
            w[c.loser] -= t;
        }
        self.mean_weights = w;
        self.state = Some(state);
    }

    fn not_converged(&self) -> UuplError {
        let r = self.fit_report();
        UuplError::NotConverged {
            iterations: r.iterations,
            residual: r.residual,
            tolerance: self.newton.tolerance,
        }
    }

    fn ensure_fitted(&self) -> Result<()> {
        match &self.state {
            Some(s) if !s.report.converged => Err(self.not_converged()),
            _ => Ok(()),
        }
    }

    fn recompute_gmm_mass(&mut self) {
        let mut mass = vec![0.0; self.store.len()];
        if let Some(g) = &self.gmm {
            for c in &self.comparisons {
                mass[c.winner] += g.weight(c.level);
                mass[c.loser] += g.weight(c.level);
            }
        }
        self.gmm_mass = mass;
    }

    /// Rebuilds `C` keeping the block of the first `from` comparisons.
    ///
    /// Entry `C[a, b]` (`a >= b`) is computed in one canonical order so that `C` is bitwise
    /// symmetric and identical however the model was built (incrementally or from a file).
    fn extend_c(&mut self, from: usize) {
        let n = self.comparisons.len();
        let from = from.min(self.c.nrows());
        let ends: Vec<(&[f64], &[f64], f64)> = self
            .comparisons
            .iter()
            .map(|c| {
                (
                    self.store.get(c.winner),
                    self.store.get(c.loser),
                    self.levels.u(c.level),
                )
            })
            .collect();
        let kernel = &self.kernel;
        let entry = |a: usize, b: usize| {
            let ((pw, pl, pu), (qw, ql, qu)) = (ends[b], ends[a]);
            let num = (kernel.eval(pw, qw) - kernel.eval(pw, ql))
                - (kernel.eval(pl, qw) - kernel.eval(pl, ql));
            num / (pu * qu)
        };
        let rows: Vec<Vec<f64>> = map_range(from, n, |k| (0..=k).map(|j| entry(k, j)).collect());
        let mut c = Mat::zeros(n, n);
        for j in 0..from {
            c.col_as_slice_mut(j)[..from].copy_from_slice(&self.c.col_as_slice(j)[..from]);
        }
        for (k, row) in (from..n).zip(rows) {
            for (j, v) in row.into_iter().enumerate() {
                c[(k, j)] = v;
                c[(j, k)] = v;
            }
        }
        self.c = c;
    }

    // ----- prediction ----------------------------------------------------------------

    fn check_query_points(&self, what: &'static str, x: &Points<'_>) -> Result<()> {
        if let Some(d) = self.dim().or(self.kernel.dim()) {
            if x.dim() != d {
                return Err(UuplError::DimensionMismatch {
                    what,
                    expected: d,
                    got: x.dim(),
                });
            }
        }
        self.ensure_fitted()
    }

    fn mean_at(&self, x: &[f64]) -> f64 {
        self.mean_weights
            .iter()
            .enumerate()
            .map(|(m, w)| w * self.kernel.eval(x, self.store.get(m)))
            .sum()
    }

    /// `G(x)` of the uncertainty-weighted GMM (1 without GMM or data).
    fn g_at(&self, x: &[f64]) -> f64 {
        let Some(g) = &self.gmm else { return 1.0 };
        if self.comparisons.is_empty() {
            return 1.0;
        }
        let s2 = 2.0 * g.width() * g.width();
        let sum: f64 = self
            .gmm_mass
            .iter()
            .enumerate()
            .map(|(m, &w)| {
                let p = self.store.get(m);
                let d2: f64 = x.iter().zip(p).map(|(a, b)| (a - b) * (a - b)).sum();
                w * (-d2 / s2).exp()
            })
            .sum();
        1.0 + gaussian_norm(x.len(), g.width()) * sum
    }

    /// Means and `V = L^{-1} S A k_X` (N x n) for a block of points.
    fn project(&self, xs: &[&[f64]]) -> (Vec<f64>, Mat<f64>) {
        let Some(state) = &self.state else {
            return (vec![0.0; xs.len()], Mat::zeros(0, xs.len()));
        };
        let n = self.comparisons.len();
        let mut v = Mat::<f64>::zeros(n, xs.len());
        let mut means = Vec::with_capacity(xs.len());
        let mut kx = vec![0.0; self.store.len()];
        for (col, x) in xs.iter().enumerate() {
            let mut mean = 0.0;
            for (m, k) in kx.iter_mut().enumerate() {
                *k = self.kernel.eval(x, self.store.get(m));
                mean += *k * self.mean_weights[m];
            }
            means.push(mean);
            for (c, comp) in self.comparisons.iter().enumerate() {
                v[(c, col)] =
                    state.s[c] * (kx[comp.winner] - kx[comp.loser]) / self.levels.u(comp.level);
            }
        }
        linalg::solve_lower(state.l.as_ref(), v.as_mut(), Par::Seq);
        (means, v)
    }

    fn predict_block(&self, xs: &[&[f64]]) -> Vec<(f64, f64, f64)> {
        let (means, v) = self.project(xs);
        xs.iter()
            .enumerate()
            .map(|(i, x)| {
                let col = v.col(i);
                let reduction: f64 = (0..v.nrows()).map(|c| col[c] * col[c]).sum();
                let var = (self.kernel.eval(x, x) - reduction).max(0.0);
                (means[i], var, self.g_at(x))
            })
            .collect()
    }

    /// Mean, raw variance and `G(x)` at each point of `x`.
    pub fn predict(&self, x: Points<'_>) -> Result<Prediction> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        let out = map_blocks(&rows, |b| self.predict_block(b));
        let mut p = Prediction {
            mean: Vec::with_capacity(out.len()),
            variance: Vec::new(),
            g: Vec::new(),
        };
        for (m, v, g) in out {
            p.mean.push(m);
            p.variance.push(v);
            p.g.push(g);
        }
        Ok(p)
    }

    /// Posterior mean only.
    pub fn predict_mean(&self, x: Points<'_>) -> Result<Vec<f64>> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        Ok(map_blocks(&rows, |b| {
            b.iter().map(|p| self.mean_at(p)).collect()
        }))
    }

    /// `G(x)` at each point (ones when GMM scaling is off).
    pub fn gmm_factor(&self, x: Points<'_>) -> Result<Vec<f64>> {
        self.check_query_points("x", &x)?;
        Ok((0..x.len()).map(|i| self.g_at(x.row(i))).collect())
    }

    /// Mean and full covariance (`n x n`, row major) at the points of `x`; unified
    /// (`Cov / (G G^T)`) when `unified` and GMM scaling is on.
    pub fn predict_cov(&self, x: Points<'_>, unified: bool) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        let (means, v) = self.project(&rows);
        let g: Vec<f64> = rows
            .iter()
            .map(|r| if unified { self.g_at(r) } else { 1.0 })
            .collect();
        let n = rows.len();
        let mut cov = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..=i {
                let (ci, cj) = (v.col(i), v.col(j));
                let red: f64 = (0..v.nrows()).map(|c| ci[c] * cj[c]).sum();
                let val = (self.kernel.eval(rows[i], rows[j]) - red) / (g[i] * g[j]);
                cov[i * n + j] = val;
                cov[j * n + i] = val;
            }
        }
        Ok((means, cov))
    }

    /// Mean and covariance of the pair `(a, b)`.
    pub fn predict_pair(&self, a: &[f64], b: &[f64], unified: bool) -> Result<PairPrediction> {
        let pa = Points::single("xa", a)?;
        let pb = Points::single("xb", b)?;
        self.check_query_points("xa", &pa)?;
        self.check_query_points("xb", &pb)?;
        let mut both = a.to_vec();
        both.extend_from_slice(b);
        let (mean, cov) = self.predict_cov(Points::new(&both, a.len())?, unified)?;
        Ok(PairPrediction {
            mean: [mean[0], mean[1]],
            cov: [[cov[0], cov[1]], [cov[2], cov[3]]],
        })
    }

    fn ig_block(&self, pairs: &[(&[f64], &[f64])], u: f64) -> Vec<f64> {
        let xs: Vec<&[f64]> = pairs.iter().flat_map(|(a, b)| [*a, *b]).collect();
        let (means, v) = self.project(&xs);
        pairs
            .iter()
            .enumerate()
            .map(|(i, (a, b))| {
                let (ca, cb) = (v.col(2 * i), v.col(2 * i + 1));
                let (mut raa, mut rbb, mut rab) = (0.0, 0.0, 0.0);
                for c in 0..v.nrows() {
                    raa += ca[c] * ca[c];
                    rbb += cb[c] * cb[c];
                    rab += ca[c] * cb[c];
                }
                let (ga, gb) = (self.g_at(a), self.g_at(b));
                let var_a = (self.kernel.eval(a, a) - raa).max(0.0) / (ga * ga);
                let var_b = (self.kernel.eval(b, b) - rbb).max(0.0) / (gb * gb);
                let cov = (self.kernel.eval(a, b) - rab) / (ga * gb);
                information_gain(
                    means[2 * i] - means[2 * i + 1],
                    var_a + var_b - 2.0 * cov,
                    u,
                )
            })
            .collect()
    }

    /// Information gain (bits, Eq. 15-18, unified moments) of each pair `(a_i, b_i)`.
    pub fn information_gain(&self, a: Points<'_>, b: Points<'_>) -> Result<Vec<f64>> {
        if a.len() != b.len() {
            return Err(UuplError::LengthMismatch {
                what: "XB",
                got: b.len(),
                other: "XA",
                expected: a.len(),
            });
        }
        if a.dim() != b.dim() {
            return Err(UuplError::DimensionMismatch {
                what: "xb",
                expected: a.dim(),
                got: b.dim(),
            });
        }
        self.check_query_points("xa", &a)?;
        let u = self.acquisition_u();
        let pairs: Vec<(&[f64], &[f64])> = (0..a.len()).map(|i| (a.row(i), b.row(i))).collect();
        Ok(map_blocks(&pairs, |blk| self.ig_block(blk, u)))
    }

    /// Index of the candidate pair with the largest information gain (first on ties).
    pub fn next_query_among(&self, a: Points<'_>, b: Points<'_>) -> Result<usize> {
        if a.is_empty() {
            return Err(UuplError::Empty { what: "candidates" });
        }
        let ig = self.information_gain(a, b)?;
        Ok(argmax(&ig))
    }

    /// The pair in the box `bounds` (one `(lo, hi)` per dimension) with the largest
    /// information gain: `screening_pairs` random pairs, then a pattern search from the
    /// best `refine_starts` of them. Deterministic for a given `seed`.
    pub fn next_query(&self, bounds: &[(f64, f64)], seed: u64) -> Result<(Vec<f64>, Vec<f64>)> {
        check_bounds(bounds)?;
        let d = bounds.len();
        if let Some(expected) = self.dim().or(self.kernel.dim()) {
            if expected != d {
                return Err(UuplError::DimensionMismatch {
                    what: "bounds",
                    expected,
                    got: d,
                });
            }
        }
        self.ensure_fitted()?;
        let u = self.acquisition_u();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let total = self.query.screening_pairs;
        let cand: Vec<Vec<f64>> = (0..total)
            .map(|_| {
                (0..2 * d)
                    .map(|k| {
                        let (lo, hi) = bounds[k % d];
                        rng.random_range(lo..hi)
                    })
                    .collect()
            })
            .collect();
        let ig = self.ig_of(&cand, d, u);
        let mut order: Vec<usize> = (0..total).collect();
        order.sort_by(|&i, &j| ig[j].total_cmp(&ig[i]).then(i.cmp(&j)));
        let mut best = (cand[order[0]].clone(), ig[order[0]]);
        for &start in order.iter().take(self.query.refine_starts.max(1)) {
            let (x, v) = self.pattern_search(cand[start].clone(), ig[start], bounds, u);
            if v > best.1 {
                best = (x, v);
            }
        }
        let (a, b) = best.0.split_at(d);
        Ok((a.to_vec(), b.to_vec()))
    }

    fn ig_of(&self, cand: &[Vec<f64>], d: usize, u: f64) -> Vec<f64> {
        let pairs: Vec<(&[f64], &[f64])> = cand.iter().map(|c| c.split_at(d)).collect();
        map_blocks(&pairs, |blk| self.ig_block(blk, u))
    }

    /// Compass search in the `2d`-dimensional pair space, clamped to the box.
    fn pattern_search(
        &self,
        mut x: Vec<f64>,
        mut fx: f64,
        bounds: &[(f64, f64)],
        u: f64,
    ) -> (Vec<f64>, f64) {
        let d = bounds.len();
        let mut step = 0.125;
        for _ in 0..self.query.refine_sweeps {
            let mut moves = Vec::with_capacity(4 * d);
            for k in 0..2 * d {
                let (lo, hi) = bounds[k % d];
                for sign in [-1.0, 1.0] {
                    let mut y = x.clone();
                    y[k] = (y[k] + sign * step * (hi - lo)).clamp(lo, hi);
                    if y[k] != x[k] {
                        moves.push(y);
                    }
                }
            }
            let ig = self.ig_of(&moves, d, u);
            let i = argmax(&ig);
            if !moves.is_empty() && ig[i] > fx {
                x = moves.swap_remove(i);
                fx = ig[i];
            } else {
                step *= 0.5;
                if step < 1e-7 {
                    break;
                }
            }
        }
        (x, fx)
    }
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// `f` over `from..to`, in parallel when the `parallel` feature is on.
fn map_range<T: Send>(from: usize, to: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        if to.saturating_sub(from) > 64 {
            return (from..to).into_par_iter().map(&f).collect();
        }
    }
    (from..to).map(f).collect()
}

/// Applies `f` to blocks of [`BLOCK`] items and concatenates, in parallel when allowed.
fn map_blocks<I: Sync, T: Send>(items: &[I], f: impl Fn(&[I]) -> Vec<T> + Sync) -> Vec<T> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        if items.len() > BLOCK {
            return items.par_chunks(BLOCK).flat_map_iter(&f).collect();
        }
    }
    items.chunks(BLOCK).flat_map(f).collect()
}

impl<K: Kernel> PreferenceModel<K> {
    /// Replaces kernel and levels (e.g. during evidence maximisation) and refits, warm
    /// started from the current mode.
    pub fn set_hyperparameters(
        &mut self,
        kernel: K,
        levels: UncertaintyLevels,
    ) -> Result<FitReport> {
        kernel.validate()?;
        levels.validate()?;
        if let (Some(d), Some(k)) = (self.dim(), kernel.dim()) {
            if d != k {
                return Err(UuplError::DimensionMismatch {
                    what: "kernel",
                    expected: d,
                    got: k,
                });
            }
        }
        self.kernel = kernel;
        self.levels = levels;
        self.extend_c(0);
        self.fit()
    }

    /// The Laplace approximation of the log marginal likelihood of the answers,
    /// `ln p(D | theta) ~ Psi(f_hat) - ln|I + K W| / 2` (0 before any answer).
    pub fn log_evidence(&self) -> Result<f64> {
        self.ensure_fitted()?;
        Ok(self.state.as_ref().map_or(0.0, laplace::log_evidence))
    }
}

impl PreferenceModel<Rbf> {
    /// Gradient of [`log_evidence`](Self::log_evidence) with respect to `ln gamma` of an
    /// isotropic RBF kernel and to `ln s`, a common factor on all four scales `u_l`
    /// (Chu & Ghahramani's noise level: `u = sqrt(2) sigma`).
    pub fn log_evidence_gradient(&self) -> Result<[f64; 2]> {
        self.ensure_fitted()?;
        let Some(state) = &self.state else {
            return Ok([0.0, 0.0]);
        };
        let gamma = match self.kernel.scales() {
            crate::RbfScales::Isotropic(g) => *g,
            crate::RbfScales::Ard(_) => {
                return Err(UuplError::InvalidParameter {
                    name: "kernel",
                    reason: "the evidence gradient is implemented for isotropic RBF kernels".into(),
                })
            }
        };
        let n = self.comparisons.len();
        let x = |i: usize| self.store.get(i);
        // d k / d ln gamma = -gamma |x - y|^2 k
        let dk = |a: usize, b: usize| {
            let (p, q) = (x(a), x(b));
            let d2: f64 = p.iter().zip(q).map(|(u, v)| (u - v) * (u - v)).sum();
            -gamma * d2 * self.kernel.eval(p, q)
        };
        let dc_gamma = Mat::from_fn(n, n, |a, b| {
            let (p, q) = (&self.comparisons[a], &self.comparisons[b]);
            let num = (dk(p.winner, q.winner) - dk(p.winner, q.loser))
                - (dk(p.loser, q.winner) - dk(p.loser, q.loser));
            num / (self.levels.u(p.level) * self.levels.u(q.level))
        });
        let dc_scale = Mat::from_fn(n, n, |a, b| -2.0 * self.c[(a, b)]);
        Ok([
            laplace::log_evidence_derivative(&self.c, state, &dc_gamma),
            laplace::log_evidence_derivative(&self.c, state, &dc_scale),
        ])
    }
}

#[cfg(feature = "serde")]
mod file {
    use super::*;
    use serde::{de::DeserializeOwned, Deserialize, Serialize};

    /// Name in the `format` field of a serialized model.
    pub const MODEL_FORMAT: &str = "uupl-model";
    /// Version written by this build, and the only one it reads.
    pub const MODEL_VERSION: u64 = 1;

    #[derive(Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct ModelFile<K> {
        format: String,
        version: u64,
        kernel: K,
        levels: UncertaintyLevels,
        gmm: Option<GmmScaling>,
        acquisition: AcquisitionScale,
        newton: NewtonOptions,
        query: QueryOptions,
        dim: usize,
        points: Vec<Vec<f64>>,
        comparisons: Vec<(usize, usize, Level)>,
        alpha: Vec<f64>,
    }

    fn bad(msg: String) -> UuplError {
        UuplError::Format(msg)
    }

    impl<K: Kernel + Serialize + DeserializeOwned> PreferenceModel<K> {
        /// Versioned JSON of the whole model (configuration, data and the mode). Floats are
        /// written shortest-round-trip, so [`from_json`](Self::from_json) restores the same
        /// model bit for bit without refitting.
        pub fn to_json(&self) -> String {
            let file = ModelFile {
                format: MODEL_FORMAT.to_string(),
                version: MODEL_VERSION,
                kernel: self.kernel.clone(),
                levels: self.levels,
                gmm: self.gmm,
                acquisition: self.acquisition,
                newton: self.newton,
                query: self.query,
                dim: self.store.dim,
                points: (0..self.store.len())
                    .map(|i| self.store.get(i).to_vec())
                    .collect(),
                comparisons: self
                    .comparisons
                    .iter()
                    .map(|c| (c.winner, c.loser, c.level))
                    .collect(),
                alpha: self.alpha().to_vec(),
            };
            serde_json::to_string(&file).expect("model serialization cannot fail")
        }

        /// Reads a model written by [`to_json`](Self::to_json), validating every field.
        pub fn from_json(s: &str) -> Result<Self> {
            let value: serde_json::Value =
                serde_json::from_str(s).map_err(|e| bad(e.to_string()))?;
            let format = value.get("format").and_then(|v| v.as_str());
            if format != Some(MODEL_FORMAT) {
                return Err(bad(format!(
                    "expected \"format\": \"{MODEL_FORMAT}\", found {format:?}"
                )));
            }
            let version = value
                .get("version")
                .and_then(|v| v.as_u64())
                .ok_or_else(|| bad("missing or invalid \"version\"".into()))?;
            if version != MODEL_VERSION {
                return Err(UuplError::UnknownVersion {
                    format: MODEL_FORMAT,
                    found: version,
                    supported: MODEL_VERSION,
                });
            }
            let f: ModelFile<K> = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
            f.kernel.validate()?;
            f.levels.validate()?;
            if let Some(g) = &f.gmm {
                g.validate()?;
            }
            f.acquisition.validate()?;
            f.newton.validate()?;
            f.query.validate()?;
            crate::error::check_finite("alpha", &f.alpha)?;
            if f.alpha.len() != f.comparisons.len() {
                return Err(UuplError::DimensionMismatch {
                    what: "alpha",
                    expected: f.comparisons.len(),
                    got: f.alpha.len(),
                });
            }
            if let Some(d) = f.kernel.dim() {
                if !f.points.is_empty() && d != f.dim {
                    return Err(UuplError::DimensionMismatch {
                        what: "dim",
                        expected: d,
                        got: f.dim,
                    });
                }
            }
            let mut m = PreferenceModel::new(f.kernel, f.levels).with_gmm(f.gmm);
            m.acquisition = f.acquisition;
            m.newton = f.newton;
            m.query = f.query;
            if !f.points.is_empty() {
                if f.dim == 0 {
                    return Err(bad("points given with dim 0".into()));
                }
                m.store = PointStore::new(f.dim);
                for p in &f.points {
                    if p.len() != f.dim {
                        return Err(UuplError::DimensionMismatch {
                            what: "points",
                            expected: f.dim,
                            got: p.len(),
                        });
                    }
                    crate::error::check_finite("points", p)?;
                    if m.store.find(p).is_some() {
                        return Err(bad(format!("duplicate point {p:?}")));
                    }
                    m.store.intern(p);
                }
            }
            let npts = m.store.len();
            for (index, &(winner, loser, level)) in f.comparisons.iter().enumerate() {
                if winner >= npts || loser >= npts {
                    return Err(bad(format!(
                        "comparison {index} refers to a point index beyond {npts}"
                    )));
                }
                if winner == loser {
                    return Err(UuplError::SelfComparison { index });
                }
                m.comparisons.push(Comparison {
                    winner,
                    loser,
                    level,
                });
            }
            m.recompute_gmm_mass();
            m.extend_c(0);
            if !m.comparisons.is_empty() {
                let state = laplace::state_at(&m.c, f.alpha, &m.newton)?;
                m.install(state);
            }
            Ok(m)
        }
    }
}

#[cfg(feature = "serde")]
pub use file::{MODEL_FORMAT, MODEL_VERSION};
