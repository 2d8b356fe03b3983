//! The pure teleoperation logic of the two stations, free of any network, runtime or file:
//!
//! - [`machine`]: the teleoperation state machine (disabled, aligning, enabled, hold, fault)
//!   and the clutch;
//! - [`link`]: the link rule that tells a brief gap (coast) from a lost link (HOLD), with a
//!   budget that follows the hosts' measured stalls;
//! - [`gate`]: what a received message must pass before the control thread may use it;
//! - [`session`]: which incarnation of its peer a station follows (replays, a second
//!   master, a lost master's late traffic) and operator commands applied once;
//! - [`playout`]: the slave's jitter buffer, applying setpoints at the pace they were sent;
//! - [`stats`]: latency histograms, running means and the `{p50, p99, max}` summaries;
//! - [`device`]: the device seams, what the cores need of the hardware ([`device::MasterDevice`],
//!   [`device::SlaveRobot`]), with the simulated master (robot under the simulated operator's
//!   hand) and the simulated slave (joint PD on a plant);
//! - [`master`] and [`slave`]: the two stations' control cores, one `step` per tick;
//!   [`pair`]: both on simulated devices in one process, on a perfect link.
//!
//! Time comes in as numbers (seconds or nanoseconds), never read from a clock; nothing here
//! allocates once constructed, which `tests/no_alloc.rs` checks for every control-thread path.
//!
//! What this crate must not do: depend on zenoh, tokio, mcap or anything that does I/O, or
//! block. The stations (`master-station`, `slave-station`) wire it to the network through
//! `station-runtime`; tests and the offline simulator drive it directly.

pub mod device;
pub mod gate;
pub mod link;
pub mod machine;
pub mod master;
pub mod pair;
pub mod playout;
pub mod session;
pub mod slave;
pub mod stats;
