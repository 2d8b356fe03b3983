//! Runs scenarios one after the other (never two at once: the stations are real-time
//! processes on a 2-core machine), measures each, and writes the report: `report.json`,
//! `timelines/<scenario>.json`, the SVG plots and `report.md`.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};

use crate::metrics::{self, Margins};
use crate::report::{LoopBaseline, Machine, Report, ScenarioReport, Timeline, Verdict};
use crate::run;
use crate::scenario::Scenario;

/// How a matrix is run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Where the report goes.
    pub out: PathBuf,
    /// The short matrix.
    pub quick: bool,
    /// Only scenarios whose name contains one of these (empty: all).
    pub only: Vec<String>,
    /// Keep each run's summaries, recordings and logs under `out/runs/<scenario>/`.
    pub keep: bool,
    /// Seconds of the bare 1 kHz loop measured before and after (0: none).
    pub baseline_s: f64,
    /// The timing margins the checks use.
    pub margins: Margins,
}

/// The scenarios `opts` selects, in matrix order.
#[must_use]
pub fn selected(opts: &Options) -> Vec<Scenario> {
    crate::scenario::matrix(opts.quick)
        .into_iter()
        .filter(|s| opts.only.is_empty() || opts.only.iter().any(|o| s.name.contains(o.as_str())))
        .collect()
}

/// Runs one scenario in `dir` and measures it; a run that fails is an `error` verdict.
pub fn run_one(s: &Scenario, dir: &Path, margins: Margins) -> (ScenarioReport, Timeline) {
    let measured = run::run(s, dir).and_then(|files| metrics::measure(s, &files, margins));
    match measured {
        Ok(m) => {
            let pass = m.checks.iter().all(|c| c.pass);
            (
                ScenarioReport {
                    scenario: s.clone(),
                    metrics: m.metrics,
                    checks: m.checks,
                    verdict: if pass { Verdict::Pass } else { Verdict::Fail },
                    error: None,
                    files: None,
                },
                m.timeline,
            )
        }
        Err(e) => (
            ScenarioReport {
                scenario: s.clone(),
                metrics: crate::report::Metrics::default(),
                checks: Vec::new(),
                verdict: Verdict::Error,
                error: Some(format!("{e:#}")),
                files: None,
            },
            Timeline {
                name: s.name.clone(),
                ..Timeline::default()
            },
        ),
    }
}

fn baseline(secs: f64) -> LoopBaseline {
    if secs <= 0.0 {
        return LoopBaseline::default();
    }
    match noisy_host::bare_loop(Duration::from_secs_f64(secs), 1000) {
        Ok(r) => LoopBaseline {
            duration_s: r.duration_s,
            p50_us: r.p50_us,
            p99_us: r.p99_us,
            max_us: r.max_us,
        },
        Err(_) => LoopBaseline::default(),
    }
}

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_owned())
        .unwrap_or_else(|_| "unknown".into())
}

/// `2026-12-19T18:40:00Z` of a UNIX time (the civil calendar from days, proleptic
/// Gregorian).
#[must_use]
pub fn rfc3339(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// Runs the selected scenarios and writes the report into `opts.out`; `progress` is told
/// each scenario as it starts (index, count, name) and ends (its one-line result).
pub fn run_matrix(opts: &Options, mut progress: impl FnMut(&str)) -> Result<Report> {
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    let scenarios = selected(opts);
    let started = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    progress(&format!(
        "teleop-lab: {} scenario(s), about {:.0} s of runs; bare 1 kHz loop first",
        scenarios.len(),
        scenarios.iter().map(|s| s.duration_s + 6.0).sum::<f64>()
    ));
    let before = baseline(opts.baseline_s);
    let runs = tempfile::tempdir().context("creating a temporary directory")?;
    let mut reports = Vec::new();
    let mut timelines = Vec::new();
    for (i, s) in scenarios.iter().enumerate() {
        progress(&format!(
            "[{}/{}] {} ({:.0} s)",
            i + 1,
            scenarios.len(),
            s.name,
            s.duration_s
        ));
        let dir = if opts.keep {
            opts.out.join("runs").join(&s.name)
        } else {
            runs.path().join(&s.name)
        };
        let (mut r, t) = run_one(s, &dir, opts.margins);
        if opts.keep {
            r.files = Some(format!("runs/{}", s.name));
        } else {
            let _ = std::fs::remove_dir_all(&dir);
        }
        progress(&format!("        {}", one_line(&r)));
        reports.push(r);
        timelines.push(t);
    }
    let after = baseline(opts.baseline_s);
    let passed = reports
        .iter()
        .filter(|r| r.verdict == Verdict::Pass)
        .count();
    let report = Report {
        tool: format!("teleop-lab {}", env!("CARGO_PKG_VERSION")),
        started_utc: rfc3339(started),
        quick: opts.quick,
        margins: opts.margins,
        machine: Machine {
            host: read_trimmed("/proc/sys/kernel/hostname"),
            cpus: noisy_host::allowed_cpu_count(),
            kernel: read_trimmed("/proc/sys/kernel/osrelease"),
            bare_loop_before: before,
            bare_loop_after: after,
        },
        failed: reports.len() - passed,
        passed,
        scenarios: reports,
    };
    write(&opts.out, &report, &timelines)?;
    Ok(report)
}

/// Writes `report.json`, the timelines, the plots and `report.md` into `out`.
pub fn write(out: &Path, report: &Report, timelines: &[Timeline]) -> Result<()> {
    let json = serde_json::to_string_pretty(report)?;
    std::fs::write(out.join("report.json"), json + "\n").context("writing report.json")?;
    let tdir = out.join("timelines");
    std::fs::create_dir_all(&tdir)?;
    for t in timelines {
        std::fs::write(
            tdir.join(format!("{}.json", t.name)),
            serde_json::to_string(t)?,
        )?;
    }
    let plots = crate::plots::write_all(&out.join("plots"), report, timelines)
        .context("drawing the plots")?;
    let plots: Vec<String> = plots.into_iter().map(|p| format!("plots/{p}")).collect();
    std::fs::write(
        out.join("report.md"),
        crate::markdown::render(report, &plots),
    )
    .context("writing report.md")?;
    Ok(())
}

/// One line of a scenario's result, for the progress output.
#[must_use]
pub fn one_line(r: &ScenarioReport) -> String {
    let m = &r.metrics;
    match r.verdict {
        Verdict::Error => format!(
            "ERROR: {}",
            r.error
                .as_deref()
                .unwrap_or("")
                .lines()
                .next()
                .unwrap_or("")
        ),
        v => {
            let failed: Vec<&str> = r
                .checks
                .iter()
                .filter(|c| !c.pass)
                .map(|c| c.expect.as_str())
                .collect();
            format!(
                "{}: tracking {:.2}/{:.2} mm, HOLD {} ({:.2} s, {} false), detect {:.0} ms, \
                 back {:.0} ms, stale applied {}{}",
                if v == Verdict::Pass { "PASS" } else { "FAIL" },
                m.tracking_error_m.mean * 1e3,
                m.tracking_error_m.max * 1e3,
                m.hold_entries,
                m.hold_s,
                m.false_holds,
                m.detect_ms_max,
                m.recovery_ms_max,
                m.stale_applied,
                if failed.is_empty() {
                    String::new()
                } else {
                    format!("; failed: {}", failed.join("; "))
                }
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::rfc3339;

    #[test]
    fn dates_are_civil() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_797_700_000), "2026-12-19T17:06:40Z");
    }
}
