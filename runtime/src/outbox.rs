//! The control thread's way out to the network: encoded frames through a lock-free ring to a
//! publisher thread.
//!
//! The control thread calls [`OutboxSender::send`]: it encodes the message into a fixed
//! [`Frame`] on the stack (no allocation), pushes it into an SPSC ring and unparks the
//! publisher thread (an atomic swap plus, when the thread sleeps, one futex wake: no lock, no
//! I/O). The publisher thread puts each frame on its zenoh publisher and reports the send time
//! to an `on_sent` hook (the master keeps a table of send times to measure round trips). A full
//! ring drops the frame and counts it; the control thread never waits.
//!
//! How the publisher thread waits is [`OutboxWait`]: parked (the default) or, optionally, a
//! bounded spin window around the next expected push ([`PublisherSettings::spin_us`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::{self, JoinHandle, Thread};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use protocol::{MAX_MESSAGE_LEN, Message, encode};
use zenoh::Wait;
use zenoh::pubsub::Publisher;

use crate::handover::{RingReceiver, RingSender, ring};
use crate::rt::StopFlag;

/// One encoded message and the index of the publisher it goes out on.
#[derive(Clone, Copy)]
pub struct Frame {
    /// Index into the publisher list given to [`spawn_outbox_with`].
    pub topic: u8,
    /// Encoded length.
    pub len: u16,
    /// Sequence number of the message (0 if it has none).
    pub seq: u64,
    /// When the control thread queued it (`rt::monotonic_ns`), so `on_sent` can measure the
    /// hand-over to the publisher thread.
    pub queued_ns: u64,
    /// Encoded bytes (`bytes[..len]`).
    pub bytes: [u8; MAX_MESSAGE_LEN],
}

impl Frame {
    /// The encoded message.
    #[must_use]
    pub fn payload(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len).min(MAX_MESSAGE_LEN)]
    }
}

/// When a frame went out, passed to the `on_sent` hook of [`spawn_outbox_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sent {
    /// UNIX time when the `put` returned, ns (for the messages' clocks).
    pub unix_ns: u64,
    /// `rt::monotonic_ns` when the publisher thread took the frame, just before its `put`:
    /// `picked_ns - frame.queued_ns` is the hand-over (encode, push, wake-up).
    pub picked_ns: u64,
    /// `rt::monotonic_ns` when the `put` returned: `done_ns - picked_ns` is the `put`.
    pub done_ns: u64,
}

/// Counters of an outbox, shared between the control thread and the publisher thread.
#[derive(Debug, Default)]
pub struct OutboxCounters {
    /// Frames put on the network.
    pub sent: AtomicU64,
    /// Frames dropped because the ring was full.
    pub dropped: AtomicU64,
    /// Messages that could not be encoded (non-finite values): never sent.
    pub encode_errors: AtomicU64,
    /// Frames zenoh refused to put.
    pub put_errors: AtomicU64,
}

/// Control-thread end of an outbox.
pub struct OutboxSender {
    tx: RingSender<Frame>,
    publisher_thread: Thread,
    counters: Arc<OutboxCounters>,
}

impl OutboxSender {
    /// Encodes `message` and queues it for publisher `topic`. Never blocks, never allocates.
    /// Returns `false` if the message was not queued (encoding refused or ring full; both
    /// counted).
    pub fn send(&mut self, topic: u8, message: &Message) -> bool {
        let mut frame = Frame {
            topic,
            len: 0,
            seq: message.seq().unwrap_or(0),
            queued_ns: crate::rt::monotonic_ns(),
            bytes: [0; MAX_MESSAGE_LEN],
        };
        match encode(message, &mut frame.bytes) {
            Ok(n) => frame.len = u16::try_from(n).unwrap_or(0),
            Err(_) => {
                self.counters.encode_errors.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        if !self.tx.push(frame) {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.publisher_thread.unpark();
        true
    }

    /// The shared counters.
    #[must_use]
    pub fn counters(&self) -> &Arc<OutboxCounters> {
        &self.counters
    }
}

/// How the publisher thread waits for the next frame.
///
/// ```
/// use station_runtime::outbox::{OutboxWait, PublisherSettings};
///
/// let s: PublisherSettings = serde_json::from_str(r#"{"spin_us": 200}"#).unwrap();
/// assert_eq!(s.wait(1_000_000), OutboxWait::SpinThenPark { spin_us: 200, period_ns: 1_000_000 });
/// assert_eq!(PublisherSettings::default().wait(1_000_000), OutboxWait::Park);
/// assert!(serde_json::from_str::<PublisherSettings>(r#"{"spin": 1}"#).is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OutboxWait {
    /// Park until the control thread's `unpark` (or a 5 ms timeout). No CPU while idle; each
    /// frame pays the wake-up latency of a parked thread.
    #[default]
    Park,
    /// Busy-poll the ring (`std::hint::spin_loop`) for at most `spin_us` per frame, then park.
    ///
    /// With `period_ns > 0` (the control thread pushes once per period) the publisher, after
    /// publishing a frame queued at `q`, sleeps (parked, woken early by `unpark` as in
    /// [`OutboxWait::Park`]) until `q + period_ns - spin_us / 2` and then spins at most
    /// `spin_us`, so the next frame is usually picked up without a wake-up. With
    /// `period_ns == 0` it spins right after each publish. Either way at most one window per
    /// published frame (a window that catches no frame is not repeated until the next frame),
    /// so the CPU cost is at most `spin_us / period` of one core (200 us at 1 kHz: <= 20 %).
    /// The control thread's side is unchanged (push + unpark).
    SpinThenPark {
        /// Longest spin window, us (0 behaves like [`OutboxWait::Park`]).
        spin_us: u32,
        /// Expected interval between pushes, ns (0: unknown, spin right after publishing).
        period_ns: u64,
    },
}

/// Where the publisher thread runs (`[publisher] cpus` in a station's config file).
///
/// In TOML: `cpus = "control"` (the default), `cpus = "inherit"` or a list such as `cpus = [1]`.
///
/// Waking a parked thread on another CPU costs an inter-processor interrupt, and on a VM
/// waking an idle virtual CPU costs a VM exit and entry (10-40 us measured on the 2-core VM,
/// see docs/stations.md#benchmarks); a thread woken on the CPU that wakes it, which is about
/// to sleep, starts in a few microseconds. So by default the publisher thread goes where the
/// control thread is pinned.
///
/// ```
/// use station_runtime::outbox::{PublisherCpus, PublisherSettings};
///
/// let s: PublisherSettings = serde_json::from_str(r#"{"cpus": [1]}"#).unwrap();
/// assert_eq!(s.cpus, PublisherCpus::List(vec![1]));
/// let s: PublisherSettings = serde_json::from_str(r#"{"cpus": "inherit"}"#).unwrap();
/// assert_eq!(s.cpus.resolve(&[0]), Vec::<usize>::new());
/// assert_eq!(PublisherCpus::default().resolve(&[0]), vec![0]);
/// assert!(serde_json::from_str::<PublisherSettings>(r#"{"cpus": "same"}"#).is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum PublisherCpus {
    /// The control thread's CPUs (`[rt] cpus`); unpinned when the control thread is.
    #[default]
    Control,
    /// The affinity inherited from the process (never pinned).
    Inherit,
    /// These CPUs (an empty list is the same as [`PublisherCpus::Inherit`]).
    List(Vec<usize>),
}

impl PublisherCpus {
    /// The CPUs to pin the publisher thread to, given the control thread's (`[rt] cpus`);
    /// empty: do not pin.
    #[must_use]
    pub fn resolve(&self, control_cpus: &[usize]) -> Vec<usize> {
        match self {
            Self::Control => control_cpus.to_vec(),
            Self::Inherit => Vec::new(),
            Self::List(cpus) => cpus.clone(),
        }
    }
}

impl Serialize for PublisherCpus {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Control => s.serialize_str("control"),
            Self::Inherit => s.serialize_str("inherit"),
            Self::List(cpus) => cpus.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for PublisherCpus {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = PublisherCpus;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(r#""control", "inherit" or a list of CPU indices such as [1]"#)
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v {
                    "control" => Ok(PublisherCpus::Control),
                    "inherit" => Ok(PublisherCpus::Inherit),
                    other => Err(E::invalid_value(serde::de::Unexpected::Str(other), &self)),
                }
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<Self::Value, A::Error> {
                let mut cpus = Vec::new();
                while let Some(cpu) = seq.next_element::<usize>()? {
                    cpus.push(cpu);
                }
                Ok(PublisherCpus::List(cpus))
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// The publisher-thread settings of a station's config file (`[publisher]`).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublisherSettings {
    /// Spin window of the publisher thread per control period, us; 0 parks (the default).
    /// CPU cost: at most `spin_us / period` of one core. See [`OutboxWait::SpinThenPark`].
    pub spin_us: u32,
    /// Where the publisher thread runs; by default with the control thread.
    pub cpus: PublisherCpus,
}

/// How a publisher thread waits and where it runs, resolved from [`PublisherSettings`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct OutboxOptions {
    /// How it waits for frames.
    pub wait: OutboxWait,
    /// CPUs to pin it to; empty: not pinned.
    pub cpus: Vec<usize>,
}

impl PublisherSettings {
    /// Longest accepted window, us.
    pub const MAX_SPIN_US: u32 = 10_000;

    /// The wait strategy for a control thread that pushes every `period_ns`.
    #[must_use]
    pub fn wait(&self, period_ns: u64) -> OutboxWait {
        if self.spin_us == 0 {
            OutboxWait::Park
        } else {
            OutboxWait::SpinThenPark {
                spin_us: self.spin_us,
                period_ns,
            }
        }
    }

    /// Wait strategy and CPUs for a control thread that pushes every `period_ns` and is pinned
    /// to `control_cpus` (`[rt] cpus`, empty when not pinned).
    #[must_use]
    pub fn options(&self, period_ns: u64, control_cpus: &[usize]) -> OutboxOptions {
        OutboxOptions {
            wait: self.wait(period_ns),
            cpus: self.cpus.resolve(control_cpus),
        }
    }

    /// Checks the window (at most [`Self::MAX_SPIN_US`]).
    pub fn validate(&self) -> Result<(), String> {
        if self.spin_us > Self::MAX_SPIN_US {
            return Err(format!(
                "spin_us must be <= {}, got {}",
                Self::MAX_SPIN_US,
                self.spin_us
            ));
        }
        Ok(())
    }
}

/// Starts the publisher thread for `publishers` (indexed by [`Frame::topic`]), waiting and
/// placed as `options` say. `on_sent` runs on the publisher thread after each put with the
/// frame and when it went out ([`Sent`]). The thread drains the ring and exits once `stop` is
/// raised. A pinning the OS refuses is logged
/// (`tracing::warn!`) and the thread runs unpinned.
pub fn spawn_outbox_with<F>(
    name: &str,
    publishers: Vec<Publisher<'static>>,
    capacity: usize,
    stop: StopFlag,
    options: OutboxOptions,
    on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
    F: FnMut(&Frame, &Sent) + Send + 'static,
{
    spawn_sink(
        name,
        capacity,
        stop,
        options,
        move |frame: &Frame| match publishers.get(usize::from(frame.topic)) {
            Some(publisher) => publisher.put(frame.payload()).wait().is_ok(),
            None => false,
        },
        on_sent,
    )
}

/// The publisher thread over any sink (`put` returns whether the frame went out).
fn spawn_sink<P, F>(
    name: &str,
    capacity: usize,
    stop: StopFlag,
    options: OutboxOptions,
    mut put: P,
    mut on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
    P: FnMut(&Frame) -> bool + Send + 'static,
    F: FnMut(&Frame, &Sent) + Send + 'static,
{
    let (tx, rx): (RingSender<Frame>, RingReceiver<Frame>) =
        ring(capacity.max(1)).map_err(|e| std::io::Error::other(e.to_string()))?;
    let counters = Arc::new(OutboxCounters::default());
    let thread_counters = Arc::clone(&counters);
    let mut rx = rx;
    let OutboxOptions { wait, cpus } = options;
    let thread_name = name.to_owned();
    let handle = thread::Builder::new()
        .name(name.to_owned())
        .spawn(move || {
            if !cpus.is_empty() {
                if let Err(e) = crate::rt::pin_to_cpus(&cpus) {
                    tracing::warn!(
                        "{thread_name}: not pinned to CPUs {cpus:?}, running unpinned: {e}"
                    );
                }
            }
            // Publishes everything queued; returns the `queued_ns` of the last frame popped.
            let mut drain = |rx: &mut RingReceiver<Frame>| -> Option<u64> {
                let mut last = None;
                while let Some(frame) = rx.pop() {
                    last = Some(frame.queued_ns);
                    let picked_ns = crate::rt::monotonic_ns();
                    if put(&frame) {
                        let done_ns = crate::rt::monotonic_ns();
                        thread_counters.sent.fetch_add(1, Ordering::Relaxed);
                        let sent = Sent {
                            unix_ns: crate::recorder::unix_time_ns(),
                            picked_ns,
                            done_ns,
                        };
                        on_sent(&frame, &sent);
                    } else {
                        thread_counters.put_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
                last
            };
            match wait {
                OutboxWait::SpinThenPark { spin_us, period_ns } if spin_us > 0 => {
                    spin_then_park(&mut rx, &stop, spin_us, period_ns, &mut drain);
                }
                _ => {
                    while !stop.is_stopped() {
                        drain(&mut rx);
                        thread::park_timeout(IDLE_PARK);
                    }
                }
            }
            drain(&mut rx);
        })?;
    let sender = OutboxSender {
        tx,
        publisher_thread: handle.thread().clone(),
        counters,
    };
    Ok((sender, handle))
}

/// Longest park while idle (the stop flag is checked at least this often).
const IDLE_PARK: Duration = Duration::from_millis(5);

/// The [`OutboxWait::SpinThenPark`] loop; returns once `stop` is raised (the caller drains).
fn spin_then_park(
    rx: &mut RingReceiver<Frame>,
    stop: &StopFlag,
    spin_us: u32,
    period_ns: u64,
    drain: &mut impl FnMut(&mut RingReceiver<Frame>) -> Option<u64>,
) {
    let spin_ns = u64::from(spin_us) * 1_000;
    // The frame after which a window is still owed (the `queued_ns` of the last frame
    // published); `None` once its window was spent: then park until the next unpark.
    let mut owed: Option<u64> = None;
    while !stop.is_stopped() {
        if let Some(q) = drain(rx) {
            owed = Some(q);
            continue;
        }
        let Some(q) = owed.take() else {
            thread::park_timeout(IDLE_PARK);
            continue;
        };
        // Sleep until the window opens; an unpark (frame pushed early) ends the sleep. A
        // stale unpark token only makes one park return early: the loop parks again.
        let start = if period_ns > 0 {
            q.saturating_add(period_ns).saturating_sub(spin_ns / 2)
        } else {
            0
        };
        let mut early = false;
        loop {
            if !rx.is_empty() || stop.is_stopped() {
                early = true;
                break;
            }
            let now = crate::rt::monotonic_ns();
            if now >= start {
                break;
            }
            thread::park_timeout(Duration::from_nanos(start - now).min(IDLE_PARK));
        }
        if early {
            continue;
        }
        // The window: at most `spin_ns` of busy polling, then back to parking.
        let end = crate::rt::monotonic_ns().saturating_add(spin_ns);
        while rx.is_empty() && crate::rt::monotonic_ns() < end {
            std::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use protocol::{Heartbeat, Message, StationRole, TeleopState};

    use super::*;

    fn heartbeat(seq: u64) -> Message {
        Message::Heartbeat(Heartbeat {
            role: StationRole::Slave,
            seq,
            sent_ns: 0,
            state: TeleopState::Disabled,
            fault: None,
        })
    }

    /// Pushes `n` frames (pausing now and then so both the window and the park paths run),
    /// stops, and checks that every frame came out once, in order, and the thread exited.
    fn delivers_all_in_order(wait: OutboxWait, n: u64) {
        delivers_all_in_order_on(wait, Vec::new(), n);
    }

    fn delivers_all_in_order_on(wait: OutboxWait, cpus: Vec<usize>, n: u64) {
        let got = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&got);
        let sent_seqs = Arc::new(Mutex::new(Vec::new()));
        let hook = Arc::clone(&sent_seqs);
        let stop = StopFlag::new();
        let (mut tx, handle) = spawn_sink(
            "test-pub",
            4096,
            stop.clone(),
            OutboxOptions { wait, cpus },
            move |f: &Frame| {
                sink.lock().unwrap().push(f.seq);
                true
            },
            move |f, _| hook.lock().unwrap().push(f.seq),
        )
        .unwrap();
        for seq in 1..=n {
            assert!(tx.send(0, &heartbeat(seq)));
            match seq % 50 {
                0 => thread::sleep(Duration::from_millis(3)),
                s if s % 7 == 0 => thread::sleep(Duration::from_micros(300)),
                _ => {}
            }
        }
        stop.stop();
        handle.thread().unpark();
        handle.join().unwrap();
        let want: Vec<u64> = (1..=n).collect();
        assert_eq!(*got.lock().unwrap(), want);
        assert_eq!(*sent_seqs.lock().unwrap(), want);
        assert_eq!(tx.counters().sent.load(Ordering::Relaxed), n);
        assert_eq!(tx.counters().dropped.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn park_delivers_all_in_order() {
        delivers_all_in_order(OutboxWait::Park, 500);
    }

    #[test]
    fn spin_with_period_delivers_all_in_order() {
        let wait = OutboxWait::SpinThenPark {
            spin_us: 200,
            period_ns: 1_000_000,
        };
        delivers_all_in_order(wait, 500);
    }

    #[test]
    fn spin_without_period_delivers_all_in_order() {
        let wait = OutboxWait::SpinThenPark {
            spin_us: 200,
            period_ns: 0,
        };
        delivers_all_in_order(wait, 500);
    }

    #[test]
    fn spinning_publisher_exits_on_stop_while_idle() {
        let stop = StopFlag::new();
        let wait = OutboxWait::SpinThenPark {
            spin_us: 5_000,
            period_ns: 1_000_000_000,
        };
        let (mut tx, handle) = spawn_sink(
            "test-pub",
            8,
            stop.clone(),
            OutboxOptions { wait, cpus: vec![] },
            |_| true,
            |_, _| {},
        )
        .unwrap();
        assert!(tx.send(0, &heartbeat(1)));
        thread::sleep(Duration::from_millis(20));
        stop.stop();
        handle.join().unwrap();
        assert_eq!(tx.counters().sent.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn settings_map_to_waits() {
        assert_eq!(PublisherSettings::default().wait(1), OutboxWait::Park);
        let spin = |spin_us| PublisherSettings {
            spin_us,
            ..PublisherSettings::default()
        };
        assert!(spin(200).validate().is_ok());
        assert!(spin(10_001).validate().is_err());
        let o = spin(0).options(1_000_000, &[1]);
        assert_eq!((o.wait, o.cpus), (OutboxWait::Park, vec![1]));
    }

    #[test]
    fn cpus_parse_from_toml_and_round_trip() {
        #[derive(Deserialize, Serialize)]
        struct C {
            publisher: PublisherSettings,
        }
        let parse = |t: &str| toml::from_str::<C>(t).map(|c| c.publisher.cpus);
        assert_eq!(parse("[publisher]").unwrap(), PublisherCpus::Control);
        assert_eq!(
            parse("[publisher]\ncpus = \"control\"").unwrap(),
            PublisherCpus::Control
        );
        assert_eq!(
            parse("[publisher]\ncpus = \"inherit\"").unwrap(),
            PublisherCpus::Inherit
        );
        assert_eq!(
            parse("[publisher]\ncpus = [0, 1]").unwrap(),
            PublisherCpus::List(vec![0, 1])
        );
        let err = parse("[publisher]\ncpus = \"same\"")
            .unwrap_err()
            .to_string();
        assert!(err.contains("\"control\", \"inherit\" or a list"), "{err}");
        assert!(parse("[publisher]\ncpus = [-1]").is_err());
        assert!(parse("[publisher]\ncpus = 1").is_err());
        for cpus in [
            PublisherCpus::Control,
            PublisherCpus::Inherit,
            PublisherCpus::List(vec![1]),
        ] {
            let text = toml::to_string(&C {
                publisher: PublisherSettings {
                    spin_us: 0,
                    cpus: cpus.clone(),
                },
            })
            .unwrap();
            assert_eq!(parse(&text).unwrap(), cpus, "{text}");
        }
    }

    #[test]
    fn pinned_publisher_runs_on_its_cpu() {
        let allowed = crate::rt::current_cpus().unwrap();
        let cpu = *allowed.last().unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&seen);
        let stop = StopFlag::new();
        let options = OutboxOptions {
            wait: OutboxWait::Park,
            cpus: vec![cpu],
        };
        let put = move |_: &Frame| {
            sink.lock()
                .unwrap()
                .push(crate::rt::current_cpus().unwrap());
            true
        };
        let (mut tx, handle) =
            spawn_sink("test-pub", 8, stop.clone(), options, put, |_, _| {}).unwrap();
        assert!(tx.send(0, &heartbeat(1)));
        thread::sleep(Duration::from_millis(20));
        stop.stop();
        handle.thread().unpark();
        handle.join().unwrap();
        assert_eq!(*seen.lock().unwrap(), vec![vec![cpu]]);
    }

    #[test]
    fn refused_pinning_still_delivers() {
        // A CPU index beyond the cpuset capacity is refused; the thread runs unpinned.
        delivers_all_in_order_on(OutboxWait::Park, vec![usize::MAX], 50);
    }
}
