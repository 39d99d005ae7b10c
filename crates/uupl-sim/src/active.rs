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
    QueryOptions, Result, UuplError,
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

/// One active-learning run in a box or in the model's typed space.
///
/// Where the queries come from:
///
/// - a model in a box (no [`Space`](uupl_core::Space)) is asked for pairs in the loop's
///   bounds ([`ActiveLoop::new`]) or, for a loop without bounds
///   ([`ActiveLoop::in_model`]), in the model's own bounds;
/// - a model with a space is always asked for pairs of points of its space (its lattice
///   and choices; nothing is rounded): the loop's bounds, if it has any, must have one
///   row per feature of the space (so a loop built for the wrong model is refused, with
///   [`UuplError::DimensionMismatch`]) and their values are not used.
///
/// ```
/// use uupl_core::{Feature, Level, PreferenceModel, Space};
/// use uupl_sim::active::{ActiveLoop, QueryPolicy};
///
/// let space = Space::new(vec![
///     Feature::continuous("speed", 0.2, 1.5),
///     Feature::binary("gaze"),
///     Feature::categorical("voice", &["calm", "cheerful", "neutral"]),
/// ])?;
/// let mut model = PreferenceModel::default_in(space.clone())?;
/// let run = ActiveLoop::in_model(QueryPolicy::Library, 7);
/// let (a, b) = run.propose(&mut model, 1)?;
/// space.check("a", &a)?;
/// space.check("b", &b)?;
/// ActiveLoop::record(&mut model, &a, &b, uupl_core::Answer::first(Level::Confident))?;
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy)]
pub struct ActiveLoop<'b> {
    bounds: Option<&'b [(f64, f64)]>,
    policy: QueryPolicy,
    seed: u64,
}

impl<'b> ActiveLoop<'b> {
    /// A run in `bounds` (one `(lo, hi)` per dimension) with `policy`, seeded by `seed`
    /// ([`query_seed`]). A model with a space is asked for points of its space instead
    /// (the bounds must have its dimension; see [`ActiveLoop`]).
    #[must_use]
    pub fn new(bounds: &'b [(f64, f64)], policy: QueryPolicy, seed: u64) -> Self {
        Self {
            bounds: Some(bounds),
            policy,
            seed,
        }
    }

    /// A run without bounds of its own: the model's space when it has one, else the
    /// model's own bounds (a model with neither is refused when asked for a pair).
    #[must_use]
    pub fn in_model(policy: QueryPolicy, seed: u64) -> ActiveLoop<'static> {
        ActiveLoop {
            bounds: None,
            policy,
            seed,
        }
    }

    /// The loop's own bounds, if it was built with some.
    #[must_use]
    pub fn bounds(&self) -> Option<&'b [(f64, f64)]> {
        self.bounds
    }

    /// The box to pass to [`PreferenceModel::next_query_for`] for `model`: none for a
    /// model with a space (after checking the loop's bounds have its dimension), else the
    /// loop's bounds.
    fn query_box<K: Kernel>(&self, model: &PreferenceModel<K>) -> Result<Option<&'b [(f64, f64)]>> {
        match (model.space(), self.bounds) {
            (Some(space), Some(b)) if b.len() != space.dim() => Err(UuplError::DimensionMismatch {
                what: "the loop's bounds (one row per feature of the model's space)",
                expected: space.dim(),
                got: b.len(),
            }),
            (Some(_), _) => Ok(None),
            (None, b) => Ok(b),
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
        let bounds = self.query_box(model)?;
        let goal = self.prepare(model)?;
        model.next_query_for(goal, bounds, query_seed(self.seed, q))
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
        let bounds = self.query_box(model)?;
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
            let (a, b) = model.next_query_for(goal, bounds, query_seed(self.seed, q))?;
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

    /// A space of every kind of feature.
    fn every_kind() -> uupl_core::Space {
        use uupl_core::Feature;
        uupl_core::Space::new(vec![
            Feature::continuous("speed", 0.2, 1.5),
            Feature::integer("repeats", 1, 4),
            Feature::binary("gaze"),
            Feature::ordinal("size", &["small", "medium", "large"]),
            Feature::categorical("voice", &["calm", "cheerful", "neutral"]),
        ])
        .unwrap()
    }

    /// A utility on [`every_kind`]'s coordinates with its best at speed 0.8, 3 repeats,
    /// gaze on, size large and the cheerful voice.
    fn typed_utility(x: &[f64]) -> f64 {
        let voice = [0.0, 1.0, 0.3][x[4] as usize];
        -(x[0] - 0.8).powi(2) - 0.2 * (x[1] - 3.0).abs() + 0.8 * x[2] + 0.3 * x[3] + voice
    }

    /// Checks every query of the loop is a point of the space (ints whole, choices in
    /// range) and collects them.
    struct Valid<'s>(&'s uupl_core::Space, Vec<Vec<f64>>);
    impl Answerer for Valid<'_> {
        fn answer(&mut self, a: &[f64], b: &[f64]) -> Result<Answer> {
            for x in [a, b] {
                self.0.check("a query", x)?;
                assert_eq!(x[1].fract(), 0.0, "integer feature {x:?}");
                assert!(x[2] == 0.0 || x[2] == 1.0, "binary feature {x:?}");
                assert!([0.0, 1.0, 2.0].contains(&x[3]) && [0.0, 1.0, 2.0].contains(&x[4]));
                self.1.push(x.to_vec());
            }
            let level = uupl_core::Level::Confident;
            Ok(if typed_utility(a) >= typed_utility(b) {
                Answer::first(level)
            } else {
                Answer::second(level)
            })
        }
    }

    fn typed_run(policy: QueryPolicy, run: ActiveLoop<'_>, n: usize) -> (Vec<Vec<f64>>, String) {
        let space = every_kind();
        let mut model = PreferenceModel::default_in(space.clone()).unwrap();
        let mut answerer = Valid(&space, Vec::new());
        let asked = run
            .run(&mut model, &StopRule::After(n), &mut answerer, &mut ())
            .unwrap();
        assert_eq!((asked, model.len()), (n, n), "{policy:?}");
        (answerer.1, model.to_json())
    }

    #[test]
    fn a_typed_model_is_asked_only_points_of_its_space() {
        // bounds with the space's dimension are accepted and not used: the same queries
        // as a loop without bounds
        let any_box = [(0.0, 1.0); 5];
        for policy in [QueryPolicy::Library, QueryPolicy::Paper] {
            let (queries, json) = typed_run(policy, ActiveLoop::in_model(policy, 2), 14);
            let (same, same_json) = typed_run(policy, ActiveLoop::new(&any_box, policy, 2), 14);
            assert_eq!((queries.len(), &queries), (28, &same));
            assert_eq!(json, same_json);
            let (other, _) = typed_run(policy, ActiveLoop::in_model(policy, 3), 14);
            assert_ne!(queries, other);
            // the active queries (after the random ones) use the choices, not one value
            let voices: std::collections::BTreeSet<u64> =
                queries.iter().map(|x| x[4] as u64).collect();
            assert!(voices.len() > 1, "{policy:?}: {voices:?}");
        }
    }

    #[test]
    fn propose_steps_through_the_typed_run() {
        let space = every_kind();
        let run = ActiveLoop::in_model(QueryPolicy::Library, 9);
        let (whole, json) = typed_run(QueryPolicy::Library, run, 12);
        let mut model = PreferenceModel::default_in(space).unwrap();
        let mut asked = Vec::new();
        for q in 1..=12 {
            let (a, b) = run.propose(&mut model, q).unwrap();
            let level = uupl_core::Level::Confident;
            let ans = if typed_utility(&a) >= typed_utility(&b) {
                Answer::first(level)
            } else {
                Answer::second(level)
            };
            ActiveLoop::record(&mut model, &a, &b, ans).unwrap();
            asked.extend([a, b]);
        }
        assert_eq!(asked, whole);
        assert_eq!(model.to_json(), json);
    }

    #[test]
    fn a_loop_for_another_dimension_is_refused_naming_the_bounds() {
        let mut model = PreferenceModel::default_in(every_kind()).unwrap();
        let two = [(0.0, 1.0); 2];
        let err = ActiveLoop::new(&two, QueryPolicy::Library, 0)
            .propose(&mut model, 1)
            .unwrap_err();
        assert!(
            matches!(
                err,
                UuplError::DimensionMismatch {
                    expected: 5,
                    got: 2,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("the loop's bounds"), "{err}");
        let mut stop_early = Valid(&every_kind(), Vec::new());
        let err = ActiveLoop::new(&two, QueryPolicy::Paper, 0)
            .run(&mut model, &StopRule::After(3), &mut stop_early, &mut ())
            .unwrap_err();
        assert!(matches!(err, UuplError::DimensionMismatch { .. }), "{err}");
        // nothing was asked or added, and the policy was not applied
        assert_eq!((model.len(), stop_early.1.len()), (0, 0));
    }

    #[test]
    fn a_loop_without_bounds_uses_a_box_models_own_bounds() {
        let task = Tabletop;
        let bounds = task.bounds();
        let mut own = PreferenceModel::default_for(&bounds).unwrap();
        let mut given = own.clone();
        for q in 1..=3 {
            let a = ActiveLoop::in_model(QueryPolicy::Library, 1)
                .propose(&mut own, q)
                .unwrap();
            let b = ActiveLoop::new(&bounds, QueryPolicy::Library, 1)
                .propose(&mut given, q)
                .unwrap();
            assert_eq!(a, b);
            let ans = Answer::first(uupl_core::Level::Confident);
            ActiveLoop::record(&mut own, &a.0, &a.1, ans).unwrap();
            ActiveLoop::record(&mut given, &b.0, &b.1, ans).unwrap();
        }
        // a model with neither bounds nor a space has nowhere to ask
        let mut bare = PreferenceModel::new(
            uupl_core::Rbf::from_gamma(0.5).unwrap(),
            uupl_core::UncertaintyLevels::constant(1.0).unwrap(),
        );
        assert!(ActiveLoop::in_model(QueryPolicy::Library, 0)
            .propose(&mut bare, 1)
            .is_err());
    }
}
