//! `teleop-ros-bridge`: shows a teleoperation rig to ROS 2. It reads the rig's own Zenoh keys
//! (`teleop/<rig>/...`, the `protocol` crate's messages) and republishes them as ROS 2 topics
//! the way **rmw_zenoh** (ROS 2 **Jazzy**) publishes them, so that `ros2 topic list`, `ros2
//! topic echo`, RViz or a node on `RMW_IMPLEMENTATION=rmw_zenoh_cpp` see them:
//!
//! | ROS topic (default prefix `/teleop`) | type | from |
//! |---|---|---|
//! | `/teleop/slave/joint_states` | `sensor_msgs/msg/JointState` (`theta1`, `theta2`) | `SlaveState.q_rad`, `qd_radps` |
//! | `/teleop/slave/ee_pose` | `geometry_msgs/msg/PoseStamped` | `SlaveState.ee_position_m` |
//! | `/teleop/slave/state` | `std_msgs/msg/String` | `SlaveState.state`, `fault` |
//! | `/teleop/master/setpoint` | `geometry_msgs/msg/PoseStamped` | `Setpoint.position_m` |
//! | `/teleop/master/state` | `std_msgs/msg/String` | the master's `Heartbeat.state`, `fault` |
//! | `/teleop/master/device/joint_states` | `sensor_msgs/msg/JointState` (`q1`..`q4`) | `DeviceJointState` on `teleop/<rig>/master/device/joint_state` |
//!
//! Poses are in the task frame (`teleop_task` by default), z = 0, no rotation; stamps are the
//! sending station's `sent_ns`. Modules:
//!
//! - [`ros_msgs`]: the ROS messages and their CDR ([`ros_msgs::to_cdr`]);
//! - [`rmw`]: rmw_zenoh's key expressions, liveliness tokens, QoS text, GIDs and attachments,
//!   with the rmw_zenoh sources each follows;
//! - [`bridge`]: which rig payload makes which ROS messages ([`bridge::Bridge`]);
//! - [`golden`]: fixed vectors for the independent decoder in `tests/python`.
//!
//! What this crate must not do: publish, put or declare anything on the rig's own keys (every
//! key it writes starts with a ROS domain id or `@ros2_lv`, never with `teleop`), send
//! anything to the stations, or panic on a payload: one that does not decode, or does not fit
//! a ROS message, is counted by reason and skipped. It reads only; the rig does not know it
//! is there.

pub mod bridge;
pub mod golden;
pub mod rmw;
pub mod ros_msgs;

#[cfg(test)]
mod tests {
    use crate::bridge::{Bridge, Refusal, RosTopic, Source, Topics};
    use crate::rmw;
    use protocol::keys::{self, Rig};
    use protocol::{
        DeviceJointState, Heartbeat, JointVec, Message, Setpoint, SlaveState, StationRole,
        TeleopState,
    };

    fn rig() -> Rig {
        Rig::new("r").expect("valid")
    }

    fn slave_state(q: &[f64]) -> Vec<u8> {
        let s = SlaveState {
            sent_ns: 2_000_000_001,
            q_rad: JointVec::from_slice(q).expect("fits"),
            qd_radps: JointVec::from_slice(&[0.0; 2][..q.len().min(2)]).expect("fits"),
            ee_position_m: [0.4, -0.3],
            state: TeleopState::Enabled,
            ..SlaveState::default()
        };
        protocol::encode_to_vec(&Message::SlaveState(s)).expect("encodes")
    }

    #[test]
    fn a_slave_state_makes_joints_pose_and_state() {
        let mut b = Bridge::new(&rig(), "f");
        let out = b.ingest(&keys::slave_state(&rig()), &slave_state(&[0.1, 0.2]));
        let topics: Vec<RosTopic> = out.iter().map(|o| o.topic).collect();
        assert_eq!(
            topics,
            [
                RosTopic::SlaveJointStates,
                RosTopic::SlaveEePose,
                RosTopic::SlaveState
            ]
        );
        // The state text: CDR header, length 8 ("enabled" + NUL), the text.
        assert_eq!(out[2].cdr, b"\x00\x01\x00\x00\x08\x00\x00\x00enabled\x00");
        // The pose's x, y after the header: stamp 8, frame length 4 and "f\0" 2 end at 14,
        // padded to 16; plus the 4 bytes of the encapsulation header.
        let x = f64::from_le_bytes(out[1].cdr[20..28].try_into().expect("8 bytes"));
        let y = f64::from_le_bytes(out[1].cdr[28..36].try_into().expect("8 bytes"));
        assert_eq!((x, y), (0.4, -0.3));
        assert_eq!(b.accepted().get(&Source::SlaveState), Some(&1));
    }

    #[test]
    fn bad_payloads_are_counted_and_skipped() {
        let mut b = Bridge::new(&rig(), "f");
        let key = keys::slave_state(&rig());
        assert!(b.ingest(&key, b"").is_empty());
        assert!(b.ingest(&key, &[2, 99, 1, 2, 3]).is_empty());
        // A setpoint on the slave's key: decodes, but is the wrong kind.
        let sp = protocol::encode_to_vec(&Message::Setpoint(Setpoint::default())).expect("ok");
        assert!(b.ingest(&key, &sp).is_empty());
        // Three joints for a two-joint slave.
        assert!(b.ingest(&key, &slave_state(&[0.1, 0.2, 0.3])).is_empty());
        // A slave's heartbeat on the master's key.
        let hb = Heartbeat {
            role: StationRole::Slave,
            seq: 1,
            sent_ns: 1,
            state: TeleopState::Disabled,
            fault: None,
        };
        let hb = protocol::encode_to_vec(&Message::Heartbeat(hb)).expect("ok");
        assert!(b.ingest(&keys::master_heartbeat(&rig()), &hb).is_empty());
        // A stamp past 2038.
        let late = DeviceJointState {
            sent_ns: u64::MAX,
            q_rad: JointVec::from_slice(&[0.0; 4]).expect("fits"),
            ..DeviceJointState::default()
        };
        let late = protocol::encode_to_vec(&Message::DeviceJointState(late)).expect("ok");
        assert!(
            b.ingest(&keys::device_joint_state(&rig()), &late)
                .is_empty()
        );
        let r = b.refused();
        assert_eq!(r.get(&(Source::SlaveState, Refusal::Undecodable)), Some(&3));
        assert_eq!(r.get(&(Source::SlaveState, Refusal::JointCount)), Some(&1));
        assert_eq!(
            r.get(&(Source::MasterHeartbeat, Refusal::WrongRole)),
            Some(&1)
        );
        assert_eq!(
            r.get(&(Source::DeviceJointState, Refusal::StampOutOfRange)),
            Some(&1)
        );
        assert!(b.accepted().is_empty());
    }

    #[test]
    fn other_rigs_and_other_keys_are_ignored() {
        let mut b = Bridge::new(&rig(), "f");
        let other = Rig::new("r2").expect("valid");
        assert!(
            b.ingest(&keys::slave_state(&other), &slave_state(&[0.1, 0.2]))
                .is_empty()
        );
        assert!(
            b.ingest(&keys::slave_heartbeat(&rig()), &slave_state(&[0.1, 0.2]))
                .is_empty()
        );
        assert!(b.refused().is_empty() && b.accepted().is_empty());
    }

    /// The crate must never write on the rig's keys: every key it declares starts with a
    /// domain id (digits) or the graph's admin space.
    #[test]
    fn no_key_the_bridge_writes_is_a_rig_key() {
        let topics = Topics::new("/teleop").expect("valid");
        let node = crate::golden::node();
        let mut written = vec![rmw::node_token(&node)];
        for (i, t) in RosTopic::ALL.iter().enumerate() {
            let name = topics.name(*t);
            let ty = t.ros_type();
            written.push(rmw::topic_keyexpr(node.domain_id, &name, &ty));
            written.push(rmw::publisher_token(
                &node,
                i as u64 + 1,
                &name,
                &ty,
                &rmw::Qos::default(),
            ));
        }
        for k in written {
            let first = k.split('/').next().expect("a chunk");
            assert!(
                first == rmw::ADMIN_SPACE || first.chars().all(|c| c.is_ascii_digit()),
                "{k}"
            );
            assert!(!k.starts_with(keys::ROOT), "{k}");
        }
    }

    /// The joint names are the robots' own (the files the stations load).
    #[test]
    fn joint_names_match_the_robot_files() {
        for (file, names) in [
            ("slave_2dof.toml", &crate::bridge::SLAVE_JOINTS[..]),
            ("master_4dof.toml", &crate::bridge::MASTER_JOINTS[..]),
        ] {
            let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../robots")
                .join(file);
            let text = std::fs::read_to_string(&path).expect("robot file");
            let doc: toml::Value = toml::from_str(&text).expect("toml");
            let joints: Vec<&str> = doc["joint"]
                .as_array()
                .expect("joints")
                .iter()
                .map(|j| j["name"].as_str().expect("name"))
                .collect();
            assert_eq!(joints, names, "{file}");
        }
    }

    #[test]
    fn golden_document_has_every_topic() {
        let doc = crate::golden::document().expect("golden");
        let topics: std::collections::BTreeSet<&str> = doc["messages"]
            .as_array()
            .expect("messages")
            .iter()
            .map(|m| m["topic"].as_str().expect("topic"))
            .collect();
        assert_eq!(topics.len(), RosTopic::ALL.len());
    }
}
