//! The `slave-station` binary's command line: help, the default configuration, and clear
//! errors. (Having an integration test here also makes `cargo test` build the binary, which
//! the station integration tests in `tests/` run.)

use std::process::Command;

fn run(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slave-station"))
        .args(args)
        .output()
        .expect("slave-station runs")
}

#[test]
fn help_lists_the_station_and_zenoh_flags() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for flag in [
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
fn default_config_prints_and_typos_are_rejected() {
    let o = run(&["--print-default-config"]);
    assert!(o.status.success());
    let dir = std::env::temp_dir().join(format!("slave-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let file = dir.join("slave.toml");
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
