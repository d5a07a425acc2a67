#![allow(clippy::unwrap_used, clippy::panic)]
mod common;

use common::*;
use shapeservo_edge_camera::{
    CameraError, Extractor, ExtractionConfig, FrameMeta, FrameSource, Intrinsics, RecordingSource, RecordingWriter, ReplaySource,
    RgbdFrame,
};

fn meta(w: u32, h: u32) -> FrameMeta {
    FrameMeta { seq: 3, timestamp_ns: 42, device_timestamp_ns: None, width: w, height: h, intrinsics: intrinsics(), depth_scale_m: 0.001 }
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("shapeservo-edge-camera-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn valid_frame_is_accepted() {
    let f = RgbdFrame::new(meta(4, 2), vec![0; 24], vec![500; 8]).unwrap();
    assert_eq!(f.pixel_count(), 8);
}

#[test]
fn mismatched_buffers_are_rejected() {
    let e = RgbdFrame::new(meta(4, 2), vec![0; 23], vec![500; 8]).unwrap_err();
    assert!(matches!(e, CameraError::SizeMismatch { what: "rgb", expected: 24, actual: 23 }), "{e}");
    let e = RgbdFrame::new(meta(4, 2), vec![0; 24], vec![500; 9]).unwrap_err();
    assert!(matches!(e, CameraError::SizeMismatch { what: "depth", .. }), "{e}");
    let e = RgbdFrame::new(meta(0, 2), vec![], vec![]).unwrap_err();
    assert!(matches!(e, CameraError::InvalidFrame(_)), "{e}");
}

#[test]
fn missing_depth_and_bad_intrinsics_are_rejected() {
    let e = RgbdFrame::new(meta(4, 2), vec![0; 24], vec![0; 8]).unwrap_err();
    assert!(matches!(e, CameraError::InvalidFrame(_)), "{e}");
    for bad in [
        Intrinsics { fx: f64::NAN, ..intrinsics() },
        Intrinsics { cy: f64::INFINITY, ..intrinsics() },
        Intrinsics { fy: 0.0, ..intrinsics() },
    ] {
        let e = RgbdFrame::new(FrameMeta { intrinsics: bad, ..meta(4, 2) }, vec![0; 24], vec![500; 8]).unwrap_err();
        assert!(matches!(e, CameraError::InvalidIntrinsics(_)), "{e}");
    }
    let e = RgbdFrame::new(FrameMeta { depth_scale_m: -1.0, ..meta(4, 2) }, vec![0; 24], vec![500; 8]).unwrap_err();
    assert!(matches!(e, CameraError::InvalidFrame(_)), "{e}");
}

#[test]
fn extractor_rejects_a_corrupted_frame() {
    let mut frame = cable_scene().frame(0);
    frame.rgb.truncate(100);
    let mut ex = Extractor::new(ExtractionConfig::default()).unwrap();
    assert!(matches!(ex.extract(&frame), Err(CameraError::SizeMismatch { .. })));
    // And goes on with the next good one.
    assert!(ex.extract(&cable_scene().frame(1)).is_ok());
}

#[test]
fn deproject_and_project_round_trip() {
    let k = intrinsics();
    let p = k.deproject(100.0, 50.0, 0.9);
    let (u, v) = k.project(&p).unwrap();
    assert!((u - 100.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9);
    assert!(k.project(&nalgebra::Point3::new(0.0, 0.0, -1.0)).is_none());
}

#[test]
fn recording_round_trips_and_bad_frames_are_skipped() {
    let dir = tmpdir("roundtrip");
    let mut writer = RecordingWriter::create(&dir).unwrap();
    // Frame a was stamped by its device's clock too; that stamp is recorded beside the host's.
    let mut a = cable_scene().frame(0);
    a.device_timestamp_ns = Some(123_456_789);
    let mut b = Scene::new().frame(1);
    b.depth_mm[7] = 65535;
    assert_eq!(writer.write(&a).unwrap(), 0);
    assert_eq!(writer.write(&b).unwrap(), 1);
    assert_eq!(writer.write(&a).unwrap(), 2);
    assert!(std::fs::read_to_string(dir.join("frame_000000.json")).unwrap().contains("\"device_timestamp_ns\": 123456789"));
    // Corrupt the recording: frame 1 loses its depth, frame 2's metadata lies about the size.
    std::fs::remove_file(dir.join("frame_000001.depth.png")).unwrap();
    let meta2 = dir.join("frame_000002.json");
    let text = std::fs::read_to_string(&meta2).unwrap().replace("\"width\": 640", "\"width\": 320");
    std::fs::write(&meta2, text).unwrap();

    let mut source = ReplaySource::open(&dir).unwrap();
    assert_eq!(source.len(), 3);
    let first = source.next_frame().unwrap().unwrap();
    assert_eq!(first, a);
    assert!(matches!(source.next_frame(), Err(CameraError::MissingFile(_))));
    assert!(matches!(source.next_frame(), Err(CameraError::InvalidFrame(_))));
    assert!(source.next_frame().unwrap().is_none());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A source that yields copies of one frame with rising sequence numbers.
struct Repeating(RgbdFrame, u64);

impl FrameSource for Repeating {
    fn next_frame(&mut self) -> Result<Option<RgbdFrame>, CameraError> {
        self.1 += 1;
        let mut frame = self.0.clone();
        frame.seq = self.1;
        Ok(Some(frame))
    }
}

#[test]
fn a_recorded_source_writes_what_it_passes_on_and_a_looping_replay_numbers_its_laps_on() {
    let dir = tmpdir("record-loop");
    let writer = RecordingWriter::create(&dir).unwrap();
    let mut recorded = RecordingSource::new(Box::new(Repeating(cable_scene().frame(0), 10)), writer, Some(3));
    let passed: Vec<RgbdFrame> = std::iter::from_fn(|| recorded.next_frame().unwrap()).collect();
    // The limit ends the stream after three frames, each written as it passed.
    assert_eq!(passed.iter().map(|f| f.seq).collect::<Vec<_>>(), [11, 12, 13]);
    // Frames without a device clock are written as before it existed, and load.
    assert!(!std::fs::read_to_string(dir.join("frame_000000.json")).unwrap().contains("device_timestamp_ns"));
    let mut replay = ReplaySource::open(&dir).unwrap();
    assert_eq!(replay.len(), 3);
    for frame in &passed {
        assert_eq!(&replay.next_frame().unwrap().unwrap(), frame);
    }
    assert!(replay.next_frame().unwrap().is_none());
    // Looping: three laps of the three frames, numbered 0..9, the pictures in order.
    let mut looping = ReplaySource::open(&dir).unwrap().looping();
    for served in 0..9u64 {
        let frame = looping.next_frame().unwrap().unwrap();
        assert_eq!(frame.seq, served);
        assert_eq!(frame.rgb, passed[(served % 3) as usize].rgb);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eight_bit_depth_and_unknown_metadata_fields_are_rejected() {
    let dir = tmpdir("eightbit");
    let mut writer = RecordingWriter::create(&dir).unwrap();
    let a = cable_scene().frame(0);
    writer.write(&a).unwrap();
    writer.write(&a).unwrap();
    let grey = image::GrayImage::new(640, 480);
    grey.save(dir.join("frame_000000.depth.png")).unwrap();
    let meta1 = dir.join("frame_000001.json");
    let text = std::fs::read_to_string(&meta1).unwrap().replacen('{', "{\"exposure\": 3,", 1);
    std::fs::write(&meta1, text).unwrap();
    let mut source = ReplaySource::open(&dir).unwrap();
    assert!(matches!(source.next_frame(), Err(CameraError::InvalidFrame(_))));
    assert!(matches!(source.next_frame(), Err(CameraError::Json { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_directory_is_an_io_error() {
    assert!(matches!(ReplaySource::open("/nonexistent/shapeservo/rec"), Err(CameraError::Io { .. })));
}
