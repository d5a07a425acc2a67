//! `shapeservo model`: ask the predictor to load, roll back or list models.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{NodeId, PredictorId};

use super::open;
use crate::ModelCommand;

pub(crate) async fn model(command: ModelCommand, predictor: &PredictorId, sender: &NodeId, timeout: Duration) -> anyhow::Result<()> {
    use shapeservo_protocol::ModelAction;
    let (action, zenoh) = match command {
        ModelCommand::Push { package, zenoh } => {
            let bytes = std::fs::read(&package).with_context(|| format!("cannot read {}", package.display()))?;
            (ModelAction::Push { package: bytes }, zenoh)
        }
        ModelCommand::Load { path, zenoh } => (ModelAction::Load { path }, zenoh),
        ModelCommand::List { zenoh } => (ModelAction::List, zenoh),
        ModelCommand::Rollback { zenoh } => (ModelAction::Rollback, zenoh),
    };
    let session = open(&zenoh).await?;
    let reply = shapeservo_deploy::model::request(&session, predictor, sender, action, timeout).await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let reply = reply?;
    print!("{}", shapeservo_deploy::model::describe(&reply));
    anyhow::ensure!(reply.ok, "the predictor refused the request");
    Ok(())
}
