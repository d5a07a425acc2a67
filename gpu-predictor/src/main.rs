//! `gpu-predictor`: the SPN service on Zenoh. Loads and verifies a model
//! package, serves predictions for its cells and accepts hot swaps until
//! Ctrl-C or SIGTERM. Every failure is a message and an exit code.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use shapeservo_gpu_predictor::WorkerOptions;
use shapeservo_gpu_predictor::node::{ServiceConfig, ServiceCounters, run_service};
use shapeservo_protocol::session::ZenohArgs;
use shapeservo_protocol::{CellId, NodeId, PredictorId};

#[derive(Debug, Parser)]
#[command(name = "gpu-predictor", version, about = "Shape prediction network service of shapeservo on Zenoh")]
struct Cli {
    /// The model package to serve first (written by training).
    #[arg(long, value_name = "PACKAGE")]
    model: PathBuf,
    /// Cells to serve, comma-separated; `--cell` alone when absent.
    #[arg(long, value_delimiter = ',')]
    cells: Vec<CellId>,
    /// Names the model keys `shapeservo/predictor/{ID}/model/*`.
    #[arg(long, value_name = "ID", default_value = "gpu0")]
    predictor_id: PredictorId,
    /// Node id in headers and liveliness tokens.
    #[arg(long, value_name = "ID", default_value = "gpu-predictor")]
    node_id: NodeId,
    /// Most cells predicted in one batched forward pass.
    #[arg(long, default_value_t = 16)]
    max_batch: usize,
    /// Throw-away inferences before the service declares itself alive.
    #[arg(long, default_value_t = 3)]
    warm_up: usize,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let package = std::fs::read(&cli.model).with_context(|| format!("reading {}", cli.model.display()))?;
    let device = shapeservo_gpu_predictor::default_device();
    if device.is_cuda() {
        tracing::info!(?device, "CUDA available: predicting on the GPU");
    } else {
        tracing::info!("no CUDA device: predicting on the CPU");
    }
    let cells = if cli.cells.is_empty() { vec![cli.zenoh.cell.clone()] } else { cli.cells };
    let config = ServiceConfig {
        cells,
        predictor_id: cli.predictor_id,
        node_id: cli.node_id,
        device,
        worker: WorkerOptions { max_batch: cli.max_batch, warm_up_iterations: cli.warm_up },
    };
    let session = cli.zenoh.open().await.context("opening the Zenoh session")?;
    let counters = Arc::new(ServiceCounters::default());
    let summary = run_service(&session, &package, config, counters, shapeservo_protocol::session::shutdown_signal())
        .await
        .context("running the predictor service")?;
    tracing::info!(?summary, "gpu predictor stopped");
    if let Err(error) = session.close().await {
        tracing::warn!(%error, "closing the Zenoh session");
    }
    Ok(())
}

fn main() -> ExitCode {
    shapeservo_protocol::session::init_logging("info");
    shapeservo_protocol::session::run_to_exit_code("gpu-predictor", run(Cli::parse()))
}
