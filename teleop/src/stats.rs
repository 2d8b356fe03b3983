//! Latency statistics for station summaries.
//!
//! [`LatencyHistogram`] wraps an HDR histogram with fixed bounds created up front, so recording a
//! sample never allocates (values beyond the upper bound saturate into the top bucket). It records
//! nanoseconds internally and reports microseconds, so sub-microsecond resolution survives for the
//! short latencies the stations care about. [`MeanMax`] is the matching summary for quantities such
//! as tracking error where a mean is more telling than percentiles.

use std::time::Duration;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Errors from building a statistics helper.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StatsError {
    /// The requested upper bound is too small to be useful.
    #[error("histogram upper bound must be at least 2 ns, got {max_ns} ns")]
    InvalidBound {
        /// The rejected upper bound, in nanoseconds.
        max_ns: u64,
    },
    /// The underlying histogram could not be created.
    #[error("could not create latency histogram: {0:?}")]
    Creation(hdrhistogram::CreationError),
}

/// Percentiles of a latency distribution, in microseconds (the `{p50, p99, max}` of a summary).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// Median, in microseconds.
    pub p50: f64,
    /// 99th percentile, in microseconds.
    pub p99: f64,
    /// Largest recorded value, in microseconds.
    pub max: f64,
}

/// A latency histogram in nanoseconds with fixed bounds: recording never allocates.
///
/// ```
/// use std::time::Duration;
/// use teleop::stats::LatencyHistogram;
///
/// let mut h = LatencyHistogram::new();
/// for us in 1..=100 {
///     h.record(Duration::from_micros(us));
/// }
/// let p = h.percentiles();
/// assert!((p.p50 - 50.0).abs() < 0.1);
/// assert!((p.max - 100.0).abs() < 0.1);
/// assert_eq!(h.count(), 100);
/// ```
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

impl LatencyHistogram {
    /// Default upper bound: 60 s. Larger samples saturate into the top bucket.
    pub const DEFAULT_MAX: Duration = Duration::from_secs(60);
    /// Significant decimal digits kept (3 gives 0.1 % relative resolution).
    pub const SIGNIFICANT_DIGITS: u8 = 3;

    /// A histogram covering 0 ns to [`Self::DEFAULT_MAX`].
    #[must_use]
    pub fn new() -> Self {
        // Constant, valid bounds: no input reaches this, and a unit test covers it.
        #[allow(clippy::expect_used)]
        Self::with_max(Self::DEFAULT_MAX).expect("constant histogram bounds are valid")
    }

    /// A histogram covering 0 ns to `max` (at least 2 ns). Samples above `max` saturate.
    pub fn with_max(max: Duration) -> Result<Self, StatsError> {
        let max_ns = u64::try_from(max.as_nanos()).unwrap_or(u64::MAX / 2);
        if max_ns < 2 {
            return Err(StatsError::InvalidBound { max_ns });
        }
        let mut hist = Histogram::new_with_bounds(1, max_ns, Self::SIGNIFICANT_DIGITS)
            .map_err(StatsError::Creation)?;
        hist.auto(false);
        Ok(Self { hist })
    }

    /// Records one sample. Never allocates.
    pub fn record(&mut self, value: Duration) {
        self.record_ns(u64::try_from(value.as_nanos()).unwrap_or(u64::MAX));
    }

    /// Records one sample given in nanoseconds. Never allocates.
    pub fn record_ns(&mut self, ns: u64) {
        self.hist.saturating_record(ns);
    }

    /// Records one sample given in seconds; negative and non-finite values are clamped to 0 and
    /// to the upper bound respectively (NaN records as 0).
    pub fn record_secs(&mut self, secs: f64) {
        let ns = if secs.is_nan() || secs <= 0.0 {
            0
        } else if secs >= u64::MAX as f64 / 1e9 {
            u64::MAX
        } else {
            (secs * 1e9) as u64
        };
        self.record_ns(ns);
    }

    /// Number of recorded samples.
    #[must_use]
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// Whether nothing was recorded yet.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    /// p50, p99 and max in microseconds; all zero when empty.
    #[must_use]
    pub fn percentiles(&self) -> Percentiles {
        if self.hist.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            p50: ns_to_us(self.hist.value_at_quantile(0.5)),
            p99: ns_to_us(self.hist.value_at_quantile(0.99)),
            max: ns_to_us(self.hist.max()),
        }
    }

    /// Value at `quantile` (0..=1, clamped) in microseconds; 0 when empty.
    #[must_use]
    pub fn quantile_us(&self, quantile: f64) -> f64 {
        if self.hist.is_empty() {
            return 0.0;
        }
        let q = if quantile.is_nan() {
            0.5
        } else {
            quantile.clamp(0.0, 1.0)
        };
        ns_to_us(self.hist.value_at_quantile(q))
    }

    /// Mean in microseconds; 0 when empty.
    #[must_use]
    pub fn mean_us(&self) -> f64 {
        if self.hist.is_empty() {
            0.0
        } else {
            self.hist.mean() / 1e3
        }
    }

    /// Forgets every sample, keeping the allocation.
    pub fn reset(&mut self) {
        self.hist.reset();
    }

    /// Adds every sample of `other` into `self` (samples beyond `self`'s bound saturate).
    pub fn merge(&mut self, other: &LatencyHistogram) {
        if self.hist.add(&other.hist).is_err() {
            // Different bounds: fall back to re-recording each bucket with saturation.
            for v in other.hist.iter_recorded() {
                self.hist
                    .saturating_record_n(v.value_iterated_to(), v.count_at_value());
            }
        }
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

fn ns_to_us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// Mean and maximum of a non-negative quantity (e.g. `tracking_error_m.{mean, max}`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MeanMax {
    /// Arithmetic mean of the samples.
    pub mean: f64,
    /// Largest sample.
    pub max: f64,
}

/// Running mean/max accumulator; constant memory, never allocates. Non-finite samples are
/// counted separately and left out of the mean and max.
///
/// ```
/// use teleop::stats::RunningMeanMax;
///
/// let mut e = RunningMeanMax::new();
/// e.record(1.0);
/// e.record(3.0);
/// e.record(f64::NAN);
/// assert_eq!(e.summary().mean, 2.0);
/// assert_eq!(e.summary().max, 3.0);
/// assert_eq!(e.non_finite(), 1);
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct RunningMeanMax {
    count: u64,
    sum: f64,
    max: f64,
    non_finite: u64,
}

impl RunningMeanMax {
    /// An empty accumulator.
    #[must_use]
    pub const fn new() -> Self {
        Self {
            count: 0,
            sum: 0.0,
            max: 0.0,
            non_finite: 0,
        }
    }

    /// Adds one sample.
    pub fn record(&mut self, value: f64) {
        if !value.is_finite() {
            self.non_finite += 1;
            return;
        }
        if self.count == 0 || value > self.max {
            self.max = value;
        }
        self.count += 1;
        self.sum += value;
    }

    /// Number of finite samples.
    #[must_use]
    pub const fn count(&self) -> u64 {
        self.count
    }

    /// Number of rejected non-finite samples.
    #[must_use]
    pub const fn non_finite(&self) -> u64 {
        self.non_finite
    }

    /// Mean and max; zeros when empty.
    #[must_use]
    pub fn summary(&self) -> MeanMax {
        if self.count == 0 {
            MeanMax::default()
        } else {
            MeanMax {
                mean: self.sum / self.count as f64,
                max: self.max,
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn empty_histogram_reports_zeros() {
        let h = LatencyHistogram::new();
        assert_eq!(h.percentiles(), Percentiles::default());
        assert_eq!(h.mean_us(), 0.0);
        assert!(h.is_empty());
    }

    #[test]
    fn saturates_instead_of_failing() {
        let mut h = LatencyHistogram::with_max(Duration::from_millis(1)).unwrap();
        h.record(Duration::from_secs(10));
        assert_eq!(h.count(), 1);
        assert!(h.percentiles().max <= 1_001.0);
    }

    #[test]
    fn sub_microsecond_resolution() {
        let mut h = LatencyHistogram::new();
        h.record_ns(1_500);
        assert!((h.percentiles().p50 - 1.5).abs() < 0.01);
    }

    #[test]
    fn record_secs_clamps_bad_values() {
        let mut h = LatencyHistogram::new();
        h.record_secs(-1.0);
        h.record_secs(f64::NAN);
        h.record_secs(f64::INFINITY);
        assert_eq!(h.count(), 3);
        assert!(h.percentiles().max >= 59e6);
    }

    #[test]
    fn rejects_tiny_bound() {
        assert!(matches!(
            LatencyHistogram::with_max(Duration::from_nanos(1)),
            Err(StatsError::InvalidBound { .. })
        ));
    }

    #[test]
    fn merge_adds_counts() {
        let mut a = LatencyHistogram::new();
        let mut b = LatencyHistogram::with_max(Duration::from_secs(1)).unwrap();
        a.record(Duration::from_micros(10));
        b.record(Duration::from_micros(20));
        a.merge(&b);
        assert_eq!(a.count(), 2);
        assert!((a.percentiles().max - 20.0).abs() < 0.1);
    }

    #[test]
    fn percentiles_serialize_with_summary_field_names() {
        let p = Percentiles {
            p50: 1.0,
            p99: 2.0,
            max: 3.0,
        };
        let v = serde_json::to_value(p).unwrap();
        assert_eq!(v, serde_json::json!({"p50": 1.0, "p99": 2.0, "max": 3.0}));
    }
}
