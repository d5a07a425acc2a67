//! Helpers for tests that run several Zenoh sessions on loopback. Every session uses
//! `tcp/127.0.0.1:<free port>` with multicast scouting off, so tests run in parallel and
//! never reach beyond this machine; every await is bounded by a timeout.

use std::future::IntoFuture;
use std::time::Duration;

pub mod routers;

use shapeservo_protocol::CellId;
use shapeservo_protocol::session::{Mode, ZenohArgs};

/// The bound for any single await in a test.
pub const STEP_TIMEOUT: Duration = Duration::from_secs(10);

/// Awaits `fut` (a future or a Zenoh builder), failing the test with `what` if it takes
/// longer than `STEP_TIMEOUT`.
pub async fn within<T>(what: &str, fut: impl IntoFuture<Output = T>) -> T {
    match tokio::time::timeout(STEP_TIMEOUT, fut.into_future()).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {STEP_TIMEOUT:?}: {what}"),
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago. Another process may take it
/// before it is bound: bind through [`open_listening`], which tries another when that
/// happens.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap_or_else(|e| panic!("no free loopback port: {e}"))
}

/// Opens the session `config_for(port)` describes, which listens on `port` of loopback,
/// and returns it with the port. Zenoh 1.10's API reports only the non-loopback
/// addresses a session listens on, so a port cannot be bound as 0 and read back: a
/// free one is picked, and if another process takes it before Zenoh binds it, the open
/// fails and the next free port is tried.
pub async fn open_listening(what: &str, config_for: impl Fn(u16) -> zenoh::Config) -> (zenoh::Session, u16) {
    const ATTEMPTS: usize = 8;
    let mut errors = Vec::new();
    for _ in 0..ATTEMPTS {
        let port = free_port();
        match within(what, zenoh::open(config_for(port))).await {
            Ok(session) => return (session, port),
            Err(error) => errors.push(format!("port {port}: {error}")),
        }
    }
    panic!("{what}: no loopback port could be bound in {ATTEMPTS} attempts: {errors:?}")
}

/// A peer on loopback listening on a free port, connected to `connect`.
pub async fn open_listening_peer(cell: &str, connect: &[u16]) -> (zenoh::Session, u16) {
    open_listening("open a listening peer", |port| peer_args(cell, Some(port), connect).zenoh_config().unwrap_or_else(|e| panic!("{e}"))).await
}

/// The folder with the workspace's binaries (a test binary's `deps/` folder's parent),
/// checked to hold each of `names`.
pub fn workspace_binaries(names: &[&str]) -> std::path::PathBuf {
    let exe = std::env::current_exe().unwrap_or_else(|e| panic!("{e}"));
    let bin = exe.parent().and_then(std::path::Path::parent).unwrap_or_else(|| panic!("{} has no grandparent", exe.display())).to_path_buf();
    for name in names {
        assert!(bin.join(name).exists(), "no {name} in {}: build the workspace's binaries first (scripts/test.sh does)", bin.display());
    }
    bin
}

pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// Options for a peer on loopback that listens on `listen` and connects to `connect`.
pub fn peer_args(cell: &str, listen: Option<u16>, connect: &[u16]) -> ZenohArgs {
    ZenohArgs::loopback(
        CellId::new(cell).unwrap_or_else(|e| panic!("{e}")),
        Mode::Peer,
        listen.map(endpoint).into_iter().collect(),
        connect.iter().copied().map(endpoint).collect(),
    )
}

/// Opens a peer session, bounded by the step timeout.
pub async fn open_peer(cell: &str, listen: Option<u16>, connect: &[u16]) -> zenoh::Session {
    let args = peer_args(cell, listen, connect);
    within("open zenoh session", args.open())
        .await
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Two peers linked over loopback: the first listens, the second connects to it.
pub async fn linked_pair(cell: &str) -> (zenoh::Session, zenoh::Session) {
    let (a, port) = open_listening_peer(cell, &[]).await;
    let b = open_peer(cell, None, &[port]).await;
    (a, b)
}

/// A publisher on `key` from `session` that already reaches a subscriber: it returns once
/// Zenoh's matching status says one is there, so that what is put next is not lost to a
/// subscription still on its way.
pub async fn matched_publisher(session: &zenoh::Session, key: zenoh::key_expr::OwnedKeyExpr) -> zenoh::pubsub::Publisher<'static> {
    let publisher = within("declare publisher", session.declare_publisher(key).into_future()).await.unwrap_or_else(|e| panic!("declare publisher: {e}"));
    // The listener is declared before the status is read, so a match in between is
    // reported by one of the two.
    let listener = within("matching listener", publisher.matching_listener().into_future())
        .await
        .unwrap_or_else(|e| panic!("matching listener: {e}"));
    let matched = within("matching status", publisher.matching_status().into_future()).await.unwrap_or_else(|e| panic!("matching status: {e}"));
    if !matched.matching() {
        while !within("a subscriber matches", listener.recv_async()).await.unwrap_or_else(|e| panic!("matching listener closed: {e}")).matching() {}
    }
    publisher
}

/// The project's Python (the virtualenv of `scripts/setup.sh`: `$VIRTUAL_ENV`, which
/// `scripts/env.sh` sets, or `./.venv`), for the tests that check our files and messages
/// with independent Python readers.
pub fn project_python() -> std::path::PathBuf {
    let venv = std::env::var_os("VIRTUAL_ENV")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv"));
    let python = venv.join("bin/python");
    assert!(python.exists(), "no Python at {}: run scripts/setup.sh (or make setup) first", python.display());
    python
}

/// Runs one of `deploy/python`'s checkers on `args` and returns its JSON report and exit
/// status.
pub fn run_python_check(script: &str, args: &[&std::ffi::OsStr]) -> (serde_json::Value, std::process::ExitStatus) {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/python").join(script);
    let out = std::process::Command::new(project_python())
        .arg(&script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", script.display()));
    let report = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{} printed no JSON report ({e}); stderr:\n{}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (report, out.status)
}

/// A child process (a checker) that is killed if the test ends before it does, so that a
/// failing test leaves nothing running.
#[derive(Debug)]
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// A node running on a task of its own until [`RunningNode::stop`].
#[derive(Debug)]
pub struct RunningNode<T> {
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<T>,
}

impl<T> RunningNode<T> {
    /// Asks the node to stop and returns what it returned.
    pub async fn stop(self) -> T {
        let _ = self.stop.send(());
        within("a node stops", self.task).await.unwrap_or_else(|e| panic!("the node's task failed: {e}"))
    }
}

type RobotNodeResult = Result<shapeservo_edge_robot::NodeExit<shapeservo_edge_robot::NodeDriver>, shapeservo_edge_robot::RobotError>;

/// The robot edge node of `config` (its driver built from the config) on `session`.
pub fn start_robot_edge(session: &zenoh::Session, cell: &CellId, config: &shapeservo_edge_robot::NodeConfig) -> RunningNode<RobotNodeResult> {
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (session, cell, config) = (session.clone(), cell.clone(), config.clone());
    let driver = shapeservo_edge_robot::NodeDriver::build(&config.driver, None).unwrap_or_else(|e| panic!("robot driver: {e}"));
    let task = tokio::spawn(async move {
        shapeservo_edge_robot::run_node(&session, &cell, &config, driver, async {
            let _ = stopped.await;
        })
        .await
    });
    RunningNode { stop, task }
}

type CameraNodeResult = Result<shapeservo_edge_camera::node::NodeExit, shapeservo_edge_camera::CameraError>;

/// The camera edge node of `config` on `session`, rendering the robot edge's sim world
/// with `scenario`'s camera (`--source remote-sim`).
pub fn start_remote_sim_camera(
    session: &zenoh::Session,
    cell: &CellId,
    config: shapeservo_edge_camera::node::NodeConfig,
    scenario: &shapeservo_sim::Scenario,
) -> RunningNode<CameraNodeResult> {
    use shapeservo_edge_camera::node::{NodeCounters, NodeSource, run_node};
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let (session, cell) = (session.clone(), cell.clone());
    let camera = shapeservo_sim::Camera::new(scenario).unwrap_or_else(|e| panic!("sim camera: {e}"));
    let task = tokio::spawn(async move {
        run_node(&session, &cell, &config, NodeSource::RemoteSim(Box::new(camera)), std::sync::Arc::new(NodeCounters::default()), async {
            let _ = stopped.await;
        })
        .await
    });
    RunningNode { stop, task }
}
