//! How a RealSense is opened: stream mode, depth preset, post-processing filters and
//! warm-up. Kept outside the `realsense` feature, so that a camera PC's configuration
//! file is checked (`edge-camera --realsense-config FILE`) and tested on any machine.

use serde::{Deserialize, Serialize};

use crate::CameraError;

/// The D400 series' depth visual presets (`RS2_OPTION_VISUAL_PRESET`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthPreset {
    /// The device's default.
    Default,
    /// High accuracy: fewer depth pixels, fewer wrong ones. Intel's choice for
    /// measurement; the one to start with for shape control.
    HighAccuracy,
    /// High density: more depth pixels, more noise.
    HighDensity,
    /// Between the two.
    MediumDensity,
}

impl DepthPreset {
    /// The option's value: librealsense's `rs2_rs400_visual_preset`.
    pub fn option_value(self) -> f32 {
        match self {
            DepthPreset::Default => 1.0,
            DepthPreset::HighAccuracy => 3.0,
            DepthPreset::HighDensity => 4.0,
            DepthPreset::MediumDensity => 5.0,
        }
    }
}

/// librealsense's depth post-processing, applied in this order to the depth aligned to
/// colour. Each uses librealsense's default parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthFilters {
    /// Edge-preserving smoothing within a frame.
    pub spatial: bool,
    /// Smoothing over frames: it lags a moving object, so leave it off while the arm moves fast.
    pub temporal: bool,
    /// Fills pixels without depth from their neighbours. It invents depth at the object's
    /// silhouette, so it is off by default.
    pub hole_filling: bool,
}

/// Which camera, which stream mode, and how depth is made.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealSenseConfig {
    /// Serial number of the device (printed on it, or by `rs-enumerate-devices`).
    #[serde(default)]
    pub serial: String,
    #[serde(default = "default_width")]
    pub width: usize,
    #[serde(default = "default_height")]
    pub height: usize,
    #[serde(default = "default_fps")]
    pub fps: usize,
    /// How long to wait for a frame before reporting an error.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// The depth preset set on the depth sensor at start; `None` leaves the device's.
    #[serde(default = "default_preset")]
    pub preset: Option<DepthPreset>,
    #[serde(default)]
    pub filters: DepthFilters,
    /// Framesets dropped after the start while auto-exposure settles (the first second at
    /// 30 Hz): their colours are too dark or too bright for the colour thresholds.
    #[serde(default = "default_warmup_frames")]
    pub warmup_frames: u32,
}

fn default_width() -> usize {
    640
}
fn default_height() -> usize {
    480
}
fn default_fps() -> usize {
    30
}
fn default_timeout_ms() -> u64 {
    1000
}
fn default_preset() -> Option<DepthPreset> {
    Some(DepthPreset::HighAccuracy)
}
fn default_warmup_frames() -> u32 {
    30
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        Self {
            serial: String::new(),
            width: default_width(),
            height: default_height(),
            fps: default_fps(),
            timeout_ms: default_timeout_ms(),
            preset: default_preset(),
            filters: DepthFilters::default(),
            warmup_frames: default_warmup_frames(),
        }
    }
}

impl RealSenseConfig {
    /// Reads and checks a configuration file.
    pub fn from_json_str(text: &str) -> Result<Self, CameraError> {
        let config: Self = serde_json::from_str(text)
            .map_err(|e| CameraError::InvalidConfig { field: "realsense", reason: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks the values a device could not take.
    pub fn validate(&self) -> Result<(), CameraError> {
        let bad = |field: &'static str, reason: String| Err(CameraError::InvalidConfig { field, reason });
        if self.width == 0 || self.height == 0 || self.width > 1280 || self.height > 800 {
            return bad("width", format!("{} × {} is not a D455 stream size (at most 1280 × 800)", self.width, self.height));
        }
        if !(1..=90).contains(&self.fps) {
            return bad("fps", format!("{} Hz is outside the D455's 1–90 Hz", self.fps));
        }
        if self.timeout_ms == 0 {
            return bad("timeout_ms", "must be positive".into());
        }
        if self.warmup_frames > 300 {
            return bad("warmup_frames", format!("{} frames is more than 10 s at 30 Hz", self.warmup_frames));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_the_defaults_and_every_field_is_read() {
        assert_eq!(RealSenseConfig::from_json_str("{}").unwrap(), RealSenseConfig::default());
        let c = RealSenseConfig::from_json_str(
            r#"{"serial": "123", "width": 848, "height": 480, "fps": 15, "timeout_ms": 500,
                "preset": "high_density", "filters": {"spatial": true, "temporal": true}, "warmup_frames": 5}"#,
        )
        .unwrap();
        assert_eq!(c.preset, Some(DepthPreset::HighDensity));
        assert_eq!(c.filters, DepthFilters { spatial: true, temporal: true, hole_filling: false });
        assert_eq!((c.width, c.fps, c.warmup_frames), (848, 15, 5));
        assert_eq!(RealSenseConfig::from_json_str(r#"{"preset": null}"#).unwrap().preset, None);
    }

    #[test]
    fn values_a_device_cannot_take_and_unknown_fields_are_refused_by_name() {
        for (text, needle) in [
            (r#"{"fps": 0}"#, "fps"),
            (r#"{"width": 4000}"#, "width"),
            (r#"{"warmup_frames": 1000}"#, "warmup_frames"),
            (r#"{"preset": "ultra"}"#, "unknown variant"),
            (r#"{"filters": {"median": true}}"#, "median"),
            (r#"{"exposure": 3}"#, "exposure"),
        ] {
            let err = RealSenseConfig::from_json_str(text).unwrap_err().to_string();
            assert!(err.contains(needle), "{text}: {err}");
        }
    }
}
