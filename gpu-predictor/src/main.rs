//! `gpu-predictor`: the SPN service on Zenoh. Loads and verifies a model
//! package, serves predictions for its cells and accepts hot swaps until
//! Ctrl-C or SIGTERM. Every failure is a message and an exit code.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use shapeservo_gpu_predictor::{CanaryLimit, WorkerOptions};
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
    /// A pushed package's mean error on the service's canary set may be at most this
    /// multiple of the serving model's error there.
    #[arg(long, value_name = "FACTOR", default_value_t = shapeservo_gpu_predictor::CANARY_ERROR_FACTOR, conflicts_with = "canary_max_error_m")]
    canary_factor: f64,
    /// Instead of --canary-factor: a fixed bound on a pushed package's mean error on the
    /// canary set, m.
    #[arg(long, value_name = "METRES")]
    canary_max_error_m: Option<f64>,
    /// More canary transitions (a JSON list of samples: `input` {c_k, r_k, u_k} and
    /// `c_next`), beside the canary of the --model package.
    #[arg(long, value_name = "FILE.json")]
    canary_set: Option<PathBuf>,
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
        worker: WorkerOptions {
            max_batch: cli.max_batch,
            warm_up_iterations: cli.warm_up,
            canary_limit: match cli.canary_max_error_m {
                Some(bound) => CanaryLimit::Fixed(bound),
                None => CanaryLimit::RelativeToActive(cli.canary_factor),
            },
            canary_samples: match &cli.canary_set {
                Some(path) => {
                    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                    serde_json::from_str(&text).with_context(|| format!("canary set {}", path.display()))?
                }
                None => Vec::new(),
            },
        },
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
