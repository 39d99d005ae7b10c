//! The confidence-scaled probit likelihood (paper Eq. 1, 5), aggregated per pair of points.
//!
//! An answer "`a` beats `b` at level `l`" has likelihood `Phi((f_a - f_b) / u_l)`. It
//! depends on the latent values only through the gap of its pair, so all answers about one
//! unordered pair `(lo, hi)` of unique points combine into one function of the gap
//! `y = f_lo - f_hi`:
//!
//! `l(y) = sum_l n_l^+ ln Phi(y / u_l) + n_l^- ln Phi(-y / u_l)`,
//!
//! with `n_l^+` answers won by `lo` and `n_l^-` won by `hi` at level `l`. Its derivative
//! `g = l'(y)` and curvature `w = -l''(y) >= 0` are sums of positive terms per outcome, so
//! contradicting answers about the same pair add curvature instead of cancelling in a
//! matrix (the solver works in this pair space, see [`crate::laplace`]). The cost of one
//! evaluation is at most eight terms per pair, however many answers it holds.

use crate::normal;

/// Answers about one unordered pair of unique points, counted by level and outcome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct PairAnswers {
    /// The smaller point index.
    pub lo: usize,
    /// The larger point index.
    pub hi: usize,
    /// `counts[l][0]`: answers at level `l + 1` won by `lo`; `counts[l][1]`: won by `hi`.
    pub counts: [[u64; 2]; 4],
}

/// `ln p`, `g = d ln p / dy` and `w = -d^2 ln p / dy^2` of a pair at gap `y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PairTerms {
    pub log_p: f64,
    pub g: f64,
    pub w: f64,
}

impl PairAnswers {
    /// No answers yet about `(a, b)` (either order).
    pub fn new(a: usize, b: usize) -> Self {
        Self {
            lo: a.min(b),
            hi: a.max(b),
            counts: [[0; 2]; 4],
        }
    }

    /// Counts one answer: `winner` (one of the pair's points) won at level index `level`.
    pub fn record(&mut self, winner: usize, level: usize) {
        let side = usize::from(winner != self.lo);
        self.counts[level][side] += 1;
    }

    /// The terms at gap `y` with scales `u`.
    pub fn terms(&self, y: f64, u: &[f64; 4]) -> PairTerms {
        let mut t = PairTerms {
            log_p: 0.0,
            g: 0.0,
            w: 0.0,
        };
        for (l, &[won, lost]) in self.counts.iter().enumerate() {
            for (n, sign) in [(won, 1.0), (lost, -1.0)] {
                if n == 0 {
                    continue;
                }
                let n = n as f64;
                let z = sign * y / u[l];
                let (log_cdf, r, d) = normal::log_cdf_and_derivatives(z);
                t.log_p += n * log_cdf;
                t.g += sign * n * r / u[l];
                t.w += n * d / (u[l] * u[l]);
            }
        }
        t
    }

    /// `ln p` alone at gap `y` (the line search needs no derivatives).
    pub fn log_p(&self, y: f64, u: &[f64; 4]) -> f64 {
        let mut v = 0.0;
        for (l, &[won, lost]) in self.counts.iter().enumerate() {
            for (n, sign) in [(won, 1.0), (lost, -1.0)] {
                if n != 0 {
                    v += n as f64 * normal::log_cdf(sign * y / u[l]);
                }
            }
        }
        v
    }

    /// `dw / dy`, the third derivative of `-ln p` (for the evidence gradient).
    pub fn curvature_slope(&self, y: f64, u: &[f64; 4]) -> f64 {
        let mut s = 0.0;
        for (l, &[won, lost]) in self.counts.iter().enumerate() {
            for (n, sign) in [(won, 1.0), (lost, -1.0)] {
                if n == 0 {
                    continue;
                }
                let z = sign * y / u[l];
                let (r, d) = normal::inv_mills_and_curvature(z);
                // d(z) = r (z + r), r' = -d  =>  d' = -d (z + r) + r (1 - d)
                let dprime = -d * (z + r) + r * (1.0 - d);
                s += sign * n as f64 * dprime / (u[l] * u[l] * u[l]);
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms_are_the_sum_of_single_answers_and_match_finite_differences() {
        let u = [0.3, 0.05, 1.7, 1e-3];
        let mut p = PairAnswers::new(4, 2);
        assert_eq!((p.lo, p.hi), (2, 4));
        let answers = [(4, 0), (2, 0), (2, 1), (2, 1), (4, 2), (4, 3), (2, 3)];
        for &(w, l) in &answers {
            p.record(w, l);
        }
        assert_eq!(p.counts.iter().flatten().sum::<u64>(), answers.len() as u64);
        for y in [-0.8, -1e-3, 0.0, 2e-4, 0.4, 3.0] {
            let t = p.terms(y, &u);
            // the textbook sum over single answers, gap seen from the winner
            let (mut lp, mut g, mut w) = (0.0, 0.0, 0.0);
            for &(win, l) in &answers {
                let s = if win == 2 { 1.0 } else { -1.0 };
                let z = s * y / u[l];
                let (r, d) = normal::inv_mills_and_curvature(z);
                lp += normal::log_cdf(z);
                g += s * r / u[l];
                w += d / (u[l] * u[l]);
            }
            assert!((t.log_p - lp).abs() <= 1e-12 * (1.0 + lp.abs()));
            assert_eq!(p.log_p(y, &u), t.log_p);
            assert!((t.g - g).abs() <= 1e-12 * (1.0 + g.abs()));
            assert!((t.w - w).abs() <= 1e-12 * (1.0 + w.abs()));
            let h = 1e-7;
            let (tp, tm) = (p.terms(y + h, &u), p.terms(y - h, &u));
            let fd_g = (tp.log_p - tm.log_p) / (2.0 * h);
            let fd_w = -(tp.g - tm.g) / (2.0 * h);
            let fd_s = (tp.w - tm.w) / (2.0 * h);
            assert!(
                (fd_g - t.g).abs() <= 1e-5 * (1.0 + t.g.abs()),
                "{y}: {fd_g} {}",
                t.g
            );
            assert!(
                (fd_w - t.w).abs() <= 1e-5 * (1.0 + t.w.abs()),
                "{y}: {fd_w} {}",
                t.w
            );
            let s = p.curvature_slope(y, &u);
            // the difference of w (up to 1e6 here) over 2h loses about eps |w| / h
            let noise = 10.0 * f64::EPSILON * t.w / h;
            assert!(
                (fd_s - s).abs() <= 1e-4 * (1.0 + s.abs()) + noise,
                "{y}: {fd_s} {s}"
            );
        }
    }
}
