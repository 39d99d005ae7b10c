//! The posterior at new points: means, raw and unified variances, covariances and the
//! GMM factor `G(x)`, in blocks of [`BLOCK`] points.

use super::*;

impl<K: Kernel> PreferenceModel<K> {
    /// The MAP latent values `f` at the unique points.
    pub fn latent_mode(&self) -> Result<Vec<f64>> {
        if self.is_empty() {
            return Ok(Vec::new());
        }
        let pts: Vec<&[f64]> = (0..self.store.len()).map(|i| self.store.get(i)).collect();
        self.ensure_fitted()?;
        Ok(pts.iter().map(|p| self.mean_at(p)).collect())
    }

    /// `alpha` in comparison space: `r(z_c)` of each answer at the mode, so that
    /// `f = K A^T alpha` with the `N x M` answer matrix `A` (`1/u_c` entries), the
    /// paper's Eq. 10. Computed from the pair-space mode, in the order of
    /// [`comparisons`](Self::comparisons).
    pub fn alpha(&self) -> Vec<f64> {
        let Some(state) = &self.state else {
            return Vec::new();
        };
        let y = &state.y;
        let scales = self.effective_levels();
        self.comparisons
            .iter()
            .map(|c| {
                let (p, sign) = self.pair_of(c);
                let outcome = if c.tie { Outcome::Tie } else { Outcome::First };
                let u = self.pairs[p]
                    .scales
                    .map_or(scales.u(c.level), |s| s[c.level.index()]);
                self.likelihood
                    .level_terms(outcome, c.level, sign * (y[p] + self.pairs[p].offset) / u)
                    .map_or(0.0, |t| t.g)
            })
            .collect()
    }

    pub(super) fn check_query_points(&self, what: &'static str, x: &Points<'_>) -> Result<()> {
        self.check_dims(&[(what, x.dim())])?;
        self.check_in_space(what, x)?;
        self.ensure_fitted()
    }

    /// The posterior mean at `x`: the kernel's prior mean ([`Kernel::prior_mean`], 0 but
    /// for a population prior) plus `k_x^T A^T beta`.
    pub(super) fn mean_at(&self, x: &[f64]) -> f64 {
        let prior = self.kernel.prior_mean(x);
        if let Some(lr) = self.sparse_factor() {
            return prior
                + lr.pivots
                    .iter()
                    .map(|&m| self.mean_weights[m] * self.kernel.eval(x, self.store.get(m)))
                    .sum::<f64>();
        }
        prior
            + self
                .mean_weights
                .iter()
                .enumerate()
                .map(|(m, w)| w * self.kernel.eval(x, self.store.get(m)))
                .sum::<f64>()
    }

    /// `m(x_lo) - m(x_hi)` of the kernel's prior mean at two stored points: the offset of
    /// their pair's gap in the likelihood.
    pub(super) fn prior_mean_gap(&self, lo: usize, hi: usize) -> f64 {
        self.kernel.prior_mean(self.store.get(lo)) - self.kernel.prior_mean(self.store.get(hi))
    }

    /// The low-rank factor the current state was fitted with (sparse space only).
    pub(super) fn sparse_factor(&self) -> Option<&LowRank> {
        match self.state.as_ref()?.report.space {
            SolverSpace::Sparse { .. } => self.low_rank.as_ref(),
            _ => None,
        }
    }

    /// `G(x)` of the uncertainty-weighted GMM (1 without GMM or data).
    pub(super) fn g_at(&self, x: &[f64]) -> f64 {
        match self.gmm_terms(x.len()) {
            None => 1.0,
            Some((s2, norm)) => {
                let sum: f64 = self
                    .gmm_mass
                    .iter()
                    .enumerate()
                    .map(|(m, &w)| {
                        let r2 = self.kernel.normalised_sq_dist(x, self.store.get(m));
                        w * (-r2 / s2).exp()
                    })
                    .sum();
                1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM)
            }
        }
    }

    /// `(2 s^2, normalising constant)` of the GMM's components, or `None` when `G = 1`
    /// (no GMM or no answers). The mixture is a density over the lengthscale-normalised
    /// coordinates `x_i / l_i`.
    pub(super) fn gmm_terms(&self, dim: usize) -> Option<(f64, f64)> {
        let g = self.gmm.as_ref()?;
        if self.comparisons.is_empty() {
            return None;
        }
        let norm = gaussian_norm(dim, g.width()).min(crate::gmm::MAX_GMM_NORM);
        Some((2.0 * g.width() * g.width(), norm))
    }

    /// Means and `V = L^{-1} S A k_X` (pairs x n; point space: `L^{-1} R k_X`, rank x n)
    /// for a block of points.
    pub(super) fn project(&self, xs: &[&[f64]]) -> (Vec<f64>, Mat<f64>) {
        let (means, v, _) = self.project_with(xs, false);
        (means, v)
    }

    /// [`project`](Self::project), and with `with_g` also `G(x)` of each point (else an
    /// empty vector); the dense solvers take `G`'s distances from the kernel's.
    pub(super) fn project_with(
        &self,
        xs: &[&[f64]],
        with_g: bool,
    ) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let gmm = if with_g {
            self.gmm_terms(xs.first().map_or(0, |x| x.len()))
        } else {
            None
        };
        let g_of = |xs: &[&[f64]]| -> Vec<f64> {
            if with_g {
                xs.iter().map(|x| self.g_at(x)).collect()
            } else {
                Vec::new()
            }
        };
        let Some(state) = &self.state else {
            let prior = xs.iter().map(|x| self.kernel.prior_mean(x)).collect();
            return (prior, Mat::zeros(0, xs.len()), g_of(xs));
        };
        if let Some(lr) = self.sparse_factor() {
            // DTC: var = k(x, x) - |U phi(x)|^2, phi(x) = L_Z^{-1} k_Z(x)
            let mut feats = Mat::<f64>::zeros(lr.len(), xs.len());
            let mut means = Vec::with_capacity(xs.len());
            for (col, x) in xs.iter().enumerate() {
                let kz = feats.col_as_slice_mut(col);
                let mut mean = 0.0;
                for (k, &p) in kz.iter_mut().zip(&lr.pivots) {
                    *k = self.kernel.eval(x, self.store.get(p));
                    mean += *k * self.mean_weights[p];
                }
                means.push(mean + self.kernel.prior_mean(x));
                lr.features(kz);
            }
            let v = linalg::product(state.r.as_ref(), feats.as_ref());
            return (means, v, g_of(xs));
        }
        // the stored points row by row from one slice (no index arithmetic per entry);
        // the sums run in the same order as before, so the values are bit for bit the same
        let npts = self.store.len();
        let dim = self.store.dim.max(1);
        let store = &self.store.coords[..npts * self.store.dim];
        let weights = &self.mean_weights[..npts];
        self.project_dense(state, xs, with_g, |col, kx| {
            let x = xs[col];
            let mut mean = 0.0;
            match gmm {
                Some((s2, norm)) => {
                    let mass = &self.gmm_mass[..npts];
                    let mut sum = 0.0;
                    for (((k, xm), w), gm) in kx
                        .iter_mut()
                        .zip(store.chunks_exact(dim))
                        .zip(weights)
                        .zip(mass)
                    {
                        let (kv, r2) = self.kernel.eval_and_sq_dist(x, xm);
                        *k = kv;
                        mean += kv * w;
                        sum += gm * (-r2 / s2).exp();
                    }
                    (mean, 1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM))
                }
                None => {
                    for ((k, xm), w) in kx.iter_mut().zip(store.chunks_exact(dim)).zip(weights) {
                        *k = self.kernel.eval(x, xm);
                        mean += *k * w;
                    }
                    (mean, 1.0)
                }
            }
        })
    }

    /// [`project_with`](Self::project_with) (with `G`) for the query screening: for a
    /// kernel of the form `v exp(-sum_i w_i d_i^2)` ([`Kernel::gaussian_weights`]) in a
    /// pair- or point-space state, each point's kernel and GMM columns take their
    /// exponentials over the whole column at once ([`crate::vexp`], within 1 ulp of
    /// libm's); any other kernel or state takes `project_with`.
    pub(super) fn project_for_scores(&self, xs: &[&[f64]]) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let dim = self.store.dim;
        let (Some(state), Some(w)) = (&self.state, self.kernel.gaussian_weights(dim)) else {
            return self.project_with(xs, true);
        };
        if self.sparse_factor().is_some() || dim == 0 {
            return self.project_with(xs, true);
        }
        let npts = self.store.len();
        let store = &self.store.coords[..npts * dim];
        let weights = &self.mean_weights[..npts];
        let gmm = self.gmm_terms(dim);
        let mass = if gmm.is_some() {
            &self.gmm_mass[..npts]
        } else {
            &[][..]
        };
        let variance = self.kernel.variance();
        let mut dens = vec![0.0; mass.len()];
        let by_axis = by_axis(store, dim);
        self.project_dense(state, xs, true, |col, kx| {
            neg_weighted_sq_dists(xs[col], &by_axis, &w, kx);
            if let Some((s2, _)) = gmm {
                // the GMM's exponent -r^2 / (2 s^2), r^2 = 2 q in lengthscales
                for (e, k) in dens.iter_mut().zip(kx.iter()) {
                    *e = (2.0 * k) / s2;
                }
                crate::vexp::exp_in_place(&mut dens);
            }
            crate::vexp::exp_in_place(kx);
            let mut mean = 0.0;
            for (k, wm) in kx.iter_mut().zip(weights) {
                *k *= variance;
                mean += *k * wm;
            }
            let g = match gmm {
                Some((_, norm)) => {
                    let sum: f64 = mass.iter().zip(&dens).map(|(m, e)| m * e).sum();
                    1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM)
                }
                None => 1.0,
            };
            (mean, g)
        })
    }

    /// The dense (pair or point space) half of [`project_with`](Self::project_with):
    /// `fill(col, k_x)` writes the kernel column `k(x_col, stored points)` into `k_x` and
    /// returns `(sum_m k_m w_m, G(x_col))` (`G` = 1 without GMM); the prior mean, `V` and
    /// its triangular solve are done here.
    fn project_dense(
        &self,
        state: &LaplaceState,
        xs: &[&[f64]],
        with_g: bool,
        mut fill: impl FnMut(usize, &mut [f64]) -> (f64, f64),
    ) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let point = state.report.space == SolverSpace::Point;
        let mut means = Vec::with_capacity(xs.len());
        let npts = self.store.len();
        // pair space: S A k_x row by row; point space: the k_x as columns, then R K_X
        let mut v = Mat::<f64>::zeros(if point { 0 } else { self.pairs.len() }, xs.len());
        let mut kxs = Mat::<f64>::zeros(if point { npts } else { 0 }, xs.len());
        let mut kx = vec![0.0; npts];
        let mut gs = Vec::with_capacity(if with_g { xs.len() } else { 0 });
        for (col, x) in xs.iter().enumerate() {
            let (mean, g) = fill(col, &mut kx);
            if with_g {
                gs.push(g);
            }
            means.push(mean + self.kernel.prior_mean(x));
            if point {
                kxs.col_as_slice_mut(col).copy_from_slice(&kx);
            } else {
                let vc = v.col_as_slice_mut(col);
                for ((out, pair), s) in vc.iter_mut().zip(&self.pairs).zip(&state.s) {
                    *out = s * (kx[pair.lo] - kx[pair.hi]);
                }
            }
        }
        if point {
            v = linalg::product(state.r.as_ref(), kxs.as_ref());
        }
        linalg::solve_lower(state.l.as_ref(), v.as_mut(), Par::Seq);
        (means, v, gs)
    }

    /// [`project_with`](Self::project_with) (with `G`) for the points `idx` of an input
    /// whose kernel columns come from the per-axis factors `t`: `k(x, x_m)` is
    /// `v prod_i T_i(x_i, m)` and `G`'s densities the same product of their own factors.
    fn project_axes(
        &self,
        xs: &[&[f64]],
        idx: &[usize],
        t: &AxisFactors,
    ) -> (Vec<f64>, Mat<f64>, Vec<f64>) {
        let npts = self.store.len();
        let weights = &self.mean_weights[..npts];
        let mass = &self.gmm_mass[..];
        let variance = self.kernel.variance();
        let mut gbuf = vec![0.0; if t.gmm.is_empty() { 0 } else { npts }];
        let cols: Vec<&[f64]> = idx.iter().map(|&i| xs[i]).collect();
        let Some(state) = &self.state else {
            return self.project_with(&cols, true);
        };
        self.project_dense(state, &cols, true, |col, kx| {
            let rows = t.rows_of(idx[col]);
            t.product(&t.kern, rows, kx);
            let mut mean = 0.0;
            for (k, w) in kx.iter_mut().zip(weights) {
                *k *= variance;
                mean += *k * w;
            }
            let g = match t.gmm_norm {
                Some(norm) => {
                    t.product(&t.gmm, rows, &mut gbuf);
                    let sum: f64 = gbuf.iter().zip(mass).map(|(d, gm)| gm * d).sum();
                    1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM)
                }
                None => 1.0,
            };
            (mean, g)
        })
    }

    /// The posterior means at the points `idx` of `xs` from the per-axis factors `t`
    /// (the sums of [`mean_at`](Self::mean_at), in the same order).
    fn means_axes(&self, xs: &[&[f64]], idx: &[usize], t: &AxisFactors) -> Vec<f64> {
        let npts = self.store.len();
        let weights = &self.mean_weights[..npts];
        let variance = self.kernel.variance();
        let mut kx = vec![0.0; npts];
        idx.iter()
            .map(|&i| {
                t.product(&t.kern, t.rows_of(i), &mut kx);
                let sum: f64 = kx
                    .iter()
                    .zip(weights)
                    .map(|(k, w)| w * (variance * k))
                    .sum();
                self.kernel.prior_mean(xs[i]) + sum
            })
            .collect()
    }

    /// The per-axis factors of the kernel columns (and with `with_g` of `G`'s densities)
    /// at the points of `x`, when they pay: a
    /// dense (not sparse) fitted state, a product-Gaussian kernel
    /// ([`Kernel::gaussian_weights`]), at least [`AXIS_MIN_POINTS`] points and at most a
    /// quarter as many distinct (axis, value) pairs as points (a tensor grid has
    /// `sum_i n_i` against `prod_i n_i`), and a table of at most [`AXIS_MAX_CELLS`].
    fn axis_factors(&self, x: &Points<'_>, with_g: bool) -> Option<AxisFactors> {
        let state = self.state.as_ref()?;
        if matches!(state.report.space, SolverSpace::Sparse { .. }) {
            return None;
        }
        let (n, dim, npts) = (x.len(), x.dim(), self.store.len());
        if n < AXIS_MIN_POINTS || npts == 0 || self.store.dim != dim {
            return None;
        }
        let w = self.kernel.gaussian_weights(dim)?;
        let limit = n / 4;
        // distinct values of each axis (by bits), and each point's row in the tables
        let mut rows = vec![0u32; n * dim];
        let mut values: Vec<(usize, f64)> = Vec::new();
        for axis in 0..dim {
            let mut seen: HashMap<u64, u32, BitsHasher> = HashMap::default();
            for i in 0..n {
                let u = x.row(i)[axis];
                let next = values.len();
                let r = *seen.entry(u.to_bits()).or_insert_with(|| {
                    values.push((axis, u));
                    next as u32
                });
                if values.len() > limit {
                    return None;
                }
                rows[i * dim + axis] = r;
            }
        }
        if values.len().saturating_mul(npts) > AXIS_MAX_CELLS {
            return None;
        }
        let gmm_norm = if with_g {
            self.gmm_terms(dim).map(|(_, norm)| norm)
        } else {
            None
        };
        let s2 = self.gmm_terms(dim).map_or(1.0, |(s2, _)| s2);
        let store = &self.store.coords[..npts * dim];
        let mut kern = Vec::with_capacity(values.len() * npts);
        let mut gmm = Vec::with_capacity(if gmm_norm.is_some() {
            values.len() * npts
        } else {
            0
        });
        for &(axis, u) in &values {
            for xm in store.chunks_exact(dim) {
                let d = u - xm[axis];
                let q = w[axis] * d * d;
                kern.push((-q).exp());
                if gmm_norm.is_some() {
                    gmm.push((-(2.0 * q) / s2).exp());
                }
            }
        }
        Some(AxisFactors {
            npts,
            dim,
            kern,
            gmm,
            gmm_norm,
            rows,
        })
    }

    pub(super) fn predict_block(&self, xs: &[&[f64]]) -> Vec<(f64, f64, f64)> {
        let (means, v, g) = self.project_with(xs, true);
        self.block_moments(xs, means, &v, g)
    }

    /// `(mean, k(x, x) - |v_x|^2, G(x))` of each point of a projected block.
    fn block_moments(
        &self,
        xs: &[&[f64]],
        means: Vec<f64>,
        v: &Mat<f64>,
        g: Vec<f64>,
    ) -> Vec<(f64, f64, f64)> {
        xs.iter()
            .enumerate()
            .map(|(i, x)| {
                let col = v.col(i);
                let reduction: f64 = (0..v.nrows()).map(|c| col[c] * col[c]).sum();
                let var = (self.kernel.eval(x, x) - reduction).max(0.0);
                (means[i], var, g[i])
            })
            .collect()
    }

    /// Mean, raw variance and `G(x)` at each point of `x`.
    pub fn predict(&self, x: Points<'_>) -> Result<Prediction> {
        self.check_query_points("x", &x)?;
        let rows: Vec<&[f64]> = (0..x.len()).map(|i| x.row(i)).collect();
        let out = match self.axis_factors(&x, true) {
            Some(t) => {
                let idx: Vec<usize> = (0..rows.len()).collect();
                map_blocks(&idx, |b| {
                    let (means, v, g) = self.project_axes(&rows, b, &t);
                    self.block_moments(
                        &b.iter().map(|&i| rows[i]).collect::<Vec<_>>(),
                        means,
                        &v,
                        g,
                    )
                })
            }
            None => map_blocks(&rows, |b| self.predict_block(b)),
        };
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
        if let Some(t) = self.axis_factors(&x, false) {
            let idx: Vec<usize> = (0..rows.len()).collect();
            return Ok(map_blocks(&idx, |b| self.means_axes(&rows, b, &t)));
        }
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
    /// (`Cov / (G G^T)`) when `unified` and GMM scaling is on. `n^2` above
    /// [`MAX_CELLS`](crate::limits::MAX_CELLS) is refused with
    /// [`UuplError::TooLarge`] before anything is allocated.
    pub fn predict_cov(&self, x: Points<'_>, unified: bool) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_query_points("x", &x)?;
        crate::limits::check_cells("predict_cov: points x points", x.len(), x.len())?;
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
        self.check_dims(&[("xa", pa.dim()), ("xb", pb.dim())])?;
        let mut both = a.to_vec();
        both.extend_from_slice(b);
        let (mean, cov) = self.predict_cov(Points::new(&both, a.len())?, unified)?;
        Ok(PairPrediction {
            mean: [mean[0], mean[1]],
            cov: [[cov[0], cov[1]], [cov[2], cov[3]]],
        })
    }
}

/// Fewest points of a [`predict`](PreferenceModel::predict) call that try the per-axis
/// factors (below it the distinct-value count costs about what it could save).
const AXIS_MIN_POINTS: usize = 64;

/// Largest table of per-axis factors, in entries (32 MB of `f64` with the GMM's).
const AXIS_MAX_CELLS: usize = 1 << 21;

/// The kernel's (and `G`'s) per-axis factors on the distinct coordinate values of a
/// prediction input: row `r` of `kern` holds `exp(-w_i (u_r - x_{m,i})^2)` over the
/// stored points `m` for the axis `i` and value `u_r` of that row, `gmm` the same with
/// `G`'s width, and `rows` each input point's row per axis.
struct AxisFactors {
    npts: usize,
    dim: usize,
    kern: Vec<f64>,
    gmm: Vec<f64>,
    gmm_norm: Option<f64>,
    rows: Vec<u32>,
}

impl AxisFactors {
    /// The table rows of input point `i`, one per axis.
    fn rows_of(&self, i: usize) -> &[u32] {
        &self.rows[i * self.dim..(i + 1) * self.dim]
    }

    /// `out[m] = prod_i table[rows[i]][m]`, multiplied in axis order.
    fn product(&self, table: &[f64], rows: &[u32], out: &mut [f64]) {
        let row = |r: u32| &table[r as usize * self.npts..(r as usize + 1) * self.npts];
        out.copy_from_slice(row(rows[0]));
        for &r in &rows[1..] {
            for (o, f) in out.iter_mut().zip(row(r)) {
                *o *= f;
            }
        }
    }
}

/// A hasher for `f64` bit patterns: one multiply and a fold (the keys are coordinates,
/// not attacker-chosen, and a `HashMap` with the default SipHash costs more than the
/// exponentials it saves on small grids).
#[derive(Default, Clone, Copy)]
struct BitsHasher;

impl std::hash::BuildHasher for BitsHasher {
    type Hasher = BitsHash;
    fn build_hasher(&self) -> BitsHash {
        BitsHash(0)
    }
}

/// The state of [`BitsHasher`].
struct BitsHash(u64);

impl std::hash::Hasher for BitsHash {
    fn finish(&self) -> u64 {
        let h = self.0.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^ (h >> 29)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0.rotate_left(8)) ^ u64::from(b);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 ^= v;
    }
}

/// The coordinates of `points` (`dim` each, one point after another) axis by axis: one
/// contiguous row of every point's coordinate `i` per axis `i`.
pub(super) fn by_axis(points: &[f64], dim: usize) -> Vec<Vec<f64>> {
    (0..dim)
        .map(|i| points.chunks_exact(dim).map(|p| p[i]).collect())
        .collect()
}

/// `out[m] = -sum_i w_i (x_i - p_mi)^2` for each point `p_m` whose coordinates are
/// `axes[i][m]` ([`by_axis`]): the exponents of a Gaussian kernel's column, summed over
/// the axes in order (`-(a + b)` as `-a - b`, the same value), a contiguous pass per axis.
pub(super) fn neg_weighted_sq_dists(x: &[f64], axes: &[Vec<f64>], w: &[f64], out: &mut [f64]) {
    out.fill(0.0);
    for ((xi, wi), axis) in x.iter().zip(w).zip(axes) {
        for (o, p) in out.iter_mut().zip(axis) {
            let d = xi - p;
            *o -= wi * d * d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(gmm: bool) -> PreferenceModel {
        let k = Rbf::from_gamma(0.5).unwrap();
        let levels = UncertaintyLevels::design(&k).unwrap();
        let mut m = PreferenceModel::new(k, levels)
            .with_gmm(gmm.then(GmmScaling::default))
            .unwrap();
        for i in 0..12 {
            let t = f64::from(i) / 4.0;
            m.add(&[t, -t], &[t.cos(), t.sin()], Level::Confident)
                .unwrap();
        }
        m
    }

    #[test]
    fn axis_factors_are_taken_for_grids_only() {
        let grid: Vec<f64> = (0..20)
            .flat_map(|i| (0..20).flat_map(move |j| [f64::from(i) * 0.1, f64::from(j) * 0.1]))
            .collect();
        let scattered: Vec<f64> = (0..800).map(|i| (f64::from(i) * 0.7548).fract()).collect();
        for gmm in [false, true] {
            let m = model(gmm);
            let t = m
                .axis_factors(&Points::new(&grid, 2).unwrap(), true)
                .unwrap();
            // 20 values on each axis, one row of factors per stored point each
            assert_eq!(t.kern.len(), 40 * m.store.len());
            assert_eq!(t.gmm.is_empty(), !gmm);
            let means = m
                .axis_factors(&Points::new(&grid, 2).unwrap(), false)
                .unwrap();
            assert!(means.gmm.is_empty());
            assert!(m
                .axis_factors(&Points::new(&scattered, 2).unwrap(), true)
                .is_none());
            // too few points to pay
            assert!(m
                .axis_factors(&Points::new(&grid[..100], 2).unwrap(), true)
                .is_none());
        }
    }
}
