//! The live view saved to an .rrd file and read back: every entity is there, with the
//! values of the messages that made it, and garbage is counted and skipped.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::io::BufReader;

use nalgebra::{Point3, Vector3};
use re_chunk::Chunk;
use re_log_types::LogMsg;
use shapeservo_viz::rerun::archetypes::{LineStrips3D, Mesh3D, Points3D, Scalars, TextLog};
use shapeservo_viz::rerun::components::{Color, LineStrip3D, Position3D, Scalar, Text};
use shapeservo_viz::rerun::ComponentDescriptor;
use shapeservo_protocol::{self as protocol, FilledFrom, Header, MessageKind, ModelId, NodeId, SafetyEvent, SimObject, samples};
use shapeservo_sim::{ObjectKind, OccluderState, Scenario, World};
use shapeservo_viz::{LiveView, Output, ViewOptions, paths};

const N: usize = 32;

/// Every chunk of an .rrd file, by entity path.
fn read_rrd(path: &std::path::Path) -> BTreeMap<String, Vec<Chunk>> {
    let file = std::fs::File::open(path).expect("rrd written");
    let mut chunks: BTreeMap<String, Vec<Chunk>> = BTreeMap::new();
    for msg in re_log_encoding::DecoderApp::decode_eager(BufReader::new(file)).expect("rrd header") {
        if let LogMsg::ArrowMsg(_, arrow) = msg.expect("rrd message") {
            let chunk = Chunk::from_arrow_msg(&arrow).expect("chunk");
            chunks.entry(chunk.entity_path().to_string().trim_start_matches('/').to_owned()).or_default().push(chunk);
        }
    }
    chunks
}

/// Each logged row of `component` at `entity`, in file order.
fn rows<C: shapeservo_viz::rerun::Component>(chunks: &BTreeMap<String, Vec<Chunk>>, entity: &str, descriptor: ComponentDescriptor) -> Vec<Vec<C>> {
    let mut out = Vec::new();
    for chunk in chunks.get(entity).map(Vec::as_slice).unwrap_or_default() {
        for row in 0..chunk.num_rows() {
            if let Some(batch) = chunk.component_batch::<C>(descriptor.component, row) {
                out.push(batch.expect("component decodes"));
            }
        }
    }
    out
}

struct Cell {
    world: World,
    payloads: Vec<Vec<u8>>,
    observation: protocol::Observation,
    hidden: usize,
}

fn header(kind: MessageKind, seq: u64) -> Header {
    Header { stamp_ns: 1_700_000_000_000_000_000 + seq * 100_000_000, ..Header::new(kind, seq, NodeId::new("test").unwrap()) }
}

/// One tick of a sim cable with an occluder in front of it, as the cell's messages.
fn cell() -> Cell {
    let scenario = Scenario::default_for(ObjectKind::Cable);
    let mut world = World::new(&scenario).unwrap();
    world.step(Vector3::new(0.005, 0.0, 0.0), 0.1).unwrap();
    let eye = Point3::from(scenario.camera.position_m);
    let middle = world.object_points(3).unwrap()[1];
    let occluder = OccluderState::facing(middle + (eye - middle) * 0.4, &eye, 0.05, 0.05);
    world.set_occluder_state(occluder);
    let snapshot = world.snapshot();
    let tick = 7;
    let world_state = protocol::WorldState {
        header: header(MessageKind::WorldState, tick),
        object: SimObject::Cable,
        sim_time_s: world.time_s(),
        snapshot: postcard::to_stdvec(&snapshot).unwrap(),
        gripper_m: snapshot.gripper_m.coords.into(),
        nodes: snapshot.nodes_m.iter().map(|p| p.coords.into()).collect(),
        workspace_violation: false,
    };
    let truth = world.object_points_camera(N).unwrap();
    let hidden = 10;
    let mut observation = samples::observation(N, 1);
    observation.header = header(MessageKind::Observation, tick);
    observation.points = truth.iter().map(|p| p.coords.into()).collect();
    observation.visible = (0..N).map(|i| !(11..11 + hidden).contains(&i)).collect();
    observation.filled_from = FilledFrom::Prediction { model: ModelId::new("spn-a").unwrap(), seq: tick };
    let mut prediction = samples::prediction(N);
    prediction.header = header(MessageKind::Prediction, tick - 1);
    prediction.for_seq = tick;
    prediction.from_seq = tick - 1;
    prediction.points = observation.points.iter().map(|p| [p[0] + 0.001, p[1], p[2]]).collect();
    let mut target = samples::target(1);
    target.header = header(MessageKind::Target, 1);
    target.points = observation.points.iter().map(|p| [p[0], p[1] - 0.02, p[2]]).collect();
    let mut status = samples::planner_status();
    status.header = header(MessageKind::PlannerStatus, tick);
    status.error_norm = Some(0.0425);
    status.q3 = 0.125;
    let mut state = samples::robot_state();
    state.header = header(MessageKind::RobotState, tick);
    state.position_m = [0.41, 0.02, 0.33];
    let mut command = samples::velocity_command();
    command.header = header(MessageKind::VelocityCommand, tick);
    command.velocity_mps = vec![0.004, -0.002, 0.001];
    let payloads = vec![
        protocol::encode(&target).unwrap(),
        protocol::encode(&world_state).unwrap(),
        protocol::encode(&prediction).unwrap(),
        protocol::encode(&observation).unwrap(),
        protocol::encode(&state).unwrap(),
        protocol::encode(&command).unwrap(),
        protocol::encode(&status).unwrap(),
        protocol::encode(&samples::active_model()).unwrap(),
        protocol::encode(&samples::sim_occluder()).unwrap(),
    ];
    Cell { world, payloads, observation, hidden }
}

#[test]
fn a_saved_view_holds_every_entity_with_the_messages_values() {
    let dir = std::env::temp_dir().join(format!("shapeservo-viz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("view.rrd");
    let cell = cell();
    {
        let rec = shapeservo_viz::open("test-cell", &Output::Save(path.clone())).unwrap();
        let mut view = LiveView::new(rec, ViewOptions::default()).unwrap();
        for payload in &cell.payloads {
            view.on_wire(payload).unwrap();
        }
        let counts = view.counts();
        assert_eq!(counts.logged, 8);
        assert_eq!(counts.ignored, 1, "the occluder command has nothing to draw");
        assert_eq!(counts.undecodable, 0);
        assert_eq!(counts.fit_failures, 0);
        view.recording().flush_blocking().unwrap();
    }
    let chunks = read_rrd(&path);
    for entity in [
        paths::OBSERVED,
        paths::FIT,
        paths::PREDICTION,
        paths::TARGET,
        paths::TRUTH,
        paths::GRIPPER,
        paths::OCCLUDER,
        paths::ERROR,
        paths::Q3,
        paths::VISIBLE,
        paths::R[0],
        paths::U[2],
        paths::LOG,
    ] {
        assert!(chunks.contains_key(entity), "{entity} missing; have {:?}", chunks.keys().collect::<Vec<_>>());
    }

    // The observed points, coloured by visibility: blue where seen, orange where predicted.
    let observed = rows::<Position3D>(&chunks, paths::OBSERVED, Points3D::descriptor_positions());
    assert_eq!(observed.len(), 1);
    assert_eq!(observed[0].len(), N);
    for (p, q) in observed[0].iter().zip(&cell.observation.points) {
        for (a, b) in p.0.0.iter().zip(q) {
            assert!((f64::from(*a) - b).abs() < 1e-6);
        }
    }
    let colors = &rows::<Color>(&chunks, paths::OBSERVED, Points3D::descriptor_colors())[0];
    let blue = colors.iter().filter(|c| c.0.to_array()[..3] == [40, 110, 220]).count();
    let orange = colors.iter().filter(|c| c.0.to_array()[..3] == [240, 140, 30]).count();
    assert_eq!((blue, orange), (N - cell.hidden, cell.hidden));

    // The fit of a cable is one curve close to the points it was fitted on.
    let fit = rows::<LineStrip3D>(&chunks, paths::FIT, LineStrips3D::descriptor_strips());
    assert_eq!(fit.len(), 1);
    let curve = &fit[0][0].0;
    assert_eq!(curve.len(), N);
    let worst = curve
        .iter()
        .zip(&cell.observation.points)
        .map(|(p, q)| (0..3).map(|k| (f64::from(p.0[k]) - q[k]).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    assert!(worst < 0.005, "fit {worst} m from the points");

    // The sim world is drawn in the camera frame.
    let truth = rows::<LineStrip3D>(&chunks, paths::TRUTH, LineStrips3D::descriptor_strips());
    let iso = cell.world.camera_from_world();
    let first_node = iso * cell.world.node_positions()[0];
    let drawn = truth[0][0].0[0].0;
    for k in 0..3 {
        assert!((f64::from(drawn[k]) - first_node[k]).abs() < 1e-5, "truth not in the camera frame");
    }
    let occluder = rows::<Position3D>(&chunks, paths::OCCLUDER, Mesh3D::descriptor_vertex_positions());
    assert_eq!(occluder.len(), 1);
    assert_eq!(occluder[0].len(), 4);
    let corner = iso * cell.world.occluder_state().corners()[0];
    for k in 0..3 {
        assert!((f64::from(occluder[0][0].0.0[k]) - corner[k]).abs() < 1e-5);
    }

    // The plots carry the status and command values.
    let scalar = |entity: &str| -> Vec<f64> {
        rows::<Scalar>(&chunks, entity, Scalars::descriptor_scalars()).into_iter().flatten().map(|s| s.0.0).collect()
    };
    assert_eq!(scalar(paths::ERROR), vec![0.0425]);
    assert_eq!(scalar(paths::Q3), vec![0.125]);
    assert_eq!(scalar(paths::U[0]), vec![0.004]);
    assert_eq!(scalar(paths::R[2]), vec![0.33]);
    assert!((scalar(paths::VISIBLE)[0] - (N - cell.hidden) as f64 / N as f64).abs() < 1e-12);

    let log: Vec<String> = rows::<Text>(&chunks, paths::LOG, TextLog::descriptor_text())
        .into_iter()
        .flatten()
        .map(|t| t.as_str().to_owned())
        .collect();
    assert!(log.iter().any(|l| l.starts_with("new target")), "{log:?}");
    assert!(log.iter().any(|l| l.starts_with("planner:")), "{log:?}");
    assert!(log.iter().any(|l| l.starts_with("predictor model")), "{log:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn garbage_is_counted_and_skipped_and_the_view_goes_on() {
    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let mut view = LiveView::new(rec, ViewOptions::default()).unwrap();
    let cell = cell();
    let observation = protocol::encode(&cell.observation).unwrap();
    assert!(view.on_wire(b"not a message").is_err());
    assert!(view.on_wire(&observation[..observation.len() / 2]).is_err(), "a truncated observation");
    let mut world = samples::world_state();
    world.snapshot = vec![0xff; 3];
    assert!(view.on_wire(&protocol::encode(&world).unwrap()).is_err(), "a world whose snapshot does not decode");
    assert_eq!(view.counts().undecodable, 3);
    assert_eq!(view.counts().logged, 0);
    let before = storage.take().len();
    view.on_wire(&observation).unwrap();
    assert_eq!(view.counts().logged, 1);
    let logged: Vec<String> = storage
        .take()
        .iter()
        .filter_map(|m| match m {
            LogMsg::ArrowMsg(_, arrow) => Some(Chunk::from_arrow_msg(arrow).unwrap().entity_path().to_string()),
            _ => None,
        })
        .collect();
    assert!(logged.iter().any(|e| e.ends_with(paths::OBSERVED)), "{logged:?} (after {before} static messages)");
}

#[test]
fn an_unusable_observation_clears_the_points_and_says_why() {
    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let mut view = LiveView::new(rec, ViewOptions { shape: Some(shapeservo_shape::ShapeKind::Centerline), ..ViewOptions::default() }).unwrap();
    let mut obs = cell().observation;
    view.on_wire(&protocol::encode(&obs).unwrap()).unwrap();
    obs.header.seq += 1;
    obs.usable = false;
    obs.points.clear();
    obs.visible.clear();
    obs.features.clear();
    view.on_wire(&protocol::encode(&obs).unwrap()).unwrap();
    let mut observed = Vec::new();
    let mut log = Vec::new();
    for msg in storage.take() {
        let LogMsg::ArrowMsg(_, arrow) = msg else { continue };
        let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
        for row in 0..chunk.num_rows() {
            let entity = chunk.entity_path().to_string();
            if entity.ends_with(paths::OBSERVED)
                && let Some(p) = chunk.component_batch::<Position3D>(Points3D::descriptor_positions().component, row)
            {
                observed.push(p.unwrap().len());
            }
            if entity.ends_with(paths::LOG)
                && let Some(t) = chunk.component_batch::<Text>(TextLog::descriptor_text().component, row)
            {
                log.extend(t.unwrap().into_iter().map(|t| t.as_str().to_owned()));
            }
        }
    }
    assert_eq!(observed, vec![N, 0], "the unusable frame leaves no points drawn");
    assert!(log.iter().any(|l| l.contains("unusable")), "{log:?}");
}

#[test]
fn a_spec_for_another_shape_is_refused() {
    let (rec, _storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let options = ViewOptions {
        spec: Some(shapeservo_shape::FeatureSpec::table3(shapeservo_shape::ShapeKind::Contour)),
        shape: Some(shapeservo_shape::ShapeKind::Surface),
        ..ViewOptions::default()
    };
    let err = LiveView::new(rec, options).expect_err("refused");
    assert!(err.to_string().contains("contour"), "{err}");
}

#[test]
fn a_run_of_identical_safety_events_is_logged_once() {
    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let mut view = LiveView::new(rec, ViewOptions::default()).unwrap();
    let events = [vec![SafetyEvent::Clamped], vec![SafetyEvent::Clamped], vec![], vec![SafetyEvent::Clamped], vec![SafetyEvent::Clamped]];
    for (seq, events) in events.into_iter().enumerate() {
        let mut state = samples::robot_state();
        state.header = header(MessageKind::RobotState, seq as u64);
        state.events = events;
        view.on_wire(&protocol::encode(&state).unwrap()).unwrap();
    }
    let mut log = Vec::new();
    for msg in storage.take() {
        let LogMsg::ArrowMsg(_, arrow) = msg else { continue };
        let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
        if !chunk.entity_path().to_string().ends_with(paths::LOG) {
            continue;
        }
        for row in 0..chunk.num_rows() {
            if let Some(t) = chunk.component_batch::<Text>(TextLog::descriptor_text().component, row) {
                log.extend(t.unwrap().into_iter().map(|t| t.as_str().to_owned()));
            }
        }
    }
    let clamped = log.iter().filter(|l| l.contains("Clamped")).count();
    assert_eq!(clamped, 2, "once per run of identical ticks: {log:?}");
}

#[test]
fn the_base_frame_the_tcp_and_base_frame_points_are_drawn_through_the_camera_pose() {
    use shapeservo_viz::rerun::archetypes::Arrows3D;
    use shapeservo_viz::rerun::components::Vector3D;
    // A camera 0.8 m in front of the base, looking back at it.
    let eye = Point3::new(0.8, -0.1, 0.5);
    let camera_from_base = shapeservo_sim::Extrinsics::look_at(eye, Point3::new(0.0, 0.0, 0.2)).unwrap().camera_from_world;
    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let mut view = LiveView::new(rec, ViewOptions { camera_from_base: Some(camera_from_base), ..ViewOptions::default() }).unwrap();
    let mut state = samples::robot_state();
    state.header = header(MessageKind::RobotState, 3);
    state.position_m = [0.41, 0.02, 0.33];
    view.on_wire(&protocol::encode(&state).unwrap()).unwrap();
    let mut obs = samples::observation(N, 1);
    obs.header = header(MessageKind::Observation, 3);
    obs.frame = protocol::Frame::Base;
    obs.points = (0..N).map(|i| [0.4 + 0.005 * i as f64, 0.0, 0.3]).collect();
    view.on_wire(&protocol::encode(&obs).unwrap()).unwrap();

    let in_camera = |p: [f64; 3]| camera_from_base * Point3::from(p);
    let near = |a: &[f32; 3], b: Point3<f64>| (Point3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2])) - b).norm() < 1e-6;
    let (mut origins, mut vectors, mut tcp, mut observed) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for msg in storage.take() {
        let LogMsg::ArrowMsg(_, arrow) = msg else { continue };
        let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
        let entity = chunk.entity_path().to_string();
        for row in 0..chunk.num_rows() {
            if entity.ends_with(paths::BASE) {
                if let Some(o) = chunk.component_batch::<Position3D>(Arrows3D::descriptor_origins().component, row) {
                    origins.extend(o.unwrap().into_iter().map(|p| p.0.0));
                }
                if let Some(v) = chunk.component_batch::<Vector3D>(Arrows3D::descriptor_vectors().component, row) {
                    vectors.extend(v.unwrap().into_iter().map(|v| v.0.0));
                }
            }
            let positions = |chunk: &Chunk| chunk.component_batch::<Position3D>(Points3D::descriptor_positions().component, row);
            if entity.ends_with(paths::TCP) && let Some(p) = positions(&chunk) {
                tcp.extend(p.unwrap().into_iter().map(|p| p.0.0));
            }
            if entity.ends_with(paths::OBSERVED) && let Some(p) = positions(&chunk) {
                observed.extend(p.unwrap().into_iter().map(|p| p.0.0));
            }
        }
    }
    assert_eq!(origins.len(), 3, "three axes, from the base's origin");
    assert!(origins.iter().all(|o| near(o, in_camera([0.0; 3]))), "{origins:?}");
    for (v, axis) in vectors.iter().zip([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]]) {
        let tip = Point3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])) + in_camera([0.0; 3]).coords;
        assert!((tip - in_camera(axis)).norm() < 1e-6, "{v:?}");
    }
    assert_eq!(tcp.len(), 1);
    assert!(near(&tcp[0], in_camera(state.position_m)), "{tcp:?}");
    assert_eq!(observed.len(), N);
    assert!(observed.iter().zip(&obs.points).all(|(a, p)| near(a, in_camera(*p))), "base-frame points put into the camera frame");
}
