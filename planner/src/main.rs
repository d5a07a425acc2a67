//! `planner`: the robot-side planner node. Reads its configuration, joins
//! Zenoh and runs the control loop until Ctrl-C or SIGTERM. Every failure is
//! a message and an exit code, never a panic.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use shapeservo_planner::node::{EpochClock, NodeConfig, RunLog, run_node};
use shapeservo_protocol::NodeId;
use shapeservo_protocol::session::ZenohArgs;

#[derive(Debug, Parser)]
#[command(
    name = "planner",
    version,
    about = "Robot-side planner of shapeservo: RTM Jacobian estimation and MPC on Zenoh"
)]
struct Cli {
    /// The planner's configuration (JSON): control core, feature spec, Ĵ_0.
    /// Defaults apply when absent, which need `planner.exploration` or
    /// `initial_jacobian` set, so in practice a file is needed.
    /// (`--config` is the Zenoh configuration, shared with every node.)
    #[arg(long, value_name = "FILE.json", env = "SHAPESERVO_PLANNER_CONFIG")]
    planner_config: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Write one JSON line per tick to this file.
    #[arg(long, value_name = "FILE.jsonl")]
    run_log: Option<PathBuf>,
    /// Node id in headers and the liveliness token.
    #[arg(long, value_name = "ID", default_value = "planner")]
    node_id: NodeId,
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let config = match &cli.planner_config {
        Some(path) => NodeConfig::from_file(path)?,
        None => {
            let config = NodeConfig::default();
            config.validate().context("default planner configuration")?;
            config
        }
    };
    let run_log = cli
        .run_log
        .as_deref()
        .map(|path| RunLog::create(path, config.run_log_flush_every))
        .transpose()?;
    let session = cli.zenoh.open().await.context("opening the Zenoh session")?;
    let summary = run_node(
        &session,
        &cli.zenoh.cell,
        &cli.node_id,
        config,
        EpochClock::new(),
        run_log,
        shapeservo_protocol::session::shutdown_signal(),
    )
    .await?;
    tracing::info!(?summary, "planner stopped");
    if let Err(error) = session.close().await {
        tracing::warn!(%error, "closing the Zenoh session");
    }
    Ok(())
}

fn main() -> ExitCode {
    shapeservo_protocol::session::init_logging("info");
    shapeservo_protocol::session::run_to_exit_code("planner", run(Cli::parse()))
}
