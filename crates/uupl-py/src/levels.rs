//! `uupl.UncertaintyLevels`, `uupl.GmmScaling`, `uupl.calibrate`, `uupl.calibrate_graded`,
//! `uupl.delta_f_lap`.

use pyo3::prelude::*;
use pyo3::types::PyDict;
use uupl_core::{Level, LevelDesign, UncertaintyLevels};

use crate::convert::{self, Real};
use crate::errors::{detached, invalid, OrPy};
use crate::kernel::kernel_arg;

/// Parses a level number.
pub fn level(n: i64) -> PyResult<Level> {
    Level::from_number(n).py()
}

fn design(
    branch: &str,
    fractions: Option<Vec<f64>>,
    reference_sq_dist: f64,
) -> PyResult<LevelDesign> {
    let mut d = LevelDesign::by_name(branch)
        .py()?
        .with_reference_sq_dist(reference_sq_dist);
    if let Some(f) = fractions {
        let f: [f64; 4] = f.try_into().map_err(|f: Vec<f64>| {
            invalid(format!("fractions must have 4 entries, got {}", f.len()))
        })?;
        d = d.with_fractions(f);
    }
    d.validate().py()?;
    Ok(d)
}

/// Uncertainty factors ``u_1 .. u_4`` of the four confidence levels (1 very confident ..
/// 4 very uncertain): the likelihood of an answer is ``Phi((f_winner - f_loser) / u_l)``.
///
/// Parameters
/// ----------
/// u : array_like of 4 positive floats
///
/// Examples
/// --------
/// >>> import uupl
/// >>> levels = uupl.UncertaintyLevels.design(uupl.RBF(gamma=0.5))
/// >>> bool(levels.u[0] > levels.u[3])   # rising branch: u shrinks with the level
/// True
#[pyclass(name = "UncertaintyLevels", module = "uupl", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyLevels {
    pub inner: UncertaintyLevels,
    report: Option<uupl_core::CalibrationReport>,
}

impl PyLevels {
    pub fn wrap(inner: UncertaintyLevels) -> Self {
        Self {
            inner,
            report: None,
        }
    }
}

#[pymethods]
impl PyLevels {
    #[new]
    fn new(u: &Bound<'_, PyAny>) -> PyResult<Self> {
        let v = convert::vector("u", u)?;
        let a: [f64; 4] = v.try_into().map_err(|v: Vec<f64>| {
            invalid(format!(
                "u must have 4 entries (levels 1..4), got {}",
                v.len()
            ))
        })?;
        Ok(Self::wrap(UncertaintyLevels::new(a).py()?))
    }

    /// Designs the levels from the ``Delta f_Lap(u)`` curve of a reference pair.
    ///
    /// Parameters
    /// ----------
    /// kernel : RBF or Matern
    ///     Only its variance and correlation function matter: the reference pair is
    ///     placed in lengthscale units, so the design does not depend on the
    ///     lengthscales.
    /// branch : {"rising", "decreasing"}, default "rising"
    ///     "rising" is the design of the authors' code (uncertain answers are near-ties);
    ///     "decreasing" is the paper's printed design (uncertain answers carry little).
    /// fractions : sequence of 4 floats, optional
    ///     Fractions of the peak gap, ``1 >= q1 > q2 > q3 > q4 > 0``. Defaults
    ///     ``(1, 2/3, 1/3, 0.05)`` rising, ``(1, 2/3, 1/3, 1e-3)`` decreasing.
    /// reference_sq_dist : float, default 2.0
    ///     Squared distance of the reference pair, in lengthscales.
    #[staticmethod]
    #[pyo3(signature = (kernel, branch="rising", fractions=None, reference_sq_dist=Real(2.0)), text_signature = "(kernel, branch='rising', fractions=None, reference_sq_dist=2.0)")]
    fn design(
        kernel: &Bound<'_, PyAny>,
        branch: &str,
        fractions: Option<&Bound<'_, PyAny>>,
        reference_sq_dist: Real,
    ) -> PyResult<Self> {
        let (k, _) = kernel_arg(kernel)?;
        let fractions = fractions
            .map(|f| convert::vector("fractions", f))
            .transpose()?;
        let Real(reference_sq_dist) = reference_sq_dist;
        Ok(Self::wrap(
            design(branch, fractions, reference_sq_dist)?
                .levels(&k)
                .py()?,
        ))
    }

    /// The same ``u`` for every level (``sqrt(2)`` reproduces BoTorch's PairwiseGP).
    #[staticmethod]
    fn constant(u: Real) -> PyResult<Self> {
        Ok(Self::wrap(UncertaintyLevels::constant(u.0).py()?))
    }

    /// ``u_1 .. u_4`` as an array of shape (4,).
    #[getter]
    fn u<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        convert::array1(py, self.inner.as_array().to_vec())
    }

    /// What calibration found and adjusted (a dict), or ``None`` for levels that were not
    /// calibrated.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(r) = &self.report else {
            return Ok(None);
        };
        let dict = PyDict::new(py);
        dict.set_item("counts", r.counts.to_vec())?;
        dict.set_item("mean_gaps", r.mean_gaps.to_vec())?;
        dict.set_item("raw_fractions", r.raw_fractions.to_vec())?;
        dict.set_item("fractions", r.fractions.to_vec())?;
        dict.set_item("kept_default", r.kept_default.to_vec())?;
        let pooled: Vec<Vec<u32>> = r
            .pooled
            .iter()
            .map(|g| g.iter().map(|l| u32::from(l.number())).collect())
            .collect();
        dict.set_item("pooled", pooled)?;
        dict.set_item("adjustments", r.adjustments.clone())?;
        Ok(Some(dict))
    }

    fn __repr__(&self) -> String {
        format!("UncertaintyLevels({:?})", self.inner.as_array())
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }

    /// Pickle and copy: the scales (exact as floats) and the calibration report.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> convert::Reduced<'py, (Vec<f64>, Option<String>)> {
        let report = self
            .report
            .as_ref()
            .map(|r| serde_json::to_string(r).expect("a report serializes"));
        Ok((
            py.get_type::<PyLevels>().getattr("_from_state")?,
            (self.inner.as_array().to_vec(), report),
        ))
    }

    /// Rebuilds pickled levels (see ``__reduce__``).
    #[staticmethod]
    fn _from_state(u: &Bound<'_, PyAny>, report: Option<&str>) -> PyResult<Self> {
        let mut levels = Self::new(u)?;
        levels.report = report
            .map(serde_json::from_str::<uupl_core::CalibrationReport>)
            .transpose()
            .map_err(|e| invalid(format!("a pickled calibration report: {e}")))?;
        Ok(levels)
    }
}

/// Uncertainty-weighted GMM scaling of the predictive variance:
/// ``G(x) = 1 + sum_i sum_k w(l_i) N(x; x_i^k, width^2 I)`` and ``Var' = Var / G^2``.
///
/// Parameters
/// ----------
/// weights : sequence of 4 floats, default (1.0, 0.8, 0.5, 0.3)
///     ``w_1 > w_2 > w_3 > w_4 > 0``.
/// width : float, default 0.63
///     In lengthscales: distances are measured in the kernel's lengthscale-normalised
///     coordinates ``x_i / l_i``, so ``G`` does not depend on the inputs' units.
#[pyclass(name = "GmmScaling", module = "uupl", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyGmm {
    pub inner: uupl_core::GmmScaling,
}

#[pymethods]
impl PyGmm {
    #[new]
    #[pyo3(signature = (weights=None, width=Real(uupl_core::gmm::DEFAULT_GMM_WIDTH)), text_signature = "(weights=None, width=0.63)")]
    fn new(weights: Option<&Bound<'_, PyAny>>, width: Real) -> PyResult<Self> {
        let Real(width) = width;
        let w = match weights {
            None => uupl_core::gmm::DEFAULT_GMM_WEIGHTS,
            Some(w) => convert::vector("weights", w)?
                .try_into()
                .map_err(|v: Vec<f64>| {
                    invalid(format!("weights must have 4 entries, got {}", v.len()))
                })?,
        };
        Ok(Self {
            inner: uupl_core::GmmScaling::new(w, width).py()?,
        })
    }

    /// ``w_1 .. w_4``.
    #[getter]
    fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<f64>> {
        convert::array1(py, self.inner.weights().to_vec())
    }

    /// Component width ``s``.
    #[getter]
    fn width(&self) -> f64 {
        self.inner.width()
    }

    /// Pickle and copy: the constructor's arguments, exact as floats.
    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, (Vec<f64>, f64)> {
        Ok((
            py.get_type::<PyGmm>().into_any(),
            (self.inner.weights().to_vec(), self.inner.width()),
        ))
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }

    fn __repr__(&self) -> String {
        format!(
            "GmmScaling(weights={:?}, width={})",
            self.inner.weights(),
            self.inner.width()
        )
    }
}

/// User calibration (paper Algorithm 1).
///
/// Parameters
/// ----------
/// gaps : array_like (n,)
///     ``|f_calib(x1) - f_calib(x2)|`` of each calibration pair.
/// levels : array_like of int (n,)
///     The level (1..4) the person chose for each pair.
/// f_range : float
///     ``max f_calib - min f_calib``.
/// kernel : RBF or Matern
///     The kernel of the model the levels are for.
/// branch : {"rising", "decreasing"}, default "rising"
/// defaults : UncertaintyLevels, optional
///     Scales an unused level keeps (default: the design for ``kernel``).
///
/// Returns
/// -------
/// UncertaintyLevels
///     With ``.report``: counts, mean gaps, fractions, which levels kept their default,
///     pooled levels and a list of adjustments.
#[pyfunction]
#[pyo3(signature = (gaps, levels, f_range, kernel, branch="rising", defaults=None))]
pub fn calibrate(
    py: Python<'_>,
    gaps: &Bound<'_, PyAny>,
    levels: &Bound<'_, PyAny>,
    f_range: Real,
    kernel: &Bound<'_, PyAny>,
    branch: &str,
    defaults: Option<&PyLevels>,
) -> PyResult<PyLevels> {
    let Real(f_range) = f_range;
    let (kernel, _) = kernel_arg(kernel)?;
    let g = convert::vector("gaps", gaps)?;
    let lv: Vec<Level> = convert::integers("levels", levels, 1, 4)?
        .into_iter()
        .map(level)
        .collect::<PyResult<_>>()?;
    let d = design(branch, None, uupl_core::levels::REFERENCE_SQ_DIST)?;
    let defaults = match defaults {
        Some(l) => l.inner,
        None => d.levels(&kernel).py()?,
    };
    let cal = detached(py, || {
        uupl_core::calibrate(&g, &lv, f_range, &d, &kernel, &defaults)
    })?;
    Ok(PyLevels {
        inner: cal.levels,
        report: Some(cal.report),
    })
}

/// The MAP gap ``Delta f_Lap(u)`` of one comparison between two points with kernel
/// correlation ``k12`` under prior variance ``variance`` (paper Fig. 4).
#[pyfunction]
#[pyo3(signature = (u, k12, variance=Real(1.0)), text_signature = "(u, k12, variance=1.0)")]
pub fn delta_f_lap(py: Python<'_>, u: Real, k12: Real, variance: Real) -> PyResult<f64> {
    detached(py, || uupl_core::delta_f_lap(u.0, k12.0, variance.0))
}

/// A person's graded cuts and answer noise, from their calibration answers
/// (``uupl.calibrate_graded``). Build a model with them by
/// ``PreferenceModel(..., graded_cuts=cal.cuts, graded_width=cal.width)``.
///
/// Attributes
/// ----------
/// cuts : tuple of 3 floats
///     ``c0 > c1 > c2 > 0``, in the graded likelihood's units (prior standard deviations
///     of ``f`` with unit levels).
/// width : float
///     The answer noise ``w``.
/// counts : tuple of 4 ints
///     Calibration answers per level (1 very confident .. 4 very uncertain).
/// log_likelihood : float
///     The log-likelihood of the calibration answers under ``cuts`` and ``width``.
#[pyclass(name = "GradedCalibration", module = "uupl", frozen)]
pub struct PyGradedCalibration {
    inner: uupl_core::GradedCalibration,
}

#[pymethods]
impl PyGradedCalibration {
    /// ``c0 > c1 > c2``.
    #[getter]
    fn cuts(&self) -> (f64, f64, f64) {
        let [a, b, c] = self.inner.graded.cuts();
        (a, b, c)
    }

    /// The answer noise ``w``.
    #[getter]
    fn width(&self) -> f64 {
        self.inner.graded.width()
    }

    /// Calibration answers per level.
    #[getter]
    fn counts(&self) -> (usize, usize, usize, usize) {
        let [a, b, c, d] = self.inner.counts;
        (a, b, c, d)
    }

    /// The log-likelihood of the calibration answers at the result.
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.inner.log_likelihood
    }

    /// ``{"cuts": [c0, c1, c2], "width": w, "counts": [...], "log_likelihood": ll}``
    /// (what a study session stores).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("cuts", self.inner.graded.cuts().to_vec())?;
        d.set_item("width", self.inner.graded.width())?;
        d.set_item("counts", self.inner.counts.to_vec())?;
        d.set_item("log_likelihood", self.inner.log_likelihood)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "GradedCalibration(cuts={:?}, width={}, counts={:?}, log_likelihood={})",
            self.inner.graded.cuts(),
            self.inner.graded.width(),
            self.inner.counts,
            self.inner.log_likelihood
        )
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }

    /// Pickle and copy: every field, exact as floats.
    fn __reduce__<'py>(
        &self,
        py: Python<'py>,
    ) -> convert::Reduced<'py, (Vec<f64>, f64, Vec<usize>, f64)> {
        Ok((
            py.get_type::<PyGradedCalibration>()
                .getattr("_from_state")?,
            (
                self.inner.graded.cuts().to_vec(),
                self.inner.graded.width(),
                self.inner.counts.to_vec(),
                self.inner.log_likelihood,
            ),
        ))
    }

    /// Rebuilds a pickled calibration (see ``__reduce__``).
    #[staticmethod]
    fn _from_state(
        cuts: Vec<f64>,
        width: f64,
        counts: Vec<usize>,
        log_likelihood: f64,
    ) -> PyResult<Self> {
        let cuts: [f64; 3] = cuts
            .try_into()
            .map_err(|_| invalid("a pickled graded calibration needs 3 cuts".into()))?;
        let counts: [usize; 4] = counts
            .try_into()
            .map_err(|_| invalid("a pickled graded calibration needs 4 counts".into()))?;
        Ok(Self {
            inner: uupl_core::GradedCalibration {
                graded: uupl_core::Graded::new(cuts, width).py()?,
                counts,
                log_likelihood,
            },
        })
    }
}

/// The graded likelihood's cuts and answer noise for one person, from the same
/// calibration answers as ``calibrate`` (paper Algorithm 1's data).
///
/// Each gap is put in the graded likelihood's units as ``(gap / f_range) d_max`` (the
/// whole range is the level design's largest gap ``d_max = 0.61``), and the cuts and
/// width are the maximum a posteriori of the chosen levels under the graded model (either
/// side: only ``|gap|`` is known), with a log-normal prior of sd 1 around the default cuts
/// (0.51, 0.305, 0.10) and width 0.10: a level never or rarely chosen keeps about its
/// default, well-answered levels follow the data.
///
/// Parameters
/// ----------
/// gaps : array_like (n,)
///     ``|f_calib(x1) - f_calib(x2)|`` of each calibration pair (finite, in
///     ``[0, f_range]``).
/// levels : array_like of int (n,)
///     The level (1..4) the person chose for each pair.
/// f_range : float
///     ``max f_calib - min f_calib`` (positive).
///
/// Returns
/// -------
/// GradedCalibration
///     ``cuts``, ``width``, ``counts``, ``log_likelihood``; build a model with
///     ``PreferenceModel(..., graded_cuts=cal.cuts, graded_width=cal.width)``.
///
/// Raises
/// ------
/// InvalidInputError
///     No answers, gaps and levels of different lengths, a gap that is not finite or lies
///     outside ``[0, f_range]``, a level outside 1..4, or ``f_range <= 0``.
///
/// Examples
/// --------
/// >>> import uupl
/// >>> cal = uupl.calibrate_graded([0.9, 0.7, 0.5, 0.45, 0.3, 0.2, 0.1, 0.05],
/// ...                             [1, 1, 2, 2, 3, 3, 4, 4], 1.0)
/// >>> c0, c1, c2 = cal.cuts
/// >>> bool(c0 > c1 > c2 > 0)
/// True
/// >>> m = uupl.PreferenceModel(bounds=[[0, 1]], graded_cuts=cal.cuts, graded_width=cal.width)
/// >>> m.graded_cuts == cal.cuts
/// True
#[pyfunction]
pub fn calibrate_graded(
    py: Python<'_>,
    gaps: &Bound<'_, PyAny>,
    levels: &Bound<'_, PyAny>,
    f_range: Real,
) -> PyResult<PyGradedCalibration> {
    let Real(f_range) = f_range;
    let g = convert::vector("gaps", gaps)?;
    // checked before the levels' dtype: an empty list reads as an array of floats
    if g.is_empty() && levels.len().is_ok_and(|n| n == 0) {
        return Err(invalid(
            "calibrate_graded needs at least one answer (gaps and levels are empty); \
             without answers use the default cuts"
                .into(),
        ));
    }
    let lv: Vec<Level> = convert::integers("levels", levels, 1, 4)?
        .into_iter()
        .map(level)
        .collect::<PyResult<_>>()?;
    let inner = detached(py, || uupl_core::calibrate_graded(&g, &lv, f_range))?;
    Ok(PyGradedCalibration { inner })
}
