//! RGB-D frames, camera intrinsics and the source trait.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::CameraError;

/// Intrinsics of the colour camera (depth is aligned to it): a pinhole with the lens
/// distortion the camera reports.
///
/// Pixel `(u, v)` with integer coordinates is the centre of column `u`, row `v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Absent in recordings of undistorted sources, and in older recordings.
    #[serde(default, skip_serializing_if = "Distortion::is_none")]
    pub distortion: Distortion,
}

/// Lens distortion, in the models a RealSense reports, on normalised image coordinates
/// (x, y) = ((u − cx)/fx, (v − cy)/fy). `coeffs` are [k1, k2, p1, p2, k3]: with
/// r² = x² + y², radial f = 1 + k1·r² + k2·r⁴ + k3·r⁶, the Brown–Conrady map is
/// x' = x·f + 2·p1·x·y + p2·(r² + 2x²), y' = y·f + 2·p2·x·y + p1·(r² + 2y²).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
pub enum Distortion {
    /// A rectified image.
    #[default]
    None,
    /// Projection distorts with the map: deprojection inverts it (by iteration).
    BrownConrady { coeffs: [f64; 5] },
    /// As Brown–Conrady, but the tangential terms act on the radially distorted point
    /// (RealSense's "modified" model).
    ModifiedBrownConrady { coeffs: [f64; 5] },
    /// Deprojection applies the map (it undistorts the image): projection inverts it.
    /// A D455's colour stream reports this one.
    InverseBrownConrady { coeffs: [f64; 5] },
}

/// Fixed-point steps of an inverted distortion map; lens distortion is mild, so a few
/// steps bring it well below a thousandth of a pixel.
const UNDISTORT_STEPS: usize = 20;

impl Distortion {
    pub fn is_none(&self) -> bool {
        matches!(self, Distortion::None)
    }

    fn coeffs(&self) -> Option<&[f64; 5]> {
        match self {
            Distortion::None => None,
            Distortion::BrownConrady { coeffs } | Distortion::ModifiedBrownConrady { coeffs } | Distortion::InverseBrownConrady { coeffs } => Some(coeffs),
        }
    }

    /// The model's map (x, y) → (x', y').
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let Some(&[k1, k2, p1, p2, k3]) = self.coeffs() else { return (x, y) };
        let r2 = x * x + y * y;
        let f = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let (xr, yr) = (x * f, y * f);
        // The modified model takes its tangential terms at the radially distorted point.
        let (tx, ty) = if matches!(self, Distortion::ModifiedBrownConrady { .. }) { (xr, yr) } else { (x, y) };
        let r2t = tx * tx + ty * ty;
        (xr + 2.0 * p1 * tx * ty + p2 * (r2t + 2.0 * tx * tx), yr + 2.0 * p2 * tx * ty + p1 * (r2t + 2.0 * ty * ty))
    }

    /// The (x, y) that the map takes to (xd, yd), by fixed-point iteration.
    fn unmap(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_STEPS {
            let (mx, my) = self.map(x, y);
            x += xd - mx;
            y += yd - my;
        }
        (x, y)
    }

    /// Normalised coordinates on the image (distorted) → of the ray (undistorted).
    fn undistort(&self, x: f64, y: f64) -> (f64, f64) {
        match self {
            Distortion::None => (x, y),
            Distortion::InverseBrownConrady { .. } => self.map(x, y),
            Distortion::BrownConrady { .. } | Distortion::ModifiedBrownConrady { .. } => self.unmap(x, y),
        }
    }

    /// Normalised coordinates of the ray → on the image.
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        match self {
            Distortion::None => (x, y),
            Distortion::InverseBrownConrady { .. } => self.unmap(x, y),
            Distortion::BrownConrady { .. } | Distortion::ModifiedBrownConrady { .. } => self.map(x, y),
        }
    }

    fn validate(&self) -> Result<(), CameraError> {
        if let Some(coeffs) = self.coeffs()
            && let Some(bad) = coeffs.iter().find(|c| !c.is_finite() || c.abs() > 10.0)
        {
            return Err(CameraError::InvalidIntrinsics(format!("distortion coefficient {bad} is not finite or past ±10")));
        }
        Ok(())
    }
}

impl Intrinsics {
    /// An undistorted pinhole.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { fx, fy, cx, cy, distortion: Distortion::None }
    }

    /// Rejects non-finite values, non-positive focal lengths and unusable distortion.
    pub fn validate(&self) -> Result<(), CameraError> {
        for (name, value) in [("fx", self.fx), ("fy", self.fy), ("cx", self.cx), ("cy", self.cy)] {
            if !value.is_finite() {
                return Err(CameraError::InvalidIntrinsics(format!("{name} = {value} is not finite")));
            }
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "focal lengths must be positive, got fx = {}, fy = {}",
                self.fx, self.fy
            )));
        }
        self.distortion.validate()
    }

    /// Back-projects pixel `(u, v)` at depth `z_m` into the camera frame, through the
    /// lens distortion.
    #[inline]
    pub fn deproject(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        let (x, y) = self.distortion.undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        Point3::new(x * z_m, y * z_m, z_m)
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        if p.z <= 0.0 || !p.z.is_finite() {
            return None;
        }
        let (x, y) = self.distortion.distort(p.x / p.z, p.y / p.z);
        Some((self.fx * x + self.cx, self.fy * y + self.cy))
    }
}

/// One RGB-D frame: colour RGB8 row-major, depth Z16 aligned to colour (0 = no depth).
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub seq: u64,
    /// Capture time in nanoseconds: the source's own until the node stamps each frame
    /// with the host's clock on arrival (every observation carries that one).
    pub timestamp_ns: u64,
    /// Capture time on the device's clock, where the source has one (a RealSense's
    /// frame timestamp, the sim's world time), kept beside the host's: it shows frames
    /// the device dropped and the host's delivery jitter, which the host clock hides.
    pub device_timestamp_ns: Option<u64>,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub depth_mm: Vec<u16>,
    pub intrinsics: Intrinsics,
    /// Metres per depth unit (0.001 for millimetres).
    pub depth_scale_m: f64,
}

/// The per-frame metadata stored next to a recording's images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameMeta {
    pub seq: u64,
    pub timestamp_ns: u64,
    /// Absent in recordings of sources without a device clock, and in older recordings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device_timestamp_ns: Option<u64>,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub depth_scale_m: f64,
}

impl RgbdFrame {
    /// Builds a frame and validates it.
    pub fn new(meta: FrameMeta, rgb: Vec<u8>, depth_mm: Vec<u16>) -> Result<Self, CameraError> {
        let frame = Self {
            seq: meta.seq,
            timestamp_ns: meta.timestamp_ns,
            device_timestamp_ns: meta.device_timestamp_ns,
            width: meta.width,
            height: meta.height,
            rgb,
            depth_mm,
            intrinsics: meta.intrinsics,
            depth_scale_m: meta.depth_scale_m,
        };
        frame.validate()?;
        Ok(frame)
    }

    pub fn meta(&self) -> FrameMeta {
        FrameMeta {
            seq: self.seq,
            timestamp_ns: self.timestamp_ns,
            device_timestamp_ns: self.device_timestamp_ns,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            depth_scale_m: self.depth_scale_m,
        }
    }

    /// Checks that the buffers match the size and that the camera model is usable.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::InvalidFrame(format!(
                "empty image {}x{}",
                self.width, self.height
            )));
        }
        let pixels = (self.width as usize)
            .checked_mul(self.height as usize)
            .ok_or_else(|| CameraError::InvalidFrame("image size overflows".into()))?;
        if self.rgb.len() != pixels * 3 {
            return Err(CameraError::SizeMismatch {
                what: "rgb",
                expected: pixels * 3,
                actual: self.rgb.len(),
            });
        }
        if self.depth_mm.len() != pixels {
            return Err(CameraError::SizeMismatch {
                what: "depth",
                expected: pixels,
                actual: self.depth_mm.len(),
            });
        }
        self.intrinsics.validate()?;
        if !self.depth_scale_m.is_finite() || self.depth_scale_m <= 0.0 {
            return Err(CameraError::InvalidFrame(format!(
                "depth scale {} m must be finite and positive",
                self.depth_scale_m
            )));
        }
        if self.depth_mm.iter().all(|&d| d == 0) {
            return Err(CameraError::InvalidFrame("depth image has no valid pixel".into()));
        }
        Ok(())
    }

    #[inline]
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Anything that yields RGB-D frames: a simulated camera, a RealSense, a recording.
///
/// `Ok(None)` means the source is exhausted. An `Err` is about one frame: the
/// source has moved past it, so the caller counts it and calls again.
pub trait FrameSource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError>;
}

/// A [`FrameSource`] that lives on a thread of its own, for sources that cannot move
/// between threads (librealsense's handles are not `Send`). The source is built on that
/// thread by `make`; each `next_frame` asks it for one frame and waits for the answer.
/// Dropping the handle stops the thread after the frame in progress.
#[derive(Debug)]
pub struct ThreadedSource {
    requests: std::sync::mpsc::Sender<()>,
    frames: std::sync::mpsc::Receiver<Result<Option<RgbdFrame>, CameraError>>,
}

impl ThreadedSource {
    /// Starts the thread and builds the source there; fails if `make` does.
    pub fn spawn<S, F>(name: &str, make: F) -> Result<Self, CameraError>
    where
        S: FrameSource,
        F: FnOnce() -> Result<S, CameraError> + Send + 'static,
    {
        let (requests, request_rx) = std::sync::mpsc::channel::<()>();
        let (frame_tx, frames) = std::sync::mpsc::channel();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), CameraError>>();
        std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || {
                let mut source = match make() {
                    Ok(source) => {
                        let _ = ready_tx.send(Ok(()));
                        source
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                while request_rx.recv().is_ok() {
                    if frame_tx.send(source.next_frame()).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| CameraError::InvalidConfig { field: "source", reason: format!("cannot start the source thread: {e}") })?;
        let lost = || CameraError::InvalidFrame("the source thread stopped".into());
        ready_rx.recv().map_err(|_| lost())??;
        Ok(Self { requests, frames })
    }
}

impl FrameSource for ThreadedSource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        let lost = || CameraError::InvalidFrame("the source thread stopped".into());
        self.requests.send(()).map_err(|_| lost())?;
        self.frames.recv().map_err(|_| lost())?
    }
}

#[cfg(test)]
mod threaded_tests {
    use super::*;

    /// Counts frames; not `Send`, like librealsense's handles.
    struct Counter {
        left: std::rc::Rc<std::cell::Cell<u32>>,
    }

    impl FrameSource for Counter {
        fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
            let left = self.left.get();
            if left == 0 {
                return Ok(None);
            }
            self.left.set(left - 1);
            Err(CameraError::InvalidFrame(format!("frame {left}")))
        }
    }

    #[test]
    fn a_source_that_cannot_move_is_served_from_its_own_thread() {
        let mut source =
            ThreadedSource::spawn("counter", || Ok(Counter { left: std::rc::Rc::new(std::cell::Cell::new(2)) })).unwrap_or_else(|e| panic!("{e}"));
        let first = source.next_frame();
        assert!(matches!(first, Err(CameraError::InvalidFrame(ref m)) if m == "frame 2"), "{first:?}");
        assert!(source.next_frame().is_err());
        assert!(matches!(source.next_frame(), Ok(None)));
        let failed = ThreadedSource::spawn("broken", || -> Result<Counter, CameraError> {
            Err(CameraError::InvalidConfig { field: "serial", reason: "no such device".into() })
        });
        assert!(matches!(failed, Err(CameraError::InvalidConfig { field: "serial", .. })));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod distortion_tests {
    use super::*;

    /// Coefficients of the size a D455's colour stream reports ([k1, k2, p1, p2, k3]).
    const LENS: [f64; 5] = [-0.055, 0.065, -0.0007, 0.0001, -0.02];

    fn models() -> [Distortion; 4] {
        [
            Distortion::None,
            Distortion::BrownConrady { coeffs: LENS },
            Distortion::ModifiedBrownConrady { coeffs: LENS },
            Distortion::InverseBrownConrady { coeffs: LENS },
        ]
    }

    fn camera(distortion: Distortion) -> Intrinsics {
        Intrinsics { distortion, ..Intrinsics::pinhole(380.0, 379.5, 321.0, 242.5) }
    }

    #[test]
    fn deprojection_and_projection_invert_each_other_over_the_whole_image() {
        for model in models() {
            let k = camera(model);
            for (u, v) in [(0.0, 0.0), (639.0, 479.0), (321.0, 242.5), (100.0, 400.0), (600.0, 20.0)] {
                let p = k.deproject(u, v, 0.7);
                assert!((p.z - 0.7).abs() < 1e-15);
                let (pu, pv) = k.project(&p).unwrap();
                assert!((pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6, "{model:?}: ({u}, {v}) came back as ({pu}, {pv})");
            }
        }
    }

    #[test]
    fn each_model_bends_the_rays_its_own_way() {
        // At the image corner, r² ≈ 1.1: the lens moves the ray by pixels, one way in the
        // models that distort on projection, the other in the inverse one. The modified
        // model differs from the plain one only in its small tangential terms.
        let rays: Vec<Point3<f64>> = models().iter().map(|m| camera(*m).deproject(0.0, 0.0, 1.0)).collect();
        let px = |a: &Point3<f64>, b: &Point3<f64>| (a - b).norm() * 380.0;
        for (i, j) in [(0, 1), (0, 2), (0, 3), (1, 3)] {
            assert!(px(&rays[i], &rays[j]) > 0.5, "{} and {} within half a pixel", rays[i], rays[j]);
        }
        assert!(px(&rays[1], &rays[2]) > 1e-4, "{} and {}", rays[1], rays[2]);
        // The inverse model's deprojection is the map itself, written out.
        let (x, y) = ((0.0 - 321.0) / 380.0, (0.0 - 242.5) / 379.5);
        let [k1, k2, p1, p2, k3] = LENS;
        let r2: f64 = x * x + y * y;
        let f = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let expected = (x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x), y * f + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y));
        assert!((rays[3].x - expected.0).abs() < 1e-12 && (rays[3].y - expected.1).abs() < 1e-12);
    }

    #[test]
    fn unusable_coefficients_are_refused_and_old_files_still_load() {
        assert!(camera(Distortion::BrownConrady { coeffs: [f64::NAN, 0.0, 0.0, 0.0, 0.0] }).validate().is_err());
        assert!(camera(Distortion::InverseBrownConrady { coeffs: [0.0, 0.0, 0.0, 0.0, 50.0] }).validate().is_err());
        let old: Intrinsics = serde_json::from_str(r#"{"fx": 380.0, "fy": 379.5, "cx": 321.0, "cy": 242.5}"#).unwrap();
        assert_eq!(old, camera(Distortion::None));
        let lens = camera(Distortion::InverseBrownConrady { coeffs: LENS });
        let text = serde_json::to_string(&lens).unwrap();
        assert!(text.contains(r#""model":"inverse_brown_conrady""#), "{text}");
        assert_eq!(serde_json::from_str::<Intrinsics>(&text).unwrap(), lens);
        assert!(serde_json::to_string(&camera(Distortion::None)).unwrap().find("distortion").is_none());
    }
}
