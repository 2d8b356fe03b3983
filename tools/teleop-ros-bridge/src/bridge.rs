//! What the bridge does with one sample of the rig: which ROS topics it feeds and with what.
//! Pure: a payload in, CDR messages out; a payload that does not decode or does not fit is
//! counted by reason and produces nothing.

use std::collections::BTreeMap;

use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, FaultReason, Heartbeat, Setpoint, SlaveState, StationRole, TeleopState,
};

use crate::rmw::{self, NameError, RosType};
use crate::ros_msgs::{
    self, Header, JointState, Point, Pose, PoseStamped, Quaternion, StampOutOfRange, StringMsg,
    Time,
};

/// The slave's joints, as named in `robots/slave_2dof.toml`.
pub const SLAVE_JOINTS: [&str; 2] = ["theta1", "theta2"];
/// The master device's joints, as named in `robots/master_4dof.toml`.
pub const MASTER_JOINTS: [&str; 4] = ["q1", "q2", "q3", "q4"];
/// The default frame of the poses: the task frame the setpoints and the slave's
/// end-effector are expressed in.
pub const DEFAULT_FRAME_ID: &str = "teleop_task";
/// The default prefix of the topics.
pub const DEFAULT_TOPIC_PREFIX: &str = "/teleop";

/// One ROS topic the bridge publishes (its name is [`Topics::name`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RosTopic {
    /// `<prefix>/slave/joint_states`, `sensor_msgs/JointState`, from `SlaveState`.
    SlaveJointStates,
    /// `<prefix>/slave/ee_pose`, `geometry_msgs/PoseStamped`, from `SlaveState`.
    SlaveEePose,
    /// `<prefix>/slave/state`, `std_msgs/String`, from `SlaveState`.
    SlaveState,
    /// `<prefix>/master/setpoint`, `geometry_msgs/PoseStamped`, from `Setpoint`.
    MasterSetpoint,
    /// `<prefix>/master/state`, `std_msgs/String`, from the master's `Heartbeat`.
    MasterState,
    /// `<prefix>/master/device/joint_states`, `sensor_msgs/JointState`, from
    /// `DeviceJointState` on `teleop/<rig>/master/device/joint_state`.
    MasterDeviceJointStates,
}

impl RosTopic {
    /// Every topic, in the order of their entity ids.
    pub const ALL: [RosTopic; 6] = [
        RosTopic::SlaveJointStates,
        RosTopic::SlaveEePose,
        RosTopic::SlaveState,
        RosTopic::MasterSetpoint,
        RosTopic::MasterState,
        RosTopic::MasterDeviceJointStates,
    ];

    /// The name under the prefix.
    #[must_use]
    pub const fn suffix(self) -> &'static str {
        match self {
            Self::SlaveJointStates => "slave/joint_states",
            Self::SlaveEePose => "slave/ee_pose",
            Self::SlaveState => "slave/state",
            Self::MasterSetpoint => "master/setpoint",
            Self::MasterState => "master/state",
            Self::MasterDeviceJointStates => "master/device/joint_states",
        }
    }

    /// The message type.
    #[must_use]
    pub const fn ros_type(self) -> RosType {
        match self {
            Self::SlaveJointStates | Self::MasterDeviceJointStates => rmw::JOINT_STATE,
            Self::SlaveEePose | Self::MasterSetpoint => rmw::POSE_STAMPED,
            Self::SlaveState | Self::MasterState => rmw::STRING,
        }
    }
}

/// The topics' names: a prefix (an absolute ROS namespace, `/teleop` by default).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    prefix: String,
}

impl Topics {
    /// Topics under `prefix` (`/` or an absolute ROS name such as `/teleop` or `/lab/rig_a`).
    pub fn new(prefix: &str) -> Result<Self, NameError> {
        rmw::check_name("namespace", prefix, true)?;
        Ok(Self {
            prefix: prefix.trim_end_matches('/').to_owned(),
        })
    }

    /// The fully qualified name of `topic`.
    ///
    /// ```
    /// use teleop_ros_bridge::bridge::{RosTopic, Topics};
    /// let t = Topics::new("/teleop").expect("valid");
    /// assert_eq!(t.name(RosTopic::SlaveJointStates), "/teleop/slave/joint_states");
    /// assert_eq!(Topics::new("/").expect("valid").name(RosTopic::MasterState), "/master/state");
    /// ```
    #[must_use]
    pub fn name(&self, topic: RosTopic) -> String {
        format!("{}/{}", self.prefix, topic.suffix())
    }
}

/// One message to publish on one topic.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// The topic.
    pub topic: RosTopic,
    /// The message, CDR with its encapsulation header.
    pub cdr: Vec<u8>,
}

/// Why a payload on one of the bridged keys produced nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Refusal {
    /// `protocol::decode_as` rejected it (wrong version, kind, malformed, ...).
    Undecodable,
    /// A heartbeat on the master's key from a station that says it is the slave.
    WrongRole,
    /// Not as many joint positions (or velocities) as the robot has joints.
    JointCount,
    /// Its send time does not fit `builtin_interfaces/Time`.
    StampOutOfRange,
    /// The CDR encoder failed (never seen: every string here is short).
    Encode,
}

impl Refusal {
    /// Lower-case name, for logs and summaries.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Undecodable => "undecodable",
            Self::WrongRole => "wrong_role",
            Self::JointCount => "joint_count",
            Self::StampOutOfRange => "stamp_out_of_range",
            Self::Encode => "encode",
        }
    }
}

impl From<StampOutOfRange> for Refusal {
    fn from(_: StampOutOfRange) -> Self {
        Self::StampOutOfRange
    }
}

impl From<ros_msgs::CdrError> for Refusal {
    fn from(_: ros_msgs::CdrError) -> Self {
        Self::Encode
    }
}

/// The rig key a payload came on, among those the bridge reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Source {
    /// `teleop/<rig>/slave/state`.
    SlaveState,
    /// `teleop/<rig>/master/setpoint`.
    Setpoint,
    /// `teleop/<rig>/master/heartbeat`.
    MasterHeartbeat,
    /// `teleop/<rig>/master/device/joint_state`.
    DeviceJointState,
}

/// The mapping from a rig's messages to ROS messages, with its counters.
#[derive(Debug, Clone)]
pub struct Bridge {
    slave_state_key: String,
    setpoint_key: String,
    master_heartbeat_key: String,
    device_joint_state_key: String,
    frame_id: String,
    refused: BTreeMap<(Source, Refusal), u64>,
    accepted: BTreeMap<Source, u64>,
}

impl Bridge {
    /// A bridge for `rig`, with poses in `frame_id`.
    #[must_use]
    pub fn new(rig: &Rig, frame_id: &str) -> Self {
        Self {
            slave_state_key: keys::slave_state(rig),
            setpoint_key: keys::setpoint(rig),
            master_heartbeat_key: keys::master_heartbeat(rig),
            device_joint_state_key: keys::device_joint_state(rig),
            frame_id: frame_id.to_owned(),
            refused: BTreeMap::new(),
            accepted: BTreeMap::new(),
        }
    }

    /// Which bridged key `key` is (`None` for every other key of the rig).
    #[must_use]
    pub fn source(&self, key: &str) -> Option<Source> {
        if key == self.slave_state_key {
            Some(Source::SlaveState)
        } else if key == self.setpoint_key {
            Some(Source::Setpoint)
        } else if key == self.master_heartbeat_key {
            Some(Source::MasterHeartbeat)
        } else if key == self.device_joint_state_key {
            Some(Source::DeviceJointState)
        } else {
            None
        }
    }

    /// The ROS messages a payload on `key` makes (none for a key the bridge does not read,
    /// or a payload it refuses, which is counted).
    pub fn ingest(&mut self, key: &str, payload: &[u8]) -> Vec<Output> {
        let Some(source) = self.source(key) else {
            return Vec::new();
        };
        match self.convert(source, payload) {
            Ok(out) => {
                *self.accepted.entry(source).or_default() += 1;
                out
            }
            Err(reason) => {
                *self.refused.entry((source, reason)).or_default() += 1;
                Vec::new()
            }
        }
    }

    /// Payloads refused, by source and reason.
    #[must_use]
    pub fn refused(&self) -> &BTreeMap<(Source, Refusal), u64> {
        &self.refused
    }

    /// Payloads converted, by source.
    #[must_use]
    pub fn accepted(&self) -> &BTreeMap<Source, u64> {
        &self.accepted
    }

    fn convert(&self, source: Source, payload: &[u8]) -> Result<Vec<Output>, Refusal> {
        let undecodable = |_| Refusal::Undecodable;
        match source {
            Source::SlaveState => {
                let s: SlaveState = protocol::decode_as(payload).map_err(undecodable)?;
                let header = self.header(s.sent_ns)?;
                let joints = joint_state(
                    header.clone(),
                    &SLAVE_JOINTS,
                    s.q_rad.as_slice(),
                    s.qd_radps.as_slice(),
                )?;
                Ok(vec![
                    output(RosTopic::SlaveJointStates, &joints)?,
                    output(RosTopic::SlaveEePose, &pose(header, s.ee_position_m))?,
                    output(RosTopic::SlaveState, &state_text(s.state, s.fault))?,
                ])
            }
            Source::Setpoint => {
                let s: Setpoint = protocol::decode_as(payload).map_err(undecodable)?;
                let header = self.header(s.sent_ns)?;
                Ok(vec![output(
                    RosTopic::MasterSetpoint,
                    &pose(header, s.position_m),
                )?])
            }
            Source::MasterHeartbeat => {
                let h: Heartbeat = protocol::decode_as(payload).map_err(undecodable)?;
                if h.role != StationRole::Master {
                    return Err(Refusal::WrongRole);
                }
                Ok(vec![output(
                    RosTopic::MasterState,
                    &state_text(h.state, h.fault),
                )?])
            }
            Source::DeviceJointState => {
                let d: DeviceJointState = protocol::decode_as(payload).map_err(undecodable)?;
                let header = self.header(d.sent_ns)?;
                let joints = joint_state(
                    header,
                    &MASTER_JOINTS,
                    d.q_rad.as_slice(),
                    d.qd_radps.as_slice(),
                )?;
                Ok(vec![output(RosTopic::MasterDeviceJointStates, &joints)?])
            }
        }
    }

    fn header(&self, sent_ns: u64) -> Result<Header, Refusal> {
        Ok(Header {
            stamp: Time::from_unix_ns(sent_ns)?,
            frame_id: self.frame_id.clone(),
        })
    }
}

fn output<T: serde::Serialize>(topic: RosTopic, msg: &T) -> Result<Output, Refusal> {
    Ok(Output {
        topic,
        cdr: ros_msgs::to_cdr(msg)?,
    })
}

/// A joint state of a robot with joints `names`; velocities may be absent (empty), never of
/// another length.
fn joint_state(
    header: Header,
    names: &[&str],
    q: &[f64],
    qd: &[f64],
) -> Result<JointState, Refusal> {
    if q.len() != names.len() || !(qd.is_empty() || qd.len() == names.len()) {
        return Err(Refusal::JointCount);
    }
    Ok(JointState {
        header,
        name: names.iter().map(|n| (*n).to_owned()).collect(),
        position: q.to_vec(),
        velocity: qd.to_vec(),
        effort: Vec::new(),
    })
}

/// A planar position as a pose: z = 0, no rotation.
fn pose(header: Header, p: [f64; 2]) -> PoseStamped {
    PoseStamped {
        header,
        pose: Pose {
            position: Point {
                x: p[0],
                y: p[1],
                z: 0.0,
            },
            orientation: Quaternion::IDENTITY,
        },
    }
}

/// A station's state as text: its name (`enabled`, `hold`, ...), with the fault's reason
/// after a colon when there is one (`fault: tracking_error`).
///
/// ```
/// use protocol::{FaultReason, TeleopState};
/// use teleop_ros_bridge::bridge::state_text;
/// assert_eq!(state_text(TeleopState::Enabled, None).data, "enabled");
/// assert_eq!(
///     state_text(TeleopState::Fault, Some(FaultReason::LinkLost)).data,
///     "fault: link_lost"
/// );
/// ```
#[must_use]
pub fn state_text(state: TeleopState, fault: Option<FaultReason>) -> StringMsg {
    StringMsg {
        data: match fault {
            Some(f) => format!("{}: {}", state.as_str(), f.as_str()),
            None => state.as_str().to_owned(),
        },
    }
}
