//! Adding answers: the one dimension rule, the store of unique points, the distinct
//! pairs and their counts.

use super::*;

impl<K: Kernel> PreferenceModel<K> {
    /// Records `answer` about the pair `(a, b)` ([`Answer`](crate::Answer): `a` or `b`
    /// preferred, or neither, at its level) and refits: the one entry point of an answer
    /// ([`add`](Self::add) and [`add_tie`](Self::add_tie) are its two forms).
    ///
    /// ```
    /// use uupl_core::{Answer, Level, PreferenceModel, Rbf, UncertaintyLevels};
    /// let k = Rbf::from_gamma(0.5)?;
    /// let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k)?);
    /// m.add_answer(&[0.0], &[1.0], Answer::from_choice("b", 2)?)?;
    /// assert_eq!(m.comparisons()[0].answer(), Answer::first(Level::Confident)); // 1.0 won
    /// # Ok::<(), uupl_core::UuplError>(())
    /// ```
    pub fn add_answer(&mut self, a: &[f64], b: &[f64], answer: crate::Answer) -> Result<FitReport> {
        match answer.outcome {
            Outcome::First => self.add(a, b, answer.level),
            Outcome::Second => self.add(b, a, answer.level),
            Outcome::Tie => self.add_tie(a, b, answer.level),
        }
    }

    /// Records "`winner` is preferred to `loser`, with confidence `level`" and refits.
    ///
    /// Errors, and changes nothing, on non-finite coordinates, a dimension mismatch, a
    /// point compared with itself, scales outside the accurate range, or a fit that does
    /// not converge (raise `max_iterations` with [`set_newton`](Self::set_newton) and add
    /// the answer again).
    pub fn add(&mut self, winner: &[f64], loser: &[f64], level: Level) -> Result<FitReport> {
        let w = Points::single("winner", winner)?;
        let l = Points::single("loser", loser)?;
        self.add_many(w, l, &[level])
    }

    /// Records "no preference between `a` and `b`, with confidence `level`" and refits.
    /// Needs a likelihood with ties ([`with_likelihood`](Self::with_likelihood), e.g.
    /// [`OrderedProbit`](crate::likelihood::OrderedProbit)); otherwise an error that says
    /// so, and nothing changes. The other errors are those of [`add`](Self::add).
    pub fn add_tie(&mut self, a: &[f64], b: &[f64], level: Level) -> Result<FitReport> {
        let pa = Points::single("a", a)?;
        let pb = Points::single("b", b)?;
        self.add_answers(pa, pb, &[level], &[true])
    }

    /// Records a batch of answers (row `i` of `winners` beat row `i` of `losers` with
    /// `levels[i]`) and refits once. All rows are checked before anything changes, and a
    /// batch whose fit fails is not recorded.
    pub fn add_many(
        &mut self,
        winners: Points<'_>,
        losers: Points<'_>,
        levels: &[Level],
    ) -> Result<FitReport> {
        self.add_answers(winners, losers, levels, &vec![false; levels.len()])
    }

    /// Records a batch of answers where `ties[i]` marks row `i` as "no preference"
    /// (the rows of `winners` and `losers` are then just the two options) and refits
    /// once; otherwise as [`add_many`](Self::add_many).
    pub fn add_answers(
        &mut self,
        winners: Points<'_>,
        losers: Points<'_>,
        levels: &[Level],
        ties: &[bool],
    ) -> Result<FitReport> {
        let n = levels.len();
        if ties.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "ties",
                got: ties.len(),
                other: "levels",
                expected: n,
            });
        }
        if let Some(index) = ties.iter().position(|&t| t) {
            if !self.likelihood.allows_ties() {
                return Err(UuplError::InvalidParameter {
                    name: "tie",
                    reason: format!(
                        "answer {index} is \"no preference\", which the {} likelihood has no \
                         outcome for; use a likelihood with ties (\"ordered_probit\")",
                        self.likelihood.name()
                    ),
                });
            }
        }
        if winners.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "winners",
                got: winners.len(),
                other: "levels",
                expected: n,
            });
        }
        if losers.len() != n {
            return Err(UuplError::LengthMismatch {
                what: "losers",
                got: losers.len(),
                other: "levels",
                expected: n,
            });
        }
        if n == 0 {
            return Ok(self.fit_report());
        }
        if self.len() + n > MAX_ANSWERS {
            return Err(UuplError::TooLarge {
                what: "answers",
                size: self.len() + n,
                limit: MAX_ANSWERS,
                reason: "a model holds at most this many answers in memory",
            });
        }
        let dim = self.check_dims(&[("winners", winners.dim()), ("losers", losers.dim())])?;
        self.check_in_space("winners", &winners)?;
        self.check_in_space("losers", &losers)?;
        self.check_in_bounds("winner", &winners)?;
        self.check_in_bounds("loser", &losers)?;
        if let Some(index) = (0..n).find(|&i| same_point(winners.row(i), losers.row(i))) {
            return Err(UuplError::SelfComparison { index });
        }
        self.validate()?;
        self.atomically(|m| {
            if m.store.dim == 0 {
                m.store = PointStore::new(dim);
            }
            let (old_pairs, old_points) = (m.pairs.len(), m.store.len());
            for (i, (&level, &tie)) in levels.iter().zip(ties).enumerate() {
                let winner = m.store.intern(winners.row(i));
                let loser = m.store.intern(losers.row(i));
                m.record(Comparison {
                    winner,
                    loser,
                    level,
                    tie,
                });
            }
            m.recompute_gmm_mass();
            m.build_matrices(old_pairs, old_points)?;
            let warm = m.warm_start(old_pairs);
            let before = m.len() - n;
            m.refit(warm)?;
            m.scheduled_fit(before);
            Ok(m.fit_report())
        })
    }

    /// Refuses, naming the row, the feature, the value and the bounds, a row of `x` (the
    /// winners or the losers of one call: `name`, or `{name}s[i]` in a batch) with a coordinate
    /// outside the model's bounds; nothing to check without bounds. A point on the
    /// boundary is inside, and so is one within [`BOUNDS_TOLERANCE_ULPS`](crate::BOUNDS_TOLERANCE_ULPS) ulps of it
    /// (see [`outside_bounds`](crate::points::outside_bounds)). Only answers go through this check: predictions and
    /// queries take any finite point (extrapolation is legitimate), and a model file's
    /// stored answers load as they are.
    pub(crate) fn check_in_bounds(&self, name: &str, x: &Points<'_>) -> Result<()> {
        let Some(bounds) = &self.bounds else {
            return Ok(());
        };
        for i in 0..x.len() {
            let row = x.row(i);
            if let Some(feature) = (0..row.len()).find(|&k| outside_bounds(row[k], bounds[k])) {
                let (lo, hi) = bounds[feature];
                return Err(UuplError::OutsideBounds {
                    what: if x.len() == 1 {
                        name.to_string()
                    } else {
                        format!("{name}s[{i}]")
                    },
                    feature,
                    value: row[feature],
                    lo,
                    hi,
                });
            }
        }
        Ok(())
    }

    /// The dimension rule for one call's point sets `(name, dimension)`: each must have
    /// the model's dimension or, while the model has none, the first set's. Returns it.
    pub(crate) fn check_dims(&self, sets: &[(&'static str, usize)]) -> Result<usize> {
        let Some(&(_, first)) = sets.first() else {
            return Err(UuplError::Empty { what: "points" });
        };
        let expected = self.dim().unwrap_or(first);
        for &(what, got) in sets {
            if got != expected {
                return Err(UuplError::DimensionMismatch {
                    what,
                    expected,
                    got,
                });
            }
        }
        Ok(expected)
    }

    /// The pair of a recorded comparison and the sign of its gap `y = f_lo - f_hi` seen
    /// from the winner.
    pub(super) fn pair_of(&self, c: &Comparison) -> (usize, f64) {
        let p = self.pair_index[&pair_key(c)];
        (p, if c.winner < c.loser { 1.0 } else { -1.0 })
    }

    /// Appends a comparison and counts it in its pair.
    pub(super) fn record(&mut self, c: Comparison) {
        let key = pair_key(&c);
        let next = self.pairs.len();
        let p = *self.pair_index.entry(key).or_insert(next);
        if p == next {
            let mut pair = PairAnswers::new(c.winner, c.loser);
            pair.offset = self.prior_mean_gap(pair.lo, pair.hi);
            if let Some(groups) = &self.pair_levels {
                let g = self.store.get(c.winner)[groups.coordinate];
                // the group index is a whole number written by the pooling code
                pair.scales = groups.scales.get(g as usize).copied();
            }
            self.pairs.push(pair);
        }
        self.pairs[p].record(c.winner, c.level, c.tie);
        self.comparisons.push(c);
    }

    pub(super) fn recompute_gmm_mass(&mut self) {
        let mut mass = vec![0.0; self.store.len()];
        if let Some(g) = &self.gmm {
            for c in &self.comparisons {
                mass[c.winner] += g.weight(c.level);
                mass[c.loser] += g.weight(c.level);
            }
        }
        self.gmm_mass = mass;
    }
}
