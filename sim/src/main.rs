//! `sim`: the paper's simulation studies, one configuration's metrics, or one trajectory run.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use control::Path;
use control::nalgebra::SVector;
use control::{Registration, paper, spd};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use sim::plots;
use sim::report::{self, PaperReport};
use sim::study::{self, Mat2, Scenario, StudyParams, mat2};

/// Offline simulator of manipulability-matched teleoperation (Torabi et al.): a redundant 4-DoF
/// planar master with a TMI null-space controller drives a 2-DoF planar slave.
#[derive(Debug, Parser)]
#[command(name = "sim", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the paper's studies (Figs. 5-8) and write report.json, report.md and SVG plots.
    Paper(PaperArgs),
    /// Print the manipulability metrics of one master/slave configuration as JSON.
    Metrics(MetricsArgs),
    /// Run one trajectory scenario on a CSV path and print its results as JSON.
    Trajectory(TrajectoryArgs),
}

#[derive(Debug, clap::Args)]
struct PaperArgs {
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/paper")]
    out: PathBuf,
    /// Also re-run the studies over the parameters the paper does not give (k_p, alpha).
    #[arg(long)]
    sensitivity: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("slave").required(true).args(["slave_theta", "slave_at_master"])))]
#[command(group(clap::ArgGroup::new("penalty").args(["kp", "no_penalty"])))]
struct MetricsArgs {
    /// Master joint angles, rad: Q1,Q2,Q3,Q4.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    master_q: Vec<f64>,
    /// Slave joint angles, rad: T1,T2.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    slave_theta: Option<Vec<f64>>,
    /// Put the slave where the master's end-effector is (closed-form IK).
    #[arg(long)]
    slave_at_master: bool,
    /// Joint-limit penalty gain k_p of eq. (19) [default: the controller's, 50].
    #[arg(long, allow_hyphen_values = true)]
    kp: Option<f64>,
    /// No joint-limit penalty.
    #[arg(long)]
    no_penalty: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Mode {
    /// Redundant master, TMI null-space controller.
    Tmi,
    /// Redundant master, Yoshikawa null-space controller.
    Yoshikawa,
    /// 2-DoF master (q3 = q4 = 0 locked).
    Rehab,
}

impl From<Mode> for Scenario {
    fn from(m: Mode) -> Self {
        match m {
            Mode::Tmi => Scenario::Tmi,
            Mode::Yoshikawa => Scenario::Yoshikawa,
            Mode::Rehab => Scenario::Rehab,
        }
    }
}

#[derive(Debug, clap::Args)]
struct TrajectoryArgs {
    /// CSV file of waypoints `x,y` in metres (task frame); `-` is not accepted.
    #[arg(long)]
    path: PathBuf,
    /// Null-space mode.
    #[arg(long, value_enum)]
    mode: Mode,
    /// Reference speed along the path, m/s.
    #[arg(long, default_value_t = 0.02, allow_hyphen_values = true)]
    speed: f64,
    /// Seed for the redundant master's start configuration, rad: Q1,Q2,Q3,Q4 (default: the
    /// paper's q0; damped least squares moves it onto the path's first point).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    q0: Option<Vec<f64>>,
    /// Include the sampled time series and ellipse snapshots.
    #[arg(long)]
    series: bool,
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Paper(a) => cmd_paper(&a),
        Command::Metrics(a) => cmd_metrics(&a),
        Command::Trajectory(a) => cmd_trajectory(&a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn finite(name: &str, v: &[f64], len: usize) -> Result<()> {
    if v.len() != len {
        bail!(
            "{name} takes {len} comma-separated numbers, got {}",
            v.len()
        );
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        bail!("{name}[{}] = {x} is not a finite number", i + 1);
    }
    Ok(())
}

fn progress_bar(quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(1000);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>12} [{bar:40}] {percent:>3}% {elapsed}")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb
}

fn cmd_paper(a: &PaperArgs) -> Result<()> {
    let start = Instant::now();
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create output directory {}", a.out.display()))?;
    let params = StudyParams::paper();
    let pb = progress_bar(a.quiet);
    let (rep, ws) = report::run_paper(&params, a.sensitivity, &mut |stage, f| {
        pb.set_prefix(stage.to_string());
        pb.set_position((f * 1000.0) as u64);
    })
    .context("a study failed")?;
    pb.finish_and_clear();
    write_outputs(&a.out, &rep, &ws)?;
    if !a.quiet {
        print_summary(&rep);
        println!(
            "wrote {}/report.json, report.md and 6 SVG plots in {:.2} s",
            a.out.display(),
            start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn write_outputs(out: &std::path::Path, rep: &PaperReport, ws: &report::Workspaces) -> Result<()> {
    let json = serde_json::to_string_pretty(rep).context("cannot serialise the report")?;
    let file = out.join("report.json");
    std::fs::write(&file, json + "\n")
        .with_context(|| format!("cannot write {}", file.display()))?;
    let file = out.join("report.md");
    std::fs::write(&file, report::markdown(rep))
        .with_context(|| format!("cannot write {}", file.display()))?;
    plots::fig5(&out.join("fig5_ellipsoids.svg"), &rep.fig5)?;
    plots::fig5_convergence(&out.join("fig5_convergence.svg"), &rep.fig5)?;
    let colours = plots::WORKSPACE_COLOURS;
    plots::fig6(
        &out.join("fig6_workspaces.svg"),
        &[
            (&ws.master, colours[0]),
            (&ws.slave, colours[1]),
            (&ws.rehab, colours[2]),
        ],
        &Path::w_path(),
    )?;
    let runs = rep.trajectory.scenarios.all();
    plots::fig7(&out.join("fig7_ellipses.svg"), &runs, &Path::w_path())?;
    plots::fig8(&out.join("fig8_effort.svg"), &runs)?;
    plots::effort_gap(&out.join("fig8_effort_gap.svg"), &runs)?;
    Ok(())
}

fn print_summary(rep: &PaperReport) {
    println!(
        "{:<8} {:<62} {:<26} {:<40} verdict",
        "figure", "quantity", "paper", "ours"
    );
    for c in &rep.comparison {
        println!(
            "{:<8} {:<62} {:<26} {:<40} {}",
            c.figure, c.quantity, c.paper, c.ours, c.verdict
        );
    }
}

/// Output of `sim metrics`.
#[derive(Debug, Serialize)]
struct Metrics {
    master_q: [f64; 4],
    slave_theta: [f64; 2],
    master_ee_m: [f64; 2],
    slave_ee_m: [f64; 2],
    penalty_kp: Option<f64>,
    master_me: Mat2,
    slave_me: Mat2,
    penalty_master: [f64; 4],
    penalty_slave: [f64; 2],
    yoshikawa: f64,
    grad_yoshikawa: [f64; 4],
    nu: Option<f64>,
    grad_nu: Option<[f64; 4]>,
    teleop_me: Option<Mat2>,
    teleop_area: Option<f64>,
    master_area: f64,
    slave_area: f64,
}

fn cmd_metrics(a: &MetricsArgs) -> Result<()> {
    finite("--master-q", &a.master_q, 4)?;
    let master = paper::master();
    let slave = paper::slave();
    let q = SVector::<f64, 4>::from_column_slice(&a.master_q);
    if let Some(why) = master.describe_violation(&q, 0.0) {
        bail!("--master-q is outside the master's limits: {why}");
    }
    let kp = if a.no_penalty {
        None
    } else {
        match a.kp {
            Some(k) if !(k.is_finite() && k > 0.0) => bail!("--kp {k} must be a positive number"),
            Some(k) => Some(k),
            None => Some(control::master::DEFAULT_PENALTY_KP),
        }
    };
    let ee = master.forward(&q);
    let theta = match &a.slave_theta {
        Some(t) => {
            finite("--slave-theta", t, 2)?;
            let th = SVector::<f64, 2>::from_column_slice(t);
            if let Some(why) = slave.describe_violation(&th, 0.0) {
                bail!("--slave-theta is outside the slave's limits: {why}");
            }
            th
        }
        None => slave
            .inverse_kinematics(&ee, &((slave.q_min + slave.q_max) * 0.5))
            .context("--slave-at-master: the slave cannot reach the master's end-effector")?,
    };
    let reg = Registration::identity();
    let em = master.ellipsoid(&q, kp);
    let es = slave.ellipsoid(&theta, kp);
    let (mu, gmu) = master.yoshikawa(&em);
    let t = control::tmi(&master, &em, &es.me, &reg, 1.0);
    let teleop =
        (spd::is_spd(&em.me) && spd::is_spd(&es.me)).then(|| spd::teleop_ellipse(&es.me, &em.me));
    let m = Metrics {
        master_q: q.into(),
        slave_theta: theta.into(),
        master_ee_m: ee.into(),
        slave_ee_m: slave.forward(&theta).into(),
        penalty_kp: kp,
        master_me: mat2(&em.me),
        slave_me: mat2(&es.me),
        penalty_master: em.penalty.value.into(),
        penalty_slave: es.penalty.value.into(),
        yoshikawa: mu,
        grad_yoshikawa: gmu.into(),
        nu: t.map(|t| t.nu),
        grad_nu: t.map(|t| t.gradient.into()),
        teleop_me: teleop.as_ref().map(mat2),
        teleop_area: teleop.as_ref().map(spd::ellipse_area),
        master_area: spd::ellipse_area(&em.me),
        slave_area: spd::ellipse_area(&es.me),
    };
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(())
}

fn cmd_trajectory(a: &TrajectoryArgs) -> Result<()> {
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= 1.0) {
        bail!("--speed {} must be in (0, 1] m/s", a.speed);
    }
    let text = std::fs::read_to_string(&a.path)
        .with_context(|| format!("cannot read path file {}", a.path.display()))?;
    let path = Path::from_csv_str(&text, &a.path.display().to_string())?;
    let seed = match &a.q0 {
        Some(q) => {
            finite("--q0", q, 4)?;
            Some([q[0], q[1], q[2], q[3]])
        }
        None => None,
    };
    let mut params = StudyParams::paper();
    params.operator.speed_mps = a.speed;
    let pb = progress_bar(false);
    pb.set_prefix(Scenario::from(a.mode).as_str());
    let mut r = study::run_scenario(a.mode.into(), &path, &params, seed, &mut |f| {
        pb.set_position((f * 1000.0) as u64)
    })?;
    pb.finish_and_clear();
    if !a.series {
        r.series = study::Series::default();
        r.ellipses.clear();
    }
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

#[cfg(test)]
mod cli_tests {
    use super::Cli;
    use clap::CommandFactory;

    /// clap's own consistency checks (duplicate flags, bad groups), which release builds skip.
    #[test]
    fn command_line_is_consistent() {
        Cli::command().debug_assert();
    }
}
