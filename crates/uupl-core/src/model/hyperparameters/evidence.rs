//! The evidence of the answers, Laplace or EP, and its gradients in the kernel's
//! log-lengthscales, its variance and the answer noise.

use crate::model::*;

/// The evidence of the answers with its derivatives, as the hyperparameter fit needs
/// them.
pub(crate) struct EvidenceWithGradient {
    /// `ln Z`.
    pub log_evidence: f64,
    /// `d ln Z / d ln l`, one entry per log-lengthscale.
    pub gradient: Vec<f64>,
    /// EP site parameters (empty for Laplace).
    pub sites: Vec<(f64, f64)>,
    /// `d ln Z / d sigma` of the answer noise; EP only.
    pub noise_slope: Option<f64>,
    /// `d ln Z / d ln v` of the kernel's prior variance: every kernel value scales with
    /// `v`, so it is the sensitivity contracted with the covariance itself.
    pub variance_slope: f64,
    /// `d ln Z / d t` of the kernel's [`shape_parameters`](Kernel::shape_parameters).
    pub shape_slope: Vec<f64>,
}

/// Splits a gradient of [`gradient_from_point_sensitivity`](PreferenceModel::gradient_from_point_sensitivity)
/// into its log-lengthscale and shape-parameter parts.
fn split(mut grad: Vec<f64>, np: usize) -> (Vec<f64>, Vec<f64>) {
    let shape = grad.split_off(np.min(grad.len()));
    (grad, shape)
}

/// `sum_ij a_ij b_ij` of two matrices of the same shape.
pub(super) fn frobenius(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
    (0..a.ncols())
        .map(|j| {
            a.col_as_slice(j)
                .iter()
                .zip(b.col_as_slice(j))
                .map(|(x, y)| x * y)
                .sum::<f64>()
        })
        .sum()
}

impl<K: Kernel> PreferenceModel<K> {
    /// The Laplace approximation of the log marginal likelihood of the answers,
    /// `ln p(D | theta) ~ Psi(f_hat) - ln|I + K W| / 2` (0 before any answer).
    pub fn log_evidence(&self) -> Result<f64> {
        self.ensure_fitted()?;
        Ok(self.state.as_ref().map_or(0.0, laplace::log_evidence))
    }

    /// Gradient of [`log_evidence`](Self::log_evidence) with respect to the kernel's
    /// log-lengthscales ([`Kernel::log_lengthscales`]: one entry for an isotropic kernel,
    /// one per dimension for ARD), the implicit dependence of the mode included. Zeros
    /// before any answer.
    pub fn log_evidence_gradient(&self) -> Result<Vec<f64>> {
        Ok(self.laplace_gradients()?.0)
    }

    /// The Laplace evidence's `(d ln Z / d ln l, d ln Z / d ln v, d ln Z / d t)` (`t`
    /// the kernel's shape parameters).
    pub(super) fn laplace_gradients(&self) -> Result<(Vec<f64>, f64, Vec<f64>)> {
        self.ensure_fitted()?;
        let np = self.kernel.log_lengthscales().len();
        let ns = self.kernel.shape_parameters().len();
        let Some((c, state)) = self.pair_view()? else {
            return Ok((vec![0.0; np], 0.0, vec![0.0; ns]));
        };
        let sens = laplace::evidence_sensitivity(&self.problem_with(&c, SolverSpace::Pair), &state);
        let (grad, shape) = split(self.gradient_from_sensitivity(&sens, None), np);
        Ok((grad, frobenius(&sens, &c), shape))
    }

    /// The evidence of the answers under `approximation`: Laplace (what
    /// [`log_evidence`](Self::log_evidence) gives) or EP (what the lengthscales are
    /// fitted by, see [`crate::hyperparameters`]); 0 before any answer.
    pub fn log_evidence_with(&self, approximation: EvidenceApproximation) -> Result<f64> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .log_evidence)
    }

    /// The gradient of [`log_evidence_with`](Self::log_evidence_with) with respect to the
    /// kernel's log-lengthscales.
    pub fn log_evidence_gradient_with(
        &self,
        approximation: EvidenceApproximation,
    ) -> Result<Vec<f64>> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .gradient)
    }

    /// `d ln Z / d ln v` of [`log_evidence_with`](Self::log_evidence_with) in the
    /// kernel's prior variance `v` (every kernel value scales with `v`). What the
    /// variance fit of [`crate::hyperparameters::VarianceFit`] follows.
    pub fn log_evidence_variance_gradient(
        &self,
        approximation: EvidenceApproximation,
    ) -> Result<f64> {
        Ok(self
            .evidence_and_gradient(approximation, None, None)?
            .variance_slope)
    }

    /// `d ln Z / d sigma` of the EP evidence in the [`answer_noise`](Self::answer_noise)
    /// `sigma` (0 at `sigma = 0`, where the evidence is even in `sigma`). Only the EP
    /// evidence has it: the Laplace one gives an error.
    pub fn log_evidence_noise_gradient(&self, approximation: EvidenceApproximation) -> Result<f64> {
        self.evidence_and_gradient(approximation, None, None)?
            .noise_slope
            .ok_or(UuplError::InvalidParameter {
                name: "approximation",
                reason: "the answer-noise gradient is computed for the EP evidence only".into(),
            })
    }

    /// `(ln Z, d ln Z / d ln l, EP site parameters)` under `approximation`; EP starts
    /// from `warm` site parameters when given, and its gradient reads kernel values from
    /// `point_kernel` (the stored points' kernel matrix; built here when not given). The
    /// Laplace branch needs a fitted model.
    pub(crate) fn evidence_and_gradient(
        &self,
        approximation: EvidenceApproximation,
        warm: Option<&[(f64, f64)]>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Result<EvidenceWithGradient> {
        match approximation {
            EvidenceApproximation::Laplace => {
                let (gradient, variance_slope, shape_slope) = self.laplace_gradients()?;
                Ok(EvidenceWithGradient {
                    log_evidence: self.log_evidence()?,
                    gradient,
                    sites: Vec::new(),
                    noise_slope: None,
                    variance_slope,
                    shape_slope,
                })
            }
            EvidenceApproximation::Ep => {
                let np = self.kernel.log_lengthscales().len();
                if self.pairs.is_empty() {
                    return Ok(EvidenceWithGradient {
                        log_evidence: 0.0,
                        gradient: vec![0.0; np],
                        sites: Vec::new(),
                        noise_slope: Some(0.0),
                        variance_slope: 0.0,
                        shape_slope: vec![0.0; self.kernel.shape_parameters().len()],
                    });
                }
                if self.solver_space() == SolverSpace::Point && self.k.nrows() == self.store.len() {
                    let pairs: Vec<(usize, usize)> =
                        self.pairs.iter().map(|p| (p.lo, p.hi)).collect();
                    let e = ep::evidence_points(
                        &self.k,
                        &pairs,
                        &self.ep_sites(),
                        &self.likelihood,
                        warm,
                    )?;
                    let (grad, shape_slope) = split(
                        self.gradient_from_point_sensitivity(
                            &e.sensitivity,
                            point_kernel.or(Some(&self.k)),
                        ),
                        np,
                    );
                    return Ok(EvidenceWithGradient {
                        log_evidence: e.log_evidence,
                        gradient: grad,
                        shape_slope,
                        variance_slope: frobenius(&e.sensitivity, &self.k),
                        sites: e.sites,
                        noise_slope: Some(self.answer_noise * e.scale_slope),
                    });
                }
                let c = self.pair_matrix()?;
                let e = ep::evidence(&c, &self.ep_sites(), &self.likelihood, warm)?;
                // without the caller's kernel matrix, the stored points' one, so that the
                // gradient of every caller takes the same path (for radial kernels,
                // Kernel::radial_slope)
                let own;
                let point_kernel = match point_kernel {
                    Some(k) => k,
                    None => {
                        own = self.point_kernel();
                        &own
                    }
                };
                let (grad, shape_slope) = split(
                    self.gradient_from_sensitivity(&e.sensitivity, Some(point_kernel)),
                    np,
                );
                Ok(EvidenceWithGradient {
                    log_evidence: e.log_evidence,
                    gradient: grad,
                    shape_slope,
                    variance_slope: frobenius(&e.sensitivity, &c),
                    sites: e.sites,
                    noise_slope: Some(self.answer_noise * e.scale_slope),
                })
            }
        }
    }

    /// Every answer as an EP site on its pair's gap `f_lo - f_hi`.
    pub(super) fn ep_sites(&self) -> Vec<ep::Site> {
        let u = self.effective_levels().as_array();
        let mut sites = Vec::with_capacity(self.comparisons.len());
        for (p, pair) in self.pairs.iter().enumerate() {
            let scales = pair.scales.as_ref().unwrap_or(&u);
            for (n, l, outcome) in pair.cells() {
                for _ in 0..n {
                    sites.push(ep::Site {
                        pair: p,
                        outcome,
                        u: scales[l.index()],
                        level: l,
                    });
                }
            }
        }
        sites
    }

    /// `d ln Z / d ln l`, then `d ln Z / d t` of the kernel's shape parameters, from a
    /// pair-space sensitivity `M` (`d ln Z = sum M_pq dC_pq`); kernel values come from
    /// `point_kernel` when given (no exponentials).
    pub(super) fn gradient_from_sensitivity(
        &self,
        sens: &Mat<f64>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Vec<f64> {
        // d ln Z = sum_pq M_pq dC_pq with C = A K A^T: contract with Q = A^T M A over points
        let (npairs, npts) = (self.pairs.len(), self.store.len());
        let mut r = Mat::<f64>::zeros(npairs, npts);
        for (q, pair) in self.pairs.iter().enumerate() {
            for p in 0..npairs {
                r[(p, pair.lo)] += sens[(p, q)];
                r[(p, pair.hi)] -= sens[(p, q)];
            }
        }
        // Q = A^T R a column at a time: R's column read in order, Q's written within one
        // column (each entry sums its pairs in the same order as row by row would)
        let mut qm = Mat::<f64>::zeros(npts, npts);
        for b in 0..npts {
            let rb = r.col_as_slice(b);
            let qb = qm.col_as_slice_mut(b);
            for (p, pair) in self.pairs.iter().enumerate() {
                qb[pair.lo] += rb[p];
                qb[pair.hi] -= rb[p];
            }
        }
        self.gradient_from_point_sensitivity(&qm, point_kernel)
    }

    /// `d ln Z / d ln l`, then `d ln Z / d t` of the kernel's shape parameters, from a
    /// symmetric point-space sensitivity `Q` (`d ln Z = sum Q_ab dK_ab`; every
    /// sensitivity here is symmetric, and so is `A^T M A` of a symmetric pair-space
    /// one): each off-diagonal entry of the lower triangle counts twice.
    pub(super) fn gradient_from_point_sensitivity(
        &self,
        qm: &Mat<f64>,
        point_kernel: Option<&Mat<f64>>,
    ) -> Vec<f64> {
        let np = self.kernel.log_lengthscales().len();
        let ns = self.kernel.shape_parameters().len();
        let npts = self.store.len();
        let kernel = &self.kernel;
        let radial = ns == 0 && kernel.radial_slope(1.0, 1.0).is_some() && self.spread_is_finite();
        if let Some(k) = point_kernel.filter(|_| radial) {
            return self.radial_gradient(qm, k);
        }
        let mut grad = vec![0.0; np + ns];
        let mut dk = vec![0.0; np + ns];
        for b in 0..npts {
            let xb = self.store.get(b);
            // the lower triangle down its columns (reading across rows misses the cache)
            let col = qm.col_as_slice(b);
            for a in b..npts {
                let w = if a == b { col[a] } else { 2.0 * col[a] };
                if w == 0.0 {
                    continue;
                }
                dk.iter_mut().for_each(|x| *x = 0.0);
                let xa = self.store.get(a);
                match point_kernel {
                    Some(k) => kernel.gradient_from_value(xa, xb, k[(a, b)], &mut dk[..np]),
                    None => {
                        kernel.eval_with_gradient(xa, xb, &mut dk[..np]);
                    }
                }
                if ns > 0 {
                    kernel.shape_gradient(xa, xb, &mut dk[np..]);
                }
                for (g, d) in grad.iter_mut().zip(&dk) {
                    *g += w * d;
                }
            }
        }
        grad
    }

    /// Whether every squared coordinate spread of the stored points, in lengthscales, is
    /// finite, so that [`radial_gradient`](Self::radial_gradient)'s sums of
    /// `s_ab (x_aj - x_bj)^2` cannot meet `0 * inf` (points some 1e154 lengthscales
    /// apart take the per-entry path, whose kernel gradients are 0 there).
    pub(super) fn spread_is_finite(&self) -> bool {
        let theta = self.kernel.log_lengthscales();
        let n = self.store.len();
        (0..self.store.dim).all(|j| {
            let column = (0..n).map(|a| self.store.get(a)[j]);
            let (lo, hi, sum) = column.fold(
                (f64::INFINITY, f64::NEG_INFINITY, 0.0),
                |(lo, hi, sum), x| (lo.min(x), hi.max(x), sum + x),
            );
            let spread = hi - lo;
            let w = (-2.0 * theta[if theta.len() == 1 { 0 } else { j }]).exp();
            n == 0 || (sum.is_finite() && (spread * spread * w).is_finite())
        })
    }

    /// [`gradient_from_point_sensitivity`](Self::gradient_from_point_sensitivity) for a
    /// kernel with a [`Kernel::radial_slope`], from its matrix `k` of the stored points:
    /// `d ln Z / d ln l_j = sum_ab Q_ab s_ab (x_aj - x_bj)^2 / l_j^2`, one column of the
    /// lower triangle at a time over coordinates stored by dimension (centred, so that
    /// the squared differences lose nothing to large offsets).
    pub(super) fn radial_gradient(&self, qm: &Mat<f64>, k: &Mat<f64>) -> Vec<f64> {
        let kernel = &self.kernel;
        let theta = kernel.log_lengthscales();
        let npts = self.store.len();
        let d = self.store.dim;
        let inv_l2: Vec<f64> = (0..d)
            .map(|j| (-2.0 * theta[if theta.len() == 1 { 0 } else { j }]).exp())
            .collect();
        let coords: Vec<Vec<f64>> = (0..d)
            .map(|j| {
                let col: Vec<f64> = (0..npts).map(|a| self.store.get(a)[j]).collect();
                let mean = col.iter().sum::<f64>() / npts.max(1) as f64;
                col.iter().map(|x| x - mean).collect()
            })
            .collect();
        let mut acc = vec![0.0; d];
        let mut r2 = vec![0.0; npts];
        let mut c = vec![0.0; npts];
        for b in 0..npts {
            let rows = b + 1..npts;
            let r2 = &mut r2[rows.clone()];
            r2.iter_mut().for_each(|x| *x = 0.0);
            for (xs, w) in coords.iter().zip(&inv_l2) {
                let xb = xs[b];
                for (r, xa) in r2.iter_mut().zip(&xs[rows.clone()]) {
                    *r += (xa - xb) * (xa - xb) * w;
                }
            }
            let (q, kb) = (
                &qm.col_as_slice(b)[rows.clone()],
                &k.col_as_slice(b)[rows.clone()],
            );
            let c = &mut c[rows.clone()];
            for (((ci, qi), ki), ri) in c.iter_mut().zip(q).zip(kb).zip(r2.iter()) {
                // each off-diagonal entry of the symmetric Q counts twice
                *ci = 2.0 * qi * kernel.radial_slope(*ki, *ri).unwrap_or(0.0);
            }
            for (xs, a) in coords.iter().zip(acc.iter_mut()) {
                let xb = xs[b];
                // four running sums, so that the additions do not wait on each other
                let mut lanes = [0.0; 4];
                let xa = &xs[rows.clone()];
                let (cc, xc) = (c.chunks_exact(4), xa.chunks_exact(4));
                let (cr, xr) = (cc.remainder(), xc.remainder());
                for (c4, x4) in cc.zip(xc) {
                    for l in 0..4 {
                        lanes[l] += c4[l] * (x4[l] - xb) * (x4[l] - xb);
                    }
                }
                for (ci, xi) in cr.iter().zip(xr) {
                    lanes[0] += ci * (xi - xb) * (xi - xb);
                }
                *a += (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
            }
        }
        let per_dim: Vec<f64> = acc.iter().zip(&inv_l2).map(|(a, w)| a * w).collect();
        if theta.len() == 1 {
            vec![per_dim.iter().sum()]
        } else {
            per_dim
        }
    }

    /// `d ln Z / d ln s` for a common factor `s` on all four scales `u_l` (Chu &
    /// Ghahramani's noise level, `u = sqrt(2) sigma`). Scaling every `u` by `s` is the same
    /// model as scaling `K` by `1 / s^2`, so this is the kernel-variance derivative with
    /// `dC = -2 C`. 0 before any answer.
    pub fn log_evidence_scale_derivative(&self) -> Result<f64> {
        self.ensure_fitted()?;
        let Some((c, state)) = self.pair_view()? else {
            return Ok(0.0);
        };
        let sens = laplace::evidence_sensitivity(&self.problem_with(&c, SolverSpace::Pair), &state);
        let n = self.pairs.len();
        Ok((0..n)
            .map(|j| (0..n).map(|i| -2.0 * sens[(i, j)] * c[(i, j)]).sum::<f64>())
            .sum())
    }
}
