//! Operator ↔ predictor: model packages, hot swap and rollback.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::ids::ModelId;
use crate::limits::{MAX_MODEL_BYTES, MAX_TEXT};

/// What a model package says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ModelInfo {
    pub id: ModelId,
    /// SHA-256 of the package's weights, lowercase hex.
    pub sha256: String,
    /// Object kind the model was trained for (`centerline`, `contour`, `surface`).
    pub object_kind: String,
    /// Points per shape, N.
    pub n_points: u32,
    /// Validation error recorded at training time, metres per point.
    pub validation_error_m: f64,
}

impl ModelInfo {
    fn validate(&self) -> Result<(), DecodeError> {
        if self.sha256.len() != 64 || !self.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(DecodeError::BadValue {
                field: "sha256",
                reason: "must be 64 hex digits".into(),
            });
        }
        crate::limits::check_len("object_kind", self.object_kind.len(), MAX_TEXT)?;
        crate::limits::check_finite("validation_error_m", &[self.validation_error_m])
    }
}

/// A whole model package, put on the model key for hot swap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ModelPackage {
    pub header: Header,
    pub model: ModelId,
    /// The package file's bytes, as written by `shapeservo train`.
    pub package: Vec<u8>,
}

impl Validate for ModelPackage {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("package", self.package.len(), MAX_MODEL_BYTES)
    }
}

impl Message for ModelPackage {
    const KIND: MessageKind = MessageKind::ModelPackage;
    const MAX_BYTES: usize = MAX_MODEL_BYTES + 4096;
    fn header(&self) -> &Header {
        &self.header
    }
}

/// An operation on the predictor's model registry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum ModelAction {
    /// Load a package from a path on the predictor's machine.
    Load { path: String },
    /// Verify and activate a package sent inline.
    Push { package: Vec<u8> },
    /// Re-activate the previously active model.
    Rollback,
    /// List the active and previous models.
    List,
}

/// A query to the predictor's model queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ModelRequest {
    pub header: Header,
    pub action: ModelAction,
}

impl Validate for ModelRequest {
    fn validate(&self) -> Result<(), DecodeError> {
        match &self.action {
            ModelAction::Load { path } => crate::limits::check_len("path", path.len(), MAX_TEXT),
            ModelAction::Push { package } => {
                crate::limits::check_len("package", package.len(), MAX_MODEL_BYTES)
            }
            ModelAction::Rollback | ModelAction::List => Ok(()),
        }
    }
}

impl Message for ModelRequest {
    const KIND: MessageKind = MessageKind::ModelRequest;
    const MAX_BYTES: usize = MAX_MODEL_BYTES + 4096;
    fn header(&self) -> &Header {
        &self.header
    }
}

/// The predictor's answer to a `ModelRequest`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ModelReply {
    pub header: Header,
    pub ok: bool,
    /// Why a request failed, or what it did.
    pub message: String,
    pub active: Option<ModelInfo>,
    pub previous: Option<ModelInfo>,
}

impl Validate for ModelReply {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("message", self.message.len(), MAX_TEXT)?;
        for info in self.active.iter().chain(self.previous.iter()) {
            info.validate()?;
        }
        Ok(())
    }
}

impl Message for ModelReply {
    const KIND: MessageKind = MessageKind::ModelReply;
    fn header(&self) -> &Header {
        &self.header
    }
}

/// Announced (and kept as the latest value) each time the serving model changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct ActiveModel {
    pub header: Header,
    pub info: ModelInfo,
    /// Device the model runs on (`cpu`, `cuda:0`).
    pub device: String,
}

impl Validate for ActiveModel {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("device", self.device.len(), MAX_TEXT)?;
        self.info.validate()
    }
}

impl Message for ActiveModel {
    const KIND: MessageKind = MessageKind::ActiveModel;
    fn header(&self) -> &Header {
        &self.header
    }
}
