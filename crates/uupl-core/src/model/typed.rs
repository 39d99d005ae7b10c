//! A typed space ([`Space`]): the check that every point of a call is one of the space's
//! points, and the query search over its lattice and choices.
//!
//! The search is the box search's, with the space's own points: the screened pairs are
//! uniform random points of the space (every pair, when a lattice without continuous
//! features has at most [`QueryOptions::screening_pairs`] of them), the reference points
//! of [`QueryGoal::Learn`] are a Halton set mapped onto the space ([`Space::from_unit`])
//! or every point of a small lattice, and the refinement of the other goals is a compass
//! search whose moves are points of the space ([`Space::moves`]): continuous steps
//! clamped to the bounds, lattice steps of at least one for integer and ordinal
//! features, the other value of a binary one and every other choice of a categorical
//! one. No coordinate is ever rounded.

use super::query::{argmax, spread_points, Acquisition, SEARCH_TOLERANCE};
use super::*;
use crate::acquisition::QueryGoal;
use rand::seq::SliceRandom;

impl<K: Kernel> PreferenceModel<K> {
    /// Refuses, naming the feature, a row of `x` that is not a point of the model's space
    /// (nothing to check without a space). `what` names the rows (`what[i]` when there are
    /// several).
    pub(crate) fn check_in_space(&self, what: &str, x: &Points<'_>) -> Result<()> {
        let Some(space) = &self.space else {
            return Ok(());
        };
        for i in 0..x.len() {
            let name = if x.len() == 1 {
                what.to_string()
            } else {
                format!("{what}[{i}]")
            };
            space.check(&name, x.row(i))?;
        }
        Ok(())
    }

    /// [`next_query_for`](Self::next_query_for) in the model's space (see the
    /// [module](self)).
    pub(super) fn next_query_typed(
        &self,
        space: &Space,
        seed: u64,
        goal: QueryGoal,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let d = space.dim();
        self.ensure_fitted()?;
        let q = &self.query;
        crate::limits::check_cells("screening pairs x 2 dimensions", q.screening_pairs, 2 * d)?;
        let rows = self.pairs.len().max(self.store.len()).max(2 * BLOCK);
        crate::limits::check_cells(
            "reference points x compared pairs",
            q.reference_points,
            rows,
        )?;
        if self.len() < q.initial_random {
            // as in the box: the number of answers enters the draw
            let mut rng = ChaCha8Rng::seed_from_u64(
                seed ^ (self.len() as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            return Ok(distinct_pair(space, &mut rng));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let reference = if goal.rule().needs_reference() {
            spread_over(space, q.reference_points, &mut rng)
        } else {
            Vec::new()
        };
        let all: Vec<&[f64]> = reference.iter().map(Vec::as_slice).collect();
        let committee = self.committee(goal);
        let screen = Acquisition::new(
            &committee,
            goal,
            Some(all[..all.len().div_ceil(4)].to_vec()),
        );
        let sc = Acquisition::new(&committee, goal, Some(all));
        // a lattice small enough is screened whole, and then needs no refinement
        let every = space
            .points(q.screening_pairs.max(2))
            .filter(|p| p.len() * (p.len() - 1) / 2 <= q.screening_pairs);
        let (cand, refines) = match every {
            Some(points) => {
                let mut pairs = Vec::with_capacity(points.len() * (points.len() - 1) / 2);
                for (i, a) in points.iter().enumerate() {
                    for b in &points[i + 1..] {
                        pairs.push([a.as_slice(), b.as_slice()].concat());
                    }
                }
                (pairs, false)
            }
            None => {
                let pairs = (0..q.screening_pairs)
                    .map(|_| {
                        let (a, b) = distinct_pair(space, &mut rng);
                        [a, b].concat()
                    })
                    .collect();
                (pairs, goal.rule().refines())
            }
        };
        Ok(self.best_pair(&cand, d, &screen, &sc, refines, |x, fx| {
            self.lattice_search(x, fx, space, &sc)
        }))
    }

    /// Compass search over pairs of points of `space` (`2d` coordinates), each move a
    /// point of the space ([`Space::moves`]) and never the pair of one point with itself;
    /// the step halves when no move improves, down to the box search's tolerance or until
    /// a space without continuous features has no new move to try.
    fn lattice_search(
        &self,
        mut x: Vec<f64>,
        mut fx: f64,
        space: &Space,
        sc: &Acquisition<'_, '_, K>,
    ) -> (Vec<f64>, f64) {
        let d = space.dim();
        let mut step = 0.125;
        for _ in 0..self.query.refine_sweeps {
            let mut moves = Vec::new();
            for k in 0..2 * d {
                for v in space.moves(k % d, x[k], step) {
                    let mut y = x.clone();
                    y[k] = v;
                    if y[..d] != y[d..] {
                        moves.push(y);
                    }
                }
            }
            let ig = sc.score_of(&moves, d);
            let i = argmax(&ig);
            if !moves.is_empty() && ig[i] > fx {
                x = moves.swap_remove(i);
                fx = ig[i];
            } else {
                if space.moves_settled(step) {
                    break;
                }
                step *= 0.5;
                if step < SEARCH_TOLERANCE {
                    break;
                }
            }
        }
        (x, fx)
    }
}

/// Two different uniform random points of `space` (a draw equal to the first is drawn
/// again; every feature has at least two values, so 64 draws all equal to it happen with
/// probability below `2^-64`, and then the second point takes another value of the first
/// feature).
pub(super) fn distinct_pair(space: &Space, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    let a = space.sample(rng);
    for _ in 0..64 {
        let b = space.sample(rng);
        if b != a {
            return (a, b);
        }
    }
    let mut b = a.clone();
    b[0] = space.moves(0, a[0], 0.5)[0];
    (a, b)
}

/// `n` points spread evenly over `space`: every point of a lattice of at most `n` points
/// (in a seeded random order, so that any prefix is spread too), otherwise a Halton set
/// with a random shift ([`spread_points`] on the unit cube) mapped by [`Space::from_unit`].
pub(super) fn spread_over(space: &Space, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    if let Some(mut points) = space.points(n) {
        points.shuffle(rng);
        return points;
    }
    let unit = vec![(0.0, 1.0); space.dim()];
    spread_points(&unit, n, rng)
        .iter()
        .map(|t| space.from_unit(t))
        .collect()
}
