//! The `noisy-host` command line: help, usage errors, exit codes, the JSON outputs and the
//! signal path. Every load here is `quiet` or tiny, and every assertion has a wide margin.

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::thread;
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_noisy-host");

fn run(args: &[&str]) -> Output {
    Command::new(EXE)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("noisy-host does not run: {e}"))
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn temp_path(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("noisy-host-cli-{tag}-{}.json", std::process::id()))
}

#[test]
fn help_explains_every_subcommand_and_option() {
    let top = run(&["--help"]);
    assert!(top.status.success());
    let top = text(&top.stdout);
    for sub in ["baseline", "run", "load"] {
        assert!(top.contains(sub), "{top}");
    }
    let baseline = run(&["baseline", "--help"]);
    assert!(baseline.status.success());
    let baseline = text(&baseline.stdout);
    for needle in [
        "--duration",
        "seconds",
        "--rate-hz",
        "Hz",
        "--json",
        "microseconds",
    ] {
        assert!(
            baseline.contains(needle),
            "baseline --help lacks {needle}:\n{baseline}"
        );
    }
    let load_options = [
        "--profile",
        "--hogs",
        "--hog-duty",
        "--steal",
        "--steal-ms",
        "--steal-every-ms",
        "--stall",
        "--stall-ms",
        "--stall-every-ms",
        "--seed",
        "--probe-rate-hz",
        "milliseconds",
        "--report",
    ];
    for sub in ["run", "load"] {
        let out = run(&[sub, "--help"]);
        assert!(out.status.success(), "{sub} --help failed");
        let help = text(&out.stdout);
        for needle in load_options {
            assert!(
                help.contains(needle),
                "{sub} --help lacks {needle}:\n{help}"
            );
        }
    }
    assert!(text(&run(&["load", "--help"]).stdout).contains("--duration"));
}

#[test]
fn bad_values_are_usage_errors_not_panics() {
    for args in [
        &["load", "--hogs", "1", "--hog-duty", "2"][..],
        &["load", "--steal", "--steal-ms", "30..2"],
        &["load", "--profile", "nope"],
        &["load", "--no-such-flag"],
        &["load", "--hog-duty", "0.5"],
        &["load", "--stall", ""],
        &[
            "load",
            "--steal",
            "--steal-ms",
            "20..30",
            "--steal-every-ms",
            "5",
        ],
        &["baseline", "--duration", "0"],
        &["baseline", "--rate-hz", "0"],
        &["run", "--profile", "quiet"],
        &["run", "--profile", "quiet", "--hog-duty", "2", "--", "true"],
    ] {
        let out = run(args);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains("error"), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn run_passes_on_the_exit_code() {
    let ok = run(&["run", "--profile", "quiet", "--", "true"]);
    assert_eq!(ok.status.code(), Some(0), "{}", text(&ok.stderr));
    let stderr = text(&ok.stderr);
    assert!(
        stderr.contains("no load") && stderr.contains("bare 1 kHz loop"),
        "{stderr}"
    );

    let fail = run(&["run", "--profile", "quiet", "--", "false"]);
    assert_eq!(fail.status.code(), Some(1), "{}", text(&fail.stderr));

    let three = run(&["run", "--profile", "quiet", "--", "sh", "-c", "exit 3"]);
    assert_eq!(three.status.code(), Some(3));

    let killed = run(&["run", "--profile", "quiet", "--", "sh", "-c", "kill -9 $$"]);
    assert_eq!(killed.status.code(), Some(1));
    assert!(text(&killed.stderr).contains("killed by SIGKILL"));

    let missing = run(&["run", "--", "/nonexistent/noisy-host-test-cmd"]);
    assert_eq!(
        missing.status.code(),
        Some(127),
        "{}",
        text(&missing.stderr)
    );
}

#[test]
fn run_writes_the_json_report() {
    let path = temp_path("run");
    let p = path.to_str().expect("utf-8 temp path");
    let out = run(&[
        "run",
        "--hogs",
        "1",
        "--hog-duty",
        "0.2",
        "--seed",
        "7",
        "--report",
        p,
        "--",
        "sleep",
        "0.2",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("report file"))
            .expect("report is JSON");
    let _ = std::fs::remove_file(&path);
    assert_eq!(json["exit_code"], 0);
    assert_eq!(json["seed"], 7);
    assert_eq!(json["command"][0], "sleep");
    assert_eq!(json["hogs"]["threads"], 1);
    assert!(
        json["probe"]["ticks"].as_u64().expect("ticks") > 0,
        "{json}"
    );
    for key in ["p50_us", "p99_us", "p99_9_us", "max_us", "late_ticks"] {
        assert!(json["probe"][key].is_number(), "{key}: {json}");
    }
}

#[test]
fn baseline_json_has_the_keys() {
    let out = run(&["baseline", "--duration", "0.2", "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("baseline JSON");
    for key in [
        "p50_us",
        "p99_us",
        "p99_9_us",
        "max_us",
        "ticks",
        "late_ticks",
    ] {
        assert!(json[key].is_number(), "{key}: {json}");
    }
    // 0.2 s at 1 kHz is 200 deadlines: each one is a tick or was skipped after a late one.
    let ticks = json["ticks"].as_u64().expect("ticks");
    let missed = json["missed_periods"].as_u64().expect("missed_periods");
    assert_eq!(ticks + missed, 200, "{json}");
    let p50 = json["p50_us"].as_f64().expect("p50");
    let max = json["max_us"].as_f64().expect("max");
    assert!(0.0 <= p50 && p50 <= max, "{json}");

    let line = run(&["baseline", "--duration", "0.1"]);
    assert!(line.status.success());
    let line = text(&line.stdout);
    assert!(
        line.starts_with("bare 1 kHz sleep loop, 0.1 s: lateness p50"),
        "{line}"
    );
}

#[test]
fn load_stops_on_sigterm_and_reports() {
    let path = temp_path("load");
    let child = Command::new(EXE)
        .args(["load", "--hogs", "1", "--hog-duty", "0.1", "--report"])
        .arg(&path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn noisy-host load");
    let pid = child.id();
    // It has no --duration: only the signal ends it. Its signal handlers are in place once the
    // load's threads exist (main, hog, probe), so wait for those rather than for luck.
    let threads = || std::fs::read_dir(format!("/proc/{pid}/task")).map_or(0, |d| d.count());
    let started = Instant::now();
    while threads() < 3 && started.elapsed() < Duration::from_secs(10) {
        thread::sleep(Duration::from_millis(5));
    }
    assert!(threads() >= 3, "noisy-host load did not start its threads");
    noisy_host::send_termination(pid, noisy_host::Termination::Terminate).expect("SIGTERM");
    let t0 = Instant::now();
    let out = child.wait_with_output().expect("wait");
    let stderr = text(&out.stderr);
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("stopped by SIGTERM"), "{stderr}");
    assert!(stderr.contains("1 hog at duty 0.10"), "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("report file"))
            .expect("report is JSON");
    let _ = std::fs::remove_file(&path);
    assert_eq!(json["ended_by"], "SIGTERM");
}

#[test]
fn load_with_duration_ends_by_itself() {
    let t0 = Instant::now();
    let out = run(&["load", "--profile", "quiet", "--duration", "0.2"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(t0.elapsed() < Duration::from_secs(5));
    assert!(text(&out.stderr).contains("noisy-host load, 0.2 s"));
}
