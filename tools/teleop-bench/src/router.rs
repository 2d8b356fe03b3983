//! `teleop-bench router`: a Zenoh router process, for stations in client mode (both
//! `--mode client --connect` to it) on a lab with a third host, or on one of the two; and for
//! the bench's `router` variant, which measures what the extra hop costs.
//!
//! There is no `zenohd` in this project (it is not built here): this is a zenoh session in
//! router mode with the stations' network settings (`station_runtime::net::NetArgs`:
//! multicast scouting off, the link-recovery timings of `--link-rtt-ms`, the LowLatency
//! transport unless `--transport default`), which routes whatever its clients publish and
//! nothing else: no plugins, no storage, no admin space.
//!
//! ```sh
//! teleop-bench router --listen tcp/0.0.0.0:7447
//! slave-station  --mode client --connect tcp/ROUTER_IP:7447
//! master-station --mode client --connect tcp/ROUTER_IP:7447
//! ```

use std::str::FromStr;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use station_runtime::net::{Mode, NetArgs, Transport};
use station_runtime::rt::StopFlag;
use station_runtime::station::stop_on_signals;
use zenoh::config::EndPoint;

/// The router's flags (`teleop-bench router --help`).
#[derive(Debug, Clone, Args)]
pub struct RouterArgs {
    /// Endpoint to listen on, `tcp/HOST:PORT` or `udp/HOST:PORT` with an explicit port
    /// (repeatable), e.g. `tcp/0.0.0.0:7447` for every interface.
    #[arg(long, value_name = "ENDPOINT", required = true)]
    pub listen: Vec<String>,
    /// Zenoh unicast transport; the stations' default is low-latency, and a link uses it only
    /// when both its ends ask for it.
    #[arg(long, value_enum, default_value = "low-latency")]
    pub transport: Transport,
    /// The longest round trip a client's link is expected to have, ms [default: 25], as the
    /// stations' own `--link-rtt-ms` (zenoh's lease and open and accept timeouts follow it).
    #[arg(long, value_name = "MS")]
    pub link_rtt_ms: Option<u32>,
    /// Any other zenoh config change as `KEY:VALUE` (VALUE in JSON5; repeatable).
    #[arg(long, value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
}

/// The plaintext protocols this build of zenoh has (the workspace's `transport_tcp`,
/// `transport_udp`; its `transport_quic` needs the certificates of a secure profile, which this
/// bench router does not take).
const PROTOCOLS: [&str; 2] = ["tcp", "udp"];

/// Checks one `--listen` endpoint: zenoh's syntax, a protocol this build has, and an explicit
/// port (a router's clients must know it, and zenoh's stable API does not say which port the
/// system picked for 0).
pub fn check_endpoint(text: &str) -> Result<EndPoint> {
    let endpoint = EndPoint::from_str(text)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("--listen {text}: not a zenoh endpoint"))?;
    let protocol = endpoint.protocol().as_str().to_owned();
    if !PROTOCOLS.contains(&protocol.as_str()) {
        bail!(
            "--listen {text}: protocol `{protocol}` is not built in (use {})",
            PROTOCOLS.join(" or ")
        );
    }
    let address = endpoint.address().as_str().to_owned();
    let Some((host, port)) = address.rsplit_once(':') else {
        bail!("--listen {text}: expected {protocol}/HOST:PORT");
    };
    if host.is_empty() {
        bail!("--listen {text}: no host (e.g. {protocol}/0.0.0.0:{port} for every interface)");
    }
    match port.parse::<u16>() {
        Ok(0) => bail!("--listen {text}: give an explicit port (its clients must know it)"),
        Ok(_) => {}
        Err(_) => bail!("--listen {text}: `{port}` is not a port number"),
    }
    Ok(endpoint)
}

impl RouterArgs {
    /// The session's network settings: router mode, the endpoints, the stations' defaults.
    pub fn net(&self) -> NetArgs {
        NetArgs {
            mode: Some(Mode::Router),
            listen: self.listen.clone(),
            transport: Some(self.transport),
            link_rtt_ms: self.link_rtt_ms,
            cfg: self.cfg.clone(),
            ..NetArgs::default()
        }
    }
}

/// Runs the router until SIGINT/SIGTERM or `--duration`. Its first line on stdout, once every
/// endpoint is bound, is `listening on ENDPOINT [ENDPOINT...] (...)`.
pub async fn router(a: RouterArgs) -> Result<()> {
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    for e in &a.listen {
        check_endpoint(e)?;
    }
    let stop = StopFlag::new();
    stop_on_signals(stop.clone()).context("installing signal handlers")?;
    let net = a.net();
    // Zenoh binds every listener before `open` returns, and fails if one cannot be bound.
    let session = net
        .open()
        .await
        .with_context(|| format!("starting the router on {}", a.listen.join(", ")))?;
    println!(
        "listening on {} (zenoh router {}, transport {}, multicast scouting off)",
        a.listen.join(" "),
        session.zid(),
        a.transport.as_str()
    );
    let t0 = Instant::now();
    let limit = a.duration.map(Duration::from_secs_f64);
    while !stop.is_stopped() && limit.is_none_or(|l| t0.elapsed() < l) {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let _ = session.close().await;
    println!("stopped after {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_before_anything_starts() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/0.0.0.0:7447",
            "udp/10.0.0.7:7447",
            "tcp/[::]:7447",
            "tcp/localhost:7447",
        ] {
            assert!(check_endpoint(ok).is_ok(), "{ok}");
        }
        for (bad, why) in [
            ("127.0.0.1:7447", "not a zenoh endpoint"),
            ("tls/127.0.0.1:7447", "not built in"),
            ("tcp/127.0.0.1", "HOST:PORT"),
            ("tcp/:7447", "no host"),
            ("tcp/127.0.0.1:0", "explicit port"),
            ("tcp/127.0.0.1:http", "not a port number"),
            ("tcp/127.0.0.1:70000", "not a port number"),
        ] {
            let e = format!("{:#}", check_endpoint(bad).expect_err(bad));
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn the_router_session_is_a_router_without_multicast_scouting() {
        let a = RouterArgs {
            listen: vec!["tcp/127.0.0.1:7447".into()],
            transport: Transport::LowLatency,
            link_rtt_ms: Some(700),
            cfg: vec![],
            duration: None,
        };
        let c = a.net().zenoh_config().expect("config");
        let get = |k: &str| c.get_json(k).expect(k);
        assert_eq!(get("mode"), "\"router\"");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert!(get("listen/endpoints").contains("tcp/127.0.0.1:7447"));
        assert_eq!(get("transport/unicast/lowlatency"), "true");
        assert_eq!(get("transport/link/tx/lease"), "1400");
    }
}
