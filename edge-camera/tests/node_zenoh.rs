//! The camera edge node on Zenoh: two peer sessions on loopback
//! (`tcp/127.0.0.1:<free port>`, multicast scouting off), the node on one, the test
//! playing the robot edge's sim world, the predictor and the planner on the other.
//! Every await is bounded by a timeout.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Point3, Vector3};
use shapeservo_edge_camera::node::{NodeConfig, NodeCounters, NodeExit, NodeSource, run_node};
use shapeservo_edge_camera::{CameraError, ExtractionConfig, HsvRange, ShapeSpec, SimSource};
use shapeservo_protocol::{
    CellId, FilledFrom, Header, MessageKind, ModelId, NodeId, Observation, Prediction, SimObject, WorldState, decode,
    encode, keys,
};
use shapeservo_sim::{Camera, ObjectKind, OccluderState, Scenario, World};
use shapeservo_tests::{open_listening_peer, open_peer, within};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// The bound for any single await.
const N: usize = 32;

/// The sim's blue tube and green gripper marker, N points on the tube's axis.
fn config(rate_hz: f64) -> NodeConfig {
    NodeConfig {
        rate_hz,
        extraction: ExtractionConfig {
            shape: ShapeSpec::Centerline { num_points: N },
            object: HsvRange { h_min: 100, h_max: 122, s_min: 140, s_max: 255, v_min: 90, v_max: 255 },
            marker: Some(HsvRange { h_min: 52, h_max: 76, s_min: 110, s_max: 255, v_min: 60, v_max: 255 }),
            min_object_px: 150,
            surface_offset_m: 0.005,
            ..ExtractionConfig::default()
        },
        ..NodeConfig::default()
    }
}

struct Harness {
    test_session: zenoh::Session,
    observations: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    counters: Arc<NodeCounters>,
    stop: Option<oneshot::Sender<()>>,
    node: Option<JoinHandle<Result<NodeExit, CameraError>>>,
    cell: CellId,
}

impl Harness {
    async fn start(cell: &str, config: NodeConfig, source: NodeSource) -> Harness {
        let cell = CellId::new(cell).unwrap();
        let (test_session, port) = open_listening_peer(cell.as_str(), &[]).await;
        let obs_key = keys::observation(&cell, &config.camera).unwrap();
        let observations = within("declare observation subscriber", test_session.declare_subscriber(obs_key).into_future())
            .await
            .unwrap();
        let node_session = open_peer(cell.as_str(), None, &[port]).await;
        let counters = Arc::new(NodeCounters::default());
        let (stop, stopped) = oneshot::channel::<()>();
        let node = {
            let (cell, counters) = (cell.clone(), counters.clone());
            tokio::spawn(async move {
                let shutdown = async {
                    let _ = stopped.await;
                };
                let exit = run_node(&node_session, &cell, &config, source, counters, shutdown).await;
                let _ = node_session.close().await;
                exit
            })
        };
        // The node is up once its liveliness token is seen from the test's side.
        let alive = keys::alive_role(&cell, keys::Role::Camera).unwrap();
        // With history, a token declared before this subscriber is delivered too.
        let tokens =
            within("liveliness subscriber", test_session.liveliness().declare_subscriber(&alive).history(true).into_future())
                .await
                .unwrap();
        loop {
            let token = within("camera node alive", tokens.recv_async()).await.expect("liveliness subscriber closed");
            if token.kind() == zenoh::sample::SampleKind::Put {
                break;
            }
        }
        Harness { test_session, observations, counters, stop: Some(stop), node: Some(node), cell }
    }

    async fn next_observation(&self) -> Observation {
        let sample = within("next observation", self.observations.recv_async()).await.unwrap();
        decode::<Observation>(&sample.payload().to_bytes()).unwrap()
    }

    /// A publisher on `key` that already reaches the node's subscriber.
    async fn matched_publisher(&self, key: zenoh::key_expr::OwnedKeyExpr) -> zenoh::pubsub::Publisher<'static> {
        shapeservo_tests::matched_publisher(&self.test_session, key).await
    }

    async fn stop(mut self) -> NodeExit {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        let node = self.node.take().unwrap();
        let exit = within("node shutdown", node).await.unwrap().unwrap();
        let _ = within("close test session", self.test_session.close().into_future()).await;
        exit
    }
}

fn cable() -> Scenario {
    let mut scenario = Scenario::default_for(ObjectKind::Cable);
    scenario.sample_points = N;
    scenario
}

fn world_state(world: &World, seq: u64) -> WorldState {
    let snapshot = world.snapshot();
    let g = snapshot.gripper_m;
    WorldState {
        header: Header::new(MessageKind::WorldState, seq, NodeId::new("sim-world").unwrap()),
        object: SimObject::Cable,
        sim_time_s: world.time_s(),
        snapshot: postcard::to_stdvec(&snapshot).unwrap(),
        gripper_m: [g.x, g.y, g.z],
        nodes: snapshot.nodes_m.iter().map(|p| [p.x, p.y, p.z]).collect(),
        workspace_violation: false,
    }
}

/// Mean distance of the observation's points to the true cable axis (camera frame).
fn mean_error_m(obs: &Observation, world: &World) -> f64 {
    let dense = world.object_points_camera(1000).unwrap();
    let dist = |p: &[f64; 3]| {
        let p = Point3::new(p[0], p[1], p[2]);
        dense.iter().map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min)
    };
    obs.points.iter().map(dist).sum::<f64>() / obs.points.len() as f64
}

/// A cardboard occluder over 30 % of the cable, 40 % of the way to the camera.
fn occluder_over_cable(world: &World, camera: &Camera) -> OccluderState {
    let eye = camera.extrinsics().optical_center_world();
    let points = world.object_points(64).unwrap();
    let at = points[points.len() * 55 / 100];
    let center = at + (eye - at) * 0.4;
    OccluderState::facing(center, &eye, 0.075, 0.075)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_process_sim_publishes_n_points_at_the_configured_rate() {
    let rate_hz = 5.0;
    let mut source = SimSource::new(&cable(), 1.0 / rate_hz, None).unwrap();
    source.set_velocity(Vector3::new(0.01, 0.0, 0.0));
    let h = Harness::start("cam-a", config(rate_hz), NodeSource::Frames(Box::new(source))).await;
    let first = h.next_observation().await;
    let start = Instant::now();
    let mut last_seq = first.header.seq;
    let mut count = 0;
    let mut stamps = vec![first.capture_stamp_ns];
    while start.elapsed() < Duration::from_secs(2) {
        let obs = h.next_observation().await;
        assert!(obs.header.seq > last_seq, "seq {} after {}", obs.header.seq, last_seq);
        last_seq = obs.header.seq;
        assert!(obs.usable, "sim frame {} unusable", obs.header.seq);
        assert_eq!(obs.points.len(), N);
        assert_eq!(obs.visible.len(), N);
        assert_eq!(obs.filled_from, FilledFrom::None);
        assert_eq!(obs.features.len(), obs.feature_spec.dim as usize);
        // Table 3 centerline: LSM Bernstein of order 5, 3 × 6 coefficients.
        assert_eq!(obs.feature_spec.dim, 18);
        stamps.push(obs.capture_stamp_ns);
        count += 1;
    }
    let span_s = (stamps[stamps.len() - 1] - stamps[0]) as f64 * 1e-9;
    let measured_hz = (stamps.len() - 1) as f64 / span_s;
    assert!((0.6 * rate_hz..=1.2 * rate_hz).contains(&measured_hz), "{count} frames, {measured_hz:.2} Hz for {rate_hz} Hz");
    assert_eq!(NodeCounters::get(&h.counters.bad_frames), 0);
    assert_eq!(h.stop().await, NodeExit::Shutdown);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn remote_sim_observations_carry_the_world_state_seq() {
    let scenario = cable();
    let camera = Camera::new(&scenario).unwrap();
    let h = Harness::start("cam-b", config(10.0), NodeSource::RemoteSim(Box::new(camera))).await;
    let world_pub = h.matched_publisher(keys::world(&h.cell).unwrap()).await;
    let mut world = World::new(&scenario).unwrap();
    for seq in 100..104_u64 {
        world.step(Vector3::new(0.01, 0.0, 0.005), 0.1).unwrap();
        within("put world", world_pub.put(encode(&world_state(&world, seq)).unwrap()).into_future()).await.unwrap();
        let obs = h.next_observation().await;
        assert_eq!(obs.header.seq, seq);
        assert!(obs.usable);
        assert_eq!(obs.points.len(), N);
        assert_eq!(obs.filled_from, FilledFrom::None);
        let err = mean_error_m(&obs, &world);
        assert!(err < 0.003, "tick {seq}: mean distance to the true axis {err} m");
    }
    assert_eq!(NodeCounters::get(&h.counters.bad_world_states), 0);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_world_states_are_counted_and_skipped() {
    let scenario = cable();
    let camera = Camera::new(&scenario).unwrap();
    let h = Harness::start("cam-c", config(10.0), NodeSource::RemoteSim(Box::new(camera))).await;
    let world_pub = h.matched_publisher(keys::world(&h.cell).unwrap()).await;
    let world = World::new(&scenario).unwrap();
    // Not a message at all.
    within("put garbage", world_pub.put(vec![0xde_u8, 0xad, 0xbe, 0xef]).into_future()).await.unwrap();
    // A valid message whose snapshot is not a WorldSnapshot.
    let mut bad = world_state(&world, 7);
    bad.snapshot = vec![0xff; 40];
    within("put bad snapshot", world_pub.put(encode(&bad).unwrap()).into_future()).await.unwrap();
    // World states are latest-only: a newer one sent now could supersede the bad one
    // before it is rendered, so wait until it has been tried.
    within("the bad snapshot is counted", h.counters.wait_until(|c| NodeCounters::get(&c.bad_world_states) >= 2)).await;
    within("put good", world_pub.put(encode(&world_state(&world, 8)).unwrap()).into_future()).await.unwrap();
    let obs = h.next_observation().await;
    assert_eq!(obs.header.seq, 8, "the bad ones produce no observation");
    assert!(obs.usable);
    assert_eq!(NodeCounters::get(&h.counters.bad_world_states), 2);
    // The node counts an observation once its put has returned, which on loopback can be
    // after the subscriber here already has it.
    within("the observation is counted", h.counters.wait_until(|c| NodeCounters::get(&c.published) >= 1)).await;
    assert_eq!(NodeCounters::get(&h.counters.published), 1, "one observation, for the good world state");
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_covered_frame_waits_for_its_prediction_until_the_deadline() {
    let scenario = cable();
    let camera = Camera::new(&scenario).unwrap();
    let occluder = occluder_over_cable(&World::new(&scenario).unwrap(), &camera);
    // A deadline long enough that the test's own put always makes it.
    let mut config = config(10.0);
    config.fusion.prediction_deadline_ns = 30_000_000_000;
    let h = Harness::start("cam-w", config, NodeSource::RemoteSim(Box::new(camera))).await;
    let world_pub = h.matched_publisher(keys::world(&h.cell).unwrap()).await;
    let prediction_pub = h.matched_publisher(keys::prediction(&h.cell).unwrap()).await;
    let mut world = World::new(&scenario).unwrap();
    let model = ModelId::new("spn-test").unwrap();
    let prediction = |world: &World, for_seq: u64| Prediction {
        frame: shapeservo_protocol::Frame::Camera,
        header: Header::new(MessageKind::Prediction, for_seq, NodeId::new("predictor").unwrap()),
        for_seq,
        from_seq: for_seq - 1,
        model: model.clone(),
        points: world.object_points_camera(N).unwrap().iter().map(|p| [p.x, p.y, p.z]).collect(),
        latency_us: 1_000,
    };

    // Predictions are coming in: one for frame 1, which is clear and needs none.
    within("put prediction 1", prediction_pub.put(encode(&prediction(&world, 1)).unwrap()).into_future()).await.unwrap();
    within("prediction 1 reaches the node", h.counters.wait_until(|c| NodeCounters::get(&c.predictions) > 0)).await;
    within("put world 1", world_pub.put(encode(&world_state(&world, 1)).unwrap()).into_future()).await.unwrap();
    let clear = h.next_observation().await;
    assert_eq!((clear.header.seq, clear.filled_from.clone()), (1, FilledFrom::None));
    assert_eq!(NodeCounters::get(&h.counters.prediction_waits), 0, "a clear frame waited");

    // Frame 2 is covered and comes before its prediction: the node waits for it.
    world.step(Vector3::new(0.005, 0.0, 0.0), 0.1).unwrap();
    world.set_occluder_state(occluder);
    within("put world 2", world_pub.put(encode(&world_state(&world, 2)).unwrap()).into_future()).await.unwrap();
    within("the node waits for prediction 2", h.counters.wait_until(|c| NodeCounters::get(&c.prediction_waits) > 0)).await;
    within("put prediction 2", prediction_pub.put(encode(&prediction(&world, 2)).unwrap()).into_future()).await.unwrap();
    let filled = h.next_observation().await;
    assert_eq!(filled.header.seq, 2);
    assert_eq!(filled.filled_from, FilledFrom::Prediction { model, seq: 2 });
    assert!(filled.visible.iter().any(|v| !*v));
    assert_eq!(NodeCounters::get(&h.counters.prediction_waits_met), 1);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timely_prediction_fills_the_occluded_part_and_none_means_hold() {
    let scenario = cable();
    let camera = Camera::new(&scenario).unwrap();
    let occluder = occluder_over_cable(&World::new(&scenario).unwrap(), &camera);
    let h = Harness::start("cam-d", config(10.0), NodeSource::RemoteSim(Box::new(camera))).await;
    let world_pub = h.matched_publisher(keys::world(&h.cell).unwrap()).await;
    let prediction_pub = h.matched_publisher(keys::prediction(&h.cell).unwrap()).await;
    let mut world = World::new(&scenario).unwrap();
    let u = Vector3::new(0.005, 0.0, 0.0);

    // Tick 1, in the clear: the hold prior.
    within("put world 1", world_pub.put(encode(&world_state(&world, 1)).unwrap()).into_future()).await.unwrap();
    let clear = h.next_observation().await;
    assert_eq!((clear.header.seq, clear.filled_from.clone()), (1, FilledFrom::None));

    // The predictor's ĉ_2, made from tick 1, arrives before frame 2 (here: the truth).
    world.step(u, 0.1).unwrap();
    world.set_occluder_state(occluder.clone());
    let model = ModelId::new("spn-test").unwrap();
    let prediction = Prediction {
        frame: shapeservo_protocol::Frame::Camera,
        header: Header::new(MessageKind::Prediction, 1, NodeId::new("predictor").unwrap()),
        for_seq: 2,
        from_seq: 1,
        model: model.clone(),
        points: world.object_points_camera(N).unwrap().iter().map(|p| [p.x, p.y, p.z]).collect(),
        latency_us: 1_000,
    };
    within("put prediction", prediction_pub.put(encode(&prediction).unwrap()).into_future()).await.unwrap();
    within("the prediction reaches the node", h.counters.wait_until(|c| NodeCounters::get(&c.predictions) > 0)).await;
    within("put world 2", world_pub.put(encode(&world_state(&world, 2)).unwrap()).into_future()).await.unwrap();
    let filled = h.next_observation().await;
    assert_eq!(filled.header.seq, 2);
    assert!(filled.usable);
    assert_eq!(filled.filled_from, FilledFrom::Prediction { model, seq: 2 });
    let hidden = filled.visible.iter().filter(|v| !**v).count();
    assert!(hidden >= N / 10, "only {hidden} of {N} points hidden");
    let err = mean_error_m(&filled, &world);
    assert!(err < 0.004, "filled from the true shape, still {err} m off");

    // Tick 3, still occluded, and no prediction for it: the last shape is held.
    world.step(u, 0.1).unwrap();
    world.set_occluder_state(occluder);
    within("put world 3", world_pub.put(encode(&world_state(&world, 3)).unwrap()).into_future()).await.unwrap();
    let held = h.next_observation().await;
    assert_eq!(held.header.seq, 3);
    assert!(held.usable);
    assert_eq!(held.filled_from, FilledFrom::Hold);
    assert!(held.visible.iter().any(|v| !*v));
    assert_eq!(NodeCounters::get(&h.counters.bad_predictions), 0);
    h.stop().await;
}
