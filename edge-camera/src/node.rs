//! The camera edge node: frames in, `Observation`s out on Zenoh.
//!
//! Per frame k: extract → fuse (prior: the predictor's `Prediction` for k if it arrived
//! before its deadline, else the last fused shape) → fit the feature vector s_k with the
//! `shape` crate (§III) → publish `Observation` on `keys::observation(cell, camera)`.
//!
//! The per-frame work is [`CameraPipeline`] (`pipeline.rs`, no network); [`run_node`]
//! wires it to a Zenoh session. Frames come from a
//! [`NodeSource`]: any [`FrameSource`] pulled at the configured rate (the in-process
//! [`SimSource`](crate::SimSource), a [`ReplaySource`](crate::ReplaySource)), or the robot
//! edge's simulated world, rendered here from each `WorldState` on `keys::world(cell)`.
//!
//! Clocks: every frame is stamped with this machine's wall clock when it is captured (a
//! sim or replay frame's own time is replaced), and predictions are stamped when they
//! arrive, so the prediction deadline compares two readings of one clock.
//!
//! When the extraction config names a marker colour, the node also answers marker
//! queries on `keys::marker(cell, camera)` for hand-eye calibration: the gripper marker's
//! centre, located in the next `frames=N` frames it takes in after the query arrives (for
//! `remote-sim`, rendered from the newest world state, which can be a tick older)
//! ([`crate::calibration::locate_marker`]), as a `MarkerReply`.
//!
//! Nothing received is trusted: a `WorldState` or `Prediction` that does not decode, a
//! frame a source fails on, a frame the extractor or fitter rejects, is logged, counted in
//! [`NodeCounters`] and skipped. The node ends only on shutdown, at the end of a finite
//! source, or if its Zenoh declarations fail at start.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use shapeservo_protocol as protocol;
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{CellId, Observation};
use shapeservo_sim::Camera;
use tokio::sync::mpsc;

use crate::{CameraError, FrameSource};

pub use crate::pipeline::{CameraPipeline, NodeConfig, render_world, render_world_state};

/// Where the node's frames come from.
pub enum NodeSource {
    /// A source pulled at `rate_hz`: the in-process sim, a replay, a camera. The frame's
    /// own seq is the observation's seq.
    Frames(Box<dyn FrameSource + Send>),
    /// The robot edge's sim world: each `WorldState` on `keys::world(cell)` is rendered
    /// with this camera, and its `header.seq` (the control tick k) is the observation's seq.
    RemoteSim(Box<Camera>),
}

impl std::fmt::Debug for NodeSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NodeSource::Frames(_) => f.write_str("NodeSource::Frames(..)"),
            NodeSource::RemoteSim(_) => f.write_str("NodeSource::RemoteSim(..)"),
        }
    }
}

/// What the node did, counted as it runs (shared, so tests and logs can read it live).
#[derive(Debug, Default)]
pub struct NodeCounters {
    /// Frames captured (or rendered) and processed.
    pub frames: AtomicU64,
    /// Observations published (usable or not).
    pub published: AtomicU64,
    /// Observations published with `usable = false`.
    pub unusable: AtomicU64,
    /// Frames skipped on an error of the source, the extractor, fusion or the fit.
    pub bad_frames: AtomicU64,
    /// `WorldState` payloads that did not decode or render.
    pub bad_world_states: AtomicU64,
    /// `Prediction` payloads that did not decode or did not fit (wrong N).
    pub bad_predictions: AtomicU64,
    /// Predictions accepted for fusion.
    pub predictions: AtomicU64,
    /// Frames that needed a prior and waited for their prediction, up to its deadline.
    pub prediction_waits: AtomicU64,
    /// Of those, the ones whose prediction came in time.
    pub prediction_waits_met: AtomicU64,
    /// Received messages dropped because the node was behind.
    pub dropped: AtomicU64,
    /// Observations that could not be encoded or put.
    pub publish_errors: AtomicU64,
    /// Woken on every count, for [`NodeCounters::wait_until`].
    changed: tokio::sync::Notify,
}

impl NodeCounters {
    pub fn get(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }

    /// Counts one on `counter`, one of this struct's fields.
    fn bump(&self, counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
        self.changed.notify_waiters();
    }

    /// Waits until `done` holds, checking again after every count, so that a caller (a
    /// test, a supervisor) synchronises on what the node counted rather than on time.
    pub async fn wait_until(&self, done: impl Fn(&Self) -> bool) {
        loop {
            let changed = self.changed.notified();
            tokio::pin!(changed);
            // Registered before the check, so a count between the check and the wait is
            // not missed.
            changed.as_mut().enable();
            if done(self) {
                return;
            }
            changed.await;
        }
    }
}

/// Subscribes to `key` for messages `M` and queues each one that decodes, with its arrival
/// time, for the frame loop. A payload that does not decode is counted in the counter
/// `bad` picks; a message that finds the queue full is counted as dropped (per-tick data
/// that waits is worthless).
async fn queue_decoded<M: protocol::Message + Send + 'static>(
    session: &zenoh::Session,
    key: &zenoh::key_expr::OwnedKeyExpr,
    tx: mpsc::Sender<(M, u64)>,
    counters: &Arc<NodeCounters>,
    bad: fn(&NodeCounters) -> &AtomicU64,
) -> Result<zenoh::pubsub::Subscriber<()>, CameraError> {
    let (queued, faults) = (counters.clone(), counters.clone());
    let shown = key.clone();
    protocol::session::subscribe_decoded::<M, _, _>(
        session,
        key,
        move |message, arrived_ns| {
            if tx.try_send((message, arrived_ns)).is_err() {
                tracing::debug!(key = %shown, kind = ?M::KIND, "queue full; message dropped");
                queued.bump(&queued.dropped);
            }
        },
        move |_| faults.bump(bad(&faults)),
    )
    .await
    .map_err(|e| CameraError::Transport(e.to_string()))
}

/// Why [`run_node`] returned without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeExit {
    Shutdown,
    /// A finite source (a replay) has no more frames.
    EndOfStream,
}

/// Queue depths between Zenoh callbacks and the frame loop. Per-tick data that waits
/// longer than a few ticks is worthless, so a full queue drops (and counts) the newcomer.
const WORLD_QUEUE: usize = 4;
const PREDICTION_QUEUE: usize = 16;

/// Runs the camera node on `session` for `cell` until `shutdown` resolves (or a finite
/// source ends). Subscribes to `keys::prediction(cell)` (and, for
/// [`NodeSource::RemoteSim`], `keys::world(cell)`), publishes on
/// `keys::observation(cell, camera)` (reliable, drop, `DataHigh`, express), and declares
/// the liveliness token `keys::alive(cell, Camera, node_id)`.
pub async fn run_node(
    session: &zenoh::Session,
    cell: &CellId,
    config: &NodeConfig,
    source: NodeSource,
    counters: Arc<NodeCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeExit, CameraError> {
    let pipeline = CameraPipeline::new(config)?;
    let transport = |e: zenoh::Error| CameraError::Transport(e.to_string());
    let key_err = |e: keys::KeyError| CameraError::Protocol(e.to_string());

    let (prediction_tx, mut prediction_rx) = mpsc::channel::<(protocol::Prediction, u64)>(PREDICTION_QUEUE);
    let prediction_key = keys::prediction(cell).map_err(key_err)?;
    let prediction_sub = queue_decoded(session, &prediction_key, prediction_tx, &counters, |c| &c.bad_predictions).await?;

    let (world_tx, mut world_rx) = mpsc::channel::<(protocol::WorldState, u64)>(WORLD_QUEUE);
    let (camera, frames, world_sub) = match source {
        NodeSource::Frames(frames) => (None, Some(frames), None),
        NodeSource::RemoteSim(camera) => {
            let world_key = keys::world(cell).map_err(key_err)?;
            let sub = queue_decoded(session, &world_key, world_tx, &counters, |c| &c.bad_world_states).await?;
            (Some(camera), None, Some(sub))
        }
    };

    let observation_key = keys::observation(cell, &config.camera).map_err(key_err)?;
    let publisher = protocol::session::publisher_for(session, observation_key.clone(), protocol::MessageKind::Observation)
        .await
        .map_err(|e| CameraError::Transport(e.to_string()))?;
    tracing::info!(%cell, camera = %config.camera, node = %config.node_id, key = %observation_key,
        remote_sim = camera.is_some(), rate_hz = config.rate_hz, "camera edge node running");

    let marker_key = keys::marker(cell, &config.camera).map_err(key_err)?;
    let marker = config.extraction.marker.map(|hsv| MarkerSpec {
        hsv,
        min_px: config.extraction.min_marker_px,
        radius_m: config.extraction.marker_radius_m,
    });
    let marker_queryable = match marker {
        Some(_) => Some(session.declare_queryable(&marker_key).await.map_err(transport)?),
        None => None,
    };
    // The token last: a tool that sees this node live can query its marker.
    let token = session
        .liveliness()
        .declare_token(keys::alive(cell, Role::Camera, &config.node_id).map_err(key_err)?)
        .await
        .map_err(transport)?;

    let mut state = LoopState {
        pipeline: Some(pipeline),
        frames,
        camera,
        counters: counters.clone(),
        marker,
        marker_queries: Vec::new(),
        node_id: config.node_id.clone(),
        replies: 0,
    };
    let mut interval = tokio::time::interval(config.period()?);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    let pulled = state.frames.is_some();

    let exit = loop {
        // Shutdown first; predictions before frames, so that one that is already here is
        // offered before the frame it is for.
        tokio::select! {
            biased;
            () = &mut shutdown => break Ok(NodeExit::Shutdown),
            Some((prediction, received_at_ns)) = prediction_rx.recv() => state.offer(&prediction, received_at_ns),
            query = next_query(marker_queryable.as_ref()) => state.ask_marker(query).await,
            _ = interval.tick(), if pulled => {
                state.drain(&mut prediction_rx);
                match state.pull_and_process(&mut prediction_rx).await {
                    Ok(Some(Some(obs))) => publish(&state.counters, &publisher, &obs).await,
                    Ok(Some(None)) => {}
                    Ok(None) => break Ok(NodeExit::EndOfStream),
                    Err(e) => break Err(e),
                }
            }
            Some((mut world, mut captured_at_ns)) = world_rx.recv(), if !pulled => {
                // Latest only: a camera slower than the robot renders the newest world and
                // skips the ones that queued meanwhile, so it never falls behind.
                while let Ok((newer, at)) = world_rx.try_recv() {
                    (world, captured_at_ns) = (newer, at);
                    state.counters.bump(&state.counters.dropped);
                }
                state.drain(&mut prediction_rx);
                match state.render_and_process(world, captured_at_ns, &mut prediction_rx).await {
                    Ok(Some(obs)) => publish(&state.counters, &publisher, &obs).await,
                    Ok(None) => {}
                    Err(e) => break Err(e),
                }
            }
        }
    };

    drop(token);
    if let Some(queryable) = marker_queryable
        && let Err(e) = queryable.undeclare().await
    {
        tracing::warn!(error = %e, "marker queryable undeclare failed");
    }
    if let Some(sub) = world_sub
        && let Err(e) = sub.undeclare().await
    {
        tracing::warn!(error = %e, "world subscriber undeclare failed");
    }
    if let Err(e) = prediction_sub.undeclare().await {
        tracing::warn!(error = %e, "prediction subscriber undeclare failed");
    }
    if let Err(e) = publisher.undeclare().await {
        tracing::warn!(error = %e, "observation publisher undeclare failed");
    }
    tracing::info!(
        frames = NodeCounters::get(&counters.frames),
        published = NodeCounters::get(&counters.published),
        bad_frames = NodeCounters::get(&counters.bad_frames),
        bad_world_states = NodeCounters::get(&counters.bad_world_states),
        bad_predictions = NodeCounters::get(&counters.bad_predictions),
        predictions = NodeCounters::get(&counters.predictions),
        prediction_waits = NodeCounters::get(&counters.prediction_waits),
        prediction_waits_met = NodeCounters::get(&counters.prediction_waits_met),
        "camera edge node stopped"
    );
    exit
}

/// The frame loop's state. The pipeline and the source move onto tokio's blocking pool
/// for each frame (extraction takes milliseconds) and come back with the result.
struct LoopState {
    pipeline: Option<CameraPipeline>,
    frames: Option<Box<dyn FrameSource + Send>>,
    camera: Option<Box<Camera>>,
    counters: Arc<NodeCounters>,
    marker: Option<MarkerSpec>,
    /// Marker queries still collecting frames, oldest first.
    marker_queries: Vec<MarkerQuery>,
    node_id: protocol::NodeId,
    /// Marker replies sent, the replies' seq.
    replies: u64,
}

/// How the gripper marker looks ([`crate::calibration::locate_marker`]'s arguments).
#[derive(Debug, Clone, Copy)]
struct MarkerSpec {
    hsv: crate::HsvRange,
    min_px: usize,
    radius_m: f64,
}

/// The most frames one marker query may ask for.
const MAX_MARKER_FRAMES: u32 = 100;

/// A marker query and what the frames since its arrival showed.
struct MarkerQuery {
    query: zenoh::query::Query,
    wanted: u32,
    looked: u32,
    found: Vec<nalgebra::Point3<f64>>,
    last_error: String,
}

/// The next marker query, or never when the node answers none (or its queryable closed).
async fn next_query(queryable: Option<&zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>>) -> zenoh::query::Query {
    if let Some(queryable) = queryable
        && let Ok(query) = queryable.recv_async().await
    {
        return query;
    }
    std::future::pending().await
}

/// The frames a marker query asks for (`frames=N`, default 1).
fn frames_asked(query: &zenoh::query::Query) -> Result<u32, String> {
    match query.parameters().get("frames") {
        None => Ok(1),
        Some(text) => match text.parse::<u32>() {
            Ok(n) if (1..=MAX_MARKER_FRAMES).contains(&n) => Ok(n),
            _ => Err(format!("frames={text}: ask for 1 to {MAX_MARKER_FRAMES} frames")),
        },
    }
}

fn lost() -> CameraError {
    CameraError::InvalidFrame("the frame pipeline was lost to a panic".into())
}

/// Hands a received prediction to the pipeline; a bad one is logged and counted.
fn offer_to(pipeline: &mut CameraPipeline, counters: &NodeCounters, prediction: &protocol::Prediction, received_at_ns: u64) {
    tracing::debug!(for_seq = prediction.for_seq, received_at_ns, "prediction received");
    match pipeline.offer_prediction(prediction, received_at_ns) {
        Ok(()) => counters.bump(&counters.predictions),
        Err(error) => {
            tracing::warn!(%error, for_seq = prediction.for_seq, "prediction rejected");
            counters.bump(&counters.bad_predictions);
        }
    }
}

type PredictionRx = mpsc::Receiver<(protocol::Prediction, u64)>;

/// A frame between the two halves of the pipeline: its extraction, or the error that
/// ends it.
type Extracted = Result<(u64, u64, crate::Extraction), CameraError>;

impl LoopState {
    /// Takes a marker query: it is answered once it has seen its frames, or at once when
    /// it asks for a number of frames the node does not give.
    async fn ask_marker(&mut self, query: zenoh::query::Query) {
        match frames_asked(&query) {
            Ok(wanted) => self.marker_queries.push(MarkerQuery { query, wanted, looked: 0, found: Vec::new(), last_error: String::new() }),
            Err(reason) => {
                tracing::warn!(%reason, "marker query refused");
                if let Err(e) = query.reply_err(reason).await {
                    tracing::warn!(error = %e, "marker query: the refusal was not sent");
                }
            }
        }
    }

    /// The marker to look for in the next frame, if a query is waiting for one.
    fn marker_wanted(&self) -> Option<MarkerSpec> {
        self.marker.filter(|_| !self.marker_queries.is_empty())
    }

    /// Adds one frame's marker to every waiting query, and answers those that have seen
    /// their frames.
    async fn marker_seen(&mut self, located: Option<Result<nalgebra::Point3<f64>, CameraError>>) {
        let Some(located) = located else { return };
        for q in &mut self.marker_queries {
            q.looked += 1;
            match &located {
                Ok(p) => q.found.push(*p),
                Err(e) => q.last_error = e.to_string(),
            }
        }
        let (done, waiting): (Vec<_>, Vec<_>) = std::mem::take(&mut self.marker_queries).into_iter().partition(|q| q.looked >= q.wanted);
        self.marker_queries = waiting;
        for q in done {
            let (position_m, spread_m) = match crate::calibration::median_and_spread(&q.found) {
                Some((p, spread)) => (Some([p.x, p.y, p.z]), spread),
                None => (None, 0.0),
            };
            let reply = protocol::MarkerReply {
                header: protocol::Header::new(protocol::MessageKind::MarkerReply, self.replies, self.node_id.clone()),
                position_m,
                frames: q.looked,
                found: q.found.len() as u32,
                spread_m,
                message: if q.found.len() as u32 == q.looked { String::new() } else { q.last_error },
            };
            self.replies += 1;
            let sent = match protocol::encode(&reply) {
                Ok(bytes) => q.query.reply(q.query.key_expr().clone(), bytes).await.map_err(|e| e.to_string()),
                Err(e) => Err(e.to_string()),
            };
            if let Err(error) = sent {
                tracing::warn!(%error, "marker reply not sent");
            }
        }
    }

    fn offer(&mut self, prediction: &protocol::Prediction, received_at_ns: u64) {
        if let Some(pipeline) = self.pipeline.as_mut() {
            offer_to(pipeline, &self.counters, prediction, received_at_ns);
        }
    }

    /// The second half of a frame: when it needs a prior and predictions are coming in,
    /// waits for its own prediction until the deadline (taking every prediction that
    /// arrives meanwhile), then fuses, fits and builds the observation on the blocking
    /// pool. The pipeline is back in `self` afterwards, unless a panic took it (`Err`).
    async fn finish(&mut self, mut pipeline: CameraPipeline, extracted: Extracted, rx: &mut PredictionRx) -> Result<Result<Observation, CameraError>, CameraError> {
        let (seq, capture_ns, extraction) = match extracted {
            Ok(e) => e,
            Err(error) => {
                self.pipeline = Some(pipeline);
                return Ok(Err(error));
            }
        };
        if pipeline.awaits_prediction(seq, &extraction) {
            self.counters.bump(&self.counters.prediction_waits);
            let deadline_ns = capture_ns.saturating_add(pipeline.prediction_deadline_ns());
            let until = tokio::time::Instant::now() + Duration::from_nanos(deadline_ns.saturating_sub(protocol::now_ns()));
            while pipeline.awaits_prediction(seq, &extraction) {
                match tokio::time::timeout_at(until, rx.recv()).await {
                    Ok(Some((prediction, received_at_ns))) => offer_to(&mut pipeline, &self.counters, &prediction, received_at_ns),
                    Ok(None) | Err(_) => break,
                }
            }
            if !pipeline.awaits_prediction(seq, &extraction) {
                self.counters.bump(&self.counters.prediction_waits_met);
            }
        }
        let (pipeline, result) = tokio::task::spawn_blocking(move || {
            let result = pipeline.process_extracted(seq, capture_ns, &extraction);
            (pipeline, result)
        })
        .await
        .map_err(|_| lost())?;
        self.pipeline = Some(pipeline);
        Ok(result)
    }

    fn drain(&mut self, rx: &mut mpsc::Receiver<(protocol::Prediction, u64)>) {
        while let Ok((prediction, received_at_ns)) = rx.try_recv() {
            self.offer(&prediction, received_at_ns);
        }
    }

    /// `Ok(None)`: the source ended. `Ok(Some(None))`: this frame was bad and skipped.
    async fn pull_and_process(&mut self, rx: &mut PredictionRx) -> Result<Option<Option<Observation>>, CameraError> {
        let (mut pipeline, mut frames) = match (self.pipeline.take(), self.frames.take()) {
            (Some(p), Some(f)) => (p, f),
            _ => return Err(lost()),
        };
        let marker = self.marker_wanted();
        let joined = tokio::task::spawn_blocking(move || {
            let mut located = None;
            let result = match frames.next_frame() {
                Ok(Some(mut frame)) => {
                    frame.timestamp_ns = protocol::now_ns();
                    located = marker.map(|m| crate::calibration::locate_marker(&frame, &m.hsv, m.min_px, m.radius_m));
                    Ok(Some(pipeline.extract(&frame).map(|e| (frame.seq, frame.timestamp_ns, e))))
                }
                Ok(None) => Ok(None),
                Err(e) => Err(e),
            };
            (pipeline, frames, result, located)
        })
        .await;
        let (pipeline, frames, result, located) = joined.map_err(|_| lost())?;
        self.frames = Some(frames);
        self.marker_seen(located).await;
        match result {
            Ok(None) => {
                self.pipeline = Some(pipeline);
                Ok(None)
            }
            Ok(Some(extracted)) => {
                let processed = self.finish(pipeline, extracted, rx).await?;
                Ok(Some(self.count(processed)))
            }
            Err(error) => {
                self.pipeline = Some(pipeline);
                tracing::warn!(%error, "source failed on a frame; skipped");
                self.counters.bump(&self.counters.bad_frames);
                Ok(Some(None))
            }
        }
    }

    async fn render_and_process(&mut self, world: protocol::WorldState, captured_at_ns: u64, rx: &mut PredictionRx) -> Result<Option<Observation>, CameraError> {
        let (mut pipeline, camera) = match (self.pipeline.take(), self.camera.take()) {
            (Some(p), Some(c)) => (p, c),
            _ => return Err(lost()),
        };
        tracing::debug!(seq = world.header.seq, captured_at_ns, "world state to render");
        let marker = self.marker_wanted();
        let joined = tokio::task::spawn_blocking(move || {
            let seq = world.header.seq;
            let mut located = None;
            let result = render_world_state(&camera, &world, captured_at_ns).map(|frame| {
                located = marker.map(|m| crate::calibration::locate_marker(&frame, &m.hsv, m.min_px, m.radius_m));
                pipeline.extract(&frame).map(|e| (seq, frame.timestamp_ns, e))
            });
            (pipeline, camera, result, located)
        })
        .await;
        let (pipeline, camera, result, located) = joined.map_err(|_| lost())?;
        self.camera = Some(camera);
        self.marker_seen(located).await;
        match result {
            Ok(extracted) => {
                let processed = self.finish(pipeline, extracted, rx).await?;
                Ok(self.count(processed))
            }
            Err(error) => {
                self.pipeline = Some(pipeline);
                tracing::warn!(%error, "world state does not render; skipped");
                self.counters.bump(&self.counters.bad_world_states);
                Ok(None)
            }
        }
    }

    fn count(&self, processed: Result<Observation, CameraError>) -> Option<Observation> {
        self.counters.bump(&self.counters.frames);
        match processed {
            Ok(obs) => Some(obs),
            Err(error) => {
                tracing::warn!(%error, "frame failed; skipped");
                self.counters.bump(&self.counters.bad_frames);
                None
            }
        }
    }
}

/// Encodes and puts one observation; failures are logged and counted.
async fn publish(counters: &NodeCounters, publisher: &zenoh::pubsub::Publisher<'_>, obs: &Observation) {
    let bytes = match protocol::encode(obs) {
        Ok(bytes) => bytes,
        Err(error) => {
            tracing::error!(%error, seq = obs.header.seq, "observation not encodable");
            counters.bump(&counters.publish_errors);
            return;
        }
    };
    match publisher.put(bytes).await {
        Ok(()) => {
            counters.bump(&counters.published);
            if !obs.usable {
                counters.bump(&counters.unusable);
            }
            tracing::debug!(seq = obs.header.seq, usable = obs.usable, filled_from = ?obs.filled_from, "observation published");
        }
        Err(error) => {
            tracing::warn!(%error, seq = obs.header.seq, "observation put failed");
            counters.bump(&counters.publish_errors);
        }
    }
}
