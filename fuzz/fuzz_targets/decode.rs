//! Any byte string given to the decoder yields a message or a typed error, never a panic,
//! and whatever decodes re-encodes to the same bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shapeservo_protocol::{MessageKind, Observation, VelocityCommand, decode, decode_to_json, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok((kind, _json)) = decode_to_json(data) {
        match kind {
            MessageKind::Observation => {
                let msg: Observation = decode(data).expect("decoded once");
                assert_eq!(encode(&msg).expect("valid message encodes"), data);
            }
            MessageKind::VelocityCommand => {
                let msg: VelocityCommand = decode(data).expect("decoded once");
                assert_eq!(encode(&msg).expect("valid message encodes"), data);
            }
            _ => {}
        }
    }
});
