//! Golden wire-format vectors for protocol version 2 (and version 1's, which it refuses).
//!
//! The vectors are data, in `golden_v2.json` next to this file (shared with the Python
//! bindings' tests, `bindings/python/tests`): each one the hex of a payload and the message
//! it decodes to, in the protocol types' serde form, which must be the sample of the same
//! name in `common::samples()`.
//!
//! These bytes are what a peer built from another commit puts on the wire.
//! If one of these tests fails, a protocol migration is genuinely required
//! (bump `PROTOCOL_VERSION` and follow the versioning policy in the crate
//! docs), not that the vector needs updating. Only *add* vectors here, for
//! new variants or new message kinds.
//!
//! Layout reminder: `[version][kind]` then the fields in order; u64 and u32
//! as LEB128 varints, f64 as 8 bytes little endian, joint vectors as a varint
//! length then the values, enums as a varint variant index, `Option` as a
//! `0`/`1` byte.

mod common;

use protocol::{
    Command, DecodeError, DeviceJointState, DeviceTorque, Heartbeat, JointCommand, LinkHealth,
    LinkTraffic, Message, PROTOCOL_VERSION, Setpoint, SlaveState, decode, encode_to_vec,
};
use serde::Deserialize;

/// The golden vectors file: version 2's vectors, and version 1's (which version 2 refuses).
const GOLDEN: &str = include_str!("golden_v2.json");

#[derive(Deserialize)]
struct Golden {
    version: u8,
    vectors: Vec<Vector>,
    version_1: Version1,
}

/// One version-2 vector: the sample's name in `common::samples()`, its kind
/// (`MessageKind::as_str`), the pinned hex encoding, and the message in serde form.
#[derive(Deserialize)]
struct Vector {
    name: String,
    kind: String,
    hex: String,
    message: serde_json::Value,
}

#[derive(Deserialize)]
struct Version1 {
    vectors: Vec<Version1Vector>,
}

/// Version 1's vectors, as it put them on the wire (version 2 appended the session fields
/// and numbered the operator commands). Kept to check that version 2 refuses them whole.
#[derive(Deserialize)]
struct Version1Vector {
    name: String,
    hex: String,
}

fn golden() -> Golden {
    serde_json::from_str(GOLDEN).expect("golden_v2.json is valid")
}

/// The message a vector's `message` describes, as a value of its kind's type.
fn described(v: &Vector) -> Message {
    fn body<T: serde::de::DeserializeOwned>(v: &Vector) -> T {
        serde_json::from_value(v.message.clone())
            .unwrap_or_else(|e| panic!("vector `{}`: message is not a {}: {e}", v.name, v.kind))
    }
    match v.kind.as_str() {
        "setpoint" => body::<Setpoint>(v).into(),
        "slave_state" => body::<SlaveState>(v).into(),
        "heartbeat" => body::<Heartbeat>(v).into(),
        "operator_command" => body::<Command>(v).into(),
        "device_joint_state" => body::<DeviceJointState>(v).into(),
        "device_torque" => body::<DeviceTorque>(v).into(),
        "link_health" => body::<LinkHealth>(v).into(),
        "joint_command" => body::<JointCommand>(v).into(),
        "link_traffic" => body::<LinkTraffic>(v).into(),
        other => panic!("vector `{}`: unknown kind {other:?}", v.name),
    }
}

#[test]
fn protocol_version_is_pinned() {
    assert_eq!(
        PROTOCOL_VERSION, 2,
        "a version bump needs a new set of golden vectors next to these"
    );
    assert_eq!(golden().version, PROTOCOL_VERSION);
}

#[test]
fn every_sample_has_a_vector() {
    let samples = common::samples();
    let golden = golden();
    assert_eq!(samples.len(), golden.vectors.len());
    for ((name, message), v) in samples.iter().zip(&golden.vectors) {
        assert_eq!(*name, v.name);
        assert_eq!(message.kind().as_str(), v.kind, "{name}");
    }
    assert_eq!(golden.version_1.vectors.len(), samples.len());
}

#[test]
fn every_vector_describes_its_sample() {
    for ((name, message), v) in common::samples().iter().zip(&golden().vectors) {
        assert_eq!(
            &described(v),
            message,
            "the message of vector `{name}` in golden_v2.json is not the sample's"
        );
    }
}

#[test]
fn encoding_matches_golden_vectors() {
    for ((name, message), v) in common::samples().iter().zip(&golden().vectors) {
        let bytes = encode_to_vec(message).expect("sample encodes");
        assert_eq!(
            hex::encode(&bytes),
            v.hex,
            "wire format of `{name}` changed: a protocol migration is required, \
             do not update the vector"
        );
    }
}

#[test]
fn golden_vectors_decode_to_samples() {
    for ((name, message), v) in common::samples().iter().zip(&golden().vectors) {
        let bytes = hex::decode(&v.hex).expect("valid hex");
        assert_eq!(
            decode(&bytes).as_ref(),
            Ok(message),
            "golden vector `{name}` no longer decodes to its message: a protocol migration is \
             required, do not update the vector"
        );
    }
}

#[test]
fn version_1_messages_are_refused_whole() {
    for v in golden().version_1.vectors {
        let bytes = hex::decode(&v.hex).expect("valid hex");
        assert_eq!(bytes.first(), Some(&1), "{}", v.name);
        assert_eq!(
            decode(&bytes),
            Err(DecodeError::UnsupportedVersion {
                found: 1,
                supported: PROTOCOL_VERSION
            }),
            "{}",
            v.name
        );
    }
}
