//! The paper's two robot experiments (Sec. IV-C) in simulation.
//!
//! - [`delivery`]: the tabletop delivery (Kinova Gen 3 carrying a cup): A* over the learned
//!   importance map ([`astar`]), speed scaled down where the unified variance is high, and
//!   the regret against the path planned on the true map.
//! - [`apple`]: the apple pick-and-place (Stretch 2) in a rapier3d scene: trajectories from
//!   three parameters, rollouts that measure time, contact impulses with the plants, the
//!   clearance from the rack (parry3d distance), tipping and getting stuck; preference
//!   learning over the three parameters with the paper's adaptive query rule.
//!
//! Both learn with the conditions of the user studies ([`Condition`]) through
//! [`Session`], which works with any reward function of the features and runs the
//! project's one loop ([`crate::active::ActiveLoop`]).

pub mod apple;
pub mod astar;
pub mod delivery;

use uupl_core::{AdaptiveStop, Kernel, LevelDesign, Points, PreferenceModel, UuplError};

use crate::active::{ActiveLoop, PersonAnswerer, QueryPolicy, StopRule};
use crate::models::{calibrate_participant, pinned_at_centre, Widths};
use crate::person::SimulatedPerson;

/// What can go wrong in the robot tasks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// A grid with no cells.
    #[error("the grid has no cells ({nx} x {ny})")]
    EmptyGrid {
        /// Columns.
        nx: usize,
        /// Rows.
        ny: usize,
    },
    /// A box whose bounds are not finite or not increasing.
    #[error("bounds of axis {axis} must be finite with lo < hi and a finite width, got ({lo:?}, {hi:?})")]
    InvalidBounds {
        /// The axis.
        axis: usize,
        /// Lower bound.
        lo: f64,
        /// Upper bound.
        hi: f64,
    },
    /// An array of the wrong length.
    #[error("{what} has {got} values, expected {expected}")]
    Shape {
        /// Which array.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A NaN or negative value where a cost or number is needed.
    #[error("{what}[{index}] = {value:?} is not allowed (NaN or negative)")]
    BadValue {
        /// Which array.
        what: &'static str,
        /// Position of the value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A start or goal outside the map.
    #[error("{what} ({x:?}, {y:?}) is outside the map {bounds:?}")]
    OutsideMap {
        /// `start` or `goal`.
        what: &'static str,
        /// x.
        x: f64,
        /// y.
        y: f64,
        /// The map's box.
        bounds: [(f64, f64); 2],
    },
    /// A start or goal on an obstacle.
    #[error("{what} lies on an obstacle cell {cell:?}")]
    Blocked {
        /// `start` or `goal`.
        what: &'static str,
        /// The cell.
        cell: (usize, usize),
    },
    /// No path exists.
    #[error("the goal cell {goal:?} cannot be reached from the start cell {start:?}")]
    Unreachable {
        /// Start cell.
        start: (usize, usize),
        /// Goal cell.
        goal: (usize, usize),
    },
    /// Two consecutive path cells that are not neighbours.
    #[error("cells {a:?} and {b:?} are not neighbours on the grid")]
    NotNeighbours {
        /// First cell.
        a: (usize, usize),
        /// Second cell.
        b: (usize, usize),
    },
    /// A parameter out of its range.
    #[error("invalid {name}: {reason}")]
    Parameter {
        /// Which parameter.
        name: &'static str,
        /// Why.
        reason: String,
    },
    /// An error of the preference model.
    #[error(transparent)]
    Model(#[from] UuplError),
}

/// The three conditions of the paper's user studies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Condition {
    /// No uncertainty (NU): Bıyık et al.'s method (Baseline 3: kernel pinned at the box
    /// centre, information-gain queries, one likelihood scale, no GMM).
    Nu,
    /// Uncalibrated uncertainty (UU): UUPL with the designed levels.
    Uu,
    /// Calibrated uncertainty (CU): UUPL with the person's levels from Algorithm 1.
    Cu,
}

impl Condition {
    /// All three, in the paper's order.
    pub const ALL: [Condition; 3] = [Condition::Nu, Condition::Uu, Condition::Cu];

    /// `nu`, `uu` or `cu`.
    #[must_use]
    pub fn key(&self) -> &'static str {
        match self {
            Condition::Nu => "nu",
            Condition::Uu => "uu",
            Condition::Cu => "cu",
        }
    }

    /// The condition with this key.
    #[must_use]
    pub fn by_key(key: &str) -> Option<Condition> {
        Self::ALL.into_iter().find(|c| c.key() == key)
    }
}

/// Most trials per participant in a study (session seeds are `seed + 1000 p + t`).
pub const MAX_TRIALS: usize = 1000;

fn check_trials(trials: usize) -> Result<(), RobotError> {
    if trials == 0 || trials > MAX_TRIALS {
        return Err(RobotError::Parameter {
            name: "trials",
            reason: format!("need 1..={MAX_TRIALS}, got {trials}"),
        });
    }
    Ok(())
}

/// How many answers to ask.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stopping {
    /// Exactly this many.
    Fixed(usize),
    /// The paper's adaptive rule.
    Adaptive(AdaptiveStop),
}

/// A simulated learning session.
#[derive(Clone, Copy)]
pub struct Session<'a> {
    /// The condition.
    pub condition: Condition,
    /// The person's level cuts (see [`SimulatedPerson`]).
    pub cuts: [f64; 3],
    /// The person's reward of a feature vector.
    pub reward: &'a (dyn Fn(&[f64]) -> f64 + Sync),
    /// Range of the reward (for the person's levels).
    pub reward_range: f64,
    /// The feature box.
    pub bounds: &'a [(f64, f64)],
    /// Where the kernel widths come from: fitted (the default of the tools; the library's
    /// queries) or hand-tuned (the paper's queries).
    pub widths: Widths,
    /// When to stop.
    pub stopping: Stopping,
    /// Seed of the queries and the person.
    pub seed: u64,
}

/// What a session learned, evaluated at given points.
#[derive(Debug, Clone, PartialEq)]
pub struct Learned {
    /// Posterior mean at the evaluation points.
    pub mean: Vec<f64>,
    /// Unified standard deviation at the evaluation points (raw for NU, which has no GMM).
    pub std: Vec<f64>,
    /// Prior standard deviation `sqrt(k(x, x))` at the evaluation points.
    pub prior_std: Vec<f64>,
    /// Answers asked.
    pub answers: usize,
    /// Relative drop of the mean unified variance over the probe points after the last
    /// answer.
    pub variance_drop: f64,
}

impl Session<'_> {
    /// Runs the session and evaluates the model at `eval` (points of the box's dimension,
    /// row-major). Deterministic for a seed.
    pub fn run(&self, eval: &[f64]) -> Result<Learned, RobotError> {
        let (parts, policy) = self.widths.parts(self.bounds, &LevelDesign::rising())?;
        let levels = match self.condition {
            Condition::Nu => {
                let pinned = pinned_at_centre(parts.kernel, self.bounds)?;
                let model = PreferenceModel::new(pinned, parts.flat).with_gmm(None)?;
                return self.drive(model, policy, eval);
            }
            Condition::Uu => parts.designed,
            // Algorithm 1 runs on the thermal calibration function with its kernel; what
            // carries over to this task is the calibrated fractions of `d_max`, turned
            // into scales on this task's kernel (as UU's designed levels are)
            Condition::Cu => {
                parts.calibrated(&calibrate_participant(self.cuts, self.seed ^ 0xCA11_B8A7E)?)?
            }
        };
        let model = PreferenceModel::new(parts.kernel, levels).with_gmm(parts.gmm)?;
        self.drive(model, policy, eval)
    }

    /// Prepares `model` for the session's widths, learns asking by `policy`, and
    /// evaluates it at `eval`.
    fn drive<K: Kernel>(
        &self,
        model: PreferenceModel<K>,
        policy: QueryPolicy,
        eval: &[f64],
    ) -> Result<Learned, RobotError> {
        let mut model = self.widths.prepare(model, self.bounds)?;
        let d = self.bounds.len();
        let eval_pts = Points::named("eval", eval, d)?;
        let person = SimulatedPerson::new(self.reward_range, self.cuts, self.seed)?;
        let mut answerer = PersonAnswerer::new(person, self.reward);
        let probe = AdaptiveStop::probe_box(self.bounds, 512, self.seed ^ 0x9B0B)?;
        let probe = Points::new(&probe, d)?;
        let stop = match self.stopping {
            Stopping::Fixed(n) => StopRule::After(n),
            Stopping::Adaptive(rule) => StopRule::Adaptive { rule, probe },
        };
        ActiveLoop::new(self.bounds, policy, self.seed).run(
            &mut model,
            &stop,
            &mut answerer,
            &mut (),
        )?;
        let drop = AdaptiveStop::variance_drop(&model, probe)?;
        let p = model.predict(eval_pts)?;
        let prior_std = (0..eval_pts.len())
            .map(|i| model.kernel().eval(eval_pts.row(i), eval_pts.row(i)).sqrt())
            .collect();
        Ok(Learned {
            std: p
                .unified_variance()
                .iter()
                .map(|v| v.max(0.0).sqrt())
                .collect(),
            mean: p.mean,
            prior_std,
            answers: model.len(),
            variance_drop: drop,
        })
    }
}
