//! The receive-side gate: what a station checks of a message before its control thread may
//! use it. A payload that fails is rejected with a [`RejectReason`] (counted, recorded, never
//! applied); a valid message that spent much longer on the way than the fastest recent ones
//! (queued behind an outage) is stale ([`StalenessFilter`]).
//!
//! Pure code: time comes in as nanoseconds, nothing allocates.

use std::time::Duration;

use protocol::DecodeError;
use serde::{Deserialize, Serialize};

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
}

impl RejectReason {
    /// Every reason, in order.
    pub const ALL: [RejectReason; 8] = [
        Self::WrongVersion,
        Self::Malformed,
        Self::NonFinite,
        Self::NotSpd,
        Self::WrongKind,
        Self::OutOfWorkspace,
        Self::WrongDimension,
        Self::Stale,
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
/// offset plus the fastest delivery; a message whose apparent delay exceeds that minimum by more
/// than `max_extra_ns` was queued (e.g. a TCP backlog flushed after a cut) and is stale: it must
/// not move a robot. Slow clock drift is tracked because the minimum is re-learnt every window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StalenessFilter {
    max_extra_ns: i128,
    window_ns: i128,
    window_start: Option<i128>,
    current_min: i128,
    previous_min: i128,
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
        }
    }

    /// Whether a message sent at `sent_ns` (sender's clock) and received at `received_ns`
    /// (ours, same epoch) is fresh. Every message, fresh or not, updates the estimate.
    pub fn is_fresh(&mut self, received_ns: u64, sent_ns: u64) -> bool {
        self.excess_ns(received_ns, sent_ns) <= self.max_extra_ns
    }

    /// How much longer than the fastest recent delivery a message sent at `sent_ns` and
    /// received at `received_ns` took, ns (0 for the fastest); updates the estimate like
    /// [`Self::is_fresh`]. The link rule counts it as a stall of the delivery path.
    pub fn excess_ns(&mut self, received_ns: u64, sent_ns: u64) -> i128 {
        let now = i128::from(received_ns);
        let apparent = now - i128::from(sent_ns);
        match self.window_start {
            Some(start) if now - start < self.window_ns => {}
            _ => {
                self.previous_min = if self.window_start.is_some() {
                    self.current_min
                } else {
                    i128::MAX
                };
                self.current_min = i128::MAX;
                self.window_start = Some(now);
            }
        }
        self.current_min = self.current_min.min(apparent);
        let floor = self.current_min.min(self.previous_min);
        apparent - floor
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
}
