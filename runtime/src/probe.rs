//! Latency probes behind the stations' `--latency-samples FILE.csv`: the master's round trips
//! (setpoint sent -> the slave state acknowledging it), the slave's per-setpoint samples and
//! the publisher hand-overs of both, their CSV files, and reading those files back (for
//! `teleop-bench`).
//!
//! Every sample store is preallocated and never grows: a full store drops the new sample. The
//! probes are fed from the zenoh callback and publisher threads, or from the control thread
//! only through a `Vec` it owns with room reserved in advance; the CSV files are written after
//! the run. Nothing here may allocate on the control thread or change the CSV formats (the
//! bench and older result files read them).

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use teleop::stats::{LatencyHistogram, Percentiles};

use crate::outbox::{Frame, Sent};

/// Room for every sample of a run of `duration` s (10 min when unbounded) at `rate_hz`,
/// capped at 4 M; 0 when no samples are wanted (`enabled` false).
#[must_use]
pub fn sample_capacity(enabled: bool, duration: Option<f64>, rate_hz: u32) -> usize {
    if !enabled {
        return 0;
    }
    let secs = duration.unwrap_or(600.0).clamp(0.0, 3600.0) + 2.0;
    ((secs * f64::from(rate_hz)) as usize).min(1 << 22)
}

/// Send times of recent setpoints, by `seq % SLOTS`, for the round-trip measurement
/// (lock-free: stored by the publisher thread, read by the subscriber callback).
pub struct SendTimes {
    seq: Vec<AtomicU64>,
    ns: Vec<AtomicU64>,
}

impl Default for SendTimes {
    fn default() -> Self {
        Self::new()
    }
}

impl SendTimes {
    /// Setpoints remembered.
    pub const SLOTS: usize = 8192;

    /// An empty table.
    #[must_use]
    pub fn new() -> Self {
        Self {
            seq: (0..Self::SLOTS).map(|_| AtomicU64::new(0)).collect(),
            ns: (0..Self::SLOTS).map(|_| AtomicU64::new(0)).collect(),
        }
    }

    fn slot(seq: u64) -> usize {
        (seq % Self::SLOTS as u64) as usize
    }

    /// Notes that setpoint `seq` went out at `t` ns (any clock, the same as [`RoundTrips`]'s).
    pub fn store(&self, seq: u64, t: u64) {
        let i = Self::slot(seq);
        self.ns[i].store(t, Ordering::Relaxed);
        self.seq[i].store(seq, Ordering::Release);
    }

    /// When setpoint `seq` went out, if it is still in the table.
    #[must_use]
    pub fn get(&self, seq: u64) -> Option<u64> {
        let i = Self::slot(seq);
        (self.seq[i].load(Ordering::Acquire) == seq).then(|| self.ns[i].load(Ordering::Relaxed))
    }
}

/// One round trip: setpoint `setpoint_seq` sent -> first state acknowledging it, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoundTripSample {
    /// Sequence number of the setpoint.
    pub setpoint_seq: u64,
    /// Round trip, ns.
    pub rtt_ns: u64,
}

/// The master's round-trip probe: send times, the histogram of the summary and, for
/// `--latency-samples`, the per-setpoint samples (preallocated).
pub struct RoundTrips {
    send_times: SendTimes,
    last_ack: AtomicU64,
    /// The summary's histogram, the samples, and the round trips since the link-traffic
    /// report last took them.
    measured: Measured<RoundTripSample>,
}

/// The round trips of a window (see [`RoundTrips::take_window`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoundTripWindow {
    /// Round trips measured.
    pub samples: u64,
    /// Their median, ns (0 without any).
    pub p50_ns: u64,
    /// Their largest, ns (0 without any).
    pub max_ns: u64,
}

/// The histogram of a summary, a preallocated store of samples (a full store drops) and,
/// optionally, the histogram of a window that its reader takes and resets: one lock for all.
struct Measured<S> {
    inner: Mutex<(LatencyHistogram, Vec<S>, Option<LatencyHistogram>)>,
}

impl<S> Measured<S> {
    fn new(sample_capacity: usize) -> Self {
        Self {
            inner: Mutex::new((
                LatencyHistogram::new(),
                Vec::with_capacity(sample_capacity),
                None,
            )),
        }
    }

    /// The same, with a window histogram ([`Self::take_window`]).
    fn with_window(sample_capacity: usize) -> Self {
        let m = Self::new(sample_capacity);
        if let Ok(mut inner) = m.inner.lock() {
            inner.2 = Some(LatencyHistogram::new());
        }
        m
    }

    fn record(&self, ns: u64, sample: impl FnOnce() -> S) {
        if let Ok(mut m) = self.inner.lock() {
            m.0.record_ns(ns);
            if let Some(w) = &mut m.2 {
                w.record_ns(ns);
            }
            if m.1.len() < m.1.capacity() {
                m.1.push(sample());
            }
        }
    }

    /// The window's (count, percentiles), and a fresh window.
    fn take_window(&self) -> (u64, Percentiles) {
        let Ok(mut m) = self.inner.lock() else {
            return (0, Percentiles::default());
        };
        let Some(w) = &mut m.2 else {
            return (0, Percentiles::default());
        };
        let out = (w.count(), w.percentiles());
        w.reset();
        out
    }

    fn percentiles(&self) -> Percentiles {
        self.inner
            .lock()
            .map(|m| m.0.percentiles())
            .unwrap_or_default()
    }

    fn take(&self) -> Vec<S> {
        self.inner
            .lock()
            .map(|mut m| std::mem::take(&mut m.1))
            .unwrap_or_default()
    }
}

impl RoundTrips {
    /// A probe keeping at most `sample_capacity` samples (0: the histogram only).
    #[must_use]
    pub fn new(sample_capacity: usize) -> Self {
        Self {
            send_times: SendTimes::new(),
            last_ack: AtomicU64::new(0),
            measured: Measured::with_window(sample_capacity),
        }
    }

    /// Setpoint `seq` went out at `t_ns`.
    pub fn sent(&self, seq: u64, t_ns: u64) {
        self.send_times.store(seq, t_ns);
    }

    /// A state acknowledging setpoint `ack` arrived at `now_ns`: a round trip when `ack`
    /// changed and its send time is known.
    pub fn acked(&self, ack: u64, now_ns: u64) {
        if ack == self.last_ack.swap(ack, Ordering::Relaxed) {
            return;
        }
        let Some(t) = self.send_times.get(ack) else {
            return;
        };
        let rtt_ns = now_ns.saturating_sub(t);
        self.measured.record(rtt_ns, || RoundTripSample {
            setpoint_seq: ack,
            rtt_ns,
        });
    }

    /// The round trips since the previous call (the link-traffic report's window), and a
    /// fresh window.
    pub fn take_window(&self) -> RoundTripWindow {
        let (samples, p) = self.measured.take_window();
        if samples == 0 {
            return RoundTripWindow::default();
        }
        RoundTripWindow {
            samples,
            p50_ns: (p.p50 * 1e3) as u64,
            max_ns: ((p.max * 1e3) as u64).max((p.p50 * 1e3) as u64),
        }
    }

    /// Percentiles of the round trips so far, us.
    #[must_use]
    pub fn percentiles(&self) -> Percentiles {
        self.measured.percentiles()
    }

    /// The samples so far (taken: the probe keeps none).
    pub fn take_samples(&self) -> Vec<RoundTripSample> {
        self.measured.take()
    }
}

/// One published message, for `--latency-samples`: queued by the control thread -> `put`
/// returned (`total_ns`), split into the wait for the publisher thread (`wake_ns`: push,
/// wake-up) and the `put` itself (`put_ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandoverSample {
    /// Sequence number of the message.
    pub state_seq: u64,
    /// Queued -> `put` returned, ns.
    pub total_ns: u64,
    /// Queued -> picked up by the publisher thread, ns.
    pub wake_ns: u64,
    /// The `put`, ns.
    pub put_ns: u64,
}

/// The publisher hand-over probe of an outbox (control thread queued a frame -> its `put`
/// returned): the histogram of the summary and, optionally, per-frame samples.
pub struct Handovers {
    measured: Measured<HandoverSample>,
}

impl Handovers {
    /// A probe keeping at most `sample_capacity` samples (0: the histogram only).
    #[must_use]
    pub fn new(sample_capacity: usize) -> Self {
        Self {
            measured: Measured::new(sample_capacity),
        }
    }

    /// Records `frame`, which went out as `sent` (on the publisher thread).
    pub fn record(&self, frame: &Frame, sent: &Sent) {
        let total_ns = sent.done_ns.saturating_sub(frame.queued_ns);
        self.measured.record(total_ns, || HandoverSample {
            state_seq: frame.seq,
            total_ns,
            wake_ns: sent.picked_ns.saturating_sub(frame.queued_ns),
            put_ns: sent.done_ns.saturating_sub(sent.picked_ns),
        });
    }

    /// Percentiles of the hand-overs so far, us.
    #[must_use]
    pub fn percentiles(&self) -> Percentiles {
        self.measured.percentiles()
    }

    /// The samples so far (taken: the probe keeps none).
    pub fn take_samples(&self) -> Vec<HandoverSample> {
        self.measured.take()
    }
}

/// One setpoint the slave applied, for `--latency-samples`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlaveSample {
    /// Sequence number of the setpoint.
    pub setpoint_seq: u64,
    /// Arrival -> read by the tick that applied it, ns.
    pub tick_wait_ns: u64,
    /// Read -> the state it produced handed to the outbox, ns.
    pub processing_ns: u64,
    /// Sequence number of that state (to join its [`HandoverSample`]).
    pub state_seq: u64,
}

/// A row of the slave's CSV as read back: the hand-over fields are `None` when unknown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlaveSampleRow {
    /// Sequence number of the setpoint.
    pub setpoint_seq: u64,
    /// Arrival -> read by the tick, ns.
    pub tick_wait_ns: u64,
    /// Read -> state handed to the outbox, ns.
    pub processing_ns: u64,
    /// Hand-over of that state, ns.
    pub handover_ns: Option<u64>,
    /// Its wake-up part, ns.
    pub handover_wake_ns: Option<u64>,
    /// Its `put` part, ns.
    pub handover_put_ns: Option<u64>,
}

const ROUND_TRIP_HEADER: &str = "setpoint_seq,rtt_ns\n";
const SLAVE_HEADER: &str =
    "setpoint_seq,tick_wait_ns,processing_ns,handover_ns,handover_wake_ns,handover_put_ns\n";

/// Writes the CSV `setpoint_seq,rtt_ns` (the master's `--latency-samples`).
pub fn write_round_trips(path: &Path, samples: &[RoundTripSample]) -> std::io::Result<()> {
    let mut text = String::with_capacity(samples.len() * 20 + 32);
    text.push_str(ROUND_TRIP_HEADER);
    for s in samples {
        let _ = writeln!(text, "{},{}", s.setpoint_seq, s.rtt_ns);
    }
    std::fs::write(path, text)
}

/// Writes the CSV
/// `setpoint_seq,tick_wait_ns,processing_ns,handover_ns,handover_wake_ns,handover_put_ns`
/// (the slave's `--latency-samples`; the hand-over fields empty when unknown).
pub fn write_slave_samples(
    path: &Path,
    samples: &[SlaveSample],
    handover: &[HandoverSample],
) -> std::io::Result<()> {
    let by_state: std::collections::HashMap<u64, &HandoverSample> =
        handover.iter().map(|h| (h.state_seq, h)).collect();
    let mut text = String::with_capacity(samples.len() * 48 + 96);
    text.push_str(SLAVE_HEADER);
    for s in samples {
        let _ = write!(
            text,
            "{},{},{},",
            s.setpoint_seq, s.tick_wait_ns, s.processing_ns
        );
        if let Some(h) = by_state.get(&s.state_seq) {
            let _ = write!(text, "{},{},{}", h.total_ns, h.wake_ns, h.put_ns);
        } else {
            text.push_str(",,");
        }
        text.push('\n');
    }
    std::fs::write(path, text)
}

/// The data rows of a samples CSV, each field parsed (`None`: empty or not a number).
fn read_rows(path: &Path) -> std::io::Result<Vec<Vec<Option<u64>>>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|f| f.parse().ok()).collect())
        .collect())
}

/// Reads a file of [`write_round_trips`] (rows without both numbers are skipped).
pub fn read_round_trips(path: &Path) -> std::io::Result<Vec<RoundTripSample>> {
    Ok(read_rows(path)?
        .into_iter()
        .filter_map(
            |r| match (r.first().copied().flatten(), r.get(1).copied().flatten()) {
                (Some(setpoint_seq), Some(rtt_ns)) => Some(RoundTripSample {
                    setpoint_seq,
                    rtt_ns,
                }),
                _ => None,
            },
        )
        .collect())
}

/// Reads a file of [`write_slave_samples`] (rows without the first three numbers are
/// skipped).
pub fn read_slave_samples(path: &Path) -> std::io::Result<Vec<SlaveSampleRow>> {
    Ok(read_rows(path)?
        .into_iter()
        .filter_map(|r| {
            let g = |i: usize| r.get(i).copied().flatten();
            Some(SlaveSampleRow {
                setpoint_seq: g(0)?,
                tick_wait_ns: g(1)?,
                processing_ns: g(2)?,
                handover_ns: g(3),
                handover_wake_ns: g(4),
                handover_put_ns: g(5),
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_are_measured_once_per_ack_and_read_back() {
        let p = RoundTrips::new(4);
        p.sent(1, 100);
        p.sent(2, 200);
        p.acked(1, 150);
        p.acked(1, 170); // the same ack again: no second sample
        p.acked(2, 260);
        p.acked(3, 300); // never sent
        let samples = p.take_samples();
        assert_eq!(
            samples,
            [
                RoundTripSample {
                    setpoint_seq: 1,
                    rtt_ns: 50
                },
                RoundTripSample {
                    setpoint_seq: 2,
                    rtt_ns: 60
                }
            ]
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rtt.csv");
        write_round_trips(&path, &samples).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "setpoint_seq,rtt_ns\n1,50\n2,60\n"
        );
        assert_eq!(read_round_trips(&path).unwrap(), samples);
    }

    #[test]
    fn slave_samples_join_their_handover_and_read_back() {
        let samples = [
            SlaveSample {
                setpoint_seq: 7,
                tick_wait_ns: 10,
                processing_ns: 20,
                state_seq: 3,
            },
            SlaveSample {
                setpoint_seq: 8,
                tick_wait_ns: 11,
                processing_ns: 21,
                state_seq: 4,
            },
        ];
        let handover = [HandoverSample {
            state_seq: 3,
            total_ns: 30,
            wake_ns: 12,
            put_ns: 18,
        }];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("slave.csv");
        write_slave_samples(&path, &samples, &handover).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "setpoint_seq,tick_wait_ns,processing_ns,handover_ns,handover_wake_ns,handover_put_ns\n\
             7,10,20,30,12,18\n8,11,21,,,\n"
        );
        let rows = read_slave_samples(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].handover_put_ns, Some(18));
        assert_eq!(rows[1].handover_ns, None);
    }

    #[test]
    fn capacity_is_zero_when_off_and_capped() {
        assert_eq!(sample_capacity(false, Some(10.0), 1000), 0);
        assert_eq!(sample_capacity(true, Some(10.0), 1000), 12_000);
        assert_eq!(sample_capacity(true, None, 20_000), 1 << 22);
    }
}
