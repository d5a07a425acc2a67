//! Errors of the codec.

use crate::header::MessageKind;

/// Why a payload was rejected. Each variant names the check that failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("payload of {len} bytes is over the {max}-byte limit for this message")]
    TooLarge { len: usize, max: usize },
    #[error("payload is empty or truncated before the header")]
    Truncated,
    #[error("protocol version {found} is not supported (this build speaks {supported})")]
    UnknownVersion { found: u16, supported: u16 },
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    #[error("expected a {expected} message, got a {found} message")]
    WrongKind {
        expected: MessageKind,
        found: MessageKind,
    },
    #[error("malformed {kind} payload: {reason}")]
    Malformed { kind: MessageKind, reason: String },
    #[error("{count} trailing bytes after the {kind} message")]
    TrailingBytes { kind: MessageKind, count: usize },
    #[error("field {field}: expected {expected} entries, got {found}")]
    DimensionMismatch {
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("field {field}: {len} entries is over the limit of {max}")]
    TooMany {
        field: &'static str,
        len: usize,
        max: usize,
    },
    #[error("field {field} holds a NaN or infinite value")]
    NonFinite { field: &'static str },
    #[error("field {field}: {reason}")]
    BadValue { field: &'static str, reason: String },
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    /// A node never sends what it would itself reject.
    #[error("refusing to encode an invalid message: {0}")]
    Invalid(#[from] DecodeError),
    #[error("serialisation failed: {0}")]
    Serialize(String),
}
