//! The only place in this crate that calls libc: the monotonic and CPU-time clocks, absolute
//! sleep, timer slack, SCHED_FIFO, CPU affinity, `kill` and the termination-signal handlers.
//!
//! Every `unsafe` block is a plain FFI call whose arguments are valid for the call's whole
//! duration; each carries a SAFETY comment. The crate is Linux-only (it reads `/proc` and
//! relies on `sched_setaffinity`), so there are no fallbacks here.
#![allow(unsafe_code)]

use std::io;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

pub(crate) use libc::{SIGCONT, SIGHUP, SIGINT, SIGSTOP, SIGTERM};

fn timespec_to_ns(ts: &libc::timespec) -> u64 {
    let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec for the duration of the call; the
    // clocks used here (MONOTONIC, THREAD_CPUTIME_ID) always exist on Linux.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    timespec_to_ns(&ts)
}

/// Monotonic time in nanoseconds (CLOCK_MONOTONIC).
pub(crate) fn now_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CPU time the calling thread has consumed, in nanoseconds (CLOCK_THREAD_CPUTIME_ID).
pub(crate) fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// CPU time (user + system) the whole process has consumed so far (`getrusage(RUSAGE_SELF)`).
pub(crate) fn process_cpu_time() -> Duration {
    // SAFETY: all-zero is a valid `rusage` (plain integers and timevals).
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is a valid, exclusively borrowed rusage for the duration of the call.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    if rc != 0 {
        return Duration::ZERO;
    }
    let tv = |t: libc::timeval| {
        Duration::from_secs(u64::try_from(t.tv_sec).unwrap_or(0))
            + Duration::from_micros(u64::try_from(t.tv_usec).unwrap_or(0))
    };
    tv(usage.ru_utime) + tv(usage.ru_stime)
}

/// Sleeps until the monotonic clock reaches `deadline_ns` (absolute), retrying on EINTR.
/// Returns immediately if the deadline has passed.
pub(crate) fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: libc::time_t::try_from(deadline_ns / 1_000_000_000).unwrap_or(libc::time_t::MAX),
        // Always < 1e9, which fits every c_long.
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec that outlives the call; with TIMER_ABSTIME the
        // remaining-time pointer is unused, so passing null is allowed by POSIX.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // clock_nanosleep returns the error number directly. With an absolute deadline a retry
        // after a signal is exact; any other error (none is possible with a normalised
        // timespec) ends the sleep and shows up as lateness, never as an early wake.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Sets the calling thread's timer slack (`PR_SET_TIMERSLACK`, default 50 us).
pub(crate) fn set_timer_slack_ns(ns: u64) -> io::Result<()> {
    let ns = libc::c_ulong::try_from(ns.max(1)).unwrap_or(1);
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and no pointers.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// The calling thread's timer slack in nanoseconds (`PR_GET_TIMERSLACK`).
pub(crate) fn timer_slack_ns() -> Option<u64> {
    // SAFETY: PR_GET_TIMERSLACK takes no arguments and returns the slack as the result.
    let rc = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    u64::try_from(rc).ok()
}

/// Highest SCHED_FIFO priority (99 on Linux).
pub(crate) fn fifo_max_priority() -> i32 {
    // SAFETY: a pure query with a valid policy constant; no pointers.
    let max = unsafe { libc::sched_get_priority_max(libc::SCHED_FIFO) };
    if max < 1 { 99 } else { max }
}

/// Switches the calling thread to SCHED_FIFO at `priority`.
pub(crate) fn set_fifo_priority(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `pthread_self()` is always a valid handle for the calling thread and `param` is a
    // valid sched_param that outlives the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        // pthread functions return the error number instead of setting errno.
        Err(io::Error::from_raw_os_error(rc))
    }
}

const CPU_SET_CAPACITY: usize = libc::CPU_SETSIZE as usize;

/// Pins the calling thread to one CPU.
pub(crate) fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    if cpu >= CPU_SET_CAPACITY {
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: cpu_set_t is a plain bit array for which all-zero is the valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` is below CPU_SETSIZE (checked above), so the bit is inside `set`.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 means the calling thread; `set` is valid and its exact size is passed.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// CPUs the calling thread may run on (its affinity mask, e.g. as narrowed by `taskset`).
pub(crate) fn allowed_cpus() -> io::Result<Vec<usize>> {
    // SAFETY: all-zero is a valid empty cpu_set_t.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; `set` is valid and its exact size is passed.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: every index is below CPU_SETSIZE and `set` is a valid, initialised cpu_set_t.
    Ok((0..CPU_SET_CAPACITY)
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect())
}

/// Sends `signal` to the single process `pid`.
///
/// `pid` must name one process: 0 and anything that would turn negative as a `pid_t` are
/// refused with EINVAL, because `kill(0, ..)`, `kill(-1, ..)` and `kill(-pgid, ..)` signal
/// whole groups (`kill(-1, SIGSTOP)` would stop every process we may signal).
pub(crate) fn send_signal(pid: u32, signal: i32) -> io::Result<()> {
    let Some(pid) = libc::pid_t::try_from(pid).ok().filter(|&p| p > 0) else {
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    };
    // SAFETY: no pointers; `pid` is a positive pid (one process, checked above).
    let rc = unsafe { libc::kill(pid, signal) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// True if `err` is ESRCH (the process is gone).
pub(crate) fn is_no_such_process(err: &io::Error) -> bool {
    err.raw_os_error() == Some(libc::ESRCH)
}

/// The last termination signal received and not yet taken (0: none).
static PENDING_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// The handler: one atomic store, which is async-signal-safe.
extern "C" fn record_signal(signal: libc::c_int) {
    PENDING_SIGNAL.store(signal, Ordering::SeqCst);
}

/// Catches `signal` with a handler that only records it (see [`take_pending_signal`]).
/// SA_RESTART keeps interrupted system calls going. An `exec`ed child gets the default
/// disposition back (caught signals are reset by `execve`).
pub(crate) fn catch_signal(signal: i32) -> io::Result<()> {
    // SAFETY: all-zero is a valid sigaction (no handler, empty flags); fields are set below.
    let mut action: libc::sigaction = unsafe { std::mem::zeroed() };
    action.sa_sigaction = record_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    action.sa_flags = libc::SA_RESTART;
    // SAFETY: `action.sa_mask` is a valid, exclusively borrowed sigset_t.
    unsafe { libc::sigemptyset(&mut action.sa_mask) };
    // SAFETY: `action` is a valid sigaction that outlives the call; the old action is not
    // wanted, so its pointer is null (allowed by POSIX). The handler is async-signal-safe.
    let rc = unsafe { libc::sigaction(signal, &action, std::ptr::null_mut()) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Takes the last recorded termination signal, if any arrived since the previous call.
pub(crate) fn take_pending_signal() -> Option<i32> {
    match PENDING_SIGNAL.swap(0, Ordering::SeqCst) {
        0 => None,
        signal => Some(signal),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn group_pids_are_refused() {
        for pid in [0, u32::MAX, 1 << 31] {
            let err = send_signal(pid, 0).expect_err("group pid accepted");
            assert_eq!(err.raw_os_error(), Some(libc::EINVAL), "pid {pid}");
        }
        // Signal 0 only checks that the process exists: our own pid does.
        send_signal(std::process::id(), 0).expect("own pid");
    }

    #[test]
    fn sleep_never_wakes_early() {
        let deadline = now_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(now_ns() >= deadline);
    }
}
