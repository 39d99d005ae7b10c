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
                self.likelihood
                    .level_terms(
                        outcome,
                        c.level,
                        sign * (y[p] + self.pairs[p].offset) / scales.u(c.level),
                    )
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
        let point = state.report.space == SolverSpace::Point;
        let mut means = Vec::with_capacity(xs.len());
        let npts = self.store.len();
        // pair space: S A k_x row by row; point space: the k_x as columns, then R K_X
        let mut v = Mat::<f64>::zeros(if point { 0 } else { self.pairs.len() }, xs.len());
        let mut kxs = Mat::<f64>::zeros(if point { npts } else { 0 }, xs.len());
        let mut kx = vec![0.0; npts];
        let mut gs = Vec::with_capacity(if with_g { xs.len() } else { 0 });
        // the stored points row by row from one slice (no index arithmetic per entry);
        // the sums run in the same order as before, so the values are bit for bit the same
        let dim = self.store.dim.max(1);
        let store = &self.store.coords[..npts * self.store.dim];
        let weights = &self.mean_weights[..npts];
        for (col, x) in xs.iter().enumerate() {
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
                    gs.push(1.0 + (norm * sum).min(crate::gmm::MAX_GMM_NORM));
                }
                None => {
                    for ((k, xm), w) in kx.iter_mut().zip(store.chunks_exact(dim)).zip(weights) {
                        *k = self.kernel.eval(x, xm);
                        mean += *k * w;
                    }
                    if with_g {
                        gs.push(1.0);
                    }
                }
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

    pub(super) fn predict_block(&self, xs: &[&[f64]]) -> Vec<(f64, f64, f64)> {
        let (means, v, g) = self.project_with(xs, true);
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
