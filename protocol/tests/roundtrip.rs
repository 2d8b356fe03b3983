//! Property tests: every valid message round-trips bit for bit, and no
//! input, random or mutated, makes `decode` panic.

mod common;

use proptest::prelude::*;
use protocol::{
    Command, DecodeError, DeviceJointState, DeviceTorque, EncodeError, FaultReason, Heartbeat,
    JointCommand, JointVec, LinkHealth, LinkTraffic, MAX_MESSAGE_LEN, Message, MessageKind,
    NullSpaceLaw, OperatorCommand, Setpoint, SlaveState, Spd2, StationRole, TeleopState, decode,
    encode, encode_to_vec,
};

fn finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64 as f;
    f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO
}

fn pair() -> impl Strategy<Value = [f64; 2]> {
    [finite(), finite()]
}

fn joints() -> impl Strategy<Value = JointVec> {
    prop::collection::vec(finite(), 0..=JointVec::CAPACITY)
        .prop_map(|v| JointVec::from_slice(&v).expect("length within capacity"))
}

/// SPD as `L Lᵀ` with a positive diagonal for `L`, keeping the few whose
/// rounded determinant is not positive out.
fn spd() -> impl Strategy<Value = Spd2> {
    (1.0e-3..1.0e3f64, -1.0e3..1.0e3f64, 1.0e-3..1.0e3f64)
        .prop_filter_map("rounded to non-SPD", |(a, b, c)| {
            Spd2::new(a * a, a * b, b * b + c * c).ok()
        })
}

fn state() -> impl Strategy<Value = TeleopState> {
    prop::sample::select(TeleopState::ALL)
}

fn fault() -> impl Strategy<Value = Option<FaultReason>> {
    prop::option::of(prop::sample::select(FaultReason::ALL))
}

fn setpoint() -> impl Strategy<Value = Setpoint> {
    (
        any::<u64>(),
        any::<u64>(),
        pair(),
        pair(),
        any::<bool>(),
        any::<bool>(),
        state(),
        any::<u64>(),
    )
        .prop_map(
            |(seq, sent_ns, position_m, velocity_mps, engaged, clutch, master_state, session)| {
                Setpoint {
                    seq,
                    sent_ns,
                    position_m,
                    velocity_mps,
                    engaged,
                    clutch,
                    master_state,
                    session,
                }
            },
        )
}

fn slave_state() -> impl Strategy<Value = SlaveState> {
    (
        (any::<u64>(), any::<u64>(), joints(), joints()),
        (pair(), spd(), state(), any::<u64>(), fault()),
        (any::<u64>(), any::<u64>()),
    )
        .prop_map(
            |(
                (seq, sent_ns, q_rad, qd_radps),
                (ee_position_m, manipulability, state, last_applied_setpoint_seq, fault),
                (session, master_session),
            )| SlaveState {
                seq,
                sent_ns,
                q_rad,
                qd_radps,
                ee_position_m,
                manipulability,
                state,
                last_applied_setpoint_seq,
                fault,
                session,
                master_session,
            },
        )
}

fn heartbeat() -> impl Strategy<Value = Heartbeat> {
    (
        prop::sample::select(StationRole::ALL),
        any::<u64>(),
        any::<u64>(),
        state(),
        fault(),
    )
        .prop_map(|(role, seq, sent_ns, state, fault)| Heartbeat {
            role,
            seq,
            sent_ns,
            state,
            fault,
        })
}

fn command() -> impl Strategy<Value = OperatorCommand> {
    prop_oneof![
        Just(OperatorCommand::Engage),
        Just(OperatorCommand::Disengage),
        Just(OperatorCommand::ClutchPress),
        Just(OperatorCommand::ClutchRelease),
        Just(OperatorCommand::ResetFault),
        prop::sample::select(NullSpaceLaw::ALL).prop_map(OperatorCommand::SetNullSpaceLaw),
    ]
}

fn device_joint_state() -> impl Strategy<Value = DeviceJointState> {
    (any::<u64>(), any::<u64>(), joints(), joints()).prop_map(|(seq, sent_ns, q_rad, qd_radps)| {
        DeviceJointState {
            seq,
            sent_ns,
            q_rad,
            qd_radps,
        }
    })
}

fn device_torque() -> impl Strategy<Value = DeviceTorque> {
    (any::<u64>(), any::<u64>(), joints(), any::<bool>()).prop_map(
        |(seq, sent_ns, tau_nm, enabled)| DeviceTorque {
            seq,
            sent_ns,
            tau_nm,
            enabled,
        },
    )
}

/// Two finite joint vectors of the same length (0 to the capacity).
fn joint_pair() -> impl Strategy<Value = (JointVec, JointVec)> {
    (0..=JointVec::CAPACITY).prop_flat_map(|n| {
        (
            prop::collection::vec(finite(), n),
            prop::collection::vec(finite(), n),
        )
            .prop_map(|(q, qd)| {
                (
                    JointVec::from_slice(&q).expect("length within capacity"),
                    JointVec::from_slice(&qd).expect("length within capacity"),
                )
            })
    })
}

fn joint_command() -> impl Strategy<Value = JointCommand> {
    (any::<u64>(), any::<u64>(), joint_pair(), any::<bool>()).prop_map(
        |(seq, sent_ns, (q_rad, qd_radps), enabled)| JointCommand {
            seq,
            sent_ns,
            q_rad,
            qd_radps,
            enabled,
        },
    )
}

/// A valid link health: `configured <= effective <= max` (equal values
/// included, as sorted triples), and no more HOLD entries without a link
/// fault than HOLD entries.
fn link_health() -> impl Strategy<Value = LinkHealth> {
    (
        (
            prop::sample::select(StationRole::ALL),
            any::<u64>(),
            any::<u64>(),
            budgets(),
        ),
        (
            any::<u32>(),
            any::<u32>(),
            any::<bool>(),
            any::<[u32; 2]>(),
            any::<u64>(),
        ),
    )
        .prop_map(
            |(
                (role, seq, sent_ns, [budget_configured_us, budget_effective_us, budget_max_us]),
                (own_stall_max_us, peer_stall_max_us, too_noisy, mut holds, gaps_coasted),
            )| {
                holds.sort_unstable();
                LinkHealth {
                    role,
                    seq,
                    sent_ns,
                    budget_configured_us,
                    budget_effective_us,
                    budget_max_us,
                    own_stall_max_us,
                    peer_stall_max_us,
                    too_noisy,
                    hold_entries: holds[1],
                    hold_entries_without_link_fault: holds[0],
                    gaps_coasted,
                }
            },
        )
}

/// Three budgets in order, often equal (a non-adaptive station sends three
/// equal ones), sometimes at the ends of the `u32` range.
fn budgets() -> impl Strategy<Value = [u32; 3]> {
    let budget = prop_oneof![
        3 => any::<u32>(),
        1 => Just(0u32),
        1 => Just(20_000u32),
        1 => Just(u32::MAX),
    ];
    [budget.clone(), budget.clone(), budget].prop_map(|mut b| {
        b.sort_unstable();
        b
    })
}

/// A valid link traffic: no round-trip statistics without a round trip
/// measured (`rtt_samples` 0, as the slave always sends, gives zeros), and
/// otherwise `rtt_p50_us <= rtt_max_us` (equal values included, as sorted
/// pairs).
fn link_traffic() -> impl Strategy<Value = LinkTraffic> {
    let rtt_samples = prop_oneof![
        1 => Just(0u32),
        3 => 1..=u32::MAX,
    ];
    (
        (
            prop::sample::select(StationRole::ALL),
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
        ),
        (rtt_samples, rtts(), any::<u32>(), any::<u32>()),
    )
        .prop_map(
            |(
                (role, seq, sent_ns, rx, seq_gaps),
                (rtt_samples, [rtt_p50_us, rtt_max_us], delivery_excess_max_us, playout_us),
            )| {
                let [rtt_p50_us, rtt_max_us] = if rtt_samples == 0 {
                    [0, 0]
                } else {
                    [rtt_p50_us, rtt_max_us]
                };
                LinkTraffic {
                    role,
                    seq,
                    sent_ns,
                    rx,
                    seq_gaps,
                    rtt_samples,
                    rtt_p50_us,
                    rtt_max_us,
                    delivery_excess_max_us,
                    playout_us,
                }
            },
        )
}

/// A median and a largest round trip in order, often equal (a single round
/// trip in the window), sometimes at the ends of the `u32` range.
fn rtts() -> impl Strategy<Value = [u32; 2]> {
    let rtt = prop_oneof![
        3 => any::<u32>(),
        1 => Just(0u32),
        1 => Just(850u32),
        1 => Just(u32::MAX),
    ];
    [rtt.clone(), rtt].prop_map(|mut r| {
        r.sort_unstable();
        r
    })
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        setpoint().prop_map(Message::from),
        slave_state().prop_map(Message::from),
        heartbeat().prop_map(Message::from),
        (any::<u64>(), any::<u64>(), any::<u64>(), command()).prop_map(
            |(session, seq, sent_ns, c)| Message::from(Command::new(session, seq, sent_ns, c))
        ),
        device_joint_state().prop_map(Message::from),
        device_torque().prop_map(Message::from),
        link_health().prop_map(Message::from),
        joint_command().prop_map(Message::from),
        link_traffic().prop_map(Message::from),
    ]
}

/// Bitwise equality of every float (so -0.0 and NaN payloads would count).
fn same_bits(a: &Message, b: &Message) -> bool {
    encode_to_vec(a).ok() == encode_to_vec(b).ok() && a == b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn every_valid_message_round_trips(m in message()) {
        let mut buf = [0u8; MAX_MESSAGE_LEN];
        let n = encode(&m, &mut buf).expect("valid message encodes");
        let back = decode(&buf[..n]).expect("own encoding decodes");
        prop_assert!(same_bits(&m, &back), "{m:?} came back as {back:?}");
        prop_assert_eq!(encode_to_vec(&back).expect("re-encodes"), buf[..n].to_vec());
    }

    #[test]
    fn every_strict_prefix_is_truncation(m in message()) {
        let bytes = encode_to_vec(&m).expect("valid message encodes");
        for len in 0..bytes.len() {
            prop_assert_eq!(decode(&bytes[..len]), Err(DecodeError::Truncated { len }));
        }
    }

    #[test]
    fn any_extra_bytes_are_rejected(m in message(), extra in prop::collection::vec(any::<u8>(), 1..32)) {
        let mut bytes = encode_to_vec(&m).expect("valid message encodes");
        bytes.extend_from_slice(&extra);
        prop_assert_eq!(
            decode(&bytes),
            Err(DecodeError::TrailingBytes { kind: m.kind(), extra: extra.len() })
        );
    }

    #[test]
    fn link_health_budgets_out_of_order_are_never_sent(
        h in link_health(),
        which in 0usize..3,
        by in 1u32..=u32::MAX,
    ) {
        let mut bad = h;
        let field = match which {
            0 if h.budget_configured_us > 0 => {
                bad.budget_effective_us = h.budget_configured_us.saturating_sub(by);
                "budget_effective_us"
            }
            1 if h.budget_configured_us > 0 => {
                // Below the configured budget (and so below the effective one).
                bad.budget_max_us = h.budget_configured_us.saturating_sub(by);
                "budget_max_us"
            }
            _ if h.hold_entries_without_link_fault < u32::MAX => {
                bad.hold_entries = h.hold_entries_without_link_fault;
                bad.hold_entries_without_link_fault =
                    h.hold_entries_without_link_fault.saturating_add(by);
                "hold_entries_without_link_fault"
            }
            _ => return Ok(()),
        };
        prop_assert_eq!(
            encode_to_vec(&bad.into()),
            Err(EncodeError::InvalidValue { kind: MessageKind::LinkHealth, field })
        );
    }

    #[test]
    fn link_traffic_round_trips_out_of_order_are_never_sent(
        t in link_traffic(),
        which in 0usize..3,
        by in 1u32..=u32::MAX,
    ) {
        let mut bad = t;
        let field = match which {
            0 if t.rtt_p50_us > 0 => {
                // The largest round trip below the median.
                bad.rtt_max_us = t.rtt_p50_us.saturating_sub(by);
                "rtt_max_us"
            }
            1 => {
                // A median (and a largest, as large) without a round trip measured.
                bad.rtt_samples = 0;
                bad.rtt_p50_us = by;
                bad.rtt_max_us = t.rtt_max_us.max(by);
                "rtt_p50_us"
            }
            _ => {
                // A largest round trip without a round trip measured.
                bad.rtt_samples = 0;
                bad.rtt_p50_us = 0;
                bad.rtt_max_us = by;
                "rtt_max_us"
            }
        };
        prop_assert_eq!(
            encode_to_vec(&bad.into()),
            Err(EncodeError::InvalidValue { kind: MessageKind::LinkTraffic, field })
        );
    }

    #[test]
    fn joint_commands_with_vectors_of_different_lengths_are_never_sent(
        c in joint_command(),
        q in joints(),
        qd in joints(),
    ) {
        prop_assume!(q.len() != qd.len());
        let bad = JointCommand { q_rad: q, qd_radps: qd, ..c };
        prop_assert_eq!(
            encode_to_vec(&bad.into()),
            Err(EncodeError::InvalidValue { kind: MessageKind::JointCommand, field: "qd_radps" })
        );
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        if let Ok(m) = decode(&bytes) {
            // Whatever decodes is valid: it can be sent again.
            prop_assert!(encode_to_vec(&m).is_ok());
        }
    }

    #[test]
    fn arbitrary_bodies_behind_a_valid_header_never_panic(
        tag in 0u8..11,
        body in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = vec![protocol::PROTOCOL_VERSION, tag];
        bytes.extend_from_slice(&body);
        if let Ok(m) = decode(&bytes) {
            prop_assert!(encode_to_vec(&m).is_ok());
        }
    }

    #[test]
    fn mutated_messages_never_panic(
        m in message(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
    ) {
        let mut bytes = encode_to_vec(&m).expect("valid message encodes");
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if let Ok(back) = decode(&bytes) {
            prop_assert!(encode_to_vec(&back).is_ok());
        }
    }
}

#[test]
fn samples_round_trip() {
    for (name, m) in common::samples() {
        let bytes = encode_to_vec(&m).expect("sample encodes");
        assert_eq!(decode(&bytes), Ok(m), "{name}");
    }
}

#[test]
fn negative_zero_and_subnormals_survive() {
    let mut sp = common::setpoint();
    sp.position_m = [-0.0, f64::MIN_POSITIVE / 2.0];
    sp.velocity_mps = [f64::MAX, -f64::MAX];
    let back = decode(&encode_to_vec(&sp.into()).expect("finite")).expect("decodes");
    let Message::Setpoint(back) = back else {
        panic!("kind changed");
    };
    assert_eq!(back.position_m[0].to_bits(), (-0.0f64).to_bits());
    assert_eq!(back.position_m[1], f64::MIN_POSITIVE / 2.0);
    assert_eq!(back.velocity_mps, [f64::MAX, -f64::MAX]);
}
