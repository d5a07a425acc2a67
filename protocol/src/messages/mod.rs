//! Message types, one file per direction of travel: the file name says who talks to whom.

pub mod camera_to_operator;
pub mod camera_to_planner;
pub mod model;
pub mod operator_to_planner;
pub mod operator_to_robot;
pub mod planner_to_operator;
pub mod planner_to_robot;
pub mod predictor_to_camera;
pub mod robot_to_planner;
pub mod operator_to_sim;
pub mod sim_to_camera;

pub use camera_to_operator::MarkerReply;
pub use camera_to_planner::{FeatureSpecRef, FilledFrom, Frame, Observation};
pub use model::{ActiveModel, ModelAction, ModelInfo, ModelPackage, ModelReply, ModelRequest};
pub use operator_to_planner::Target;
pub use operator_to_robot::EmergencyStop;
pub use planner_to_operator::{FallbackState, PlannerState, PlannerStatus, SolverOutcome};
pub use planner_to_robot::VelocityCommand;
pub use predictor_to_camera::Prediction;
pub use robot_to_planner::{RobotMode, RobotState, SafetyCounters, SafetyEvent};
pub use operator_to_sim::{OccluderRect, SimOccluder};
pub use sim_to_camera::{SimObject, WorldState};
