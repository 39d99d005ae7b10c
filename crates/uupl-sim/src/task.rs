//! Simulation tasks: a ground-truth reward over a box, and the grid accuracy is measured on.

use std::f64::consts::PI;

/// A simulated task: a ground-truth reward on a box of features.
pub trait Task: Send + Sync {
    /// Feature dimension.
    fn dim(&self) -> usize;
    /// `(lo, hi)` per dimension.
    fn bounds(&self) -> Vec<(f64, f64)>;
    /// The ground-truth reward `R(x)`.
    fn reward(&self, x: &[f64]) -> f64;
    /// The evaluation grid, row by row (`n * dim` values).
    fn grid(&self) -> Vec<f64>;
    /// `max R - min R` over the grid.
    fn reward_range(&self) -> f64 {
        let d = self.dim();
        let g = self.grid();
        let (lo, hi) = g
            .chunks(d)
            .map(|x| self.reward(x))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), r| {
                (a.min(r), b.max(r))
            });
        hi - lo
    }
}

/// Simulation 2, tabletop importance (the authors' public ground truth): on `[-5, 5]^2`,
///
/// `R(x) = sum_k w_k N(x; m_k, S_k)` with
/// `m = (-2, 3), (0, -3), (2, 2)`, `S = [[2, 1], [1, 2]], [[10, -3], [-3, 4]], [[2, 0], [0, 2]]`,
/// `w = 5/1.6, 22/1.6, 10/1.6`, normalised 2-D Gaussian densities; accuracy on the grid of
/// step 0.1 (101 x 101 points).
#[derive(Debug, Clone, Copy, Default)]
pub struct Tabletop;

const HILLS: [([f64; 2], [[f64; 2]; 2], f64); 3] = [
    ([-2.0, 3.0], [[2.0, 1.0], [1.0, 2.0]], 5.0 / 1.6),
    ([0.0, -3.0], [[10.0, -3.0], [-3.0, 4.0]], 22.0 / 1.6),
    ([2.0, 2.0], [[2.0, 0.0], [0.0, 2.0]], 10.0 / 1.6),
];

fn gaussian2(x: &[f64], m: [f64; 2], s: [[f64; 2]; 2]) -> f64 {
    let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
    let (dx, dy) = (x[0] - m[0], x[1] - m[1]);
    // inverse of a 2x2 matrix
    let q = (s[1][1] * dx * dx - 2.0 * s[0][1] * dx * dy + s[0][0] * dy * dy) / det;
    (-0.5 * q).exp() / (2.0 * PI * det.sqrt())
}

impl Task for Tabletop {
    fn dim(&self) -> usize {
        2
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        vec![(-5.0, 5.0), (-5.0, 5.0)]
    }

    fn reward(&self, x: &[f64]) -> f64 {
        HILLS.iter().map(|&(m, s, w)| w * gaussian2(x, m, s)).sum()
    }

    fn grid(&self) -> Vec<f64> {
        (0..101)
            .flat_map(|i| {
                (0..101).flat_map(move |j| [-5.0 + 0.1 * i as f64, -5.0 + 0.1 * j as f64])
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tabletop_density_is_normalised_and_peaks_near_the_hills() {
        // each hill integrates to its weight: check the total on a wide fine grid
        let h = 0.05;
        let mut total = 0.0;
        let mut x = -25.0;
        while x < 25.0 {
            let mut y = -25.0;
            while y < 25.0 {
                total += Tabletop.reward(&[x, y]) * h * h;
                y += h;
            }
            x += h;
        }
        assert!((total - 37.0 / 1.6).abs() < 1e-3, "total mass {total}");
        assert!(Tabletop.reward(&[2.0, 2.0]) > Tabletop.reward(&[-4.5, -4.5]));
        assert_eq!(Tabletop.grid().len(), 2 * 101 * 101);
        assert!(Tabletop.reward_range() > 0.4 && Tabletop.reward_range() < 0.7);
    }
}
