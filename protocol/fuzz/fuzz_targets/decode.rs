//! Fuzz target: `decode` must never panic, and whatever it accepts must be
//! a valid message that encodes again and decodes to itself.

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(message) = protocol::decode(data) {
        let mut buf = [0u8; protocol::MAX_MESSAGE_LEN];
        let n = match protocol::encode(&message, &mut buf) {
            Ok(n) => n,
            Err(e) => panic!("decoded message does not encode: {e}"),
        };
        assert_eq!(protocol::decode(&buf[..n]), Ok(message));
    }
});
