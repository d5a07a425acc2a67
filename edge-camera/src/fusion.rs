//! Occlusion-aware fusion: choose a prior for the hidden part and register the
//! visible part to it (§IV: the SPN fills in what the camera cannot see).
//!
//! The prior is the prediction ĉ_k made for this frame, if it arrived before
//! its deadline; otherwise the last fused shape (hold). The registration is
//! behind [`Registrar`], so the shape crate's `register_to_prior` can plug in.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::extract::{ExtractedShape, Extraction, ObservedRun, RegistrationInput, ShapeKind, Unusable};
use crate::CameraError;

/// Where the hidden points of an observation came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum FilledFrom {
    /// Nothing was hidden.
    None,
    /// A fresh prediction for this frame.
    Prediction { model_id: String, seq: u64 },
    /// The last fused shape, held over.
    Hold,
}

/// A shape predicted for frame `seq`, stamped when it arrived.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    pub model_id: String,
    /// The frame this prediction is for.
    pub seq: u64,
    pub points: Vec<Point3<f64>>,
    /// Arrival time, in the same clock as the frames' timestamps.
    pub received_at_ns: u64,
}

/// The result of registering a partial observation to a prior.
#[derive(Debug, Clone, PartialEq)]
pub struct Registered {
    pub points: Vec<Point3<f64>>,
    pub visible: Vec<bool>,
}

/// Registers what the camera saw to a prior of N points: points with visible
/// support take the observation, the others follow the prior.
pub trait Registrar {
    fn register(&self, observation: &RegistrationInput<'_>, prior: &[Point3<f64>]) -> Result<Registered, CameraError>;

    /// The same for a prior that is a prediction for this frame rather than the last
    /// shape held over; by default no different.
    fn register_prediction(&self, observation: &RegistrationInput<'_>, prior: &[Point3<f64>]) -> Result<Registered, CameraError> {
        self.register(observation, prior)
    }
}

/// A simple registrar: each prior point snaps to its closest point on the
/// observed runs if that is within `match_radius_m`, unless the closest point
/// is a cut end of a run and farther than `end_tolerance_m` (the prior point
/// then lies beyond what was seen, under the occluder). A surface sampled at fixed
/// sites ([`RegistrationInput::fixed_sites`]) takes its seen sites as measured instead:
/// snapping a site to the nearest seen pixel moved it within the sheet by up to the pixel
/// spacing (with the next frame's clear view as the prior, its seen points were 3.0 mm
/// from the clear view's, sheet CM3, seed 1). Points
/// without support move with the inverse-distance weighted displacement of
/// their `neighbours` nearest supported points, so that the filled part joins
/// what is seen at the visibility boundary (`correct_hidden`; off, they keep the
/// prior's positions). A held shape does not move with the object, and this is what
/// moves it; a prediction has moved already, and `correct_predictions` says for which
/// shapes it is shifted too ([`PredictionShift`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NearestPointRegistrar {
    pub match_radius_m: f64,
    pub end_tolerance_m: f64,
    pub neighbours: usize,
    /// Shift the hidden points by the seen points' offsets from the prior (default on).
    #[serde(default = "correct_hidden_default")]
    pub correct_hidden: bool,
    /// Which predicted fills are shifted too (default: none).
    #[serde(default)]
    pub correct_predictions: PredictionShift,
    /// With a positive length ℓ, the shift fades with the distance d from the seen points:
    /// a zero shift joins the inverse-distance average with weight 1/ℓ², so a hidden point
    /// d ≫ ℓ from every seen one keeps the prior, and one at the boundary moves with it.
    /// 0 (the default) shifts every hidden point by the full average.
    #[serde(default)]
    pub correction_length_m: f64,
}

fn correct_hidden_default() -> bool {
    true
}

/// Which shapes filled from a prediction get the seen points' offsets too.
///
/// Measured in the default CM3 runs, seeds 1–5 (experiments/README.md): with a curve's seen
/// ends anchored, the shift raised the SPN's fill error from 1.28 to 1.66 mm on the cable
/// and from 1.06 to 1.76 mm on the loop (the linear model's: 1.28 → 1.63 and 0.92 → 1.74):
/// the offsets of the seen points next to an occluder carry their own errors into every
/// hidden point. On the sheet, its sites taken as measured, it changed the SPN's little
/// (4.68 against 4.75 mm, 5 of 5 converging either way) and lowered the linear model's
/// (5.49 → 4.93 mm, and 4 → 5 of 5 converging). So by default predictions fill as they
/// are; `surfaces` suits a sheet filled by a linear model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", try_from = "PredictionShiftRepr")]
pub enum PredictionShift {
    /// Predictions fill as they are.
    #[default]
    None,
    /// Surfaces are shifted; curves fill as predicted.
    Surfaces,
    /// Every kind is shifted.
    All,
}

impl PredictionShift {
    /// Every value, as written in a config.
    pub const ALL: [PredictionShift; 3] = [PredictionShift::None, PredictionShift::Surfaces, PredictionShift::All];

    pub fn name(self) -> &'static str {
        match self {
            PredictionShift::None => "none",
            PredictionShift::Surfaces => "surfaces",
            PredictionShift::All => "all",
        }
    }

    /// Whether a prediction for a shape of `kind` is shifted.
    pub fn applies_to(self, kind: ShapeKind) -> bool {
        match self {
            PredictionShift::None => false,
            PredictionShift::Surfaces => matches!(kind, ShapeKind::Surface | ShapeKind::Rigid),
            PredictionShift::All => true,
        }
    }
}

impl std::str::FromStr for PredictionShift {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        PredictionShift::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown prediction shift {s:?}: none, surfaces or all"))
    }
}

/// What a config may hold: a name, or the boolean of configs written before the names
/// (true: every kind, false: none).
#[derive(Deserialize)]
#[serde(untagged)]
enum PredictionShiftRepr {
    Flag(bool),
    Named(String),
}

impl TryFrom<PredictionShiftRepr> for PredictionShift {
    type Error = String;

    fn try_from(repr: PredictionShiftRepr) -> Result<Self, Self::Error> {
        match repr {
            PredictionShiftRepr::Flag(true) => Ok(PredictionShift::All),
            PredictionShiftRepr::Flag(false) => Ok(PredictionShift::None),
            PredictionShiftRepr::Named(name) => name.parse(),
        }
    }
}

impl Default for NearestPointRegistrar {
    fn default() -> Self {
        Self {
            match_radius_m: 0.02,
            end_tolerance_m: 0.003,
            neighbours: 4,
            correct_hidden: true,
            correct_predictions: PredictionShift::default(),
            correction_length_m: 0.0,
        }
    }
}

/// Closest point to `p` on the runs: (squared distance, point, at a cut end).
fn closest_on(runs: &[ObservedRun], p: &Point3<f64>) -> Option<(f64, Point3<f64>, bool)> {
    let mut best: Option<(f64, Point3<f64>, bool)> = None;
    for run in runs {
        let line = &run.points;
        let Some(&first) = line.first() else { continue };
        let mut consider = |d2: f64, q: Point3<f64>, end: bool| {
            if best.is_none_or(|b| d2 < b.0) {
                best = Some((d2, q, end));
            }
        };
        if line.len() == 1 {
            consider((first - p).norm_squared(), first, run.cut_at_start || run.cut_at_end);
            continue;
        }
        let last_seg = line.len() - 2;
        for (k, seg) in line.windows(2).enumerate() {
            let (a, b) = (seg[0], seg[1]);
            let ab = b - a;
            let len2 = ab.norm_squared();
            let t = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
            let q = a + ab * t;
            let end = (run.cut_at_start && k == 0 && t <= 0.0) || (run.cut_at_end && k == last_seg && t >= 1.0);
            consider((q - p).norm_squared(), q, end);
        }
    }
    best
}

impl Registrar for NearestPointRegistrar {
    fn register(&self, observation: &RegistrationInput<'_>, prior: &[Point3<f64>]) -> Result<Registered, CameraError> {
        self.register_shifting(observation, prior, self.correct_hidden)
    }

    fn register_prediction(&self, observation: &RegistrationInput<'_>, prior: &[Point3<f64>]) -> Result<Registered, CameraError> {
        self.register_shifting(observation, prior, self.correct_hidden && self.correct_predictions.applies_to(observation.kind))
    }
}

impl NearestPointRegistrar {
    fn register_shifting(
        &self,
        observation: &RegistrationInput<'_>,
        prior: &[Point3<f64>],
        shift_hidden: bool,
    ) -> Result<Registered, CameraError> {
        let valid = |x: f64| x.is_finite() && x > 0.0;
        if !valid(self.match_radius_m) || !valid(self.end_tolerance_m) || self.neighbours == 0 {
            return Err(CameraError::InvalidConfig {
                field: "match_radius_m/end_tolerance_m/neighbours",
                reason: "need positive finite distances and at least one neighbour".into(),
            });
        }
        if !(self.correction_length_m.is_finite() && self.correction_length_m >= 0.0) {
            return Err(CameraError::InvalidConfig {
                field: "correction_length_m",
                reason: format!("{} is not a finite length ≥ 0", self.correction_length_m),
            });
        }
        // The weight of "no shift" in the average; 0 without a fade.
        let anchor = if self.correction_length_m > 0.0 { 1.0 / (self.correction_length_m * self.correction_length_m) } else { 0.0 };
        let r2 = self.match_radius_m * self.match_radius_m;
        let e2 = self.end_tolerance_m * self.end_tolerance_m;
        let mut points = prior.to_vec();
        let mut visible = vec![false; prior.len()];
        let mut shifts: Vec<(usize, Vector3<f64>)> = Vec::new();
        let sites = observation.fixed_sites && observation.points.len() == prior.len() && observation.visible.len() == prior.len();
        for (i, p) in prior.iter().enumerate() {
            if sites {
                // The same site, seen: its measured point, if within reach of the prior.
                let q = observation.points[i];
                if observation.visible[i] && (q - p).norm_squared() <= r2 {
                    points[i] = q;
                    visible[i] = true;
                    shifts.push((i, q - p));
                }
                continue;
            }
            if let Some((d2, q, at_end)) = closest_on(observation.observed, p)
                && d2 <= r2
                && (!at_end || d2 <= e2)
            {
                points[i] = q;
                visible[i] = true;
                shifts.push((i, q - p));
            }
        }
        if shifts.is_empty() || !shift_hidden {
            return Ok(Registered { points, visible });
        }
        let mut near: Vec<(f64, Vector3<f64>)> = Vec::with_capacity(shifts.len());
        for i in 0..prior.len() {
            if visible[i] {
                continue;
            }
            near.clear();
            near.extend(shifts.iter().map(|&(j, s)| ((prior[j] - prior[i]).norm_squared(), s)));
            let k = self.neighbours.min(near.len());
            near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
            let (mut sum, mut weight) = (Vector3::zeros(), anchor);
            for &(d2, s) in &near[..k] {
                let w = 1.0 / (d2 + 1e-9);
                sum += s * w;
                weight += w;
            }
            points[i] = prior[i] + sum / weight;
        }
        Ok(Registered { points, visible })
    }
}

/// The shape crate's `register_to_prior` (translation or rigid ICP against
/// the prior, visibility gate, monotone ordering check) as a [`Registrar`].
/// The observed order is set from the shape kind: open for a centerline,
/// closed for a contour, unordered for a surface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeRegistrar {
    pub params: shapeservo_shape::RegistrationParams,
}

impl Registrar for ShapeRegistrar {
    fn register(&self, observation: &RegistrationInput<'_>, prior: &[Point3<f64>]) -> Result<Registered, CameraError> {
        use shapeservo_shape::ObservedOrder;
        let observed: Vec<Point3<f64>> = observation.observed.iter().flat_map(|run| run.points.iter().copied()).collect();
        let mut params = self.params;
        params.observed_order = match observation.kind {
            ShapeKind::Centerline => ObservedOrder::Open,
            ShapeKind::Contour => ObservedOrder::Closed,
            ShapeKind::Surface | ShapeKind::Rigid => ObservedOrder::Unordered,
        };
        let r = shapeservo_shape::register_to_prior(&observed, prior, &params)
            .map_err(|e| CameraError::Registration(e.to_string()))?;
        Ok(Registered { points: r.fused, visible: r.visible })
    }
}

/// Fusion settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// N, the number of points of every shape.
    pub num_points: usize,
    /// A prediction is fresh when it arrived at most this long after its frame
    /// was captured. A node whose frame needs a prior waits this long for the frame's
    /// prediction while predictions are coming in.
    pub prediction_deadline_ns: u64,
    /// Consecutive hold fills allowed before the shape is declared unusable.
    pub max_consecutive_holds: u32,
    /// Fewer supported points than this fraction after registration: unusable.
    pub min_supported_fraction: f64,
    /// A shape with at most this fraction of its points hidden, all of them hidden by
    /// nothing but the gripper or the object itself ([`ExtractedShape::self_occluded`]), is
    /// taken as it was extracted, its hidden points interpolated by the extraction from
    /// their seen neighbours, with no prior (`filled_from` none, the points still flagged
    /// not visible). For a part that the robot's own wrist always covers, which otherwise
    /// leaves the shape on a hold prior forever. A point an occluder hides always needs a
    /// prior: interpolated across the occluder, sheet sites came out 17–35 mm off, and the
    /// frame, published as seen, sent the planner from its rest. 0 (the default) turns it
    /// off: any hidden point needs a prior.
    pub interpolate_up_to_fraction: f64,
    /// Resample a fused centerline or contour to N points equally spaced along its
    /// length, as the camera edge samples a whole one, from the same first point. The
    /// registration snaps a point to the nearest seen point, which corrects a prior across
    /// the object but never along it; without this, a prior that slid along the object
    /// keeps its slip for as long as the occluder stays. Surfaces are not resampled.
    /// On by default: in the cable's CM3 it lowered the fill error of every fill (hold
    /// 5.76 → 2.56 mm, linear 4.23 → 1.93, SPN 4.39 → 3.49; experiments/README.md).
    pub resample_fused: bool,
    /// With `resample_fused`: stretch or shrink the fused shape's hidden stretches so that
    /// the whole has the length of the last shape seen in full, before it is resampled.
    /// Cables and loops do not stretch, but a prediction's hidden stretch can come out
    /// longer or shorter, and resampling would then move every point after it along the
    /// object, the seen ones too. A stretch factor outside 0.5–2 is not applied.
    /// Off by default: over seeds 1–5 of the default CM3 with the linear fill, it lowered
    /// the loop's fill error (1.69 → 1.42 mm) but raised the cable's (2.08 → 2.54 mm;
    /// experiments/README.md). Written only when on, so that configs, and the
    /// experiments' model cache keys, stay as they were.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub keep_length: bool,
    /// With `resample_fused`: where the extraction saw a curve's own end (a centerline's
    /// first or last point, a contour's start at the marker), not cut off by an occluder
    /// or the image border, the fused curve is made to begin (end) there before it is
    /// resampled: what lies before a seen start is dropped, and a seen start beyond the
    /// fused curve's first point is put in front of it. Snapping prior points to what was
    /// seen never moves them along the curve, so without this a prediction whose first
    /// points slid inwards, or outwards past the end, would move every resampled point,
    /// seen ones too, along the object by as much, tick after tick.
    pub anchor_seen_ends: bool,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            num_points: 64,
            // Half a 10 Hz control period.
            prediction_deadline_ns: 50_000_000,
            max_consecutive_holds: 20,
            min_supported_fraction: 0.3,
            interpolate_up_to_fraction: 0.0,
            resample_fused: true,
            keep_length: false,
            anchor_seen_ends: true,
        }
    }
}

impl FusionConfig {
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.num_points < 2 {
            return Err(CameraError::InvalidConfig { field: "num_points", reason: format!("{} < 2", self.num_points) });
        }
        if !(0.0..=1.0).contains(&self.min_supported_fraction) {
            return Err(CameraError::InvalidConfig {
                field: "min_supported_fraction",
                reason: format!("{} is not in [0, 1]", self.min_supported_fraction),
            });
        }
        if !(0.0..=0.5).contains(&self.interpolate_up_to_fraction) {
            return Err(CameraError::InvalidConfig {
                field: "interpolate_up_to_fraction",
                reason: format!("{} is not in [0, 0.5]", self.interpolate_up_to_fraction),
            });
        }
        Ok(())
    }
}

/// One fused shape, ready to fit and publish.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedShape {
    pub seq: u64,
    pub timestamp_ns: u64,
    pub points: Vec<Point3<f64>>,
    pub visible: Vec<bool>,
    pub filled_from: FilledFrom,
}

/// Why fusion gave no shape for a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum FusionUnusable {
    /// The extraction itself was unusable.
    Extraction(Unusable),
    /// Part of the object is hidden and there is no prior to fill it from.
    NoPrior,
    /// The hold prior was used too many frames in a row.
    HoldExpired { holds: u32 },
    /// Too few prior points found support in the observation.
    TooLittleSupport { supported_fraction: f64 },
}

#[derive(Debug, Clone, PartialEq)]
pub enum FusionOutcome {
    Fused(FusedShape),
    Unusable(FusionUnusable),
}

/// The prior-choosing state machine.
#[derive(Debug)]
pub struct Fusion<R: Registrar> {
    config: FusionConfig,
    registrar: R,
    prediction: Option<Prediction>,
    /// The frame of the newest valid prediction offered.
    newest_predicted: Option<u64>,
    last: Option<FusedShape>,
    consecutive_holds: u32,
    /// The length of the last curve seen in full (m).
    seen_length_m: Option<f64>,
}

impl<R: Registrar> Fusion<R> {
    pub fn new(config: FusionConfig, registrar: R) -> Result<Self, CameraError> {
        config.validate()?;
        Ok(Self { config, registrar, prediction: None, newest_predicted: None, last: None, consecutive_holds: 0, seen_length_m: None })
    }

    pub fn config(&self) -> &FusionConfig {
        &self.config
    }

    /// Whether frame `seq`, extracted as `extraction`, is worth waiting for its prediction
    /// (until its deadline): it needs a prior, none for it is here yet, and predictions
    /// are coming in (one for the frame before it, or a later one, has been offered).
    /// Predictions are made one tick ahead, but the planner's command they need may come
    /// late in the tick, and the prediction then arrives just after its frame.
    pub fn awaits_prediction(&self, seq: u64, extraction: &Extraction) -> bool {
        let Extraction::Usable(shape) = extraction else { return false };
        self.config.prediction_deadline_ns > 0
            && shape.points.len() == self.config.num_points
            && self.needs_prior(shape)
            && self.prediction.as_ref().is_none_or(|p| p.seq != seq)
            && self.newest_predicted.is_some_and(|newest| newest + 1 >= seq)
    }

    /// Whether the hidden part of `shape` must come from a prior.
    fn needs_prior(&self, shape: &ExtractedShape) -> bool {
        let few_hidden = self.config.interpolate_up_to_fraction > 0.0
            && 1.0 - shape.visible_fraction() <= self.config.interpolate_up_to_fraction
            && shape.visible.iter().zip(&shape.self_occluded).all(|(&seen, &own)| seen || own);
        !(shape.is_fully_visible() || few_hidden)
    }

    /// Keeps a prediction for a later frame. Wrong sizes and non-finite points
    /// are rejected; a prediction for an older frame than the one kept is dropped, and so
    /// is a second one for the same frame: with several predictors serving the cell, the
    /// first to arrive fills it.
    pub fn offer_prediction(&mut self, prediction: Prediction) -> Result<(), CameraError> {
        if prediction.points.len() != self.config.num_points {
            return Err(CameraError::InvalidPrior(format!(
                "prediction has {} points, expected {}",
                prediction.points.len(),
                self.config.num_points
            )));
        }
        if prediction.points.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(CameraError::InvalidPrior("prediction has non-finite points".into()));
        }
        self.newest_predicted = Some(self.newest_predicted.map_or(prediction.seq, |n| n.max(prediction.seq)));
        if let Some(last) = &self.last
            && prediction.seq <= last.seq
        {
            return Ok(());
        }
        if self.prediction.as_ref().is_none_or(|p| prediction.seq > p.seq) {
            self.prediction = Some(prediction);
        }
        Ok(())
    }

    /// Sets the hold prior by hand, e.g. from a calibration frame in which the
    /// gripper itself counts as an occluder. Wrong sizes are rejected.
    pub fn seed(&mut self, shape: FusedShape) -> Result<(), CameraError> {
        if shape.points.len() != self.config.num_points || shape.visible.len() != self.config.num_points {
            return Err(CameraError::InvalidPrior(format!(
                "seed has {} points, expected {}",
                shape.points.len(),
                self.config.num_points
            )));
        }
        if shape.points.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(CameraError::InvalidPrior("seed has non-finite points".into()));
        }
        self.last = Some(shape);
        self.consecutive_holds = 0;
        Ok(())
    }

    /// The last fused shape (the hold prior).
    pub fn last(&self) -> Option<&FusedShape> {
        self.last.as_ref()
    }

    /// Fuses frame `seq`'s extraction with the best prior.
    pub fn fuse(&mut self, seq: u64, timestamp_ns: u64, extraction: &Extraction) -> Result<FusionOutcome, CameraError> {
        let prediction = self.take_fresh_prediction(seq, timestamp_ns);
        let shape = match extraction {
            Extraction::Unusable(reason) => return Ok(FusionOutcome::Unusable(FusionUnusable::Extraction(*reason))),
            Extraction::Usable(shape) => shape,
        };
        if shape.points.len() != self.config.num_points {
            return Err(CameraError::InvalidConfig {
                field: "num_points",
                reason: format!("extraction has {} points, fusion expects {}", shape.points.len(), self.config.num_points),
            });
        }
        if !self.needs_prior(shape) {
            self.consecutive_holds = 0;
            if matches!(shape.kind, ShapeKind::Centerline | ShapeKind::Contour) && shape.visible.iter().all(|v| *v) {
                self.seen_length_m = Some(polyline_length(&shape.points, shape.kind == ShapeKind::Contour));
            }
            let (mut points, mut visible) = (shape.points.clone(), shape.visible.clone());
            if shape.kind == ShapeKind::Contour
                && let Some(last) = &self.last
            {
                keep_closed_order(&mut points, &mut visible, &last.points);
            }
            return Ok(self.accept(FusedShape { seq, timestamp_ns, points, visible, filled_from: FilledFrom::None }));
        }
        let (prior, filled_from) = match (&prediction, &self.last) {
            (Some(p), _) => (p.points.as_slice(), FilledFrom::Prediction { model_id: p.model_id.clone(), seq: p.seq }),
            (None, Some(last)) => {
                if self.consecutive_holds >= self.config.max_consecutive_holds {
                    return Ok(FusionOutcome::Unusable(FusionUnusable::HoldExpired { holds: self.consecutive_holds }));
                }
                (last.points.as_slice(), FilledFrom::Hold)
            }
            (None, None) => return Ok(FusionOutcome::Unusable(FusionUnusable::NoPrior)),
        };
        let registered = match filled_from {
            FilledFrom::Prediction { .. } => self.registrar.register_prediction(&shape.registration_input(), prior)?,
            _ => self.registrar.register(&shape.registration_input(), prior)?,
        };
        if registered.points.len() != self.config.num_points || registered.visible.len() != self.config.num_points {
            return Err(CameraError::Registration(format!(
                "registrar returned {} points and {} flags for N = {}",
                registered.points.len(),
                registered.visible.len(),
                self.config.num_points
            )));
        }
        if registered.points.iter().any(|p| !p.coords.iter().all(|c| c.is_finite())) {
            return Err(CameraError::Registration("registrar returned non-finite points".into()));
        }
        let supported = registered.visible.iter().filter(|&&v| v).count() as f64 / registered.visible.len() as f64;
        if supported < self.config.min_supported_fraction {
            return Ok(FusionOutcome::Unusable(FusionUnusable::TooLittleSupport { supported_fraction: supported }));
        }
        if filled_from == FilledFrom::Hold {
            self.consecutive_holds += 1;
        } else {
            self.consecutive_holds = 0;
        }
        let (points, visible) = match shape.kind {
            ShapeKind::Centerline | ShapeKind::Contour if self.config.resample_fused => {
                let closed = shape.kind == ShapeKind::Contour;
                let length = self.seen_length_m.filter(|_| self.config.keep_length);
                let (start, end) = if self.config.anchor_seen_ends { seen_ends(shape) } else { (None, None) };
                let (points, visible) = anchor_ends(&registered.points, &registered.visible, closed, start, end);
                match resample_into(&points, &visible, closed, length, self.config.num_points) {
                    resampled if resampled.0.len() == self.config.num_points => resampled,
                    // A degenerate curve (no length) is left as registered.
                    _ => (registered.points, registered.visible),
                }
            }
            _ => (registered.points, registered.visible),
        };
        Ok(self.accept(FusedShape { seq, timestamp_ns, points, visible, filled_from }))
    }

    fn accept(&mut self, shape: FusedShape) -> FusionOutcome {
        self.last = Some(shape.clone());
        FusionOutcome::Fused(shape)
    }

    /// The kept prediction if it is for this frame and arrived in time. Any
    /// prediction for this frame or older is used up either way.
    fn take_fresh_prediction(&mut self, seq: u64, timestamp_ns: u64) -> Option<Prediction> {
        let p = self.prediction.take()?;
        if p.seq > seq {
            self.prediction = Some(p);
            return None;
        }
        let deadline = timestamp_ns.saturating_add(self.config.prediction_deadline_ns);
        (p.seq == seq && p.received_at_ns <= deadline).then_some(p)
    }
}

/// How far a seen end may lie from the fused curve and still be taken as its end (m).
const END_ANCHOR_RADIUS_M: f64 = 0.02;

/// The curve's own ends where the extraction saw them: a centerline's first and last point
/// when neither is near an occluder or the border, a contour's start when seen and placed
/// by the marker. A contour has no end.
fn seen_ends(shape: &ExtractedShape) -> (Option<Point3<f64>>, Option<Point3<f64>>) {
    let n = shape.points.len();
    if n < 2 || shape.visible.len() != n {
        return (None, None);
    }
    // A contour's start is the boundary pixel nearest the marker; without the marker it is
    // another pixel altogether, and not the prior's start.
    let placed = shape.kind != ShapeKind::Contour || matches!(shape.start, crate::extract::StartAnchor::Marker { .. });
    let start = (placed && !shape.occlusion.hidden_start && shape.visible[0]).then_some(shape.points[0]);
    let end = match shape.kind {
        ShapeKind::Centerline => (!shape.occlusion.hidden_end && shape.visible[n - 1]).then_some(shape.points[n - 1]),
        _ => None,
    };
    (start, end)
}

/// The closest point to `a` on the segments `k..k+1` of `points` for `k` in `segments`
/// (closed: the last segment wraps to the first point): (segment, t along it, distance).
fn project_onto(points: &[Point3<f64>], segments: impl Iterator<Item = usize>, a: &Point3<f64>) -> Option<(usize, f64, f64)> {
    let n = points.len();
    let mut best: Option<(usize, f64, f64)> = None;
    for k in segments {
        let (p, q) = (points[k], points[(k + 1) % n]);
        let pq = q - p;
        let len2 = pq.norm_squared();
        let t = if len2 > 0.0 { ((a - p).dot(&pq) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (p + pq * t - a).norm();
        if best.is_none_or(|b| d < b.2) {
            best = Some((k, t, d));
        }
    }
    best
}

/// A fused curve made to begin at `start` and (open curves) end at `end`
/// ([`FusionConfig::anchor_seen_ends`]). An open curve's start is looked for on its first
/// seen stretch: the points before where it projects are dropped and the start put in
/// their place; a start that projects onto the first point itself lies beyond the curve
/// and is put in front. The end is the same from the other side. A contour is turned to
/// begin where its start projects onto a seen stretch. An anchor past the far end of the
/// first seen stretch, or farther than [`END_ANCHOR_RADIUS_M`] from it, is not used. The
/// result may have another number of points; resampling restores N.
pub fn anchor_ends(
    points: &[Point3<f64>],
    visible: &[bool],
    closed: bool,
    start: Option<Point3<f64>>,
    end: Option<Point3<f64>>,
) -> (Vec<Point3<f64>>, Vec<bool>) {
    let n = points.len();
    let (mut pts, mut vis) = (points.to_vec(), visible.to_vec());
    if n < 2 || visible.len() != n {
        return (pts, vis);
    }
    let near = |hit: Option<(usize, f64, f64)>| hit.filter(|h| h.2 <= END_ANCHOR_RADIUS_M);
    if closed {
        let seen = (0..n).filter(|&k| visible[k] && visible[(k + 1) % n]);
        if let Some(a) = start
            && let Some((k, _, _)) = near(project_onto(points, seen, &a))
        {
            pts = std::iter::once(a).chain(points[k + 1..].iter().copied()).chain(points[..=k].iter().copied()).collect();
            vis = std::iter::once(true).chain(visible[k + 1..].iter().copied()).chain(visible[..=k].iter().copied()).collect();
        }
        return (pts, vis);
    }
    // Anchors the start of (pts, vis); the end is the start of the reversed curve.
    let anchor_start = |pts: &mut Vec<Point3<f64>>, vis: &mut Vec<bool>, a: Point3<f64>| {
        let stretch = (0..pts.len() - 1).take_while(|&k| vis[k] && vis[k + 1]).count();
        match near(project_onto(pts, 0..stretch, &a)) {
            // Past the far end of the stretch: not this curve's start.
            Some((k, t, _)) if k + 1 == stretch && t >= 1.0 => {}
            Some((0, t, _)) if t <= 0.0 => {
                pts.insert(0, a);
                vis.insert(0, true);
            }
            Some((k, _, _)) => {
                pts.splice(..=k, [a]);
                vis.splice(..=k, [true]);
            }
            None => {}
        }
    };
    if let Some(a) = start {
        anchor_start(&mut pts, &mut vis, a);
    }
    if let Some(b) = end {
        pts.reverse();
        vis.reverse();
        anchor_start(&mut pts, &mut vis, b);
        pts.reverse();
        vis.reverse();
    }
    (pts, vis)
}

/// `points` resampled to as many points equally spaced along the polyline (closed: around
/// it, back to the first), from the first point. A new point is flagged visible when both
/// ends of the segment it falls on are.
pub fn resample_by_length(points: &[Point3<f64>], visible: &[bool], closed: bool) -> (Vec<Point3<f64>>, Vec<bool>) {
    resample_to_length(points, visible, closed, None)
}

/// The length of a polyline (closed: with the segment back to the first point).
fn polyline_length(points: &[Point3<f64>], closed: bool) -> f64 {
    let n = points.len();
    let segments = if closed { n } else { n.saturating_sub(1) };
    (0..segments).map(|k| (points[(k + 1) % n] - points[k]).norm()).sum()
}

/// [`resample_by_length`], with the hidden segments (those with an end not visible)
/// measured as stretched or shrunk by one factor so that the whole is `length` long: the
/// points are equally spaced in that measure, so the seen stretches keep their spacing and
/// a hidden stretch that came out too long or too short does not shift what follows it.
/// The measure is the polyline's own when `length` is `None`, nothing is hidden, or the
/// factor would be outside 0.5–2.
pub fn resample_to_length(points: &[Point3<f64>], visible: &[bool], closed: bool, length: Option<f64>) -> (Vec<Point3<f64>>, Vec<bool>) {
    resample_into(points, visible, closed, length, points.len())
}

/// [`resample_to_length`] to `count` points (at least 2) instead of as many as it is given.
fn resample_into(points: &[Point3<f64>], visible: &[bool], closed: bool, length: Option<f64>, count: usize) -> (Vec<Point3<f64>>, Vec<bool>) {
    let n = points.len();
    if n < 2 || visible.len() != n || count < 2 {
        return (points.to_vec(), visible.to_vec());
    }
    let segments = if closed { n } else { n - 1 };
    let end = |k: usize| (k + 1) % n;
    let mut lengths: Vec<f64> = (0..segments).map(|k| (points[end(k)] - points[k]).norm()).collect();
    let hidden = |k: usize| !(visible[k] && visible[end(k)]);
    let hidden_length: f64 = (0..segments).filter(|&k| hidden(k)).map(|k| lengths[k]).sum();
    let seen_length: f64 = (0..segments).filter(|&k| !hidden(k)).map(|k| lengths[k]).sum();
    if let Some(target) = length
        && hidden_length > 0.0
    {
        let factor = (target - seen_length) / hidden_length;
        if factor.is_finite() && (0.5..=2.0).contains(&factor) {
            for (k, l) in lengths.iter_mut().enumerate() {
                if hidden(k) {
                    *l *= factor;
                }
            }
        }
    }
    let total: f64 = lengths.iter().sum();
    if !(total.is_finite() && total > 0.0) {
        return (points.to_vec(), visible.to_vec());
    }
    // Open: `count` points from the first to the last; closed: a perimeter/count apart.
    let step = total / if closed { count as f64 } else { (count - 1) as f64 };
    let (mut out, mut flags) = (Vec::with_capacity(count), Vec::with_capacity(count));
    let (mut k, mut start) = (0, 0.0);
    for i in 0..count {
        let s = (i as f64 * step).min(total);
        while k + 1 < segments && start + lengths[k] < s {
            start += lengths[k];
            k += 1;
        }
        let t = if lengths[k] > 0.0 { ((s - start) / lengths[k]).clamp(0.0, 1.0) } else { 0.0 };
        out.push(points[k] + (points[end(k)] - points[k]) * t);
        flags.push(visible[k] && visible[end(k)]);
    }
    (out, flags)
}

/// Re-indexes a closed contour so that it continues the order of `last`: the start and
/// direction of a contour come from the image (the boundary pixel nearest the gripper
/// marker, traced one way round), and near a pinch the nearest pixel can jump to the other
/// strand, which would reorder every point between two frames. Of the N cyclic shifts in
/// both directions, the one closest to `last` is taken when it at least halves the
/// root-mean-square distance of the order as extracted; otherwise the extracted order stands.
pub fn keep_closed_order(points: &mut Vec<Point3<f64>>, visible: &mut Vec<bool>, last: &[Point3<f64>]) {
    let n = points.len();
    if n < 3 || last.len() != n || visible.len() != n {
        return;
    }
    let index = |shift: usize, reversed: bool, i: usize| if reversed { (shift + n - i) % n } else { (shift + i) % n };
    let cost = |shift: usize, reversed: bool| -> f64 {
        (0..n).map(|i| (points[index(shift, reversed, i)] - last[i]).norm_squared()).sum()
    };
    let identity = cost(0, false);
    let mut best = (identity, 0, false);
    for reversed in [false, true] {
        for shift in 0..n {
            let c = cost(shift, reversed);
            if c < best.0 {
                best = (c, shift, reversed);
            }
        }
    }
    let (c, shift, reversed) = best;
    if (shift, reversed) != (0, false) && c <= 0.25 * identity {
        *points = (0..n).map(|i| points[index(shift, reversed, i)]).collect();
        *visible = (0..n).map(|i| visible[index(shift, reversed, i)]).collect();
    }
}
