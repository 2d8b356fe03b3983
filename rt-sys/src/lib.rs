//! The few system calls a real-time loop and a load generator need, behind safe functions: the
//! monotonic clock, a sleep to an absolute deadline, timer slack, SCHED_FIFO priority, `mlockall`
//! and CPU affinity. The station runtime's control loop and the `noisy-host` load tool both use
//! it, so that neither has to carry its own copy of these libc calls (and `noisy-host` does not
//! have to depend on the station runtime, and on zenoh, for them).
//!
//! What it must not do: no policy (which priority, which CPUs, whether a refusal matters is the
//! caller's decision; the functions only report the OS's answer as an [`io::Error`]), no
//! logging, and no allocation in the clock and sleep path ([`now_ns`], [`clock_ns`],
//! [`sleep_until_ns`]), which runs on every cycle of a real-time loop. Its only dependency is
//! `libc`.
//!
//! Every `unsafe` block is a plain FFI call with arguments that are valid for the call's whole
//! duration; each function that has one allows `unsafe_code` for itself only, and each block
//! carries a SAFETY comment. On targets other than Linux the functions fall back to `std` (an
//! `Instant`-based clock and `thread::sleep`) and the real-time knobs report "unsupported"
//! ([`io::ErrorKind::Unsupported`]); [`clock_ns`] exists on Linux only.

use std::io;

/// Sets the calling thread's timer slack (Linux `PR_SET_TIMERSLACK`): the kernel may delay a
/// timed wake-up by up to this much to batch wake-ups; the default is 50 us. 0 is sent as 1
/// (for the kernel, 0 means "back to the default").
///
/// # Errors
/// The OS error if `prctl` refuses.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn set_timer_slack_ns(ns: u64) -> io::Result<()> {
    let ns = libc::c_ulong::try_from(ns.max(1)).unwrap_or(1);
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and no pointers.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, ns, 0, 0, 0) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// The calling thread's timer slack in nanoseconds (Linux `PR_GET_TIMERSLACK`); `None` if the
/// query fails.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
#[must_use]
pub fn timer_slack_ns() -> Option<u64> {
    // SAFETY: PR_GET_TIMERSLACK takes no arguments and returns the slack as the result.
    let rc = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
    u64::try_from(rc).ok()
}

/// The time of `clock` (a `CLOCK_*` id, e.g. `libc::CLOCK_THREAD_CPUTIME_ID`) in nanoseconds,
/// from `clock_gettime`; 0 if the clock does not exist. Linux only.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
#[must_use]
pub fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, exclusively borrowed timespec for the duration of the call; an
    // unknown clock id is reported as EINVAL, never dereferenced.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        return 0;
    }
    timespec_to_ns(&ts)
}

/// Monotonic time in nanoseconds (CLOCK_MONOTONIC on Linux).
#[cfg(target_os = "linux")]
#[must_use]
pub fn now_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux, so this never reads 0 for a failure.
    clock_ns(libc::CLOCK_MONOTONIC)
}

#[cfg(target_os = "linux")]
fn timespec_to_ns(ts: &libc::timespec) -> u64 {
    let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}

/// Sleeps until the monotonic clock ([`now_ns`]) reaches `deadline_ns` (absolute), retrying on
/// EINTR. Returns immediately if the deadline has passed; never returns early otherwise.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn sleep_until_ns(deadline_ns: u64) {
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
        // a normalised timespec) ends the sleep early; the caller then sees it as lateness.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// Valid SCHED_FIFO priority range `(min, max)` (1..=99 on Linux; `(1, 99)` if either query
/// fails).
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
#[must_use]
pub fn fifo_priority_range() -> (i32, i32) {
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

/// Highest SCHED_FIFO priority (99 on Linux; 99 if the query fails or answers below 1).
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
#[must_use]
pub fn fifo_max_priority() -> i32 {
    // SAFETY: a pure query with a valid policy constant; no pointers.
    let max = unsafe { libc::sched_get_priority_max(libc::SCHED_FIFO) };
    if max < 1 { 99 } else { max }
}

/// Switches the calling thread to SCHED_FIFO at `priority`.
///
/// # Errors
/// The OS error from `pthread_setschedparam`: EPERM without root, CAP_SYS_NICE or a sufficient
/// RLIMIT_RTPRIO; EINVAL for a priority outside [`fifo_priority_range`].
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn set_fifo_priority(priority: i32) -> io::Result<()> {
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

/// Locks all current and future pages of the process in RAM (`mlockall`, process-wide).
///
/// # Errors
/// The OS error: EPERM or ENOMEM without root, CAP_IPC_LOCK or a sufficient RLIMIT_MEMLOCK.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn lock_all_memory() -> io::Result<()> {
    // SAFETY: no pointers; the flags are valid constants.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// Largest CPU index (exclusive) that a CPU set can hold (`CPU_SETSIZE` on Linux).
#[cfg(target_os = "linux")]
pub const CPU_SET_CAPACITY: usize = libc::CPU_SETSIZE as usize;

/// Pins the calling thread to `cpus` (`sched_setaffinity`).
///
/// # Errors
/// EINVAL for an index `>= CPU_SET_CAPACITY` (checked before the call, so it never reaches
/// `CPU_SET`); otherwise the OS error, e.g. EINVAL for an empty list or for CPUs that are
/// offline or outside the process's cpuset.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn set_affinity(cpus: &[usize]) -> io::Result<()> {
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

/// Pins the calling thread to the one CPU `cpu` (the same as [`set_affinity`] with `&[cpu]`).
///
/// # Errors
/// As [`set_affinity`].
pub fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    set_affinity(&[cpu])
}

/// CPUs the calling thread may currently run on (its affinity mask, e.g. as narrowed by
/// `taskset` or a container's cpuset), in ascending order.
///
/// # Errors
/// The OS error from `sched_getaffinity`.
#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
pub fn current_affinity() -> io::Result<Vec<usize>> {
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

/// Monotonic time in nanoseconds (since the first call, from `Instant`).
#[cfg(not(target_os = "linux"))]
#[must_use]
pub fn now_ns() -> u64 {
    u64::try_from(epoch().elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Sleeps until [`now_ns`] reaches `deadline_ns` (absolute); returns at once if it has passed.
#[cfg(not(target_os = "linux"))]
pub fn sleep_until_ns(deadline_ns: u64) {
    let now = now_ns();
    if deadline_ns > now {
        std::thread::sleep(std::time::Duration::from_nanos(deadline_ns - now));
    }
}

/// Timer slack is a Linux notion; elsewhere this does nothing.
///
/// # Errors
/// None.
#[cfg(not(target_os = "linux"))]
pub fn set_timer_slack_ns(_ns: u64) -> io::Result<()> {
    Ok(())
}

/// Timer slack is a Linux notion; elsewhere there is none to report.
#[cfg(not(target_os = "linux"))]
#[must_use]
pub fn timer_slack_ns() -> Option<u64> {
    None
}

/// The POSIX range, `(1, 99)`.
#[cfg(not(target_os = "linux"))]
#[must_use]
pub fn fifo_priority_range() -> (i32, i32) {
    (1, 99)
}

/// The POSIX maximum, 99.
#[cfg(not(target_os = "linux"))]
#[must_use]
pub fn fifo_max_priority() -> i32 {
    99
}

/// Unsupported off Linux.
///
/// # Errors
/// Always [`io::ErrorKind::Unsupported`].
#[cfg(not(target_os = "linux"))]
pub fn set_fifo_priority(_priority: i32) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

/// Unsupported off Linux.
///
/// # Errors
/// Always [`io::ErrorKind::Unsupported`].
#[cfg(not(target_os = "linux"))]
pub fn lock_all_memory() -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

/// Largest CPU index (exclusive) a CPU set is taken to hold off Linux.
#[cfg(not(target_os = "linux"))]
pub const CPU_SET_CAPACITY: usize = 1024;

/// Unsupported off Linux.
///
/// # Errors
/// Always [`io::ErrorKind::Unsupported`].
#[cfg(not(target_os = "linux"))]
pub fn set_affinity(_cpus: &[usize]) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

/// Unsupported off Linux.
///
/// # Errors
/// Always [`io::ErrorKind::Unsupported`].
#[cfg(not(target_os = "linux"))]
pub fn current_affinity() -> io::Result<Vec<usize>> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleep_never_wakes_early() {
        let deadline = now_ns() + 2_000_000;
        sleep_until_ns(deadline);
        assert!(now_ns() >= deadline);
    }

    #[test]
    fn a_past_deadline_returns_at_once() {
        let before = now_ns();
        sleep_until_ns(0);
        sleep_until_ns(before.saturating_sub(1_000_000));
        // Generous: only "did not sleep for a long time" is asserted.
        assert!(now_ns() - before < 1_000_000_000);
    }

    #[test]
    fn the_clock_never_goes_back() {
        let mut last = now_ns();
        for _ in 0..1_000 {
            let now = now_ns();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn fifo_range_is_sane() {
        let (min, max) = fifo_priority_range();
        assert!(1 <= min && min < max, "({min}, {max})");
        assert_eq!(fifo_max_priority(), max);
    }

    #[test]
    fn out_of_range_cpus_are_refused_before_the_call() {
        for result in [
            set_affinity(&[0, CPU_SET_CAPACITY]),
            pin_to_cpu(CPU_SET_CAPACITY),
            pin_to_cpu(usize::MAX),
        ] {
            let err = result.expect_err("out-of-range CPU accepted");
            if cfg!(target_os = "linux") {
                assert_eq!(err.raw_os_error(), Some(libc::EINVAL));
            }
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn affinity_round_trips() {
        let cpus = current_affinity().expect("sched_getaffinity");
        assert!(!cpus.is_empty());
        assert!(cpus.windows(2).all(|w| w[0] < w[1]));
        assert!(cpus.iter().all(|&c| c < CPU_SET_CAPACITY));
        // On a helper thread, so the test harness's thread keeps its mask.
        let first = cpus[0];
        let pinned = std::thread::spawn(move || {
            pin_to_cpu(first).expect("pin to an allowed CPU");
            let one = current_affinity().expect("sched_getaffinity");
            set_affinity(&cpus).expect("restore the mask");
            (one, current_affinity().expect("sched_getaffinity") == cpus)
        })
        .join()
        .expect("thread");
        assert_eq!(pinned, (vec![first], true));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn timer_slack_round_trips() {
        std::thread::spawn(|| {
            set_timer_slack_ns(1).expect("PR_SET_TIMERSLACK");
            assert_eq!(timer_slack_ns(), Some(1));
            set_timer_slack_ns(0).expect("0 is sent as 1");
            assert_eq!(timer_slack_ns(), Some(1));
            set_timer_slack_ns(80_000).expect("PR_SET_TIMERSLACK");
            assert_eq!(timer_slack_ns(), Some(80_000));
        })
        .join()
        .expect("thread");
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn other_clocks_read_through_clock_ns() {
        assert!(clock_ns(libc::CLOCK_THREAD_CPUTIME_ID) > 0);
        // An id no kernel has: the failure reads as 0, not as a crash.
        assert_eq!(clock_ns(libc::clockid_t::MAX), 0);
    }
}
