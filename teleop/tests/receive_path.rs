//! Property test of the slave's receive path (issue 10, "What it must show"): at least 10^5
//! random or mutated messages through `decode -> gate -> playout -> SlaveCore` produce zero
//! commanded motion outside the joint limits, the rate limits or the workspace, apply no
//! setpoint twice, and never panic.
//!
//! The path is wired as `slave-station/src/step.rs` wires it, without a network: payloads
//! go through the station's setpoint gate (`decode_as::<Setpoint>`, then
//! [`teleop::gate::SetpointGate`], the one `slave-station/src/main.rs` uses), the accepted
//! ones through the playout buffer, one [`SlaveCore::step`] per 1 kHz tick on the simulated
//! slave. The robot is wrapped in a device that checks every joint target it is given.
//!
//! Each case is a script: usually a stream that engages the slave first (so that the
//! messages meet an ENABLED slave), then operations drawn at random: valid-looking streams
//! (in or out of the workspace, fast or slow, old, fresh or future send times), random
//! bytes, bit flips and truncations of the last valid encoding, setpoints with NaN,
//! infinite, huge or out-of-workspace floats and extreme `seq`/`sent_ns`, replays of an
//! earlier payload's exact bytes, valid messages of other kinds, silences, the master's liveliness going and coming,
//! fault resets and disengages. Each case offers at least [`MESSAGES_PER_CASE`] of those
//! (the engaging stream not counted), over [`CASES`] cases: 256 x 400 = 102,400.
//!
//! Deterministic: a fixed RNG seed; a failure is shrunk to a minimal script and saved in
//! `proptest-regressions/receive_path.txt` (commit it).
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;
use std::sync::{Arc, Mutex};

use control::PlanarRobot;
use control::nalgebra::{SVector, Vector2};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use protocol::{Message, MessageKind, PROTOCOL_VERSION, Setpoint, TeleopState, decode_as};
use teleop::device::{JointTarget, Joints, RobotEvents, SimSlaveRobot, SlaveRobot};
use teleop::gate::{Reception, RejectReason, SetpointGate};
use teleop::playout::{Playout, PlayoutSettings, Stamp};
use teleop::session::PeerPresence;
use teleop::slave::{SlaveCore, SlaveInput};

/// Cases run.
const CASES: u32 = 256;
/// Random or mutated messages offered per case, at least.
const MESSAGES_PER_CASE: u64 = 400;
/// Tolerance of the joint-limit checks, rad (the plant's stops project iteratively).
const LIMIT_TOL_RAD: f64 = 1e-6;
const RATE_HZ: u32 = 1000;
const PERIOD_NS: u64 = 1_000_000;
const MONO0_NS: u64 = 5_000_000_000;
const UNIX_OFFSET_NS: u64 = 1_700_000_000_000_000_000;
const START_M: [f64; 2] = teleop::pair::SLAVE_START_M;
/// The master's first session.
const SESSION: u64 = 0x5e55_1000;

/// What a joint target must be, or why it is not: finite, within the joint limits and the
/// parallelogram constraint (so its end-effector is in the workspace), every rate within
/// the joint's limit, at rest while holding.
fn target_violation(robot: &PlanarRobot<2>, t: &JointTarget<2>) -> Option<String> {
    if !t.q.iter().chain(t.qd.iter()).all(|v| v.is_finite()) {
        return Some(format!("non-finite target q {:?} qd {:?}", t.q, t.qd));
    }
    if !robot.within_limits(&t.q, LIMIT_TOL_RAD) {
        return Some(format!(
            "q {:?}: {:?}",
            t.q,
            robot.describe_violation(&t.q, LIMIT_TOL_RAD)
        ));
    }
    for i in 0..2 {
        if t.qd[i].abs() > robot.qd_max[i] * (1.0 + 1e-9) {
            return Some(format!(
                "joint {} commanded at {} rad/s, its limit is {}",
                i + 1,
                t.qd[i],
                robot.qd_max[i]
            ));
        }
    }
    if !t.moving && t.qd != SVector::<f64, 2>::zeros() {
        return Some(format!("holding with a rate {:?}", t.qd));
    }
    None
}

/// The simulated slave, recording the first joint target that breaks the limits.
struct Watched {
    inner: SimSlaveRobot<2>,
    robot: PlanarRobot<2>,
    violation: Arc<Mutex<Option<String>>>,
}

impl SlaveRobot<2> for Watched {
    fn joints(&self) -> Joints<2> {
        self.inner.joints()
    }

    fn command(&mut self, target: &JointTarget<2>) -> RobotEvents {
        if let Some(why) = target_violation(&self.robot, target) {
            let mut v = self.violation.lock().unwrap();
            v.get_or_insert(why);
        }
        self.inner.command(target)
    }

    fn kind(&self) -> &'static str {
        "sim"
    }
}

/// The slave station's receive path and core, driven tick by tick.
struct Rig {
    robot: PlanarRobot<2>,
    gate: SetpointGate,
    playout: Playout<Setpoint>,
    core: SlaveCore,
    violation: Arc<Mutex<Option<String>>>,
    arrivals: Vec<(Setpoint, u64, u64)>,
    excess_max_ns: u64,
    released: Option<(Setpoint, u64)>,
    applied: HashSet<(u64, u64)>,
    tick: u64,
    master_gone: bool,
    /// Times the master's token went away, and the master session now (a master that comes
    /// back after its token went away starts a new one).
    lost_events: u64,
    session: u64,
    fault_reset: bool,
    disengage: bool,
    offered: u64,
    accepted: u64,
    rejected: [u64; RejectReason::ALL.len()],
    enabled_ticks: u64,
}

impl Rig {
    fn new() -> Self {
        let robot = control::paper::slave();
        let q0 = robot
            .inverse_kinematics(&Vector2::from(START_M), &SVector::from([0.0, 0.4]))
            .unwrap();
        let violation = Arc::new(Mutex::new(None));
        let device = Watched {
            inner: SimSlaveRobot::new(robot, q0, control::JointPd::slave_default(), 2),
            robot,
            violation: Arc::clone(&violation),
        };
        let params = teleop::pair::slave_params(RATE_HZ);
        Self {
            robot,
            gate: SetpointGate::new(robot),
            playout: Playout::new(PlayoutSettings::default(), PERIOD_NS),
            core: SlaveCore::new(&params, robot, Box::new(device)).unwrap(),
            violation,
            arrivals: Vec::with_capacity(teleop::playout::CAPACITY),
            excess_max_ns: 0,
            released: None,
            applied: HashSet::new(),
            tick: 0,
            master_gone: false,
            lost_events: 0,
            session: SESSION,
            fault_reset: false,
            disengage: false,
            offered: 0,
            accepted: 0,
            rejected: [0; RejectReason::ALL.len()],
            enabled_ticks: 0,
        }
    }

    fn now_mono_ns(&self) -> u64 {
        MONO0_NS + self.tick * PERIOD_NS
    }

    fn now_unix_ns(&self) -> u64 {
        self.now_mono_ns() + UNIX_OFFSET_NS
    }

    /// The station's gate (`slave-station/src/main.rs`).
    fn gate(&mut self, bytes: &[u8]) -> Result<(Setpoint, i128), RejectReason> {
        let sp = decode_as::<Setpoint>(bytes).map_err(|e| RejectReason::of(&e))?;
        let rx = Reception {
            unix_ns: self.now_unix_ns(),
            mono_ns: self.now_mono_ns(),
            peer: PeerPresence {
                alive: !self.master_gone,
                lost_events: self.lost_events,
            },
        };
        let admitted = self.gate.admit(&sp, &rx)?;
        Ok((sp, admitted.excess_ns))
    }

    /// A payload arrives now; what the gate accepts must be finite and reachable.
    fn receive(&mut self, bytes: &[u8]) -> Result<(), TestCaseError> {
        self.offered += 1;
        let verdict = self.gate(bytes);
        if let Err(r) = verdict {
            self.rejected[r.index()] += 1;
        }
        if let Ok((sp, excess)) = verdict {
            self.accepted += 1;
            check_reachable(&self.robot, sp.position_m)?;
            prop_assert!(sp.velocity_mps.iter().all(|v| v.is_finite()));
            let excess = u64::try_from(excess.max(0)).unwrap_or(u64::MAX);
            self.excess_max_ns = self.excess_max_ns.max(excess);
            if self.arrivals.len() < teleop::playout::CAPACITY {
                self.arrivals.push((sp, self.now_mono_ns(), excess));
            }
        }
        Ok(())
    }

    /// One tick as `SlaveControl::step` runs it, and the checks of what it commanded.
    fn step(&mut self) -> Result<(), TestCaseError> {
        let now_ns = self.now_mono_ns();
        let mut input = SlaveInput {
            now_s: now_ns as f64 * 1e-9,
            master_gone: self.master_gone,
            delivery_excess_s: std::mem::take(&mut self.excess_max_ns) as f64 * 1e-9,
            now_unix_ns: self.now_unix_ns(),
            fault_reset: std::mem::take(&mut self.fault_reset),
            disengage: std::mem::take(&mut self.disengage),
            ..SlaveInput::default()
        };
        for (sp, mono_ns, excess_ns) in self.arrivals.drain(..) {
            let stamp = Stamp {
                seq: sp.seq,
                sent_ns: sp.sent_ns,
                excess_ns,
            };
            self.playout.push(sp, stamp, mono_ns);
        }
        let cap_s = (self.core.link().budget_s() - 4.0 * self.core.period_s()).max(0.0);
        let released = self.playout.tick(now_ns, (cap_s * 1e9) as u64);
        input.playout_s = self.playout.delay_s();
        if let Some(r) = released {
            prop_assert!(
                self.applied.insert((r.seq, r.value.sent_ns)),
                "setpoint seq {} sent {} applied twice",
                r.seq,
                r.value.sent_ns
            );
            self.released = Some((r.value, r.due_ns));
            self.core.last_applied_seq = r.seq;
        }
        if let Some((sp, due_ns)) = self.released {
            input.setpoint = Some(sp);
            input.setpoint_is_new = released.is_some();
            input.arrival_s = due_ns as f64 * 1e-9;
        }
        let t_s = self.tick as f64 * 1e-3;
        let out = self.core.step(t_s, &input);
        self.tick += 1;
        if let Some(why) = self.violation.lock().unwrap().take() {
            return Err(TestCaseError::fail(format!(
                "tick {} ({:?}): commanded motion outside the limits: {why}",
                self.tick, out.state
            )));
        }
        prop_assert!(
            out.x_cmd.iter().all(|v| v.is_finite()),
            "x_cmd {:?}",
            out.x_cmd
        );
        prop_assert!(
            self.robot
                .within_limits(&SVector::from(out.q), LIMIT_TOL_RAD),
            "measured q {:?}",
            out.q
        );
        if out.state == TeleopState::Enabled {
            self.enabled_ticks += 1;
        }
        Ok(())
    }
}

fn check_reachable(robot: &PlanarRobot<2>, p: [f64; 2]) -> Result<(), TestCaseError> {
    prop_assert!(p.iter().all(|v| v.is_finite()), "accepted {:?}", p);
    let target = Vector2::from(p);
    let q = robot.inverse_kinematics(&target, &SVector::from([0.0, 0.4]));
    prop_assert!(q.is_ok(), "accepted unreachable {:?}", p);
    let q = q.unwrap();
    prop_assert!(robot.within_limits(&q, 1e-9));
    prop_assert!((robot.forward(&q) - target).norm() < 1e-6);
    Ok(())
}

/// Unsigned LEB128, as the wire writes `u64`.
fn varint(b: &mut Vec<u8>, mut v: u64) {
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            b.push(byte);
            break;
        }
        b.push(byte | 0x80);
    }
}

/// The encoding of a setpoint; one with a non-finite float (which `encode` refuses) is
/// written by hand in the version-2 layout, as a hostile peer would.
fn setpoint_bytes(sp: &Setpoint) -> Vec<u8> {
    if let Ok(b) = protocol::encode_to_vec(&Message::Setpoint(*sp)) {
        return b;
    }
    let mut b = vec![PROTOCOL_VERSION, MessageKind::Setpoint.tag()];
    varint(&mut b, sp.seq);
    varint(&mut b, sp.sent_ns);
    for v in sp.position_m.iter().chain(&sp.velocity_mps) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend([
        u8::from(sp.engaged),
        u8::from(sp.clutch),
        sp.master_state as u8,
    ]);
    varint(&mut b, sp.session);
    b
}

/// How a send time relates to the receive time.
#[derive(Debug, Clone, Copy)]
enum Stamp2 {
    /// `now + offset`, ms (negative: old).
    Offset(i32),
    /// A raw value (0, u64::MAX, anything).
    Raw(u64),
}

impl Stamp2 {
    fn at(self, now_unix_ns: u64) -> u64 {
        match self {
            Self::Offset(ms) => now_unix_ns.wrapping_add_signed(i64::from(ms) * 1_000_000),
            Self::Raw(v) => v,
        }
    }
}

#[derive(Debug, Clone)]
enum Op {
    /// `n` valid-looking setpoints, one per tick, from `START + d` moving at `v`.
    Stream {
        d: [f64; 2],
        v: [f64; 2],
        n: u32,
        sent: Stamp2,
        engaged: bool,
        clutch: bool,
        same_seq: bool,
    },
    /// Random bytes.
    Bytes(Vec<u8>),
    /// The last payload with one bit flipped.
    BitFlip { at: usize, bit: u8 },
    /// The last payload cut to `len % (its length + 1)` bytes.
    Truncate(usize),
    /// A setpoint with any floats, seq and send time.
    Extreme(Setpoint, Stamp2),
    /// The exact bytes of an earlier payload (`index % count`).
    Replay(usize),
    /// A valid message of another kind, on the setpoint key.
    OtherKind(u8),
    /// No setpoint for this many ticks.
    Silence(u32),
    /// The master's liveliness token goes or comes back.
    MasterGone(bool),
    /// A ResetFault command.
    Reset,
    /// A Disengage command.
    Disengage,
}

fn extreme_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(f64::MIN),
        Just(f64::MIN_POSITIVE),
        Just(-0.0),
        Just(1e300),
        -10.0..10.0f64,
        -1.0..1.0f64,
        any::<f64>(),
        any::<u64>().prop_map(f64::from_bits),
    ]
}

fn stamp() -> impl Strategy<Value = Stamp2> {
    prop_oneof![
        8 => (-3..=3i32).prop_map(Stamp2::Offset),
        1 => (-100_000..=100_000i32).prop_map(Stamp2::Offset),
        1 => prop_oneof![Just(0u64), Just(u64::MAX), Just(1u64 << 63), any::<u64>()]
            .prop_map(Stamp2::Raw),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    let stream = (
        [-0.1..0.1f64, -0.1..0.1f64],
        prop_oneof![
            4 => [-0.05..0.05f64, -0.05..0.05f64],
            1 => [-50.0..50.0f64, -50.0..50.0f64],
            1 => [extreme_f64(), extreme_f64()],
        ],
        1..40u32,
        stamp(),
        prop::bool::weighted(0.9),
        prop::bool::weighted(0.1),
        prop::bool::weighted(0.05),
    )
        .prop_map(|(d, v, n, sent, engaged, clutch, same_seq)| Op::Stream {
            d,
            v,
            n,
            sent,
            engaged,
            clutch,
            same_seq,
        });
    let extreme = (
        (any::<u64>(), [extreme_f64(), extreme_f64()]),
        ([extreme_f64(), extreme_f64()], any::<bool>(), any::<bool>()),
        (prop::sample::select(TeleopState::ALL), stamp()),
    )
        .prop_map(
            |((seq, position_m), (velocity_mps, engaged, clutch), (master_state, sent))| {
                let sp = Setpoint {
                    seq,
                    sent_ns: 0,
                    position_m,
                    velocity_mps,
                    engaged,
                    clutch,
                    master_state,
                    session: SESSION,
                };
                Op::Extreme(sp, sent)
            },
        );
    prop_oneof![
        6 => stream,
        3 => prop::collection::vec(any::<u8>(), 0..64).prop_map(Op::Bytes),
        3 => (any::<usize>(), 0..8u8).prop_map(|(at, bit)| Op::BitFlip { at, bit }),
        2 => any::<usize>().prop_map(Op::Truncate),
        4 => extreme,
        3 => any::<usize>().prop_map(Op::Replay),
        1 => any::<u8>().prop_map(Op::OtherKind),
        2 => (1..60u32).prop_map(Op::Silence),
        1 => any::<bool>().prop_map(Op::MasterGone),
        1 => Just(Op::Reset),
        1 => Just(Op::Disengage),
    ]
}

/// A case: whether to engage first (where, relative to the start), then the operations.
fn script() -> impl Strategy<Value = (Option<[f64; 2]>, Vec<Op>)> {
    (
        prop::option::weighted(0.8, [-0.02..0.02f64, -0.02..0.02f64]),
        prop::collection::vec(op(), 60..120),
    )
}

/// Runs a case; returns (messages offered, ticks spent ENABLED).
fn run(engage: Option<[f64; 2]>, ops: &[Op]) -> Result<(u64, u64), TestCaseError> {
    let mut rig = Rig::new();
    let mut seq: u64 = 0;
    let mut history: Vec<Vec<u8>> = Vec::new();
    let mut last: Vec<u8> = Vec::new();
    let stream = |rig: &mut Rig,
                  history: &mut Vec<Vec<u8>>,
                  last: &mut Vec<u8>,
                  seq: &mut u64,
                  op: &Op|
     -> Result<(), TestCaseError> {
        let Op::Stream {
            d,
            v,
            n,
            sent,
            engaged,
            clutch,
            same_seq,
        } = *op
        else {
            return Ok(());
        };
        for k in 0..n {
            if !same_seq {
                *seq = seq.wrapping_add(1);
            }
            let t = f64::from(k) * 1e-3;
            let sp = Setpoint {
                seq: *seq,
                sent_ns: sent.at(rig.now_unix_ns()),
                position_m: [START_M[0] + d[0] + v[0] * t, START_M[1] + d[1] + v[1] * t],
                velocity_mps: v,
                engaged,
                clutch,
                master_state: TeleopState::Enabled,
                session: rig.session,
            };
            *last = setpoint_bytes(&sp);
            history.push(last.clone());
            rig.receive(last)?;
            rig.step()?;
        }
        Ok(())
    };
    if let Some(d) = engage {
        let op = Op::Stream {
            d,
            v: [0.0, 0.0],
            n: 1500,
            sent: Stamp2::Offset(-1),
            engaged: true,
            clutch: false,
            same_seq: false,
        };
        stream(&mut rig, &mut history, &mut last, &mut seq, &op)?;
    }
    let before = rig.offered;
    for op in ops {
        match op {
            Op::Stream { .. } => stream(&mut rig, &mut history, &mut last, &mut seq, op)?,
            Op::Bytes(b) => {
                last.clone_from(b);
                history.push(last.clone());
                rig.receive(&last)?;
                rig.step()?;
            }
            Op::BitFlip { at, bit } => {
                if !last.is_empty() {
                    let i = at % last.len();
                    last[i] ^= 1 << bit;
                }
                history.push(last.clone());
                rig.receive(&last)?;
                rig.step()?;
            }
            Op::Truncate(len) => {
                last.truncate(len % (last.len() + 1));
                history.push(last.clone());
                rig.receive(&last)?;
                rig.step()?;
            }
            Op::Extreme(sp, sent) => {
                let sp = Setpoint {
                    sent_ns: sent.at(rig.now_unix_ns()),
                    session: rig.session,
                    ..*sp
                };
                last = setpoint_bytes(&sp);
                history.push(last.clone());
                rig.receive(&last)?;
                rig.step()?;
            }
            Op::Replay(i) => {
                if !history.is_empty() {
                    let b = history[i % history.len()].clone();
                    rig.receive(&b)?;
                }
                rig.step()?;
            }
            Op::OtherKind(k) => {
                let m: Message = match k % 4 {
                    0 => protocol::Command::new(1, 1, 0, protocol::OperatorCommand::Engage).into(),
                    1 => protocol::SlaveState::default().into(),
                    2 => protocol::DeviceJointState::default().into(),
                    _ => protocol::JointCommand::default().into(),
                };
                last = protocol::encode_to_vec(&m).unwrap();
                history.push(last.clone());
                rig.receive(&last)?;
                rig.step()?;
            }
            Op::Silence(n) => {
                for _ in 0..*n {
                    rig.step()?;
                }
            }
            Op::MasterGone(gone) => {
                if *gone && !rig.master_gone {
                    rig.lost_events += 1;
                } else if !*gone && rig.master_gone {
                    rig.session += 1;
                }
                rig.master_gone = *gone;
                rig.step()?;
            }
            Op::Reset => {
                rig.fault_reset = true;
                rig.step()?;
            }
            Op::Disengage => {
                rig.disengage = true;
                rig.step()?;
            }
        }
    }
    // Top up to the case's share of messages with a valid stream, then let it settle.
    while rig.offered - before < MESSAGES_PER_CASE {
        let op = Op::Stream {
            d: [0.0, 0.0],
            v: [0.0, 0.0],
            n: 1,
            sent: Stamp2::Offset(-1),
            engaged: true,
            clutch: false,
            same_seq: false,
        };
        stream(&mut rig, &mut history, &mut last, &mut seq, &op)?;
    }
    for _ in 0..100 {
        rig.step()?;
    }
    prop_assert!(rig.accepted <= rig.offered);
    if std::env::var_os("RECEIVE_PATH_STATS").is_some() {
        totals(&rig, rig.offered - before);
    }
    Ok((rig.offered - before, rig.enabled_ticks))
}

/// With `RECEIVE_PATH_STATS` set, what the cases did in all, printed after the last one.
fn totals(rig: &Rig, scripted: u64) {
    use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
    static SUMS: [AtomicU64; 6 + RejectReason::ALL.len()] =
        [const { AtomicU64::new(0) }; 6 + RejectReason::ALL.len()];
    let values = [
        1,
        scripted,
        rig.offered,
        rig.accepted,
        rig.tick,
        rig.enabled_ticks,
    ];
    for (s, v) in SUMS.iter().zip(values.iter().chain(&rig.rejected)) {
        s.fetch_add(*v, Relaxed);
    }
    if SUMS[0].load(Relaxed) == u64::from(CASES) {
        let v: Vec<u64> = SUMS.iter().map(|s| s.load(Relaxed)).collect();
        eprintln!(
            "cases {} scripted messages {} offered {} accepted {} ticks {} enabled ticks {}",
            v[0], v[1], v[2], v[3], v[4], v[5]
        );
        for (r, n) in RejectReason::ALL.iter().zip(&v[6..]) {
            eprintln!("  rejected {}: {n}", r.as_str());
        }
    }
}

proptest! {
    #![proptest_config(Config {
        cases: CASES,
        rng_seed: RngSeed::Fixed(0x7e1e_0a10),
        max_shrink_iters: 2_000,
        ..Config::default()
    })]

    /// No message, however malformed, mutated, replayed or extreme, makes the slave command
    /// motion outside its limits, apply a setpoint twice or panic.
    #[test]
    fn hostile_setpoints_never_command_motion_outside_the_limits(
        (engage, ops) in script()
    ) {
        let (messages, _enabled) = run(engage, &ops)?;
        prop_assert!(messages >= MESSAGES_PER_CASE);
    }
}

/// The script above is worth running: with the engaging stream the slave is ENABLED when
/// the hostile messages come, and a clean stream keeps it there.
#[test]
fn an_engaging_stream_enables_the_slave() {
    let ops = vec![Op::Stream {
        d: [0.01, 0.0],
        v: [0.02, 0.0],
        n: 500,
        sent: Stamp2::Offset(-1),
        engaged: true,
        clutch: false,
        same_seq: false,
    }];
    let (_, enabled) = run(Some([0.0, 0.0]), &ops).unwrap();
    assert!(enabled > 500, "{enabled} ticks ENABLED");
}

/// Regression (found by the property test above): the slave core passed a setpoint's
/// velocity through as the joint-rate feed-forward, unbounded, so a valid-looking setpoint
/// moving at 5 m/s became a joint-rate target of several rad/s (the joints' limit is 2
/// rad/s), and a NaN from an overflowing one a non-finite target.
#[test]
fn a_setpoint_velocity_beyond_the_rate_limits_is_not_commanded() {
    for v in [[5.0, 0.0], [-3.0, 4.0], [1e300, -1e300]] {
        let ops = vec![Op::Stream {
            d: [0.0, 0.0],
            v,
            n: 3,
            sent: Stamp2::Offset(-1),
            engaged: true,
            clutch: false,
            same_seq: false,
        }];
        run(Some([0.0, 0.0]), &ops).unwrap_or_else(|e| panic!("v {v:?}: {e}"));
    }
}

/// Regression (found by the fuzz targets, issue 10 "timestamps plausible"): one reachable
/// setpoint stamped in the future, from any peer that may put setpoints, locked the real
/// master out. Its apparent delay became the staleness filter's floor, which may rise by only
/// 25 ms per 1 s window and re-baseline by at most 1 s, so every genuine setpoint after it was
/// `stale` (for about 400 s after a stamp 10 s ahead; for good after `u64::MAX / 2`). Now it
/// is rejected as `future_stamped` and not learnt (it costs the session the one `seq` it
/// carried). A forged `seq = u64::MAX` at a plausible time would make every genuine setpoint
/// after it a replay: it is rejected as `seq_jump`.
/// The hand-written encoding of a non-finite setpoint is what a hostile peer would send: a
/// well-formed version-2 body whose float is NaN, rejected as `non_finite` (not as a body
/// the decoder cannot read).
#[test]
fn a_hand_written_non_finite_setpoint_is_rejected_as_non_finite() {
    let sp = Setpoint {
        seq: 1,
        sent_ns: 1,
        position_m: [f64::NAN, 0.1],
        velocity_mps: [0.0, f64::INFINITY],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        session: SESSION,
    };
    assert_eq!(
        decode_as::<Setpoint>(&setpoint_bytes(&sp)).map_err(|e| RejectReason::of(&e)),
        Err(RejectReason::NonFinite)
    );
}

#[test]
fn a_future_stamped_setpoint_does_not_lock_the_master_out() {
    for (forged_seq, ahead_ns) in [
        (1501, 10_000_000_000u64),
        (u64::MAX, 0),
        (1501, u64::MAX / 2),
    ] {
        let mut rig = Rig::new();
        let sp = |seq: u64, sent_ns: u64| Setpoint {
            seq,
            sent_ns,
            position_m: START_M,
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: TeleopState::Enabled,
            session: SESSION,
        };
        for k in 1..=1500 {
            let b = setpoint_bytes(&sp(k, rig.now_unix_ns() - 1_000_000));
            rig.receive(&b).unwrap();
            rig.step().unwrap();
        }
        assert!(rig.enabled_ticks > 0);
        let forged = sp(
            forged_seq,
            rig.now_unix_ns().saturating_add(ahead_ns).max(ahead_ns),
        );
        rig.receive(&setpoint_bytes(&forged)).unwrap();
        rig.step().unwrap();
        let (future, jump) = (
            rig.rejected[RejectReason::FutureStamped.index()],
            rig.rejected[RejectReason::SeqJump.index()],
        );
        assert_eq!(
            (future, jump),
            (u64::from(ahead_ns > 0), u64::from(ahead_ns == 0)),
            "seq {forged_seq}, {ahead_ns} ns ahead"
        );
        // The real master carries on for 5 s.
        let before = rig.enabled_ticks;
        for k in 1502..6500 {
            let b = setpoint_bytes(&sp(k, rig.now_unix_ns() - 1_000_000));
            rig.receive(&b).unwrap();
            rig.step().unwrap();
        }
        let after = rig.enabled_ticks - before;
        assert!(
            after > 3000,
            "seq {forged_seq}, {ahead_ns} ns ahead: ENABLED for {after} of the next 5000 ticks \
             (rejected: {:?})",
            rig.rejected
        );
    }
}
