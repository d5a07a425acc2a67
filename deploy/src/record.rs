//! `shapeservo record` and `shapeservo replay`: every message of a cell to an MCAP file,
//! and back onto Zenoh.
//!
//! Each key gets two channels with the key as topic:
//! - `postcard`: the payload exactly as it travelled (schema `shapeservo.<Kind>`), which is
//!   what replay publishes, byte for byte and in the order received;
//! - `json`: the same message decoded, with a JSON-schema record, so that Foxglove shows
//!   its fields and plots them. Model packages and world snapshots appear there as their
//!   length only. A payload that does not decode is kept on the `postcard` channel (schema
//!   `shapeservo.Undecodable`) and has no JSON twin.
//!
//! Log time is when the recorder received the message; publish time is the sender's
//! header stamp when the payload decodes.

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{CellId, decode_to_json, keys, peek_kind};
use zenoh::key_expr::OwnedKeyExpr;

/// Message encoding of the channels replay publishes.
pub const WIRE_ENCODING: &str = "postcard";
/// Message encoding of the channels for viewers.
pub const JSON_ENCODING: &str = "json";

struct Channels {
    wire: u16,
    json: Option<u16>,
    sequence: u32,
}

/// Writes received samples to an MCAP file.
pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: BTreeMap<String, Channels>,
    json: bool,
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
    pub messages: u64,
    pub keys: usize,
    pub undecodable: u64,
    pub bytes: u64,
}

fn mcap_err(e: mcap::McapError) -> anyhow::Error {
    anyhow::anyhow!("MCAP: {e}")
}

impl<W: Write + Seek> McapRecorder<W> {
    /// A recorder writing to `out`; `json` adds the decoded twin channels.
    pub fn new(out: W, json: bool) -> anyhow::Result<Self> {
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("shapeservo")
            .create(out)
            .map_err(mcap_err)?;
        Ok(Self { writer, channels: BTreeMap::new(), json, summary: RecordSummary::default() })
    }

    fn channels_for(&mut self, key: &str, bytes: &[u8]) -> anyhow::Result<&mut Channels> {
        if !self.channels.contains_key(key) {
            let kind = peek_kind(bytes).ok();
            let type_name = kind.map_or("shapeservo.Undecodable".to_owned(), |k| format!("shapeservo.{}", k.name()));
            let description = format!(
                "{type_name}: shapeservo_protocol message, postcard wire format version {} (DESIGN.md)",
                shapeservo_protocol::PROTOCOL_VERSION
            );
            let wire_schema = self.writer.add_schema(&type_name, "shapeservo-postcard", description.as_bytes()).map_err(mcap_err)?;
            let mut metadata = BTreeMap::new();
            metadata.insert("shapeservo.key".to_owned(), key.to_owned());
            let wire = self.writer.add_channel(wire_schema, key, WIRE_ENCODING, &metadata).map_err(mcap_err)?;
            let json = match (self.json, kind) {
                (true, Some(_)) => {
                    let schema = serde_json::json!({ "title": type_name, "type": "object" }).to_string();
                    let id = self.writer.add_schema(&type_name, "jsonschema", schema.as_bytes()).map_err(mcap_err)?;
                    Some(self.writer.add_channel(id, key, JSON_ENCODING, &metadata).map_err(mcap_err)?)
                }
                _ => None,
            };
            self.channels.insert(key.to_owned(), Channels { wire, json, sequence: 0 });
            self.summary.keys += 1;
        }
        self.channels.get_mut(key).context("channel table")
    }

    /// Records one sample received at `log_time_ns`.
    pub fn record(&mut self, key: &str, bytes: &[u8], log_time_ns: u64) -> anyhow::Result<()> {
        let decoded = decode_to_json(bytes).ok();
        let publish_time = decoded
            .as_ref()
            .and_then(|(_, v)| v["header"]["stamp_ns"].as_u64())
            .unwrap_or(log_time_ns);
        let channels = self.channels_for(key, bytes)?;
        channels.sequence = channels.sequence.wrapping_add(1);
        let (wire, json, sequence) = (channels.wire, channels.json, channels.sequence);
        let header = |channel_id| mcap::records::MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time };
        self.writer.write_to_known_channel(&header(wire), bytes).map_err(mcap_err)?;
        match (json, decoded) {
            (Some(id), Some((_, value))) => {
                self.writer.write_to_known_channel(&header(id), value.to_string().as_bytes()).map_err(mcap_err)?;
            }
            (_, None) => self.summary.undecodable += 1,
            _ => {}
        }
        self.summary.messages += 1;
        self.summary.bytes += bytes.len() as u64;
        Ok(())
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> anyhow::Result<RecordSummary> {
        self.writer.finish().map_err(mcap_err)?;
        Ok(self.summary)
    }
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
    json: bool,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RecordSummary> {
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut recorder = McapRecorder::new(BufWriter::new(file), json)?;
    let keys = record_keys(cell)?;
    shapeservo_protocol::session::for_each_sample::<anyhow::Error>(session, &keys, duration, stop, |key, bytes, t| {
        recorder.record(key, bytes, t)
    })
    .await?;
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
    /// Channel id → (topic, message encoding).
    channels: BTreeMap<u16, (String, String)>,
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
                self.channels.insert(channel.id, (channel.topic, channel.message_encoding));
            }
            Record::Message { header, data } => {
                let (topic, encoding) = self
                    .channels
                    .get(&header.channel_id)
                    .with_context(|| format!("a message on channel {} before that channel", header.channel_id))?;
                if encoding == WIRE_ENCODING {
                    self.out.push(Recorded { key: topic.clone(), log_time_ns: header.log_time, payload: data.into_owned() });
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
            &include_bytes!("../../fuzz/seeds/mcap/chunk-record-length-overflow")[..],
            &include_bytes!("../../fuzz/seeds/mcap/chunk-record-longer-than-chunk")[..],
        ] {
            assert!(read_recording(bytes).is_err());
        }
        // An attachment too short for its own header: records replay does not use are
        // skipped, not parsed (the crate's parser of them panicked).
        let attachment = read_recording(include_bytes!("../../fuzz/seeds/mcap/short-attachment"));
        assert!(attachment.as_ref().map_or(true, |m| m.is_empty()), "{attachment:?}");
        // The good seed reads: the recorder's own file.
        let good = read_recording(include_bytes!("../../fuzz/seeds/mcap/three-keys")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(good.len(), 3);
    }

    #[test]
    fn a_recording_reads_back_byte_identical_and_in_order_with_json_twins() {
        let a = shapeservo_protocol::encode(&shapeservo_protocol::samples::observation(8, 3)).unwrap();
        let b = shapeservo_protocol::encode(&shapeservo_protocol::samples::velocity_command()).unwrap();
        let garbage = vec![0xff, 0x00, 0x13];
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut rec = McapRecorder::new(&mut buf, true).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &a, 10).unwrap();
        rec.record("shapeservo/c/planner/command", &b, 20).unwrap();
        rec.record("shapeservo/c/planner/command", &garbage, 30).unwrap();
        rec.record("shapeservo/c/camera/observation/cam", &a, 40).unwrap();
        let summary = rec.finish().unwrap();
        assert_eq!(summary, RecordSummary { messages: 4, keys: 2, undecodable: 1, bytes: (2 * a.len() + b.len() + 3) as u64 });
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
            ]
        );
        // The viewer channels: JSON for the three decodable messages, each with a schema.
        let json: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.channel.message_encoding == JSON_ENCODING)
            .collect();
        assert_eq!(json.len(), 3);
        for m in &json {
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, "jsonschema");
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert!(v["header"]["seq"].is_u64(), "{v}");
        }
        assert_eq!(json[0].channel.schema.as_ref().unwrap().name, "shapeservo.Observation");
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
