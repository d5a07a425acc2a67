//! The camera edge's per-frame work, with no network: extract → fuse (prior: the
//! predictor's `Prediction` for frame k if it arrived before its deadline, else the last
//! fused shape) → fit the feature vector s_k with the `shape` crate (§III) → build the
//! `Observation`.
//!
//! [`CameraPipeline`] is what the node ([`crate::node`]) runs per frame and what the
//! in-process cell (`shapeservo-cell`) runs per tick, so that both go through the same
//! code. [`NodeConfig`] is the node's configuration file, shared by both.

use std::path::Path;
use std::time::Duration;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use shapeservo_protocol as protocol;
use shapeservo_protocol::{CameraId, FeatureSpecRef, Header, MessageKind, ModelId, NodeId, Observation};
use shapeservo_shape::{FeatureExtractor, FeatureSpec};
use shapeservo_sim::{Camera, OccluderState, World, WorldSnapshot};

use crate::extract::{Extraction, Extractor};
use crate::fusion::{FilledFrom, Fusion, FusionConfig, FusionOutcome, NearestPointRegistrar, Prediction};
use crate::{CameraError, ExtractionConfig, GroundTruth, RgbdFrame, ShapeSpec};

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
            rate_hz: 1.0 / shapeservo_protocol::limits::CONTROL_PERIOD_S,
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
        // A sheet fitted in its own frame is also sampled at that frame's fixed sites.
        let sheet_frame = if spec.kind() == shapeservo_shape::ShapeKind::Surface { spec.surface_frame().copied() } else { None };
        let needs_basis = spec.pca_components().is_some() && spec.pca_basis().is_none();
        let features = if needs_basis && config.pca_calibration_frames >= 2 {
            Features::Calibrating { spec, shapes: Vec::new(), needed: config.pca_calibration_frames }
        } else {
            Features::Ready(Box::new(FeatureExtractor::new(&spec)?))
        };
        let mut extractor = Extractor::new(config.extraction.clone())?;
        extractor.set_surface_frame(sheet_frame);
        Ok(Self {
            extractor,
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
        let extraction = self.extract(frame)?;
        self.process_extracted(seq, frame.timestamp_ns, &extraction)
    }

    /// The first half of [`process`](Self::process): what the frame shows.
    pub fn extract(&mut self, frame: &RgbdFrame) -> Result<Extraction, CameraError> {
        self.extractor.extract(frame)
    }

    /// Whether frame `seq` is worth waiting for its prediction before the second half
    /// (see [`Fusion::awaits_prediction`]).
    pub fn awaits_prediction(&self, seq: u64, extraction: &Extraction) -> bool {
        self.fusion.awaits_prediction(seq, extraction)
    }

    /// How long after its capture a frame's prediction may arrive.
    pub fn prediction_deadline_ns(&self) -> u64 {
        self.fusion.config().prediction_deadline_ns
    }

    /// The second half of [`process`](Self::process): fuse with the best prior, fit and
    /// build the observation of frame `seq`, captured at `capture_stamp_ns`.
    pub fn process_extracted(&mut self, seq: u64, capture_stamp_ns: u64, extraction: &Extraction) -> Result<Observation, CameraError> {
        let outcome = self.fusion.fuse(seq, capture_stamp_ns, extraction)?;
        let fused = match outcome {
            FusionOutcome::Fused(shape) => shape,
            FusionOutcome::Unusable(why) => {
                tracing::debug!(seq, ?why, "frame unusable");
                return self.unusable(seq, capture_stamp_ns);
            }
        };
        if let Features::Calibrating { spec, shapes, needed } = &mut self.features {
            if fused.filled_from == FilledFrom::None {
                shapes.push(fused.points.clone());
            }
            if shapes.len() < *needed {
                tracing::info!(seq, have = shapes.len(), needed = *needed, "collecting clear frames for the PCA basis");
                return self.unusable(seq, capture_stamp_ns);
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
            frame: shapeservo_protocol::Frame::Camera,
            header: Header::new(MessageKind::Observation, seq, self.node_id.clone()),
            camera: self.camera.clone(),
            capture_stamp_ns,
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
            frame: shapeservo_protocol::Frame::Camera,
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

/// Renders `world` as the scenario's camera sees it with `occluder` in place, as frame
/// `seq` stamped with the world's time, with the sim's ground truth for that frame.
pub fn render_world(camera: &Camera, world: &World, occluder: &OccluderState, seq: u64) -> Result<(RgbdFrame, GroundTruth), CameraError> {
    render_world_view(camera, world, occluder, seq, 0)
}

/// [`render_world`] with the depth noise drawn as for the world's tick plus `view`: view
/// 0 is the frame the camera takes now, and each other view another look at the same
/// instant, with noise of its own.
pub fn render_world_view(camera: &Camera, world: &World, occluder: &OccluderState, seq: u64, view: u64) -> Result<(RgbdFrame, GroundTruth), CameraError> {
    let mut snapshot = world.snapshot();
    snapshot.occluder = occluder.clone();
    snapshot.tick = snapshot.tick.wrapping_add(view);
    let rendered = camera.render_snapshot(&snapshot).map_err(|e| CameraError::Sim(e.to_string()))?;
    let stamp_ns = (world.time_s().max(0.0) * 1e9) as u64;
    let frame = crate::sim_source::rendered_to_frame(&rendered, seq, stamp_ns)?;
    Ok((frame, GroundTruth { points_camera: rendered.gt_points_camera, visible: rendered.gt_visible }))
}
