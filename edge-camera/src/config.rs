//! Extraction configuration (serde, with validation).

use serde::{Deserialize, Serialize};

use crate::mask::HsvRange;
use crate::CameraError;

/// What shape to extract and how many points (Fig. 17).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum ShapeSpec {
    /// Ordered centreline of a cable, starting at the gripper end.
    Centerline { num_points: usize },
    /// Outer boundary of an object, closed.
    Contour { num_points: usize },
    /// The object's area as a grid, top to bottom then left to right.
    Surface { rows: usize, cols: usize },
}

impl ShapeSpec {
    pub fn num_points(&self) -> usize {
        match *self {
            Self::Centerline { num_points } | Self::Contour { num_points } => num_points,
            Self::Surface { rows, cols } => rows * cols,
        }
    }

    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |reason: String| Err(CameraError::InvalidConfig { field: "shape", reason });
        match *self {
            Self::Centerline { num_points } if num_points < 2 => bad(format!("a centerline needs at least 2 points, got {num_points}")),
            Self::Contour { num_points } if num_points < 3 => bad(format!("a contour needs at least 3 points, got {num_points}")),
            Self::Surface { rows, cols } if rows < 2 || cols < 2 => bad(format!("a surface grid needs at least 2x2 points, got {rows}x{cols}")),
            _ if self.num_points() > 100_000 => bad(format!("{} points is beyond any use", self.num_points())),
            _ => Ok(()),
        }
    }
}

/// How occluders are told apart from the background.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccluderConfig {
    /// Colour of a known occluder (the experiments' cardboard).
    pub hsv: Option<HsvRange>,
    /// Anything this much nearer the camera than the object's median depth
    /// also counts as an occluder (a hand, the arm).
    pub min_depth_step_m: Option<f64>,
    /// Object pixels within this distance of an occluder border on it.
    pub adjacency_px: usize,
}

impl Default for OccluderConfig {
    fn default() -> Self {
        Self {
            // Brown cardboard: orange hue, mid saturation, not bright.
            hsv: Some(HsvRange { h_min: 5, h_max: 25, s_min: 60, s_max: 200, v_min: 50, v_max: 200 }),
            min_depth_step_m: Some(0.03),
            adjacency_px: 4,
        }
    }
}

/// Everything the extractor needs, with the defaults used in the tests and benches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExtractionConfig {
    pub shape: ShapeSpec,
    /// Colour of the object.
    pub object: HsvRange,
    /// Colour of the gripper marker; the centerline and contour start at it.
    pub marker: Option<HsvRange>,
    pub occluder: OccluderConfig,
    /// Opening removes specks, closing fills pinholes (square element radius).
    pub open_radius_px: usize,
    pub close_radius_px: usize,
    /// Connected pieces of the mask smaller than this are noise.
    pub min_component_px: usize,
    /// Fewer object pixels than this and the frame is not trusted.
    pub min_object_px: usize,
    pub min_marker_px: usize,
    /// Radius of the marker, a sphere at the gripper point (m): where hand-eye
    /// calibration puts its centre behind the face the camera sees.
    pub marker_radius_m: f64,
    /// The gripper holds the object at the marker's centre. A sheet sampled at fixed sites
    /// is then fitted through that point as well as through what is seen: the marker and
    /// the wrist above it hide the sheet around the grasp from most views, and the planes
    /// of the sites next to it are otherwise extended from one side of it.
    pub grasp_at_marker: bool,
    /// Largest image gap bridged between two skeleton fragments.
    pub max_gap_px: f64,
    /// Skeleton fragments shorter than this are dropped.
    pub min_fragment_px: usize,
    /// Median window for depth, and how far it may widen over holes.
    pub depth_window_radius_px: usize,
    pub depth_window_max_radius_px: usize,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// The camera sees an object's front surface; its centre (a cable's axis)
    /// lies this much farther along each viewing ray. 0 keeps the surface.
    pub surface_offset_m: f64,
    /// Half window of the moving average on the dense 3D polyline, in vertices.
    pub smoothing_half_window: usize,
    /// Fewer visible resampled points than this fraction: unusable.
    pub min_visible_fraction: f64,
}

impl HsvRange {
    /// The `sim` crate's object colour (blue, H ≈ 224°, S ≈ 0.83) under its shading
    /// of 0.55–1.0.
    pub const SIM_OBJECT: HsvRange = HsvRange { h_min: 100, h_max: 122, s_min: 140, s_max: 255, v_min: 90, v_max: 255 };
    /// The `sim` crate's gripper marker (green, H ≈ 128°).
    pub const SIM_MARKER: HsvRange = HsvRange { h_min: 52, h_max: 76, s_min: 110, s_max: 255, v_min: 60, v_max: 255 };
}

impl ExtractionConfig {
    /// Extraction matched to how the `sim` crate renders `scenario`: its colours, the
    /// shape kind of its object with the scenario's N (a sheet or plate as a grid of
    /// 4 rows), and, for the tubes, the radius between the seen surface and the axis
    /// that the ground truth follows.
    pub fn for_sim(scenario: &shapeservo_sim::Scenario) -> Self {
        use shapeservo_sim::ObjectParams;
        let n = scenario.sample_points;
        let (shape, surface_offset_m) = match &scenario.object {
            ObjectParams::Cable(p) => (ShapeSpec::Centerline { num_points: n }, p.radius_m),
            ObjectParams::Loop(p) => (ShapeSpec::Contour { num_points: n }, p.radius_m),
            ObjectParams::Sheet(_) | ObjectParams::Plate(_) => (ShapeSpec::Surface { rows: 4, cols: (n / 4).max(2) }, 0.0),
        };
        Self {
            shape,
            object: HsvRange::SIM_OBJECT,
            marker: Some(HsvRange::SIM_MARKER),
            min_object_px: 150,
            marker_radius_m: scenario.gripper.marker_radius_m,
            // The sim's gripper holds a sheet's corner node at the gripper point, the
            // marker's centre.
            grasp_at_marker: matches!(scenario.object, ObjectParams::Sheet(_)),
            surface_offset_m,
            ..Self::default()
        }
    }
}

impl Default for ExtractionConfig {
    fn default() -> Self {
        Self {
            shape: ShapeSpec::Centerline { num_points: 64 },
            // Red: hue wraps around 0.
            object: HsvRange { h_min: 170, h_max: 4, s_min: 120, s_max: 255, v_min: 70, v_max: 255 },
            // Green.
            marker: Some(HsvRange { h_min: 45, h_max: 85, s_min: 100, s_max: 255, v_min: 60, v_max: 255 }),
            occluder: OccluderConfig::default(),
            open_radius_px: 1,
            close_radius_px: 1,
            min_component_px: 30,
            min_object_px: 200,
            min_marker_px: 20,
            marker_radius_m: 0.015,
            grasp_at_marker: false,
            max_gap_px: 120.0,
            min_fragment_px: 8,
            depth_window_radius_px: 2,
            depth_window_max_radius_px: 8,
            min_depth_m: 0.1,
            max_depth_m: 6.0,
            surface_offset_m: 0.0,
            smoothing_half_window: 3,
            min_visible_fraction: 0.3,
        }
    }
}

impl ExtractionConfig {
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, reason: String| Err(CameraError::InvalidConfig { field, reason });
        self.shape.validate()?;
        self.object.validate("object")?;
        if let Some(m) = &self.marker {
            m.validate("marker")?;
        }
        if let Some(o) = &self.occluder.hsv {
            o.validate("occluder.hsv")?;
        }
        if let Some(step) = self.occluder.min_depth_step_m
            && (!step.is_finite() || step <= 0.0)
        {
            return bad("occluder.min_depth_step_m", format!("{step} must be finite and positive"));
        }
        if self.occluder.adjacency_px > 64 {
            return bad("occluder.adjacency_px", format!("{} px is too wide", self.occluder.adjacency_px));
        }
        if self.open_radius_px > 16 || self.close_radius_px > 16 {
            return bad("open_radius_px/close_radius_px", "radii above 16 px erase thin objects".into());
        }
        if self.min_object_px == 0 {
            return bad("min_object_px", "must be at least 1".into());
        }
        if !self.max_gap_px.is_finite() || self.max_gap_px < 0.0 {
            return bad("max_gap_px", format!("{} must be finite and non-negative", self.max_gap_px));
        }
        if self.min_fragment_px < 2 {
            return bad("min_fragment_px", "must be at least 2".into());
        }
        if self.depth_window_max_radius_px < self.depth_window_radius_px || self.depth_window_max_radius_px > 64 {
            return bad(
                "depth_window_max_radius_px",
                format!("{} must be in [depth_window_radius_px, 64]", self.depth_window_max_radius_px),
            );
        }
        if !(self.min_depth_m.is_finite() && self.max_depth_m.is_finite() && self.min_depth_m >= 0.0 && self.min_depth_m < self.max_depth_m) {
            return bad("min_depth_m/max_depth_m", format!("need 0 <= min < max, got {}..{}", self.min_depth_m, self.max_depth_m));
        }
        if !(self.marker_radius_m.is_finite() && (0.0..=0.1).contains(&self.marker_radius_m)) {
            return bad("marker_radius_m", format!("{} m must be in [0, 0.1]", self.marker_radius_m));
        }
        if !self.surface_offset_m.is_finite() || self.surface_offset_m.abs() > 0.5 {
            return bad("surface_offset_m", format!("{} m must be finite and within ±0.5 m", self.surface_offset_m));
        }
        if self.smoothing_half_window > 50 {
            return bad("smoothing_half_window", format!("{} vertices is too wide", self.smoothing_half_window));
        }
        if !(0.0..=1.0).contains(&self.min_visible_fraction) {
            return bad("min_visible_fraction", format!("{} is not in [0, 1]", self.min_visible_fraction));
        }
        Ok(())
    }

    /// Parses and validates a JSON config.
    pub fn from_json(text: &str) -> Result<Self, CameraError> {
        let config: Self = serde_json::from_str(text).map_err(|e| CameraError::InvalidConfig {
            field: "json",
            reason: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }
}
