//! The running load: hog, steal, stall and probe threads, and stopping them.

use std::fs;
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::latency::{self, LatencyReport, Samples};
use crate::report::{HogReport, LoadReport, StallEvent, StallReport, StealCpuReport, StealReport};
use crate::rng::Rng;
use crate::spec::{HOG_PERIOD_MS, LoadSpec};
use crate::{LoadError, procs, sys};

/// How long [`Load::start`] waits for each steal thread to say whether it got its CPU and
/// SCHED_FIFO.
const STEAL_SETUP_TIMEOUT: Duration = Duration::from_secs(5);

/// Random streams, one per thread (steal threads use `STEAL_STREAM + index`).
const STALL_STREAM: u64 = 1;
const STEAL_STREAM: u64 = 1_000;

fn ms_to_ns(ms: f64) -> u64 {
    // Saturating float-to-int cast; the specs keep every value finite and >= 0.
    (ms * 1e6) as u64
}

fn ns_to_ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// The stop request every thread watches: an atomic flag for spinning loops (checked every
/// microsecond or so) and a condition variable for sleeps, so a sleeping thread wakes at once
/// instead of polling.
struct StopSignal {
    flag: AtomicBool,
    lock: Mutex<()>,
    wake: Condvar,
}

impl StopSignal {
    fn new() -> Self {
        Self {
            flag: AtomicBool::new(false),
            lock: Mutex::new(()),
            wake: Condvar::new(),
        }
    }

    fn is_set(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    fn set(&self) {
        self.flag.store(true, Ordering::SeqCst);
        // Taking the lock orders this with a waiter between its check and its wait.
        let _guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
        self.wake.notify_all();
    }

    /// Sleeps until the monotonic clock reaches `deadline_ns` or the stop is requested;
    /// true if it was.
    fn wait_until_ns(&self, deadline_ns: u64) -> bool {
        let mut guard = self.lock.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            if self.flag.load(Ordering::SeqCst) {
                return true;
            }
            let now = sys::now_ns();
            if now >= deadline_ns {
                return false;
            }
            let timeout = Duration::from_nanos(deadline_ns - now);
            guard = self
                .wake
                .wait_timeout(guard, timeout)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
    }

    /// Spins on arithmetic until `deadline_ns` or the stop request; true if it was the stop.
    fn spin_until_ns(&self, deadline_ns: u64) -> bool {
        loop {
            if self.is_set() {
                return true;
            }
            if sys::now_ns() >= deadline_ns {
                return false;
            }
            spin_work();
        }
    }
}

/// A few hundred nanoseconds of arithmetic the optimiser cannot remove.
fn spin_work() {
    let mut x = black_box(0x2545_F491_4F6C_DD1Du64);
    for i in 0..256u64 {
        x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(i);
    }
    black_box(x);
}

/// What every thread shares.
struct Shared {
    stop: StopSignal,
    /// The process the stall thread has stopped right now, so that stopping the load can
    /// continue it even if that thread died.
    stalled: Mutex<Option<u32>>,
    /// Pids never to stall: this process, PID 1 (checked separately) and the caller's list.
    protected: Vec<u32>,
    /// Monotonic start of the load, in nanoseconds.
    start_ns: u64,
}

impl Shared {
    fn set_stalled(&self, pid: Option<u32>) {
        *self.stalled.lock().unwrap_or_else(PoisonError::into_inner) = pid;
    }
}

/// What a thread hands back when it ends.
enum Outcome {
    Hog { cpu_ns: u64 },
    Steal(StealCpuReport),
    Stall(StallReport),
    Probe(LatencyReport),
}

struct Worker {
    name: String,
    handle: JoinHandle<Outcome>,
}

/// A running load. [`Load::stop`] (or dropping it) stops every thread and sends SIGCONT to
/// any process it had stopped.
pub struct Load {
    spec: LoadSpec,
    seed: u64,
    shared: Arc<Shared>,
    workers: Vec<Worker>,
    cpus: Vec<usize>,
    warnings: Vec<String>,
    start_cpu: Duration,
    finished: bool,
}

impl std::fmt::Debug for Load {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Load")
            .field("spec", &self.spec)
            .field("seed", &self.seed)
            .field("threads", &self.workers.len())
            .finish_non_exhaustive()
    }
}

/// A seed from the clock, for when the spec gives none.
fn clock_seed() -> u64 {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    nanos ^ (u64::from(std::process::id()) << 32)
}

impl Load {
    /// Checks `spec` and starts its threads.
    pub fn start(spec: &LoadSpec) -> Result<Self, LoadError> {
        Self::start_protecting(spec, &[])
    }

    /// Like [`Load::start`], and never stalls the processes in `protected` (a child command,
    /// say). This process and PID 1 are always protected.
    pub fn start_protecting(spec: &LoadSpec, protected: &[u32]) -> Result<Self, LoadError> {
        spec.check()?;
        let seed = spec.seed.unwrap_or_else(clock_seed);
        let spec = LoadSpec {
            seed: Some(seed),
            ..spec.clone()
        };
        let cpus = match sys::allowed_cpus() {
            Ok(cpus) => cpus,
            Err(source) if spec.steal => return Err(LoadError::Cpus { source }),
            Err(_) => Vec::new(),
        };
        let mut protected = protected.to_vec();
        protected.push(std::process::id());
        let shared = Arc::new(Shared {
            stop: StopSignal::new(),
            stalled: Mutex::new(None),
            protected,
            start_ns: sys::now_ns(),
        });
        // From here on an early return drops `load`, which stops what was started.
        let mut load = Self {
            spec,
            seed,
            shared,
            workers: Vec::new(),
            cpus,
            warnings: Vec::new(),
            start_cpu: sys::process_cpu_time(),
            finished: false,
        };
        load.start_threads()?;
        Ok(load)
    }

    fn spawn(
        &mut self,
        name: String,
        body: impl FnOnce() -> Outcome + Send + 'static,
    ) -> Result<(), LoadError> {
        let handle = thread::Builder::new()
            .name(name.clone())
            .spawn(body)
            .map_err(|source| LoadError::Spawn {
                thread: name.clone(),
                source,
            })?;
        self.workers.push(Worker { name, handle });
        Ok(())
    }

    fn start_threads(&mut self) -> Result<(), LoadError> {
        let spec = self.spec.clone();
        for i in 0..spec.hogs {
            let shared = Arc::clone(&self.shared);
            let duty = spec.hog_duty;
            self.spawn(format!("nh-hog-{i}"), move || hog(&shared, duty))?;
        }
        if spec.steal {
            self.start_steal(&spec)?;
        }
        if !spec.stall.is_empty() {
            let shared = Arc::clone(&self.shared);
            let (spec, seed) = (spec.clone(), self.seed);
            self.spawn("nh-stall".to_owned(), move || stall(&shared, &spec, seed))?;
        }
        if spec.probe_rate_hz > 0 {
            let shared = Arc::clone(&self.shared);
            let rate = spec.probe_rate_hz;
            self.spawn("nh-probe".to_owned(), move || probe(&shared, rate))?;
        }
        Ok(())
    }

    fn start_steal(&mut self, spec: &LoadSpec) -> Result<(), LoadError> {
        let priority = sys::fifo_max_priority();
        let (tx, rx) = mpsc::channel::<StealSetup>();
        for (index, &cpu) in self.cpus.clone().iter().enumerate() {
            let shared = Arc::clone(&self.shared);
            let tx = tx.clone();
            let params = StealParams {
                cpu,
                priority,
                burst_ms: (spec.steal_ms.min_ms, spec.steal_ms.max_ms),
                every_ms: spec.steal_every_ms,
                rng: Rng::new(self.seed, STEAL_STREAM + index as u64),
            };
            self.spawn(format!("nh-steal-{cpu}"), move || {
                steal(&shared, params, &tx)
            })?;
        }
        drop(tx);
        let mut refused = Vec::new();
        let mut reported = 0;
        let deadline = std::time::Instant::now() + STEAL_SETUP_TIMEOUT;
        while reported < self.cpus.len() {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let Ok(setup) = rx.recv_timeout(left) else {
                break;
            };
            reported += 1;
            if let Err(e) = setup.pinned {
                self.warn(format!(
                    "steal thread for CPU {} could not be pinned to it ({e})",
                    setup.cpu
                ));
            }
            if let Err(e) = setup.fifo {
                refused.push((setup.cpu, e));
            }
        }
        if reported < self.cpus.len() {
            self.warn(format!(
                "{} of {} steal threads did not report their set-up within {} s",
                self.cpus.len() - reported,
                self.cpus.len(),
                STEAL_SETUP_TIMEOUT.as_secs()
            ));
        }
        if let Some((_, first)) = refused.first() {
            // One warning for all of them.
            self.warn(format!(
                "SCHED_FIFO {priority} was refused for {} of {} steal threads ({first}); those \
                 run at normal priority, so their bursts only compete for the CPU instead of \
                 taking it",
                refused.len(),
                self.cpus.len()
            ));
        }
        Ok(())
    }

    fn warn(&mut self, message: String) {
        tracing::warn!("{message}");
        self.warnings.push(message);
    }

    /// What went wrong while starting (SCHED_FIFO refused, ...), for printing at once.
    #[must_use]
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The spec being applied (with the seed filled in).
    #[must_use]
    pub fn spec(&self) -> &LoadSpec {
        &self.spec
    }

    /// Stops every thread, continues any process it had stopped, and reports what was done.
    pub fn stop(mut self) -> LoadReport {
        self.shutdown()
    }

    fn shutdown(&mut self) -> LoadReport {
        self.finished = true;
        self.shared.stop.set();
        let end_ns = sys::now_ns();
        let mut hog_cpu_ns = 0u64;
        let mut hogs = 0u32;
        let mut steal_cpus = Vec::new();
        let mut stall = None;
        let mut probe = None;
        let mut warnings = std::mem::take(&mut self.warnings);
        for worker in std::mem::take(&mut self.workers) {
            match worker.handle.join() {
                Ok(Outcome::Hog { cpu_ns }) => {
                    hogs += 1;
                    hog_cpu_ns += cpu_ns;
                }
                Ok(Outcome::Steal(cpu)) => steal_cpus.push(cpu),
                Ok(Outcome::Stall(report)) => stall = Some(report),
                Ok(Outcome::Probe(report)) => probe = Some(report),
                Err(_) => warnings.push(format!(
                    "thread {} panicked; its numbers are missing",
                    worker.name
                )),
            }
        }
        // Belt and braces: the stall thread continues what it stopped even when it panics
        // (a drop guard), but if anything is still recorded as stopped, continue it here.
        let left = self
            .shared
            .stalled
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        if let Some(pid) = left {
            let _ = sys::send_signal(pid, sys::SIGCONT);
        }
        let duration_s = end_ns.saturating_sub(self.shared.start_ns) as f64 / 1e9;
        let hogs = (self.spec.hogs > 0).then(|| HogReport {
            threads: hogs,
            duty: self.spec.hog_duty,
            cpu_s: hog_cpu_ns as f64 / 1e9,
            achieved_duty: if hogs == 0 || duration_s <= 0.0 {
                0.0
            } else {
                hog_cpu_ns as f64 / 1e9 / (f64::from(hogs) * duration_s)
            },
        });
        let steal = self
            .spec
            .steal
            .then(|| steal_report(steal_cpus, duration_s));
        let stall = stall.or_else(|| {
            (!self.spec.stall.is_empty()).then(|| StallReport::new(self.spec.stall.clone()))
        });
        LoadReport {
            seed: self.seed,
            spec: self.spec.clone(),
            duration_s,
            cpus: self.cpus.clone(),
            process_cpu_s: sys::process_cpu_time()
                .saturating_sub(self.start_cpu)
                .as_secs_f64(),
            hogs,
            steal,
            stall,
            probe,
            warnings,
        }
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.shutdown();
        }
    }
}

fn read_i64(path: &str) -> Option<i64> {
    fs::read_to_string(path).ok()?.trim().parse().ok()
}

fn steal_report(per_cpu: Vec<StealCpuReport>, duration_s: f64) -> StealReport {
    let threads = per_cpu.len();
    let total_ms: f64 = per_cpu.iter().map(|c| c.total_ms).sum();
    StealReport {
        threads,
        fifo_threads: per_cpu.iter().filter(|c| c.fifo).count(),
        fifo_priority: sys::fifo_max_priority(),
        bursts: per_cpu.iter().map(|c| c.bursts).sum(),
        total_ms,
        max_ms: per_cpu.iter().map(|c| c.max_ms).fold(0.0, f64::max),
        on_cpu_ms: per_cpu.iter().map(|c| c.on_cpu_ms).sum(),
        fraction: if threads == 0 || duration_s <= 0.0 {
            0.0
        } else {
            total_ms / 1e3 / (threads as f64 * duration_s)
        },
        rt_runtime_us: read_i64("/proc/sys/kernel/sched_rt_runtime_us"),
        rt_period_us: read_i64("/proc/sys/kernel/sched_rt_period_us"),
        per_cpu,
    }
}

/// A hog: busy `duty` of every 10 ms (spinning on arithmetic), asleep the rest.
fn hog(shared: &Shared, duty: f64) -> Outcome {
    let period_ns = ms_to_ns(HOG_PERIOD_MS);
    let busy_ns = (duty * period_ns as f64) as u64;
    let mut period_start = sys::now_ns();
    loop {
        if duty >= 1.0 {
            if shared.stop.spin_until_ns(u64::MAX) {
                break;
            }
            continue;
        }
        if shared.stop.spin_until_ns(period_start + busy_ns) {
            break;
        }
        let next = period_start + period_ns;
        if shared.stop.wait_until_ns(next) {
            break;
        }
        // Periods are absolute; after falling behind (descheduled), start afresh.
        let now = sys::now_ns();
        period_start = if now > next + period_ns { now } else { next };
    }
    Outcome::Hog {
        cpu_ns: sys::thread_cpu_ns(),
    }
}

struct StealParams {
    cpu: usize,
    priority: i32,
    burst_ms: (f64, f64),
    every_ms: f64,
    rng: Rng,
}

/// What a steal thread got when it set itself up.
struct StealSetup {
    cpu: usize,
    pinned: std::io::Result<()>,
    fifo: std::io::Result<()>,
}

/// A steal thread: pinned to its CPU at SCHED_FIFO 99, it sleeps an exponential pause, then
/// spins for a uniform burst; while it spins nothing else runs on that CPU.
fn steal(shared: &Shared, mut p: StealParams, setup: &mpsc::Sender<StealSetup>) -> Outcome {
    let pinned = sys::pin_to_cpu(p.cpu);
    let fifo = sys::set_fifo_priority(p.priority);
    let mut report = StealCpuReport {
        cpu: p.cpu,
        pinned: pinned.is_ok(),
        fifo: fifo.is_ok(),
        bursts: 0,
        total_ms: 0.0,
        max_ms: 0.0,
        on_cpu_ms: 0.0,
    };
    // The receiver may be gone if start() gave up waiting; nothing to do then.
    let _ = setup.send(StealSetup {
        cpu: p.cpu,
        pinned,
        fifo,
    });
    loop {
        let pause_ns = ms_to_ns(p.rng.exponential(p.every_ms));
        if shared
            .stop
            .wait_until_ns(sys::now_ns().saturating_add(pause_ns))
        {
            break;
        }
        let burst_ns = ms_to_ns(p.rng.uniform(p.burst_ms.0, p.burst_ms.1));
        let (t0, c0) = (sys::now_ns(), sys::thread_cpu_ns());
        let stopped = shared.stop.spin_until_ns(t0.saturating_add(burst_ns));
        let (t1, c1) = (sys::now_ns(), sys::thread_cpu_ns());
        let ms = ns_to_ms(t1.saturating_sub(t0));
        report.bursts += 1;
        report.total_ms += ms;
        report.max_ms = report.max_ms.max(ms);
        report.on_cpu_ms += ns_to_ms(c1.saturating_sub(c0));
        if stopped {
            break;
        }
    }
    Outcome::Steal(report)
}

/// Sends SIGCONT to the process it holds when dropped, on every path out of a stall
/// (normal end, stop request, panic).
struct ContinueOnDrop<'a> {
    shared: &'a Shared,
    pid: u32,
}

impl Drop for ContinueOnDrop<'_> {
    fn drop(&mut self) {
        // ESRCH (it exited meanwhile) is fine.
        let _ = sys::send_signal(self.pid, sys::SIGCONT);
        self.shared.set_stalled(None);
    }
}

/// The stall thread: after an exponential pause, stops one matching process for a uniform
/// time, then continues it.
fn stall(shared: &Shared, spec: &LoadSpec, seed: u64) -> Outcome {
    let mut rng = Rng::new(seed, STALL_STREAM);
    let mut report = StallReport::new(spec.stall.clone());
    let mut warned_refusal = false;
    loop {
        let pause_ns = ms_to_ns(rng.exponential(spec.stall_every_ms));
        if shared
            .stop
            .wait_until_ns(sys::now_ns().saturating_add(pause_ns))
        {
            break;
        }
        let candidates = procs::find(&spec.stall, &shared.protected);
        if candidates.is_empty() {
            report.no_target += 1;
            continue;
        }
        let target = &candidates[rng.below(candidates.len())];
        let hold_ns = ms_to_ns(rng.uniform(spec.stall_ms.min_ms, spec.stall_ms.max_ms));
        // Recorded before the signal, so that stopping the load continues it whatever happens.
        shared.set_stalled(Some(target.pid));
        let t0 = sys::now_ns();
        if let Err(e) = sys::send_signal(target.pid, sys::SIGSTOP) {
            shared.set_stalled(None);
            if sys::is_no_such_process(&e) {
                report.vanished += 1;
            } else {
                report.refused += 1;
                if !warned_refusal {
                    warned_refusal = true;
                    tracing::warn!("cannot stop {} {}: {e}", target.name, target.pid);
                }
            }
            continue;
        }
        let guard = ContinueOnDrop {
            shared,
            pid: target.pid,
        };
        let stopped = shared.stop.wait_until_ns(t0.saturating_add(hold_ns));
        drop(guard);
        let t1 = sys::now_ns();
        tracing::debug!(
            "stalled {} {} for {} ms",
            target.name,
            target.pid,
            ns_to_ms(t1 - t0)
        );
        report.record(StallEvent {
            pid: target.pid,
            name: target.name.clone(),
            at_s: t0.saturating_sub(shared.start_ns) as f64 / 1e9,
            ms: ns_to_ms(t1.saturating_sub(t0)),
        });
        if stopped {
            break;
        }
    }
    Outcome::Stall(report)
}

/// The probe: the bare loop of [`crate::bare_loop`] until the stop request.
fn probe(shared: &Shared, rate_hz: u32) -> Outcome {
    let mut samples = Samples::with_capacity(1 << 16);
    let counts = latency::run_loop(rate_hz, None, &|| shared.stop.is_set(), &mut samples);
    Outcome::Probe(counts.report(rate_hz, samples))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::CommandExt;
    use std::process::{Child, Command};
    use std::time::Instant;

    fn poll(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if cond() {
                return true;
            }
            thread::sleep(Duration::from_millis(1));
        }
        cond()
    }

    #[test]
    fn quiet_load_starts_and_stops_quickly() {
        let t0 = Instant::now();
        let load = Load::start(&LoadSpec::profile("quiet").expect("quiet")).expect("start");
        thread::sleep(Duration::from_millis(50));
        let t1 = Instant::now();
        let report = load.stop();
        let stop_took = t1.elapsed();
        assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
        assert!(stop_took < Duration::from_millis(500), "{stop_took:?}");
        assert!(report.hogs.is_none() && report.steal.is_none() && report.stall.is_none());
        assert!(report.to_string().contains("no load"), "{report}");
        let probe = report.probe.expect("the probe runs in quiet");
        assert!(probe.ticks > 0, "{probe:?}");
    }

    #[test]
    fn hogs_consume_cpu() {
        let spec = LoadSpec {
            hogs: 2,
            probe_rate_hz: 0,
            ..LoadSpec::default()
        };
        let before = sys::process_cpu_time();
        let load = Load::start(&spec).expect("start");
        // Two hogs on this machine get 0.6 s of CPU in 300 ms when it is idle; under other
        // work they get less, so wait for 0.2 s of CPU for up to 5 s instead of timing luck.
        let used = || sys::process_cpu_time().saturating_sub(before);
        let reached = poll(Duration::from_secs(5), || {
            used() > Duration::from_millis(200)
        });
        let report = load.stop();
        assert!(reached, "only {:?} of CPU", used());
        let hogs = report.hogs.expect("hog report");
        assert_eq!(hogs.threads, 2);
        // The hogs themselves (not other tests of this binary) used most of it.
        assert!(hogs.cpu_s > 0.1, "{hogs:?}");
        assert!(report.duration_s < 6.0);
    }

    #[test]
    fn duty_cycle_limits_the_cpu() {
        let spec = LoadSpec {
            hogs: 1,
            hog_duty: 0.2,
            probe_rate_hz: 0,
            ..LoadSpec::default()
        };
        let load = Load::start(&spec).expect("start");
        thread::sleep(Duration::from_millis(300));
        let hogs = load.stop().hogs.expect("hog report");
        // At most the duty plus a wide margin (a hog cannot use more than it asks for).
        assert!(hogs.achieved_duty < 0.5, "{hogs:?}");
        assert!(hogs.cpu_s > 0.0, "{hogs:?}");
    }

    #[test]
    fn steal_bursts_are_recorded_and_stop_promptly() {
        let spec = LoadSpec {
            steal: true,
            steal_ms: crate::MsRange::new(1.0, 2.0),
            steal_every_ms: 10.0,
            probe_rate_hz: 0,
            seed: Some(5),
            ..LoadSpec::default()
        };
        let load = Load::start(&spec).expect("start");
        thread::sleep(Duration::from_millis(300));
        let t = Instant::now();
        let report = load.stop();
        assert!(
            t.elapsed() < Duration::from_millis(500),
            "{:?}",
            t.elapsed()
        );
        let steal = report.steal.expect("steal report");
        assert_eq!(steal.threads, report.cpus.len());
        // ~25 bursts per CPU are expected; at least one is certain.
        assert!(steal.bursts >= 1, "{steal:?}");
        assert!(steal.max_ms <= 2.0 + 50.0, "{steal:?}");
        assert_eq!(report.seed, 5);
    }

    /// A `sleep 10` whose process name is unique to this test (a symlink named `name` to
    /// sleep), so that stalling by that name can only hit it.
    fn unique_sleeper(tag: &str) -> (Child, String, std::path::PathBuf) {
        let name = format!("nh{}{tag}", std::process::id());
        assert!(name.len() <= 15);
        let link = std::env::temp_dir().join(&name);
        let _ = fs::remove_file(&link);
        let sleep = ["/bin/sleep", "/usr/bin/sleep"]
            .into_iter()
            .find(|p| std::path::Path::new(p).exists())
            .expect("sleep binary");
        std::os::unix::fs::symlink(sleep, &link).expect("symlink");
        // The kernel names the process after the file executed (the link); argv[0] stays
        // "sleep" for multi-call binaries.
        let child = Command::new(&link)
            .arg0("sleep")
            .arg("10")
            .spawn()
            .expect("spawn sleep");
        (child, name, link)
    }

    /// 300 ms stalls of `name`, `every_ms` apart on average.
    fn stall_spec(name: &str, every_ms: f64) -> LoadSpec {
        LoadSpec {
            stall: vec![name.to_owned()],
            stall_ms: crate::MsRange::new(300.0, 300.0),
            stall_every_ms: every_ms,
            probe_rate_hz: 0,
            ..LoadSpec::default()
        }
    }

    fn stopped(pid: u32) -> bool {
        procs::state_of(pid) == Some(b'T')
    }

    #[test]
    fn stall_stops_the_process_and_stop_continues_it() {
        let (mut child, name, link) = unique_sleeper("s");
        let pid = child.id();
        // Pauses of ~50 ms between stalls, long enough for polling to see the process run.
        let load = Load::start(&stall_spec(&name, 50.0)).expect("start");
        let seen_stopped = poll(Duration::from_secs(3), || stopped(pid));
        // The 300 ms stall ends by itself...
        let seen_continued = seen_stopped && poll(Duration::from_secs(3), || !stopped(pid));
        // ...and the next one is interrupted by stop().
        let seen_again = seen_continued && poll(Duration::from_secs(3), || stopped(pid));
        let report = load.stop();
        let running_after = poll(Duration::from_secs(1), || !stopped(pid));
        let _ = child.kill();
        let _ = child.wait();
        let _ = fs::remove_file(link);
        assert!(seen_stopped, "never saw {name} {pid} stopped");
        assert!(
            seen_continued,
            "{name} {pid} was not continued after its stall"
        );
        assert!(seen_again, "no second stall");
        assert!(running_after, "{name} {pid} still stopped after stop()");
        let stall = report.stall.expect("stall report");
        assert!(stall.stalls >= 2, "{stall:?}");
        assert!(stall.events.iter().all(|e| e.pid == pid));
        // The first stall ran its full 300 ms (the margin only allows for a late wake).
        assert!(
            stall.events[0].ms >= 299.0 && stall.max_ms < 2_000.0,
            "{stall:?}"
        );
    }

    #[test]
    fn dropping_the_load_continues_the_process() {
        let (mut child, name, link) = unique_sleeper("d");
        let pid = child.id();
        let load = Load::start(&stall_spec(&name, 1.0)).expect("start");
        let seen_stopped = poll(Duration::from_secs(3), || stopped(pid));
        drop(load);
        let running_after = poll(Duration::from_secs(1), || !stopped(pid));
        let _ = child.kill();
        let _ = child.wait();
        let _ = fs::remove_file(link);
        assert!(seen_stopped, "never saw {name} {pid} stopped");
        assert!(running_after, "{name} {pid} still stopped after drop");
    }

    #[test]
    fn protected_processes_are_never_stalled() {
        let (mut child, name, link) = unique_sleeper("p");
        let pid = child.id();
        let load = Load::start_protecting(&stall_spec(&name, 1.0), &[pid]).expect("start");
        let ever_stopped = poll(Duration::from_millis(300), || stopped(pid));
        let report = load.stop();
        let _ = child.kill();
        let _ = child.wait();
        let _ = fs::remove_file(link);
        assert!(!ever_stopped);
        let stall = report.stall.expect("stall report");
        assert_eq!(stall.stalls, 0, "{stall:?}");
        assert!(stall.no_target > 0, "{stall:?}");
    }

    #[test]
    fn invalid_specs_do_not_start() {
        let bad = LoadSpec {
            hog_duty: 2.0,
            hogs: 1,
            ..LoadSpec::default()
        };
        assert!(matches!(Load::start(&bad), Err(LoadError::Invalid { .. })));
    }
}
