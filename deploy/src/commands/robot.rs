//! `shapeservo robot`: the operator's e-stop and its release.

use std::time::Duration;

use shapeservo_protocol::{EmergencyStop, Header, MessageKind, NodeId, encode, keys};

use super::open;
use crate::RobotCommand;

pub(crate) async fn robot(command: RobotCommand) -> anyhow::Result<()> {
    let (robot, engage, reason, zenoh) = match command {
        RobotCommand::Stop { robot, reason, zenoh } => (robot, true, reason, zenoh),
        RobotCommand::Release { robot, zenoh } => (robot, false, "operator released stop".into(), zenoh),
    };
    let session = open(&zenoh).await?;
    let msg = EmergencyStop {
        header: Header::new(MessageKind::EmergencyStop, 0, NodeId::new("operator-cli")?),
        engage,
        reason,
    };
    let key = keys::estop(&zenoh.cell, &robot)?;
    session
        .put(&key, encode(&msg)?)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))?;
    // Give the put time to leave before the session closes.
    tokio::time::sleep(Duration::from_millis(300)).await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    println!("{} sent to {key}", if engage { "emergency stop" } else { "release" });
    Ok(())
}
