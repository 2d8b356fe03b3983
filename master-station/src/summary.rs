//! The master's summary: the skeleton's shared keys and lines plus the master's own (mode,
//! device, null space, operator, round trip). Written after the run; nothing here runs on
//! the control thread.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde_json::json;
use station_runtime::skeleton::{Finished, finish_summary, write_hold_line};
use teleop::stats::Percentiles;

use crate::config::MasterConfig;
use crate::step::MasterControl;

/// What the station measured besides the control step.
pub struct Measured {
    /// Setpoint -> acknowledging slave state, us.
    pub round_trip_us: Percentiles,
    /// Setpoint queued -> its `put` returned, us.
    pub handover_us: Percentiles,
    /// Times the slave's liveliness token went away.
    pub slave_lost: u64,
}

/// Writes the JSON summary to `path` (if any) and prints the text summary.
pub fn write<const N: usize>(
    path: Option<&Path>,
    config: &MasterConfig,
    fin: &Finished<MasterControl<N>>,
    m: &Measured,
) -> Result<()> {
    let core = &fin.step.core;
    let st = core.stats;
    let link = fin.link_summary(m.round_trip_us);
    let mut summary = fin.summary_json(core.machine(), &link, &st.hold, core.link().stats());
    let own = json!({
        "mode": config.mode.as_str(),
        "device": core.device_kind(),
        "setpoint_publish_handover_us": m.handover_us,
        "slave_liveliness_lost": m.slave_lost,
        "null_space": {
            "final_mode": core.null_space_mode().as_str(),
            "mode_changes": st.mode_changes,
            "ignored_mode_changes": st.ignored_mode_changes,
            "me_stale_ticks": st.me_stale_ticks,
            "nu": st.nu.summary(),
            "teleop_area": st.teleop_area.summary(),
        },
        "operator": {
            "travelled_m": core.travelled_m(),
            "work_j": st.work_j,
        },
        "device_link_rule": core.device_link().map(|l| *l.stats()),
        "control_errors": st.control_errors,
        "refused_resets": st.refused_resets,
        "device_rejected": fin.device_rejected,
    });
    if let serde_json::Value::Object(own) = own {
        summary.extend(own);
    }
    let mut text = fin.summary_head(&format!(", mode {}", config.mode.as_str()));
    let rtt = m.round_trip_us;
    let _ = writeln!(
        text,
        "link      tx {} rx {} rejected {} seq gaps {}; round trip p50 {:.1} us p99 {:.1} us max {:.1} us",
        link.tx, link.rx, link.rejected, link.seq_gaps, rtt.p50, rtt.p99, rtt.max
    );
    let _ = writeln!(
        text,
        "operator  travelled {:.3} m, work {:.3} J; TMI mean {:.4}, teleop area mean {:.5}",
        core.travelled_m(),
        st.work_j,
        st.nu.summary().mean,
        st.teleop_area.summary().mean
    );
    let _ = writeln!(
        text,
        "null sp.  {} at the end; {} mode change(s) applied, {} ignored",
        core.null_space_mode().as_str(),
        st.mode_changes,
        st.ignored_mode_changes
    );
    let _ = writeln!(
        text,
        "slave     liveliness lost {} time(s); ME stale for {} engaged cycles",
        m.slave_lost, st.me_stale_ticks
    );
    write_hold_line(&mut text, &st.hold, "");
    let mut rules = vec![(core.link().stats(), "slave")];
    if let Some(d) = core.device_link() {
        rules.push((d.stats(), "device"));
    }
    finish_summary(path, summary, text, &rules, core.machine())?;
    Ok(())
}
