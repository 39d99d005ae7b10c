//! `uupl.robot`: the tabletop delivery and the apple pick-and-place tasks.

use numpy::{PyArray1, PyArray2};
use pyo3::prelude::*;

use crate::convert::{Count, Cuts, Real, Seed};
use pyo3::types::PyDict;
use uupl_sim::robot::apple::{self, Outcome, Trajectory, TruthTable};
use uupl_sim::robot::astar::{CostGrid, CostWeights, GridPath};
use uupl_sim::robot::delivery::{self, Learner, SpeedMap};
use uupl_sim::robot::{Condition, RobotError};

use crate::convert;
use crate::errors::{detached, guarded, invalid, to_py};

/// Robot errors become `InvalidInputError` (a `ValueError`), model errors keep their class.
fn err(e: RobotError) -> PyErr {
    match e {
        RobotError::Model(m) => to_py(m),
        other => invalid(other.to_string()),
    }
}

trait OrPyRobot<T> {
    fn pyr(self) -> PyResult<T>;
}
impl<T> OrPyRobot<T> for Result<T, RobotError> {
    fn pyr(self) -> PyResult<T> {
        self.map_err(err)
    }
}

fn point2(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<nalgebra::Point2<f64>> {
    let v = convert::vector(name, obj)?;
    if v.len() != 2 {
        return Err(invalid(format!(
            "{name} must have 2 coordinates, got {}",
            v.len()
        )));
    }
    Ok(nalgebra::Point2::new(v[0], v[1]))
}

fn path_points<'py>(py: Python<'py>, p: &GridPath) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let flat: Vec<f64> = p.points.iter().flat_map(|q| [q.x, q.y]).collect();
    convert::array2(py, flat, p.points.len(), 2)
}

fn condition(key: &str) -> PyResult<Condition> {
    Condition::by_key(key)
        .ok_or_else(|| invalid(format!("unknown condition {key:?}; use 'nu', 'uu' or 'cu'")))
}

/// A* on a grid of non-negative costs.
///
/// Parameters
/// ----------
/// cost : ndarray (ny, nx)
///     Cost of each cell (``inf``: obstacle), row ``j`` is ``y``.
/// bounds : array (2, 2)
///     ``[[x_lo, x_hi], [y_lo, y_hi]]`` of the grid.
/// start, goal : array (2,)
/// length_weight, importance_weight : float
///     Step cost ``length * (length_weight + importance_weight * mean cell cost)``.
///
/// Returns
/// -------
/// (points (k, 2), cost) : the cell centres from start to goal and the path's cost.
#[pyfunction]
#[pyo3(signature = (cost, bounds, start, goal, length_weight=Real(1.0), importance_weight=Real(10.0)), text_signature = "(cost, bounds, start, goal, length_weight=1.0, importance_weight=10.0)")]
pub fn astar<'py>(
    py: Python<'py>,
    cost: &Bound<'py, PyAny>,
    bounds: &Bound<'py, PyAny>,
    start: &Bound<'py, PyAny>,
    goal: &Bound<'py, PyAny>,
    length_weight: Real,
    importance_weight: Real,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64)> {
    let (Real(length_weight), Real(importance_weight)) = (length_weight, importance_weight);
    let (ny, nx, data) = convert::matrix("cost", cost)?;
    let b = convert::bounds(bounds)?;
    if b.len() != 2 {
        return Err(invalid(format!("bounds must have 2 rows, got {}", b.len())));
    }
    let grid = CostGrid::new(nx, ny, [b[0], b[1]], data).pyr()?;
    let (s, g) = (point2("start", start)?, point2("goal", goal)?);
    let w = CostWeights {
        length: length_weight,
        importance: importance_weight,
    };
    let path = py.detach(|| guarded(|| grid.plan(s, g, w))).pyr()?;
    Ok((path_points(py, &path)?, path.cost))
}

/// The speed of the uncertainty-scaled motion:
/// ``normal - (normal - min) * clip(std / prior_std, 0, 1)`` element-wise.
#[pyfunction]
#[pyo3(signature = (std, prior_std, min=Real(0.05), normal=Real(0.2)), text_signature = "(std, prior_std, min=0.05, normal=0.2)")]
pub fn speed_map<'py>(
    py: Python<'py>,
    std: &Bound<'py, PyAny>,
    prior_std: &Bound<'py, PyAny>,
    min: Real,
    normal: Real,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (Real(min), Real(normal)) = (min, normal);
    let m = SpeedMap::new(min, normal).pyr()?;
    let (s, s0) = (
        convert::vector("std", std)?,
        convert::vector("prior_std", prior_std)?,
    );
    if s.len() != s0.len() {
        return Err(invalid(format!(
            "std has {} values and prior_std {}",
            s.len(),
            s0.len()
        )));
    }
    Ok(convert::array1(
        py,
        s.iter().zip(&s0).map(|(a, b)| m.speed(*a, *b)).collect(),
    ))
}

/// One tabletop delivery trial: a simulated person answers ``queries`` questions, the
/// learner (``'nu'``, ``'uu'``, ``'cu'`` or a method key of ``uupl.sim.METHODS``) learns the
/// importance map, A* plans from (-4.5, -4.5) to (4.5, 4.5), the speed follows the
/// unified standard deviation, and the path is priced on the true map.
///
/// Returns a dict: ``path`` (k, 2), ``speed`` (k,), ``optimal`` (m, 2), ``regret``,
/// ``true_cost``, ``optimal_cost``, ``duration`` (s, on a 1 m table), ``answers``,
/// ``mean`` (101, 101) and, for the conditions, the unified ``std`` (101, 101).
///
/// The conditions fit their kernel widths (the library's fitting and queries); with
/// ``hand_tuned=True`` they use the tabletop's hand-tuned ``gamma`` and the paper's
/// queries. A method key brings its own (``"uupl-hand-tuned"`` is the hand-tuned UUPL).
#[pyfunction]
#[pyo3(signature = (learner="cu", queries=Count(20), seed=Seed(0), cuts=Cuts(uupl_sim::DEFAULT_LEVEL_CUTS), hand_tuned=false), text_signature = "(learner='cu', queries=20, seed=0, cuts=..., hand_tuned=False)")]
pub fn delivery_trial<'py>(
    py: Python<'py>,
    learner: &str,
    queries: Count,
    seed: Seed,
    cuts: Cuts,
    hand_tuned: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let Cuts(cuts) = cuts;
    let Count(queries) = queries;
    let Seed(seed) = seed;
    let l = self::learner(learner)?;
    if queries == 0 {
        return Err(invalid("queries must be at least 1".into()));
    }
    let trial = py
        .detach(|| guarded(|| delivery::delivery_trial(l, cuts, queries, seed, hand_tuned)))
        .pyr()?;
    let d = &trial.delivery;
    let out = PyDict::new(py);
    out.set_item("path", path_points(py, &d.path)?)?;
    out.set_item("speed", convert::array1(py, d.speed.clone()))?;
    out.set_item("optimal", path_points(py, &d.optimal)?)?;
    out.set_item("regret", d.regret)?;
    out.set_item("true_cost", d.true_cost)?;
    out.set_item("optimal_cost", d.optimal_cost)?;
    out.set_item("duration", d.duration)?;
    let n = delivery::MAP_SIDE;
    out.set_item("mean", convert::array2(py, trial.mean.clone(), n, n)?)?;
    out.set_item("answers", queries)?;
    if let Some(l) = &trial.learned {
        out.set_item("std", convert::array2(py, l.std.clone(), n, n)?)?;
    }
    Ok(out)
}

fn outcome_dict<'py>(py: Python<'py>, t: &Trajectory, o: &Outcome) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("route", t.route)?;
    d.set_item("clearance", t.clearance)?;
    d.set_item("speed", t.speed)?;
    d.set_item("time", o.time)?;
    d.set_item("plant_impulse", o.plant_impulse)?;
    d.set_item("rack_clearance", o.rack_clearance)?;
    d.set_item("rack_tilt", o.rack_tilt)?;
    d.set_item("rack_tipped", o.rack_tipped)?;
    d.set_item("stuck", o.stuck)?;
    d.set_item("steps", o.steps)?;
    d.set_item("reward", apple::person_reward(t, o))?;
    Ok(d)
}

/// One rapier rollout of the apple task's trajectory ``(route, clearance, speed)``:
/// a dict with ``time``, ``plant_impulse``, ``rack_clearance``, ``rack_tilt``,
/// ``rack_tipped``, ``stuck``, ``steps`` and the simulated person's ``reward``.
#[pyfunction]
pub fn apple_rollout<'py>(
    py: Python<'py>,
    route: Real,
    clearance: Real,
    speed: Real,
) -> PyResult<Bound<'py, PyDict>> {
    let t = Trajectory::new(route.0, clearance.0, speed.0).pyr()?;
    let o = detached(py, || Ok(apple::rollout(&t)))?;
    outcome_dict(py, &t, &o)
}

/// Geometry of the apple scene for drawing, and the waypoints of a trajectory:
/// ``start``, ``pick``, ``place``, ``rack`` (4, 2) corners, ``plants`` (5, 2),
/// ``plant_radius``, ``base_half`` (2,), ``legs``: two (k, 2) polylines.
#[pyfunction]
#[pyo3(signature = (route=Real(1.0), clearance=Real(0.3), speed=Real(0.3)), text_signature = "(route=1.0, clearance=0.3, speed=0.3)")]
pub fn apple_scene<'py>(
    py: Python<'py>,
    route: Real,
    clearance: Real,
    speed: Real,
) -> PyResult<Bound<'py, PyDict>> {
    let t = Trajectory::new(route.0, clearance.0, speed.0).pyr()?;
    let scene = apple::Scene::new();
    let d = PyDict::new(py);
    d.set_item("start", apple::START.to_vec())?;
    d.set_item("pick", apple::PICK.to_vec())?;
    d.set_item("place", apple::PLACE.to_vec())?;
    let rack: Vec<f64> = scene
        .rack_corners()
        .iter()
        .flat_map(|p| [p.x, p.y])
        .collect();
    d.set_item("rack", convert::array2(py, rack, 4, 2)?)?;
    let plants: Vec<f64> = scene
        .plant_positions()
        .iter()
        .flat_map(|p| [p.x, p.y])
        .collect();
    let n = plants.len() / 2;
    d.set_item("plants", convert::array2(py, plants, n, 2)?)?;
    d.set_item("plant_radius", apple::PLANT_RADIUS)?;
    d.set_item("base_half", apple::BASE_HALF.to_vec())?;
    let legs: Vec<Bound<'py, PyArray2<f64>>> = t
        .waypoints()
        .iter()
        .map(|leg| {
            let flat: Vec<f64> = leg.iter().flat_map(|p| [p.x, p.y]).collect();
            convert::array2(py, flat, leg.len(), 2)
        })
        .collect::<PyResult<_>>()?;
    d.set_item("legs", legs)?;
    Ok(d)
}

fn check_counts(trials: usize, queries: usize) -> PyResult<()> {
    if trials == 0 || queries == 0 {
        return Err(invalid("trials and queries must be at least 1".into()));
    }
    Ok(())
}

fn participants_arg(participants: Option<Vec<Cuts>>) -> PyResult<Vec<[f64; 3]>> {
    let p: Vec<[f64; 3]> = participants.map_or_else(
        || vec![uupl_sim::DEFAULT_LEVEL_CUTS],
        |p| p.into_iter().map(|c| c.0).collect(),
    );
    if p.is_empty() {
        return Err(invalid(
            "participants must name at least one person's cuts".into(),
        ));
    }
    Ok(p)
}

fn learner(key: &str) -> PyResult<Learner> {
    match Condition::by_key(key) {
        Some(c) => Ok(Learner::Condition(c)),
        None => uupl_sim::Method::by_key(key)
            .map(Learner::Method)
            .ok_or_else(|| {
                invalid(format!(
                    "unknown learner {key:?}; use 'nu', 'uu', 'cu' or a key of uupl.sim.METHODS"
                ))
            }),
    }
}

fn learner_key(l: Learner) -> &'static str {
    match l {
        Learner::Condition(c) => c.key(),
        Learner::Method(m) => m.key(),
    }
}

/// The tabletop delivery study with simulated participants: each participant (level
/// ``cuts``; default: one default person) and learner, ``trials`` sessions of ``queries``
/// answers, in parallel, the conditions' kernel widths fitted or, with ``hand_tuned``,
/// hand-tuned (see :func:`delivery_trial`). Returns a list of dicts (participant, cuts,
/// learner, seed, regret, duration).
#[pyfunction]
#[pyo3(signature = (learners=vec!["nu".to_string(), "uu".to_string(), "cu".to_string()], participants=None, queries=Count(20), trials=Count(3), seed=Seed(0), hand_tuned=false), text_signature = "(learners=..., participants=None, queries=20, trials=3, seed=0, hand_tuned=False)")]
pub fn delivery_study<'py>(
    py: Python<'py>,
    learners: Vec<String>,
    participants: Option<Vec<Cuts>>,
    queries: Count,
    trials: Count,
    seed: Seed,
    hand_tuned: bool,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let Count(queries) = queries;
    let Count(trials) = trials;
    let Seed(seed) = seed;
    let ls: Vec<Learner> = learners
        .iter()
        .map(|k| learner(k))
        .collect::<PyResult<_>>()?;
    let people = participants_arg(participants)?;
    check_counts(trials, queries)?;
    let rows = py
        .detach(|| {
            guarded(|| delivery::delivery_study(&people, &ls, queries, trials, seed, hand_tuned))
        })
        .pyr()?;
    rows.into_iter()
        .map(|r| {
            let d = PyDict::new(py);
            d.set_item("participant", r.participant)?;
            d.set_item("cuts", people[r.participant].to_vec())?;
            d.set_item("learner", learner_key(r.learner))?;
            d.set_item("seed", r.seed)?;
            d.set_item("regret", r.regret)?;
            d.set_item("duration", r.duration)?;
            Ok(d)
        })
        .collect()
}

/// The apple learning study (paper user study 3) with simulated participants: for each
/// participant (level ``cuts``; default: one default person), condition (``'nu'``,
/// ``'uu'``, ``'cu'``) and stopping mode (fixed ``queries`` answers, and the adaptive rule
/// with ``threshold`` up to ``max_queries``), ``trials`` sessions against the true reward
/// on a ``grid_side``^3 grid of the feature box. Returns a list of dicts (participant,
/// cuts, condition, adaptive, seed, answers, variance_drop, accuracy, regret,
/// true_reward, optimum, and the best trajectory's outcome). The kernel widths are
/// fitted, or with ``hand_tuned`` the apple task's hand-tuned ones with the paper's
/// queries.
#[pyfunction]
#[pyo3(signature = (conditions=vec!["nu".to_string(), "uu".to_string(), "cu".to_string()], trials=Count(3), queries=Count(20), threshold=Real(apple::APPLE_VARIANCE_DROP), max_queries=Count(60), grid_side=Count(6), seed=Seed(0), participants=None, hand_tuned=false), text_signature = "(conditions=..., trials=3, queries=20, threshold=..., max_queries=60, grid_side=6, seed=0, participants=None, hand_tuned=False)")]
#[allow(clippy::too_many_arguments)]
pub fn apple_study<'py>(
    py: Python<'py>,
    conditions: Vec<String>,
    trials: Count,
    queries: Count,
    threshold: Real,
    max_queries: Count,
    grid_side: Count,
    seed: Seed,
    participants: Option<Vec<Cuts>>,
    hand_tuned: bool,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let Count(trials) = trials;
    let Count(queries) = queries;
    let Real(threshold) = threshold;
    let Count(max_queries) = max_queries;
    let Count(grid_side) = grid_side;
    let Seed(seed) = seed;
    let conds: Vec<Condition> = conditions
        .iter()
        .map(|c| condition(c))
        .collect::<PyResult<_>>()?;
    let people = participants_arg(participants)?;
    check_counts(trials, queries)?;
    let rule = uupl_core::AdaptiveStop::new(queries, 5, threshold, max_queries).map_err(to_py)?;
    let rows = py
        .detach(|| {
            guarded(|| -> Result<_, RobotError> {
                let truth = TruthTable::compute(grid_side)?;
                apple::apple_study(&truth, &people, &conds, rule, trials, seed, hand_tuned)
            })
        })
        .pyr()?;
    rows.into_iter()
        .map(|row| {
            let r = &row.trial;
            let d = outcome_dict(py, &r.best, &r.outcome)?;
            d.set_item("participant", row.participant)?;
            d.set_item("cuts", people[row.participant].to_vec())?;
            d.set_item("condition", row.condition.key())?;
            d.set_item("adaptive", row.adaptive)?;
            d.set_item("seed", row.seed)?;
            d.set_item("answers", r.answers)?;
            d.set_item("variance_drop", r.variance_drop)?;
            d.set_item("accuracy", r.accuracy)?;
            d.set_item("regret", r.regret)?;
            d.set_item("true_reward", r.reward)?;
            d.set_item("optimum", r.optimum)?;
            Ok(d)
        })
        .collect()
}
