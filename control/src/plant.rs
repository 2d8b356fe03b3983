//! Simulated robot plants: rigid-body dynamics integrated with classical Runge-Kutta (RK4),
//! hard joint stops and velocity limits. Pure: state in, state out, `dt` passed in.

use nalgebra::{SVector, Vector2};

use crate::model::PlanarRobot;

/// Joint state of a robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState<const N: usize> {
    /// Positions, rad.
    pub q: SVector<f64, N>,
    /// Rates, rad/s.
    pub qd: SVector<f64, N>,
}

/// What happened during a plant step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepEvents {
    /// A joint stop or structural constraint engaged.
    pub stop_engaged: bool,
    /// A joint velocity limit clamped the rates.
    pub velocity_clamped: bool,
}

/// Why a plant step failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// The inertia matrix is not positive definite.
    #[error("the plant's inertia matrix is not positive definite")]
    SingularInertia,
    /// An input or the resulting state is not finite.
    #[error("non-finite plant input or state")]
    NonFinite,
}

/// One RK4 step of `d/dt (q, qd) = (qd, f(t, q, qd))`, then the hard stops and velocity limits.
/// `accel` gives the joint accelerations at a time offset within the step and a state; it may
/// evaluate a controller (continuous-time simulation) or hold a torque (zero-order hold).
pub fn rk4_step<const N: usize, F>(
    robot: &PlanarRobot<N>,
    state: &JointState<N>,
    dt: f64,
    mut accel: F,
) -> Result<(JointState<N>, StepEvents), PlantError>
where
    F: FnMut(f64, &SVector<f64, N>, &SVector<f64, N>) -> Option<SVector<f64, N>>,
{
    let (q, v) = (state.q, state.qd);
    let k1v = accel(0.0, &q, &v).ok_or(PlantError::SingularInertia)?;
    let k1q = v;
    let q2 = q + k1q * (0.5 * dt);
    let v2 = v + k1v * (0.5 * dt);
    let k2v = accel(0.5 * dt, &q2, &v2).ok_or(PlantError::SingularInertia)?;
    let q3 = q + v2 * (0.5 * dt);
    let v3 = v + k2v * (0.5 * dt);
    let k3v = accel(0.5 * dt, &q3, &v3).ok_or(PlantError::SingularInertia)?;
    let q4 = q + v3 * dt;
    let v4 = v + k3v * dt;
    let k4v = accel(dt, &q4, &v4).ok_or(PlantError::SingularInertia)?;
    let mut q_next = q + (k1q + v2 * 2.0 + v3 * 2.0 + v4) * (dt / 6.0);
    let mut v_next = v + (k1v + k2v * 2.0 + k3v * 2.0 + k4v) * (dt / 6.0);
    if !(q_next.iter().all(|x| x.is_finite()) && v_next.iter().all(|x| x.is_finite())) {
        return Err(PlantError::NonFinite);
    }
    let velocity_clamped = robot.clamp_velocity(&mut v_next);
    let stop_engaged = robot.enforce_stops(&mut q_next, &mut v_next);
    Ok((
        JointState {
            q: q_next,
            qd: v_next,
        },
        StepEvents {
            stop_engaged,
            velocity_clamped,
        },
    ))
}

/// A simulated robot driven by joint torques (zero-order hold over a control period) and an
/// end-effector force, integrated in `substeps` RK4 steps per call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TorquePlant<const N: usize> {
    /// The robot model.
    pub robot: PlanarRobot<N>,
    /// Current state.
    pub state: JointState<N>,
    /// RK4 steps per `step` call.
    pub substeps: usize,
}

impl<const N: usize> TorquePlant<N> {
    /// A plant at rest at `q`.
    pub fn new(robot: PlanarRobot<N>, q: SVector<f64, N>, substeps: usize) -> Self {
        Self {
            robot,
            state: JointState {
                q,
                qd: SVector::zeros(),
            },
            substeps: substeps.max(1),
        }
    }

    /// Advance by `dt` under constant `tau` and end-effector force `f_ee`.
    pub fn step(
        &mut self,
        tau: &SVector<f64, N>,
        f_ee: &Vector2<f64>,
        dt: f64,
    ) -> Result<StepEvents, PlantError> {
        if !(tau.iter().all(|x| x.is_finite())
            && f_ee.iter().all(|x| x.is_finite())
            && dt.is_finite())
        {
            return Err(PlantError::NonFinite);
        }
        let h = dt / self.substeps as f64;
        let mut events = StepEvents::default();
        for _ in 0..self.substeps {
            let robot = self.robot;
            let (next, ev) = rk4_step(&self.robot, &self.state, h, |_, q, qd| {
                robot.forward_dynamics(q, qd, tau, f_ee)
            })?;
            self.state = next;
            events.stop_engaged |= ev.stop_engaged;
            events.velocity_clamped |= ev.velocity_clamped;
        }
        Ok(events)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;

    #[test]
    fn free_robot_with_friction_loses_energy_and_comes_to_rest() {
        let r = paper::master();
        let mut p = TorquePlant::new(r, SVector::from(paper::MASTER_Q0), 1);
        p.state.qd = SVector::<f64, 4>::new(0.2, -0.1, 0.3, 0.2);
        let e0 = r.kinetic_energy(&r.kinematics(&p.state.q), &p.state.qd);
        let mut last = e0;
        for _ in 0..20_000 {
            p.step(&SVector::zeros(), &Vector2::zeros(), 1e-3)
                .expect("step");
            let e = r.kinetic_energy(&r.kinematics(&p.state.q), &p.state.qd);
            // Friction only dissipates (stops can only remove energy too).
            assert!(e <= last * (1.0 + 1e-9) + 1e-15);
            last = e;
        }
        assert!(last < e0 * 1e-2, "{last} vs {e0}");
        assert!(r.within_limits(&p.state.q, 1e-12));
    }
}
