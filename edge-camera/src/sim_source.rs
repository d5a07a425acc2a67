//! Frames from the simulated world and its virtual D455 (the `sim` crate),
//! with the ground truth of each frame kept for evaluation.

use nalgebra::{Point3, Vector3};
use shapeservo_sim::{Camera, OccluderState, RenderedFrame, Scenario, World};

use crate::frame::{FrameMeta, FrameSource, Intrinsics, RgbdFrame};
use crate::CameraError;

fn sim_err(e: shapeservo_sim::SimError) -> CameraError {
    CameraError::Sim(e.to_string())
}

/// What the simulator knows about the last frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// The object's ordered points in the camera frame (the sim's own ordering).
    pub points_camera: Vec<Point3<f64>>,
    pub visible: Vec<bool>,
}

/// Steps the world by `dt_s` with the current gripper velocity before each
/// frame (not before the first) and renders it.
#[derive(Debug)]
pub struct SimSource {
    world: World,
    camera: Camera,
    dt_s: f64,
    velocity_mps: Vector3<f64>,
    occluder: Option<OccluderState>,
    seq: u64,
    remaining: Option<u64>,
    last: Option<RenderedFrame>,
}

impl SimSource {
    /// A source for `scenario`; `frames` bounds the stream (`None`: endless).
    pub fn new(scenario: &Scenario, dt_s: f64, frames: Option<u64>) -> Result<Self, CameraError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(CameraError::InvalidConfig { field: "dt_s", reason: format!("{dt_s} must be finite and positive") });
        }
        let world = World::new(scenario).map_err(sim_err)?;
        let camera = Camera::new(scenario).map_err(sim_err)?;
        Ok(Self { world, camera, dt_s, velocity_mps: Vector3::zeros(), occluder: None, seq: 0, remaining: frames, last: None })
    }

    /// Gripper velocity applied from the next frame on.
    pub fn set_velocity(&mut self, velocity_mps: Vector3<f64>) {
        self.velocity_mps = velocity_mps;
    }

    /// Overrides the scenario's occluder schedule (`None` gives it back).
    pub fn set_occluder(&mut self, occluder: Option<OccluderState>) {
        self.occluder = occluder;
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Renders the current world again with another occluder, without stepping.
    pub fn render_with(&self, occluder: &OccluderState) -> Result<(RgbdFrame, GroundTruth), CameraError> {
        let rendered = self.camera.render(&self.world, occluder).map_err(sim_err)?;
        let frame = self.to_frame(&rendered)?;
        Ok((frame, truth(&rendered)))
    }

    /// Ground truth of the last frame returned by `next_frame`.
    pub fn ground_truth(&self) -> Option<GroundTruth> {
        self.last.as_ref().map(truth)
    }

    fn to_frame(&self, r: &RenderedFrame) -> Result<RgbdFrame, CameraError> {
        let world_ns = (self.world.time_s().max(0.0) * 1e9) as u64;
        let mut frame = rendered_to_frame(r, self.seq, world_ns)?;
        // The sim's world time is this camera's device clock.
        frame.device_timestamp_ns = Some(world_ns);
        Ok(frame)
    }
}

/// A frame of the sim's virtual camera as an `RgbdFrame` (depth in millimetres).
pub fn rendered_to_frame(r: &RenderedFrame, seq: u64, timestamp_ns: u64) -> Result<RgbdFrame, CameraError> {
    let k = r.intrinsics;
    RgbdFrame::new(
        FrameMeta {
            seq,
            timestamp_ns,
            device_timestamp_ns: None,
            width: r.width,
            height: r.height,
            intrinsics: Intrinsics::pinhole(k.fx, k.fy, k.cx, k.cy),
            depth_scale_m: 0.001,
        },
        r.rgb.clone(),
        r.depth_mm.clone(),
    )
}

fn truth(r: &RenderedFrame) -> GroundTruth {
    GroundTruth { points_camera: r.gt_points_camera.clone(), visible: r.gt_visible.clone() }
}

impl FrameSource for SimSource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        if let Some(remaining) = self.remaining.as_mut() {
            if *remaining == 0 {
                return Ok(None);
            }
            *remaining -= 1;
        }
        if self.last.is_some() {
            self.seq += 1;
            self.world.step(self.velocity_mps, self.dt_s).map_err(sim_err)?;
        }
        let occluder = self.occluder.clone().unwrap_or_else(|| self.world.occluder_state().clone());
        let rendered = self.camera.render(&self.world, &occluder).map_err(sim_err)?;
        let frame = self.to_frame(&rendered)?;
        self.last = Some(rendered);
        Ok(Some(frame))
    }
}
