//! Slave station: receives setpoints over Zenoh, runs the slave's position control (IK + joint
//! PD on a simulated slave plant) in a dedicated real-time thread and publishes its state.
//!
//! ```text
//! zenoh rx thread --(decode, check, handover::latest)--> control thread (RtLoop)
//!                                                          | watchdog, state machine, IK, PD, plant
//!     publisher thread <--(outbox ring: encoded frames)-----+
//!     recorder feeder  <--(ring: Copy events)---------------+
//! ```
//!
//! `slave-station --listen tcp/127.0.0.1:7447` runs the paper's slave with no config file.

mod config;

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use protocol::TeleopState;
use protocol::keys::{self, Rig};
use protocol::{Heartbeat, Message, OperatorCommand, Setpoint, SlaveState, StationRole, decode_as};
use serde_json::json;
use station_runtime::handover::{self, RingReceiver};
use station_runtime::net::{NetArgs, Transport};
use station_runtime::outbox::spawn_outbox_with;
use station_runtime::recorder::{
    JsonType, Recorder, RecorderHandle, json_schema_object, unix_time_ns,
};
use station_runtime::rt::{RtLoop, StopFlag, apply_rt_settings, monotonic_ns};
use station_runtime::station::{
    BurstLog, LinkHealthReporter, LinkSummary, RxCounters, StationArgs, check_duration,
    init_tracing, load_config, print_ignoring_broken_pipe, spawn_recorder_feeder,
    station_tokio_runtime, stop_on_signals, write_json, write_link_rule, write_transitions,
};
use teleop::gate::{RejectReason, StalenessFilter};
use teleop::link::LinkHealthSnapshot;
use teleop::machine::Transition;
use teleop::stats::LatencyHistogram;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::config::{Robot, SlaveConfig};
use control::nalgebra::{SVector, Vector2};
use station_runtime::device::{DeviceTopics, ExternalSlaveRobot};
use teleop::device::{SimSlaveRobot, SlaveRobot};
use teleop::link::LinkRule;
use teleop::slave::{SlaveCore, SlaveInput, SlaveOutput};

/// A setpoint that took this much longer on the way than the fastest recent ones is stale
/// (rejected as `stale`, never applied): it was queued behind an outage.
const SETPOINT_MAX_EXTRA_DELAY: Duration = Duration::from_millis(50);

/// The control thread hands the link health to the heartbeat task every this many cycles.
const HEALTH_EVERY_CYCLES: u64 = 10;

/// Slave station of the teleoperation pair.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    station: StationArgs,
    /// Simulated slave or an external robot driver over Zenoh (overrides the config file).
    #[arg(long, value_enum)]
    robot: Option<Robot>,
    /// Write per-setpoint latency samples here on exit (CSV: setpoint seq, tick wait,
    /// processing, publish hand-over and its wake-up and put parts, ns), for `teleop-bench`.
    #[arg(long, value_name = "FILE.csv")]
    latency_samples: Option<PathBuf>,
    #[command(flatten)]
    net: NetArgs,
}

/// Events from the control thread to the recorder feeder (plain data: no allocation to push).
// Ring slots are preallocated: a large variant costs memory once, boxing would allocate on
// the control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy)]
enum RecEvent {
    Tick {
        t_s: f64,
        out: SlaveOutput,
        lateness_us: f64,
        last_seq: u64,
    },
    Tx(SlaveState),
    Transition(Transition),
}

fn state_index(s: TeleopState) -> u8 {
    TeleopState::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    if cli.station.print_default_config {
        print!("{}", toml::to_string_pretty(&SlaveConfig::default())?);
        return Ok(());
    }
    let mut config: SlaveConfig = load_config(cli.station.station_config.as_deref())?;
    if let Some(rig) = &cli.station.rig {
        config.rig.clone_from(rig);
    }
    if let Some(rate) = cli.station.rate_hz {
        config.rate_hz = rate;
    }
    if let Some(r) = cli.robot {
        config.robot = r;
    }
    config.validate().context("invalid station configuration")?;
    check_duration(cli.station.duration)?;
    let rig = Rig::new(&config.rig).context("invalid rig name")?;
    let runtime = station_tokio_runtime().context("starting the tokio runtime")?;
    runtime.block_on(run(cli, config, rig))
}

#[allow(clippy::too_many_lines)]
async fn run(cli: Cli, config: SlaveConfig, rig: Rig) -> Result<()> {
    let stop = StopFlag::new();
    stop_on_signals(stop.clone()).context("installing signal handlers")?;
    // The stations use zenoh's LowLatency transport unless told otherwise.
    let net = cli.net.with_default_transport(Transport::LowLatency);
    let session = net.open().await.context("opening the zenoh session")?;

    // Recording.
    let recorder = match &cli.station.record {
        Some(path) => {
            Some(Recorder::create(path).with_context(|| format!("creating {}", path.display()))?)
        }
        None => None,
    };
    let channels = match &recorder {
        Some(r) => Some(SlaveChannels::new(r)?),
        None => None,
    };
    let rec_handle: Option<RecorderHandle> = recorder.as_ref().map(Recorder::handle);

    // Setpoints: zenoh rx thread -> latest buffer.
    let (sp_writer, mut sp_reader) = handover::latest(Setpoint::default());
    let sp_writer = Mutex::new(sp_writer);
    let sp_counters = Arc::new(RxCounters::default());
    let robot = control::paper::slave();
    let sub_counters = Arc::clone(&sp_counters);
    let sub_rec = rec_handle
        .clone()
        .zip(channels.as_ref().map(|c| c.setpoint_rx));
    let reject_rec = rec_handle
        .clone()
        .zip(channels.as_ref().map(|c| c.rejected));
    let burst = Mutex::new(BurstLog::new(Duration::from_secs(1)));
    let staleness = Mutex::new(StalenessFilter::new(
        SETPOINT_MAX_EXTRA_DELAY,
        Duration::from_secs(10),
    ));
    let setpoint_key = keys::setpoint(&rig);
    let _sp_sub = session
        .declare_subscriber(&setpoint_key)
        .callback(move |sample| {
            let arrival = monotonic_ns();
            let bytes = sample.payload().to_bytes();
            let verdict = match decode_as::<Setpoint>(&bytes) {
                Ok(sp) if !SlaveCore::reachable(&robot, sp.position_m) => {
                    Err(RejectReason::OutOfWorkspace)
                }
                Ok(sp) => {
                    // Queued behind an outage (e.g. a TCP backlog after a cut): never applied.
                    // A fresh one's delivery excess feeds the link rule's noise estimate.
                    let excess = staleness
                        .lock()
                        .map(|mut f| f.excess_ns(unix_time_ns(), sp.sent_ns))
                        .unwrap_or(i128::MAX);
                    if excess > SETPOINT_MAX_EXTRA_DELAY.as_nanos() as i128 {
                        Err(RejectReason::Stale)
                    } else {
                        sub_counters.note_delivery_excess(excess);
                        Ok(sp)
                    }
                }
                Err(e) => Err(RejectReason::of(&e)),
            };
            match verdict {
                Ok(sp) => {
                    sub_counters.accept(sp.seq);
                    if let Ok(mut w) = sp_writer.lock() {
                        w.publish_at(sp, arrival);
                    }
                    if let Some((h, ch)) = &sub_rec {
                        let _ = h.submit_json(*ch, unix_time_ns(), &setpoint_json(&sp, arrival));
                    }
                }
                Err(why) => {
                    sub_counters.reject(why);
                    if let Some((h, ch)) = &reject_rec {
                        let _ = h.submit_json(
                            *ch,
                            unix_time_ns(),
                            &json!({"reason": why.as_str(), "len": bytes.len()}),
                        );
                    }
                    if let Some(n) = burst.lock().ok().and_then(|mut b| b.hit()) {
                        tracing::warn!(
                            "rejected {n} setpoint payload(s) in the last burst (latest: {})",
                            why.as_str()
                        );
                    }
                }
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {setpoint_key}"))?;

    // Operator commands -> ring.
    let (cmd_tx, mut cmd_rx) = handover::ring::<OperatorCommand>(64)?;
    let cmd_tx = Mutex::new(cmd_tx);
    let cmd_key = keys::operator_command(&rig);
    let _cmd_sub = session
        .declare_subscriber(&cmd_key)
        .callback(move |sample| {
            if let Ok(cmd) = decode_as::<OperatorCommand>(&sample.payload().to_bytes()) {
                if let Ok(mut tx) = cmd_tx.lock() {
                    tx.push(cmd);
                }
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {cmd_key}"))?;

    // Liveliness: announce ourselves, watch the master.
    let _token = session
        .liveliness()
        .declare_token(keys::alive_slave(&rig))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("declaring the liveliness token")?;
    let master_gone = Arc::new(AtomicBool::new(false));
    let gone = Arc::clone(&master_gone);
    let _alive_sub = session
        .liveliness()
        .declare_subscriber(keys::alive_master(&rig))
        .callback(move |sample| {
            let lost = sample.kind() == SampleKind::Delete;
            if lost {
                tracing::warn!("master liveliness token gone");
            }
            gone.store(lost, Ordering::Relaxed);
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("subscribing to the master's liveliness")?;

    // Publishers and the outbox thread.
    let state_key = keys::slave_state(&rig);
    let state_pub = session
        .declare_publisher(state_key.clone())
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("declaring publisher {state_key}"))?;
    let hb_pub = session
        .declare_publisher(keys::slave_heartbeat(&rig))
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::InteractiveHigh)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("declaring the heartbeat publisher")?;
    // Hand-over time control thread -> put returned, per state (preallocated, never grows).
    let sample_capacity = if cli.latency_samples.is_some() {
        sample_capacity(cli.station.duration, config.rate_hz)
    } else {
        0
    };
    let handover = Arc::new(Mutex::new((
        LatencyHistogram::new(),
        Vec::<HandoverSample>::with_capacity(sample_capacity),
    )));
    let pub_handover = Arc::clone(&handover);
    let (mut outbox, outbox_thread) = spawn_outbox_with(
        "slave-pub",
        vec![state_pub],
        1024,
        stop.clone(),
        // One state every `state_decimation` periods: the spin window's clock.
        config.publisher.options(
            1_000_000_000 / u64::from(config.rate_hz) * u64::from(config.state_decimation),
            &config.rt.cpus,
        ),
        move |frame, sent| {
            let ns = sent.done_ns.saturating_sub(frame.queued_ns);
            if let Ok(mut h) = pub_handover.lock() {
                h.0.record_ns(ns);
                if h.1.len() < h.1.capacity() {
                    h.1.push(HandoverSample {
                        state_seq: frame.seq,
                        total_ns: ns,
                        wake_ns: sent.picked_ns.saturating_sub(frame.queued_ns),
                        put_ns: sent.done_ns.saturating_sub(sent.picked_ns),
                    });
                }
            }
        },
    )?;
    let outbox_counters = Arc::clone(outbox.counters());

    // Heartbeat task, with the link health (control thread -> latest buffer -> here).
    let (mut health_w, mut health_r) = handover::latest(LinkHealthSnapshot::default());
    let mut health = LinkHealthReporter::declare(&session, &rig, StationRole::Slave, "master")
        .await
        .map_err(anyhow::Error::msg)?;
    let state_now = Arc::new(AtomicU8::new(0));
    let hb_state = Arc::clone(&state_now);
    let hb_stop = stop.clone();
    let hb_period = Duration::from_secs_f64(1.0 / config.heartbeat_hz);
    let heartbeat = tokio::spawn(async move {
        let mut seq = 0;
        let mut tick = tokio::time::interval(hb_period);
        while !hb_stop.is_stopped() {
            tick.tick().await;
            let snapshot = health_r.read();
            if snapshot.is_published() {
                health.publish(&snapshot.value).await;
            }
            seq += 1;
            let state = TeleopState::ALL[usize::from(hb_state.load(Ordering::Relaxed)).min(4)];
            let hb = Heartbeat {
                role: StationRole::Slave,
                seq,
                sent_ns: unix_time_ns(),
                state,
                fault: None,
            };
            if let Ok(bytes) = protocol::encode_to_vec(&Message::Heartbeat(hb)) {
                let _ = hb_pub.put(bytes).await;
            }
        }
    });

    // Recorder feeder.
    let (mut rec_tx, rec_rx) = handover::ring::<RecEvent>(16_384)?;
    let feeder = match (rec_handle.clone(), channels) {
        (Some(h), Some(ch)) => Some(spawn_feeder(h, ch, rec_rx, stop.clone())?),
        _ => None,
    };

    // The robot: the simulated slave, or a driver over Zenoh; and the control core on it.
    let model = control::paper::slave();
    let seed = SVector::<f64, 2>::new(0.0, 0.4);
    let q0 = model
        .inverse_kinematics(&Vector2::from(config.initial_ee_m), &seed)
        .context("initial_ee_m")?;
    let (device, device_link): (Box<dyn SlaveRobot<2>>, _) = match config.robot {
        Robot::Sim => {
            let sim = SimSlaveRobot::new(model, q0, config.pd(), config.plant_substeps as usize);
            (Box::new(sim), None)
        }
        Robot::External => {
            let rule = LinkRule::new(config.watchdog_budget_ms, config.link_rule, config.rate_hz)?;
            let topics = DeviceTopics {
                joint_state: keys::robot_joint_state(&rig),
                command: keys::robot_command(&rig),
                thread: "slave-robot-pub",
                options: config
                    .publisher
                    .options(1_000_000_000 / u64::from(config.rate_hz), &config.rt.cpus),
                stop: stop.clone(),
            };
            let (external, link) = ExternalSlaveRobot::declare(&session, topics, rule, q0)
                .await
                .map_err(anyhow::Error::msg)?;
            (Box::new(external), Some(link))
        }
    };
    let mut core =
        SlaveCore::new(&config.core_params(), model, device).context("initialising the slave")?;

    // The control thread.
    let rate_hz = config.rate_hz;
    let rt_settings = config.rt.clone();
    let phase_lock = config.phase_lock().context("phase_lock_wait_us")?;
    let phase_lock_wait_us = phase_lock.map(|l| l.target_wait_ns() as f64 * 1e-3);
    let duration = cli.station.duration;
    let decimation = u64::from(config.state_decimation);
    let rec_decimation = u64::from(config.record_decimation);
    let rt_stop = stop.clone();
    let rt_state = Arc::clone(&state_now);
    let rt_gone = Arc::clone(&master_gone);
    let rt_counters = Arc::clone(&sp_counters);
    let recording = feeder.is_some();
    // Setpoint read at the tick -> state handed to the outbox; allocated here, not on the
    // control thread.
    let mut processing = LatencyHistogram::new();
    let mut samples: Vec<SlaveSample> = Vec::with_capacity(sample_capacity);
    let rt_thread = thread::Builder::new()
        .name("slave-rt".into())
        .spawn(move || -> Result<_> {
            for w in apply_rt_settings(&rt_settings) {
                tracing::warn!("real-time setting refused: {w}");
            }
            let mut rt = RtLoop::new(rate_hz)?.with_stop_flag(rt_stop);
            let stats = rt.run_phased(|tick, shift| {
                if duration.is_some_and(|d| tick.t_s >= d) {
                    return std::ops::ControlFlow::Break(());
                }
                let mut input = SlaveInput {
                    setpoint: None,
                    setpoint_is_new: false,
                    arrival_s: 0.0,
                    now_s: tick.wake_ns as f64 * 1e-9,
                    master_gone: rt_gone.load(Ordering::Relaxed),
                    fault_reset: false,
                    disengage: false,
                    delivery_excess_s: rt_counters.take_delivery_excess_ns() as f64 * 1e-9,
                    now_unix_ns: unix_time_ns(),
                };
                while let Some(cmd) = cmd_rx.pop() {
                    match cmd {
                        OperatorCommand::ResetFault => input.fault_reset = true,
                        OperatorCommand::Disengage => input.disengage = true,
                        _ => {}
                    }
                }
                let s = sp_reader.read();
                // (setpoint seq, when it was read, how long it waited for this tick)
                let mut applied: Option<(u64, u64, u64)> = None;
                if s.is_published() {
                    input.setpoint = Some(s.value);
                    input.setpoint_is_new = s.is_new;
                    input.arrival_s = s.stamp_ns as f64 * 1e-9;
                    if s.is_new {
                        core.last_applied_seq = s.value.seq;
                        let now_unix = unix_time_ns();
                        core.age.record_ns(now_unix.saturating_sub(s.value.sent_ns));
                        let read_ns = monotonic_ns();
                        let wait_ns = read_ns.saturating_sub(s.stamp_ns);
                        core.tick_wait.record_ns(wait_ns);
                        if let Some(lock) = &phase_lock {
                            shift.request(lock.update(wait_ns));
                        }
                        applied = Some((s.value.seq, read_ns, wait_ns));
                    }
                }
                let out = core.step(tick.t_s, &input);
                rt_state.store(state_index(out.state), Ordering::Relaxed);
                if tick.cycle % HEALTH_EVERY_CYCLES == 0 {
                    health_w.publish(core.link().snapshot(
                        core.hold.counts.entries,
                        core.hold.counts.entries_without_link_fault,
                    ));
                }
                if tick.cycle % decimation == 0 {
                    let msg = core.state_message(&out, unix_time_ns());
                    if let Some((seq, read_ns, wait_ns)) = applied {
                        let processing_ns = monotonic_ns().saturating_sub(read_ns);
                        processing.record_ns(processing_ns);
                        if samples.len() < samples.capacity() {
                            samples.push(SlaveSample {
                                setpoint_seq: seq,
                                tick_wait_ns: wait_ns,
                                processing_ns,
                                state_seq: msg.seq,
                            });
                        }
                    }
                    outbox.send(0, &Message::SlaveState(msg));
                    if recording {
                        rec_tx.push(RecEvent::Tx(msg));
                    }
                }
                if recording {
                    if let Some(t) = out.transition {
                        rec_tx.push(RecEvent::Transition(t));
                    }
                    if tick.cycle % rec_decimation == 0 {
                        rec_tx.push(RecEvent::Tick {
                            t_s: tick.t_s,
                            out,
                            lateness_us: tick.lateness_ns as f64 * 1e-3,
                            last_seq: core.last_applied_seq,
                        });
                    }
                }
                std::ops::ControlFlow::Continue(())
            });
            Ok((stats, core, processing, samples))
        })
        .context("spawning the control thread")?;

    let joined = tokio::task::spawn_blocking(move || rt_thread.join())
        .await
        .context("waiting for the control thread")?;
    let (loop_stats, core, processing, samples) = match joined {
        Ok(r) => r?,
        Err(_) => bail!("the control thread panicked"),
    };
    stop.stop();
    let _ = outbox_thread.join();
    if let Some(f) = feeder {
        let _ = f.join();
    }
    let _ = heartbeat.await;
    let robot_rejected = device_link.map_or(0, station_runtime::device::DeviceLink::join);
    let rec_report = match recorder {
        Some(r) => Some(r.finish().context("finishing the recording")?),
        None => None,
    };
    let _ = session.close().await;

    let link = LinkSummary {
        rx: sp_counters.rx.load(Ordering::Relaxed),
        tx: outbox_counters.sent.load(Ordering::Relaxed),
        rejected: sp_counters.rejected(),
        rejected_by: sp_counters.rejected_by(),
        seq_gaps: sp_counters.seq_gaps.load(Ordering::Relaxed),
        latency_us: core.age.percentiles(),
    };
    let (handover_us, handover_samples) = match handover.lock() {
        Ok(mut h) => (h.0.percentiles(), std::mem::take(&mut h.1)),
        Err(_) => Default::default(),
    };
    if let Some(path) = &cli.latency_samples {
        write_latency_samples(path, &samples, &handover_samples)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let transitions = core.machine().log().to_vec();
    let tracking = core.tracking.summary();
    let summary = json!({
        "station": "slave",
        "rig": rig.as_str(),
        "final_state": core.machine().state(),
        "state_transitions": transitions,
        "loop": loop_stats,
        "link": link,
        "setpoint_tick_wait_us": core.tick_wait.percentiles(),
        "phase_lock": {
            "target_wait_us": phase_lock_wait_us,
            "shift_us": loop_stats.phase_shift_ns as f64 * 1e-3,
        },
        "setpoint_processing_us": processing.percentiles(),
        "state_publish_handover_us": handover_us,
        "tracking_error_m": tracking,
        "hold": core.hold,
        "link_rule": core.link_stats(),
        "ik_failures": core.ik_failures,
        "robot": config.robot.as_str(),
        "robot_rejected": robot_rejected,
        "robot_link_rule": core.robot_link().map(|l| *l.stats()),
        "initial_ee_m": config.initial_ee_m,
        "final_ee_m": core.ee(),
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
    let _ = writeln!(text, "== slave-station summary (rig {})", rig.as_str());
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
        "link      rx {} tx {} rejected {} {:?} seq gaps {}; setpoint age p50 {:.1} us p99 {:.1} us",
        link.rx,
        link.tx,
        link.rejected,
        link.rejected_by,
        link.seq_gaps,
        link.latency_us.p50,
        link.latency_us.p99
    );
    let _ = writeln!(
        text,
        "tracking  mean {:.3} mm, max {:.3} mm (while enabled)",
        tracking.mean * 1e3,
        tracking.max * 1e3
    );
    let _ = writeln!(
        text,
        "hold      {} entries ({} without a link fault), detect max {:.1} ms, drift max {:.3} mm, resume jump max {:.3} mm",
        core.hold.counts.entries,
        core.hold.counts.entries_without_link_fault,
        core.hold.counts.detect_ms_max,
        core.hold.drift_m_max * 1e3,
        core.hold.resume_jump_m_max * 1e3
    );
    write_link_rule(&mut text, &core.link_stats(), "master");
    write_transitions(&mut text, core.machine().state(), &transitions);
    print_ignoring_broken_pipe(&text);
    Ok(())
}

/// One applied setpoint, for `--latency-samples`.
#[derive(Clone, Copy)]
struct SlaveSample {
    setpoint_seq: u64,
    tick_wait_ns: u64,
    processing_ns: u64,
    state_seq: u64,
}

/// One published state, for `--latency-samples`: queued by the control thread -> `put`
/// returned (`total_ns`), split into the wait for the publisher thread (`wake_ns`: push,
/// wake-up) and the `put` itself (`put_ns`).
#[derive(Clone, Copy)]
struct HandoverSample {
    state_seq: u64,
    total_ns: u64,
    wake_ns: u64,
    put_ns: u64,
}

/// Room for every sample of a run of `duration` s (10 min when unbounded), capped at 4 M.
fn sample_capacity(duration: Option<f64>, rate_hz: u32) -> usize {
    let secs = duration.unwrap_or(600.0).clamp(0.0, 3600.0) + 2.0;
    ((secs * f64::from(rate_hz)) as usize).min(1 << 22)
}

/// CSV `setpoint_seq,tick_wait_ns,processing_ns,handover_ns,handover_wake_ns,handover_put_ns`
/// (the hand-over fields empty when unknown).
fn write_latency_samples(
    path: &std::path::Path,
    samples: &[SlaveSample],
    handover: &[HandoverSample],
) -> std::io::Result<()> {
    let by_state: std::collections::HashMap<u64, &HandoverSample> =
        handover.iter().map(|h| (h.state_seq, h)).collect();
    let mut text = String::with_capacity(samples.len() * 48 + 96);
    text.push_str(
        "setpoint_seq,tick_wait_ns,processing_ns,handover_ns,handover_wake_ns,handover_put_ns\n",
    );
    for s in samples {
        let _ = write!(
            text,
            "{},{},{},",
            s.setpoint_seq, s.tick_wait_ns, s.processing_ns
        );
        if let Some(h) = by_state.get(&s.state_seq) {
            let _ = write!(text, "{},{},{}", h.total_ns, h.wake_ns, h.put_ns);
        } else {
            text.push_str(",,");
        }
        text.push('\n');
    }
    std::fs::write(path, text)
}

fn setpoint_json(sp: &Setpoint, arrival_mono_ns: u64) -> serde_json::Value {
    json!({
        "seq": sp.seq,
        "sent_ns": sp.sent_ns,
        "arrival_mono_ns": arrival_mono_ns,
        "position_m": sp.position_m,
        "velocity_mps": sp.velocity_mps,
        "engaged": sp.engaged,
        "clutch": sp.clutch,
        "master_state": sp.master_state.as_str(),
    })
}

#[derive(Clone, Copy)]
struct SlaveChannels {
    setpoint_rx: station_runtime::ChannelId,
    state_tx: station_runtime::ChannelId,
    internal: station_runtime::ChannelId,
    transitions: station_runtime::ChannelId,
    rejected: station_runtime::ChannelId,
}

impl SlaveChannels {
    fn new(r: &Recorder) -> Result<Self> {
        use JsonType::{Boolean, Integer, Number, NumberArray, String as Str};
        let setpoint_rx = r.add_channel(
            "/slave/setpoint_rx",
            "teleop.Setpoint",
            &json_schema_object(&[
                ("seq", Integer),
                ("sent_ns", Integer),
                ("arrival_mono_ns", Integer),
                ("position_m", NumberArray),
                ("velocity_mps", NumberArray),
                ("engaged", Boolean),
                ("clutch", Boolean),
                ("master_state", Str),
            ]),
        )?;
        let state_tx = r.add_channel(
            "/slave/state_tx",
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
            "/slave/internal",
            "teleop.SlaveInternal",
            &json_schema_object(&[
                ("t_s", Number),
                ("state", Str),
                ("link", Str),
                ("fresh", Boolean),
                ("budget_ms", Number),
                ("q_rad", NumberArray),
                ("qd_radps", NumberArray),
                ("ee_m", NumberArray),
                ("x_cmd_m", NumberArray),
                ("tracking_error_m", Number),
                ("alignment_error_m", Number),
                ("lateness_us", Number),
                ("last_applied_setpoint_seq", Integer),
            ]),
        )?;
        let transitions = r.add_channel(
            "/slave/transitions",
            "teleop.Transition",
            &json_schema_object(&[("t_s", Number), ("from", Str), ("to", Str), ("reason", Str)]),
        )?;
        let rejected = r.add_channel(
            "/slave/rejected",
            "teleop.Rejected",
            &json_schema_object(&[("reason", Str), ("len", Integer)]),
        )?;
        Ok(Self {
            setpoint_rx,
            state_tx,
            internal,
            transitions,
            rejected,
        })
    }
}

fn spawn_feeder(
    h: RecorderHandle,
    ch: SlaveChannels,
    rx: RingReceiver<RecEvent>,
    stop: StopFlag,
) -> Result<thread::JoinHandle<()>> {
    spawn_recorder_feeder("slave-rec", rx, stop, move |ev| {
        let now = unix_time_ns();
        let _ = match ev {
            RecEvent::Tick {
                t_s,
                out,
                lateness_us,
                last_seq,
            } => h.submit_json(
                ch.internal,
                now,
                &json!({
                    "t_s": t_s,
                    "state": out.state,
                    "link": out.link.as_str(),
                    "fresh": out.fresh,
                    "budget_ms": out.budget_s * 1e3,
                    "q_rad": out.q,
                    "qd_radps": out.qd,
                    "ee_m": out.ee,
                    "x_cmd_m": out.x_cmd,
                    "tracking_error_m": out.tracking_error_m,
                    "alignment_error_m": out.alignment_error_m,
                    "lateness_us": lateness_us,
                    "last_applied_setpoint_seq": last_seq,
                }),
            ),
            RecEvent::Tx(s) => h.submit_json(
                ch.state_tx,
                now,
                &json!({
                    "seq": s.seq,
                    "sent_ns": s.sent_ns,
                    "q_rad": s.q_rad.as_slice(),
                    "qd_radps": s.qd_radps.as_slice(),
                    "ee_position_m": s.ee_position_m,
                    "manipulability": s.manipulability.to_array(),
                    "state": s.state.as_str(),
                    "last_applied_setpoint_seq": s.last_applied_setpoint_seq,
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
