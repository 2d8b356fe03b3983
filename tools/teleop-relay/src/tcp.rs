//! The TCP relay: one upstream connection per client, both directions cut into chunks at
//! zenoh's batch boundaries (or TLS records), each chunk shaped and written in order.
//!
//! Per connection four threads: a reader and a writer for each direction. The reader cuts the
//! byte stream into chunks, asks the direction's shaper when each may leave and queues it; a
//! chunk that may leave at once, with nothing queued, is written by the reader itself (the
//! relay's fast path, no thread hand-over). The writer sleeps until the head of the queue is
//! due. A lost chunk (the shaper marks it; nothing is dropped from a stream) holds the line
//! until TCP's retransmission would arrive, which the writer decides once it knows whether
//! data followed it ([`tcp_loss_recovery_s`]). A partition stops the writer (the queue fills, then the reader stops reading: the
//! sender's TCP window closes as on a dead path); when it heals, what waited leaves at the
//! first retransmission TCP would have sent after the heal (`link::tcp_retransmit_after`).

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use crate::endpoint::Forward;
use crate::link::{Closable, DOWN, Link, UP, lock, sleep_until, tcp_retransmit_after};
use crate::model::{Fate, Recovery, StreamOrder, TcpRecovery, tcp_loss_release_s};

/// How a byte stream is cut into chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Framing {
    /// zenoh's TCP framing: a 2-byte little-endian length, then the batch (the default
    /// transport, and every transport's handshake), or a 4-byte one, then one message (the
    /// LowLatency transport, once open); told apart frame by frame.
    Zenoh,
    /// TLS records: a 5-byte header whose last two bytes are the big-endian length.
    Tls,
    /// Whatever one read returns.
    Raw,
}

impl Framing {
    /// The length of the frame at the front of `b` (header included), once its header is in.
    fn frame_len(self, b: &[u8]) -> Option<usize> {
        match self {
            Framing::Raw => None,
            // A 4-byte length (LowLatency) has zero high bytes below 64 KiB; a 2-byte one is
            // followed by a transport message header, never 0 (OAM is not used on unicast).
            Framing::Zenoh if b.len() >= 4 && b[2] == 0 && b[3] == 0 => {
                Some(4 + u32::from_le_bytes([b[0], b[1], 0, 0]) as usize)
            }
            Framing::Zenoh if b.len() >= 3 && b[2] != 0 => {
                Some(2 + u16::from_le_bytes([b[0], b[1]]) as usize)
            }
            Framing::Tls if b.len() >= 5 => Some(5 + u16::from_be_bytes([b[3], b[4]]) as usize),
            _ => None,
        }
    }

    /// Splits the complete chunks off the front of `buf`.
    pub fn split(self, buf: &mut Vec<u8>, out: &mut Vec<Vec<u8>>) {
        match self {
            Framing::Raw => {
                if !buf.is_empty() {
                    out.push(std::mem::take(buf));
                }
            }
            Framing::Zenoh | Framing::Tls => {
                let mut start = 0;
                while let Some(total) = self.frame_len(&buf[start..]) {
                    if buf.len() - start < total {
                        break;
                    }
                    out.push(buf[start..start + total].to_vec());
                    start += total;
                }
                buf.drain(..start);
            }
        }
    }
}

/// The most a direction queues before its reader stops reading, bytes.
const QUEUE_LIMIT_BYTES: usize = 4 << 20;

struct Item {
    bytes: Vec<u8>,
    arrived_s: f64,
    /// When the shaper would have it arrive (before the stream's order and any stall).
    nominal_s: f64,
    /// Release time: no earlier than the chunk in front of it.
    at_s: f64,
    /// Lost, its retransmission not yet timed.
    lost: bool,
}

#[derive(Default)]
struct QueueState {
    items: VecDeque<Item>,
    bytes: usize,
    closed: bool,
    /// This stream's order (per connection: another connection is another stream).
    order: StreamOrder,
}

/// One direction of one connection: the queue between its reader and its writer, and the
/// socket written to (locked only for writes, always after the queue: readers write inline
/// while holding both, so that nothing overtakes a chunk the writer has popped).
struct Pipe {
    d: usize,
    queue: Mutex<QueueState>,
    changed: Condvar,
    out: Mutex<TcpStream>,
}

struct Conn {
    sockets: [TcpStream; 2],
}

impl Closable for Conn {
    fn close(&self) {
        for s in &self.sockets {
            let _ = socket2::SockRef::from(s).set_linger(Some(Duration::ZERO));
            let _ = s.shutdown(Shutdown::Both);
        }
    }
}

/// Accepts clients on `listener` until the link stops; each gets a connection to `forward`
/// (a name is resolved again for each).
pub fn serve(
    link: Arc<Link>,
    listener: TcpListener,
    forward: impl Into<Forward>,
    framing: Framing,
) -> std::io::Result<()> {
    let forward = forward.into();
    listener.set_nonblocking(true)?;
    while !link.stopping() {
        match listener.accept() {
            Ok((client, peer)) => {
                if link.refusing() {
                    lock(&link.conn_counts).refused_during_reset += 1;
                    tracing::info!("refused {peer}: a reset outage is in force");
                    let _ = socket2::SockRef::from(&client).set_linger(Some(Duration::ZERO));
                    drop(client);
                    continue;
                }
                let (link, forward) = (link.clone(), forward.clone());
                std::thread::spawn(move || {
                    connect_and_relay(link, client, peer, forward.addr(), framing)
                });
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => {
                tracing::warn!("accept failed: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    Ok(())
}

fn connect_and_relay(
    link: Arc<Link>,
    client: TcpStream,
    peer: SocketAddr,
    forward: SocketAddr,
    framing: Framing,
) {
    let _ = client.set_nonblocking(false);
    let upstream = match TcpStream::connect_timeout(&forward, Duration::from_secs(3)) {
        Ok(s) => s,
        Err(e) => {
            lock(&link.conn_counts).upstream_failed += 1;
            tracing::error!(
                "cannot reach the forward endpoint tcp/{forward} for client {peer}: {e}; closing the client's connection"
            );
            let _ = client.shutdown(Shutdown::Both);
            return;
        }
    };
    for s in [&client, &upstream] {
        let _ = s.set_nodelay(true);
    }
    let dup = || -> std::io::Result<[TcpStream; 4]> {
        Ok([
            client.try_clone()?,
            upstream.try_clone()?,
            upstream.try_clone()?,
            client.try_clone()?,
        ])
    };
    let Ok([client_handle, upstream_handle, up_out, down_out]) = dup() else {
        tracing::error!("cannot duplicate the sockets of client {peer} (out of descriptors?)");
        return;
    };
    let conn = Arc::new(Conn {
        sockets: [client_handle, upstream_handle],
    });
    let id = link.register(conn.clone());
    tracing::info!("client {peer} <-> tcp/{forward}: relaying (connection {id})");
    let pipes = [(UP, up_out), (DOWN, down_out)].map(|(d, out)| {
        Arc::new(Pipe {
            d,
            queue: Mutex::new(QueueState::default()),
            changed: Condvar::new(),
            out: Mutex::new(out),
        })
    });
    // Any end closes the whole connection: zenoh uses a link whole or not at all.
    let finish: Arc<dyn Fn() + Send + Sync> = {
        let (conn, pipes) = (conn.clone(), pipes.clone());
        Arc::new(move || {
            conn.close();
            for p in &pipes {
                lock(&p.queue).closed = true;
                p.changed.notify_all();
            }
        })
    };
    let mut threads = Vec::new();
    for (d, src) in [(UP, client), (DOWN, upstream)] {
        let (l, p, f) = (link.clone(), pipes[d].clone(), finish.clone());
        threads.push(std::thread::spawn(move || {
            reader(&l, src, &p, framing);
            f();
        }));
        let (l, p, f) = (link.clone(), pipes[d].clone(), finish.clone());
        threads.push(std::thread::spawn(move || {
            writer(&l, &p);
            f();
        }));
    }
    for t in threads {
        let _ = t.join();
    }
    for p in &pipes {
        let left = lock(&p.queue).items.len() as u64;
        link.dir(p.d).lost_on_close += left;
    }
    link.unregister(id);
    tracing::info!("connection {id} (client {peer}) closed");
}

fn reader(link: &Link, mut src: TcpStream, pipe: &Pipe, framing: Framing) {
    let mut buf = Vec::with_capacity(1 << 16);
    let mut chunks = Vec::new();
    let mut tmp = vec![0u8; 1 << 16];
    loop {
        let n = match src.read(&mut tmp) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        buf.extend_from_slice(&tmp[..n]);
        framing.split(&mut buf, &mut chunks);
        for bytes in chunks.drain(..) {
            let now = link.now_s();
            let fate = link.dir(pipe.d).shaper.admit(now, bytes.len());
            let Fate::Forward {
                at_s,
                pause_reader_until_s,
                lost,
                ..
            } = fate
            else {
                continue; // a stream's shaper never drops
            };
            if !push(
                link,
                pipe,
                Item {
                    bytes,
                    arrived_s: now,
                    nominal_s: at_s,
                    at_s,
                    lost,
                },
            ) {
                return;
            }
            if let Some(t) = pause_reader_until_s {
                sleep_until(link, t);
            }
        }
    }
}

/// Queues a chunk, or writes it at once if it is due, nothing waits before it and no
/// partition is in force. `false` when the connection is closed.
fn push(link: &Link, pipe: &Pipe, mut item: Item) -> bool {
    let mut q = lock(&pipe.queue);
    while q.bytes > QUEUE_LIMIT_BYTES && !q.closed {
        q = pipe.changed.wait(q).unwrap_or_else(|p| p.into_inner());
    }
    if q.closed {
        return false;
    }
    item.at_s = q.order.place(item.at_s);
    if q.items.is_empty()
        && !item.lost
        && item.at_s <= link.now_s()
        && link.outage(pipe.d).is_none()
    {
        let mut out = lock(&pipe.out);
        drop(q);
        if out.write_all(&item.bytes).is_err() {
            return false;
        }
        link.dir(pipe.d)
            .sent(item.bytes.len(), link.now_s() - item.arrived_s);
        return true;
    }
    q.bytes += item.bytes.len();
    q.items.push_back(item);
    pipe.changed.notify_all();
    true
}

fn writer(link: &Link, pipe: &Pipe) {
    loop {
        // The head's release time, once there is a head.
        let at_s = {
            let mut q = lock(&pipe.queue);
            loop {
                if q.closed {
                    return;
                }
                if let Some(head) = q.items.front() {
                    break head.at_s;
                }
                q = pipe
                    .changed
                    .wait_timeout(q, Duration::from_millis(100))
                    .map(|(g, _)| g)
                    .unwrap_or_else(|p| p.into_inner().0);
            }
        };
        if link.outage(pipe.d).is_some() {
            hold_through_partition(link, pipe);
            continue;
        }
        if time_a_lost_head(link, pipe) {
            continue; // its release time is set, or it waits for what follows it
        }
        if at_s > link.now_s() {
            sleep_until(link, at_s.min(link.now_s() + 0.05));
            continue; // re-check: an outage may have begun, the pipe may have closed
        }
        let mut q = lock(&pipe.queue);
        let Some(item) = q.items.pop_front() else {
            continue;
        };
        q.bytes -= item.bytes.len();
        let mut out = lock(&pipe.out);
        drop(q);
        pipe.changed.notify_all();
        if out.write_all(&item.bytes).is_err() {
            return;
        }
        drop(out);
        link.dir(pipe.d)
            .sent(item.bytes.len(), link.now_s() - item.arrived_s);
    }
}

/// If the head of the queue is a lost chunk whose retransmission is not timed yet, times it
/// (once a chunk sent after it and not lost is queued behind it, or once the tail-loss probe
/// would have fired) or waits a little for what follows it; `true` when it did either.
fn time_a_lost_head(link: &Link, pipe: &Pipe) -> bool {
    // Most heads are not lost: nothing more to look up for them.
    if !lock(&pipe.queue).items.front().is_some_and(|h| h.lost) {
        return false;
    }
    // One direction locked at a time: the other direction's writer locks them too.
    let (fwd_s, rto_s, mode) = {
        let f = link.dir(pipe.d);
        let imp = f.shaper.impairment();
        (imp.delay_ms / 1e3, imp.rto_ms / 1e3, imp.tcp_loss_recovery)
    };
    let back_s = link.dir(1 - pipe.d).shaper.impairment().delay_ms / 1e3;
    let mut q = lock(&pipe.queue);
    let Some(head) = q.items.front() else {
        return false;
    };
    if !head.lost {
        return false;
    }
    let next = q
        .items
        .iter()
        .skip(1)
        .find(|i| !i.lost)
        .map(|i| i.nominal_s);
    let (release_s, how) = tcp_loss_release_s(
        mode,
        head.arrived_s,
        head.nominal_s,
        (fwd_s, back_s, rto_s),
        next,
    );
    let now = link.now_s();
    if mode == TcpRecovery::Rack && next.is_none() && release_s > now {
        // Data may still follow it: wait for it (a push wakes us) or for the probe.
        let wait = (release_s - now).clamp(1e-4, 0.05);
        let _ = pipe
            .changed
            .wait_timeout(q, Duration::from_secs_f64(wait))
            .unwrap_or_else(|p| p.into_inner());
        return true;
    }
    if let Some(head) = q.items.front_mut() {
        head.at_s = head.at_s.max(release_s);
        head.lost = false;
    }
    drop(q);
    let mut d = link.dir(pipe.d);
    match how {
        Recovery::Fast => d.recovered_fast += 1,
        Recovery::Probe | Recovery::Timeout => d.recovered_by_timer += 1,
    }
    true
}

/// Waits out a partition; then what queued during it leaves at TCP's first retransmission
/// after the heal.
fn hold_through_partition(link: &Link, pipe: &Pipe) {
    let Some((outage, heal_s)) = link.wait_partition(pipe.d) else {
        return;
    };
    let mut q = lock(&pipe.queue);
    let Some(first) = q.items.front() else { return };
    let first_sent_s = first.arrived_s.max(outage.since_s);
    let rto_s = link.dir(pipe.d).shaper.impairment().rto_ms / 1e3;
    let release_s = tcp_retransmit_after(first_sent_s, heal_s, rto_s);
    let held = q.items.len() as u64;
    for item in q.items.iter_mut() {
        item.at_s = item.at_s.max(release_s);
    }
    q.order.hold_until(release_s);
    drop(q);
    link.dir(pipe.d).held_by_outage += held;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_framing_splits_at_batch_boundaries() {
        let mut buf = vec![3, 0, b'a', b'b', b'c', 1, 0, b'x', 2];
        // (a 2-byte frame is recognised once its first payload byte is in)
        let mut out = Vec::new();
        Framing::Zenoh.split(&mut buf, &mut out);
        assert_eq!(out, vec![vec![3, 0, b'a', b'b', b'c'], vec![1, 0, b'x']]);
        assert_eq!(buf, vec![2]);
        buf.extend_from_slice(&[0, b'y', b'z']);
        Framing::Zenoh.split(&mut buf, &mut out);
        assert_eq!(out.last(), Some(&vec![2, 0, b'y', b'z']));
        assert!(buf.is_empty());
    }

    #[test]
    fn zenoh_framing_reads_low_latency_frames() {
        // Handshake (2-byte), then LowLatency messages (4-byte), split across reads.
        let mut buf = vec![2, 0, 0x01, 9, 3, 0, 0, 0, 0x1d, 1];
        let mut out = Vec::new();
        Framing::Zenoh.split(&mut buf, &mut out);
        assert_eq!(out, vec![vec![2, 0, 0x01, 9]]);
        buf.extend_from_slice(&[2, 1, 0, 0, 0]);
        Framing::Zenoh.split(&mut buf, &mut out);
        assert_eq!(out.last(), Some(&vec![3, 0, 0, 0, 0x1d, 1, 2]));
        assert_eq!(buf, vec![1, 0, 0, 0]);
    }

    #[test]
    fn tls_framing_reads_the_record_length() {
        let mut buf = vec![23, 3, 3, 0, 2, 9, 9, 23, 3];
        let mut out = Vec::new();
        Framing::Tls.split(&mut buf, &mut out);
        assert_eq!(out, vec![vec![23, 3, 3, 0, 2, 9, 9]]);
        assert_eq!(buf, vec![23, 3]);
    }
}
