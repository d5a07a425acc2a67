//! The one error type of this library.

use thiserror::Error;

/// Everything that can go wrong in the planner's math core.
#[derive(Debug, Error)]
pub enum PlannerError {
    /// A configuration value is out of its valid range.
    #[error("invalid config: {field}: {reason}")]
    InvalidConfig {
        /// Dotted path of the offending field.
        field: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// A vector or matrix has the wrong size.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        /// Which input.
        what: &'static str,
        /// Expected length or row count.
        expected: usize,
        /// Actual length or row count.
        got: usize,
    },
    /// An input holds NaN or an infinity.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// The QP solver could not be built or its data could not be updated.
    #[error("QP solver setup failed: {0}")]
    Solver(String),
    /// The exploratory motion could not finish or gave a degenerate Jacobian.
    #[error("exploration failed: {0}")]
    Exploration(String),
    /// The node's transport (Zenoh session, key, publisher) failed.
    #[error("transport: {0}")]
    Transport(String),
    /// A file (node config, run log) could not be read or written.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// Checks that every entry is finite.
pub(crate) fn ensure_finite<'a>(
    values: impl IntoIterator<Item = &'a f64>,
    what: &'static str,
) -> Result<(), PlannerError> {
    if values.into_iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(PlannerError::NonFinite { what })
    }
}

/// Checks a length.
pub(crate) fn ensure_dim(
    got: usize,
    expected: usize,
    what: &'static str,
) -> Result<(), PlannerError> {
    if got == expected {
        Ok(())
    } else {
        Err(PlannerError::Dimension {
            what,
            expected,
            got,
        })
    }
}
