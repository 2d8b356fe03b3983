//! Messages of every kind built from the input, NaN and out-of-range values included: `encode` succeeds exactly for the valid ones, and they decode to themselves (teleop_fuzz::wire::encode_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::wire::encode_target(data));
