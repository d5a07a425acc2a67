//! `shapeservo robot`: the operator's e-stop and its release over Zenoh, and a UR arm's
//! bring-up, status and freedrive through its Dashboard Server and secondary interface,
//! and the workspace box taught by hand over RTDE.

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
            RobotCommand::TeachWorkspace { config, host, rtde_port, seconds, margin_m, min_span_m, no_freedrive, write, ports } => {
                anyhow::ensure!(seconds.is_finite() && seconds > 0.0, "--seconds must be positive");
                let node = shapeservo_edge_robot::NodeConfig::from_file(&config)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", config.display()))?;
                let shapeservo_edge_robot::DriverConfig::UrRtde(mut rtde) = node.driver else {
                    anyhow::bail!("{} drives no UR arm (its driver is not ur_rtde)", config.display());
                };
                rtde.host = host.unwrap_or(rtde.host);
                rtde.port = rtde_port.unwrap_or(rtde.port);
                if !no_freedrive {
                    let program = dashboard::freedrive_program(seconds)?;
                    dashboard::send_program(dashboard::resolve(&rtde.host, ports.ports().secondary)?, &program, timeout)?;
                }
                teach_workspace(&rtde, seconds, margin_m, min_span_m, write.then_some(config.as_path()))?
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

/// Records the arm's extent until Enter is pressed or `seconds` pass, and reports the
/// box (written into `write_into` when given) as JSON.
fn teach_workspace(
    rtde: &shapeservo_edge_robot::RtdeConfig,
    seconds: f64,
    margin_m: f64,
    min_span_m: f64,
    write_into: Option<&std::path::Path>,
) -> anyhow::Result<String> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::time::Instant;
    let entered = Arc::new(AtomicBool::new(false));
    {
        // A line on stdin ends the teaching; a closed stdin (a service) leaves it to the time.
        let entered = Arc::clone(&entered);
        std::thread::spawn(move || {
            let mut line = String::new();
            if matches!(std::io::stdin().read_line(&mut line), Ok(n) if n > 0) {
                entered.store(true, Ordering::SeqCst);
            }
        });
    }
    eprintln!(
        "move the arm by hand to the workspace's extremes on every axis, then press Enter \
         (at most {seconds} s); the box is the extent reached, less {:.1} mm on each side",
        1e3 * margin_m
    );
    let started = Instant::now();
    let mut shown = started;
    let extent = shapeservo_edge_robot::rtde::teach::record_extent(rtde, |extent| {
        if shown.elapsed() >= Duration::from_secs(1) && extent.samples > 0 {
            shown = Instant::now();
            let span = extent.span_m().map(|s| (1e3 * s).round());
            eprintln!("{} positions, span x {} mm, y {} mm, z {} mm", extent.samples, span[0], span[1], span[2]);
        }
        !entered.load(Ordering::SeqCst) && started.elapsed().as_secs_f64() < seconds
    })?;
    let workspace = extent.to_box(margin_m, min_span_m)?;
    let mut report = serde_json::json!({
        "workspace": shapeservo_deploy::workspace::rounded_inwards(&workspace),
        "positions": extent.samples,
        "extent": extent,
    });
    if let Some(path) = write_into {
        let (_, replaced) = shapeservo_deploy::workspace::write_into_node_config(path, &workspace)?;
        report["written_to"] = serde_json::json!(path.display().to_string());
        report["replaced"] = serde_json::json!(replaced);
    }
    eprintln!("start the speedl program again with `shapeservo robot bringup` before the robot edge");
    Ok(serde_json::to_string_pretty(&report)?)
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
