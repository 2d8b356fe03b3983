//! `feed_rig --listen tcp/127.0.0.1:PORT --rig NAME --count N --period-ms MS`: a Zenoh peer that
//! puts real `protocol` messages on a rig's keys, as the stations and a master device driver
//! would, with values that follow from the message number `i` (so a test can check every
//! field it receives): for `i = 1..=N`,
//!
//! - `SlaveState`: `q = [0.01 i, -0.02 i]`, `qd = [0.5, -0.25]`, `ee = [0.3 + 0.001 i, -0.1]`,
//!   state `enabled` (`hold` for even `i`), `sent_ns = 1_767_225_600 s + i ms`;
//! - `Setpoint`: `position = [0.3 + 0.001 i, 0.2 - 0.001 i]`, same `sent_ns`;
//! - master `Heartbeat`: state `enabled`, no fault;
//! - `DeviceJointState` (the master device): `q = [0.1 i, 0.2, 0.3, 0.4]`, `qd = [0, 0, 0, 1]`;
//!
//! then a payload that does not decode on the slave's state key (the bridge must count it
//! and go on). Used by `tests/python/test_e2e.py`.

use std::time::Duration;

use anyhow::{Context, Result};
use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, Heartbeat, JointVec, Message, Setpoint, SlaveState, StationRole, TeleopState,
};

#[derive(Debug, clap::Parser)]
struct Args {
    /// Rig name.
    #[arg(long, default_value = keys::DEFAULT_RIG)]
    rig: String,
    /// Messages of each kind.
    #[arg(long, default_value_t = 50)]
    count: u32,
    /// Period between rounds, ms.
    #[arg(long, default_value_t = 20)]
    period_ms: u64,
    /// Wait this long before the first round, ms (for the bridge to connect).
    #[arg(long, default_value_t = 1500)]
    start_delay_ms: u64,
    #[command(flatten)]
    net: station_runtime::net::NetArgs,
}

const T0_NS: u64 = 1_767_225_600_000_000_000;

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    let args = <Args as clap::Parser>::parse();
    let rig = Rig::new(&args.rig).context("rig name")?;
    let session = args.net.open().await.context("opening the session")?;
    tokio::time::sleep(Duration::from_millis(args.start_delay_ms)).await;
    let put = |key: String, m: Message| {
        let session = session.clone();
        async move {
            let bytes = protocol::encode_to_vec(&m).context("encoding")?;
            session
                .put(key, bytes)
                .await
                .map_err(|e| anyhow::anyhow!("put: {e}"))
        }
    };
    for i in 1..=args.count {
        let f = f64::from(i);
        let sent_ns = T0_NS + u64::from(i) * 1_000_000;
        let slave = SlaveState {
            seq: u64::from(i),
            sent_ns,
            q_rad: JointVec::from_slice(&[0.01 * f, -0.02 * f])?,
            qd_radps: JointVec::from_slice(&[0.5, -0.25])?,
            ee_position_m: [0.3 + 0.001 * f, -0.1],
            state: if i % 2 == 0 {
                TeleopState::Hold
            } else {
                TeleopState::Enabled
            },
            ..SlaveState::default()
        };
        put(keys::slave_state(&rig), Message::SlaveState(slave)).await?;
        let sp = Setpoint {
            seq: u64::from(i),
            sent_ns,
            position_m: [0.3 + 0.001 * f, 0.2 - 0.001 * f],
            engaged: true,
            master_state: TeleopState::Enabled,
            ..Setpoint::default()
        };
        put(keys::setpoint(&rig), Message::Setpoint(sp)).await?;
        let hb = Heartbeat {
            role: StationRole::Master,
            seq: u64::from(i),
            sent_ns,
            state: TeleopState::Enabled,
            fault: None,
        };
        put(keys::master_heartbeat(&rig), Message::Heartbeat(hb)).await?;
        let dev = DeviceJointState {
            seq: u64::from(i),
            sent_ns,
            q_rad: JointVec::from_slice(&[0.1 * f, 0.2, 0.3, 0.4])?,
            qd_radps: JointVec::from_slice(&[0.0, 0.0, 0.0, 1.0])?,
        };
        put(
            keys::device_joint_state(&rig),
            Message::DeviceJointState(dev),
        )
        .await?;
        tokio::time::sleep(Duration::from_millis(args.period_ms)).await;
    }
    session
        .put(keys::slave_state(&rig), vec![0xde, 0xad])
        .await
        .map_err(|e| anyhow::anyhow!("put: {e}"))?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let _ = session.close().await;
    println!("feed_rig: put {} rounds", args.count);
    Ok(())
}
