//! `uupl.PreferenceModel`: each method converts, calls the core without the GIL, converts.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use uupl_core::{
    AcquisitionScale, AnswerNoise, AnyKernel, EvidenceApproximation, FitSchedule,
    HyperparameterOptions, HyperparameterReport, Level, ModelParams, NewtonOptions, Points,
    PreferenceModel, QueryGoal, VarianceFit,
};

use crate::convert::{self, Real};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, PoisonError, RwLock, TryLockError};
use std::thread::ThreadId;

use crate::errors::{detached, invalid, panic_error, to_py, type_error, OrPy};
use crate::kernel::{kernel_arg, kernel_object};
use crate::levels::{level, PyGmm, PyLevels};
use crate::space::{decoded, encode_point, encode_points, PySpace};

/// Gaussian-process reward model learned from comparisons with confidence levels
/// (uncertainty-unified preference learning).
///
/// Points are in the user's units throughout. With ``bounds``, the box of the inputs, the
/// lengthscale prior lives in its unit cube and ``next_query()`` searches it by default;
/// a stationary kernel in the user's units with lengthscales scaled by the box widths is
/// the same model as one in the unit cube, so nothing is rescaled behind the user's back.
///
/// Parameters
/// ----------
/// kernel : RBF or Matern, optional
///     Default: ``RBF()`` without a width, i.e. ARD RBF started at the lengthscale prior's
///     centre and fitted. A kernel without a width needs ``bounds``.
/// levels : UncertaintyLevels, optional
///     Default: unit levels under ``likelihood="graded"`` (the default model), else
///     ``UncertaintyLevels.design(kernel)`` (rising branch; the design does not depend on
///     the lengthscales). Giving levels makes the default likelihood the probit's; with
///     ``likelihood="graded"`` they must be one common scale (``ValueError`` otherwise).
/// gmm : GmmScaling or None, default GmmScaling()
///     ``None`` switches the uncertainty-weighted variance scaling off.
/// bounds : array_like (d, 2), optional
///     ``[[lo, hi], ...]`` per input dimension, in the user's units.
/// space : Space, optional
///     A typed feature space (continuous, integer, binary, ordinal and categorical
///     features) in place of ``bounds``: every point is then given as the user's values
///     (``["cheerful", True, 0.5]`` or a dict by name) or as the space's coordinates, a
///     point outside the space raises naming the feature, ``next_query()`` and
///     ``best()`` search only the space's points (the integer lattice and the choices,
///     nothing rounded), and each categorical feature enters the kernel as an
///     exchangeable factor whose lengthscale is fitted with the others
///     (``docs/space.md``). ``kernel`` is then shown as its base kernel, with one
///     lengthscale per feature.
/// hyperparameters : {"fit", "fixed"} or int, optional
///     ``"fit"``: refit the lengthscales (the EP evidence plus the design-centred
///     log-normal prior of ``docs/hyperparameters.md``) after every answer; an integer
///     ``k``: every ``k`` answers; ``"fixed"``: only on ``fit_hyperparameters()``. Default
///     ``"fit"`` for a kernel without a width, ``"fixed"`` for one with. A fitting model
///     scores queries averaged over the fitted lengthscales and two shorter ones
///     (around the fit for ``goal="best"``; ``acquisition_hypotheses()``); a fixed one
///     at its lengthscales.
/// initial_random : int, default 10
///     ``next_query`` returns uniform random pairs (random candidates) while the model
///     holds fewer answers than this, so the lengthscales are first fitted on answers
///     that no early lengthscale chose; 0 asks actively from the first query.
/// acquisition_u : float, optional
///     Fixed ``u`` in the information gain.
/// acquisition_level : int, optional
///     Use ``u`` of this level in the acquisition. With neither, ``u_1`` (very confident),
///     the level design's peak-gap scale; the paper's code used the median ``u`` of the
///     answers so far, which makes an acquisition that asks near-ties favour them more.
/// tolerance : float, default 1e-6
///     Newton stops when its decrement (the distance from the exact mode in posterior
///     standard deviations) is at most ``tolerance``; a fit that cannot reach it raises
///     ``NotConvergedError`` and changes nothing.
/// max_iterations : int, default 100
///     An integer in 1..2**32.
///
/// answer_noise : {"auto", "fit", "fixed"} or float, optional
///     The person's own answer noise ``sigma`` (units of the utility, like the levels'
///     ``u``) on top of what the levels say: every answer at level ``l`` is read as a probit
///     of scale ``sqrt(u_l**2 + sigma**2)``. ``"auto"`` (default): fitted with the
///     lengthscales (EP evidence, half-normal prior of scale 0.1 prior standard
///     deviations; ``docs/hyperparameters.md``) only when there are many answers over few
///     items (at least twice as many distinct pairs as points, and 64), where
///     contradicting answers can be told from a wiggly function; 0 in active sessions (the
///     paper's model). ``"fit"``: fitted with every fit; ``"fixed"`` or a number: never.
///
/// likelihood : {"probit", "logistic", "ordered_probit", "graded"}, optional
///     How an answer is read. Default ``"graded"`` for the default model (a kernel
///     without a width, fitted in ``bounds``, with none of ``levels``, ``tie_band`` or an
///     ``answer_noise`` of ``"fit"`` or a number: those are the probit's), ``"probit"``
///     otherwise. ``"probit"`` is the paper's ``Phi((f_w - f_l) / u_l)``;
///     ``"ordered_probit"`` adds "no preference" (``tie_band``); ``"graded"`` reads the
///     level as the size of the gap (level 1 "very confident": a gap above 0.51, 2:
///     0.305-0.51, 3: 0.10-0.305, 4: below 0.10, with answer noise 0.10; the midpoints of
///     the paper's designed level gaps in units of a unit-variance prior), and then
///     defaults to unit levels. The cuts fix the scale of ``f``, so a fitting model also
///     fits the kernel's variance (``kernel.variance``; log-normal prior of median 1).
///     Its answer noise is its width, so ``answer_noise`` must stay ``"auto"`` or
///     ``"fixed"``. Not the paper's likelihood; why it is the default is in
///     ``docs/decisions/2026-12-18-graded-default.md``.
/// graded_cuts : sequence of 3 floats, optional
///     The graded likelihood's cuts ``c0 > c1 > c2 > 0`` in place of the default
///     (0.51, 0.305, 0.10), e.g. a person's from ``uupl.calibrate_graded``. Giving them
///     (or ``graded_width``) makes the likelihood the graded one; with another
///     ``likelihood`` they raise ``InvalidInputError``.
/// graded_width : float, optional
///     The graded likelihood's answer noise ``w`` (default 0.10, within 1e-3 .. 10).
///     Both are stored in the model file.
///
/// variance : {"auto", "fixed"}, optional
///     Whether a fitting model also fits the kernel's variance. ``"auto"`` (default):
///     only where the answers fix the scale of ``f`` (``likelihood="graded"``; under the
///     other likelihoods the levels are multiples of the prior standard deviation and the
///     variance is not identifiable). ``"fixed"``: never; it stays the kernel's.
///
/// Notes
/// -----
/// Every scale ``u_l`` must lie within ``uupl.SCALE_RANGE`` (1e-3 .. 1e6) prior standard
/// deviations of the kernel; otherwise the constructor raises ``InvalidInputError``. The
/// defaults are decided in one place, the Rust core's ``ModelParams``.
///
/// Examples
/// --------
/// >>> import numpy as np, uupl
/// >>> m = uupl.PreferenceModel(bounds=[[0, 1], [20, 80]])
/// >>> m.add([0.2, 30.0], [0.9, 70.0], level=1)
/// >>> mean, var = m.predict(np.array([[0.2, 30.0], [0.9, 70.0]]))
/// >>> bool(mean[0] > mean[1])
/// True
/// >>> xa, xb = m.next_query(seed=0)
/// >>> bool(20 <= xa[1] <= 80)
/// True
/// >>> len(m.kernel.lengthscale)
/// 2
///
/// Threads
/// -------
/// One model may be shared by threads: calls that only read it (predictions, queries,
/// scores, ``to_json``) run side by side, a call that changes it (``add``, a setter, a
/// fit) waits for them and runs alone, and every call takes its turn without the GIL. A
/// call made from inside ``uupl.sim.run_loop``'s ``on_answer`` on the model that loop is
/// changing raises ``InvalidInputError`` instead of waiting for itself.
#[pyclass(name = "PreferenceModel", module = "uupl", frozen)]
pub struct PyModel {
    cell: ModelCell,
}

/// The core model of a [`PyModel`] behind a readers-writer lock, and the thread that
/// holds it with the GIL (for a callback) if one does.
struct ModelCell {
    lock: RwLock<PreferenceModel<AnyKernel>>,
    holder: Mutex<Option<ThreadId>>,
}

/// The core model type of the bindings.
pub(crate) type Model = PreferenceModel<AnyKernel>;

impl ModelCell {
    fn new(model: Model) -> Self {
        Self {
            lock: RwLock::new(model),
            holder: Mutex::new(None),
        }
    }

    /// Refuses a call from the thread that holds the model for a callback (it would wait
    /// for itself).
    fn check_reentry(&self) -> PyResult<()> {
        let holder = *self.holder.lock().unwrap_or_else(PoisonError::into_inner);
        if holder == Some(std::thread::current().id()) {
            return Err(invalid(
                "this model is being changed by a call on this thread (uupl.sim.run_loop, \
                 whose on_answer callback is running): read it after the loop, or from \
                 another model"
                    .into(),
            ));
        }
        Ok(())
    }
}

impl PyModel {
    /// A Python model around a core one.
    pub(crate) fn wrap(model: Model) -> Self {
        Self {
            cell: ModelCell::new(model),
        }
    }

    /// Runs `f` on the model for reading, without the GIL: other readers run beside it,
    /// a writer waits. A panic becomes `NumericalError`.
    pub(crate) fn read<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&Model) -> uupl_core::Result<T> + Send,
    ) -> PyResult<T> {
        self.cell.check_reentry()?;
        let lock = &self.cell.lock;
        detached(py, || {
            f(&lock.read().unwrap_or_else(PoisonError::into_inner))
        })
    }

    /// [`read`](Self::read) for an infallible `f`.
    pub(crate) fn view<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&Model) -> T + Send,
    ) -> PyResult<T> {
        self.read(py, |m| Ok(f(m)))
    }

    /// Runs `f` on the model alone (readers and writers wait), without the GIL. The core
    /// keeps a change only if it succeeds; a panic becomes `NumericalError`.
    pub(crate) fn write<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut Model) -> uupl_core::Result<T> + Send,
    ) -> PyResult<T> {
        self.cell.check_reentry()?;
        let lock = &self.cell.lock;
        detached(py, || {
            f(&mut lock.write().unwrap_or_else(PoisonError::into_inner))
        })
    }

    /// Runs `f` on the model alone while holding the GIL, for a loop that calls back into
    /// Python (`run_loop`'s `on_answer`): the lock is taken without the GIL (waiting with
    /// the GIL would stall a writer's callback), and a call from `f`'s thread on this
    /// model raises instead of waiting for itself.
    pub(crate) fn write_with_gil<T>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut Model) -> PyResult<T>,
    ) -> PyResult<T> {
        self.cell.check_reentry()?;
        let mut guard = loop {
            match self.cell.lock.try_write() {
                Ok(g) => break g,
                Err(TryLockError::Poisoned(p)) => break p.into_inner(),
                Err(TryLockError::WouldBlock) => {
                    py.detach(|| std::thread::sleep(std::time::Duration::from_micros(200)))
                }
            }
        };
        let me = std::thread::current().id();
        *self
            .cell
            .holder
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = Some(me);
        let out = catch_unwind(AssertUnwindSafe(|| f(&mut guard)));
        *self
            .cell
            .holder
            .lock()
            .unwrap_or_else(PoisonError::into_inner) = None;
        drop(guard);
        out.unwrap_or_else(|payload| Err(to_py(panic_error(payload))))
    }
}

/// The `hyperparameters=` argument: `"fit"`, `"fixed"` or an integer `k >= 1`.
/// ``solver="auto" | "pair" | "point" | "sparse"`` and ``inducing=m``: the space Newton
/// iterates in (``inducing`` alone means the sparse model).
fn solver_arg(name: &str, inducing: Option<usize>) -> PyResult<uupl_core::SolverSpace> {
    use uupl_core::SolverSpace;
    match (name, inducing) {
        ("auto", None) => Ok(SolverSpace::Auto),
        ("pair", None) => Ok(SolverSpace::Pair),
        ("point", None) => Ok(SolverSpace::Point),
        ("sparse", None) => Ok(SolverSpace::Sparse {
            inducing: uupl_core::laplace::DEFAULT_INDUCING,
        }),
        ("sparse" | "auto", Some(m)) => Ok(SolverSpace::Sparse { inducing: m }),
        ("pair" | "point", Some(_)) => Err(invalid(format!(
            "inducing: inducing points belong to the sparse model; solver={name:?} is exact"
        ))),
        (other, _) => Err(invalid(format!(
            "solver must be \"auto\", \"pair\", \"point\" or \"sparse\", not {other:?}"
        ))),
    }
}

fn schedule_arg(obj: &Bound<'_, PyAny>) -> PyResult<FitSchedule> {
    if let Ok(s) = obj.extract::<String>() {
        return match s.as_str() {
            "fit" => Ok(FitSchedule::EveryAnswer),
            "fixed" => Ok(FitSchedule::Fixed),
            _ => Err(invalid(format!(
                "hyperparameters must be \"fit\", \"fixed\" or an integer k >= 1, got {s:?}"
            ))),
        };
    }
    if obj.is_instance_of::<pyo3::types::PyInt>() || obj.hasattr("__index__")? {
        let k = convert::integer("hyperparameters", obj, 1, 1 << 32)? as usize;
        return Ok(FitSchedule::Every(k));
    }
    Err(type_error(format!(
        "hyperparameters must be \"fit\", \"fixed\" or an integer, got {}",
        obj.get_type().name()?
    )))
}

fn schedule_object<'py>(py: Python<'py>, s: FitSchedule) -> PyResult<Bound<'py, PyAny>> {
    Ok(match s {
        FitSchedule::EveryAnswer => "fit".into_pyobject(py)?.into_any(),
        FitSchedule::Fixed => "fixed".into_pyobject(py)?.into_any(),
        FitSchedule::Every(k) => k.into_pyobject(py)?.into_any(),
    })
}

fn approximation_arg(
    name: Option<&str>,
    default: EvidenceApproximation,
) -> PyResult<EvidenceApproximation> {
    match name {
        None => Ok(default),
        Some("ep") => Ok(EvidenceApproximation::Ep),
        Some("laplace") => Ok(EvidenceApproximation::Laplace),
        Some(other) => Err(invalid(format!(
            "approximation must be \"ep\" or \"laplace\", got {other:?}"
        ))),
    }
}

fn goal_arg(goal: Option<&str>, default: QueryGoal) -> PyResult<QueryGoal> {
    goal.map_or(Ok(default), |g| QueryGoal::from_name(g).py())
}

fn report_dict<'py>(py: Python<'py>, r: &HyperparameterReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("lengthscales", convert::array1(py, r.lengthscales.clone()))?;
    d.set_item(
        "unit_lengthscales",
        convert::array1(py, r.unit_lengthscales.clone()),
    )?;
    d.set_item("answer_noise", r.answer_noise)?;
    d.set_item("variance", r.variance)?;
    d.set_item("log_evidence", r.log_evidence)?;
    d.set_item("log_prior", r.log_prior)?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("evaluations", r.evaluations)?;
    d.set_item("starts", r.starts)?;
    d.set_item("converged", r.converged)?;
    Ok(d)
}

/// The `answer_noise=` argument: `None` or `"auto"` (the default: fitted only with many
/// answers over few items), `"fit"` (fitted with every fit of the lengthscales), `"fixed"`
/// (0, never fitted) or a number `sigma >= 0` (fixed).
fn noise_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<AnswerNoise> {
    let Some(obj) = obj else {
        return Ok(AnswerNoise::Auto);
    };
    let expected = "answer_noise must be \"auto\", \"fit\", \"fixed\" or a number >= 0";
    if let Ok(s) = obj.extract::<String>() {
        return match s.as_str() {
            "auto" => Ok(AnswerNoise::Auto),
            "fit" => Ok(AnswerNoise::Fit),
            "fixed" => Ok(AnswerNoise::Fixed(0.0)),
            _ => Err(invalid(format!("{expected}, got {s:?}"))),
        };
    }
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "{expected}, got a bool"
        )));
    }
    Ok(AnswerNoise::Fixed(convert::real("answer_noise", obj)?))
}

/// The `variance=` argument: `None` or `"auto"` (the default: the kernel's variance is
/// fitted with the lengthscales where the answers fix the scale of `f`, the graded
/// likelihood, [`VarianceFit::Auto`]) or `"fixed"` (never).
fn variance_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<VarianceFit> {
    let Some(obj) = obj else {
        return Ok(VarianceFit::default());
    };
    let expected = "variance must be \"auto\" or \"fixed\"";
    let s: String = obj.extract().map_err(|_| {
        pyo3::exceptions::PyTypeError::new_err(format!(
            "{expected}, got {} (the kernel's own variance is set on the kernel, e.g. \
             RBF(variance=2.0))",
            obj.get_type().name().map_or("?".into(), |n| n.to_string())
        ))
    })?;
    match s.as_str() {
        "auto" => Ok(VarianceFit::default()),
        "fixed" => Ok(VarianceFit::Off),
        _ => Err(invalid(format!("{expected}, got {s:?}"))),
    }
}

/// A level argument: an integer 1..=4 (`bool` and floats are a `TypeError`).
fn level_arg(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Level> {
    level(convert::integer(name, obj, 1, 4)? as i64)
}

/// An iteration cap: an integer 1..=2**32.
fn iterations_arg(obj: &Bound<'_, PyAny>) -> PyResult<usize> {
    Ok(convert::integer("max_iterations", obj, 1, 1 << 32)? as usize)
}

fn acquisition(u: Option<f64>, lvl: Option<&Bound<'_, PyAny>>) -> PyResult<AcquisitionScale> {
    match (u, lvl) {
        (None, None) => Ok(AcquisitionScale::default()),
        (Some(u), None) => Ok(AcquisitionScale::Fixed(u)),
        (None, Some(l)) => Ok(AcquisitionScale::Level(level_arg("acquisition_level", l)?)),
        _ => Err(invalid(
            "give at most one of acquisition_u= and acquisition_level=".into(),
        )),
    }
}

/// A model's score of pairs `(a_i, b_i)` judged at reference points
/// (`predictive_information`, `expected_variance_reduction`).
type ReferenceMeasure = fn(
    &PreferenceModel<AnyKernel>,
    Points<'_>,
    Points<'_>,
    Points<'_>,
) -> uupl_core::Result<Vec<f64>>;

impl PyModel {
    fn dim(&self, py: Python<'_>) -> PyResult<Option<usize>> {
        self.view(py, |m| m.dim())
    }

    /// Rows of points: numbers (coordinates), or in a model with a space also the
    /// user's values (a sequence of rows, each a sequence or a dict by feature name).
    fn pts(&self, name: &'static str, obj: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize)> {
        let (data, d) = match convert::points(name, obj, self.dim(obj.py())?) {
            Ok(x) => x,
            Err(e) => match self.space(obj.py())? {
                Some(space) if e.is_instance_of::<pyo3::exceptions::PyTypeError>(obj.py()) => {
                    encode_points(&space, name, obj)?
                }
                _ => return Err(e),
            },
        };
        Points::named(name, &data, d).py()?;
        Ok((data, d))
    }

    /// One point: numbers (coordinates), or in a model with a space also the user's
    /// values (a sequence, or a dict by feature name).
    fn point(&self, name: &'static str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        match convert::point(name, obj) {
            Ok(x) => Ok(x),
            Err(e) => match self.space(obj.py())? {
                Some(space) if e.is_instance_of::<pyo3::exceptions::PyTypeError>(obj.py()) => {
                    encode_point(&space, name, obj)
                }
                _ => Err(e),
            },
        }
    }

    fn space(&self, py: Python<'_>) -> PyResult<Option<uupl_core::Space>> {
        self.view(py, |m| m.space().cloned())
    }

    /// A per-pair score of the rows of `xa` and `xb`, computed without the GIL.
    fn pair_scores<'py>(
        &self,
        py: Python<'py>,
        xa: &Bound<'py, PyAny>,
        xb: &Bound<'py, PyAny>,
        score: fn(
            &PreferenceModel<AnyKernel>,
            Points<'_>,
            Points<'_>,
        ) -> uupl_core::Result<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (a, da) = self.pts("XA", xa)?;
        let (b, db) = self.pts("XB", xb)?;
        let out = self.read(py, |m| {
            score(
                m,
                Points::named("XA", &a, da)?,
                Points::named("XB", &b, db)?,
            )
        })?;
        Ok(convert::array1(py, out))
    }

    /// Scores of pairs judged at reference points (`score` is one of the model's
    /// reference-point measures).
    fn reference_scores<'py>(
        &self,
        py: Python<'py>,
        xa: &Bound<'py, PyAny>,
        xb: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
        score: ReferenceMeasure,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (a, da) = self.pts("XA", xa)?;
        let (b, db) = self.pts("XB", xb)?;
        let (r, dr) = self.pts("reference", reference)?;
        let out = self.read(py, |m| {
            score(
                m,
                Points::named("XA", &a, da)?,
                Points::named("XB", &b, db)?,
                Points::named("reference", &r, dr)?,
            )
        })?;
        Ok(convert::array1(py, out))
    }

    /// Points argument checked against this model's dimension (for other bindings).
    pub(crate) fn points_arg(
        &self,
        name: &'static str,
        obj: &Bound<'_, PyAny>,
    ) -> PyResult<(Vec<f64>, usize)> {
        self.pts(name, obj)
    }
}

/// `(mean (n,), cov (n, n))`.
type MeanCov<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);
/// Two 1-D arrays: a pair of points `(xa (d,), xb (d,))`, or factors and weights.
pub(crate) type PointPair<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// `(factor, weight)` pairs as two arrays.
fn factor_weight_arrays(py: Python<'_>, h: Vec<(f64, f64)>) -> PointPair<'_> {
    let (f, w): (Vec<f64>, Vec<f64>) = h.into_iter().unzip();
    (convert::array1(py, f), convert::array1(py, w))
}

fn mean_var<'py>(py: Python<'py>, mean: Vec<f64>, var: Vec<f64>) -> Bound<'py, PyTuple> {
    PyTuple::new(
        py,
        [
            convert::array1(py, mean).into_any(),
            convert::array1(py, var).into_any(),
        ],
    )
    .expect("tuple of two")
}

impl PyModel {
    /// A model from its JSON text (``from_json`` without the path case).
    pub(crate) fn from_json_text(py: Python<'_>, text: &str) -> PyResult<Self> {
        let text = text.to_string();
        Ok(Self::wrap(detached(py, || {
            PreferenceModel::<AnyKernel>::from_json(&text)
        })?))
    }
}

/// The JSON text of ``from_json``'s argument: the text itself, or a file's content.
fn model_text(py: Python<'_>, s: &Bound<'_, PyAny>) -> PyResult<String> {
    let path: String = if let Ok(text) = s.extract::<String>() {
        let t = text.trim_start();
        if t.starts_with('{') || t.is_empty() {
            return Ok(text);
        }
        // JSON that is not an object, and names no file: the core refuses it as "not a
        // model file (a JSON object)" (a ValueError), rather than "no such file"
        let json_like = t.starts_with(['[', '"', '-'])
            || t.starts_with(|c: char| c.is_ascii_digit())
            || ["true", "false", "null"].iter().any(|w| t.starts_with(w));
        if json_like && !std::path::Path::new(&text).is_file() {
            return Ok(text);
        }
        text
    } else if s.hasattr("__fspath__")? {
        let os = py.import("os")?;
        os.call_method1("fspath", (s,))?
            .extract::<String>()
            .map_err(|_| {
                type_error("from_json: a path must be a str path (not bytes)".to_string())
            })?
    } else {
        return Err(type_error(format!(
            "from_json takes the JSON text or a path, got {}",
            s.get_type().name()?
        )));
    };
    std::fs::read_to_string(&path).map_err(|e| {
        pyo3::exceptions::PyOSError::new_err(format!("from_json: cannot read {path:?}: {e}"))
    })
}

/// The graded cuts and width of the constructor (either may be left at its default);
/// `None` when neither is given.
fn graded_arg(
    cuts: Option<&Bound<'_, PyAny>>,
    width: Option<Real>,
) -> PyResult<Option<uupl_core::Graded>> {
    if cuts.is_none() && width.is_none() {
        return Ok(None);
    }
    let cuts = match cuts {
        Some(c) => {
            let v = convert::vector("graded_cuts", c)?;
            let n = v.len();
            v.try_into().map_err(|_| {
                invalid(format!(
                    "graded_cuts must have 3 entries (c0 > c1 > c2 > 0), got {n}"
                ))
            })?
        }
        None => uupl_core::likelihood::DEFAULT_GRADED_CUTS,
    };
    let width = width.map_or(uupl_core::likelihood::DEFAULT_GRADED_WIDTH, |w| w.0);
    uupl_core::Graded::new(cuts, width).py().map(Some)
}

#[pymethods]
impl PyModel {
    #[new]
    #[pyo3(signature = (kernel=None, levels=None, gmm=Some(PyGmm { inner: uupl_core::GmmScaling::default() }), bounds=None, hyperparameters=None, initial_random=None, acquisition_u=None, acquisition_level=None, tolerance=Real(uupl_core::laplace::DEFAULT_TOLERANCE), max_iterations=None, likelihood=None, tie_band=None, solver="auto", inducing=None, answer_noise=None, variance=None, space=None, population=None, graded_cuts=None, graded_width=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        kernel: Option<&Bound<'_, PyAny>>,
        levels: Option<&PyLevels>,
        gmm: Option<PyGmm>,
        bounds: Option<&Bound<'_, PyAny>>,
        hyperparameters: Option<&Bound<'_, PyAny>>,
        initial_random: Option<&Bound<'_, PyAny>>,
        acquisition_u: Option<Real>,
        acquisition_level: Option<&Bound<'_, PyAny>>,
        tolerance: Real,
        max_iterations: Option<&Bound<'_, PyAny>>,
        likelihood: Option<&str>,
        tie_band: Option<Real>,
        solver: &str,
        inducing: Option<&Bound<'_, PyAny>>,
        answer_noise: Option<&Bound<'_, PyAny>>,
        variance: Option<&Bound<'_, PyAny>>,
        space: Option<&Bound<'_, PyAny>>,
        population: Option<&Bound<'_, PyAny>>,
        graded_cuts: Option<&Bound<'_, PyAny>>,
        graded_width: Option<Real>,
    ) -> PyResult<Self> {
        // every argument converted here; every default and rule lives in ModelParams
        let (kernel, given) = match kernel {
            Some(k) => kernel_arg(k)?,
            None => (
                AnyKernel::Rbf(uupl_core::Rbf::from_lengthscale(1.0).py()?),
                false,
            ),
        };
        let mut params = if given {
            ModelParams::new(kernel)
        } else {
            ModelParams::centred(kernel)
        };
        let inducing = inducing
            .map(|i| {
                convert::integer("inducing", i, 1, uupl_core::MAX_DENSE_DIM as i128)
                    .map(|v| v as usize)
            })
            .transpose()?;
        let max_iterations = match max_iterations {
            Some(it) => iterations_arg(it)?,
            None => uupl_core::laplace::DEFAULT_MAX_ITERATIONS,
        };
        params = params
            .gmm(gmm.map(|g| g.inner))
            .acquisition(acquisition(acquisition_u.map(|r| r.0), acquisition_level)?)
            .newton(NewtonOptions {
                tolerance: tolerance.0,
                max_iterations,
                space: solver_arg(solver, inducing)?,
            })
            .answer_noise(noise_arg(answer_noise)?)
            .variance(variance_arg(variance)?);
        if let Some(b) = bounds {
            params = params.bounds(&convert::bounds(b)?);
        }
        if let Some(sp) = space {
            let sp = sp.cast::<PySpace>().map_err(|_| {
                type_error(format!(
                    "space must be a uupl.Space, got {}",
                    sp.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                ))
            })?;
            params = params.space(sp.get().inner.clone());
        }
        if let Some(l) = levels {
            params = params.levels(l.inner);
        }
        if let Some(name) = likelihood {
            params = params.likelihood(uupl_core::AnyLikelihood::from_name(name).py()?);
        }
        if let Some(band) = tie_band {
            params = params.tie_band(band.0);
        }
        if let Some(g) = graded_arg(graded_cuts, graded_width)? {
            params = params.graded(g);
        }
        if let Some(h) = hyperparameters {
            params = params.hyperparameters(schedule_arg(h)?);
        }
        if let Some(k) = initial_random {
            params =
                params.initial_random(convert::integer("initial_random", k, 0, 1 << 32)? as usize);
        } else if population.is_some() {
            // with a population prior the information gain is informative from the
            // first question: no random warm-up pairs unless asked for
            params = params.initial_random(0);
        }
        let mut model = params.build().py()?;
        if let Some(p) = population {
            model = crate::population::with_population(model, p)?;
        }
        Ok(Self::wrap(model))
    }

    /// Records "``winner`` is preferred to ``loser`` with confidence ``level``" (1 very
    /// confident .. 4 very uncertain) and refits; with ``tie=True``, "no preference
    /// between the two" (needs ``likelihood="ordered_probit"``). Bad input raises and
    /// changes nothing; in a model with ``bounds``, a point outside them (beyond a few
    /// ulps of rounding) raises ``InvalidInputError`` naming the point, the feature's
    /// index, the value and the bounds (a model with a space names the feature).
    #[pyo3(signature = (winner, loser, level, tie=false))]
    fn add(
        &self,
        py: Python<'_>,
        winner: &Bound<'_, PyAny>,
        loser: &Bound<'_, PyAny>,
        level: &Bound<'_, PyAny>,
        tie: bool,
    ) -> PyResult<()> {
        let (w, l) = (self.point("winner", winner)?, self.point("loser", loser)?);
        let lv = level_arg("level", level)?;
        self.write(py, |m| {
            if tie {
                m.add_tie(&w, &l, lv)
            } else {
                m.add(&w, &l, lv)
            }
        })
        .map(|_| ())
    }

    /// Records a batch: row ``i`` of ``winners`` (n, d) beat row ``i`` of ``losers`` with
    /// ``levels[i]`` (or, where ``ties[i]`` is true, neither was preferred); one refit.
    /// All rows are checked before anything changes: a row outside the model's
    /// ``bounds`` raises ``InvalidInputError`` naming it (``"losers[3]"``), the feature's
    /// index, the value and the bounds.
    #[pyo3(signature = (winners, losers, levels, ties=None))]
    fn add_many(
        &self,
        py: Python<'_>,
        winners: &Bound<'_, PyAny>,
        losers: &Bound<'_, PyAny>,
        levels: &Bound<'_, PyAny>,
        ties: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        // refuse a batch the model cannot hold before copying it out of numpy
        if let Ok(n) = winners.len() {
            let total = self.view(py, |m| m.len())?.saturating_add(n);
            if total > uupl_core::MAX_ANSWERS {
                return Err(to_py(uupl_core::UuplError::TooLarge {
                    what: "answers",
                    size: total,
                    limit: uupl_core::MAX_ANSWERS,
                    reason: "a model holds at most this many answers in memory",
                }));
            }
        }
        let (w, dw) = self.pts("winners", winners)?;
        let (l, dl) = self.pts("losers", losers)?;
        let lv: Vec<Level> = convert::integers("levels", levels, 1, 4)?
            .into_iter()
            .map(level)
            .collect::<PyResult<_>>()?;
        let tie: Vec<bool> = match ties {
            None => vec![false; lv.len()],
            Some(t) => convert::booleans("ties", t)?,
        };
        self.write(py, |m| {
            m.add_answers(
                Points::named("winners", &w, dw)?,
                Points::named("losers", &l, dl)?,
                &lv,
                &tie,
            )
        })
        .map(|_| ())
    }

    /// Posterior mean and variance at the rows of ``X`` (n, d); the unified variance
    /// ``Var / G^2`` unless ``unified=False``. Points outside the model's ``bounds`` are
    /// predicted too (extrapolation; only answers must lie in the bounds).
    #[pyo3(signature = (X, unified=true))]
    #[allow(non_snake_case)]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        unified: bool,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let (x, d) = self.pts("X", X)?;
        let p = self.read(py, |m| m.predict(Points::named("X", &x, d)?))?;
        let var = if unified {
            p.unified_variance()
        } else {
            p.variance
        };
        Ok(mean_var(py, p.mean, var))
    }

    /// Posterior mean only at the rows of ``X``.
    #[allow(non_snake_case)]
    fn predict_mean<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (x, d) = self.pts("X", X)?;
        Ok(convert::array1(
            py,
            self.read(py, |m| m.predict_mean(Points::named("X", &x, d)?))?,
        ))
    }

    /// Mean (n,) and full covariance (n, n) at the rows of ``X``.
    #[pyo3(signature = (X, unified=true))]
    #[allow(non_snake_case)]
    fn predict_cov<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        unified: bool,
    ) -> PyResult<MeanCov<'py>> {
        let (x, d) = self.pts("X", X)?;
        let n = x.len() / d;
        let (mean, cov) = self.read(py, |m| m.predict_cov(Points::named("X", &x, d)?, unified))?;
        Ok((convert::array1(py, mean), convert::array2(py, cov, n, n)?))
    }

    /// Mean (2,) and covariance (2, 2) of the pair ``(xa, xb)``.
    #[pyo3(signature = (xa, xb, unified=true))]
    fn predict_pair<'py>(
        &self,
        py: Python<'py>,
        xa: &Bound<'py, PyAny>,
        xb: &Bound<'py, PyAny>,
        unified: bool,
    ) -> PyResult<MeanCov<'py>> {
        let (a, b) = (self.point("xa", xa)?, self.point("xb", xb)?);
        let p = self.read(py, |m| m.predict_pair(&a, &b, unified))?;
        let cov = vec![p.cov[0][0], p.cov[0][1], p.cov[1][0], p.cov[1][1]];
        Ok((
            convert::array1(py, p.mean.to_vec()),
            convert::array2(py, cov, 2, 2)?,
        ))
    }

    /// The GMM factor ``G(x)`` at the rows of ``X`` (ones without GMM scaling).
    #[allow(non_snake_case)]
    fn gmm_factor<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (x, d) = self.pts("X", X)?;
        Ok(convert::array1(
            py,
            self.read(py, |m| m.gmm_factor(Points::named("X", &x, d)?))?,
        ))
    }

    /// Information gain in bits (paper Eq. 15-18) of each pair ``(XA[i], XB[i])``, also
    /// of pairs outside the model's ``bounds`` (as for every pair score).
    #[allow(non_snake_case)]
    fn information_gain<'py>(
        &self,
        py: Python<'py>,
        XA: &Bound<'py, PyAny>,
        XB: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.pair_scores(py, XA, XB, PreferenceModel::information_gain)
    }

    /// The next query ``(xa, xb)`` for ``goal``: ``"learn"`` (the default: the pair whose
    /// answer is expected to shrink the posterior variance of the function most at
    /// reference points spread over the box or the candidates), ``"information_gain"``
    /// (the paper's Eq. 15-18: what the answer tells about the two queried points) or
    /// ``"best"`` (the largest expected utility of the better option, EUBO, for finding
    /// the best option). Searched in the box ``bounds`` (d, 2), by default the model's own
    /// (random screening, plus local refinement except for ``"learn"``; deterministic for
    /// ``seed``), in a model with a space among the space's points only (returned as
    /// coordinates: ``model.space.decode(xa)`` gives the values), or among
    /// ``candidates=(XA, XB)``. A pair already answered is not
    /// asked again unless every candidate is one.
    #[pyo3(signature = (bounds=None, seed=None, candidates=None, goal=None), text_signature = "(self, bounds=None, seed=0, candidates=None, goal='learn')")]
    fn next_query<'py>(
        &self,
        py: Python<'py>,
        bounds: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
        candidates: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
        goal: Option<&str>,
    ) -> PyResult<PointPair<'py>> {
        let seed = match seed {
            Some(s) => convert::integer("seed", s, 0, i128::from(u64::MAX))? as u64,
            None => 0,
        };
        let own_goal = self.view(py, |m| m.query_options().goal)?;
        let goal = goal_arg(goal, own_goal)?;
        let (a, b) = match (bounds, candidates) {
            (bd, None) => {
                let bd = bd.map(convert::bounds).transpose()?;
                if bd.is_none() && self.view(py, |m| m.bounds().is_none() && m.space().is_none())? {
                    return Err(invalid(
                        "this model has no bounds: give bounds=, candidates=(XA, XB), or \
                         build the model with bounds= or space="
                            .into(),
                    ));
                }
                self.read(py, |m| m.next_query_for(goal, bd.as_deref(), seed))?
            }
            (None, Some((xa, xb))) => {
                let (a, d) = self.pts("XA", &xa)?;
                let (b, db) = self.pts("XB", &xb)?;
                let i = self.read(py, |m| {
                    m.next_query_among_for(
                        goal,
                        Points::named("XA", &a, d)?,
                        Points::named("XB", &b, db)?,
                    )
                })?;
                (
                    a[i * d..(i + 1) * d].to_vec(),
                    b[i * d..(i + 1) * d].to_vec(),
                )
            }
            _ => {
                return Err(invalid(
                    "give at most one of bounds= or candidates=(XA, XB)".into(),
                ))
            }
        };
        Ok((convert::array1(py, a), convert::array1(py, b)))
    }

    /// Expected information (bits) the answer about each pair ``(XA[i], XB[i])`` gives
    /// about the function at the rows of ``reference``, averaged over them, at the
    /// model's lengthscales (EPIG). ``goal="learn"`` asks by
    /// ``expected_variance_reduction`` instead.
    #[allow(non_snake_case)]
    fn predictive_information<'py>(
        &self,
        py: Python<'py>,
        XA: &Bound<'py, PyAny>,
        XB: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.reference_scores(
            py,
            XA,
            XB,
            reference,
            PreferenceModel::predictive_information,
        )
    }

    /// The share of the posterior variance of the function at the rows of ``reference``
    /// that the answer about each pair ``(XA[i], XB[i])`` is expected to remove (unified
    /// moments): what ``goal="learn"`` maximises (averaged over
    /// ``acquisition_hypotheses()`` when the model fits its lengthscales).
    #[allow(non_snake_case)]
    fn expected_variance_reduction<'py>(
        &self,
        py: Python<'py>,
        XA: &Bound<'py, PyAny>,
        XB: &Bound<'py, PyAny>,
        reference: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.reference_scores(
            py,
            XA,
            XB,
            reference,
            PreferenceModel::expected_variance_reduction,
        )
    }

    /// Expected utility of the better option, ``E max(f(XA[i]), f(XB[i]))`` on the
    /// unified posterior (EUBO, Lin et al. 2022), of each pair: what ``goal="best"``
    /// maximises. The confidence levels enter through the posterior.
    #[allow(non_snake_case)]
    fn expected_best_utility<'py>(
        &self,
        py: Python<'py>,
        XA: &Bound<'py, PyAny>,
        XB: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        self.pair_scores(py, XA, XB, PreferenceModel::expected_best_utility)
    }

    /// Refits the lengthscales (and the answer noise, with ``answer_noise="fit"``, and
    /// the kernel's variance under ``likelihood="graded"``) now (all restarts) and returns
    /// the report: lengthscales (user's units), unit_lengthscales (box widths),
    /// answer_noise, variance, log_evidence, log_prior, iterations, evaluations, starts,
    /// converged. Raises on a model without answers; a
    /// call that raises changes nothing.
    fn fit_hyperparameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.write(py, |m| m.fit_hyperparameters())?;
        report_dict(py, &r)
    }

    /// The posterior of the common scale of the lengthscales: ``(factors, weights)``,
    /// each the posterior weight (EP evidence plus prior) of the current lengthscales
    /// multiplied by the factor (from ``exp(-2)`` to ``exp(2)``; factor 1 always, others
    /// with at least 1% weight). A diagnostic; the queries use
    /// ``acquisition_hypotheses()``. Raises on a model without answers.
    fn lengthscale_hypotheses<'py>(&self, py: Python<'py>) -> PyResult<PointPair<'py>> {
        let h = self.read(py, |m| m.lengthscale_hypotheses())?;
        Ok(factor_weight_arrays(py, h))
    }

    /// The lengthscale hypotheses ``next_query`` and ``best_candidate`` average their
    /// scores over: ``(factors, weights)``. For a model that fits its lengthscales and
    /// holds answers, for ``goal="learn"`` the current lengthscales times ``exp((t - 1) s)``
    /// for ``t = -1, 0, 1`` (``s`` the prior's shared standard deviation, 1), weighted by
    /// the prior's density of ``t``: the fit and two shorter hypotheses, because the fit on
    /// actively chosen pairs leans long; for ``"best"`` and ``"information_gain"`` times
    /// ``exp(t s)``, around the fit. Otherwise ``([1.0], [1.0])``. ``goal`` defaults to the
    /// model's. Why the prior's weights and not the evidence's, and why the lean:
    /// ``docs/hyperparameters.md``.
    #[pyo3(signature = (goal=None))]
    fn acquisition_hypotheses<'py>(
        &self,
        py: Python<'py>,
        goal: Option<&str>,
    ) -> PyResult<PointPair<'py>> {
        let own_goal = self.view(py, |m| m.query_options().goal)?;
        let goal = goal_arg(goal, own_goal)?;
        Ok(factor_weight_arrays(
            py,
            self.view(py, |m| m.acquisition_hypotheses_for(goal))?,
        ))
    }

    /// Why the latest fit scheduled after answers did not run or failed (for example
    /// an EP evidence too large to fit on every answer), or ``None`` if it succeeded.
    /// Such a fit keeps the answers and the previous kernel.
    #[getter]
    fn scheduled_fit_error(&self, py: Python<'_>) -> PyResult<Option<String>> {
        self.view(py, |m| m.scheduled_fit_error().map(str::to_string))
    }

    /// The latest hyperparameter fit (a dict as from ``fit_hyperparameters``), or
    /// ``None`` before the first.
    #[getter]
    fn hyperparameter_report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.view(py, |m| m.hyperparameter_report().cloned())?
            .map(|r| report_dict(py, &r))
            .transpose()
    }

    /// Log marginal likelihood of the answers (0.0 before any answer), approximated by
    /// ``approximation``: ``"ep"`` (expectation propagation, what the lengthscales are
    /// fitted by, the default) or ``"laplace"`` (at the posterior mode).
    #[pyo3(signature = (approximation=None))]
    fn log_evidence(&self, py: Python<'_>, approximation: Option<&str>) -> PyResult<f64> {
        let own = self.view(py, |m| m.hyperparameter_options().approximation)?;
        let a = approximation_arg(approximation, own)?;
        self.read(py, |m| m.log_evidence_with(a))
    }

    /// Its gradient with respect to the log-lengthscales (one entry per lengthscale).
    #[pyo3(signature = (approximation=None))]
    fn log_evidence_gradient<'py>(
        &self,
        py: Python<'py>,
        approximation: Option<&str>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let own = self.view(py, |m| m.hyperparameter_options().approximation)?;
        let a = approximation_arg(approximation, own)?;
        Ok(convert::array1(
            py,
            self.read(py, |m| m.log_evidence_gradient_with(a))?,
        ))
    }

    /// The typed feature space (``uupl.Space``), or ``None`` for a model in a box.
    #[getter(space)]
    fn space_py(&self, py: Python<'_>) -> PyResult<Option<PySpace>> {
        Ok(self.space(py)?.map(|inner| PySpace { inner }))
    }

    /// The best point: the argmax of the posterior mean (``goal="mean"``, the default)
    /// or of the lower confidence bound ``mean - 1.645 sd`` (``goal="confident"``: a
    /// point the model is sure is good), over the model's space or bounds, the box
    /// ``bounds``, or the rows of ``candidates``. Returns a dict: ``point`` (the
    /// coordinates, (d,)), ``values`` (the user's values by feature name, in a model
    /// with a space; else ``None``), ``index`` (the row among ``candidates``, else
    /// ``None``), ``mean``, ``sd`` (unified), ``probability`` (the share of 1000 joint
    /// posterior draws in which it is the largest among the ``competitors`` best points
    /// scored) and ``competitors``. Deterministic for ``seed``. ``candidates`` and the box
    /// ``bounds`` may lie outside the model's own bounds (extrapolation).
    #[pyo3(signature = (goal="mean", seed=None, bounds=None, candidates=None))]
    fn best<'py>(
        &self,
        py: Python<'py>,
        goal: &str,
        seed: Option<&Bound<'py, PyAny>>,
        bounds: Option<&Bound<'py, PyAny>>,
        candidates: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let goal = uupl_core::BestGoal::from_name(goal).py()?;
        let seed = match seed {
            Some(s) => convert::integer("seed", s, 0, i128::from(u64::MAX))? as u64,
            None => 0,
        };
        let best = match (bounds, candidates) {
            (None, None) => self.read(py, |m| m.best(goal, seed))?,
            (Some(b), None) => {
                let b = convert::bounds(b)?;
                self.read(py, |m| m.best_in(&b, goal, seed))?
            }
            (None, Some(c)) => {
                let (x, d) = self.pts("candidates", c)?;
                self.read(py, |m| {
                    m.best_among(Points::named("candidates", &x, d)?, goal, seed)
                })?
            }
            _ => return Err(invalid("give at most one of bounds= or candidates=".into())),
        };
        let out = PyDict::new(py);
        let values = self
            .space(py)?
            .map(|s| decoded(py, &s, &best.point))
            .transpose()?;
        out.set_item("point", convert::array1(py, best.point))?;
        out.set_item("values", values)?;
        out.set_item("index", best.index)?;
        out.set_item("mean", best.mean)?;
        out.set_item("sd", best.sd)?;
        out.set_item("probability", best.probability)?;
        out.set_item("competitors", best.competitors)?;
        Ok(out)
    }

    /// The model's own query goal: ``"learn"`` (the default), ``"best"`` or
    /// ``"information_gain"``; what ``next_query``, ``best_candidate`` and
    /// :class:`ActiveLoop` use when no ``goal`` is given. Stored in the model file; an
    /// unknown name raises, changing nothing.
    #[getter]
    fn goal(&self, py: Python<'_>) -> PyResult<&'static str> {
        self.view(py, |m| m.query_options().goal.name())
    }

    #[setter(goal)]
    fn set_goal(&self, py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let Ok(name) = value.extract::<String>() else {
            return Err(type_error(format!(
                "goal must be a str, got {}",
                value.get_type().name()?
            )));
        };
        let goal = QueryGoal::from_name(&name).py()?;
        self.write(py, |m| {
            m.set_query_options(uupl_core::QueryOptions {
                goal,
                ..m.query_options()
            })
        })
        .map(|_| ())
    }

    /// The box of the inputs (d, 2), or ``None``.
    #[getter]
    fn bounds<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray2<f64>>>> {
        self.view(py, |m| m.bounds().map(<[_]>::to_vec))?
            .map(|b| {
                let flat: Vec<f64> = b.iter().flat_map(|(lo, hi)| [*lo, *hi]).collect();
                convert::array2(py, flat, b.len(), 2)
            })
            .transpose()
    }

    /// The answer noise ``sigma`` (units of the utility, like the levels' ``u``): every
    /// answer at level ``l`` is read as a probit of scale ``sqrt(u_l**2 + sigma**2)``.
    /// Fitted with the lengthscales when the model was built with ``answer_noise="fit"``;
    /// setting a number refits the posterior (not the hyperparameters) and raises, changing
    /// nothing, on a negative or non-finite value.
    #[getter]
    fn answer_noise(&self, py: Python<'_>) -> PyResult<f64> {
        self.view(py, |m| m.answer_noise())
    }

    #[setter(answer_noise)]
    fn set_answer_noise(&self, py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let value = convert::real("answer_noise", value)?;
        self.write(py, |m| m.set_answer_noise(value)).map(|_| ())
    }

    /// When the lengthscales are refitted: ``"fit"`` (every answer), ``"fixed"`` or
    /// ``k`` (every ``k`` answers). Settable.
    #[getter]
    fn hyperparameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        schedule_object(py, self.view(py, |m| m.hyperparameter_options().schedule)?)
    }

    #[setter(hyperparameters)]
    fn set_hyperparameters(&self, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let schedule = schedule_arg(value)?;
        self.write(value.py(), |m| {
            m.set_hyperparameter_options(HyperparameterOptions {
                schedule,
                ..m.hyperparameter_options()
            })
        })
    }

    /// Index of the best of the candidate pairs ``(XA[i], XB[i])`` for ``goal``
    /// (``"learn"`` by default, ``"information_gain"`` or ``"best"``); not an answered
    /// pair unless all are.
    #[pyo3(signature = (XA, XB, goal=None))]
    #[allow(non_snake_case)]
    fn best_candidate(
        &self,
        py: Python<'_>,
        XA: &Bound<'_, PyAny>,
        XB: &Bound<'_, PyAny>,
        goal: Option<&str>,
    ) -> PyResult<usize> {
        let (a, d) = self.pts("XA", XA)?;
        let (b, db) = self.pts("XB", XB)?;
        let own_goal = self.view(py, |m| m.query_options().goal)?;
        let goal = goal_arg(goal, own_goal)?;
        self.read(py, |m| {
            m.next_query_among_for(
                goal,
                Points::named("XA", &a, d)?,
                Points::named("XB", &b, db)?,
            )
        })
    }

    /// Replaces the uncertainty factors (e.g. with calibrated ones) and refits. A graded
    /// model (the default) takes only one common scale for all four levels: calibrated
    /// and designed levels are probit scales (``ValueError`` naming the levels; nothing
    /// changes).
    fn set_levels(&self, py: Python<'_>, levels: &PyLevels) -> PyResult<()> {
        let l = levels.inner;
        self.write(py, |m| m.set_levels(l)).map(|_| ())
    }

    /// Runs Newton again from the current mode, after setting ``max_iterations`` if given
    /// (a converged model takes no iteration). A call that raises changes nothing.
    #[pyo3(signature = (max_iterations=None))]
    fn fit(&self, py: Python<'_>, max_iterations: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let cap = max_iterations.map(iterations_arg).transpose()?;
        self.write(py, |m| {
            let saved = m.newton();
            if let Some(it) = cap {
                m.set_newton(NewtonOptions {
                    max_iterations: it,
                    ..saved
                })?;
            }
            let out = m.fit();
            if out.is_err() {
                m.set_newton(saved)?; // a call that raises changes nothing, the cap included
            }
            out.map(|_| ())
        })
    }

    /// Unique points (M, d) in order of first appearance.
    #[getter]
    fn points<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (p, d) = self.view(py, |m| {
            (m.points().as_slice().to_vec(), m.dim().unwrap_or(0))
        })?;
        let n = p.len().checked_div(d).unwrap_or(0);
        convert::array2(py, p, n, d)
    }

    /// Comparisons (N, 3): winner index, loser index, level.
    #[getter]
    fn comparisons<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let c: Vec<i64> = self.view(py, |m| {
            m.comparisons()
                .iter()
                .flat_map(|c| [c.winner as i64, c.loser as i64, c.level.number() as i64])
                .collect()
        })?;
        let n = c.len() / 3;
        PyArray1::from_vec(py, c).reshape([n, 3])
    }

    /// Whether each comparison (in the order of ``comparisons``) was "no preference" (N,).
    #[getter]
    fn ties<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let t: Vec<bool> = self.view(py, |m| m.comparisons().iter().map(|c| c.tie).collect())?;
        Ok(PyArray1::from_vec(py, t))
    }

    /// The answer likelihood's name (``"probit"``, ``"logistic"``, ``"ordered_probit"``
    /// or ``"graded"``).
    #[getter]
    fn likelihood(&self, py: Python<'_>) -> PyResult<&'static str> {
        use uupl_core::Likelihood;
        self.view(py, |m| m.likelihood().name())
    }

    /// The cuts ``(c0, c1, c2)`` of a ``"graded"`` likelihood (``None`` for the others).
    #[getter]
    fn graded_cuts(&self, py: Python<'_>) -> PyResult<Option<(f64, f64, f64)>> {
        self.view(py, |m| {
            m.likelihood().graded().map(|g| {
                let [a, b, c] = g.cuts();
                (a, b, c)
            })
        })
    }

    /// The answer noise (width) of a ``"graded"`` likelihood (``None`` for the others).
    #[getter]
    fn graded_width(&self, py: Python<'_>) -> PyResult<Option<f64>> {
        self.view(py, |m| m.likelihood().graded().map(|g| g.width()))
    }

    /// The tie band of an ``"ordered_probit"`` likelihood (noise standard deviations),
    /// else ``None``.
    #[getter]
    fn tie_band(&self, py: Python<'_>) -> PyResult<Option<f64>> {
        self.view(py, |m| m.likelihood().tie_band())
    }

    /// MAP latent values ``f`` at the unique points (M,).
    #[getter]
    fn latent_mode<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(convert::array1(py, self.read(py, |m| m.latent_mode())?))
    }

    /// The kernel (``RBF`` or ``Matern``), with the current, possibly fitted,
    /// lengthscales in the user's units.
    #[getter]
    fn kernel<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        kernel_object(py, &self.view(py, |m| m.kernel().clone())?)
    }

    /// The uncertainty factors.
    #[getter]
    fn levels(&self, py: Python<'_>) -> PyResult<PyLevels> {
        Ok(PyLevels::wrap(self.view(py, |m| *m.levels())?))
    }

    /// The GMM scaling, or ``None``.
    #[getter]
    fn gmm(&self, py: Python<'_>) -> PyResult<Option<PyGmm>> {
        Ok(self
            .view(py, |m| m.gmm().copied())?
            .map(|g| PyGmm { inner: g }))
    }

    /// Feature dimension, once known: from ``bounds``, ``space``, an ARD kernel or the first answer
    /// (``None`` before); every point of every call must have it.
    #[getter(dim)]
    fn dim_py(&self, py: Python<'_>) -> PyResult<Option<usize>> {
        self.dim(py)
    }

    /// The ``u`` the information gain uses now.
    #[getter]
    fn acquisition_u(&self, py: Python<'_>) -> PyResult<f64> {
        self.view(py, |m| m.acquisition_u())
    }

    /// The latest Newton fit: iterations, residual, log_posterior, step_halvings,
    /// restarted, converged, space (``"pair"``, ``"point"`` or ``"sparse"``: where
    /// Newton iterated) and, for the sparse model, inducing (the points it used).
    #[getter]
    fn fit_report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.view(py, |m| m.fit_report())?;
        let d = PyDict::new(py);
        d.set_item("iterations", r.iterations)?;
        d.set_item("residual", r.residual)?;
        d.set_item("log_posterior", r.log_posterior)?;
        d.set_item("step_halvings", r.step_halvings)?;
        d.set_item("restarted", r.restarted)?;
        d.set_item("converged", r.converged)?;
        d.set_item("space", r.space.name())?;
        if let uupl_core::SolverSpace::Sparse { inducing } = r.space {
            d.set_item("inducing", inducing)?;
        }
        Ok(d)
    }

    /// The sparse model's inducing points: ``(indices into points, residual)``, the
    /// indices in the order they were chosen and the largest prior variance they leave
    /// unexplained at a stored point; ``None`` unless the model is fitted sparse.
    #[getter]
    fn inducing_points<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Option<(Bound<'py, numpy::PyArray1<u64>>, f64)>> {
        Ok(self.view(py, |m| m.inducing_points())?.map(|(idx, res)| {
            let idx: Vec<u64> = idx.into_iter().map(|i| i as u64).collect();
            (numpy::PyArray1::from_vec(py, idx), res)
        }))
    }

    /// Versioned JSON of the whole model; ``PreferenceModel.from_json`` restores it exactly.
    fn to_json(&self, py: Python<'_>) -> PyResult<String> {
        self.view(py, |m| m.to_json())
    }

    /// Reads a model written by ``to_json``: the JSON text, or the path of a file that
    /// holds it (a ``str`` not starting with ``{``, or any ``os.PathLike``);
    /// ``FormatVersionError`` for unknown versions, ``OSError`` for an unreadable file.
    /// A ``str`` that names no file and reads as other JSON (``"[1, 2]"``, ``"3"``), or a
    /// file that holds it, raises ``FormatError`` (a ``ValueError``): not a model file.
    /// Stored answers are kept as they are, even outside the model's bounds (a file
    /// written before answers were checked against them).
    #[staticmethod]
    pub(crate) fn from_json(py: Python<'_>, s: &Bound<'_, PyAny>) -> PyResult<Self> {
        let text = model_text(py, s)?;
        Self::from_json_text(py, &text)
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, (String,)> {
        Ok((
            py.get_type::<PyModel>().getattr("from_json")?,
            (self.to_json(py)?,),
        ))
    }

    fn __len__(&self, py: Python<'_>) -> PyResult<usize> {
        self.view(py, |m| m.len())
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        self.view(py, |m| {
            format!(
                "PreferenceModel({} comparisons, {} unique points, dim={}, kernel={}, gmm={})",
                m.len(),
                if m.dim().is_some() {
                    m.points().len()
                } else {
                    0
                },
                m.dim().map_or("None".to_string(), |d| d.to_string()),
                uupl_core::Kernel::kind(m.kernel()),
                if m.gmm().is_some() { "on" } else { "off" }
            )
        })
    }
}
