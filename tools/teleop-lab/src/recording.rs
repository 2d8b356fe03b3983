//! What the lab reads of the stations' MCAP recordings: the slave's cycles, arrivals and
//! transitions, the master's setpoints and cycles. A recording cut short (its station was
//! killed) is read up to its last complete record.
//!
//! Times are UNIX ns on the one host the lab runs on. A cycle's or a transition's own `t_s`
//! (the station's clock since its start) is put on that axis by the station's offset, the
//! smallest `log_time - t_s` of its cycle records (the recorder feeder stamps a record when
//! it takes it, never before its cycle ran).

use std::path::Path;

use anyhow::{Context, Result};
use serde::Deserialize;

/// One recorded slave cycle.
#[derive(Debug, Clone, Copy)]
pub struct SlaveCycle {
    /// When, UNIX ns.
    pub unix_ns: u64,
    /// Its state.
    pub state: State,
    /// End effector, m.
    pub ee: [f64; 2],
    /// HOLD budget in force, ms.
    pub budget_ms: f64,
    /// How late the cycle ran after its deadline, ms.
    pub lateness_ms: f64,
}

/// A setpoint the slave accepted.
#[derive(Debug, Clone, Copy)]
pub struct Arrival {
    /// Arrival, UNIX ns: the slave's own arrival stamp, put on the UNIX axis by the smallest
    /// `log_time - arrival` of the recording (the recorder takes a record after it arrived,
    /// sometimes much later on a loaded host: its log time is not the arrival).
    pub unix_ns: u64,
    /// Sequence number.
    pub seq: u64,
    /// Sent, UNIX ns (the master's clock: the same host).
    pub sent_ns: u64,
}

/// A state-machine transition.
#[derive(Debug, Clone, Copy)]
pub struct Change {
    /// When, UNIX ns.
    pub unix_ns: u64,
    /// The state entered.
    pub to: State,
}

/// A station's state, as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Before anything (`init`).
    Init,
    /// Moving to the command.
    Aligning,
    /// Following.
    Enabled,
    /// Holding still (link lost or stale).
    Hold,
    /// A fault.
    Fault,
    /// No station running (killed, not yet restarted): the lab's own mark.
    Off,
    /// Anything else the station reports.
    Other,
}

impl State {
    fn parse(s: &str) -> Self {
        match s {
            "init" => Self::Init,
            "aligning" => Self::Aligning,
            "enabled" => Self::Enabled,
            "hold" => Self::Hold,
            "fault" => Self::Fault,
            _ => Self::Other,
        }
    }

    /// Lower-case name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Init => "init",
            Self::Aligning => "aligning",
            Self::Enabled => "enabled",
            Self::Hold => "hold",
            Self::Fault => "fault",
            Self::Off => "off",
            Self::Other => "other",
        }
    }
}

/// A slave station's recording.
#[derive(Debug, Clone, Default)]
pub struct SlaveRecording {
    /// Recorded cycles, in time order.
    pub cycles: Vec<SlaveCycle>,
    /// Accepted setpoints, in arrival order.
    pub arrivals: Vec<Arrival>,
    /// Transitions, in time order.
    pub changes: Vec<Change>,
    /// Setpoints rejected as stale (arrival, UNIX ns).
    pub stale_rejected: Vec<u64>,
    /// Setpoints rejected for another reason.
    pub other_rejected: u64,
    /// Whether the file was complete (its station was not killed).
    pub complete: bool,
}

/// A setpoint the master sent.
#[derive(Debug, Clone, Copy)]
pub struct Sent {
    /// Sent, UNIX ns.
    pub sent_ns: u64,
    /// Sequence number.
    pub seq: u64,
    /// Commanded position (task frame), m.
    pub position: [f64; 2],
}

/// One recorded master cycle.
#[derive(Debug, Clone, Copy)]
pub struct MasterCycle {
    /// When, UNIX ns.
    pub unix_ns: u64,
    /// Its state.
    pub state: State,
    /// End effector (master frame), m.
    pub ee: [f64; 2],
    /// The operator's force on the handle, N.
    pub f_h: [f64; 2],
    /// How late the cycle ran after its deadline, ms.
    pub lateness_ms: f64,
}

/// A master station's recording.
#[derive(Debug, Clone, Default)]
pub struct MasterRecording {
    /// Setpoints sent, in order.
    pub sent: Vec<Sent>,
    /// Recorded cycles, in time order.
    pub cycles: Vec<MasterCycle>,
    /// Transitions, in time order.
    pub changes: Vec<Change>,
}

#[derive(Deserialize)]
struct SlaveInternal {
    t_s: f64,
    state: String,
    ee_m: [f64; 2],
    budget_ms: f64,
    lateness_us: f64,
}

#[derive(Deserialize)]
struct SetpointRx {
    seq: u64,
    sent_ns: u64,
    arrival_mono_ns: u64,
}

#[derive(Deserialize)]
struct TransitionRec {
    t_s: f64,
    to: String,
}

#[derive(Deserialize)]
struct RejectedRec {
    reason: String,
}

#[derive(Deserialize)]
struct SetpointTx {
    seq: u64,
    sent_ns: u64,
    position_m: [f64; 2],
}

#[derive(Deserialize)]
struct MasterInternal {
    t_s: f64,
    state: String,
    ee_m: [f64; 2],
    f_h_n: [f64; 2],
    lateness_us: f64,
}

/// Calls `each(topic, log_time_ns, data)` for every message of the recording at `path` up to
/// its last complete record; returns whether the file was complete.
fn messages(path: &Path, mut each: impl FnMut(&str, u64, &[u8]) -> Result<()>) -> Result<bool> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let stream = match mcap::MessageStream::new(&bytes) {
        Ok(s) => s,
        // Killed before the header was flushed: nothing recorded.
        Err(_) => return Ok(false),
    };
    for m in stream {
        match m {
            Ok(m) => each(&m.channel.topic, m.log_time, &m.data)
                .with_context(|| format!("{} in {}", m.channel.topic, path.display()))?,
            Err(_) => return Ok(false),
        }
    }
    Ok(true)
}

/// The offset that puts a station's `t_s` (or an arrival stamp) on the UNIX axis: the
/// smallest `log - t`.
fn offset_ns(pairs: &[(u64, f64)]) -> i128 {
    pairs
        .iter()
        .map(|&(log, t)| i128::from(log) - (t * 1e9) as i128)
        .min()
        .unwrap_or(0)
}

/// The offset that puts a station's `t_s` on the UNIX axis, second by second: the smallest
/// `log - t_s` of the records within a second of it. A station's `t_s` counts its loop's
/// periods, and a phase-locked loop (the slave's) moves its schedule by a few ms over a run
/// (`loop.phase_shift_ns`, -19 ms in 27 s seen): one offset for the whole run put its late
/// transitions that far off, before the fault that caused them.
struct LocalOffsets {
    /// Per whole second of `t_s` from 0: the smallest `log - t_s` of its records.
    per_second: Vec<Option<i128>>,
    whole_run: i128,
}

impl LocalOffsets {
    fn new(pairs: &[(u64, f64)]) -> Self {
        let seconds = pairs
            .iter()
            .map(|p| p.1.max(0.0) as usize + 1)
            .max()
            .unwrap_or(0)
            .min(1 << 20);
        let mut per_second: Vec<Option<i128>> = vec![None; seconds];
        for &(log, t) in pairs {
            let o = i128::from(log) - (t * 1e9) as i128;
            if let Some(slot) = per_second.get_mut(t.max(0.0) as usize) {
                *slot = Some(slot.map_or(o, |x: i128| x.min(o)));
            }
        }
        Self {
            per_second,
            whole_run: offset_ns(pairs),
        }
    }

    /// The offset for a record at `t_s`: the smallest of its second and the two beside it
    /// (the whole run's where those hold no record).
    fn at(&self, t_s: f64) -> i128 {
        let k = t_s.max(0.0) as usize;
        (k.saturating_sub(1)..=k + 1)
            .filter_map(|i| self.per_second.get(i).copied().flatten())
            .min()
            .unwrap_or(self.whole_run)
    }
}

fn on_axis(offset: i128, t_s: f64) -> u64 {
    u64::try_from(offset + (t_s * 1e9) as i128).unwrap_or(0)
}

/// A recorded cycle: its station-clock time.
trait Cycle {
    fn t_s(&self) -> f64;
}

impl Cycle for SlaveInternal {
    fn t_s(&self) -> f64 {
        self.t_s
    }
}

impl Cycle for MasterInternal {
    fn t_s(&self) -> f64 {
        self.t_s
    }
}

/// A station's cycles (as `make(unix_ns, record)` makes them) and transitions on the UNIX
/// axis, each in time order.
fn place<I: Cycle, C>(
    mut internal: Vec<(u64, I)>,
    transitions: Vec<TransitionRec>,
    make: impl Fn(u64, I) -> C,
) -> (Vec<C>, Vec<Change>) {
    let pairs: Vec<(u64, f64)> = internal.iter().map(|(l, i)| (*l, i.t_s())).collect();
    let offsets = LocalOffsets::new(&pairs);
    internal.sort_by(|a, b| a.1.t_s().total_cmp(&b.1.t_s()));
    let cycles = internal
        .into_iter()
        .map(|(_, i)| make(on_axis(offsets.at(i.t_s()), i.t_s()), i))
        .collect();
    let mut changes: Vec<Change> = transitions
        .into_iter()
        .map(|t| Change {
            unix_ns: on_axis(offsets.at(t.t_s), t.t_s),
            to: State::parse(&t.to),
        })
        .collect();
    changes.sort_by_key(|c| c.unix_ns);
    (cycles, changes)
}

/// Reads a slave's recording.
pub fn read_slave(path: &Path) -> Result<SlaveRecording> {
    let mut internal: Vec<(u64, SlaveInternal)> = Vec::new();
    let mut transitions: Vec<TransitionRec> = Vec::new();
    let mut arrived: Vec<(u64, SetpointRx)> = Vec::new();
    let mut rec = SlaveRecording::default();
    rec.complete = messages(path, |topic, log, data| {
        match topic {
            "/slave/internal" => internal.push((log, serde_json::from_slice(data)?)),
            "/slave/setpoint_rx" => arrived.push((log, serde_json::from_slice(data)?)),
            "/slave/transitions" => transitions.push(serde_json::from_slice(data)?),
            "/slave/rejected" => {
                let r: RejectedRec = serde_json::from_slice(data)?;
                if r.reason == "stale" {
                    rec.stale_rejected.push(log);
                } else {
                    rec.other_rejected += 1;
                }
            }
            _ => {}
        }
        Ok(())
    })?;
    (rec.cycles, rec.changes) = place(internal, transitions, |unix_ns, i| SlaveCycle {
        unix_ns,
        state: State::parse(&i.state),
        ee: i.ee_m,
        budget_ms: i.budget_ms,
        lateness_ms: i.lateness_us * 1e-3,
    });
    let pairs: Vec<(u64, f64)> = arrived
        .iter()
        .map(|(log, a)| (*log, a.arrival_mono_ns as f64 * 1e-9))
        .collect();
    let offset = offset_ns(&pairs);
    rec.arrivals = arrived
        .into_iter()
        .map(|(_, a)| Arrival {
            unix_ns: on_axis(offset, a.arrival_mono_ns as f64 * 1e-9),
            seq: a.seq,
            sent_ns: a.sent_ns,
        })
        .collect();
    rec.arrivals.sort_by_key(|a| a.unix_ns);
    Ok(rec)
}

/// Reads a master's recording.
pub fn read_master(path: &Path) -> Result<MasterRecording> {
    let mut internal: Vec<(u64, MasterInternal)> = Vec::new();
    let mut transitions: Vec<TransitionRec> = Vec::new();
    let mut rec = MasterRecording::default();
    messages(path, |topic, log, data| {
        match topic {
            "/master/internal" => internal.push((log, serde_json::from_slice(data)?)),
            "/master/transitions" => transitions.push(serde_json::from_slice(data)?),
            "/master/setpoint_tx" => {
                let s: SetpointTx = serde_json::from_slice(data)?;
                rec.sent.push(Sent {
                    sent_ns: s.sent_ns,
                    seq: s.seq,
                    position: s.position_m,
                });
            }
            _ => {}
        }
        Ok(())
    })?;
    (rec.cycles, rec.changes) = place(internal, transitions, |unix_ns, i| MasterCycle {
        unix_ns,
        state: State::parse(&i.state),
        ee: i.ee_m,
        f_h: i.f_h_n,
        lateness_ms: i.lateness_us * 1e-3,
    });
    rec.sent.sort_by_key(|s| s.sent_ns);
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_offsets_follow_a_schedule_that_moves() {
        // A loop whose schedule moves 1 ms earlier per second (a phase lock): its records are
        // logged 0.1 ms after they ran.
        let ran = |t: f64| (1e18 + t * 1e9 - (t.floor() * 1e6)) as u64;
        let pairs: Vec<(u64, f64)> = (0..20_000)
            .map(|k| {
                let t = f64::from(k) * 1e-3;
                (ran(t) + 100_000, t)
            })
            .collect();
        let local = LocalOffsets::new(&pairs);
        for t in [0.5, 5.5, 19.5] {
            let placed = on_axis(local.at(t), t);
            let err_ms = (placed as f64 - ran(t) as f64) * 1e-6;
            // Within the second beside it (1 ms) plus the logging lag; the whole run's offset
            // would be 19 ms off at the end.
            assert!(err_ms.abs() <= 1.2, "at {t} s: {err_ms} ms");
        }
        // The whole run's smallest offset is the last second's: the start came out 19 ms
        // early.
        let whole = on_axis(offset_ns(&pairs), 0.5);
        assert!((ran(0.5) as f64 - whole as f64) * 1e-6 > 15.0);
        // No records: the whole run's offset.
        assert_eq!(LocalOffsets::new(&[]).at(3.0), 0);
    }
}
