//! Any byte string given to the decoder yields a message or a typed error, never a panic;
//! whatever decodes encodes again, and that encoding decodes to the same message.
//!
//! The bytes themselves need not come back: postcard accepts overlong varints (`ff ff ff 00`
//! for `ff ff 7f`), so one message has several valid encodings and `encode` writes the
//! shortest.
#![no_main]

use libfuzzer_sys::fuzz_target;
use shapeservo_protocol::{
    ActiveModel, EmergencyStop, MarkerReply, Message, MessageKind, ModelPackage, ModelReply, ModelRequest, Observation,
    PlannerStatus, Prediction, RobotState, SimOccluder, Target, VelocityCommand, WorldState, decode, decode_to_json, encode,
};

fn round_trip<M: Message + PartialEq + std::fmt::Debug>(data: &[u8]) {
    let msg: M = decode(data).expect("decode_to_json accepted these bytes");
    let bytes = encode(&msg).expect("a decoded message encodes");
    assert!(bytes.len() <= data.len(), "the canonical encoding is never longer");
    let again: M = decode(&bytes).expect("an encoded message decodes");
    assert_eq!(again, msg);
}

fuzz_target!(|data: &[u8]| {
    let Ok((kind, _json)) = decode_to_json(data) else { return };
    match kind {
        MessageKind::Observation => round_trip::<Observation>(data),
        MessageKind::RobotState => round_trip::<RobotState>(data),
        MessageKind::VelocityCommand => round_trip::<VelocityCommand>(data),
        MessageKind::Prediction => round_trip::<Prediction>(data),
        MessageKind::Target => round_trip::<Target>(data),
        MessageKind::PlannerStatus => round_trip::<PlannerStatus>(data),
        MessageKind::EmergencyStop => round_trip::<EmergencyStop>(data),
        MessageKind::WorldState => round_trip::<WorldState>(data),
        MessageKind::ModelPackage => round_trip::<ModelPackage>(data),
        MessageKind::ModelRequest => round_trip::<ModelRequest>(data),
        MessageKind::ModelReply => round_trip::<ModelReply>(data),
        MessageKind::ActiveModel => round_trip::<ActiveModel>(data),
        MessageKind::SimOccluder => round_trip::<SimOccluder>(data),
        MessageKind::MarkerReply => round_trip::<MarkerReply>(data),
    }
});
