//! Zenoh key-expression layout: the one place that says which message goes
//! on which key.
//!
//! Every key starts with [`ROOT`] and a validated [`Rig`] name, so several
//! rigs share one Zenoh network without seeing each other's traffic:
//!
//! | key expression                           | payload                          | publisher            | subscriber       | function                      |
//! |------------------------------------------|----------------------------------|----------------------|------------------|-------------------------------|
//! | `teleop/<rig>/master/setpoint`           | [`Setpoint`](crate::Setpoint)    | master station       | slave station    | [`setpoint`]                  |
//! | `teleop/<rig>/slave/state`               | [`SlaveState`](crate::SlaveState)| slave station        | master station   | [`slave_state`]               |
//! | `teleop/<rig>/master/heartbeat`          | [`Heartbeat`](crate::Heartbeat)  | master station       | slave station    | [`master_heartbeat`]          |
//! | `teleop/<rig>/slave/heartbeat`           | [`Heartbeat`](crate::Heartbeat)  | slave station        | master station   | [`slave_heartbeat`]           |
//! | `teleop/<rig>/operator/command`          | [`OperatorCommand`](crate::OperatorCommand) | operator UI / tests | master station (and slave) | [`operator_command`] |
//! | `teleop/<rig>/master/device/joint_state` | [`DeviceJointState`](crate::DeviceJointState) | hardware driver | master station | [`device_joint_state`] |
//! | `teleop/<rig>/master/device/torque`      | [`DeviceTorque`](crate::DeviceTorque) | master station  | hardware driver  | [`device_torque`]             |
//! | `teleop/<rig>/slave/robot/joint_state`   | [`DeviceJointState`](crate::DeviceJointState) | robot driver | slave station | [`robot_joint_state`] |
//! | `teleop/<rig>/slave/robot/command`       | [`JointCommand`](crate::JointCommand) | slave station   | robot driver     | [`robot_command`]             |
//! | `teleop/<rig>/alive/master`              | liveliness token (no payload)    | master station       | slave station    | [`alive_master`]              |
//! | `teleop/<rig>/alive/slave`               | liveliness token (no payload)    | slave station        | master station   | [`alive_slave`]               |
//! | `teleop/<rig>/health/master`             | [`LinkHealth`](crate::LinkHealth) | master station      | operator UI (`teleop-ctl watch`) | [`link_health`] |
//! | `teleop/<rig>/health/slave`              | [`LinkHealth`](crate::LinkHealth) | slave station       | operator UI (`teleop-ctl watch`) | [`link_health`] |
//! | `teleop/<rig>/traffic/master`            | [`LinkTraffic`](crate::LinkTraffic) | master station    | operator UI (`teleop-ctl watch`) | [`link_traffic`] |
//! | `teleop/<rig>/traffic/slave`             | [`LinkTraffic`](crate::LinkTraffic) | slave station     | operator UI (`teleop-ctl watch`) | [`link_traffic`] |
//!
//! Subscribers of both stations' link health use [`link_health_any`]
//! (`teleop/<rig>/health/*`), of both stations' link traffic
//! [`link_traffic_any`] (`teleop/<rig>/traffic/*`).
//!
//! Every payload is one message encoded with [`encode`](crate::encode) and
//! read with [`decode`](crate::decode) (or [`decode_as`](crate::decode_as)).
//! [`Topic`] lists the same table as data.
//!
//! ```
//! use protocol::keys::{self, Rig};
//! let rig: Rig = "bench-1".parse().expect("valid rig name");
//! assert_eq!(keys::setpoint(&rig), "teleop/bench-1/master/setpoint");
//! assert_eq!(keys::alive_slave(&rig), "teleop/bench-1/alive/slave");
//! ```

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{MessageKind, StationRole};

/// First chunk of every key.
pub const ROOT: &str = "teleop";

/// Rig name used when none is configured.
pub const DEFAULT_RIG: &str = "default";

/// Longest accepted rig name, in bytes.
pub const MAX_RIG_LEN: usize = 64;

/// A validated rig name: one non-empty Zenoh key chunk.
///
/// Rejected: the empty string, names longer than [`MAX_RIG_LEN`] bytes,
/// names starting with `@` (reserved by Zenoh), and any of `/ * $ # ?`,
/// whitespace or control characters.
///
/// ```
/// use protocol::keys::{Rig, RigError};
/// assert_eq!(Rig::new("lab-a_2").expect("valid").as_str(), "lab-a_2");
/// assert_eq!(Rig::new(""), Err(RigError::Empty));
/// assert!(matches!(Rig::new("a/b"), Err(RigError::ForbiddenChar { ch: '/', .. })));
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Rig(String);

/// Why a rig name was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum RigError {
    /// The name is empty.
    #[error("rig name is empty")]
    Empty,
    /// The name is longer than [`MAX_RIG_LEN`] bytes.
    #[error("rig name is {len} bytes long, at most {max} allowed")]
    TooLong {
        /// Length of the name, bytes.
        len: usize,
        /// [`MAX_RIG_LEN`].
        max: usize,
    },
    /// The name contains a character that is not allowed in one key chunk.
    #[error("rig name contains forbidden character {ch:?} at byte {index}")]
    ForbiddenChar {
        /// The character.
        ch: char,
        /// Its byte offset in the name.
        index: usize,
    },
    /// The name starts with `@`, which Zenoh reserves.
    #[error("rig name must not start with '@'")]
    ReservedPrefix,
}

impl Rig {
    /// Validates `name` as a rig name.
    ///
    /// ```
    /// assert!(protocol::keys::Rig::new("rig 1").is_err());
    /// ```
    pub fn new(name: &str) -> Result<Self, RigError> {
        validate(name)?;
        Ok(Self(name.to_owned()))
    }

    /// The name.
    ///
    /// ```
    /// assert_eq!(protocol::keys::Rig::default().as_str(), "default");
    /// ```
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

fn validate(name: &str) -> Result<(), RigError> {
    if name.is_empty() {
        return Err(RigError::Empty);
    }
    if name.len() > MAX_RIG_LEN {
        return Err(RigError::TooLong {
            len: name.len(),
            max: MAX_RIG_LEN,
        });
    }
    if name.starts_with('@') {
        return Err(RigError::ReservedPrefix);
    }
    if let Some((index, ch)) = name.char_indices().find(|&(_, c)| {
        matches!(c, '/' | '*' | '$' | '#' | '?') || c.is_whitespace() || c.is_control()
    }) {
        return Err(RigError::ForbiddenChar { ch, index });
    }
    Ok(())
}

impl Default for Rig {
    fn default() -> Self {
        Self(DEFAULT_RIG.to_owned())
    }
}

impl fmt::Display for Rig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for Rig {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl FromStr for Rig {
    type Err = RigError;
    fn from_str(s: &str) -> Result<Self, RigError> {
        Self::new(s)
    }
}

impl TryFrom<String> for Rig {
    type Error = RigError;
    fn try_from(s: String) -> Result<Self, RigError> {
        validate(&s)?;
        Ok(Self(s))
    }
}

impl From<Rig> for String {
    fn from(r: Rig) -> String {
        r.0
    }
}

/// One row of the key layout table (see the [module docs](self)).
///
/// ```
/// use protocol::keys::{Rig, Topic};
/// use protocol::MessageKind;
/// let rig = Rig::default();
/// assert_eq!(Topic::SlaveState.key(&rig), "teleop/default/slave/state");
/// assert_eq!(Topic::SlaveState.message_kind(), Some(MessageKind::SlaveState));
/// assert_eq!(Topic::AliveMaster.message_kind(), None);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Topic {
    /// `teleop/<rig>/master/setpoint`.
    Setpoint,
    /// `teleop/<rig>/slave/state`.
    SlaveState,
    /// `teleop/<rig>/master/heartbeat`.
    MasterHeartbeat,
    /// `teleop/<rig>/slave/heartbeat`.
    SlaveHeartbeat,
    /// `teleop/<rig>/operator/command`.
    OperatorCommand,
    /// `teleop/<rig>/master/device/joint_state`.
    DeviceJointState,
    /// `teleop/<rig>/master/device/torque`.
    DeviceTorque,
    /// `teleop/<rig>/slave/robot/joint_state`.
    RobotJointState,
    /// `teleop/<rig>/slave/robot/command`.
    RobotCommand,
    /// Liveliness token `teleop/<rig>/alive/master`.
    AliveMaster,
    /// Liveliness token `teleop/<rig>/alive/slave`.
    AliveSlave,
    /// `teleop/<rig>/health/master`.
    MasterLinkHealth,
    /// `teleop/<rig>/health/slave`.
    SlaveLinkHealth,
    /// `teleop/<rig>/traffic/master`.
    MasterLinkTraffic,
    /// `teleop/<rig>/traffic/slave`.
    SlaveLinkTraffic,
}

impl Topic {
    /// Every topic, in table order.
    pub const ALL: &'static [Topic] = &[
        Topic::Setpoint,
        Topic::SlaveState,
        Topic::MasterHeartbeat,
        Topic::SlaveHeartbeat,
        Topic::OperatorCommand,
        Topic::DeviceJointState,
        Topic::DeviceTorque,
        Topic::RobotJointState,
        Topic::RobotCommand,
        Topic::AliveMaster,
        Topic::AliveSlave,
        Topic::MasterLinkHealth,
        Topic::SlaveLinkHealth,
        Topic::MasterLinkTraffic,
        Topic::SlaveLinkTraffic,
    ];

    /// The key without the `teleop/<rig>/` prefix.
    ///
    /// ```
    /// assert_eq!(protocol::keys::Topic::DeviceTorque.suffix(), "master/device/torque");
    /// ```
    #[must_use]
    pub const fn suffix(self) -> &'static str {
        match self {
            Topic::Setpoint => "master/setpoint",
            Topic::SlaveState => "slave/state",
            Topic::MasterHeartbeat => "master/heartbeat",
            Topic::SlaveHeartbeat => "slave/heartbeat",
            Topic::OperatorCommand => "operator/command",
            Topic::DeviceJointState => "master/device/joint_state",
            Topic::DeviceTorque => "master/device/torque",
            Topic::RobotJointState => "slave/robot/joint_state",
            Topic::RobotCommand => "slave/robot/command",
            Topic::AliveMaster => "alive/master",
            Topic::AliveSlave => "alive/slave",
            Topic::MasterLinkHealth => "health/master",
            Topic::SlaveLinkHealth => "health/slave",
            Topic::MasterLinkTraffic => "traffic/master",
            Topic::SlaveLinkTraffic => "traffic/slave",
        }
    }

    /// The full key expression for `rig`.
    ///
    /// ```
    /// use protocol::keys::{Rig, Topic};
    /// let rig = Rig::new("r2").expect("valid");
    /// assert_eq!(Topic::OperatorCommand.key(&rig), "teleop/r2/operator/command");
    /// ```
    #[must_use]
    pub fn key(self, rig: &Rig) -> String {
        format!("{ROOT}/{}/{}", rig.as_str(), self.suffix())
    }

    /// The message kind carried on this topic; `None` for liveliness tokens.
    ///
    /// ```
    /// use protocol::{keys::Topic, MessageKind};
    /// assert_eq!(Topic::MasterHeartbeat.message_kind(), Some(MessageKind::Heartbeat));
    /// ```
    #[must_use]
    pub const fn message_kind(self) -> Option<MessageKind> {
        match self {
            Topic::Setpoint => Some(MessageKind::Setpoint),
            Topic::SlaveState => Some(MessageKind::SlaveState),
            Topic::MasterHeartbeat | Topic::SlaveHeartbeat => Some(MessageKind::Heartbeat),
            Topic::OperatorCommand => Some(MessageKind::OperatorCommand),
            Topic::DeviceJointState | Topic::RobotJointState => Some(MessageKind::DeviceJointState),
            Topic::DeviceTorque => Some(MessageKind::DeviceTorque),
            Topic::RobotCommand => Some(MessageKind::JointCommand),
            Topic::MasterLinkHealth | Topic::SlaveLinkHealth => Some(MessageKind::LinkHealth),
            Topic::MasterLinkTraffic | Topic::SlaveLinkTraffic => Some(MessageKind::LinkTraffic),
            Topic::AliveMaster | Topic::AliveSlave => None,
        }
    }

    /// `true` for the liveliness-token topics.
    ///
    /// ```
    /// assert!(protocol::keys::Topic::AliveSlave.is_liveliness());
    /// ```
    #[must_use]
    pub const fn is_liveliness(self) -> bool {
        self.message_kind().is_none()
    }
}

/// `teleop/<rig>/master/setpoint`: [`Setpoint`](crate::Setpoint), master -> slave.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::setpoint(&rig), "teleop/default/master/setpoint");
/// ```
#[must_use]
pub fn setpoint(rig: &Rig) -> String {
    Topic::Setpoint.key(rig)
}

/// `teleop/<rig>/slave/state`: [`SlaveState`](crate::SlaveState), slave -> master.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::slave_state(&rig), "teleop/default/slave/state");
/// ```
#[must_use]
pub fn slave_state(rig: &Rig) -> String {
    Topic::SlaveState.key(rig)
}

/// `teleop/<rig>/master/heartbeat`: the master's [`Heartbeat`](crate::Heartbeat).
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::master_heartbeat(&rig), "teleop/default/master/heartbeat");
/// ```
#[must_use]
pub fn master_heartbeat(rig: &Rig) -> String {
    Topic::MasterHeartbeat.key(rig)
}

/// `teleop/<rig>/slave/heartbeat`: the slave's [`Heartbeat`](crate::Heartbeat).
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::slave_heartbeat(&rig), "teleop/default/slave/heartbeat");
/// ```
#[must_use]
pub fn slave_heartbeat(rig: &Rig) -> String {
    Topic::SlaveHeartbeat.key(rig)
}

/// The heartbeat key of the station with `role`.
///
/// ```
/// use protocol::{keys, StationRole};
/// let rig = keys::Rig::default();
/// assert_eq!(keys::heartbeat(&rig, StationRole::Master), keys::master_heartbeat(&rig));
/// ```
#[must_use]
pub fn heartbeat(rig: &Rig, role: StationRole) -> String {
    match role {
        StationRole::Master => master_heartbeat(rig),
        StationRole::Slave => slave_heartbeat(rig),
    }
}

/// `teleop/<rig>/operator/command`: [`OperatorCommand`](crate::OperatorCommand).
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::operator_command(&rig), "teleop/default/operator/command");
/// ```
#[must_use]
pub fn operator_command(rig: &Rig) -> String {
    Topic::OperatorCommand.key(rig)
}

/// `teleop/<rig>/master/device/joint_state`:
/// [`DeviceJointState`](crate::DeviceJointState), hardware driver -> master station.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(
///     protocol::keys::device_joint_state(&rig),
///     "teleop/default/master/device/joint_state"
/// );
/// ```
#[must_use]
pub fn device_joint_state(rig: &Rig) -> String {
    Topic::DeviceJointState.key(rig)
}

/// `teleop/<rig>/master/device/torque`:
/// [`DeviceTorque`](crate::DeviceTorque), master station -> hardware driver.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::device_torque(&rig), "teleop/default/master/device/torque");
/// ```
#[must_use]
pub fn device_torque(rig: &Rig) -> String {
    Topic::DeviceTorque.key(rig)
}

/// `teleop/<rig>/slave/robot/joint_state`:
/// [`DeviceJointState`](crate::DeviceJointState), robot driver -> slave station.
///
/// The measured joint state of the slave arm, when an external robot driver
/// drives a real (or separately simulated) one.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(
///     protocol::keys::robot_joint_state(&rig),
///     "teleop/default/slave/robot/joint_state"
/// );
/// ```
#[must_use]
pub fn robot_joint_state(rig: &Rig) -> String {
    Topic::RobotJointState.key(rig)
}

/// `teleop/<rig>/slave/robot/command`:
/// [`JointCommand`](crate::JointCommand), slave station -> robot driver.
///
/// The joint motion the slave arm must track, when an external robot driver
/// drives a real (or separately simulated) one.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::robot_command(&rig), "teleop/default/slave/robot/command");
/// ```
#[must_use]
pub fn robot_command(rig: &Rig) -> String {
    Topic::RobotCommand.key(rig)
}

/// `teleop/<rig>/alive/master`: the master station's liveliness token.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::alive_master(&rig), "teleop/default/alive/master");
/// ```
#[must_use]
pub fn alive_master(rig: &Rig) -> String {
    Topic::AliveMaster.key(rig)
}

/// `teleop/<rig>/alive/slave`: the slave station's liveliness token.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::alive_slave(&rig), "teleop/default/alive/slave");
/// ```
#[must_use]
pub fn alive_slave(rig: &Rig) -> String {
    Topic::AliveSlave.key(rig)
}

/// The liveliness token key of the station with `role`.
///
/// ```
/// use protocol::{keys, StationRole};
/// let rig = keys::Rig::default();
/// assert_eq!(keys::alive(&rig, StationRole::Slave), keys::alive_slave(&rig));
/// ```
#[must_use]
pub fn alive(rig: &Rig, role: StationRole) -> String {
    match role {
        StationRole::Master => alive_master(rig),
        StationRole::Slave => alive_slave(rig),
    }
}

/// `teleop/<rig>/alive/*`: matches both stations' liveliness tokens of one rig.
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::alive_any(&rig), "teleop/default/alive/*");
/// ```
#[must_use]
pub fn alive_any(rig: &Rig) -> String {
    format!("{ROOT}/{}/alive/*", rig.as_str())
}

/// `teleop/*/alive/*`: matches every station of every rig on the network.
pub const ALIVE_ALL_RIGS: &str = "teleop/*/alive/*";

/// `teleop/<rig>/health/<role>`: the [`LinkHealth`](crate::LinkHealth) of
/// the station with `role` (`master` or `slave`), which that station
/// publishes.
///
/// ```
/// use protocol::{keys, StationRole};
/// let rig = keys::Rig::default();
/// assert_eq!(keys::link_health(&rig, StationRole::Master), "teleop/default/health/master");
/// assert_eq!(keys::link_health(&rig, StationRole::Slave), "teleop/default/health/slave");
/// ```
#[must_use]
pub fn link_health(rig: &Rig, role: StationRole) -> String {
    match role {
        StationRole::Master => Topic::MasterLinkHealth.key(rig),
        StationRole::Slave => Topic::SlaveLinkHealth.key(rig),
    }
}

/// `teleop/<rig>/health/*`: matches both stations' [`link_health`] keys of
/// one rig (for a subscriber; the publisher is in the message's `role`).
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::link_health_any(&rig), "teleop/default/health/*");
/// ```
#[must_use]
pub fn link_health_any(rig: &Rig) -> String {
    format!("{ROOT}/{}/health/*", rig.as_str())
}

/// `teleop/<rig>/traffic/<role>`: the [`LinkTraffic`](crate::LinkTraffic) of
/// the station with `role` (`master` or `slave`), which that station
/// publishes.
///
/// ```
/// use protocol::{keys, StationRole};
/// let rig = keys::Rig::default();
/// assert_eq!(keys::link_traffic(&rig, StationRole::Master), "teleop/default/traffic/master");
/// assert_eq!(keys::link_traffic(&rig, StationRole::Slave), "teleop/default/traffic/slave");
/// ```
#[must_use]
pub fn link_traffic(rig: &Rig, role: StationRole) -> String {
    match role {
        StationRole::Master => Topic::MasterLinkTraffic.key(rig),
        StationRole::Slave => Topic::SlaveLinkTraffic.key(rig),
    }
}

/// `teleop/<rig>/traffic/*`: matches both stations' [`link_traffic`] keys of
/// one rig (for a subscriber; the publisher is in the message's `role`).
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// assert_eq!(protocol::keys::link_traffic_any(&rig), "teleop/default/traffic/*");
/// ```
#[must_use]
pub fn link_traffic_any(rig: &Rig) -> String {
    format!("{ROOT}/{}/traffic/*", rig.as_str())
}

/// The key expression a station *subscribes* with to receive `key`: `key` with its first
/// chunk ([`ROOT`]) replaced by `*`, e.g. `*/<rig>/master/setpoint`.
///
/// Why: zenoh sends a subscriber's declaration to a peer with its key's longest wildcard-free
/// prefix replaced by a numeric id, declared to that peer once per session (a
/// `DeclareKeyExpr`). Over a UDP link that declaration is sent once, without
/// retransmission; when it is lost, the peer logs `Unknown wire expr` for this declaration
/// and for every later one on the same prefix, and the subscriber gets nothing for the
/// session's life, however often it is declared again (seen: the pair never engaged at 20 %
/// loss). A key expression that starts with a wildcard has no such prefix and goes out as
/// its full text every time, so declaring it again after a silence does recover. The
/// subscriber must keep only samples on `key` itself (the expression also matches `key`
/// under another root): [`is_subscribed_key`].
///
/// ```
/// let rig = protocol::keys::Rig::default();
/// let key = protocol::keys::setpoint(&rig);
/// assert_eq!(protocol::keys::subscription(&key), "*/default/master/setpoint");
/// assert!(protocol::keys::is_subscribed_key(&key, "teleop/default/master/setpoint"));
/// assert!(!protocol::keys::is_subscribed_key(&key, "other/default/master/setpoint"));
/// ```
#[must_use]
pub fn subscription(key: &str) -> String {
    match key.split_once('/') {
        Some((_, rest)) => format!("*/{rest}"),
        None => "*".to_owned(),
    }
}

/// Whether a sample on `sample_key`, received by a [`subscription`] to `key`, is on `key`.
#[must_use]
pub fn is_subscribed_key(key: &str, sample_key: &str) -> bool {
    key == sample_key
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_key_is_under_its_rig_and_unique() {
        let rig = Rig::new("r").expect("valid");
        let mut seen = std::collections::HashSet::new();
        for t in Topic::ALL {
            let key = t.key(&rig);
            assert!(key.starts_with("teleop/r/"), "{key}");
            assert!(seen.insert(key));
        }
    }

    /// Whether `key` matches `expr`, where a `*` chunk of `expr` stands for
    /// exactly one chunk (the only wildcard this module uses).
    fn matches(expr: &str, key: &str) -> bool {
        let (e, k): (Vec<&str>, Vec<&str>) = (expr.split('/').collect(), key.split('/').collect());
        e.len() == k.len() && e.iter().zip(&k).all(|(e, k)| *e == "*" || e == k)
    }

    #[test]
    fn link_health_keys_are_the_health_topics() {
        let rig = Rig::new("r").expect("valid");
        assert_eq!(
            link_health(&rig, StationRole::Master),
            Topic::MasterLinkHealth.key(&rig)
        );
        assert_eq!(
            link_health(&rig, StationRole::Slave),
            Topic::SlaveLinkHealth.key(&rig)
        );
        assert_eq!(
            link_health(&rig, StationRole::Slave),
            "teleop/r/health/slave"
        );
        for t in [Topic::MasterLinkHealth, Topic::SlaveLinkHealth] {
            assert_eq!(t.message_kind(), Some(MessageKind::LinkHealth));
            assert!(!t.is_liveliness());
        }
    }

    #[test]
    fn link_traffic_keys_are_the_traffic_topics() {
        let rig = Rig::new("r").expect("valid");
        assert_eq!(
            link_traffic(&rig, StationRole::Master),
            Topic::MasterLinkTraffic.key(&rig)
        );
        assert_eq!(
            link_traffic(&rig, StationRole::Slave),
            Topic::SlaveLinkTraffic.key(&rig)
        );
        assert_eq!(
            link_traffic(&rig, StationRole::Master),
            "teleop/r/traffic/master"
        );
        assert_eq!(
            link_traffic(&rig, StationRole::Slave),
            "teleop/r/traffic/slave"
        );
        for t in [Topic::MasterLinkTraffic, Topic::SlaveLinkTraffic] {
            assert_eq!(t.message_kind(), Some(MessageKind::LinkTraffic));
            assert!(!t.is_liveliness());
        }
    }

    #[test]
    fn wildcards_match_exactly_their_own_topics() {
        let rig = Rig::new("r").expect("valid");
        let other = Rig::new("r2").expect("valid");
        let health = [Topic::MasterLinkHealth, Topic::SlaveLinkHealth];
        let traffic = [Topic::MasterLinkTraffic, Topic::SlaveLinkTraffic];
        let alive = [Topic::AliveMaster, Topic::AliveSlave];
        for t in Topic::ALL {
            let key = t.key(&rig);
            assert_eq!(
                matches(&link_health_any(&rig), &key),
                health.contains(t),
                "{key}"
            );
            assert_eq!(
                matches(&link_traffic_any(&rig), &key),
                traffic.contains(t),
                "{key}"
            );
            assert_eq!(matches(&alive_any(&rig), &key), alive.contains(t), "{key}");
            assert_eq!(matches(ALIVE_ALL_RIGS, &key), alive.contains(t), "{key}");
            assert!(!matches(&link_health_any(&other), &key), "{key}");
            assert!(!matches(&link_traffic_any(&other), &key), "{key}");
            assert!(!matches(&alive_any(&other), &key), "{key}");
        }
    }

    #[test]
    fn hardware_keys_are_as_documented() {
        let rig = Rig::new("r").expect("valid");
        let rows = [
            (
                device_joint_state(&rig),
                Topic::DeviceJointState,
                "teleop/r/master/device/joint_state",
                MessageKind::DeviceJointState,
            ),
            (
                device_torque(&rig),
                Topic::DeviceTorque,
                "teleop/r/master/device/torque",
                MessageKind::DeviceTorque,
            ),
            (
                robot_joint_state(&rig),
                Topic::RobotJointState,
                "teleop/r/slave/robot/joint_state",
                MessageKind::DeviceJointState,
            ),
            (
                robot_command(&rig),
                Topic::RobotCommand,
                "teleop/r/slave/robot/command",
                MessageKind::JointCommand,
            ),
        ];
        for (key, topic, expected, kind) in rows {
            assert_eq!(key, expected);
            assert_eq!(topic.key(&rig), expected);
            assert_eq!(topic.message_kind(), Some(kind));
            assert!(!topic.is_liveliness());
        }
    }

    #[test]
    fn every_message_kind_has_a_topic() {
        for kind in MessageKind::ALL {
            assert!(
                Topic::ALL.iter().any(|t| t.message_kind() == Some(*kind)),
                "no topic carries {kind}"
            );
        }
    }

    #[test]
    fn rejects_each_forbidden_character() {
        for bad in [
            "a/b", "a*", "$x", "a#", "?", "a b", "a\tb", "a\nb", "a\u{7f}",
        ] {
            assert!(
                matches!(Rig::new(bad), Err(RigError::ForbiddenChar { .. })),
                "{bad:?} accepted"
            );
        }
        assert_eq!(Rig::new("@admin"), Err(RigError::ReservedPrefix));
        assert_eq!(
            Rig::new(&"x".repeat(MAX_RIG_LEN + 1)),
            Err(RigError::TooLong {
                len: MAX_RIG_LEN + 1,
                max: MAX_RIG_LEN
            })
        );
        assert!(Rig::new(&"x".repeat(MAX_RIG_LEN)).is_ok());
    }

    #[test]
    fn forbidden_char_reports_byte_index() {
        assert_eq!(
            Rig::new("é/"),
            Err(RigError::ForbiddenChar { ch: '/', index: 2 })
        );
    }
}
