//! A script of payloads (raw, valid-looking, replayed, bit-flipped, truncated, extreme) through the slave's gate, playout and control core: no commanded motion outside the joint limits, the rate limits or the workspace, no setpoint applied twice, no panic (teleop_fuzz::slave::receive_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::slave::receive_target(data));
