//! The slave's receive path without a network: the setpoint gate of `slave-station`
//! (`decode_as::<Setpoint>`, then [`teleop::gate::SetpointGate`], the one the station uses),
//! the playout buffer and [`SlaveCore`] on the simulated slave, wired as
//! `slave-station/src/step.rs` wires them, with a device that checks every joint target the
//! core commands.

use std::collections::HashSet;
use std::sync::{Arc, Mutex};

use control::PlanarRobot;
use control::nalgebra::{SVector, Vector2};
use protocol::{Setpoint, decode_as};
use teleop::device::{JointTarget, Joints, RobotEvents, SimSlaveRobot, SlaveRobot};
use teleop::gate::{self, RejectReason};
use teleop::playout::{Playout, PlayoutSettings, Stamp};
use teleop::slave::{SlaveCore, SlaveInput, SlaveOutput};

/// The slave station's setpoint gate: decoding, then [`gate::SetpointGate`].
pub struct SetpointGate {
    robot: PlanarRobot<2>,
    inner: gate::SetpointGate,
    max_extra_ns: i128,
}

impl Default for SetpointGate {
    fn default() -> Self {
        let robot = control::paper::slave();
        Self {
            robot,
            inner: gate::SetpointGate::new(robot),
            max_extra_ns: gate::SETPOINT_MAX_EXTRA_DELAY.as_nanos() as i128,
        }
    }
}

impl SetpointGate {
    /// A payload received at `unix_ns`: the setpoint and its delivery excess, or why not.
    pub fn admit(&mut self, bytes: &[u8], unix_ns: u64) -> Result<(Setpoint, i128), RejectReason> {
        let sp = decode_as::<Setpoint>(bytes).map_err(|e| RejectReason::of(&e))?;
        let excess = self.inner.admit(&sp, unix_ns)?;
        Ok((sp, excess))
    }

    /// [`Self::admit`] and the invariants of its answer.
    pub fn admit_checked(
        &mut self,
        bytes: &[u8],
        unix_ns: u64,
    ) -> Result<(Setpoint, i128), RejectReason> {
        let verdict = self.admit(bytes, unix_ns);
        let decoded = decode_as::<Setpoint>(bytes);
        match (&verdict, &decoded) {
            (Ok((sp, excess)), Ok(d)) => {
                assert_eq!(sp, d);
                check_reachable(&self.robot, sp.position_m);
                assert!(sp.velocity_mps.iter().all(|v| v.is_finite()));
                assert!(*excess <= self.max_extra_ns, "excess {excess} accepted");
            }
            (Err(RejectReason::OutOfWorkspace), Ok(d)) => {
                assert!(!SlaveCore::reachable(&self.robot, d.position_m));
            }
            (Err(RejectReason::Stale | RejectReason::FutureStamped), Ok(d)) => {
                assert!(SlaveCore::reachable(&self.robot, d.position_m));
            }
            (Err(r), Err(e)) => assert_eq!(*r, RejectReason::of(e)),
            (v, d) => panic!("gate {v:?} for decode {d:?}"),
        }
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
    applied: HashSet<(u64, u64)>,
    tick: u64,
    period_ns: u64,
    last_x_cmd: Option<[f64; 2]>,
    /// The master's liveliness token is gone.
    pub master_gone: bool,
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

    /// A payload arrives now (between two ticks).
    pub fn receive(&mut self, bytes: &[u8]) -> Result<(), RejectReason> {
        self.stats.offered += 1;
        let unix_ns = self.now_unix_ns();
        match self.gate.admit_checked(bytes, unix_ns) {
            Ok((sp, excess)) => {
                self.stats.accepted += 1;
                let excess = u64::try_from(excess.max(0)).unwrap_or(u64::MAX);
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
                self.applied.insert((r.seq, r.value.sent_ns)),
                "setpoint seq {} sent {} released twice",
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
            // Version 1 layout: header, varint seq, varint sent_ns, 4 x f64 LE, 2 x bool,
            // varint state (protocol/tests/wire_format.rs pins it).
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
            // send time offset in 0.1 ms (old or in the future), `repeat` ticks of it.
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
                    };
                    last = setpoint_bytes(&sp);
                    let _ = rig.receive(&last);
                    rig.tick();
                    if rig.stats.ticks >= MAX_TICKS {
                        break;
                    }
                }
            }
            // A replay of the same bytes.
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
            // The operator and the master's liveliness.
            6 => {
                let what = r.u8();
                rig.master_gone ^= what & 1 != 0;
                rig.fault_reset = what & 2 != 0;
                rig.disengage = what & 4 != 0;
                rig.tick();
            }
            // An extreme setpoint: any bit pattern for the floats, any seq and send time.
            _ => {
                let sp = Setpoint {
                    seq: r.u64(),
                    sent_ns: r.u64(),
                    position_m: [r.f64(), r.f64()],
                    velocity_mps: [r.f64(), r.f64()],
                    engaged: r.bool(),
                    clutch: r.bool(),
                    master_state: r.pick(TeleopState::ALL),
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
}

/// The `slave_gate` target: payloads at receive times read from the input, through the
/// slave's setpoint gate alone; checks what it accepts (a finite, reachable setpoint within
/// the staleness bound) and that a rejection names the right reason.
pub fn gate_target(data: &[u8]) {
    use crate::bytes::Reader;
    let mut gate = SetpointGate::default();
    let mut r = Reader::new(data);
    let mut now_ns: u64 = UNIX_OFFSET_NS;
    while !r.is_empty() {
        // Time moves by up to 65 ms, or jumps (clock steps) either way.
        let step = r.u16();
        now_ns = match step {
            0xffff => now_ns.wrapping_add(r.u64()),
            0xfffe => now_ns.wrapping_sub(u64::from(r.u32())),
            s => now_ns.wrapping_add(u64::from(s) * 1_000),
        };
        let n = usize::from(r.u8());
        let payload = r.take(n);
        let _ = gate.admit_checked(payload, now_ns);
    }
}
