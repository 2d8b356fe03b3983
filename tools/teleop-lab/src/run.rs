//! Runs one scenario: the slave (listening), the relay (forwarding to it, impairments from a
//! profile written for the scenario, a control channel), the master (dialling the relay),
//! each with a recording and a summary in the scenario's directory; the faults on their
//! schedule; then waits for every process to stop by itself.
//!
//! Nothing else connects to the stations: a third zenoh peer linked to both could carry
//! their traffic around the relay.

use std::fmt::Write as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use integration_tests::{SLAVE_NEAR_START_TOML, Station, free_port};
use noisy_host::ProcessSignal;

use crate::scenario::{Fault, Scenario, Transport};

/// A station process of the run (a restart makes a second one).
#[derive(Debug, Clone)]
pub struct Instance {
    /// `slave`, `slave-2`, `master`, `master-2`.
    pub name: String,
    /// When it was started, UNIX ns.
    pub started_unix_ns: u64,
    /// Its recording.
    pub recording: PathBuf,
    /// Its summary, when it wrote one (not when killed).
    pub summary: Option<serde_json::Value>,
}

/// When one fault was put on and taken off, UNIX ns.
#[derive(Debug, Clone, Copy)]
pub struct Applied {
    /// The fault.
    pub fault: Fault,
    /// Its first action.
    pub start_unix_ns: u64,
    /// Its last action (heal, SIGCONT, restart started).
    pub end_unix_ns: u64,
}

/// What a run left for the measurements.
#[derive(Debug, Clone)]
pub struct RunFiles {
    /// Its directory.
    pub dir: PathBuf,
    /// When the (first) master was started, UNIX ns: the scenario's t = 0.
    pub t0_unix_ns: u64,
    /// The slaves, in order.
    pub slaves: Vec<Instance>,
    /// The masters, in order.
    pub masters: Vec<Instance>,
    /// The faults as applied.
    pub applied: Vec<Applied>,
    /// The relay's summary.
    pub relay: serde_json::Value,
}

/// Now, UNIX ns.
#[must_use]
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The relay profile of the scenario's link (both directions).
#[must_use]
pub fn relay_profile(s: &Scenario) -> String {
    let l = &s.link;
    let mut t = format!(
        "description = \"teleop-lab scenario {}\"\n[link]\ndelay_ms = {}\njitter_ms = {}\n\
         jitter_distribution = \"{}\"\nloss = {}\n",
        s.name,
        l.delay_ms,
        l.jitter_ms,
        l.jitter.as_str(),
        l.loss
    );
    if let Some(b) = l.bursts {
        let _ = write!(t, "[link.gilbert_elliott]\np = {}\nr = {}\n", b.p, b.r);
    }
    t
}

/// How the stations and the relay are wired.
struct Wiring {
    transport: Transport,
    slave_port: u16,
    relay_port: u16,
    control: SocketAddr,
    rtt_ms: String,
}

impl Wiring {
    /// What every station of the run gets: its duration, its summary and recording as
    /// `dir/<name>.*`, the link's round trip.
    fn common_args(&self, dir: &Path, name: &str, duration_s: f64) -> Vec<String> {
        vec![
            "--duration".to_owned(),
            format!("{duration_s:.3}"),
            "--summary".to_owned(),
            dir.join(format!("{name}.json")).display().to_string(),
            "--record".to_owned(),
            dir.join(format!("{name}.mcap")).display().to_string(),
            "--link-rtt-ms".to_owned(),
            self.rtt_ms.clone(),
        ]
    }

    fn slave_args(&self, dir: &Path, name: &str, duration_s: f64) -> Vec<String> {
        let mut a = vec![
            "--listen".to_owned(),
            format!("tcp/127.0.0.1:{}", self.slave_port),
            "--station-config".to_owned(),
            dir.join("slave.toml").display().to_string(),
        ];
        a.extend(self.common_args(dir, name, duration_s));
        if self.transport == Transport::Udp {
            a.push("--listen".to_owned());
            a.push(format!("udp/127.0.0.1:{}", self.slave_port));
        }
        a
    }

    fn master_args(&self, dir: &Path, name: &str, s: &Scenario, duration_s: f64) -> Vec<String> {
        let mut a = vec![
            "--connect".to_owned(),
            format!("{}/127.0.0.1:{}", self.transport.as_str(), self.relay_port),
            "--controller".to_owned(),
            s.mode.as_str().to_owned(),
        ];
        a.extend(self.common_args(dir, name, duration_s));
        a
    }

    fn relay(&self, cmd: &str) -> Result<()> {
        let answer = teleop_relay::control::send(self.control, cmd)
            .with_context(|| format!("sending `{cmd}` to the relay"))?;
        if !answer.starts_with("ok") {
            bail!("the relay answered `{answer}` to `{cmd}`");
        }
        Ok(())
    }
}

/// One thing to do at `t_s` after the master's start.
enum Action {
    Relay(String),
    Signal(Who, ProcessSignal),
    Restart(Who),
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Who {
    Master,
    Slave,
    Relay,
}

/// The slave outlives the master by this much (it stops by itself after it).
const SLAVE_EXTRA_S: f64 = 3.0;

/// Runs `s` in `dir` (created if needed).
pub fn run(s: &Scenario, dir: &Path) -> Result<RunFiles> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    std::fs::write(dir.join("slave.toml"), SLAVE_NEAR_START_TOML)?;
    std::fs::write(dir.join("relay.toml"), relay_profile(s))?;
    let control_port = free_port()?;
    let w = Wiring {
        transport: s.transport,
        slave_port: free_port()?,
        relay_port: free_port()?,
        control: SocketAddr::from(([127, 0, 0, 1], control_port)),
        rtt_ms: s.link_rtt_ms().to_string(),
    };
    let slave_s = s.duration_s + SLAVE_EXTRA_S;
    let mut slaves = vec![(
        Station::start(
            "slave-station",
            "slave",
            &w.slave_args(dir, "slave", slave_s),
            dir,
        )?,
        unix_ns(),
    )];
    slaves[0]
        .0
        .wait_listening(w.slave_port, Duration::from_secs(20))?;
    let proto = s.transport.as_str();
    let relay_args = |left_s: f64| -> Vec<String> {
        [
            "--listen".to_owned(),
            format!("{proto}/127.0.0.1:{}", w.relay_port),
            "--forward".to_owned(),
            format!("{proto}/127.0.0.1:{}", w.slave_port),
            "--profile".to_owned(),
            dir.join("relay.toml").display().to_string(),
            "--seed".to_owned(),
            "7".to_owned(),
            "--control".to_owned(),
            w.control.to_string(),
            "--summary".to_owned(),
            dir.join("relay.json").display().to_string(),
            "--duration".to_owned(),
            format!("{:.3}", left_s),
        ]
        .into()
    };
    let mut relay = Station::start("teleop-relay", "relay", &relay_args(slave_s + 2.0), dir)?;
    wait_control(&mut relay, w.control)?;

    let schedule = schedule(s);
    let t0 = Instant::now();
    let t0_unix = unix_ns();
    let mut masters = vec![(
        Station::start(
            "master-station",
            "master",
            &w.master_args(dir, "master", s, s.duration_s),
            dir,
        )?,
        t0_unix,
    )];
    let mut done: Vec<(usize, u64)> = Vec::new();
    for (fault, at_s, action) in schedule {
        let due = t0 + Duration::from_secs_f64(at_s);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        // The time before the action: the fault may act before its command returns (the
        // relay cuts, then answers), and a HOLD must never seem to come before its fault.
        let acted = unix_ns();
        match action {
            Action::Relay(cmd) => w.relay(&cmd)?,
            Action::Signal(who, sig) => {
                let p = match who {
                    Who::Master => &masters.last().context("no master")?.0,
                    Who::Slave => &slaves.last().context("no slave")?.0,
                    Who::Relay => &relay,
                };
                noisy_host::send_process_signal(p.child.id(), sig)
                    .with_context(|| format!("signalling {}", p.name))?;
            }
            Action::Restart(Who::Master) => {
                let name = format!("master-{}", masters.len() + 1);
                let left = (s.duration_s - at_s).max(3.0);
                let args = w.master_args(dir, &name, s, left);
                masters.push((
                    Station::start("master-station", &name, &args, dir)?,
                    unix_ns(),
                ));
            }
            Action::Restart(Who::Relay) => {
                // The same ports and summary file (a killed relay writes none); reaped first.
                let _ = relay.child.wait();
                let left = (slave_s + 2.0 - at_s).max(3.0);
                relay = Station::start("teleop-relay", "relay-2", &relay_args(left), dir)?;
                wait_control(&mut relay, w.control)?;
            }
            Action::Restart(Who::Slave) => {
                let name = format!("slave-{}", slaves.len() + 1);
                let left = (slave_s - at_s).max(3.0);
                let args = w.slave_args(dir, &name, left);
                slaves.push((
                    Station::start("slave-station", &name, &args, dir)?,
                    unix_ns(),
                ));
            }
        }
        done.push((fault, acted));
    }
    let applied = s
        .faults
        .iter()
        .enumerate()
        .filter_map(|(i, f)| {
            let times: Vec<u64> = done.iter().filter(|d| d.0 == i).map(|d| d.1).collect();
            Some(Applied {
                fault: *f,
                start_unix_ns: *times.first()?,
                end_unix_ns: *times.last()?,
            })
        })
        .collect();

    let timeout = |secs: f64| Duration::from_secs_f64(secs + 30.0);
    for (m, _) in &mut masters {
        wait_exit(m, timeout(s.duration_s))?;
    }
    for (sl, _) in &mut slaves {
        wait_exit(sl, timeout(slave_s))?;
    }
    wait_exit(&mut relay, timeout(4.0))?;
    let instance = |(st, started): (Station, u64)| Instance {
        recording: dir.join(format!("{}.mcap", st.name)),
        summary: integration_tests::read_json(&dir.join(format!("{}.json", st.name))).ok(),
        name: st.name.clone(),
        started_unix_ns: started,
    };
    Ok(RunFiles {
        dir: dir.to_path_buf(),
        t0_unix_ns: t0_unix,
        slaves: slaves.into_iter().map(instance).collect(),
        masters: masters.into_iter().map(instance).collect(),
        applied,
        relay: integration_tests::read_json(&dir.join("relay.json"))
            .context("the relay's summary")?,
    })
}

/// A process that was killed on purpose exits unsuccessfully; any other must succeed.
fn wait_exit(st: &mut Station, timeout: Duration) -> Result<()> {
    let start = Instant::now();
    loop {
        if let Some(status) = st.child.try_wait()? {
            // Killed on purpose (SIGKILL): no exit code.
            if status.success() || status.code().is_none() {
                return Ok(());
            }
            bail!("{} exited with {status}\n{}", st.name, tail(&st.logs(), 40));
        }
        if start.elapsed() > timeout {
            bail!(
                "{} did not stop within {timeout:?}\n{}",
                st.name,
                tail(&st.logs(), 40)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn tail(text: &str, lines: usize) -> String {
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Polls the relay's control channel until it answers (it binds it after its listener).
fn wait_control(relay: &mut Station, control: SocketAddr) -> Result<()> {
    let start = Instant::now();
    loop {
        if teleop_relay::control::send(control, "show").is_ok() {
            return Ok(());
        }
        if !relay.running() {
            bail!("the relay exited at start\n{}", relay.logs());
        }
        if start.elapsed() > Duration::from_secs(10) {
            bail!(
                "the relay's control channel did not answer\n{}",
                relay.logs()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every action of the scenario's faults: (fault index, s after the master's start, action),
/// in time order.
fn schedule(s: &Scenario) -> Vec<(usize, f64, Action)> {
    let mut out = Vec::new();
    for (i, f) in s.faults.iter().enumerate() {
        match *f {
            Fault::Outage {
                at_s,
                for_s,
                direction,
                reset,
            } => {
                let kind = if reset { "reset" } else { "partition" };
                let d = direction.as_str();
                out.push((i, at_s, Action::Relay(format!("cut {d} {kind}"))));
                out.push((i, at_s + for_s, Action::Relay(format!("heal {d}"))));
            }
            Fault::DelayStep {
                at_s,
                ramp_s,
                for_s,
                ..
            } => {
                // A step, or a ramp in 100 ms steps, up and back down.
                let steps = (ramp_s / 0.1).round().max(1.0) as u32;
                let down = at_s + ramp_s + for_s;
                for k in 1..=steps {
                    let frac = f64::from(k) / f64::from(steps);
                    for start in [at_s, down] {
                        let t = start + ramp_s * frac;
                        let d = s.delay_ms_at(t);
                        out.push((i, t, Action::Relay(format!("set both delay_ms={d}"))));
                    }
                }
            }
            Fault::KillMaster {
                at_s,
                restart_after_s,
            } => {
                out.push((i, at_s, Action::Signal(Who::Master, ProcessSignal::Kill)));
                out.push((i, at_s + restart_after_s, Action::Restart(Who::Master)));
            }
            Fault::PauseMaster { at_s, for_s } => {
                out.push((i, at_s, Action::Signal(Who::Master, ProcessSignal::Stop)));
                out.push((
                    i,
                    at_s + for_s,
                    Action::Signal(Who::Master, ProcessSignal::Continue),
                ));
            }
            Fault::RestartSlave {
                at_s,
                restart_after_s,
            } => {
                out.push((i, at_s, Action::Signal(Who::Slave, ProcessSignal::Kill)));
                out.push((i, at_s + restart_after_s, Action::Restart(Who::Slave)));
            }
            Fault::KillRelay {
                at_s,
                restart_after_s,
            } => {
                out.push((i, at_s, Action::Signal(Who::Relay, ProcessSignal::Kill)));
                out.push((i, at_s + restart_after_s, Action::Restart(Who::Relay)));
            }
        }
    }
    out.sort_by(|a, b| a.1.total_cmp(&b.1));
    out
}
