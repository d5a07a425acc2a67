//! The ROS 2 message types the bridge and `record --ros2` use, described once: from each
//! description come its `.msg` text (the `ros2msg` schema of an MCAP channel), its DDS
//! type name (in rmw_zenoh's key expressions) and its RIHS01 type hash (REP-2011).
//!
//! The layouts are those of ROS 2 Jazzy's `common_interfaces` and `rcl_interfaces`.

use sha2::{Digest, Sha256};

/// A field's element type.
#[derive(Debug, Clone, Copy)]
pub enum Base {
    Bool,
    Uint8,
    Int32,
    Uint32,
    Float64,
    String,
    Nested(&'static RosType),
}

/// Single value or unbounded sequence (the only shapes these types use).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Single,
    Sequence,
}

#[derive(Debug, Clone, Copy)]
pub struct Field {
    pub name: &'static str,
    pub base: Base,
    pub shape: Shape,
}

/// A constant of a message (part of its `.msg` text, not of its layout or hash).
#[derive(Debug, Clone, Copy)]
pub struct Constant {
    pub ros_type: &'static str,
    pub name: &'static str,
    pub value: &'static str,
}

/// One ROS 2 message type.
#[derive(Debug)]
pub struct RosType {
    pub package: &'static str,
    pub name: &'static str,
    pub constants: &'static [Constant],
    pub fields: &'static [Field],
}

const fn one(name: &'static str, base: Base) -> Field {
    Field { name, base, shape: Shape::Single }
}

const fn seq(name: &'static str, base: Base) -> Field {
    Field { name, base, shape: Shape::Sequence }
}

pub static TIME: RosType = RosType {
    package: "builtin_interfaces",
    name: "Time",
    constants: &[],
    fields: &[one("sec", Base::Int32), one("nanosec", Base::Uint32)],
};

pub static HEADER: RosType = RosType {
    package: "std_msgs",
    name: "Header",
    constants: &[],
    fields: &[one("stamp", Base::Nested(&TIME)), one("frame_id", Base::String)],
};

const fn uint8_constant(name: &'static str, value: &'static str) -> Constant {
    Constant { ros_type: "uint8", name, value }
}

pub static POINT_FIELD: RosType = RosType {
    package: "sensor_msgs",
    name: "PointField",
    constants: &[
        uint8_constant("INT8", "1"),
        uint8_constant("UINT8", "2"),
        uint8_constant("INT16", "3"),
        uint8_constant("UINT16", "4"),
        uint8_constant("INT32", "5"),
        uint8_constant("UINT32", "6"),
        uint8_constant("FLOAT32", "7"),
        uint8_constant("FLOAT64", "8"),
    ],
    fields: &[one("name", Base::String), one("offset", Base::Uint32), one("datatype", Base::Uint8), one("count", Base::Uint32)],
};

pub static POINT_CLOUD2: RosType = RosType {
    package: "sensor_msgs",
    name: "PointCloud2",
    constants: &[],
    fields: &[
        one("header", Base::Nested(&HEADER)),
        one("height", Base::Uint32),
        one("width", Base::Uint32),
        seq("fields", Base::Nested(&POINT_FIELD)),
        one("is_bigendian", Base::Bool),
        one("point_step", Base::Uint32),
        one("row_step", Base::Uint32),
        seq("data", Base::Uint8),
        one("is_dense", Base::Bool),
    ],
};

const XYZ: &[Field] = &[one("x", Base::Float64), one("y", Base::Float64), one("z", Base::Float64)];

pub static POINT: RosType = RosType { package: "geometry_msgs", name: "Point", constants: &[], fields: XYZ };
pub static VECTOR3: RosType = RosType { package: "geometry_msgs", name: "Vector3", constants: &[], fields: XYZ };

pub static QUATERNION: RosType = RosType {
    package: "geometry_msgs",
    name: "Quaternion",
    constants: &[],
    fields: &[one("x", Base::Float64), one("y", Base::Float64), one("z", Base::Float64), one("w", Base::Float64)],
};

pub static POSE: RosType = RosType {
    package: "geometry_msgs",
    name: "Pose",
    constants: &[],
    fields: &[one("position", Base::Nested(&POINT)), one("orientation", Base::Nested(&QUATERNION))],
};

pub static POSE_STAMPED: RosType = RosType {
    package: "geometry_msgs",
    name: "PoseStamped",
    constants: &[],
    fields: &[one("header", Base::Nested(&HEADER)), one("pose", Base::Nested(&POSE))],
};

pub static TWIST: RosType = RosType {
    package: "geometry_msgs",
    name: "Twist",
    constants: &[],
    fields: &[one("linear", Base::Nested(&VECTOR3)), one("angular", Base::Nested(&VECTOR3))],
};

pub static TWIST_STAMPED: RosType = RosType {
    package: "geometry_msgs",
    name: "TwistStamped",
    constants: &[],
    fields: &[one("header", Base::Nested(&HEADER)), one("twist", Base::Nested(&TWIST))],
};

pub static MULTI_ARRAY_DIMENSION: RosType = RosType {
    package: "std_msgs",
    name: "MultiArrayDimension",
    constants: &[],
    fields: &[one("label", Base::String), one("size", Base::Uint32), one("stride", Base::Uint32)],
};

pub static MULTI_ARRAY_LAYOUT: RosType = RosType {
    package: "std_msgs",
    name: "MultiArrayLayout",
    constants: &[],
    fields: &[seq("dim", Base::Nested(&MULTI_ARRAY_DIMENSION)), one("data_offset", Base::Uint32)],
};

pub static FLOAT64_MULTI_ARRAY: RosType = RosType {
    package: "std_msgs",
    name: "Float64MultiArray",
    constants: &[],
    fields: &[one("layout", Base::Nested(&MULTI_ARRAY_LAYOUT)), seq("data", Base::Float64)],
};

/// The types messages are published as (the others are only nested in them).
pub static PUBLISHED: [&RosType; 4] = [&POINT_CLOUD2, &POSE_STAMPED, &TWIST_STAMPED, &FLOAT64_MULTI_ARRAY];

impl Base {
    fn msg_name(&self) -> String {
        match self {
            Base::Bool => "bool".into(),
            Base::Uint8 => "uint8".into(),
            Base::Int32 => "int32".into(),
            Base::Uint32 => "uint32".into(),
            Base::Float64 => "float64".into(),
            Base::String => "string".into(),
            Base::Nested(t) => format!("{}/{}", t.package, t.name),
        }
    }

    /// type_description_interfaces/FieldType ids.
    fn type_id(&self) -> u32 {
        match self {
            Base::Nested(_) => 1,
            Base::Uint8 => 3,
            Base::Int32 => 6,
            Base::Uint32 => 7,
            Base::Float64 => 11,
            Base::Bool => 15,
            Base::String => 17,
        }
    }
}

impl RosType {
    /// `pkg/msg/Name`, as rosbag2 names schemas and as type hashes name types.
    pub fn full_name(&self) -> String {
        format!("{}/msg/{}", self.package, self.name)
    }

    /// `pkg::msg::dds_::Name_`, as rmw_zenoh names types in key expressions.
    pub fn dds_name(&self) -> String {
        format!("{}::msg::dds_::{}_", self.package, self.name)
    }

    /// The `.msg` text: constants, then fields.
    pub fn msg_text(&self) -> String {
        let constants = self.constants.iter().map(|c| format!("{} {}={}", c.ros_type, c.name, c.value));
        let fields = self.fields.iter().map(|f| {
            let suffix = if f.shape == Shape::Sequence { "[]" } else { "" };
            format!("{}{suffix} {}", f.base.msg_name(), f.name)
        });
        constants.chain(fields).collect::<Vec<_>>().join("\n")
    }

    /// Every type this one refers to, directly or not, each once, depth first.
    pub fn dependencies(&self) -> Vec<&'static RosType> {
        fn walk(t: &RosType, out: &mut Vec<&'static RosType>) {
            for f in t.fields {
                if let Base::Nested(n) = f.base
                    && !out.iter().any(|d| std::ptr::eq(*d, n))
                {
                    out.push(n);
                    walk(n, out);
                }
            }
        }
        let mut out = Vec::new();
        walk(self, &mut out);
        out
    }

    /// The `ros2msg` schema: this type's text, then each dependency's after a line of 80
    /// `=` and `MSG: pkg/Name`, as rosbag2 writes it.
    pub fn schema_text(&self) -> String {
        let mut text = self.msg_text();
        for dep in self.dependencies() {
            text.push_str(&format!("\n{}\nMSG: {}/{}\n{}", "=".repeat(80), dep.package, dep.name, dep.msg_text()));
        }
        text
    }

    fn type_description_json(&self) -> String {
        let fields: Vec<String> = self
            .fields
            .iter()
            .map(|f| {
                let id = f.base.type_id() + if f.shape == Shape::Sequence { 144 } else { 0 };
                let nested = match f.base {
                    Base::Nested(t) => t.full_name(),
                    _ => String::new(),
                };
                format!(
                    r#"{{"name": "{}", "type": {{"type_id": {id}, "capacity": 0, "string_capacity": 0, "nested_type_name": "{nested}"}}}}"#,
                    f.name
                )
            })
            .collect();
        format!(r#"{{"type_name": "{}", "fields": [{}]}}"#, self.full_name(), fields.join(", "))
    }

    /// The RIHS01 hash (REP-2011): SHA-256 of the canonical JSON of the type description
    /// and of every type it refers to (sorted by name), as `RIHS01_<64 hex>`.
    pub fn type_hash(&self) -> String {
        let mut referenced = self.dependencies();
        referenced.sort_by_key(|t| t.full_name());
        let referenced: Vec<String> = referenced.iter().map(|t| t.type_description_json()).collect();
        let json = format!(
            r#"{{"type_description": {}, "referenced_type_descriptions": [{}]}}"#,
            self.type_description_json(),
            referenced.join(", ")
        );
        format!("RIHS01_{}", hex::encode(Sha256::digest(json.as_bytes())))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// rmw_zenoh's design document gives std_msgs/String's hash; the canonical JSON of a
    /// one-field type must reproduce it.
    #[test]
    fn the_hash_of_std_msgs_string_is_the_one_rmw_zenoh_documents() {
        static STRING: RosType = RosType { package: "std_msgs", name: "String", constants: &[], fields: &[one("data", Base::String)] };
        assert_eq!(STRING.type_hash(), "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18");
    }

    /// The hashes ROS 2 Jazzy's tools print for the published types.
    #[test]
    fn the_published_types_hash_as_in_ros_2_jazzy() {
        let expected = [
            (&POINT_CLOUD2, "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"),
            (&POSE_STAMPED, "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
            (&TWIST_STAMPED, "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"),
            (&FLOAT64_MULTI_ARRAY, "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"),
            (&HEADER, "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"),
        ];
        for (t, hash) in expected {
            assert_eq!(t.type_hash(), hash, "{}", t.full_name());
        }
    }

    #[test]
    fn a_schema_lists_each_dependency_once_after_its_own_text() {
        let text = POINT_CLOUD2.schema_text();
        assert!(text.starts_with("std_msgs/Header header\nuint32 height\n"), "{text}");
        for dep in ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time", "MSG: sensor_msgs/PointField"] {
            assert_eq!(text.matches(dep).count(), 1, "{dep} in {text}");
        }
        assert!(text.contains("uint8 FLOAT32=7\n"), "{text}");
        assert_eq!(POSE_STAMPED.dependencies().len(), 5);
        assert_eq!(POINT_CLOUD2.dds_name(), "sensor_msgs::msg::dds_::PointCloud2_");
    }
}
