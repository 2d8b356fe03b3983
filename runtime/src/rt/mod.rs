//! Fixed-rate loop on absolute deadlines for a dedicated control thread.
//!
//! Deadline `k` is `start + k * 1e9 / rate_hz` nanoseconds on the monotonic clock, computed
//! from the start every time, so the loop never drifts (not even by the rounding of the period).
//! The thread sleeps with `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` with its timer
//! slack lowered to 1 ns (`PR_SET_TIMERSLACK`; the 50 us default shows up as lateness). When a cycle ends
//! after the next deadline (an overrun) the loop skips to the first deadline still in the future
//! and counts the overrun and the deadlines skipped; it never runs a burst of catch-up ticks.
//! Lateness (wake time minus deadline) goes into a histogram created before the loop starts, so
//! the loop itself never allocates.
//!
//! ```
//! use std::ops::ControlFlow;
//! use station_runtime::rt::RtLoop;
//!
//! let mut rt = RtLoop::new(1_000).unwrap();
//! let stats = rt.run(|tick| {
//!     if tick.cycle == 9 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
//! });
//! assert_eq!(stats.cycles, 10);
//! assert_eq!(stats.rate_hz, 1_000);
//! ```

mod phase;
mod settings;

use std::io;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};

pub use phase::{PhaseLock, PhaseLockError};
pub(crate) use settings::pin_to_cpus;
pub use settings::{RtSetting, RtSettings, RtWarning, apply_rt_settings, current_cpus};

use teleop::stats::{LatencyHistogram, Percentiles};

/// Errors of the real-time layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RtError {
    /// The loop rate is outside `1..=RtLoop::MAX_RATE_HZ`.
    #[error("loop rate {rate_hz} Hz is outside 1..={max} Hz")]
    InvalidRate {
        /// The rejected rate.
        rate_hz: u32,
        /// The largest accepted rate.
        max: u32,
    },
    /// The SCHED_FIFO priority is outside the range the OS accepts.
    #[error("SCHED_FIFO priority {priority} is outside {min}..={max}")]
    InvalidPriority {
        /// The rejected priority.
        priority: u8,
        /// Lowest valid priority.
        min: i32,
        /// Highest valid priority.
        max: i32,
    },
    /// A CPU index is beyond what a CPU set can represent.
    #[error("CPU index {cpu} is beyond the CPU set capacity {capacity}")]
    InvalidCpu {
        /// The rejected CPU index.
        cpu: usize,
        /// Number of CPUs a set can hold.
        capacity: usize,
    },
    /// An empty CPU list was given for pinning.
    #[error("empty CPU list for pinning")]
    EmptyCpuSet,
    /// The OS refused for lack of privileges.
    #[error("{op} refused: {source}; {hint}")]
    PermissionDenied {
        /// The system call.
        op: &'static str,
        /// How to get the privilege.
        hint: &'static str,
        /// The OS error.
        source: io::Error,
    },
    /// The OS refused for another reason.
    #[error("{op} failed: {source}")]
    Os {
        /// The system call.
        op: &'static str,
        /// The OS error.
        source: io::Error,
    },
    /// Not available on this platform.
    #[error("{op} is not supported on this platform")]
    Unsupported {
        /// The system call.
        op: &'static str,
    },
}

/// A cloneable flag that ends a running [`RtLoop`] from any thread.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// A flag that is not raised.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the loop to stop; it returns before its next tick.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Release);
    }

    /// Whether a stop was requested.
    #[must_use]
    pub fn is_stopped(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }

    /// The underlying atomic, e.g. for a signal handler registration.
    #[must_use]
    pub fn as_atomic(&self) -> &Arc<AtomicBool> {
        &self.0
    }
}

/// What the loop hands to the body on every cycle. Times are on the monotonic clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// Number of ticks executed before this one (0 for the first).
    pub cycle: u64,
    /// Deadline index `k`; exceeds `cycle` once deadlines were skipped after overruns.
    pub index: u64,
    /// Scheduled time of this tick since the loop started, `index / rate_hz`, in seconds.
    pub t_s: f64,
    /// Scheduled time since the previous tick, in seconds (one period, or more after a skip).
    pub dt_s: f64,
    /// Deadline of this tick, monotonic nanoseconds.
    pub deadline_ns: u64,
    /// When the thread actually woke, monotonic nanoseconds.
    pub wake_ns: u64,
    /// `wake_ns - deadline_ns` (0 if the clock reads early).
    pub lateness_ns: u64,
    /// Overruns so far.
    pub overruns: u64,
}

impl Tick {
    /// Lateness as a [`Duration`].
    #[must_use]
    pub const fn lateness(&self) -> Duration {
        Duration::from_nanos(self.lateness_ns)
    }
}

/// Timing statistics of a finished run (the `loop` object of a station summary).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopStats {
    /// Configured rate.
    pub rate_hz: u32,
    /// Ticks executed.
    pub cycles: u64,
    /// Cycles that ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped because of overruns (no tick ran for them).
    pub missed_deadlines: u64,
    /// Wake-up lateness percentiles in microseconds.
    pub lateness_us: Percentiles,
    /// Sum of the schedule shifts applied ([`RtLoop::run_phased`]), ns; 0 for [`RtLoop::run`].
    #[serde(default)]
    pub phase_shift_ns: i64,
}

/// Fixed-rate loop on absolute deadlines; see the [module docs](self).
#[derive(Debug)]
pub struct RtLoop {
    rate_hz: u32,
    stop: StopFlag,
    lateness: LatencyHistogram,
}

impl RtLoop {
    /// Highest accepted rate.
    pub const MAX_RATE_HZ: u32 = 20_000;

    /// A loop at `rate_hz` (1..=[`Self::MAX_RATE_HZ`]). Allocates its lateness histogram here.
    pub fn new(rate_hz: u32) -> Result<Self, RtError> {
        if rate_hz == 0 || rate_hz > Self::MAX_RATE_HZ {
            return Err(RtError::InvalidRate {
                rate_hz,
                max: Self::MAX_RATE_HZ,
            });
        }
        Ok(Self {
            rate_hz,
            stop: StopFlag::new(),
            // Lateness beyond 10 s saturates; that is far past any useful resolution.
            lateness: LatencyHistogram::with_max(Duration::from_secs(10)).unwrap_or_default(),
        })
    }

    /// Uses `stop` (shared with other threads) instead of the loop's own flag.
    #[must_use]
    pub fn with_stop_flag(mut self, stop: StopFlag) -> Self {
        self.stop = stop;
        self
    }

    /// The flag that ends the loop; clone it to other threads.
    #[must_use]
    pub fn stop_flag(&self) -> StopFlag {
        self.stop.clone()
    }

    /// Configured rate.
    #[must_use]
    pub const fn rate_hz(&self) -> u32 {
        self.rate_hz
    }

    /// Nominal period (rounded to the nanosecond; deadlines themselves do not accumulate it).
    #[must_use]
    pub fn period(&self) -> Duration {
        Duration::from_nanos(1_000_000_000 / u64::from(self.rate_hz))
    }

    /// Offset of deadline `k` from the start, in nanoseconds.
    fn offset_ns(&self, k: u64) -> u64 {
        let ns = u128::from(k) * 1_000_000_000 / u128::from(self.rate_hz);
        u64::try_from(ns).unwrap_or(u64::MAX)
    }

    /// First deadline index whose deadline is strictly after `elapsed_ns` since the start.
    fn next_index_after(&self, elapsed_ns: u64) -> u64 {
        let k = u128::from(elapsed_ns) * u128::from(self.rate_hz) / 1_000_000_000;
        u64::try_from(k).unwrap_or(u64::MAX - 1) + 1
    }

    /// Runs `body` once per period until it returns `Break` or the stop flag is raised, and
    /// returns the timing statistics. The first tick runs immediately. The stop flag is checked
    /// after every wake-up, before `body`. The loop itself does not allocate.
    pub fn run<F>(&mut self, mut body: F) -> LoopStats
    where
        F: FnMut(&Tick) -> ControlFlow<()>,
    {
        self.run_phased(|tick, _| body(tick))
    }

    /// [`Self::run`] whose body may also move the schedule: a shift requested through
    /// [`PhaseShift::request`] moves this and every later deadline by that many nanoseconds
    /// (negative: earlier), at most a quarter period per tick, and never so early that the next
    /// deadline is already past (a shift is not an overrun). Used to phase-lock a loop to the
    /// arrival of its input ([`PhaseLock`]).
    pub fn run_phased<F>(&mut self, mut body: F) -> LoopStats
    where
        F: FnMut(&Tick, &mut PhaseShift) -> ControlFlow<()>,
    {
        self.lateness.reset();
        // The default 50 us timer slack would show up as lateness on every tick. Failing to
        // lower it only costs precision, so it is not an error.
        let _ = rt_sys::set_timer_slack_ns(1);
        let period_s = 1.0 / f64::from(self.rate_hz);
        let max_shift_ns = i64::try_from(self.offset_ns(1) / 4).unwrap_or(i64::MAX);
        let mut start = rt_sys::now_ns();
        let mut k: u64 = 0;
        let mut prev_k: Option<u64> = None;
        let mut cycles: u64 = 0;
        let mut overruns: u64 = 0;
        let mut missed: u64 = 0;
        let mut shift = PhaseShift::default();
        let mut total_shift_ns: i64 = 0;
        loop {
            let deadline = start.saturating_add(self.offset_ns(k));
            rt_sys::sleep_until_ns(deadline);
            let wake = rt_sys::now_ns();
            if self.stop.is_stopped() {
                break;
            }
            let lateness_ns = wake.saturating_sub(deadline);
            self.lateness.record_ns(lateness_ns);
            let tick = Tick {
                cycle: cycles,
                index: k,
                t_s: k as f64 * period_s,
                dt_s: prev_k.map_or(period_s, |p| (k - p) as f64 * period_s),
                deadline_ns: deadline,
                wake_ns: wake,
                lateness_ns,
                overruns,
            };
            cycles += 1;
            prev_k = Some(k);
            shift.requested_ns = 0;
            if body(&tick, &mut shift).is_break() {
                break;
            }
            let next = k.saturating_add(1);
            let now = rt_sys::now_ns();
            if now > start.saturating_add(self.offset_ns(next)) {
                overruns += 1;
                let skip_to = self.next_index_after(now.saturating_sub(start)).max(next);
                missed += skip_to - next;
                k = skip_to;
            } else {
                k = next;
                let requested = shift.requested_ns.clamp(-max_shift_ns, max_shift_ns);
                // An earlier schedule may not put the next deadline in the past.
                let next_deadline = start.saturating_add(self.offset_ns(next));
                let earliest = -i64::try_from(next_deadline.saturating_sub(now)).unwrap_or(0);
                let applied = requested.max(earliest);
                start = start.saturating_add_signed(applied);
                total_shift_ns = total_shift_ns.saturating_add(applied);
            }
        }
        LoopStats {
            rate_hz: self.rate_hz,
            cycles,
            overruns,
            missed_deadlines: missed,
            lateness_us: self.lateness.percentiles(),
            phase_shift_ns: total_shift_ns,
        }
    }
}

/// A schedule shift the body of [`RtLoop::run_phased`] may request for the next deadlines.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PhaseShift {
    requested_ns: i64,
}

impl PhaseShift {
    /// Moves the next and all later deadlines by `ns` (negative: earlier); the last request
    /// of a tick wins. Clamped as [`RtLoop::run_phased`] says.
    pub fn request(&mut self, ns: i64) {
        self.requested_ns = ns;
    }
}

/// Current monotonic time in nanoseconds (the clock the loop uses), for stamping data on the
/// control thread without a syscall-heavy `SystemTime`.
#[must_use]
pub fn monotonic_ns() -> u64 {
    rt_sys::now_ns()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn rejects_rates_out_of_range() {
        assert!(matches!(
            RtLoop::new(0),
            Err(RtError::InvalidRate { rate_hz: 0, .. })
        ));
        assert!(matches!(
            RtLoop::new(20_001),
            Err(RtError::InvalidRate {
                rate_hz: 20_001,
                ..
            })
        ));
        assert!(RtLoop::new(1).is_ok());
        assert!(RtLoop::new(20_000).is_ok());
    }

    #[test]
    fn deadlines_do_not_accumulate_period_rounding() {
        // 3 kHz has a non-integer period in ns; deadline 3000 must land on exactly 1 s.
        let rt = RtLoop::new(3_000).unwrap();
        assert_eq!(rt.offset_ns(3_000), 1_000_000_000);
        assert_eq!(rt.offset_ns(1), 333_333);
        assert_eq!(rt.next_index_after(0), 1);
        assert_eq!(rt.next_index_after(333_333), 1);
        assert_eq!(rt.next_index_after(333_334), 2);
    }

    #[test]
    fn runs_at_rate_without_drift() {
        let mut rt = RtLoop::new(1_000).unwrap();
        let mut first = 0;
        let mut last = (0, 0);
        let stats = rt.run(|t| {
            if t.cycle == 0 {
                first = t.deadline_ns;
                assert_eq!(t.index, 0);
            }
            last = (t.index, t.deadline_ns);
            assert!(t.wake_ns >= t.deadline_ns);
            if t.index >= 200 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        // Deadlines are exactly k ms after the start whatever the lateness was (under load an
        // overrun may skip past index 200: the last tick's index says where it landed).
        assert!(last.0 >= 200, "{last:?}");
        assert_eq!(last.1 - first, last.0 * 1_000_000);
        // Under load some deadlines may be skipped, never more ticks than deadlines.
        assert!(stats.cycles >= 20 && stats.cycles <= 201, "{stats:?}");
        assert!(stats.lateness_us.max >= stats.lateness_us.p50);
    }

    #[test]
    fn requested_shifts_move_the_deadlines_and_are_not_overruns() {
        // 1 kHz; ticks 2..6 ask for +100 us each, ticks 8..12 for -100 us each (within the
        // quarter-period clamp), tick 14 for -10 ms (clamped to -250 us). What a stall of the
        // test machine changes is defined too, and checked: after an overrun no shift is
        // applied (the next deadlines are whole periods on), and a late tick may have its
        // negative shift limited so that the next deadline is not in the past (such a tick,
        // over 0.7 ms late, is left out of the exact check). Whatever the host did, the
        // shifts applied sum to `phase_shift_ns`. The runs repeat (up to 200 x 20 ms) until
        // each kind of shift (none, +, -, clamped) was seen on a tick on time: one good tick
        // of each, not a whole quiet run, so a noisy host passes too.
        const P: i64 = 1_000_000;
        let want = |cycle: u64| match cycle {
            2..6 => 100_000,
            8..12 => -100_000,
            14 => -250_000,
            _ => 0,
        };
        let kind = |s: i64| match s {
            0 => 0,
            100_000 => 1,
            -100_000 => 2,
            _ => 3,
        };
        let mut seen = [false; 4];
        for _ in 0..200 {
            let mut rt = RtLoop::new(1_000).unwrap();
            let mut ticks = Vec::with_capacity(32);
            let stats = rt.run_phased(|t, shift| {
                ticks.push(*t);
                match t.cycle {
                    2..6 => shift.request(100_000),
                    8..12 => shift.request(-100_000),
                    14 => shift.request(-10_000_000),
                    19 => return ControlFlow::Break(()),
                    _ => {}
                }
                ControlFlow::Continue(())
            });
            assert_eq!(stats.cycles, 20);
            let mut applied = 0;
            for w in ticks.windows(2) {
                let (a, b) = (w[0], w[1]);
                let periods = i64::try_from(b.index - a.index).unwrap();
                let shift = b.deadline_ns as i64 - a.deadline_ns as i64 - periods * P;
                applied += shift;
                if b.overruns > a.overruns {
                    assert_eq!(shift, 0, "a shift applied after an overrun: {a:?} -> {b:?}");
                } else if a.lateness_ns <= 700_000 {
                    assert_eq!(periods, 1, "{a:?} -> {b:?}");
                    assert_eq!(shift, want(a.cycle), "cycle {}: {a:?} -> {b:?}", a.cycle);
                    seen[kind(shift)] = true;
                } else {
                    // Late: the shift may be limited, never beyond what was asked.
                    let asked = want(a.cycle);
                    assert!(
                        if asked < 0 {
                            (asked..=0).contains(&shift)
                        } else {
                            shift == asked
                        },
                        "cycle {}: {shift} for {asked}",
                        a.cycle
                    );
                }
            }
            assert_eq!(stats.phase_shift_ns, applied);
            if seen.iter().all(|s| *s) {
                return;
            }
        }
        panic!("in 200 runs of 20 ms, not every kind of shift came on a tick on time: {seen:?}");
    }

    #[test]
    fn overrun_skips_to_next_future_deadline_and_counts() {
        let mut rt = RtLoop::new(1_000).unwrap();
        let mut ticks = Vec::with_capacity(16);
        let stats = rt.run(|t| {
            ticks.push(*t);
            if t.cycle == 2 {
                // Take 5.5 periods.
                std::thread::sleep(Duration::from_micros(5_500));
            }
            if t.cycle == 4 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        assert_eq!(stats.cycles, 5);
        assert!(stats.overruns >= 1);
        assert!(stats.missed_deadlines >= 5, "{stats:?}");
        let after = ticks[3];
        assert!(after.index >= ticks[2].index + 6, "{:?}", ticks);
        assert!((after.dt_s - (after.index - ticks[2].index) as f64 * 1e-3).abs() < 1e-12);
        // After a skip the tick is not a catch-up burst: it waits for a future deadline.
        assert!(after.deadline_ns > ticks[2].wake_ns + 5_000_000);
    }

    #[test]
    fn stop_flag_ends_the_loop_from_another_thread() {
        let mut rt = RtLoop::new(2_000).unwrap();
        let stop = rt.stop_flag();
        let stopper = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            stop.stop();
        });
        let stats = rt.run(|_| ControlFlow::Continue(()));
        stopper.join().unwrap();
        assert!(stats.cycles >= 1, "{stats:?}");
    }

    #[test]
    fn loop_stats_serialize_with_summary_names() {
        let s = LoopStats {
            rate_hz: 1000,
            cycles: 5,
            overruns: 1,
            missed_deadlines: 2,
            lateness_us: Percentiles::default(),
            phase_shift_ns: 0,
        };
        let v = serde_json::to_value(s).unwrap();
        for key in ["rate_hz", "cycles", "overruns", "lateness_us"] {
            assert!(v.get(key).is_some(), "{key}");
        }
        assert!(v["lateness_us"].get("p99").is_some());
    }
}
