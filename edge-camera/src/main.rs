//! `edge-camera`: the camera edge node. Frames from the in-process sim, the robot edge's
//! sim world, or a recording are extracted, fused with the predictor's predictions,
//! fitted and published as observations, until Ctrl-C.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Parser;
use shapeservo_edge_camera::node::{NodeConfig, NodeCounters, NodeExit, NodeSource, run_node};
use shapeservo_edge_camera::{RecordingSource, RecordingWriter, ReplaySource, SimSource};
use shapeservo_protocol::CameraId;
use shapeservo_protocol::session::ZenohArgs;
use shapeservo_sim::{Camera, ObjectKind, Scenario};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SourceKind {
    /// A simulated world stepped in this process (gripper at rest).
    Sim,
    /// The robot edge's simulated world, rendered from `shapeservo/{cell}/@sim/world`.
    RemoteSim,
    /// A recording made with `RecordingWriter`.
    Replay,
    /// An Intel RealSense (D455) chosen by `--serial` (built with `--features realsense`).
    #[cfg(feature = "realsense")]
    Realsense,
}

/// The camera edge node of shapeservo.
#[derive(Debug, Parser)]
#[command(name = "edge-camera", version)]
struct Args {
    /// Node configuration (JSON; see the crate README). Defaults when absent.
    #[arg(long = "node-config", visible_alias = "camera-config", value_name = "camera.json")]
    node_config: Option<PathBuf>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Camera id in the observation key (overrides the config).
    #[arg(long)]
    camera: Option<CameraId>,
    /// Where frames come from.
    #[arg(long, value_enum, default_value = "sim")]
    source: SourceKind,
    /// Sim scenario (JSON) for `sim` and `remote-sim`; the default cable when absent.
    /// For `remote-sim` it must be the scenario the robot edge runs (camera and object).
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Recording folder for `replay`.
    #[arg(long, value_name = "DIR")]
    replay: Option<PathBuf>,
    /// Play the `replay` folder over and over instead of stopping at its end.
    #[arg(long = "loop", requires = "replay")]
    repeat: bool,
    /// Also write every frame the source gives to this folder, in the replay format
    /// (`--source replay --replay DIR` plays it back): a recording from the lab's camera.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// With --record: stop after this many frames.
    #[arg(long, requires = "record")]
    frames: Option<u64>,
    /// With --record and --frames: only record (no node, no Zenoh session), then exit
    /// (`shapeservo camera record`).
    #[arg(long, requires = "frames")]
    record_only: bool,
    /// Frame rate of `sim` and `replay` (overrides the config).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Serial number of the RealSense for `--source realsense` (`rs-enumerate-devices`).
    #[cfg(feature = "realsense")]
    #[arg(long)]
    serial: Option<String>,
    /// The RealSense's stream mode, depth preset, filters and warm-up, as JSON
    /// (`RealSenseConfig`, `edge-camera/README.md`); --serial overrides its serial.
    #[cfg(feature = "realsense")]
    #[arg(long, value_name = "FILE.json")]
    realsense_config: Option<PathBuf>,
}

fn scenario(path: Option<&PathBuf>) -> anyhow::Result<Scenario> {
    match path {
        None => Ok(Scenario::default_for(ObjectKind::Cable)),
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading scenario {}", path.display()))?;
            Scenario::from_json_str(&text).with_context(|| format!("parsing scenario {}", path.display()))
        }
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    shapeservo_protocol::session::init_logging("info,zenoh=warn");
    let args = Args::parse();

    // The sim sources know their scenario, so without a config file the extraction
    // follows the sim's colours and object; a real camera's config always comes from a file.
    let scenario = match args.source {
        SourceKind::Sim | SourceKind::RemoteSim => Some(scenario(args.scenario.as_ref())?),
        _ => None,
    };
    let mut config = match (&args.node_config, &scenario) {
        (Some(path), _) => NodeConfig::from_file(path).with_context(|| format!("node config {}", path.display()))?,
        (None, Some(scenario)) => NodeConfig::for_sim(scenario),
        (None, None) => NodeConfig::default(),
    };
    if let Some(camera) = &args.camera {
        config.camera = camera.clone();
    }
    if let Some(rate_hz) = args.rate_hz {
        config.rate_hz = rate_hz;
    }
    config.validate().context("node config")?;

    let source = match (args.source, scenario) {
        (SourceKind::Sim, Some(scenario)) => {
            NodeSource::Frames(Box::new(SimSource::new(&scenario, 1.0 / config.rate_hz, None)?))
        }
        (SourceKind::RemoteSim, Some(scenario)) => NodeSource::RemoteSim(Box::new(Camera::new(&scenario)?)),
        (SourceKind::Replay, _) => {
            let dir = args.replay.as_ref().context("--source replay needs --replay DIR")?;
            let replay = ReplaySource::open(dir.clone())?;
            anyhow::ensure!(!replay.is_empty(), "{} holds no recorded frames", dir.display());
            NodeSource::Frames(Box::new(if args.repeat { replay.looping() } else { replay }))
        }
        #[cfg(feature = "realsense")]
        (SourceKind::Realsense, _) => {
            anyhow::ensure!(
                args.node_config.is_some() || args.record_only,
                "--source realsense needs --node-config: the object's colours and the shape to extract are the cell's own"
            );
            let mut config = match &args.realsense_config {
                Some(path) => {
                    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                    shapeservo_edge_camera::RealSenseConfig::from_json_str(&text).with_context(|| path.display().to_string())?
                }
                None => shapeservo_edge_camera::RealSenseConfig::default(),
            };
            if let Some(serial) = &args.serial {
                config.serial = serial.clone();
            }
            anyhow::ensure!(!config.serial.is_empty(), "--source realsense needs --serial (or a serial in --realsense-config)");
            // librealsense's handles cannot move between threads: the device lives on its own.
            let source = shapeservo_edge_camera::ThreadedSource::spawn("realsense", move || {
                shapeservo_edge_camera::realsense::RealSenseSource::open(&config)
            })?;
            NodeSource::Frames(Box::new(source))
        }
        (SourceKind::Sim | SourceKind::RemoteSim, None) => anyhow::bail!("a sim source needs its scenario"),
    };

    let source = match (source, &args.record) {
        (source, None) => source,
        (NodeSource::Frames(frames), Some(dir)) => {
            let writer = RecordingWriter::create(dir.clone()).with_context(|| format!("cannot record to {}", dir.display()))?;
            tracing::info!(dir = %dir.display(), frames = ?args.frames, "recording the source's frames");
            NodeSource::Frames(Box::new(RecordingSource::new(frames, writer, args.frames)))
        }
        (NodeSource::RemoteSim(_), Some(_)) => {
            anyhow::bail!("--record takes the frames of a camera, the in-process sim or a replay; remote-sim renders the robot edge's world and has none to record")
        }
    };

    if args.record_only {
        let NodeSource::Frames(mut frames) = source else {
            anyhow::bail!("--record-only records a camera, the in-process sim or a replay, not remote-sim")
        };
        let (mut recorded, mut failed) = (0u64, 0u64);
        loop {
            match frames.next_frame() {
                Ok(Some(_)) => recorded += 1,
                Ok(None) => break,
                Err(error) => {
                    failed += 1;
                    tracing::warn!(%error, "a frame failed; not recorded");
                    anyhow::ensure!(failed <= 10 + recorded, "the source fails on most frames ({failed} failed, {recorded} recorded): {error}");
                }
            }
        }
        println!("{recorded} frames recorded ({failed} failed)");
        return Ok(());
    }

    let session = args.zenoh.open().await?;
    let counters = Arc::new(NodeCounters::default());
    let shutdown = async {
        if let Err(error) = tokio::signal::ctrl_c().await {
            tracing::error!(%error, "cannot listen for Ctrl-C; stopping");
        }
    };
    let exit = run_node(&session, &args.zenoh.cell, &config, source, counters, shutdown).await?;
    if exit == NodeExit::EndOfStream {
        tracing::info!("source ended");
    }
    if let Err(error) = session.close().await {
        tracing::warn!(%error, "zenoh session did not close cleanly");
    }
    Ok(())
}
