//! The slave's playout (jitter) buffer: setpoints that arrive irregularly are applied at the
//! pace the master sent them, a bounded, adaptive delay later.
//!
//! A setpoint sent at `sent` is due at `sent + floor + P`, where `floor` is the fastest recent
//! delivery (offset of the two clocks included) and `P` the playout delay; one that arrives
//! later than that (delivery excess above `P`) is due on arrival. The delivery excess comes
//! with each value: it is the receive gate's [`crate::gate::StalenessFilter::excess_ns`], the
//! same measure that decides staleness, so the buffer follows the gate's floor (and its
//! re-baseline after a step of the delay) instead of keeping a second estimate that would lag
//! behind it. Each tick, the newest due setpoint is the one the control core follows; older
//! ones still waiting are superseded, and one older than a setpoint already applied (reordered
//! on the way) is dropped. A value whose sequence number goes back while its send time goes
//! forward comes from a restarted sender (a new master process counts from 0 again): the
//! buffer starts afresh with it (the old sender's values still waiting are dropped), rather
//! than taking every value of the new sender for a reordered one until its count passes
//! the old one's.
//!
//! **The playout delay adapts, within bounds.** Its target is the `quantile` (0.99) of the
//! delivery excess over the last two to four seconds plus `margin_ms`, at most `max_ms` and at
//! most what the HOLD budget leaves (`cap`, see below). While that quantile is within two
//! control periods the target is 0: such gaps are not even coasted (the link rule's rule 2),
//! so a good link on a quiet host gets no added latency at all. It rises at 10 % of real time (30 ms in
//! 0.3 s: the setpoints slow down by a tenth meanwhile) and falls at 1 % (30 ms in 3 s), so
//! the command never jumps.
//!
//! **One design with the link rule.** The link rule watches the released setpoints and counts
//! `P` against its budget: the station HOLDs when the newest released setpoint is
//! `budget - 2 periods - P` old, which is `budget - 2 periods` after the newest *arrival* at
//! most, as without a playout. The caller bounds `P` by `budget - 4 periods` (`cap`), so a
//! budget of 20 ms at 1 kHz leaves at most 16 ms of playout and the budget a jittery link
//! raises (the delivery excess feeds it, [`crate::link`] rule 4) leaves more. The other way
//! round, the adaptive budget stays at least `P + 4 periods` while `P` is up, so that a budget
//! the noise no longer needs comes down with the (slowly falling) delay, not under it. The trade-off,
//! detection time against false HOLDs, is therefore still the budget's alone; the playout turns
//! irregular arrivals into regular commands, at the latency `P`, which the summary reports.
//!
//! Pure code: time in nanoseconds, fixed-size storage, never allocates after construction.

use crate::stats::LatencyHistogram;

/// How the playout delay is chosen.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlayoutSettings {
    /// Largest playout delay, ms (0 turns the buffer off: every setpoint is due on arrival).
    #[serde(default = "PlayoutSettings::default_max_ms")]
    pub max_ms: f64,
    /// Quantile of the delivery excess the delay covers.
    #[serde(default = "PlayoutSettings::default_quantile")]
    pub quantile: f64,
    /// Added to that quantile, ms.
    #[serde(default = "PlayoutSettings::default_margin_ms")]
    pub margin_ms: f64,
}

impl PlayoutSettings {
    const fn default_max_ms() -> f64 {
        40.0
    }
    const fn default_quantile() -> f64 {
        0.99
    }
    const fn default_margin_ms() -> f64 {
        0.5
    }

    /// Checks the values; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.max_ms.is_finite() && (0.0..=500.0).contains(&self.max_ms)) {
            return Err(format!(
                "playout.max_ms = {}: milliseconds in [0, 500]",
                self.max_ms
            ));
        }
        if !(self.quantile > 0.5 && self.quantile < 1.0) {
            return Err(format!("playout.quantile = {}: in (0.5, 1)", self.quantile));
        }
        if !(self.margin_ms.is_finite() && (0.0..=50.0).contains(&self.margin_ms)) {
            return Err(format!(
                "playout.margin_ms = {}: milliseconds in [0, 50]",
                self.margin_ms
            ));
        }
        Ok(())
    }
}

impl Default for PlayoutSettings {
    fn default() -> Self {
        Self {
            max_ms: Self::default_max_ms(),
            quantile: Self::default_quantile(),
            margin_ms: Self::default_margin_ms(),
        }
    }
}

/// Room for setpoints waiting (1 kHz for up to 500 ms, and more).
pub const CAPACITY: usize = 640;
/// Delivery-excess histogram: 0.25 ms bins up to 128 ms (beyond: the last bin).
const BIN_NS: u64 = 250_000;
const BINS: usize = 512;
/// Each of the two excess windows, ns.
const WINDOW_NS: u64 = 2_000_000_000;
/// Excess samples needed before the delay leaves 0.
const MIN_SAMPLES: u32 = 200;

#[derive(Debug, Clone, Copy)]
struct Waiting<T> {
    value: T,
    seq: u64,
    arrival_ns: u64,
    due_ns: u64,
}

/// What the buffer needs to know of a value besides the value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamp {
    /// The sender's sequence number.
    pub seq: u64,
    /// When it was sent, the sender's clock, ns.
    pub sent_ns: u64,
    /// How much longer than the fastest recent delivery it took, ns (the receive gate's).
    pub excess_ns: u64,
}

/// A setpoint the buffer released.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Released<T> {
    /// The newest due value.
    pub value: T,
    /// Its sequence number.
    pub seq: u64,
    /// When it was due (the link rule's arrival time for it), ns.
    pub due_ns: u64,
    /// Values released with it and superseded by it.
    pub superseded: u32,
}

/// What the buffer did (the summary's `playout`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PlayoutStats {
    /// Values released.
    pub released: u64,
    /// Released on arrival: later than the playout delay.
    pub late: u64,
    /// Superseded by a newer value due on the same tick.
    pub superseded: u64,
    /// Dropped: older than a value already released (reordered on the way).
    pub dropped_reordered: u64,
    /// Dropped, the oldest first, because the buffer was full.
    pub overflowed: u64,
    /// Times the sender restarted (its sequence went back, its send time forward).
    pub sender_restarts: u64,
    /// The playout delay at the end, ms.
    pub delay_ms_final: f64,
    /// Its largest value, ms.
    pub delay_ms_max: f64,
}

/// The playout buffer.
#[derive(Debug)]
pub struct Playout<T: Copy> {
    settings: PlayoutSettings,
    waiting: Vec<Waiting<T>>,
    hist: [[u32; BINS]; 2],
    counts: [u32; 2],
    window_start_ns: Option<u64>,
    delay_ns: f64,
    last_tick_ns: Option<u64>,
    last_released_seq: Option<u64>,
    /// The newest value taken so far by send time: (seq, sent_ns).
    newest: Option<(u64, u64)>,
    /// Values sent before this (the previous sender's, after a restart) are dropped.
    epoch_sent_ns: u64,
    engage_ns: f64,
    stats: PlayoutStats,
    /// Arrival to release of each value released, ns: the latency the buffer adds.
    pub held: LatencyHistogram,
}

impl<T: Copy> Playout<T> {
    /// An empty buffer for a control loop of period `period_ns` (allocates its storage now,
    /// never later).
    #[must_use]
    pub fn new(settings: PlayoutSettings, period_ns: u64) -> Self {
        Self {
            settings,
            waiting: Vec::with_capacity(CAPACITY),
            hist: [[0; BINS]; 2],
            counts: [0; 2],
            window_start_ns: None,
            delay_ns: 0.0,
            last_tick_ns: None,
            last_released_seq: None,
            newest: None,
            epoch_sent_ns: 0,
            engage_ns: 2.0 * period_ns as f64,
            stats: PlayoutStats::default(),
            held: LatencyHistogram::new(),
        }
    }

    /// The playout delay in force, s.
    #[must_use]
    pub fn delay_s(&self) -> f64 {
        self.delay_ns * 1e-9
    }

    /// What the buffer did so far.
    #[must_use]
    pub fn stats(&self) -> PlayoutStats {
        PlayoutStats {
            delay_ms_final: self.delay_ns * 1e-6,
            ..self.stats
        }
    }

    /// Values waiting.
    #[must_use]
    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    /// Whether nothing waits.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// Takes a value with sequence number `seq`, sent at `sent_ns` (the sender's clock), that
    /// arrived at `arrival_ns` (this station's monotonic clock), `excess_ns` later than the
    /// fastest recent delivery (the gate's measure, see the module's doc).
    pub fn push(&mut self, value: T, stamp: Stamp, arrival_ns: u64) {
        let Stamp {
            seq,
            sent_ns,
            excess_ns: excess,
        } = stamp;
        self.note_excess(arrival_ns, excess);
        match self.newest {
            Some((s, t)) if seq < s && sent_ns > t => {
                // A restarted sender: its values are the only current ones.
                self.stats.sender_restarts += 1;
                self.waiting.clear();
                self.last_released_seq = None;
                self.newest = Some((seq, sent_ns));
                self.epoch_sent_ns = sent_ns;
            }
            Some((_, t)) if sent_ns <= t => {}
            _ => self.newest = Some((seq, sent_ns)),
        }
        if self.last_released_seq.is_some_and(|last| seq <= last) || sent_ns < self.epoch_sent_ns {
            self.stats.dropped_reordered += 1;
            return;
        }
        let wait = (self.delay_ns as u64).saturating_sub(excess);
        if wait == 0 && self.settings.max_ms > 0.0 && self.delay_ns > 0.0 {
            self.stats.late += 1;
        }
        if self.waiting.len() == CAPACITY {
            // Full (a burst far beyond the playout delay): the oldest is dropped.
            if let Some(w) = self.waiting.first_mut() {
                w.due_ns = 0;
            }
            self.stats.overflowed += 1;
            self.release_due(u64::MAX, true);
        }
        let w = Waiting {
            value,
            seq,
            arrival_ns,
            due_ns: arrival_ns + wait,
        };
        // Keep the sequence order (arrivals are almost always in order already).
        let at = self
            .waiting
            .iter()
            .rposition(|x| x.seq < seq)
            .map_or(0, |i| i + 1);
        if self.waiting.get(at).is_some_and(|x| x.seq == seq) {
            self.stats.dropped_reordered += 1; // a duplicate
            return;
        }
        self.waiting.insert(at, w);
    }

    /// The tick at `now_ns`: adapts the delay (at most `cap_ns`), and returns the newest value
    /// now due, if any.
    pub fn tick(&mut self, now_ns: u64, cap_ns: u64) -> Option<Released<T>> {
        self.adapt(now_ns, cap_ns);
        self.release_due(now_ns, false)
    }

    fn release_due(&mut self, now_ns: u64, only_one: bool) -> Option<Released<T>> {
        // The newest due value; everything before it in sequence order goes with it.
        let newest = self.waiting.iter().rposition(|w| w.due_ns <= now_ns)?;
        let newest = if only_one { 0 } else { newest };
        let w = self.waiting[newest];
        let superseded = newest as u32;
        self.waiting.drain(..=newest);
        self.stats.released += 1;
        self.stats.superseded += u64::from(superseded);
        self.last_released_seq = Some(w.seq);
        self.held
            .record_ns(w.due_ns.max(w.arrival_ns) - w.arrival_ns);
        Some(Released {
            value: w.value,
            seq: w.seq,
            due_ns: w.due_ns.max(w.arrival_ns),
            superseded,
        })
    }

    fn note_excess(&mut self, arrival_ns: u64, excess_ns: u64) {
        match self.window_start_ns {
            Some(start) if arrival_ns.saturating_sub(start) < WINDOW_NS => {}
            _ => {
                self.hist[1] = self.hist[0];
                self.counts[1] = self.counts[0];
                self.hist[0] = [0; BINS];
                self.counts[0] = 0;
                self.window_start_ns = Some(arrival_ns);
            }
        }
        let bin = ((excess_ns / BIN_NS) as usize).min(BINS - 1);
        self.hist[0][bin] += 1;
        self.counts[0] += 1;
    }

    /// The quantile of the excess over both windows, ns (`None` with too few samples).
    fn excess_quantile_ns(&self) -> Option<f64> {
        let n = self.counts[0] + self.counts[1];
        if n < MIN_SAMPLES {
            return None;
        }
        let want = (f64::from(n) * self.settings.quantile).ceil() as u32;
        let mut seen = 0;
        for bin in 0..BINS {
            seen += self.hist[0][bin] + self.hist[1][bin];
            if seen >= want {
                return Some(((bin + 1) as u64 * BIN_NS) as f64);
            }
        }
        Some((BINS as u64 * BIN_NS) as f64)
    }

    fn adapt(&mut self, now_ns: u64, cap_ns: u64) {
        let dt = self
            .last_tick_ns
            .map_or(0.0, |last| now_ns.saturating_sub(last) as f64);
        self.last_tick_ns = Some(now_ns);
        let target = match self.excess_quantile_ns() {
            Some(q) if self.settings.max_ms > 0.0 && q > self.engage_ns => {
                (q + self.settings.margin_ms * 1e6)
                    .min(self.settings.max_ms * 1e6)
                    .min(cap_ns as f64)
            }
            _ => 0.0,
        };
        if target > self.delay_ns {
            self.delay_ns = (self.delay_ns + 0.10 * dt).min(target);
        } else {
            self.delay_ns = (self.delay_ns - 0.01 * dt).max(target);
        }
        self.stats.delay_ms_max = self.stats.delay_ms_max.max(self.delay_ns * 1e-6);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::gate::StalenessFilter;

    const MS: u64 = 1_000_000;

    /// Runs a 1 kHz sender for `secs` whose messages are delayed by `delay_ms(k)`; the tick
    /// at every ms; returns the released seqs with their release times and the buffer.
    fn run(
        secs: u64,
        cap_ms: u64,
        delay_ms: impl Fn(u64) -> f64,
    ) -> (Vec<(u64, u64)>, Playout<u64>) {
        run_with(PlayoutSettings::default(), secs, cap_ms, delay_ms)
    }

    fn run_with(
        settings: PlayoutSettings,
        secs: u64,
        cap_ms: u64,
        delay_ms: impl Fn(u64) -> f64,
    ) -> (Vec<(u64, u64)>, Playout<u64>) {
        let mut p = Playout::new(settings, MS);
        let mut gate = gate();
        let n = secs * 1000;
        let mut arrivals: Vec<(u64, u64)> = (0..n)
            .map(|k| (k * MS + (delay_ms(k) * 1e6) as u64, k))
            .collect();
        arrivals.sort();
        let mut out = Vec::new();
        let mut next = 0;
        for tick in 0..n + 200 {
            let now = tick * MS;
            while next < arrivals.len() && arrivals[next].0 <= now {
                let (at, k) = arrivals[next];
                let sent = 5_000 * MS + k * MS;
                p.push(k, st(k, sent, excess(&mut gate, sent, at)), at);
                next += 1;
            }
            if let Some(r) = p.tick(now, cap_ms * MS) {
                out.push((r.seq, now));
            }
        }
        (out, p)
    }

    fn st(seq: u64, sent_ns: u64, excess_ns: u64) -> Stamp {
        Stamp {
            seq,
            sent_ns,
            excess_ns,
        }
    }

    /// The slave's receive gate, as far as the delivery excess goes.
    fn gate() -> StalenessFilter {
        StalenessFilter::new(Duration::from_secs(3600), Duration::from_secs(1))
    }

    fn excess(gate: &mut StalenessFilter, sent_ns: u64, arrival_ns: u64) -> u64 {
        gate.excess_ns(arrival_ns, sent_ns).max(0) as u64
    }

    /// A deterministic pseudo-random jitter in [0, 1).
    fn noise(k: u64) -> f64 {
        let x = k.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17) ^ 0x5555;
        (x.wrapping_mul(0xBF58_476D_1CE4_E5B9) >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn a_steady_link_gets_no_playout_delay() {
        let (out, p) = run(5, 40, |_| 2.0);
        assert_eq!(p.delay_s(), 0.0);
        assert_eq!(out.len(), 5000);
        // Jitter within two periods is not worth any latency either.
        let (_, p) = run(5, 40, |k| 2.0 + 1.5 * noise(k));
        assert_eq!(p.delay_s(), 0.0);
        assert_eq!(p.stats().delay_ms_max, 0.0);
    }

    #[test]
    fn jitter_is_smoothed_into_a_regular_pace() {
        // Uniform jitter of 0..20 ms: the delay settles near its 99 % quantile and the
        // released setpoints come one per tick again.
        let (out, p) = run(10, 40, |k| 2.0 + 20.0 * noise(k));
        let d = p.delay_s() * 1e3;
        assert!((19.0..=21.5).contains(&d), "delay {d} ms");
        let late: Vec<_> = out.iter().filter(|(seq, _)| *seq >= 5000).collect();
        let gaps = late.windows(2).filter(|w| w[1].1 - w[0].1 > 2 * MS).count();
        assert!(gaps <= 30, "{gaps} gaps over 2 ms in the last 5 s");
        let s = p.stats();
        assert!(s.late < 150, "{} late", s.late);
        // Without the buffer (max 0) the same link leaves many gaps.
        let off = PlayoutSettings {
            max_ms: 0.0,
            ..PlayoutSettings::default()
        };
        let (out, p) = run_with(off, 10, 40, |k| 2.0 + 20.0 * noise(k));
        assert_eq!(p.delay_s(), 0.0);
        let raw: Vec<_> = out.iter().filter(|(seq, _)| *seq >= 5000).collect();
        let raw_gaps = raw.windows(2).filter(|w| w[1].1 - w[0].1 > 2 * MS).count();
        assert!(
            raw_gaps > 10 * gaps.max(10),
            "{raw_gaps} gaps without vs {gaps} with"
        );
    }

    #[test]
    fn a_step_of_the_delay_the_gate_took_adds_no_playout() {
        // 2 ms, then 152 ms from 5 s on: the slave's gate rejects the first 150 ms of the new
        // delay as stale, then takes it as the new normal; from then on the excess it hands on
        // is small again, and so is the playout delay (a second estimate of its own would see
        // 150 ms of excess for seconds and climb to the cap).
        let mut gate = StalenessFilter::new(Duration::from_millis(50), Duration::from_secs(1))
            .rebaselining_after(Duration::from_millis(150));
        let mut p = Playout::new(PlayoutSettings::default(), MS);
        let (mut released, mut rejected) = (0u32, 0u32);
        for k in 0..10_000u64 {
            let delay = if k < 5_000 { 2 } else { 152 };
            let (sent, at) = (7_000 * MS + k * MS, k * MS + delay * MS);
            let e = gate.excess_ns(at, sent);
            if e > 50 * MS as i128 {
                rejected += 1;
            } else {
                p.push(k, st(k, sent, e.max(0) as u64), at);
            }
            if p.tick(at, 16 * MS).is_some() {
                released += 1;
            }
        }
        assert_eq!(gate.rebaselines(), 1);
        assert!((140..=170).contains(&rejected), "{rejected} rejected");
        assert!(released > 9_700, "{released} released");
        assert!(p.stats().delay_ms_max < 1.0, "{:?}", p.stats());
    }

    #[test]
    fn the_delay_respects_the_cap_and_the_maximum() {
        let (_, p) = run(6, 10, |k| 2.0 + 30.0 * noise(k));
        assert!(p.delay_s() * 1e3 <= 10.0 + 1e-9);
        let (_, p) = run(6, 100, |k| 2.0 + 80.0 * noise(k));
        assert!(p.delay_s() * 1e3 <= 40.0 + 1e-9);
        assert!(p.stats().delay_ms_max <= 40.0 + 1e-9);
    }

    #[test]
    fn reordered_and_duplicate_values_never_go_back() {
        let mut p = Playout::new(PlayoutSettings::default(), MS);
        p.push(1, st(1, 0, 0), 10 * MS);
        p.push(3, st(3, 2 * MS, 0), 12 * MS);
        assert_eq!(
            p.tick(12 * MS, 0).map(|r| (r.seq, r.superseded)),
            Some((3, 1))
        );
        p.push(2, st(2, MS, 2 * MS), 13 * MS); // older than one applied
        p.push(4, st(4, 3 * MS, 0), 13 * MS);
        p.push(4, st(4, 3 * MS, 0), 13 * MS); // duplicate
        assert_eq!(p.tick(13 * MS, 0).map(|r| r.seq), Some(4));
        assert_eq!(p.stats().dropped_reordered, 2);
        assert!(p.tick(14 * MS, 0).is_none());
    }

    #[test]
    fn a_restarted_sender_is_followed_at_once() {
        // The first sender counts to 5000 and dies; a new one starts from 0, later in time.
        let mut p = Playout::new(PlayoutSettings::default(), MS);
        for k in 0..5_000u64 {
            p.push(k, st(k, k * MS, 0), k * MS + MS);
            assert_eq!(p.tick(k * MS + MS, 16 * MS).map(|r| r.seq), Some(k));
        }
        let t0 = 7_000 * MS;
        for k in 0..100u64 {
            p.push(10_000 + k, st(k, t0 + k * MS, 0), t0 + k * MS + MS);
            let r = p.tick(t0 + k * MS + MS, 16 * MS);
            assert_eq!(r.map(|r| r.value), Some(10_000 + k), "new sender's {k}");
        }
        assert_eq!(p.stats().sender_restarts, 1);
        assert_eq!(p.stats().dropped_reordered, 0);
        // An old value delivered late (reordered) is still dropped.
        p.push(4_999, st(4_999, 4_999 * MS, 0), t0 + 200 * MS);
        assert!(p.tick(t0 + 200 * MS, 16 * MS).is_none());
        assert_eq!(p.stats().dropped_reordered, 1);
        assert_eq!(p.stats().sender_restarts, 1);
    }

    #[test]
    fn a_full_buffer_releases_its_oldest() {
        let mut p = Playout::new(PlayoutSettings::default(), MS);
        // Force a large delay by hand and fill the buffer.
        p.delay_ns = 400.0 * MS as f64;
        for k in 0..(CAPACITY as u64 + 5) {
            p.push(k, st(k, k * MS, 0), k * MS);
        }
        assert_eq!(p.len(), CAPACITY);
        assert_eq!(p.stats().overflowed, 5);
    }
}
