//! Master station: runs the (simulated or external) master robot and its null-space controller
//! in a dedicated real-time thread, publishes setpoints over Zenoh and uses the slave's state
//! (its manipulability ellipsoid for the TMI, its state machine for alignment).
//!
//! ```text
//! zenoh rx thread --(slave state: decode, handover::latest)--> control thread (RtLoop)
//!                                                   | teleop::master::MasterCore on its device
//!        publisher thread <--(outbox ring: setpoints)-------+
//!        device publisher <--(outbox ring: torques; external device only)
//!        recorder feeder  <--(ring: Copy events)------------+
//! ```
//!
//! This file is the configuration; `station_runtime::skeleton` runs the station around the
//! control step of `step.rs`, and `summary.rs` adds the master's summary lines.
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
//! station in FAULT (`peer_fault`, see `teleop::master`).

mod config;
mod step;
mod summary;

use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Parser;
use control::PacedOperator;
use control::nalgebra::SVector;
use protocol::StationRole;
use protocol::keys::{self, Rig};
use station_runtime::net::NetArgs;
use station_runtime::probe::{RoundTrips, sample_capacity, write_round_trips};
use station_runtime::skeleton::{ControlSpec, Station, StepIo};
use station_runtime::station::{StationArgs, configure, init_tracing, station_tokio_runtime};

use crate::config::{Device, MasterConfig, Mode};
use crate::step::{MasterBeat, MasterChannels, MasterControl, MasterFlags};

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
    #[command(flatten)]
    net: NetArgs,
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    let own_flags = |c: &mut MasterConfig| {
        if let Some(m) = cli.master_mode {
            c.mode = m;
        }
        if let Some(d) = cli.device {
            c.device = d;
        }
        if let Some(p) = &cli.path {
            c.operator.path_csv.clone_from(p);
        }
        if cli.no_auto_engage {
            c.auto_engage = false;
        }
    };
    let Some((config, rig)) = configure(&cli.station, own_flags)? else {
        return Ok(());
    };
    let operator = config.operator()?;
    let runtime = station_tokio_runtime().context("starting the tokio runtime")?;
    let q0 = control::paper::MASTER_Q0;
    match config.mode {
        Mode::Tmi | Mode::Yoshikawa => {
            let robot = control::paper::master();
            let seed = SVector::from(q0);
            runtime.block_on(run(cli, config, rig, robot, seed, operator))
        }
        Mode::Rehab => {
            let (robot, seed) = (control::paper::rehab(), SVector::from([q0[0], q0[1]]));
            runtime.block_on(run(cli, config, rig, robot, seed, operator))
        }
    }
}

async fn run<const N: usize>(
    cli: Cli,
    config: MasterConfig,
    rig: Rig,
    robot: control::PlanarRobot<N>,
    seed: SVector<f64, N>,
    operator: Option<PacedOperator>,
) -> Result<()> {
    let record = cli.station.record.as_deref();
    let mut st = Station::open(
        StationRole::Master,
        rig.clone(),
        &cli.net.secure_if(config.require_secure),
        record,
    )
    .await?;
    let channels = st.channels(MasterChannels::add)?;
    let duration = cli.station.duration;
    let samples = sample_capacity(
        cli.station.latency_samples.is_some(),
        duration,
        config.rate_hz,
    );
    let round_trips = Arc::new(RoundTrips::new(samples));
    let peer = st
        .watch_peer(
            "slave lost: its liveliness token is gone",
            Some("slave alive"),
        )
        .await?;
    let slave = step::slave_states(&mut st, channels, &round_trips, &peer).await?;
    let commands = st.operator_commands(true).await?;
    // One setpoint per period: the spin window's clock (the device's publisher too).
    let period_ns = 1_000_000_000 / u64::from(config.rate_hz);
    let options = config.publisher.options(period_ns, &config.rt.cpus);
    let core = step::core(&mut st, &config, robot, seed, operator, options.clone()).await?;
    let (setpoints, handovers) = step::setpoints(&mut st, channels, &round_trips, options).await?;
    let every = config.record_decimation;
    let rec = st.feeder("master-rec", channels, every, step::record)?;

    let flags = Arc::new(MasterFlags::default());
    let (state_key, tmi) = (keys::slave_state(&rig), config.mode == Mode::Tmi);
    let beat = MasterBeat::new(
        Arc::clone(&slave.counters),
        state_key,
        Arc::clone(&flags),
        tmi,
    );
    let control = MasterControl {
        core,
        io: StepIo::new(slave, commands, peer.clone(), setpoints, rec),
        flags,
    };
    let spec = ControlSpec {
        thread: "master-rt",
        rate_hz: config.rate_hz,
        rt: config.rt.clone(),
        duration_s: duration,
        heartbeat_hz: config.heartbeat_hz,
        health_peer: match config.device {
            Device::Sim => "slave",
            Device::External => "slave or device",
        },
        round_trips: Some(Arc::clone(&round_trips)),
    };
    let fin = st.run(spec, beat, control).await?;
    if let Some(path) = &cli.station.latency_samples {
        write_round_trips(path, &round_trips.take_samples())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let measured = summary::Measured {
        round_trip_us: round_trips.percentiles(),
        handover_us: handovers.percentiles(),
        slave_lost: peer.lost_events(),
    };
    summary::write(cli.station.summary.as_deref(), &config, &fin, &measured)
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
