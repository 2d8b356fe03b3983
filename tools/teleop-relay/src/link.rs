//! The state the relay's threads share: the clock, each direction's shaper and counters, the
//! outages in force and the open connections.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use serde::Serialize;

use crate::model::{Carriage, Impairment, Shaper, ShaperCounts};
use crate::profile::{DIRECTION_NAMES, OutageKind, Which};

/// Index of the direction toward `--forward`.
pub const UP: usize = 0;
/// Index of the direction back toward the side that dialled the relay.
pub const DOWN: usize = 1;

/// Locks a mutex; a thread that panicked while holding it left plain counters behind, which
/// are still worth reporting.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The farthest ahead the relay schedules anything, s (about 31 years): later times are
/// clamped to it ([`Link::instant`]); [`crate::profile::MAX_SCHEDULE_S`] keeps valid
/// profiles far below it.
pub const FAR_S: f64 = 1e9;

/// One direction: its shaper and what happened to its chunks after the shaper.
pub struct Direction {
    /// The impairment model.
    pub shaper: Shaper,
    /// Chunks written out (duplicates counted).
    pub chunks_out: u64,
    /// Their bytes.
    pub bytes_out: u64,
    /// Datagrams dropped by an outage.
    pub dropped_outage: u64,
    /// Stream chunks that waited for the end of a partition.
    pub held_by_outage: u64,
    /// Chunks lost with a connection or flow that closed before they left.
    pub lost_on_close: u64,
    /// Lost stream chunks retransmitted because data sent after them got through (RACK).
    pub recovered_fast: u64,
    /// Lost stream chunks retransmitted on a timer: the tail-loss probe (nothing got through
    /// after them) or, with `tcp_loss_recovery = "rto"`, every one.
    pub recovered_by_timer: u64,
    /// Arrival to departure of each chunk written, microseconds.
    pub delay_us: Histogram<u64>,
}

impl Direction {
    fn new(shaper: Shaper) -> Self {
        Self {
            shaper,
            chunks_out: 0,
            bytes_out: 0,
            dropped_outage: 0,
            held_by_outage: 0,
            lost_on_close: 0,
            recovered_fast: 0,
            recovered_by_timer: 0,
            #[allow(clippy::unwrap_used)] // constant, valid bounds
            delay_us: Histogram::new_with_bounds(1, 3_600_000_000, 3).unwrap(),
        }
    }

    /// Counts a chunk written `delay_s` after it arrived.
    pub fn sent(&mut self, bytes: usize, delay_s: f64) {
        self.chunks_out += 1;
        self.bytes_out += bytes as u64;
        let us = (delay_s * 1e6).max(1.0) as u64;
        self.delay_us.saturating_record(us);
    }
}

/// An outage in force on one direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveOutage {
    /// Partition or reset.
    pub kind: OutageKind,
    /// When it began, s.
    pub since_s: f64,
}

/// Something the relay did, for the summary.
#[derive(Clone, Debug, Serialize)]
pub struct Event {
    /// When, seconds since the relay started.
    pub t_s: f64,
    /// What.
    pub what: String,
}

/// Connection counters.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ConnCounts {
    /// Connections (TCP) or flows (UDP) accepted.
    pub accepted: u64,
    /// Refused because a reset outage was in force.
    pub refused_during_reset: u64,
    /// The forward endpoint could not be reached.
    pub upstream_failed: u64,
    /// Closed by a reset outage.
    pub reset: u64,
    /// Closed by one of the two sides.
    pub closed: u64,
}

/// Something a reset can close: a TCP connection's two sockets or a UDP flow.
pub trait Closable: Send + Sync {
    /// Closes it now (TCP: with a reset).
    fn close(&self);
}

/// The shared state.
pub struct Link {
    start: Instant,
    /// How chunks are carried.
    pub carriage: Carriage,
    dirs: [Mutex<Direction>; 2],
    outages: Mutex<[Option<ActiveOutage>; 2]>,
    outage_changed: Condvar,
    conns: Mutex<Vec<(u64, Arc<dyn Closable>)>>,
    next_conn: Mutex<u64>,
    /// Connection counters.
    pub conn_counts: Mutex<ConnCounts>,
    events: Mutex<Vec<Event>>,
    stop: AtomicBool,
}

impl Link {
    /// A link with `start` impairments (up, down) seeded by `seed`.
    pub fn new(carriage: Carriage, start: [Impairment; 2], seed: u64) -> Arc<Self> {
        let [up, down] = start;
        Arc::new(Self {
            start: Instant::now(),
            carriage,
            dirs: [
                Mutex::new(Direction::new(Shaper::new(up, carriage, seed, UP as u64))),
                Mutex::new(Direction::new(Shaper::new(
                    down,
                    carriage,
                    seed,
                    DOWN as u64,
                ))),
            ],
            outages: Mutex::new([None, None]),
            outage_changed: Condvar::new(),
            conns: Mutex::new(Vec::new()),
            next_conn: Mutex::new(0),
            conn_counts: Mutex::new(ConnCounts::default()),
            events: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
        })
    }

    /// Seconds since the relay started.
    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// The instant `t_s` seconds after the start; a time too far ahead to represent is
    /// [`FAR_S`] after the start (never a panic, whatever the schedule).
    pub fn instant(&self, t_s: f64) -> Instant {
        let far = Duration::from_secs_f64(FAR_S);
        let d = Duration::try_from_secs_f64(t_s.max(0.0)).map_or(far, |d| d.min(far));
        self.start.checked_add(d).unwrap_or(self.start)
    }

    /// One direction, locked.
    pub fn dir(&self, d: usize) -> MutexGuard<'_, Direction> {
        lock(&self.dirs[d])
    }

    /// Notes an event (and logs it).
    pub fn event(&self, what: String) {
        let t_s = self.now_s();
        tracing::info!("t={t_s:.3} s: {what}");
        lock(&self.events).push(Event { t_s, what });
    }

    /// The events so far.
    pub fn events(&self) -> Vec<Event> {
        lock(&self.events).clone()
    }

    /// Asks every thread to stop.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
        self.outage_changed.notify_all();
    }

    /// Whether the relay is stopping.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The outage in force on direction `d`.
    pub fn outage(&self, d: usize) -> Option<ActiveOutage> {
        lock(&self.outages)[d]
    }

    /// Whether a reset outage is in force in either direction (new connections are refused).
    pub fn refusing(&self) -> bool {
        lock(&self.outages)
            .iter()
            .flatten()
            .any(|o| o.kind == OutageKind::Reset)
    }

    /// Starts an outage on `which` direction(s). A reset closes every connection at once.
    pub fn cut(&self, which: Which, kind: OutageKind) {
        let now = self.now_s();
        {
            let mut o = lock(&self.outages);
            for d in [UP, DOWN] {
                if which.covers(d) {
                    o[d] = Some(ActiveOutage { kind, since_s: now });
                }
            }
        }
        self.event(format!("cut {} ({})", which_name(which), kind_name(kind)));
        if kind == OutageKind::Reset {
            let conns: Vec<_> = std::mem::take(&mut *lock(&self.conns));
            lock(&self.conn_counts).reset += conns.len() as u64;
            for (_, c) in conns {
                c.close();
            }
        }
        self.outage_changed.notify_all();
    }

    /// Ends the outage on `which` direction(s).
    pub fn heal(&self, which: Which) {
        {
            let mut o = lock(&self.outages);
            for d in [UP, DOWN] {
                if which.covers(d) {
                    o[d] = None;
                }
            }
        }
        self.event(format!("heal {}", which_name(which)));
        self.outage_changed.notify_all();
    }

    /// Blocks while a partition is in force on direction `d`; returns the partition it waited
    /// for (`None` if there was none) and when it ended. Returns early when stopping.
    pub fn wait_partition(&self, d: usize) -> Option<(ActiveOutage, f64)> {
        let mut o = lock(&self.outages);
        let first = o[d]?;
        while o[d].is_some() && !self.stopping() {
            o = self
                .outage_changed
                .wait_timeout(o, Duration::from_millis(100))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        Some((first, self.now_s()))
    }

    /// Registers a connection or flow that a reset must close; returns its id.
    pub fn register(&self, c: Arc<dyn Closable>) -> u64 {
        let id = {
            let mut n = lock(&self.next_conn);
            *n += 1;
            *n
        };
        lock(&self.conns).push((id, c));
        lock(&self.conn_counts).accepted += 1;
        id
    }

    /// Forgets a connection that closed by itself.
    pub fn unregister(&self, id: u64) {
        let mut conns = lock(&self.conns);
        let before = conns.len();
        conns.retain(|(i, _)| *i != id);
        if conns.len() < before {
            lock(&self.conn_counts).closed += 1;
        }
    }

    /// Sets the impairment of direction `d` (`UP` or `DOWN`).
    pub fn set_impairment(&self, d: usize, imp: Impairment) {
        self.dir(d).shaper.set_impairment(imp);
    }

    /// The impairments in force, up and down.
    pub fn impairments(&self) -> [Impairment; 2] {
        [
            self.dir(UP).shaper.impairment().clone(),
            self.dir(DOWN).shaper.impairment().clone(),
        ]
    }

    /// The counters of both directions and the connections, as the summary's JSON.
    pub fn report(&self) -> serde_json::Value {
        let dir = |d: usize| {
            let g = self.dir(d);
            let q = |p: f64| g.delay_us.value_at_quantile(p) as f64 / 1e3;
            let c: ShaperCounts = g.shaper.counts();
            serde_json::json!({
                "chunks_in": c.chunks,
                "bytes_in": c.bytes,
                "chunks_out": g.chunks_out,
                "bytes_out": g.bytes_out,
                "lost_random": c.lost_random,
                "lost_burst": c.lost_burst,
                "dropped_queue_full": c.dropped_queue_full,
                "dropped_outage": g.dropped_outage,
                "lost_on_close": g.lost_on_close,
                "stalled_by_loss": c.stalled_by_loss,
                "recovered_fast": g.recovered_fast,
                "recovered_by_timer": g.recovered_by_timer,
                "held_by_outage": g.held_by_outage,
                "reordered": c.reordered,
                "duplicated": c.duplicated,
                "reader_paused": c.reader_paused,
                "delay_ms": {
                    "count": g.delay_us.len(),
                    "mean": if g.delay_us.is_empty() { 0.0 } else { g.delay_us.mean() / 1e3 },
                    "p50": q(0.5), "p90": q(0.9), "p99": q(0.99),
                    "max": g.delay_us.max() as f64 / 1e3,
                },
            })
        };
        serde_json::json!({
            DIRECTION_NAMES[UP]: dir(UP),
            DIRECTION_NAMES[DOWN]: dir(DOWN),
            "connections": *lock(&self.conn_counts),
        })
    }
}

/// `up`, `down` or `both`.
pub fn which_name(w: Which) -> &'static str {
    match w {
        Which::Up => "up",
        Which::Down => "down",
        Which::Both => "both",
    }
}

/// `partition` or `reset`.
pub fn kind_name(k: OutageKind) -> &'static str {
    match k {
        OutageKind::Partition => "partition",
        OutageKind::Reset => "reset",
    }
}

/// The first retransmission after a partition that TCP would send, for a chunk first sent at
/// `first_s` into a partition that ended at `heal_s`: retransmissions go out `rto`, `3 rto`,
/// `7 rto`, ... after the first send (the timeout doubles each time, up to 120 s, Linux's
/// `TCP_RTO_MAX`), and the first one after the heal gets through.
pub fn tcp_retransmit_after(first_s: f64, heal_s: f64, rto_s: f64) -> f64 {
    let mut t = first_s;
    let mut timeout = rto_s.max(1e-3);
    while t < heal_s {
        t += timeout;
        timeout = (timeout * 2.0).min(120.0);
    }
    t
}

/// Sleeps until `t_s` on the link's clock (returns at once if it has passed).
pub fn sleep_until(link: &Link, t_s: f64) {
    let target = link.instant(t_s);
    let now = Instant::now();
    if target > now {
        std::thread::sleep(target - now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retransmissions_back_off() {
        // First sent at 10 s, RTO 0.2 s: retransmits at 10.2, 10.6, 11.4, 13.0, 16.2 ...
        let r = |heal| tcp_retransmit_after(10.0, heal, 0.2);
        assert!((r(10.1) - 10.2).abs() < 1e-9);
        assert!((r(10.5) - 10.6).abs() < 1e-9);
        assert!((r(12.0) - 13.0).abs() < 1e-9);
        assert!((r(13.5) - 16.2).abs() < 1e-9);
        assert_eq!(r(9.0), 10.0);
    }
}
