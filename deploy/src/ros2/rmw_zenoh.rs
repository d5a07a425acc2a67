//! rmw_zenoh's wire conventions (ROS 2 Jazzy ≥ 0.2.4, Rolling ≥ 0.6.0), from its design
//! document: the key expression of a topic's data, the attachment on every sample, and
//! the liveliness tokens by which ROS 2 tools see nodes, publishers and subscriptions.

use sha2::{Digest, Sha256};

use super::types::RosType;

/// Where a topic's samples go: `<domain>/<topic without its leading />/<DDS type>/<hash>`.
pub fn data_key(domain: u32, topic: &str, ros_type: &RosType) -> String {
    let topic = topic.strip_prefix('/').unwrap_or(topic);
    let topic = topic.strip_suffix('/').unwrap_or(topic);
    format!("{domain}/{topic}/{}/{}", ros_type.dds_name(), ros_type.type_hash())
}

/// The attachment rmw_zenoh subscribers require on every sample (33 bytes): sequence
/// number (i64 LE, from 1 per publisher), source timestamp (i64 LE, ns since the epoch),
/// the GID's length as LEB128 (16) and the publisher's 16-byte GID.
pub fn attachment(sequence: i64, stamp_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut out = [0u8; 33];
    out[..8].copy_from_slice(&sequence.to_le_bytes());
    out[8..16].copy_from_slice(&stamp_ns.to_le_bytes());
    out[16] = 16;
    out[17..].copy_from_slice(gid);
    out
}

/// The fields of an attachment, or why it is not one.
pub fn parse_attachment(bytes: &[u8]) -> Result<(i64, i64, [u8; 16]), String> {
    if bytes.len() != 33 || bytes[16] != 16 {
        return Err(format!("an rmw_zenoh attachment is 33 bytes with a GID length of 16; got {} bytes", bytes.len()));
    }
    let i64_at = |at: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[at..at + 8]);
        i64::from_le_bytes(b)
    };
    let mut gid = [0u8; 16];
    gid.copy_from_slice(&bytes[17..]);
    Ok((i64_at(0), i64_at(8), gid))
}

/// A stable GID for one publisher or subscription: the first 16 bytes of a SHA-256 of
/// the session id and the entity's token.
pub fn gid(session: &str, token: &str) -> [u8; 16] {
    let digest = Sha256::digest(format!("{session}/{token}").as_bytes());
    let mut out = [0u8; 16];
    out.copy_from_slice(&digest[..16]);
    out
}

/// A name inside a liveliness token: every `/` written `%`.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The QoS these entities offer: reliable, volatile, keep-last 10. A token spells out only
/// what differs from rmw_zenoh's defaults (reliable, volatile, keep-last 42, infinite
/// durations, automatic liveliness).
pub const QOS_RELIABLE_KEEP_LAST_10: &str = "::,10:,:,:,,";

/// What a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    Publisher,
    Subscription,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// A ROS 2 node as liveliness tokens name it, in the default enclave and namespace (`/`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node<'a> {
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The Zenoh session's id.
    pub zid: &'a str,
    /// The node's entity id within the session.
    pub id: u64,
    pub name: &'a str,
}

impl Node<'_> {
    /// `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/%/%/<node>`.
    pub fn token(&self) -> String {
        let Node { domain, zid, id, name } = *self;
        format!("@ros2_lv/{domain}/{zid}/{id}/{id}/NN/%/%/{}", mangle(name))
    }

    /// A publisher or subscription of the node, entity `id`:
    /// `@ros2_lv/<domain>/<zid>/<nid>/<id>/<MP|MS>/%/%/<node>/<topic>/<type>/<hash>/<qos>`.
    pub fn entity_token(&self, id: u64, kind: EntityKind, topic: &str, ros_type: &RosType) -> String {
        let Node { domain, zid, id: node_id, name } = *self;
        format!(
            "@ros2_lv/{domain}/{zid}/{node_id}/{id}/{}/%/%/{}/{}/{}/{}/{QOS_RELIABLE_KEEP_LAST_10}",
            kind.code(),
            mangle(name),
            mangle(topic),
            mangle(&ros_type.dds_name()),
            ros_type.type_hash()
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ros2::types;

    #[test]
    fn keys_and_tokens_follow_rmw_zenohs_design() {
        assert_eq!(
            data_key(0, "/velodyne_points", &types::POINT_CLOUD2),
            "0/velodyne_points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
        );
        assert_eq!(Node { domain: 2, zid: "aac3", id: 0, name: "listener" }.token(), "@ros2_lv/2/aac3/0/0/NN/%/%/listener");
        let bridge = Node { domain: 0, zid: "z", id: 0, name: "shapeservo_bridge" };
        let token = bridge.entity_token(1, EntityKind::Publisher, "/a/b", &types::TWIST_STAMPED);
        assert!(token.starts_with("@ros2_lv/0/z/0/1/MP/%/%/shapeservo_bridge/%a%b/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_"), "{token}");
        assert!(token.ends_with("/::,10:,:,:,,"), "{token}");
    }

    #[test]
    fn an_attachment_round_trips_and_a_short_one_is_refused() {
        let gid = gid("zid", "token");
        let a = attachment(7, 1_700_000_000_123_456_789, &gid);
        assert_eq!(parse_attachment(&a).unwrap(), (7, 1_700_000_000_123_456_789, gid));
        assert!(parse_attachment(&a[..32]).is_err());
    }
}
