//! The Foxglove view of a cell: its messages as Foxglove's standard schemas (JSON
//! encoding), so that the 3D panel draws them without any set-up.
//!
//! The types below follow the published Foxglove schemas field for field (names, nesting,
//! enum values); their JSON Schemas are derived from them and carry the Foxglove schema
//! name as title, which is what Foxglove recognises a type by.
//!
//! Frames: points (observations, predictions, targets) are in the frame they name
//! (`camera`, as the camera edge publishes them, or `base`); the robot, the sim's truth and
//! its occluder are in the robot base frame (`base`). [`FrameTransform`] links the two.

use base64::Engine;
use schemars::JsonSchema;
use serde::Serialize;
use serde_json::Value;
use shapeservo_protocol::{FilledFrom, Observation, Prediction, RobotState, SimOccluder, Target, WorldState};

/// The frame of camera-frame points.
pub const CAMERA_FRAME: &str = "camera";
/// The robot base frame (the sim's world frame).
pub const BASE_FRAME: &str = "base";

/// A point in time: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch (saturating past 2106).
    pub fn from_ns(ns: u64) -> Self {
        let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
        Self { sec, nsec: (ns % 1_000_000_000) as u32 }
    }
}

/// A span of time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

/// Forever, as a `lifetime`.
const FOREVER: Duration = Duration { sec: 0, nsec: 0 };

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Point3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        position: Vector3 { x: 0.0, y: 0.0, z: 0.0 },
        orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
    };

    fn at(p: [f64; 3]) -> Pose {
        Pose { position: Vector3 { x: p[0], y: p[1], z: p[2] }, ..Pose::IDENTITY }
    }
}

/// RGBA, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    const fn rgb(r: f64, g: f64, b: f64) -> Self {
        Self { r, g, b, a: 1.0 }
    }

}

/// A colour as four bytes, red, green, blue, alpha.
pub fn colour_bytes(c: Color) -> [u8; 4] {
    [c.r, c.g, c.b, c.a].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// The colour of a point the camera saw.
pub const SEEN: Color = Color::rgb(0.15, 0.8, 0.25);
/// The colour of a hidden point filled from the predictor's prediction.
pub const PREDICTED: Color = Color::rgb(1.0, 0.55, 0.0);
/// The colour of a hidden point held from the last shape.
pub const HELD: Color = Color::rgb(0.45, 0.55, 1.0);
/// The colour of a target.
pub const TARGET: Color = Color::rgb(0.95, 0.2, 0.8);
/// The colour of the sim's true shape.
pub const TRUTH: Color = Color::rgb(0.85, 0.85, 0.85);
const GRIPPER: Color = Color::rgb(0.2, 0.9, 0.3);
const OCCLUDER: Color = Color { r: 0.3, g: 0.3, b: 0.3, a: 0.6 };
const TCP: Color = Color::rgb(0.2, 0.6, 1.0);

/// One field of a packed point: its name, byte offset and numeric type.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct PackedElementField {
    pub name: String,
    pub offset: u32,
    /// foxglove.NumericType: 1 UINT8, 2 INT8, 3 UINT16, 4 INT16, 5 UINT32, 6 INT32,
    /// 7 FLOAT32, 8 FLOAT64.
    #[serde(rename = "type")]
    pub kind: u8,
}

const UINT8: u8 = 1;
const FLOAT32: u8 = 7;

/// `foxglove.PointCloud`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct PointCloud {
    pub timestamp: Time,
    pub frame_id: String,
    pub pose: Pose,
    pub point_stride: u32,
    pub fields: Vec<PackedElementField>,
    /// The packed points, base64.
    #[schemars(extend("contentEncoding" = "base64"))]
    pub data: String,
}

/// `foxglove.FrameTransform`: where `child_frame_id` is in `parent_frame_id`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `foxglove.SpherePrimitive` (also the shape of `foxglove.CubePrimitive`).
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SpherePrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub color: Color,
}

/// `foxglove.LinePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct LinePrimitive {
    /// foxglove.LineType: 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST.
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Point3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

const LINE_STRIP: u8 = 0;
const LINE_LOOP: u8 = 1;

/// `foxglove.KeyValuePair`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// `foxglove.SceneEntity`: the primitives this view uses, and the others empty.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<Value>,
    pub cubes: Vec<SpherePrimitive>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<Value>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<Value>,
    pub texts: Vec<Value>,
    pub models: Vec<Value>,
}

impl SceneEntity {
    fn new(timestamp: Time, frame_id: &str, id: &str) -> Self {
        Self {
            timestamp,
            frame_id: frame_id.into(),
            id: id.into(),
            lifetime: FOREVER,
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// `foxglove.SceneEntityDeletion`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    /// foxglove.SceneEntityDeletionType: 0 MATCHING_ID, 1 ALL.
    #[serde(rename = "type")]
    pub kind: u8,
    pub id: String,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
pub struct SceneUpdate {
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

/// One Foxglove message of a view, ready to write.
#[derive(Debug, Clone, PartialEq)]
pub struct FoxgloveMessage {
    /// The suffix appended to the key's topic (`/points`, `/scene`), or the whole topic
    /// where it starts with `/` and no key prefix applies (`/tf`).
    pub topic_suffix: &'static str,
    pub schema_name: &'static str,
    pub json: Value,
}

/// The JSON Schema of each Foxglove type this view writes, by schema name.
pub fn schema(name: &str) -> Option<Value> {
    use shapeservo_protocol::schema::titled_schema;
    Some(match name {
        "foxglove.PointCloud" => titled_schema::<PointCloud>(name),
        "foxglove.SceneUpdate" => titled_schema::<SceneUpdate>(name),
        "foxglove.FrameTransform" => titled_schema::<FrameTransform>(name),
        _ => return None,
    })
}

fn message<T: Serialize>(topic_suffix: &'static str, schema_name: &'static str, value: &T) -> FoxgloveMessage {
    // These types hold only numbers, strings, booleans and vectors of them: serialising
    // cannot fail.
    let json = serde_json::to_value(value).unwrap_or(Value::Null);
    FoxgloveMessage { topic_suffix, schema_name, json }
}

/// The colour of each point of an observation: seen, or hidden and filled by a
/// prediction or held from the last shape.
pub fn point_colours(obs: &Observation) -> Vec<Color> {
    let hidden = match obs.filled_from {
        FilledFrom::Hold => HELD,
        FilledFrom::Prediction { .. } | FilledFrom::None => PREDICTED,
    };
    obs.visible.iter().map(|seen| if *seen { SEEN } else { hidden }).collect()
}

/// Points as x, y, z (f32) and red, green, blue, alpha (u8): 16 bytes a point.
pub fn point_cloud(stamp_ns: u64, frame_id: &str, points: &[[f64; 3]], colours: &[Color]) -> PointCloud {
    let mut data = Vec::with_capacity(points.len() * 16);
    for (p, c) in points.iter().zip(colours) {
        for v in p {
            data.extend_from_slice(&(*v as f32).to_le_bytes());
        }
        data.extend_from_slice(&colour_bytes(*c));
    }
    let field = |name: &str, offset, kind| PackedElementField { name: name.into(), offset, kind };
    PointCloud {
        timestamp: Time::from_ns(stamp_ns),
        frame_id: frame_id.into(),
        pose: Pose::IDENTITY,
        point_stride: 16,
        fields: vec![
            field("x", 0, FLOAT32),
            field("y", 4, FLOAT32),
            field("z", 8, FLOAT32),
            field("red", 12, UINT8),
            field("green", 13, UINT8),
            field("blue", 14, UINT8),
            field("alpha", 15, UINT8),
        ],
        data: base64::engine::general_purpose::STANDARD.encode(data),
    }
}

fn polyline(points: &[[f64; 3]], closed: bool, color: Color, thickness: f64) -> LinePrimitive {
    LinePrimitive {
        kind: if closed { LINE_LOOP } else { LINE_STRIP },
        pose: Pose::IDENTITY,
        thickness,
        scale_invariant: false,
        points: points.iter().map(|p| Point3 { x: p[0], y: p[1], z: p[2] }).collect(),
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

fn sphere(at: [f64; 3], diameter_m: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive { pose: Pose::at(at), size: Vector3 { x: diameter_m, y: diameter_m, z: diameter_m }, color }
}

fn scene(entity: SceneEntity) -> SceneUpdate {
    SceneUpdate { deletions: Vec::new(), entities: vec![entity] }
}

/// Whether ordered points close on themselves (a contour): first and last within the
/// mean spacing. Open curves and surfaces draw as a strip.
fn closes(points: &[[f64; 3]]) -> bool {
    let dist = |a: &[f64; 3], b: &[f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    if points.len() < 4 {
        return false;
    }
    let mean = points.windows(2).map(|w| dist(&w[0], &w[1])).sum::<f64>() / (points.len() - 1) as f64;
    dist(&points[0], &points[points.len() - 1]) < 1.5 * mean
}

/// The ordered points as a line, in `frame`.
fn shape_entity(stamp: Time, frame: &str, id: &str, points: &[[f64; 3]], color: Color) -> SceneEntity {
    let mut entity = SceneEntity::new(stamp, frame, id);
    entity.lines.push(polyline(points, closes(points), color, 0.003));
    entity
}

/// An observation: its points coloured by seen / predicted / held, and the fused shape
/// the features were fitted on, as a line.
pub fn observation(obs: &Observation) -> Vec<FoxgloveMessage> {
    let stamp = obs.header.stamp_ns;
    let mut shape = shape_entity(Time::from_ns(stamp), obs.frame.name(), "shape", &obs.points, SEEN);
    shape.metadata.push(KeyValuePair { key: "filled_from".into(), value: obs.filled_from.label().into() });
    vec![
        message("/points", "foxglove.PointCloud", &point_cloud(stamp, obs.frame.name(), &obs.points, &point_colours(obs))),
        message("/scene", "foxglove.SceneUpdate", &scene(shape)),
    ]
}

/// A target's points (a target given by features alone draws nothing).
pub fn target(target: &Target) -> Vec<FoxgloveMessage> {
    let entity = shape_entity(Time::from_ns(target.header.stamp_ns), target.frame.name(), "target", &target.points, TARGET);
    vec![message("/scene", "foxglove.SceneUpdate", &scene(entity))]
}

/// A prediction's points.
pub fn prediction(prediction: &Prediction) -> Vec<FoxgloveMessage> {
    let entity =
        shape_entity(Time::from_ns(prediction.header.stamp_ns), prediction.frame.name(), "prediction", &prediction.points, PREDICTED);
    vec![message("/scene", "foxglove.SceneUpdate", &scene(entity))]
}

/// The sim's truth: the object's nodes and the gripper, in the base frame.
pub fn world(world: &WorldState) -> Vec<FoxgloveMessage> {
    let mut entity = shape_entity(Time::from_ns(world.header.stamp_ns), BASE_FRAME, "truth", &world.nodes, TRUTH);
    entity.spheres.push(sphere(world.gripper_m, 0.02, GRIPPER));
    vec![message("/scene", "foxglove.SceneUpdate", &scene(entity))]
}

/// The sim's occluder as a thin box facing the camera, or its removal.
pub fn occluder(occluder: &SimOccluder) -> Vec<FoxgloveMessage> {
    let stamp = Time::from_ns(occluder.header.stamp_ns);
    let update = match &occluder.occluder {
        Some(rect) => {
            let mut entity = SceneEntity::new(stamp, BASE_FRAME, "occluder");
            entity.cubes.push(SpherePrimitive {
                pose: Pose::at(rect.center_m),
                size: Vector3 { x: rect.width_m, y: 0.005, z: rect.height_m },
                color: OCCLUDER,
            });
            scene(entity)
        }
        None => SceneUpdate {
            deletions: vec![SceneEntityDeletion { timestamp: stamp, kind: 0, id: "occluder".into() }],
            entities: Vec::new(),
        },
    };
    vec![message("/scene", "foxglove.SceneUpdate", &update)]
}

/// The robot's TCP, in the base frame.
pub fn robot(state: &RobotState) -> Vec<FoxgloveMessage> {
    let mut entity = SceneEntity::new(Time::from_ns(state.header.stamp_ns), BASE_FRAME, "tcp");
    entity.spheres.push(sphere(state.position_m, 0.015, TCP));
    vec![message("/scene", "foxglove.SceneUpdate", &scene(entity))]
}

/// The camera's pose in the base frame, as `/tf` carries it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraInBase {
    /// The camera's optical centre in the base frame, m.
    pub translation_m: [f64; 3],
    /// The camera's orientation in the base frame, as a unit quaternion x, y, z, w.
    pub rotation_xyzw: [f64; 4],
}

impl CameraInBase {
    /// No calibration: the camera frame is taken as the base frame.
    pub const IDENTITY: CameraInBase = CameraInBase { translation_m: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };

    /// From a `camera_from_world` isometry, such as the sim camera's.
    pub fn from_camera_from_base(camera_from_base: &nalgebra::Isometry3<f64>) -> Self {
        let base_from_camera = camera_from_base.inverse();
        let t = base_from_camera.translation.vector;
        let q = base_from_camera.rotation.coords;
        CameraInBase { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.x, q.y, q.z, q.w] }
    }

    /// The map from base-frame points into the camera frame.
    pub fn camera_from_base(&self) -> nalgebra::Isometry3<f64> {
        let [x, y, z, w] = self.rotation_xyzw;
        let rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        nalgebra::Isometry3::from_parts(nalgebra::Translation3::from(nalgebra::Vector3::from(self.translation_m)), rotation).inverse()
    }

    /// Refuses a non-finite pose or a rotation that is not a unit quaternion.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.translation_m.iter().chain(&self.rotation_xyzw).all(|v| v.is_finite()),
            "the camera pose has a non-finite value"
        );
        let norm = self.rotation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
        anyhow::ensure!((norm - 1.0).abs() < 1e-6, "rotation_xyzw has norm {norm}, not 1");
        Ok(())
    }

    /// The static `base` → `camera` transform, valid from time zero.
    pub fn frame_transform(&self) -> FoxgloveMessage {
        let [x, y, z] = self.translation_m;
        let [qx, qy, qz, qw] = self.rotation_xyzw;
        let transform = FrameTransform {
            timestamp: Time { sec: 0, nsec: 0 },
            parent_frame_id: BASE_FRAME.into(),
            child_frame_id: CAMERA_FRAME.into(),
            translation: Vector3 { x, y, z },
            rotation: Quaternion { x: qx, y: qy, z: qz, w: qw },
        };
        message("/tf", "foxglove.FrameTransform", &transform)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use shapeservo_protocol::samples;

    #[test]
    fn a_point_cloud_packs_sixteen_bytes_a_point_coloured_by_visibility() {
        let mut obs = samples::observation(8, 3);
        obs.visible = vec![true, true, false, false, true, true, true, true];
        obs.filled_from = FilledFrom::Hold;
        let cloud = point_cloud(obs.header.stamp_ns, CAMERA_FRAME, &obs.points, &point_colours(&obs));
        let data = base64::engine::general_purpose::STANDARD.decode(&cloud.data).unwrap();
        assert_eq!(data.len(), 8 * 16);
        let x2 = f32::from_le_bytes(data[32..36].try_into().unwrap());
        assert_eq!(x2, obs.points[2][0] as f32);
        assert_eq!(data[44..48], colour_bytes(HELD));
        assert_eq!(data[12..16], colour_bytes(SEEN));
    }

    #[test]
    fn points_go_in_the_frame_their_message_names() {
        let mut obs = samples::observation(8, 3);
        assert_eq!(observation(&obs)[0].json["frame_id"], "camera");
        obs.frame = shapeservo_protocol::Frame::Base;
        let views = observation(&obs);
        assert_eq!(views[0].json["frame_id"], "base");
        assert_eq!(views[1].json["entities"][0]["frame_id"], "base");
    }

    #[test]
    fn the_sim_cameras_pose_inverts_its_extrinsics() {
        let eye = nalgebra::Point3::new(0.2, -0.9, 0.6);
        let e = shapeservo_sim::Extrinsics::look_at(eye, nalgebra::Point3::new(0.0, 0.0, 0.1)).unwrap();
        let pose = CameraInBase::from_camera_from_base(&e.camera_from_world);
        pose.validate().unwrap();
        let p = nalgebra::Point3::new(0.3, 0.1, -0.2);
        assert!((pose.camera_from_base() * p - e.camera_from_world * p).norm() < 1e-12);
        for (a, b) in pose.translation_m.iter().zip(eye.coords.iter()) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(CameraInBase { rotation_xyzw: [0.0, 0.0, 0.0, 2.0], ..pose }.validate().is_err());
    }

    #[test]
    fn each_type_has_a_titled_schema_listing_its_fields() {
        for (name, field) in [
            ("foxglove.PointCloud", "point_stride"),
            ("foxglove.SceneUpdate", "entities"),
            ("foxglove.FrameTransform", "child_frame_id"),
        ] {
            let s = schema(name).unwrap();
            assert_eq!(s["title"], name);
            assert!(s["properties"][field].is_object(), "{s}");
        }
        assert!(schema("foxglove.Unknown").is_none());
    }
}
