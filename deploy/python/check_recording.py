"""Reads a `shapeservo record` file with independent readers and checks every channel.

- The file is read with the `mcap` package (not the Rust crate the recorder uses).
- Every channel must have a non-empty schema.
- `jsonschema` channels: the schema must be a valid JSON Schema (its own metaschema), and
  every message must parse as JSON and validate against it.
- Channels of Foxglove's standard types (`foxglove.*`): every message must also match
  Foxglove's published definition of that type, taken from the `foxglove-schemas-protobuf`
  package: every field present, no other field, each of the type the definition gives
  (time and duration as {sec, nsec}, bytes as base64, enums as one of their values).
- `x-postcard` channels (the wire bytes) must name their Zenoh key in the channel metadata.

Prints one JSON object: per channel its topic, schema name, encodings and counts, and a
list of failures. Exits 1 when any message fails, 2 when the file cannot be read.

Usage: python check_recording.py FILE.mcap
"""

import base64
import importlib
import json
import sys

import jsonschema
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader

TIME_TYPES = {"google.protobuf.Timestamp", "google.protobuf.Duration"}
INTEGER_TYPES = {
    FieldDescriptor.TYPE_INT32,
    FieldDescriptor.TYPE_INT64,
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_FIXED32,
    FieldDescriptor.TYPE_FIXED64,
    FieldDescriptor.TYPE_SFIXED32,
    FieldDescriptor.TYPE_SFIXED64,
    FieldDescriptor.TYPE_SINT32,
    FieldDescriptor.TYPE_SINT64,
}
UNSIGNED_TYPES = {
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_FIXED32,
    FieldDescriptor.TYPE_FIXED64,
}


def foxglove_descriptor(schema_name):
    """The protobuf descriptor Foxglove publishes for `foxglove.<Name>`."""
    name = schema_name.removeprefix("foxglove.")
    module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    return getattr(module, name).DESCRIPTOR


def is_integer(value):
    return isinstance(value, int) and not isinstance(value, bool)


def check_value(field, value, path, errors):
    if field.type == FieldDescriptor.TYPE_MESSAGE:
        if field.message_type.full_name in TIME_TYPES:
            ok = (
                isinstance(value, dict)
                and set(value) == {"sec", "nsec"}
                and is_integer(value["sec"])
                and is_integer(value["nsec"])
                and 0 <= value["nsec"] < 1_000_000_000
            )
            if not ok:
                errors.append(f"{path}: not a {{sec, nsec}} time: {value!r}")
        else:
            check_message(field.message_type, value, path, errors)
    elif field.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)):
            errors.append(f"{path}: not a number: {value!r}")
    elif field.type in INTEGER_TYPES:
        if not is_integer(value) or (field.type in UNSIGNED_TYPES and value < 0):
            errors.append(f"{path}: not an integer of its type: {value!r}")
    elif field.type == FieldDescriptor.TYPE_BOOL:
        if not isinstance(value, bool):
            errors.append(f"{path}: not a boolean: {value!r}")
    elif field.type == FieldDescriptor.TYPE_STRING:
        if not isinstance(value, str):
            errors.append(f"{path}: not a string: {value!r}")
    elif field.type == FieldDescriptor.TYPE_BYTES:
        try:
            base64.b64decode(value, validate=True)
        except (TypeError, ValueError):
            errors.append(f"{path}: not base64")
    elif field.type == FieldDescriptor.TYPE_ENUM:
        values = {v.number for v in field.enum_type.values}
        if not is_integer(value) or value not in values:
            errors.append(f"{path}: not one of {sorted(values)}: {value!r}")
    else:
        errors.append(f"{path}: field type {field.type} is not checked here")


def check_message(descriptor, value, path, errors):
    if not isinstance(value, dict):
        errors.append(f"{path}: not an object")
        return
    names = {f.name for f in descriptor.fields}
    for extra in sorted(set(value) - names):
        errors.append(f"{path}.{extra}: not a field of {descriptor.full_name}")
    for field in descriptor.fields:
        if field.name not in value:
            errors.append(f"{path}.{field.name}: missing ({descriptor.full_name})")
            continue
        item = value[field.name]
        if field.is_repeated:
            if not isinstance(item, list):
                errors.append(f"{path}.{field.name}: not a list")
                continue
            for i, element in enumerate(item):
                check_value(field, element, f"{path}.{field.name}[{i}]", errors)
        else:
            check_value(field, item, f"{path}.{field.name}", errors)


def check_point_cloud(message, errors):
    """The packed data must hold whole points, and every field must fit in a point."""
    stride = message["point_stride"]
    data = base64.b64decode(message["data"])
    if stride <= 0 or len(data) % stride:
        errors.append(f"data: {len(data)} bytes is not whole points of {stride}")
    sizes = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}
    for f in message["fields"]:
        if f["offset"] + sizes.get(f["type"], 0) > stride:
            errors.append(f"fields: {f['name']} ends past the point stride")


def main(path):
    channels = {}
    failures = []
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages():
            entry = channels.setdefault(
                channel.id,
                {
                    "topic": channel.topic,
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "messages": 0,
                    "decoded": 0,
                    "_validator": None,
                },
            )
            entry["messages"] += 1
            errors = []
            if schema is None or not schema.data:
                errors.append("the channel has no schema")
            elif schema.encoding == "jsonschema":
                if entry["_validator"] is None:
                    document = json.loads(schema.data)
                    cls = jsonschema.validators.validator_for(document)
                    cls.check_schema(document)
                    entry["_validator"] = cls(document)
                value = json.loads(message.data)
                errors += [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in entry["_validator"].iter_errors(value)]
                if schema.name.startswith("foxglove."):
                    check_message(foxglove_descriptor(schema.name), value, schema.name, errors)
                    if schema.name == "foxglove.PointCloud" and not errors:
                        check_point_cloud(value, errors)
            elif channel.message_encoding == "x-postcard":
                if not channel.metadata.get("shapeservo.key"):
                    errors.append("a wire channel without its key")
            else:
                errors.append(f"schema encoding {schema.encoding!r} is not checked here")
            if errors:
                failures.append({"topic": channel.topic, "sequence": message.sequence, "errors": errors[:5]})
            else:
                entry["decoded"] += 1
    for entry in channels.values():
        del entry["_validator"]
    report = {
        "channels": sorted(channels.values(), key=lambda c: c["topic"]),
        "messages": sum(c["messages"] for c in channels.values()),
        "decoded": sum(c["decoded"] for c in channels.values()),
        "failures": failures[:20],
    }
    print(json.dumps(report, indent=1))
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    try:
        sys.exit(main(sys.argv[1]))
    except (OSError, ValueError) as error:
        print(f"cannot read {sys.argv[1]}: {error}", file=sys.stderr)
        sys.exit(2)
