//! The paper's simulation studies: the Fig. 5 null-space study, the Fig. 6 workspaces and the
//! Fig. 7/8 trajectory study, each a deterministic function of its parameters.

use control::nalgebra::{Matrix2, SVector, Vector2};
use control::plant::{JointState, StepEvents, rk4_step};
use control::spd;
use control::{MasterController, MasterGains, PlanarRobot, Registration, paper};
use protocol::NullSpaceLaw;
use serde::{Deserialize, Serialize};

use control::operator::{Operator, OperatorGains, Traversal};
use control::path::Path;

/// Parameters shared by the studies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyParams {
    /// Integration step, s (RK4, controller evaluated inside each stage).
    pub dt_s: f64,
    /// Master controller gains.
    pub gains: MasterGains,
    /// Simulated operator.
    pub operator: OperatorGains,
    /// Master-to-task registration.
    pub registration: Registration,
    /// Longest the Fig. 5 null-space study may run, s.
    pub fig5_max_duration_s: f64,
    /// The Fig. 5 study stops once every joint speed stayed below this for one second, rad/s.
    pub fig5_converged_speed_rad_s: f64,
    /// How long past the reference's arrival a trajectory may take before it counts as not
    /// completed, s.
    pub completion_grace_s: f64,
    /// Distance to the path's end that counts as arrived, m.
    pub completion_tolerance_m: f64,
    /// Period of the recorded time series, s.
    pub sample_period_s: f64,
    /// Period of the ellipse snapshots along the trajectory (Fig. 7), s.
    pub ellipse_period_s: f64,
    /// Before a trajectory starts, the operator holds the handle at the path's first point for
    /// this long while the null-space controller settles from the start configuration; nothing
    /// is measured then. Zero starts the task straight from the start configuration.
    pub settle_s: f64,
}

impl StudyParams {
    /// Our defaults for the paper's studies.
    pub const fn paper() -> Self {
        Self {
            dt_s: 1e-3,
            gains: MasterGains::paper(),
            operator: OperatorGains::paper(),
            registration: Registration::identity(),
            fig5_max_duration_s: 300.0,
            fig5_converged_speed_rad_s: 1e-5,
            completion_grace_s: 10.0,
            completion_tolerance_m: 1e-3,
            sample_period_s: 0.1,
            ellipse_period_s: 4.0,
            settle_s: 20.0,
        }
    }
}

impl Default for StudyParams {
    fn default() -> Self {
        Self::paper()
    }
}

/// What stops a study.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StudyError {
    /// The start configuration is outside the robot's limits.
    #[error("start configuration of the {robot} is outside its limits: {detail}")]
    StartOutsideLimits {
        /// Which robot.
        robot: &'static str,
        /// Which limit.
        detail: String,
    },
    /// A point of the path cannot be reached.
    #[error("path point ({x:.4}, {y:.4}) m is not reachable by the {robot}: {detail}")]
    Unreachable {
        /// Which robot.
        robot: &'static str,
        /// Point x, task frame, m.
        x: f64,
        /// Point y, task frame, m.
        y: f64,
        /// Why.
        detail: String,
    },
    /// The controller failed (singularity, non-finite state).
    #[error("master controller failed at t = {t_s:.3} s: {source}")]
    Control {
        /// Time, s.
        t_s: f64,
        /// Cause.
        source: control::ControlError,
    },
    /// The plant integration failed.
    #[error("plant integration failed at t = {t_s:.3} s: {source}")]
    Plant {
        /// Time, s.
        t_s: f64,
        /// Cause.
        source: control::PlantError,
    },
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    Invalid(String),
}

/// A 2x2 matrix as nested rows, for JSON.
pub type Mat2 = [[f64; 2]; 2];

/// Rows of a 2x2 matrix.
pub fn mat2(m: &Matrix2<f64>) -> Mat2 {
    [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]]
}

/// Results of the Fig. 5 study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fig5Result {
    /// Teleoperation-ellipse area at the start, m^2/rad^2.
    pub teleop_area_before: f64,
    /// ... at the end.
    pub teleop_area_after: f64,
    /// Relative change, %.
    pub area_increase_pct: f64,
    /// TMI at the start.
    pub nu_before: f64,
    /// TMI at the end.
    pub nu_after: f64,
    /// Largest end-effector excursion from its start, m.
    pub ee_drift_max_m: f64,
    /// Master configuration at the start, rad.
    pub q_before: [f64; 4],
    /// ... at the end, rad.
    pub q_after: [f64; 4],
    /// Fixed slave configuration, rad.
    pub slave_theta: [f64; 2],
    /// End-effector position (task frame), m.
    pub ee_m: [f64; 2],
    /// Slave ellipsoid (penalised).
    pub slave_me: Mat2,
    /// Registered master ellipsoid at the start.
    pub master_me_before: Mat2,
    /// ... at the end.
    pub master_me_after: Mat2,
    /// Teleoperation ellipsoid at the start.
    pub teleop_me_before: Mat2,
    /// ... at the end.
    pub teleop_me_after: Mat2,
    /// Master ellipse area at the start and end, m^2/rad^2.
    pub master_area_before: f64,
    /// Master ellipse area at the end.
    pub master_area_after: f64,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Largest joint speed over the last second, rad/s (below the threshold: converged).
    pub final_joint_speed_max_rad_s: f64,
    /// Master configurations every `sample_period_s` (grey robots in the plot).
    pub q_series: Vec<[f64; 4]>,
    /// `(t, nu, teleop_area)` every `sample_period_s`.
    pub nu_series: Vec<[f64; 3]>,
}

/// The paper's slave configuration for an end-effector point, the branch nearest a neutral pose.
fn slave_at(slave: &PlanarRobot<2>, x: &Vector2<f64>) -> Result<SVector<f64, 2>, StudyError> {
    let neutral = (slave.q_min + slave.q_max) * 0.5;
    slave
        .inverse_kinematics(x, &neutral)
        .map_err(|e| StudyError::Unreachable {
            robot: "slave",
            x: x.x,
            y: x.y,
            detail: e.to_string(),
        })
}

fn check_params(p: &StudyParams) -> Result<(), StudyError> {
    let pos = |v: f64| v.is_finite() && v > 0.0;
    if !(pos(p.dt_s) && p.dt_s <= 0.01) {
        return Err(StudyError::Invalid(format!(
            "dt_s = {} must be in (0, 0.01]",
            p.dt_s
        )));
    }
    if !p.gains.is_valid() {
        return Err(StudyError::Invalid(
            "master gains must be finite and non-negative".into(),
        ));
    }
    if !p.operator.is_valid() {
        return Err(StudyError::Invalid(
            "operator gains and speed must be finite and positive".into(),
        ));
    }
    if !p.registration.is_valid() {
        return Err(StudyError::Invalid(
            "registration must be finite with a positive scale".into(),
        ));
    }
    if !(pos(p.fig5_max_duration_s)
        && pos(p.fig5_converged_speed_rad_s)
        && pos(p.sample_period_s)
        && pos(p.ellipse_period_s)
        && pos(p.completion_tolerance_m))
        || !(p.completion_grace_s.is_finite() && p.completion_grace_s >= 0.0)
        || !(p.settle_s.is_finite() && p.settle_s >= 0.0)
    {
        return Err(StudyError::Invalid(
            "durations and tolerances must be finite and positive".into(),
        ));
    }
    Ok(())
}

/// One RK4 step of `master` under `ctl`, against the slave ellipsoid `slave_me`, with the
/// hand force `hand(tau_off, q, qd)` (task frame, N) acting inside every stage. A failure is
/// reported at time `t_s`.
fn step_master<const N: usize>(
    master: &PlanarRobot<N>,
    ctl: &MasterController<N>,
    slave_me: &Matrix2<f64>,
    state: &JointState<N>,
    dt: f64,
    t_s: f64,
    mut hand: impl FnMut(f64, &SVector<f64, N>, &SVector<f64, N>) -> Vector2<f64>,
) -> Result<(JointState<N>, StepEvents), StudyError> {
    let mut fail = None;
    rk4_step(master, state, dt, |tau_off, q, qd| {
        let f_h = hand(tau_off, q, qd);
        match ctl.compute(q, qd, Some(slave_me)) {
            Ok(o) => master.forward_dynamics(q, qd, &o.tau, &f_h),
            Err(e) => {
                fail = Some(e);
                None
            }
        }
    })
    .map_err(|source| match fail {
        Some(c) => StudyError::Control { t_s, source: c },
        None => StudyError::Plant { t_s, source },
    })
}

/// Fig. 5: end-effectors fixed at the point the master reaches from `q0`, the null-space
/// controller alone (`F_h = 0`, friction compensated so the impedance loop keeps the
/// end-effector still), TMI mode.
pub fn fig5(params: &StudyParams, q0: [f64; 4]) -> Result<Fig5Result, StudyError> {
    check_params(params)?;
    let master = paper::master();
    let slave = paper::slave();
    let q0 = SVector::from(q0);
    if let Some(detail) = master.describe_violation(&q0, 0.0) {
        return Err(StudyError::StartOutsideLimits {
            robot: "master",
            detail,
        });
    }
    let reg = params.registration;
    let ee0 = master.forward(&q0);
    let ee_task = reg.point_to_task(&ee0);
    let theta = slave_at(&slave, &ee_task)?;
    let kp = params.gains.penalty_kp;
    let slave_me = slave.ellipsoid(&theta, kp).me;
    let mut gains = params.gains;
    gains.compensate_friction = true;
    let ctl = MasterController::new(master, gains, reg, NullSpaceLaw::Tmi);

    let eval = |q: &SVector<f64, 4>| -> Result<(f64, f64, Matrix2<f64>), StudyError> {
        let out = ctl
            .compute(q, &SVector::zeros(), Some(&slave_me))
            .map_err(|source| StudyError::Control { t_s: 0.0, source })?;
        Ok((
            out.nu.unwrap_or(f64::NAN),
            out.teleop_area.unwrap_or(f64::NAN),
            out.master_me_task,
        ))
    };
    let (nu_before, area_before, me_before) = eval(&q0)?;

    let steps = (params.fig5_max_duration_s / params.dt_s).round() as usize;
    let one_second = (1.0 / params.dt_s).round() as usize;
    let mut slow_steps = 0usize;
    let mut done = steps;
    let sample_every = ((params.sample_period_s / params.dt_s).round() as usize).max(1);
    let mut state = JointState {
        q: q0,
        qd: SVector::zeros(),
    };
    let mut drift: f64 = 0.0;
    let mut q_series = vec![<[f64; 4]>::from(q0)];
    let mut nu_series = vec![[0.0, nu_before, area_before]];
    let mut final_speed: f64 = 0.0;
    for k in 0..steps {
        let t = k as f64 * params.dt_s;
        let (next, _) = step_master(
            &master,
            &ctl,
            &slave_me,
            &state,
            params.dt_s,
            t,
            |_, _, _| Vector2::zeros(),
        )?;
        state = next;
        drift = drift.max((master.forward(&state.q) - ee0).norm());
        if (k + 1) % sample_every == 0 {
            let (nu, area, _) = eval(&state.q)?;
            q_series.push(state.q.into());
            nu_series.push([(k + 1) as f64 * params.dt_s, nu, area]);
        }
        let speed = state.qd.amax();
        if speed < params.fig5_converged_speed_rad_s {
            slow_steps += 1;
            final_speed = final_speed.max(speed);
        } else {
            slow_steps = 0;
            final_speed = 0.0;
        }
        if slow_steps >= one_second && k + 1 >= 2 * one_second {
            done = k + 1;
            break;
        }
    }
    if done == steps {
        final_speed = state.qd.amax();
    }
    let (nu_after, area_after, me_after) = eval(&state.q)?;
    Ok(Fig5Result {
        teleop_area_before: area_before,
        teleop_area_after: area_after,
        area_increase_pct: 100.0 * (area_after - area_before) / area_before,
        nu_before,
        nu_after,
        ee_drift_max_m: drift,
        q_before: q0.into(),
        q_after: state.q.into(),
        slave_theta: theta.into(),
        ee_m: ee_task.into(),
        slave_me: mat2(&slave_me),
        master_me_before: mat2(&me_before),
        master_me_after: mat2(&me_after),
        teleop_me_before: mat2(&spd::teleop_ellipse(&slave_me, &me_before)),
        teleop_me_after: mat2(&spd::teleop_ellipse(&slave_me, &me_after)),
        master_area_before: spd::ellipse_area(&me_before),
        master_area_after: spd::ellipse_area(&me_after),
        duration_s: done as f64 * params.dt_s,
        final_joint_speed_max_rad_s: final_speed,
        q_series,
        nu_series,
    })
}

/// The three scenarios of the trajectory study.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// Redundant master, TMI null-space controller (ours).
    Tmi,
    /// Redundant master, Yoshikawa null-space controller.
    Yoshikawa,
    /// Non-redundant 2-DoF master (q3 = q4 = 0 locked).
    Rehab,
}

impl Scenario {
    /// All three, in report order.
    pub const ALL: [Scenario; 3] = [Scenario::Tmi, Scenario::Yoshikawa, Scenario::Rehab];

    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Tmi => "tmi",
            Self::Yoshikawa => "yoshikawa",
            Self::Rehab => "rehab",
        }
    }

    /// Parse a lower-case name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.as_str() == s)
    }
}

/// One ellipse snapshot along a trajectory (task frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EllipseSnapshot {
    /// Time, s.
    pub t_s: f64,
    /// Slave end-effector, m.
    pub at_m: [f64; 2],
    /// Slave ellipsoid.
    pub slave_me: Mat2,
    /// Registered master ellipsoid.
    pub master_me: Mat2,
    /// Teleoperation ellipsoid.
    pub teleop_me: Mat2,
}

/// Time series of a trajectory run, sampled every `sample_period_s`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Cumulative user effort `W(t)`, J.
    pub effort_j: Vec<f64>,
    /// Slave end-effector x, m.
    pub x_m: Vec<f64>,
    /// Slave end-effector y, m.
    pub y_m: Vec<f64>,
    /// Teleoperation-ellipse area.
    pub teleop_area: Vec<f64>,
    /// Master ellipse area (task frame).
    pub master_area: Vec<f64>,
    /// TMI.
    pub nu: Vec<f64>,
    /// Hand force magnitude, N.
    pub hand_force_n: Vec<f64>,
}

/// Results of one trajectory scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    /// Which scenario.
    pub scenario: Scenario,
    /// Time-mean teleoperation-ellipse area, m^2/rad^2.
    pub mean_teleop_area: f64,
    /// Time-mean master ellipse area (task frame), m^2/rad^2.
    pub mean_master_area: f64,
    /// Time-mean slave ellipse area, m^2/rad^2.
    pub mean_slave_area: f64,
    /// Time-mean TMI.
    pub mean_nu: f64,
    /// User effort `W = int F_h . xd dt`, eq. (23), J.
    pub effort_j: f64,
    /// The positive part of the hand power integrated, J (work the hand puts in).
    pub effort_positive_j: f64,
    /// Energy dissipated by the master's joint friction, `int qd^T Gamma qd dt`, J.
    pub friction_dissipation_j: f64,
    /// Energy dissipated by the desired task damping, `int xd^T B^d xd dt`, J.
    pub damping_dissipation_j: f64,
    /// Fraction of the run in which the slave's ellipse is larger than the master's.
    pub slave_me_larger_fraction: f64,
    /// Time until the end-effector reached the path's end, s; `None` if it never did.
    pub completion_time_s: Option<f64>,
    /// Mean distance of the slave end-effector from the reference path, m.
    pub tracking_error_mean_m: f64,
    /// Largest distance of the slave end-effector from the reference path, m.
    pub tracking_error_max_m: f64,
    /// Control steps in which a joint stop or structural constraint engaged (the plant kept
    /// the robot inside; without the stop it would have crossed the limit).
    pub joint_limit_violations: u64,
    /// Steps in which the slave could not follow (IK failed; the slave held its pose).
    pub slave_ik_failures: u64,
    /// Smallest distance of the master to any of its limits over the run, rad.
    pub min_limit_margin_rad: f64,
    /// Master configuration when the settling phase began, rad.
    pub q_start: Vec<f64>,
    /// Master configuration when the task began (after settling), rad.
    pub q_task_start: Vec<f64>,
    /// Master end configuration, rad.
    pub q_end: Vec<f64>,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Sampled time series (plots).
    pub series: Series,
    /// Ellipse snapshots along the path (Fig. 7).
    pub ellipses: Vec<EllipseSnapshot>,
}

/// Start configuration of the master for a task-frame start point: the paper's `q0` for the
/// 4-DoF master's seed (damped least squares from it), the closed form for the 2-DoF one.
pub fn master_start<const N: usize>(
    master: &PlanarRobot<N>,
    start_task: &Vector2<f64>,
    reg: &Registration,
    seed: &SVector<f64, N>,
) -> Result<SVector<f64, N>, StudyError> {
    let target = reg.point_to_master(start_task);
    master
        .inverse_kinematics(&target, seed)
        .map_err(|e| StudyError::Unreachable {
            robot: "master",
            x: start_task.x,
            y: start_task.y,
            detail: e.to_string(),
        })
}

/// Check that the whole path (every 5 mm) is reachable by the slave and by the master
/// (continuation from `q_start`), so that a run never chases an impossible point.
pub fn check_path_reachable<const N: usize>(
    master: &PlanarRobot<N>,
    slave: &PlanarRobot<2>,
    path: &Path,
    reg: &Registration,
    q_start: &SVector<f64, N>,
) -> Result<(), StudyError> {
    let mut q = *q_start;
    let mut theta = slave_at(slave, &path.points[0])?;
    for p in path.samples(0.005) {
        theta = slave
            .inverse_kinematics(&p, &theta)
            .map_err(|e| StudyError::Unreachable {
                robot: "slave",
                x: p.x,
                y: p.y,
                detail: e.to_string(),
            })?;
        q = master
            .inverse_kinematics(&reg.point_to_master(&p), &q)
            .map_err(|e| StudyError::Unreachable {
                robot: "master",
                x: p.x,
                y: p.y,
                detail: e.to_string(),
            })?;
    }
    Ok(())
}

/// Run one trajectory scenario: the operator drives the master along `path` (task frame) at
/// constant speed; the slave follows the master's end-effector exactly (its dynamics are
/// neglected, as in the paper) and its ellipsoid feeds the master's TMI controller.
/// `progress` is called with the fraction done.
#[allow(clippy::too_many_arguments)]
pub fn run_trajectory<const N: usize>(
    scenario: Scenario,
    master: &PlanarRobot<N>,
    mode: NullSpaceLaw,
    q_start: SVector<f64, N>,
    slave: &PlanarRobot<2>,
    path: &Path,
    params: &StudyParams,
    progress: &mut dyn FnMut(f64),
) -> Result<ScenarioResult, StudyError> {
    check_params(params)?;
    if let Some(detail) = master.describe_violation(&q_start, 1e-12) {
        return Err(StudyError::StartOutsideLimits {
            robot: "master",
            detail,
        });
    }
    let reg = params.registration;
    let kp = params.gains.penalty_kp;
    let ctl = MasterController::new(*master, params.gains, reg, mode);
    let operator = Operator {
        path: path.clone(),
        gains: params.operator,
        registration: reg,
        traversal: Traversal::Once,
    };
    let lap = operator.lap_time();
    let t_max = lap + params.completion_grace_s;
    let dt = params.dt_s;
    let max_steps = (t_max / dt).ceil() as usize;
    let sample_every = ((params.sample_period_s / dt).round() as usize).max(1);
    let ellipse_every = ((params.ellipse_period_s / dt).round() as usize).max(1);
    let end = *path.points.last().unwrap_or(&Vector2::zeros());

    let mut state = JointState {
        q: q_start,
        qd: SVector::zeros(),
    };
    let mut theta = slave_at(slave, &reg.point_to_task(&master.forward(&q_start)))?;
    // Settling: the hand holds the handle at the path's start while the null space settles.
    let hold = reg.point_to_master(&path.points[0]);
    let settle_steps = (params.settle_s / dt).round() as usize;
    for k in 0..settle_steps {
        let t = k as f64 * dt;
        let slave_me = slave.ellipsoid(&theta, kp).me;
        let t_s = t - params.settle_s;
        let (next, _) = step_master(master, &ctl, &slave_me, &state, dt, t_s, |_, q, qd| {
            let kin = master.kinematics(q);
            let xd = kin.jacobian * qd;
            (hold - kin.ee) * params.operator.kp_n_per_m - xd * params.operator.kd_ns_per_m
        })?;
        state = next;
        if let Ok(th) =
            slave.inverse_kinematics(&reg.point_to_task(&master.forward(&state.q)), &theta)
        {
            theta = th;
        }
    }
    let q_task_start = state.q;
    let mut effort = 0.0;
    let mut friction_j = 0.0;
    let mut damping_j = 0.0;
    let mut slave_larger = 0usize;
    let mut effort_pos = 0.0;
    let (mut sum_teleop, mut sum_master, mut sum_slave, mut sum_nu) = (0.0, 0.0, 0.0, 0.0);
    let (mut n_nu, mut n) = (0usize, 0usize);
    let (mut err_sum, mut err_max) = (0.0f64, 0.0f64);
    let mut limit_events = 0u64;
    let mut ik_failures = 0u64;
    let mut min_margin = f64::INFINITY;
    let mut completion = None;
    let mut series = Series::default();
    let mut ellipses = Vec::new();
    let mut k = 0usize;

    while k < max_steps {
        let t = k as f64 * dt;
        let slave_me = slave.ellipsoid(&theta, kp).me;
        let out = ctl
            .compute(&state.q, &state.qd, Some(&slave_me))
            .map_err(|source| StudyError::Control { t_s: t, source })?;
        let slave_ee = slave.forward(&theta);

        // Per-step metrics at the start of the step (uniform time average).
        let teleop_me = spd::teleop_ellipse(&slave_me, &out.master_me_task);
        sum_teleop += spd::ellipse_area(&teleop_me);
        sum_master += spd::ellipse_area(&out.master_me_task);
        sum_slave += spd::ellipse_area(&slave_me);
        if spd::ellipse_area(&slave_me) > spd::ellipse_area(&out.master_me_task) {
            slave_larger += 1;
        }
        if let Some(nu) = out.nu {
            sum_nu += nu;
            n_nu += 1;
        }
        n += 1;
        let err = path.distance(&slave_ee);
        err_sum += err;
        err_max = err_max.max(err);
        min_margin = min_margin.min(master.limit_margin(&state.q));
        if k % sample_every == 0 {
            let f = operator.force(t, &out.ee, &out.ee_velocity);
            series.t_s.push(t);
            series.effort_j.push(effort);
            series.x_m.push(slave_ee.x);
            series.y_m.push(slave_ee.y);
            series.teleop_area.push(spd::ellipse_area(&teleop_me));
            series
                .master_area
                .push(spd::ellipse_area(&out.master_me_task));
            series.nu.push(out.nu.unwrap_or(f64::NAN));
            series.hand_force_n.push(f.norm());
        }
        if k % ellipse_every == 0 {
            ellipses.push(EllipseSnapshot {
                t_s: t,
                at_m: slave_ee.into(),
                slave_me: mat2(&slave_me),
                master_me: mat2(&out.master_me_task),
                teleop_me: mat2(&teleop_me),
            });
        }
        if t >= lap && (reg.point_to_task(&out.ee) - end).norm() < params.completion_tolerance_m {
            completion = Some(t);
            break;
        }

        // Integrate one step; the controller and the hand act inside every RK4 stage.
        let mut powers = [0.0; 4];
        let mut frictions = [0.0; 4];
        let mut dampings = [0.0; 4];
        let mut stage = 0usize;
        let (next, events) =
            step_master(master, &ctl, &slave_me, &state, dt, t, |tau_off, q, qd| {
                let kin = master.kinematics(q);
                let xd = kin.jacobian * qd;
                let f_h = operator.force(t + tau_off, &kin.ee, &xd);
                if stage < 4 {
                    powers[stage] = f_h.dot(&xd);
                    frictions[stage] = qd.dot(&master.friction_torque(qd));
                    dampings[stage] = xd.x * xd.x * params.gains.damping_ns_per_m[0]
                        + xd.y * xd.y * params.gains.damping_ns_per_m[1];
                }
                stage += 1;
                f_h
            })?;
        let rk = |v: &[f64; 4]| dt / 6.0 * (v[0] + 2.0 * v[1] + 2.0 * v[2] + v[3]);
        effort += rk(&powers);
        friction_j += rk(&frictions);
        damping_j += rk(&dampings);
        effort_pos += dt / 6.0
            * (powers[0].max(0.0)
                + 2.0 * powers[1].max(0.0)
                + 2.0 * powers[2].max(0.0)
                + powers[3].max(0.0));
        state = next;
        if events.stop_engaged {
            limit_events += 1;
        }
        // The slave follows the master's mapped end-effector.
        let x_task = reg.point_to_task(&master.forward(&state.q));
        match slave.inverse_kinematics(&x_task, &theta) {
            Ok(th) => theta = th,
            Err(_) => ik_failures += 1,
        }
        k += 1;
        if k % 1000 == 0 {
            progress((t / t_max).min(1.0));
        }
    }
    progress(1.0);
    let n_f = n.max(1) as f64;
    Ok(ScenarioResult {
        scenario,
        mean_teleop_area: sum_teleop / n_f,
        mean_master_area: sum_master / n_f,
        mean_slave_area: sum_slave / n_f,
        mean_nu: if n_nu > 0 {
            sum_nu / n_nu as f64
        } else {
            f64::NAN
        },
        effort_j: effort,
        effort_positive_j: effort_pos,
        friction_dissipation_j: friction_j,
        damping_dissipation_j: damping_j,
        slave_me_larger_fraction: slave_larger as f64 / n_f,
        completion_time_s: completion,
        tracking_error_mean_m: err_sum / n_f,
        tracking_error_max_m: err_max,
        joint_limit_violations: limit_events,
        slave_ik_failures: ik_failures,
        min_limit_margin_rad: min_margin,
        q_start: q_start.iter().copied().collect(),
        q_task_start: q_task_start.iter().copied().collect(),
        q_end: state.q.iter().copied().collect(),
        duration_s: k as f64 * dt,
        series,
        ellipses,
    })
}

/// Run a named scenario on `path` with the paper's robots. The redundant master starts from
/// the configuration that damped least squares reaches from `seed` (default: the paper's
/// `q0`), the 2-DoF master from its closed-form solution.
pub fn run_scenario(
    scenario: Scenario,
    path: &Path,
    params: &StudyParams,
    seed: Option<[f64; 4]>,
    progress: &mut dyn FnMut(f64),
) -> Result<ScenarioResult, StudyError> {
    let slave = paper::slave();
    let reg = params.registration;
    let start = path.points[0];
    match scenario {
        Scenario::Tmi | Scenario::Yoshikawa => {
            let master = paper::master();
            let seed = SVector::from(seed.unwrap_or(paper::MASTER_Q0));
            if let Some(detail) = master.describe_violation(&seed, 0.0) {
                return Err(StudyError::StartOutsideLimits {
                    robot: "master",
                    detail,
                });
            }
            let q0 = master_start(&master, &start, &reg, &seed)?;
            check_path_reachable(&master, &slave, path, &reg, &q0)?;
            let mode = if scenario == Scenario::Tmi {
                NullSpaceLaw::Tmi
            } else {
                NullSpaceLaw::Yoshikawa
            };
            run_trajectory(scenario, &master, mode, q0, &slave, path, params, progress)
        }
        Scenario::Rehab => {
            let master = paper::rehab();
            let seed2 = SVector::<f64, 2>::new(
                seed.map_or(paper::MASTER_Q0[0], |s| s[0]),
                seed.map_or(paper::MASTER_Q0[1], |s| s[1]),
            );
            let q0 = master_start(&master, &start, &reg, &seed2)?;
            check_path_reachable(&master, &slave, path, &reg, &q0)?;
            run_trajectory(
                scenario,
                &master,
                NullSpaceLaw::None,
                q0,
                &slave,
                path,
                params,
                progress,
            )
        }
    }
}

/// A sampled workspace (Fig. 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    /// Robot name.
    pub robot: String,
    /// Reachable end-effector points (a subsample for plotting), m.
    pub points: Vec<[f64; 2]>,
    /// Area covered, estimated on a 5 mm occupancy grid, m^2.
    pub area_m2: f64,
}

/// Grid cell of the workspace area estimate, m.
pub const WORKSPACE_CELL_M: f64 = 0.005;

fn grid_area(points: &[Vector2<f64>]) -> f64 {
    let mut cells: Vec<(i64, i64)> = points
        .iter()
        .map(|p| {
            (
                (p.x / WORKSPACE_CELL_M).floor() as i64,
                (p.y / WORKSPACE_CELL_M).floor() as i64,
            )
        })
        .collect();
    cells.sort_unstable();
    cells.dedup();
    cells.len() as f64 * WORKSPACE_CELL_M * WORKSPACE_CELL_M
}

/// Sample a robot's joint space on a regular grid (`per_joint` values per joint), keep the
/// configurations inside the limits and structural constraints, and map them to the task frame.
pub fn workspace<const N: usize>(
    name: &str,
    robot: &PlanarRobot<N>,
    per_joint: usize,
    reg: &Registration,
    plot_points: usize,
) -> Workspace {
    let per_joint = per_joint.max(2);
    let total = per_joint.pow(N as u32);
    let mut pts = Vec::new();
    let mut idx = [0usize; N];
    for _ in 0..total {
        let mut q = SVector::<f64, N>::zeros();
        for i in 0..N {
            q[i] = robot.q_min[i]
                + (robot.q_max[i] - robot.q_min[i]) * idx[i] as f64 / (per_joint - 1) as f64;
        }
        if robot.within_limits(&q, 1e-12) {
            pts.push(reg.point_to_task(&robot.forward(&q)));
        }
        for i in 0..N {
            idx[i] += 1;
            if idx[i] < per_joint {
                break;
            }
            idx[i] = 0;
        }
    }
    let area_m2 = grid_area(&pts);
    let stride = (pts.len() / plot_points.max(1)).max(1);
    Workspace {
        robot: name.to_string(),
        points: pts.iter().step_by(stride).map(|p| [p.x, p.y]).collect(),
        area_m2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fig5_null_space_motion_keeps_the_end_effector_still_and_lowers_nu() {
        let mut p = StudyParams::paper();
        p.fig5_max_duration_s = 5.0;
        let r = fig5(&p, paper::MASTER_Q0).expect("runs");
        assert!(r.ee_drift_max_m < 1e-6, "drift {}", r.ee_drift_max_m);
        assert!(
            r.nu_after < r.nu_before,
            "{} -> {}",
            r.nu_before,
            r.nu_after
        );
        let m = paper::master();
        assert!(m.within_limits(&SVector::from(r.q_after), 1e-12));
    }

    #[test]
    fn master_with_no_hand_force_comes_to_rest() {
        // F_h = 0, friction uncompensated, Yoshikawa objective: the damping must bring it to rest.
        let master = paper::master();
        let ctl = MasterController::new(
            master,
            MasterGains::paper(),
            Registration::identity(),
            NullSpaceLaw::Yoshikawa,
        );
        let mut s = JointState {
            q: SVector::from(paper::MASTER_Q0),
            qd: SVector::<f64, 4>::new(0.3, -0.2, 0.4, 0.1),
        };
        for _ in 0..60_000 {
            let (next, _) = rk4_step(&master, &s, 1e-3, |_, q, qd| {
                ctl.compute(q, qd, None)
                    .ok()
                    .and_then(|o| master.forward_dynamics(q, qd, &o.tau, &Vector2::zeros()))
            })
            .expect("integrates");
            s = next;
        }
        assert!(s.qd.amax() < 1e-3, "{:?}", s.qd);
        assert!(master.within_limits(&s.q, 1e-12));
    }

    #[test]
    fn unreachable_path_is_an_error() {
        let path =
            Path::new(&[Vector2::new(0.39, 0.11), Vector2::new(1.5, 0.0)], "far").expect("path");
        let e = run_scenario(
            Scenario::Rehab,
            &path,
            &StudyParams::paper(),
            None,
            &mut |_| {},
        )
        .unwrap_err();
        assert!(matches!(e, StudyError::Unreachable { .. }), "{e}");
    }

    #[test]
    fn start_outside_limits_is_an_error() {
        let e = run_scenario(
            Scenario::Tmi,
            &Path::w_path(),
            &StudyParams::paper(),
            Some([3.0, 0.0, 0.0, 0.0]),
            &mut |_| {},
        )
        .unwrap_err();
        assert!(matches!(e, StudyError::StartOutsideLimits { .. }), "{e}");
    }

    #[test]
    fn redundant_workspace_is_larger_than_the_2dof_one() {
        let reg = Registration::identity();
        let m = workspace("master", &paper::master(), 14, &reg, 100);
        let r = workspace("rehab", &paper::rehab(), 150, &reg, 100);
        assert!(m.area_m2 > r.area_m2, "{} vs {}", m.area_m2, r.area_m2);
    }
}
