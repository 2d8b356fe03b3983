//! The peers of a rig ([`Role`]), their certificate common names and what each may do on the
//! rig's keys ([`Permissions`]), taken from the key layout of `protocol::keys`.

use core::fmt;
use core::str::FromStr;

use protocol::StationRole;
use protocol::keys::{self, Rig};

/// One kind of peer on a rig; each gets its own certificate, key and Zenoh configuration.
///
/// ```
/// use teleop_certs::Role;
/// assert_eq!("master-device".parse::<Role>(), Ok(Role::MasterDevice));
/// assert_eq!(Role::SlaveRobot.as_str(), "slave-robot");
/// assert!("robot".parse::<Role>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Role {
    /// The master station (`master-station`).
    Master,
    /// The slave station (`slave-station`): the side that listens.
    Slave,
    /// The operator console (`teleop-ctl`), or any UI sending operator commands.
    Operator,
    /// The master's hardware driver (`master-station` with `device = "external"`).
    MasterDevice,
    /// The slave's robot driver (`slave-station` with `robot = "external"`).
    SlaveRobot,
}

impl Role {
    /// Every role, in the order files and ACL entries are written.
    pub const ALL: &'static [Role] = &[
        Role::Master,
        Role::Slave,
        Role::Operator,
        Role::MasterDevice,
        Role::SlaveRobot,
    ];

    /// The roles `teleop-certs init` writes unless told otherwise.
    pub const DEFAULT: &'static [Role] = &[Role::Master, Role::Slave, Role::Operator];

    /// The name used in file names, common names and the liveliness key.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Master => "master",
            Self::Slave => "slave",
            Self::Operator => "operator",
            Self::MasterDevice => "master-device",
            Self::SlaveRobot => "slave-robot",
        }
    }

    /// The station this role is, if it is one of the two stations.
    #[must_use]
    pub const fn station(self) -> Option<StationRole> {
        match self {
            Self::Master => Some(StationRole::Master),
            Self::Slave => Some(StationRole::Slave),
            _ => None,
        }
    }

    /// What a peer with this role's certificate may do on `rig`'s keys.
    ///
    /// ```
    /// use protocol::keys::Rig;
    /// use teleop_certs::Role;
    /// let rig = Rig::new("bench").unwrap();
    /// let p = Role::Operator.permissions(&rig);
    /// assert_eq!(p.puts, ["teleop/bench/operator/command"]);
    /// assert_eq!(p.token, "teleop/bench/alive/operator");
    /// ```
    #[must_use]
    pub fn permissions(self, rig: &Rig) -> Permissions {
        let token = liveliness_key(rig, self);
        match self {
            // runtime/src/skeleton.rs (heartbeat, operator commands, liveliness),
            // runtime/src/station.rs (link health, traffic), master-station/src/step.rs
            // (setpoint, external device).
            Self::Master => Permissions {
                puts: vec![
                    keys::setpoint(rig),
                    keys::master_heartbeat(rig),
                    keys::link_health(rig, StationRole::Master),
                    keys::link_traffic(rig, StationRole::Master),
                    keys::device_torque(rig),
                ],
                subscribes: vec![
                    keys::slave_state(rig),
                    keys::operator_command(rig),
                    keys::device_joint_state(rig),
                ],
                token,
                liveliness_subscribes: vec![keys::alive_slave(rig)],
                liveliness_queries: vec![],
            },
            // slave-station/src/main.rs and step.rs (setpoints in, state and robot command
            // out), the same shared pieces as the master.
            Self::Slave => Permissions {
                puts: vec![
                    keys::slave_state(rig),
                    keys::slave_heartbeat(rig),
                    keys::link_health(rig, StationRole::Slave),
                    keys::link_traffic(rig, StationRole::Slave),
                    keys::robot_command(rig),
                ],
                subscribes: vec![
                    keys::setpoint(rig),
                    keys::operator_command(rig),
                    keys::robot_joint_state(rig),
                ],
                token,
                liveliness_subscribes: vec![keys::alive_master(rig)],
                liveliness_queries: vec![],
            },
            // tools/teleop-ctl/src/main.rs: `send` puts the command after a liveliness
            // query of `alive/*`; `watch` subscribes to the states, heartbeats, health and
            // traffic of both stations.
            Self::Operator => Permissions {
                puts: vec![keys::operator_command(rig)],
                subscribes: vec![
                    keys::slave_state(rig),
                    keys::master_heartbeat(rig),
                    keys::slave_heartbeat(rig),
                    keys::link_health_any(rig),
                    keys::link_traffic_any(rig),
                ],
                token,
                liveliness_subscribes: vec![],
                liveliness_queries: vec![keys::alive_any(rig)],
            },
            // runtime/src/device.rs, seen from the driver's side.
            Self::MasterDevice => Permissions {
                puts: vec![keys::device_joint_state(rig)],
                subscribes: vec![keys::device_torque(rig)],
                token,
                liveliness_subscribes: vec![],
                liveliness_queries: vec![],
            },
            Self::SlaveRobot => Permissions {
                puts: vec![keys::robot_joint_state(rig)],
                subscribes: vec![keys::robot_command(rig)],
                token,
                liveliness_subscribes: vec![],
                liveliness_queries: vec![],
            },
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A role name that is not one of [`Role::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown role {name:?} (known: master, slave, operator, master-device, slave-robot)")]
pub struct UnknownRole {
    /// The name given.
    pub name: String,
}

impl FromStr for Role {
    type Err = UnknownRole;
    fn from_str(s: &str) -> Result<Self, UnknownRole> {
        Role::ALL
            .iter()
            .copied()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| UnknownRole { name: s.to_owned() })
    }
}

/// The key expressions a role may use, the input of the access-control rules.
///
/// Key expressions use only whole-chunk `*` wildcards (as `protocol::keys` does).
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub struct Permissions {
    /// Keys it may `put` on (concrete keys).
    pub puts: Vec<String>,
    /// Key expressions it may declare subscribers on.
    pub subscribes: Vec<String>,
    /// Its own liveliness token, `teleop/<rig>/alive/<role>`: the only one it may declare.
    pub token: String,
    /// Key expressions it may declare liveliness subscribers on.
    pub liveliness_subscribes: Vec<String>,
    /// Key expressions it may send liveliness queries (`liveliness().get`) on.
    pub liveliness_queries: Vec<String>,
}

/// `teleop/<rig>/alive/<role>`: the liveliness token `role` may declare (for the stations,
/// `protocol::keys::alive`).
///
/// ```
/// use protocol::keys::Rig;
/// use teleop_certs::{Role, liveliness_key};
/// let rig = Rig::default();
/// assert_eq!(liveliness_key(&rig, Role::Slave), protocol::keys::alive_slave(&rig));
/// ```
#[must_use]
pub fn liveliness_key(rig: &Rig, role: Role) -> String {
    match role.station() {
        Some(station) => keys::alive(rig, station),
        None => format!("{}/{}/alive/{}", keys::ROOT, rig.as_str(), role.as_str()),
    }
}

/// The certificate common name of `role` on `rig`: `teleop-<rig>-<role>`.
///
/// ```
/// use protocol::keys::Rig;
/// use teleop_certs::{Role, common_name};
/// assert_eq!(common_name(&Rig::new("lab-a").unwrap(), Role::Master), "teleop-lab-a-master");
/// ```
#[must_use]
pub fn common_name(rig: &Rig, role: Role) -> String {
    format!("teleop-{}-{}", rig.as_str(), role.as_str())
}

/// The common name of `rig`'s test CA: `teleop-<rig>-ca`.
///
/// ```
/// use protocol::keys::Rig;
/// assert_eq!(teleop_certs::ca_common_name(&Rig::new("r").unwrap()), "teleop-r-ca");
/// ```
#[must_use]
pub fn ca_common_name(rig: &Rig) -> String {
    format!("teleop-{}-ca", rig.as_str())
}

/// Whether two key expressions made of plain chunks and whole-chunk `*` wildcards have a key
/// in common.
pub(crate) fn intersects(a: &str, b: &str) -> bool {
    let (a, b): (Vec<&str>, Vec<&str>) = (a.split('/').collect(), b.split('/').collect());
    a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| *x == "*" || *y == "*" || x == y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_role_parses_back_and_has_its_own_token() {
        let rig = Rig::new("r").expect("valid");
        for role in Role::ALL {
            assert_eq!(role.as_str().parse::<Role>(), Ok(*role));
            let p = role.permissions(&rig);
            assert_eq!(p.token, format!("teleop/r/alive/{role}"));
            for k in p.puts.iter().chain(&p.subscribes) {
                assert!(k.starts_with("teleop/r/"), "{k}");
                assert!(!k.contains("**") && !k.contains("$*"), "{k}");
            }
            for k in &p.puts {
                assert!(!k.contains('*'), "{role} puts on a wildcard: {k}");
            }
        }
    }

    #[test]
    fn every_published_key_has_exactly_one_publisher_role() {
        let rig = Rig::new("r").expect("valid");
        let mut seen = std::collections::BTreeMap::new();
        for role in Role::ALL {
            for k in role.permissions(&rig).puts {
                assert!(seen.insert(k.clone(), *role).is_none(), "{k} twice");
            }
        }
        // Every topic of the key layout except the liveliness tokens is somebody's.
        for t in protocol::keys::Topic::ALL {
            if !t.is_liveliness() {
                assert!(seen.contains_key(&t.key(&rig)), "{t:?} has no publisher");
            }
        }
    }

    #[test]
    fn intersection_of_single_chunk_wildcards() {
        assert!(intersects("a/*/c", "a/b/c"));
        assert!(intersects("a/b/c", "a/b/c"));
        assert!(!intersects("a/b", "a/b/c"));
        assert!(!intersects("a/*/d", "a/b/c"));
    }
}
