//! Golden wire-format vectors for protocol version 2 (and version 1's, which it refuses).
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

use protocol::{DecodeError, PROTOCOL_VERSION, decode, encode_to_vec};

/// Version 1's vectors, as it put them on the wire (version 2 appended the session fields
/// and numbered the operator commands). Kept to check that version 2 refuses them whole.
const V1_VECTORS: &[(&str, &str)] = &[
    (
        "setpoint",
        // 01 01 | seq=1 | sent_ns varint (9 bytes) | x=0.3 | y=-0.125 | vx=0 | vy=0.05
        // | engaged=1 | clutch=0 | master_state=enabled(2)
        "0101018080a8b1e39fe7cb17333333333333d33f000000000000c0bf00000000000000009a9999999999a93f010002",
    ),
    (
        "slave_state",
        "01022aa0c2c6b1e39fe7cb1702000000000000e03f000000000000d0bf020000000000000000000000000000f03f333333333333d33f9a9999999999b93f7b14ae47e17aa43f7b14ae47e17a843f0ad7a3703d0ab73f022900",
    ),
    (
        "slave_state_hold",
        // ... | state=hold(3) | last_applied=0 | fault=Some(stale_setpoint(4))
        "0102ac02050000000000000000f8bf0000000000000040000000000000f03f0000000000000000000000000000f03f03000104",
    ),
    ("heartbeat_master", "010300078080a8b1e39fe7cb170100"),
    (
        "heartbeat_slave_fault",
        // 01 03 | role=slave(1) | seq=128 (80 01) | sent_ns=0 | fault state(4) | Some(tracking_error(0))
        "010301800100040100",
    ),
    ("cmd_engage", "010400"),
    ("cmd_disengage", "010401"),
    ("cmd_clutch_press", "010402"),
    ("cmd_clutch_release", "010403"),
    ("cmd_reset_fault", "010404"),
    ("cmd_mode_tmi", "01040500"),
    ("cmd_mode_yoshikawa", "01040501"),
    ("cmd_law_none", "01040502"),
    (
        "device_joint_state",
        "0105e807959a97ece39fe7cb1704000000000000d03f000000000000e03f000000000000e8bf000000000000f03f0400000000000000000000000000000000000000000000c03f000000000000c0bf",
    ),
    (
        "device_torque",
        "0106e907d59ed4ece39fe7cb1704000000000000e03f000000000000e0bf0000000000000000000000000000004000",
    ),
    (
        "link_health_noisy",
        // 01 07 | role=slave(1) | seq=12 (0c) | sent_ns varint (9 bytes, as in `setpoint`)
        // | budget_configured_us=20000 (a0 9c 01) | budget_effective_us=49000 (e8 fe 02)
        // | budget_max_us=100000 (a0 8d 06) | own_stall_max_us=31200 (e0 f3 01)
        // | peer_stall_max_us=27000 (f8 d2 01) | too_noisy=1 | hold_entries=3
        // | hold_entries_without_link_fault=2 | gaps_coasted=41 (29)
        "0107010c8080a8b1e39fe7cb17a09c01e8fe02a08d06e0f301f8d20101030229",
    ),
    (
        "joint_command",
        // 01 08 | seq=2002 (d2 0f) | sent_ns varint (9 bytes)
        // | q_rad: len 3, 0.5, -0.25, 1.5 | qd_radps: len 3, 0, 0.125, -2 | enabled=1
        "0108d20f95a391ede39fe7cb1703000000000000e03f000000000000d0bf000000000000f83f030000000000000000000000000000c03f00000000000000c001",
    ),
    (
        "joint_command_hold",
        // 01 08 | seq=1 | sent_ns=5 | q_rad: len 0 | qd_radps: len 0 | enabled=0
        "01080105000000",
    ),
    (
        "link_traffic_master",
        // 01 09 | role=master(0) | seq=12 (0c) | sent_ns varint (9 bytes, as in `setpoint`)
        // | rx=120000 (c0 a9 07) | seq_gaps=12 (0c) | rtt_samples=100 (64)
        // | rtt_p50_us=850 (d2 06) | rtt_max_us=2400 (e0 12)
        // | delivery_excess_max_us=1300 (94 0a) | playout_us=0 (00)
        "0109000c8080a8b1e39fe7cb17c0a9070c64d206e012940a00",
    ),
];

/// (sample name in `common::samples()`, pinned hex encoding), version 2.
const VECTORS: &[(&str, &str)] = &[
    (
        "setpoint",
        // 02 01 | the v1 body | session=0x5eed0001 (81 80 b4 f7 05), appended in v2
        "0201018080a8b1e39fe7cb17333333333333d33f000000000000c0bf00000000000000009a9999999999a93f0100028180b4f705",
    ),
    (
        "slave_state",
        // 02 02 | the v1 body | session=0x51a7e | master_session=0x5eed0001, appended in v2
        "02022aa0c2c6b1e39fe7cb1702000000000000e03f000000000000d0bf020000000000000000000000000000f03f333333333333d33f9a9999999999b93f7b14ae47e17aa43f7b14ae47e17a843f0ad7a3703d0ab73f022900feb4148180b4f705",
    ),
    (
        "slave_state_hold",
        // 02 02 | the v1 body | session=u64::MAX (10-byte varint) | master_session=0
        "0202ac02050000000000000000f8bf0000000000000040000000000000f03f0000000000000000000000000000f03f03000104ffffffffffffffffff0100",
    ),
    ("heartbeat_master", "020300078080a8b1e39fe7cb170100"),
    ("heartbeat_slave_fault", "020301800100040100"),
    (
        "cmd_engage",
        // 02 04 | session=0xc0de (de 81 03) | seq=3 | sent_ns varint (9 bytes) | Engage(0)
        "0204de8103038080a8b1e39fe7cb1700",
    ),
    ("cmd_disengage", "0204de8103038080a8b1e39fe7cb1701"),
    ("cmd_clutch_press", "0204de8103038080a8b1e39fe7cb1702"),
    ("cmd_clutch_release", "0204de8103038080a8b1e39fe7cb1703"),
    ("cmd_reset_fault", "0204de8103038080a8b1e39fe7cb1704"),
    ("cmd_mode_tmi", "0204de8103038080a8b1e39fe7cb170500"),
    ("cmd_mode_yoshikawa", "0204de8103038080a8b1e39fe7cb170501"),
    ("cmd_law_none", "0204de8103038080a8b1e39fe7cb170502"),
    (
        "device_joint_state",
        "0205e807959a97ece39fe7cb1704000000000000d03f000000000000e03f000000000000e8bf000000000000f03f0400000000000000000000000000000000000000000000c03f000000000000c0bf",
    ),
    (
        "device_torque",
        "0206e907d59ed4ece39fe7cb1704000000000000e03f000000000000e0bf0000000000000000000000000000004000",
    ),
    (
        "link_health_noisy",
        "0207010c8080a8b1e39fe7cb17a09c01e8fe02a08d06e0f301f8d20101030229",
    ),
    (
        "joint_command",
        "0208d20f95a391ede39fe7cb1703000000000000e03f000000000000d0bf000000000000f83f030000000000000000000000000000c03f00000000000000c001",
    ),
    ("joint_command_hold", "02080105000000"),
    (
        "link_traffic_master",
        "0209000c8080a8b1e39fe7cb17c0a9070c64d206e012940a00",
    ),
];

#[test]
fn protocol_version_is_pinned() {
    assert_eq!(
        PROTOCOL_VERSION, 2,
        "a version bump needs a new set of golden vectors next to these"
    );
}

#[test]
fn every_sample_has_a_vector() {
    let samples = common::samples();
    assert_eq!(samples.len(), VECTORS.len());
    for ((name, _), (vname, _)) in samples.iter().zip(VECTORS) {
        assert_eq!(name, vname);
    }
}

#[test]
fn encoding_matches_golden_vectors() {
    for ((name, message), (_, hex)) in common::samples().iter().zip(VECTORS) {
        let bytes = encode_to_vec(message).expect("sample encodes");
        assert_eq!(
            hex::encode(&bytes),
            *hex,
            "wire format of `{name}` changed: a protocol migration is required, \
             do not update the vector"
        );
    }
}

#[test]
fn golden_vectors_decode_to_samples() {
    for ((name, message), (_, hex)) in common::samples().iter().zip(VECTORS) {
        let bytes = hex::decode(hex).expect("valid hex");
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
    for (name, hex) in V1_VECTORS {
        let bytes = hex::decode(hex).expect("valid hex");
        assert_eq!(
            decode(&bytes),
            Err(DecodeError::UnsupportedVersion {
                found: 1,
                supported: PROTOCOL_VERSION
            }),
            "{name}"
        );
    }
}
