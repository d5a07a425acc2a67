//! Sane size limits, and the checks every message's validation is built from.

use crate::error::DecodeError;

/// The control period Δt, s: the paper's 10 Hz loop (§VII-A). The planner's period, the
/// robot edge's tick and the in-process cell's tick all default to this one value.
pub const CONTROL_PERIOD_S: f64 = 0.1;
/// The paper's saturation |u_i| ≤ 0.01 m/s per axis (§VII-A, eq. 38), the default of the
/// planner's bounds and of the robot edge's speed limit.
pub const SATURATION_MPS: f64 = 0.01;

/// Largest ordinary message, bytes.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;
/// Largest model package, bytes.
pub const MAX_MODEL_BYTES: usize = 256 * 1024 * 1024;
/// Most points in one shape.
pub const MAX_POINTS: usize = 16_384;
/// Most entries in one feature vector.
pub const MAX_FEATURES: usize = 4_096;
/// Longest free-text field, bytes.
pub const MAX_TEXT: usize = 4_096;

pub(crate) fn check_len(field: &'static str, len: usize, max: usize) -> Result<(), DecodeError> {
    if len > max {
        Err(DecodeError::TooMany { field, len, max })
    } else {
        Ok(())
    }
}

pub(crate) fn check_dim(
    field: &'static str,
    expected: usize,
    found: usize,
) -> Result<(), DecodeError> {
    if expected != found {
        Err(DecodeError::DimensionMismatch {
            field,
            expected,
            found,
        })
    } else {
        Ok(())
    }
}

pub(crate) fn check_finite(field: &'static str, values: &[f64]) -> Result<(), DecodeError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DecodeError::NonFinite { field })
    }
}

pub(crate) fn check_points(field: &'static str, points: &[[f64; 3]]) -> Result<(), DecodeError> {
    if points.iter().flatten().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DecodeError::NonFinite { field })
    }
}
