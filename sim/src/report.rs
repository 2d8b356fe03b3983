//! The `sim paper` report: every study, the comparison with the paper, JSON and Markdown.

use std::fmt::Write as _;

use control::Registration;
use serde::{Deserialize, Serialize};

use crate::study::{
    self, Fig5Result, Scenario, ScenarioResult, StudyError, StudyParams, Workspace,
};
use control::path::Path;

/// Areas of the Fig. 6 workspaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceSummary {
    /// Redundant 4-DoF master, m^2 (5 mm grid estimate).
    pub redundant_master_area_m2: f64,
    /// 2-DoF "Rehab" master, m^2.
    pub rehab_area_m2: f64,
    /// Slave, m^2.
    pub slave_area_m2: f64,
}

/// The three trajectory scenarios.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenarios {
    /// Redundant master, TMI null space.
    pub tmi: ScenarioResult,
    /// Redundant master, Yoshikawa null space.
    pub yoshikawa: ScenarioResult,
    /// 2-DoF master.
    pub rehab: ScenarioResult,
}

impl Scenarios {
    /// The three in report order.
    pub fn all(&self) -> [&ScenarioResult; 3] {
        [&self.tmi, &self.yoshikawa, &self.rehab]
    }
}

/// The trajectory study (Figs. 7, 8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryStudy {
    /// Path waypoints, task frame, m.
    pub path: Vec<[f64; 2]>,
    /// Path length, m.
    pub path_length_m: f64,
    /// Reference speed, m/s.
    pub speed_mps: f64,
    /// Results per scenario.
    pub scenarios: Scenarios,
    /// Effort gaps to the TMI run, `[t_s, yoshikawa - tmi, rehab - tmi]` in J, at quarters of the
    /// run: whether the gap grows with time.
    pub effort_gap_j: Vec<[f64; 3]>,
}

/// One line of the comparison with the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Figure.
    pub figure: String,
    /// What is compared.
    pub quantity: String,
    /// The paper's value.
    pub paper: String,
    /// Ours.
    pub ours: String,
    /// `reproduced`, `partly reproduced` or `not reproduced`.
    pub verdict: String,
}

/// One variant of the sensitivity study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensitivityRow {
    /// Penalty gain `k_p` (`None`: no penalty).
    pub penalty_kp: Option<f64>,
    /// Factor on both null-space step sizes `alpha`.
    pub alpha_scale: f64,
    /// Settling time before the trajectory, s.
    pub settle_s: f64,
    /// Fig. 5 teleoperation-ellipse area change, %.
    pub fig5_area_increase_pct: f64,
    /// Mean teleoperation-ellipse area, Yoshikawa vs TMI, %.
    pub fig7_yoshikawa_vs_tmi_pct: f64,
    /// Effort per scenario `[tmi, yoshikawa, rehab]`, J.
    pub effort_j: [f64; 3],
}

/// The whole `sim paper` report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PaperReport {
    /// Program and version.
    pub generator: String,
    /// Parameters of every study.
    pub params: StudyParams,
    /// Fig. 5.
    pub fig5: Fig5Result,
    /// Fig. 6.
    pub workspace: WorkspaceSummary,
    /// Figs. 7 and 8.
    pub trajectory: TrajectoryStudy,
    /// Side by side with the paper.
    pub comparison: Vec<Comparison>,
    /// Sensitivity to the parameters the paper does not give (empty unless asked for).
    pub sensitivity: Vec<SensitivityRow>,
}

/// Workspaces sampled for Fig. 6 (for the plot; only their areas go into the report).
pub struct Workspaces {
    /// Redundant master.
    pub master: Workspace,
    /// 2-DoF master.
    pub rehab: Workspace,
    /// Slave.
    pub slave: Workspace,
}

/// Run all three trajectory scenarios on `path`.
pub fn run_scenarios(
    path: &Path,
    params: &StudyParams,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<Scenarios, StudyError> {
    let mut run = |s: Scenario| {
        let name = s.as_str();
        study::run_scenario(s, path, params, None, &mut |f| progress(name, f))
    };
    Ok(Scenarios {
        tmi: run(Scenario::Tmi)?,
        yoshikawa: run(Scenario::Yoshikawa)?,
        rehab: run(Scenario::Rehab)?,
    })
}

fn effort_at(r: &ScenarioResult, t: f64) -> f64 {
    let idx = r.series.t_s.partition_point(|v| *v <= t);
    r.series.effort_j[idx
        .saturating_sub(1)
        .min(r.series.effort_j.len().saturating_sub(1))]
}

fn effort_gaps(s: &Scenarios) -> Vec<[f64; 3]> {
    let t_end = s
        .all()
        .iter()
        .filter_map(|r| r.series.t_s.last().copied())
        .fold(f64::INFINITY, f64::min);
    if !t_end.is_finite() {
        return Vec::new();
    }
    (1..=4)
        .map(|k| {
            let t = t_end * k as f64 / 4.0;
            let w0 = effort_at(&s.tmi, t);
            [
                t,
                effort_at(&s.yoshikawa, t) - w0,
                effort_at(&s.rehab, t) - w0,
            ]
        })
        .collect()
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (a - b) / b
}

/// The verdict of a comparison: `reproduced`, else `partly reproduced`, else `not reproduced`.
fn verdict(reproduced: bool, partly: bool) -> String {
    if reproduced {
        "reproduced"
    } else if partly {
        "partly reproduced"
    } else {
        "not reproduced"
    }
    .into()
}

fn compare(fig5: &Fig5Result, tr: &TrajectoryStudy, ws: &WorkspaceSummary) -> Vec<Comparison> {
    let s = &tr.scenarios;
    let mut rows = Vec::new();
    let inc = fig5.area_increase_pct;
    rows.push(Comparison {
        figure: "Fig. 5".into(),
        quantity: "teleoperation-ME area increase by the null-space controller".into(),
        paper: "+18.1 %".into(),
        ours: format!("{inc:+.1} %"),
        verdict: verdict(inc > 0.0 && (inc - 18.1).abs() <= 5.0, inc > 0.0),
    });
    rows.push(Comparison {
        figure: "Fig. 6".into(),
        quantity: "redundant master workspace larger than the 2-DoF master's".into(),
        paper: "yes (figure)".into(),
        ours: format!(
            "{:.3} m^2 vs {:.3} m^2 ({:+.0} %)",
            ws.redundant_master_area_m2,
            ws.rehab_area_m2,
            pct(ws.redundant_master_area_m2, ws.rehab_area_m2)
        ),
        verdict: verdict(ws.redundant_master_area_m2 > ws.rehab_area_m2, false),
    });
    let y_vs_t = pct(s.yoshikawa.mean_teleop_area, s.tmi.mean_teleop_area);
    rows.push(Comparison {
        figure: "Fig. 7".into(),
        quantity: "mean teleoperation-ME area, Yoshikawa optimiser vs ours".into(),
        paper: "-15.3 % (0.1034 vs 0.122)".into(),
        ours: format!(
            "{y_vs_t:+.1} % ({:.4} vs {:.4})",
            s.yoshikawa.mean_teleop_area, s.tmi.mean_teleop_area
        ),
        verdict: verdict(y_vs_t < 0.0 && (y_vs_t + 15.3).abs() <= 5.0, y_vs_t < 0.0),
    });
    let nu_ok = s.tmi.mean_nu < s.yoshikawa.mean_nu && s.tmi.mean_nu < s.rehab.mean_nu;
    rows.push(Comparison {
        figure: "Fig. 7".into(),
        quantity: "the TMI controller matches the master ME to the slave's (lowest mean nu)".into(),
        paper: "yes (figure)".into(),
        ours: format!(
            "mean nu: tmi {:.4}, yoshikawa {:.4}, rehab {:.4}",
            s.tmi.mean_nu, s.yoshikawa.mean_nu, s.rehab.mean_nu
        ),
        verdict: verdict(nu_ok, false),
    });
    let mut order: Vec<&ScenarioResult> = s.all().to_vec();
    order.sort_by(|a, b| a.effort_j.total_cmp(&b.effort_j));
    let order_s = order
        .iter()
        .map(|r| r.scenario.as_str())
        .collect::<Vec<_>>()
        .join(" < ");
    let paper_order = order_s == "tmi < yoshikawa < rehab";
    let tmi_lowest = order.first().is_some_and(|r| r.scenario == Scenario::Tmi);
    rows.push(Comparison {
        figure: "Fig. 8".into(),
        quantity: "user effort ordering".into(),
        paper: "tmi < yoshikawa < rehab".into(),
        ours: format!(
            "{order_s} ({:.3}, {:.3}, {:.3} mJ)",
            order[0].effort_j * 1e3,
            order[1].effort_j * 1e3,
            order[2].effort_j * 1e3
        ),
        verdict: verdict(paper_order, tmi_lowest),
    });
    let growing = tr
        .effort_gap_j
        .windows(2)
        .all(|w| w[1][1] >= w[0][1] && w[1][2] >= w[0][2]);
    let last = tr.effort_gap_j.last().copied().unwrap_or([0.0; 3]);
    rows.push(Comparison {
        figure: "Fig. 8".into(),
        quantity: "effort gap to the TMI controller grows with time".into(),
        paper: "yes".into(),
        ours: format!(
            "{} (final gaps: yoshikawa {:+.3} mJ, rehab {:+.3} mJ)",
            if growing {
                "yes, monotonic at quarters"
            } else {
                "no"
            },
            last[1] * 1e3,
            last[2] * 1e3
        ),
        verdict: verdict(growing && last[1] > 0.0 && last[2] > 0.0, growing),
    });
    rows
}

/// Sample the three workspaces of Fig. 6.
pub fn workspaces(reg: &Registration) -> Workspaces {
    Workspaces {
        master: study::workspace("redundant master", &control::paper::master(), 22, reg, 1200),
        rehab: study::workspace(
            "2-DoF master",
            &control::paper::rehab(),
            400,
            &Registration::identity(),
            1200,
        )
        .mapped(reg),
        slave: study::workspace(
            "slave",
            &control::paper::slave(),
            400,
            &Registration::identity(),
            1200,
        ),
    }
}

impl Workspace {
    fn mapped(mut self, reg: &Registration) -> Self {
        for p in &mut self.points {
            let v = reg.point_to_task(&control::nalgebra::Vector2::new(p[0], p[1]));
            *p = [v.x, v.y];
        }
        self.area_m2 *= reg.scale * reg.scale;
        self
    }
}

/// Run every study of the paper. `progress(stage, fraction)` reports progress.
pub fn run_paper(
    params: &StudyParams,
    sensitivity: bool,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<(PaperReport, Workspaces), StudyError> {
    progress("fig5", 0.0);
    let fig5 = study::fig5(params, control::paper::MASTER_Q0)?;
    progress("fig5", 1.0);
    progress("workspaces", 0.0);
    let ws = workspaces(&params.registration);
    let workspace = WorkspaceSummary {
        redundant_master_area_m2: ws.master.area_m2,
        rehab_area_m2: ws.rehab.area_m2,
        slave_area_m2: ws.slave.area_m2,
    };
    progress("workspaces", 1.0);
    let path = Path::w_path();
    let scenarios = run_scenarios(&path, params, progress)?;
    let mut trajectory = TrajectoryStudy {
        path: path.points.iter().map(|p| [p.x, p.y]).collect(),
        path_length_m: path.length(),
        speed_mps: params.operator.speed_mps,
        effort_gap_j: Vec::new(),
        scenarios,
    };
    trajectory.effort_gap_j = effort_gaps(&trajectory.scenarios);
    let comparison = compare(&fig5, &trajectory, &workspace);
    let sensitivity = if sensitivity {
        sensitivity_study(params, &path, progress)?
    } else {
        Vec::new()
    };
    Ok((
        PaperReport {
            generator: format!("sim {}", env!("CARGO_PKG_VERSION")),
            params: *params,
            fig5,
            workspace,
            trajectory,
            comparison,
            sensitivity,
        },
        ws,
    ))
}

/// Penalty gains of the sensitivity study.
pub const SENSITIVITY_KP: [Option<f64>; 4] = [None, Some(10.0), Some(20.0), Some(50.0)];
/// Step-size factors of the sensitivity study.
pub const SENSITIVITY_ALPHA: [f64; 2] = [1.0, 4.0];
/// Settling times of the sensitivity study, s.
pub const SENSITIVITY_SETTLE_S: [f64; 2] = [0.0, 20.0];

/// Re-run Fig. 5 and the trajectory study over the parameters the paper leaves open.
pub fn sensitivity_study(
    params: &StudyParams,
    path: &Path,
    progress: &mut dyn FnMut(&str, f64),
) -> Result<Vec<SensitivityRow>, StudyError> {
    let mut rows = Vec::new();
    let total =
        (SENSITIVITY_KP.len() * SENSITIVITY_ALPHA.len() * SENSITIVITY_SETTLE_S.len()) as f64;
    for kp in SENSITIVITY_KP {
        for alpha in SENSITIVITY_ALPHA {
            let mut p = *params;
            p.gains.penalty_kp = kp;
            p.gains.alpha_tmi_nm *= alpha;
            p.gains.alpha_yoshikawa *= alpha;
            let f = study::fig5(&p, control::paper::MASTER_Q0)?;
            for settle in SENSITIVITY_SETTLE_S {
                progress("sensitivity", rows.len() as f64 / total);
                p.settle_s = settle;
                let s = run_scenarios(path, &p, &mut |_, _| {})?;
                rows.push(SensitivityRow {
                    penalty_kp: kp,
                    alpha_scale: alpha,
                    settle_s: settle,
                    fig5_area_increase_pct: f.area_increase_pct,
                    fig7_yoshikawa_vs_tmi_pct: pct(
                        s.yoshikawa.mean_teleop_area,
                        s.tmi.mean_teleop_area,
                    ),
                    effort_j: [s.tmi.effort_j, s.yoshikawa.effort_j, s.rehab.effort_j],
                });
            }
        }
    }
    progress("sensitivity", 1.0);
    Ok(rows)
}

/// Writes the header row of a Markdown table with these columns, and its separator row.
fn table_head(md: &mut String, columns: &[&str]) {
    let _ = writeln!(
        md,
        "| {} |\n|{}",
        columns.join(" | "),
        "---|".repeat(columns.len())
    );
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "not completed".to_string(), |v| format!("{v:.2}{unit}"))
}

/// The Markdown report, with the plots written beside it.
pub fn markdown(r: &PaperReport) -> String {
    let mut md = String::new();
    let p = &r.params;
    let s = &r.trajectory.scenarios;
    let _ = writeln!(
        md,
        "# Manipulability-matched teleoperation: the paper's simulation studies\n"
    );
    let _ = writeln!(
        md,
        "Generated by `{}` (deterministic: the same parameters give the same bytes). Paper: Torabi et al., \
         *Using a Redundant User Interface in Teleoperated Surgical Systems for Task Performance Enhancement*.\n",
        r.generator
    );
    let _ = writeln!(md, "## Side by side with the paper\n");
    table_head(&mut md, &["figure", "quantity", "paper", "ours", "verdict"]);
    for c in &r.comparison {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} |",
            c.figure, c.quantity, c.paper, c.ours, c.verdict
        );
    }
    let _ = writeln!(
        md,
        "\n## Fig. 5: null-space optimisation with the end-effectors fixed\n"
    );
    let f = &r.fig5;
    let _ = writeln!(
        md,
        "Master from q0 = [-0.63, 0.25, 0.28, 0.09] rad, end-effector at ({:.4}, {:.4}) m; slave at theta = \
         ({:.2}, {:.2}) deg; F_h = 0, friction compensated, TMI law alone until every joint speed stayed below \
         {:.0e} rad/s for 1 s ({:.1} s simulated; largest joint speed in the last second {:.1e} rad/s).\n",
        f.ee_m[0],
        f.ee_m[1],
        f.slave_theta[0].to_degrees(),
        f.slave_theta[1].to_degrees(),
        p.fig5_converged_speed_rad_s,
        f.duration_s,
        f.final_joint_speed_max_rad_s
    );
    let _ = writeln!(md, "| | before | after |\n|---|---|---|");
    let _ = writeln!(
        md,
        "| teleoperation-ME area | {:.5} | {:.5} ({:+.1} %) |",
        f.teleop_area_before, f.teleop_area_after, f.area_increase_pct
    );
    let _ = writeln!(
        md,
        "| master-ME area | {:.5} | {:.5} |",
        f.master_area_before, f.master_area_after
    );
    let _ = writeln!(md, "| TMI nu | {:.5} | {:.5} |", f.nu_before, f.nu_after);
    let _ = writeln!(
        md,
        "| q (deg) | {} | {} |",
        fmt_deg(&f.q_before),
        fmt_deg(&f.q_after)
    );
    let _ = writeln!(
        md,
        "\nLargest end-effector drift during the null-space motion: {:.2e} m.\n",
        f.ee_drift_max_m
    );
    let _ = writeln!(
        md,
        "![Fig. 5](fig5_ellipsoids.svg)\n\n![Fig. 5 convergence](fig5_convergence.svg)\n"
    );
    let _ = writeln!(md, "## Fig. 6: workspaces\n");
    let w = &r.workspace;
    let _ = writeln!(
        md,
        "Joint grids inside every limit and structural constraint, areas on a 5 mm occupancy grid: redundant \
         master {:.3} m^2, 2-DoF master {:.3} m^2, slave {:.3} m^2.\n\n![Fig. 6](fig6_workspaces.svg)\n",
        w.redundant_master_area_m2, w.rehab_area_m2, w.slave_area_m2
    );
    let _ = writeln!(md, "## Figs. 7 and 8: the W trajectory\n");
    let _ = writeln!(
        md,
        "W path {:.3} m long at {:.3} m/s; simulated operator: PD on the moving reference ({} N/m, {} N s/m). \
         The slave follows the master's end-effector exactly (its dynamics neglected, as in the paper).\n",
        r.trajectory.path_length_m,
        r.trajectory.speed_mps,
        p.operator.kp_n_per_m,
        p.operator.kd_ns_per_m
    );
    table_head(
        &mut md,
        &[
            "scenario",
            "mean teleop. ME area",
            "mean master ME area",
            "mean nu",
            "effort W (mJ)",
            "completion (s)",
            "tracking error mean / max (mm)",
            "limit events",
        ],
    );
    for run in s.all() {
        let _ = writeln!(
            md,
            "| {} | {:.5} | {:.5} | {:.4} | {:.4} | {} | {:.3} / {:.3} | {} |",
            run.scenario.as_str(),
            run.mean_teleop_area,
            run.mean_master_area,
            run.mean_nu,
            run.effort_j * 1e3,
            opt(run.completion_time_s, ""),
            run.tracking_error_mean_m * 1e3,
            run.tracking_error_max_m * 1e3,
            run.joint_limit_violations
        );
    }
    let _ = writeln!(md, "\nEffort gap to the TMI run over time (mJ):\n");
    table_head(&mut md, &["t (s)", "yoshikawa - tmi", "rehab - tmi"]);
    for g in &r.trajectory.effort_gap_j {
        let _ = writeln!(
            md,
            "| {:.1} | {:+.4} | {:+.4} |",
            g[0],
            g[1] * 1e3,
            g[2] * 1e3
        );
    }
    let _ = writeln!(
        md,
        "\n![Fig. 7](fig7_ellipses.svg)\n\n![Fig. 8](fig8_effort.svg)\n\n![Effort gap](fig8_effort_gap.svg)\n"
    );
    let _ = writeln!(md, "## Where our model disagrees with the paper, and why\n");
    let _ = writeln!(
        md,
        "- **The master usually cannot grow to the slave's ellipse.** Under the TMI controller the slave's \
         ellipse is the larger of the two for {:.0} % of the run (Yoshikawa: {:.0} %, 2-DoF master: {:.0} %). \
         The teleoperation ellipse is bounded by the smaller ellipse, so a controller that simply enlarges \
         the master's ellipse (Yoshikawa) also enlarges the intersection, while the LogDet divergence trades \
         size for shape. The paper's Fig. 7 needs a master whose ellipse can exceed the slave's in the wrong \
         directions; with the published link lengths and our slave limits it rarely does. Hence Yoshikawa \
         vs TMI = {:+.1} % instead of -15.3 %.",
        100.0 * s.tmi.slave_me_larger_fraction,
        100.0 * s.yoshikawa.slave_me_larger_fraction,
        100.0 * s.rehab.slave_me_larger_fraction,
        100.0 * (s.yoshikawa.mean_teleop_area - s.tmi.mean_teleop_area) / s.tmi.mean_teleop_area
    );
    let _ = writeln!(
        md,
        "- **Effort is mostly the desired damping, the rest is reflected joint friction.** Of the TMI run's \
         {:.3} mJ, the damping B^d dissipates {:.3} mJ (the same for every scenario: same path, same speed) \
         and joint friction {:.3} mJ (Yoshikawa {:.3} mJ, 2-DoF master {:.3} mJ). Friction falls as the \
         velocity transmission along the motion grows, and the Yoshikawa controller maximises it in every \
         direction, so it can beat the TMI controller once both have settled. The paper's experimental \
         efforts (0.207 / 0.425 / 2.048 J) are two orders of magnitude above its simulation's friction \
         model, which suggests real friction and stiction far larger than Gamma = 0.01.",
        s.tmi.effort_j * 1e3,
        s.tmi.damping_dissipation_j * 1e3,
        s.tmi.friction_dissipation_j * 1e3,
        s.yoshikawa.friction_dissipation_j * 1e3,
        s.rehab.friction_dissipation_j * 1e3
    );
    let _ = writeln!(
        md,
        "- **Unpublished parameters move the results.** The paper gives no masses, no k_p, alpha or k_D, no \
         slave limits and the W only as a figure; ours are documented in `robots/*.toml` and below. \
         `sim paper --sensitivity` re-runs everything over k_p, alpha and the settling phase: the Fig. 5 \
         increase is robust for k_p = none or 50 (about +20 %) but the optimiser stops in a local optimum \
         near +2 % for k_p = 10-20; the sign of the Fig. 7 comparison and the tmi/yoshikawa effort order \
         flip with alpha and with whether the null space settles before the task starts.\n"
    );
    let _ = writeln!(
        md,
        "- **Completion time is the same in every scenario** ({}) because the simulated operator follows a \
         reference that moves at constant speed; it is a property of the operator model, not of the \
         controllers. The paper's completion-time differences are experimental.\n",
        opt(s.tmi.completion_time_s, " s")
    );
    if !r.sensitivity.is_empty() {
        let _ = writeln!(
            md,
            "## Sensitivity to the parameters the paper does not give\n"
        );
        table_head(
            &mut md,
            &[
                "k_p",
                "alpha x",
                "settle (s)",
                "Fig. 5 area change",
                "Fig. 7 yoshikawa vs tmi",
                "effort tmi / yoshikawa / rehab (mJ)",
            ],
        );
        for row in &r.sensitivity {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:+.1} % | {:+.1} % | {:.4} / {:.4} / {:.4} |",
                row.penalty_kp
                    .map_or("none".to_string(), |k| format!("{k}")),
                row.alpha_scale,
                row.settle_s,
                row.fig5_area_increase_pct,
                row.fig7_yoshikawa_vs_tmi_pct,
                row.effort_j[0] * 1e3,
                row.effort_j[1] * 1e3,
                row.effort_j[2] * 1e3
            );
        }
        md.push('\n');
    }
    let _ = writeln!(md, "## Parameters\n");
    let g = &p.gains;
    let _ = writeln!(
        md,
        "B^d = diag({}, {}) N s/m (paper); Gamma = diag(0.01) N m s/rad (paper); alpha_tmi = {} N m, \
         alpha_yoshikawa = {}, k_D = {} N m s/rad, k_p = {}, limit barrier {} N m/rad within {} deg (ours); \
         dt = {} s (RK4, controller inside every stage).\n",
        g.damping_ns_per_m[0],
        g.damping_ns_per_m[1],
        g.alpha_tmi_nm,
        g.alpha_yoshikawa,
        g.null_damping_nms_per_rad,
        g.penalty_kp.map_or("none".to_string(), |k| k.to_string()),
        g.limit_avoidance_nm_per_rad,
        g.limit_margin_deg,
        p.dt_s
    );
    md
}

fn fmt_deg(q: &[f64]) -> String {
    q.iter()
        .map(|v| format!("{:.1}", v.to_degrees()))
        .collect::<Vec<_>>()
        .join(", ")
}
