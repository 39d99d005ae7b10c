//! `uupl.PreferenceModel`: each method converts, calls the core without the GIL, converts.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use uupl_core::{
    AcquisitionScale, Level, NewtonOptions, Points, PreferenceModel, Rbf, UncertaintyLevels,
};

use crate::convert;
use crate::errors::{invalid, OrPy};
use crate::kernel::PyRbf;
use crate::levels::{level, PyGmm, PyLevels};

/// Gaussian-process reward model learned from comparisons with confidence levels
/// (uncertainty-unified preference learning).
///
/// Parameters
/// ----------
/// kernel : RBF
/// levels : UncertaintyLevels, optional
///     Default: ``UncertaintyLevels.design(kernel)`` (rising branch).
/// gmm : GmmScaling or None, default GmmScaling()
///     ``None`` switches the uncertainty-weighted variance scaling off.
/// acquisition_u : float, optional
///     Fixed ``u`` in the information gain.
/// acquisition_level : int, optional
///     Use ``u`` of this level in the information gain. With neither, the median ``u`` of
///     the answers so far is used (``u_2`` before any answer).
/// tolerance : float, default 1e-6
///     Newton stops when its decrement (the distance from the exact mode in posterior
///     standard deviations) is at most ``tolerance``; a fit that cannot reach it raises
///     ``NotConvergedError`` and changes nothing.
/// max_iterations : int, default 100
///     An integer in 1..2**32.
///
/// Every scale ``u_l`` must lie within ``uupl.SCALE_RANGE`` (1e-3 .. 1e6) prior standard
/// deviations of the kernel; otherwise the constructor raises ``InvalidInputError``.
///
/// Examples
/// --------
/// >>> import numpy as np, uupl
/// >>> m = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
/// >>> m.add([1.0, 0.0], [-1.0, 0.0], level=1)
/// >>> mean, var = m.predict(np.array([[1.0, 0.0], [-1.0, 0.0]]))
/// >>> bool(mean[0] > mean[1])
/// True
#[pyclass(name = "PreferenceModel", module = "uupl")]
pub struct PyModel {
    inner: PreferenceModel<Rbf>,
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
        (None, None) => Ok(AcquisitionScale::MedianOfAnswers),
        (Some(u), None) => Ok(AcquisitionScale::Fixed(u)),
        (None, Some(l)) => Ok(AcquisitionScale::Level(level_arg("acquisition_level", l)?)),
        _ => Err(invalid(
            "give at most one of acquisition_u= and acquisition_level=".into(),
        )),
    }
}

impl PyModel {
    fn dim(&self) -> Option<usize> {
        self.inner.dim()
    }

    fn pts(&self, name: &'static str, obj: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize)> {
        let (data, d) = convert::points(name, obj, self.dim())?;
        Points::named(name, &data, d).py()?;
        Ok((data, d))
    }

    /// Points argument checked against this model's dimension (for other bindings).
    pub(crate) fn points_arg(
        &self,
        name: &'static str,
        obj: &Bound<'_, PyAny>,
    ) -> PyResult<(Vec<f64>, usize)> {
        self.pts(name, obj)
    }

    /// The core model.
    pub(crate) fn core(&self) -> &PreferenceModel<Rbf> {
        &self.inner
    }
}

/// `(mean (n,), cov (n, n))`.
type MeanCov<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);
/// `(xa (d,), xb (d,))`.
type PointPair<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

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

#[pymethods]
impl PyModel {
    #[new]
    #[pyo3(signature = (kernel, levels=None, gmm=Some(PyGmm { inner: uupl_core::GmmScaling::default() }), acquisition_u=None, acquisition_level=None, tolerance=uupl_core::laplace::DEFAULT_TOLERANCE, max_iterations=None))]
    fn new(
        kernel: &PyRbf,
        levels: Option<&PyLevels>,
        gmm: Option<PyGmm>,
        acquisition_u: Option<f64>,
        acquisition_level: Option<&Bound<'_, PyAny>>,
        tolerance: f64,
        max_iterations: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let max_iterations = match max_iterations {
            Some(it) => iterations_arg(it)?,
            None => uupl_core::laplace::DEFAULT_MAX_ITERATIONS,
        };
        let lv = match levels {
            Some(l) => l.inner,
            None => UncertaintyLevels::design(&kernel.inner).py()?,
        };
        let inner = PreferenceModel::new(kernel.inner.clone(), lv)
            .with_gmm(gmm.map(|g| g.inner))
            .with_acquisition(acquisition(acquisition_u, acquisition_level)?)
            .py()?
            .with_newton(NewtonOptions {
                tolerance,
                max_iterations,
            })
            .py()?;
        inner.validate().py()?;
        Ok(Self { inner })
    }

    /// Records "``winner`` is preferred to ``loser`` with confidence ``level``" (1 very
    /// confident .. 4 very uncertain) and refits. Bad input raises and changes nothing.
    #[pyo3(signature = (winner, loser, level))]
    fn add(
        &mut self,
        py: Python<'_>,
        winner: &Bound<'_, PyAny>,
        loser: &Bound<'_, PyAny>,
        level: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let (w, l) = (
            convert::point("winner", winner)?,
            convert::point("loser", loser)?,
        );
        let lv = level_arg("level", level)?;
        let m = &mut self.inner;
        py.detach(|| m.add(&w, &l, lv)).py().map(|_| ())
    }

    /// Records a batch: row ``i`` of ``winners`` (n, d) beat row ``i`` of ``losers`` with
    /// ``levels[i]``; one refit. All rows are checked before anything changes.
    fn add_many(
        &mut self,
        py: Python<'_>,
        winners: &Bound<'_, PyAny>,
        losers: &Bound<'_, PyAny>,
        levels: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let (w, dw) = self.pts("winners", winners)?;
        let (l, dl) = self.pts("losers", losers)?;
        let lv: Vec<Level> = convert::integers("levels", levels, 1, 4)?
            .into_iter()
            .map(level)
            .collect::<PyResult<_>>()?;
        let m = &mut self.inner;
        py.detach(|| {
            m.add_many(
                Points::named("winners", &w, dw)?,
                Points::named("losers", &l, dl)?,
                &lv,
            )
        })
        .py()
        .map(|_| ())
    }

    /// Posterior mean and variance at the rows of ``X`` (n, d); the unified variance
    /// ``Var / G^2`` unless ``unified=False``.
    #[pyo3(signature = (X, unified=true))]
    #[allow(non_snake_case)]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
        unified: bool,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let (x, d) = self.pts("X", X)?;
        let m = &self.inner;
        let p = py.detach(|| m.predict(Points::named("X", &x, d)?)).py()?;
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
        let m = &self.inner;
        Ok(convert::array1(
            py,
            py.detach(|| m.predict_mean(Points::named("X", &x, d)?))
                .py()?,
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
        let m = &self.inner;
        let (mean, cov) = py
            .detach(|| m.predict_cov(Points::named("X", &x, d)?, unified))
            .py()?;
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
        let (a, b) = (convert::point("xa", xa)?, convert::point("xb", xb)?);
        let m = &self.inner;
        let p = py.detach(|| m.predict_pair(&a, &b, unified)).py()?;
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
            self.inner
                .gmm_factor(Points::named("X", &x, d).py()?)
                .py()?,
        ))
    }

    /// Information gain in bits (paper Eq. 15-18) of each pair ``(XA[i], XB[i])``.
    #[allow(non_snake_case)]
    fn information_gain<'py>(
        &self,
        py: Python<'py>,
        XA: &Bound<'py, PyAny>,
        XB: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (a, da) = self.pts("XA", XA)?;
        let (b, db) = self.pts("XB", XB)?;
        let m = &self.inner;
        Ok(convert::array1(
            py,
            py.detach(|| {
                m.information_gain(Points::named("XA", &a, da)?, Points::named("XB", &b, db)?)
            })
            .py()?,
        ))
    }

    /// The next query ``(xa, xb)``: the pair with the largest information gain in the box
    /// ``bounds`` (d, 2) (random screening plus local refinement, deterministic for
    /// ``seed``), or among ``candidates=(XA, XB)``.
    #[pyo3(signature = (bounds=None, seed=None, candidates=None), text_signature = "(self, bounds=None, seed=0, candidates=None)")]
    fn next_query<'py>(
        &self,
        py: Python<'py>,
        bounds: Option<&Bound<'py, PyAny>>,
        seed: Option<&Bound<'py, PyAny>>,
        candidates: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>)>,
    ) -> PyResult<PointPair<'py>> {
        let seed = match seed {
            Some(s) => convert::integer("seed", s, 0, i128::from(u64::MAX))? as u64,
            None => 0,
        };
        let m = &self.inner;
        let (a, b) = match (bounds, candidates) {
            (Some(bd), None) => {
                let bd = convert::bounds(bd)?;
                py.detach(|| m.next_query(&bd, seed)).py()?
            }
            (None, Some((xa, xb))) => {
                let (a, d) = self.pts("XA", &xa)?;
                let (b, db) = self.pts("XB", &xb)?;
                let i = py
                    .detach(|| {
                        m.next_query_among(
                            Points::named("XA", &a, d)?,
                            Points::named("XB", &b, db)?,
                        )
                    })
                    .py()?;
                (
                    a[i * d..(i + 1) * d].to_vec(),
                    b[i * d..(i + 1) * d].to_vec(),
                )
            }
            _ => {
                return Err(invalid(
                    "give exactly one of bounds= or candidates=(XA, XB)".into(),
                ))
            }
        };
        Ok((convert::array1(py, a), convert::array1(py, b)))
    }

    /// Index of the best of the candidate pairs ``(XA[i], XB[i])``.
    #[allow(non_snake_case)]
    fn best_candidate(
        &self,
        py: Python<'_>,
        XA: &Bound<'_, PyAny>,
        XB: &Bound<'_, PyAny>,
    ) -> PyResult<usize> {
        let (a, d) = self.pts("XA", XA)?;
        let (b, db) = self.pts("XB", XB)?;
        let m = &self.inner;
        py.detach(|| m.next_query_among(Points::named("XA", &a, d)?, Points::named("XB", &b, db)?))
            .py()
    }

    /// Replaces the uncertainty factors (e.g. with calibrated ones) and refits.
    fn set_levels(&mut self, py: Python<'_>, levels: &PyLevels) -> PyResult<()> {
        let (m, l) = (&mut self.inner, levels.inner);
        py.detach(|| m.set_levels(l)).py().map(|_| ())
    }

    /// Runs Newton again from the current mode, after setting ``max_iterations`` if given
    /// (a converged model takes no iteration). A call that raises changes nothing.
    #[pyo3(signature = (max_iterations=None))]
    fn fit(&mut self, py: Python<'_>, max_iterations: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let saved = self.inner.newton();
        if let Some(it) = max_iterations {
            let it = iterations_arg(it)?;
            let tol = saved.tolerance;
            self.inner
                .set_newton(NewtonOptions {
                    tolerance: tol,
                    max_iterations: it,
                })
                .py()?;
        }
        let m = &mut self.inner;
        let out = py.detach(|| m.fit());
        if out.is_err() {
            m.set_newton(saved).py()?; // a call that raises changes nothing, the cap included
        }
        out.py().map(|_| ())
    }

    /// Unique points (M, d) in order of first appearance.
    #[getter]
    fn points<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = self.inner.points();
        let d = self.dim().unwrap_or(0);
        convert::array2(
            py,
            p.as_slice().to_vec(),
            p.as_slice().len().checked_div(d).unwrap_or(0),
            d,
        )
    }

    /// Comparisons (N, 3): winner index, loser index, level.
    #[getter]
    fn comparisons<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let c: Vec<i64> = self
            .inner
            .comparisons()
            .iter()
            .flat_map(|c| [c.winner as i64, c.loser as i64, c.level.number() as i64])
            .collect();
        PyArray1::from_vec(py, c).reshape([self.inner.len(), 3])
    }

    /// MAP latent values ``f`` at the unique points (M,).
    #[getter]
    fn latent_mode<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(convert::array1(py, self.inner.latent_mode().py()?))
    }

    /// The kernel.
    #[getter]
    fn kernel(&self) -> PyRbf {
        PyRbf {
            inner: self.inner.kernel().clone(),
        }
    }

    /// The uncertainty factors.
    #[getter]
    fn levels(&self) -> PyLevels {
        PyLevels::wrap(*self.inner.levels())
    }

    /// The GMM scaling, or ``None``.
    #[getter]
    fn gmm(&self) -> Option<PyGmm> {
        self.inner.gmm().map(|g| PyGmm { inner: *g })
    }

    /// Feature dimension, once known (``None`` before the first answer).
    #[getter(dim)]
    fn dim_py(&self) -> Option<usize> {
        self.dim()
    }

    /// The ``u`` the information gain uses now.
    #[getter]
    fn acquisition_u(&self) -> f64 {
        self.inner.acquisition_u()
    }

    /// The latest Newton fit: iterations, residual, log_posterior, step_halvings, converged.
    #[getter]
    fn fit_report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.inner.fit_report();
        let d = PyDict::new(py);
        d.set_item("iterations", r.iterations)?;
        d.set_item("residual", r.residual)?;
        d.set_item("log_posterior", r.log_posterior)?;
        d.set_item("step_halvings", r.step_halvings)?;
        d.set_item("restarted", r.restarted)?;
        d.set_item("converged", r.converged)?;
        Ok(d)
    }

    /// Versioned JSON of the whole model; ``PreferenceModel.from_json`` restores it exactly.
    fn to_json(&self) -> String {
        self.inner.to_json()
    }

    /// Reads a model written by ``to_json`` (``FormatVersionError`` for unknown versions).
    #[staticmethod]
    fn from_json(s: &str) -> PyResult<Self> {
        Ok(Self {
            inner: PreferenceModel::<Rbf>::from_json(s).py()?,
        })
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        Ok((
            py.get_type::<PyModel>().getattr("from_json")?,
            (self.inner.to_json(),),
        ))
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "PreferenceModel({} comparisons, {} unique points, dim={}, gmm={})",
            self.inner.len(),
            if self.dim().is_some() {
                self.inner.points().len()
            } else {
                0
            },
            self.dim().map_or("None".to_string(), |d| d.to_string()),
            if self.inner.gmm().is_some() {
                "on"
            } else {
                "off"
            }
        )
    }
}
