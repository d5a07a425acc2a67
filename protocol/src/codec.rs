//! The one `encode` / `decode` pair. Payloads are postcard; every message starts with its
//! `Header`, whose first two fields (version, kind) are checked before anything else.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{DecodeError, EncodeError};
use crate::header::{Header, MessageKind, PROTOCOL_VERSION};
use crate::limits::MAX_MESSAGE_BYTES;
use crate::messages::*;

/// Semantic checks of a decoded message: dimensions, finiteness, sizes.
pub trait Validate {
    fn validate(&self) -> Result<(), DecodeError>;
}

/// A message that travels between nodes.
pub trait Message: Serialize + DeserializeOwned + Validate {
    const KIND: MessageKind;
    /// Payloads over this size are rejected before decoding.
    const MAX_BYTES: usize = MAX_MESSAGE_BYTES;
    fn header(&self) -> &Header;
}

/// Encodes `msg` after validating it, so a node never sends what a peer would reject.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    msg.validate()?;
    let header = msg.header();
    if header.kind != M::KIND {
        return Err(EncodeError::Invalid(DecodeError::WrongKind {
            expected: M::KIND,
            found: header.kind,
        }));
    }
    if header.version != PROTOCOL_VERSION {
        return Err(EncodeError::Invalid(DecodeError::UnknownVersion {
            found: header.version,
            supported: PROTOCOL_VERSION,
        }));
    }
    let bytes = postcard::to_stdvec(msg).map_err(|e| EncodeError::Serialize(e.to_string()))?;
    if bytes.len() > M::MAX_BYTES {
        return Err(EncodeError::Invalid(DecodeError::TooLarge {
            len: bytes.len(),
            max: M::MAX_BYTES,
        }));
    }
    Ok(bytes)
}

/// Reads the version and kind at the front of a payload.
pub fn peek_kind(bytes: &[u8]) -> Result<MessageKind, DecodeError> {
    let (version, rest): (u16, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|_| DecodeError::Truncated)?;
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnknownVersion {
            found: version,
            supported: PROTOCOL_VERSION,
        });
    }
    let raw = *rest.first().ok_or(DecodeError::Truncated)?;
    MessageKind::from_u8(raw).ok_or(DecodeError::UnknownKind(raw))
}

/// Decodes and validates one message of type `M`.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    if bytes.len() > M::MAX_BYTES {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            max: M::MAX_BYTES,
        });
    }
    let found = peek_kind(bytes)?;
    if found != M::KIND {
        return Err(DecodeError::WrongKind {
            expected: M::KIND,
            found,
        });
    }
    let (msg, rest): (M, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| DecodeError::Malformed {
            kind: M::KIND,
            reason: e.to_string(),
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes {
            kind: M::KIND,
            count: rest.len(),
        });
    }
    msg.validate()?;
    Ok(msg)
}

fn to_json<M: Message>(bytes: &[u8]) -> Result<serde_json::Value, DecodeError> {
    let msg: M = decode(bytes)?;
    serde_json::to_value(&msg).map_err(|e| DecodeError::Malformed {
        kind: M::KIND,
        reason: format!("not representable as JSON: {e}"),
    })
}

/// Decodes any shapeservo message to JSON, for people (`shapeservo topic echo`).
/// Inline model packages are summarised by their length instead of printed byte by byte.
pub fn decode_to_json(bytes: &[u8]) -> Result<(MessageKind, serde_json::Value), DecodeError> {
    let kind = peek_kind(bytes)?;
    let mut value = match kind {
        MessageKind::Observation => to_json::<Observation>(bytes),
        MessageKind::RobotState => to_json::<RobotState>(bytes),
        MessageKind::VelocityCommand => to_json::<VelocityCommand>(bytes),
        MessageKind::Prediction => to_json::<Prediction>(bytes),
        MessageKind::Target => to_json::<Target>(bytes),
        MessageKind::PlannerStatus => to_json::<PlannerStatus>(bytes),
        MessageKind::EmergencyStop => to_json::<EmergencyStop>(bytes),
        MessageKind::WorldState => to_json::<WorldState>(bytes),
        MessageKind::ModelPackage => to_json::<ModelPackage>(bytes),
        MessageKind::ModelRequest => to_json::<ModelRequest>(bytes),
        MessageKind::ModelReply => to_json::<ModelReply>(bytes),
        MessageKind::ActiveModel => to_json::<ActiveModel>(bytes),
        MessageKind::SimOccluder => to_json::<SimOccluder>(bytes),
        MessageKind::MarkerReply => to_json::<MarkerReply>(bytes),
    }?;
    summarise_blobs(&mut value);
    Ok((kind, value))
}

/// Replaces long byte arrays (`package`, `snapshot`) with their length.
fn summarise_blobs(value: &mut serde_json::Value) {
    match value {
        serde_json::Value::Object(map) => {
            for (key, field) in map.iter_mut() {
                let is_blob = matches!(key.as_str(), "package" | "snapshot");
                if let (true, serde_json::Value::Array(items)) = (is_blob, &*field) {
                    *field = serde_json::json!({ "bytes": items.len() });
                } else {
                    summarise_blobs(field);
                }
            }
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(summarise_blobs),
        _ => {}
    }
}
