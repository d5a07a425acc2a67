//! `shapeservo-viz`, run as `shapeservo viz`: a cell's live keys, or an MCAP recording,
//! drawn in the rerun viewer or saved to an .rrd file.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use shapeservo_protocol::session::ZenohArgs;
use shapeservo_viz::{LiveView, Output, ViewOptions};

/// Show a cell in the rerun viewer: observed points (coloured by seen, predicted or held),
/// the fit, the prediction, the target, the sim's true object, gripper and occluder, and
/// the error, Q3, r and u plots. Live from the cell's keys, or from a recording (--from).
/// Streams to a viewer (spawned, or --viewer) or saves an .rrd file.
#[derive(Debug, Parser)]
#[command(name = "shapeservo viz", version)]
struct Cli {
    /// Draw this MCAP recording (`shapeservo record --cell ...`), every message in it,
    /// instead of the live keys.
    #[arg(long, value_name = "FILE.mcap")]
    from: Option<PathBuf>,
    /// Save the view to this .rrd file (`rerun FILE.rrd` opens it later).
    #[arg(long, value_name = "FILE.rrd", conflicts_with = "viewer")]
    save: Option<PathBuf>,
    /// Stream to a viewer that is already running, at its gRPC proxy URL. Without
    /// --save or --viewer, the `rerun` viewer on PATH is started.
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
    viewer: Option<String>,
    /// The sim scenario the robot edge runs (JSON): its camera pose puts the sim world
    /// into the camera frame. The default scenario of the world's object when absent.
    #[arg(long, value_name = "SCENARIO.json")]
    scenario: Option<PathBuf>,
    /// The camera's pose in the robot base frame (`shapeservo calibrate hand-eye -o
    /// POSE.json`): the base frame's axes and the TCP are drawn with it, and base-frame
    /// observations put into the camera frame. Without it, the sim scenario's camera.
    #[arg(long, value_name = "POSE.json")]
    camera_pose: Option<PathBuf>,
    /// The camera's feature spec (JSON), for the fit. Without it, --shape's Table 3 spec,
    /// or the sim object's.
    #[arg(long, value_name = "SPEC.json", conflicts_with = "shape")]
    spec: Option<PathBuf>,
    /// centerline, contour, surface or rigid: fit with its Table 3 spec.
    #[arg(long, value_name = "KIND")]
    shape: Option<String>,
    /// Stop after this many seconds (live only; Ctrl-C stops too).
    #[arg(long)]
    duration_s: Option<f64>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn read(path: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    let duration = cli
        .duration_s
        .map(|s| Duration::try_from_secs_f64(s).with_context(|| format!("--duration-s must be a non-negative number of seconds, got {s}")))
        .transpose()?;
    let scenario = match &cli.scenario {
        Some(path) => Some(shapeservo_sim::Scenario::from_json_str(&read(path)?).with_context(|| format!("parsing {}", path.display()))?),
        None => None,
    };
    let spec = match &cli.spec {
        Some(path) => Some(shapeservo_deploy::fit::parse_spec(&read(path)?).with_context(|| format!("in {}", path.display()))?),
        None => None,
    };
    let shape = cli.shape.as_deref().map(shapeservo_deploy::fit::table3).transpose()?.map(|s| s.kind());
    let output = match (cli.save, cli.viewer) {
        (Some(path), _) => Output::Save(path),
        (None, Some(url)) => Output::Connect(url),
        (None, None) => Output::Spawn,
    };
    let zenoh = &cli.zenoh;
    let rec = shapeservo_viz::open(zenoh.cell.as_str(), &output).with_context(|| format!("cannot open the view ({output:?})"))?;
    let camera_from_base = shapeservo_deploy::record::camera_pose(cli.camera_pose.as_deref(), None)?.map(|p| p.camera_from_base());
    let mut view = LiveView::new(rec, ViewOptions { scenario, spec, shape, camera_from_base })?;
    let offered = match &cli.from {
        Some(path) => {
            let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let messages = shapeservo_deploy::record::read_recording(&bytes)?;
            shapeservo_viz::draw_all(&mut view, messages.iter().map(|m| (m.key.as_str(), m.payload.as_slice())))
        }
        None => {
            let session = zenoh.open().await?;
            let keys = shapeservo_deploy::record::record_keys(Some(&zenoh.cell))?;
            eprintln!("drawing cell {} (Ctrl-C stops)", zenoh.cell);
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let arrived = shapeservo_viz::follow(&session, &keys, &mut view, duration, stop).await?;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            arrived
        }
    };
    view.recording().flush_blocking().context("flushing the view")?;
    let c = view.counts();
    println!(
        "{offered} messages: {} drawn, {} with nothing to draw, {} undecodable, {} fits failed",
        c.logged, c.ignored, c.undecodable, c.fit_failures
    );
    Ok(())
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    shapeservo_protocol::session::init_logging("info,zenoh=warn");
    match run(Cli::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn takes_a_recording_and_an_rrd_file() {
        let cli = Cli::try_parse_from(["shapeservo viz", "--from", "run.mcap", "--save", "run.rrd", "--shape", "contour"]).unwrap();
        assert_eq!((cli.from.unwrap(), cli.save.unwrap()), ("run.mcap".into(), "run.rrd".into()));
        assert_eq!((cli.viewer, cli.shape.as_deref()), (None, Some("contour")));
        let cli = Cli::try_parse_from(["shapeservo viz", "--viewer"]).unwrap();
        assert_eq!(cli.viewer.as_deref(), Some("rerun+http://127.0.0.1:9876/proxy"));
        assert!(Cli::try_parse_from(["shapeservo viz", "--save", "a.rrd", "--viewer"]).is_err(), "one output");
    }
}
