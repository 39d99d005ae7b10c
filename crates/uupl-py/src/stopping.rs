//! `uupl.AdaptiveStop`: the paper's adaptive query count.

use numpy::PyArray2;
use pyo3::prelude::*;

use crate::convert::{Count, Real, Seed};
use uupl_core::{AdaptiveStop, Points};

use crate::convert;
use crate::errors::OrPy;
use crate::model::PyModel;

/// The adaptive query rule (paper Sec. IV-C): ``initial`` answers, then ``batch`` more
/// while the relative drop of the mean unified variance over probe points,
/// ``1 - mean Var'(x) / mean k(x, x)``, is below ``threshold``; at most ``max_queries``.
///
/// Examples
/// --------
/// >>> import uupl
/// >>> rule = uupl.AdaptiveStop(initial=20, batch=5, threshold=0.5, max_queries=60)
/// >>> m = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
/// >>> probe = uupl.AdaptiveStop.probe_box([[-5.0, 5.0]], n=128, seed=0)
/// >>> rule.variance_drop(m, probe)
/// 0.0
/// >>> rule.should_ask_more(20, 0.3), rule.should_ask_more(20, 0.6), rule.should_ask_more(22, 0.9)
/// (True, False, True)
#[pyclass(name = "AdaptiveStop", module = "uupl", frozen)]
#[derive(Clone)]
pub struct PyAdaptiveStop {
    inner: AdaptiveStop,
}

#[pymethods]
impl PyAdaptiveStop {
    #[new]
    #[pyo3(signature = (initial=Count(20), batch=Count(5), threshold=Real(uupl_core::stopping::DEFAULT_VARIANCE_DROP), max_queries=Count(100)), text_signature = "(initial=20, batch=5, threshold=..., max_queries=100)")]
    fn new(initial: Count, batch: Count, threshold: Real, max_queries: Count) -> PyResult<Self> {
        let Real(threshold) = threshold;
        let Count(initial) = initial;
        let Count(batch) = batch;
        let Count(max_queries) = max_queries;
        Ok(Self {
            inner: AdaptiveStop::new(initial, batch, threshold, max_queries).py()?,
        })
    }

    /// Answers before the first check.
    #[getter]
    fn initial(&self) -> usize {
        self.inner.initial()
    }

    /// Answers per extra round.
    #[getter]
    fn batch(&self) -> usize {
        self.inner.batch()
    }

    /// Relative variance drop at which querying stops.
    #[getter]
    fn threshold(&self) -> f64 {
        self.inner.threshold()
    }

    /// Hard cap on the number of answers.
    #[getter]
    fn max_queries(&self) -> usize {
        self.inner.max_queries()
    }

    /// ``n`` probe points uniform in the box ``bounds`` ((d, 2) rows of ``[lo, hi]``),
    /// deterministic for ``seed``; returns an ``(n, d)`` array.
    #[staticmethod]
    #[pyo3(signature = (bounds, n=Count(512), seed=Seed(0)), text_signature = "(bounds, n=512, seed=0)")]
    fn probe_box<'py>(
        py: Python<'py>,
        bounds: &Bound<'py, PyAny>,
        n: Count,
        seed: Seed,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let Count(n) = n;
        let Seed(seed) = seed;
        let b = convert::bounds(bounds)?;
        let d = b.len();
        let data = AdaptiveStop::probe_box(&b, n, seed).py()?;
        convert::array2(py, data, n, d.max(1))
    }

    /// Relative drop of the mean unified variance of ``model`` over the rows of
    /// ``points`` from the prior (0.0 for a model without answers); the same for every
    /// rule, so also callable on the class.
    #[staticmethod]
    fn variance_drop(py: Python<'_>, model: &PyModel, points: &Bound<'_, PyAny>) -> PyResult<f64> {
        let (x, d) = model.points_arg("points", points)?;
        model.read(py, |m| {
            AdaptiveStop::variance_drop(m, Points::named("points", &x, d)?)
        })
    }

    /// Mean unified variance of ``model`` over the rows of ``points``.
    #[staticmethod]
    fn mean_unified_variance(
        py: Python<'_>,
        model: &PyModel,
        points: &Bound<'_, PyAny>,
    ) -> PyResult<f64> {
        let (x, d) = model.points_arg("points", points)?;
        model.read(py, |m| {
            AdaptiveStop::mean_unified_variance(m, Points::named("points", &x, d)?)
        })
    }

    /// Whether to ask another query after ``n_answers`` answers at variance drop ``drop``.
    fn should_ask_more(&self, n_answers: Count, drop: Real) -> bool {
        self.inner.should_ask_more(n_answers.0, drop.0)
    }

    /// Pickle and copy: the constructor's arguments.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> convert::Reduced<'py, (usize, usize, f64, usize)> {
        let r = &self.inner;
        Ok((
            py.get_type::<PyAdaptiveStop>().into_any(),
            (r.initial(), r.batch(), r.threshold(), r.max_queries()),
        ))
    }

    fn __eq__(&self, other: &Self) -> bool {
        let (a, b) = (&self.inner, &other.inner);
        (
            a.initial(),
            a.batch(),
            a.threshold().to_bits(),
            a.max_queries(),
        ) == (
            b.initial(),
            b.batch(),
            b.threshold().to_bits(),
            b.max_queries(),
        )
    }

    fn __repr__(&self) -> String {
        format!(
            "AdaptiveStop(initial={}, batch={}, threshold={}, max_queries={})",
            self.inner.initial(),
            self.inner.batch(),
            self.inner.threshold(),
            self.inner.max_queries()
        )
    }
}
