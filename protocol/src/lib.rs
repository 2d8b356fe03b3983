//! Wire protocol between the master and slave stations (and the external
//! hardware drivers: a master device, a slave robot): message types, the one
//! [`encode`] / [`decode`] pair, and the Zenoh key-expression layout
//! ([`keys`]).
//!
//! Pure library: no networking, no I/O. Decoded messages are `Copy` and hold
//! no heap data (joint vectors are [`JointVec`], fixed capacity), so they
//! can cross a lock-free buffer into a real-time thread. [`encode`] writes
//! into a caller-provided buffer without allocating.
//!
//! ```
//! use protocol::{decode, encode, Message, Setpoint, TeleopState, MAX_MESSAGE_LEN};
//! let sp = Setpoint {
//!     seq: 1,
//!     sent_ns: 1_700_000_000_000_000_000,
//!     position_m: [0.30, 0.10],
//!     velocity_mps: [0.0, 0.05],
//!     engaged: true,
//!     clutch: false,
//!     master_state: TeleopState::Enabled,
//!     session: 0x5eed,
//! };
//! let mut buf = [0u8; MAX_MESSAGE_LEN];
//! let n = encode(&Message::Setpoint(sp), &mut buf).expect("finite setpoint");
//! assert_eq!(decode(&buf[..n]).expect("valid"), Message::Setpoint(sp));
//! ```
//!
//! # Wire layout
//!
//! Every message is one Zenoh payload:
//!
//! | bytes | content |
//! |-------|---------|
//! | 0     | protocol version, [`PROTOCOL_VERSION`] (currently 2) |
//! | 1     | message kind tag, [`MessageKind`] |
//! | 2..   | body, exactly one value of the kind's type, nothing after it |
//!
//! | tag | kind | body type | direction |
//! |-----|------|-----------|-----------|
//! | 0   | (reserved, never valid) | | |
//! | 1   | [`MessageKind::Setpoint`] | [`Setpoint`] | master -> slave |
//! | 2   | [`MessageKind::SlaveState`] | [`SlaveState`] | slave -> master |
//! | 3   | [`MessageKind::Heartbeat`] | [`Heartbeat`] | both ways |
//! | 4   | [`MessageKind::OperatorCommand`] | [`Command`] (an [`OperatorCommand`], numbered) | operator -> master (and slave) |
//! | 5   | [`MessageKind::DeviceJointState`] | [`DeviceJointState`] | device -> master, robot driver -> slave |
//! | 6   | [`MessageKind::DeviceTorque`] | [`DeviceTorque`] | master -> device |
//! | 7   | [`MessageKind::LinkHealth`] | [`LinkHealth`] | both ways (each station its own) |
//! | 8   | [`MessageKind::JointCommand`] | [`JointCommand`] | slave -> robot driver |
//! | 9   | [`MessageKind::LinkTraffic`] | [`LinkTraffic`] | both ways (each station its own) |
//!
//! The body lists the struct's fields in declaration order, with no field
//! names or padding (versions 1 and 2 use the postcard format, but no call site
//! depends on that):
//!
//! | field type | encoding |
//! |------------|----------|
//! | `u64` | unsigned LEB128 varint, 1 to 10 bytes |
//! | `u32` | unsigned LEB128 varint, 1 to 5 bytes |
//! | `f64` | 8 bytes, IEEE 754 little endian; must be finite |
//! | `bool` | 1 byte, `0` or `1` |
//! | `[f64; 2]` | 2 × `f64`, no length |
//! | [`JointVec`] | varint length (≤ [`JointVec::CAPACITY`]), then that many `f64` |
//! | [`Spd2`] | 3 × `f64`: `m00, m01, m11`; must be positive definite |
//! | enum | varint variant index (declaration order), then the variant's data |
//! | `Option<T>` | 1 byte `0` (none) or `1` followed by `T` |
//!
//! [`decode`] is strict: it rejects another version, an unknown tag, a
//! truncated or over-long input, a malformed body, a joint vector over
//! capacity, any NaN or infinity, a matrix that is not SPD, and a value out
//! of its range (a [`LinkHealth`] budget below the configured one, a
//! [`JointCommand`] with more or fewer rates than positions, a
//! [`LinkTraffic`] round trip out of order), each with its
//! own [`DecodeError`] variant. It never panics, whatever the bytes.
//! `tests/wire_format.rs` pins the exact bytes of sample messages (the vectors are data,
//! `tests/golden_v2.json`, shared with the Python bindings' tests).
//!
//! # Versioning policy
//!
//! - Appending a variant at the end of an enum ([`TeleopState`],
//!   [`FaultReason`], [`NullSpaceLaw`], [`OperatorCommand`], ...) or
//!   appending a new [`MessageKind`] with a new tag keeps the version: old
//!   messages keep their exact bytes, and an old peer rejects the new value
//!   as [`DecodeError::Malformed`] / [`DecodeError::UnknownKind`] instead
//!   of misreading it. **Never reorder, remove or renumber** variants or
//!   tags.
//! - Any other change (a field added, removed, retyped or reordered, another
//!   body codec) bumps [`PROTOCOL_VERSION`]. Both stations must then be
//!   upgraded together: a peer on another version is rejected with
//!   [`DecodeError::UnsupportedVersion`], never half-understood.
//! - A failing golden vector in `tests/wire_format.rs` means such a
//!   migration is genuinely required, not that the vector needs updating.
//!
//! Version history: **1**, the first; **2** (2026-12) adds sessions: `Setpoint::session`
//! (the master's incarnation), `SlaveState::session` and `SlaveState::master_session` (the
//! slave's incarnation, the master session it follows), and numbers operator commands
//! ([`Command`]: session, seq, send time), so that a replayed or duplicated message is
//! recognised and a command is applied once.
//!
//! What this crate must not do: depend on the control math, a runtime or a network library
//! (it is the contract between processes, readable by any tool), accept a message it cannot
//! validate, or change a byte of an existing message without a version bump.

mod codec;
mod joints;
pub mod keys;
mod messages;
mod spd;

pub use crate::codec::{
    DecodeError, EncodeError, HEADER_LEN, MAX_MESSAGE_LEN, Message, MessageKind, PROTOCOL_VERSION,
    Payload, decode, decode_as, encode, encode_to_vec,
};
pub use crate::joints::{CapacityError, JointVec};
pub use crate::messages::{
    Command, DeviceJointState, DeviceTorque, FaultReason, Heartbeat, JointCommand, LinkHealth,
    LinkTraffic, NullSpaceLaw, OperatorCommand, Setpoint, SlaveState, StationRole, TeleopState,
    UnknownName,
};
pub use crate::spd::{Spd2, SpdError};
