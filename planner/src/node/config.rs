//! The node's configuration file: the planner core's configuration plus what
//! the Zenoh node needs to map wire messages onto it.

use std::path::Path;

use serde::{Deserialize, Serialize};
use shapeservo_protocol::FeatureSpecRef;

use crate::config::PlannerConfig;
use crate::error::PlannerError;
use crate::estimator::Jacobian;

/// Configuration of the `planner` node (JSON, `deny_unknown_fields`).
///
/// The tick rate and the command validity are the core's
/// `planner.control.period_s` and `planner.control.command_validity_s`, so
/// that the node and the core can never disagree about them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NodeConfig {
    /// The control core: control, estimator, MPC, exploration.
    pub planner: PlannerConfig,
    /// The feature specification every observation and target must carry.
    /// When absent, the spec of the first accepted target is locked in.
    pub feature_spec: Option<FeatureSpecRef>,
    /// Ĵ_0 as p rows of 3 (feature change per metre of end-effector motion).
    /// When absent, `planner.exploration` must be set and the core builds
    /// Ĵ_0 by its exploratory motion.
    pub initial_jacobian: Option<Vec<[f64; 3]>>,
    /// A robot state older than this at tick time is stale: the node holds
    /// still instead of planning from an old position, seconds.
    pub max_robot_state_age_s: f64,
    /// Flush the run log every this many ticks (1 = every tick).
    pub run_log_flush_every: u32,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            planner: PlannerConfig::default(),
            feature_spec: None,
            initial_jacobian: None,
            // Three periods of the paper's 10 Hz: one lost robot state is
            // tolerated, a stopped robot node is not.
            max_robot_state_age_s: 0.3,
            run_log_flush_every: 1,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> PlannerError {
    PlannerError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

impl NodeConfig {
    /// Reads and validates a JSON file.
    pub fn from_file(path: &Path) -> Result<Self, PlannerError> {
        let text = std::fs::read_to_string(path).map_err(|e| PlannerError::File {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Self::from_json(&text).map_err(|e| match e {
            PlannerError::File { reason, .. } => PlannerError::File {
                path: path.to_path_buf(),
                reason,
            },
            other => other,
        })
    }

    /// Parses and validates JSON text.
    pub fn from_json(text: &str) -> Result<Self, PlannerError> {
        let config: Self = serde_json::from_str(text).map_err(|e| PlannerError::File {
            path: "<json>".into(),
            reason: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every field and their consistency.
    pub fn validate(&self) -> Result<(), PlannerError> {
        self.planner.validate()?;
        if !(self.max_robot_state_age_s.is_finite() && self.max_robot_state_age_s > 0.0) {
            return Err(invalid("max_robot_state_age_s", "must be finite and > 0"));
        }
        if self.run_log_flush_every == 0 {
            return Err(invalid("run_log_flush_every", "must be at least 1"));
        }
        if let Some(spec) = &self.feature_spec
            && spec.dim == 0
        {
            return Err(invalid("feature_spec.dim", "must be at least 1"));
        }
        match &self.initial_jacobian {
            None if self.planner.exploration.is_none() => {
                return Err(invalid(
                    "initial_jacobian",
                    "required when planner.exploration is not set",
                ));
            }
            None => {}
            Some(rows) => {
                if rows.is_empty() {
                    return Err(invalid("initial_jacobian", "has no rows"));
                }
                if rows.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(invalid("initial_jacobian", "must be finite"));
                }
                if let Some(spec) = &self.feature_spec
                    && rows.len() != spec.dim as usize
                {
                    return Err(invalid(
                        "initial_jacobian",
                        format!(
                            "has {} rows but feature_spec.dim is {}",
                            rows.len(),
                            spec.dim
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Ĵ_0 as a matrix, if configured.
    pub fn initial_jacobian_matrix(&self) -> Option<Jacobian> {
        self.initial_jacobian.as_ref().map(|rows| {
            Jacobian::from_fn_generic(nalgebra::Dyn(rows.len()), nalgebra::U3, |i, j| rows[i][j])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with_j0() -> NodeConfig {
        NodeConfig {
            initial_jacobian: Some(vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
            ..NodeConfig::default()
        }
    }

    #[test]
    fn a_partial_file_fills_defaults() {
        let cfg =
            NodeConfig::from_json(r#"{ "initial_jacobian": [[1,0,0],[0,1,0],[0,0,1]] }"#).unwrap();
        assert_eq!(cfg.max_robot_state_age_s, 0.3);
        assert_eq!(cfg.initial_jacobian_matrix().unwrap().nrows(), 3);
        let back = NodeConfig::from_json(&serde_json::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn unknown_fields_and_bad_values_fail() {
        assert!(NodeConfig::from_json(r#"{ "initial_jacobian": [[1,0,0]], "rate": 5 }"#).is_err());
        assert!(
            NodeConfig::from_json(
                r#"{ "initial_jacobian": [[1,0,0]], "planner": { "control": { "periodd": 1 } } }"#
            )
            .is_err()
        );
        // Neither Ĵ_0 nor exploration.
        let err = NodeConfig::default().validate().unwrap_err();
        assert!(err.to_string().contains("initial_jacobian"), "{err}");
        let mut cfg = with_j0();
        cfg.feature_spec = Some(FeatureSpecRef { hash: 1, dim: 3 });
        assert!(cfg.validate().unwrap_err().to_string().contains("rows"));
        let mut cfg = with_j0();
        cfg.max_robot_state_age_s = f64::NAN;
        assert!(cfg.validate().is_err());
        let mut cfg = with_j0();
        cfg.run_log_flush_every = 0;
        assert!(cfg.validate().is_err());
        with_j0().validate().unwrap();
    }
}
