//! The relay as it runs, measured on the packets it forwards over loopback.
//!
//! Each test drives the relay in-process (`Link::new` and `tcp::serve` / `udp::serve` on
//! threads) or as the binary, sends seeded traffic through it and checks what arrives. The
//! tolerances are for a noisy 2-core VM: a sleeping thread may wake 2-5 ms late at p99 and
//! 20-40 ms late at worst, so delays are checked as medians and quantiles with one-sided slack
//! for lateness (the relay is never early: that bound is tight), counts with binomial margins,
//! and windows of time with room for a late thread at their edges. The timing tests take a
//! lock so that they do not run at the same time as each other.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_relay::link::{Link, UP, tcp_retransmit_after};
use teleop_relay::model::{
    Carriage, Distribution, Fate, GilbertElliott, Impairment, Rate, Shaper, TcpRecovery,
    tcp_loss_recovery_s,
};
use teleop_relay::profile::{Outage, OutageKind, Profile, Which};
use teleop_relay::tcp::Framing;
use teleop_relay::{control, tcp, udp};

// ------------------------------------------------------------------------------------------
// Helpers.

static SERIAL: Mutex<()> = Mutex::new(());

/// Timing tests run one at a time (they would otherwise share two cores).
fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

fn link_clock(link: &Arc<Link>) -> Clock {
    let l = link.clone();
    Arc::new(move || l.now_s())
}

fn local_clock() -> Clock {
    let t0 = Instant::now();
    Arc::new(move || t0.elapsed().as_secs_f64())
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// The `q` quantile of sorted values (nearest rank).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "no values");
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Sleeps until `start + at` (returns at once when late: the schedule catches up).
fn pace(start: Instant, at: Duration) {
    let t = start + at;
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

fn impairment() -> Impairment {
    Impairment::default()
}

// ---- UDP ----

/// A datagram as received: its sequence number, when it was sent and received, s.
#[derive(Clone, Copy, Debug)]
struct Rx {
    seq: u64,
    sent_s: f64,
    recv_s: f64,
}

impl Rx {
    fn one_way_ms(&self) -> f64 {
        (self.recv_s - self.sent_s) * 1e3
    }
}

fn datagram(seq: u64, sent_s: f64, len: usize) -> Vec<u8> {
    let mut b = vec![0xA5u8; len.max(16)];
    b[..8].copy_from_slice(&seq.to_le_bytes());
    b[8..16].copy_from_slice(&sent_s.to_le_bytes());
    b
}

fn big_buffers(s: &UdpSocket) {
    let _ = socket2::SockRef::from(s).set_recv_buffer_size(4 << 20);
    let _ = socket2::SockRef::from(s).set_send_buffer_size(4 << 20);
}

/// Receives on `sink` until `done` is set and then nothing has come for 300 ms.
fn udp_collector(sink: UdpSocket, clock: Clock, done: Arc<AtomicBool>) -> JoinHandle<Vec<Rx>> {
    std::thread::spawn(move || {
        sink.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut out = Vec::new();
        let mut quiet_since: Option<Instant> = None;
        loop {
            match sink.recv(&mut buf) {
                Ok(n) if n >= 16 => {
                    let recv_s = clock();
                    out.push(Rx {
                        seq: u64::from_le_bytes(buf[..8].try_into().unwrap()),
                        sent_s: f64::from_le_bytes(buf[8..16].try_into().unwrap()),
                        recv_s,
                    });
                    quiet_since = None;
                }
                Ok(_) => {}
                Err(_) if done.load(Ordering::Relaxed) => {
                    let q = *quiet_since.get_or_insert_with(Instant::now);
                    if q.elapsed() > Duration::from_millis(300) {
                        return out;
                    }
                }
                Err(_) => {}
            }
        }
    })
}

/// An in-process UDP relay between `client` and `sink`.
struct UdpRig {
    link: Arc<Link>,
    client: UdpSocket,
    sink: UdpSocket,
}

fn udp_rig(imp: Impairment, seed: u64) -> UdpRig {
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let listen = UdpSocket::bind("127.0.0.1:0").unwrap();
    big_buffers(&sink);
    big_buffers(&listen);
    let relay = listen.local_addr().unwrap();
    let link = Link::new(Carriage::Datagram, [imp.clone(), imp], seed);
    let (l, fwd) = (link.clone(), sink.local_addr().unwrap());
    std::thread::spawn(move || udp::serve(l, listen, fwd));
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    big_buffers(&client);
    client.connect(relay).unwrap();
    UdpRig { link, client, sink }
}

impl Drop for UdpRig {
    fn drop(&mut self) {
        self.link.stop();
    }
}

/// Sends `n` datagrams of `len` bytes from `client`, one every `every`, stamped by `clock`,
/// and collects what `sink` receives. Returns the send times (by seq) and the receptions.
fn udp_exchange(
    client: &UdpSocket,
    sink: &UdpSocket,
    clock: &Clock,
    n: u64,
    len: usize,
    every: Duration,
) -> (Vec<f64>, Vec<Rx>) {
    let done = Arc::new(AtomicBool::new(false));
    let rx = udp_collector(sink.try_clone().unwrap(), clock.clone(), done.clone());
    let start = Instant::now();
    let mut sent = Vec::with_capacity(n as usize);
    for seq in 0..n {
        pace(start, every * seq as u32);
        let t = clock();
        client.send(&datagram(seq, t, len)).unwrap();
        sent.push(t);
    }
    done.store(true, Ordering::Relaxed);
    (sent, rx.join().unwrap())
}

impl UdpRig {
    fn exchange(&self, n: u64, len: usize, every: Duration) -> (Vec<f64>, Vec<Rx>) {
        udp_exchange(
            &self.client,
            &self.sink,
            &link_clock(&self.link),
            n,
            len,
            every,
        )
    }

    fn counter(&self, d: usize, name: &str) -> u64 {
        self.link.report()[if d == UP { "up" } else { "down" }][name]
            .as_u64()
            .unwrap()
    }
}

fn missing(n: u64, rx: &[Rx]) -> BTreeSet<u64> {
    let got: BTreeSet<u64> = rx.iter().map(|r| r.seq).collect();
    (0..n).filter(|s| !got.contains(s)).collect()
}

// ---- TCP ----

/// A zenoh-like frame: a 2-byte little-endian length (or a 4-byte one: a LowLatency frame),
/// then the payload: 0xA5 (non-zero, as zenoh's message header), seq, send time, a fill
/// derived from seq (to check the bytes arrive intact).
fn frame(seq: u64, sent_s: f64, payload_len: usize, four_byte_length: bool) -> Vec<u8> {
    let payload_len = payload_len.max(17);
    let mut f = Vec::with_capacity(payload_len + 4);
    if four_byte_length {
        f.extend_from_slice(&(payload_len as u32).to_le_bytes());
    } else {
        f.extend_from_slice(&(payload_len as u16).to_le_bytes());
    }
    f.push(0xA5);
    f.extend_from_slice(&seq.to_le_bytes());
    f.extend_from_slice(&sent_s.to_le_bytes());
    for i in 17..payload_len {
        f.push((seq as usize).wrapping_mul(31).wrapping_add(i) as u8);
    }
    f
}

/// A frame as received.
#[derive(Clone, Copy, Debug)]
struct FrameRx {
    seq: u64,
    sent_s: f64,
    recv_s: f64,
    intact: bool,
    len: usize,
}

/// Reads one frame (the relay's rule: bytes 2 and 3 zero mean a 4-byte length).
fn read_frame(s: &mut TcpStream, clock: &Clock) -> std::io::Result<FrameRx> {
    let mut h = [0u8; 4];
    s.read_exact(&mut h)?;
    let payload = if h[2] == 0 && h[3] == 0 {
        let len = u32::from_le_bytes(h) as usize;
        let mut p = vec![0u8; len];
        s.read_exact(&mut p)?;
        p
    } else {
        let len = u16::from_le_bytes([h[0], h[1]]) as usize;
        let mut p = vec![0u8; len];
        p[..2].copy_from_slice(&h[2..4]);
        s.read_exact(&mut p[2..])?;
        p
    };
    let recv_s = clock();
    let seq = u64::from_le_bytes(payload[1..9].try_into().unwrap());
    let intact = payload[0] == 0xA5
        && payload.len() >= 17
        && (17..payload.len())
            .all(|i| payload[i] == (seq as usize).wrapping_mul(31).wrapping_add(i) as u8);
    Ok(FrameRx {
        seq,
        sent_s: f64::from_le_bytes(payload[9..17].try_into().unwrap()),
        recv_s,
        intact,
        len: payload.len(),
    })
}

/// Reads frames until `n` have come or nothing comes for 5 s or the stream ends.
fn tcp_collector(mut s: TcpStream, n: usize, clock: Clock) -> JoinHandle<Vec<FrameRx>> {
    std::thread::spawn(move || {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            match read_frame(&mut s, &clock) {
                Ok(f) => out.push(f),
                Err(_) => break,
            }
        }
        out
    })
}

fn accept_within(l: &TcpListener, within: Duration) -> Option<TcpStream> {
    l.set_nonblocking(true).unwrap();
    let t0 = Instant::now();
    loop {
        match l.accept() {
            Ok((s, _)) => {
                s.set_nonblocking(false).unwrap();
                s.set_nodelay(true).unwrap();
                return Some(s);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock && t0.elapsed() < within => {
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(_) => return None,
        }
    }
}

/// An in-process TCP relay in front of `sink`.
struct TcpRig {
    link: Arc<Link>,
    relay: SocketAddr,
    sink: TcpListener,
    server: JoinHandle<std::io::Result<()>>,
}

fn tcp_rig_to(imp: Impairment, seed: u64, forward: SocketAddr, sink: TcpListener) -> TcpRig {
    let listen = TcpListener::bind("127.0.0.1:0").unwrap();
    let relay = listen.local_addr().unwrap();
    let link = Link::new(Carriage::Stream, [imp.clone(), imp], seed);
    let l = link.clone();
    let server = std::thread::spawn(move || tcp::serve(l, listen, forward, Framing::Zenoh));
    TcpRig {
        link,
        relay,
        sink,
        server,
    }
}

fn tcp_rig(imp: Impairment, seed: u64) -> TcpRig {
    let sink = TcpListener::bind("127.0.0.1:0").unwrap();
    let fwd = sink.local_addr().unwrap();
    tcp_rig_to(imp, seed, fwd, sink)
}

impl TcpRig {
    /// A client connected through the relay, and the sink's end of the upstream connection.
    fn connect(&self) -> (TcpStream, TcpStream) {
        let c = TcpStream::connect(self.relay).unwrap();
        c.set_nodelay(true).unwrap();
        let s = accept_within(&self.sink, Duration::from_secs(3))
            .expect("the relay did not connect upstream");
        (c, s)
    }

    fn counter(&self, d: usize, name: &str) -> u64 {
        self.link.report()[if d == UP { "up" } else { "down" }][name]
            .as_u64()
            .unwrap()
    }
}

impl Drop for TcpRig {
    fn drop(&mut self) {
        self.link.stop();
    }
}

/// Sends `n` frames of `payload_len` bytes through a fresh connection of `rig`, one every
/// `every`; returns the send times and what the sink received.
fn tcp_exchange(
    rig: &TcpRig,
    n: u64,
    payload_len: usize,
    every: Duration,
) -> (Vec<f64>, Vec<FrameRx>) {
    let clock = link_clock(&rig.link);
    let (mut client, server) = rig.connect();
    let rx = tcp_collector(server, n as usize, clock.clone());
    let start = Instant::now();
    let mut sent = Vec::new();
    for seq in 0..n {
        pace(start, every * seq as u32);
        let t = clock();
        client
            .write_all(&frame(seq, t, payload_len, false))
            .unwrap();
        sent.push(t);
    }
    let got = rx.join().unwrap();
    drop(client);
    (sent, got)
}

/// Whether a socket was closed (EOF or reset) within `within`.
fn closed_within(s: &mut TcpStream, within: Duration) -> bool {
    s.set_read_timeout(Some(within)).unwrap();
    let mut b = [0u8; 64];
    loop {
        match s.read(&mut b) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) => return !matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut),
        }
    }
}

/// The value of `f` once it is `want`, or after 2 s (a counter a relay thread updates after
/// the write that the test saw).
fn settled(f: impl Fn() -> u64, want: u64) -> u64 {
    let t0 = Instant::now();
    loop {
        let v = f();
        if v == want || t0.elapsed() > Duration::from_secs(2) {
            return v;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn event_time(link: &Link, prefix: &str) -> f64 {
    link.events()
        .iter()
        .find(|e| e.what.starts_with(prefix))
        .unwrap_or_else(|| panic!("no event {prefix:?} in {:?}", link.events()))
        .t_s
}

fn play(link: &Arc<Link>, outage: Outage) {
    let profile = Profile {
        outages: vec![outage],
        ..Profile::default()
    };
    let l = link.clone();
    std::thread::spawn(move || control::play_timeline(&l, &profile));
}

// ------------------------------------------------------------------------------------------
// Delay and jitter.

#[test]
fn udp_fixed_delay_is_met_never_early_and_late_by_little() {
    let _s = serial();
    let d = 20.0;
    let rig = udp_rig(
        Impairment {
            delay_ms: d,
            ..impairment()
        },
        1,
    );
    let (sent, rx) = rig.exchange(300, 100, Duration::from_millis(2));
    assert_eq!(rx.len(), sent.len(), "a perfect link lost datagrams");
    let ow = sorted(rx.iter().map(Rx::one_way_ms).collect());
    let (min, p50, p90) = (ow[0], quantile(&ow, 0.5), quantile(&ow, 0.9));
    eprintln!(
        "udp delay {d} ms: one-way min {min:.3} p50 {p50:.3} p90 {p90:.3} p99 {:.3} max {:.3} ms",
        quantile(&ow, 0.99),
        ow[ow.len() - 1]
    );
    assert!(min >= d - 0.05, "a datagram left early: {min} ms");
    assert!(p50 <= d + 3.0, "median {p50} ms");
    // The tail is the host's: under CI's noisy-host profile (CPU hogs, SCHED_FIFO steal
    // bursts) a tenth of the frames came 11.8 ms late (p90 31.8 ms at 20 ms). Bounded here
    // only against a relay that holds frames far too long; its lateness itself is measured
    // side by side with a bare loop by its benchmark, not asserted in a timed test.
    assert!(p90 <= d + 30.0, "p90 {p90} ms");
}

#[test]
fn tcp_fixed_delay_is_met_never_early_and_late_by_little() {
    let _s = serial();
    let d = 20.0;
    let rig = tcp_rig(
        Impairment {
            delay_ms: d,
            ..impairment()
        },
        1,
    );
    let (sent, rx) = tcp_exchange(&rig, 300, 100, Duration::from_millis(2));
    assert_eq!(rx.len(), sent.len());
    assert!(
        rx.iter()
            .enumerate()
            .all(|(i, f)| f.seq == i as u64 && f.intact)
    );
    let ow = sorted(rx.iter().map(|f| (f.recv_s - f.sent_s) * 1e3).collect());
    let (min, p50, p90) = (ow[0], quantile(&ow, 0.5), quantile(&ow, 0.9));
    eprintln!(
        "tcp delay {d} ms: one-way min {min:.3} p50 {p50:.3} p90 {p90:.3} p99 {:.3} max {:.3} ms",
        quantile(&ow, 0.99),
        ow[ow.len() - 1]
    );
    assert!(min >= d - 0.05, "a frame left early: {min} ms");
    assert!(p50 <= d + 3.0, "median {p50} ms");
    // The tail is the host's: under CI's noisy-host profile (CPU hogs, SCHED_FIFO steal
    // bursts) a tenth of the frames came 11.8 ms late (p90 31.8 ms at 20 ms). Bounded here
    // only against a relay that holds frames far too long; its lateness itself is measured
    // side by side with a bare loop by its benchmark, not asserted in a timed test.
    assert!(p90 <= d + 30.0, "p90 {p90} ms");
}

#[test]
fn udp_normal_jitter_has_the_stated_spread_and_follows_the_model() {
    let _s = serial();
    let (d, j) = (40.0, 5.0);
    let imp = Impairment {
        delay_ms: d,
        jitter_ms: j,
        jitter_distribution: Distribution::Normal,
        ..impairment()
    };
    let seed = 3;
    let rig = udp_rig(imp.clone(), seed);
    let n = 1000;
    let (_, rx) = rig.exchange(n, 100, Duration::from_millis(1));
    assert_eq!(rx.len() as u64, n);
    let ow = sorted(rx.iter().map(Rx::one_way_ms).collect());
    let (q10, q50, q90) = (quantile(&ow, 0.1), quantile(&ow, 0.5), quantile(&ow, 0.9));
    let want = 2.0 * 1.281_55 * j; // 12.8 ms; a uniform +-J would give 8 ms
    eprintln!(
        "normal jitter {j} ms: q10 {q10:.2} q50 {q50:.2} q90 {q90:.2} ms, spread {:.2} (want {want:.2})",
        q90 - q10
    );
    // Sampling error of the spread with n = 1000: about 0.4 ms (1 sigma); a late relay thread
    // widens it (a uniform jitter, or twice the J, would be far outside).
    assert!(
        (want - 2.0..=want + 4.5).contains(&(q90 - q10)),
        "10-90 % spread {} ms, want about {want}",
        q90 - q10
    );
    assert!((d - 0.8..=d + 3.0).contains(&q50), "median {q50} ms");
    // The model with the same seed draws the same offsets, datagram by datagram (they reach the
    // relay in order): the relay applies each of them, never early, late by little.
    let mut model = Shaper::new(imp, Carriage::Datagram, seed, UP as u64);
    let want_ms: Vec<f64> = (0..n)
        .map(|_| match model.admit(0.0, 100) {
            Fate::Forward { at_s, .. } => at_s * 1e3,
            Fate::Drop(_) => unreachable!("no loss configured"),
        })
        .collect();
    let late = sorted(
        rx.iter()
            .map(|r| r.one_way_ms() - want_ms[r.seq as usize])
            .collect(),
    );
    eprintln!(
        "lateness vs the model: min {:.3} p50 {:.3} p99 {:.3} ms",
        late[0],
        quantile(&late, 0.5),
        quantile(&late, 0.99)
    );
    assert!(
        late[0] >= -0.05,
        "a datagram left before its draw: {} ms",
        late[0]
    );
    assert!(quantile(&late, 0.5) <= 3.0);
}

// ------------------------------------------------------------------------------------------
// Loss, bursts, repeatability.

#[test]
fn udp_random_loss_has_the_stated_rate() {
    let _s = serial();
    let (n, p) = (4000u64, 0.05);
    let rig = udp_rig(
        Impairment {
            loss: p,
            ..impairment()
        },
        7,
    );
    let (_, rx) = rig.exchange(n, 100, Duration::from_micros(200));
    let lost = n - rx.len() as u64;
    let sigma = (n as f64 * p * (1.0 - p)).sqrt(); // 13.8
    eprintln!(
        "loss {p}: {lost} of {n} lost (expected {:.0} +- {sigma:.1})",
        n as f64 * p
    );
    assert!(
        (lost as f64 - n as f64 * p).abs() <= 4.0 * sigma,
        "lost {lost} of {n}"
    );
    // What the relay counted is what went missing.
    assert_eq!(rig.counter(UP, "lost_random"), lost);
    assert_eq!(
        settled(|| rig.counter(UP, "chunks_out"), rx.len() as u64),
        rx.len() as u64
    );
}

#[test]
fn udp_the_same_seed_drops_the_same_datagrams() {
    let _s = serial();
    let imp = Impairment {
        loss: 0.1,
        ..impairment()
    };
    let n = 1000;
    let pattern = |seed| {
        let rig = udp_rig(imp.clone(), seed);
        let (_, rx) = rig.exchange(n, 100, Duration::from_micros(200));
        missing(n, &rx)
    };
    let (a, b, c) = (pattern(11), pattern(11), pattern(12));
    assert!((50..=150).contains(&a.len()), "{} lost", a.len());
    assert_eq!(a, b, "the same seed gave different drops");
    assert_ne!(a, c, "another seed gave the same drops");
    // And it is the model's pattern for that seed.
    let mut model = Shaper::new(imp, Carriage::Datagram, 11, UP as u64);
    let want: BTreeSet<u64> = (0..n)
        .filter(|_| matches!(model.admit(0.0, 100), Fate::Drop(_)))
        .collect();
    assert_eq!(a, want);
}

#[test]
fn udp_gilbert_elliott_bursts_have_the_stated_mean_length() {
    let _s = serial();
    let ge = GilbertElliott {
        p: 0.02,
        r: 0.25,
        bad_loss: 1.0,
        good_loss: 0.0,
    };
    let rig = udp_rig(
        Impairment {
            gilbert_elliott: Some(ge),
            ..impairment()
        },
        5,
    );
    let n = 8000;
    let (_, rx) = rig.exchange(n, 100, Duration::from_micros(250));
    let gone = missing(n, &rx);
    // Bursts: runs of consecutive missing seqs.
    let mut bursts = Vec::new();
    let mut prev: Option<u64> = None;
    for &s in &gone {
        match prev {
            Some(p) if p + 1 == s => *bursts.last_mut().unwrap() += 1,
            _ => bursts.push(1u32),
        }
        prev = Some(s);
    }
    let mean = bursts.iter().sum::<u32>() as f64 / bursts.len() as f64;
    let rate = gone.len() as f64 / n as f64;
    eprintln!(
        "gilbert-elliott p {} r {}: {} bursts, mean length {mean:.2} (want {}), loss rate {rate:.4} (want {:.4})",
        ge.p,
        ge.r,
        bursts.len(),
        1.0 / ge.r,
        ge.loss_rate()
    );
    // About 150 bursts of geometric length (mean 4, sd 3.5): standard error 0.3. Independent
    // loss at the same rate would give bursts of 1.08 on average.
    assert!(bursts.len() >= 80, "{} bursts", bursts.len());
    assert!((3.0..=5.0).contains(&mean), "mean burst {mean}");
    assert!(
        (rate / ge.loss_rate() - 1.0).abs() < 0.3,
        "loss rate {rate} vs {}",
        ge.loss_rate()
    );
    assert_eq!(rig.counter(UP, "lost_burst"), gone.len() as u64);
}

// ------------------------------------------------------------------------------------------
// Rate limit.

#[test]
fn udp_rate_limit_caps_the_throughput_at_twice_the_load() {
    let _s = serial();
    // 8 Mbit/s = 1000 datagrams of 1000 B per second; offered: 2000 per second for 1.5 s.
    let rig = udp_rig(
        Impairment {
            rate: Some(Rate {
                mbit_s: 8.0,
                burst_kb: 10.0,
                queue_kb: 50.0,
            }),
            ..impairment()
        },
        1,
    );
    let n = 3000;
    let (sent, rx) = rig.exchange(n, 1000, Duration::from_micros(500));
    let t0 = sent[0];
    // The steady state: receptions between 0.4 s and 1.4 s after the first send.
    let in_window = rx
        .iter()
        .filter(|r| (t0 + 0.4..t0 + 1.4).contains(&r.recv_s))
        .count();
    let offered_s = sent[sent.len() - 1] - t0;
    eprintln!(
        "rate 1000/s: {in_window} received in 1 s of steady state; {} of {n} in all (offered over {offered_s:.2} s)",
        rx.len()
    );
    assert!(
        (900..=1100).contains(&in_window),
        "{in_window} datagrams/s through a 1000/s limit"
    );
    // Everything not received was dropped by the full queue: burst 10 + queue 50 + 1000/s.
    let dropped = rig.counter(UP, "dropped_queue_full");
    assert_eq!(dropped + rx.len() as u64, n);
    let most = 10.0 + 50.0 + 1000.0 * offered_s;
    assert!(
        (rx.len() as f64) <= most + 30.0 && (rx.len() as f64) >= 0.85 * most,
        "{} received, at most {most:.0}",
        rx.len()
    );
}

// ------------------------------------------------------------------------------------------
// Outages.

#[test]
fn udp_partition_drops_inside_its_window_and_delivery_resumes() {
    let _s = serial();
    let rig = udp_rig(
        Impairment {
            delay_ms: 10.0,
            ..impairment()
        },
        1,
    );
    play(
        &rig.link,
        Outage {
            at_s: 0.4,
            for_s: 0.5,
            direction: Which::Both,
            kind: OutageKind::Partition,
        },
    );
    let n = 1300;
    let (sent, rx) = rig.exchange(n, 100, Duration::from_millis(1));
    let (tc, th) = (event_time(&rig.link, "cut"), event_time(&rig.link, "heal"));
    eprintln!("partition: cut at {tc:.4} s, healed at {th:.4} s (asked: 0.4, 0.9)");
    assert!((0.4..0.46).contains(&tc) && (0.9..0.96).contains(&th));
    // Nothing delivered inside the window (those in flight at the cut are dropped too, a
    // receiver may stamp a datagram sent just before the cut a little late).
    let inside: Vec<&Rx> = rx
        .iter()
        .filter(|r| (tc + 0.05..th + 0.0095).contains(&r.recv_s))
        .collect();
    assert!(
        inside.is_empty(),
        "delivered during the partition: {inside:?}"
    );
    let sent_inside: Vec<&Rx> = rx
        .iter()
        .filter(|r| (tc..th - 0.05).contains(&r.sent_s))
        .collect();
    assert!(
        sent_inside.is_empty(),
        "sent into the partition, delivered: {sent_inside:?}"
    );
    // Before: delivered (but for a late relay thread at the edge).
    let before: Vec<u64> = (0..n).filter(|s| sent[*s as usize] < tc - 0.03).collect();
    let got: BTreeSet<u64> = rx.iter().map(|r| r.seq).collect();
    let before_ok = before.iter().filter(|s| got.contains(s)).count();
    assert!(
        before_ok as f64 >= 0.95 * before.len() as f64,
        "{before_ok} of {} delivered before the cut",
        before.len()
    );
    // After: all delivered.
    let after_lost: Vec<u64> = (0..n)
        .filter(|s| sent[*s as usize] > th && !got.contains(s))
        .collect();
    assert!(after_lost.is_empty(), "lost after the heal: {after_lost:?}");
    assert_eq!(rig.counter(UP, "dropped_outage"), n - rx.len() as u64);
    assert!(
        n - rx.len() as u64 >= 350,
        "{} dropped",
        n - rx.len() as u64
    );
}

#[test]
fn tcp_partition_holds_the_data_and_releases_it_at_the_backoff_instant() {
    let _s = serial();
    let rig = tcp_rig(impairment(), 1); // rto_ms 200 (the default)
    play(
        &rig.link,
        Outage {
            at_s: 0.4,
            for_s: 0.5,
            direction: Which::Both,
            kind: OutageKind::Partition,
        },
    );
    let n = 650;
    let (_, rx) = tcp_exchange(&rig, n, 100, Duration::from_millis(2));
    let (tc, th) = (event_time(&rig.link, "cut"), event_time(&rig.link, "heal"));
    // What waited leaves at the first retransmission after the heal: first sent into the
    // partition at tc (or a frame later), retransmitted at tc + 0.2 (before the heal), then
    // tc + 0.6 (after it): about 100 ms after the heal.
    let release = tcp_retransmit_after(tc, th, 0.2);
    eprintln!("tcp partition: cut {tc:.4} s, heal {th:.4} s, release expected {release:.4} s");
    assert!((0.4..0.46).contains(&tc) && (0.9..0.96).contains(&th));
    assert!(release > th + 0.05);
    // Nothing lost, duplicated or reordered, every byte intact.
    assert_eq!(rx.len() as u64, n, "frames lost");
    assert!(
        rx.iter()
            .enumerate()
            .all(|(i, f)| f.seq == i as u64 && f.intact)
    );
    let inside: Vec<f64> = rx
        .iter()
        .map(|f| f.recv_s)
        .filter(|t| (tc + 0.05..release - 0.001).contains(t))
        .collect();
    assert!(inside.is_empty(), "delivered during the hold: {inside:?}");
    let first_after = rx
        .iter()
        .map(|f| f.recv_s)
        .find(|t| *t >= tc + 0.05)
        .unwrap();
    eprintln!("tcp partition: first delivery after the cut at {first_after:.4} s");
    assert!(
        (release - 0.001..release + 0.07).contains(&first_after),
        "released at {first_after} s, expected {release} s"
    );
    // Held frames are those sent during the partition (and until the release), 2 ms apart.
    let held = rig.counter(UP, "held_by_outage");
    assert!((150..=360).contains(&held), "{held} held");
    // Once released, the stream is as fast as before.
    let later = sorted(
        rx.iter()
            .filter(|f| f.sent_s > release + 0.05)
            .map(|f| (f.recv_s - f.sent_s) * 1e3)
            .collect(),
    );
    assert!(later.len() > 50 && quantile(&later, 0.5) < 3.0);
}

/// Which of `n` stream chunks the up direction's shaper marks lost, seed for seed (the
/// relay's shaper draws the same numbers in the same order).
fn lost_on_stream(imp: &Impairment, seed: u64, n: u64) -> Vec<bool> {
    let mut model = Shaper::new(imp.clone(), Carriage::Stream, seed, UP as u64);
    (0..n)
        .map(|i| match model.admit(i as f64 * 1e-3, 100) {
            Fate::Forward { lost, .. } => lost,
            Fate::Drop(_) => unreachable!("a stream never drops"),
        })
        .collect()
}

#[test]
fn tcp_loss_with_data_behind_it_stalls_about_a_round_trip_not_a_timeout() {
    let _s = serial();
    // 15 ms each way, 3 % loss, a frame every 2 ms: about 24 losses in 800 frames, each with
    // data right behind it (RACK's case).
    let (d, seed, n) = (15.0, 7, 800);
    let imp = Impairment {
        delay_ms: d,
        loss: 0.03,
        ..impairment()
    };
    let lost = lost_on_stream(&imp, seed, n);
    let rig = tcp_rig(imp, seed);
    let (sent, rx) = tcp_exchange(&rig, n, 100, Duration::from_millis(2));
    assert_eq!(rx.len() as u64, n, "frames lost");
    assert!(
        rx.iter()
            .enumerate()
            .all(|(i, f)| f.seq == i as u64 && f.intact)
    );
    let fwd = d / 1e3;
    // Each lost frame against the model's release, from the send times actually seen (the
    // relay's clock is the test's): never early, and late by little at the median.
    let mut late_ms = Vec::new();
    for (i, _) in lost.iter().enumerate().filter(|(_, l)| **l) {
        let next = (i + 1..n as usize)
            .find(|j| !lost[*j])
            .map(|j| sent[j] + fwd);
        let (want, _) = tcp_loss_recovery_s(sent[i], fwd, fwd, 0.2, next);
        late_ms.push((rx[i].recv_s - want) * 1e3);
    }
    let late = sorted(late_ms);
    let stalls = sorted(
        lost.iter()
            .enumerate()
            .filter(|(_, l)| **l)
            .map(|(i, _)| (rx[i].recv_s - sent[i]) * 1e3)
            .collect(),
    );
    eprintln!(
        "tcp loss: {} lost of {n}; their one-way p50 {:.1} max {:.1} ms (rtt {:.0} ms); vs the model: min {:.2} p50 {:.2} ms late",
        late.len(),
        quantile(&stalls, 0.5),
        stalls[stalls.len() - 1],
        2.0 * d,
        late[0],
        quantile(&late, 0.5)
    );
    assert!((8..=45).contains(&late.len()), "{} lost", late.len());
    assert!(
        late[0] >= -0.5,
        "a retransmission arrived early: {} ms",
        late[0]
    );
    assert!(
        quantile(&late, 0.5) <= 5.0,
        "median lateness {} ms",
        quantile(&late, 0.5)
    );
    // The stall is about 1.25 round trips plus the one-way delay (52.5 ms), not an RTO (215).
    assert!(
        (50.0..=80.0).contains(&quantile(&stalls, 0.5)),
        "median one-way of a lost frame {} ms",
        quantile(&stalls, 0.5)
    );
    assert_eq!(rig.counter(UP, "recovered_fast"), late.len() as u64);
    assert_eq!(rig.counter(UP, "recovered_by_timer"), 0);
}

#[test]
fn tcp_loss_in_rto_mode_stalls_every_loss_for_a_timeout() {
    let _s = serial();
    // The pessimistic model: each lost frame arrives one RTO (200 ms) after it was due.
    let (d, seed, n) = (5.0, 11, 400);
    let imp = Impairment {
        delay_ms: d,
        loss: 0.02,
        tcp_loss_recovery: TcpRecovery::Rto,
        ..impairment()
    };
    let lost = lost_on_stream(&imp, seed, n);
    let rig = tcp_rig(imp, seed);
    let (sent, rx) = tcp_exchange(&rig, n, 100, Duration::from_millis(2));
    assert_eq!(rx.len() as u64, n);
    let stalls: Vec<f64> = lost
        .iter()
        .enumerate()
        .filter(|(_, l)| **l)
        .map(|(i, _)| (rx[i].recv_s - sent[i]) * 1e3)
        .collect();
    eprintln!(
        "tcp loss, rto mode: {} lost, one-way {stalls:.1?} ms",
        stalls.len()
    );
    assert!(!stalls.is_empty());
    assert!(stalls.iter().all(|s| *s >= d + 200.0 - 0.5), "{stalls:?}");
    assert_eq!(rig.counter(UP, "recovered_by_timer"), stalls.len() as u64);
    assert_eq!(rig.counter(UP, "recovered_fast"), 0);
}

#[test]
fn tcp_tail_loss_waits_for_the_probe() {
    let _s = serial();
    // Five frames 2 ms apart, the last one lost and nothing after it: the tail-loss probe
    // fires 2 rtt + RTO after its send (10 ms each way: 40 + 200 ms), arriving 10 ms later.
    let (d, n) = (10.0, 5);
    let imp = Impairment {
        delay_ms: d,
        loss: 0.3,
        ..impairment()
    };
    let seed = (0..10_000)
        .find(|s| lost_on_stream(&imp, *s, n) == [false, false, false, false, true])
        .expect("a seed that loses just the last of five frames");
    let rig = tcp_rig(imp, seed);
    let (sent, rx) = tcp_exchange(&rig, n, 100, Duration::from_millis(2));
    assert_eq!(rx.len() as u64, n);
    let tail = (rx[4].recv_s - sent[4]) * 1e3;
    eprintln!("tcp tail loss (seed {seed}): delivered {tail:.1} ms after its send (want 250)");
    assert!(
        (249.5..=300.0).contains(&tail),
        "tail delivered after {tail} ms"
    );
    assert!(
        rx[..4]
            .iter()
            .all(|f| (f.recv_s - f.sent_s) * 1e3 < d + 40.0)
    );
    assert_eq!(rig.counter(UP, "recovered_by_timer"), 1);
}

#[test]
fn tcp_reset_closes_connections_and_refuses_new_ones_until_it_ends() {
    let _s = serial();
    let rig = tcp_rig(impairment(), 1);
    let ctl = TcpListener::bind("127.0.0.1:0").unwrap();
    let ctl_addr = ctl.local_addr().unwrap();
    let l = rig.link.clone();
    std::thread::spawn(move || control::serve(l, ctl));
    let clock = link_clock(&rig.link);

    // A working connection, both ways.
    let (mut c, mut s) = rig.connect();
    c.write_all(&frame(1, 0.0, 40, false)).unwrap();
    assert_eq!(read_frame(&mut s, &clock).unwrap().seq, 1);
    s.write_all(&frame(2, 0.0, 40, false)).unwrap();
    assert_eq!(read_frame(&mut c, &clock).unwrap().seq, 2);

    assert_eq!(
        control::send(ctl_addr, "cut both reset").unwrap(),
        "ok cut both reset"
    );
    assert!(
        closed_within(&mut c, Duration::from_secs(1)),
        "the client's connection stayed open"
    );
    assert!(
        closed_within(&mut s, Duration::from_secs(1)),
        "the upstream connection stayed open"
    );

    // While it lasts, a new client is accepted by the kernel and closed by the relay, and the
    // relay does not dial the sink.
    let mut c2 = TcpStream::connect(rig.relay).unwrap();
    assert!(
        closed_within(&mut c2, Duration::from_secs(1)),
        "a client got in during the reset"
    );
    assert!(accept_within(&rig.sink, Duration::from_millis(200)).is_none());
    assert!(lock_counts(&rig.link).refused_during_reset >= 1);
    assert_eq!(lock_counts(&rig.link).reset, 1);

    assert_eq!(control::send(ctl_addr, "heal").unwrap(), "ok heal both");
    let (mut c3, mut s3) = rig.connect();
    c3.write_all(&frame(3, 0.0, 40, false)).unwrap();
    assert_eq!(read_frame(&mut s3, &clock).unwrap().seq, 3);
}

fn lock_counts(link: &Link) -> teleop_relay::link::ConnCounts {
    *teleop_relay::link::lock(&link.conn_counts)
}

// ------------------------------------------------------------------------------------------
// Framing, unreachable upstream.

#[test]
fn tcp_zenoh_frames_arrive_intact_and_in_order_under_jitter() {
    let _s = serial();
    let rig = tcp_rig(
        Impairment {
            delay_ms: 5.0,
            jitter_ms: 4.0,
            jitter_distribution: Distribution::Uniform,
            ..impairment()
        },
        9,
    );
    let clock = link_clock(&rig.link);
    let (mut client, server) = rig.connect();
    let n = 600usize;
    let rx = tcp_collector(server, n, clock.clone());
    // Frames of 17 B to 9 kB, one in ten with a 4-byte length (LowLatency), written in groups
    // of 1 to 5 frames per write and cut at odd places, so that frames span reads.
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut pending = Vec::new();
    let mut lens = Vec::new();
    for seq in 0..n as u64 {
        let len = 17 + (next() % 9000) as usize;
        lens.push(len);
        pending.extend(frame(seq, clock(), len, seq % 10 == 7));
        if next() % 3 == 0 || seq + 1 == n as u64 {
            let cut = (next() as usize) % pending.len();
            client.write_all(&pending[..cut]).unwrap();
            std::thread::sleep(Duration::from_micros(300));
            client.write_all(&pending[cut..]).unwrap();
            pending.clear();
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let got = rx.join().unwrap();
    assert_eq!(got.len(), n, "frames missing");
    for (i, f) in got.iter().enumerate() {
        assert_eq!(f.seq, i as u64, "out of order");
        assert!(f.intact && f.len == lens[i], "frame {i} damaged");
    }
    // The relay cut the stream at the frames' boundaries: one chunk per frame.
    assert_eq!(rig.counter(UP, "chunks_in"), n as u64);
    // (the relay counts a chunk after its write returned: maybe after the sink read it)
    assert_eq!(
        settled(|| rig.counter(UP, "chunks_out"), n as u64),
        n as u64
    );
    drop(client);
}

#[test]
fn tcp_unreachable_forward_closes_the_client_and_the_relay_keeps_serving() {
    let _s = serial();
    // A port nobody listens on.
    let gone = TcpListener::bind("127.0.0.1:0").unwrap();
    let forward = gone.local_addr().unwrap();
    drop(gone);
    let sink = TcpListener::bind("127.0.0.1:0").unwrap(); // unused
    let rig = tcp_rig_to(impairment(), 1, forward, sink);
    for i in 1..=2 {
        let mut c = TcpStream::connect(rig.relay).unwrap();
        let _ = c.write_all(&frame(0, 0.0, 40, false));
        assert!(
            closed_within(&mut c, Duration::from_secs(4)),
            "client {i} was not closed"
        );
        let t0 = Instant::now();
        while lock_counts(&rig.link).upstream_failed < i && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(lock_counts(&rig.link).upstream_failed, i);
        assert!(!rig.server.is_finished(), "the relay stopped");
    }
    assert_eq!(lock_counts(&rig.link).accepted, 0);
}

// ------------------------------------------------------------------------------------------
// The binary: control channel, summary, command-line errors.

const BIN: &str = env!("CARGO_BIN_EXE_teleop-relay");

/// `teleop-relay: udp/127.0.0.1:P -> ...; control on 127.0.0.1:Q`: the two addresses.
fn parse_banner(line: &str) -> (SocketAddr, Option<SocketAddr>) {
    let rest = line
        .strip_prefix("teleop-relay: ")
        .unwrap_or_else(|| panic!("banner {line:?}"));
    let listen = rest.split(" -> ").next().unwrap();
    let listen = listen.split_once('/').unwrap().1.parse().unwrap();
    let control = line
        .split("control on ")
        .nth(1)
        .map(|a| a.trim().parse().unwrap());
    (listen, control)
}

#[test]
fn binary_udp_relay_obeys_the_control_channel_and_writes_a_summary() {
    let _s = serial();
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("summary.json");
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    big_buffers(&sink);
    let mut child = Command::new(BIN)
        .args(["--listen", "udp/127.0.0.1:0", "--forward"])
        .arg(format!("udp/{}", sink.local_addr().unwrap()))
        .args([
            "--delay-ms",
            "15",
            "--seed",
            "5",
            "--control",
            "127.0.0.1:0",
        ])
        .arg("--summary")
        .arg(&summary)
        .args(["--duration", "60"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut banner = String::new();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    stdout.read_line(&mut banner).unwrap();
    let (relay, ctl) = parse_banner(&banner);
    let ctl = ctl.expect("no control address in the banner");
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(relay).unwrap();
    let clock = local_clock();
    let every = Duration::from_millis(2);
    let median = |rx: &[Rx]| quantile(&sorted(rx.iter().map(Rx::one_way_ms).collect()), 0.5);

    let (_, a) = udp_exchange(&client, &sink, &clock, 150, 100, every);
    assert_eq!(a.len(), 150);
    assert!((15.0..18.0).contains(&median(&a)), "median {}", median(&a));

    assert_eq!(
        control::send(ctl, "set delay_ms=40").unwrap(),
        "ok set both delay_ms=40"
    );
    let (_, b) = udp_exchange(&client, &sink, &clock, 150, 100, every);
    assert_eq!(b.len(), 150);
    let min_b = b.iter().map(Rx::one_way_ms).fold(f64::MAX, f64::min);
    assert!(
        min_b >= 39.95,
        "a datagram after the set left after {min_b} ms"
    );
    assert!(median(&b) < 43.0, "median {}", median(&b));

    assert_eq!(control::send(ctl, "cut").unwrap(), "ok cut both partition");
    let (_, c) = udp_exchange(&client, &sink, &clock, 100, 100, every);
    assert!(
        c.is_empty(),
        "{} datagrams got through a partition",
        c.len()
    );

    assert_eq!(control::send(ctl, "heal").unwrap(), "ok heal both");
    let (_, d) = udp_exchange(&client, &sink, &clock, 100, 100, every);
    assert_eq!(d.len(), 100);
    assert!((40.0..43.0).contains(&median(&d)));

    let stats: serde_json::Value =
        serde_json::from_str(&control::send(ctl, "stats").unwrap()).unwrap();
    // (a datagram dropped by an outage never reaches the shaper: not in chunks_in)
    assert_eq!(stats["up"]["chunks_in"], 400);
    assert_eq!(stats["up"]["dropped_outage"], 100);
    let show: serde_json::Value =
        serde_json::from_str(&control::send(ctl, "show").unwrap()).unwrap();
    assert_eq!(show[0]["delay_ms"], 40.0);
    assert!(
        control::send(ctl, "fly")
            .unwrap()
            .starts_with("error: unknown command")
    );

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let t0 = Instant::now();
    let exit = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the relay did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(exit.success(), "{exit}");
    let mut last = String::new();
    stdout.read_to_string(&mut last).unwrap();
    assert!(last.starts_with("teleop-relay: done after"), "{last}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["relay"]["seed"], 5);
    assert_eq!(s["relay"]["listen"], format!("udp/{relay}"));
    assert_eq!(s["profile"]["start"][0]["delay_ms"], 15.0);
    assert_eq!(s["in_force_at_end"][1]["delay_ms"], 40.0);
    assert_eq!(s["directions"]["up"]["chunks_out"], 400);
    assert_eq!(s["directions"]["up"]["dropped_outage"], 100);
    assert_eq!(s["directions"]["connections"]["accepted"], 1);
    let events: Vec<&str> = s["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["what"].as_str().unwrap())
        .collect();
    assert_eq!(
        events,
        ["set both delay_ms=40", "cut both (partition)", "heal both"]
    );
}

#[test]
fn binary_tcp_relay_delays_frames_and_plays_a_scheduled_reset() {
    let _s = serial();
    let sink = TcpListener::bind("127.0.0.1:0").unwrap();
    let mut child = Command::new(BIN)
        .args(["--listen", "tcp/127.0.0.1:0", "--forward"])
        .arg(format!("tcp/{}", sink.local_addr().unwrap()))
        .args([
            "--delay-ms",
            "10",
            "--cut-at-s",
            "1.0",
            "--cut-for-s",
            "0.5",
        ])
        .args(["--cut-kind", "reset", "--duration", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut banner = String::new();
    out.read_line(&mut banner).unwrap();
    let t_start = Instant::now(); // the relay started a little before
    let (relay, _) = parse_banner(&banner);
    let clock = local_clock();
    let mut c = TcpStream::connect(relay).unwrap();
    c.set_nodelay(true).unwrap();
    let s = accept_within(&sink, Duration::from_secs(3)).unwrap();
    let _keep_open = s.try_clone().unwrap(); // the relay closes both ends when one closes
    let rx = tcp_collector(s, 100, clock.clone());
    let start = Instant::now();
    for seq in 0..100u64 {
        pace(start, Duration::from_millis(3) * seq as u32);
        c.write_all(&frame(seq, clock(), 200, false)).unwrap();
    }
    let got = rx.join().unwrap();
    assert_eq!(got.len(), 100);
    assert!(
        got.iter()
            .enumerate()
            .all(|(i, f)| f.seq == i as u64 && f.intact)
    );
    let ow = sorted(got.iter().map(|f| (f.recv_s - f.sent_s) * 1e3).collect());
    assert!(
        ow[0] >= 9.95 && quantile(&ow, 0.5) <= 13.0,
        "{:?}",
        &ow[..5]
    );
    // The scheduled reset (1.0 s after the relay started) closes the connection.
    assert!(
        t_start.elapsed() < Duration::from_secs_f64(0.95),
        "too slow to test the reset"
    );
    assert!(
        closed_within(&mut c, Duration::from_secs(2)),
        "not closed by the reset"
    );
    let closed_at = t_start.elapsed().as_secs_f64();
    assert!(
        (0.9..1.12).contains(&closed_at),
        "closed {closed_at} s after the start"
    );
    // After the reset (1.5 s) a new connection works.
    std::thread::sleep(Duration::from_secs_f64((1.6 - closed_at).max(0.0)));
    let mut c2 = TcpStream::connect(relay).unwrap();
    let mut s2 = accept_within(&sink, Duration::from_secs(1)).expect("refused after the reset");
    c2.write_all(&frame(7, 0.0, 40, false)).unwrap();
    assert_eq!(read_frame(&mut s2, &clock).unwrap().seq, 7);
    let status = child.wait().unwrap();
    assert!(status.success());
    let mut rest = String::new();
    out.read_to_string(&mut rest).unwrap();
    assert!(rest.contains("teleop-relay: done after"), "{rest}");
}

#[test]
fn binary_rejects_bad_flags_and_profiles_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let typo = dir.path().join("typo.toml");
    std::fs::write(&typo, "[link]\ndelya_ms = 3\n").unwrap();
    let range = dir.path().join("range.toml");
    std::fs::write(&range, "[up]\nloss = 1.5\n").unwrap();
    let not_toml = dir.path().join("broken.toml");
    std::fs::write(&not_toml, "[link\ndelay_ms = 3\n").unwrap();
    let ok = [
        "--listen",
        "tcp/127.0.0.1:0",
        "--forward",
        "tcp/127.0.0.1:9",
    ];
    let with = |extra: &[&str]| -> Vec<String> {
        ok.iter()
            .chain(extra)
            .chain(&["--duration", "2"])
            .map(|s| s.to_string())
            .collect()
    };
    let p = |path: &std::path::Path| path.display().to_string();
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![
                "--listen",
                "tcp/127.0.0.1:0",
                "--forward",
                "tcp/127.0.0.1",
                "--duration",
                "2",
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            vec!["--forward", "port"],
        ),
        (
            vec![
                "--listen",
                "quic/127.0.0.1:0",
                "--forward",
                "tcp/127.0.0.1:9",
                "--duration",
                "2",
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            vec!["--listen is quic", "--forward is tcp"],
        ),
        (
            vec![
                "--listen",
                "ws/127.0.0.1:0",
                "--forward",
                "tcp/127.0.0.1:9",
                "--duration",
                "2",
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            vec!["--listen", "tcp, tls, udp and quic"],
        ),
        (
            vec![
                "--listen",
                "udp/127.0.0.1:0",
                "--forward",
                "tcp/127.0.0.1:9",
                "--duration",
                "2",
            ]
            .into_iter()
            .map(String::from)
            .collect(),
            vec!["--listen is udp", "--forward is tcp"],
        ),
        (with(&["--profile", &p(&typo)]), vec!["delya_ms"]),
        (
            with(&["--profile", &p(&range)]),
            vec!["up.loss = 1.5", "[0, 1]"],
        ),
        (with(&["--profile", &p(&not_toml)]), vec!["broken.toml"]),
        (with(&["--delay-ms", "-5"]), vec!["--delay-ms", "-5"]),
        (with(&["--delay-ms=-5"]), vec!["--delay-ms", "-5"]),
        (with(&["--loss", "1.5"]), vec!["--loss", "1.5"]),
        (with(&["--preset", "moon"]), vec!["moon", "wifi"]),
        (with(&["--cut-at-s", "1"]), vec!["--cut-for-s"]),
        (with(&["--duration", "0"]), vec!["--duration"]),
    ];
    for (args, want) in cases {
        let out = Command::new(BIN).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        for w in want {
            assert!(err.contains(w), "{args:?}: {w:?} not in {err:?}");
        }
    }
    let out = Command::new(BIN).arg("--list-presets").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for name in [
        "wifi",
        "campus",
        "cellular",
        "congested",
        "satellite",
        "intercontinental",
    ] {
        assert!(text.contains(name), "{name} not listed: {text}");
    }
}

#[test]
fn the_down_direction_is_shaped_on_its_own() {
    let _s = serial();
    // Up delayed 30 ms, down 5 ms: a reply from the sink comes back with the down delay.
    let mut up = impairment();
    up.delay_ms = 30.0;
    let mut down = impairment();
    down.delay_ms = 5.0;
    let sink = UdpSocket::bind("127.0.0.1:0").unwrap();
    let listen = UdpSocket::bind("127.0.0.1:0").unwrap();
    let relay = listen.local_addr().unwrap();
    let link = Link::new(Carriage::Datagram, [up, down], 1);
    let (l, fwd) = (link.clone(), sink.local_addr().unwrap());
    std::thread::spawn(move || udp::serve(l, listen, fwd));
    let client = UdpSocket::bind("127.0.0.1:0").unwrap();
    client.connect(relay).unwrap();
    client
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    sink.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut ups = Vec::new();
    let mut downs = Vec::new();
    let mut buf = [0u8; 256];
    for seq in 0..40u64 {
        let t = link.now_s();
        client.send(&datagram(seq, t, 100)).unwrap();
        let (_, from) = sink.recv_from(&mut buf).unwrap();
        let t_up = link.now_s();
        sink.send_to(&datagram(seq, t_up, 100), from).unwrap();
        client.recv(&mut buf).unwrap();
        let t_down = link.now_s();
        ups.push((t_up - t) * 1e3);
        downs.push((t_down - t_up) * 1e3);
    }
    let (ups, downs) = (sorted(ups), sorted(downs));
    assert!(ups[0] >= 29.95 && quantile(&ups, 0.5) <= 33.0, "up {ups:?}");
    assert!(
        downs[0] >= 4.95 && quantile(&downs, 0.5) <= 8.0,
        "down {downs:?}"
    );
    let down_out = || link.report()["down"]["chunks_out"].as_u64().unwrap();
    assert_eq!(settled(down_out, 40), 40);
    assert_eq!(lock_counts(&link).accepted, 1, "one flow per client");
    link.stop();
}
