//! End-to-end test of the slave's external robot (`slave-station --robot external`): the real
//! slave and master binaries on loopback, the test's [`Monitor`] linked to both, and a fake
//! robot driver of the test's own ([`Driver`]: its own Zenoh session linked to the slave) that
//! publishes `DeviceJointState` on `teleop/<rig>/slave/robot/joint_state` at about 1 kHz and is
//! a perfect position servo: its joints are the last `JointCommand`'s positions (rates) while
//! it is `enabled`, and stay where they are while it is not.
//!
//! What the slave must do with it: stay DISABLED, commanding `enabled = false`, until the
//! driver publishes; then align and follow the master with the driver's joints as its own
//! (its reported end-effector is FK of what the driver measures), commanding `enabled = true`
//! exactly while ALIGNING or ENABLED; HOLD (`link_stale`) within the link rule's budget when
//! the driver falls silent, commanding `enabled = false` from then on; and reject (count,
//! ignore) joint states with the wrong number of joints. Each command is paired with the
//! slave state of the same tick (both sequence numbers count the slave's ticks from 1, one
//! message per tick with `state_decimation = 1`), so that part of the checks needs no timing
//! margin. Every wait is on a condition with a timeout, every failure says what the stations
//! did ([`diagnose`]), and the tests run one at a time ([`serial`]).

use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use control::nalgebra::{SVector, Vector2};
use integration_tests::{
    Delivery, Monitor, Ports, Station, Timeline, WAIT, diagnose, diagnosed, lock, num, read_json,
    serial, start_pair, station_line, stop_all, transitions, zerr,
};
use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, JointCommand, JointVec, Message, SlaveState, TeleopState, decode_as,
    encode_to_vec,
};
use station_runtime::net::{NetArgs, Transport, declare_rt_publisher};
use station_runtime::recorder::unix_time_ns;
use zenoh::Wait;

/// Timeout of the wait for both stations to reach ENABLED: the slave aligns from the paper's
/// start point to the W path's first point (about 47 cm at `align_speed_mps` = 5 cm/s: 9-10 s
/// on a quiet host); a noisy host stretches that. Well below the stations' [`CAP_S`] of 90 s.
///
/// [`CAP_S`]: integration_tests::CAP_S
const ALIGN_WAIT: Duration = Duration::from_secs(50);

/// How many ENABLED slave states (ticks) the following window must hold: 3 s at 1 kHz.
const FOLLOW_TICKS: usize = 3000;

/// The slave's default start pose (`initial_ee_m` = the paper's start point), as the station
/// computes it.
fn start_pose() -> Result<[f64; 2]> {
    let q = control::paper::slave()
        .inverse_kinematics(&Vector2::new(0.48, -0.35), &SVector::from([0.0, 0.4]))
        .map_err(|e| anyhow::anyhow!("IK of the slave's start point: {e:?}"))?;
    Ok([q[0], q[1]])
}

/// FK of the paper slave, m.
fn fk(q: [f64; 2]) -> [f64; 2] {
    let x = control::paper::slave().forward(&SVector::from(q));
    [x.x, x.y]
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Joint positions as bits, for exact comparisons (the wire carries `f64` unchanged).
fn bits(q: &[f64]) -> Vec<u64> {
    q.iter().map(|v| v.to_bits()).collect()
}

/// What the fake driver publishes on each of its ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Play {
    /// Nothing (a driver not started yet, or fallen silent); its joints do not move.
    Silent,
    /// Its 2 joints, after servoing them to the newest command.
    Servo,
    /// A joint state with these 3 joints (wrong for the 2-joint slave); its joints do not move.
    ThreeJoints([f64; 3]),
}

/// A 2-joint state the driver published.
#[derive(Debug, Clone, Copy)]
struct Published {
    /// Its send stamp, ns since the UNIX epoch.
    sent_ns: u64,
    /// When its put returned, ns since the UNIX epoch.
    done_ns: u64,
    /// Its joint positions, rad.
    q: [f64; 2],
}

/// What the driver thread and the command subscriber share with the test.
struct Shared {
    play: Mutex<Play>,
    /// The newest command received.
    last: Mutex<Option<JointCommand>>,
    /// Every command received, with its receive time (ns since the UNIX epoch).
    commands: Mutex<Vec<(u64, JointCommand)>>,
    /// Every 2-joint state published.
    published: Mutex<Vec<Published>>,
    /// 3-joint states published.
    three_published: AtomicU64,
    /// Driver ticks run (incremented at the end of each).
    ticks: AtomicU64,
    /// Largest gap between two consecutive driver ticks, ns.
    max_gap_ns: AtomicU64,
    stop: AtomicBool,
}

/// The test's fake robot driver: its own Zenoh session linked to the slave only (on the
/// stations' LowLatency transport, no listener, no gossip, as the [`Monitor`] does), a
/// subscriber that keeps every `JointCommand`, and a thread that ticks at 1 kHz (absolute
/// deadlines; after a stall of more than 20 ms it starts again from now instead of bursting)
/// and publishes what [`Play`] says, the way a station publishes its control data
/// (`declare_rt_publisher`: `CongestionControl::Drop`, real-time priority, express).
struct Driver {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    _session: zenoh::Session,
    _rt: tokio::runtime::Runtime,
}

impl Driver {
    /// Connects to the slave's `--listen` port; the joints start at `q0`, nothing is published
    /// until [`Self::set`] says so.
    fn connect(slave_port: u16, q0: [f64; 2]) -> Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let rig = Rig::default();
        let shared = Arc::new(Shared {
            play: Mutex::new(Play::Silent),
            last: Mutex::new(None),
            commands: Mutex::new(Vec::new()),
            published: Mutex::new(Vec::new()),
            three_published: AtomicU64::new(0),
            ticks: AtomicU64::new(0),
            max_gap_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let (session, sub, publisher) = rt.block_on(async {
            let net = NetArgs {
                connect: vec![format!("tcp/127.0.0.1:{slave_port}")],
                transport: Some(Transport::LowLatency),
                cfg: vec![
                    "listen/endpoints:[]".into(),
                    "scouting/gossip/enabled:false".into(),
                ],
                ..NetArgs::default()
            };
            let session = net.open().await?;
            let sh = Arc::clone(&shared);
            let sub = session
                .declare_subscriber(keys::robot_command(&rig))
                .callback(move |s| {
                    if let Ok(c) = decode_as::<JointCommand>(&s.payload().to_bytes()) {
                        let now = unix_time_ns();
                        *lock(&sh.last) = Some(c);
                        lock(&sh.commands).push((now, c));
                    }
                })
                .await
                .map_err(zerr)?;
            let publisher = declare_rt_publisher(&session, &keys::robot_joint_state(&rig))
                .await
                .map_err(anyhow::Error::msg)?;
            anyhow::Ok((session, sub, publisher))
        })?;
        let sh = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("fake-robot".into())
            .spawn(move || {
                let period = Duration::from_millis(1);
                let (mut q, mut qd) = (q0, [0.0; 2]);
                let mut seq = 0;
                let mut next = Instant::now();
                let mut prev = Instant::now();
                while !sh.stop.load(Ordering::Relaxed) {
                    next += period;
                    let now = Instant::now();
                    if next > now {
                        std::thread::sleep(next - now);
                    } else if now - next > Duration::from_millis(20) {
                        next = now;
                    }
                    let woke = Instant::now();
                    let gap = u64::try_from((woke - prev).as_nanos()).unwrap_or(u64::MAX);
                    sh.max_gap_ns.fetch_max(gap, Ordering::Relaxed);
                    prev = woke;
                    let play = *lock(&sh.play);
                    let joints: Option<(Vec<f64>, Vec<f64>)> = match play {
                        Play::Silent => None,
                        Play::Servo => {
                            // The perfect servo: at the commanded pose (and rates) while
                            // enabled; held still (zero rates) while not.
                            match *lock(&sh.last) {
                                Some(c) if c.enabled => {
                                    let (cq, cqd) = (c.q_rad.as_slice(), c.qd_radps.as_slice());
                                    if cq.len() == 2 && cqd.len() == 2 {
                                        q = [cq[0], cq[1]];
                                        qd = [cqd[0], cqd[1]];
                                    }
                                }
                                Some(_) => qd = [0.0; 2],
                                None => {}
                            }
                            Some((q.to_vec(), qd.to_vec()))
                        }
                        Play::ThreeJoints(j) => Some((j.to_vec(), vec![0.0; 3])),
                    };
                    if let Some((jq, jqd)) = joints {
                        if let (Ok(q_rad), Ok(qd_radps)) =
                            (JointVec::from_slice(&jq), JointVec::from_slice(&jqd))
                        {
                            seq += 1;
                            let sent_ns = unix_time_ns();
                            let msg = Message::DeviceJointState(DeviceJointState {
                                seq,
                                sent_ns,
                                q_rad,
                                qd_radps,
                            });
                            if let Ok(bytes) = encode_to_vec(&msg) {
                                let _ = publisher.put(bytes).wait();
                            }
                            let done_ns = unix_time_ns();
                            if jq.len() == 2 {
                                lock(&sh.published).push(Published {
                                    sent_ns,
                                    done_ns,
                                    q,
                                });
                            } else {
                                sh.three_published.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    sh.ticks.fetch_add(1, Ordering::Relaxed);
                }
            })
            .context("spawning the fake robot thread")?;
        Ok(Self {
            shared,
            thread: Some(thread),
            _sub: sub,
            _session: session,
            _rt: rt,
        })
    }

    /// What the driver publishes from now on; returns once a whole tick of the driver has run
    /// with it (at most `WAIT`), so that nothing of the previous play is published after.
    fn set(&self, play: Play) -> Result<()> {
        *lock(&self.shared.play) = play;
        let seen = self.shared.ticks.load(Ordering::Relaxed);
        let until = Instant::now() + WAIT;
        while self.shared.ticks.load(Ordering::Relaxed) < seen + 2 {
            if Instant::now() > until {
                bail!("the fake robot thread ran no tick within {WAIT:?}");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    fn commands(&self) -> Vec<(u64, JointCommand)> {
        lock(&self.shared.commands).clone()
    }

    fn n_commands(&self) -> usize {
        lock(&self.shared.commands).len()
    }

    fn commands_from_seq(&self, seq: u64) -> usize {
        lock(&self.shared.commands)
            .iter()
            .filter(|(_, c)| c.seq >= seq)
            .count()
    }

    fn published(&self) -> Vec<Published> {
        lock(&self.shared.published).clone()
    }

    fn three_published(&self) -> u64 {
        self.shared.three_published.load(Ordering::Relaxed)
    }

    /// One line for messages.
    fn describe(&self) -> String {
        format!(
            "fake robot: {} commands received, {} 2-joint and {} 3-joint states published in \
             {} ticks (longest gap between ticks {:.1} ms)",
            self.n_commands(),
            lock(&self.shared.published).len(),
            self.three_published(),
            self.shared.ticks.load(Ordering::Relaxed),
            self.shared.max_gap_ns.load(Ordering::Relaxed) as f64 * 1e-6
        )
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The slave with `--robot external` (default config: it starts at the paper's start point),
/// the default master (simulated, W path, tmi, engaged at start) and the monitor.
fn start(dir: &Path, ports: Ports) -> Result<(Station, Station, Monitor)> {
    start_pair(dir, ports, ("", &["--robot", "external"]), ("master", &[]))
}

/// For each command paired with the slave state of the same tick (same seq): how many pairs,
/// and those whose `enabled` is not "the slave is ALIGNING or ENABLED" as (seq, enabled, state).
fn pair_commands(
    commands: &[(u64, JointCommand)],
    states: &[(f64, SlaveState)],
) -> (usize, Vec<(u64, bool, TeleopState)>) {
    let by_seq: HashMap<u64, TeleopState> = states.iter().map(|(_, s)| (s.seq, s.state)).collect();
    let mut paired = 0;
    let mut wrong = Vec::new();
    for (_, c) in commands {
        if let Some(st) = by_seq.get(&c.seq) {
            paired += 1;
            if c.enabled != st.is_moving() {
                wrong.push((c.seq, c.enabled, *st));
            }
        }
    }
    (paired, wrong)
}

/// The external robot drives the slave: DISABLED with `enabled = false` commands until the
/// driver publishes; then both stations ENABLED, the slave's end-effector FK of the driver's
/// joints and moving along the path, commands `enabled` exactly while ALIGNING/ENABLED; a
/// silent driver HOLDs the slave (`link_stale`) within the link rule's budget, and every
/// command after that HOLD is `enabled = false`; the summary says `robot = "external"`.
#[test]
fn external_robot_follows_the_master_and_holds_when_silent() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let q0 = start_pose()?;
        let (mut s, mut m, mon) = start(dir, ports)?;
        let driver = Driver::connect(ports.slave, q0)?;

        // 1. Before the driver publishes: the master is engaged (it would make a slave with a
        // live robot align) and the slave commands its robot every tick; wait for 500 of
        // each, then the slave must have stayed DISABLED and every command `enabled = false`.
        mon.wait_for(
            "500 engaged setpoints, 500 slave states and 500 robot commands before the driver \
             publishes",
            WAIT,
            |s| {
                s.setpoints_after(0.0, |p| p.engaged) >= 500
                    && s.states.len() >= 500
                    && driver.n_commands() >= 500
            },
        )?;
        let before_cmds = driver.commands();
        let before_states = mon.states();
        let t_publish = mon.now();
        driver.set(Play::Servo)?;

        // 2. The driver publishes: both ENABLED, then the slave follows for FOLLOW_TICKS ticks.
        let t_enabled = mon.wait_for("both stations ENABLED", ALIGN_WAIT, |s| {
            s.both_in(TeleopState::Enabled, t_publish)
        })?;
        mon.wait_for(
            &format!("{FOLLOW_TICKS} ENABLED slave states"),
            Duration::from_secs(60),
            |s| s.states_after(t_enabled, |st| st.state == TeleopState::Enabled) >= FOLLOW_TICKS,
        )?;
        // Silence must find the slave following, not re-aligning after a HOLD of the host's.
        mon.wait_for("the slave steadily ENABLED for 0.3 s", WAIT, |s| {
            s.slave_steady(TeleopState::Enabled, 0.3)
        })?;

        // 3. The driver falls silent.
        driver.set(Play::Silent)?;
        let published = driver.published();
        // The silence starts when the driver's last state has left it (its put returned): a
        // stall of the test's own between stamping and sending that state is not the slave's.
        let Some(last) = published.last() else {
            bail!("the driver published nothing");
        };
        let t_silent = mon.sent_s(last.done_ns);
        mon.wait_for("slave HOLD after the driver fell silent", WAIT, |s| {
            s.slave_in(TeleopState::Hold, t_silent)
        })?;
        let hold_seq = mon
            .states()
            .iter()
            .find(|(t, st)| *t > t_silent && st.state == TeleopState::Hold)
            .map(|(_, st)| st.seq)
            .context("no HOLD state")?;
        mon.wait_for("500 robot commands from the slave's HOLD on", WAIT, |_| {
            driver.commands_from_seq(hold_seq) >= 500
        })?;
        let states = mon.states();
        let commands = driver.commands();
        let driver_text = driver.describe();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = format!("{}{}\n{driver_text}", diagnose(dir), mon.health_text());
        println!("{}", station_line(dir));
        println!("{driver_text}");
        let slave_stream: Vec<(TeleopState, f64)> = states
            .iter()
            .map(|(_, st)| (st.state, mon.sent_s(st.sent_ns)))
            .collect();
        let tl = Timeline::fit("slave", &ss, &slave_stream)?;

        // 1. Before the driver: DISABLED, holding, no command enabled; and the slave's first
        // state out of DISABLED is sent after the driver's first joint state.
        let before_enabled = before_cmds.iter().filter(|(_, c)| c.enabled).count();
        let before_not_disabled = before_states
            .iter()
            .filter(|(_, st)| st.state != TeleopState::Disabled)
            .count();
        // (Send stamps on the host's one clock: exact, unlike the timeline's few ms.)
        let first_not_disabled = states
            .iter()
            .find(|(_, st)| st.state != TeleopState::Disabled)
            .map(|(_, st)| mon.sent_s(st.sent_ns));
        let first_published = published.first().map(|p| mon.sent_s(p.sent_ns));

        // 2a. The slave reports what the robot measures: every state's joints are the start
        // pose or a state the driver published (bit for bit), its end-effector FK of them.
        let q_published: HashSet<Vec<u64>> = published.iter().map(|p| bits(&p.q)).collect();
        let q0_bits = bits(&q0);
        let foreign = states
            .iter()
            .filter(|(_, st)| {
                let b = bits(st.q_rad.as_slice());
                b != q0_bits && !q_published.contains(&b)
            })
            .count();
        let fk_err = states
            .iter()
            .filter(|(_, st)| st.q_rad.len() == 2)
            .map(|(_, st)| {
                let q = st.q_rad.as_slice();
                dist(st.ee_position_m, fk([q[0], q[1]]))
            })
            .fold(0.0, f64::max);
        // 2b. Following: ENABLED states sent from 0.2 s after the first ENABLED to the silence
        // (the start of a re-ENABLE after a HOLD of the host's is settling, as in
        // `tests/operator.rs`): span of the end-effector, and how many ticks after the slave
        // commanded a pose the robot reported it (the servo loop's round trip).
        let enabled_at: Vec<f64> = tl
            .steps
            .iter()
            .filter(|st| st.to == "enabled")
            .map(|st| tl.at(st.t_s))
            .collect();
        let Some(&first_enabled) = enabled_at.first() else {
            bail!("the slave never entered ENABLED\n{diag}");
        };
        let (a, b) = (first_enabled + 0.2, t_silent);
        let mut first_cmd_of: HashMap<Vec<u64>, u64> = HashMap::new();
        for (_, c) in &commands {
            if c.enabled {
                first_cmd_of
                    .entry(bits(c.q_rad.as_slice()))
                    .or_insert(c.seq);
            }
        }
        let mut lags = Vec::new();
        let (mut unmatched, mut acausal, mut settling) = (0, 0, 0);
        let mut first_ee: Option<[f64; 2]> = None;
        let mut span = 0.0_f64;
        for (_, st) in &states {
            let sent = mon.sent_s(st.sent_ns);
            if st.state != TeleopState::Enabled || sent <= a || sent >= b {
                continue;
            }
            if enabled_at.iter().any(|e| sent >= *e && sent < e + 0.2) {
                settling += 1;
                continue;
            }
            let ee = st.ee_position_m;
            span = span.max(dist(ee, *first_ee.get_or_insert(ee)));
            match first_cmd_of.get(&bits(st.q_rad.as_slice())) {
                Some(&c) if c < st.seq => lags.push(st.seq - c),
                Some(_) => acausal += 1,
                None => unmatched += 1,
            }
        }
        lags.sort_unstable();
        let pct = |p: f64| {
            lags.get(((lags.len() as f64 - 1.0) * p).round() as usize)
                .copied()
                .unwrap_or(0)
        };
        let slave_enabled_s = tl.time_in(|x| x == "enabled", a, b);
        // 2c. Commands: every tick's command, `enabled` exactly while ALIGNING/ENABLED.
        let (paired, wrong) = pair_commands(&commands, &states);
        let cmd_items: Vec<(u64, f64)> = commands
            .iter()
            .map(|(_, c)| (c.seq, mon.sent_s(c.sent_ns)))
            .collect();
        let cmd_delivery = Delivery::check("robot commands", &cmd_items, &ss["loop"], 1);
        let on_enabled = commands
            .iter()
            .filter(|(_, c)| c.enabled && tl.state_at(mon.sent_s(c.sent_ns)) == "enabled")
            .count();

        // 3. The silence: the slave's HOLD and the commands from then on.
        let hold = tl
            .steps
            .iter()
            .find(|st| st.to == "hold" && tl.at(st.t_s) >= t_silent - 0.001)
            .map(|st| (tl.at(st.t_s), st.from.clone(), st.reason.clone()));
        let hold_state_sent = states
            .iter()
            .find(|(_, st)| st.seq == hold_seq)
            .map(|(_, st)| mon.sent_s(st.sent_ns));
        // The reason the HOLD states give: the silent robot, `device_lost`.
        let hold_faults: HashSet<String> = states
            .iter()
            .filter(|(_, st)| st.seq >= hold_seq && st.state == TeleopState::Hold)
            .map(|(_, st)| format!("{:?}", st.fault))
            .collect();
        let after_hold: Vec<&JointCommand> = commands
            .iter()
            .map(|(_, c)| c)
            .filter(|c| c.seq >= hold_seq)
            .collect();
        let after_hold_enabled = after_hold.iter().filter(|c| c.enabled).count();
        let robot_budget_ms = num(&ss, &["robot_link_rule", "budget_ms_max_used"]);
        let slave_late_ms = num(&ss, &["loop", "lateness_us", "max"]) * 1e-3;
        // The slave declares a silent robot at the robot link's HOLD budget (at most the
        // largest in force during the run; the configured 20 ms if the summary lacks it), plus
        // a period, plus its own stall then (at most its worst lateness; at least the 4 ms of
        // noise), plus the delivery of the driver's last state (at most the slowest delivery
        // of a slave state to this process in the run, the same host's other direction; at
        // least 20 ms): at least 100 ms.
        let budget = if robot_budget_ms.is_finite() {
            robot_budget_ms
        } else {
            20.0
        };
        let delivery_ms = (mon.slowest_state_delivery_s() * 1e3).max(20.0);
        let hold_allowed_ms = 100.0_f64.max(budget + 1.0 + slave_late_ms.max(4.0) + delivery_ms);

        println!(
            "external robot: before the driver {} slave states ({before_not_disabled} not \
             DISABLED), {} commands ({before_enabled} enabled); driver's first state sent at \
             {first_published:?} s, the slave's first state not DISABLED at \
             {first_not_disabled:?} s; both ENABLED at {t_enabled:.3} s",
            before_states.len(),
            before_cmds.len(),
        );
        println!(
            "external robot: {} slave states, {foreign} with joints the driver did not \
             publish, |ee - FK(q)| max {fk_err:.3e} m; following window {:.2} s ({slave_enabled_s:.2} \
             s ENABLED): {} ENABLED states (+{settling} settling), end-effector span {:.1} mm, \
             robot reports the commanded pose p50 {} / p99 {} / max {} ticks later ({unmatched} \
             unmatched, {acausal} before their command); commands: {paired} paired with the \
             state of their tick, {} with enabled != (ALIGNING|ENABLED), {on_enabled} enabled \
             while ENABLED; {cmd_delivery}",
            states.len(),
            b - a,
            lags.len(),
            span * 1e3,
            pct(0.5),
            pct(0.99),
            lags.last().copied().unwrap_or(0),
            wrong.len(),
        );
        println!(
            "external robot: driver silent at {t_silent:.3} s, slave HOLD {hold:?} ({:.1} ms \
             later; first HOLD state sent {:.1} ms later; allowed {hold_allowed_ms:.1} ms: robot budget {budget:.1} ms, slave \
             lateness max {slave_late_ms:.1} ms, delivery {delivery_ms:.1} ms), HOLD states' fault {hold_faults:?}; {}/{} commands \
             enabled from the HOLD on; \
             summary robot {} robot_rejected {} robot_link_rule {}; tracking {}",
            hold.as_ref().map_or(f64::NAN, |h| (h.0 - t_silent) * 1e3),
            hold_state_sent.map_or(f64::NAN, |h| (h - t_silent) * 1e3),
            after_hold_enabled,
            after_hold.len(),
            ss["robot"],
            ss["robot_rejected"],
            ss["robot_link_rule"],
            ss["tracking_error_m"],
        );

        // 1.
        assert!(
            before_cmds.len() >= 500 && before_states.len() >= 500,
            "{} commands, {} states before the driver\n{diag}",
            before_cmds.len(),
            before_states.len()
        );
        assert_eq!(
            before_not_disabled, 0,
            "the slave left DISABLED before its robot published\n{diag}"
        );
        assert_eq!(
            before_enabled, 0,
            "a command was enabled before the robot published\n{diag}"
        );
        assert!(
            before_states
                .iter()
                .all(|(_, st)| bits(st.q_rad.as_slice()) == q0_bits),
            "before the robot published the slave reported joints other than its start pose\n{diag}"
        );
        assert!(
            matches!((first_published, first_not_disabled), (Some(p), Some(n)) if p >= t_publish && n > p),
            "the slave's first state not DISABLED ({first_not_disabled:?} s) does not come after \
             the driver's first state ({first_published:?} s, started at {t_publish:.3} s)\n{diag}"
        );
        // 2.
        assert_eq!(
            foreign, 0,
            "slave states with joints the robot never reported\n{diag}"
        );
        assert!(
            fk_err < 1e-9,
            "slave end-effector is not FK of its joints: {fk_err} m\n{diag}"
        );
        assert!(
            slave_enabled_s >= 0.5 * (b - a) && b - a >= 2.0,
            "the slave was ENABLED {slave_enabled_s:.2} s of the {:.2} s window\n{diag}",
            b - a
        );
        assert!(
            lags.len() + settling >= 1000,
            "only {} ENABLED slave states in the window\n{diag}",
            lags.len() + settling
        );
        assert_eq!(
            unmatched + acausal,
            0,
            "ENABLED slave states whose joints are no earlier command of the slave\n{diag}"
        );
        // Physics: the W path at 2 cm/s moves the end-effector ~2 cm/s: > 1 cm in 2 s or more.
        assert!(
            span > 0.01,
            "the end-effector moved only {:.1} mm\n{diag}",
            span * 1e3
        );
        // Physics: a perfect servo one or two ticks behind a command moving ~2 cm/s leaves a
        // tracking error of hundredths of a mm (measured mean 0.02 mm, max 0.08 mm).
        let tracking_mean = num(&ss, &["tracking_error_m", "mean"]);
        assert!(
            tracking_mean < 1e-3,
            "the slave's tracking error while ENABLED has mean {tracking_mean} m\n{diag}"
        );
        assert!(
            wrong.is_empty(),
            "{} commands with enabled != (slave ALIGNING or ENABLED on that tick), first {:?}\n{diag}",
            wrong.len(),
            &wrong[..wrong.len().min(5)]
        );
        assert!(
            paired as f64 >= Delivery::MIN_DELIVERED * commands.len() as f64 && on_enabled > 1000,
            "{paired} of {} commands paired with a slave state, {on_enabled} enabled while \
             ENABLED\n{diag}",
            commands.len()
        );
        assert!(cmd_delivery.ok(), "{cmd_delivery}\n{diag}");
        // 3.
        let Some((hold_at, hold_from, hold_reason)) = hold else {
            bail!("the slave never entered HOLD after the driver fell silent\n{diag}");
        };
        assert_eq!(hold_reason, "link_stale", "{diag}");
        // Every HOLD state names the silent robot (not a stale setpoint).
        assert_eq!(
            hold_faults,
            HashSet::from(["Some(DeviceLost)".to_owned()]),
            "{diag}"
        );
        assert!(
            hold_from == "enabled" || hold_from == "aligning",
            "HOLD from {hold_from}\n{diag}"
        );
        assert!(
            (hold_at - t_silent) * 1e3 <= hold_allowed_ms,
            "slave HOLD {:.1} ms after the driver fell silent (allowed {hold_allowed_ms:.1} ms)\n{diag}",
            (hold_at - t_silent) * 1e3
        );
        assert!(after_hold.len() >= 500, "{}\n{diag}", after_hold.len());
        assert_eq!(
            after_hold_enabled, 0,
            "commands enabled after the slave's HOLD with the robot silent\n{diag}"
        );
        // 4.
        assert_eq!(ss["robot"], "external", "{diag}");
        assert!(ss["robot_link_rule"].is_object(), "{diag}");
        assert_eq!(ss["robot_rejected"], 0, "{diag}");
        assert!(
            num(&ss, &["robot_link_rule", "stale_events"]) >= 1.0,
            "the robot's link rule counted no stale episode\n{diag}"
        );
        assert!(
            transitions(&ss)
                .iter()
                .any(|t| t.0 == "aligning" && t.1 == "enabled"),
            "{diag}"
        );
        Ok(())
    })
}

/// A driver whose joint states have 3 joints: every one rejected (`robot_rejected`), none
/// taken as a live link or a pose: the slave stays DISABLED at its start pose, commanding
/// `enabled = false` there; the same driver's 2-joint states afterwards make it align.
#[test]
fn joint_states_with_three_joints_are_rejected_and_move_nothing() -> Result<()> {
    let _g = serial();
    let dir = tempfile::tempdir()?;
    diagnosed(dir.path(), |dir| {
        let ports = Ports::free()?;
        let q0 = start_pose()?;
        let (mut s, mut m, mon) = start(dir, ports)?;
        let driver = Driver::connect(ports.slave, q0)?;
        // The link works before anything is published: commands arrive.
        mon.wait_for("200 robot commands and 200 engaged setpoints", WAIT, |s| {
            s.setpoints_after(0.0, |p| p.engaged) >= 200 && driver.n_commands() >= 200
        })?;
        // 3 joints: the first two 0.3 rad away from the start pose (some 10 cm at the
        // end-effector), which a slave taking them would report.
        driver.set(Play::ThreeJoints([q0[0] + 0.3, q0[1] - 0.3, 0.5]))?;
        let t_bad = mon.now();
        mon.wait_for(
            "1000 3-joint states published and 1000 slave states",
            WAIT,
            |s| driver.three_published() >= 1000 && s.states_after(t_bad, |_| true) >= 1000,
        )?;
        let bad_cmds = driver.commands();
        let bad_states = mon.states();
        // Then 2-joint states: the slave aligns. (No 3-joint state is published once `set`
        // has returned.)
        driver.set(Play::Servo)?;
        let n_bad = driver.three_published();
        let t_good = mon.now();
        mon.wait_for("the slave ALIGNING on 2-joint states", WAIT, |s| {
            s.slave_in(TeleopState::Aligning, t_good)
        })?;
        let driver_text = driver.describe();
        stop_all(&mut [&mut m, &mut s])?;
        let ss = read_json(&dir.join("slave.json"))?;
        let diag = format!("{}{}\n{driver_text}", diagnose(dir), mon.health_text());
        println!("{}", station_line(dir));
        let q0_bits = bits(&q0);
        let not_disabled = bad_states
            .iter()
            .filter(|(_, st)| st.state != TeleopState::Disabled)
            .count();
        let moved = bad_states
            .iter()
            .filter(|(_, st)| bits(st.q_rad.as_slice()) != q0_bits)
            .count();
        let enabled = bad_cmds.iter().filter(|(_, c)| c.enabled).count();
        let cmd_moved = bad_cmds
            .iter()
            .filter(|(_, c)| bits(c.q_rad.as_slice()) != q0_bits)
            .count();
        let rejected = num(&ss, &["robot_rejected"]);
        println!(
            "3-joint states: {n_bad} published, robot_rejected {rejected}; meanwhile {} slave \
             states ({not_disabled} not DISABLED, {moved} with joints off the start pose), {} \
             commands ({enabled} enabled, {cmd_moved} off the start pose); {driver_text}",
            bad_states.len(),
            bad_cmds.len(),
        );
        assert!(
            (1.0..=n_bad as f64).contains(&rejected),
            "robot_rejected {rejected} with {n_bad} 3-joint states published\n{diag}"
        );
        assert_eq!(
            not_disabled, 0,
            "the slave left DISABLED on 3-joint states\n{diag}"
        );
        assert_eq!(moved, 0, "the slave took a 3-joint state's joints\n{diag}");
        assert_eq!(
            enabled, 0,
            "a command was enabled on 3-joint states\n{diag}"
        );
        assert_eq!(
            cmd_moved, 0,
            "a command moved the robot off its start pose on 3-joint states\n{diag}"
        );
        assert_eq!(ss["robot"], "external", "{diag}");
        Ok(())
    })
}
