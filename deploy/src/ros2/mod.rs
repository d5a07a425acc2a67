//! shapeservo in ROS 2's terms: its messages as ROS 2 messages ([`msgs`], CDR-encoded by
//! [`cdr`], types described in [`types`]), recorded as rosbag2-compatible MCAP
//! ([`Ros2Recorder`], `shapeservo record --ros2`), and published live over Zenoh in
//! rmw_zenoh's format ([`bridge`], `shapeservo ros2-bridge`).

pub mod bridge;
pub mod cdr;
pub mod msgs;
pub mod rmw_zenoh;
pub mod types;

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use crate::record::RecordSummary;

/// Writes a cell's messages as a rosbag2-compatible MCAP file: profile `ros2`, one
/// channel per ROS topic ([`msgs`]), schemas as `ros2msg` text, messages as CDR. Such a
/// file holds only what ROS 2 types carry, so `shapeservo replay` cannot play it back;
/// record without `--ros2` for that.
pub struct Ros2Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Topic → (channel id, messages written).
    channels: BTreeMap<String, (u16, u32)>,
    keys: std::collections::BTreeSet<String>,
    summary: RecordSummary,
}

impl<W: Write + Seek> std::fmt::Debug for Ros2Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Recorder").field("summary", &self.summary).finish_non_exhaustive()
    }
}

impl<W: Write + Seek> Ros2Recorder<W> {
    pub fn new(out: W) -> anyhow::Result<Self> {
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("ros2")
            .library("shapeservo")
            .create(out)
            .map_err(|e| anyhow::anyhow!("MCAP: {e}"))?;
        Ok(Self { writer, channels: BTreeMap::new(), keys: Default::default(), summary: RecordSummary::default() })
    }

    /// Records the ROS 2 messages of one sample received at `log_time_ns`. A payload that
    /// does not decode, or of a kind ROS 2 is not given, is counted and left out.
    pub fn record(&mut self, key: &str, bytes: &[u8], log_time_ns: u64) -> anyhow::Result<()> {
        let mcap_err = |e: mcap::McapError| anyhow::anyhow!("MCAP: {e}");
        if self.keys.insert(key.to_owned()) {
            self.summary.keys = self.keys.len();
        }
        self.summary.messages += 1;
        self.summary.bytes += bytes.len() as u64;
        if shapeservo_protocol::decode_to_json(bytes).is_err() {
            self.summary.undecodable += 1;
            return Ok(());
        }
        for message in msgs::ros_messages(key, bytes) {
            let (channel_id, sequence) = match self.channels.get_mut(&message.topic) {
                Some((id, sequence)) => {
                    *sequence = sequence.wrapping_add(1);
                    (*id, *sequence)
                }
                None => {
                    let t = message.ros_type;
                    let schema = self.writer.add_schema(&t.full_name(), "ros2msg", t.schema_text().as_bytes()).map_err(mcap_err)?;
                    let metadata = BTreeMap::from([
                        ("offered_qos_profiles".to_owned(), String::new()),
                        ("topic_type_hash".to_owned(), t.type_hash()),
                    ]);
                    let id = self.writer.add_channel(schema, &message.topic, "cdr", &metadata).map_err(mcap_err)?;
                    self.channels.insert(message.topic.clone(), (id, 1));
                    self.summary.channels = self.channels.len();
                    (id, 1)
                }
            };
            let header = mcap::records::MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: log_time_ns };
            self.writer.write_to_known_channel(&header, &message.cdr).map_err(mcap_err)?;
        }
        Ok(())
    }

    pub fn finish(mut self) -> anyhow::Result<RecordSummary> {
        self.writer.finish().map_err(|e| anyhow::anyhow!("MCAP: {e}"))?;
        Ok(self.summary)
    }
}
