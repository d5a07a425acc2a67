//! The header every message starts with, and the kind tag that lets a decoder tell
//! messages apart without knowing the key they arrived on.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::ids::NodeId;

/// The wire protocol version this build speaks. Bump it on any change to a message layout.
pub const PROTOCOL_VERSION: u16 = 2;

/// Which message a payload holds. The discriminants are part of the wire format: never
/// reorder or reuse them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    Observation = 1,
    RobotState = 2,
    VelocityCommand = 3,
    Prediction = 4,
    Target = 5,
    PlannerStatus = 6,
    EmergencyStop = 7,
    WorldState = 8,
    ModelPackage = 9,
    ModelRequest = 10,
    ModelReply = 11,
    ActiveModel = 12,
    SimOccluder = 13,
    MarkerReply = 14,
}

impl MessageKind {
    pub const ALL: [MessageKind; 14] = [
        MessageKind::Observation,
        MessageKind::RobotState,
        MessageKind::VelocityCommand,
        MessageKind::Prediction,
        MessageKind::Target,
        MessageKind::PlannerStatus,
        MessageKind::EmergencyStop,
        MessageKind::WorldState,
        MessageKind::ModelPackage,
        MessageKind::ModelRequest,
        MessageKind::ModelReply,
        MessageKind::ActiveModel,
        MessageKind::SimOccluder,
        MessageKind::MarkerReply,
    ];

    pub fn from_u8(value: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|k| *k as u8 == value)
    }

    pub fn name(self) -> &'static str {
        match self {
            MessageKind::Observation => "Observation",
            MessageKind::RobotState => "RobotState",
            MessageKind::VelocityCommand => "VelocityCommand",
            MessageKind::Prediction => "Prediction",
            MessageKind::Target => "Target",
            MessageKind::PlannerStatus => "PlannerStatus",
            MessageKind::EmergencyStop => "EmergencyStop",
            MessageKind::WorldState => "WorldState",
            MessageKind::ModelPackage => "ModelPackage",
            MessageKind::ModelRequest => "ModelRequest",
            MessageKind::ModelReply => "ModelReply",
            MessageKind::ActiveModel => "ActiveModel",
            MessageKind::SimOccluder => "SimOccluder",
            MessageKind::MarkerReply => "MarkerReply",
        }
    }
}

impl std::fmt::Display for MessageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for MessageKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        if serializer.is_human_readable() {
            serializer.serialize_str(self.name())
        } else {
            serializer.serialize_u8(*self as u8)
        }
    }
}

impl<'de> Deserialize<'de> for MessageKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        if deserializer.is_human_readable() {
            let name = String::deserialize(deserializer)?;
            Self::ALL
                .into_iter()
                .find(|k| k.name() == name)
                .ok_or_else(|| serde::de::Error::custom(format!("unknown message kind {name:?}")))
        } else {
            let raw = u8::deserialize(deserializer)?;
            Self::from_u8(raw)
                .ok_or_else(|| serde::de::Error::custom(format!("unknown message kind {raw}")))
        }
    }
}

/// In JSON a kind is its name.
#[cfg(feature = "schema")]
impl schemars::JsonSchema for MessageKind {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "MessageKind".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
        schemars::json_schema!({ "type": "string", "enum": names })
    }
}

/// The first field of every message. `version` and `kind` come first on the wire so a
/// decoder can check both before it reads anything else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Header {
    pub version: u16,
    pub kind: MessageKind,
    /// Per-publisher sequence number. For the per-tick messages it is the control tick k.
    pub seq: u64,
    /// Wall-clock time of publication, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// The node that published the message.
    pub sender: NodeId,
}

impl Header {
    /// A header for a message of `kind`, stamped now.
    pub fn new(kind: MessageKind, seq: u64, sender: NodeId) -> Self {
        Self::at(kind, seq, sender, now_ns())
    }

    /// A header with an explicit stamp, for tests and replays.
    pub fn at(kind: MessageKind, seq: u64, sender: NodeId, stamp_ns: u64) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            kind,
            seq,
            stamp_ns,
            sender,
        }
    }
}

/// Wall-clock nanoseconds since the Unix epoch; 0 if the clock is before the epoch.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}
