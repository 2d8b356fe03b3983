//! Command lines on the relay's control channel: one-line answers, and the link never holds an impairment it cannot run (teleop_fuzz::relay::control_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::relay::control_target(data));
