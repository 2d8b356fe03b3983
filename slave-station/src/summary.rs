//! The slave's summary: the skeleton's shared keys and lines plus the slave's own (tick wait,
//! phase lock, processing, tracking, robot). Written after the run; nothing here runs on the
//! control thread.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use serde_json::json;
use station_runtime::skeleton::{Finished, finish_summary, write_hold_line};
use teleop::stats::Percentiles;

use crate::config::SlaveConfig;
use crate::step::SlaveControl;

/// Writes the JSON summary to `path` (if any) and prints the text summary; `handover_us` is
/// the state hand-over to the publisher, `phase_lock_wait_us` the phase lock's target.
pub fn write(
    path: Option<&Path>,
    config: &SlaveConfig,
    fin: &Finished<SlaveControl>,
    handover_us: Percentiles,
    phase_lock_wait_us: Option<f64>,
) -> Result<()> {
    let core = &fin.step.core;
    let link = fin.link_summary(core.age.percentiles());
    let link_rule = core.link_stats();
    let mut summary = fin.summary_json(core.machine(), &link, &core.hold, &link_rule);
    let tracking = core.tracking.summary();
    let own = json!({
        "setpoint_tick_wait_us": core.tick_wait.percentiles(),
        "phase_lock": {
            "target_wait_us": phase_lock_wait_us,
            "shift_us": fin.loop_stats.phase_shift_ns as f64 * 1e-3,
        },
        "setpoint_processing_us": fin.step.processing.percentiles(),
        "playout": {
            "settings": config.playout,
            "stats": fin.step.playout.stats(),
            "held_us": fin.step.playout.held.percentiles(),
        },
        "state_publish_handover_us": handover_us,
        "tracking_error_m": tracking,
        "ik_failures": core.ik_failures,
        "robot": config.robot.as_str(),
        "robot_rejected": fin.device_rejected,
        "robot_link_rule": core.robot_link().map(|l| *l.stats()),
        "initial_ee_m": config.initial_ee_m,
        "final_ee_m": core.ee(),
    });
    if let serde_json::Value::Object(own) = own {
        summary.extend(own);
    }
    let mut text = fin.summary_head("");
    let _ = writeln!(
        text,
        "link      rx {} tx {} rejected {} {:?} seq gaps {}; setpoint age p50 {:.1} us p99 {:.1} us",
        link.rx,
        link.tx,
        link.rejected,
        link.rejected_by,
        link.seq_gaps,
        link.latency_us.p50,
        link.latency_us.p99
    );
    let _ = writeln!(
        text,
        "tracking  mean {:.3} mm, max {:.3} mm (while enabled)",
        tracking.mean * 1e3,
        tracking.max * 1e3
    );
    let p = fin.step.playout.stats();
    let _ = writeln!(
        text,
        "playout   delay {:.1} ms at the end (max {:.1} ms), held p50 {:.1} us p99 {:.1} us; \
         {} late, {} superseded, {} reordered dropped",
        p.delay_ms_final,
        p.delay_ms_max,
        fin.step.playout.held.percentiles().p50,
        fin.step.playout.held.percentiles().p99,
        p.late,
        p.superseded,
        p.dropped_reordered
    );
    let hold = &core.hold;
    let extra = format!(
        ", drift max {:.3} mm, resume jump max {:.3} mm",
        hold.drift_m_max * 1e3,
        hold.resume_jump_m_max * 1e3
    );
    write_hold_line(&mut text, &hold.counts, &extra);
    finish_summary(
        path,
        summary,
        text,
        &[(&link_rule, "master")],
        core.machine(),
    )?;
    Ok(())
}
