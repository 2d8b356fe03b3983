//! Golden vectors for an independent decoder (`tests/python/test_golden.py`, with rosbags and
//! xxhash): fixed rig messages, put through the [`Bridge`] as real payloads, and the CDR it
//! makes; the key expressions, tokens, GIDs and an attachment for a fixed node. `--dump-golden
//! DIR` writes them as `DIR/golden.json`.
//!
//! The `expect` values in the file are taken from the *input* messages, never from the CDR, so
//! a decoder that reads other values from the bytes fails.

use std::path::Path;

use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, FaultReason, Heartbeat, JointVec, Message, Setpoint, SlaveState, Spd2,
    StationRole, TeleopState,
};
use serde_json::{Value, json};

use crate::bridge::{Bridge, DEFAULT_FRAME_ID, MASTER_JOINTS, RosTopic, SLAVE_JOINTS, Topics};
use crate::rmw::{self, Attachment, NodeInfo, Qos};

/// Why the golden vectors could not be made or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GoldenError {
    /// A fixed input did not encode (a bug in the fixed values).
    #[error("a golden input did not encode: {0}")]
    Input(String),
    /// The bridge refused a fixed input (a bug in the bridge).
    #[error("the bridge made {got} messages from the golden {what}, expected {want}")]
    Bridge {
        /// Which input.
        what: &'static str,
        /// Messages made.
        got: usize,
        /// Messages expected.
        want: usize,
    },
    /// Writing the file failed.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// The rig of the golden vectors.
pub const RIG: &str = "golden";
/// The fixed node of the golden tokens.
#[must_use]
pub fn node() -> NodeInfo {
    NodeInfo {
        domain_id: 0,
        zid: "4f3a2b1c0d9e8f7a6b5c4d3e2f1a0b9c".into(),
        node_id: 0,
        enclave: "/".into(),
        namespace: "/".into(),
        name: "teleop_ros_bridge".into(),
    }
}

fn jv(values: &[f64]) -> Result<JointVec, GoldenError> {
    JointVec::from_slice(values).map_err(|e| GoldenError::Input(e.to_string()))
}

fn encode(m: &Message) -> Result<Vec<u8>, GoldenError> {
    protocol::encode_to_vec(m).map_err(|e| GoldenError::Input(e.to_string()))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nanosec": ns % 1_000_000_000})
}

/// The golden document: `messages` (one entry per ROS message, with its `cdr_hex` and the
/// values a decoder must find), `entities` (key expressions and tokens of the fixed node),
/// `attachment` and `type_hashes`.
pub fn document() -> Result<Value, GoldenError> {
    let rig = Rig::new(RIG).map_err(|e| GoldenError::Input(e.to_string()))?;
    let mut bridge = Bridge::new(&rig, DEFAULT_FRAME_ID);
    let topics = Topics::new(crate::bridge::DEFAULT_TOPIC_PREFIX)
        .map_err(|e| GoldenError::Input(e.to_string()))?;

    let slave = SlaveState {
        seq: 41,
        sent_ns: 1_767_225_600_123_456_789,
        q_rad: jv(&[-0.006_283, 0.382_227])?,
        qd_radps: jv(&[0.125, -2.5e-3])?,
        ee_position_m: [0.48, -0.35],
        manipulability: Spd2::IDENTITY,
        state: TeleopState::Fault,
        last_applied_setpoint_seq: 40,
        fault: Some(FaultReason::TrackingError),
        session: 7,
        master_session: 9,
    };
    let setpoint = Setpoint {
        seq: 12,
        sent_ns: 1_767_225_601_000_000_001,
        position_m: [0.301, 0.0999],
        velocity_mps: [0.0, 0.05],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        session: 9,
    };
    let heartbeat = Heartbeat {
        role: StationRole::Master,
        seq: 3,
        sent_ns: 1_767_225_602_000_000_000,
        state: TeleopState::Hold,
        fault: None,
    };
    let device = DeviceJointState {
        seq: 5,
        sent_ns: 1_767_225_603_999_999_999,
        q_rad: jv(&[0.1, -0.2, 0.3, -0.4])?,
        qd_radps: jv(&[])?,
    };

    let frame = DEFAULT_FRAME_ID;
    let inputs: Vec<(&'static str, String, Vec<u8>, Vec<Value>)> = vec![
        (
            "slave_state",
            keys::slave_state(&rig),
            encode(&Message::SlaveState(slave))?,
            vec![
                json!({"header": {"stamp": stamp(slave.sent_ns), "frame_id": frame},
                       "name": SLAVE_JOINTS, "position": slave.q_rad.as_slice(),
                       "velocity": slave.qd_radps.as_slice(), "effort": []}),
                json!({"header": {"stamp": stamp(slave.sent_ns), "frame_id": frame},
                       "pose": {"position": {"x": slave.ee_position_m[0], "y": slave.ee_position_m[1], "z": 0.0},
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}),
                json!({"data": "fault: tracking_error"}),
            ],
        ),
        (
            "setpoint",
            keys::setpoint(&rig),
            encode(&Message::Setpoint(setpoint))?,
            vec![
                json!({"header": {"stamp": stamp(setpoint.sent_ns), "frame_id": frame},
                       "pose": {"position": {"x": setpoint.position_m[0], "y": setpoint.position_m[1], "z": 0.0},
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}),
            ],
        ),
        (
            "master_heartbeat",
            keys::master_heartbeat(&rig),
            encode(&Message::Heartbeat(heartbeat))?,
            vec![json!({"data": heartbeat.state.as_str()})],
        ),
        (
            "device_joint_state",
            keys::device_joint_state(&rig),
            encode(&Message::DeviceJointState(device))?,
            vec![
                json!({"header": {"stamp": stamp(device.sent_ns), "frame_id": frame},
                       "name": MASTER_JOINTS, "position": device.q_rad.as_slice(),
                       "velocity": [], "effort": []}),
            ],
        ),
    ];

    let mut messages = Vec::new();
    for (what, key, payload, expects) in inputs {
        let out = bridge.ingest(&key, &payload);
        if out.len() != expects.len() {
            return Err(GoldenError::Bridge {
                what,
                got: out.len(),
                want: expects.len(),
            });
        }
        for (o, expect) in out.iter().zip(expects) {
            messages.push(json!({
                "source": what,
                "topic": topics.name(o.topic),
                "type": o.topic.ros_type().ros_name,
                "cdr_hex": hex(&o.cdr),
                "expect": expect,
            }));
        }
    }

    let node = node();
    let qos = Qos::default();
    let node_token = rmw::node_token(&node);
    let mut entities =
        vec![json!({"kind": "node", "token": node_token, "gid_hex": hex(&rmw::gid(&node_token))})];
    for (i, t) in RosTopic::ALL.iter().enumerate() {
        let name = topics.name(*t);
        let ty = t.ros_type();
        let token = rmw::publisher_token(&node, i as u64 + 1, &name, &ty, &qos);
        entities.push(json!({
            "kind": "publisher",
            "topic": name,
            "type": ty.ros_name,
            "type_hash": ty.type_hash,
            "keyexpr": rmw::topic_keyexpr(node.domain_id, &name, &ty),
            "token": token,
            "gid_hex": hex(&rmw::gid(&token)),
        }));
    }
    let attachment = Attachment {
        sequence_number: 3,
        source_timestamp_ns: 1_767_225_604_000_000_007,
        source_gid: rmw::gid(&node_token),
    };
    Ok(json!({
        "messages": messages,
        "entities": entities,
        "attachment": {
            "sequence_number": attachment.sequence_number,
            "source_timestamp_ns": attachment.source_timestamp_ns,
            "gid_hex": hex(&attachment.source_gid),
            "bytes_hex": hex(&attachment.to_bytes()),
        },
        "type_hashes": rmw::TYPES.iter().map(|t| json!({"type": t.ros_name, "dds": t.dds_name, "hash": t.type_hash})).collect::<Vec<_>>(),
    }))
}

/// Writes [`document`] to `dir/golden.json` (creating `dir`).
pub fn write(dir: &Path) -> Result<std::path::PathBuf, GoldenError> {
    let doc = document()?;
    let path = dir.join("golden.json");
    let err = |source| GoldenError::Write {
        path: path.display().to_string(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(err)?;
    let text = serde_json::to_string_pretty(&doc).map_err(|e| err(std::io::Error::other(e)))?;
    std::fs::write(&path, text).map_err(err)?;
    Ok(path)
}
