//! What the tests conclude from the stations' own reports: a station's state timeline on the
//! monitor's clock, whether a stream the monitor received matches what the station's loop
//! ran, and the slave's HOLD episodes as its states show them.

use anyhow::{Result, bail};
use protocol::{SlaveState, TeleopState};

use crate::transitions;

/// One entry of a summary's `state_transitions`.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The station's loop time (scheduled time since its loop started), s.
    pub t_s: f64,
    /// State left.
    pub from: String,
    /// State entered.
    pub to: String,
    /// Why.
    pub reason: String,
}

/// A station's state-machine history (its summary's `state_transitions`, on its loop clock)
/// placed on the monitor's clock.
///
/// The loop clock is `t_s = deadline index / rate` since the loop started, and every message
/// the station sends is stamped `sent_ns` (UNIX time, same host) on the tick that computed it,
/// so `sent - t_s` is the loop's start plus that tick's lateness. [`Timeline::fit`] matches
/// the transitions with the state changes visible in the station's messages and takes the
/// offset most of them agree on (within 10 ms), the smallest of those (the least late tick):
/// good to a few ms, which the windows the tests use (hundreds of ms) do not notice.
#[derive(Debug, Clone)]
pub struct Timeline {
    /// Which station (for messages).
    pub station: String,
    /// Monitor time = `t_s + offset_s`.
    pub offset_s: f64,
    /// How many transitions agreed on the offset.
    pub matched: usize,
    /// The transitions, in order.
    pub steps: Vec<Step>,
}

impl Timeline {
    /// Fits the timeline of `summary` to `stream`: the station's state and send time (on the
    /// monitor's clock) of each of its messages the monitor received, in arrival order.
    pub fn fit(
        station: &str,
        summary: &serde_json::Value,
        stream: &[(TeleopState, f64)],
    ) -> Result<Self> {
        let steps: Vec<Step> = transitions(summary)
            .into_iter()
            .map(|(from, to, reason, t_s)| Step {
                t_s,
                from,
                to,
                reason,
            })
            .collect();
        let changes: Vec<(&str, &str, f64)> = stream
            .windows(2)
            .filter(|w| w[0].0 != w[1].0)
            .map(|w| (w[0].0.as_str(), w[1].0.as_str(), w[1].1))
            .collect();
        // Candidate offsets: every (transition, visible change) pair with the same states.
        let pairs: Vec<(usize, f64)> = steps
            .iter()
            .enumerate()
            .flat_map(|(i, s)| {
                changes
                    .iter()
                    .filter(move |c| c.0 == s.from && c.1 == s.to)
                    .map(move |c| (i, c.2 - s.t_s))
            })
            .collect();
        let mut candidates: Vec<f64> = pairs.iter().map(|p| p.1).collect();
        candidates.sort_by(f64::total_cmp);
        let support = |c: f64| {
            let mut hit: Vec<usize> = pairs
                .iter()
                .filter(|p| p.1 >= c - 0.002 && p.1 <= c + 0.010)
                .map(|p| p.0)
                .collect();
            hit.dedup();
            hit.len()
        };
        let mut best: Option<(usize, f64)> = None;
        for c in candidates {
            let n = support(c);
            if best.is_none_or(|(m, _)| n > m) {
                best = Some((n, c));
            }
        }
        let Some((matched, offset_s)) = best else {
            bail!(
                "none of the {station}'s {} transitions shows in the {} messages the monitor \
                 received from it",
                steps.len(),
                stream.len()
            );
        };
        Ok(Self {
            station: station.to_owned(),
            offset_s,
            matched,
            steps,
        })
    }

    /// A loop time of the station on the monitor's clock.
    #[must_use]
    pub fn at(&self, t_s: f64) -> f64 {
        t_s + self.offset_s
    }

    /// The station's state at monitor time `t` (DISABLED before its first transition).
    #[must_use]
    pub fn state_at(&self, t: f64) -> &str {
        self.steps
            .iter()
            .rev()
            .find(|s| self.at(s.t_s) <= t)
            .map_or("disabled", |s| s.to.as_str())
    }

    /// Seconds of monitor time in `[a, b]` during which the station's state satisfied `pred`.
    #[must_use]
    pub fn time_in(&self, pred: impl Fn(&str) -> bool, a: f64, b: f64) -> f64 {
        let mut total = 0.0;
        let mut state = "disabled";
        let mut since = f64::NEG_INFINITY;
        for s in &self.steps {
            let t = self.at(s.t_s);
            if pred(state) {
                total += (t.min(b) - since.max(a)).max(0.0);
            }
            state = &s.to;
            since = t;
        }
        if pred(state) {
            total += (b - since.max(a)).max(0.0);
        }
        total
    }

    /// Whether a transition happened within `margin_s` of monitor time `t`.
    #[must_use]
    pub fn near_transition(&self, t: f64, margin_s: f64) -> bool {
        self.steps
            .iter()
            .any(|s| (self.at(s.t_s) - t).abs() <= margin_s)
    }

    /// The transitions whose monitor time lies in `[a, b]`, with their index.
    pub fn steps_in(&self, a: f64, b: f64) -> impl Iterator<Item = (usize, &Step)> {
        self.steps.iter().enumerate().filter(move |(_, s)| {
            let t = self.at(s.t_s);
            t >= a && t <= b
        })
    }
}

fn loop_num(loop_: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = loop_;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or(f64::NAN)
}

/// The fewest ticks a station's loop (its summary's `loop`) can have run in `span_s` seconds:
/// the deadlines in that time (`rate`), less 5 % for the phase lock's schedule shifts and
/// rounding, less every deadline it reports skipped in the whole run (`missed_deadlines`), less
/// its worst lateness (`lateness_us.max`: how far a send stamp can sit from its deadline at
/// either end of the span), less 2 for the ends.
#[must_use]
pub fn ticks_at_least(loop_: &serde_json::Value, span_s: f64) -> f64 {
    let rate = loop_num(loop_, &["rate_hz"]);
    let missed = loop_num(loop_, &["missed_deadlines"]);
    let late_s = loop_num(loop_, &["lateness_us", "max"]) * 1e-6;
    (span_s * rate * 0.95 - missed - late_s * rate - 2.0).max(0.0)
}

/// A stream the monitor received (one message per `per_tick` ticks of the sender's loop),
/// checked against what the sender's loop ran: by its sequence numbers the sender published
/// `published` messages between the first and the last received one, `span_s` apart by its own
/// send stamps, in which its loop ran at least `ticks_min` ticks ([`ticks_at_least`]).
#[derive(Debug, Clone)]
pub struct Delivery {
    /// What the stream is.
    pub name: String,
    /// Messages received.
    pub received: usize,
    /// Messages the sender published over the same span (sequence numbers).
    pub published: u64,
    /// Send-stamp span between the first and the last received message, s.
    pub span_s: f64,
    /// The fewest ticks the sender's loop ran in that span.
    pub ticks_min: f64,
    /// Sender ticks per message.
    pub per_tick: u64,
}

impl Delivery {
    /// Share of the published messages that must arrive: messages are `CongestionControl::Drop`
    /// (a stalled receiver loses some rather than delaying the others), and loopback TCP
    /// buffers more than a noisy host's longest stall, so a healthy run loses none; a run
    /// losing a fifth has a real problem.
    pub const MIN_DELIVERED: f64 = 0.8;

    /// Checks `items` (`(seq, send time)` of each message received in the window, in arrival
    /// order) against the sender's `loop_` summary.
    #[must_use]
    pub fn check(
        name: &str,
        items: &[(u64, f64)],
        loop_: &serde_json::Value,
        per_tick: u64,
    ) -> Self {
        let seq_min = items.iter().map(|i| i.0).min().unwrap_or(0);
        let seq_max = items.iter().map(|i| i.0).max().unwrap_or(0);
        let t_min = items.iter().map(|i| i.1).fold(f64::INFINITY, f64::min);
        let t_max = items.iter().map(|i| i.1).fold(f64::NEG_INFINITY, f64::max);
        let span_s = if items.is_empty() { 0.0 } else { t_max - t_min };
        Self {
            name: name.to_owned(),
            received: items.len(),
            published: if items.is_empty() {
                0
            } else {
                seq_max - seq_min + 1
            },
            span_s,
            ticks_min: ticks_at_least(loop_, span_s),
            per_tick: per_tick.max(1),
        }
    }

    /// Whether the sender published one message per `per_tick` ticks its loop ran, and the
    /// monitor received at least [`Self::MIN_DELIVERED`] of them.
    #[must_use]
    pub fn ok(&self) -> bool {
        self.received > 0
            && self.published as f64 >= self.ticks_min / self.per_tick as f64
            && self.received as f64 >= Self::MIN_DELIVERED * self.published as f64
    }
}

impl std::fmt::Display for Delivery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: received {} of {} published over {:.3} s, in which the sender's loop ran at \
             least {:.0} ticks (1 message per {} ticks; must receive >= {:.0} %)",
            self.name,
            self.received,
            self.published,
            self.span_s,
            self.ticks_min,
            self.per_tick,
            Self::MIN_DELIVERED * 100.0
        )
    }
}

/// One HOLD episode of the slave as its states show it: a run of consecutive received states
/// in HOLD.
#[derive(Debug, Clone)]
pub struct HoldRun {
    /// Receive time of its first HOLD state (monitor clock), s.
    pub first_rx: f64,
    /// Receive time of its last HOLD state, s.
    pub last_rx: f64,
    /// Send time of its first HOLD state (monitor clock), s.
    pub entry_sent: f64,
    /// Send time of its last HOLD state, s.
    pub exit_sent: f64,
    /// The state before the HOLD (`None` if the run is the first state received).
    pub from: Option<TeleopState>,
    /// HOLD states received.
    pub n: usize,
    /// Largest distance of the end-effector from where it was when the HOLD began, m: the
    /// slave's own `hold.drift_m` for this episode (its reference is the position at the start
    /// of the entering tick, which the state of the tick before carries).
    pub drift_m: f64,
    /// Whether the state of the tick before the HOLD was received (otherwise the reference
    /// is the first HOLD state, one tick late: at most one period of motion, ~0.05 mm).
    pub exact_entry: bool,
}

/// The HOLD runs in `states` (arrival order); `sent_s` maps a send stamp to the monitor clock.
#[must_use]
pub fn hold_runs(states: &[(f64, SlaveState)], sent_s: impl Fn(u64) -> f64) -> Vec<HoldRun> {
    let dist = |a: [f64; 2], b: [f64; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut runs = Vec::new();
    let mut i = 0;
    while i < states.len() {
        if states[i].1.state != TeleopState::Hold {
            i += 1;
            continue;
        }
        let start = i;
        while i < states.len() && states[i].1.state == TeleopState::Hold {
            i += 1;
        }
        let run = &states[start..i];
        let prev = start.checked_sub(1).map(|p| &states[p].1);
        let first = &run[0].1;
        let exact_entry = prev.is_some_and(|p| p.seq + 1 == first.seq);
        let reference = match prev {
            Some(p) if exact_entry => p.ee_position_m,
            _ => first.ee_position_m,
        };
        let last = &run[run.len() - 1];
        runs.push(HoldRun {
            first_rx: run[0].0,
            last_rx: last.0,
            entry_sent: sent_s(first.sent_ns),
            exit_sent: sent_s(last.1.sent_ns),
            from: prev.map(|p| p.state),
            n: run.len(),
            drift_m: run
                .iter()
                .map(|(_, s)| dist(s.ee_position_m, reference))
                .fold(0.0, f64::max),
            exact_entry,
        });
    }
    runs
}

/// The slave's mean end-effector speed between its states sent in `[a, b]` (monitor clock;
/// `sent_s` maps a send stamp to it): straight distance from the first to the last over the
/// time between them, m/s. `None` with fewer than two states.
#[must_use]
pub fn slave_speed(
    states: &[(f64, SlaveState)],
    a: f64,
    b: f64,
    sent_s: impl Fn(u64) -> f64,
) -> Option<f64> {
    let mut inside = states
        .iter()
        .map(|(_, s)| (sent_s(s.sent_ns), s.ee_position_m))
        .filter(|(t, _)| *t >= a && *t <= b);
    let first = inside.next()?;
    let last = inside.last()?;
    let d = ((last.1[0] - first.1[0]).powi(2) + (last.1[1] - first.1[1]).powi(2)).sqrt();
    (last.0 > first.0).then(|| d / (last.0 - first.0))
}
