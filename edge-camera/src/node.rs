//! The camera edge node: frames in, `Observation`s out on Zenoh.
//!
//! Per frame k: extract → fuse (prior: the predictor's `Prediction` for k if it arrived
//! before its deadline, else the last fused shape) → fit the feature vector s_k with the
//! `shape` crate (§III) → publish `Observation` on `keys::observation(cell, camera)`.
//!
//! [`CameraPipeline`] is the per-frame work with no network, so it can be tested and run
//! in-process; [`run_node`] wires it to a Zenoh session. Frames come from a
//! [`NodeSource`]: any [`FrameSource`] pulled at the configured rate (the in-process
//! [`SimSource`](crate::SimSource), a [`ReplaySource`](crate::ReplaySource)), or the robot
//! edge's simulated world, rendered here from each `WorldState` on `keys::world(cell)`.
//!
//! Clocks: every frame is stamped with this machine's wall clock when it is captured (a
//! sim or replay frame's own time is replaced), and predictions are stamped when they
//! arrive, so the prediction deadline compares two readings of one clock.
//!
//! Nothing received is trusted: a `WorldState` or `Prediction` that does not decode, a
//! frame a source fails on, a frame the extractor or fitter rejects, is logged, counted in
//! [`NodeCounters`] and skipped. The node ends only on shutdown, at the end of a finite
//! source, or if its Zenoh declarations fail at start.

use std::future::Future;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use shapeservo_protocol as protocol;
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{CameraId, CellId, FeatureSpecRef, Header, MessageKind, ModelId, NodeId, Observation};
use shapeservo_shape::{FeatureExtractor, FeatureSpec};
use shapeservo_sim::{Camera, WorldSnapshot};
use tokio::sync::mpsc;
use zenoh::qos::{CongestionControl, Priority, Reliability};

use crate::extract::Extractor;
use crate::fusion::{FilledFrom, Fusion, FusionConfig, FusionOutcome, NearestPointRegistrar, Prediction};
use crate::{CameraError, ExtractionConfig, FrameSource, RgbdFrame, ShapeSpec};

fn literal_node_id() -> NodeId {
    NodeId::new("edge-camera").unwrap_or_else(|_| unreachable!("\"edge-camera\" is a valid id"))
}

fn literal_camera_id() -> CameraId {
    CameraId::new("camera").unwrap_or_else(|_| unreachable!("\"camera\" is a valid id"))
}

/// The node's configuration file (`camera.json`). Every field has a default.
///
/// `fusion.num_points` is always taken from `extraction.shape`, so that the two can never
/// disagree. `features` defaults to the paper's Table 3 spec for the shape kind with N set
/// from `extraction.shape`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NodeConfig {
    /// This node's id in message headers and its liveliness token.
    pub node_id: NodeId,
    /// The camera id in the observation key.
    pub camera: CameraId,
    /// Frame rate for sources that are pulled (in-process sim, replay).
    pub rate_hz: f64,
    pub extraction: ExtractionConfig,
    pub fusion: FusionConfig,
    pub registrar: NearestPointRegistrar,
    /// The feature specification s_k is fitted with.
    pub features: Option<FeatureSpec>,
    /// For an MLS spec without a stored PCA basis: fit the basis on this many fully visible
    /// frames first (observations are published unusable meanwhile). 0 keeps the spec's
    /// basis, or the shape crate's fixed DCT basis when it has none; 1 is not allowed,
    /// because one frame has no variation to fit a basis to.
    pub pca_calibration_frames: usize,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            node_id: literal_node_id(),
            camera: literal_camera_id(),
            rate_hz: 10.0,
            extraction: ExtractionConfig::default(),
            fusion: FusionConfig::default(),
            registrar: NearestPointRegistrar::default(),
            features: None,
            pca_calibration_frames: 0,
        }
    }
}

impl NodeConfig {
    /// The defaults, with extraction matched to the `sim` crate's rendering of
    /// `scenario` ([`ExtractionConfig::for_sim`]).
    pub fn for_sim(scenario: &shapeservo_sim::Scenario) -> Self {
        Self { extraction: ExtractionConfig::for_sim(scenario), ..Self::default() }
    }

    pub fn validate(&self) -> Result<(), CameraError> {
        self.extraction.validate()?;
        self.fusion_config().validate()?;
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(CameraError::InvalidConfig { field: "rate_hz", reason: format!("{} must be in (0, 1000]", self.rate_hz) });
        }
        if self.pca_calibration_frames == 1 {
            return Err(CameraError::InvalidConfig {
                field: "pca_calibration_frames",
                reason: "one frame has no variation to fit a PCA basis to; use 0 or at least 2".into(),
            });
        }
        let spec = self.feature_spec()?;
        let n = self.extraction.shape.num_points();
        if spec.num_points() != n {
            return Err(CameraError::InvalidConfig {
                field: "features",
                reason: format!("the spec fits N = {} points, the extraction gives {n}", spec.num_points()),
            });
        }
        let kind_matches = matches!(
            (self.extraction.shape, spec.kind()),
            (ShapeSpec::Centerline { .. }, shapeservo_shape::ShapeKind::Centerline | shapeservo_shape::ShapeKind::Rigid)
                | (ShapeSpec::Contour { .. }, shapeservo_shape::ShapeKind::Contour | shapeservo_shape::ShapeKind::Rigid)
                | (ShapeSpec::Surface { .. }, shapeservo_shape::ShapeKind::Surface | shapeservo_shape::ShapeKind::Rigid)
        );
        if !kind_matches {
            return Err(CameraError::InvalidConfig {
                field: "features",
                reason: format!("a {} spec does not fit the extracted {:?}", spec.kind().name(), self.extraction.shape),
            });
        }
        Ok(())
    }

    /// Parses and validates a JSON config.
    pub fn from_json(text: &str) -> Result<Self, CameraError> {
        let config: Self =
            serde_json::from_str(text).map_err(|e| CameraError::InvalidConfig { field: "json", reason: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads, parses and validates a JSON config file.
    pub fn from_file(path: &Path) -> Result<Self, CameraError> {
        let text = std::fs::read_to_string(path).map_err(|source| CameraError::Io { path: path.to_path_buf(), source })?;
        Self::from_json(&text)
    }

    /// The fusion settings with N from the extraction.
    pub fn fusion_config(&self) -> FusionConfig {
        FusionConfig { num_points: self.extraction.shape.num_points(), ..self.fusion }
    }

    /// The configured feature spec, or Table 3's for the extracted shape kind with its N.
    pub fn feature_spec(&self) -> Result<FeatureSpec, CameraError> {
        if let Some(spec) = &self.features {
            return Ok(spec.clone());
        }
        let (kind, n) = match self.extraction.shape {
            ShapeSpec::Centerline { num_points } => (shapeservo_shape::ShapeKind::Centerline, num_points),
            ShapeSpec::Contour { num_points } => (shapeservo_shape::ShapeKind::Contour, num_points),
            ShapeSpec::Surface { rows, cols } => (shapeservo_shape::ShapeKind::Surface, rows * cols),
        };
        let mut params = FeatureSpec::table3(kind).params().clone();
        params.num_points = n;
        Ok(FeatureSpec::new(params)?)
    }

    /// The period of pulled sources.
    pub fn period(&self) -> Result<Duration, CameraError> {
        Duration::try_from_secs_f64(1.0 / self.rate_hz)
            .map_err(|e| CameraError::InvalidConfig { field: "rate_hz", reason: e.to_string() })
    }
}

/// The feature fitter, or the frames it is still waiting for to fit its PCA basis.
#[derive(Debug)]
enum Features {
    Ready(Box<FeatureExtractor>),
    Calibrating { spec: FeatureSpec, shapes: Vec<Vec<Point3<f64>>>, needed: usize },
}

/// The per-frame work of the node, with no network: extract, fuse, fit, and build the
/// `Observation`.
#[derive(Debug)]
pub struct CameraPipeline {
    extractor: Extractor,
    fusion: Fusion<NearestPointRegistrar>,
    features: Features,
    feature_buf: Vec<f64>,
    camera: CameraId,
    node_id: NodeId,
}

impl CameraPipeline {
    pub fn new(config: &NodeConfig) -> Result<Self, CameraError> {
        config.validate()?;
        let spec = config.feature_spec()?;
        let needs_basis = spec.pca_components().is_some() && spec.pca_basis().is_none();
        let features = if needs_basis && config.pca_calibration_frames >= 2 {
            Features::Calibrating { spec, shapes: Vec::new(), needed: config.pca_calibration_frames }
        } else {
            Features::Ready(Box::new(FeatureExtractor::new(&spec)?))
        };
        Ok(Self {
            extractor: Extractor::new(config.extraction.clone())?,
            fusion: Fusion::new(config.fusion_config(), config.registrar)?,
            features,
            feature_buf: Vec::new(),
            camera: config.camera.clone(),
            node_id: config.node_id.clone(),
        })
    }

    /// The spec features are fitted with, once it is fixed (after PCA calibration).
    pub fn feature_spec(&self) -> Option<&FeatureSpec> {
        match &self.features {
            Features::Ready(fx) => Some(fx.spec()),
            Features::Calibrating { .. } => None,
        }
    }

    /// Keeps a prediction received at `received_at_ns` (wall clock) for the frame it is
    /// for. Wrong N or non-finite points are an error.
    pub fn offer_prediction(&mut self, prediction: &protocol::Prediction, received_at_ns: u64) -> Result<(), CameraError> {
        self.fusion.offer_prediction(Prediction {
            model_id: prediction.model.as_str().to_owned(),
            seq: prediction.for_seq,
            points: prediction.points.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect(),
            received_at_ns,
        })
    }

    /// Turns frame `seq` (captured at `frame.timestamp_ns`) into its observation.
    /// An `Err` is about this frame only; the pipeline is ready for the next one.
    pub fn process(&mut self, seq: u64, frame: &RgbdFrame) -> Result<Observation, CameraError> {
        let extraction = self.extractor.extract(frame)?;
        let outcome = self.fusion.fuse(seq, frame.timestamp_ns, &extraction)?;
        let fused = match outcome {
            FusionOutcome::Fused(shape) => shape,
            FusionOutcome::Unusable(why) => {
                tracing::debug!(seq, ?why, "frame unusable");
                return self.unusable(seq, frame.timestamp_ns);
            }
        };
        if let Features::Calibrating { spec, shapes, needed } = &mut self.features {
            if fused.filled_from == FilledFrom::None {
                shapes.push(fused.points.clone());
            }
            if shapes.len() < *needed {
                tracing::info!(seq, have = shapes.len(), needed = *needed, "collecting clear frames for the PCA basis");
                return self.unusable(seq, frame.timestamp_ns);
            }
            let calibrated = spec.with_pca_from(shapes)?;
            tracing::info!(seq, spec_hash = calibrated.spec_hash(), "PCA basis fixed");
            self.features = Features::Ready(Box::new(FeatureExtractor::new(&calibrated)?));
        }
        let Features::Ready(fitter) = &mut self.features else {
            return Err(CameraError::Fit(shapeservo_shape::FitError::Calibration("PCA basis missing after calibration".into())));
        };
        self.feature_buf.resize(fitter.feature_dim(), 0.0);
        fitter.extract(&fused.points, &mut self.feature_buf)?;
        if self.feature_buf.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::Fit(shapeservo_shape::FitError::Calibration("non-finite features".into())));
        }
        let filled_from = match fused.filled_from {
            FilledFrom::None => protocol::FilledFrom::None,
            FilledFrom::Hold => protocol::FilledFrom::Hold,
            FilledFrom::Prediction { model_id, seq } => protocol::FilledFrom::Prediction {
                model: ModelId::new(model_id).map_err(|e| CameraError::Protocol(e.to_string()))?,
                seq,
            },
        };
        Ok(Observation {
            header: Header::new(MessageKind::Observation, seq, self.node_id.clone()),
            camera: self.camera.clone(),
            capture_stamp_ns: frame.timestamp_ns,
            usable: true,
            points: fused.points.iter().map(|p| [p.x, p.y, p.z]).collect(),
            visible: fused.visible,
            filled_from,
            feature_spec: spec_ref(fitter.spec())?,
            features: self.feature_buf.clone(),
        })
    }

    fn unusable(&self, seq: u64, capture_stamp_ns: u64) -> Result<Observation, CameraError> {
        let feature_spec = match &self.features {
            Features::Ready(fx) => spec_ref(fx.spec())?,
            Features::Calibrating { .. } => FeatureSpecRef { hash: 0, dim: 0 },
        };
        Ok(Observation {
            header: Header::new(MessageKind::Observation, seq, self.node_id.clone()),
            camera: self.camera.clone(),
            capture_stamp_ns,
            usable: false,
            points: Vec::new(),
            visible: Vec::new(),
            filled_from: protocol::FilledFrom::None,
            feature_spec,
            features: Vec::new(),
        })
    }
}

fn spec_ref(spec: &FeatureSpec) -> Result<FeatureSpecRef, CameraError> {
    let dim = u32::try_from(spec.feature_dim()).map_err(|e| CameraError::Protocol(format!("feature dimension: {e}")))?;
    Ok(FeatureSpecRef { hash: spec.spec_hash(), dim })
}

/// Renders the robot edge's simulated world for tick `state.header.seq`, stamped
/// `capture_stamp_ns`. The snapshot bytes are the sim crate's `WorldSnapshot` in postcard;
/// anything else, or trailing bytes, is an error.
pub fn render_world_state(camera: &Camera, state: &protocol::WorldState, capture_stamp_ns: u64) -> Result<RgbdFrame, CameraError> {
    let (snapshot, rest): (WorldSnapshot, &[u8]) = postcard::take_from_bytes(&state.snapshot)
        .map_err(|e| CameraError::Protocol(format!("world snapshot does not decode: {e}")))?;
    if !rest.is_empty() {
        return Err(CameraError::Protocol(format!("world snapshot has {} trailing bytes", rest.len())));
    }
    let rendered = camera.render_snapshot(&snapshot).map_err(|e| CameraError::Sim(e.to_string()))?;
    crate::sim_source::rendered_to_frame(&rendered, state.header.seq, capture_stamp_ns)
}

/// Where the node's frames come from.
pub enum NodeSource {
    /// A source pulled at `rate_hz`: the in-process sim, a replay, a camera. The frame's
    /// own seq is the observation's seq.
    Frames(Box<dyn FrameSource + Send>),
    /// The robot edge's sim world: each `WorldState` on `keys::world(cell)` is rendered
    /// with this camera, and its `header.seq` (the control tick k) is the observation's seq.
    RemoteSim(Box<Camera>),
}

impl std::fmt::Debug for NodeSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NodeSource::Frames(_) => f.write_str("NodeSource::Frames(..)"),
            NodeSource::RemoteSim(_) => f.write_str("NodeSource::RemoteSim(..)"),
        }
    }
}

/// What the node did, counted as it runs (shared, so tests and logs can read it live).
#[derive(Debug, Default)]
pub struct NodeCounters {
    /// Frames captured (or rendered) and processed.
    pub frames: AtomicU64,
    /// Observations published (usable or not).
    pub published: AtomicU64,
    /// Observations published with `usable = false`.
    pub unusable: AtomicU64,
    /// Frames skipped on an error of the source, the extractor, fusion or the fit.
    pub bad_frames: AtomicU64,
    /// `WorldState` payloads that did not decode or render.
    pub bad_world_states: AtomicU64,
    /// `Prediction` payloads that did not decode or did not fit (wrong N).
    pub bad_predictions: AtomicU64,
    /// Predictions accepted for fusion.
    pub predictions: AtomicU64,
    /// Received messages dropped because the node was behind.
    pub dropped: AtomicU64,
    /// Observations that could not be encoded or put.
    pub publish_errors: AtomicU64,
}

impl NodeCounters {
    pub fn get(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }

    fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

/// Why [`run_node`] returned without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeExit {
    Shutdown,
    /// A finite source (a replay) has no more frames.
    EndOfStream,
}

/// Queue depths between Zenoh callbacks and the frame loop. Per-tick data that waits
/// longer than a few ticks is worthless, so a full queue drops (and counts) the newcomer.
const WORLD_QUEUE: usize = 4;
const PREDICTION_QUEUE: usize = 16;

/// Runs the camera node on `session` for `cell` until `shutdown` resolves (or a finite
/// source ends). Subscribes to `keys::prediction(cell)` (and, for
/// [`NodeSource::RemoteSim`], `keys::world(cell)`), publishes on
/// `keys::observation(cell, camera)` (reliable, drop, `DataHigh`, express), and declares
/// the liveliness token `keys::alive(cell, Camera, node_id)`.
pub async fn run_node(
    session: &zenoh::Session,
    cell: &CellId,
    config: &NodeConfig,
    source: NodeSource,
    counters: Arc<NodeCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeExit, CameraError> {
    let pipeline = CameraPipeline::new(config)?;
    let transport = |e: zenoh::Error| CameraError::Transport(e.to_string());
    let key_err = |e: keys::KeyError| CameraError::Protocol(e.to_string());

    let (prediction_tx, mut prediction_rx) = mpsc::channel::<(protocol::Prediction, u64)>(PREDICTION_QUEUE);
    let prediction_key = keys::prediction(cell).map_err(key_err)?;
    let prediction_sub = {
        let counters = counters.clone();
        let key = prediction_key.clone();
        session
            .declare_subscriber(&prediction_key)
            .callback(move |sample| {
                let received_at_ns = protocol::now_ns();
                let bytes = sample.payload().to_bytes();
                match protocol::decode::<protocol::Prediction>(&bytes) {
                    Err(error) => {
                        tracing::warn!(%key, %error, len = bytes.len(), "undecodable prediction dropped");
                        NodeCounters::bump(&counters.bad_predictions);
                    }
                    Ok(prediction) => {
                        if prediction_tx.try_send((prediction, received_at_ns)).is_err() {
                            tracing::warn!(%key, "prediction queue full; prediction dropped");
                            NodeCounters::bump(&counters.dropped);
                        }
                    }
                }
            })
            .await
            .map_err(transport)?
    };

    let (world_tx, mut world_rx) = mpsc::channel::<(protocol::WorldState, u64)>(WORLD_QUEUE);
    let (camera, frames, world_sub) = match source {
        NodeSource::Frames(frames) => (None, Some(frames), None),
        NodeSource::RemoteSim(camera) => {
            let world_key = keys::world(cell).map_err(key_err)?;
            let counters = counters.clone();
            let key = world_key.clone();
            let sub = session
                .declare_subscriber(&world_key)
                .callback(move |sample| {
                    let captured_at_ns = protocol::now_ns();
                    let bytes = sample.payload().to_bytes();
                    match protocol::decode::<protocol::WorldState>(&bytes) {
                        Err(error) => {
                            tracing::warn!(%key, %error, len = bytes.len(), "undecodable world state dropped");
                            NodeCounters::bump(&counters.bad_world_states);
                        }
                        Ok(state) => {
                            if world_tx.try_send((state, captured_at_ns)).is_err() {
                                tracing::debug!(%key, "world queue full; world state dropped");
                                NodeCounters::bump(&counters.dropped);
                            }
                        }
                    }
                })
                .await
                .map_err(transport)?;
            (Some(camera), None, Some(sub))
        }
    };

    let observation_key = keys::observation(cell, &config.camera).map_err(key_err)?;
    let publisher = session
        .declare_publisher(observation_key.clone())
        .reliability(Reliability::Reliable)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::DataHigh)
        .express(true)
        .await
        .map_err(transport)?;
    let token = session
        .liveliness()
        .declare_token(keys::alive(cell, Role::Camera, &config.node_id).map_err(key_err)?)
        .await
        .map_err(transport)?;
    tracing::info!(%cell, camera = %config.camera, node = %config.node_id, key = %observation_key,
        remote_sim = camera.is_some(), rate_hz = config.rate_hz, "camera edge node running");

    let mut state = LoopState { pipeline: Some(pipeline), frames, camera, counters: counters.clone() };
    let mut interval = tokio::time::interval(config.period()?);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    let pulled = state.frames.is_some();

    let exit = loop {
        // Shutdown first; predictions before frames, so that one that is already here is
        // offered before the frame it is for.
        tokio::select! {
            biased;
            () = &mut shutdown => break Ok(NodeExit::Shutdown),
            Some((prediction, received_at_ns)) = prediction_rx.recv() => state.offer(&prediction, received_at_ns),
            _ = interval.tick(), if pulled => {
                state.drain(&mut prediction_rx);
                match state.pull_and_process().await {
                    Ok(Some(Some(obs))) => publish(&state.counters, &publisher, &obs).await,
                    Ok(Some(None)) => {}
                    Ok(None) => break Ok(NodeExit::EndOfStream),
                    Err(e) => break Err(e),
                }
            }
            Some((mut world, mut captured_at_ns)) = world_rx.recv(), if !pulled => {
                // Latest only: a camera slower than the robot renders the newest world and
                // skips the ones that queued meanwhile, so it never falls behind.
                while let Ok((newer, at)) = world_rx.try_recv() {
                    (world, captured_at_ns) = (newer, at);
                    NodeCounters::bump(&state.counters.dropped);
                }
                state.drain(&mut prediction_rx);
                match state.render_and_process(world, captured_at_ns).await {
                    Ok(Some(obs)) => publish(&state.counters, &publisher, &obs).await,
                    Ok(None) => {}
                    Err(e) => break Err(e),
                }
            }
        }
    };

    drop(token);
    if let Some(sub) = world_sub
        && let Err(e) = sub.undeclare().await
    {
        tracing::warn!(error = %e, "world subscriber undeclare failed");
    }
    if let Err(e) = prediction_sub.undeclare().await {
        tracing::warn!(error = %e, "prediction subscriber undeclare failed");
    }
    if let Err(e) = publisher.undeclare().await {
        tracing::warn!(error = %e, "observation publisher undeclare failed");
    }
    tracing::info!(
        frames = NodeCounters::get(&counters.frames),
        published = NodeCounters::get(&counters.published),
        bad_frames = NodeCounters::get(&counters.bad_frames),
        bad_world_states = NodeCounters::get(&counters.bad_world_states),
        bad_predictions = NodeCounters::get(&counters.bad_predictions),
        predictions = NodeCounters::get(&counters.predictions),
        "camera edge node stopped"
    );
    exit
}

/// The frame loop's state. The pipeline and the source move onto tokio's blocking pool
/// for each frame (extraction takes milliseconds) and come back with the result.
struct LoopState {
    pipeline: Option<CameraPipeline>,
    frames: Option<Box<dyn FrameSource + Send>>,
    camera: Option<Box<Camera>>,
    counters: Arc<NodeCounters>,
}

fn lost() -> CameraError {
    CameraError::InvalidFrame("the frame pipeline was lost to a panic".into())
}

impl LoopState {
    fn offer(&mut self, prediction: &protocol::Prediction, received_at_ns: u64) {
        let Some(pipeline) = self.pipeline.as_mut() else { return };
        tracing::debug!(for_seq = prediction.for_seq, received_at_ns, "prediction received");
        match pipeline.offer_prediction(prediction, received_at_ns) {
            Ok(()) => NodeCounters::bump(&self.counters.predictions),
            Err(error) => {
                tracing::warn!(%error, for_seq = prediction.for_seq, "prediction rejected");
                NodeCounters::bump(&self.counters.bad_predictions);
            }
        }
    }

    fn drain(&mut self, rx: &mut mpsc::Receiver<(protocol::Prediction, u64)>) {
        while let Ok((prediction, received_at_ns)) = rx.try_recv() {
            self.offer(&prediction, received_at_ns);
        }
    }

    /// `Ok(None)`: the source ended. `Ok(Some(None))`: this frame was bad and skipped.
    async fn pull_and_process(&mut self) -> Result<Option<Option<Observation>>, CameraError> {
        let (mut pipeline, mut frames) = match (self.pipeline.take(), self.frames.take()) {
            (Some(p), Some(f)) => (p, f),
            _ => return Err(lost()),
        };
        let joined = tokio::task::spawn_blocking(move || {
            let result = match frames.next_frame() {
                Ok(Some(mut frame)) => {
                    frame.timestamp_ns = protocol::now_ns();
                    let seq = frame.seq;
                    Ok(Some(pipeline.process(seq, &frame)))
                }
                Ok(None) => Ok(None),
                Err(e) => Err(e),
            };
            (pipeline, frames, result)
        })
        .await;
        let (pipeline, frames, result) = joined.map_err(|_| lost())?;
        self.pipeline = Some(pipeline);
        self.frames = Some(frames);
        match result {
            Ok(None) => Ok(None),
            Ok(Some(processed)) => Ok(Some(self.count(processed))),
            Err(error) => {
                tracing::warn!(%error, "source failed on a frame; skipped");
                NodeCounters::bump(&self.counters.bad_frames);
                Ok(Some(None))
            }
        }
    }

    async fn render_and_process(&mut self, world: protocol::WorldState, captured_at_ns: u64) -> Result<Option<Observation>, CameraError> {
        let (mut pipeline, camera) = match (self.pipeline.take(), self.camera.take()) {
            (Some(p), Some(c)) => (p, c),
            _ => return Err(lost()),
        };
        tracing::debug!(seq = world.header.seq, captured_at_ns, "world state to render");
        let joined = tokio::task::spawn_blocking(move || {
            let result = render_world_state(&camera, &world, captured_at_ns)
                .map(|frame| pipeline.process(world.header.seq, &frame));
            (pipeline, camera, result)
        })
        .await;
        let (pipeline, camera, result) = joined.map_err(|_| lost())?;
        self.pipeline = Some(pipeline);
        self.camera = Some(camera);
        match result {
            Ok(processed) => Ok(self.count(processed)),
            Err(error) => {
                tracing::warn!(%error, "world state does not render; skipped");
                NodeCounters::bump(&self.counters.bad_world_states);
                Ok(None)
            }
        }
    }

    fn count(&self, processed: Result<Observation, CameraError>) -> Option<Observation> {
        NodeCounters::bump(&self.counters.frames);
        match processed {
            Ok(obs) => Some(obs),
            Err(error) => {
                tracing::warn!(%error, "frame failed; skipped");
                NodeCounters::bump(&self.counters.bad_frames);
                None
            }
        }
    }
}

/// Encodes and puts one observation; failures are logged and counted.
async fn publish(counters: &NodeCounters, publisher: &zenoh::pubsub::Publisher<'_>, obs: &Observation) {
    let bytes = match protocol::encode(obs) {
        Ok(bytes) => bytes,
        Err(error) => {
            tracing::error!(%error, seq = obs.header.seq, "observation not encodable");
            NodeCounters::bump(&counters.publish_errors);
            return;
        }
    };
    match publisher.put(bytes).await {
        Ok(()) => {
            NodeCounters::bump(&counters.published);
            if !obs.usable {
                NodeCounters::bump(&counters.unusable);
            }
            tracing::debug!(seq = obs.header.seq, usable = obs.usable, filled_from = ?obs.filled_from, "observation published");
        }
        Err(error) => {
            tracing::warn!(%error, seq = obs.header.seq, "observation put failed");
            NodeCounters::bump(&counters.publish_errors);
        }
    }
}
