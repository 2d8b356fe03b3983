//! `teleop-bench flood`: a hostile peer for the hostile-traffic tests (issue 10). It opens a
//! Zenoh session (any configuration: the plain profile, or the secure one with a certificate
//! of the rig, with or without its access-control rules) and, for `--duration` seconds, puts
//! on the rig's keys as fast as the link takes them (or at `--rate`): random bytes, payloads
//! larger than any message (`--oversize`), valid-looking setpoints of fresh sessions at a
//! reachable pose, a setpoint repeated byte for byte (a replay: the real master's latest one
//! when the flood may subscribe to the setpoints, its own otherwise), valid-looking slave states
//! of a foreign slave session, junk on the operator-command, heartbeat and link-health keys;
//! and it declares the master's and the slave's liveliness tokens. It prints what it put as
//! JSON.
//!
//! It never sends a *valid* operator command: with an operator's certificate that is the
//! operator's right (a stolen console may disengage the rig; see SECURITY.md), not a flood.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use protocol::keys::{self, Rig};
use protocol::{
    JointVec, Message, Setpoint, SlaveState, Spd2, StationRole, TeleopState, encode_to_vec,
};
use serde::Serialize;
use station_runtime::net::NetArgs;
use station_runtime::recorder::unix_time_ns;
use teleop::session::SessionIds;
use zenoh::qos::CongestionControl;
use zenoh::sample::Locality;

/// Flood a rig's keys (see the module docs).
#[derive(Debug, Args)]
pub struct FloodArgs {
    /// The rig whose keys are flooded.
    #[arg(long, default_value = "default")]
    rig: String,
    /// Seconds to flood.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Puts per second, all keys together; 0: as fast as the link takes them.
    #[arg(long, default_value_t = 0)]
    rate: u32,
    /// Size of the oversized payloads, bytes (one put in 16).
    #[arg(long, default_value_t = 65_536)]
    oversize: usize,
    /// Seconds to wait before flooding (for the session to connect).
    #[arg(long, default_value_t = 1.0)]
    settle: f64,
    #[command(flatten)]
    net: NetArgs,
}

/// What the flood put.
#[derive(Debug, Default, Serialize)]
struct FloodReport {
    duration_s: f64,
    puts: u64,
    put_errors: u64,
    bytes: u64,
    by_kind: Kinds,
    tokens_declared: u32,
    token_errors: u32,
}

#[derive(Debug, Default, Serialize)]
struct Kinds {
    random_bytes: u64,
    oversized: u64,
    fresh_session_setpoints: u64,
    replayed_setpoint: u64,
    replayed_real_setpoints: u64,
    foreign_slave_states: u64,
    junk_on_other_keys: u64,
}

/// The payloads, in a fixed round of 16 puts.
struct Payloads {
    rng: SessionIds,
    session: u64,
    seq: u64,
    replay: Vec<u8>,
    oversize: usize,
}

impl Payloads {
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        let mut out = Vec::with_capacity(n + 8);
        while out.len() < n {
            out.extend_from_slice(&self.rng.next_id().to_le_bytes());
        }
        out.truncate(n);
        out
    }

    fn setpoint(&mut self) -> Result<Vec<u8>> {
        // A new session every 100 setpoints, numbered on within it.
        if self.seq % 100 == 0 {
            self.session = self.rng.next_id();
        }
        self.seq += 1;
        let sp = Setpoint {
            seq: self.seq,
            sent_ns: unix_time_ns(),
            position_m: [0.415, 0.115],
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: TeleopState::Enabled,
            session: self.session,
        };
        Ok(encode_to_vec(&Message::Setpoint(sp))?)
    }

    fn slave_state(&mut self) -> Result<Vec<u8>> {
        let st = SlaveState {
            seq: self.seq,
            sent_ns: unix_time_ns(),
            q_rad: JointVec::from_slice(&[0.3, 1.2]).unwrap_or_default(),
            qd_radps: JointVec::from_slice(&[0.0, 0.0]).unwrap_or_default(),
            ee_position_m: [0.415, 0.115],
            manipulability: Spd2::IDENTITY,
            state: TeleopState::Enabled,
            last_applied_setpoint_seq: self.seq,
            fault: None,
            session: self.session,
            master_session: self.session,
        };
        Ok(encode_to_vec(&Message::SlaveState(st))?)
    }
}

/// Runs the flood and prints its report.
pub async fn flood(a: FloodArgs) -> Result<()> {
    let rig = Rig::new(&a.rig).with_context(|| format!("--rig {}", a.rig))?;
    let session = a.net.open().await.context("opening the flood's session")?;
    let mut report = FloodReport::default();
    let mut tokens = Vec::new();
    for role in [StationRole::Master, StationRole::Slave] {
        match session
            .liveliness()
            .declare_token(keys::alive(&rig, role))
            .await
        {
            Ok(t) => {
                tokens.push(t);
                report.tokens_declared += 1;
            }
            Err(_) => report.token_errors += 1,
        }
    }
    let keys = [
        keys::setpoint(&rig),
        keys::slave_state(&rig),
        keys::operator_command(&rig),
        keys::master_heartbeat(&rig),
        keys::slave_heartbeat(&rig),
        keys::link_health(&rig, StationRole::Master),
    ];
    let mut publishers = Vec::new();
    for k in &keys {
        let p = session
            .declare_publisher(k.clone())
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("declaring a publisher on {k}: {e}"))?;
        publishers.push(p);
    }
    // The real master's setpoints, where the profile lets this peer see them: the newest one
    // is what the flood replays.
    let captured: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
    let into = Arc::clone(&captured);
    let _capture = session
        .declare_subscriber(keys::subscription(&keys::setpoint(&rig)))
        .allowed_origin(Locality::Remote)
        .callback(move |sample| {
            if let Ok(mut c) = into.lock() {
                *c = Some(sample.payload().to_bytes().into_owned());
            }
        })
        .await;
    tokio::time::sleep(Duration::from_secs_f64(a.settle.max(0.0))).await;
    let mut p = Payloads {
        rng: SessionIds::from_entropy(),
        session: 0,
        seq: 0,
        replay: Vec::new(),
        oversize: a.oversize,
    };
    p.replay = p.setpoint()?;
    let start = Instant::now();
    let period = (a.rate > 0).then(|| Duration::from_secs_f64(1.0 / f64::from(a.rate)));
    let mut i: u64 = 0;
    while start.elapsed().as_secs_f64() < a.duration {
        // (key index, payload) for this put.
        let (key, payload) = match i % 16 {
            0 | 4 | 8 | 12 => {
                report.by_kind.fresh_session_setpoints += 1;
                (0, p.setpoint()?)
            }
            1 | 9 => {
                let real = captured.lock().ok().and_then(|c| c.clone());
                if real.is_some() {
                    report.by_kind.replayed_real_setpoints += 1;
                } else {
                    report.by_kind.replayed_setpoint += 1;
                }
                (0, real.unwrap_or_else(|| p.replay.clone()))
            }
            2 | 10 => {
                report.by_kind.random_bytes += 1;
                let n = (p.rng.next_id() % 200) as usize;
                (0, p.bytes(n))
            }
            3 => {
                report.by_kind.oversized += 1;
                let n = p.oversize;
                ((i / 16 % keys.len() as u64) as usize, p.bytes(n))
            }
            5 | 13 => {
                report.by_kind.foreign_slave_states += 1;
                (1, p.slave_state()?)
            }
            _ => {
                report.by_kind.junk_on_other_keys += 1;
                let n = (p.rng.next_id() % 64) as usize;
                (2 + (i % 4) as usize, p.bytes(n))
            }
        };
        report.bytes += payload.len() as u64;
        match publishers[key].put(payload).await {
            Ok(()) => report.puts += 1,
            Err(_) => report.put_errors += 1,
        }
        i += 1;
        if let Some(period) = period {
            let due = start + period.mul_f64(i as f64);
            tokio::time::sleep_until(due.into()).await;
        }
    }
    report.duration_s = start.elapsed().as_secs_f64();
    drop(tokens);
    let _ = session.close().await;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}
