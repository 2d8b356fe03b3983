//! Planar robot models as data.
//!
//! A robot is a sum of planar links: the end-effector is `x = sum_j d_j u(phi_j)` with
//! `u(a) = [cos a, sin a]` and absolute link angles that are affine in the joints,
//! `phi = offset + C q`. A serial arm has a lower-triangular `C` of ones; a parallelogram drive
//! (the PHANToM, the Quanser rehabilitation robots) makes a link's absolute angle equal to one
//! motor angle. Locking joints (the paper's 2-DoF "Rehab" master) is a different `C` with fewer
//! columns. The paper's three robots are data files in `robots/`, shipped in the binary.
//!
//! Rigid bodies for the dynamics are data too: body `k` has a mass, a rotational inertia about
//! its centre of mass (COM), an absolute angle `offset + a_k^T q`, and its COM at
//! `sum_j b_kj u(phi_j)` (a linear combination of the link directions).

use nalgebra::{SMatrix, SVector};
use serde::Deserialize;

/// Most links a model may have.
pub const MAX_LINKS: usize = 8;
/// Most rigid bodies a model may have.
pub const MAX_BODIES: usize = 8;
/// Most linear (structural) joint constraints a model may have.
pub const MAX_CONSTRAINTS: usize = 4;

/// The TOML description of a robot. See `robots/*.toml` for the shipped ones.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Human-readable name.
    pub name: String,
    /// Free-text description (provenance of the numbers).
    #[serde(default)]
    pub description: String,
    /// Joints, in order.
    #[serde(rename = "joint")]
    pub joints: Vec<JointSpec>,
    /// Links of the kinematic sum, base first.
    #[serde(rename = "link")]
    pub links: Vec<LinkSpec>,
    /// Linear constraints `min <= offset + coefficients . q <= max`.
    #[serde(rename = "constraint", default)]
    pub constraints: Vec<ConstraintSpec>,
    /// Rigid bodies for the dynamics. Empty means a kinematic-only model.
    #[serde(rename = "body", default)]
    pub bodies: Vec<BodySpec>,
}

/// One joint.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    /// Joint name.
    pub name: String,
    /// Lower limit, degrees.
    pub min_deg: f64,
    /// Upper limit, degrees.
    pub max_deg: f64,
    /// Viscous friction coefficient, N m s / rad.
    #[serde(default)]
    pub friction_nms_per_rad: f64,
    /// Velocity limit, rad/s (used by position-controlled robots). Default: unlimited.
    #[serde(default)]
    pub max_velocity_rad_s: Option<f64>,
}

/// An absolute angle `offset + coupling . q`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AngleSpec {
    /// Constant offset, degrees.
    #[serde(default)]
    pub offset_deg: f64,
    /// Coefficient of each joint.
    pub coupling: Vec<f64>,
}

/// One link of the kinematic sum.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LinkSpec {
    /// Length, metres.
    pub length_m: f64,
    /// Absolute angle of the link.
    pub angle: AngleSpec,
}

/// A linear constraint on the joints, e.g. a parallelogram's interior angle.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ConstraintSpec {
    /// Constraint name.
    pub name: String,
    /// Coefficient of each joint.
    pub coefficients: Vec<f64>,
    /// Constant offset, degrees.
    #[serde(default)]
    pub offset_deg: f64,
    /// Lower bound, degrees.
    pub min_deg: f64,
    /// Upper bound, degrees.
    pub max_deg: f64,
}

/// A rigid body.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BodySpec {
    /// Body name.
    pub name: String,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Rotational inertia about the COM, kg m^2.
    pub inertia_kgm2: f64,
    /// Absolute angle of the body.
    pub angle: AngleSpec,
    /// COM position as `[link index, metres along that link's direction]` pairs.
    pub com: Vec<(usize, f64)>,
}

/// What is wrong with a robot description.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum ModelError {
    /// The TOML did not parse or did not match the schema.
    #[error("robot description does not parse: {0}")]
    Parse(String),
    /// The model has a different number of joints than the code expects.
    #[error("robot '{name}' has {found} joints, expected {expected}")]
    WrongDof {
        /// Robot name.
        name: String,
        /// Joints expected by the caller.
        expected: usize,
        /// Joints in the description.
        found: usize,
    },
    /// A list is longer than its fixed capacity.
    #[error("robot '{name}' has {found} {what}, at most {max} are supported")]
    TooMany {
        /// Robot name.
        name: String,
        /// What the list holds.
        what: &'static str,
        /// Its length.
        found: usize,
        /// The capacity.
        max: usize,
    },
    /// A coupling or coefficient vector has the wrong length.
    #[error("robot '{name}': {what} has {found} coefficients, expected one per joint ({expected})")]
    WrongCoefficients {
        /// Robot name.
        name: String,
        /// Which item.
        what: String,
        /// Joints.
        expected: usize,
        /// Coefficients given.
        found: usize,
    },
    /// A number is out of its valid range (non-finite, negative length, empty limit range...).
    #[error("robot '{name}': invalid {what}: {detail}")]
    Invalid {
        /// Robot name.
        name: String,
        /// Which item.
        what: String,
        /// Why.
        detail: String,
    },
}

/// A linear joint constraint `lo <= a . q + b <= hi`, all in radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearConstraint<const N: usize> {
    /// Coefficients.
    pub a: SVector<f64, N>,
    /// Offset, rad.
    pub b: f64,
    /// Lower bound, rad.
    pub lo: f64,
    /// Upper bound, rad.
    pub hi: f64,
}

impl<const N: usize> LinearConstraint<N> {
    /// The constrained quantity `a . q + b`.
    #[inline]
    pub fn value(&self, q: &SVector<f64, N>) -> f64 {
        self.a.dot(q) + self.b
    }
}

/// A rigid body, in the form the dynamics uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body<const N: usize> {
    /// Mass, kg.
    pub mass: f64,
    /// Rotational inertia about the COM, kg m^2.
    pub inertia: f64,
    /// Angle coupling `a_k` (the body's angular velocity is `a_k . qd`).
    pub angle_coupling: SVector<f64, N>,
    /// COM weights `b_kj` per link (metres).
    pub com: [f64; MAX_LINKS],
}

/// A planar robot with `N` joints. Plain data; `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarRobot<const N: usize> {
    /// Number of links in use.
    pub n_links: usize,
    /// Link lengths, m.
    pub lengths: [f64; MAX_LINKS],
    /// Link angle offsets, rad.
    pub offsets: [f64; MAX_LINKS],
    /// Coupling `C` (row `j` gives link `j`'s angle coefficients); rows past `n_links` are zero.
    pub coupling: SMatrix<f64, MAX_LINKS, N>,
    /// Joint lower limits, rad.
    pub q_min: SVector<f64, N>,
    /// Joint upper limits, rad.
    pub q_max: SVector<f64, N>,
    /// Viscous joint friction, N m s / rad.
    pub friction: SVector<f64, N>,
    /// Joint velocity limits, rad/s (infinite when not given).
    pub qd_max: SVector<f64, N>,
    /// Number of structural constraints in use.
    pub n_constraints: usize,
    /// Structural constraints.
    pub constraints: [LinearConstraint<N>; MAX_CONSTRAINTS],
    /// Number of bodies in use.
    pub n_bodies: usize,
    /// Rigid bodies.
    pub bodies: [Body<N>; MAX_BODIES],
    /// `G_ij = sum_k m_k b_ki b_kj`: the mass coupling between link directions.
    pub mass_coupling: SMatrix<f64, MAX_LINKS, MAX_LINKS>,
    /// `sum_k I_k a_k a_k^T`: the constant rotational part of the joint-space inertia.
    pub rotational_inertia: SMatrix<f64, N, N>,
}

/// The paper's redundant 4-DoF master, eq. (20a).
pub const MASTER_4DOF_TOML: &str = include_str!("../../robots/master_4dof.toml");
/// The paper's 2-DoF slave (Quanser rehabilitation robot 2.0), eq. (20b).
pub const SLAVE_2DOF_TOML: &str = include_str!("../../robots/slave_2dof.toml");
/// The paper's "Rehab" master: the 4-DoF master with q3 = q4 = 0 locked.
pub const REHAB_2DOF_TOML: &str = include_str!("../../robots/rehab_2dof.toml");

fn deg(v: f64) -> f64 {
    v.to_radians()
}

impl<const N: usize> PlanarRobot<N> {
    /// Parse and validate a TOML robot description.
    pub fn from_toml(text: &str) -> Result<Self, ModelError> {
        let spec: RobotSpec = toml::from_str(text).map_err(|e| ModelError::Parse(e.to_string()))?;
        Self::from_spec(&spec)
    }

    /// Validate a parsed description and build the model.
    pub fn from_spec(spec: &RobotSpec) -> Result<Self, ModelError> {
        let name = spec.name.clone();
        let invalid = |what: String, detail: String| ModelError::Invalid {
            name: name.clone(),
            what,
            detail,
        };
        if spec.joints.len() != N {
            return Err(ModelError::WrongDof {
                name,
                expected: N,
                found: spec.joints.len(),
            });
        }
        let check_len = |what: &'static str, found: usize, max: usize| {
            if found > max {
                Err(ModelError::TooMany {
                    name: name.clone(),
                    what,
                    found,
                    max,
                })
            } else {
                Ok(())
            }
        };
        check_len("links", spec.links.len(), MAX_LINKS)?;
        check_len("bodies", spec.bodies.len(), MAX_BODIES)?;
        check_len("constraints", spec.constraints.len(), MAX_CONSTRAINTS)?;
        if spec.links.is_empty() {
            return Err(invalid(
                "links".into(),
                "at least one link is needed".into(),
            ));
        }
        let coeffs = |what: String, v: &[f64]| -> Result<SVector<f64, N>, ModelError> {
            if v.len() != N {
                return Err(ModelError::WrongCoefficients {
                    name: name.clone(),
                    what,
                    expected: N,
                    found: v.len(),
                });
            }
            if v.iter().any(|c| !c.is_finite()) {
                return Err(invalid(what, "coefficients must be finite".into()));
            }
            Ok(SVector::<f64, N>::from_column_slice(v))
        };
        let finite = |what: String, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(invalid(what, format!("{v} is not finite")))
            }
        };

        let mut q_min = SVector::<f64, N>::zeros();
        let mut q_max = SVector::<f64, N>::zeros();
        let mut friction = SVector::<f64, N>::zeros();
        let mut qd_max = SVector::<f64, N>::repeat(f64::INFINITY);
        for (i, j) in spec.joints.iter().enumerate() {
            let lo = finite(format!("joint '{}' min_deg", j.name), j.min_deg)?;
            let hi = finite(format!("joint '{}' max_deg", j.name), j.max_deg)?;
            if lo >= hi {
                return Err(invalid(
                    format!("joint '{}' limits", j.name),
                    format!("min_deg {lo} must be below max_deg {hi}"),
                ));
            }
            let f = finite(
                format!("joint '{}' friction", j.name),
                j.friction_nms_per_rad,
            )?;
            if f < 0.0 {
                return Err(invalid(
                    format!("joint '{}' friction", j.name),
                    "must be >= 0".into(),
                ));
            }
            if let Some(v) = j.max_velocity_rad_s {
                if v.is_nan() || v <= 0.0 {
                    return Err(invalid(
                        format!("joint '{}' max_velocity_rad_s", j.name),
                        "must be > 0".into(),
                    ));
                }
                qd_max[i] = v;
            }
            q_min[i] = deg(lo);
            q_max[i] = deg(hi);
            friction[i] = f;
        }

        let mut lengths = [0.0; MAX_LINKS];
        let mut offsets = [0.0; MAX_LINKS];
        let mut coupling = SMatrix::<f64, MAX_LINKS, N>::zeros();
        for (j, l) in spec.links.iter().enumerate() {
            let len = finite(format!("link {j} length_m"), l.length_m)?;
            if len <= 0.0 {
                return Err(invalid(format!("link {j} length_m"), "must be > 0".into()));
            }
            lengths[j] = len;
            offsets[j] = deg(finite(format!("link {j} offset_deg"), l.angle.offset_deg)?);
            let c = coeffs(format!("link {j} coupling"), &l.angle.coupling)?;
            coupling.set_row(j, &c.transpose());
        }

        let zero_constraint = LinearConstraint {
            a: SVector::<f64, N>::zeros(),
            b: 0.0,
            lo: 0.0,
            hi: 0.0,
        };
        let mut constraints = [zero_constraint; MAX_CONSTRAINTS];
        for (k, c) in spec.constraints.iter().enumerate() {
            let lo = finite(format!("constraint '{}' min_deg", c.name), c.min_deg)?;
            let hi = finite(format!("constraint '{}' max_deg", c.name), c.max_deg)?;
            if lo >= hi {
                return Err(invalid(
                    format!("constraint '{}'", c.name),
                    format!("min_deg {lo} must be below max_deg {hi}"),
                ));
            }
            constraints[k] = LinearConstraint {
                a: coeffs(format!("constraint '{}'", c.name), &c.coefficients)?,
                b: deg(finite(
                    format!("constraint '{}' offset_deg", c.name),
                    c.offset_deg,
                )?),
                lo: deg(lo),
                hi: deg(hi),
            };
        }

        let zero_body = Body {
            mass: 0.0,
            inertia: 0.0,
            angle_coupling: SVector::<f64, N>::zeros(),
            com: [0.0; MAX_LINKS],
        };
        let mut bodies = [zero_body; MAX_BODIES];
        let mut mass_coupling = SMatrix::<f64, MAX_LINKS, MAX_LINKS>::zeros();
        let mut rotational_inertia = SMatrix::<f64, N, N>::zeros();
        for (k, b) in spec.bodies.iter().enumerate() {
            let m = finite(format!("body '{}' mass_kg", b.name), b.mass_kg)?;
            let inertia = finite(format!("body '{}' inertia_kgm2", b.name), b.inertia_kgm2)?;
            if m < 0.0 || inertia < 0.0 {
                return Err(invalid(
                    format!("body '{}'", b.name),
                    "mass and inertia must be >= 0".into(),
                ));
            }
            let a = coeffs(
                format!("body '{}' angle coupling", b.name),
                &b.angle.coupling,
            )?;
            let mut com = [0.0; MAX_LINKS];
            for &(link, dist) in &b.com {
                if link >= spec.links.len() {
                    return Err(invalid(
                        format!("body '{}' com", b.name),
                        format!(
                            "link index {link} out of range (the model has {} links)",
                            spec.links.len()
                        ),
                    ));
                }
                com[link] += finite(format!("body '{}' com", b.name), dist)?;
            }
            for i in 0..MAX_LINKS {
                for j in 0..MAX_LINKS {
                    mass_coupling[(i, j)] += m * com[i] * com[j];
                }
            }
            rotational_inertia += a * a.transpose() * inertia;
            bodies[k] = Body {
                mass: m,
                inertia,
                angle_coupling: a,
                com,
            };
        }

        Ok(Self {
            n_links: spec.links.len(),
            lengths,
            offsets,
            coupling,
            q_min,
            q_max,
            friction,
            qd_max,
            n_constraints: spec.constraints.len(),
            constraints,
            n_bodies: spec.bodies.len(),
            bodies,
            mass_coupling,
            rotational_inertia,
        })
    }

    /// Whether the model has rigid bodies (and so a dynamics model).
    pub fn has_dynamics(&self) -> bool {
        self.n_bodies > 0
    }

    /// The active structural constraints.
    pub fn constraints(&self) -> &[LinearConstraint<N>] {
        &self.constraints[..self.n_constraints]
    }

    /// Absolute angle of link `j`.
    #[inline]
    pub fn link_angle(&self, q: &SVector<f64, N>, j: usize) -> f64 {
        self.offsets[j] + self.coupling.row(j).transpose().dot(q)
    }

    /// How far `q` is inside its joint limits and structural constraints: the smallest margin
    /// in radians (negative when a bound is crossed).
    pub fn limit_margin(&self, q: &SVector<f64, N>) -> f64 {
        let mut m = f64::INFINITY;
        for i in 0..N {
            m = m.min(q[i] - self.q_min[i]).min(self.q_max[i] - q[i]);
        }
        for c in self.constraints() {
            let v = c.value(q);
            m = m.min(v - c.lo).min(c.hi - v);
        }
        m
    }

    /// Whether `q` is finite and within every joint limit and structural constraint (to `tol`).
    pub fn within_limits(&self, q: &SVector<f64, N>, tol: f64) -> bool {
        q.iter().all(|v| v.is_finite()) && self.limit_margin(q) >= -tol
    }

    /// The first limit that `q` violates by more than `tol`, described for an error message.
    pub fn describe_violation(&self, q: &SVector<f64, N>, tol: f64) -> Option<String> {
        for i in 0..N {
            if !q[i].is_finite() {
                return Some(format!("joint {} is not finite ({})", i + 1, q[i]));
            }
            if q[i] < self.q_min[i] - tol || q[i] > self.q_max[i] + tol {
                return Some(format!(
                    "joint {} = {:.2} deg is outside [{:.2}, {:.2}] deg",
                    i + 1,
                    q[i].to_degrees(),
                    self.q_min[i].to_degrees(),
                    self.q_max[i].to_degrees()
                ));
            }
        }
        for (k, c) in self.constraints().iter().enumerate() {
            let v = c.value(q);
            if v < c.lo - tol || v > c.hi + tol {
                return Some(format!(
                    "structural constraint {} = {:.2} deg is outside [{:.2}, {:.2}] deg",
                    k + 1,
                    v.to_degrees(),
                    c.lo.to_degrees(),
                    c.hi.to_degrees()
                ));
            }
        }
        None
    }
}

/// The paper's three robots, parsed from the shipped files.
pub mod paper {
    use super::*;

    fn load<const N: usize>(text: &str) -> PlanarRobot<N> {
        match PlanarRobot::<N>::from_toml(text) {
            Ok(r) => r,
            // The shipped files are tested in `tests::shipped_models_load`; failing here is a
            // build defect, not an input error.
            Err(e) => panic!("shipped robot description is invalid: {e}"),
        }
    }

    /// The redundant 4-DoF master.
    pub fn master() -> PlanarRobot<4> {
        load(MASTER_4DOF_TOML)
    }

    /// The 2-DoF slave.
    pub fn slave() -> PlanarRobot<2> {
        load(SLAVE_2DOF_TOML)
    }

    /// The 2-DoF "Rehab" master (the 4-DoF master with q3 = q4 = 0).
    pub fn rehab() -> PlanarRobot<2> {
        load(REHAB_2DOF_TOML)
    }

    /// Initial master configuration of the paper's Fig. 5 study, rad.
    pub const MASTER_Q0: [f64; 4] = [-0.63, 0.25, 0.28, 0.09];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_models_load() {
        let m = paper::master();
        assert_eq!(m.n_links, 4);
        assert!(m.has_dynamics());
        let s = paper::slave();
        assert_eq!(s.n_links, 2);
        let r = paper::rehab();
        assert_eq!(r.n_links, 4);
        assert_eq!(m.n_constraints, 2);
    }

    #[test]
    fn wrong_dof_is_a_typed_error() {
        let e = PlanarRobot::<3>::from_toml(MASTER_4DOF_TOML).unwrap_err();
        assert!(
            matches!(
                e,
                ModelError::WrongDof {
                    expected: 3,
                    found: 4,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let text = MASTER_4DOF_TOML.replace("length_m", "lenght_m");
        assert!(matches!(
            PlanarRobot::<4>::from_toml(&text),
            Err(ModelError::Parse(_))
        ));
    }

    #[test]
    fn bad_numbers_are_rejected() {
        let text = MASTER_4DOF_TOML.replacen("length_m = 0.254", "length_m = -0.254", 1);
        assert!(matches!(
            PlanarRobot::<4>::from_toml(&text),
            Err(ModelError::Invalid { .. })
        ));
        let text = MASTER_4DOF_TOML.replacen("min_deg = -55.0", "min_deg = 100.0", 1);
        assert!(matches!(
            PlanarRobot::<4>::from_toml(&text),
            Err(ModelError::Invalid { .. })
        ));
    }

    #[test]
    fn paper_start_is_inside_limits() {
        let m = paper::master();
        let q = SVector::<f64, 4>::from(paper::MASTER_Q0);
        assert!(m.within_limits(&q, 0.0));
        assert!(m.describe_violation(&q, 0.0).is_none());
        let bad = SVector::<f64, 4>::new(-0.63, 0.25, 3.0, 0.09);
        assert!(m.describe_violation(&bad, 0.0).is_some());
    }
}
