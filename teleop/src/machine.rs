//! Teleoperation state machine and clutch, in pure code (the link watchdog is [`crate::link`]).
//!
//! Nothing here reads a clock: time comes in as seconds (`t_s`, any monotonic origin), so the
//! same code runs in real time on both stations, faster than real time in the simulator and
//! deterministically in tests. Nothing allocates after construction.
//!
//! ```text
//!            engage (link ok)            aligned (error <= tolerance, clutch released)
//! DISABLED ------------------> ALIGNING -----------------------------> ENABLED
//!    ^  ^                        ^   |                                   |
//!    |  | disengage (any         |   | link stale / lost                 | link stale / lost
//!    |  |  non-fault state)      |   v                                   v
//!    |  |                        +-- HOLD <-------------------------------+
//!    |  |                        ^                                       |
//!    |  |                        +--------- gap_realign -----------------+
//!    |  |         (a brief gap, coasted, ended with the target beyond the tolerance)
//!    |  |   link restored: back to ALIGNING, never straight to ENABLED
//!    |  |
//!    |  +-- fault reset (conditions cleared) -- FAULT <-- tracking error / limit / non-finite,
//!                                                         from any state; latched
//!                                               FAULT <-- peer fault (the peer station reports
//!                                                         FAULT), from ALIGNING / ENABLED /
//!                                                         HOLD; latched, and a reset is
//!                                                         refused while the peer still
//!                                                         reports it
//! ```

use std::collections::VecDeque;
use std::fmt;

use protocol::TeleopState;
use serde::{Deserialize, Serialize};

/// Why a transition happened; serialized in lower snake case. Append variants, never reorder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum TransitionReason {
    /// The operator engaged.
    OperatorEngage,
    /// The operator disengaged.
    OperatorDisengage,
    /// The alignment error came within tolerance.
    Aligned,
    /// No valid message within the watchdog timeout.
    LinkStale,
    /// The peer is gone (e.g. its liveliness token disappeared) or never appeared.
    LinkLost,
    /// Valid messages arrive again after a stale or lost link.
    LinkRestored,
    /// Tracking error beyond the fault tolerance.
    TrackingError,
    /// A joint position or velocity limit was violated.
    LimitViolation,
    /// Non-finite data in the inputs.
    NonFiniteData,
    /// The operator reset a fault.
    FaultReset,
    /// The peer station reports FAULT (e.g. the master sees the slave's state in FAULT).
    PeerFault,
    /// A brief gap in the link ended with the target beyond the alignment tolerance: back
    /// to ALIGNING instead of a jump (rule 5 of [`crate::link`]).
    GapRealign,
    /// The slave follows another master's session: this master is refused (see
    /// [`crate::session::MasterSession`]).
    SessionRefused,
}

impl TransitionReason {
    /// Lower snake-case name, e.g. `link_stale`.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::OperatorEngage => "operator_engage",
            Self::OperatorDisengage => "operator_disengage",
            Self::Aligned => "aligned",
            Self::LinkStale => "link_stale",
            Self::LinkLost => "link_lost",
            Self::LinkRestored => "link_restored",
            Self::TrackingError => "tracking_error",
            Self::LimitViolation => "limit_violation",
            Self::NonFiniteData => "non_finite_data",
            Self::FaultReset => "fault_reset",
            Self::PeerFault => "peer_fault",
            Self::GapRealign => "gap_realign",
            Self::SessionRefused => "session_refused",
        }
    }

    /// Whether this reason latches [`TeleopState::Fault`].
    #[must_use]
    pub const fn is_fault(self) -> bool {
        matches!(
            self,
            Self::TrackingError
                | Self::LimitViolation
                | Self::NonFiniteData
                | Self::PeerFault
                | Self::SessionRefused
        )
    }
}

impl fmt::Display for TransitionReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One state change, as listed in a station summary's `state_transitions`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Time of the step that made the transition, seconds.
    pub t_s: f64,
    /// State before.
    pub from: TeleopState,
    /// State after.
    pub to: TeleopState,
    /// Why.
    pub reason: TransitionReason,
}

/// Link health as seen by the station (from a [`crate::link::LinkMonitor`] and the peer's
/// liveliness).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkStatus {
    /// A valid message arrived within the HOLD budget (fresh, or coasting).
    Ok,
    /// The last valid message is older than the HOLD budget.
    Stale,
    /// The peer is known to be gone, or nothing was ever received.
    Lost,
}

impl LinkStatus {
    /// Lower-case name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Stale => "stale",
            Self::Lost => "lost",
        }
    }

    /// Whether the link is usable.
    #[must_use]
    pub const fn is_ok(self) -> bool {
        matches!(self, Self::Ok)
    }

    /// A link that is not ok is lost when the peer's liveliness token is gone (`peer_gone`).
    #[must_use]
    pub const fn or_lost_if(self, peer_gone: bool) -> Self {
        match self {
            Self::Ok => Self::Ok,
            _ if peer_gone => Self::Lost,
            other => other,
        }
    }

    /// The worse of two links' statuses (lost over stale over ok): what a state machine that
    /// depends on both must see.
    #[must_use]
    pub const fn worse(self, other: Self) -> Self {
        match (self, other) {
            (Self::Ok, Self::Ok) => Self::Ok,
            (Self::Lost, _) | (_, Self::Lost) => Self::Lost,
            _ => Self::Stale,
        }
    }
}

/// Tolerances of the state machine (a station's `[teleop]` config table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopConfig {
    /// ALIGNING ends when the alignment error is at most this, metres.
    pub align_tolerance_m: f64,
    /// FAULT when the tracking error exceeds this, metres.
    pub tracking_fault_m: f64,
}

impl TeleopConfig {
    /// Default alignment tolerance: 2 mm.
    pub const DEFAULT_ALIGN_TOLERANCE_M: f64 = 0.002;
    /// Default tracking-error fault threshold: 5 cm.
    pub const DEFAULT_TRACKING_FAULT_M: f64 = 0.05;

    /// Checks that both tolerances are finite and positive.
    pub fn validate(&self) -> Result<(), TeleopConfigError> {
        for (name, value) in [
            ("align_tolerance_m", self.align_tolerance_m),
            ("tracking_fault_m", self.tracking_fault_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TeleopConfigError::NotPositive { name, value });
            }
        }
        Ok(())
    }
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            align_tolerance_m: Self::DEFAULT_ALIGN_TOLERANCE_M,
            tracking_fault_m: Self::DEFAULT_TRACKING_FAULT_M,
        }
    }
}

/// Invalid teleoperation or watchdog configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TeleopConfigError {
    /// A tolerance or timeout is not a finite positive number.
    #[error("`{name}` must be finite and > 0, got {value}")]
    NotPositive {
        /// Config field name.
        name: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// The transition log needs room for at least one entry.
    #[error("transition log capacity must be at least 1")]
    ZeroLogCapacity,
    /// The adaptive budget's ceiling is below the configured budget.
    #[error(
        "`link_rule.budget_max_ms` ({budget_max_ms}) must be finite and >= `watchdog_budget_ms` ({budget_ms})"
    )]
    BudgetMaxBelowBudget {
        /// The configured budget, ms.
        budget_ms: f64,
        /// The rejected ceiling, ms.
        budget_max_ms: f64,
    },
}

/// Everything the state machine looks at on one tick. Commands are edges (true on the tick
/// the command arrives); the rest are levels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeleopInput {
    /// Operator engage command arrived.
    pub engage: bool,
    /// Operator disengage command arrived.
    pub disengage: bool,
    /// Operator fault-reset command arrived.
    pub fault_reset: bool,
    /// Clutch is pressed (the master moves, the slave stays).
    pub clutch_pressed: bool,
    /// Link health.
    pub link: LinkStatus,
    /// Distance between the slave and the master's mapped pose, metres.
    pub alignment_error_m: f64,
    /// Distance between the slave and its commanded pose, metres.
    pub tracking_error_m: f64,
    /// A joint limit was violated.
    pub limit_violation: bool,
    /// Some input data (positions, setpoints, matrices) was not finite.
    pub non_finite: bool,
    /// The peer station reports FAULT (a level: true for as long as it does).
    pub peer_fault: bool,
    /// A gap in the link ended with the target beyond the alignment tolerance (an edge): from
    /// ENABLED, back to ALIGNING.
    pub realign: bool,
    /// The peer follows another station's session (a level): the master is refused.
    pub session_refused: bool,
}

impl Default for TeleopInput {
    /// No command, clutch released, link ok, zero errors.
    fn default() -> Self {
        Self {
            engage: false,
            disengage: false,
            fault_reset: false,
            clutch_pressed: false,
            link: LinkStatus::Ok,
            alignment_error_m: 0.0,
            tracking_error_m: 0.0,
            limit_violation: false,
            non_finite: false,
            peer_fault: false,
            realign: false,
            session_refused: false,
        }
    }
}

/// Bounded log of transitions, preallocated: appending never allocates. When full, the oldest
/// entry is dropped and counted.
#[derive(Debug, Clone)]
pub struct TransitionLog {
    entries: VecDeque<Transition>,
    capacity: usize,
    dropped: u64,
}

impl TransitionLog {
    /// A log with room for `capacity` (>= 1) transitions.
    pub fn with_capacity(capacity: usize) -> Result<Self, TeleopConfigError> {
        if capacity == 0 {
            return Err(TeleopConfigError::ZeroLogCapacity);
        }
        Ok(Self {
            entries: VecDeque::with_capacity(capacity),
            capacity,
            dropped: 0,
        })
    }

    /// Appends `t`, dropping the oldest entry when full.
    pub fn push(&mut self, t: Transition) {
        if self.entries.len() >= self.capacity {
            self.entries.pop_front();
            self.dropped += 1;
        }
        self.entries.push_back(t);
    }

    /// Transitions kept, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Transition> + '_ {
        self.entries.iter()
    }

    /// Copies the kept transitions into a `Vec` (allocates: not for the control thread).
    #[must_use]
    pub fn to_vec(&self) -> Vec<Transition> {
        self.entries.iter().copied().collect()
    }

    /// Number of transitions kept.
    #[must_use]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no transition was logged.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Oldest transitions dropped because the log was full.
    #[must_use]
    pub const fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Forgets every entry, keeping the allocation.
    pub fn clear(&mut self) {
        self.entries.clear();
        self.dropped = 0;
    }
}

/// The teleoperation state machine. Call [`TeleopMachine::step`] once per control tick.
///
/// At most one transition happens per step, chosen by priority: a fault condition, then
/// disengage, then fault reset, then the link, then engage, then alignment. Commands that do not
/// apply to the current state are ignored (e.g. engage while in FAULT: reset first).
///
/// ```
/// use protocol::TeleopState;
/// use teleop::machine::*;
///
/// let mut m = TeleopMachine::new(TeleopConfig::default());
/// let engage = TeleopInput { engage: true, alignment_error_m: 0.1, ..TeleopInput::default() };
/// assert_eq!(m.step(0.0, &engage).map(|t| t.to), Some(TeleopState::Aligning));
/// let aligned = TeleopInput { alignment_error_m: 0.001, ..TeleopInput::default() };
/// assert_eq!(m.step(0.5, &aligned).map(|t| t.reason), Some(TransitionReason::Aligned));
/// let stale = TeleopInput { link: LinkStatus::Stale, ..TeleopInput::default() };
/// let t = m.step(0.6, &stale).unwrap();
/// assert_eq!((t.from.as_str(), t.to.as_str(), t.reason.as_str()), ("enabled", "hold", "link_stale"));
/// // The link returns: back through ALIGNING, never straight to ENABLED.
/// assert_eq!(m.step(0.7, &aligned).map(|t| t.to), Some(TeleopState::Aligning));
/// ```
#[derive(Debug, Clone)]
pub struct TeleopMachine {
    config: TeleopConfig,
    state: TeleopState,
    since_s: f64,
    last_fault: Option<TransitionReason>,
    hold_reason: Option<TransitionReason>,
    log: TransitionLog,
    total_transitions: u64,
}

impl TeleopMachine {
    /// Default transition-log capacity.
    pub const DEFAULT_LOG_CAPACITY: usize = 1024;

    /// A machine in DISABLED with the default log capacity. Use [`Self::try_new`] to validate an
    /// untrusted config.
    #[must_use]
    pub fn new(config: TeleopConfig) -> Self {
        Self::build(config, Self::DEFAULT_LOG_CAPACITY)
    }

    /// A machine in DISABLED after validating `config`; `log_capacity` transitions are kept.
    pub fn try_new(config: TeleopConfig, log_capacity: usize) -> Result<Self, TeleopConfigError> {
        config.validate()?;
        if log_capacity == 0 {
            return Err(TeleopConfigError::ZeroLogCapacity);
        }
        Ok(Self::build(config, log_capacity))
    }

    fn build(config: TeleopConfig, log_capacity: usize) -> Self {
        let capacity = log_capacity.max(1);
        Self {
            config,
            state: TeleopState::Disabled,
            since_s: 0.0,
            last_fault: None,
            hold_reason: None,
            log: TransitionLog {
                entries: VecDeque::with_capacity(capacity),
                capacity,
                dropped: 0,
            },
            total_transitions: 0,
        }
    }

    /// Current state.
    #[must_use]
    pub const fn state(&self) -> TeleopState {
        self.state
    }

    /// Time of the last transition (0 before any), seconds.
    #[must_use]
    pub const fn since_s(&self) -> f64 {
        self.since_s
    }

    /// The reason that latched the current (or last) fault.
    #[must_use]
    pub const fn last_fault(&self) -> Option<TransitionReason> {
        self.last_fault
    }

    /// Why the machine is in HOLD (`link_stale` or `link_lost`), if it is.
    #[must_use]
    pub const fn hold_reason(&self) -> Option<TransitionReason> {
        match self.state {
            TeleopState::Hold => self.hold_reason,
            _ => None,
        }
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &TeleopConfig {
        &self.config
    }

    /// Transitions so far (bounded; see [`TransitionLog`]).
    #[must_use]
    pub const fn log(&self) -> &TransitionLog {
        &self.log
    }

    /// Total number of transitions, including those dropped from the log.
    #[must_use]
    pub const fn total_transitions(&self) -> u64 {
        self.total_transitions
    }

    /// The fault condition present in `input`, if any (non-finite first, then limits, then
    /// tracking error, then a peer fault). A non-finite error value counts as non-finite data.
    /// In DISABLED the tracking and alignment errors and the peer's fault are not looked at
    /// (nothing is commanded; engaging with a faulted peer goes to ALIGNING, then FAULT).
    #[must_use]
    pub fn fault_condition(&self, input: &TeleopInput) -> Option<TransitionReason> {
        // Tracking error matters once engaged, and in FAULT so that a reset is refused while
        // the error persists.
        let tracking_checked = self.state.is_engaged() || self.state == TeleopState::Fault;
        let alignment_checked = self.state == TeleopState::Aligning;
        if input.non_finite
            || (tracking_checked && !input.tracking_error_m.is_finite())
            || (alignment_checked && !input.alignment_error_m.is_finite())
        {
            Some(TransitionReason::NonFiniteData)
        } else if input.limit_violation {
            Some(TransitionReason::LimitViolation)
        } else if tracking_checked && input.tracking_error_m > self.config.tracking_fault_m {
            Some(TransitionReason::TrackingError)
        } else if tracking_checked && input.peer_fault {
            // Checked in FAULT too, so that a reset is refused while the peer still reports it.
            Some(TransitionReason::PeerFault)
        } else if input.session_refused {
            // In every state: a refused master must not engage, and a reset is refused while
            // the slave follows another master.
            Some(TransitionReason::SessionRefused)
        } else {
            None
        }
    }

    fn link_reason(link: LinkStatus) -> TransitionReason {
        match link {
            LinkStatus::Lost => TransitionReason::LinkLost,
            LinkStatus::Ok | LinkStatus::Stale => TransitionReason::LinkStale,
        }
    }

    /// Advances one tick at time `t_s`; returns the transition made, if any (it is also
    /// appended to [`Self::log`]). Never allocates.
    pub fn step(&mut self, t_s: f64, input: &TeleopInput) -> Option<Transition> {
        use TeleopState as S;
        use TransitionReason as R;

        let next = if let Some(fault) = self.fault_condition(input) {
            // Latched: a fault condition while already in FAULT changes nothing.
            (self.state != S::Fault).then_some((S::Fault, fault))
        } else {
            match self.state {
                S::Fault => input.fault_reset.then_some((S::Disabled, R::FaultReset)),
                S::Disabled => {
                    (input.engage && input.link.is_ok()).then_some((S::Aligning, R::OperatorEngage))
                }
                S::Aligning | S::Enabled | S::Hold if input.disengage => {
                    Some((S::Disabled, R::OperatorDisengage))
                }
                S::Aligning | S::Enabled if !input.link.is_ok() => {
                    Some((S::Hold, Self::link_reason(input.link)))
                }
                S::Hold => input.link.is_ok().then_some((S::Aligning, R::LinkRestored)),
                S::Aligning => (!input.clutch_pressed
                    && input.alignment_error_m <= self.config.align_tolerance_m)
                    .then_some((S::Enabled, R::Aligned)),
                S::Enabled => input.realign.then_some((S::Aligning, R::GapRealign)),
            }
        };
        let (to, reason) = next?;
        let transition = Transition {
            t_s,
            from: self.state,
            to,
            reason,
        };
        self.state = to;
        self.since_s = t_s;
        if reason.is_fault() {
            self.last_fault = Some(reason);
        }
        if to == S::Hold {
            self.hold_reason = Some(reason);
        }
        self.total_transitions += 1;
        self.log.push(transition);
        Some(transition)
    }
}

/// Clutch: while pressed the slave setpoint stays frozen; on release the offset between the
/// master's mapped pose and the frozen setpoint is re-taken, so the setpoint continues from
/// where it was instead of jumping (`setpoint = master_mapped - offset`).
///
/// Generic over the dimension `N` (3 for a position, 2 for a planar task).
///
/// ```
/// use teleop::machine::Clutch;
///
/// let mut c = Clutch::<2>::new();
/// assert_eq!(c.update(false, [1.0, 0.0]).unwrap(), [1.0, 0.0]);
/// assert_eq!(c.update(true, [5.0, 5.0]).unwrap(), [1.0, 0.0]); // frozen while pressed
/// assert_eq!(c.update(false, [5.0, 5.0]).unwrap(), [1.0, 0.0]); // released: no jump
/// assert_eq!(c.update(false, [6.0, 5.0]).unwrap(), [2.0, 0.0]); // then follows the motion
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clutch<const N: usize> {
    offset: [f64; N],
    setpoint: Option<[f64; N]>,
    pressed: bool,
}

/// A clutch input contained a non-finite coordinate; the clutch state was left unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("non-finite coordinate in clutch input")]
#[non_exhaustive]
pub struct NonFiniteInput;

impl<const N: usize> Default for Clutch<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Clutch<N> {
    /// Released, zero offset.
    #[must_use]
    pub const fn new() -> Self {
        Self {
            offset: [0.0; N],
            setpoint: None,
            pressed: false,
        }
    }

    /// Whether the clutch is pressed.
    #[must_use]
    pub const fn is_pressed(&self) -> bool {
        self.pressed
    }

    /// Current offset `master_mapped - setpoint`.
    #[must_use]
    pub const fn offset(&self) -> [f64; N] {
        self.offset
    }

    /// Last setpoint returned, if any.
    #[must_use]
    pub const fn setpoint(&self) -> Option<[f64; N]> {
        self.setpoint
    }

    /// Back to released with a zero offset and no setpoint.
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Re-takes the offset so that `master_mapped` maps to `setpoint` now (e.g. when ENABLED
    /// starts, so the residual alignment error does not show up as a step).
    pub fn retake(
        &mut self,
        master_mapped: [f64; N],
        setpoint: [f64; N],
    ) -> Result<(), NonFiniteInput> {
        if !all_finite(&master_mapped) || !all_finite(&setpoint) {
            return Err(NonFiniteInput);
        }
        for i in 0..N {
            self.offset[i] = master_mapped[i] - setpoint[i];
        }
        self.setpoint = Some(setpoint);
        Ok(())
    }

    /// One tick: returns the slave setpoint for the master's mapped pose. Non-finite input
    /// changes nothing and returns an error (report it to the state machine as non-finite).
    pub fn update(
        &mut self,
        pressed: bool,
        master_mapped: [f64; N],
    ) -> Result<[f64; N], NonFiniteInput> {
        if !all_finite(&master_mapped) {
            return Err(NonFiniteInput);
        }
        let following = sub(master_mapped, self.offset);
        let setpoint = match (pressed, self.pressed, self.setpoint) {
            // Pressed: hold the last setpoint (or the current one if there was none yet).
            (true, _, Some(frozen)) => frozen,
            (true, _, None) => following,
            // Just released: re-take the offset so the setpoint continues from the frozen one.
            (false, true, Some(frozen)) => {
                self.offset = sub(master_mapped, frozen);
                frozen
            }
            (false, _, _) => following,
        };
        self.pressed = pressed;
        self.setpoint = Some(setpoint);
        Ok(setpoint)
    }
}

fn all_finite<const N: usize>(v: &[f64; N]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn sub<const N: usize>(a: [f64; N], b: [f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    for i in 0..N {
        out[i] = a[i] - b[i];
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use TeleopState as S;
    use TransitionReason as R;

    fn input() -> TeleopInput {
        TeleopInput::default()
    }

    fn engaged_enabled() -> TeleopMachine {
        let mut m = TeleopMachine::new(TeleopConfig::default());
        m.step(
            0.0,
            &TeleopInput {
                engage: true,
                alignment_error_m: 0.5,
                ..input()
            },
        );
        m.step(0.1, &input());
        assert_eq!(m.state(), S::Enabled);
        m
    }

    #[test]
    fn names_are_lower_case_and_match_serde() {
        let all = [S::Disabled, S::Aligning, S::Enabled, S::Hold, S::Fault];
        let names: Vec<_> = all.iter().map(|s| s.as_str()).collect();
        assert_eq!(names, ["disabled", "aligning", "enabled", "hold", "fault"]);
        for s in all {
            assert_eq!(
                serde_json::to_value(s).unwrap(),
                serde_json::json!(s.as_str())
            );
        }
        for r in [
            R::OperatorEngage,
            R::OperatorDisengage,
            R::Aligned,
            R::LinkStale,
            R::LinkLost,
            R::LinkRestored,
            R::TrackingError,
            R::LimitViolation,
            R::NonFiniteData,
            R::FaultReset,
            R::PeerFault,
            R::GapRealign,
        ] {
            assert_eq!(
                serde_json::to_value(r).unwrap(),
                serde_json::json!(r.as_str())
            );
        }
        let t = Transition {
            t_s: 1.5,
            from: S::Enabled,
            to: S::Hold,
            reason: R::LinkStale,
        };
        assert_eq!(
            serde_json::to_value(t).unwrap(),
            serde_json::json!({"t_s": 1.5, "from": "enabled", "to": "hold", "reason": "link_stale"})
        );
    }

    #[test]
    fn engage_requires_link() {
        let mut m = TeleopMachine::new(TeleopConfig::default());
        for link in [LinkStatus::Stale, LinkStatus::Lost] {
            let i = TeleopInput {
                engage: true,
                link,
                ..input()
            };
            assert_eq!(m.step(0.0, &i), None);
            assert_eq!(m.state(), S::Disabled);
        }
    }

    #[test]
    fn aligning_waits_for_tolerance_and_clutch_release() {
        let mut m = TeleopMachine::new(TeleopConfig::default());
        let t = m
            .step(
                0.0,
                &TeleopInput {
                    engage: true,
                    alignment_error_m: 0.3,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Disabled, S::Aligning, R::OperatorEngage)
        );
        // Still far: stays aligning (even though the engage command already happened).
        let far = TeleopInput {
            alignment_error_m: 0.01,
            ..input()
        };
        assert_eq!(m.step(0.1, &far), None);
        // Within tolerance but clutched: still aligning.
        let clutched = TeleopInput {
            alignment_error_m: 0.001,
            clutch_pressed: true,
            ..input()
        };
        assert_eq!(m.step(0.2, &clutched), None);
        let near = TeleopInput {
            alignment_error_m: 0.002,
            ..input()
        };
        let t = m.step(0.3, &near).unwrap();
        assert_eq!((t.t_s, t.to, t.reason), (0.3, S::Enabled, R::Aligned));
    }

    #[test]
    fn link_loss_holds_with_reason_and_returns_through_aligning() {
        for (link, reason) in [
            (LinkStatus::Stale, R::LinkStale),
            (LinkStatus::Lost, R::LinkLost),
        ] {
            let mut m = engaged_enabled();
            let t = m.step(1.0, &TeleopInput { link, ..input() }).unwrap();
            assert_eq!((t.from, t.to, t.reason), (S::Enabled, S::Hold, reason));
            assert_eq!(m.hold_reason(), Some(reason));
            // Stays in hold while the link is down.
            assert_eq!(m.step(1.1, &TeleopInput { link, ..input() }), None);
            // Link back, even perfectly aligned: ALIGNING first, never straight to ENABLED.
            let t = m.step(1.2, &input()).unwrap();
            assert_eq!(
                (t.from, t.to, t.reason),
                (S::Hold, S::Aligning, R::LinkRestored)
            );
            let t = m.step(1.3, &input()).unwrap();
            assert_eq!(t.to, S::Enabled);
            assert_eq!(m.hold_reason(), None);
        }
    }

    #[test]
    fn gap_realign_goes_back_to_aligning_from_enabled_only() {
        let mut m = engaged_enabled();
        let realign = TeleopInput {
            realign: true,
            ..input()
        };
        let t = m.step(1.0, &realign).unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Enabled, S::Aligning, R::GapRealign)
        );
        // Ignored outside ENABLED; ALIGNING ends as usual.
        assert_eq!(
            m.step(
                1.1,
                &TeleopInput {
                    alignment_error_m: 1.0,
                    ..realign
                }
            ),
            None
        );
        assert_eq!(m.step(1.2, &input()).map(|t| t.to), Some(S::Enabled));
        // A stale link wins over a realign.
        let t = m
            .step(
                1.3,
                &TeleopInput {
                    link: LinkStatus::Stale,
                    ..realign
                },
            )
            .unwrap();
        assert_eq!(t.to, S::Hold);
    }

    #[test]
    fn aligning_also_holds_on_link_loss() {
        let mut m = TeleopMachine::new(TeleopConfig::default());
        m.step(
            0.0,
            &TeleopInput {
                engage: true,
                alignment_error_m: 1.0,
                ..input()
            },
        );
        let t = m
            .step(
                0.1,
                &TeleopInput {
                    link: LinkStatus::Stale,
                    alignment_error_m: 0.0,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!((t.from, t.to), (S::Aligning, S::Hold));
    }

    #[test]
    fn faults_latch_until_reset_then_disabled() {
        let cases = [
            (
                TeleopInput {
                    tracking_error_m: 0.051,
                    ..input()
                },
                R::TrackingError,
            ),
            (
                TeleopInput {
                    limit_violation: true,
                    ..input()
                },
                R::LimitViolation,
            ),
            (
                TeleopInput {
                    non_finite: true,
                    ..input()
                },
                R::NonFiniteData,
            ),
            (
                TeleopInput {
                    tracking_error_m: f64::NAN,
                    ..input()
                },
                R::NonFiniteData,
            ),
        ];
        for (bad, reason) in cases {
            let mut m = engaged_enabled();
            let t = m.step(2.0, &bad).unwrap();
            assert_eq!((t.from, t.to, t.reason), (S::Enabled, S::Fault, reason));
            assert_eq!(m.last_fault(), Some(reason));
            // Latched: good data, engage and disengage change nothing.
            for cmd in [
                input(),
                TeleopInput {
                    engage: true,
                    ..input()
                },
                TeleopInput {
                    disengage: true,
                    ..input()
                },
            ] {
                assert_eq!(m.step(2.1, &cmd), None);
                assert_eq!(m.state(), S::Fault);
            }
            // Reset while the condition persists: ignored.
            let reset_bad = TeleopInput {
                fault_reset: true,
                ..bad
            };
            assert_eq!(m.step(2.2, &reset_bad), None);
            // Reset with the condition cleared: DISABLED (not back to where it was).
            let t = m
                .step(
                    2.3,
                    &TeleopInput {
                        fault_reset: true,
                        ..input()
                    },
                )
                .unwrap();
            assert_eq!(
                (t.from, t.to, t.reason),
                (S::Fault, S::Disabled, R::FaultReset)
            );
        }
    }

    #[test]
    fn peer_fault_faults_aligning_enabled_and_hold_but_not_disabled() {
        let peer = TeleopInput {
            peer_fault: true,
            ..input()
        };
        // DISABLED: nothing is commanded, the peer's fault is not looked at.
        let mut m = TeleopMachine::new(TeleopConfig::default());
        assert_eq!(m.step(0.0, &peer), None);
        assert_eq!(m.state(), S::Disabled);
        assert_eq!(m.fault_condition(&peer), None);
        // ALIGNING.
        let t = m
            .step(
                0.1,
                &TeleopInput {
                    engage: true,
                    alignment_error_m: 1.0,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!(t.to, S::Aligning);
        let t = m.step(0.2, &peer).unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Aligning, S::Fault, R::PeerFault)
        );
        // ENABLED.
        let mut m = engaged_enabled();
        let t = m.step(1.0, &peer).unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Enabled, S::Fault, R::PeerFault)
        );
        assert_eq!(m.last_fault(), Some(R::PeerFault));
        assert!(R::PeerFault.is_fault());
        // HOLD (the link came back with the peer in FAULT: FAULT wins over link_restored).
        let mut m = engaged_enabled();
        m.step(
            1.0,
            &TeleopInput {
                link: LinkStatus::Stale,
                ..input()
            },
        );
        assert_eq!(m.state(), S::Hold);
        let t = m
            .step(
                1.1,
                &TeleopInput {
                    link: LinkStatus::Stale,
                    peer_fault: true,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!((t.from, t.to, t.reason), (S::Hold, S::Fault, R::PeerFault));
    }

    #[test]
    fn peer_fault_latches_until_reset_and_peer_cleared() {
        let mut m = engaged_enabled();
        let peer = TeleopInput {
            peer_fault: true,
            ..input()
        };
        m.step(1.0, &peer).unwrap();
        // A reset while the peer still reports FAULT is refused.
        let reset = TeleopInput {
            fault_reset: true,
            ..input()
        };
        assert_eq!(
            m.step(
                1.1,
                &TeleopInput {
                    peer_fault: true,
                    ..reset
                }
            ),
            None
        );
        assert_eq!(m.state(), S::Fault);
        // The peer clears, but without a reset the fault stays latched (engage, disengage and
        // good data change nothing).
        for i in [
            input(),
            TeleopInput {
                engage: true,
                ..input()
            },
            TeleopInput {
                disengage: true,
                ..input()
            },
        ] {
            assert_eq!(m.step(1.2, &i), None);
            assert_eq!(m.state(), S::Fault);
        }
        // Reset with the peer cleared: DISABLED, then an engage goes through ALIGNING.
        let t = m.step(1.3, &reset).unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Fault, S::Disabled, R::FaultReset)
        );
        let t = m
            .step(
                1.4,
                &TeleopInput {
                    engage: true,
                    alignment_error_m: 1.0,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!((t.from, t.to), (S::Disabled, S::Aligning));
        // Another local fault while the peer is faulted: a reset is refused until both clear.
        let mut m = engaged_enabled();
        m.step(
            2.0,
            &TeleopInput {
                non_finite: true,
                ..input()
            },
        )
        .unwrap();
        assert_eq!(m.last_fault(), Some(R::NonFiniteData));
        assert_eq!(
            m.step(
                2.1,
                &TeleopInput {
                    peer_fault: true,
                    ..reset
                }
            ),
            None
        );
        assert_eq!(m.step(2.2, &reset).map(|t| t.to), Some(S::Disabled));
    }

    #[test]
    fn faults_from_every_non_fault_state() {
        // Limits and non-finite data fault everywhere; tracking error only once engaged.
        let mut m = TeleopMachine::new(TeleopConfig::default());
        assert_eq!(
            m.step(
                0.0,
                &TeleopInput {
                    tracking_error_m: 1.0,
                    ..input()
                }
            ),
            None
        );
        let t = m
            .step(
                0.0,
                &TeleopInput {
                    limit_violation: true,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!((t.from, t.to), (S::Disabled, S::Fault));

        let mut m = engaged_enabled();
        m.step(
            1.0,
            &TeleopInput {
                link: LinkStatus::Lost,
                ..input()
            },
        );
        assert_eq!(m.state(), S::Hold);
        let t = m
            .step(
                1.1,
                &TeleopInput {
                    link: LinkStatus::Lost,
                    tracking_error_m: 0.2,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Hold, S::Fault, R::TrackingError)
        );
    }

    #[test]
    fn disengage_from_any_engaged_state() {
        let mut m = engaged_enabled();
        let off = TeleopInput {
            disengage: true,
            ..input()
        };
        let t = m.step(1.0, &off).unwrap();
        assert_eq!(
            (t.from, t.to, t.reason),
            (S::Enabled, S::Disabled, R::OperatorDisengage)
        );
        assert_eq!(m.step(1.1, &off), None);

        let mut m = engaged_enabled();
        m.step(
            1.0,
            &TeleopInput {
                link: LinkStatus::Stale,
                ..input()
            },
        );
        // Disengage wins over the link state in HOLD.
        let t = m
            .step(
                1.1,
                &TeleopInput {
                    disengage: true,
                    link: LinkStatus::Stale,
                    ..input()
                },
            )
            .unwrap();
        assert_eq!((t.from, t.to), (S::Hold, S::Disabled));
    }

    #[test]
    fn log_is_bounded_and_counts_drops() {
        let mut m = TeleopMachine::try_new(TeleopConfig::default(), 3).unwrap();
        let on = TeleopInput {
            engage: true,
            alignment_error_m: 1.0,
            ..input()
        };
        let off = TeleopInput {
            disengage: true,
            ..input()
        };
        for i in 0..5 {
            m.step(f64::from(i), if i % 2 == 0 { &on } else { &off });
        }
        assert_eq!(m.total_transitions(), 5);
        assert_eq!(m.log().len(), 3);
        assert_eq!(m.log().dropped(), 2);
        let times: Vec<f64> = m.log().iter().map(|t| t.t_s).collect();
        assert_eq!(times, [2.0, 3.0, 4.0]);
    }

    #[test]
    fn config_validation_and_serde() {
        assert!(TeleopConfig::default().validate().is_ok());
        let bad = TeleopConfig {
            align_tolerance_m: -1.0,
            ..TeleopConfig::default()
        };
        assert!(matches!(
            TeleopMachine::try_new(bad, 8),
            Err(TeleopConfigError::NotPositive {
                name: "align_tolerance_m",
                ..
            })
        ));
        assert!(TeleopMachine::try_new(TeleopConfig::default(), 0).is_err());
        assert!(serde_json::from_str::<TeleopConfig>(r#"{"align_tol": 1}"#).is_err());
        let c: TeleopConfig = serde_json::from_str(r#"{"tracking_fault_m": 0.1}"#).unwrap();
        assert_eq!(c.align_tolerance_m, TeleopConfig::DEFAULT_ALIGN_TOLERANCE_M);
    }

    #[test]
    fn clutch_freezes_and_retakes_offset_without_jump() {
        let mut c = Clutch::<3>::new();
        assert_eq!(c.update(false, [0.1, 0.2, 0.3]).unwrap(), [0.1, 0.2, 0.3]);
        // Press and move the master a lot: setpoint frozen.
        for k in 0..10 {
            let m = [0.1 + 0.01 * f64::from(k), 0.2, 0.3];
            assert_eq!(c.update(true, m).unwrap(), [0.1, 0.2, 0.3]);
        }
        assert!(c.is_pressed());
        // Release far away: the setpoint does not jump.
        let sp = c.update(false, [0.5, 0.0, 0.3]).unwrap();
        assert_eq!(sp, [0.1, 0.2, 0.3]);
        let off = c.offset();
        assert!((off[0] - 0.4).abs() < 1e-12 && (off[1] + 0.2).abs() < 1e-12);
        // Then it follows master motion one-to-one with the new offset.
        let sp = c.update(false, [0.51, 0.0, 0.3]).unwrap();
        assert!((sp[0] - 0.11).abs() < 1e-12 && (sp[1] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn clutch_rejects_non_finite_without_changing_state() {
        let mut c = Clutch::<2>::new();
        c.update(false, [1.0, 1.0]).unwrap();
        let before = c;
        assert_eq!(c.update(false, [f64::NAN, 0.0]), Err(NonFiniteInput));
        assert_eq!(
            c.retake([0.0, f64::INFINITY], [0.0, 0.0]),
            Err(NonFiniteInput)
        );
        assert_eq!(c, before);
        c.retake([1.0, 1.0], [0.9, 1.0]).unwrap();
        let sp = c.update(false, [1.0, 1.0]).unwrap();
        assert!((sp[0] - 0.9).abs() < 1e-12);
        c.reset();
        assert_eq!(c.offset(), [0.0, 0.0]);
    }

    #[test]
    fn clutch_pressed_before_any_setpoint_freezes_current_pose() {
        let mut c = Clutch::<1>::new();
        assert_eq!(c.update(true, [2.0]).unwrap(), [2.0]);
        assert_eq!(c.update(true, [3.0]).unwrap(), [2.0]);
        assert_eq!(c.update(false, [4.0]).unwrap(), [2.0]);
    }
}
