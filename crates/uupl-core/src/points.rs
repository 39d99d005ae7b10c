//! Point batches and the store of unique points.

use std::collections::HashMap;

use crate::error::{check_finite, Result, UuplError};

/// Checks a box: at least one dimension, each `(lo, hi)` finite with `lo < hi` and a
/// finite width `hi - lo` (so uniform sampling in it cannot overflow). Every box the crate
/// takes is checked by this one rule.
///
/// ```
/// use uupl_core::check_bounds;
/// assert!(check_bounds(&[(0.0, 1.0), (-5.0, 5.0)]).is_ok());
/// assert!(check_bounds(&[(1.0, 0.0)]).is_err());
/// assert!(check_bounds(&[(-1e308, 1e308)]).is_err()); // the width overflows
/// assert!(check_bounds(&[]).is_err());
/// ```
pub fn check_bounds(bounds: &[(f64, f64)]) -> Result<()> {
    if bounds.is_empty() {
        return Err(UuplError::Empty { what: "bounds" });
    }
    for (dim, &(lo, hi)) in bounds.iter().enumerate() {
        if !(lo.is_finite() && hi.is_finite() && lo < hi && (hi - lo).is_finite()) {
            return Err(UuplError::InvalidBounds { dim, lo, hi });
        }
    }
    Ok(())
}

/// How many ulps beyond a bound a coordinate of an answer may lie and still be inside: the
/// rounding of a point computed inside the box (`lo + (hi - lo) * t`, a rescaling of
/// the user's units) is a few ulps of the box's coordinates.
pub const BOUNDS_TOLERANCE_ULPS: f64 = 4.0;

/// Whether `x` lies outside `[lo, hi]` by more than the tolerance:
/// [`BOUNDS_TOLERANCE_ULPS`] times `f64::EPSILON` times the largest of the width
/// `hi - lo`, `|lo|` and `|hi|` (relative to the width alone, a box far from 0, such as
/// `[1e6, 1e6 + 1e-9]`, would refuse the rounding of its own points).
pub(crate) fn outside_bounds(x: f64, (lo, hi): (f64, f64)) -> bool {
    let scale = (hi - lo).max(lo.abs()).max(hi.abs());
    let tolerance = BOUNDS_TOLERANCE_ULPS * f64::EPSILON * scale;
    !(x >= lo - tolerance && x <= hi + tolerance)
}

/// A borrowed batch of `n` points of dimension `dim`, stored row by row.
///
/// ```
/// use uupl_core::Points;
/// let p = Points::new(&[0.0, 1.0, 2.0, 3.0], 2)?;
/// assert_eq!(p.len(), 2);
/// assert_eq!(p.row(1), &[2.0, 3.0]);
/// assert!(Points::new(&[0.0, f64::NAN], 2).is_err());
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy)]
pub struct Points<'a> {
    data: &'a [f64],
    dim: usize,
}

impl<'a> Points<'a> {
    /// Wraps `data` (length `n * dim`); checks `dim > 0`, the length, and finiteness.
    pub fn new(data: &'a [f64], dim: usize) -> Result<Self> {
        Self::named("points", data, dim)
    }

    /// Like [`Points::new`], naming the argument in errors.
    pub fn named(what: &'static str, data: &'a [f64], dim: usize) -> Result<Self> {
        if dim == 0 {
            return Err(UuplError::DimensionMismatch {
                what,
                expected: 1,
                got: 0,
            });
        }
        if data.len() % dim != 0 {
            return Err(UuplError::InvalidParameter {
                name: what,
                reason: format!(
                    "{} values do not split into points of dimension {dim}",
                    data.len()
                ),
            });
        }
        check_finite(what, data)?;
        Ok(Self { data, dim })
    }

    /// Wraps data the crate has already checked (stored unique points).
    pub(crate) fn trusted(data: &'a [f64], dim: usize) -> Self {
        Self { data, dim }
    }

    /// One point (its dimension is its length).
    pub fn single(what: &'static str, point: &'a [f64]) -> Result<Self> {
        Self::named(what, point, point.len().max(1)).and_then(|p| {
            if point.is_empty() {
                Err(UuplError::Empty { what })
            } else {
                Ok(p)
            }
        })
    }

    /// Number of points.
    #[must_use]
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    /// Whether there are no points.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Dimension.
    #[must_use]
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Point `i`.
    #[must_use]
    pub fn row(&self, i: usize) -> &'a [f64] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// All values, row by row.
    #[must_use]
    pub fn as_slice(&self) -> &'a [f64] {
        self.data
    }
}

/// Unique points with exact-match deduplication.
///
/// Two points are the same point when every coordinate is equal as an `f64` (`-0.0`
/// equals `0.0`). Nearly equal points are distinct; the posterior handles them without
/// jitter because it never factors the kernel matrix of the points.
#[derive(Debug, Clone, Default)]
pub(crate) struct PointStore {
    pub dim: usize,
    pub coords: Vec<f64>,
    lookup: HashMap<Vec<u64>, usize>,
}

fn key(p: &[f64]) -> Vec<u64> {
    // + 0.0 maps -0.0 to 0.0; coordinates are finite, so no NaN payloads reach here
    p.iter().map(|&x| (x + 0.0).to_bits()).collect()
}

impl PointStore {
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            coords: Vec::new(),
            lookup: HashMap::new(),
        }
    }

    pub fn len(&self) -> usize {
        self.coords.len().checked_div(self.dim).unwrap_or(0)
    }

    #[inline]
    pub fn get(&self, i: usize) -> &[f64] {
        &self.coords[i * self.dim..(i + 1) * self.dim]
    }

    pub fn find(&self, p: &[f64]) -> Option<usize> {
        self.lookup.get(&key(p)).copied()
    }

    /// Index of `p`, inserting it if new.
    pub fn intern(&mut self, p: &[f64]) -> usize {
        let k = key(p);
        if let Some(&i) = self.lookup.get(&k) {
            return i;
        }
        let i = self.len();
        self.coords.extend(p.iter().map(|&x| x + 0.0));
        self.lookup.insert(k, i);
        i
    }
}

/// Whether two points are the same point under the store's rule.
pub(crate) fn same_point(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| x == y)
}
