//! The slave's control step on the station skeleton: one [`SlaveCore`] cycle per tick fed by
//! the latest setpoint and the operator commands, phase-locked to the setpoints' arrival, the
//! state out every `state_decimation` cycles, the latency samples and recorder events; its
//! robot (simulated or external); its recorder channels.
//!
//! [`SlaveControl::step`] runs on the control thread: it must not allocate, lock or do I/O.
//! Everything it touches is preallocated (the sample store has its room reserved).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result};
use control::nalgebra::{SVector, Vector2};
use protocol::TeleopState;
use protocol::keys;
use protocol::{OperatorCommand, Setpoint, SlaveState};
use serde_json::json;
use station_runtime::device::ExternalSlaveRobot;
use station_runtime::probe::SlaveSample;
use station_runtime::recorder::{
    JsonType::{Boolean, Integer, Number, NumberArray, String as Str},
    RecorderHandle, unix_time_ns,
};
use station_runtime::records::{self, ArrivedSetpoint, Field, Fields};
use station_runtime::rt::{PhaseLock, PhaseShift, Tick, monotonic_ns};
use station_runtime::skeleton::{CommonChannels, ControlStep, Station, StepIo};
use teleop::device::{SimSlaveRobot, SlaveRobot};
use teleop::link::{LinkHealthSnapshot, LinkRule};
use teleop::machine::Transition;
use teleop::playout::{Playout, Stamp};
use teleop::slave::{SlaveCore, SlaveInput, SlaveOutput};
use teleop::stats::LatencyHistogram;

use crate::config::{Robot, SlaveConfig};

/// One recorded control cycle.
#[derive(Clone, Copy)]
pub struct SlaveTick {
    /// Scheduled time, s.
    pub t_s: f64,
    /// The core's output.
    pub out: SlaveOutput,
    /// Wake-up lateness, us.
    pub lateness_us: f64,
    /// Last setpoint applied.
    pub last_seq: u64,
}

/// Events from the control thread to the recorder feeder (plain data: no allocation to push).
// Ring slots are preallocated: a large variant costs memory once, boxing would allocate on
// the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy)]
pub enum RecEvent {
    /// A control cycle (every `record_decimation` cycles).
    Tick(SlaveTick),
    /// A published state.
    Tx(SlaveState),
    /// A state-machine transition.
    Transition(Transition),
}

impl From<Transition> for RecEvent {
    fn from(t: Transition) -> Self {
        Self::Transition(t)
    }
}

/// The slave's control step.
pub struct SlaveControl {
    /// The control core.
    pub core: SlaveCore,
    /// Setpoints in, states out, operator commands, the master's liveliness, records.
    pub io: StepIo<Setpoint, SlaveState, RecEvent>,
    /// Phase lock to the setpoints' arrival.
    pub phase_lock: Option<PhaseLock>,
    /// Publish a state every this many cycles.
    pub decimation: u64,
    /// Setpoint read at the tick -> state handed to the outbox.
    pub processing: LatencyHistogram,
    /// Per-setpoint samples for `--latency-samples` (room reserved; never grows).
    pub samples: Vec<SlaveSample>,
    /// The setpoints' playout buffer (fed from the input's arrivals ring).
    pub playout: Playout<Setpoint>,
    /// The newest setpoint the playout released, and when it was due (monotonic ns).
    pub released: Option<(Setpoint, u64)>,
    /// The master session the setpoint gate follows (0: none), for the states.
    pub master_session: Arc<AtomicU64>,
}

impl ControlStep for SlaveControl {
    fn step(&mut self, tick: &Tick, shift: &mut PhaseShift) -> TeleopState {
        let mut input = SlaveInput {
            now_s: tick.wake_ns as f64 * 1e-9,
            master_gone: self.io.peer.is_gone(),
            delivery_excess_s: self.io.take_delivery_excess_s(),
            now_unix_ns: unix_time_ns(),
            ..SlaveInput::default()
        };
        while let Some(cmd) = self.io.commands.pop() {
            match cmd {
                OperatorCommand::ResetFault => input.fault_reset = true,
                OperatorCommand::Disengage => input.disengage = true,
                _ => {}
            }
        }
        let core = &mut self.core;
        // Every setpoint that arrived goes into the playout buffer; the newest one due is
        // the one to follow. The buffer's delay is bounded by what the HOLD budget leaves.
        let playout = &mut self.playout;
        if let Some(ring) = self.io.arrivals.as_mut() {
            ring.drain(|a| {
                let stamp = Stamp {
                    seq: a.value.seq,
                    sent_ns: a.value.sent_ns,
                    excess_ns: a.excess_ns,
                };
                playout.push(a.value, stamp, a.mono_ns);
            });
        }
        let period_s = core.period_s();
        let cap_s = (core.link().budget_s() - 4.0 * period_s).max(0.0);
        let released = playout.tick(tick.wake_ns, (cap_s * 1e9) as u64);
        input.playout_s = playout.delay_s();
        // (setpoint seq, when it was read, how long it waited for this tick since it was due)
        let mut applied: Option<(u64, u64, u64)> = None;
        if let Some(r) = released {
            self.released = Some((r.value, r.due_ns));
            core.last_applied_seq = r.seq;
            core.age
                .record_ns(unix_time_ns().saturating_sub(r.value.sent_ns));
            let read_ns = monotonic_ns();
            let wait_ns = read_ns.saturating_sub(r.due_ns);
            core.tick_wait.record_ns(wait_ns);
            if let Some(lock) = &self.phase_lock {
                shift.request(lock.update(wait_ns));
            }
            applied = Some((r.seq, read_ns, wait_ns));
        }
        if let Some((sp, due_ns)) = self.released {
            input.setpoint = Some(sp);
            input.setpoint_is_new = released.is_some();
            input.arrival_s = due_ns as f64 * 1e-9;
        }
        let out = core.step(tick.t_s, &input);
        if tick.cycle % self.decimation == 0 {
            // The gate ends the followed session when the master's token goes: from then on
            // (before the next setpoint arrives to show it) it follows none.
            core.master_session = if self.io.peer.is_gone() {
                0
            } else {
                self.master_session.load(Ordering::Relaxed)
            };
            let msg = core.state_message(&out, unix_time_ns());
            if let Some((seq, read_ns, wait_ns)) = applied {
                let processing_ns = monotonic_ns().saturating_sub(read_ns);
                self.processing.record_ns(processing_ns);
                if self.samples.len() < self.samples.capacity() {
                    self.samples.push(SlaveSample {
                        setpoint_seq: seq,
                        tick_wait_ns: wait_ns,
                        processing_ns,
                        state_seq: msg.seq,
                    });
                }
            }
            self.io.output.send(msg);
            self.io.rec.push(RecEvent::Tx(msg));
        }
        let last_seq = self.core.last_applied_seq;
        self.io
            .rec
            .push_cycle(tick, out.transition, |t_s, lateness_us| {
                RecEvent::Tick(SlaveTick {
                    t_s,
                    out,
                    lateness_us,
                    last_seq,
                })
            });
        out.state
    }

    fn link_health(&self) -> LinkHealthSnapshot {
        let h = &self.core.hold.counts;
        LinkHealthSnapshot {
            playout_s: self.playout.delay_s(),
            ..self
                .core
                .link()
                .snapshot(h.entries, h.entries_without_link_fault)
        }
    }
}

/// The control core on the slave's robot: the simulated slave at `initial_ee_m`, or a
/// driver over Zenoh, whose link the station keeps.
pub async fn core(st: &mut Station, config: &SlaveConfig) -> Result<SlaveCore> {
    let model = control::paper::slave();
    let seed = SVector::<f64, 2>::new(0.0, 0.4);
    let q0 = model
        .inverse_kinematics(&Vector2::from(config.initial_ee_m), &seed)
        .context("initial_ee_m")?;
    let device: Box<dyn SlaveRobot<2>> = match config.robot {
        Robot::Sim => {
            let substeps = config.plant_substeps as usize;
            Box::new(SimSlaveRobot::new(model, q0, config.pd(), substeps))
        }
        Robot::External => {
            let period_ns = 1_000_000_000 / u64::from(config.rate_hz);
            let options = config.publisher.options(period_ns, &config.rt.cpus);
            let keys = (
                keys::robot_joint_state(st.rig()),
                keys::robot_command(st.rig()),
            );
            let topics = st.device_topics(keys, "slave-robot-pub", options);
            let rule = LinkRule::new(config.watchdog_budget_ms, config.link_rule, config.rate_hz)?;
            let declared = ExternalSlaveRobot::declare(st.session(), topics, rule, q0).await;
            Box::new(st.attach_device(declared)?)
        }
    };
    SlaveCore::new(&config.core_params(), model, device).context("initialising the slave")
}

station_runtime::record_channels! {
    /// The slave's own recorder channels (the skeleton's common ones come after).
    pub struct SlaveChannels {
        /// `/slave/setpoint_rx`.
        setpoint_rx: ArrivedSetpoint =
            ("/slave/setpoint_rx", "teleop.Setpoint", records::ARRIVED_SETPOINT),
        /// `/slave/state_tx`.
        state_tx: SlaveState = ("/slave/state_tx", "teleop.SlaveState", records::SLAVE_STATE),
        /// `/slave/internal`.
        internal: SlaveTick = ("/slave/internal", "teleop.SlaveInternal", INTERNAL),
    }
}

/// The feeder's work: one recorder message per event.
pub fn record(h: &RecorderHandle, ch: &(SlaveChannels, CommonChannels), ev: RecEvent) {
    let now = unix_time_ns();
    match ev {
        RecEvent::Tx(s) => ch.0.state_tx.submit(h, now, &s),
        RecEvent::Tick(t) => ch.0.internal.submit(h, now, &t),
        RecEvent::Transition(t) => ch.1.transitions.submit(h, now, &t),
    }
}

/// `/slave/internal`: one control cycle.
pub const INTERNAL: &Fields<SlaveTick> = &[
    Field::new("t_s", Number, |t| json!(t.t_s)),
    Field::new("state", Str, |t| json!(t.out.state)),
    Field::new("link", Str, |t| json!(t.out.link.as_str())),
    Field::new("fresh", Boolean, |t| json!(t.out.fresh)),
    Field::new("budget_ms", Number, |t| json!(t.out.budget_s * 1e3)),
    Field::new("q_rad", NumberArray, |t| json!(t.out.q)),
    Field::new("qd_radps", NumberArray, |t| json!(t.out.qd)),
    Field::new("ee_m", NumberArray, |t| json!(t.out.ee)),
    Field::new("x_cmd_m", NumberArray, |t| json!(t.out.x_cmd)),
    Field::new("tracking_error_m", Number, |t| {
        json!(t.out.tracking_error_m)
    }),
    Field::new("alignment_error_m", Number, |t| {
        json!(t.out.alignment_error_m)
    }),
    Field::new("lateness_us", Number, |t| json!(t.lateness_us)),
    Field::new("last_applied_setpoint_seq", Integer, |t| json!(t.last_seq)),
];
