//! The fault-matrix lab: the real station binaries through `teleop-relay`, one scenario at a
//! time (a link's delay, jitter, loss and bursts; outages, a step of the delay, signals to the
//! stations' processes), each measured from the stations' own recordings and summaries,
//! checked against what the pair must do, and reported (`report.json`, `report.md`, SVG
//! plots). `teleop-lab matrix --out DIR` runs the matrix; the quick scenarios also run in
//! `cargo test` (`tools/teleop-lab/tests/quick.rs`).
//!
//! What it must not do: reach into the stations (it runs the binaries and reads what they
//! record), or put a third zenoh peer on the link (it would carry the traffic around the
//! relay).

pub mod markdown;
pub mod matrix;
pub mod metrics;
pub mod plots;
pub mod recording;
pub mod report;
pub mod run;
pub mod scenario;
