//! Recorded frames on disk: one colour PNG, one 16-bit depth PNG and one JSON
//! metadata file per frame (`frame_000000.color.png`, `frame_000000.depth.png`,
//! `frame_000000.json`).

use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageBuffer, ImageReader, Luma, Rgb};

use crate::frame::{FrameMeta, FrameSource, RgbdFrame};
use crate::CameraError;

fn frame_paths(dir: &Path, index: u64) -> (PathBuf, PathBuf, PathBuf) {
    let stem = format!("frame_{index:06}");
    (
        dir.join(format!("{stem}.color.png")),
        dir.join(format!("{stem}.depth.png")),
        dir.join(format!("{stem}.json")),
    )
}

/// Parses `frame_NNNNNN.json` into its index.
fn parse_index(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("frame_")?.strip_suffix(".json")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Plays a recording back in index order.
#[derive(Debug)]
pub struct ReplaySource {
    dir: PathBuf,
    indices: Vec<u64>,
    next: usize,
    /// Whether the recording starts over at its end, and the frames served so far.
    repeat: bool,
    served: u64,
}

impl ReplaySource {
    /// Lists the frames of `dir` (by their JSON files).
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, CameraError> {
        let dir = dir.into();
        let entries = std::fs::read_dir(&dir).map_err(|source| CameraError::Io {
            path: dir.clone(),
            source,
        })?;
        let mut indices = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|source| CameraError::Io {
                path: dir.clone(),
                source,
            })?;
            if let Some(index) = entry.file_name().to_str().and_then(parse_index) {
                indices.push(index);
            }
        }
        indices.sort_unstable();
        Ok(Self { dir, indices, next: 0, repeat: false, served: 0 })
    }

    /// Plays the recording over and over instead of ending. The frames are then numbered
    /// in the order they are served, so that every lap's sequence numbers follow the last's.
    pub fn looping(mut self) -> Self {
        self.repeat = true;
        self
    }

    /// Number of frames in the recording, bad ones included.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The frame at `position` in the recording (from 0), read without the ones before
    /// it; `None` past the end.
    pub fn frame_at(&self, position: usize) -> Option<Result<RgbdFrame, CameraError>> {
        self.indices.get(position).map(|&index| self.load(index))
    }

    fn load(&self, index: u64) -> Result<RgbdFrame, CameraError> {
        let (color_path, depth_path, meta_path) = frame_paths(&self.dir, index);
        for path in [&color_path, &depth_path] {
            if !path.exists() {
                return Err(CameraError::MissingFile(path.clone()));
            }
        }
        let meta_text = std::fs::read_to_string(&meta_path).map_err(|source| CameraError::Io {
            path: meta_path.clone(),
            source,
        })?;
        let meta: FrameMeta = serde_json::from_str(&meta_text).map_err(|source| CameraError::Json {
            path: meta_path.clone(),
            source,
        })?;
        let color = decode(&color_path)?;
        let rgb = match color {
            DynamicImage::ImageRgb8(buf) => buf,
            other => other.to_rgb8(),
        };
        if rgb.width() != meta.width || rgb.height() != meta.height {
            return Err(CameraError::InvalidFrame(format!(
                "{}: colour is {}x{}, metadata says {}x{}",
                color_path.display(),
                rgb.width(),
                rgb.height(),
                meta.width,
                meta.height
            )));
        }
        // An 8-bit depth image would silently change the depth unit: refuse it.
        let depth = match decode(&depth_path)? {
            DynamicImage::ImageLuma16(buf) => buf,
            other => {
                return Err(CameraError::InvalidFrame(format!(
                    "{}: depth must be 16-bit grey, got {:?}",
                    depth_path.display(),
                    other.color()
                )));
            }
        };
        if depth.width() != meta.width || depth.height() != meta.height {
            return Err(CameraError::InvalidFrame(format!(
                "{}: depth is {}x{}, metadata says {}x{}",
                depth_path.display(),
                depth.width(),
                depth.height(),
                meta.width,
                meta.height
            )));
        }
        RgbdFrame::new(meta, rgb.into_raw(), depth.into_raw())
    }
}

fn decode(path: &Path) -> Result<DynamicImage, CameraError> {
    let reader = ImageReader::open(path).map_err(|source| CameraError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    reader.decode().map_err(|source| CameraError::Image {
        path: path.to_path_buf(),
        source,
    })
}

impl FrameSource for ReplaySource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        if self.repeat && self.next == self.indices.len() {
            self.next = 0;
        }
        let Some(&index) = self.indices.get(self.next) else {
            return Ok(None);
        };
        // Advance first, so a bad frame is skipped by the next call.
        self.next += 1;
        let mut frame = self.load(index)?;
        if self.repeat {
            frame.seq = self.served;
        }
        self.served += 1;
        Ok(Some(frame))
    }
}

/// Writes frames in the replay format, numbered from 0 in call order.
#[derive(Debug)]
pub struct RecordingWriter {
    dir: PathBuf,
    next_index: u64,
}

impl RecordingWriter {
    /// Creates `dir` if needed. Existing frames with the same numbers are overwritten.
    pub fn create(dir: impl Into<PathBuf>) -> Result<Self, CameraError> {
        let dir = dir.into();
        std::fs::create_dir_all(&dir).map_err(|source| CameraError::Io {
            path: dir.clone(),
            source,
        })?;
        Ok(Self { dir, next_index: 0 })
    }

    /// Validates and writes one frame; returns its index in the recording.
    pub fn write(&mut self, frame: &RgbdFrame) -> Result<u64, CameraError> {
        frame.validate()?;
        let index = self.next_index;
        let (color_path, depth_path, meta_path) = frame_paths(&self.dir, index);
        let color: ImageBuffer<Rgb<u8>, Vec<u8>> =
            ImageBuffer::from_raw(frame.width, frame.height, frame.rgb.clone()).ok_or_else(|| {
                CameraError::InvalidFrame("colour buffer does not match its size".into())
            })?;
        color.save(&color_path).map_err(|source| CameraError::Image {
            path: color_path.clone(),
            source,
        })?;
        let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(frame.width, frame.height, frame.depth_mm.clone()).ok_or_else(
                || CameraError::InvalidFrame("depth buffer does not match its size".into()),
            )?;
        depth.save(&depth_path).map_err(|source| CameraError::Image {
            path: depth_path.clone(),
            source,
        })?;
        let json = serde_json::to_string_pretty(&frame.meta()).map_err(|source| CameraError::Json {
            path: meta_path.clone(),
            source,
        })?;
        // The JSON goes last: the reader lists frames by it, so a frame is only
        // seen once its images are complete.
        std::fs::write(&meta_path, json).map_err(|source| CameraError::Io {
            path: meta_path.clone(),
            source,
        })?;
        self.next_index += 1;
        Ok(index)
    }
}

/// A source whose frames are also written to a recording as they pass, for
/// `edge-camera --record DIR`: a lab records a replay folder from its own camera while the
/// node runs. After `limit` frames (when given) the stream ends, and so does the node.
pub struct RecordingSource {
    inner: Box<dyn FrameSource + Send>,
    writer: RecordingWriter,
    limit: Option<u64>,
    written: u64,
}

impl RecordingSource {
    pub fn new(inner: Box<dyn FrameSource + Send>, writer: RecordingWriter, limit: Option<u64>) -> Self {
        Self { inner, writer, limit, written: 0 }
    }
}

impl std::fmt::Debug for RecordingSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingSource").field("writer", &self.writer).field("limit", &self.limit).field("written", &self.written).finish()
    }
}

impl FrameSource for RecordingSource {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        if self.limit.is_some_and(|limit| self.written >= limit) {
            return Ok(None);
        }
        let frame = self.inner.next_frame()?;
        if let Some(frame) = &frame {
            self.writer.write(frame)?;
            self.written += 1;
        }
        Ok(frame)
    }
}


