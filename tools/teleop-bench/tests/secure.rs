//! The `secure` variant end to end, briefly: the bench makes a secure profile of its own, the
//! bare ping-pong on it measures round trips (so its access control lets the master's and the
//! slave's certificates use the setpoint and slave-state keys), the stations engage on it
//! with `--require-secure`, and the report carries the cost line. What the figures are is a
//! measurement (the README's), not asserted here.

use std::process::Command;

#[test]
fn the_secure_variant_measures_the_bare_ping_pong_and_the_stations_on_the_profile() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let out = dir.path().join("bench.json");
    let run = Command::new(env!("CARGO_BIN_EXE_teleop-bench"))
        .args([
            "--variants",
            "default,secure",
            "--duration",
            "2",
            "--warmup",
            "0.5",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("running teleop-bench");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "teleop-bench failed:\n{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("the JSON report"))
            .expect("valid JSON");
    let median = &json["variants"]["secure"]["median"];
    let get = |k: &str| median[k].as_f64().unwrap_or(f64::NAN);
    // 2 s at 1 kHz: 1500 round trips after the warm-up if none were lost; a noisy host loses
    // some, none of them should lose most.
    let bare = get("bare Zenoh secure (QUIC, mTLS) RTT p50 (us)");
    assert!(bare.is_finite() && bare > 0.0, "bare secure p50: {bare}");
    let matched = get("matched samples");
    assert!(
        matched >= 500.0,
        "matched samples of the secure stations: {matched}"
    );
    // The default variant against the same run has no secure delta of its own.
    let default = &json["variants"]["default"]["median"];
    assert!(
        default["(RTT - wait) p50 - bare secure p50 (us)"].is_null(),
        "{default}"
    );
    let md = std::fs::read_to_string(out.with_extension("md")).expect("the Markdown report");
    assert!(md.contains("Cost of the secure profile"), "{md}");
}
