//! The best point: the argmax of the posterior mean (or of a lower confidence bound) over
//! the box, the typed space or given candidates, its standard deviation, and the
//! probability that it is the best, by joint posterior samples.
//!
//! **The search** (box or space) scores [`BEST_SCREEN`] points spread evenly over it (a
//! Halton set shifted by the seed, mapped onto the space's points in a typed space) and
//! the stored points that lie in it, then refines the best [`BEST_STARTS`] by a compass
//! search on the score: steps of `1/8` of each range, halved down to `1e-4` when no move
//! improves, and in a typed space only moves to the space's points ([`Space::moves`]). A
//! lattice of at most [`BEST_ENUMERATE`] points is scored whole.
//!
//! **The probability that it is the best** is estimated from [`BEST_SAMPLES`] joint draws
//! of the unified posterior (the covariance of `predict_cov`, the one `predict` reports)
//! at the winner and the [`BEST_COMPETITORS`]` - 1` next best points the search scored
//! (distinct points, by score): the share of draws in which the winner is the largest.
//! It is a probability among those points, not over the whole continuum; the competitors
//! are the points most likely to beat it.

use super::query::{spread_points, SEARCH_TOLERANCE};
use super::typed::spread_over;
use super::*;

/// `z` of the lower confidence bound `mean - z sd` that [`BestGoal::Confident`] maximises:
/// a one-sided 95% bound under the Gaussian posterior.
pub const LOWER_BOUND_Z: f64 = 1.645;

/// Joint posterior draws behind [`Best::probability`] (its Monte Carlo standard error is
/// at most `0.5 / sqrt(1000) = 0.016`).
pub const BEST_SAMPLES: usize = 1000;

/// The most points [`Best::probability`] is taken among (the winner included).
pub const BEST_COMPETITORS: usize = 128;

/// Points screened in a box or a space before the refinement.
pub const BEST_SCREEN: usize = 1024;

/// A typed space without continuous features of at most this many points is scored
/// point by point.
pub const BEST_ENUMERATE: usize = 4096;

/// Screened points refined by the compass search.
pub const BEST_STARTS: usize = 6;

/// What [`PreferenceModel::best`] maximises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BestGoal {
    /// The posterior mean: the point the model expects to be best (the default).
    #[default]
    Mean,
    /// The lower confidence bound `mean - LOWER_BOUND_Z sd`: a point the model is sure is
    /// good, which prefers well-explored points to a promising guess.
    Confident,
}

impl BestGoal {
    /// The goals' names: `"mean"`, `"confident"`.
    pub const NAMES: [&'static str; 2] = ["mean", "confident"];

    /// The goal of a name in [`NAMES`](Self::NAMES).
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "mean" => Ok(BestGoal::Mean),
            "confident" => Ok(BestGoal::Confident),
            _ => Err(UuplError::InvalidParameter {
                name: "goal",
                reason: format!("must be \"mean\" or \"confident\", got {name:?}"),
            }),
        }
    }

    /// The goal's name.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            BestGoal::Mean => "mean",
            BestGoal::Confident => "confident",
        }
    }

    /// The score of a point of posterior mean `mean` and standard deviation `sd`.
    fn score(self, mean: f64, sd: f64) -> f64 {
        match self {
            BestGoal::Mean => mean,
            BestGoal::Confident => mean - LOWER_BOUND_Z * sd,
        }
    }
}

/// The best point [`PreferenceModel::best`] found.
///
/// **The search** (box or space) scores [`BEST_SCREEN`] points spread evenly over it (a
/// Halton set shifted by the seed, mapped onto the space's points in a typed space) and
/// the stored points that lie in it, then refines the best [`BEST_STARTS`] by a compass
/// search on the score, in a typed space only by moves to the space's points
/// ([`Space::moves`]); a lattice of at most [`BEST_ENUMERATE`] points is scored whole.
///
/// **The probability that it is the best** is the share of [`BEST_SAMPLES`] joint draws
/// of the unified posterior at the winner and the [`BEST_COMPETITORS`]` - 1` next best
/// points the search scored in which the winner is the largest: a probability among those
/// points, not over the whole continuum.
#[derive(Debug, Clone, PartialEq)]
pub struct Best {
    /// Its coordinates (in a typed space, [`Space::decode`] gives the user's values).
    pub point: Vec<f64>,
    /// Its row among the candidates of [`best_among`](PreferenceModel::best_among).
    pub index: Option<usize>,
    /// The posterior mean there.
    pub mean: f64,
    /// The unified posterior standard deviation there (`sqrt(Var / G^2)`, as `predict`).
    pub sd: f64,
    /// The share of [`BEST_SAMPLES`] joint posterior draws in which it is the largest
    /// among the [`competitors`](Self::competitors) (see [`Best`]).
    pub probability: f64,
    /// How many points the probability is taken among (the point itself included).
    pub competitors: usize,
}

/// Where the best point is searched.
#[derive(Clone, Copy)]
enum Domain<'a> {
    Box(&'a [(f64, f64)]),
    Space(&'a Space),
}

impl Domain<'_> {
    fn contains(&self, x: &[f64]) -> bool {
        match self {
            Domain::Box(b) => b.iter().zip(x).all(|(&(lo, hi), &v)| lo <= v && v <= hi),
            Domain::Space(s) => s.check("point", x).is_ok(),
        }
    }

    fn moves(&self, j: usize, x: f64, step: f64) -> Vec<f64> {
        match self {
            Domain::Box(b) => {
                let (lo, hi) = b[j];
                [x - step * (hi - lo), x + step * (hi - lo)]
                    .into_iter()
                    .map(|y| y.clamp(lo, hi))
                    .filter(|&y| y != x)
                    .collect()
            }
            Domain::Space(s) => s.moves(j, x, step),
        }
    }

    fn settled(&self, step: f64) -> bool {
        match self {
            Domain::Box(_) => false,
            Domain::Space(s) => s.moves_settled(step),
        }
    }
}

impl<K: Kernel> PreferenceModel<K> {
    /// The best point of the model's space, or of its bounds: the argmax of the posterior
    /// mean ([`BestGoal::Mean`]) or of the lower confidence bound
    /// ([`BestGoal::Confident`]), with its standard deviation and the probability that
    /// it is the best (see [`Best`]; deterministic for a given `seed`). In a
    /// typed space the point is one of the space's points. Before any answer the model
    /// predicts the prior, under which every point is as good. An error, and nothing
    /// changes, for a model with neither a space nor bounds ([`best_in`](Self::best_in),
    /// [`best_among`](Self::best_among)).
    ///
    /// ```
    /// use uupl_core::{BestGoal, Level, PreferenceModel};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0)])?;
    /// for (w, l) in [(0.5, 0.0), (0.5, 1.0), (0.6, 0.1), (0.4, 0.9)] {
    ///     m.add(&[w], &[l], Level::Confident)?;
    /// }
    /// let best = m.best(BestGoal::Mean, 0)?;
    /// assert!((0.2..0.8).contains(&best.point[0]));
    /// assert!(best.probability > 0.0 && best.probability <= 1.0 && best.sd > 0.0);
    /// let sure = m.best(BestGoal::Confident, 0)?;
    /// assert!(sure.mean - 1.645 * sure.sd >= best.mean - 1.645 * best.sd - 1e-9);
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn best(&self, goal: BestGoal, seed: u64) -> Result<Best> {
        match (&self.space, &self.bounds) {
            (Some(space), _) => self.best_over(Domain::Space(space), goal, seed),
            (None, Some(bounds)) => self.best_over(Domain::Box(bounds), goal, seed),
            (None, None) => Err(UuplError::Empty {
                what: "bounds (give a box to best_in, candidates to best_among, or build \
                       the model with bounds or a space)",
            }),
        }
    }

    /// [`best`](Self::best) in the box `bounds` (a model without a space).
    pub fn best_in(&self, bounds: &[(f64, f64)], goal: BestGoal, seed: u64) -> Result<Best> {
        check_bounds(bounds)?;
        if self.space.is_some() {
            return Err(UuplError::InvalidParameter {
                name: "bounds",
                reason: "a model with a space searches the space's points: call best()".into(),
            });
        }
        self.check_dims(&[("bounds", bounds.len())])?;
        self.best_over(Domain::Box(bounds), goal, seed)
    }

    /// [`best`](Self::best) among the rows of `candidates` (points of the space, in a
    /// typed model): the row with the largest score (the first of equal ones), and the
    /// probability among the [`BEST_COMPETITORS`] best rows.
    pub fn best_among(&self, candidates: Points<'_>, goal: BestGoal, seed: u64) -> Result<Best> {
        if candidates.is_empty() {
            return Err(UuplError::Empty { what: "candidates" });
        }
        self.check_query_points("candidates", &candidates)?;
        let rows: Vec<Vec<f64>> = (0..candidates.len())
            .map(|i| candidates.row(i).to_vec())
            .collect();
        let scored = self.scored(&rows, goal);
        let order = ranking(&scored);
        let mut best = self.best_of(&rows, &scored, &order, seed)?;
        best.index = Some(order[0]);
        Ok(best)
    }

    fn best_over(&self, domain: Domain<'_>, goal: BestGoal, seed: u64) -> Result<Best> {
        self.ensure_fitted()?;
        let d = self.dim().unwrap_or(match domain {
            Domain::Box(b) => b.len(),
            Domain::Space(s) => s.dim(),
        });
        crate::limits::check_cells("screened points x dimensions", BEST_SCREEN, d)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut points, refine) = match domain {
            Domain::Space(s) => match s.points(BEST_ENUMERATE) {
                Some(all) => (all, false),
                None => (spread_over(s, BEST_SCREEN, &mut rng), true),
            },
            Domain::Box(b) => (spread_points(b, BEST_SCREEN, &mut rng), true),
        };
        if refine {
            // where the answers are, the mean is informed
            points.extend(
                (0..self.store.len())
                    .map(|i| self.store.get(i))
                    .filter(|x| domain.contains(x))
                    .map(<[f64]>::to_vec),
            );
        }
        let mut scored = self.scored(&points, goal);
        if refine {
            let order = ranking(&scored);
            let starts: Vec<(Vec<f64>, f64)> = order
                .iter()
                .take(BEST_STARTS)
                .map(|&i| (points[i].clone(), scored[i].0))
                .collect();
            let refined = map_blocks_of(&starts, 1, |blk| {
                blk.iter()
                    .map(|(x, s)| self.best_search(x.clone(), *s, domain, goal))
                    .collect()
            });
            let found: Vec<Vec<f64>> = refined.into_iter().map(|(x, _)| x).collect();
            scored.extend(self.scored(&found, goal));
            points.extend(found);
        }
        let order = ranking(&scored);
        self.best_of(&points, &scored, &order, seed)
    }

    /// `(score, mean, sd)` of each point under `goal` (unified standard deviation).
    fn scored(&self, points: &[Vec<f64>], goal: BestGoal) -> Vec<(f64, f64, f64)> {
        let rows: Vec<&[f64]> = points.iter().map(Vec::as_slice).collect();
        map_blocks(&rows, |b| self.predict_block(b))
            .into_iter()
            .map(|(mean, var, g)| {
                let sd = (var / (g * g)).sqrt();
                (goal.score(mean, sd), mean, sd)
            })
            .collect()
    }

    /// Compass search from `x` on the score of `goal`, each move a point of `domain`.
    fn best_search(
        &self,
        mut x: Vec<f64>,
        mut fx: f64,
        domain: Domain<'_>,
        goal: BestGoal,
    ) -> (Vec<f64>, f64) {
        let mut step = 0.125;
        for _ in 0..self.query.refine_sweeps {
            let moves: Vec<Vec<f64>> = (0..x.len())
                .flat_map(|j| {
                    let x = &x;
                    domain.moves(j, x[j], step).into_iter().map(move |v| {
                        let mut y = x.clone();
                        y[j] = v;
                        y
                    })
                })
                .collect();
            let scores = self.scored(&moves, goal);
            let i = ranking(&scores).first().copied();
            match i {
                Some(i) if scores[i].0 > fx => {
                    fx = scores[i].0;
                    x = moves[i].clone();
                }
                _ => {
                    if domain.settled(step) {
                        break;
                    }
                    step *= 0.5;
                    if step < SEARCH_TOLERANCE {
                        break;
                    }
                }
            }
        }
        (x, fx)
    }

    /// The winner `order[0]` of `points` and the probability that it is the largest among
    /// the best [`BEST_COMPETITORS`] distinct points, by joint draws of the unified
    /// posterior.
    fn best_of(
        &self,
        points: &[Vec<f64>],
        scored: &[(f64, f64, f64)],
        order: &[usize],
        seed: u64,
    ) -> Result<Best> {
        let winner = order[0];
        let mut keys = std::collections::HashSet::new();
        let competitors: Vec<&[f64]> = order
            .iter()
            .map(|&i| points[i].as_slice())
            .filter(|x| keys.insert(x.iter().map(|v| (v + 0.0).to_bits()).collect::<Vec<_>>()))
            .take(BEST_COMPETITORS)
            .collect();
        let probability = self.probability_first(&competitors, seed)?;
        Ok(Best {
            point: points[winner].clone(),
            index: None,
            mean: scored[winner].1,
            sd: scored[winner].2,
            probability,
            competitors: competitors.len(),
        })
    }

    /// The share of [`BEST_SAMPLES`] joint draws of the unified posterior at `points` in
    /// which the first point is the largest (ties count for the first).
    fn probability_first(&self, points: &[&[f64]], seed: u64) -> Result<f64> {
        let n = points.len();
        if n == 1 {
            return Ok(1.0);
        }
        let flat: Vec<f64> = points.iter().flat_map(|x| x.iter().copied()).collect();
        let d = points[0].len();
        let (mean, cov) = self.predict_cov(Points::trusted(&flat, d), true)?;
        let w = Mat::from_fn(n, n, |i, j| cov[i * n + j]);
        // R^T R = cov at its numerical rank: f = mean + R^T z
        let r = linalg::psd_factor(w)?;
        let rank = r.nrows();
        // a stream of its own, apart from the search's
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB357_B357_B357_B357);
        let mut z = vec![0.0; rank];
        let mut f = vec![0.0; n];
        let mut wins = 0usize;
        for _ in 0..BEST_SAMPLES {
            z.iter_mut()
                .for_each(|v| *v = crate::normal::sample(&mut rng));
            linalg::matvec_transposed(r.as_ref(), &z, &mut f);
            f.iter_mut().zip(&mean).for_each(|(v, m)| *v += m);
            if f[1..].iter().all(|&v| v <= f[0]) {
                wins += 1;
            }
        }
        Ok(wins as f64 / BEST_SAMPLES as f64)
    }
}

/// The indices of `scored` by decreasing score (the first of equal scores first).
fn ranking(scored: &[(f64, f64, f64)]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scored.len()).collect();
    order.sort_by(|&i, &j| scored[j].0.total_cmp(&scored[i].0).then(i.cmp(&j)));
    order
}
