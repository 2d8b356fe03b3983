//! The link rule: how a station tells a brief gap in its peer's messages from a lost link.
//!
//! A non-real-time host (a laptop, a cloud VM, a container) stalls a process for a few to a few
//! tens of milliseconds now and then. A station that HOLDs whenever its peer's messages are
//! 20 ms late then flaps between ENABLED and HOLD, re-ALIGNs each time and logs each time,
//! although nothing was wrong with the link. A station that simply waits longer detects a real
//! outage late. The rule below does both jobs; both stations apply it to every link they watch
//! (the slave to the setpoints, the master to the slave states and to an external device),
//! through one [`LinkMonitor`] per link, called once per control tick.
//!
//! 1. **Own blind time is not evidence.** The age of the newest valid message is measured on
//!    this station's monotonic clock, minus the time this station's own control loop was
//!    stalled since that message (every interval between two ticks longer than two periods
//!    counts beyond one period): while the station itself was not running it could not have
//!    seen a message, so that time says nothing about the link.
//! 2. **Coast.** Once the newest valid message is older than two periods, the link is
//!    *coasting*: the station keeps the last valid command and never extrapolates it (the
//!    slave holds the last valid setpoint with zero velocity feed-forward). No state change and
//!    no log line; the gap is counted ([`LinkRuleStats::gaps_coasted`]).
//! 3. **HOLD at the budget.** When the age reaches the budget minus two periods, the link is
//!    stale: HOLD, as always, and the way back is through ALIGNING. A detection therefore lands
//!    within the budget plus this station's own stall at that moment.
//! 4. **The budget follows the hosts' measured noise, within bounds.** The budget is the
//!    configured one (20 ms by default) unless the stalls measured in the last minute need
//!    more: `budget = clamp(2 * stall + 2 periods, configured, budget_max)`, where `stall` is
//!    the largest of three measured stalls: this station's own loop's, the peer's (the interval
//!    between two consecutive peer messages as the peer stamped them, `sent_ns`) and the
//!    delivery path's (how much longer than the fastest recent delivery a message took: a
//!    receive thread starved on a loaded host). Twice the
//!    stall, because a gap can be a stall of the sender and one of the receiver back to back
//!    (measured: 48 ms gaps on a host whose single stalls stayed under 25 ms). Of each kind of
//!    stall the *second* longest of the last minute counts: the longest is forgiven, so that
//!    one outlier (a process start-up, a one-off hiccup) neither stretches the budget for a
//!    minute nor calls the host noisy; the price is at most about one HOLD a minute. It rises at
//!    once on a stall and falls back one minute after the last one (hysteresis: a noisy host
//!    stays "noisy" for a minute). One cut cannot raise it: a cut neither makes the peer stamp
//!    consecutive messages far apart nor makes this station's loop late, and the messages it
//!    delays count once, as the forgiven outlier (those delayed beyond the staleness filter's
//!    50 ms are rejected and never counted). A link that drops out for tens of milliseconds
//!    twice a minute is a jittery link, and coasted like one. Stalls in a station's first two
//!    seconds (and in the first two seconds of a peer's messages) are start-up transients,
//!    reported but not fed to the budget. With `adaptive = false` the budget stays the configured one and the
//!    station only says that the host is too noisy for it.
//! 5. **Resume without a jump** (the slave's part, in its control core): after a coast the
//!    command catches up with the new setpoint at a bounded speed, or re-ALIGNs when the
//!    setpoint is farther than the alignment tolerance; a setpoint beyond the tracking-fault
//!    threshold is followed as without a gap, so that it FAULTs as it would have.
//!
//! **Safety argument.** Nothing old moves the robot: from the first tick without a fresh
//! message the command is the last valid one, held, with zero velocity; the slave comes to rest
//! there, as it would in HOLD (the difference is only the reference: the last valid setpoint
//! instead of the joint position at the HOLD entry, at most the tracking error apart). The
//! budget only decides when the station *declares* the link stale (joints frozen, operator
//! informed, re-alignment required). That declaration comes within the configured budget on a
//! host whose loops stall less than `(budget - 2 periods) / 2` (9 ms for the default 20 ms at
//! 1 kHz), and never later than `budget_max` plus the station's own stall. Messages queued
//! behind an outage are rejected before they get here (the stations' staleness filter), so a
//! resumed link never replays old commands.
//!
//! Pure code like [`crate::machine`]: time comes in as seconds, nothing allocates.

use serde::{Deserialize, Serialize};

use crate::machine::{LinkStatus, TeleopConfigError};

/// How much the budget may adapt (a station config's `[link_rule]` table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkRuleSettings {
    /// Raise the HOLD budget above `watchdog_budget_ms` when the measured stalls need it.
    pub adaptive: bool,
    /// The most the adaptive budget may grow to, ms.
    pub budget_max_ms: f64,
}

impl LinkRuleSettings {
    /// Default ceiling of the adaptive budget: 100 ms.
    pub const DEFAULT_BUDGET_MAX_MS: f64 = 100.0;
}

impl Default for LinkRuleSettings {
    fn default() -> Self {
        Self {
            adaptive: true,
            budget_max_ms: Self::DEFAULT_BUDGET_MAX_MS,
        }
    }
}

/// The rule's parameters for one link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkRule {
    /// Configured HOLD budget, s.
    pub budget_s: f64,
    /// Ceiling of the adaptive budget, s (>= `budget_s`).
    pub budget_max_s: f64,
    /// Whether the budget adapts.
    pub adaptive: bool,
    /// Control period of the watching station, s.
    pub period_s: f64,
}

impl LinkRule {
    /// The budget is `NOISE_FACTOR * stall_max + 2 periods` when that exceeds the configured one.
    pub const NOISE_FACTOR: f64 = 2.0;
    /// Length of one noise-window bucket, s.
    pub const BUCKET_S: f64 = 10.0;
    /// Buckets in the noise window (6 x 10 s: the last minute).
    pub const BUCKETS: usize = 6;
    /// Stalls in the first this many seconds of a station's loop (and of a peer's messages)
    /// are start-up transients (threads created, the session opening, first page faults),
    /// not the host's noise: they are reported but do not feed the budget.
    pub const WARMUP_S: f64 = 2.0;
    /// How long after the warm-up its stalls are still covered by the budget, s.
    pub const WARMUP_COVER_S: f64 = 5.0;

    /// The rule for a station at `rate_hz` with `budget_ms` and `settings`.
    pub fn new(
        budget_ms: f64,
        settings: LinkRuleSettings,
        rate_hz: u32,
    ) -> Result<Self, TeleopConfigError> {
        let period_s = 1.0 / f64::from(rate_hz.max(1));
        let budget_s = budget_ms * 1e-3;
        if !(budget_s.is_finite() && budget_s > 2.0 * period_s) {
            return Err(TeleopConfigError::NotPositive {
                name: "watchdog_budget_ms (minus two periods)",
                value: budget_ms,
            });
        }
        let budget_max_s = settings.budget_max_ms * 1e-3;
        if !(budget_max_s.is_finite() && budget_max_s >= budget_s) {
            return Err(TeleopConfigError::BudgetMaxBelowBudget {
                budget_ms,
                budget_max_ms: settings.budget_max_ms,
            });
        }
        Ok(Self {
            budget_s,
            budget_max_s,
            adaptive: settings.adaptive,
            period_s,
        })
    }

    /// The budget that stalls of up to `stall_s` need (before the clamp), s.
    #[must_use]
    pub fn needed_budget_s(&self, stall_s: f64) -> f64 {
        Self::NOISE_FACTOR * stall_s + 2.0 * self.period_s
    }
}

/// The two largest values in each of the last [`LinkRule::BUCKETS`] buckets of
/// [`LinkRule::BUCKET_S`]; [`NoiseWindow::covered`] is the second largest over the window.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NoiseWindow {
    buckets: [[f64; 2]; LinkRule::BUCKETS],
    /// Index of the current bucket (`floor(t / BUCKET_S)`).
    current: Option<i64>,
}

impl NoiseWindow {
    const fn new() -> Self {
        Self {
            buckets: [[0.0; 2]; LinkRule::BUCKETS],
            current: None,
        }
    }

    fn advance(&mut self, t_s: f64) {
        let idx = (t_s / LinkRule::BUCKET_S).floor() as i64;
        match self.current {
            Some(cur) if idx <= cur => {}
            Some(cur) => {
                let n = (idx - cur).min(LinkRule::BUCKETS as i64);
                for k in 1..=n {
                    let slot = (cur + k).rem_euclid(LinkRule::BUCKETS as i64) as usize;
                    self.buckets[slot] = [0.0; 2];
                }
                self.current = Some(idx);
            }
            None => self.current = Some(idx),
        }
    }

    fn record(&mut self, t_s: f64, value_s: f64) {
        if !(t_s.is_finite() && value_s.is_finite()) {
            return;
        }
        self.advance(t_s);
        if let Some(cur) = self.current {
            let top = &mut self.buckets[cur.rem_euclid(LinkRule::BUCKETS as i64) as usize];
            if value_s > top[0] {
                *top = [value_s, top[0]];
            } else if value_s > top[1] {
                top[1] = value_s;
            }
        }
    }

    /// The stall the budget must cover: the second largest in the window. The largest one is
    /// forgiven, so one outlier a minute (a process start-up, a one-off hiccup) neither raises
    /// the budget nor calls the host noisy; the rule then costs at most about one HOLD a minute
    /// on a host whose stalls it has measured.
    fn covered(&self) -> f64 {
        let mut first = 0.0_f64;
        let mut second = 0.0_f64;
        for v in self.buckets.iter().flatten().copied() {
            if v > first {
                second = first;
                first = v;
            } else if v > second {
                second = v;
            }
        }
        second
    }
}

/// Why a stale link came back, judged from the first message after the outage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GapCause {
    /// The peer sent nothing and nothing was lost: the next message is the next in sequence
    /// and the peer stamped it at least half the outage after the previous one (a stall of the
    /// peer's host, or of this station's).
    HostStall,
    /// Messages were lost, rejected or delayed on the way (a link fault).
    Link,
}

/// A change seen by [`LinkMonitor::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LinkEvent {
    /// The link just went stale.
    WentStale {
        /// Seconds from the last valid message to this detection (raw age).
        detect_latency_s: f64,
        /// The budget in force at the detection, s.
        budget_s: f64,
    },
    /// A valid message arrived after the link was stale.
    Recovered {
        /// Seconds between the last message before the outage and the one that ended it.
        outage_s: f64,
        /// What the first message after the outage says about its cause.
        cause: GapCause,
    },
    /// A valid message ended a coast (a gap shorter than the budget): no HOLD.
    CoastEnded {
        /// Seconds between the two messages.
        gap_s: f64,
    },
}

/// Result of [`LinkMonitor::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkCheck {
    /// Link health for the state machine: `Ok` while fresh or coasting.
    pub status: LinkStatus,
    /// The newest valid message is at most two periods old (after rule 1): use it as is,
    /// velocity feed-forward included. `false` while coasting.
    pub fresh: bool,
    /// Age of the newest valid message, s, raw (`None` before the first).
    pub age_s: Option<f64>,
    /// The budget in force, s.
    pub budget_s: f64,
    /// Set on the tick where something changed.
    pub event: Option<LinkEvent>,
}

/// Statistics of one link (a summary's `link_rule` object).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LinkRuleStats {
    /// Configured budget, ms.
    pub budget_ms: f64,
    /// Whether the budget adapts.
    pub adaptive: bool,
    /// Ceiling of the adaptive budget, ms.
    pub budget_max_ms: f64,
    /// Largest budget in force during the run, ms.
    pub budget_ms_max_used: f64,
    /// Budget in force at the end, ms.
    pub budget_ms_final: f64,
    /// Whether the host was ever too noisy for the configured budget.
    pub too_noisy: bool,
    /// Time during which the host was too noisy for the configured budget, s.
    pub too_noisy_s: f64,
    /// Largest stall of this station's own control loop, ms.
    pub own_stall_ms_max: f64,
    /// Largest interval between two consecutive peer messages as the peer stamped them, ms.
    pub peer_stall_ms_max: f64,
    /// Largest delivery excess of a peer message (longer on the way than the fastest recent
    /// ones), ms.
    pub delivery_excess_ms_max: f64,
    /// Gaps (more than two periods) bridged by coasting, without a HOLD.
    pub gaps_coasted: u64,
    /// Longest gap bridged by coasting, ms.
    pub coast_ms_max: f64,
    /// Stale episodes (each one a HOLD for an engaged station).
    pub stale_events: u64,
    /// Stale episodes that ended with a message saying the hosts' stalls explain them.
    pub stale_events_host_stall: u64,
}

/// One watched link. Call [`Self::feed`] with each new valid message, then [`Self::check`]
/// once per tick.
///
/// ```
/// use teleop::link::{LinkEvent, LinkMonitor, LinkRule, LinkRuleSettings};
/// use teleop::machine::LinkStatus;
///
/// let rule = LinkRule::new(20.0, LinkRuleSettings::default(), 1000).unwrap();
/// let mut link = LinkMonitor::new(rule);
/// link.feed(1.000, 1, 1_000_000_000);
/// assert!(link.check(1.000).fresh);
/// // Checked every ms (a 1 kHz loop on time) with no new message:
/// let status = |c: teleop::link::LinkCheck| (c.status, c.fresh);
/// assert_eq!(status(link.check(1.001)), (LinkStatus::Ok, true));
/// link.check(1.002);
/// for k in 3..18 {
///     // coasting: ok, not fresh; no HOLD
///     assert_eq!(status(link.check(1.0 + k as f64 * 1e-3)), (LinkStatus::Ok, false));
/// }
/// // 18 ms: stale (the budget minus two periods) on a quiet host.
/// let c = link.check(1.018);
/// assert_eq!(c.status, LinkStatus::Stale);
/// assert!(matches!(c.event, Some(LinkEvent::WentStale { .. })));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkMonitor {
    rule: LinkRule,
    last_rx_s: Option<f64>,
    last_seq: Option<u64>,
    last_sent_ns: Option<u64>,
    /// Own stall time accumulated since the last valid message, s.
    blind_s: f64,
    prev_check_s: Option<f64>,
    first_check_s: Option<f64>,
    first_rx_s: Option<f64>,
    own: NoiseWindow,
    peer: NoiseWindow,
    delivery: NoiseWindow,
    stale: bool,
    stale_since_rx_s: Option<f64>,
    coasting: bool,
    /// (seq delta, peer-stamped interval s, arrival interval s) of the newest message.
    newest: Option<(u64, f64, f64)>,
    /// The playout buffer's share of the budget, s.
    playout_s: f64,
    /// The longest stall of any kind in the warm-up, which is not fed to the noise windows;
    /// the budget covers it until the warm-up ends, s.
    warmup_stall_s: f64,
    /// Whether the link is still in its warm-up (as of the last check).
    in_warmup: bool,
    stats: LinkRuleStats,
}

impl LinkMonitor {
    /// A monitor that has seen nothing yet (status `Lost`).
    #[must_use]
    pub fn new(rule: LinkRule) -> Self {
        Self {
            rule,
            last_rx_s: None,
            last_seq: None,
            last_sent_ns: None,
            blind_s: 0.0,
            prev_check_s: None,
            first_check_s: None,
            first_rx_s: None,
            own: NoiseWindow::new(),
            peer: NoiseWindow::new(),
            delivery: NoiseWindow::new(),
            stale: false,
            stale_since_rx_s: None,
            coasting: false,
            newest: None,
            playout_s: 0.0,
            warmup_stall_s: 0.0,
            in_warmup: true,
            stats: LinkRuleStats {
                budget_ms: rule.budget_s * 1e3,
                adaptive: rule.adaptive,
                budget_max_ms: rule.budget_max_s * 1e3,
                budget_ms_max_used: rule.budget_s * 1e3,
                budget_ms_final: rule.budget_s * 1e3,
                ..LinkRuleStats::default()
            },
        }
    }

    /// The rule.
    #[must_use]
    pub const fn rule(&self) -> &LinkRule {
        &self.rule
    }

    /// Statistics so far.
    #[must_use]
    pub const fn stats(&self) -> &LinkRuleStats {
        &self.stats
    }

    /// The own stall the budget covers (the second longest in the noise window), s.
    #[must_use]
    pub fn own_stall_s(&self) -> f64 {
        self.own.covered()
    }

    /// The peer stall the budget covers (the second longest in the noise window), s.
    #[must_use]
    pub fn peer_stall_s(&self) -> f64 {
        self.peer.covered()
    }

    /// The delivery excess the budget covers (the second longest in the noise window), s.
    #[must_use]
    pub fn delivery_excess_s(&self) -> f64 {
        self.delivery.covered()
    }

    /// Notes the largest delivery excess of the messages received since the previous tick
    /// (how much longer than the fastest recent delivery they took, from the receive
    /// callback's [`crate::gate::StalenessFilter::excess_ns`]), at `now_s`. A receive thread
    /// starved on a loaded host delays messages without the sender or this station's loop
    /// stalling: this is the third kind of stall the budget covers. Messages rejected as stale
    /// are not delivered and never counted here.
    pub fn note_delivery_excess(&mut self, now_s: f64, excess_s: f64) {
        if excess_s > 0.0 && excess_s.is_finite() {
            if self
                .first_rx_s
                .is_some_and(|first| now_s - first >= LinkRule::WARMUP_S)
            {
                self.delivery.record(now_s, excess_s.min(60.0));
            } else {
                self.warmup_stall_s = self.warmup_stall_s.max(excess_s.min(60.0));
            }
            self.stats.delivery_excess_ms_max =
                self.stats.delivery_excess_ms_max.max(excess_s * 1e3);
        }
    }

    /// The budget in force now, s (rule 4).
    #[must_use]
    pub fn budget_s(&self) -> f64 {
        self.clamp_budget_s(self.needed_with_warmup_s(self.needed_budget_s()))
    }

    /// In the warm-up and [`LinkRule::WARMUP_COVER_S`] after it the budget also covers the
    /// warm-up's own stalls (twice the longest, as rule 4 does): a link that is jittery from
    /// its first message is not declared stale while the noise windows have not yet seen it.
    /// Not part of `too_noisy`.
    fn needed_with_warmup_s(&self, needed_s: f64) -> f64 {
        if self.in_warmup && self.warmup_stall_s > 0.0 {
            needed_s.max(self.rule.needed_budget_s(self.warmup_stall_s))
        } else {
            needed_s
        }
    }

    /// Rule 4's clamp; an adaptive budget also stays at least `playout + 4 periods` while a
    /// playout buffer holds messages back: the playout delay falls slowly (its command never
    /// jumps), the measured noise may fall at once, and a budget that fell below the delay
    /// would leave less than two periods between the newest release and HOLD (a false HOLD on
    /// the next late tick). So the budget comes down with the delay instead.
    fn clamp_budget_s(&self, needed_s: f64) -> f64 {
        if self.rule.adaptive {
            let playout_floor_s = if self.playout_s > 0.0 {
                (self.playout_s + 4.0 * self.rule.period_s).min(self.rule.budget_max_s)
            } else {
                0.0
            };
            needed_s
                .clamp(self.rule.budget_s, self.rule.budget_max_s)
                .max(playout_floor_s)
        } else {
            self.rule.budget_s
        }
    }

    fn needed_budget_s(&self) -> f64 {
        self.rule.needed_budget_s(
            self.own
                .covered()
                .max(self.peer.covered())
                .max(self.delivery.covered()),
        )
    }

    /// Whether the measured noise needs more than the configured budget.
    #[must_use]
    pub fn too_noisy(&self) -> bool {
        self.needed_budget_s() > self.rule.budget_s
    }

    /// The part of the budget a playout buffer holds messages back, s: the link is stale when
    /// the newest *released* message is `budget - 2 periods - playout` old (see
    /// [`crate::playout`]); 0 without one.
    pub fn set_playout_s(&mut self, playout_s: f64) {
        self.playout_s = if playout_s.is_finite() {
            playout_s.max(0.0)
        } else {
            0.0
        };
    }

    /// Forgets the link (status `Lost` until the next message); the noise window is kept.
    pub fn reset(&mut self) {
        self.last_rx_s = None;
        self.last_seq = None;
        self.last_sent_ns = None;
        self.blind_s = 0.0;
        self.stale = false;
        self.stale_since_rx_s = None;
        self.coasting = false;
        self.newest = None;
    }

    /// Records the newest valid message: received at `arrival_s` (this station's monotonic
    /// clock), with the peer's sequence number `seq` and send stamp `sent_ns` (the peer's
    /// clock). Older or non-finite arrivals are ignored.
    pub fn feed(&mut self, arrival_s: f64, seq: u64, sent_ns: u64) {
        if !arrival_s.is_finite() || self.last_rx_s.is_some_and(|last| arrival_s < last) {
            return;
        }
        let seq_delta = self.last_seq.map_or(0, |s| seq.wrapping_sub(s));
        let sent_gap_s = self
            .last_sent_ns
            .map_or(0.0, |s| sent_ns.saturating_sub(s) as f64 * 1e-9);
        let arrival_gap_s = self.last_rx_s.map_or(0.0, |last| arrival_s - last);
        let first_rx = *self.first_rx_s.get_or_insert(arrival_s);
        if seq_delta == 1 {
            // Consecutive messages: how far apart the peer itself sent them. Capped so that a
            // wall-clock step of the peer cannot claim more than a minute.
            if arrival_s - first_rx >= LinkRule::WARMUP_S {
                self.peer.record(arrival_s, sent_gap_s.min(60.0));
            } else {
                self.warmup_stall_s = self.warmup_stall_s.max(sent_gap_s.min(60.0));
            }
            self.stats.peer_stall_ms_max = self.stats.peer_stall_ms_max.max(sent_gap_s * 1e3);
        }
        self.newest = Some((seq_delta, sent_gap_s, arrival_gap_s));
        self.last_rx_s = Some(arrival_s);
        self.last_seq = Some(seq);
        self.last_sent_ns = Some(sent_ns);
        self.blind_s = 0.0;
    }

    /// The link at `now_s` (this station's monotonic clock, the tick's wake time).
    pub fn check(&mut self, now_s: f64) -> LinkCheck {
        // Rule 1: own stalls since the previous check.
        if let Some(prev) = self.prev_check_s {
            let interval = now_s - prev;
            if interval > 2.0 * self.rule.period_s {
                let stall = interval - self.rule.period_s;
                // Only the part of the stall after the newest message is blind time for it.
                let from = self.last_rx_s.map_or(prev + self.rule.period_s, |rx| {
                    rx.max(prev + self.rule.period_s)
                });
                self.blind_s += (now_s - from).max(0.0);
                if self
                    .first_check_s
                    .is_some_and(|first| now_s - first >= LinkRule::WARMUP_S)
                {
                    self.own.record(now_s, stall);
                } else {
                    self.warmup_stall_s = self.warmup_stall_s.max(stall);
                }
                self.stats.own_stall_ms_max = self.stats.own_stall_ms_max.max(stall * 1e3);
            } else {
                self.own.advance(now_s);
            }
        }
        self.peer.advance(now_s);
        self.delivery.advance(now_s);
        // The noise windows are read once per check.
        let needed_s = self.needed_budget_s();
        let too_noisy = needed_s > self.rule.budget_s;
        // The warm-up's stalls stay covered a while after it, until the noise windows have
        // seen the link for long enough to cover it themselves.
        let cover_s = LinkRule::WARMUP_S + LinkRule::WARMUP_COVER_S;
        let past = |t: Option<f64>| t.is_some_and(|first| now_s - first >= cover_s);
        self.in_warmup = !(past(self.first_rx_s) && past(self.first_check_s));
        let budget_s = self.clamp_budget_s(self.needed_with_warmup_s(needed_s));
        if let Some(prev) = self.prev_check_s {
            if too_noisy && now_s > prev {
                self.stats.too_noisy_s += now_s - prev;
            }
        }
        self.prev_check_s = Some(now_s);
        self.first_check_s.get_or_insert(now_s);
        self.stats.budget_ms_final = budget_s * 1e3;
        self.stats.budget_ms_max_used = self.stats.budget_ms_max_used.max(budget_s * 1e3);
        self.stats.too_noisy |= too_noisy;

        let Some(last) = self.last_rx_s else {
            return LinkCheck {
                status: LinkStatus::Lost,
                fresh: false,
                age_s: None,
                budget_s,
                event: None,
            };
        };
        let age_s = (now_s - last).max(0.0);
        let effective_age_s = (age_s - self.blind_s).max(0.0);
        let timeout_s = budget_s - 2.0 * self.rule.period_s - self.playout_s;
        let stale_now = effective_age_s >= timeout_s;
        let fresh = effective_age_s <= 2.0 * self.rule.period_s;
        let mut event = None;
        if self.stale {
            // Only a message newer than the outage ends it (a budget that grew meanwhile
            // does not).
            if self.stale_since_rx_s.is_some_and(|before| last > before) {
                self.stale = false;
                let outage_s = self
                    .stale_since_rx_s
                    .take()
                    .map_or(0.0, |before| last - before);
                let cause = match self.newest {
                    Some((1, sent_gap_s, _)) if sent_gap_s >= 0.5 * outage_s => GapCause::HostStall,
                    _ => GapCause::Link,
                };
                if cause == GapCause::HostStall {
                    self.stats.stale_events_host_stall += 1;
                }
                event = Some(LinkEvent::Recovered { outage_s, cause });
            }
        } else if stale_now {
            self.stale = true;
            self.coasting = false;
            self.stale_since_rx_s = Some(last);
            self.stats.stale_events += 1;
            event = Some(LinkEvent::WentStale {
                detect_latency_s: age_s + self.playout_s,
                budget_s,
            });
        } else if !fresh {
            self.coasting = true;
        } else if self.coasting {
            self.coasting = false;
            let gap_s = self.newest.map_or(0.0, |n| n.2);
            self.stats.gaps_coasted += 1;
            self.stats.coast_ms_max = self.stats.coast_ms_max.max(gap_s * 1e3);
            event = Some(LinkEvent::CoastEnded { gap_s });
        }
        LinkCheck {
            status: if self.stale {
                LinkStatus::Stale
            } else {
                LinkStatus::Ok
            },
            fresh: fresh && !self.stale,
            age_s: Some(age_s),
            budget_s,
            event,
        }
    }
}

/// What a station tells the others about one link and its host's noise (plain data, copied
/// from the control thread to the heartbeat task; see [`protocol::LinkHealth`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkHealthSnapshot {
    /// Configured budget, s.
    pub budget_configured_s: f64,
    /// Budget in force, s.
    pub budget_s: f64,
    /// Ceiling of the adaptive budget, s.
    pub budget_max_s: f64,
    /// The own loop stall the budget covers (second longest in the noise window), s.
    pub own_stall_s: f64,
    /// The peer stall the budget covers (second longest in the noise window): the peer's
    /// messages sent late or delivered late, s.
    pub peer_stall_s: f64,
    /// The host is too noisy for the configured budget.
    pub too_noisy: bool,
    /// HOLD entries so far.
    pub hold_entries: u64,
    /// Of those, the ones no link fault caused.
    pub hold_entries_without_link_fault: u64,
    /// Gaps coasted without a HOLD.
    pub gaps_coasted: u64,
    /// The playout delay in force, s (the slave's; 0 without a playout buffer). Not part
    /// of [`protocol::LinkHealth`]: it goes out in the station's `LinkTraffic`.
    pub playout_s: f64,
}

/// A duration in seconds as whole microseconds for a wire field: rounded, clamped to
/// `[0, u32::MAX]` (NaN gives 0).
#[must_use]
pub fn us(s: f64) -> u32 {
    (s * 1e6).round().clamp(0.0, f64::from(u32::MAX)) as u32
}

impl LinkHealthSnapshot {
    /// The wire message for `role`.
    #[must_use]
    pub fn to_wire(
        &self,
        role: protocol::StationRole,
        seq: u64,
        sent_ns: u64,
    ) -> protocol::LinkHealth {
        let configured = us(self.budget_configured_s);
        let max = us(self.budget_max_s).max(configured);
        let hold_entries = u32::try_from(self.hold_entries).unwrap_or(u32::MAX);
        protocol::LinkHealth {
            role,
            seq,
            sent_ns,
            budget_configured_us: configured,
            budget_effective_us: us(self.budget_s).clamp(configured, max),
            budget_max_us: max,
            own_stall_max_us: us(self.own_stall_s),
            peer_stall_max_us: us(self.peer_stall_s),
            too_noisy: self.too_noisy,
            hold_entries,
            hold_entries_without_link_fault: u32::try_from(self.hold_entries_without_link_fault)
                .unwrap_or(u32::MAX)
                .min(hold_entries),
            gaps_coasted: self.gaps_coasted,
        }
    }
}

impl LinkMonitor {
    /// The snapshot of this link, with the station's HOLD counts.
    #[must_use]
    pub fn snapshot(&self, hold_entries: u64, hold_without_link_fault: u64) -> LinkHealthSnapshot {
        LinkHealthSnapshot {
            budget_configured_s: self.rule.budget_s,
            budget_s: self.budget_s(),
            budget_max_s: if self.rule.adaptive {
                self.rule.budget_max_s
            } else {
                self.rule.budget_s
            },
            own_stall_s: self.own.covered(),
            peer_stall_s: self.peer.covered().max(self.delivery.covered()),
            too_noisy: self.too_noisy(),
            hold_entries,
            hold_entries_without_link_fault: hold_without_link_fault,
            gaps_coasted: self.stats.gaps_coasted,
            playout_s: 0.0,
        }
    }
}

/// A station's HOLD book-keeping from its links' events and its transitions (the summaries'
/// `hold` counts): entries, the ones no link fault caused, and the detection times.
///
/// A HOLD from a stale link counts as one without a link fault when, by the time it ends,
/// every link that recovered said [`GapCause::HostStall`] and at least one did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct HoldBook {
    /// Times HOLD was entered.
    pub entries: u64,
    /// HOLD entries that no link fault caused (see above).
    pub entries_without_link_fault: u64,
    /// Longest time from the last valid message to HOLD, ms.
    pub detect_ms_max: f64,
    /// Largest `detection - budget in force` over the HOLD entries, ms (positive only when the
    /// station's own loop stalled at the moment of detection; `null` before any HOLD).
    pub detect_over_budget_ms_max: Option<f64>,
    /// (detection latency, budget) of the newest stale detection not yet counted, s.
    #[serde(skip)]
    stale_detect: Option<(f64, f64)>,
    /// While in a HOLD from a stale link: (a link recovered from a host stall, a link
    /// recovered from a link fault).
    #[serde(skip)]
    causes: Option<(bool, bool)>,
}

impl HoldBook {
    /// Notes a link's check (call for every watched link, before the state machine's step).
    pub fn note_link(&mut self, check: &LinkCheck) {
        match check.event {
            Some(LinkEvent::WentStale {
                detect_latency_s,
                budget_s,
            }) => self.stale_detect = Some((detect_latency_s, budget_s)),
            Some(LinkEvent::Recovered { cause, .. }) => {
                if let Some((host, link)) = &mut self.causes {
                    match cause {
                        GapCause::HostStall => *host = true,
                        GapCause::Link => *link = true,
                    }
                }
            }
            _ => {}
        }
    }

    /// Notes a transition of the station's state machine.
    pub fn note_transition(&mut self, tr: &crate::machine::Transition) {
        use crate::machine::TransitionReason;
        use protocol::TeleopState;
        if tr.to == TeleopState::Hold {
            self.entries += 1;
            self.causes = (tr.reason == TransitionReason::LinkStale).then_some((false, false));
            if let Some((detect_s, budget_s)) = self.stale_detect.take() {
                self.detect_ms_max = self.detect_ms_max.max(detect_s * 1e3);
                let over = (detect_s - budget_s) * 1e3;
                self.detect_over_budget_ms_max =
                    Some(self.detect_over_budget_ms_max.map_or(over, |m| m.max(over)));
            }
        } else if tr.from == TeleopState::Hold && self.causes.take() == Some((true, false)) {
            self.entries_without_link_fault += 1;
        }
    }
}

/// Says once, clearly, when the host becomes too noisy for the configured budget and when it
/// is quiet again: feed it snapshots (e.g. at the heartbeat rate), log what it returns. After
/// a notice, the next one waits at least [`NoiseNotice::MIN_INTERVAL_S`], so a host on the edge
/// does not fill the log.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NoiseNotice {
    noisy: bool,
    last_notice_s: Option<f64>,
}

impl NoiseNotice {
    /// Least time between two notices, s.
    pub const MIN_INTERVAL_S: f64 = 60.0;

    /// A notice for the log if the host's noise state changed at `now_s`; `peer` names the
    /// peer (e.g. "master") in the text.
    pub fn update(
        &mut self,
        now_s: f64,
        snapshot: &LinkHealthSnapshot,
        peer: &str,
    ) -> Option<String> {
        if snapshot.too_noisy == self.noisy {
            return None;
        }
        if self
            .last_notice_s
            .is_some_and(|t| now_s - t < Self::MIN_INTERVAL_S)
        {
            return None;
        }
        self.noisy = snapshot.too_noisy;
        self.last_notice_s = Some(now_s);
        let ms = |s: f64| s * 1e3;
        Some(if snapshot.too_noisy {
            let what = if snapshot.budget_s > snapshot.budget_configured_s {
                format!(
                    "HOLD budget raised to {:.0} ms (adaptive, at most {:.0} ms)",
                    ms(snapshot.budget_s),
                    ms(snapshot.budget_max_s)
                )
            } else {
                "HOLD budget kept (not adaptive): brief gaps will cost a HOLD".to_owned()
            };
            let mut stalls = Vec::with_capacity(2);
            if snapshot.own_stall_s > 0.0 {
                stalls.push(format!(
                    "this station's loop stalled {:.1} ms or longer",
                    ms(snapshot.own_stall_s)
                ));
            }
            if snapshot.peer_stall_s > 0.0 {
                stalls.push(format!(
                    "the {peer}'s messages came {:.1} ms or more apart",
                    ms(snapshot.peer_stall_s)
                ));
            }
            format!(
                "host too noisy for the {:.0} ms HOLD budget: {} at least twice in the last 60 s; \
                 {what}",
                ms(snapshot.budget_configured_s),
                stalls.join(" and "),
            )
        } else {
            format!(
                "host quiet again: HOLD budget back to {:.0} ms",
                ms(snapshot.budget_configured_s)
            )
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: f64 = 1e-3;
    /// Ticks of the start-up warm-up (plus a margin): stalls count after it.
    const WARM: usize = 2_100;

    fn rule(adaptive: bool) -> LinkRule {
        LinkRule::new(
            20.0,
            LinkRuleSettings {
                adaptive,
                budget_max_ms: 100.0,
            },
            1000,
        )
        .unwrap()
    }

    /// A peer sending one message per ms from `t0` for `n` ms, watched at 1 kHz on time;
    /// returns the next sequence number and time.
    fn steady(link: &mut LinkMonitor, seq0: u64, t0: f64, n: usize) -> (u64, f64) {
        let mut seq = seq0;
        let mut t = t0;
        for _ in 0..n {
            link.feed(t, seq, (t * 1e9) as u64);
            let c = link.check(t + 0.1 * MS);
            assert_eq!(c.status, LinkStatus::Ok);
            assert!(c.fresh);
            seq += 1;
            t += MS;
        }
        (seq, t)
    }

    /// Checks on time every ms from `t0` for `n` ms without any message; returns the checks.
    fn silent(link: &mut LinkMonitor, t0: f64, n: usize) -> Vec<(f64, LinkCheck)> {
        (0..n)
            .map(|k| {
                let t = t0 + k as f64 * MS + 0.1 * MS;
                (t, link.check(t))
            })
            .collect()
    }

    #[test]
    fn rejects_a_budget_within_two_periods_and_a_ceiling_below_the_budget() {
        let s = LinkRuleSettings::default();
        assert!(LinkRule::new(2.0, s, 1000).is_err());
        assert!(LinkRule::new(f64::NAN, s, 1000).is_err());
        let low = LinkRuleSettings {
            budget_max_ms: 10.0,
            ..s
        };
        assert!(matches!(
            LinkRule::new(20.0, low, 1000),
            Err(TeleopConfigError::BudgetMaxBelowBudget { .. })
        ));
        assert!(LinkRule::new(20.0, s, 1000).is_ok());
    }

    #[test]
    fn nothing_received_is_lost() {
        let mut link = LinkMonitor::new(rule(true));
        let c = link.check(0.0);
        assert_eq!(
            (c.status, c.fresh, c.age_s),
            (LinkStatus::Lost, false, None)
        );
    }

    /// On a quiet host a real outage is detected at the configured budget, as before.
    #[test]
    fn quiet_host_detects_an_outage_within_the_configured_budget() {
        let mut link = LinkMonitor::new(rule(true));
        let (_, t) = steady(&mut link, 1, 0.0, WARM + 5000);
        let last_rx = t - MS;
        let checks = silent(&mut link, t, 40);
        let (t_stale, c) = checks
            .iter()
            .find(|(_, c)| c.status == LinkStatus::Stale)
            .copied()
            .unwrap();
        let Some(LinkEvent::WentStale {
            detect_latency_s,
            budget_s,
        }) = c.event
        else {
            panic!("{c:?}")
        };
        assert!((budget_s - 0.020).abs() < 1e-12);
        assert!(detect_latency_s <= 0.020, "{detect_latency_s}");
        assert!((t_stale - last_rx - detect_latency_s).abs() < 1e-9);
        // Before that: coasting (ok, not fresh) from the third ms on, never stale.
        for (tc, c) in &checks {
            if *tc < t_stale {
                assert_eq!(c.status, LinkStatus::Ok);
                assert_eq!(c.fresh, *tc - last_rx <= 2.0 * MS, "{tc} {c:?}");
            }
        }
        assert_eq!(link.stats().stale_events, 1);
        assert!(!link.stats().too_noisy);
    }

    /// A gap shorter than the budget is coasted: no stale, one counted coast.
    #[test]
    fn a_brief_gap_is_coasted_not_held() {
        let mut link = LinkMonitor::new(rule(false));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 100);
        let checks = silent(&mut link, t, 12);
        assert!(checks.iter().all(|(_, c)| c.status == LinkStatus::Ok));
        assert!(checks.iter().skip(3).all(|(_, c)| !c.fresh));
        let t = t + 12.0 * MS;
        link.feed(t, seq, (t * 1e9) as u64);
        let c = link.check(t + 0.1 * MS);
        assert!(c.fresh);
        assert!(
            matches!(c.event, Some(LinkEvent::CoastEnded { gap_s }) if (gap_s - 0.013).abs() < 1e-9)
        );
        assert_eq!(link.stats().gaps_coasted, 1);
        assert_eq!(link.stats().stale_events, 0);
    }

    /// Rule 1: a stall of this station's own loop is not held against the link.
    #[test]
    fn own_stall_is_not_evidence_against_the_link() {
        let mut link = LinkMonitor::new(rule(false));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 100);
        // Our loop sleeps 35 ms (the peer's messages meanwhile queue in our socket).
        let late = t + 35.0 * MS;
        let c = link.check(late);
        assert_eq!(c.status, LinkStatus::Ok, "{c:?}");
        // The receive thread catches up before the next tick: the link is fine.
        link.feed(late + 0.2 * MS, seq + 34, (late * 1e9) as u64);
        let c = link.check(late + MS);
        assert!(c.fresh);
        assert_eq!(link.stats().stale_events, 0);
        assert!((link.stats().own_stall_ms_max - 34.9).abs() < 0.2);
        // But it does not buy more than the stall: the link dying after that is detected one
        // configured budget after its last message (the budget is not adaptive here).
        let checks = silent(&mut link, late + 2.0 * MS, 40);
        let first_stale = checks
            .iter()
            .find(|(_, c)| c.status == LinkStatus::Stale)
            .unwrap();
        assert!(
            first_stale.0 - (late + 0.2 * MS) <= 0.0201,
            "{first_stale:?}"
        );
    }

    /// Rule 4: after the peer stalled 30 ms twice (the first one is forgiven), a 30 ms gap
    /// is coasted; each stall that caused a HOLD is classified as the host's, not the link's.
    #[test]
    fn the_budget_rises_with_peer_stalls_and_classifies_them() {
        let mut link = LinkMonitor::new(rule(true));
        let (mut seq, mut t) = steady(&mut link, 1, 0.0, WARM + 100);
        for round in 0..2 {
            // The peer stalls 30 ms: nothing is sent; the next message is the next in sequence.
            let checks = silent(&mut link, t, 30);
            assert!(
                checks.iter().any(|(_, c)| c.status == LinkStatus::Stale),
                "{round}"
            );
            t += 30.0 * MS;
            link.feed(t, seq, (t * 1e9) as u64);
            let c = link.check(t + 0.1 * MS);
            assert!(
                matches!(
                    c.event,
                    Some(LinkEvent::Recovered {
                        cause: GapCause::HostStall,
                        ..
                    })
                ),
                "{c:?}"
            );
            if round == 0 {
                // One stall is an outlier: no change.
                assert!((link.budget_s() - 0.020).abs() < 1e-12);
                assert!(!link.too_noisy());
            }
            (seq, t) = steady(&mut link, seq + 1, t + MS, 100);
        }
        assert_eq!(link.stats().stale_events_host_stall, 2);
        // The budget now covers such stalls: 2 x 31 ms + 2 ms.
        let b = link.budget_s();
        assert!((b - (2.0 * 0.031 + 0.002)).abs() < 1e-6, "{b}");
        assert!(link.too_noisy());
        // The same stall again: coasted.
        let checks = silent(&mut link, t, 30);
        assert!(checks.iter().all(|(_, c)| c.status == LinkStatus::Ok));
        link.feed(t + 30.0 * MS, seq, ((t + 30.0 * MS) * 1e9) as u64);
        link.check(t + 30.1 * MS);
        assert_eq!(link.stats().stale_events, 2);
        assert_eq!(link.stats().gaps_coasted, 1);
        assert!(link.stats().too_noisy);
    }

    /// A single start-up stall of 55 ms (measured in the namespace lab) neither raises the
    /// budget nor calls the host noisy: a cut 15 s later is still detected within 20 ms.
    #[test]
    fn one_outlier_does_not_stretch_the_budget() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        let t = t + 0.055;
        link.feed(t, seq, (t * 1e9) as u64);
        link.check(t);
        let (_, t) = steady(&mut link, seq + 1, t + MS, 15_000);
        assert!(!link.too_noisy());
        let first = silent(&mut link, t, 40)
            .into_iter()
            .find(|(_, c)| c.status == LinkStatus::Stale)
            .unwrap();
        assert!(first.0 - (t - MS) <= 0.0201, "{}", first.0 - t);
        assert!(link.stats().peer_stall_ms_max > 55.0);
    }

    /// A budget that the measured noise no longer needs stays `playout + 4 periods` while the
    /// playout delay (which falls slowly) is larger: the newest release is never closer than
    /// two periods to HOLD. Seen in CI: the budget fell 0.5 ms under a 26.5 ms playout's
    /// needs and a steady link went stale for one tick.
    #[test]
    fn the_budget_comes_down_with_the_playout_delay_not_before() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        let t = t + 40.0 * MS;
        link.check(t);
        let (seq, t) = steady(&mut link, seq, t, 10);
        let t = t + 40.0 * MS;
        link.check(t);
        let raised = link.budget_s();
        assert!(raised > 0.05, "{raised}");
        // The playout takes what the budget leaves.
        let playout_s = raised - 4.0 * MS;
        link.set_playout_s(playout_s);
        // A quiet 70 s: the noise windows forget the stalls, the playout still holds its
        // delay, and the steady link stays Ok every tick (`steady` asserts it).
        let (seq, t) = steady(&mut link, seq, t, 70_000);
        assert!(
            (link.budget_s() - (playout_s + 4.0 * MS)).abs() < 1e-12,
            "{}",
            link.budget_s()
        );
        // As the delay falls, so does the budget, to the configured one at last.
        link.set_playout_s(0.030);
        let (seq, t) = steady(&mut link, seq, t, 10);
        assert!(
            (link.budget_s() - 0.034).abs() < 1e-12,
            "{}",
            link.budget_s()
        );
        link.set_playout_s(0.010);
        steady(&mut link, seq, t, 10);
        assert!(
            (link.budget_s() - 0.020).abs() < 1e-12,
            "{}",
            link.budget_s()
        );
    }

    /// Hysteresis: the budget falls back one minute (6 buckets of 10 s) after the last stall.
    #[test]
    fn the_budget_falls_back_after_a_quiet_minute() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        let t = t + 40.0 * MS;
        link.check(t); // own stall of ~39 ms
        let (seq, t) = steady(&mut link, seq, t, 10);
        let t = t + 40.0 * MS;
        link.check(t); // and another one
        assert!(link.budget_s() > 0.05);
        // 50 s later it is still raised; 70 s later it is back.
        let (seq, t) = steady(&mut link, seq, t, 50_000);
        assert!(link.budget_s() > 0.05, "{}", link.budget_s());
        steady(&mut link, seq, t, 20_000);
        assert!(
            (link.budget_s() - 0.020).abs() < 1e-12,
            "{}",
            link.budget_s()
        );
        assert!(!link.too_noisy());
        assert!(link.stats().too_noisy_s > 49.0 && link.stats().too_noisy_s < 61.0);
    }

    /// A cut link does not raise the budget: lost messages make a sequence gap, queued ones
    /// keep their original send stamps.
    #[test]
    fn a_cut_does_not_raise_the_budget_and_is_a_link_fault() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 100);
        let checks = silent(&mut link, t, 200);
        let stale = checks
            .iter()
            .filter(|(_, c)| matches!(c.event, Some(LinkEvent::WentStale { .. })))
            .count();
        assert_eq!(stale, 1);
        // 200 messages were lost in the cut.
        let t = t + 200.0 * MS;
        link.feed(t, seq + 200, (t * 1e9) as u64);
        let c = link.check(t + 0.1 * MS);
        assert!(
            matches!(c.event, Some(LinkEvent::Recovered { cause: GapCause::Link, outage_s }) if (outage_s - 0.201).abs() < 1e-6),
            "{c:?}"
        );
        assert!((link.budget_s() - 0.020).abs() < 1e-12);
        // The same with a queue flushed after the cut: consecutive, but stamped 1 ms apart.
        let (seq, t) = steady(&mut link, seq + 201, t + MS, 100);
        silent(&mut link, t, 100);
        let t = t + 100.0 * MS;
        link.feed(t, seq, ((t - 99.0 * MS) * 1e9) as u64);
        let c = link.check(t + 0.1 * MS);
        assert!(matches!(
            c.event,
            Some(LinkEvent::Recovered {
                cause: GapCause::Link,
                ..
            })
        ));
        assert!((link.budget_s() - 0.020).abs() < 1e-12);
    }

    /// The budget never exceeds its ceiling, and without adaptation it stays put while the
    /// host is reported too noisy.
    #[test]
    fn the_budget_is_bounded_and_fixed_when_not_adaptive() {
        for adaptive in [true, false] {
            let mut link = LinkMonitor::new(rule(adaptive));
            let (mut seq, mut t) = steady(&mut link, 1, 0.0, WARM + 10);
            // The peer stalls 1 s, twice.
            for _ in 0..2 {
                t += 1.0;
                link.feed(t, seq, (t * 1e9) as u64);
                link.check(t + 0.1 * MS);
                (seq, t) = steady(&mut link, seq + 1, t + MS, 10);
            }
            let want = if adaptive { 0.100 } else { 0.020 };
            assert!((link.budget_s() - want).abs() < 1e-12, "{adaptive}");
            assert!(link.too_noisy());
        }
    }

    /// Coasting never lasts past the largest budget: a monitor checked on time always goes
    /// stale within `budget_max` of the last message, whatever the noise.
    #[test]
    fn stale_within_the_ceiling_whatever_the_noise() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        let t = t + 5.0; // two 5 s peer stalls: budget at its ceiling
        link.feed(t, seq, (t * 1e9) as u64);
        link.check(t);
        let (seq, t) = steady(&mut link, seq + 1, t + MS, 10);
        let t = t + 5.0;
        link.feed(t, seq, (t * 1e9) as u64);
        link.check(t);
        let checks = silent(&mut link, t + MS, 120);
        let first = checks
            .iter()
            .find(|(_, c)| c.status == LinkStatus::Stale)
            .unwrap();
        assert!(first.0 - t <= 0.1001, "{}", first.0 - t);
    }

    #[test]
    fn noise_window_covers_the_second_longest_and_forgets_after_its_length() {
        let mut w = NoiseWindow::new();
        w.record(0.0, 0.05);
        assert_eq!(w.covered(), 0.0); // one outlier is forgiven
        w.record(1.0, 0.03);
        w.record(15.0, 0.01);
        assert_eq!(w.covered(), 0.03);
        w.record(16.0, 0.04);
        assert_eq!(w.covered(), 0.04);
        w.advance(59.9);
        assert_eq!(w.covered(), 0.04);
        w.advance(60.0); // the first bucket (0.05, 0.03) is gone
        assert_eq!(w.covered(), 0.01);
        w.advance(1000.0);
        assert_eq!(w.covered(), 0.0);
        w.record(f64::NAN, 1.0);
        assert_eq!(w.covered(), 0.0);
    }

    #[test]
    fn snapshot_goes_on_the_wire_in_range() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        let t = t + 0.030;
        link.feed(t, seq, (t * 1e9) as u64);
        link.check(t);
        let (seq, t) = steady(&mut link, seq + 1, t + MS, 10);
        let t = t + 0.030;
        link.feed(t, seq, (t * 1e9) as u64);
        link.check(t);
        let snap = link.snapshot(3, 5);
        let wire = snap.to_wire(protocol::StationRole::Slave, 7, 9);
        assert_eq!(wire.budget_configured_us, 20_000);
        assert!(wire.budget_effective_us > 40_000 && wire.budget_effective_us <= 100_000);
        assert_eq!(wire.budget_max_us, 100_000);
        assert!(wire.too_noisy);
        assert_eq!(wire.hold_entries_without_link_fault, 3); // clamped to the entries
        protocol::encode_to_vec(&protocol::Message::LinkHealth(wire)).unwrap();
    }

    #[test]
    fn noise_notice_speaks_once_per_change_and_not_too_often() {
        let mut n = NoiseNotice::default();
        let quiet = LinkHealthSnapshot {
            budget_configured_s: 0.020,
            budget_s: 0.020,
            budget_max_s: 0.100,
            ..LinkHealthSnapshot::default()
        };
        let noisy = LinkHealthSnapshot {
            budget_s: 0.049,
            own_stall_s: 0.0312,
            peer_stall_s: 0.027,
            too_noisy: true,
            ..quiet
        };
        assert_eq!(n.update(0.0, &quiet, "master"), None);
        let text = n.update(1.0, &noisy, "master").unwrap();
        assert_eq!(
            text,
            "host too noisy for the 20 ms HOLD budget: this station's loop stalled 31.2 ms or \
             longer and the master's messages came 27.0 ms or more apart at least twice in the \
             last 60 s; HOLD budget raised to 49 ms (adaptive, at most 100 ms)"
        );
        assert_eq!(n.update(2.0, &noisy, "master"), None);
        // Quiet again 10 s later: held back until a minute has passed.
        assert_eq!(n.update(11.0, &quiet, "master"), None);
        assert_eq!(
            n.update(61.0, &quiet, "master").as_deref(),
            Some("host quiet again: HOLD budget back to 20 ms")
        );
        let fixed = LinkHealthSnapshot {
            budget_s: 0.020,
            ..noisy
        };
        assert!(
            n.update(200.0, &fixed, "slave")
                .unwrap()
                .contains("not adaptive")
        );
    }

    /// A receive thread starved twice for 40 ms (messages delivered late in a burst, none
    /// lost, the sender and this loop on time) raises the budget like any other stall.
    #[test]
    fn delivery_stalls_raise_the_budget_too() {
        let mut link = LinkMonitor::new(rule(true));
        let (seq, t) = steady(&mut link, 1, 0.0, WARM + 10);
        link.note_delivery_excess(t, 0.040);
        assert!((link.budget_s() - 0.020).abs() < 1e-12); // one: forgiven
        let (_, t) = steady(&mut link, seq, t, 10);
        link.note_delivery_excess(t, 0.040);
        link.note_delivery_excess(t, f64::NAN);
        link.note_delivery_excess(t, -1.0);
        assert!(
            (link.budget_s() - 0.082).abs() < 1e-9,
            "{}",
            link.budget_s()
        );
        assert!((link.delivery_excess_s() - 0.040).abs() < 1e-12);
        assert!((link.stats().delivery_excess_ms_max - 40.0).abs() < 1e-9);
        assert!((link.snapshot(0, 0).peer_stall_s - 0.040).abs() < 1e-12);
    }

    /// Stalls of a station's first two seconds (its own loop starting, the peer starting) are
    /// start-up transients: reported and covered by the budget while the warm-up lasts, but
    /// not fed to the noise windows, so the budget is the configured one after it.
    #[test]
    fn start_up_stalls_do_not_feed_the_budget() {
        let mut link = LinkMonitor::new(rule(true));
        let (mut seq, mut t) = steady(&mut link, 1, 0.0, 10);
        for _ in 0..3 {
            t += 0.040;
            link.check(t); // own stall
            link.feed(t, seq, (t * 1e9) as u64); // and the peer's
            link.note_delivery_excess(t, 0.040);
            (seq, t) = steady(&mut link, seq + 1, t + MS, 100);
        }
        assert!(t < LinkRule::WARMUP_S);
        // In the warm-up: twice the longest (the peer's 41 ms gap) + 2 periods, and the host
        // is not called noisy for it.
        assert!(
            (link.budget_s() - 0.084).abs() < 1e-6,
            "{}",
            link.budget_s()
        );
        assert!(!link.too_noisy());
        assert!(link.stats().own_stall_ms_max > 38.0);
        assert!(link.stats().peer_stall_ms_max > 39.0);
        assert!(link.stats().delivery_excess_ms_max > 39.0);
        // Some time after it, the configured budget.
        let (_, t) = steady(&mut link, seq, t, 7_000);
        assert!(t > LinkRule::WARMUP_S + LinkRule::WARMUP_COVER_S);
        assert!(
            (link.budget_s() - 0.020).abs() < 1e-12,
            "{}",
            link.budget_s()
        );
    }
}
