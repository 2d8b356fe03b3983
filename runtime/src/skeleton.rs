//! The station skeleton: everything a station process does around its control step, the
//! same for the master and the slave.
//!
//! ```text
//! Station::open      signals -> stop flag, zenoh session (LowLatency unless told otherwise),
//!                    the recorder (--record)
//! Station::channels  the station's recorder channels, then `/<role>/transitions` and
//!                    `/<role>/rejected`
//! Station::input     subscriber: decode T, gate, RxCounters, rejection records, burst log
//!                    -> Input<T> (a LatestReader for the control thread)
//! Station::operator_commands, Station::watch_peer, Station::output (typed Outlet over an
//!                    outbox thread), Station::feeder (RecordTx -> recorder feeder thread)
//! Station::run       heartbeat task (+ link health), the control thread running a
//!                    ControlStep, then the orderly shutdown -> Finished (summary pieces)
//! ```
//!
//! The control thread only touches what the step owns (its core and its [`StepIo`]: the input's
//! [`LatestReader`], the command ring, [`PeerWatch`], [`Outlet`], [`RecordTx`]) and the
//! lock-free cells the skeleton gives it (the announced state, the link health): all
//! preallocated, none of them allocates, locks or does I/O. This module must not put anything
//! else on that thread; zenoh, the recorder, JSON and logging stay on the other threads.

use std::marker::PhantomData;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use protocol::TeleopState;
use protocol::keys::{self, Rig};
use protocol::{
    Command, DecodeError, FaultReason, Heartbeat, Message, OperatorCommand, Payload, StationRole,
    decode_as,
};
use teleop::gate::RejectReason;
use teleop::link::{HoldBook, LinkHealthSnapshot, LinkRuleStats};
use teleop::machine::{TeleopMachine, Transition};
use teleop::session::{CommandFilter, PeerPresence};
use teleop::stats::Percentiles;
use zenoh::sample::SampleKind;

use crate::device::{DeviceLink, DeviceTopics};
use crate::handover::{self, LatestReader, RingReceiver, RingSender};
use crate::net::{NetArgs, Transport, declare_rt_publisher, declare_status_publisher};
use crate::outbox::{Frame, OutboxCounters, OutboxOptions, OutboxSender, Sent, spawn_outbox_with};
use crate::probe::Handovers;
use crate::recorder::{Recorder, RecorderHandle, RecorderReport, unix_time_ns};
use crate::records::{self, RecordChannel, Rejected};
use crate::rt::{LoopStats, PhaseShift, RtLoop, RtSettings, StopFlag, Tick, apply_rt_settings};
use crate::station::{
    BurstLog, LinkHealthReporter, LinkSummary, RxCounters, TrafficSources,
    print_ignoring_broken_pipe, spawn_recorder_feeder, stop_on_signals, write_json,
};

/// The process's peak resident memory so far, KiB (`VmHWM` of `/proc/self/status`); `None`
/// where that file is not there (not Linux).
#[must_use]
pub fn peak_rss_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// The control thread hands the link health to the heartbeat task every this many cycles.
pub(crate) const HEALTH_EVERY_CYCLES: u64 = 10;

/// Slots of a [`RecordTx`] ring (control thread -> recorder feeder).
pub(crate) const RECORD_RING_SLOTS: usize = 16_384;

/// Frames an [`Outlet`]'s ring holds.
pub(crate) const OUTBOX_SLOTS: usize = 1024;

/// Something the skeleton could not set up or finish; `context` says what it was doing.
#[derive(Debug, thiserror::Error)]
#[error("{context}")]
pub struct StationError {
    context: String,
    #[source]
    source: Option<Box<dyn std::error::Error + Send + Sync + 'static>>,
}

impl StationError {
    /// An error with no underlying cause.
    #[must_use]
    pub fn msg(context: impl Into<String>) -> Self {
        Self {
            context: context.into(),
            source: None,
        }
    }

    fn with<E: Into<Box<dyn std::error::Error + Send + Sync + 'static>>>(
        context: impl Into<String>,
    ) -> impl FnOnce(E) -> Self {
        let context = context.into();
        move |e| Self {
            context,
            source: Some(e.into()),
        }
    }
}

/// The recorder channels every station has, registered after its own.
#[derive(Clone, Copy)]
pub struct CommonChannels {
    /// `/<role>/transitions`.
    pub transitions: RecordChannel<Transition>,
    /// `/<role>/rejected`.
    pub rejected: RecordChannel<Rejected>,
}

/// When a message arrived, taken first thing in the subscriber callback.
#[derive(Debug, Clone, Copy)]
pub struct Arrival {
    /// `rt::monotonic_ns`.
    pub mono_ns: u64,
    /// UNIX time, ns.
    pub unix_ns: u64,
}

/// How a station's input is subscribed and recorded; `R` is what one record of an accepted
/// message holds.
pub struct InputSpec<T, R: 'static> {
    /// Key expression.
    pub key: String,
    /// What the payloads are called in the burst log line, e.g. `"setpoint"`.
    pub what: &'static str,
    /// Records each accepted message on this channel (when recording) ...
    pub record: Option<RecordChannel<R>>,
    /// ... as this record, built from the message and its arrival.
    pub record_as: fn(&T, &Arrival) -> R,
    /// The burst line's `latest:` names the decode error itself (`true`) or its rejection
    /// reason (`false`).
    pub log_decode_error: bool,
    /// Also hand every accepted message, in arrival order, to the control thread through a
    /// ring of this many slots (0: only the latest value), e.g. for a playout buffer.
    pub arrivals: usize,
}

/// What an input's gate measured of a message it accepted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Accepted {
    /// How much longer than the fastest recent delivery the message took, ns (the gate's
    /// `teleop::gate::StalenessFilter::excess_ns`; 0 when the gate does not measure it). The
    /// skeleton notes it in the input's counters (the link rule's noise estimate) and hands it
    /// on with the message on the arrivals ring (a playout buffer's delay estimate), so the
    /// delay is measured once, by the filter that also decides staleness.
    pub excess_ns: u64,
}

impl Accepted {
    /// Accepted with the delivery excess `excess_ns` as a staleness filter gives it (negative,
    /// a message faster than the floor so far, counts as 0).
    #[must_use]
    pub fn with_excess(excess_ns: i128) -> Self {
        Self {
            excess_ns: u64::try_from(excess_ns.max(0)).unwrap_or(u64::MAX),
        }
    }
}

/// An accepted message and its arrival (`rt::monotonic_ns`), on an input's arrivals ring.
#[derive(Debug, Clone, Copy, Default)]
pub struct Arrived<T> {
    /// The message.
    pub value: T,
    /// When it arrived, `rt::monotonic_ns`.
    pub mono_ns: u64,
    /// Its delivery excess, ns ([`Accepted::excess_ns`]).
    pub excess_ns: u64,
}

/// A station input: the control thread's end of its latest-value buffer and its counters.
pub struct Input<T: Copy + Send> {
    /// Newest accepted message, stamped with its arrival (`rt::monotonic_ns`).
    pub reader: LatestReader<T>,
    /// Every accepted message in arrival order, when the spec asked for a ring.
    pub arrivals: Option<RingReceiver<Arrived<T>>>,
    /// Receive counters (lock-free; the control thread takes the delivery excess).
    pub counters: Arc<RxCounters>,
}

/// Whether the peer station's liveliness token is there, and how often it went away.
#[derive(Debug, Clone, Default)]
pub struct PeerWatch {
    alive: Arc<AtomicBool>,
    lost: Arc<AtomicU64>,
}

impl PeerWatch {
    /// Whether the peer's token is there now, and how often it went away (for a session
    /// gate: nothing binds without a live peer).
    #[must_use]
    pub fn presence(&self) -> PeerPresence {
        PeerPresence {
            alive: self.alive.load(Ordering::Acquire),
            lost_events: self.lost.load(Ordering::Acquire),
        }
    }

    /// Whether the peer's token is gone: it went away and has not come back (lock-free, for
    /// the control thread; a peer never seen yet is not gone).
    #[must_use]
    pub fn is_gone(&self) -> bool {
        let p = self.presence();
        p.lost_events > 0 && !p.alive
    }

    /// Times the token went away.
    #[must_use]
    pub fn lost_events(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }
}

/// The control thread's typed way out on one topic (over an outbox thread).
pub struct Outlet<M> {
    tx: OutboxSender,
    _message: PhantomData<fn(M)>,
}

impl<M: Into<Message>> Outlet<M> {
    /// Encodes and queues `m`; never blocks, never allocates. `false`: not queued (counted).
    pub fn send(&mut self, m: M) -> bool {
        self.tx.send(0, &m.into())
    }
}

/// How an output is published.
pub struct OutputSpec {
    /// Key expression (control-loop QoS: drop, real-time priority, express).
    pub key: String,
    /// Name of the publisher thread.
    pub thread: &'static str,
    /// How the publisher thread waits and where it runs.
    pub options: OutboxOptions,
    /// Hand-over samples to keep for `--latency-samples` (0: the histogram only).
    pub handover_samples: usize,
}

/// The control thread's end of the recorder feeder's ring; does nothing when not recording.
pub struct RecordTx<E> {
    tx: Option<RingSender<E>>,
    every_cycles: u64,
}

impl<E> RecordTx<E> {
    /// Records into `tx` (whose receiver some feeder drains), cycles every
    /// `record_decimation` cycles; [`Station::feeder`] makes one with its feeder thread.
    #[must_use]
    pub fn with_ring(tx: RingSender<E>, record_decimation: u32) -> Self {
        Self {
            tx: Some(tx),
            every_cycles: u64::from(record_decimation),
        }
    }

    /// Whether a recording is being made.
    #[must_use]
    pub const fn is_on(&self) -> bool {
        self.tx.is_some()
    }

    /// Queues `e` for the feeder (dropped, and counted by the ring, when full).
    pub fn push(&mut self, e: E) {
        if let Some(tx) = &mut self.tx {
            tx.push(e);
        }
    }

    /// The records of the cycle `tick`: its `transition`, if any, and on every
    /// `record_decimation`-th cycle the event `cycle(t_s, lateness_us)` builds.
    pub fn push_cycle(
        &mut self,
        tick: &Tick,
        transition: Option<Transition>,
        cycle: impl FnOnce(f64, f64) -> E,
    ) where
        E: From<Transition>,
    {
        if self.tx.is_none() {
            return;
        }
        if let Some(t) = transition {
            self.push(E::from(t));
        }
        if tick.cycle % self.every_cycles.max(1) == 0 {
            self.push(cycle(tick.t_s, tick.lateness_ns as f64 * 1e-3));
        }
    }
}

/// What a control step reads and writes through the skeleton: its input, the operator
/// commands, the peer's liveliness, its output and its recorder events (all preallocated,
/// all lock-free).
pub struct StepIo<I: Copy + Send, O, E> {
    /// Newest accepted input message, stamped with its arrival (`rt::monotonic_ns`).
    pub input: LatestReader<I>,
    /// Every accepted input message in arrival order (when its spec asked for a ring).
    pub arrivals: Option<RingReceiver<Arrived<I>>>,
    /// The input's counters.
    pub counters: Arc<RxCounters>,
    /// Operator commands, oldest first.
    pub commands: RingReceiver<OperatorCommand>,
    /// The peer station's liveliness.
    pub peer: PeerWatch,
    /// The way out.
    pub output: Outlet<O>,
    /// Events for the recorder feeder.
    pub rec: RecordTx<E>,
}

impl<I: Copy + Send, O, E> StepIo<I, O, E> {
    /// Bundles the pieces.
    #[must_use]
    pub fn new(
        input: Input<I>,
        commands: RingReceiver<OperatorCommand>,
        peer: PeerWatch,
        output: Outlet<O>,
        rec: RecordTx<E>,
    ) -> Self {
        Self {
            input: input.reader,
            arrivals: input.arrivals,
            counters: input.counters,
            commands,
            peer,
            output,
            rec,
        }
    }

    /// The input's largest delivery excess since the previous call, s (lock-free).
    #[must_use]
    pub fn take_delivery_excess_s(&self) -> f64 {
        self.counters.take_delivery_excess_ns() as f64 * 1e-9
    }
}

/// One control cycle of a station, run on the control thread by [`Station::run`].
///
/// Everything it touches must be preallocated: it may not allocate, lock or do I/O.
pub trait ControlStep: Send + 'static {
    /// Runs the cycle of `tick` (`shift` may move the schedule, see
    /// [`RtLoop::run_phased`]) and returns the state to announce in the heartbeat.
    fn step(&mut self, tick: &Tick, shift: &mut PhaseShift) -> TeleopState;

    /// The link health for the heartbeat task (asked every [`HEALTH_EVERY_CYCLES`] cycles).
    fn link_health(&self) -> LinkHealthSnapshot;
}

/// Station-specific work of the heartbeat task, on every beat (off the control thread).
pub trait Beat: Send + 'static {
    /// Called with the announced state before the heartbeat goes out; returns its fault
    /// reason.
    fn beat(&mut self, state: TeleopState) -> Option<FaultReason>;
}

/// No extras: never a fault reason.
impl Beat for () {
    fn beat(&mut self, _state: TeleopState) -> Option<FaultReason> {
        None
    }
}

/// How the control thread and the heartbeat run.
pub struct ControlSpec {
    /// Name of the control thread.
    pub thread: &'static str,
    /// Loop rate, Hz.
    pub rate_hz: u32,
    /// Real-time settings of the control thread.
    pub rt: RtSettings,
    /// Stop after this many seconds (`None`: on SIGINT/SIGTERM).
    pub duration_s: Option<f64>,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// What the link-health notices call the peer, e.g. `"master"`.
    pub health_peer: &'static str,
    /// The master's round-trip probe, for the link-traffic message (`None` on the slave).
    pub round_trips: Option<Arc<crate::probe::RoundTrips>>,
}

fn state_index(s: TeleopState) -> u8 {
    TeleopState::ALL.iter().position(|x| *x == s).unwrap_or(0) as u8
}

fn state_of(index: u8) -> TeleopState {
    TeleopState::ALL[usize::from(index).min(TeleopState::ALL.len() - 1)]
}

/// How long an input may stay silent before its subscriber is declared again.
pub const REDECLARE_AFTER: Duration = Duration::from_secs(1);

/// A task that ends when this is dropped.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

async fn declare_input(
    session: &zenoh::Session,
    key: &str,
    on_sample: &Arc<dyn Fn(zenoh::sample::Sample) + Send + Sync>,
) -> zenoh::Result<zenoh::pubsub::Subscriber<()>> {
    let f = Arc::clone(on_sample);
    let own = key.to_owned();
    session
        .declare_subscriber(keys::subscription(key))
        .callback(move |sample| {
            if keys::is_subscribed_key(&own, sample.key_expr().as_str()) {
                f(sample);
            }
        })
        .await
}

/// Declares the subscriber of `key` again whenever nothing came on it for a whole
/// [`REDECLARE_AFTER`]. Over a UDP link zenoh sends its declarations once, without
/// retransmission: a lost one leaves the peer's publisher without a route to this subscriber
/// for the session's life (the pair never engages: seen at 20 % loss). A fresh declaration
/// goes out again, in full text (the subscription's key starts with a wildcard, see
/// [`keys::subscription`], so it does not lean on a key-expression id the peer may never
/// have received); when the silence has another cause (a cut, a stopped peer) it is a
/// harmless message. Logged once per silent stretch, counted in `redeclared`.
async fn redeclare_while_silent(
    session: zenoh::Session,
    key: String,
    on_sample: Arc<dyn Fn(zenoh::sample::Sample) + Send + Sync>,
    subscriber: zenoh::pubsub::Subscriber<()>,
    heard: Arc<AtomicU64>,
    counters: Arc<RxCounters>,
) {
    let mut subscriber = Some(subscriber);
    let mut last = heard.load(Ordering::Relaxed);
    let mut logged = false;
    loop {
        tokio::time::sleep(REDECLARE_AFTER).await;
        let now = heard.load(Ordering::Relaxed);
        if now != last {
            (last, logged) = (now, false);
            continue;
        }
        // The old one first: two at once would hand the gate each sample twice.
        drop(subscriber.take());
        match declare_input(&session, &key, &on_sample).await {
            Ok(s) => {
                subscriber = Some(s);
                counters.redeclared.fetch_add(1, Ordering::Relaxed);
                if !logged {
                    tracing::info!(
                        "nothing on {key} for {:.1} s: declared its subscriber again (a \
                         declaration lost on a lossy link is not sent again otherwise); again \
                         every {:.1} s while it stays silent",
                        REDECLARE_AFTER.as_secs_f64(),
                        REDECLARE_AFTER.as_secs_f64()
                    );
                    logged = true;
                }
            }
            Err(e) => tracing::warn!("declaring the subscriber of {key} again: {e}"),
        }
    }
}

/// A station process being set up: its stop flag, zenoh session and recorder, and what
/// keeps its subscribers and threads alive.
pub struct Station {
    role: StationRole,
    rig: Rig,
    stop: StopFlag,
    session: zenoh::Session,
    recorder: Option<Recorder>,
    common: Option<CommonChannels>,
    keep: Vec<Box<dyn Send>>,
    threads: Vec<JoinHandle<()>>,
    device: Option<DeviceLink>,
    main_rx: Option<Arc<RxCounters>>,
    main_tx: Option<(Arc<OutboxCounters>, Arc<Handovers>)>,
}

impl Station {
    /// Raises the stop flag on SIGINT/SIGTERM, opens the zenoh session (zenoh's LowLatency
    /// transport unless `net` chooses) and creates the recording at `record`.
    pub async fn open(
        role: StationRole,
        rig: Rig,
        net: &NetArgs,
        record: Option<&Path>,
    ) -> Result<Self, StationError> {
        let stop = StopFlag::new();
        stop_on_signals(stop.clone()).map_err(StationError::with("installing signal handlers"))?;
        let net = net.with_default_transport(Transport::LowLatency);
        let session = net
            .open()
            .await
            .map_err(StationError::with("opening the zenoh session"))?;
        let recorder = match record {
            Some(path) => Some(
                Recorder::create(path)
                    .map_err(StationError::with(format!("creating {}", path.display())))?,
            ),
            None => None,
        };
        Ok(Self {
            role,
            rig,
            stop,
            session,
            recorder,
            common: None,
            keep: Vec::new(),
            threads: Vec::new(),
            device: None,
            main_rx: None,
            main_tx: None,
        })
    }

    /// The zenoh session (for external devices).
    #[must_use]
    pub const fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The stop flag (raised by a signal, at the end of the run, or by the station).
    #[must_use]
    pub fn stop_flag(&self) -> StopFlag {
        self.stop.clone()
    }

    /// The rig.
    #[must_use]
    pub const fn rig(&self) -> &Rig {
        &self.rig
    }

    /// When recording: registers the station's channels with `add`, then the common ones.
    pub fn channels<C>(
        &mut self,
        add: impl FnOnce(&Recorder) -> Result<C, crate::recorder::RecorderError>,
    ) -> Result<Option<C>, StationError> {
        let Some(r) = &self.recorder else {
            return Ok(None);
        };
        let ctx = "registering the recorder channels";
        let own = add(r).map_err(StationError::with(ctx))?;
        let role = self.role.as_str();
        let transitions = RecordChannel::add(
            r,
            &format!("/{role}/transitions"),
            "teleop.Transition",
            records::TRANSITION,
        )
        .map_err(StationError::with(ctx))?;
        let rejected = RecordChannel::add(
            r,
            &format!("/{role}/rejected"),
            "teleop.Rejected",
            records::REJECTED,
        )
        .map_err(StationError::with(ctx))?;
        self.common = Some(CommonChannels {
            transitions,
            rejected,
        });
        Ok(Some(own))
    }

    /// The common channels (after [`Self::channels`], when recording).
    #[must_use]
    pub const fn common_channels(&self) -> Option<CommonChannels> {
        self.common
    }

    /// A submitter to the recording, when recording.
    #[must_use]
    pub fn recorder_handle(&self) -> Option<RecorderHandle> {
        self.recorder.as_ref().map(Recorder::handle)
    }

    /// Subscribes to an input: each payload is decoded as `T` and passed through `gate`
    /// (which may reject it, or accept it with its delivery excess, [`Accepted`]); accepted
    /// ones are counted, recorded and published to the returned [`Input`], rejected ones counted,
    /// recorded on `/<role>/rejected` and logged one line per burst. The first input is the
    /// station's main one (the summary's `link` counts it).
    pub async fn input<T, R, G>(
        &mut self,
        spec: InputSpec<T, R>,
        gate: G,
    ) -> Result<Input<T>, StationError>
    where
        T: Payload + Copy + Default + Send + 'static,
        G: FnMut(&T, &Arrival, &RxCounters) -> Result<Accepted, RejectReason> + Send + 'static,
    {
        let (writer, reader) = handover::latest(T::default());
        let writer = Mutex::new(writer);
        let (ring_tx, arrivals) = match spec.arrivals {
            0 => (None, None),
            n => {
                let (tx, rx) = handover::ring::<Arrived<T>>(n)
                    .map_err(StationError::with("allocating an input's arrivals ring"))?;
                (Some(Mutex::new(tx)), Some(rx))
            }
        };
        let gate = Mutex::new(gate);
        let counters = Arc::new(RxCounters::default());
        let c = Arc::clone(&counters);
        let (rec, record_as) = (self.recorder_handle().zip(spec.record), spec.record_as);
        let rejected = self
            .recorder_handle()
            .zip(self.common.map(|ch| ch.rejected));
        let burst = Mutex::new(BurstLog::new(Duration::from_secs(1)));
        let InputSpec {
            key,
            what,
            log_decode_error,
            ..
        } = spec;
        let heard = Arc::new(AtomicU64::new(0));
        let heard_in = Arc::clone(&heard);
        let on_sample: Arc<dyn Fn(zenoh::sample::Sample) + Send + Sync> = Arc::new(
            move |sample: zenoh::sample::Sample| {
                heard_in.fetch_add(1, Ordering::Relaxed);
                let arrival = Arrival {
                    mono_ns: crate::rt::monotonic_ns(),
                    unix_ns: unix_time_ns(),
                };
                let bytes = sample.payload().to_bytes();
                let verdict: Result<(T, Accepted), (RejectReason, Option<DecodeError>)> =
                    match decode_as::<T>(&bytes) {
                        Ok(v) => match gate.lock() {
                            Ok(mut g) => g(&v, &arrival, &c).map(|a| (v, a)).map_err(|r| (r, None)),
                            Err(_) => Ok((v, Accepted::default())),
                        },
                        Err(e) => Err((RejectReason::of(&e), Some(e))),
                    };
                match verdict {
                    Ok((v, accepted)) => {
                        c.accept(v.into_seq());
                        c.note_delivery_excess(accepted.excess_ns);
                        if let Ok(mut w) = writer.lock() {
                            w.publish_at(v, arrival.mono_ns);
                        }
                        if let Some(Ok(mut tx)) = ring_tx.as_ref().map(Mutex::lock) {
                            tx.push(Arrived {
                                value: v,
                                mono_ns: arrival.mono_ns,
                                excess_ns: accepted.excess_ns,
                            });
                        }
                        if let Some((h, ch)) = &rec {
                            ch.submit(h, arrival.unix_ns, &record_as(&v, &arrival));
                        }
                    }
                    Err((reason, e)) => {
                        c.reject(reason);
                        if let Some((h, ch)) = &rejected {
                            let len = bytes.len();
                            ch.submit(h, arrival.unix_ns, &Rejected { reason, len });
                        }
                        if let Some(n) = burst.lock().ok().and_then(|mut b| b.hit()) {
                            let latest = match e {
                                Some(e) if log_decode_error => e.to_string(),
                                _ => reason.as_str().to_owned(),
                            };
                            tracing::warn!(
                                "rejected {n} {what} payload(s) in the last burst (latest: {latest})"
                            );
                        }
                    }
                }
            },
        );
        let subscriber = declare_input(&self.session, &key, &on_sample)
            .await
            .map_err(StationError::with(format!("subscribing to {key}")))?;
        let redeclare = tokio::spawn(redeclare_while_silent(
            self.session.clone(),
            key,
            on_sample,
            subscriber,
            heard,
            Arc::clone(&counters),
        ));
        self.keep.push(Box::new(AbortOnDrop(redeclare)));
        if self.main_rx.is_none() {
            self.main_rx = Some(Arc::clone(&counters));
        }
        Ok(Input {
            reader,
            arrivals,
            counters,
        })
    }

    /// Subscribes to the operator commands (`teleop/<rig>/operator/command`) into a ring for
    /// the control thread; `log` logs each command (info) and each rejected one (warn).
    pub async fn operator_commands(
        &mut self,
        log: bool,
    ) -> Result<RingReceiver<OperatorCommand>, StationError> {
        let (tx, rx) = handover::ring::<OperatorCommand>(64)
            .map_err(StationError::with("allocating the operator-command ring"))?;
        let tx = Mutex::new(tx);
        // Each command applied once: a replay, or the same command delivered twice, is not.
        let filter = Mutex::new(CommandFilter::default());
        let burst = Mutex::new(BurstLog::new(Duration::from_secs(1)));
        let key = keys::operator_command(&self.rig);
        let own = key.clone();
        let subscriber = self
            .session
            .declare_subscriber(keys::subscription(&key))
            .callback(move |sample| {
                if !keys::is_subscribed_key(&own, sample.key_expr().as_str()) {
                    return;
                }
                let verdict = decode_as::<Command>(&sample.payload().to_bytes())
                    .map_err(|e| e.to_string())
                    .and_then(|c| match filter.lock() {
                        Ok(mut f) => f.admit(&c).map(|()| c).map_err(|r| r.as_str().to_owned()),
                        Err(_) => Err("the command filter is poisoned".to_owned()),
                    });
                match verdict {
                    Ok(c) => {
                        if log {
                            tracing::info!(
                                "operator command: {:?} (console session {:x}, #{})",
                                c.command,
                                c.session,
                                c.seq
                            );
                        }
                        if let Ok(mut tx) = tx.lock() {
                            tx.push(c.command);
                        }
                    }
                    Err(why) => {
                        if let Some(n) = burst.lock().ok().and_then(|mut b| b.hit()) {
                            tracing::warn!(
                                "rejected {n} operator command(s) in the last burst (latest: \
                                 {why})"
                            );
                        }
                    }
                }
            })
            .await
            .map_err(StationError::with(format!("subscribing to {key}")))?;
        self.keep.push(Box::new(subscriber));
        Ok(rx)
    }

    /// Declares this station's liveliness token and watches the peer's: `lost_log` is
    /// logged (warn) when the peer's token goes away, `alive_log` (info) when it appears.
    pub async fn watch_peer(
        &mut self,
        lost_log: &'static str,
        alive_log: Option<&'static str>,
    ) -> Result<PeerWatch, StationError> {
        let token = self
            .session
            .liveliness()
            .declare_token(keys::alive(&self.rig, self.role))
            .await
            .map_err(StationError::with("declaring the liveliness token"))?;
        self.keep.push(Box::new(token));
        let watch = PeerWatch::default();
        let lost = Arc::clone(&watch.lost);
        let alive = Arc::clone(&watch.alive);
        let peer = peer_of(self.role);
        let peer_key = keys::alive(&self.rig, peer);
        let own = peer_key.clone();
        let subscriber = self
            .session
            .liveliness()
            .declare_subscriber(keys::subscription(&peer_key))
            .callback(move |sample| {
                if !keys::is_subscribed_key(&own, sample.key_expr().as_str()) {
                    return;
                }
                let is_lost = sample.kind() == SampleKind::Delete;
                // The loss is counted before `alive` falls, so that a gate that sees the peer
                // not alive also sees the loss.
                if is_lost {
                    lost.fetch_add(1, Ordering::AcqRel);
                    alive.store(false, Ordering::Release);
                    tracing::warn!("{lost_log}");
                } else {
                    alive.store(true, Ordering::Release);
                    if let Some(text) = alive_log {
                        tracing::info!("{text}");
                    }
                }
            })
            // Tokens declared before this subscriber count too (a peer that started first).
            .history(true)
            .await
            .map_err(StationError::with(format!(
                "subscribing to the {}'s liveliness",
                peer.as_str()
            )))?;
        self.keep.push(Box::new(subscriber));
        Ok(watch)
    }

    /// Declares an output and starts its publisher thread: the returned [`Outlet`] queues
    /// messages of type `M`; after each `put` the hand-over is measured (the returned
    /// [`Handovers`]) and `on_sent` runs (on the publisher thread). The first output is the
    /// station's main one (the summary's `link.tx` and `outbox` count it).
    pub async fn output<M>(
        &mut self,
        spec: OutputSpec,
        mut on_sent: impl FnMut(&Frame, &Sent) + Send + 'static,
    ) -> Result<(Outlet<M>, Arc<Handovers>), StationError> {
        let publisher = declare_rt_publisher(&self.session, &spec.key)
            .await
            .map_err(StationError::msg)?;
        let handovers = Arc::new(Handovers::new(spec.handover_samples));
        let measured = Arc::clone(&handovers);
        let (tx, thread) = spawn_outbox_with(
            spec.thread,
            vec![publisher],
            OUTBOX_SLOTS,
            self.stop.clone(),
            spec.options,
            move |frame, sent| {
                measured.record(frame, sent);
                on_sent(frame, sent);
            },
        )
        .map_err(StationError::with("spawning the publisher thread"))?;
        self.threads.push(thread);
        if self.main_tx.is_none() {
            self.main_tx = Some((Arc::clone(tx.counters()), Arc::clone(&handovers)));
        }
        Ok((
            Outlet {
                tx,
                _message: PhantomData,
            },
            handovers,
        ))
    }

    /// When recording (`channels` is `Some`): starts the recorder feeder thread `name`, which
    /// hands every event the control thread pushes into the returned [`RecordTx`] to
    /// `on_event` with the station's and the common channels (there building JSON is fine); cycles are recorded every
    /// `record_decimation` cycles ([`RecordTx::push_cycle`]). Otherwise an inactive
    /// [`RecordTx`].
    pub fn feeder<E: Send + 'static, C: Send + 'static>(
        &mut self,
        name: &str,
        channels: Option<C>,
        record_decimation: u32,
        mut on_event: impl FnMut(&RecorderHandle, &(C, CommonChannels), E) + Send + 'static,
    ) -> Result<RecordTx<E>, StationError> {
        let (Some(h), Some(ch)) = (self.recorder_handle(), channels.zip(self.common)) else {
            return Ok(RecordTx {
                tx: None,
                every_cycles: 1,
            });
        };
        let (tx, rx) = handover::ring::<E>(RECORD_RING_SLOTS)
            .map_err(StationError::with("allocating the recorder ring"))?;
        let thread = spawn_recorder_feeder(name, rx, self.stop.clone(), move |ev| {
            on_event(&h, &ch, ev);
        })
        .map_err(StationError::with("spawning the recorder feeder"))?;
        self.threads.push(thread);
        Ok(RecordTx::with_ring(tx, record_decimation))
    }

    /// Where an external device on `joint_state` and `command` talks, its publisher thread
    /// `thread` running with `options` until the station stops.
    #[must_use]
    pub fn device_topics<'a>(
        &self,
        (joint_state, command): (String, String),
        thread: &'a str,
        options: OutboxOptions,
    ) -> DeviceTopics<'a> {
        DeviceTopics {
            joint_state,
            command,
            thread,
            options,
            stop: self.stop.clone(),
        }
    }

    /// Takes a declared external device (`declare`'s result) and keeps its network side until
    /// the control thread is done; its rejection count goes to [`Finished::device_rejected`].
    pub fn attach_device<D>(
        &mut self,
        declared: Result<(D, DeviceLink), String>,
    ) -> Result<D, StationError> {
        let (device, link) = declared.map_err(StationError::msg)?;
        self.device = Some(link);
        Ok(device)
    }

    /// Runs the station: the heartbeat task (with the link-health reporter and `beat`'s
    /// extras) and the control thread running `step` at `spec`'s rate until the duration is
    /// over or the stop flag is raised; then stops and joins everything in order (control
    /// thread, stop flag, publisher and feeder threads, heartbeat, device, recorder, session).
    pub async fn run<S: ControlStep>(
        mut self,
        spec: ControlSpec,
        mut beat: impl Beat,
        mut step: S,
    ) -> Result<Finished<S>, StationError> {
        let (mut health_w, mut health_r) = handover::latest(LinkHealthSnapshot::default());
        let mut health =
            LinkHealthReporter::declare(&self.session, &self.rig, self.role, spec.health_peer)
                .await
                .map_err(StationError::msg)?;
        let hb_pub =
            declare_status_publisher(&self.session, &keys::heartbeat(&self.rig, self.role))
                .await
                .map_err(|e| StationError {
                    context: "declaring the heartbeat publisher".into(),
                    source: Some(e.into()),
                })?;
        let sources = TrafficSources {
            rx: self.main_rx.clone(),
            round_trips: spec.round_trips.clone(),
        };
        let state_now = Arc::new(AtomicU8::new(0));
        let (hb_state, hb_stop, role) = (Arc::clone(&state_now), self.stop.clone(), self.role);
        let hb_period = Duration::from_secs_f64(1.0 / spec.heartbeat_hz);
        let heartbeat = tokio::spawn(async move {
            let mut seq = 0;
            let mut tick = tokio::time::interval(hb_period);
            while !hb_stop.is_stopped() {
                tick.tick().await;
                seq += 1;
                let snapshot = health_r.read();
                if snapshot.is_published() {
                    health.publish(&snapshot.value, &sources).await;
                }
                let state = state_of(hb_state.load(Ordering::Relaxed));
                let fault = beat.beat(state);
                let hb = Heartbeat {
                    role,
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

        let (rate_hz, duration, rt_stop) = (spec.rate_hz, spec.duration_s, self.stop.clone());
        let rt_settings = spec.rt;
        let control = std::thread::Builder::new()
            .name(spec.thread.into())
            .spawn(move || -> Result<(LoopStats, S), crate::rt::RtError> {
                for w in apply_rt_settings(&rt_settings) {
                    tracing::warn!("real-time setting refused: {w}");
                }
                let mut rt = RtLoop::new(rate_hz)?.with_stop_flag(rt_stop);
                let stats = rt.run_phased(|tick, shift| {
                    if duration.is_some_and(|d| tick.t_s >= d) {
                        return ControlFlow::Break(());
                    }
                    let state = step.step(tick, shift);
                    state_now.store(state_index(state), Ordering::Relaxed);
                    if tick.cycle % HEALTH_EVERY_CYCLES == 0 {
                        health_w.publish(step.link_health());
                    }
                    ControlFlow::Continue(())
                });
                Ok((stats, step))
            })
            .map_err(StationError::with("spawning the control thread"))?;
        let joined = tokio::task::spawn_blocking(move || control.join())
            .await
            .map_err(StationError::with("waiting for the control thread"))?;
        let (loop_stats, step) = match joined {
            Ok(r) => r.map_err(StationError::with("running the control loop"))?,
            Err(_) => return Err(StationError::msg("the control thread panicked")),
        };
        self.stop.stop();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let _ = heartbeat.await;
        let device_rejected = self.device.take().map_or(0, DeviceLink::join);
        let recording = match self.recorder.take() {
            Some(r) => Some(
                r.finish()
                    .map_err(StationError::with("finishing the recording"))?,
            ),
            None => None,
        };
        let _ = self.session.close().await;
        let (outbox, handovers) = self
            .main_tx
            .take()
            .unwrap_or_else(|| (Arc::default(), Arc::new(Handovers::new(0))));
        Ok(Finished {
            role: self.role,
            rig: self.rig.clone(),
            loop_stats,
            step,
            recording,
            device_rejected,
            rx: self.main_rx.take().unwrap_or_default(),
            outbox,
            handovers,
        })
    }
}

fn peer_of(role: StationRole) -> StationRole {
    match role {
        StationRole::Master => StationRole::Slave,
        StationRole::Slave => StationRole::Master,
    }
}

/// Sequence numbers of the inputs' messages.
trait IntoSeq {
    fn into_seq(self) -> u64;
}

impl<T: Into<Message>> IntoSeq for T {
    fn into_seq(self) -> u64 {
        self.into().seq().unwrap_or(0)
    }
}

/// A station after its run: the control step as it ended, the loop statistics and what the
/// shared summary pieces need.
pub struct Finished<S> {
    /// This station's role.
    pub role: StationRole,
    /// The rig.
    pub rig: Rig,
    /// Timing of the control loop.
    pub loop_stats: LoopStats,
    /// The control step, as the last cycle left it.
    pub step: S,
    /// The recording's report (`--record`).
    pub recording: Option<RecorderReport>,
    /// Payloads the external device's link rejected (0 without one).
    pub device_rejected: u64,
    /// Counters of the main input.
    pub rx: Arc<RxCounters>,
    /// Counters of the main output's outbox.
    pub outbox: Arc<OutboxCounters>,
    /// Hand-overs of the main output.
    pub handovers: Arc<Handovers>,
}

impl<S> Finished<S> {
    /// The summary's `link` object, with the station's latency measure.
    #[must_use]
    pub fn link_summary(&self, latency_us: Percentiles) -> LinkSummary {
        LinkSummary {
            rx: self.rx.rx.load(Ordering::Relaxed),
            tx: self.outbox.sent.load(Ordering::Relaxed),
            rejected: self.rx.rejected(),
            rejected_by: self.rx.rejected_by(),
            seq_gaps: self.rx.seq_gaps.load(Ordering::Relaxed),
            delay_rebaselines: self.rx.delay_rebaselines.load(Ordering::Relaxed),
            redeclared: self.rx.redeclared.load(Ordering::Relaxed),
            latency_us,
        }
    }

    /// The summary keys both stations write: `station`, `rig`, `final_state`,
    /// `state_transitions`, `loop`, `link`, `hold`, `link_rule`, `outbox`, `recording`.
    #[must_use]
    pub fn summary_json(
        &self,
        machine: &TeleopMachine,
        link: &LinkSummary,
        hold: &impl serde::Serialize,
        link_rule: &LinkRuleStats,
    ) -> serde_json::Map<String, serde_json::Value> {
        let json = serde_json::json!({
            "station": self.role.as_str(),
            "rig": self.rig.as_str(),
            "final_state": machine.state(),
            "state_transitions": machine.log().to_vec(),
            "loop": self.loop_stats,
            "link": link,
            "hold": hold,
            "link_rule": link_rule,
            "outbox": {
                "dropped": self.outbox.dropped.load(Ordering::Relaxed),
                "encode_errors": self.outbox.encode_errors.load(Ordering::Relaxed),
                "put_errors": self.outbox.put_errors.load(Ordering::Relaxed),
            },
            "recording": self.recording,
            "process": {
                "peak_rss_kib": peak_rss_kib(),
            },
        });
        match json {
            serde_json::Value::Object(map) => map,
            _ => serde_json::Map::new(),
        }
    }

    /// The summary text's first lines: `== <role>-station summary (rig <rig><extra>)` and
    /// the `loop` line.
    #[must_use]
    pub fn summary_head(&self, extra: &str) -> String {
        use std::fmt::Write as _;
        let mut text = String::new();
        let _ = writeln!(
            text,
            "== {}-station summary (rig {}{extra})",
            self.role.as_str(),
            self.rig.as_str()
        );
        let s = &self.loop_stats;
        let _ = writeln!(
            text,
            "loop      {} Hz, {} cycles, {} overruns, lateness p50 {:.1} us p99 {:.1} us max {:.1} us",
            s.rate_hz,
            s.cycles,
            s.overruns,
            s.lateness_us.p50,
            s.lateness_us.p99,
            s.lateness_us.max
        );
        text
    }
}

/// The summary's `hold` line: entries, those without a link fault, the longest detection,
/// then `extra` (e.g. `, drift max 0.1 mm`).
pub fn write_hold_line(text: &mut String, hold: &HoldBook, extra: &str) {
    use std::fmt::Write as _;
    let _ = writeln!(
        text,
        "hold      {} entries ({} without a link fault), detect max {:.1} ms{extra}",
        hold.entries, hold.entries_without_link_fault, hold.detect_ms_max
    );
}

/// The end of a summary: a `link rule` line per `(stats, peer)` of `rules`, the state lines
/// ([`crate::station::write_transitions`]); then writes `json` to `path` (if any) and prints
/// the text.
pub fn finish_summary(
    path: Option<&Path>,
    json: serde_json::Map<String, serde_json::Value>,
    mut text: String,
    rules: &[(&LinkRuleStats, &str)],
    machine: &TeleopMachine,
) -> Result<(), StationError> {
    if let Some(path) = path {
        write_json(path, &json)
            .map_err(StationError::with(format!("writing {}", path.display())))?;
    }
    for (stats, peer) in rules {
        crate::station::write_link_rule(&mut text, stats, peer);
    }
    crate::station::write_transitions(&mut text, machine.state(), &machine.log().to_vec());
    print_ignoring_broken_pipe(&text);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn announced_states_survive_the_cell() {
        for &s in TeleopState::ALL {
            assert_eq!(state_of(state_index(s)), s);
        }
        assert_eq!(state_of(200), TeleopState::Fault);
    }

    #[derive(Debug, PartialEq)]
    enum Ev {
        Cycle(f64),
        Transition,
    }

    impl From<Transition> for Ev {
        fn from(_: Transition) -> Self {
            Self::Transition
        }
    }

    fn tick(cycle: u64) -> Tick {
        Tick {
            cycle,
            index: cycle,
            t_s: cycle as f64 * 1e-3,
            dt_s: 1e-3,
            deadline_ns: 0,
            wake_ns: 0,
            lateness_ns: 2_000,
            overruns: 0,
        }
    }

    #[test]
    fn cycles_are_decimated_transitions_are_not_and_an_inactive_tx_records_nothing() {
        let (tx, mut rx) = handover::ring::<Ev>(16).unwrap();
        let mut rec = RecordTx {
            tx: Some(tx),
            every_cycles: 2,
        };
        let t = Transition {
            t_s: 0.0,
            from: TeleopState::Disabled,
            to: TeleopState::Aligning,
            reason: teleop::machine::TransitionReason::OperatorEngage,
        };
        for cycle in 0..3 {
            let transition = (cycle == 1).then_some(t);
            rec.push_cycle(&tick(cycle), transition, |_, lateness_us| {
                Ev::Cycle(lateness_us)
            });
        }
        let mut got = Vec::new();
        rx.drain(|e| got.push(e));
        assert_eq!(got, [Ev::Cycle(2.0), Ev::Transition, Ev::Cycle(2.0)]);
        let mut off: RecordTx<Ev> = RecordTx {
            tx: None,
            every_cycles: 1,
        };
        assert!(!off.is_on());
        off.push_cycle(&tick(0), Some(t), |_, _| unreachable!());
    }
}
