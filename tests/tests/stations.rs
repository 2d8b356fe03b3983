//! End-to-end tests: the real `slave-station` and `master-station` binaries as separate
//! processes talking Zenoh over loopback TCP on free ports, with the test's own [`Monitor`]
//! session linked to both. Every step waits for what the stations report (the slave
//! listening, both ENABLED, a HOLD, ...) with a generous timeout, the stations run until the
//! test stops them (SIGTERM, so they write their summaries), thresholds are checked over the
//! window they are about, and every failure says what the stations did ([`diagnose`]). They
//! run one at a time (see [`integration_tests::serial`]).

use std::path::Path;
use std::time::Duration;

use anyhow::{Result, bail};
use integration_tests::{
    CAP_S, Monitor, Ports, SLAVE_NEAR_START_TOML, STOP, Station, Timeline, WAIT, args, diagnose,
    diagnosed, free_port, hold_runs, read_json, serial, slave_speed, start_master, start_pair,
    start_slave, station_line, stop_all, transitions, write_file,
};
use protocol::{Heartbeat, Message, Setpoint, StationRole, TeleopState, encode_to_vec, keys};
use station_runtime::net::Transport;

/// The slave's configured HOLD budget (`watchdog_budget_ms`, default), ms.
const BUDGET_MS: f64 = 20.0;

/// The slave (near the W path's start), the master and the monitor, as [`start_pair`] does.
fn pair(
    dir: &Path,
    ports: Ports,
    slave_extra: &[&str],
    (master_name, master_extra): (&str, &[&str]),
) -> Result<(Station, Station, Monitor)> {
    start_pair(
        dir,
        ports,
        (SLAVE_NEAR_START_TOML, slave_extra),
        (master_name, master_extra),
    )
}

fn master(dir: &Path, port: u16, name: &str, extra: &[&str]) -> Result<Station> {
    start_master(dir, port, CAP_S, name, extra)
}

fn f(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or(f64::NAN)
}

/// Waits until the slave follows the operator: both stations report ENABLED, have stayed
/// ENABLED for 300 ms (not re-aligning after a HOLD of the host's own), and the slave moves at
/// 1.5 cm/s or more (the operator walks at 2 cm/s; the master's end-effector takes a moment to
/// get there after ENABLED). A HOLD's drift is about stopping from that speed.
fn wait_following(mon: &Monitor) -> Result<f64> {
    mon.wait_for("both enabled", WAIT, |s| {
        s.both_in(TeleopState::Enabled, 0.0)
    })?;
    mon.wait_for(
        "both steadily enabled for 0.3 s with the slave moving at >= 1.5 cm/s",
        WAIT,
        |s| {
            s.both_steady(TeleopState::Enabled, 0.3)
                && s.slave_speed(0.1).is_some_and(|v| v >= 0.015)
        },
    )
}

/// The slave's state timeline on the monitor's clock.
fn slave_timeline(mon: &Monitor, ss: &serde_json::Value) -> Result<Timeline> {
    let stream: Vec<(TeleopState, f64)> = mon
        .states()
        .iter()
        .map(|(_, s)| (s.state, mon.sent_s(s.sent_ns)))
        .collect();
    Timeline::fit("slave", ss, &stream)
}

/// The time the slave may take to declare a frozen master (HOLD): its HOLD budget `budget_ms`
/// (the one in force, as the slave reports it, or the configured 20 ms), plus one period (the
/// detecting tick is the first after the timeout), plus its own loop stall at that moment: at
/// most its worst lateness (`loop.lateness_us.max`), and never less than the 4 ms of noise the
/// original 25 ms bound allowed.
fn detect_allowed_ms(ss: &serde_json::Value, budget_ms: f64) -> f64 {
    budget_ms + 1.0 + (f(ss, &["loop", "lateness_us", "max"]) * 1e-3).max(4.0)
}

/// The slave follows the master along the W path; both record, and the recordings read back
/// with every channel, a schema for each and contiguous sequence numbers.
#[test]
fn slave_tracks_master_along_w_path_and_recordings_read_back() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let slave_rec = dir.join("slave.mcap");
        let master_rec = dir.join("master.mcap");
        let (mut s, mut m, mon) = pair(
            dir,
            Ports::free()?,
            &["--record", &slave_rec.display().to_string()],
            ("master", &["--record", &master_rec.display().to_string()]),
        )?;
        let t_enabled = mon.wait_for("both enabled", WAIT, |s| {
            s.both_in(TeleopState::Enabled, 0.0)
        })?;
        // The test: the slave follows the operator for 5000 master ticks while ENABLED (5 s on
        // a quiet host; the operator walks only while ENABLED, so counting ticks rather than
        // seconds gives the same path on a noisy host).
        mon.wait_master_ticks(
            "while ENABLED after both were enabled",
            5000,
            t_enabled,
            Duration::from_secs(60),
            |p| p.master_state == TeleopState::Enabled,
        )?;
        drop(mon);
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let ms = read_json(&dir.join("master.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        let mean = f(&ss, &["tracking_error_m", "mean"]);
        let max = f(&ss, &["tracking_error_m", "max"]);
        // The transport's round trip: the master's, less what the slave's playout buffer
        // held the setpoints back on purpose (0 on a quiet host, see teleop::playout).
        let held = f(&ss, &["playout", "held_us", "p50"]);
        let rtt = f(&ms, &["link", "latency_us", "p50"]) - held;
        println!(
            "tracking error mean {:.3} mm max {:.3} mm; round trip p50 {rtt:.0} us (less the \
             playout's {held:.0} us); operator \
             travelled {:.3} m",
            mean * 1e3,
            max * 1e3,
            f(&ms, &["operator", "travelled_m"])
        );
        let st = transitions(&ss);
        assert!(
            st.iter().any(|t| t.0 == "aligning" && t.1 == "enabled"),
            "slave never aligned\n{diag}"
        );
        assert!(
            transitions(&ms)
                .iter()
                .any(|t| t.0 == "aligning" && t.1 == "enabled"),
            "master never aligned\n{diag}"
        );
        // Physics: the slave's PD follows a 2 cm/s reference (measured: mean 0.02 mm, max
        // 0.5 mm). Both stations step their simulations by one period per tick, so a host's
        // stall delays the path but does not make it jump: the bounds hold on any host.
        assert!(mean < 1e-3, "mean tracking error {mean} m\n{diag}");
        assert!(max < 3e-3, "max tracking error {max} m\n{diag}");
        // 5000 ENABLED ticks at 2 cm/s are 0.1 m of operator path.
        assert!(
            f(&ms, &["operator", "travelled_m"]) > 0.05,
            "operator travelled {} m\n{diag}",
            ms["operator"]["travelled_m"]
        );
        assert!(
            rtt > 0.0 && rtt < 5_000.0,
            "round trip p50 {rtt} us\n{diag}"
        );
        assert_eq!(f(&ss, &["link", "rejected"]), 0.0, "{diag}");
        assert_eq!(ms["mode"], "tmi", "{diag}");

        for (path, summary, topics) in [
            (
                &slave_rec,
                &ss,
                &[
                    "/slave/setpoint_rx",
                    "/slave/state_tx",
                    "/slave/internal",
                    "/slave/transitions",
                    "/slave/rejected",
                ][..],
            ),
            (
                &master_rec,
                &ms,
                &[
                    "/master/setpoint_tx",
                    "/master/slave_state_rx",
                    "/master/internal",
                    "/master/transitions",
                    "/master/rejected",
                ][..],
            ),
        ] {
            let rec = station_runtime::recorder::read_recording(path)?;
            assert!(rec.summary.finished, "{path:?} not finished\n{diag}");
            assert!(
                rec.summary.read_error.is_none(),
                "{:?}\n{diag}",
                rec.summary.read_error
            );
            for topic in topics {
                let Some(ch) = rec.summary.channels.iter().find(|c| c.topic == *topic) else {
                    bail!("{topic} missing in {path:?}");
                };
                assert_eq!(ch.schema_encoding, "jsonschema", "{topic}\n{diag}");
                assert_eq!(ch.message_encoding, "json", "{topic}\n{diag}");
                assert!(ch.schema.contains("properties"), "{topic}\n{diag}");
                assert!(ch.sequence_contiguous, "{topic}\n{diag}");
                if !topic.ends_with("rejected") {
                    assert!(ch.message_count > 0, "{topic} empty\n{diag}");
                }
            }
            // Internal state, once per cycle (`record_decimation` = 1, the default), with a
            // monotonic time. Every cycle the loop ran (`loop.cycles`) is in the file unless
            // the recorder says it dropped it (`recording.dropped_*`): its queues hold seconds
            // of data, a noisy host stalls it for milliseconds, so at most a tenth may be
            // missing even then.
            let ts: Vec<f64> = rec
                .messages
                .iter()
                .filter(|m| m.topic.ends_with("/internal"))
                .filter_map(|m| m.json().ok()?["t_s"].as_f64())
                .collect();
            let cycles = f(summary, &["loop", "cycles"]);
            let dropped = f(summary, &["recording", "dropped_full"])
                + f(summary, &["recording", "dropped_closed"]);
            println!(
                "{}: {} internal samples of {cycles} cycles ({dropped} recorder drops)",
                path.display(),
                ts.len()
            );
            assert!(
                ts.len() as f64 + dropped >= cycles - 2.0 && ts.len() as f64 >= 0.9 * cycles,
                "{} internal samples of {cycles} cycles, {dropped} dropped by the recorder \
                 ({path:?})\n{diag}",
                ts.len()
            );
            assert!(
                ts.windows(2).all(|w| w[1] > w[0]),
                "t_s not monotonic\n{diag}"
            );
        }
        Ok(())
    })
}

/// Freezing the master (SIGSTOP) puts the slave in HOLD within its HOLD budget, holding still;
/// SIGCONT brings it back through ALIGNING to ENABLED without a jump.
#[test]
fn sigstop_of_master_holds_slave_and_sigcont_resumes_through_aligning() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let (mut s, mut m, mon) = pair(dir, Ports::free()?, &[], ("master", &[]))?;
        wait_following(&mon)?;
        let t_stop = mon.now();
        m.signal("STOP")?;
        // The test: the master stays frozen for 1 s (the HOLD must last it out, still).
        std::thread::sleep(Duration::from_millis(1000));
        let t_cont = mon.now();
        // The slave's HOLD budget around the stop: it cannot have measured the frozen master's
        // gap before the master sends again.
        let budget = mon.budget_ms(StationRole::Slave, t_stop - 1.0, t_cont);
        m.signal("CONT")?;
        let t_back = mon.wait_for("both enabled after SIGCONT", WAIT, |s| {
            s.both_in(TeleopState::Enabled, t_cont)
        })?;
        // The slave measures its resume jump until 0.2 s into ENABLED.
        mon.wait_steady(TeleopState::Enabled, 0.3, WAIT)?;
        let states = mon.states();
        let setpoints = mon.setpoints();
        let health = mon.health_text();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let ms = read_json(&dir.join("master.json"))?;
        let diag = format!("{}{health}", diagnose(dir));
        println!("{}", station_line(dir));
        let tl = slave_timeline(&mon, &ss)?;
        let st = &tl.steps;

        // The HOLD the stop caused: the slave's first HOLD state sent after the stop (it comes
        // a budget later), and the transition into it (on the monitor's clock, a few ms from
        // that state's stamp).
        let runs = hold_runs(&states, |ns| mon.sent_s(ns));
        let Some(run) = runs
            .iter()
            .find(|r| r.entry_sent > t_stop && r.entry_sent < t_cont)
        else {
            bail!(
                "no slave HOLD between the SIGSTOP ({t_stop:.3} s) and the SIGCONT ({t_cont:.3} s)"
            );
        };
        let Some(held) = st
            .iter()
            .enumerate()
            .filter(|(_, t)| t.to == "hold")
            .min_by(|a, b| {
                let d = |t: &integration_tests::Step| (tl.at(t.t_s) - run.entry_sent).abs();
                d(a.1).total_cmp(&d(b.1))
            })
            .map(|(i, _)| i)
        else {
            bail!("no HOLD in the slave's transitions");
        };
        let hold_at = tl.at(st[held].t_s);
        // The last setpoint the master sent before it froze, and the slave's HOLD: how long the
        // slave took to declare the frozen master, on the stations' own send stamps (a little
        // more than the slave's own figure: it includes the setpoint's way to the slave).
        let last_sp = setpoints
            .iter()
            .map(|(_, p)| mon.sent_s(p.sent_ns))
            .filter(|t| *t < run.entry_sent)
            .fold(f64::NEG_INFINITY, f64::max);
        let detect_ms = (run.entry_sent - last_sp) * 1e3;
        // Counted from the last setpoint's send stamp, the detection also holds that
        // setpoint's way to the slave: at most the oldest setpoint the slave used in the run
        // (its `link.latency_us.max`, the playout's hold included; a few ms on a quiet host,
        // tens of ms on a loaded one).
        let last_way_ms = f(&ss, &["link", "latency_us", "max"]) * 1e-3;
        let allowed_ms = detect_allowed_ms(&ss, budget.map_or(BUDGET_MS, |b| b.0)) + last_way_ms;
        let allowed_any_ms = detect_allowed_ms(&ss, budget.map_or(BUDGET_MS, |b| b.1));
        let hold = &ss["hold"];
        let speed = slave_speed(&states, t_stop - 0.1, t_stop, |ns| mon.sent_s(ns));
        println!(
            "SIGSTOP hold: entered at {hold_at:.3} s ({} -> hold, {}) from {:.1} mm/s, {} \
             states, detected {detect_ms:.1} ms after the last setpoint (allowed \
             {allowed_ms:.1} ms), drift {:.3} mm; ENABLED again {:.0} ms after SIGCONT; slave \
             summary hold {hold}",
            st[held].from,
            st[held].reason,
            speed.unwrap_or(f64::NAN) * 1e3,
            run.n,
            run.drift_m * 1e3,
            (t_back - t_cont) * 1e3
        );
        assert!(
            (hold_at - run.entry_sent).abs() < 0.05,
            "the HOLD transition at {hold_at:.3} s is not the HOLD state sent at {:.3} s\n{diag}",
            run.entry_sent
        );
        // It must come from a stale link, end with the link restored, and go on through
        // ALIGNING to ENABLED.
        assert!(
            st[held].from == "enabled" && st[held].reason == "link_stale",
            "the SIGSTOP HOLD is {:?}\n{diag}",
            st[held]
        );
        let Some(resumed) = st.get(held + 1) else {
            bail!("the slave never left the SIGSTOP HOLD");
        };
        assert!(
            resumed.from == "hold" && resumed.to == "aligning" && resumed.reason == "link_restored",
            "the SIGSTOP HOLD ended with {resumed:?}\n{diag}"
        );
        assert!(
            st.iter()
                .skip(held + 2)
                .any(|t| t.from == "aligning" && t.to == "enabled"),
            "not ENABLED again after the SIGSTOP HOLD\n{diag}"
        );
        assert!(
            resumed.t_s - st[held].t_s > 0.8,
            "the SIGSTOP HOLD lasted {} s of the 1 s stop\n{diag}",
            resumed.t_s - st[held].t_s
        );
        assert!(
            detect_ms > 0.0 && detect_ms <= allowed_ms,
            "SIGSTOP HOLD detected {detect_ms} ms after the last setpoint (allowed {allowed_ms} \
             ms: budget {budget:?} + a period + the slave's worst lateness + the setpoint's way, \
             at most {last_way_ms:.1} ms)\n{diag}"
        );
        // No HOLD of the run was declared later than the slave's rule allows either.
        let detect_max = f(hold, &["detect_ms_max"]);
        assert!(
            detect_max > 0.0 && detect_max <= allowed_any_ms,
            "slave detect_ms_max {detect_max} ms (allowed {allowed_any_ms} ms)\n{diag}"
        );
        // Physics: the slave stops from 2 cm/s under its joint PD (measured 0.1 mm); twice that
        // is the margin. Measured over this HOLD only: one the host adds while the slave
        // ALIGNs at 5 cm/s stops from a higher speed (the summary's drift_m_max covers it).
        assert!(
            run.drift_m < 2e-4,
            "drift {} m during the SIGSTOP HOLD\n{diag}",
            run.drift_m
        );
        // Physics: ALIGNING moves the command 0.05 mm per tick, ENABLED by the setpoint's step.
        assert!(
            f(hold, &["resume_jump_m_max"]) < 1e-3,
            "jump {hold}\n{diag}"
        );
        // The master was frozen itself, so it may not have seen an outage at all (its receive
        // thread catches up before its control thread ticks); it ends up following again.
        assert_eq!(ms["final_state"], "enabled", "{diag}");
        Ok(())
    })
}

/// A restarted master (a new process) brings the held slave back through ALIGNING.
#[test]
fn restarted_master_brings_slave_back_through_aligning() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m1, mon) = pair(dir, ports, &[], ("master1", &[]))?;
        wait_following(&mon)?;
        let t_gone = mon.now();
        if !m1.stop(STOP)? {
            bail!("master1 exited with an error");
        }
        mon.wait_for("slave HOLD after master1 stopped", WAIT, |s| {
            s.slave_in(TeleopState::Hold, t_gone)
        })?;
        // The test: the slave is left holding for 0.5 s (a restart takes that long) before a
        // new master process comes.
        std::thread::sleep(Duration::from_millis(500));
        let t_new = mon.now();
        // (The monitor watches master2 only through the slave's states: it is linked to the
        // ports of the slave and of master1.)
        let mut m2 = master(dir, ports.slave, "master2", &[])?;
        let t_aligning = mon.wait_for("slave aligning to master2", WAIT, |s| {
            s.slave_in(TeleopState::Aligning, t_new)
        })?;
        mon.wait_for("slave enabled with master2", WAIT, |s| {
            s.slave_in(TeleopState::Enabled, t_aligning)
        })?;
        // The slave measures its resume jump until 0.2 s into ENABLED.
        mon.wait_for("slave steadily enabled for 0.3 s", WAIT, |s| {
            s.slave_steady(TeleopState::Enabled, 0.3)
        })?;
        let states = mon.states();
        stop_all(&mut [&mut m2, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        let tl = slave_timeline(&mon, &ss)?;
        let st = &tl.steps;

        // The HOLD the first master's exit caused: the slave's HOLD states from then until the
        // new master; and the transition into it.
        let runs = hold_runs(&states, |ns| mon.sent_s(ns));
        let Some(run) = runs.iter().find(|r| r.first_rx > t_gone) else {
            bail!("no slave HOLD after master1 stopped at {t_gone:.3} s");
        };
        let Some(hold) = st
            .iter()
            .enumerate()
            .filter(|(_, t)| t.to == "hold")
            .min_by(|a, b| {
                let d = |t: &integration_tests::Step| (tl.at(t.t_s) - run.entry_sent).abs();
                d(a.1).total_cmp(&d(b.1))
            })
            .map(|(i, _)| i)
        else {
            bail!("no HOLD in the slave's transitions");
        };
        let speed = slave_speed(&states, t_gone - 0.1, t_gone, |ns| mon.sent_s(ns));
        println!(
            "restart hold: {} -> hold ({}) at {:.3} s from {:.1} mm/s, {} states, drift {:.3} \
             mm, left at {:.3} s (master2 started at {t_new:.3} s); slave summary hold {}",
            st[hold].from,
            st[hold].reason,
            tl.at(st[hold].t_s),
            speed.unwrap_or(f64::NAN) * 1e3,
            run.n,
            run.drift_m * 1e3,
            run.exit_sent,
            ss["hold"]
        );
        assert!(
            (tl.at(st[hold].t_s) - run.entry_sent).abs() < 0.05,
            "the HOLD transition at {:.3} s is not the HOLD state sent at {:.3} s\n{diag}",
            tl.at(st[hold].t_s),
            run.entry_sent
        );
        // The first master leaves: HOLD from following. The new one starts disengaged (the
        // slave disengages too), engages, and the slave aligns to it before following.
        assert_eq!(st[hold].from, "enabled", "{diag}");
        assert!(
            run.exit_sent > t_new,
            "the slave left the HOLD at {:.3} s, before master2 started at {t_new:.3} s\n{diag}",
            run.exit_sent
        );
        let Some(realigned) = st.iter().skip(hold).position(|t| t.to == "aligning") else {
            bail!("the slave never re-aligned after the HOLD");
        };
        assert!(
            st.iter()
                .skip(hold + realigned)
                .any(|t| t.from == "aligning" && t.to == "enabled"),
            "the slave never followed master2\n{diag}"
        );
        // Physics: ALIGNING moves the command 0.05 mm per tick, ENABLED by the setpoint's step.
        assert!(
            f(&ss, &["hold", "resume_jump_m_max"]) < 1e-3,
            "{}\n{diag}",
            ss["hold"]
        );
        // Physics: the slave stops from 2 cm/s under its joint PD (measured 0.1 mm); twice that
        // is the margin. Measured over this HOLD: one the host adds while the slave ALIGNs at
        // 5 cm/s stops from a higher speed.
        assert!(
            run.drift_m < 2e-4,
            "drift {} m during the HOLD between the masters\n{diag}",
            run.drift_m
        );
        Ok(())
    })
}

/// Killing the slave (SIGKILL) is noticed by the master: it leaves ENABLED for HOLD and
/// reports the lost liveliness token.
#[test]
fn killed_slave_is_reported_by_master() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let (mut s, mut m, mon) = pair(dir, Ports::free()?, &[], ("master", &[]))?;
        wait_following(&mon)?;
        let t_kill = mon.now();
        s.signal("KILL")?;
        let _ = s.wait(STOP)?;
        mon.wait_for("master HOLD after the slave was killed", WAIT, |s| {
            s.master_in(TeleopState::Hold, t_kill)
        })?;
        drop(mon);
        stop_all(&mut [&mut m])?;
        let ms = read_json(&dir.join("master.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        let mt = transitions(&ms);
        println!("master transitions: {mt:?}");
        assert!(
            mt.iter().any(|t| t.0 == "enabled"
                && t.1 == "hold"
                && (t.2 == "link_stale" || t.2 == "link_lost")),
            "{diag}"
        );
        assert_eq!(ms["final_state"], "hold", "{diag}");
        assert!(f(&ms, &["slave_liveliness_lost"]) >= 1.0, "{diag}");
        assert!(
            std::fs::read_to_string(&m.stderr_path)?.contains("slave lost"),
            "{diag}"
        );
        Ok(())
    })
}

/// Malformed, wrong-version, non-finite, wrong-kind and out-of-workspace payloads on the
/// setpoint topic are counted as rejected by reason; the slave does not panic, stays disabled
/// and does not move.
#[test]
fn bad_setpoints_are_rejected_without_motion() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let port = free_port()?;
        let mut s = start_slave(dir, port, CAP_S, SLAVE_NEAR_START_TOML, &[])?;
        s.wait_listening(port, WAIT)?;
        // No setpoint subscriber of its own: the publisher below must match the slave's.
        let mon = Monitor::connect_without_setpoints(&[port])?;
        // Posing as a live master: the slave binds no setpoint session without one.
        let _token = mon.declare_master_token()?;

        let good = Setpoint {
            seq: 1,
            sent_ns: 1,
            position_m: [0.45, 0.0],
            velocity_mps: [0.0, 0.0],
            engaged: true,
            clutch: false,
            master_state: TeleopState::Enabled,
            session: 1,
        };
        let valid = encode_to_vec(&Message::Setpoint(good))?;
        let mut wrong_version = valid.clone();
        wrong_version[0] = 99;
        let truncated = valid[..valid.len() - 3].to_vec();
        let mut trailing = valid.clone();
        trailing.push(0);
        // position_m[0] is the first f64 after the two varints (seq = 1, sent_ns = 1).
        let mut nan = valid.clone();
        nan[4..12].copy_from_slice(&f64::NAN.to_le_bytes());
        let far = encode_to_vec(&Message::Setpoint(Setpoint {
            position_m: [5.0, 0.0],
            ..good
        }))?;
        let heartbeat = encode_to_vec(&Message::Heartbeat(Heartbeat {
            role: StationRole::Master,
            seq: 1,
            sent_ns: 1,
            state: TeleopState::Enabled,
            fault: None,
        }))?;
        // Right version and kind, then nonsense.
        let mut garbage = vec![protocol::PROTOCOL_VERSION, 1];
        garbage.extend([0xff_u8; 40]);
        let payloads: Vec<(&str, Vec<u8>)> = vec![
            ("wrong_version", wrong_version),
            ("malformed", truncated),
            ("malformed", trailing),
            ("malformed", garbage),
            ("malformed", Vec::new()),
            ("non_finite", nan),
            ("out_of_workspace", far),
            ("wrong_kind", heartbeat),
        ];
        // Then one valid setpoint that asks for nothing (disengaged, where the slave is): the
        // slave's states acknowledge it (`last_applied_setpoint_seq`), and the publisher's
        // samples arrive and are handled in order, so once it is acknowledged every bad
        // payload before it has been counted.
        const PROBE_SEQ: u64 = 4242;
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_nanos();
        let probe = encode_to_vec(&Message::Setpoint(Setpoint {
            seq: PROBE_SEQ,
            sent_ns: u64::try_from(now_ns)?,
            position_m: [0.415, 0.115],
            velocity_mps: [0.0, 0.0],
            engaged: false,
            clutch: false,
            master_state: TeleopState::Disabled,
            session: 1,
        }))?;
        let mut all: Vec<Vec<u8>> = payloads.iter().map(|p| p.1.clone()).collect();
        all.push(probe);
        let key = keys::setpoint(&keys::Rig::default());
        mon.put_all(&key, &all, WAIT)?;
        mon.wait_for("the slave to acknowledge the probe setpoint", WAIT, |s| {
            s.states
                .iter()
                .rev()
                .any(|(_, st)| st.last_applied_setpoint_seq == PROBE_SEQ)
        })?;
        let applied: Vec<u64> = mon
            .states()
            .iter()
            .map(|(_, st)| st.last_applied_setpoint_seq)
            .collect();
        drop(mon);
        stop_all(&mut [&mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        println!("slave link: {}", ss["link"]);
        // Only the probe was accepted.
        assert_eq!(f(&ss, &["link", "rx"]), 1.0, "{diag}");
        assert!(
            applied.iter().all(|&a| a == 0 || a == PROBE_SEQ),
            "the slave applied a setpoint other than the probe\n{diag}"
        );
        assert_eq!(
            f(&ss, &["link", "rejected"]),
            payloads.len() as f64,
            "{diag}"
        );
        for reason in [
            "wrong_version",
            "malformed",
            "non_finite",
            "out_of_workspace",
            "wrong_kind",
        ] {
            let expected = payloads.iter().filter(|p| p.0 == reason).count() as f64;
            assert_eq!(
                f(&ss, &["link", "rejected_by", reason]),
                expected,
                "{reason}\n{diag}"
            );
        }
        assert!(transitions(&ss).is_empty(), "{diag}");
        assert_eq!(ss["final_state"], "disabled", "{diag}");
        let (a, b) = (&ss["initial_ee_m"], &ss["final_ee_m"]);
        let moved =
            ((f(a, &["0"]) - f(b, &["0"])).powi(2) + (f(a, &["1"]) - f(b, &["1"])).powi(2)).sqrt();
        assert!(moved.is_nan() || moved < 1e-9, "moved {moved} m\n{diag}");
        let stderr = std::fs::read_to_string(&s.stderr_path)?;
        assert!(stderr.contains("rejected"), "{diag}");
        assert!(!stderr.contains("panicked"), "{diag}");
        Ok(())
    })
}

/// Bad configuration gives a clear error and a non-zero exit, never a panic.
#[test]
fn bad_config_and_rig_are_clear_errors() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let typo = write_file(dir, "typo.toml", "rate_hertz = 100\n")?;
        for (binary, a) in [
            (
                "slave-station",
                args(&["--station-config", &typo.display().to_string()]),
            ),
            (
                "master-station",
                args(&["--station-config", &typo.display().to_string()]),
            ),
            ("slave-station", args(&["--rig", "a/b"])),
            ("master-station", args(&["--rig", ""])),
            ("master-station", args(&["--duration=-1"])),
            ("slave-station", args(&["--listen", "nonsense"])),
        ] {
            let mut st = Station::start(binary, binary, &a, dir)?;
            let ok = st.wait(Duration::from_secs(20))?;
            let stderr = std::fs::read_to_string(&st.stderr_path)?;
            assert!(!ok, "{binary} {a:?} succeeded\n{}", diagnose(dir));
            assert!(
                stderr.to_lowercase().contains("error"),
                "{binary} {a:?}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{binary} {a:?}: {stderr}");
        }
        Ok(())
    })
}

/// Found while making these tests robust: on a loaded host, a Zenoh session on zenoh's
/// default transport beside the stations (which use the LowLatency one; zenoh falls back to the
/// default transport for a peer that does not ask for it) stops receiving the slave's messages,
/// states and heartbeats alike, about when the master connects, while the master and a
/// LowLatency session keep receiving them. Under `noisy-host run --profile noisy` it happens in
/// every run (the session gets nothing after ~0.4 s); `teleop-ctl watch` shows it too, and
/// `teleop-ctl --transport low-latency watch` does not; on a quiet host this test passes. The
/// harness's [`Monitor`] therefore uses the LowLatency transport; this test watches through the
/// default one, as an operator's tool does. Ignored until the fallback path is fixed (`cargo
/// test -- --ignored`, under `noisy-host run --profile noisy` to see it fail).
#[test]
#[ignore = "the default-transport fallback stops delivering the slave's states (see the doc comment)"]
fn a_session_on_the_default_transport_keeps_receiving_slave_states() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m, mon) = pair(dir, ports, &[], ("master", &[]))?;
        let watcher = Monitor::connect_with(&[ports.slave], Transport::Default, true)?;
        let t_start = watcher.now();
        wait_following(&mon)?;
        // The test: 3 s of following, watched from both sessions.
        std::thread::sleep(Duration::from_millis(3000));
        let states = watcher.states();
        let reference = mon.states();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        let items: Vec<(u64, f64)> = reference
            .iter()
            .filter(|(t, _)| *t > t_start + 0.5)
            .map(|(_, st)| (st.seq, mon.sent_s(st.sent_ns)))
            .collect();
        let (Some(first), Some(last)) = (items.first(), items.last()) else {
            bail!("the LowLatency monitor received no slave state");
        };
        let got: Vec<(u64, f64)> = states
            .iter()
            .filter(|(_, st)| st.seq >= first.0 && st.seq <= last.0)
            .map(|(_, st)| (st.seq, watcher.sent_s(st.sent_ns)))
            .collect();
        let lowlatency = integration_tests::Delivery::check(
            "slave states to the LowLatency monitor",
            &items,
            &ss["loop"],
            1,
        );
        let default = integration_tests::Delivery::check(
            "slave states to the default-transport session",
            &got,
            &ss["loop"],
            1,
        );
        println!("{lowlatency}\n{default}");
        let last_default = states.last().map(|(t, st)| (*t, st.seq));
        assert!(
            got.len() as f64 >= integration_tests::Delivery::MIN_DELIVERED * items.len() as f64,
            "the default-transport session received {} of the {} slave states (seq {}..{}) the \
             LowLatency monitor did; its last one (receive time, seq): {last_default:?}\n{diag}",
            got.len(),
            items.len(),
            first.0,
            last.0
        );
        Ok(())
    })
}
