//! What a matrix run reports: per scenario its parameters, the metrics measured from the
//! stations' recordings and summaries, the checks of the expected behaviour and the verdict,
//! and the timeline the plots draw. `report.json` is [`Report`] serialized; the timelines go
//! to `timelines/<scenario>.json` beside it.

use serde::{Deserialize, Serialize};

use crate::scenario::Scenario;

/// A whole matrix run (`report.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The tool and its version, e.g. `teleop-lab 0.1.0`.
    pub tool: String,
    /// When the run started, UTC, RFC 3339 (e.g. `2026-12-19T18:40:00Z`).
    pub started_utc: String,
    /// `--quick`.
    pub quick: bool,
    /// The timing margins the checks used (the targets, or room for a loaded host).
    pub margins: crate::metrics::Margins,
    /// The machine it ran on, and its own timing baseline.
    pub machine: Machine,
    /// Every scenario, in the order run.
    pub scenarios: Vec<ScenarioReport>,
    /// Scenarios whose verdict passed / failed.
    pub passed: usize,
    /// See [`Self::passed`].
    pub failed: usize,
}

/// The machine and its baseline, measured in the same run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Machine {
    /// Host name.
    pub host: String,
    /// CPUs this process may use.
    pub cpus: usize,
    /// `uname -r`.
    pub kernel: String,
    /// A bare 1 kHz sleep loop's lateness before the first scenario, us.
    pub bare_loop_before: LoopBaseline,
    /// The same after the last scenario.
    pub bare_loop_after: LoopBaseline,
}

/// A bare 1 kHz sleep loop's lateness.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct LoopBaseline {
    /// Seconds measured.
    pub duration_s: f64,
    /// Median lateness, us.
    pub p50_us: f64,
    /// 99th percentile, us.
    pub p99_us: f64,
    /// Largest, us.
    pub max_us: f64,
}

/// One scenario's result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScenarioReport {
    /// The scenario's name and parameters (`name`, `transport`, `mode`, `link`, `faults`, ...).
    #[serde(flatten)]
    pub scenario: Scenario,
    /// What was measured.
    pub metrics: Metrics,
    /// Each expected behaviour checked.
    pub checks: Vec<Check>,
    /// `pass` when every check passed, `fail` otherwise, `error` when the run itself failed
    /// (a station did not start or stop; `error` says why).
    pub verdict: Verdict,
    /// Why the run failed, for `error`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The files of the run, relative to the report's directory (summaries, recordings, logs)
    /// when kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub files: Option<String>,
}

/// A scenario's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Every check passed.
    Pass,
    /// A check failed.
    Fail,
    /// The run could not be made or measured.
    Error,
}

/// One expected behaviour and whether it held.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Check {
    /// What is expected, e.g. `no HOLD once ENABLED`.
    pub expect: String,
    /// Whether it held.
    pub pass: bool,
    /// What was measured, e.g. `0 HOLD entries`.
    pub measured: String,
}

/// Mean and max of a distance, m.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct MeanMax {
    /// Mean.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

/// Messages as the slave saw them: the setpoints sent from the slave's first ENABLED to a
/// second before the last one (after a restart of a station, summed over its runs).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Messages {
    /// Setpoints the master sent (its recordings).
    pub sent: u64,
    /// Setpoints never received by the slave, neither accepted nor rejected.
    pub lost: u64,
    /// Received again after they had been received.
    pub duplicated: u64,
    /// Received after a newer one.
    pub reordered: u64,
    /// Rejected by the slave's receive gate as stale (queued behind an outage).
    pub stale_rejected: u64,
}

/// What one scenario measured. Times are ms, distances m; `NaN`-free: a metric that has no
/// event to measure (no outage: no detection time) is 0 and its count says so.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Metrics {
    /// The slave's position against the master's command at the same instant (what the
    /// master sent last), while the slave was ENABLED: the delay's lag included.
    pub tracking_error_m: MeanMax,
    /// The slave's position against the command it had (its own summary's tracking error).
    pub slave_tracking_error_m: MeanMax,
    /// The master's mean command speed while the slave was ENABLED, m/s.
    pub command_speed_mps: f64,
    /// The configured one-way delay toward the slave, time-averaged over the same span, ms.
    pub delay_ms_mean: f64,
    /// `command_speed_mps x delay`: what the lag alone would give, m.
    pub speed_x_delay_m: f64,
    /// The operator's effort `int F_h . xdot dt` on the master while it was ENABLED, J.
    pub effort_j: f64,
    /// Seconds the slave was ENABLED.
    pub enabled_s: f64,
    /// Seconds the slave spent in HOLD after it first was ENABLED.
    pub hold_s: f64,
    /// HOLD entries of the slave after it first was ENABLED.
    pub hold_entries: u32,
    /// HOLD entries of the slave outside every fault's window (the fault's span plus 1 s)
    /// that no late delivery explains: the stations held although the setpoints came in time.
    pub false_holds: u32,
    /// HOLD entries outside the faults' windows around which a setpoint arrived later than
    /// the link's configured delay and jitter bound by about the HOLD budget, or before
    /// which the master sent nothing for that long: the host (the relay's or the stations'
    /// threads descheduled) stalled the delivery or the sender, and the slave rightly held.
    /// Counted apart from [`Self::false_holds`].
    pub host_holds: u32,
    /// How much later than the configured delay (and jitter bound) the relay itself
    /// forwarded a batch toward the slave at worst, ms (its summary).
    pub relay_late_ms: f64,
    /// Faults that broke the link for longer than the HOLD budget.
    pub faults: u32,
    /// The longest time from a fault's start to the slave's HOLD, ms.
    pub detect_ms_max: f64,
    /// The most a HOLD came later than the link rule promises, ms: the budget in force,
    /// counted from the last setpoint that arrived (it may have been on the way when the
    /// fault began), plus the watching station's own loop stall then (a stalled loop
    /// decides late). Checked against the margin; 0 when every HOLD came in time.
    pub detect_late_ms_max: f64,
    /// The watching station's loop stall around those HOLDs at its largest, ms (what
    /// [`Self::detect_late_ms_max`] allowed for it).
    pub detect_stall_ms_max: f64,
    /// The longest time from the link's return (end of an outage, SIGCONT, restart) to the
    /// slave's ENABLED, ms.
    pub recovery_ms_max: f64,
    /// The same to the slave leaving HOLD (ALIGNING or ENABLED: its re-arming, before the
    /// alignment motion), ms.
    pub rearm_ms_max: f64,
    /// HOLDs that did not end before the run did.
    pub unrecovered: u32,
    /// The largest step of the slave's position between two recorded cycles in the 0.5 s
    /// after leaving HOLD, m.
    pub resume_jump_m_max: f64,
    /// The farthest the slave moved from where it was at HOLD entry while in HOLD, m.
    pub drift_m_max: f64,
    /// The setpoints' messages as the slave saw them.
    pub messages: Messages,
    /// Setpoints accepted while the slave was ENABLED or ALIGNING whose time on the way
    /// exceeded what the staleness rule allows over the link's configured delay: must be 0.
    pub stale_applied: u64,
    /// The largest time on the way of a setpoint the slave accepted, ms.
    pub transit_ms_max: f64,
    /// The slave's playout delay at its largest, ms.
    pub playout_ms_max: f64,
    /// The slave's HOLD budget at its largest, ms.
    pub budget_ms_max: f64,
    /// Round trip, setpoint to acknowledging slave state, the master's summary median, ms.
    pub rtt_ms_p50: f64,
}

/// What a scenario's timeline plot draws (`timelines/<scenario>.json`): the slave's state, the
/// link delay configured and measured, the tracking error, and the faults.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Timeline {
    /// Scenario name.
    pub name: String,
    /// Seconds since the master started (the first one, after a restart).
    pub t_s: Vec<f64>,
    /// The slave's state at `t_s` (`init`, `aligning`, `enabled`, `hold`, `fault`, `off`
    /// while no slave runs), one per sample.
    pub state: Vec<String>,
    /// Tracking error against the master's command at that instant, `(s, m)`; cycles
    /// without a known command are left out.
    pub tracking_error_m: Vec<(f64, f64)>,
    /// Accepted setpoints' time on the way, `(arrival s, ms)`, decimated.
    pub transit_ms: Vec<(f64, f64)>,
    /// The configured one-way delay toward the slave, `(s, ms)`, a step function.
    pub configured_delay_ms: Vec<(f64, f64)>,
    /// Each fault's span, `[start_s, end_s]`, and its label.
    pub faults: Vec<(f64, f64, String)>,
}
