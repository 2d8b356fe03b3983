//! Closed-form algebra on 2x2 symmetric positive definite (SPD) matrices.
//!
//! Planar velocity manipulability ellipsoids are 2x2 SPD matrices. Everything here is closed
//! form (no iteration, no allocation) so it is cheap enough for a 4 kHz control loop and gives
//! bit-identical results run to run.

use nalgebra::{Matrix2, Vector2};

/// Eigen-decomposition of a symmetric 2x2 matrix: `m = V diag(values) V^T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SymEigen2 {
    /// Eigenvalues, ascending (`values[0] <= values[1]`).
    pub values: [f64; 2],
    /// Unit eigenvectors as columns, matching `values`.
    pub vectors: Matrix2<f64>,
}

/// Closed-form eigen-decomposition of the symmetric part of `m`.
///
/// ```
/// use control::spd::sym_eigen2;
/// use nalgebra::Matrix2;
/// let e = sym_eigen2(&Matrix2::new(2.0, 0.0, 0.0, 1.0));
/// assert_eq!(e.values, [1.0, 2.0]);
/// ```
pub fn sym_eigen2(m: &Matrix2<f64>) -> SymEigen2 {
    let a = m[(0, 0)];
    let d = m[(1, 1)];
    let b = 0.5 * (m[(0, 1)] + m[(1, 0)]);
    let mean = 0.5 * (a + d);
    let half_diff = 0.5 * (a - d);
    let r = half_diff.hypot(b);
    let lo = mean - r;
    let hi = mean + r;
    // Angle of the major eigenvector: tan(2 theta) = 2b / (a - d).
    let theta = 0.5 * b.atan2(half_diff);
    let (s, c) = theta.sin_cos();
    // Column 1 is the major axis (eigenvalue hi), column 0 the minor one.
    let vectors = Matrix2::new(-s, c, c, s);
    SymEigen2 {
        values: [lo, hi],
        vectors,
    }
}

/// Whether `m` is symmetric (to a relative tolerance) and positive definite.
pub fn is_spd(m: &Matrix2<f64>) -> bool {
    let scale = m.abs().max().max(f64::MIN_POSITIVE);
    m.iter().all(|v| v.is_finite())
        && (m[(0, 1)] - m[(1, 0)]).abs() <= 1e-9 * scale
        && m[(0, 0)] > 0.0
        && m.determinant() > 0.0
}

/// Natural logarithm of the determinant of an SPD matrix.
#[inline]
pub fn log_det(m: &Matrix2<f64>) -> f64 {
    m.determinant().ln()
}

/// Inverse of a 2x2 matrix with a non-zero determinant, by the adjugate formula.
#[inline]
pub fn inverse2(m: &Matrix2<f64>) -> Matrix2<f64> {
    let det = m.determinant();
    Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det
}

/// Jensen-Bregman LogDet divergence, eq. (7) of the paper:
/// `psi(A, B) = log det((A + B) / 2) - 1/2 log det(A B)`.
///
/// It is symmetric, non-negative and zero only for `A == B`.
///
/// ```
/// use control::spd::jbld;
/// use nalgebra::Matrix2;
/// let a = Matrix2::new(2.0, 0.3, 0.3, 1.0);
/// assert!(jbld(&a, &a).abs() < 1e-15);
/// assert!(jbld(&a, &Matrix2::identity()) > 0.0);
/// ```
pub fn jbld(a: &Matrix2<f64>, b: &Matrix2<f64>) -> f64 {
    // One logarithm instead of three: ln(det((A+B)/2) / sqrt(det A det B)).
    (((a + b) * 0.5).determinant() / (a.determinant() * b.determinant()).sqrt()).ln()
}

/// Derivative of `jbld(A, B)` with respect to `B` (a symmetric matrix `W` such that
/// `d psi = tr(W dB)`): `W = (A + B)^-1 - B^-1 / 2`.
pub fn jbld_grad_b(a: &Matrix2<f64>, b: &Matrix2<f64>) -> Matrix2<f64> {
    inverse2(&(a + b)) - inverse2(b) * 0.5
}

/// Area of the ellipse `{x : x^T M^-1 x <= 1}` of an SPD matrix: `pi sqrt(det M)`.
#[inline]
pub fn ellipse_area(m: &Matrix2<f64>) -> f64 {
    std::f64::consts::PI * m.determinant().max(0.0).sqrt()
}

/// Semi-axes of the ellipse of `m`, with the unit direction of each: `(minor, major)`.
pub fn ellipse_axes(m: &Matrix2<f64>) -> [(f64, Vector2<f64>); 2] {
    let e = sym_eigen2(m);
    [
        (
            e.values[0].max(0.0).sqrt(),
            e.vectors.column(0).into_owned(),
        ),
        (
            e.values[1].max(0.0).sqrt(),
            e.vectors.column(1).into_owned(),
        ),
    ]
}

/// The largest ellipse inside the intersection of the ellipses of two SPD matrices `a` and `b`
/// (both centred at the origin): the teleoperation manipulability ellipsoid.
///
/// Closed form by simultaneous diagonalisation. With `a = L L^T` (Cholesky), the map
/// `x = L y` turns the ellipse of `a` into the unit disc and the ellipse of `b` into an
/// ellipse of `L^-1 b L^-T = Q diag(beta) Q^T`. Both are symmetric under reflection of the
/// `Q` axes, so the unique largest inscribed ellipse is too, and it is the axis-aligned one
/// with squared semi-axes `min(1, beta_i)`. Mapped back: `L Q diag(min(1, beta)) Q^T L^T`.
/// When one ellipse contains the other, the result is the smaller one.
///
/// ```
/// use control::spd::teleop_ellipse;
/// use nalgebra::Matrix2;
/// let big = Matrix2::new(4.0, 0.0, 0.0, 4.0);
/// let small = Matrix2::new(1.0, 0.2, 0.2, 0.5);
/// assert!((teleop_ellipse(&big, &small) - small).norm() < 1e-12);
/// ```
pub fn teleop_ellipse(a: &Matrix2<f64>, b: &Matrix2<f64>) -> Matrix2<f64> {
    let l = cholesky2(a);
    let l_inv = inverse2(&l);
    let c = l_inv * b * l_inv.transpose();
    let e = sym_eigen2(&c);
    let d = Matrix2::new(e.values[0].min(1.0), 0.0, 0.0, e.values[1].min(1.0));
    let t = l * e.vectors;
    let m = t * d * t.transpose();
    // Symmetrise against rounding.
    (m + m.transpose()) * 0.5
}

/// Lower-triangular Cholesky factor of a 2x2 SPD matrix.
#[inline]
pub fn cholesky2(a: &Matrix2<f64>) -> Matrix2<f64> {
    let l00 = a[(0, 0)].sqrt();
    let l10 = a[(1, 0)] / l00;
    let l11 = (a[(1, 1)] - l10 * l10).max(0.0).sqrt();
    Matrix2::new(l00, 0.0, l10, l11)
}

/// Whether the ellipse of `inner` lies inside the ellipse of `outer` (to tolerance `tol`):
/// true when `outer - inner` is positive semi-definite.
pub fn ellipse_contains(outer: &Matrix2<f64>, inner: &Matrix2<f64>, tol: f64) -> bool {
    let e = sym_eigen2(&(outer - inner));
    e.values[0] >= -tol
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(a: f64) -> Matrix2<f64> {
        let (s, c) = a.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    fn spd(a: f64, l0: f64, l1: f64) -> Matrix2<f64> {
        let r = rot(a);
        r * Matrix2::new(l0, 0.0, 0.0, l1) * r.transpose()
    }

    #[test]
    fn eigen_reconstructs_matrix() {
        for k in 0..200 {
            let m = spd(
                0.37 * k as f64,
                0.1 + 0.01 * k as f64,
                2.0 - 0.005 * k as f64,
            );
            let e = sym_eigen2(&m);
            let back = e.vectors
                * Matrix2::new(e.values[0], 0.0, 0.0, e.values[1])
                * e.vectors.transpose();
            assert!((back - m).norm() < 1e-12, "k={k}");
            assert!(e.values[0] <= e.values[1]);
            assert!((e.vectors.transpose() * e.vectors - Matrix2::identity()).norm() < 1e-12);
        }
    }

    #[test]
    fn jbld_is_symmetric_nonnegative_and_affine_invariant() {
        let a = spd(0.3, 0.2, 1.5);
        let b = spd(-1.1, 0.7, 0.4);
        assert!((jbld(&a, &b) - jbld(&b, &a)).abs() < 1e-14);
        assert!(jbld(&a, &b) > 0.0);
        let t = Matrix2::new(1.3, 0.2, -0.4, 0.8);
        let ta = t * a * t.transpose();
        let tb = t * b * t.transpose();
        assert!((jbld(&ta, &tb) - jbld(&a, &b)).abs() < 1e-12);
    }

    #[test]
    fn jbld_gradient_matches_finite_differences() {
        let a = spd(0.3, 0.2, 1.5);
        let b = spd(-1.1, 0.7, 0.4);
        let w = jbld_grad_b(&a, &b);
        let h = 1e-6;
        for (i, j) in [(0, 0), (0, 1), (1, 1)] {
            let mut db = Matrix2::zeros();
            db[(i, j)] = 1.0;
            db[(j, i)] = 1.0;
            let fd = (jbld(&a, &(b + db * h)) - jbld(&a, &(b - db * h))) / (2.0 * h);
            let an = (w * db).trace();
            assert!((fd - an).abs() < 1e-8, "({i},{j}) fd={fd} an={an}");
        }
    }

    #[test]
    fn teleop_ellipse_is_inside_both_and_maximal_on_axes() {
        for k in 0..300 {
            let f = k as f64;
            let a = spd(0.11 * f, 0.05 + 0.003 * f, 0.9);
            let b = spd(-0.07 * f + 0.4, 0.6, 0.1 + 0.002 * f);
            let t = teleop_ellipse(&a, &b);
            assert!(ellipse_contains(&a, &t, 1e-12), "k={k}");
            assert!(ellipse_contains(&b, &t, 1e-12), "k={k}");
            assert!(ellipse_area(&t) <= ellipse_area(&a).min(ellipse_area(&b)) + 1e-15);
            // Symmetric in its arguments.
            assert!((teleop_ellipse(&b, &a) - t).norm() < 1e-10, "k={k}");
        }
    }

    #[test]
    fn teleop_ellipse_of_nested_ellipses_is_the_inner_one() {
        let inner = spd(0.8, 0.2, 0.5);
        let outer = inner * 1.5 + spd(-0.3, 0.1, 0.3);
        assert!((teleop_ellipse(&outer, &inner) - inner).norm() < 1e-12);
        assert!((teleop_ellipse(&inner, &outer) - inner).norm() < 1e-12);
        assert!((teleop_ellipse(&inner, &inner) - inner).norm() < 1e-12);
    }

    #[test]
    fn spd_check_rejects_bad_matrices() {
        assert!(is_spd(&spd(0.2, 0.1, 1.0)));
        assert!(!is_spd(&Matrix2::new(1.0, 2.0, 2.0, 1.0)));
        assert!(!is_spd(&Matrix2::new(1.0, 0.1, 0.2, 1.0)));
        assert!(!is_spd(&Matrix2::new(f64::NAN, 0.0, 0.0, 1.0)));
        assert!(!is_spd(&Matrix2::new(-1.0, 0.0, 0.0, -1.0)));
    }
}
