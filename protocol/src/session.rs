//! The Zenoh options every node shares, and the one place they become a `zenoh::Config`.

use std::path::PathBuf;

use crate::ids::CellId;

/// Zenoh's session modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    Peer,
    Client,
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
            Mode::Router => "router",
        }
    }
}

/// Command-line options shared by every node and tool.
#[derive(Debug, Clone, clap::Args)]
pub struct ZenohArgs {
    /// A Zenoh configuration file (JSON5); the flags below override it.
    #[arg(long, value_name = "FILE.json5", env = "SHAPESERVO_ZENOH_CONFIG")]
    pub config: Option<PathBuf>,
    /// Endpoints to connect to, e.g. tcp/192.168.1.10:7447 (repeat or comma-separate).
    #[arg(short = 'e', long, value_delimiter = ',', env = "SHAPESERVO_CONNECT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. tcp/0.0.0.0:7447 (repeat or comma-separate).
    #[arg(short = 'l', long, value_delimiter = ',', env = "SHAPESERVO_LISTEN")]
    pub listen: Vec<String>,
    /// Session mode; the config file's, or client (of the router in --connect, or of
    /// one on this machine, tcp/127.0.0.1:7447), when absent.
    #[arg(long, value_enum, env = "SHAPESERVO_MODE")]
    pub mode: Option<Mode>,
    /// Disable multicast scouting. Without a config file it is off anyway; this turns off
    /// what a config file turned on.
    #[arg(long, env = "SHAPESERVO_NO_MULTICAST_SCOUTING")]
    pub no_multicast_scouting: bool,
    /// The workcell this node belongs to.
    #[arg(long, default_value = "cell1", env = "SHAPESERVO_CELL")]
    pub cell: CellId,
    /// User name for a router that authenticates its sessions (deploy/zenoh/router-acl.json5):
    /// the node's role, which decides what it may publish.
    #[arg(long, value_name = "NAME", env = "SHAPESERVO_ZENOH_USER", requires = "zenoh_password")]
    pub zenoh_user: Option<String>,
    /// The password of --zenoh-user. Prefer the environment variable: other users of the
    /// machine can read command lines.
    #[arg(long, value_name = "SECRET", env = "SHAPESERVO_ZENOH_PASSWORD", hide_env_values = true, requires = "zenoh_user")]
    pub zenoh_password: Option<String>,
}

impl ZenohArgs {
    /// Options for a session on loopback only, as tests and the one-machine demo use.
    pub fn loopback(cell: CellId, mode: Mode, listen: Vec<String>, connect: Vec<String>) -> Self {
        Self {
            config: None,
            connect,
            listen,
            mode: Some(mode),
            no_multicast_scouting: true,
            cell,
            zenoh_user: None,
            zenoh_password: None,
        }
    }

    /// Builds the session configuration. Nodes that start before their peers or router
    /// keep retrying in the background instead of exiting.
    ///
    /// Without a config file a node is closed by default: a client of one router
    /// (`--connect`, or the one on this machine), with multicast scouting off, so that it
    /// listens on nothing and nobody on the network can find it.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, SessionError> {
        let mut config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| SessionError::ReadConfig {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                zenoh::Config::from_json5(&text).map_err(|e| SessionError::ParseConfig {
                    path: path.clone(),
                    reason: e.to_string(),
                })?
            }
            None => zenoh::Config::default(),
        };
        if self.mode.is_some() || self.config.is_none() {
            set(&mut config, "mode", &json_string(self.mode.unwrap_or(Mode::Client).as_str()))?;
        }
        let mode = configured_mode(&config)?;
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", &json_list(&self.connect))?;
        } else if self.config.is_none() && mode == Mode::Client {
            set(&mut config, "connect/endpoints", &json_list(&[DEFAULT_ROUTER.to_owned()]))?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", &json_list(&self.listen))?;
        }
        if self.no_multicast_scouting || self.config.is_none() {
            set(&mut config, "scouting/multicast/enabled", "false")?;
        }
        if let (Some(user), Some(password)) = (&self.zenoh_user, &self.zenoh_password) {
            set(&mut config, "transport/auth/usrpwd/user", &json_string(user))?;
            set(&mut config, "transport/auth/usrpwd/password", &json_string(password))?;
        }
        // Retry forever: a node that starts before its router waits for it. Peers and
        // routers connect in the background; a client has nothing to do without its
        // router, so it retries before `open` returns.
        set(&mut config, "connect/timeout_ms", "-1")?;
        let exit_on_failure = matches!(mode, Mode::Client);
        set(&mut config, "connect/exit_on_failure", if exit_on_failure { "true" } else { "false" })?;
        // `retry` is optional in zenoh's schema, so it is set as a whole.
        set(
            &mut config,
            "connect/retry",
            r#"{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2.0}"#,
        )?;
        Ok(config)
    }

    /// Opens the session described by these options.
    pub async fn open(&self) -> Result<zenoh::Session, SessionError> {
        let config = self.zenoh_config()?;
        zenoh::open(config)
            .await
            .map_err(|e| SessionError::Open(e.to_string()))
    }
}

/// The router a client connects to when neither `--connect` nor a config file names one.
pub const DEFAULT_ROUTER: &str = "tcp/127.0.0.1:7447";

/// The mode a configuration gives its session (Zenoh's own default, peer, if it sets none).
fn configured_mode(config: &zenoh::Config) -> Result<Mode, SessionError> {
    let json = get(config, "mode")?;
    Ok(match serde_json::from_str::<Option<String>>(&json).ok().flatten().as_deref() {
        Some("client") => Mode::Client,
        Some("router") => Mode::Router,
        _ => Mode::Peer,
    })
}

fn get(config: &zenoh::Config, key: &str) -> Result<String, SessionError> {
    config.get_json(key).map_err(|e| SessionError::Option { key: key.to_owned(), value: String::new(), reason: e.to_string() })
}

/// Why a session configured as `config` can be found and reached by anyone on its
/// networks, or `None` when it cannot: it is a peer or router that listens beyond
/// loopback or answers multicast scouting, with neither logins (`usrpwd`) nor mutual TLS
/// to tell who connects. A client listens on nothing and is reached through its router
/// only.
pub fn open_to_the_network(config: &zenoh::Config) -> Result<Option<String>, SessionError> {
    let mode = configured_mode(config)?;
    if mode == Mode::Client {
        return Ok(None);
    }
    let authenticated = {
        let user: Option<String> = serde_json::from_str(&get(config, "transport/auth/usrpwd/user")?).unwrap_or(None);
        let dictionary: Option<String> = serde_json::from_str(&get(config, "transport/auth/usrpwd/dictionary_file")?).unwrap_or(None);
        let mtls: Option<bool> = serde_json::from_str(&get(config, "transport/link/tls/enable_mtls")?).unwrap_or(None);
        let protocols: Option<Vec<String>> = serde_json::from_str(&get(config, "transport/link/protocols")?).unwrap_or(None);
        let tls_only = protocols.is_some_and(|p| !p.is_empty() && p.iter().all(|p| p == "tls" || p == "quic"));
        user.is_some() || dictionary.is_some() || (mtls == Some(true) && tls_only)
    };
    if authenticated {
        return Ok(None);
    }
    let listens: Vec<String> = endpoints(&get(config, "listen/endpoints")?, mode);
    let beyond_loopback: Vec<&String> = listens.iter().filter(|e| !on_loopback(e)).collect();
    let multicast: bool = serde_json::from_str(&get(config, "scouting/multicast/enabled")?).unwrap_or(true);
    let mode = mode.as_str();
    Ok(match (beyond_loopback.is_empty(), multicast) {
        (true, false) => None,
        (false, _) => Some(format!("a {mode} listening on {beyond_loopback:?} without logins or mutual TLS")),
        (true, true) => Some(format!("a {mode} with multicast scouting on, without logins or mutual TLS")),
    })
}

/// The listen endpoints of a config's `listen/endpoints`, which is a list or a list per
/// mode (`{ router: [...], peer: [...] }`); Zenoh's own default where it is unset.
fn endpoints(json: &str, mode: Mode) -> Vec<String> {
    let value: serde_json::Value = serde_json::from_str(json).unwrap_or(serde_json::Value::Null);
    let list = match &value {
        serde_json::Value::Object(per_mode) => per_mode.get(mode.as_str()).cloned().unwrap_or(serde_json::Value::Null),
        other => other.clone(),
    };
    match serde_json::from_value::<Vec<String>>(list) {
        Ok(list) => list,
        // Zenoh's defaults listen on every interface.
        Err(_) => vec!["tcp/[::]:0".to_owned()],
    }
}

/// Whether an endpoint (`proto/host:port[#...]`) binds a loopback address only.
fn on_loopback(endpoint: &str) -> bool {
    let address = endpoint.split_once('/').map_or(endpoint, |(_, rest)| rest);
    let address = address.split(['#', '?']).next().unwrap_or(address);
    let host = address.rsplit_once(':').map_or(address, |(host, _)| host).trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) -> Result<(), SessionError> {
    config
        .insert_json5(key, value)
        .map_err(|e| SessionError::Option {
            key: key.to_owned(),
            value: value.to_owned(),
            reason: e.to_string(),
        })
}

fn json_string(s: &str) -> String {
    serde_json::Value::String(s.to_owned()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::Array(items.iter().cloned().map(serde_json::Value::String).collect())
        .to_string()
}

/// Resolves on Ctrl-C or, on Unix, SIGTERM: how every node is told to stop. If no
/// handler can be installed the node keeps running rather than stopping at once; it can
/// still be killed.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(error) = tokio::signal::ctrl_c().await {
            tracing::error!(%error, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(error) => {
                tracing::error!(%error, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => tracing::info!("Ctrl-C: stopping"),
        () = terminate => tracing::info!("SIGTERM: stopping"),
    }
}

/// Why a session could not be configured or opened.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    #[error("cannot read Zenoh config {path:?}: {reason}")]
    ReadConfig { path: PathBuf, reason: String },
    #[error("invalid Zenoh config {path:?}: {reason}")]
    ParseConfig { path: PathBuf, reason: String },
    #[error("invalid Zenoh option {key} = {value}: {reason}")]
    Option {
        key: String,
        value: String,
        reason: String,
    },
    #[error("cannot open Zenoh session: {0}")]
    Open(String),
    #[error("cannot subscribe to {key}: {reason}")]
    Subscribe { key: String, reason: String },
    #[error("cannot publish on {key}: {reason}")]
    Publish { key: String, reason: String },
}

/// How a kind of message travels: what losing one costs decides reliability and
/// congestion, and what waiting costs decides priority and batching.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: zenoh::qos::Reliability,
    pub congestion_control: zenoh::qos::CongestionControl,
    pub priority: zenoh::qos::Priority,
    /// Sent at once rather than batched.
    pub express: bool,
}

/// The QoS of every kind a node publishes.
///
/// - Commands: real-time priority and never batched; a late command is dropped rather
///   than queued, since the next tick's replaces it.
/// - Observations, predictions and robot states: the control loop's data, reliable, never
///   batched, dropped under congestion (the next tick's is newer).
/// - World states: the robot edge's sim world for the camera; batching is fine.
/// - Planner status: monitoring only, best effort.
/// - Everything else (targets, e-stops, model traffic, occluders, marker replies): reliable, blocking
///   rather than lost.
pub fn qos(kind: crate::MessageKind) -> Qos {
    use crate::MessageKind as K;
    use zenoh::qos::{CongestionControl, Priority, Reliability};
    let (reliability, congestion_control, priority, express) = match kind {
        K::VelocityCommand => (Reliability::Reliable, CongestionControl::Drop, Priority::RealTime, true),
        K::Observation | K::Prediction | K::RobotState => (Reliability::Reliable, CongestionControl::Drop, Priority::DataHigh, true),
        K::WorldState => (Reliability::Reliable, CongestionControl::Drop, Priority::DataHigh, false),
        K::PlannerStatus => (Reliability::BestEffort, CongestionControl::Drop, Priority::Data, false),
        K::EmergencyStop => (Reliability::Reliable, CongestionControl::Block, Priority::RealTime, true),
        K::Target | K::ModelPackage | K::ModelRequest | K::ModelReply | K::ActiveModel | K::SimOccluder | K::MarkerReply => {
            (Reliability::Reliable, CongestionControl::Block, Priority::Data, false)
        }
    };
    Qos { reliability, congestion_control, priority, express }
}

/// Declares a publisher on `key` for messages of `kind`, with [`qos`]`(kind)`.
pub async fn publisher_for(
    session: &zenoh::Session,
    key: zenoh::key_expr::OwnedKeyExpr,
    kind: crate::MessageKind,
) -> Result<zenoh::pubsub::Publisher<'static>, SessionError> {
    let q = qos(kind);
    let shown = key.to_string();
    session
        .declare_publisher(key)
        .reliability(q.reliability)
        .congestion_control(q.congestion_control)
        .priority(q.priority)
        .express(q.express)
        .await
        .map_err(|e| SessionError::Publish { key: shown, reason: e.to_string() })
}

/// Subscribes to `key` for messages of type `M`. Every sample is decoded with the codec
/// (size limit, kind, version, validation): one that decodes goes to `on_message` with its
/// arrival time (ns since the Unix epoch); one that does not is logged with the key, the
/// error and its length, handed to `on_error` (to count it), and dropped. Nothing received
/// reaches the node undecoded.
pub async fn subscribe_decoded<M, F, E>(
    session: &zenoh::Session,
    key: &zenoh::key_expr::OwnedKeyExpr,
    on_message: F,
    on_error: E,
) -> Result<zenoh::pubsub::Subscriber<()>, SessionError>
where
    M: crate::Message + 'static,
    F: Fn(M, u64) + Send + Sync + 'static,
    E: Fn(&crate::DecodeError) + Send + Sync + 'static,
{
    let shown = key.clone();
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let arrived_ns = crate::now_ns();
            let bytes = sample.payload().to_bytes();
            match crate::decode::<M>(&bytes) {
                Ok(message) => on_message(message, arrived_ns),
                Err(error) => {
                    tracing::warn!(key = %shown, %error, len = bytes.len(), kind = ?M::KIND, "undecodable payload dropped");
                    on_error(&error);
                }
            }
        })
        .await
        .map_err(|e| SessionError::Subscribe { key: key.to_string(), reason: e.to_string() })
}

/// One sample as [`subscribe_all`] hands it over: its key, payload and arrival time (ns
/// since the Unix epoch).
pub type ReceivedSample = (String, Vec<u8>, u64);

/// Subscribes to `keys` with callbacks that hand every sample to one unbounded channel, in
/// arrival order: a slow reader never blocks Zenoh's delivery (nor, through a full queue,
/// a publisher on the same session). The channel closes once the subscribers are gone.
pub async fn subscribe_all(
    session: &zenoh::Session,
    keys: &[zenoh::key_expr::OwnedKeyExpr],
) -> Result<(Vec<zenoh::pubsub::Subscriber<()>>, tokio::sync::mpsc::UnboundedReceiver<ReceivedSample>), SessionError> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel::<ReceivedSample>();
    let mut subscribers = Vec::with_capacity(keys.len());
    for key in keys {
        let tx = tx.clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let _ = tx.send((sample.key_expr().as_str().to_owned(), sample.payload().to_bytes().into_owned(), crate::now_ns()));
            })
            .await
            .map_err(|e| SessionError::Subscribe { key: key.to_string(), reason: e.to_string() })?;
        subscribers.push(subscriber);
    }
    Ok((subscribers, rx))
}

/// Subscribes to `keys` and hands every sample to `on_sample` (its key, payload and
/// arrival time in ns since the Unix epoch), in arrival order, until `stop` resolves,
/// `duration` passes or `on_sample` fails. What arrived before the subscribers closed is
/// handed over too. Returns how many samples were handed over.
pub async fn for_each_sample<E: From<SessionError>>(
    session: &zenoh::Session,
    keys: &[zenoh::key_expr::OwnedKeyExpr],
    duration: Option<std::time::Duration>,
    stop: impl std::future::Future<Output = ()>,
    mut on_sample: impl FnMut(&str, &[u8], u64) -> Result<(), E>,
) -> Result<u64, E> {
    let (subscribers, mut rx) = subscribe_all(session, keys).await?;
    let deadline = async {
        match duration {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(deadline);
    tokio::pin!(stop);
    let mut handed = 0u64;
    loop {
        tokio::select! {
            biased;
            got = rx.recv() => match got {
                Some((key, payload, t)) => {
                    handed += 1;
                    on_sample(&key, &payload, t)?;
                }
                None => break,
            },
            _ = &mut deadline => break,
            _ = &mut stop => break,
        }
    }
    for (key, s) in keys.iter().zip(subscribers) {
        s.undeclare()
            .await
            .map_err(|e| SessionError::Subscribe { key: key.to_string(), reason: format!("cannot undeclare: {e}") })?;
    }
    while let Ok((key, payload, t)) = rx.try_recv() {
        handed += 1;
        on_sample(&key, &payload, t)?;
    }
    Ok(handed)
}

/// Logs to stderr through `tracing`, filtered by `RUST_LOG`, or by `default_filter`
/// (e.g. `info,zenoh=warn`) when it is unset: how every node binary starts.
pub fn init_logging(default_filter: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// Runs a node binary's `run` future on a multi-threaded runtime and turns its outcome
/// into the exit code; a failure is logged and printed as `name: error`, never a panic.
pub fn run_to_exit_code<E: std::fmt::Display>(
    name: &str,
    run: impl std::future::Future<Output = Result<(), E>>,
) -> std::process::ExitCode {
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(error) => {
            eprintln!("{name}: cannot start the async runtime: {error}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            tracing::error!("{error:#}");
            eprintln!("{name}: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> ZenohArgs {
        ZenohArgs::loopback(
            CellId::new("c").unwrap(),
            Mode::Peer,
            vec!["tcp/127.0.0.1:0".into()],
            vec!["tcp/127.0.0.1:7447".into()],
        )
    }

    #[test]
    fn flags_become_one_config() {
        let config = args().zenoh_config().unwrap();
        let json = format!("{config}");
        assert!(json.contains("tcp/127.0.0.1:7447"), "{json}");
        assert!(json.contains("tcp/127.0.0.1:0"), "{json}");
    }

    #[test]
    fn bad_endpoint_is_a_clear_error() {
        let mut a = args();
        a.connect = vec!["not an endpoint".into()];
        let err = a.zenoh_config().unwrap_err();
        assert!(matches!(err, SessionError::Option { .. }), "{err}");
    }

    #[test]
    fn missing_config_file_is_a_clear_error() {
        let mut a = args();
        a.config = Some(PathBuf::from("/nonexistent/zenoh.json5"));
        assert!(matches!(a.zenoh_config(), Err(SessionError::ReadConfig { .. })));
    }

    #[test]
    fn reference_config_parses() {
        let mut a = args();
        a.config = Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/zenoh/peer.json5")));
        a.mode = None;
        a.connect.clear();
        a.listen.clear();
        a.zenoh_config().unwrap();
    }

    fn deploy_config(name: &str) -> Option<PathBuf> {
        Some(PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/zenoh")).join(name))
    }

    /// What a node started with no Zenoh flags at all gets.
    fn bare() -> ZenohArgs {
        let mut a = args();
        a.mode = None;
        a.connect.clear();
        a.listen.clear();
        a.no_multicast_scouting = false;
        a
    }

    #[test]
    fn a_node_without_flags_is_a_client_of_the_local_router_that_nobody_can_find() {
        let config = bare().zenoh_config().unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(config.get_json("connect/endpoints").unwrap(), format!("[\"{DEFAULT_ROUTER}\"]"));
        assert_eq!(config.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(open_to_the_network(&config).unwrap(), None);
    }

    #[test]
    fn a_peer_is_open_when_it_listens_beyond_loopback_or_scouts_without_authentication() {
        let peer = |listen: &str| {
            let mut a = bare();
            a.mode = Some(Mode::Peer);
            a.listen = vec![listen.to_owned()];
            a
        };
        // On loopback with scouting off (as the tests run): nobody else can reach it.
        assert_eq!(open_to_the_network(&peer("tcp/127.0.0.1:0").zenoh_config().unwrap()).unwrap(), None);
        assert_eq!(open_to_the_network(&peer("tcp/[::1]:7447").zenoh_config().unwrap()).unwrap(), None);
        let every_interface = open_to_the_network(&peer("tcp/0.0.0.0:7447").zenoh_config().unwrap()).unwrap();
        assert!(every_interface.as_deref().is_some_and(|why| why.contains("0.0.0.0")), "{every_interface:?}");
        // A peer of Zenoh's own defaults listens everywhere and scouts.
        let mut defaults = zenoh::Config::default();
        defaults.insert_json5("mode", "\"peer\"").unwrap();
        assert!(open_to_the_network(&defaults).unwrap().is_some());
        // The shipped peer config listens on every interface.
        let mut shipped = bare();
        shipped.config = deploy_config("peer.json5");
        assert!(open_to_the_network(&shipped.zenoh_config().unwrap()).unwrap().is_some());
        // With logins it is not open.
        let mut logged_in = peer("tcp/0.0.0.0:7447");
        logged_in.zenoh_user = Some("robot".into());
        logged_in.zenoh_password = Some("secret".into());
        assert_eq!(open_to_the_network(&logged_in.zenoh_config().unwrap()).unwrap(), None);
        // Scouting on, on loopback, is open too.
        let mut scouting = zenoh::Config::default();
        scouting.insert_json5("mode", "\"peer\"").unwrap();
        scouting.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").unwrap();
        assert!(open_to_the_network(&scouting).unwrap().is_some_and(|why| why.contains("multicast")));
    }

    #[test]
    fn every_shipped_client_and_router_config_is_closed() {
        for name in ["client.json5", "client-tls.json5", "router-acl.json5", "router-tls.json5"] {
            let mut a = bare();
            a.config = deploy_config(name);
            let config = a.zenoh_config().unwrap();
            assert_eq!(open_to_the_network(&config).unwrap(), None, "{name}");
        }
        // The plain router is open: it is for a network nobody else is on.
        let mut plain = bare();
        plain.config = deploy_config("router.json5");
        assert!(open_to_the_network(&plain.zenoh_config().unwrap()).unwrap().is_some());
    }
}
