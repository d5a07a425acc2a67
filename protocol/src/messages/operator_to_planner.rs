//! Operator → planner: the target shape.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::limits::{MAX_FEATURES, MAX_POINTS};

/// The desired feature vector s*, fitted with the same spec as the observations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Target {
    pub header: Header,
    pub feature_spec: crate::messages::FeatureSpecRef,
    pub features: Vec<f64>,
    /// The points s* was fitted from, if known (for display and evaluation).
    pub points: Vec<[f64; 3]>,
    /// The frame of `points`.
    pub frame: crate::messages::Frame,
    /// Convergence threshold on ‖s* − s_k‖; the planner's configured one when absent.
    pub tolerance: Option<f64>,
}

impl Validate for Target {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("features", self.features.len(), MAX_FEATURES)?;
        crate::limits::check_len("points", self.points.len(), MAX_POINTS)?;
        crate::limits::check_dim("features", self.feature_spec.dim as usize, self.features.len())?;
        crate::limits::check_finite("features", &self.features)?;
        crate::limits::check_points("points", &self.points)?;
        if let Some(tol) = self.tolerance {
            crate::limits::check_finite("tolerance", &[tol])?;
            if tol <= 0.0 {
                return Err(DecodeError::BadValue {
                    field: "tolerance",
                    reason: format!("must be positive, got {tol}"),
                });
            }
        }
        Ok(())
    }
}

impl Message for Target {
    const KIND: MessageKind = MessageKind::Target;
    fn header(&self) -> &Header {
        &self.header
    }
}
