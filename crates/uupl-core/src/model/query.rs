//! Choosing the next question: the acquisition over candidate pairs and the box search.

use super::goals::{PairMoments, ReferenceMeasure};
use super::*;
use crate::acquisition::QueryGoal;
use rand::seq::SliceRandom;
use std::borrow::Cow;
use std::collections::HashMap;

/// The reference points of [`QueryGoal::Learn`], projected once per query.
struct Reference<'a> {
    points: Vec<&'a [f64]>,
    /// `V_R = L^{-1} S A k_R` (pairs x R).
    v: Mat<f64>,
    /// Raw posterior variances at the reference points.
    var: Vec<f64>,
}

/// How a batch of pairs is scored: the goal, the answer scale and, for
/// [`QueryGoal::Learn`], the reference points and what is measured at them.
struct Scorer<'a> {
    goal: QueryGoal,
    u: f64,
    reference: Option<Reference<'a>>,
    measure: ReferenceMeasure,
}

/// The acquisition of one query: the score of a pair is the weighted mean of its scores
/// under each lengthscale hypothesis ([`PreferenceModel::lengthscale_hypotheses`]); with
/// one hypothesis, the model's own score.
pub(super) struct Acquisition<'m, 'a, K: Kernel> {
    members: Vec<(f64, &'m PreferenceModel<K>, Scorer<'a>)>,
}

impl<'m, 'a, K: Kernel> Acquisition<'m, 'a, K> {
    pub(super) fn new(
        committee: &'m [(f64, Cow<'m, PreferenceModel<K>>)],
        goal: QueryGoal,
        reference: Option<Vec<&'a [f64]>>,
    ) -> Self {
        Self {
            members: committee
                .iter()
                .map(|(w, m)| (*w, m.as_ref(), m.scorer(goal, reference.clone())))
                .collect(),
        }
    }

    fn score(&self, pairs: &[(&[f64], &[f64])]) -> Vec<f64> {
        map_blocks(pairs, |blk| {
            let mut total = vec![0.0; blk.len()];
            for (w, m, sc) in &self.members {
                for (t, s) in total.iter_mut().zip(m.score_block(blk, sc)) {
                    *t += w * s;
                }
            }
            total
        })
    }

    /// Scores of pairs stored as `2d` concatenated coordinates.
    pub(super) fn score_of(&self, cand: &[Vec<f64>], d: usize) -> Vec<f64> {
        let pairs: Vec<(&[f64], &[f64])> = cand.iter().map(|c| c.split_at(d)).collect();
        self.score(&pairs)
    }
}

impl<K: Kernel> PreferenceModel<K> {
    /// The models the acquisition averages over, with their weights: the model itself
    /// and, when it fits its lengthscales, copies refitted at the other hypotheses of
    /// [`acquisition_hypotheses_for`](Self::acquisition_hypotheses_for) `goal` (a copy
    /// whose fit fails is left out and the weights renormalised).
    pub(super) fn committee(&self, goal: QueryGoal) -> Vec<(f64, Cow<'_, Self>)> {
        let theta = self.kernel.log_lengthscales();
        let mut members: Vec<(f64, Cow<'_, Self>)> = self
            .acquisition_hypotheses_for(goal)
            .into_iter()
            .filter_map(|(factor, w)| {
                if factor == 1.0 {
                    return Some((w, Cow::Borrowed(self)));
                }
                let shifted: Vec<f64> = theta.iter().map(|t| t + factor.ln()).collect();
                let kernel = self.kernel.with_log_lengthscales(&shifted).ok()?;
                let mut m = self.clone();
                m.replace_kernel(kernel).ok()?.converged.then_some(())?;
                Some((w, Cow::Owned(m)))
            })
            .collect();
        let total: f64 = members.iter().map(|(w, _)| w).sum();
        for (w, _) in &mut members {
            *w /= total;
        }
        members
    }

    fn reference<'a>(&self, points: Vec<&'a [f64]>) -> Reference<'a> {
        let (_, v) = self.project(&points);
        let var = points
            .iter()
            .enumerate()
            .map(|(r, x)| {
                let col = v.col(r);
                let red: f64 = (0..v.nrows()).map(|c| col[c] * col[c]).sum();
                (self.kernel.eval(x, x) - red).max(0.0)
            })
            .collect();
        Reference { points, v, var }
    }

    fn scorer<'a>(&self, goal: QueryGoal, reference: Option<Vec<&'a [f64]>>) -> Scorer<'a> {
        Scorer {
            goal,
            u: self.acquisition_u(),
            reference: if goal.rule().needs_reference() {
                reference.map(|r| self.reference(r))
            } else {
                None
            },
            measure: ReferenceMeasure::VarianceReduction,
        }
    }

    /// The score of each pair, from the unified moments.
    fn score_block<'a>(&self, pairs: &[(&'a [f64], &'a [f64])], sc: &Scorer<'_>) -> Vec<f64> {
        // the block's distinct points, each projected once: the moves of a pattern-search
        // sweep share one of their two points with the current pair
        let mut uniq: Vec<&[f64]> = Vec::with_capacity(2 * pairs.len());
        let mut slots: HashMap<BitKey<'a>, usize> = HashMap::with_capacity(2 * pairs.len());
        let mut idx: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
        for (a, b) in pairs {
            let mut slot = |x: &'a [f64]| -> usize {
                *slots.entry(BitKey(x)).or_insert_with(|| {
                    uniq.push(x);
                    uniq.len() - 1
                })
            };
            let ia = slot(a);
            idx.push((ia, slot(b)));
        }
        let (means, v, gs) = self.project_for_scores(&uniq);
        // a Gaussian kernel's exponentials are taken a column at a time (crate::vexp),
        // and its k(x, x) is its variance (libm's exp(0) is 1: the same bits)
        let gauss = self.kernel.gaussian_weights(self.store.dim);
        // unified variances of the points
        let var: Vec<f64> = uniq
            .iter()
            .enumerate()
            .map(|(i, x)| {
                let c = v.col(i);
                let mut red = 0.0;
                for r in 0..v.nrows() {
                    red += c[r] * c[r];
                }
                let kxx = if gauss.is_some() {
                    self.kernel.variance()
                } else {
                    self.kernel.eval(x, x)
                };
                (kxx - red).max(0.0) / (gs[i] * gs[i])
            })
            .collect();
        // unified Cov(f_r, f_x) of every reference point and point, up to the factor
        // 1 / G_r, which cancels against Var(f_r) / G_r^2: (k(x_r, x) - V_R^T V) / G_x
        // (column by column over slices: the same operations in the same order as an
        // entry-wise `Mat::from_fn`, without its per-entry indexing)
        let ref_cov = sc.reference.as_ref().map(|r| {
            let cross = linalg::product(r.v.transpose(), v.as_ref());
            let mut w = Mat::<f64>::zeros(r.points.len(), uniq.len());
            let axes = match gauss {
                Some(_) => {
                    let flat: Vec<f64> = r.points.iter().flat_map(|p| p.iter().copied()).collect();
                    super::predict::by_axis(&flat, self.store.dim)
                }
                None => Vec::new(),
            };
            let variance = self.kernel.variance();
            for (i, (x, g)) in uniq.iter().zip(&gs).enumerate() {
                let out = w.col_as_slice_mut(i);
                match &gauss {
                    Some(wts) if !x.is_empty() => {
                        super::predict::neg_weighted_sq_dists(x, &axes, wts, out);
                        crate::vexp::exp_in_place(out);
                        for (o, c) in out.iter_mut().zip(cross.col_as_slice(i)) {
                            *o = (variance * *o - c) / g;
                        }
                    }
                    _ => {
                        for ((o, p), c) in out.iter_mut().zip(&r.points).zip(cross.col_as_slice(i))
                        {
                            *o = (self.kernel.eval(p, x) - c) / g;
                        }
                    }
                }
            }
            w
        });
        let mut cr = Vec::new();
        let acq = self.likelihood.for_queries();
        let goal = sc.goal.rule();
        pairs
            .iter()
            .zip(&idx)
            .map(|((a, b), &(ia, ib))| {
                let (ca, cb) = (v.col(ia), v.col(ib));
                let mut rab = 0.0;
                for c in 0..v.nrows() {
                    rab += ca[c] * cb[c];
                }
                let cov = (self.kernel.eval(a, b) - rab) / (gs[ia] * gs[ib]);
                let g = var[ia] + var[ib] - 2.0 * cov;
                let reference = match (&sc.reference, &ref_cov) {
                    (Some(r), Some(w)) => {
                        cr.clear();
                        cr.extend(
                            w.col_as_slice(ia)
                                .iter()
                                .zip(w.col_as_slice(ib))
                                .map(|(x, y)| x - y),
                        );
                        Some((cr.as_slice(), r.var.as_slice(), sc.measure))
                    }
                    _ => None,
                };
                goal.score(&PairMoments {
                    mu: (means[ia], means[ib]),
                    g,
                    u: sc.u,
                    likelihood: &acq,
                    reference,
                })
            })
            .collect()
    }

    /// Information gain (bits, Eq. 15-18, unified moments) of each pair `(a_i, b_i)`.
    pub fn information_gain(&self, a: Points<'_>, b: Points<'_>) -> Result<Vec<f64>> {
        self.scores(a, b, QueryGoal::InformationGain)
    }

    /// The expected utility of the better option, `E max(f_a, f_b)` on the unified
    /// posterior ([`expected_best_utility`](crate::acquisition::expected_best_utility) at
    /// `u = 0`), of each pair `(a_i, b_i)`: what [`QueryGoal::Best`] maximises.
    pub fn expected_best_utility(&self, a: Points<'_>, b: Points<'_>) -> Result<Vec<f64>> {
        self.scores(a, b, QueryGoal::Best)
    }

    /// The expected information (bits) the answer about each pair `(a_i, b_i)` gives about
    /// `f` at the rows of `reference`, averaged over them
    /// ([`predictive_information`](crate::acquisition::predictive_information), unified
    /// moments), at the model's lengthscales. [`QueryGoal::Learn`] asks by the expected
    /// variance reduction at such points instead
    /// ([`variance_reduction_from_precision`](crate::acquisition::variance_reduction_from_precision)),
    /// averaged over the [`acquisition_hypotheses`](Self::acquisition_hypotheses) when the
    /// model fits its lengthscales; [`scores`](Self::scores) gives those.
    pub fn predictive_information(
        &self,
        a: Points<'_>,
        b: Points<'_>,
        reference: Points<'_>,
    ) -> Result<Vec<f64>> {
        self.reference_scores(a, b, reference, ReferenceMeasure::Information)
    }

    /// The share of the posterior variance of `f` at the rows of `reference` that the
    /// answer about each pair `(a_i, b_i)` is expected to remove
    /// ([`variance_reduction_from_precision`](crate::acquisition::variance_reduction_from_precision),
    /// unified moments), at the model's lengthscales: what [`QueryGoal::Learn`] maximises
    /// (averaged over [`acquisition_hypotheses`](Self::acquisition_hypotheses) when the
    /// model fits its lengthscales). Errors, and changes nothing, on mismatched or
    /// non-finite points or an empty `reference`.
    ///
    /// ```
    /// use uupl_core::{Level, Points, PreferenceModel};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (0.0, 1.0)]).unwrap();
    /// m.add(&[0.2, 0.3], &[0.9, 0.7], Level::Confident).unwrap();
    /// let refs = [0.1, 0.1, 0.5, 0.5, 0.9, 0.9];
    /// let share = m
    ///     .expected_variance_reduction(
    ///         Points::new(&[0.1, 0.9], 2).unwrap(),
    ///         Points::new(&[0.9, 0.1], 2).unwrap(),
    ///         Points::new(&refs, 2).unwrap(),
    ///     )
    ///     .unwrap()[0];
    /// assert!(share > 0.0 && share < 1.0);
    /// ```
    pub fn expected_variance_reduction(
        &self,
        a: Points<'_>,
        b: Points<'_>,
        reference: Points<'_>,
    ) -> Result<Vec<f64>> {
        self.reference_scores(a, b, reference, ReferenceMeasure::VarianceReduction)
    }

    /// `measure` at the rows of `reference` of each pair, at the model's lengthscales.
    fn reference_scores(
        &self,
        a: Points<'_>,
        b: Points<'_>,
        reference: Points<'_>,
        measure: ReferenceMeasure,
    ) -> Result<Vec<f64>> {
        self.check_pairs_and(&a, &b, Some(&reference))?;
        if reference.is_empty() {
            return Err(UuplError::Empty { what: "reference" });
        }
        // V_R = L^{-1} S A k_R (a column per reference point, a row per pair or point) and
        // each block's covariances with them (a column per point of the block)
        let rows = self.pairs.len().max(self.store.len()).max(2 * BLOCK);
        crate::limits::check_cells("reference points x compared pairs", reference.len(), rows)?;
        let refs: Vec<&[f64]> = (0..reference.len()).map(|i| reference.row(i)).collect();
        let sc = Scorer {
            measure,
            ..self.scorer(QueryGoal::Learn, Some(refs))
        };
        Ok(self.score_pairs(&a, &b, &sc))
    }

    /// The score under `goal` of each pair `(a_i, b_i)`; for [`QueryGoal::Learn`] the
    /// reference points are the pairs' own points (distinct, at most
    /// [`QueryOptions::reference_points`] of them, evenly spread over the list).
    pub fn scores(&self, a: Points<'_>, b: Points<'_>, goal: QueryGoal) -> Result<Vec<f64>> {
        self.check_pairs(&a, &b)?;
        let reference = goal
            .rule()
            .needs_reference()
            .then(|| self.candidate_reference(&a, &b));
        let sc = self.scorer(goal, reference);
        Ok(self.score_pairs(&a, &b, &sc))
    }

    fn score_pairs(&self, a: &Points<'_>, b: &Points<'_>, sc: &Scorer<'_>) -> Vec<f64> {
        let pairs: Vec<(&[f64], &[f64])> = (0..a.len()).map(|i| (a.row(i), b.row(i))).collect();
        map_blocks(&pairs, |blk| self.score_block(blk, sc))
    }

    /// The distinct points of the candidate pairs, thinned evenly to at most
    /// `reference_points`.
    fn candidate_reference<'a>(&self, a: &Points<'a>, b: &Points<'a>) -> Vec<&'a [f64]> {
        let mut seen: Vec<&'a [f64]> = Vec::new();
        let mut keys = std::collections::HashSet::new();
        for i in 0..a.len() {
            for x in [a.row(i), b.row(i)] {
                let key: Vec<u64> = x.iter().map(|v| v.to_bits()).collect();
                if keys.insert(key) {
                    seen.push(x);
                }
            }
        }
        let cap = self.query.reference_points.max(1);
        if seen.len() <= cap {
            return seen;
        }
        (0..cap).map(|k| seen[k * seen.len() / cap]).collect()
    }

    fn check_pairs(&self, a: &Points<'_>, b: &Points<'_>) -> Result<()> {
        self.check_pairs_and(a, b, None)
    }

    /// Candidate pairs `(a_i, b_i)` (and reference points): as many rows in `a` as in `b`,
    /// one dimension for all (the model's), a candidate set within
    /// [`MAX_CELLS`](crate::limits::MAX_CELLS), and a fitted model.
    fn check_pairs_and(
        &self,
        a: &Points<'_>,
        b: &Points<'_>,
        reference: Option<&Points<'_>>,
    ) -> Result<()> {
        if a.len() != b.len() {
            return Err(UuplError::LengthMismatch {
                what: "XB",
                got: b.len(),
                other: "XA",
                expected: a.len(),
            });
        }
        let mut sets = vec![("XA", a.dim()), ("XB", b.dim())];
        sets.extend(reference.map(|r| ("reference", r.dim())));
        let d = self.check_dims(&sets)?;
        self.check_in_space("XA", a)?;
        self.check_in_space("XB", b)?;
        if let Some(r) = reference {
            self.check_in_space("reference", r)?;
        }
        crate::limits::check_cells("candidate pairs x 2 dimensions", a.len(), 2 * d)?;
        self.ensure_fitted()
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
        if self.len() < self.query.initial_random {
            self.check_pairs(&a, &b)?;
            let mut rng = ChaCha8Rng::seed_from_u64(self.len() as u64);
            let order: Vec<usize> = {
                let mut o: Vec<usize> = (0..a.len()).collect();
                o.shuffle(&mut rng);
                o
            };
            return Ok(self.first_unasked(&order, |i| (a.row(i), b.row(i))));
        }
        self.check_pairs(&a, &b)?;
        let reference = goal
            .rule()
            .needs_reference()
            .then(|| self.candidate_reference(&a, &b));
        let committee = self.committee(goal);
        let acq = Acquisition::new(&committee, goal, reference);
        let pairs: Vec<(&[f64], &[f64])> = (0..a.len()).map(|i| (a.row(i), b.row(i))).collect();
        let ig = acq.score(&pairs);
        let mut order: Vec<usize> = (0..ig.len()).collect();
        order.sort_by(|&i, &j| ig[j].total_cmp(&ig[i]).then(i.cmp(&j)));
        Ok(self.first_unasked(&order, |i| (a.row(i), b.row(i))))
    }

    /// The first of `order` (best first) that is not an answered pair; if each is within
    /// [`REPEAT_RADIUS`] of one, the first that is not exactly one; else the first. With
    /// very long fitted lengthscales the radius can cover the whole box, and the second
    /// rule keeps even then an answered pair from being asked again.
    fn first_unasked<'x, T: Copy>(
        &self,
        order: &[T],
        pair: impl Fn(T) -> (&'x [f64], &'x [f64]),
    ) -> T {
        if self.query.allow_repeats {
            return order[0];
        }
        let radius = REPEAT_RADIUS * REPEAT_RADIUS;
        [radius, 1e-18]
            .into_iter()
            .find_map(|r2| {
                order.iter().copied().find(|&x| {
                    let (a, b) = pair(x);
                    !self.is_answered_pair(a, b, r2)
                })
            })
            .unwrap_or(order[0])
    }

    /// Whether `(a, b)` (in either order) is an answered pair: both points within squared
    /// normalised distance `r2` of the pair's points.
    fn is_answered_pair(&self, a: &[f64], b: &[f64], r2: f64) -> bool {
        let near = |x: &[f64], i: usize| self.kernel.normalised_sq_dist(x, self.store.get(i)) <= r2;
        self.pairs
            .iter()
            .any(|p| (near(a, p.lo) && near(b, p.hi)) || (near(a, p.hi) && near(b, p.lo)))
    }

    /// The pair in the box `bounds` (one `(lo, hi)` per dimension) with the best score
    /// under the model's [`QueryOptions::goal`] (by default [`QueryGoal::Learn`]):
    /// `screening_pairs` random pairs, the best `refine_starts` of them rescored with all
    /// reference points and, except for `Learn`, refined by a pattern search.
    /// Deterministic for a given `seed`; not an answered pair unless every candidate is
    /// one.
    pub fn next_query(&self, bounds: &[(f64, f64)], seed: u64) -> Result<(Vec<f64>, Vec<f64>)> {
        self.next_query_in(bounds, seed, self.query.goal)
    }

    /// [`next_query`](Self::next_query) for `goal`, in `bounds` or, when `None`, the
    /// model's own bounds.
    ///
    /// ```
    /// use uupl_core::{Level, PreferenceModel, QueryGoal};
    /// let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)]).unwrap();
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
        if let (Some(space), None) = (&self.space, bounds) {
            return self.next_query_typed(space, seed, goal);
        }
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
        if self.space.is_some() {
            return Err(UuplError::InvalidParameter {
                name: "bounds",
                reason: "a model with a space searches the space's points: leave the bounds \
                         out (next_query_with(None, seed))"
                    .into(),
            });
        }
        let d = self.check_dims(&[("bounds", bounds.len())])?;
        self.ensure_fitted()?;
        let q = &self.query;
        crate::limits::check_cells("screening pairs x 2 dimensions", q.screening_pairs, 2 * d)?;
        let rows = self.pairs.len().max(self.store.len()).max(2 * BLOCK);
        crate::limits::check_cells(
            "reference points x compared pairs",
            q.reference_points,
            rows,
        )?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        if self.len() < self.query.initial_random {
            // the number of answers enters the draw, so the same seed asks a new pair
            // after every answer
            let mut rng = ChaCha8Rng::seed_from_u64(
                seed ^ (self.len() as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let mut draw = || -> Vec<f64> {
                bounds
                    .iter()
                    .map(|&(lo, hi)| rng.random_range(lo..hi))
                    .collect()
            };
            let a = draw();
            return Ok((a, draw()));
        }
        let reference: Vec<Vec<f64>> = if goal.rule().needs_reference() {
            spread_points(bounds, self.query.reference_points, &mut rng)
        } else {
            Vec::new()
        };
        let all: Vec<&[f64]> = reference.iter().map(Vec::as_slice).collect();
        // the screening scores with the first quarter of the reference points (a prefix of
        // a Halton sequence is itself spread evenly), the refinement with all of them
        let committee = self.committee(goal);
        let screen = Acquisition::new(
            &committee,
            goal,
            Some(all[..all.len().div_ceil(4)].to_vec()),
        );
        let sc = Acquisition::new(&committee, goal, Some(all));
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
        Ok(
            self.best_pair(&cand, d, &screen, &sc, goal.rule().refines(), |x, fx| {
                self.pattern_search(x, fx, bounds, &sc)
            }),
        )
    }

    /// The search's last stage, shared by the box and a typed space: the candidate pairs
    /// `cand` (each `2d` concatenated coordinates) screened by `screen`, the best
    /// [`QueryOptions::refine_starts`] rescored by `sc` and, when `refines`, improved by
    /// `refine`; the refined pairs, best first, then the screened ones: the first that is
    /// not an answered pair (or the best of all if every one is).
    pub(super) fn best_pair(
        &self,
        cand: &[Vec<f64>],
        d: usize,
        screen: &Acquisition<'_, '_, K>,
        sc: &Acquisition<'_, '_, K>,
        refines: bool,
        refine: impl Fn(Vec<f64>, f64) -> (Vec<f64>, f64) + Sync,
    ) -> (Vec<f64>, Vec<f64>) {
        let ig = screen.score_of(cand, d);
        let mut order: Vec<usize> = (0..cand.len()).collect();
        order.sort_by(|&i, &j| ig[j].total_cmp(&ig[i]).then(i.cmp(&j)));
        let starts: Vec<Vec<f64>> = order
            .iter()
            .take(self.query.refine_starts.max(1))
            .map(|&i| cand[i].clone())
            .collect();
        let start_scores = sc.score_of(&starts, d);
        let starts: Vec<(Vec<f64>, f64)> = starts.into_iter().zip(start_scores).collect();
        // `Learn` takes the best start as it is (QueryOptions::refine_starts says why);
        // the other goals refine each, one start per task: a sweep's few moves are too
        // small a batch to split
        let mut found: Vec<(Vec<f64>, f64)> = if !refines {
            starts
        } else {
            map_blocks_of(&starts, 1, |blk| {
                blk.iter().map(|(x, fx)| refine(x.clone(), *fx)).collect()
            })
        };
        found.sort_by(|x, y| y.1.total_cmp(&x.1));
        let ranked: Vec<&[f64]> = found
            .iter()
            .map(|(x, _)| x.as_slice())
            .chain(order.iter().map(|&i| cand[i].as_slice()))
            .collect();
        let best = self.first_unasked(&ranked, |x| x.split_at(d));
        let (a, b) = best.split_at(d);
        (a.to_vec(), b.to_vec())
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

    /// Compass search in the `2d`-dimensional pair space, clamped to the box.
    fn pattern_search(
        &self,
        mut x: Vec<f64>,
        mut fx: f64,
        bounds: &[(f64, f64)],
        sc: &Acquisition<'_, '_, K>,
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
            let ig = sc.score_of(&moves, d);
            let i = argmax(&ig);
            if !moves.is_empty() && ig[i] > fx {
                x = moves.swap_remove(i);
                fx = ig[i];
            } else {
                step *= 0.5;
                // a move of 1e-4 box widths is far below what a person tells apart; at
                // 1e-3 the paper's information gain lost accuracy (tabletop, 24 trials:
                // r 0.966 against 0.973 at 1e-4 and 1e-7), at 1e-7 the search cost a
                // third more
                if step < SEARCH_TOLERANCE {
                    break;
                }
            }
        }
        (x, fx)
    }
}

/// A point as a hash key, equal to another when every coordinate has the same bits
/// (what a `Vec` of `to_bits` compared, without allocating one per point).
struct BitKey<'a>(&'a [f64]);

impl PartialEq for BitKey<'_> {
    fn eq(&self, other: &Self) -> bool {
        self.0.len() == other.0.len()
            && self
                .0
                .iter()
                .zip(other.0)
                .all(|(x, y)| x.to_bits() == y.to_bits())
    }
}

impl Eq for BitKey<'_> {}

impl std::hash::Hash for BitKey<'_> {
    fn hash<H: std::hash::Hasher>(&self, state: &mut H) {
        for v in self.0 {
            state.write_u64(v.to_bits());
        }
    }
}

/// The pattern search stops when its step falls below this fraction of the box width.
pub(super) const SEARCH_TOLERANCE: f64 = 1e-4;

/// Two points closer than this many lengthscales count as the same point when a query is
/// checked against the answered pairs: their prior correlation is at least 0.995 under
/// the RBF kernel (0.99 under Matern 1/2), so the model can barely tell them apart, and a
/// pair that close to an answered one asks the same question again. An exact-repeat
/// check let the search return the answered pair moved by a hair after every "very
/// uncertain" answer (which, agreeing with a confident prediction, changes almost
/// nothing): on the tabletop task one session asked six such pairs in a row.
pub const REPEAT_RADIUS: f64 = 0.1;

pub(super) fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// The first primes: the bases of the Halton sequence.
const PRIMES: [u32; 24] = [
    2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89,
];

/// The radical inverse of `i` in `base` (the `i`-th Halton coordinate).
fn radical_inverse(mut i: u64, base: u32) -> f64 {
    let b = f64::from(base);
    let (mut f, mut r) = (1.0, 0.0);
    while i > 0 {
        f /= b;
        r += f * (i % u64::from(base)) as f64;
        i /= u64::from(base);
    }
    r
}

/// `n` points spread evenly over the box: a Halton sequence with a random shift per
/// dimension (Cranley-Patterson rotation, from `rng`), or uniform draws beyond
/// [`PRIMES`]`.len()` dimensions. Evenly spread points estimate a box average with
/// far fewer points than uniform draws.
pub(super) fn spread_points(
    bounds: &[(f64, f64)],
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec<f64>> {
    let shift: Vec<f64> = bounds.iter().map(|_| rng.random::<f64>()).collect();
    (0..n)
        .map(|k| {
            bounds
                .iter()
                .enumerate()
                .map(|(j, &(lo, hi))| {
                    let t = match PRIMES.get(j) {
                        Some(&p) => (radical_inverse(k as u64 + 1, p) + shift[j]).fract(),
                        None => rng.random::<f64>(),
                    };
                    lo + t * (hi - lo)
                })
                .collect()
        })
        .collect()
}
