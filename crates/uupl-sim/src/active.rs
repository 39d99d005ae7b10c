//! The one active-learning loop: ask the model for a pair, let someone answer, add the
//! answer, show the model to an observer, until a stopping rule says enough.
//!
//! The simulation study ([`crate::study`]), the robot sessions (`crate::robot`), the Rust
//! examples and Python's `uupl demo` (through the bindings) all run [`ActiveLoop::run`],
//! with one seed rule ([`query_seed`]), so the same model, answerer and seed give the same
//! answers everywhere.
//!
//! ```
//! use uupl_core::PreferenceModel;
//! use uupl_sim::active::{ActiveLoop, PersonAnswerer, QueryPolicy, StopRule};
//! use uupl_sim::{SimulatedPerson, Tabletop, Task, DEFAULT_LEVEL_CUTS};
//!
//! let task = Tabletop;
//! let bounds = task.bounds();
//! let mut model = PreferenceModel::default_for(&bounds)?;
//! let reward = |x: &[f64]| task.reward(x);
//! let person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, 0)?;
//! let mut answerer = PersonAnswerer::new(person, &reward);
//! let run = ActiveLoop::new(&bounds, QueryPolicy::Library, 0);
//! let asked = run.run(&mut model, &StopRule::After(5), &mut answerer, &mut ())?;
//! assert_eq!((asked, model.len()), (5, 5));
//! # Ok::<(), uupl_core::UuplError>(())
//! ```

use uupl_core::{
    AcquisitionScale, AdaptiveStop, Answer, Kernel, Points, PreferenceModel, QueryGoal,
    QueryOptions, Result,
};

use crate::person::SimulatedPerson;

/// The seed of the `q`-th query (`q = 1, 2, ...`) of a run seeded with `seed`: the one
/// seed rule of every loop.
#[must_use]
pub fn query_seed(seed: u64, q: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(q as u64)
}

/// Who answers a query.
pub trait Answerer {
    /// The answer to "`a` or `b`?" ([`Answer`]: `a` or `b` preferred, or, where the
    /// model's likelihood allows it, no preference; and the confidence level).
    fn answer(&mut self, a: &[f64], b: &[f64]) -> Result<Answer>;
}

/// A simulated person answering about a reward function.
pub struct PersonAnswerer<'r> {
    person: SimulatedPerson,
    reward: &'r (dyn Fn(&[f64]) -> f64 + Sync),
}

impl<'r> PersonAnswerer<'r> {
    /// `person` answering about `reward`.
    pub fn new(person: SimulatedPerson, reward: &'r (dyn Fn(&[f64]) -> f64 + Sync)) -> Self {
        Self { person, reward }
    }

    /// The person, with the state its answers left (its noise draws).
    #[must_use]
    pub fn into_person(self) -> SimulatedPerson {
        self.person
    }
}

impl Answerer for PersonAnswerer<'_> {
    fn answer(&mut self, a: &[f64], b: &[f64]) -> Result<Answer> {
        Ok(self.person.answer((self.reward)(a), (self.reward)(b)))
    }
}

/// Sees the model after every answer.
pub trait Observer<K: Kernel> {
    /// Called with the number of answers so far and the model that holds them.
    fn after_answer(&mut self, answers: usize, model: &PreferenceModel<K>) -> Result<()>;
}

/// No observer.
impl<K: Kernel> Observer<K> for () {
    fn after_answer(&mut self, _: usize, _: &PreferenceModel<K>) -> Result<()> {
        Ok(())
    }
}

/// How the queries are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QueryPolicy {
    /// The model's own settings: its [`QueryOptions`] (by default 10 random pairs, then
    /// [`QueryGoal::Learn`]) and acquisition scale.
    Library,
    /// The paper's: information gain (Eq. 15-18) with the median `u` of the answers so
    /// far, active from the first query.
    Paper,
}

/// When to stop asking.
#[derive(Debug, Clone, Copy)]
pub enum StopRule<'p> {
    /// After exactly this many answers.
    After(usize),
    /// The paper's adaptive rule on the mean unified variance at `probe`.
    Adaptive {
        /// The rule.
        rule: AdaptiveStop,
        /// The probe points.
        probe: Points<'p>,
    },
}

/// One active-learning run in a box.
#[derive(Debug, Clone, Copy)]
pub struct ActiveLoop<'b> {
    bounds: &'b [(f64, f64)],
    policy: QueryPolicy,
    seed: u64,
}

impl<'b> ActiveLoop<'b> {
    /// A run in `bounds` (one `(lo, hi)` per dimension) with `policy`, seeded by `seed`
    /// ([`query_seed`]).
    #[must_use]
    pub fn new(bounds: &'b [(f64, f64)], policy: QueryPolicy, seed: u64) -> Self {
        Self {
            bounds,
            policy,
            seed,
        }
    }

    /// Applies the policy to `model` (for [`QueryPolicy::Paper`], its acquisition scale
    /// and initial random pairs; idempotent) and returns the query goal.
    fn prepare<K: Kernel>(&self, model: &mut PreferenceModel<K>) -> Result<QueryGoal> {
        Ok(match self.policy {
            QueryPolicy::Paper => {
                model.set_acquisition(AcquisitionScale::MedianOfAnswers)?;
                model.set_query_options(QueryOptions {
                    initial_random: 0,
                    ..model.query_options()
                })?;
                QueryGoal::InformationGain
            }
            QueryPolicy::Library => model.query_options().goal,
        })
    }

    /// One step of the loop for callers that get answers on their own schedule (a web
    /// session, a robot waiting for a person): the `q`-th query (`q = 1, 2, ...`) under
    /// the policy and the seed rule, exactly the pair [`run`](Self::run) asks at step
    /// `q` of a run that started on the same model. Record the answer with
    /// [`record`](Self::record).
    pub fn propose<K: Kernel>(
        &self,
        model: &mut PreferenceModel<K>,
        q: usize,
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let goal = self.prepare(model)?;
        model.next_query_for(goal, Some(self.bounds), query_seed(self.seed, q))
    }

    /// Adds `answer` about the pair `(a, b)` ([`PreferenceModel::add_answer`]).
    pub fn record<K: Kernel>(
        model: &mut PreferenceModel<K>,
        a: &[f64],
        b: &[f64],
        answer: Answer,
    ) -> Result<()> {
        model.add_answer(a, b, answer).map(|_| ())
    }

    /// Runs the loop on `model` until `stop`: each step asks `model` for a pair under the
    /// policy, gets the answer from `answerer`, adds it, and shows the model to
    /// `observer`. Returns the number of answers added. [`QueryPolicy::Paper`] changes
    /// the model's acquisition scale and initial random pairs first.
    pub fn run<K: Kernel, A: Answerer, O: Observer<K>>(
        &self,
        model: &mut PreferenceModel<K>,
        stop: &StopRule<'_>,
        answerer: &mut A,
        observer: &mut O,
    ) -> Result<usize> {
        let goal = self.prepare(model)?;
        let cap = match stop {
            StopRule::After(n) => *n,
            StopRule::Adaptive { rule, .. } => rule.max_queries(),
        };
        let mut drop = 0.0;
        let mut asked = 0;
        while asked < cap {
            if let StopRule::Adaptive { rule, probe } = stop {
                if rule.is_check_point(asked) {
                    drop = AdaptiveStop::variance_drop(model, *probe)?;
                }
                if !rule.should_ask_more(asked, drop) {
                    break;
                }
            }
            let q = asked + 1;
            let (a, b) = model.next_query_for(goal, Some(self.bounds), query_seed(self.seed, q))?;
            let answer = answerer.answer(&a, &b)?;
            Self::record(model, &a, &b, answer)?;
            asked = q;
            observer.after_answer(asked, model)?;
        }
        Ok(asked)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::{Tabletop, Task};
    use crate::DEFAULT_LEVEL_CUTS;

    struct Count(Vec<usize>);
    impl<K: Kernel> Observer<K> for Count {
        fn after_answer(&mut self, answers: usize, model: &PreferenceModel<K>) -> Result<()> {
            assert_eq!(answers, model.len());
            self.0.push(answers);
            Ok(())
        }
    }

    fn run_once(policy: QueryPolicy, seed: u64) -> (PreferenceModel, Vec<usize>) {
        let task = Tabletop;
        let bounds = task.bounds();
        let reward = |x: &[f64]| task.reward(x);
        let person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, seed).unwrap();
        let mut answerer = PersonAnswerer::new(person, &reward);
        let mut model = PreferenceModel::default_for(&bounds).unwrap();
        let mut seen = Count(Vec::new());
        let n = ActiveLoop::new(&bounds, policy, seed)
            .run(&mut model, &StopRule::After(12), &mut answerer, &mut seen)
            .unwrap();
        assert_eq!(n, 12);
        (model, seen.0)
    }

    #[test]
    fn the_loop_is_deterministic_and_shows_every_answer() {
        for policy in [QueryPolicy::Library, QueryPolicy::Paper] {
            let (m1, seen) = run_once(policy, 3);
            let (m2, _) = run_once(policy, 3);
            assert_eq!(seen, (1..=12).collect::<Vec<_>>());
            assert_eq!(m1.points().as_slice(), m2.points().as_slice());
            let (m3, _) = run_once(policy, 4);
            assert_ne!(m1.points().as_slice(), m3.points().as_slice());
        }
    }

    #[test]
    fn propose_and_record_step_through_the_same_run() {
        let task = Tabletop;
        let bounds = task.bounds();
        let reward = |x: &[f64]| task.reward(x);
        for policy in [QueryPolicy::Library, QueryPolicy::Paper] {
            let (whole, _) = run_once(policy, 5);
            let run = ActiveLoop::new(&bounds, policy, 5);
            let mut person =
                SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, 5).unwrap();
            let mut model = PreferenceModel::default_for(&bounds).unwrap();
            for q in 1..=12 {
                let (a, b) = run.propose(&mut model, q).unwrap();
                let ans = person.answer(reward(&a), reward(&b));
                ActiveLoop::record(&mut model, &a, &b, ans).unwrap();
            }
            assert_eq!(model.points().as_slice(), whole.points().as_slice());
            assert_eq!(model.to_json(), whole.to_json());
        }
    }

    /// The answers the loop adds under an adaptive rule with `threshold` (4 first, checks
    /// every 2, at most 9).
    fn answers_with_threshold(threshold: f64) -> usize {
        let task = Tabletop;
        let bounds = task.bounds();
        let reward = |x: &[f64]| task.reward(x);
        let person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, 1).unwrap();
        let mut answerer = PersonAnswerer::new(person, &reward);
        let probe = AdaptiveStop::probe_box(&bounds, 64, 1).unwrap();
        let stop = StopRule::Adaptive {
            rule: AdaptiveStop::new(4, 2, threshold, 9).unwrap(),
            probe: Points::new(&probe, 2).unwrap(),
        };
        let mut model = PreferenceModel::default_for(&bounds).unwrap();
        ActiveLoop::new(&bounds, QueryPolicy::Paper, 1)
            .run(&mut model, &stop, &mut answerer, &mut ())
            .unwrap()
    }

    #[test]
    fn the_adaptive_rule_stops_the_loop() {
        // a threshold no model reaches: the rule asks its maximum
        assert_eq!(answers_with_threshold(0.999_999), 9);
        // a threshold every model reaches at its first check: it stops there
        assert_eq!(answers_with_threshold(1e-9), 4);
    }
}
