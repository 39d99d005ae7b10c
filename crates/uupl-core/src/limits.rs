//! The memory rule: every size the crate can compute before allocating is checked against
//! one documented cap, and a call above it is refused with [`UuplError::TooLarge`] naming
//! the size and the cap, before anything is allocated or changed.
//!
//! | what | counted as | cap |
//! |---|---|---|
//! | a dense solver matrix (pair, point or inducing space) | its dimension | [`MAX_DENSE_DIM`](crate::MAX_DENSE_DIM) (16,384) |
//! | any other matrix or batch the crate allocates: `predict_cov`'s covariance, a kernel (Gram) matrix, the sparse factor, the reference-point projections of a query, a candidate set | rows x columns of `f64` | [`MAX_CELLS`] (2^28, 2 GiB) |
//! | answers held by one model | answers | [`MAX_ANSWERS`](crate::MAX_ANSWERS) |
//! | probe points of [`AdaptiveStop::probe_box`](crate::AdaptiveStop::probe_box) | values | [`MAX_PROBE_VALUES`](crate::stopping::MAX_PROBE_VALUES) |
//!
//! `MAX_CELLS` is the square of `MAX_DENSE_DIM`: nothing the crate allocates is larger
//! than the largest matrix its solvers factor.

use crate::error::{Result, UuplError};

/// Most `f64` cells (rows x columns) of one matrix or batch the crate allocates: 2^28,
/// 2 GiB (the square of [`MAX_DENSE_DIM`](crate::MAX_DENSE_DIM)).
pub const MAX_CELLS: usize = 1 << 28;

/// Refuses a `rows x cols` allocation of `f64` above [`MAX_CELLS`] (overflow included)
/// before it is made; `what` names it in the error.
pub fn check_cells(what: &'static str, rows: usize, cols: usize) -> Result<()> {
    let size = rows.saturating_mul(cols);
    if size > MAX_CELLS {
        return Err(UuplError::TooLarge {
            what,
            size,
            limit: MAX_CELLS,
            reason: "the matrix would not fit in memory: ask for fewer points at a time",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cap_is_the_square_of_the_dense_cap_and_refuses_overflow() {
        assert_eq!(MAX_CELLS, crate::MAX_DENSE_DIM * crate::MAX_DENSE_DIM);
        assert!(check_cells("x", 1 << 14, 1 << 14).is_ok());
        assert!(matches!(
            check_cells("x", (1 << 14) + 1, 1 << 14),
            Err(UuplError::TooLarge { size, limit, .. }) if size == (1 << 28) + (1 << 14) && limit == MAX_CELLS
        ));
        assert!(matches!(
            check_cells("x", usize::MAX, 3),
            Err(UuplError::TooLarge {
                size: usize::MAX,
                ..
            })
        ));
    }
}
