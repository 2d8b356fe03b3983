//! Offline simulator of manipulability-matched teleoperation: plants, the simulated operator,
//! reference paths, the paper's studies, reports and plots.
//!
//! Everything here is deterministic: the same parameters give bit-identical results.

pub mod operator;
pub mod path;
pub mod study;

pub use operator::{Operator, OperatorGains, Traversal};
pub use path::{Path, PathError};
pub use study::{Scenario, ScenarioResult, StudyError, StudyParams};
pub mod plots;
pub mod report;
