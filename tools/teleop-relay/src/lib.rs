//! `teleop-relay`: an impairment relay for the teleoperation link.
//!
//! It sits between two zenoh peers and forwards their link, TCP (cut into zenoh's batches, or
//! TLS records) or UDP (one datagram per batch), putting a seeded, repeatable impairment on
//! each direction: delay, jitter, random and burst loss, duplication and reordering (UDP), a
//! rate limit, and outages (silent partitions or resets), on a schedule or on cue. The
//! stations run over it unchanged: only the endpoint one of them dials points at the relay.
//!
//! - [`model`]: what happens to one chunk (pure, seeded, no clock).
//! - [`profile`]: profiles (TOML files, shipped presets), checked field by field.
//! - [`link`]: the state the relay's threads share, and its counters.
//! - [`tcp`], [`udp`]: the two relays.
//! - [`control`]: the timeline and the control channel.
//! - [`endpoint`]: `tcp/HOST:PORT` and friends.
//!
//! What it must not do: it is no zenoh peer (it never parses more of zenoh than the TCP length
//! prefix), it never drops or reorders bytes of a stream, and it runs no real-time code: its
//! threads are plain blocking threads, its timing error is reported, not hidden.

pub mod control;
pub mod endpoint;
pub mod link;
pub mod model;
pub mod profile;
pub mod tcp;
pub mod udp;
