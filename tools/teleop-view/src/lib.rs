//! `teleop-view`: a live view of a teleoperation rig in a browser.
//!
//! A process of its own beside the stations: it subscribes to the rig's keys over Zenoh
//! (`teleop/<rig>/**`), builds what the page draws ([`model`]) and serves the page, the scene
//! and a WebSocket feed of frames over HTTP ([`server`]). The stations do nothing for it: it
//! is one more subscriber of what they already publish.
//!
//! What this crate must not do: publish on the rig's keys, declare a station's liveliness
//! token, or crash on any payload (bad ones are counted and shown).

pub mod model;
pub mod server;

pub use model::{Frame, Model, Refusal, Scene};
