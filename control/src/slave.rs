//! The slave side: inverse kinematics (closed form with a damped-least-squares fallback) and
//! joint PD position control.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
use serde::{Deserialize, Serialize};

use crate::model::PlanarRobot;
use crate::spd;

/// Why inverse kinematics found no configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IkError {
    /// The target is NaN or infinite.
    #[error("target ({x}, {y}) is not finite")]
    NonFinite {
        /// Target x, m.
        x: f64,
        /// Target y, m.
        y: f64,
    },
    /// No configuration reaches the target within the joint limits.
    #[error(
        "target ({x:.4}, {y:.4}) m is not reachable within the joint limits (closest: {residual_m:.4} m away)"
    )]
    Unreachable {
        /// Target x, m.
        x: f64,
        /// Target y, m.
        y: f64,
        /// Distance from the target of the best configuration found, m.
        residual_m: f64,
    },
}

/// Tolerance within which an IK solution counts as reaching its target, m.
pub const IK_TOLERANCE_M: f64 = 1e-9;

fn wrap_near(a: f64, centre: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a - ((a - centre) / tau).round() * tau
}

impl<const N: usize> PlanarRobot<N> {
    /// When every link's angle follows exactly one of two joints with coefficient 1, the robot
    /// is a two-link arm `x = A u(q1 + alpha) + B u(q2 + beta)`: returns `(A, alpha, B, beta)`.
    fn two_link_form(&self) -> Option<(f64, f64, f64, f64)> {
        if N != 2 {
            return None;
        }
        let mut a = Vector2::zeros();
        let mut b = Vector2::zeros();
        for j in 0..self.n_links {
            let (c0, c1) = (self.coupling[(j, 0)], self.coupling[(j, 1)]);
            let u = Vector2::new(self.offsets[j].cos(), self.offsets[j].sin()) * self.lengths[j];
            if c0 == 1.0 && c1 == 0.0 {
                a += u;
            } else if c0 == 0.0 && c1 == 1.0 {
                b += u;
            } else {
                return None;
            }
        }
        let (la, lb) = (a.norm(), b.norm());
        (la > 0.0 && lb > 0.0).then(|| (la, a.y.atan2(a.x), lb, b.y.atan2(b.x)))
    }

    /// Inverse kinematics for an end-effector `target`, choosing among solutions within the
    /// limits the one closest to `seed`. Closed form for two-link forms (the paper's slave and
    /// Rehab robots), damped least squares from `seed` otherwise.
    ///
    /// ```
    /// use control::model::paper;
    /// use nalgebra::{SVector, Vector2};
    /// let slave = paper::slave();
    /// let q = slave.inverse_kinematics(&Vector2::new(0.48, -0.35), &SVector::zeros()).unwrap();
    /// assert!((slave.forward(&q) - Vector2::new(0.48, -0.35)).norm() < 1e-9);
    /// ```
    pub fn inverse_kinematics(
        &self,
        target: &Vector2<f64>,
        seed: &SVector<f64, N>,
    ) -> Result<SVector<f64, N>, IkError> {
        if !(target.x.is_finite() && target.y.is_finite()) {
            return Err(IkError::NonFinite {
                x: target.x,
                y: target.y,
            });
        }
        match self.two_link_form() {
            Some(form) => self.ik_closed_form(target, seed, form),
            None => self.ik_dls(target, seed, 500),
        }
    }

    fn ik_closed_form(
        &self,
        target: &Vector2<f64>,
        seed: &SVector<f64, N>,
        (la, alpha, lb, beta): (f64, f64, f64, f64),
    ) -> Result<SVector<f64, N>, IkError> {
        let r2 = target.norm_squared();
        let cos_d = (r2 - la * la - lb * lb) / (2.0 * la * lb);
        let unreachable = |residual_m: f64| IkError::Unreachable {
            x: target.x,
            y: target.y,
            residual_m,
        };
        if !(-1.0..=1.0).contains(&cos_d) {
            let r = r2.sqrt();
            return Err(unreachable(
                (r - (la + lb)).max((la - lb).abs() - r).max(0.0),
            ));
        }
        let mut best: Option<(f64, SVector<f64, N>)> = None;
        for sign in [1.0, -1.0] {
            // Relative angle between the two absolute link directions.
            let d = sign * cos_d.acos();
            let phi_a = target.y.atan2(target.x) - (lb * d.sin()).atan2(la + lb * d.cos());
            let phi_b = phi_a + d;
            let mut q = SVector::<f64, N>::zeros();
            q[0] = wrap_near(phi_a - alpha, 0.5 * (self.q_min[0] + self.q_max[0]));
            q[1] = wrap_near(phi_b - beta, 0.5 * (self.q_min[1] + self.q_max[1]));
            if !self.within_limits(&q, 1e-12) {
                continue;
            }
            let dist = (q - seed).norm();
            if best.as_ref().is_none_or(|(bd, _)| dist < *bd) {
                best = Some((dist, q));
            }
        }
        best.map(|(_, q)| q).ok_or_else(|| unreachable(0.0))
    }

    /// Damped least squares from `seed`, projected onto the limits after every step.
    fn ik_dls(
        &self,
        target: &Vector2<f64>,
        seed: &SVector<f64, N>,
        iterations: usize,
    ) -> Result<SVector<f64, N>, IkError> {
        let mut q = *seed;
        let mut qd = SVector::<f64, N>::zeros();
        self.enforce_stops(&mut q, &mut qd);
        let lambda2 = 1e-4;
        let mut err = f64::INFINITY;
        for _ in 0..iterations {
            let k = self.kinematics(&q);
            let e = target - k.ee;
            err = e.norm();
            if err < IK_TOLERANCE_M {
                return Ok(q);
            }
            let j: SMatrix<f64, 2, N> = k.jacobian;
            let a = j * j.transpose() + Matrix2::identity() * lambda2;
            let dq = j.transpose() * (spd::inverse2(&a) * e);
            q += dq;
            self.enforce_stops(&mut q, &mut qd);
        }
        if err < 1e-7 {
            Ok(q)
        } else {
            Err(IkError::Unreachable {
                x: target.x,
                y: target.y,
                residual_m: err,
            })
        }
    }
}

/// Joint-space PD position controller `tau = Kp (q_d - q) + Kd (qd_d - qd)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointPd<const N: usize> {
    /// Proportional gains, N m / rad.
    pub kp: SVector<f64, N>,
    /// Derivative gains, N m s / rad.
    pub kd: SVector<f64, N>,
}

impl<const N: usize> JointPd<N> {
    /// The PD torque.
    #[inline]
    pub fn torque(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        q_des: &SVector<f64, N>,
        qd_des: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        self.kp.component_mul(&(q_des - q)) + self.kd.component_mul(&(qd_des - qd))
    }
}

impl JointPd<2> {
    /// Default slave gains: about 15 Hz position bandwidth on the shipped slave model.
    pub fn slave_default() -> Self {
        Self {
            kp: SVector::<f64, 2>::new(400.0, 300.0),
            kd: SVector::<f64, 2>::new(8.0, 6.0),
        }
    }
}

/// Joint velocity that realises the task velocity `v` at `q`, by damped least squares.
pub fn joint_velocity_for<const N: usize>(
    robot: &PlanarRobot<N>,
    q: &SVector<f64, N>,
    v: &Vector2<f64>,
) -> SVector<f64, N> {
    let j = robot.kinematics(q).jacobian;
    let a = j * j.transpose() + Matrix2::identity() * 1e-6;
    j.transpose() * (spd::inverse2(&a) * v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;

    #[test]
    fn ik_round_trip_over_the_workspace() {
        let s = paper::slave();
        let mut n = 0;
        for a in 0..40 {
            for b in 0..40 {
                let q = SVector::<f64, 2>::new(
                    s.q_min[0] + (a as f64 + 0.5) / 40.0 * (s.q_max[0] - s.q_min[0]),
                    s.q_min[1] + (b as f64 + 0.5) / 40.0 * (s.q_max[1] - s.q_min[1]),
                );
                if !s.within_limits(&q, 0.0) {
                    continue;
                }
                let x = s.forward(&q);
                let back = s.inverse_kinematics(&x, &q).expect("reachable");
                assert!((s.forward(&back) - x).norm() < 1e-9);
                // With the seed at the original, the original branch comes back.
                assert!((back - q).norm() < 1e-7, "{q:?} -> {back:?}");
                n += 1;
            }
        }
        assert!(n > 500);
    }

    #[test]
    fn ik_rehab_and_master_dls() {
        let r = paper::rehab();
        let q = SVector::<f64, 2>::new(-0.2, 0.5);
        let x = r.forward(&q);
        let back = r
            .inverse_kinematics(&x, &SVector::<f64, 2>::new(0.0, 0.5))
            .expect("reachable");
        assert!((r.forward(&back) - x).norm() < 1e-9);
        let m = paper::master();
        let target = Vector2::new(0.5, -0.3);
        let q = m
            .inverse_kinematics(&target, &SVector::from(paper::MASTER_Q0))
            .expect("reachable");
        assert!((m.forward(&q) - target).norm() < 1e-7);
        assert!(m.within_limits(&q, 1e-12));
    }

    #[test]
    fn ik_rejects_bad_targets() {
        let s = paper::slave();
        assert!(matches!(
            s.inverse_kinematics(&Vector2::new(2.0, 0.0), &SVector::zeros()),
            Err(IkError::Unreachable { .. })
        ));
        assert!(matches!(
            s.inverse_kinematics(&Vector2::new(f64::NAN, 0.0), &SVector::zeros()),
            Err(IkError::NonFinite { .. })
        ));
    }
}
