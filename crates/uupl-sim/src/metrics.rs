//! Accuracy metrics.

use uupl_core::{Result, UuplError};

/// Pearson's correlation coefficient of `a` and `b` (the paper's accuracy, Sec. IV-A).
/// Errors on length mismatch or fewer than two values; a constant input (e.g. the mean of
/// a model with no answers yet) has correlation 0.
pub fn pearson(a: &[f64], b: &[f64]) -> Result<f64> {
    if a.len() != b.len() {
        return Err(UuplError::DimensionMismatch {
            what: "b",
            expected: a.len(),
            got: b.len(),
        });
    }
    if a.len() < 2 {
        return Err(UuplError::Empty {
            what: "values (need at least two)",
        });
    }
    for (what, v) in [("a", a), ("b", b)] {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(UuplError::NonFinite {
                what,
                index,
                value: v[index],
            });
        }
    }
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa == 0.0 || sbb == 0.0 {
        return Ok(0.0);
    }
    Ok(sab / (saa * sbb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pearson_basics() {
        let a = [1.0, 2.0, 3.0, 4.0];
        assert!((pearson(&a, &[2.0, 4.0, 6.0, 8.0]).unwrap() - 1.0).abs() < 1e-15);
        assert!((pearson(&a, &[-1.0, -2.0, -3.0, -4.0]).unwrap() + 1.0).abs() < 1e-15);
        assert!((pearson(&a, &[1.0, 3.0, 2.0, 4.0]).unwrap() - 0.8).abs() < 1e-12);
        assert_eq!(pearson(&a, &[1.0; 4]).unwrap(), 0.0);
        assert!(pearson(&a, &[1.0]).is_err());
    }
}
