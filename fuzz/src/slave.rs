//! The slave's receive path without a network: the setpoint gate of `slave-station`
//! (`decode_as::<Setpoint>`, then [`teleop::gate::SetpointGate`], the one the station uses,
//! with the master's liveliness as [`Reception::peer`]), the playout buffer and [`SlaveCore`]
//! on the simulated slave, wired as `slave-station/src/step.rs` wires them, with a device
//! that checks every joint target the core commands.
//!
//! The gate's session verdicts are checked against [`SessionModel`], the rules of
//! `teleop::session` for the slave (the master's session ends when its token goes away)
//! written out from its documentation.

use std::collections::{HashSet, VecDeque};
use std::sync::{Arc, Mutex};

use control::PlanarRobot;
use control::nalgebra::{SVector, Vector2};
use protocol::{Setpoint, decode_as};
use teleop::device::{JointTarget, Joints, RobotEvents, SimSlaveRobot, SlaveRobot};
use teleop::gate::{self, Admission, Reception, RejectReason};
use teleop::playout::{Playout, PlayoutSettings, Stamp};
use teleop::session::{Admitted, ENDED_SESSIONS, MAX_SEQ_JUMP, PeerPresence, SESSION_TAKEOVER};
use teleop::slave::{SlaveCore, SlaveInput, SlaveOutput};

/// What the slave's session gate must answer, from `teleop::session`'s rules (the gate of
/// the master's setpoints, `OnPeerLost::End`): a message binds its session only while the
/// peer is alive and nothing is bound (`no_live_peer` otherwise); within the bound session
/// `seq` must increase (`replayed`), by at most [`MAX_SEQ_JUMP`] (`seq_jump`); session 0, or
/// another session while the bound one is alive and sent within [`SESSION_TAKEOVER`], is
/// `foreign_session`; a session that ended (bound when the peer's token went away, or taken
/// over), among the last [`ENDED_SESSIONS`] to end, is `ended_session`.
#[derive(Debug, Clone, Default)]
pub struct SessionModel {
    /// Bound session, its last seq and when its last message passed (monotonic ns).
    bound: Option<(u64, u64, u64)>,
    /// The sessions that ended, oldest first (at most [`ENDED_SESSIONS`]).
    ended: VecDeque<u64>,
    /// Loss events of the peer seen so far.
    lost_seen: u64,
    /// Sessions ended so far.
    pub ended_count: u64,
}

impl SessionModel {
    /// The bound session; 0 = none.
    #[must_use]
    pub fn bound(&self) -> u64 {
        self.bound.map_or(0, |b| b.0)
    }

    fn end(&mut self, session: u64) {
        if self.ended.len() == ENDED_SESSIONS {
            self.ended.pop_front();
        }
        self.ended.push_back(session);
        self.ended_count += 1;
    }

    fn bind(&mut self, session: u64, seq: u64, now_ns: u64) {
        self.bound = Some((session, seq, now_ns));
    }

    /// The verdict on a message of `session` numbered `seq` at `now_ns` (monotonic) with the
    /// peer `peer`, and what it does to the binding.
    pub fn admit(
        &mut self,
        session: u64,
        seq: u64,
        now_ns: u64,
        peer: PeerPresence,
    ) -> Result<Admitted, RejectReason> {
        if peer.lost_events != self.lost_seen {
            self.lost_seen = peer.lost_events;
            if let Some((s, _, _)) = self.bound.take() {
                self.end(s);
            }
        }
        if session == 0 {
            return Err(RejectReason::ForeignSession);
        }
        match self.bound {
            Some((s, last_seq, _)) if s == session => {
                if seq <= last_seq {
                    Err(RejectReason::Replayed)
                } else if seq - last_seq > MAX_SEQ_JUMP {
                    Err(RejectReason::SeqJump)
                } else {
                    self.bind(session, seq, now_ns);
                    Ok(Admitted::Same)
                }
            }
            _ if self.ended.contains(&session) => Err(RejectReason::EndedSession),
            None if !peer.alive => Err(RejectReason::NoLivePeer),
            None => {
                self.bind(session, seq, now_ns);
                Ok(Admitted::Bound { previous: None })
            }
            Some((s, _, last_ns)) => {
                let silent_ns = now_ns.saturating_sub(last_ns);
                if !peer.alive || u128::from(silent_ns) < SESSION_TAKEOVER.as_nanos() {
                    Err(RejectReason::ForeignSession)
                } else {
                    self.end(s);
                    self.bind(session, seq, now_ns);
                    Ok(Admitted::Bound { previous: Some(s) })
                }
            }
        }
    }
}

/// The slave station's setpoint gate: decoding, then [`gate::SetpointGate`].
pub struct SetpointGate {
    robot: PlanarRobot<2>,
    inner: gate::SetpointGate,
    max_extra_ns: i128,
    model: SessionModel,
    /// Payloads accepted.
    pub accepted: u64,
    /// Payloads rejected, by reason ([`RejectReason::index`]).
    pub rejected: [u64; RejectReason::ALL.len()],
}

impl Default for SetpointGate {
    fn default() -> Self {
        let robot = control::paper::slave();
        Self {
            robot,
            inner: gate::SetpointGate::new(robot),
            max_extra_ns: gate::SETPOINT_MAX_EXTRA_DELAY.as_nanos() as i128,
            model: SessionModel::default(),
            accepted: 0,
            rejected: [0; RejectReason::ALL.len()],
        }
    }
}

impl SetpointGate {
    /// A payload received as `rx` says: the setpoint and its admission, or why not.
    pub fn admit(
        &mut self,
        bytes: &[u8],
        rx: &Reception,
    ) -> Result<(Setpoint, Admission), RejectReason> {
        let verdict = decode_as::<Setpoint>(bytes)
            .map_err(|e| RejectReason::of(&e))
            .and_then(|sp| self.inner.admit(&sp, rx).map(|a| (sp, a)));
        match &verdict {
            Ok(_) => self.accepted += 1,
            Err(r) => self.rejected[r.index()] += 1,
        }
        verdict
    }

    /// The master session the gate follows; 0 = none.
    #[must_use]
    pub fn master_session(&self) -> u64 {
        self.inner.master_session()
    }

    /// The session model the verdicts are checked against.
    #[must_use]
    pub fn model(&self) -> &SessionModel {
        &self.model
    }

    /// [`Self::admit`] and the invariants of its answer: a decoder's rejection is the
    /// decoder's category; a decoded setpoint out of the workspace is `out_of_workspace` (the
    /// session is not looked at); a reachable one gets exactly the session verdict of
    /// [`SessionModel`], and if that lets it through, is accepted (within the staleness
    /// bound), `stale` or `future_stamped`; the gate follows the session the model says.
    pub fn admit_checked(
        &mut self,
        bytes: &[u8],
        rx: &Reception,
    ) -> Result<(Setpoint, Admission), RejectReason> {
        let verdict = self.admit(bytes, rx);
        let decoded = decode_as::<Setpoint>(bytes);
        match (&verdict, &decoded) {
            (Err(r), Err(e)) => assert_eq!(*r, RejectReason::of(e)),
            (_, Ok(d)) if !SlaveCore::reachable(&self.robot, d.position_m) => {
                assert_eq!(
                    verdict.as_ref().map(|_| ()),
                    Err(&RejectReason::OutOfWorkspace),
                    "unreachable {d:?}"
                );
            }
            (_, Ok(d)) => {
                let expected = self.model.admit(d.session, d.seq, rx.mono_ns, rx.peer);
                match &verdict {
                    Ok((sp, a)) => {
                        assert_eq!(sp, d);
                        check_reachable(&self.robot, sp.position_m);
                        assert!(sp.velocity_mps.iter().all(|v| v.is_finite()));
                        let excess = a.excess_ns;
                        assert!(excess <= self.max_extra_ns, "excess {excess} accepted");
                        assert_eq!(Ok(a.session), expected, "{d:?} at {rx:?}");
                    }
                    Err(r @ (RejectReason::Stale | RejectReason::FutureStamped)) => {
                        assert!(
                            expected.is_ok(),
                            "{r:?}, expected {expected:?}: {d:?} at {rx:?}"
                        );
                    }
                    Err(r) => assert_eq!(Err(*r), expected, "{d:?} at {rx:?}"),
                }
            }
            (Ok(v), Err(e)) => panic!("gate accepted {v:?}, decode said {e:?}"),
        }
        assert_eq!(
            self.inner.master_session(),
            self.model.bound(),
            "the session followed"
        );
        verdict
    }
}

/// A position the gate let through: finite, and reached by a configuration within the
/// joint limits and the parallelogram constraint.
pub fn check_reachable(robot: &PlanarRobot<2>, p: [f64; 2]) {
    assert!(p.iter().all(|v| v.is_finite()), "{p:?}");
    let target = Vector2::new(p[0], p[1]);
    let q = robot
        .inverse_kinematics(&target, &SVector::<f64, 2>::new(0.0, 0.4))
        .unwrap_or_else(|e| panic!("accepted {p:?}: {e}"));
    assert!(robot.within_limits(&q, 1e-9), "{q:?}");
    assert!((robot.forward(&q) - target).norm() < 1e-6, "{p:?}");
}

/// What the watched robot was commanded.
#[derive(Debug, Clone, Copy, Default)]
pub struct CommandLog {
    /// Joint targets.
    pub commands: u64,
    /// Of those, while moving (ALIGNING or ENABLED).
    pub moving: u64,
    /// Largest |commanded rate| / rate limit over every joint and command.
    pub max_rate_ratio: f64,
    /// Largest change of the commanded joint position from one command to the next, rad.
    pub max_q_step_rad: f64,
    last_q: Option<[f64; 2]>,
}

/// The simulated slave, checking each joint target before it follows it.
struct Watched {
    inner: SimSlaveRobot<2>,
    robot: PlanarRobot<2>,
    dt_s: f64,
    log: Arc<Mutex<CommandLog>>,
}

/// Tolerance of the joint-limit checks, rad (the plant's hard stops project onto the limits
/// iteratively).
pub const LIMIT_TOL_RAD: f64 = 1e-6;

/// What a joint target must be: finite, within the joint limits and the structural
/// constraint, its rate within the joint's rate limit, at rest when not moving, one
/// control period long.
pub fn target_violation(robot: &PlanarRobot<2>, dt_s: f64, t: &JointTarget<2>) -> Option<String> {
    if !t.q.iter().chain(t.qd.iter()).all(|v| v.is_finite()) {
        return Some(format!("non-finite target q {:?} qd {:?}", t.q, t.qd));
    }
    if !robot.within_limits(&t.q, LIMIT_TOL_RAD) {
        return Some(format!(
            "q {:?} outside the limits: {:?}",
            t.q,
            robot.describe_violation(&t.q, LIMIT_TOL_RAD)
        ));
    }
    for i in 0..2 {
        if t.qd[i].abs() > robot.qd_max[i] * (1.0 + 1e-9) {
            return Some(format!(
                "joint {} rate {} rad/s beyond its limit {}",
                i + 1,
                t.qd[i],
                robot.qd_max[i]
            ));
        }
    }
    if !t.moving && t.qd != SVector::<f64, 2>::zeros() {
        return Some(format!("holding with a rate {:?}", t.qd));
    }
    if t.dt_s != dt_s {
        return Some(format!("dt {} (period {dt_s})", t.dt_s));
    }
    None
}

impl SlaveRobot<2> for Watched {
    fn joints(&self) -> Joints<2> {
        self.inner.joints()
    }

    fn command(&mut self, target: &JointTarget<2>) -> RobotEvents {
        if let Some(why) = target_violation(&self.robot, self.dt_s, target) {
            panic!("commanded motion outside the limits: {why}");
        }
        if let Ok(mut log) = self.log.lock() {
            log.commands += 1;
            log.moving += u64::from(target.moving);
            for i in 0..2 {
                let limit = self.robot.qd_max[i];
                log.max_rate_ratio = log.max_rate_ratio.max(target.qd[i].abs() / limit);
            }
            let q = [target.q[0], target.q[1]];
            if let Some(p) = log.last_q {
                let step = (q[0] - p[0]).abs().max((q[1] - p[1]).abs());
                log.max_q_step_rad = log.max_q_step_rad.max(step);
            }
            log.last_q = Some(q);
        }
        self.inner.command(target)
    }

    fn kind(&self) -> &'static str {
        "sim"
    }
}

/// Monotonic time of tick 0, ns.
pub const MONO0_NS: u64 = 5_000_000_000;
/// The slave's UNIX time minus its monotonic time, ns.
pub const UNIX_OFFSET_NS: u64 = 1_700_000_000_000_000_000;
/// Where the simulated slave starts (the stations' default).
pub const START_M: [f64; 2] = teleop::pair::SLAVE_START_M;
/// The master's first session (a master that comes back after its token went away starts
/// the next one).
pub const SESSION: u64 = 0x5e55_1000;
/// The session of a second master on the rig.
pub const OTHER_SESSION: u64 = 0x07e4_0000_0000_0001;

/// Counts of one run.
#[derive(Debug, Clone, Copy, Default)]
pub struct RigStats {
    /// Payloads offered.
    pub offered: u64,
    /// Accepted by the gate.
    pub accepted: u64,
    /// Rejected, by reason ([`RejectReason::index`]).
    pub rejected: [u64; RejectReason::ALL.len()],
    /// Setpoints the playout released to the core.
    pub released: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks in ENABLED.
    pub enabled_ticks: u64,
    /// Largest per-tick step of the commanded end-effector position while ENABLED, m.
    pub max_enabled_step_m: f64,
}

/// The slave station's receive path and control core at 1 kHz, driven tick by tick.
pub struct SlaveRig {
    gate: SetpointGate,
    playout: Playout<Setpoint>,
    core: SlaveCore,
    robot: PlanarRobot<2>,
    log: Arc<Mutex<CommandLog>>,
    /// Accepted since the last tick: setpoint, arrival (monotonic ns), excess (ns).
    arrivals: Vec<(Setpoint, u64, u64)>,
    excess_max_ns: u64,
    released: Option<(Setpoint, u64)>,
    /// (session, seq, sent_ns) of every setpoint released.
    applied: HashSet<(u64, u64, u64)>,
    tick: u64,
    period_ns: u64,
    last_x_cmd: Option<[f64; 2]>,
    /// The master's liveliness token is gone ([`Self::set_master_gone`]).
    master_gone: bool,
    /// Times the master's token went away.
    lost_events: u64,
    /// The master's session now.
    pub session: u64,
    /// A ResetFault command arrives before the next tick.
    pub fault_reset: bool,
    /// A Disengage command arrives before the next tick.
    pub disengage: bool,
    /// What happened so far.
    pub stats: RigStats,
}

impl Default for SlaveRig {
    fn default() -> Self {
        Self::new()
    }
}

impl SlaveRig {
    /// The slave station's defaults (`slave.example.toml`), DISABLED at [`START_M`].
    #[must_use]
    pub fn new() -> Self {
        let rate_hz = 1000;
        let params = teleop::pair::slave_params(rate_hz);
        let robot = control::paper::slave();
        let q0 = robot
            .inverse_kinematics(&Vector2::from(START_M), &SVector::from([0.0, 0.4]))
            .expect("the default start is reachable");
        let dt_s = 1.0 / f64::from(rate_hz);
        let log = Arc::new(Mutex::new(CommandLog::default()));
        let device = Watched {
            inner: SimSlaveRobot::new(robot, q0, control::JointPd::slave_default(), 2),
            robot,
            dt_s,
            log: Arc::clone(&log),
        };
        let core = SlaveCore::new(&params, robot, Box::new(device)).expect("default params");
        let period_ns = 1_000_000_000 / u64::from(rate_hz);
        Self {
            gate: SetpointGate::default(),
            playout: Playout::new(PlayoutSettings::default(), period_ns),
            core,
            robot,
            log,
            arrivals: Vec::with_capacity(teleop::playout::CAPACITY),
            excess_max_ns: 0,
            released: None,
            applied: HashSet::new(),
            tick: 0,
            period_ns,
            last_x_cmd: None,
            master_gone: false,
            lost_events: 0,
            session: SESSION,
            fault_reset: false,
            disengage: false,
            stats: RigStats::default(),
        }
    }

    /// Monotonic now, ns.
    #[must_use]
    pub fn now_mono_ns(&self) -> u64 {
        MONO0_NS + self.tick * self.period_ns
    }

    /// UNIX now, ns.
    #[must_use]
    pub fn now_unix_ns(&self) -> u64 {
        self.now_mono_ns() + UNIX_OFFSET_NS
    }

    /// The robot's model.
    #[must_use]
    pub fn robot(&self) -> &PlanarRobot<2> {
        &self.robot
    }

    /// What the robot was commanded so far.
    #[must_use]
    pub fn commands(&self) -> CommandLog {
        self.log.lock().map(|l| *l).unwrap_or_default()
    }

    /// Whether the master's liveliness token is gone.
    #[must_use]
    pub fn master_gone(&self) -> bool {
        self.master_gone
    }

    /// The master's token goes away (a loss event) or comes back (a new master session: a
    /// master whose token went away has ended, what comes back is a new incarnation).
    pub fn set_master_gone(&mut self, gone: bool) {
        if gone && !self.master_gone {
            self.lost_events += 1;
        } else if !gone && self.master_gone {
            self.session = self.session.wrapping_add(1).max(1);
        }
        self.master_gone = gone;
    }

    /// The master's liveliness as the station's peer watch gives it.
    #[must_use]
    pub fn presence(&self) -> PeerPresence {
        PeerPresence {
            alive: !self.master_gone,
            lost_events: self.lost_events,
        }
    }

    /// The setpoint gate (and its session model).
    #[must_use]
    pub fn gate(&self) -> &SetpointGate {
        &self.gate
    }

    /// A payload arrives now (between two ticks).
    pub fn receive(&mut self, bytes: &[u8]) -> Result<(), RejectReason> {
        self.stats.offered += 1;
        let rx = Reception {
            unix_ns: self.now_unix_ns(),
            mono_ns: self.now_mono_ns(),
            peer: self.presence(),
        };
        match self.gate.admit_checked(bytes, &rx) {
            Ok((sp, admission)) => {
                self.stats.accepted += 1;
                let excess = u64::try_from(admission.excess_ns.max(0)).unwrap_or(u64::MAX);
                self.excess_max_ns = self.excess_max_ns.max(excess);
                // The skeleton's arrivals ring: a full ring drops the newest.
                if self.arrivals.len() < teleop::playout::CAPACITY {
                    self.arrivals.push((sp, self.now_mono_ns(), excess));
                }
                Ok(())
            }
            Err(r) => {
                self.stats.rejected[r.index()] += 1;
                Err(r)
            }
        }
    }

    /// One control tick, as `SlaveControl::step` runs it, and the checks of its output.
    pub fn tick(&mut self) -> SlaveOutput {
        let now_ns = self.now_mono_ns();
        let t_s = self.tick as f64 * self.period_ns as f64 * 1e-9;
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
        let period_s = self.core.period_s();
        let cap_s = (self.core.link().budget_s() - 4.0 * period_s).max(0.0);
        let released = self.playout.tick(now_ns, (cap_s * 1e9) as u64);
        input.playout_s = self.playout.delay_s();
        if let Some(r) = released {
            self.stats.released += 1;
            // The same setpoint (the same bytes) is never applied twice.
            assert!(
                self.applied
                    .insert((r.value.session, r.seq, r.value.sent_ns)),
                "setpoint session {:x} seq {} sent {} released twice",
                r.value.session,
                r.seq,
                r.value.sent_ns
            );
            check_reachable(&self.robot, r.value.position_m);
            self.released = Some((r.value, r.due_ns));
            self.core.last_applied_seq = r.seq;
        }
        if let Some((sp, due_ns)) = self.released {
            input.setpoint = Some(sp);
            input.setpoint_is_new = released.is_some();
            input.arrival_s = due_ns as f64 * 1e-9;
        }
        let out = self.core.step(t_s, &input);
        self.tick += 1;
        self.stats.ticks += 1;
        self.check_output(&out);
        out
    }

    fn check_output(&mut self, out: &SlaveOutput) {
        assert!(
            out.x_cmd.iter().all(|v| v.is_finite()),
            "x_cmd {:?}",
            out.x_cmd
        );
        let q = SVector::<f64, 2>::from(out.q);
        assert!(
            self.robot.within_limits(&q, LIMIT_TOL_RAD),
            "measured q {:?} outside the limits",
            out.q
        );
        assert!(out.qd.iter().all(|v| v.is_finite()), "qd {:?}", out.qd);
        if out.state == protocol::TeleopState::Enabled {
            self.stats.enabled_ticks += 1;
            if let Some(p) = self.last_x_cmd {
                let d = Vector2::from(out.x_cmd) - Vector2::from(p);
                self.stats.max_enabled_step_m = self.stats.max_enabled_step_m.max(d.norm());
            }
        }
        self.last_x_cmd = Some(out.x_cmd);
    }
}

/// Most ticks one input may run (keeps an execution short).
pub const MAX_TICKS: u64 = 6_000;

/// The encoding of a setpoint (valid or not: a non-finite one is written by hand, as a
/// hostile peer would).
#[must_use]
pub fn setpoint_bytes(sp: &Setpoint) -> Vec<u8> {
    match protocol::encode_to_vec(&protocol::Message::Setpoint(*sp)) {
        Ok(b) => b,
        Err(_) => {
            // Version 2 layout: header, varint seq, varint sent_ns, 4 x f64 LE, 2 x bool,
            // varint state, varint session (protocol/tests/wire_format.rs pins it).
            let mut b = vec![
                protocol::PROTOCOL_VERSION,
                protocol::MessageKind::Setpoint.tag(),
            ];
            varint(&mut b, sp.seq);
            varint(&mut b, sp.sent_ns);
            for v in sp.position_m.iter().chain(&sp.velocity_mps) {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.push(u8::from(sp.engaged));
            b.push(u8::from(sp.clutch));
            b.push(sp.master_state as u8);
            varint(&mut b, sp.session);
            b
        }
    }
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(byte);
            return;
        }
        out.push(byte | 0x80);
    }
}

/// The `slave_receive` target: a script of operations read from the input (see
/// `fuzz/README.md`) run through [`SlaveRig`]; every joint target commanded is checked by
/// the watched robot, every output by the rig, and nothing may panic.
pub fn receive_target(data: &[u8]) {
    receive_script(data);
}

/// [`receive_target`]'s run of `data`, and the rig after it (for its counts).
pub fn receive_script(data: &[u8]) -> SlaveRig {
    use crate::bytes::Reader;
    use protocol::TeleopState;
    let mut rig = SlaveRig::new();
    let mut r = Reader::new(data);
    let mut last: Vec<u8> = Vec::new();
    let mut seq: u64 = 0;
    let dt_ns = rig.period_ns;
    while !r.is_empty() && rig.stats.ticks < MAX_TICKS {
        match r.u8() % 8 {
            // Raw bytes.
            0 => {
                let n = usize::from(r.u8());
                last = r.take(n).to_vec();
                let _ = rig.receive(&last);
                rig.tick();
            }
            // A stream of valid-looking setpoints, one per tick: offset from the start in
            // 0.1 mm (so up to 3.2 m: in or out of the workspace), a velocity in mm/s, a
            // send time offset in 0.1 ms (old or in the future), `repeat` ticks of it; of
            // the master's session, or (flag bit 2) of a second master's.
            1 => {
                let flags = r.u8();
                let dx = f64::from(r.i16()) * 1e-4;
                let dy = f64::from(r.i16()) * 1e-4;
                let vx = f64::from(r.i16()) * 1e-3;
                let vy = f64::from(r.i16()) * 1e-3;
                let sent_off_ns = i64::from(r.i16()) * 100_000;
                let repeat = u64::from(r.u8()) * 4 + 1;
                for k in 0..repeat {
                    seq = if flags & 8 != 0 {
                        seq
                    } else {
                        seq.wrapping_add(1)
                    };
                    let t = k as f64 * dt_ns as f64 * 1e-9;
                    let sp = Setpoint {
                        seq,
                        sent_ns: rig.now_unix_ns().wrapping_add_signed(sent_off_ns),
                        position_m: [START_M[0] + dx + vx * t, START_M[1] + dy + vy * t],
                        velocity_mps: [vx, vy],
                        engaged: flags & 1 == 0,
                        clutch: flags & 2 != 0,
                        master_state: TeleopState::ALL
                            [usize::from(flags >> 4) % TeleopState::ALL.len()],
                        session: if flags & 4 != 0 {
                            OTHER_SESSION
                        } else {
                            rig.session
                        },
                    };
                    last = setpoint_bytes(&sp);
                    let _ = rig.receive(&last);
                    rig.tick();
                    if rig.stats.ticks >= MAX_TICKS {
                        break;
                    }
                }
            }
            // A replay of the same bytes (`replayed` in the same session, `ended_session`
            // once the master came back as a new one).
            2 => {
                let _ = rig.receive(&last);
                rig.tick();
            }
            // A bit flip of the last payload.
            3 => {
                let at = usize::from(r.u16());
                let bit = r.u8() % 8;
                if !last.is_empty() {
                    let i = at % last.len();
                    last[i] ^= 1 << bit;
                }
                let _ = rig.receive(&last);
                rig.tick();
            }
            // A truncation of the last payload.
            4 => {
                let n = usize::from(r.u8());
                last.truncate(n % (last.len() + 1));
                let _ = rig.receive(&last);
                rig.tick();
            }
            // Silence for a while.
            5 => {
                let n = u64::from(r.u8()) * 4;
                for _ in 0..n {
                    if rig.stats.ticks >= MAX_TICKS {
                        break;
                    }
                    rig.tick();
                }
            }
            // The operator and the master's liveliness (gone: its session ends; back: a
            // new session).
            6 => {
                let what = r.u8();
                rig.set_master_gone(rig.master_gone() ^ (what & 1 != 0));
                rig.fault_reset = what & 2 != 0;
                rig.disengage = what & 4 != 0;
                rig.tick();
            }
            // An extreme setpoint: any bit pattern for the floats, any seq and send time, of
            // the master's session, the second master's, the master's previous one (ended
            // once it came back) or any session (0 included).
            _ => {
                let mut sp = Setpoint {
                    seq: r.u64(),
                    sent_ns: r.u64(),
                    position_m: [r.f64(), r.f64()],
                    velocity_mps: [r.f64(), r.f64()],
                    engaged: r.bool(),
                    clutch: r.bool(),
                    master_state: r.pick(TeleopState::ALL),
                    session: 0,
                };
                sp.session = match r.u8() % 4 {
                    0 => rig.session,
                    1 => OTHER_SESSION,
                    2 => rig.session.wrapping_sub(1),
                    _ => r.u64(),
                };
                last = setpoint_bytes(&sp);
                let _ = rig.receive(&last);
                rig.tick();
            }
        }
    }
    for _ in 0..50 {
        rig.tick();
    }
    rig
}

/// `slave_gate` frame steps that are not a time step (see [`gate_target`]).
pub mod gate_step {
    /// The UNIX clock steps forward by a `u64` (ns) that follows; the monotonic one does not.
    pub const UNIX_FORWARD: u16 = 0xffff;
    /// The UNIX clock steps back by a `u32` (ns) that follows; the monotonic one does not.
    pub const UNIX_BACK: u16 = 0xfffe;
    /// The master's liveliness token goes away (a loss event if it was there).
    pub const PEER_GONE: u16 = 0xfffd;
    /// The master's token comes back.
    pub const PEER_BACK: u16 = 0xfffc;
    /// The token went away and came back since the last payload (a loss event, alive).
    pub const PEER_BLIP: u16 = 0xfffb;
}

/// The `slave_gate` target: payloads at receive times, with the master's liveliness, read
/// from the input, through the slave's setpoint gate alone; checks what it accepts (a finite,
/// reachable setpoint of the followed session within the staleness bound), that a rejection
/// names the right reason and the session verdicts are [`SessionModel`]'s.
///
/// The input is frames `[step: u16][len: u8][len bytes]`: the step moves both clocks by
/// `step` us (up to 65 ms), or is one of [`gate_step`] (clock steps, the master's token).
pub fn gate_target(data: &[u8]) {
    gate_script(data);
}

/// [`gate_target`]'s run of `data`, and the gate after it (for its counts).
pub fn gate_script(data: &[u8]) -> SetpointGate {
    use crate::bytes::Reader;
    let mut gate = SetpointGate::default();
    let mut r = Reader::new(data);
    let mut unix_ns: u64 = UNIX_OFFSET_NS;
    let mut mono_ns: u64 = MONO0_NS;
    let mut peer = PeerPresence {
        alive: true,
        lost_events: 0,
    };
    while !r.is_empty() {
        match r.u16() {
            gate_step::UNIX_FORWARD => unix_ns = unix_ns.wrapping_add(r.u64()),
            gate_step::UNIX_BACK => unix_ns = unix_ns.wrapping_sub(u64::from(r.u32())),
            gate_step::PEER_GONE => {
                peer.lost_events += u64::from(peer.alive);
                peer.alive = false;
            }
            gate_step::PEER_BACK => peer.alive = true,
            gate_step::PEER_BLIP => {
                peer.lost_events += 1;
                peer.alive = true;
            }
            s => {
                let us = u64::from(s) * 1_000;
                unix_ns = unix_ns.wrapping_add(us);
                mono_ns = mono_ns.saturating_add(us);
            }
        }
        let n = usize::from(r.u8());
        let payload = r.take(n);
        let rx = Reception {
            unix_ns,
            mono_ns,
            peer,
        };
        let _ = gate.admit_checked(payload, &rx);
    }
    gate
}
