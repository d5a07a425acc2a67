//! `shapeservo ros2-bridge`: a cell's data as ROS 2 topics, live, in rmw_zenoh's format,
//! and a target from ROS 2 back into the cell.
//!
//! Out: every message of the cell that [`msgs`](super::msgs) maps is put on its topic's
//! rmw_zenoh key ([`rmw_zenoh::data_key`]) with the attachment rmw_zenoh subscribers
//! require; a liveliness token announces the bridge's node and each publisher, so that
//! `ros2 node list` and `ros2 topic list` show them.
//!
//! In: `std_msgs/Float64MultiArray` features on `/shapeservo/<cell>/planner/target/set`
//! become the cell's target, with the feature spec of the cell's latest observation
//! (a feature vector of another length is refused). The target is put with the bridge's
//! own login on the cell: the router's access control decides whether it reaches the
//! planner, exactly as for `shapeservo target set`.
//!
//! The two sides may be one Zenoh session, or two: the cell's (with its login) and one to
//! the ROS 2 network's router (`rmw_zenohd`), which keeps the ROS 2 graph off the cell's
//! access-controlled network.

use std::collections::BTreeMap;

use anyhow::Context;
use shapeservo_protocol::{CellId, FeatureSpecRef, MessageKind, NodeId, Observation, decode, keys, peek_kind};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;

use super::msgs::{self, RosMessage};
use super::rmw_zenoh::{self, EntityKind};
use super::types::{self, RosType};
use crate::target::TargetFile;

/// How the bridge names itself on the ROS 2 side.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BridgeOptions {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The ROS 2 node name.
    pub node: String,
    /// Take targets from ROS 2.
    pub targets: bool,
}

impl BridgeOptions {
    /// A node name ROS 2 accepts (letters, digits and `_`, not starting with a digit) and
    /// a domain id in ROS 2's range (0–232).
    pub fn validate(&self) -> anyhow::Result<()> {
        let valid = self.node.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && self.node.chars().next().is_some_and(|c| !c.is_ascii_digit());
        anyhow::ensure!(valid, "{:?} is not a ROS 2 node name (letters, digits and _, not starting with a digit)", self.node);
        anyhow::ensure!(self.domain <= 232, "ROS 2 domain ids run from 0 to 232, not {}", self.domain);
        Ok(())
    }
}

impl Default for BridgeOptions {
    fn default() -> Self {
        Self { domain: 0, node: "shapeservo_bridge".into(), targets: true }
    }
}

/// What the bridge did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct BridgeSummary {
    /// Samples received from the cell.
    pub received: u64,
    /// ROS 2 messages published.
    pub published: u64,
    /// ROS 2 topics published on.
    pub topics: usize,
    /// Targets from ROS 2 put on the cell.
    pub targets: u64,
    /// Targets from ROS 2 refused (not decodable, wrong length, no observation yet).
    pub refused_targets: u64,
}

/// The ROS 2 topic targets are taken from.
pub fn target_topic(cell: &CellId) -> anyhow::Result<String> {
    Ok(msgs::ros_topic(keys::target(cell)?.as_str(), &["set"]))
}

struct RosPublisher {
    publisher: Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    _token: LivelinessToken,
}

struct Bridge<'a> {
    ros: &'a zenoh::Session,
    options: &'a BridgeOptions,
    zid: String,
    next_id: u64,
    publishers: BTreeMap<String, RosPublisher>,
    spec: Option<FeatureSpecRef>,
    summary: BridgeSummary,
}

const NODE_ID: u64 = 0;

impl Bridge<'_> {
    fn node(&self) -> rmw_zenoh::Node<'_> {
        rmw_zenoh::Node { domain: self.options.domain, zid: &self.zid, id: NODE_ID, name: &self.options.node }
    }

    fn token(&mut self, kind: EntityKind, topic: &str, ros_type: &RosType) -> String {
        self.next_id += 1;
        self.node().entity_token(self.next_id, kind, topic, ros_type)
    }

    async fn publish(&mut self, message: RosMessage) -> anyhow::Result<()> {
        if !self.publishers.contains_key(&message.topic) {
            let key = rmw_zenoh::data_key(self.options.domain, &message.topic, message.ros_type);
            let token_key = self.token(EntityKind::Publisher, &message.topic, message.ros_type);
            let publisher = self
                .ros
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .await
                .map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))?;
            let token = self
                .ros
                .liveliness()
                .declare_token(token_key.clone())
                .await
                .map_err(|e| anyhow::anyhow!("cannot declare {token_key}: {e}"))?;
            let gid = rmw_zenoh::gid(&self.zid, &token_key);
            self.publishers.insert(message.topic.clone(), RosPublisher { publisher, gid, sequence: 0, _token: token });
            self.summary.topics = self.publishers.len();
        }
        let Some(p) = self.publishers.get_mut(&message.topic) else { return Ok(()) };
        p.sequence += 1;
        let stamp = i64::try_from(shapeservo_protocol::now_ns()).unwrap_or(i64::MAX);
        let attachment = rmw_zenoh::attachment(p.sequence, stamp, &p.gid);
        p.publisher
            .put(message.cdr)
            .attachment(attachment.to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("cannot publish on {}: {e}", message.topic))?;
        self.summary.published += 1;
        Ok(())
    }

    /// A target from ROS 2, as the message to put on the cell.
    fn target(&mut self, cdr: &[u8], seq: u64) -> anyhow::Result<shapeservo_protocol::Target> {
        let features = msgs::read_float64_multi_array(cdr).context("not a std_msgs/Float64MultiArray")?;
        let spec = self.spec.context("no observation from the cell yet: the target's feature spec is unknown")?;
        anyhow::ensure!(
            features.len() == spec.dim as usize,
            "{} features, but the cell's feature spec has {}",
            features.len(),
            spec.dim
        );
        let file = TargetFile { feature_spec: spec, features, points: Vec::new(), tolerance: None, frame: shapeservo_protocol::Frame::Camera };
        file.to_message(seq, &NodeId::new("ros2-bridge")?)
    }
}

enum Input {
    Cell(String, Vec<u8>),
    Target(Vec<u8>),
}

/// Bridges `cell` (on `cell_session`) to ROS 2 (on `ros_session`, which may be the same
/// session) until `stop` resolves. `progress` holds the summary so far, updated after each
/// input.
pub async fn run(
    cell_session: &zenoh::Session,
    ros_session: &zenoh::Session,
    cell: &CellId,
    options: &BridgeOptions,
    progress: &tokio::sync::watch::Sender<BridgeSummary>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<BridgeSummary> {
    options.validate()?;
    let zid = ros_session.zid().to_string();
    let node_key = rmw_zenoh::Node { domain: options.domain, zid: &zid, id: NODE_ID, name: &options.node }.token();
    let _node = ros_session
        .liveliness()
        .declare_token(node_key.clone())
        .await
        .map_err(|e| anyhow::anyhow!("cannot declare {node_key}: {e}"))?;
    let (_cell_subscribers, mut from_cell) =
        shapeservo_protocol::session::subscribe_all(cell_session, &crate::record::record_keys(Some(cell))?).await?;
    let (tx, mut from_ros) = tokio::sync::mpsc::unbounded_channel::<Vec<u8>>();
    let mut subscribers = Vec::new();
    let mut bridge = Bridge {
        ros: ros_session,
        options,
        zid,
        next_id: NODE_ID,
        publishers: BTreeMap::new(),
        spec: None,
        summary: BridgeSummary::default(),
    };
    let mut _target_token = None;
    if options.targets {
        let topic = target_topic(cell)?;
        let key = rmw_zenoh::data_key(options.domain, &topic, &types::FLOAT64_MULTI_ARRAY);
        let tx = tx.clone();
        let subscriber = ros_session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let _ = tx.send(s.payload().to_bytes().into_owned());
            })
            .await
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
        subscribers.push(subscriber);
        let token_key = bridge.token(EntityKind::Subscription, &topic, &types::FLOAT64_MULTI_ARRAY);
        let token = ros_session.liveliness().declare_token(token_key.clone()).await;
        _target_token = Some(token.map_err(|e| anyhow::anyhow!("cannot declare {token_key}: {e}"))?);
    }
    drop(tx);
    tokio::pin!(stop);
    let mut target_seq = 0u64;
    loop {
        let input = tokio::select! {
            biased;
            _ = &mut stop => None,
            sample = from_cell.recv() => sample.map(|(key, bytes, _)| Input::Cell(key, bytes)),
            cdr = from_ros.recv(), if options.targets => cdr.map(Input::Target),
        };
        match input {
            None => break,
            Some(Input::Cell(key, bytes)) => {
                bridge.summary.received += 1;
                // An observation is decoded once: for its spec, and for its ROS messages.
                let messages = match peek_kind(&bytes) {
                    Ok(MessageKind::Observation) => match decode::<Observation>(&bytes) {
                        Ok(obs) => {
                            if obs.usable {
                                bridge.spec = Some(obs.feature_spec);
                            }
                            msgs::observation(&key, &obs)
                        }
                        Err(_) => Vec::new(),
                    },
                    _ => msgs::ros_messages(&key, &bytes),
                };
                for message in messages {
                    if let Err(e) = bridge.publish(message).await {
                        tracing::warn!("{e:#}");
                    }
                }
            }
            Some(Input::Target(cdr)) => {
                target_seq += 1;
                match bridge.target(&cdr, target_seq) {
                    Ok(target) => match crate::target::publish(cell_session, cell, &target).await {
                        Ok(()) => bridge.summary.targets += 1,
                        Err(e) => tracing::warn!("{e:#}"),
                    },
                    Err(e) => {
                        tracing::warn!("a target from ROS 2 was refused: {e:#}");
                        bridge.summary.refused_targets += 1;
                    }
                }
            }
        }
        progress.send_replace(bridge.summary.clone());
    }
    Ok(bridge.summary)
}

/// A peer session to a ROS 2 network's router (rmw_zenohd listens on tcp/localhost:7447),
/// with multicast scouting off, as rmw_zenoh's own sessions are.
pub async fn open_ros_session(endpoint: &str) -> anyhow::Result<zenoh::Session> {
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"))
    };
    set(&mut config, "mode", "\"peer\"".into())?;
    set(&mut config, "connect/endpoints", serde_json::to_string(&[endpoint])?)?;
    set(&mut config, "scouting/multicast/enabled", "false".into())?;
    zenoh::open(config).await.map_err(|e| anyhow::anyhow!("cannot reach the ROS 2 router at {endpoint}: {e}"))
}
