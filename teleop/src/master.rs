//! The master's control core, free of I/O: slave state in, master torques (to its
//! [`MasterDevice`]) and the setpoint out. Generic over the master's joint count (4 for the
//! redundant master, 2 for "rehab"). The control thread calls [`MasterCore::step`] once per
//! tick; it never allocates.
//!
//! A slave that reports FAULT (in a fresh `SlaveState`) is the state machine's `peer_fault`:
//! the master leaves ALIGNING/ENABLED/HOLD for FAULT (`peer_fault`), latched until a reset
//! and the slave no longer reporting FAULT. One operator `ResetFault` reaches both stations at
//! about the same time, so the master's newest slave state may still say FAULT when the reset
//! arrives: a reset received in FAULT is therefore offered to the state machine on every tick
//! for [`RESET_WINDOW_S`] (refused while the slave still reports FAULT), then dropped.

use control::nalgebra::{Matrix2, SVector, Vector2};
use control::{MasterController, MasterGains, Registration};
use protocol::NullSpaceLaw;
use protocol::{JointVec, Setpoint, SlaveState};

use crate::device::{MasterActuation, MasterDevice};
use crate::link::{HoldBook, LinkMonitor, LinkRule, LinkRuleSettings};
use crate::machine::{Clutch, LinkStatus, TeleopConfig, TeleopInput, TeleopMachine, Transition};
use crate::session::{MasterSession, SessionEvent, SessionIds};
use crate::stats::RunningMeanMax;
use protocol::TeleopState;

/// How long a `ResetFault` received in FAULT stays pending, waiting for the slave (which got
/// the same command) to report that it left FAULT, s.
pub const RESET_WINDOW_S: f64 = 0.25;

/// What the master core needs of the station's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MasterParams {
    /// Control rate, Hz.
    pub rate_hz: u32,
    /// The configured HOLD budget, ms.
    pub watchdog_budget_ms: f64,
    /// How far the budget may follow the measured stalls.
    pub link_rule: LinkRuleSettings,
    /// State-machine tolerances.
    pub teleop: TeleopConfig,
    /// Engage at start.
    pub auto_engage: bool,
    /// Master-to-task registration.
    pub registration: Registration,
    /// The null-space law at start.
    pub law: NullSpaceLaw,
}

/// What the control thread hands to [`MasterCore::step`].
#[derive(Debug, Clone, Copy, Default)]
pub struct MasterInput {
    /// Newest valid slave state, if any.
    pub slave: Option<SlaveState>,
    /// It arrived since the previous tick.
    pub slave_is_new: bool,
    /// Its arrival time, monotonic s.
    pub slave_arrival_s: f64,
    /// Largest delivery excess of the slave states received since the previous tick, s.
    pub slave_delivery_excess_s: f64,
    /// Now, monotonic s.
    pub now_s: f64,
    /// The slave's liveliness token is gone.
    pub slave_gone: bool,
    /// Operator commands that arrived this tick.
    pub engage: bool,
    /// Disengage command.
    pub disengage: bool,
    /// Clutch press command.
    pub clutch_press: bool,
    /// Clutch release command.
    pub clutch_release: bool,
    /// Fault reset command.
    pub fault_reset: bool,
    /// Null-space mode change command.
    pub set_mode: Option<NullSpaceLaw>,
}

/// What one step produced (plain data, for the outbox and the recorder).
#[derive(Debug, Clone, Copy)]
pub struct MasterStep {
    /// State after the step.
    pub state: TeleopState,
    /// Transition made, if any.
    pub transition: Option<Transition>,
    /// The setpoint to send.
    pub setpoint: Setpoint,
    /// Joint torques commanded, N m.
    pub tau: JointVec,
    /// Joint positions, rad.
    pub q: JointVec,
    /// Joint rates, rad/s.
    pub qd: JointVec,
    /// End-effector, master frame, m.
    pub ee: [f64; 2],
    /// Operator reference, task frame, m.
    pub x_ref: [f64; 2],
    /// Hand force, master frame, N.
    pub f_h: [f64; 2],
    /// TMI (when the slave ME was fresh and both ellipsoids regular).
    pub nu: Option<f64>,
    /// Yoshikawa index of the (penalised) master.
    pub mu: f64,
    /// Teleoperation-ellipsoid area.
    pub teleop_area: Option<f64>,
    /// The null-space objective acted (false: held still by damping).
    pub null_objective_active: bool,
    /// The slave ME was stale, so the null space was held still.
    pub slave_me_stale: bool,
    /// Slave-state link status.
    pub link: LinkStatus,
    /// Device link status (always ok in simulation).
    pub device_link: LinkStatus,
    /// The null-space law in use after this step.
    pub null_space_mode: NullSpaceLaw,
    /// The (fresh) slave state reports FAULT.
    pub peer_fault: bool,
    /// What the slave's report of the followed master session changed this step.
    pub session_event: Option<SessionEvent>,
}

/// Running statistics for the summary.
#[derive(Debug, Clone, Copy, Default)]
pub struct MasterStats {
    /// HOLD statistics (the summary's `hold` object).
    pub hold: HoldBook,
    /// Ticks with a stale slave ME while engaged (null space held).
    pub me_stale_ticks: u64,
    /// TMI while enabled.
    pub nu: RunningMeanMax,
    /// Teleoperation-ellipsoid area while enabled.
    pub teleop_area: RunningMeanMax,
    /// Operator work `int F_h . xd dt`, J.
    pub work_j: f64,
    /// Controller errors (singularity, non-finite state).
    pub control_errors: u64,
    /// Mode-change commands that do not apply (rehab has no null space).
    pub ignored_mode_changes: u64,
    /// Mode-change commands applied (including ones to the mode already in use).
    pub mode_changes: u64,
    /// Reset commands that expired while the slave still reported FAULT.
    pub refused_resets: u64,
}

/// Everything the master's control thread owns.
pub struct MasterCore<const N: usize> {
    controller: MasterController<N>,
    device: Box<dyn MasterDevice<N>>,
    machine: TeleopMachine,
    link: LinkMonitor,
    clutch: Clutch<2>,
    registration: Registration,
    dt_s: f64,
    seq: u64,
    want_engaged: bool,
    clutch_pressed: bool,
    reset_pending_until_s: Option<f64>,
    q: SVector<f64, N>,
    qd: SVector<f64, N>,
    /// Statistics.
    pub stats: MasterStats,
    session: MasterSession,
}

/// The master could not start: bad tolerances, timeout or budget.
pub type CoreError = crate::machine::TeleopConfigError;

fn jv<const N: usize>(v: &SVector<f64, N>) -> JointVec {
    JointVec::from_slice(v.as_slice()).unwrap_or_default()
}

impl<const N: usize> MasterCore<N> {
    /// A master on `device`, DISABLED (engaging at once with `auto_engage`).
    pub fn new(
        params: &MasterParams,
        robot: control::PlanarRobot<N>,
        device: Box<dyn MasterDevice<N>>,
    ) -> Result<Self, CoreError> {
        let registration = params.registration;
        let controller =
            MasterController::new(robot, MasterGains::paper(), registration, params.law);
        let rule = LinkRule::new(params.watchdog_budget_ms, params.link_rule, params.rate_hz)?;
        let joints = device.joints();
        Ok(Self {
            controller,
            device,
            machine: TeleopMachine::try_new(params.teleop, TeleopMachine::DEFAULT_LOG_CAPACITY)?,
            link: LinkMonitor::new(rule),
            clutch: Clutch::new(),
            registration,
            dt_s: 1.0 / f64::from(params.rate_hz),
            seq: 0,
            want_engaged: params.auto_engage,
            clutch_pressed: false,
            reset_pending_until_s: None,
            q: joints.q,
            qd: joints.qd,
            stats: MasterStats::default(),
            session: MasterSession::new(SessionIds::from_entropy()),
        })
    }

    /// The same core, drawing its session ids from `ids` (reproducible runs, tests).
    #[must_use]
    pub fn with_session_ids(mut self, ids: SessionIds) -> Self {
        self.session = MasterSession::new(ids);
        self
    }

    /// This master's session, and what the slave says of it.
    #[must_use]
    pub fn session(&self) -> &MasterSession {
        &self.session
    }

    /// The state machine.
    #[must_use]
    pub fn machine(&self) -> &TeleopMachine {
        &self.machine
    }

    /// The slave-state link's monitor.
    #[must_use]
    pub fn link(&self) -> &LinkMonitor {
        &self.link
    }

    /// The device's link monitor (`None` for the simulated device).
    #[must_use]
    pub fn device_link(&self) -> Option<&LinkMonitor> {
        self.device.link()
    }

    /// The device's name: `sim` or `external`.
    #[must_use]
    pub fn device_kind(&self) -> &'static str {
        self.device.kind()
    }

    /// The link worth reporting: the slave link, or the device link when that one is the
    /// noisier (its budget is the larger).
    #[must_use]
    pub fn reported_link(&self) -> &LinkMonitor {
        match self.device_link() {
            Some(d) if d.budget_s() > self.link.budget_s() => d,
            _ => &self.link,
        }
    }

    /// The null-space law in use.
    #[must_use]
    pub fn null_space_mode(&self) -> NullSpaceLaw {
        self.controller.mode
    }

    /// Operator distance travelled along the path, m.
    #[must_use]
    pub fn travelled_m(&self) -> f64 {
        self.device.travelled_m()
    }

    /// One control cycle. Never allocates.
    #[allow(clippy::too_many_lines)]
    pub fn step(&mut self, t_s: f64, input: &MasterInput, sent_ns: u64) -> MasterStep {
        // Commands.
        if input.engage {
            self.want_engaged = true;
        }
        if input.disengage {
            self.want_engaged = false;
        }
        if input.clutch_press {
            self.clutch_pressed = true;
        }
        if input.clutch_release {
            self.clutch_pressed = false;
        }
        if let Some(law) = input.set_mode {
            // A master without redundancy (as many joints as task dimensions, the rehab
            // master) has no null space: there is no law to change.
            if N > 2 {
                self.controller.mode = law;
                self.stats.mode_changes += 1;
            } else {
                self.stats.ignored_mode_changes += 1;
            }
        }
        // Links, and what the slave says of this master's session.
        let mut session_event = None;
        if input.slave_is_new {
            if let Some(st) = &input.slave {
                self.link.feed(input.slave_arrival_s, st.seq, st.sent_ns);
                session_event = self
                    .session
                    .observe(st.master_session, st.session, input.now_s);
            }
        }
        self.link
            .note_delivery_excess(input.now_s, input.slave_delivery_excess_s);
        let check = self.link.check(input.now_s);
        self.stats.hold.note_link(&check);
        let link = check.status.or_lost_if(input.slave_gone);
        let sensed = self.device.sense(input.now_s);
        let non_finite = sensed.bad_reading;
        let (device_link, device_fresh) = match &sensed.link {
            Some(device_check) => {
                self.stats.hold.note_link(device_check);
                (device_check.status, device_check.fresh)
            }
            None => (LinkStatus::Ok, true),
        };
        let joints = self.device.joints();
        self.q = joints.q;
        self.qd = joints.qd;
        // The machine looks at the worse of the two links.
        let machine_link = link.worse(device_link);
        let slave_fresh = input.slave.filter(|_| link.is_ok());
        // The slave is aligned with this master only while it follows this master's session
        // (a second master on the rig sees the slave ENABLED under the first).
        let session = self.session.id();
        let slave_enabled = slave_fresh.is_some_and(|s| {
            s.state == protocol::TeleopState::Enabled && s.master_session == session
        });
        let peer_fault = slave_fresh.is_some_and(|s| s.state == protocol::TeleopState::Fault);
        // A reset is only kept pending if it arrived in FAULT (never armed for a later fault).
        if input.fault_reset && self.machine.state() == TeleopState::Fault {
            self.reset_pending_until_s = Some(t_s + RESET_WINDOW_S);
        }
        if self.reset_pending_until_s.is_some_and(|until| t_s > until) {
            self.reset_pending_until_s = None;
            self.stats.refused_resets += 1;
        }
        let machine_input = TeleopInput {
            engage: self.want_engaged,
            disengage: !self.want_engaged,
            fault_reset: self.reset_pending_until_s.is_some(),
            clutch_pressed: self.clutch_pressed,
            link: machine_link,
            alignment_error_m: if slave_enabled { 0.0 } else { 1.0 },
            tracking_error_m: 0.0,
            limit_violation: false,
            non_finite,
            peer_fault,
            realign: false,
            session_refused: self.session.refused_by().is_some(),
        };
        let mut transition = self.machine.step(t_s, &machine_input);
        if let Some(tr) = &transition {
            self.stats.hold.note_transition(tr);
        }
        let mut state = self.machine.state();
        if state != TeleopState::Fault {
            self.reset_pending_until_s = None;
        }

        // Control law, with the slave ME only while it is fresh.
        let slave_me: Option<Matrix2<f64>> = slave_fresh.map(|s| {
            let m = s.manipulability.to_matrix();
            Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
        });
        let slave_me_stale = slave_me.is_none();
        if slave_me_stale && state.is_engaged() {
            self.stats.me_stale_ticks += 1;
        }
        let out = self
            .controller
            .compute(&self.q, &self.qd, slave_me.as_ref());
        let (tau, ee, xd, nu, mu, area, active) = match out {
            Ok(o) => (
                o.tau,
                o.ee,
                o.ee_velocity,
                o.nu,
                o.yoshikawa,
                o.teleop_area,
                o.null_objective_active,
            ),
            Err(_) => {
                self.stats.control_errors += 1;
                let fi = TeleopInput {
                    non_finite: true,
                    ..machine_input
                };
                if let Some(tr) = self.machine.step(t_s, &fi) {
                    self.stats.hold.note_transition(&tr);
                    transition = transition.or(Some(tr));
                    state = self.machine.state();
                }
                let ee = self.controller.robot.forward(&self.q);
                (
                    SVector::zeros(),
                    ee,
                    Vector2::zeros(),
                    None,
                    0.0,
                    None,
                    false,
                )
            }
        };
        if state == TeleopState::Enabled {
            if let Some(v) = nu {
                self.stats.nu.record(v);
            }
            if let Some(a) = area {
                self.stats.teleop_area.record(a);
            }
        }
        // The device: the torques for one period (the simulated operator's hand acts here).
        let actuated = self.device.actuate(&MasterActuation {
            tau,
            state,
            ee,
            ee_velocity: xd,
            dt_s: self.dt_s,
            now_unix_ns: sent_ns,
        });
        let f_h = actuated.hand_force;
        let x_ref_task = actuated
            .reference
            .unwrap_or_else(|| self.registration.point_to_task(&ee));
        self.stats.work_j += f_h.dot(&xd) * self.dt_s;
        if actuated.failed {
            self.stats.control_errors += 1;
        }
        // Setpoint in the task frame, through the clutch.
        let mapped = self.registration.point_to_task(&ee);
        let position = self
            .clutch
            .update(self.clutch_pressed, [mapped.x, mapped.y])
            .unwrap_or([mapped.x, mapped.y]);
        // A device coasting (no fresh joint state) sends its last pose at zero velocity: the
        // slave is never fed an old velocity.
        let v = if self.clutch_pressed || !device_fresh {
            Vector2::zeros()
        } else {
            self.registration.vector_to_task(&xd)
        };
        self.seq += 1;
        let setpoint = Setpoint {
            seq: self.seq,
            sent_ns,
            position_m: position,
            velocity_mps: [v.x, v.y],
            engaged: state.is_engaged(),
            clutch: self.clutch_pressed,
            master_state: state,
            session: self.session.id(),
        };
        MasterStep {
            state,
            transition,
            setpoint,
            tau: jv(&tau),
            q: jv(&self.q),
            qd: jv(&self.qd),
            ee: [ee.x, ee.y],
            x_ref: [x_ref_task.x, x_ref_task.y],
            f_h: [f_h.x, f_h.y],
            nu,
            mu,
            teleop_area: area,
            null_objective_active: active,
            slave_me_stale,
            link,
            device_link,
            null_space_mode: self.controller.mode,
            peer_fault,
            session_event,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The session ids of the tests' masters.
    fn ids() -> SessionIds {
        SessionIds::seeded(1)
    }

    /// The session the tests' masters send as (and their slave states follow).
    fn session() -> u64 {
        ids().next_id()
    }

    /// The paper's master on the W path with the defaults of the station.
    fn paper_master() -> MasterCore<4> {
        let params = crate::pair::master_params(1000, NullSpaceLaw::Tmi);
        crate::pair::paper_master(&params, control::Path::w_path())
            .unwrap()
            .with_session_ids(ids())
    }

    fn slave_state(state: protocol::TeleopState) -> SlaveState {
        let s = control::paper::slave();
        let q = SVector::<f64, 2>::new(0.0, 0.4);
        let m = s.ellipsoid(&q, Some(20.0)).me;
        SlaveState {
            seq: 1,
            manipulability: protocol::Spd2::new(m[(0, 0)], m[(0, 1)], m[(1, 1)]).unwrap(),
            state,
            master_session: session(),
            ..SlaveState::default()
        }
    }

    fn core() -> MasterCore<4> {
        paper_master()
    }

    /// Steps `core` from tick `k0` for `n` ticks at 1 kHz with a fresh slave state in `slave`
    /// every tick; `cmd` is applied on the first tick. Returns the last step.
    fn run(
        core: &mut MasterCore<4>,
        k0: usize,
        n: usize,
        slave: protocol::TeleopState,
        cmd: MasterInput,
    ) -> MasterStep {
        let mut out = None;
        for k in k0..k0 + n {
            let t = k as f64 * 1e-3;
            let first = k == k0;
            let input = MasterInput {
                slave: Some(slave_state(slave)),
                slave_is_new: true,
                slave_arrival_s: t,
                now_s: t,
                fault_reset: first && cmd.fault_reset,
                disengage: first && cmd.disengage,
                set_mode: cmd.set_mode.filter(|_| first),
                ..MasterInput::default()
            };
            out = Some(core.step(t, &input, 0));
        }
        out.unwrap()
    }

    #[test]
    fn a_slave_enabled_under_another_masters_session_is_not_followed_and_refuses_this_one() {
        let mut core = core();
        let mut other = slave_state(protocol::TeleopState::Enabled);
        other.master_session = 42;
        let own = slave_state(protocol::TeleopState::Disabled);
        let mut step = |k: usize, st: &SlaveState, reset: bool| {
            let t = k as f64 * 1e-3;
            let input = MasterInput {
                slave: Some(*st),
                slave_is_new: true,
                slave_arrival_s: t,
                now_s: t,
                engage: k == 0,
                fault_reset: reset,
                ..MasterInput::default()
            };
            core.step(t, &input, 0).state
        };
        // Engaged, but the slave follows another master: ALIGNING, never ENABLED...
        let states: Vec<_> = (0..2000).map(|k| step(k, &other, false)).collect();
        assert!(!states.contains(&TeleopState::Enabled));
        assert_eq!(states.last(), Some(&TeleopState::Aligning));
        // ... and after REFUSE_AFTER_S of that, FAULT session_refused; a reset is refused
        // while the slave follows the other master...
        let states: Vec<_> = (2000..3500).map(|k| step(k, &other, k > 3400)).collect();
        assert_eq!(states.last(), Some(&TeleopState::Fault));
        // ... and taken once it follows this one.
        let states: Vec<_> = (3500..3600).map(|k| step(k, &own, k == 3550)).collect();
        assert_ne!(states.last(), Some(&TeleopState::Fault));
        assert_eq!(
            core.machine()
                .log()
                .iter()
                .find(|t| t.to == TeleopState::Fault)
                .map(|t| t.reason),
            Some(crate::machine::TransitionReason::SessionRefused)
        );
        assert_eq!(core.session().refused_by(), None);
    }

    #[test]
    fn slave_fault_latches_peer_fault_until_reset_and_slave_cleared() {
        use protocol::TeleopState as W;
        let mut core = core();
        let none = MasterInput::default();
        let reset = MasterInput {
            fault_reset: true,
            ..MasterInput::default()
        };
        assert_eq!(
            run(&mut core, 0, 200, W::Enabled, none).state,
            TeleopState::Enabled
        );
        // The slave reports FAULT: the master faults on the same tick, with that reason.
        let out = run(&mut core, 200, 1, W::Fault, none);
        assert_eq!(out.state, TeleopState::Fault);
        assert!(out.peer_fault);
        let tr = out.transition.unwrap();
        assert_eq!(tr.reason, crate::machine::TransitionReason::PeerFault);
        assert_eq!(tr.reason.as_str(), "peer_fault");
        // The setpoint tells the slave the master is not engaged.
        assert!(!out.setpoint.engaged);
        // A reset while the slave keeps reporting FAULT is refused, also after its window.
        let out = run(&mut core, 201, 400, W::Fault, reset);
        assert_eq!(out.state, TeleopState::Fault);
        assert_eq!(core.stats.refused_resets, 1);
        // The slave leaves FAULT on its own (it got a reset): still latched without one here.
        let out = run(&mut core, 601, 300, W::Disabled, none);
        assert_eq!(out.state, TeleopState::Fault);
        // The usual race: the reset arrives while the newest slave state still says FAULT and
        // the slave clears 20 ms later: accepted within the window, back through DISABLED
        // (auto-engage: straight on to ALIGNING).
        run(&mut core, 901, 1, W::Fault, reset);
        run(&mut core, 902, 19, W::Fault, none);
        assert_eq!(core.machine().state(), TeleopState::Fault);
        run(&mut core, 921, 5, W::Disabled, none);
        let reasons: Vec<_> = core
            .machine()
            .log()
            .iter()
            .map(|t| (t.from.as_str(), t.to.as_str(), t.reason.as_str()))
            .collect();
        assert_eq!(
            &reasons[reasons.len() - 3..],
            [
                ("enabled", "fault", "peer_fault"),
                ("fault", "disabled", "fault_reset"),
                ("disabled", "aligning", "operator_engage"),
            ]
        );
        assert_eq!(
            run(&mut core, 926, 100, W::Enabled, none).state,
            TeleopState::Enabled
        );
        // A reset that arrived while not in FAULT is not kept for a later fault.
        run(&mut core, 1026, 1, W::Enabled, reset);
        let out = run(&mut core, 1027, 50, W::Fault, none);
        assert_eq!(out.state, TeleopState::Fault);
        let out = run(&mut core, 1077, 50, W::Disabled, none);
        assert_eq!(out.state, TeleopState::Fault);
    }

    #[test]
    fn disabled_master_ignores_a_faulted_slave() {
        let mut core = core();
        let off = MasterInput {
            disengage: true,
            ..MasterInput::default()
        };
        let out = run(&mut core, 0, 100, protocol::TeleopState::Fault, off);
        assert_eq!(out.state, TeleopState::Disabled);
        assert!(out.peer_fault);
        assert!(core.machine().log().is_empty());
    }

    #[test]
    fn mode_changes_apply_at_run_time() {
        let mut core = core();
        let set = |m| MasterInput {
            set_mode: Some(m),
            ..MasterInput::default()
        };
        let w = protocol::TeleopState::Enabled;
        assert_eq!(
            run(&mut core, 0, 10, w, MasterInput::default()).null_space_mode,
            NullSpaceLaw::Tmi
        );
        let out = run(&mut core, 10, 10, w, set(NullSpaceLaw::Yoshikawa));
        assert_eq!(out.null_space_mode, NullSpaceLaw::Yoshikawa);
        let out = run(&mut core, 20, 10, w, set(NullSpaceLaw::None));
        assert_eq!(out.null_space_mode, NullSpaceLaw::None);
        assert!(!out.null_objective_active);
        let out = run(&mut core, 30, 10, w, set(NullSpaceLaw::Tmi));
        assert_eq!(out.null_space_mode, NullSpaceLaw::Tmi);
        assert_eq!(
            (core.stats.mode_changes, core.stats.ignored_mode_changes),
            (3, 0)
        );
    }

    #[test]
    fn engages_follows_and_holds_on_stale_slave() {
        let mut core = paper_master();
        let mut state = TeleopState::Disabled;
        for k in 0..1000 {
            let t = k as f64 * 1e-3;
            let slave = slave_state(if k < 100 {
                protocol::TeleopState::Aligning
            } else {
                protocol::TeleopState::Enabled
            });
            let input = MasterInput {
                slave: Some(slave),
                slave_is_new: true,
                slave_arrival_s: t,
                now_s: t,
                ..MasterInput::default()
            };
            let out = core.step(t, &input, 0);
            state = out.state;
            assert!(out.setpoint.position_m.iter().all(|v| v.is_finite()));
        }
        assert_eq!(state, TeleopState::Enabled);
        assert!(core.travelled_m() > 0.015, "{}", core.travelled_m());
        // Slave states stop: HOLD within the budget, null space held.
        let mut held_at = None;
        for k in 1000..1100 {
            let t = k as f64 * 1e-3;
            let input = MasterInput {
                slave: Some(slave_state(protocol::TeleopState::Enabled)),
                now_s: t,
                ..MasterInput::default()
            };
            let out = core.step(t, &input, 0);
            if out.state == TeleopState::Hold && held_at.is_none() {
                held_at = Some(t);
                assert!(out.slave_me_stale);
            }
        }
        let held_at = held_at.expect("went to hold");
        assert!(held_at - 0.999 <= 0.020, "{held_at}");
    }

    /// Slave states every ms with consecutive sequence numbers and send stamps, except in
    /// `gaps` (start ms, length ms) where the slave sends nothing (its host stalled).
    fn run_with_gaps(core: &mut MasterCore<4>, n: usize, gaps: &[(usize, usize)]) {
        let mut seq = 0;
        for k in 0..n {
            let t = k as f64 * 1e-3;
            let silent = gaps.iter().any(|&(a, len)| (a..a + len).contains(&k));
            if !silent {
                seq += 1;
            }
            let input = MasterInput {
                slave: Some(SlaveState {
                    seq,
                    sent_ns: (t * 1e9) as u64,
                    ..slave_state(protocol::TeleopState::Enabled)
                }),
                slave_is_new: !silent,
                slave_arrival_s: t,
                now_s: t,
                ..MasterInput::default()
            };
            core.step(t, &input, 0);
        }
    }

    /// A 15 ms pause of the slave states is coasted (no HOLD); after the 2 s start-up warm-up,
    /// a 40 ms one HOLDs (the budget stays 20 ms until a second stall is seen: the longest one
    /// of a minute is forgiven) and,
    /// since the slave itself sent nothing and nothing was lost, counts as a HOLD without a
    /// link fault; after two of them the budget covers such pauses, so the third is coasted.
    #[test]
    fn brief_slave_pauses_are_coasted_and_holds_classified() {
        let mut core = core();
        run_with_gaps(&mut core, 1000, &[(600, 15)]);
        assert_eq!(core.machine().state(), TeleopState::Enabled);
        assert_eq!(core.stats.hold.entries, 0);
        assert_eq!(core.link().stats().gaps_coasted, 1);
        let mut core = self::core();
        run_with_gaps(&mut core, 5500, &[(2500, 40), (3500, 40), (4500, 40)]);
        assert_eq!(core.machine().state(), TeleopState::Enabled);
        let h = core.stats.hold;
        assert_eq!((h.entries, h.entries_without_link_fault), (2, 2), "{h:?}");
        assert!(h.detect_ms_max <= 20.0, "{h:?}");
        assert!(core.link().stats().too_noisy);
        assert_eq!(core.link().stats().gaps_coasted, 1);
    }
}
