//! External devices over Zenoh: the network side of the `teleop::device` seams.
//!
//! - [`ExternalMasterDevice`]: the master's device is a driver that publishes
//!   `DeviceJointState` on `teleop/<rig>/master/device/joint_state` and applies the
//!   `DeviceTorque` the station publishes on `teleop/<rig>/master/device/torque`
//!   (`enabled = true` only while ALIGNING or ENABLED; `false`: apply nothing).
//! - [`ExternalSlaveRobot`]: the slave's robot is a driver that publishes `DeviceJointState` on
//!   `teleop/<rig>/slave/robot/joint_state` and follows the `JointCommand` the station publishes
//!   on `teleop/<rig>/slave/robot/command` (positions and rates; `enabled = false`: hold the arm
//!   where it is and ignore them).
//!
//! Both watch their driver's link with the link rule (a stale driver HOLDs the station, a
//! coasting one is not moved on), take joint states through a latest-value buffer and send
//! commands through their own publisher thread: on the control thread they never block or
//! allocate. A joint state with the wrong number of joints is rejected (counted) in the
//! subscriber.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use control::nalgebra::SVector;
use protocol::{DeviceJointState, DeviceTorque, JointCommand, JointVec, Message, decode_as};
use teleop::device::{
    Joints, MasterActuated, MasterActuation, MasterDevice, RobotEvents, Sensed, SlaveRobot,
};
use teleop::link::{LinkMonitor, LinkRule};
use zenoh::Session;
use zenoh::pubsub::Subscriber;

use crate::handover::{self, LatestReader};
use crate::net::declare_rt_publisher;
use crate::outbox::{OutboxOptions, OutboxSender, spawn_outbox_with};
use crate::rt::{StopFlag, monotonic_ns};

/// What keeps an external device's network side running (drop it after the control thread).
pub struct DeviceLink {
    _subscriber: Subscriber<()>,
    publisher_thread: JoinHandle<()>,
    rejected: Arc<AtomicU64>,
}

impl DeviceLink {
    /// Joint states rejected (undecodable or the wrong number of joints).
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.rejected.load(Ordering::Relaxed)
    }

    /// Waits for the publisher thread (it exits once the station's stop flag is raised).
    pub fn join(self) -> u64 {
        let rejected = self.rejected();
        let _ = self.publisher_thread.join();
        rejected
    }
}

/// Where an external device talks, and how its publisher thread runs.
pub struct DeviceTopics<'a> {
    /// Key of the driver's `DeviceJointState`.
    pub joint_state: String,
    /// Key of the station's commands to the driver.
    pub command: String,
    /// Publisher thread name.
    pub thread: &'a str,
    /// Publisher thread options.
    pub options: OutboxOptions,
    /// Raised when the station stops.
    pub stop: StopFlag,
}

/// The joint-state half both external devices share.
struct JointInput<const N: usize> {
    rx: LatestReader<DeviceJointState>,
    link: LinkMonitor,
    joints: Joints<N>,
    tx: OutboxSender,
}

impl<const N: usize> JointInput<N> {
    async fn declare(
        session: &Session,
        topics: DeviceTopics<'_>,
        rule: LinkRule,
        assumed: SVector<f64, N>,
    ) -> Result<(Self, DeviceLink), String> {
        let (writer, rx) = handover::latest(DeviceJointState::default());
        let writer = Mutex::new(writer);
        let rejected = Arc::new(AtomicU64::new(0));
        let counted = Arc::clone(&rejected);
        let subscriber = session
            .declare_subscriber(&topics.joint_state)
            .callback(move |sample| {
                let arrival = monotonic_ns();
                match decode_as::<DeviceJointState>(&sample.payload().to_bytes()) {
                    Ok(d) if d.q_rad.len() == N && d.qd_radps.len() == N => {
                        if let Ok(mut w) = writer.lock() {
                            w.publish_at(d, arrival);
                        }
                    }
                    _ => {
                        counted.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .await
            .map_err(|e| format!("subscribing to {}: {e}", topics.joint_state))?;
        let publisher = declare_rt_publisher(session, &topics.command).await?;
        let (tx, publisher_thread) = spawn_outbox_with(
            topics.thread,
            vec![publisher],
            256,
            topics.stop,
            topics.options,
            |_, _| {},
        )
        .map_err(|e| format!("spawning {}: {e}", topics.thread))?;
        let input = Self {
            rx,
            link: LinkMonitor::new(rule),
            joints: Joints::at_rest(assumed),
            tx,
        };
        let link = DeviceLink {
            _subscriber: subscriber,
            publisher_thread,
            rejected,
        };
        Ok((input, link))
    }

    fn sense(&mut self, now_s: f64) -> Sensed {
        let d = self.rx.read();
        let mut bad_reading = false;
        if d.is_published() {
            if d.is_new {
                self.link
                    .feed(d.stamp_ns as f64 * 1e-9, d.value.seq, d.value.sent_ns);
            }
            let (q, qd) = (d.value.q_rad, d.value.qd_radps);
            if q.len() == N && qd.len() == N {
                self.joints = Joints {
                    q: SVector::from_column_slice(q.as_slice()),
                    qd: SVector::from_column_slice(qd.as_slice()),
                };
            } else {
                bad_reading = true;
            }
        }
        Sensed {
            link: Some(self.link.check(now_s)),
            bad_reading,
        }
    }
}

fn joint_vec<const N: usize>(v: &SVector<f64, N>) -> JointVec {
    JointVec::from_slice(v.as_slice()).unwrap_or_default()
}

/// An external device: the master's device ([`MasterDevice`]: torques out as `DeviceTorque`)
/// or the slave's robot ([`SlaveRobot`]: targets out as `JointCommand`), as a driver over
/// Zenoh (see the module documentation).
pub struct ExternalDevice<const N: usize> {
    input: JointInput<N>,
    seq: u64,
}

/// The master's device as a driver over Zenoh.
pub type ExternalMasterDevice<const N: usize> = ExternalDevice<N>;

/// The slave's robot as a driver over Zenoh.
pub type ExternalSlaveRobot<const N: usize> = ExternalDevice<N>;

impl<const N: usize> ExternalDevice<N> {
    /// Subscribes to the driver's joint states on `topics.joint_state` and starts the
    /// publisher of its commands on `topics.command`. Until the first joint state arrives the
    /// joints are assumed at `assumed` (the link is stale then, so nothing moves).
    pub async fn declare(
        session: &Session,
        topics: DeviceTopics<'_>,
        rule: LinkRule,
        assumed: SVector<f64, N>,
    ) -> Result<(Self, DeviceLink), String> {
        let (input, link) = JointInput::declare(session, topics, rule, assumed).await?;
        Ok((Self { input, seq: 0 }, link))
    }

    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }
}

impl<const N: usize> MasterDevice<N> for ExternalDevice<N> {
    fn sense(&mut self, now_s: f64) -> Sensed {
        self.input.sense(now_s)
    }

    fn joints(&self) -> Joints<N> {
        self.input.joints
    }

    fn actuate(&mut self, act: &MasterActuation<N>) -> MasterActuated {
        let torque = DeviceTorque {
            seq: self.next_seq(),
            sent_ns: act.now_unix_ns,
            tau_nm: joint_vec(&act.tau),
            enabled: act.state.is_moving(),
        };
        self.input.tx.send(0, &Message::DeviceTorque(torque));
        MasterActuated::default()
    }

    fn link(&self) -> Option<&LinkMonitor> {
        Some(&self.input.link)
    }

    fn kind(&self) -> &'static str {
        "external"
    }
}

impl<const N: usize> SlaveRobot<N> for ExternalDevice<N> {
    fn sense(&mut self, now_s: f64) -> Sensed {
        self.input.sense(now_s)
    }

    fn joints(&self) -> Joints<N> {
        self.input.joints
    }

    fn command(&mut self, target: &teleop::device::JointTarget<N>) -> RobotEvents {
        let command = JointCommand {
            seq: self.next_seq(),
            sent_ns: target.now_unix_ns,
            q_rad: joint_vec(&target.q),
            qd_radps: joint_vec(&target.qd),
            enabled: target.moving,
        };
        self.input.tx.send(0, &Message::JointCommand(command));
        RobotEvents::default()
    }

    fn link(&self) -> Option<&LinkMonitor> {
        Some(&self.input.link)
    }

    fn kind(&self) -> &'static str {
        "external"
    }
}
