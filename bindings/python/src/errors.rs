//! The module's exceptions, made from the Rust errors.
//!
//! `DecodeError` and `EncodeError` subclass `ValueError`. The message is the Rust error's
//! (`Display`); the instance carries `reason` (the Rust variant's name in snake case, e.g.
//! `"trailing_bytes"`), `kind` (the message kind concerned, or None), `field` (the field
//! concerned, or None) and `details` (a dict of every value of the Rust variant).

use protocol::{DecodeError as RustDecodeError, EncodeError as RustEncodeError};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

create_exception!(
    teleop_protocol,
    DecodeError,
    PyValueError,
    "Bytes rejected as a message by the Rust decoder (`protocol::DecodeError`).\n\n\
     Attributes: `reason` (the Rust variant in snake case: truncated, unsupported_version, \
     unknown_kind, malformed, trailing_bytes, capacity_exceeded, non_finite, not_spd, \
     unexpected_kind, invalid_value), `kind` (the message kind, or None), `field` (or \
     None), `details` (dict of the variant's values)."
);

create_exception!(
    teleop_protocol,
    EncodeError,
    PyValueError,
    "A message refused by the Rust encoder (`protocol::EncodeError`): what the peer would \
     reject is never sent.\n\n\
     Attributes: `reason` (non_finite, invalid_value, buffer_too_small, codec), `kind`, \
     `field` (or None), `details` (dict of the variant's values)."
);

/// What an exception carries besides its message.
struct Info {
    reason: &'static str,
    kind: Option<&'static str>,
    field: Option<&'static str>,
    details: Vec<(&'static str, Detail)>,
}

enum Detail {
    Int(usize),
    Str(&'static str),
}

fn decode_info(e: &RustDecodeError) -> Info {
    use Detail::{Int, Str};
    let (reason, kind, field, details) = match *e {
        RustDecodeError::Truncated { len } => ("truncated", None, None, vec![("len", Int(len))]),
        RustDecodeError::UnsupportedVersion { found, supported } => (
            "unsupported_version",
            None,
            None,
            vec![
                ("found", Int(usize::from(found))),
                ("supported", Int(usize::from(supported))),
            ],
        ),
        RustDecodeError::UnknownKind { tag } => (
            "unknown_kind",
            None,
            None,
            vec![("tag", Int(usize::from(tag)))],
        ),
        RustDecodeError::Malformed { kind } => ("malformed", Some(kind), None, vec![]),
        RustDecodeError::TrailingBytes { kind, extra } => (
            "trailing_bytes",
            Some(kind),
            None,
            vec![("extra", Int(extra))],
        ),
        RustDecodeError::CapacityExceeded {
            kind,
            field,
            len,
            capacity,
        } => (
            "capacity_exceeded",
            Some(kind),
            Some(field),
            vec![("len", Int(len)), ("capacity", Int(capacity))],
        ),
        RustDecodeError::NonFinite { kind, field } => {
            ("non_finite", Some(kind), Some(field), vec![])
        }
        RustDecodeError::NotSpd { kind, field } => ("not_spd", Some(kind), Some(field), vec![]),
        RustDecodeError::UnexpectedKind { expected, found } => (
            "unexpected_kind",
            Some(found),
            None,
            vec![
                ("expected", Str(expected.as_str())),
                ("found", Str(found.as_str())),
            ],
        ),
        RustDecodeError::InvalidValue { kind, field } => {
            ("invalid_value", Some(kind), Some(field), vec![])
        }
        // A variant added to the Rust enum after these bindings: still an exception.
        _ => ("other", None, None, vec![]),
    };
    Info {
        reason,
        kind: kind.map(|k| k.as_str()),
        field,
        details,
    }
}

fn encode_info(e: &RustEncodeError) -> Info {
    let (reason, kind, field, details) = match *e {
        RustEncodeError::BufferTooSmall { kind, capacity } => (
            "buffer_too_small",
            Some(kind),
            None,
            vec![("capacity", Detail::Int(capacity))],
        ),
        RustEncodeError::NonFinite { kind, field } => {
            ("non_finite", Some(kind), Some(field), vec![])
        }
        RustEncodeError::Codec { kind } => ("codec", Some(kind), None, vec![]),
        RustEncodeError::InvalidValue { kind, field } => {
            ("invalid_value", Some(kind), Some(field), vec![])
        }
        _ => ("other", None, None, vec![]),
    };
    Info {
        reason,
        kind: kind.map(|k| k.as_str()),
        field,
        details,
    }
}

/// `err` with the attributes of `info` set (if setting them fails, `err` as it is).
fn with_info(py: Python<'_>, err: PyErr, info: Info) -> PyErr {
    let set = || -> PyResult<()> {
        let value = err.value(py);
        value.setattr("reason", info.reason)?;
        value.setattr("kind", info.kind)?;
        value.setattr("field", info.field)?;
        let details = PyDict::new(py);
        for (k, v) in info.details {
            match v {
                Detail::Int(n) => details.set_item(k, n)?,
                Detail::Str(s) => details.set_item(k, s)?,
            }
        }
        value.setattr("details", details)?;
        Ok(())
    };
    // The attributes are extras: the exception and its message stand without them.
    let _ = set();
    err
}

/// The `DecodeError` of a Rust decode error.
pub fn decode_error(py: Python<'_>, e: &RustDecodeError) -> PyErr {
    with_info(py, DecodeError::new_err(e.to_string()), decode_info(e))
}

/// The `EncodeError` of a Rust encode error.
pub fn encode_error(py: Python<'_>, e: &RustEncodeError) -> PyErr {
    with_info(py, EncodeError::new_err(e.to_string()), encode_info(e))
}
