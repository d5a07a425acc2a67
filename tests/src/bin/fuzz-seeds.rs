//! Writes the seed corpus of the fuzz targets (`fuzz/seeds/<target>/`): one valid input of
//! each kind the decoders meet, so that fuzzing starts from real messages, not from
//! nothing. The seeds are committed; run this again after a wire format changes:
//!
//!   cargo run -p shapeservo-tests --bin shapeservo-fuzz-seeds -- fuzz/seeds
//!
//! The model package's seed comes from `gpu-predictor`'s `fuzz_seed` example (it needs
//! libtorch).

use std::path::{Path, PathBuf};

use anyhow::Context;
use shapeservo_edge_robot::rtde::client::{INPUT_TYPES, OUTPUT_TYPES};
use shapeservo_edge_robot::rtde::wire::{self, ControllerVersion, FieldType, FieldValue, Recipe};

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = dir.join(target);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    std::fs::write(dir.join(name), bytes).with_context(|| format!("writing {target}/{name}"))
}

/// A value of each RTDE field type, not all zero.
fn value(t: FieldType, k: u32) -> FieldValue {
    let x = f64::from(k) * 0.01;
    match t {
        FieldType::Bool => FieldValue::Bool(k % 2 == 1),
        FieldType::Uint8 => FieldValue::Uint8(k as u8),
        FieldType::Uint32 => FieldValue::Uint32(k),
        FieldType::Uint64 => FieldValue::Uint64(u64::from(k) << 33),
        FieldType::Int32 => FieldValue::Int32(7),
        FieldType::Double => FieldValue::Double(x),
        FieldType::Vector3d => FieldValue::Vector3d([x, -0.2, 0.3]),
        FieldType::Vector6d => FieldValue::Vector6d([x, -0.2, 0.3, 0.0, std::f64::consts::PI, 0.0]),
        FieldType::Vector6Int32 => FieldValue::Vector6Int32([1, -2, 3, -4, 5, -6]),
        FieldType::Vector6Uint32 => FieldValue::Vector6Uint32([1, 2, 3, 4, 5, 6]),
    }
}

/// A controller's side of a session: replies to the handshake, then data packages.
/// The fuzz target reads the first byte as the piece size.
fn rtde_session() -> anyhow::Result<Vec<u8>> {
    let names = |types: &[FieldType]| types.iter().map(|t| t.name()).collect::<Vec<_>>();
    let outputs = Recipe { id: 1, names: Vec::new(), types: OUTPUT_TYPES.to_vec() };
    let mut stream = vec![7u8];
    let mut push = |kind: u8, payload: &[u8]| -> anyhow::Result<()> {
        stream.extend(wire::encode_package(kind, payload)?);
        Ok(())
    };
    push(wire::REQUEST_PROTOCOL_VERSION, &[1])?;
    push(wire::GET_URCONTROL_VERSION, &ControllerVersion { major: 5, minor: 15, bugfix: 2, build: 1000 }.encode())?;
    push(wire::CONTROL_PACKAGE_SETUP_OUTPUTS, &wire::encode_setup_reply(1, &names(&OUTPUT_TYPES)))?;
    push(wire::CONTROL_PACKAGE_SETUP_INPUTS, &wire::encode_setup_reply(2, &names(&INPUT_TYPES)))?;
    push(wire::CONTROL_PACKAGE_START, &[1])?;
    for k in 0..3 {
        let values: Vec<FieldValue> = outputs.types.iter().map(|t| value(*t, k)).collect();
        push(wire::DATA_PACKAGE, &outputs.encode_data(&values)?)?;
    }
    let every_type = FieldType::ALL;
    push(wire::CONTROL_PACKAGE_SETUP_OUTPUTS, &wire::encode_setup_reply(3, &names(&every_type)))?;
    let all = Recipe { id: 3, names: Vec::new(), types: every_type.to_vec() };
    let values: Vec<FieldValue> = every_type.iter().map(|t| value(*t, 1)).collect();
    push(wire::DATA_PACKAGE, &all.encode_data(&values)?)?;
    push(wire::TEXT_MESSAGE, &wire::TextMessage { message: "protective stop".into(), source: "controller".into(), level: wire::TextLevel::Warning }.encode())?;
    push(wire::CONTROL_PACKAGE_PAUSE, &[1])?;
    Ok(stream)
}

fn main() -> anyhow::Result<()> {
    let dir: PathBuf = std::env::args_os().nth(1).map(PathBuf::from).unwrap_or_else(|| PathBuf::from("fuzz/seeds"));
    for (i, bytes) in shapeservo_protocol::samples::all_encoded().iter().enumerate() {
        write(&dir, "decode", &format!("sample-{i:02}"), bytes)?;
    }
    write(&dir, "rtde", "e-series-session", &rtde_session()?)?;

    // A short recording with every kind of message, as `shapeservo record` writes it.
    let mut recording = std::io::Cursor::new(Vec::new());
    let mut recorder = shapeservo_deploy::record::McapRecorder::new(&mut recording, shapeservo_deploy::record::RecordOptions::default())?;
    let cell = shapeservo_protocol::CellId::new("cell1")?;
    let keys = [
        shapeservo_protocol::keys::observation(&cell, &shapeservo_protocol::CameraId::new("d455")?)?,
        shapeservo_protocol::keys::robot_state(&cell, &shapeservo_protocol::RobotId::new("robot")?)?,
        shapeservo_protocol::keys::command(&cell)?,
    ];
    let samples = [
        shapeservo_protocol::encode(&shapeservo_protocol::samples::observation(16, 6))?,
        shapeservo_protocol::encode(&shapeservo_protocol::samples::robot_state())?,
        shapeservo_protocol::encode(&shapeservo_protocol::samples::velocity_command())?,
    ];
    for (t, (key, bytes)) in keys.iter().zip(&samples).enumerate() {
        recorder.record(key.as_str(), bytes, 1_000_000 * (t as u64 + 1))?;
    }
    recorder.finish()?;
    write(&dir, "mcap", "three-keys", recording.get_ref())?;

    // The robot edge's world snapshot of each object at rest.
    for kind in [shapeservo_sim::ObjectKind::Cable, shapeservo_sim::ObjectKind::Sheet] {
        let world = shapeservo_sim::World::new(&shapeservo_sim::Scenario::default_for(kind))?;
        write(&dir, "snapshot", &format!("{kind:?}").to_lowercase(), &postcard::to_allocvec(&world.snapshot())?)?;
    }
    println!("wrote the seed corpus under {}", dir.display());
    Ok(())
}
