//! Offline simulator of manipulability-matched teleoperation: the paper's studies, reports and
//! plots (the plants, the simulated operator and the paths are `control`'s).
//!
//! Everything here is deterministic: the same parameters give bit-identical results.

pub mod study;

pub use study::{Scenario, ScenarioResult, StudyError, StudyParams};
pub mod plots;
pub mod report;
