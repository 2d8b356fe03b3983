//! `report.md`: a matrix run for people. The run and the machine with its timing baseline,
//! one table row per scenario (its link and faults, verdict and main metrics), the checks
//! that failed, the plots embedded and the timelines linked.

use std::fmt::Write as _;
use std::path::Path;

use crate::plots::short;
use crate::report::{LoopBaseline, Report, ScenarioReport, Verdict};
use crate::scenario::Link;

/// The summary table's header.
const TABLE_HEADER: &str = "| Scenario | Transport | Mode | Link | Faults | Verdict \
    | Tracking mean / max (mm) | Effort (mJ) | HOLD entries | Time in HOLD (s) \
    | False HOLDs | Detect max (late) (ms) | Re-arm / recovery max (ms) | Stale rejected \
    | Stale applied | Lost / dup / reordered | Playout max (ms) | RTT p50 (ms) |";

/// Shown for what does not apply (no fault: no detection time).
const NA: &str = "-";

/// `report.md` of a report: `plots` are the file names `plots::write_all` returned (linked/
/// embedded relative to the report's directory: the caller prefixes them with the plots'
/// directory when that is not the report's). Timelines (`timeline-*.svg`) are linked, from
/// their scenario's row and in a list of their own; the other plots are embedded.
#[must_use]
pub fn render(report: &Report, plots: &[String]) -> String {
    let mut md = String::new();
    let run = if report.quick { "quick" } else { "full" };
    let _ = writeln!(md, "# Fault matrix, {} ({run})\n", report.started_utc);
    let errors = report
        .scenarios
        .iter()
        .filter(|r| r.verdict == Verdict::Error)
        .count();
    let _ = write!(
        md,
        "{}: **{} passed, {} failed** of {} scenarios",
        report.tool,
        report.passed,
        report.failed,
        report.scenarios.len()
    );
    if errors > 0 {
        let _ = write!(md, " ({errors} could not be run or measured)");
    }
    md.push_str(".\n\n");
    let _ = writeln!(
        md,
        "Timing judged against {}: re-armed within {} ms of the link's return, HOLD at most {} \
         ms later than the link rule promises (the budget from the last setpoint in, plus the \
         slave's own loop stall then: the figure in brackets after the detection time).\n",
        if report.margins == crate::metrics::Margins::TARGETS {
            "the targets"
        } else {
            "margins for a loaded host"
        },
        report.margins.recovery_ms,
        report.margins.detect_ms
    );

    let m = &report.machine;
    let _ = writeln!(
        md,
        "## Machine\n\nHost {}, {} CPUs, kernel {}.\n",
        m.host, m.cpus, m.kernel
    );
    md.push_str(
        "A bare 1 kHz sleep loop's lateness, before the first scenario and after the last:\n\n",
    );
    md.push_str("| | Seconds | p50 (us) | p99 (us) | Max (us) |\n|---|---:|---:|---:|---:|\n");
    for (when, b) in [
        ("before", &m.bare_loop_before),
        ("after", &m.bare_loop_after),
    ] {
        md.push_str(&baseline_row(when, b));
    }

    md.push_str("\n## Summary\n\n");
    md.push_str(TABLE_HEADER);
    md.push('\n');
    md.push_str("|---|---|---|---|---|---|");
    md.push_str(&"---:|".repeat(12));
    md.push('\n');
    for r in &report.scenarios {
        md.push_str(&summary_row(r, timeline_of(&r.scenario.name, plots)));
    }

    md.push_str("\n## Failed checks\n");
    let failing: Vec<&ScenarioReport> = report
        .scenarios
        .iter()
        .filter(|r| r.verdict != Verdict::Pass)
        .collect();
    if failing.is_empty() {
        md.push_str("\nNone: every scenario passed.\n");
    }
    for r in failing {
        md.push_str(&failed_checks(r));
    }

    let (timelines, others): (Vec<&String>, Vec<&String>) =
        plots.iter().partition(|p| is_timeline(p));
    if !others.is_empty() {
        md.push_str("\n## Plots\n");
        for p in others {
            let title = plot_title(p);
            let _ = writeln!(md, "\n### {title}\n\n![{title}]({})", link_target(p));
        }
    }
    if !timelines.is_empty() {
        md.push_str("\n## Timelines\n\n");
        md.push_str(
            "Per scenario: the tracking error, the one-way delay configured and measured, \
             the slave's state and the faults.\n\n",
        );
        for p in timelines {
            let name = file_name(p)
                .trim_start_matches("timeline-")
                .trim_end_matches(".svg");
            let _ = writeln!(md, "- [{name}]({})", link_target(p));
        }
    }
    md
}

/// A row of the baseline's table (`-` when it was not measured).
fn baseline_row(when: &str, b: &LoopBaseline) -> String {
    if b.duration_s <= 0.0 {
        return format!("| {when} | {NA} | {NA} | {NA} | {NA} |\n");
    }
    format!(
        "| {when} | {} | {} | {} | {} |\n",
        f1(b.duration_s),
        f1(b.p50_us),
        f1(b.p99_us),
        f1(b.max_us)
    )
}

/// A row of the summary table; `timeline` the scenario's timeline plot, if drawn.
fn summary_row(r: &ScenarioReport, timeline: Option<&str>) -> String {
    let s = &r.scenario;
    let m = &r.metrics;
    let name = match timeline {
        Some(t) => format!("[{}]({})", s.name, link_target(t)),
        None => s.name.clone(),
    };
    let faults = if s.faults.is_empty() {
        NA.to_owned()
    } else {
        s.faults
            .iter()
            .map(crate::scenario::Fault::label)
            .collect::<Vec<_>>()
            .join("; ")
    };
    let mut cells = vec![
        name,
        s.transport.as_str().to_owned(),
        s.mode.as_str().to_owned(),
        link(&s.link),
        faults,
        verdict(r.verdict).to_owned(),
    ];
    if r.verdict == Verdict::Error {
        // Nothing was measured.
        cells.extend(std::iter::repeat_n(NA.to_owned(), 12));
    } else {
        let enabled = m.enabled_s > 0.0;
        let faulted = m.faults > 0;
        let mut recovery = format!("{} / {}", f1(m.rearm_ms_max), f1(m.recovery_ms_max));
        if m.unrecovered > 0 {
            let _ = write!(recovery, " ({} unrecovered)", m.unrecovered);
        }
        let msgs = &m.messages;
        cells.extend([
            if enabled {
                format!(
                    "{} / {}",
                    f2(m.tracking_error_m.mean * 1e3),
                    f2(m.tracking_error_m.max * 1e3)
                )
            } else {
                NA.to_owned()
            },
            if enabled {
                f2(m.effort_j * 1e3)
            } else {
                NA.to_owned()
            },
            m.hold_entries.to_string(),
            f2(m.hold_s),
            m.false_holds.to_string(),
            if faulted {
                format!("{} ({})", f1(m.detect_ms_max), f1(m.detect_late_ms_max))
            } else {
                NA.to_owned()
            },
            if faulted || m.unrecovered > 0 {
                recovery
            } else {
                NA.to_owned()
            },
            msgs.stale_rejected.to_string(),
            m.stale_applied.to_string(),
            format!("{} / {} / {}", msgs.lost, msgs.duplicated, msgs.reordered),
            f1(m.playout_ms_max),
            if m.rtt_ms_p50 > 0.0 {
                f1(m.rtt_ms_p50)
            } else {
                NA.to_owned()
            },
        ]);
    }
    // Every cell escaped once, here.
    let cells: Vec<String> = cells.iter().map(|c| cell(c)).collect();
    format!("| {} |\n", cells.join(" | "))
}

/// The part of "Failed checks" of a scenario that did not pass.
fn failed_checks(r: &ScenarioReport) -> String {
    let mut md = format!("\n### {} ({})\n\n", r.scenario.name, verdict(r.verdict));
    let mut any = false;
    for c in r.checks.iter().filter(|c| !c.pass) {
        let _ = writeln!(md, "- {} — {}", one_line(&c.expect), one_line(&c.measured));
        any = true;
    }
    if let Some(e) = &r.error {
        md.push_str("- error:\n\n  ```text\n");
        for line in e.replace("```", "'''").lines() {
            let _ = writeln!(md, "  {line}");
        }
        md.push_str("  ```\n");
        any = true;
    }
    if !any {
        md.push_str("- no failing check recorded\n");
    }
    md
}

/// The verdict's word.
const fn verdict(v: Verdict) -> &'static str {
    match v {
        Verdict::Pass => "PASS",
        Verdict::Fail => "FAIL",
        Verdict::Error => "ERROR",
    }
}

/// A link, e.g. `100 ms ± 10 normal, loss 5 %, bursts 0.0005/0.02`.
fn link(l: &Link) -> String {
    let mut s = format!("{} ms", short(l.delay_ms));
    if l.jitter_ms > 0.0 {
        let _ = write!(s, " ± {} {}", short(l.jitter_ms), l.jitter.as_str());
    }
    if l.loss > 0.0 {
        let _ = write!(s, ", loss {} %", short(l.loss * 100.0));
    }
    if let Some(b) = l.bursts {
        let _ = write!(s, ", bursts {}/{}", b.p, b.r);
    }
    s
}

/// The timeline plot of scenario `name` among `plots`.
fn timeline_of<'a>(name: &str, plots: &'a [String]) -> Option<&'a str> {
    let file = crate::plots::timeline_file(name);
    plots
        .iter()
        .map(String::as_str)
        .find(|p| file_name(p) == file)
}

/// Whether a plot is a timeline.
fn is_timeline(plot: &str) -> bool {
    file_name(plot).starts_with("timeline-")
}

/// The last component of a relative path.
fn file_name(path: &str) -> &str {
    Path::new(path)
        .file_name()
        .and_then(|f| f.to_str())
        .unwrap_or(path)
}

/// A plot's heading, from its file name.
fn plot_title(plot: &str) -> String {
    match file_name(plot) {
        "tracking-vs-delay.svg" => "Tracking error vs delay".to_owned(),
        "effort-vs-delay.svg" => "Operator effort vs delay".to_owned(),
        "hold-vs-loss.svg" => "Time in HOLD vs random loss".to_owned(),
        "recovery-vs-outage.svg" => "Recovery vs outage length".to_owned(),
        other => {
            let stem = other.strip_suffix(".svg").unwrap_or(other);
            one_line(&stem.replace(['-', '_'], " "))
        }
    }
}

/// A path as a Markdown link's target (in `<...>` when it has spaces or parentheses).
fn link_target(path: &str) -> String {
    if path.contains([' ', '(', ')']) {
        format!("<{path}>")
    } else {
        path.to_owned()
    }
}

/// `s` on one line.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// `s` as a table cell: on one line, `|` escaped.
fn cell(s: &str) -> String {
    one_line(s).replace('|', "\\|")
}

/// `v` with 1 decimal.
fn f1(v: f64) -> String {
    format!("{v:.1}")
}

/// `v` with 2 decimals.
fn f2(v: f64) -> String {
    format!("{v:.2}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{Check, Machine, MeanMax, Messages, Metrics};
    use crate::scenario::{Bursts, Direction, Fault, Jitter, Mode, Scenario, Transport};

    fn report() -> Report {
        let mut clean = Scenario::new("tcp-delay-100-jitter-10", Transport::Tcp, Mode::Tmi, 6.0);
        clean.link.delay_ms = 100.0;
        clean.link.jitter_ms = 10.0;
        clean.link.jitter = Jitter::Normal;
        let mut lossy = Scenario::new("udp|weird", Transport::Udp, Mode::Rehab, 6.0);
        lossy.link.loss = 0.05;
        lossy.link.bursts = Some(Bursts { p: 0.0005, r: 0.02 });
        let mut cut = Scenario::new("tcp-reset-1", Transport::Tcp, Mode::Tmi, 8.0);
        cut.faults.push(Fault::Outage {
            at_s: 5.0,
            for_s: 1.0,
            direction: Direction::Both,
            reset: true,
        });
        let broken = Scenario::new("tcp-broken", Transport::Tcp, Mode::Tmi, 6.0);
        let metrics = Metrics {
            tracking_error_m: MeanMax {
                mean: 0.00123,
                max: 0.0045,
            },
            effort_j: 0.0125,
            enabled_s: 4.0,
            rtt_ms_p50: 201.4,
            messages: Messages {
                sent: 6000,
                lost: 3,
                duplicated: 2,
                reordered: 1,
                stale_rejected: 7,
            },
            ..Metrics::default()
        };
        let pass = |expect: &str| Check {
            expect: expect.to_owned(),
            pass: true,
            measured: "ok".to_owned(),
        };
        let scenarios = vec![
            ScenarioReport {
                scenario: clean,
                metrics,
                checks: vec![pass("no HOLD once ENABLED")],
                verdict: Verdict::Pass,
                error: None,
                files: None,
            },
            ScenarioReport {
                scenario: lossy,
                metrics,
                checks: vec![pass("no HOLD once ENABLED")],
                verdict: Verdict::Pass,
                error: None,
                files: None,
            },
            ScenarioReport {
                scenario: cut,
                metrics: Metrics {
                    faults: 1,
                    detect_ms_max: 41.25,
                    rearm_ms_max: 450.0,
                    recovery_ms_max: 1200.0,
                    hold_entries: 1,
                    hold_s: 1.5,
                    ..metrics
                },
                checks: vec![
                    pass("HOLD within the budget"),
                    Check {
                        expect: "re-armed within 300 ms of the link's return".to_owned(),
                        pass: false,
                        measured: "450 ms".to_owned(),
                    },
                ],
                verdict: Verdict::Fail,
                error: None,
                files: None,
            },
            ScenarioReport {
                scenario: broken,
                metrics: Metrics::default(),
                checks: Vec::new(),
                verdict: Verdict::Error,
                error: Some("the slave did not start\ncaused by: no such file".to_owned()),
                files: None,
            },
        ];
        Report {
            tool: "teleop-lab 0.1.0".to_owned(),
            started_utc: "2026-12-19T18:40:00Z".to_owned(),
            quick: true,
            margins: crate::metrics::Margins::TARGETS,
            machine: Machine {
                host: "bench-host".to_owned(),
                cpus: 8,
                kernel: "6.8.0-rt".to_owned(),
                bare_loop_before: LoopBaseline {
                    duration_s: 2.0,
                    p50_us: 55.0,
                    p99_us: 80.5,
                    max_us: 312.25,
                },
                bare_loop_after: LoopBaseline::default(),
            },
            scenarios,
            passed: 2,
            failed: 2,
        }
    }

    /// The table's rows (the header and the separator included).
    fn table(md: &str) -> Vec<&str> {
        md.lines()
            .skip_while(|l| !l.starts_with("| Scenario |"))
            .take_while(|l| l.starts_with('|'))
            .collect()
    }

    /// The cells of a row (escaped `|` kept inside its cell).
    fn cells(row: &str) -> Vec<String> {
        let row = row.replace("\\|", "\u{0}");
        row.trim()
            .trim_matches('|')
            .split('|')
            .map(|c| c.trim().replace('\u{0}', "\\|"))
            .collect()
    }

    #[test]
    fn the_report_has_a_row_per_scenario_and_the_failed_checks() {
        let plots: Vec<String> = [
            "plots/tracking-vs-delay.svg",
            "plots/recovery-vs-outage.svg",
            "plots/timeline-tcp-reset-1.svg",
            "plots/timeline-tcp-delay-100-jitter-10.svg",
        ]
        .map(str::to_owned)
        .to_vec();
        let md = render(&report(), &plots);
        assert!(
            md.starts_with("# Fault matrix, 2026-12-19T18:40:00Z (quick)"),
            "{md}"
        );
        assert!(md.contains("**2 passed, 2 failed** of 4 scenarios"));
        assert!(md.contains("bench-host, 8 CPUs, kernel 6.8.0-rt"));
        assert!(
            md.contains("| before | 2.0 | 55.0 | 80.5 | 312.2 |"),
            "{md}"
        );

        let rows = table(&md);
        assert_eq!(rows[0], TABLE_HEADER);
        assert_eq!(rows.len(), 2 + 4, "{rows:#?}");
        let width = cells(rows[0]).len();
        assert_eq!(width, 18);
        for r in &rows[1..] {
            assert_eq!(cells(r).len(), width, "{r}");
        }
        let clean = cells(rows[2]);
        assert_eq!(
            clean[0],
            "[tcp-delay-100-jitter-10](plots/timeline-tcp-delay-100-jitter-10.svg)"
        );
        assert_eq!(clean[3], "100 ms ± 10 normal");
        assert_eq!(clean[4], "-");
        assert_eq!(clean[5], "PASS");
        assert_eq!(clean[6], "1.23 / 4.50");
        assert_eq!(clean[7], "12.50");
        assert_eq!(clean[11], "-", "no fault: no detection");
        assert_eq!(clean[15], "3 / 2 / 1");
        assert_eq!(clean[17], "201.4");
        let lossy = cells(rows[3]);
        assert_eq!(lossy[0], "udp\\|weird");
        assert_eq!(lossy[3], "0 ms, loss 5 %, bursts 0.0005/0.02");
        let cut = cells(rows[4]);
        assert_eq!(cut[4], "reset 1 s");
        assert_eq!(cut[5], "FAIL");
        assert_eq!(cut[11], "41.2 (0.0)");
        assert_eq!(cut[12], "450.0 / 1200.0");
        let broken = cells(rows[5]);
        assert_eq!(broken[5], "ERROR");
        assert!(broken[6..].iter().all(|c| c == "-"), "{broken:?}");

        let failed = md
            .split("## Failed checks")
            .nth(1)
            .and_then(|s| s.split("\n## ").next())
            .unwrap_or_default();
        assert!(failed.contains("### tcp-reset-1 (FAIL)"), "{failed}");
        assert!(failed.contains("- re-armed within 300 ms of the link's return — 450 ms"));
        assert!(
            !failed.contains("HOLD within the budget"),
            "a passing check"
        );
        assert!(failed.contains("### tcp-broken (ERROR)"));
        assert!(failed.contains("  the slave did not start\n  caused by: no such file"));
        assert!(!failed.contains("tcp-delay-100"));

        assert!(md.contains("![Tracking error vs delay](plots/tracking-vs-delay.svg)"));
        assert!(md.contains("![Recovery vs outage length](plots/recovery-vs-outage.svg)"));
        assert!(!md.contains("![tcp-reset-1"), "timelines are not embedded");
        let timelines = md.split("## Timelines").nth(1).unwrap_or_default();
        assert!(timelines.contains("- [tcp-reset-1](plots/timeline-tcp-reset-1.svg)"));
    }

    #[test]
    fn all_passing_and_no_plots() {
        let mut r = report();
        r.scenarios.truncate(2);
        r.passed = 2;
        r.failed = 0;
        let md = render(&r, &[]);
        assert!(md.contains("## Failed checks\n\nNone: every scenario passed."));
        assert!(!md.contains("## Plots"));
        assert!(!md.contains("## Timelines"));
        assert_eq!(table(&md).len(), 2 + 2);

        r.scenarios.clear();
        let md = render(&r, &[]);
        assert_eq!(table(&md).len(), 2);
    }
}
