//! The simulated operator: the paper's "internal PD controller" that sets the hand force `F_h`
//! so the master's end-effector follows a reference moving along a path at constant speed.

use control::Registration;
use control::nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::path::Path;

/// Gains and speed of the simulated operator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorGains {
    /// Stiffness of the hand on the reference, N/m.
    pub kp_n_per_m: f64,
    /// Damping on the reference velocity, N s/m.
    pub kd_ns_per_m: f64,
    /// Reference speed along the path, m/s. Paper: 0.02.
    pub speed_mps: f64,
}

impl OperatorGains {
    /// Our defaults: a compliant hand (60 N/m, 6 N s/m; about 1.5 Hz and 0.5 damping ratio on
    /// the master's ~0.6 kg apparent inertia) and the paper's 2 cm/s.
    pub const fn paper() -> Self {
        Self {
            kp_n_per_m: 60.0,
            kd_ns_per_m: 6.0,
            speed_mps: 0.02,
        }
    }

    /// Whether the gains are finite and positive.
    pub fn is_valid(&self) -> bool {
        [self.kp_n_per_m, self.kd_ns_per_m, self.speed_mps]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    }
}

impl Default for OperatorGains {
    fn default() -> Self {
        Self::paper()
    }
}

/// How the reference moves along the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Traversal {
    /// Start to end once, then stay at the end.
    Once,
    /// Back and forth forever.
    BackAndForth,
}

/// A PD "hand" following a moving reference on a task-frame path.
#[derive(Debug, Clone)]
pub struct Operator {
    /// The task-frame path.
    pub path: Path,
    /// Gains and speed.
    pub gains: OperatorGains,
    /// Master-to-task registration (the hand acts on the master, the path is in the task).
    pub registration: Registration,
    /// How the reference moves.
    pub traversal: Traversal,
}

impl Operator {
    /// Time for the reference to run the path once, s.
    pub fn lap_time(&self) -> f64 {
        self.path.length() / self.gains.speed_mps
    }

    /// Task-frame reference position and velocity at time `t`.
    pub fn reference(&self, t: f64) -> (Vector2<f64>, Vector2<f64>) {
        let len = self.path.length();
        let dist = (self.gains.speed_mps * t).max(0.0);
        match self.traversal {
            Traversal::Once => {
                let (p, tangent) = self.path.at(dist);
                let v = if dist < len {
                    tangent * self.gains.speed_mps
                } else {
                    Vector2::zeros()
                };
                (p, v)
            }
            Traversal::BackAndForth => {
                let lap = (dist / len).floor();
                let along = dist - lap * len;
                let forward = (lap as u64) % 2 == 0;
                let s = if forward { along } else { len - along };
                let (p, tangent) = self.path.at(s);
                let dir = if forward { 1.0 } else { -1.0 };
                (p, tangent * (dir * self.gains.speed_mps))
            }
        }
    }

    /// Hand force on the master at time `t`, master frame, given the master's end-effector
    /// position and velocity in the master frame.
    pub fn force(&self, t: f64, x_master: &Vector2<f64>, xd_master: &Vector2<f64>) -> Vector2<f64> {
        let (p, v) = self.reference(t);
        let p_m = self.registration.point_to_master(&p);
        let v_m = self.registration.vector_to_master(&v);
        (p_m - x_master) * self.gains.kp_n_per_m + (v_m - xd_master) * self.gains.kd_ns_per_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_moves_at_constant_speed_and_turns_back() {
        let op = Operator {
            path: Path::w_path(),
            gains: OperatorGains::paper(),
            registration: Registration::identity(),
            traversal: Traversal::BackAndForth,
        };
        let lap = op.lap_time();
        let (start, _) = op.reference(0.0);
        let (end, _) = op.reference(lap);
        assert!((start - op.path.points[0]).norm() < 1e-12);
        assert!((end - op.path.points[4]).norm() < 1e-9);
        let (back, _) = op.reference(2.0 * lap);
        assert!((back - start).norm() < 1e-9);
        let (_, v) = op.reference(0.3 * lap);
        assert!((v.norm() - 0.02).abs() < 1e-12);
        // Zero force when on the reference and moving with it.
        let (p, v) = op.reference(12.3);
        assert!(op.force(12.3, &p, &v).norm() < 1e-12);
    }
}
