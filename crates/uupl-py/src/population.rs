//! `uupl.Population`: the population prior fitted from earlier participants' models
//! (core: `uupl_core::population`).

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use uupl_core::{Points, Population, PopulationOptions};

use crate::convert;
use crate::errors::{detached, invalid, type_error, OrPy};
use crate::model::{Model, PyModel};

/// A population of earlier participants: the hierarchical model ``f_i = g + h_i`` fitted
/// to their answers, and the prior a new participant's model starts from
/// (``uupl.PreferenceModel(bounds=..., population=pop)``).
#[pyclass(name = "Population", module = "uupl._uupl", frozen)]
pub struct PyPopulation {
    pub(crate) inner: Population,
}

#[pymethods]
impl PyPopulation {
    /// Fits the population of ``models`` (a list of ``uupl.PreferenceModel`` with answers,
    /// of one dimension, bounds and likelihood).
    #[staticmethod]
    #[pyo3(signature = (models, *, inducing=convert::Count(uupl_core::population::DEFAULT_POPULATION_INDUCING), fit=true, split=convert::Real(0.5)))]
    fn from_models(
        py: Python<'_>,
        models: &Bound<'_, PyAny>,
        inducing: convert::Count,
        fit: bool,
        split: convert::Real,
    ) -> PyResult<Self> {
        let (inducing, split) = (inducing.0, split.0);
        let list = models
            .try_iter()
            .map_err(|_| type_error("models must be a list of uupl.PreferenceModel".into()))?;
        let mut cores: Vec<Model> = Vec::new();
        for (i, item) in list.enumerate() {
            let item = item?;
            let m = item.cast::<PyModel>().map_err(|_| {
                type_error(format!(
                    "models[{i}] must be a uupl.PreferenceModel, got {}",
                    item.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                ))
            })?;
            cores.push(m.get().view(py, Clone::clone)?);
        }
        let opts = PopulationOptions {
            inducing,
            fit,
            split,
            ..PopulationOptions::default()
        };
        let inner = detached(py, || {
            let refs: Vec<&Model> = cores.iter().collect();
            Population::from_models(&refs, &opts)
        })?;
        Ok(Self { inner })
    }

    /// The population's summary at ``x`` (n, d): a dict of arrays ``mean`` (posterior
    /// mean of the shared function), ``sd`` (its posterior standard deviation) and
    /// ``spread`` (root mean square of the earlier participants' posterior deviations from
    /// it: small where people agree), and the float ``deviation_sd``.
    fn summary<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
        let d = self.inner.dim();
        let (data, dim) = convert::points("x", x, Some(d))?;
        if dim != d {
            return Err(invalid(format!(
                "x must have shape (n, {d}), got {dim} columns"
            )));
        }
        let s = detached(py, || self.inner.summary(Points::new(&data, d)?))?;
        let out = PyDict::new(py);
        out.set_item("mean", convert::array1(py, s.mean))?;
        out.set_item("sd", convert::array1(py, s.sd))?;
        out.set_item("spread", convert::array1(py, s.spread))?;
        out.set_item("deviation_sd", s.deviation_sd)?;
        Ok(out)
    }

    /// What the fit found: ``shared_variance``, ``deviation_variance``, ``split``
    /// (their ratio to the total), ``lengthscales`` (the shared function's),
    /// ``deviation_lengthscales`` (the deviations'), ``log_evidence``, ``evaluations``,
    /// ``inducing``, ``people`` and ``answers``.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let r = self.inner.report();
        let out = PyDict::new(py);
        out.set_item("shared_variance", r.shared_variance)?;
        out.set_item("deviation_variance", r.deviation_variance)?;
        out.set_item(
            "split",
            r.shared_variance / (r.shared_variance + r.deviation_variance),
        )?;
        out.set_item("lengthscales", convert::array1(py, r.lengthscales.clone()))?;
        out.set_item(
            "deviation_lengthscales",
            convert::array1(py, r.deviation_lengthscales.clone()),
        )?;
        out.set_item("log_evidence", r.log_evidence)?;
        out.set_item("evaluations", r.evaluations)?;
        out.set_item("inducing", r.inducing)?;
        out.set_item("people", r.people)?;
        out.set_item("answers", r.answers)?;
        Ok(out)
    }

    /// The dimension of the points.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// The box shared by the earlier participants' models (a list of ``(lo, hi)``), or
    /// ``None``.
    #[getter]
    fn bounds<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyList>>> {
        self.inner
            .bounds()
            .map(|b| PyList::new(py, b.iter().copied()))
            .transpose()
    }

    /// The number of earlier participants.
    fn __len__(&self) -> usize {
        self.inner.report().people
    }

    fn __repr__(&self) -> String {
        let r = self.inner.report();
        format!(
            "Population(people={}, answers={}, shared_variance={:.3}, deviation_variance={:.3})",
            r.people, r.answers, r.shared_variance, r.deviation_variance
        )
    }
}

/// The model `model` with the population's prior (for `PreferenceModel(population=...)`).
pub(crate) fn with_population(model: Model, population: &Bound<'_, PyAny>) -> PyResult<Model> {
    let pop = population.cast::<PyPopulation>().map_err(|_| {
        type_error(format!(
            "population must be a uupl.Population, got {}",
            population
                .get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })?;
    model.with_population(&pop.get().inner).py()
}
