//! `edge-robot`: the robot edge node. Reads its configuration, builds the
//! driver (kinematic, sim world or UR over RTDE), joins Zenoh and runs until
//! Ctrl-C or SIGTERM. Every failure is a message and an exit code, never a
//! panic; the robot is stopped on the way out.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use shapeservo_edge_robot::{NodeConfig, NodeDriver, run_node};
use shapeservo_protocol::session::ZenohArgs;
use shapeservo_protocol::{NodeId, RobotId};

#[derive(Debug, Parser)]
#[command(name = "edge-robot", version, about = "Robot edge node of shapeservo: safety governor and robot driver on Zenoh")]
struct Cli {
    /// The node's configuration (JSON): ids, rate, access control, safety limits, driver.
    /// (`--config` is the Zenoh configuration, shared with every node.)
    #[arg(long, value_name = "FILE.json", env = "SHAPESERVO_NODE_CONFIG")]
    node_config: PathBuf,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Robot id in keys; overrides the file's `robot`.
    #[arg(long, value_name = "ID")]
    robot: Option<RobotId>,
    /// Node id in headers and the liveliness token; overrides the file's `node_id`.
    #[arg(long, value_name = "ID")]
    node_id: Option<NodeId>,
    /// Scenario file for the sim driver; overrides the file's `driver.scenario_file`.
    #[arg(long, value_name = "FILE.json")]
    scenario: Option<PathBuf>,
    /// Start even on a Zenoh configuration that anyone on the network can reach (a peer
    /// or router listening beyond loopback, or scouting, without logins or mutual TLS).
    /// Anyone there could then command the arm: for an isolated bench only.
    #[arg(long)]
    insecure: bool,
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let zenoh_config = cli.zenoh.zenoh_config().context("the Zenoh configuration")?;
    match (shapeservo_protocol::session::open_to_the_network(&zenoh_config)?, cli.insecure) {
        (None, _) => {}
        (Some(why), false) => anyhow::bail!(
            "refusing to start on {why}: anyone on the network could find this node and command the arm. \
             Make it a client of the cell's router (--mode client -e tcp/ROUTER:7447), listen on loopback \
             only, or use the router's logins or TLS (deploy/README.md, \"Security\"); --insecure starts it anyway"
        ),
        (Some(why), true) => tracing::error!(
            "INSECURE: started with --insecure on {why}; anyone on the network can find this node and command the arm"
        ),
    }
    let mut config = NodeConfig::from_file(&cli.node_config)
        .with_context(|| format!("node config {}", cli.node_config.display()))?;
    if let Some(robot) = cli.robot {
        config.robot = robot;
    }
    if let Some(node_id) = cli.node_id {
        config.node_id = node_id;
    }

    // Connecting to a UR is a blocking handshake bounded by its timeouts.
    let driver_config = config.driver.clone();
    let scenario = cli.scenario.clone();
    let driver = tokio::task::spawn_blocking(move || NodeDriver::build(&driver_config, scenario.as_deref()))
        .await
        .context("building the driver")?
        .context("building the driver")?;
    tracing::info!(driver = driver_kind(&driver), "driver ready");

    let session = zenoh::open(zenoh_config).await.map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))?;
    let result = run_node(&session, &cli.zenoh.cell, &config, driver, shapeservo_protocol::session::shutdown_signal()).await;
    if let Err(error) = session.close().await {
        tracing::warn!(%error, "closing the Zenoh session");
    }
    let exit = result.context("robot edge node")?;
    tracing::info!(
        ticks = exit.ticks,
        accepted = exit.counters.accepted,
        rejected = exit.counters.rejected(),
        unauthorised = exit.counters.unauthorised,
        watchdog_trips = exit.counters.watchdog_trips,
        driver_faults = exit.counters.driver_faults,
        queue_overflows = exit.queue_overflows,
        "robot edge node stopped"
    );
    Ok(())
}

fn driver_kind(driver: &NodeDriver) -> &'static str {
    match driver {
        NodeDriver::Kinematic(_) => "kinematic",
        NodeDriver::Sim(_) => "sim",
        NodeDriver::UrRtde(_) => "ur_rtde",
    }
}

#[tokio::main]
async fn main() -> ExitCode {
    shapeservo_protocol::session::init_logging("info");
    let cli = Cli::parse();
    match run(cli).await {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            tracing::error!("{error:#}");
            ExitCode::FAILURE
        }
    }
}
