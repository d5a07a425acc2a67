//! Intel RealSense (D455) source: colour and depth at the same size, depth
//! aligned to colour by librealsense, intrinsics read from the device.
//!
//! The configuration (`RealSenseConfig`: stream mode, depth preset, filters, warm-up)
//! sets the depth preset on the depth sensor, drops the warm-up framesets, and runs the
//! chosen filters on the aligned depth.
//!
//! Built only with the `realsense` feature. This code type-checks against
//! realsense-rust 1.3 but has not been run against a real device.

use std::ffi::CString;
use std::time::Duration;

use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx, PixelKind};
use realsense_rust::kind::{Rs2DistortionModel, Rs2Format, Rs2Option, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use realsense_rust::processing_blocks::hole_filling::HoleFillingFilter;
use realsense_rust::processing_blocks::spatial_filter::SpatialFilter;
use realsense_rust::processing_blocks::temporal_filter::TemporalFilter;

use crate::frame::{Distortion, FrameMeta, FrameSource, Intrinsics, RgbdFrame};
use crate::CameraError;
pub use crate::realsense_config::{DepthFilters, DepthPreset, RealSenseConfig};

/// The post-processing blocks the configuration turns on, applied in this order.
struct Filters {
    spatial: Option<SpatialFilter>,
    temporal: Option<TemporalFilter>,
    hole_filling: Option<HoleFillingFilter>,
}

impl Filters {
    fn new(on: &DepthFilters) -> Result<Self, CameraError> {
        let make = |what: &str, e: realsense_rust::processing_blocks::errors::ProcessingBlockConstructionError| {
            rs_err(&format!("creating the {what} filter"), e)
        };
        Ok(Self {
            spatial: on.spatial.then(|| SpatialFilter::new(1)).transpose().map_err(|e| make("spatial", e))?,
            temporal: on.temporal.then(|| TemporalFilter::new(1)).transpose().map_err(|e| make("temporal", e))?,
            hole_filling: on.hole_filling.then(|| HoleFillingFilter::new(1)).transpose().map_err(|e| make("hole-filling", e))?,
        })
    }

    fn apply(&mut self, mut depth: DepthFrame, timeout: Duration) -> Result<DepthFrame, CameraError> {
        if let Some(f) = &mut self.spatial {
            f.queue(depth).map_err(|e| rs_err("queueing for the spatial filter", e))?;
            depth = f.wait(timeout).map_err(|e| rs_err("spatial filter", e))?;
        }
        if let Some(f) = &mut self.temporal {
            f.queue(depth).map_err(|e| rs_err("queueing for the temporal filter", e))?;
            depth = f.wait(timeout).map_err(|e| rs_err("temporal filter", e))?;
        }
        if let Some(f) = &mut self.hole_filling {
            f.queue(depth).map_err(|e| rs_err("queueing for the hole-filling filter", e))?;
            depth = f.wait(timeout).map_err(|e| rs_err("hole-filling filter", e))?;
        }
        Ok(depth)
    }
}

fn rs_err(what: &str, e: impl std::fmt::Display) -> CameraError {
    CameraError::RealSense(format!("{what}: {e}"))
}

/// A running D455 pipeline.
pub struct RealSenseSource {
    pipeline: ActivePipeline,
    align: Align,
    filters: Filters,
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
        let mut pipeline = pipeline.start(Some(rs_config)).map_err(|e| rs_err("starting pipeline", e))?;
        if let Some(preset) = config.preset {
            let mut sensors = pipeline.profile().device().sensors();
            let depth_sensor = sensors
                .iter_mut()
                .find(|s| s.supports_option(Rs2Option::VisualPreset))
                .ok_or_else(|| rs_err("setting the depth preset", "no sensor of the device has visual presets"))?;
            depth_sensor
                .set_option(Rs2Option::VisualPreset, preset.option_value())
                .map_err(|e| rs_err(&format!("setting the depth preset {preset:?}"), e))?;
        }
        let align = Align::new(Rs2StreamKind::Color, 1).map_err(|e| rs_err("creating align block", e))?;
        let timeout = Duration::from_millis(config.timeout_ms);
        // Auto-exposure settles over the first frames: they are read and dropped.
        for dropped in 0..config.warmup_frames {
            pipeline
                .wait(Some(timeout))
                .map_err(|e| rs_err(&format!("waiting for warm-up frame {dropped}"), e))?;
        }
        let filters = Filters::new(&config.filters)?;
        Ok(Self { pipeline, align, filters, timeout, seq: 0, _context: context })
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
        let lens = k.distortion();
        let coeffs = lens.coeffs.map(f64::from);
        let distortion = match lens.model {
            Rs2DistortionModel::None => Distortion::None,
            Rs2DistortionModel::BrownConrady => Distortion::BrownConrady { coeffs },
            Rs2DistortionModel::BrownConradyModified => Distortion::ModifiedBrownConrady { coeffs },
            Rs2DistortionModel::BrownConradyInverse => Distortion::InverseBrownConrady { coeffs },
            other => return Err(CameraError::InvalidIntrinsics(format!("the colour stream's distortion model {other:?} is not supported"))),
        };
        let intrinsics = Intrinsics { fx: f64::from(k.fx()), fy: f64::from(k.fy()), cx: f64::from(k.ppx()), cy: f64::from(k.ppy()), distortion };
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
        let (Some(color), Some(depth)) = (colors.first(), depths.into_iter().next()) else {
            return Err(CameraError::InvalidFrame("aligned frameset lacks colour or depth".into()));
        };
        let depth = self.filters.apply(depth, self.timeout)?;
        let frame = self.convert(color, &depth);
        self.seq += 1;
        frame.map(Some)
    }
}
