//! Every key expression of the system. No other file formats a key.
//!
//! Per-cell keys start with `shapeservo/{cell}`; the predictor serves many cells, so its
//! model keys start with `shapeservo/predictor/{predictor}`. Liveliness tokens are
//! `shapeservo/{cell}/alive/{role}/{node}`, so a node can watch one role of its cell.

use zenoh::key_expr::OwnedKeyExpr;
use zenoh::key_expr::format::{kedefine, keformat};

use crate::header::MessageKind;
use crate::ids::{CameraId, CellId, NodeId, PredictorId, RobotId};

kedefine!(
    pub observation_fmt: "shapeservo/${cell:*}/camera/${camera:*}/observation",
    pub marker_fmt: "shapeservo/${cell:*}/camera/${camera:*}/marker",
    pub robot_state_fmt: "shapeservo/${cell:*}/robot/${robot:*}/state",
    pub estop_fmt: "shapeservo/${cell:*}/robot/${robot:*}/estop",
    pub command_fmt: "shapeservo/${cell:*}/planner/command",
    pub target_fmt: "shapeservo/${cell:*}/planner/target",
    pub status_fmt: "shapeservo/${cell:*}/planner/status",
    pub prediction_fmt: "shapeservo/${cell:*}/predictor/prediction",
    pub world_fmt: "shapeservo/${cell:*}/@sim/world",
    pub sim_occluder_fmt: "shapeservo/${cell:*}/@sim/occluder",
    pub model_package_fmt: "shapeservo/predictor/${predictor:*}/model/package",
    pub model_active_fmt: "shapeservo/predictor/${predictor:*}/model/active",
    pub model_control_fmt: "shapeservo/predictor/${predictor:*}/model/control",
    pub alive_fmt: "shapeservo/${cell:*}/alive/${role:*}/${node:*}",
);

/// The role a node plays, as it appears in liveliness keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Camera,
    Robot,
    Planner,
    Predictor,
    Tool,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Camera => "camera",
            Role::Robot => "robot",
            Role::Planner => "planner",
            Role::Predictor => "predictor",
            Role::Tool => "tool",
        }
    }
}

/// Stands for "any value" in a key pattern.
const ANY: &str = "*";

// `keformat!` fails only if a value does not fit its `${name:*}` spec, i.e. if it holds a
// `/` or is empty or is not a valid key chunk. Every value passed here is a validated id,
// a `Role` name, or `*`, so failure means a bug in this module; it still surfaces as an
// error rather than a panic.
fn built(result: zenoh::Result<OwnedKeyExpr>) -> Result<OwnedKeyExpr, KeyError> {
    result.map_err(|e| KeyError(e.to_string()))
}

/// A key could not be built (a bug: ids are validated before they get here).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot build key expression: {0}")]
pub struct KeyError(String);

pub fn observation(cell: &CellId, camera: &CameraId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(observation_fmt::formatter(), cell = cell.as_str(), camera = camera.as_str()))
}

/// The camera edge's marker queryable (hand-eye calibration; `MarkerReply`).
pub fn marker(cell: &CellId, camera: &CameraId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(marker_fmt::formatter(), cell = cell.as_str(), camera = camera.as_str()))
}

/// Observations of every camera of `cell`.
pub fn observations(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(observation_fmt::formatter(), cell = cell.as_str(), camera = ANY))
}

pub fn robot_state(cell: &CellId, robot: &RobotId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(robot_state_fmt::formatter(), cell = cell.as_str(), robot = robot.as_str()))
}

/// States of every robot of `cell`.
pub fn robot_states(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(robot_state_fmt::formatter(), cell = cell.as_str(), robot = ANY))
}

pub fn estop(cell: &CellId, robot: &RobotId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(estop_fmt::formatter(), cell = cell.as_str(), robot = robot.as_str()))
}

/// The emergency-stop key of every robot of `cell`.
pub fn estops(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(estop_fmt::formatter(), cell = cell.as_str(), robot = ANY))
}

pub fn command(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(command_fmt::formatter(), cell = cell.as_str()))
}

pub fn target(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(target_fmt::formatter(), cell = cell.as_str()))
}

pub fn planner_status(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(status_fmt::formatter(), cell = cell.as_str()))
}

pub fn prediction(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(prediction_fmt::formatter(), cell = cell.as_str()))
}

/// Predictions for every cell, as the predictor's own subscribers see them.
pub fn predictions_all() -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(prediction_fmt::formatter(), cell = ANY))
}

pub fn world(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(world_fmt::formatter(), cell = cell.as_str()))
}

/// Where the sim world's occluder goes (`SimOccluder`), for scripted occlusions.
pub fn sim_occluder(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(sim_occluder_fmt::formatter(), cell = cell.as_str()))
}

pub fn model_package(predictor: &PredictorId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(model_package_fmt::formatter(), predictor = predictor.as_str()))
}

pub fn model_active(predictor: &PredictorId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(model_active_fmt::formatter(), predictor = predictor.as_str()))
}

/// The active model of every predictor.
pub fn model_active_all() -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(model_active_fmt::formatter(), predictor = ANY))
}

pub fn model_control(predictor: &PredictorId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(model_control_fmt::formatter(), predictor = predictor.as_str()))
}

/// The liveliness token of one node.
pub fn alive(cell: &CellId, role: Role, node: &NodeId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(alive_fmt::formatter(), cell = cell.as_str(), role = role.as_str(), node = node.as_str()))
}

/// Every liveliness token of one role in `cell`.
pub fn alive_role(cell: &CellId, role: Role) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(alive_fmt::formatter(), cell = cell.as_str(), role = role.as_str(), node = ANY))
}

/// Every liveliness token of `cell`.
pub fn alive_all(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(alive_fmt::formatter(), cell = cell.as_str(), role = ANY, node = ANY))
}

/// Every liveliness token of every cell.
pub fn alive_everywhere() -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(alive_fmt::formatter(), cell = ANY, role = ANY, node = ANY))
}

/// Everything shapeservo publishes except the sim ground truth: `@sim` is a verbatim
/// chunk, which Zenoh's `**` never matches, so that evaluation data stays out of
/// wildcard subscriptions unless asked for by [`world_all`].
pub fn everything() -> Result<OwnedKeyExpr, KeyError> {
    OwnedKeyExpr::autocanonize("shapeservo/**".to_owned()).map_err(|e| KeyError(e.to_string()))
}

/// Every `@sim` key of every cell: the ground truth and the occluder control.
pub fn sim_all() -> Result<OwnedKeyExpr, KeyError> {
    OwnedKeyExpr::autocanonize("shapeservo/*/@sim/**".to_owned()).map_err(|e| KeyError(e.to_string()))
}

/// The first chunk of every shapeservo key.
const ROOT: &str = "shapeservo";
/// The chunk after [`ROOT`] under which the predictor's model keys live, outside any cell.
const PREDICTOR_CHUNK: &str = "predictor";

/// Everything of one cell except its `@sim` keys (see [`everything`]).
pub fn cell_all(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    OwnedKeyExpr::autocanonize(format!("{ROOT}/{cell}/**")).map_err(|e| KeyError(e.to_string()))
}

/// The `@sim` keys of one cell.
pub fn cell_sim_all(cell: &CellId) -> Result<OwnedKeyExpr, KeyError> {
    OwnedKeyExpr::autocanonize(format!("{ROOT}/{cell}/@sim/**")).map_err(|e| KeyError(e.to_string()))
}

/// `key` moved to `cell`: its cell chunk (`shapeservo/<cell>/...`) replaced. Keys outside
/// any cell (the predictor's model keys, `shapeservo/predictor/...`, and verbatim `@`
/// chunks) and keys that are not shapeservo's come back unchanged.
pub fn remap_cell(key: &str, cell: &CellId) -> String {
    let mut parts: Vec<&str> = key.splitn(3, '/').collect();
    let cell = cell.to_string();
    if parts.len() == 3 && parts[0] == ROOT && parts[1] != PREDICTOR_CHUNK && !parts[1].starts_with('@') {
        parts[1] = &cell;
    }
    parts.join("/")
}

/// The sim ground truth of every cell.
pub fn world_all() -> Result<OwnedKeyExpr, KeyError> {
    built(keformat!(world_fmt::formatter(), cell = ANY))
}

/// What message a concrete key carries, or `None` if it is not a shapeservo data key.
/// Used by the tools to refuse unknown keys with a clear error.
pub fn message_kind_of(key: &zenoh::key_expr::keyexpr) -> Option<MessageKind> {
    let table: [(&dyn Fn() -> Result<OwnedKeyExpr, KeyError>, MessageKind); 11] = [
        (&|| built(keformat!(observation_fmt::formatter(), cell = ANY, camera = ANY)), MessageKind::Observation),
        (&|| built(keformat!(robot_state_fmt::formatter(), cell = ANY, robot = ANY)), MessageKind::RobotState),
        (&|| built(keformat!(estop_fmt::formatter(), cell = ANY, robot = ANY)), MessageKind::EmergencyStop),
        (&|| built(keformat!(command_fmt::formatter(), cell = ANY)), MessageKind::VelocityCommand),
        (&|| built(keformat!(target_fmt::formatter(), cell = ANY)), MessageKind::Target),
        (&|| built(keformat!(status_fmt::formatter(), cell = ANY)), MessageKind::PlannerStatus),
        (&|| built(keformat!(prediction_fmt::formatter(), cell = ANY)), MessageKind::Prediction),
        (&|| built(keformat!(world_fmt::formatter(), cell = ANY)), MessageKind::WorldState),
        (&|| built(keformat!(sim_occluder_fmt::formatter(), cell = ANY)), MessageKind::SimOccluder),
        (&|| built(keformat!(model_package_fmt::formatter(), predictor = ANY)), MessageKind::ModelPackage),
        (&|| built(keformat!(model_active_fmt::formatter(), predictor = ANY)), MessageKind::ActiveModel),
    ];
    table.iter().find_map(|(pattern, kind)| {
        pattern().ok().filter(|p| p.intersects(key)).map(|_| *kind)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> CellId {
        CellId::new("cell1").unwrap()
    }

    #[test]
    fn keys_follow_the_documented_plan() {
        let cam = CameraId::new("d455").unwrap();
        let robot = RobotId::new("ur5").unwrap();
        assert_eq!(observation(&cell(), &cam).unwrap().as_str(), "shapeservo/cell1/camera/d455/observation");
        assert_eq!(marker(&cell(), &cam).unwrap().as_str(), "shapeservo/cell1/camera/d455/marker");
        assert_eq!(robot_state(&cell(), &robot).unwrap().as_str(), "shapeservo/cell1/robot/ur5/state");
        assert_eq!(command(&cell()).unwrap().as_str(), "shapeservo/cell1/planner/command");
        assert_eq!(target(&cell()).unwrap().as_str(), "shapeservo/cell1/planner/target");
        assert_eq!(planner_status(&cell()).unwrap().as_str(), "shapeservo/cell1/planner/status");
        assert_eq!(prediction(&cell()).unwrap().as_str(), "shapeservo/cell1/predictor/prediction");
        assert_eq!(world(&cell()).unwrap().as_str(), "shapeservo/cell1/@sim/world");
        let p = PredictorId::new("gpu0").unwrap();
        assert_eq!(model_package(&p).unwrap().as_str(), "shapeservo/predictor/gpu0/model/package");
        assert_eq!(model_control(&p).unwrap().as_str(), "shapeservo/predictor/gpu0/model/control");
        let node = NodeId::new("planner-1").unwrap();
        assert_eq!(alive(&cell(), Role::Planner, &node).unwrap().as_str(), "shapeservo/cell1/alive/planner/planner-1");
    }

    #[test]
    fn wildcards_cover_their_concrete_keys() {
        let cam = CameraId::new("d455").unwrap();
        assert!(observations(&cell()).unwrap().includes(&observation(&cell(), &cam).unwrap()));
        let node = NodeId::new("p").unwrap();
        assert!(alive_role(&cell(), Role::Predictor).unwrap().includes(&alive(&cell(), Role::Predictor, &node).unwrap()));
        assert!(everything().unwrap().includes(&command(&cell()).unwrap()));
        assert!(!everything().unwrap().intersects(&world(&cell()).unwrap()));
        assert!(world_all().unwrap().includes(&world(&cell()).unwrap()));
        assert!(sim_all().unwrap().includes(&world(&cell()).unwrap()));
        assert!(sim_all().unwrap().includes(&sim_occluder(&cell()).unwrap()));
        assert!(!everything().unwrap().intersects(&sim_occluder(&cell()).unwrap()));
    }

    #[test]
    fn keys_classify_to_their_message() {
        let cam = CameraId::new("d455").unwrap();
        assert_eq!(message_kind_of(&observation(&cell(), &cam).unwrap()), Some(MessageKind::Observation));
        assert_eq!(message_kind_of(&command(&cell()).unwrap()), Some(MessageKind::VelocityCommand));
        assert_eq!(message_kind_of(&world(&cell()).unwrap()), Some(MessageKind::WorldState));
        let other = OwnedKeyExpr::autocanonize("demo/example".to_owned()).unwrap();
        assert_eq!(message_kind_of(&other), None);
    }
}
