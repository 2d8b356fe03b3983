//! `teleop-lab`: the fault matrix. See the crate's README.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use teleop_lab::matrix::{self, Options};
use teleop_lab::metrics::Margins;
use teleop_lab::report::Verdict;
use teleop_lab::scenario::matrix as scenarios;

/// The real stations through teleop-relay under delay, jitter, loss, bursts, outages and
/// process faults; each scenario measured from the stations' recordings and summaries and
/// judged against what the pair must do.
///
/// Exit status: 0 when every scenario passed, 3 when the report was written but a scenario
/// failed, 1 on an error, 2 on a usage error. The station binaries are found next to this
/// one (`cargo build --release --workspace --bins` first).
#[derive(Parser, Debug)]
#[command(name = "teleop-lab", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Runs the matrix (or the scenarios `--only` names) and writes DIR/report.json,
    /// DIR/report.md, DIR/plots/*.svg and DIR/timelines/*.json.
    Matrix {
        /// Where the report goes (created if needed).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// The short matrix (seconds per scenario, about two minutes in all).
        #[arg(long)]
        quick: bool,
        /// Only the scenarios whose name contains this (repeatable).
        #[arg(long, value_name = "TEXT")]
        only: Vec<String>,
        /// Keep every run's summaries, recordings and logs under DIR/runs/<scenario>/.
        #[arg(long)]
        keep: bool,
        /// Seconds of a bare 1 kHz sleep loop measured before and after, the machine's own
        /// baseline (0: none).
        #[arg(long, default_value_t = 3.0, value_name = "S")]
        baseline_s: f64,
        /// Judge timing against the targets (`targets`: re-armed 300 ms after the link's
        /// return, HOLD at most 10 ms after the link rule's promise) or with room for a loaded
        /// host (`under-load`: 600 ms, +30 ms).
        #[arg(long, value_enum, default_value = "targets")]
        margins: MarginsArg,
    },
    /// Lists the scenarios (as JSON with `--json`).
    List {
        /// The short matrix's.
        #[arg(long)]
        quick: bool,
        /// Print the scenarios as JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum MarginsArg {
    Targets,
    UnderLoad,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("teleop-lab: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::List { quick, json } => {
            let all = scenarios(quick);
            if json {
                println!("{}", serde_json::to_string_pretty(&all)?);
            } else {
                for s in &all {
                    let faults: Vec<String> = s.faults.iter().map(|f| f.label()).collect();
                    println!(
                        "{:<34} {} {:<9} {:>5.0} s  delay {} ms jitter {} ms loss {}{}  {}",
                        s.name,
                        s.transport.as_str(),
                        s.mode.as_str(),
                        s.duration_s,
                        s.link.delay_ms,
                        s.link.jitter_ms,
                        s.link.loss,
                        if s.link.bursts.is_some() {
                            " bursts"
                        } else {
                            ""
                        },
                        faults.join(", ")
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Matrix {
            out,
            quick,
            only,
            keep,
            baseline_s,
            margins,
        } => {
            if !(0.0..=60.0).contains(&baseline_s) {
                bail!("--baseline-s {baseline_s}: seconds in [0, 60]");
            }
            let opts = Options {
                out,
                quick,
                only,
                keep,
                baseline_s,
                margins: match margins {
                    MarginsArg::Targets => Margins::TARGETS,
                    MarginsArg::UnderLoad => Margins::UNDER_LOAD,
                },
            };
            if matrix::selected(&opts).is_empty() {
                bail!(
                    "no scenario matches --only {:?} (see `teleop-lab list`)",
                    opts.only
                );
            }
            let report = matrix::run_matrix(&opts, |line| eprintln!("{line}"))
                .context("running the matrix")?;
            eprintln!(
                "teleop-lab: {} passed, {} failed; report in {}",
                report.passed,
                report.failed,
                opts.out.join("report.md").display()
            );
            let all_pass = report.scenarios.iter().all(|r| r.verdict == Verdict::Pass);
            Ok(if all_pass {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(3)
            })
        }
    }
}
