//! The one encode and the one decode entry point, and their errors.
//!
//! Nothing outside this module names the codec (postcard): the body format
//! can be swapped by a protocol version bump without touching a call site.

use serde::Deserialize;

use crate::joints::RawJointVec;
use crate::spd::RawSpd2;
use crate::{
    Command, DeviceJointState, DeviceTorque, FaultReason, Heartbeat, JointCommand, JointVec,
    LinkHealth, LinkTraffic, Setpoint, SlaveState, Spd2, TeleopState,
};

/// The protocol version this crate writes and the only one it accepts.
///
/// Bump it for any change of the wire format other than appending an enum
/// variant or a message kind (see the crate docs).
pub const PROTOCOL_VERSION: u8 = 2;

/// Length of the fixed header: `[version: u8][kind: u8]`.
pub const HEADER_LEN: usize = 2;

/// A buffer of this many bytes holds any encoded message of this version.
pub const MAX_MESSAGE_LEN: usize = 256;

/// The kind tag in byte 1 of every message.
///
/// Tags are fixed forever: append new kinds with new tags, never renumber.
/// Tag 0 is reserved (never valid).
///
/// ```
/// use protocol::MessageKind;
/// assert_eq!(MessageKind::from_tag(1), Some(MessageKind::Setpoint));
/// assert_eq!(MessageKind::Setpoint.tag(), 1);
/// assert_eq!(MessageKind::from_tag(0), None);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`Setpoint`], master -> slave.
    Setpoint = 1,
    /// [`SlaveState`], slave -> master.
    SlaveState = 2,
    /// [`Heartbeat`], both ways.
    Heartbeat = 3,
    /// [`Command`] (an [`OperatorCommand`](crate::OperatorCommand), numbered), operator -> master.
    OperatorCommand = 4,
    /// [`DeviceJointState`], device -> master, robot driver -> slave.
    DeviceJointState = 5,
    /// [`DeviceTorque`], master -> device.
    DeviceTorque = 6,
    /// [`LinkHealth`], both ways (each station its own).
    LinkHealth = 7,
    /// [`JointCommand`], slave -> robot driver.
    JointCommand = 8,
    /// [`LinkTraffic`], both ways (each station its own).
    LinkTraffic = 9,
}

impl MessageKind {
    /// Every kind, in tag order.
    pub const ALL: &'static [MessageKind] = &[
        MessageKind::Setpoint,
        MessageKind::SlaveState,
        MessageKind::Heartbeat,
        MessageKind::OperatorCommand,
        MessageKind::DeviceJointState,
        MessageKind::DeviceTorque,
        MessageKind::LinkHealth,
        MessageKind::JointCommand,
        MessageKind::LinkTraffic,
    ];

    /// The wire tag.
    ///
    /// ```
    /// assert_eq!(protocol::MessageKind::DeviceTorque.tag(), 6);
    /// ```
    #[must_use]
    pub const fn tag(self) -> u8 {
        self as u8
    }

    /// The kind with this wire tag, if any.
    ///
    /// ```
    /// assert_eq!(protocol::MessageKind::from_tag(200), None);
    /// ```
    #[must_use]
    pub const fn from_tag(tag: u8) -> Option<Self> {
        Some(match tag {
            1 => Self::Setpoint,
            2 => Self::SlaveState,
            3 => Self::Heartbeat,
            4 => Self::OperatorCommand,
            5 => Self::DeviceJointState,
            6 => Self::DeviceTorque,
            7 => Self::LinkHealth,
            8 => Self::JointCommand,
            9 => Self::LinkTraffic,
            _ => return None,
        })
    }

    /// A snake-case name for logs and summaries.
    ///
    /// ```
    /// assert_eq!(protocol::MessageKind::SlaveState.as_str(), "slave_state");
    /// ```
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Setpoint => "setpoint",
            Self::SlaveState => "slave_state",
            Self::Heartbeat => "heartbeat",
            Self::OperatorCommand => "operator_command",
            Self::DeviceJointState => "device_joint_state",
            Self::DeviceTorque => "device_torque",
            Self::LinkHealth => "link_health",
            Self::JointCommand => "joint_command",
            Self::LinkTraffic => "link_traffic",
        }
    }
}

impl core::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Any message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// Master -> slave setpoint.
    Setpoint(Setpoint),
    /// Slave -> master state.
    SlaveState(SlaveState),
    /// Heartbeat, both ways.
    Heartbeat(Heartbeat),
    /// Operator command.
    OperatorCommand(Command),
    /// Joint state from an external hardware driver (master device or slave
    /// robot).
    DeviceJointState(DeviceJointState),
    /// External device torque command.
    DeviceTorque(DeviceTorque),
    /// A station's link health, both ways.
    LinkHealth(LinkHealth),
    /// Slave station's joint command to an external robot driver.
    JointCommand(JointCommand),
    /// A station's traffic on the link it watches, both ways.
    LinkTraffic(LinkTraffic),
}

impl Message {
    /// The kind of this message.
    ///
    /// ```
    /// use protocol::{Command, Message, MessageKind, OperatorCommand};
    /// let c = Command::new(1, 1, 0, OperatorCommand::Engage);
    /// assert_eq!(Message::from(c).kind(), MessageKind::OperatorCommand);
    /// ```
    #[must_use]
    pub const fn kind(&self) -> MessageKind {
        match self {
            Self::Setpoint(_) => MessageKind::Setpoint,
            Self::SlaveState(_) => MessageKind::SlaveState,
            Self::Heartbeat(_) => MessageKind::Heartbeat,
            Self::OperatorCommand(_) => MessageKind::OperatorCommand,
            Self::DeviceJointState(_) => MessageKind::DeviceJointState,
            Self::DeviceTorque(_) => MessageKind::DeviceTorque,
            Self::LinkHealth(_) => MessageKind::LinkHealth,
            Self::JointCommand(_) => MessageKind::JointCommand,
            Self::LinkTraffic(_) => MessageKind::LinkTraffic,
        }
    }

    /// The sender's sequence number (every kind carries one; the `Option` is kept for
    /// kinds to come).
    ///
    /// ```
    /// use protocol::{Command, Message, OperatorCommand, Setpoint};
    /// let sp = Setpoint { seq: 9, ..Setpoint::default() };
    /// assert_eq!(Message::from(sp).seq(), Some(9));
    /// let c = Command::new(1, 3, 0, OperatorCommand::Engage);
    /// assert_eq!(Message::from(c).seq(), Some(3));
    /// ```
    #[must_use]
    pub const fn seq(&self) -> Option<u64> {
        match self {
            Self::Setpoint(m) => Some(m.seq),
            Self::SlaveState(m) => Some(m.seq),
            Self::Heartbeat(m) => Some(m.seq),
            Self::OperatorCommand(m) => Some(m.seq),
            Self::DeviceJointState(m) => Some(m.seq),
            Self::DeviceTorque(m) => Some(m.seq),
            Self::LinkHealth(m) => Some(m.seq),
            Self::JointCommand(m) => Some(m.seq),
            Self::LinkTraffic(m) => Some(m.seq),
        }
    }

    /// The send time, ns since the UNIX epoch (every kind carries one).
    ///
    /// ```
    /// use protocol::{Message, Setpoint};
    /// let sp = Setpoint { sent_ns: 5, ..Setpoint::default() };
    /// assert_eq!(Message::from(sp).sent_ns(), Some(5));
    /// ```
    #[must_use]
    pub const fn sent_ns(&self) -> Option<u64> {
        match self {
            Self::Setpoint(m) => Some(m.sent_ns),
            Self::SlaveState(m) => Some(m.sent_ns),
            Self::Heartbeat(m) => Some(m.sent_ns),
            Self::OperatorCommand(m) => Some(m.sent_ns),
            Self::DeviceJointState(m) => Some(m.sent_ns),
            Self::DeviceTorque(m) => Some(m.sent_ns),
            Self::LinkHealth(m) => Some(m.sent_ns),
            Self::JointCommand(m) => Some(m.sent_ns),
            Self::LinkTraffic(m) => Some(m.sent_ns),
        }
    }
}

mod sealed {
    pub trait Sealed {}
}

/// A message body type: one of the types wrapped by [`Message`].
///
/// Used by [`decode_as`] to decode a message of an expected kind. Sealed:
/// it cannot be implemented outside this crate.
pub trait Payload: Sized + Into<Message> + sealed::Sealed {
    /// The kind tag of this body type.
    const KIND: MessageKind;

    /// Unwraps a [`Message`] of this kind; `None` for another kind.
    ///
    /// ```
    /// use protocol::{Command, Message, OperatorCommand, Payload, Setpoint};
    /// let c = Command::new(1, 1, 0, OperatorCommand::Engage);
    /// assert_eq!(Command::from_message(Message::from(c)), Some(c));
    /// assert_eq!(Setpoint::from_message(Message::from(c)), None);
    /// ```
    fn from_message(message: Message) -> Option<Self>;
}

macro_rules! payload {
    ($($ty:ident),+) => {$(
        payload!($ty => $ty);
    )+};
    ($ty:ident => $variant:ident) => {
        impl sealed::Sealed for $ty {}
        impl Payload for $ty {
            const KIND: MessageKind = MessageKind::$variant;
            fn from_message(message: Message) -> Option<Self> {
                match message {
                    Message::$variant(m) => Some(m),
                    _ => None,
                }
            }
        }
        impl From<$ty> for Message {
            fn from(m: $ty) -> Message {
                Message::$variant(m)
            }
        }
    };
}

payload!(Command => OperatorCommand);
payload!(
    Setpoint,
    SlaveState,
    Heartbeat,
    DeviceJointState,
    DeviceTorque,
    LinkHealth,
    JointCommand,
    LinkTraffic
);

/// Why a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// The output buffer is too small; [`MAX_MESSAGE_LEN`] bytes always
    /// suffice.
    #[error("output buffer of {capacity} bytes is too small for a {kind} message")]
    BufferTooSmall {
        /// Kind of the message being encoded.
        kind: MessageKind,
        /// Length of the buffer given.
        capacity: usize,
    },
    /// A float field is NaN or infinite; the peer would reject it, so it is
    /// never sent.
    #[error("{kind} field `{field}` is not finite")]
    NonFinite {
        /// Kind of the message being encoded.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
    },
    /// The codec failed for another reason (not expected to happen).
    #[error("{kind} message could not be serialised")]
    Codec {
        /// Kind of the message being encoded.
        kind: MessageKind,
    },
    /// A field holds a value out of its range (e.g. a [`LinkHealth`] budget
    /// below the configured one, a [`JointCommand`] with fewer or more rates
    /// than positions, or a [`LinkTraffic`] round trip out of order); the
    /// peer would reject it, so it is never sent.
    #[error("{kind} field `{field}` is out of range")]
    InvalidValue {
        /// Kind of the message being encoded.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
    },
}

/// Why bytes were rejected as a message. Decoding never panics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The input ended before the header or the body was complete.
    #[error("message truncated ({len} bytes)")]
    Truncated {
        /// Length of the input.
        len: usize,
    },
    /// The version byte is not [`PROTOCOL_VERSION`].
    #[error("unsupported protocol version {found} (this build speaks {supported})")]
    UnsupportedVersion {
        /// Version byte in the input.
        found: u8,
        /// [`PROTOCOL_VERSION`].
        supported: u8,
    },
    /// The kind byte is not a known [`MessageKind`] tag.
    #[error("unknown message kind tag {tag}")]
    UnknownKind {
        /// Kind byte in the input.
        tag: u8,
    },
    /// The body is not a valid encoding (bad varint, bad bool, unknown enum
    /// variant, ...).
    #[error("malformed {kind} body")]
    Malformed {
        /// Kind announced by the header.
        kind: MessageKind,
    },
    /// A complete message was followed by more bytes (a desynchronised or
    /// confused peer).
    #[error("{extra} trailing bytes after a {kind} message")]
    TrailingBytes {
        /// Kind announced by the header.
        kind: MessageKind,
        /// Number of bytes left over.
        extra: usize,
    },
    /// A joint vector declares more entries than [`JointVec::CAPACITY`].
    #[error("{kind} field `{field}` has {len} entries, capacity is {capacity}")]
    CapacityExceeded {
        /// Kind announced by the header.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
        /// Declared length.
        len: usize,
        /// [`JointVec::CAPACITY`].
        capacity: usize,
    },
    /// A float field is NaN or infinite.
    #[error("{kind} field `{field}` is not finite")]
    NonFinite {
        /// Kind announced by the header.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
    },
    /// A matrix field is finite but not symmetric positive definite.
    #[error("{kind} field `{field}` is not positive definite")]
    NotSpd {
        /// Kind announced by the header.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
    },
    /// A valid message of another kind than the one asked for
    /// (from [`decode_as`]).
    #[error("expected a {expected} message, got {found}")]
    UnexpectedKind {
        /// Kind asked for.
        expected: MessageKind,
        /// Kind received.
        found: MessageKind,
    },
    /// A well-formed field holds a value out of its range (e.g. a
    /// [`LinkHealth`] budget below the configured one, a [`JointCommand`]
    /// with fewer or more rates than positions, or a [`LinkTraffic`] round
    /// trip out of order).
    #[error("{kind} field `{field}` is out of range")]
    InvalidValue {
        /// Kind announced by the header.
        kind: MessageKind,
        /// Name of the offending field.
        field: &'static str,
    },
}

/// Encodes `message` into `buf` (header then body) and returns the number of
/// bytes written. Does not allocate.
///
/// Rejects messages with a non-finite float or a value out of its range
/// (see [`DecodeError::InvalidValue`]), so the peer is never sent what it
/// would reject.
///
/// ```
/// use protocol::{decode, encode, Command, Message, OperatorCommand, MAX_MESSAGE_LEN};
/// let mut buf = [0u8; MAX_MESSAGE_LEN];
/// let msg = Message::from(Command::new(9, 2, 0, OperatorCommand::ClutchPress));
/// let n = encode(&msg, &mut buf).expect("fits");
/// assert_eq!(decode(&buf[..n]), Ok(msg));
/// ```
pub fn encode(message: &Message, buf: &mut [u8]) -> Result<usize, EncodeError> {
    let kind = message.kind();
    if let Err(field) = check_finite(message) {
        return Err(EncodeError::NonFinite { kind, field });
    }
    if let Err(field) = check_ranges(message) {
        return Err(EncodeError::InvalidValue { kind, field });
    }
    let too_small = EncodeError::BufferTooSmall {
        kind,
        capacity: buf.len(),
    };
    let Some((header, body)) = buf.split_at_mut_checked(HEADER_LEN) else {
        return Err(too_small);
    };
    header[0] = PROTOCOL_VERSION;
    header[1] = kind.tag();
    let written = match message {
        Message::Setpoint(m) => postcard::to_slice(m, body),
        Message::SlaveState(m) => postcard::to_slice(m, body),
        Message::Heartbeat(m) => postcard::to_slice(m, body),
        Message::OperatorCommand(m) => postcard::to_slice(m, body),
        Message::DeviceJointState(m) => postcard::to_slice(m, body),
        Message::DeviceTorque(m) => postcard::to_slice(m, body),
        Message::LinkHealth(m) => postcard::to_slice(m, body),
        Message::JointCommand(m) => postcard::to_slice(m, body),
        Message::LinkTraffic(m) => postcard::to_slice(m, body),
    };
    match written {
        Ok(used) => Ok(HEADER_LEN + used.len()),
        Err(postcard::Error::SerializeBufferFull) => Err(too_small),
        Err(_) => Err(EncodeError::Codec { kind }),
    }
}

/// Encodes `message` into a new `Vec` (convenience for non-real-time code).
///
/// ```
/// use protocol::{encode_to_vec, Command, Message, OperatorCommand, PROTOCOL_VERSION};
/// let c = Command::new(5, 1, 2, OperatorCommand::Engage);
/// let bytes = encode_to_vec(&Message::from(c)).expect("valid");
/// assert_eq!(bytes, [PROTOCOL_VERSION, 4, 5, 1, 2, 0]);
/// ```
pub fn encode_to_vec(message: &Message) -> Result<Vec<u8>, EncodeError> {
    let mut buf = [0u8; MAX_MESSAGE_LEN];
    let n = encode(message, &mut buf)?;
    Ok(buf[..n].to_vec())
}

/// Decodes one complete message, strictly: the whole input must be exactly
/// one valid message of [`PROTOCOL_VERSION`]. Does not allocate and never
/// panics.
///
/// ```
/// use protocol::{decode, DecodeError, PROTOCOL_VERSION};
/// assert_eq!(decode(&[]), Err(DecodeError::Truncated { len: 0 }));
/// assert_eq!(
///     decode(&[99, 1]),
///     Err(DecodeError::UnsupportedVersion { found: 99, supported: PROTOCOL_VERSION })
/// );
/// assert_eq!(decode(&[PROTOCOL_VERSION, 0]), Err(DecodeError::UnknownKind { tag: 0 }));
/// ```
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    let truncated = DecodeError::Truncated { len: bytes.len() };
    let Some(&version) = bytes.first() else {
        return Err(truncated);
    };
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion {
            found: version,
            supported: PROTOCOL_VERSION,
        });
    }
    let Some(&tag) = bytes.get(1) else {
        return Err(truncated);
    };
    let kind = MessageKind::from_tag(tag).ok_or(DecodeError::UnknownKind { tag })?;
    let body = bytes.get(HEADER_LEN..).unwrap_or_default();
    let message = match kind {
        MessageKind::Setpoint => Message::Setpoint(body_of(kind, body)?),
        MessageKind::SlaveState => {
            Message::SlaveState(body_of::<RawSlaveState>(kind, body)?.validate()?)
        }
        MessageKind::Heartbeat => Message::Heartbeat(body_of(kind, body)?),
        MessageKind::OperatorCommand => Message::OperatorCommand(body_of(kind, body)?),
        MessageKind::DeviceJointState => {
            Message::DeviceJointState(body_of::<RawDeviceJointState>(kind, body)?.validate()?)
        }
        MessageKind::DeviceTorque => {
            Message::DeviceTorque(body_of::<RawDeviceTorque>(kind, body)?.validate()?)
        }
        MessageKind::LinkHealth => Message::LinkHealth(body_of(kind, body)?),
        MessageKind::JointCommand => {
            Message::JointCommand(body_of::<RawJointCommand>(kind, body)?.validate()?)
        }
        MessageKind::LinkTraffic => Message::LinkTraffic(body_of(kind, body)?),
    };
    check_finite(&message).map_err(|field| DecodeError::NonFinite { kind, field })?;
    check_ranges(&message).map_err(|field| DecodeError::InvalidValue { kind, field })?;
    Ok(message)
}

/// Decodes one message that must be of kind `T` (see [`decode`]); a valid
/// message of another kind gives [`DecodeError::UnexpectedKind`].
///
/// ```
/// use protocol::{decode_as, encode_to_vec, Command, DecodeError, Message, MessageKind, OperatorCommand, Setpoint};
/// let c = Command::new(1, 1, 0, OperatorCommand::Engage);
/// let bytes = encode_to_vec(&Message::from(c)).expect("valid");
/// assert_eq!(decode_as::<Command>(&bytes), Ok(c));
/// assert_eq!(
///     decode_as::<Setpoint>(&bytes),
///     Err(DecodeError::UnexpectedKind {
///         expected: MessageKind::Setpoint,
///         found: MessageKind::OperatorCommand,
///     })
/// );
/// ```
pub fn decode_as<T: Payload>(bytes: &[u8]) -> Result<T, DecodeError> {
    let message = decode(bytes)?;
    let found = message.kind();
    T::from_message(message).ok_or(DecodeError::UnexpectedKind {
        expected: T::KIND,
        found,
    })
}

/// Parses exactly one body of type `T` from `body`.
fn body_of<'de, T: Deserialize<'de>>(kind: MessageKind, body: &'de [u8]) -> Result<T, DecodeError> {
    match postcard::take_from_bytes::<T>(body) {
        Ok((value, [])) => Ok(value),
        Ok((_, rest)) => Err(DecodeError::TrailingBytes {
            kind,
            extra: rest.len(),
        }),
        Err(postcard::Error::DeserializeUnexpectedEnd) => Err(DecodeError::Truncated {
            len: HEADER_LEN + body.len(),
        }),
        Err(_) => Err(DecodeError::Malformed { kind }),
    }
}

/// The first non-finite float field of `message`, by name.
fn check_finite(message: &Message) -> Result<(), &'static str> {
    fn all(field: &'static str, values: &[f64]) -> Result<(), &'static str> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(field)
        }
    }
    match message {
        Message::Setpoint(m) => {
            all("position_m", &m.position_m)?;
            all("velocity_mps", &m.velocity_mps)
        }
        Message::SlaveState(m) => {
            all("q_rad", &m.q_rad)?;
            all("qd_radps", &m.qd_radps)?;
            all("ee_position_m", &m.ee_position_m)
            // `manipulability` is an Spd2, finite by construction.
        }
        Message::Heartbeat(_)
        | Message::OperatorCommand(_)
        | Message::LinkHealth(_)
        | Message::LinkTraffic(_) => Ok(()),
        Message::DeviceJointState(m) => {
            all("q_rad", &m.q_rad)?;
            all("qd_radps", &m.qd_radps)
        }
        Message::DeviceTorque(m) => all("tau_nm", &m.tau_nm),
        Message::JointCommand(m) => {
            all("q_rad", &m.q_rad)?;
            all("qd_radps", &m.qd_radps)
        }
    }
}

/// The first field of `message` whose value is out of its range, by name
/// (the ranges a well-formed body cannot express on its own).
fn check_ranges(message: &Message) -> Result<(), &'static str> {
    match message {
        Message::LinkHealth(m) => {
            if m.budget_effective_us < m.budget_configured_us {
                Err("budget_effective_us")
            } else if m.budget_max_us < m.budget_effective_us {
                // Also below the configured budget, since effective >= configured.
                Err("budget_max_us")
            } else if m.hold_entries_without_link_fault > m.hold_entries {
                Err("hold_entries_without_link_fault")
            } else {
                Ok(())
            }
        }
        Message::LinkTraffic(m) => {
            if m.rtt_max_us < m.rtt_p50_us {
                Err("rtt_max_us")
            } else if m.rtt_samples == 0 && m.rtt_p50_us != 0 {
                Err("rtt_p50_us")
            } else if m.rtt_samples == 0 && m.rtt_max_us != 0 {
                Err("rtt_max_us")
            } else {
                Ok(())
            }
        }
        Message::JointCommand(m) => {
            if m.qd_radps.len() == m.q_rad.len() {
                Ok(())
            } else {
                Err("qd_radps")
            }
        }
        Message::Setpoint(_)
        | Message::SlaveState(_)
        | Message::Heartbeat(_)
        | Message::OperatorCommand(_)
        | Message::DeviceJointState(_)
        | Message::DeviceTorque(_) => Ok(()),
    }
}

fn joints(
    kind: MessageKind,
    field: &'static str,
    raw: RawJointVec,
) -> Result<JointVec, DecodeError> {
    raw.into_joint_vec()
        .map_err(|e| DecodeError::CapacityExceeded {
            kind,
            field,
            len: e.len,
            capacity: e.capacity,
        })
}

// Unchecked mirrors of the messages that hold a joint vector or a matrix.
// Their field order and types must match the public structs exactly (the
// round-trip property tests and the golden vectors check this).

#[derive(Deserialize)]
struct RawSlaveState {
    seq: u64,
    sent_ns: u64,
    q_rad: RawJointVec,
    qd_radps: RawJointVec,
    ee_position_m: [f64; 2],
    manipulability: RawSpd2,
    state: TeleopState,
    last_applied_setpoint_seq: u64,
    fault: Option<FaultReason>,
    session: u64,
    master_session: u64,
}

impl RawSlaveState {
    fn validate(self) -> Result<SlaveState, DecodeError> {
        let kind = MessageKind::SlaveState;
        let q_rad = joints(kind, "q_rad", self.q_rad)?;
        let qd_radps = joints(kind, "qd_radps", self.qd_radps)?;
        let RawSpd2 { m00, m01, m11 } = self.manipulability;
        let field = "manipulability";
        if !(m00.is_finite() && m01.is_finite() && m11.is_finite()) {
            return Err(DecodeError::NonFinite { kind, field });
        }
        let manipulability =
            Spd2::new(m00, m01, m11).map_err(|_| DecodeError::NotSpd { kind, field })?;
        Ok(SlaveState {
            seq: self.seq,
            sent_ns: self.sent_ns,
            q_rad,
            qd_radps,
            ee_position_m: self.ee_position_m,
            manipulability,
            state: self.state,
            last_applied_setpoint_seq: self.last_applied_setpoint_seq,
            fault: self.fault,
            session: self.session,
            master_session: self.master_session,
        })
    }
}

#[derive(Deserialize)]
struct RawDeviceJointState {
    seq: u64,
    sent_ns: u64,
    q_rad: RawJointVec,
    qd_radps: RawJointVec,
}

impl RawDeviceJointState {
    fn validate(self) -> Result<DeviceJointState, DecodeError> {
        let kind = MessageKind::DeviceJointState;
        Ok(DeviceJointState {
            seq: self.seq,
            sent_ns: self.sent_ns,
            q_rad: joints(kind, "q_rad", self.q_rad)?,
            qd_radps: joints(kind, "qd_radps", self.qd_radps)?,
        })
    }
}

#[derive(Deserialize)]
struct RawDeviceTorque {
    seq: u64,
    sent_ns: u64,
    tau_nm: RawJointVec,
    enabled: bool,
}

impl RawDeviceTorque {
    fn validate(self) -> Result<DeviceTorque, DecodeError> {
        Ok(DeviceTorque {
            seq: self.seq,
            sent_ns: self.sent_ns,
            tau_nm: joints(MessageKind::DeviceTorque, "tau_nm", self.tau_nm)?,
            enabled: self.enabled,
        })
    }
}

#[derive(Deserialize)]
struct RawJointCommand {
    seq: u64,
    sent_ns: u64,
    q_rad: RawJointVec,
    qd_radps: RawJointVec,
    enabled: bool,
}

impl RawJointCommand {
    fn validate(self) -> Result<JointCommand, DecodeError> {
        let kind = MessageKind::JointCommand;
        Ok(JointCommand {
            seq: self.seq,
            sent_ns: self.sent_ns,
            q_rad: joints(kind, "q_rad", self.q_rad)?,
            qd_radps: joints(kind, "qd_radps", self.qd_radps)?,
            enabled: self.enabled,
        })
    }
}
