//! Enum variants are encoded by index: these tests pin the order and the
//! text names, so a reordered or renamed variant fails here. Append new
//! variants at the end (and here), never reorder.

use protocol::{
    Command, FaultReason, Heartbeat, Message, MessageKind, NullSpaceLaw, OperatorCommand,
    StationRole, TeleopState, encode_to_vec,
};

#[test]
fn teleop_state_order_and_names_are_pinned() {
    let names: Vec<&str> = TeleopState::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(names, ["disabled", "aligning", "enabled", "hold", "fault"]);
}

#[test]
fn fault_reason_order_and_names_are_pinned() {
    let names: Vec<&str> = FaultReason::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(
        names,
        [
            "tracking_error",
            "joint_limit",
            "velocity_limit",
            "non_finite",
            "stale_setpoint",
            "stale_slave_state",
            "link_lost",
            "peer_fault",
            "device_lost",
            "alignment_timeout",
            "session_refused",
        ]
    );
}

#[test]
fn small_enums_are_pinned() {
    let roles: Vec<&str> = StationRole::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(roles, ["master", "slave"]);
    // Wire value 2 was called "rehab" before it was named for what it does (its bytes are
    // pinned in wire_format.rs).
    let laws: Vec<&str> = NullSpaceLaw::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(laws, ["tmi", "yoshikawa", "none"]);
    let kinds: Vec<(u8, &str)> = MessageKind::ALL
        .iter()
        .map(|k| (k.tag(), k.as_str()))
        .collect();
    assert_eq!(
        kinds,
        [
            (1, "setpoint"),
            (2, "slave_state"),
            (3, "heartbeat"),
            (4, "operator_command"),
            (5, "device_joint_state"),
            (6, "device_torque"),
            (7, "link_health"),
            (8, "joint_command"),
            (9, "link_traffic"),
        ]
    );
}

#[test]
fn wire_index_is_declaration_order() {
    for (i, &state) in TeleopState::ALL.iter().enumerate() {
        for (j, &reason) in FaultReason::ALL.iter().enumerate() {
            let hb = Heartbeat {
                role: StationRole::Slave,
                seq: 0,
                sent_ns: 0,
                state,
                fault: Some(reason),
            };
            let bytes = encode_to_vec(&Message::from(hb)).expect("valid");
            // [ver][kind][role][seq][sent_ns][state][some][reason]
            assert_eq!(
                bytes[2..],
                [
                    1,
                    0,
                    0,
                    u8::try_from(i).expect("small"),
                    1,
                    u8::try_from(j).expect("small")
                ]
            );
        }
    }
    for (i, &mode) in NullSpaceLaw::ALL.iter().enumerate() {
        let c = Command::new(1, 1, 0, OperatorCommand::SetNullSpaceLaw(mode));
        let bytes = encode_to_vec(&c.into()).expect("valid");
        // After the session, seq and send time (one varint byte each).
        assert_eq!(bytes[5..], [5, u8::try_from(i).expect("small")]);
    }
}

#[test]
fn names_parse_back() {
    for s in TeleopState::ALL {
        assert_eq!(s.as_str().parse::<TeleopState>(), Ok(*s));
        assert_eq!(s.to_string(), s.as_str());
    }
    for r in FaultReason::ALL {
        assert_eq!(r.as_str().parse::<FaultReason>(), Ok(*r));
    }
    for r in StationRole::ALL {
        assert_eq!(r.as_str().parse::<StationRole>(), Ok(*r));
    }
    for m in NullSpaceLaw::ALL {
        assert_eq!(m.as_str().parse::<NullSpaceLaw>(), Ok(*m));
    }
    assert!("Enabled".parse::<TeleopState>().is_err());
    assert!("".parse::<NullSpaceLaw>().is_err());
}
