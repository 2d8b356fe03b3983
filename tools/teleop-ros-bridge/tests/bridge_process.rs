//! The bridge binary beside an in-process Zenoh peer: the peer declares nothing ROS-like,
//! waits for the bridge's graph tokens, puts real `protocol` messages on the rig's keys and
//! reads the bridge's samples on the ROS key expression, each with its attachment. (The
//! independent decoding of these bytes is in `tests/python`.)

use std::time::{Duration, Instant};

use protocol::keys::{self, Rig};
use protocol::{JointVec, Message, SlaveState, TeleopState};
use teleop_ros_bridge::bridge::{Bridge, DEFAULT_FRAME_ID, RosTopic, Topics};
use teleop_ros_bridge::rmw;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn samples_carry_rmw_zenoh_attachments_and_the_graph_has_the_tokens() {
    let port = free_port();
    let mut config = zenoh::Config::default();
    config
        .insert_json5("listen/endpoints", &format!(r#"["tcp/127.0.0.1:{port}"]"#))
        .expect("listen");
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .expect("scouting");
    let session = zenoh::open(config).await.expect("session");
    let rig = Rig::new("proc").expect("rig");
    let topics = Topics::new("/teleop").expect("prefix");
    let js_name = topics.name(RosTopic::SlaveJointStates);
    let js_key = rmw::topic_keyexpr(0, &js_name, &rmw::JOINT_STATE);
    let sub = session
        .declare_subscriber(&js_key)
        .await
        .expect("subscriber");

    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_teleop-ros-bridge"))
        .args(["--rig", "proc", "--domain-id", "0", "--duration", "30"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("the bridge starts");

    // The graph: one node token and six publisher tokens, all of the bridge's session.
    let deadline = Instant::now() + Duration::from_secs(20);
    let tokens = loop {
        let replies = session
            .liveliness()
            .get("@ros2_lv/0/**")
            .await
            .expect("liveliness get");
        let mut tokens = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                tokens.push(s.key_expr().as_str().to_owned());
            }
        }
        if tokens.len() == 1 + RosTopic::ALL.len() || Instant::now() > deadline {
            break tokens;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    assert_eq!(tokens.len(), 7, "{tokens:?}");
    let zid = tokens[0].split('/').nth(2).expect("zid").to_owned();
    let node = rmw::NodeInfo {
        domain_id: 0,
        zid,
        node_id: 0,
        enclave: "/".into(),
        namespace: "/".into(),
        name: "teleop_ros_bridge".into(),
    };
    assert!(tokens.contains(&rmw::node_token(&node)), "{tokens:?}");
    let js_token =
        rmw::publisher_token(&node, 1, &js_name, &rmw::JOINT_STATE, &rmw::Qos::default());
    assert!(tokens.contains(&js_token), "{tokens:?}");
    // The bridge's session id as zenoh prints it, the same session the samples come from.
    let peers: Vec<String> = session
        .info()
        .peers_zid()
        .await
        .map(|z| z.to_string())
        .collect();
    assert_eq!(peers, std::slice::from_ref(&node.zid));

    let mut reference = Bridge::new(&rig, DEFAULT_FRAME_ID);
    let mut expected = Vec::new();
    let t0 = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos();
    for i in 1..=5u32 {
        let s = SlaveState {
            seq: u64::from(i),
            sent_ns: 1_767_225_600_000_000_000 + u64::from(i),
            q_rad: JointVec::from_slice(&[0.1 * f64::from(i), 0.2]).expect("fits"),
            qd_radps: JointVec::from_slice(&[0.0, 0.0]).expect("fits"),
            state: TeleopState::Enabled,
            ..SlaveState::default()
        };
        let payload = protocol::encode_to_vec(&Message::SlaveState(s)).expect("encodes");
        let out = reference.ingest(&keys::slave_state(&rig), &payload);
        expected.push(out[0].cdr.clone());
        session
            .put(keys::slave_state(&rig), payload)
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    let gid = rmw::gid(&js_token);
    for (n, want) in expected.iter().enumerate() {
        let sample = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
            .await
            .expect("a sample in time")
            .expect("a sample");
        assert_eq!(&sample.payload().to_bytes()[..], &want[..], "sample {n}");
        let att = sample.attachment().expect("an attachment").to_bytes();
        assert_eq!(att.len(), rmw::ATTACHMENT_LEN);
        let seq = i64::from_le_bytes(att[..8].try_into().expect("8"));
        let ts = i64::from_le_bytes(att[8..16].try_into().expect("8"));
        assert_eq!(seq, i64::try_from(n).expect("small") + 1);
        assert!(i128::from(ts) >= i128::try_from(t0).expect("fits"), "{ts}");
        assert_eq!(att[16], 16);
        assert_eq!(&att[17..], &gid);
    }
    let _ = child.kill();
    let _ = child.wait();
    let _ = session.close().await;
}
