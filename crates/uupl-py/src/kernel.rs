//! `uupl.RBF` and `uupl.Matern`: two Python classes over one core kernel enum
//! ([`AnyKernel`]), so a model holds either.

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt};
use uupl_core::{AnyKernel, Kernel, Lengthscales, Matern, Nu, Rbf, RbfScales};

use crate::convert::{self, Real};
use crate::errors::{detached, invalid, type_error, OrPy};

fn scalar_or_vec(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Result<f64, Vec<f64>>> {
    if obj.is_instance_of::<PyBool>() {
        return Err(type_error(format!(
            "{name} must be a number or a sequence of numbers, got a bool"
        )));
    }
    // a Python or numpy number (not a sequence): one value, by the one number rule
    if obj.is_instance_of::<PyFloat>()
        || obj.is_instance_of::<PyInt>()
        || !obj.hasattr("__len__")?
    {
        return Ok(Ok(convert::real(name, obj)?));
    }
    Ok(Err(convert::vector(name, obj)?))
}

/// A float for an isotropic kernel, an array for ARD.
fn scalar_or_array<'py>(py: Python<'py>, iso: Option<f64>, ard: &[f64]) -> Bound<'py, PyAny> {
    match iso {
        Some(v) => PyFloat::new(py, v).into_any(),
        None => convert::array1(py, ard.to_vec()).into_any(),
    }
}

/// The kernel matrix between the rows of `x` and `y`.
fn gram<'py>(
    py: Python<'py>,
    k: &AnyKernel,
    x: &Bound<'py, PyAny>,
    y: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let dim = k.dim();
    let (xs, dx) = convert::points("X", x, dim)?;
    let (ys, dy) = convert::points("Y", y, dim.or(Some(dx)))?;
    if dx != dy || dim.is_some_and(|d| d != dx) {
        return Err(invalid(format!(
            "X and Y must have the same number of columns as the kernel (X: {dx}, Y: {dy})"
        )));
    }
    let (n, m) = (xs.len() / dx, ys.len() / dy);
    let out = detached(py, || {
        uupl_core::Points::named("X", &xs, dx)?;
        uupl_core::Points::named("Y", &ys, dy)?;
        uupl_core::limits::check_cells("kernel matrix: rows of X x rows of Y", n, m)?;
        let mut out = Vec::with_capacity(n * m);
        for a in xs.chunks(dx) {
            for b in ys.chunks(dy) {
                out.push(k.eval(a, b));
            }
        }
        Ok(out)
    })?;
    Ok(convert::array2(py, out, n, m)?.into_any())
}

fn unset(class: &str) -> PyErr {
    invalid(format!(
        "this {class} has no lengthscale yet: give lengthscale=, or pass it to a \
         PreferenceModel with bounds=, which starts it at the prior's centre and fits it"
    ))
}

/// RBF kernel ``k(x, y) = variance * exp(-gamma * ||x - y||^2)``.
///
/// Give at most one of ``gamma`` or ``lengthscale`` (``gamma = 1 / (2 lengthscale^2)``).
/// A sequence instead of a number gives one value per dimension (ARD). With neither, the
/// kernel has no lengthscale yet: a ``PreferenceModel(kernel, bounds=...)`` starts it as
/// ARD at the lengthscale prior's centre and fits it.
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
    /// The kernel (lengthscale 1 as a placeholder when `given` is false).
    pub inner: Rbf,
    /// Whether the user gave a width.
    pub given: bool,
}

#[pymethods]
impl PyRbf {
    #[new]
    #[pyo3(signature = (gamma=None, lengthscale=None, variance=Real(1.0)), text_signature = "(gamma=None, lengthscale=None, variance=1.0)")]
    fn new(
        gamma: Option<&Bound<'_, PyAny>>,
        lengthscale: Option<&Bound<'_, PyAny>>,
        variance: Real,
    ) -> PyResult<Self> {
        let Real(variance) = variance;
        let given = gamma.is_some() || lengthscale.is_some();
        let k = match (gamma, lengthscale) {
            (Some(g), None) => match scalar_or_vec("gamma", g)? {
                Ok(g) => Rbf::from_gamma(g),
                Err(v) => Rbf::ard_from_gammas(&v),
            },
            (None, Some(l)) => match scalar_or_vec("lengthscale", l)? {
                Ok(l) => Rbf::from_lengthscale(l),
                Err(v) => Rbf::ard_from_lengthscales(&v),
            },
            (None, None) => Rbf::from_lengthscale(1.0),
            _ => return Err(invalid("give at most one of gamma= or lengthscale=".into())),
        }
        .py()?;
        Ok(Self {
            inner: k.with_variance(variance).py()?,
            given,
        })
    }

    /// ``gamma`` (a float, or an array for ARD; ``None`` before a width is set).
    #[getter]
    fn gamma<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        if !self.given {
            return None;
        }
        Some(match self.inner.scales() {
            RbfScales::Isotropic(g) => scalar_or_array(py, Some(*g), &[]),
            RbfScales::Ard(g) => scalar_or_array(py, None, g),
        })
    }

    /// ``lengthscale = 1 / sqrt(2 gamma)`` in the units of the inputs (a float, or an
    /// array for ARD; ``None`` before a width is set).
    #[getter]
    fn lengthscale<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.given
            .then(|| lengthscale_of(py, &AnyKernel::Rbf(self.inner.clone())))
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
        if !self.given {
            return Err(unset("RBF"));
        }
        gram(py, &AnyKernel::Rbf(self.inner.clone()), x, y)
    }

    fn __repr__(&self) -> String {
        let v = self.inner.variance();
        if !self.given {
            return format!("RBF(lengthscale=None, variance={v})");
        }
        match self.inner.scales() {
            RbfScales::Isotropic(g) => format!("RBF(gamma={g}, variance={v})"),
            RbfScales::Ard(g) => format!("RBF(gamma={g:?}, variance={v})"),
        }
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner && self.given == other.given
    }

    /// Pickle and copy: the constructor's arguments (``gamma`` exact as floats).
    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, Bound<'py, PyAny>> {
        let args = (self.gamma(py), py.None(), self.inner.variance());
        Ok((
            py.get_type::<PyRbf>().into_any(),
            args.into_pyobject(py)?.into_any(),
        ))
    }
}

/// Matern kernel ``k(x, y) = variance * phi_nu(r)``, ``r = ||(x - y) / lengthscale||``,
/// with smoothness ``nu`` 0.5 (exponential), 1.5 or 2.5 (R&W Eq. 4.14-4.17).
///
/// A sequence for ``lengthscale`` gives one value per dimension (ARD). Without it, the
/// kernel has no lengthscale yet: a ``PreferenceModel(kernel, bounds=...)`` starts it as
/// ARD at the lengthscale prior's centre and fits it.
///
/// Parameters
/// ----------
/// nu : float, default 2.5
///     0.5, 1.5 or 2.5.
/// lengthscale : float or array_like, optional
/// variance : float, default 1.0
///
/// Examples
/// --------
/// >>> import math, uupl
/// >>> k = uupl.Matern(nu=0.5, lengthscale=2.0)
/// >>> abs(float(k([[0.0]], [[1.0]])[0, 0]) - math.exp(-0.5)) < 1e-15
/// True
#[pyclass(name = "Matern", module = "uupl", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyMatern {
    /// The kernel (lengthscale 1 as a placeholder when `given` is false).
    pub inner: Matern,
    /// Whether the user gave a lengthscale.
    pub given: bool,
}

#[pymethods]
impl PyMatern {
    #[new]
    #[pyo3(signature = (nu=Real(2.5), lengthscale=None, variance=Real(1.0)), text_signature = "(nu=2.5, lengthscale=None, variance=1.0)")]
    fn new(nu: Real, lengthscale: Option<&Bound<'_, PyAny>>, variance: Real) -> PyResult<Self> {
        let (Real(nu), Real(variance)) = (nu, variance);
        let nu = Nu::from_value(nu).py()?;
        let k = match lengthscale {
            Some(l) => match scalar_or_vec("lengthscale", l)? {
                Ok(l) => Matern::new(nu, l),
                Err(v) => Matern::ard(nu, &v),
            },
            None => Matern::new(nu, 1.0),
        }
        .py()?;
        Ok(Self {
            inner: k.with_variance(variance).py()?,
            given: lengthscale.is_some(),
        })
    }

    /// The smoothness (0.5, 1.5 or 2.5).
    #[getter]
    fn nu(&self) -> f64 {
        self.inner.nu().value()
    }

    /// The lengthscale in the units of the inputs (a float, or an array for ARD; ``None``
    /// before one is set).
    #[getter]
    fn lengthscale<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.given
            .then(|| lengthscale_of(py, &AnyKernel::Matern(self.inner.clone())))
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
        if !self.given {
            return Err(unset("Matern"));
        }
        gram(py, &AnyKernel::Matern(self.inner.clone()), x, y)
    }

    fn __repr__(&self) -> String {
        let (nu, v) = (self.inner.nu().value(), self.inner.variance());
        match (self.given, self.inner.lengthscales()) {
            (false, _) => format!("Matern(nu={nu}, lengthscale=None, variance={v})"),
            (true, Lengthscales::Isotropic(l)) => {
                format!("Matern(nu={nu}, lengthscale={l}, variance={v})")
            }
            (true, Lengthscales::Ard(l)) => {
                format!("Matern(nu={nu}, lengthscale={l:?}, variance={v})")
            }
        }
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner && self.given == other.given
    }

    /// Pickle and copy: the constructor's arguments (exact as floats).
    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, Bound<'py, PyAny>> {
        let args = (
            self.inner.nu().value(),
            self.lengthscale(py),
            self.inner.variance(),
        );
        Ok((
            py.get_type::<PyMatern>().into_any(),
            args.into_pyobject(py)?.into_any(),
        ))
    }
}

/// The lengthscale(s) of `k`: a float for an isotropic kernel, an array for ARD.
fn lengthscale_of<'py>(py: Python<'py>, k: &AnyKernel) -> Bound<'py, PyAny> {
    let from_gamma = |g: f64| (0.5 / g).sqrt();
    match k {
        AnyKernel::Rbf(r) => match r.scales() {
            RbfScales::Isotropic(g) => scalar_or_array(py, Some(from_gamma(*g)), &[]),
            RbfScales::Ard(g) => {
                let ls: Vec<f64> = g.iter().map(|&x| from_gamma(x)).collect();
                scalar_or_array(py, None, &ls)
            }
        },
        AnyKernel::Matern(m) => match m.lengthscales() {
            Lengthscales::Isotropic(l) => scalar_or_array(py, Some(*l), &[]),
            Lengthscales::Ard(ls) => scalar_or_array(py, None, ls),
        },
        AnyKernel::Mixed(m) => lengthscale_of(py, m.base()),
        AnyKernel::Population(p) => lengthscale_of(py, p.deviation()),
    }
}

/// A kernel argument: an `RBF` or a `Matern`, and whether its width was given.
pub fn kernel_arg(obj: &Bound<'_, PyAny>) -> PyResult<(AnyKernel, bool)> {
    if let Ok(k) = obj.cast::<PyRbf>() {
        let k = k.get();
        return Ok((AnyKernel::Rbf(k.inner.clone()), k.given));
    }
    if let Ok(k) = obj.cast::<PyMatern>() {
        let k = k.get();
        return Ok((AnyKernel::Matern(k.inner.clone()), k.given));
    }
    Err(type_error(format!(
        "kernel must be uupl.RBF or uupl.Matern, got {}",
        obj.get_type().name()?
    )))
}

/// The Python object for a core kernel (its width set). A mixed kernel (a model with a
/// space of categorical features) is shown as its base, whose lengthscales are also the
/// categorical features' (one per feature, in the space's order).
pub fn kernel_object<'py>(py: Python<'py>, k: &AnyKernel) -> PyResult<Bound<'py, PyAny>> {
    match k {
        AnyKernel::Mixed(m) => kernel_object(py, m.base()),
        // a population prior shows its per-person deviation kernel (lengthscales and scale)
        AnyKernel::Population(p) => kernel_object(py, p.deviation()),
        AnyKernel::Rbf(r) => Ok(Bound::new(
            py,
            PyRbf {
                inner: r.clone(),
                given: true,
            },
        )?
        .into_any()),
        AnyKernel::Matern(m) => Ok(Bound::new(
            py,
            PyMatern {
                inner: m.clone(),
                given: true,
            },
        )?
        .into_any()),
    }
}
