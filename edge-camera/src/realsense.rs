//! Intel RealSense (D455) source: colour and depth at the same size, depth
//! aligned to colour by librealsense, intrinsics read from the device.
//!
//! Built only with the `realsense` feature. This code type-checks against
//! realsense-rust 1.3 but has not been run against a real device.

use std::ffi::CString;
use std::time::Duration;

use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx, PixelKind};
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use serde::{Deserialize, Serialize};

use crate::frame::{FrameMeta, FrameSource, Intrinsics, RgbdFrame};
use crate::CameraError;

/// Which camera and which stream mode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealSenseConfig {
    /// Serial number of the device (printed on it, or by `rs-enumerate-devices`).
    pub serial: String,
    pub width: usize,
    pub height: usize,
    pub fps: usize,
    /// How long to wait for a frame before reporting an error.
    pub timeout_ms: u64,
}

impl Default for RealSenseConfig {
    fn default() -> Self {
        Self { serial: String::new(), width: 640, height: 480, fps: 30, timeout_ms: 1000 }
    }
}

fn rs_err(what: &str, e: impl std::fmt::Display) -> CameraError {
    CameraError::RealSense(format!("{what}: {e}"))
}

/// A running D455 pipeline.
pub struct RealSenseSource {
    pipeline: ActivePipeline,
    align: Align,
    timeout: Duration,
    seq: u64,
    // The context must outlive the pipeline.
    _context: Context,
}

impl std::fmt::Debug for RealSenseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RealSenseSource").field("seq", &self.seq).finish_non_exhaustive()
    }
}

impl RealSenseSource {
    /// Opens the device with `config.serial` and starts RGB8 colour and Z16 depth.
    pub fn open(config: &RealSenseConfig) -> Result<Self, CameraError> {
        if config.serial.is_empty() {
            return Err(CameraError::InvalidConfig { field: "serial", reason: "a device serial number is required".into() });
        }
        let serial = CString::new(config.serial.as_str())
            .map_err(|e| CameraError::InvalidConfig { field: "serial", reason: e.to_string() })?;
        let context = Context::new().map_err(|e| rs_err("creating context", e))?;
        let pipeline = InactivePipeline::try_from(&context).map_err(|e| rs_err("creating pipeline", e))?;
        let mut rs_config = Config::new();
        rs_config
            .enable_device_from_serial(&serial)
            .map_err(|e| rs_err("selecting device", e))?
            .disable_all_streams()
            .map_err(|e| rs_err("resetting streams", e))?
            .enable_stream(Rs2StreamKind::Color, None, config.width, config.height, Rs2Format::Rgb8, config.fps)
            .map_err(|e| rs_err("enabling colour", e))?
            .enable_stream(Rs2StreamKind::Depth, None, config.width, config.height, Rs2Format::Z16, config.fps)
            .map_err(|e| rs_err("enabling depth", e))?;
        let pipeline = pipeline.start(Some(rs_config)).map_err(|e| rs_err("starting pipeline", e))?;
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(|e| rs_err("creating align block", e))?;
        Ok(Self { pipeline, align, timeout: Duration::from_millis(config.timeout_ms), seq: 0, _context: context })
    }

    fn convert(&self, color: &ColorFrame, depth: &DepthFrame) -> Result<RgbdFrame, CameraError> {
        let (w, h) = (color.width(), color.height());
        if depth.width() != w || depth.height() != h {
            return Err(CameraError::InvalidFrame(format!(
                "aligned depth is {}x{}, colour is {w}x{h}",
                depth.width(),
                depth.height()
            )));
        }
        let k = color.stream_profile().intrinsics().map_err(|e| rs_err("reading intrinsics", e))?;
        let intrinsics = Intrinsics { fx: f64::from(k.fx()), fy: f64::from(k.fy()), cx: f64::from(k.ppx()), cy: f64::from(k.ppy()) };
        let depth_scale_m = f64::from(depth.depth_units().map_err(|e| rs_err("reading depth units", e))?);
        let mut rgb = Vec::with_capacity(w * h * 3);
        let mut depth_mm = Vec::with_capacity(w * h);
        for row in 0..h {
            for col in 0..w {
                match color.get(col, row) {
                    Some(PixelKind::Rgb8 { r, g, b }) => rgb.extend_from_slice(&[*r, *g, *b]),
                    Some(PixelKind::Bgr8 { b, g, r }) => rgb.extend_from_slice(&[*r, *g, *b]),
                    _ => return Err(CameraError::InvalidFrame("colour frame is not RGB8".into())),
                }
                match depth.get(col, row) {
                    Some(PixelKind::Z16 { depth }) => depth_mm.push(*depth),
                    _ => return Err(CameraError::InvalidFrame("depth frame is not Z16".into())),
                }
            }
        }
        // The device clock is in milliseconds; the host's is read as the frame is taken.
        let device_ns = (color.timestamp().max(0.0) * 1e6) as u64;
        let timestamp_ns = shapeservo_protocol::now_ns();
        RgbdFrame::new(
            FrameMeta {
                seq: self.seq,
                timestamp_ns,
                device_timestamp_ns: Some(device_ns),
                width: u32::try_from(w).map_err(|_| CameraError::InvalidFrame("width overflows".into()))?,
                height: u32::try_from(h).map_err(|_| CameraError::InvalidFrame("height overflows".into()))?,
                intrinsics,
                depth_scale_m,
            },
            rgb,
            depth_mm,
        )
    }
}

impl FrameSource for RealSenseSource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        let frames = self.pipeline.wait(Some(self.timeout)).map_err(|e| rs_err("waiting for frames", e))?;
        self.align.queue(frames).map_err(|e| rs_err("queueing for alignment", e))?;
        let aligned = self.align.wait(self.timeout).map_err(|e| rs_err("aligning depth to colour", e))?;
        let colors = aligned.frames_of_type::<ColorFrame>();
        let depths = aligned.frames_of_type::<DepthFrame>();
        let (Some(color), Some(depth)) = (colors.first(), depths.first()) else {
            return Err(CameraError::InvalidFrame("aligned frameset lacks colour or depth".into()));
        };
        let frame = self.convert(color, depth);
        self.seq += 1;
        frame.map(Some)
    }
}
