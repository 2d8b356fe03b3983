//! Lock-free, allocation-free hand-over between the control thread and other threads.
//!
//! - [`latest`]: a latest-value buffer (a triple buffer) for `T: Copy`. The writer never waits
//!   for the reader and the reader always gets the newest complete value, with its sequence
//!   number, its publication time and whether it is new since the last read. Use it for
//!   "the newest setpoint" (async side -> control thread) and "the newest state" (control
//!   thread -> publisher).
//! - [`ring`]: a bounded single-producer single-consumer ring (`rtrb`) for events that must not
//!   be coalesced, e.g. control thread -> recorder. A full ring drops the new event and counts
//!   it; the producer never blocks.
//!
//! Both allocate once, when created; `publish`, `read`, `push` and `pop` do not allocate.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::rt::monotonic_ns;

/// Errors when creating a hand-over channel.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum HandoverError {
    /// A ring needs room for at least one element.
    #[error("ring capacity must be at least 1")]
    ZeroCapacity,
}

#[derive(Debug, Clone, Copy)]
struct Stamped<T> {
    value: T,
    seq: u64,
    stamp_ns: u64,
}

/// Creates a latest-value buffer holding `initial` (sequence 0, "never published").
///
/// ```
/// use station_runtime::handover::latest;
///
/// let (mut tx, mut rx) = latest([0.0_f64; 3]);
/// assert!(!rx.read().is_published());
/// tx.publish([1.0, 2.0, 3.0]);
/// let s = rx.read();
/// assert!(s.is_new && s.seq == 1 && s.value == [1.0, 2.0, 3.0]);
/// assert!(!rx.read().is_new); // same value, not new any more
/// ```
pub fn latest<T: Copy + Send>(initial: T) -> (LatestWriter<T>, LatestReader<T>) {
    let (input, output) = triple_buffer::triple_buffer(&Stamped {
        value: initial,
        seq: 0,
        stamp_ns: 0,
    });
    (
        LatestWriter { input, seq: 0 },
        LatestReader {
            output,
            last_seq: 0,
        },
    )
}

/// Writing end of a [`latest`] buffer. Never blocks, never allocates.
pub struct LatestWriter<T: Copy + Send> {
    input: triple_buffer::Input<Stamped<T>>,
    seq: u64,
}

impl<T: Copy + Send> LatestWriter<T> {
    /// Publishes `value`, stamped with the monotonic clock ([`crate::rt::monotonic_ns`]).
    /// Returns its sequence number (1 for the first).
    pub fn publish(&mut self, value: T) -> u64 {
        self.publish_at(value, monotonic_ns())
    }

    /// Publishes `value` with an explicit stamp (monotonic ns, or any clock the reader shares;
    /// for deterministic tests and simulated time). Returns its sequence number.
    pub fn publish_at(&mut self, value: T, stamp_ns: u64) -> u64 {
        self.seq = self.seq.wrapping_add(1).max(1);
        self.input.write(Stamped {
            value,
            seq: self.seq,
            stamp_ns,
        });
        self.seq
    }

    /// Sequence number of the last published value (0 before the first).
    #[must_use]
    pub const fn last_seq(&self) -> u64 {
        self.seq
    }

    /// Whether the reader has read the last published value.
    #[must_use]
    pub fn consumed(&self) -> bool {
        self.input.consumed()
    }
}

impl<T: Copy + Send> std::fmt::Debug for LatestWriter<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatestWriter")
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

/// A value read from a [`latest`] buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample<T> {
    /// The newest published value (or the initial value when `seq == 0`).
    pub value: T,
    /// Sequence number: 1 for the first publication, 0 for the initial value.
    pub seq: u64,
    /// Stamp given at publication, monotonic ns (0 for the initial value).
    pub stamp_ns: u64,
    /// Whether this value was not returned by an earlier read.
    pub is_new: bool,
    /// Publications overwritten before the reader saw them (0 when reading keeps up).
    pub skipped: u64,
}

impl<T> Sample<T> {
    /// Whether anything was ever published.
    #[must_use]
    pub const fn is_published(&self) -> bool {
        self.seq != 0
    }

    /// Age at `now_ns` (same clock as the stamp), or `None` if nothing was published.
    #[must_use]
    pub const fn age_ns(&self, now_ns: u64) -> Option<u64> {
        if self.seq == 0 {
            None
        } else {
            Some(now_ns.saturating_sub(self.stamp_ns))
        }
    }
}

/// Reading end of a [`latest`] buffer. Never blocks, never allocates.
pub struct LatestReader<T: Copy + Send> {
    output: triple_buffer::Output<Stamped<T>>,
    last_seq: u64,
}

impl<T: Copy + Send> LatestReader<T> {
    /// Reads the newest value and marks it as seen.
    pub fn read(&mut self) -> Sample<T> {
        let s = *self.output.read();
        let is_new = s.seq != self.last_seq;
        let skipped = if is_new && s.seq > self.last_seq {
            s.seq - self.last_seq - 1
        } else {
            0
        };
        self.last_seq = s.seq;
        Sample {
            value: s.value,
            seq: s.seq,
            stamp_ns: s.stamp_ns,
            is_new,
            skipped,
        }
    }

    /// Whether a value newer than the last read is waiting.
    #[must_use]
    pub fn has_new(&self) -> bool {
        self.output.updated()
    }

    /// Sequence number of the last value read (0 before any).
    #[must_use]
    pub const fn last_seq(&self) -> u64 {
        self.last_seq
    }
}

impl<T: Copy + Send> std::fmt::Debug for LatestReader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatestReader")
            .field("last_seq", &self.last_seq)
            .finish_non_exhaustive()
    }
}

#[derive(Debug, Default)]
struct RingCounters {
    pushed: AtomicU64,
    dropped: AtomicU64,
}

/// Creates a bounded SPSC ring holding up to `capacity` events.
///
/// ```
/// use station_runtime::handover::ring;
///
/// let (mut tx, mut rx) = ring::<u32>(2).unwrap();
/// assert!(tx.push(1) && tx.push(2));
/// assert!(!tx.push(3)); // full: dropped, counted, never blocks
/// assert_eq!(tx.dropped(), 1);
/// assert_eq!(rx.pop(), Some(1));
/// assert_eq!(rx.dropped(), 1);
/// ```
pub fn ring<T: Send>(capacity: usize) -> Result<(RingSender<T>, RingReceiver<T>), HandoverError> {
    if capacity == 0 {
        return Err(HandoverError::ZeroCapacity);
    }
    let (producer, consumer) = rtrb::RingBuffer::new(capacity);
    let counters = Arc::new(RingCounters::default());
    Ok((
        RingSender {
            producer,
            counters: Arc::clone(&counters),
        },
        RingReceiver { consumer, counters },
    ))
}

/// Producing end of a [`ring`]. `push` never blocks and never allocates.
pub struct RingSender<T> {
    producer: rtrb::Producer<T>,
    counters: Arc<RingCounters>,
}

impl<T> RingSender<T> {
    /// Pushes `value`; if the ring is full the value is dropped, counted, and `false` returned.
    pub fn push(&mut self, value: T) -> bool {
        if self.producer.push(value).is_ok() {
            self.counters.pushed.fetch_add(1, Ordering::Relaxed);
            true
        } else {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Events dropped because the ring was full.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }

    /// Events accepted so far.
    #[must_use]
    pub fn pushed(&self) -> u64 {
        self.counters.pushed.load(Ordering::Relaxed)
    }

    /// Free slots right now.
    #[must_use]
    pub fn free_slots(&self) -> usize {
        self.producer.slots()
    }

    /// Whether the receiver was dropped.
    #[must_use]
    pub fn is_abandoned(&self) -> bool {
        self.producer.is_abandoned()
    }
}

impl<T> std::fmt::Debug for RingSender<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RingSender")
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// Consuming end of a [`ring`].
pub struct RingReceiver<T> {
    consumer: rtrb::Consumer<T>,
    counters: Arc<RingCounters>,
}

impl<T> RingReceiver<T> {
    /// Takes the oldest event, if any.
    pub fn pop(&mut self) -> Option<T> {
        self.consumer.pop().ok()
    }

    /// Calls `f` on every event available now, oldest first; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(T)) -> usize {
        let mut n = 0;
        while let Ok(v) = self.consumer.pop() {
            f(v);
            n += 1;
        }
        n
    }

    /// Events waiting.
    #[must_use]
    pub fn len(&self) -> usize {
        self.consumer.slots()
    }

    /// Whether no event is waiting.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.consumer.is_empty()
    }

    /// Events the producer dropped because the ring was full.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }

    /// Events the producer pushed successfully.
    #[must_use]
    pub fn pushed(&self) -> u64 {
        self.counters.pushed.load(Ordering::Relaxed)
    }

    /// Whether the sender was dropped (remaining events can still be popped).
    #[must_use]
    pub fn is_abandoned(&self) -> bool {
        self.consumer.is_abandoned()
    }
}

impl<T> std::fmt::Debug for RingReceiver<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RingReceiver")
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::thread;

    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Pose {
        seq: u64,
        xyz: [f64; 3],
    }

    #[test]
    fn latest_reports_new_skipped_and_age() {
        let (mut tx, mut rx) = latest(0u32);
        let s = rx.read();
        assert!(!s.is_published() && !s.is_new && s.age_ns(100).is_none());
        tx.publish_at(1, 1_000);
        tx.publish_at(2, 2_000);
        tx.publish_at(3, 3_000);
        assert!(rx.has_new());
        let s = rx.read();
        assert_eq!((s.value, s.seq, s.is_new, s.skipped), (3, 3, true, 2));
        assert_eq!(s.age_ns(3_500), Some(500));
        assert!(tx.consumed());
        let again = rx.read();
        assert!(!again.is_new && again.skipped == 0 && again.value == 3);
        assert!(!rx.has_new());
    }

    #[test]
    fn latest_across_threads_is_never_torn_and_monotonic() {
        let (mut tx, mut rx) = latest(Pose {
            seq: 0,
            xyz: [0.0; 3],
        });
        const N: u64 = 200_000;
        let writer = thread::spawn(move || {
            for i in 1..=N {
                let x = i as f64;
                tx.publish(Pose {
                    seq: i,
                    xyz: [x, 2.0 * x, 3.0 * x],
                });
            }
        });
        let mut last = 0;
        let mut fresh = 0u64;
        while last < N {
            let s = rx.read();
            // The value is the one published with this sequence, never a mix of two writes.
            assert_eq!(s.value.seq, s.seq);
            let x = s.seq as f64;
            assert_eq!(s.value.xyz, [x, 2.0 * x, 3.0 * x]);
            assert!(s.seq >= last);
            if s.is_new {
                fresh += 1;
                assert!(s.seq > last);
            }
            last = s.seq;
        }
        writer.join().unwrap();
        assert!(fresh >= 1);
    }

    #[test]
    fn ring_rejects_zero_capacity() {
        assert_eq!(ring::<u8>(0).err(), Some(HandoverError::ZeroCapacity));
    }

    #[test]
    fn ring_across_threads_keeps_order_and_counts_drops() {
        let (mut tx, mut rx) = ring::<u64>(64).unwrap();
        const N: u64 = 100_000;
        let producer = thread::spawn(move || {
            let mut accepted = 0u64;
            for i in 0..N {
                if tx.push(i) {
                    accepted += 1;
                }
            }
            (accepted, tx.dropped())
        });
        let mut got = Vec::with_capacity(N as usize);
        loop {
            let done = rx.is_abandoned();
            rx.drain(|v| got.push(v));
            if done && rx.is_empty() {
                break;
            }
            thread::yield_now();
        }
        let (accepted, dropped) = producer.join().unwrap();
        assert_eq!(accepted + dropped, N);
        assert_eq!(got.len() as u64, accepted);
        assert_eq!(rx.dropped(), dropped);
        assert_eq!(rx.pushed(), accepted);
        assert!(got.windows(2).all(|w| w[0] < w[1]), "order preserved");
    }
}
