//! `teleop-certs`: the secure deployment profile of a rig (see the crate's README).

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand, ValueEnum};
use teleop_certs::{
    DEFAULT_DAYS, DEFAULT_MASTER_ENDPOINT, DEFAULT_SLAVE_ENDPOINT, InitOptions, PathStyle, Role,
};

/// Makes the certificates and configuration files of a rig's secure profile.
#[derive(Debug, Parser)]
#[command(name = "teleop-certs", version, about, long_about = ABOUT)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

const ABOUT: &str = "\
Makes the certificates and configuration files of a rig's secure profile: the stations and the \
operator console then talk only over QUIC with mutually authenticated TLS, and each may only publish and \
subscribe to what its role needs (Zenoh access control by certificate common name).

Quick start (one machine):

  teleop-certs init --rig bench --out certs
  cat certs/README.txt     # what each file is, and the two commands that start the secure pair

The certificate authority made here is a TEST CA for a lab rig, not a production PKI.";

#[derive(Debug, Subcommand)]
enum Command {
    /// Create a test CA, a certificate and key per role, each role's zenoh config, the
    /// stations' config snippets and a README, in one directory.
    #[command(long_about = INIT_ABOUT)]
    Init(InitArgs),
}

const INIT_ABOUT: &str = "\
Create a test CA, a certificate and key per role, each role's zenoh config, the stations' config \
snippets and a README, in one directory (DIR):

  ca.pem, ca-key.pem              the test CA (common name teleop-<rig>-ca)
  <role>.pem, <role>-key.pem      each role's certificate (common name teleop-<rig>-<role>) and key
  <role>.json5                    each role's zenoh config: QUIC only, mutual TLS, access control
  master-station.toml, slave-station.toml   the stations' config snippets (the rig)
  README.txt                      what each file is and how to start the secure pair

Private keys are written with mode 0600. Existing files are never replaced unless --force is \
given.

Zenoh opens the certificate and key files named in the .json5 files relative to the current \
directory of the station, not to the .json5 file: by default they are written as absolute \
paths (DIR must then stay where it is); with --paths relative they are written as DIR was \
given, and the stations must be started from the directory init ran in.";

#[derive(Debug, clap::Args)]
struct InitArgs {
    /// Rig name: the <rig> of every key (`teleop/<rig>/...`) and of every common name; the
    /// stations' --rig must be the same.
    #[arg(long, value_name = "NAME")]
    rig: String,
    /// Directory to write into (created, mode 0700, if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Replace existing keys, certificates and configs (new keys: every peer needs the new
    /// files).
    #[arg(long)]
    force: bool,
    /// Validity of the CA and the certificates, days from now (they start a day back, so a
    /// host whose clock is a little behind accepts them).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_DAYS,
          value_parser = clap::value_parser!(u32).range(1..=36_500))]
    days: u32,
    /// Roles to make certificates and configs for (comma-separated; master and slave are
    /// required): master, slave, operator (the console, teleop-ctl), master-device (the
    /// master's device driver), slave-robot (the slave's robot driver). A peer whose role is
    /// not listed gets no access at all.
    #[arg(
        long,
        value_name = "ROLES",
        value_delimiter = ',',
        default_value = "master,slave,operator"
    )]
    roles: Vec<Role>,
    /// The slave's endpoint, which the master, the console and the robot driver dial; the
    /// slave listens on it too unless --slave-listen says otherwise. On two hosts: the slave
    /// host's address, e.g. quic/10.0.0.2:7447.
    #[arg(long, value_name = "quic/HOST:PORT", default_value = DEFAULT_SLAVE_ENDPOINT)]
    slave_endpoint: String,
    /// What the slave listens on, if not --slave-endpoint (e.g. quic/0.0.0.0:7447).
    #[arg(long, value_name = "quic/HOST:PORT")]
    slave_listen: Option<String>,
    /// The master's endpoint, which the console and the master's device driver dial (the
    /// master listens on it only if one of those roles is made).
    #[arg(long, value_name = "quic/HOST:PORT", default_value = DEFAULT_MASTER_ENDPOINT)]
    master_endpoint: String,
    /// What the master listens on, if not --master-endpoint.
    #[arg(long, value_name = "quic/HOST:PORT")]
    master_listen: Option<String>,
    /// Host names and IP addresses every certificate is valid for (repeatable; default
    /// localhost and 127.0.0.1). A station's certificate also gets the host of its endpoint:
    /// the side that dials checks it (verify_name_on_connect).
    #[arg(long = "san", value_name = "NAME", num_args = 1..)]
    sans: Vec<String>,
    /// How the zenoh configs name the certificate and key files: absolute paths of DIR, or DIR
    /// as given (relative to the directory init runs in; start the stations from there).
    #[arg(long, value_enum, value_name = "STYLE", default_value = "absolute")]
    paths: Paths,
    /// For hostile tests only: every role's certificate expired N days ago (the CA stays
    /// valid).
    #[arg(long, value_name = "N", hide = true)]
    not_after_days_ago: Option<u32>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Paths {
    /// Absolute paths of the output directory.
    Absolute,
    /// The output directory as given on the command line.
    Relative,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Init(args) => init(args),
    }
}

fn init(args: InitArgs) -> Result<()> {
    let opts = InitOptions {
        force: args.force,
        days: args.days,
        roles: args.roles,
        slave_endpoint: args.slave_endpoint,
        slave_listen: args.slave_listen,
        master_endpoint: args.master_endpoint,
        master_listen: args.master_listen,
        sans: args.sans,
        paths: match args.paths {
            Paths::Absolute => PathStyle::Absolute,
            Paths::Relative => PathStyle::Relative,
        },
        expired_days_ago: args.not_after_days_ago,
        ..InitOptions::new(args.rig, args.out)
    };
    let report = teleop_certs::init(&opts).with_context(|| {
        format!(
            "writing the secure profile of rig {:?} into {}",
            opts.rig,
            opts.out.display()
        )
    })?;
    println!(
        "wrote the secure profile of rig {:?} ({}) into {}:",
        report.rig.as_str(),
        report
            .roles
            .iter()
            .map(|r| r.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        report.files.dir().display()
    );
    for path in &report.written {
        println!("  {}", path.display());
    }
    println!(
        "see {} for what each file is and how to start the secure pair",
        report.files.readme().display()
    );
    Ok(())
}
