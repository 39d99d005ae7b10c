//! `uupl.sim`: the tabletop task, the simulated person and the accuracy metric.

use pyo3::prelude::*;

use crate::convert::{Count, Cuts, Real, Seed};
use uupl_sim::{SimulatedPerson, Task};

use crate::convert;
use crate::errors::{detached, guarded, invalid, OrPy};

/// A simulated person: picks the better option (or, with ``noise``, the first with
/// probability ``Phi(gap / (noise * range))``) and a level from ``|gap| / range`` with
/// ``cuts`` between levels 1 | 2 | 3 | 4.
///
/// With ``close_calls=below`` (``0 < below < 1``), gaps under ``below * range`` are close
/// calls: ``close_call="tie"`` says "no preference" (at the gap's level), and
/// ``"very_uncertain"`` picks a side at level 4. The noise draws are the same either way.
#[pyclass(name = "SimulatedPerson", module = "uupl.sim")]
pub struct PyPerson {
    inner: SimulatedPerson,
    /// The constructor's arguments, for pickling.
    args: PersonArgs,
}

/// [`PyPerson`]'s constructor arguments: reward range, cuts, noise, seed, close-call
/// threshold and answer.
type PersonArgs = (f64, [f64; 3], Option<f64>, u64, Option<f64>, String);

/// The ``close_call=`` argument.
fn close_call(name: &str) -> PyResult<uupl_sim::CloseCall> {
    match name {
        "tie" => Ok(uupl_sim::CloseCall::NoPreference),
        "very_uncertain" => Ok(uupl_sim::CloseCall::PickVeryUncertain),
        other => Err(invalid(format!(
            "close_call must be \"tie\" or \"very_uncertain\", got {other:?}"
        ))),
    }
}

#[pymethods]
impl PyPerson {
    #[new]
    #[pyo3(signature = (reward_range, cuts=Cuts(uupl_sim::DEFAULT_LEVEL_CUTS), noise=None, seed=Seed(0), close_calls=None, close_call="tie"), text_signature = "(reward_range, cuts=..., noise=None, seed=0, close_calls=None, close_call='tie')")]
    fn new(
        reward_range: Real,
        cuts: Cuts,
        noise: Option<Real>,
        seed: Seed,
        close_calls: Option<Real>,
        close_call: &str,
    ) -> PyResult<Self> {
        let Seed(seed) = seed;
        let (Real(reward_range), Cuts(cuts)) = (reward_range, cuts);
        let (noise, close_calls) = (noise.map(|r| r.0), close_calls.map(|r| r.0));
        let answer = self::close_call(close_call)?;
        let mut p = SimulatedPerson::new(reward_range, cuts, seed).py()?;
        if let Some(n) = noise {
            p = p.with_noise(n).py()?;
        }
        if let Some(below) = close_calls {
            p = p.with_close_calls(below, answer).py()?;
        }
        Ok(Self {
            inner: p,
            args: (
                reward_range,
                cuts,
                noise,
                seed,
                close_calls,
                close_call.to_string(),
            ),
        })
    }

    /// Pickle and copy: the constructor's arguments and how far the person's random
    /// stream has advanced, so the copy gives the answers the original would give next.
    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, (PersonArgs, String)> {
        Ok((
            py.get_type::<PyPerson>().getattr("_from_state")?,
            (self.args.clone(), self.inner.draws().to_string()),
        ))
    }

    fn __repr__(&self) -> String {
        let (range, cuts, noise, seed, close_calls, close_call) = &self.args;
        let opt = |v: &Option<f64>| v.map_or("None".to_string(), |x| x.to_string());
        format!(
            "SimulatedPerson(reward_range={range}, cuts={cuts:?}, noise={}, seed={seed}, \
             close_calls={}, close_call={close_call:?})",
            opt(noise),
            opt(close_calls)
        )
    }

    /// Two people are equal when they were built alike and have drawn as much: they give
    /// the same answers from now on.
    fn __eq__(&self, other: &Self) -> bool {
        let bits = |a: &PersonArgs| {
            let (r, c, n, s, cc, how) = a;
            (
                r.to_bits(),
                c.map(f64::to_bits),
                n.map(f64::to_bits),
                *s,
                cc.map(f64::to_bits),
                how.clone(),
            )
        };
        bits(&self.args) == bits(&other.args) && self.inner.draws() == other.inner.draws()
    }

    /// Rebuilds a pickled person (see ``__reduce__``).
    #[staticmethod]
    fn _from_state(
        args: (Real, Cuts, Option<Real>, Seed, Option<Real>, String),
        draws: &str,
    ) -> PyResult<Self> {
        let (range, cuts, noise, seed, close_calls, close_call) = args;
        let draws: u128 = draws.parse().map_err(|_| {
            invalid(format!(
                "a pickled person's draws must be an integer, got {draws:?}"
            ))
        })?;
        let mut p = Self::new(range, cuts, noise, seed, close_calls, &close_call)?;
        p.inner = p.inner.at_draws(draws);
        Ok(p)
    }

    /// Answers a query with rewards ``ra`` and ``rb``: ``(first_wins, level)``. For a "no
    /// preference" close call, ``first_wins`` is the side the noise draw favoured; use
    /// :meth:`answer_or_tie` to see ties.
    fn answer(&mut self, ra: Real, rb: Real) -> (bool, u8) {
        let (a, first) = self.inner.answer_and_side(ra.0, rb.0);
        (first, a.level.number())
    }

    /// Answers a query with rewards ``ra`` and ``rb``: ``(first_wins, level, tie)``, where
    /// ``tie`` marks a "no preference" close call.
    fn answer_or_tie(&mut self, ra: Real, rb: Real) -> (bool, u8, bool) {
        let (a, first) = self.inner.answer_and_side(ra.0, rb.0);
        (
            first,
            a.level.number(),
            a.outcome == uupl_core::Outcome::Tie,
        )
    }

    /// The level given to a reward gap.
    fn level_for(&self, gap: Real) -> u8 {
        self.inner.level_for(gap.0).number()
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
    py: Python<'_>,
    model: &crate::model::PyModel,
    task: &PySimTask,
    person: &mut PyPerson,
    queries: Count,
    seed: Seed,
    policy: &str,
    on_answer: Option<Bound<'_, PyAny>>,
) -> PyResult<usize> {
    use uupl_sim::active::{ActiveLoop, PersonAnswerer, StopRule};
    let (Count(queries), Seed(seed)) = (queries, seed);
    let policy = policy_arg(policy)?;
    let t = &task.inner;
    let bounds = t.bounds();
    let reward = |x: &[f64]| t.reward(x);
    let mut answerer = PersonAnswerer::new(person.inner.clone(), &reward);
    let run = ActiveLoop::new(&bounds, policy, seed);
    let stop = StopRule::After(queries);
    let out = model.write_with_gil(py, |m| match on_answer {
        None => Ok(run.run(m, &stop, &mut answerer, &mut ())),
        Some(callback) => {
            let grid = t.grid();
            let truth: Vec<f64> = grid.chunks(t.dim()).map(|x| t.reward(x)).collect();
            let mut progress = PyProgress {
                callback,
                grid: uupl_core::Points::new(&grid, t.dim()).py()?,
                truth,
                error: None,
            };
            let out = run.run(m, &stop, &mut answerer, &mut progress);
            match progress.error.take() {
                Some(e) => Err(e),
                None => Ok(out),
            }
        }
    });
    person.inner = answerer.into_person();
    out?.py()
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
#[pyclass(name = "SimTask", module = "uupl.sim", frozen)]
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

    fn __repr__(&self) -> String {
        format!("Task({:?})", self.inner.name())
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner.name() == other.inner.name()
    }

    /// Pickle and copy: the task's name.
    fn __reduce__<'py>(&self, py: Python<'py>) -> (Bound<'py, PyAny>, (&'static str,)) {
        (py.get_type::<PySimTask>().into_any(), (self.inner.name(),))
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

/// A task whose reward is a Python callable ``utility(X (n, d)) -> (n,)`` on a box.
///
/// The utility must be deterministic: its values on the evaluation points are computed
/// once, in one vectorised call, and looked up after that. Any other point (the query
/// options) is one call from the study's worker threads, which takes the GIL. The first
/// exception (or a result that is not one finite number per row) is kept and the
/// reward reads NaN from then on; [`run_trials`] raises that exception after the run.
struct CallableTask {
    utility: Py<PyAny>,
    bounds: Vec<(f64, f64)>,
    axes: Vec<Vec<f64>>,
    queries: usize,
    range: f64,
    error: Failure,
    /// The utility on the evaluation points, by the bits of their coordinates.
    known: std::collections::HashMap<Vec<u64>, f64>,
}

/// The key of a point in [`CallableTask::known`].
fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// The first error of a callable task's utility, shared with [`run_trials`].
type Failure = std::sync::Arc<std::sync::Mutex<Option<PyErr>>>;

/// Default evaluation axes of a callable task: `max(2, floor(4096^(1/d)))` evenly
/// spaced values per axis, ends included (4096 points in 1-D and 2-D, 16^3 in 3-D, ...).
fn default_axes(bounds: &[(f64, f64)]) -> Vec<Vec<f64>> {
    let d = bounds.len() as f64;
    let n = (4096f64.powf(1.0 / d).floor() as usize).max(2);
    bounds
        .iter()
        .map(|&(lo, hi)| {
            (0..n)
                .map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64)
                .collect()
        })
        .collect()
}

/// `utility(X)` for the rows of `x` (`d` columns), checked: one finite number per row.
fn call_utility(py: Python<'_>, utility: &Py<PyAny>, x: Vec<f64>, d: usize) -> PyResult<Vec<f64>> {
    let n = x.len() / d;
    let out = utility.bind(py).call1((convert::array2(py, x, n, d)?,))?;
    let v = convert::vector("utility(X)", &out).map_err(|e| {
        invalid(format!(
            "the utility must return a 1-D array of one number per row of X: {e}"
        ))
    })?;
    if v.len() != n {
        return Err(invalid(format!(
            "the utility returned {} values for {n} rows of X",
            v.len()
        )));
    }
    if let Some(k) = v.iter().position(|r| !r.is_finite()) {
        return Err(invalid(format!(
            "the utility returned {} at row {k} of X; it must be finite",
            v[k]
        )));
    }
    Ok(v)
}

impl Task for CallableTask {
    fn name(&self) -> &'static str {
        "custom"
    }
    fn queries(&self) -> usize {
        self.queries
    }
    fn dim(&self) -> usize {
        self.bounds.len()
    }
    fn bounds(&self) -> Vec<(f64, f64)> {
        self.bounds.clone()
    }
    fn reward(&self, x: &[f64]) -> f64 {
        if let Some(&r) = self.known.get(&bits(x)) {
            return r;
        }
        let mut error = self
            .error
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if error.is_some() {
            return f64::NAN;
        }
        match Python::attach(|py| call_utility(py, &self.utility, x.to_vec(), x.len())) {
            Ok(v) => v[0],
            Err(e) => {
                *error = Some(e);
                f64::NAN
            }
        }
    }
    fn grid_axes(&self) -> Vec<Vec<f64>> {
        self.axes.clone()
    }
    fn reward_range(&self) -> f64 {
        self.range
    }
}

/// [`PyActiveLoop`]'s constructor arguments: bounds (if any), policy name, seed.
type LoopArgs = (Option<Vec<(f64, f64)>>, &'static str, u64);

/// The ``policy=`` argument of the loop.
fn policy_arg(policy: &str) -> PyResult<uupl_sim::active::QueryPolicy> {
    use uupl_sim::active::QueryPolicy;
    match policy {
        "library" => Ok(QueryPolicy::Library),
        "paper" => Ok(QueryPolicy::Paper),
        other => Err(invalid(format!(
            "unknown policy {other:?} (use \"library\" or \"paper\")"
        ))),
    }
}

/// The name of a loop policy, as ``policy=`` takes it.
fn policy_name(policy: uupl_sim::active::QueryPolicy) -> &'static str {
    match policy {
        uupl_sim::active::QueryPolicy::Library => "library",
        uupl_sim::active::QueryPolicy::Paper => "paper",
    }
}

/// The project's one active-learning loop (``uupl_sim::active::ActiveLoop``), one step
/// at a time, for callers that get answers on their own schedule (``uupl serve`` and
/// ``uupl elicit`` use it): ``propose(model, q)`` is the ``q``-th query (``q = 1, 2,
/// ...``) under ``policy`` (``"library"``: the model's own query settings; ``"paper"``:
/// information gain, median ``u``, active from the first query) and the loop's seed
/// rule, the same pair :func:`run_loop` asks at step ``q``; ``record`` adds the answer.
///
/// A model in a box is asked for pairs in ``bounds`` or, with ``bounds=None``, in its
/// own bounds. A model with a space (``PreferenceModel(space=...)``) is always asked for
/// points of its space (valid values of every feature, nothing rounded); ``bounds``, if
/// given, must then have one row per feature and is not used otherwise.
#[pyclass(name = "ActiveLoop", module = "uupl", frozen)]
pub struct PyActiveLoop {
    bounds: Option<Vec<(f64, f64)>>,
    policy: uupl_sim::active::QueryPolicy,
    seed: u64,
}

impl PyActiveLoop {
    /// The core loop over this loop's arguments.
    fn core(&self) -> uupl_sim::active::ActiveLoop<'_> {
        use uupl_sim::active::ActiveLoop;
        match &self.bounds {
            Some(b) => ActiveLoop::new(b, self.policy, self.seed),
            None => ActiveLoop::in_model(self.policy, self.seed),
        }
    }
}

#[pymethods]
impl PyActiveLoop {
    #[new]
    #[pyo3(signature = (bounds=None, policy="library", seed=Seed(0)), text_signature = "(bounds=None, policy='library', seed=0)")]
    fn new(bounds: Option<&Bound<'_, PyAny>>, policy: &str, seed: Seed) -> PyResult<Self> {
        Ok(Self {
            bounds: bounds
                .filter(|b| !b.is_none())
                .map(convert::bounds)
                .transpose()?,
            policy: policy_arg(policy)?,
            seed: seed.0,
        })
    }

    /// Pickle and copy: the constructor's arguments.
    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, LoopArgs> {
        Ok((
            py.get_type::<PyActiveLoop>().into_any(),
            (self.bounds.clone(), policy_name(self.policy), self.seed),
        ))
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.bounds == other.bounds && self.policy == other.policy && self.seed == other.seed
    }

    fn __repr__(&self) -> String {
        let bounds = self
            .bounds
            .as_ref()
            .map_or("None".to_string(), |b| format!("{b:?}"));
        format!(
            "ActiveLoop(bounds={bounds}, policy={:?}, seed={})",
            policy_name(self.policy),
            self.seed
        )
    }

    /// The loop's bounds (``(d, 2)``), or ``None`` for a loop that asks in the model's
    /// own bounds or space.
    #[getter]
    fn bounds<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, numpy::PyArray2<f64>>>> {
        self.bounds
            .as_ref()
            .map(|b| {
                convert::array2(
                    py,
                    b.iter().flat_map(|&(lo, hi)| [lo, hi]).collect(),
                    b.len(),
                    2,
                )
            })
            .transpose()
    }

    /// The seed of query ``q`` under the loop's seed rule.
    fn query_seed(&self, q: Count) -> u64 {
        uupl_sim::active::query_seed(self.seed, q.0)
    }

    /// The ``q``-th query (``q >= 1``) for ``model``: ``(a, b)`` in the loop's bounds, the
    /// model's own bounds, or (a model with a space) points of the model's space.
    fn propose<'py>(
        &self,
        py: Python<'py>,
        model: &crate::model::PyModel,
        q: Count,
    ) -> PyResult<crate::model::PointPair<'py>> {
        if q.0 == 0 {
            return Err(invalid("q counts queries from 1".into()));
        }
        let (dim, typed) = model.view(py, |m| (m.dim(), m.space().map(|s| s.dim())))?;
        if let (Some(b), Some(d)) = (&self.bounds, typed.or(dim)) {
            if b.len() != d {
                return Err(invalid(format!(
                    "the model has {d} features but the loop's bounds have {} rows",
                    b.len()
                )));
            }
        }
        let run = self.core();
        let (a, b) = model.write(py, |m| run.propose(m, q.0))?;
        Ok((convert::array1(py, a), convert::array1(py, b)))
    }

    /// Adds the answer about ``(a, b)``: ``choice`` ``"a"``, ``"b"`` or ``"tie"`` ("no
    /// preference"; the model's likelihood must allow ties), with ``level`` 1..4.
    #[staticmethod]
    fn record(
        py: Python<'_>,
        model: &crate::model::PyModel,
        a: &Bound<'_, PyAny>,
        b: &Bound<'_, PyAny>,
        choice: &str,
        level: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let level = convert::integer("level", level, 1, 4)? as i64;
        let answer = uupl_core::Answer::from_choice(choice, level).py()?;
        let (xa, xb) = (convert::point("a", a)?, convert::point("b", b)?);
        model.write(py, |m| {
            uupl_sim::active::ActiveLoop::record(m, &xa, &xb, answer)
        })
    }
}

/// A task, its evaluation points (row by row), and a callable task's error slot.
type TrialTask = (Box<dyn Task>, Vec<f64>, Option<Failure>);

/// The task of [`run_trials`]: a name, a [`PySimTask`], or a callable with its box and
/// evaluation points (``grid`` rows, or the default axes thinned by ``grid_step``).
fn trial_task(
    py: Python<'_>,
    task: &Bound<'_, PyAny>,
    bounds: Option<&Bound<'_, PyAny>>,
    grid: Option<&Bound<'_, PyAny>>,
    queries: Option<usize>,
    grid_step: usize,
) -> PyResult<TrialTask> {
    let named = if let Ok(name) = task.extract::<String>() {
        Some(self::task(&name)?)
    } else if let Ok(t) = task.cast::<PySimTask>() {
        Some(self::task(t.get().inner.name())?)
    } else {
        None
    };
    if let Some(t) = named {
        if bounds.is_some() || grid.is_some() {
            return Err(invalid(format!(
                "bounds and grid are for a callable utility; the {} task has its own",
                t.name()
            )));
        }
        let g = t.grid_every(grid_step);
        return Ok((t, g, None));
    }
    if !task.is_callable() {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "task must be a task name, a SimTask or a callable utility(X) -> (n,), got {}",
            task.get_type().name()?
        )));
    }
    let bounds = convert::bounds(bounds.ok_or_else(|| {
        invalid("a callable utility needs bounds=[[lo, hi], ...] (one row per feature)".into())
    })?)?;
    let d = bounds.len();
    let utility = task.clone().unbind();
    // the task first (its default grid is the product of its axes), the truth after
    let mut t = CallableTask {
        utility: utility.clone_ref(py),
        axes: default_axes(&bounds),
        bounds,
        queries: queries.unwrap_or(DEFAULT_CALLABLE_QUERIES),
        range: 0.0,
        error: Failure::default(),
        known: Default::default(),
    };
    let points = match grid {
        Some(g) => {
            let (x, dx) = convert::points("grid", g, Some(d))?;
            if dx != d || x.len() < 2 * d {
                return Err(invalid(format!(
                    "grid must have at least 2 rows of {d} columns (one per row of bounds)"
                )));
            }
            uupl_core::Points::named("grid", &x, d).py()?;
            x
        }
        None => t.grid_every(grid_step),
    };
    let truth = call_utility(py, &utility, points.clone(), d)?;
    let (lo, hi) = truth
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &r| {
            (a.min(r), b.max(r))
        });
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return Err(invalid(
            "the utility is constant on the evaluation points, so no answer or accuracy \
             means anything"
                .into(),
        ));
    }
    t.range = hi - lo;
    t.known = points.chunks(d).map(bits).zip(truth).collect();
    let failure = t.error.clone();
    Ok((Box::new(t), points, Some(failure)))
}

/// Queries per trial for a callable utility when ``queries`` is not given.
const DEFAULT_CALLABLE_QUERIES: usize = 50;

/// Runs ``trials`` trials of ``method`` on ``task`` in parallel (GIL released, except
/// while a Python utility runs).
///
/// Parameters
/// ----------
/// task : {"thermal", "tabletop", "driving"}, SimTask, or callable
///     A built-in task, or your own utility ``f(X) -> (n,)`` taking rows of ``X (n, d)``
///     in the box ``bounds`` (then ``bounds`` is required). The simulated person answers
///     about it, with ``reward_range`` its range on the evaluation points. Every method
///     but ``uupl-hand-tuned`` and ``benavoli`` fits its lengthscales in ``bounds``; those
///     two use the study's generic width for it (RBF gamma 0.3 in your units).
/// method : str
///     A key of :func:`methods` (``uupl``, ``uupl-hand-tuned``, ``uupl-printed``,
///     ``uupl-no-gmm``, ``uupl-no-uncertainty``, ``uupl-no-both``, ``biyik`` (Baseline
///     3), ``chu`` (Baseline 1), ``benavoli`` (Baseline 2); ``uupl-fitted`` is accepted
///     for ``uupl``).
/// trials : int
/// queries : int, optional
///     Default: the paper's (50, 50, 100), or 50 for a callable.
/// eval_every : int
///     Accuracy after every ``eval_every`` answers (and after the last).
/// seed : int
///     Trial ``t`` uses seed ``seed + t``.
/// noise : float or sequence of 4 floats, optional
///     Probit choice noise of the simulated person as a fraction of the reward range:
///     one value, or the person's own value per level (Eq. 1).
/// grid_step : int
///     Evaluate on every ``grid_step``-th grid value per axis (1: the full grid). A
///     callable's default grid has ``max(2, floor(4096 ** (1 / d)))`` values per axis.
/// bounds : array (d, 2), optional
///     The box of a callable utility.
/// grid : array (n, d), optional
///     The evaluation points of a callable utility (instead of the default grid).
/// return_models : bool
///     Also return each trial's final model.
/// close_calls : float, optional
///     Gaps below ``close_calls * reward_range`` are close calls, answered as
///     ``close_call`` says: ``"tie"`` ("no preference"; only method ``"uupl-ties"``,
///     the ordered-probit likelihood, takes them) or ``"very_uncertain"`` (a side at
///     level 4).
///
/// Returns
/// -------
/// (answers, r) : ndarray (k,), ndarray (trials, k)
///     With ``return_models``, ``(answers, r, models)``: a list with each trial's final
///     :class:`PreferenceModel`, or ``None`` for the methods whose state is not one
///     (``benavoli``'s LinESS samples, and ``biyik``, whose kernel is pinned at the
///     centre and has no Python type).
#[pyfunction]
#[pyo3(signature = (task, method, trials=Count(6), queries=None, eval_every=Count(5), seed=Seed(0), noise=None, grid_step=Count(1), bounds=None, grid=None, return_models=false, close_calls=None, close_call="tie"), text_signature = "(task, method, trials=6, queries=None, eval_every=5, seed=0, noise=None, grid_step=1, bounds=None, grid=None, return_models=False, close_calls=None, close_call='tie')")]
#[allow(clippy::too_many_arguments)]
pub fn run_trials<'py>(
    py: Python<'py>,
    task: &Bound<'py, PyAny>,
    method: &str,
    trials: Count,
    queries: Option<Count>,
    eval_every: Count,
    seed: Seed,
    noise: Option<&Bound<'py, PyAny>>,
    grid_step: Count,
    bounds: Option<&Bound<'py, PyAny>>,
    grid: Option<&Bound<'py, PyAny>>,
    return_models: bool,
    close_calls: Option<Real>,
    close_call: &str,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
    let Count(trials) = trials;
    let queries = queries.map(|c| c.0);
    let Count(eval_every) = eval_every;
    let Seed(seed) = seed;
    let Count(grid_step) = grid_step;
    let close_calls = close_calls.map(|r| r.0);
    let m = uupl_sim::Method::by_key(method)
        .ok_or_else(|| invalid(format!("unknown method {method:?}")))?;
    if trials == 0 {
        return Err(invalid("trials must be at least 1".into()));
    }
    let (t, grid, failure) = trial_task(py, task, bounds, grid, queries, grid_step)?;
    let q = queries.unwrap_or(t.queries());
    let mut person = uupl_sim::PersonConfig::default();
    let answer = self::close_call(close_call)?;
    if let Some(below) = close_calls {
        // checked here (with the person's own message) rather than once per trial
        SimulatedPerson::new(1.0, person.cuts, 0)
            .and_then(|p| p.with_close_calls(below, answer))
            .py()?;
        person.close_calls = Some((below, answer));
    }
    if let Some(n) = noise {
        if !n.hasattr("__len__")? || n.is_instance_of::<pyo3::types::PyString>() {
            person.noise = Some(convert::real("noise", n)?);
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
    let points = q.checked_div(eval_every).unwrap_or(q).saturating_add(2);
    uupl_core::limits::check_cells("trials x accuracy evaluations", trials, points).py()?;
    let out = py.detach(|| {
        guarded(|| uupl_sim::run_trials(t.as_ref(), m, person, q, eval_every, &grid, trials, seed))
    });
    if let Some(f) = failure {
        if let Some(e) = f
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .take()
        {
            return Err(e);
        }
    }
    let out = out.py()?;
    let answers: Vec<f64> = out[0].accuracy.iter().map(|a| a.0 as f64).collect();
    let k = answers.len();
    let r: Vec<f64> = out
        .iter()
        .flat_map(|tr| tr.accuracy.iter().map(|a| a.1))
        .collect();
    let curves = (
        convert::array1(py, answers),
        convert::array2(py, r, trials, k)?,
    );
    if !return_models {
        return pyo3::types::PyTuple::new(py, [curves.0.into_any(), curves.1.into_any()]);
    }
    let models = pyo3::types::PyList::empty(py);
    for tr in &out {
        match tr
            .model_json
            .as_deref()
            .filter(|_| m != uupl_sim::Method::Biyik)
        {
            Some(text) => models.append(crate::model::PyModel::from_json_text(py, text)?)?,
            None => models.append(py.None())?,
        }
    }
    pyo3::types::PyTuple::new(
        py,
        [curves.0.into_any(), curves.1.into_any(), models.into_any()],
    )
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
    let (grid, curves) = detached(py, uupl_sim::variance_study)?;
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
/// ``trials`` times with NU (no uncertainty), UU (uncalibrated) and CU (calibrated), and
/// with the library's graded likelihood, uncalibrated (its default cuts) and calibrated
/// (the participant's cuts and noise fitted to the same calibration answers,
/// ``uupl.calibrate_graded``).
///
/// Returns
/// -------
/// list of dict
///     ``cuts``, ``calibrated_u``, ``nu``, ``uu``, ``cu``, ``uu_graded``, ``cu_graded``
///     (final accuracy per trial), ``graded_cuts`` (the calibrated ``c0, c1, c2, w``).
///
/// The models fit their kernel widths (the library's fitting and queries); with
/// ``hand_tuned=True`` they use the thermal task's hand-tuned ``gamma`` and the paper's
/// queries.
#[pyfunction]
#[pyo3(signature = (cuts=None, trials=Count(3), queries=Count(20), seed=Seed(0), hand_tuned=false), text_signature = "(cuts=None, trials=3, queries=20, seed=0, hand_tuned=False)")]
pub fn calibration_study<'py>(
    py: Python<'py>,
    cuts: Option<Vec<Cuts>>,
    trials: Count,
    queries: Count,
    seed: Seed,
    hand_tuned: bool,
) -> PyResult<Vec<Bound<'py, pyo3::types::PyDict>>> {
    let Count(trials) = trials;
    let Count(queries) = queries;
    let Seed(seed) = seed;
    let cuts: Vec<[f64; 3]> = cuts.map_or_else(
        || uupl_sim::PARTICIPANT_CUTS.to_vec(),
        |c| c.into_iter().map(|c| c.0).collect(),
    );
    if trials == 0 || queries == 0 || cuts.is_empty() {
        return Err(invalid(
            "cuts, trials and queries must be non-empty / at least 1".into(),
        ));
    }
    let res = detached(py, || {
        let widths = if hand_tuned {
            uupl_sim::Widths::HandTuned(uupl_sim::settings(&uupl_sim::Thermal))
        } else {
            uupl_sim::Widths::Fitted
        };
        uupl_sim::calibration_study(&cuts, trials, queries, seed, widths)
    })?;
    res.into_iter()
        .map(|r| {
            let d = pyo3::types::PyDict::new(py);
            d.set_item("cuts", r.cuts.to_vec())?;
            d.set_item("calibrated_u", r.calibrated.to_vec())?;
            d.set_item("nu", r.nu)?;
            d.set_item("uu", r.uu)?;
            d.set_item("cu", r.cu)?;
            d.set_item("uu_graded", r.uu_graded)?;
            d.set_item("cu_graded", r.cu_graded)?;
            d.set_item("graded_cuts", r.graded_cuts.to_vec())?;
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
    let trial = detached(py, || {
        uupl_sim::run_trial(
            t.as_ref(),
            m,
            uupl_sim::PersonConfig::default(),
            q,
            q,
            &x,
            seed,
        )
    })?;
    Ok(convert::array1(py, trial.final_mean))
}
