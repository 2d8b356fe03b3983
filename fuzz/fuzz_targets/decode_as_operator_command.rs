//! `protocol::decode_as::<Command>` (a numbered operator command: session, seq, sent_ns, command; kind `OperatorCommand`) on any bytes: never panics, agrees with `decode`, and what it accepts is valid and round-trips (teleop_fuzz::wire::decode_as_target).

#![no_main]

libfuzzer_sys::fuzz_target!(
    |data: &[u8]| teleop_fuzz::wire::decode_as_target::<protocol::Command>(data)
);
