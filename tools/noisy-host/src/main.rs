//! `noisy-host`: reproduce a noisy host on purpose (see the crate's README).
//!
//! `baseline` measures this machine's own bare-loop lateness, `run` runs a command under a
//! load, `load` applies the load alone.

mod cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Reproduce a noisy host on purpose: CPU hogs, emulated hypervisor steal and whole-process
/// stalls on this machine, with a bare 1 kHz sleep loop that measures what they did.
///
/// It only loads this machine; it never touches the network. Whatever it stopped with SIGSTOP
/// it continues with SIGCONT before it exits (on SIGINT, SIGTERM and SIGHUP too).
#[derive(Debug, Parser)]
#[command(name = "noisy-host", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Baseline(cmd::baseline::Args),
    Run(cmd::run::Args),
    Load(cmd::load::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Baseline(args) => cmd::baseline::main(&args),
        Command::Run(args) => cmd::run::main(args),
        Command::Load(args) => cmd::load::main(&args),
    }
}
