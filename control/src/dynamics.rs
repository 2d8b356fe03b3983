//! Rigid-body dynamics of planar robots in a horizontal plane (no gravity), eq. (8):
//! `M(q) qdd + h(q, qd) + Gamma qd = tau + J^T F_h`.
//!
//! With link angles `phi = offset + C q` and body COMs `p_k = sum_j b_kj u(phi_j)`, the kinetic
//! energy is `1/2 phid^T (G .* cos(phi_i - phi_j)) phid + 1/2 qd^T (sum_k I_k a_k a_k^T) qd` with
//! `G_ij = sum_k m_k b_ki b_kj`. Hence `M(q) = C^T (G .* cos(phi_i - phi_j)) C + sum_k I_k a_k a_k^T`
//! and the Coriolis/centrifugal torque is `h = C^T h_phi` with
//! `h_phi,i = sum_j G_ij sin(phi_i - phi_j) phid_j^2`. The factorisation
//! `C_phi,ij = G_ij sin(phi_i - phi_j) phid_j` makes `Mdot - 2 C` skew-symmetric.

use nalgebra::{SMatrix, SVector};

use crate::kinematics::Kinematics;
use crate::model::{MAX_LINKS, PlanarRobot};

impl<const N: usize> PlanarRobot<N> {
    /// Joint-space inertia matrix `M(q)`, kg m^2. Needs the kinematics at the same `q`.
    pub fn mass_matrix(&self, k: &Kinematics<N>) -> SMatrix<f64, N, N> {
        let n = self.n_links;
        // M_phi C, computed column by column of C.
        let mut m = self.rotational_inertia;
        let mut mphi = [[0.0; MAX_LINKS]; MAX_LINKS];
        for i in 0..n {
            for j in i..n {
                let g = self.mass_coupling[(i, j)];
                let v = if g == 0.0 {
                    0.0
                } else {
                    g * (k.cos[i] * k.cos[j] + k.sin[i] * k.sin[j])
                };
                mphi[i][j] = v;
                mphi[j][i] = v;
            }
        }
        for a in 0..N {
            for b in a..N {
                let mut s = 0.0;
                for i in 0..n {
                    let cia = self.coupling[(i, a)];
                    if cia == 0.0 {
                        continue;
                    }
                    for j in 0..n {
                        s += cia * mphi[i][j] * self.coupling[(j, b)];
                    }
                }
                m[(a, b)] += s;
                if a != b {
                    m[(b, a)] += s;
                }
            }
        }
        m
    }

    /// Coriolis and centrifugal torque `h(q, qd) = C(q, qd) qd`, N m.
    pub fn coriolis(&self, k: &Kinematics<N>, qd: &SVector<f64, N>) -> SVector<f64, N> {
        let n = self.n_links;
        let mut w2 = [0.0; MAX_LINKS];
        for j in 0..n {
            let w = self.coupling.row(j).transpose().dot(qd);
            w2[j] = w * w;
        }
        let mut h = SVector::<f64, N>::zeros();
        for i in 0..n {
            let mut hi = 0.0;
            for j in 0..n {
                let g = self.mass_coupling[(i, j)];
                if g != 0.0 && i != j {
                    hi += g * (k.sin[i] * k.cos[j] - k.cos[i] * k.sin[j]) * w2[j];
                }
            }
            for a in 0..N {
                h[a] += self.coupling[(i, a)] * hi;
            }
        }
        h
    }

    /// Viscous joint friction torque `Gamma qd`, N m.
    #[inline]
    pub fn friction_torque(&self, qd: &SVector<f64, N>) -> SVector<f64, N> {
        self.friction.component_mul(qd)
    }

    /// Kinetic energy `1/2 qd^T M qd`, J.
    pub fn kinetic_energy(&self, k: &Kinematics<N>, qd: &SVector<f64, N>) -> f64 {
        0.5 * qd.dot(&(self.mass_matrix(k) * qd))
    }

    /// Forward dynamics: joint accelerations under joint torque `tau` and an end-effector force
    /// `f_ee` (the operator's hand), with the model's viscous friction. `None` when the inertia
    /// matrix is not positive definite (a kinematic-only model).
    pub fn forward_dynamics(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        tau: &SVector<f64, N>,
        f_ee: &nalgebra::Vector2<f64>,
    ) -> Option<SVector<f64, N>> {
        let k = self.kinematics(q);
        let m = self.mass_matrix(&k);
        let rhs =
            tau + k.jacobian.transpose() * f_ee - self.coriolis(&k, qd) - self.friction_torque(qd);
        m.cholesky().map(|c| c.solve(&rhs))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::paper;
    use nalgebra::Vector2;

    fn kinetic(r: &PlanarRobot<4>, q: &SVector<f64, 4>, qd: &SVector<f64, 4>) -> f64 {
        // Direct sum over bodies: 1/2 m |v_com|^2 + 1/2 I w^2, by finite differences of the COM.
        let h = 1e-7;
        let mut t = 0.0;
        for b in &r.bodies[..r.n_bodies] {
            let com = |q: &SVector<f64, 4>| {
                let mut p = Vector2::zeros();
                for j in 0..r.n_links {
                    let a = r.link_angle(q, j);
                    p += Vector2::new(a.cos(), a.sin()) * b.com[j];
                }
                p
            };
            let v = (com(&(q + qd * h)) - com(&(q - qd * h))) / (2.0 * h);
            let w = b.angle_coupling.dot(qd);
            t += 0.5 * b.mass * v.norm_squared() + 0.5 * b.inertia * w * w;
        }
        t
    }

    #[test]
    fn mass_matrix_gives_the_bodies_kinetic_energy() {
        let r = paper::master();
        let q = SVector::from(paper::MASTER_Q0);
        let qd = SVector::<f64, 4>::new(0.4, -0.3, 0.8, -1.2);
        let k = r.kinematics(&q);
        let t = r.kinetic_energy(&k, &qd);
        let direct = kinetic(&r, &q, &qd);
        assert!((t - direct).abs() < 1e-6 * t, "{t} vs {direct}");
        let m = r.mass_matrix(&k);
        assert!((m - m.transpose()).norm() < 1e-15);
        assert!(m.cholesky().is_some());
    }

    #[test]
    fn coriolis_is_the_lagrangian_velocity_term() {
        // h_a = sum_b (dM_ab/dt) qd_b - 1/2 qd^T dM/dq_a qd, by finite differences of M.
        let r = paper::master();
        let q = SVector::<f64, 4>::new(0.2, 0.9, -0.3, 0.5);
        let qd = SVector::<f64, 4>::new(0.4, -0.3, 0.8, -1.2);
        let hh = 1e-6;
        let mq = |q: &SVector<f64, 4>| r.mass_matrix(&r.kinematics(q));
        let mdot = (mq(&(q + qd * hh)) - mq(&(q - qd * hh))) / (2.0 * hh);
        let mut expect = mdot * qd;
        for a in 0..4 {
            let mut e = SVector::<f64, 4>::zeros();
            e[a] = hh;
            let dm = (mq(&(q + e)) - mq(&(q - e))) / (2.0 * hh);
            expect[a] -= 0.5 * qd.dot(&(dm * qd));
        }
        let h = r.coriolis(&r.kinematics(&q), &qd);
        assert!((h - expect).norm() < 1e-8, "{h:?} vs {expect:?}");
    }

    #[test]
    fn mdot_minus_two_c_is_skew() {
        // Power balance: qd^T h = 1/2 qd^T Mdot qd.
        let r = paper::master();
        let q = SVector::<f64, 4>::new(-0.2, 0.6, 0.3, 0.1);
        let qd = SVector::<f64, 4>::new(-0.5, 0.2, 0.7, 0.9);
        let hh = 1e-6;
        let mq = |q: &SVector<f64, 4>| r.mass_matrix(&r.kinematics(q));
        let mdot = (mq(&(q + qd * hh)) - mq(&(q - qd * hh))) / (2.0 * hh);
        let h = r.coriolis(&r.kinematics(&q), &qd);
        assert!((qd.dot(&h) - 0.5 * qd.dot(&(mdot * qd))).abs() < 1e-9);
    }
}
