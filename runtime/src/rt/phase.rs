//! Phase-locking a fixed-rate loop to the arrival of its input.
//!
//! Two free-running loops at the same rate (a master sending a setpoint every period, a slave
//! applying one every period) keep whatever phase they started with: a setpoint waits anywhere
//! between 0 and one period for the slave's next tick, on average half a period (500 us at
//! 1 kHz) of latency that buys nothing. [`PhaseLock`] turns each setpoint's wait (arrival ->
//! read at the tick) into a small schedule shift for [`RtLoop::run_phased`](super::RtLoop::run_phased)
//! so the wait settles at a chosen target: a margin for the arrival jitter, not a period.
//!
//! The controller is a proportional step on the phase error, wrapped into half a period either
//! way (a setpoint that just missed a tick has waited almost a whole period: its error is a
//! small negative one, not a large positive one), clamped per tick. Pure arithmetic on
//! nanoseconds: no clock, no allocation.
//!
//! ```
//! use station_runtime::rt::PhaseLock;
//!
//! // 1 kHz, aim for setpoints to wait 150 us for the tick.
//! let lock = PhaseLock::new(1_000_000, 150_000).unwrap();
//! // A setpoint waited 650 us: the ticks are 500 us too late, move them earlier.
//! assert!(lock.update(650_000) < 0);
//! // One that waited 100 us: 50 us too early, move later.
//! assert!(lock.update(100_000) > 0);
//! // One that waited 990 us just missed a tick (it arrived 10 us after one): move later.
//! assert!(lock.update(990_000) > 0);
//! ```

/// Why a [`PhaseLock`] could not be made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PhaseLockError {
    /// The period is zero.
    #[error("the loop period must be positive")]
    ZeroPeriod,
    /// The target wait is not below half a period.
    #[error("target wait {target_ns} ns must be below half the period ({period_ns} ns)")]
    TargetTooLong {
        /// The requested target.
        target_ns: u64,
        /// The loop period.
        period_ns: u64,
    },
}

/// Proportional phase controller: see the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseLock {
    period_ns: i64,
    target_ns: i64,
    max_step_ns: i64,
}

impl PhaseLock {
    /// Fraction of the phase error corrected per setpoint: the wait converges with a time
    /// constant of ~1/gain setpoints (20 ms at 1 kHz) and an arrival jitter of J moves the
    /// schedule by ~gain * J per setpoint.
    pub const GAIN: f64 = 0.05;

    /// A controller for a loop of `period_ns` aiming at setpoints waiting `target_wait_ns`
    /// (below half a period) for their tick. Steps are at most 1/50 of a period per setpoint.
    pub fn new(period_ns: u64, target_wait_ns: u64) -> Result<Self, PhaseLockError> {
        if period_ns == 0 {
            return Err(PhaseLockError::ZeroPeriod);
        }
        if target_wait_ns.saturating_mul(2) >= period_ns {
            return Err(PhaseLockError::TargetTooLong {
                target_ns: target_wait_ns,
                period_ns,
            });
        }
        let period = i64::try_from(period_ns).unwrap_or(i64::MAX);
        Ok(Self {
            period_ns: period,
            target_ns: i64::try_from(target_wait_ns).unwrap_or(0),
            max_step_ns: (period / 50).max(1),
        })
    }

    /// The target wait, ns.
    #[must_use]
    pub const fn target_wait_ns(&self) -> u64 {
        self.target_ns.unsigned_abs()
    }

    /// Phase error of a setpoint that waited `wait_ns`, wrapped into (-period/2, period/2]:
    /// positive when the tick comes too long after the arrival.
    #[must_use]
    pub fn error_ns(&self, wait_ns: u64) -> i64 {
        let wait = i64::try_from(wait_ns).unwrap_or(i64::MAX);
        let mut e = (wait - self.target_ns).rem_euclid(self.period_ns);
        if e > self.period_ns / 2 {
            e -= self.period_ns;
        }
        e
    }

    /// The schedule shift to request after a fresh setpoint that waited `wait_ns` (negative:
    /// earlier ticks).
    #[must_use]
    pub fn update(&self, wait_ns: u64) -> i64 {
        let step = -(Self::GAIN * self.error_ns(wait_ns) as f64).round() as i64;
        step.clamp(-self.max_step_ns, self.max_step_ns)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const PERIOD: u64 = 1_000_000;

    /// Simulates arrivals at a fixed phase (plus deterministic jitter) against a loop whose
    /// schedule the lock moves; returns the waits after `n` setpoints.
    fn simulate(initial_offset_ns: i64, jitter_ns: i64, n: usize) -> Vec<u64> {
        let lock = PhaseLock::new(PERIOD, 150_000).unwrap();
        let period = PERIOD as i64;
        // Tick k is at k * period + phase; setpoint k arrives at k * period + jitter.
        let mut phase = initial_offset_ns;
        let mut waits = Vec::new();
        let mut rng: u64 = 0x9E37_79B9_7F4A_7C15;
        for k in 0..n as i64 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let j = if jitter_ns > 0 {
                (rng % (2 * jitter_ns as u64)) as i64 - jitter_ns
            } else {
                0
            };
            let arrival = k * period + j;
            // The first tick at or after the arrival.
            let rel = (arrival - phase).rem_euclid(period);
            let wait = if rel == 0 { 0 } else { period - rel };
            waits.push(wait as u64);
            phase += lock.update(wait as u64);
        }
        waits
    }

    #[test]
    fn converges_to_the_target_from_any_phase() {
        for offset in (0..20).map(|i| i * 50_000 - 7) {
            let waits = simulate(offset, 0, 400);
            let last = *waits.last().unwrap() as i64;
            assert!(
                (last - 150_000).abs() <= 1_000,
                "offset {offset}: final wait {last}"
            );
        }
    }

    #[test]
    fn jitter_keeps_the_median_wait_near_the_target() {
        let waits = simulate(600_000, 40_000, 3_000);
        let mut settled: Vec<u64> = waits[1_000..].to_vec();
        settled.sort_unstable();
        let median = settled[settled.len() / 2] as i64;
        assert!((median - 150_000).abs() < 15_000, "median wait {median}");
        // With +-40 us of jitter and a 150 us target no setpoint misses its tick.
        assert!(*settled.last().unwrap() < 300_000, "{:?}", settled.last());
    }

    #[test]
    fn steps_are_bounded_and_the_error_wraps() {
        let lock = PhaseLock::new(PERIOD, 150_000).unwrap();
        assert_eq!(lock.error_ns(150_000), 0);
        assert_eq!(lock.error_ns(650_000), 500_000);
        assert_eq!(lock.error_ns(651_000), -499_000);
        assert_eq!(lock.error_ns(0), -150_000);
        for w in [0, 100_000, 500_000, 650_000, 999_999, u64::MAX] {
            assert!(lock.update(w).abs() <= PERIOD as i64 / 50, "wait {w}");
        }
    }

    #[test]
    fn bad_parameters_are_typed_errors() {
        assert_eq!(PhaseLock::new(0, 0), Err(PhaseLockError::ZeroPeriod));
        assert!(matches!(
            PhaseLock::new(PERIOD, 500_000),
            Err(PhaseLockError::TargetTooLong { .. })
        ));
        assert_eq!(PhaseLock::new(PERIOD, 0).unwrap().target_wait_ns(), 0);
    }
}
