//! `teleop-relay-bench`: what the relay adds per packet when it impairs nothing.
//!
//! A ping-pong of small packets (100 B) on loopback against an echo server, direct and through
//! an in-process relay (`Link` + `tcp::serve` / `udp::serve`, the binary's code) with a perfect
//! link, in alternating blocks (direct, relay, direct, relay, ...) so that both see the same
//! machine state. For TCP and UDP it prints the round trip's median, p90 and p99 each way and
//! the one-way cost the relay adds, `(relay RTT - direct RTT) / 2`. Then it measures the
//! relay's timing error: one-way datagrams and frames through a relay with a fixed delay, and
//! how late they leave.
//!
//! ```sh
//! cargo build --release -p teleop-relay && target/release/teleop-relay-bench
//! target/release/teleop-relay-bench --blocks 20 --per-block 1000 --json out.json
//! ```

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use teleop_relay::link::Link;
use teleop_relay::model::{Carriage, Impairment};
use teleop_relay::tcp::Framing;
use teleop_relay::{tcp, udp};

/// Measures the relay's per-packet cost (ping-pong, direct vs relayed, TCP and UDP) and its
/// timing error with a fixed delay.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Packet size, bytes (the TCP frame's 2-byte length included).
    #[arg(long, default_value_t = 100)]
    size: usize,
    /// Blocks per route (they alternate: direct, relay, direct, relay, ...).
    #[arg(long, default_value_t = 10)]
    blocks: usize,
    /// Round trips per block.
    #[arg(long, default_value_t = 1000)]
    per_block: usize,
    /// Fixed delay for the timing-error measurement, ms (0: skip it).
    #[arg(long, default_value_t = 10.0)]
    timing_delay_ms: f64,
    /// Packets for the timing-error measurement (1 ms apart).
    #[arg(long, default_value_t = 2000)]
    timing_packets: usize,
    /// Also write the results as JSON here.
    #[arg(long, value_name = "FILE.json")]
    json: Option<PathBuf>,
}

/// Quantiles of a sample, microseconds.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Q {
    n: usize,
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

fn q(mut us: Vec<f64>) -> Q {
    us.sort_by(f64::total_cmp);
    let at = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    Q {
        n: us.len(),
        p50: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        max: us[us.len() - 1],
    }
}

fn perfect_link(carriage: Carriage, delay_ms: f64) -> Arc<Link> {
    let imp = Impairment {
        delay_ms,
        ..Impairment::default()
    };
    Link::new(carriage, [imp.clone(), imp], 1)
}

// ---- TCP ----

fn tcp_echo() -> Result<SocketAddr> {
    let l = TcpListener::bind("127.0.0.1:0")?;
    let addr = l.local_addr()?;
    std::thread::spawn(move || {
        for s in l.incoming().flatten() {
            std::thread::spawn(move || {
                let _ = s.set_nodelay(true);
                let mut r = s;
                let mut w = match r.try_clone() {
                    Ok(w) => w,
                    Err(_) => return,
                };
                let mut buf = vec![0u8; 1 << 16];
                loop {
                    let mut h = [0u8; 2];
                    if r.read_exact(&mut h).is_err() {
                        return;
                    }
                    let len = u16::from_le_bytes(h) as usize;
                    if r.read_exact(&mut buf[..len]).is_err() {
                        return;
                    }
                    if w.write_all(&h).is_err() || w.write_all(&buf[..len]).is_err() {
                        return;
                    }
                }
            });
        }
    });
    Ok(addr)
}

fn tcp_relay(forward: SocketAddr, delay_ms: f64) -> Result<(Arc<Link>, SocketAddr)> {
    let l = TcpListener::bind("127.0.0.1:0")?;
    let addr = l.local_addr()?;
    let link = perfect_link(Carriage::Stream, delay_ms);
    let lk = link.clone();
    std::thread::spawn(move || tcp::serve(lk, l, forward, Framing::Zenoh));
    Ok((link, addr))
}

/// A 2-byte-length frame of `size` bytes in all, first payload byte non-zero.
fn tcp_frame(size: usize) -> Vec<u8> {
    let len = size.saturating_sub(2).max(1);
    let mut f = (len as u16).to_le_bytes().to_vec();
    f.extend(std::iter::repeat_n(0x5a, len));
    f
}

fn tcp_rtts(s: &mut TcpStream, frame: &[u8], n: usize) -> Result<Vec<f64>> {
    let mut back = vec![0u8; frame.len()];
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        s.write_all(frame)?;
        s.read_exact(&mut back)?;
        out.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(out)
}

// ---- UDP ----

fn udp_echo() -> Result<SocketAddr> {
    let s = UdpSocket::bind("127.0.0.1:0")?;
    let addr = s.local_addr()?;
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        while let Ok((n, from)) = s.recv_from(&mut buf) {
            let _ = s.send_to(&buf[..n], from);
        }
    });
    Ok(addr)
}

fn udp_relay(forward: SocketAddr, delay_ms: f64) -> Result<(Arc<Link>, SocketAddr)> {
    let s = UdpSocket::bind("127.0.0.1:0")?;
    let addr = s.local_addr()?;
    let link = perfect_link(Carriage::Datagram, delay_ms);
    let lk = link.clone();
    std::thread::spawn(move || udp::serve(lk, s, forward));
    Ok((link, addr))
}

fn udp_rtts(s: &UdpSocket, size: usize, n: usize) -> Result<Vec<f64>> {
    let ping = vec![0x5au8; size];
    let mut back = vec![0u8; 65_536];
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        s.send(&ping)?;
        s.recv(&mut back)
            .context("no echo within 2 s (a datagram lost on loopback?)")?;
        out.push(t.elapsed().as_secs_f64() * 1e6);
    }
    Ok(out)
}

// ---- Report ----

#[derive(Debug, serde::Serialize)]
struct Overhead {
    direct_rtt_us: Q,
    relay_rtt_us: Q,
    /// (relay - direct) / 2 at the same quantile, microseconds.
    added_one_way_us: [f64; 3],
    /// Inside the relay, from a chunk cut out of what was read to its write returned
    /// (the relay's own histogram, both directions): p50, p90, p99, microseconds.
    in_relay_us: [f64; 3],
}

fn overhead(direct: Vec<f64>, relay: Vec<f64>, link: &Link) -> Overhead {
    let (d, r) = (q(direct), q(relay));
    let rep = link.report();
    let in_relay = |p: &str| {
        (rep["up"]["delay_ms"][p].as_f64().unwrap_or(0.0)
            + rep["down"]["delay_ms"][p].as_f64().unwrap_or(0.0))
            / 2.0
            * 1e3
    };
    Overhead {
        in_relay_us: [in_relay("p50"), in_relay("p90"), in_relay("p99")],
        direct_rtt_us: d,
        relay_rtt_us: r,
        added_one_way_us: [
            (r.p50 - d.p50) / 2.0,
            (r.p90 - d.p90) / 2.0,
            (r.p99 - d.p99) / 2.0,
        ],
    }
}

fn print_overhead(name: &str, o: &Overhead) {
    let row = |route: &str, x: &Q| {
        println!(
            "  {route:7} RTT us: p50 {:8.1}  p90 {:8.1}  p99 {:8.1}  max {:9.1}  (n {})",
            x.p50, x.p90, x.p99, x.max, x.n
        );
    };
    println!("{name}:");
    row("direct", &o.direct_rtt_us);
    row("relay", &o.relay_rtt_us);
    println!(
        "  added one way (relay - direct) / 2, us: p50 {:.1}  p90 {:.1}  p99 {:.1}",
        o.added_one_way_us[0], o.added_one_way_us[1], o.added_one_way_us[2]
    );
    println!(
        "  relay's own arrival-to-written time (its write includes loopback delivery), us: p50 {:.1}  p90 {:.1}  p99 {:.1}",
        o.in_relay_us[0], o.in_relay_us[1], o.in_relay_us[2]
    );
}

/// One-way lateness (received - sent - delay), microseconds, through a relay with `delay_ms`.
fn udp_lateness(delay_ms: f64, n: usize) -> Result<Q> {
    let sink = UdpSocket::bind("127.0.0.1:0")?;
    let (link, relay) = udp_relay(sink.local_addr()?, delay_ms)?;
    let c = UdpSocket::bind("127.0.0.1:0")?;
    c.connect(relay)?;
    sink.set_read_timeout(Some(Duration::from_secs(2)))?;
    let t0 = Instant::now();
    let rx = std::thread::spawn(move || {
        let mut buf = [0u8; 64];
        let mut late = Vec::new();
        while let Ok(len) = sink.recv(&mut buf) {
            if len < 8 {
                continue;
            }
            let sent = f64::from_le_bytes(buf[..8].try_into().unwrap_or_default());
            late.push((t0.elapsed().as_secs_f64() - sent) * 1e6 - delay_ms * 1e3);
            if late.len() == n {
                break;
            }
        }
        late
    });
    for i in 0..n {
        let due = t0 + Duration::from_millis(i as u64);
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        let mut p = t0.elapsed().as_secs_f64().to_le_bytes().to_vec();
        p.resize(100, 0x5a);
        c.send(&p)?;
    }
    let late = rx.join().unwrap_or_default();
    link.stop();
    anyhow::ensure!(
        !late.is_empty(),
        "nothing came through the delayed UDP relay"
    );
    Ok(q(late))
}

fn tcp_lateness(delay_ms: f64, n: usize) -> Result<Q> {
    let sink = TcpListener::bind("127.0.0.1:0")?;
    let (link, relay) = tcp_relay(sink.local_addr()?, delay_ms)?;
    let mut c = TcpStream::connect(relay)?;
    c.set_nodelay(true)?;
    let (mut s, _) = sink.accept()?;
    s.set_read_timeout(Some(Duration::from_secs(2)))?;
    let t0 = Instant::now();
    let rx = std::thread::spawn(move || {
        let mut f = [0u8; 100];
        let mut late = Vec::new();
        while late.len() < n && s.read_exact(&mut f).is_ok() {
            let sent = f64::from_le_bytes(f[3..11].try_into().unwrap_or_default());
            late.push((t0.elapsed().as_secs_f64() - sent) * 1e6 - delay_ms * 1e3);
        }
        late
    });
    for i in 0..n {
        let due = t0 + Duration::from_millis(i as u64);
        if let Some(w) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(w);
        }
        let mut f = tcp_frame(100);
        f[3..11].copy_from_slice(&t0.elapsed().as_secs_f64().to_le_bytes());
        c.write_all(&f)?;
    }
    let late = rx.join().unwrap_or_default();
    link.stop();
    anyhow::ensure!(
        !late.is_empty(),
        "nothing came through the delayed TCP relay"
    );
    Ok(q(late))
}

fn main() -> Result<()> {
    let a = Args::parse();
    anyhow::ensure!(
        (3..=65_000).contains(&a.size),
        "--size {}: 3..=65000",
        a.size
    );
    anyhow::ensure!(
        a.blocks > 0 && a.per_block > 0,
        "--blocks and --per-block > 0"
    );

    // TCP.
    let echo = tcp_echo()?;
    let (tcp_link, relay) = tcp_relay(echo, 0.0)?;
    let mut direct = TcpStream::connect(echo)?;
    let mut relayed = TcpStream::connect(relay)?;
    for s in [&direct, &relayed] {
        s.set_nodelay(true)?;
        s.set_read_timeout(Some(Duration::from_secs(2)))?;
    }
    let frame = tcp_frame(a.size);
    tcp_rtts(&mut direct, &frame, 200)?; // warm-up
    tcp_rtts(&mut relayed, &frame, 200)?;
    let (mut d, mut r) = (Vec::new(), Vec::new());
    for _ in 0..a.blocks {
        d.extend(tcp_rtts(&mut direct, &frame, a.per_block)?);
        r.extend(tcp_rtts(&mut relayed, &frame, a.per_block)?);
    }
    let tcp_o = overhead(d, r, &tcp_link);
    tcp_link.stop();

    // UDP.
    let echo = udp_echo()?;
    let (udp_link, relay) = udp_relay(echo, 0.0)?;
    let direct = UdpSocket::bind("127.0.0.1:0")?;
    direct.connect(echo)?;
    let relayed = UdpSocket::bind("127.0.0.1:0")?;
    relayed.connect(relay)?;
    for s in [&direct, &relayed] {
        s.set_read_timeout(Some(Duration::from_secs(2)))?;
    }
    udp_rtts(&direct, a.size, 200)?;
    udp_rtts(&relayed, a.size, 200)?;
    let (mut d, mut r) = (Vec::new(), Vec::new());
    for _ in 0..a.blocks {
        d.extend(udp_rtts(&direct, a.size, a.per_block)?);
        r.extend(udp_rtts(&relayed, a.size, a.per_block)?);
    }
    let udp_o = overhead(d, r, &udp_link);
    udp_link.stop();

    println!(
        "teleop-relay-bench: {} B packets, {} alternating blocks of {} round trips per route",
        a.size, a.blocks, a.per_block
    );
    print_overhead("TCP (2-byte-length frames)", &tcp_o);
    print_overhead("UDP", &udp_o);

    let timing = if a.timing_delay_ms > 0.0 {
        let u = udp_lateness(a.timing_delay_ms, a.timing_packets)?;
        let t = tcp_lateness(a.timing_delay_ms, a.timing_packets)?;
        println!(
            "timing error with a {} ms delay, one way, 1 packet/ms (received - sent - delay):",
            a.timing_delay_ms
        );
        for (name, x) in [("UDP", &u), ("TCP", &t)] {
            println!(
                "  {name}: late by p50 {:.1} us  p90 {:.1} us  p99 {:.1} us  max {:.1} us  (n {})",
                x.p50, x.p90, x.p99, x.max, x.n
            );
        }
        Some((u, t))
    } else {
        None
    };

    if let Some(path) = &a.json {
        let j = serde_json::json!({
            "size_b": a.size,
            "blocks": a.blocks,
            "per_block": a.per_block,
            "tcp": tcp_o,
            "udp": udp_o,
            "timing_error_us": timing.map(|(u, t)| serde_json::json!({
                "delay_ms": a.timing_delay_ms, "udp": u, "tcp": t,
            })),
        });
        std::fs::write(path, serde_json::to_string_pretty(&j)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
