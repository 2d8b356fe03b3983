//! Master-to-task registration: `x_task = s R x_master + offset`.
//!
//! The teleoperation task lives in the slave (task) frame. The master's positions, velocities
//! and manipulability ellipsoid are mapped into it with a rotation `R`, a motion scale `s` and
//! an offset; ellipsoids transform as `s^2 R M R^T`.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// A planar similarity transform from the master frame to the task frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Registration {
    /// Rotation of the master frame in the task frame, rad.
    pub rotation_rad: f64,
    /// Motion scale (task metres per master metre).
    pub scale: f64,
    /// Task-frame position of the master frame's origin, m.
    pub offset_m: [f64; 2],
}

impl Default for Registration {
    fn default() -> Self {
        Self::identity()
    }
}

impl Registration {
    /// Identity: the paper's setting (both robots reach (0.48, -0.35) m in their own frames).
    pub const fn identity() -> Self {
        Self {
            rotation_rad: 0.0,
            scale: 1.0,
            offset_m: [0.0, 0.0],
        }
    }

    /// A registration from rotation, scale and offset.
    pub const fn new(rotation_rad: f64, scale: f64, offset_m: [f64; 2]) -> Self {
        Self {
            rotation_rad,
            scale,
            offset_m,
        }
    }

    /// Whether every field is finite and the scale positive.
    pub fn is_valid(&self) -> bool {
        self.rotation_rad.is_finite()
            && self.scale.is_finite()
            && self.scale > 0.0
            && self.offset_m.iter().all(|v| v.is_finite())
    }

    /// The rotation matrix `R`.
    #[inline]
    pub fn rotation(&self) -> Matrix2<f64> {
        let (s, c) = self.rotation_rad.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// Master-frame point to task frame.
    #[inline]
    pub fn point_to_task(&self, x: &Vector2<f64>) -> Vector2<f64> {
        self.rotation() * x * self.scale + Vector2::from(self.offset_m)
    }

    /// Task-frame point to master frame.
    #[inline]
    pub fn point_to_master(&self, x: &Vector2<f64>) -> Vector2<f64> {
        self.rotation().transpose() * (x - Vector2::from(self.offset_m)) / self.scale
    }

    /// Master-frame velocity (or displacement) to task frame.
    #[inline]
    pub fn vector_to_task(&self, v: &Vector2<f64>) -> Vector2<f64> {
        self.rotation() * v * self.scale
    }

    /// Task-frame velocity (or displacement) to master frame.
    #[inline]
    pub fn vector_to_master(&self, v: &Vector2<f64>) -> Vector2<f64> {
        self.rotation().transpose() * v / self.scale
    }

    /// Master-frame ellipsoid to task frame: `s^2 R M R^T`.
    #[inline]
    pub fn me_to_task(&self, m: &Matrix2<f64>) -> Matrix2<f64> {
        let r = self.rotation();
        r * m * r.transpose() * (self.scale * self.scale)
    }

    /// Pull a task-frame gradient weight back to the master frame: `s^2 R^T W R`, so that
    /// `tr(W d(s^2 R M R^T)) = tr((s^2 R^T W R) dM)`.
    #[inline]
    pub fn weight_to_master(&self, w: &Matrix2<f64>) -> Matrix2<f64> {
        let r = self.rotation();
        r.transpose() * w * r * (self.scale * self.scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_round_trip() {
        let reg = Registration::new(0.7, 1.8, [0.1, -0.3]);
        let x = Vector2::new(0.4, -0.2);
        assert!((reg.point_to_master(&reg.point_to_task(&x)) - x).norm() < 1e-15);
        let v = Vector2::new(-0.02, 0.05);
        assert!((reg.vector_to_master(&reg.vector_to_task(&v)) - v).norm() < 1e-15);
    }

    #[test]
    fn ellipsoid_maps_like_velocities() {
        // The ellipse of M is {J qd : |qd| <= 1}; mapping velocities by sR maps it to s^2 R M R^T.
        let reg = Registration::new(-0.4, 0.5, [0.0, 0.0]);
        let j = Matrix2::new(0.3, -0.1, 0.2, 0.25);
        let m = j * j.transpose();
        let jt = reg.rotation() * j * reg.scale;
        assert!((reg.me_to_task(&m) - jt * jt.transpose()).norm() < 1e-15);
    }

    #[test]
    fn validity() {
        assert!(Registration::identity().is_valid());
        assert!(!Registration::new(0.0, 0.0, [0.0, 0.0]).is_valid());
        assert!(!Registration::new(f64::NAN, 1.0, [0.0, 0.0]).is_valid());
    }
}
