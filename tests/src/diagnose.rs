//! What the stations of a test did, from the files they leave in the test's directory (the
//! `<name>.json` summary each writes when it stops, and its `<name>.stderr`): for failure
//! messages ([`diagnose`]) and one comparable line per run ([`station_line`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use crate::{read_json, transitions};

/// Names of the stations that ran in `dir` (one per `<name>.stderr`), the slave first.
fn station_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| {
                let name = e.ok()?.file_name().into_string().ok()?;
                name.strip_suffix(".stderr").map(str::to_owned)
            })
            .collect()
        })
        .unwrap_or_default();
    names.sort_by_key(|n| (!n.starts_with("slave"), n.clone()));
    names
}

/// The number at `path` in a summary, NaN when absent.
pub fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or(f64::NAN)
}

/// HOLD entries of a summary by reason (from its transitions).
fn hold_reasons(summary: &serde_json::Value) -> (usize, String) {
    let mut by: BTreeMap<String, usize> = BTreeMap::new();
    for t in transitions(summary) {
        if t.1 == "hold" {
            *by.entry(format!("{}->hold {}", t.0, t.2)).or_default() += 1;
        }
    }
    let n = by.values().sum();
    let text = by
        .iter()
        .map(|(k, v)| format!("{k} x{v}"))
        .collect::<Vec<_>>()
        .join(", ");
    (n, text)
}

fn loop_text(s: &serde_json::Value) -> String {
    format!(
        "loop {} Hz: {} cycles, {} overruns, {} missed deadlines, lateness p50 {:.0} us p99 {:.0} \
         us max {:.0} us",
        num(s, &["loop", "rate_hz"]),
        num(s, &["loop", "cycles"]),
        num(s, &["loop", "overruns"]),
        num(s, &["loop", "missed_deadlines"]),
        num(s, &["loop", "lateness_us", "p50"]),
        num(s, &["loop", "lateness_us", "p99"]),
        num(s, &["loop", "lateness_us", "max"]),
    )
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    let skip = all.len().saturating_sub(lines);
    let mut out = String::new();
    if skip > 0 {
        let _ = writeln!(out, "    ... {skip} earlier lines");
    }
    for l in &all[skip..] {
        let _ = writeln!(out, "    {l}");
    }
    out
}

/// Everything a failure message should say about what the stations in `dir` did: for each, its
/// loop (cycles, overruns, missed deadlines, lateness), its HOLD entries and why, its `hold`,
/// `link` and `outbox` objects, any link-health report, the full transition list, and the
/// last lines of its stderr. A station that has not written a summary (still running, or
/// killed) is said so; its stderr is shown all the same.
#[must_use]
pub fn diagnose(dir: &Path) -> String {
    let mut out = format!("=== what the stations did (files in {})\n", dir.display());
    for name in station_names(dir) {
        let json = dir.join(format!("{name}.json"));
        match read_json(&json) {
            Ok(s) => {
                let (n, why) = hold_reasons(&s);
                let _ = writeln!(
                    out,
                    "--- {name}: final state {}; {}\n    HOLD entries {n}{}{}",
                    s["final_state"].as_str().unwrap_or("?"),
                    loop_text(&s),
                    if why.is_empty() {
                        String::new()
                    } else {
                        format!(" ({why})")
                    },
                    if s["hold"].is_null() {
                        String::new()
                    } else {
                        format!("; hold {}", s["hold"])
                    },
                );
                let _ = writeln!(out, "    link {}; outbox {}", s["link"], s["outbox"]);
                if let Some(obj) = s.as_object() {
                    for (k, v) in obj {
                        let k_l = k.to_lowercase();
                        if ["health", "budget", "watchdog", "stall", "phase_lock"]
                            .iter()
                            .any(|w| k_l.contains(w))
                        {
                            let _ = writeln!(out, "    {k} {v}");
                        }
                    }
                }
                let steps = transitions(&s);
                let _ = writeln!(out, "    {} transitions:", steps.len());
                const MAX: usize = 60;
                for t in steps.iter().take(MAX) {
                    let _ = writeln!(out, "      {:8.3} s  {} -> {} ({})", t.3, t.0, t.1, t.2);
                }
                if steps.len() > MAX {
                    let _ = writeln!(out, "      ... {} more", steps.len() - MAX);
                }
            }
            Err(e) => {
                let _ = writeln!(
                    out,
                    "--- {name}: no summary ({e:#}): still running, killed or failed"
                );
            }
        }
        let _ = writeln!(out, "    {name} stderr, last lines:");
        out.push_str(&tail(&dir.join(format!("{name}.stderr")), 15));
    }
    out
}

/// One line to compare runs by: each station's loop lateness p99 / max, overruns and HOLD
/// entries (with reasons).
#[must_use]
pub fn station_line(dir: &Path) -> String {
    let parts: Vec<String> = station_names(dir)
        .into_iter()
        .map(|name| match read_json(&dir.join(format!("{name}.json"))) {
            Ok(s) => {
                let (n, why) = hold_reasons(&s);
                format!(
                    "{name} lateness p99 {:.0} us max {:.0} us, {} overruns, {} missed, HOLD {n}{}",
                    num(&s, &["loop", "lateness_us", "p99"]),
                    num(&s, &["loop", "lateness_us", "max"]),
                    num(&s, &["loop", "overruns"]),
                    num(&s, &["loop", "missed_deadlines"]),
                    if why.is_empty() {
                        String::new()
                    } else {
                        format!(" ({why})")
                    },
                )
            }
            Err(_) => format!("{name}: no summary"),
        })
        .collect();
    format!("stations: {}", parts.join(" | "))
}

/// Runs a test body that keeps its stations and files in `dir`; an error it returns gets
/// [`diagnose`] appended. The body's stations are dropped (stopped with SIGTERM, so they write
/// their summaries) before the diagnosis is read.
pub fn diagnosed(dir: &Path, body: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    body(dir).map_err(|e| anyhow::anyhow!("{e:#}\n{}", diagnose(dir)))
}
