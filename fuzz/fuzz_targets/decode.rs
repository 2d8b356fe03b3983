//! `protocol::decode` on any bytes: never panics; what it accepts is valid, round-trips and is strict; every `decode_as` agrees (teleop_fuzz::wire::decode_target).

#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| teleop_fuzz::wire::decode_target(data));
