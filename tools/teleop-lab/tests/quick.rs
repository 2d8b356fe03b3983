//! The quick fault matrix in `cargo test`: each scenario of `teleop-lab matrix --quick` runs
//! the real stations through the relay and must pass every check of its expected behaviour,
//! judged with the margins for a loaded host (CI runs these tests a second time under
//! `noisy-host --profile noisy`). The full matrix runs outside CI (`teleop-lab matrix`), its
//! latest report committed under `docs/results/`.

use anyhow::{Context, Result, bail};
use integration_tests::{diagnose, serial};
use teleop_lab::matrix::run_one;
use teleop_lab::metrics::Margins;
use teleop_lab::report::Verdict;
use teleop_lab::scenario::matrix;

/// Every quick scenario has a test below.
const TESTED: &[&str] = &[
    "tcp-delay-0",
    "tcp-delay-100",
    "tcp-delay-100-jitter-10",
    "tcp-delay-step-150",
    "udp-loss-5",
    "tcp-reset-1",
    "udp-reset-1",
    "tcp-partition-up-2",
    "tcp-partition-0.2",
    "tcp-master-kill-tmi",
    "tcp-master-pause-tmi",
    "tcp-slave-restart-tmi",
    "tcp-relay-kill",
];

fn quick(name: &str) -> Result<()> {
    let _serial = serial();
    let s = matrix(true)
        .into_iter()
        .find(|s| s.name == name)
        .with_context(|| format!("no quick scenario {name}"))?;
    let dir = tempfile::tempdir()?;
    let (r, _) = run_one(&s, dir.path(), Margins::UNDER_LOAD);
    let m = &r.metrics;
    println!(
        "{name}: tracking {:.2} / {:.2} mm (speed x delay {:.2} mm), HOLD {} ({:.2} s; {} false, \
         {} on host stalls), detect {:.1} ms (budget up to {:.1}), re-armed {:.0} ms, ENABLED \
         {:.0} ms after the link's return, stale rejected {} applied {}, lost {}, playout {:.1} ms",
        m.tracking_error_m.mean * 1e3,
        m.tracking_error_m.max * 1e3,
        m.speed_x_delay_m * 1e3,
        m.hold_entries,
        m.hold_s,
        m.false_holds,
        m.host_holds,
        m.detect_ms_max,
        m.budget_ms_max,
        m.rearm_ms_max,
        m.recovery_ms_max,
        m.messages.stale_rejected,
        m.stale_applied,
        m.messages.lost,
        m.playout_ms_max,
    );
    for c in &r.checks {
        println!(
            "  [{}] {}: {}",
            if c.pass { "ok" } else { "FAILED" },
            c.expect,
            c.measured
        );
    }
    match r.verdict {
        Verdict::Pass => Ok(()),
        Verdict::Fail => bail!("{name} failed a check\n{}", diagnose(dir.path())),
        Verdict::Error => bail!(
            "{name} could not be run: {}\n{}",
            r.error.unwrap_or_default(),
            diagnose(dir.path())
        ),
    }
}

#[test]
fn every_quick_scenario_is_tested() {
    let mut quick: Vec<String> = matrix(true).into_iter().map(|s| s.name).collect();
    let mut tested: Vec<String> = TESTED.iter().map(|s| (*s).to_owned()).collect();
    quick.sort();
    tested.sort();
    assert_eq!(quick, tested);
}

#[test]
fn constant_delay_of_100_ms_holds_nothing_and_rejects_nothing() -> Result<()> {
    quick("tcp-delay-100")
}

#[test]
fn a_clean_link_holds_nothing() -> Result<()> {
    quick("tcp-delay-0")
}

#[test]
fn jitter_is_played_out_without_a_hold() -> Result<()> {
    quick("tcp-delay-100-jitter-10")
}

#[test]
fn a_step_of_the_delay_holds_at_most_a_second() -> Result<()> {
    quick("tcp-delay-step-150")
}

#[test]
fn udp_loss_of_5_percent_holds_nothing() -> Result<()> {
    quick("udp-loss-5")
}

#[test]
fn a_tcp_reset_holds_and_recovers() -> Result<()> {
    quick("tcp-reset-1")
}

#[test]
fn a_udp_reset_holds_and_recovers() -> Result<()> {
    quick("udp-reset-1")
}

#[test]
fn a_one_way_partition_holds_and_heals() -> Result<()> {
    quick("tcp-partition-up-2")
}

#[test]
fn a_backlog_flushed_after_a_short_partition_is_rejected() -> Result<()> {
    quick("tcp-partition-0.2")
}

#[test]
fn a_killed_and_restarted_master_brings_the_pair_back() -> Result<()> {
    quick("tcp-master-kill-tmi")
}

#[test]
fn a_paused_master_holds_the_slave_and_resumes() -> Result<()> {
    quick("tcp-master-pause-tmi")
}

#[test]
fn a_restarted_slave_comes_back() -> Result<()> {
    quick("tcp-slave-restart-tmi")
}

#[test]
fn a_killed_relay_is_a_link_cut_and_nothing_worse() -> Result<()> {
    quick("tcp-relay-kill")
}
