//! The only place in this crate that calls libc: the CPU-time clocks, `kill` and the
//! termination-signal handlers. The monotonic clock, absolute sleep, timer slack, SCHED_FIFO and
//! CPU affinity come from the shared `rt-sys` crate (the station runtime uses the same ones) and
//! are re-exported here, so the rest of the crate still reaches every system call as `sys::`.
//!
//! Every `unsafe` block is a plain FFI call whose arguments are valid for the call's whole
//! duration; each carries a SAFETY comment. The crate is Linux-only (it reads `/proc` and
//! relies on `sched_setaffinity`), so there are no fallbacks here.
#![allow(unsafe_code)]

use std::io;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

pub(crate) use libc::{SIGCONT, SIGHUP, SIGINT, SIGSTOP, SIGTERM};
pub(crate) use rt_sys::{
    current_affinity as allowed_cpus, fifo_max_priority, now_ns, pin_to_cpu, set_fifo_priority,
    set_timer_slack_ns, sleep_until_ns, timer_slack_ns,
};

/// CPU time the calling thread has consumed, in nanoseconds (CLOCK_THREAD_CPUTIME_ID).
pub(crate) fn thread_cpu_ns() -> u64 {
    rt_sys::clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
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
}
