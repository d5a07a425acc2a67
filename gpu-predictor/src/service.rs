//! The predictor worker: one thread owns the model (tch tensors are not `Sync`),
//! a [`PredictorHandle`] (`Send + Sync + Clone`) queues requests to it, and a
//! [`ModelRegistry`] verifies packages before swapping them in between batches.

use std::collections::{HashMap, VecDeque};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use tch::Device;

use crate::dataset::{PredictInput, Sample, mean_point_error};
use crate::error::{PredictorError, Result};
use crate::package::{ModelId, ModelPackage};
use crate::predictor::Predictor;

/// How far a candidate's mean error on the service's canary set may exceed the serving
/// model's error on the same transitions, by default. A model trained like the serving
/// one lands near 1×; 2× rejects broken and untrained weights. It cannot reject a model
/// that keeps the shape when the serving one does little better (`README.md`).
pub const CANARY_ERROR_FACTOR: f64 = 2.0;

/// The bound a candidate package's error on the service's canary set must meet. The set
/// and the bound belong to the serving side: nothing a package reports about itself (its
/// validation error, its own canary) sets the limit it is judged by.
#[derive(Clone, Debug, PartialEq)]
pub enum CanaryLimit {
    /// At most this multiple of the serving model's error on the same set.
    RelativeToActive(f64),
    /// At most this mean per-point error, m.
    Fixed(f64),
}

impl Default for CanaryLimit {
    fn default() -> Self {
        CanaryLimit::RelativeToActive(CANARY_ERROR_FACTOR)
    }
}

impl CanaryLimit {
    fn validate(&self) -> Result<()> {
        let (CanaryLimit::RelativeToActive(v) | CanaryLimit::Fixed(v)) = self;
        if !(v.is_finite() && *v > 0.0) {
            return Err(PredictorError::InvalidConfig(format!("canary limit {self:?} must be positive and finite")));
        }
        Ok(())
    }
}

/// One answer of the worker.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// ĉ_{k+1}, N points.
    pub points: Vec<[f64; 3]>,
    /// The model that produced it.
    pub model_id: ModelId,
}

/// Worker settings.
#[derive(Clone, Debug)]
pub struct WorkerOptions {
    /// Most cells predicted in one batched forward pass.
    pub max_batch: usize,
    /// Throw-away inferences when a model is installed.
    pub warm_up_iterations: usize,
    /// What a pushed package's error on the canary set may be.
    pub canary_limit: CanaryLimit,
    /// Transitions added to the canary set, beside the starting package's canary (e.g.
    /// held-out samples of the lab's own data).
    pub canary_samples: Vec<Sample>,
}

impl Default for WorkerOptions {
    fn default() -> Self {
        Self { max_batch: 16, warm_up_iterations: 3, canary_limit: CanaryLimit::default(), canary_samples: Vec::new() }
    }
}

struct Pending {
    input: PredictInput,
    reply: mpsc::Sender<Result<Prediction>>,
}

enum Control {
    Swap(Box<Predictor>, mpsc::Sender<Result<ModelId>>),
    Rollback(mpsc::Sender<Result<ModelId>>),
}

#[derive(Default)]
struct Queue {
    /// Latest request per cell; a newer one replaces (and fails) the older.
    pending: HashMap<String, Pending>,
    /// Cells in arrival order, so no cell starves.
    order: VecDeque<String>,
    control: VecDeque<Control>,
    stop: bool,
}

struct Shared {
    queue: Mutex<Queue>,
    wake: Condvar,
    active: Mutex<ModelId>,
}

impl Shared {
    fn lock(&self) -> Result<MutexGuard<'_, Queue>> {
        self.queue.lock().map_err(|_| PredictorError::WorkerStopped)
    }
}

struct Inner {
    shared: Arc<Shared>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        if let Ok(mut q) = self.shared.queue.lock() {
            q.stop = true;
        }
        self.shared.wake.notify_all();
        if let Ok(mut t) = self.thread.lock()
            && let Some(t) = t.take()
        {
            let _ = t.join();
        }
    }
}

/// A cheap, shareable handle to the worker thread that owns the model. The worker
/// stops when the last clone is dropped.
#[derive(Clone)]
pub struct PredictorHandle {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for PredictorHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PredictorHandle").field("active", &self.active_model_id()).finish()
    }
}

/// A request in flight; [`Ticket::wait`] blocks for its answer.
#[derive(Debug)]
pub struct Ticket {
    rx: mpsc::Receiver<Result<Prediction>>,
}

impl Ticket {
    /// The prediction, or `Superseded` if a newer request for the cell replaced it.
    pub fn wait(self) -> Result<Prediction> {
        self.rx.recv().map_err(|_| PredictorError::WorkerStopped)?
    }

    /// Like [`Self::wait`] with a deadline.
    pub fn wait_timeout(self, timeout: Duration) -> Result<Prediction> {
        self.rx.recv_timeout(timeout).map_err(|_| PredictorError::WorkerStopped)?
    }
}

impl PredictorHandle {
    /// Starts the worker thread with `predictor` as the active model.
    pub fn spawn(predictor: Predictor, options: WorkerOptions) -> Result<Self> {
        if options.max_batch == 0 {
            return Err(PredictorError::InvalidConfig("max_batch must be at least 1".into()));
        }
        predictor.warm_up(options.warm_up_iterations)?;
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            wake: Condvar::new(),
            active: Mutex::new(predictor.id().to_string()),
        });
        let worker_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("spn-worker".into())
            .spawn(move || worker(worker_shared, predictor, options))?;
        Ok(Self { inner: Arc::new(Inner { shared, thread: Mutex::new(Some(thread)) }) })
    }

    /// Queues ĉ_{k+1} for `cell`. Latest-only: a request still waiting for the same
    /// cell is answered `Superseded`, so a slow model skips stale ticks.
    pub fn submit(&self, cell: &str, input: PredictInput) -> Result<Ticket> {
        let (tx, rx) = mpsc::channel();
        let shared = &self.inner.shared;
        {
            let mut q = shared.lock()?;
            if q.stop {
                return Err(PredictorError::WorkerStopped);
            }
            let old = q.pending.insert(cell.to_string(), Pending { input, reply: tx });
            match old {
                Some(old) => {
                    let _ = old.reply.send(Err(PredictorError::Superseded(cell.to_string())));
                }
                None => q.order.push_back(cell.to_string()),
            }
        }
        shared.wake.notify_one();
        Ok(Ticket { rx })
    }

    /// Submits and waits.
    pub fn predict(&self, cell: &str, input: PredictInput) -> Result<Prediction> {
        self.submit(cell, input)?.wait()
    }

    /// Id of the model answering requests now.
    pub fn active_model_id(&self) -> ModelId {
        self.inner.shared.active.lock().map(|a| a.clone()).unwrap_or_default()
    }

    fn control(&self, make: impl FnOnce(mpsc::Sender<Result<ModelId>>) -> Control) -> Result<ModelId> {
        let (tx, rx) = mpsc::channel();
        {
            let mut q = self.inner.shared.lock()?;
            if q.stop {
                return Err(PredictorError::WorkerStopped);
            }
            q.control.push_back(make(tx));
        }
        self.inner.shared.wake.notify_one();
        rx.recv().map_err(|_| PredictorError::WorkerStopped)?
    }

    /// Makes `predictor` active between two batches; the old one is kept for rollback.
    /// No checks: use [`ModelRegistry::install`] for packages from outside.
    pub fn swap(&self, predictor: Predictor) -> Result<ModelId> {
        self.control(|tx| Control::Swap(Box::new(predictor), tx))
    }

    /// Swaps the previous model back in (the current one becomes the previous).
    pub fn rollback(&self) -> Result<ModelId> {
        self.control(Control::Rollback)
    }
}

fn worker(shared: Arc<Shared>, mut active: Predictor, options: WorkerOptions) {
    let mut previous: Option<Predictor> = None;
    loop {
        let (controls, batch) = {
            let Ok(mut q) = shared.queue.lock() else { return };
            while !q.stop && q.control.is_empty() && q.order.is_empty() {
                q = match shared.wake.wait(q) {
                    Ok(q) => q,
                    Err(_) => return,
                };
            }
            if q.stop {
                return;
            }
            let controls: Vec<Control> = q.control.drain(..).collect();
            let mut batch = Vec::new();
            while batch.len() < options.max_batch {
                let Some(cell) = q.order.pop_front() else { break };
                if let Some(p) = q.pending.remove(&cell) {
                    batch.push(p);
                }
            }
            (controls, batch)
        };
        // Swaps land strictly between two batches: no request sees half a model.
        for c in controls {
            match c {
                Control::Swap(p, reply) => {
                    let id = p.id().to_string();
                    previous = Some(std::mem::replace(&mut active, *p));
                    set_active(&shared, &id);
                    tracing::info!(model = %id, "spn model swapped in");
                    let _ = reply.send(Ok(id));
                }
                Control::Rollback(reply) => match previous.take() {
                    Some(p) => {
                        let id = p.id().to_string();
                        previous = Some(std::mem::replace(&mut active, p));
                        set_active(&shared, &id);
                        tracing::info!(model = %id, "spn model rolled back");
                        let _ = reply.send(Ok(id));
                    }
                    None => {
                        let _ = reply.send(Err(PredictorError::NoPreviousModel));
                    }
                },
            }
        }
        if batch.is_empty() {
            continue;
        }
        let inputs: Vec<&PredictInput> = batch.iter().map(|p| &p.input).collect();
        match active.predict_refs(&inputs) {
            Ok(outputs) => {
                for (p, points) in batch.iter().zip(outputs) {
                    let _ = p.reply.send(Ok(Prediction { points, model_id: active.id().to_string() }));
                }
            }
            Err(_) => {
                // One bad input must not fail its neighbours: retry one by one.
                for p in &batch {
                    let r = active
                        .predict(&p.input)
                        .map(|points| Prediction { points, model_id: active.id().to_string() });
                    let _ = p.reply.send(r);
                }
            }
        }
    }
}

fn set_active(shared: &Shared, id: &str) {
    if let Ok(mut a) = shared.active.lock() {
        *a = id.to_string();
    }
}

/// What the running service requires of a package.
#[derive(Clone, Debug, PartialEq)]
pub struct Compatibility {
    pub object_kind: String,
    pub n_points: usize,
}

/// Verifies packages and hot-swaps them into a running worker.
#[derive(Debug, Clone)]
pub struct ModelRegistry {
    handle: PredictorHandle,
    expected: Compatibility,
    device: Device,
    warm_up_iterations: usize,
    canary: Arc<CanarySet>,
}

/// The service's own canary transitions and the limit pushed packages must meet on them.
#[derive(Debug)]
struct CanarySet {
    /// The starting package's canary and those given in the options.
    fixed: Vec<Sample>,
    /// Transitions the service saw in its cells: the latest [`LIVE_CANARY_SAMPLES`].
    live: Mutex<LiveCanary>,
    limit: CanaryLimit,
}

/// Live transitions kept for the canary.
pub const LIVE_CANARY_SAMPLES: usize = 32;
/// One offered transition in this many is kept, so that the set spans more of a task
/// than a few consecutive ticks.
pub const LIVE_CANARY_STRIDE: u64 = 5;

#[derive(Debug, Default)]
struct LiveCanary {
    samples: VecDeque<Sample>,
    offered: u64,
}

impl CanarySet {
    fn samples(&self) -> Result<Vec<Sample>> {
        let live = self.live.lock().map_err(|_| PredictorError::WorkerStopped)?;
        Ok(self.fixed.iter().chain(live.samples.iter()).cloned().collect())
    }
}

/// Mean per-point error of `predict` over `samples`; an error if it is not finite.
fn error_on(samples: &[Sample], mut predict: impl FnMut(usize, &PredictInput) -> Result<Vec<[f64; 3]>>) -> Result<f64> {
    let mut total = 0.0;
    for (i, sample) in samples.iter().enumerate() {
        let prediction = predict(i, &sample.input).map_err(|e| PredictorError::CanaryFailed(e.to_string()))?;
        total += mean_point_error(&prediction, &sample.c_next);
    }
    let error = total / samples.len() as f64;
    if !error.is_finite() {
        return Err(PredictorError::CanaryFailed(format!("error {error} on the service's canary set")));
    }
    Ok(error)
}

impl ModelRegistry {
    /// Verifies `initial` and starts a worker serving it. Its canary sample, with
    /// `options.canary_samples`, starts the service's canary set; the transitions the
    /// service then sees join it ([`Self::offer_canary`]).
    pub fn start(initial: &[u8], expected: Compatibility, device: Device, options: WorkerOptions) -> Result<Self> {
        options.canary_limit.validate()?;
        let warm_up_iterations = options.warm_up_iterations;
        let predictor = verify_package(initial, &expected, device)?;
        let mut fixed = vec![predictor.metadata().canary.sample.clone()];
        for sample in &options.canary_samples {
            sample.validate(expected.n_points)?;
            fixed.push(sample.clone());
        }
        let error = error_on(&fixed, |_, input| predictor.predict(input))?;
        tracing::info!(samples = fixed.len(), error_m = error, limit = ?options.canary_limit, "canary set of the service");
        let canary = CanarySet { fixed, live: Mutex::new(LiveCanary::default()), limit: options.canary_limit.clone() };
        let handle = PredictorHandle::spawn(predictor, options)?;
        Ok(Self { handle, expected, device, warm_up_iterations, canary: Arc::new(canary) })
    }

    /// Offers a transition the service saw in one of its cells (c̄_k, r_k and u_k of a
    /// tick, and c̄_{k+1} of the next) for the canary set. One in
    /// [`LIVE_CANARY_STRIDE`] is kept, the latest [`LIVE_CANARY_SAMPLES`] of them.
    /// Returns whether it was kept.
    pub fn offer_canary(&self, sample: Sample) -> bool {
        if sample.validate(self.expected.n_points).is_err() {
            return false;
        }
        let Ok(mut live) = self.canary.live.lock() else { return false };
        live.offered += 1;
        if live.offered % LIVE_CANARY_STRIDE != 1 {
            return false;
        }
        if live.samples.len() == LIVE_CANARY_SAMPLES {
            live.samples.pop_front();
        }
        live.samples.push_back(sample);
        true
    }

    /// How many transitions the canary set holds now.
    pub fn canary_samples(&self) -> usize {
        self.canary.fixed.len() + self.canary.live.lock().map_or(0, |l| l.samples.len())
    }

    /// A handle for predictions; cheap to clone.
    pub fn handle(&self) -> PredictorHandle {
        self.handle.clone()
    }

    /// Checks `bytes` and loads them: checksum, format, kind and N against the
    /// running config, a finite answer on the package's own canary, then its mean error
    /// on the service's canary set against the service's [`CanaryLimit`].
    pub fn verify(&self, bytes: &[u8]) -> Result<Predictor> {
        let predictor = verify_package(bytes, &self.expected, self.device)?;
        let samples = self.canary.samples()?;
        let error = error_on(&samples, |_, input| predictor.predict(input))?;
        let limit = match self.canary.limit {
            CanaryLimit::Fixed(bound) => bound,
            CanaryLimit::RelativeToActive(factor) => {
                // The serving model on the same transitions, through the worker (under
                // names of their own, so that no cell's request is superseded).
                let serving = error_on(&samples, |i, input| self.handle.predict(&format!("canary-{i}"), input.clone()).map(|p| p.points))?;
                // A floor keeps a perfectly fitted model (error ≈ 0) from failing on rounding.
                factor * serving.max(1e-6)
            }
        };
        tracing::info!(error_m = error, limit_m = limit, samples = samples.len(), "canary of a pushed package");
        if error > limit {
            return Err(PredictorError::CanaryFailed(format!(
                "error {error:.3e} m on the service's {} canary transitions exceeds the limit {limit:.3e} m ({:?})",
                samples.len(),
                self.canary.limit
            )));
        }
        Ok(predictor)
    }

    /// Verifies, warms up and swaps in a package. On any error the old model keeps
    /// serving and the error says why.
    pub fn install(&self, bytes: &[u8]) -> Result<ModelId> {
        let predictor = self.verify(bytes).inspect_err(|e| tracing::warn!(error = %e, "spn package rejected"))?;
        predictor.warm_up(self.warm_up_iterations)?;
        self.handle.swap(predictor)
    }

    /// Goes back to the model that served before the last swap.
    pub fn rollback(&self) -> Result<ModelId> {
        self.handle.rollback()
    }

    pub fn active_model_id(&self) -> ModelId {
        self.handle.active_model_id()
    }
}

fn verify_package(bytes: &[u8], expected: &Compatibility, device: Device) -> Result<Predictor> {
    let package = ModelPackage::from_bytes(bytes)?;
    let cfg = &package.metadata.config;
    if cfg.object_kind != expected.object_kind {
        return Err(PredictorError::Incompatible(format!(
            "package is for object kind {:?}, the service runs {:?}",
            cfg.object_kind, expected.object_kind
        )));
    }
    if cfg.n_points != expected.n_points {
        return Err(PredictorError::Incompatible(format!(
            "package has N = {}, the service runs N = {}",
            cfg.n_points, expected.n_points
        )));
    }
    let predictor = Predictor::from_package(&package, device)?;
    // The package's own canary only shows that its weights give finite answers here.
    predictor.canary_error().map_err(|e| PredictorError::CanaryFailed(e.to_string()))?;
    Ok(predictor)
}
