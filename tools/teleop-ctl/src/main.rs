//! `teleop-ctl`: the operator console of a rig (see the crate's README). Sends one
//! [`OperatorCommand`] to the stations (`teleop/<rig>/operator/command`, which both the master
//! and the slave subscribe) or watches both stations' states.
//!
//! It is a console, not a station: it must never publish setpoints, states, heartbeats or link
//! health, never declare a liveliness token, and never repeat a command: a command is put once,
//! or not at all when no station subscribes to it. `watch` only subscribes.
//!
//! ```text
//! teleop-ctl --connect tcp/127.0.0.1:7447 engage
//! teleop-ctl --connect tcp/127.0.0.1:7447 clutch press
//! teleop-ctl --connect tcp/127.0.0.1:7447 mode yoshikawa
//! teleop-ctl --connect tcp/127.0.0.1:7447 watch --duration 10
//! ```
//!
//! The network flags (`--connect`, `--listen`, `--mode`, `--config`, `--cfg`) and `--rig` come
//! before the subcommand. A command is put only once the publisher has a matching subscriber
//! and both stations' liveliness tokens are visible (or `--timeout-ms` has passed), so it is
//! not lost on the fresh session; with no subscriber at all the command is not sent and the
//! exit status is non-zero.
//!
//! `watch` also shows each station's [`LinkHealth`] (`teleop/<rig>/health/<role>`): the HOLD
//! budget in force and the timing noise measured on its host, and one `health` line each time
//! a station's host becomes too noisy for the configured budget or quiet again.
//!
//! and, on each status line, the link's traffic as the stations measure it ([`LinkTraffic`],
//! `teleop/<rig>/traffic/<role>`): the round trip the master measures (setpoint -> the slave
//! state acknowledging it; the one-way delay estimate is half of it, the hosts' clocks need
//! not agree), each station's loss over the last status period (sequence numbers missing
//! among the peer's messages), the largest delivery excess (jitter) and the slave's playout
//! delay.

use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use protocol::keys::{self, Rig};
use protocol::{
    Heartbeat, LinkHealth, LinkTraffic, Message, NullSpaceLaw, OperatorCommand, SlaveState,
    StationRole, decode_as, encode_to_vec,
};
use station_runtime::net::{NetArgs, Transport};
use station_runtime::recorder::unix_time_ns;
use station_runtime::station::init_tracing;
use zenoh::qos::{CongestionControl, Priority};

/// Operator console: send an operator command to a rig's stations, or watch their states.
#[derive(Debug, Parser)]
#[command(
    version,
    about = "Operator console of a teleoperation rig: send one operator command to both \
             stations, or watch their states.",
    long_about = None
)]
struct Cli {
    /// Rig name: the `<rig>` of `teleop/<rig>/...`.
    #[arg(long, default_value = keys::DEFAULT_RIG)]
    rig: String,
    /// Longest wait for the stations before sending a command, ms.
    #[arg(long, value_name = "MS", default_value_t = 3000)]
    timeout_ms: u64,
    #[command(flatten)]
    net: NetArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start teleoperation (the slave aligns first, then follows).
    Engage,
    /// Stop teleoperation: both stations go to DISABLED and hold still.
    Disengage,
    /// Press or release the clutch (pressed: the master moves, the slave stays).
    Clutch {
        /// `press` or `release`.
        #[arg(value_enum)]
        action: ClutchAction,
    },
    /// Reset a latched fault (both stations; the master also needs the slave out of FAULT).
    Reset,
    /// Change the master's null-space law at run time.
    Mode {
        /// `tmi`, `yoshikawa` or `none` (only the null-space damping; a rehab master has no
        /// null space and ignores every law).
        #[arg(value_enum)]
        mode: ModeArg,
    },
    /// Print both stations' states: one line per change and one per second, with each
    /// station's HOLD budget and host noise, and a line when a host becomes too noisy for the
    /// configured budget (or quiet again).
    Watch {
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ClutchAction {
    /// The master moves freely, the slave stays where it is.
    Press,
    /// The offset is re-taken, the slave follows again without a jump.
    Release,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ModeArg {
    /// Teleoperation manipulability index.
    Tmi,
    /// The master's own Yoshikawa manipulability.
    Yoshikawa,
    /// No secondary objective: only the null-space damping acts.
    None,
}

impl From<ModeArg> for NullSpaceLaw {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Tmi => Self::Tmi,
            ModeArg::Yoshikawa => Self::Yoshikawa,
            ModeArg::None => Self::None,
        }
    }
}

impl Command {
    fn operator_command(&self) -> Option<OperatorCommand> {
        Some(match self {
            Self::Engage => OperatorCommand::Engage,
            Self::Disengage => OperatorCommand::Disengage,
            Self::Clutch {
                action: ClutchAction::Press,
            } => OperatorCommand::ClutchPress,
            Self::Clutch {
                action: ClutchAction::Release,
            } => OperatorCommand::ClutchRelease,
            Self::Reset => OperatorCommand::ResetFault,
            Self::Mode { mode } => OperatorCommand::SetNullSpaceLaw((*mode).into()),
            Self::Watch { .. } => return None,
        })
    }
}

/// How long the session stays open after the put, so the frame leaves before the close.
const LINGER: Duration = Duration::from_millis(100);

/// A slave state older than this makes `watch` report the slave state stale.
const SLAVE_STATE_STALE: Duration = Duration::from_millis(100);

/// A heartbeat older than this (the stations send 10 Hz) makes `watch` report it missing.
const HEARTBEAT_STALE: Duration = Duration::from_millis(500);

/// A link health older than this (the stations send it at their heartbeat rate, 10 Hz) is
/// shown as stale.
const HEALTH_STALE: Duration = Duration::from_millis(500);

/// The length of the stations' noise window, s (the `*_stall_max_us` fields cover it).
const NOISE_WINDOW_S: u32 = 60;

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    let rig = Rig::new(&cli.rig).with_context(|| format!("invalid rig name {:?}", cli.rig))?;
    if let Command::Watch {
        duration: Some(d), ..
    } = cli.command
    {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    // Check the network flags before starting anything.
    cli.net
        .zenoh_config()
        .context("invalid network configuration")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(async {
        // The stations' LowLatency transport by default: a session on zenoh's default
        // transport beside them stopped receiving the slave's states on a loaded host (see the
        // ignored regression test in tests/tests/stations.rs); `--transport default` still
        // chooses it.
        let net = cli.net.with_default_transport(Transport::LowLatency);
        let session = net.open().await.context("opening the zenoh session")?;
        let result = match (&cli.command, cli.command.operator_command()) {
            (Command::Watch { duration }, _) => watch(&session, &rig, *duration).await,
            (_, Some(cmd)) => send(&session, &rig, cmd, cli.timeout_ms).await,
            (_, None) => Ok(()),
        };
        let _ = session.close().await;
        result
    })
}

/// Which stations' liveliness tokens are visible now.
async fn stations_alive(session: &zenoh::Session, rig: &Rig) -> (bool, bool) {
    let (mut master, mut slave) = (false, false);
    let Ok(replies) = session.liveliness().get(keys::alive_any(rig)).await else {
        return (false, false);
    };
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            master |= key == keys::alive_master(rig);
            slave |= key == keys::alive_slave(rig);
        }
    }
    (master, slave)
}

async fn send(
    session: &zenoh::Session,
    rig: &Rig,
    cmd: OperatorCommand,
    timeout_ms: u64,
) -> Result<()> {
    let key = keys::operator_command(rig);
    // One console session per run, this run's one command numbered 1: a station applies it
    // once, however often it is delivered or replayed.
    let session_id = teleop::session::SessionIds::from_entropy().next_id();
    let command = protocol::Command::new(session_id, 1, unix_time_ns(), cmd);
    let payload = encode_to_vec(&Message::OperatorCommand(command))
        .context("encoding the operator command")?;
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .priority(Priority::InteractiveHigh)
        .await
        .map_err(zerr)
        .with_context(|| format!("declaring a publisher on {key}"))?;
    // A fresh session learns the stations' subscriptions (and tokens) only after it has
    // connected: wait for them, bounded.
    let deadline = Instant::now() + Duration::from_millis(timeout_ms);
    let (matched, alive) = loop {
        let matched = publisher
            .matching_status()
            .await
            .map_err(zerr)
            .context("reading the publisher's matching status")?
            .matching();
        let alive = stations_alive(session, rig).await;
        if (matched && alive.0 && alive.1) || Instant::now() >= deadline {
            break (matched, alive);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    if !matched {
        bail!(
            "no station subscribes to {key} within {timeout_ms} ms: the command was not sent \
             (is a station running on rig {rig}? check --connect / --listen)"
        );
    }
    for (seen, role) in [(alive.0, "master"), (alive.1, "slave")] {
        if !seen {
            eprintln!("warning: the {role} station of rig {rig} is not visible; sending anyway");
        }
    }
    publisher
        .put(payload)
        .await
        .map_err(zerr)
        .with_context(|| format!("publishing on {key}"))?;
    tokio::time::sleep(LINGER).await;
    println!("sent {} on {key}", command_name(cmd));
    Ok(())
}

fn command_name(cmd: OperatorCommand) -> String {
    match cmd {
        OperatorCommand::Engage => "engage".into(),
        OperatorCommand::Disengage => "disengage".into(),
        OperatorCommand::ClutchPress => "clutch press".into(),
        OperatorCommand::ClutchRelease => "clutch release".into(),
        OperatorCommand::ResetFault => "reset".into(),
        OperatorCommand::SetNullSpaceLaw(m) => format!("mode {}", m.as_str()),
    }
}

/// A duration given in us, in ms with one decimal (`31.2`).
fn ms(us: u32) -> String {
    format!("{:.1}", f64::from(us) / 1e3)
}

/// A budget given in us, in whole ms when it is whole (`20`), else with one decimal (`49.3`).
fn budget_ms(us: u32) -> String {
    if us % 1000 == 0 {
        (us / 1000).to_string()
    } else {
        ms(us)
    }
}

/// The other station.
const fn peer(role: StationRole) -> StationRole {
    match role {
        StationRole::Master => StationRole::Slave,
        StationRole::Slave => StationRole::Master,
    }
}

/// The line to print when a station's host turns too noisy for its configured HOLD budget
/// (`health.too_noisy` set, and it was not in `previous`, that station's last link health) or
/// quiet again (cleared, and it was set); `None` otherwise, also for a first link health that
/// says quiet.
fn health_notice(health: &LinkHealth, previous: Option<&LinkHealth>) -> Option<String> {
    let was_noisy = previous.is_some_and(|p| p.too_noisy);
    let role = health.role;
    match (was_noisy, health.too_noisy) {
        (false, true) => {
            let budget = if health.budget_effective_us >= health.budget_max_us
                && health.budget_max_us > health.budget_configured_us
            {
                format!(
                    "HOLD budget now at its maximum, {} ms",
                    budget_ms(health.budget_max_us)
                )
            } else if health.budget_effective_us > health.budget_configured_us {
                format!(
                    "HOLD budget now {} ms (at most {} ms)",
                    budget_ms(health.budget_effective_us),
                    budget_ms(health.budget_max_us)
                )
            } else if health.budget_max_us <= health.budget_configured_us {
                format!(
                    "HOLD budget stays {} ms (not adaptive)",
                    budget_ms(health.budget_effective_us)
                )
            } else {
                format!(
                    "HOLD budget still {} ms (at most {} ms)",
                    budget_ms(health.budget_effective_us),
                    budget_ms(health.budget_max_us)
                )
            };
            Some(format!(
                "{role}: host too noisy for the {} ms HOLD budget: own loop stalled {} ms or \
                 longer, {}'s sends {} ms or more apart, at least twice in the last \
                 {NOISE_WINDOW_S} s; {budget}",
                budget_ms(health.budget_configured_us),
                ms(health.own_stall_max_us),
                peer(role),
                ms(health.peer_stall_max_us),
            ))
        }
        (true, false) => Some(format!(
            "{role}: host quiet again: HOLD budget back to {} ms",
            budget_ms(health.budget_effective_us)
        )),
        _ => None,
    }
}

/// One station's link health in a `watch` line: the HOLD budget in force, whether the host is
/// too noisy for the configured one, the stalls measured; with `counters`, also its HOLD
/// entries (and how many of them the hosts' own stalls explain) and the gaps it coasted.
fn health_fields(health: &LinkHealth, stale: bool, counters: bool) -> String {
    let role = health.role;
    let noise = if health.too_noisy { "noisy" } else { "quiet" };
    let mut out = format!(
        "  {role}_hold_budget {} ms ({noise}{})  {role}_stall_max own {} ms peer {} ms",
        budget_ms(health.budget_effective_us),
        if stale { ", stale" } else { "" },
        ms(health.own_stall_max_us),
        ms(health.peer_stall_max_us),
    );
    if counters {
        out.push_str(&format!(
            "  {role}_hold_entries {} ({} without link fault)  {role}_gaps_coasted {}",
            health.hold_entries, health.hold_entries_without_link_fault, health.gaps_coasted
        ));
    }
    out
}

/// One station's link traffic as `watch` shows it: the newest message, and what the messages
/// since the previous status line said.
#[derive(Debug, Default, Clone, Copy)]
struct TrafficView {
    latest: Option<(Instant, LinkTraffic)>,
    /// (rx, seq_gaps) at the previous status line.
    mark: Option<(u64, u64)>,
    /// Round trips, their largest and the largest delivery excess since then, us.
    rtt_samples: u64,
    rtt_max_us: u32,
    excess_max_us: u32,
}

impl TrafficView {
    fn update(&mut self, at: Instant, t: LinkTraffic) {
        // A restarted station counts from 0 again: the mark goes with the old counts.
        if self
            .mark
            .is_some_and(|(rx, gaps)| t.rx < rx || t.seq_gaps < gaps)
        {
            self.mark = None;
        }
        self.rtt_samples += u64::from(t.rtt_samples);
        self.rtt_max_us = self.rtt_max_us.max(t.rtt_max_us);
        self.excess_max_us = self.excess_max_us.max(t.delivery_excess_max_us);
        self.latest = Some((at, t));
    }

    /// Starts the next status period.
    fn mark(&mut self) {
        if let Some((_, t)) = self.latest {
            self.mark = Some((t.rx, t.seq_gaps));
        }
        self.rtt_samples = 0;
        self.rtt_max_us = 0;
        self.excess_max_us = 0;
    }

    /// The status line's fields (nothing before the first message).
    fn fields(&self, stale: bool) -> String {
        let Some((_, t)) = self.latest else {
            return String::new();
        };
        let role = t.role;
        let mut out = String::new();
        if role == StationRole::Master {
            if self.rtt_samples > 0 {
                out.push_str(&format!(
                    "  rtt {} ms (max {} ms, {} round trips; one-way ~{} ms)",
                    ms(t.rtt_p50_us),
                    ms(self.rtt_max_us),
                    self.rtt_samples,
                    ms(t.rtt_p50_us / 2),
                ));
            } else {
                out.push_str("  rtt - (no round trip)");
            }
        }
        let loss = match self.mark {
            Some((rx, gaps)) => {
                let (got, lost) = (t.rx - rx, t.seq_gaps - gaps);
                let total = got + lost;
                if total == 0 {
                    format!("- (0 of 0{})", if stale { ", stale" } else { "" })
                } else {
                    format!(
                        "{:.1} % ({lost} of {total}{})",
                        100.0 * lost as f64 / total as f64,
                        if stale { ", stale" } else { "" }
                    )
                }
            }
            None => format!(
                "{:.1} % since start ({} of {})",
                100.0 * t.seq_gaps as f64 / (t.rx + t.seq_gaps).max(1) as f64,
                t.seq_gaps,
                t.rx + t.seq_gaps
            ),
        };
        out.push_str(&format!(
            "  {role}_rx_loss {loss}  {role}_jitter_max {} ms",
            ms(self.excess_max_us)
        ));
        if role == StationRole::Slave {
            out.push_str(&format!("  slave_playout {} ms", ms(t.playout_us)));
        }
        out
    }
}

/// What `watch` knows about the rig.
#[derive(Debug, Default)]
struct View {
    master_hb: Option<(Instant, Heartbeat)>,
    slave_hb: Option<(Instant, Heartbeat)>,
    slave_state: Option<(Instant, SlaveState)>,
    master_health: Option<(Instant, LinkHealth)>,
    slave_health: Option<(Instant, LinkHealth)>,
    master_traffic: TrafficView,
    slave_traffic: TrafficView,
    rejected: u64,
}

impl View {
    /// The states shown (master from its heartbeat, slave from its state stream).
    fn states(&self) -> (Option<protocol::TeleopState>, Option<protocol::TeleopState>) {
        (
            self.master_hb.map(|(_, h)| h.state),
            self.slave_state
                .map(|(_, s)| s.state)
                .or(self.slave_hb.map(|(_, h)| h.state)),
        )
    }

    /// The last link health of the station with `role`.
    fn health_mut(&mut self, role: StationRole) -> &mut Option<(Instant, LinkHealth)> {
        match role {
            StationRole::Master => &mut self.master_health,
            StationRole::Slave => &mut self.slave_health,
        }
    }

    /// Takes a station's new link traffic.
    fn update_traffic(&mut self, at: Instant, traffic: LinkTraffic) {
        match traffic.role {
            StationRole::Master => self.master_traffic.update(at, traffic),
            StationRole::Slave => self.slave_traffic.update(at, traffic),
        }
    }

    /// Starts the next status period of both stations' traffic.
    fn mark_traffic(&mut self) {
        self.master_traffic.mark();
        self.slave_traffic.mark();
    }

    /// Takes a station's new link health; returns the `health` notice to print, if any.
    fn update_health(&mut self, at: Instant, health: LinkHealth) -> Option<String> {
        let slot = self.health_mut(health.role);
        let notice = health_notice(&health, slot.as_ref().map(|(_, h)| h));
        *slot = Some((at, health));
        notice
    }

    /// A `watch` line; `counters` adds the stations' HOLD and coast counters (the periodic
    /// status line).
    fn line(&self, t_s: f64, now: Instant, why: &str, counters: bool) -> String {
        let fresh = |at: Instant, limit: Duration| now.duration_since(at) <= limit;
        let state = |s: Option<protocol::TeleopState>| s.map_or("?", protocol::TeleopState::as_str);
        let (m, s) = self.states();
        let fault = |f: Option<protocol::FaultReason>| {
            f.map(|f| format!(" ({})", f.as_str())).unwrap_or_default()
        };
        let master_fault = self.master_hb.and_then(|(_, h)| h.fault);
        let slave_fault = self.slave_state.and_then(|(_, s)| s.fault);
        let link = match (
            self.master_hb
                .is_some_and(|(at, _)| fresh(at, HEARTBEAT_STALE)),
            self.slave_state
                .is_some_and(|(at, _)| fresh(at, SLAVE_STATE_STALE)),
        ) {
            (true, true) => "ok",
            (false, true) => "no-master-heartbeat",
            (true, false) => "slave-state-stale",
            (false, false) => "down",
        };
        let seq = |x: Option<u64>| x.map_or("-".to_owned(), |v| v.to_string());
        let mut health: String = [self.master_health, self.slave_health]
            .iter()
            .flatten()
            .map(|(at, h)| health_fields(h, !fresh(*at, HEALTH_STALE), counters))
            .collect();
        if counters {
            for t in [&self.master_traffic, &self.slave_traffic] {
                let stale = t.latest.is_some_and(|(at, _)| !fresh(at, HEALTH_STALE));
                health.push_str(&t.fields(stale));
            }
        }
        format!(
            "{t_s:9.3} s  {why:6}  master {}{}  slave {}{}  link {link}  slave_state_seq {}  \
             applied_setpoint_seq {}  master_hb_seq {}  slave_hb_seq {}{}{health}",
            state(m),
            fault(master_fault),
            state(s),
            fault(slave_fault),
            seq(self.slave_state.map(|(_, s)| s.seq)),
            seq(self.slave_state.map(|(_, s)| s.last_applied_setpoint_seq)),
            seq(self.master_hb.map(|(_, h)| h.seq)),
            seq(self.slave_hb.map(|(_, h)| h.seq)),
            if self.rejected > 0 {
                format!("  rejected {}", self.rejected)
            } else {
                String::new()
            },
        )
    }
}

async fn watch(session: &zenoh::Session, rig: &Rig, duration: Option<f64>) -> Result<()> {
    let declare = |key: String| async move {
        session
            .declare_subscriber(key.clone())
            .await
            .map_err(zerr)
            .with_context(|| format!("subscribing to {key}"))
    };
    let state_sub = declare(keys::slave_state(rig)).await?;
    let master_hb_sub = declare(keys::master_heartbeat(rig)).await?;
    let slave_hb_sub = declare(keys::slave_heartbeat(rig)).await?;
    let health_sub = declare(keys::link_health_any(rig)).await?;
    let traffic_sub = declare(keys::link_traffic_any(rig)).await?;
    let start = Instant::now();
    let end = duration.map(|d| start + Duration::from_secs_f64(d));
    let mut view = View::default();
    let mut shown = view.states();
    let mut second = tokio::time::interval(Duration::from_secs(1));
    second.tick().await;
    let mut out = std::io::stdout().lock();
    // Stdout closed (e.g. `| head`): stop quietly.
    let mut print = |line: String| writeln!(out, "{line}").and_then(|()| out.flush()).is_ok();
    if !print(format!(
        "watching rig {rig}: {}, {}, {}, {}, {}",
        keys::slave_state(rig),
        keys::master_heartbeat(rig),
        keys::slave_heartbeat(rig),
        keys::link_health_any(rig),
        keys::link_traffic_any(rig)
    )) {
        return Ok(());
    }
    loop {
        let until_end = end.map_or(Duration::from_secs(3600), |e| {
            e.saturating_duration_since(Instant::now())
        });
        let mut notice = None;
        let periodic = tokio::select! {
            s = state_sub.recv_async() => {
                let s = s.map_err(|e| anyhow::anyhow!("{e}")).context("slave state subscriber closed")?;
                match decode_as::<SlaveState>(&s.payload().to_bytes()) {
                    Ok(st) => view.slave_state = Some((Instant::now(), st)),
                    Err(_) => view.rejected += 1,
                }
                false
            }
            s = master_hb_sub.recv_async() => {
                let s = s.map_err(|e| anyhow::anyhow!("{e}")).context("heartbeat subscriber closed")?;
                match decode_as::<Heartbeat>(&s.payload().to_bytes()) {
                    Ok(h) if h.role == StationRole::Master => view.master_hb = Some((Instant::now(), h)),
                    _ => view.rejected += 1,
                }
                false
            }
            s = slave_hb_sub.recv_async() => {
                let s = s.map_err(|e| anyhow::anyhow!("{e}")).context("heartbeat subscriber closed")?;
                match decode_as::<Heartbeat>(&s.payload().to_bytes()) {
                    Ok(h) if h.role == StationRole::Slave => view.slave_hb = Some((Instant::now(), h)),
                    _ => view.rejected += 1,
                }
                false
            }
            s = health_sub.recv_async() => {
                let s = s.map_err(|e| anyhow::anyhow!("{e}")).context("link health subscriber closed")?;
                match decode_as::<LinkHealth>(&s.payload().to_bytes()) {
                    // The role in the message must be the one of its key.
                    Ok(h) if s.key_expr().as_str() == keys::link_health(rig, h.role) => {
                        notice = view.update_health(Instant::now(), h);
                    }
                    _ => view.rejected += 1,
                }
                false
            }
            s = traffic_sub.recv_async() => {
                let s = s.map_err(|e| anyhow::anyhow!("{e}")).context("link traffic subscriber closed")?;
                match decode_as::<LinkTraffic>(&s.payload().to_bytes()) {
                    // The role in the message must be the one of its key.
                    Ok(t) if s.key_expr().as_str() == keys::link_traffic(rig, t.role) => {
                        view.update_traffic(Instant::now(), t);
                    }
                    _ => view.rejected += 1,
                }
                false
            }
            _ = second.tick() => true,
            _ = tokio::time::sleep(until_end) => break,
            _ = tokio::signal::ctrl_c() => break,
        };
        let now = Instant::now();
        let t_s = now.duration_since(start).as_secs_f64();
        let states = view.states();
        if let Some(notice) = notice {
            if !print(format!("{t_s:9.3} s  health  {notice}")) {
                break;
            }
        }
        let line = if states != shown {
            shown = states;
            Some(view.line(t_s, now, "change", false))
        } else if periodic {
            let line = view.line(t_s, now, "status", true);
            view.mark_traffic();
            Some(line)
        } else {
            None
        };
        if let Some(line) = line {
            if !print(line) {
                break;
            }
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{Cli, View, budget_ms, health_fields, health_notice, ms};
    use clap::CommandFactory;
    use protocol::{LinkHealth, LinkTraffic, StationRole};
    use std::time::{Duration, Instant};

    /// A quiet slave: the configured 20 ms budget, at most 100 ms.
    fn quiet(role: StationRole) -> LinkHealth {
        LinkHealth {
            role,
            seq: 1,
            sent_ns: 1_700_000_000_000_000_000,
            budget_configured_us: 20_000,
            budget_effective_us: 20_000,
            budget_max_us: 100_000,
            own_stall_max_us: 400,
            peer_stall_max_us: 1_100,
            too_noisy: false,
            hold_entries: 0,
            hold_entries_without_link_fault: 0,
            gaps_coasted: 0,
        }
    }

    /// The slave of `quiet` after stalls: the budget raised to 49 ms.
    fn noisy() -> LinkHealth {
        LinkHealth {
            seq: 2,
            budget_effective_us: 49_000,
            own_stall_max_us: 31_200,
            peer_stall_max_us: 27_000,
            too_noisy: true,
            hold_entries: 3,
            hold_entries_without_link_fault: 2,
            gaps_coasted: 41,
            ..quiet(StationRole::Slave)
        }
    }

    const NOISY_LINE: &str = "slave: host too noisy for the 20 ms HOLD budget: own loop stalled \
                              31.2 ms or longer, master's sends 27.0 ms or more apart, at least \
                              twice in the last 60 s; HOLD budget now 49 ms (at most 100 ms)";

    #[test]
    fn durations_are_shown_in_ms() {
        assert_eq!(ms(31_200), "31.2");
        assert_eq!(ms(27_000), "27.0");
        assert_eq!(ms(0), "0.0");
        assert_eq!(ms(u32::MAX), "4294967.3");
        assert_eq!(budget_ms(20_000), "20");
        assert_eq!(budget_ms(49_300), "49.3");
    }

    #[test]
    fn turning_noisy_is_one_line_naming_the_stalls_and_the_budget() {
        let quiet = quiet(StationRole::Slave);
        assert_eq!(
            health_notice(&noisy(), Some(&quiet)).as_deref(),
            Some(NOISY_LINE)
        );
        // A first link health that is already noisy says so too.
        assert_eq!(health_notice(&noisy(), None).as_deref(), Some(NOISY_LINE));
        // The master's peer is the slave.
        let master = LinkHealth {
            role: StationRole::Master,
            ..noisy()
        };
        let line = health_notice(&master, None).expect("noisy");
        assert!(line.starts_with("master: host too noisy"), "{line}");
        assert!(
            line.contains("slave's sends 27.0 ms or more apart"),
            "{line}"
        );
    }

    #[test]
    fn turning_quiet_is_one_line_with_the_budget_back() {
        assert_eq!(
            health_notice(&quiet(StationRole::Slave), Some(&noisy())).as_deref(),
            Some("slave: host quiet again: HOLD budget back to 20 ms")
        );
    }

    #[test]
    fn no_line_without_a_change() {
        let quiet = quiet(StationRole::Slave);
        assert_eq!(health_notice(&quiet, None), None);
        assert_eq!(health_notice(&quiet, Some(&quiet)), None);
        let louder = LinkHealth {
            budget_effective_us: 80_000,
            own_stall_max_us: 50_000,
            ..noisy()
        };
        assert_eq!(health_notice(&louder, Some(&noisy())), None);
    }

    #[test]
    fn noisy_line_says_when_the_budget_cannot_grow() {
        let at_max = LinkHealth {
            budget_effective_us: 100_000,
            own_stall_max_us: 90_000,
            ..noisy()
        };
        let line = health_notice(&at_max, None).expect("noisy");
        assert!(
            line.ends_with("; HOLD budget now at its maximum, 100 ms"),
            "{line}"
        );
        let fixed = LinkHealth {
            budget_effective_us: 20_000,
            budget_max_us: 20_000,
            ..noisy()
        };
        let line = health_notice(&fixed, None).expect("noisy");
        assert!(
            line.ends_with("; HOLD budget stays 20 ms (not adaptive)"),
            "{line}"
        );
    }

    #[test]
    fn lines_show_budget_and_noise_and_status_lines_the_counters() {
        assert_eq!(
            health_fields(&noisy(), false, false),
            "  slave_hold_budget 49 ms (noisy)  slave_stall_max own 31.2 ms peer 27.0 ms"
        );
        assert_eq!(
            health_fields(&noisy(), true, true),
            "  slave_hold_budget 49 ms (noisy, stale)  slave_stall_max own 31.2 ms peer 27.0 ms  \
             slave_hold_entries 3 (2 without link fault)  slave_gaps_coasted 41"
        );
    }

    #[test]
    fn view_prints_one_notice_per_change_per_station() {
        let t0 = Instant::now();
        let mut view = View::default();
        assert_eq!(view.update_health(t0, quiet(StationRole::Master)), None);
        assert_eq!(view.update_health(t0, quiet(StationRole::Slave)), None);
        assert_eq!(view.update_health(t0, noisy()).as_deref(), Some(NOISY_LINE));
        // The master's quiet messages do not clear the slave's noisy state.
        assert_eq!(view.update_health(t0, quiet(StationRole::Master)), None);
        assert_eq!(view.update_health(t0, noisy()), None);
        assert!(
            view.update_health(t0, quiet(StationRole::Slave))
                .is_some_and(|l| l.contains("quiet again"))
        );
        // The existing fields come first, unchanged; then the stations' health, master first.
        let line = view.line(1.5, t0 + Duration::from_millis(100), "status", true);
        assert!(
            line.starts_with(
                "    1.500 s  status  master ?  slave ?  link down  slave_state_seq -  \
                 applied_setpoint_seq -  master_hb_seq -  slave_hb_seq -  master_hold_budget 20 ms \
                 (quiet)"
            ),
            "{line}"
        );
        assert!(
            line.ends_with(
                "  slave_hold_budget 20 ms (quiet)  slave_stall_max own 0.4 ms peer 1.1 ms  \
                 slave_hold_entries 0 (0 without link fault)  slave_gaps_coasted 0"
            ),
            "{line}"
        );
        let change = view.line(1.5, t0 + Duration::from_secs(1), "change", false);
        assert!(!change.contains("hold_entries"), "{change}");
        assert!(change.contains("(quiet, stale)"), "{change}");
    }

    fn traffic(role: StationRole, rx: u64, seq_gaps: u64) -> LinkTraffic {
        LinkTraffic {
            role,
            seq: 1,
            sent_ns: 1_700_000_000_000_000_000,
            rx,
            seq_gaps,
            rtt_samples: 0,
            rtt_p50_us: 0,
            rtt_max_us: 0,
            delivery_excess_max_us: 0,
            playout_us: 0,
        }
    }

    #[test]
    fn status_lines_show_round_trip_loss_jitter_and_playout_per_period() {
        let t0 = Instant::now();
        let mut view = View::default();
        // Nothing before the first message.
        assert!(!view.line(0.5, t0, "status", true).contains("rtt"));
        view.update_traffic(
            t0,
            LinkTraffic {
                rtt_samples: 100,
                rtt_p50_us: 1_200,
                rtt_max_us: 4_000,
                delivery_excess_max_us: 900,
                ..traffic(StationRole::Master, 990, 10)
            },
        );
        view.update_traffic(
            t0,
            LinkTraffic {
                rtt_samples: 100,
                rtt_p50_us: 1_300,
                rtt_max_us: 2_500,
                ..traffic(StationRole::Master, 1_090, 10)
            },
        );
        view.update_traffic(
            t0,
            LinkTraffic {
                delivery_excess_max_us: 7_300,
                playout_us: 8_000,
                ..traffic(StationRole::Slave, 2_000, 0)
            },
        );
        let line = view.line(1.0, t0, "status", true);
        assert!(
            line.ends_with(
                "  rtt 1.3 ms (max 4.0 ms, 200 round trips; one-way ~0.7 ms)  master_rx_loss \
                 0.9 % since start (10 of 1100)  master_jitter_max 0.9 ms  slave_rx_loss 0.0 % \
                 since start (0 of 2000)  slave_jitter_max 7.3 ms  slave_playout 8.0 ms"
            ),
            "{line}"
        );
        // The next period: 50 lost of 1000 on the slave, no round trip on the master.
        view.mark_traffic();
        view.update_traffic(t0, traffic(StationRole::Slave, 2_950, 50));
        view.update_traffic(t0, traffic(StationRole::Master, 1_090, 10));
        let line = view.line(2.0, t0 + Duration::from_millis(100), "status", true);
        assert!(
            line.contains("  rtt - (no round trip)  master_rx_loss - (0 of 0)"),
            "{line}"
        );
        assert!(
            line.contains("  slave_rx_loss 5.0 % (50 of 1000)  slave_jitter_max 0.0 ms"),
            "{line}"
        );
        // A restarted slave counts from 0: its loss is since its start again.
        view.mark_traffic();
        view.update_traffic(t0, traffic(StationRole::Slave, 100, 1));
        let line = view.line(3.0, t0 + Duration::from_secs(3), "status", true);
        assert!(
            line.contains("slave_rx_loss 1.0 % since start (1 of 101)"),
            "{line}"
        );
        // A change line carries none of it.
        assert!(!view.line(3.0, t0, "change", false).contains("rx_loss"));
    }

    /// clap's own consistency checks (duplicate flags, bad groups), which release builds skip.
    #[test]
    fn command_line_is_consistent() {
        Cli::command().debug_assert();
    }
}
