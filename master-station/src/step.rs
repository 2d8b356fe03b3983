//! The master's control step on the station skeleton: one [`MasterCore`] cycle per tick fed
//! by the latest slave state and the operator commands, the setpoint out, the recorder events;
//! its device (simulated or external); its heartbeat extras (fault reason, the "no slave"
//! warning, the stale-ME log lines); its recorder channels.
//!
//! [`MasterControl::step`] runs on the control thread: it must not allocate, lock or do I/O.
//! Everything it touches is preallocated by the skeleton or by [`MasterCore`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use control::nalgebra::SVector;
use control::{PacedOperator, PlanarRobot};
use protocol::TeleopState;
use protocol::keys;
use protocol::{FaultReason, Message, OperatorCommand, Setpoint, SlaveState};
use serde_json::json;
use station_runtime::device::ExternalMasterDevice;
use station_runtime::outbox::OutboxOptions;
use station_runtime::probe::{Handovers, RoundTrips};
use station_runtime::recorder::{
    JsonType::{Boolean, Number, NumberArray, String as Str},
    RecorderHandle, unix_time_ns,
};
use station_runtime::records::{self, Field, Fields};
use station_runtime::rt::{PhaseShift, Tick};
use station_runtime::skeleton::{
    Accepted, Beat, CommonChannels, ControlStep, Input, InputSpec, Outlet, OutputSpec, PeerWatch,
    Station, StepIo,
};
use station_runtime::station::RxCounters;
use teleop::device::{MasterDevice, SimMasterDevice};
use teleop::gate::StalenessFilter;
use teleop::link::{LinkHealthSnapshot, LinkRule};
use teleop::machine::{Transition, TransitionReason};
use teleop::master::{MasterCore, MasterInput, MasterStep};
use teleop::session::{Admitted, OnPeerLost, PeerPresence, SessionEvent, SessionGate};

use crate::config::MasterConfig;

/// Without any slave state for this long, the master logs that it sees no slave.
const NO_SLAVE_WARNING_AFTER: Duration = Duration::from_secs(2);

/// What the control thread tells the heartbeat task besides the state.
#[derive(Debug)]
pub struct MasterFlags {
    /// The slave's manipulability is stale (the null space is held still).
    pub me_stale: AtomicBool,
    /// The current (or last) fault came from the slave reporting FAULT.
    pub peer_fault: AtomicBool,
    /// The current (or last) fault is the slave following another master's session.
    pub refused: AtomicBool,
    /// The newest session event, for the heartbeat task's log: 0 none, 1 acknowledged,
    /// 2 renewed, 3 refused, 4 cleared; with the session it names.
    pub session_event: AtomicU64,
    /// The session the newest event names.
    pub session_event_id: AtomicU64,
}

impl Default for MasterFlags {
    fn default() -> Self {
        Self {
            me_stale: AtomicBool::new(true),
            peer_fault: AtomicBool::new(false),
            refused: AtomicBool::new(false),
            session_event: AtomicU64::new(0),
            session_event_id: AtomicU64::new(0),
        }
    }
}

/// One recorded control cycle.
#[derive(Clone, Copy)]
pub struct MasterTick {
    /// Scheduled time, s.
    pub t_s: f64,
    /// The core's output.
    pub out: MasterStep,
    /// Wake-up lateness, us.
    pub lateness_us: f64,
}

/// Events from the control thread to the recorder feeder.
// Ring slots are preallocated: a large variant costs memory once, boxing would allocate on
// the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy)]
pub enum RecEvent {
    /// A control cycle (every `record_decimation` cycles).
    Tick(MasterTick),
    /// A state-machine transition.
    Transition(Transition),
}

impl From<Transition> for RecEvent {
    fn from(t: Transition) -> Self {
        Self::Transition(t)
    }
}

/// The master's control step.
pub struct MasterControl<const N: usize> {
    /// The control core.
    pub core: MasterCore<N>,
    /// Slave states in, setpoints out, operator commands, the slave's liveliness, records.
    pub io: StepIo<SlaveState, Setpoint, RecEvent>,
    /// Flags for the heartbeat task.
    pub flags: Arc<MasterFlags>,
}

impl<const N: usize> ControlStep for MasterControl<N> {
    fn step(&mut self, tick: &Tick, _shift: &mut PhaseShift) -> TeleopState {
        let mut input = MasterInput {
            now_s: tick.wake_ns as f64 * 1e-9,
            slave_gone: self.io.peer.is_gone(),
            ..MasterInput::default()
        };
        while let Some(cmd) = self.io.commands.pop() {
            match cmd {
                OperatorCommand::Engage => input.engage = true,
                OperatorCommand::Disengage => input.disengage = true,
                OperatorCommand::ClutchPress => input.clutch_press = true,
                OperatorCommand::ClutchRelease => input.clutch_release = true,
                OperatorCommand::ResetFault => input.fault_reset = true,
                OperatorCommand::SetNullSpaceLaw(m) => input.set_mode = Some(m),
            }
        }
        input.slave_delivery_excess_s = self.io.take_delivery_excess_s();
        let s = self.io.input.read();
        if s.is_published() {
            input.slave = Some(s.value);
            input.slave_is_new = s.is_new;
            input.slave_arrival_s = s.stamp_ns as f64 * 1e-9;
        }
        let out = self.core.step(tick.t_s, &input, unix_time_ns());
        self.io.output.send(out.setpoint);
        let flags = &self.flags;
        flags.me_stale.store(out.slave_me_stale, Ordering::Relaxed);
        let last_fault = self.core.machine().last_fault();
        let peer_fault = last_fault == Some(TransitionReason::PeerFault);
        flags.peer_fault.store(peer_fault, Ordering::Relaxed);
        let refused = last_fault == Some(TransitionReason::SessionRefused);
        flags.refused.store(refused, Ordering::Relaxed);
        if let Some(ev) = out.session_event {
            let (code, id) = match ev {
                SessionEvent::Acknowledged(id) => (1, id),
                SessionEvent::Renewed { new, .. } => (2, new),
                SessionEvent::Refused { by } => (3, by),
                SessionEvent::Cleared => (4, self.core.session().id()),
            };
            flags.session_event_id.store(id, Ordering::Relaxed);
            flags.session_event.store(code, Ordering::Release);
        }
        let rec = |t_s, lateness_us| {
            RecEvent::Tick(MasterTick {
                t_s,
                out,
                lateness_us,
            })
        };
        self.io.rec.push_cycle(tick, out.transition, rec);
        out.state
    }

    fn link_health(&self) -> LinkHealthSnapshot {
        let h = self.core.stats.hold;
        self.core
            .reported_link()
            .snapshot(h.entries, h.entries_without_link_fault)
    }
}

/// The master's heartbeat extras.
pub struct MasterBeat {
    started: Instant,
    slave_states: Arc<RxCounters>,
    state_key: String,
    flags: Arc<MasterFlags>,
    tmi_mode: bool,
    reported_no_slave: bool,
    reported_fault: bool,
    reported_stale: Option<bool>,
}

impl MasterBeat {
    /// Extras watching the slave states counted in `slave_states` (on `state_key`) and the
    /// control thread's `flags`; the stale-ME lines only in TMI mode.
    #[must_use]
    pub fn new(
        slave_states: Arc<RxCounters>,
        state_key: String,
        flags: Arc<MasterFlags>,
        tmi_mode: bool,
    ) -> Self {
        Self {
            started: Instant::now(),
            slave_states,
            state_key,
            flags,
            tmi_mode,
            reported_no_slave: false,
            reported_fault: false,
            reported_stale: None,
        }
    }
}

impl Beat for MasterBeat {
    fn beat(&mut self, state: TeleopState) -> Option<FaultReason> {
        // An unreachable or absent slave leaves the master safely disengaged; say so once.
        if !self.reported_no_slave
            && self.started.elapsed() > NO_SLAVE_WARNING_AFTER
            && self.slave_states.rx.load(Ordering::Relaxed) == 0
        {
            tracing::warn!(
                "no slave state received on {} after {} s: is the slave running and reachable \
                 (check --connect / --listen)? Staying disengaged.",
                self.state_key,
                NO_SLAVE_WARNING_AFTER.as_secs()
            );
            self.reported_no_slave = true;
        }
        // The master's own faults are non-finite data (state or controller output).
        match self.flags.session_event.swap(0, Ordering::Acquire) {
            0 => {}
            code => {
                let id = self.flags.session_event_id.load(Ordering::Relaxed);
                match code {
                    1 => tracing::info!("the slave follows this master's session {id:x}"),
                    2 => tracing::warn!(
                        "the slave let this master's session go (it saw the master lost): \
                         sending as session {id:x}"
                    ),
                    3 => tracing::error!(
                        "refused: the slave follows another master's session {id:x} (two \
                         masters on one rig); FAULT session_refused, latched until a reset \
                         once the slave follows this master"
                    ),
                    _ => tracing::info!("no longer refused: the slave follows session {id:x}"),
                }
            }
        }
        let fault = (state == TeleopState::Fault).then(|| {
            if self.flags.peer_fault.load(Ordering::Relaxed) {
                FaultReason::PeerFault
            } else if self.flags.refused.load(Ordering::Relaxed) {
                FaultReason::SessionRefused
            } else {
                FaultReason::NonFinite
            }
        });
        if fault.is_some() != self.reported_fault {
            self.reported_fault = fault.is_some();
            match fault {
                Some(FaultReason::PeerFault) => tracing::warn!(
                    "FAULT: the slave reports FAULT (peer_fault); latched until a reset \
                     (`teleop-ctl reset`) once the slave has left FAULT"
                ),
                Some(f) => tracing::warn!("FAULT ({f}); latched until a reset"),
                None => tracing::info!("fault cleared"),
            }
        }
        let stale = self.flags.me_stale.load(Ordering::Relaxed);
        let reported = self.reported_stale;
        if self.tmi_mode && reported != Some(stale) && (stale || reported.is_some()) {
            if stale {
                tracing::warn!("slave manipulability is stale: holding the null space still");
            } else {
                tracing::info!("slave manipulability fresh again: TMI null-space law active");
            }
            self.reported_stale = Some(stale);
        }
        fault
    }
}

/// The slave states: of the followed slave session only, numbered after the last one (a
/// replayed state, or a second slave's, is rejected by reason); the delivery excess measured
/// for the link rule; the acknowledged setpoint's round trip; the records.
pub async fn slave_states(
    st: &mut Station,
    channels: Option<MasterChannels>,
    round_trips: &Arc<RoundTrips>,
    peer: &PeerWatch,
) -> Result<Input<SlaveState>> {
    let mut delivery = StalenessFilter::new(Duration::from_secs(1), Duration::from_secs(10));
    let mut sessions = SessionGate::on_peer_lost(OnPeerLost::Suspend);
    let presence = peer.clone();
    let acks = Arc::clone(round_trips);
    let spec = InputSpec {
        key: keys::slave_state(st.rig()),
        what: "slave-state",
        record: channels.map(|c| c.slave_state_rx),
        record_as: |s: &SlaveState, _| *s,
        log_decode_error: true,
        arrivals: 0,
    };
    let input = st
        .input(spec, move |s, at, _| {
            // A slave state commands nothing: it binds without waiting for the slave's token,
            // and a token that went away only suspends the slave's session (a slave cut off
            // for longer than its lease comes back with it; a restarted one binds at once).
            let peer = PeerPresence {
                alive: true,
                ..presence.presence()
            };
            match sessions.admit(s.session, s.seq, at.mono_ns, peer)? {
                Admitted::Bound { previous: Some(p) } => tracing::warn!(
                    "following slave session {:x}: session {p:x} fell silent",
                    s.session
                ),
                Admitted::Bound { previous: None } => {
                    tracing::info!("following slave session {:x}", s.session);
                }
                Admitted::Same => {}
            }
            let excess = delivery.excess_ns(at.unix_ns, s.sent_ns);
            acks.acked(s.last_applied_setpoint_seq, at.unix_ns);
            Ok(Accepted::with_excess(excess))
        })
        .await?;
    Ok(input)
}

/// The setpoints out: their send times (for the round trips) and records.
pub async fn setpoints(
    st: &mut Station,
    channels: Option<MasterChannels>,
    round_trips: &Arc<RoundTrips>,
    options: OutboxOptions,
) -> Result<(Outlet<Setpoint>, Arc<Handovers>)> {
    let sends = Arc::clone(round_trips);
    let rec = st.recorder_handle().zip(channels.map(|c| c.setpoint_tx));
    let spec = OutputSpec {
        key: keys::setpoint(st.rig()),
        thread: "master-pub",
        options,
        handover_samples: 0,
    };
    let out = st
        .output::<Setpoint>(spec, move |frame, sent| {
            sends.sent(frame.seq, sent.unix_ns);
            if let Some((h, ch)) = &rec {
                if let Ok(Message::Setpoint(sp)) = protocol::decode(frame.payload()) {
                    ch.submit(h, sent.unix_ns, &sp);
                }
            }
        })
        .await?;
    Ok(out)
}

/// The control core on the master's device: the simulated master under the simulated
/// `operator`, or (without one) a driver over Zenoh, whose link the station keeps.
pub async fn core<const N: usize>(
    st: &mut Station,
    config: &MasterConfig,
    robot: PlanarRobot<N>,
    seed: SVector<f64, N>,
    operator: Option<PacedOperator>,
    options: OutboxOptions,
) -> Result<MasterCore<N>> {
    let device: Box<dyn MasterDevice<N>> = if let Some(op) = operator {
        let substeps = config.plant_substeps as usize;
        let sim = SimMasterDevice::new(robot, seed, op, config.registration(), substeps)
            .context("initialising the master")?;
        Box::new(sim)
    } else {
        let rule = LinkRule::new(config.watchdog_budget_ms, config.link_rule, config.rate_hz)?;
        let keys = (
            keys::device_joint_state(st.rig()),
            keys::device_torque(st.rig()),
        );
        let topics = st.device_topics(keys, "master-dev-pub", options);
        let declared = ExternalMasterDevice::declare(st.session(), topics, rule, seed).await;
        let external = st.attach_device(declared)?;
        Box::new(external)
    };
    MasterCore::new(&config.core_params(), robot, device).context("initialising the master")
}

station_runtime::record_channels! {
    /// The master's own recorder channels (the skeleton's common ones come after).
    pub struct MasterChannels {
        /// `/master/setpoint_tx`.
        setpoint_tx: Setpoint = ("/master/setpoint_tx", "teleop.Setpoint", records::SETPOINT),
        /// `/master/slave_state_rx`.
        slave_state_rx: SlaveState =
            ("/master/slave_state_rx", "teleop.SlaveState", records::SLAVE_STATE),
        /// `/master/internal`.
        internal: MasterTick = ("/master/internal", "teleop.MasterInternal", INTERNAL),
    }
}

/// `/master/internal`: one control cycle.
pub const INTERNAL: &Fields<MasterTick> = &[
    Field::new("t_s", Number, |t| json!(t.t_s)),
    Field::new("state", Str, |t| json!(t.out.state)),
    Field::new("link", Str, |t| json!(t.out.link.as_str())),
    Field::new("device_link", Str, |t| json!(t.out.device_link.as_str())),
    Field::new("q_rad", NumberArray, |t| json!(t.out.q.as_slice())),
    Field::new("qd_radps", NumberArray, |t| json!(t.out.qd.as_slice())),
    Field::new("tau_nm", NumberArray, |t| json!(t.out.tau.as_slice())),
    Field::new("ee_m", NumberArray, |t| json!(t.out.ee)),
    Field::new("x_ref_m", NumberArray, |t| json!(t.out.x_ref)),
    Field::new("f_h_n", NumberArray, |t| json!(t.out.f_h)),
    // NaN is not JSON: absent values are written as 0.
    Field::new("nu", Number, |t| json!(t.out.nu.unwrap_or(0.0))),
    Field::new("mu", Number, |t| json!(t.out.mu)),
    Field::new("teleop_area", Number, |t| {
        json!(t.out.teleop_area.unwrap_or(0.0))
    }),
    Field::new("null_objective_active", Boolean, |t| {
        json!(t.out.null_objective_active)
    }),
    Field::new("slave_me_stale", Boolean, |t| json!(t.out.slave_me_stale)),
    Field::new("null_space_mode", Str, |t| {
        json!(t.out.null_space_mode.as_str())
    }),
    Field::new("peer_fault", Boolean, |t| json!(t.out.peer_fault)),
    Field::new("clutch", Boolean, |t| json!(t.out.setpoint.clutch)),
    Field::new("lateness_us", Number, |t| json!(t.lateness_us)),
];

/// The feeder's work: one recorder message per event.
pub fn record(h: &RecorderHandle, ch: &(MasterChannels, CommonChannels), ev: RecEvent) {
    let now = unix_time_ns();
    match ev {
        RecEvent::Tick(t) => ch.0.internal.submit(h, now, &t),
        RecEvent::Transition(t) => ch.1.transitions.submit(h, now, &t),
    }
}
