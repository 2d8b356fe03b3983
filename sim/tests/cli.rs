//! The `sim` binary end to end: determinism, the report's keys, and clear errors on bad input.

use std::path::PathBuf;
use std::process::{Command, Output};

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(args)
        .output()
        .expect("the sim binary runs")
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sim-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn paper_run_is_bit_identical_twice_and_has_every_key() {
    let a = tmpdir("paper-a");
    let b = tmpdir("paper-b");
    for d in [&a, &b] {
        let o = sim(&["paper", "--quiet", "--out", d.to_str().expect("utf-8")]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let ja = std::fs::read(a.join("report.json")).expect("report.json");
    let jb = std::fs::read(b.join("report.json")).expect("report.json");
    assert!(ja == jb, "two runs gave different report.json");
    for f in [
        "report.md",
        "fig5_ellipsoids.svg",
        "fig5_convergence.svg",
        "fig6_workspaces.svg",
        "fig7_ellipses.svg",
        "fig8_effort.svg",
        "fig8_effort_gap.svg",
    ] {
        let da = std::fs::read(a.join(f)).expect(f);
        assert!(
            da == std::fs::read(b.join(f)).expect(f),
            "{f} differs between runs"
        );
        assert!(da.len() > 1000, "{f} is nearly empty");
    }
    let r: serde_json::Value = serde_json::from_slice(&ja).expect("valid JSON");
    for k in [
        "teleop_area_before",
        "teleop_area_after",
        "area_increase_pct",
        "nu_before",
        "nu_after",
        "ee_drift_max_m",
    ] {
        assert!(r["fig5"][k].is_number(), "fig5.{k}");
    }
    assert!(r["fig5"]["ee_drift_max_m"].as_f64().expect("number") < 1e-6);
    for s in ["tmi", "yoshikawa", "rehab"] {
        let sc = &r["trajectory"]["scenarios"][s];
        for k in [
            "mean_teleop_area",
            "mean_master_area",
            "mean_nu",
            "effort_j",
            "completion_time_s",
            "tracking_error_mean_m",
            "tracking_error_max_m",
            "joint_limit_violations",
        ] {
            assert!(
                sc[k].is_number(),
                "trajectory.scenarios.{s}.{k} = {}",
                sc[k]
            );
        }
        assert_eq!(
            sc["joint_limit_violations"].as_u64(),
            Some(0),
            "{s} crossed a limit"
        );
    }
}

#[test]
fn metrics_prints_one_json_object() {
    let o = sim(&[
        "metrics",
        "--master-q",
        "-0.63,0.25,0.28,0.09",
        "--slave-at-master",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    for k in [
        "master_me",
        "slave_me",
        "penalty_master",
        "yoshikawa",
        "nu",
        "grad_nu",
        "grad_yoshikawa",
        "teleop_me",
        "teleop_area",
    ] {
        assert!(!v[k].is_null(), "{k} missing");
    }
    // The slave sits at the master's end-effector.
    assert!(
        (v["slave_ee_m"][0].as_f64().expect("x") - v["master_ee_m"][0].as_f64().expect("x")).abs()
            < 1e-9
    );
    let o = sim(&[
        "metrics",
        "--master-q",
        "-0.63,0.25,0.28,0.09",
        "--slave-theta",
        "0,0.4",
        "--no-penalty",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert_eq!(v["penalty_master"][0].as_f64(), Some(1.0));
}

#[test]
fn trajectory_runs_a_csv_path() {
    let d = tmpdir("traj");
    let f = d.join("line.csv");
    std::fs::write(&f, "x,y\n0.50,-0.10\n0.55,-0.05\n").expect("write");
    let o = sim(&[
        "trajectory",
        "--path",
        f.to_str().expect("utf-8"),
        "--mode",
        "tmi",
        "--speed",
        "0.05",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    assert!(v["completion_time_s"].as_f64().is_some_and(|t| t > 1.0));
    assert!(
        v["tracking_error_max_m"]
            .as_f64()
            .is_some_and(|e| e < 0.005)
    );
}

#[test]
fn bad_input_gets_a_clear_error_and_no_panic() {
    let d = tmpdir("bad");
    let good = d.join("good.csv");
    std::fs::write(&good, "0.50,-0.10\n0.55,-0.05\n").expect("write");
    let malformed = d.join("malformed.csv");
    std::fs::write(&malformed, "0.50,-0.10\n0.55;-0.05\n").expect("write");
    let nan = d.join("nan.csv");
    std::fs::write(&nan, "0.50,-0.10\nNaN,-0.05\n").expect("write");
    let far = d.join("far.csv");
    std::fs::write(&far, "0.50,-0.10\n1.50,-0.05\n").expect("write");
    let g = good.to_str().expect("utf-8");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["trajectory", "--path", g, "--mode", "fast"],
            "invalid value 'fast'",
        ),
        (
            vec![
                "trajectory",
                "--path",
                malformed.to_str().expect("utf-8"),
                "--mode",
                "tmi",
            ],
            "expected `x,y`",
        ),
        (
            vec![
                "trajectory",
                "--path",
                nan.to_str().expect("utf-8"),
                "--mode",
                "tmi",
            ],
            "not finite",
        ),
        (
            vec![
                "trajectory",
                "--path",
                far.to_str().expect("utf-8"),
                "--mode",
                "rehab",
            ],
            "not reachable",
        ),
        (
            vec![
                "trajectory",
                "--path",
                "/nonexistent/p.csv",
                "--mode",
                "tmi",
            ],
            "cannot read path file",
        ),
        (
            vec![
                "trajectory",
                "--path",
                g,
                "--mode",
                "tmi",
                "--q0",
                "3,0,0,0",
            ],
            "outside its limits",
        ),
        (
            vec!["trajectory", "--path", g, "--mode", "tmi", "--speed", "NaN"],
            "--speed",
        ),
        (
            vec![
                "metrics",
                "--master-q",
                "-0.63,0.25,NaN,0.09",
                "--slave-at-master",
            ],
            "not a finite number",
        ),
        (
            vec![
                "metrics",
                "--master-q",
                "-0.63,0.25,0.28",
                "--slave-at-master",
            ],
            "takes 4",
        ),
        (
            vec![
                "metrics",
                "--master-q",
                "2.5,0.25,0.28,0.09",
                "--slave-at-master",
            ],
            "outside the master's limits",
        ),
        (
            vec![
                "metrics",
                "--master-q",
                "-0.63,0.25,0.28,0.09",
                "--slave-at-master",
                "--kp",
                "-1",
            ],
            "--kp",
        ),
        (
            vec!["metrics", "--master-q", "-0.63,0.25,0.28,0.09"],
            "required",
        ),
    ];
    for (args, needle) in cases {
        let o = sim(&args);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
        assert!(
            err.contains(needle),
            "{args:?}: expected {needle:?} in {err:?}"
        );
    }
}
