//! `noisy-host baseline`: this machine's own bare-loop lateness, with no load.

use std::process::ExitCode;
use std::time::Duration;

use noisy_host::MAX_RATE_HZ;

/// Measure this machine's own bare-loop lateness, with no load.
///
/// A bare sleep loop at normal scheduling (SCHED_OTHER)
/// that sleeps with clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to absolute deadlines
/// (timer slack 1 ns, as in the stations' loops) and does nothing else.
///
/// Reports its lateness (wake time minus deadline) at p50, p99, p99.9 and max, exact over
/// every tick, in microseconds, and how many ticks woke more than one period late. After such a
/// tick the loop skips the deadlines already past (counted as skipped periods) instead of
/// running catch-up ticks.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct Args {
    /// How long to measure, in seconds (> 0; e.g. 0.5)
    #[arg(long, value_name = "S", default_value = "10", value_parser = super::parse_duration)]
    duration: Duration,

    /// Loop rate in Hz, 1..=20000: one deadline every 1/HZ seconds
    #[arg(long, value_name = "HZ", default_value_t = 1_000,
          value_parser = clap::value_parser!(u32).range(1..=i64::from(MAX_RATE_HZ)))]
    rate_hz: u32,

    /// Print one JSON object (times in microseconds: p50_us, p99_us, p99_9_us, max_us, ...)
    /// instead of the one-line summary
    #[arg(long)]
    json: bool,
}

pub(crate) fn main(args: &Args) -> ExitCode {
    let report = match noisy_host::bare_loop(args.duration, args.rate_hz) {
        Ok(report) => report,
        Err(e) => {
            eprintln!("noisy-host baseline: {e}");
            return ExitCode::FAILURE;
        }
    };
    if args.json {
        match serde_json::to_string_pretty(&report) {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("noisy-host baseline: cannot encode the report: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        println!("{}", report.one_line());
    }
    ExitCode::SUCCESS
}
