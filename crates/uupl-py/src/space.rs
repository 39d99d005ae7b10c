//! `uupl.Space`: a typed feature space (`uupl_core::Space`), and the conversion of the
//! user's values (choice names, booleans, whole numbers) into its coordinates.

use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyMapping, PySequence, PyString};
use uupl_core::{Feature, FeatureKind, Space, Value};

use crate::convert;
use crate::errors::{invalid, type_error, OrPy};

/// A typed feature space: named features, each continuous, integer, binary, ordinal or
/// categorical, declared once.
///
/// Parameters
/// ----------
/// features : sequence of dict
///     One dict per feature, in the order of the model's coordinates, with ``name`` and
///     ``kind`` and, by kind:
///
///     - ``"continuous"``: ``bounds=[lo, hi]`` (floats), optional ``unit`` and ``digits``;
///     - ``"integer"``: ``bounds=[lo, hi]`` (whole numbers), optional ``unit``;
///     - ``"binary"``: optional ``labels=[label_false, label_true]``;
///     - ``"ordinal"``: ``choices`` (names, lowest first), optional ``labels``;
///     - ``"categorical"``: ``choices`` (names, unordered), optional ``labels``.
///
///     ``unit``, ``digits`` and ``labels`` are for showing options to people; the model
///     never reads them.
///
/// A model built with ``PreferenceModel(space=...)`` takes every point either as the
/// user's values (a sequence with one value per feature, or a dict by name: a choice's
/// name, ``True``/``False``, a whole number) or as the space's coordinates (numbers: the
/// value of a continuous or integer feature, 0/1, the index of a choice), refuses any
/// point outside the space naming the feature, proposes queries only at points of the
/// space, and reads categorical features with an exchangeable kernel.
///
/// Examples
/// --------
/// >>> import uupl
/// >>> space = uupl.Space([
/// ...     {"name": "speed", "kind": "continuous", "bounds": [0.2, 1.5], "unit": "m/s"},
/// ...     {"name": "gaze", "kind": "binary", "labels": ["off", "on"]},
/// ...     {"name": "voice", "kind": "categorical", "choices": ["calm", "cheerful", "stern"]},
/// ... ])
/// >>> space.encode([0.5, True, "stern"]).tolist()
/// [0.5, 1.0, 2.0]
/// >>> space.decode([0.5, 1.0, 2.0])
/// {'speed': 0.5, 'gaze': True, 'voice': 'stern'}
#[pyclass(name = "Space", module = "uupl", frozen, eq)]
#[derive(Clone, PartialEq)]
pub struct PySpace {
    pub(crate) inner: Space,
}

#[pymethods]
impl PySpace {
    #[new]
    fn new(features: &Bound<'_, PyAny>) -> PyResult<Self> {
        if features.is_instance_of::<PyString>() || features.cast::<PySequence>().is_err() {
            return Err(type_error(format!(
                "features must be a sequence of dicts, got {}",
                features.get_type().name()?
            )));
        }
        let mut out = Vec::new();
        for (j, f) in features.try_iter()?.enumerate() {
            out.push(feature_arg(j, &f?)?);
        }
        Ok(Self {
            inner: Space::new(out).py()?,
        })
    }

    /// The features as dicts, in the form the constructor takes
    /// (``Space(space.features) == space``).
    #[getter]
    fn features<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for f in self.inner.features() {
            list.append(feature_dict(py, f)?)?;
        }
        Ok(list)
    }

    /// The features' names, in order.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.inner.names().into_iter().map(str::to_string).collect()
    }

    /// The number of features (the model's dimension).
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// Whether each feature is categorical (read by the kernel only for equality).
    #[getter]
    fn categorical(&self) -> Vec<bool> {
        self.inner.categorical()
    }

    /// The coordinates (d,) of one point given as the user's values: a sequence with one
    /// value per feature or a dict by feature name. A value of the wrong kind raises
    /// ``TypeError``, one outside its feature ``InvalidInputError``, both naming the
    /// feature.
    fn encode<'py>(
        &self,
        py: Python<'py>,
        values: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
        Ok(convert::array1(
            py,
            encode_point(&self.inner, "point", values)?,
        ))
    }

    /// The user's values of the coordinates ``x`` (d,), as a dict by feature name: a
    /// float, an int, a bool or a choice's name.
    fn decode<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
        decoded(py, &self.inner, &convert::point("x", x)?)
    }

    /// Raises, naming the feature, unless the coordinates ``x`` (d,) are a point of the
    /// space.
    fn check(&self, x: &Bound<'_, PyAny>) -> PyResult<()> {
        let x = convert::point("x", x)?;
        self.inner.check("x", &x).py()
    }

    /// The space as JSON (the ``space`` of a version-7 model file).
    fn to_json(&self) -> String {
        serde_json::to_string(&self.inner).expect("a space serializes")
    }

    /// Reads a space written by ``to_json``.
    #[staticmethod]
    fn from_json(s: &str) -> PyResult<Self> {
        let inner: Space = serde_json::from_str(s)
            .map_err(|e| crate::errors::to_py(uupl_core::UuplError::Format(e.to_string())))?;
        Ok(Self { inner })
    }

    fn __len__(&self) -> usize {
        self.inner.dim()
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> convert::Reduced<'py, (String,)> {
        Ok((
            py.get_type::<PySpace>().getattr("from_json")?,
            (self.to_json(),),
        ))
    }

    fn __repr__(&self) -> String {
        let parts: Vec<String> = self
            .inner
            .features()
            .iter()
            .map(|f| format!("{}: {}", f.name(), f.kind().name()))
            .collect();
        format!("Space({})", parts.join(", "))
    }
}

fn feature_error(j: usize, name: &str, reason: String) -> PyErr {
    crate::errors::to_py(uupl_core::UuplError::InvalidFeature {
        feature: if name.is_empty() {
            format!("#{j}")
        } else {
            name.to_string()
        },
        reason,
    })
}

/// `key` of a feature dict as `T`, a `TypeError` naming the feature if it is not one.
fn typed_item<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyMapping>,
    name: &str,
    key: &str,
    what: &str,
) -> PyResult<Option<T>> {
    let Some(v) = d.get_item(key).ok() else {
        return Ok(None);
    };
    if v.is_none() {
        return Ok(None);
    }
    if what == "a whole number" && v.is_instance_of::<PyBool>() {
        return Err(type_error(format!(
            "feature {name:?}: {key} must be {what}, got a bool"
        )));
    }
    v.extract::<T>().map(Some).map_err(|_| {
        type_error(format!(
            "feature {name:?}: {key} must be {what}, got {}",
            v.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })
}

fn strings<'py>(d: &Bound<'py, PyMapping>, name: &str, key: &str) -> PyResult<Option<Vec<String>>> {
    if let Ok(v) = d.get_item(key) {
        if v.is_instance_of::<PyString>() {
            return Err(type_error(format!(
                "feature {name:?}: {key} must be a list of strings, got a string"
            )));
        }
    }
    typed_item::<Vec<String>>(d, name, key, "a list of strings")
}

/// Feature `j` from its dict.
fn feature_arg(j: usize, obj: &Bound<'_, PyAny>) -> PyResult<Feature> {
    let d = obj.cast::<PyMapping>().map_err(|_| {
        type_error(format!(
            "features[{j}] must be a dict with a name and a kind, got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })?;
    let name: String = typed_item(d, &format!("#{j}"), "name", "a string")?
        .ok_or_else(|| feature_error(j, "", "a feature needs a name".into()))?;
    let kind: String = typed_item(d, &name, "kind", "a string")?.ok_or_else(|| {
        feature_error(
            j,
            &name,
            "a feature needs a kind: continuous, integer, binary, ordinal or categorical".into(),
        )
    })?;
    let allowed: &[&str] = match kind.as_str() {
        "continuous" => &["name", "kind", "bounds", "unit", "digits"],
        "integer" => &["name", "kind", "bounds", "unit"],
        "binary" => &["name", "kind", "labels"],
        "ordinal" | "categorical" => &["name", "kind", "choices", "labels"],
        other => {
            return Err(feature_error(
                j,
                &name,
                format!(
                    "unknown kind {other:?}: continuous, integer, binary, ordinal or categorical"
                ),
            ))
        }
    };
    for key in d.keys()?.iter() {
        let key: String = key
            .extract()
            .map_err(|_| type_error(format!("feature {name:?}: its keys must be strings")))?;
        if !allowed.contains(&key.as_str()) {
            return Err(feature_error(
                j,
                &name,
                format!(
                    "a {kind} feature takes {}, not {key:?}",
                    allowed[2..].join(", ")
                ),
            ));
        }
    }
    let unit: Option<String> = typed_item(d, &name, "unit", "a string")?;
    let labels = strings(d, &name, "labels")?;
    let feature = match kind.as_str() {
        "continuous" => {
            let (lo, hi) = bounds_item::<f64>(d, j, &name, "numbers")?;
            let digits: Option<u32> = typed_item(d, &name, "digits", "a whole number")?;
            Feature::continuous(&name, lo, hi).with_digits(digits)
        }
        "integer" => {
            let (lo, hi) = bounds_item::<i64>(d, j, &name, "whole numbers")?;
            Feature::integer(&name, lo, hi)
        }
        "binary" => Feature::binary(&name),
        _ => {
            let choices = strings(d, &name, "choices")?.ok_or_else(|| {
                feature_error(j, &name, format!("a {kind} feature needs its choices"))
            })?;
            let k = if kind == "ordinal" {
                FeatureKind::Ordinal { choices }
            } else {
                FeatureKind::Categorical { choices }
            };
            Feature::new(&name, k)
        }
    };
    Ok(feature.with_unit(unit).with_labels(labels))
}

/// The `bounds = [lo, hi]` of a feature dict.
fn bounds_item<'py, T: FromPyObjectOwned<'py>>(
    d: &Bound<'py, PyMapping>,
    j: usize,
    name: &str,
    what: &str,
) -> PyResult<(T, T)> {
    let Some(b) = d.get_item("bounds").ok().filter(|b| !b.is_none()) else {
        return Err(feature_error(j, name, "needs bounds=[lo, hi]".into()));
    };
    let items: Vec<Bound<'py, PyAny>> = match b.cast::<PySequence>() {
        Ok(s) if !b.is_instance_of::<PyString>() => s.try_iter()?.collect::<PyResult<_>>()?,
        _ => {
            return Err(type_error(format!(
                "feature {name:?}: bounds must be [lo, hi], got {}",
                b.get_type().name()?
            )))
        }
    };
    if items.len() != 2 {
        return Err(feature_error(
            j,
            name,
            format!("bounds must be [lo, hi], got {} values", items.len()),
        ));
    }
    let one = |v: &Bound<'py, PyAny>| -> PyResult<T> {
        let integral = what == "whole numbers";
        let ok_type = !v.is_instance_of::<PyBool>()
            && (!integral || !v.is_instance_of::<PyFloat>())
            && !v.is_instance_of::<PyString>();
        ok_type
            .then(|| v.extract::<T>().ok())
            .flatten()
            .ok_or_else(|| {
                type_error(format!(
                    "feature {name:?}: bounds must be two {what}, got {}",
                    v.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            })
    };
    Ok((one(&items[0])?, one(&items[1])?))
}

/// A feature as the dict the constructor takes.
fn feature_dict<'py>(py: Python<'py>, f: &Feature) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", f.name())?;
    d.set_item("kind", f.kind().name())?;
    match f.kind() {
        FeatureKind::Continuous { lo, hi } => d.set_item("bounds", vec![*lo, *hi])?,
        FeatureKind::Integer { lo, hi } => d.set_item("bounds", vec![*lo, *hi])?,
        FeatureKind::Binary => {}
        FeatureKind::Ordinal { choices } | FeatureKind::Categorical { choices } => {
            d.set_item("choices", choices.clone())?
        }
    }
    if let Some(u) = f.unit_name() {
        d.set_item("unit", u)?;
    }
    if let Some(g) = f.digits_shown() {
        d.set_item("digits", g)?;
    }
    if let Some(l) = f.choice_labels() {
        d.set_item("labels", l.to_vec())?;
    }
    Ok(d)
}

/// A Python value of a feature: `bool` (also `numpy.bool_`), `int` (also numpy
/// integers), `float` (also numpy floats) or `str`; anything else is a `TypeError`
/// naming the point and the feature.
fn value_arg(what: &str, feature: &str, v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(Value::Bool(v.extract()?));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Value::Choice(s.to_str()?.to_string()));
    }
    if v.is_instance_of::<PyInt>() {
        return match v.extract::<i64>() {
            Ok(k) => Ok(Value::Integer(k)),
            Err(_) => Err(invalid(format!(
                "{what}: feature {feature:?}: {} is too large",
                v.repr()?
            ))),
        };
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(Value::Real(v.extract()?));
    }
    let np = v.py().import("numpy")?;
    if v.is_instance(&np.getattr("bool_")?)? {
        return Ok(Value::Bool(v.call_method0("__bool__")?.extract()?));
    }
    if v.is_instance(&np.getattr("integer")?)? {
        return value_arg(what, feature, &v.call_method0("__int__")?);
    }
    if v.is_instance(&np.getattr("floating")?)? {
        return Ok(Value::Real(v.call_method0("__float__")?.extract()?));
    }
    Err(type_error(format!(
        "{what}: feature {feature:?} takes a number, a bool or a choice's name, got {}",
        v.get_type().name()?
    )))
}

/// The coordinates of one point of `space` given as the user's values: a sequence with
/// one value per feature, or a mapping by feature name (every feature, no other key).
pub(crate) fn encode_point(
    space: &Space,
    what: &str,
    obj: &Bound<'_, PyAny>,
) -> PyResult<Vec<f64>> {
    let names = space.names();
    let values: Vec<Value> = if let Ok(map) = obj.cast::<PyMapping>() {
        for key in map.keys()?.iter() {
            let known = key
                .extract::<String>()
                .ok()
                .filter(|k| names.contains(&k.as_str()));
            if known.is_none() {
                return Err(invalid(format!(
                    "{what}: {} is not a feature of the space ({})",
                    key.repr()?,
                    names.join(", ")
                )));
            }
        }
        names
            .iter()
            .map(|&n| match map.get_item(n) {
                Ok(v) => value_arg(what, n, &v),
                Err(_) => Err(invalid(format!(
                    "{what}: the value of feature {n:?} is missing"
                ))),
            })
            .collect::<PyResult<_>>()?
    } else if obj.is_instance_of::<PyString>() {
        return Err(type_error(format!(
            "{what} must be a sequence of values or a dict by feature name, got a string"
        )));
    } else {
        let items: Vec<Bound<'_, PyAny>> = obj
            .try_iter()
            .map_err(|_| {
                type_error(format!(
                    "{what} must be a sequence of values or a dict by feature name, got {}",
                    obj.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                ))
            })?
            .collect::<PyResult<_>>()?;
        if items.len() != names.len() {
            return Err(invalid(format!(
                "{what} has {} values, the space has {} features ({})",
                items.len(),
                names.len(),
                names.join(", ")
            )));
        }
        items
            .iter()
            .zip(&names)
            .map(|(v, n)| value_arg(what, n, v))
            .collect::<PyResult<_>>()?
    };
    space.encode(what, &values).py()
}

/// Rows of points of `space` given as the user's values (a sequence of rows, each as
/// [`encode_point`]), flattened.
pub(crate) fn encode_points(
    space: &Space,
    what: &str,
    obj: &Bound<'_, PyAny>,
) -> PyResult<(Vec<f64>, usize)> {
    if obj.is_instance_of::<PyString>() || obj.cast::<PyMapping>().is_ok() {
        return Err(type_error(format!(
            "{what} must be a sequence of points (rows), got {}",
            obj.get_type().name()?
        )));
    }
    let mut flat = Vec::new();
    for (i, row) in obj.try_iter()?.enumerate() {
        flat.extend(encode_point(space, &format!("{what}[{i}]"), &row?)?);
    }
    Ok((flat, space.dim()))
}

/// A user's value as a Python object.
fn value_object<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Real(x) => PyFloat::new(py, *x).into_any(),
        Value::Integer(k) => k.into_pyobject(py)?.into_any(),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Choice(s) => PyString::new(py, s).into_any(),
    })
}

/// The user's values of a point of `space`, as a dict by feature name.
pub(crate) fn decoded<'py>(
    py: Python<'py>,
    space: &Space,
    x: &[f64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, v) in space.names().into_iter().zip(space.decode(x).py()?) {
        d.set_item(name, value_object(py, &v)?)?;
    }
    Ok(d)
}
