//! What the load actually did: [`LoadReport`] and its parts.

use std::fmt;

use serde::Serialize;

use crate::latency::{LatencyReport, format_rate, format_us};
use crate::spec::LoadSpec;

/// The load that was actually applied, measured while it ran.
#[derive(Debug, Clone, Serialize)]
pub struct LoadReport {
    /// Seed of every random interval and length (pass it as `--seed` to draw the same ones).
    pub seed: u64,
    /// The spec that was applied (with `seed` filled in).
    pub spec: LoadSpec,
    /// From the start of the load to the stop request, in seconds.
    pub duration_s: f64,
    /// CPUs this process could run on (one steal thread each).
    pub cpus: Vec<usize>,
    /// CPU time this whole process used while the load ran (hogs, steal, probe, ...), in
    /// seconds.
    pub process_cpu_s: f64,
    /// The hogs, if any ran.
    pub hogs: Option<HogReport>,
    /// The steal threads, if any ran.
    pub steal: Option<StealReport>,
    /// The stalls, if any were asked for.
    pub stall: Option<StallReport>,
    /// The probe's lateness under the load, if the probe ran.
    pub probe: Option<LatencyReport>,
    /// What did not go as asked (SCHED_FIFO refused, a thread that panicked, ...).
    pub warnings: Vec<String>,
}

/// CPU hogs.
#[derive(Debug, Clone, Serialize)]
pub struct HogReport {
    /// Hog threads that ran.
    pub threads: u32,
    /// Asked busy fraction of every 10 ms.
    pub duty: f64,
    /// CPU time the hog threads consumed, in seconds.
    pub cpu_s: f64,
    /// `cpu_s / (threads * duration_s)`: the busy fraction they really got.
    pub achieved_duty: f64,
}

/// Emulated hypervisor steal.
#[derive(Debug, Clone, Serialize)]
pub struct StealReport {
    /// Steal threads that ran (one per CPU).
    pub threads: usize,
    /// Threads that ran at SCHED_FIFO `fifo_priority` (the others ran at normal priority).
    pub fifo_threads: usize,
    /// The SCHED_FIFO priority asked for.
    pub fifo_priority: i32,
    /// Bursts, over all CPUs.
    pub bursts: u64,
    /// Wall time of all bursts, in milliseconds.
    pub total_ms: f64,
    /// Longest burst, in milliseconds.
    pub max_ms: f64,
    /// CPU time the steal threads spent during bursts, in milliseconds (below `total_ms` when
    /// something preempted them: RT throttling, or normal priority after a refusal).
    pub on_cpu_ms: f64,
    /// `total_ms` over `threads * duration`: the share of the CPUs taken.
    pub fraction: f64,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (-1: RT throttling off).
    pub rt_runtime_us: Option<i64>,
    /// `/proc/sys/kernel/sched_rt_period_us`.
    pub rt_period_us: Option<i64>,
    /// The same per CPU.
    pub per_cpu: Vec<StealCpuReport>,
}

/// Steal on one CPU.
#[derive(Debug, Clone, Serialize)]
pub struct StealCpuReport {
    /// The CPU.
    pub cpu: usize,
    /// Whether the thread was pinned to it.
    pub pinned: bool,
    /// Whether the thread ran at SCHED_FIFO.
    pub fifo: bool,
    /// Bursts.
    pub bursts: u64,
    /// Wall time of the bursts, in milliseconds.
    pub total_ms: f64,
    /// Longest burst, in milliseconds.
    pub max_ms: f64,
    /// CPU time spent during bursts, in milliseconds.
    pub on_cpu_ms: f64,
}

/// Whole-process stalls (SIGSTOP ... SIGCONT).
#[derive(Debug, Clone, Serialize)]
pub struct StallReport {
    /// Names looked for.
    pub names: Vec<String>,
    /// Stalls applied.
    pub stalls: u64,
    /// Time processes spent stopped, in milliseconds.
    pub total_ms: f64,
    /// Longest stall, in milliseconds.
    pub max_ms: f64,
    /// Per process.
    pub processes: Vec<StalledProcess>,
    /// Times a stall was due and no process of those names was running.
    pub no_target: u64,
    /// Picked processes that were gone before SIGSTOP reached them.
    pub vanished: u64,
    /// Picked processes we were not allowed to signal (EPERM).
    pub refused: u64,
    /// Every stall, in order.
    pub events: Vec<StallEvent>,
}

/// Stalls of one process.
#[derive(Debug, Clone, Serialize)]
pub struct StalledProcess {
    /// Its pid.
    pub pid: u32,
    /// Its name.
    pub name: String,
    /// Stalls.
    pub stalls: u64,
    /// Time stopped, in milliseconds.
    pub total_ms: f64,
    /// Longest stall, in milliseconds.
    pub max_ms: f64,
}

/// One stall.
#[derive(Debug, Clone, Serialize)]
pub struct StallEvent {
    /// The process.
    pub pid: u32,
    /// Its name.
    pub name: String,
    /// When SIGSTOP was sent, in seconds since the load started.
    pub at_s: f64,
    /// From SIGSTOP to SIGCONT, in milliseconds.
    pub ms: f64,
}

impl StallReport {
    pub(crate) fn new(names: Vec<String>) -> Self {
        Self {
            names,
            stalls: 0,
            total_ms: 0.0,
            max_ms: 0.0,
            processes: Vec::new(),
            no_target: 0,
            vanished: 0,
            refused: 0,
            events: Vec::new(),
        }
    }

    pub(crate) fn record(&mut self, event: StallEvent) {
        self.stalls += 1;
        self.total_ms += event.ms;
        self.max_ms = self.max_ms.max(event.ms);
        match self.processes.iter_mut().find(|p| p.pid == event.pid) {
            Some(p) => {
                p.stalls += 1;
                p.total_ms += event.ms;
                p.max_ms = p.max_ms.max(event.ms);
            }
            None => self.processes.push(StalledProcess {
                pid: event.pid,
                name: event.name.clone(),
                stalls: 1,
                total_ms: event.ms,
                max_ms: event.ms,
            }),
        }
        self.events.push(event);
    }
}

fn cpu_list(cpus: &[usize]) -> String {
    match cpus {
        [] => "no CPUs".to_owned(),
        [one] => format!("CPU {one}"),
        [first, .., last] if last - first + 1 == cpus.len() => format!("CPUs {first}-{last}"),
        _ => format!(
            "CPUs {}",
            cpus.iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(",")
        ),
    }
}

fn plural(n: u64, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// The one-paragraph summary for people.
impl fmt::Display for LoadReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "noisy-host load, {:.1} s, seed {}: ",
            self.duration_s, self.seed
        )?;
        let mut parts = Vec::new();
        if let Some(h) = &self.hogs {
            parts.push(format!(
                "{} at duty {:.2} used {:.1} s of CPU (duty achieved {:.2})",
                plural(u64::from(h.threads), "hog", "hogs"),
                h.duty,
                h.cpu_s,
                h.achieved_duty
            ));
        }
        if let Some(s) = &self.steal {
            let prio = if s.fifo_threads == s.threads {
                format!("SCHED_FIFO {}", s.fifo_priority)
            } else if s.fifo_threads == 0 {
                "normal priority (SCHED_FIFO refused)".to_owned()
            } else {
                format!(
                    "SCHED_FIFO {} on {} of them (refused on the others)",
                    s.fifo_priority, s.fifo_threads
                )
            };
            let cpus: Vec<usize> = s.per_cpu.iter().map(|c| c.cpu).collect();
            let mut part = format!(
                "steal on {} at {prio}: {}, {:.2} s in all ({:.1}% of those CPUs, {:.2} s of it \
                 on CPU), longest {:.1} ms",
                cpu_list(&cpus),
                plural(s.bursts, "burst", "bursts"),
                s.total_ms / 1e3,
                100.0 * s.fraction,
                s.on_cpu_ms / 1e3,
                s.max_ms
            );
            match (s.rt_runtime_us, s.rt_period_us) {
                (Some(-1), _) => part.push_str(", RT throttling off"),
                (Some(rt), Some(period)) => part.push_str(&format!(
                    ", RT throttling on (SCHED_FIFO may use {rt} us of every {period} us)"
                )),
                _ => {}
            }
            parts.push(part);
        }
        if let Some(s) = &self.stall {
            let who = s
                .processes
                .iter()
                .map(|p| format!("{} {} x{}", p.name, p.pid, p.stalls))
                .collect::<Vec<_>>()
                .join(", ");
            let mut part = format!(
                "stall of {}: {}",
                s.names.join(","),
                plural(s.stalls, "stall", "stalls")
            );
            if s.stalls > 0 {
                part.push_str(&format!(
                    " ({who}), {:.2} s in all, longest {:.1} ms",
                    s.total_ms / 1e3,
                    s.max_ms
                ));
            }
            if s.no_target > 0 {
                part.push_str(&format!(
                    ", {} found no such process",
                    plural(s.no_target, "time", "times")
                ));
            }
            if s.vanished + s.refused > 0 {
                part.push_str(&format!(", {} vanished, {} refused", s.vanished, s.refused));
            }
            parts.push(part);
        }
        if parts.is_empty() {
            f.write_str("no load")?;
        } else {
            f.write_str(&parts.join("; "))?;
        }
        f.write_str(".")?;
        match &self.probe {
            Some(p) if p.ticks > 0 => {
                write!(
                    f,
                    " The host's bare {} loop next to it: lateness p50 {}, p99 {}, p99.9 {}, \
                     max {}; {} later than a period",
                    format_rate(p.rate_hz),
                    format_us(p.p50_us),
                    format_us(p.p99_us),
                    format_us(p.p99_9_us),
                    format_us(p.max_us),
                    plural(p.late_ticks, "tick", "ticks"),
                )?;
                if p.missed_periods > 0 {
                    write!(f, " ({} periods skipped)", p.missed_periods)?;
                }
                f.write_str(".")?;
            }
            Some(_) => f.write_str(" The probe ran no tick.")?,
            None => {}
        }
        for w in &self.warnings {
            write!(f, " Warning: {w}.")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_read_well() {
        assert_eq!(cpu_list(&[0, 1]), "CPUs 0-1");
        assert_eq!(cpu_list(&[3]), "CPU 3");
        assert_eq!(cpu_list(&[0, 2, 3]), "CPUs 0,2,3");
    }

    #[test]
    fn stall_records_add_up_per_process() {
        let mut s = StallReport::new(vec!["a".into()]);
        for (pid, ms) in [(10, 5.0), (11, 40.0), (10, 7.0)] {
            s.record(StallEvent {
                pid,
                name: "a".into(),
                at_s: 0.0,
                ms,
            });
        }
        assert_eq!(s.stalls, 3);
        assert_eq!(s.max_ms, 40.0);
        assert_eq!(s.processes.len(), 2);
        assert_eq!(s.processes[0].stalls, 2);
        assert_eq!(s.processes[0].max_ms, 7.0);
    }
}
