//! Sessions end to end (issue 10, "Sessions and replay"): the real stations on loopback, on
//! the plain profile, so that what is shown is the session layer's doing and not the access
//! control's (which would not even deliver these messages, `tests/secure.rs`).
//!
//! - Captured setpoints put again, byte for byte and re-stamped with fresh send times, move
//!   nothing while the master runs (`replayed`) and after it is gone (`ended_session`).
//! - A second master on the rig is refused: the slave keeps following the first
//!   (`foreign_session`), and the second latches FAULT `session_refused`.
//! - An operator command delivered three times is applied once.

use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use integration_tests::{
    CAP_S, Monitor, Ports, SLAVE_NEAR_START_TOML, STOP, Station, WAIT, diagnose, diagnosed,
    read_json, serial, start_master, start_pair, station_line, stop_all, transitions, write_file,
};
use protocol::{
    Command, Message, NullSpaceLaw, OperatorCommand, Setpoint, TeleopState, encode_to_vec, keys,
};

fn pair(dir: &Path, ports: Ports, master_extra: &[&str]) -> Result<(Station, Station, Monitor)> {
    start_pair(
        dir,
        ports,
        (SLAVE_NEAR_START_TOML, &[]),
        ("master", master_extra),
    )
}

fn wait_enabled(mon: &Monitor) -> Result<f64> {
    mon.wait_for("both enabled", WAIT, |s| {
        s.both_in(TeleopState::Enabled, 0.0)
    })?;
    mon.wait_for("both steadily enabled for 0.3 s", WAIT, |s| {
        s.both_steady(TeleopState::Enabled, 0.3)
    })
}

/// The master session the slave follows now, as its newest state says (never none while
/// ENABLED).
fn followed(mon: &Monitor) -> Result<u64> {
    let session = mon
        .states()
        .last()
        .map(|(_, st)| st.master_session)
        .context("no slave state")?;
    if session == 0 {
        bail!("the slave follows no master session while enabled");
    }
    Ok(session)
}

fn unix_ns() -> Result<u64> {
    Ok(u64::try_from(
        SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos(),
    )?)
}

fn count(summary: &serde_json::Value, reason: &str) -> u64 {
    summary["link"]["rejected_by"][reason].as_u64().unwrap_or(0)
}

/// Puts `payloads` on `key` in chunks of 20 every 5 ms (4 per ms: a replay at the master's own
/// pace, not a flood; the flood test is another).
fn put_paced(mon: &Monitor, key: &str, payloads: &[Vec<u8>]) -> Result<()> {
    for chunk in payloads.chunks(20) {
        mon.put_all(key, chunk, WAIT)?;
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The master's captured setpoints, as they were (the same bytes: encoding is canonical) and
/// re-stamped with a fresh send time, in that order.
fn replays(captured: &[Setpoint]) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::with_capacity(2 * captured.len());
    for sp in captured {
        out.push(encode_to_vec(&Message::Setpoint(*sp))?);
    }
    for sp in captured {
        let fresh = Setpoint {
            sent_ns: unix_ns()?,
            ..*sp
        };
        out.push(encode_to_vec(&Message::Setpoint(fresh))?);
    }
    Ok(out)
}

/// Captured setpoints put again, before and after the master is lost, move nothing: while
/// the master runs the slave keeps following it (every replay `replayed`), after it is gone
/// the slave holds (every replay `ended_session`), and nothing re-engages it.
#[test]
fn replayed_setpoints_move_nothing_before_and_after_the_master_is_lost() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m, mon) = pair(dir, ports, &[])?;
        wait_enabled(&mon)?;
        // One second of the master's setpoints, as the monitor received them.
        let t0 = mon.now();
        std::thread::sleep(Duration::from_millis(1000));
        let captured: Vec<Setpoint> = mon
            .setpoints()
            .into_iter()
            .filter(|(t, _)| *t >= t0)
            .map(|(_, sp)| sp)
            .collect();
        if captured.len() < 500 {
            bail!("captured only {} setpoints in 1 s", captured.len());
        }
        let key = keys::setpoint(&keys::Rig::default());

        // While the master runs.
        let before = replays(&captured)?;
        let t_replay = mon.now();
        put_paced(&mon, &key, &before)?;
        // The slave still follows the live master after the replays.
        mon.wait_for("the slave steadily enabled after the replays", WAIT, |s| {
            s.slave_steady(TeleopState::Enabled, 0.3) && s.now > t_replay + 0.5
        })?;

        // After the master is gone.
        let t_gone = mon.now();
        if !m.stop(STOP)? {
            bail!("the master exited with an error");
        }
        mon.wait_for("slave HOLD after the master stopped", WAIT, |s| {
            s.slave_in(TeleopState::Hold, t_gone)
        })?;
        // The slave sees the master's token go with the TCP link (a stopped process closes
        // it); leave it a moment.
        std::thread::sleep(Duration::from_millis(300));
        let mut after = replays(&captured)?;
        // And a forged continuation: the last captured numbers, past the master's last.
        let last = captured.last().map_or(0, |sp| sp.seq);
        for (k, sp) in captured.iter().enumerate() {
            let cont = Setpoint {
                seq: last + 100_000 + k as u64,
                sent_ns: unix_ns()?,
                ..*sp
            };
            after.push(encode_to_vec(&Message::Setpoint(cont))?);
        }
        let t_after = mon.now();
        put_paced(&mon, &key, &after)?;
        std::thread::sleep(Duration::from_millis(500));
        let states = mon.states();
        stop_all(&mut [&mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        println!(
            "captured {} setpoints; put {} while the master ran, {} after; slave link {}",
            captured.len(),
            before.len(),
            after.len(),
            ss["link"]
        );

        // Every replay while the master ran was recognised as one (none was stale first: the
        // session is checked before the delivery time).
        assert_eq!(count(&ss, "replayed"), before.len() as u64, "{diag}");
        // Every message after the master was gone, replay or forged continuation, belongs to
        // its ended session (its own last in-flight setpoints may add a few).
        let ended = count(&ss, "ended_session");
        assert!(
            ended >= after.len() as u64 && ended <= after.len() as u64 + 50,
            "ended_session {ended} for {} put\n{diag}",
            after.len()
        );
        // Moved nothing: the slave went ENABLED -> HOLD when the master stopped and never
        // left HOLD (no re-alignment, no re-engagement) while the replays came.
        // (Judged on the slave's states after the stop: a host stall may HOLD it earlier.)
        let tr = transitions(&ss);
        let after_stop: Vec<TeleopState> = states
            .iter()
            .filter(|(t, _)| *t > t_gone)
            .map(|(_, st)| st.state)
            .skip_while(|st| *st != TeleopState::Hold)
            .collect();
        assert!(
            !after_stop.is_empty() && after_stop.iter().all(|st| *st == TeleopState::Hold),
            "{tr:?}\n{diag}"
        );
        assert_eq!(ss["final_state"], "hold", "{diag}");
        // While held, the slave stayed where it was (its states from the replays on).
        let held: Vec<[f64; 2]> = states
            .iter()
            .filter(|(t, _)| *t > t_after)
            .map(|(_, st)| st.ee_position_m)
            .collect();
        let (Some(first), Some(end)) = (held.first(), held.last()) else {
            bail!("no slave state after the replays\n{diag}");
        };
        let moved = (first[0] - end[0]).hypot(first[1] - end[1]);
        assert!(moved < 1e-4, "moved {moved} m while held\n{diag}");
        // And it reported no master session while held.
        let reported: Vec<_> = states
            .iter()
            .filter(|(t, st)| *t > t_after && st.master_session != 0)
            .map(|(t, st)| (*t, st.master_session, st.seq))
            .take(5)
            .collect();
        println!("t_gone {t_gone:.3} t_after {t_after:.3}: {reported:x?}");
        assert!(
            states
                .iter()
                .filter(|(t, _)| *t > t_after)
                .all(|(_, st)| st.master_session == 0),
            "the slave reported a master session after the master was gone\n{diag}"
        );
        Ok(())
    })
}

/// A second master on the rig is refused: the slave keeps following the first (the second's
/// setpoints are `foreign_session`), the second latches FAULT `session_refused` and says so.
#[test]
fn a_second_master_on_the_rig_is_refused() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m1, mon) = pair(dir, ports, &[])?;
        wait_enabled(&mon)?;
        let first = followed(&mon)?;
        let t2 = mon.now();
        let mut m2 = start_master(dir, ports.slave, CAP_S, "master2", &[])?;
        // The second master says it is refused (the monitor is not linked to it: its log).
        let until = std::time::Instant::now() + WAIT;
        loop {
            let log = std::fs::read_to_string(&m2.stderr_path).unwrap_or_default();
            if log.contains("refused") {
                break;
            }
            if std::time::Instant::now() > until {
                bail!(
                    "the second master never said it was refused\n{}",
                    diagnose(dir)
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // The slave kept following the first master all along.
        std::thread::sleep(Duration::from_millis(500));
        let states = mon.states();
        stop_all(&mut [&mut m2, &mut m1, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let m2s = read_json(&dir.join("master2.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        println!("slave link {}", ss["link"]);
        println!("master2 transitions {:?}", transitions(&m2s));
        assert!(count(&ss, "foreign_session") > 100, "{diag}");
        let after: Vec<_> = states.iter().filter(|(t, _)| *t > t2).collect();
        assert!(
            !after.is_empty()
                && after
                    .iter()
                    .all(|(_, st)| st.master_session == first && st.state == TeleopState::Enabled),
            "the slave left the first master's session or ENABLED (no HOLD either) while the \
             second master ran\n{diag}"
        );
        let m2t = transitions(&m2s);
        assert!(
            m2t.iter()
                .any(|t| t.1 == "fault" && t.2 == "session_refused"),
            "{m2t:?}\n{diag}"
        );
        assert!(
            !m2t.iter().any(|t| t.1 == "enabled"),
            "the second master was ENABLED: {m2t:?}\n{diag}"
        );
        let stderr = std::fs::read_to_string(&m2.stderr_path)?;
        assert!(stderr.contains("refused"), "{diag}");
        let stderr = std::fs::read_to_string(&s.stderr_path)?;
        assert!(stderr.contains("foreign_session"), "{diag}");
        Ok(())
    })
}

/// An operator command delivered three times (the same bytes) is applied once; the same
/// command from another console session is applied again.
#[test]
fn an_operator_command_is_applied_once() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m, mon) = pair(dir, ports, &[])?;
        wait_enabled(&mon)?;
        let key = keys::operator_command(&keys::Rig::default());
        let yoshikawa = OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::Yoshikawa);
        let once = encode_to_vec(&Message::OperatorCommand(Command::new(
            0x0c0_5013,
            1,
            unix_ns()?,
            yoshikawa,
        )))?;
        mon.put_all(&key, &[once.clone(), once.clone(), once], WAIT)?;
        std::thread::sleep(Duration::from_millis(300));
        let again = encode_to_vec(&Message::OperatorCommand(Command::new(
            0x0c0_5014,
            1,
            unix_ns()?,
            OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::Tmi),
        )))?;
        mon.put_all(&key, &[again], WAIT)?;
        std::thread::sleep(Duration::from_millis(300));
        stop_all(&mut [&mut m, &mut s])?;
        let ms = read_json(&dir.join("master.json"))?;
        let diag = diagnose(dir);
        println!("master null space {}", ms["null_space"]);
        assert_eq!(ms["null_space"]["mode_changes"], 2, "{diag}");
        assert_eq!(ms["null_space"]["final_mode"], "tmi", "{diag}");
        let stderr = std::fs::read_to_string(&m.stderr_path)?;
        assert!(
            stderr.contains("rejected") && stderr.contains("replayed"),
            "{diag}"
        );
        Ok(())
    })
}

/// The same flood on the **plain** profile (no access control: everything is delivered), as
/// the control of `secure.rs`'s flood test: the stations reject every flooded payload by
/// reason (`wrong_version`, `foreign_session`, `replayed`: the flood replays the real master's
/// newest setpoint, which it can subscribe to here, ...), and the slave follows the real
/// master's session throughout; what the flood costs in HOLDs and loop timing is printed here
/// and measured in `docs/bench/2026-12-23-flood.md`.
#[test]
fn a_flood_on_the_plain_profile_is_rejected_and_never_followed() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let rt = integration_tests::flood_station_toml();
        let (mut s, mut m, mon) = if rt.is_empty() {
            pair(dir, ports, &[])?
        } else {
            let slave_toml = format!("{SLAVE_NEAR_START_TOML}{rt}");
            let master_toml = write_file(dir, "master.toml", &rt)?.display().to_string();
            start_pair(
                dir,
                ports,
                (&slave_toml, &[]),
                ("master", &["--station-config", &master_toml]),
            )?
        };
        wait_enabled(&mon)?;
        let real = followed(&mon)?;
        let t_flood = mon.now();
        let mut a = ports.connect_args();
        a.extend(integration_tests::args(&[
            "--duration",
            "6",
            "--settle",
            "0.5",
            "--no-multicast-scouting",
            "--rate",
            &integration_tests::flood_rate().to_string(),
        ]));
        let report = integration_tests::flood(&a)?;
        std::thread::sleep(Duration::from_millis(300));
        let states = mon.states();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let ms = read_json(&dir.join("master.json"))?;
        integration_tests::record_flood("plain", &report, &ss, &ms)?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));
        println!(
            "flood {report}\nslave link {}, hold {}, loop {}, process {}\nmaster link {}, loop \
             {}, process {}",
            ss["link"],
            ss["hold"],
            ss["loop"],
            ss["process"],
            ms["link"],
            ms["loop"],
            ms["process"]
        );
        let puts = report["puts"].as_u64().unwrap_or(0);
        if integration_tests::flood_rate() == 0 {
            assert!(puts > 5_000, "the flood put only {puts} payloads\n{diag}");
            // Delivered (no access control) and rejected by reason.
            for reason in ["foreign_session", "replayed", "wrong_version"] {
                assert!(count(&ss, reason) > 0, "no {reason} at the slave\n{diag}");
            }
            assert!(count(&ms, "foreign_session") > 0, "{diag}");
        }
        // Never followed: every slave state during and after the flood names the real
        // master's session (or none, while a HOLD lets it go).
        let followed: Vec<u64> = states
            .iter()
            .filter(|(t, _)| *t > t_flood)
            .map(|(_, st)| st.master_session)
            .filter(|&x| x != real && x != 0)
            .collect();
        assert!(
            followed.is_empty(),
            "the slave followed {} other session(s) during the flood\n{diag}",
            followed.len()
        );
        Ok(())
    })
}
