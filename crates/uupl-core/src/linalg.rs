//! The only module that talks to faer's factorisations: dense Cholesky (plain and
//! pivoted) and triangular solves.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::{Mat, MatMut, MatRef, Par};

use crate::error::{Result, UuplError};

/// Matrices at least this large are factored on all threads. Measured on 2 cores inside
/// the Newton loop: with the parallel factorisation from N = 800 up, the N = 1000 fit took
/// 294 ms; sequential, 150 ms. In isolation it pays off only from a few thousand.
const PARALLEL_FROM: usize = 2500;
/// Matrix products of at least this many multiply-adds run on all threads (a `256^3`
/// product takes about 2 ms on one core; the pool's wake-up is a few microseconds).
const PARALLEL_PRODUCT_FROM: usize = 1 << 24;

/// Overwrites the lower triangle of the symmetric positive definite `b` with its Cholesky
/// factor `L` (`b = L L^T`); the strict upper triangle is left as it was and never read.
pub(crate) fn cholesky_lower_in_place(b: &mut Mat<f64>) -> Result<()> {
    let n = b.nrows();
    let par = if n >= PARALLEL_FROM {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    };
    let req = cholesky_in_place_scratch::<f64>(n, par, Default::default());
    let mut buf = MemBuffer::new(req);
    let stack = MemStack::new(&mut buf);
    let out = cholesky_in_place(
        b.as_mut(),
        Default::default(),
        par,
        stack,
        Default::default(),
    );
    clear_upper_simd();
    out.map(|_| ()).map_err(|e| UuplError::Numerical {
        what: "Cholesky factorisation",
        reason: format!("{e:?}"),
    })
}

/// Overwrites the lower triangle of the symmetric positive semi-definite `w` with a
/// pivoted Cholesky factor: with the returned permutation `perm` and rank `r`,
/// `w[perm[i], perm[j]] = sum_{k < r} L[i, k] L[j, k]` (columns `r..` of `L` are not
/// part of the factor). The rank is numerical: the factorisation stops when the largest
/// remaining pivot is below `n eps` times the largest diagonal entry.
pub(crate) fn pivoted_cholesky_lower_in_place(w: &mut Mat<f64>) -> Result<(Vec<usize>, usize)> {
    use faer::linalg::cholesky::llt_pivoting::factor as piv;
    let n = w.nrows();
    let par = if n >= PARALLEL_FROM {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    };
    let req = piv::cholesky_in_place_scratch::<usize, f64>(n, par, Default::default());
    let mut buf = MemBuffer::new(req);
    let stack = MemStack::new(&mut buf);
    let (mut perm, mut perm_inv) = (vec![0usize; n], vec![0usize; n]);
    let out = piv::cholesky_in_place(
        w.as_mut(),
        &mut perm,
        &mut perm_inv,
        par,
        stack,
        Default::default(),
    )
    .map(|(info, _)| info.rank);
    clear_upper_simd();
    let rank = out.map_err(|e| UuplError::Numerical {
        what: "pivoted Cholesky factorisation",
        reason: format!("{e:?}"),
    })?;
    Ok((perm, rank))
}

/// `R` (`rank x n`) with `R^T R = w` for a symmetric positive semi-definite `w` (lower
/// triangle read, consumed), from [`pivoted_cholesky_lower_in_place`] at its numerical
/// rank.
pub(crate) fn psd_factor(mut w: Mat<f64>) -> Result<Mat<f64>> {
    let n = w.nrows();
    if (0..n).all(|i| w[(i, i)] <= 0.0) {
        // zero (the factorisation would divide by its first pivot, 0): rank 0
        return Ok(Mat::zeros(0, n));
    }
    let (perm, rank) = pivoted_cholesky_lower_in_place(&mut w)?;
    let mut r = Mat::<f64>::zeros(rank, n);
    for k in 0..rank {
        let col = w.col_as_slice(k);
        for i in k..n {
            r[(k, perm[i])] = col[i];
        }
    }
    Ok(r)
}

/// Solves `L X = rhs` in place (reads only the lower triangle of `l`).
pub(crate) fn solve_lower(l: MatRef<'_, f64>, rhs: MatMut<'_, f64>, par: Par) {
    solve_lower_triangular_in_place(l, rhs, par);
    clear_upper_simd();
}

/// Solves `L L^T x = rhs` in place for one vector (plain substitution over contiguous
/// columns of `L`: for a single right-hand side this is several times faster than the
/// blocked general solver).
pub(crate) fn solve_llt_vec(l: &Mat<f64>, x: &mut [f64]) {
    let n = x.len();
    // forward: L y = b, column oriented
    for j in 0..n {
        let col = &l.col_as_slice(j)[j..];
        x[j] /= col[0];
        let xj = x[j];
        for (xi, lij) in x[j + 1..].iter_mut().zip(&col[1..]) {
            *xi -= lij * xj;
        }
    }
    // backward: L^T x = y, row i of L^T is column i of L
    for i in (0..n).rev() {
        let col = &l.col_as_slice(i)[i..];
        let dot: f64 = x[i + 1..].iter().zip(&col[1..]).map(|(a, b)| a * b).sum();
        x[i] = (x[i] - dot) / col[0];
    }
}

/// `A B` on the calling thread (faer's `*` operator uses the global thread pool, whose
/// wake-ups cost more than they save on the small products of a fit).
///
/// Products of at least [`PARALLEL_PRODUCT_FROM`] multiply-adds (the point-space Newton
/// step on hundreds of items) use all threads.
pub(crate) fn product(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut out = Mat::<f64>::zeros(a.nrows(), b.ncols());
    let work = a.nrows() * a.ncols() * b.ncols();
    let par = if work >= PARALLEL_PRODUCT_FROM {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    };
    faer::linalg::matmul::matmul(out.as_mut(), faer::Accum::Replace, a, b, 1.0, par);
    clear_upper_simd();
    out
}

/// `h += g^T g` (all of `h` is written; products of at least
/// [`PARALLEL_PRODUCT_FROM`] multiply-adds use all threads).
pub(crate) fn gram_add(h: MatMut<'_, f64>, g: MatRef<'_, f64>) {
    let work = g.nrows() * g.ncols() * g.ncols();
    let par = if work >= PARALLEL_PRODUCT_FROM {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    };
    faer::linalg::matmul::matmul(h, faer::Accum::Add, g.transpose(), g, 1.0, par);
    clear_upper_simd();
}

/// `h += alpha a b` for a product known to be symmetric (`g^T g`, `U D U^T`): only the
/// lower triangle is computed, about half the work of [`gram_add`]'s full product, and
/// then mirrored into the upper one (products of at least [`PARALLEL_PRODUCT_FROM`]
/// multiply-adds use all threads).
pub(crate) fn symmetric_product_add(
    mut h: MatMut<'_, f64>,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    alpha: f64,
) {
    lower_product_add(h.as_mut(), a, b, alpha);
    mirror_lower(h);
}

/// [`symmetric_product_add`] on the lower triangle only (the upper one is left as it
/// was).
pub(crate) fn lower_product_add(
    mut h: MatMut<'_, f64>,
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    alpha: f64,
) {
    use faer::linalg::matmul::triangular::{matmul, BlockStructure};
    let work = a.nrows() * a.ncols() * b.ncols();
    let par = if work >= PARALLEL_PRODUCT_FROM {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    };
    matmul(
        h.as_mut(),
        BlockStructure::TriangularLower,
        faer::Accum::Add,
        a,
        BlockStructure::Rectangular,
        b,
        BlockStructure::Rectangular,
        alpha,
        par,
    );
    clear_upper_simd();
}

/// `X^T X` for a lower-triangular `X` (its upper triangle is not read): a third of the
/// work of a full product.
pub(crate) fn lower_gram(x: &Mat<f64>) -> Mat<f64> {
    use faer::linalg::matmul::triangular::{matmul, BlockStructure};
    let n = x.nrows();
    let mut h = Mat::<f64>::zeros(n, n);
    matmul(
        h.as_mut(),
        BlockStructure::TriangularLower,
        faer::Accum::Replace,
        x.transpose(),
        BlockStructure::TriangularUpper,
        x.as_ref(),
        BlockStructure::TriangularLower,
        1.0,
        Par::Seq,
    );
    clear_upper_simd();
    mirror_lower(h.as_mut());
    h
}

/// Copies the strict lower triangle of a square matrix into its upper one.
fn mirror_lower(mut h: MatMut<'_, f64>) {
    for j in 1..h.ncols() {
        for i in 0..j {
            h[(i, j)] = h[(j, i)];
        }
    }
}

/// `y = C x` for a square matrix stored by faer.
pub(crate) fn matvec(c: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    for (j, &xj) in x.iter().enumerate() {
        if xj == 0.0 {
            continue;
        }
        for (yi, cij) in y.iter_mut().zip(c.col(j).iter()) {
            *yi += cij * xj;
        }
    }
}

/// `y = A^T x` for a matrix stored by faer: one dot product per column of `A`
/// (contiguous, unlike [`matvec`] on a transposed view).
pub(crate) fn matvec_transposed(a: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    for (j, yj) in y.iter_mut().enumerate() {
        *yj = a.col(j).iter().zip(x).map(|(c, v)| c * v).sum();
    }
}

/// `y = A x` by faer's matrix product (for tall `A` read once, e.g. the sparse model's
/// `Phi`; the column loop of [`matvec`] reads and writes `y` once per column).
pub(crate) fn gemv(a: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    let xm = MatRef::from_column_major_slice(x, x.len(), 1);
    let ym = MatMut::from_column_major_slice_mut(y, a.nrows(), 1);
    faer::linalg::matmul::matmul(ym, faer::Accum::Replace, a, xm, 1.0, Par::Seq);
    clear_upper_simd();
}

/// `y = C x` with compensated (twice-working-precision) accumulation: every product's
/// rounding error (from a fused multiply-add) and every sum's (Knuth's TwoSum) are carried
/// in a second accumulator, so `y` is accurate to about `eps |y| + eps^2 sum |C| |x|`
/// instead of `eps sum |C| |x|` (Ogita, Rump & Oishi 2005, "Dot2"). Used where `y` is far
/// smaller than the terms that sum to it: the gaps of a cycle of contradicting sharp
/// answers.
pub(crate) fn matvec_compensated(c: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    let n = y.len();
    let mut hi = vec![0.0; n];
    let mut lo = vec![0.0; n];
    for (j, &xj) in x.iter().enumerate() {
        if xj == 0.0 {
            continue;
        }
        let col = c.col(j);
        for i in 0..n {
            let cij = col[i];
            let p = cij * xj;
            let pe = cij.mul_add(xj, -p);
            let s = hi[i] + p;
            let bp = s - hi[i];
            let se = (hi[i] - (s - bp)) + (p - bp);
            hi[i] = s;
            lo[i] += se + pe;
        }
    }
    for i in 0..n {
        y[i] = hi[i] + lo[i];
    }
}

/// `y = C x` and `mag = |C| |x|` (entrywise absolute values) in one pass: `eps mag` bounds
/// the rounding error of each `y_i`.
pub(crate) fn matvec_with_magnitude(c: MatRef<'_, f64>, x: &[f64], y: &mut [f64], mag: &mut [f64]) {
    y.iter_mut().for_each(|v| *v = 0.0);
    mag.iter_mut().for_each(|v| *v = 0.0);
    for (j, &xj) in x.iter().enumerate() {
        if xj == 0.0 {
            continue;
        }
        let axj = xj.abs();
        for ((yi, mi), cij) in y.iter_mut().zip(mag.iter_mut()).zip(c.col(j).iter()) {
            *yi += cij * xj;
            *mi += cij.abs() * axj;
        }
    }
}

/// Clears the upper halves of the vector registers (`vzeroupper`) after faer's AVX
/// kernels, before scalar code that calls libm.
///
/// faer dispatches to AVX2/AVX-512 kernels at run time, while the rest of the crate (and
/// glibc's `exp`) is compiled for baseline x86-64 with legacy SSE instructions. On Intel
/// cores, SSE code that runs while the upper register halves are dirty pays a transition
/// penalty on every instruction: the kernel loop of the evidence gradient ran 10-15x
/// slower (200 ns instead of 15 ns per kernel evaluation, measured) right after a faer
/// matrix product. A no-op where AVX is not available.
#[inline]
pub(crate) fn clear_upper_simd() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above), which is all
            // `_mm256_zeroupper` needs; it only zeroes register halves no Rust value lives in
            unsafe { zero_upper() }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psd_factor_reproduces_a_rank_deficient_laplacian() {
        // the weighted Laplacian of two disconnected edges on 5 nodes: rank 2
        let mut w = Mat::<f64>::zeros(5, 5);
        for (a, b, c) in [(0usize, 1usize, 2.0), (3, 4, 0.5)] {
            w[(a, a)] += c;
            w[(b, b)] += c;
            w[(a, b)] -= c;
            w[(b, a)] -= c;
        }
        assert_eq!(psd_factor(Mat::zeros(3, 3)).unwrap().nrows(), 0);
        let r = psd_factor(w.clone()).unwrap();
        assert_eq!(r.nrows(), 2);
        for i in 0..5 {
            for j in 0..5 {
                let v: f64 = (0..r.nrows()).map(|k| r[(k, i)] * r[(k, j)]).sum();
                assert!(
                    (v - w[(i, j)]).abs() < 1e-14,
                    "({i}, {j}): {v} vs {}",
                    w[(i, j)]
                );
            }
        }
    }
}
