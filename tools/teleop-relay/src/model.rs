//! What happens to one chunk on one direction of the link: pure, seeded, no clock.
//!
//! A chunk is what the relay forwards as a unit: one zenoh batch (a length-prefixed frame of a
//! TCP stream, or one UDP datagram). [`Shaper::admit`] takes the chunk's arrival time (seconds
//! since the relay started) and its length, and says when it leaves or that it is dropped. The
//! order of the stages, as in a real path: loss, then the bottleneck (rate limit and its
//! queue), then the propagation delay with its jitter.
//!
//! - **Jitter** is an offset added to `delay_ms`: `uniform` in `[-J, +J]` (netem's default),
//!   `normal` with standard deviation `J`, or `pareto` (shape `a`, default 3) shifted and scaled
//!   to mean 0 and standard deviation `J` (a heavy right tail; its smallest offset is
//!   `-J * sqrt(a - 2) / sqrt(a)`). A delay below zero is clamped to zero.
//! - **Correlation** (`jitter_correlation`, `loss_correlation`) is that of a Gaussian AR(1)
//!   process `z' = rho z + sqrt(1 - rho^2) e` mapped through the normal CDF to a uniform and
//!   then to the distribution (a Gaussian copula): unlike netem's blending of uniforms it keeps
//!   the distribution and the loss rate exactly what was asked for, and only makes neighbours
//!   alike.
//! - **Random loss** `loss` (probability per chunk) and **burst loss** by the Gilbert-Elliott
//!   model (netem's `gemodel p r 1-h 1-k`: `p` good -> bad, `r` bad -> good, `bad_loss = 1-h`,
//!   `good_loss = 1-k`, per chunk; the loss is decided in the current state, then the state
//!   moves). With `bad_loss = 1` and `good_loss = 0` the loss rate is `p / (p + r)` and bursts
//!   last `1 / r` chunks on average.
//! - **Over a stream (TCP)** nothing is dropped or duplicated (the receiver would lose the
//!   stream's framing): a lost chunk is what TCP makes of it, a head-of-line stall until its
//!   retransmission arrives ([`tcp_loss_recovery_s`]: about 1.25 round trips when data follows
//!   it, Linux's RACK; a tail-loss probe of two round trips plus `rto_ms` when nothing does),
//!   and a chunk never leaves before the one in front of it in its own connection
//!   ([`StreamOrder`]). The shaper only marks the chunk lost; when it leaves is decided once
//!   the relay knows what followed it.
//! - **Over datagrams (UDP)** a lost chunk is dropped, `duplicate` sends a second copy,
//!   `reorder` sends a chunk at once, without the delay, so that it overtakes those in the
//!   delay line (netem's `reorder`; it needs a delay to act), and jitter reorders as it does on
//!   a real path.
//! - **Rate** is a token bucket (`mbit_s`, bucket `burst_kb`) in front of a queue of `queue_kb`:
//!   a datagram that would wait longer than the queue holds is dropped (tail drop); a stream
//!   chunk makes the relay stop reading until it fits (back-pressure, as a full TCP window).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The shape of the jitter around the fixed delay.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Distribution {
    /// Uniform in `[-J, +J]`.
    #[default]
    Uniform,
    /// Normal, standard deviation `J`.
    Normal,
    /// Pareto (heavy right tail), mean 0 and standard deviation `J`.
    Pareto,
}

/// How a lost chunk of a stream (TCP) gets through.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TcpRecovery {
    /// As Linux's TCP does it (RACK-TLP): about 1.25 round trips when data follows, a
    /// tail-loss probe when nothing does ([`tcp_loss_recovery_s`]).
    #[default]
    Rack,
    /// Every loss waits one retransmission timeout (`rto_ms`): a stack without fast
    /// recovery, or a thin stream; the pessimistic bound.
    Rto,
}

/// Burst loss: the Gilbert-Elliott model, parameters as netem's `gemodel p r 1-h 1-k`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GilbertElliott {
    /// Probability of going from the good to the bad state, per chunk.
    pub p: f64,
    /// Probability of going from the bad to the good state, per chunk.
    pub r: f64,
    /// Loss probability in the bad state (netem's `1-h`).
    #[serde(default = "one")]
    pub bad_loss: f64,
    /// Loss probability in the good state (netem's `1-k`).
    #[serde(default)]
    pub good_loss: f64,
}

const fn one() -> f64 {
    1.0
}

impl GilbertElliott {
    /// The long-run loss rate: `(p * bad_loss + r * good_loss) / (p + r)`.
    pub fn loss_rate(&self) -> f64 {
        if self.p + self.r == 0.0 {
            return self.good_loss;
        }
        (self.p * self.bad_loss + self.r * self.good_loss) / (self.p + self.r)
    }
}

/// A rate limit: a token bucket in front of a bounded queue.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rate {
    /// Sustained rate, megabits per second.
    pub mbit_s: f64,
    /// Bucket size: bytes that may pass at once after an idle time, kilobytes (1000 B).
    #[serde(default = "default_burst_kb")]
    pub burst_kb: f64,
    /// The queue behind the bucket, kilobytes: beyond it datagrams are dropped, streams wait.
    #[serde(default = "default_queue_kb")]
    pub queue_kb: f64,
}

const fn default_burst_kb() -> f64 {
    16.0
}
const fn default_queue_kb() -> f64 {
    256.0
}

impl Rate {
    /// No limit (0 Mbit/s), with the default bucket and queue: what `rate=off` sets, and the
    /// base a `rate.<field>=` setting starts from.
    pub const OFF: Rate = Rate {
        mbit_s: 0.0,
        burst_kb: default_burst_kb(),
        queue_kb: default_queue_kb(),
    };

    fn bytes_per_s(&self) -> f64 {
        self.mbit_s * 1e6 / 8.0
    }
}

/// The impairments of one direction. [`Impairment::default`] is a perfect link.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Impairment {
    /// Fixed one-way delay, ms.
    pub delay_ms: f64,
    /// Jitter, ms (its meaning per [`Distribution`]).
    pub jitter_ms: f64,
    /// Shape of the jitter.
    pub jitter_distribution: Distribution,
    /// Correlation of successive jitter offsets, `[0, 1)`.
    pub jitter_correlation: f64,
    /// Shape `a` of the Pareto jitter (> 2, so that it has a standard deviation).
    pub pareto_shape: f64,
    /// Random loss probability per chunk.
    pub loss: f64,
    /// Correlation of successive loss draws, `[0, 1)`.
    pub loss_correlation: f64,
    /// Burst loss, if any.
    pub gilbert_elliott: Option<GilbertElliott>,
    /// Probability of a second copy (datagrams only).
    pub duplicate: f64,
    /// Probability that a chunk skips the delay line (datagrams only).
    pub reorder: f64,
    /// Rate limit, if any.
    pub rate: Option<Rate>,
    /// TCP's minimum retransmission timeout, ms: the first retransmission into a partition,
    /// and what a tail-loss probe waits on top of two round trips (see [`tcp_loss_recovery_s`]).
    pub rto_ms: f64,
    /// How a lost stream chunk is recovered.
    pub tcp_loss_recovery: TcpRecovery,
}

impl Default for Impairment {
    fn default() -> Self {
        Self {
            delay_ms: 0.0,
            jitter_ms: 0.0,
            jitter_distribution: Distribution::Uniform,
            jitter_correlation: 0.0,
            pareto_shape: 3.0,
            loss: 0.0,
            loss_correlation: 0.0,
            gilbert_elliott: None,
            duplicate: 0.0,
            reorder: 0.0,
            rate: None,
            rto_ms: 200.0,
            tcp_loss_recovery: TcpRecovery::Rack,
        }
    }
}

impl Impairment {
    /// The impairment a fraction `f` (0..=1) of the way from `self` to `to`: the numbers that
    /// can change gradually (delay, jitter, loss, duplication, reordering, correlations) are
    /// interpolated, the rest switch to `to`'s at once.
    pub fn lerp(&self, to: &Impairment, f: f64) -> Impairment {
        let f = f.clamp(0.0, 1.0);
        let mix = |a: f64, b: f64| a + (b - a) * f;
        Impairment {
            delay_ms: mix(self.delay_ms, to.delay_ms),
            jitter_ms: mix(self.jitter_ms, to.jitter_ms),
            jitter_correlation: mix(self.jitter_correlation, to.jitter_correlation),
            loss: mix(self.loss, to.loss),
            loss_correlation: mix(self.loss_correlation, to.loss_correlation),
            duplicate: mix(self.duplicate, to.duplicate),
            reorder: mix(self.reorder, to.reorder),
            ..to.clone()
        }
    }
}

/// How the relay carries chunks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Carriage {
    /// A byte stream (TCP): ordered, nothing dropped, loss is a stall.
    Stream,
    /// Datagrams (UDP): each chunk on its own.
    Datagram,
}

/// Why a chunk was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DropReason {
    /// Random loss.
    Loss,
    /// Gilbert-Elliott burst loss.
    Burst,
    /// The rate limiter's queue was full.
    QueueFull,
}

/// What happens to a chunk.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fate {
    /// It leaves at `at_s` (seconds since the relay started), `copies` times (1 or 2).
    Forward {
        /// Departure time, seconds since the relay started.
        at_s: f64,
        /// 2 when duplicated.
        copies: u8,
        /// Streams only: stop reading until this time (the rate limiter's queue is full).
        pause_reader_until_s: Option<f64>,
        /// Streams only: the chunk was lost; `at_s` is when it would have arrived, and it
        /// leaves when TCP's retransmission would ([`tcp_loss_recovery_s`]).
        lost: bool,
    },
    /// It is dropped.
    Drop(DropReason),
}

/// What the shaper did, counted per direction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ShaperCounts {
    /// Chunks that reached the shaper.
    pub chunks: u64,
    /// Their bytes.
    pub bytes: u64,
    /// Dropped by random loss (datagrams).
    pub lost_random: u64,
    /// Dropped by burst loss (datagrams).
    pub lost_burst: u64,
    /// Dropped because the rate limiter's queue was full (datagrams).
    pub dropped_queue_full: u64,
    /// "Lost" on a stream: held until TCP's retransmission would arrive instead.
    pub stalled_by_loss: u64,
    /// Sent without the delay (datagrams).
    pub reordered: u64,
    /// Sent twice (datagrams).
    pub duplicated: u64,
    /// Times the reader was paused by a full rate-limiter queue (streams).
    pub reader_paused: u64,
}

/// The order of one stream (one direction of one TCP connection): a chunk never leaves before
/// the one in front of it. One per connection, not per direction: two connections are two
/// streams, and a stall of one (a partition's back-off) does not hold the other.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StreamOrder {
    last_s: f64,
}

impl StreamOrder {
    /// The departure of a chunk the shaper let go at `at_s`, in order; remembered.
    pub fn place(&mut self, at_s: f64) -> f64 {
        self.last_s = self.last_s.max(at_s);
        self.last_s
    }

    /// Nothing leaves before `t_s` any more (a stall outside the shaper held the line).
    pub fn hold_until(&mut self, t_s: f64) {
        self.last_s = self.last_s.max(t_s);
    }
}

/// The state of one direction: the impairment in force and the random processes behind it
/// (one per direction, shared by every connection: the same path, the same bottleneck).
#[derive(Clone, Debug)]
pub struct Shaper {
    imp: Impairment,
    carriage: Carriage,
    rng: ChaCha8Rng,
    jitter_z: Option<f64>,
    loss_z: Option<f64>,
    ge_bad: bool,
    /// Theoretical arrival time of the token bucket (GCRA), s.
    tat_s: f64,
    counts: ShaperCounts,
}

impl Shaper {
    /// A shaper for one direction; `stream` tells the two directions of one seed apart.
    pub fn new(imp: Impairment, carriage: Carriage, seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Self {
            imp,
            carriage,
            rng,
            jitter_z: None,
            loss_z: None,
            ge_bad: false,
            tat_s: 0.0,
            counts: ShaperCounts::default(),
        }
    }

    /// The impairment in force.
    pub fn impairment(&self) -> &Impairment {
        &self.imp
    }

    /// Changes the impairment; the random processes go on (a change is not a new seed).
    pub fn set_impairment(&mut self, imp: Impairment) {
        if imp.gilbert_elliott.is_none() {
            self.ge_bad = false;
        }
        self.imp = imp;
    }

    /// What the shaper did so far.
    pub fn counts(&self) -> ShaperCounts {
        self.counts
    }

    /// Decides the fate of a chunk of `len` bytes that arrived at `now_s`.
    pub fn admit(&mut self, now_s: f64, len: usize) -> Fate {
        self.counts.chunks += 1;
        self.counts.bytes += len as u64;
        let stream = self.carriage == Carriage::Stream;

        // 1. Loss.
        let lost = if self.lost_randomly() {
            Some(DropReason::Loss)
        } else if self.lost_in_burst() {
            Some(DropReason::Burst)
        } else {
            None
        };
        if let (Some(reason), false) = (lost, stream) {
            match reason {
                DropReason::Burst => self.counts.lost_burst += 1,
                _ => self.counts.lost_random += 1,
            }
            return Fate::Drop(reason);
        }

        // 2. The bottleneck: token bucket (as GCRA) and its queue.
        let mut depart_s = now_s;
        let mut pause_reader_until_s = None;
        if let Some(rate) = self.imp.rate.filter(|r| r.mbit_s > 0.0) {
            let bps = rate.bytes_per_s();
            let increment = len as f64 / bps;
            let tolerance = rate.burst_kb * 1e3 / bps;
            let queue_s = rate.queue_kb * 1e3 / bps;
            depart_s = now_s.max(self.tat_s - tolerance);
            if depart_s - now_s > queue_s {
                if stream {
                    self.counts.reader_paused += 1;
                    pause_reader_until_s = Some(depart_s - queue_s);
                } else {
                    self.counts.dropped_queue_full += 1;
                    return Fate::Drop(DropReason::QueueFull);
                }
            }
            self.tat_s = self.tat_s.max(now_s) + increment;
        }

        // 3. Propagation delay and jitter.
        let mut delay_s = ((self.imp.delay_ms + self.jitter_offset_ms()) / 1e3).max(0.0);
        if !stream && self.imp.reorder > 0.0 && self.rng.random::<f64>() < self.imp.reorder {
            delay_s = 0.0;
            self.counts.reordered += 1;
        }
        let at_s = depart_s + delay_s;
        let lost = stream && lost.is_some();
        if lost {
            self.counts.stalled_by_loss += 1;
        }

        let copies =
            if !stream && self.imp.duplicate > 0.0 && self.rng.random::<f64>() < self.imp.duplicate
            {
                self.counts.duplicated += 1;
                2
            } else {
                1
            };
        Fate::Forward {
            at_s,
            copies,
            pause_reader_until_s,
            lost,
        }
    }

    fn lost_randomly(&mut self) -> bool {
        if self.imp.loss <= 0.0 {
            return false;
        }
        let rho = self.imp.loss_correlation;
        let z = ar1(&mut self.loss_z, rho, &mut self.rng);
        normal_cdf(z) < self.imp.loss
    }

    fn lost_in_burst(&mut self) -> bool {
        let Some(ge) = self.imp.gilbert_elliott else {
            return false;
        };
        let loss_p = if self.ge_bad {
            ge.bad_loss
        } else {
            ge.good_loss
        };
        let lost = self.rng.random::<f64>() < loss_p;
        let move_p = if self.ge_bad { ge.r } else { ge.p };
        if self.rng.random::<f64>() < move_p {
            self.ge_bad = !self.ge_bad;
        }
        lost
    }

    fn jitter_offset_ms(&mut self) -> f64 {
        let j = self.imp.jitter_ms;
        if j <= 0.0 {
            return 0.0;
        }
        let z = ar1(
            &mut self.jitter_z,
            self.imp.jitter_correlation,
            &mut self.rng,
        );
        match self.imp.jitter_distribution {
            Distribution::Normal => j * z,
            Distribution::Uniform => j * (2.0 * normal_cdf(z) - 1.0),
            Distribution::Pareto => {
                let a = self.imp.pareto_shape;
                let u = normal_cdf(z).min(1.0 - 1e-12);
                let x = (1.0 - u).powf(-1.0 / a);
                let mean = a / (a - 1.0);
                let sd = (a / (a - 2.0)).sqrt() / (a - 1.0);
                j * (x - mean) / sd
            }
        }
    }
}

/// One step of a unit-variance Gaussian AR(1) process with correlation `rho`.
/// How TCP got a lost chunk through.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Recovery {
    /// Data sent after it was acknowledged first (selectively), so the sender knew it lost:
    /// Linux's RACK (RFC 8985) retransmits about one round trip and a quarter after the send.
    Fast,
    /// Nothing sent after it got through in time: the sender's tail-loss probe timer fired.
    Probe,
    /// [`TcpRecovery::Rto`]: one retransmission timeout after it would have arrived.
    Timeout,
}

/// When a lost stream chunk reaches the receiver under `mode`: sent at `sent_s`, due at
/// `nominal_s` had it not been lost; the rest as [`tcp_loss_recovery_s`] (`next_delivered_s`
/// is not needed by [`TcpRecovery::Rto`]).
pub fn tcp_loss_release_s(
    mode: TcpRecovery,
    sent_s: f64,
    nominal_s: f64,
    (fwd_s, back_s, rto_s): (f64, f64, f64),
    next_delivered_s: Option<f64>,
) -> (f64, Recovery) {
    match mode {
        TcpRecovery::Rto => (nominal_s + rto_s.max(0.0), Recovery::Timeout),
        TcpRecovery::Rack => tcp_loss_recovery_s(sent_s, fwd_s, back_s, rto_s, next_delivered_s),
    }
}

/// When the retransmission of a lost stream chunk reaches the receiver, as Linux's TCP would
/// deliver it (RACK-TLP, RFC 8985), on the relay's clock:
/// - the chunk was sent (reached the relay) at `sent_s`; `fwd_s` and `back_s` are the two
///   directions' fixed one-way delays, so the round trip is `rtt = fwd_s + back_s`;
/// - **fast**: `next_delivered_s` is when the first chunk sent after it that was not lost
///   reached the receiver. Its selective acknowledgement reaches the sender `back_s` later,
///   and RACK marks the lost chunk lost once `rtt + reo_wnd` has passed since its send
///   (`reo_wnd = rtt / 4`, at least 1 ms: Linux's `min_rtt / 4`, and its timer's granularity);
///   the retransmission then takes `fwd_s`;
/// - **probe**: the tail-loss probe fires `2 rtt + rto_s` after the send (RFC 8985's PTO with
///   one segment in flight, whose worst-case delayed-ACK allowance `rto_s` stands in for) and
///   retransmits it; it too takes `fwd_s`.
///
/// Whichever comes first. The retransmission itself is not lost again (a second loss of the
/// same chunk has the loss rate squared; the model leaves it out).
pub fn tcp_loss_recovery_s(
    sent_s: f64,
    fwd_s: f64,
    back_s: f64,
    rto_s: f64,
    next_delivered_s: Option<f64>,
) -> (f64, Recovery) {
    let rtt = fwd_s.max(0.0) + back_s.max(0.0);
    let probe = sent_s + 2.0 * rtt + rto_s.max(0.0) + fwd_s.max(0.0);
    let fast = next_delivered_s.map(|n1| {
        let reo = (rtt / 4.0).max(1e-3);
        (n1 + back_s.max(0.0)).max(sent_s + rtt + reo) + fwd_s.max(0.0)
    });
    match fast {
        Some(f) if f <= probe => (f, Recovery::Fast),
        _ => (probe, Recovery::Probe),
    }
}

fn ar1(state: &mut Option<f64>, rho: f64, rng: &mut ChaCha8Rng) -> f64 {
    let e = standard_normal(rng);
    let z = match *state {
        Some(prev) if rho > 0.0 => rho * prev + (1.0 - rho * rho).sqrt() * e,
        _ => e,
    };
    *state = Some(z);
    z
}

/// A standard normal draw (Box-Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The standard normal CDF.
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// The complementary error function, fractional error below 1.2e-7 everywhere (the Chebyshev
/// fit of Numerical Recipes' `erfcc`).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(imp: Impairment, carriage: Carriage, n: usize) -> (Shaper, Vec<Fate>) {
        let mut s = Shaper::new(imp, carriage, 7, 0);
        let fates = (0..n).map(|i| s.admit(i as f64 * 1e-3, 100)).collect();
        (s, fates)
    }

    fn delays_ms(fates: &[Fate]) -> Vec<f64> {
        fates
            .iter()
            .enumerate()
            .filter_map(|(i, f)| match f {
                Fate::Forward { at_s, .. } => Some((at_s - i as f64 * 1e-3) * 1e3),
                Fate::Drop(_) => None,
            })
            .collect()
    }

    fn mean_sd(x: &[f64]) -> (f64, f64) {
        let n = x.len() as f64;
        let m = x.iter().sum::<f64>() / n;
        let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
        (m, v.sqrt())
    }

    #[test]
    fn normal_cdf_matches_known_values() {
        assert!((normal_cdf(0.0) - 0.5).abs() < 1e-7);
        assert!((normal_cdf(1.959_964) - 0.975).abs() < 1e-6);
        assert!((normal_cdf(-1.0) - 0.158_655_25).abs() < 1e-6);
    }

    #[test]
    fn a_perfect_link_forwards_at_once() {
        let (_, fates) = run(Impairment::default(), Carriage::Datagram, 1000);
        assert!(delays_ms(&fates).iter().all(|d| *d == 0.0));
    }

    #[test]
    fn the_same_seed_gives_the_same_fates() {
        let imp = Impairment {
            delay_ms: 10.0,
            jitter_ms: 5.0,
            loss: 0.1,
            ..Impairment::default()
        };
        let (_, a) = run(imp.clone(), Carriage::Datagram, 500);
        let (_, b) = run(imp.clone(), Carriage::Datagram, 500);
        assert_eq!(a, b);
        let mut other = Shaper::new(imp, Carriage::Datagram, 8, 0);
        let c: Vec<Fate> = (0..500)
            .map(|i| other.admit(i as f64 * 1e-3, 100))
            .collect();
        assert_ne!(a, c);
    }

    #[test]
    fn jitter_distributions_have_the_stated_quantiles() {
        // Quantiles (not the sample standard deviation: Pareto's with shape 3 has no fourth
        // moment and converges too slowly to test) at 10, 50 and 90 %, J = 4 ms.
        let pareto = |q: f64| {
            let (a, x) = (3.0f64, (1.0 - q).powf(-1.0 / 3.0));
            4.0 * (x - a / (a - 1.0)) / ((a / (a - 2.0)).sqrt() / (a - 1.0))
        };
        let z90 = 1.281_551_6;
        for (dist, expected) in [
            (Distribution::Uniform, [-3.2, 0.0, 3.2]),
            (Distribution::Normal, [-4.0 * z90, 0.0, 4.0 * z90]),
            (
                Distribution::Pareto,
                [pareto(0.1), pareto(0.5), pareto(0.9)],
            ),
        ] {
            let imp = Impairment {
                delay_ms: 50.0,
                jitter_ms: 4.0,
                jitter_distribution: dist,
                ..Impairment::default()
            };
            let (_, fates) = run(imp, Carriage::Datagram, 40_000);
            let mut d = delays_ms(&fates);
            d.sort_by(f64::total_cmp);
            for (q, want) in [0.1, 0.5, 0.9].into_iter().zip(expected) {
                let got = d[(q * d.len() as f64) as usize] - 50.0;
                assert!(
                    (got - want).abs() < 0.12,
                    "{dist:?}: quantile {q}: {got} vs {want}"
                );
            }
            let (m, _) = mean_sd(&d);
            assert!((m - 50.0).abs() < 0.15, "{dist:?}: mean {m}");
        }
    }

    #[test]
    fn correlation_makes_neighbours_alike_and_keeps_the_spread() {
        let imp = Impairment {
            delay_ms: 50.0,
            jitter_ms: 4.0,
            jitter_distribution: Distribution::Normal,
            jitter_correlation: 0.8,
            ..Impairment::default()
        };
        let (_, fates) = run(imp, Carriage::Datagram, 40_000);
        let d = delays_ms(&fates);
        let (m, sd) = mean_sd(&d);
        let lag1 = d.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>()
            / ((d.len() - 1) as f64 * sd * sd);
        assert!((lag1 - 0.8).abs() < 0.03, "lag-1 correlation {lag1}");
        assert!((sd / 4.0 - 1.0).abs() < 0.1, "sd {sd}");
    }

    #[test]
    fn random_loss_has_the_stated_rate() {
        for rho in [0.0, 0.5] {
            let imp = Impairment {
                loss: 0.05,
                loss_correlation: rho,
                ..Impairment::default()
            };
            let (s, _) = run(imp, Carriage::Datagram, 100_000);
            let rate = s.counts().lost_random as f64 / 1e5;
            assert!((rate - 0.05).abs() < 0.004, "rho {rho}: rate {rate}");
        }
    }

    #[test]
    fn gilbert_elliott_bursts_have_the_stated_rate_and_length() {
        let ge = GilbertElliott {
            p: 0.01,
            r: 0.25,
            bad_loss: 1.0,
            good_loss: 0.0,
        };
        let imp = Impairment {
            gilbert_elliott: Some(ge),
            ..Impairment::default()
        };
        let (_, fates) = run(imp, Carriage::Datagram, 200_000);
        let lost: Vec<bool> = fates.iter().map(|f| matches!(f, Fate::Drop(_))).collect();
        let rate = lost.iter().filter(|l| **l).count() as f64 / lost.len() as f64;
        assert!(
            (rate / ge.loss_rate() - 1.0).abs() < 0.1,
            "rate {rate} vs {}",
            ge.loss_rate()
        );
        let mut bursts = Vec::new();
        let mut run_len = 0;
        for l in lost {
            if l {
                run_len += 1;
            } else if run_len > 0 {
                bursts.push(run_len as f64);
                run_len = 0;
            }
        }
        let mean_burst = bursts.iter().sum::<f64>() / bursts.len() as f64;
        assert!((mean_burst - 4.0).abs() < 0.3, "mean burst {mean_burst}");
    }

    #[test]
    fn a_stream_keeps_order_and_marks_loss_instead_of_dropping() {
        let imp = Impairment {
            delay_ms: 20.0,
            jitter_ms: 10.0,
            loss: 0.02,
            ..Impairment::default()
        };
        let (s, fates) = run(imp, Carriage::Stream, 10_000);
        let mut order = StreamOrder::default();
        let mut lost = 0;
        let at: Vec<f64> = fates
            .iter()
            .map(|f| match f {
                Fate::Forward {
                    at_s,
                    copies: 1,
                    lost: l,
                    ..
                } => {
                    lost += usize::from(*l);
                    order.place(*at_s)
                }
                other => panic!("a stream dropped or duplicated a chunk: {other:?}"),
            })
            .collect();
        assert!(at.windows(2).all(|w| w[1] >= w[0]));
        assert_eq!(s.counts().stalled_by_loss, lost as u64);
        // 2 % of 10 000, give or take 4 sigma (14).
        assert!((144..=256).contains(&lost), "{lost} lost");
    }

    #[test]
    fn tcp_recovers_a_loss_with_data_behind_it_in_about_a_round_trip() {
        // 20 ms each way (rtt 40 ms), RTO 200 ms; sent at 1.0 s.
        let r = |next| tcp_loss_recovery_s(1.0, 0.02, 0.02, 0.2, next);
        // The next chunk reached the receiver 2 ms after this one would have (at 1.022 s):
        // its SACK is back at 1.042, but RACK waits for rtt + rtt/4 = 50 ms after the send:
        // retransmitted at 1.050, arriving at 1.070.
        let (t, how) = r(Some(1.022));
        assert_eq!(how, Recovery::Fast);
        assert!((t - 1.070).abs() < 1e-9, "{t}");
        // A later next chunk: its SACK is what starts the retransmission.
        let (t, how) = r(Some(1.100));
        assert_eq!(how, Recovery::Fast);
        assert!((t - (1.100 + 0.02 + 0.02)).abs() < 1e-9, "{t}");
        // Nothing behind it (or too late): the probe, 2 rtt + RTO after the send, + 20 ms.
        let probe = 1.0 + 0.08 + 0.2 + 0.02;
        assert_eq!(r(None), (probe, Recovery::Probe));
        assert_eq!(r(Some(1.5)), (probe, Recovery::Probe));
        // No delay at all: the 1 ms floor of the reorder window, or the next chunk's arrival.
        let z = |next| tcp_loss_recovery_s(2.0, 0.0, 0.0, 0.2, next).0;
        assert!((z(Some(2.0002)) - 2.001).abs() < 1e-9);
        assert!((z(Some(2.004)) - 2.004).abs() < 1e-9);
        assert!((z(None) - 2.2).abs() < 1e-9);
        // The pessimistic model: one RTO after it was due, whatever follows.
        let rto = |next| tcp_loss_release_s(TcpRecovery::Rto, 1.0, 1.021, (0.02, 0.02, 0.2), next);
        for next in [Some(1.022), None] {
            let (t, how) = rto(next);
            assert_eq!(how, Recovery::Timeout);
            assert!((t - 1.221).abs() < 1e-9, "{t}");
        }
        let rack = tcp_loss_release_s(TcpRecovery::Rack, 1.0, 1.02, (0.02, 0.02, 0.2), Some(1.022));
        assert_eq!(rack, r(Some(1.022)));
    }

    #[test]
    fn the_rate_limit_spaces_chunks_and_drops_beyond_its_queue() {
        // 0.8 Mbit/s = 100 kB/s: a 100 B chunk every 1 ms is exactly the rate; 2 per ms is
        // twice it, and the 10 kB queue (100 ms) overflows.
        let imp = Impairment {
            rate: Some(Rate {
                mbit_s: 0.8,
                burst_kb: 1.0,
                queue_kb: 10.0,
            }),
            ..Impairment::default()
        };
        let mut s = Shaper::new(imp, Carriage::Datagram, 1, 0);
        let mut sent = 0;
        let mut last_at = 0.0;
        for i in 0..4000 {
            if let Fate::Forward { at_s, .. } = s.admit(i as f64 * 0.5e-3, 100) {
                sent += 1;
                last_at = at_s;
            }
        }
        // 2 s of offered load at twice the rate: about half goes through (plus burst and queue).
        assert!((1990..=2120).contains(&sent), "sent {sent}");
        assert!(s.counts().dropped_queue_full > 1800);
        assert!(last_at <= 2.0 + 0.1 + 1e-9, "last departure {last_at}");
    }

    #[test]
    fn reordering_and_duplication_apply_to_datagrams() {
        let imp = Impairment {
            delay_ms: 10.0,
            reorder: 0.1,
            duplicate: 0.05,
            ..Impairment::default()
        };
        let (s, fates) = run(imp, Carriage::Datagram, 20_000);
        let c = s.counts();
        assert!((c.reordered as f64 / 2e4 - 0.1).abs() < 0.01);
        assert!((c.duplicated as f64 / 2e4 - 0.05).abs() < 0.008);
        let early = delays_ms(&fates).iter().filter(|d| **d == 0.0).count() as u64;
        assert_eq!(early, c.reordered);
    }

    #[test]
    fn lerp_moves_numbers_and_switches_the_rest() {
        let a = Impairment::default();
        let b = Impairment {
            delay_ms: 150.0,
            jitter_distribution: Distribution::Normal,
            ..Impairment::default()
        };
        let m = a.lerp(&b, 0.5);
        assert_eq!(m.delay_ms, 75.0);
        assert_eq!(m.jitter_distribution, Distribution::Normal);
        assert_eq!(a.lerp(&b, 2.0).delay_ms, 150.0);
    }
}
