//! The predictor's load test: one service serving many simulated cells over Zenoh on
//! loopback. `cargo run --release -p shapeservo-gpu-predictor --example load -- 16 30 120`
//! (cells, rate in Hz, seconds) prints the report as JSON.

use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use shapeservo_gpu_predictor::load::{LoadConfig, run};
use shapeservo_protocol::CellId;
use shapeservo_protocol::session::{Mode, ZenohArgs};

fn arg<T: std::str::FromStr>(i: usize, default: T) -> anyhow::Result<T> {
    match std::env::args().nth(i) {
        Some(a) => a.parse().ok().with_context(|| format!("argument {i} ({a:?}) is not a number")),
        None => Ok(default),
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let config = LoadConfig {
        cells: arg(1, 16)?,
        rate_hz: arg(2, 30.0)?,
        duration: Duration::from_secs_f64(arg(3, 120.0)?),
        n_points: 64,
        device: shapeservo_gpu_predictor::default_device(),
        max_batch: 16,
    };
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cell = CellId::new("load")?;
    let service = ZenohArgs::loopback(cell.clone(), Mode::Peer, vec![endpoint.clone()], vec![]).open().await?;
    let driver = ZenohArgs::loopback(cell, Mode::Peer, vec![], vec![endpoint]).open().await?;
    eprintln!(
        "{} cells at {} Hz for {:?} on {:?}, N = {}",
        config.cells, config.rate_hz, config.duration, config.device, config.n_points
    );
    let report = run(Arc::new(service), driver, &config).await?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
