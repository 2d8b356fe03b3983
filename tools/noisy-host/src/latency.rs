//! The bare sleep loop and its lateness statistics.
//!
//! Deadline `k` is `start + k * 1e9 / rate_hz` nanoseconds on the monotonic clock, computed
//! from the start every time (no drift). The loop sleeps with `clock_nanosleep(CLOCK_MONOTONIC,
//! TIMER_ABSTIME)` at normal scheduling, with its timer slack lowered to 1 ns as the stations'
//! control loops do (the 50 us default would show up as lateness on every tick). The body is
//! empty. When a wake comes after the next deadline, the loop skips to the first deadline still
//! in the future and counts the skipped ones (`missed_periods`), as the stations' loop does: one
//! 50 ms stall is one late tick of 50 ms, not fifty catch-up ticks.
//!
//! Every tick's lateness (wake minus deadline) is kept and sorted at the end, so the
//! percentiles are exact (nearest rank: the p-th percentile of n values is the
//! `ceil(p/100 * n)`-th smallest).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::spec::MAX_RATE_HZ;
use crate::{LoadError, sys};

/// Lateness of a bare sleep loop: how long after each deadline it woke.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyReport {
    /// Loop rate, in Hz.
    pub rate_hz: u32,
    /// How long the loop ran, in seconds.
    pub duration_s: f64,
    /// Wakes measured.
    pub ticks: u64,
    /// Ticks that woke more than one period after their deadline.
    pub late_ticks: u64,
    /// Deadlines skipped after late ticks (no tick ran for them).
    pub missed_periods: u64,
    /// Median lateness, in microseconds.
    pub p50_us: f64,
    /// 99th-percentile lateness, in microseconds.
    pub p99_us: f64,
    /// 99.9th-percentile lateness, in microseconds.
    pub p99_9_us: f64,
    /// Largest lateness, in microseconds.
    pub max_us: f64,
    /// Mean lateness, in microseconds.
    pub mean_us: f64,
    /// The loop thread's timer slack while it ran, in nanoseconds.
    pub timer_slack_ns: Option<u64>,
}

impl LatencyReport {
    /// One line for people, e.g. `bare 1 kHz sleep loop, 10.0 s: lateness p50 67 us, p99
    /// 1.9 ms, p99.9 4.1 ms, max 8.2 ms; 123 ticks later than a period`.
    #[must_use]
    pub fn one_line(&self) -> String {
        let mut line = format!(
            "bare {} sleep loop, {:.1} s: ",
            format_rate(self.rate_hz),
            self.duration_s
        );
        if self.ticks == 0 {
            line.push_str("no ticks");
            return line;
        }
        line.push_str(&format!(
            "lateness p50 {}, p99 {}, p99.9 {}, max {}; {} {} later than a period",
            format_us(self.p50_us),
            format_us(self.p99_us),
            format_us(self.p99_9_us),
            format_us(self.max_us),
            self.late_ticks,
            if self.late_ticks == 1 {
                "tick"
            } else {
                "ticks"
            },
        ));
        if self.missed_periods > 0 {
            line.push_str(&format!(" ({} periods skipped)", self.missed_periods));
        }
        line
    }
}

/// `1000` -> `1 kHz`, `2500` -> `2.5 kHz`, `500` -> `500 Hz`.
#[must_use]
pub fn format_rate(rate_hz: u32) -> String {
    if rate_hz >= 1_000 {
        format!("{} kHz", f64::from(rate_hz) / 1_000.0)
    } else {
        format!("{rate_hz} Hz")
    }
}

/// Microseconds for people: `67 us`, `1.9 ms`, `250 ms`, `3.2 s`.
#[must_use]
pub fn format_us(us: f64) -> String {
    if us < 1_000.0 {
        format!("{us:.0} us")
    } else if us < 100_000.0 {
        format!("{:.1} ms", us / 1_000.0)
    } else if us < 10_000_000.0 {
        format!("{:.0} ms", us / 1_000.0)
    } else {
        format!("{:.1} s", us / 1_000_000.0)
    }
}

/// Runs the bare loop on the calling thread for `duration` at `rate_hz` (1..=20000) and
/// reports its lateness. Blocks for `duration`.
///
/// ```
/// let report = noisy_host::bare_loop(std::time::Duration::from_millis(20), 1_000).unwrap();
/// assert_eq!(report.ticks + report.missed_periods, 20);
/// ```
pub fn bare_loop(duration: Duration, rate_hz: u32) -> Result<LatencyReport, LoadError> {
    check_rate(rate_hz)?;
    let ticks = deadlines_in(duration, rate_hz);
    // Preallocated for every tick (up to 4 Mi of them, 32 MiB), so the loop never allocates.
    let first = usize::try_from(ticks).unwrap_or(usize::MAX).min(1 << 22);
    let mut samples = Samples::with_capacity(first);
    let counts = run_loop(rate_hz, Some(ticks), &|| false, &mut samples);
    Ok(counts.report(rate_hz, samples))
}

pub(crate) fn check_rate(rate_hz: u32) -> Result<(), LoadError> {
    if (1..=MAX_RATE_HZ).contains(&rate_hz) {
        Ok(())
    } else {
        Err(LoadError::Invalid {
            field: "rate_hz",
            reason: format!("{rate_hz} Hz is not in 1..={MAX_RATE_HZ} Hz"),
        })
    }
}

/// Deadlines in `duration` at `rate_hz`, rounded to the nearest whole one.
fn deadlines_in(duration: Duration, rate_hz: u32) -> u64 {
    let n = (duration.as_nanos() * u128::from(rate_hz) + 500_000_000) / 1_000_000_000;
    u64::try_from(n).unwrap_or(u64::MAX)
}

/// Lateness samples in nanoseconds, in chunks so that a loop of unknown length never moves
/// what it already recorded (a reallocation of megabytes would itself be a late tick).
pub(crate) struct Samples {
    chunks: Vec<Vec<u64>>,
}

/// Samples per chunk after the first: 64 s at 1 kHz, 512 KiB.
const CHUNK: usize = 1 << 16;

impl Samples {
    pub(crate) fn with_capacity(first: usize) -> Self {
        let mut chunks = Vec::with_capacity(256);
        chunks.push(Vec::with_capacity(first.max(1)));
        Self { chunks }
    }

    fn push(&mut self, ns: u64) {
        match self.chunks.last_mut() {
            Some(last) if last.len() < last.capacity() => last.push(ns),
            _ => {
                let mut chunk = Vec::with_capacity(CHUNK);
                chunk.push(ns);
                self.chunks.push(chunk);
            }
        }
    }

    fn into_sorted(self) -> Vec<u64> {
        let mut all = self.chunks.concat();
        all.sort_unstable();
        all
    }
}

/// Exact percentiles of lateness samples, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Percentiles {
    pub(crate) p50: u64,
    pub(crate) p99: u64,
    pub(crate) p99_9: u64,
    pub(crate) max: u64,
    pub(crate) mean: u64,
}

/// Nearest-rank percentiles of `sorted` (ascending); all zero when it is empty. The ranks
/// are computed in integers (`ceil(n * per_mille / 1000)`), so p99.9 of 1000 values is the
/// 999th, not the 1000th through a rounding error.
pub(crate) fn percentiles(sorted: &[u64]) -> Percentiles {
    let n = sorted.len();
    if n == 0 {
        return Percentiles::default();
    }
    let rank = |per_mille: usize| {
        let r = (n * per_mille).div_ceil(1_000).clamp(1, n);
        sorted[r - 1]
    };
    let sum: u128 = sorted.iter().map(|&v| u128::from(v)).sum();
    Percentiles {
        p50: rank(500),
        p99: rank(990),
        p99_9: rank(999),
        max: sorted[n - 1],
        mean: u64::try_from(sum / n as u128).unwrap_or(u64::MAX),
    }
}

/// What one run of the loop counted.
pub(crate) struct LoopCounts {
    ticks: u64,
    late_ticks: u64,
    missed: u64,
    elapsed_ns: u64,
    timer_slack_ns: Option<u64>,
}

impl LoopCounts {
    pub(crate) fn report(&self, rate_hz: u32, samples: Samples) -> LatencyReport {
        let sorted = samples.into_sorted();
        let p = percentiles(&sorted);
        let us = |ns: u64| ns as f64 / 1_000.0;
        LatencyReport {
            rate_hz,
            duration_s: self.elapsed_ns as f64 / 1e9,
            ticks: self.ticks,
            late_ticks: self.late_ticks,
            missed_periods: self.missed,
            p50_us: us(p.p50),
            p99_us: us(p.p99),
            p99_9_us: us(p.p99_9),
            max_us: us(p.max),
            mean_us: us(p.mean),
            timer_slack_ns: self.timer_slack_ns,
        }
    }
}

/// Offset of deadline `k` from the start, in nanoseconds.
fn offset_ns(k: u64, rate_hz: u32) -> u64 {
    let ns = u128::from(k) * 1_000_000_000 / u128::from(rate_hz.max(1));
    u64::try_from(ns).unwrap_or(u64::MAX)
}

/// The bare loop: deadlines 1, 2, ... up to `last` (or until `stop()` after a wake), each
/// wake's lateness into `samples`. `rate_hz` must be >= 1.
pub(crate) fn run_loop(
    rate_hz: u32,
    last: Option<u64>,
    stop: &dyn Fn() -> bool,
    samples: &mut Samples,
) -> LoopCounts {
    // Failing to lower the slack only costs precision (and is reported as the slack in use).
    let _ = sys::set_timer_slack_ns(1);
    let timer_slack_ns = sys::timer_slack_ns();
    let period_ns = offset_ns(1, rate_hz);
    let start = sys::now_ns();
    let last = last.unwrap_or(u64::MAX);
    let (mut ticks, mut late_ticks, mut missed) = (0u64, 0u64, 0u64);
    let mut k: u64 = 1;
    while k <= last {
        let deadline = start.saturating_add(offset_ns(k, rate_hz));
        sys::sleep_until_ns(deadline);
        let wake = sys::now_ns();
        let lateness = wake.saturating_sub(deadline);
        samples.push(lateness);
        ticks += 1;
        if lateness > period_ns {
            late_ticks += 1;
        }
        if stop() {
            break;
        }
        let next = k.saturating_add(1);
        if wake >= start.saturating_add(offset_ns(next, rate_hz)) {
            // First deadline strictly after the wake, but never past the end of the run.
            let elapsed = u128::from(wake - start);
            let first_future = elapsed * u128::from(rate_hz) / 1_000_000_000 + 1;
            let skip_to = u64::try_from(first_future)
                .unwrap_or(u64::MAX)
                .max(next)
                .min(last.saturating_add(1));
            missed += skip_to - next;
            k = skip_to;
        } else {
            k = next;
        }
    }
    LoopCounts {
        ticks,
        late_ticks,
        missed,
        elapsed_ns: sys::now_ns().saturating_sub(start),
        timer_slack_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_exact_on_known_data() {
        // 1..=1000 in a scrambled order.
        let mut v: Vec<u64> = (0..1000u64).map(|i| (i * 7919) % 1000 + 1).collect();
        v.sort_unstable();
        assert_eq!(v, (1..=1000).collect::<Vec<u64>>());
        let p = percentiles(&v);
        assert_eq!((p.p50, p.p99, p.p99_9, p.max), (500, 990, 999, 1000));
        assert_eq!(p.mean, 500); // 500.5 truncated

        let ten: Vec<u64> = (1..=10).collect();
        let p = percentiles(&ten);
        assert_eq!((p.p50, p.p99, p.p99_9, p.max), (5, 10, 10, 10));

        let one = percentiles(&[42]);
        assert_eq!(
            (one.p50, one.p99, one.p99_9, one.max, one.mean),
            (42, 42, 42, 42, 42)
        );
        assert_eq!(percentiles(&[]), Percentiles::default());

        // 100 000 values: p99.9 is the 99 900th.
        let big: Vec<u64> = (1..=100_000).collect();
        let p = percentiles(&big);
        assert_eq!((p.p50, p.p99, p.p99_9), (50_000, 99_000, 99_900));
    }

    #[test]
    fn samples_keep_every_value_across_chunks() {
        let mut s = Samples::with_capacity(3);
        for v in (0..(CHUNK as u64 + 10)).rev() {
            s.push(v);
        }
        let sorted = s.into_sorted();
        assert_eq!(sorted.len(), CHUNK + 10);
        assert!(sorted.windows(2).all(|w| w[0] + 1 == w[1]));
    }

    #[test]
    fn every_deadline_is_a_tick_or_a_skip() {
        let report = bare_loop(Duration::from_millis(50), 1_000).expect("loop");
        assert_eq!(report.ticks + report.missed_periods, 50);
        assert!(report.late_ticks <= report.ticks);
        assert!(report.p50_us <= report.p99_us && report.p99_us <= report.p99_9_us);
        assert!(report.p99_9_us <= report.max_us);
        assert!(report.duration_s > 0.04, "{report:?}");
    }

    #[test]
    fn bad_rates_are_refused() {
        assert!(bare_loop(Duration::from_millis(1), 0).is_err());
        assert!(bare_loop(Duration::from_millis(1), MAX_RATE_HZ + 1).is_err());
    }

    #[test]
    fn formats() {
        assert_eq!(format_rate(1000), "1 kHz");
        assert_eq!(format_rate(2500), "2.5 kHz");
        assert_eq!(format_rate(500), "500 Hz");
        assert_eq!(format_us(67.2), "67 us");
        assert_eq!(format_us(1_900.0), "1.9 ms");
        assert_eq!(format_us(250_000.0), "250 ms");
        assert_eq!(format_us(12_000_000.0), "12.0 s");
    }
}
