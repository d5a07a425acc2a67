//! [`Cell`]: one control tick of the whole cell, in-process.
//!
//! Per tick k, in the order the nodes run it:
//! 1. the virtual camera renders the world the robot edge drives, with the occluder where
//!    the schedule puts it, and the camera edge's pipeline turns the frame into an
//!    observation (a prediction offered at tick k − 1 fills what is hidden);
//! 2. the planner's control core ticks on that observation and the gripper position;
//! 3. the occluder moves for the next frame;
//! 4. the planner's command goes to the robot edge as a `VelocityCommand` from the
//!    planner, and the robot edge's tick passes it through the safety governor before the
//!    sim driver steps the world;
//! 5. the fill predicts the shape at k + 1 from the fused shape, r_k and u_k, and offers it
//!    to the camera edge, as the predictor service does (it uses nothing of the step but,
//!    for [`crate::Truth`], the next world's clear view);
//! 6. the manual clock advances one period.
//!
//! A second camera pipeline sees every frame clear of the occluder, for the true error.

use std::time::Duration;

use anyhow::Context;
use nalgebra::{DVector, Vector3};
use shapeservo_edge_camera::node::{CameraPipeline, NodeConfig};
use shapeservo_edge_camera::pipeline::{render_world, render_world_view};
use shapeservo_edge_camera::{GroundTruth, RgbdFrame};
use shapeservo_edge_robot::{RobotEdge, RobotStatus, SafetyConfig, SimDriver, VelocityCommand};
use shapeservo_planner::{
    Clock, ControlCore, FeatureSource, ManualClock, Observation, Phase, PlannerConfig, TickInput, TickOutput,
};
use shapeservo_protocol as protocol;
use shapeservo_sim::{Camera, OccluderState, Scenario, World};

use crate::fill::{Fill, FillInput};
use crate::occluder::OccluderSchedule;

/// The sender id the cell's planner signs its commands with; the governor accepts no other.
pub const PLANNER_ID: &str = "planner";

/// Clear views whose median error is the error a run ends with
/// ([`Cell::clear_view_error`]), as the compose check takes its final error.
pub const FINAL_VIEWS: u64 = 9;

/// What a cell is built from.
#[derive(Debug, Clone)]
pub struct CellConfig {
    /// The simulated world and its camera.
    pub sim: Scenario,
    /// The camera edge's configuration (extraction, fusion, features).
    pub camera: NodeConfig,
    /// The planner's configuration; its `control.period_s` is the cell's tick.
    pub planner: PlannerConfig,
    /// The robot edge's limits; `tick_period_s` must equal the planner's period.
    pub safety: SafetyConfig,
    /// Where the occluder goes, by servo tick; none: a clear view throughout.
    pub occluder: Option<OccluderSchedule>,
    /// Shifts where in its sweep the occluder starts, radians.
    pub occluder_phase: f64,
}

/// Everything one tick did, for the caller's trace and metrics.
#[derive(Debug, Clone)]
pub struct TickReport {
    /// The frame's sequence number (the control tick, from 1).
    pub seq: u64,
    /// The servo tick this was, counted from the first tick after the exploration; none
    /// while the planner waits or explores.
    pub servo_tick: Option<u64>,
    /// What the camera edge made of the frame; none when it failed on it (a lost frame).
    pub observation: Option<protocol::Observation>,
    /// The sim's truth for the frame (camera frame).
    pub truth: GroundTruth,
    /// Whether the occluder was in the frame.
    pub occluded: bool,
    /// ‖s* − s‖ on the clear view of this frame, or of the last clear view that was usable.
    pub true_error: f64,
    /// The clear view's points, when it was usable.
    pub clear_points: Option<Vec<[f64; 3]>>,
    /// r_k as the planner saw it, m.
    pub robot_position: Vector3<f64>,
    /// The planner's tick: its command (u_k), status and run-log record.
    pub planner: TickOutput,
    /// The robot edge's tick: what the governor let through to the driver, and its events.
    pub robot: RobotStatus,
    /// Set when the world could not follow the governed command (the sim's solve failed);
    /// the cell stops moving and the caller should end the run.
    pub world_fault: Option<String>,
}

impl TickReport {
    /// The planner's phase after this tick.
    pub fn phase(&self) -> Phase {
        self.planner.status.phase
    }

    /// The velocity the governor sent to the driver, m/s.
    pub fn applied_mps(&self) -> Vector3<f64> {
        self.robot.velocity_mps
    }

    /// Whether the governor changed the planner's command this tick.
    pub fn governed(&self) -> bool {
        let (u, applied) = (self.planner.command.velocity_mps, self.applied_mps());
        crate::metrics::governed(&[u.x, u.y, u.z], &[applied.x, applied.y, applied.z])
    }
}

/// The whole cell on one thread, ticked by hand. See the module docs for what one tick does.
pub struct Cell<'f> {
    clock: ManualClock,
    period: Duration,
    robot: RobotEdge<SimDriver>,
    view: Camera,
    camera: CameraPipeline,
    clear_camera: CameraPipeline,
    /// The next frame's clear view, for a fill that asks for it: a pipeline and a render of
    /// its own, so that the clear view the fill is scored against stays independent of it.
    truth_camera: Option<CameraPipeline>,
    core: ControlCore<ManualClock>,
    fill: Box<dyn Fill + 'f>,
    target: DVector<f64>,
    schedule: Option<OccluderSchedule>,
    phase: f64,
    occluder: OccluderState,
    seq: u64,
    servo_ticks: u64,
    last_true_error: f64,
}

impl std::fmt::Debug for Cell<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Cell")
            .field("seq", &self.seq)
            .field("servo_ticks", &self.servo_ticks)
            .field("phase", &self.core.phase())
            .field("fill", &self.fill.model_id())
            .finish_non_exhaustive()
    }
}

impl<'f> Cell<'f> {
    /// A cell at the start of `config.sim`, servoing to `target` with `fill` filling
    /// hidden points.
    pub fn new(config: CellConfig, target: Vec<f64>, fill: Box<dyn Fill + 'f>) -> anyhow::Result<Self> {
        let period_s = config.planner.control.period_s;
        anyhow::ensure!(
            (config.safety.tick_period_s - period_s).abs() < 1e-12,
            "the robot edge ticks every {} s but the planner every {period_s} s",
            config.safety.tick_period_s
        );
        anyhow::ensure!(target.iter().all(|v| v.is_finite()), "the target features are not finite");
        if let Some(schedule) = &config.occluder {
            schedule.validate()?;
        }
        let mut safety = config.safety.clone();
        safety.allowed_sender = Some(PLANNER_ID.to_owned());
        let robot = RobotEdge::new(SimDriver::from_scenario(&config.sim)?, safety)?;
        let clock = ManualClock::new();
        let core = ControlCore::new(config.planner, target.len(), clock.clone(), None)?;
        let mut cell = Self {
            clock,
            period: Duration::try_from_secs_f64(period_s).context("the planner's period is not a duration")?,
            robot,
            view: Camera::new(&config.sim)?,
            camera: CameraPipeline::new(&config.camera)?,
            clear_camera: CameraPipeline::new(&config.camera)?,
            truth_camera: if fill.needs_next_clear_view() { Some(CameraPipeline::new(&config.camera)?) } else { None },
            core,
            fill,
            target: DVector::from_vec(target),
            schedule: config.occluder,
            phase: config.occluder_phase,
            occluder: OccluderState::absent(),
            seq: 0,
            servo_ticks: 0,
            last_true_error: f64::NAN,
        };
        // Frame 0, seen by the clear-view pipeline only: the true error at the start.
        cell.last_true_error = cell.clear_error_at(0, 0)?.0.unwrap_or(f64::NAN);
        Ok(cell)
    }

    /// The world the robot edge drives.
    pub fn world(&self) -> &World {
        self.robot.driver().world()
    }

    /// The robot edge, for its governor's counters and limits.
    pub fn robot(&self) -> &RobotEdge<SimDriver> {
        &self.robot
    }

    /// The planner's counters (estimator updates, fallbacks, …).
    pub fn planner_counters(&self) -> shapeservo_planner::control::Counters {
        self.core.counters()
    }

    /// The planner's phase.
    pub fn phase(&self) -> Phase {
        self.core.phase()
    }

    /// Servo ticks so far.
    pub fn servo_ticks(&self) -> u64 {
        self.servo_ticks
    }

    /// The fill's model id.
    pub fn fill_model(&self) -> &str {
        self.fill.model_id()
    }

    /// The error a run ends with: renders the world as it is now, clear of the occluder,
    /// [`FINAL_VIEWS`] times with fresh depth noise, and takes the median ‖s* − s‖ of the
    /// clear-view pipeline's usable views. An object at rest near the threshold lies
    /// either side of it in single views. None when no view is usable.
    pub fn clear_view_error(&mut self) -> anyhow::Result<(Option<f64>, GroundTruth)> {
        let (first, truth) = self.clear_error_at(self.seq + 1, 0)?;
        let mut errors: Vec<f64> = first.into_iter().collect();
        for view in 1..FINAL_VIEWS {
            errors.extend(self.clear_error_at(self.seq + 1 + view, view)?.0);
        }
        errors.sort_by(f64::total_cmp);
        Ok((errors.get(errors.len() / 2).copied(), truth))
    }

    /// ‖s* − s‖ on view `view` (see [`render_world_view`]) of the world now, clear of the
    /// occluder, as frame `seq` of the clear-view pipeline.
    fn clear_error_at(&mut self, seq: u64, view: u64) -> anyhow::Result<(Option<f64>, GroundTruth)> {
        let (frame, truth) = render_world_view(&self.view, self.world(), &OccluderState::absent(), seq, view)?;
        let error = match self.clear_camera.process(seq, &frame) {
            Ok(o) if o.usable => Some(crate::distance(self.target.as_slice(), &o.features)),
            _ => None,
        };
        Ok((error, truth))
    }

    /// Runs one control tick (module docs).
    pub fn tick(&mut self) -> anyhow::Result<TickReport> {
        self.seq += 1;
        let seq = self.seq;
        let (frame, truth) = render_world(&self.view, self.world(), &self.occluder, seq)?;
        let occluded = self.occluder.present;
        // A frame the camera edge cannot process is a lost frame, as on the node.
        let observation = match self.camera.process(seq, &frame) {
            Ok(obs) => Some(obs),
            Err(e) => {
                tracing::debug!(seq, error = %e, "frame lost");
                None
            }
        };
        let clear_points = self.clear_view(seq, &frame, occluded)?;

        let usable = observation.as_ref().filter(|o| o.usable);
        let planner_obs = usable.map(|obs| Observation {
            features: DVector::from_vec(obs.features.clone()),
            captured_at: self.clock.now(),
            source: match obs.filled_from {
                protocol::FilledFrom::None => FeatureSource::FullyVisible,
                protocol::FilledFrom::Prediction { .. } => FeatureSource::FilledFromFreshPrediction,
                protocol::FilledFrom::Hold => FeatureSource::FilledFromStaleHold,
            },
        });
        let r = self.world().gripper_position().coords;
        let planner = self.core.tick(&TickInput {
            observation: planner_obs.as_ref(),
            robot_position: r,
            target: &self.target,
            predictor_alive: self.fill.alive(),
        });
        let servo_tick = match planner.status.phase {
            Phase::WaitingForFeatures | Phase::Exploring | Phase::Failed => None,
            Phase::Servoing | Phase::Settling | Phase::Confirming | Phase::BlindStop | Phase::Done => {
                self.servo_ticks += 1;
                Some(self.servo_ticks - 1)
            }
        };
        let u = planner.command.velocity_mps;
        self.occluder = match &self.schedule {
            Some(schedule) if self.servo_ticks > 0 || planner.status.phase == Phase::Servoing => {
                schedule.at(self.servo_ticks, self.phase, self.world(), &self.view)?
            }
            _ => OccluderState::absent(),
        };

        let now_s = self.clock.now().as_secs_f64();
        let command = VelocityCommand {
            seq: planner.status.tick,
            sender: PLANNER_ID.to_owned(),
            velocity_mps: u.as_slice().to_vec(),
            valid_until_s: planner.command.valid_until.as_secs_f64(),
        };
        let robot = self.robot.tick(now_s, Some(&command));
        let world_fault = robot.driver_fault.clone();
        if let Some(obs) = usable {
            self.offer_prediction(obs, &frame, r, u)?;
        }
        self.clock.advance(self.period);
        Ok(TickReport {
            seq,
            servo_tick,
            observation,
            truth,
            occluded,
            true_error: self.last_true_error,
            clear_points,
            robot_position: r,
            planner,
            robot,
            world_fault,
        })
    }

    /// The clear view of this tick's world: the frame itself when nothing covers it, else
    /// the world rendered again without the occluder. Updates the true error.
    fn clear_view(&mut self, seq: u64, frame: &RgbdFrame, occluded: bool) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        let clear = if occluded {
            let (clear_frame, _) = render_world(&self.view, self.world(), &OccluderState::absent(), seq)?;
            self.clear_camera.process(seq, &clear_frame)
        } else {
            self.clear_camera.process(seq, frame)
        };
        Ok(match clear {
            Ok(clear) if clear.usable => {
                self.last_true_error = crate::distance(self.target.as_slice(), &clear.features);
                Some(clear.points)
            }
            _ => None,
        })
    }

    /// The fill's prediction for the next frame, offered to the camera edge.
    fn offer_prediction(&mut self, obs: &protocol::Observation, frame: &RgbdFrame, r: Vector3<f64>, u: Vector3<f64>) -> anyhow::Result<()> {
        let next_clear = match &mut self.truth_camera {
            Some(camera) => {
                let (clear, _) = render_world(&self.view, self.robot.driver().world(), &OccluderState::absent(), obs.header.seq + 1)?;
                camera.process(obs.header.seq + 1, &clear).ok().filter(|o| o.usable).map(|o| o.points)
            }
            None => None,
        };
        let input = FillInput { c_k: obs.points.clone(), r_k: [r.x, r.y, r.z], u_k: [u.x, u.y, u.z], next_clear };
        let Some(points) = self.fill.predict(&input)? else { return Ok(()) };
        let prediction = protocol::Prediction {
            frame: shapeservo_protocol::Frame::Camera,
            header: protocol::Header::new(protocol::MessageKind::Prediction, obs.header.seq, obs.header.sender.clone()),
            for_seq: obs.header.seq + 1,
            from_seq: obs.header.seq,
            model: protocol::ModelId::new(self.fill.model_id().to_owned())?,
            points,
            latency_us: 0,
        };
        self.camera.offer_prediction(&prediction, frame.timestamp_ns)?;
        Ok(())
    }
}
