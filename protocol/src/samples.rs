//! One valid sample of every message, for tests, benches, fuzzing and documentation
//! (feature `samples`). Test fixtures: every literal in them is valid by inspection, and
//! a mistake in one panics.

// Samples are built from constant literals that are valid by inspection.
#![allow(clippy::expect_used)]

use crate::header::{Header, MessageKind};
use crate::ids::{CameraId, ModelId, NodeId, RobotId};
use crate::messages::*;

fn node(name: &str) -> NodeId {
    NodeId::new(name).expect("valid literal id")
}

fn header(kind: MessageKind, seq: u64, sender: &str) -> Header {
    Header::at(kind, seq, node(sender), 1_700_000_000_000_000_000 + seq)
}

fn model_id() -> ModelId {
    ModelId::new("spn-centerline-1").expect("valid literal id")
}

/// A 64-point observation as the camera publishes it, a third of it filled from a
/// prediction.
pub fn observation(n_points: usize, feature_dim: usize) -> Observation {
    let points = (0..n_points)
        .map(|i| {
            let t = i as f64 / (n_points.max(2) - 1) as f64;
            [0.3 * t, 0.05 * (6.0 * t).sin(), 0.8 + 0.02 * t]
        })
        .collect();
    let visible = (0..n_points).map(|i| i % 3 != 0).collect();
    Observation {
        frame: crate::Frame::Camera,
        header: header(MessageKind::Observation, 42, "camera-d455"),
        camera: CameraId::new("d455").expect("valid literal id"),
        capture_stamp_ns: 1_700_000_000_000_000_000,
        usable: true,
        points,
        visible,
        filled_from: FilledFrom::Prediction {
            model: model_id(),
            seq: 42,
        },
        feature_spec: FeatureSpecRef {
            hash: 0x5eed_f00d,
            dim: feature_dim as u32,
        },
        features: (0..feature_dim).map(|i| i as f64 * 0.01 - 0.05).collect(),
    }
}

pub fn robot_state() -> RobotState {
    RobotState {
        header: header(MessageKind::RobotState, 42, "robot-ur5"),
        robot: RobotId::new("ur5").expect("valid literal id"),
        mode: RobotMode::Running,
        position_m: [0.4, -0.1, 0.3],
        applied_velocity_mps: [0.01, 0.0, -0.005],
        last_command_seq: Some(41),
        safety: SafetyCounters {
            clamped: 3,
            ..SafetyCounters::default()
        },
        events: vec![SafetyEvent::Clamped],
    }
}

pub fn velocity_command() -> VelocityCommand {
    VelocityCommand {
        header: header(MessageKind::VelocityCommand, 42, "planner"),
        velocity_mps: vec![0.01, -0.002, 0.0],
        valid_until_ns: 1_700_000_000_200_000_000,
        observation_seq: 42,
    }
}

pub fn prediction(n_points: usize) -> Prediction {
    Prediction {
        frame: crate::Frame::Camera,
        header: header(MessageKind::Prediction, 42, "predictor-gpu0"),
        for_seq: 43,
        from_seq: 42,
        model: model_id(),
        points: observation(n_points, 1).points,
        latency_us: 2_100,
    }
}

pub fn target(feature_dim: usize) -> Target {
    Target {
        frame: crate::Frame::Camera,
        header: header(MessageKind::Target, 1, "operator"),
        feature_spec: FeatureSpecRef {
            hash: 0x5eed_f00d,
            dim: feature_dim as u32,
        },
        features: vec![0.1; feature_dim],
        points: vec![[0.0, 0.0, 0.8]],
        tolerance: Some(0.01),
    }
}

pub fn planner_status() -> PlannerStatus {
    PlannerStatus {
        header: header(MessageKind::PlannerStatus, 42, "planner"),
        state: PlannerState::Servoing,
        error_norm: Some(0.12),
        q3: 14.5,
        fallback: FallbackState::None,
        blind_for_s: 0.0,
        solver: SolverOutcome::Solved,
        solve_time_us: 150,
        tick_time_us: 400,
        safe_actions: 0,
        rejected_observations: 1,
        predictor_model: Some(model_id()),
    }
}

pub fn emergency_stop() -> EmergencyStop {
    EmergencyStop {
        header: header(MessageKind::EmergencyStop, 1, "operator"),
        engage: true,
        reason: "operator pressed stop".into(),
    }
}

pub fn world_state() -> WorldState {
    WorldState {
        header: header(MessageKind::WorldState, 42, "robot-sim"),
        object: SimObject::Cable,
        sim_time_s: 4.2,
        snapshot: vec![1, 2, 3, 4],
        gripper_m: [0.4, 0.0, 0.3],
        nodes: observation(16, 1).points,
        workspace_violation: false,
    }
}

pub fn sim_occluder() -> SimOccluder {
    SimOccluder {
        header: header(MessageKind::SimOccluder, 9, "operator-cli"),
        occluder: Some(OccluderRect { center_m: [0.65, -0.05, 0.42], width_m: 0.075, height_m: 0.075 }),
    }
}

pub fn marker_reply() -> MarkerReply {
    MarkerReply {
        header: header(MessageKind::MarkerReply, 4, "camera-edge"),
        position_m: Some([0.02, -0.01, 0.71]),
        frames: 5,
        found: 5,
        spread_m: 0.0004,
        message: String::new(),
    }
}

pub fn model_info() -> ModelInfo {
    ModelInfo {
        id: model_id(),
        sha256: "ab".repeat(32),
        object_kind: "centerline".into(),
        n_points: 64,
        validation_error_m: 0.0012,
    }
}

pub fn model_package() -> ModelPackage {
    ModelPackage {
        header: header(MessageKind::ModelPackage, 1, "operator"),
        model: model_id(),
        package: vec![7; 1024],
    }
}

pub fn model_request() -> ModelRequest {
    ModelRequest {
        header: header(MessageKind::ModelRequest, 1, "operator"),
        action: ModelAction::Load {
            path: "/models/spn.ssmodel".into(),
        },
    }
}

pub fn model_reply() -> ModelReply {
    ModelReply {
        header: header(MessageKind::ModelReply, 1, "predictor-gpu0"),
        ok: true,
        message: "activated".into(),
        active: Some(model_info()),
        previous: None,
    }
}

pub fn active_model() -> ActiveModel {
    ActiveModel {
        header: header(MessageKind::ActiveModel, 1, "predictor-gpu0"),
        info: model_info(),
        device: "cpu".into(),
    }
}

/// Every sample, encoded, for fuzz seeds and the never-panics property test.
pub fn all_encoded() -> Vec<Vec<u8>> {
    use crate::codec::encode;
    [
        encode(&observation(64, 18)),
        encode(&robot_state()),
        encode(&velocity_command()),
        encode(&prediction(64)),
        encode(&target(18)),
        encode(&planner_status()),
        encode(&emergency_stop()),
        encode(&world_state()),
        encode(&model_package()),
        encode(&model_request()),
        encode(&model_reply()),
        encode(&active_model()),
        encode(&sim_occluder()),
        encode(&marker_reply()),
    ]
    .into_iter()
    .map(|r| r.expect("samples are valid"))
    .collect()
}
