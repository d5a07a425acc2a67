//! The predictor service on Zenoh: per cell it joins the observation of tick k
//! (c̄_k, already fused by the camera), the latest robot state (r_k) and the
//! planner's command for that tick (u_k), runs the SPN (§IV) through the
//! latest-only [`PredictorHandle`] and publishes ĉ_{k+1} as a `Prediction`.
//! It also serves hot swap: packages on `model/package`, a `model/control`
//! queryable (load, push, rollback, list) and an `ActiveModel` announcement on
//! every swap.

use std::collections::{BTreeMap, BTreeSet};
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::session::{publisher_for, subscribe_decoded};
use shapeservo_protocol::{
    ActiveModel, CellId, FilledFrom, Header, Message, MessageKind, ModelAction, ModelInfo, ModelReply, ModelRequest,
    NodeId, Observation, PredictorId, RobotState, VelocityCommand, decode, encode,
};
use tch::Device;
use tokio::sync::mpsc;
use zenoh::Session;

use crate::dataset::{PredictInput, Sample};
use crate::error::{PredictorError, Result};
use crate::package::{ModelPackage, id_of};
use crate::service::{Compatibility, ModelRegistry, PredictorHandle, WorkerOptions};

/// How many unmatched observations or commands a cell keeps while it waits for
/// the other half of a tick. At 10 Hz this is almost a second of slack.
const MAX_PENDING_PER_CELL: usize = 8;

/// What the service serves and how it names itself.
#[derive(Clone, Debug)]
pub struct ServiceConfig {
    /// Cells to predict for; one subscriber set and one token per cell.
    pub cells: Vec<CellId>,
    /// Names the model keys `shapeservo/predictor/{predictor}/model/*`.
    pub predictor_id: PredictorId,
    /// Sender of every header and the node segment of the liveliness tokens.
    pub node_id: NodeId,
    pub device: Device,
    /// Batch size and warm-up of the worker thread.
    pub worker: WorkerOptions,
}

/// Counters of the service, readable while it runs.
#[derive(Debug, Default)]
pub struct ServiceCounters {
    /// Payloads that failed to decode or validate (dropped).
    pub bad_payloads: AtomicU64,
    /// Observations flagged unusable (skipped: nothing to predict from).
    pub unusable_observations: AtomicU64,
    /// Predictions put on the wire.
    pub predictions: AtomicU64,
    /// Requests replaced by a newer tick of the same cell before they ran.
    pub superseded: AtomicU64,
    /// Inference or publication failures (logged).
    pub failures: AtomicU64,
    /// Successful model swaps and rollbacks.
    pub swaps: AtomicU64,
    /// Rejected model packages and failed control requests.
    pub rejected_models: AtomicU64,
}

impl ServiceCounters {
    fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    /// A plain copy of the counters.
    pub fn snapshot(&self) -> ServiceSummary {
        ServiceSummary {
            bad_payloads: self.bad_payloads.load(Ordering::Relaxed),
            unusable_observations: self.unusable_observations.load(Ordering::Relaxed),
            predictions: self.predictions.load(Ordering::Relaxed),
            superseded: self.superseded.load(Ordering::Relaxed),
            failures: self.failures.load(Ordering::Relaxed),
            swaps: self.swaps.load(Ordering::Relaxed),
            rejected_models: self.rejected_models.load(Ordering::Relaxed),
        }
    }
}

/// The counters when the service stopped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServiceSummary {
    pub bad_payloads: u64,
    pub unusable_observations: u64,
    pub predictions: u64,
    pub superseded: u64,
    pub failures: u64,
    pub swaps: u64,
    pub rejected_models: u64,
}

/// What the wire says about a package: id, weights checksum, kind, N, error.
pub fn model_info(bytes: &[u8]) -> Result<ModelInfo> {
    let package = ModelPackage::from_bytes(bytes)?;
    let id = shapeservo_protocol::ModelId::new(id_of(bytes)).map_err(|e| PredictorError::Protocol(e.to_string()))?;
    let cfg = &package.metadata.config;
    Ok(ModelInfo {
        id,
        sha256: hex::encode(Sha256::digest(&package.weights)),
        object_kind: cfg.object_kind.clone(),
        n_points: u32::try_from(cfg.n_points).map_err(|_| PredictorError::InvalidConfig("N does not fit u32".into()))?,
        validation_error_m: package.metadata.training.validation_mean_point_error_m,
    })
}

fn transport(e: impl std::fmt::Display) -> PredictorError {
    PredictorError::Transport(e.to_string())
}

fn protocol(e: impl std::fmt::Display) -> PredictorError {
    PredictorError::Protocol(e.to_string())
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these locks leaves plain data behind; keep serving.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// One tick whose three inputs have all arrived.
#[derive(Debug)]
struct Job {
    cell: usize,
    seq: u64,
    input: PredictInput,
    since: Instant,
}

/// The per-cell join of observations, commands and the latest robot state.
#[derive(Debug, Default)]
struct CellInbox {
    observations: BTreeMap<u64, Vec<[f64; 3]>>,
    commands: BTreeMap<u64, [f64; 3]>,
    robot: Option<[f64; 3]>,
    /// Observations seen whole (every point visible, nothing filled), by tick.
    clear: BTreeSet<u64>,
    /// The inputs of the last few clear ticks sent to the worker, by tick: with the next
    /// tick's clear observation each makes a true transition for the canary set.
    clear_inputs: BTreeMap<u64, PredictInput>,
}

impl CellInbox {
    /// The newest tick that has an observation, a command and a robot state;
    /// it and everything older are consumed.
    fn take_ready(&mut self) -> Option<(u64, PredictInput)> {
        let r_k = self.robot?;
        let seq = self.commands.keys().rev().find(|s| self.observations.contains_key(s)).copied()?;
        let c_k = self.observations.remove(&seq)?;
        let u_k = self.commands.remove(&seq)?;
        self.observations.retain(|s, _| *s > seq);
        self.commands.retain(|s, _| *s > seq);
        Some((seq, PredictInput { c_k, r_k, u_k }))
    }

    fn trim(&mut self) {
        while self.observations.len() > MAX_PENDING_PER_CELL {
            self.observations.pop_first();
        }
        while self.commands.len() > MAX_PENDING_PER_CELL {
            self.commands.pop_first();
        }
        while self.clear.len() > 2 * MAX_PENDING_PER_CELL {
            self.clear.pop_first();
        }
        while self.clear_inputs.len() > 4 {
            self.clear_inputs.pop_first();
        }
    }

    /// A clear observation of tick `seq`: the transition from tick `seq − 1`, when that
    /// tick was clear too and the arm was commanded to move (a still arm tells nothing).
    fn clear_transition(&mut self, seq: u64, points: &[[f64; 3]]) -> Option<Sample> {
        let input = self.clear_inputs.remove(&seq.checked_sub(1)?)?;
        (input.u_k != [0.0; 3]).then(|| Sample { input, c_next: points.to_vec() })
    }
}

/// Active and previous model as the wire describes them; mirrors the worker's
/// two slots, which only this service changes.
#[derive(Debug)]
struct Models {
    active: ModelInfo,
    previous: Option<ModelInfo>,
}

struct Shared {
    registry: ModelRegistry,
    handle: PredictorHandle,
    models: Mutex<Models>,
    counters: Arc<ServiceCounters>,
    node_id: NodeId,
    device: String,
    reply_seq: AtomicU64,
}

fn decode_or_count<M: Message>(bytes: &[u8], key: &str, counters: &ServiceCounters) -> Option<M> {
    match decode::<M>(bytes) {
        Ok(m) => Some(m),
        Err(error) => {
            ServiceCounters::bump(&counters.bad_payloads);
            tracing::warn!(%key, %error, kind = %M::KIND, "dropping a bad payload");
            None
        }
    }
}

/// Runs the service until `shutdown` resolves: verifies `initial` (a package
/// file's bytes) as the first model, warms it up, declares subscribers,
/// publishers and the queryable, announces the active model, declares one
/// liveliness token per cell, then serves.
pub async fn run_service(
    session: &Session,
    initial: &[u8],
    config: ServiceConfig,
    counters: Arc<ServiceCounters>,
    shutdown: impl Future<Output = ()>,
) -> Result<ServiceSummary> {
    if config.cells.is_empty() {
        return Err(PredictorError::InvalidConfig("the service needs at least one cell".into()));
    }
    let info = model_info(initial)?;
    let package = ModelPackage::from_bytes(initial)?;
    let expected = Compatibility { object_kind: info.object_kind.clone(), n_points: package.metadata.config.n_points };
    let registry = {
        let (bytes, device, worker) = (initial.to_vec(), config.device, config.worker.clone());
        tokio::task::spawn_blocking(move || ModelRegistry::start(&bytes, expected, device, worker))
            .await
            .map_err(|_| PredictorError::WorkerStopped)??
    };
    let handle = registry.handle();
    // Warm the whole request path (queue, batch, reply), not only the network.
    {
        let (handle, input, n) = (handle.clone(), package.metadata.canary.sample.input.clone(), config.worker.warm_up_iterations.max(1));
        tokio::task::spawn_blocking(move || (0..n).try_for_each(|_| handle.predict("warm-up", input.clone()).map(drop)))
            .await
            .map_err(|_| PredictorError::WorkerStopped)??;
    }
    let shared = Arc::new(Shared {
        registry,
        handle,
        models: Mutex::new(Models { active: info, previous: None }),
        counters: counters.clone(),
        node_id: config.node_id.clone(),
        device: format!("{:?}", config.device).to_lowercase(),
        reply_seq: AtomicU64::new(0),
    });

    let (job_tx, mut job_rx) = mpsc::unbounded_channel::<Job>();
    let mut subscribers = Vec::new();
    let mut publishers = Vec::new();
    for (index, cell) in config.cells.iter().enumerate() {
        let inbox = Arc::new(Mutex::new(CellInbox::default()));
        let feed = CellFeed { session, inbox: &inbox, counters: &counters, jobs: &job_tx, cell: index };
        let registry = shared.registry.clone();
        subscribers.push(
            feed.subscribe::<Observation>(keys::observations(cell).map_err(protocol)?, move |inbox, obs, counters| {
                if !obs.usable {
                    ServiceCounters::bump(&counters.unusable_observations);
                    return;
                }
                // What the camera saw whole feeds the canary set: the service's own
                // record of how this cell's objects move, which pushed models are judged on.
                if obs.filled_from == FilledFrom::None && obs.visible.iter().all(|v| *v) {
                    inbox.clear.insert(obs.header.seq);
                    if let Some(sample) = inbox.clear_transition(obs.header.seq, &obs.points) {
                        registry.offer_canary(sample);
                    }
                }
                inbox.observations.insert(obs.header.seq, obs.points);
            })
            .await?,
        );
        subscribers.push(
            feed.subscribe::<VelocityCommand>(keys::command(cell).map_err(protocol)?, |inbox, cmd, _| {
                // Validation already checked three finite components.
                if let Some(u_k) = cmd.velocity() {
                    inbox.commands.insert(cmd.observation_seq, u_k);
                }
            })
            .await?,
        );
        subscribers.push(
            feed.subscribe::<RobotState>(keys::robot_states(cell).map_err(protocol)?, |inbox, state, _| {
                inbox.robot = Some(state.position_m);
            })
            .await?,
        );
        let publisher = publisher_for(session, keys::prediction(cell).map_err(protocol)?, MessageKind::Prediction)
            .await
            .map_err(transport)?;
        publishers.push(Arc::new(publisher));
    }
    drop(job_tx);

    let active_pub = Arc::new(
        publisher_for(session, keys::model_active(&config.predictor_id).map_err(protocol)?, MessageKind::ActiveModel)
            .await
            .map_err(transport)?,
    );
    let package_sub = session
        .declare_subscriber(keys::model_package(&config.predictor_id).map_err(protocol)?)
        .await
        .map_err(transport)?;
    let queryable = session
        .declare_queryable(keys::model_control(&config.predictor_id).map_err(protocol)?)
        .await
        .map_err(transport)?;
    announce(&shared, &active_pub).await;

    let mut tokens = Vec::new();
    for cell in &config.cells {
        let token = session
            .liveliness()
            .declare_token(keys::alive(cell, Role::Predictor, &config.node_id).map_err(protocol)?)
            .await
            .map_err(transport)?;
        tokens.push(token);
    }
    tracing::info!(
        cells = ?config.cells.iter().map(CellId::as_str).collect::<Vec<_>>(),
        predictor = %config.predictor_id, device = %shared.device,
        model = %shared.handle.active_model_id(), "gpu predictor serving"
    );

    // Model operations run beside the dispatch loop: a swap takes a while (verify, canary,
    // warm-up), and ticks that queued up behind it would reach the worker together, where
    // all but the newest would be superseded.
    let model_ops = tokio::spawn(serve_model_operations(shared.clone(), active_pub, package_sub, queryable, counters.clone()));
    tokio::pin!(shutdown);
    // Predictions in flight: reaped as they finish, and waited for at shutdown so that
    // the summary counts every one that was published.
    let mut in_flight = tokio::task::JoinSet::new();
    loop {
        tokio::select! {
            biased;
            () = &mut shutdown => break,
            Some(job) = job_rx.recv() => {
                let Some(publisher) = publishers.get(job.cell).cloned() else { continue };
                let cell = config.cells.get(job.cell).map(|c| c.as_str().to_owned()).unwrap_or_default();
                in_flight.spawn(predict_and_publish(shared.clone(), publisher, cell, job));
            }
            Some(_) = in_flight.join_next(), if !in_flight.is_empty() => {}
        }
    }
    model_ops.abort();

    if tokio::time::timeout(Duration::from_secs(5), async { while in_flight.join_next().await.is_some() {} }).await.is_err() {
        tracing::warn!(left = in_flight.len(), "predictions still in flight after 5 s; not counted");
        in_flight.abort_all();
    }
    for token in tokens {
        if let Err(error) = token.undeclare().await {
            tracing::debug!(%error, "undeclaring a liveliness token");
        }
    }
    for sub in subscribers {
        if let Err(error) = sub.undeclare().await {
            tracing::debug!(%error, "undeclaring a subscriber");
        }
    }
    Ok(counters.snapshot())
}

/// Serves the model keys until both the package subscriber and the queryable close:
/// packages put on the package key, and requests to the control queryable, one at a time.
async fn serve_model_operations(
    shared: Arc<Shared>,
    active_pub: Arc<zenoh::pubsub::Publisher<'static>>,
    package_sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    counters: Arc<ServiceCounters>,
) {
    loop {
        tokio::select! {
            Ok(sample) = package_sub.recv_async() => {
                let key = sample.key_expr().as_str().to_owned();
                if let Some(msg) = decode_or_count::<shapeservo_protocol::ModelPackage>(&sample.payload().to_bytes(), &key, &counters) {
                    tracing::info!(model = %msg.model, bytes = msg.package.len(), "model package received");
                    let reply = install(&shared, msg.package).await;
                    after_model_op(&shared, &active_pub, &reply).await;
                }
            }
            Ok(query) = queryable.recv_async() => {
                let reply = match query.payload().map(|p| p.to_bytes()) {
                    Some(bytes) => match decode::<ModelRequest>(&bytes) {
                        Ok(request) => handle_request(&shared, request.action).await,
                        Err(error) => {
                            ServiceCounters::bump(&counters.bad_payloads);
                            failed(&shared, format!("bad ModelRequest: {error}"))
                        }
                    },
                    None => failed(&shared, "ModelRequest without a payload".into()),
                };
                after_model_op(&shared, &active_pub, &reply).await;
                match encode(&reply) {
                    Ok(bytes) => {
                        if let Err(error) = query.reply(query.key_expr().clone(), bytes).await {
                            tracing::warn!(%error, "replying to a model request");
                        }
                    }
                    Err(error) => tracing::warn!(%error, "encoding a model reply"),
                }
            }
            else => break,
        }
    }
}

/// Where one cell's inputs go: its inbox, the job queue, and the counters.
struct CellFeed<'a> {
    session: &'a zenoh::Session,
    inbox: &'a Arc<Mutex<CellInbox>>,
    counters: &'a Arc<ServiceCounters>,
    jobs: &'a mpsc::UnboundedSender<Job>,
    cell: usize,
}

impl CellFeed<'_> {
    /// Subscribes to `key`: every payload that decodes as `M` is put into the inbox by
    /// `store`, and a tick that is then complete goes to the worker. Bad payloads are
    /// counted and dropped.
    async fn subscribe<M: Message + Send + 'static>(
        &self,
        key: zenoh::key_expr::OwnedKeyExpr,
        store: impl Fn(&mut CellInbox, M, &ServiceCounters) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>> {
        let (inbox, counters, tx, cell) = (self.inbox.clone(), self.counters.clone(), self.jobs.clone(), self.cell);
        let bad = self.counters.clone();
        subscribe_decoded::<M, _, _>(
            self.session,
            &key,
            move |msg, _| {
                let mut inbox = lock(&inbox);
                store(&mut inbox, msg, &counters);
                submit_ready(&mut inbox, cell, &tx);
            },
            move |_| ServiceCounters::bump(&bad.bad_payloads),
        )
        .await
        .map_err(transport)
    }
}

fn submit_ready(inbox: &mut CellInbox, cell: usize, tx: &mpsc::UnboundedSender<Job>) {
    if let Some((seq, input)) = inbox.take_ready() {
        if inbox.clear.contains(&seq) {
            inbox.clear_inputs.insert(seq, input.clone());
        }
        // The receiver is gone only during shutdown; the tick is then moot.
        let _ = tx.send(Job { cell, seq, input, since: Instant::now() });
    }
    inbox.trim();
}

async fn predict_and_publish(
    shared: Arc<Shared>,
    publisher: Arc<zenoh::pubsub::Publisher<'static>>,
    cell: String,
    job: Job,
) {
    let Job { seq, input, since, .. } = job;
    let handle = shared.handle.clone();
    let key = cell.clone();
    let outcome = tokio::task::spawn_blocking(move || handle.predict(&key, input)).await;
    let prediction = match outcome {
        Ok(Ok(p)) => p,
        Ok(Err(PredictorError::Superseded(_))) => {
            ServiceCounters::bump(&shared.counters.superseded);
            return;
        }
        Ok(Err(error)) => {
            ServiceCounters::bump(&shared.counters.failures);
            tracing::warn!(%cell, seq, %error, "prediction failed");
            return;
        }
        Err(error) => {
            ServiceCounters::bump(&shared.counters.failures);
            tracing::warn!(%cell, seq, %error, "prediction task failed");
            return;
        }
    };
    let model = match shapeservo_protocol::ModelId::new(prediction.model_id) {
        Ok(m) => m,
        Err(error) => {
            ServiceCounters::bump(&shared.counters.failures);
            tracing::warn!(%error, "model id is not a wire id");
            return;
        }
    };
    let for_seq = seq.wrapping_add(1);
    let msg = shapeservo_protocol::Prediction {
        frame: shapeservo_protocol::Frame::Camera,
        header: Header::new(MessageKind::Prediction, for_seq, shared.node_id.clone()),
        for_seq,
        from_seq: seq,
        model,
        points: prediction.points,
        latency_us: u64::try_from(since.elapsed().as_micros()).unwrap_or(u64::MAX),
    };
    let sent = match encode(&msg) {
        Ok(bytes) => publisher.put(bytes).await.map_err(transport),
        Err(e) => Err(protocol(e)),
    };
    match sent {
        Ok(()) => ServiceCounters::bump(&shared.counters.predictions),
        Err(error) => {
            ServiceCounters::bump(&shared.counters.failures);
            tracing::warn!(%cell, seq, %error, "publishing a prediction");
        }
    }
}

fn reply(shared: &Shared, ok: bool, message: String) -> ModelReply {
    let models = lock(&shared.models);
    let seq = shared.reply_seq.fetch_add(1, Ordering::Relaxed);
    let mut message = message;
    // The wire caps text; a long libtorch error is cut, never rejected.
    if message.len() > shapeservo_protocol::limits::MAX_TEXT {
        let mut end = shapeservo_protocol::limits::MAX_TEXT;
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        message.truncate(end);
    }
    ModelReply {
        header: Header::new(MessageKind::ModelReply, seq, shared.node_id.clone()),
        ok,
        message,
        active: Some(models.active.clone()),
        previous: models.previous.clone(),
    }
}

fn failed(shared: &Shared, message: String) -> ModelReply {
    ServiceCounters::bump(&shared.counters.rejected_models);
    tracing::warn!(%message, "model request failed");
    reply(shared, false, message)
}

async fn install(shared: &Arc<Shared>, bytes: Vec<u8>) -> ModelReply {
    let info = match model_info(&bytes) {
        Ok(info) => info,
        Err(e) => return failed(shared, format!("package rejected: {e}")),
    };
    let registry = shared.registry.clone();
    match tokio::task::spawn_blocking(move || registry.install(&bytes)).await {
        Ok(Ok(id)) => {
            {
                let mut models = lock(&shared.models);
                let old = std::mem::replace(&mut models.active, info);
                models.previous = Some(old);
            }
            ServiceCounters::bump(&shared.counters.swaps);
            reply(shared, true, format!("model {id} active"))
        }
        Ok(Err(e)) => failed(shared, format!("package rejected: {e}")),
        Err(e) => failed(shared, format!("install task failed: {e}")),
    }
}

async fn handle_request(shared: &Arc<Shared>, action: ModelAction) -> ModelReply {
    match action {
        ModelAction::Load { path } => match tokio::fs::read(&path).await {
            Ok(bytes) => install(shared, bytes).await,
            Err(e) => failed(shared, format!("cannot read {path:?}: {e}")),
        },
        ModelAction::Push { package } => install(shared, package).await,
        ModelAction::Rollback => {
            let registry = shared.registry.clone();
            match tokio::task::spawn_blocking(move || registry.rollback()).await {
                Ok(Ok(id)) => {
                    {
                        let mut models = lock(&shared.models);
                        if let Some(prev) = models.previous.take() {
                            let old = std::mem::replace(&mut models.active, prev);
                            models.previous = Some(old);
                        }
                    }
                    ServiceCounters::bump(&shared.counters.swaps);
                    reply(shared, true, format!("rolled back to model {id}"))
                }
                Ok(Err(e)) => failed(shared, format!("rollback refused: {e}")),
                Err(e) => failed(shared, format!("rollback task failed: {e}")),
            }
        }
        ModelAction::List => reply(shared, true, "models listed".into()),
    }
}

/// Announces the active model after every successful swap or rollback.
async fn after_model_op(shared: &Shared, active_pub: &zenoh::pubsub::Publisher<'static>, reply: &ModelReply) {
    if reply.ok && !reply.message.starts_with("models listed") {
        announce(shared, active_pub).await;
    }
}

async fn announce(shared: &Shared, active_pub: &zenoh::pubsub::Publisher<'static>) {
    let info = lock(&shared.models).active.clone();
    let seq = shared.reply_seq.fetch_add(1, Ordering::Relaxed);
    let msg = ActiveModel {
        header: Header::new(MessageKind::ActiveModel, seq, shared.node_id.clone()),
        info,
        device: shared.device.clone(),
    };
    let sent = match encode(&msg) {
        Ok(bytes) => active_pub.put(bytes).await.map_err(transport),
        Err(e) => Err(protocol(e)),
    };
    if let Err(error) = sent {
        tracing::warn!(%error, "announcing the active model");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inbox_joins_the_newest_complete_tick_and_drops_older_ones() {
        let mut inbox = CellInbox::default();
        inbox.observations.insert(3, vec![[0.0; 3]]);
        inbox.observations.insert(4, vec![[1.0; 3]]);
        inbox.commands.insert(3, [0.1, 0.0, 0.0]);
        assert!(inbox.take_ready().is_none(), "no robot state yet");
        inbox.robot = Some([0.5, 0.0, 0.0]);
        inbox.commands.insert(4, [0.2, 0.0, 0.0]);
        let (seq, input) = inbox.take_ready().expect("tick 4 is complete");
        assert_eq!(seq, 4);
        assert_eq!(input.c_k, vec![[1.0; 3]]);
        assert_eq!(input.u_k, [0.2, 0.0, 0.0]);
        assert_eq!(input.r_k, [0.5, 0.0, 0.0]);
        assert!(inbox.observations.is_empty() && inbox.commands.is_empty(), "tick 3 is stale");
        assert!(inbox.take_ready().is_none());
    }

    #[test]
    fn clear_consecutive_ticks_with_motion_make_canary_transitions() {
        let mut inbox = CellInbox { robot: Some([0.5, 0.0, 0.0]), ..CellInbox::default() };
        let (tx, mut rx) = mpsc::unbounded_channel();
        let tick = |inbox: &mut CellInbox, seq: u64, x: f64, clear: bool, u: [f64; 3]| {
            let points = vec![[x; 3]];
            let sample = if clear {
                inbox.clear.insert(seq);
                inbox.clear_transition(seq, &points)
            } else {
                None
            };
            inbox.observations.insert(seq, points);
            inbox.commands.insert(seq, u);
            submit_ready(inbox, 0, &tx);
            sample
        };
        let u = [0.01, 0.0, 0.0];
        assert!(tick(&mut inbox, 1, 0.0, true, u).is_none(), "no tick before");
        let sample = tick(&mut inbox, 2, 1.0, true, u).expect("ticks 1 and 2 were clear");
        assert_eq!((sample.input.c_k.clone(), sample.c_next.clone(), sample.input.u_k), (vec![[0.0; 3]], vec![[1.0; 3]], u));
        assert!(tick(&mut inbox, 3, 2.0, false, u).is_none(), "tick 3 was covered");
        assert!(tick(&mut inbox, 4, 3.0, true, u).is_none(), "tick 3 was covered, so 3 → 4 is no clear transition");
        assert!(tick(&mut inbox, 5, 4.0, true, [0.0; 3]).is_some(), "4 → 5: tick 4 moved");
        assert!(tick(&mut inbox, 6, 5.0, true, u).is_none(), "5 → 6: the arm was still at tick 5");
        assert_eq!(std::iter::from_fn(|| rx.try_recv().ok()).count(), 6, "every tick still went to the worker");
    }

    #[test]
    fn inbox_keeps_a_bounded_backlog() {
        let mut inbox = CellInbox::default();
        for s in 0..100 {
            inbox.observations.insert(s, Vec::new());
            inbox.trim();
        }
        assert_eq!(inbox.observations.len(), MAX_PENDING_PER_CELL);
        assert_eq!(inbox.observations.keys().next(), Some(&(100 - MAX_PENDING_PER_CELL as u64)));
    }
}
