//! Conversions between the protocol's field types and Python values.
//!
//! One rule for every field: the Python value is the field's serde form, as `serde_json`
//! writes it (and as the golden vectors file and the stations' JSON show it): integers as
//! `int`, floats as `float`, `[f64; 2]` and joint vectors as `list[float]`, an [`Spd2`] as
//! `{"m00": .., "m01": .., "m11": ..}`, enums by their lower-case names, `None` for an
//! absent fault, an operator command as its name or `{"set_null_space_law": law}`.
//!
//! Going the other way every value is checked as the Rust type checks it (a joint vector
//! over capacity, a matrix that is not positive definite, an unknown name: `ValueError`; a
//! value of the wrong type: `TypeError`; an integer out of range: `OverflowError`). Whether
//! floats are finite, and the ranges between fields, are checked by the Rust encoder
//! (`EncodeError`), as in Rust.

use std::str::FromStr;

use protocol::{
    FaultReason, JointVec, NullSpaceLaw, OperatorCommand, Spd2, StationRole, TeleopState,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyString};

/// A field type of a message: to and from its Python (serde) form.
pub trait Field: Sized {
    /// The Python value of the field.
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>>;
    /// The field from a Python value; `name` is the field's name, for error messages.
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self>;
}

/// `err` with `field `name`: ` in front of its message, same exception type.
fn in_field(py: Python<'_>, name: &str, err: PyErr) -> PyErr {
    let ty = err.get_type(py);
    let msg = err.value(py).to_string();
    PyErr::from_type(ty, format!("field `{name}`: {msg}"))
}

fn not_bool(ob: &Bound<'_, PyAny>, name: &str, what: &str) -> PyResult<()> {
    if ob.is_instance_of::<PyBool>() {
        Err(PyTypeError::new_err(format!(
            "field `{name}`: expected {what}, got a bool"
        )))
    } else {
        Ok(())
    }
}

impl Field for u64 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        not_bool(ob, name, "an int")?;
        ob.extract::<u64>().map_err(|e| in_field(ob.py(), name, e))
    }
}

impl Field for u32 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        not_bool(ob, name, "an int")?;
        ob.extract::<u32>().map_err(|e| in_field(ob.py(), name, e))
    }
}

impl Field for bool {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyBool::new(py, *self).to_owned().into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        ob.extract::<bool>().map_err(|e| in_field(ob.py(), name, e))
    }
}

/// A sequence of floats (not a string, not bytes).
fn floats(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    if ob.is_instance_of::<PyString>() {
        return Err(PyTypeError::new_err(format!(
            "field `{name}`: expected a sequence of floats, got a str"
        )));
    }
    ob.extract::<Vec<f64>>()
        .map_err(|e| in_field(ob.py(), name, e))
}

impl Field for [f64; 2] {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyList::new(py, self)?.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        match floats(ob, name)?.as_slice() {
            &[x, y] => Ok([x, y]),
            other => Err(PyValueError::new_err(format!(
                "field `{name}`: expected 2 floats, got {}",
                other.len()
            ))),
        }
    }
}

impl Field for JointVec {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyList::new(py, self.as_slice())?.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        JointVec::from_slice(&floats(ob, name)?)
            .map_err(|e| PyValueError::new_err(format!("field `{name}`: {e}")))
    }
}

/// The entry names of an [`Spd2`] in its serde form.
const SPD_KEYS: [&str; 3] = ["m00", "m01", "m11"];

impl Field for Spd2 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let d = PyDict::new(py);
        for (k, v) in SPD_KEYS.iter().zip(self.to_array()) {
            d.set_item(k, v)?;
        }
        Ok(d.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        let entries: [f64; 3] = if let Ok(d) = ob.cast::<PyDict>() {
            if d.len() != SPD_KEYS.len() {
                return Err(PyValueError::new_err(format!(
                    "field `{name}`: expected the keys m00, m01, m11"
                )));
            }
            let mut out = [0.0; 3];
            for (slot, key) in out.iter_mut().zip(SPD_KEYS) {
                let Some(v) = d.get_item(key)? else {
                    return Err(PyValueError::new_err(format!(
                        "field `{name}`: expected the keys m00, m01, m11 (no {key})"
                    )));
                };
                *slot = f64::from_py(&v, name)?;
            }
            out
        } else {
            match floats(ob, name)?.as_slice() {
                &[a, b, c] => [a, b, c],
                other => {
                    return Err(PyValueError::new_err(format!(
                        "field `{name}`: expected {{m00, m01, m11}} or 3 floats, got {}",
                        other.len()
                    )));
                }
            }
        };
        Spd2::from_array(entries).map_err(|e| PyValueError::new_err(format!("field `{name}`: {e}")))
    }
}

impl Field for f64 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(self.into_pyobject(py)?.into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        if ob.is_instance_of::<PyString>() {
            return Err(PyTypeError::new_err(format!(
                "field `{name}`: expected a float, got a str"
            )));
        }
        ob.extract::<f64>().map_err(|e| in_field(ob.py(), name, e))
    }
}

/// A field-less enum of the protocol named in text by `as_str` / `FromStr`.
pub trait Named: Copy + FromStr + 'static {
    /// Every variant, in wire order.
    const ALL: &'static [Self];
    /// What the enum is, for error messages.
    const WHAT: &'static str;
    /// The lower-case name.
    fn name(self) -> &'static str;
}

macro_rules! named {
    ($($ty:ident => $what:literal),+ $(,)?) => {$(
        impl Named for $ty {
            const ALL: &'static [Self] = $ty::ALL;
            const WHAT: &'static str = $what;
            fn name(self) -> &'static str {
                self.as_str()
            }
        }
    )+};
}

named!(
    TeleopState => "teleop state",
    FaultReason => "fault reason",
    StationRole => "station role",
    NullSpaceLaw => "null-space law",
);

/// Every name of `T`, in wire order.
pub fn names<T: Named>() -> Vec<&'static str> {
    T::ALL.iter().map(|v| v.name()).collect()
}

/// The variant of `T` named `ob` (a str).
pub fn parse_name<T: Named>(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<T> {
    let s: String = ob.extract().map_err(|e| in_field(ob.py(), name, e))?;
    T::from_str(&s).map_err(|_| {
        PyValueError::new_err(format!(
            "field `{name}`: unknown {} name {s:?} (one of: {})",
            T::WHAT,
            names::<T>().join(", ")
        ))
    })
}

impl<T: Named> Field for T {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyString::new(py, self.name()).into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        parse_name(ob, name)
    }
}

impl Field for Option<FaultReason> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match self {
            Some(f) => f.to_py(py),
            None => Ok(py.None().into_bound(py)),
        }
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        if ob.is_none() {
            Ok(None)
        } else {
            parse_name(ob, name).map(Some)
        }
    }
}

/// The serde name of the operator command that carries a null-space law.
pub const SET_NULL_SPACE_LAW: &str = "set_null_space_law";

/// The operator commands without data, by their serde names.
pub const UNIT_COMMANDS: [(&str, OperatorCommand); 5] = [
    ("engage", OperatorCommand::Engage),
    ("disengage", OperatorCommand::Disengage),
    ("clutch_press", OperatorCommand::ClutchPress),
    ("clutch_release", OperatorCommand::ClutchRelease),
    ("reset_fault", OperatorCommand::ResetFault),
];

impl Field for OperatorCommand {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        if let OperatorCommand::SetNullSpaceLaw(law) = self {
            let d = PyDict::new(py);
            d.set_item(SET_NULL_SPACE_LAW, law.as_str())?;
            return Ok(d.into_any());
        }
        let name = UNIT_COMMANDS
            .iter()
            .find(|(_, c)| c == self)
            .map_or("unknown", |(n, _)| n);
        Ok(PyString::new(py, name).into_any())
    }
    fn from_py(ob: &Bound<'_, PyAny>, name: &str) -> PyResult<Self> {
        let unit_names = || {
            let mut all: Vec<&str> = UNIT_COMMANDS.iter().map(|(n, _)| *n).collect();
            all.push("{\"set_null_space_law\": law}");
            all.join(", ")
        };
        if let Ok(d) = ob.cast::<PyDict>() {
            let law = match (d.len(), d.get_item(SET_NULL_SPACE_LAW)?) {
                (1, Some(law)) => law,
                _ => {
                    return Err(PyValueError::new_err(format!(
                        "field `{name}`: a command with data is {{\"set_null_space_law\": law}}"
                    )));
                }
            };
            return parse_name::<NullSpaceLaw>(&law, name).map(OperatorCommand::SetNullSpaceLaw);
        }
        let s: String = ob.extract().map_err(|e| in_field(ob.py(), name, e))?;
        UNIT_COMMANDS
            .iter()
            .find(|(n, _)| *n == s)
            .map(|(_, c)| *c)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "field `{name}`: unknown operator command {s:?} (one of: {})",
                    unit_names()
                ))
            })
    }
}
