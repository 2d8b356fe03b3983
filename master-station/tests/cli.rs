//! The `master-station` binary's command line: help, the default configuration, and clear
//! errors. (Having an integration test here also makes `cargo test` build the binary, which
//! the station integration tests in `tests/` run.)

use cli_checks::Station;

const MASTER: Station = Station::new(env!("CARGO_BIN_EXE_master-station"));

#[test]
fn help_lists_the_station_and_zenoh_flags() {
    MASTER.assert_help_lists(&["--controller"]);
}

#[test]
fn default_config_prints_and_loads_back() {
    MASTER.assert_default_config_loads_and_typos_fail();
}

#[test]
fn zenoh_mode_and_controller_are_separate_flags() {
    let o = MASTER.run(&["--controller", "nonsense"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("tmi"));
    let o = MASTER.run(&["--mode", "nonsense"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("peer"));
}

#[test]
fn unreachable_slave_endpoint_is_reported_and_nothing_engages() {
    // Nothing listens on port 1 of the loopback: the master must stay disengaged and say why.
    let summary = MASTER.temp_dir("unreachable").join("summary.json");
    let o = MASTER.run(&[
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
