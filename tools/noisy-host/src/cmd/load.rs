//! `noisy-host load`: the load alone.

use std::path::PathBuf;
use std::process::ExitCode;
use std::thread;
use std::time::{Duration, Instant};

use anyhow::Context;
use noisy_host::{Load, LoadReport};
use serde::Serialize;

use super::ReportFile;
use super::load_args::LoadArgs;

/// How often the end of the run and signals are checked.
const POLL: Duration = Duration::from_millis(10);

/// Apply the load alone, until --duration or Ctrl-C; then report it.
///
/// Applies the load without a command, until --duration elapses or SIGINT (Ctrl-C), SIGTERM or
/// SIGHUP arrives; then stops it (continuing every process it stopped) and prints the same
/// one-paragraph report as `run` to stderr, with the probe's bare-loop lateness under the load.
///
/// Exit code: 0 when the load ran and stopped (by --duration or a signal); 2 for a usage
/// error; 1 if noisy-host failed.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct Args {
    #[command(flatten)]
    load: LoadArgs,

    /// How long to apply the load, in seconds (> 0; e.g. 20) [default: until SIGINT or
    /// SIGTERM]
    #[arg(long, value_name = "S", value_parser = super::parse_duration)]
    duration: Option<Duration>,

    /// Also write the report as JSON to this file (times in milliseconds, probe lateness in
    /// microseconds)
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,
}

/// The `--report` file's contents.
#[derive(Serialize)]
struct LoadRunReport<'a> {
    /// `duration`, or the signal that ended the load.
    ended_by: &'static str,
    #[serde(flatten)]
    load: &'a LoadReport,
}

pub(crate) fn main(args: &Args) -> ExitCode {
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("noisy-host load: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    let spec = args.load.spec_or_exit("load");
    let report_file = args.report.as_deref().map(ReportFile::create).transpose()?;
    noisy_host::catch_termination().context("cannot set up signal handling")?;
    let load = Load::start(&spec).context("cannot start the load")?;
    for w in load.warnings() {
        eprintln!("noisy-host load: warning: {w}");
    }
    let end = args.duration.map(|d| Instant::now() + d);
    let ended_by = loop {
        if let Some(t) = noisy_host::pending_termination() {
            break t.name();
        }
        match end {
            Some(end) => {
                let left = end.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break "duration";
                }
                thread::sleep(left.min(POLL));
            }
            None => thread::sleep(POLL),
        }
    };
    let report = load.stop();
    if ended_by != "duration" {
        eprintln!("noisy-host load: stopped by {ended_by}");
    }
    eprintln!("{report}");
    if let Some(file) = report_file {
        file.write(&LoadRunReport {
            ended_by,
            load: &report,
        })?;
    }
    Ok(())
}
