//! shapeservo messages as ROS 2 messages, CDR-encoded: which ROS topic each key's message
//! goes to, and as what.
//!
//! | shapeservo key | ROS 2 topic | type |
//! |---|---|---|
//! | `shapeservo/<cell>/camera/<camera>/observation` | `…/camera/<camera>/points`, `…/features` | `sensor_msgs/PointCloud2` (camera frame), `std_msgs/Float64MultiArray` |
//! | `shapeservo/<cell>/robot/<robot>/state` | `…/robot/<robot>/pose`, `…/velocity` | `geometry_msgs/PoseStamped`, `TwistStamped` (base frame) |
//! | `shapeservo/<cell>/planner/command` | `…/planner/command` | `geometry_msgs/TwistStamped` (base frame) |
//! | `shapeservo/<cell>/planner/target` | `…/planner/target/features`, `…/points` | `std_msgs/Float64MultiArray`, `sensor_msgs/PointCloud2` |
//! | `shapeservo/<cell>/predictor/prediction` | `…/predictor/prediction` | `sensor_msgs/PointCloud2` (camera frame) |
//! | `shapeservo/<cell>/@sim/world` | `…/sim/world/truth` | `sensor_msgs/PointCloud2` (base frame) |
//!
//! Topics are the key with a leading `/`, `@` dropped from `@sim`, and any character ROS
//! names do not allow (ids may hold `-` and `.`) written `_`.

use shapeservo_protocol::{Observation, Prediction, RobotState, Target, VelocityCommand, WorldState};

use super::cdr::{CdrError, CdrReader, CdrWriter};
use super::types::{self, RosType};
use crate::record::foxglove::{self, BASE_FRAME, Color};

/// One ROS 2 message, ready for a topic.
#[derive(Debug, Clone)]
pub struct RosMessage {
    /// Fully qualified ROS topic name (`/shapeservo/c1/planner/command`).
    pub topic: String,
    pub ros_type: &'static RosType,
    /// CDR bytes, encapsulation header included.
    pub cdr: Vec<u8>,
}

/// One key chunk as a ROS name token: letters, digits and `_`, not starting with a digit.
fn ros_token(chunk: &str) -> String {
    let mut token: String =
        chunk.trim_start_matches('@').chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    if token.chars().next().is_none_or(|c| c.is_ascii_digit()) {
        token.insert(0, 'n');
    }
    token
}

/// The ROS topic of a shapeservo key, with `suffix` chunks appended.
pub fn ros_topic(key: &str, suffix: &[&str]) -> String {
    let tokens: Vec<String> = key.split('/').chain(suffix.iter().copied()).map(ros_token).collect();
    format!("/{}", tokens.join("/"))
}

/// std_msgs/Header.
fn header(w: &mut CdrWriter, stamp_ns: u64, frame_id: &str) {
    let sec = i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX);
    w.i32(sec).u32((stamp_ns % 1_000_000_000) as u32).string(frame_id);
}

/// The PCL convention for colour: one FLOAT32 field `rgb` whose bytes are b, g, r, 0.
fn rgb(c: Color) -> [u8; 4] {
    let [r, g, b, _] = foxglove::colour_bytes(c);
    [b, g, r, 0]
}

/// sensor_msgs/PointCloud2: one row of points, x y z and rgb as FLOAT32, 16 bytes a point.
pub fn point_cloud2(stamp_ns: u64, frame_id: &str, points: &[[f64; 3]], colours: &[Color]) -> Vec<u8> {
    const FLOAT32: u8 = 7;
    let mut w = CdrWriter::new();
    header(&mut w, stamp_ns, frame_id);
    w.u32(1).len(points.len());
    w.len(4);
    for (i, name) in ["x", "y", "z", "rgb"].iter().enumerate() {
        w.string(name).u32(4 * i as u32).u8(FLOAT32).u32(1);
    }
    w.bool(false).u32(16).len(16 * points.len());
    let mut data = Vec::with_capacity(16 * points.len());
    for (p, c) in points.iter().zip(colours) {
        for v in p {
            data.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        data.extend_from_slice(&rgb(*c));
    }
    w.bytes(&data).bool(true);
    w.finish()
}

fn vector3(w: &mut CdrWriter, v: [f64; 3]) {
    w.f64(v[0]).f64(v[1]).f64(v[2]);
}

/// geometry_msgs/PoseStamped at `position`, orientation unknown (identity).
pub fn pose_stamped(stamp_ns: u64, frame_id: &str, position: [f64; 3]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, stamp_ns, frame_id);
    vector3(&mut w, position);
    w.f64(0.0).f64(0.0).f64(0.0).f64(1.0);
    w.finish()
}

/// geometry_msgs/TwistStamped with `linear`, no angular part.
pub fn twist_stamped(stamp_ns: u64, frame_id: &str, linear: [f64; 3]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    header(&mut w, stamp_ns, frame_id);
    vector3(&mut w, linear);
    vector3(&mut w, [0.0; 3]);
    w.finish()
}

/// std_msgs/Float64MultiArray: one dimension named `label`.
pub fn float64_multi_array(label: &str, data: &[f64]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.len(1).string(label).len(data.len()).len(data.len()).u32(0);
    w.len(data.len());
    for v in data {
        w.f64(*v);
    }
    w.finish()
}

/// The data of a std_msgs/Float64MultiArray (its layout is read and not used).
pub fn read_float64_multi_array(cdr: &[u8]) -> Result<Vec<f64>, CdrError> {
    let mut r = CdrReader::new(cdr)?;
    // dim: label (string), size, stride; each at least 12 bytes.
    for _ in 0..r.len("layout.dim", 12)? {
        r.string("layout.dim.label")?;
        r.u32("layout.dim.size")?;
        r.u32("layout.dim.stride")?;
    }
    r.u32("layout.data_offset")?;
    let n = r.len("data", 8)?;
    (0..n).map(|_| r.f64("data")).collect()
}

fn message(key: &str, suffix: &[&str], ros_type: &'static RosType, cdr: Vec<u8>) -> RosMessage {
    RosMessage { topic: ros_topic(key, suffix), ros_type, cdr }
}

fn uniform(colour: Color, n: usize) -> Vec<Color> {
    vec![colour; n]
}

pub fn observation(key: &str, obs: &Observation) -> Vec<RosMessage> {
    let stamp = obs.header.stamp_ns;
    let colours = foxglove::point_colours(obs);
    let base = key.trim_end_matches("/observation");
    vec![
        message(base, &["points"], &types::POINT_CLOUD2, point_cloud2(stamp, obs.frame.name(), &obs.points, &colours)),
        message(base, &["features"], &types::FLOAT64_MULTI_ARRAY, float64_multi_array("features", &obs.features)),
    ]
}

pub fn robot(key: &str, state: &RobotState) -> Vec<RosMessage> {
    let stamp = state.header.stamp_ns;
    let base = key.trim_end_matches("/state");
    vec![
        message(base, &["pose"], &types::POSE_STAMPED, pose_stamped(stamp, BASE_FRAME, state.position_m)),
        message(base, &["velocity"], &types::TWIST_STAMPED, twist_stamped(stamp, BASE_FRAME, state.applied_velocity_mps)),
    ]
}

pub fn command(key: &str, command: &VelocityCommand) -> Vec<RosMessage> {
    // A command's velocity is validated to three components.
    let mut v = [0.0; 3];
    v.iter_mut().zip(&command.velocity_mps).for_each(|(o, i)| *o = *i);
    vec![message(key, &[], &types::TWIST_STAMPED, twist_stamped(command.header.stamp_ns, BASE_FRAME, v))]
}

pub fn target(key: &str, target: &Target) -> Vec<RosMessage> {
    let mut out = vec![message(key, &["features"], &types::FLOAT64_MULTI_ARRAY, float64_multi_array("features", &target.features))];
    if !target.points.is_empty() {
        let colours = uniform(foxglove::TARGET, target.points.len());
        out.push(message(key, &["points"], &types::POINT_CLOUD2, point_cloud2(target.header.stamp_ns, target.frame.name(), &target.points, &colours)));
    }
    out
}

pub fn prediction(key: &str, prediction: &Prediction) -> Vec<RosMessage> {
    let colours = uniform(foxglove::PREDICTED, prediction.points.len());
    let cdr = point_cloud2(prediction.header.stamp_ns, prediction.frame.name(), &prediction.points, &colours);
    vec![message(key, &[], &types::POINT_CLOUD2, cdr)]
}

pub fn world(key: &str, world: &WorldState) -> Vec<RosMessage> {
    let colours = uniform(foxglove::TRUTH, world.nodes.len());
    let cdr = point_cloud2(world.header.stamp_ns, BASE_FRAME, &world.nodes, &colours);
    vec![message(key, &["truth"], &types::POINT_CLOUD2, cdr)]
}

/// The ROS 2 messages of one shapeservo payload received on `key`; none for a payload
/// that does not decode or a kind ROS 2 is not given.
pub fn ros_messages(key: &str, bytes: &[u8]) -> Vec<RosMessage> {
    use shapeservo_protocol::{MessageKind, decode, peek_kind};
    let messages = match peek_kind(bytes) {
        Ok(MessageKind::Observation) => decode(bytes).map(|m| observation(key, &m)),
        Ok(MessageKind::RobotState) => decode(bytes).map(|m| robot(key, &m)),
        Ok(MessageKind::VelocityCommand) => decode(bytes).map(|m| command(key, &m)),
        Ok(MessageKind::Target) => decode(bytes).map(|m| target(key, &m)),
        Ok(MessageKind::Prediction) => decode(bytes).map(|m| prediction(key, &m)),
        Ok(MessageKind::WorldState) => decode(bytes).map(|m| world(key, &m)),
        _ => return Vec::new(),
    };
    messages.unwrap_or_default()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The worked PoseStamped example: position (1, 2, 3), identity, stamp {1, 2}, `map`.
    #[test]
    fn a_pose_stamped_is_76_bytes_with_its_doubles_aligned() {
        let cdr = pose_stamped(1_000_000_002, "map", [1.0, 2.0, 3.0]);
        assert_eq!(cdr.len(), 76);
        assert_eq!(&cdr[20..28], &1.0f64.to_le_bytes());
        // A 9-character frame id leaves the doubles 2 bytes of padding.
        assert_eq!(pose_stamped(0, "base_link", [0.0; 3]).len(), 84);
    }

    #[test]
    fn a_float64_multi_array_reads_back_and_a_forged_one_is_refused() {
        let cdr = float64_multi_array("x", &[1.0, 2.0]);
        assert_eq!(cdr.len(), 52);
        assert_eq!(read_float64_multi_array(&cdr).unwrap(), [1.0, 2.0]);
        assert!(read_float64_multi_array(&cdr[..cdr.len() - 3]).is_err());
        let mut forged = cdr.clone();
        // The data count (after the header, the one dimension and the data offset).
        forged[28..32].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(read_float64_multi_array(&forged).is_err());
    }

    #[test]
    fn bridge_options_refuse_names_and_domains_ros_2_does_not_take() {
        use crate::ros2::bridge::BridgeOptions;
        assert!(BridgeOptions::default().validate().is_ok());
        for node in ["", "2fast", "my/node", "a-b"] {
            assert!(BridgeOptions { node: node.into(), ..BridgeOptions::default() }.validate().is_err(), "{node}");
        }
        assert!(BridgeOptions { domain: 233, ..BridgeOptions::default() }.validate().is_err());
    }

    #[test]
    fn keys_become_valid_ros_names() {
        assert_eq!(ros_topic("shapeservo/c1/@sim/world", &["truth"]), "/shapeservo/c1/sim/world/truth");
        assert_eq!(ros_topic("shapeservo/lab-2/camera/d4.5/observation", &[]), "/shapeservo/lab_2/camera/d4_5/observation");
        assert_eq!(ros_topic("shapeservo/2/planner/command", &[]), "/shapeservo/n2/planner/command");
    }
}
