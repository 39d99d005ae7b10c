//! Tabletop delivery (paper Sec. IV-C, Kinova task): carry a cup across the table
//! avoiding what the person considers important, slower where the model is unsure.
//!
//! - Map: the tabletop task's box `[-5, 5]^2` (a 1 m x 1 m table, [`METRES_PER_UNIT`])
//!   on its 101 x 101 grid; each grid point is the centre of an A* cell (cell size 0.1).
//! - Importance: the learned posterior mean, min-max normalised to `[0, 1]` over the grid
//!   (the GP's reward is only defined up to an affine map, so the true map is normalised
//!   the same way for evaluation).
//! - Cost: [`CostWeights`] (default length 1, importance 10), see [`astar`](super::astar).
//! - Speed: [`SpeedMap`] maps the unified standard deviation to a speed between a
//!   minimum and the normal speed.
//! - Regret: true cost of the planned path minus the true cost of the path planned on the
//!   true map (both under the same weights); 0 means the person's ideal path.

use nalgebra::Point2;

use super::astar::{CostGrid, CostWeights, GridPath};
use super::{Condition, Learned, RobotError, Session, Stopping};
use crate::methods::{run_trial, Method, PersonConfig};
use crate::models::{settings, Widths};
use crate::task::{Tabletop, Task};

/// Grid points per axis of the tabletop map.
pub const MAP_SIDE: usize = 101;
/// Size of one map unit: the task's `[-5, 5]^2` box is a 1 m x 1 m table.
pub const METRES_PER_UNIT: f64 = 0.1;
/// Default start of the cup (left edge of the table).
pub const DEFAULT_START: [f64; 2] = [-4.5, -4.5];
/// Default goal (the opposite corner).
pub const DEFAULT_GOAL: [f64; 2] = [4.5, 4.5];

/// Speed as a function of the unified standard deviation `s` relative to the prior's
/// `s0`: `v = normal - (normal - min) * clamp(s / s0, 0, 1)` — the normal speed where the
/// model is certain, the minimum where it knows nothing; non-increasing in `s`, always in
/// `[min, normal]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedMap {
    min: f64,
    normal: f64,
}

impl Default for SpeedMap {
    /// 0.05 to 0.20 m/s (a Kinova Gen 3 carrying a cup).
    fn default() -> Self {
        Self {
            min: 0.05,
            normal: 0.2,
        }
    }
}

impl SpeedMap {
    /// Needs `0 < min <= normal`, both finite.
    pub fn new(min: f64, normal: f64) -> Result<Self, RobotError> {
        if !(min > 0.0 && min.is_finite() && normal.is_finite() && min <= normal) {
            return Err(RobotError::Parameter {
                name: "speed",
                reason: format!("need 0 < min <= normal, got min {min}, normal {normal}"),
            });
        }
        Ok(Self { min, normal })
    }

    /// Minimum speed.
    #[must_use]
    pub fn min(&self) -> f64 {
        self.min
    }

    /// Normal speed.
    #[must_use]
    pub fn normal(&self) -> f64 {
        self.normal
    }

    /// Speed at standard deviation `std` with prior standard deviation `prior_std`
    /// (a NaN `std` gives the minimum speed: unknown means careful).
    #[must_use]
    pub fn speed(&self, std: f64, prior_std: f64) -> f64 {
        let r = if std.is_nan() || prior_std.is_nan() || prior_std <= 0.0 {
            1.0
        } else {
            (std / prior_std).clamp(0.0, 1.0)
        };
        (self.normal - (self.normal - self.min) * r).clamp(self.min, self.normal)
    }
}

/// Min-max normalisation to `[0, 1]` (all zeros for a constant map).
fn normalise(v: &[f64]) -> Vec<f64> {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi > lo {
        v.iter().map(|x| (x - lo) / (hi - lo)).collect()
    } else {
        vec![0.0; v.len()]
    }
}

/// The planning grid of the true tabletop importance, built once per process.
fn true_map() -> &'static CostGrid {
    static TRUE_MAP: std::sync::OnceLock<CostGrid> = std::sync::OnceLock::new();
    TRUE_MAP.get_or_init(|| {
        let values: Vec<f64> = Tabletop
            .grid()
            .chunks(2)
            .map(|p| Tabletop.reward(p))
            .collect();
        map_grid(&values).expect("the tabletop ground truth is a finite 101 x 101 map")
    })
}

/// The planning grid of a map given at the tabletop task's 101 x 101 grid points.
pub fn map_grid(importance: &[f64]) -> Result<CostGrid, RobotError> {
    if importance.len() != MAP_SIDE * MAP_SIDE {
        return Err(RobotError::Shape {
            what: "importance map",
            expected: MAP_SIDE * MAP_SIDE,
            got: importance.len(),
        });
    }
    if let Some(k) = importance.iter().position(|v| !v.is_finite()) {
        return Err(RobotError::BadValue {
            what: "importance map",
            index: k,
            value: importance[k],
        });
    }
    // The task grid is x-major (x outer); the cost grid is y outer.
    let n = MAP_SIDE;
    let norm = normalise(importance);
    let mut cost = vec![0.0; n * n];
    for ix in 0..n {
        for iy in 0..n {
            cost[iy * n + ix] = norm[ix * n + iy];
        }
    }
    let half = 0.05;
    CostGrid::new(
        n,
        n,
        [(-5.0 - half, 5.0 + half), (-5.0 - half, 5.0 + half)],
        cost,
    )
}

/// A planned delivery.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// The path on the learned map.
    pub path: GridPath,
    /// Speed at each path point.
    pub speed: Vec<f64>,
    /// Time to traverse the path at those speeds (s; one map unit is [`METRES_PER_UNIT`]).
    pub duration: f64,
    /// The path planned on the true map.
    pub optimal: GridPath,
    /// True cost of `path`.
    pub true_cost: f64,
    /// True cost of `optimal`.
    pub optimal_cost: f64,
    /// `true_cost - optimal_cost` (non-negative up to rounding, since A* is optimal).
    pub regret: f64,
}

/// Plans on the learned `mean` map (101 x 101, x-major as the task grid), scales the speed
/// by `std` (with `prior_std`; `None`: normal speed everywhere), and prices the path on
/// the true tabletop map.
pub fn plan_delivery(
    mean: &[f64],
    std: Option<(&[f64], &[f64])>,
    start: Point2<f64>,
    goal: Point2<f64>,
    weights: CostWeights,
    speed: SpeedMap,
) -> Result<Delivery, RobotError> {
    let learned = map_grid(mean)?;
    let truth = true_map();
    let path = learned.plan(start, goal, weights)?;
    let optimal = truth.plan(start, goal, weights)?;
    let at = |v: &[f64], (i, j): (usize, usize)| v[i * MAP_SIDE + j];
    let speeds: Vec<f64> = match std {
        Some((s, s0)) => {
            for (what, v) in [("std", s), ("prior_std", s0)] {
                if v.len() != MAP_SIDE * MAP_SIDE {
                    return Err(RobotError::Shape {
                        what,
                        expected: MAP_SIDE * MAP_SIDE,
                        got: v.len(),
                    });
                }
            }
            path.cells
                .iter()
                .map(|&c| speed.speed(at(s, c), at(s0, c)))
                .collect()
        }
        None => vec![speed.normal(); path.cells.len()],
    };
    let duration = path
        .points
        .windows(2)
        .zip(speeds.windows(2))
        .map(|(p, v)| METRES_PER_UNIT * (p[1] - p[0]).norm() * 2.0 / (v[0] + v[1]))
        .sum();
    let true_cost = truth.path_cost(&path.cells, weights)?;
    let optimal_cost = optimal.cost;
    Ok(Delivery {
        regret: true_cost - optimal_cost,
        path,
        speed: speeds,
        duration,
        optimal,
        true_cost,
        optimal_cost,
    })
}

/// Who learned the map for a delivery.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Learner {
    /// A user-study condition (NU / UU / CU).
    Condition(Condition),
    /// A method of the simulation study (its posterior mean; speed stays normal).
    Method(Method),
}

/// A delivery trial's result.
#[derive(Debug, Clone, PartialEq)]
pub struct DeliveryTrial {
    /// The planned delivery.
    pub delivery: Delivery,
    /// The learned importance map (posterior mean on the 101 x 101 grid, x-major).
    pub mean: Vec<f64>,
    /// The session details (conditions only; the study's methods report their mean).
    pub learned: Option<Learned>,
}

/// One delivery trial: a simulated person with `cuts` answers `queries` questions about
/// the tabletop map, the learner plans. A condition fits its kernel widths
/// ([`Widths::Fitted`]), or with `hand_tuned` uses the tabletop's hand-tuned settings and
/// the paper's queries (a study method brings its own). Deterministic for a seed.
pub fn delivery_trial(
    learner: Learner,
    cuts: [f64; 3],
    queries: usize,
    seed: u64,
    hand_tuned: bool,
) -> Result<DeliveryTrial, RobotError> {
    let task = Tabletop;
    let grid = task.grid();
    let start = Point2::new(DEFAULT_START[0], DEFAULT_START[1]);
    let goal = Point2::new(DEFAULT_GOAL[0], DEFAULT_GOAL[1]);
    let weights = CostWeights::default();
    match learner {
        Learner::Condition(condition) => {
            let s = settings(&task);
            let bounds = task.bounds();
            let reward = |x: &[f64]| task.reward(x);
            let learned = Session {
                condition,
                cuts,
                reward: &reward,
                reward_range: task.reward_range(),
                bounds: &bounds,
                widths: if hand_tuned {
                    Widths::HandTuned(s)
                } else {
                    Widths::Fitted
                },
                stopping: Stopping::Fixed(queries),
                seed,
            }
            .run(&grid)?;
            let d = plan_delivery(
                &learned.mean,
                Some((&learned.std, &learned.prior_std)),
                start,
                goal,
                weights,
                SpeedMap::default(),
            )?;
            Ok(DeliveryTrial {
                delivery: d,
                mean: learned.mean.clone(),
                learned: Some(learned),
            })
        }
        Learner::Method(m) => {
            let person = PersonConfig {
                cuts,
                ..Default::default()
            };
            let trial = run_trial(&task, m, person, queries, queries, &grid, seed)?;
            let d = plan_delivery(
                &trial.final_mean,
                None,
                start,
                goal,
                weights,
                SpeedMap::default(),
            )?;
            Ok(DeliveryTrial {
                delivery: d,
                mean: trial.final_mean,
                learned: None,
            })
        }
    }
}

/// One row of [`delivery_study`].
#[derive(Debug, Clone, PartialEq)]
pub struct DeliveryStudyRow {
    /// Index of the participant.
    pub participant: usize,
    /// The learner.
    pub learner: Learner,
    /// Seed of the session.
    pub seed: u64,
    /// Regret of the planned path.
    pub regret: f64,
    /// Traversal time at the uncertainty-scaled speed.
    pub duration: f64,
}

/// The paper's user study 2 with simulated participants: every participant, learner and
/// trial (`queries` answers each, at most [`MAX_TRIALS`](super::MAX_TRIALS) trials), in parallel; seeds
/// `seed + 1000 * participant + trial`.
pub fn delivery_study(
    participants: &[[f64; 3]],
    learners: &[Learner],
    queries: usize,
    trials: usize,
    seed: u64,
    hand_tuned: bool,
) -> Result<Vec<DeliveryStudyRow>, RobotError> {
    use rayon::prelude::*;
    super::check_trials(trials)?;
    let mut jobs = Vec::new();
    for p in 0..participants.len() {
        for &l in learners {
            for t in 0..trials as u64 {
                jobs.push((p, l, seed.wrapping_add(1000 * p as u64 + t)));
            }
        }
    }
    jobs.par_iter()
        .map(|&(p, learner, s)| {
            let d = delivery_trial(learner, participants[p], queries, s, hand_tuned)?.delivery;
            Ok(DeliveryStudyRow {
                participant: p,
                learner,
                seed: s,
                regret: d.regret,
                duration: d.duration,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::person::DEFAULT_LEVEL_CUTS;

    #[test]
    fn speed_is_monotone_and_bounded() {
        let m = SpeedMap::new(0.05, 0.2).unwrap();
        let mut last = f64::INFINITY;
        for k in 0..=300 {
            let s = k as f64 * 0.01;
            let v = m.speed(s, 1.5);
            assert!((0.05..=0.2).contains(&v));
            assert!(v <= last);
            last = v;
        }
        assert_eq!(m.speed(0.0, 1.0), 0.2);
        assert_eq!(m.speed(5.0, 1.0), 0.05);
        assert_eq!(m.speed(f64::NAN, 1.0), 0.05);
        assert!(SpeedMap::new(0.3, 0.2).is_err());
        assert!(SpeedMap::new(0.0, 0.2).is_err());
        assert!(SpeedMap::new(f64::NAN, 0.2).is_err());
    }

    #[test]
    fn the_true_map_has_zero_regret() {
        let truth: Vec<f64> = Tabletop
            .grid()
            .chunks(2)
            .map(|p| Tabletop.reward(p))
            .collect();
        let d = plan_delivery(
            &truth,
            None,
            Point2::new(-4.5, -4.5),
            Point2::new(4.5, 4.5),
            CostWeights::default(),
            SpeedMap::default(),
        )
        .unwrap();
        assert!(d.regret.abs() < 1e-9, "{}", d.regret);
        // The importance term makes the optimal path longer than the straight diagonal.
        let straight = 9.0 * 2f64.sqrt();
        assert!(d.optimal_cost > straight);
        // Inverting the map gives a worse path under the true cost.
        let inverted: Vec<f64> = truth.iter().map(|v| -v).collect();
        let bad = plan_delivery(
            &inverted,
            None,
            Point2::new(-4.5, -4.5),
            Point2::new(4.5, 4.5),
            CostWeights::default(),
            SpeedMap::default(),
        )
        .unwrap();
        assert!(bad.regret > 0.1, "{}", bad.regret);
    }

    #[test]
    fn map_and_speed_use_the_task_grid_orientation() {
        // An asymmetric map: importance grows with x only (the task grid is x-major).
        let g = Tabletop.grid();
        let v: Vec<f64> = g.chunks(2).map(|p| p[0] + 5.0).collect();
        let m = map_grid(&v).unwrap();
        for &(ix, iy) in &[(0, 0), (100, 0), (3, 97), (60, 20)] {
            assert!((m.cost(ix, iy) - ix as f64 / 100.0).abs() < 1e-12);
            let c = m.centre(ix, iy);
            let k = ix * MAP_SIDE + iy;
            assert!((c.x - g[2 * k]).abs() < 1e-9 && (c.y - g[2 * k + 1]).abs() < 1e-9);
        }
        // Planning from the low-x edge to the low-x corner never leaves the cheap side.
        let d = plan_delivery(
            &v,
            None,
            Point2::new(-4.5, -4.5),
            Point2::new(-4.5, 4.5),
            CostWeights::default(),
            SpeedMap::default(),
        )
        .unwrap();
        assert!(
            d.path.points.iter().all(|p| p.x <= -4.45),
            "{:?}",
            d.path.points
        );
        // Speed from a std that varies along x only: slow at high x.
        let prior = vec![1.0; MAP_SIDE * MAP_SIDE];
        let std: Vec<f64> = g.chunks(2).map(|p| (p[0] + 5.0) / 10.0).collect();
        let d = plan_delivery(
            &vec![0.0; MAP_SIDE * MAP_SIDE],
            Some((&std, &prior)),
            Point2::new(-4.5, 0.0),
            Point2::new(4.5, 0.0),
            CostWeights::default(),
            SpeedMap::default(),
        )
        .unwrap();
        let (first, last) = (d.speed[0], d.speed[d.speed.len() - 1]);
        assert!((first - (0.2 - 0.15 * 0.05)).abs() < 1e-9, "{first}");
        assert!((last - (0.2 - 0.15 * 0.95)).abs() < 1e-9, "{last}");
    }

    #[test]
    fn bad_maps_and_points_are_errors() {
        let w = CostWeights::default();
        let s = SpeedMap::default();
        let ok = vec![0.0; MAP_SIDE * MAP_SIDE];
        let p = Point2::new(0.0, 0.0);
        assert!(matches!(
            plan_delivery(&ok[1..], None, p, p, w, s),
            Err(RobotError::Shape { .. })
        ));
        let mut nan = ok.clone();
        nan[7] = f64::NAN;
        assert!(matches!(
            plan_delivery(&nan, None, p, p, w, s),
            Err(RobotError::BadValue { index: 7, .. })
        ));
        assert!(matches!(
            plan_delivery(&ok, None, Point2::new(9.0, 0.0), p, w, s),
            Err(RobotError::OutsideMap { what: "start", .. })
        ));
    }

    #[test]
    fn delivery_trials_are_deterministic_and_learn() {
        let run = || {
            delivery_trial(
                Learner::Condition(Condition::Cu),
                DEFAULT_LEVEL_CUTS,
                20,
                1,
                false,
            )
            .unwrap()
        };
        let (ta, tb) = (run(), run());
        assert_eq!(ta, tb);
        let a = ta.delivery;
        let la = ta.learned.unwrap();
        assert_eq!(la.answers, 20);
        // Speeds follow the unified std along the path and stay in bounds.
        assert!(a.speed.iter().all(|v| (0.05..=0.2).contains(v)));
        // A learned map beats knowing nothing (a flat map: the straight diagonal).
        let flat = plan_delivery(
            &vec![0.0; MAP_SIDE * MAP_SIDE],
            None,
            Point2::new(DEFAULT_START[0], DEFAULT_START[1]),
            Point2::new(DEFAULT_GOAL[0], DEFAULT_GOAL[1]),
            CostWeights::default(),
            SpeedMap::default(),
        )
        .unwrap();
        assert!(a.regret < flat.regret, "{} {}", a.regret, flat.regret);
    }
}
