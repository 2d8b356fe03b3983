//! The `teleop-ctl` operator console's command line: help, and clear errors (non-zero exit, a
//! message, no panic) for bad arguments and for a rig nobody listens on. Sending to real
//! stations is tested end to end in `tests/tests/operator.rs`.

use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teleop-ctl"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("teleop-ctl runs")
}

fn assert_clear_error(args: &[&str], expect: &str) {
    let o = run(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} succeeded");
    assert!(
        stderr.to_lowercase().contains(&expect.to_lowercase()),
        "{args:?}: stderr lacks {expect:?}: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
}

#[test]
fn help_lists_every_subcommand_and_the_network_flags() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for word in [
        "engage",
        "disengage",
        "clutch",
        "reset",
        "mode",
        "watch",
        "--connect",
        "--listen",
        "--mode",
        "--config",
        "--rig",
        "--timeout-ms",
    ] {
        assert!(text.contains(word), "--help lacks {word}");
    }
    let o = run(&["mode", "--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for m in ["tmi", "yoshikawa", "none"] {
        assert!(text.contains(m), "mode --help lacks {m}");
    }
}

#[test]
fn bad_arguments_are_clear_errors() {
    assert_clear_error(&[], "usage");
    assert_clear_error(&["launch"], "unrecognized subcommand");
    assert_clear_error(&["clutch"], "<ACTION>");
    assert_clear_error(&["clutch", "grab"], "press");
    assert_clear_error(&["mode", "fast"], "yoshikawa");
    assert_clear_error(&["engage", "now"], "unexpected argument");
    assert_clear_error(&["--timeout-ms=-5", "engage"], "timeout-ms");
    assert_clear_error(&["--rig", "a/b", "engage"], "invalid rig name");
    assert_clear_error(&["--rig", "", "reset"], "invalid rig name");
    assert_clear_error(&["--mode", "satellite", "engage"], "peer");
    assert_clear_error(&["--cfg", "no-colon", "engage"], "KEY:VALUE");
    assert_clear_error(&["watch", "--duration=-1"], "positive");
    assert_clear_error(&["watch", "--duration", "NaN"], "positive");
    assert_clear_error(&["--listen", "nonsense", "engage"], "zenoh");
}

#[test]
fn a_command_nobody_subscribes_to_is_not_sent_and_fails() {
    // Nothing listens on port 1 of the loopback.
    let o = run(&[
        "--connect",
        "tcp/127.0.0.1:1",
        "--timeout-ms",
        "300",
        "engage",
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(stderr.contains("not sent"), "{stderr}");
    assert!(
        stderr.contains("teleop/default/operator/command"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}
