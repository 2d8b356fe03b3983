//! `teleop-relay`: puts a chosen impairment on the link between two zenoh peers.

use std::io::Write;
use std::net::{TcpListener, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use teleop_relay::endpoint::{Endpoint, Forward, Protocol};
use teleop_relay::link::{Link, kind_name, which_name};
use teleop_relay::model::{Carriage, Distribution, Impairment};
use teleop_relay::profile::{OutageKind, PRESETS, Profile, Settings, Which, validate_impairment};
use teleop_relay::tcp::Framing;
use teleop_relay::{control, tcp, udp};

/// Impairment relay: forwards a zenoh link (TCP, TLS, UDP or QUIC) between two stations and puts a
/// seeded delay, jitter, loss, rate limit or outage on each direction.
///
/// Point the dialling station at --listen; the relay dials --forward for each client. "up" is
/// the direction toward --forward, "down" the way back. Flags override the profile's [link]
/// (both directions). Example: the master dials the relay, the relay dials the slave:
///
///   teleop-relay --listen tcp/127.0.0.1:7448 --forward tcp/127.0.0.1:7447 --delay-ms 50
///   slave-station --listen tcp/127.0.0.1:7447;  master-station --connect tcp/127.0.0.1:7448
#[derive(Debug, Parser)]
#[command(version, verbatim_doc_comment, allow_negative_numbers = true)]
struct Cli {
    /// Endpoint to accept clients on: tcp/HOST:PORT, tls/HOST:PORT, udp/HOST:PORT or
    /// quic/HOST:PORT.
    #[arg(long, value_name = "ENDPOINT", required_unless_present_any = ["list_presets", "show_profile"])]
    listen: Option<String>,
    /// Endpoint to forward each client to (the same protocol as --listen).
    #[arg(long, value_name = "ENDPOINT", required_unless_present_any = ["list_presets", "show_profile"])]
    forward: Option<String>,
    /// Seed of every random draw: the same seed and traffic give the same impairments
    /// [default: the profile's seed, else 1].
    #[arg(long)]
    seed: Option<u64>,
    /// Profile file (TOML): both directions, outages and changes over time.
    #[arg(long, value_name = "FILE.toml", conflicts_with = "preset")]
    profile: Option<PathBuf>,
    /// A shipped profile: wifi, campus, cellular, congested, satellite, intercontinental.
    #[arg(long, value_name = "NAME")]
    preset: Option<String>,
    /// Fixed one-way delay, ms (both directions).
    #[arg(long, value_name = "MS")]
    delay_ms: Option<f64>,
    /// Jitter, ms (uniform: +-J; normal and pareto: standard deviation J).
    #[arg(long, value_name = "MS")]
    jitter_ms: Option<f64>,
    /// Shape of the jitter.
    #[arg(long, value_enum)]
    jitter_distribution: Option<JitterArg>,
    /// Random loss probability per batch (over TCP: a stall until the retransmission instead).
    #[arg(long, value_name = "P")]
    loss: Option<f64>,
    /// Rate limit, Mbit/s (a token bucket of 16 kB before a 256 kB queue).
    #[arg(long, value_name = "MBIT_S")]
    rate_mbit_s: Option<f64>,
    /// Cut the link this many seconds after the start (needs --cut-for-s).
    #[arg(long, value_name = "S", requires = "cut_for_s")]
    cut_at_s: Option<f64>,
    /// Length of the cut, s.
    #[arg(long, value_name = "S", requires = "cut_at_s")]
    cut_for_s: Option<f64>,
    /// Direction(s) of the cut.
    #[arg(long, value_enum, default_value = "both")]
    cut_direction: WhichArg,
    /// What the cut does: partition (silent, sockets stay up) or reset (connections closed).
    #[arg(long, value_enum, default_value = "partition")]
    cut_kind: KindArg,
    /// Control channel: listen for line commands (cut, heal, set, preset, stats) on this
    /// address, e.g. 127.0.0.1:7500.
    #[arg(long, value_name = "HOST:PORT")]
    control: Option<String>,
    /// How a TCP stream is cut into batches [default: tls records for tls/, zenoh's length
    /// prefix for tcp/].
    #[arg(long, value_enum)]
    framing: Option<FramingArg>,
    /// Write counters, events and the profile as JSON here at exit.
    #[arg(long, value_name = "FILE.json")]
    summary: Option<PathBuf>,
    /// Stop after this many seconds (default: on SIGINT/SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Print the shipped presets and exit.
    #[arg(long)]
    list_presets: bool,
    /// Print the profile in force (after the flags) as JSON and exit.
    #[arg(long)]
    show_profile: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum JitterArg {
    Uniform,
    Normal,
    Pareto,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum WhichArg {
    Up,
    Down,
    Both,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum KindArg {
    Partition,
    Reset,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum FramingArg {
    Zenoh,
    Tls,
    Raw,
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("teleop-relay: {e:#}");
        std::process::exit(1);
    }
}

/// The profile from the file or preset, with the flags on top.
fn profile(cli: &Cli) -> Result<Profile> {
    let mut p = match (&cli.profile, &cli.preset) {
        (Some(path), _) => Profile::from_file(path)?,
        (None, Some(name)) => Profile::preset(name)?,
        (None, None) => Profile::default(),
    };
    let flags = Settings {
        delay_ms: cli.delay_ms,
        jitter_ms: cli.jitter_ms,
        jitter_distribution: cli.jitter_distribution.map(|j| match j {
            JitterArg::Uniform => Distribution::Uniform,
            JitterArg::Normal => Distribution::Normal,
            JitterArg::Pareto => Distribution::Pareto,
        }),
        loss: cli.loss,
        ..Settings::default()
    };
    let mut flags = flags;
    // Each flag on its own first, so that an error names the flag (not `up.delay_ms`).
    for (flag, value, one) in [
        (
            "--delay-ms",
            cli.delay_ms,
            Settings {
                delay_ms: cli.delay_ms,
                ..Settings::default()
            },
        ),
        (
            "--jitter-ms",
            cli.jitter_ms,
            Settings {
                jitter_ms: cli.jitter_ms,
                ..Settings::default()
            },
        ),
        (
            "--loss",
            cli.loss,
            Settings {
                loss: cli.loss,
                ..Settings::default()
            },
        ),
    ] {
        if let Some(v) = value {
            let mut probe = Impairment::default();
            one.apply_to(&mut probe);
            validate_impairment(&probe, "link").with_context(|| format!("{flag} {v}"))?;
        }
    }
    if let Some(m) = cli.rate_mbit_s {
        if !(m.is_finite() && (0.0..=100_000.0).contains(&m)) {
            bail!("--rate-mbit-s {m}: Mbit/s in [0, 100000] (0: no limit)");
        }
    }
    if let Some(m) = cli.rate_mbit_s {
        let current = p.start[0].clone();
        flags
            .set("rate.mbit_s", &m.to_string(), &current)
            .context("--rate-mbit-s")?;
    }
    for imp in &mut p.start {
        flags.apply_to(imp);
    }
    if let (Some(at_s), Some(for_s)) = (cli.cut_at_s, cli.cut_for_s) {
        p.outages.push(teleop_relay::profile::Outage {
            at_s,
            for_s,
            direction: match cli.cut_direction {
                WhichArg::Up => Which::Up,
                WhichArg::Down => Which::Down,
                WhichArg::Both => Which::Both,
            },
            kind: match cli.cut_kind {
                KindArg::Partition => OutageKind::Partition,
                KindArg::Reset => OutageKind::Reset,
            },
        });
        p.outages.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    }
    p.validate().context("the flags")?;
    // The flags on a perfect link: say what they made of it, not "a perfect link".
    if cli.profile.is_none() && cli.preset.is_none() {
        let mut made = Vec::new();
        if let Some(d) = cli.delay_ms {
            made.push(format!("delay {d} ms"));
        }
        if let Some(j) = cli.jitter_ms {
            made.push(format!("jitter {j} ms"));
        }
        if let Some(l) = cli.loss {
            made.push(format!("loss {} %", l * 100.0));
        }
        if let Some(m) = cli.rate_mbit_s {
            made.push(format!("rate {m} Mbit/s"));
        }
        if let (Some(at), Some(len)) = (cli.cut_at_s, cli.cut_for_s) {
            made.push(format!("a cut at {at} s for {len} s"));
        }
        if !made.is_empty() {
            p.description = format!("from the flags: {}", made.join(", "));
        }
    }
    if let Some(seed) = cli.seed {
        p.seed = Some(seed);
    }
    Ok(p)
}

fn run(cli: Cli) -> Result<()> {
    if cli.list_presets {
        for (name, _) in PRESETS {
            let p = Profile::preset(name)?;
            println!("{name:18} {}", p.description);
        }
        return Ok(());
    }
    if let Some(d) = cli.duration {
        if !(d.is_finite() && d > 0.0 && d <= teleop_relay::link::FAR_S) {
            bail!("--duration {d}: seconds in (0, 1e9]");
        }
    }
    let profile = profile(&cli)?;
    if cli.show_profile {
        println!("{}", serde_json::to_string_pretty(&profile)?);
        return Ok(());
    }
    let (Some(listen), Some(forward)) = (&cli.listen, &cli.forward) else {
        bail!("--listen and --forward are required");
    };
    let listen = Endpoint::parse(listen).context("--listen")?;
    let forward = Endpoint::parse(forward).context("--forward")?;
    if listen.protocol.is_datagram() != forward.protocol.is_datagram() {
        bail!(
            "--listen is {} but --forward is {}: the relay forwards a link as it is",
            listen.protocol_name(),
            forward.protocol_name()
        );
    }
    let forward_addr = forward.resolve().context("--forward")?;
    let listen_addr = listen.resolve().context("--listen")?;
    let seed = profile.seed.unwrap_or(1);
    let carriage = if listen.protocol.is_datagram() {
        Carriage::Datagram
    } else {
        Carriage::Stream
    };
    if carriage == Carriage::Stream
        && profile
            .start
            .iter()
            .any(|i| i.duplicate > 0.0 || i.reorder > 0.0)
    {
        tracing::warn!(
            "duplicate and reorder apply to UDP and QUIC only: a TCP stream is relayed in order, once"
        );
    }
    let framing = match (cli.framing, listen.protocol) {
        (Some(FramingArg::Zenoh), _) => Framing::Zenoh,
        (Some(FramingArg::Tls), _) => Framing::Tls,
        (Some(FramingArg::Raw), _) => Framing::Raw,
        (None, Protocol::Tls) => Framing::Tls,
        (None, _) => Framing::Zenoh,
    };
    let link = Link::new(carriage, profile.start.clone(), seed);

    let bound = match carriage {
        Carriage::Stream => {
            let l = TcpListener::bind(listen_addr)
                .with_context(|| format!("--listen: binding tcp/{listen_addr}"))?;
            let bound = l.local_addr()?;
            let (lk, fw) = (link.clone(), Forward::named(&forward, forward_addr));
            std::thread::spawn(move || {
                if let Err(e) = tcp::serve(lk, l, fw, framing) {
                    tracing::error!("the TCP relay stopped: {e}");
                }
            });
            bound
        }
        Carriage::Datagram => {
            let s = UdpSocket::bind(listen_addr)
                .with_context(|| format!("--listen: binding udp/{listen_addr}"))?;
            let bound = s.local_addr()?;
            let (lk, fw) = (link.clone(), Forward::named(&forward, forward_addr));
            std::thread::spawn(move || {
                if let Err(e) = udp::serve(lk, s, fw) {
                    tracing::error!("the UDP relay stopped: {e}");
                }
            });
            bound
        }
    };
    let control_addr = match &cli.control {
        Some(addr) => {
            let l =
                TcpListener::bind(addr).with_context(|| format!("--control: binding {addr}"))?;
            let a = l.local_addr()?;
            let lk = link.clone();
            std::thread::spawn(move || control::serve(lk, l));
            Some(a)
        }
        None => None,
    };
    {
        let (lk, p) = (link.clone(), profile.clone());
        std::thread::spawn(move || control::play_timeline(&lk, &p));
    }
    println!(
        "teleop-relay: {}/{bound} -> {}/{forward_addr}, seed {seed}{}{}",
        listen.protocol_name(),
        forward.protocol_name(),
        if profile.description.is_empty() {
            String::new()
        } else {
            format!("; {}", profile.description)
        },
        control_addr
            .map(|a| format!("; control on {a}"))
            .unwrap_or_default()
    );
    for o in &profile.outages {
        tracing::info!(
            "scheduled: {} {} at t={} s for {} s",
            kind_name(o.kind),
            which_name(o.direction),
            o.at_s,
            o.for_s
        );
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing signal handlers")?;
    }
    let t0 = Instant::now();
    let deadline = cli.duration.map(Duration::from_secs_f64);
    while !stop.load(Ordering::Relaxed) && deadline.is_none_or(|d| t0.elapsed() < d) {
        std::thread::sleep(Duration::from_millis(20));
    }
    link.stop();
    let report = link.report();
    if let Some(path) = &cli.summary {
        let summary = serde_json::json!({
            "relay": {
                "version": env!("CARGO_PKG_VERSION"),
                "listen": format!("{}/{bound}", listen.protocol_name()),
                "forward": format!("{}/{forward_addr}", forward.protocol_name()),
                "framing": format!("{framing:?}").to_lowercase(),
                "seed": seed,
                "duration_s": t0.elapsed().as_secs_f64(),
            },
            "profile": profile,
            "in_force_at_end": link.impairments(),
            "directions": report,
            "events": link.events(),
        });
        let text = serde_json::to_string_pretty(&summary)? + "\n";
        std::fs::write(path, text)
            .with_context(|| format!("--summary: writing {}", path.display()))?;
    }
    let d = |name: &str| {
        let r = &report[name];
        format!(
            "{name}: {} in, {} out, {} lost, {} dropped by outages, delay p50 {:.2} ms p99 {:.2} ms",
            r["chunks_in"],
            r["chunks_out"],
            r["lost_random"].as_u64().unwrap_or(0) + r["lost_burst"].as_u64().unwrap_or(0),
            r["dropped_outage"],
            r["delay_ms"]["p50"].as_f64().unwrap_or(0.0),
            r["delay_ms"]["p99"].as_f64().unwrap_or(0.0),
        )
    };
    // (stdout may be gone by now, e.g. `| head -1`: the summary is written, exit cleanly)
    let _ = writeln!(
        std::io::stdout(),
        "teleop-relay: done after {:.1} s; {}; {}",
        t0.elapsed().as_secs_f64(),
        d("up"),
        d("down")
    );
    Ok(())
}
