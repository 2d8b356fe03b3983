//! `noisy-host run`: a command under load.

use std::ffi::OsString;
use std::io;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, ExitStatus};
use std::thread;
use std::time::Duration;

use anyhow::{Context, anyhow};
use noisy_host::{Load, LoadReport, Termination};
use serde::Serialize;

use super::ReportFile;
use super::load_args::LoadArgs;

/// noisy-host itself failed (as `timeout(1)` and `env(1)` report it).
const EXIT_OWN_FAILURE: u8 = 125;
/// CMD was found but could not be started.
const EXIT_CANNOT_INVOKE: u8 = 126;
/// CMD was not found.
const EXIT_NOT_FOUND: u8 = 127;

/// How often the child is checked for exit and signals are passed on.
const POLL: Duration = Duration::from_millis(10);

/// Run CMD under a load; report the load applied and the probe's lateness next to it.
///
/// Starts the load, runs CMD as a child (inheriting stdin, stdout and stderr), stops the load
/// when CMD exits, prints a one-paragraph report of the load actually applied to stderr, and
/// exits with CMD's exit code.
///
/// While CMD runs, a probe thread at normal priority runs the same bare 1 kHz sleep loop as
/// `baseline`; the report gives its lateness under the load (p50, p99, p99.9, max): the host's
/// bare-loop lateness next to the run.
///
/// Exit code: CMD's; 1 if CMD was killed by a signal (with a message); 2 for a usage error;
/// 125 if noisy-host itself failed, 126 if CMD could not be started, 127 if it was not found.
/// SIGINT, SIGTERM and SIGHUP sent to noisy-host are passed on to CMD; the load stops when CMD
/// exits.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct Args {
    #[command(flatten)]
    load: LoadArgs,

    /// Also write the report as JSON to this file: the load's numbers (times in milliseconds,
    /// probe lateness in microseconds), the command and how it exited
    #[arg(long, value_name = "FILE.json")]
    report: Option<PathBuf>,

    /// The command to run (CMD and its arguments), after `--`
    #[arg(last = true, required = true, value_name = "CMD")]
    command: Vec<OsString>,
}

/// The `--report` file's contents.
#[derive(Serialize)]
struct RunReport<'a> {
    /// CMD and its arguments (lossily as UTF-8).
    command: Vec<String>,
    /// CMD's exit code, if it exited.
    exit_code: Option<i32>,
    /// The signal that killed CMD, if one did.
    signal: Option<String>,
    /// Termination signals passed on to CMD.
    forwarded: Vec<&'static str>,
    #[serde(flatten)]
    load: &'a LoadReport,
}

pub(crate) fn main(args: Args) -> ExitCode {
    match run(&args) {
        Ok(code) => code,
        Err(failure) => {
            eprintln!("noisy-host run: {:#}", failure.error);
            ExitCode::from(failure.code)
        }
    }
}

struct Failure {
    code: u8,
    error: anyhow::Error,
}

impl From<anyhow::Error> for Failure {
    fn from(error: anyhow::Error) -> Self {
        Self {
            code: EXIT_OWN_FAILURE,
            error,
        }
    }
}

fn run(args: &Args) -> Result<ExitCode, Failure> {
    let spec = args.load.spec_or_exit("run");
    let report_file = args.report.as_deref().map(ReportFile::create).transpose()?;
    noisy_host::catch_termination().context("cannot set up signal handling")?;
    let (program, rest) = args
        .command
        .split_first()
        .ok_or_else(|| anyhow!("no command given after --"))?;
    let shown = args
        .command
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect::<Vec<_>>();
    let mut child = Command::new(program).args(rest).spawn().map_err(|e| {
        let code = match e.kind() {
            io::ErrorKind::NotFound => EXIT_NOT_FOUND,
            _ => EXIT_CANNOT_INVOKE,
        };
        Failure {
            code,
            error: anyhow::Error::new(e).context(format!("cannot run {}", shown[0])),
        }
    })?;
    // Started after the child so that its pid is protected from the first stall on.
    let load = match Load::start_protecting(&spec, &[child.id()]) {
        Ok(load) => load,
        Err(e) => {
            let _ = child.kill();
            let _ = child.wait();
            return Err(anyhow::Error::new(e)
                .context("cannot start the load")
                .into());
        }
    };
    for w in load.warnings() {
        eprintln!("noisy-host run: warning: {w}");
    }
    let waited = wait_passing_signals(&mut child);
    // Stop the load (and continue anything stopped) before anything else can fail.
    let report = load.stop();
    let (status, forwarded) = waited.context("cannot wait for the command")?;
    eprintln!("{report}");
    let (exit_code, signal) = (status.code(), status.signal());
    if let Some(file) = report_file {
        file.write(&RunReport {
            command: shown.clone(),
            exit_code,
            signal: signal.map(noisy_host::signal_name),
            forwarded: forwarded.iter().map(|t| t.name()).collect(),
            load: &report,
        })?;
    }
    Ok(match (exit_code, signal) {
        (Some(code), _) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
        (None, Some(sig)) => {
            eprintln!(
                "noisy-host run: {} was killed by {}",
                shown[0],
                noisy_host::signal_name(sig)
            );
            ExitCode::FAILURE
        }
        (None, None) => ExitCode::FAILURE,
    })
}

/// Waits for `child`, passing on every termination signal noisy-host receives meanwhile.
/// If waiting fails, kills the child (it must not outlive the load unnoticed).
fn wait_passing_signals(child: &mut Child) -> io::Result<(ExitStatus, Vec<Termination>)> {
    let mut forwarded = Vec::new();
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Ok((status, forwarded)),
            Ok(None) => {}
            Err(e) => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(e);
            }
        }
        if let Some(t) = noisy_host::pending_termination() {
            // ESRCH: it exited meanwhile, and try_wait will say so.
            let _ = noisy_host::send_termination(child.id(), t);
            forwarded.push(t);
        }
        thread::sleep(POLL);
    }
}
