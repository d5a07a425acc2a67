//! The wire protocol of shapeservo: message types, key expressions, the codec, validated
//! ids, and the Zenoh session options every node shares. No algorithm lives here.
//!
//! ```
//! use shapeservo_protocol::{decode, encode, Header, MessageKind, NodeId, EmergencyStop};
//! let stop = EmergencyStop {
//!     header: Header::new(MessageKind::EmergencyStop, 1, NodeId::new("operator").unwrap()),
//!     engage: true,
//!     reason: "cable snagged".into(),
//! };
//! let bytes = encode(&stop).unwrap();
//! let back: EmergencyStop = decode(&bytes).unwrap();
//! assert_eq!(back, stop);
//! ```

pub mod clock;
pub mod codec;
pub mod error;
pub mod header;
pub mod ids;
#[cfg(feature = "zenoh")]
pub mod keys;
pub mod limits;
pub mod messages;
#[cfg(feature = "samples")]
pub mod samples;
#[cfg(feature = "schema")]
pub mod schema;
#[cfg(feature = "zenoh")]
pub mod session;

pub use codec::{Message, Validate, decode, decode_to_json, encode, peek_kind};
pub use error::{DecodeError, EncodeError};
pub use header::{Header, MessageKind, PROTOCOL_VERSION, now_ns};
pub use ids::{CameraId, CellId, IdError, ModelId, NodeId, PredictorId, RobotId};
pub use messages::*;
