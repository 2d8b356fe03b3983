//! The UDP relay: one datagram is one chunk; each client (source address) gets its own
//! upstream socket, so the server sees one peer per client as it would without the relay.
//!
//! Threads: the listening socket's reader (up), one reader per flow's upstream socket (down),
//! and one writer per direction that sends the datagrams of the delay line when they are due
//! (a datagram due at once is sent by its reader). A partition drops datagrams; a reset also
//! forgets every flow, so that the next datagram of a client comes from a new upstream port.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering as AtomicOrdering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use crate::endpoint::Forward;
use crate::link::{Closable, DOWN, Link, UP, lock};
use crate::model::Fate;

/// Largest datagram relayed (zenoh's batches are at most 65535 bytes).
const MAX_DATAGRAM: usize = 65_536;

struct Flow {
    client: SocketAddr,
    upstream: UdpSocket,
    alive: AtomicBool,
}

impl Closable for Flow {
    fn close(&self) {
        self.alive.store(false, AtomicOrdering::Relaxed);
    }
}

struct Pending {
    at_s: f64,
    seq: u64,
    arrived_s: f64,
    bytes: Vec<u8>,
    flow: Arc<Flow>,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    /// Reversed, so that the max-heap pops the earliest departure first.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .at_s
            .total_cmp(&self.at_s)
            .then(other.seq.cmp(&self.seq))
    }
}

/// The delay line of one direction.
struct Line {
    d: usize,
    heap: Mutex<(BinaryHeap<Pending>, u64)>,
    changed: Condvar,
}

struct Relay {
    link: Arc<Link>,
    listen: UdpSocket,
    forward: Forward,
    flows: Mutex<HashMap<SocketAddr, Arc<Flow>>>,
    lines: [Line; 2],
}

/// Relays datagrams between clients of `listen` and `forward` until the link stops (a name is
/// resolved again for each new flow).
pub fn serve(
    link: Arc<Link>,
    listen: UdpSocket,
    forward: impl Into<Forward>,
) -> std::io::Result<()> {
    let forward = forward.into();
    listen.set_read_timeout(Some(Duration::from_millis(100)))?;
    let relay = Arc::new(Relay {
        link,
        listen,
        forward,
        flows: Mutex::new(HashMap::new()),
        lines: [UP, DOWN].map(|d| Line {
            d,
            heap: Mutex::new((BinaryHeap::new(), 0)),
            changed: Condvar::new(),
        }),
    });
    for d in [UP, DOWN] {
        let r = relay.clone();
        std::thread::spawn(move || writer(&r, d));
    }
    let mut buf = vec![0u8; MAX_DATAGRAM];
    while !relay.link.stopping() {
        let (n, client) = match relay.listen.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => {
                tracing::warn!("receiving on the listening socket: {e}");
                continue;
            }
        };
        let Some(flow) = flow_for(&relay, client) else {
            continue;
        };
        relay.handle(UP, &buf[..n], &flow);
    }
    Ok(())
}

/// The flow of `client`, made on its first datagram (`None` while a reset is in force, or if
/// no upstream socket can be made).
fn flow_for(relay: &Arc<Relay>, client: SocketAddr) -> Option<Arc<Flow>> {
    let mut flows = lock(&relay.flows);
    if let Some(f) = flows.get(&client) {
        if f.alive.load(AtomicOrdering::Relaxed) {
            return Some(f.clone());
        }
        flows.remove(&client);
    }
    if relay.link.refusing() {
        lock(&relay.link.conn_counts).refused_during_reset += 1;
        return None;
    }
    let forward = relay.forward.addr();
    let bind: SocketAddr = if forward.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let upstream = match UdpSocket::bind(bind).and_then(|s| s.connect(forward).map(|_| s)) {
        Ok(s) => s,
        Err(e) => {
            lock(&relay.link.conn_counts).upstream_failed += 1;
            tracing::error!("cannot open a socket to the forward endpoint udp/{forward}: {e}");
            return None;
        }
    };
    let _ = upstream.set_read_timeout(Some(Duration::from_millis(100)));
    let flow = Arc::new(Flow {
        client,
        upstream,
        alive: AtomicBool::new(true),
    });
    let id = relay.link.register(flow.clone());
    tracing::info!("client {client} <-> udp/{forward}: relaying (flow {id})");
    flows.insert(client, flow.clone());
    let (r, f) = (relay.clone(), flow.clone());
    std::thread::spawn(move || {
        let mut buf = vec![0u8; MAX_DATAGRAM];
        while f.alive.load(AtomicOrdering::Relaxed) && !r.link.stopping() {
            match f.upstream.recv(&mut buf) {
                Ok(n) => r.handle(DOWN, &buf[..n], &f),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                // ICMP port unreachable while the server is down: keep the flow.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                Err(e) => {
                    tracing::warn!("flow {id}: receiving from udp/{forward}: {e}");
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
        r.link.unregister(id);
    });
    Some(flow)
}

impl Relay {
    fn handle(&self, d: usize, bytes: &[u8], flow: &Arc<Flow>) {
        let now = self.link.now_s();
        if self.link.outage(d).is_some() {
            let mut dir = self.link.dir(d);
            dir.dropped_outage += 1;
            return;
        }
        let fate = self.link.dir(d).shaper.admit(now, bytes.len());
        let Fate::Forward { at_s, copies, .. } = fate else {
            return;
        };
        let line = &self.lines[d];
        for _ in 0..copies {
            if at_s <= now {
                self.send(d, bytes, flow, now);
            } else {
                let mut h = lock(&line.heap);
                let seq = h.1;
                h.1 += 1;
                h.0.push(Pending {
                    at_s,
                    seq,
                    arrived_s: now,
                    bytes: bytes.to_vec(),
                    flow: flow.clone(),
                });
                line.changed.notify_all();
            }
        }
    }

    fn send(&self, d: usize, bytes: &[u8], flow: &Flow, arrived_s: f64) {
        if !flow.alive.load(AtomicOrdering::Relaxed) {
            self.link.dir(d).lost_on_close += 1;
            return;
        }
        // A partition that began while the datagram was in the delay line drops it too.
        if self.link.outage(d).is_some() {
            self.link.dir(d).dropped_outage += 1;
            return;
        }
        let sent = if d == UP {
            flow.upstream.send(bytes)
        } else {
            self.listen.send_to(bytes, flow.client)
        };
        match sent {
            Ok(_) => self
                .link
                .dir(d)
                .sent(bytes.len(), self.link.now_s() - arrived_s),
            // Nobody listens upstream (yet): the datagram is lost as on a real path.
            Err(_) => self.link.dir(d).lost_on_close += 1,
        }
    }
}

fn writer(relay: &Relay, d: usize) {
    let line = &relay.lines[d];
    while !relay.link.stopping() {
        let mut h = lock(&line.heap);
        let now = relay.link.now_s();
        match h.0.peek().map(|p| p.at_s) {
            Some(at) if at <= now => {
                let Some(p) = h.0.pop() else { continue };
                drop(h);
                relay.send(line.d, &p.bytes, &p.flow, p.arrived_s);
            }
            next => {
                let wait = next.map_or(0.1, |at| (at - now).min(0.1));
                let _ = line
                    .changed
                    .wait_timeout(h, Duration::from_secs_f64(wait.max(0.0)));
            }
        }
    }
}
