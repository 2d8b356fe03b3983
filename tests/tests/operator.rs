//! End-to-end tests of the operator paths with the real binaries: `slave-station` (listens),
//! `master-station` (connects to it, and listens too) and the operator console `teleop-ctl`
//! (connects to both), all on loopback with free ports. The test also opens its own Zenoh
//! session (a [`Monitor`], linked to both stations) that subscribes the setpoints (with the
//! master's state and the clutch flag) and the slave states at 1 kHz, stamped on one clock,
//! and, for `--device external`, plays the master device. Every step waits for what the
//! stations report (counted in master ticks where the scenario is "for a while"), the stations
//! run until the test stops them, counts are checked against what the stations' loops ran and
//! the time they spent in each state, and every failure says what the stations did
//! ([`diagnose`]). They run one at a time (see [`integration_tests::serial`]).

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use control::nalgebra::{SVector, Vector2};
use integration_tests::{
    Delivery, Monitor, Motion, Ports, SLAVE_NEAR_START_TOML, Station, Timeline, WAIT, bin,
    diagnose, diagnosed, num, read_json, serial, start_pair, station_line, stop_all,
    ticks_at_least, transitions,
};
use protocol::{Setpoint, SlaveState, StationRole, TeleopState};

/// Timeout of a wait for a number of master ticks (at 1 kHz: a few seconds on a quiet host).
const TICKS_WAIT: Duration = Duration::from_secs(60);

/// Runs `teleop-ctl` connected to both stations with `a...` and requires success.
fn ctl(ports: Ports, a: &[&str]) -> Result<()> {
    let out = std::process::Command::new(bin("teleop-ctl")?)
        .args(ports.connect_args())
        .args(a)
        .output()
        .context("running teleop-ctl")?;
    if !out.status.success() {
        bail!(
            "teleop-ctl {a:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(())
}

/// Starts the slave (`slave_config`), the master (`master_extra` flags) and the test's
/// [`Monitor`], as [`start_pair`] does; both run until the test stops them.
fn start(
    dir: &Path,
    ports: Ports,
    slave_config: &str,
    master_extra: &[&str],
) -> Result<(Station, Station, Monitor)> {
    start_pair(dir, ports, (slave_config, &[]), ("master", master_extra))
}

/// Waits until both stations report ENABLED.
fn wait_enabled(mon: &Monitor) -> Result<f64> {
    mon.wait_for("both enabled", WAIT, |s| {
        s.both_in(TeleopState::Enabled, 0.0)
    })
}

/// The slave's and the master's state timelines on the monitor's clock.
fn timelines(
    mon: &Monitor,
    states: &[(f64, SlaveState)],
    setpoints: &[(f64, Setpoint)],
    ss: &serde_json::Value,
    ms: &serde_json::Value,
) -> Result<(Timeline, Timeline)> {
    let slave: Vec<(TeleopState, f64)> = states
        .iter()
        .map(|(_, s)| (s.state, mon.sent_s(s.sent_ns)))
        .collect();
    let master: Vec<(TeleopState, f64)> = setpoints
        .iter()
        .map(|(_, p)| (p.master_state, mon.sent_s(p.sent_ns)))
        .collect();
    Ok((
        Timeline::fit("slave", ss, &slave)?,
        Timeline::fit("master", ms, &master)?,
    ))
}

fn v2(a: [f64; 2]) -> Vector2<f64> {
    Vector2::new(a[0], a[1])
}

/// Largest distance between consecutive points, m.
fn max_step(points: impl Iterator<Item = [f64; 2]>) -> f64 {
    let mut prev: Option<Vector2<f64>> = None;
    let mut worst = 0.0_f64;
    for p in points.map(v2) {
        if let Some(q) = prev {
            worst = worst.max((p - q).norm());
        }
        prev = Some(p);
    }
    worst
}

/// The `(from, to, reason)` of a summary's transitions.
fn steps(summary: &serde_json::Value) -> Vec<(String, String, String)> {
    transitions(summary)
        .into_iter()
        .map(|(a, b, r, _)| (a, b, r))
        .collect()
}

/// Whether `want` occurs in `have` in this order (not necessarily adjacent); `*` matches any
/// state or reason.
fn in_order(have: &[(String, String, String)], want: &[(&str, &str, &str)]) -> bool {
    let mut it = have.iter();
    want.iter()
        .all(|w| it.any(|h| (w.0 == "*" || h.0 == w.0) && h.1 == w.1 && (w.2 == "*" || h.2 == w.2)))
}

fn mm(m: f64) -> f64 {
    m * 1e3
}

/// A pair that spends more than half of a window of a few seconds out of the state the
/// scenario put it in has a problem the test must report (the stations' rule is to coast
/// through a host's stalls, not to HOLD on them), not absorb; up to half is left to the
/// host's noise, and the statistics of the window are then taken over the rest.
const MIN_SHARE_IN_STATE: f64 = 0.5;

/// (a) Clutch: while pressed the slave stays still although the master keeps moving along the
/// W path; the release re-takes the offset without a jump; then the slave tracks again.
#[test]
fn clutch_holds_the_slave_while_the_master_moves_and_release_does_not_jump() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let rec = dir.join("master.mcap");
        let rec_s = rec.display().to_string();
        let (mut s, mut m, mon) = start(dir, ports, SLAVE_NEAR_START_TOML, &["--record", &rec_s])?;
        let t_enabled = wait_enabled(&mon)?;
        // The slave follows the operator for 1500 master ticks (1.5 s on a quiet host)
        // before the clutch.
        mon.wait_master_ticks(
            "while ENABLED before the clutch",
            1500,
            t_enabled,
            TICKS_WAIT,
            |p| p.master_state == TeleopState::Enabled,
        )?;
        // Press only in a steady ENABLED of both: a loaded machine can HOLD the pair for a
        // moment, a clutch pressed while the master re-ALIGNs keeps it ALIGNING (and its
        // operator still) for the whole window, and a re-ALIGNing slave moves whatever the
        // clutch says.
        mon.wait_steady(TeleopState::Enabled, 0.3, WAIT)?;
        ctl(ports, &["clutch", "press"])?;
        // The test: the operator moves the master for 1.5 s with the clutch pressed.
        std::thread::sleep(Duration::from_millis(1500));
        ctl(ports, &["clutch", "release"])?;
        let t_released = mon.now();
        // Then the slave tracks again: 2500 master ticks ENABLED and unclutched (2.5 s on a
        // quiet host), ending in a steady ENABLED.
        mon.wait_master_ticks(
            "ENABLED and unclutched after the release",
            2500,
            t_released,
            TICKS_WAIT,
            |p| p.master_state == TeleopState::Enabled && !p.clutch,
        )?;
        mon.wait_steady(TeleopState::Enabled, 0.3, WAIT)?;
        let setpoints = mon.setpoints();
        let states = mon.states();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let ms = read_json(&dir.join("master.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));

        // The clutch window as the setpoints received say it.
        let clutched: Vec<&(f64, Setpoint)> = setpoints.iter().filter(|(_, p)| p.clutch).collect();
        let (Some(first), Some(last)) = (clutched.first(), clutched.last()) else {
            bail!("no clutched setpoint received");
        };
        let (t_press, t_release) = (first.0, last.0);
        // The master sent a clutched setpoint on every tick its loop ran in the window, and
        // they arrived; the window itself (on the master's stamps) lasted about the 1.5 s the
        // test held the clutch (teleop-ctl's start-up and matching move each end by a few
        // 100 ms at most).
        let items: Vec<(u64, f64)> = clutched
            .iter()
            .map(|(_, p)| (p.seq, mon.sent_s(p.sent_ns)))
            .collect();
        let delivery = Delivery::check("clutched setpoints", &items, &ms["loop"], 1);
        println!("{delivery}");
        assert!(delivery.ok(), "{delivery}\n{diag}");
        assert!(
            delivery.span_s > 1.0,
            "clutch window {} s by the master's stamps\n{diag}",
            delivery.span_s
        );
        assert!(
            clutched
                .iter()
                .all(|(t, _)| *t <= t_release && *t >= t_press),
            "clutch not one window\n{diag}"
        );
        // The clutched setpoint is frozen.
        let frozen = v2(first.1.position_m);
        let sp_spread = clutched
            .iter()
            .map(|(_, p)| (v2(p.position_m) - frozen).norm())
            .fold(0.0, f64::max);
        // Slave motion while clutched (from its first state inside the window).
        let inside: Vec<&(f64, SlaveState)> = states
            .iter()
            .filter(|(t, _)| *t >= t_press && *t <= t_release)
            .collect();
        let Some(x0) = inside.first().map(|(_, s)| v2(s.ee_position_m)) else {
            bail!("no slave state while clutched");
        };
        let slave_motion = inside
            .iter()
            .map(|(_, s)| (v2(s.ee_position_m) - x0).norm())
            .fold(0.0, f64::max);
        // A loaded machine can make the slave HOLD briefly (link_stale); it holds still then too.
        let not_enabled = inside
            .iter()
            .filter(|(_, s)| s.state != TeleopState::Enabled)
            .count();
        // The master kept moving: its end-effector path while the clutch was pressed.
        let recording = station_runtime::recorder::read_recording(&rec)?;
        // The simulated operator walks on only while the master is ENABLED; a loaded machine can
        // put it in HOLD (link_stale) for part of the window, so the motion is measured over the
        // clutched ENABLED samples and compared with what the operator covers in that time.
        let clutched_internal: Vec<serde_json::Value> = recording
            .on_topic("/master/internal")
            .filter_map(|msg| msg.json().ok())
            .filter(|j| j["clutch"].as_bool() == Some(true))
            .collect();
        let master_ee: Vec<[f64; 2]> = clutched_internal
            .iter()
            .filter(|j| j["state"].as_str() == Some("enabled"))
            .filter_map(|j| Some([j["ee_m"][0].as_f64()?, j["ee_m"][1].as_f64()?]))
            .collect();
        let master_enabled_s = master_ee.len() as f64 * 1e-3;
        let master_not_enabled = clutched_internal.len() - master_ee.len();
        let master_path: f64 = master_ee
            .windows(2)
            .map(|w| (v2(w[1]) - v2(w[0])).norm())
            .sum();
        // Release: no jump of the setpoint or of the slave.
        let window = |t: f64| t >= t_release - 0.1 && t <= t_release + 0.3;
        let after: Vec<&(f64, Setpoint)> =
            setpoints.iter().filter(|(t, _)| *t > t_release).collect();
        let Some(first_free) = after.first() else {
            bail!("no setpoint after the release");
        };
        let release_jump = (v2(first_free.1.position_m) - v2(last.1.position_m)).norm();
        let sp_step = max_step(
            setpoints
                .iter()
                .filter(|(t, _)| window(*t))
                .map(|(_, p)| p.position_m),
        );
        let slave_step = max_step(
            states
                .iter()
                .filter(|(t, _)| window(*t))
                .map(|(_, s)| s.ee_position_m),
        );
        // Tracking resumes: the slave moves again with the master.
        let ee_at = |t: f64| {
            states
                .iter()
                .find(|(u, _)| *u >= t)
                .map(|(_, s)| v2(s.ee_position_m))
        };
        let end = states.last().map_or(0.0, |(t, _)| *t);
        let resumed = match (ee_at(t_release + 0.3), ee_at(end - 0.3)) {
            (Some(a), Some(b)) => (b - a).norm(),
            _ => 0.0,
        };
        let tracking_mean = ss["tracking_error_m"]["mean"].as_f64().unwrap_or(f64::NAN);
        println!(
            "({not_enabled} of {} slave states and {master_not_enabled} of {} master samples \
             while clutched not ENABLED)",
            inside.len(),
            clutched_internal.len()
        );
        println!(
            "clutch {:.2} s: master moved {:.1} mm, slave moved {:.3} mm, clutched setpoint \
             spread {:.6} mm; release: setpoint jump {:.4} mm, max setpoint step {:.4} mm, max \
             slave step {:.4} mm; after release the slave moved {:.1} mm; tracking error mean \
             {:.3} mm",
            t_release - t_press,
            mm(master_path),
            mm(slave_motion),
            mm(sp_spread),
            mm(release_jump),
            mm(sp_step),
            mm(slave_step),
            mm(resumed),
            mm(tracking_mean)
        );
        let master_states: Vec<&str> = clutched_internal
            .iter()
            .filter_map(|j| j["state"].as_str())
            .collect();
        assert!(
            master_enabled_s > 0.5,
            "the master was ENABLED only {master_enabled_s} s of the clutch window \
             ({master_not_enabled} samples not ENABLED; first {:?}, last {:?})\n{diag}",
            master_states.first(),
            master_states.last()
        );
        // The operator walks at 2 cm/s; the master end-effector lags it a little.
        assert!(
            master_path > 0.5 * 0.02 * master_enabled_s,
            "master moved {master_path} m in {master_enabled_s} s ENABLED while clutched\n{diag}"
        );
        assert!(
            sp_spread < 1e-9,
            "clutched setpoint moved {sp_spread} m\n{diag}"
        );
        // Physics: the slave stops from 2 cm/s when the clutch freezes its setpoint (measured
        // 0.12 mm).
        assert!(
            slave_motion < 5e-4,
            "slave moved {slave_motion} m while clutched\n{diag}"
        );
        assert!(
            release_jump < 1e-4,
            "setpoint jumped {release_jump} m at release\n{diag}"
        );
        // Physics: 2 cm/s is 0.02 mm per tick. Both stations step their simulations by one
        // period per tick, so a host's stall delays the path (the loop skips the deadlines it
        // missed) but never stretches a step: 0.5 mm is a jump on any host.
        assert!(
            sp_step < 5e-4,
            "setpoint step {sp_step} m around the release\n{diag}"
        );
        assert!(
            slave_step < 5e-4,
            "slave step {slave_step} m around the release\n{diag}"
        );
        // 2500 ENABLED ticks at 2 cm/s are 5 cm of operator path.
        assert!(
            resumed > 0.01,
            "slave moved only {resumed} m after the release\n{diag}"
        );
        assert!(
            tracking_mean < 1e-3,
            "tracking error mean {tracking_mean} m\n{diag}"
        );
        let last = states.last().map(|(_, s)| s.state);
        assert_eq!(last, Some(TeleopState::Enabled), "{diag}");
        Ok(())
    })
}

/// (b) The null-space law changes at run time, tmi -> yoshikawa -> tmi, visible in the
/// master's recording and summary, without a jump of the slave; (e) then disengage puts both
/// stations in DISABLED, and engage brings them back through ALIGNING to ENABLED.
#[test]
fn mode_changes_apply_without_a_jump_then_disengage_and_engage() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let rec = dir.join("master.mcap");
        let rec_s = rec.display().to_string();
        let (mut s, mut m, mon) = start(dir, ports, SLAVE_NEAR_START_TOML, &["--record", &rec_s])?;
        let t_enabled = wait_enabled(&mon)?;
        // tmi for 1000 master ticks (1 s on a quiet host; one setpoint per tick).
        mon.wait_master_ticks(
            "after both were enabled",
            1000,
            t_enabled,
            TICKS_WAIT,
            |_| true,
        )?;
        ctl(ports, &["mode", "yoshikawa"])?;
        let t_yoshikawa = mon.now();
        // The test: yoshikawa for 1500 master ticks (1.5 s on a quiet host). teleop-ctl has
        // delivered the command before it returns.
        mon.wait_master_ticks(
            "after the yoshikawa command",
            1500,
            t_yoshikawa,
            TICKS_WAIT,
            |_| true,
        )?;
        ctl(ports, &["mode", "tmi"])?;
        let t_tmi = mon.now();
        mon.wait_master_ticks("after the tmi command", 1000, t_tmi, TICKS_WAIT, |_| true)?;
        let t_disengage = mon.now();
        ctl(ports, &["disengage"])?;
        let t_disabled = mon.wait_for("both disabled", WAIT, |s| {
            s.both_in(TeleopState::Disabled, t_disengage)
        })?;
        // Both stay DISABLED for 500 master ticks (0.5 s on a quiet host) before the engage.
        mon.wait_master_ticks("while DISABLED", 500, t_disabled, TICKS_WAIT, |p| {
            p.master_state == TeleopState::Disabled
        })?;
        let t_engage = mon.now();
        ctl(ports, &["engage"])?;
        let t_aligning = mon.wait_for("master aligning", WAIT, |s| {
            s.master_in(TeleopState::Aligning, t_engage)
        })?;
        let t_reengaged = mon.wait_for("both enabled again", WAIT, |s| {
            s.both_in(TeleopState::Enabled, t_aligning)
        })?;
        let states = mon.states();
        stop_all(&mut [&mut m, &mut s])?;
        let ms = read_json(&dir.join("master.json"))?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));

        // The master's recording shows the law in use, tick by tick.
        let recording = station_runtime::recorder::read_recording(&rec)?;
        let internal: Vec<serde_json::Value> = recording
            .on_topic("/master/internal")
            .filter_map(|msg| msg.json().ok())
            .collect();
        let mut modes: Vec<(String, usize)> = Vec::new();
        for j in &internal {
            let mode = j["null_space_mode"].as_str().unwrap_or("?").to_owned();
            match modes.last_mut() {
                Some((m, n)) if *m == mode => *n += 1,
                _ => modes.push((mode, 1)),
            }
        }
        let names: Vec<&str> = modes.iter().map(|(m, _)| m.as_str()).collect();
        assert_eq!(names, ["tmi", "yoshikawa", "tmi"], "{modes:?}\n{diag}");
        let yoshikawa_ticks = modes[1].1;
        let mu: Vec<f64> = internal
            .iter()
            .filter(|j| j["null_space_mode"] == "yoshikawa")
            .filter_map(|j| j["mu"].as_f64())
            .collect();
        assert_eq!(ms["null_space"]["mode_changes"], 2, "{diag}");
        assert_eq!(ms["null_space"]["final_mode"], "tmi", "{diag}");
        // No jump of the slave while the law changed (from ENABLED to the disengage).
        let following = states
            .iter()
            .filter(|(t, _)| *t > t_enabled && *t < t_disengage);
        let slave_step = max_step(following.clone().map(|(_, s)| s.ee_position_m));
        let not_enabled = following
            .clone()
            .filter(|(_, s)| s.state != TeleopState::Enabled)
            .count();
        println!(
            "yoshikawa for {yoshikawa_ticks} ticks (mu {:.4} -> {:.4}); {not_enabled} slave \
             states not ENABLED (load); slave max step while following through both changes \
             {:.4} mm; disengage -> both disabled {:.0} ms; engage -> master aligning {:.0} ms \
             -> both enabled {:.0} ms",
            mu.first().copied().unwrap_or(f64::NAN),
            mu.last().copied().unwrap_or(f64::NAN),
            mm(slave_step),
            (t_disabled - t_disengage) * 1e3,
            (t_aligning - t_engage) * 1e3,
            (t_reengaged - t_engage) * 1e3,
        );
        // The test waited for 1500 master ticks between the two commands, so the recording
        // (one sample per tick, drops counted in the summary's `recording`) has that many in
        // yoshikawa, less the commands' delivery; 1000 leaves room for that.
        assert!(yoshikawa_ticks > 1000, "{modes:?}\n{diag}");
        // Physics: the slave follows a 2 cm/s path, 0.02 mm per tick (measured max 0.03 mm);
        // both stations step their simulations by one period per tick, so a host's stall
        // delays the path but does not stretch a step: 0.5 mm is a jump on any host.
        assert!(slave_step < 5e-4, "slave step {slave_step} m\n{diag}");
        let (mt, st) = (steps(&ms), steps(&ss));
        let cycle = [
            ("aligning", "enabled", "aligned"),
            ("enabled", "disabled", "operator_disengage"),
            ("disabled", "aligning", "operator_engage"),
            ("aligning", "enabled", "aligned"),
        ];
        assert!(in_order(&mt, &cycle), "master {mt:?}\n{diag}");
        assert!(in_order(&st, &cycle), "slave {st:?}\n{diag}");
        Ok(())
    })
}

/// (c) `--device external`: the test plays the master device (a configuration whose joint 0
/// moves slowly); the master engages, the slave follows the device's mapped end-effector
/// pose (FK of `paper::master()`, identity registration), the torques come back with
/// `enabled = true` only while the master is ALIGNING/ENABLED, and a silent device makes the
/// master HOLD (`link_stale`) with `enabled = false`.
#[test]
fn external_device_drives_the_slave_and_gets_torques() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        // The slave starts where the device's initial pose maps to: the paper's start point.
        let (mut s, mut m, mon) = start(dir, ports, "", &["--device", "external"])?;
        let q0 = control::paper::MASTER_Q0;
        // The master publishes torques from its start, before any device state: wait for some.
        mon.wait_for("50 torques before the device starts", WAIT, |s| {
            s.torques.len() >= 50
        })?;
        let t_device = mon.now();
        let before_device = mon.torques();
        mon.set_device(Motion::Still(q0));
        mon.play_device()?;
        wait_enabled(&mon)?;
        let t0 = mon.now();
        let sine = Motion::Sine {
            base: q0,
            amp: 0.08,
            omega: std::f64::consts::TAU / 4.0,
            t0,
        };
        mon.set_device(sine);
        // The test: the device moves for 4 s.
        std::thread::sleep(Duration::from_millis(4000));
        let t_silent = mon.now();
        mon.set_device(Motion::Silent);
        // A silent device makes the master HOLD; then 500 torques in that HOLD (0.5 s on a
        // quiet host).
        let t_hold = mon.wait_for("master HOLD after the device fell silent", WAIT, |s| {
            s.master_in(TeleopState::Hold, t_silent)
        })?;
        mon.wait_for("500 torques in the master's HOLD", WAIT, |s| {
            s.torques_after(t_hold) >= 500
        })?;
        let t_end = mon.now();
        // The master's HOLD budget around the silence (a silent device shows no stall).
        let master_budget = mon.budget_ms(StationRole::Master, t_silent - 1.0, t_hold);
        let states = mon.states();
        let torques = mon.torques();
        let setpoints = mon.setpoints();
        stop_all(&mut [&mut m, &mut s])?;
        let ms = read_json(&dir.join("master.json"))?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = format!("{}{}", diagnose(dir), mon.health_text());
        println!("{}", station_line(dir));
        let (slave_tl, master_tl) = timelines(&mon, &states, &setpoints, &ss, &ms)?;

        // The slave follows FK(q_device(t)) (the device pose when its state arrived here).
        // Each state is compared with the device pose when the slave sent it (its stamp, free
        // of the monitor's own receive delays). The first 0.2 s after the slave (re-)enters
        // ENABLED are its resume window (ALIGNING ends within 2 mm, the slave measures its
        // resume jump over the same 0.2 s): settling after a HOLD the host caused, not
        // following, so they are counted but left out of the error statistics. With no HOLD
        // in the window (a quiet host) nothing is left out.
        let (a, b) = (t0 + 0.2, t_silent);
        let enabled_at: Vec<f64> = slave_tl
            .steps
            .iter()
            .filter(|st| st.to == "enabled")
            .map(|st| slave_tl.at(st.t_s))
            .collect();
        let robot = control::paper::master();
        let mut following = Vec::new();
        let mut first_ee: Option<Vector2<f64>> = None;
        let mut span = 0.0_f64;
        let (mut not_enabled, mut settling) = (0, 0);
        let in_window: Vec<&(f64, SlaveState)> =
            states.iter().filter(|(t, _)| *t > a && *t < b).collect();
        for (_, st) in &in_window {
            let sent = mon.sent_s(st.sent_ns);
            if sine.at(sent).is_none() {
                continue;
            }
            // A loaded machine can make either station HOLD briefly; the slave re-aligns then.
            if st.state != TeleopState::Enabled {
                not_enabled += 1;
                continue;
            }
            if enabled_at.iter().any(|e| sent >= *e && sent < e + 0.2) {
                settling += 1;
                continue;
            }
            let ee = v2(st.ee_position_m);
            following.push((sent, ee));
            span = span.max((ee - *first_ee.get_or_insert(ee)).norm());
        }
        // The slave is compared with the device's pose `lag` before: the whole way from the
        // device to the slave's joints (the device's messages, the master's tick, the
        // setpoint's way, the slave's playout and its PD) delays it, by a few ms on a quiet
        // host and by tens on a loaded one (the playout then holds setpoints back to smooth
        // the host's jitter). The lag is measured (the one of 0-200 ms that fits best, in 1 ms
        // steps) and bounded; the error at it is the following error.
        let errors_at = |lag_s: f64| -> Vec<f64> {
            following
                .iter()
                .filter_map(|(sent, ee)| {
                    let (q, _) = sine.at(sent - lag_s)?;
                    Some((ee - robot.forward(&SVector::from(q))).norm())
                })
                .collect()
        };
        let mean_of = |e: &[f64]| e.iter().sum::<f64>() / e.len().max(1) as f64;
        let raw_mean = mean_of(&errors_at(0.0));
        let lag_ms = (0..=200_u32)
            .map(|ms| (ms, mean_of(&errors_at(f64::from(ms) * 1e-3))))
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map_or(0, |x| x.0);
        let errors = errors_at(f64::from(lag_ms) * 1e-3);
        // How many ENABLED states the window must hold: one per tick the slave's loop ran
        // while its transitions say it was ENABLED (`state_decimation` = 1), at least
        // `Delivery::MIN_DELIVERED` of them received.
        let slave_enabled_s = slave_tl.time_in(|s| s == "enabled", a, b);
        let enabled_expected = ticks_at_least(&ss["loop"], slave_enabled_s);
        let slave_items: Vec<(u64, f64)> = in_window
            .iter()
            .map(|(_, s)| (s.seq, mon.sent_s(s.sent_ns)))
            .collect();
        let slave_delivery =
            Delivery::check("slave states while following", &slave_items, &ss["loop"], 1);
        let mean = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        // Torques while following: classified by the master's state when each was sent (its
        // transitions on the monitor's clock), leaving out those within 5 ms of a transition.
        let following: Vec<_> = torques
            .iter()
            .filter(|(t, _)| *t > t0 + 0.1 && *t < t_silent)
            .collect();
        let torque_items: Vec<(u64, f64)> = following
            .iter()
            .map(|(_, d)| (d.seq, mon.sent_s(d.sent_ns)))
            .collect();
        let torque_delivery =
            Delivery::check("torques while following", &torque_items, &ms["loop"], 1);
        let moving = |s: &str| s == "aligning" || s == "enabled";
        let (mut on_moving, mut n_moving, mut on_still, mut n_still) = (0, 0, 0, 0);
        for (_, d) in &following {
            let t = mon.sent_s(d.sent_ns);
            if master_tl.near_transition(t, 0.005) {
                continue;
            }
            if moving(master_tl.state_at(t)) {
                n_moving += 1;
                on_moving += usize::from(d.enabled);
            } else {
                n_still += 1;
                on_still += usize::from(d.enabled);
            }
        }
        let master_moving_s = master_tl.time_in(moving, t0 + 0.1, t_silent);
        // The silent device: the master's HOLD, and every torque sent after it.
        let hold = master_tl
            .steps_in(t_silent - 0.01, t_end)
            .find(|(_, st)| st.from == "enabled" && st.to == "hold")
            .map(|(_, st)| (master_tl.at(st.t_s), st.reason.clone()));
        let silent: Vec<_> = torques
            .iter()
            .filter(|(_, d)| {
                hold.as_ref()
                    .is_some_and(|h| mon.sent_s(d.sent_ns) > h.0 + 0.001)
            })
            .collect();
        let on_silent = silent.iter().filter(|(_, d)| d.enabled).count();
        let silent_items: Vec<(u64, f64)> = silent
            .iter()
            .map(|(_, d)| (d.seq, mon.sent_s(d.sent_ns)))
            .collect();
        let silent_delivery = Delivery::check(
            "torques in the silent-device HOLD",
            &silent_items,
            &ms["loop"],
            1,
        );
        let finite = torques
            .iter()
            .all(|(_, d)| d.tau_nm.len() == 4 && d.tau_nm.as_slice().iter().all(|v| v.is_finite()));
        // The master declares the silent device at its HOLD budget (the one in force, as it
        // reports it, or the configured 20 ms), plus a period, plus its own stall then (at most
        // its worst lateness; at least the 4 ms of noise), plus the test's own device player
        // (a tokio interval, late by this process's stalls) and the way of its last state (at
        // most the slowest delivery of a slave state to this process in the run; at least
        // 20 ms for both): the original bound was 100 ms.
        let hold_allowed_s = 0.1_f64.max(
            (master_budget.map_or(20.0, |b| b.0)
                + 1.0
                + (num(&ms, &["loop", "lateness_us", "max"]) * 1e-3).max(4.0)
                + (mon.slowest_state_delivery_s() * 1e3).max(20.0))
                * 1e-3,
        );
        println!(
            "external device: slave vs FK(device {lag_ms} ms before) error mean {:.3} mm max \
             {:.3} mm (vs the device at the same instant: mean {:.3} mm) over {} ENABLED states (+{settling} settling after a re-ENABLE) of {enabled_expected:.0} \
             expected from {slave_enabled_s:.2} s ENABLED (span {:.1} mm, {not_enabled} not \
             ENABLED); torques before the device {} \
             (enabled {}), while following {on_moving}/{n_moving} enabled with the master \
             ALIGNING/ENABLED ({master_moving_s:.2} s), {on_still}/{n_still} while not; master \
             HOLD {:?} after the device fell silent at {t_silent:.3} s, then {on_silent}/{} \
             torques enabled",
            mm(mean),
            mm(max),
            mm(raw_mean),
            following.len(),
            mm(span),
            before_device.len(),
            before_device.iter().filter(|(_, d)| d.enabled).count(),
            hold,
            silent.len(),
        );
        println!("{slave_delivery}\n{torque_delivery}\n{silent_delivery}");
        assert!(
            !before_device.is_empty(),
            "no torque before the device started\n{diag}"
        );
        assert!(
            before_device
                .iter()
                .all(|(t, d)| !d.enabled && *t < t_device),
            "a torque was enabled before the device published\n{diag}"
        );
        assert!(slave_delivery.ok(), "{slave_delivery}\n{diag}");
        assert!(
            slave_enabled_s >= MIN_SHARE_IN_STATE * (b - a),
            "the slave was ENABLED {slave_enabled_s:.2} s of the {:.2} s window\n{diag}",
            b - a
        );
        assert!(
            (following.len() + settling) as f64 >= Delivery::MIN_DELIVERED * enabled_expected,
            "{} ENABLED slave states while following, expected >= {:.0} % of {enabled_expected:.0} \
             (the ticks its loop ran in its {slave_enabled_s:.2} s ENABLED)\n{diag}",
            following.len() + settling,
            Delivery::MIN_DELIVERED * 100.0
        );
        // Physics: the device joint 0 moves +-0.08 rad, +-13 mm at the end-effector.
        assert!(span > 0.02, "the slave moved only {span} m\n{diag}");
        // Physics: the slave's PD follows a pose moving at most 2 cm/s (measured on a quiet
        // host: lag 0-5 ms, mean 0.02 mm, max 0.4 mm). A lag at the end of the range searched
        // is a pipeline that does not follow.
        assert!(
            lag_ms < 200,
            "lag {lag_ms} ms (raw mean error {raw_mean} m)\n{diag}"
        );
        assert!(
            mean < 1e-3,
            "mean error {mean} m at a lag of {lag_ms} ms\n{diag}"
        );
        assert!(max < 3e-3, "max error {max} m\n{diag}");
        assert!(finite, "a torque was not 4 finite values\n{diag}");
        assert!(torque_delivery.ok(), "{torque_delivery}\n{diag}");
        assert!(
            master_moving_s >= MIN_SHARE_IN_STATE * (t_silent - t0 - 0.1),
            "the master was ALIGNING/ENABLED {master_moving_s:.2} s of the window\n{diag}"
        );
        // Torques are enabled exactly while the master is ALIGNING/ENABLED (5 % left for the
        // ticks whose state the timeline places on the wrong side of a transition).
        assert!(
            on_moving * 100 >= n_moving * 95 && n_moving > 0,
            "{on_moving}/{n_moving} torques enabled while the master was ALIGNING/ENABLED\n{diag}"
        );
        assert_eq!(
            on_still, 0,
            "torque enabled while the master was not ALIGNING/ENABLED\n{diag}"
        );
        let Some((hold_at, hold_reason)) = hold else {
            bail!("the master never left ENABLED for HOLD after the device fell silent");
        };
        assert_eq!(hold_reason, "link_stale", "{diag}");
        assert!(
            hold_at - t_silent <= hold_allowed_s,
            "master HOLD {:.1} ms after the device fell silent (allowed {:.1} ms)\n{diag}",
            (hold_at - t_silent) * 1e3,
            hold_allowed_s * 1e3
        );
        assert!(silent_delivery.ok(), "{silent_delivery}\n{diag}");
        assert_eq!(
            on_silent, 0,
            "torque enabled while the device was silent\n{diag}"
        );
        assert_eq!(ms["device"], "external", "{diag}");
        let mt = steps(&ms);
        assert!(
            in_order(
                &mt,
                &[
                    ("disabled", "aligning", "operator_engage"),
                    ("aligning", "enabled", "aligned"),
                    ("enabled", "hold", "link_stale"),
                ]
            ),
            "{mt:?}\n{diag}"
        );
        assert_eq!(ms["final_state"], "hold", "{diag}");
        Ok(())
    })
}

/// (d) Peer fault: a device glitch (the external master jumps 0.25 rad in joint 0, ~8 cm at
/// the end-effector) makes the following slave fault; the master leaves ENABLED for FAULT with
/// `peer_fault` within a bounded time; one `teleop-ctl reset` brings both back through
/// DISABLED and ALIGNING to ENABLED.
#[test]
fn slave_fault_faults_the_master_and_one_reset_recovers_both() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let (mut s, mut m, mon) = start(dir, ports, "", &["--device", "external"])?;
        let q0 = control::paper::MASTER_Q0;
        mon.set_device(Motion::Still(q0));
        mon.play_device()?;
        wait_enabled(&mon)?;
        // The glitch must find both following: a slave re-ALIGNing after a HOLD of the host's
        // own would align to the glitched pose instead of faulting.
        mon.wait_steady(TeleopState::Enabled, 0.3, WAIT)?;
        let mut jumped = q0;
        jumped[0] += 0.25;
        // The glitch moves the mapped pose 6-12 cm: beyond the slave's 5 cm tracking-fault limit.
        let robot = control::paper::master();
        let glitch =
            (robot.forward(&SVector::from(jumped)) - robot.forward(&SVector::from(q0))).norm();
        assert!((0.06..0.12).contains(&glitch), "glitch {glitch} m");
        let t_jump = mon.now();
        mon.set_device(Motion::Still(jumped));
        // Whatever the slave does next: it must be FAULT.
        mon.wait_for("the slave to leave ENABLED after the glitch", WAIT, |s| {
            s.states_after(t_jump, |st| st.state != TeleopState::Enabled) > 0
        })?;
        let after_jump = mon.states();
        let Some((t_slave_fault, next)) = after_jump
            .iter()
            .find(|(t, st)| *t > t_jump && st.state != TeleopState::Enabled)
            .map(|(t, st)| (*t, st.state))
        else {
            bail!("no slave state after the glitch");
        };
        if next != TeleopState::Fault {
            bail!(
                "the slave went to {next} after the glitch, not FAULT: the glitch did not find \
                 it following"
            );
        }
        mon.wait_for("master fault", WAIT, |s| {
            s.master_in(TeleopState::Fault, t_jump)
        })?;
        // Both stay latched in FAULT for 500 master ticks (0.5 s on a quiet host) before the
        // reset.
        mon.wait_master_ticks("in FAULT", 500, t_jump, TICKS_WAIT, |p| {
            p.master_state == TeleopState::Fault
        })?;
        let t_reset = mon.now();
        ctl(ports, &["reset"])?;
        let t_back = mon.wait_for("both enabled after the reset", WAIT, |s| {
            s.both_in(TeleopState::Enabled, t_reset)
        })?;
        let setpoints = mon.setpoints();
        let states = mon.states();
        stop_all(&mut [&mut m, &mut s])?;
        let ms = read_json(&dir.join("master.json"))?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = diagnose(dir);
        println!("{}", station_line(dir));

        let first = |pred: &dyn Fn(TeleopState) -> bool, from: f64| -> Option<&(f64, Setpoint)> {
            setpoints
                .iter()
                .find(|(t, p)| *t > from && pred(p.master_state))
        };
        let slave_first_fault = states
            .iter()
            .find(|(t, s)| *t > t_jump && s.state == TeleopState::Fault);
        let master_first_fault = first(&|s| s == TeleopState::Fault, t_jump);
        let (Some((rx_s, st_s)), Some((rx_m, sp_m))) = (slave_first_fault, master_first_fault)
        else {
            bail!("no FAULT of the slave or of the master received after the glitch");
        };
        // slave FAULT -> master FAULT as the monitor received them, and by the stations' own
        // send stamps (free of the monitor's scheduling).
        let rx_latency_ms = (rx_m - rx_s) * 1e3;
        let latency_ms = (mon.sent_s(sp_m.sent_ns) - mon.sent_s(st_s.sent_ns)) * 1e3;
        let t_at = |pred: &dyn Fn(TeleopState) -> bool, from: f64| {
            first(pred, from).map_or(f64::NAN, |(t, _)| *t)
        };
        let master_disabled = t_at(&|s| s == TeleopState::Disabled, t_reset);
        let master_aligning = t_at(&|s| s == TeleopState::Aligning, t_reset);
        println!(
            "peer fault: glitch {:.1} mm; jump -> slave FAULT {:.1} ms, slave FAULT -> master \
             FAULT {latency_ms:.1} ms by the stations' stamps ({rx_latency_ms:.1} ms as received \
             here); reset -> master DISABLED {:.0} ms -> ALIGNING {:.0} ms -> both ENABLED \
             {:.0} ms",
            mm(glitch),
            (t_slave_fault - t_jump) * 1e3,
            (master_disabled - t_reset) * 1e3,
            (master_aligning - t_reset) * 1e3,
            (t_back - t_reset) * 1e3,
        );
        // The slave faults on the first tick that applies the glitched setpoint (measured
        // 2 ms); 1 s is far beyond any stall of a noisy host.
        assert!(
            t_slave_fault - t_jump < 1.0,
            "slave FAULT {} s after the glitch\n{diag}",
            t_slave_fault - t_jump
        );
        // The master acts on the tick after the slave's FAULT state arrives: a period, the
        // link (p99 < 1 ms) and its own stall then. 50 ms is several times a noisy host's
        // worst stall; a master whose loop reports a worse one gets that much more.
        let allowed_ms = 50.0_f64.max(num(&ms, &["loop", "lateness_us", "max"]) * 1e-3 + 10.0);
        assert!(
            (-2.0..=allowed_ms).contains(&latency_ms),
            "master FAULT {latency_ms} ms after the slave's (allowed {allowed_ms} ms)\n{diag}"
        );
        let (mt, st) = (steps(&ms), steps(&ss));
        assert!(
            in_order(
                &mt,
                &[
                    ("aligning", "enabled", "aligned"),
                    // From ENABLED, or from a HOLD a loaded host caused just before (seen
                    // under noisy-host: enabled -> hold (link_stale) -> fault (peer_fault)).
                    ("*", "fault", "peer_fault"),
                    ("fault", "disabled", "fault_reset"),
                    ("disabled", "aligning", "operator_engage"),
                    ("aligning", "enabled", "aligned"),
                ]
            ),
            "master {mt:?}\n{diag}"
        );
        let slave_fault = st
            .iter()
            .find(|t| t.1 == "fault")
            .map(|t| t.2.clone())
            .unwrap_or_default();
        println!(
            "slave fault reason: {slave_fault}; master refused resets: {}",
            ms["refused_resets"]
        );
        assert!(
            slave_fault == "tracking_error" || slave_fault == "limit_violation",
            "slave {st:?}\n{diag}"
        );
        assert!(
            in_order(
                &st,
                &[
                    ("enabled", "fault", "*"),
                    ("fault", "disabled", "fault_reset"),
                    ("disabled", "aligning", "operator_engage"),
                    ("aligning", "enabled", "aligned"),
                ]
            ),
            "slave {st:?}\n{diag}"
        );
        // One reset was enough: the master did not drop it while the slave still said FAULT.
        assert_eq!(ms["refused_resets"], 0, "{diag}");
        Ok(())
    })
}
