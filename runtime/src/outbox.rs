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
    /// Index into the publisher list given to [`spawn_outbox`].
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

/// The publisher-thread settings of a station's config file (`[publisher]`); off by default.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublisherSettings {
    /// Spin window of the publisher thread per control period, us; 0 parks (the default).
    /// CPU cost: at most `spin_us / period` of one core. See [`OutboxWait::SpinThenPark`].
    pub spin_us: u32,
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

/// Starts the publisher thread for `publishers` (indexed by [`Frame::topic`]), parked between
/// frames ([`OutboxWait::Park`]). `on_sent` runs on the publisher thread after each put with
/// the frame and the UNIX time of the put, ns. The thread drains the ring and exits once
/// `stop` is raised.
pub fn spawn_outbox<F>(
    name: &str,
    publishers: Vec<Publisher<'static>>,
    capacity: usize,
    stop: StopFlag,
    on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
    F: FnMut(&Frame, u64) + Send + 'static,
{
    spawn_outbox_with(name, publishers, capacity, stop, OutboxWait::Park, on_sent)
}

/// [`spawn_outbox`] with a wait strategy.
pub fn spawn_outbox_with<F>(
    name: &str,
    publishers: Vec<Publisher<'static>>,
    capacity: usize,
    stop: StopFlag,
    wait: OutboxWait,
    on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
    F: FnMut(&Frame, u64) + Send + 'static,
{
    spawn_sink(
        name,
        capacity,
        stop,
        wait,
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
    wait: OutboxWait,
    mut put: P,
    mut on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
    P: FnMut(&Frame) -> bool + Send + 'static,
    F: FnMut(&Frame, u64) + Send + 'static,
{
    let (tx, rx): (RingSender<Frame>, RingReceiver<Frame>) =
        ring(capacity.max(1)).map_err(|e| std::io::Error::other(e.to_string()))?;
    let counters = Arc::new(OutboxCounters::default());
    let thread_counters = Arc::clone(&counters);
    let mut rx = rx;
    let handle = thread::Builder::new()
        .name(name.to_owned())
        .spawn(move || {
            // Publishes everything queued; returns the `queued_ns` of the last frame popped.
            let mut drain = |rx: &mut RingReceiver<Frame>| -> Option<u64> {
                let mut last = None;
                while let Some(frame) = rx.pop() {
                    last = Some(frame.queued_ns);
                    if put(&frame) {
                        thread_counters.sent.fetch_add(1, Ordering::Relaxed);
                        on_sent(&frame, crate::recorder::unix_time_ns());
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
        let got = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&got);
        let sent_seqs = Arc::new(Mutex::new(Vec::new()));
        let hook = Arc::clone(&sent_seqs);
        let stop = StopFlag::new();
        let (mut tx, handle) = spawn_sink(
            "test-pub",
            4096,
            stop.clone(),
            wait,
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
        let (mut tx, handle) =
            spawn_sink("test-pub", 8, stop.clone(), wait, |_| true, |_, _| {}).unwrap();
        assert!(tx.send(0, &heartbeat(1)));
        thread::sleep(Duration::from_millis(20));
        stop.stop();
        handle.join().unwrap();
        assert_eq!(tx.counters().sent.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn settings_map_to_waits() {
        assert_eq!(PublisherSettings::default().wait(1), OutboxWait::Park);
        assert!(PublisherSettings { spin_us: 200 }.validate().is_ok());
        assert!(PublisherSettings { spin_us: 10_001 }.validate().is_err());
    }
}
