//! Forward kinematics, Jacobians and the joint-limit penalty (paper eqs. 18-20).

use nalgebra::{SMatrix, SVector, Vector2};

use crate::model::{MAX_LINKS, PlanarRobot};

/// Everything the kinematics gives at one configuration, computed once and reused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics<const N: usize> {
    /// End-effector position, m.
    pub ee: Vector2<f64>,
    /// Jacobian `dx/dq`, m/rad.
    pub jacobian: SMatrix<f64, 2, N>,
    /// `cos(phi_j)` per link.
    pub cos: [f64; MAX_LINKS],
    /// `sin(phi_j)` per link.
    pub sin: [f64; MAX_LINKS],
}

impl<const N: usize> PlanarRobot<N> {
    /// Kinematics at `q`: end-effector position, Jacobian and the link angle sines and cosines.
    ///
    /// ```
    /// use control::model::paper;
    /// use nalgebra::SVector;
    /// let master = paper::master();
    /// let k = master.kinematics(&SVector::from(paper::MASTER_Q0));
    /// // The paper's Fig. 5 start point, (0.48, -0.35) m.
    /// assert!((k.ee.x - 0.48).abs() < 2e-3 && (k.ee.y + 0.35).abs() < 2e-3);
    /// ```
    pub fn kinematics(&self, q: &SVector<f64, N>) -> Kinematics<N> {
        let mut cos = [0.0; MAX_LINKS];
        let mut sin = [0.0; MAX_LINKS];
        let mut ee = Vector2::zeros();
        let mut jacobian = SMatrix::<f64, 2, N>::zeros();
        for j in 0..self.n_links {
            let (s, c) = self.link_angle(q, j).sin_cos();
            cos[j] = c;
            sin[j] = s;
            let d = self.lengths[j];
            ee.x += d * c;
            ee.y += d * s;
            for i in 0..N {
                let cji = self.coupling[(j, i)];
                if cji != 0.0 {
                    jacobian[(0, i)] -= d * s * cji;
                    jacobian[(1, i)] += d * c * cji;
                }
            }
        }
        Kinematics {
            ee,
            jacobian,
            cos,
            sin,
        }
    }

    /// End-effector position at `q`, m.
    pub fn forward(&self, q: &SVector<f64, N>) -> Vector2<f64> {
        self.kinematics(q).ee
    }

    /// `Jdot qd`, the velocity-product term of the end-effector acceleration, m/s^2.
    pub fn jdot_qdot(&self, k: &Kinematics<N>, qd: &SVector<f64, N>) -> Vector2<f64> {
        let mut a = Vector2::zeros();
        for j in 0..self.n_links {
            let w = self.coupling.row(j).transpose().dot(qd);
            let f = self.lengths[j] * w * w;
            a.x -= f * k.cos[j];
            a.y -= f * k.sin[j];
        }
        a
    }
}

/// The joint-limit penalty of eq. (19) and its derivative, per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Penalty<const N: usize> {
    /// `P_c`, in [0, 1): zero at a limit, close to one mid-range.
    pub value: SVector<f64, N>,
    /// `dP_c / dq_c`.
    pub derivative: SVector<f64, N>,
}

impl<const N: usize> Penalty<N> {
    /// No penalty: `P = 1`, `P' = 0`.
    pub fn none() -> Self {
        Self {
            value: SVector::repeat(1.0),
            derivative: SVector::zeros(),
        }
    }
}

impl<const N: usize> PlanarRobot<N> {
    /// Eq. (19): `P_c = 1 - exp(-k_p (q_c - q_min)(q_max - q_c) / (q_max - q_min)^2)`.
    /// `None` gives no penalty. Outside the limits the penalty is clamped to zero.
    ///
    /// ```
    /// use control::model::paper;
    /// use nalgebra::SVector;
    /// let m = paper::master();
    /// let mid = (m.q_min + m.q_max) / 2.0;
    /// let p = m.penalty(&mid, Some(20.0));
    /// assert!((p.value[0] - (1.0 - (-5.0f64).exp())).abs() < 1e-12);
    /// // With k_p = 50, P > 0.98 over the central 80 % of the range.
    /// let at_10pct = m.q_min + (m.q_max - m.q_min) * 0.1;
    /// assert!(m.penalty(&at_10pct, Some(50.0)).value[0] > 0.98);
    /// assert_eq!(m.penalty(&m.q_min, Some(20.0)).value[0], 0.0);
    /// ```
    pub fn penalty(&self, q: &SVector<f64, N>, k_p: Option<f64>) -> Penalty<N> {
        let Some(k_p) = k_p else {
            return Penalty::none();
        };
        let mut value = SVector::zeros();
        let mut derivative = SVector::zeros();
        for c in 0..N {
            let lo = self.q_min[c];
            let hi = self.q_max[c];
            let range2 = (hi - lo) * (hi - lo);
            let g = (q[c] - lo) * (hi - q[c]) / range2;
            if g <= 0.0 {
                continue;
            }
            let e = (-k_p * g).exp();
            value[c] = 1.0 - e;
            derivative[c] = e * k_p * (hi + lo - 2.0 * q[c]) / range2;
        }
        Penalty { value, derivative }
    }
}

/// Eq. (18): scale column `c` of `j` by `P_c`.
#[inline]
pub fn penalise<const N: usize>(j: &SMatrix<f64, 2, N>, p: &Penalty<N>) -> SMatrix<f64, 2, N> {
    let mut jp = *j;
    for c in 0..N {
        jp[(0, c)] *= p.value[c];
        jp[(1, c)] *= p.value[c];
    }
    jp
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;

    fn configs() -> Vec<SVector<f64, 4>> {
        // Deterministic pseudo-random configurations across the joint ranges.
        let m = paper::master();
        let mut out = Vec::new();
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..200 {
            let mut q = SVector::<f64, 4>::zeros();
            for i in 0..4 {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let u = (s >> 11) as f64 / (1u64 << 53) as f64;
                q[i] = m.q_min[i] + u * (m.q_max[i] - m.q_min[i]);
            }
            out.push(q);
        }
        out
    }

    #[test]
    fn master_forward_kinematics_matches_the_issue_formula() {
        let m = paper::master();
        let d = [0.254, 0.1405, 0.21, 0.181];
        for q in configs() {
            let (q1, q2, q3, q4) = (q[0], q[1], q[2], q[3]);
            let x =
                d[0] * q1.cos() + d[1] * q2.sin() + d[2] * (q2 + q3).cos() + d[3] * (q2 + q4).sin();
            let y =
                d[0] * q1.sin() - d[1] * q2.cos() + d[2] * (q2 + q3).sin() - d[3] * (q2 + q4).cos();
            let ee = m.forward(&q);
            assert!((ee.x - x).abs() < 1e-14 && (ee.y - y).abs() < 1e-14);
        }
    }

    #[test]
    fn master_jacobian_is_eq_20a() {
        let m = paper::master();
        let d = [0.254, 0.1405, 0.21, 0.181];
        for q in configs() {
            let (q1, q2, q3, q4) = (q[0], q[1], q[2], q[3]);
            let (s23, c23) = (q2 + q3).sin_cos();
            let (s24, c24) = (q2 + q4).sin_cos();
            let expect = SMatrix::<f64, 2, 4>::new(
                -d[0] * q1.sin(),
                d[1] * q2.cos() - d[2] * s23 + d[3] * c24,
                -d[2] * s23,
                d[3] * c24,
                d[0] * q1.cos(),
                d[1] * q2.sin() + d[2] * c23 + d[3] * s24,
                d[2] * c23,
                d[3] * s24,
            );
            assert!((m.kinematics(&q).jacobian - expect).norm() < 1e-14);
        }
    }

    #[test]
    fn slave_jacobian_is_eq_20b() {
        let s = paper::slave();
        for k in 0..50 {
            let q = SVector::<f64, 2>::new(-1.0 + 0.04 * k as f64, 0.1 + 0.05 * k as f64);
            let (l1, l2) = (0.34, 0.375);
            let expect = SMatrix::<f64, 2, 2>::new(
                -l1 * q[0].sin(),
                l2 * q[1].cos(),
                l1 * q[0].cos(),
                l2 * q[1].sin(),
            );
            assert!((s.kinematics(&q).jacobian - expect).norm() < 1e-14);
        }
    }

    #[test]
    fn jacobian_matches_finite_differences_of_fk() {
        let m = paper::master();
        let h = 1e-6;
        for q in configs() {
            let j = m.kinematics(&q).jacobian;
            for i in 0..4 {
                let mut qp = q;
                let mut qm = q;
                qp[i] += h;
                qm[i] -= h;
                let fd = (m.forward(&qp) - m.forward(&qm)) / (2.0 * h);
                assert!((fd - j.column(i)).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn jdot_qdot_matches_finite_differences() {
        let m = paper::master();
        let h = 1e-6;
        let qd = SVector::<f64, 4>::new(0.3, -0.7, 1.1, 0.4);
        for q in configs().into_iter().take(50) {
            let k = m.kinematics(&q);
            let jp = m.kinematics(&(q + qd * h)).jacobian;
            let jm = m.kinematics(&(q - qd * h)).jacobian;
            let fd = (jp - jm) / (2.0 * h) * qd;
            assert!((fd - m.jdot_qdot(&k, &qd)).norm() < 1e-8);
        }
    }

    #[test]
    fn rehab_is_the_master_with_q3_q4_locked() {
        let m = paper::master();
        let r = paper::rehab();
        for q in configs() {
            let q2 = SVector::<f64, 2>::new(q[0], q[1]);
            let q4 = SVector::<f64, 4>::new(q[0], q[1], 0.0, 0.0);
            assert!((m.forward(&q4) - r.forward(&q2)).norm() < 1e-14);
            let j4 = m.kinematics(&q4).jacobian;
            let j2 = r.kinematics(&q2).jacobian;
            assert!((j4.fixed_columns::<2>(0) - j2).norm() < 1e-14);
        }
    }
}
