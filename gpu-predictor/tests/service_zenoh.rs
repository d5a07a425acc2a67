//! The predictor service over Zenoh: two peers on loopback (multicast scouting
//! off), untrained N = 16 packages so every step is fast, every await bounded.

use std::sync::Arc;
use std::time::Duration;

use shapeservo_gpu_predictor::node::{ServiceConfig, ServiceCounters, model_info, run_service};
use shapeservo_gpu_predictor::train::untrained;
use shapeservo_gpu_predictor::{PredictInput, Sample, SpnConfig, WorkerOptions};
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{
    ActiveModel, CameraId, CellId, FeatureSpecRef, FilledFrom, Header, MessageKind, ModelAction, ModelReply,
    NodeId, Observation, Prediction, PredictorId, RobotId, RobotMode, RobotState, SafetyCounters,
    VelocityCommand, decode, encode,
};
use tch::Device;
use shapeservo_tests::{open_listening_peer, open_peer, within};
use tokio::sync::oneshot;

const N: usize = 16;
const STEP: Duration = shapeservo_tests::STEP_TIMEOUT;

fn shape(offset: f64) -> Vec<[f64; 3]> {
    (0..N).map(|i| [i as f64 * 0.05, offset, 0.3 - 0.01 * i as f64]).collect()
}

fn package(seed: u64) -> Vec<u8> {
    let canary = Sample {
        input: PredictInput { c_k: shape(0.0), r_k: [0.75, 0.0, 0.15], u_k: [0.01, 0.0, 0.0] },
        c_next: shape(0.001),
    };
    untrained(&SpnConfig::new("centerline", N), canary, seed, Device::Cpu)
        .and_then(|p| p.to_bytes())
        .expect("untrained package")
}

fn node() -> NodeId {
    NodeId::new("test-driver").expect("node id")
}

struct Rig {
    driver: zenoh::Session,
    cell: CellId,
    predictor: PredictorId,
    stop: Option<oneshot::Sender<()>>,
    service: tokio::task::JoinHandle<shapeservo_gpu_predictor::Result<shapeservo_gpu_predictor::node::ServiceSummary>>,
    _service_session: Arc<zenoh::Session>,
}

async fn start(initial: Vec<u8>) -> Rig {
    let (service_session, port) = open_listening_peer("test", &[]).await;
    let service_session = Arc::new(service_session);
    let driver = open_peer("test", None, &[port]).await;
    let cell = CellId::new("c1").expect("cell");
    let predictor = PredictorId::new("gpu-test").expect("predictor id");
    let config = ServiceConfig {
        cells: vec![cell.clone()],
        predictor_id: predictor.clone(),
        node_id: NodeId::new("predictor-1").expect("node id"),
        device: Device::Cpu,
        // The packages are untrained, so any of them may be far worse than another on the
        // canary set: a loose fixed bound lets the swaps through (the registry's own
        // tests check the canary).
        worker: WorkerOptions {
            max_batch: 4,
            warm_up_iterations: 1,
            canary_limit: shapeservo_gpu_predictor::CanaryLimit::Fixed(1.0),
            ..WorkerOptions::default()
        },
    };
    let counters = Arc::new(ServiceCounters::default());
    let (stop, stopped) = oneshot::channel::<()>();
    let service = {
        let (session, counters) = (service_session.clone(), counters.clone());
        tokio::spawn(async move {
            run_service(&session, &initial, config, counters, async {
                let _ = stopped.await;
            })
            .await
        })
    };
    // The liveliness token is declared after warm-up: its arrival means "ready".
    let alive = keys::alive(&cell, Role::Predictor, &NodeId::new("predictor-1").expect("id")).expect("key");
    let tokens = within("liveliness subscriber", driver.liveliness().declare_subscriber(&alive).history(true)).await.expect("liveliness subscriber");
    within("predictor liveliness token", tokens.recv_async()).await.expect("liveliness token");
    drop(tokens);
    Rig { driver, cell, predictor, stop: Some(stop), service, _service_session: service_session }
}

impl Rig {
    async fn stop(mut self) -> shapeservo_gpu_predictor::node::ServiceSummary {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        within("service stops", &mut self.service).await.expect("join").expect("service result")
    }

    /// Puts one tick's three inputs and returns the prediction for it.
    async fn tick(&self, predictions: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>, seq: u64) -> Prediction {
        let cam = CameraId::new("cam").expect("camera id");
        let robot = RobotId::new("arm").expect("robot id");
        let state = RobotState {
            header: Header::new(MessageKind::RobotState, seq, node()),
            robot: robot.clone(),
            mode: RobotMode::Running,
            position_m: [0.75, 0.0, 0.15],
            applied_velocity_mps: [0.0; 3],
            last_command_seq: None,
            safety: SafetyCounters::default(),
            events: Vec::new(),
        };
        let obs = Observation {
            frame: shapeservo_protocol::Frame::Camera,
            header: Header::new(MessageKind::Observation, seq, node()),
            camera: cam.clone(),
            capture_stamp_ns: 0,
            usable: true,
            points: shape(0.0),
            visible: vec![true; N],
            filled_from: FilledFrom::None,
            feature_spec: FeatureSpecRef { hash: 1, dim: 0 },
            features: Vec::new(),
        };
        let cmd = VelocityCommand {
            header: Header::new(MessageKind::VelocityCommand, seq, node()),
            velocity_mps: vec![0.01, 0.0, 0.0],
            valid_until_ns: u64::MAX,
            observation_seq: seq,
        };
        let put = |key: zenoh::key_expr::OwnedKeyExpr, bytes: Vec<u8>| async move {
            within("put", self.driver.put(key, bytes)).await.expect("put");
        };
        put(keys::robot_state(&self.cell, &robot).expect("key"), encode(&state).expect("enc")).await;
        put(keys::observation(&self.cell, &cam).expect("key"), encode(&obs).expect("enc")).await;
        put(keys::command(&self.cell).expect("key"), encode(&cmd).expect("enc")).await;
        let sample = within("prediction", predictions.recv_async()).await.expect("prediction sample");
        decode::<Prediction>(&sample.payload().to_bytes()).expect("prediction decodes")
    }

    /// A model request through the operator's client, as `shapeservo model` sends it.
    async fn request(&self, action: ModelAction) -> ModelReply {
        within("model request", shapeservo_deploy::model::request(&self.driver, &self.predictor, &node(), action, STEP))
            .await
            .expect("the predictor answers")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_predicts_the_next_tick_over_zenoh() {
    let initial = package(1);
    let initial_id = model_info(&initial).expect("info").id;
    let rig = start(initial).await;
    let predictions = rig.driver.declare_subscriber(keys::prediction(&rig.cell).expect("key")).await.expect("sub");

    // A garbage payload on a subscribed key is counted and dropped, not fatal.
    within("bad put", rig.driver.put(keys::command(&rig.cell).expect("key"), vec![1u8, 2, 3])).await.expect("put");

    for seq in [41, 42] {
        let p = rig.tick(&predictions, seq).await;
        assert_eq!(p.from_seq, seq);
        assert_eq!(p.for_seq, seq + 1);
        assert_eq!(p.points.len(), N);
        assert_eq!(p.model, initial_id);
        assert!(p.points.iter().flatten().all(|v| v.is_finite()));
    }
    let summary = rig.stop().await;
    assert_eq!(summary.predictions, 2);
    assert_eq!(summary.bad_payloads, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn push_swaps_corrupt_is_rejected_rollback_restores() {
    let first = package(1);
    let second = package(2);
    let (first_id, second_id) = (model_info(&first).expect("info").id, model_info(&second).expect("info").id);
    assert_ne!(first_id, second_id);
    let rig = start(first.clone()).await;
    let predictions = rig.driver.declare_subscriber(keys::prediction(&rig.cell).expect("key")).await.expect("sub");
    let active = rig.driver.declare_subscriber(keys::model_active(&rig.predictor).expect("key")).await.expect("sub");

    let listed = rig.request(ModelAction::List).await;
    assert!(listed.ok);
    assert_eq!(listed.active.as_ref().map(|m| &m.id), Some(&first_id));
    assert!(listed.previous.is_none());

    let pushed = rig.request(ModelAction::Push { package: second.clone() }).await;
    assert!(pushed.ok, "{}", pushed.message);
    assert_eq!(pushed.active.as_ref().map(|m| &m.id), Some(&second_id));
    assert_eq!(pushed.previous.as_ref().map(|m| &m.id), Some(&first_id));
    let announced = within("active model", active.recv_async()).await.expect("sample");
    let announced = decode::<ActiveModel>(&announced.payload().to_bytes()).expect("decodes");
    assert_eq!(announced.info.id, second_id);
    assert_eq!(announced.device, "cpu");
    assert_eq!(rig.tick(&predictions, 7).await.model, second_id);

    let mut corrupt = first.clone();
    let mid = corrupt.len() / 2;
    corrupt[mid] ^= 0xff;
    let rejected = rig.request(ModelAction::Push { package: corrupt }).await;
    assert!(!rejected.ok);
    assert!(rejected.message.contains("rejected"), "{}", rejected.message);
    assert_eq!(rejected.active.as_ref().map(|m| &m.id), Some(&second_id));
    assert_eq!(rig.tick(&predictions, 8).await.model, second_id, "the old model keeps serving");

    let rolled = rig.request(ModelAction::Rollback).await;
    assert!(rolled.ok, "{}", rolled.message);
    assert_eq!(rolled.active.as_ref().map(|m| &m.id), Some(&first_id));
    let announced = within("active model", active.recv_async()).await.expect("sample");
    assert_eq!(decode::<ActiveModel>(&announced.payload().to_bytes()).expect("decodes").info.id, first_id);
    assert_eq!(rig.tick(&predictions, 9).await.model, first_id);

    let missing = rig.request(ModelAction::Load { path: "/nonexistent/model.spn".into() }).await;
    assert!(!missing.ok);

    let summary = rig.stop().await;
    assert_eq!(summary.swaps, 2);
    assert_eq!(summary.rejected_models, 2);
    assert_eq!(summary.predictions, 3);
}

/// A short version of the load test (`examples/load.rs`): four cells at 30 Hz for three
/// seconds, all answered by one service, none lost to failures.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_service_keeps_up_with_four_cells_at_30_hz() {
    let (service, port) = open_listening_peer("load", &[]).await;
    let service = Arc::new(service);
    let driver = open_peer("load", None, &[port]).await;
    let config = shapeservo_gpu_predictor::load::LoadConfig {
        cells: 4,
        rate_hz: 30.0,
        duration: Duration::from_secs(3),
        n_points: 64,
        device: Device::Cpu,
        max_batch: 16,
    };
    let report = tokio::time::timeout(Duration::from_secs(60), shapeservo_gpu_predictor::load::run(service, driver, &config))
        .await
        .expect("the load run ends")
        .expect("load run");
    println!("{report:?}");
    assert!(report.ticks_sent >= 4 * 60, "{report:?}");
    assert_eq!(report.failures, 0);
    assert!(report.dropped_fraction < 0.2, "{report:?}");
    assert!(report.p50_ms.is_finite() && report.p50_ms < 200.0, "{report:?}");
}
