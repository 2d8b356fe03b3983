//! What the fuzz targets in `fuzz_targets/` check: one function per target, so that a
//! target file is one line and a crash's stack names the invariant that broke.
//!
//! - [`wire`]: `protocol::decode`, every `decode_as::<T>`, and `encode`;
//! - [`slave`]: the slave's setpoint gate, and the whole receive path into the control core;
//! - [`config`]: the stations' TOML configs;
//! - [`relay`]: the impairment relay's profiles, settings and control channel.
//!
//! Not a member of the main workspace (see `Cargo.toml`); `README.md` says how to run it.

pub mod bytes;
pub mod config;
pub mod relay;
pub mod slave;
pub mod wire;

/// `master-station/src/config.rs`, compiled here: the binary crate exports no library.
#[path = "../../master-station/src/config.rs"]
#[allow(dead_code, unused_imports, clippy::all)]
pub mod master_config;

/// `slave-station/src/config.rs`, compiled here: the binary crate exports no library.
#[path = "../../slave-station/src/config.rs"]
#[allow(dead_code, unused_imports, clippy::all)]
pub mod slave_config;
