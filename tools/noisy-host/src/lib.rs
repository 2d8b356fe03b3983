//! Reproduce a noisy host on purpose.
//!
//! The stations' tests and demos behave differently on a quiet workstation and on a shared VM
//! whose vCPUs are descheduled for milliseconds at a time. This crate makes *this* machine
//! noisy in known, measured ways, so that such failures can be reproduced on demand and a
//! fix can be checked against the same noise:
//!
//! - **hogs**: busy threads at normal priority (CPU contention), with a duty cycle;
//! - **steal**: one thread per CPU, pinned, at SCHED_FIFO 99, that spins for random bursts:
//!   while a burst runs nothing else runs on that CPU, as when a hypervisor deschedules a
//!   vCPU;
//! - **stalls**: whole processes picked by name, stopped with SIGSTOP and continued with
//!   SIGCONT after a random time;
//! - a **probe**: a bare 1 kHz sleep loop at normal priority whose lateness is reported next
//!   to the load ([`bare_loop`] runs the same loop alone: the machine's own baseline).
//!
//! Every random interval comes from a seed that the report gives back ([`LoadSpec::seed`]).
//!
//! What it must not do: it only loads this machine — it never opens a socket or touches the
//! network, never changes system settings (RT throttling, governors, affinity of other
//! processes), and never stalls itself, the command it runs, or PID 1. Whatever it stopped it
//! continues when the load stops, on every path out ([`Load::stop`], drop, panic, SIGINT,
//! SIGTERM or SIGHUP in the binary); only a SIGKILL of this process can leave a stalled
//! process stopped (`kill -CONT <pid>` then). Linux only.
//!
//! ```
//! use noisy_host::{Load, LoadSpec};
//!
//! let spec = LoadSpec { hogs: 1, hog_duty: 0.5, ..LoadSpec::default() };
//! let load = Load::start(&spec)?;
//! std::thread::sleep(std::time::Duration::from_millis(50));
//! let report = load.stop();
//! assert_eq!(report.hogs.as_ref().map(|h| h.threads), Some(1));
//! println!("{report}");
//! # Ok::<(), noisy_host::LoadError>(())
//! ```

#[cfg(not(target_os = "linux"))]
compile_error!("noisy-host is Linux-only: it reads /proc and uses sched_setaffinity");

mod latency;
mod load;
mod procs;
mod report;
mod rng;
mod spec;
mod sys;

use std::io;
use std::time::Duration;

pub use latency::{LatencyReport, bare_loop, format_rate, format_us};
pub use load::Load;
pub use report::{
    HogReport, LoadReport, StallEvent, StallReport, StalledProcess, StealCpuReport, StealReport,
};
pub use spec::{
    COMM_LEN, DEFAULT_PROBE_RATE_HZ, HOG_PERIOD_MS, LoadSpec, MAX_EVERY_MS, MAX_HOGS, MAX_RATE_HZ,
    MAX_STALL_MS, MAX_STEAL_BURST_MS, MIN_EVERY_MS, MsRange, Profile, comm_prefix,
};

/// Why a load could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    /// A field of the spec is out of its range.
    #[error("invalid {field}: {reason}")]
    Invalid {
        /// The field (or option) at fault.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// No profile has that name.
    #[error("unknown profile {name:?} (expected quiet, noisy or hostile)")]
    UnknownProfile {
        /// The name asked for.
        name: String,
    },
    /// A load thread could not be started.
    #[error("cannot start thread {thread}: {source}")]
    Spawn {
        /// The thread's name.
        thread: String,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// The CPUs this process may run on could not be read (steal needs them).
    #[error("cannot read the CPUs this process may run on: {source}")]
    Cpus {
        /// Why.
        #[source]
        source: io::Error,
    },
    /// A signal handler could not be installed.
    #[error("cannot catch {signal}: {source}")]
    Signal {
        /// The signal's name.
        signal: &'static str,
        /// Why.
        #[source]
        source: io::Error,
    },
}

/// Number of CPUs this process may run on (its affinity mask), at least 1.
#[must_use]
pub fn allowed_cpu_count() -> usize {
    sys::allowed_cpus()
        .map(|cpus| cpus.len())
        .ok()
        .filter(|&n| n > 0)
        .or_else(|| std::thread::available_parallelism().ok().map(usize::from))
        .unwrap_or(1)
}

/// CPU time (user + system) this process has consumed so far (`getrusage(RUSAGE_SELF)`).
#[must_use]
pub fn process_cpu_time() -> Duration {
    sys::process_cpu_time()
}

/// A termination signal the binary catches so that it can stop the load cleanly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// SIGINT (Ctrl-C).
    Interrupt,
    /// SIGTERM.
    Terminate,
    /// SIGHUP (the terminal went away).
    Hangup,
}

impl Termination {
    /// Every termination signal caught.
    pub const ALL: [Self; 3] = [Self::Interrupt, Self::Terminate, Self::Hangup];

    /// `SIGINT`, `SIGTERM` or `SIGHUP`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::Interrupt => "SIGINT",
            Self::Terminate => "SIGTERM",
            Self::Hangup => "SIGHUP",
        }
    }

    /// The signal number.
    #[must_use]
    pub fn number(self) -> i32 {
        match self {
            Self::Interrupt => sys::SIGINT,
            Self::Terminate => sys::SIGTERM,
            Self::Hangup => sys::SIGHUP,
        }
    }

    fn from_number(n: i32) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.number() == n)
    }
}

/// Catches SIGINT, SIGTERM and SIGHUP: instead of killing the process they are recorded for
/// [`pending_termination`], so that the caller can stop the load (and continue whatever it
/// stopped) before it exits. A command started afterwards gets the default dispositions back
/// (`execve` resets caught signals).
pub fn catch_termination() -> Result<(), LoadError> {
    for t in Termination::ALL {
        sys::catch_signal(t.number()).map_err(|source| LoadError::Signal {
            signal: t.name(),
            source,
        })?;
    }
    Ok(())
}

/// The last termination signal received since the previous call, if any.
#[must_use]
pub fn pending_termination() -> Option<Termination> {
    sys::take_pending_signal().and_then(Termination::from_number)
}

/// Sends the termination signal `t` to process `pid` (e.g. to pass it on to a child).
/// `pid` must be one process (> 0); group pids are refused.
pub fn send_termination(pid: u32, t: Termination) -> io::Result<()> {
    sys::send_signal(pid, t.number())
}

/// A signal that stops, resumes or kills a process (what a fault lab does to a station).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProcessSignal {
    /// SIGSTOP.
    Stop,
    /// SIGCONT.
    Continue,
    /// SIGKILL.
    Kill,
}

/// Sends `s` to the one process `pid` (never a group: 0 and negative pids are refused).
pub fn send_process_signal(pid: u32, s: ProcessSignal) -> io::Result<()> {
    let n = match s {
        ProcessSignal::Stop => libc::SIGSTOP,
        ProcessSignal::Continue => libc::SIGCONT,
        ProcessSignal::Kill => libc::SIGKILL,
    };
    sys::send_signal(pid, n)
}

/// Name of signal `n` for messages (`SIGKILL`, ...), or `signal n`.
#[must_use]
pub fn signal_name(n: i32) -> String {
    let known = [
        (libc::SIGHUP, "SIGHUP"),
        (libc::SIGINT, "SIGINT"),
        (libc::SIGQUIT, "SIGQUIT"),
        (libc::SIGILL, "SIGILL"),
        (libc::SIGABRT, "SIGABRT"),
        (libc::SIGBUS, "SIGBUS"),
        (libc::SIGFPE, "SIGFPE"),
        (libc::SIGKILL, "SIGKILL"),
        (libc::SIGSEGV, "SIGSEGV"),
        (libc::SIGPIPE, "SIGPIPE"),
        (libc::SIGALRM, "SIGALRM"),
        (libc::SIGTERM, "SIGTERM"),
        (libc::SIGUSR1, "SIGUSR1"),
        (libc::SIGUSR2, "SIGUSR2"),
    ];
    known
        .iter()
        .find(|(k, _)| *k == n)
        .map_or_else(|| format!("signal {n}"), |(_, name)| (*name).to_owned())
}
