//! `teleop_protocol`: Python bindings of the teleoperation wire protocol (crate `protocol`).
//!
//! Every byte is encoded and checked by the Rust crate: `encode` is `protocol::encode`,
//! `decode` is `protocol::decode` (strict: another version, an unknown kind, a truncated or
//! over-long input, a malformed body, a joint vector over capacity, a NaN or infinity, a
//! matrix that is not positive definite or a value out of its range are all refused), and
//! the key expressions are `protocol::keys`. Python never re-implements the format.
//!
//! Decoded messages are instances of one frozen class per kind (`Setpoint`, `SlaveState`,
//! `Heartbeat`, `Command`, `DeviceJointState`, `DeviceTorque`, `LinkHealth`,
//! `JointCommand`, `LinkTraffic`); enums are their lower-case names (`"enabled"`,
//! `"stale_setpoint"`, ...), as `as_str()` and serde write them.

use std::borrow::Cow;

use protocol::{
    FaultReason, HEADER_LEN, JointVec, MAX_MESSAGE_LEN, Message, MessageKind, NullSpaceLaw,
    PROTOCOL_VERSION, StationRole, TeleopState,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyDict, PyInt, PyString, PyTuple, PyType};

mod errors;
mod fields;
mod keys;
mod messages;

use crate::fields::names;

/// The bytes of `data`: `bytes`, `bytearray`, or anything `bytes(data)` accepts except an
/// int or a str (a `memoryview`, zenoh's `ZBytes`, ...).
fn input_bytes<'a>(data: &'a Bound<'_, PyAny>) -> PyResult<Cow<'a, [u8]>> {
    if let Ok(b) = data.cast::<PyBytes>() {
        return Ok(Cow::Borrowed(b.as_bytes()));
    }
    if let Ok(b) = data.cast::<PyByteArray>() {
        return Ok(Cow::Owned(b.to_vec()));
    }
    if data.is_instance_of::<PyInt>() || data.is_instance_of::<PyString>() {
        return Err(PyTypeError::new_err(format!(
            "expected bytes, got {}",
            data.get_type().name()?
        )));
    }
    let bytes = data.py().get_type::<PyBytes>().call1((data,))?;
    let bytes = bytes.cast::<PyBytes>()?;
    Ok(Cow::Owned(bytes.as_bytes().to_vec()))
}

/// `protocol::encode_to_vec` as Python bytes, its error as `EncodeError`.
pub(crate) fn encode_message<'py>(
    py: Python<'py>,
    message: &Message,
) -> PyResult<Bound<'py, PyBytes>> {
    match protocol::encode_to_vec(message) {
        Ok(bytes) => Ok(PyBytes::new(py, &bytes)),
        Err(e) => Err(errors::encode_error(py, &e)),
    }
}

/// Encodes a message (an instance of one of the message classes) as it goes on the wire:
/// `[version][kind tag][body]`. Raises `EncodeError` for a NaN or infinite float or a value
/// out of its range (the peer would reject it), `TypeError` for another object.
#[pyfunction]
fn encode<'py>(message: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyBytes>> {
    encode_message(message.py(), &messages::from_object(message)?)
}

/// Decodes one complete message, strictly (the whole input must be exactly one valid message
/// of `PROTOCOL_VERSION`), into an instance of its kind's class. Raises `DecodeError`
/// (a `ValueError`) with the Rust error's message and `reason` otherwise. `data`: bytes,
/// bytearray, memoryview or zenoh `ZBytes`.
#[pyfunction]
fn decode<'py>(data: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = data.py();
    let bytes = input_bytes(data)?;
    match protocol::decode(&bytes) {
        Ok(m) => messages::to_object(py, m),
        Err(e) => Err(errors::decode_error(py, &e)),
    }
}

/// The message kind named by `kind`: a name of `MESSAGE_KINDS` or a message class.
fn kind_of(kind: &Bound<'_, PyAny>) -> PyResult<MessageKind> {
    let py = kind.py();
    if let Ok(ty) = kind.cast::<PyType>() {
        return messages::classes(py)
            .into_iter()
            .find(|(_, class)| class.is(ty))
            .map(|(k, _)| k)
            .ok_or_else(|| {
                PyTypeError::new_err(format!(
                    "{} is not a message class",
                    ty.name().map_or_else(|_| "?".into(), |n| n.to_string())
                ))
            });
    }
    let name: String = kind
        .extract()
        .map_err(|_| PyTypeError::new_err("kind must be a message kind name or a message class"))?;
    MessageKind::ALL
        .iter()
        .copied()
        .find(|k| k.as_str() == name)
        .ok_or_else(|| {
            let all: Vec<&str> = MessageKind::ALL.iter().map(|k| k.as_str()).collect();
            PyValueError::new_err(format!(
                "unknown message kind {name:?} (one of: {})",
                all.join(", ")
            ))
        })
}

/// Decodes one message that must be of `kind` (a name of `MESSAGE_KINDS`, e.g.
/// `"device_torque"`, or a message class, e.g. `DeviceTorque`): as `decode`, and a valid
/// message of another kind raises `DecodeError` with reason `"unexpected_kind"`.
#[pyfunction]
fn decode_as<'py>(
    kind: &Bound<'py, PyAny>,
    data: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let kind = kind_of(kind)?;
    let bytes = input_bytes(data)?;
    messages::decode_kind(data.py(), kind, &bytes)
}

/// The Python module.
#[pymodule]
fn teleop_protocol(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__doc__", "Python bindings of the teleoperation wire protocol (the Rust crate `protocol`): encode, strict decode and the Zenoh key expressions. See README.md.")?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("PROTOCOL_VERSION", PROTOCOL_VERSION)?;
    m.add("HEADER_LEN", HEADER_LEN)?;
    m.add("MAX_MESSAGE_LEN", MAX_MESSAGE_LEN)?;
    m.add("JOINT_CAPACITY", JointVec::CAPACITY)?;
    let kinds: Vec<&str> = MessageKind::ALL.iter().map(|k| k.as_str()).collect();
    m.add("MESSAGE_KINDS", PyTuple::new(py, kinds)?)?;
    m.add("TELEOP_STATES", PyTuple::new(py, names::<TeleopState>())?)?;
    m.add("FAULT_REASONS", PyTuple::new(py, names::<FaultReason>())?)?;
    m.add("STATION_ROLES", PyTuple::new(py, names::<StationRole>())?)?;
    m.add(
        "NULL_SPACE_LAWS",
        PyTuple::new(py, names::<NullSpaceLaw>())?,
    )?;
    let mut commands: Vec<&str> = fields::UNIT_COMMANDS.iter().map(|(n, _)| *n).collect();
    commands.push(fields::SET_NULL_SPACE_LAW);
    m.add("OPERATOR_COMMANDS", PyTuple::new(py, commands)?)?;
    m.add("DecodeError", py.get_type::<errors::DecodeError>())?;
    m.add("EncodeError", py.get_type::<errors::EncodeError>())?;
    messages::register(m)?;
    let classes = PyDict::new(py);
    for (kind, class) in messages::classes(py) {
        classes.set_item(kind.as_str(), class)?;
    }
    m.add("MESSAGE_CLASSES", classes)?;
    m.add_function(wrap_pyfunction!(encode, m)?)?;
    m.add_function(wrap_pyfunction!(decode, m)?)?;
    m.add_function(wrap_pyfunction!(decode_as, m)?)?;
    let keys = keys::module(py)?;
    m.add_submodule(&keys)?;
    // So that `import teleop_protocol.keys` and `from teleop_protocol.keys import ...` work.
    py.import("sys")?
        .getattr("modules")?
        .set_item("teleop_protocol.keys", &keys)?;
    Ok(())
}
