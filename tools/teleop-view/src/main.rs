//! `teleop-view --rig NAME --connect ENDPOINT --http 127.0.0.1:8080`: the live view of a rig
//! (see the crate's README).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use protocol::keys::{self, Rig};
use station_runtime::net::{NetArgs, Transport};
use station_runtime::station::{init_tracing, station_tokio_runtime};
use teleop_view::model::{Model, Scene};
use teleop_view::server::{AppState, router, scene_json};
use tokio::sync::watch;

/// Live view of a teleoperation rig in a browser.
#[derive(Debug, Parser)]
#[command(
    version,
    about = "Live view of a teleoperation rig in a browser: subscribes to the rig's keys over \
             Zenoh and serves a page with a WebSocket feed."
)]
struct Cli {
    /// Rig name: the `<rig>` of `teleop/<rig>/...`.
    #[arg(long, default_value = keys::DEFAULT_RIG)]
    rig: String,
    /// Where to serve the page (open `http://ADDR/` in a browser; `?participant` shows only the
    /// path and the slave's position).
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Frames per second sent to each page (1-120).
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    #[command(flatten)]
    net: NetArgs,
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    let rig = Rig::new(&cli.rig).with_context(|| format!("invalid rig name {:?}", cli.rig))?;
    if !(1..=120).contains(&cli.fps) {
        bail!("--fps must be 1 to 120, got {}", cli.fps);
    }
    if let Some(d) = cli.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    cli.net
        .zenoh_config()
        .context("invalid network configuration")?;
    let runtime = station_tokio_runtime().context("starting the tokio runtime")?;
    runtime.block_on(run(cli, rig))
}

async fn run(cli: Cli, rig: Rig) -> Result<()> {
    let listener = tokio::net::TcpListener::bind(cli.http)
        .await
        .with_context(|| format!("binding {} for the page (--http)", cli.http))?;
    let addr = listener.local_addr().context("the page's address")?;
    // The stations' LowLatency transport by default, as `teleop-ctl watch` (a session on
    // zenoh's default transport beside them stopped receiving on a loaded host).
    let session = cli
        .net
        .with_default_transport(Transport::LowLatency)
        .open()
        .await
        .context("opening the zenoh session")?;
    let all = format!("{}/{}/**", keys::ROOT, rig.as_str());
    let subscriber = session
        .declare_subscriber(all.clone())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {all}"))?;

    let start = Instant::now();
    let model = Arc::new(Mutex::new(Model::new(rig.clone())));
    let scene = Arc::new(scene_json(&Scene::new(&rig)).context("the scene")?);
    let (tx, rx) = watch::channel(Arc::new(String::new()));

    let ingest = {
        let model = Arc::clone(&model);
        tokio::spawn(async move {
            while let Ok(sample) = subscriber.recv_async().await {
                let payload = sample.payload().to_bytes();
                let t_s = start.elapsed().as_secs_f64();
                let mut m = model.lock().unwrap_or_else(PoisonError::into_inner);
                // A refused payload is counted in the model and shown on the page.
                let _ = m.ingest(sample.key_expr().as_str(), &payload, t_s);
            }
        })
    };
    let ticker = {
        let model = Arc::clone(&model);
        let period = Duration::from_secs_f64(1.0 / f64::from(cli.fps));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tick.tick().await;
                let frame = {
                    let mut m = model.lock().unwrap_or_else(PoisonError::into_inner);
                    m.frame(start.elapsed().as_secs_f64())
                };
                match serde_json::to_string(&frame) {
                    Ok(text) => {
                        if tx.send(Arc::new(text)).is_err() {
                            break;
                        }
                    }
                    Err(e) => tracing::warn!("a frame did not serialise: {e}"),
                }
            }
        })
    };

    println!(
        "teleop-view: rig {} on http://{addr}/ (participant view: http://{addr}/?participant), \
         subscribed to {all}",
        rig.as_str()
    );
    let app = router(AppState { scene, frames: rx });
    let until = cli.duration.map(Duration::from_secs_f64);
    // Ending the ticker drops the frames' sender, which ends every WebSocket feed, so the
    // graceful shutdown does not wait for the browsers to hang up.
    let ticker_stop = ticker.abort_handle();
    let stop = async move {
        let end = async {
            match until {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending().await,
            }
        };
        let mut term =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        let term = async {
            match term.as_mut() {
                Some(t) => {
                    t.recv().await;
                }
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            () = end => {}
            () = term => {}
            _ = tokio::signal::ctrl_c() => {}
        }
        ticker_stop.abort();
    };
    axum::serve(listener, app)
        .with_graceful_shutdown(stop)
        .await
        .context("serving the page")?;
    ingest.abort();
    ticker.abort();
    let _ = session.close().await;
    Ok(())
}
