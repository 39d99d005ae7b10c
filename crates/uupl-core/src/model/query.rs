//! Choosing the next question: the acquisition over candidate pairs and the box search.

use super::*;
use crate::acquisition::QueryGoal;

impl<K: Kernel> PreferenceModel<K> {
    /// The score of each pair under `goal` at answer scale `u`, from the unified moments.
    fn score_block(&self, pairs: &[(&[f64], &[f64])], u: f64, goal: QueryGoal) -> Vec<f64> {
        let xs: Vec<&[f64]> = pairs.iter().flat_map(|(a, b)| [*a, *b]).collect();
        let (means, v) = self.project(&xs);
        pairs
            .iter()
            .enumerate()
            .map(|(i, (a, b))| {
                let (ca, cb) = (v.col(2 * i), v.col(2 * i + 1));
                let (mut raa, mut rbb, mut rab) = (0.0, 0.0, 0.0);
                for c in 0..v.nrows() {
                    raa += ca[c] * ca[c];
                    rbb += cb[c] * cb[c];
                    rab += ca[c] * cb[c];
                }
                let (ga, gb) = (self.g_at(a), self.g_at(b));
                let var_a = (self.kernel.eval(a, a) - raa).max(0.0) / (ga * ga);
                let var_b = (self.kernel.eval(b, b) - rbb).max(0.0) / (gb * gb);
                let cov = (self.kernel.eval(a, b) - rab) / (ga * gb);
                goal.score(means[2 * i], means[2 * i + 1], var_a + var_b - 2.0 * cov, u)
            })
            .collect()
    }

    /// Information gain (bits, Eq. 15-18, unified moments) of each pair `(a_i, b_i)`.
    pub fn information_gain(&self, a: Points<'_>, b: Points<'_>) -> Result<Vec<f64>> {
        self.scores(a, b, QueryGoal::Learn)
    }

    /// The expected utility of the option the person picks
    /// ([`expected_best_utility`](crate::acquisition::expected_best_utility), unified
    /// moments, the answer scale of [`acquisition_u`](Self::acquisition_u)) of each pair
    /// `(a_i, b_i)`: what [`QueryGoal::Best`] maximises.
    pub fn expected_best_utility(&self, a: Points<'_>, b: Points<'_>) -> Result<Vec<f64>> {
        self.scores(a, b, QueryGoal::Best)
    }

    /// The score under `goal` of each pair `(a_i, b_i)`.
    pub fn scores(&self, a: Points<'_>, b: Points<'_>, goal: QueryGoal) -> Result<Vec<f64>> {
        if a.len() != b.len() {
            return Err(UuplError::LengthMismatch {
                what: "XB",
                got: b.len(),
                other: "XA",
                expected: a.len(),
            });
        }
        if a.dim() != b.dim() {
            return Err(UuplError::DimensionMismatch {
                what: "xb",
                expected: a.dim(),
                got: b.dim(),
            });
        }
        self.check_query_points("xa", &a)?;
        let u = self.acquisition_u();
        let pairs: Vec<(&[f64], &[f64])> = (0..a.len()).map(|i| (a.row(i), b.row(i))).collect();
        Ok(map_blocks(&pairs, |blk| self.score_block(blk, u, goal)))
    }

    /// Index of the candidate pair with the best score under the model's
    /// [`QueryOptions::goal`] (first on ties; not an answered pair unless all are).
    pub fn next_query_among(&self, a: Points<'_>, b: Points<'_>) -> Result<usize> {
        self.next_query_among_for(self.query.goal, a, b)
    }

    /// [`next_query_among`](Self::next_query_among) for `goal`.
    pub fn next_query_among_for(
        &self,
        goal: QueryGoal,
        a: Points<'_>,
        b: Points<'_>,
    ) -> Result<usize> {
        if a.is_empty() {
            return Err(UuplError::Empty { what: "candidates" });
        }
        let ig = self.scores(a, b, goal)?;
        let mut order: Vec<usize> = (0..ig.len()).collect();
        order.sort_by(|&i, &j| ig[j].total_cmp(&ig[i]).then(i.cmp(&j)));
        Ok(order
            .iter()
            .copied()
            .find(|&i| !self.is_answered_pair(a.row(i), b.row(i)))
            .unwrap_or(order[0]))
    }

    /// Whether `(a, b)` (in either order) is an answered pair, when repeats are not allowed
    /// ([`QueryOptions::allow_repeats`]): both points within `1e-9` lengthscales of the
    /// pair's points.
    fn is_answered_pair(&self, a: &[f64], b: &[f64]) -> bool {
        if self.query.allow_repeats {
            return false;
        }
        let near =
            |x: &[f64], i: usize| self.kernel.normalised_sq_dist(x, self.store.get(i)) <= 1e-18;
        self.pairs
            .iter()
            .any(|p| (near(a, p.lo) && near(b, p.hi)) || (near(a, p.hi) && near(b, p.lo)))
    }

    /// The pair in the box `bounds` (one `(lo, hi)` per dimension) with the best score
    /// under the model's [`QueryOptions::goal`] (by default the information gain):
    /// `screening_pairs` random pairs, then a pattern search from the best `refine_starts`
    /// of them. Deterministic for a given `seed`; not an answered pair unless every
    /// candidate is one.
    pub fn next_query(&self, bounds: &[(f64, f64)], seed: u64) -> Result<(Vec<f64>, Vec<f64>)> {
        self.next_query_in(bounds, seed, self.query.goal)
    }

    /// [`next_query`](Self::next_query) for `goal`, in `bounds` or, when `None`, the
    /// model's own bounds.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel, QueryGoal};
    /// let mut m = PreferenceModel::fitted(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
    /// m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    /// let (a, b) = m.next_query_for(QueryGoal::Best, None, 0).unwrap();
    /// assert!(a.iter().chain(&b).all(|v| v.is_finite()));
    /// assert!((20.0..=80.0).contains(&a[1]) && (20.0..=80.0).contains(&b[1]));
    /// ```
    pub fn next_query_for(
        &self,
        goal: QueryGoal,
        bounds: Option<&[(f64, f64)]>,
        seed: u64,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        match bounds.or(self.bounds.as_deref()) {
            Some(b) => self.next_query_in(b, seed, goal),
            None => Err(UuplError::Empty {
                what: "bounds (give a box, or build the model with_bounds)",
            }),
        }
    }

    fn next_query_in(
        &self,
        bounds: &[(f64, f64)],
        seed: u64,
        goal: QueryGoal,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        check_bounds(bounds)?;
        let d = bounds.len();
        if let Some(expected) = self.dim().or(self.kernel.dim()) {
            if expected != d {
                return Err(UuplError::DimensionMismatch {
                    what: "bounds",
                    expected,
                    got: d,
                });
            }
        }
        self.ensure_fitted()?;
        let u = self.acquisition_u();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let total = self.query.screening_pairs;
        let cand: Vec<Vec<f64>> = (0..total)
            .map(|_| {
                (0..2 * d)
                    .map(|k| {
                        let (lo, hi) = bounds[k % d];
                        rng.random_range(lo..hi)
                    })
                    .collect()
            })
            .collect();
        let ig = self.score_of(&cand, d, u, goal);
        let mut order: Vec<usize> = (0..total).collect();
        order.sort_by(|&i, &j| ig[j].total_cmp(&ig[i]).then(i.cmp(&j)));
        // the refined pairs, best first, then the screened ones: the first that is not an
        // answered pair (or the best of all if every one is)
        let mut found: Vec<(Vec<f64>, f64)> = order
            .iter()
            .take(self.query.refine_starts.max(1))
            .map(|&start| self.pattern_search(cand[start].clone(), ig[start], bounds, u, goal))
            .collect();
        found.sort_by(|x, y| y.1.total_cmp(&x.1));
        let fallback = found[0].0.clone();
        let best = found
            .into_iter()
            .map(|(x, _)| x)
            .chain(order.iter().map(|&i| cand[i].clone()))
            .find(|x| {
                let (a, b) = x.split_at(d);
                !self.is_answered_pair(a, b)
            })
            .unwrap_or(fallback);
        let (a, b) = best.split_at(d);
        Ok((a.to_vec(), b.to_vec()))
    }

    /// [`next_query`](Self::next_query) in `bounds`, or in the model's own bounds
    /// ([`with_bounds`](Self::with_bounds)) when `bounds` is `None`; an error naming the
    /// bounds when neither is there.
    pub fn next_query_with(
        &self,
        bounds: Option<&[(f64, f64)]>,
        seed: u64,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        self.next_query_for(self.query.goal, bounds, seed)
    }

    fn score_of(&self, cand: &[Vec<f64>], d: usize, u: f64, goal: QueryGoal) -> Vec<f64> {
        let pairs: Vec<(&[f64], &[f64])> = cand.iter().map(|c| c.split_at(d)).collect();
        map_blocks(&pairs, |blk| self.score_block(blk, u, goal))
    }

    /// Compass search in the `2d`-dimensional pair space, clamped to the box.
    fn pattern_search(
        &self,
        mut x: Vec<f64>,
        mut fx: f64,
        bounds: &[(f64, f64)],
        u: f64,
        goal: QueryGoal,
    ) -> (Vec<f64>, f64) {
        let d = bounds.len();
        let mut step = 0.125;
        for _ in 0..self.query.refine_sweeps {
            let mut moves = Vec::with_capacity(4 * d);
            for k in 0..2 * d {
                let (lo, hi) = bounds[k % d];
                for sign in [-1.0, 1.0] {
                    let mut y = x.clone();
                    y[k] = (y[k] + sign * step * (hi - lo)).clamp(lo, hi);
                    if y[k] != x[k] {
                        moves.push(y);
                    }
                }
            }
            let ig = self.score_of(&moves, d, u, goal);
            let i = argmax(&ig);
            if !moves.is_empty() && ig[i] > fx {
                x = moves.swap_remove(i);
                fx = ig[i];
            } else {
                step *= 0.5;
                if step < 1e-7 {
                    break;
                }
            }
        }
        (x, fx)
    }
}

fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}
