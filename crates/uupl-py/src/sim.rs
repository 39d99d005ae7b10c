//! `uupl.sim`: the tabletop task, the simulated person and the accuracy metric.

use pyo3::prelude::*;

use crate::convert::{Count, Seed};
use uupl_sim::{SimulatedPerson, Task};

use crate::convert;
use crate::errors::{invalid, OrPy};

/// A simulated person: picks the better option (or, with ``noise``, the first with
/// probability ``Phi(gap / (noise * range))``) and a level from ``|gap| / range`` with
/// ``cuts`` between levels 1 | 2 | 3 | 4.
#[pyclass(name = "SimulatedPerson", module = "uupl")]
pub struct PyPerson {
    inner: SimulatedPerson,
}

#[pymethods]
impl PyPerson {
    #[new]
    #[pyo3(signature = (reward_range, cuts=uupl_sim::DEFAULT_LEVEL_CUTS, noise=None, seed=Seed(0)), text_signature = "(reward_range, cuts=..., noise=None, seed=0)")]
    fn new(reward_range: f64, cuts: [f64; 3], noise: Option<f64>, seed: Seed) -> PyResult<Self> {
        let Seed(seed) = seed;
        let mut p = SimulatedPerson::new(reward_range, cuts, seed).py()?;
        if let Some(n) = noise {
            p = p.with_noise(n).py()?;
        }
        Ok(Self { inner: p })
    }

    /// Answers a query with rewards ``ra`` and ``rb``: ``(first_wins, level)``.
    fn answer(&mut self, ra: f64, rb: f64) -> (bool, u8) {
        let a = self.inner.answer(ra, rb);
        (a.first_wins, a.level.number())
    }

    /// The level given to a reward gap.
    fn level_for(&self, gap: f64) -> u8 {
        self.inner.level_for(gap).number()
    }
}

/// Calls the Python ``on_answer(answers, r)`` with the accuracy on the task's grid, and
/// keeps the first Python error (the loop stops on it).
struct PyProgress<'py, 'g> {
    callback: Bound<'py, PyAny>,
    grid: uupl_core::Points<'g>,
    truth: Vec<f64>,
    error: Option<PyErr>,
}

impl<K: uupl_core::Kernel> uupl_sim::active::Observer<K> for PyProgress<'_, '_> {
    fn after_answer(
        &mut self,
        answers: usize,
        model: &uupl_core::PreferenceModel<K>,
    ) -> uupl_core::Result<()> {
        let r = uupl_sim::pearson(&model.predict_mean(self.grid)?, &self.truth)?;
        if let Err(e) = self.callback.call1((answers, r)) {
            self.error = Some(e);
            return Err(uupl_core::UuplError::InvalidParameter {
                name: "on_answer",
                reason: "the callback raised".into(),
            });
        }
        Ok(())
    }
}

/// Runs the project's one active-learning loop (``uupl_sim::active::ActiveLoop``, the
/// loop of the simulation study, the robot sessions, ``uupl demo`` and the Rust examples)
/// on ``model`` in place: ``queries`` queries in ``task``'s box answered by ``person``
/// about ``task``'s reward, query seeds from ``seed``. ``policy`` is ``"library"`` (the
/// model's own query settings) or ``"paper"`` (information gain, median ``u``, active from
/// the first query). ``on_answer(answers, r)``, if given, is called after every answer
/// with the Pearson r of the posterior mean on the task's grid; an exception it raises
/// stops the loop (the answers so far stay in the model) and propagates. Returns the
/// number of answers added.
#[pyfunction]
#[pyo3(signature = (model, task, person, queries, seed=Seed(0), policy="library", on_answer=None), text_signature = "(model, task, person, queries, seed=0, policy='library', on_answer=None)")]
#[allow(clippy::too_many_arguments)]
pub fn run_loop(
    model: &mut crate::model::PyModel,
    task: &PySimTask,
    person: &mut PyPerson,
    queries: Count,
    seed: Seed,
    policy: &str,
    on_answer: Option<Bound<'_, PyAny>>,
) -> PyResult<usize> {
    use uupl_sim::active::{ActiveLoop, PersonAnswerer, QueryPolicy, StopRule};
    let (Count(queries), Seed(seed)) = (queries, seed);
    let policy = match policy {
        "library" => QueryPolicy::Library,
        "paper" => QueryPolicy::Paper,
        other => {
            return Err(invalid(format!(
                "unknown policy {other:?} (use \"library\" or \"paper\")"
            )))
        }
    };
    let t = &task.inner;
    let bounds = t.bounds();
    let reward = |x: &[f64]| t.reward(x);
    let mut answerer = PersonAnswerer::new(person.inner.clone(), &reward);
    let run = ActiveLoop::new(&bounds, policy, seed);
    let stop = StopRule::After(queries);
    let out = match on_answer {
        None => run.run(&mut model.inner, &stop, &mut answerer, &mut ()),
        Some(callback) => {
            let grid = t.grid();
            let truth: Vec<f64> = grid.chunks(t.dim()).map(|x| t.reward(x)).collect();
            let mut progress = PyProgress {
                callback,
                grid: uupl_core::Points::new(&grid, t.dim()).py()?,
                truth,
                error: None,
            };
            let out = run.run(&mut model.inner, &stop, &mut answerer, &mut progress);
            if let Some(e) = progress.error.take() {
                person.inner = answerer.into_person();
                return Err(e);
            }
            out
        }
    };
    person.inner = answerer.into_person();
    out.py()
}

/// Pearson's r of two 1-D arrays (the paper's accuracy).
#[pyfunction]
pub fn pearson(a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (x, y) = (convert::vector("a", a)?, convert::vector("b", b)?);
    uupl_sim::pearson(&x, &y).py()
}

fn task(name: &str) -> PyResult<Box<dyn Task>> {
    uupl_sim::task_by_name(name).ok_or_else(|| {
        invalid(format!(
            "unknown task {name:?} (use \"thermal\", \"tabletop\" or \"driving\")"
        ))
    })
}

/// A simulation task by name: ``"thermal"`` (Sim 1, 1-D), ``"tabletop"`` (Sim 2, 2-D) or
/// ``"driving"`` (Sim 3, 4-D); formulas in the Rust docs of ``uupl_sim::task``.
#[pyclass(name = "SimTask", module = "uupl", frozen)]
pub struct PySimTask {
    inner: Box<dyn Task>,
}

#[pymethods]
impl PySimTask {
    #[new]
    fn new(name: &str) -> PyResult<Self> {
        Ok(Self { inner: task(name)? })
    }

    /// Task name.
    #[getter]
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    /// Feature dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// Number of queries of the paper's study.
    #[getter]
    fn queries(&self) -> usize {
        self.inner.queries()
    }

    /// Ground-truth reward at the rows of ``X`` (n, dim).
    #[allow(non_snake_case)]
    fn reward<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
        let d = self.inner.dim();
        let (x, dx) = convert::points("X", X, Some(d))?;
        if dx != d {
            return Err(invalid(format!("X must have {d} columns, got {dx}")));
        }
        uupl_core::Points::named("X", &x, d).py()?;
        Ok(convert::array1(
            py,
            x.chunks(d).map(|p| self.inner.reward(p)).collect(),
        ))
    }

    /// Box bounds (dim, 2).
    #[getter]
    fn bounds<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let b = self.inner.bounds();
        convert::array2(
            py,
            b.iter().flat_map(|&(a, c)| [a, c]).collect(),
            b.len(),
            2,
        )
    }

    /// Number of grid values along each axis, e.g. ``(101, 101)`` for tabletop.
    #[getter]
    fn grid_shape<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        pyo3::types::PyTuple::new(py, self.inner.grid_axes().iter().map(Vec::len))
    }

    /// The evaluation grid (n, dim); the first axis is outermost.
    fn grid<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        let g = self.inner.grid();
        let d = self.inner.dim();
        convert::array2(py, g.clone(), g.len() / d, d)
    }

    /// ``max R - min R`` on the grid.
    #[getter]
    fn reward_range(&self) -> f64 {
        self.inner.reward_range()
    }

    /// The task's hand-tuned settings of the study (``uupl_sim::settings``):
    /// ``{"gamma": RBF gamma, "gmm_width": GMM component width}``.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let s = uupl_sim::settings(self.inner.as_ref());
        let d = pyo3::types::PyDict::new(py);
        d.set_item("gamma", s.gamma)?;
        d.set_item("gmm_width", s.gmm_width)?;
        Ok(d)
    }
}

/// The study's methods in table order, as ``(key, name)`` pairs (from ``uupl_sim::Method``).
#[pyfunction]
pub fn methods() -> Vec<(&'static str, &'static str)> {
    uupl_sim::Method::ALL
        .iter()
        .map(|m| (m.key(), m.name()))
        .collect()
}

/// `(answers (k,), r (trials, k))`.
type Curves<'py> = (
    Bound<'py, numpy::PyArray1<f64>>,
    Bound<'py, numpy::PyArray2<f64>>,
);

/// Runs ``trials`` trials of ``method`` on ``task`` in parallel (GIL released).
///
/// Parameters
/// ----------
/// task : {"thermal", "tabletop", "driving"}
/// method : str
///     ``uupl``, ``uupl-printed``, ``uupl-no-gmm``, ``uupl-no-uncertainty``,
///     ``uupl-no-both``, ``biyik`` (Baseline 3), ``chu`` (Baseline 1), ``benavoli``
///     (Baseline 2).
/// trials : int
/// queries : int, optional
///     Default: the paper's (50, 50, 100).
/// eval_every : int
///     Accuracy after every ``eval_every`` answers (and after the last).
/// seed : int
///     Trial ``t`` uses seed ``seed + t``.
/// noise : float or sequence of 4 floats, optional
///     Probit choice noise of the simulated person as a fraction of the reward range:
///     one value, or the person's own value per level (Eq. 1).
/// grid_step : int
///     Evaluate on every ``grid_step``-th grid value per axis (1: the full grid).
///
/// Returns
/// -------
/// (answers, r) : ndarray (k,), ndarray (trials, k)
#[pyfunction]
#[pyo3(signature = (task, method, trials=Count(6), queries=None, eval_every=Count(5), seed=Seed(0), noise=None, grid_step=Count(1)), text_signature = "(task, method, trials=6, queries=None, eval_every=5, seed=0, noise=None, grid_step=1)")]
#[allow(clippy::too_many_arguments)]
pub fn run_trials<'py>(
    py: Python<'py>,
    task: &str,
    method: &str,
    trials: Count,
    queries: Option<Count>,
    eval_every: Count,
    seed: Seed,
    noise: Option<&Bound<'py, PyAny>>,
    grid_step: Count,
) -> PyResult<Curves<'py>> {
    let Count(trials) = trials;
    let queries = queries.map(|c| c.0);
    let Count(eval_every) = eval_every;
    let Seed(seed) = seed;
    let Count(grid_step) = grid_step;
    let t = self::task(task)?;
    let m = uupl_sim::Method::by_key(method)
        .ok_or_else(|| invalid(format!("unknown method {method:?}")))?;
    if trials == 0 {
        return Err(invalid("trials must be at least 1".into()));
    }
    let q = queries.unwrap_or(t.queries());
    let grid = t.grid_every(grid_step);
    let mut person = uupl_sim::PersonConfig::default();
    if let Some(n) = noise {
        if let Ok(v) = n.extract::<f64>() {
            person.noise = Some(v);
        } else {
            let v = convert::vector("noise", n)?;
            let a: [f64; 4] = v.try_into().map_err(|v: Vec<f64>| {
                invalid(format!(
                    "noise must be a number or 4 numbers (one per level), got {}",
                    v.len()
                ))
            })?;
            person.level_noise = Some(a);
        }
    }
    let out = py
        .detach(|| uupl_sim::run_trials(t.as_ref(), m, person, q, eval_every, &grid, trials, seed))
        .py()?;
    let answers: Vec<f64> = out[0].accuracy.iter().map(|a| a.0 as f64).collect();
    let k = answers.len();
    let r: Vec<f64> = out
        .iter()
        .flat_map(|tr| tr.accuracy.iter().map(|a| a.1))
        .collect();
    Ok((
        convert::array1(py, answers),
        convert::array2(py, r, trials, k)?,
    ))
}

/// The variance figure's data (paper Fig. 5): 19 C compared with every other integer
/// temperature 10..26 on the thermal task.
///
/// Returns
/// -------
/// (grid, curves) : ndarray (321,), list of (key, name, mean, std)
#[pyfunction]
#[allow(clippy::type_complexity)]
pub fn variance_study<'py>(
    py: Python<'py>,
) -> PyResult<(
    Bound<'py, numpy::PyArray1<f64>>,
    Vec<(
        &'static str,
        &'static str,
        Bound<'py, numpy::PyArray1<f64>>,
        Bound<'py, numpy::PyArray1<f64>>,
    )>,
)> {
    let (grid, curves) = py.detach(uupl_sim::variance_study).py()?;
    let out = curves
        .into_iter()
        .map(|c| {
            (
                c.method.key(),
                c.method.name(),
                convert::array1(py, c.mean),
                convert::array1(py, c.std),
            )
        })
        .collect();
    Ok((convert::array1(py, grid), out))
}

/// The calibration evaluation with simulated participants (paper Fig. 8b).
///
/// Each participant (``cuts`` on ``|gap| / range`` between levels) calibrates on 50 pairs
/// of the thermal function, then learns a different function from ``queries`` answers,
/// ``trials`` times with NU (no uncertainty), UU (uncalibrated) and CU (calibrated).
///
/// Returns
/// -------
/// list of dict
///     ``cuts``, ``calibrated_u``, ``nu``, ``uu``, ``cu`` (final accuracy per trial).
#[pyfunction]
#[pyo3(signature = (cuts=None, trials=Count(3), queries=Count(20), seed=Seed(0)), text_signature = "(cuts=None, trials=3, queries=20, seed=0)")]
pub fn calibration_study<'py>(
    py: Python<'py>,
    cuts: Option<Vec<[f64; 3]>>,
    trials: Count,
    queries: Count,
    seed: Seed,
) -> PyResult<Vec<Bound<'py, pyo3::types::PyDict>>> {
    let Count(trials) = trials;
    let Count(queries) = queries;
    let Seed(seed) = seed;
    let cuts = cuts.unwrap_or_else(|| uupl_sim::PARTICIPANT_CUTS.to_vec());
    if trials == 0 || queries == 0 || cuts.is_empty() {
        return Err(invalid(
            "cuts, trials and queries must be non-empty / at least 1".into(),
        ));
    }
    let res = py
        .detach(|| uupl_sim::calibration_study(&cuts, trials, queries, seed))
        .py()?;
    res.into_iter()
        .map(|r| {
            let d = pyo3::types::PyDict::new(py);
            d.set_item("cuts", r.cuts.to_vec())?;
            d.set_item("calibrated_u", r.calibrated.to_vec())?;
            d.set_item("nu", r.nu)?;
            d.set_item("uu", r.uu)?;
            d.set_item("cu", r.cu)?;
            Ok(d)
        })
        .collect()
}

/// The posterior mean at the rows of ``X`` after one trial of ``method`` on ``task``
/// (for the learned-function figures, paper Appendix B).
#[pyfunction]
#[pyo3(signature = (task, method, X, queries=None, seed=Seed(0)), text_signature = "(task, method, X, queries=None, seed=0)")]
#[allow(non_snake_case)]
pub fn learned_function<'py>(
    py: Python<'py>,
    task: &str,
    method: &str,
    X: &Bound<'py, PyAny>,
    queries: Option<Count>,
    seed: Seed,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let queries = queries.map(|c| c.0);
    let Seed(seed) = seed;
    let t = self::task(task)?;
    let m = uupl_sim::Method::by_key(method)
        .ok_or_else(|| invalid(format!("unknown method {method:?}")))?;
    let d = t.dim();
    let (x, dx) = convert::points("X", X, Some(d))?;
    if dx != d {
        return Err(invalid(format!("X must have {d} columns, got {dx}")));
    }
    uupl_core::Points::named("X", &x, d).py()?;
    let q = queries.unwrap_or(t.queries());
    let trial = py
        .detach(|| {
            uupl_sim::run_trial(
                t.as_ref(),
                m,
                uupl_sim::PersonConfig::default(),
                q,
                q,
                &x,
                seed,
            )
        })
        .py()?;
    Ok(convert::array1(py, trial.final_mean))
}
