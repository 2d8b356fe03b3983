//! `teleop-ros-bridge --rig NAME --connect SLAVE --connect MASTER --connect ROUTER`: the rig's
//! traffic as ROS 2 topics for rmw_zenoh (see the crate's README).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use clap::Parser;
use protocol::keys::{self, Rig};
use station_runtime::net::{NetArgs, Transport};
use station_runtime::station::init_tracing;
use teleop_ros_bridge::bridge::{
    Bridge, DEFAULT_FRAME_ID, DEFAULT_TOPIC_PREFIX, Output, RosTopic, Topics,
};
use teleop_ros_bridge::rmw::{self, Attachment, NodeInfo, Qos};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

/// Republishes a teleoperation rig's Zenoh traffic as ROS 2 topics for rmw_zenoh (ROS 2
/// Jazzy).
#[derive(Debug, Parser)]
#[command(
    version,
    about = "Republishes a teleoperation rig's Zenoh traffic as ROS 2 topics for rmw_zenoh \
             (ROS 2 Jazzy): the slave's joint states, end-effector pose and state, the \
             master's setpoint and state, the master device's joint states.",
    after_help = "Dial both stations (peers do not forward each other's traffic) and the ROS \
                  side's Zenoh router (rmw_zenohd, tcp/127.0.0.1:7447 by default), e.g.\n  \
                  teleop-ros-bridge --connect tcp/127.0.0.1:7450 --connect tcp/127.0.0.1:7451 \
                  --connect tcp/127.0.0.1:7447\nthen `ros2 topic list` on the ROS side shows \
                  /teleop/slave/joint_states and the others."
)]
struct Cli {
    /// Rig name: the `<rig>` of `teleop/<rig>/...`.
    #[arg(long, default_value = keys::DEFAULT_RIG)]
    rig: String,
    /// ROS domain id [default: $ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "ID")]
    domain_id: Option<u32>,
    /// Prefix of the ROS topics (an absolute ROS name, or `/`).
    #[arg(long, value_name = "NAME", default_value = DEFAULT_TOPIC_PREFIX)]
    topic_prefix: String,
    /// The bridge's ROS node name.
    #[arg(long, value_name = "NAME", default_value = "teleop_ros_bridge")]
    node_name: String,
    /// The node's ROS namespace.
    #[arg(long, value_name = "NS", default_value = "/")]
    node_namespace: String,
    /// `frame_id` of every message's header.
    #[arg(long, value_name = "FRAME", default_value = DEFAULT_FRAME_ID)]
    frame_id: String,
    /// Publish as best-effort instead of reliable (the QoS the graph shows).
    #[arg(long)]
    best_effort: bool,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Write the golden vectors for tests/python (DIR/golden.json) and exit, without a
    /// network.
    #[arg(long, value_name = "DIR")]
    dump_golden: Option<PathBuf>,
    #[command(flatten)]
    net: NetArgs,
}

fn main() -> Result<()> {
    init_tracing();
    let cli = Cli::parse();
    if let Some(dir) = &cli.dump_golden {
        let path = teleop_ros_bridge::golden::write(dir).context("writing the golden vectors")?;
        println!("teleop-ros-bridge: wrote {}", path.display());
        return Ok(());
    }
    let rig = Rig::new(&cli.rig).with_context(|| format!("invalid rig name {:?}", cli.rig))?;
    let topics = Topics::new(&cli.topic_prefix).context("invalid --topic-prefix")?;
    rmw::check_name("node name", &cli.node_name, false).context("invalid --node-name")?;
    rmw::check_name("namespace", &cli.node_namespace, true).context("invalid --node-namespace")?;
    if cli.frame_id.contains('\0') {
        bail!("--frame-id must not contain a NUL character");
    }
    if let Some(d) = cli.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, got {d}");
        }
    }
    let domain_id = match cli.domain_id {
        Some(id) => id,
        None => match std::env::var("ROS_DOMAIN_ID") {
            Ok(v) if !v.trim().is_empty() => v
                .trim()
                .parse()
                .with_context(|| format!("ROS_DOMAIN_ID={v:?} is not a domain id"))?,
            _ => 0,
        },
    };
    cli.net
        .zenoh_config()
        .context("invalid network configuration")?;
    let runtime =
        station_runtime::station::station_tokio_runtime().context("starting the tokio runtime")?;
    runtime.block_on(run(cli, rig, topics, domain_id))
}

/// One ROS publisher: its Zenoh publisher, its graph token (kept alive with it), GID and
/// sequence number.
struct RosPublisher {
    publisher: Publisher<'static>,
    _token: LivelinessToken,
    gid: [u8; 16],
    next_seq: i64,
    sent: u64,
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .ok()
        .and_then(|d| i64::try_from(d.as_nanos()).ok())
        .unwrap_or(0)
}

async fn run(cli: Cli, rig: Rig, topics: Topics, domain_id: u32) -> Result<()> {
    // The stations' LowLatency transport by default, as teleop-view; a link to a peer or router
    // that does not ask for it (rmw_zenohd) falls back to zenoh's default transport.
    let session = cli
        .net
        .with_default_transport(Transport::LowLatency)
        .open()
        .await
        .context("opening the zenoh session")?;
    let node = NodeInfo {
        domain_id,
        zid: session.zid().to_string(),
        node_id: 0,
        enclave: "/".to_owned(),
        namespace: cli.node_namespace.clone(),
        name: cli.node_name.clone(),
    };
    let qos = Qos {
        reliability: if cli.best_effort {
            rmw::Reliability::BestEffort
        } else {
            rmw::Reliability::Reliable
        },
        ..Qos::default()
    };
    let node_token = rmw::node_token(&node);
    let _node_token = session
        .liveliness()
        .declare_token(node_token.clone())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("declaring the node's token {node_token}"))?;

    let mut publishers: BTreeMap<RosTopic, RosPublisher> = BTreeMap::new();
    println!(
        "teleop-ros-bridge: rig {} as ROS node {} (domain {domain_id}):",
        rig.as_str(),
        node_token
    );
    for (i, topic) in RosTopic::ALL.iter().enumerate() {
        let name = topics.name(*topic);
        let ty = topic.ros_type();
        let keyexpr = rmw::topic_keyexpr(domain_id, &name, &ty);
        // Entity ids after the node's own (0), as rmw_zenoh's context counter gives them.
        let token = rmw::publisher_token(&node, i as u64 + 1, &name, &ty, &qos);
        let publisher = session
            .declare_publisher(keyexpr.clone())
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("declaring a publisher on {keyexpr}"))?;
        let live = session
            .liveliness()
            .declare_token(token.clone())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("declaring the token {token}"))?;
        println!("  {name} [{}] on {keyexpr}", ty.ros_name);
        tracing::debug!("token {token}");
        publishers.insert(
            *topic,
            RosPublisher {
                publisher,
                _token: live,
                gid: rmw::gid(&token),
                next_seq: 1,
                sent: 0,
            },
        );
    }

    let all = format!("{}/{}/**", keys::ROOT, rig.as_str());
    let subscriber = session
        .declare_subscriber(all.clone())
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {all}"))?;
    println!("teleop-ros-bridge: subscribed to {all}");

    let mut bridge = Bridge::new(&rig, &cli.frame_id);
    let until = cli.duration.map(Duration::from_secs_f64);
    let end = async {
        match until {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(end);
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let term = async move {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending().await,
        }
    };
    tokio::pin!(term);
    let mut put_errors = 0u64;
    loop {
        let sample = tokio::select! {
            () = &mut end => break,
            () = &mut term => break,
            _ = tokio::signal::ctrl_c() => break,
            s = subscriber.recv_async() => match s {
                Ok(s) => s,
                Err(_) => break,
            },
        };
        let payload = sample.payload().to_bytes();
        for Output { topic, cdr } in bridge.ingest(sample.key_expr().as_str(), &payload) {
            let Some(p) = publishers.get_mut(&topic) else {
                continue;
            };
            let attachment = Attachment {
                sequence_number: p.next_seq,
                source_timestamp_ns: now_ns(),
                source_gid: p.gid,
            };
            p.next_seq += 1;
            match p
                .publisher
                .put(cdr)
                .attachment(attachment.to_bytes().to_vec())
                .await
            {
                Ok(()) => p.sent += 1,
                Err(e) => {
                    put_errors += 1;
                    if put_errors == 1 || put_errors.is_power_of_two() {
                        tracing::warn!(
                            "a put on {} failed ({put_errors} so far): {e}",
                            topics.name(topic)
                        );
                    }
                }
            }
        }
    }

    let sent: Vec<String> = publishers
        .iter()
        .map(|(t, p)| format!("{} {}", topics.name(*t), p.sent))
        .collect();
    let refused: Vec<String> = bridge
        .refused()
        .iter()
        .map(|((source, reason), n)| format!("{source:?} {} {n}", reason.as_str()))
        .collect();
    println!(
        "teleop-ros-bridge: published {}; refused {}; put errors {put_errors}",
        sent.join(", "),
        if refused.is_empty() {
            "none".to_owned()
        } else {
            refused.join(", ")
        }
    );
    drop(publishers);
    let _ = session.close().await;
    Ok(())
}
