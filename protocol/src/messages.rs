//! Message bodies and the enums they carry.
//!
//! Every enum here is encoded on the wire by its variant *index* (in
//! declaration order): **append new variants at the end, never reorder or
//! remove one**, or old peers will misread new messages. In text (JSON,
//! TOML, summaries) the variants are named in lower case / snake case.

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{JointVec, Spd2};

/// Implements `as_str`, `Display`, `FromStr` and `ALL` for a field-less enum.
macro_rules! named_enum {
    ($ty:ident, $what:literal, { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            /// Every variant, in wire order.
            pub const ALL: &'static [$ty] = &[$($ty::$variant),+];

            /// The lower-case name used in text, e.g. in summaries and logs.
            #[must_use]
            pub const fn as_str(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $ty {
            type Err = UnknownName;
            fn from_str(s: &str) -> Result<Self, UnknownName> {
                match s {
                    $($name => Ok($ty::$variant),)+
                    _ => Err(UnknownName { what: $what }),
                }
            }
        }
    };
}

/// A name given to `FromStr` is not one of the enum's lower-case names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} name")]
#[non_exhaustive]
pub struct UnknownName {
    /// Which enum was being parsed, e.g. `"teleop state"`.
    pub what: &'static str,
}

/// State of a station's teleoperation state machine (`teleop::machine::TeleopMachine`): the
/// one state type of the project, on the wire and in the stations.
///
/// ```
/// use protocol::TeleopState;
/// assert_eq!(TeleopState::Hold.as_str(), "hold");
/// assert_eq!("aligning".parse::<TeleopState>(), Ok(TeleopState::Aligning));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TeleopState {
    /// Not teleoperating; the slave holds still.
    #[default]
    Disabled,
    /// The slave moves slowly to the master's mapped pose.
    Aligning,
    /// The slave follows the master.
    Enabled,
    /// Link stale or lost: the slave holds its position at zero velocity.
    Hold,
    /// Latched fault, cleared only by [`OperatorCommand::ResetFault`].
    Fault,
}

named_enum!(TeleopState, "teleop state", {
    Disabled => "disabled",
    Aligning => "aligning",
    Enabled => "enabled",
    Hold => "hold",
    Fault => "fault",
});

impl TeleopState {
    /// Whether the slave should move towards a target (aligning or following).
    #[must_use]
    pub const fn is_moving(self) -> bool {
        matches!(self, Self::Aligning | Self::Enabled)
    }

    /// Whether the operator has engaged (aligning, enabled or holding).
    #[must_use]
    pub const fn is_engaged(self) -> bool {
        matches!(self, Self::Aligning | Self::Enabled | Self::Hold)
    }
}

/// Why a station is in [`TeleopState::Hold`] or [`TeleopState::Fault`].
///
/// ```
/// use protocol::FaultReason;
/// assert_eq!(FaultReason::StaleSetpoint.as_str(), "stale_setpoint");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultReason {
    /// End-effector tracking error beyond tolerance (fault).
    TrackingError,
    /// A joint position limit was reached (fault).
    JointLimit,
    /// A joint velocity limit was exceeded (fault).
    VelocityLimit,
    /// NaN or infinite data in a command or measurement (fault).
    NonFinite,
    /// The slave's setpoint watchdog expired (hold).
    StaleSetpoint,
    /// The master's slave-state watchdog expired (hold).
    StaleSlaveState,
    /// The peer's heartbeat or liveliness token disappeared (hold).
    LinkLost,
    /// The peer station reports a fault (the master latches FAULT when the slave does).
    PeerFault,
    /// An external device stopped sending joint states (hold): the master's device, or the
    /// slave's robot driver.
    DeviceLost,
    /// Alignment did not converge within its time budget (fault).
    AlignmentTimeout,
    /// The slave follows another master's session: this master is refused (fault).
    SessionRefused,
}

named_enum!(FaultReason, "fault reason", {
    TrackingError => "tracking_error",
    JointLimit => "joint_limit",
    VelocityLimit => "velocity_limit",
    NonFinite => "non_finite",
    StaleSetpoint => "stale_setpoint",
    StaleSlaveState => "stale_slave_state",
    LinkLost => "link_lost",
    PeerFault => "peer_fault",
    DeviceLost => "device_lost",
    AlignmentTimeout => "alignment_timeout",
    SessionRefused => "session_refused",
});

/// Which station sent a message.
///
/// ```
/// assert_eq!(protocol::StationRole::Slave.as_str(), "slave");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StationRole {
    /// The master station (operator side).
    Master,
    /// The slave station (patient side).
    Slave,
}

named_enum!(StationRole, "station role", {
    Master => "master",
    Slave => "slave",
});

/// The null-space law of a redundant master: what its null-space controller optimises. The one
/// law enum of the project: the controller (`control::MasterController`), the stations'
/// configuration and the operator command all use it.
///
/// ```
/// assert_eq!("tmi".parse::<protocol::NullSpaceLaw>(), Ok(protocol::NullSpaceLaw::Tmi));
/// assert_eq!(protocol::NullSpaceLaw::None.as_str(), "none");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NullSpaceLaw {
    /// Minimise the teleoperation manipulability index (match the master's ellipsoid to the
    /// slave's): `tau_N = -alpha d nu/dq`.
    #[default]
    Tmi,
    /// Maximise the master's own Yoshikawa index: `tau_N = +alpha d mu/dq`.
    Yoshikawa,
    /// No secondary objective: only the null-space damping acts (the law of a master without
    /// redundancy, such as the 2-DoF "Rehab" master). Wire value 2, which protocol version 1
    /// called "rehab".
    None,
}

named_enum!(NullSpaceLaw, "null-space law", {
    Tmi => "tmi",
    Yoshikawa => "yoshikawa",
    None => "none",
});

/// Master -> slave: the commanded end-effector motion in the task (= slave)
/// frame, after scaling and registration.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setpoint {
    /// Sequence number, incremented per setpoint sent (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// Commanded end-effector position (x, y), m.
    pub position_m: [f64; 2],
    /// Commanded end-effector velocity (x, y), m/s.
    pub velocity_mps: [f64; 2],
    /// The operator has engaged teleoperation.
    pub engaged: bool,
    /// The clutch is pressed: the slave must stay where it is.
    pub clutch: bool,
    /// The master's state-machine state.
    pub master_state: TeleopState,
    /// The master's session: an incarnation id fixed when the master starts (renewed when
    /// the slave lets it go), never 0. The slave follows one session at a time, with strictly
    /// increasing `seq`.
    pub session: u64,
}

/// Slave -> master: the slave's measured state, published every
/// (decimated) control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlaveState {
    /// Sequence number, incremented per state sent (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// Joint positions, rad.
    pub q_rad: JointVec,
    /// Joint rates, rad/s.
    pub qd_radps: JointVec,
    /// Measured end-effector position (x, y), m.
    pub ee_position_m: [f64; 2],
    /// The slave's penalised velocity manipulability ellipsoid.
    pub manipulability: Spd2,
    /// The slave's state-machine state.
    pub state: TeleopState,
    /// `seq` of the last setpoint the slave applied; 0 = none yet.
    pub last_applied_setpoint_seq: u64,
    /// Why the slave is in Hold or Fault; `None` otherwise.
    pub fault: Option<FaultReason>,
    /// The slave's session: an incarnation id fixed when the slave starts, never 0.
    pub session: u64,
    /// The master session the slave follows; 0 = none (it follows no master).
    pub master_session: u64,
}

/// Both ways: a station's liveness and state, sent at a fixed rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Heartbeat {
    /// The sending station.
    pub role: StationRole,
    /// Sequence number, incremented per heartbeat sent (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// The sender's state-machine state.
    pub state: TeleopState,
    /// Why the sender is in Hold or Fault; `None` otherwise.
    pub fault: Option<FaultReason>,
}

/// Operator -> master station (and, forwarded, the slave): a request to
/// change state or mode.
///
/// ```
/// use protocol::{NullSpaceLaw, OperatorCommand};
/// let c = OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::Yoshikawa);
/// assert_ne!(c, OperatorCommand::Engage);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OperatorCommand {
    /// Start teleoperation (goes through Aligning).
    Engage,
    /// Stop teleoperation.
    Disengage,
    /// Press the clutch: the master moves freely, the slave stays.
    ClutchPress,
    /// Release the clutch: the offset is re-taken, nothing jumps.
    ClutchRelease,
    /// Clear a latched fault.
    ResetFault,
    /// Change the master's null-space law.
    SetNullSpaceLaw(NullSpaceLaw),
}

/// Operator -> master station (and the slave): one [`OperatorCommand`], numbered so that it
/// is applied once.
///
/// `session` is fixed by the sender (one per operator console or `teleop-ctl` run, never 0)
/// and `seq` increases strictly within it: a station applies a command only if its `seq` is
/// above the last one it applied from that session.
///
/// ```
/// use protocol::{Command, OperatorCommand};
/// let c = Command::new(7, 1, 0, OperatorCommand::Engage);
/// assert_eq!((c.session, c.seq, c.command), (7, 1, OperatorCommand::Engage));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Command {
    /// The sender's session (one per console run), never 0.
    pub session: u64,
    /// Sequence number within the session (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// What the operator asks for.
    pub command: OperatorCommand,
}

impl Command {
    /// `command`, number `seq` of `session`, sent at `sent_ns`.
    #[must_use]
    pub const fn new(session: u64, seq: u64, sent_ns: u64, command: OperatorCommand) -> Self {
        Self {
            session,
            seq,
            sent_ns,
            command,
        }
    }
}

/// External hardware driver -> station: measured joint state of a real (or
/// separately simulated) robot.
///
/// A generic joint state of a piece of hardware: the master device's on
/// `master/device/joint_state` (to the master station), the slave arm's on
/// `slave/robot/joint_state` (to the slave station); see [`keys`](crate::keys).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceJointState {
    /// Sequence number, incremented per sample (starts at 1).
    pub seq: u64,
    /// Sample time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// Joint positions, rad.
    pub q_rad: JointVec,
    /// Joint rates, rad/s.
    pub qd_radps: JointVec,
}

/// Master station -> external master device: joint torques to apply.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceTorque {
    /// Sequence number, incremented per command (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// Joint torques, N·m.
    pub tau_nm: JointVec,
    /// `false`: the device must not apply `tau_nm` (apply zero / brake).
    pub enabled: bool,
}

/// Both ways (each station publishes its own, at its heartbeat rate): how a
/// station's link rule copes with the timing noise of its host.
///
/// The HOLD budget is the time without a valid peer message after which
/// the station holds (`watchdog_budget_ms` in its configuration). An
/// adaptive link rule may lengthen it, within [`budget_max_us`], when the
/// station measures stalls of its own control loop or of the peer's sends;
/// the message says so, so that an operator sees a host too noisy for the
/// configured budget. Every duration is in microseconds, every count since
/// the station started.
///
/// [`decode`](crate::decode) rejects (and [`encode`](crate::encode) refuses)
/// budgets out of order, `budget_configured_us <= budget_effective_us <=
/// budget_max_us`, and more HOLD entries without a link fault than HOLD
/// entries, as [`DecodeError::InvalidValue`](crate::DecodeError::InvalidValue).
///
/// [`budget_max_us`]: LinkHealth::budget_max_us
///
/// ```
/// use protocol::{decode, encode_to_vec, LinkHealth, Message, StationRole};
/// let h = LinkHealth {
///     role: StationRole::Slave,
///     seq: 12,
///     sent_ns: 1_700_000_000_000_000_000,
///     budget_configured_us: 20_000,
///     budget_effective_us: 49_000,
///     budget_max_us: 100_000,
///     own_stall_max_us: 31_200,
///     peer_stall_max_us: 27_000,
///     too_noisy: true,
///     hold_entries: 3,
///     hold_entries_without_link_fault: 2,
///     gaps_coasted: 41,
/// };
/// let bytes = encode_to_vec(&Message::from(h)).expect("valid");
/// assert_eq!(decode(&bytes), Ok(Message::LinkHealth(h)));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkHealth {
    /// The publishing station.
    pub role: StationRole,
    /// Sequence number, incremented per link-health message sent (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch (the sender's wall clock).
    pub sent_ns: u64,
    /// The HOLD budget configured (`watchdog_budget_ms`), us.
    pub budget_configured_us: u32,
    /// The HOLD budget in force now, us: at least `budget_configured_us`
    /// (more when the adaptive rule has lengthened it), at most
    /// `budget_max_us`.
    pub budget_effective_us: u32,
    /// The longest the adaptive HOLD budget may grow to, us; at least
    /// `budget_configured_us` (equal when the budget is not adaptive).
    pub budget_max_us: u32,
    /// The stall of this station's own control loop that the budget covers:
    /// the second longest in the noise window (the last 60 s; the longest is
    /// forgiven as an outlier), us.
    pub own_stall_max_us: u32,
    /// The peer stall the budget covers: the second longest gap between two
    /// consecutive peer messages as the peer stamped them (their `sent_ns`),
    /// in the noise window (the last 60 s), us.
    pub peer_stall_max_us: u32,
    /// The host is too noisy for the configured budget: the budget in force
    /// is longer than the configured one, or the noise measured would need
    /// more than `budget_max_us`.
    pub too_noisy: bool,
    /// Number of HOLD entries since the station started.
    pub hold_entries: u32,
    /// Of `hold_entries`, the ones the hosts' own stalls explain (nothing
    /// was lost on the link); at most `hold_entries`.
    pub hold_entries_without_link_fault: u32,
    /// Number of gaps in the peer's messages bridged without a HOLD since the
    /// station started.
    pub gaps_coasted: u64,
}

/// Both ways (each station publishes its own, with its [`LinkHealth`], at its
/// heartbeat rate, on `teleop/<rig>/traffic/<role>`): a station's traffic on
/// the link it watches, for an operator's view (`teleop-ctl watch`).
///
/// The link watched is the peer's stream: setpoints on the slave, slave
/// states on the master. Counts are since the station started, windows since
/// its previous `LinkTraffic`. One-way delay is not measured (the hosts'
/// clocks need not agree): half the round trip is the estimate. Every
/// duration is in microseconds.
///
/// [`decode`](crate::decode) rejects (and [`encode`](crate::encode) refuses)
/// a largest round trip below the median, `rtt_max_us < rtt_p50_us`, and a
/// non-zero median or largest round trip without a round trip measured,
/// `rtt_samples == 0`, as
/// [`DecodeError::InvalidValue`](crate::DecodeError::InvalidValue).
///
/// ```
/// use protocol::{decode, encode_to_vec, LinkTraffic, Message, StationRole};
/// let t = LinkTraffic {
///     role: StationRole::Master,
///     seq: 12,
///     sent_ns: 1_700_000_000_000_000_000,
///     rx: 120_000,
///     seq_gaps: 12,
///     rtt_samples: 100,
///     rtt_p50_us: 850,
///     rtt_max_us: 2_400,
///     delivery_excess_max_us: 1_300,
///     playout_us: 0,
/// };
/// let bytes = encode_to_vec(&Message::from(t)).expect("valid");
/// assert_eq!(decode(&bytes), Ok(Message::LinkTraffic(t)));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkTraffic {
    /// The publishing station.
    pub role: StationRole,
    /// Sequence number, incremented per link-traffic message sent (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch (the sender's wall clock).
    pub sent_ns: u64,
    /// Number of valid messages received from the peer on the link watched
    /// (setpoints on the slave, slave states on the master) since the
    /// station started.
    pub rx: u64,
    /// Number of sequence numbers missing among them (lost, or reordered on
    /// the way) since the station started.
    pub seq_gaps: u64,
    /// Number of round trips (a setpoint sent -> the slave state
    /// acknowledging it) measured in the window; always 0 from the slave.
    pub rtt_samples: u32,
    /// The median of the window's round trips, us; 0 when `rtt_samples` is 0.
    pub rtt_p50_us: u32,
    /// The largest of the window's round trips, us: at least `rtt_p50_us`;
    /// 0 when `rtt_samples` is 0.
    pub rtt_max_us: u32,
    /// The largest delivery excess of a peer message in the window, us: its
    /// time on the way beyond the fastest recent delivery (the link's and
    /// the hosts' jitter).
    pub delivery_excess_max_us: u32,
    /// The slave's playout (jitter) buffer delay in force, us; 0 from the
    /// master, or with the buffer off.
    pub playout_us: u32,
}

/// Slave station -> external robot driver: the joint motion to track, for a
/// position-controlled slave arm.
///
/// `q_rad` and `qd_radps` have one entry per joint, the same number.
/// [`decode`](crate::decode) rejects (and [`encode`](crate::encode) refuses)
/// vectors of different lengths, as
/// [`DecodeError::InvalidValue`](crate::DecodeError::InvalidValue) on
/// `qd_radps`. Both are checked, and must be finite, even when `enabled` is
/// `false`.
///
/// ```
/// use protocol::{decode_as, encode_to_vec, JointCommand, JointVec, Message};
/// let c = JointCommand {
///     seq: 1,
///     sent_ns: 1_700_000_000_000_000_000,
///     q_rad: JointVec::try_from([0.5, -0.25]).expect("fits"),
///     qd_radps: JointVec::try_from([0.0, 0.1]).expect("fits"),
///     enabled: true,
/// };
/// let bytes = encode_to_vec(&Message::from(c)).expect("valid");
/// assert_eq!(decode_as::<JointCommand>(&bytes), Ok(c));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointCommand {
    /// Sequence number, incremented per command (starts at 1).
    pub seq: u64,
    /// Send time, ns since the UNIX epoch.
    pub sent_ns: u64,
    /// Desired joint positions, rad.
    pub q_rad: JointVec,
    /// Desired joint rates (feed-forward), rad/s; as many as `q_rad`.
    pub qd_radps: JointVec,
    /// `false`: the driver must hold the arm where it is (brakes or zero
    /// velocity) and ignore `q_rad` and `qd_radps`.
    pub enabled: bool,
}
