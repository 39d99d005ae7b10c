//! Inducing points for the sparse model: a greedy low-rank factor of the kernel matrix.
//!
//! The inducing points `Z` are chosen among the unique points by *greedy variance*: a
//! pivoted Cholesky of the points' kernel matrix `K`, computed one column at a time
//! without ever forming `K` (Fine & Scheinberg 2001; Harbrecht, Peters & Schneider 2012).
//! Step `k` takes the point whose variance is least explained by the points taken so
//! far, so the factor `Phi` (`M x m`) satisfies `K ~ Phi Phi^T` with
//! `Phi = K_XZ L^{-T}`, `K_ZZ = L L^T` (the rows of `Phi` at the pivots), and
//! `K - Phi Phi^T` is positive semi-definite; its largest diagonal entry is the
//! residual that [`PreferenceModel::inducing_points`](crate::PreferenceModel::inducing_points)
//! reports. It stops after `max_points` points or when that residual falls below
//! [`RESIDUAL_TOLERANCE`] times the largest prior variance, whichever comes first; in the
//! second case the sparse model equals the exact one to that tolerance.
//! Every pivot of `L` is at least `sqrt(RESIDUAL_TOLERANCE)` times the prior standard
//! deviation, so `L` is well conditioned and no jitter is needed. Cost `O(M m^2)` time
//! and `O(M m)` memory.

use faer::Mat;

use crate::kernel::Kernel;
use crate::linalg;
use crate::points::PointStore;

/// Relative residual variance at which the greedy selection stops early.
pub const RESIDUAL_TOLERANCE: f64 = 1e-10;

/// `K ~ Phi Phi^T` for the stored points, with its inducing points.
#[derive(Debug, Clone)]
pub(crate) struct LowRank {
    /// The chosen points (indices into the store), in the order they were taken.
    pub pivots: Vec<usize>,
    /// `Phi` (`M x m`): row `i` is `L^{-1} k_Z(x_i)`.
    pub phi: Mat<f64>,
    /// `L` (`m x m`, lower triangular): `K_ZZ = L L^T`.
    pub l: Mat<f64>,
    /// The largest residual variance `k(x_i, x_i) - |Phi_i|^2` left over the points.
    pub residual: f64,
}

impl LowRank {
    /// The greedy factor of the kernel matrix of `store`'s points, with at most
    /// `max_points` inducing points.
    pub fn select<K: Kernel>(kernel: &K, store: &PointStore, max_points: usize) -> Self {
        let n = store.len();
        let mut diag: Vec<f64> = (0..n)
            .map(|i| {
                let x = store.get(i);
                kernel.eval(x, x)
            })
            .collect();
        let scale = diag.iter().fold(0.0f64, |a, &b| a.max(b));
        let cap = max_points.min(n);
        // Phi grows one column per point taken; column k is
        // (k(., x_p) - Phi[:, ..k] Phi[p, ..k]^T) / sqrt(d_p), one matrix-vector product
        // that reads Phi once (the selection's cost is this read, O(M m^2) in all)
        let mut phi = Mat::<f64>::zeros(n, cap);
        let mut pivots = Vec::with_capacity(cap);
        let mut taken = vec![false; n];
        let mut residual = scale;
        let mut row = vec![0.0; cap];
        for k in 0..cap {
            let (p, d) = diag.iter().enumerate().filter(|(i, _)| !taken[*i]).fold(
                (usize::MAX, f64::NEG_INFINITY),
                |best, (i, &d)| {
                    if d > best.1 {
                        (i, d)
                    } else {
                        best
                    }
                },
            );
            residual = d.max(0.0);
            if p == usize::MAX || d <= RESIDUAL_TOLERANCE * scale {
                break;
            }
            let xp = store.get(p);
            for (j, r) in row[..k].iter_mut().enumerate() {
                *r = phi[(p, j)];
            }
            let mut col: Vec<f64> = (0..n).map(|i| kernel.eval(store.get(i), xp)).collect();
            if k > 0 {
                let mut sub = vec![0.0; n];
                linalg::gemv(phi.as_ref().subcols(0, k), &row[..k], &mut sub);
                for (v, s) in col.iter_mut().zip(&sub) {
                    *v -= s;
                }
            }
            let s = d.sqrt();
            for v in col.iter_mut() {
                *v /= s;
            }
            // the pivot's own entry is exactly sqrt(d); earlier pivots have no residual
            col[p] = s;
            for &q in &pivots {
                col[q] = 0.0;
            }
            for (di, v) in diag.iter_mut().zip(&col) {
                *di -= v * v;
            }
            diag[p] = 0.0;
            taken[p] = true;
            pivots.push(p);
            phi.col_as_slice_mut(k).copy_from_slice(&col);
            residual = diag
                .iter()
                .zip(&taken)
                .filter(|(_, t)| !**t)
                .fold(0.0f64, |a, (d, _)| a.max(*d));
        }
        let m = pivots.len();
        let phi = phi.subcols(0, m).to_owned();
        let l = Mat::from_fn(m, m, |i, j| if j <= i { phi[(pivots[i], j)] } else { 0.0 });
        Self {
            pivots,
            phi,
            l,
            residual,
        }
    }

    /// Number of inducing points.
    pub fn len(&self) -> usize {
        self.pivots.len()
    }

    /// `phi(x) = L^{-1} k_Z(x)` from the kernel values `kz` at the inducing points
    /// (overwritten).
    pub fn features(&self, kz: &mut [f64]) {
        let m = self.len();
        for i in 0..m {
            let mut v = kz[i];
            for j in 0..i {
                v -= self.l[(i, j)] * kz[j];
            }
            kz[i] = v / self.l[(i, i)];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::Rbf;

    fn store(n: usize) -> PointStore {
        let mut s = PointStore::new(2);
        for i in 0..n {
            let t = i as f64;
            s.intern(&[(0.37 * t).sin() * 2.0, (0.11 * t).cos() * 2.0]);
        }
        s
    }

    #[test]
    fn the_factor_reproduces_the_kernel_and_its_residual() {
        let k = Rbf::from_lengthscale(0.8).unwrap();
        let s = store(60);
        for m in [5, 15, 60] {
            let lr = LowRank::select(&k, &s, m);
            let n = s.len();
            let mut max_diag_residual = 0.0f64;
            for i in 0..n {
                for j in 0..n {
                    let kij = k.eval(s.get(i), s.get(j));
                    let approx: f64 = (0..lr.len()).map(|c| lr.phi[(i, c)] * lr.phi[(j, c)]).sum();
                    if i == j {
                        max_diag_residual = max_diag_residual.max(kij - approx);
                        assert!(kij - approx >= -1e-12, "residual must be PSD");
                    }
                    // the residual is PSD, so its entries are bounded by the diagonal
                    assert!((kij - approx).abs() <= lr.residual + 1e-9);
                }
            }
            assert!((max_diag_residual - lr.residual).abs() < 1e-9);
            // rows at the pivots are L, and features() reproduces every row of Phi
            for i in 0..n {
                let mut kz: Vec<f64> = lr
                    .pivots
                    .iter()
                    .map(|&p| k.eval(s.get(i), s.get(p)))
                    .collect();
                lr.features(&mut kz);
                for (c, v) in kz.iter().enumerate() {
                    assert!((v - lr.phi[(i, c)]).abs() < 1e-8, "row {i} col {c}");
                }
            }
        }
        // a smooth kernel: the residual reaches the tolerance and selection stops early
        let lr = LowRank::select(&Rbf::from_lengthscale(3.0).unwrap(), &s, 60);
        assert!(lr.len() < 60);
        assert!(lr.residual <= RESIDUAL_TOLERANCE);
    }

    #[test]
    fn duplicate_directions_are_never_taken_twice() {
        // points closer than the tolerance can resolve: their residual vanishes
        let k = Rbf::from_lengthscale(1.0).unwrap();
        let mut s = PointStore::new(1);
        for x in [0.0, 1e-9, 2e-9, 1.0] {
            s.intern(&[x]);
        }
        let lr = LowRank::select(&k, &s, 4);
        assert_eq!(lr.len(), 2, "pivots {:?}", lr.pivots);
        for i in 0..lr.len() {
            assert!(lr.l[(i, i)] >= RESIDUAL_TOLERANCE.sqrt());
        }
    }
}
