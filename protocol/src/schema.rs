//! JSON Schemas of the messages as [`decode_to_json`](crate::decode_to_json) writes them,
//! for viewers (Foxglove's field browser and plots) and for checking recordings.
//!
//! The schemas are derived from the message types, so a field added to a message appears
//! in its schema. Every subschema is inlined (no `$ref`), because some viewers do not
//! follow references; the byte blobs that `decode_to_json` summarises (`package`,
//! `snapshot`) are described as the `{ "bytes": n }` object it writes.

use schemars::JsonSchema;
use serde_json::Value;

use crate::header::MessageKind;
use crate::messages::*;

/// The JSON Schema (draft 2020-12) of messages of `kind`, in their JSON form.
pub fn json_schema(kind: MessageKind) -> Value {
    let title = format!("shapeservo.{}", kind.name());
    let mut schema = match kind {
        MessageKind::Observation => titled_schema::<Observation>(&title),
        MessageKind::RobotState => titled_schema::<RobotState>(&title),
        MessageKind::VelocityCommand => titled_schema::<VelocityCommand>(&title),
        MessageKind::Prediction => titled_schema::<Prediction>(&title),
        MessageKind::Target => titled_schema::<Target>(&title),
        MessageKind::PlannerStatus => titled_schema::<PlannerStatus>(&title),
        MessageKind::EmergencyStop => titled_schema::<EmergencyStop>(&title),
        MessageKind::WorldState => titled_schema::<WorldState>(&title),
        MessageKind::ModelPackage => titled_schema::<ModelPackage>(&title),
        MessageKind::ModelRequest => titled_schema::<ModelRequest>(&title),
        MessageKind::ModelReply => titled_schema::<ModelReply>(&title),
        MessageKind::ActiveModel => titled_schema::<ActiveModel>(&title),
        MessageKind::SimOccluder => titled_schema::<SimOccluder>(&title),
        MessageKind::MarkerReply => titled_schema::<MarkerReply>(&title),
    };
    summarise_blob_schemas(&mut schema);
    schema
}

/// The JSON Schema (draft 2020-12, every subschema inlined) of any type, titled `title`:
/// the form viewers take, for types other than the messages (Foxglove's, say).
pub fn titled_schema<T: JsonSchema>(title: &str) -> Value {
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    let mut schema = generator.into_root_schema_for::<T>().to_value();
    if let Value::Object(map) = &mut schema {
        map.insert("title".into(), Value::String(title.into()));
    }
    schema
}

/// The schema side of `codec::summarise_blobs`: `package` and `snapshot` properties become
/// the object holding their length.
fn summarise_blob_schemas(schema: &mut Value) {
    match schema {
        Value::Object(map) => {
            if let Some(Value::Object(properties)) = map.get_mut("properties") {
                for (name, property) in properties.iter_mut() {
                    if matches!(name.as_str(), "package" | "snapshot") {
                        *property = serde_json::json!({
                            "type": "object",
                            "description": "the byte blob, summarised by its length",
                            "properties": { "bytes": { "type": "integer", "minimum": 0 } },
                            "required": ["bytes"]
                        });
                    }
                }
            }
            map.values_mut().for_each(summarise_blob_schemas);
        }
        Value::Array(items) => items.iter_mut().for_each(summarise_blob_schemas),
        _ => {}
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn refs(value: &Value) -> usize {
        match value {
            Value::Object(map) => usize::from(map.contains_key("$ref")) + map.values().map(refs).sum::<usize>(),
            Value::Array(items) => items.iter().map(refs).sum(),
            _ => 0,
        }
    }

    #[test]
    fn every_kind_has_an_inlined_object_schema_naming_its_fields() {
        for kind in MessageKind::ALL {
            let schema = json_schema(kind);
            assert_eq!(schema["type"], "object", "{kind}");
            assert_eq!(schema["title"], format!("shapeservo.{}", kind.name()));
            assert_eq!(refs(&schema), 0, "{kind}: {schema}");
            assert!(schema["properties"]["header"]["properties"]["stamp_ns"].is_object(), "{kind}: {schema}");
        }
        let status = json_schema(MessageKind::PlannerStatus);
        for field in ["error_norm", "q3", "solve_time_us", "state"] {
            assert!(status["properties"][field].is_object(), "{field}");
        }
        let world = json_schema(MessageKind::WorldState);
        assert_eq!(world["properties"]["snapshot"]["required"][0], "bytes");
    }
}
