//! The wire protocol's invariants: what `protocol::decode`, `decode_as` and `encode` promise
//! (protocol/src/lib.rs, "Wire layout"), checked on every input.

use std::fmt::Debug;

use protocol::{
    Command, DecodeError, DeviceJointState, DeviceTorque, EncodeError, FaultReason, HEADER_LEN,
    Heartbeat, JointCommand, JointVec, LinkHealth, LinkTraffic, MAX_MESSAGE_LEN, Message,
    MessageKind, NullSpaceLaw, OperatorCommand, PROTOCOL_VERSION, Payload, Setpoint, SlaveState,
    Spd2, StationRole, TeleopState, decode, decode_as, encode, encode_to_vec,
};

use crate::bytes::Reader;

/// Why a message must not be on the wire: a float that is not finite, or a value out of
/// its range, with the field's name as the codec reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Violation {
    /// NaN or infinity (or a matrix that is not SPD, which `Spd2` cannot hold).
    NonFinite(&'static str),
    /// A value out of its range.
    Range(&'static str),
}

fn finite(field: &'static str, values: &[f64]) -> Result<(), Violation> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Violation::NonFinite(field))
    }
}

fn joints(field: &'static str, v: &JointVec) -> Result<(), Violation> {
    assert!(
        v.len() <= JointVec::CAPACITY,
        "{field}: {} entries",
        v.len()
    );
    finite(field, v.as_slice())
}

/// The first field of `m` that the protocol says cannot be sent or accepted, computed
/// independently of the codec's own checks.
pub fn violation(m: &Message) -> Result<(), Violation> {
    use Violation::Range;
    match m {
        Message::Setpoint(s) => {
            finite("position_m", &s.position_m)?;
            finite("velocity_mps", &s.velocity_mps)
        }
        Message::SlaveState(s) => {
            joints("q_rad", &s.q_rad)?;
            joints("qd_radps", &s.qd_radps)?;
            finite("ee_position_m", &s.ee_position_m)?;
            let [a, b, c] = s.manipulability.to_array();
            let det = a * c - b * b;
            // Spd2 cannot hold anything else; a failure here is a bug of Spd2.
            assert!(
                a.is_finite() && b.is_finite() && c.is_finite() && a > 0.0 && c > 0.0 && det > 0.0,
                "manipulability {:?} is not SPD",
                s.manipulability
            );
            Ok(())
        }
        Message::Heartbeat(_) | Message::OperatorCommand(_) => Ok(()),
        Message::DeviceJointState(s) => {
            joints("q_rad", &s.q_rad)?;
            joints("qd_radps", &s.qd_radps)
        }
        Message::DeviceTorque(t) => joints("tau_nm", &t.tau_nm),
        Message::LinkHealth(h) => {
            if h.budget_effective_us < h.budget_configured_us {
                Err(Range("budget_effective_us"))
            } else if h.budget_max_us < h.budget_effective_us {
                Err(Range("budget_max_us"))
            } else if h.hold_entries_without_link_fault > h.hold_entries {
                Err(Range("hold_entries_without_link_fault"))
            } else {
                Ok(())
            }
        }
        Message::JointCommand(c) => {
            joints("q_rad", &c.q_rad)?;
            joints("qd_radps", &c.qd_radps)?;
            if c.q_rad.len() == c.qd_radps.len() {
                Ok(())
            } else {
                Err(Range("qd_radps"))
            }
        }
        Message::LinkTraffic(t) => {
            if t.rtt_max_us < t.rtt_p50_us {
                Err(Range("rtt_max_us"))
            } else if t.rtt_samples == 0 && t.rtt_p50_us != 0 {
                Err(Range("rtt_p50_us"))
            } else if t.rtt_samples == 0 && t.rtt_max_us != 0 {
                Err(Range("rtt_max_us"))
            } else {
                Ok(())
            }
        }
    }
}

/// The canonical encoding of a valid message (panics if it does not encode).
pub fn canonical(m: &Message) -> ([u8; MAX_MESSAGE_LEN], usize) {
    let mut buf = [0u8; MAX_MESSAGE_LEN];
    match encode(m, &mut buf) {
        Ok(n) => (buf, n),
        Err(e) => panic!("a decoded message does not encode: {e} ({m:?})"),
    }
}

/// Everything that must hold of `data` once `decode(data)` accepted it as `m`.
pub fn check_accepted(data: &[u8], m: &Message) {
    assert_eq!(data.first(), Some(&PROTOCOL_VERSION), "version byte");
    assert_eq!(data.get(1), Some(&m.kind().tag()), "kind byte");
    if let Err(v) = violation(m) {
        panic!("decode accepted an invalid message ({v:?}): {m:?}");
    }
    // Round trip: the canonical encoding decodes to the same message and re-encodes to the
    // same bytes (so every float keeps its bits, -0.0 included).
    let (buf, n) = canonical(m);
    let bytes = &buf[..n];
    assert!(
        n <= data.len(),
        "canonical {n} bytes > accepted {}",
        data.len()
    );
    if n == data.len() {
        // Every field's encoding is at least as long as its canonical one, so an input of
        // the canonical length is the canonical encoding.
        assert_eq!(bytes, data, "same length, other bytes");
    }
    let back = decode(bytes).unwrap_or_else(|e| panic!("canonical bytes rejected: {e}"));
    assert_eq!(back, *m, "round trip");
    let (buf2, n2) = canonical(&back);
    assert_eq!(&buf2[..n2], bytes, "re-encoding is not a fixpoint");
    assert_eq!(encode_to_vec(m).as_deref(), Ok(bytes), "encode_to_vec");
    // Strict: no proper prefix of an accepted input is a message, and a byte more is
    // trailing.
    for k in 0..data.len() {
        if let Ok(p) = decode(&data[..k]) {
            panic!("prefix of {k} bytes of a valid message decodes as {p:?}");
        }
    }
    let mut longer = data.to_vec();
    longer.push(0);
    match decode(&longer) {
        Err(DecodeError::TrailingBytes { kind, extra: 1 }) => assert_eq!(kind, m.kind()),
        other => panic!("one trailing byte gave {other:?}"),
    }
    // The accessors agree with the body (since version 2 every kind, operator commands
    // included, carries a seq and a send time).
    let (seq, sent_ns) = seq_and_sent(m);
    assert_eq!(
        (m.seq(), m.sent_ns()),
        (Some(seq), Some(sent_ns)),
        "accessors"
    );
}

/// The `seq` and `sent_ns` fields of `m`'s body, read field by field.
fn seq_and_sent(m: &Message) -> (u64, u64) {
    match m {
        Message::Setpoint(b) => (b.seq, b.sent_ns),
        Message::SlaveState(b) => (b.seq, b.sent_ns),
        Message::Heartbeat(b) => (b.seq, b.sent_ns),
        Message::OperatorCommand(b) => (b.seq, b.sent_ns),
        Message::DeviceJointState(b) => (b.seq, b.sent_ns),
        Message::DeviceTorque(b) => (b.seq, b.sent_ns),
        Message::LinkHealth(b) => (b.seq, b.sent_ns),
        Message::JointCommand(b) => (b.seq, b.sent_ns),
        Message::LinkTraffic(b) => (b.seq, b.sent_ns),
    }
}

/// Everything that must hold of `data` once `decode(data)` rejected it with `e`.
pub fn check_rejected(data: &[u8], e: &DecodeError) {
    let _ = e.to_string();
    let _ = teleop::gate::RejectReason::of(e).as_str();
    let header_kind = |kind: MessageKind| {
        assert_eq!(data.first(), Some(&PROTOCOL_VERSION), "{e}");
        assert_eq!(data.get(1), Some(&kind.tag()), "{e}");
    };
    match *e {
        DecodeError::Truncated { len } => assert_eq!(len, data.len(), "{e}"),
        DecodeError::UnsupportedVersion { found, supported } => {
            assert_eq!(data.first(), Some(&found));
            assert_ne!(found, PROTOCOL_VERSION);
            assert_eq!(supported, PROTOCOL_VERSION);
        }
        DecodeError::UnknownKind { tag } => {
            assert_eq!(data.first(), Some(&PROTOCOL_VERSION));
            assert_eq!(data.get(1), Some(&tag));
            assert!(MessageKind::from_tag(tag).is_none(), "{e}");
        }
        DecodeError::TrailingBytes { kind, extra } => {
            header_kind(kind);
            // At least one body byte was read before the extra ones.
            assert!(extra >= 1 && extra < data.len() - HEADER_LEN, "{e}");
        }
        DecodeError::CapacityExceeded {
            kind,
            len,
            capacity,
            ..
        } => {
            header_kind(kind);
            assert_eq!(capacity, JointVec::CAPACITY);
            assert!(len > capacity, "{e}");
        }
        DecodeError::Malformed { kind }
        | DecodeError::NonFinite { kind, .. }
        | DecodeError::NotSpd { kind, .. }
        | DecodeError::InvalidValue { kind, .. } => header_kind(kind),
        DecodeError::UnexpectedKind { .. } => panic!("decode (not decode_as) gave {e}"),
        // `DecodeError` is non-exhaustive.
        #[allow(unreachable_patterns)]
        _ => {}
    }
}

/// The `decode` target: never panics, and accepts exactly what the protocol allows.
pub fn decode_target(data: &[u8]) {
    let whole = decode(data);
    match &whole {
        Ok(m) => check_accepted(data, m),
        Err(e) => check_rejected(data, e),
    }
    // Every typed entry point agrees with it.
    decode_as_agrees::<Setpoint>(data, &whole);
    decode_as_agrees::<SlaveState>(data, &whole);
    decode_as_agrees::<Heartbeat>(data, &whole);
    decode_as_agrees::<Command>(data, &whole);
    decode_as_agrees::<DeviceJointState>(data, &whole);
    decode_as_agrees::<DeviceTorque>(data, &whole);
    decode_as_agrees::<LinkHealth>(data, &whole);
    decode_as_agrees::<JointCommand>(data, &whole);
    decode_as_agrees::<LinkTraffic>(data, &whole);
}

fn decode_as_agrees<T>(data: &[u8], whole: &Result<Message, DecodeError>)
where
    T: Payload + Copy + PartialEq + Debug,
{
    let typed = decode_as::<T>(data);
    match (whole, &typed) {
        (Ok(m), Ok(v)) => {
            assert_eq!(m.kind(), T::KIND);
            assert_eq!(T::from_message(*m), Some(*v));
            assert_eq!(Into::<Message>::into(*v), *m);
        }
        (Ok(m), Err(e)) => {
            assert_ne!(m.kind(), T::KIND, "{e}");
            assert_eq!(
                *e,
                DecodeError::UnexpectedKind {
                    expected: T::KIND,
                    found: m.kind()
                }
            );
        }
        (Err(e1), Err(e2)) => assert_eq!(e1, e2),
        (Err(e), Ok(v)) => panic!("decode said {e}, decode_as said {v:?}"),
    }
}

/// A `decode_as::<T>` target: never panics, agrees with `decode`, and what it accepts
/// round-trips.
pub fn decode_as_target<T>(data: &[u8])
where
    T: Payload + Copy + PartialEq + Debug,
{
    match decode_as::<T>(data) {
        Ok(v) => {
            let m: Message = v.into();
            assert_eq!(m.kind(), T::KIND);
            check_accepted(data, &m);
            assert_eq!(decode(data), Ok(m));
        }
        Err(DecodeError::UnexpectedKind { expected, found }) => {
            assert_eq!(expected, T::KIND);
            assert_ne!(found, T::KIND);
            match decode(data) {
                Ok(m) => {
                    assert_eq!(m.kind(), found);
                    check_accepted(data, &m);
                }
                Err(e) => panic!("decode_as said another kind, decode said {e}"),
            }
        }
        Err(e) => {
            check_rejected(data, &e);
            assert_eq!(decode(data), Err(e));
        }
    }
}

fn joint_vec(r: &mut Reader<'_>) -> JointVec {
    let n = usize::from(r.u8()) % (JointVec::CAPACITY + 2);
    let values: Vec<f64> = (0..n).map(|_| r.f64()).collect();
    match JointVec::from_slice(&values) {
        Ok(v) => {
            let bits = |x: &[f64]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(v.as_slice()), bits(&values));
            v
        }
        Err(e) => {
            assert!(n > JointVec::CAPACITY, "{e:?}");
            assert_eq!((e.len, e.capacity), (n, JointVec::CAPACITY));
            JointVec::from_slice(&values[..JointVec::CAPACITY]).expect("capacity")
        }
    }
}

fn spd(r: &mut Reader<'_>) -> Spd2 {
    let (a, b, c) = (r.f64(), r.f64(), r.f64());
    match Spd2::new(a, b, c) {
        Ok(m) => m,
        Err(e) => {
            let all_finite = a.is_finite() && b.is_finite() && c.is_finite();
            match e {
                protocol::SpdError::NonFinite => assert!(!all_finite),
                protocol::SpdError::NotPositiveDefinite => assert!(all_finite),
                _ => {}
            }
            Spd2::IDENTITY
        }
    }
}

/// A message of any kind built from the fuzzer's bytes: any field value the types can
/// hold (NaN and infinities included), so `encode` sees valid and invalid ones.
pub fn message_from(r: &mut Reader<'_>) -> Message {
    let kind = MessageKind::ALL[usize::from(r.u8()) % MessageKind::ALL.len()];
    match kind {
        MessageKind::Setpoint => Message::Setpoint(Setpoint {
            seq: r.u64(),
            sent_ns: r.u64(),
            position_m: [r.f64(), r.f64()],
            velocity_mps: [r.f64(), r.f64()],
            engaged: r.bool(),
            clutch: r.bool(),
            master_state: r.pick(TeleopState::ALL),
            session: r.u64(),
        }),
        MessageKind::SlaveState => Message::SlaveState(SlaveState {
            seq: r.u64(),
            sent_ns: r.u64(),
            q_rad: joint_vec(r),
            qd_radps: joint_vec(r),
            ee_position_m: [r.f64(), r.f64()],
            manipulability: spd(r),
            state: r.pick(TeleopState::ALL),
            last_applied_setpoint_seq: r.u64(),
            fault: r.option(FaultReason::ALL),
            session: r.u64(),
            master_session: r.u64(),
        }),
        MessageKind::Heartbeat => Message::Heartbeat(Heartbeat {
            role: r.pick(StationRole::ALL),
            seq: r.u64(),
            sent_ns: r.u64(),
            state: r.pick(TeleopState::ALL),
            fault: r.option(FaultReason::ALL),
        }),
        MessageKind::OperatorCommand => {
            let (session, seq, sent_ns) = (r.u64(), r.u64(), r.u64());
            let command = match r.u8() % 6 {
                0 => OperatorCommand::Engage,
                1 => OperatorCommand::Disengage,
                2 => OperatorCommand::ClutchPress,
                3 => OperatorCommand::ClutchRelease,
                4 => OperatorCommand::ResetFault,
                _ => OperatorCommand::SetNullSpaceLaw(r.pick(NullSpaceLaw::ALL)),
            };
            Message::OperatorCommand(Command::new(session, seq, sent_ns, command))
        }
        MessageKind::DeviceJointState => Message::DeviceJointState(DeviceJointState {
            seq: r.u64(),
            sent_ns: r.u64(),
            q_rad: joint_vec(r),
            qd_radps: joint_vec(r),
        }),
        MessageKind::DeviceTorque => Message::DeviceTorque(DeviceTorque {
            seq: r.u64(),
            sent_ns: r.u64(),
            tau_nm: joint_vec(r),
            enabled: r.bool(),
        }),
        MessageKind::LinkHealth => Message::LinkHealth(LinkHealth {
            role: r.pick(StationRole::ALL),
            seq: r.u64(),
            sent_ns: r.u64(),
            budget_configured_us: r.u32(),
            budget_effective_us: r.u32(),
            budget_max_us: r.u32(),
            own_stall_max_us: r.u32(),
            peer_stall_max_us: r.u32(),
            too_noisy: r.bool(),
            hold_entries: r.u32(),
            hold_entries_without_link_fault: r.u32(),
            gaps_coasted: r.u64(),
        }),
        MessageKind::JointCommand => Message::JointCommand(JointCommand {
            seq: r.u64(),
            sent_ns: r.u64(),
            q_rad: joint_vec(r),
            qd_radps: joint_vec(r),
            enabled: r.bool(),
        }),
        MessageKind::LinkTraffic => Message::LinkTraffic(LinkTraffic {
            role: r.pick(StationRole::ALL),
            seq: r.u64(),
            sent_ns: r.u64(),
            rx: r.u64(),
            seq_gaps: r.u64(),
            rtt_samples: r.u32(),
            rtt_p50_us: r.u32(),
            rtt_max_us: r.u32(),
            delivery_excess_max_us: r.u32(),
            playout_us: r.u32(),
        }),
    }
}

/// The `encode` target: messages built from the input encode exactly when they are valid,
/// into at most [`MAX_MESSAGE_LEN`] bytes, and decode back to themselves; a buffer too
/// small is an error, never a short write.
pub fn encode_target(data: &[u8]) {
    let mut r = Reader::new(data);
    let small = usize::from(r.u8());
    loop {
        let m = message_from(&mut r);
        let mut buf = [0u8; MAX_MESSAGE_LEN];
        match (encode(&m, &mut buf), violation(&m)) {
            (Ok(n), Ok(())) => {
                check_accepted(&buf[..n], &m);
                let mut short = vec![0u8; small];
                match encode(&m, &mut short) {
                    Ok(k) => {
                        assert!(small >= n);
                        assert_eq!(&short[..k], &buf[..n]);
                    }
                    Err(EncodeError::BufferTooSmall { kind, capacity }) => {
                        assert!(small < n, "{small} >= {n}");
                        assert_eq!((kind, capacity), (m.kind(), small));
                    }
                    Err(e) => panic!("{e} with a {small}-byte buffer"),
                }
            }
            (Err(EncodeError::NonFinite { kind, field }), Err(Violation::NonFinite(f))) => {
                assert_eq!((kind, field), (m.kind(), f));
                assert!(encode_to_vec(&m).is_err());
            }
            (Err(EncodeError::InvalidValue { kind, field }), Err(Violation::Range(f))) => {
                assert_eq!((kind, field), (m.kind(), f));
                assert!(encode_to_vec(&m).is_err());
            }
            (got, expected) => panic!("encode gave {got:?}, expected {expected:?} for {m:?}"),
        }
        if r.is_empty() {
            break;
        }
    }
}
