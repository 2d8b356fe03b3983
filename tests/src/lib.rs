//! Harness for tests and benches that run the real station binaries: locating (and if needed
//! building) them, free loopback ports, child processes that are always cleaned up, signals,
//! summary files; the test's own Zenoh session beside the stations ([`Monitor`]); what the
//! tests conclude from the stations' own reports ([`Timeline`], [`Delivery`], [`hold_runs`]);
//! and what a failure message says about the stations ([`diagnose`], [`station_line`]).
//!
//! The binaries are found next to the running test executable (`target/<profile>/`). Cargo
//! builds them before the tests under `cargo test --workspace` (the way CI runs). When they
//! are missing (e.g. `cargo test -p integration-tests` on a clean tree) [`bin`] runs `cargo
//! build -p master-station -p slave-station -p teleop-ctl` once in the same profile. It does
//! not do so when they exist, because a build with another package selection can unify
//! features differently and rebuild the whole dependency tree; so after editing a station,
//! run the tests with `--workspace` (or build the stations first). Set `STATION_BIN_DIR` to
//! use binaries from elsewhere.
//!
//! What this crate must not do: reach into the stations' internals (it runs the real binaries
//! and reads what they publish, record and summarise), or assert on the machine's timing luck:
//! waits are on conditions, margins hold on a noisy host.

mod analysis;
mod diagnose;
mod monitor;

pub use analysis::{Delivery, HoldRun, Step, Timeline, hold_runs, slave_speed, ticks_at_least};
pub use diagnose::{diagnose, diagnosed, num, station_line};
pub use monitor::{Monitor, Motion, Seen, lock, zerr};

use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// The station tests start several real-time processes: running them one at a time keeps their
/// timing meaningful on a 2-core machine. Hold this guard for the whole test.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn bin_dir() -> Result<PathBuf> {
    if let Some(dir) = std::env::var_os("STATION_BIN_DIR") {
        return Ok(PathBuf::from(dir));
    }
    let exe = std::env::current_exe().context("locating the test executable")?;
    // target/<profile>/deps/<test>  or  target/<profile>/<bench>
    let mut dir = exe
        .parent()
        .context("test executable has no directory")?
        .to_path_buf();
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.pop();
    }
    Ok(dir)
}

fn ensure_built(dir: &Path) -> Result<()> {
    let present = [
        "master-station",
        "slave-station",
        "teleop-ctl",
        "teleop-relay",
        "teleop-view",
    ]
    .iter()
    .all(|b| dir.join(b).exists());
    if present || std::env::var_os("STATION_BIN_DIR").is_some() {
        return Ok(());
    }
    let profile = dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("debug")
        .to_owned();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args([
        "build",
        "-q",
        "-p",
        "master-station",
        "-p",
        "slave-station",
        "-p",
        "teleop-ctl",
        "-p",
        "teleop-relay",
        "-p",
        "teleop-view",
    ]);
    match profile.as_str() {
        "debug" => {}
        "release" => {
            cmd.arg("--release");
        }
        other => {
            cmd.args(["--profile", other]);
        }
    }
    if let Some(target) = dir.parent() {
        cmd.env("CARGO_TARGET_DIR", target);
    }
    cmd.current_dir(env!("CARGO_MANIFEST_DIR"));
    let status = cmd
        .status()
        .context("running cargo build for the station binaries")?;
    if !status.success() {
        bail!("cargo build of the station binaries failed ({status})");
    }
    Ok(())
}

/// Path of a station binary (`master-station`, `slave-station`, the operator console
/// `teleop-ctl`, the impairment relay `teleop-relay` or the live view `teleop-view`), built
/// if needed.
pub fn bin(name: &str) -> Result<PathBuf> {
    static BUILT: OnceLock<std::result::Result<PathBuf, String>> = OnceLock::new();
    let dir = BUILT
        .get_or_init(|| {
            let dir = bin_dir().map_err(|e| format!("{e:#}"))?;
            ensure_built(&dir).map_err(|e| format!("{e:#}"))?;
            Ok(dir)
        })
        .clone()
        .map_err(anyhow::Error::msg)?;
    let path = dir.join(name);
    if !path.exists() {
        bail!("{} does not exist", path.display());
    }
    Ok(path)
}

/// A free TCP port on 127.0.0.1 (bound and released; a race is possible but unlikely).
pub fn free_port() -> Result<u16> {
    let l = TcpListener::bind("127.0.0.1:0").context("binding a probe socket")?;
    Ok(l.local_addr()?.port())
}

/// A port of 127.0.0.1 free for both TCP and UDP just now (a QUIC listener's).
pub fn free_udp_port() -> Result<u16> {
    for _ in 0..64 {
        let port = free_port()?;
        if std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() {
            return Ok(port);
        }
    }
    bail!("no port of 127.0.0.1 free for both TCP and UDP in 64 tries")
}

/// A station process. Dropped while still running it is stopped the way its operator would
/// stop it (SIGCONT, then SIGTERM, so it writes its summary and recording), and killed only if
/// it has not exited within [`Station::GRACE`]; so a test that fails half-way still leaves the
/// summaries [`diagnose`] reads.
pub struct Station {
    /// The child.
    pub child: Child,
    /// Name for messages.
    pub name: String,
    /// Where its stdout goes.
    pub stdout_path: PathBuf,
    /// Where its stderr goes.
    pub stderr_path: PathBuf,
}

impl Station {
    /// How long a dropped station may take to exit after SIGTERM before it is killed.
    pub const GRACE: Duration = Duration::from_secs(5);

    /// Starts `binary` with `args`, stdout/stderr into files in `dir`.
    pub fn start(binary: &str, name: &str, args: &[String], dir: &Path) -> Result<Self> {
        let stdout_path = dir.join(format!("{name}.stdout"));
        let stderr_path = dir.join(format!("{name}.stderr"));
        let child = Command::new(bin(binary)?)
            .args(args)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout_path)?)
            .stderr(std::fs::File::create(&stderr_path)?)
            .spawn()
            .with_context(|| format!("starting {binary}"))?;
        Ok(Self {
            child,
            name: name.to_owned(),
            stdout_path,
            stderr_path,
        })
    }

    /// Sends a signal by name (`STOP`, `CONT`, `TERM`, `KILL`, `INT`) with `kill(1)`.
    pub fn signal(&self, sig: &str) -> Result<()> {
        let status = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.child.id().to_string())
            .status()
            .context("running kill")?;
        if !status.success() {
            bail!("kill -{sig} {} failed", self.child.id());
        }
        Ok(())
    }

    /// Whether the process is still running (not yet exited).
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Waits for the process to exit (at most `timeout`) and returns whether it succeeded.
    pub fn wait(&mut self, timeout: Duration) -> Result<bool> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status.success());
            }
            if start.elapsed() > timeout {
                let _ = self.child.kill();
                bail!(
                    "{} did not exit within {timeout:?}\n{}",
                    self.name,
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops the station as its operator would (SIGTERM: it finishes its recording and writes
    /// its summary), waits at most `timeout` and returns whether it exited successfully.
    pub fn stop(&mut self, timeout: Duration) -> Result<bool> {
        if self.running() {
            self.signal("TERM")?;
        }
        self.wait(timeout)
    }

    /// Polls (every 10 ms, at most `timeout`) until something accepts TCP connections on
    /// `127.0.0.1:<port>`: the station's listener is up. Fails at once, with its logs, if the
    /// station exits first.
    pub fn wait_listening(&mut self, port: u16, timeout: Duration) -> Result<()> {
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        self.wait_until("listening on TCP", port, timeout, || {
            TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok()
        })
    }

    /// Waits until something has UDP port `port` of 127.0.0.1 bound (a QUIC listener: the
    /// port can no longer be bound here), failing if the process exits or `timeout` passes.
    pub fn wait_udp_bound(&mut self, port: u16, timeout: Duration) -> Result<()> {
        self.wait_until("bound to UDP", port, timeout, || {
            std::net::UdpSocket::bind(("127.0.0.1", port))
                .is_err_and(|e| e.kind() == std::io::ErrorKind::AddrInUse)
        })
    }

    fn wait_until(
        &mut self,
        what: &str,
        port: u16,
        timeout: Duration,
        ready: impl Fn() -> bool,
    ) -> Result<()> {
        let start = Instant::now();
        loop {
            if ready() {
                return Ok(());
            }
            if !self.running() {
                bail!(
                    "{} exited before {what} port {port}\n{}",
                    self.name,
                    self.logs()
                );
            }
            if start.elapsed() > timeout {
                bail!(
                    "{} was not {what} port {port} after {timeout:?}\n{}",
                    self.name,
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Its stdout and stderr so far, for failure messages.
    #[must_use]
    pub fn logs(&self) -> String {
        let out = std::fs::read_to_string(&self.stdout_path).unwrap_or_default();
        let err = std::fs::read_to_string(&self.stderr_path).unwrap_or_default();
        format!(
            "--- {} stdout\n{out}--- {} stderr\n{err}",
            self.name, self.name
        )
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        if !self.running() {
            return;
        }
        let _ = self.signal("CONT");
        let _ = self.signal("TERM");
        let start = Instant::now();
        while self.running() && start.elapsed() < Self::GRACE {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// How long a station may take to write its summary and exit after SIGTERM.
pub const STOP: Duration = Duration::from_secs(30);

/// Stops `stations` in order (SIGTERM, each waited for up to [`STOP`]; masters before the
/// slave, as when their durations end), requiring each to exit successfully.
pub fn stop_all(stations: &mut [&mut Station]) -> Result<()> {
    for st in stations.iter_mut() {
        if !st.stop(STOP)? {
            bail!("{} exited with an error", st.name);
        }
    }
    Ok(())
}

/// Reads a JSON summary file.
pub fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The `(from, to, reason, t_s)` of each entry of a summary's `state_transitions`.
#[must_use]
pub fn transitions(summary: &serde_json::Value) -> Vec<(String, String, String, f64)> {
    summary["state_transitions"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|t| {
                    (
                        t["from"].as_str().unwrap_or_default().to_owned(),
                        t["to"].as_str().unwrap_or_default().to_owned(),
                        t["reason"].as_str().unwrap_or_default().to_owned(),
                        t["t_s"].as_f64().unwrap_or(f64::NAN),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

/// `--duration` of a station that the test stops itself ([`Station::stop`]) once its scenario
/// is done: only a cap, so that a station outlives no hung test by long.
pub const CAP_S: f64 = 90.0;

/// Generous timeout of a wait for something the stations do in well under a second on a quiet
/// host (start, engage, align 7 mm, fault, reset): a noisy host stretches that, and a failure
/// after it says what the stations did.
pub const WAIT: Duration = Duration::from_secs(20);

/// A slave station config that starts 7 mm from the W path's first point, so alignment takes
/// a fraction of a second instead of the ~10 s from the paper's start point.
pub const SLAVE_NEAR_START_TOML: &str = "initial_ee_m = [0.415, 0.115]\n";

/// Starts `slave-station` listening on `tcp/127.0.0.1:<port>` for `duration` s, with
/// `config_toml` as its station config (written to `dir/slave.toml`), its summary in
/// `dir/slave.json`, and `extra` arguments.
pub fn start_slave(
    dir: &Path,
    port: u16,
    duration: f64,
    config_toml: &str,
    extra: &[&str],
) -> Result<Station> {
    let cfg = write_file(dir, "slave.toml", config_toml)?;
    let mut a = args(&[
        "--listen",
        &format!("tcp/127.0.0.1:{port}"),
        "--station-config",
        &cfg.display().to_string(),
        "--duration",
        &duration.to_string(),
        "--summary",
        &dir.join("slave.json").display().to_string(),
    ]);
    a.extend(args(extra));
    Station::start("slave-station", "slave", &a, dir)
}

/// Starts `master-station` connecting to `tcp/127.0.0.1:<port>` for `duration` s, logging and
/// writing its summary as `dir/<name>.*`, with `extra` arguments.
pub fn start_master(
    dir: &Path,
    port: u16,
    duration: f64,
    name: &str,
    extra: &[&str],
) -> Result<Station> {
    let mut a = args(&[
        "--connect",
        &format!("tcp/127.0.0.1:{port}"),
        "--duration",
        &duration.to_string(),
        "--summary",
        &dir.join(format!("{name}.json")).display().to_string(),
    ]);
    a.extend(args(extra));
    Station::start("master-station", name, &a, dir)
}

/// The loopback ports of a pair: the slave listens on `slave`, the master on `master` (besides
/// connecting to the slave), so that the test's [`Monitor`] and `teleop-ctl` reach each
/// station over a link of their own.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    /// The slave's listening port.
    pub slave: u16,
    /// The master's listening port.
    pub master: u16,
}

impl Ports {
    /// Two distinct free ports (both probe sockets are bound at once).
    pub fn free() -> Result<Self> {
        let a = TcpListener::bind("127.0.0.1:0").context("binding a probe socket")?;
        let b = TcpListener::bind("127.0.0.1:0").context("binding a probe socket")?;
        Ok(Self {
            slave: a.local_addr()?.port(),
            master: b.local_addr()?.port(),
        })
    }

    /// `--connect tcp/127.0.0.1:<port>` for both, for `teleop-ctl`.
    #[must_use]
    pub fn connect_args(&self) -> Vec<String> {
        [self.slave, self.master]
            .iter()
            .flat_map(|p| ["--connect".to_owned(), format!("tcp/127.0.0.1:{p}")])
            .collect()
    }
}

/// Starts a pair and the test's monitor, each once the one before is ready: the slave
/// (`slave_toml`, `slave_extra`) until it listens, then the master (`master_name`, listening
/// on `ports.master`, `master_extra`) until it listens, then a [`Monitor`] connected to both.
/// Both stations run until the test stops them ([`CAP_S`] at most).
pub fn start_pair(
    dir: &Path,
    ports: Ports,
    (slave_toml, slave_extra): (&str, &[&str]),
    (master_name, master_extra): (&str, &[&str]),
) -> Result<(Station, Station, Monitor)> {
    let mut s = start_slave(dir, ports.slave, CAP_S, slave_toml, slave_extra)?;
    s.wait_listening(ports.slave, WAIT)?;
    let listen = format!("tcp/127.0.0.1:{}", ports.master);
    let mut extra = vec!["--listen", listen.as_str()];
    extra.extend_from_slice(master_extra);
    let mut m = start_master(dir, ports.slave, CAP_S, master_name, &extra)?;
    m.wait_listening(ports.master, WAIT)?;
    let mon = Monitor::connect(&[ports.slave, ports.master])?;
    Ok((s, m, mon))
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write_file(dir: &Path, name: &str, text: &str) -> Result<PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, text)?;
    Ok(p)
}

/// Turns `&str`s into the owned argument list [`Station::start`] takes.
#[must_use]
pub fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| (*s).to_owned()).collect()
}

/// Runs `teleop-bench flood` with `args` (a hostile peer flooding a rig's keys, issue 10) to
/// its end; returns its report (what it put).
///
/// With `TELEOP_FLOOD_CPUS` set (a `taskset -c` list, e.g. `1`) the flooder runs on those
/// CPUs only: run the test itself under `taskset -c` the others, and the flooder's own CPU
/// work stays off the stations' cores, standing in for a flooder on another machine
/// (`docs/bench/2026-12-23-flood-apart.md`).
pub fn flood(args: &[String]) -> Result<serde_json::Value> {
    let flooder = bin("teleop-bench")?;
    let mut cmd = match std::env::var("TELEOP_FLOOD_CPUS") {
        Ok(cpus) if !cpus.is_empty() => {
            let mut c = Command::new("taskset");
            c.arg("-c").arg(cpus).arg(flooder);
            c
        }
        _ => Command::new(flooder),
    };
    let out = cmd
        .arg("flood")
        .args(args)
        .output()
        .context("running teleop-bench flood")?;
    if !out.status.success() {
        bail!(
            "teleop-bench flood failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    serde_json::from_slice(&out.stdout).context("reading the flood's report")
}

/// The flood tests' rate, puts per second (`TELEOP_FLOOD_RATE`; 0, the default: as fast as the
/// link takes them). `TELEOP_FLOOD_RATE=1` runs the same tests as their own no-flood baseline
/// (`docs/bench/2026-12-23-flood.md`).
#[must_use]
pub fn flood_rate() -> u32 {
    std::env::var("TELEOP_FLOOD_RATE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

/// What the flood tests add to both stations' station configs: `[rt] fifo_priority = N` with
/// `TELEOP_FLOOD_RT_FIFO=N` (the control threads on SCHED_FIFO, as a lab deployment runs
/// them; needs root or RLIMIT_RTPRIO), nothing without it.
#[must_use]
pub fn flood_station_toml() -> String {
    std::env::var("TELEOP_FLOOD_RT_FIFO")
        .ok()
        .and_then(|v| v.parse::<u8>().ok())
        .map_or_else(String::new, |p| format!("\n[rt]\nfifo_priority = {p}\n"))
}

/// Appends one JSON line of what a flood test measured to the file `TELEOP_FLOOD_RECORD`
/// names, if set (the flood matrix script, `scripts/flood-matrix.sh`, reads them): the
/// profile, the flood's report, and the slave's and master's summaries.
pub fn record_flood(
    profile: &str,
    report: &serde_json::Value,
    slave: &serde_json::Value,
    master: &serde_json::Value,
) -> Result<()> {
    let Ok(path) = std::env::var("TELEOP_FLOOD_RECORD") else {
        return Ok(());
    };
    let line = serde_json::json!({
        "profile": profile,
        "rate": flood_rate(),
        "cpus": std::env::var("TELEOP_FLOOD_CPUS").unwrap_or_default(),
        "rt_fifo": std::env::var("TELEOP_FLOOD_RT_FIFO").unwrap_or_default(),
        "tag": std::env::var("TELEOP_FLOOD_TAG").unwrap_or_default(),
        "flood": report,
        "slave": slave,
        "master": master,
    });
    use std::io::Write as _;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("opening {path}"))?;
    writeln!(f, "{line}").with_context(|| format!("writing {path}"))?;
    Ok(())
}
