//! Slave station: receives setpoints over Zenoh, runs the slave's position control (IK, then a
//! joint target for its robot: the simulated slave's joint PD and plant, or an external robot
//! driver over Zenoh) in a dedicated real-time thread and publishes its state.
//!
//! ```text
//! zenoh rx thread --(decode, check, handover::latest)--> control thread (RtLoop)
//!                                        | link rule, teleop::slave::SlaveCore on its robot
//!     publisher thread <--(outbox ring: encoded frames)-----+
//!     robot publisher  <--(outbox ring: joint commands; external robot only)
//!     recorder feeder  <--(ring: Copy events)---------------+
//! ```
//!
//! `slave-station --listen tcp/127.0.0.1:7447` runs the paper's slave with no config file;
//! `--robot external` drives a robot driver on `teleop/<rig>/slave/robot/{joint_state,command}`.
//! This file is the configuration; `station_runtime::skeleton` runs the station around the
//! control step of `step.rs`, and `summary.rs` adds the slave's summary lines.

mod config;
mod step;
mod summary;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result};
use clap::Parser;
use protocol::keys::{self, Rig};
use protocol::{Setpoint, SlaveState, StationRole};
use station_runtime::net::NetArgs;
use station_runtime::probe::{sample_capacity, write_slave_samples};
use station_runtime::records::ArrivedSetpoint;
use station_runtime::skeleton::{Accepted, ControlSpec, InputSpec, OutputSpec, Station, StepIo};
use station_runtime::station::{StationArgs, configure, init_tracing, station_tokio_runtime};
use teleop::gate::{Admission, Reception, SetpointGate};
use teleop::playout::Playout;
use teleop::session::Admitted;
use teleop::stats::LatencyHistogram;

use crate::config::{Robot, SlaveConfig};
use crate::step::{SlaveChannels, SlaveControl};

/// Slave station of the teleoperation pair.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    station: StationArgs,
    /// Simulated slave or an external robot driver over Zenoh (overrides the config file).
    #[arg(long, value_enum)]
    robot: Option<Robot>,
    #[command(flatten)]
    net: NetArgs,
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    let robot = cli.robot;
    let own_flags = |c: &mut SlaveConfig| c.robot = robot.unwrap_or(c.robot);
    let Some((config, rig)) = configure(&cli.station, own_flags)? else {
        return Ok(());
    };
    let runtime = station_tokio_runtime().context("starting the tokio runtime")?;
    runtime.block_on(run(cli, config, rig))
}

async fn run(cli: Cli, config: SlaveConfig, rig: Rig) -> Result<()> {
    let record = cli.station.record.as_deref();
    let mut st = Station::open(
        StationRole::Slave,
        rig.clone(),
        &cli.net.secure_if(config.require_secure),
        record,
    )
    .await?;
    let channels = st.channels(SlaveChannels::add)?;

    // The master's liveliness: nothing binds without it, and its loss ends the session.
    let peer = st.watch_peer("master liveliness token gone", None).await?;
    // Setpoints: out of the workspace, not of the followed live master session (replayed, a
    // second master, a lost master's), or queued behind an outage (e.g. a TCP backlog after a
    // cut), never applied; a fresh one's delivery excess feeds the link rule's noise estimate.
    let mut gate = SetpointGate::new(control::paper::slave());
    let master_session = Arc::new(AtomicU64::new(0));
    let followed = Arc::clone(&master_session);
    let presence = peer.clone();
    let spec = InputSpec {
        key: keys::setpoint(&rig),
        what: "setpoint",
        record: channels.map(|c| c.setpoint_rx),
        record_as: |sp: &Setpoint, at| ArrivedSetpoint {
            setpoint: *sp,
            arrival_mono_ns: at.mono_ns,
        },
        log_decode_error: false,
        arrivals: teleop::playout::CAPACITY,
    };
    let setpoints = st
        .input(spec, move |sp, at, counters| {
            let before = gate.rebaselines();
            let rx = Reception {
                unix_ns: at.unix_ns,
                mono_ns: at.mono_ns,
                peer: presence.presence(),
            };
            let admitted = gate.admit(sp, &rx);
            if gate.rebaselines() > before {
                counters.note_delay_rebaseline();
            }
            let now = gate.master_session();
            let was = followed.swap(now, Ordering::Relaxed);
            if let Ok(Admission {
                session: Admitted::Bound { previous },
                ..
            }) = admitted
            {
                match previous {
                    Some(p) => tracing::warn!(
                        "following master session {now:x}: session {p:x} was silent for {} s",
                        teleop::session::SESSION_TAKEOVER.as_secs()
                    ),
                    None => tracing::info!("following master session {now:x}"),
                }
            } else if was != 0 && now == 0 {
                tracing::warn!(
                    "master session {was:x} ended (its liveliness token went away): only a \
                     new session of a live master is followed"
                );
            }
            admitted.map(|a| Accepted::with_excess(a.excess_ns))
        })
        .await?;
    let commands = st.operator_commands(false).await?;

    // States, one every `state_decimation` periods (the spin window's clock), and their
    // hand-over samples (preallocated, never grow).
    let duration = cli.station.duration;
    let samples = sample_capacity(
        cli.station.latency_samples.is_some(),
        duration,
        config.rate_hz,
    );
    let period_ns = 1_000_000_000 / u64::from(config.rate_hz);
    let spec = OutputSpec {
        key: keys::slave_state(&rig),
        thread: "slave-pub",
        options: config.publisher.options(
            period_ns * u64::from(config.state_decimation),
            &config.rt.cpus,
        ),
        handover_samples: samples,
    };
    let (states, handovers) = st.output::<SlaveState>(spec, |_, _| {}).await?;
    let every = config.record_decimation;
    let rec = st.feeder("slave-rec", channels, every, step::record)?;

    let core = step::core(&mut st, &config).await?;
    let phase_lock = config.phase_lock().context("phase_lock_wait_us")?;
    let phase_lock_wait_us = phase_lock.map(|l| l.target_wait_ns() as f64 * 1e-3);
    let control = SlaveControl {
        core,
        io: StepIo::new(setpoints, commands, peer, states, rec),
        master_session,
        phase_lock,
        decimation: u64::from(config.state_decimation),
        // Allocated here, not on the control thread.
        processing: LatencyHistogram::new(),
        samples: Vec::with_capacity(samples),
        playout: Playout::new(config.playout, period_ns),
        released: None,
    };
    let spec = ControlSpec {
        thread: "slave-rt",
        rate_hz: config.rate_hz,
        rt: config.rt.clone(),
        duration_s: duration,
        heartbeat_hz: config.heartbeat_hz,
        health_peer: "master",
        round_trips: None,
    };
    let fin = st.run(spec, (), control).await?;
    if let Some(path) = &cli.station.latency_samples {
        write_slave_samples(path, &fin.step.samples, &handovers.take_samples())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let path = cli.station.summary.as_deref();
    summary::write(
        path,
        &config,
        &fin,
        handovers.percentiles(),
        phase_lock_wait_us,
    )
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
