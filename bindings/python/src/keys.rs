//! `teleop_protocol.keys`: the Zenoh key expressions of `protocol::keys`.
//!
//! Every function takes the rig name first and validates it as `protocol::keys::Rig` does
//! (non-empty, at most `MAX_RIG_LEN` bytes, not starting with `@`, none of `/ * $ # ?`,
//! whitespace or control characters): an invalid one raises `ValueError` with the Rust
//! error's message.

use protocol::StationRole;
use protocol::keys::{self, Rig, Topic};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::fields::parse_name;

/// The validated rig.
fn valid_rig(name: &str) -> PyResult<Rig> {
    Rig::new(name).map_err(|e| PyValueError::new_err(format!("invalid rig name {name:?}: {e}")))
}

fn valid_role(ob: &Bound<'_, PyAny>) -> PyResult<StationRole> {
    parse_name(ob, "role")
}

/// Returns `name` if it is a valid rig name; raises ValueError (the Rust reason) otherwise.
#[pyfunction]
fn validate_rig(name: &str) -> PyResult<String> {
    Ok(valid_rig(name)?.as_str().to_owned())
}

macro_rules! rig_keys {
    ($($(#[$doc:meta])* $f:ident),+ $(,)?) => {$(
        $(#[$doc])*
        #[pyfunction]
        fn $f(rig: &str) -> PyResult<String> {
            Ok(keys::$f(&valid_rig(rig)?))
        }
    )+};
}

rig_keys!(
    /// `teleop/<rig>/master/setpoint`: Setpoint, master -> slave.
    setpoint,
    /// `teleop/<rig>/slave/state`: SlaveState, slave -> master.
    slave_state,
    /// `teleop/<rig>/master/heartbeat`: the master's Heartbeat.
    master_heartbeat,
    /// `teleop/<rig>/slave/heartbeat`: the slave's Heartbeat.
    slave_heartbeat,
    /// `teleop/<rig>/operator/command`: Command (kind operator_command).
    operator_command,
    /// `teleop/<rig>/master/device/joint_state`: DeviceJointState, device driver -> master.
    device_joint_state,
    /// `teleop/<rig>/master/device/torque`: DeviceTorque, master -> device driver.
    device_torque,
    /// `teleop/<rig>/slave/robot/joint_state`: DeviceJointState, robot driver -> slave.
    robot_joint_state,
    /// `teleop/<rig>/slave/robot/command`: JointCommand, slave -> robot driver.
    robot_command,
    /// `teleop/<rig>/alive/master`: the master station's liveliness token.
    alive_master,
    /// `teleop/<rig>/alive/slave`: the slave station's liveliness token.
    alive_slave,
    /// `teleop/<rig>/alive/*`: both stations' liveliness tokens.
    alive_any,
    /// `teleop/<rig>/health/*`: both stations' LinkHealth.
    link_health_any,
    /// `teleop/<rig>/traffic/*`: both stations' LinkTraffic.
    link_traffic_any,
);

macro_rules! role_keys {
    ($($(#[$doc:meta])* $f:ident),+ $(,)?) => {$(
        $(#[$doc])*
        #[pyfunction]
        fn $f(rig: &str, role: &Bound<'_, PyAny>) -> PyResult<String> {
            Ok(keys::$f(&valid_rig(rig)?, valid_role(role)?))
        }
    )+};
}

role_keys!(
    /// The heartbeat key of the station with `role` ("master" or "slave").
    heartbeat,
    /// The liveliness token key of the station with `role` ("master" or "slave").
    alive,
    /// `teleop/<rig>/health/<role>`: the LinkHealth of the station with `role`.
    link_health,
    /// `teleop/<rig>/traffic/<role>`: the LinkTraffic of the station with `role`.
    link_traffic,
);

/// The key expression a subscriber declares to receive `key`: its first chunk replaced by
/// `*` (why: `protocol::keys::subscription`). Keep only samples whose key is `key`.
#[pyfunction]
fn subscription(key: &str) -> String {
    keys::subscription(key)
}

/// Whether a sample on `sample_key`, received by a `subscription(key)`, is on `key`.
#[pyfunction]
fn is_subscribed_key(key: &str, sample_key: &str) -> bool {
    keys::is_subscribed_key(key, sample_key)
}

/// Every topic of `rig`, in the layout table's order: a list of `(key, kind)` with
/// `kind` the message kind carried (`MESSAGE_KINDS`), None for a liveliness token.
#[pyfunction]
fn topics(rig: &str) -> PyResult<Vec<(String, Option<&'static str>)>> {
    let rig = valid_rig(rig)?;
    Ok(Topic::ALL
        .iter()
        .map(|t| (t.key(&rig), t.message_kind().map(|k| k.as_str())))
        .collect())
}

/// Builds the `keys` submodule.
pub fn module(py: Python<'_>) -> PyResult<Bound<'_, PyModule>> {
    let m = PyModule::new(py, "keys")?;
    m.add(
        "__doc__",
        "Zenoh key expressions of the protocol (protocol::keys).",
    )?;
    m.add("ROOT", keys::ROOT)?;
    m.add("DEFAULT_RIG", keys::DEFAULT_RIG)?;
    m.add("MAX_RIG_LEN", keys::MAX_RIG_LEN)?;
    m.add("ALIVE_ALL_RIGS", keys::ALIVE_ALL_RIGS)?;
    m.add_function(wrap_pyfunction!(validate_rig, &m)?)?;
    m.add_function(wrap_pyfunction!(setpoint, &m)?)?;
    m.add_function(wrap_pyfunction!(slave_state, &m)?)?;
    m.add_function(wrap_pyfunction!(master_heartbeat, &m)?)?;
    m.add_function(wrap_pyfunction!(slave_heartbeat, &m)?)?;
    m.add_function(wrap_pyfunction!(heartbeat, &m)?)?;
    m.add_function(wrap_pyfunction!(operator_command, &m)?)?;
    m.add_function(wrap_pyfunction!(device_joint_state, &m)?)?;
    m.add_function(wrap_pyfunction!(device_torque, &m)?)?;
    m.add_function(wrap_pyfunction!(robot_joint_state, &m)?)?;
    m.add_function(wrap_pyfunction!(robot_command, &m)?)?;
    m.add_function(wrap_pyfunction!(alive_master, &m)?)?;
    m.add_function(wrap_pyfunction!(alive_slave, &m)?)?;
    m.add_function(wrap_pyfunction!(alive, &m)?)?;
    m.add_function(wrap_pyfunction!(alive_any, &m)?)?;
    m.add_function(wrap_pyfunction!(link_health, &m)?)?;
    m.add_function(wrap_pyfunction!(link_health_any, &m)?)?;
    m.add_function(wrap_pyfunction!(link_traffic, &m)?)?;
    m.add_function(wrap_pyfunction!(link_traffic_any, &m)?)?;
    m.add_function(wrap_pyfunction!(subscription, &m)?)?;
    m.add_function(wrap_pyfunction!(is_subscribed_key, &m)?)?;
    m.add_function(wrap_pyfunction!(topics, &m)?)?;
    Ok(m)
}
