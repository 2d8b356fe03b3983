//! Offline simulator of manipulability-matched teleoperation: the paper's studies, reports and
//! plots (the plants, the simulated operator and the paths are `control`'s).
//!
//! Everything here is deterministic: the same parameters give bit-identical results.
//!
//! What this crate must not do: be a dependency of a station (it brings plotters and
//! indicatif), or hold control logic of its own: the laws, the robots, the operator and the
//! paths are `control`'s, so the studies and the stations run the same code.

pub mod study;

pub use study::{Scenario, ScenarioResult, StudyError, StudyParams};
pub mod plots;
pub mod report;
