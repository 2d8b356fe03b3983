//! The `master-station` binary's command line: help, the default configuration, and clear
//! errors. (Having an integration test here also makes `cargo test` build the binary, which
//! the station integration tests in `tests/` run.)

use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_master-station"))
        .args(args)
        .output()
        .expect("master-station runs")
}

#[test]
fn help_lists_the_station_and_zenoh_flags() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for flag in [
        "--controller",
        "--mode",
        "--connect",
        "--listen",
        "--rig",
        "--record",
        "--summary",
        "--duration",
    ] {
        assert!(text.contains(flag), "--help lacks {flag}");
    }
}

#[test]
fn default_config_prints_and_loads_back() {
    let o = run(&["--print-default-config"]);
    assert!(o.status.success());
    let dir = std::env::temp_dir().join(format!("master-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("master.toml");
    std::fs::write(&file, &o.stdout).expect("write");
    let file_s = file.to_str().expect("utf-8");
    let again = run(&["--station-config", file_s, "--print-default-config"]);
    assert!(
        again.status.success(),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    let typo = String::from_utf8_lossy(&o.stdout).replacen("rate_hz", "rate_hzz", 1);
    std::fs::write(&file, typo).expect("write");
    let bad = run(&["--station-config", file_s, "--duration", "0.1"]);
    assert!(!bad.status.success());
    assert!(!String::from_utf8_lossy(&bad.stderr).contains("panicked"));
}

#[test]
fn zenoh_mode_and_controller_are_separate_flags() {
    let o = run(&["--controller", "nonsense"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("tmi"));
    let o = run(&["--mode", "nonsense"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("peer"));
}

#[test]
fn unreachable_slave_endpoint_is_reported_and_nothing_engages() {
    // Nothing listens on port 1 of the loopback: the master must stay disengaged and say why.
    let dir = std::env::temp_dir().join(format!("master-unreachable-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let summary = dir.join("summary.json");
    let o = run(&[
        "--connect",
        "tcp/127.0.0.1:1",
        "--duration",
        "3",
        "--summary",
        summary.to_str().expect("utf-8"),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("no slave state received"), "{stderr}");
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&summary).expect("summary")).expect("JSON");
    assert_eq!(s["final_state"], "disabled", "{s}");
    assert_eq!(
        s["state_transitions"].as_array().map(Vec::len),
        Some(0),
        "{s}"
    );
}
