//! `shapeservo target`: send, show and clear the planner's target.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{NodeId, keys};

use super::{open, seconds};
use crate::TargetCommand;

pub(crate) async fn target(command: TargetCommand) -> anyhow::Result<()> {
    use shapeservo_deploy::target::{TargetFile, capture, demonstrate, publish, send_and_wait};
    let wait_s = match &command {
        TargetCommand::Set { wait, .. } => *wait,
        _ => None,
    };
    let (file, send, zenoh) = match command {
        TargetCommand::Demonstrate { scenario, offset_m, tolerance, output } => {
            let text = std::fs::read_to_string(&scenario).with_context(|| format!("cannot read {}", scenario.display()))?;
            let sim: shapeservo_sim::Scenario =
                serde_json::from_str(&text).with_context(|| format!("{} is not a sim scenario", scenario.display()))?;
            let [x, y, z] = offset_m[..] else { anyhow::bail!("--offset-m takes X,Y,Z") };
            let file = demonstrate(&sim, [x, y, z], shapeservo_protocol::limits::CONTROL_PERIOD_S, tolerance)?;
            std::fs::write(&output, serde_json::to_string_pretty(&file)?).with_context(|| format!("cannot write {}", output.display()))?;
            println!("target of {} features demonstrated {x:+.3} {y:+.3} {z:+.3} m away, saved to {}", file.features.len(), output.display());
            return Ok(());
        }
        TargetCommand::Capture { camera, tolerance, save, no_send, timeout_s, zenoh } => {
            let session = open(&zenoh).await?;
            let captured = capture(&session, &zenoh.cell, &camera, tolerance, seconds(timeout_s, "--timeout-s")?).await;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            let file = captured?;
            if let Some(path) = save {
                std::fs::write(&path, serde_json::to_string_pretty(&file)?)
                    .with_context(|| format!("cannot write {}", path.display()))?;
                println!("target saved to {}", path.display());
            }
            (file, !no_send, zenoh)
        }
        TargetCommand::Set { from_current: true, camera, tolerance, zenoh, .. } => {
            let session = open(&zenoh).await?;
            let captured = capture(&session, &zenoh.cell, &camera, tolerance, Duration::from_secs(10)).await;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            (captured?, true, zenoh)
        }
        TargetCommand::Set { file: Some(file), zenoh, .. } => {
            let text = std::fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?;
            let parsed: TargetFile = serde_json::from_str(&text).with_context(|| format!("{} is not a target file", file.display()))?;
            (parsed, true, zenoh)
        }
        TargetCommand::Set { file: None, points, spec, table3, tolerance, zenoh, .. } => {
            use shapeservo_deploy::fit;
            let path = points.context("give a target file or --points")?;
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            let points = fit::parse_points(&text).with_context(|| format!("in {}", path.display()))?;
            let spec = match (spec, table3) {
                (Some(spec), _) => {
                    let text = std::fs::read_to_string(&spec).with_context(|| format!("cannot read {}", spec.display()))?;
                    fit::parse_spec(&text).with_context(|| format!("in {}", spec.display()))?
                }
                (None, Some(kind)) => fit::table3(&kind)?,
                (None, None) => anyhow::bail!("--points needs --spec SPEC.json or --table3 KIND"),
            };
            (TargetFile::from_points(&spec, &points, tolerance)?, true, zenoh)
        }
    };
    let message = file.to_message(0, &NodeId::new("operator-cli")?)?;
    println!(
        "target: {} features (spec {:#x}), {} points, tolerance {}",
        file.features.len(),
        file.feature_spec.hash,
        file.points.len(),
        file.tolerance.map_or("the planner's".to_owned(), |t| format!("{t:.3e}"))
    );
    if let Some(wait_s) = wait_s {
        let timeout = seconds(wait_s, "--wait")?;
        let session = open(&zenoh).await?;
        let outcome = send_and_wait(&session, &zenoh.cell, &message, Duration::from_secs(1), timeout).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let outcome = outcome?;
        println!(
            "taken after {:.1} s, converged after {:.1} s, error {}",
            outcome.taken_after.as_secs_f64(),
            outcome.converged_after.as_secs_f64(),
            outcome.error.map_or("unknown".to_owned(), |e| format!("{e:.3e}"))
        );
    } else if send {
        let session = open(&zenoh).await?;
        let sent = publish(&session, &zenoh.cell, &message).await;
        // Give the put time to leave before the session closes.
        tokio::time::sleep(Duration::from_millis(300)).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        sent?;
        println!("sent to {}", keys::target(&zenoh.cell)?);
    }
    Ok(())
}
