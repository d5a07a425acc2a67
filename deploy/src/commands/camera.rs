//! `shapeservo camera tune`: a colour threshold proposed from a box drawn on a recorded
//! frame, with its mask written out to be checked by eye.

use anyhow::Context;
use shapeservo_edge_camera::mask::Roi;
use shapeservo_edge_camera::{ReplaySource, tune};

use crate::CameraCommand;

/// Parses "X,Y,W,H" into the inclusive box it covers.
fn region(text: &str) -> anyhow::Result<Roi> {
    let parts: Vec<usize> = text
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--region {text}: expected four whole numbers X,Y,W,H"))?;
    let [x, y, w, h] = parts[..] else {
        anyhow::bail!("--region {text}: expected four numbers X,Y,W,H, got {}", parts.len());
    };
    anyhow::ensure!(w > 0 && h > 0, "--region {text}: the width and height must be positive");
    Ok(Roi { x0: x, y0: y, x1: x + w - 1, y1: y + h - 1 })
}

/// `camera record`'s arguments for `edge-camera`.
fn record_args(source: &str, out: &std::path::Path, frames: u64, realsense_config: Option<&std::path::Path>) -> anyhow::Result<Vec<std::ffi::OsString>> {
    anyhow::ensure!(frames > 0, "--frames must be at least 1");
    anyhow::ensure!(!out.exists(), "{} exists: record into a new folder", out.display());
    let mut args: Vec<std::ffi::OsString> = Vec::new();
    let (kind, rest) = source.split_once(':').map_or((source, None), |(k, r)| (k, Some(r)));
    match (kind, rest) {
        ("realsense", serial) => {
            args.extend(["--source".into(), "realsense".into()]);
            if let Some(serial) = serial.filter(|s| !s.is_empty()) {
                args.extend(["--serial".into(), serial.into()]);
            }
            if let Some(path) = realsense_config {
                args.extend(["--realsense-config".into(), path.as_os_str().to_owned()]);
            }
        }
        ("sim", None) => args.extend(["--source".into(), "sim".into()]),
        ("replay", Some(dir)) if !dir.is_empty() => args.extend(["--source".into(), "replay".into(), "--replay".into(), dir.into()]),
        _ => anyhow::bail!("--source {source}: expected realsense[:SERIAL], sim or replay:DIR"),
    }
    anyhow::ensure!(realsense_config.is_none() || kind == "realsense", "--realsense-config is for a RealSense source");
    args.extend(["--record".into(), out.as_os_str().to_owned(), "--frames".into(), frames.to_string().into(), "--record-only".into()]);
    Ok(args)
}

pub(crate) fn camera(command: CameraCommand) -> anyhow::Result<()> {
    match command {
        CameraCommand::Record { source, out, frames, realsense_config } => {
            let args = record_args(&source, &out, frames, realsense_config.as_deref())?;
            crate::commands::beside::run_beside("edge-camera", "shapeservo-edge-camera", &args)?;
            let recorded = ReplaySource::open(&out).with_context(|| format!("reading back {}", out.display()))?;
            println!("{}: {} frames", out.display(), recorded.len());
            Ok(())
        }
        CameraCommand::Tune { replay, frame, region, masks } => tune(&replay, frame, &region, masks.as_deref()),
    }
}

fn tune(replay: &std::path::Path, frame: usize, text: &str, masks: Option<&std::path::Path>) -> anyhow::Result<()> {
    let roi = region(text)?;
    let source = ReplaySource::open(replay).with_context(|| format!("opening {}", replay.display()))?;
    let picked = source
        .frame_at(frame)
        .with_context(|| format!("{} holds {} frames, so there is no frame {frame}", replay.display(), source.len()))?
        .with_context(|| format!("frame {frame} of {}", replay.display()))?;
    let proposal = tune::propose(&picked, roi)?;
    let mut report = serde_json::json!({
        "hsv": proposal.hsv,
        "region_coverage": (proposal.region_coverage() * 1e3).round() / 1e3,
        "matched_in_region": proposal.matched_in_region,
        "region_pixels_with_depth": proposal.region_pixels,
        "matched_outside_region": proposal.matched_outside,
        "outside_pixels": proposal.outside_pixels,
    });
    if let Some(dir) = masks {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let (mask, overlay) = tune::mask_images(&picked, &proposal.hsv, Some(roi));
        let (mask_path, overlay_path) = (dir.join("mask.png"), dir.join("overlay.png"));
        mask.save(&mask_path).with_context(|| format!("writing {}", mask_path.display()))?;
        overlay.save(&overlay_path).with_context(|| format!("writing {}", overlay_path.display()))?;
        report["mask"] = serde_json::json!(mask_path.display().to_string());
        report["overlay"] = serde_json::json!(overlay_path.display().to_string());
    }
    println!("{}", serde_json::to_string_pretty(&report)?);
    if proposal.matched_outside > proposal.matched_in_region / 10 {
        eprintln!(
            "the range also takes {} pixels outside the box ({} inside): look at the overlay, and draw the box \
             tighter or over another frame",
            proposal.matched_outside, proposal.matched_in_region
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_is_four_numbers_with_a_positive_size() {
        assert_eq!(region("10, 20,5,4").unwrap(), Roi { x0: 10, y0: 20, x1: 14, y1: 23 });
        assert!(region("1,2,3").unwrap_err().to_string().contains("got 3"));
        assert!(region("1,2,0,4").is_err());
        assert!(region("a,2,3,4").is_err());
    }
}
