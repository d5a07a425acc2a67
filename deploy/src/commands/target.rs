//! `shapeservo target`: send, show and clear the planner's target.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{NodeId, keys};

use super::{open, seconds};
use crate::TargetCommand;

pub(crate) async fn target(command: TargetCommand) -> anyhow::Result<()> {
    use shapeservo_deploy::target::{TargetFile, capture, publish};
    let (file, send, zenoh) = match command {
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
    if send {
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
