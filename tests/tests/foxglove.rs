//! A cell's recording as Foxglove sees it: every topic one channel, every decoded channel
//! with a schema, and every message decoded by independent readers (the Python `mcap`,
//! `jsonschema` and `foxglove-schemas-protobuf` packages, `deploy/python/check_recording.py`).
//! The table of topics in `deploy/README.md` is checked against the file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use shapeservo_deploy::record::{self, McapRecorder, RecordOptions, foxglove::CameraInBase};
use shapeservo_protocol::{CameraId, CellId, PredictorId, RobotId, encode, keys, samples};
use shapeservo_tests::run_python_check;

const CELL: &str = "c1";
const CAMERA: &str = "d455";
const ROBOT: &str = "ur5e";
const PREDICTOR: &str = "gpu0";

fn temp_file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shapeservo-foxglove-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Removes a test's files, and their folder once it is empty.
fn remove(files: &[&Path]) {
    for file in files {
        std::fs::remove_file(file).ok();
    }
    if let Some(dir) = files.first().and_then(|f| f.parent()) {
        std::fs::remove_dir(dir).ok();
    }
}

/// Every kind of message a cell (and, with `--all-cells`, a predictor) publishes, each on
/// its key, a few times over, with the occluder both present and gone.
fn every_published_kind() -> Vec<(String, Vec<u8>)> {
    let cell = CellId::new(CELL).unwrap();
    let robot = RobotId::new(ROBOT).unwrap();
    let predictor = PredictorId::new(PREDICTOR).unwrap();
    let mut no_occluder = samples::sim_occluder();
    no_occluder.occluder = None;
    let mut held = samples::observation(64, 18);
    held.visible[10..20].iter_mut().for_each(|v| *v = false);
    held.filled_from = shapeservo_protocol::FilledFrom::Hold;
    let one_round = [
        (keys::observation(&cell, &CameraId::new(CAMERA).unwrap()).unwrap(), encode(&samples::observation(64, 18))),
        (keys::observation(&cell, &CameraId::new(CAMERA).unwrap()).unwrap(), encode(&held)),
        (keys::robot_state(&cell, &robot).unwrap(), encode(&samples::robot_state())),
        (keys::estop(&cell, &robot).unwrap(), encode(&samples::emergency_stop())),
        (keys::command(&cell).unwrap(), encode(&samples::velocity_command())),
        (keys::planner_status(&cell).unwrap(), encode(&samples::planner_status())),
        (keys::target(&cell).unwrap(), encode(&samples::target(18))),
        (keys::prediction(&cell).unwrap(), encode(&samples::prediction(64))),
        (keys::world(&cell).unwrap(), encode(&samples::world_state())),
        (keys::sim_occluder(&cell).unwrap(), encode(&samples::sim_occluder())),
        (keys::sim_occluder(&cell).unwrap(), encode(&no_occluder)),
        (keys::model_active(&predictor).unwrap(), encode(&samples::active_model())),
        (keys::model_package(&predictor).unwrap(), encode(&samples::model_package())),
    ];
    let one_round: Vec<(String, Vec<u8>)> = one_round.into_iter().map(|(k, b)| (k.to_string(), b.unwrap())).collect();
    std::iter::repeat_n(one_round, 3).flatten().collect()
}

fn write_recording(path: &Path, options: RecordOptions, messages: &[(String, Vec<u8>)]) -> record::RecordSummary {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut recorder = McapRecorder::new(file, options).unwrap();
    for (t, (key, bytes)) in messages.iter().enumerate() {
        recorder.record(key, bytes, 1_000_000_000 + t as u64 * 10_000_000).unwrap();
    }
    recorder.finish().unwrap()
}

/// The rows of the README's topic table: (topic, schema, encoding), placeholders filled in.
fn readme_table() -> BTreeSet<(String, String, String)> {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/README.md")).unwrap();
    let begin = readme.find("<!-- foxglove-topics: begin -->").expect("the table's begin marker");
    let end = readme.find("<!-- foxglove-topics: end -->").expect("the table's end marker");
    let unquote = |cell: &str| cell.trim().trim_matches('`').to_owned();
    readme[begin..end]
        .lines()
        .filter(|l| l.starts_with("| `"))
        .map(|line| {
            let cells: Vec<&str> = line.split('|').collect();
            let topic = unquote(cells[1])
                .replace("<cell>", CELL)
                .replace("<camera>", CAMERA)
                .replace("<robot>", ROBOT)
                .replace("<predictor>", PREDICTOR);
            (topic, unquote(cells[2]), unquote(cells[3]))
        })
        .collect()
}

fn channels_of(report: &serde_json::Value) -> BTreeSet<(String, String, String)> {
    report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let s = |f: &str| c[f].as_str().unwrap().to_owned();
            (s("topic"), s("schema"), s("message_encoding"))
        })
        .collect()
}

#[test]
fn every_message_of_a_recording_decodes_with_independent_readers_and_the_readme_lists_its_topics() {
    let messages = every_published_kind();
    let path = temp_file("every-kind.mcap");
    let summary = write_recording(&path, RecordOptions::default(), &messages);
    assert_eq!((summary.messages, summary.undecodable, summary.off_kind), (messages.len() as u64, 0, 0));

    let (report, status) = run_python_check("check_recording.py", &[path.as_os_str()]);
    assert!(status.success(), "{report:#}");
    assert_eq!(report["decoded"], report["messages"], "{report:#}");
    assert_eq!(report["failures"].as_array().unwrap().len(), 0, "{report:#}");
    for channel in report["channels"].as_array().unwrap() {
        assert!(channel["schema"].as_str().is_some_and(|s| !s.is_empty()), "{channel}");
    }
    // Every raw message and its decoded twin; a view per observation, target, prediction,
    // world, occluder and robot state; one /tf.
    let raw = messages.len();
    let views = messages.iter().filter(|(k, _)| k.contains("/observation")).count() * 2
        + messages.iter().filter(|(k, _)| ["/target", "/prediction", "/@sim/", "/state"].iter().any(|v| k.contains(v))).count();
    assert_eq!(report["messages"], (2 * raw + views + 1) as u64, "{report:#}");

    // The README's table, row for row.
    let table = readme_table();
    let channels = channels_of(&report);
    let missing: Vec<_> = channels.difference(&table).collect();
    let extra: Vec<_> = table.difference(&channels).collect();
    assert!(missing.is_empty() && extra.is_empty(), "in the file, not in the README: {missing:#?}\nin the README, not in the file: {extra:#?}");
    remove(&[&path]);
}

#[test]
fn the_checker_fails_a_recording_whose_messages_break_their_schemas() {
    // A file with a Foxglove-typed channel whose messages leave out a field, and a JSON
    // channel whose message does not match its schema: the independent reader must fail.
    let path = temp_file("broken.mcap");
    let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut writer = mcap::WriteOptions::new().compression(None).profile("shapeservo").create(file).unwrap();
    let tf_schema = record::foxglove::schema("foxglove.FrameTransform").unwrap().to_string();
    let tf = writer.add_schema("foxglove.FrameTransform", "jsonschema", tf_schema.as_bytes()).unwrap();
    let tf = writer.add_channel(tf, "/tf", "json", &Default::default()).unwrap();
    let mut transform = CameraInBase::IDENTITY.frame_transform().json;
    transform.as_object_mut().unwrap().remove("child_frame_id");
    let header = |channel_id| mcap::records::MessageHeader { channel_id, sequence: 1, log_time: 1, publish_time: 1 };
    writer.write_to_known_channel(&header(tf), transform.to_string().as_bytes()).unwrap();
    let status_schema = shapeservo_protocol::schema::json_schema(shapeservo_protocol::MessageKind::PlannerStatus).to_string();
    let status = writer.add_schema("shapeservo.PlannerStatus", "jsonschema", status_schema.as_bytes()).unwrap();
    let status = writer.add_channel(status, "/status", "json", &Default::default()).unwrap();
    let mut value = serde_json::to_value(samples::planner_status()).unwrap();
    value["q3"] = serde_json::json!("not a number");
    writer.write_to_known_channel(&header(status), value.to_string().as_bytes()).unwrap();
    writer.finish().unwrap();
    drop(writer);

    let (report, status) = run_python_check("check_recording.py", &[path.as_os_str()]);
    assert!(!status.success(), "{report:#}");
    assert_eq!(report["decoded"], 0, "{report:#}");
    let failures = report["failures"].to_string();
    assert!(failures.contains("child_frame_id"), "{failures}");
    assert!(failures.contains("q3"), "{failures}");
    remove(&[&path]);
}

#[test]
fn a_sim_scenarios_camera_pose_goes_into_tf() {
    let scenario = shapeservo_sim::Scenario::default_for(shapeservo_sim::ObjectKind::Cable);
    let path = temp_file("scenario.json");
    std::fs::write(&path, serde_json::to_string(&scenario).unwrap()).unwrap();
    let pose = record::camera_pose(None, Some(&path)).unwrap().unwrap();
    for (a, b) in pose.translation_m.iter().zip(scenario.camera.position_m) {
        assert!((a - b).abs() < 1e-9, "{pose:?}");
    }
    // The camera's optical axis (its z) points from its centre to the look-at point.
    let [x, y, z, w] = pose.rotation_xyzw;
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let axis = q * nalgebra::Vector3::z();
    let to_target = (nalgebra::Vector3::from(scenario.camera.look_at_m) - nalgebra::Vector3::from(scenario.camera.position_m)).normalize();
    assert!((axis - to_target).norm() < 1e-9, "{axis} vs {to_target}");

    let recording = temp_file("posed.mcap");
    let options = RecordOptions { camera_in_base: Some(pose), ..Default::default() };
    write_recording(&recording, options, &every_published_kind()[..1]);
    let bytes = std::fs::read(&recording).unwrap();
    let tf = mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).find(|m| m.channel.topic == "/tf").unwrap();
    let tf: serde_json::Value = serde_json::from_slice(&tf.data).unwrap();
    assert_eq!(tf["translation"]["x"], pose.translation_m[0]);
    assert_eq!((tf["parent_frame_id"].as_str(), tf["child_frame_id"].as_str()), (Some("base"), Some("camera")));
    // A pose file that is not a rotation is refused, naming the file.
    std::fs::write(&path, r#"{"translation_m": [0, 0, 0], "rotation_xyzw": [0, 0, 0, 3]}"#).unwrap();
    let err = record::camera_pose(Some(&path), None).unwrap_err();
    assert!(format!("{err:#}").contains("scenario.json"), "{err:#}");
    remove(&[&path, &recording]);
}

/// A Foxglove WebSocket client (the `websockets` package) sees the live view's channels
/// (the recording's, for one cell) and decodes every message against its schema.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_live_view_serves_the_recordings_channels_to_a_foxglove_websocket_client() {
    use shapeservo_deploy::record::live;
    use shapeservo_tests::{linked_pair, within};

    let (node, viewer) = linked_pair(CELL).await;
    let listener = live::bind("127.0.0.1:0".parse().unwrap()).await.unwrap();
    let url = format!("ws://{}", listener.local_addr().unwrap());
    let cell = CellId::new(CELL).unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        let stop = async {
            let _ = stop_rx.await;
        };
        live::serve(&viewer, Some(&cell), listener, None, stop).await
    });
    // The cell's rows of the README's table: a live view of one cell has no predictor keys.
    let topics: Vec<String> = readme_table().into_iter().map(|(t, _, _)| t).filter(|t| !t.contains("/predictor/gpu0/")).collect();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/python/check_foxglove_ws.py");
    let mut child = shapeservo_tests::KillOnDrop(
        std::process::Command::new(shapeservo_tests::project_python())
            .arg(&script)
            .arg(&url)
            .args(&topics)
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Put the cell's messages until the client has seen every topic and left.
    let messages: Vec<(String, Vec<u8>)> = every_published_kind().into_iter().filter(|(k, _)| k.starts_with("shapeservo/c1/")).collect();
    let mut pace = tokio::time::interval(std::time::Duration::from_millis(20));
    let exit = within("the client sees every topic", async {
        loop {
            pace.tick().await;
            for (key, bytes) in &messages {
                node.put(key, bytes.clone()).await.unwrap();
            }
            if let Some(status) = child.0.try_wait().unwrap() {
                break status;
            }
        }
    })
    .await;
    let mut out = String::new();
    std::io::Read::read_to_string(&mut child.0.stdout.take().unwrap(), &mut out).unwrap();
    let report: serde_json::Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(exit.success(), "{report:#}");
    assert_eq!(report["subprotocol"], "foxglove.sdk.v1");
    let served: BTreeSet<(String, String, String)> = report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["topic"].as_str().unwrap().into(), c["schemaName"].as_str().unwrap().into(), c["encoding"].as_str().unwrap().into()))
        .collect();
    let expected: BTreeSet<(String, String, String)> = readme_table().into_iter().filter(|(t, _, _)| topics.contains(t)).collect();
    assert_eq!(served, expected, "the live view's channels are the recording's");
    stop_tx.send(()).unwrap();
    let summary = within("the server stops", server).await.unwrap().unwrap();
    assert!(summary.clients == 1 && summary.sent > 0, "{summary:?}");
}
