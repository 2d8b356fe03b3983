//! End-to-end tests of the operator paths with the real binaries: `slave-station` (listens),
//! `master-station` (connects) and the operator console `teleop-ctl` (connects), all on
//! loopback with a free port. The test also opens its own Zenoh session (a [`Monitor`]) that
//! subscribes the setpoints (with the master's state and the clutch flag) and the slave states
//! at 1 kHz, stamped on one clock, and, for `--device external`, plays the master device.
//! They run one at a time (see [`integration_tests::serial`]).

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use control::nalgebra::{SVector, Vector2};
use integration_tests::{
    SLAVE_NEAR_START_TOML, Station, bin, free_port, read_json, serial, start_master, start_slave,
    transitions,
};
use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, DeviceTorque, JointVec, Message, Setpoint, SlaveState, TeleopState,
    decode_as, encode_to_vec,
};

fn slave(dir: &Path, port: u16, duration: f64, config: &str) -> Result<Station> {
    start_slave(dir, port, duration, config, &[])
}

fn master(dir: &Path, port: u16, duration: f64, extra: &[&str]) -> Result<Station> {
    start_master(dir, port, duration, "master", extra)
}

/// Runs `teleop-ctl --connect tcp/127.0.0.1:<port> <a...>` and requires success.
fn ctl(port: u16, a: &[&str]) -> Result<()> {
    let out = std::process::Command::new(bin("teleop-ctl")?)
        .arg("--connect")
        .arg(format!("tcp/127.0.0.1:{port}"))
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

/// Starts the slave (listening, `slave_config`, `slave_s` seconds), then the master
/// (connecting, `master_s` seconds, `master_extra` flags), then the test's [`Monitor`].
fn start(
    dir: &Path,
    port: u16,
    (slave_config, slave_s): (&str, f64),
    (master_s, master_extra): (f64, &[&str]),
) -> Result<(Station, Station, Monitor)> {
    let s = slave(dir, port, slave_s, slave_config)?;
    std::thread::sleep(Duration::from_millis(300));
    let m = master(dir, port, master_s, master_extra)?;
    let mon = Monitor::connect(port)?;
    Ok((s, m, mon))
}

/// Waits (at most 8 s) until both stations report ENABLED; the master's logs on failure.
fn wait_enabled(mon: &Monitor, m: &Station) -> Result<f64> {
    mon.wait_for("both enabled", Duration::from_secs(8), |sp, st| {
        both_in(sp, st, TeleopState::Enabled, 0.0)
    })
    .with_context(|| m.logs())
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// What the test's external master device does.
#[derive(Debug, Clone, Copy)]
enum Motion {
    /// Publishes a fixed configuration (zero rates).
    Still([f64; 4]),
    /// Joint 0 moves as `base + amp sin(omega (t - t0))`.
    Sine {
        base: [f64; 4],
        amp: f64,
        omega: f64,
        t0: f64,
    },
    /// Publishes nothing.
    Silent,
}

impl Motion {
    /// Joint positions and rates at monitor time `t`.
    fn at(self, t: f64) -> Option<([f64; 4], [f64; 4])> {
        match self {
            Self::Still(q) => Some((q, [0.0; 4])),
            Self::Sine {
                base,
                amp,
                omega,
                t0,
            } => {
                let mut q = base;
                let mut qd = [0.0; 4];
                q[0] += amp * (omega * (t - t0)).sin();
                qd[0] = amp * omega * (omega * (t - t0)).cos();
                Some((q, qd))
            }
            Self::Silent => None,
        }
    }
}

type Log<T> = Arc<Mutex<Vec<(f64, T)>>>;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The test's own Zenoh session: everything received is kept with its receive time, s since
/// the monitor started.
struct Monitor {
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    start: Instant,
    setpoints: Log<Setpoint>,
    states: Log<SlaveState>,
    torques: Log<DeviceTorque>,
    device: Arc<Mutex<Motion>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Monitor {
    fn connect(port: u16) -> Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let start = Instant::now();
        let rig = Rig::default();
        let setpoints: Log<Setpoint> = Arc::default();
        let states: Log<SlaveState> = Arc::default();
        let torques: Log<DeviceTorque> = Arc::default();
        let (session, subs) = rt.block_on(async {
            let mut config = zenoh::Config::default();
            config
                .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            config
                .insert_json5("scouting/multicast/enabled", "false")
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let session = zenoh::open(config).await.map_err(zerr)?;
            let mut subs = Vec::new();
            macro_rules! keep {
                ($key:expr, $ty:ty, $log:expr) => {{
                    let log = Arc::clone(&$log);
                    subs.push(
                        session
                            .declare_subscriber($key)
                            .callback(move |s| {
                                if let Ok(m) = decode_as::<$ty>(&s.payload().to_bytes()) {
                                    lock(&log).push((start.elapsed().as_secs_f64(), m));
                                }
                            })
                            .await
                            .map_err(zerr)?,
                    );
                }};
            }
            keep!(keys::setpoint(&rig), Setpoint, setpoints);
            keep!(keys::slave_state(&rig), SlaveState, states);
            keep!(keys::device_torque(&rig), DeviceTorque, torques);
            anyhow::Ok((session, subs))
        })?;
        Ok(Self {
            rt,
            session,
            start,
            setpoints,
            states,
            torques,
            device: Arc::new(Mutex::new(Motion::Silent)),
            _subs: subs,
        })
    }

    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Starts playing the external master device at 1 kHz, as [`Self::set_device`] says.
    fn play_device(&self) -> Result<()> {
        let key = keys::device_joint_state(&Rig::default());
        let publisher = self
            .rt
            .block_on(async { self.session.declare_publisher(key).await })
            .map_err(zerr)?;
        let motion = Arc::clone(&self.device);
        let start = self.start;
        self.rt.spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(1));
            let mut seq = 0;
            loop {
                tick.tick().await;
                let t = start.elapsed().as_secs_f64();
                let Some((q, qd)) = (*lock(&motion)).at(t) else {
                    continue;
                };
                seq += 1;
                let (Ok(q_rad), Ok(qd_radps)) =
                    (JointVec::from_slice(&q), JointVec::from_slice(&qd))
                else {
                    continue;
                };
                let msg = Message::DeviceJointState(DeviceJointState {
                    seq,
                    sent_ns: 0,
                    q_rad,
                    qd_radps,
                });
                if let Ok(bytes) = encode_to_vec(&msg) {
                    let _ = publisher.put(bytes).await;
                }
            }
        });
        Ok(())
    }

    fn set_device(&self, m: Motion) {
        *lock(&self.device) = m;
    }

    /// Polls every 5 ms until `cond(setpoints, states)` holds; returns the monitor time then.
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        cond: impl Fn(&[(f64, Setpoint)], &[(f64, SlaveState)]) -> bool,
    ) -> Result<f64> {
        let until = Instant::now() + timeout;
        loop {
            if cond(&lock(&self.setpoints), &lock(&self.states)) {
                return Ok(self.now());
            }
            if Instant::now() > until {
                bail!("timed out after {timeout:?} waiting for {what}");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn setpoints(&self) -> Vec<(f64, Setpoint)> {
        lock(&self.setpoints).clone()
    }

    fn states(&self) -> Vec<(f64, SlaveState)> {
        lock(&self.states).clone()
    }

    fn torques(&self) -> Vec<(f64, DeviceTorque)> {
        lock(&self.torques).clone()
    }
}

/// Both stations report `state` in a message received after monitor time `after`.
fn both_in(
    sp: &[(f64, Setpoint)],
    st: &[(f64, SlaveState)],
    state: TeleopState,
    after: f64,
) -> bool {
    sp.iter()
        .rev()
        .take_while(|(t, _)| *t > after)
        .any(|(_, s)| s.master_state == state)
        && st
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .any(|(_, s)| s.state == state)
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

/// Whether `want` occurs in `have` in this order (not necessarily adjacent).
fn in_order(have: &[(String, String, String)], want: &[(&str, &str, &str)]) -> bool {
    let mut it = have.iter();
    want.iter()
        .all(|w| it.any(|h| h.0 == w.0 && h.1 == w.1 && (w.2 == "*" || h.2 == w.2)))
}

fn mm(m: f64) -> f64 {
    m * 1e3
}

/// (a) Clutch: while pressed the slave stays still although the master keeps moving along the
/// W path; the release re-takes the offset without a jump; then the slave tracks again.
#[test]
fn clutch_holds_the_slave_while_the_master_moves_and_release_does_not_jump() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let rec = dir.path().join("master.mcap");
    let rec_s = rec.display().to_string();
    let (mut s, mut m, mon) = start(
        dir.path(),
        port,
        (SLAVE_NEAR_START_TOML, 12.0),
        (11.0, &["--record", &rec_s]),
    )?;
    wait_enabled(&mon, &m)?;
    std::thread::sleep(Duration::from_millis(1500));
    // Press only in a steady ENABLED: a loaded machine can HOLD the pair for a moment, and a
    // clutch pressed while re-ALIGNING keeps the master ALIGNING (and its operator still) for
    // the whole window.
    mon.wait_for(
        "master steadily enabled",
        Duration::from_secs(8),
        |sp, _| {
            let Some(&(t_last, _)) = sp.last() else {
                return false;
            };
            sp.first().is_some_and(|(t0, _)| *t0 < t_last - 0.3)
                && sp
                    .iter()
                    .rev()
                    .take_while(|(t, _)| *t > t_last - 0.3)
                    .all(|(_, p)| p.master_state == TeleopState::Enabled)
        },
    )
    .with_context(|| m.logs())?;
    ctl(port, &["clutch", "press"])?;
    std::thread::sleep(Duration::from_millis(1500));
    ctl(port, &["clutch", "release"])?;
    std::thread::sleep(Duration::from_millis(2500));
    let setpoints = mon.setpoints();
    let states = mon.states();
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());

    // The clutch window as the setpoints received say it.
    let clutched: Vec<&(f64, Setpoint)> = setpoints.iter().filter(|(_, p)| p.clutch).collect();
    let (Some(first), Some(last)) = (clutched.first(), clutched.last()) else {
        bail!("no clutched setpoint received");
    };
    let (t_press, t_release) = (first.0, last.0);
    assert!(
        clutched.len() > 1000,
        "{} clutched setpoints",
        clutched.len()
    );
    assert!(
        clutched
            .iter()
            .all(|(t, _)| *t <= t_release && *t >= t_press),
        "clutch not one window"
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
    let recording = station_runtime::read_recording(&rec)?;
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
    let after: Vec<&(f64, Setpoint)> = setpoints.iter().filter(|(t, _)| *t > t_release).collect();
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
    let ss = read_json(&dir.path().join("slave.json"))?;
    let tracking_mean = ss["tracking_error_m"]["mean"].as_f64().unwrap_or(f64::NAN);
    println!(
        "({not_enabled} of {} slave states and {master_not_enabled} of {} master samples while \
         clutched not ENABLED)",
        inside.len(),
        clutched_internal.len()
    );
    println!(
        "clutch {:.2} s: master moved {:.1} mm, slave moved {:.3} mm, clutched setpoint spread \
         {:.6} mm; release: setpoint jump {:.4} mm, max setpoint step {:.4} mm, max slave step \
         {:.4} mm; after release the slave moved {:.1} mm; tracking error mean {:.3} mm",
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
         ({master_not_enabled} samples not ENABLED; first {:?}, last {:?})",
        master_states.first(),
        master_states.last()
    );
    // The operator walks at 2 cm/s; the master end-effector lags it a little.
    assert!(
        master_path > 0.5 * 0.02 * master_enabled_s,
        "master moved {master_path} m in {master_enabled_s} s ENABLED while clutched"
    );
    assert!(sp_spread < 1e-9, "clutched setpoint moved {sp_spread} m");
    assert!(
        slave_motion < 5e-4,
        "slave moved {slave_motion} m while clutched"
    );
    assert!(
        release_jump < 1e-4,
        "setpoint jumped {release_jump} m at release"
    );
    assert!(
        sp_step < 5e-4,
        "setpoint step {sp_step} m around the release"
    );
    assert!(
        slave_step < 5e-4,
        "slave step {slave_step} m around the release"
    );
    assert!(
        resumed > 0.01,
        "slave moved only {resumed} m after the release"
    );
    assert!(
        tracking_mean < 1e-3,
        "tracking error mean {tracking_mean} m"
    );
    let last = states.last().map(|(_, s)| s.state);
    assert_eq!(last, Some(TeleopState::Enabled), "{:?}", steps(&ss));
    Ok(())
}

/// (b) The null-space law changes at run time, tmi -> yoshikawa -> tmi, visible in the
/// master's recording and summary, without a jump of the slave; (e) then disengage puts both
/// stations in DISABLED, and engage brings them back through ALIGNING to ENABLED.
#[test]
fn mode_changes_apply_without_a_jump_then_disengage_and_engage() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let rec = dir.path().join("master.mcap");
    let rec_s = rec.display().to_string();
    let (mut s, mut m, mon) = start(
        dir.path(),
        port,
        (SLAVE_NEAR_START_TOML, 13.0),
        (12.0, &["--record", &rec_s]),
    )?;
    let t_enabled = wait_enabled(&mon, &m)?;
    std::thread::sleep(Duration::from_millis(1000));
    ctl(port, &["mode", "yoshikawa"])?;
    std::thread::sleep(Duration::from_millis(1500));
    ctl(port, &["mode", "tmi"])?;
    std::thread::sleep(Duration::from_millis(1000));
    let t_disengage = mon.now();
    ctl(port, &["disengage"])?;
    let t_disabled = mon.wait_for("both disabled", Duration::from_secs(3), |sp, st| {
        both_in(sp, st, TeleopState::Disabled, t_disengage)
    })?;
    std::thread::sleep(Duration::from_millis(500));
    let t_engage = mon.now();
    ctl(port, &["engage"])?;
    let t_aligning = mon.wait_for("master aligning", Duration::from_secs(3), |sp, _| {
        sp.iter()
            .rev()
            .take_while(|(t, _)| *t > t_engage)
            .any(|(_, p)| p.master_state == TeleopState::Aligning)
    })?;
    let t_reengaged = mon.wait_for("both enabled again", Duration::from_secs(5), |sp, st| {
        both_in(sp, st, TeleopState::Enabled, t_aligning)
    })?;
    let states = mon.states();
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());

    // The master's recording shows the law in use, tick by tick.
    let recording = station_runtime::read_recording(&rec)?;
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
    assert_eq!(names, ["tmi", "yoshikawa", "tmi"], "{modes:?}");
    let yoshikawa_ticks = modes[1].1;
    let mu: Vec<f64> = internal
        .iter()
        .filter(|j| j["null_space_mode"] == "yoshikawa")
        .filter_map(|j| j["mu"].as_f64())
        .collect();
    let ms = read_json(&dir.path().join("master.json"))?;
    assert_eq!(ms["null_space"]["mode_changes"], 2, "{}", ms["null_space"]);
    assert_eq!(ms["null_space"]["final_mode"], "tmi");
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
        "yoshikawa for {yoshikawa_ticks} ticks (mu {:.4} -> {:.4}); {not_enabled} slave states \
         not ENABLED (load); slave max step while \
         following through both changes {:.4} mm; disengage -> both disabled {:.0} ms; engage \
         -> master aligning {:.0} ms -> both enabled {:.0} ms",
        mu.first().copied().unwrap_or(f64::NAN),
        mu.last().copied().unwrap_or(f64::NAN),
        mm(slave_step),
        (t_disabled - t_disengage) * 1e3,
        (t_aligning - t_engage) * 1e3,
        (t_reengaged - t_engage) * 1e3,
    );
    assert!(yoshikawa_ticks > 1000, "{modes:?}");
    assert!(slave_step < 5e-4, "slave step {slave_step} m");
    let ss = read_json(&dir.path().join("slave.json"))?;
    let (mt, st) = (steps(&ms), steps(&ss));
    let cycle = [
        ("aligning", "enabled", "aligned"),
        ("enabled", "disabled", "operator_disengage"),
        ("disabled", "aligning", "operator_engage"),
        ("aligning", "enabled", "aligned"),
    ];
    assert!(in_order(&mt, &cycle), "master {mt:?}");
    assert!(in_order(&st, &cycle), "slave {st:?}");
    Ok(())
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
    let port = free_port()?;
    // The slave starts where the device's initial pose maps to: the paper's start point.
    let (mut s, mut m, mon) = start(
        dir.path(),
        port,
        ("", 10.0),
        (9.0, &["--device", "external"]),
    )?;
    let q0 = control::paper::MASTER_Q0;
    // The master publishes torques from its start, before any device state: wait for some.
    let until = Instant::now() + Duration::from_secs(5);
    while mon.torques().len() < 50 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    let t_device = mon.now();
    let before_device = mon.torques();
    mon.set_device(Motion::Still(q0));
    mon.play_device()?;
    wait_enabled(&mon, &m)?;
    let t0 = mon.now();
    let sine = Motion::Sine {
        base: q0,
        amp: 0.08,
        omega: std::f64::consts::TAU / 4.0,
        t0,
    };
    mon.set_device(sine);
    std::thread::sleep(Duration::from_millis(4000));
    let t_silent = mon.now();
    mon.set_device(Motion::Silent);
    std::thread::sleep(Duration::from_millis(600));
    let t_end = mon.now();
    let states = mon.states();
    let torques = mon.torques();
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());

    // The slave follows FK(q_device(t)) (the device pose when its state arrived here).
    let robot = control::paper::master();
    let mut errors = Vec::new();
    let mut first_ee: Option<Vector2<f64>> = None;
    let mut span = 0.0_f64;
    let mut not_enabled = 0;
    for (t, st) in states
        .iter()
        .filter(|(t, _)| *t > t0 + 0.2 && *t < t_silent)
    {
        let Some((q, _)) = sine.at(*t) else { continue };
        // A loaded machine can make either station HOLD briefly; the slave re-aligns then.
        if st.state != TeleopState::Enabled {
            not_enabled += 1;
            continue;
        }
        let mapped = robot.forward(&SVector::from(q));
        errors.push((v2(st.ee_position_m) - mapped).norm());
        let ee = v2(st.ee_position_m);
        span = span.max((ee - *first_ee.get_or_insert(ee)).norm());
    }
    assert!(errors.len() > 3000, "{} slave states", errors.len());
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let max = errors.iter().copied().fold(0.0, f64::max);
    // Torques: enabled only while moving; a silent device puts the master in HOLD.
    let enabled_share = |a: f64, b: f64| {
        let w: Vec<_> = torques.iter().filter(|(t, _)| *t > a && *t < b).collect();
        let on = w.iter().filter(|(_, d)| d.enabled).count();
        (on, w.len())
    };
    let (on_following, n_following) = enabled_share(t0 + 0.1, t_silent);
    let (on_silent, n_silent) = enabled_share(t_silent + 0.1, t_end);
    let finite = torques
        .iter()
        .all(|(_, d)| d.tau_nm.len() == 4 && d.tau_nm.as_slice().iter().all(|v| v.is_finite()));
    println!(
        "external device: slave vs FK(device) error mean {:.3} mm max {:.3} mm over {} states \
         (span {:.1} mm, {not_enabled} not ENABLED); torques before the device {} (enabled \
         {}), while following {on_following}/{n_following} enabled, device silent {on_silent}/{n_silent} enabled",
        mm(mean),
        mm(max),
        errors.len(),
        mm(span),
        before_device.len(),
        before_device.iter().filter(|(_, d)| d.enabled).count(),
    );
    assert!(
        !before_device.is_empty(),
        "no torque before the device started"
    );
    assert!(
        before_device
            .iter()
            .all(|(t, d)| !d.enabled && *t < t_device),
        "a torque was enabled before the device published"
    );
    assert!(span > 0.02, "the slave moved only {span} m");
    assert!(mean < 1e-3, "mean error {mean} m");
    assert!(max < 3e-3, "max error {max} m");
    assert!(finite, "a torque was not 4 finite values");
    assert!(n_following > 3000, "{n_following} torques while following");
    // Only a HOLD (a late device sample or slave state on a loaded machine) disables them.
    assert!(
        on_following * 100 >= n_following * 95,
        "{on_following}/{n_following} torques enabled while following"
    );
    assert!(
        n_silent > 300,
        "{n_silent} torques while the device was silent"
    );
    assert_eq!(on_silent, 0, "torque enabled while the device was silent");
    let ms = read_json(&dir.path().join("master.json"))?;
    assert_eq!(ms["device"], "external");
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
        "{mt:?}"
    );
    assert_eq!(ms["final_state"], "hold", "{mt:?}");
    Ok(())
}

/// (d) Peer fault: a device glitch (the external master jumps 0.25 rad in joint 0, ~8 cm at
/// the end-effector) makes the following slave fault; the master leaves ENABLED for FAULT with
/// `peer_fault` within a bounded time; one `teleop-ctl reset` brings both back through
/// DISABLED and ALIGNING to ENABLED.
#[test]
fn slave_fault_faults_the_master_and_one_reset_recovers_both() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    let (mut s, mut m, mon) = start(
        dir.path(),
        port,
        ("", 10.0),
        (9.0, &["--device", "external"]),
    )?;
    let q0 = control::paper::MASTER_Q0;
    mon.set_device(Motion::Still(q0));
    mon.play_device()?;
    wait_enabled(&mon, &m)?;
    std::thread::sleep(Duration::from_millis(300));
    let mut jumped = q0;
    jumped[0] += 0.25;
    // The glitch moves the mapped pose 6-12 cm: beyond the slave's 5 cm tracking-fault limit.
    let robot = control::paper::master();
    let glitch = (robot.forward(&SVector::from(jumped)) - robot.forward(&SVector::from(q0))).norm();
    assert!((0.06..0.12).contains(&glitch), "glitch {glitch} m");
    let t_jump = mon.now();
    mon.set_device(Motion::Still(jumped));
    let t_slave_fault = mon
        .wait_for("slave fault", Duration::from_secs(2), |_, st| {
            st.iter()
                .rev()
                .take_while(|(t, _)| *t > t_jump)
                .any(|(_, s)| s.state == TeleopState::Fault)
        })
        .with_context(|| {
            let last = mon.states().last().map(|(_, s)| *s);
            let sp = mon.setpoints().last().map(|(_, p)| *p);
            format!("last slave state {last:?}\nlast setpoint {sp:?}")
        })?;
    mon.wait_for("master fault", Duration::from_secs(2), |sp, _| {
        sp.iter()
            .rev()
            .take_while(|(t, _)| *t > t_jump)
            .any(|(_, p)| p.master_state == TeleopState::Fault)
    })?;
    std::thread::sleep(Duration::from_millis(500));
    let t_reset = mon.now();
    ctl(port, &["reset"])?;
    let t_back = mon.wait_for(
        "both enabled after the reset",
        Duration::from_secs(6),
        |sp, st| both_in(sp, st, TeleopState::Enabled, t_reset),
    )?;
    let setpoints = mon.setpoints();
    let states = mon.states();
    assert!(m.wait(Duration::from_secs(30))?, "{}", m.logs());
    assert!(s.wait(Duration::from_secs(30))?, "{}", s.logs());

    let first = |pred: &dyn Fn(TeleopState) -> bool, from: f64| -> f64 {
        setpoints
            .iter()
            .find(|(t, p)| *t > from && pred(p.master_state))
            .map_or(f64::NAN, |(t, _)| *t)
    };
    let slave_first_fault = states
        .iter()
        .find(|(t, s)| *t > t_jump && s.state == TeleopState::Fault)
        .map_or(f64::NAN, |(t, _)| *t);
    let master_first_fault = first(&|s| s == TeleopState::Fault, t_jump);
    let latency_ms = (master_first_fault - slave_first_fault) * 1e3;
    let master_disabled = first(&|s| s == TeleopState::Disabled, t_reset);
    let master_aligning = first(&|s| s == TeleopState::Aligning, t_reset);
    println!(
        "peer fault: glitch {:.1} mm; jump -> slave FAULT {:.1} ms, slave FAULT -> master FAULT {latency_ms:.1} ms \
         (as received here); reset -> master DISABLED {:.0} ms -> ALIGNING {:.0} ms -> both \
         ENABLED {:.0} ms",
        mm(glitch),
        (slave_first_fault - t_jump) * 1e3,
        (master_disabled - t_reset) * 1e3,
        (master_aligning - t_reset) * 1e3,
        (t_back - t_reset) * 1e3,
    );
    assert!(t_slave_fault - t_jump < 1.0);
    assert!(
        (-2.0..=50.0).contains(&latency_ms),
        "master FAULT {latency_ms} ms after the slave's"
    );
    let ms = read_json(&dir.path().join("master.json"))?;
    let ss = read_json(&dir.path().join("slave.json"))?;
    let (mt, st) = (steps(&ms), steps(&ss));
    assert!(
        in_order(
            &mt,
            &[
                ("aligning", "enabled", "aligned"),
                ("enabled", "fault", "peer_fault"),
                ("fault", "disabled", "fault_reset"),
                ("disabled", "aligning", "operator_engage"),
                ("aligning", "enabled", "aligned"),
            ]
        ),
        "master {mt:?}"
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
        "slave {st:?}"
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
        "slave {st:?}"
    );
    // One reset was enough: the master did not drop it while the slave still said FAULT.
    assert_eq!(ms["refused_resets"], 0);
    Ok(())
}
