//! The simulated operator: the paper's "internal PD controller" that sets the hand force `F_h`
//! so the master's end-effector follows a reference moving along a path at constant speed.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::path::Path;
use crate::registration::Registration;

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
        self.gains.hand_force(&p_m, &v_m, x_master, xd_master)
    }
}

impl OperatorGains {
    /// The operator's force law, the one both the offline studies and the stations use: the
    /// hand pulls the end-effector (`x`, `xd`) towards the reference (`x_ref`, `v_ref`), all in
    /// the master frame, N.
    #[must_use]
    pub fn hand_force(
        &self,
        x_ref: &Vector2<f64>,
        v_ref: &Vector2<f64>,
        x: &Vector2<f64>,
        xd: &Vector2<f64>,
    ) -> Vector2<f64> {
        (x_ref - x) * self.kp_n_per_m + (v_ref - xd) * self.kd_ns_per_m
    }
}

/// An operator whose clock runs only while the station lets it move: the reference waits at
/// its place during alignment, hold or fault and goes on from there (the stations' simulated
/// operator, back and forth along the path). Never allocates.
#[derive(Debug, Clone)]
pub struct PacedOperator {
    /// The operator (path, gains, traversal; its registration is not used: the station maps
    /// task-frame references into the master frame itself).
    pub operator: Operator,
    /// Time the reference has been moving, s.
    moving_time_s: f64,
    /// Distance travelled along the path (unfolded, back and forth), m.
    pub travelled_m: f64,
}

impl PacedOperator {
    /// An operator at the start of `path`, back and forth at `gains.speed_mps`.
    #[must_use]
    pub fn new(path: Path, gains: OperatorGains) -> Self {
        Self {
            operator: Operator {
                path,
                gains,
                registration: Registration::identity(),
                traversal: Traversal::BackAndForth,
            },
            moving_time_s: 0.0,
            travelled_m: 0.0,
        }
    }

    /// The path.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.operator.path
    }

    /// Reference position and velocity (task frame) now, and advances the reference by `dt`
    /// if `moving` (a still reference has zero velocity).
    pub fn reference(&mut self, moving: bool, dt: f64) -> (Vector2<f64>, Vector2<f64>) {
        let (x, v) = self.operator.reference(self.moving_time_s);
        if moving {
            self.moving_time_s += dt;
            self.travelled_m = self.moving_time_s * self.operator.gains.speed_mps;
            (x, v)
        } else {
            (x, Vector2::zeros())
        }
    }

    /// The gains, speed included (the force law is [`OperatorGains::hand_force`]).
    #[must_use]
    pub fn gains(&self) -> &OperatorGains {
        &self.operator.gains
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

    #[test]
    fn paced_reference_waits_then_goes_back_and_forth() {
        let mut op = PacedOperator::new(Path::w_path(), OperatorGains::paper());
        let len = op.path().length();
        let start = op.path().points[0];
        let end = *op.path().points.last().expect("points");
        // Not moving: the reference stays at the start with zero velocity.
        let (x0, v0) = op.reference(false, 1.0);
        assert!((x0 - start).norm() < 1e-12 && v0.norm() == 0.0);
        // Moving for one lap reaches the end, another brings it back.
        let lap = len / 0.02;
        let _ = op.reference(true, lap);
        let (x, _) = op.reference(false, 0.0);
        assert!((x - end).norm() < 1e-9);
        let _ = op.reference(true, lap);
        let (x, _) = op.reference(false, 0.0);
        assert!((x - start).norm() < 1e-9);
        assert!((op.travelled_m - 2.0 * len).abs() < 1e-9);
    }
}
