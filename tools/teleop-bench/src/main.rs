//! `teleop-bench`: the stations' setpoint -> slave-state round trip against a bare Zenoh
//! ping-pong with the same QoS, payload sizes, rate and endpoints, in one run on one machine
//! (see the crate's README).
//!
//! ```sh
//! cargo build --release --workspace --bins
//! cargo run --release -p teleop-bench -- --duration 10 --runs 3 \
//!     --out target/bench/teleop-bench.json
//! ```
//!
//! It is a measurement, not a test and not a tool for a real rig: it only starts and measures
//! its own processes (the bare ping and pong, the real station binaries) on 127.0.0.1 with
//! free ports, each of which stops by itself. It must not run two phases at once, and must
//! not write anywhere but its temporary directory, `--keep` and `--out` (the stations'
//! configurations for each variant are written there). It reports whether each target is
//! met; a missed target is not an error.
//!
//! Each run has three phases, one after the other (never concurrently: the machine has two
//! cores):
//!
//! 1. **bare A**: `teleop-bench pong` (a child process, listens on `tcp/127.0.0.1:<free>`)
//!    and `teleop-bench ping` (a child process, connects). Ping puts an encoded
//!    `protocol::Setpoint` at 1 kHz from a `station_runtime::rt::RtLoop` thread; pong decodes
//!    it in its subscriber callback and at once puts an encoded `protocol::SlaveState` whose
//!    `last_applied_setpoint_seq` is that setpoint's `seq`. Both publishers use the stations'
//!    QoS: `CongestionControl::Drop`, `Priority::RealTime`, `express(true)`, default
//!    reliability (reliable). Round trip = put of the setpoint returned -> callback receiving
//!    the acknowledging state (the same two instants the master stamps).
//! 2. **stations**: the real `slave-station` (listens) and `master-station` (connects) with
//!    `--record`, `--summary` and `--latency-samples`, at the same rate; the slave starts next
//!    to the W path's first point so alignment is short. Samples before the master entered
//!    ENABLED are dropped.
//! 3. **bare B**: the ping-pong again, so a change of machine load during the run shows as a
//!    difference between A and B. The bare figures pool A and B.
//!
//! With the `router` variant the stations of that phase are both zenoh clients of a
//! `teleop-bench router` process (`router.rs`), and the run has a fourth phase after bare A,
//! **bare via router**: the same ping-pong, ping and pong both clients of a router of their
//! own, so that the router's cost shows for zenoh alone and for the stations side by side.
//!
//! With the `secure` variant the stations of that phase run the secure profile
//! (`teleop-certs init` for a rig of the run's own: QUIC with mutual TLS 1.3, access control
//! denying by default, `--require-secure`), and the run has a phase after bare A, **bare
//! secure**: the same ping-pong on that profile (ping with the master's certificate and
//! configuration, pong with the slave's, on the rig's setpoint and slave-state keys, which
//! its access control allows), so the cost of security shows for zenoh alone (bare secure
//! against bare) and for the stations (`secure` against `default`) in one run.
//!
//! The station round trip minus the slave's tick wait is computed **sample by sample**: the
//! master's per-setpoint round trip joined by setpoint `seq` with the slave's tick wait of the
//! same setpoint. The binaries are found next to this executable (`target/<profile>/`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use integration_tests::{
    SLAVE_NEAR_START_TOML, free_port, free_udp_port, read_json, start_slave, write_file,
};
use protocol::keys::{self, Rig};
use protocol::{
    JointVec, MAX_MESSAGE_LEN, Message, Setpoint, SlaveState, Spd2, TeleopState, decode_as, encode,
};
use serde::Serialize;
use station_runtime::net::{Mode, NetArgs, Transport};
use station_runtime::probe::{RoundTrips, read_round_trips, read_slave_samples, write_round_trips};
use station_runtime::recorder::unix_time_ns;
use station_runtime::rt::{RtLoop, StopFlag, monotonic_ns};
use station_runtime::station::{init_tracing, station_tokio_runtime, stop_on_signals, write_json};
use teleop::stats::{LatencyHistogram, Percentiles};
use teleop_certs::{InitOptions, ProfileFiles, Role};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

mod flood;
mod router;

/// Station round trip vs bare Zenoh ping-pong, side by side.
#[derive(Debug, Parser)]
#[command(about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the benchmark (the default).
    Run(RunArgs),
    /// Internal: the bare ping side (connects, sends setpoints, measures round trips).
    #[command(hide = true)]
    Ping(PingArgs),
    /// Internal: the bare pong side (listens, answers from its subscriber callback).
    #[command(hide = true)]
    Pong(PongArgs),
    /// A Zenoh router (stations in `--mode client` connect to it; the `router` variant's):
    /// listens on `--listen`, multicast scouting off, until SIGINT/SIGTERM or `--duration`.
    Router(router::RouterArgs),
    /// A hostile peer: floods a rig's keys with random bytes, oversized payloads,
    /// valid-looking setpoints of fresh sessions, a replayed setpoint and foreign slave
    /// states, as fast as the link takes them (or at `--rate`), and prints what it put.
    Flood(flood::FloodArgs),
}

#[derive(Debug, Clone, Args)]
struct RunArgs {
    /// Seconds measured per phase (bare ping-pong; stations in ENABLED).
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Number of runs (each: bare A, stations, bare B); medians and spread across runs.
    #[arg(long, default_value_t = 1)]
    runs: u32,
    /// Control / ping rate, Hz.
    #[arg(long, default_value_t = 1000)]
    rate_hz: u32,
    /// Seconds of bare ping-pong samples dropped at the start (session set-up).
    #[arg(long, default_value_t = 1.0)]
    warmup: f64,
    /// Write the results as JSON here (and Markdown next to it, `.md`).
    #[arg(long, value_name = "FILE.json")]
    out: Option<PathBuf>,
    /// Keep every run's files (summaries, samples, recordings, logs) under this directory.
    #[arg(long, value_name = "DIR")]
    keep: Option<PathBuf>,
    /// Publisher spin window of both stations, us (`[publisher] spin_us` in the station
    /// configs the bench writes); 0 = park, the stations' default.
    #[arg(long, default_value_t = 0)]
    publisher_spin_us: u32,
    /// The slave's playout buffer at most this long, ms (`[playout] max_ms`; 0 turns it off,
    /// as before the buffer existed). Default: the shipped 40 ms, which on a noisy host
    /// engages on the host's own jitter and adds its delay to the round trip on purpose.
    #[arg(long, value_name = "MS")]
    playout_max_ms: Option<f64>,
    /// Station configurations measured side by side in every run, comma-separated:
    /// `default` (no real-time settings: control and publisher threads unpinned), `pinned`
    /// (each station's control thread pinned to its own CPU, `[rt] cpus`, its publisher thread
    /// with it: the `[publisher] cpus = "control"` default), `pinned-apart` (the control
    /// threads pinned as in `pinned`, the publisher threads not: `cpus = "inherit"`), `shared`
    /// (both stations' control and publisher threads on the slave's CPU), `unlocked` (the
    /// defaults with the slave's loop free-running: `phase_lock_wait_us = 0`), `router` (the
    /// defaults, but both stations in `--mode client` connected to a `teleop-bench router`
    /// process instead of to each other; the run then also measures the bare ping-pong through
    /// such a router), `secure` (the defaults on the secure profile: QUIC with mutual TLS,
    /// access control, `--require-secure`; the run then also measures the bare ping-pong on
    /// that profile).
    #[arg(long, value_delimiter = ',', default_value = "default,unlocked")]
    variants: Vec<Variant>,
    /// Zenoh transport of every session of the run, bare and stations alike (the stations'
    /// `--transport`; their default is low-latency).
    #[arg(long, value_enum, default_value = "low-latency")]
    transport: Transport,
    /// A zenoh config change `KEY:VALUE` for every session of the run, bare and stations
    /// alike (repeatable).
    #[arg(long, value_name = "KEY:VALUE")]
    cfg: Vec<String>,
}

/// A station configuration the bench measures (see `--variants`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Variant {
    /// Defaults: nothing pinned.
    Default,
    /// Control thread pinned to one CPU per station, publisher thread on the same CPU.
    Pinned,
    /// Control thread pinned, publisher thread unpinned.
    PinnedApart,
    /// Both stations' control and publisher threads pinned to one and the same CPU.
    Shared,
    /// Defaults, but the slave's loop free-running (`phase_lock_wait_us = 0`).
    Unlocked,
    /// Defaults, but both stations zenoh clients of a `teleop-bench router` process.
    Router,
    /// Defaults on the secure profile (QUIC, mutual TLS 1.3, access control).
    Secure,
}

impl Variant {
    fn name(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::Pinned => "pinned",
            Self::PinnedApart => "pinned-apart",
            Self::Shared => "shared",
            Self::Unlocked => "unlocked",
            Self::Router => "router",
            Self::Secure => "secure",
        }
    }

    /// The slave's and the master's config files for this variant (the slave always starts
    /// next to the W path). Nothing is added for `default` without a spin window, so that run
    /// is the shipped configuration.
    fn configs(self, spin_us: u32) -> (String, String) {
        let (master_cpu, slave_cpu) = station_cpus();
        let master_cpu = if self == Self::Shared {
            slave_cpu
        } else {
            master_cpu
        };
        // Top-level keys come before any table.
        let unlocked = if self == Self::Unlocked {
            "phase_lock_wait_us = 0\n"
        } else {
            ""
        };
        (
            format!(
                "{SLAVE_NEAR_START_TOML}{unlocked}{}",
                self.tables(slave_cpu, spin_us)
            ),
            self.tables(master_cpu, spin_us),
        )
    }

    /// The `[rt]` and `[publisher]` tables of a station whose control CPU is `cpu`.
    fn tables(self, cpu: usize, spin_us: u32) -> String {
        let mut publisher = Vec::new();
        if spin_us > 0 {
            publisher.push(format!("spin_us = {spin_us}"));
        }
        if self == Self::PinnedApart {
            publisher.push("cpus = \"inherit\"".to_owned());
        }
        let mut t = String::new();
        if matches!(self, Self::Pinned | Self::PinnedApart | Self::Shared) {
            t.push_str(&format!("\n[rt]\ncpus = [{cpu}]\n"));
        }
        if !publisher.is_empty() {
            t.push_str(&format!("\n[publisher]\n{}\n", publisher.join("\n")));
        }
        t
    }
}

#[derive(Debug, Args)]
struct PingArgs {
    /// Where pong listens (or the router), unless `--config` names it.
    #[arg(long, required_unless_present = "config")]
    connect: Option<String>,
    /// A zenoh configuration file (the secure profile's `master.json5`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Put on this rig's setpoint key and take its slave-state key (what the secure profile's
    /// access control lets the master do) instead of `KEY/ping` and `KEY/pong`.
    #[arg(long)]
    rig: Option<String>,
    /// Zenoh mode (peer unless given: `client` through a router).
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long)]
    cfg: Vec<String>,
    #[arg(long)]
    key: String,
    #[arg(long)]
    duration: f64,
    #[arg(long)]
    rate_hz: u32,
    /// CSV of `setpoint_seq,rtt_ns`.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
struct PongArgs {
    /// Where it listens (peer to peer), or
    #[arg(long, required_unless_present_any = ["connect", "config"])]
    listen: Option<String>,
    /// the router it connects to (with `--mode client`), or
    #[arg(long)]
    connect: Option<String>,
    /// a zenoh configuration file (the secure profile's `slave.json5`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Take this rig's setpoint key and put on its slave-state key (what the secure profile's
    /// access control lets the slave do) instead of `KEY/ping` and `KEY/pong`.
    #[arg(long)]
    rig: Option<String>,
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long)]
    cfg: Vec<String>,
    #[arg(long)]
    key: String,
    /// Longest lifetime, s (the parent stops it with SIGTERM before).
    #[arg(long)]
    duration: f64,
    /// Write the percentiles of its `put` durations here (JSON) at exit.
    #[arg(long)]
    put_out: PathBuf,
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Ping(a)) => tokio_rt()?.block_on(ping(a)),
        Some(Command::Pong(a)) => tokio_rt()?.block_on(pong(a)),
        Some(Command::Router(a)) => tokio_rt()?.block_on(router::router(a)),
        Some(Command::Flood(a)) => tokio_rt()?.block_on(flood::flood(a)),
        Some(Command::Run(a)) => run(&a),
        None => run(&cli.run),
    }
}

/// The stations' runtime shape: tokio with two workers, zenoh on top.
fn tokio_rt() -> Result<tokio::runtime::Runtime> {
    station_tokio_runtime().context("starting the tokio runtime")
}

// ---------------------------------------------------------------- bare ping-pong

/// A setpoint as the master sends it while ENABLED (same encoded size).
fn sample_setpoint(seq: u64) -> Setpoint {
    Setpoint {
        seq,
        sent_ns: unix_time_ns(),
        position_m: [0.415, 0.115],
        velocity_mps: [0.02, 0.0],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        // A random session id is a 9- or 10-byte varint, as this one.
        session: 0x9e37_79b9_7f4a_7c15,
    }
}

/// A state as the 2-DoF slave sends it while ENABLED (same encoded size).
fn sample_state() -> SlaveState {
    SlaveState {
        seq: 0,
        sent_ns: 0,
        q_rad: JointVec::from_slice(&[0.3, 1.2]).unwrap_or_default(),
        qd_radps: JointVec::from_slice(&[0.01, -0.02]).unwrap_or_default(),
        ee_position_m: [0.415, 0.115],
        manipulability: Spd2::new(0.02, 0.001, 0.03).unwrap_or(Spd2::IDENTITY),
        state: TeleopState::Enabled,
        last_applied_setpoint_seq: 0,
        fault: None,
        session: 0xbf58_476d_1ce4_e5b9,
        master_session: 0x9e37_79b9_7f4a_7c15,
    }
}

/// Encoded sizes of the two payloads, for the report.
fn payload_sizes() -> (usize, usize) {
    let mut buf = [0u8; MAX_MESSAGE_LEN];
    let sp = encode(&Message::Setpoint(sample_setpoint(1)), &mut buf).unwrap_or(0);
    let st = encode(&Message::SlaveState(sample_state()), &mut buf).unwrap_or(0);
    (sp, st)
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// The ping side's (put, subscription) keys: `KEY/ping` and `KEY/pong`, or with a rig the
/// stations' own setpoint and slave-state keys, subscribed the way the stations subscribe.
fn ping_keys(key: &str, rig: Option<&str>) -> Result<(String, String)> {
    Ok(match rig {
        Some(r) => {
            let rig = Rig::new(r).with_context(|| format!("--rig {r}"))?;
            (
                keys::setpoint(&rig),
                keys::subscription(&keys::slave_state(&rig)),
            )
        }
        None => (format!("{key}/ping"), format!("{key}/pong")),
    })
}

/// The pong side's (put, subscription) keys, the mirror of [`ping_keys`].
fn pong_keys(key: &str, rig: Option<&str>) -> Result<(String, String)> {
    Ok(match rig {
        Some(r) => {
            let rig = Rig::new(r).with_context(|| format!("--rig {r}"))?;
            (
                keys::slave_state(&rig),
                keys::subscription(&keys::setpoint(&rig)),
            )
        }
        None => (format!("{key}/pong"), format!("{key}/ping")),
    })
}

async fn ping(a: PingArgs) -> Result<()> {
    let net = NetArgs {
        config: a.config.clone(),
        mode: a.mode,
        connect: a.connect.iter().cloned().collect(),
        transport: Some(a.transport),
        cfg: a.cfg.clone(),
        ..NetArgs::default()
    };
    let (put_key, sub_key) = ping_keys(&a.key, a.rig.as_deref())?;
    let session = net.open().await?;
    let publisher = session
        .declare_publisher(put_key)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(zerr)?;
    let capacity = ((a.duration + 2.0) * f64::from(a.rate_hz)) as usize;
    let times = Arc::new(RoundTrips::new(capacity));
    let acks = Arc::clone(&times);
    let _sub = session
        .declare_subscriber(sub_key)
        .callback(move |sample| {
            let now = monotonic_ns();
            if let Ok(st) = decode_as::<SlaveState>(&sample.payload().to_bytes()) {
                acks.acked(st.last_applied_setpoint_seq, now);
            }
        })
        .await
        .map_err(zerr)?;
    // Wait until the pong's subscriber is known (at most 5 s); the warm-up covers the rest.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) {
        if publisher
            .matching_status()
            .await
            .map(|m| m.matching())
            .unwrap_or(false)
        {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let rate = a.rate_hz;
    let duration = a.duration;
    let sends = Arc::clone(&times);
    let rt_thread = std::thread::Builder::new().name("ping-rt".into()).spawn(
        move || -> Result<(u64, Percentiles)> {
            let mut rt = RtLoop::new(rate)?;
            let mut buf = [0u8; MAX_MESSAGE_LEN];
            let mut seq = 0;
            let mut put_errors = 0;
            // How long one put takes (also part of the stations' publisher hand-over).
            let mut put_time = LatencyHistogram::new();
            rt.run(|tick| {
                if tick.t_s >= duration {
                    return std::ops::ControlFlow::Break(());
                }
                seq += 1;
                if let Ok(n) = encode(&Message::Setpoint(sample_setpoint(seq)), &mut buf) {
                    let before = monotonic_ns();
                    if publisher.put(&buf[..n]).wait().is_ok() {
                        let after = monotonic_ns();
                        sends.sent(seq, after);
                        put_time.record_ns(after.saturating_sub(before));
                    } else {
                        put_errors += 1;
                    }
                }
                std::ops::ControlFlow::Continue(())
            });
            Ok((put_errors, put_time.percentiles()))
        },
    )?;
    let (put_errors, put_time) = tokio::task::spawn_blocking(move || rt_thread.join())
        .await?
        .map_err(|_| anyhow::anyhow!("ping thread panicked"))??;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let samples = times.take_samples();
    let _ = session.close().await;
    if put_errors > 0 {
        eprintln!("{put_errors} ping puts failed");
    }
    write_json(&a.out.with_extension("put.json"), &put_time)?;
    write_round_trips(&a.out, &samples).with_context(|| format!("writing {}", a.out.display()))
}

async fn pong(a: PongArgs) -> Result<()> {
    let stop = StopFlag::new();
    stop_on_signals(stop.clone())?;
    let net = NetArgs {
        config: a.config.clone(),
        mode: a.mode,
        listen: a.listen.iter().cloned().collect(),
        connect: a.connect.iter().cloned().collect(),
        transport: Some(a.transport),
        cfg: a.cfg.clone(),
        ..NetArgs::default()
    };
    let (put_key, sub_key) = pong_keys(&a.key, a.rig.as_deref())?;
    let session = net.open().await?;
    let publisher = session
        .declare_publisher(put_key)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .await
        .map_err(zerr)?;
    let state_seq = AtomicU64::new(0);
    let template = sample_state();
    // How long the answering put takes (the counterpart of the slave's put).
    let put_time = Arc::new(Mutex::new(LatencyHistogram::new()));
    let cb_put_time = Arc::clone(&put_time);
    let _sub = session
        .declare_subscriber(sub_key)
        .callback(move |sample| {
            if let Ok(sp) = decode_as::<Setpoint>(&sample.payload().to_bytes()) {
                let mut st = template;
                st.seq = state_seq.fetch_add(1, Ordering::Relaxed) + 1;
                st.sent_ns = unix_time_ns();
                st.last_applied_setpoint_seq = sp.seq;
                let mut buf = [0u8; MAX_MESSAGE_LEN];
                if let Ok(n) = encode(&Message::SlaveState(st), &mut buf) {
                    let before = monotonic_ns();
                    if publisher.put(&buf[..n]).wait().is_ok() {
                        if let Ok(mut h) = cb_put_time.lock() {
                            h.record_ns(monotonic_ns().saturating_sub(before));
                        }
                    }
                }
            }
        })
        .await
        .map_err(zerr)?;
    let t0 = Instant::now();
    while !stop.is_stopped() && t0.elapsed().as_secs_f64() < a.duration {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let _ = session.close().await;
    let put = put_time.lock().map(|h| h.percentiles()).unwrap_or_default();
    write_json(&a.put_out, &put).with_context(|| format!("writing {}", a.put_out.display()))
}

// ---------------------------------------------------------------- orchestration

fn self_exe() -> Result<PathBuf> {
    std::env::current_exe().context("locating teleop-bench")
}

fn start_self(name: &str, args: &[String], dir: &Path) -> Result<std::process::Child> {
    std::process::Command::new(self_exe()?)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(dir.join(format!("{name}.stdout")))?)
        .stderr(std::fs::File::create(dir.join(format!("{name}.stderr")))?)
        .spawn()
        .with_context(|| format!("starting teleop-bench {name}"))
}

/// Kills a child on drop (a failed phase leaves nothing behind).
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn wait_child(c: &mut std::process::Child, timeout: Duration, name: &str) -> Result<()> {
    let t0 = Instant::now();
    loop {
        if let Some(status) = c.try_wait()? {
            if status.success() {
                return Ok(());
            }
            bail!("{name} exited with {status}");
        }
        if t0.elapsed() > timeout {
            bail!("{name} did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A samples CSV read by `read` (see `station_runtime::probe`), with the path in the error.
fn read_samples<T>(path: &Path, read: fn(&Path) -> std::io::Result<Vec<T>>) -> Result<Vec<T>> {
    read(path).with_context(|| format!("reading {}", path.display()))
}

/// `args` followed by `--transport` and a `--cfg KEY:VALUE` pair per `--cfg` of the
/// run.
fn with_cfg(a: &RunArgs, mut args: Vec<String>) -> Vec<String> {
    args.push("--transport".into());
    args.push(a.transport.as_str().into());
    for c in &a.cfg {
        args.push("--cfg".into());
        args.push(c.clone());
    }
    args
}

/// Starts `teleop-bench router` on `tcp/127.0.0.1:<free port>` with the run's zenoh flags,
/// living at most `lifetime_s`, and waits until it says it listens (its first line); returns it
/// and its port.
fn start_router(a: &RunArgs, dir: &Path, tag: &str, lifetime_s: f64) -> Result<(Reaped, u16)> {
    let port = free_port()?;
    let name = format!("router-{tag}");
    let mut router = Reaped(start_self(
        &name,
        &with_cfg(
            a,
            vec![
                "router".into(),
                "--listen".into(),
                format!("tcp/127.0.0.1:{port}"),
                "--duration".into(),
                lifetime_s.to_string(),
            ],
        ),
        dir,
    )?);
    let stdout = dir.join(format!("{name}.stdout"));
    let t0 = Instant::now();
    loop {
        if std::fs::read_to_string(&stdout).is_ok_and(|s| s.contains("listening on")) {
            return Ok((router, port));
        }
        if let Some(status) = router.0.try_wait()? {
            let err = std::fs::read_to_string(dir.join(format!("{name}.stderr")));
            bail!(
                "teleop-bench router exited with {status}: {}",
                err.unwrap_or_default()
            );
        }
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("teleop-bench router did not listen within 10 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Stops a child of ours with SIGTERM (the way its operator would) and waits for it.
fn terminate(child: &mut Reaped, timeout: Duration, name: &str) -> Result<()> {
    let _ = std::process::Command::new("kill")
        .arg("-TERM")
        .arg(child.0.id().to_string())
        .status();
    wait_child(&mut child.0, timeout, name)
}

/// CPU time (user + system) of a live process, s (`utime` + `stime` of `/proc/PID/stat`, in
/// USER_HZ = 100 ticks per second).
fn process_cpu_s(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            let t = |i: usize| f.get(i - 3).and_then(|x| x.parse::<f64>().ok());
            Some((t(14)? + t(15)?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

/// A rig's secure profile for one phase (`teleop-certs init` under `dir`): roles master and
/// slave, the slave listening on `quic/127.0.0.1:<port>`, a free UDP port.
struct SecureProfile {
    files: ProfileFiles,
    rig: String,
    port: u16,
}

impl SecureProfile {
    fn new(dir: &Path, tag: &str) -> Result<Self> {
        let port = free_udp_port()?;
        let rig = format!("bench{}{tag}", std::process::id());
        let out = dir.join(format!("certs-{tag}"));
        let mut o = InitOptions::new(rig.clone(), &out);
        o.slave_endpoint = format!("quic/127.0.0.1:{port}");
        o.master_endpoint = format!("quic/127.0.0.1:{}", free_udp_port()?);
        o.roles = vec![Role::Master, Role::Slave];
        teleop_certs::init(&o).context("teleop-certs init")?;
        Ok(Self {
            files: ProfileFiles::new(out),
            rig,
            port,
        })
    }

    /// `--config <role's zenoh configuration> --rig <rig>`.
    fn args(&self, role: Role) -> Vec<String> {
        vec![
            "--config".to_owned(),
            self.files.zenoh_config(role).display().to_string(),
            "--rig".to_owned(),
            self.rig.clone(),
        ]
    }
}

/// How a bare ping-pong phase is linked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BareLink {
    /// Peer to peer over TCP: pong listens, ping connects.
    Direct,
    /// Both zenoh clients of a `teleop-bench router` of their own.
    Router,
    /// Peer to peer on a secure profile of its own (QUIC, mutual TLS, access control).
    Secure,
}

/// What one bare ping-pong phase measured.
struct BarePhase {
    /// Per-setpoint round trips after the warm-up, ns.
    rtt: Vec<u64>,
    /// Ping's put durations.
    put: Percentiles,
    /// Pong's put durations.
    pong_put: Percentiles,
    /// CPU time of ping and pong (and the router, if any) over the phase's wall time, % of
    /// one core.
    cpu_pct: f64,
}

/// One bare ping-pong phase, linked as `link`.
fn bare_phase(a: &RunArgs, dir: &Path, tag: &str, link: BareLink) -> Result<BarePhase> {
    let key = format!("bench/{}_{tag}", std::process::id());
    let total = a.warmup + a.duration;
    let started = Instant::now();
    let cpu_before = children_cpu_s();
    let mut router = None;
    let (pong_net, ping_net): (Vec<String>, Vec<String>) = match link {
        BareLink::Router => {
            let (r, port) = start_router(a, dir, tag, total + 60.0)?;
            router = Some(r);
            let client = vec![
                "--connect".to_owned(),
                format!("tcp/127.0.0.1:{port}"),
                "--mode".to_owned(),
                "client".to_owned(),
            ];
            (client.clone(), client)
        }
        BareLink::Direct => {
            let port = free_port()?;
            (
                vec!["--listen".to_owned(), format!("tcp/127.0.0.1:{port}")],
                vec!["--connect".to_owned(), format!("tcp/127.0.0.1:{port}")],
            )
        }
        BareLink::Secure => {
            let p = SecureProfile::new(dir, tag)?;
            (p.args(Role::Slave), p.args(Role::Master))
        }
    };
    let mut pong_args = vec!["pong".to_owned()];
    pong_args.extend(pong_net);
    pong_args.extend([
        "--key".to_owned(),
        key.clone(),
        "--duration".to_owned(),
        (total + 20.0).to_string(),
        "--put-out".to_owned(),
        dir.join(format!("pong-{tag}.put.json"))
            .display()
            .to_string(),
    ]);
    let mut pong = Reaped(start_self(
        &format!("pong-{tag}"),
        &with_cfg(a, pong_args),
        dir,
    )?);
    std::thread::sleep(Duration::from_millis(300));
    let out = dir.join(format!("bare-{tag}.csv"));
    let mut ping_args = vec!["ping".to_owned()];
    ping_args.extend(ping_net);
    ping_args.extend([
        "--key".to_owned(),
        key,
        "--duration".to_owned(),
        total.to_string(),
        "--rate-hz".to_owned(),
        a.rate_hz.to_string(),
        "--out".to_owned(),
        out.display().to_string(),
    ]);
    let mut ping = Reaped(start_self(
        &format!("ping-{tag}"),
        &with_cfg(a, ping_args),
        dir,
    )?);
    wait_child(
        &mut ping.0,
        Duration::from_secs_f64(total + 30.0),
        "teleop-bench ping",
    )?;
    let _ = terminate(&mut pong, Duration::from_secs(10), "teleop-bench pong");
    if let Some(r) = router.as_mut() {
        let _ = terminate(r, Duration::from_secs(10), "teleop-bench router");
    }
    // Every child of the phase is reaped by now, so their CPU time is in ours.
    let cpu_pct = 100.0 * (children_cpu_s() - cpu_before) / started.elapsed().as_secs_f64();
    let first = (a.warmup * f64::from(a.rate_hz)) as u64;
    let put = pct(&read_json(&out.with_extension("put.json"))?);
    let pong_put = pct(&read_json(&dir.join(format!("pong-{tag}.put.json")))?);
    let rtt: Vec<u64> = read_samples(&out, read_round_trips)?
        .into_iter()
        .filter(|r| r.setpoint_seq > first)
        .map(|r| r.rtt_ns)
        .collect();
    if rtt.is_empty() {
        bail!(
            "the bare ping-pong ({tag}) measured no round trip\n{}",
            std::fs::read_to_string(dir.join(format!("ping-{tag}.stderr"))).unwrap_or_default()
        );
    }
    Ok(BarePhase {
        rtt,
        put,
        pong_put,
        cpu_pct,
    })
}

struct StationData {
    /// seq -> round trip, ns (master).
    rtt: HashMap<u64, u64>,
    /// seq -> (tick wait, processing, hand-over if known), ns (slave).
    slave: HashMap<u64, (u64, u64, Option<u64>)>,
    /// The slave's hand-over split: (wake-up: queued -> picked up, put), ns.
    slave_handover_parts: Vec<(u64, u64)>,
    first_seq: u64,
    master: serde_json::Value,
    slave_summary: serde_json::Value,
    enabled_s: f64,
    /// The slave station's wall time (it outlives the master), s.
    wall_s: f64,
    /// The router's CPU time over the phase (the `router` variant), s.
    router_cpu_s: Option<f64>,
}

/// `v` as the `&str`s the station launchers take.
fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The CPUs the pinned variants put the master's and the slave's control threads on: the
/// first two this process may use (the same one if it may use only one).
fn station_cpus() -> (usize, usize) {
    let cpus = station_runtime::rt::current_cpus().unwrap_or_default();
    let first = cpus.first().copied().unwrap_or(0);
    (first, cpus.get(1).copied().unwrap_or(first))
}

fn station_phase(a: &RunArgs, dir: &Path, variant: Variant) -> Result<StationData> {
    let (mut slave_toml, master_toml) = variant.configs(a.publisher_spin_us);
    if let Some(ms) = a.playout_max_ms {
        slave_toml.push_str(&format!("\n[playout]\nmax_ms = {ms:?}\n"));
    }
    let master_cfg = write_file(dir, "master.toml", &master_toml)?;
    // ~0.3-1 s of alignment before ENABLED, then `duration` s.
    let master_s = a.duration + 1.5;
    let slave_s = master_s + 1.0;
    let p = |n: &str| dir.join(n).display().to_string();
    // Each station: rate, recording and samples, then the run's zenoh flags.
    let extra = |name: &str| {
        with_cfg(
            a,
            vec![
                "--rate-hz".into(),
                a.rate_hz.to_string(),
                "--record".into(),
                p(&format!("{name}.mcap")),
                "--latency-samples".into(),
                p(&format!("{name}-samples.csv")),
            ],
        )
    };
    let slave_extra = extra("slave");
    // Peer to peer, the slave listens and the master connects to it; through a router, both
    // are clients of one (started first: a zenoh client fails when nothing is there).
    let mut router = match variant {
        Variant::Router => Some(start_router(a, dir, "stations", slave_s + 60.0)?),
        _ => None,
    };
    let slave_started = std::time::Instant::now();
    // The slave, and how the master reaches it.
    let (mut slave, master_net) = match (variant, &router) {
        (Variant::Secure, _) => {
            let profile = SecureProfile::new(dir, "stations")?;
            let cfg = write_file(dir, "slave.toml", &slave_toml)?;
            let mut args = profile.args(Role::Slave);
            args.extend([
                "--require-secure".to_owned(),
                "--station-config".to_owned(),
                cfg.display().to_string(),
                "--duration".to_owned(),
                slave_s.to_string(),
                "--summary".to_owned(),
                dir.join("slave.json").display().to_string(),
            ]);
            args.extend(slave_extra);
            let mut slave =
                integration_tests::Station::start("slave-station", "slave", &args, dir)?;
            slave.wait_udp_bound(profile.port, integration_tests::WAIT)?;
            let mut master_net = profile.args(Role::Master);
            master_net.push("--require-secure".to_owned());
            (slave, master_net)
        }
        (_, Some((_, port))) => {
            let cfg = write_file(dir, "slave.toml", &slave_toml)?;
            let mut args = vec![
                "--mode".to_owned(),
                "client".to_owned(),
                "--connect".to_owned(),
                format!("tcp/127.0.0.1:{port}"),
                "--station-config".to_owned(),
                cfg.display().to_string(),
                "--duration".to_owned(),
                slave_s.to_string(),
                "--summary".to_owned(),
                dir.join("slave.json").display().to_string(),
            ];
            args.extend(slave_extra);
            let slave = integration_tests::Station::start("slave-station", "slave", &args, dir)?;
            let master_net = vec![
                "--connect".to_owned(),
                format!("tcp/127.0.0.1:{port}"),
                "--mode".to_owned(),
                "client".to_owned(),
            ];
            (slave, master_net)
        }
        (_, None) => {
            let port = free_port()?;
            let slave = start_slave(dir, port, slave_s, &slave_toml, &strs(&slave_extra))?;
            let master_net = vec!["--connect".to_owned(), format!("tcp/127.0.0.1:{port}")];
            (slave, master_net)
        }
    };
    std::thread::sleep(Duration::from_millis(300));
    let mut master_args = master_net;
    master_args.extend([
        "--station-config".to_owned(),
        master_cfg.display().to_string(),
        "--duration".to_owned(),
        master_s.to_string(),
        "--summary".to_owned(),
        dir.join("master.json").display().to_string(),
    ]);
    master_args.extend(extra("master"));
    let mut master =
        integration_tests::Station::start("master-station", "master", &master_args, dir)?;
    let limit = Duration::from_secs_f64(slave_s + 30.0);
    if !master.wait(limit)? {
        bail!("master-station failed\n{}", master.logs());
    }
    if !slave.wait(limit)? {
        bail!("slave-station failed\n{}", slave.logs());
    }
    let wall_s = slave_started.elapsed().as_secs_f64();
    let router_cpu_s = match router.as_mut() {
        Some((r, _)) => {
            let cpu = process_cpu_s(r.0.id());
            terminate(r, Duration::from_secs(10), "teleop-bench router")?;
            Some(cpu)
        }
        None => None,
    };
    let ms = read_json(&dir.join("master.json"))?;
    let ss = read_json(&dir.join("slave.json"))?;
    let enabled_at = integration_tests::transitions(&ms)
        .into_iter()
        .find(|t| t.1 == "enabled")
        .map(|t| t.3)
        .with_context(|| format!("the master never reached ENABLED\n{}", master.logs()))?;
    if !integration_tests::transitions(&ss)
        .iter()
        .any(|t| t.1 == "enabled")
    {
        bail!("the slave never reached ENABLED\n{}", slave.logs());
    }
    let first_seq = (enabled_at * f64::from(a.rate_hz)).ceil() as u64 + 1;
    let mut rtt = HashMap::new();
    for r in read_samples(&dir.join("master-samples.csv"), read_round_trips)? {
        if r.setpoint_seq >= first_seq {
            rtt.insert(r.setpoint_seq, r.rtt_ns);
        }
    }
    let mut slave_map = HashMap::new();
    let mut parts = Vec::new();
    for r in read_samples(&dir.join("slave-samples.csv"), read_slave_samples)? {
        if r.setpoint_seq >= first_seq {
            let (wait, processing) = (r.tick_wait_ns, r.processing_ns);
            slave_map.insert(r.setpoint_seq, (wait, processing, r.handover_ns));
            if let (Some(wake), Some(put)) = (r.handover_wake_ns, r.handover_put_ns) {
                parts.push((wake, put));
            }
        }
    }
    Ok(StationData {
        rtt,
        slave: slave_map,
        slave_handover_parts: parts,
        first_seq,
        master: ms,
        slave_summary: ss,
        enabled_s: master_s - enabled_at,
        wall_s,
        router_cpu_s,
    })
}

// ---------------------------------------------------------------- analysis

fn hist<I: IntoIterator<Item = u64>>(ns: I) -> (Percentiles, u64) {
    let mut h = LatencyHistogram::new();
    for v in ns {
        h.record_ns(v);
    }
    (h.percentiles(), h.count())
}

/// Everything measured in one run (microseconds unless named otherwise).
#[derive(Debug, Clone, Serialize)]
struct RunResult {
    /// Which station configuration.
    variant: Variant,
    bare_rtt_us: Percentiles,
    bare_samples: u64,
    bare_a_p50_us: f64,
    bare_b_p50_us: f64,
    /// The bare ping-pong with both sides clients of a router (runs with the `router`
    /// variant).
    bare_router_rtt_us: Option<Percentiles>,
    /// Station round trip minus tick wait, p50, minus the bare p50 through a router.
    delta_router_p50_us: f64,
    /// The bare ping-pong on the secure profile (runs with the `secure` variant).
    bare_secure_rtt_us: Option<Percentiles>,
    /// The cost of security for zenoh alone: bare secure p50 minus bare p50.
    secure_cost_bare_p50_us: f64,
    /// Station round trip minus tick wait, p50, minus the bare secure p50.
    delta_secure_p50_us: f64,
    /// Bare ping and pong, % of one core (mean of phases A and B).
    bare_cpu_pct: f64,
    /// Bare ping and pong on the secure profile, % of one core.
    bare_secure_cpu_pct: f64,
    station_rtt_us: Percentiles,
    station_samples: u64,
    tick_wait_us: Percentiles,
    /// Station round trip minus the slave's tick wait, sample by sample.
    rtt_minus_wait_us: Percentiles,
    matched_samples: u64,
    negative_differences: u64,
    /// Slave: setpoint read at the tick -> state handed to the outbox.
    slave_processing_us: Percentiles,
    /// Slave: state queued by the control thread -> its put returned.
    slave_handover_us: Percentiles,
    /// Its first part: queued -> picked up by the publisher thread (push, unpark, wake-up).
    slave_handover_wake_us: Percentiles,
    /// Its second part: the `put`.
    slave_handover_put_us: Percentiles,
    /// Round trip minus tick wait, processing and hand-over: the two network legs plus the
    /// receive paths, comparable to the bare round trip.
    residual_us: Percentiles,
    delta_p50_us: f64,
    ratio_p50: f64,
    master_lateness_us: Percentiles,
    master_overruns: u64,
    master_cycles: u64,
    slave_lateness_us: Percentiles,
    slave_overruns: u64,
    slave_cycles: u64,
    master_setpoint_handover_us: Percentiles,
    /// Bare ping: duration of one `put`, p50 (mean of phases A and B).
    bare_put_p50_us: f64,
    /// Bare pong: duration of its answering `put`, p50 (mean of phases A and B).
    bare_pong_put_p50_us: f64,
    /// The summaries' own figures over the whole run (alignment included).
    summary_master_rtt_us: Percentiles,
    summary_slave_tick_wait_us: Percentiles,
    enabled_s: f64,
    first_seq: u64,
    master_seq_gaps: u64,
    slave_seq_gaps: u64,
    load_avg_1m: f64,
    /// CPU time of both station processes over the slave's wall time, % of one core.
    station_cpu_pct: f64,
    /// CPU time of the router process (the `router` variant) over the same time, % of one
    /// core.
    router_cpu_pct: f64,
}

fn pct(v: &serde_json::Value) -> Percentiles {
    serde_json::from_value(v.clone()).unwrap_or_default()
}

/// CPU time (user + system) of the reaped children of this process, s (`cutime` + `cstime`
/// of `/proc/self/stat`, in USER_HZ = 100 ticks per second).
fn children_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the `(comm)`: state is field 3, cutime 16, cstime 17.
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            let t = |i: usize| f.get(i - 3).and_then(|x| x.parse::<f64>().ok());
            Some((t(16)? + t(17)?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

fn load_avg() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse().ok()))
        .unwrap_or(f64::NAN)
}

/// One run: bare A, every variant's station phase (each in its own directory), bare B; one
/// result per variant, all against the same pooled bare figures.
fn one_run(a: &RunArgs, dir: &Path, i: u32) -> Result<Vec<RunResult>> {
    eprintln!("run {i}: bare ping-pong A ({} s)", a.duration);
    let bare_a = bare_phase(a, dir, "a", BareLink::Direct)?;
    let bare_router = if a.variants.contains(&Variant::Router) {
        eprintln!(
            "run {i}: bare ping-pong through a router ({} s)",
            a.duration
        );
        Some(bare_phase(a, dir, "router", BareLink::Router)?.rtt)
    } else {
        None
    };
    let bare_secure = if a.variants.contains(&Variant::Secure) {
        eprintln!(
            "run {i}: bare ping-pong on the secure profile ({} s)",
            a.duration
        );
        Some(bare_phase(a, dir, "secure", BareLink::Secure)?)
    } else {
        None
    };
    let mut phases = Vec::new();
    for &variant in &a.variants {
        eprintln!(
            "run {i}: stations, {} ({} s in ENABLED)",
            variant.name(),
            a.duration
        );
        let vdir = dir.join(variant.name());
        std::fs::create_dir_all(&vdir)?;
        let phase_load = load_avg();
        let cpu_before = children_cpu_s();
        let st = station_phase(a, &vdir, variant)
            .with_context(|| format!("stations, variant {}", variant.name()))?;
        // Both stations' CPU time (user + system, reaped children of this process) over their
        // wall time: ~0.15 s of the phase is spent before the master starts.
        let station_cpu_s = children_cpu_s() - cpu_before - st.router_cpu_s.unwrap_or(0.0);
        phases.push((variant, st, station_cpu_s, phase_load));
    }
    eprintln!("run {i}: bare ping-pong B ({} s)", a.duration);
    let bare_b = bare_phase(a, dir, "b", BareLink::Direct)?;
    let bare = Bare {
        put_p50_us: (bare_a.put.p50 + bare_b.put.p50) / 2.0,
        pong_put_p50_us: (bare_a.pong_put.p50 + bare_b.pong_put.p50) / 2.0,
        cpu_pct: (bare_a.cpu_pct + bare_b.cpu_pct) / 2.0,
        a: bare_a.rtt,
        b: bare_b.rtt,
        router: bare_router,
        secure: bare_secure.map(|p| (p.rtt, p.cpu_pct)),
    };
    Ok(phases
        .into_iter()
        .map(|(variant, st, cpu_s, phase_load)| {
            let mut r = result(&bare, &st, cpu_s, variant);
            r.load_avg_1m = phase_load;
            r
        })
        .collect())
}

/// The bare ping-pong of one run: phases A and B, round trips in ns.
struct Bare {
    a: Vec<u64>,
    b: Vec<u64>,
    /// Through a router (with the `router` variant).
    router: Option<Vec<u64>>,
    /// On the secure profile (with the `secure` variant), and its CPU % of one core.
    secure: Option<(Vec<u64>, f64)>,
    put_p50_us: f64,
    pong_put_p50_us: f64,
    /// Ping and pong, % of one core (mean of phases A and B).
    cpu_pct: f64,
}

fn result(bare: &Bare, st: &StationData, station_cpu_s: f64, variant: Variant) -> RunResult {
    let (bare_a, bare_b) = (&bare.a, &bare.b);
    let (bare_rtt_us, bare_samples) = hist(bare_a.iter().chain(bare_b.iter()).copied());
    let (station_rtt_us, station_samples) = hist(st.rtt.values().copied());
    let (tick_wait_us, _) = hist(st.slave.values().map(|s| s.0));
    let mut diffs = Vec::with_capacity(st.rtt.len());
    let mut residual = Vec::with_capacity(st.rtt.len());
    let mut negative = 0;
    for (seq, rtt) in &st.rtt {
        if let Some((wait, proc_ns, handover)) = st.slave.get(seq) {
            match rtt.checked_sub(*wait) {
                Some(d) => diffs.push(d),
                None => negative += 1,
            }
            if let Some(h) = handover {
                residual.push(rtt.saturating_sub(wait + proc_ns + h));
            }
        }
    }
    let (rtt_minus_wait_us, matched) = hist(diffs);
    let bare_router_rtt_us = bare.router.as_ref().map(|r| hist(r.iter().copied()).0);
    let bare_secure_rtt_us = bare.secure.as_ref().map(|s| hist(s.0.iter().copied()).0);
    let (residual_us, _) = hist(residual);
    let (slave_processing_us, _) = hist(st.slave.values().map(|s| s.1));
    let (slave_handover_us, _) = hist(st.slave.values().filter_map(|s| s.2));
    let ml = &st.master["loop"];
    let sl = &st.slave_summary["loop"];
    let u = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    RunResult {
        variant,
        bare_rtt_us,
        bare_samples,
        bare_a_p50_us: hist(bare_a.iter().copied()).0.p50,
        bare_b_p50_us: hist(bare_b.iter().copied()).0.p50,
        bare_router_rtt_us,
        delta_router_p50_us: bare_router_rtt_us.map_or(f64::NAN, |b| rtt_minus_wait_us.p50 - b.p50),
        bare_secure_rtt_us,
        secure_cost_bare_p50_us: bare_secure_rtt_us.map_or(f64::NAN, |b| b.p50 - bare_rtt_us.p50),
        delta_secure_p50_us: match bare_secure_rtt_us {
            Some(b) if variant == Variant::Secure => rtt_minus_wait_us.p50 - b.p50,
            _ => f64::NAN,
        },
        bare_cpu_pct: bare.cpu_pct,
        bare_secure_cpu_pct: bare.secure.as_ref().map_or(f64::NAN, |s| s.1),
        station_rtt_us,
        station_samples,
        tick_wait_us,
        delta_p50_us: rtt_minus_wait_us.p50 - bare_rtt_us.p50,
        ratio_p50: rtt_minus_wait_us.p50 / bare_rtt_us.p50,
        rtt_minus_wait_us,
        matched_samples: matched,
        negative_differences: negative,
        slave_processing_us,
        slave_handover_us,
        slave_handover_wake_us: hist(st.slave_handover_parts.iter().map(|p| p.0)).0,
        slave_handover_put_us: hist(st.slave_handover_parts.iter().map(|p| p.1)).0,
        residual_us,
        master_lateness_us: pct(&ml["lateness_us"]),
        master_overruns: u(&ml["overruns"]),
        master_cycles: u(&ml["cycles"]),
        slave_lateness_us: pct(&sl["lateness_us"]),
        slave_overruns: u(&sl["overruns"]),
        slave_cycles: u(&sl["cycles"]),
        master_setpoint_handover_us: pct(&st.master["setpoint_publish_handover_us"]),
        bare_put_p50_us: bare.put_p50_us,
        bare_pong_put_p50_us: bare.pong_put_p50_us,
        summary_master_rtt_us: pct(&st.master["link"]["latency_us"]),
        summary_slave_tick_wait_us: pct(&st.slave_summary["setpoint_tick_wait_us"]),
        enabled_s: st.enabled_s,
        first_seq: st.first_seq,
        master_seq_gaps: u(&st.master["link"]["seq_gaps"]),
        slave_seq_gaps: u(&st.slave_summary["link"]["seq_gaps"]),
        // Set by the caller: the load when this variant's phase began.
        load_avg_1m: f64::NAN,
        station_cpu_pct: 100.0 * station_cpu_s / st.wall_s,
        router_cpu_pct: st.router_cpu_s.map_or(f64::NAN, |s| 100.0 * s / st.wall_s),
    }
}

/// One table row: name, unit, a value per run, and the target if any (`<=`).
struct Metric {
    name: &'static str,
    values: Vec<f64>,
    target: Option<f64>,
}

fn metrics(runs: &[RunResult]) -> Vec<Metric> {
    type Get = fn(&RunResult) -> f64;
    let mut rows: Vec<(&'static str, Get, Option<f64>)> = vec![
        ("bare Zenoh RTT p50 (us)", |r| r.bare_rtt_us.p50, None),
        ("bare Zenoh RTT p99 (us)", |r| r.bare_rtt_us.p99, None),
        ("bare Zenoh RTT max (us)", |r| r.bare_rtt_us.max, None),
        ("  bare RTT p50, phase A (us)", |r| r.bare_a_p50_us, None),
        ("  bare RTT p50, phase B (us)", |r| r.bare_b_p50_us, None),
        ("station RTT p50 (us)", |r| r.station_rtt_us.p50, None),
        ("station RTT p99 (us)", |r| r.station_rtt_us.p99, None),
        ("station RTT max (us)", |r| r.station_rtt_us.max, None),
        ("slave tick wait p50 (us)", |r| r.tick_wait_us.p50, None),
        ("slave tick wait p99 (us)", |r| r.tick_wait_us.p99, None),
        (
            "RTT - tick wait p50 (us)",
            |r| r.rtt_minus_wait_us.p50,
            None,
        ),
        (
            "RTT - tick wait p99 (us)",
            |r| r.rtt_minus_wait_us.p99,
            None,
        ),
        (
            "RTT - tick wait max (us)",
            |r| r.rtt_minus_wait_us.max,
            None,
        ),
        (
            "(RTT - wait) p50 - bare p50 (us)",
            |r| r.delta_p50_us,
            Some(20.0),
        ),
        ("(RTT - wait) p50 / bare p50", |r| r.ratio_p50, Some(1.15)),
        (
            "  slave processing p50 (us)",
            |r| r.slave_processing_us.p50,
            None,
        ),
        (
            "  slave pub hand-over p50 (us)",
            |r| r.slave_handover_us.p50,
            None,
        ),
        (
            "  slave pub hand-over p99 (us)",
            |r| r.slave_handover_us.p99,
            None,
        ),
        (
            "    of which wake-up p50 (us)",
            |r| r.slave_handover_wake_us.p50,
            None,
        ),
        (
            "    of which put() p50 (us)",
            |r| r.slave_handover_put_us.p50,
            None,
        ),
        (
            "  residual (network legs) p50 (us)",
            |r| r.residual_us.p50,
            None,
        ),
        (
            "  bare put() duration p50 (us)",
            |r| r.bare_put_p50_us,
            None,
        ),
        (
            "  bare pong put() duration p50 (us)",
            |r| r.bare_pong_put_p50_us,
            None,
        ),
        (
            "  master pub hand-over p50 (us, not in RTT)",
            |r| r.master_setpoint_handover_us.p50,
            None,
        ),
        (
            "master lateness p50 (us)",
            |r| r.master_lateness_us.p50,
            Some(60.0),
        ),
        (
            "master lateness p99 (us)",
            |r| r.master_lateness_us.p99,
            Some(300.0),
        ),
        (
            "master lateness max (us)",
            |r| r.master_lateness_us.max,
            None,
        ),
        ("master overruns", |r| r.master_overruns as f64, None),
        (
            "slave lateness p50 (us)",
            |r| r.slave_lateness_us.p50,
            Some(60.0),
        ),
        (
            "slave lateness p99 (us)",
            |r| r.slave_lateness_us.p99,
            Some(300.0),
        ),
        ("slave lateness max (us)", |r| r.slave_lateness_us.max, None),
        ("slave overruns", |r| r.slave_overruns as f64, None),
        ("matched samples", |r| r.matched_samples as f64, None),
        (
            "load average (1 min) before the phase",
            |r| r.load_avg_1m,
            None,
        ),
        (
            "stations CPU, both (% of one core)",
            |r| r.station_cpu_pct,
            None,
        ),
        (
            "bare ping + pong CPU (% of one core)",
            |r| r.bare_cpu_pct,
            None,
        ),
    ];
    if runs.iter().any(|r| r.bare_secure_rtt_us.is_some()) {
        let secure: [(&'static str, Get, Option<f64>); 6] = [
            (
                "bare Zenoh secure (QUIC, mTLS) RTT p50 (us)",
                |r| r.bare_secure_rtt_us.map_or(f64::NAN, |p| p.p50),
                None,
            ),
            (
                "bare Zenoh secure (QUIC, mTLS) RTT p99 (us)",
                |r| r.bare_secure_rtt_us.map_or(f64::NAN, |p| p.p99),
                None,
            ),
            (
                "bare Zenoh secure (QUIC, mTLS) RTT max (us)",
                |r| r.bare_secure_rtt_us.map_or(f64::NAN, |p| p.max),
                None,
            ),
            (
                "bare secure p50 - bare p50 (us)",
                |r| r.secure_cost_bare_p50_us,
                Some(10.0),
            ),
            (
                "(RTT - wait) p50 - bare secure p50 (us)",
                |r| r.delta_secure_p50_us,
                None,
            ),
            (
                "bare secure ping + pong CPU (% of one core)",
                |r| r.bare_secure_cpu_pct,
                None,
            ),
        ];
        // After the peer-to-peer bare rows.
        for (k, row) in secure.into_iter().enumerate() {
            rows.insert(5 + k, row);
        }
    }
    if runs.iter().any(|r| r.bare_router_rtt_us.is_some()) {
        let via_router: [(&'static str, Get, Option<f64>); 5] = [
            (
                "bare Zenoh via router RTT p50 (us)",
                |r| r.bare_router_rtt_us.map_or(f64::NAN, |p| p.p50),
                None,
            ),
            (
                "bare Zenoh via router RTT p99 (us)",
                |r| r.bare_router_rtt_us.map_or(f64::NAN, |p| p.p99),
                None,
            ),
            (
                "bare Zenoh via router RTT max (us)",
                |r| r.bare_router_rtt_us.map_or(f64::NAN, |p| p.max),
                None,
            ),
            (
                "(RTT - wait) p50 - bare via router p50 (us)",
                |r| r.delta_router_p50_us,
                None,
            ),
            (
                "router process CPU (% of one core)",
                |r| r.router_cpu_pct,
                None,
            ),
        ];
        // After the peer-to-peer bare rows.
        for (k, row) in via_router.into_iter().enumerate() {
            rows.insert(5 + k, row);
        }
    }
    rows.into_iter()
        .map(|(name, get, target)| Metric {
            name,
            values: runs.iter().map(get).collect(),
            target,
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return f64::NAN;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

fn fmt(x: f64) -> String {
    if !x.is_finite() {
        "-".into()
    } else if x.abs() >= 100.0 || x.fract() == 0.0 {
        format!("{x:.0}")
    } else if x.abs() >= 10.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.2}")
    }
}

/// The headline rows of the side-by-side table of variants.
const COMPARED: [&str; 31] = [
    "bare Zenoh RTT p50 (us)",
    "bare Zenoh RTT p99 (us)",
    "bare Zenoh via router RTT p50 (us)",
    "bare Zenoh via router RTT p99 (us)",
    "bare Zenoh secure (QUIC, mTLS) RTT p50 (us)",
    "bare Zenoh secure (QUIC, mTLS) RTT p99 (us)",
    "bare secure p50 - bare p50 (us)",
    "station RTT p50 (us)",
    "station RTT p99 (us)",
    "slave tick wait p50 (us)",
    "RTT - tick wait p50 (us)",
    "RTT - tick wait p99 (us)",
    "(RTT - wait) p50 - bare p50 (us)",
    "(RTT - wait) p50 - bare via router p50 (us)",
    "(RTT - wait) p50 - bare secure p50 (us)",
    "(RTT - wait) p50 / bare p50",
    "  slave pub hand-over p50 (us)",
    "  slave pub hand-over p99 (us)",
    "    of which wake-up p50 (us)",
    "    of which put() p50 (us)",
    "  bare put() duration p50 (us)",
    "  bare pong put() duration p50 (us)",
    "  master pub hand-over p50 (us, not in RTT)",
    "master lateness p50 (us)",
    "master lateness p99 (us)",
    "slave lateness p50 (us)",
    "slave lateness p99 (us)",
    "stations CPU, both (% of one core)",
    "router process CPU (% of one core)",
    "bare ping + pong CPU (% of one core)",
    "bare secure ping + pong CPU (% of one core)",
];

fn markdown(a: &RunArgs, by_variant: &[(Variant, Vec<RunResult>, Vec<Metric>)]) -> String {
    let (sp, st) = payload_sizes();
    let runs = by_variant.first().map_or(0, |v| v.1.len());
    let (master_cpu, slave_cpu) = station_cpus();
    let mut md = String::new();
    md.push_str(&format!(
        "teleop-bench: {runs} run(s), {} s per phase at {} Hz; payloads {sp} B setpoint / {st} B \
         slave state; {} cores; stations' publisher spin_us = {}; pinned variants: master on \
         CPU {master_cpu}, slave on CPU {slave_cpu}; zenoh transport: {}; zenoh config changes: {}; \
         slave playout max_ms: {}\n\n",
        a.duration,
        a.rate_hz,
        std::thread::available_parallelism().map_or(0, usize::from),
        a.publisher_spin_us,
        a.transport.as_str(),
        if a.cfg.is_empty() {
            "none".to_owned()
        } else {
            a.cfg.join(", ")
        },
        a.playout_max_ms
            .map_or_else(|| "default".to_owned(), |ms| ms.to_string())
    ));
    if by_variant.len() > 1 {
        md.push_str("Side by side (medians over the runs; every variant against the same bare runs):\n\n| metric |");
        for (v, _, _) in by_variant {
            md.push_str(&format!(" {} |", v.name()));
        }
        md.push_str(" target |\n|---|");
        for _ in by_variant {
            md.push_str("---:|");
        }
        md.push_str("---:|\n");
        let measured = |name: &str| {
            by_variant
                .iter()
                .any(|v| v.2.iter().any(|m| m.name == name))
        };
        for name in COMPARED.into_iter().filter(|n| measured(n)) {
            md.push_str(&format!("| {} |", name.trim()));
            let mut target = String::new();
            for (_, _, rows) in by_variant {
                let m = rows.iter().find(|m| m.name == name);
                md.push_str(&format!(
                    " {} |",
                    m.map_or("-".into(), |m| fmt(median(&m.values)))
                ));
                if let Some(t) = m.and_then(|m| m.target) {
                    target = format!("<= {}", fmt(t));
                }
            }
            md.push_str(&format!(" {target} |\n"));
        }
        md.push('\n');
    }
    md.push_str(&secure_cost(by_variant));
    for (v, _, rows) in by_variant {
        md.push_str(&format!("Variant `{}`:\n\n", v.name()));
        md.push_str(&variant_table(runs, rows));
        md.push('\n');
    }
    md
}

/// With the `default` and `secure` variants in one run, the cost of the secure profile for
/// the stations (medians over the runs of both variants' figures); empty otherwise.
fn secure_cost(by_variant: &[(Variant, Vec<RunResult>, Vec<Metric>)]) -> String {
    let of = |want: Variant, name: &str| {
        by_variant
            .iter()
            .find(|v| v.0 == want)
            .and_then(|v| v.2.iter().find(|m| m.name == name))
            .map(|m| median(&m.values))
    };
    let wait = "RTT - tick wait p50 (us)";
    let cpu = "stations CPU, both (% of one core)";
    let bare = "bare secure p50 - bare p50 (us)";
    match (
        of(Variant::Default, wait),
        of(Variant::Secure, wait),
        of(Variant::Default, cpu),
        of(Variant::Secure, cpu),
    ) {
        (Some(dw), Some(sw), Some(dc), Some(sc)) => format!(
            "Cost of the secure profile (QUIC with mutual TLS 1.3 and access control against \
             plain TCP, medians): zenoh alone {} us at p50 (target <= 10); the stations {} us \
             at p50 of round trip minus tick wait ({} against {}), CPU of both stations {} \
             against {} % of one core.\n\n",
            of(Variant::Secure, bare).map_or("-".into(), fmt),
            fmt(sw - dw),
            fmt(sw),
            fmt(dw),
            fmt(sc),
            fmt(dc),
        ),
        _ => String::new(),
    }
}

fn variant_table(runs: usize, rows: &[Metric]) -> String {
    let mut md = String::new();
    md.push_str("| metric |");
    for i in 1..=runs {
        md.push_str(&format!(" run {i} |"));
    }
    md.push_str(" median | spread (min..max) | target | met |\n|---|");
    for _ in 0..runs {
        md.push_str("---:|");
    }
    md.push_str("---:|---:|---:|:---:|\n");
    for m in rows {
        let name = m.name;
        let med = median(&m.values);
        let lo = m.values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = m.values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        md.push_str(&format!("| {name} |"));
        for v in &m.values {
            md.push_str(&format!(" {} |", fmt(*v)));
        }
        let (target, met) = match m.target {
            Some(t) => (
                format!("<= {}", fmt(t)),
                if med <= t { "yes" } else { "**no**" }.to_owned(),
            ),
            None => (String::new(), String::new()),
        };
        md.push_str(&format!(
            " {} | {}..{} | {target} | {met} |\n",
            fmt(med),
            fmt(lo),
            fmt(hi)
        ));
    }
    md
}

/// One variant's runs, medians and targets as JSON.
fn variant_json(runs: &[RunResult], rows: &[Metric]) -> serde_json::Value {
    let medians: serde_json::Map<String, serde_json::Value> = rows
        .iter()
        .map(|m| (m.name.trim().to_owned(), median(&m.values).into()))
        .collect();
    let targets: Vec<serde_json::Value> = rows
        .iter()
        .filter_map(|m| {
            m.target.map(|t| {
                let med = median(&m.values);
                serde_json::json!({"metric": m.name.trim(), "target_max": t,
                    "median": med, "met": med <= t, "per_run": m.values})
            })
        })
        .collect();
    serde_json::json!({"runs": runs, "median": medians, "targets": targets})
}

fn run(a: &RunArgs) -> Result<()> {
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 600.0) {
        bail!("--duration must be in (0, 600] s, got {}", a.duration);
    }
    if !(a.warmup.is_finite() && a.warmup >= 0.0 && a.warmup <= 60.0) {
        bail!("--warmup must be in [0, 60] s, got {}", a.warmup);
    }
    if a.runs == 0 || a.runs > 20 {
        bail!("--runs must be in 1..=20, got {}", a.runs);
    }
    if a.variants.is_empty() {
        bail!(
            "--variants must name at least one of default, pinned, pinned-apart, shared, \
             unlocked, router, secure"
        );
    }
    let mut seen = Vec::new();
    for v in &a.variants {
        if seen.contains(v) {
            bail!("--variants names {} twice", v.name());
        }
        seen.push(*v);
    }
    for b in ["master-station", "slave-station"] {
        eprintln!("using {}", integration_tests::bin(b)?.display());
    }
    let tmp = tempfile::tempdir()?;
    let base = a.keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let mut by_variant: Vec<(Variant, Vec<RunResult>, Vec<Metric>)> = a
        .variants
        .iter()
        .map(|&v| (v, Vec::new(), Vec::new()))
        .collect();
    for i in 1..=a.runs {
        let dir = base.join(format!("run{i}"));
        std::fs::create_dir_all(&dir)?;
        let results =
            one_run(a, &dir, i).with_context(|| format!("run {i} (files in {})", dir.display()))?;
        for (slot, r) in by_variant.iter_mut().zip(results) {
            slot.1.push(r);
        }
    }
    for slot in &mut by_variant {
        slot.2 = metrics(&slot.1);
    }
    let md = markdown(a, &by_variant);
    print!("{md}");
    if let Some(out) = &a.out {
        if let Some(parent) = out.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let (sp, st) = payload_sizes();
        let variants: serde_json::Map<String, serde_json::Value> = by_variant
            .iter()
            .map(|(v, runs, rows)| (v.name().to_owned(), variant_json(runs, rows)))
            .collect();
        let (master_cpu, slave_cpu) = station_cpus();
        let json = serde_json::json!({
            "duration_s": a.duration,
            "rate_hz": a.rate_hz,
            "warmup_s": a.warmup,
            "publisher_spin_us": a.publisher_spin_us,
            "playout_max_ms": a.playout_max_ms,
            "pinned_cpus": {"master": master_cpu, "slave": slave_cpu},
            "zenoh_transport": a.transport.as_str(),
            "zenoh_cfg": a.cfg,
            "payload_bytes": {"setpoint": sp, "slave_state": st},
            "qos": {"congestion_control": "drop", "priority": "real_time", "express": true,
                    "reliability": "default (reliable)"},
            "variants": variants,
        });
        write_json(out, &json).with_context(|| format!("writing {}", out.display()))?;
        let md_path = out.with_extension("md");
        std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
        eprintln!("wrote {} and {}", out.display(), md_path.display());
    }
    Ok(())
}
