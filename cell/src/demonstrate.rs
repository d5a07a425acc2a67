//! Demonstrating a target as an operator would: on a private copy of the world, move the
//! gripper by an offset at the saturation speed and take what the camera edge makes of the
//! view there, clear of any occluder.

use anyhow::Context;
use nalgebra::Vector3;
use shapeservo_edge_camera::node::{CameraPipeline, NodeConfig};
use shapeservo_edge_camera::pipeline::render_world;
use shapeservo_protocol::Observation;
use shapeservo_protocol::limits::SATURATION_MPS;
use shapeservo_sim::{Camera, OccluderState, Scenario, World};

/// The start and the demonstrated target, as the camera edge and the sim saw them.
#[derive(Debug, Clone)]
pub struct Demonstration {
    /// The camera edge's observation at the start and at the target (both usable).
    pub start: Observation,
    pub target: Observation,
    /// Where the gripper started and where the demonstration put it, m.
    pub r_start_m: [f64; 3],
    pub r_target_m: [f64; 3],
    /// The object's true points (camera frame) at the start and at the target.
    pub start_points: Vec<[f64; 3]>,
    pub target_points: Vec<[f64; 3]>,
}

impl Demonstration {
    /// ‖s* − s_0‖.
    pub fn initial_error(&self) -> f64 {
        crate::distance(&self.target.features, &self.start.features)
    }
}

/// Moves the gripper of a fresh world of `sim` by `offset_m` in straight steps of at most
/// the saturation speed over `period_s`, then holds it for one period, and observes every
/// frame with a camera edge configured by `camera`. Fails when the camera edge cannot see
/// the object at either end, or when the world stops the gripper short of the offset (a
/// workspace wall).
pub fn demonstrate(sim: &Scenario, camera: &NodeConfig, offset_m: Vector3<f64>, period_s: f64) -> anyhow::Result<Demonstration> {
    anyhow::ensure!(period_s.is_finite() && period_s > 0.0, "the period must be positive, got {period_s}");
    anyhow::ensure!(offset_m.iter().all(|v| v.is_finite()), "the demonstrated offset is not finite");
    let mut world = World::new(sim)?;
    let view = Camera::new(sim)?;
    let mut pipeline = CameraPipeline::new(camera)?;
    let mut seq = 0;
    let mut observe = |world: &World| -> anyhow::Result<(Observation, Vec<[f64; 3]>)> {
        seq += 1;
        let (frame, truth) = render_world(&view, world, &OccluderState::absent(), seq)?;
        let obs = pipeline.process(seq, &frame)?;
        anyhow::ensure!(obs.usable, "the camera edge cannot see the {:?} at the demonstrated pose", sim.kind());
        Ok((obs, truth.points_camera.iter().map(|p| [p.x, p.y, p.z]).collect()))
    };
    let (start, start_points) = observe(&world)?;
    let r_start = world.gripper_position();
    let steps = (offset_m.amax() / (SATURATION_MPS * period_s)).ceil().max(1.0) as usize;
    let velocity = offset_m / (steps as f64 * period_s);
    for _ in 0..steps {
        world.step(velocity, period_s).context("the world could not follow the demonstration")?;
        observe(&world)?;
    }
    world.step(Vector3::zeros(), period_s).context("the world could not settle at the demonstrated pose")?;
    let (target, target_points) = observe(&world)?;
    let r_target = world.gripper_position();
    anyhow::ensure!(
        (r_target - r_start - offset_m).amax() < 1e-3,
        "the gripper could not reach the demonstrated offset (a workspace wall?): it moved {:?}",
        (r_target - r_start).as_slice()
    );
    Ok(Demonstration {
        start,
        target,
        r_start_m: [r_start.x, r_start.y, r_start.z],
        r_target_m: [r_target.x, r_target.y, r_target.z],
        start_points,
        target_points,
    })
}
