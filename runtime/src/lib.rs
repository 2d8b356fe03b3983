//! Station runtime: the infrastructure that the master and slave stations share.
//!
//! - [`rt`]: a fixed-rate loop on absolute deadlines for a dedicated control thread, with
//!   optional SCHED_FIFO, mlockall and CPU pinning.
//! - [`handover`]: lock-free, allocation-free hand-over between the control thread and the
//!   other threads (a latest-value triple buffer and a drop-counting SPSC ring).
//! - [`teleop`]: the teleoperation state machine, clutch and watchdog, in pure code (time is
//!   passed in, never read); [`link`]: the link rule that tells a brief gap (coast) from a
//!   lost link (HOLD), with a budget that follows the hosts' measured stalls.
//! - [`recorder`]: an MCAP writer (JSON messages with JSON schemas, which Foxglove plots
//!   without plugins) on its own thread, flushed at least once a second.
//! - [`stats`]: latency histograms and the `{p50, p99, max}` summaries.
//! - [`net`]: zenoh configuration from the shared network flags; [`outbox`]: the control
//!   thread's lock-free path to a publisher thread; [`station`]: receive counters, summary
//!   pieces, burst logging, signals.
//!
//! The control thread only ever touches [`rt`], [`handover`], [`teleop`], [`link`] and [`stats`]: none of
//! them allocate, block or do I/O in steady state. The recorder runs elsewhere.

pub mod handover;
pub mod link;
pub mod net;
pub mod outbox;
pub mod recorder;
pub mod rt;
pub mod station;
pub mod stats;
pub mod teleop;

pub use recorder::{ChannelId, Recorder, RecorderHandle, read_recording, read_summary};
pub use rt::{LoopStats, RtLoop, RtSettings, StopFlag, Tick, apply_rt_settings};
pub use stats::{LatencyHistogram, Percentiles};
pub use teleop::{
    Clutch, LinkStatus, TeleopConfig, TeleopInput, TeleopMachine, TeleopState, Transition,
    TransitionReason,
};
