//! The only place in this crate that calls libc: monotonic clock, absolute sleep, and the
//! real-time knobs (SCHED_FIFO, mlockall, CPU affinity).
//!
//! Every `unsafe` block is a plain FFI call with arguments that are valid for the call's whole
//! duration; each carries a SAFETY comment. On targets other than Linux the functions fall back
//! to `std` (an `Instant`-based clock and `thread::sleep`) and the real-time knobs report
//! "unsupported".
#![allow(unsafe_code)]

use std::io;

/// Sets the calling thread's timer slack (Linux `PR_SET_TIMERSLACK`): the kernel may delay a
/// timed wake-up by up to this much to batch wake-ups; the default is 50 us.
#[cfg(target_os = "linux")]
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

/// Timer slack is a Linux notion; elsewhere this does nothing.
#[cfg(not(target_os = "linux"))]
pub(crate) fn set_timer_slack_ns(_ns: u64) -> io::Result<()> {
    Ok(())
}

/// Monotonic time in nanoseconds (CLOCK_MONOTONIC on Linux).
#[cfg(target_os = "linux")]
pub(crate) fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec for the duration of the call;
    // CLOCK_MONOTONIC always exists on Linux, so the call cannot fail with valid pointers.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    timespec_to_ns(&ts)
}

#[cfg(target_os = "linux")]
fn timespec_to_ns(ts: &libc::timespec) -> u64 {
    let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}

/// Sleeps until the monotonic clock reaches `deadline_ns` (absolute), retrying on EINTR.
/// Returns immediately if the deadline has passed.
#[cfg(target_os = "linux")]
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
        // clock_nanosleep returns the error number directly (not via errno). With an absolute
        // deadline, retrying after a signal is exact. Any other error (EINVAL cannot happen with
        // a normalised timespec) ends the sleep early; the loop then reports the lateness.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Valid SCHED_FIFO priority range `(min, max)` (1..=99 on Linux).
#[cfg(target_os = "linux")]
pub(crate) fn fifo_priority_range() -> (i32, i32) {
    // SAFETY: pure queries with a valid policy constant; no pointers involved.
    let (min, max) = unsafe {
        (
            libc::sched_get_priority_min(libc::SCHED_FIFO),
            libc::sched_get_priority_max(libc::SCHED_FIFO),
        )
    };
    if min < 0 || max < 0 {
        (1, 99)
    } else {
        (min, max)
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority`.
#[cfg(target_os = "linux")]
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

/// Locks all current and future pages of the process in RAM.
#[cfg(target_os = "linux")]
pub(crate) fn lock_all_memory() -> io::Result<()> {
    // SAFETY: no pointers; the flags are valid constants.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Largest CPU index (exclusive) that a `cpu_set_t` can hold.
#[cfg(target_os = "linux")]
pub(crate) const CPU_SET_CAPACITY: usize = libc::CPU_SETSIZE as usize;

/// Pins the calling thread to `cpus` (each index must be `< CPU_SET_CAPACITY`; checked by the
/// caller, and re-checked here so an out-of-range index cannot reach `CPU_SET`).
#[cfg(target_os = "linux")]
pub(crate) fn set_affinity(cpus: &[usize]) -> io::Result<()> {
    // SAFETY: cpu_set_t is a plain bit array for which all-zero is the valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= CPU_SET_CAPACITY {
            return Err(io::Error::from_raw_os_error(libc::EINVAL));
        }
        // SAFETY: `cpu` is below CPU_SETSIZE (checked above), so the bit is inside `set`.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: pid 0 means the calling thread; `set` is valid and its exact size is passed.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// CPUs the calling thread may currently run on.
#[cfg(target_os = "linux")]
pub(crate) fn current_affinity() -> io::Result<Vec<usize>> {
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

// ---------------------------------------------------------------------------------------------
// Portable fallbacks (documented equivalents: `Instant` is monotonic; `thread::sleep` to an
// absolute deadline recomputed on every call, so it does not drift either).

#[cfg(not(target_os = "linux"))]
fn epoch() -> std::time::Instant {
    static EPOCH: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    *EPOCH.get_or_init(std::time::Instant::now)
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn now_ns() -> u64 {
    u64::try_from(epoch().elapsed().as_nanos()).unwrap_or(u64::MAX)
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn sleep_until_ns(deadline_ns: u64) {
    let now = now_ns();
    if deadline_ns > now {
        std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
    }
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn fifo_priority_range() -> (i32, i32) {
    (1, 99)
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn set_fifo_priority(_priority: i32) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn lock_all_memory() -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

#[cfg(not(target_os = "linux"))]
pub(crate) const CPU_SET_CAPACITY: usize = 1024;

#[cfg(not(target_os = "linux"))]
pub(crate) fn set_affinity(_cpus: &[usize]) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn current_affinity() -> io::Result<Vec<usize>> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}
