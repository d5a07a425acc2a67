//! `shapeservo camera tune` on frames of the sim's camera, recorded to a replay folder
//! as a lab records its own: the proposed range must find the object the sim renders; and
//! `shapeservo camera record`, which writes such a folder.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::process::Command;

use shapeservo_edge_camera::{FrameSource, HsvRange, RecordingWriter, ReplaySource, RgbdFrame, SimSource};
use shapeservo_sim::{ObjectKind, Scenario};

fn shapeservo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_shapeservo")).args(args).output().unwrap()
}

/// One frame of the sim's default `kind` scene, recorded into a fresh folder.
fn recorded_frame(kind: ObjectKind) -> (PathBuf, RgbdFrame) {
    let dir = std::env::temp_dir().join(format!("shapeservo-tune-{kind:?}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut source = SimSource::new(&Scenario::default_for(kind), 0.1, Some(1)).unwrap();
    let frame = source.next_frame().unwrap().unwrap();
    RecordingWriter::create(&dir).unwrap().write(&frame).unwrap();
    (dir, frame)
}

/// The pixels `range` takes.
fn taken(frame: &RgbdFrame, range: &HsvRange) -> Vec<bool> {
    frame.rgb.chunks_exact(3).map(|c| range.contains_rgb(c[0], c[1], c[2])).collect()
}

#[test]
fn a_box_around_the_object_gives_a_range_that_finds_the_object_and_its_mask() {
    for kind in [ObjectKind::Cable, ObjectKind::Sheet] {
        let (dir, frame) = recorded_frame(kind);
        // The object's pixels, by the range the sim's colours were measured for.
        let truth = taken(&frame, &HsvRange::SIM_OBJECT);
        let w = frame.width as usize;
        let (xs, ys): (Vec<usize>, Vec<usize>) = truth.iter().enumerate().filter(|(_, t)| **t).map(|(i, _)| (i % w, i / w)).unzip();
        assert!(xs.len() > 200, "{kind:?}: the sim shows {} object pixels", xs.len());
        // A box drawn by hand: the object's extent and 5 pixels more.
        let (x0, y0) = (xs.iter().min().unwrap() - 5, ys.iter().min().unwrap() - 5);
        let (x1, y1) = (xs.iter().max().unwrap() + 5, ys.iter().max().unwrap() + 5);
        let region = format!("{x0},{y0},{},{}", x1 - x0 + 1, y1 - y0 + 1);
        let masks = dir.join("masks");
        let out = shapeservo(&["camera", "tune", "--replay", dir.to_str().unwrap(), "--region", &region, "--masks", masks.to_str().unwrap()]);
        assert!(out.status.success(), "{kind:?}: {}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let proposed: HsvRange = serde_json::from_value(report["hsv"].clone()).unwrap();

        let found = taken(&frame, &proposed);
        let both = truth.iter().zip(&found).filter(|(a, b)| **a && **b).count();
        let either = truth.iter().zip(&found).filter(|(a, b)| **a || **b).count();
        let iou = both as f64 / either as f64;
        println!("{kind:?}: proposed {proposed:?}, IoU {iou:.3} with the sim's range, {}", report);
        assert!(iou > 0.9, "{kind:?}: IoU {iou:.3} of {proposed:?} with the sim's object pixels");
        assert_eq!(report["matched_outside_region"], 0, "{report:#}");

        let mask = image::open(masks.join("mask.png")).unwrap().into_luma8();
        assert_eq!(mask.pixels().filter(|p| p.0[0] == 255).count(), found.iter().filter(|f| **f).count());
        assert!(masks.join("overlay.png").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_box_over_the_bare_table_or_past_the_frame_is_refused() {
    let (dir, frame) = recorded_frame(ObjectKind::Cable);
    let out = shapeservo(&["camera", "tune", "--replay", dir.to_str().unwrap(), "--region", "0,0,12,12"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("coloured pixels"), "{stderr}");
    let past = format!("{},0,10,10", frame.width - 5);
    let out = shapeservo(&["camera", "tune", "--replay", dir.to_str().unwrap(), "--region", &past]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a box inside"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = shapeservo(&["camera", "tune", "--replay", dir.to_str().unwrap(), "--frame", "3", "--region", "0,0,12,12"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds 1 frames"), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn camera_record_writes_a_replay_folder_of_the_frames_asked_for() {
    let dir = std::env::temp_dir().join(format!("shapeservo-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (first, copy) = (dir.join("sim"), dir.join("copy"));
    let out = shapeservo(&["camera", "record", "--source", "sim", "-o", first.to_str().unwrap(), "--frames", "4"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut recorded = ReplaySource::open(&first).unwrap();
    assert_eq!(recorded.len(), 4);
    let frames: Vec<RgbdFrame> = (0..4).map(|_| recorded.next_frame().unwrap().unwrap()).collect();
    let stamps: Vec<u64> = frames.iter().map(|f| f.device_timestamp_ns.expect("the sim's world time is kept")).collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "{stamps:?}");
    assert_eq!(frames[0].intrinsics.fx, Scenario::default_for(ObjectKind::Cable).camera.intrinsics.fx);

    // A recording copied from another: the same frames.
    let out = shapeservo(&["camera", "record", "--source", &format!("replay:{}", first.display()), "-o", copy.to_str().unwrap(), "--frames", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut copied = ReplaySource::open(&copy).unwrap();
    assert_eq!(copied.len(), 2);
    for original in &frames[..2] {
        let again = copied.next_frame().unwrap().unwrap();
        assert_eq!((again.rgb == original.rgb, again.depth_mm == original.depth_mm, again.meta()), (true, true, original.meta()));
    }

    // An existing folder, and a source it does not know, are refused before anything runs.
    let again = shapeservo(&["camera", "record", "--source", "sim", "-o", first.to_str().unwrap(), "--frames", "1"]);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("exists"));
    let bad = shapeservo(&["camera", "record", "--source", "webcam", "-o", dir.join("w").to_str().unwrap()]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("realsense[:SERIAL], sim or replay:DIR"));
    std::fs::remove_dir_all(&dir).ok();
}
