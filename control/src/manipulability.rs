//! Manipulability ellipsoids, the Yoshikawa index (22), the teleoperation manipulability index
//! (TMI, eqs. 6-7) with joint-limit-penalised Jacobians (18-19), and their analytic gradients.
//!
//! All gradients come from one identity. For a weight `W` (symmetric 2x2) and the penalised
//! Jacobian `J_p = J diag(P)`, the derivative of `tr(W J_p J_p^T)` along `q_k` is
//! `g_k = 2 tr(J_p^T W dJ_p/dq_k)`, and with `V = W J_p` that is
//!
//! `g = 2 ( -C^T (d .* s) + P' .* [V_c . J_c]_c )`, `s_j = u(phi_j) . sum_c P_c C_jc V_c`,
//!
//! because `dJ_c/dq_k = -sum_j d_j C_jk C_jc u(phi_j)`. Then
//! `d psi/dq = g(W)` with `W = dpsi/dB` (registered into the master frame) and
//! `d mu/dq = mu/2 g(M^-1)`. Finite differences are used only as a test oracle.

use nalgebra::{Matrix2, SMatrix, SVector};

use crate::kinematics::{Kinematics, Penalty, penalise};
use crate::model::PlanarRobot;
use crate::registration::Registration;
use crate::spd;

/// A velocity manipulability ellipsoid and what it was built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipsoid<const N: usize> {
    /// Kinematics at the configuration.
    pub kinematics: Kinematics<N>,
    /// Joint-limit penalty (all ones when none applies).
    pub penalty: Penalty<N>,
    /// Penalised Jacobian `J_p`, eq. (18).
    pub jacobian_p: SMatrix<f64, 2, N>,
    /// `M = J_p J_p^T` in the robot's base frame, m^2/rad^2.
    pub me: Matrix2<f64>,
}

impl<const N: usize> PlanarRobot<N> {
    /// The (penalised, when `k_p` is given) velocity manipulability ellipsoid at `q`.
    ///
    /// ```
    /// use control::model::paper;
    /// use nalgebra::SVector;
    /// let slave = paper::slave();
    /// let e = slave.ellipsoid(&SVector::from([0.0, 0.4]), None);
    /// assert!(control::spd::is_spd(&e.me));
    /// ```
    pub fn ellipsoid(&self, q: &SVector<f64, N>, k_p: Option<f64>) -> Ellipsoid<N> {
        let kinematics = self.kinematics(q);
        let penalty = self.penalty(q, k_p);
        let jacobian_p = penalise(&kinematics.jacobian, &penalty);
        let me = jacobian_p * jacobian_p.transpose();
        Ellipsoid {
            kinematics,
            penalty,
            jacobian_p,
            me,
        }
    }

    /// `g_k = d tr(W J_p J_p^T) / d q_k` for a symmetric weight `w` (see the module docs).
    pub fn weighted_me_gradient(&self, e: &Ellipsoid<N>, w: &Matrix2<f64>) -> SVector<f64, N> {
        let v = w * e.jacobian_p;
        let mut g = SVector::<f64, N>::zeros();
        for j in 0..self.n_links {
            let mut sum = nalgebra::Vector2::zeros();
            for c in 0..N {
                let cjc = self.coupling[(j, c)];
                if cjc != 0.0 {
                    sum += v.column(c) * (e.penalty.value[c] * cjc);
                }
            }
            let s = e.kinematics.cos[j] * sum.x + e.kinematics.sin[j] * sum.y;
            let ds = self.lengths[j] * s;
            for k in 0..N {
                g[k] -= self.coupling[(j, k)] * ds;
            }
        }
        for c in 0..N {
            g[c] += e.penalty.derivative[c] * v.column(c).dot(&e.kinematics.jacobian.column(c));
        }
        g * 2.0
    }

    /// Yoshikawa index `mu = sqrt(det(J_p J_p^T))`, eq. (22), and its analytic gradient.
    pub fn yoshikawa(&self, e: &Ellipsoid<N>) -> (f64, SVector<f64, N>) {
        let det = e.me.determinant();
        if det <= 0.0 {
            return (0.0, SVector::zeros());
        }
        let mu = det.sqrt();
        let g = self.weighted_me_gradient(e, &spd::inverse2(&e.me));
        (mu, g * (0.5 * mu))
    }
}

/// The teleoperation manipulability index between a master and a slave ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tmi<const N: usize> {
    /// `nu = C1 psi_t` (planar: translational part only), eq. (6).
    pub nu: f64,
    /// `d nu / d q` of the master, analytic.
    pub gradient: SVector<f64, N>,
    /// Master ellipsoid registered into the task (slave) frame: `s^2 R M R^T`.
    pub master_me_task: Matrix2<f64>,
}

/// Weight `C1` of the translational divergence in eq. (6). The paper's robots are planar, so
/// only the translational part exists and `C1` just scales `nu`.
pub const DEFAULT_C1: f64 = 1.0;

/// TMI of the master ellipsoid `master` against the slave ellipsoid `slave_me` (already in the
/// task frame), with the master registered into the task frame by `reg`. Returns `None` when
/// either ellipsoid is singular (the divergence is then infinite).
pub fn tmi<const N: usize>(
    robot: &PlanarRobot<N>,
    master: &Ellipsoid<N>,
    slave_me: &Matrix2<f64>,
    reg: &Registration,
    c1: f64,
) -> Option<Tmi<N>> {
    // s^2 R M R^T, with R computed once for both directions.
    let r = reg.rotation();
    let s2 = reg.scale * reg.scale;
    let b = r * master.me * r.transpose() * s2;
    let (det_a, det_b) = (slave_me.determinant(), b.determinant());
    if !(det_b > 0.0 && det_a > 0.0) {
        return None;
    }
    let sum = slave_me + b;
    let det_sum = sum.determinant();
    let nu = c1 * (0.25 * det_sum / (det_a * det_b).sqrt()).ln();
    // d psi / dB = (A + B)^-1 - B^-1 / 2, both by the adjugate.
    let inv_sum = Matrix2::new(sum[(1, 1)], -sum[(0, 1)], -sum[(1, 0)], sum[(0, 0)]) / det_sum;
    let inv_b = Matrix2::new(b[(1, 1)], -b[(0, 1)], -b[(1, 0)], b[(0, 0)]) / det_b;
    let w_task = inv_sum - inv_b * 0.5;
    let w_master = r.transpose() * w_task * r * (s2 * c1);
    let gradient = robot.weighted_me_gradient(master, &w_master);
    Some(Tmi {
        nu,
        gradient,
        master_me_task: b,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;

    fn random_q<const N: usize>(r: &PlanarRobot<N>, s: &mut u64, margin: f64) -> SVector<f64, N> {
        let mut q = SVector::<f64, N>::zeros();
        for i in 0..N {
            *s ^= *s << 13;
            *s ^= *s >> 7;
            *s ^= *s << 17;
            let u = (*s >> 11) as f64 / (1u64 << 53) as f64;
            let lo = r.q_min[i] + margin;
            let hi = r.q_max[i] - margin;
            q[i] = lo + u * (hi - lo);
        }
        q
    }

    fn rel_err(a: f64, b: f64) -> f64 {
        (a - b).abs() / a.abs().max(b.abs()).max(1e-3)
    }

    /// Central differences of `f` at `q`, step `h`.
    fn fd<const N: usize>(
        q: &SVector<f64, N>,
        h: f64,
        f: impl Fn(&SVector<f64, N>) -> f64,
    ) -> SVector<f64, N> {
        let mut g = SVector::<f64, N>::zeros();
        for i in 0..N {
            let mut qp = *q;
            let mut qm = *q;
            qp[i] += h;
            qm[i] -= h;
            g[i] = (f(&qp) - f(&qm)) / (2.0 * h);
        }
        g
    }

    #[test]
    fn tmi_gradient_matches_central_differences() {
        let m = paper::master();
        let s = paper::slave();
        let reg = Registration::new(0.35, 1.3, [0.01, -0.02]);
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut worst = 0.0f64;
        for _ in 0..500 {
            let q = random_q(&m, &mut seed, 0.02);
            let theta = random_q(&s, &mut seed, 0.02);
            for kp in [None, Some(20.0), Some(5.0)] {
                let slave_me = s.ellipsoid(&theta, kp).me;
                let e = m.ellipsoid(&q, kp);
                let Some(t) = tmi(&m, &e, &slave_me, &reg, 1.0) else {
                    continue;
                };
                let num = fd(&q, 1e-6, |q| {
                    tmi(&m, &m.ellipsoid(q, kp), &slave_me, &reg, 1.0).map_or(f64::NAN, |t| t.nu)
                });
                for i in 0..4 {
                    let err = rel_err(t.gradient[i], num[i]);
                    worst = worst.max(err);
                    assert!(
                        err < 1e-6,
                        "q={q:?} kp={kp:?} i={i}: analytic {} fd {}",
                        t.gradient[i],
                        num[i]
                    );
                }
            }
        }
        assert!(worst < 1e-6);
    }

    #[test]
    fn yoshikawa_gradient_matches_central_differences() {
        for kp in [None, Some(20.0)] {
            let m = paper::master();
            let mut seed = 0x1234_5678_9ABC_DEF1u64;
            for _ in 0..500 {
                let q = random_q(&m, &mut seed, 0.02);
                let (_, g) = m.yoshikawa(&m.ellipsoid(&q, kp));
                let num = fd(&q, 1e-6, |q| m.yoshikawa(&m.ellipsoid(q, kp)).0);
                for i in 0..4 {
                    assert!(
                        rel_err(g[i], num[i]) < 1e-6,
                        "q={q:?} i={i}: {} vs {}",
                        g[i],
                        num[i]
                    );
                }
            }
            // The 2-DoF robots too.
            let r = paper::rehab();
            for _ in 0..200 {
                let q = random_q(&r, &mut seed, 0.02);
                let (_, g) = r.yoshikawa(&r.ellipsoid(&q, kp));
                let num = fd(&q, 1e-6, |q| r.yoshikawa(&r.ellipsoid(q, kp)).0);
                for i in 0..2 {
                    assert!(rel_err(g[i], num[i]) < 1e-6);
                }
            }
        }
    }

    #[test]
    fn tmi_is_zero_for_identical_ellipsoids() {
        let m = paper::master();
        let q = SVector::from(paper::MASTER_Q0);
        let e = m.ellipsoid(&q, Some(20.0));
        let t = tmi(&m, &e, &e.me, &Registration::identity(), 1.0).expect("regular");
        assert!(t.nu.abs() < 1e-14);
        assert!(t.gradient.norm() < 1e-12);
    }

    #[test]
    fn penalty_shrinks_the_ellipsoid_near_a_limit() {
        let m = paper::master();
        let mut q = SVector::from(paper::MASTER_Q0);
        let free = m.ellipsoid(&q, None);
        q[3] = m.q_min[3] + 1e-3;
        let pen = m.ellipsoid(&q, Some(20.0));
        assert!(pen.penalty.value[3] < 0.02, "{}", pen.penalty.value[3]);
        assert!(spd::ellipse_area(&pen.me) < spd::ellipse_area(&free.me) * 1.0001);
    }
}
