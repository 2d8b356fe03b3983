//! The master's control law: task-space impedance (eqs. 10, 13, 14) plus a null-space
//! controller (eqs. 16, 17) that minimises the TMI, maximises the Yoshikawa index, or does
//! nothing.
//!
//! `tau = J^T F_m + (I - J^T J#^T)(tau_N - k_D qd)`, with the dynamically consistent inverse
//! `J# = M^-1 J^T (J M^-1 J^T)^-1` and `F_m = -B^d xd + mu(q, qd) [+ J#^T Gamma qd]`.
//!
//! `mu(q, qd) = Lambda (J M^-1 h - Jdot qd)` is the operational-space Coriolis/centrifugal
//! compensation (Khatib 1987). For a non-redundant robot it equals the paper's `C_x xd`; for a
//! redundant one it also cancels the task-space acceleration that null-space motion induces,
//! so that null-space motion leaves the end-effector still (the paper's Fig. 5 premise).
//! The friction term `J#^T Gamma qd` (the paper's `F_x`) is off by default: the paper models
//! joint friction as the uncompensated uncertainty of eq. (21), and it is what the operator
//! feels; the Fig. 5 study turns it on to isolate the null-space controller.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::manipulability::{DEFAULT_C1, Ellipsoid, tmi};
use crate::model::PlanarRobot;
use crate::registration::Registration;
use crate::spd;
use protocol::NullSpaceLaw;

/// Gains of the master controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MasterGains {
    /// Desired task-space damping `B^d` (diagonal), N s/m. Paper: 0.3.
    pub damping_ns_per_m: [f64; 2],
    /// Step size `alpha` of the TMI law, N m (per unit of `d nu/dq`, 1/rad).
    pub alpha_tmi_nm: f64,
    /// Step size `alpha` of the Yoshikawa law, N m per (m^2/rad^3).
    pub alpha_yoshikawa: f64,
    /// Null-space joint damping `k_D`, N m s/rad.
    pub null_damping_nms_per_rad: f64,
    /// Compensate the model's joint friction in task space (the paper's `F_x`).
    pub compensate_friction: bool,
    /// Joint-limit penalty gain `k_p` of eq. (19); `None` turns the penalty off.
    pub penalty_kp: Option<f64>,
    /// Weight `C1` of the translational divergence, eq. (6).
    pub c1: f64,
    /// Stiffness of the null-space limit-avoidance barrier, N m/rad (ours, not the paper's:
    /// the penalty of eq. (19) covers joint limits but not the structural constraints).
    pub limit_avoidance_nm_per_rad: f64,
    /// Distance from a joint limit or structural constraint at which the barrier starts, deg.
    pub limit_margin_deg: f64,
}

impl MasterGains {
    /// Defaults: the paper's `B^d`; our `alpha`, `k_D`, `k_p` (the paper gives none).
    pub const fn paper() -> Self {
        Self {
            damping_ns_per_m: [0.3, 0.3],
            alpha_tmi_nm: DEFAULT_ALPHA_TMI,
            alpha_yoshikawa: DEFAULT_ALPHA_YOSHIKAWA,
            null_damping_nms_per_rad: DEFAULT_NULL_DAMPING,
            compensate_friction: false,
            penalty_kp: Some(DEFAULT_PENALTY_KP),
            c1: DEFAULT_C1,
            limit_avoidance_nm_per_rad: DEFAULT_LIMIT_AVOIDANCE,
            limit_margin_deg: DEFAULT_LIMIT_MARGIN_DEG,
        }
    }

    /// Whether every gain is finite and non-negative.
    pub fn is_valid(&self) -> bool {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        self.damping_ns_per_m.iter().all(|v| ok(*v))
            && ok(self.alpha_tmi_nm)
            && ok(self.alpha_yoshikawa)
            && ok(self.null_damping_nms_per_rad)
            && self.penalty_kp.is_none_or(|k| k.is_finite() && k > 0.0)
            && ok(self.c1)
            && ok(self.limit_avoidance_nm_per_rad)
            && ok(self.limit_margin_deg)
    }
}

impl Default for MasterGains {
    fn default() -> Self {
        Self::paper()
    }
}

/// Default `alpha` of the TMI law, N m.
pub const DEFAULT_ALPHA_TMI: f64 = 0.02;
/// Default `alpha` of the Yoshikawa law: ten times the TMI one, because at the Fig. 5 start
/// `|d nu/dq|` is about 12 times `|d mu/dq|`; so both laws get about the same null-space torque.
pub const DEFAULT_ALPHA_YOSHIKAWA: f64 = 0.2;
/// Default null-space damping `k_D`, N m s/rad.
pub const DEFAULT_NULL_DAMPING: f64 = 0.02;
/// Default stiffness of the null-space limit-avoidance barrier, N m/rad.
pub const DEFAULT_LIMIT_AVOIDANCE: f64 = 0.5;
/// Default margin at which the limit-avoidance barrier starts, deg.
pub const DEFAULT_LIMIT_MARGIN_DEG: f64 = 5.0;
/// Default joint-limit penalty gain `k_p` of eq. (19). The paper gives none; 50 keeps
/// `P > 0.98` over the central 80 % of every joint range (so the penalty acts only near the
/// limits, "close to one" in the neutral position as the paper says). `sim paper --sensitivity`
/// shows how the results move with `k_p`.
pub const DEFAULT_PENALTY_KP: f64 = 50.0;

/// Why the controller could not produce a torque.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ControlError {
    /// A joint position or rate is NaN or infinite.
    #[error("non-finite joint state")]
    NonFinite,
    /// The inertia matrix is not positive definite (no dynamics in the model?).
    #[error("the inertia matrix is not positive definite")]
    SingularInertia,
    /// `J M^-1 J^T` is singular: the master is at a kinematic singularity.
    #[error("the master is at a kinematic singularity")]
    Singular,
}

/// Everything one control step computes, for logging and for the caller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MasterOutput<const N: usize> {
    /// Joint torque command, N m.
    pub tau: SVector<f64, N>,
    /// The impedance part `J^T F_m`, N m.
    pub tau_task: SVector<f64, N>,
    /// The projected null-space part, N m.
    pub tau_null: SVector<f64, N>,
    /// End-effector position, master frame, m.
    pub ee: Vector2<f64>,
    /// End-effector velocity, master frame, m/s.
    pub ee_velocity: Vector2<f64>,
    /// Apparent inertia `Lambda = (J M^-1 J^T)^-1`, kg.
    pub apparent_inertia: Matrix2<f64>,
    /// Penalised master ellipsoid registered into the task frame.
    pub master_me_task: Matrix2<f64>,
    /// Yoshikawa index of the penalised master Jacobian (master frame).
    pub yoshikawa: f64,
    /// TMI, when a slave ellipsoid was given and both are regular.
    pub nu: Option<f64>,
    /// Area of the teleoperation ellipsoid, when a slave ellipsoid was given.
    pub teleop_area: Option<f64>,
    /// Whether the secondary objective acted this step (false: null space held by damping).
    pub null_objective_active: bool,
}

/// The master controller. Plain data; `compute` is pure and allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MasterController<const N: usize> {
    /// The master model the controller uses.
    pub robot: PlanarRobot<N>,
    /// Gains.
    pub gains: MasterGains,
    /// Master-to-task registration.
    pub registration: Registration,
    /// Null-space objective.
    pub mode: NullSpaceLaw,
}

impl<const N: usize> MasterController<N> {
    /// A controller for `robot`.
    pub fn new(
        robot: PlanarRobot<N>,
        gains: MasterGains,
        registration: Registration,
        mode: NullSpaceLaw,
    ) -> Self {
        Self {
            robot,
            gains,
            registration,
            mode,
        }
    }

    /// Null-space barrier torque pushing away from joint limits and structural constraints:
    /// `k (delta - d)` along the constraint normal when the distance `d` to a bound is below
    /// the margin `delta`. It acts only through the null-space projector, so it never moves the
    /// end-effector; on a non-redundant robot it has no effect.
    pub fn limit_avoidance(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        let k = self.gains.limit_avoidance_nm_per_rad;
        let delta = self.gains.limit_margin_deg.to_radians();
        let mut tau = SVector::<f64, N>::zeros();
        if k == 0.0 || delta == 0.0 {
            return tau;
        }
        let r = &self.robot;
        for i in 0..N {
            let lo = q[i] - r.q_min[i];
            let hi = r.q_max[i] - q[i];
            if lo < delta {
                tau[i] += k * (delta - lo);
            }
            if hi < delta {
                tau[i] -= k * (delta - hi);
            }
        }
        for c in r.constraints() {
            let norm = c.a.norm();
            if norm == 0.0 {
                continue;
            }
            let v = c.value(q);
            // Distances measured along the constraint normal, in joint space.
            let lo = (v - c.lo) / norm;
            let hi = (c.hi - v) / norm;
            if lo < delta {
                tau += c.a * (k * (delta - lo) / norm);
            }
            if hi < delta {
                tau -= c.a * (k * (delta - hi) / norm);
            }
        }
        tau
    }

    /// One evaluation of the control law at `(q, qd)`. `slave_me` is the slave's (penalised)
    /// ellipsoid in the task frame; without it the TMI objective is off and the null space is
    /// only damped (held still).
    pub fn compute(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        slave_me: Option<&Matrix2<f64>>,
    ) -> Result<MasterOutput<N>, ControlError> {
        if !(q.iter().all(|v| v.is_finite()) && qd.iter().all(|v| v.is_finite())) {
            return Err(ControlError::NonFinite);
        }
        let r = &self.robot;
        let g = &self.gains;
        let k = r.kinematics(q);
        let m = r.mass_matrix(&k);
        let chol = m.cholesky().ok_or(ControlError::SingularInertia)?;
        let j = k.jacobian;
        // J M^-1 (2 x N), from M^-1 J^T = chol.solve(J^T).
        let minv_jt: SMatrix<f64, N, 2> = chol.solve(&j.transpose());
        let lambda_inv = j * minv_jt;
        let det = lambda_inv.determinant();
        if !(det.is_finite() && det > 1e-18) {
            return Err(ControlError::Singular);
        }
        let lambda = spd::inverse2(&lambda_inv);
        let j_sharp = minv_jt * lambda; // N x 2
        let xd = j * qd;
        let h = r.coriolis(&k, qd);
        let minv_h = chol.solve(&h);
        let mu_cor = lambda * (j * minv_h - r.jdot_qdot(&k, qd));
        let b = Matrix2::new(g.damping_ns_per_m[0], 0.0, 0.0, g.damping_ns_per_m[1]);
        let mut f_m = -b * xd + mu_cor;
        if g.compensate_friction {
            f_m += j_sharp.transpose() * r.friction_torque(qd);
        }
        let tau_task = j.transpose() * f_m;

        // Manipulability, from the same kinematics.
        let penalty = r.penalty(q, g.penalty_kp);
        let jacobian_p = crate::kinematics::penalise(&j, &penalty);
        let e = Ellipsoid {
            kinematics: k,
            penalty,
            jacobian_p,
            me: jacobian_p * jacobian_p.transpose(),
        };
        let (mu, grad_mu) = r.yoshikawa(&e);
        let master_me_task = self.registration.me_to_task(&e.me);
        let t = slave_me.and_then(|s| tmi(r, &e, s, &self.registration, g.c1));
        let teleop_area = slave_me
            .filter(|s| spd::is_spd(s) && spd::is_spd(&master_me_task))
            .map(|s| spd::ellipse_area(&spd::teleop_ellipse(s, &master_me_task)));

        let (tau_objective, active) = match (self.mode, &t) {
            (NullSpaceLaw::Tmi, Some(t)) => (-t.gradient * g.alpha_tmi_nm, true),
            (NullSpaceLaw::Yoshikawa, _) => (grad_mu * g.alpha_yoshikawa, true),
            _ => (SVector::<f64, N>::zeros(), false),
        };
        let tau0 = tau_objective + self.limit_avoidance(q) - qd * g.null_damping_nms_per_rad;
        // (I - J^T J#^T) tau0
        let tau_null = tau0 - j.transpose() * (j_sharp.transpose() * tau0);
        Ok(MasterOutput {
            tau: tau_task + tau_null,
            tau_task,
            tau_null,
            ee: k.ee,
            ee_velocity: xd,
            apparent_inertia: lambda,
            master_me_task,
            yoshikawa: mu,
            nu: t.map(|t| t.nu),
            teleop_area,
            null_objective_active: active,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;

    #[test]
    fn null_space_torque_produces_no_task_acceleration() {
        let robot = paper::master();
        let slave = paper::slave();
        let slave_me = slave.ellipsoid(&SVector::from([0.0, 0.38]), Some(20.0)).me;
        let c = MasterController::new(
            robot,
            MasterGains::paper(),
            Registration::identity(),
            NullSpaceLaw::Tmi,
        );
        let q = SVector::from(paper::MASTER_Q0);
        let qd = SVector::<f64, 4>::new(0.1, -0.2, 0.3, 0.05);
        let out = c.compute(&q, &qd, Some(&slave_me)).expect("regular");
        let k = robot.kinematics(&q);
        let m = robot.mass_matrix(&k);
        let acc = k.jacobian * m.cholesky().expect("spd").solve(&out.tau_null);
        assert!(acc.norm() < 1e-10, "{acc:?}");
        assert!(out.null_objective_active);
        assert!(out.nu.is_some_and(|v| v > 0.0));
    }

    #[test]
    fn task_space_closed_loop_is_the_impedance_model() {
        // With friction compensated, J qdd + Jdot qd = Lambda^-1 (-B xd + F_h) for any qd.
        let robot = paper::master();
        let mut gains = MasterGains::paper();
        gains.compensate_friction = true;
        let c = MasterController::new(
            robot,
            gains,
            Registration::identity(),
            NullSpaceLaw::Yoshikawa,
        );
        let q = SVector::<f64, 4>::new(0.1, 0.8, 0.2, 0.3);
        let qd = SVector::<f64, 4>::new(0.3, -0.4, 0.9, -0.2);
        let f_h = Vector2::new(0.2, -0.1);
        let out = c.compute(&q, &qd, None).expect("regular");
        let qdd = robot
            .forward_dynamics(&q, &qd, &out.tau, &f_h)
            .expect("spd");
        let k = robot.kinematics(&q);
        let xdd = k.jacobian * qdd + robot.jdot_qdot(&k, &qd);
        let b = Matrix2::new(0.3, 0.0, 0.0, 0.3);
        let expect = spd::inverse2(&out.apparent_inertia) * (-b * out.ee_velocity + f_h);
        assert!((xdd - expect).norm() < 1e-9, "{xdd:?} vs {expect:?}");
    }

    #[test]
    fn stale_slave_me_holds_the_null_space() {
        let robot = paper::master();
        let c = MasterController::new(
            robot,
            MasterGains::paper(),
            Registration::identity(),
            NullSpaceLaw::Tmi,
        );
        // Far from every limit, so the limit barrier is silent too.
        let q = SVector::<f64, 4>::new(0.3, 0.9, 0.4, 0.5);
        assert!(c.limit_avoidance(&q).norm() == 0.0);
        let out = c.compute(&q, &SVector::zeros(), None).expect("regular");
        assert!(!out.null_objective_active);
        assert!(out.tau.norm() < 1e-15);
        assert!(out.nu.is_none());
    }

    #[test]
    fn non_finite_state_is_rejected() {
        let c = MasterController::new(
            paper::master(),
            MasterGains::paper(),
            Registration::identity(),
            NullSpaceLaw::Tmi,
        );
        let mut q = SVector::from(paper::MASTER_Q0);
        q[2] = f64::NAN;
        assert_eq!(
            c.compute(&q, &SVector::zeros(), None),
            Err(ControlError::NonFinite)
        );
    }
}
