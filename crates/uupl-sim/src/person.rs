//! A simulated person who answers queries with a choice and a confidence level.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uupl_core::{normal, Answer, Level, Result, UuplError};

/// Default cuts on `|R(a) - R(b)| / range` between levels 1 | 2 | 3 | 4.
pub const DEFAULT_LEVEL_CUTS: [f64; 3] = [0.25, 0.12, 0.04];

/// What a person does with a close call, a gap below the threshold of
/// [`SimulatedPerson::with_close_calls`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloseCall {
    /// Says "no preference" (at the level the gap gets).
    NoPreference,
    /// Is forced to pick a side, and says "very uncertain" (level 4).
    PickVeryUncertain,
}

/// A person with reward `R` who picks the better option (or, with noise, picks the first
/// with probability `Phi((R(a) - R(b)) / sigma_l)`, Eq. 1, with a scale per level) and a
/// level from the size of the
/// gap relative to the reward's range: level 1 when `gap / range >= cuts[0]`, 2 when
/// `>= cuts[1]`, 3 when `>= cuts[2]`, else 4.
///
/// ```
/// use uupl_core::Level;
/// use uupl_sim::{SimulatedPerson, DEFAULT_LEVEL_CUTS};
/// let mut person = SimulatedPerson::new(1.0, DEFAULT_LEVEL_CUTS, 0)?;
/// let answer = person.answer(0.2, 0.5); // the second option is much better
/// assert_eq!(answer.outcome, uupl_core::Outcome::Second);
/// assert_eq!(answer.level, Level::VeryConfident);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone)]
pub struct SimulatedPerson {
    range: f64,
    cuts: [f64; 3],
    /// Probit noise per level (as fractions of the range), `None`: deterministic.
    noise: Option<[f64; 4]>,
    /// Gaps below this fraction of the range are close calls, answered as given.
    close_calls: Option<(f64, CloseCall)>,
    rng: ChaCha8Rng,
}

impl SimulatedPerson {
    /// A deterministic person for a reward with range `range`.
    pub fn new(range: f64, cuts: [f64; 3], seed: u64) -> Result<Self> {
        if !(range.is_finite() && range > 0.0) {
            return Err(UuplError::NonPositive {
                name: "range",
                value: range,
            });
        }
        if !(cuts[0] <= 1.0 && cuts[0] > cuts[1] && cuts[1] > cuts[2] && cuts[2] > 0.0) {
            return Err(UuplError::InvalidParameter {
                name: "cuts",
                reason: format!("need 1 >= c1 > c2 > c3 > 0, got {cuts:?}"),
            });
        }
        Ok(Self {
            range,
            cuts,
            noise: None,
            close_calls: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Makes the choice noisy: probit with `sigma = noise * range` (`noise > 0`).
    pub fn with_noise(self, noise: f64) -> Result<Self> {
        self.with_level_noise([noise; 4])
    }

    /// Makes the choice noisy with the person's own true scale per level (Eq. 1): the
    /// level `l` is picked from the gap, then the first option wins with probability
    /// `Phi(gap / (noise[l] * range))`.
    pub fn with_level_noise(mut self, noise: [f64; 4]) -> Result<Self> {
        for &n in &noise {
            if !(n.is_finite() && n > 0.0) {
                return Err(UuplError::NonPositive {
                    name: "noise",
                    value: n,
                });
            }
        }
        self.noise = Some(noise);
        Ok(self)
    }

    /// Treats gaps with `|gap| < below * range` as close calls, answered as `answer` says
    /// (`0 < below < 1`). The choice noise is drawn for every answer either way, so two
    /// people who differ only in `answer` see the same draws.
    pub fn with_close_calls(mut self, below: f64, answer: CloseCall) -> Result<Self> {
        if !(below.is_finite() && below > 0.0 && below < 1.0) {
            return Err(UuplError::InvalidParameter {
                name: "below",
                reason: format!(
                    "the close-call threshold must lie in (0, 1) of the range, got {below}"
                ),
            });
        }
        self.close_calls = Some((below, answer));
        Ok(self)
    }

    /// How far this person's random stream has advanced (ChaCha8 word position), so that
    /// a copy [`at_draws`](Self::at_draws) answers as this person would from now on.
    #[must_use]
    pub fn draws(&self) -> u128 {
        self.rng.get_word_pos()
    }

    /// The same person with the random stream advanced to `draws` (from
    /// [`draws`](Self::draws)): the exact continuation of a saved person.
    #[must_use]
    pub fn at_draws(mut self, draws: u128) -> Self {
        self.rng.set_word_pos(draws);
        self
    }

    /// The level this person gives a gap of `|gap|`.
    #[must_use]
    pub fn level_for(&self, gap: f64) -> Level {
        let f = gap.abs() / self.range;
        if f >= self.cuts[0] {
            Level::VeryConfident
        } else if f >= self.cuts[1] {
            Level::Confident
        } else if f >= self.cuts[2] {
            Level::Uncertain
        } else {
            Level::VeryUncertain
        }
    }

    /// Answers the query with rewards `ra` (first option) and `rb` ([`Answer`]: the first
    /// or the second preferred, or, for a close call answered so, no preference).
    pub fn answer(&mut self, ra: f64, rb: f64) -> Answer {
        self.answer_and_side(ra, rb).0
    }

    /// [`answer`](Self::answer), and which option the choice noise favoured (`true`: the
    /// first): the answer's own side unless it is "no preference", which draws the noise
    /// too, so that two people who differ only in their close calls see the same draws.
    pub fn answer_and_side(&mut self, ra: f64, rb: f64) -> (Answer, bool) {
        let gap = ra - rb;
        let level = self.level_for(gap);
        let first_wins = match self.noise {
            None => gap >= 0.0,
            Some(n) => {
                self.rng.random::<f64>() < normal::cdf(gap / (n[level.index()] * self.range))
            }
        };
        let side = |level| {
            if first_wins {
                Answer::first(level)
            } else {
                Answer::second(level)
            }
        };
        let answer = match self.close_calls {
            Some((below, CloseCall::NoPreference)) if gap.abs() < below * self.range => {
                Answer::no_preference(level)
            }
            Some((below, CloseCall::PickVeryUncertain)) if gap.abs() < below * self.range => {
                side(Level::VeryUncertain)
            }
            _ => side(level),
        };
        (answer, first_wins)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use uupl_core::Outcome;

    #[test]
    fn close_calls_are_ties_or_level_4_and_share_the_noise_draws() {
        let base = || {
            SimulatedPerson::new(1.0, DEFAULT_LEVEL_CUTS, 5)
                .unwrap()
                .with_noise(0.05)
                .unwrap()
        };
        let mut tie = base()
            .with_close_calls(0.1, CloseCall::NoPreference)
            .unwrap();
        let mut pick = base()
            .with_close_calls(0.1, CloseCall::PickVeryUncertain)
            .unwrap();
        for (ra, rb) in [(0.0, 0.05), (0.3, 0.25), (0.0, 0.5), (0.9, 0.1)] {
            let ((t, ts), (p, ps)) = (tie.answer_and_side(ra, rb), pick.answer_and_side(ra, rb));
            let close = (ra - rb).abs() < 0.1;
            assert_eq!(t.outcome == Outcome::Tie, close);
            assert!(p.outcome != Outcome::Tie);
            assert_eq!(ts, ps);
            assert_eq!(ps, p.outcome == Outcome::First);
            if close {
                assert_eq!(p.level, Level::VeryUncertain);
            } else {
                assert_eq!(
                    (t.level, p.level),
                    (Level::VeryConfident, Level::VeryConfident)
                );
            }
        }
        for bad in [0.0, 1.0, f64::NAN] {
            assert!(base()
                .with_close_calls(bad, CloseCall::NoPreference)
                .is_err());
        }
    }

    #[test]
    fn levels_follow_cuts_and_noise_flips_close_calls() {
        let mut p = SimulatedPerson::new(2.0, DEFAULT_LEVEL_CUTS, 0).unwrap();
        assert_eq!(p.level_for(0.6), Level::VeryConfident);
        assert_eq!(p.level_for(-0.3), Level::Confident);
        assert_eq!(p.level_for(0.1), Level::Uncertain);
        assert_eq!(p.level_for(0.01), Level::VeryUncertain);
        assert!(
            p.answer(1.0, 0.0).outcome == Outcome::First
                && p.answer(0.0, 1.0).outcome == Outcome::Second
        );
        let mut noisy = SimulatedPerson::new(1.0, DEFAULT_LEVEL_CUTS, 1)
            .unwrap()
            .with_noise(0.05)
            .unwrap();
        let wins = (0..20_000)
            .filter(|_| noisy.answer(0.05, 0.0).outcome == Outcome::First)
            .count() as f64
            / 20_000.0;
        assert!((wins - normal::cdf(1.0)).abs() < 0.01, "{wins}");
        assert!(SimulatedPerson::new(0.0, DEFAULT_LEVEL_CUTS, 0).is_err());
        // the person's own scale per level: a level-1 gap of 0.3 with sigma 0.01 never
        // flips; a level-4 gap of 0.01 with sigma 0.05 flips with probability Phi(-0.2)
        let mut own = SimulatedPerson::new(1.0, DEFAULT_LEVEL_CUTS, 2)
            .unwrap()
            .with_level_noise([0.01, 0.02, 0.03, 0.05])
            .unwrap();
        assert!((0..2000).all(|_| own.answer(0.3, 0.0).outcome == Outcome::First));
        let flips = (0..20_000)
            .filter(|_| own.answer(0.01, 0.0).outcome == Outcome::Second)
            .count() as f64
            / 20_000.0;
        assert!((flips - normal::cdf(-0.2)).abs() < 0.01, "{flips}");
        assert!(SimulatedPerson::new(1.0, DEFAULT_LEVEL_CUTS, 0)
            .unwrap()
            .with_level_noise([0.1, 0.1, 0.0, 0.1])
            .is_err());
        assert!(SimulatedPerson::new(1.0, [0.1, 0.2, 0.3], 0).is_err());
    }
}
