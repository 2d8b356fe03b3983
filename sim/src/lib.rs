//! Offline simulator: plants, operator model, paths, scenarios and reports.
