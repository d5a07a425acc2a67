//! RGB-D frames, camera intrinsics and the source trait.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::CameraError;

/// Pinhole intrinsics of the colour camera (depth is aligned to it).
///
/// Pixel `(u, v)` with integer coordinates is the centre of column `u`, row `v`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Rejects non-finite values and non-positive focal lengths.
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
        Ok(())
    }

    /// Back-projects pixel `(u, v)` at depth `z_m` into the camera frame.
    #[inline]
    pub fn deproject(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        Point3::new((u - self.cx) / self.fx * z_m, (v - self.cy) / self.fy * z_m, z_m)
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        if p.z <= 0.0 || !p.z.is_finite() {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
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
