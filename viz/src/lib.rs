//! Live 3D view of one shapeservo cell in the [rerun](https://rerun.io) viewer.
//!
//! [`LiveView`] turns the cell's wire messages into rerun entities, in the camera frame
//! (x right, y down, z forward, metres):
//!
//! | entity | from | what |
//! |---|---|---|
//! | `scene/observed` | `Observation` | the N points, blue where seen, orange where filled from a prediction, red where held, yellow where interpolated |
//! | `scene/fit` | `Observation` | the fitted curve (or surface or plate points), rebuilt from the features |
//! | `scene/prediction` | `Prediction` | the predictor's ĉ for the frame it is for |
//! | `scene/target` | `Target` | s*'s points, when the target carries them |
//! | `scene/truth`, `scene/gripper`, `scene/occluder` | `WorldState` (sim) | the true object, the gripper and the cardboard occluder |
//! | `scene/base` | the camera's pose | the robot base frame's axes (x red, y green, z blue, 10 cm) |
//! | `scene/tcp` | `RobotState` | the end effector's reported position r_k, put into the camera frame |
//! | `plots/error`, `plots/q3`, `plots/solve_ms` | `PlannerStatus` | ‖s* − s_k‖, Q3 and the solver time |
//! | `plots/r/{x,y,z}`, `plots/u/{x,y,z}` | `RobotState`, `VelocityCommand` | the end effector's position and the commanded velocity |
//! | `plots/visible` | `Observation` | the fraction of points seen |
//! | `log` | all | planner state and fallback changes, robot mode and safety-event changes, unusable frames, workspace hits, stops, model swaps |
//!
//! Two timelines: `stamp`, each message's publication time, and `tick`, the control tick
//! (the frame number of observations, the tick of states and commands). Messages with no
//! tick of their own (targets, model announcements) are put at the last tick seen.
//!
//! The sim world arrives in the world frame; the camera pose that maps it into the camera
//! frame comes from the sim scenario ([`ViewOptions::scenario`], or the default scenario of
//! the world's object). The robot's base frame is placed by [`ViewOptions::camera_from_base`]
//! (the pose `shapeservo calibrate hand-eye` writes), or else by the sim scenario's camera
//! (the sim's world frame is its base frame); with neither, it and the TCP are not drawn.
//! Observations in the base frame ([`protocol::Frame::Base`]) are put into the camera frame
//! with it.
//!
//! A message that does not decode is counted ([`ViewCounts::undecodable`]) and nothing of it
//! is logged; the view goes on with the next one.

use std::path::PathBuf;

use nalgebra::{Isometry3, Point3};
use rerun::datatypes::Rgba32;
use rerun::{Color, LineStrips3D, Mesh3D, Points3D, Radius, RecordingStream, Scalars, SeriesLines, TextLog, ViewCoordinates};
use shapeservo_protocol::{
    self as protocol, ActiveModel, DecodeError, EmergencyStop, FallbackState, FilledFrom, MessageKind, Observation, PlannerState,
    PlannerStatus, Prediction, RobotMode, RobotState, Target, VelocityCommand, WorldState,
};
use shapeservo_shape::{FeatureExtractor, FeatureSpec, ShapeKind};
use shapeservo_sim::{Extrinsics, ObjectKind, Scenario, WorldSnapshot};

/// The rerun SDK this view logs with (for tools and tests that read what it wrote), laid
/// out as the `rerun` facade crate lays it out.
pub mod rerun {
    pub use re_sdk::*;
    pub use re_sdk_types::archetypes::{self, *};
    pub use re_sdk_types::components::{self, Color, Radius};
    pub use re_sdk_types::datatypes;
}

/// Entity paths, for blueprints and for tools that read the recording.
pub mod paths {
    pub const SCENE: &str = "scene";
    pub const OBSERVED: &str = "scene/observed";
    pub const FIT: &str = "scene/fit";
    pub const PREDICTION: &str = "scene/prediction";
    pub const TARGET: &str = "scene/target";
    pub const TRUTH: &str = "scene/truth";
    pub const GRIPPER: &str = "scene/gripper";
    pub const OCCLUDER: &str = "scene/occluder";
    pub const BASE: &str = "scene/base";
    pub const TCP: &str = "scene/tcp";
    pub const ERROR: &str = "plots/error";
    pub const Q3: &str = "plots/q3";
    pub const SOLVE_MS: &str = "plots/solve_ms";
    pub const VISIBLE: &str = "plots/visible";
    pub const R: [&str; 3] = ["plots/r/x", "plots/r/y", "plots/r/z"];
    pub const U: [&str; 3] = ["plots/u/x", "plots/u/y", "plots/u/z"];
    pub const LOG: &str = "log";
}

/// The control-tick timeline.
pub const TICK: &str = "tick";
/// The publication-time timeline.
pub const STAMP: &str = "stamp";

const SEEN: Color = Color(Rgba32::from_rgb(40, 110, 220));
const FILLED_PREDICTION: Color = Color(Rgba32::from_rgb(240, 140, 30));
const FILLED_HOLD: Color = Color(Rgba32::from_rgb(220, 40, 40));
const INTERPOLATED: Color = Color(Rgba32::from_rgb(230, 200, 40));
const PREDICTED: Color = Color(Rgba32::from_rgb(190, 60, 200));
const TARGET: Color = Color(Rgba32::from_rgb(30, 170, 60));
const TRUTH: Color = Color(Rgba32::from_rgb(150, 150, 150));
const FIT: Color = Color(Rgba32::from_rgb(25, 25, 25));
const GRIPPER: Color = Color(Rgba32::from_rgb(0, 200, 0));
const CARDBOARD: Color = Color(Rgba32::from_rgb(170, 130, 80));
const TCP: Color = Color(Rgba32::from_rgb(250, 250, 250));
const AXES: [Color; 3] = [Color(Rgba32::from_rgb(220, 40, 40)), Color(Rgba32::from_rgb(40, 180, 40)), Color(Rgba32::from_rgb(40, 80, 230))];
/// Length of the base frame's drawn axes, m.
const AXIS_M: f64 = 0.1;
/// Point radius, m (about a cable's).
const POINT_RADIUS_M: f32 = 0.0025;
const LINE_RADIUS_M: f32 = 0.001;

/// What can go wrong.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("message does not decode: {0}")]
    Decode(#[from] DecodeError),
    #[error("rerun: {0}")]
    Rerun(#[from] rerun::RecordingStreamError),
    #[error("the sim world's snapshot does not decode: {0}")]
    Snapshot(String),
    #[error("{0}")]
    Options(String),
    #[error(transparent)]
    Session(#[from] shapeservo_protocol::session::SessionError),
}

/// Where the view goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// An .rrd file, for `rerun FILE.rrd` later.
    Save(PathBuf),
    /// A running viewer's gRPC proxy, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// Start the `rerun` viewer found on PATH and stream to it.
    Spawn,
}

/// The recording stream for `output`, under application id `shapeservo` and recording
/// name `cell`.
pub fn open(cell: &str, output: &Output) -> Result<RecordingStream, VizError> {
    let builder = rerun::RecordingStreamBuilder::new("shapeservo").recording_name(cell);
    Ok(match output {
        Output::Save(path) => builder.save(path)?,
        Output::Connect(url) => builder.connect_grpc_opts(url.clone())?,
        Output::Spawn => builder.spawn()?,
    })
}

/// How the view is drawn.
#[derive(Debug, Clone, Default)]
pub struct ViewOptions {
    /// The sim scenario the robot edge runs: its camera pose maps the sim world into the
    /// camera frame. Without it, the default scenario of the world's object kind.
    pub scenario: Option<Scenario>,
    /// The feature spec of the fit. When it is the camera's own (same hash), the fit is
    /// rebuilt from the observation's features; otherwise the observed points are fitted here.
    pub spec: Option<FeatureSpec>,
    /// The shape kind, when there is no spec: its Table 3 spec is used. Without either, the
    /// sim world's object decides; with no sim world, no fit is drawn.
    pub shape: Option<ShapeKind>,
    /// Maps robot base-frame points into the camera frame: the calibrated camera pose,
    /// inverted. Without it, the sim scenario's camera, once one is known.
    pub camera_from_base: Option<Isometry3<f64>>,
}

/// What the view has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewCounts {
    /// Messages drawn.
    pub logged: u64,
    /// Payloads that did not decode, or whose snapshot did not.
    pub undecodable: u64,
    /// Messages with nothing to draw (model packages, requests, occluder commands).
    pub ignored: u64,
    /// Observations whose points could not be fitted (the points are still drawn).
    pub fit_failures: u64,
}

/// The fitter behind `scene/fit`.
#[derive(Debug)]
enum Fit {
    /// Kind not known yet.
    Unknown,
    Ready { fitter: Box<FeatureExtractor>, kind: ShapeKind },
    /// The spec does not fit these observations (wrong N); said once in the log.
    Failed,
}

/// Turns one cell's messages into rerun entities; see the crate documentation.
#[derive(Debug)]
pub struct LiveView {
    rec: RecordingStream,
    options: ViewOptions,
    camera_from_world: Option<Isometry3<f64>>,
    fit: Fit,
    counts: ViewCounts,
    last_tick: Option<u64>,
    planner: Option<(PlannerState, FallbackState)>,
    robot_mode: Option<RobotMode>,
    /// The safety events of the last robot state: a run of identical ticks is logged once.
    robot_events: Vec<protocol::SafetyEvent>,
    /// Whether the base frame's axes are drawn.
    base_drawn: bool,
    /// Whether "base-frame points, but no camera pose" has been said.
    no_pose_said: bool,
}

impl LiveView {
    /// A view onto `rec`. Logs the static parts (axes, series names) at once.
    pub fn new(rec: RecordingStream, options: ViewOptions) -> Result<Self, VizError> {
        if let (Some(spec), Some(shape)) = (&options.spec, options.shape)
            && spec.kind() != shape
        {
            return Err(VizError::Options(format!("the spec is for a {} but the shape is {}", spec.kind().name(), shape.name())));
        }
        let camera_from_world = options
            .scenario
            .as_ref()
            .map(|s| Extrinsics::from_camera_params(&s.camera).map(|e| e.camera_from_world))
            .transpose()
            .map_err(|e| VizError::Options(format!("scenario camera: {e}")))?;
        let mut view = Self {
            rec,
            options,
            camera_from_world,
            fit: Fit::Unknown,
            counts: ViewCounts::default(),
            last_tick: None,
            planner: None,
            robot_mode: None,
            robot_events: Vec::new(),
            base_drawn: false,
            no_pose_said: false,
        };
        view.rec.log_static(paths::SCENE, &ViewCoordinates::RDF())?;
        let series = [
            (paths::ERROR, "‖s* − s_k‖"),
            (paths::Q3, "Q3"),
            (paths::SOLVE_MS, "MPC solve, ms"),
            (paths::VISIBLE, "visible fraction"),
        ];
        for (path, name) in series {
            view.rec.log_static(path, &SeriesLines::new().with_names([name]))?;
        }
        for (axis, (r, u)) in ["x", "y", "z"].iter().zip(paths::R.iter().zip(paths::U)) {
            view.rec.log_static(*r, &SeriesLines::new().with_names([format!("r_{axis}, m")]))?;
            view.rec.log_static(u, &SeriesLines::new().with_names([format!("u_{axis}, m/s")]))?;
        }
        view.draw_base()?;
        Ok(view)
    }

    /// The counts so far.
    pub fn counts(&self) -> ViewCounts {
        self.counts
    }

    /// The recording stream (to flush it, or to log more beside the view).
    pub fn recording(&self) -> &RecordingStream {
        &self.rec
    }

    /// Draws one wire payload. An undecodable payload is counted and returned as the error;
    /// nothing of it is drawn.
    pub fn on_wire(&mut self, payload: &[u8]) -> Result<MessageKind, VizError> {
        let kind = match protocol::peek_kind(payload) {
            Ok(kind) => kind,
            Err(e) => {
                self.counts.undecodable += 1;
                return Err(e.into());
            }
        };
        let drawn = match kind {
            MessageKind::Observation => self.decoded(payload, Self::observation),
            MessageKind::Prediction => self.decoded(payload, Self::prediction),
            MessageKind::Target => self.decoded(payload, Self::target),
            MessageKind::RobotState => self.decoded(payload, Self::robot_state),
            MessageKind::VelocityCommand => self.decoded(payload, Self::command),
            MessageKind::PlannerStatus => self.decoded(payload, Self::planner_status),
            MessageKind::WorldState => self.decoded(payload, Self::world),
            MessageKind::EmergencyStop => self.decoded(payload, Self::estop),
            MessageKind::ActiveModel => self.decoded(payload, Self::active_model),
            MessageKind::SimOccluder | MessageKind::MarkerReply | MessageKind::ModelPackage | MessageKind::ModelRequest | MessageKind::ModelReply => {
                self.counts.ignored += 1;
                return Ok(kind);
            }
        };
        drawn.map(|()| kind)
    }

    fn decoded<M: protocol::Message>(&mut self, payload: &[u8], draw: fn(&mut Self, &M) -> Result<(), VizError>) -> Result<(), VizError> {
        let message = match protocol::decode::<M>(payload) {
            Ok(m) => m,
            Err(e) => {
                self.counts.undecodable += 1;
                return Err(e.into());
            }
        };
        draw(self, &message)?;
        self.counts.logged += 1;
        Ok(())
    }

    fn at(&mut self, stamp_ns: u64, tick: Option<u64>) {
        self.rec.set_timestamp_nanos_since_epoch(STAMP, i64::try_from(stamp_ns).unwrap_or(i64::MAX));
        if let Some(t) = tick {
            self.last_tick = Some(self.last_tick.map_or(t, |last| last.max(t)));
        }
        match tick.or(self.last_tick) {
            Some(t) => self.rec.set_time_sequence(TICK, i64::try_from(t).unwrap_or(i64::MAX)),
            None => self.rec.disable_timeline(TICK),
        }
    }

    fn say(&self, level: &str, text: String) -> Result<(), VizError> {
        Ok(self.rec.log(paths::LOG, &TextLog::new(text).with_level(level))?)
    }

    /// The map from base-frame points into the camera frame, when one is known.
    fn camera_from_base(&self) -> Option<Isometry3<f64>> {
        self.options.camera_from_base.or(self.camera_from_world)
    }

    /// Draws the base frame's axes once its pose in the camera frame is known.
    fn draw_base(&mut self) -> Result<(), VizError> {
        let Some(iso) = self.camera_from_base().filter(|_| !self.base_drawn) else { return Ok(()) };
        let origin = iso * Point3::origin();
        let axes = [nalgebra::Vector3::x(), nalgebra::Vector3::y(), nalgebra::Vector3::z()].map(|a| {
            let v = iso * (a * AXIS_M);
            [v.x as f32, v.y as f32, v.z as f32]
        });
        let origin = f32s(&[origin.x, origin.y, origin.z]);
        self.rec.log_static(
            paths::BASE,
            &rerun::Arrows3D::from_vectors(axes).with_origins([origin; 3]).with_colors(AXES).with_labels(["base x", "base y", "base z"]),
        )?;
        self.base_drawn = true;
        Ok(())
    }

    /// `obs`'s points in the camera frame: as they are, or mapped from the base frame.
    fn in_camera_frame(&mut self, obs: &Observation) -> Result<Vec<[f64; 3]>, VizError> {
        if obs.frame == protocol::Frame::Camera {
            return Ok(obs.points.clone());
        }
        let Some(iso) = self.camera_from_base() else {
            if !std::mem::replace(&mut self.no_pose_said, true) {
                self.say("WARN", "observations in the base frame, but no camera pose (--camera-pose): drawn as they are".into())?;
            }
            return Ok(obs.points.clone());
        };
        Ok(obs.points.iter().map(|p| {
            let q = iso * Point3::from(*p);
            [q.x, q.y, q.z]
        }).collect())
    }

    /// Draws an observation: its points coloured by where they came from, and the fit.
    pub fn observation(&mut self, obs: &Observation) -> Result<(), VizError> {
        self.at(obs.header.stamp_ns, Some(obs.header.seq));
        self.rec.log(paths::VISIBLE, &Scalars::single(obs.visible_fraction()))?;
        if !obs.usable {
            self.rec.log(paths::OBSERVED, &points(&[], &[]))?;
            self.rec.log(paths::FIT, &LineStrips3D::new(Vec::<Vec<[f32; 3]>>::new()))?;
            return self.say("WARN", format!("frame {}: unusable (object hidden or too little of it seen)", obs.header.seq));
        }
        let filled = match obs.filled_from {
            FilledFrom::Prediction { .. } => FILLED_PREDICTION,
            FilledFrom::Hold => FILLED_HOLD,
            // Hidden points with no prior: interpolated by the extraction from their seen
            // neighbours (the camera's `interpolate_up_to_fraction`).
            FilledFrom::None => INTERPOLATED,
        };
        let colors: Vec<Color> = obs.visible.iter().map(|&seen| if seen { SEEN } else { filled }).collect();
        let seen_points = self.in_camera_frame(obs)?;
        self.rec.log(paths::OBSERVED, &points(&seen_points, &colors))?;
        self.draw_fit(obs, &seen_points)
    }

    /// The fit, rebuilt from the observation's features (a fit is frame-independent only up
    /// to the frame: it is drawn from `pts`, the points in the camera frame, when the
    /// observation is in another one).
    fn draw_fit(&mut self, obs: &Observation, in_camera: &[[f64; 3]]) -> Result<(), VizError> {
        let pts: Vec<Point3<f64>> = in_camera.iter().map(|p| Point3::from(*p)).collect();
        if matches!(self.fit, Fit::Unknown)
            && let Some(kind) = self.options.spec.as_ref().map(FeatureSpec::kind).or(self.options.shape)
        {
            self.fit = self.fitter_for(kind, pts.len())?;
        }
        let Fit::Ready { fitter, kind } = &mut self.fit else { return Ok(()) };
        let kind = *kind;
        let same_spec = fitter.spec().spec_hash() == obs.feature_spec.hash
            && obs.features.len() == fitter.feature_dim()
            && obs.frame == protocol::Frame::Camera;
        let features = if same_spec { Ok(obs.features.clone()) } else { fitter.features(&pts) };
        let rebuilt = features.and_then(|f| match kind {
            ShapeKind::Surface => fitter.reconstruct_surface(&f, &pts),
            _ => fitter.reconstruct(&f),
        });
        match rebuilt {
            Ok(curve) => {
                let curve: Vec<[f64; 3]> = curve.iter().map(|p| [p.x, p.y, p.z]).collect();
                if kind.is_curve() {
                    self.rec.log(paths::FIT, &strip(&curve, kind == ShapeKind::Contour, FIT))?;
                } else {
                    self.rec.log(paths::FIT, &points(&curve, &vec![FIT; curve.len()]))?;
                }
                Ok(())
            }
            Err(e) => {
                self.counts.fit_failures += 1;
                self.say("WARN", format!("frame {}: no fit ({e})", obs.header.seq))
            }
        }
    }

    fn fitter_for(&self, kind: ShapeKind, n: usize) -> Result<Fit, VizError> {
        let spec = match &self.options.spec {
            Some(spec) => spec.clone(),
            None => {
                let mut params = FeatureSpec::table3(kind).params().clone();
                params.num_points = n;
                match FeatureSpec::new(params) {
                    Ok(spec) => spec,
                    Err(e) => {
                        self.say("WARN", format!("no fit: Table 3 {} spec with N = {n}: {e}", kind.name()))?;
                        return Ok(Fit::Failed);
                    }
                }
            }
        };
        if spec.num_points() != n {
            self.say("WARN", format!("no fit: the spec has N = {} but observations have {n} points", spec.num_points()))?;
            return Ok(Fit::Failed);
        }
        match FeatureExtractor::new(&spec) {
            Ok(fitter) => Ok(Fit::Ready { fitter: Box::new(fitter), kind }),
            Err(e) => {
                self.say("WARN", format!("no fit: {e}"))?;
                Ok(Fit::Failed)
            }
        }
    }

    /// Draws a prediction at the tick it is for.
    pub fn prediction(&mut self, p: &Prediction) -> Result<(), VizError> {
        self.at(p.header.stamp_ns, Some(p.for_seq));
        let closed = matches!(self.fit, Fit::Ready { kind: ShapeKind::Contour, .. });
        let curve = matches!(self.fit, Fit::Ready { kind, .. } if kind.is_curve());
        self.rec.log(paths::PREDICTION, &points(&p.points, &vec![PREDICTED; p.points.len()]))?;
        if curve {
            self.rec.log(format!("{}/line", paths::PREDICTION), &strip(&p.points, closed, PREDICTED))?;
        }
        Ok(())
    }

    /// Draws the target's points (a target given by features only has none to draw).
    pub fn target(&mut self, t: &Target) -> Result<(), VizError> {
        self.at(t.header.stamp_ns, None);
        let closed = matches!(self.fit, Fit::Ready { kind: ShapeKind::Contour, .. });
        self.rec.log(paths::TARGET, &points(&t.points, &vec![TARGET; t.points.len()]))?;
        self.rec.log(format!("{}/line", paths::TARGET), &strip(&t.points, closed, TARGET))?;
        let tolerance = t.tolerance.map_or_else(|| "the planner's own".to_owned(), |v| format!("{v}"));
        self.say("INFO", format!("new target: {} features, {} points, tolerance {tolerance}", t.features.len(), t.points.len()))
    }

    /// Plots the end effector's position; logs mode changes and safety events.
    pub fn robot_state(&mut self, s: &RobotState) -> Result<(), VizError> {
        self.at(s.header.stamp_ns, Some(s.header.seq));
        for (path, v) in paths::R.iter().zip(s.position_m) {
            self.rec.log(*path, &Scalars::single(v))?;
        }
        if let Some(iso) = self.camera_from_base() {
            let p = iso * Point3::from(s.position_m);
            self.rec.log(paths::TCP, &Points3D::new([f32s(&[p.x, p.y, p.z])]).with_colors([TCP]).with_radii([Radius::new_scene_units(0.004)]))?;
        }
        if self.robot_mode != Some(s.mode) {
            self.robot_mode = Some(s.mode);
            self.say("INFO", format!("robot {}: {:?}", s.robot, s.mode))?;
        }
        if s.events != self.robot_events {
            if !s.events.is_empty() {
                self.say("WARN", format!("robot {}: {:?} (logged again when the events change)", s.robot, s.events))?;
            }
            self.robot_events.clone_from(&s.events);
        }
        Ok(())
    }

    /// Plots the commanded velocity.
    pub fn command(&mut self, c: &VelocityCommand) -> Result<(), VizError> {
        self.at(c.header.stamp_ns, Some(c.header.seq));
        for (path, v) in paths::U.iter().zip(&c.velocity_mps) {
            self.rec.log(*path, &Scalars::single(*v))?;
        }
        Ok(())
    }

    /// Plots the error, Q3 and the solve time; logs state and fallback changes.
    pub fn planner_status(&mut self, s: &PlannerStatus) -> Result<(), VizError> {
        self.at(s.header.stamp_ns, Some(s.header.seq));
        if let Some(e) = s.error_norm {
            self.rec.log(paths::ERROR, &Scalars::single(e))?;
        }
        if s.q3.is_finite() {
            self.rec.log(paths::Q3, &Scalars::single(s.q3))?;
        }
        self.rec.log(paths::SOLVE_MS, &Scalars::single(s.solve_time_us as f64 / 1000.0))?;
        if self.planner != Some((s.state, s.fallback)) {
            self.planner = Some((s.state, s.fallback));
            let level = if s.state == PlannerState::BlindStop || s.fallback != FallbackState::None { "WARN" } else { "INFO" };
            self.say(level, format!("planner: {:?}, fallback {:?}, blind for {:.2} s", s.state, s.fallback, s.blind_for_s))?;
        }
        Ok(())
    }

    /// Draws the sim world: the true object, the gripper and the occluder, in the camera frame.
    pub fn world(&mut self, w: &WorldState) -> Result<(), VizError> {
        let object = match w.object {
            protocol::SimObject::Cable => ObjectKind::Cable,
            protocol::SimObject::Loop => ObjectKind::Loop,
            protocol::SimObject::Sheet => ObjectKind::Sheet,
            protocol::SimObject::Plate => ObjectKind::Plate,
        };
        let snapshot = match postcard::take_from_bytes::<WorldSnapshot>(&w.snapshot) {
            Ok((s, [])) => s,
            Ok((_, rest)) => {
                self.counts.undecodable += 1;
                return Err(VizError::Snapshot(format!("{} trailing bytes", rest.len())));
            }
            Err(e) => {
                self.counts.undecodable += 1;
                return Err(VizError::Snapshot(e.to_string()));
            }
        };
        self.at(w.header.stamp_ns, Some(w.header.seq));
        let iso = match self.camera_from_world {
            Some(iso) => iso,
            None => {
                let extrinsics = Extrinsics::from_camera_params(&Scenario::default_for(object).camera)
                    .map_err(|e| VizError::Options(format!("default camera of the {object:?} scenario: {e}")))?;
                *self.camera_from_world.insert(extrinsics.camera_from_world)
            }
        };
        self.draw_base()?;
        if matches!(self.fit, Fit::Unknown) && self.options.spec.is_none() && self.options.shape.is_none() {
            let kind = match object {
                ObjectKind::Cable => ShapeKind::Centerline,
                ObjectKind::Loop => ShapeKind::Contour,
                ObjectKind::Sheet => ShapeKind::Surface,
                ObjectKind::Plate => ShapeKind::Rigid,
            };
            self.options.shape = Some(kind);
        }
        let to_camera = |p: &[f64; 3]| {
            let q = iso * Point3::from(*p);
            [q.x, q.y, q.z]
        };
        let truth: Vec<[f64; 3]> = w.nodes.iter().map(to_camera).collect();
        match object {
            ObjectKind::Cable | ObjectKind::Loop => {
                self.rec.log(paths::TRUTH, &strip(&truth, object == ObjectKind::Loop, TRUTH))?;
            }
            ObjectKind::Sheet | ObjectKind::Plate => {
                self.rec.log(paths::TRUTH, &points(&truth, &vec![TRUTH; truth.len()]).with_radii([Radius::new_scene_units(0.001)]))?;
            }
        }
        let gripper = to_camera(&w.gripper_m);
        self.rec.log(paths::GRIPPER, &Points3D::new([f32s(&gripper)]).with_colors([GRIPPER]).with_radii([Radius::new_scene_units(0.008)]))?;
        let occluder = &snapshot.occluder;
        if occluder.present {
            let corners: Vec<[f32; 3]> = occluder.corners().iter().map(|c| f32s(&to_camera(&[c.x, c.y, c.z]))).collect();
            self.rec.log(
                paths::OCCLUDER,
                &Mesh3D::new(corners.clone()).with_triangle_indices([[0u32, 1, 2], [0, 2, 3]]).with_albedo_factor(CARDBOARD.0),
            )?;
        } else {
            self.rec.log(paths::OCCLUDER, &Mesh3D::new(Vec::<[f32; 3]>::new()))?;
        }
        if w.workspace_violation {
            self.say("WARN", format!("tick {}: the gripper hit the workspace wall", w.header.seq))?;
        }
        Ok(())
    }

    /// Logs an emergency stop.
    pub fn estop(&mut self, e: &EmergencyStop) -> Result<(), VizError> {
        self.at(e.header.stamp_ns, None);
        let what = if e.engage { "engaged" } else { "released" };
        self.say("ERROR", format!("emergency stop {what} by {}: {}", e.header.sender, e.reason))
    }

    /// Logs the predictor's active model.
    pub fn active_model(&mut self, a: &ActiveModel) -> Result<(), VizError> {
        self.at(a.header.stamp_ns, None);
        self.say("INFO", format!("predictor model {} active on {}", a.info.id, a.device))
    }
}

fn f32s(p: &[f64; 3]) -> [f32; 3] {
    [p[0] as f32, p[1] as f32, p[2] as f32]
}

fn points(pts: &[[f64; 3]], colors: &[Color]) -> Points3D {
    Points3D::new(pts.iter().map(f32s)).with_colors(colors.iter().copied()).with_radii([Radius::new_scene_units(POINT_RADIUS_M)])
}

fn strip(pts: &[[f64; 3]], closed: bool, color: Color) -> LineStrips3D {
    let mut line: Vec<[f32; 3]> = pts.iter().map(f32s).collect();
    if closed && let Some(&first) = line.first() {
        line.push(first);
    }
    LineStrips3D::new([line]).with_colors([color]).with_radii([Radius::new_scene_units(LINE_RADIUS_M)])
}

/// How many draw errors are reported one by one before they are only counted.
const REPORTED_ERRORS: u64 = 5;

/// Draws one message; a failure is counted in `failed` and reported while few.
fn draw_one(view: &mut LiveView, key: &str, payload: &[u8], failed: &mut u64) {
    if let Err(error) = view.on_wire(payload) {
        *failed += 1;
        if *failed <= REPORTED_ERRORS {
            tracing::warn!(key, %error, "not drawn");
        } else if *failed == REPORTED_ERRORS + 1 {
            tracing::warn!("more messages not drawn; only counting them from now on");
        }
    }
}

/// Draws every `(key, payload)` in order, as from a recording: the view's timelines come
/// from the messages' own stamps and ticks, so this runs as fast as it can. Returns how
/// many were offered; what was drawn and what not is in [`LiveView::counts`].
pub fn draw_all<'a>(view: &mut LiveView, messages: impl IntoIterator<Item = (&'a str, &'a [u8])>) -> u64 {
    let (mut offered, mut failed) = (0, 0);
    for (key, payload) in messages {
        offered += 1;
        draw_one(view, key, payload, &mut failed);
    }
    offered
}

/// Subscribes to `keys` on `session` and draws what arrives until `stop` resolves or
/// `duration` passes. Returns how many messages arrived.
pub async fn follow(
    session: &zenoh::Session,
    keys: &[zenoh::key_expr::OwnedKeyExpr],
    view: &mut LiveView,
    duration: Option<std::time::Duration>,
    stop: impl std::future::Future<Output = ()>,
) -> Result<u64, VizError> {
    let mut failed = 0;
    protocol::session::for_each_sample::<VizError>(session, keys, duration, stop, |key, payload, _| {
        draw_one(view, key, payload, &mut failed);
        Ok(())
    })
    .await
}
