//! Each way `decode` must reject bytes, and `encode` must refuse to send.

mod common;

use common::jv;
use protocol::{
    Command, DecodeError, DeviceTorque, EncodeError, HEADER_LEN, JointCommand, JointVec,
    LinkHealth, LinkTraffic, MAX_MESSAGE_LEN, Message, MessageKind, PROTOCOL_VERSION, Setpoint,
    SlaveState, Spd2, StationRole, decode, decode_as, encode, encode_to_vec,
};

/// A float with a distinctive bit pattern, to find a field in the encoding.
const SENTINEL: f64 = 1_234.567_890_123;

fn bytes_of(message: &Message) -> Vec<u8> {
    encode_to_vec(message).expect("sample encodes")
}

/// Offset of the only occurrence of `SENTINEL` in `bytes`.
fn sentinel_offset(bytes: &[u8]) -> usize {
    let pat = SENTINEL.to_le_bytes();
    let hits: Vec<usize> = (0..bytes.len().saturating_sub(7))
        .filter(|&i| bytes[i..i + 8] == pat)
        .collect();
    assert_eq!(hits.len(), 1, "sentinel must occur exactly once");
    hits[0]
}

/// `bytes` with the sentinel float replaced by `value`.
fn patch(bytes: &[u8], value: f64) -> Vec<u8> {
    let at = sentinel_offset(bytes);
    let mut out = bytes.to_vec();
    out[at..at + 8].copy_from_slice(&value.to_le_bytes());
    out
}

/// Every float field of every message kind, each as a message whose only
/// occurrence of `SENTINEL` is in that field, with the field's name.
fn sentinel_messages() -> Vec<(&'static str, Message)> {
    let mut out: Vec<(&'static str, Message)> = Vec::new();
    for i in 0..2 {
        let mut m = common::setpoint();
        m.position_m[i] = SENTINEL;
        out.push(("position_m", m.into()));
        let mut m = common::setpoint();
        m.velocity_mps[i] = SENTINEL;
        out.push(("velocity_mps", m.into()));
        let mut m = common::slave_state();
        m.ee_position_m[i] = SENTINEL;
        out.push(("ee_position_m", m.into()));
    }
    for i in 0..JointVec::CAPACITY {
        let mut full = jv(&[0.0; JointVec::CAPACITY]);
        full.as_mut_slice()[i] = SENTINEL;
        let mut m = common::slave_state();
        m.q_rad = full;
        out.push(("q_rad", m.into()));
        let mut m = common::slave_state();
        m.qd_radps = full;
        out.push(("qd_radps", m.into()));
        let mut m = common::device_joint_state();
        m.q_rad = full;
        out.push(("q_rad", m.into()));
        let mut m = common::device_joint_state();
        m.qd_radps = full;
        out.push(("qd_radps", m.into()));
        let mut m = common::device_torque();
        m.tau_nm = full;
        out.push(("tau_nm", m.into()));
        // The other vector as long, so that the command is valid.
        let zeros = jv(&[0.0; JointVec::CAPACITY]);
        let mut m = common::joint_command();
        m.q_rad = full;
        m.qd_radps = zeros;
        out.push(("q_rad", m.into()));
        let mut m = common::joint_command();
        m.q_rad = zeros;
        m.qd_radps = full;
        out.push(("qd_radps", m.into()));
    }
    for spd in [
        Spd2::new(SENTINEL, 0.0, 1.0),
        Spd2::new(1.0e4, SENTINEL, 1.0e4),
        Spd2::new(1.0, 0.0, SENTINEL),
    ] {
        let mut m = common::slave_state();
        m.manipulability = spd.expect("SPD sentinel matrix");
        out.push(("manipulability", m.into()));
    }
    out
}

#[test]
fn sentinel_messages_are_valid() {
    for (field, m) in sentinel_messages() {
        let bytes = bytes_of(&m);
        sentinel_offset(&bytes);
        assert_eq!(decode(&bytes), Ok(m), "{field}");
    }
}

#[test]
fn non_finite_in_each_float_field_is_rejected() {
    for (field, m) in sentinel_messages() {
        let bytes = bytes_of(&m);
        for bad in [f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                decode(&patch(&bytes, bad)),
                Err(DecodeError::NonFinite {
                    kind: m.kind(),
                    field
                }),
                "{field} = {bad}"
            );
        }
        // A NaN with an unusual payload is still a NaN.
        let odd_nan = f64::from_bits(0x7ff0_0000_0000_0001);
        assert!(matches!(
            decode(&patch(&bytes, odd_nan)),
            Err(DecodeError::NonFinite { .. })
        ));
    }
}

#[test]
fn encode_refuses_non_finite_fields() {
    let mut sp = common::setpoint();
    sp.velocity_mps[1] = f64::NAN;
    assert_eq!(
        encode_to_vec(&sp.into()),
        Err(EncodeError::NonFinite {
            kind: MessageKind::Setpoint,
            field: "velocity_mps"
        })
    );
    let mut st = common::slave_state();
    st.qd_radps.as_mut_slice()[0] = f64::INFINITY;
    assert_eq!(
        encode_to_vec(&st.into()),
        Err(EncodeError::NonFinite {
            kind: MessageKind::SlaveState,
            field: "qd_radps"
        })
    );
    let mut t = common::device_torque();
    t.tau_nm.as_mut_slice()[3] = f64::NEG_INFINITY;
    assert!(matches!(
        encode_to_vec(&t.into()),
        Err(EncodeError::NonFinite {
            field: "tau_nm",
            ..
        })
    ));
    // Even a command the driver is told to ignore (`enabled = false`).
    let mut c = common::joint_command();
    c.enabled = false;
    c.q_rad.as_mut_slice()[2] = f64::NAN;
    assert_eq!(
        encode_to_vec(&c.into()),
        Err(EncodeError::NonFinite {
            kind: MessageKind::JointCommand,
            field: "q_rad"
        })
    );
}

#[test]
fn non_spd_matrix_is_rejected() {
    let not_spd = DecodeError::NotSpd {
        kind: MessageKind::SlaveState,
        field: "manipulability",
    };
    // Diagonal entries: zero or negative.
    let m00 = bytes_of(&sentinel_messages()[sentinel_messages().len() - 3].1);
    let m11 = bytes_of(&sentinel_messages()[sentinel_messages().len() - 1].1);
    for bad in [0.0, -0.0, -1.0, -1.0e300] {
        assert_eq!(decode(&patch(&m00, bad)), Err(not_spd), "m00 = {bad}");
        assert_eq!(decode(&patch(&m11, bad)), Err(not_spd), "m11 = {bad}");
    }
    // Off-diagonal large enough to make the determinant <= 0 (= 0 included).
    let m01 = bytes_of(&sentinel_messages()[sentinel_messages().len() - 2].1);
    for bad in [1.0e4, -1.0e4, 2.0e4, 1.0e300] {
        assert_eq!(decode(&patch(&m01, bad)), Err(not_spd), "m01 = {bad}");
    }
    // Entries so large that the determinant overflows to infinity.
    assert_eq!(
        Spd2::new(1.0e300, 0.0, 1.0e300),
        Err(protocol::SpdError::NotPositiveDefinite)
    );
}

#[test]
fn wrong_version_is_rejected_for_every_other_version_byte() {
    for (name, m) in common::samples() {
        let mut bytes = bytes_of(&m);
        for v in (0..=u8::MAX).filter(|&v| v != PROTOCOL_VERSION) {
            bytes[0] = v;
            assert_eq!(
                decode(&bytes),
                Err(DecodeError::UnsupportedVersion {
                    found: v,
                    supported: PROTOCOL_VERSION
                }),
                "{name}"
            );
        }
    }
    // Even a lone wrong version byte says "version", not "truncated".
    assert!(matches!(
        decode(&[1]),
        Err(DecodeError::UnsupportedVersion { found: 1, .. })
    ));
}

#[test]
fn unknown_kind_is_rejected() {
    let known: Vec<u8> = MessageKind::ALL.iter().map(|k| k.tag()).collect();
    for tag in (0..=u8::MAX).filter(|t| !known.contains(t)) {
        assert_eq!(
            decode(&[PROTOCOL_VERSION, tag, 0, 0, 0]),
            Err(DecodeError::UnknownKind { tag })
        );
    }
}

#[test]
fn trailing_bytes_are_rejected() {
    for (name, m) in common::samples() {
        for extra in [1usize, 2, 9, 64] {
            let mut bytes = bytes_of(&m);
            bytes.extend(std::iter::repeat_n(0u8, extra));
            assert_eq!(
                decode(&bytes),
                Err(DecodeError::TrailingBytes {
                    kind: m.kind(),
                    extra
                }),
                "{name} + {extra}"
            );
        }
    }
}

#[test]
fn truncation_at_every_length_is_rejected() {
    for (name, m) in common::samples().into_iter().chain(sentinel_messages()) {
        let bytes = bytes_of(&m);
        for len in 0..bytes.len() {
            assert_eq!(
                decode(&bytes[..len]),
                Err(DecodeError::Truncated { len }),
                "{name} cut at {len} of {}",
                bytes.len()
            );
        }
    }
}

/// Re-declares a joint vector of 8 sentinel-marked values as holding `n`,
/// appending the extra values.
fn over_capacity(bytes: &[u8], n: usize) -> Vec<u8> {
    let first = sentinel_offset(bytes);
    let len_at = first - 1;
    assert_eq!(bytes[len_at], 8, "length byte precedes the first value");
    let mut out = bytes[..len_at].to_vec();
    assert!(n < 128, "one-byte varint");
    out.push(u8::try_from(n).expect("small"));
    out.extend_from_slice(&bytes[first..first + 8 * 8]);
    for _ in 8..n {
        out.extend_from_slice(&0.5f64.to_le_bytes());
    }
    out.extend_from_slice(&bytes[first + 8 * 8..]);
    out
}

#[test]
fn over_capacity_joint_vectors_are_rejected() {
    let mut marked = jv(&[0.0; 8]);
    marked.as_mut_slice()[0] = SENTINEL;
    let mut cases: Vec<(&'static str, Message)> = Vec::new();
    let mut st = common::slave_state();
    st.q_rad = marked;
    cases.push(("q_rad", st.into()));
    let mut st = common::slave_state();
    st.qd_radps = marked;
    cases.push(("qd_radps", st.into()));
    let mut d = common::device_joint_state();
    d.q_rad = marked;
    cases.push(("q_rad", d.into()));
    let mut d = common::device_joint_state();
    d.qd_radps = marked;
    cases.push(("qd_radps", d.into()));
    let mut t = common::device_torque();
    t.tau_nm = marked;
    cases.push(("tau_nm", t.into()));
    let eight = jv(&[0.25; 8]);
    let mut c = common::joint_command();
    c.q_rad = marked;
    c.qd_radps = eight;
    cases.push(("q_rad", c.into()));
    let mut c = common::joint_command();
    c.q_rad = eight;
    c.qd_radps = marked;
    cases.push(("qd_radps", c.into()));

    for (field, m) in cases {
        let bytes = bytes_of(&m);
        // Sanity: 8 entries is fine.
        assert_eq!(decode(&bytes), Ok(m));
        for n in [9usize, 16, 100] {
            assert_eq!(
                decode(&over_capacity(&bytes, n)),
                Err(DecodeError::CapacityExceeded {
                    kind: m.kind(),
                    field,
                    len: n,
                    capacity: JointVec::CAPACITY
                }),
                "{field} with {n} entries"
            );
        }
    }
}

#[test]
fn huge_declared_joint_vector_length_is_truncation_not_a_hang() {
    // DeviceTorque: seq=1, sent_ns=1, tau length = u64::MAX as a varint.
    let mut bytes = vec![PROTOCOL_VERSION, MessageKind::DeviceTorque.tag(), 1, 1];
    bytes.extend_from_slice(&[0xff; 9]);
    bytes.push(0x01);
    bytes.extend_from_slice(&[0u8; 40]);
    assert!(matches!(
        decode(&bytes),
        Err(DecodeError::Truncated { .. } | DecodeError::Malformed { .. })
    ));
}

#[test]
fn malformed_bodies_are_rejected() {
    let cases: &[(&str, &[u8], MessageKind)] = &[
        // OperatorCommand variant 6 does not exist (after session=1, seq=1, sent_ns=0).
        (
            "command variant",
            &[2, 4, 1, 1, 0, 6],
            MessageKind::OperatorCommand,
        ),
        // NullSpaceLaw variant 3 does not exist.
        (
            "null-space mode",
            &[2, 4, 1, 1, 0, 5, 3],
            MessageKind::OperatorCommand,
        ),
        // Heartbeat with role 2.
        (
            "station role",
            &[2, 3, 2, 0, 0, 0, 0],
            MessageKind::Heartbeat,
        ),
        // Heartbeat with state 5.
        (
            "teleop state",
            &[2, 3, 0, 0, 0, 5, 0],
            MessageKind::Heartbeat,
        ),
        // Heartbeat with Option tag 2.
        ("option tag", &[2, 3, 0, 0, 0, 0, 2], MessageKind::Heartbeat),
        // Heartbeat with fault reason 200 (two-byte varint c8 01).
        (
            "fault reason",
            &[2, 3, 0, 0, 0, 4, 1, 0xc8, 0x01],
            MessageKind::Heartbeat,
        ),
        // Varint seq longer than 10 bytes.
        (
            "varint overflow",
            &[
                2, 3, 0, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01, 0, 0, 0,
            ],
            MessageKind::Heartbeat,
        ),
    ];
    for (what, bytes, kind) in cases {
        assert_eq!(
            decode(bytes),
            Err(DecodeError::Malformed { kind: *kind }),
            "{what}"
        );
    }
    // Setpoint with `engaged` = 2 (bools are 0 or 1).
    let mut bytes = bytes_of(&common::setpoint().into());
    // `engaged` comes before `clutch`, `master_state` and the 5-byte session varint.
    let n = bytes.len();
    bytes[n - 8] = 2;
    assert_eq!(
        decode(&bytes),
        Err(DecodeError::Malformed {
            kind: MessageKind::Setpoint
        })
    );
}

/// Unsigned LEB128, as the wire writes `u64` and `u32`.
fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(u8::try_from(v & 0x7f).expect("7 bits") | 0x80);
        v >>= 7;
    }
    out.push(u8::try_from(v).expect("7 bits"));
}

/// The bytes of `h` written by hand from the wire layout, whether or not its
/// values are in range (`encode` refuses those that are not).
fn link_health_by_hand(h: &LinkHealth) -> Vec<u8> {
    let mut out = vec![PROTOCOL_VERSION, MessageKind::LinkHealth.tag()];
    out.push(match h.role {
        StationRole::Master => 0,
        StationRole::Slave => 1,
    });
    varint(&mut out, h.seq);
    varint(&mut out, h.sent_ns);
    for v in [
        h.budget_configured_us,
        h.budget_effective_us,
        h.budget_max_us,
        h.own_stall_max_us,
        h.peer_stall_max_us,
    ] {
        varint(&mut out, v.into());
    }
    out.push(u8::from(h.too_noisy));
    varint(&mut out, h.hold_entries.into());
    varint(&mut out, h.hold_entries_without_link_fault.into());
    varint(&mut out, h.gaps_coasted);
    out
}

/// Link-health messages with one value out of range, with the field named
/// in the error.
fn invalid_link_healths() -> Vec<(&'static str, LinkHealth)> {
    let ok = common::link_health_noisy();
    vec![
        // The budget in force below the configured one.
        (
            "budget_effective_us",
            LinkHealth {
                budget_effective_us: ok.budget_configured_us - 1,
                ..ok
            },
        ),
        (
            "budget_effective_us",
            LinkHealth {
                budget_effective_us: 0,
                too_noisy: false,
                ..ok
            },
        ),
        // The most the budget may grow to below the configured one...
        (
            "budget_max_us",
            LinkHealth {
                budget_max_us: ok.budget_configured_us - 1,
                budget_effective_us: ok.budget_configured_us,
                ..ok
            },
        ),
        // ... or below the budget in force.
        (
            "budget_max_us",
            LinkHealth {
                budget_max_us: ok.budget_effective_us - 1,
                ..ok
            },
        ),
        // More HOLD entries the hosts explain than HOLD entries.
        (
            "hold_entries_without_link_fault",
            LinkHealth {
                hold_entries_without_link_fault: ok.hold_entries + 1,
                ..ok
            },
        ),
    ]
}

#[test]
fn link_health_by_hand_matches_the_encoder() {
    let ok = common::link_health_noisy();
    let edge = LinkHealth {
        role: StationRole::Master,
        seq: u64::MAX,
        sent_ns: 0,
        budget_configured_us: 0,
        budget_effective_us: u32::MAX,
        budget_max_us: u32::MAX,
        own_stall_max_us: u32::MAX,
        peer_stall_max_us: 127,
        too_noisy: false,
        hold_entries: u32::MAX,
        hold_entries_without_link_fault: u32::MAX,
        gaps_coasted: 128,
    };
    for h in [ok, edge] {
        assert_eq!(link_health_by_hand(&h), bytes_of(&h.into()), "{h:?}");
    }
}

#[test]
fn link_health_budgets_out_of_order_are_rejected() {
    for (field, h) in invalid_link_healths() {
        let kind = MessageKind::LinkHealth;
        assert_eq!(
            decode(&link_health_by_hand(&h)),
            Err(DecodeError::InvalidValue { kind, field }),
            "{h:?}"
        );
        assert_eq!(
            encode_to_vec(&h.into()),
            Err(EncodeError::InvalidValue { kind, field }),
            "{h:?}"
        );
        let mut buf = [0u8; MAX_MESSAGE_LEN];
        assert_eq!(
            encode(&h.into(), &mut buf),
            Err(EncodeError::InvalidValue { kind, field })
        );
    }
    // Equal budgets (a station whose budget is not adaptive) are valid.
    let flat = LinkHealth {
        budget_effective_us: 20_000,
        budget_max_us: 20_000,
        too_noisy: false,
        hold_entries_without_link_fault: 3,
        ..common::link_health_noisy()
    };
    assert_eq!(decode(&link_health_by_hand(&flat)), Ok(flat.into()));
}

#[test]
fn malformed_link_health_bodies_are_rejected() {
    let ok = link_health_by_hand(&common::link_health_noisy());
    let malformed = DecodeError::Malformed {
        kind: MessageKind::LinkHealth,
    };
    // Role 2 does not exist.
    let mut bytes = ok.clone();
    bytes[2] = 2;
    assert_eq!(decode(&bytes), Err(malformed), "role");
    // `too_noisy` = 2 (bools are 0 or 1); it is the fourth byte from the end.
    let mut bytes = ok.clone();
    let n = bytes.len();
    assert_eq!(bytes[n - 4], 1);
    bytes[n - 4] = 2;
    assert_eq!(decode(&bytes), Err(malformed), "too_noisy");
    // `budget_configured_us` holding 2^32 (a valid u64 varint, too large for
    // a u32) instead of 20000 (a0 9c 01), the rest unchanged.
    let h = common::link_health_noisy();
    let mut bytes = vec![PROTOCOL_VERSION, MessageKind::LinkHealth.tag(), 1];
    varint(&mut bytes, h.seq);
    varint(&mut bytes, h.sent_ns);
    let at = bytes.len();
    assert_eq!(ok[at..at + 3], [0xa0, 0x9c, 0x01]);
    varint(&mut bytes, 1u64 << 32);
    bytes.extend_from_slice(&ok[at + 3..]);
    assert_eq!(decode(&bytes), Err(malformed), "u32 overflow");
}

/// The bytes of `t` written by hand from the wire layout, whether or not its
/// values are in range (`encode` refuses those that are not).
fn link_traffic_by_hand(t: &LinkTraffic) -> Vec<u8> {
    let mut out = vec![PROTOCOL_VERSION, MessageKind::LinkTraffic.tag()];
    out.push(match t.role {
        StationRole::Master => 0,
        StationRole::Slave => 1,
    });
    for v in [t.seq, t.sent_ns, t.rx, t.seq_gaps] {
        varint(&mut out, v);
    }
    for v in [
        t.rtt_samples,
        t.rtt_p50_us,
        t.rtt_max_us,
        t.delivery_excess_max_us,
        t.playout_us,
    ] {
        varint(&mut out, v.into());
    }
    out
}

/// Link-traffic messages with one value out of range, with the field named
/// in the error.
fn invalid_link_traffics() -> Vec<(&'static str, LinkTraffic)> {
    let ok = common::link_traffic_master();
    vec![
        // The largest round trip below the median.
        (
            "rtt_max_us",
            LinkTraffic {
                rtt_max_us: ok.rtt_p50_us - 1,
                ..ok
            },
        ),
        (
            "rtt_max_us",
            LinkTraffic {
                rtt_max_us: 0,
                ..ok
            },
        ),
        // A median without a round trip measured...
        (
            "rtt_p50_us",
            LinkTraffic {
                rtt_samples: 0,
                ..ok
            },
        ),
        (
            "rtt_p50_us",
            LinkTraffic {
                role: StationRole::Slave,
                rtt_samples: 0,
                rtt_p50_us: 1,
                rtt_max_us: 1,
                ..ok
            },
        ),
        // ... or a largest round trip without one.
        (
            "rtt_max_us",
            LinkTraffic {
                rtt_samples: 0,
                rtt_p50_us: 0,
                ..ok
            },
        ),
    ]
}

#[test]
fn link_traffic_by_hand_matches_the_encoder() {
    let ok = common::link_traffic_master();
    let slave = LinkTraffic {
        role: StationRole::Slave,
        rtt_samples: 0,
        rtt_p50_us: 0,
        rtt_max_us: 0,
        playout_us: 20_000,
        ..ok
    };
    let edge = LinkTraffic {
        role: StationRole::Slave,
        seq: u64::MAX,
        sent_ns: 0,
        rx: 127,
        seq_gaps: 128,
        rtt_samples: u32::MAX,
        rtt_p50_us: 0,
        rtt_max_us: u32::MAX,
        delivery_excess_max_us: u32::MAX,
        playout_us: 128,
    };
    for t in [ok, slave, edge] {
        assert_eq!(link_traffic_by_hand(&t), bytes_of(&t.into()), "{t:?}");
    }
}

#[test]
fn link_traffic_round_trips_out_of_order_are_rejected() {
    for (field, t) in invalid_link_traffics() {
        let kind = MessageKind::LinkTraffic;
        assert_eq!(
            decode(&link_traffic_by_hand(&t)),
            Err(DecodeError::InvalidValue { kind, field }),
            "{t:?}"
        );
        assert_eq!(
            encode_to_vec(&t.into()),
            Err(EncodeError::InvalidValue { kind, field }),
            "{t:?}"
        );
        let mut buf = [0u8; MAX_MESSAGE_LEN];
        assert_eq!(
            encode(&t.into(), &mut buf),
            Err(EncodeError::InvalidValue { kind, field })
        );
    }
    // Equal round trips (one measured in the window), and no round trip with
    // zeros (what the slave sends), are valid.
    let ok = common::link_traffic_master();
    let one = LinkTraffic {
        rtt_samples: 1,
        rtt_p50_us: 900,
        rtt_max_us: 900,
        ..ok
    };
    let none = LinkTraffic {
        rtt_samples: 0,
        rtt_p50_us: 0,
        rtt_max_us: 0,
        ..ok
    };
    for t in [one, none] {
        assert_eq!(decode(&link_traffic_by_hand(&t)), Ok(t.into()), "{t:?}");
    }
}

#[test]
fn malformed_link_traffic_bodies_are_rejected() {
    let t = common::link_traffic_master();
    let ok = link_traffic_by_hand(&t);
    let malformed = DecodeError::Malformed {
        kind: MessageKind::LinkTraffic,
    };
    // Role 2 does not exist.
    let mut bytes = ok.clone();
    bytes[2] = 2;
    assert_eq!(decode(&bytes), Err(malformed), "role");
    // `rtt_samples` holding 2^32 (a valid u64 varint, too large for a u32)
    // instead of 100 (64), the rest unchanged.
    let mut bytes = vec![PROTOCOL_VERSION, MessageKind::LinkTraffic.tag(), 0];
    for v in [t.seq, t.sent_ns, t.rx, t.seq_gaps] {
        varint(&mut bytes, v);
    }
    let at = bytes.len();
    assert_eq!(ok[at], 0x64);
    varint(&mut bytes, 1u64 << 32);
    bytes.extend_from_slice(&ok[at + 1..]);
    assert_eq!(decode(&bytes), Err(malformed), "u32 overflow");
}

/// The bytes of a joint command written by hand from the wire layout,
/// whether or not its vectors have the same length (`encode` refuses those
/// that do not).
fn joint_command_by_hand(seq: u64, sent_ns: u64, q: &[f64], qd: &[f64], enabled: bool) -> Vec<u8> {
    let mut out = vec![PROTOCOL_VERSION, MessageKind::JointCommand.tag()];
    varint(&mut out, seq);
    varint(&mut out, sent_ns);
    for v in [q, qd] {
        varint(&mut out, u64::try_from(v.len()).expect("small"));
        for x in v {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    out.push(u8::from(enabled));
    out
}

#[test]
fn joint_command_by_hand_matches_the_encoder() {
    let edge = JointCommand {
        seq: u64::MAX,
        sent_ns: 128,
        q_rad: jv(&[-f64::MAX; JointVec::CAPACITY]),
        qd_radps: jv(&[f64::MIN_POSITIVE; JointVec::CAPACITY]),
        enabled: true,
    };
    for c in [common::joint_command(), common::joint_command_hold(), edge] {
        assert_eq!(
            joint_command_by_hand(c.seq, c.sent_ns, &c.q_rad, &c.qd_radps, c.enabled),
            bytes_of(&c.into()),
            "{c:?}"
        );
    }
}

#[test]
fn joint_command_vectors_of_different_lengths_are_rejected() {
    let kind = MessageKind::JointCommand;
    let field = "qd_radps";
    let cases: &[(&[f64], &[f64])] = &[
        // Fewer rates than positions, more, none, no positions, one short of full.
        (&[0.5, -0.25, 1.5], &[0.0, 0.125]),
        (&[0.5], &[0.0, 0.125]),
        (&[0.5, -0.25], &[]),
        (&[], &[0.0]),
        (&[0.0; JointVec::CAPACITY], &[0.0; JointVec::CAPACITY - 1]),
    ];
    for &(q, qd) in cases {
        for enabled in [true, false] {
            assert_eq!(
                decode(&joint_command_by_hand(7, 0, q, qd, enabled)),
                Err(DecodeError::InvalidValue { kind, field }),
                "q {q:?}, qd {qd:?}, enabled {enabled}"
            );
            let c = JointCommand {
                seq: 7,
                sent_ns: 0,
                q_rad: jv(q),
                qd_radps: jv(qd),
                enabled,
            };
            assert_eq!(
                encode_to_vec(&c.into()),
                Err(EncodeError::InvalidValue { kind, field })
            );
            let mut buf = [0u8; MAX_MESSAGE_LEN];
            assert_eq!(
                encode(&c.into(), &mut buf),
                Err(EncodeError::InvalidValue { kind, field })
            );
        }
    }
    // Same lengths, none included, are valid.
    for q in [&[][..], &[0.5], &[0.0; JointVec::CAPACITY]] {
        let bytes = joint_command_by_hand(7, 0, q, q, true);
        assert!(decode_as::<JointCommand>(&bytes).is_ok(), "{q:?}");
    }
    // A non-finite value is reported before a length mismatch.
    assert_eq!(
        decode(&joint_command_by_hand(7, 0, &[f64::NAN], &[], true)),
        Err(DecodeError::NonFinite {
            kind,
            field: "q_rad"
        })
    );
}

#[test]
fn malformed_joint_command_bodies_are_rejected() {
    let malformed = DecodeError::Malformed {
        kind: MessageKind::JointCommand,
    };
    // `enabled` = 2 (bools are 0 or 1); it is the last byte.
    for c in [common::joint_command(), common::joint_command_hold()] {
        let mut bytes = bytes_of(&c.into());
        let n = bytes.len();
        assert_eq!(bytes[n - 1], u8::from(c.enabled));
        bytes[n - 1] = 2;
        assert_eq!(decode(&bytes), Err(malformed), "{c:?}");
    }
}

#[test]
fn decode_as_checks_the_kind() {
    let bytes = bytes_of(&common::setpoint().into());
    assert_eq!(decode_as::<Setpoint>(&bytes), Ok(common::setpoint()));
    assert_eq!(
        decode_as::<SlaveState>(&bytes),
        Err(DecodeError::UnexpectedKind {
            expected: MessageKind::SlaveState,
            found: MessageKind::Setpoint
        })
    );
    // Errors of the bytes themselves come first.
    assert_eq!(
        decode_as::<Command>(&bytes[..3]),
        Err(DecodeError::Truncated { len: 3 })
    );
    let bytes = bytes_of(&common::joint_command().into());
    assert_eq!(
        decode_as::<JointCommand>(&bytes),
        Ok(common::joint_command())
    );
    assert_eq!(
        decode_as::<DeviceTorque>(&bytes),
        Err(DecodeError::UnexpectedKind {
            expected: MessageKind::DeviceTorque,
            found: MessageKind::JointCommand
        })
    );
}

#[test]
fn encode_reports_a_too_small_buffer_at_every_size() {
    for (name, m) in common::samples() {
        let needed = bytes_of(&m).len();
        for cap in 0..needed {
            let mut buf = vec![0u8; cap];
            assert_eq!(
                encode(&m, &mut buf),
                Err(EncodeError::BufferTooSmall {
                    kind: m.kind(),
                    capacity: cap
                }),
                "{name} into {cap} bytes"
            );
        }
        let mut buf = vec![0u8; needed];
        assert_eq!(encode(&m, &mut buf), Ok(needed));
    }
}

#[test]
fn largest_messages_fit_max_message_len() {
    let full = jv(&[-f64::MAX; JointVec::CAPACITY]);
    let mut st = common::slave_state();
    st.seq = u64::MAX;
    st.sent_ns = u64::MAX;
    st.last_applied_setpoint_seq = u64::MAX;
    st.q_rad = full;
    st.qd_radps = full;
    st.fault = Some(protocol::FaultReason::AlignmentTimeout);
    let mut d = common::device_joint_state();
    d.seq = u64::MAX;
    d.sent_ns = u64::MAX;
    d.q_rad = full;
    d.qd_radps = full;
    let mut t = common::device_torque();
    t.seq = u64::MAX;
    t.sent_ns = u64::MAX;
    t.tau_nm = full;
    let mut c = common::joint_command();
    c.seq = u64::MAX;
    c.sent_ns = u64::MAX;
    c.q_rad = full;
    c.qd_radps = full;
    let h = LinkHealth {
        role: StationRole::Slave,
        seq: u64::MAX,
        sent_ns: u64::MAX,
        budget_configured_us: u32::MAX,
        budget_effective_us: u32::MAX,
        budget_max_us: u32::MAX,
        own_stall_max_us: u32::MAX,
        peer_stall_max_us: u32::MAX,
        too_noisy: true,
        hold_entries: u32::MAX,
        hold_entries_without_link_fault: u32::MAX,
        gaps_coasted: u64::MAX,
    };
    let traffic = LinkTraffic {
        role: StationRole::Slave,
        seq: u64::MAX,
        sent_ns: u64::MAX,
        rx: u64::MAX,
        seq_gaps: u64::MAX,
        rtt_samples: u32::MAX,
        rtt_p50_us: u32::MAX,
        rtt_max_us: u32::MAX,
        delivery_excess_max_us: u32::MAX,
        playout_us: u32::MAX,
    };
    for m in [
        st.into(),
        d.into(),
        t.into(),
        h.into(),
        c.into(),
        traffic.into(),
    ] {
        let mut buf = [0u8; MAX_MESSAGE_LEN];
        let n = encode(&m, &mut buf).expect("fits MAX_MESSAGE_LEN");
        assert!(n > HEADER_LEN);
        assert_eq!(decode(&buf[..n]), Ok(m));
    }
}
