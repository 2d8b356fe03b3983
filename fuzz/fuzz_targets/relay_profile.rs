//! TOML text as an impairment relay profile, then KEY=VALUE settings: what is accepted is valid and can be run (teleop_fuzz::relay::profile_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::relay::profile_target(data));
