//! The view as a process: `teleop-view` listens for Zenoh on a free port and serves HTTP on
//! another; a test peer puts a slave state, a setpoint, a heartbeat and junk on the rig's
//! keys; the page, the scene, `/frame.json` and the WebSocket feed show them, the junk
//! counted by topic and reason.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use protocol::keys::{self, Rig};
use protocol::{
    Heartbeat, JointVec, Message, Setpoint, SlaveState, Spd2, StationRole, TeleopState,
    encode_to_vec,
};

/// Stops the view when the test ends, whatever way it ends.
struct View(Child);

impl Drop for View {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Starts the view for `rig`, its Zenoh listener on `zenoh_port`; its HTTP address.
fn start_view(rig: &str, zenoh_port: u16) -> (View, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop-view"))
        .args([
            "--rig",
            rig,
            "--http",
            "127.0.0.1:0",
            "--listen",
            &format!("tcp/127.0.0.1:{zenoh_port}"),
            "--duration",
            "60",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("teleop-view starts");
    let stdout = child.stdout.take().expect("stdout");
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the view's first line");
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|s| s.split('/').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    (View(child), addr)
}

/// A plain HTTP/1.1 GET; (status line, body).
fn get(addr: SocketAddr, path: &str) -> (String, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .expect("request");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("response");
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (
        head.lines().next().unwrap_or("").to_owned(),
        body.to_owned(),
    )
}

fn slave_state(seq: u64) -> SlaveState {
    SlaveState {
        seq,
        sent_ns: 1,
        q_rad: JointVec::try_from([0.1, 0.8]).expect("fits"),
        qd_radps: JointVec::try_from([0.0, 0.0]).expect("fits"),
        ee_position_m: [0.41, 0.12],
        manipulability: Spd2::new(0.04, 0.01, 0.02).expect("spd"),
        state: TeleopState::Enabled,
        last_applied_setpoint_seq: seq,
        fault: None,
        session: 3,
        master_session: 5,
    }
}

#[test]
fn the_feed_shows_what_the_rig_publishes_and_counts_the_junk() {
    let rig_name = format!("view{}", std::process::id());
    let rig = Rig::new(&rig_name).expect("rig");
    let zenoh_port = free_port();
    let (_view, http) = start_view(&rig_name, zenoh_port);

    // The page and the scene are served.
    let (status, page) = get(http, "/");
    assert!(status.contains("200"), "{status}");
    assert!(page.contains("<canvas id=\"scene\""), "{page}");
    let (status, scene) = get(http, "/scene.json");
    assert!(status.contains("200"), "{status}");
    let scene: serde_json::Value = serde_json::from_str(&scene).expect("scene json");
    assert_eq!(scene["rig"], rig_name.as_str());
    assert_eq!(scene["slave_links_m"], serde_json::json!([0.34, 0.375]));

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let mut config = zenoh::Config::default();
        for (k, v) in [
            ("mode", "\"peer\"".to_owned()),
            (
                "connect/endpoints",
                format!("[\"tcp/127.0.0.1:{zenoh_port}\"]"),
            ),
            ("listen/endpoints", "[]".to_owned()),
            ("scouting/multicast/enabled", "false".to_owned()),
        ] {
            config.insert_json5(k, &v).expect("config");
        }
        let session = zenoh::open(config).await.expect("a session with the view");
        let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{http}/ws"))
            .await
            .expect("the feed");
        let (_, mut feed) = ws.split();
        let first = feed.next().await.expect("a message").expect("ok");
        let first: serde_json::Value =
            serde_json::from_str(first.to_text().expect("text")).expect("json");
        assert_eq!(first["scene"]["rig"], rig_name.as_str(), "{first}");
        // A rig with no traffic yet: frames keep coming, with nothing in them.
        let quiet = feed.next().await.expect("a message").expect("ok");
        let quiet: serde_json::Value =
            serde_json::from_str(quiet.to_text().expect("text")).expect("json");
        let quiet = &quiet["frame"];
        assert!(
            quiet["slave"].is_null() && quiet["setpoint"].is_null(),
            "{quiet}"
        );
        assert_eq!(quiet["master"]["heard"], false, "{quiet}");
        assert_eq!(quiet["received"], serde_json::json!({}), "{quiet}");

        let heartbeat = Heartbeat {
            role: StationRole::Master,
            seq: 1,
            sent_ns: 1,
            state: TeleopState::Enabled,
            fault: None,
        };
        let setpoint = Setpoint {
            seq: 1,
            sent_ns: 1,
            position_m: [0.415, 0.115],
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: TeleopState::Enabled,
            session: 5,
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        let mut seq = 0;
        let frame = loop {
            assert!(Instant::now() < deadline, "the feed never showed the rig");
            // Until the view has them (the session may take a moment to be matched).
            seq += 1;
            let puts: [(String, Vec<u8>); 4] = [
                (
                    keys::slave_state(&rig),
                    encode_to_vec(&Message::from(slave_state(seq))).expect("valid"),
                ),
                (
                    keys::setpoint(&rig),
                    encode_to_vec(&Message::from(setpoint)).expect("valid"),
                ),
                (
                    keys::master_heartbeat(&rig),
                    encode_to_vec(&Message::from(heartbeat)).expect("valid"),
                ),
                (keys::slave_state(&rig), vec![0xde, 0xad, 0xbe, 0xef]),
            ];
            for (key, payload) in puts {
                session.put(key, payload).await.expect("put");
            }
            let msg = tokio::time::timeout(Duration::from_secs(5), feed.next())
                .await
                .expect("a frame within 5 s")
                .expect("a message")
                .expect("ok");
            let v: serde_json::Value =
                serde_json::from_str(msg.to_text().expect("text")).expect("json");
            let f = v["frame"].clone();
            if f["slave"].is_object() && f["setpoint"].is_object() && f["master"]["heard"] == true {
                break f;
            }
        };
        let slave = &frame["slave"];
        assert_eq!(slave["ee_m"], serde_json::json!([0.41, 0.12]));
        assert_eq!(slave["state"], "enabled");
        assert_eq!(slave["arm_m"].as_array().map(Vec::len), Some(3), "{slave}");
        assert_eq!(
            frame["setpoint"]["position_m"],
            serde_json::json!([0.415, 0.115])
        );
        assert_eq!(frame["master"]["state"], "enabled");
        assert!(frame["trace_m"].as_array().is_some_and(|t| !t.is_empty()));
        // The junk: 4 bytes that are no message of version 2, counted, never drawn.
        let junk = frame["rejected"]["slave/state: wrong_version"]
            .as_u64()
            .or_else(|| frame["rejected"]["slave/state: malformed"].as_u64())
            .unwrap_or(0);
        assert!(junk >= 1, "{}", frame["rejected"]);
        let _ = session.close().await;
    });

    // The newest frame over plain HTTP, too.
    let (status, body) = get(http, "/frame.json");
    assert!(status.contains("200"), "{status}");
    let f: serde_json::Value = serde_json::from_str(&body).expect("frame json");
    assert_eq!(f["slave"]["ee_m"], serde_json::json!([0.41, 0.12]));
}

#[test]
fn bad_flags_are_clear_errors() {
    for (args, says) in [
        (vec!["--fps", "0"], "--fps must be 1 to 120"),
        (vec!["--duration=-1"], "--duration must be a positive"),
        (vec!["--rig", "a/b"], "invalid rig name"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_teleop-view"))
            .args(&args)
            .output()
            .expect("runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
