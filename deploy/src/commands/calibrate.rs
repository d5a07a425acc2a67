//! `shapeservo calibrate hand-eye`: the camera's pose in the base frame, by moving the arm
//! through the governor and asking the camera edge for the marker, or from saved pairs.

use anyhow::Context;
use shapeservo_deploy::calibrate::{HandEyeOptions, from_file, hand_eye};

use crate::CalibrateCommand;
use crate::commands::open;

pub(crate) async fn calibrate(command: CalibrateCommand) -> anyhow::Result<()> {
    let CalibrateCommand::HandEye { out, pairs, save_pairs, half_width_m, grid, frames, speed_mps, pose_timeout_s, robot, camera, sender, zenoh } = command;
    let (fit, pose) = match pairs {
        Some(path) => from_file(&path)?,
        None => {
            let pose_timeout = crate::commands::seconds(pose_timeout_s, "--pose-timeout-s")?;
            let options = HandEyeOptions { half_width_m, grid, frames, speed_mps, pose_timeout, ..HandEyeOptions::default() };
            options.validate()?;
            let session = open(&zenoh).await?;
            eprintln!(
                "moving the arm to {} poses within ±{} mm of where it stands, at most {} mm/s per axis",
                grid.pow(3),
                1e3 * half_width_m,
                1e3 * speed_mps
            );
            let measured = hand_eye(&session, &zenoh.cell, &robot, &camera, &sender, options).await;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            let (pairs, fit, pose) = measured?;
            if let Some(path) = save_pairs {
                std::fs::write(&path, serde_json::to_string_pretty(&pairs)? + "\n").with_context(|| format!("cannot write {}", path.display()))?;
                println!("pairs written to {}", path.display());
            }
            (fit, pose)
        }
    };
    for (i, r) in fit.residuals_m.iter().enumerate() {
        println!("pose {i}: residual {:.2} mm", 1e3 * r);
    }
    println!("rms residual {:.2} mm over {} poses", 1e3 * fit.rms_m, fit.residuals_m.len());
    std::fs::write(&out, serde_json::to_string_pretty(&pose)? + "\n").with_context(|| format!("cannot write {}", out.display()))?;
    println!("camera pose written to {}", out.display());
    Ok(())
}
