//! The slave's control core, free of I/O: setpoint in, a joint target to its [`SlaveRobot`]
//! (the simulated plant or an external robot driver), state out. The control thread calls
//! [`SlaveCore::step`] once per tick; it never allocates.

use control::PlanarRobot;
use control::nalgebra::{Matrix2, SVector, Vector2};
use protocol::{FaultReason, JointVec, Setpoint, SlaveState, Spd2};

use crate::device::{JointTarget, SlaveRobot};
use crate::link::{HoldBook, LinkEvent, LinkMonitor, LinkRule, LinkRuleSettings, LinkRuleStats};
use crate::machine::{
    LinkStatus, TeleopConfig, TeleopInput, TeleopMachine, Transition, TransitionReason,
};
use crate::stats::{LatencyHistogram, RunningMeanMax};
use protocol::TeleopState;

/// What the slave core needs of the station's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlaveParams {
    /// Control rate, Hz.
    pub rate_hz: u32,
    /// The configured HOLD budget, ms.
    pub watchdog_budget_ms: f64,
    /// How far the budget may follow the measured stalls.
    pub link_rule: LinkRuleSettings,
    /// State-machine tolerances.
    pub teleop: TeleopConfig,
    /// Speed of the command while ALIGNING (and of the catch-up after a coast), m/s.
    pub align_speed_mps: f64,
    /// Joint-limit penalty gain of the published manipulability ellipsoid.
    pub me_penalty_kp: f64,
}

/// What the control thread hands to [`SlaveCore::step`] on one tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct SlaveInput {
    /// The newest valid setpoint, if one was ever received.
    pub setpoint: Option<Setpoint>,
    /// Whether `setpoint` arrived since the previous tick.
    pub setpoint_is_new: bool,
    /// Arrival time of `setpoint` on the monotonic clock, s.
    pub arrival_s: f64,
    /// Now on the monotonic clock, s.
    pub now_s: f64,
    /// The master's liveliness token is gone.
    pub master_gone: bool,
    /// A ResetFault command arrived this tick.
    pub fault_reset: bool,
    /// A Disengage command arrived this tick.
    pub disengage: bool,
    /// Largest delivery excess of the setpoints received since the previous tick, s.
    pub delivery_excess_s: f64,
    /// Now, ns since the UNIX epoch (the stamp of a command to an external robot).
    pub now_unix_ns: u64,
    /// How long a playout buffer holds the setpoints back, s (0 without one): `arrival_s` is
    /// then the time the buffer released `setpoint`, and the link rule counts this against
    /// its budget ([`crate::playout`]).
    pub playout_s: f64,
}

impl SlaveInput {
    /// A tick at `t_s` (monotonic s) with `setpoint`, arrived on this tick if `is_new`;
    /// nothing else happened.
    #[must_use]
    pub fn at(t_s: f64, setpoint: Setpoint, is_new: bool) -> Self {
        Self {
            setpoint: Some(setpoint),
            setpoint_is_new: is_new,
            arrival_s: t_s,
            now_s: t_s,
            ..Self::default()
        }
    }
}

/// What one step produced.
#[derive(Debug, Clone, Copy)]
pub struct SlaveOutput {
    /// State after the step.
    pub state: TeleopState,
    /// The transition made, if any.
    pub transition: Option<Transition>,
    /// Commanded end-effector position, m.
    pub x_cmd: [f64; 2],
    /// Measured end-effector position, m.
    pub ee: [f64; 2],
    /// Joint positions, rad.
    pub q: [f64; 2],
    /// Joint rates, rad/s.
    pub qd: [f64; 2],
    /// |commanded - measured|, m.
    pub tracking_error_m: f64,
    /// |setpoint - measured|, m (0 without a setpoint).
    pub alignment_error_m: f64,
    /// The slave's penalised ellipsoid (last valid one).
    pub me: Spd2,
    /// Link status (the link rule's: `ok` while fresh or coasting).
    pub link: LinkStatus,
    /// The setpoint is fresh (not coasting): followed with its velocity feed-forward.
    pub fresh: bool,
    /// HOLD budget in force, s.
    pub budget_s: f64,
}

/// Hold statistics (the summary's `hold` object).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct HoldStats {
    /// Entries, the ones no link fault caused, detection times (flattened into `hold`).
    #[serde(flatten)]
    pub counts: HoldBook,
    /// Largest end-effector distance from the HOLD entry position while holding, m.
    pub drift_m_max: f64,
    /// Largest per-cycle step of the commanded position from entering ALIGNING (after HOLD,
    /// after a re-engage, or at start) until 0.2 s into ENABLED; a jump shows up here, m.
    pub resume_jump_m_max: f64,
}

/// Everything the slave's control thread owns.
pub struct SlaveCore {
    robot: PlanarRobot<2>,
    device: Box<dyn SlaveRobot<2>>,
    machine: TeleopMachine,
    link: LinkMonitor,
    dt_s: f64,
    align_speed_mps: f64,
    me_penalty_kp: f64,
    x_cmd: Vector2<f64>,
    q_des: SVector<f64, 2>,
    q_hold: SVector<f64, 2>,
    hold_x: Vector2<f64>,
    last_me: Spd2,
    resume_until_s: Option<f64>,
    /// Catching up with the setpoint after a coast (rule 5 of [`crate::link`]).
    catching_up: bool,
    /// Re-ALIGN on this tick: a coast ended with the setpoint beyond the alignment tolerance.
    realign: bool,
    /// The robot's link (not the setpoints') is what is not ok on this tick.
    robot_link_down: bool,
    /// The current HOLD was entered because of the robot's link.
    hold_by_robot: bool,
    /// Tracking error while ENABLED.
    pub tracking: RunningMeanMax,
    /// HOLD statistics.
    pub hold: HoldStats,
    /// IK failures (target beyond the joint limits).
    pub ik_failures: u64,
    /// Ticks whose joint-rate feed-forward was scaled down to the rate limits, or zeroed
    /// when not finite (a setpoint velocity the robot cannot follow).
    pub rate_limited: u64,
    /// Last setpoint sequence applied.
    pub last_applied_seq: u64,
    state_seq: u64,
    /// Age of applied setpoints (send -> use), filled by the caller.
    pub age: LatencyHistogram,
    /// Time setpoints wait from arrival to the tick that uses them.
    pub tick_wait: LatencyHistogram,
    /// This slave's session (its incarnation), in every state it sends.
    pub session: u64,
    /// The master session the slave follows (0: none), set by the caller from its session
    /// gate before each [`Self::state_message`].
    pub master_session: u64,
}

/// The slave could not start: bad tolerances, timeout or budget.
pub type CoreError = crate::machine::TeleopConfigError;

fn v2(a: [f64; 2]) -> Vector2<f64> {
    Vector2::new(a[0], a[1])
}

fn spd_of(m: &Matrix2<f64>) -> Option<Spd2> {
    Spd2::new(m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]).ok()
}

impl SlaveCore {
    /// The slave `robot` (its model) on `device`, DISABLED, holding where the device is.
    pub fn new(
        params: &SlaveParams,
        robot: PlanarRobot<2>,
        device: Box<dyn SlaveRobot<2>>,
    ) -> Result<Self, CoreError> {
        let q0 = device.joints().q;
        let machine = TeleopMachine::try_new(params.teleop, TeleopMachine::DEFAULT_LOG_CAPACITY)?;
        let link = LinkMonitor::new(LinkRule::new(
            params.watchdog_budget_ms,
            params.link_rule,
            params.rate_hz,
        )?);
        let me = robot.ellipsoid(&q0, Some(params.me_penalty_kp)).me;
        Ok(Self {
            robot,
            device,
            machine,
            link,
            dt_s: 1.0 / f64::from(params.rate_hz),
            align_speed_mps: params.align_speed_mps,
            me_penalty_kp: params.me_penalty_kp,
            x_cmd: robot.forward(&q0),
            q_des: q0,
            q_hold: q0,
            hold_x: robot.forward(&q0),
            last_me: spd_of(&me).unwrap_or_default(),
            resume_until_s: None,
            catching_up: false,
            realign: false,
            robot_link_down: false,
            hold_by_robot: false,
            tracking: RunningMeanMax::new(),
            hold: HoldStats::default(),
            ik_failures: 0,
            rate_limited: 0,
            last_applied_seq: 0,
            state_seq: 0,
            age: LatencyHistogram::new(),
            tick_wait: LatencyHistogram::new(),
            session: crate::session::SessionIds::from_entropy().next_id(),
            master_session: 0,
        })
    }

    /// Measured end-effector position now, m.
    #[must_use]
    pub fn ee(&self) -> [f64; 2] {
        let x = self.robot.forward(&self.device.joints().q);
        [x.x, x.y]
    }

    /// The state machine (for the transition log at the end).
    #[must_use]
    pub fn machine(&self) -> &TeleopMachine {
        &self.machine
    }

    /// The control period, s.
    #[must_use]
    pub fn period_s(&self) -> f64 {
        self.dt_s
    }

    /// The setpoint link's monitor (budget, noise, statistics).
    #[must_use]
    pub fn link(&self) -> &LinkMonitor {
        &self.link
    }

    /// The robot's link monitor (`None` for the simulated slave).
    #[must_use]
    pub fn robot_link(&self) -> Option<&LinkMonitor> {
        self.device.link()
    }

    /// The link rule's statistics (the summary's `link_rule`).
    #[must_use]
    pub fn link_stats(&self) -> LinkRuleStats {
        *self.link.stats()
    }

    /// Whether a setpoint lies in the slave's reachable workspace.
    #[must_use]
    pub fn reachable(robot: &PlanarRobot<2>, position_m: [f64; 2]) -> bool {
        robot
            .inverse_kinematics(&v2(position_m), &SVector::<f64, 2>::new(0.0, 0.4))
            .is_ok()
    }

    /// Why the slave is in HOLD or FAULT, as the wire enum.
    #[must_use]
    pub fn fault_reason(&self) -> Option<FaultReason> {
        match self.machine.state() {
            TeleopState::Hold => Some(match self.machine.hold_reason() {
                _ if self.hold_by_robot => FaultReason::DeviceLost,
                Some(TransitionReason::LinkLost) => FaultReason::LinkLost,
                _ => FaultReason::StaleSetpoint,
            }),
            TeleopState::Fault => Some(match self.machine.last_fault() {
                Some(TransitionReason::TrackingError) => FaultReason::TrackingError,
                Some(TransitionReason::NonFiniteData) => FaultReason::NonFinite,
                Some(TransitionReason::PeerFault) => FaultReason::PeerFault,
                _ => FaultReason::JointLimit,
            }),
            _ => None,
        }
    }

    /// One control cycle. Never allocates.
    pub fn step(&mut self, t_s: f64, input: &SlaveInput) -> SlaveOutput {
        self.link.set_playout_s(input.playout_s);
        if input.setpoint_is_new {
            if let Some(sp) = &input.setpoint {
                self.link.feed(input.arrival_s, sp.seq, sp.sent_ns);
            }
        }
        self.link
            .note_delivery_excess(input.now_s, input.delivery_excess_s);
        let check = self.link.check(input.now_s);
        self.hold.counts.note_link(&check);
        if let Some(LinkEvent::CoastEnded { .. }) = check.event {
            // Rule 5: no jump after a coast. Within the alignment tolerance, catch up at a
            // bounded speed; beyond it, re-ALIGN. A jump beyond the tracking-fault
            // threshold is no motion the master could have made in a gap: it is followed as
            // without a gap, so that it FAULTs exactly as it would have (a gap never turns
            // a fault into something milder).
            let cfg = self.machine.config();
            let d = input
                .setpoint
                .map_or(0.0, |s| (v2(s.position_m) - self.x_cmd).norm());
            let enabled = self.machine.state() == TeleopState::Enabled;
            self.realign = enabled && d > cfg.align_tolerance_m && d <= cfg.tracking_fault_m;
            self.catching_up = d <= cfg.align_tolerance_m;
        }
        let setpoint_link = check.status.or_lost_if(input.master_gone);
        // The robot's own link, for a robot on the far side of one: the machine looks at the
        // worse of the two, and a robot coasting (no fresh joint state) is not moved on.
        let sensed = self.device.sense(input.now_s);
        let (robot_link, robot_fresh) = match &sensed.link {
            Some(robot_check) => {
                self.hold.counts.note_link(robot_check);
                (robot_check.status, robot_check.fresh)
            }
            None => (LinkStatus::Ok, true),
        };
        let link = setpoint_link.worse(robot_link);
        self.robot_link_down = setpoint_link.is_ok() && !robot_link.is_ok();
        let q = self.device.joints().q;
        let ee = self.robot.forward(&q);
        let sp = input.setpoint;
        let target = sp.map(|s| v2(s.position_m));
        // Aligned means the slave is within tolerance of the setpoint AND the rate-limited
        // command has caught up with it, so the switch to ENABLED (command = setpoint) is no
        // step.
        // (The command catches a master moving slower than `align_speed_mps`.)
        let max_step = self.align_speed_mps * self.dt_s;
        let alignment_error_m = target.map_or(0.0, |x| {
            let lag = (x - self.x_cmd).norm();
            if lag <= max_step {
                (x - ee).norm()
            } else {
                (x - ee)
                    .norm()
                    .max(lag)
                    .max(2.0 * self.machine.config().align_tolerance_m)
            }
        });
        let tracking_error_m = (self.x_cmd - ee).norm();
        let engaged = sp.is_some_and(|s| s.engaged);
        let machine_input = TeleopInput {
            engage: link.is_ok() && engaged,
            disengage: input.disengage || (link.is_ok() && sp.is_some() && !engaged),
            fault_reset: input.fault_reset,
            clutch_pressed: sp.is_some_and(|s| s.clutch),
            link,
            alignment_error_m,
            tracking_error_m,
            limit_violation: false,
            non_finite: sensed.bad_reading || !q.iter().all(|v| v.is_finite()),
            // The master's state is not a fault input of the slave: a master in FAULT sends
            // `engaged = false`, which disengages the slave.
            peer_fault: false,
            realign: std::mem::take(&mut self.realign),
            session_refused: false,
        };
        let before = self.machine.state();
        let mut transition = self.machine.step(t_s, &machine_input);
        let mut state = self.machine.state();
        if let Some(tr) = transition {
            self.on_transition(&tr, q, ee);
        }
        // Command for this state.
        let prev_cmd = self.x_cmd;
        let mut v_ff = Vector2::zeros();
        let mut joint_hold = false;
        match (state, target) {
            // Coasting (no fresh setpoint): the command stays where the last valid setpoint
            // put it, with zero velocity; nothing old moves the slave.
            (TeleopState::Enabled | TeleopState::Aligning, Some(_))
                if !check.fresh || !robot_fresh => {}
            (TeleopState::Enabled, Some(x)) => {
                if !machine_input.clutch_pressed {
                    let v_sp = sp.map_or(Vector2::zeros(), |s| v2(s.velocity_mps));
                    v_ff = v_sp;
                    if self.catching_up {
                        // After a coast: close the gap at most `align_speed` faster than the
                        // master moves, then follow again.
                        let limit = (self.align_speed_mps + v_sp.norm()) * self.dt_s;
                        let d = x - self.x_cmd;
                        let n = d.norm();
                        if n > limit {
                            self.x_cmd += d * (limit / n);
                        } else {
                            self.catching_up = false;
                            self.x_cmd = x;
                        }
                    } else {
                        self.x_cmd = x;
                    }
                }
            }
            (TeleopState::Aligning, Some(x)) => {
                let d = x - self.x_cmd;
                let n = d.norm();
                let step = if n > max_step { d * (max_step / n) } else { d };
                self.x_cmd += step;
                v_ff = step / self.dt_s;
            }
            _ => joint_hold = true,
        }
        if before != state && state == TeleopState::Aligning {
            // Start aligning from where the slave is, not from a stale command.
            self.x_cmd = ee;
        }
        let (q_des, qd_des) = if joint_hold {
            (self.q_hold, SVector::zeros())
        } else {
            match self.robot.inverse_kinematics(&self.x_cmd, &self.q_des) {
                Ok(qd) => {
                    let rates = control::slave::joint_velocity_for(&self.robot, &qd, &v_ff);
                    (qd, self.within_rate_limits(rates))
                }
                Err(_) => {
                    self.ik_failures += 1;
                    (self.q_des, SVector::zeros())
                }
            }
        };
        self.q_des = q_des;
        let events = self.device.command(&JointTarget {
            q: q_des,
            qd: qd_des,
            moving: !joint_hold,
            dt_s: self.dt_s,
            now_unix_ns: input.now_unix_ns,
        });
        let fault = if events.failed {
            Some(TeleopInput {
                non_finite: true,
                ..machine_input
            })
        } else if events.limit_violation {
            Some(TeleopInput {
                limit_violation: true,
                ..machine_input
            })
        } else {
            None
        };
        if let Some(fi) = fault {
            if let Some(tr) = self.machine.step(t_s, &fi) {
                self.on_transition(&tr, self.device.joints().q, ee);
                transition = transition.or(Some(tr));
                state = self.machine.state();
            }
        }
        let joints = self.device.joints();
        let (q, qd) = (joints.q, joints.qd);
        let ee = self.robot.forward(&q);
        // Statistics.
        if state == TeleopState::Enabled {
            self.tracking.record((self.x_cmd - ee).norm());
        }
        if state == TeleopState::Hold {
            self.hold.drift_m_max = self.hold.drift_m_max.max((ee - self.hold_x).norm());
        }
        if let Some(until) = self.resume_until_s {
            if state != TeleopState::Hold {
                let jump = (self.x_cmd - prev_cmd).norm();
                self.hold.resume_jump_m_max = self.hold.resume_jump_m_max.max(jump);
            }
            if state == TeleopState::Enabled && t_s > until {
                self.resume_until_s = None;
            }
        }
        if let Some(s) = spd_of(&self.robot.ellipsoid(&q, Some(self.me_penalty_kp)).me) {
            self.last_me = s;
        }
        SlaveOutput {
            state,
            transition,
            x_cmd: [self.x_cmd.x, self.x_cmd.y],
            ee: [ee.x, ee.y],
            q: [q[0], q[1]],
            qd: [qd[0], qd[1]],
            tracking_error_m: (self.x_cmd - ee).norm(),
            alignment_error_m,
            me: self.last_me,
            link,
            fresh: check.fresh,
            budget_s: check.budget_s,
        }
    }

    /// `rates` within the robot's joint-rate limits: scaled down together (the direction
    /// kept) when one is over its limit, zero when one is not finite. The feed-forward comes
    /// from the setpoint's velocity, which is only the master's word: a finite but absurd
    /// velocity (a buggy or hostile peer) must not become a joint-rate target.
    fn within_rate_limits(&mut self, rates: SVector<f64, 2>) -> SVector<f64, 2> {
        if !rates.iter().all(|v| v.is_finite()) {
            self.rate_limited += 1;
            return SVector::zeros();
        }
        let mut scale = 1.0_f64;
        for i in 0..2 {
            let (r, limit) = (rates[i].abs(), self.robot.qd_max[i]);
            if r > limit {
                scale = scale.min(limit / r);
            }
        }
        if scale < 1.0 {
            self.rate_limited += 1;
        }
        rates * scale
    }

    fn on_transition(&mut self, tr: &Transition, q: SVector<f64, 2>, ee: Vector2<f64>) {
        // Every non-moving state holds the joints where they are now.
        if !tr.to.is_moving() {
            self.q_hold = q;
            self.q_des = self.q_hold;
            self.x_cmd = ee;
        }
        self.hold.counts.note_transition(tr);
        if tr.to == TeleopState::Hold {
            self.hold_x = ee;
            self.hold_by_robot = self.robot_link_down;
        }
        if tr.from == TeleopState::Enabled {
            self.catching_up = false;
        }
        if tr.to == TeleopState::Aligning {
            // Measured until 0.2 s after ENABLED; the end is set once ENABLED is reached.
            self.resume_until_s = Some(f64::INFINITY);
        }
        if tr.to == TeleopState::Enabled && self.resume_until_s.is_some() {
            self.resume_until_s = Some(tr.t_s + 0.2);
        }
    }

    /// The state message for this cycle. Never allocates.
    pub fn state_message(&mut self, out: &SlaveOutput, sent_ns: u64) -> SlaveState {
        self.state_seq += 1;
        SlaveState {
            seq: self.state_seq,
            sent_ns,
            q_rad: JointVec::try_from(out.q).unwrap_or_default(),
            qd_radps: JointVec::try_from(out.qd).unwrap_or_default(),
            ee_position_m: out.ee,
            manipulability: out.me,
            state: out.state,
            last_applied_setpoint_seq: self.last_applied_seq,
            fault: self.fault_reason(),
            session: self.session,
            master_session: self.master_session,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pair::{SLAVE_START_M, slave_params as params};

    fn paper_slave_with(params: &SlaveParams) -> SlaveCore {
        crate::pair::paper_slave(params, SLAVE_START_M).unwrap()
    }

    fn paper_slave() -> SlaveCore {
        paper_slave_with(&params(1000))
    }

    fn sp(seq: u64, x: [f64; 2]) -> Setpoint {
        Setpoint {
            seq,
            sent_ns: 0,
            position_m: x,
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: protocol::TeleopState::Enabled,
            session: 1,
        }
    }

    /// Runs the core for `n` ticks at 1 kHz with a setpoint at `x` (fresh every tick when
    /// `fresh`), starting at tick `k0`.
    fn run(core: &mut SlaveCore, k0: usize, n: usize, x: [f64; 2], fresh: bool) -> SlaveOutput {
        let mut out = None;
        for k in k0..k0 + n {
            let t = k as f64 * 1e-3;
            out = Some(core.step(t, &SlaveInput::at(t, sp(k as u64 + 1, x), fresh)));
        }
        out.unwrap()
    }

    #[test]
    fn aligns_slowly_then_follows_then_holds_without_drift() {
        let mut core = paper_slave();
        // 5 cm away: about 1 s of aligning at 5 cm/s.
        let target = [0.48, -0.30];
        let out = run(&mut core, 0, 500, target, true);
        assert_eq!(out.state, TeleopState::Aligning);
        let out = run(&mut core, 500, 1000, target, true);
        assert_eq!(out.state, TeleopState::Enabled);
        assert!(out.tracking_error_m < 1e-3);
        // Setpoints stop: HOLD within the budget, and no drift.
        let out = run(&mut core, 1500, 100, target, false);
        assert_eq!(out.state, TeleopState::Hold);
        assert_eq!(core.hold.counts.entries, 1);
        assert!(core.hold.counts.detect_ms_max <= 20.0, "{:?}", core.hold);
        assert!(core.hold.drift_m_max < 1e-4, "{:?}", core.hold);
        // They come back: ALIGNING then ENABLED, no jump.
        let out = run(&mut core, 1600, 500, target, true);
        assert_eq!(out.state, TeleopState::Enabled);
        assert!(core.hold.resume_jump_m_max < 1e-3, "{:?}", core.hold);
    }

    #[test]
    fn unreachable_setpoints_are_detected() {
        let robot = control::paper::slave();
        assert!(SlaveCore::reachable(&robot, [0.48, -0.35]));
        assert!(!SlaveCore::reachable(&robot, [5.0, 0.0]));
        assert!(!SlaveCore::reachable(&robot, [0.0, 0.0]));
    }

    #[test]
    fn w_path_is_inside_the_slave_workspace() {
        let robot = control::paper::slave();
        for p in [
            [0.41, 0.12],
            [0.465, -0.18],
            [0.52, 0.0],
            [0.575, -0.18],
            [0.63, 0.12],
        ] {
            assert!(SlaveCore::reachable(&robot, p), "{p:?}");
        }
    }

    /// One tick at 1 kHz: tick `k`, setpoint `seq` at `x` arriving at this tick if `new`
    /// (stamped by the master `sent_ms` ms into the run).
    fn tick(
        core: &mut SlaveCore,
        k: usize,
        seq: u64,
        x: [f64; 2],
        new: bool,
        sent_ms: f64,
    ) -> SlaveOutput {
        let t = k as f64 * 1e-3;
        let setpoint = Setpoint {
            sent_ns: (sent_ms * 1e6) as u64,
            ..sp(seq, x)
        };
        core.step(t, &SlaveInput::at(t, setpoint, new))
    }

    /// Enabled and settled at `x` after `k` ticks; returns the next tick and sequence number.
    fn enabled_at(core: &mut SlaveCore, x: [f64; 2]) -> (usize, u64) {
        for k in 0..2000 {
            tick(core, k, k as u64 + 1, x, true, k as f64);
        }
        assert_eq!(core.machine().state(), TeleopState::Enabled);
        (2000, 2001)
    }

    /// A 15 ms gap (the master's host stalled) is coasted: no HOLD, no transition, the
    /// command does not move while coasting, and no jump when the setpoints come back.
    #[test]
    fn a_brief_gap_is_coasted_without_hold_or_motion() {
        let mut core = paper_slave();
        let x = [0.48, -0.30];
        let (k0, seq) = enabled_at(&mut core, x);
        let transitions = core.machine().total_transitions();
        let mut cmds = Vec::new();
        for k in k0..k0 + 15 {
            let out = tick(&mut core, k, seq - 1, x, false, (k0 - 1) as f64);
            assert_eq!(out.state, TeleopState::Enabled);
            cmds.push(out.x_cmd);
        }
        assert!(
            cmds.windows(2).all(|w| w[0] == w[1]),
            "command moved while coasting"
        );
        // Back: the next setpoint in sequence, 0.2 mm on (the master moved a little).
        let x2 = [x[0] + 2e-4, x[1]];
        let mut jump: f64 = 0.0;
        let mut prev = cmds[cmds.len() - 1];
        for (i, k) in (k0 + 15..k0 + 400).enumerate() {
            let out = tick(&mut core, k, seq + i as u64, x2, true, k as f64);
            jump = jump.max(v2(out.x_cmd).metric_distance(&v2(prev)));
            prev = out.x_cmd;
            assert_eq!(out.state, TeleopState::Enabled);
        }
        assert_eq!(core.machine().total_transitions(), transitions);
        assert_eq!(core.hold.counts.entries, 0);
        assert_eq!(core.link_stats().gaps_coasted, 1);
        // Caught up at no more than align speed per tick (0.05 mm at 5 cm/s, 1 kHz).
        assert!(jump <= 0.05e-3 + 1e-12, "step {jump}");
        assert!(v2(prev).metric_distance(&v2(x2)) < 1e-12);
    }

    /// A coast that ends with the master 5 mm away (beyond the 2 mm tolerance) re-ALIGNs.
    #[test]
    fn a_gap_ending_far_away_realigns() {
        let mut core = paper_slave();
        let x = [0.48, -0.30];
        let (k0, seq) = enabled_at(&mut core, x);
        for k in k0..k0 + 10 {
            tick(&mut core, k, seq - 1, x, false, (k0 - 1) as f64);
        }
        let far = [x[0] + 5e-3, x[1]];
        let out = tick(&mut core, k0 + 10, seq, far, true, (k0 + 10) as f64);
        let t = out.transition.unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (
                TeleopState::Enabled,
                TeleopState::Aligning,
                TransitionReason::GapRealign
            )
        );
        let mut k = k0 + 11;
        let mut s = seq + 1;
        while core.machine().state() != TeleopState::Enabled && k < k0 + 3000 {
            tick(&mut core, k, s, far, true, k as f64);
            k += 1;
            s += 1;
        }
        assert_eq!(core.machine().state(), TeleopState::Enabled);
        assert!(core.hold.resume_jump_m_max < 1e-3, "{:?}", core.hold);
    }

    /// A HOLD that the master's stall caused (nothing lost: the next setpoint is the next in
    /// sequence, stamped after the stall) counts as one without a link fault; a HOLD after
    /// lost setpoints does not.
    #[test]
    fn holds_are_classified_by_the_setpoint_that_ends_them() {
        let params = SlaveParams {
            link_rule: LinkRuleSettings {
                adaptive: false,
                ..LinkRuleSettings::default()
            },
            ..params(1000)
        };
        let mut core = paper_slave_with(&params);
        let x = [0.48, -0.30];
        let (k0, seq) = enabled_at(&mut core, x);
        // The master stalls 40 ms.
        for k in k0..k0 + 40 {
            tick(&mut core, k, seq - 1, x, false, (k0 - 1) as f64);
        }
        assert_eq!(core.machine().state(), TeleopState::Hold);
        let mut k = k0 + 40;
        let mut s = seq;
        for _ in 0..1000 {
            tick(&mut core, k, s, x, true, k as f64);
            k += 1;
            s += 1;
        }
        assert_eq!(core.machine().state(), TeleopState::Enabled);
        assert_eq!(
            (
                core.hold.counts.entries,
                core.hold.counts.entries_without_link_fault
            ),
            (1, 1)
        );
        // 40 ms of lost setpoints: the next one comes 40 numbers later.
        for kk in k..k + 40 {
            tick(&mut core, kk, s - 1, x, false, (k - 1) as f64);
        }
        let k = k + 40;
        for i in 0..100 {
            tick(&mut core, k + i, s + 40 + i as u64, x, true, (k + i) as f64);
        }
        assert_eq!(
            (
                core.hold.counts.entries,
                core.hold.counts.entries_without_link_fault
            ),
            (2, 1)
        );
        assert!(
            core.hold
                .counts
                .detect_over_budget_ms_max
                .is_some_and(|m| m <= 0.0),
            "{:?}",
            core.hold
        );
    }

    /// A coast that ends with a setpoint 6 cm away (beyond the 5 cm tracking-fault threshold:
    /// a device glitch, not motion) FAULTs as it would without the gap.
    #[test]
    fn a_glitch_after_a_gap_still_faults() {
        let mut core = paper_slave();
        let x = [0.48, -0.30];
        let (k0, seq) = enabled_at(&mut core, x);
        for k in k0..k0 + 10 {
            tick(&mut core, k, seq - 1, x, false, (k0 - 1) as f64);
        }
        let glitch = [x[0] + 0.06, x[1]];
        let mut faulted = false;
        for i in 0..50 {
            let k = k0 + 10 + i;
            let out = tick(&mut core, k, seq + i as u64, glitch, true, k as f64);
            assert_ne!(out.state, TeleopState::Aligning);
            faulted |= out.state == TeleopState::Fault;
        }
        assert!(faulted);
        assert_eq!(
            core.machine().last_fault(),
            Some(TransitionReason::TrackingError)
        );
    }
}
