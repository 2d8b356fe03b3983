//! From a run's files to its metrics, checks and timeline.
//!
//! Everything is measured on the UNIX time axis of the one host the run used: a setpoint's
//! time on the way is its arrival (the slave's recording) minus its `sent_ns` (the master's
//! clock, the same clock), exactly; the scenario's t = 0 is the first master's start.
//!
//! **Windows.** The analysis covers the slave's first ENABLED to the last setpoint a master
//! sent (after that the master has stopped, and the slave rightly HOLDs). A HOLD entry
//! belongs to a fault when it falls in the fault's window: from its first action to one
//! second after the later of its last action and the slave's next ENABLED. Any other HOLD
//! entry is a host HOLD when, within 100 ms of it, a setpoint arrived later than the link's
//! configured delay and jitter bound by about the HOLD budget (budget - 3 ms - the largest
//! playout delay, at least 5 ms): the relay's model adds nothing beyond those, so the extra
//! came from the host (the relay's or the stations' threads descheduled), and the slave was
//! right to hold. The rest are false HOLDs: the slave held although its setpoints came in
//! time.
//!
//! **Staleness, checked independently.** The slave's gate rejects a setpoint that took more
//! than 50 ms longer than the fastest recent ones. The lab counts as `stale_applied` every
//! setpoint the slave accepted while ENABLED or ALIGNING whose time on the way exceeded the
//! link's configured one-way delay (its largest over the second before the setpoint was
//! sent, which covers a stream queued behind a step down), plus the jitter's practical bound
//! ([`crate::scenario::Jitter::bound_ms`]), plus those 50 ms, plus 5 ms for the host.

use anyhow::Result;

use crate::recording::{self, Change, MasterRecording, SlaveCycle, SlaveRecording, State};
use crate::report::{Check, MeanMax, Messages, Metrics, Timeline};
use crate::run::RunFiles;
use crate::scenario::{Expect, Fault, Scenario};

/// The slave gate's staleness bound, ms (`slave-station`'s `SETPOINT_MAX_EXTRA_DELAY`).
pub const STALE_MS: f64 = 50.0;
/// Allowance for the host on top of it, ms.
const HOST_MS: f64 = 5.0;
/// How long after the link's return the pair must be back (plus the alignment), ms: the
/// target (`Margins::TARGETS`).
pub const RECOVERY_MS: f64 = 300.0;

/// The timing margins a run is judged with: the targets themselves, or the same checks with
/// room for a host made noisy on purpose (`cargo test` runs under `noisy-host` in CI, and a
/// test must not pass or fail by the machine's timing luck). The report says which.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Margins {
    /// Link back -> re-armed, at most, ms.
    pub recovery_ms: f64,
    /// Allowance for detecting a fault on top of what the link rule promises (the budget
    /// from the last setpoint in, decided on the next cycle however late it ran), ms.
    pub detect_ms: f64,
}

impl Margins {
    /// The targets (the matrix report).
    pub const TARGETS: Self = Self {
        recovery_ms: RECOVERY_MS,
        detect_ms: 10.0,
    };
    /// Room for a loaded host: twice the recovery target, 30 ms over the promise.
    pub const UNDER_LOAD: Self = Self {
        recovery_ms: 2.0 * RECOVERY_MS,
        detect_ms: 30.0,
    };
}
/// A restarted station must be back within this (its start-up, zenoh session, warm-up and
/// alignment included), ms.
pub const RESTART_RECOVERY_MS: f64 = 10_000.0;
/// The largest step of the slave between two recorded cycles (at most 5 ms apart) after a
/// resume that is still motion, not a jump: the slave closes a gap at `align_speed`
/// (0.05 m/s) plus the command's speed, 0.05-0.1 mm per 1 ms cycle; ten times that.
pub const JUMP_M: f64 = 0.001;
/// How far the slave may move while it HOLDs (it is held by its position loop), m.
pub const DRIFT_M: f64 = 0.001;

/// What a run measured: the metrics, the checks against the scenario's expectation, the
/// timeline.
pub struct Measured {
    /// The metrics.
    pub metrics: Metrics,
    /// The checks.
    pub checks: Vec<Check>,
    /// The timeline.
    pub timeline: Timeline,
}

fn s_of(ns: u64, t0: u64) -> f64 {
    (i128::from(ns) - i128::from(t0)) as f64 * 1e-9
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The slave's state changes over the whole run, the killed spans marked `Off`.
/// The records of every run of a station (a restart makes two), in time order by `key`.
fn merged<R, T: Copy>(runs: &[R], part: impl Fn(&R) -> &[T], key: impl Fn(&T) -> u64) -> Vec<T> {
    let mut out: Vec<T> = runs.iter().flat_map(|r| part(r).iter().copied()).collect();
    out.sort_by_key(key);
    out
}

fn slave_changes(files: &RunFiles, slaves: &[SlaveRecording]) -> Vec<Change> {
    let mut out = merged(slaves, |s| &s.changes, |c| c.unix_ns);
    for a in &files.applied {
        if let Fault::RestartSlave { .. } = a.fault {
            out.push(Change {
                unix_ns: a.start_unix_ns,
                to: State::Off,
            });
        }
    }
    for inst in files.slaves.iter().skip(1) {
        out.push(Change {
            unix_ns: inst.started_unix_ns,
            to: State::Init,
        });
    }
    out.sort_by_key(|c| c.unix_ns);
    out
}

fn state_at(changes: &[Change], t: u64) -> State {
    match changes.partition_point(|c| c.unix_ns <= t) {
        0 => State::Init,
        i => changes[i - 1].to,
    }
}

/// The first change at or after `t` into one of `to`.
fn first_after(changes: &[Change], t: u64, to: &[State]) -> Option<u64> {
    changes
        .iter()
        .find(|c| c.unix_ns >= t && to.contains(&c.to))
        .map(|c| c.unix_ns)
}

/// For each arrival (in time order), the fastest time on the way, ms, of the arrivals in the
/// `horizon_ns` after it (itself when there is none): what the link delivered right after.
fn fastest_transit_after_ms(arrivals: &[recording::Arrival], horizon_ns: u64) -> Vec<f64> {
    let transit = |a: &recording::Arrival| a.unix_ns.saturating_sub(a.sent_ns) as f64 * 1e-6;
    // A monotonic queue from the end: indices of increasing transit.
    let mut out = vec![0.0; arrivals.len()];
    let mut queue: std::collections::VecDeque<usize> = std::collections::VecDeque::new();
    for i in (0..arrivals.len()).rev() {
        let limit = arrivals[i].unix_ns.saturating_add(horizon_ns);
        while queue.back().is_some_and(|&j| arrivals[j].unix_ns > limit) {
            queue.pop_back();
        }
        out[i] = queue
            .back()
            .map_or(transit(&arrivals[i]), |&j| transit(&arrivals[j]));
        while queue
            .front()
            .is_some_and(|&j| transit(&arrivals[j]) >= transit(&arrivals[i]))
        {
            queue.pop_front();
        }
        queue.push_front(i);
    }
    out
}

/// The slave's HOLD budget in force at `t` (its last cycle before), ms.
fn budget_at(cycles: &[SlaveCycle], t: u64) -> f64 {
    cycles
        .get(cycles.partition_point(|c| c.unix_ns < t).saturating_sub(1))
        .map_or(0.0, |c| c.budget_ms)
}

/// The longest a station's loop stalled from `from` to `to` (UNIX ns), ms, from its cycles
/// (deadline, lateness ms) in time order: the largest lateness of a cycle run then, or the
/// largest time between two cycles' runs beyond the 1 ms period (a loop that skips missed
/// deadlines runs the next one on time, long after the last).
fn stall_ms(runs: &[(u64, f64)], from: u64, to: u64) -> f64 {
    let lo = runs.partition_point(|r| r.0 < from).saturating_sub(1);
    let hi = runs.partition_point(|r| r.0 <= to);
    let ran = |r: &(u64, f64)| r.0 as f64 * 1e-6 + r.1;
    let window = &runs[lo..hi.max(lo)];
    let late = window.iter().map(|r| r.1).fold(0.0, f64::max);
    let gap = window
        .windows(2)
        .map(|w| ran(&w[1]) - ran(&w[0]) - 1.0)
        .fold(0.0, f64::max);
    late.max(gap)
}

/// The longest the master sent no setpoint from `from` to `to` (UNIX ns), beyond the 1 ms
/// period, ms; `sent` in time order. The gaps reaching into the span from before and after
/// it count (a silence still going on at `to` ends with the next send).
fn sender_gap_ms(sent: &[recording::Sent], from: u64, to: u64) -> f64 {
    let lo = sent.partition_point(|x| x.sent_ns < from).saturating_sub(1);
    let hi = (sent.partition_point(|x| x.sent_ns <= to) + 1).min(sent.len());
    sent[lo..hi.max(lo)]
        .windows(2)
        .map(|w| (w[1].sent_ns.saturating_sub(w[0].sent_ns)) as f64 * 1e-6 - 1.0)
        .fold(0.0, f64::max)
}

/// Measures a run of `s`.
pub fn measure(s: &Scenario, files: &RunFiles, margins: Margins) -> Result<Measured> {
    let slaves: Vec<SlaveRecording> = files
        .slaves
        .iter()
        .map(|i| recording::read_slave(&i.recording))
        .collect::<Result<_>>()?;
    let masters: Vec<MasterRecording> = files
        .masters
        .iter()
        .map(|i| recording::read_master(&i.recording))
        .collect::<Result<_>>()?;
    let t0 = files.t0_unix_ns;
    let changes = slave_changes(files, &slaves);
    let master_changes = merged(&masters, |m| &m.changes, |c| c.unix_ns);
    let cycles = merged(&slaves, |s| &s.cycles, |c| c.unix_ns);
    let sent = merged(&masters, |m| &m.sent, |x| x.sent_ns);
    let arrivals = merged(&slaves, |s| &s.arrivals, |a| a.unix_ns);
    let slave_runs: Vec<(u64, f64)> = cycles.iter().map(|c| (c.unix_ns, c.lateness_ms)).collect();
    let master_runs: Vec<(u64, f64)> = merged(&masters, |m| &m.cycles, |c| c.unix_ns)
        .iter()
        .map(|c| (c.unix_ns, c.lateness_ms))
        .collect();

    let mut m = Metrics::default();
    let mut checks = Vec::new();
    let first_enabled = changes
        .iter()
        .find(|c| c.to == State::Enabled)
        .map(|c| c.unix_ns);
    let end = sent
        .last()
        .map_or(0, |x| x.sent_ns)
        .min(cycles.last().map_or(0, |c| c.unix_ns));
    let Some(start) = first_enabled.filter(|&t| t < end) else {
        checks.push(Check {
            expect: "the slave reaches ENABLED".into(),
            pass: false,
            measured: "never ENABLED".into(),
        });
        return Ok(Measured {
            metrics: m,
            checks,
            timeline: timeline(s, files, &changes, &cycles, &sent, &arrivals),
        });
    };

    // States: time in HOLD and ENABLED, HOLD entries.
    let in_window: Vec<Change> = changes
        .iter()
        .copied()
        .filter(|c| c.unix_ns > start && c.unix_ns < end)
        .collect();
    let mut spans: Vec<(u64, u64, State)> = Vec::new();
    {
        let mut at = start;
        let mut st = State::Enabled;
        for c in &in_window {
            spans.push((at, c.unix_ns, st));
            at = c.unix_ns;
            st = c.to;
        }
        spans.push((at, end, st));
    }
    let secs_in = |want: State| -> f64 {
        spans
            .iter()
            .filter(|x| x.2 == want)
            .map(|x| (x.1 - x.0) as f64 * 1e-9)
            .fold(0.0, |a, b| a + b)
    };
    m.hold_s = secs_in(State::Hold);
    m.enabled_s = secs_in(State::Enabled);
    let hold_entries: Vec<u64> = in_window
        .iter()
        .filter(|c| c.to == State::Hold)
        .map(|c| c.unix_ns)
        .collect();
    m.hold_entries = hold_entries.len() as u32;

    // Faults: detection, recovery, the windows HOLDs may fall in.
    let back = [State::Enabled];
    let rearmed = [State::Aligning, State::Enabled];
    let mut windows: Vec<(u64, u64)> = Vec::new();
    let mut expected_faults = 0;
    for a in &files.applied {
        let recovered = first_after(&changes, a.end_unix_ns, &back);
        windows.push((
            a.start_unix_ns,
            recovered.unwrap_or(end).max(a.end_unix_ns) + 1_000_000_000,
        ));
        if !a.fault.breaks_link() {
            continue;
        }
        expected_faults += 1;
        // Who notices: the slave, unless the slave is the one killed (then the master).
        let watcher = if matches!(a.fault, Fault::RestartSlave { .. }) {
            &master_changes
        } else {
            &changes
        };
        let Some(held) = first_after(watcher, a.start_unix_ns, &[State::Hold])
            .filter(|&t| t <= a.end_unix_ns.max(a.start_unix_ns + 1_000_000_000))
        else {
            continue;
        };
        m.faults += 1;
        let detect_ms = (held - a.start_unix_ns) as f64 * 1e-6;
        m.detect_ms_max = m.detect_ms_max.max(detect_ms);
        // What the link rule promises: HOLD a budget after the last setpoint in (the master
        // watches the slave's states, not recorded: from the fault), decided on the watcher's
        // next cycle, however late its loop ran then.
        let (runs, last_in) = if matches!(a.fault, Fault::RestartSlave { .. }) {
            (&master_runs, a.start_unix_ns)
        } else {
            let i = arrivals.partition_point(|x| x.unix_ns < held);
            let last = i.checked_sub(1).map_or(0, |i| arrivals[i].unix_ns);
            (&slave_runs, last.max(a.start_unix_ns))
        };
        let budget_ms = budget_at(&cycles, held);
        let stall = stall_ms(runs, last_in, held);
        m.detect_stall_ms_max = m.detect_stall_ms_max.max(stall);
        let promised_ms = (last_in - a.start_unix_ns) as f64 * 1e-6 + budget_ms + stall;
        m.detect_late_ms_max = m.detect_late_ms_max.max(detect_ms - promised_ms);
        match recovered {
            Some(t) => {
                m.recovery_ms_max = m
                    .recovery_ms_max
                    .max(t.saturating_sub(a.end_unix_ns) as f64 * 1e-6);
                let r = first_after(&changes, a.end_unix_ns, &rearmed).unwrap_or(t);
                m.rearm_ms_max = m
                    .rearm_ms_max
                    .max(r.saturating_sub(a.end_unix_ns) as f64 * 1e-6);
            }
            None => m.unrecovered += 1,
        }
    }
    // HOLDs outside the faults: explained by a late delivery on the host, or false.
    let jitter_ms = s.link.jitter.bound_ms(s.link.jitter_ms);
    let configured_max = (0..=(s.duration_s * 10.0) as u32)
        .map(|k| s.delay_ms_at(f64::from(k) * 0.1))
        .fold(0.0, f64::max);
    m.relay_late_ms = (files.relay["directions"]["up"]["delay_ms"]["max"]
        .as_f64()
        .unwrap_or(0.0)
        - configured_max
        - jitter_ms)
        .max(0.0);
    for &h in &hold_entries {
        if windows.iter().any(|w| h >= w.0 && h <= w.1) {
            continue;
        }
        let budget = budget_at(&cycles, h);
        let from = arrivals.partition_point(|a| a.unix_ns < h.saturating_sub(100_000_000));
        let to = arrivals.partition_point(|a| a.unix_ns <= h + 100_000_000);
        let late_ms = arrivals[from..to]
            .iter()
            .map(|a| {
                a.unix_ns.saturating_sub(a.sent_ns) as f64 * 1e-6
                    - s.delay_ms_at(s_of(a.sent_ns, t0))
                    - jitter_ms
            })
            .fold(0.0, f64::max);
        // Or the master sent nothing for a while: its loop was descheduled (a loop that
        // skips missed deadlines stamps no setpoint for the cycles it skipped), so what
        // arrived was on time but there was nothing to arrive.
        let silent_ms = sender_gap_ms(&sent, h.saturating_sub(((budget + 100.0) * 1e6) as u64), h);
        // The HOLD threshold is `budget - 2 periods - P`; P at that moment is not recorded,
        // so its largest value stands in, and at least 5 ms late is asked for.
        let threshold = (budget - 3.0 - playout_ms(files)).max(5.0);
        if late_ms.max(silent_ms) >= threshold {
            m.host_holds += 1;
        } else {
            m.false_holds += 1;
        }
    }

    // Resume jumps and drift in HOLD.
    let mut prev_state = State::Enabled;
    for c in &in_window {
        if prev_state == State::Hold && rearmed.contains(&c.to) {
            let from = cycles
                .partition_point(|x| x.unix_ns < c.unix_ns)
                .saturating_sub(1);
            let to = cycles.partition_point(|x| x.unix_ns <= c.unix_ns + 500_000_000);
            for w in cycles[from..to].windows(2) {
                if w[1].unix_ns - w[0].unix_ns <= 5_000_000 {
                    m.resume_jump_m_max = m.resume_jump_m_max.max(dist(w[0].ee, w[1].ee));
                }
            }
        }
        prev_state = c.to;
    }
    for sp in spans.iter().filter(|x| x.2 == State::Hold) {
        let from = cycles
            .partition_point(|x| x.unix_ns < sp.0)
            .saturating_sub(1);
        let to = cycles.partition_point(|x| x.unix_ns <= sp.1);
        if let Some(anchor) = cycles.get(from) {
            for c in &cycles[from..to] {
                m.drift_m_max = m.drift_m_max.max(dist(anchor.ee, c.ee));
            }
        }
    }

    // Tracking against the master's command at the same instant, and the command's speed.
    let command_at = |t: u64| command_at(s, &sent, t0, t);
    let (mut sum, mut n, mut max) = (0.0, 0u64, 0.0f64);
    let (mut path, mut dt, mut delay_sum) = (0.0, 0.0, 0.0);
    let mut last: Option<(u64, [f64; 2])> = None;
    for c in cycles
        .iter()
        .filter(|c| c.unix_ns >= start && c.unix_ns <= end)
    {
        if state_at(&changes, c.unix_ns) != State::Enabled {
            last = None;
            continue;
        }
        let Some(cmd) = command_at(c.unix_ns) else {
            continue;
        };
        let e = dist(c.ee, cmd);
        sum += e;
        n += 1;
        max = max.max(e);
        delay_sum += s.delay_ms_at(s_of(c.unix_ns, t0));
        if let Some((t, p)) = last {
            if c.unix_ns - t <= 5_000_000 {
                path += dist(p, cmd);
                dt += (c.unix_ns - t) as f64 * 1e-9;
            }
        }
        last = Some((c.unix_ns, cmd));
    }
    if n > 0 {
        m.tracking_error_m = MeanMax {
            mean: sum / n as f64,
            max,
        };
        m.delay_ms_mean = delay_sum / n as f64;
    }
    if dt > 0.0 {
        m.command_speed_mps = path / dt;
    }
    m.speed_x_delay_m = m.command_speed_mps * m.delay_ms_mean * 1e-3;
    m.slave_tracking_error_m = slave_summary_tracking(files);

    // Effort on the master while ENABLED.
    for mr in &masters {
        for w in mr.cycles.windows(2) {
            let gap = w[1].unix_ns.saturating_sub(w[0].unix_ns);
            if w[0].state == State::Enabled && w[1].state == State::Enabled && gap <= 5_000_000 {
                let dx = [w[1].ee[0] - w[0].ee[0], w[1].ee[1] - w[0].ee[1]];
                m.effort_j += w[1].f_h[0] * dx[0] + w[1].f_h[1] * dx[1];
            }
        }
    }

    // Messages and staleness.
    // Setpoints sent while the slave was running, the last second of the run aside (still
    // on the way when the master stopped): the lost ones were lost on the link.
    let counted = (start, end.saturating_sub(1_000_000_000));
    m.messages = messages(&sent, &arrivals, &slaves, counted);
    let fastest_after = fastest_transit_after_ms(&arrivals, 1_000_000_000);
    for (a, fastest_after_ms) in arrivals.iter().zip(fastest_after) {
        let transit = a.unix_ns.saturating_sub(a.sent_ns) as f64 * 1e-6;
        m.transit_ms_max = m.transit_ms_max.max(transit);
        if !matches!(
            state_at(&changes, a.unix_ns),
            State::Enabled | State::Aligning
        ) {
            continue;
        }
        let sent_s = s_of(a.sent_ns, t0);
        let link_ms = (0..=10)
            .map(|k| s.delay_ms_at(sent_s - 0.1 * f64::from(k)))
            .fold(0.0, f64::max);
        // Stale: later than the link's model allows, and later than the link delivered in
        // the second that followed (a backlog is followed by fresh setpoints; a link that is
        // steadily that slow, e.g. TCP stalling behind losses all the time, is not, and the
        // gate rightly takes it as the new normal).
        let bound = STALE_MS + HOST_MS;
        if transit > link_ms + jitter_ms + bound && transit > fastest_after_ms + bound {
            m.stale_applied += 1;
        }
    }
    m.budget_ms_max = cycles.iter().map(|c| c.budget_ms).fold(0.0, f64::max);
    m.playout_ms_max = playout_ms(files);
    m.rtt_ms_p50 = files
        .masters
        .first()
        .and_then(|i| i.summary.as_ref())
        .and_then(|v| v["link"]["latency_us"]["p50"].as_f64())
        .map_or(0.0, |us| us * 1e-3);

    checks.extend(expectations(s, &m, expected_faults, margins));
    Ok(Measured {
        metrics: m,
        checks,
        timeline: timeline(s, files, &changes, &cycles, &sent, &arrivals),
    })
}

/// The master's command at `t` (UNIX ns): the newest setpoint sent by then. A master's
/// recording ends early when it is killed (its last chunk is lost): where the newest recorded
/// command is older than the link's delay, the jitter bound and the staleness bound, the
/// command at that instant is unknown (`None`).
fn command_at(s: &Scenario, sent: &[recording::Sent], t0: u64, t: u64) -> Option<[f64; 2]> {
    let i = sent.partition_point(|x| x.sent_ns <= t).checked_sub(1)?;
    let age_ms = (t - sent[i].sent_ns) as f64 * 1e-6;
    let jitter_ms = s.link.jitter.bound_ms(s.link.jitter_ms);
    let allowed = s.delay_ms_at(s_of(t, t0)) + jitter_ms + STALE_MS;
    (age_ms <= allowed).then_some(sent[i].position)
}

/// The slave's largest playout delay (its summaries), ms.
fn playout_ms(files: &RunFiles) -> f64 {
    files
        .slaves
        .iter()
        .filter_map(|i| i.summary.as_ref())
        .filter_map(|v| v["playout"]["stats"]["delay_ms_max"].as_f64())
        .fold(0.0, f64::max)
}

/// The slave's own tracking error (its summaries; a killed slave wrote none).
fn slave_summary_tracking(files: &RunFiles) -> MeanMax {
    let got: Vec<(f64, f64)> = files
        .slaves
        .iter()
        .filter_map(|i| i.summary.as_ref())
        .filter_map(|v| {
            let t = &v["tracking_error_m"];
            Some((t["mean"].as_f64()?, t["max"].as_f64()?))
        })
        .collect();
    if got.is_empty() {
        return MeanMax::default();
    }
    MeanMax {
        mean: got.iter().map(|g| g.0).sum::<f64>() / got.len() as f64,
        max: got.iter().map(|g| g.1).fold(0.0, f64::max),
    }
}

/// The setpoints as the slave saw them, identified by their `sent_ns` (unique, and the same
/// across a restart of either station).
fn messages(
    sent: &[recording::Sent],
    arrivals: &[recording::Arrival],
    slaves: &[SlaveRecording],
    span: (u64, u64),
) -> Messages {
    let in_span = |ns: u64| ns >= span.0 && ns <= span.1;
    let mut seen = std::collections::HashSet::new();
    let (mut duplicated, mut reordered) = (0, 0);
    let mut newest = 0u64;
    for a in arrivals.iter().filter(|a| in_span(a.sent_ns)) {
        if !seen.insert(a.sent_ns) {
            duplicated += 1;
        } else if a.sent_ns < newest {
            reordered += 1;
        }
        newest = newest.max(a.sent_ns);
    }
    let stale = slaves
        .iter()
        .flat_map(|s| s.stale_rejected.iter())
        .filter(|&&t| t >= span.0)
        .count() as u64;
    let other: u64 = slaves.iter().map(|s| s.other_rejected).sum();
    let sent: Vec<u64> = sent
        .iter()
        .map(|x| x.sent_ns)
        .filter(|&t| in_span(t))
        .collect();
    let received = sent.iter().filter(|t| seen.contains(t)).count() as u64;
    Messages {
        sent: sent.len() as u64,
        lost: (sent.len() as u64).saturating_sub(received + stale + other),
        duplicated,
        reordered,
        stale_rejected: stale,
    }
}

fn check(out: &mut Vec<Check>, expect: impl Into<String>, pass: bool, measured: String) {
    out.push(Check {
        expect: expect.into(),
        pass,
        measured,
    });
}

/// The scenario's expected behaviour, checked.
fn expectations(s: &Scenario, m: &Metrics, expected_faults: u32, margins: Margins) -> Vec<Check> {
    let mut out = Vec::new();
    check(
        &mut out,
        "nothing stale moves the slave (stale_applied = 0)",
        m.stale_applied == 0,
        format!("{} stale setpoints applied", m.stale_applied),
    );
    check(
        &mut out,
        format!(
            "the slave holds still in HOLD (drift <= {} mm)",
            DRIFT_M * 1e3
        ),
        m.drift_m_max <= DRIFT_M,
        format!("drift max {:.3} mm", m.drift_m_max * 1e3),
    );
    check(
        &mut out,
        format!("no jump on resume (<= {} mm per cycle)", JUMP_M * 1e3),
        m.resume_jump_m_max <= JUMP_M,
        format!("largest step {:.3} mm", m.resume_jump_m_max * 1e3),
    );
    match s.expect {
        Expect::NoHold => {
            check(
                &mut out,
                "no HOLD once ENABLED (but for the host's own stalls, counted apart)",
                m.hold_entries == m.host_holds,
                format!(
                    "{} HOLD entries ({} on host stalls), {:.2} s in HOLD",
                    m.hold_entries, m.host_holds, m.hold_s
                ),
            );
            if s.link.jitter_ms == 0.0 && s.link.loss == 0.0 && s.faults.is_empty() {
                check(
                    &mut out,
                    "no setpoint rejected as stale",
                    m.messages.stale_rejected == 0,
                    format!("{} rejected as stale", m.messages.stale_rejected),
                );
            }
            if s.link.delay_ms > 0.0 {
                let bound = m.speed_x_delay_m + m.slave_tracking_error_m.mean + 0.001;
                check(
                    &mut out,
                    "tracking error no more than the lag (speed x delay) + the slave's own + 1 mm",
                    m.tracking_error_m.mean <= bound,
                    format!(
                        "mean {:.2} mm, speed x delay {:.2} mm, slave's own {:.2} mm",
                        m.tracking_error_m.mean * 1e3,
                        m.speed_x_delay_m * 1e3,
                        m.slave_tracking_error_m.mean * 1e3
                    ),
                );
            }
        }
        Expect::BriefHold => check(
            &mut out,
            "at most 1 s in HOLD in all",
            m.hold_s <= 1.0,
            format!("{:.2} s in HOLD over {} entries", m.hold_s, m.hold_entries),
        ),
        Expect::HoldAndRecover => {
            check(
                &mut out,
                "every fault gives HOLD",
                m.faults == expected_faults,
                format!("{} of {expected_faults} faults gave HOLD", m.faults),
            );
            check(
                &mut out,
                format!(
                    "HOLD within the budget of the last setpoint in, the watcher's own loop \
                     stall aside (+{} ms)",
                    margins.detect_ms
                ),
                m.detect_late_ms_max <= margins.detect_ms,
                format!(
                    "detected after {:.1} ms, {:.1} ms later than the budget (up to {:.1} ms) \
                     and the loop's stall (up to {:.1} ms) allow",
                    m.detect_ms_max,
                    m.detect_late_ms_max.max(0.0),
                    m.budget_ms_max,
                    m.detect_stall_ms_max
                ),
            );
            let restart = s
                .faults
                .iter()
                .any(|f| matches!(f, Fault::KillMaster { .. } | Fault::RestartSlave { .. }));
            if restart {
                check(
                    &mut out,
                    format!(
                        "ENABLED again within {} s of the restart (start-up included)",
                        RESTART_RECOVERY_MS / 1e3
                    ),
                    m.unrecovered == 0 && m.recovery_ms_max <= RESTART_RECOVERY_MS,
                    format!("back after {:.0} ms", m.recovery_ms_max),
                );
            } else {
                check(
                    &mut out,
                    format!(
                        "re-armed within {} ms of the link's return",
                        margins.recovery_ms
                    ),
                    m.unrecovered == 0 && m.rearm_ms_max <= margins.recovery_ms,
                    format!(
                        "re-armed after {:.0} ms, ENABLED after {:.0} ms{}",
                        m.rearm_ms_max,
                        m.recovery_ms_max,
                        if m.unrecovered > 0 {
                            format!(", {} never", m.unrecovered)
                        } else {
                            String::new()
                        }
                    ),
                );
            }
            let flushes = s.transport == crate::scenario::Transport::Tcp
                && s.faults.iter().any(
                    |f| matches!(f, Fault::Outage { reset: false, for_s, .. } if *for_s < 0.25),
                );
            if flushes {
                // On a loaded host the session may expire all the same (its lease is 250 ms):
                // then the backlog is lost with it and there is nothing to reject.
                let survived = m.messages.lost == 0;
                check(
                    &mut out,
                    "the backlog TCP flushes at the heal (if the session survived) is rejected \
                     as stale",
                    !survived || m.messages.stale_rejected > 0,
                    if survived {
                        format!(
                            "session survived, {} rejected as stale",
                            m.messages.stale_rejected
                        )
                    } else {
                        format!(
                            "session expired: {} setpoints lost with it, {} rejected as stale",
                            m.messages.lost, m.messages.stale_rejected
                        )
                    },
                );
            }
            check(
                &mut out,
                "no false HOLD",
                m.false_holds == 0,
                format!(
                    "{} HOLD entries outside the faults ({} more on host stalls)",
                    m.false_holds, m.host_holds
                ),
            );
        }
        Expect::Measure => {}
    }
    out
}

/// The timeline the plot draws, decimated to at most ~1500 cycles and ~600 setpoint transits
/// (one SVG timeline is then about 100 kB).
fn timeline(
    s: &Scenario,
    files: &RunFiles,
    changes: &[Change],
    cycles: &[SlaveCycle],
    sent: &[recording::Sent],
    arrivals: &[recording::Arrival],
) -> Timeline {
    let t0 = files.t0_unix_ns;
    let mut tl = Timeline {
        name: s.name.clone(),
        ..Timeline::default()
    };
    let step = (cycles.len() / 1500).max(1);
    for c in cycles.iter().step_by(step) {
        tl.t_s.push(s_of(c.unix_ns, t0));
        tl.state
            .push(state_at(changes, c.unix_ns).as_str().to_owned());
        if let Some(cmd) = command_at(s, sent, t0, c.unix_ns) {
            tl.tracking_error_m
                .push((s_of(c.unix_ns, t0), dist(c.ee, cmd)));
        }
    }
    let step = (arrivals.len() / 600).max(1);
    for a in arrivals.iter().step_by(step) {
        let transit_ms = a.unix_ns.saturating_sub(a.sent_ns) as f64 * 1e-6;
        tl.transit_ms.push((s_of(a.unix_ns, t0), transit_ms));
    }
    let last = tl.t_s.last().copied().unwrap_or(s.duration_s);
    let mut t = 0.0;
    while t <= last {
        tl.configured_delay_ms.push((t, s.delay_ms_at(t)));
        t += 0.05;
    }
    for a in &files.applied {
        tl.faults.push((
            s_of(a.start_unix_ns, t0),
            s_of(a.end_unix_ns, t0),
            a.fault.label(),
        ));
    }
    tl
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_fastest_delivery_after_sees_a_backlog_followed_by_fresh_setpoints() {
        let at = |t_ms: u64, transit_ms: u64| recording::Arrival {
            unix_ns: t_ms * MS,
            seq: t_ms,
            sent_ns: (t_ms - transit_ms) * MS,
        };
        // A backlog of 200 ms flushed at 1000 ms, fresh ones after; then 200 ms steadily.
        let mut arrivals = vec![at(1000, 200), at(1000, 150), at(1001, 100), at(1002, 1)];
        arrivals.extend((1003..1500).map(|t| at(t, 1)));
        arrivals.extend((3000..4200).map(|t| at(t, 200)));
        let after = fastest_transit_after_ms(&arrivals, 1_000 * MS);
        assert_eq!(after[0], 1.0);
        assert_eq!(after[1], 1.0);
        assert_eq!(after[2], 1.0);
        // In the steady stretch, 200 ms was the fastest after.
        let steady = arrivals.len() - 600;
        assert_eq!(after[steady], 200.0);
        // The last one has nothing after it: itself.
        assert_eq!(after[arrivals.len() - 1], 200.0);
        // Brute force agrees everywhere.
        for (i, a) in arrivals.iter().enumerate() {
            let brute = arrivals[i + 1..]
                .iter()
                .take_while(|b| b.unix_ns <= a.unix_ns + 1_000 * MS)
                .map(|b| (b.unix_ns - b.sent_ns) as f64 * 1e-6)
                .fold(f64::INFINITY, f64::min);
            let want = if brute.is_finite() {
                brute
            } else {
                (a.unix_ns - a.sent_ns) as f64 * 1e-6
            };
            assert_eq!(after[i], want, "at {i}");
        }
    }

    #[test]
    fn a_stall_is_the_late_cycle_or_the_gap_before_a_skipped_one() {
        // On time every ms, then a cycle 7 ms late, then 20 ms skipped (run on time).
        let mut runs: Vec<(u64, f64)> = (0..10).map(|k| (k * MS, 0.05)).collect();
        runs.push((10 * MS, 7.0));
        runs.extend((31..40).map(|k| (k * MS, 0.05)));
        assert!((stall_ms(&runs, 0, 5 * MS) - 0.05).abs() < 1e-9);
        assert!((stall_ms(&runs, 9 * MS, 10 * MS) - 7.0).abs() < 1e-9);
        // From the cycle of 10 ms (ran at 17) to the one of 31 ms (ran at 31.05): 13.05 ms
        // beyond the period.
        assert!((stall_ms(&runs, 12 * MS, 35 * MS) - 13.05).abs() < 1e-6);
        assert_eq!(stall_ms(&[], 0, MS), 0.0);
    }

    #[test]
    fn a_silent_master_is_the_longest_gap_between_its_sends() {
        let send = |k: u64| recording::Sent {
            sent_ns: k * MS,
            seq: k,
            position: [0.0; 2],
        };
        // Every ms to 100, nothing until 130, then every ms again.
        let sent: Vec<_> = (0..=100).chain(130..200).map(send).collect();
        assert_eq!(sender_gap_ms(&sent, 0, 90 * MS), 0.0);
        assert!((sender_gap_ms(&sent, 50 * MS, 150 * MS) - 29.0).abs() < 1e-9);
        // The silence still going on at the span's end counts, ended by the next send.
        assert!((sender_gap_ms(&sent, 50 * MS, 110 * MS) - 29.0).abs() < 1e-9);
        // So does one that began before the span.
        assert!((sender_gap_ms(&sent, 120 * MS, 125 * MS) - 29.0).abs() < 1e-9);
        assert_eq!(sender_gap_ms(&[], 0, MS), 0.0);
    }
}
