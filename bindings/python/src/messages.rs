//! One Python class per message kind, each holding the Rust message it stands for.
//!
//! A class is built by [`message_class!`]: a frozen pyclass wrapping the `protocol` struct,
//! a constructor taking every field (positional or keyword, in declaration order), one
//! read-only property per field (its serde form, see [`crate::fields`]), `to_dict()`,
//! `from_dict()`, `replace(**changes)`, `encode()`, `__repr__`, `__eq__` (the Rust
//! `PartialEq`) and pickling. The constructor checks what the Rust type checks; the encoder
//! checks the rest (finite floats, ranges).

use protocol::{
    Command, DeviceJointState, DeviceTorque, Heartbeat, JointCommand, LinkHealth, LinkTraffic,
    Message, MessageKind, Setpoint, SlaveState,
};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple, PyType};

use crate::fields::Field;

macro_rules! message_class {
    (
        $(#[$doc:meta])*
        $py:ident => $ty:ident, $variant:ident, $name:literal {
            $( $(#[$fdoc:meta])* $f:ident ),+ $(,)?
        }
    ) => {
        $(#[$doc])*
        #[pyclass(module = "teleop_protocol", name = $name, frozen, eq)]
        #[derive(Clone, PartialEq)]
        pub struct $py(pub $ty);

        #[pymethods]
        impl $py {
            /// The message kind (`MessageKind::as_str` in Rust), e.g. `"setpoint"`.
            #[classattr]
            const KIND: &'static str = MessageKind::$variant.as_str();

            /// The wire tag of this kind (byte 1 of every message of it).
            #[classattr]
            const TAG: u8 = MessageKind::$variant.tag();

            #[new]
            // The Python constructor takes each field of the message.
            #[allow(clippy::too_many_arguments)]
            #[pyo3(signature = ($($f),+))]
            fn new($($f: &Bound<'_, PyAny>),+) -> PyResult<Self> {
                Ok(Self($ty {
                    $($f: Field::from_py($f, stringify!($f))?),+
                }))
            }

            $(
                $(#[$fdoc])*
                #[getter]
                fn $f<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                    Field::to_py(&self.0.$f, py)
                }
            )+

            /// The fields as a dict, in declaration order: the message's serde form (as the
            /// golden vectors file and the stations' JSON write it). `cls(**d)` (or
            /// `cls.from_dict(d)`) builds the same message again.
            fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let d = PyDict::new(py);
                $( d.set_item(stringify!($f), Field::to_py(&self.0.$f, py)?)?; )+
                Ok(d)
            }

            /// The message whose `to_dict()` is `d` (every field, no other key).
            #[classmethod]
            fn from_dict<'py>(
                cls: &Bound<'py, PyType>,
                d: &Bound<'py, PyDict>,
            ) -> PyResult<Bound<'py, PyAny>> {
                cls.call((), Some(d))
            }

            /// A copy with the fields named in `changes` replaced (checked as by the
            /// constructor); an unknown field name is a `TypeError`.
            #[pyo3(signature = (**changes))]
            fn replace<'py>(
                slf: &Bound<'py, Self>,
                changes: Option<&Bound<'py, PyDict>>,
            ) -> PyResult<Bound<'py, PyAny>> {
                let d = slf.get().to_dict(slf.py())?;
                if let Some(changes) = changes {
                    for (k, v) in changes.iter() {
                        if !d.contains(&k)? {
                            return Err(PyTypeError::new_err(format!(
                                "{} has no field {k}", $name
                            )));
                        }
                        d.set_item(k, v)?;
                    }
                }
                slf.get_type().call((), Some(&d))
            }

            /// The message on the wire: `teleop_protocol.encode(self)`.
            fn encode<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
                crate::encode_message(py, &Message::from(self.0))
            }

            fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
                let fields: Vec<String> = vec![
                    $( format!("{}={}", stringify!($f), Field::to_py(&self.0.$f, py)?.repr()?) ),+
                ];
                Ok(format!("{}({})", $name, fields.join(", ")))
            }

            fn __reduce__<'py>(
                slf: &Bound<'py, Self>,
            ) -> PyResult<(Bound<'py, PyType>, Bound<'py, PyTuple>)> {
                let py = slf.py();
                let this = slf.get();
                let args = PyTuple::new(py, [$( Field::to_py(&this.0.$f, py)? ),+])?;
                Ok((slf.get_type(), args))
            }
        }

        impl $py {
            /// The Python object of `m`.
            pub fn object(py: Python<'_>, m: $ty) -> PyResult<Bound<'_, PyAny>> {
                Ok(Bound::new(py, Self(m))?.into_any())
            }
        }
    };
}

message_class! {
    /// Master -> slave: the commanded end-effector motion in the task (= slave) frame
    /// (`protocol::Setpoint`), on `teleop/<rig>/master/setpoint`.
    PySetpoint => Setpoint, Setpoint, "Setpoint" {
        /// Sequence number, incremented per setpoint sent (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// Commanded end-effector position [x, y], m.
        position_m,
        /// Commanded end-effector velocity [x, y], m/s.
        velocity_mps,
        /// The operator has engaged teleoperation.
        engaged,
        /// The clutch is pressed: the slave must stay where it is.
        clutch,
        /// The master's state-machine state (a name of `TELEOP_STATES`).
        master_state,
        /// The master's session (its incarnation id), never 0.
        session,
    }
}

message_class! {
    /// Slave -> master: the slave's measured state (`protocol::SlaveState`), on
    /// `teleop/<rig>/slave/state`.
    PySlaveState => SlaveState, SlaveState, "SlaveState" {
        /// Sequence number, incremented per state sent (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// Joint positions, rad (at most `JOINT_CAPACITY`).
        q_rad,
        /// Joint rates, rad/s (at most `JOINT_CAPACITY`).
        qd_radps,
        /// Measured end-effector position [x, y], m.
        ee_position_m,
        /// The slave's penalised velocity manipulability ellipsoid, a symmetric positive
        /// definite 2x2 matrix: {"m00": .., "m01": .., "m11": ..} (also accepted: 3 floats).
        manipulability,
        /// The slave's state-machine state (a name of `TELEOP_STATES`).
        state,
        /// `seq` of the last setpoint the slave applied; 0 = none yet.
        last_applied_setpoint_seq,
        /// Why the slave is in hold or fault (a name of `FAULT_REASONS`); None otherwise.
        fault,
        /// The slave's session (its incarnation id), never 0.
        session,
        /// The master session the slave follows; 0 = none.
        master_session,
    }
}

message_class! {
    /// Both ways: a station's liveness and state (`protocol::Heartbeat`), on
    /// `teleop/<rig>/master/heartbeat` and `teleop/<rig>/slave/heartbeat`.
    PyHeartbeat => Heartbeat, Heartbeat, "Heartbeat" {
        /// The sending station (a name of `STATION_ROLES`).
        role,
        /// Sequence number, incremented per heartbeat sent (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// The sender's state-machine state (a name of `TELEOP_STATES`).
        state,
        /// Why the sender is in hold or fault (a name of `FAULT_REASONS`); None otherwise.
        fault,
    }
}

message_class! {
    /// Operator -> master (and slave): one operator command, numbered so that it is applied
    /// once (`protocol::Command`, kind `operator_command`), on `teleop/<rig>/operator/command`.
    PyCommand => Command, OperatorCommand, "Command" {
        /// The sender's session (one per console run), never 0.
        session,
        /// Sequence number within the session (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// What the operator asks for: a name of `OPERATOR_COMMANDS` ("engage", ...), or
        /// {"set_null_space_law": law} with law a name of `NULL_SPACE_LAWS`.
        command,
    }
}

message_class! {
    /// Hardware driver -> station: the measured joint state of a device or robot
    /// (`protocol::DeviceJointState`), on `teleop/<rig>/master/device/joint_state` (the
    /// master's device) or `teleop/<rig>/slave/robot/joint_state` (the slave's robot).
    PyDeviceJointState => DeviceJointState, DeviceJointState, "DeviceJointState" {
        /// Sequence number, incremented per sample (starts at 1).
        seq,
        /// Sample time, ns since the UNIX epoch.
        sent_ns,
        /// Joint positions, rad (at most `JOINT_CAPACITY`).
        q_rad,
        /// Joint rates, rad/s (at most `JOINT_CAPACITY`).
        qd_radps,
    }
}

message_class! {
    /// Master station -> its external device: joint torques to apply
    /// (`protocol::DeviceTorque`), on `teleop/<rig>/master/device/torque`.
    PyDeviceTorque => DeviceTorque, DeviceTorque, "DeviceTorque" {
        /// Sequence number, incremented per command (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// Joint torques, N m (at most `JOINT_CAPACITY`).
        tau_nm,
        /// False: the device must not apply `tau_nm` (apply zero / brake).
        enabled,
    }
}

message_class! {
    /// Both ways: how a station's link rule copes with its host's timing noise
    /// (`protocol::LinkHealth`), on `teleop/<rig>/health/<role>`. Encoding and decoding
    /// require budget_configured_us <= budget_effective_us <= budget_max_us and
    /// hold_entries_without_link_fault <= hold_entries.
    PyLinkHealth => LinkHealth, LinkHealth, "LinkHealth" {
        /// The publishing station (a name of `STATION_ROLES`).
        role,
        /// Sequence number (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// The HOLD budget configured, us.
        budget_configured_us,
        /// The HOLD budget in force, us.
        budget_effective_us,
        /// The longest the adaptive HOLD budget may grow to, us.
        budget_max_us,
        /// The station's own control-loop stall the budget covers, us.
        own_stall_max_us,
        /// The peer stall the budget covers, us.
        peer_stall_max_us,
        /// The host is too noisy for the configured budget.
        too_noisy,
        /// HOLD entries since the station started.
        hold_entries,
        /// Of `hold_entries`, those the hosts' own stalls explain.
        hold_entries_without_link_fault,
        /// Gaps in the peer's messages bridged without a HOLD.
        gaps_coasted,
    }
}

message_class! {
    /// Slave station -> its external robot driver: the joint motion to track
    /// (`protocol::JointCommand`), on `teleop/<rig>/slave/robot/command`. Encoding and
    /// decoding require as many rates as positions.
    PyJointCommand => JointCommand, JointCommand, "JointCommand" {
        /// Sequence number (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// Desired joint positions, rad (at most `JOINT_CAPACITY`).
        q_rad,
        /// Desired joint rates (feed-forward), rad/s; as many as `q_rad`.
        qd_radps,
        /// False: hold the arm where it is and ignore `q_rad` and `qd_radps`.
        enabled,
    }
}

message_class! {
    /// Both ways: a station's traffic on the link it watches (`protocol::LinkTraffic`), on
    /// `teleop/<rig>/traffic/<role>`. Encoding and decoding require rtt_p50_us <= rtt_max_us,
    /// both 0 when rtt_samples is 0.
    PyLinkTraffic => LinkTraffic, LinkTraffic, "LinkTraffic" {
        /// The publishing station (a name of `STATION_ROLES`).
        role,
        /// Sequence number (starts at 1).
        seq,
        /// Send time, ns since the UNIX epoch.
        sent_ns,
        /// Valid messages received from the peer since the station started.
        rx,
        /// Sequence numbers missing among them.
        seq_gaps,
        /// Round trips measured in the window.
        rtt_samples,
        /// Median round trip of the window, us.
        rtt_p50_us,
        /// Largest round trip of the window, us.
        rtt_max_us,
        /// Largest delivery excess of a peer message in the window, us.
        delivery_excess_max_us,
        /// The slave's playout buffer delay in force, us.
        playout_us,
    }
}

/// Calls `$mac!(PyClass, RustType, Variant)` for every message kind, in tag order.
macro_rules! for_each_kind {
    ($mac:ident) => {
        $mac!(PySetpoint, Setpoint, Setpoint);
        $mac!(PySlaveState, SlaveState, SlaveState);
        $mac!(PyHeartbeat, Heartbeat, Heartbeat);
        $mac!(PyCommand, Command, OperatorCommand);
        $mac!(PyDeviceJointState, DeviceJointState, DeviceJointState);
        $mac!(PyDeviceTorque, DeviceTorque, DeviceTorque);
        $mac!(PyLinkHealth, LinkHealth, LinkHealth);
        $mac!(PyJointCommand, JointCommand, JointCommand);
        $mac!(PyLinkTraffic, LinkTraffic, LinkTraffic);
    };
}

/// The Python object of a decoded message.
pub fn to_object(py: Python<'_>, message: Message) -> PyResult<Bound<'_, PyAny>> {
    macro_rules! arm {
        ($($py:ident, $variant:ident);+) => {
            match message {
                $(Message::$variant(m) => $py::object(py, m),)+
            }
        };
    }
    arm!(
        PySetpoint, Setpoint;
        PySlaveState, SlaveState;
        PyHeartbeat, Heartbeat;
        PyCommand, OperatorCommand;
        PyDeviceJointState, DeviceJointState;
        PyDeviceTorque, DeviceTorque;
        PyLinkHealth, LinkHealth;
        PyJointCommand, JointCommand;
        PyLinkTraffic, LinkTraffic
    )
}

/// The Rust message a Python message object holds; `TypeError` for anything else.
pub fn from_object(ob: &Bound<'_, PyAny>) -> PyResult<Message> {
    macro_rules! try_kind {
        ($py:ident, $ty:ident, $variant:ident) => {
            if let Ok(m) = ob.cast::<$py>() {
                return Ok(Message::from(m.get().0));
            }
        };
    }
    for_each_kind!(try_kind);
    Err(PyTypeError::new_err(format!(
        "expected a message (Setpoint, SlaveState, ...), got {}",
        ob.get_type().name()?
    )))
}

/// The class of every message kind, in tag order.
pub fn classes(py: Python<'_>) -> Vec<(MessageKind, Bound<'_, PyType>)> {
    let mut out = Vec::new();
    macro_rules! push {
        ($py:ident, $ty:ident, $variant:ident) => {
            out.push((MessageKind::$variant, py.get_type::<$py>()));
        };
    }
    for_each_kind!(push);
    out
}

/// Decodes `bytes` as a message of `kind` only (`protocol::decode_as`).
pub fn decode_kind<'py>(
    py: Python<'py>,
    kind: MessageKind,
    bytes: &[u8],
) -> PyResult<Bound<'py, PyAny>> {
    macro_rules! arm {
        ($($ty:ident, $variant:ident);+) => {
            match kind {
                $(MessageKind::$variant => protocol::decode_as::<$ty>(bytes).map(Message::from),)+
            }
        };
    }
    let decoded = arm!(
        Setpoint, Setpoint;
        SlaveState, SlaveState;
        Heartbeat, Heartbeat;
        Command, OperatorCommand;
        DeviceJointState, DeviceJointState;
        DeviceTorque, DeviceTorque;
        LinkHealth, LinkHealth;
        JointCommand, JointCommand;
        LinkTraffic, LinkTraffic
    );
    match decoded {
        Ok(m) => to_object(py, m),
        Err(e) => Err(crate::errors::decode_error(py, &e)),
    }
}

/// Registers every message class in `m`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    macro_rules! add {
        ($py:ident, $ty:ident, $variant:ident) => {
            m.add_class::<$py>()?;
        };
    }
    for_each_kind!(add);
    Ok(())
}
