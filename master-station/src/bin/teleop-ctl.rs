//! `teleop-ctl`: the operator console of a rig. Sends one [`OperatorCommand`] to the stations
//! (`teleop/<rig>/operator/command`, which both the master and the slave subscribe) or watches
//! both stations' states.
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

use std::io::Write as _;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use protocol::keys::{self, Rig};
use protocol::{
    Heartbeat, Message, NullSpaceMode, OperatorCommand, SlaveState, StationRole, decode_as,
    encode_to_vec,
};
use station_runtime::net::NetArgs;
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
        /// `tmi`, `yoshikawa` or `rehab` (rehab is ignored by a tmi/yoshikawa master).
        #[arg(value_enum)]
        mode: ModeArg,
    },
    /// Print both stations' states: one line per change and one per second.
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
    /// Rehabilitation (no null space; only a rehab master accepts it).
    Rehab,
}

impl From<ModeArg> for NullSpaceMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Tmi => Self::Tmi,
            ModeArg::Yoshikawa => Self::Yoshikawa,
            ModeArg::Rehab => Self::Rehab,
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
            Self::Mode { mode } => OperatorCommand::SetNullSpaceMode((*mode).into()),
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
        let session = cli.net.open().await.context("opening the zenoh session")?;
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
    let payload =
        encode_to_vec(&Message::OperatorCommand(cmd)).context("encoding the operator command")?;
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
        OperatorCommand::SetNullSpaceMode(m) => format!("mode {}", m.as_str()),
    }
}

/// What `watch` knows about the rig.
#[derive(Debug, Default)]
struct View {
    master_hb: Option<(Instant, Heartbeat)>,
    slave_hb: Option<(Instant, Heartbeat)>,
    slave_state: Option<(Instant, SlaveState)>,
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

    fn line(&self, t_s: f64, now: Instant, why: &str) -> String {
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
        format!(
            "{t_s:9.3} s  {why:6}  master {}{}  slave {}{}  link {link}  slave_state_seq {}  \
             applied_setpoint_seq {}  master_hb_seq {}  slave_hb_seq {}{}",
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
        "watching rig {rig}: {}, {}, {}",
        keys::slave_state(rig),
        keys::master_heartbeat(rig),
        keys::slave_heartbeat(rig)
    )) {
        return Ok(());
    }
    loop {
        let until_end = end.map_or(Duration::from_secs(3600), |e| {
            e.saturating_duration_since(Instant::now())
        });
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
            _ = second.tick() => true,
            _ = tokio::time::sleep(until_end) => break,
            _ = tokio::signal::ctrl_c() => break,
        };
        let now = Instant::now();
        let t_s = now.duration_since(start).as_secs_f64();
        let states = view.states();
        let line = if states != shown {
            shown = states;
            Some(view.line(t_s, now, "change"))
        } else if periodic {
            Some(view.line(t_s, now, "status"))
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
    use super::Cli;
    use clap::CommandFactory;

    /// clap's own consistency checks (duplicate flags, bad groups), which release builds skip.
    #[test]
    fn command_line_is_consistent() {
        Cli::command().debug_assert();
    }
}
