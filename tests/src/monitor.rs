//! The test's own Zenoh session beside the stations: it keeps every setpoint, slave state and
//! device torque it receives with its receive time, waits for conditions on them, and can play
//! an external master device or put raw payloads.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, bail};
use protocol::keys::{self, Rig};
use protocol::{
    DeviceJointState, DeviceTorque, JointVec, LinkHealth, Message, Setpoint, SlaveState,
    StationRole, TeleopState, decode_as, encode_to_vec,
};
use station_runtime::net::{NetArgs, Transport};
use zenoh::qos::CongestionControl;

/// A zenoh error as an `anyhow` one (zenoh's error type is a boxed trait object).
pub fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// Locks `m`, taking over a lock that a panicking test thread poisoned.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// What the test's external master device does (see [`Monitor::play_device`]).
#[derive(Debug, Clone, Copy)]
pub enum Motion {
    /// Publishes a fixed configuration (zero rates).
    Still([f64; 4]),
    /// Joint 0 moves as `base + amp sin(omega (t - t0))`.
    Sine {
        /// Configuration around which joint 0 moves, rad.
        base: [f64; 4],
        /// Amplitude, rad.
        amp: f64,
        /// Angular frequency, rad/s.
        omega: f64,
        /// Monitor time of phase 0, s.
        t0: f64,
    },
    /// Publishes nothing.
    Silent,
}

impl Motion {
    /// Joint positions and rates at monitor time `t`.
    #[must_use]
    pub fn at(self, t: f64) -> Option<([f64; 4], [f64; 4])> {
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

/// Everything the monitor has received so far (each with its receive time, s since the
/// monitor started), as a condition of [`Monitor::wait_for`] sees it.
pub struct Seen<'a> {
    /// Monitor time now, s.
    pub now: f64,
    /// Setpoints (the master's state, the clutch flag, the position), in arrival order.
    pub setpoints: &'a [(f64, Setpoint)],
    /// Slave states, in arrival order.
    pub states: &'a [(f64, SlaveState)],
    /// Device torques (only with `--device external`), in arrival order.
    pub torques: &'a [(f64, DeviceTorque)],
    /// Both stations' link-health reports (their HOLD budget in force), in arrival order;
    /// empty with stations that do not publish them.
    pub health: &'a [(f64, LinkHealth)],
}

impl Seen<'_> {
    /// Both stations report `state` in a message received after monitor time `after`.
    #[must_use]
    pub fn both_in(&self, state: TeleopState, after: f64) -> bool {
        self.master_in(state, after) && self.slave_in(state, after)
    }

    /// The master reports `state` in a setpoint received after `after`.
    #[must_use]
    pub fn master_in(&self, state: TeleopState, after: f64) -> bool {
        self.setpoints
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .any(|(_, s)| s.master_state == state)
    }

    /// The slave reports `state` in a state received after `after`.
    #[must_use]
    pub fn slave_in(&self, state: TeleopState, after: f64) -> bool {
        self.states
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .any(|(_, s)| s.state == state)
    }

    /// Both stations have reported only `state` for the last `window_s` seconds, and both
    /// streams are live (a message in the last 50 ms, and one older than the window).
    #[must_use]
    pub fn both_steady(&self, state: TeleopState, window_s: f64) -> bool {
        self.master_steady(state, window_s) && self.slave_steady(state, window_s)
    }

    /// The master has reported only `state` for the last `window_s` seconds (and its setpoints
    /// are live).
    #[must_use]
    pub fn master_steady(&self, state: TeleopState, window_s: f64) -> bool {
        steady(self.setpoints, self.now, window_s, |p| {
            p.master_state == state
        })
    }

    /// The slave has reported only `state` for the last `window_s` seconds (and its states are
    /// live).
    #[must_use]
    pub fn slave_steady(&self, state: TeleopState, window_s: f64) -> bool {
        steady(self.states, self.now, window_s, |s| s.state == state)
    }

    /// The slave's end-effector speed over its states of the last `window_s` seconds (straight
    /// distance over the span of their send stamps), m/s; `None` with fewer than two states.
    #[must_use]
    pub fn slave_speed(&self, window_s: f64) -> Option<f64> {
        let recent: Vec<&SlaveState> = self
            .states
            .iter()
            .rev()
            .take_while(|(t, _)| *t > self.now - window_s)
            .map(|(_, s)| s)
            .collect();
        let (last, first) = (recent.first()?, recent.last()?);
        let span_s = last.sent_ns.checked_sub(first.sent_ns)? as f64 * 1e-9;
        let (a, b) = (first.ee_position_m, last.ee_position_m);
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        (span_s > 0.0).then(|| d / span_s)
    }

    /// How many setpoints received after `after` satisfy `pred` (the master sends one per
    /// tick, so this counts master ticks).
    #[must_use]
    pub fn setpoints_after(&self, after: f64, pred: impl Fn(&Setpoint) -> bool) -> usize {
        self.setpoints
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .filter(|(_, p)| pred(p))
            .count()
    }

    /// How many slave states received after `after` satisfy `pred`.
    #[must_use]
    pub fn states_after(&self, after: f64, pred: impl Fn(&SlaveState) -> bool) -> usize {
        self.states
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .filter(|(_, s)| pred(s))
            .count()
    }

    /// How many torques received after `after`.
    #[must_use]
    pub fn torques_after(&self, after: f64) -> usize {
        self.torques
            .iter()
            .rev()
            .take_while(|(t, _)| *t > after)
            .count()
    }

    /// One line: how much of each stream arrived and what its last message said.
    #[must_use]
    pub fn describe(&self) -> String {
        let last_sp = self.setpoints.last().map_or("-".to_owned(), |(t, p)| {
            format!("{} at {t:.3} s", p.master_state)
        });
        let last_st = self
            .states
            .last()
            .map_or("-".to_owned(), |(t, s)| format!("{} at {t:.3} s", s.state));
        format!(
            "monitor at {:.3} s has {} setpoints (last: master {last_sp}), {} slave states \
             (last: {last_st}), {} torques, {} link-health reports",
            self.now,
            self.setpoints.len(),
            self.states.len(),
            self.torques.len(),
            self.health.len()
        )
    }
}

fn steady<T>(log: &[(f64, T)], now: f64, window_s: f64, pred: impl Fn(&T) -> bool) -> bool {
    let live = log.last().is_some_and(|(t, _)| *t > now - 0.05);
    let long_enough = log.first().is_some_and(|(t, _)| *t < now - window_s);
    live && long_enough
        && log
            .iter()
            .rev()
            .take_while(|(t, _)| *t > now - window_s)
            .all(|(_, m)| pred(m))
}

/// The test's own Zenoh session beside the stations: everything received is kept with its
/// receive time, s since the monitor started, on one clock. Its subscriptions run in zenoh's
/// receive threads and only push into a vector; conditions are evaluated by
/// [`Monitor::wait_for`] on the test thread.
///
/// It connects to every station it watches directly (the slave's `--listen` port and the
/// master's), through the stations' own `runtime::net::NetArgs`, with no listener, no gossip
/// and no multicast scouting of its own: what it receives then depends on nothing but those
/// links. Two things made a monitor that relied on zenoh's defaults go deaf on this VM, which
/// turned tests into timeouts whatever the stations did: reaching the master only through
/// gossip (a link the monitor and the master open to each other once the slave tells them
/// about one another) sometimes gave no link at all for 20 s; and on a loaded host a session
/// on zenoh's default transport beside the stations (which use the LowLatency one) stops
/// receiving the slave's messages about when the master connects (reproduced with `teleop-ctl
/// watch`, not with `--transport low-latency`; the ignored test
/// `a_session_on_the_default_transport_keeps_receiving_slave_states` in `tests/stations.rs`).
/// It therefore uses the stations' transport, LowLatency, by default
/// ([`Monitor::connect_with`] takes another).
pub struct Monitor {
    rt: tokio::runtime::Runtime,
    session: zenoh::Session,
    start: Instant,
    start_unix_ns: u64,
    setpoints: Log<Setpoint>,
    states: Log<SlaveState>,
    torques: Log<DeviceTorque>,
    health: Log<LinkHealth>,
    device: Arc<Mutex<Motion>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Monitor {
    /// Connects to `tcp/127.0.0.1:<port>` for each of `ports` (the stations' listening ports)
    /// on the stations' transport and subscribes setpoints, slave states, device torques and
    /// link-health reports.
    pub fn connect(ports: &[u16]) -> Result<Self> {
        Self::connect_with(ports, Transport::LowLatency, true)
    }

    /// Like [`Self::connect`] but without a setpoint subscriber, for a test that publishes
    /// setpoints itself and waits for the slave's subscriber to match its publisher.
    pub fn connect_without_setpoints(ports: &[u16]) -> Result<Self> {
        Self::connect_with(ports, Transport::LowLatency, false)
    }

    /// Connects on `transport`, subscribing setpoints only if `with_setpoints`.
    pub fn connect_with(ports: &[u16], transport: Transport, with_setpoints: bool) -> Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()?;
        let start = Instant::now();
        let start_unix_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        let rig = Rig::default();
        let setpoints: Log<Setpoint> = Arc::default();
        let states: Log<SlaveState> = Arc::default();
        let torques: Log<DeviceTorque> = Arc::default();
        let health: Log<LinkHealth> = Arc::default();
        let (session, subs) = rt.block_on(async {
            let net = NetArgs {
                connect: ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect(),
                transport: Some(transport),
                cfg: vec![
                    "listen/endpoints:[]".into(),
                    "scouting/gossip/enabled:false".into(),
                ],
                ..NetArgs::default()
            };
            let session = net.open().await?;
            let mut subs = Vec::new();
            macro_rules! keep {
                ($key:expr, $ty:ty, $log:expr) => {{
                    let log = Arc::clone(&$log);
                    // Declared the way the stations declare theirs (a wildcard first chunk,
                    // `keys::subscription`), so that the declaration never leans on a
                    // key-expression id of an earlier session with the same peer: once, after
                    // the master's session was re-opened (SIGSTOP/SIGCONT), a monitor with the
                    // exact key heard no further setpoint while the slave's did.
                    subs.push(
                        session
                            .declare_subscriber(keys::subscription(&$key))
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
            if with_setpoints {
                keep!(keys::setpoint(&rig), Setpoint, setpoints);
            }
            keep!(keys::slave_state(&rig), SlaveState, states);
            keep!(keys::device_torque(&rig), DeviceTorque, torques);
            keep!(keys::link_health_any(&rig), LinkHealth, health);
            anyhow::Ok((session, subs))
        })?;
        Ok(Self {
            rt,
            session,
            start,
            start_unix_ns,
            setpoints,
            states,
            torques,
            health,
            device: Arc::new(Mutex::new(Motion::Silent)),
            _subs: subs,
        })
    }

    /// Monitor time now, s.
    #[must_use]
    pub fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// A station's send stamp (`sent_ns`, ns since the UNIX epoch, same host) on the
    /// monitor's clock, s. Free of the monitor's own receive delays.
    #[must_use]
    pub fn sent_s(&self, sent_ns: u64) -> f64 {
        (i128::from(sent_ns) - i128::from(self.start_unix_ns)) as f64 * 1e-9
    }

    /// Starts playing the external master device at 1 kHz, as [`Self::set_device`] says.
    pub fn play_device(&self) -> Result<()> {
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

    /// What the device plays from now on.
    pub fn set_device(&self, m: Motion) {
        *lock(&self.device) = m;
    }

    /// Puts `payloads` on `key` in order from this session (reliable, `CongestionControl::Block`,
    /// so none is dropped on the way), after waiting (at most `timeout`) until a subscriber
    /// matches the publisher: a fresh session learns the others' subscriptions only after it
    /// has connected, and a put before that reaches nobody.
    pub fn put_all(&self, key: &str, payloads: &[Vec<u8>], timeout: Duration) -> Result<()> {
        self.rt.block_on(async {
            let publisher = self
                .session
                .declare_publisher(key.to_owned())
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(zerr)?;
            let until = Instant::now() + timeout;
            while !publisher.matching_status().await.map_err(zerr)?.matching() {
                if Instant::now() > until {
                    bail!("no subscriber matched {key} within {timeout:?}");
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            for p in payloads {
                publisher.put(p.clone()).await.map_err(zerr)?;
            }
            anyhow::Ok(())
        })
    }

    /// Declares the master's liveliness token on the monitor's session (a test posing as a
    /// master: the slave binds no setpoint session without a live master); it stays while
    /// the returned token lives.
    pub fn declare_master_token(&self) -> Result<zenoh::liveliness::LivelinessToken> {
        self.rt.block_on(async {
            let token = self
                .session
                .liveliness()
                .declare_token(keys::alive_master(&Rig::default()))
                .await
                .map_err(zerr)?;
            // The declaration travels before the puts that follow (same link, higher
            // priority); the pause only lets the slave's callback run first.
            tokio::time::sleep(Duration::from_millis(200)).await;
            anyhow::Ok(token)
        })
    }

    /// Polls every 5 ms until `cond` holds; returns the monitor time then. The error says what
    /// was awaited and what had been received.
    pub fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        cond: impl Fn(&Seen<'_>) -> bool,
    ) -> Result<f64> {
        let until = Instant::now() + timeout;
        loop {
            let (ok, described) = {
                let (sp, st, tq, hl) = (
                    lock(&self.setpoints),
                    lock(&self.states),
                    lock(&self.torques),
                    lock(&self.health),
                );
                let seen = Seen {
                    now: self.now(),
                    setpoints: &sp,
                    states: &st,
                    torques: &tq,
                    health: &hl,
                };
                let ok = cond(&seen);
                let late = !ok && Instant::now() > until;
                (ok, late.then(|| seen.describe()))
            };
            if ok {
                return Ok(self.now());
            }
            if let Some(d) = described {
                bail!("timed out after {timeout:?} waiting for {what}; {d}");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Waits (at most `timeout`) until both stations have reported `state` without a break for
    /// `window_s` seconds.
    pub fn wait_steady(&self, state: TeleopState, window_s: f64, timeout: Duration) -> Result<f64> {
        self.wait_for(
            &format!("both stations steadily {state} for {window_s} s"),
            timeout,
            |s| s.both_steady(state, window_s),
        )
    }

    /// Waits (at most `timeout`) until the monitor has received `n` setpoints after `after`
    /// that satisfy `pred`: the master has run at least `n` such ticks (one setpoint per tick).
    pub fn wait_master_ticks(
        &self,
        what: &str,
        n: usize,
        after: f64,
        timeout: Duration,
        pred: impl Fn(&Setpoint) -> bool,
    ) -> Result<f64> {
        self.wait_for(&format!("{n} setpoints {what}"), timeout, |s| {
            s.setpoints_after(after, &pred) >= n
        })
    }

    /// A copy of the setpoints received so far.
    #[must_use]
    pub fn setpoints(&self) -> Vec<(f64, Setpoint)> {
        lock(&self.setpoints).clone()
    }

    /// A copy of the slave states received so far.
    #[must_use]
    pub fn states(&self) -> Vec<(f64, SlaveState)> {
        lock(&self.states).clone()
    }

    /// The slowest delivery of a slave state to this monitor so far (its send stamp to its
    /// arrival here), s: what the host's scheduling and zenoh cost a message between two
    /// processes of this host at worst in the run, a measure of the way the other messages
    /// took too (0 before any state).
    #[must_use]
    pub fn slowest_state_delivery_s(&self) -> f64 {
        lock(&self.states)
            .iter()
            .map(|(t, st)| t - self.sent_s(st.sent_ns))
            .fold(0.0, f64::max)
    }

    /// A copy of the device torques received so far.
    #[must_use]
    pub fn torques(&self) -> Vec<(f64, DeviceTorque)> {
        lock(&self.torques).clone()
    }

    /// The largest HOLD budgets `role` reported in the link-health reports received in
    /// `[a, b]` (monitor time): (in force, the most it may grow to), ms. The budget only rises
    /// on a stall the station has measured, and a station reports it at its heartbeat rate, so
    /// a window around an event covers the budget in force at the event. `None` when the
    /// station published none (stations without an adaptive link rule).
    #[must_use]
    pub fn budget_ms(&self, role: StationRole, a: f64, b: f64) -> Option<(f64, f64)> {
        lock(&self.health)
            .iter()
            .filter(|(t, h)| *t >= a && *t <= b && h.role == role)
            .map(|(_, h)| {
                (
                    f64::from(h.budget_effective_us) * 1e-3,
                    f64::from(h.budget_max_us) * 1e-3,
                )
            })
            .reduce(|x, y| (x.0.max(y.0), x.1.max(y.1)))
    }

    /// The newest link-health report of each station, for messages.
    #[must_use]
    pub fn health_text(&self) -> String {
        let h = lock(&self.health);
        let last = |role: StationRole| {
            h.iter().rev().find(|(_, m)| m.role == role).map_or_else(
                || format!("{role:?}: none"),
                |(t, m)| format!("{role:?} at {t:.3} s: {m:?}"),
            )
        };
        format!(
            "link health (newest received): {}; {}",
            last(StationRole::Slave),
            last(StationRole::Master)
        )
    }
}
