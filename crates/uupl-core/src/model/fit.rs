//! The Newton driver: warm starts after new answers or a new kernel, a cold restart when
//! a warm one fails, and updates that keep their changes only when they succeed.

use super::*;

impl<K: Kernel> PreferenceModel<K> {
    /// Runs `f` on the model and keeps its changes only if it succeeds: a call that
    /// returns an error leaves the model exactly as it was, and so does one that panics
    /// (a bug: the model is restored, then the panic goes on to the caller, where the
    /// Python bindings turn it into `NumericalError`).
    pub(super) fn atomically<T>(&mut self, f: impl FnOnce(&mut Self) -> Result<T>) -> Result<T> {
        let saved = self.clone();
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(self))) {
            Ok(Ok(v)) => Ok(v),
            Ok(Err(e)) => {
                *self = saved;
                Err(e)
            }
            Err(panic) => {
                *self = saved;
                std::panic::resume_unwind(panic)
            }
        }
    }

    /// Runs Newton again from the current mode with the current settings (after
    /// [`set_newton`](Self::set_newton)); a converged model takes at most the few
    /// polishing steps of [`FitReport::iterations`].
    pub fn fit(&mut self) -> Result<FitReport> {
        self.atomically(|m| {
            let warm = m.current_warm();
            m.refit(warm)
        })
    }

    /// Newton from `warm`, and once more from the prior mean if that fails; installs the
    /// result only if it converged.
    pub(super) fn refit(&mut self, warm: Warm) -> Result<FitReport> {
        if self.comparisons.is_empty() {
            self.state = None;
            self.mean_weights.clear();
            return Ok(self.fit_report());
        }
        self.ensure_matrices()?;
        let space = self.solver_space();
        let warm = self.start_in(space, warm);
        let can_restart = warm.iter().any(|&b| b != 0.0);
        let first = laplace::fit(&self.problem(), warm, &self.newton);
        let state = match first {
            Ok(s) if s.report.converged || !can_restart => s,
            Err(e) if !can_restart => return Err(e),
            first => {
                let n = match space {
                    SolverSpace::Point => self.store.len(),
                    _ => self.pairs.len(),
                };
                let cold = vec![0.0; n];
                let mut second = laplace::fit(&self.problem(), cold, &self.newton)?;
                second.report.restarted = true;
                match first {
                    Ok(f) => {
                        second.report.iterations += f.report.iterations;
                        second.report.step_halvings += f.report.step_halvings;
                        if second.report.converged || second.report.residual < f.report.residual {
                            second
                        } else {
                            f
                        }
                    }
                    Err(_) => second,
                }
            }
        };
        let report = state.report;
        if report.converged {
            self.install(state);
            Ok(report)
        } else {
            Err(self.not_converged(&report))
        }
    }

    /// The iterate of `space` that `warm` describes: `beta` in pair space; in point space
    /// `a` when it has one entry per point, else `A^T beta` (the same `f`).
    ///
    /// Sparse: `v` when `warm` holds sparse weights of as many inducing points, else
    /// `Phi^T A^T beta` (at the mode `v = Phi^T A^T g` and `beta = g`, so a converged
    /// mode converts exactly).
    pub(super) fn start_in(&self, space: SolverSpace, warm: Warm) -> Vec<f64> {
        let at_beta = |beta: &[f64]| {
            let mut a = vec![0.0; self.store.len()];
            for (p, b) in self.pairs.iter().zip(beta) {
                a[p.lo] += b;
                a[p.hi] -= b;
            }
            a
        };
        match space {
            SolverSpace::Point
                if warm.a_space == SolverSpace::Point && warm.a.len() == self.store.len() =>
            {
                warm.a
            }
            SolverSpace::Point => at_beta(&warm.beta),
            SolverSpace::Sparse { .. } => {
                let lr = self
                    .low_rank
                    .as_ref()
                    .expect("the sparse factor is built before a fit");
                if matches!(warm.a_space, SolverSpace::Sparse { .. }) && warm.a.len() == lr.len() {
                    return warm.a;
                }
                let a = at_beta(&warm.beta);
                let mut v = vec![0.0; lr.len()];
                linalg::matvec_transposed(lr.phi.as_ref(), &a, &mut v);
                v
            }
            _ => warm.beta,
        }
    }

    pub(super) fn install(&mut self, state: LaplaceState) {
        self.mean_weights = if state.report.space == SolverSpace::Point {
            state.a.clone()
        } else if let (SolverSpace::Sparse { .. }, Some(lr)) = (state.report.space, &self.low_rank)
        {
            // mean(x) = phi(x)^T v = k_Z(x)^T L^{-T} v: weights on the inducing points
            let m = lr.len();
            let mut wz = state.a.clone();
            for i in (0..m).rev() {
                let mut t = wz[i];
                for j in i + 1..m {
                    t -= lr.l[(j, i)] * wz[j];
                }
                wz[i] = t / lr.l[(i, i)];
            }
            let mut w = vec![0.0; self.store.len()];
            for (&p, v) in lr.pivots.iter().zip(wz) {
                w[p] = v;
            }
            w
        } else {
            let mut w = vec![0.0; self.store.len()];
            for (p, &b) in self.pairs.iter().zip(&state.beta) {
                w[p.lo] += b;
                w[p.hi] -= b;
            }
            w
        };
        self.state = Some(state);
    }

    pub(super) fn not_converged(&self, r: &FitReport) -> UuplError {
        UuplError::NotConverged {
            iterations: r.iterations,
            residual: r.residual,
            tolerance: self.newton.tolerance,
        }
    }

    pub(super) fn ensure_fitted(&self) -> Result<()> {
        match &self.state {
            Some(s) if !s.report.converged => Err(self.not_converged(&s.report)),
            _ => Ok(()),
        }
    }

    pub(super) fn current_warm(&self) -> Warm {
        match &self.state {
            Some(s) => Warm {
                beta: s.beta.clone(),
                a: s.a.clone(),
                a_space: s.report.space,
            },
            None => Warm::pair(vec![0.0; self.pairs.len()]),
        }
    }

    /// Starting point after pairs `old_pairs..` were added: the previous mode for the old
    /// pairs (whose answers may have grown) and 0 for each new one; in point space the
    /// previous `a` and 0 for each new point. (Starting a new pair at the exact maximiser
    /// of `Psi` along its coordinate was measured in comparison space: no fewer Newton
    /// iterations.)
    pub(super) fn warm_start(&mut self, old_pairs: usize) -> Warm {
        let Some(state) = self.state.take() else {
            return Warm::pair(vec![0.0; self.pairs.len()]);
        };
        let (mut beta, mut a) = (state.beta, state.a);
        beta.truncate(old_pairs);
        beta.resize(self.pairs.len(), 0.0);
        if state.report.space == SolverSpace::Point {
            // new points are appended, so the old ones keep their indices
            a.resize(self.store.len(), 0.0);
        } else {
            // the sparse weights belong to the old inducing points
            a.clear();
        }
        Warm {
            beta,
            a,
            a_space: state.report.space,
        }
    }

    /// Swaps in a kernel with other lengthscales (same family and variance) and refits
    /// warm. Not atomic: callers wrap it.
    pub(crate) fn replace_kernel(&mut self, kernel: K) -> Result<FitReport> {
        self.kernel = kernel;
        // a population prior's mean may have changed with it
        for p in 0..self.pairs.len() {
            let (lo, hi) = (self.pairs[p].lo, self.pairs[p].hi);
            self.pairs[p].offset = self.prior_mean_gap(lo, hi);
        }
        self.build_matrices(0, 0)?;
        // a new kernel means new inducing points: start from the pair weights
        let warm = Warm::pair(self.current_warm().beta);
        self.refit(warm)
    }
}
