//! Master station: runs the (simulated or external) master robot and its null-space controller
//! in a dedicated real-time thread, publishes setpoints over Zenoh and uses the slave's state
//! (its manipulability ellipsoid for the TMI, its state machine for alignment).
//!
//! ```text
//! zenoh rx thread --(slave state: decode, handover::latest)--> control thread (RtLoop)
//!                                                               | operator, controller, plant
//!        publisher thread <--(outbox ring: setpoints, torques)--+
//!        recorder feeder  <--(ring: Copy events)----------------+
//! ```
//!
//! `master-station --connect tcp/127.0.0.1:7447` runs the paper's redundant master in `tmi`
//! mode along the W path, with no config file.
//!
//! With `--device external` the joint state comes from `teleop/<rig>/master/device/joint_state`
//! (`DeviceJointState`, positions and rates of every joint) and the torques go out on
//! `teleop/<rig>/master/device/torque` (`DeviceTorque`, `enabled = true` only while ALIGNING or
//! ENABLED; `false` means apply nothing).
//!
//! Operator commands (`teleop/<rig>/operator/command`) come from the `teleop-ctl` console
//! (`tools/teleop-ctl`) or any other publisher; a slave reporting FAULT latches this
//! station in FAULT (`peer_fault`, see `core.rs`).

mod config;

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use control::nalgebra::SVector;
use control::{OperatorGains, PacedOperator, Path};
use protocol::TeleopState;
use protocol::keys::{self, Rig};
use protocol::{
    FaultReason, Heartbeat, Message, OperatorCommand, SlaveState, StationRole, decode_as,
};
use serde_json::json;
use station_runtime::device::{DeviceTopics, ExternalMasterDevice};
use station_runtime::handover::{self, RingReceiver};
use station_runtime::net::{NetArgs, Transport};
use station_runtime::outbox::spawn_outbox_with;
use station_runtime::recorder::{
    ChannelId, JsonType, Recorder, RecorderHandle, json_schema_object, unix_time_ns,
};
use station_runtime::rt::{RtLoop, StopFlag, apply_rt_settings, monotonic_ns};
use station_runtime::station::{
    BurstLog, LinkHealthReporter, LinkSummary, RxCounters, StationArgs, check_duration,
    init_tracing, load_config, print_ignoring_broken_pipe, spawn_recorder_feeder,
    station_tokio_runtime, stop_on_signals, write_json, write_link_rule, write_transitions,
};
use teleop::gate::{RejectReason, StalenessFilter};
use teleop::link::LinkHealthSnapshot;
use teleop::link::LinkRule;
use teleop::machine::{Transition, TransitionReason};
use teleop::stats::LatencyHistogram;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::config::{Device, MasterConfig, Mode};
use teleop::device::{MasterDevice, SimMasterDevice};
use teleop::master::{MasterCore, MasterInput, MasterStep};

/// Master station of the teleoperation pair.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    station: StationArgs,
    /// Master and null-space law (overrides the config file).
    #[arg(long = "controller", value_enum, id = "controller")]
    master_mode: Option<Mode>,
    /// Simulated master or an external device over Zenoh (overrides the config file).
    #[arg(long, value_enum)]
    device: Option<Device>,
    /// Operator path as a CSV of `x,y` metres in the task frame (default: the W path).
    #[arg(long, value_name = "FILE.csv")]
    path: Option<String>,
    /// Wait for an `Engage` operator command instead of engaging at start.
    #[arg(long)]
    no_auto_engage: bool,
    /// Write per-setpoint round-trip samples here on exit (CSV: setpoint seq, round trip ns),
    /// for `teleop-bench`.
    #[arg(long, value_name = "FILE.csv")]
    latency_samples: Option<PathBuf>,
    #[command(flatten)]
    net: NetArgs,
}

/// Without any slave state for this long, the master logs that it sees no slave.
const NO_SLAVE_WARNING_AFTER: Duration = Duration::from_secs(2);

/// The control thread hands the link health to the heartbeat task every this many cycles.
const HEALTH_EVERY_CYCLES: u64 = 10;

fn state_index(s: TeleopState) -> u8 {
    TeleopState::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

/// Send times of recent setpoints, by `seq % SLOTS`, for the round-trip measurement.
struct SendTimes {
    seq: Vec<AtomicU64>,
    unix_ns: Vec<AtomicU64>,
}

impl SendTimes {
    const SLOTS: usize = 8192;

    fn new() -> Self {
        Self {
            seq: (0..Self::SLOTS).map(|_| AtomicU64::new(0)).collect(),
            unix_ns: (0..Self::SLOTS).map(|_| AtomicU64::new(0)).collect(),
        }
    }

    fn slot(seq: u64) -> usize {
        (seq % Self::SLOTS as u64) as usize
    }

    fn store(&self, seq: u64, t: u64) {
        let i = Self::slot(seq);
        self.unix_ns[i].store(t, Ordering::Relaxed);
        self.seq[i].store(seq, Ordering::Release);
    }

    fn get(&self, seq: u64) -> Option<u64> {
        let i = Self::slot(seq);
        (self.seq[i].load(Ordering::Acquire) == seq)
            .then(|| self.unix_ns[i].load(Ordering::Relaxed))
    }
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    if cli.station.print_default_config {
        print!("{}", toml::to_string_pretty(&MasterConfig::default())?);
        return Ok(());
    }
    let mut config: MasterConfig = load_config(cli.station.station_config.as_deref())?;
    if let Some(rig) = &cli.station.rig {
        config.rig.clone_from(rig);
    }
    if let Some(m) = cli.master_mode {
        config.mode = m;
    }
    if let Some(d) = cli.device {
        config.device = d;
    }
    if let Some(p) = &cli.path {
        config.operator.path_csv.clone_from(p);
    }
    if cli.no_auto_engage {
        config.auto_engage = false;
    }
    if let Some(rate) = cli.station.rate_hz {
        config.rate_hz = rate;
    }
    config.validate().context("invalid station configuration")?;
    check_duration(cli.station.duration)?;
    let rig = Rig::new(&config.rig).context("invalid rig name")?;
    let operator = match config.device {
        Device::External => None,
        Device::Sim => {
            let path = if config.operator.path_csv.is_empty() {
                Path::w_path()
            } else {
                let file = &config.operator.path_csv;
                std::fs::read_to_string(file)
                    .map_err(anyhow::Error::from)
                    .and_then(|text| Ok(Path::from_csv_str(&text, file)?))
                    .with_context(|| format!("loading the operator path {file}"))?
            };
            let o = &config.operator;
            Some(PacedOperator::new(
                path,
                OperatorGains {
                    kp_n_per_m: o.kp_n_per_m,
                    kd_ns_per_m: o.kd_ns_per_m,
                    speed_mps: o.speed_mps,
                },
            ))
        }
    };
    let runtime = station_tokio_runtime().context("starting the tokio runtime")?;
    match config.mode {
        Mode::Tmi | Mode::Yoshikawa => {
            let robot = control::paper::master();
            let seed = SVector::from(control::paper::MASTER_Q0);
            runtime.block_on(run(cli, config, rig, robot, seed, operator))
        }
        Mode::Rehab => {
            let q0 = control::paper::MASTER_Q0;
            let seed = SVector::from([q0[0], q0[1]]);
            runtime.block_on(run(
                cli,
                config,
                rig,
                control::paper::rehab(),
                seed,
                operator,
            ))
        }
    }
}

/// Events from the control thread to the recorder feeder.
// Ring slots are preallocated: a large variant costs memory once, boxing would allocate on
// the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy)]
enum RecEvent {
    Tick {
        t_s: f64,
        out: MasterStep,
        lateness_us: f64,
    },
    Transition(Transition),
}

#[derive(Clone, Copy)]
struct MasterChannels {
    setpoint_tx: ChannelId,
    slave_state_rx: ChannelId,
    internal: ChannelId,
    transitions: ChannelId,
    rejected: ChannelId,
}

fn anyhow_z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

#[allow(clippy::too_many_lines)]
async fn run<const N: usize>(
    cli: Cli,
    config: MasterConfig,
    rig: Rig,
    robot: control::PlanarRobot<N>,
    seed: SVector<f64, N>,
    operator: Option<PacedOperator>,
) -> Result<()> {
    let stop = StopFlag::new();
    stop_on_signals(stop.clone()).context("installing signal handlers")?;
    // The stations use zenoh's LowLatency transport unless told otherwise.
    let net = cli.net.with_default_transport(Transport::LowLatency);
    let session = net.open().await.context("opening the zenoh session")?;

    let recorder = match &cli.station.record {
        Some(path) => {
            Some(Recorder::create(path).with_context(|| format!("creating {}", path.display()))?)
        }
        None => None,
    };
    let channels = match &recorder {
        Some(r) => Some(master_channels(r)?),
        None => None,
    };
    let rec_handle: Option<RecorderHandle> = recorder.as_ref().map(Recorder::handle);

    // Slave state: rx thread -> latest buffer; round trip measured here.
    let (st_writer, mut st_reader) = handover::latest(SlaveState::default());
    let st_writer = Mutex::new(st_writer);
    let st_counters = Arc::new(RxCounters::default());
    let send_times = Arc::new(SendTimes::new());
    let rtt = Arc::new(Mutex::new(LatencyHistogram::new()));
    // Per-sample round trips for `--latency-samples`: preallocated, never grows.
    let sample_capacity = if cli.latency_samples.is_some() {
        let secs = cli.station.duration.unwrap_or(600.0).clamp(0.0, 3600.0) + 2.0;
        ((secs * f64::from(config.rate_hz)) as usize).min(1 << 22)
    } else {
        0
    };
    let rtt_samples = Arc::new(Mutex::new(Vec::<(u64, u64)>::with_capacity(
        sample_capacity,
    )));
    let sub_counters = Arc::clone(&st_counters);
    let sub_times = Arc::clone(&send_times);
    let sub_rtt = Arc::clone(&rtt);
    let sub_samples = Arc::clone(&rtt_samples);
    let sub_rec = rec_handle
        .clone()
        .zip(channels.map(|c| (c.slave_state_rx, c.rejected)));
    let burst = Mutex::new(BurstLog::new(Duration::from_secs(1)));
    let last_ack = AtomicU64::new(0);
    // Measures how late slave states are delivered, for the link rule (nothing is rejected:
    // a slave state commands nothing).
    let delivery = Mutex::new(StalenessFilter::new(
        Duration::from_secs(1),
        Duration::from_secs(10),
    ));
    let state_key = keys::slave_state(&rig);
    let _st_sub = session
        .declare_subscriber(&state_key)
        .callback(move |sample| {
            let arrival = monotonic_ns();
            let now_unix = unix_time_ns();
            let bytes = sample.payload().to_bytes();
            match decode_as::<SlaveState>(&bytes) {
                Ok(s) => {
                    sub_counters.accept(s.seq);
                    if let Ok(mut f) = delivery.lock() {
                        sub_counters.note_delivery_excess(f.excess_ns(now_unix, s.sent_ns));
                    }
                    let ack = s.last_applied_setpoint_seq;
                    if ack != last_ack.swap(ack, Ordering::Relaxed) {
                        if let Some(t) = sub_times.get(ack) {
                            if let Ok(mut h) = sub_rtt.lock() {
                                h.record_ns(now_unix.saturating_sub(t));
                            }
                            if let Ok(mut v) = sub_samples.lock() {
                                if v.len() < v.capacity() {
                                    v.push((ack, now_unix.saturating_sub(t)));
                                }
                            }
                        }
                    }
                    if let Ok(mut w) = st_writer.lock() {
                        w.publish_at(s, arrival);
                    }
                    if let Some((h, (ch, _))) = &sub_rec {
                        let _ = h.submit_json(*ch, now_unix, &slave_state_json(&s));
                    }
                }
                Err(e) => {
                    let why = RejectReason::of(&e);
                    sub_counters.reject(why);
                    if let Some((h, (_, ch))) = &sub_rec {
                        let _ = h.submit_json(
                            *ch,
                            now_unix,
                            &json!({"reason": why.as_str(), "len": bytes.len()}),
                        );
                    }
                    if let Some(n) = burst.lock().ok().and_then(|mut b| b.hit()) {
                        tracing::warn!(
                            "rejected {n} slave-state payload(s) in the last burst (latest: {e})"
                        );
                    }
                }
            }
        })
        .await
        .map_err(anyhow_z)
        .with_context(|| format!("subscribing to {state_key}"))?;

    // Operator commands -> ring.
    let (cmd_tx, mut cmd_rx) = handover::ring::<OperatorCommand>(64)?;
    let cmd_tx = Mutex::new(cmd_tx);
    let cmd_key = keys::operator_command(&rig);
    let _cmd_sub = session
        .declare_subscriber(&cmd_key)
        .callback(
            move |sample| match decode_as::<OperatorCommand>(&sample.payload().to_bytes()) {
                Ok(cmd) => {
                    tracing::info!("operator command: {cmd:?}");
                    if let Ok(mut tx) = cmd_tx.lock() {
                        tx.push(cmd);
                    }
                }
                Err(e) => tracing::warn!("rejected an operator command: {e}"),
            },
        )
        .await
        .map_err(anyhow_z)
        .with_context(|| format!("subscribing to {cmd_key}"))?;

    // The device: the simulated master under the simulated operator, or a driver over Zenoh.
    let publisher_options = config
        .publisher
        .options(1_000_000_000 / u64::from(config.rate_hz), &config.rt.cpus);
    let (device, device_link): (Box<dyn MasterDevice<N>>, _) = match operator {
        Some(op) => {
            let sim = SimMasterDevice::new(
                robot,
                seed,
                op,
                config.registration(),
                config.plant_substeps as usize,
            )
            .context("initialising the master")?;
            (Box::new(sim), None)
        }
        None => {
            let rule = LinkRule::new(config.watchdog_budget_ms, config.link_rule, config.rate_hz)?;
            let topics = DeviceTopics {
                joint_state: keys::device_joint_state(&rig),
                command: keys::device_torque(&rig),
                thread: "master-dev-pub",
                options: publisher_options.clone(),
                stop: stop.clone(),
            };
            let (external, link) = ExternalMasterDevice::declare(&session, topics, rule, seed)
                .await
                .map_err(anyhow::Error::msg)?;
            (Box::new(external), Some(link))
        }
    };
    let mut core =
        MasterCore::new(&config.core_params(), robot, device).context("initialising the master")?;

    // Liveliness: announce ourselves, watch the slave.
    let _token = session
        .liveliness()
        .declare_token(keys::alive_master(&rig))
        .await
        .map_err(anyhow_z)
        .context("declaring the liveliness token")?;
    let slave_gone = Arc::new(AtomicBool::new(false));
    let slave_lost_events = Arc::new(AtomicU64::new(0));
    let gone = Arc::clone(&slave_gone);
    let lost_events = Arc::clone(&slave_lost_events);
    let _alive_sub = session
        .liveliness()
        .declare_subscriber(keys::alive_slave(&rig))
        .callback(move |sample| {
            let lost = sample.kind() == SampleKind::Delete;
            if lost {
                lost_events.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("slave lost: its liveliness token is gone");
            } else {
                tracing::info!("slave alive");
            }
            gone.store(lost, Ordering::Relaxed);
        })
        .await
        .map_err(anyhow_z)
        .context("subscribing to the slave's liveliness")?;

    // Publishers.
    let sp_key = keys::setpoint(&rig);
    let sp_pub = session
        .declare_publisher(sp_key.clone())
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(anyhow_z)
        .with_context(|| format!("declaring publisher {sp_key}"))?;
    let hb_pub = session
        .declare_publisher(keys::master_heartbeat(&rig))
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .await
        .map_err(anyhow_z)
        .context("declaring the heartbeat publisher")?;
    let pub_times = Arc::clone(&send_times);
    // Control thread queued a setpoint -> its put returned (publisher thread).
    let handover = Arc::new(Mutex::new(LatencyHistogram::new()));
    let pub_handover = Arc::clone(&handover);
    let sp_rec = rec_handle.clone().zip(channels.map(|c| c.setpoint_tx));
    let (mut outbox, outbox_thread) = spawn_outbox_with(
        "master-pub",
        vec![sp_pub],
        1024,
        stop.clone(),
        // One setpoint per period: the spin window's clock.
        publisher_options,
        move |frame, sent| {
            if frame.topic == 0 {
                pub_times.store(frame.seq, sent.unix_ns);
                if let Ok(mut h) = pub_handover.lock() {
                    h.record_ns(sent.done_ns.saturating_sub(frame.queued_ns));
                }
                if let Some((h, ch)) = &sp_rec {
                    if let Ok(protocol::Message::Setpoint(sp)) = protocol::decode(frame.payload()) {
                        let _ = h.submit_json(*ch, sent.unix_ns, &sp);
                    }
                }
            }
        },
    )?;
    let outbox_counters = Arc::clone(outbox.counters());

    // Link health: control thread -> latest buffer -> heartbeat task.
    let (mut health_w, mut health_r) = handover::latest(LinkHealthSnapshot::default());
    let peer = match config.device {
        Device::Sim => "slave",
        Device::External => "slave or device",
    };
    let mut health = LinkHealthReporter::declare(&session, &rig, StationRole::Master, peer)
        .await
        .map_err(anyhow::Error::msg)?;

    // Heartbeat task; it also reports changes of the slave-ME freshness in the log.
    let state_now = Arc::new(AtomicU8::new(0));
    let me_stale = Arc::new(AtomicBool::new(true));
    // The current (or last) fault came from the slave reporting FAULT.
    let peer_fault = Arc::new(AtomicBool::new(false));
    let hb_state = Arc::clone(&state_now);
    let hb_peer_fault = Arc::clone(&peer_fault);
    let hb_stale = Arc::clone(&me_stale);
    let hb_stop = stop.clone();
    let hb_period = Duration::from_secs_f64(1.0 / config.heartbeat_hz);
    let tmi_mode = config.mode == Mode::Tmi;
    let hb_rx = Arc::clone(&st_counters);
    let hb_state_key = keys::slave_state(&rig).to_string();
    let heartbeat = tokio::spawn(async move {
        let mut seq = 0;
        let mut tick = tokio::time::interval(hb_period);
        let mut reported_stale: Option<bool> = None;
        let started = Instant::now();
        let mut reported_no_slave = false;
        let mut reported_fault = false;
        while !hb_stop.is_stopped() {
            tick.tick().await;
            seq += 1;
            let snapshot = health_r.read();
            if snapshot.is_published() {
                health.publish(&snapshot.value).await;
            }
            // An unreachable or absent slave leaves the master safely disengaged; say so once.
            if !reported_no_slave
                && started.elapsed() > NO_SLAVE_WARNING_AFTER
                && hb_rx.rx.load(Ordering::Relaxed) == 0
            {
                tracing::warn!(
                    "no slave state received on {hb_state_key} after {} s: is the slave running and reachable \
                     (check --connect / --listen)? Staying disengaged.",
                    NO_SLAVE_WARNING_AFTER.as_secs()
                );
                reported_no_slave = true;
            }
            let state = TeleopState::ALL[usize::from(hb_state.load(Ordering::Relaxed)).min(4)];
            // The master's own faults are non-finite data (state or controller output).
            let fault = (state == TeleopState::Fault).then(|| {
                if hb_peer_fault.load(Ordering::Relaxed) {
                    FaultReason::PeerFault
                } else {
                    FaultReason::NonFinite
                }
            });
            if fault.is_some() != reported_fault {
                reported_fault = fault.is_some();
                match fault {
                    Some(FaultReason::PeerFault) => tracing::warn!(
                        "FAULT: the slave reports FAULT (peer_fault); latched until a reset \
                         (`teleop-ctl reset`) once the slave has left FAULT"
                    ),
                    Some(f) => tracing::warn!("FAULT ({f}); latched until a reset"),
                    None => tracing::info!("fault cleared"),
                }
            }
            let stale = hb_stale.load(Ordering::Relaxed);
            if tmi_mode && reported_stale != Some(stale) && (stale || reported_stale.is_some()) {
                if stale {
                    tracing::warn!("slave manipulability is stale: holding the null space still");
                } else {
                    tracing::info!("slave manipulability fresh again: TMI null-space law active");
                }
                reported_stale = Some(stale);
            }
            let hb = Heartbeat {
                role: StationRole::Master,
                seq,
                sent_ns: unix_time_ns(),
                state,
                fault,
            };
            if let Ok(bytes) = protocol::encode_to_vec(&Message::Heartbeat(hb)) {
                let _ = hb_pub.put(bytes).await;
            }
        }
    });

    let (mut rec_tx, rec_rx) = handover::ring::<RecEvent>(16_384)?;
    let feeder = match (rec_handle.clone(), channels) {
        (Some(h), Some(ch)) => Some(spawn_feeder(h, ch, rec_rx, stop.clone())?),
        _ => None,
    };
    let recording = feeder.is_some();

    // Control thread.
    let rate_hz = config.rate_hz;
    let rt_settings = config.rt.clone();
    let duration = cli.station.duration;
    let rec_decimation = u64::from(config.record_decimation);
    let rt_stop = stop.clone();
    let rt_state = Arc::clone(&state_now);
    let rt_gone = Arc::clone(&slave_gone);
    let rt_stale = Arc::clone(&me_stale);
    let rt_counters = Arc::clone(&st_counters);
    let rt_peer_fault = Arc::clone(&peer_fault);
    let rt_thread = thread::Builder::new()
        .name("master-rt".into())
        .spawn(move || -> Result<_> {
            for w in apply_rt_settings(&rt_settings) {
                tracing::warn!("real-time setting refused: {w}");
            }
            let mut rt = RtLoop::new(rate_hz)?.with_stop_flag(rt_stop);
            let stats = rt.run(|tick| {
                if duration.is_some_and(|d| tick.t_s >= d) {
                    return std::ops::ControlFlow::Break(());
                }
                let mut input = MasterInput {
                    now_s: tick.wake_ns as f64 * 1e-9,
                    slave_gone: rt_gone.load(Ordering::Relaxed),
                    ..MasterInput::default()
                };
                while let Some(cmd) = cmd_rx.pop() {
                    match cmd {
                        OperatorCommand::Engage => input.engage = true,
                        OperatorCommand::Disengage => input.disengage = true,
                        OperatorCommand::ClutchPress => input.clutch_press = true,
                        OperatorCommand::ClutchRelease => input.clutch_release = true,
                        OperatorCommand::ResetFault => input.fault_reset = true,
                        OperatorCommand::SetNullSpaceLaw(m) => input.set_mode = Some(m),
                    }
                }
                input.slave_delivery_excess_s = rt_counters.take_delivery_excess_ns() as f64 * 1e-9;
                let s = st_reader.read();
                if s.is_published() {
                    input.slave = Some(s.value);
                    input.slave_is_new = s.is_new;
                    input.slave_arrival_s = s.stamp_ns as f64 * 1e-9;
                }
                let out = core.step(tick.t_s, &input, unix_time_ns());
                if tick.cycle % HEALTH_EVERY_CYCLES == 0 {
                    let h = core.stats.hold;
                    health_w.publish(
                        core.reported_link()
                            .snapshot(h.entries, h.entries_without_link_fault),
                    );
                }
                outbox.send(0, &Message::Setpoint(out.setpoint));
                rt_state.store(state_index(out.state), Ordering::Relaxed);
                rt_stale.store(out.slave_me_stale, Ordering::Relaxed);
                rt_peer_fault.store(
                    core.machine().last_fault() == Some(TransitionReason::PeerFault),
                    Ordering::Relaxed,
                );
                if recording {
                    if let Some(t) = out.transition {
                        rec_tx.push(RecEvent::Transition(t));
                    }
                    if tick.cycle % rec_decimation == 0 {
                        rec_tx.push(RecEvent::Tick {
                            t_s: tick.t_s,
                            out,
                            lateness_us: tick.lateness_ns as f64 * 1e-3,
                        });
                    }
                }
                std::ops::ControlFlow::Continue(())
            });
            Ok((stats, core))
        })
        .context("spawning the control thread")?;

    let joined = tokio::task::spawn_blocking(move || rt_thread.join())
        .await
        .context("waiting for the control thread")?;
    let (loop_stats, core) = match joined {
        Ok(r) => r?,
        Err(_) => bail!("the control thread panicked"),
    };
    stop.stop();
    let _ = outbox_thread.join();
    if let Some(f) = feeder {
        let _ = f.join();
    }
    let _ = heartbeat.await;
    let device_rejected = device_link.map_or(0, station_runtime::device::DeviceLink::join);
    let rec_report = match recorder {
        Some(r) => Some(r.finish().context("finishing the recording")?),
        None => None,
    };
    let _ = session.close().await;

    let rtt = rtt.lock().map(|h| h.percentiles()).unwrap_or_default();
    let handover_us = handover.lock().map(|h| h.percentiles()).unwrap_or_default();
    if let Some(path) = &cli.latency_samples {
        let samples = rtt_samples
            .lock()
            .map(|mut v| std::mem::take(&mut *v))
            .unwrap_or_default();
        let mut text = String::with_capacity(samples.len() * 20 + 32);
        text.push_str("setpoint_seq,rtt_ns\n");
        for (seq, ns) in &samples {
            let _ = writeln!(text, "{seq},{ns}");
        }
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let link = LinkSummary {
        rx: st_counters.rx.load(Ordering::Relaxed),
        tx: outbox_counters.sent.load(Ordering::Relaxed),
        rejected: st_counters.rejected(),
        rejected_by: st_counters.rejected_by(),
        seq_gaps: st_counters.seq_gaps.load(Ordering::Relaxed),
        latency_us: rtt,
    };
    let transitions = core.machine().log().to_vec();
    let st = core.stats;
    let summary = json!({
        "station": "master",
        "rig": rig.as_str(),
        "mode": config.mode.as_str(),
        "device": core.device_kind(),
        "final_state": core.machine().state(),
        "state_transitions": transitions,
        "loop": loop_stats,
        "link": link,
        "setpoint_publish_handover_us": handover_us,
        "slave_liveliness_lost": slave_lost_events.load(Ordering::Relaxed),
        "null_space": {
            "final_mode": core.null_space_mode().as_str(),
            "mode_changes": st.mode_changes,
            "ignored_mode_changes": st.ignored_mode_changes,
            "me_stale_ticks": st.me_stale_ticks,
            "nu": st.nu.summary(),
            "teleop_area": st.teleop_area.summary(),
        },
        "operator": {
            "travelled_m": core.travelled_m(),
            "work_j": st.work_j,
        },
        "hold": st.hold,
        "link_rule": core.link().stats(),
        "device_link_rule": core.device_link().map(|l| *l.stats()),
        "control_errors": st.control_errors,
        "refused_resets": st.refused_resets,
        "device_rejected": device_rejected,
        "outbox": {
            "dropped": outbox_counters.dropped.load(Ordering::Relaxed),
            "encode_errors": outbox_counters.encode_errors.load(Ordering::Relaxed),
            "put_errors": outbox_counters.put_errors.load(Ordering::Relaxed),
        },
        "recording": rec_report,
    });
    if let Some(path) = &cli.station.summary {
        write_json(path, &summary).with_context(|| format!("writing {}", path.display()))?;
    }
    let mut text = String::new();
    let _ = writeln!(
        text,
        "== master-station summary (rig {}, mode {})",
        rig.as_str(),
        config.mode.as_str()
    );
    let _ = writeln!(
        text,
        "loop      {} Hz, {} cycles, {} overruns, lateness p50 {:.1} us p99 {:.1} us max {:.1} us",
        loop_stats.rate_hz,
        loop_stats.cycles,
        loop_stats.overruns,
        loop_stats.lateness_us.p50,
        loop_stats.lateness_us.p99,
        loop_stats.lateness_us.max
    );
    let _ = writeln!(
        text,
        "link      tx {} rx {} rejected {} seq gaps {}; round trip p50 {:.1} us p99 {:.1} us max {:.1} us",
        link.tx, link.rx, link.rejected, link.seq_gaps, rtt.p50, rtt.p99, rtt.max
    );
    let _ = writeln!(
        text,
        "operator  travelled {:.3} m, work {:.3} J; TMI mean {:.4}, teleop area mean {:.5}",
        core.travelled_m(),
        st.work_j,
        st.nu.summary().mean,
        st.teleop_area.summary().mean
    );
    let _ = writeln!(
        text,
        "null sp.  {} at the end; {} mode change(s) applied, {} ignored",
        core.null_space_mode().as_str(),
        st.mode_changes,
        st.ignored_mode_changes
    );
    let _ = writeln!(
        text,
        "slave     liveliness lost {} time(s); ME stale for {} engaged cycles",
        slave_lost_events.load(Ordering::Relaxed),
        st.me_stale_ticks
    );
    let _ = writeln!(
        text,
        "hold      {} entries ({} without a link fault), detect max {:.1} ms",
        st.hold.entries, st.hold.entries_without_link_fault, st.hold.detect_ms_max
    );
    write_link_rule(&mut text, core.link().stats(), "slave");
    if let Some(d) = core.device_link() {
        write_link_rule(&mut text, d.stats(), "device");
    }
    write_transitions(&mut text, core.machine().state(), &transitions);
    print_ignoring_broken_pipe(&text);
    Ok(())
}

fn slave_state_json(s: &SlaveState) -> serde_json::Value {
    json!({
        "seq": s.seq,
        "sent_ns": s.sent_ns,
        "q_rad": s.q_rad.as_slice(),
        "qd_radps": s.qd_radps.as_slice(),
        "ee_position_m": s.ee_position_m,
        "manipulability": s.manipulability.to_array(),
        "state": s.state.as_str(),
        "last_applied_setpoint_seq": s.last_applied_setpoint_seq,
    })
}

fn master_channels(r: &Recorder) -> Result<MasterChannels> {
    use JsonType::{Boolean, Integer, Number, NumberArray, String as Str};
    let setpoint_tx = r.add_channel(
        "/master/setpoint_tx",
        "teleop.Setpoint",
        &json_schema_object(&[
            ("seq", Integer),
            ("sent_ns", Integer),
            ("position_m", NumberArray),
            ("velocity_mps", NumberArray),
            ("engaged", Boolean),
            ("clutch", Boolean),
            ("master_state", Str),
        ]),
    )?;
    let slave_state_rx = r.add_channel(
        "/master/slave_state_rx",
        "teleop.SlaveState",
        &json_schema_object(&[
            ("seq", Integer),
            ("sent_ns", Integer),
            ("q_rad", NumberArray),
            ("qd_radps", NumberArray),
            ("ee_position_m", NumberArray),
            ("manipulability", NumberArray),
            ("state", Str),
            ("last_applied_setpoint_seq", Integer),
        ]),
    )?;
    let internal = r.add_channel(
        "/master/internal",
        "teleop.MasterInternal",
        &json_schema_object(&[
            ("t_s", Number),
            ("state", Str),
            ("link", Str),
            ("device_link", Str),
            ("q_rad", NumberArray),
            ("qd_radps", NumberArray),
            ("tau_nm", NumberArray),
            ("ee_m", NumberArray),
            ("x_ref_m", NumberArray),
            ("f_h_n", NumberArray),
            ("nu", Number),
            ("mu", Number),
            ("teleop_area", Number),
            ("null_objective_active", Boolean),
            ("slave_me_stale", Boolean),
            ("null_space_mode", Str),
            ("peer_fault", Boolean),
            ("clutch", Boolean),
            ("lateness_us", Number),
        ]),
    )?;
    let transitions = r.add_channel(
        "/master/transitions",
        "teleop.Transition",
        &json_schema_object(&[("t_s", Number), ("from", Str), ("to", Str), ("reason", Str)]),
    )?;
    let rejected = r.add_channel(
        "/master/rejected",
        "teleop.Rejected",
        &json_schema_object(&[("reason", Str), ("len", Integer)]),
    )?;
    Ok(MasterChannels {
        setpoint_tx,
        slave_state_rx,
        internal,
        transitions,
        rejected,
    })
}

fn spawn_feeder(
    h: RecorderHandle,
    ch: MasterChannels,
    rx: RingReceiver<RecEvent>,
    stop: StopFlag,
) -> Result<thread::JoinHandle<()>> {
    spawn_recorder_feeder("master-rec", rx, stop, move |ev| {
        let now = unix_time_ns();
        let _ = match ev {
            RecEvent::Tick {
                t_s,
                out,
                lateness_us,
            } => h.submit_json(
                ch.internal,
                now,
                &json!({
                    "t_s": t_s,
                    "state": out.state,
                    "link": out.link.as_str(),
                    "device_link": out.device_link.as_str(),
                    "q_rad": out.q.as_slice(),
                    "qd_radps": out.qd.as_slice(),
                    "tau_nm": out.tau.as_slice(),
                    "ee_m": out.ee,
                    "x_ref_m": out.x_ref,
                    "f_h_n": out.f_h,
                    // NaN is not JSON: absent values are written as 0.
                    "nu": out.nu.unwrap_or(0.0),
                    "mu": out.mu,
                    "teleop_area": out.teleop_area.unwrap_or(0.0),
                    "null_objective_active": out.null_objective_active,
                    "slave_me_stale": out.slave_me_stale,
                    "null_space_mode": out.null_space_mode.as_str(),
                    "peer_fault": out.peer_fault,
                    "clutch": out.setpoint.clutch,
                    "lateness_us": lateness_us,
                }),
            ),
            RecEvent::Transition(t) => h.submit_json(ch.transitions, now, &t),
        };
    })
    .context("spawning the recorder feeder")
}

#[cfg(test)]
mod cli_tests {
    use super::Cli;
    use clap::CommandFactory;

    /// clap's own consistency checks (duplicate flags, bad groups), which release builds skip.
    #[test]
    fn command_line_is_consistent() {
        Cli::command().debug_assert();
    }
}
