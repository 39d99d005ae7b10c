//! numpy in, numpy out: every shape and dtype check of the bindings.

use numpy::{PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyString;
use pyo3::Borrowed;

use crate::errors::{invalid, type_error, OrPy};

/// Any array-like of real numbers as a contiguous `f64` array (copy only when needed).
/// Strings, booleans, complex and object arrays are a `TypeError` naming `name`.
/// `numpy.asarray(obj)` and its dtype kind; a string or anything numpy cannot convert is
/// a `TypeError` saying `name` must be an array of `what`.
fn numpy_array<'py>(
    name: &str,
    what: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<(Bound<'py, PyAny>, String)> {
    if obj.is_instance_of::<PyString>() {
        return Err(type_error(format!(
            "{name} must be an array of {what}, got a string"
        )));
    }
    let arr = obj
        .py()
        .import("numpy")?
        .call_method1("asarray", (obj,))
        .map_err(|e| type_error(format!("{name} must be an array of {what}: {e}")))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    Ok((arr, kind))
}

fn as_f64<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<(Vec<usize>, Vec<f64>)> {
    let np = obj.py().import("numpy")?;
    let (arr, kind) = numpy_array(name, "numbers", obj)?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        return Err(type_error(format!(
            "{name} must be an array of real numbers, got dtype {}",
            arr.getattr("dtype")?
        )));
    }
    let arr = np.call_method1("ascontiguousarray", (arr, "float64"))?;
    let arr = arr
        .cast_into::<PyArrayDyn<f64>>()
        .map_err(|e| type_error(format!("{name}: {e}")))?;
    let ro = arr.readonly();
    let shape = ro.shape().to_vec();
    let data = ro
        .as_slice()
        .map_err(|e| type_error(format!("{name}: {e}")))?
        .to_vec();
    Ok((shape, data))
}

/// A 2-D array `(rows, cols)` of any values (NaN allowed: the caller checks), row major.
pub fn matrix(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<(usize, usize, Vec<f64>)> {
    let (shape, data) = as_f64(name, obj)?;
    match shape.as_slice() {
        [r, c] => Ok((*r, *c, data)),
        s => Err(invalid(format!(
            "{name} must be a 2-D array (rows, columns), got shape {s:?}"
        ))),
    }
}

/// A batch of points `(n, d)`; a 1-D array of length `n` counts as `n` points of dimension
/// 1 (only when the model's dimension is 1 or not yet known).
pub fn points(
    name: &str,
    obj: &Bound<'_, PyAny>,
    dim: Option<usize>,
) -> PyResult<(Vec<f64>, usize)> {
    let (shape, data) = as_f64(name, obj)?;
    match shape.as_slice() {
        [_, d] => Ok((data, *d)),
        [_] if dim.is_none_or(|d| d == 1) => Ok((data, 1)),
        [n] => Err(invalid(format!(
            "{name} must have shape (n, {}), got a 1-D array of length {n}",
            dim.unwrap_or(1)
        ))),
        s => Err(invalid(format!(
            "{name} must be a 2-D array of shape (n, d), got shape {s:?}"
        ))),
    }
}

/// One point `(d,)`.
pub fn point(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let (shape, data) = as_f64(name, obj)?;
    match shape.as_slice() {
        [_] => Ok(data),
        [] => Ok(data), // a scalar is a point of dimension 1
        s => Err(invalid(format!(
            "{name} must be a 1-D array (one point), got shape {s:?}"
        ))),
    }
}

/// A 1-D array of numbers.
pub fn vector(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
    let (shape, data) = as_f64(name, obj)?;
    match shape.as_slice() {
        [_] => Ok(data),
        s => Err(invalid(format!(
            "{name} must be a 1-D array, got shape {s:?}"
        ))),
    }
}

/// An array of integers (levels): integer dtypes only, one rule with [`integer`]. Floats
/// (even `2.0`) and booleans are a `TypeError`; each value is checked against `lo..=hi`
/// (an `InvalidInputError` naming `name[i]` and the range).
pub fn integers(name: &str, obj: &Bound<'_, PyAny>, lo: i64, hi: i64) -> PyResult<Vec<i64>> {
    let (arr, kind) = numpy_array(name, "integers", obj)?;
    let dtype = arr.getattr("dtype")?;
    if !matches!(kind.as_str(), "i" | "u") {
        return Err(type_error(format!(
            "{name} must be an array of integers, got dtype {dtype} (convert with .astype(int))"
        )));
    }
    let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
    if shape.len() != 1 {
        return Err(invalid(format!(
            "{name} must be a 1-D array, got shape {shape:?}"
        )));
    }
    let values: Vec<i128> = arr.call_method0("tolist")?.extract()?;
    values
        .into_iter()
        .enumerate()
        .map(|(i, v)| in_range(&format!("{name}[{i}]"), v, lo, hi))
        .collect()
}

/// A 1-D array of booleans (numpy `bool` dtype, or a list of `True`/`False`); other
/// dtypes are a `TypeError`.
pub fn booleans(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<bool>> {
    let (arr, kind) = numpy_array(name, "booleans", obj)?;
    if kind != "b" {
        let dtype = arr.getattr("dtype")?;
        return Err(type_error(format!(
            "{name} must be an array of booleans, got dtype {dtype}"
        )));
    }
    let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
    if shape.len() != 1 {
        return Err(invalid(format!(
            "{name} must be a 1-D array, got shape {shape:?}"
        )));
    }
    arr.call_method0("tolist")?.extract()
}

fn in_range(name: &str, v: i128, lo: i64, hi: i64) -> PyResult<i64> {
    if v < i128::from(lo) || v > i128::from(hi) {
        return Err(invalid(format!("{name} must lie in {lo}..={hi}, got {v}")));
    }
    Ok(v as i64)
}

/// One integer argument in `lo..=hi` (`i128` so that `u64` seeds fit): Python `int` or
/// numpy integer; `bool` and floats are a `TypeError`, values outside the range an
/// `InvalidInputError` naming `name` and the range.
pub fn integer(name: &str, obj: &Bound<'_, PyAny>, lo: i128, hi: i128) -> PyResult<i128> {
    let type_name = obj.get_type().name()?.to_string();
    if matches!(type_name.as_str(), "bool" | "bool_") {
        return Err(type_error(format!("{name} must be an integer, not a bool")));
    }
    let index = obj
        .call_method0("__index__")
        .map_err(|_| type_error(format!("{name} must be an integer, got {type_name}")))?;
    let v: i128 = index
        .extract()
        .map_err(|_| invalid(format!("{name} must lie in {lo}..={hi}, got {index}")))?;
    if v < lo || v > hi {
        return Err(invalid(format!("{name} must lie in {lo}..={hi}, got {v}")));
    }
    Ok(v)
}

/// Box bounds `(d, 2)`, checked by the core's one box rule
/// ([`uupl_core::check_bounds`]: finite `lo < hi` with a finite width).
pub fn bounds(obj: &Bound<'_, PyAny>) -> PyResult<Vec<(f64, f64)>> {
    let (shape, data) = as_f64("bounds", obj)?;
    let b: Vec<(f64, f64)> = match shape.as_slice() {
        [_, 2] => data.chunks(2).map(|c| (c[0], c[1])).collect(),
        [2] => vec![(data[0], data[1])],
        s => {
            return Err(invalid(format!(
                "bounds must have shape (d, 2) (one (lo, hi) row per dimension), got shape {s:?}"
            )))
        }
    };
    uupl_core::check_bounds(&b).py()?;
    Ok(b)
}

/// `Vec` to a 1-D numpy array.
pub fn array1<'py>(py: Python<'py>, v: Vec<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, v)
}

/// Row-major `Vec` to an `(n, d)` numpy array.
pub fn array2<'py>(
    py: Python<'py>,
    v: Vec<f64>,
    n: usize,
    d: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    PyArray1::from_vec(py, v).reshape([n, d])
}

/// A seed argument: an integer in `0..=2**64-1` (`bool` and floats are a `TypeError`,
/// other values an `InvalidInputError`; PyO3 notes the argument's name).
#[derive(Debug, Clone, Copy)]
pub struct Seed(pub u64);

impl<'a, 'py> FromPyObject<'a, 'py> for Seed {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        Ok(Seed(integer("seed", &obj, 0, i128::from(u64::MAX))? as u64))
    }
}

/// What a `__reduce__` returns: the callable that rebuilds an object and its arguments.
pub type Reduced<'py, A> = PyResult<(Bound<'py, PyAny>, A)>;

/// One real-number argument: a Python or numpy integer or float (anything with
/// `__float__` or `__index__` that is not a `bool`). `bool` (Python's or numpy's), strings
/// and other types are a `TypeError`; an integer beyond the range of a float is an
/// `InvalidInputError`. Finiteness and ranges are the core's to check.
pub fn real(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<f64> {
    let type_name = obj.get_type().name()?.to_string();
    if matches!(type_name.as_str(), "bool" | "bool_") {
        return Err(type_error(format!(
            "{name} must be a number (int or float), not a bool"
        )));
    }
    if obj.is_instance_of::<PyString>()
        || !(obj.hasattr("__float__")? || obj.hasattr("__index__")?)
    {
        return Err(type_error(format!(
            "{name} must be a number (int or float), got {type_name}"
        )));
    }
    obj.extract::<f64>().map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(obj.py()) {
            invalid(format!(
                "{name} must be a number within the range of a float (about 1.8e308), got \
                 an integer with {} digits",
                obj.str().map_or(0, |s| s.len().unwrap_or(0))
            ))
        } else {
            type_error(format!(
                "{name} must be a number (int or float), got {type_name}: {e}"
            ))
        }
    })
}

/// A real-number argument by [`real`], for PyO3 signatures (PyO3 notes the argument's
/// name on the exception).
#[derive(Debug, Clone, Copy)]
pub struct Real(pub f64);

impl<'a, 'py> FromPyObject<'a, 'py> for Real {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        Ok(Real(real("the argument", &obj)?))
    }
}

/// Three level cuts `1 >= c1 > c2 > c3 > 0` (checked by the simulation crate): a sequence
/// of three real numbers by the one number rule ([`vector`]: `bool`s are a `TypeError`).
#[derive(Debug, Clone, Copy)]
pub struct Cuts(pub [f64; 3]);

impl<'a, 'py> FromPyObject<'a, 'py> for Cuts {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        let v = vector("cuts", &obj)?;
        let n = v.len();
        v.try_into()
            .map(Cuts)
            .map_err(|_| invalid(format!("cuts must have 3 entries (c1 > c2 > c3), got {n}")))
    }
}

/// A count argument (trials, queries, probe points, ...): an integer in `0..=2**32`.
#[derive(Debug, Clone, Copy)]
pub struct Count(pub usize);

impl<'a, 'py> FromPyObject<'a, 'py> for Count {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        Ok(Count(integer("a count", &obj, 0, 1 << 32)? as usize))
    }
}
