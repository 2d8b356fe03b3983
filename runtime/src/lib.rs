//! Station runtime: the infrastructure that the master and slave stations share.
//!
//! - [`rt`]: a fixed-rate loop on absolute deadlines for a dedicated control thread, with
//!   optional SCHED_FIFO, mlockall and CPU pinning.
//! - [`handover`]: lock-free, allocation-free hand-over between the control thread and the
//!   other threads (a latest-value triple buffer and a drop-counting SPSC ring).
//! - [`recorder`]: an MCAP writer (JSON messages with JSON schemas, which Foxglove plots
//!   without plugins) on its own thread, flushed at least once a second.
//! - [`device`]: external devices over Zenoh (the master's device, the slave's robot) behind
//!   the `teleop::device` seams.
//! - [`net`]: zenoh configuration from the shared network flags; [`outbox`]: the control
//!   thread's lock-free path to a publisher thread; [`station`]: receive counters, summary
//!   pieces, burst logging, signals.
//! - [`skeleton`]: the station process around its control step (session, inputs, outputs,
//!   liveliness, heartbeat, recorder feeder, control thread, shutdown, summary pieces);
//!   [`probe`]: the `--latency-samples` probes and their CSV files; [`records`]: recorder
//!   channels as one field table each.
//!
//! The pure logic (state machine, link rule, receive gate, statistics) is the `teleop` crate.
//! The control thread only ever touches [`rt`], [`handover`] and `teleop`: none of them
//! allocate, block or do I/O in steady state. The recorder runs elsewhere.

pub mod device;
pub mod handover;
pub mod net;
pub mod outbox;
pub mod probe;
pub mod recorder;
pub mod records;
pub mod rt;
pub mod skeleton;
pub mod station;
