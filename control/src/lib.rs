//! Kinematics, manipulability and control laws for manipulability-matched teleoperation.
//!
//! This crate is the pure core shared by the simulator and both stations: no I/O, no clock, no
//! allocation in the per-step functions. It implements Torabi et al., "Using a Redundant User
//! Interface in Teleoperated Surgical Systems for Task Performance Enhancement":
//!
//! - [`model`]: planar robots as data (links with affine absolute angles, rigid bodies, limits);
//!   the paper's 4-DoF master, 2-DoF slave and 2-DoF "Rehab" master ship as TOML files.
//! - [`kinematics`]: forward kinematics, Jacobians (eq. 20), the joint-limit penalty (18-19).
//! - [`manipulability`]: velocity ellipsoids, Yoshikawa (22), the TMI (6-7), analytic gradients.
//! - [`spd`]: closed-form 2x2 SPD algebra, the Jensen-Bregman LogDet divergence and the
//!   teleoperation ellipsoid (the largest ellipse inside two concentric ones).
//! - [`dynamics`]: rigid-body dynamics in the horizontal plane (8).
//! - [`master`]: task-space impedance (13-14) with the null-space laws (16-17).
//! - [`slave`]: inverse kinematics and joint PD control.
//! - [`plant`]: RK4 plants with hard stops; [`registration`]: master-to-task mapping.
//! - [`path`]: reference paths (the W path, CSV text); [`operator`]: the simulated operator,
//!   a PD hand on a reference moving along a path (one force law for studies and stations).
//!
//! What this crate must not do: read a clock or a file, talk to a network, depend on the
//! stations' crates, or allocate in a per-step function. Robots and parameters come in as
//! data; time comes in as numbers.

pub mod dynamics;
pub mod kinematics;
pub mod limits;
pub mod manipulability;
pub mod master;
pub mod model;
pub mod operator;
pub mod path;
pub mod plant;
pub mod registration;
pub mod slave;
pub mod spd;

pub use manipulability::{Ellipsoid, Tmi, tmi};
pub use master::{ControlError, MasterController, MasterGains, MasterOutput};
pub use model::{ModelError, PlanarRobot, RobotSpec, paper};
pub use operator::{Operator, OperatorGains, PacedOperator, Traversal};
pub use path::{Path, PathError};
pub use plant::{JointState, PlantError, StepEvents, TorquePlant};
pub use registration::Registration;
pub use slave::{IkError, JointPd};

/// Re-exported so that users name the same matrix types.
pub use nalgebra;
