//! The one place where core errors become Python exceptions.
//!
//! The exception classes live in `uupl/errors.py` (so they can derive from both
//! `UuplError` and `ValueError`); this module looks them up and raises them.

use std::panic::{catch_unwind, AssertUnwindSafe};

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

/// Converts a core error into the matching `uupl.errors` exception; a value of the wrong
/// kind for its feature ([`UuplError::FeatureType`]) is a plain `TypeError`, as for any
/// other argument of the wrong type.
pub fn to_py(e: UuplError) -> PyErr {
    if matches!(e, UuplError::FeatureType { .. }) {
        return PyTypeError::new_err(e.to_string());
    }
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

/// Runs `f`, turning a panic into [`UuplError::Numerical`] (raised as `NumericalError`):
/// the last resort of the binding boundary, so that no panic reaches Python as a
/// `BaseException`. A panic is a bug (each one found is fixed where it arises); the core
/// restores a model that panicked while changing, so the call changes nothing.
pub fn guarded<T, E: From<UuplError>>(f: impl FnOnce() -> Result<T, E>) -> Result<T, E> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|payload| Err(panic_error(payload).into()))
}

/// The [`UuplError::Numerical`] of a caught panic, with its message.
pub fn panic_error(payload: Box<dyn std::any::Any + Send>) -> UuplError {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into());
    UuplError::Numerical {
        what: "internal error",
        reason: format!(
            "{what} (a bug in uupl: please report it with the call that raised; the call \
             changed nothing)"
        ),
    }
}

/// `f` without the GIL, [`guarded`], its error raised as a `uupl.errors` exception: every
/// heavy call of the bindings goes through here.
pub fn detached<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> uupl_core::Result<T> + Send,
) -> PyResult<T> {
    py.detach(|| guarded(f)).py()
}
