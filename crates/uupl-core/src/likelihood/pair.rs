//! The answers about one pair of points, counted by level and outcome: one function of the
//! pair's gap however many answers it holds (what Newton, the evidence and EP iterate on).

use super::base::{Likelihood, Outcome};
use crate::levels::Level;

/// Answers about one unordered pair of unique points, counted by level and outcome.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PairAnswers {
    /// The smaller point index.
    pub lo: usize,
    /// The larger point index.
    pub hi: usize,
    /// `counts[l][0]`: answers at level `l + 1` won by `lo`; `[1]`: won by `hi`;
    /// `[2]`: no preference.
    pub counts: [[u64; 3]; 4],
    /// The prior mean's gap `m(x_lo) - m(x_hi)` (0 without a prior mean): with
    /// `f = m + u`, `u ~ GP(0, k)`, the likelihood of the pair reads the gap of `f`,
    /// `y + offset` for the gap `y` of `u` that Newton iterates on.
    pub offset: f64,
    /// This pair's own level scales, read instead of the model's (`None`: the model's).
    /// Set only where one model pools answers of people with different levels (a
    /// population's pooled model, each pair within one person).
    pub scales: Option<[f64; 4]>,
}

/// `ln p`, `g = d ln p / dy`, `w = -d^2 ln p / dy^2` of a pair at gap `y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PairTerms {
    pub log_p: f64,
    pub g: f64,
    pub w: f64,
}

/// The outcome of the count column `k` of [`PairAnswers::counts`].
const COLUMNS: [Outcome; 3] = [Outcome::First, Outcome::Second, Outcome::Tie];

impl PairAnswers {
    /// No answers yet about `(a, b)` (either order).
    pub fn new(a: usize, b: usize) -> Self {
        Self {
            lo: a.min(b),
            hi: a.max(b),
            counts: [[0; 3]; 4],
            offset: 0.0,
            scales: None,
        }
    }

    /// Counts one answer at level index `level`: `winner` (one of the pair's points) was
    /// preferred, or (`tie`) neither was.
    pub fn record(&mut self, winner: usize, level: Level, tie: bool) {
        let column = if tie {
            2
        } else {
            usize::from(winner != self.lo)
        };
        self.counts[level.index()][column] += 1;
    }

    /// `(count, level, outcome seen from lo)` of every non-empty cell.
    pub fn cells(&self) -> impl Iterator<Item = (u64, Level, Outcome)> + '_ {
        self.counts.iter().zip(Level::ALL).flat_map(|(row, l)| {
            row.iter()
                .zip(COLUMNS)
                .filter(|(n, _)| **n > 0)
                .map(move |(&n, o)| (n, l, o))
        })
    }

    /// The terms at gap `y` (of `u`, the prior mean's [`offset`](Self::offset) added)
    /// with scales `u` (or the pair's own [`scales`](Self::scales)).
    pub fn terms<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> PairTerms {
        let u = self.scales.as_ref().unwrap_or(u);
        let y = y + self.offset;
        let mut t = PairTerms {
            log_p: 0.0,
            g: 0.0,
            w: 0.0,
        };
        for (n, l, o) in self.cells() {
            let Some(a) = lik.level_terms(o, l, y / u[l.index()]) else {
                continue;
            };
            let n = n as f64;
            t.log_p += n * a.log_p;
            t.g += n * a.g / u[l.index()];
            t.w += n * a.w / (u[l.index()] * u[l.index()]);
        }
        t
    }

    /// `ln p` alone at gap `y`.
    pub fn log_p<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> f64 {
        let u = self.scales.as_ref().unwrap_or(u);
        let y = y + self.offset;
        self.cells()
            .filter_map(|(n, l, o)| {
                lik.level_log_prob(o, l, y / u[l.index()])
                    .map(|v| n as f64 * v)
            })
            .sum()
    }

    /// `dw / dy`, the third derivative of `-ln p` (for the evidence gradient).
    pub fn curvature_slope<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> f64 {
        let u = self.scales.as_ref().unwrap_or(u);
        let y = y + self.offset;
        self.cells()
            .filter_map(|(n, l, o)| {
                lik.level_terms(o, l, y / u[l.index()]).map(|a| {
                    let u = u[l.index()];
                    n as f64 * a.w_slope / (u * u * u)
                })
            })
            .sum()
    }
}
