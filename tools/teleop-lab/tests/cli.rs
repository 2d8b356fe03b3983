//! `teleop-lab`'s command line: help, the scenario list, and clear errors (a message, exit 1
//! or 2, no panic, nothing run) for bad arguments. Running the scenarios is `tests/quick.rs`.

use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teleop-lab"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("teleop-lab runs")
}

fn assert_error(args: &[&str], code: i32, expect: &str) {
    let o = run(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{args:?}: {stderr}");
    assert!(
        stderr.contains(expect),
        "{args:?}: stderr lacks {expect:?}: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
}

#[test]
fn help_names_the_subcommands_and_the_exit_codes() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for word in ["matrix", "list", "Exit status", "3 when"] {
        assert!(text.contains(word), "--help lacks {word:?}: {text}");
    }
    let o = run(&["matrix", "--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    for word in [
        "--out",
        "--quick",
        "--only",
        "--keep",
        "--margins",
        "under-load",
    ] {
        assert!(text.contains(word), "matrix --help lacks {word:?}: {text}");
    }
}

#[test]
fn the_list_names_every_scenario_once() {
    for quick in [false, true] {
        let args: &[&str] = if quick {
            &["list", "--quick", "--json"]
        } else {
            &["list", "--json"]
        };
        let o = run(args);
        assert!(o.status.success());
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
        let names: Vec<&str> = v
            .as_array()
            .expect("a list")
            .iter()
            .filter_map(|s| s["name"].as_str())
            .collect();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
        assert!(names.contains(&"tcp-master-kill-tmi"), "{names:?}");
    }
}

#[test]
fn bad_arguments_are_clear_errors_and_run_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("lab");
    let out = out.to_str().expect("utf-8 path");
    assert_error(&["matrix"], 2, "--out");
    assert_error(
        &["matrix", "--out", out, "--only", "no-such"],
        1,
        "no scenario matches",
    );
    assert_error(
        &["matrix", "--out", out, "--baseline-s", "99"],
        1,
        "--baseline-s 99",
    );
    assert_error(&["matrix", "--out", out, "--margins", "loose"], 2, "loose");
    assert_error(&["nonsense"], 2, "nonsense");
    assert!(
        !dir.path().join("lab").exists(),
        "a failed start wrote {out}"
    );
}
