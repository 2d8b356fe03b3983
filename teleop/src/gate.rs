//! The receive-side gate: what a station checks of a message before its control thread may
//! use it. A payload that fails is rejected with a [`RejectReason`] (counted, recorded, never
//! applied); a valid message that spent much longer on the way than the fastest recent ones
//! (queued behind an outage) is stale ([`StalenessFilter`]).
//!
//! Pure code: time comes in as nanoseconds, nothing allocates.

use std::time::Duration;

use protocol::DecodeError;
use serde::{Deserialize, Serialize};

use crate::session::{Admitted, PeerPresence, SessionGate};

/// Why a received payload was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum RejectReason {
    /// Another protocol version.
    WrongVersion,
    /// Truncated, trailing bytes, bad body, unknown kind, over capacity.
    Malformed,
    /// NaN or infinity in a float field.
    NonFinite,
    /// A matrix that is not SPD.
    NotSpd,
    /// A valid message of another kind than the topic carries.
    WrongKind,
    /// A setpoint outside the slave's reachable workspace.
    OutOfWorkspace,
    /// A joint vector of the wrong length for the robot.
    WrongDimension,
    /// A valid message that spent too long on the way (queued behind an outage): see
    /// [`StalenessFilter`].
    Stale,
    /// A valid message stamped far in the future of the sender's recent ones (more than
    /// [`MAX_FUTURE`] below the fastest recent delivery): a forged or corrupted `sent_ns`.
    /// It is not learnt, so it cannot move the staleness floor (see [`StalenessFilter`]).
    FutureStamped,
    /// A message of the followed session whose sequence number does not increase: the same
    /// message again, or re-stamped (see [`crate::session`]).
    Replayed,
    /// A message of another session than the one followed (a second master on the rig, a
    /// forged or zero session id).
    ForeignSession,
    /// A message of a session that ended (its peer's liveliness token went away).
    EndedSession,
    /// A message while the peer's liveliness token is not there.
    NoLivePeer,
    /// A message of the followed session numbered further ahead than a link could have lost
    /// ([`crate::session::MAX_SEQ_JUMP`]): a forged or corrupted `seq`, which would otherwise
    /// make every genuine message after it look replayed.
    SeqJump,
}

impl RejectReason {
    /// Every reason, in order.
    pub const ALL: [RejectReason; 14] = [
        Self::WrongVersion,
        Self::Malformed,
        Self::NonFinite,
        Self::NotSpd,
        Self::WrongKind,
        Self::OutOfWorkspace,
        Self::WrongDimension,
        Self::Stale,
        Self::FutureStamped,
        Self::Replayed,
        Self::ForeignSession,
        Self::EndedSession,
        Self::NoLivePeer,
        Self::SeqJump,
    ];

    /// Snake-case name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::WrongVersion => "wrong_version",
            Self::Malformed => "malformed",
            Self::NonFinite => "non_finite",
            Self::NotSpd => "not_spd",
            Self::WrongKind => "wrong_kind",
            Self::OutOfWorkspace => "out_of_workspace",
            Self::WrongDimension => "wrong_dimension",
            Self::Stale => "stale",
            Self::FutureStamped => "future_stamped",
            Self::Replayed => "replayed",
            Self::ForeignSession => "foreign_session",
            Self::EndedSession => "ended_session",
            Self::NoLivePeer => "no_live_peer",
            Self::SeqJump => "seq_jump",
        }
    }

    /// The category of a decode error.
    #[must_use]
    pub fn of(e: &DecodeError) -> Self {
        match e {
            DecodeError::UnsupportedVersion { .. } => Self::WrongVersion,
            DecodeError::NonFinite { .. } => Self::NonFinite,
            DecodeError::NotSpd { .. } => Self::NotSpd,
            DecodeError::UnexpectedKind { .. } => Self::WrongKind,
            _ => Self::Malformed,
        }
    }

    /// Position in [`Self::ALL`].
    #[must_use]
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// Rejects messages that spent much longer on the way than the fastest recent ones, without
/// assuming synchronised clocks.
///
/// The apparent delay `receive wall time - sender's sent_ns` is the true delay plus the (unknown)
/// offset between the two clocks. Its minimum over the last one to two windows estimates the
/// offset plus the fastest delivery (the *floor*); a message whose apparent delay exceeds the
/// floor by more than `max_extra_ns` was queued (e.g. a TCP backlog flushed after a cut) and is
/// stale: it must not move a robot. Slow clock drift, and a delay that grows slowly, are
/// tracked because the minimum is re-learnt every window; the floor rises by at most half of
/// `max_extra` per window (25 ms/s for the slave's 50 ms and 1 s), so that a backlog flushed
/// over several windows does not drag it up.
///
/// **A step up of the delay** (a route change, a link that becomes slower) makes every message
/// stale until the windows have rolled over. With [`Self::rebaselining_after`] the filter
/// accepts the new delay once stale messages have kept coming for the settle time *at the
/// sender's pace* (their sender-stamp span within 0.8..1.25 of their arrival span): a steady
/// stream at a higher delay, which is what a constant delay is. A backlog flushed after an
/// outage never passes: it arrives far faster than it was sent. Each acceptance is counted
/// ([`Self::rebaselines`]); one step may raise the floor by at most [`MAX_REBASELINE`].
///
/// **A message stamped in the future** (its apparent delay more than [`MAX_FUTURE`] below the
/// floor) is not learnt: a single forged or corrupted `sent_ns` would otherwise become the
/// floor, and every genuine message after it would look late by as much (for minutes: the
/// floor rises by at most half of `max_extra` per window). Its excess comes back below
/// `-MAX_FUTURE` ([`is_future_stamped`]). A sender whose clock stepped forward (or ours
/// back) sends nothing but such messages: once they have kept coming at the sender's pace
/// for the settle time (the window without [`Self::rebaselining_after`]), their fastest
/// delivery becomes the floor, counted as a re-baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StalenessFilter {
    max_extra_ns: i128,
    window_ns: i128,
    window_start: Option<i128>,
    current_min: i128,
    previous_min: i128,
    settle_ns: Option<i128>,
    run: Option<ElevatedRun>,
    ahead: Option<ElevatedRun>,
    rebaselines: u64,
}

/// The most one re-baseline may raise the floor.
pub const MAX_REBASELINE: Duration = Duration::from_secs(1);

/// A message whose apparent delay is this much below the staleness floor was stamped in the
/// future (see [`StalenessFilter`]). A delay that falls, however fast, falls by less: no link
/// the stations run on is slower than [`MAX_REBASELINE`].
pub const MAX_FUTURE: Duration = Duration::from_secs(1);

const MAX_FUTURE_NS: i128 = MAX_FUTURE.as_nanos() as i128;

/// Whether a delivery excess from [`StalenessFilter::excess_ns`] is that of a message stamped
/// in the future (below `-MAX_FUTURE`).
#[must_use]
pub const fn is_future_stamped(excess_ns: i128) -> bool {
    excess_ns < -MAX_FUTURE_NS
}

/// Whether a run sent over `sent_span` and received over `received_span` came at the
/// sender's pace (within 0.8..1.25).
const fn steady(sent_span: i128, received_span: i128) -> bool {
    sent_span * 5 >= received_span * 4 && sent_span * 4 <= received_span * 5
}

/// Consecutive stale messages, candidates for a new floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ElevatedRun {
    first_received: i128,
    first_sent: i128,
    min_apparent: i128,
}

impl ElevatedRun {
    /// A run whose first message, sent at `sent`, arrived at `now` after `apparent`.
    const fn starting(now: i128, sent: i128, apparent: i128) -> Self {
        Self {
            first_received: now,
            first_sent: sent,
            min_apparent: apparent,
        }
    }
}

impl StalenessFilter {
    /// A filter allowing `max_extra` above the fastest delivery, re-learning every `window`.
    #[must_use]
    pub fn new(max_extra: Duration, window: Duration) -> Self {
        Self {
            max_extra_ns: max_extra.as_nanos() as i128,
            window_ns: window.as_nanos().max(1) as i128,
            window_start: None,
            current_min: i128::MAX,
            previous_min: i128::MAX,
            settle_ns: None,
            run: None,
            ahead: None,
            rebaselines: 0,
        }
    }

    /// The same filter, accepting a steady higher delay after `settle` (see the type's doc).
    #[must_use]
    pub fn rebaselining_after(mut self, settle: Duration) -> Self {
        self.settle_ns = Some(settle.as_nanos().max(1) as i128);
        self
    }

    /// How many times a steady higher delay was accepted.
    #[must_use]
    pub fn rebaselines(&self) -> u64 {
        self.rebaselines
    }

    /// Whether a message sent at `sent_ns` (sender's clock) and received at `received_ns`
    /// (ours, same epoch) is fresh: neither stale nor stamped in the future. Every message
    /// updates the estimate but one stamped in the future.
    pub fn is_fresh(&mut self, received_ns: u64, sent_ns: u64) -> bool {
        let excess = self.excess_ns(received_ns, sent_ns);
        excess <= self.max_extra_ns && !is_future_stamped(excess)
    }

    /// How much longer than the fastest recent delivery a message sent at `sent_ns` and
    /// received at `received_ns` took, ns (0 for the fastest); updates the estimate like
    /// [`Self::is_fresh`]. The link rule counts it as a stall of the delivery path.
    pub fn excess_ns(&mut self, received_ns: u64, sent_ns: u64) -> i128 {
        let now = i128::from(received_ns);
        let sent = i128::from(sent_ns);
        let apparent = now - sent;
        match self.window_start {
            Some(start) if now - start < self.window_ns => {}
            _ => {
                // The floor rises with a new window by at most half the bound: a delay that
                // grows faster than that, or a backlog that takes longer than a window to
                // flush, does not raise it (only a re-baseline may).
                let floor = self.current_min.min(self.previous_min);
                let cap = floor.saturating_add(self.max_extra_ns / 2);
                self.previous_min = if self.window_start.is_some() {
                    self.current_min.min(cap)
                } else {
                    i128::MAX
                };
                self.current_min = i128::MAX;
                self.window_start = Some(now);
            }
        }
        let floor = self.current_min.min(self.previous_min);
        if floor != i128::MAX && apparent < floor - MAX_FUTURE_NS {
            return self.ahead_of(now, sent, apparent, floor);
        }
        self.ahead = None;
        self.current_min = self.current_min.min(apparent);
        let floor = self.current_min.min(self.previous_min);
        let excess = apparent - floor;
        let Some(settle) = self.settle_ns else {
            return excess;
        };
        if excess <= self.max_extra_ns {
            self.run = None;
            return excess;
        }
        let run = self
            .run
            .get_or_insert(ElevatedRun::starting(now, sent, apparent));
        run.min_apparent = run.min_apparent.min(apparent);
        let received_span = now - run.first_received;
        if received_span < settle {
            return excess;
        }
        let sent_span = sent - run.first_sent;
        let rise = run.min_apparent - floor;
        if steady(sent_span, received_span) && rise <= MAX_REBASELINE.as_nanos() as i128 {
            let new_floor = run.min_apparent;
            self.rebaseline(new_floor, now);
            apparent - new_floor
        } else {
            // Not (yet) a steady stream, e.g. a backlog still flushing: look again from here.
            self.run = Some(ElevatedRun::starting(now, sent, apparent));
            excess
        }
    }

    /// Takes `floor` as the new floor from `now` on (a new window, no run pending), counted.
    fn rebaseline(&mut self, floor: i128, now: i128) {
        self.current_min = floor;
        self.previous_min = floor;
        self.window_start = Some(now);
        self.run = None;
        self.ahead = None;
        self.rebaselines += 1;
    }

    /// A message stamped more than [`MAX_FUTURE`] ahead of the floor: not learnt, unless such
    /// messages have kept coming at the sender's pace for the settle time (a clock step).
    fn ahead_of(&mut self, now: i128, sent: i128, apparent: i128, floor: i128) -> i128 {
        let settle = self.settle_ns.unwrap_or(self.window_ns);
        let run = self
            .ahead
            .get_or_insert(ElevatedRun::starting(now, sent, apparent));
        run.min_apparent = run.min_apparent.min(apparent);
        let received_span = now - run.first_received;
        if received_span < settle {
            return apparent - floor;
        }
        if steady(sent - run.first_sent, received_span) {
            let new_floor = run.min_apparent;
            self.rebaseline(new_floor, now);
            apparent - new_floor
        } else {
            self.ahead = Some(ElevatedRun::starting(now, sent, apparent));
            apparent - floor
        }
    }
}

/// A setpoint that took this much longer on the way than the fastest recent ones is stale
/// (rejected as `stale`, never applied): it was queued behind an outage.
pub const SETPOINT_MAX_EXTRA_DELAY: Duration = Duration::from_millis(50);

/// A setpoint stream steadily that much later than before for this long is a longer delay,
/// not a backlog: the staleness filter takes it as the new normal.
pub const DELAY_STEP_SETTLE: Duration = Duration::from_millis(150);

/// The slave station's gate for decoded setpoints: one outside the slave's reachable workspace
/// is `OutOfWorkspace`; one not of the followed live master session, or not numbered after
/// the last one, is `Replayed`, `ForeignSession`, `EndedSession` or `NoLivePeer` (see
/// [`crate::session::SessionGate`]); one queued behind an outage (more than
/// [`SETPOINT_MAX_EXTRA_DELAY`] beyond the fastest recent delivery) is `Stale`, one stamped
/// more than [`MAX_FUTURE`] ahead of the recent ones is `FutureStamped`. Used by the
/// station's input, and by the property test and the fuzz target of its receive path.
#[derive(Debug, Clone)]
pub struct SetpointGate {
    robot: control::PlanarRobot<2>,
    session: SessionGate,
    staleness: StalenessFilter,
}

/// When a setpoint arrived, and what the master's liveliness was then.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Reception {
    /// Receive time, ns since the UNIX epoch (compared with the sender's `sent_ns`).
    pub unix_ns: u64,
    /// Receive time on the monotonic clock, ns (the session's silence).
    pub mono_ns: u64,
    /// The master's liveliness.
    pub peer: PeerPresence,
}

/// A setpoint the gate let through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admission {
    /// Its delivery excess ([`StalenessFilter::excess_ns`]).
    pub excess_ns: i128,
    /// Whether it bound its session (a new master session) or continued the bound one.
    pub session: Admitted,
}

impl SetpointGate {
    /// The gate of a slave `robot`.
    #[must_use]
    pub fn new(robot: control::PlanarRobot<2>) -> Self {
        Self {
            robot,
            session: SessionGate::new(),
            staleness: StalenessFilter::new(SETPOINT_MAX_EXTRA_DELAY, Duration::from_secs(1))
                .rebaselining_after(DELAY_STEP_SETTLE),
        }
    }

    /// `sp`, received as `rx` says: admitted, or why not.
    pub fn admit(
        &mut self,
        sp: &protocol::Setpoint,
        rx: &Reception,
    ) -> Result<Admission, RejectReason> {
        if !crate::slave::SlaveCore::reachable(&self.robot, sp.position_m) {
            return Err(RejectReason::OutOfWorkspace);
        }
        let session = self
            .session
            .admit(sp.session, sp.seq, rx.mono_ns, rx.peer)?;
        let excess_ns = self.staleness.excess_ns(rx.unix_ns, sp.sent_ns);
        if is_future_stamped(excess_ns) {
            return Err(RejectReason::FutureStamped);
        }
        if excess_ns > SETPOINT_MAX_EXTRA_DELAY.as_nanos() as i128 {
            return Err(RejectReason::Stale);
        }
        Ok(Admission { excess_ns, session })
    }

    /// The master session followed; 0 = none.
    #[must_use]
    pub fn master_session(&self) -> u64 {
        self.session.bound()
    }

    /// Times the staleness filter took a new floor (a step of the delay) so far.
    #[must_use]
    pub fn rebaselines(&self) -> u64 {
        self.staleness.rebaselines()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staleness_filter_rejects_queued_messages_whatever_the_clock_offset() {
        for offset in [-5_000_000_000i64, 0, 7_000_000_000] {
            let mut f = StalenessFilter::new(Duration::from_millis(50), Duration::from_secs(5));
            let sent =
                |t_ms: u64| (1_000_000_000_000u64 + t_ms * 1_000_000).wrapping_add_signed(offset);
            // 1 ms of true delay, every 1 ms, for 2 s: all fresh.
            for k in 0..2000u64 {
                let recv = 1_000_000_000_000u64 + (k + 1) * 1_000_000;
                assert!(f.is_fresh(recv, sent(k)), "offset {offset} k {k}");
            }
            // A backlog flushed 200 ms late is stale; the next fresh one is fresh again.
            let recv = 1_000_000_000_000u64 + 2_300 * 1_000_000;
            assert!(!f.is_fresh(recv, sent(2_100)));
            assert!(f.is_fresh(recv + 1_000_000, sent(2_300)));
        }
    }

    const T0: u64 = 1_000_000_000_000;

    /// Feeds messages sent every 1 ms from `from_ms` to `to_ms` (sender clock = ours + 3 s),
    /// each delivered after `delay_ms(t)`; returns how many were stale.
    fn feed(
        f: &mut StalenessFilter,
        from_ms: u64,
        to_ms: u64,
        delay_ms: impl Fn(u64) -> f64,
    ) -> usize {
        (from_ms..to_ms)
            .filter(|&t| {
                let sent = T0 + 3_000_000_000 + t * 1_000_000;
                let recv = T0 + t * 1_000_000 + (delay_ms(t) * 1e6) as u64;
                !f.is_fresh(recv, sent)
            })
            .count()
    }

    fn slave_filter() -> StalenessFilter {
        StalenessFilter::new(Duration::from_millis(50), Duration::from_secs(1))
            .rebaselining_after(Duration::from_millis(150))
    }

    #[test]
    fn a_delay_step_is_accepted_after_the_settle_time() {
        let mut f = slave_filter();
        assert_eq!(feed(&mut f, 0, 5_000, |_| 1.0), 0);
        // 0 -> 150 ms at t = 5 s: stale for about the settle time, then the new normal.
        let stale = feed(&mut f, 5_000, 10_000, |_| 151.0);
        assert!((140..=160).contains(&stale), "{stale} stale");
        assert_eq!(f.rebaselines(), 1);
        // Back down: faster is never stale.
        assert_eq!(feed(&mut f, 10_000, 12_000, |_| 1.0), 0);
        // Without re-baselining the step is stale until the windows roll over (1-2 s).
        let mut plain = StalenessFilter::new(Duration::from_millis(50), Duration::from_secs(1));
        feed(&mut plain, 0, 5_000, |_| 1.0);
        assert!(feed(&mut plain, 5_000, 10_000, |_| 151.0) > 900);
    }

    #[test]
    fn a_slow_ramp_is_never_stale() {
        let mut f = slave_filter();
        feed(&mut f, 0, 2_000, |_| 1.0);
        // 0 -> 150 ms over 10 s and back down over 10 s.
        let ramp = |t: u64| {
            let s = (t as f64 - 2_000.0) / 1_000.0;
            1.0 + 15.0 * if s < 10.0 { s } else { 20.0 - s }
        };
        assert_eq!(feed(&mut f, 2_000, 22_000, ramp), 0);
        assert_eq!(f.rebaselines(), 0);
    }

    #[test]
    fn a_future_stamp_is_not_learnt_and_a_clock_step_is() {
        let mut f = slave_filter();
        assert_eq!(feed(&mut f, 0, 5_000, |_| 1.0), 0);
        // One message stamped 10 s (and one u64::MAX / 2 ns) ahead: rejected, not learnt.
        let recv = T0 + 5_000 * 1_000_000 + 1_000_000;
        let sent = T0 + 3_000_000_000 + 5_000 * 1_000_000;
        for ahead in [10_000_000_000u64, u64::MAX / 2] {
            let e = f.excess_ns(recv, sent.saturating_add(ahead));
            assert!(is_future_stamped(e), "{ahead}: excess {e}");
            assert!(!f.is_fresh(recv, sent.saturating_add(ahead)));
        }
        // The genuine stream carries on: none stale.
        assert_eq!(feed(&mut f, 5_001, 8_000, |_| 1.0), 0);
        assert_eq!(f.rebaselines(), 0);
        // Forged stamps interleaved with the genuine stream (every 10th message) never pass.
        let mut passed = 0;
        for t in 8_000..10_000u64 {
            let recv = T0 + t * 1_000_000 + 1_000_000;
            let sent = T0 + 3_000_000_000 + t * 1_000_000;
            assert!(f.is_fresh(recv, sent), "t {t}");
            if t % 10 == 0 && f.is_fresh(recv, sent + 10_000_000_000) {
                passed += 1;
            }
        }
        assert_eq!((passed, f.rebaselines()), (0, 0));
        // The sender's clock steps 5 s forward: after the settle time, the new normal.
        let stepped = (10_000..12_000u64)
            .filter(|&t| {
                let recv = T0 + t * 1_000_000 + 1_000_000;
                !f.is_fresh(recv, T0 + 8_000_000_000 + t * 1_000_000)
            })
            .count();
        assert!((140..=160).contains(&stepped), "{stepped} rejected");
        assert_eq!(f.rebaselines(), 1);
    }

    #[test]
    fn a_backlog_flushed_after_a_cut_stays_stale() {
        for flush_us_per_msg in [5u64, 200, 700] {
            let mut f = slave_filter();
            feed(&mut f, 0, 5_000, |_| 1.0);
            // Cut from 5 s to 7 s: the 2000 messages sent meanwhile arrive after the cut, one
            // every `flush_us_per_msg` (a fast flush, or one through a slow link), then the
            // link carries on at its old delay.
            let mut stale = 0;
            let mut recv = T0 + 7_000 * 1_000_000;
            for t in 5_000..7_000u64 {
                recv += flush_us_per_msg * 1_000;
                let sent = T0 + 3_000_000_000 + t * 1_000_000;
                if !f.is_fresh(recv, sent) {
                    stale += 1;
                } else {
                    // Only the last ~50 ms of the backlog may pass.
                    assert!(
                        recv - (sent - 3_000_000_000) <= 50_000_000 + 1_000_000,
                        "t {t}: a queued setpoint passed"
                    );
                }
            }
            assert!(
                stale >= 1_900,
                "flush {flush_us_per_msg} us/msg: {stale} stale"
            );
            assert_eq!(f.rebaselines(), 0, "flush {flush_us_per_msg} us/msg");
        }
    }
}
