//! TOML text as a master station config: parse, round trip, validate, the public loader agrees, and a valid config builds the core (teleop_fuzz::config::master_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::config::master_target(data));
