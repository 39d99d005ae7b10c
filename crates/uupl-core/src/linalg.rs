//! The only module that talks to faer: dense Cholesky and triangular solves.

use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, MatMut, MatRef, Par, Side};

use crate::error::{Result, UuplError};

/// Lower Cholesky factor `L` of a symmetric positive definite `b` (`b = L L^T`).
pub(crate) fn cholesky_lower(b: &Mat<f64>) -> Result<Mat<f64>> {
    b.llt(Side::Lower)
        .map(|llt| llt.L().to_owned())
        .map_err(|e| UuplError::Numerical {
            what: "Cholesky factorisation",
            reason: format!("{e:?}"),
        })
}

/// Solves `L X = rhs` in place.
pub(crate) fn solve_lower(l: MatRef<'_, f64>, rhs: MatMut<'_, f64>, par: Par) {
    solve_lower_triangular_in_place(l, rhs, par);
}

/// Solves `L L^T x = rhs` in place for one vector.
pub(crate) fn solve_llt_vec(l: MatRef<'_, f64>, rhs: &mut [f64]) {
    let n = rhs.len();
    let mut m = MatMut::from_column_major_slice_mut(rhs, n, 1);
    solve_lower_triangular_in_place(l, m.as_mut(), Par::Seq);
    solve_upper_triangular_in_place(l.transpose(), m.as_mut(), Par::Seq);
}

/// `y = C x` for a square matrix stored by faer.
pub(crate) fn matvec(c: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    let n = x.len();
    y.iter_mut().for_each(|v| *v = 0.0);
    for j in 0..n {
        let xj = x[j];
        if xj == 0.0 {
            continue;
        }
        let col = c.col(j);
        for (i, yi) in y.iter_mut().enumerate() {
            *yi += col[i] * xj;
        }
    }
}
