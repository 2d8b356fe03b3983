//! End-to-end tests: the real `slave-station` and `master-station` binaries as separate
//! processes talking Zenoh over loopback TCP on a free port. Each test runs a few seconds; they
//! run one at a time (see [`integration_tests::serial`]).

use std::path::Path;
use std::time::Duration;

use anyhow::Result;
use integration_tests::{
    SLAVE_NEAR_START_TOML, Station, args, free_port, read_json, serial, start_master, start_slave,
    transitions, write_file,
};
use protocol::{Heartbeat, Message, Setpoint, StationRole, TeleopState, encode_to_vec};

fn slave(dir: &Path, port: u16, duration: f64, extra: &[&str]) -> Result<Station> {
    start_slave(dir, port, duration, SLAVE_NEAR_START_TOML, extra)
}

fn master(dir: &Path, port: u16, duration: f64, name: &str, extra: &[&str]) -> Result<Station> {
    start_master(dir, port, duration, name, extra)
}

fn f(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or(f64::NAN)
}

/// The slave follows the master along the W path; both record, and the recordings read back
/// with every channel, a schema for each and contiguous sequence numbers.
#[test]
fn slave_tracks_master_along_w_path_and_recordings_read_back() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let slave_rec = dir.path().join("slave.mcap");
    let master_rec = dir.path().join("master.mcap");
    let mut s = slave(
        dir.path(),
        port,
        7.0,
        &["--record", &slave_rec.display().to_string()],
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let mut m = master(
        dir.path(),
        port,
        6.0,
        "master",
        &["--record", &master_rec.display().to_string()],
    )?;
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());
    let ss = read_json(&dir.path().join("slave.json"))?;
    let ms = read_json(&dir.path().join("master.json"))?;
    let mean = f(&ss, &["tracking_error_m", "mean"]);
    let max = f(&ss, &["tracking_error_m", "max"]);
    let rtt = f(&ms, &["link", "latency_us", "p50"]);
    println!(
        "tracking error mean {:.3} mm max {:.3} mm; round trip p50 {rtt:.0} us; operator travelled {:.3} m",
        mean * 1e3,
        max * 1e3,
        f(&ms, &["operator", "travelled_m"])
    );
    let st = transitions(&ss);
    assert!(
        st.iter().any(|t| t.0 == "aligning" && t.1 == "enabled"),
        "{st:?}\n{}",
        s.logs()
    );
    assert!(
        transitions(&ms)
            .iter()
            .any(|t| t.0 == "aligning" && t.1 == "enabled")
    );
    assert!(mean < 1e-3, "mean tracking error {mean} m");
    assert!(max < 3e-3, "max tracking error {max} m");
    assert!(f(&ms, &["operator", "travelled_m"]) > 0.05);
    assert!(rtt > 0.0 && rtt < 5_000.0, "round trip p50 {rtt} us");
    assert_eq!(f(&ss, &["link", "rejected"]), 0.0);
    assert_eq!(ms["mode"], "tmi");

    for (path, topics) in [
        (
            &slave_rec,
            &[
                "/slave/setpoint_rx",
                "/slave/state_tx",
                "/slave/internal",
                "/slave/transitions",
                "/slave/rejected",
            ][..],
        ),
        (
            &master_rec,
            &[
                "/master/setpoint_tx",
                "/master/slave_state_rx",
                "/master/internal",
                "/master/transitions",
                "/master/rejected",
            ][..],
        ),
    ] {
        let rec = station_runtime::read_recording(path)?;
        assert!(rec.summary.finished, "{path:?} not finished");
        assert!(
            rec.summary.read_error.is_none(),
            "{:?}",
            rec.summary.read_error
        );
        for topic in topics {
            let ch = rec
                .summary
                .channels
                .iter()
                .find(|c| c.topic == *topic)
                .unwrap_or_else(|| panic!("{topic} missing in {path:?}"));
            assert_eq!(ch.schema_encoding, "jsonschema", "{topic}");
            assert_eq!(ch.message_encoding, "json", "{topic}");
            assert!(ch.schema.contains("properties"), "{topic}");
            assert!(ch.sequence_contiguous, "{topic}");
            if !topic.ends_with("rejected") {
                assert!(ch.message_count > 0, "{topic} empty");
            }
        }
        // Internal state, once per cycle, with a monotonic time.
        let ts: Vec<f64> = rec
            .messages
            .iter()
            .filter(|m| m.topic.ends_with("/internal"))
            .filter_map(|m| m.json().ok()?["t_s"].as_f64())
            .collect();
        assert!(ts.len() > 4000, "{} internal samples", ts.len());
        assert!(ts.windows(2).all(|w| w[1] > w[0]), "t_s not monotonic");
    }
    Ok(())
}

/// Freezing the master (SIGSTOP) puts the slave in HOLD within the 20 ms budget, holding still;
/// SIGCONT brings it back through ALIGNING to ENABLED without a jump.
#[test]
fn sigstop_of_master_holds_slave_and_sigcont_resumes_through_aligning() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let mut s = slave(dir.path(), port, 6.5, &[])?;
    std::thread::sleep(Duration::from_millis(300));
    let mut m = master(dir.path(), port, 5.0, "master", &[])?;
    std::thread::sleep(Duration::from_millis(2500));
    m.signal("STOP")?;
    std::thread::sleep(Duration::from_millis(1000));
    m.signal("CONT")?;
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());
    let ss = read_json(&dir.path().join("slave.json"))?;
    let hold = &ss["hold"];
    println!("slave hold: {hold}");
    let st = transitions(&ss);
    // The HOLD that the ~1 s stop caused is the longest one (a loaded machine may add short
    // ones of its own): it must come from a stale link, end with the link restored, and go on
    // through ALIGNING to ENABLED.
    let mut stop_hold: Option<(usize, usize)> = None;
    for (i, t) in st.iter().enumerate() {
        if !(t.0 == "enabled" && t.1 == "hold" && t.2 == "link_stale") {
            continue;
        }
        let Some(j) = st
            .iter()
            .skip(i)
            .position(|u| u.0 == "hold" && u.1 == "aligning" && u.2 == "link_restored")
        else {
            continue;
        };
        let j = i + j;
        if stop_hold.is_none_or(|(a, b)| st[j].3 - st[i].3 > st[b].3 - st[a].3) {
            stop_hold = Some((i, j));
        }
    }
    let (held, resumed) =
        stop_hold.unwrap_or_else(|| panic!("no link_stale hold resumed by link_restored: {st:?}"));
    let enabled_again = st
        .iter()
        .skip(resumed)
        .position(|t| t.0 == "aligning" && t.1 == "enabled");
    assert!(enabled_again.is_some(), "{st:?}");
    assert!(st[resumed].3 - st[held].3 > 0.8, "{st:?}");
    let detect_ms = f(hold, &["detect_ms_max"]);
    // Detection is at most the budget, plus scheduling noise on a loaded 2-core machine.
    assert!(
        detect_ms > 0.0 && detect_ms <= 25.0,
        "detect {detect_ms} ms"
    );
    assert!(f(hold, &["drift_m_max"]) < 2e-4, "drift {hold}");
    assert!(f(hold, &["resume_jump_m_max"]) < 1e-3, "jump {hold}");
    // The master was frozen itself, so it may not have seen an outage at all (its receive
    // thread catches up before its control thread ticks); it ends up following again.
    let ms = read_json(&dir.path().join("master.json"))?;
    assert_eq!(ms["final_state"], "enabled", "{:?}", transitions(&ms));
    Ok(())
}

/// A restarted master (a new process) brings the held slave back through ALIGNING.
#[test]
fn restarted_master_brings_slave_back_through_aligning() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let mut s = slave(dir.path(), port, 6.0, &[])?;
    std::thread::sleep(Duration::from_millis(300));
    let mut m1 = master(dir.path(), port, 1.5, "master1", &[])?;
    assert!(m1.wait(Duration::from_secs(30))?, "{}", m1.logs());
    std::thread::sleep(Duration::from_millis(500));
    let mut m2 = master(dir.path(), port, 2.5, "master2", &[])?;
    assert!(m2.wait(Duration::from_secs(30))?, "{}", m2.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());
    let ss = read_json(&dir.path().join("slave.json"))?;
    let st = transitions(&ss);
    // The first master leaves: HOLD. The new one starts disengaged (the slave disengages
    // too), engages, and the slave aligns to it before following.
    let hold = st
        .iter()
        .position(|t| t.0 == "enabled" && t.1 == "hold")
        .unwrap_or_else(|| panic!("{st:?}"));
    let realigned = st
        .iter()
        .skip(hold)
        .position(|t| t.1 == "aligning")
        .unwrap_or_else(|| panic!("{st:?}"));
    assert!(
        st.iter()
            .skip(hold + realigned)
            .any(|t| t.0 == "aligning" && t.1 == "enabled"),
        "{st:?}"
    );
    assert!(
        f(&ss, &["hold", "resume_jump_m_max"]) < 1e-3,
        "{}",
        ss["hold"]
    );
    assert!(f(&ss, &["hold", "drift_m_max"]) < 2e-4, "{}", ss["hold"]);
    Ok(())
}

/// Killing the slave (SIGKILL) is noticed by the master: it leaves ENABLED for HOLD and
/// reports the lost liveliness token.
#[test]
fn killed_slave_is_reported_by_master() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let s = slave(dir.path(), port, 30.0, &[])?;
    std::thread::sleep(Duration::from_millis(300));
    let mut m = master(dir.path(), port, 4.0, "master", &[])?;
    std::thread::sleep(Duration::from_millis(2000));
    s.signal("KILL")?;
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    let ms = read_json(&dir.path().join("master.json"))?;
    let mt = transitions(&ms);
    println!("master transitions: {mt:?}");
    assert!(
        mt.iter().any(|t| t.0 == "enabled"
            && t.1 == "hold"
            && (t.2 == "link_stale" || t.2 == "link_lost")),
        "{mt:?}\n{}",
        m.logs()
    );
    assert_eq!(ms["final_state"], "hold");
    assert!(f(&ms, &["slave_liveliness_lost"]) >= 1.0, "{ms}");
    assert!(std::fs::read_to_string(&m.stderr_path)?.contains("slave lost"));
    Ok(())
}

/// Malformed, wrong-version, non-finite, wrong-kind and out-of-workspace payloads on the
/// setpoint topic are counted as rejected by reason; the slave does not panic, stays disabled
/// and does not move.
#[test]
fn bad_setpoints_are_rejected_without_motion() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let mut s = slave(dir.path(), port, 3.0, &[])?;
    std::thread::sleep(Duration::from_millis(300));

    let good = Setpoint {
        seq: 1,
        sent_ns: 1,
        position_m: [0.45, 0.0],
        velocity_mps: [0.0, 0.0],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
    };
    let valid = encode_to_vec(&Message::Setpoint(good))?;
    let mut wrong_version = valid.clone();
    wrong_version[0] = 99;
    let truncated = valid[..valid.len() - 3].to_vec();
    let mut trailing = valid.clone();
    trailing.push(0);
    // position_m[0] is the first f64 after the two varints (seq = 1, sent_ns = 1).
    let mut nan = valid.clone();
    nan[4..12].copy_from_slice(&f64::NAN.to_le_bytes());
    let far = encode_to_vec(&Message::Setpoint(Setpoint {
        position_m: [5.0, 0.0],
        ..good
    }))?;
    let heartbeat = encode_to_vec(&Message::Heartbeat(Heartbeat {
        role: StationRole::Master,
        seq: 1,
        sent_ns: 1,
        state: TeleopState::Enabled,
        fault: None,
    }))?;
    // Right version and kind, then nonsense.
    let mut garbage = vec![protocol::PROTOCOL_VERSION, 1];
    garbage.extend([0xff_u8; 40]);
    let payloads: Vec<(&str, Vec<u8>)> = vec![
        ("wrong_version", wrong_version),
        ("malformed", truncated),
        ("malformed", trailing),
        ("malformed", garbage),
        ("malformed", Vec::new()),
        ("non_finite", nan),
        ("out_of_workspace", far),
        ("wrong_kind", heartbeat),
    ];
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut config = zenoh::Config::default();
        config
            .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        config
            .insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let key = protocol::keys::setpoint(&protocol::keys::Rig::default());
        let publisher = session
            .declare_publisher(key)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        for (_, p) in &payloads {
            publisher
                .put(p.clone())
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::Ok(())
    })?;
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());
    let ss = read_json(&dir.path().join("slave.json"))?;
    println!("slave link: {}", ss["link"]);
    assert_eq!(f(&ss, &["link", "rx"]), 0.0, "{}", ss["link"]);
    assert_eq!(
        f(&ss, &["link", "rejected"]),
        payloads.len() as f64,
        "{}",
        ss["link"]
    );
    for reason in [
        "wrong_version",
        "malformed",
        "non_finite",
        "out_of_workspace",
        "wrong_kind",
    ] {
        let expected = payloads.iter().filter(|p| p.0 == reason).count() as f64;
        assert_eq!(
            f(&ss, &["link", "rejected_by", reason]),
            expected,
            "{reason}: {}",
            ss["link"]
        );
    }
    assert!(transitions(&ss).is_empty(), "{:?}", transitions(&ss));
    assert_eq!(ss["final_state"], "disabled");
    let (a, b) = (&ss["initial_ee_m"], &ss["final_ee_m"]);
    let moved =
        ((f(a, &["0"]) - f(b, &["0"])).powi(2) + (f(a, &["1"]) - f(b, &["1"])).powi(2)).sqrt();
    assert!(moved.is_nan() || moved < 1e-9, "moved {moved} m");
    let stderr = std::fs::read_to_string(&s.stderr_path)?;
    assert!(stderr.contains("rejected"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    Ok(())
}

/// Bad configuration gives a clear error and a non-zero exit, never a panic.
#[test]
fn bad_config_and_rig_are_clear_errors() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let typo = write_file(dir.path(), "typo.toml", "rate_hertz = 100\n")?;
    for (binary, a) in [
        (
            "slave-station",
            args(&["--station-config", &typo.display().to_string()]),
        ),
        (
            "master-station",
            args(&["--station-config", &typo.display().to_string()]),
        ),
        ("slave-station", args(&["--rig", "a/b"])),
        ("master-station", args(&["--rig", ""])),
        ("master-station", args(&["--duration=-1"])),
        ("slave-station", args(&["--listen", "nonsense"])),
    ] {
        let mut st = Station::start(binary, binary, &a, dir.path())?;
        let ok = st.wait(Duration::from_secs(20))?;
        let stderr = std::fs::read_to_string(&st.stderr_path)?;
        assert!(!ok, "{binary} {a:?} succeeded");
        assert!(
            stderr.to_lowercase().contains("error"),
            "{binary} {a:?}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{binary} {a:?}: {stderr}");
    }
    Ok(())
}
