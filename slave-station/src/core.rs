//! The slave's control step, free of I/O: setpoint in, joint torques into the simulated plant,
//! state out. The control thread calls [`SlaveCore::step`] once per tick; it never allocates.

use control::nalgebra::{Matrix2, SVector, Vector2};
use control::{JointPd, PlanarRobot, TorquePlant};
use protocol::{FaultReason, JointVec, Setpoint, SlaveState, Spd2};
use station_runtime::stats::{LatencyHistogram, RunningMeanMax};
use station_runtime::teleop::{
    LinkStatus, TeleopConfig, TeleopInput, TeleopMachine, TeleopState, Transition,
    TransitionReason, Watchdog, WatchdogEvent,
};

use crate::config::SlaveConfig;

/// What the control thread hands to [`SlaveCore::step`] on one tick.
#[derive(Debug, Clone, Copy)]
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
    /// Watchdog link status.
    pub link: LinkStatus,
}

/// Hold statistics (the summary's `hold` object).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct HoldStats {
    /// Times HOLD was entered.
    pub entries: u64,
    /// Longest time from the last valid setpoint to HOLD, ms.
    pub detect_ms_max: f64,
    /// Largest end-effector distance from the HOLD entry position while holding, m.
    pub drift_m_max: f64,
    /// Largest per-cycle step of the commanded position from entering ALIGNING (after HOLD,
    /// after a re-engage, or at start) until 0.2 s into ENABLED; a jump shows up here, m.
    pub resume_jump_m_max: f64,
}

/// Everything the slave's control thread owns.
pub struct SlaveCore {
    robot: PlanarRobot<2>,
    plant: TorquePlant<2>,
    pd: JointPd<2>,
    machine: TeleopMachine,
    watchdog: Watchdog,
    dt_s: f64,
    align_speed_mps: f64,
    me_penalty_kp: f64,
    x_cmd: Vector2<f64>,
    q_des: SVector<f64, 2>,
    q_hold: SVector<f64, 2>,
    hold_x: Vector2<f64>,
    last_me: Spd2,
    resume_until_s: Option<f64>,
    stale_detect_s: Option<f64>,
    /// Tracking error while ENABLED.
    pub tracking: RunningMeanMax,
    /// HOLD statistics.
    pub hold: HoldStats,
    /// IK failures (target beyond the joint limits).
    pub ik_failures: u64,
    /// Last setpoint sequence applied.
    pub last_applied_seq: u64,
    state_seq: u64,
    /// Age of applied setpoints (send -> use), filled by the caller.
    pub age: LatencyHistogram,
    /// Time setpoints wait from arrival to the tick that uses them.
    pub tick_wait: LatencyHistogram,
}

/// The station could not start its simulated slave.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// The initial end-effector position is outside the workspace.
    #[error("initial_ee_m: {0}")]
    InitialPose(#[from] control::IkError),
    /// Bad tolerances or timeout.
    #[error(transparent)]
    Teleop(#[from] station_runtime::teleop::TeleopConfigError),
}

fn v2(a: [f64; 2]) -> Vector2<f64> {
    Vector2::new(a[0], a[1])
}

fn spd_of(m: &Matrix2<f64>) -> Option<Spd2> {
    Spd2::new(m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]).ok()
}

impl SlaveCore {
    /// A slave at rest at `config.initial_ee_m`, DISABLED.
    pub fn new(config: &SlaveConfig) -> Result<Self, CoreError> {
        let robot = control::paper::slave();
        let x0 = v2(config.initial_ee_m);
        let seed = SVector::<f64, 2>::new(0.0, 0.4);
        let q0 = robot.inverse_kinematics(&x0, &seed)?;
        let plant = TorquePlant::new(robot, q0, config.plant_substeps as usize);
        let pd = JointPd {
            kp: SVector::from(config.pd_kp_nm_per_rad),
            kd: SVector::from(config.pd_kd_nms_per_rad),
        };
        let teleop: TeleopConfig = config.teleop;
        let machine = TeleopMachine::try_new(teleop, TeleopMachine::DEFAULT_LOG_CAPACITY)?;
        let watchdog = Watchdog::new(config.watchdog_timeout_s())?;
        let me = robot.ellipsoid(&q0, Some(config.me_penalty_kp)).me;
        Ok(Self {
            robot,
            plant,
            pd,
            machine,
            watchdog,
            dt_s: 1.0 / f64::from(config.rate_hz),
            align_speed_mps: config.align_speed_mps,
            me_penalty_kp: config.me_penalty_kp,
            x_cmd: robot.forward(&q0),
            q_des: q0,
            q_hold: q0,
            hold_x: robot.forward(&q0),
            last_me: spd_of(&me).unwrap_or_default(),
            resume_until_s: None,
            stale_detect_s: None,
            tracking: RunningMeanMax::new(),
            hold: HoldStats::default(),
            ik_failures: 0,
            last_applied_seq: 0,
            state_seq: 0,
            age: LatencyHistogram::new(),
            tick_wait: LatencyHistogram::new(),
        })
    }

    /// Measured end-effector position now, m.
    #[must_use]
    pub fn ee(&self) -> [f64; 2] {
        let x = self.robot.forward(&self.plant.state.q);
        [x.x, x.y]
    }

    /// The state machine (for the transition log at the end).
    #[must_use]
    pub fn machine(&self) -> &TeleopMachine {
        &self.machine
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
        if input.setpoint_is_new {
            self.watchdog.feed(input.arrival_s);
        }
        let check = self.watchdog.check(input.now_s);
        if let Some(WatchdogEvent::WentStale { detect_latency_s }) = check.event {
            self.stale_detect_s = Some(detect_latency_s);
        }
        let link = match check.status {
            LinkStatus::Ok => LinkStatus::Ok,
            _ if input.master_gone => LinkStatus::Lost,
            other => other,
        };
        let q = self.plant.state.q;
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
            non_finite: !q.iter().all(|v| v.is_finite()),
            // The master's state is not a fault input of the slave: a master in FAULT sends
            // `engaged = false`, which disengages the slave.
            peer_fault: false,
        };
        let before = self.machine.state();
        let mut transition = self.machine.step(t_s, &machine_input);
        let mut state = self.machine.state();
        if let Some(tr) = transition {
            self.on_transition(&tr, ee);
        }
        // Command for this state.
        let prev_cmd = self.x_cmd;
        let mut v_ff = Vector2::zeros();
        let mut joint_hold = false;
        match (state, target) {
            (TeleopState::Enabled, Some(x)) => {
                if !machine_input.clutch_pressed {
                    self.x_cmd = x;
                    v_ff = sp.map_or(Vector2::zeros(), |s| v2(s.velocity_mps));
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
                    (qd, rates)
                }
                Err(_) => {
                    self.ik_failures += 1;
                    (self.q_des, SVector::zeros())
                }
            }
        };
        self.q_des = q_des;
        let tau = self
            .pd
            .torque(&self.plant.state.q, &self.plant.state.qd, &q_des, &qd_des);
        let stepped = self.plant.step(&tau, &Vector2::zeros(), self.dt_s);
        let fault = match stepped {
            Ok(ev) if ev.stop_engaged || ev.velocity_clamped => Some(TeleopInput {
                limit_violation: true,
                ..machine_input
            }),
            Ok(_) => None,
            Err(_) => Some(TeleopInput {
                non_finite: true,
                ..machine_input
            }),
        };
        if let Some(fi) = fault {
            if let Some(tr) = self.machine.step(t_s, &fi) {
                self.on_transition(&tr, ee);
                transition = transition.or(Some(tr));
                state = self.machine.state();
            }
        }
        let q = self.plant.state.q;
        let qd = self.plant.state.qd;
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
        }
    }

    fn on_transition(&mut self, tr: &Transition, ee: Vector2<f64>) {
        // Every non-moving state holds the joints where they are now.
        if !tr.to.is_moving() {
            self.q_hold = self.plant.state.q;
            self.q_des = self.q_hold;
            self.x_cmd = ee;
        }
        if tr.to == TeleopState::Hold {
            self.hold.entries += 1;
            self.hold_x = ee;
            let detect_ms = self.stale_detect_s.take().unwrap_or(0.0) * 1e3;
            self.hold.detect_ms_max = self.hold.detect_ms_max.max(detect_ms);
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
            state: out.state.to_wire(),
            last_applied_setpoint_seq: self.last_applied_seq,
            fault: self.fault_reason(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sp(seq: u64, x: [f64; 2]) -> Setpoint {
        Setpoint {
            seq,
            sent_ns: 0,
            position_m: x,
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: protocol::TeleopState::Enabled,
        }
    }

    /// Runs the core for `n` ticks at 1 kHz with a setpoint at `x` (fresh every tick when
    /// `fresh`), starting at tick `k0`.
    fn run(core: &mut SlaveCore, k0: usize, n: usize, x: [f64; 2], fresh: bool) -> SlaveOutput {
        let mut out = None;
        for k in k0..k0 + n {
            let t = k as f64 * 1e-3;
            let input = SlaveInput {
                setpoint: Some(sp(k as u64 + 1, x)),
                setpoint_is_new: fresh,
                arrival_s: t,
                now_s: t,
                master_gone: false,
                fault_reset: false,
                disengage: false,
            };
            out = Some(core.step(t, &input));
        }
        out.unwrap()
    }

    #[test]
    fn aligns_slowly_then_follows_then_holds_without_drift() {
        let config = SlaveConfig::default();
        let mut core = SlaveCore::new(&config).unwrap();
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
        assert_eq!(core.hold.entries, 1);
        assert!(core.hold.detect_ms_max <= 20.0, "{:?}", core.hold);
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
}
