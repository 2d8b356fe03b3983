//! The control thread's way out to the network: encoded frames through a lock-free ring to a
//! publisher thread.
//!
//! The control thread calls [`OutboxSender::send`]: it encodes the message into a fixed
//! [`Frame`] on the stack (no allocation), pushes it into an SPSC ring and unparks the
//! publisher thread (an atomic swap plus, when the thread sleeps, one futex wake: no lock, no
//! I/O). The publisher thread puts each frame on its zenoh publisher and reports the send time
//! to an `on_sent` hook (the master keeps a table of send times to measure round trips). A full
//! ring drops the frame and counts it; the control thread never waits.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::{self, JoinHandle, Thread};
use std::time::Duration;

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

/// Starts the publisher thread for `publishers` (indexed by [`Frame::topic`]). `on_sent` runs
/// on the publisher thread after each put with the frame and the UNIX time of the put, ns.
/// The thread drains the ring and exits once `stop` is raised.
pub fn spawn_outbox<F>(
    name: &str,
    publishers: Vec<Publisher<'static>>,
    capacity: usize,
    stop: StopFlag,
    mut on_sent: F,
) -> std::io::Result<(OutboxSender, JoinHandle<()>)>
where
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
            let mut drain = |rx: &mut RingReceiver<Frame>| {
                while let Some(frame) = rx.pop() {
                    let Some(publisher) = publishers.get(usize::from(frame.topic)) else {
                        thread_counters.put_errors.fetch_add(1, Ordering::Relaxed);
                        continue;
                    };
                    match publisher.put(frame.payload()).wait() {
                        Ok(()) => {
                            thread_counters.sent.fetch_add(1, Ordering::Relaxed);
                            on_sent(&frame, crate::recorder::unix_time_ns());
                        }
                        Err(_) => {
                            thread_counters.put_errors.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            };
            while !stop.is_stopped() {
                drain(&mut rx);
                thread::park_timeout(Duration::from_millis(5));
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
