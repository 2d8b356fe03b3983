//! 2x2 symmetric positive definite matrix.

use serde::{Deserialize, Serialize};

/// A 2x2 symmetric positive definite matrix, stored as its upper triangle
/// `[m00, m01, m11]`, e.g. a velocity manipulability ellipsoid `J Jᵀ` in
/// m²/s² (per (rad/s)²).
///
/// Every value of this type is finite and positive definite: the
/// constructor checks `m00 > 0`, `m11 > 0` and `m00·m11 − m01² > 0` (and
/// that this determinant does not overflow to infinity). A
/// sender whose matrix may become singular (a robot at a singularity) should
/// regularise it (add `ε·I`) before building the `Spd2`.
///
/// On the wire and in text it is the three entries in the order
/// `m00, m01, m11`.
///
/// ```
/// use protocol::Spd2;
/// let m = Spd2::new(2.0, 0.5, 1.0).expect("SPD");
/// assert_eq!(m.to_array(), [2.0, 0.5, 1.0]);
/// assert_eq!(m.to_matrix(), [[2.0, 0.5], [0.5, 1.0]]);
/// assert!(Spd2::new(1.0, 2.0, 1.0).is_err()); // det < 0
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawSpd2")]
pub struct Spd2 {
    m00: f64,
    m01: f64,
    m11: f64,
}

/// Why a matrix is not a valid [`Spd2`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SpdError {
    /// An entry is NaN or infinite.
    #[error("matrix entry is not finite")]
    NonFinite,
    /// The matrix is finite but not positive definite (a diagonal entry or
    /// the determinant is not strictly positive).
    #[error("matrix is not positive definite")]
    NotPositiveDefinite,
}

impl Spd2 {
    /// The identity matrix.
    pub const IDENTITY: Spd2 = Spd2 {
        m00: 1.0,
        m01: 0.0,
        m11: 1.0,
    };

    /// Builds the matrix `[[m00, m01], [m01, m11]]`, checking it is finite
    /// and positive definite.
    ///
    /// ```
    /// use protocol::{Spd2, SpdError};
    /// assert!(Spd2::new(1.0, 0.0, 1.0).is_ok());
    /// assert_eq!(Spd2::new(f64::NAN, 0.0, 1.0), Err(SpdError::NonFinite));
    /// assert_eq!(Spd2::new(1.0, 1.0, 1.0), Err(SpdError::NotPositiveDefinite));
    /// ```
    pub fn new(m00: f64, m01: f64, m11: f64) -> Result<Self, SpdError> {
        if !(m00.is_finite() && m01.is_finite() && m11.is_finite()) {
            return Err(SpdError::NonFinite);
        }
        let det = m00 * m11 - m01 * m01;
        // `!(x > 0)` rather than `x <= 0` so that a NaN (from overflow to
        // inf - inf) is rejected too.
        if !(m00 > 0.0 && m11 > 0.0 && det > 0.0 && det.is_finite()) {
            return Err(SpdError::NotPositiveDefinite);
        }
        Ok(Self { m00, m01, m11 })
    }

    /// Builds the matrix from `[m00, m01, m11]`.
    ///
    /// ```
    /// let m = protocol::Spd2::from_array([1.0, 0.0, 3.0]).expect("SPD");
    /// assert_eq!(m.m11(), 3.0);
    /// ```
    pub fn from_array([m00, m01, m11]: [f64; 3]) -> Result<Self, SpdError> {
        Self::new(m00, m01, m11)
    }

    /// Entry (0, 0).
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.m00(), 1.0);
    /// ```
    #[must_use]
    pub const fn m00(&self) -> f64 {
        self.m00
    }

    /// Entry (0, 1) = entry (1, 0).
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.m01(), 0.0);
    /// ```
    #[must_use]
    pub const fn m01(&self) -> f64 {
        self.m01
    }

    /// Entry (1, 1).
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.m11(), 1.0);
    /// ```
    #[must_use]
    pub const fn m11(&self) -> f64 {
        self.m11
    }

    /// `[m00, m01, m11]`.
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.to_array(), [1.0, 0.0, 1.0]);
    /// ```
    #[must_use]
    pub const fn to_array(&self) -> [f64; 3] {
        [self.m00, self.m01, self.m11]
    }

    /// The full matrix, row-major.
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.to_matrix(), [[1.0, 0.0], [0.0, 1.0]]);
    /// ```
    #[must_use]
    pub const fn to_matrix(&self) -> [[f64; 2]; 2] {
        [[self.m00, self.m01], [self.m01, self.m11]]
    }

    /// The determinant (always > 0).
    ///
    /// ```
    /// let m = protocol::Spd2::new(2.0, 1.0, 3.0).expect("SPD");
    /// assert_eq!(m.det(), 5.0);
    /// ```
    #[must_use]
    pub fn det(&self) -> f64 {
        self.m00 * self.m11 - self.m01 * self.m01
    }

    /// The trace (always > 0).
    ///
    /// ```
    /// assert_eq!(protocol::Spd2::IDENTITY.trace(), 2.0);
    /// ```
    #[must_use]
    pub fn trace(&self) -> f64 {
        self.m00 + self.m11
    }
}

impl Default for Spd2 {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl TryFrom<[f64; 3]> for Spd2 {
    type Error = SpdError;
    fn try_from(a: [f64; 3]) -> Result<Self, SpdError> {
        Self::from_array(a)
    }
}

/// The unchecked serde form of [`Spd2`] (same layout), used by the decoder
/// so it can report a non-SPD matrix as such.
#[derive(Debug, Clone, Copy, Deserialize)]
pub(crate) struct RawSpd2 {
    pub(crate) m00: f64,
    pub(crate) m01: f64,
    pub(crate) m11: f64,
}

impl TryFrom<RawSpd2> for Spd2 {
    type Error = SpdError;
    fn try_from(r: RawSpd2) -> Result<Self, SpdError> {
        Self::new(r.m00, r.m01, r.m11)
    }
}
