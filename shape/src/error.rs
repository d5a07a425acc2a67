//! The one error type of this crate.

use crate::ShapeKind;

/// Everything that can go wrong while building a spec, fitting, reconstructing or
/// registering. No function of this crate returns a NaN feature: it returns one of these.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// A spec field is out of range or inconsistent with another field.
    #[error("invalid feature spec: {0}")]
    InvalidSpec(String),

    /// Fewer points than the fit has unknowns (times the margin the spec demands).
    #[error("{points} points are too few for {unknowns} unknowns per coordinate (need at least {needed})")]
    TooFewPoints { points: usize, unknowns: usize, needed: usize },

    /// The number of points handed to the extractor differs from the spec's N.
    #[error("expected {expected} points, got {got}")]
    PointCount { expected: usize, got: usize },

    /// A feature buffer or feature vector has the wrong length.
    #[error("expected {expected} features, got {got}")]
    FeatureCount { expected: usize, got: usize },

    /// An input coordinate is NaN or infinite.
    #[error("input point {index} is not finite")]
    NonFiniteInput { index: usize },

    /// A fitted value came out non-finite (overflow in an extreme input); never returned as a feature.
    #[error("fit produced a non-finite value")]
    NonFiniteResult,

    /// An MLS window holds fewer points with non-zero weight than there are unknowns,
    /// so DᵀWD is singular (§III-B); enlarge the support radius or set a ridge.
    #[error("MLS window at node {node} has {weighted} weighted points, needs at least {needed}; enlarge the support radius or set a ridge")]
    MlsWindowTooSmall { node: usize, weighted: usize, needed: usize },

    /// A normal matrix (BᵀB, DᵀD or DᵀWD) is singular or too ill-conditioned to factor.
    #[error("normal matrix is singular or ill-conditioned ({context})")]
    Singular { context: &'static str },

    /// The polyline has zero length (all points coincide), so arc length is undefined.
    #[error("polyline has zero length")]
    DegeneratePolyline,

    /// The operation is not defined for this kind of shape.
    #[error("operation not available for {kind:?} features: {reason}")]
    Unsupported { kind: ShapeKind, reason: &'static str },

    /// A required calibration item (rigid template, surface sites) is missing or the wrong size.
    #[error("missing or mismatched calibration data: {0}")]
    Calibration(String),

    /// A helper argument is out of range (sample count, gate, ...).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}
