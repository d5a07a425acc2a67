//! shapeservo's ROS 2 output read by independent ROS 2 readers (`deploy/python/check_ros2.py`:
//! `rosbags`, `mcap-ros2-support` and the Python `eclipse-zenoh` client), which must
//! decode it to the values of the shapeservo messages it came from: points within f32
//! rounding, headers, stamps and everything else exact.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, Write};
use std::time::Duration;

use serde_json::{Value, json};
use shapeservo_deploy::record::foxglove::{self, colour_bytes};
use shapeservo_deploy::ros2::{Ros2Recorder, bridge};
use shapeservo_protocol::{CameraId, CellId, RobotId, Target, encode, keys, samples};
use shapeservo_tests::{KillOnDrop, free_port, linked_pair, run_python_check, within};

const CELL: &str = "c1";

fn stamp(ns: u64) -> Value {
    json!([ns / 1_000_000_000, ns % 1_000_000_000])
}

fn f32s(points: &[[f64; 3]]) -> Value {
    points.iter().map(|p| p.map(|v| f64::from(v as f32)).to_vec()).collect()
}

fn rgb(colours: &[foxglove::Color]) -> Value {
    colours.iter().map(|c| colour_bytes(*c)[..3].to_vec()).collect()
}

/// The shapeservo messages the tests send, each on its key, and what ROS 2 must read on
/// each topic, written from the messages' fields (not through the bridge's encoders).
fn cell_messages() -> (Vec<(String, Vec<u8>)>, Vec<Value>) {
    let cell = CellId::new(CELL).unwrap();
    let mut obs = samples::observation(32, 6);
    obs.filled_from = shapeservo_protocol::FilledFrom::Hold;
    let state = samples::robot_state();
    let command = samples::velocity_command();
    let target = samples::target(6);
    let prediction = samples::prediction(32);
    let world = samples::world_state();
    let topic = |rest: &str| format!("/shapeservo/{CELL}/{rest}");
    let held = obs.visible.iter().map(|v| if *v { foxglove::SEEN } else { foxglove::HELD }).collect::<Vec<_>>();
    let mut expected = vec![
        json!({"topic": topic("camera/d455/points"), "type": "sensor_msgs/msg/PointCloud2", "stamp": stamp(obs.header.stamp_ns),
               "frame_id": "camera", "points": f32s(&obs.points), "rgb": rgb(&held), "datatypes": [7], "is_dense": true}),
        json!({"topic": topic("camera/d455/features"), "type": "std_msgs/msg/Float64MultiArray", "labels": ["features"], "data": obs.features}),
        json!({"topic": topic("robot/ur5/pose"), "type": "geometry_msgs/msg/PoseStamped", "stamp": stamp(state.header.stamp_ns),
               "frame_id": "base", "position": state.position_m, "orientation": [0.0, 0.0, 0.0, 1.0]}),
        json!({"topic": topic("robot/ur5/velocity"), "type": "geometry_msgs/msg/TwistStamped", "stamp": stamp(state.header.stamp_ns),
               "frame_id": "base", "linear": state.applied_velocity_mps, "angular": [0.0, 0.0, 0.0]}),
        json!({"topic": topic("planner/command"), "type": "geometry_msgs/msg/TwistStamped", "stamp": stamp(command.header.stamp_ns),
               "frame_id": "base", "linear": command.velocity_mps, "angular": [0.0, 0.0, 0.0]}),
        json!({"topic": topic("planner/target/features"), "type": "std_msgs/msg/Float64MultiArray", "labels": ["features"], "data": target.features}),
        json!({"topic": topic("predictor/prediction"), "type": "sensor_msgs/msg/PointCloud2", "stamp": stamp(prediction.header.stamp_ns),
               "frame_id": "camera", "points": f32s(&prediction.points), "rgb": rgb(&vec![foxglove::PREDICTED; prediction.points.len()]),
               "datatypes": [7], "is_dense": true}),
        json!({"topic": topic("sim/world/truth"), "type": "sensor_msgs/msg/PointCloud2", "stamp": stamp(world.header.stamp_ns),
               "frame_id": "base", "points": f32s(&world.nodes), "rgb": rgb(&vec![foxglove::TRUTH; world.nodes.len()]),
               "datatypes": [7], "is_dense": true}),
    ];
    if !target.points.is_empty() {
        expected.push(json!({"topic": topic("planner/target/points"), "type": "sensor_msgs/msg/PointCloud2",
            "stamp": stamp(target.header.stamp_ns), "frame_id": "camera", "points": f32s(&target.points),
            "rgb": rgb(&vec![foxglove::TARGET; target.points.len()]), "datatypes": [7], "is_dense": true}));
    }
    let sent = vec![
        (keys::observation(&cell, &CameraId::new("d455").unwrap()).unwrap().to_string(), encode(&obs).unwrap()),
        (keys::robot_state(&cell, &RobotId::new("ur5").unwrap()).unwrap().to_string(), encode(&state).unwrap()),
        (keys::command(&cell).unwrap().to_string(), encode(&command).unwrap()),
        (keys::target(&cell).unwrap().to_string(), encode(&target).unwrap()),
        (keys::prediction(&cell).unwrap().to_string(), encode(&prediction).unwrap()),
        (keys::world(&cell).unwrap().to_string(), encode(&world).unwrap()),
    ];
    (sent, expected)
}

/// Every field `expected` gives, `got` has with the same value.
fn assert_matches(expected: &Value, got: &Value, reader: &str) {
    for (field, value) in expected.as_object().unwrap() {
        assert_eq!(&got[field], value, "{reader}: {} field {field}", expected["topic"]);
    }
}

#[test]
fn a_ros2_recording_decodes_with_rosbags_and_mcap_ros2_to_the_values_it_came_from() {
    let (sent, expected) = cell_messages();
    let dir = std::env::temp_dir().join(format!("shapeservo-ros2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cell.mcap");
    let mut recorder = Ros2Recorder::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap())).unwrap();
    for (t, (key, bytes)) in sent.iter().enumerate() {
        recorder.record(key, bytes, 1_000 + t as u64).unwrap();
    }
    // A payload that is not a shapeservo message is counted and left out.
    recorder.record(&sent[0].0, &[0xde, 0xad], 2_000).unwrap();
    let summary = recorder.finish().unwrap();
    assert_eq!((summary.messages, summary.undecodable, summary.channels), (sent.len() as u64 + 1, 1, expected.len()));

    let (report, status) = run_python_check("check_ros2.py", &["mcap".as_ref(), path.as_os_str()]);
    assert!(status.success(), "{report:#}");
    let messages = report["messages"].as_array().unwrap();
    for reader in ["rosbags", "mcap_ros2"] {
        let read: Vec<&Value> = messages.iter().filter(|m| m["reader"] == reader).collect();
        assert_eq!(read.len(), expected.len(), "{reader} read {read:#?}");
        for e in &expected {
            let got = read.iter().find(|m| m["topic"] == e["topic"]).unwrap_or_else(|| panic!("{reader}: no {}", e["topic"]));
            assert_matches(e, got, reader);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Reads the checker's stdout lines on a thread of their own.
fn lines(stdout: std::process::ChildStdout) -> tokio::sync::mpsc::UnboundedReceiver<Value> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(serde_json::from_str(&line).unwrap_or_else(|_| json!({"unparsed": line})));
        }
    });
    rx
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_speaks_rmw_zenoh_to_a_python_zenoh_client_and_takes_its_target() {
    let (sent, expected) = cell_messages();
    let cell = CellId::new(CELL).unwrap();
    let (node, bridge_side) = linked_pair(CELL).await;
    // The "ROS 2 network": the Python client listens; the bridge's ROS session connects.
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let topics: Vec<String> = expected.iter().map(|e| e["topic"].as_str().unwrap().to_owned()).collect();
    let target_topic = bridge::target_topic(&cell).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/python/check_ros2.py");
    let child = std::process::Command::new(shapeservo_tests::project_python())
        .arg(&script)
        .args(["zenoh", &endpoint, &target_topic])
        .args(&topics)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut child = KillOnDrop(child);
    let mut stdin = child.0.stdin.take().unwrap();
    let ros_features: Vec<f64> = (0..6).map(|i| 0.1 * i as f64 - 0.2).collect();
    writeln!(stdin, "{}", serde_json::to_string(&ros_features).unwrap()).unwrap();
    let mut out = lines(child.0.stdout.take().unwrap());
    assert_eq!(within("the client is ready", out.recv()).await, Some(json!({"ready": true})));

    let ros = within("reach the client", bridge::open_ros_session(&endpoint)).await.unwrap();
    // The bridge's targets, kept apart from the cell's own (put below) by their sender; a
    // callback, so that the cell's targets never fill a subscriber's queue and block puts.
    let (target_tx, mut targets) = tokio::sync::mpsc::unbounded_channel::<Target>();
    let _targets = within(
        "subscribe to the target",
        node.declare_subscriber(keys::target(&cell).unwrap()).callback(move |sample| {
            if let Ok(target) = shapeservo_protocol::decode::<Target>(&sample.payload().to_bytes())
                && target.header.sender.as_str() == "ros2-bridge"
            {
                let _ = target_tx.send(target);
            }
        }),
    )
    .await
    .unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let bridge_task = {
        let (cell, bridge_side, ros) = (cell.clone(), bridge_side.clone(), ros.clone());
        tokio::spawn(async move {
            let stop = async {
                let _ = stop_rx.await;
            };
            let (progress, _) = tokio::sync::watch::channel(bridge::BridgeSummary::default());
            bridge::run(&bridge_side, &ros, &cell, &bridge::BridgeOptions::default(), &progress, stop).await
        })
    };
    // Put the cell's messages until the client reports every topic (the bridge's
    // subscription and the client's may take a moment to meet), then until the client's
    // target has reached the cell.
    let mut pace = tokio::time::interval(Duration::from_millis(20));
    let report = within("every topic reaches the client", async {
        loop {
            pace.tick().await;
            for (key, bytes) in &sent {
                node.put(key, bytes.clone()).await.unwrap();
            }
            match out.try_recv() {
                Ok(line) => break line,
                Err(tokio::sync::mpsc::error::TryRecvError::Disconnected) => panic!("the client left: {:?}", child.0.try_wait()),
                Err(_) => {}
            }
        }
    })
    .await;
    assert_eq!(report["failures"], json!([]), "{report:#}");
    for e in &expected {
        let got = report["messages"].as_array().unwrap().iter().find(|m| m["topic"] == e["topic"]);
        assert_matches(e, got.unwrap_or_else(|| panic!("no {} in {report:#}", e["topic"])), "zenoh");
    }
    let tokens = report["tokens"].to_string();
    assert!(tokens.contains("/NN/%/%/shapeservo_bridge"), "{tokens}");
    assert!(tokens.contains("/MS/%/%/shapeservo_bridge/%shapeservo%c1%planner%target%set/"), "{tokens}");

    // The target the client published reached the cell, with the observation's spec.
    let target = within("the ROS 2 target reaches the cell", targets.recv()).await.unwrap();
    assert_eq!(target.features, ros_features);
    assert_eq!(target.feature_spec, samples::observation(32, 6).feature_spec);

    drop(stdin);
    let last = within("the client's last word", out.recv()).await.unwrap();
    assert_eq!(last["failures"], json!([]), "{last:#}");
    assert!(child.0.wait().unwrap().success());
    stop_tx.send(()).unwrap();
    let summary = within("the bridge stops", bridge_task).await.unwrap().unwrap();
    assert!(summary.published >= expected.len() as u64 && summary.topics == expected.len(), "{summary:?}");
    assert!(summary.targets >= 1, "{summary:?}");
}

/// A target from ROS 2 is put on the cell with the bridge's own login, so the router's
/// access control decides: through the operator's login it reaches the planner, through a
/// camera's it does not. "Refused" is told from "not yet arrived" by order: once the
/// bridge has put the target, a marker the login may put goes out on the same session and
/// lane until the planner has it, and the router forwards in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_target_from_ros_2_reaches_the_planner_only_through_a_login_the_router_admits() {
    use shapeservo_deploy::ros2::{msgs, rmw_zenoh, types};
    use shapeservo_tests::routers::{Authentication, ShippedRouter};

    let router = ShippedRouter::start(Authentication::Logins, "ros2acl").await;
    let cell = router.cell.clone();
    let camera_key = keys::observation(&cell, &CameraId::new("d455").unwrap()).unwrap();
    // Each login's marker: a key it may put on.
    let operator_marker = keys::sim_occluder(&cell).unwrap();
    let camera_marker = keys::observation(&cell, &CameraId::new("marker").unwrap()).unwrap();
    let planner = router.session("planner").await;
    let (tx, mut seen) = tokio::sync::mpsc::unbounded_channel::<(String, Vec<u8>)>();
    let mut subscriptions = Vec::new();
    for key in [keys::target(&cell).unwrap(), operator_marker.clone(), camera_marker.clone()] {
        let tx = tx.clone();
        let subscriber = planner.declare_subscriber(key).callback(move |s| {
            let _ = tx.send((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
        });
        subscriptions.push(within("the planner subscribes", subscriber).await.unwrap());
    }
    // The camera gives the cell its feature spec.
    let camera = router.session("camera").await;
    let observation = encode(&samples::observation(32, 6)).unwrap();
    let features: Vec<f64> = (0..6).map(f64::from).collect();
    let cdr = msgs::float64_multi_array("features", &features);
    let topic = bridge::target_topic(&cell).unwrap();
    let ros_key = rmw_zenoh::data_key(0, &topic, &types::FLOAT64_MULTI_ARRAY);

    for (login, marker, admitted) in [("operator", &operator_marker, true), ("camera", &camera_marker, false)] {
        let cell_side = router.session(login).await;
        let (ros_node, ros_side) = linked_pair("ros").await;
        let (progress, mut watch) = tokio::sync::watch::channel(bridge::BridgeSummary::default());
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let task = {
            let (cell, cell_side, ros_side) = (cell.clone(), cell_side.clone(), ros_side.clone());
            tokio::spawn(async move {
                let stop = async {
                    let _ = stop_rx.await;
                };
                bridge::run(&cell_side, &ros_side, &cell, &bridge::BridgeOptions::default(), &progress, stop).await
            })
        };
        // Observations and the ROS 2 node's target, until the bridge has put a target.
        let mut pace = tokio::time::interval(Duration::from_millis(20));
        let mut sequence = 0;
        within("the bridge puts a target", async {
            while watch.borrow_and_update().targets == 0 {
                pace.tick().await;
                sequence += 1;
                camera.put(&camera_key, observation.clone()).await.unwrap();
                let attachment = rmw_zenoh::attachment(sequence, 0, &[7; 16]).to_vec();
                ros_node.put(&ros_key, cdr.clone()).attachment(attachment).await.unwrap();
            }
        })
        .await;
        // The marker, on the bridge's session, until the planner has it.
        let marker_payload = encode(&samples::sim_occluder()).unwrap();
        let marker_payload = if admitted { marker_payload } else { observation.clone() };
        let mut targets = 0;
        within(&format!("{login}'s marker"), async {
            loop {
                pace.tick().await;
                cell_side.put(marker, marker_payload.clone()).congestion_control(zenoh::qos::CongestionControl::Block).await.unwrap();
                while let Ok((key, payload)) = seen.try_recv() {
                    if shapeservo_protocol::peek_kind(&payload).ok() != Some(shapeservo_protocol::MessageKind::Target) {
                        // A copy of the previous login's marker may still arrive now.
                        if key == marker.as_str() {
                            return;
                        }
                        continue;
                    }
                    let target: Target = shapeservo_protocol::decode(&payload).unwrap();
                    assert_eq!(target.header.sender.as_str(), "ros2-bridge");
                    assert_eq!(target.features, features);
                    targets += 1;
                }
            }
        })
        .await;
        assert_eq!(targets > 0, admitted, "{login}: {targets} targets reached the planner");
        stop_tx.send(()).unwrap();
        let summary = within("the bridge stops", task).await.unwrap().unwrap();
        assert!(summary.targets >= 1, "{login}: {summary:?}");
        while seen.try_recv().is_ok() {}
    }
    drop(subscriptions);
    router.stop().await;
}
