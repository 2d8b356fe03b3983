//! Payloads at receive times through the slave station's setpoint gate: what passes is a finite, reachable, fresh setpoint (teleop_fuzz::slave::gate_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::slave::gate_target(data));
