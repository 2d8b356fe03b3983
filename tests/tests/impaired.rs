//! The pair on impaired links: the real stations with `teleop-relay` between them (the slave
//! listens, the relay forwards to it, the master dials the relay), each scenario seeded and a
//! few seconds long. What the stations did is read from their summaries after they stop by
//! themselves; the relay's summary says what it did to the link.
//!
//! No monitor session is linked here: a third zenoh peer connected to both stations could
//! carry their traffic around the relay.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use integration_tests::{
    SLAVE_NEAR_START_TOML, Station, diagnosed, free_port, num, read_json, serial, start_master,
    start_slave, transitions, write_file,
};

/// How long the slave runs; the master stops 1.5 s earlier.
const SLAVE_S: f64 = 10.0;
const MASTER_S: f64 = SLAVE_S - 1.5;

struct Outcome {
    slave: serde_json::Value,
    master: serde_json::Value,
    relay: serde_json::Value,
}

/// Runs the pair over a relay started with `relay_args` (besides its endpoints, seed and
/// summary); `slave_toml` is added to the slave's config; both stations are told the link's
/// round trip is at most `rtt_ms` (`--link-rtt-ms`: zenoh's open timeout must fit it).
fn run(dir: &Path, relay_args: &[&str], slave_toml: &str, rtt_ms: u32) -> Result<Outcome> {
    run_over("tcp", dir, relay_args, slave_toml, rtt_ms)
}

/// [`run`] over `proto` (`tcp` or `udp`). Over UDP the slave also listens on TCP (the harness
/// waits for that port) and the master's TCP endpoint leads nowhere: only the UDP path through
/// the relay carries the pair.
fn run_over(
    proto: &str,
    dir: &Path,
    relay_args: &[&str],
    slave_toml: &str,
    rtt_ms: u32,
) -> Result<Outcome> {
    let rtt = rtt_ms.to_string();
    let slave_port = free_port()?;
    let relay_port = free_port()?;
    let (slave_udp, master_udp) = (
        format!("udp/127.0.0.1:{slave_port}"),
        format!("udp/127.0.0.1:{relay_port}"),
    );
    let mut slave_args = vec!["--link-rtt-ms", rtt.as_str()];
    let mut master_args = slave_args.clone();
    if proto == "udp" {
        slave_args.extend(["--listen", slave_udp.as_str()]);
        master_args.extend(["--connect", master_udp.as_str()]);
    }
    let toml = format!("{SLAVE_NEAR_START_TOML}{slave_toml}");
    let mut slave = start_slave(dir, slave_port, SLAVE_S, &toml, &slave_args)?;
    slave.wait_listening(slave_port, Duration::from_secs(20))?;
    let mut args: Vec<String> = [
        "--listen",
        &format!("{proto}/127.0.0.1:{relay_port}"),
        "--forward",
        &format!("{proto}/127.0.0.1:{slave_port}"),
        "--seed",
        "7",
        "--summary",
        &dir.join("relay.json").display().to_string(),
        "--duration",
        &(SLAVE_S + 1.0).to_string(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    args.extend(relay_args.iter().map(|s| (*s).to_owned()));
    let mut relay = Station::start("teleop-relay", "relay", &args, dir)?;
    let master_tcp_port = if proto == "udp" {
        std::thread::sleep(Duration::from_millis(300));
        free_port()? // nothing listens there
    } else {
        relay.wait_listening(relay_port, Duration::from_secs(10))?;
        relay_port
    };
    let mut master = start_master(dir, master_tcp_port, MASTER_S, "master", &master_args)?;
    for (s, secs) in [
        (&mut master, MASTER_S),
        (&mut slave, SLAVE_S),
        (&mut relay, 2.0),
    ] {
        if !s.wait(Duration::from_secs_f64(secs + 30.0))? {
            bail!("{} did not stop by itself", s.name);
        }
    }
    Ok(Outcome {
        slave: read_json(&dir.join("slave.json"))?,
        master: read_json(&dir.join("master.json"))?,
        relay: read_json(&dir.join("relay.json")).context("the relay's summary")?,
    })
}

/// When the slave first entered ENABLED, s (slave clock).
fn first_enabled(s: &serde_json::Value) -> Option<f64> {
    transitions(s)
        .into_iter()
        .find(|t| t.1 == "enabled")
        .map(|t| t.3)
}

/// The slave's HOLD entries and the time it spent in HOLD between `from_s` and `to_s`.
fn holds_between(s: &serde_json::Value, from_s: f64, to_s: f64) -> (usize, f64) {
    let tr = transitions(s);
    let mut entries = 0;
    let mut held = 0.0;
    for (i, t) in tr.iter().enumerate() {
        if t.1 == "hold" && t.3 > from_s && t.3 < to_s {
            entries += 1;
            let end = tr.get(i + 1).map_or(to_s, |n| n.3).min(to_s);
            held += end - t.3;
        }
    }
    (entries, held)
}

/// The end of the window in which the master still runs (slave clock), with a margin.
fn master_window_end() -> f64 {
    MASTER_S - 0.5
}

fn stale(s: &serde_json::Value) -> f64 {
    let v = num(s, &["link", "rejected_by", "stale"]);
    if v.is_nan() { 0.0 } else { v }
}

#[test]
fn constant_delay_of_100_ms_each_way_holds_nothing_and_rejects_nothing() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let o = run(dir, &["--delay-ms", "100"], "", 250)?;
        let Some(t_en) = first_enabled(&o.slave) else {
            bail!("the slave never reached ENABLED");
        };
        let (holds, _) = holds_between(&o.slave, t_en, master_window_end());
        let rtt_ms = num(&o.master, &["link", "latency_us", "p50"]) / 1e3;
        let up_ms = num(&o.relay, &["directions", "up", "delay_ms", "p50"]);
        println!(
            "ENABLED at {t_en:.2} s; {holds} HOLD after it; round trip p50 {rtt_ms:.1} ms; relay \
             up delay p50 {up_ms:.2} ms; {} stale",
            stale(&o.slave)
        );
        if holds != 0 {
            bail!("{holds} HOLD(s) once ENABLED on a constant delay");
        }
        if stale(&o.slave) != 0.0 {
            bail!(
                "{} setpoints rejected as stale on a constant delay",
                stale(&o.slave)
            );
        }
        // 2 x 100 ms, plus a tick, plus whatever a noisy host adds (one-sided).
        if !(199.0..=300.0).contains(&rtt_ms) {
            bail!("round trip p50 {rtt_ms} ms, expected 200 ms and a little more");
        }
        if !(100.0..=110.0).contains(&up_ms) {
            bail!("the relay delayed by {up_ms} ms (p50), asked for 100 ms");
        }
        Ok(())
    })
}

#[test]
fn jitter_is_played_out_without_a_hold() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let args = [
            "--delay-ms",
            "20",
            "--jitter-ms",
            "8",
            "--jitter-distribution",
            "normal",
        ];
        let o = run(dir, &args, "", 120)?;
        let Some(t_en) = first_enabled(&o.slave) else {
            bail!("the slave never reached ENABLED on a jittery link");
        };
        let (holds, _) = holds_between(&o.slave, t_en, master_window_end());
        let playout_max = num(&o.slave, &["playout", "stats", "delay_ms_max"]);
        let held_p50_ms = num(&o.slave, &["playout", "held_us", "p50"]) / 1e3;
        let jitter_p99 = num(&o.relay, &["directions", "up", "delay_ms", "p99"])
            - num(&o.relay, &["directions", "up", "delay_ms", "p50"]);
        println!(
            "ENABLED at {t_en:.2} s; {holds} HOLD after it; playout up to {playout_max:.1} ms, \
             held p50 {held_p50_ms:.1} ms; the relay's delay p99 - p50 {jitter_p99:.1} ms"
        );
        if t_en > 6.0 {
            bail!("ENABLED only at {t_en} s: alignment struggled with the jitter");
        }
        if holds != 0 {
            bail!("{holds} false HOLD(s) on a jittery link");
        }
        if playout_max < 2.0 {
            bail!("the playout buffer did not engage ({playout_max} ms)");
        }
        Ok(())
    })
}

#[test]
fn a_partition_holds_and_the_pair_comes_back_without_a_jump() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let o = run(dir, &["--cut-at-s", "4", "--cut-for-s", "1"], "", 25)?;
        let tr = transitions(&o.slave);
        let Some(hold) = tr
            .iter()
            .position(|t| t.1 == "hold" && t.2 == "link_stale" && t.3 > 3.5)
        else {
            bail!("no HOLD (link_stale) at the cut");
        };
        let back = tr[hold + 1..]
            .iter()
            .find(|t| t.1 == "enabled")
            .map(|t| t.3);
        let detect = num(&o.slave, &["hold", "detect_over_budget_ms_max"]);
        let jump = num(&o.slave, &["hold", "resume_jump_m_max"]);
        println!(
            "HOLD at {:.3} s, ENABLED again at {back:?} s; detection over the budget in force \
             {detect:.1} ms; resume jump {:.3} mm; {} stale",
            tr[hold].3,
            jump * 1e3,
            stale(&o.slave)
        );
        let Some(back) = back else {
            bail!("the pair did not come back to ENABLED after the cut");
        };
        if back > master_window_end() {
            bail!("ENABLED again only at {back} s");
        }
        // Within the budget, plus the slave's own stall at that moment (generous on a noisy
        // host: the link rule says "budget plus own stall").
        if detect > 30.0 {
            bail!("the HOLD came {detect} ms after the budget");
        }
        if jump > 1e-3 {
            bail!("resume jump {jump} m");
        }
        Ok(())
    })
}

#[test]
fn a_step_of_the_delay_holds_less_than_a_second() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let profile = write_file(
            dir,
            "step.toml",
            "description = \"0 -> 150 ms at 4 s, back to 0 at 7 s\"\n\
             [[change]]\nat_s = 4.0\nlink = { delay_ms = 150.0 }\n\
             [[change]]\nat_s = 7.0\nlink = { delay_ms = 0.0 }\n",
        )?;
        let o = run(dir, &["--profile", &profile.display().to_string()], "", 350)?;
        let Some(t_en) = first_enabled(&o.slave) else {
            bail!("the slave never reached ENABLED");
        };
        let (holds, held_s) = holds_between(&o.slave, t_en, master_window_end());
        let rebaselines = num(&o.slave, &["link", "delay_rebaselines"]);
        println!(
            "ENABLED at {t_en:.2} s; {holds} HOLD(s), {held_s:.3} s in HOLD; {rebaselines} \
             re-baselines; {} stale",
            stale(&o.slave)
        );
        if held_s > 1.0 {
            bail!("{held_s} s in HOLD for a delay step");
        }
        if rebaselines < 1.0 {
            bail!("the staleness filter never took the longer delay as the new normal");
        }
        let last = transitions(&o.slave)
            .into_iter()
            .rfind(|t| t.3 < master_window_end());
        if last.as_ref().is_some_and(|t| t.1 != "enabled") {
            bail!("not ENABLED at the end: {last:?}");
        }
        Ok(())
    })
}

/// When the slave's link came back after the HOLD that began at transition `hold`, measured
/// from the link's return: the HOLD came `detect_ms` after the last setpoint before the cut,
/// so the cut began at `t_hold - detect` and the link returned `cut_s` later.
fn recovery_ms(o: &Outcome, cut_s: f64) -> Option<f64> {
    let tr = transitions(&o.slave);
    let hold = tr
        .iter()
        .position(|t| t.1 == "hold" && t.2 == "link_stale")?;
    let restored = tr[hold + 1..].iter().find(|t| t.2 == "link_restored")?;
    let detect_s = num(&o.slave, &["hold", "detect_ms_max"]) / 1e3;
    Some((restored.3 - (tr[hold].3 - detect_s) - cut_s) * 1e3)
}

#[test]
fn udp_loss_of_5_percent_holds_nothing() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let o = run_over("udp", dir, &["--loss", "0.05"], "", 25)?;
        let Some(t_en) = first_enabled(&o.slave) else {
            bail!("the slave never reached ENABLED over a lossy UDP link");
        };
        let (holds, _) = holds_between(&o.slave, t_en, master_window_end());
        let lost = num(&o.relay, &["directions", "up", "lost_random"]);
        let sent = num(&o.relay, &["directions", "up", "chunks_in"]);
        let gaps = num(&o.slave, &["link", "seq_gaps"]);
        let tracking = num(&o.slave, &["tracking_error_m", "max"]);
        println!(
            "ENABLED at {t_en:.2} s; {holds} HOLD after it; the relay lost {lost} of {sent} \
             datagrams up; the slave saw {gaps} sequence gaps; tracking max {:.3} mm",
            tracking * 1e3
        );
        if holds != 0 {
            bail!("{holds} HOLD(s) on 5 % loss");
        }
        if !(lost > 0.03 * sent && lost < 0.07 * sent) {
            bail!("the relay lost {lost} of {sent}: not about 5 %");
        }
        if gaps < 0.5 * lost {
            bail!("the slave saw {gaps} gaps for {lost} lost datagrams: the loss did not reach it");
        }
        // The slave follows its own command: a lost setpoint is coasted over (1 ms).
        if tracking > 3e-3 {
            bail!("tracking error {tracking} m");
        }
        Ok(())
    })
}

#[test]
fn udp_partition_recovers_soon_after_the_heal() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let o = run_over(
            "udp",
            dir,
            &["--cut-at-s", "4", "--cut-for-s", "1.5"],
            "",
            25,
        )?;
        let Some(rec) = recovery_ms(&o, 1.5) else {
            bail!("no HOLD (link_stale) and recovery around the cut");
        };
        let dropped = num(&o.relay, &["directions", "up", "dropped_outage"]);
        println!(
            "the link back {rec:.0} ms after the heal; {dropped} datagrams dropped by the cut"
        );
        // 300 ms is the target (measured well under it); a noisy host's stalls come on top.
        if rec > 600.0 {
            bail!("the link came back {rec} ms after the heal");
        }
        Ok(())
    })
}

#[test]
fn tcp_partition_recovers_soon_after_the_heal() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let o = run(dir, &["--cut-at-s", "4", "--cut-for-s", "2"], "", 25)?;
        let Some(rec) = recovery_ms(&o, 2.0) else {
            bail!("no HOLD (link_stale) and recovery around the cut");
        };
        println!(
            "the link back {rec:.0} ms after the heal ({} stale)",
            stale(&o.slave)
        );
        if rec > 600.0 {
            bail!("the link came back {rec} ms after the heal");
        }
        Ok(())
    })
}
