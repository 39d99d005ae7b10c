//! `uupl.RBF`.

use pyo3::prelude::*;
use pyo3::types::PyFloat;
use uupl_core::{Kernel, Rbf, RbfScales};

use crate::convert;
use crate::errors::{invalid, OrPy};

/// RBF kernel ``k(x, y) = variance * exp(-gamma * ||x - y||^2)``.
///
/// Give exactly one of ``gamma`` or ``lengthscale`` (``gamma = 1 / (2 lengthscale^2)``).
/// A sequence instead of a number gives one value per dimension (ARD).
///
/// Parameters
/// ----------
/// gamma : float or array_like, optional
/// lengthscale : float or array_like, optional
/// variance : float, default 1.0
///
/// Examples
/// --------
/// >>> import uupl
/// >>> k = uupl.RBF(gamma=0.5)
/// >>> round(float(k([[0.0, 0.0]], [[1.0, 1.0]])[0, 0]), 6)
/// 0.367879
#[pyclass(name = "RBF", module = "uupl", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyRbf {
    pub inner: Rbf,
}

fn scalar_or_vec(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Result<f64, Vec<f64>>> {
    if obj.is_instance_of::<PyFloat>()
        || obj.extract::<i64>().is_ok() && !obj.is_instance_of::<pyo3::types::PyBool>()
    {
        return Ok(Ok(obj.extract::<f64>()?));
    }
    if obj.is_instance_of::<pyo3::types::PyBool>() {
        return Err(crate::errors::type_error(format!(
            "{name} must be a number or a sequence of numbers, got a bool"
        )));
    }
    Ok(Err(convert::vector(name, obj)?))
}

#[pymethods]
impl PyRbf {
    #[new]
    #[pyo3(signature = (gamma=None, lengthscale=None, variance=1.0))]
    fn new(
        gamma: Option<&Bound<'_, PyAny>>,
        lengthscale: Option<&Bound<'_, PyAny>>,
        variance: f64,
    ) -> PyResult<Self> {
        let k = match (gamma, lengthscale) {
            (Some(g), None) => match scalar_or_vec("gamma", g)? {
                Ok(g) => Rbf::from_gamma(g),
                Err(v) => Rbf::ard_from_gammas(&v),
            },
            (None, Some(l)) => match scalar_or_vec("lengthscale", l)? {
                Ok(l) => Rbf::from_lengthscale(l),
                Err(v) => Rbf::ard_from_lengthscales(&v),
            },
            _ => return Err(invalid("give exactly one of gamma= or lengthscale=".into())),
        }
        .py()?;
        Ok(Self {
            inner: k.with_variance(variance).py()?,
        })
    }

    /// ``gamma`` (a float, or an array for ARD).
    #[getter]
    fn gamma<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match self.inner.scales() {
            RbfScales::Isotropic(g) => Ok(PyFloat::new(py, *g).into_any()),
            RbfScales::Ard(g) => Ok(convert::array1(py, g.clone()).into_any()),
        }
    }

    /// ``lengthscale = 1 / sqrt(2 gamma)`` (a float, or an array for ARD).
    #[getter]
    fn lengthscale<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let l = |g: f64| (0.5 / g).sqrt();
        match self.inner.scales() {
            RbfScales::Isotropic(g) => Ok(PyFloat::new(py, l(*g)).into_any()),
            RbfScales::Ard(g) => {
                Ok(convert::array1(py, g.iter().map(|&x| l(x)).collect()).into_any())
            }
        }
    }

    /// Prior variance ``k(x, x)``.
    #[getter]
    fn variance(&self) -> f64 {
        self.inner.variance()
    }

    /// Kernel matrix between the rows of ``X`` (n, d) and ``Y`` (m, d).
    #[pyo3(name = "__call__")]
    fn call<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        y: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let dim = self.inner.dim();
        let (xs, dx) = convert::points("X", x, dim)?;
        let (ys, dy) = convert::points("Y", y, dim.or(Some(dx)))?;
        if dx != dy || dim.is_some_and(|d| d != dx) {
            return Err(invalid(format!(
                "X and Y must have the same number of columns as the kernel (X: {dx}, Y: {dy})"
            )));
        }
        let (n, m) = (xs.len() / dx, ys.len() / dy);
        let mut out = Vec::with_capacity(n * m);
        for a in xs.chunks(dx) {
            for b in ys.chunks(dy) {
                out.push(self.inner.eval(a, b));
            }
        }
        Ok(convert::array2(py, out, n, m)?.into_any())
    }

    fn __repr__(&self) -> String {
        match self.inner.scales() {
            RbfScales::Isotropic(g) => {
                format!("RBF(gamma={g}, variance={})", self.inner.variance())
            }
            RbfScales::Ard(g) => format!("RBF(gamma={g:?}, variance={})", self.inner.variance()),
        }
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }
}
