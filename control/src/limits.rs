//! Hard joint stops: joint limits and structural (linear) constraints that a physical robot
//! cannot cross.
//!
//! A simulated plant calls [`PlanarRobot::enforce_stops`] after every integration step: a
//! configuration past a bound is projected back onto it and the velocity component pointing
//! further out is removed (a perfectly inelastic stop). The call reports whether a stop engaged,
//! which the simulator counts as a limit event.

use nalgebra::SVector;

use crate::model::PlanarRobot;

impl<const N: usize> PlanarRobot<N> {
    /// Project `q` back inside every joint limit and structural constraint and remove the
    /// outward velocity at any bound it touches. Returns `true` if a stop engaged.
    pub fn enforce_stops(&self, q: &mut SVector<f64, N>, qd: &mut SVector<f64, N>) -> bool {
        let mut engaged = false;
        // Alternating projections onto the convex feasible set; a few rounds are plenty for
        // the handful of constraints a planar robot has.
        for _ in 0..16 {
            let mut changed = false;
            for i in 0..N {
                if q[i] < self.q_min[i] {
                    q[i] = self.q_min[i];
                    qd[i] = qd[i].max(0.0);
                    changed = true;
                } else if q[i] > self.q_max[i] {
                    q[i] = self.q_max[i];
                    qd[i] = qd[i].min(0.0);
                    changed = true;
                }
            }
            for c in self.constraints() {
                let v = c.value(q);
                let a2 = c.a.norm_squared();
                if a2 == 0.0 {
                    continue;
                }
                let bound = if v < c.lo {
                    c.lo
                } else if v > c.hi {
                    c.hi
                } else {
                    continue;
                };
                *q -= c.a * ((v - bound) / a2);
                let rate = c.a.dot(qd);
                let outward = if bound == c.lo {
                    rate < 0.0
                } else {
                    rate > 0.0
                };
                if outward {
                    *qd -= c.a * (rate / a2);
                }
                changed = true;
            }
            if !changed {
                break;
            }
            engaged = true;
        }
        engaged
    }

    /// Clamp joint velocities to the model's velocity limits. Returns `true` if any was clamped.
    pub fn clamp_velocity(&self, qd: &mut SVector<f64, N>) -> bool {
        let mut clamped = false;
        for i in 0..N {
            let m = self.qd_max[i];
            if qd[i].abs() > m {
                qd[i] = qd[i].clamp(-m, m);
                clamped = true;
            }
        }
        clamped
    }
}

#[cfg(test)]
mod tests {
    use crate::model::paper;
    use nalgebra::SVector;

    #[test]
    fn stops_project_inside_and_kill_outward_velocity() {
        let m = paper::master();
        // q1 - q2 + 90deg = 20deg < 35deg, and q4 past its upper limit.
        let mut q = SVector::<f64, 4>::new(-0.5, 0.72, 0.3, 1.6);
        let mut qd = SVector::<f64, 4>::new(-1.0, 1.0, 0.0, 2.0);
        assert!(m.enforce_stops(&mut q, &mut qd));
        assert!(
            m.within_limits(&q, 1e-12),
            "{:?}",
            m.describe_violation(&q, 1e-12)
        );
        assert!(qd[3] <= 0.0);
        let c = m.constraints()[0];
        assert!(c.a.dot(&qd) >= -1e-12);
        // Inside: untouched.
        let mut q2 = SVector::from(paper::MASTER_Q0);
        let mut qd2 = SVector::<f64, 4>::new(0.1, 0.2, 0.3, 0.4);
        assert!(!m.enforce_stops(&mut q2, &mut qd2));
        assert_eq!(q2, SVector::from(paper::MASTER_Q0));
    }
}
