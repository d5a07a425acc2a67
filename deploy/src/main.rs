//! `shapeservo`: the user's front door to the system.


use anyhow::Context;
use clap::{Parser, Subcommand};
use shapeservo_protocol::session::{Mode, ZenohArgs};
use shapeservo_protocol::{CameraId, NodeId, PredictorId, RobotId};

mod commands;

use commands::beside::run_beside;
use commands::demo::{demo, demo_predictor, distributed_demo};
use commands::fit::fit;
use commands::model::model;
use commands::calibrate::calibrate;
use commands::camera::camera;
use commands::robot::robot;
use commands::target::target;
use commands::topic::topic;
use commands::train::train;
use commands::{open, open_within, seconds};

#[derive(Debug, Parser)]
#[command(name = "shapeservo", version, about = "Shape servoing of deformable objects over Zenoh")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the demo: the sim cable servoed to a target through a scripted occlusion, with
    /// the robot edge, camera edge and planner talking over Zenoh on loopback.
    Demo {
        /// Where the run log, summary and plot go.
        #[arg(long, default_value = "runs/demo")]
        out: std::path::PathBuf,
        /// Give up after this many planner ticks.
        #[arg(long, default_value_t = 600)]
        max_ticks: u64,
        /// Control rate of the robot edge and the planner, Hz.
        #[arg(long, default_value_t = 1.0 / shapeservo_protocol::limits::CONTROL_PERIOD_S)]
        rate_hz: f64,
        /// One loop in one thread, no Zenoh: the camera pipeline and the planner's core
        /// called directly (the quickest check that the pieces fit). Runs at the paper's 10 Hz.
        #[arg(long, conflicts_with_all = ["rate_hz", "model", "no_predictor"])]
        in_process: bool,
        /// The SPN package the predictor serves. Without it the demo uses
        /// runs/models/demo-cable.spn, trained on first use and kept in runs/models/cache.
        #[arg(long, value_name = "FILE.spn")]
        model: Option<std::path::PathBuf>,
        /// No predictor: hidden points are held and the planner dead-reckons.
        #[arg(long)]
        no_predictor: bool,
    },
    /// Run a Zenoh router for a multi-machine setup.
    Router {
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Look at live keys: list, echo, hz.
    Topic {
        #[command(subcommand)]
        command: TopicCommand,
    },
    /// Fit a shape: features, reconstruction and fitting error as JSON.
    ///
    /// Reads the points from stdin as `[[x, y, z], ...]`. Curves are resampled to the
    /// spec's N points first.
    Fit {
        /// A feature spec (JSON). Without it, --table3 picks the paper's defaults.
        #[arg(long, value_name = "SPEC.json", conflicts_with = "table3")]
        spec: Option<std::path::PathBuf>,
        /// Use the Table 3 defaults for centerline, contour, surface or rigid.
        #[arg(long, value_name = "KIND")]
        table3: Option<String>,
        /// Print the spec (as a starting point for a spec file) instead of fitting.
        #[arg(long)]
        print_spec: bool,
    },
    /// Robot safety commands.
    Robot {
        #[command(subcommand)]
        command: RobotCommand,
    },
    /// Camera set-up tools.
    Camera {
        #[command(subcommand)]
        command: CameraCommand,
    },
    /// Train the shape prediction network on babbling data (runs `shapeservo-train`,
    /// installed beside this command; `shapeservo train --help` shows its options).
    /// `--data` may also name a cell's recording (`shapeservo record`, .mcap): its
    /// transitions are extracted first, from the camera and robot chosen by `--camera`
    /// and `--robot` where it holds several.
    #[command(disable_help_flag = true)]
    Train {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Run the paper's experiments on the simulated world: scenario files, or `--all` for
    /// every experiment and the report (runs `shapeservo-experiment`, installed beside this
    /// command; `shapeservo experiment --help` shows its options).
    #[command(disable_help_flag = true)]
    Experiment {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Record every message of a cell (--cell, or every cell) to an MCAP file, until Ctrl-C or
    /// --duration-s. It opens in Foxglove; `shapeservo replay` plays it back.
    Record {
        /// Where the recording goes (.mcap).
        #[arg(short, long)]
        out: std::path::PathBuf,
        /// Every cell's keys (shapeservo/**), not only --cell's.
        #[arg(long)]
        all_cells: bool,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
        /// Leave out the decoded JSON channels and the Foxglove views (the wire channels
        /// are always written).
        #[arg(long)]
        no_json: bool,
        #[command(flatten)]
        pose: CameraPoseArgs,
        /// Write a rosbag2-compatible file instead: profile ros2, ROS 2 messages in CDR
        /// (the topics of `shapeservo ros2-bridge`). Replay cannot play such a file back.
        #[arg(long, conflicts_with_all = ["no_json", "camera_pose", "sim_scenario"])]
        ros2: bool,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Explore with the arm, through the robot edge's governor, and record the cell to
    /// an MCAP file for `shapeservo train --data`: on every robot state the next velocity
    /// of the sim's babbling walk (each axis within --speed-mps, kept inside a box of
    /// --half-width-m around the start), valid for two ticks. It takes the planner's place:
    /// stop the planner first. Ctrl-C ends it early: "stop" is sent and the file finished.
    Babble {
        /// Where the recording goes (.mcap).
        #[arg(short, long)]
        out: std::path::PathBuf,
        /// How long to explore.
        #[arg(long, default_value_t = 120.0)]
        seconds: f64,
        /// The most each axis moves per second.
        #[arg(long, default_value_t = 0.01)]
        speed_mps: f64,
        /// Half the side of the box around the start the arm stays in.
        #[arg(long, default_value_t = 0.04)]
        half_width_m: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "robot")]
        robot: RobotId,
        /// The node id commands are sent as: the robot edge's `allowed_planner`.
        #[arg(long, default_value = "planner")]
        sender: NodeId,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Calibration of the cell.
    Calibrate {
        #[command(subcommand)]
        command: CalibrateCommand,
    },
    /// Check a running cell from any machine: live nodes, protocol versions, clock
    /// offsets, the rate on every key, the router's access control, the robot's mode and
    /// safety state, the camera's stream. Prints a pass/fail table; exits 1 on a failure.
    Doctor {
        /// How long to listen.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// The least rate on the observation, robot state and command keys (Hz).
        #[arg(long, default_value_t = 5.0)]
        min_rate_hz: f64,
        /// One of those keys silent this long at the end of the window has stalled (s).
        #[arg(long, default_value_t = 1.0)]
        stall_s: f64,
        /// The largest clock offset to a sender before a warning (ms).
        #[arg(long, default_value_t = 100.0)]
        max_offset_ms: f64,
        /// Leave out the access-control probe (a put this login should not be allowed).
        #[arg(long)]
        no_probe: bool,
        /// The report as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Serve a cell's keys live over the Foxglove WebSocket protocol, with the channels of
    /// a recording (Foxglove: "Open connection", ws://HOST:PORT).
    Foxglove {
        /// The WebSocket address to serve on.
        #[arg(long, value_name = "ADDR:PORT", default_value = "0.0.0.0:8765")]
        bind: std::net::SocketAddr,
        /// Every cell's keys, not only --cell's.
        #[arg(long)]
        all_cells: bool,
        #[command(flatten)]
        pose: CameraPoseArgs,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Republish a cell's data as ROS 2 topics in rmw_zenoh's format (PointCloud2,
    /// PoseStamped, TwistStamped, Float64MultiArray), and take a target from ROS 2
    /// (Float64MultiArray features on /shapeservo/<cell>/planner/target/set).
    Ros2Bridge {
        /// The ROS 2 domain (ROS_DOMAIN_ID).
        #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
        domain: u32,
        /// The bridge's ROS 2 node name.
        #[arg(long, default_value = "shapeservo_bridge")]
        node: String,
        /// Reach ROS 2 through this router (rmw_zenohd: tcp/localhost:7447) on a session
        /// of its own; without it, the cell's session carries the ROS 2 topics too.
        #[arg(long, value_name = "ENDPOINT")]
        ros_router: Option<String>,
        /// Do not take targets from ROS 2.
        #[arg(long)]
        no_targets: bool,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Publish a recording made by `shapeservo record` again, in its order and timing.
    Replay {
        /// The recording (.mcap).
        file: std::path::PathBuf,
        /// Speed: 1 as recorded, 2 twice as fast, 0 as fast as possible.
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// Publish into this cell instead of the recorded one.
        #[arg(long, value_name = "CELL")]
        into_cell: Option<String>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Show a cell in the rerun viewer: observed points (coloured by seen, predicted or
    /// held), the fit, the prediction, the target, the sim's true object, gripper and
    /// occluder, and the error, Q3, r and u plots. Live from the cell's keys, or from a
    /// recording (--from). Runs `shapeservo-viz`, installed beside this command, so that
    /// this binary carries no rerun SDK; `shapeservo viz --help` shows its options.
    Viz {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
    /// Teach a target by demonstration and send it to the planner.
    Target {
        #[command(subcommand)]
        command: TargetCommand,
    },
    /// Swap the predictor's model while it runs: push, load, list, rollback.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
        /// The predictor to talk to (`gpu-predictor --predictor-id`).
        #[arg(long, global = true, default_value = "gpu0")]
        predictor: PredictorId,
        /// The operator identity in the request (the one the access control allows on the model keys).
        #[arg(long, global = true, default_value = "operator-cli")]
        sender: NodeId,
        /// How long to wait for the predictor's answer, seconds.
        #[arg(long, global = true, default_value_t = shapeservo_deploy::model::DEFAULT_TIMEOUT.as_secs_f64())]
        timeout_s: f64,
    },
}

#[derive(Debug, Subcommand)]
enum TargetCommand {
    /// Take the camera's next clean observation (whole, nothing filled) as the target s*.
    Capture {
        /// The camera whose observation is taken.
        #[arg(long, default_value = "camera")]
        camera: CameraId,
        /// Convergence threshold on ||s* - s_k|| sent with it; the planner's own when absent.
        #[arg(long)]
        tolerance: Option<f64>,
        /// Also write the target to this JSON file (for `target set`).
        #[arg(long, value_name = "FILE.json")]
        save: Option<std::path::PathBuf>,
        /// Only capture (and save); do not send it to the planner.
        #[arg(long)]
        no_send: bool,
        /// How long to wait for a clean observation, seconds.
        #[arg(long, default_value_t = 10.0)]
        timeout_s: f64,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Send a target: one saved by `target capture --save`, or a shape given as points.
    Set {
        /// A target file written by `target capture --save`.
        #[arg(required_unless_present_any = ["points", "from_current"], conflicts_with_all = ["points", "from_current"])]
        file: Option<std::path::PathBuf>,
        /// The camera's next clean observation, as `target capture` takes it.
        #[arg(long, conflicts_with = "points")]
        from_current: bool,
        /// The camera for --from-current.
        #[arg(long, default_value = "camera", requires = "from_current")]
        camera: CameraId,
        /// The shape as points, `[[x, y, z], ...]` in the camera frame (m), fitted with
        /// --spec or --table3, which must be the camera edge's spec.
        #[arg(long, value_name = "POINTS.json")]
        points: Option<std::path::PathBuf>,
        /// The feature spec (JSON) to fit --points with, as `shapeservo fit --print-spec` writes it.
        #[arg(long, value_name = "SPEC.json", requires = "points", conflicts_with = "table3")]
        spec: Option<std::path::PathBuf>,
        /// Table 3's spec for centerline, contour, surface or rigid (curves are resampled to its N).
        #[arg(long, value_name = "KIND", requires = "points")]
        table3: Option<String>,
        /// Convergence threshold sent with the target; the planner's own when absent.
        #[arg(long)]
        tolerance: Option<f64>,
        /// Follow the planner until it has converged on the target, for at most this many
        /// seconds (exit 1 if it has not): the target is sent again until the planner takes it.
        #[arg(long, value_name = "SECONDS")]
        wait: Option<f64>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// On the sim: teach a target offline, as an operator would by moving the object. The
    /// gripper of a fresh copy of the scenario's world is moved by --offset-m and what the
    /// camera edge makes of the view there is written as a target file for `target set`.
    Demonstrate {
        /// The sim scenario the robot edge and the camera edge run.
        #[arg(long, value_name = "SCENARIO.json")]
        scenario: std::path::PathBuf,
        /// The gripper's displacement, m (base frame): X,Y,Z.
        #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true, default_values_t = [-0.04, 0.03, -0.03])]
        offset_m: Vec<f64>,
        /// Convergence threshold written with the target; the planner's own when absent.
        #[arg(long)]
        tolerance: Option<f64>,
        /// The target file to write.
        #[arg(short, long, value_name = "FILE.json")]
        output: std::path::PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum ModelCommand {
    /// Send a package file (from `gpu-predictor` training) and make it active once verified.
    Push {
        package: std::path::PathBuf,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Make a package that is already on the predictor's machine active.
    Load {
        /// Path on the predictor's machine.
        path: String,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Show the active and the previous model.
    List {
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Make the previous model active again.
    Rollback {
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
}

#[derive(Debug, Subcommand)]
enum TopicCommand {
    /// List the keys that carry data now, and the live nodes behind them.
    List {
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// How long to listen for data, seconds.
        #[arg(long, default_value_t = 2.0)]
        listen_s: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print every message on KEY as a JSON line.
    Echo {
        /// A shapeservo key, e.g. shapeservo/cell1/planner/command (wildcards allowed).
        key: String,
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// Stop after this many messages.
        #[arg(short = 'n', long)]
        count: Option<u64>,
        /// Stop when nothing arrives for this many seconds.
        #[arg(long)]
        timeout_s: Option<f64>,
    },
    /// Print the rate of KEY and the gaps between messages, once a second.
    Hz {
        key: String,
        #[command(flatten)]
        zenoh: ZenohArgs,
        /// Number of messages the statistics are computed over.
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
    },
}

#[derive(Debug, Subcommand)]
enum RobotCommand {
    /// Engage the emergency stop of ROBOT (latched until `robot release`).
    Stop {
        #[arg(long, default_value = "robot")]
        robot: RobotId,
        #[arg(long, default_value = "operator requested stop")]
        reason: String,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Release the emergency-stop latch of ROBOT.
    Release {
        #[arg(long, default_value = "robot")]
        robot: RobotId,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Bring a UR arm up with nothing typed on the pendant: power on, release the brakes,
    /// and start the URScript program (generated for the robot edge's CONFIG: its register
    /// base, speed limit and tick) over the secondary interface. The robot must be in
    /// remote control.
    Bringup {
        /// The robot edge's node configuration (a `ur_rtde` driver).
        #[arg(long, value_name = "CONFIG.json")]
        config: std::path::PathBuf,
        /// The controller, instead of the configuration's host.
        #[arg(long)]
        host: Option<String>,
        /// Unlock a protective stop first (look at what caused it before).
        #[arg(long)]
        unlock_protective_stop: bool,
        /// How long power-on, brake release and the program's start may take.
        #[arg(long, default_value_t = 30.0)]
        timeout_s: f64,
        #[command(flatten)]
        ports: UrPortArgs,
    },
    /// Print a UR controller's mode, safety status, program state and version (Dashboard
    /// Server) as JSON.
    Status {
        #[arg(long)]
        host: String,
        #[command(flatten)]
        ports: UrPortArgs,
    },
    /// Teach the workspace box by hand: put the arm in freedrive, record every TCP
    /// position the controller streams (an RTDE session that writes no register) until
    /// Enter is pressed or SECONDS pass, and print the box: their extent, shrunk by
    /// MARGIN on every side. With --write it becomes CONFIG's `safety.workspace`. Stop
    /// the robot edge first, and start `robot bringup` again afterwards.
    TeachWorkspace {
        /// The robot edge's node configuration (a `ur_rtde` driver): the controller's
        /// address, and the file --write updates.
        #[arg(long, value_name = "CONFIG.json")]
        config: std::path::PathBuf,
        /// The controller, instead of the configuration's host.
        #[arg(long)]
        host: Option<String>,
        /// The controller's RTDE port, instead of the configuration's.
        #[arg(long)]
        rtde_port: Option<u16>,
        /// The longest the arm stays in freedrive and is recorded.
        #[arg(long, default_value_t = 120.0)]
        seconds: f64,
        /// How far inside the positions reached the box's faces lie (m).
        #[arg(long, default_value_t = 0.0)]
        margin_m: f64,
        /// The smallest span the box may have on any axis, margins aside (m).
        #[arg(long, default_value_t = 0.02)]
        min_span_m: f64,
        /// Send no freedrive program: the arm is already in freedrive, or moved another way.
        #[arg(long)]
        no_freedrive: bool,
        /// Write the box into CONFIG (only its workspace object changes).
        #[arg(long)]
        write: bool,
        #[command(flatten)]
        ports: UrPortArgs,
    },
    /// Hold a UR arm in freedrive for SECONDS, so that it can be moved by hand; the
    /// program ends by itself (start `robot bringup` again afterwards).
    Freedrive {
        #[arg(long)]
        host: String,
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        #[command(flatten)]
        ports: UrPortArgs,
    },
}

#[derive(Debug, Subcommand)]
enum CalibrateCommand {
    /// The camera's pose in the robot base frame, from the gripper marker at several
    /// gripper positions. With the planner stopped, it moves the arm through the robot
    /// edge's governor to the poses of a grid around where it stands, asks the camera edge
    /// for the marker at each once the arm is at rest, and moves the arm back. With
    /// --pairs, it solves pairs measured before instead (`[{"base_m": [x, y, z],
    /// "camera_m": [x, y, z]}, ...]`, at least four, not in one plane). Prints each pose's
    /// residual and writes the pose file that `record` and `foxglove` take as
    /// --camera-pose.
    HandEye {
        /// Where the pose goes.
        #[arg(short, long, value_name = "POSE.json")]
        out: std::path::PathBuf,
        /// Solve these pairs; the arm is not moved.
        #[arg(long, value_name = "PAIRS.json")]
        pairs: Option<std::path::PathBuf>,
        /// Where the measured pairs go (for `--pairs` later).
        #[arg(long, value_name = "PAIRS.json", conflicts_with = "pairs")]
        save_pairs: Option<std::path::PathBuf>,
        /// Half the side of the box of poses around where the arm starts (m).
        #[arg(long, default_value_t = 0.05)]
        half_width_m: f64,
        /// Poses per axis: GRID³ poses (2: the box's corners).
        #[arg(long, default_value_t = 3)]
        grid: usize,
        /// Frames the marker is located in at each pose (their median is kept).
        #[arg(long, default_value_t = 5)]
        frames: u32,
        /// The most each axis moves per second.
        #[arg(long, default_value_t = 0.01)]
        speed_mps: f64,
        /// How long one pose may take: an arm that has not moved a fifth of the way by
        /// then stops the calibration; one that has is taken where it stopped.
        #[arg(long, default_value_t = 30.0)]
        pose_timeout_s: f64,
        #[arg(long, default_value = "robot")]
        robot: RobotId,
        #[arg(long, default_value = "camera")]
        camera: CameraId,
        /// The node id commands are sent as: the robot edge's `allowed_planner`.
        #[arg(long, default_value = "planner")]
        sender: NodeId,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
}

#[derive(Debug, Subcommand)]
enum CameraCommand {
    /// Record a replay folder from the camera (runs `edge-camera --record-only`, installed
    /// beside this command, and built with the RealSense feature on the camera PC): the
    /// colour PNGs, the raw depth PNGs and each frame's metadata (intrinsics with the lens
    /// distortion, depth scale, host and device stamps). Stop the camera edge first: the
    /// device takes one program at a time.
    Record {
        /// `realsense[:SERIAL]`, `sim` (the in-process sim, for trying it out) or
        /// `replay:DIR` (a copy of a part of another recording).
        #[arg(long, default_value = "realsense")]
        source: String,
        /// The replay folder to write (created).
        #[arg(short, long, value_name = "DIR")]
        out: std::path::PathBuf,
        /// How many frames.
        #[arg(long, default_value_t = 100)]
        frames: u64,
        /// The RealSense's stream mode, preset, filters and warm-up (`RealSenseConfig`).
        #[arg(long, value_name = "FILE.json")]
        realsense_config: Option<std::path::PathBuf>,
    },
    /// Propose a colour threshold for the camera config from a box drawn around the object
    /// (or marker, or occluder) in one recorded frame, and write its mask for checking by
    /// eye. Prints the range (an `HsvRange`, for `extraction.object`, `marker` or
    /// `occluder.hsv`) with how much of the box it takes and how much outside it.
    Tune {
        /// A replay folder (`edge-camera --record DIR`).
        #[arg(long, value_name = "DIR")]
        replay: std::path::PathBuf,
        /// Which frame of it (its position in the folder, from 0).
        #[arg(long, default_value_t = 0)]
        frame: usize,
        /// The box, in pixels: left, top, width, height.
        #[arg(long, value_name = "X,Y,W,H")]
        region: String,
        /// Where the mask (`mask.png`) and the overlay (`overlay.png`) go.
        #[arg(long, value_name = "DIR")]
        masks: Option<std::path::PathBuf>,
    },
}

/// Where `/tf` puts the camera (`record`, `foxglove`).
#[derive(Debug, Clone, clap::Args)]
struct CameraPoseArgs {
    /// The camera's pose in the robot base frame: a JSON file
    /// `{"translation_m": [x, y, z], "rotation_xyzw": [x, y, z, w]}`. Without it (or
    /// --sim-scenario) /tf is an identity, with a warning.
    #[arg(long, value_name = "POSE.json", conflicts_with = "sim_scenario")]
    camera_pose: Option<std::path::PathBuf>,
    /// Take the camera pose from the sim scenario the cell runs.
    #[arg(long, value_name = "SCENARIO.json")]
    sim_scenario: Option<std::path::PathBuf>,
}

impl CameraPoseArgs {
    fn pose(&self) -> anyhow::Result<Option<shapeservo_deploy::record::foxglove::CameraInBase>> {
        shapeservo_deploy::record::camera_pose(self.camera_pose.as_deref(), self.sim_scenario.as_deref())
    }
}

/// The controller's text ports (UR's own unless forwarded elsewhere).
#[derive(Debug, Clone, clap::Args)]
struct UrPortArgs {
    #[arg(long, default_value_t = shapeservo_edge_robot::rtde::dashboard::DASHBOARD_PORT)]
    dashboard_port: u16,
    #[arg(long, default_value_t = shapeservo_edge_robot::rtde::dashboard::SECONDARY_PORT)]
    secondary_port: u16,
}

impl UrPortArgs {
    fn ports(&self) -> shapeservo_edge_robot::rtde::dashboard::UrPorts {
        shapeservo_edge_robot::rtde::dashboard::UrPorts { dashboard: self.dashboard_port, secondary: self.secondary_port }
    }
}

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Router { mut zenoh } => {
            zenoh.mode = Some(Mode::Router);
            if zenoh.listen.is_empty() && zenoh.config.is_none() {
                zenoh.listen = vec!["tcp/0.0.0.0:7447".into()];
            }
            let session = open(&zenoh).await?;
            tracing::info!(zid = %session.zid(), "router running; Ctrl-C to stop");
            tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(())
        }
        Command::Demo { out, max_ticks, rate_hz, in_process, model, no_predictor } => {
            if in_process {
                demo(out, max_ticks)
            } else {
                let predictor = if no_predictor { None } else { demo_predictor(model)? };
                distributed_demo(out, max_ticks, rate_hz, predictor).await
            }
        }
        Command::Topic { command } => topic(command).await,
        Command::Calibrate { command } => calibrate(command).await,
        Command::Doctor { seconds: window, min_rate_hz, stall_s, max_offset_ms, no_probe, json, zenoh } => {
            use shapeservo_deploy::doctor;
            let expect = doctor::Expectations {
                window: seconds(window, "--seconds")?,
                min_rate_hz,
                stall_after: seconds(stall_s, "--stall-s")?,
                max_offset: std::time::Duration::try_from_secs_f64(max_offset_ms / 1e3)
                    .map_err(|_| anyhow::anyhow!("--max-offset-ms must be a non-negative number of milliseconds, got {max_offset_ms}"))?,
                ..Default::default()
            };
            // A client waits for its router for ever; a doctor says why it cannot check.
            let limit = std::time::Duration::from_secs(15);
            let session = open_within(&zenoh, limit).await?;
            let probe = if no_probe { None } else { Some(open_within(&zenoh, limit).await?) };
            let report = doctor::examine(&session, probe.as_ref(), &zenoh.cell, &expect).await?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{}", report.table());
            }
            if report.failed() {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Foxglove { bind, all_cells, pose, zenoh } => {
            use shapeservo_deploy::record::live;
            let cell = (!all_cells).then(|| zenoh.cell.clone());
            let camera_in_base = pose.pose()?;
            let session = open(&zenoh).await?;
            let listener = live::bind(bind).await?;
            eprintln!("serving Foxglove on ws://{} (Ctrl-C stops)", listener.local_addr()?);
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let summary = live::serve(&session, cell.as_ref(), listener, camera_in_base, stop).await?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Command::Ros2Bridge { domain, node, ros_router, no_targets, zenoh } => {
            use shapeservo_deploy::ros2::bridge;
            let session = open(&zenoh).await?;
            let ros = match &ros_router {
                Some(endpoint) => Some(bridge::open_ros_session(endpoint).await?),
                None => None,
            };
            let options = bridge::BridgeOptions { domain, node, targets: !no_targets };
            eprintln!(
                "bridging cell {} to ROS 2 domain {domain} (targets from {}; Ctrl-C stops)",
                zenoh.cell,
                bridge::target_topic(&zenoh.cell)?
            );
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let (progress, _) = tokio::sync::watch::channel(bridge::BridgeSummary::default());
            let summary = bridge::run(&session, ros.as_ref().unwrap_or(&session), &zenoh.cell, &options, &progress, stop).await?;
            println!("{}", serde_json::to_string(&summary)?);
            Ok(())
        }
        Command::Babble { out, seconds: secs, speed_mps, half_width_m, seed, robot, sender, zenoh } => {
            use shapeservo_deploy::babble;
            let options =
                babble::BabbleOptions { speed_mps, half_width_m, persistence: 0.8, duration: seconds(secs, "--seconds")?, seed };
            options.validate()?;
            let session = open(&zenoh).await?;
            eprintln!("babbling for {secs} s, recording to {}", out.display());
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let summary = babble::babble(&session, &zenoh.cell, &robot, &sender, options, &out, stop).await?;
            println!("{}", serde_json::to_string_pretty(&summary)?);
            if summary.reach_m.iter().all(|r| *r < 1e-3) {
                eprintln!(
                    "the arm did not move: is the robot edge's e-stop latched, or its allowed_planner not {sender}? \
                     (`shapeservo doctor` shows the robot's mode and counters)"
                );
            }
            session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(())
        }
        Command::Record { out, all_cells, duration_s, no_json, pose, ros2, zenoh } => {
            use shapeservo_deploy::record;
            let cell = (!all_cells).then(|| zenoh.cell.clone());
            let duration = duration_s.map(|d| seconds(d, "--duration-s")).transpose()?;
            let camera_in_base = pose.pose()?;
            let options = record::RecordOptions { views: !no_json, camera_in_base, ros2 };
            let session = open(&zenoh).await?;
            eprintln!("recording to {} (Ctrl-C stops)", out.display());
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let summary = record::record(&session, cell.as_ref(), &out, duration, options, stop).await?;
            println!(
                "{}: {} messages on {} keys ({} bytes, {} undecodable)",
                out.display(),
                summary.messages,
                summary.keys,
                summary.bytes,
                summary.undecodable
            );
            Ok(())
        }
        Command::Replay { file, rate, into_cell, zenoh } => {
            use shapeservo_deploy::record;
            let cell = into_cell.map(shapeservo_protocol::CellId::new).transpose()?;
            let bytes = std::fs::read(&file).with_context(|| format!("cannot read {}", file.display()))?;
            let messages = record::read_recording(&bytes).with_context(|| format!("{} is not a shapeservo recording", file.display()))?;
            let session = open(&zenoh).await?;
            let summary = record::replay(&session, &messages, rate, cell.as_ref()).await?;
            println!("replayed {} messages on {} keys in {:.2} s", summary.messages, summary.keys, summary.seconds);
            Ok(())
        }
        Command::Fit { spec, table3, print_spec } => fit(spec, table3, print_spec),
        Command::Viz { args } => run_beside("shapeservo-viz", "shapeservo-viz", &args),
        Command::Robot { command } => robot(command).await,
        Command::Camera { command } => camera(command),
        Command::Target { command } => target(command).await,
        Command::Train { args } => train(&args),
        Command::Experiment { args } => run_beside("shapeservo-experiment", "shapeservo-experiments", &args),
        Command::Model { command, predictor, sender, timeout_s } => {
            model(command, &predictor, &sender, seconds(timeout_s, "--timeout-s")?).await
        }
    }
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // The demo runs every node in this process: their start and stop lines would bury
    // its progress, so it logs warnings only unless RUST_LOG says otherwise.
    let default_filter = if matches!(cli.command, Command::Demo { .. }) { "warn,zenoh=error" } else { "info,zenoh=warn" };
    shapeservo_protocol::session::init_logging(default_filter);
    match run(cli).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// clap's own consistency checks (unique names, valid conflicts) over every subcommand,
    /// which otherwise only fire when that subcommand is parsed.
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }

    #[test]
    fn viz_passes_its_arguments_on() {
        let cli = Cli::try_parse_from(["shapeservo", "viz", "--from", "run.mcap", "--save", "run.rrd"]).unwrap();
        let Command::Viz { args } = cli.command else { panic!("not viz") };
        assert_eq!(args, ["--from", "run.mcap", "--save", "run.rrd"]);
    }
}
