//! `shapeservo robot`: the operator's e-stop and its release over Zenoh, and a UR arm's
//! bring-up, status and freedrive through its Dashboard Server and secondary interface.

use std::time::Duration;

use shapeservo_protocol::{EmergencyStop, Header, MessageKind, NodeId, encode, keys};

use super::open;
use crate::RobotCommand;

/// The UR commands: blocking text I/O with the controller, off the async runtime.
async fn controller(command: RobotCommand) -> anyhow::Result<()> {
    use shapeservo_edge_robot::rtde::dashboard;
    use shapeservo_edge_robot::rtde::urscript::{ProgramSettings, speedl_program};
    let timeout = Duration::from_secs(5);
    let report = tokio::task::spawn_blocking(move || -> anyhow::Result<String> {
        Ok(match command {
            RobotCommand::Bringup { config, host, unlock_protective_stop, timeout_s, ports } => {
                let node = shapeservo_edge_robot::NodeConfig::from_file(&config)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
                let (configured, settings) = ProgramSettings::for_node(&node)
                    .ok_or_else(|| anyhow::anyhow!("{} drives no UR arm (its driver is not ur_rtde)", config.display()))?;
                anyhow::ensure!(timeout_s.is_finite() && timeout_s > 0.0, "--timeout-s must be positive");
                let program = speedl_program(&settings)?;
                let host = host.unwrap_or(configured);
                let poll = Duration::from_millis(200);
                let done = dashboard::bringup(&host, ports.ports(), &program, unlock_protective_stop, Duration::from_secs_f64(timeout_s), poll)?;
                serde_json::to_string_pretty(&done)?
            }
            RobotCommand::Status { host, ports } => {
                let mut d = dashboard::Dashboard::connect(dashboard::resolve(&host, ports.ports().dashboard)?, timeout)?;
                serde_json::to_string_pretty(&d.status()?)?
            }
            RobotCommand::Freedrive { host, seconds, ports } => {
                let program = dashboard::freedrive_program(seconds)?;
                dashboard::send_program(dashboard::resolve(&host, ports.ports().secondary)?, &program, timeout)?;
                format!("freedrive for {seconds} s: move the arm by hand")
            }
            RobotCommand::Stop { .. } | RobotCommand::Release { .. } => {
                anyhow::bail!("the e-stop goes to the robot edge over Zenoh, not to the controller")
            }
        })
    })
    .await??;
    println!("{report}");
    Ok(())
}

pub(crate) async fn robot(command: RobotCommand) -> anyhow::Result<()> {
    let (robot, engage, reason, zenoh) = match command {
        RobotCommand::Stop { robot, reason, zenoh } => (robot, true, reason, zenoh),
        RobotCommand::Release { robot, zenoh } => (robot, false, "operator released stop".into(), zenoh),
        other => return controller(other).await,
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
