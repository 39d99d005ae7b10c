//! Simulation tasks: a ground-truth reward over a box, and the grid accuracy is measured on.

use std::f64::consts::PI;

/// A simulated task: a ground-truth reward on a box of features.
pub trait Task: Send + Sync {
    /// Short name (`"thermal"`, `"tabletop"`, `"driving"`).
    fn name(&self) -> &'static str;
    /// Number of queries of the paper's study.
    fn queries(&self) -> usize;
    /// Feature dimension.
    fn dim(&self) -> usize;
    /// `(lo, hi)` per dimension.
    fn bounds(&self) -> Vec<(f64, f64)>;
    /// The ground-truth reward `R(x)`.
    fn reward(&self, x: &[f64]) -> f64;
    /// The values of the evaluation grid along each axis.
    fn grid_axes(&self) -> Vec<Vec<f64>>;
    /// The evaluation grid, row by row (`n * dim` values): the product of the axes, the
    /// first axis outermost.
    fn grid(&self) -> Vec<f64> {
        self.grid_every(1)
    }
    /// The sub-grid of every `step`-th value along each axis (`step = 1`: the grid).
    fn grid_every(&self, step: usize) -> Vec<f64> {
        let axes: Vec<Vec<f64>> = self
            .grid_axes()
            .into_iter()
            .map(|a| a.into_iter().step_by(step.max(1)).collect())
            .collect();
        let mut out: Vec<Vec<f64>> = vec![Vec::new()];
        for axis in &axes {
            out = out
                .iter()
                .flat_map(|p| {
                    axis.iter().map(move |&v| {
                        let mut q = p.clone();
                        q.push(v);
                        q
                    })
                })
                .collect();
        }
        out.into_iter().flatten().collect()
    }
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
    fn name(&self) -> &'static str {
        "tabletop"
    }

    fn queries(&self) -> usize {
        50
    }

    fn dim(&self) -> usize {
        2
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        vec![(-5.0, 5.0), (-5.0, 5.0)]
    }

    fn reward(&self, x: &[f64]) -> f64 {
        HILLS.iter().map(|&(m, s, w)| w * gaussian2(x, m, s)).sum()
    }

    fn grid_axes(&self) -> Vec<Vec<f64>> {
        let axis: Vec<f64> = (0..101).map(|i| -5.0 + 0.1 * i as f64).collect();
        vec![axis.clone(), axis]
    }
}

/// Simulation 1, thermal comfort: room temperature in `[10, 26]` C with three preferred
/// temperatures of different strength (the paper describes it in words only; this is the
/// project's design):
///
/// `R(t) = 0.7 b(t; 16, 1.3) + 1.0 b(t; 20.5, 1.2) + 0.5 b(t; 24.5, 0.9)`,
/// `b(t; m, s) = exp(-(t - m)^2 / (2 s^2))`
///
/// — sleeping (16 C), working (20.5 C, the global optimum) and cooking (24.5 C).
/// Accuracy on the grid of step 0.01 C (1601 points).
#[derive(Debug, Clone, Copy, Default)]
pub struct Thermal;

/// Sleeping, working, cooking: (height, centre, width).
pub const THERMAL_OPTIMA: [(f64, f64, f64); 3] =
    [(0.7, 16.0, 1.3), (1.0, 20.5, 1.2), (0.5, 24.5, 0.9)];

fn bump(t: f64, m: f64, s: f64) -> f64 {
    (-(t - m) * (t - m) / (2.0 * s * s)).exp()
}

impl Task for Thermal {
    fn name(&self) -> &'static str {
        "thermal"
    }

    fn queries(&self) -> usize {
        50
    }

    fn dim(&self) -> usize {
        1
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        vec![(10.0, 26.0)]
    }

    fn reward(&self, x: &[f64]) -> f64 {
        THERMAL_OPTIMA
            .iter()
            .map(|&(h, m, s)| h * bump(x[0], m, s))
            .sum()
    }

    fn grid_axes(&self) -> Vec<Vec<f64>> {
        vec![(0..=1600).map(|i| 10.0 + 0.01 * i as f64).collect()]
    }
}

/// Simulation 3, driving choice: features in `[0, 5]^4` — distance to the front car `d`,
/// speed `v`, heading angle `h` and distance to the lane centre `c` (scaled units; the
/// paper describes the task in words only, this is the project's design). The reward is a
/// sum of four non-trivial 1-D terms:
///
/// * `g_d(d) = 1 - exp(-1.2 d) - 0.06 d` — keep a gap, but do not fall far behind;
/// * `g_v(v) = exp(-(v - 3)^2 / 1.28)` — a preferred speed;
/// * `g_h(h) = 1 / (1 + h^2) + 0.25 exp(-(h - 3)^2 / 0.5)` — straight, with a secondary
///   bump for a lane-change angle;
/// * `g_c(c) = exp(-(c - 0.8)^2 / 1.5) - 0.05 c` — stay near the centre, slightly off it;
///
/// `R = 1.0 g_d + 0.8 g_v + 0.6 g_h + 0.7 g_c`. Accuracy on the 21^4 grid of step 0.25
/// (194,481 points).
#[derive(Debug, Clone, Copy, Default)]
pub struct Driving;

impl Driving {
    /// The four 1-D terms `(g_d, g_v, g_h, g_c)` at `x`.
    #[must_use]
    pub fn terms(x: &[f64]) -> [f64; 4] {
        let (d, v, h, c) = (x[0], x[1], x[2], x[3]);
        [
            1.0 - (-1.2 * d).exp() - 0.06 * d,
            (-(v - 3.0) * (v - 3.0) / 1.28).exp(),
            1.0 / (1.0 + h * h) + 0.25 * (-(h - 3.0) * (h - 3.0) / 0.5).exp(),
            (-(c - 0.8) * (c - 0.8) / 1.5).exp() - 0.05 * c,
        ]
    }
}

impl Task for Driving {
    fn name(&self) -> &'static str {
        "driving"
    }

    fn queries(&self) -> usize {
        100
    }

    fn dim(&self) -> usize {
        4
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        vec![(0.0, 5.0); 4]
    }

    fn reward(&self, x: &[f64]) -> f64 {
        let t = Self::terms(x);
        1.0 * t[0] + 0.8 * t[1] + 0.6 * t[2] + 0.7 * t[3]
    }

    fn grid_axes(&self) -> Vec<Vec<f64>> {
        vec![(0..21).map(|i| 0.25 * i as f64).collect(); 4]
    }
}

/// The evaluation function of the calibration study (a temperature preference other than
/// [`Thermal`]'s, on the same range): `R(t) = 0.8 b(t; 13, 1.5) + 0.4 b(t; 18, 1.0) +
/// 1.0 b(t; 23, 1.6)`; 20 queries.
#[derive(Debug, Clone, Copy, Default)]
pub struct ThermalEval;

impl Task for ThermalEval {
    fn name(&self) -> &'static str {
        "thermal-eval"
    }

    fn queries(&self) -> usize {
        20
    }

    fn dim(&self) -> usize {
        1
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        vec![(10.0, 26.0)]
    }

    fn reward(&self, x: &[f64]) -> f64 {
        0.8 * bump(x[0], 13.0, 1.5) + 0.4 * bump(x[0], 18.0, 1.0) + 1.0 * bump(x[0], 23.0, 1.6)
    }

    fn grid_axes(&self) -> Vec<Vec<f64>> {
        Thermal.grid_axes()
    }
}

/// The task named `name` (`thermal`, `tabletop`, `driving`, `thermal-eval`).
pub fn by_name(name: &str) -> Option<Box<dyn Task>> {
    match name {
        "thermal" => Some(Box::new(Thermal)),
        "tabletop" => Some(Box::new(Tabletop)),
        "driving" => Some(Box::new(Driving)),
        "thermal-eval" => Some(Box::new(ThermalEval)),
        _ => None,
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

    /// Local maxima of a sampled 1-D function.
    fn local_maxima(v: &[f64]) -> Vec<usize> {
        (1..v.len() - 1)
            .filter(|&i| v[i] > v[i - 1] && v[i] > v[i + 1])
            .collect()
    }

    #[test]
    fn thermal_has_three_optima_of_different_heights() {
        let g = Thermal.grid();
        let r: Vec<f64> = g.iter().map(|&t| Thermal.reward(&[t])).collect();
        let peaks = local_maxima(&r);
        assert_eq!(
            peaks.len(),
            3,
            "peaks at {:?}",
            peaks.iter().map(|&i| g[i]).collect::<Vec<_>>()
        );
        let heights: Vec<f64> = peaks.iter().map(|&i| r[i]).collect();
        assert!(
            heights[1] > heights[0] && heights[0] > heights[2],
            "{heights:?}"
        );
        assert!((g[peaks[1]] - 20.5).abs() < 0.2);
    }

    #[test]
    fn driving_terms_are_non_trivial_and_grid_is_21_to_the_4() {
        let axis: Vec<f64> = (0..=500).map(|i| 0.01 * i as f64).collect();
        for k in 0..4 {
            let v: Vec<f64> = axis
                .iter()
                .map(|&a| {
                    let mut x = [0.0; 4];
                    x[k] = a;
                    Driving::terms(&x)[k]
                })
                .collect();
            let (lo, hi) = v
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            assert!(hi - lo > 0.3, "term {k} is nearly flat");
            // none of the terms is monotone over the whole range
            let rises = v.windows(2).any(|w| w[1] > w[0]);
            let falls = v.windows(2).any(|w| w[1] < w[0]);
            assert!(rises && falls, "term {k} is monotone");
        }
        assert_eq!(Driving.grid().len(), 4 * 194_481);
        assert_eq!(Driving.grid_every(2).len(), 4 * 11usize.pow(4));
        assert_eq!(&Tabletop.grid()[..4], &[-5.0, -5.0, -5.0, -4.9]);
        assert!(by_name("driving").is_some() && by_name("nope").is_none());
    }
}
