//! The one place where core errors become Python exceptions.
//!
//! The exception classes live in `uupl/errors.py` (so they can derive from both
//! `UuplError` and `ValueError`); this module looks them up and raises them.

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use uupl_core::UuplError;

fn class_name(e: &UuplError) -> &'static str {
    match e {
        UuplError::NotConverged { .. } => "NotConvergedError",
        UuplError::UnknownVersion { .. } => "FormatVersionError",
        UuplError::Format(_) => "FormatError",
        UuplError::Numerical { .. } => "NumericalError",
        _ => "InvalidInputError",
    }
}

/// Converts a core error into the matching `uupl.errors` exception.
pub fn to_py(e: UuplError) -> PyErr {
    Python::attach(|py| {
        let raised = (|| -> PyResult<PyErr> {
            let cls = py.import("uupl.errors")?.getattr(class_name(&e))?;
            let exc = cls.call1((e.to_string(),))?;
            if let UuplError::NotConverged {
                iterations,
                residual,
                tolerance,
            } = e
            {
                exc.setattr("iterations", iterations)?;
                exc.setattr("residual", residual)?;
                exc.setattr("tolerance", tolerance)?;
            }
            Ok(PyErr::from_value(exc))
        })();
        raised.unwrap_or_else(|_| PyValueError::new_err(e.to_string()))
    })
}

/// `?`-friendly conversion of core results.
pub trait OrPy<T> {
    /// Maps the error with [`to_py`].
    fn py(self) -> PyResult<T>;
}

impl<T> OrPy<T> for uupl_core::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// A `ValueError` subclass `InvalidInputError` with `msg`.
pub fn invalid(msg: String) -> PyErr {
    to_py(UuplError::InvalidParameter {
        name: "argument",
        reason: msg,
    })
}

/// A plain `TypeError`.
pub fn type_error(msg: String) -> PyErr {
    PyTypeError::new_err(msg)
}
