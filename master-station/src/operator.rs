//! The station's simulated operator: the `sim` crate's PD hand on a reference moving back and
//! forth along a task-frame path at constant speed, with a clock that only runs while the
//! station lets the operator move (so the reference waits during alignment and hold).

use control::Registration;
use control::nalgebra::Vector2;
pub use sim::Path;
use sim::{OperatorGains, Traversal};

/// The operator: reference progress along the path and the hand's PD.
#[derive(Debug, Clone)]
pub struct Operator {
    inner: sim::Operator,
    /// Time the reference has been moving, s.
    moving_time_s: f64,
    /// Distance travelled along the path (unfolded, back and forth), m.
    pub travelled_m: f64,
}

impl Operator {
    /// An operator at the start of `path`.
    #[must_use]
    pub fn new(path: Path, kp: f64, kd: f64, speed: f64) -> Self {
        Self {
            inner: sim::Operator {
                path,
                gains: OperatorGains {
                    kp_n_per_m: kp,
                    kd_ns_per_m: kd,
                    speed_mps: speed,
                },
                // The station maps task-frame references into the master frame itself.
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
        &self.inner.path
    }

    /// Reference position and velocity (task frame) now, and advances the reference by `dt`
    /// if `moving` (a still reference has zero velocity).
    pub fn reference(&mut self, moving: bool, dt: f64) -> (Vector2<f64>, Vector2<f64>) {
        let (x, v) = self.inner.reference(self.moving_time_s);
        if moving {
            self.moving_time_s += dt;
            self.travelled_m = self.moving_time_s * self.inner.gains.speed_mps;
            (x, v)
        } else {
            (x, Vector2::zeros())
        }
    }

    /// The hand force on the master (all arguments in the master frame).
    #[must_use]
    pub fn force(
        &self,
        x_ref: &Vector2<f64>,
        v_ref: &Vector2<f64>,
        x: &Vector2<f64>,
        xd: &Vector2<f64>,
    ) -> Vector2<f64> {
        let g = &self.inner.gains;
        (x_ref - x) * g.kp_n_per_m + (v_ref - xd) * g.kd_ns_per_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_waits_then_goes_back_and_forth() {
        let mut op = Operator::new(Path::w_path(), 60.0, 6.0, 0.02);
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
