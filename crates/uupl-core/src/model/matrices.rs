//! The kernel in the space Newton iterates in: `C = A K A^T` over the distinct pairs,
//! `K` over the points, or the sparse factor `Phi`; built incrementally and refused above
//! the dense cap before anything is allocated.

use super::*;

/// `C` and the Laplace state of the current mode in pair space, borrowed or built.
pub(super) type PairView<'a> = (
    std::borrow::Cow<'a, Mat<f64>>,
    std::borrow::Cow<'a, LaplaceState>,
);

impl<K: Kernel> PreferenceModel<K> {
    /// Brings the matrix of the current space up to date after points `old_points..`
    /// and pairs `old_pairs..` were added (0, 0: rebuild, after a kernel change), and
    /// drops the other space's. Refuses, before allocating, a matrix larger than
    /// [`MAX_DENSE_DIM`](crate::laplace::MAX_DENSE_DIM).
    pub(super) fn build_matrices(&mut self, old_pairs: usize, old_points: usize) -> Result<()> {
        match self.solver_space() {
            SolverSpace::Point => {
                laplace::check_dense("unique points (point-space Newton)", self.store.len())?;
                self.c = Mat::zeros(0, 0);
                self.low_rank = None;
                self.extend_k(old_points);
            }
            SolverSpace::Sparse { inducing } => {
                laplace::check_dense("inducing points (sparse model)", inducing)?;
                let cells = self
                    .store
                    .len()
                    .saturating_mul(inducing.min(self.store.len()));
                if cells > MAX_SPARSE_CELLS {
                    return Err(UuplError::TooLarge {
                        what: "unique points x inducing points (sparse model)",
                        size: cells,
                        limit: MAX_SPARSE_CELLS,
                        reason: "the factor Phi of the sparse model would not fit in memory",
                    });
                }
                self.c = Mat::zeros(0, 0);
                self.k = Mat::zeros(0, 0);
                self.low_rank = Some(LowRank::select(&self.kernel, &self.store, inducing));
            }
            _ => {
                self.low_rank = None;
                laplace::check_dense(
                    "distinct compared pairs (pair-space Newton)",
                    self.pairs.len(),
                )?;
                self.k = Mat::zeros(0, 0);
                self.extend_c(old_pairs);
            }
        }
        Ok(())
    }

    /// The matrices are those of the current space and data (rebuilt if the space
    /// changed, e.g. after [`set_newton`](Self::set_newton)).
    pub(super) fn ensure_matrices(&mut self) -> Result<()> {
        let current = match self.solver_space() {
            SolverSpace::Point => self.k.nrows() == self.store.len(),
            SolverSpace::Sparse { .. } => self
                .low_rank
                .as_ref()
                .is_some_and(|l| l.phi.nrows() == self.store.len()),
            _ => self.c.nrows() == self.pairs.len(),
        };
        if current {
            Ok(())
        } else {
            self.build_matrices(0, 0)
        }
    }

    /// Rebuilds `K` keeping the block of the first `from` points; entry `(a, b)`,
    /// `a >= b`, is `k(x_a, x_b)` as in [`point_kernel`](Self::point_kernel).
    pub(super) fn extend_k(&mut self, from: usize) {
        let n = self.store.len();
        let from = from.min(self.k.nrows());
        let kernel = &self.kernel;
        let store = &self.store;
        let rows: Vec<Vec<f64>> = map_range(from, n, |a| {
            let xa = store.get(a);
            (0..=a).map(|b| kernel.eval(xa, store.get(b))).collect()
        });
        let mut k = Mat::zeros(n, n);
        for j in 0..from {
            k.col_as_slice_mut(j)[..from].copy_from_slice(&self.k.col_as_slice(j)[..from]);
        }
        for (a, row) in (from..n).zip(rows) {
            for (b, v) in row.into_iter().enumerate() {
                k[(a, b)] = v;
                k[(b, a)] = v;
            }
        }
        self.k = k;
    }

    /// Rebuilds `C` keeping the block of the first `from` pairs.
    ///
    /// Entry `C[a, b]` (`a >= b`) is computed in one canonical order so that `C` is bitwise
    /// symmetric and identical however the model was built (incrementally or from a file).
    pub(super) fn extend_c(&mut self, from: usize) {
        self.c = self.gather_c(&self.c, from);
    }

    /// `C` for the current pairs, copying the block of the first `from` pairs from `old`.
    pub(super) fn gather_c(&self, old: &Mat<f64>, from: usize) -> Mat<f64> {
        let n = self.pairs.len();
        let from = from.min(old.nrows());
        let ends: Vec<(&[f64], &[f64])> = self
            .pairs
            .iter()
            .map(|p| (self.store.get(p.lo), self.store.get(p.hi)))
            .collect();
        let kernel = &self.kernel;
        let entry = |a: usize, b: usize| {
            let ((pw, pl), (qw, ql)) = (ends[b], ends[a]);
            (kernel.eval(pw, qw) - kernel.eval(pw, ql))
                - (kernel.eval(pl, qw) - kernel.eval(pl, ql))
        };
        let rows: Vec<Vec<f64>> = map_range(from, n, |k| (0..=k).map(|j| entry(k, j)).collect());
        let mut c = Mat::zeros(n, n);
        for j in 0..from {
            c.col_as_slice_mut(j)[..from].copy_from_slice(&old.col_as_slice(j)[..from]);
        }
        for (k, row) in (from..n).zip(rows) {
            for (j, v) in row.into_iter().enumerate() {
                c[(k, j)] = v;
                c[(j, k)] = v;
            }
        }
        c
    }

    /// The kernel matrix of the stored points (both triangles).
    pub(super) fn point_kernel(&self) -> Mat<f64> {
        let n = self.store.len();
        let kernel = &self.kernel;
        // serial: a few milliseconds at most, and between EP runs a thread pool's wake-up
        // costs more than it saves on two cores (measured)
        let mut k = Mat::zeros(n, n);
        for b in 0..n {
            let xb = self.store.get(b);
            for a in b..n {
                let v = kernel.eval(self.store.get(a), xb);
                k[(a, b)] = v;
                k[(b, a)] = v;
            }
        }
        k
    }

    /// Swaps in a kernel with other lengthscales and rebuilds `C` without refitting the
    /// Laplace mode (for EP evidence evaluations on a working copy; the copy's posterior
    /// is stale until [`replace_kernel`](Self::replace_kernel)).
    ///
    /// Returns the kernel matrix of the stored points, from which `C` was gathered (the
    /// evidence gradient reuses its values).
    pub(crate) fn replace_kernel_unfitted(&mut self, kernel: K) -> Result<Mat<f64>> {
        if self.solver_space() == SolverSpace::Point {
            // EP runs in point space on K itself
            self.kernel = kernel;
            self.k = self.point_kernel();
            return Ok(self.k.clone());
        }
        laplace::check_dense("distinct compared pairs (EP evidence)", self.pairs.len())?;
        self.kernel = kernel;
        let k = self.point_kernel();
        // C_ab = (k(w_b, w_a) - k(w_b, l_a)) - (k(l_b, w_a) - k(l_b, l_a)), in the order
        // extend_c sums, so that both give the same C bit for bit
        let n = self.pairs.len();
        let mut c = Mat::zeros(n, n);
        for (b, pb) in self.pairs.iter().enumerate() {
            // k is symmetric bit for bit: read the two columns of b's points
            let (kl, kh) = (k.col_as_slice(pb.lo), k.col_as_slice(pb.hi));
            for (a, pa) in self.pairs.iter().enumerate().skip(b) {
                let v = (kl[pa.lo] - kl[pa.hi]) - (kh[pa.lo] - kh[pa.hi]);
                c[(a, b)] = v;
                c[(b, a)] = v;
            }
        }
        self.c = c;
        Ok(k)
    }

    pub(super) fn problem(&self) -> Problem<'_> {
        match self.solver_space() {
            SolverSpace::Point => self.problem_with(&self.k, SolverSpace::Point),
            SolverSpace::Sparse { .. } => {
                let lr = self
                    .low_rank
                    .as_ref()
                    .expect("the sparse factor is built before a fit");
                self.problem_with(&lr.phi, SolverSpace::Sparse { inducing: lr.len() })
            }
            _ => self.problem_with(&self.c, SolverSpace::Pair),
        }
    }

    pub(super) fn problem_with<'a>(
        &'a self,
        matrix: &'a Mat<f64>,
        space: SolverSpace,
    ) -> Problem<'a> {
        Problem {
            matrix,
            space,
            pairs: &self.pairs,
            u: self.effective_levels().as_array(),
            likelihood: &self.likelihood,
        }
    }

    /// `C`, borrowed when the model iterates in pair space, else built (for the EP
    /// evidence and the evidence gradients, which work in pair space).
    pub(super) fn pair_matrix(&self) -> Result<std::borrow::Cow<'_, Mat<f64>>> {
        if self.c.nrows() == self.pairs.len() {
            return Ok(std::borrow::Cow::Borrowed(&self.c));
        }
        laplace::check_dense(
            "distinct compared pairs (pair-space evidence)",
            self.pairs.len(),
        )?;
        Ok(std::borrow::Cow::Owned(self.gather_c(&Mat::zeros(0, 0), 0)))
    }

    /// The current mode in pair space: `C` and the Laplace state at `beta` (the model's
    /// own when it iterates in pair space). `None` before any answer.
    pub(super) fn pair_view(&self) -> Result<Option<PairView<'_>>> {
        use std::borrow::Cow;
        let Some(state) = &self.state else {
            return Ok(None);
        };
        if state.report.space != SolverSpace::Point {
            return Ok(Some((Cow::Borrowed(&self.c), Cow::Borrowed(state))));
        }
        let c = self.pair_matrix()?;
        let pair = laplace::state_at(
            &self.problem_with(&c, SolverSpace::Pair),
            state.beta.clone(),
            &self.newton,
        )?;
        Ok(Some((c, Cow::Owned(pair))))
    }
}
