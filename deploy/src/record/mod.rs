//! `shapeservo record` and `shapeservo replay`: every message of a cell to an MCAP file,
//! and back onto Zenoh.
//!
//! Each topic of a recording is one channel:
//! - `/raw/<key>`: the payload exactly as it travelled, message encoding `x-postcard`
//!   (schema `shapeservo.<Kind>`, encoding `x-shapeservo-postcard`). Replay publishes
//!   these, byte for byte and in the order received. A payload that does not decode is
//!   kept here too, under the schema `shapeservo.Undecodable`.
//! - `/<key>`: the same message decoded to JSON, with its full JSON Schema
//!   ([`shapeservo_protocol::schema`]), so that Foxglove's field browser and Plot panel
//!   find every field. Model packages and world snapshots appear as their length only.
//! - `/<key>/points` and `/<key>/scene`: Foxglove's standard types for the 3D panel
//!   ([`foxglove`]): observed points as `foxglove.PointCloud` coloured by seen /
//!   predicted / held, and shapes, targets, predictions, the sim's truth, its occluder
//!   and the robot's TCP as `foxglove.SceneUpdate`.
//! - `/tf`: the `base` → `camera` `foxglove.FrameTransform`, from the camera pose the
//!   recorder was given, or an identity (with a warning, and a metadata record saying
//!   so) where it was given none.
//!
//! `shapeservo record --no-json` writes the `/raw` channels alone. Log time is when the
//! recorder received the message; publish time is the sender's header stamp when the
//! payload decodes.

pub mod foxglove;
pub mod live;

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{CellId, MessageKind, decode, decode_to_json, keys};
use zenoh::key_expr::OwnedKeyExpr;

use foxglove::{CameraInBase, FoxgloveMessage};


/// Message encoding of the channels replay publishes.
pub const WIRE_ENCODING: &str = "x-postcard";
/// Schema encoding of those channels: the schema names the message type of DESIGN.md.
pub const WIRE_SCHEMA_ENCODING: &str = "x-shapeservo-postcard";
/// The wire encoding of recordings made before the `x-` prefix; still read.
const LEGACY_WIRE_ENCODING: &str = "postcard";
/// Message encoding of the channels for viewers.
pub const JSON_ENCODING: &str = "json";
/// Topic prefix of the wire channels.
pub const RAW_PREFIX: &str = "/raw/";
/// Channel metadata entry naming the Zenoh key a channel was recorded from.
pub const KEY_METADATA: &str = "shapeservo.key";

/// What a recording holds besides the wire channels.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    /// The decoded JSON channels and the Foxglove views.
    pub views: bool,
    /// The camera's pose in the base frame, for `/tf`; `None` writes an identity.
    pub camera_in_base: Option<CameraInBase>,
    /// A rosbag2-compatible file instead ([`crate::ros2::Ros2Recorder`]): ROS 2 messages
    /// only, which replay cannot play back.
    pub ros2: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self { views: true, camera_in_base: None, ros2: false }
    }
}

/// Writes received samples to an MCAP file.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    options: RecordOptions,
    /// Topic → (channel id, schema name, messages written).
    channels: BTreeMap<String, (u16, String, u32)>,
    keys: std::collections::BTreeSet<String>,
    wrote_transform: bool,
    summary: RecordSummary,
}

impl<W: Write + Seek> std::fmt::Debug for McapRecorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapRecorder").field("summary", &self.summary).finish_non_exhaustive()
    }
}

/// What a recording holds.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordSummary {
    /// Samples received (each is one message on its `/raw` channel).
    pub messages: u64,
    /// Distinct keys.
    pub keys: usize,
    /// Samples that did not decode (kept on their `/raw` channel only).
    pub undecodable: u64,
    /// Payload bytes received.
    pub bytes: u64,
    /// Channels in the file, views included.
    pub channels: usize,
    /// Messages whose kind differs from the first one on their key: kept raw, no views.
    pub off_kind: u64,
}

fn mcap_err(e: mcap::McapError) -> anyhow::Error {
    anyhow::anyhow!("MCAP: {e}")
}

/// Where a JSON channel's schema comes from; built once, when the channel is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SchemaSource {
    /// A shapeservo message's JSON form ([`shapeservo_protocol::schema`]).
    Message(MessageKind),
    /// One of Foxglove's standard types ([`foxglove::schema`]).
    Foxglove(&'static str),
}

impl SchemaSource {
    /// The schema name viewers recognise the type by.
    pub fn name(&self) -> String {
        match self {
            SchemaSource::Message(kind) => format!("shapeservo.{}", kind.name()),
            SchemaSource::Foxglove(name) => (*name).to_owned(),
        }
    }

    /// The JSON Schema, as text.
    pub fn json_schema(&self) -> String {
        match self {
            SchemaSource::Message(kind) => shapeservo_protocol::schema::json_schema(*kind).to_string(),
            SchemaSource::Foxglove(name) => foxglove::schema(name).map(|s| s.to_string()).unwrap_or_default(),
        }
    }
}

/// One JSON message of one viewer channel.
#[derive(Debug, Clone, PartialEq)]
pub struct JsonView {
    pub topic: String,
    pub schema: SchemaSource,
    pub json: serde_json::Value,
}

impl JsonView {
    fn of(topic: String, message: FoxgloveMessage) -> Self {
        Self { topic, schema: SchemaSource::Foxglove(message.schema_name), json: message.json }
    }
}

/// The viewer channels' messages of one decoded sample on `key`: its JSON twin on
/// `/<key>`, then its Foxglove views (`/<key>/points`, `/<key>/scene`).
pub fn json_views(key: &str, kind: MessageKind, json: serde_json::Value, bytes: &[u8]) -> Vec<JsonView> {
    let views = match kind {
        MessageKind::Observation => decode(bytes).map(|m| foxglove::observation(&m)),
        MessageKind::Target => decode(bytes).map(|m| foxglove::target(&m)),
        MessageKind::Prediction => decode(bytes).map(|m| foxglove::prediction(&m)),
        MessageKind::WorldState => decode(bytes).map(|m| foxglove::world(&m)),
        MessageKind::SimOccluder => decode(bytes).map(|m| foxglove::occluder(&m)),
        MessageKind::RobotState => decode(bytes).map(|m| foxglove::robot(&m)),
        _ => Ok(Vec::new()),
    };
    let twin = JsonView { topic: format!("/{key}"), schema: SchemaSource::Message(kind), json };
    let views = views.unwrap_or_default().into_iter().map(|v| JsonView::of(format!("/{key}{}", v.topic_suffix), v));
    std::iter::once(twin).chain(views).collect()
}

/// The `/tf` message of a camera pose (an identity where there is none).
pub fn transform_view(pose: Option<&CameraInBase>) -> JsonView {
    let message = pose.unwrap_or(&CameraInBase::IDENTITY).frame_transform();
    JsonView::of(message.topic_suffix.to_owned(), message)
}

/// The wire channel's schema name and description for a payload of `kind`.
pub fn wire_schema(kind: Option<MessageKind>) -> (String, String) {
    let name = kind.map_or("shapeservo.Undecodable".to_owned(), |k| format!("shapeservo.{}", k.name()));
    let description = format!(
        "{name}: shapeservo_protocol message, postcard wire format version {} (DESIGN.md)",
        shapeservo_protocol::PROTOCOL_VERSION
    );
    (name, description)
}

impl<W: Write + Seek> McapRecorder<W> {
    /// A recorder writing to `out`.
    pub fn new(out: W, options: RecordOptions) -> anyhow::Result<Self> {
        if let Some(pose) = &options.camera_in_base {
            pose.validate().context("the camera pose")?;
        }
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("shapeservo")
            .create(out)
            .map_err(mcap_err)?;
        Ok(Self {
            writer,
            options,
            channels: BTreeMap::new(),
            keys: Default::default(),
            wrote_transform: false,
            summary: RecordSummary::default(),
        })
    }

    /// The channel of `topic`, made on first use. `None` where the topic already has a
    /// channel of another schema.
    fn channel(
        &mut self,
        topic: &str,
        schema: (&str, &str, &[u8]),
        encoding: &str,
        key: &str,
    ) -> anyhow::Result<Option<(u16, u32)>> {
        let (name, schema_encoding, data) = schema;
        if let Some((id, existing, sequence)) = self.channels.get_mut(topic) {
            if existing != name {
                return Ok(None);
            }
            *sequence = sequence.wrapping_add(1);
            return Ok(Some((*id, *sequence)));
        }
        let schema_id = self.writer.add_schema(name, schema_encoding, data).map_err(mcap_err)?;
        let metadata = BTreeMap::from([(KEY_METADATA.to_owned(), key.to_owned())]);
        let id = self.writer.add_channel(schema_id, topic, encoding, &metadata).map_err(mcap_err)?;
        self.channels.insert(topic.to_owned(), (id, name.to_owned(), 1));
        self.summary.channels = self.channels.len();
        Ok(Some((id, 1)))
    }

    fn write(&mut self, channel: Option<(u16, u32)>, log_time: u64, publish_time: u64, data: &[u8]) -> anyhow::Result<bool> {
        let Some((channel_id, sequence)) = channel else { return Ok(false) };
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time, publish_time };
        self.writer.write_to_known_channel(&header, data).map_err(mcap_err)?;
        Ok(true)
    }

    fn write_json(&mut self, view: &JsonView, key: &str, times: (u64, u64)) -> anyhow::Result<bool> {
        let channel = match self.channels.get(&view.topic) {
            // The schema text is only needed for a new channel.
            Some(_) => self.channel(&view.topic, (&view.schema.name(), "jsonschema", &[]), JSON_ENCODING, key)?,
            None => {
                let schema = view.schema.json_schema();
                self.channel(&view.topic, (&view.schema.name(), "jsonschema", schema.as_bytes()), JSON_ENCODING, key)?
            }
        };
        self.write(channel, times.0, times.1, view.json.to_string().as_bytes())
    }

    /// The `base` → `camera` transform, once, before the first message.
    fn write_transform(&mut self, log_time: u64) -> anyhow::Result<()> {
        if self.options.camera_in_base.is_none() {
            tracing::warn!("no camera pose given: /tf places the camera frame on the base frame");
            let note = mcap::records::Metadata {
                name: "shapeservo.extrinsics".into(),
                metadata: BTreeMap::from([("camera_in_base".to_owned(), "identity: no calibration was given".to_owned())]),
            };
            self.writer.write_metadata(&note).map_err(mcap_err)?;
        }
        let tf = transform_view(self.options.camera_in_base.as_ref());
        self.write_json(&tf, "", (log_time, log_time))?;
        self.wrote_transform = true;
        Ok(())
    }

    /// Records one sample received at `log_time_ns`.
    pub fn record(&mut self, key: &str, bytes: &[u8], log_time_ns: u64) -> anyhow::Result<()> {
        if self.options.views && !self.wrote_transform {
            self.write_transform(log_time_ns)?;
        }
        let decoded = decode_to_json(bytes).ok();
        let kind = decoded.as_ref().map(|(kind, _)| *kind);
        let publish_time = decoded
            .as_ref()
            .and_then(|(_, v)| v["header"]["stamp_ns"].as_u64())
            .unwrap_or(log_time_ns);
        let times = (log_time_ns, publish_time);
        if self.keys.insert(key.to_owned()) {
            self.summary.keys = self.keys.len();
        }
        // The wire channel keeps the kind of the key's first message; a later message of
        // another kind (or one that does not decode) is kept there all the same.
        let raw_topic = format!("{RAW_PREFIX}{key}");
        let (type_name, description) = wire_schema(kind);
        let existing = self.channels.get(&raw_topic).map(|(_, name, _)| name.clone());
        let wire_name = existing.unwrap_or(type_name);
        let wire = self.channel(&raw_topic, (&wire_name, WIRE_SCHEMA_ENCODING, description.as_bytes()), WIRE_ENCODING, key)?;
        self.write(wire, log_time_ns, publish_time, bytes)?;
        self.summary.messages += 1;
        self.summary.bytes += bytes.len() as u64;
        if decoded.is_none() {
            self.summary.undecodable += 1;
        }
        let (Some((kind, value)), true) = (decoded, self.options.views) else { return Ok(()) };
        let mut views = json_views(key, kind, value, bytes).into_iter();
        // The twin first: a key whose kind changed writes no views.
        if let Some(twin) = views.next()
            && !self.write_json(&twin, key, times)?
        {
            self.summary.off_kind += 1;
            return Ok(());
        }
        for view in views {
            self.write_json(&view, key, times)?;
        }
        Ok(())
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> anyhow::Result<RecordSummary> {
        self.writer.finish().map_err(mcap_err)?;
        Ok(self.summary)
    }
}

/// The camera pose a recording's `/tf` carries: from a pose file, or from the camera of a
/// sim scenario, or none.
pub fn camera_pose(pose_file: Option<&Path>, sim_scenario: Option<&Path>) -> anyhow::Result<Option<CameraInBase>> {
    let read = |path: &Path| std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()));
    if let Some(path) = pose_file {
        let pose: CameraInBase =
            serde_json::from_str(&read(path)?).with_context(|| format!("{} is not a camera pose", path.display()))?;
        pose.validate().with_context(|| format!("the camera pose in {}", path.display()))?;
        return Ok(Some(pose));
    }
    let Some(path) = sim_scenario else { return Ok(None) };
    let scenario = shapeservo_sim::Scenario::from_json_str(&read(path)?)
        .with_context(|| format!("{} is not a sim scenario", path.display()))?;
    let extrinsics = shapeservo_sim::Extrinsics::from_camera_params(&scenario.camera)
        .with_context(|| format!("the camera of {}", path.display()))?;
    Ok(Some(CameraInBase::from_camera_from_base(&extrinsics.camera_from_world)))
}

/// The keys a recording of `cell` (or of everything) subscribes to.
pub fn record_keys(cell: Option<&CellId>) -> anyhow::Result<Vec<OwnedKeyExpr>> {
    Ok(match cell {
        Some(cell) => vec![keys::cell_all(cell)?, keys::cell_sim_all(cell)?],
        None => vec![keys::everything()?, keys::sim_all()?],
    })
}

/// Records every sample under `cell` (or everything) into `path` until `stop` resolves or
/// `duration` passes. The file is complete (with its summary) whenever this returns `Ok`.
pub async fn record(
    session: &zenoh::Session,
    cell: Option<&CellId>,
    path: &Path,
    duration: Option<Duration>,
    options: RecordOptions,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RecordSummary> {
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let keys = record_keys(cell)?;
    use shapeservo_protocol::session::for_each_sample;
    if options.ros2 {
        let mut recorder = crate::ros2::Ros2Recorder::new(BufWriter::new(file))?;
        for_each_sample::<anyhow::Error>(session, &keys, duration, stop, |key, bytes, t| recorder.record(key, bytes, t)).await?;
        return recorder.finish();
    }
    let mut recorder = McapRecorder::new(BufWriter::new(file), options)?;
    for_each_sample::<anyhow::Error>(session, &keys, duration, stop, |key, bytes, t| recorder.record(key, bytes, t)).await?;
    recorder.finish()
}

/// One message of a recording, as replay sends it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recorded {
    pub key: String,
    pub log_time_ns: u64,
    pub payload: Vec<u8>,
}

/// The wire messages of an MCAP recording, in file order.
///
/// The file's records are read with the `mcap` crate's sans-io reader, with a record
/// length limit of the file's own size, and the records inside each chunk are walked
/// here, each checked against what is left of its chunk: the crate's own chunk reader
/// checks neither, and a record length near `u64::MAX`, or one longer than its chunk,
/// overflowed its arithmetic (found by the `mcap` fuzz target). Compressed chunks are
/// refused: this build has no decompressor, and `shapeservo record` writes none.
pub fn read_recording(bytes: &[u8]) -> anyhow::Result<Vec<Recorded>> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(bytes.len()).with_emit_chunks(true),
    );
    let mut rest = bytes;
    let mut file = RecordingReader::default();
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err)? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => file.record(opcode, data)?,
        }
    }
    Ok(file.out)
}

/// The channels seen so far and the wire messages read.
#[derive(Default)]
struct RecordingReader {
    /// Channel id → the key of a wire channel; viewer channels are left out.
    channels: BTreeMap<u16, String>,
    /// Every channel id seen.
    known: std::collections::BTreeSet<u16>,
    out: Vec<Recorded>,
}

impl RecordingReader {
    fn record(&mut self, opcode: u8, data: &[u8]) -> anyhow::Result<()> {
        use mcap::records::{Record, op};
        // Only the records replay needs are parsed: the crate's parser of the others
        // (attachments among them) indexes past a short record's end.
        if ![op::CHANNEL, op::MESSAGE, op::CHUNK].contains(&opcode) {
            return Ok(());
        }
        match mcap::parse_record(opcode, data).map_err(mcap_err)? {
            Record::Channel(channel) => {
                // A wire channel's key is in its metadata (its topic without `/raw/` where
                // that is missing); recordings made before the `x-` prefix used the key
                // itself as topic.
                let key = match channel.message_encoding.as_str() {
                    WIRE_ENCODING => Some(channel.metadata.get(KEY_METADATA).cloned().unwrap_or_else(|| {
                        channel.topic.strip_prefix(RAW_PREFIX).unwrap_or(&channel.topic).to_owned()
                    })),
                    LEGACY_WIRE_ENCODING => Some(channel.topic),
                    _ => None,
                };
                if let Some(key) = key {
                    self.channels.insert(channel.id, key);
                }
                self.known.insert(channel.id);
            }
            Record::Message { header, data } => {
                anyhow::ensure!(
                    self.known.contains(&header.channel_id),
                    "a message on channel {} before that channel",
                    header.channel_id
                );
                if let Some(key) = self.channels.get(&header.channel_id) {
                    self.out.push(Recorded { key: key.clone(), log_time_ns: header.log_time, payload: data.into_owned() });
                }
            }
            Record::Chunk { header, data } => {
                anyhow::ensure!(header.compression.is_empty(), "a chunk compressed with {:?}: this build reads uncompressed chunks only", header.compression);
                // opcode u8, length u64 little-endian, then that many bytes; repeated.
                let mut records: &[u8] = &data;
                while !records.is_empty() {
                    anyhow::ensure!(records.len() >= 9, "a chunk ends inside a record header");
                    let (opcode, len) = (records[0], u64::from_le_bytes(records[1..9].try_into().context("record length")?));
                    let body = &records[9..];
                    let len = usize::try_from(len).ok().filter(|len| *len <= body.len());
                    let len = len.with_context(|| format!("a record of opcode {opcode:#04x} is longer than its chunk"))?;
                    self.record(opcode, &body[..len])?;
                    records = &body[len..];
                }
            }
            _ => {}
        }
        Ok(())
    }
}

pub use keys::remap_cell;

/// What replay sent.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReplaySummary {
    pub messages: u64,
    pub keys: usize,
    pub seconds: f64,
}

/// Publishes `messages` in order; `rate` scales time (1 = as recorded, 2 = twice as fast,
/// 0 = as fast as possible). With `cell`, every message goes to that cell instead.
pub async fn replay(
    session: &zenoh::Session,
    messages: &[Recorded],
    rate: f64,
    cell: Option<&CellId>,
) -> anyhow::Result<ReplaySummary> {
    anyhow::ensure!(rate.is_finite() && rate >= 0.0, "the rate must be 0 (as fast as possible) or positive");
    let mut publishers: BTreeMap<String, zenoh::pubsub::Publisher<'static>> = BTreeMap::new();
    let started = tokio::time::Instant::now();
    let first = messages.first().map_or(0, |m| m.log_time_ns);
    for m in messages {
        if rate > 0.0 {
            let offset = Duration::from_nanos(m.log_time_ns.saturating_sub(first)).div_f64(rate);
            tokio::time::sleep_until(started + offset).await;
        }
        let key = match cell {
            Some(c) => remap_cell(&m.key, c),
            None => m.key.clone(),
        };
        if !publishers.contains_key(&key) {
            let expr = OwnedKeyExpr::autocanonize(key.clone()).map_err(|e| anyhow::anyhow!("recorded key {key:?}: {e}"))?;
            let publisher = session
                .declare_publisher(expr)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))?;
            publishers.insert(key.clone(), publisher);
        }
        if let Some(p) = publishers.get(&key) {
            p.put(m.payload.clone()).await.map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))?;
        }
    }
    Ok(ReplaySummary { messages: messages.len() as u64, keys: publishers.len(), seconds: started.elapsed().as_secs_f64() })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Recordings whose chunk holds a record of length near `u64::MAX`, or one longer than
    /// the chunk (the `mcap` fuzz target's finds), are refused with an error; the crate's
    /// own message stream panicked on both with an arithmetic overflow.
    #[test]
    fn a_record_longer_than_the_file_is_an_error_not_a_panic() {
        for bytes in [
            &include_bytes!("../../../fuzz/seeds/mcap/chunk-record-length-overflow")[..],
            &include_bytes!("../../../fuzz/seeds/mcap/chunk-record-longer-than-chunk")[..],
        ] {
            assert!(read_recording(bytes).is_err());
        }
        // An attachment too short for its own header: records replay does not use are
        // skipped, not parsed (the crate's parser of them panicked).
        let attachment = read_recording(include_bytes!("../../../fuzz/seeds/mcap/short-attachment"));
        assert!(attachment.as_ref().map_or(true, |m| m.is_empty()), "{attachment:?}");
        // The good seeds read: the recorder's own file, and one from before the `x-`
        // prefix and the `/raw` topics.
        for seed in [&include_bytes!("../../../fuzz/seeds/mcap/three-keys")[..], include_bytes!("../../../fuzz/seeds/mcap/three-keys-legacy")] {
            let good = read_recording(seed).unwrap_or_else(|e| panic!("{e}"));
            let keys: Vec<&str> = good.iter().map(|m| m.key.as_str()).collect();
            assert_eq!(keys, ["shapeservo/cell1/camera/d455/observation", "shapeservo/cell1/robot/robot/state", "shapeservo/cell1/planner/command"]);
        }
    }

    #[test]
    fn a_recording_reads_back_byte_identical_and_in_order_with_one_channel_per_topic() {
        let a = shapeservo_protocol::encode(&shapeservo_protocol::samples::observation(8, 3)).unwrap();
        let b = shapeservo_protocol::encode(&shapeservo_protocol::samples::velocity_command()).unwrap();
        let garbage = vec![0xff, 0x00, 0x13];
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut rec = McapRecorder::new(&mut buf, RecordOptions::default()).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &a, 10).unwrap();
        rec.record("shapeservo/c/planner/command", &b, 20).unwrap();
        rec.record("shapeservo/c/planner/command", &garbage, 30).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &a, 40).unwrap();
        // A key whose kind changes keeps its first kind's channels; the other is kept raw.
        rec.record("shapeservo/c/planner/command", &a, 50).unwrap();
        let summary = rec.finish().unwrap();
        let bytes_in = (3 * a.len() + b.len() + 3) as u64;
        assert_eq!(summary, RecordSummary { messages: 5, keys: 2, undecodable: 1, bytes: bytes_in, channels: 7, off_kind: 1 });
        let bytes = buf.into_inner();
        let back = read_recording(&bytes).unwrap();
        let got: Vec<(&str, u64, &[u8])> = back.iter().map(|m| (m.key.as_str(), m.log_time_ns, m.payload.as_slice())).collect();
        assert_eq!(
            got,
            vec![
                ("shapeservo/c/camera/observation/cam", 10, a.as_slice()),
                ("shapeservo/c/planner/command", 20, b.as_slice()),
                ("shapeservo/c/planner/command", 30, garbage.as_slice()),
                ("shapeservo/c/camera/observation/cam", 40, a.as_slice()),
                ("shapeservo/c/planner/command", 50, a.as_slice()),
            ]
        );
        let messages: Vec<_> = mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).collect();
        let mut topics: BTreeMap<String, (String, String)> = BTreeMap::new();
        for m in &messages {
            let schema = m.channel.schema.as_ref().unwrap();
            let entry = (schema.name.clone(), m.channel.message_encoding.clone());
            // One channel per topic, and one schema per channel.
            assert_eq!(topics.entry(m.channel.topic.clone()).or_insert_with(|| entry.clone()), &entry);
        }
        let expected = [
            ("/raw/shapeservo/c/camera/observation/cam", "shapeservo.Observation", WIRE_ENCODING),
            ("/raw/shapeservo/c/planner/command", "shapeservo.VelocityCommand", WIRE_ENCODING),
            ("/shapeservo/c/camera/observation/cam", "shapeservo.Observation", JSON_ENCODING),
            ("/shapeservo/c/camera/observation/cam/points", "foxglove.PointCloud", JSON_ENCODING),
            ("/shapeservo/c/camera/observation/cam/scene", "foxglove.SceneUpdate", JSON_ENCODING),
            ("/shapeservo/c/planner/command", "shapeservo.VelocityCommand", JSON_ENCODING),
            ("/tf", "foxglove.FrameTransform", JSON_ENCODING),
        ];
        let got: Vec<(&str, &str, &str)> = topics.iter().map(|(t, (s, e))| (t.as_str(), s.as_str(), e.as_str())).collect();
        assert_eq!(got, expected);
        // Every JSON message parses; the decoded twins carry their header.
        for m in messages.iter().filter(|m| m.channel.message_encoding == JSON_ENCODING) {
            assert_eq!(m.channel.schema.as_ref().unwrap().encoding, "jsonschema");
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if m.channel.schema.as_ref().unwrap().name.starts_with("shapeservo.") {
                assert!(v["header"]["seq"].is_u64(), "{v}");
            }
        }
        // No camera pose was given: /tf is an identity, at the first message's time.
        let tf = messages.iter().find(|m| m.channel.topic == "/tf").unwrap();
        assert_eq!(tf.log_time, 10);
        let tf: serde_json::Value = serde_json::from_slice(&tf.data).unwrap();
        assert_eq!(tf["rotation"]["w"], 1.0);
    }

    #[test]
    fn without_views_only_the_wire_channels_are_written() {
        let a = shapeservo_protocol::encode(&shapeservo_protocol::samples::observation(8, 3)).unwrap();
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut rec = McapRecorder::new(&mut buf, RecordOptions { views: false, ..Default::default() }).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &a, 10).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &[1, 2], 20).unwrap();
        let summary = rec.finish().unwrap();
        assert_eq!((summary.channels, summary.undecodable), (1, 1));
        let bytes = buf.into_inner();
        assert_eq!(read_recording(&bytes).unwrap().len(), 2);
    }

    #[test]
    fn a_camera_pose_that_is_not_a_rotation_is_refused() {
        let bad = CameraInBase { translation_m: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.5, 0.5] };
        let options = RecordOptions { camera_in_base: Some(bad), ..Default::default() };
        let err = McapRecorder::new(std::io::Cursor::new(Vec::new()), options).unwrap_err();
        assert!(format!("{err:#}").contains("norm"), "{err:#}");
    }

    #[test]
    fn the_cell_chunk_is_remapped_and_global_keys_are_left_alone() {
        let cell = CellId::new("lab2").unwrap();
        assert_eq!(remap_cell("shapeservo/c1/planner/command", &cell), "shapeservo/lab2/planner/command");
        assert_eq!(remap_cell("shapeservo/c1/@sim/world", &cell), "shapeservo/lab2/@sim/world");
        assert_eq!(remap_cell("shapeservo/@predictor/p/model", &cell), "shapeservo/@predictor/p/model");
        // The predictor's model keys belong to no cell.
        let model = keys::model_package(&shapeservo_protocol::PredictorId::new("gpu0").unwrap()).unwrap();
        assert_eq!(remap_cell(model.as_str(), &cell), model.as_str());
    }
}
