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
    let mut schema = match kind {
        MessageKind::Observation => schema_of::<Observation>(),
        MessageKind::RobotState => schema_of::<RobotState>(),
        MessageKind::VelocityCommand => schema_of::<VelocityCommand>(),
        MessageKind::Prediction => schema_of::<Prediction>(),
        MessageKind::Target => schema_of::<Target>(),
        MessageKind::PlannerStatus => schema_of::<PlannerStatus>(),
        MessageKind::EmergencyStop => schema_of::<EmergencyStop>(),
        MessageKind::WorldState => schema_of::<WorldState>(),
        MessageKind::ModelPackage => schema_of::<ModelPackage>(),
        MessageKind::ModelRequest => schema_of::<ModelRequest>(),
        MessageKind::ModelReply => schema_of::<ModelReply>(),
        MessageKind::ActiveModel => schema_of::<ActiveModel>(),
        MessageKind::SimOccluder => schema_of::<SimOccluder>(),
    };
    summarise_blob_schemas(&mut schema);
    if let Value::Object(map) = &mut schema {
        map.insert("title".into(), Value::String(format!("shapeservo.{}", kind.name())));
    }
    schema
}

fn schema_of<T: JsonSchema>() -> Value {
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    generator.into_root_schema_for::<T>().to_value()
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
