//! Pieces both station binaries share outside the control thread: the configuration checks
//! both station configs make ([`ConfigError`]), receive counters with the rejection
//! categories, the `link` and summary objects, a one-line-per-burst logger, tracing set-up,
//! the signal-driven stop, the recorder feeder thread and the summary's transition lines.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use protocol::TeleopState;
use serde::{Deserialize, Serialize};
use teleop::gate::RejectReason;
use teleop::link::{LinkHealthSnapshot, LinkRule, LinkRuleSettings, LinkRuleStats, NoiseNotice};
use teleop::machine::{TeleopConfig, Transition};
use teleop::stats::Percentiles;

use crate::handover::RingReceiver;
use crate::outbox::PublisherSettings;
use crate::rt::StopFlag;

/// A station configuration value out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config `{field}`: {why}")]
pub struct ConfigError {
    /// Field name.
    pub field: &'static str,
    /// What is wrong.
    pub why: String,
}

/// The command-line flags both stations have (`#[command(flatten)]`), besides the network's
/// ([`crate::net::NetArgs`]).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct StationArgs {
    /// Station configuration (TOML); every field has a default (see
    /// `--print-default-config`), unknown fields are errors.
    #[arg(long, value_name = "FILE.toml")]
    pub station_config: Option<std::path::PathBuf>,
    /// Print the default station configuration and exit.
    #[arg(long)]
    pub print_default_config: bool,
    /// Rig name (overrides the config file).
    #[arg(long)]
    pub rig: Option<String>,
    /// Control-loop rate, Hz (overrides the config file).
    #[arg(long)]
    pub rate_hz: Option<u32>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Record to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<std::path::PathBuf>,
    /// Write the JSON summary here on exit.
    #[arg(long, value_name = "FILE.json")]
    pub summary: Option<std::path::PathBuf>,
    /// Write per-setpoint latency samples here on exit, for `teleop-bench` (CSV; the
    /// master's: setpoint seq, round trip ns; the slave's: setpoint seq, tick wait,
    /// processing, publish hand-over and its wake-up and put parts, ns).
    #[arg(long, value_name = "FILE.csv")]
    pub latency_samples: Option<std::path::PathBuf>,
}

/// Why a station's TOML configuration file could not be loaded (the cause is the source).
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error("reading station config {}", path.display())]
    Read {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a valid configuration (syntax, unknown field, wrong type).
    #[error("parsing station config {}", path.display())]
    Parse {
        /// The file.
        path: std::path::PathBuf,
        /// Why, with the line and column.
        #[source]
        source: Box<toml::de::Error>,
    },
}

/// A station's configuration: the TOML file at `path` (unknown fields rejected by `T`), or
/// `T::default()` without one. Values are not checked here (the config's `validate` does).
pub(crate) fn load_config<T>(path: Option<&std::path::Path>) -> Result<T, ConfigFileError>
where
    T: serde::de::DeserializeOwned + Default,
{
    let Some(path) = path else {
        return Ok(T::default());
    };
    let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
        path: path.to_owned(),
        source,
    })?;
    toml::from_str(&text).map_err(|source| ConfigFileError::Parse {
        path: path.to_owned(),
        source: Box::new(source),
    })
}

/// A station's configuration type, for [`configure`] and [`check_config_type`].
pub trait StationConfig: Serialize + serde::de::DeserializeOwned + Default {
    /// The rig name and the loop rate (which `--rig` and `--rate-hz` override).
    fn rig_and_rate(&mut self) -> (&mut String, &mut u32);

    /// Checks every value.
    fn validate(&self) -> Result<(), ConfigError>;
}

/// Why [`configure`] gave no configuration to run with.
#[derive(Debug, thiserror::Error)]
pub enum ConfigureError {
    /// The default configuration could not be printed.
    #[error(transparent)]
    Print(#[from] toml::ser::Error),
    /// The configuration file could not be loaded.
    #[error(transparent)]
    File(#[from] ConfigFileError),
    /// A value is out of range.
    #[error("invalid station configuration")]
    Invalid(#[source] ConfigError),
    /// `--duration` is not a positive number of seconds.
    #[error(transparent)]
    Duration(ConfigError),
    /// The rig name is not valid in a key expression.
    #[error("invalid rig name")]
    Rig(#[source] protocol::keys::RigError),
}

/// The configuration a station runs with: with `--print-default-config`, prints the default
/// and returns `None`; otherwise the `--station-config` file (or the default) with `--rig`,
/// `--rate-hz` and then the station's own flags (`own`) applied, checked, with its rig; and
/// `--duration` checked.
pub fn configure<C: StationConfig>(
    args: &StationArgs,
    own: impl FnOnce(&mut C),
) -> Result<Option<(C, protocol::keys::Rig)>, ConfigureError> {
    if args.print_default_config {
        print!("{}", toml::to_string_pretty(&C::default())?);
        return Ok(None);
    }
    let mut config: C = load_config(args.station_config.as_deref())?;
    let (rig, rate_hz) = config.rig_and_rate();
    if let Some(r) = &args.rig {
        rig.clone_from(r);
    }
    if let Some(hz) = args.rate_hz {
        *rate_hz = hz;
    }
    own(&mut config);
    config.validate().map_err(ConfigureError::Invalid)?;
    check_duration(args.duration).map_err(ConfigureError::Duration)?;
    let rig = protocol::keys::Rig::new(config.rig_and_rate().0).map_err(ConfigureError::Rig)?;
    Ok(Some((config, rig)))
}

/// The checks a station's tests make of its configuration type, `Err` naming the first that
/// fails: the default is valid and survives a TOML round trip, the shipped `example` file
/// loads and is valid, and the `[publisher]` section rejects unknown fields and too long a
/// spin window.
pub fn check_config_type<C>(example: &str) -> Result<(), String>
where
    C: StationConfig + PartialEq + std::fmt::Debug,
{
    let d = C::default();
    d.validate()
        .map_err(|e| format!("the default is invalid: {e}"))?;
    let text = toml::to_string_pretty(&d).map_err(|e| e.to_string())?;
    let back: C = toml::from_str(&text).map_err(|e| e.to_string())?;
    if back != d {
        return Err(format!(
            "the default changed in a TOML round trip: {back:?}"
        ));
    }
    let c: C = toml::from_str(example).map_err(|e| format!("the example: {e}"))?;
    c.validate()
        .map_err(|e| format!("the example is invalid: {e}"))?;
    if toml::from_str::<C>("[publisher]\nspin = 1").is_ok() {
        return Err("`[publisher] spin` was accepted".into());
    }
    let spin = |us: u32| toml::from_str::<C>(&format!("[publisher]\nspin_us = {us}"));
    if spin(20_000).map_err(|e| e.to_string())?.validate().is_ok() {
        return Err("`spin_us = 20000` was accepted".into());
    }
    spin(200)
        .map_err(|e| e.to_string())?
        .validate()
        .map_err(|e| format!("`spin_us = 200` is invalid: {e}"))
}

/// A `--duration` flag: absent, or finite and positive seconds.
pub(crate) fn check_duration(duration_s: Option<f64>) -> Result<(), ConfigError> {
    match duration_s {
        Some(d) if !(d.is_finite() && d > 0.0) => Err(ConfigError {
            field: "--duration",
            why: format!("must be a positive number of seconds, got {d}"),
        }),
        _ => Ok(()),
    }
}

/// The stations' tokio runtime: two worker threads for zenoh, signals and the heartbeat.
pub fn station_tokio_runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}

/// `v` must be finite and positive.
pub fn positive(field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError {
            field,
            why: format!("must be finite and > 0, got {v}"),
        })
    }
}

/// The checks every station configuration shares: a valid rig name and a loop rate the
/// real-time loop accepts.
pub fn validate_rig_and_rate(rig: &str, rate_hz: u32) -> Result<(), ConfigError> {
    protocol::keys::Rig::new(rig).map_err(|e| ConfigError {
        field: "rig",
        why: e.to_string(),
    })?;
    if rate_hz == 0 || rate_hz > crate::rt::RtLoop::MAX_RATE_HZ {
        return Err(ConfigError {
            field: "rate_hz",
            why: format!("must be 1..=20000, got {rate_hz}"),
        });
    }
    Ok(())
}

/// The settings every station configuration has, for [`validate_shared_settings`].
#[derive(Debug, Clone, Copy)]
pub struct SharedSettings<'a> {
    /// Control-loop rate, Hz.
    pub rate_hz: u32,
    /// HOLD budget, ms.
    pub watchdog_budget_ms: f64,
    /// The link rule's adaptation.
    pub link_rule: LinkRuleSettings,
    /// RK4 substeps of the simulated plant per cycle.
    pub plant_substeps: u32,
    /// `[publisher]`.
    pub publisher: &'a PublisherSettings,
    /// `[teleop]`.
    pub teleop: &'a TeleopConfig,
}

/// The [`SharedSettings`] of a station configuration `c` (whose fields have these names).
#[macro_export]
macro_rules! shared_settings {
    ($c:expr) => {
        $crate::station::SharedSettings {
            rate_hz: $c.rate_hz,
            watchdog_budget_ms: $c.watchdog_budget_ms,
            link_rule: $c.link_rule,
            plant_substeps: $c.plant_substeps,
            publisher: &$c.publisher,
            teleop: &$c.teleop,
        }
    };
}

/// The other checks every station configuration shares (after [`validate_rig_and_rate`] and
/// its own): a link rule it accepts, RK4 substeps in 1..=100, a watchdog budget of more than
/// two control periods at `rate_hz` (the link rule's timeout is the budget minus two
/// periods), and the `[publisher]` and `[teleop]` sections.
pub fn validate_shared_settings(s: &SharedSettings<'_>) -> Result<(), ConfigError> {
    let (rate_hz, watchdog_budget_ms) = (s.rate_hz, s.watchdog_budget_ms);
    LinkRule::new(watchdog_budget_ms, s.link_rule, rate_hz).map_err(|e| ConfigError {
        field: "link_rule",
        why: e.to_string(),
    })?;
    if s.plant_substeps == 0 || s.plant_substeps > 100 {
        return Err(ConfigError {
            field: "plant_substeps",
            why: "must be 1..=100".into(),
        });
    }
    let period_ms = 1e3 / f64::from(rate_hz);
    if watchdog_budget_ms <= 2.0 * period_ms {
        return Err(ConfigError {
            field: "watchdog_budget_ms",
            why: format!(
                "{watchdog_budget_ms} ms is not more than two control periods ({period_ms} ms each)"
            ),
        });
    }
    s.publisher.validate().map_err(|why| ConfigError {
        field: "publisher.spin_us",
        why,
    })?;
    s.teleop.validate().map_err(|e| ConfigError {
        field: "teleop",
        why: e.to_string(),
    })
}

/// How far back a reordered message still fills its gap, sequence numbers (256 ms of a
/// 1 kHz sender); a message further back than that comes from a restarted sender.
pub const SEQ_WINDOW: u64 = 256;

/// Receive-side counters of one topic (lock-free, shared with the subscriber callback).
#[derive(Debug, Default)]
pub struct RxCounters {
    /// Largest delivery excess of a valid message since the control thread last took it, ns
    /// (see [`teleop::gate::StalenessFilter::excess_ns`] and [`Self::take_delivery_excess_ns`]).
    pub delivery_excess_ns: AtomicU64,
    /// Valid messages.
    pub rx: AtomicU64,
    /// Sequence numbers of the sender's skipped and not arrived (yet): lost on the way. A
    /// message reordered on the way fills the gap it left when it comes (within the newest
    /// [`SEQ_WINDOW`]); a duplicate counts nothing.
    pub seq_gaps: AtomicU64,
    /// Last sequence number seen.
    pub last_seq: AtomicU64,
    /// The newest sequence number seen (0: none yet).
    max_seq: AtomicU64,
    /// Which of the [`SEQ_WINDOW`] sequence numbers up to `max_seq` arrived, a bit each by
    /// `seq % SEQ_WINDOW` (written by the one subscriber callback only).
    seen: [AtomicU64; (SEQ_WINDOW / 64) as usize],
    /// Times the staleness filter took a steadily longer delay as the new normal.
    pub delay_rebaselines: AtomicU64,
    /// Times the subscriber was declared again after a silent period (see
    /// `Station::input`: a declaration lost on a lossy UDP link is not sent again).
    pub redeclared: AtomicU64,
    /// Largest delivery excess since the link-traffic report last took it, ns (see
    /// [`Self::take_window_delivery_excess_ns`]).
    window_delivery_excess_ns: AtomicU64,
    rejected: [AtomicU64; RejectReason::ALL.len()],
}

impl RxCounters {
    /// Notes the delivery excess of a valid message (the skeleton does, from its gate).
    pub(crate) fn note_delivery_excess(&self, excess_ns: u64) {
        self.delivery_excess_ns
            .fetch_max(excess_ns, Ordering::Relaxed);
        self.window_delivery_excess_ns
            .fetch_max(excess_ns, Ordering::Relaxed);
    }

    /// The largest delivery excess since the previous call, ns, and a reset (the link-traffic
    /// report's window; the control thread's [`Self::take_delivery_excess_ns`] is apart).
    pub fn take_window_delivery_excess_ns(&self) -> u64 {
        self.window_delivery_excess_ns.swap(0, Ordering::Relaxed)
    }

    /// The largest delivery excess since the previous call, ns, and a reset (lock-free: for
    /// the control thread, once per tick).
    pub fn take_delivery_excess_ns(&self) -> u64 {
        self.delivery_excess_ns.swap(0, Ordering::Relaxed)
    }

    /// Counts a re-baseline of the staleness filter (a steady step up of the delay).
    pub fn note_delay_rebaseline(&self) {
        self.delay_rebaselines.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a rejected payload.
    pub fn reject(&self, why: RejectReason) {
        self.rejected[why.index()].fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a valid message with sequence number `seq` (from the one subscriber callback):
    /// a jump forward by more than one opens gaps, a late message within [`SEQ_WINDOW`]
    /// fills its own, a duplicate counts nothing, and a restart of the sender (`seq` further
    /// back than the window) starts afresh without a gap.
    pub fn accept(&self, seq: u64) {
        self.rx.fetch_add(1, Ordering::Relaxed);
        self.last_seq.store(seq, Ordering::Relaxed);
        let max = self.max_seq.load(Ordering::Relaxed);
        if max == 0 || seq.saturating_add(SEQ_WINDOW) <= max {
            for w in &self.seen {
                w.store(0, Ordering::Relaxed);
            }
            self.max_seq.store(seq, Ordering::Relaxed);
            self.mark_seen(seq, true);
        } else if seq > max {
            self.seq_gaps.fetch_add(seq - max - 1, Ordering::Relaxed);
            for skipped in (max + 1)..seq.min(max + 1 + SEQ_WINDOW) {
                self.mark_seen(skipped, false);
            }
            self.mark_seen(seq, true);
            self.max_seq.store(seq, Ordering::Relaxed);
        } else if !self.mark_seen(seq, true) {
            // Late, not seen before: the gap it left is filled.
            let _ = self
                .seq_gaps
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |g| g.checked_sub(1));
        }
    }

    /// Sets (`seen`) or clears the window's bit of `seq`; returns whether it was set.
    fn mark_seen(&self, seq: u64, seen: bool) -> bool {
        let bit = seq % SEQ_WINDOW;
        let word = &self.seen[(bit / 64) as usize];
        let mask = 1u64 << (bit % 64);
        let before = if seen {
            word.fetch_or(mask, Ordering::Relaxed)
        } else {
            word.fetch_and(!mask, Ordering::Relaxed)
        };
        before & mask != 0
    }

    /// Rejections by reason (only non-zero ones).
    #[must_use]
    pub fn rejected_by(&self) -> BTreeMap<String, u64> {
        RejectReason::ALL
            .iter()
            .filter_map(|r| {
                let n = self.rejected[r.index()].load(Ordering::Relaxed);
                (n > 0).then(|| (r.as_str().to_owned(), n))
            })
            .collect()
    }

    /// Total rejections.
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.rejected
            .iter()
            .map(|a| a.load(Ordering::Relaxed))
            .sum()
    }
}

/// The `link` object of a station summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// Valid messages received on the main topic (setpoints / slave states).
    pub rx: u64,
    /// Messages sent on the main topic.
    pub tx: u64,
    /// Payloads rejected (all reasons).
    pub rejected: u64,
    /// Rejections by reason.
    pub rejected_by: BTreeMap<String, u64>,
    /// Sequence-number gaps.
    pub seq_gaps: u64,
    /// Times the staleness filter took a steadily longer delay as the new normal.
    pub delay_rebaselines: u64,
    /// Times the main input's subscriber was declared again after a silent period.
    pub redeclared: u64,
    /// Master: setpoint -> acknowledging slave-state round trip. Slave: age of each applied
    /// setpoint. Microseconds.
    pub latency_us: Percentiles,
}

/// Logs the first occurrence of a repeated problem at once, then at most one line per
/// `interval` saying how many more happened ("one line per burst").
#[derive(Debug)]
pub(crate) struct BurstLog {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl BurstLog {
    /// A logger emitting at most one line per `interval`.
    #[must_use]
    pub const fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: None,
            suppressed: 0,
        }
    }

    /// Call on every occurrence; returns `Some(n)` when a line should be logged now, `n`
    /// being the occurrences folded into it (1 for the first).
    pub fn hit(&mut self) -> Option<u64> {
        let now = Instant::now();
        self.suppressed += 1;
        match self.last {
            Some(t) if now.duration_since(t) < self.interval => None,
            _ => {
                self.last = Some(now);
                let n = self.suppressed;
                self.suppressed = 0;
                Some(n)
            }
        }
    }
}

/// Default log filter: the stations' own warnings only. Zenoh's internal logs (e.g. its
/// shutdown chatter) stay off unless `RUST_LOG` asks for them; its failures reach us as errors.
pub(crate) const DEFAULT_LOG_FILTER: &str =
    "off,master_station=warn,slave_station=warn,station_runtime=warn,integration_tests=warn";

/// Installs a `tracing` subscriber on stderr: [`DEFAULT_LOG_FILTER`] unless `RUST_LOG` is set.
pub fn init_tracing() {
    use std::io::IsTerminal as _;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// Raises `stop` on SIGINT or SIGTERM (spawns a task on the current tokio runtime).
pub fn stop_on_signals(stop: StopFlag) -> std::io::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut int = signal(SignalKind::interrupt())?;
    let mut term = signal(SignalKind::terminate())?;
    tokio::spawn(async move {
        tokio::select! {
            _ = int.recv() => tracing::info!("SIGINT: stopping"),
            _ = term.recv() => tracing::info!("SIGTERM: stopping"),
        }
        stop.stop();
    });
    Ok(())
}

/// Prints `text` on stdout; a closed pipe (`| head`) is not an error worth a panic.
pub(crate) fn print_ignoring_broken_pipe(text: &str) {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    let _ = out.write_all(text.as_bytes());
    let _ = out.flush();
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &std::path::Path, value: &impl Serialize) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")
}

/// How often the thread of [`spawn_recorder_feeder`] drains its ring.
pub(crate) const FEEDER_PERIOD: Duration = Duration::from_millis(20);

/// Spawns the thread (named `name`) that turns the control thread's `Copy` events into
/// recorder messages: every [`FEEDER_PERIOD`] it hands everything queued in `rx` to
/// `on_event`, until `stop` is raised, and then drains once more so nothing queued before the
/// stop is lost. `on_event` runs on that thread, where building JSON and allocating are fine.
pub(crate) fn spawn_recorder_feeder<E: Send + 'static>(
    name: &str,
    mut rx: RingReceiver<E>,
    stop: StopFlag,
    mut on_event: impl FnMut(E) + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name(name.to_owned())
        .spawn(move || {
            while !stop.is_stopped() {
                rx.drain(&mut on_event);
                std::thread::sleep(FEEDER_PERIOD);
            }
            rx.drain(&mut on_event);
        })
}

/// Appends the summary's state lines to `text`: `states    final <state>; transitions:` and
/// one `  <t_s> s  <from> -> <to> (<reason>)` line per transition.
pub(crate) fn write_transitions(
    text: &mut String,
    final_state: TeleopState,
    transitions: &[Transition],
) {
    use std::fmt::Write as _;
    let _ = writeln!(text, "states    final {final_state}; transitions:");
    for t in transitions {
        let _ = writeln!(
            text,
            "  {:8.3} s  {} -> {} ({})",
            t.t_s, t.from, t.to, t.reason
        );
    }
}

/// The heartbeat task's side of the link rule: turns the control thread's
/// [`LinkHealthSnapshot`]s into [`protocol::LinkHealth`] messages and says once, in the log,
/// when the host becomes too noisy for the configured budget and when it is quiet again.
pub(crate) struct LinkHealthReporter {
    role: protocol::StationRole,
    peer: &'static str,
    seq: u64,
    notice: NoiseNotice,
    start: Instant,
    publisher: Option<zenoh::pubsub::Publisher<'static>>,
    traffic: Option<zenoh::pubsub::Publisher<'static>>,
}

/// Where the link-traffic message's figures come from (the receive side's counters and the
/// master's round trips: the async side, never the control thread).
#[derive(Default, Clone)]
pub(crate) struct TrafficSources {
    /// The counters of the input the station's link rule watches.
    pub rx: Option<Arc<RxCounters>>,
    /// The master's round-trip probe.
    pub round_trips: Option<Arc<crate::probe::RoundTrips>>,
}

impl TrafficSources {
    /// The link-traffic message `seq` from these sources and `snapshot` (the playout delay),
    /// taking their windows.
    fn take(
        &self,
        role: protocol::StationRole,
        seq: u64,
        sent_ns: u64,
        snapshot: &LinkHealthSnapshot,
    ) -> protocol::LinkTraffic {
        let us = |ns: u64| u32::try_from(ns / 1_000).unwrap_or(u32::MAX);
        let rtt = self
            .round_trips
            .as_ref()
            .map(|r| r.take_window())
            .unwrap_or_default();
        let rx = self.rx.as_deref();
        protocol::LinkTraffic {
            role,
            seq,
            sent_ns,
            rx: rx.map_or(0, |c| c.rx.load(Ordering::Relaxed)),
            seq_gaps: rx.map_or(0, |c| c.seq_gaps.load(Ordering::Relaxed)),
            rtt_samples: u32::try_from(rtt.samples).unwrap_or(u32::MAX),
            rtt_p50_us: us(rtt.p50_ns),
            rtt_max_us: us(rtt.max_ns).max(us(rtt.p50_ns)),
            delivery_excess_max_us: rx.map_or(0, |c| us(c.take_window_delivery_excess_ns())),
            playout_us: teleop::link::us(snapshot.playout_s),
        }
    }
}

impl LinkHealthReporter {
    /// A reporter for the station `role`, whose peer is called `peer` in the log (no
    /// publisher: [`Self::report`] only).
    #[must_use]
    pub fn new(role: protocol::StationRole, peer: &'static str) -> Self {
        Self {
            role,
            peer,
            seq: 0,
            notice: NoiseNotice::default(),
            start: Instant::now(),
            publisher: None,
            traffic: None,
        }
    }

    /// A reporter that publishes on `teleop/<rig>/health/<role>` and
    /// `teleop/<rig>/traffic/<role>` (drop congestion control, the heartbeat's priority).
    pub async fn declare(
        session: &zenoh::Session,
        rig: &protocol::keys::Rig,
        role: protocol::StationRole,
        peer: &'static str,
    ) -> Result<Self, String> {
        let declare = |key: String| async move {
            session
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .priority(zenoh::qos::Priority::InteractiveHigh)
                .await
                .map_err(|e| format!("declaring publisher {key}: {e}"))
        };
        let publisher = declare(protocol::keys::link_health(rig, role)).await?;
        let traffic = declare(protocol::keys::link_traffic(rig, role)).await?;
        Ok(Self {
            publisher: Some(publisher),
            traffic: Some(traffic),
            ..Self::new(role, peer)
        })
    }

    /// [`Self::report`] and [`Self::report_traffic`], then puts both messages (a failed put
    /// is dropped, like a heartbeat).
    pub async fn publish(&mut self, snapshot: &LinkHealthSnapshot, sources: &TrafficSources) {
        let now = crate::recorder::unix_time_ns();
        let health = self.report(snapshot, now);
        let traffic = self.report_traffic(snapshot, sources, now);
        if let (Some(bytes), Some(p)) = (health, &self.publisher) {
            let _ = p.put(bytes).await;
        }
        if let (Some(bytes), Some(p)) = (traffic, &self.traffic) {
            let _ = p.put(bytes).await;
        }
    }

    /// The encoded link-traffic message (the same `seq` as the link health just reported),
    /// its windows taken from `sources`.
    pub fn report_traffic(
        &mut self,
        snapshot: &LinkHealthSnapshot,
        sources: &TrafficSources,
        sent_ns: u64,
    ) -> Option<Vec<u8>> {
        let msg = sources.take(self.role, self.seq, sent_ns, snapshot);
        protocol::encode_to_vec(&protocol::Message::LinkTraffic(msg)).ok()
    }

    /// Logs a notice if the noise state changed, and returns the encoded message to put.
    pub fn report(&mut self, snapshot: &LinkHealthSnapshot, sent_ns: u64) -> Option<Vec<u8>> {
        if let Some(text) =
            self.notice
                .update(self.start.elapsed().as_secs_f64(), snapshot, self.peer)
        {
            if snapshot.too_noisy {
                tracing::warn!("{text}");
            } else {
                tracing::info!("{text}");
            }
        }
        self.seq += 1;
        let msg = protocol::Message::LinkHealth(snapshot.to_wire(self.role, self.seq, sent_ns));
        protocol::encode_to_vec(&msg).ok()
    }
}

/// The summary's line about the link rule, e.g. `link rule budget 20 ms (in force 20-49 ms,
/// adaptive up to 100 ms); host too noisy for 12.3 s; stalls: own 31.2 ms, master 27.0 ms;
/// 41 gaps coasted (longest 18.2 ms)`.
pub(crate) fn write_link_rule(text: &mut String, stats: &LinkRuleStats, peer: &str) {
    use std::fmt::Write as _;
    let adapt = if stats.adaptive {
        format!("adaptive up to {:.0} ms", stats.budget_max_ms)
    } else {
        "fixed".to_owned()
    };
    let noisy = if stats.too_noisy {
        format!(
            "host too noisy for the budget during {:.1} s",
            stats.too_noisy_s
        )
    } else {
        "host quiet enough for the budget".to_owned()
    };
    let _ = writeln!(
        text,
        "link rule budget {:.0} ms (in force up to {:.0} ms, {adapt}); {noisy}; longest stalls: own {:.1} ms, {peer} {:.1} ms, delivery {:.1} ms; {} gaps coasted (longest {:.1} ms)",
        stats.budget_ms,
        stats.budget_ms_max_used,
        stats.own_stall_ms_max,
        stats.peer_stall_ms_max,
        stats.delivery_excess_ms_max,
        stats.gaps_coasted,
        stats.coast_ms_max,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_traffic_takes_its_windows_and_keeps_the_totals() {
        let rx = Arc::new(RxCounters::default());
        let rtt = Arc::new(crate::probe::RoundTrips::new(0));
        let sources = TrafficSources {
            rx: Some(Arc::clone(&rx)),
            round_trips: Some(Arc::clone(&rtt)),
        };
        rx.rx.store(990, Ordering::Relaxed);
        rx.seq_gaps.store(10, Ordering::Relaxed);
        rx.note_delivery_excess(3_000_000);
        rx.note_delivery_excess(1_000_000);
        // Round trips of 1, 2 and 9 ms (setpoints 1-3 sent at 0).
        for (seq, ms) in [(1, 1), (2, 2), (3, 9)] {
            rtt.sent(seq, 0);
            rtt.acked(seq, ms * 1_000_000);
        }
        let snap = LinkHealthSnapshot {
            playout_s: 0.0045,
            ..LinkHealthSnapshot::default()
        };
        let mut reporter = LinkHealthReporter::new(protocol::StationRole::Master, "slave");
        let health = reporter.report(&snap, 7).expect("encodes");
        assert!(matches!(
            protocol::decode(&health),
            Ok(protocol::Message::LinkHealth(_))
        ));
        let bytes = reporter
            .report_traffic(&snap, &sources, 7)
            .expect("encodes");
        let Ok(protocol::Message::LinkTraffic(t)) = protocol::decode(&bytes) else {
            panic!("not a link traffic message");
        };
        assert_eq!((t.seq, t.sent_ns, t.rx, t.seq_gaps), (1, 7, 990, 10));
        assert_eq!(t.rtt_samples, 3);
        assert!((1_900..=2_100).contains(&t.rtt_p50_us), "{t:?}");
        assert!((8_900..=9_100).contains(&t.rtt_max_us), "{t:?}");
        assert_eq!(t.delivery_excess_max_us, 3_000);
        assert_eq!(t.playout_us, 4_500);
        // The next window is empty; the totals stay; the control thread's excess is apart.
        let t2 = sources.take(protocol::StationRole::Master, 2, 8, &snap);
        assert_eq!((t2.rtt_samples, t2.rtt_p50_us, t2.rtt_max_us), (0, 0, 0));
        assert_eq!((t2.rx, t2.delivery_excess_max_us), (990, 0));
        assert_eq!(rx.take_delivery_excess_ns(), 3_000_000);
        // A station without sources (the slave has no round trips) sends zeros.
        let none = TrafficSources::default().take(protocol::StationRole::Slave, 1, 0, &snap);
        assert_eq!((none.rx, none.rtt_samples, none.playout_us), (0, 0, 4_500));
    }

    #[test]
    fn the_feeder_drains_everything_queued_before_the_stop() {
        use std::sync::{Arc, Mutex};
        let (mut tx, rx) = crate::handover::ring::<u32>(8).unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let stop = StopFlag::new();
        let sink = Arc::clone(&seen);
        let feeder = spawn_recorder_feeder("rec", rx, stop.clone(), move |v| {
            sink.lock().unwrap().push(v)
        })
        .unwrap();
        tx.push(1);
        tx.push(2);
        stop.stop();
        feeder.join().unwrap();
        assert_eq!(*seen.lock().unwrap(), [1, 2]);
    }

    #[test]
    fn transitions_are_one_line_each() {
        use teleop::machine::TransitionReason as R;
        let mut text = String::new();
        let t = Transition {
            t_s: 1.5,
            from: TeleopState::Disabled,
            to: TeleopState::Aligning,
            reason: R::OperatorEngage,
        };
        write_transitions(&mut text, TeleopState::Aligning, &[t]);
        assert_eq!(
            text,
            "states    final aligning; transitions:\n     1.500 s  disabled -> aligning (operator_engage)\n"
        );
    }

    #[derive(Debug, Default, PartialEq, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Demo {
        rate_hz: u32,
    }

    #[test]
    fn config_files_load_or_say_why_not() {
        assert_eq!(load_config::<Demo>(None).unwrap(), Demo::default());
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good.toml");
        std::fs::write(&good, "rate_hz = 500\n").unwrap();
        assert_eq!(load_config::<Demo>(Some(&good)).unwrap().rate_hz, 500);
        let typo = dir.path().join("typo.toml");
        std::fs::write(&typo, "rate_hz = 500\nrate = 1\n").unwrap();
        let e = load_config::<Demo>(Some(&typo)).unwrap_err();
        assert!(matches!(e, ConfigFileError::Parse { .. }), "{e}");
        assert!(e.to_string().contains("typo.toml"), "{e}");
        let cause = std::error::Error::source(&e).unwrap().to_string();
        assert!(cause.contains("unknown field `rate`"), "{cause}");
        let missing = dir.path().join("missing.toml");
        let e = load_config::<Demo>(Some(&missing)).unwrap_err();
        assert!(matches!(e, ConfigFileError::Read { .. }), "{e}");
    }

    #[test]
    fn durations_must_be_positive_and_finite() {
        assert!(check_duration(None).is_ok());
        assert!(check_duration(Some(0.5)).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = check_duration(Some(bad)).unwrap_err();
            assert_eq!(e.field, "--duration");
        }
    }

    #[test]
    fn shared_settings_reject_bad_substeps_a_short_watchdog_and_bad_sections() {
        let (publisher, teleop) = (PublisherSettings::default(), TeleopConfig::default());
        let check = |rate_hz, budget_ms, substeps, p: &PublisherSettings, t: &TeleopConfig| {
            validate_shared_settings(&SharedSettings {
                rate_hz,
                watchdog_budget_ms: budget_ms,
                link_rule: LinkRuleSettings::default(),
                plant_substeps: substeps,
                publisher: p,
                teleop: t,
            })
            .map_err(|e| e.field)
        };
        assert_eq!(check(1000, 20.0, 2, &publisher, &teleop), Ok(()));
        assert_eq!(check(1000, 20.0, 100, &publisher, &teleop), Ok(()));
        for substeps in [0, 101] {
            let e = check(1000, 20.0, substeps, &publisher, &teleop);
            assert_eq!(e, Err("plant_substeps"));
        }
        // Two periods at 1 kHz are 2 ms: the budget must be more than that (the link rule,
        // checked first, says so).
        let e = check(1000, 2.0, 2, &publisher, &teleop);
        assert_eq!(e, Err("link_rule"));
        assert_eq!(check(1000, 2.5, 2, &publisher, &teleop), Ok(()));
        assert_eq!(check(100, 20.0, 2, &publisher, &teleop), Err("link_rule"));
        let spin = PublisherSettings {
            spin_us: PublisherSettings::MAX_SPIN_US + 1,
            ..PublisherSettings::default()
        };
        assert_eq!(
            check(1000, 20.0, 2, &spin, &teleop),
            Err("publisher.spin_us")
        );
        let loose = TeleopConfig {
            align_tolerance_m: f64::NAN,
            ..TeleopConfig::default()
        };
        assert_eq!(check(1000, 20.0, 2, &publisher, &loose), Err("teleop"));
    }

    #[test]
    fn burst_log_folds_repeats() {
        let mut b = BurstLog::new(Duration::from_secs(3600));
        assert_eq!(b.hit(), Some(1));
        assert_eq!(b.hit(), None);
        assert_eq!(b.hit(), None);
    }

    #[test]
    fn rx_counters_count_gaps_and_reasons() {
        let c = RxCounters::default();
        c.accept(1);
        c.accept(2);
        c.accept(5);
        c.accept(5); // a duplicate: nothing
        assert_eq!(c.seq_gaps.load(Ordering::Relaxed), 2);
        c.accept(3); // late: fills its gap
        assert_eq!(c.seq_gaps.load(Ordering::Relaxed), 1);
        c.accept(3); // and again: a duplicate
        c.accept(1000);
        assert_eq!(c.seq_gaps.load(Ordering::Relaxed), 995);
        // Reordered on the way (1002 before 1001): no gap left.
        for seq in [1002, 1001, 1003] {
            c.accept(seq);
        }
        assert_eq!(c.seq_gaps.load(Ordering::Relaxed), 995);
        c.accept(1); // sender restarted (far back): not a gap, a fresh start
        c.accept(2);
        assert_eq!(c.seq_gaps.load(Ordering::Relaxed), 995);
        assert_eq!(c.rx.load(Ordering::Relaxed), 12);
        c.reject(RejectReason::WrongVersion);
        c.reject(RejectReason::Malformed);
        c.reject(RejectReason::Malformed);
        assert_eq!(c.rejected(), 3);
        assert_eq!(c.rejected_by()["malformed"], 2);
    }
}
