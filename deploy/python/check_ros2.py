"""Decodes shapeservo's ROS 2 output with independent ROS 2 readers.

    check_ros2.py mcap FILE.mcap
        Reads a `shapeservo record --ros2` file twice, with `rosbags` (its rosbag2 reader
        and Jazzy type store) and with `mcap-ros2-support` (which builds its decoders from
        the file's own ros2msg schemas), and checks each channel's `topic_type_hash`
        against the hash `rosbags` computes for the type.

    check_ros2.py zenoh LISTEN_ENDPOINT TARGET_TOPIC TOPIC...
        Listens with the Python `eclipse-zenoh` client as a ROS 2 node on rmw_zenoh would
        see the bridge: subscribes to domain 0's keys and to the liveliness tokens, checks
        every sample's key expression (`0/<topic>/<pkg>::msg::dds_::<Name>_/RIHS01_<hash>`,
        the hash as `rosbags` computes it) and its 33-byte attachment, and decodes the
        payload with `rosbags`. Prints {"ready": true} once subscribed, then, once every
        TOPIC has a message and a publisher token, one report. Meanwhile it publishes a
        `std_msgs/Float64MultiArray` target on TARGET_TOPIC every 20 ms (features from the
        first line of stdin, a JSON list), until stdin closes; then it prints every
        failure seen, those after the report included, as its last line.

Each decoded message is printed as plain JSON: its header stamp and frame, and its points
(x, y, z and colour), pose, twist or data. Exits 1 when a check fails.
"""

import json
import struct
import sys
import threading
import time

from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_JAZZY)
FLOAT32 = 7


def header(msg):
    return {"stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec], "frame_id": msg.header.frame_id}


def plain(type_name, msg):
    """A decoded message as JSON-able values."""
    if type_name == "sensor_msgs/msg/PointCloud2":
        fields = {f.name: (f.offset, f.datatype, f.count) for f in msg.fields}
        data = bytes(msg.data)
        points, rgb = [], []
        for i in range(msg.width * msg.height):
            at = i * msg.point_step
            points.append([struct.unpack_from("<f", data, at + fields[n][0])[0] for n in "xyz"])
            if "rgb" in fields:
                b, g, r, _ = data[at + fields["rgb"][0] : at + fields["rgb"][0] + 4]
                rgb.append([r, g, b])
        types = sorted({f[1] for f in fields.values()})
        return {**header(msg), "points": points, "rgb": rgb, "datatypes": types, "is_dense": bool(msg.is_dense)}
    if type_name == "geometry_msgs/msg/PoseStamped":
        p, q = msg.pose.position, msg.pose.orientation
        return {**header(msg), "position": [p.x, p.y, p.z], "orientation": [q.x, q.y, q.z, q.w]}
    if type_name == "geometry_msgs/msg/TwistStamped":
        lin, ang = msg.twist.linear, msg.twist.angular
        return {**header(msg), "linear": [lin.x, lin.y, lin.z], "angular": [ang.x, ang.y, ang.z]}
    if type_name == "std_msgs/msg/Float64MultiArray":
        return {"labels": [d.label for d in msg.layout.dim], "data": [float(v) for v in msg.data]}
    raise ValueError(f"no plain form for {type_name}")


def check_mcap(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader

    failures, messages = [], []
    with Reader(path) as reader:
        for connection, _, raw in reader.messages():
            msg = STORE.deserialize_cdr(raw, connection.msgtype)
            messages.append({"reader": "rosbags", "topic": connection.topic, "type": connection.msgtype, **plain(connection.msgtype, msg)})
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        hashes = {}
        for schema, channel, _, msg in reader.iter_decoded_messages():
            messages.append({"reader": "mcap_ros2", "topic": channel.topic, "type": schema.name, **plain(schema.name, msg)})
            hashes[channel.topic] = (schema.name, channel.metadata.get("topic_type_hash"))
        profile = reader.get_header().profile
    if profile != "ros2":
        failures.append(f"profile {profile!r}, not ros2")
    for topic, (type_name, recorded) in hashes.items():
        expected = STORE.hash_rihs01(type_name)
        if recorded != expected:
            failures.append(f"{topic}: topic_type_hash {recorded} is not {expected}")
    return {"messages": messages, "failures": failures}


def type_name_of(dds):
    """`sensor_msgs::msg::dds_::PointCloud2_` → `sensor_msgs/msg/PointCloud2`."""
    package, kind, dds_, name = dds.split("::")
    if dds_ != "dds_" or not name.endswith("_"):
        raise ValueError(f"{dds} is not a DDS type name")
    return f"{package}/{kind}/{name[:-1]}"


def check_zenoh(endpoint, target_topic, topics):
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    lock = threading.Lock()
    got, tokens, failures, sequences = {}, set(), [], {}

    def on_sample(sample):
        key = str(sample.key_expr)
        try:
            domain, rest = key.split("/", 1)
            topic, dds, type_hash = rest.rsplit("/", 2)
            type_name = type_name_of(dds)
            if domain != "0":
                raise ValueError(f"domain {domain}")
            if type_hash != STORE.hash_rihs01(type_name):
                raise ValueError(f"hash {type_hash} is not {STORE.hash_rihs01(type_name)}")
            attachment = sample.attachment.to_bytes() if sample.attachment is not None else b""
            if len(attachment) != 33 or attachment[16] != 16:
                raise ValueError(f"attachment of {len(attachment)} bytes")
            seq, stamp = struct.unpack_from("<qq", attachment)
            msg = STORE.deserialize_cdr(sample.payload.to_bytes(), type_name)
            with lock:
                last = sequences.get(topic, 0)
                if seq != last + 1:
                    failures.append(f"/{topic}: sequence {seq} after {last}")
                sequences[topic] = seq
                got.setdefault("/" + topic, {"topic": "/" + topic, "type": type_name, "attachment_stamp": stamp, **plain(type_name, msg)})
        except Exception as error:  # a sample that fails any check is reported, never dropped silently
            with lock:
                failures.append(f"{key}: {error!r}")

    def on_token(sample):
        with lock:
            tokens.add(str(sample.key_expr))

    subscriber = session.declare_subscriber("0/**", on_sample)
    liveliness = session.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)
    features = json.loads(sys.stdin.readline())
    target_key = "0/" + target_topic.strip("/") + "/std_msgs::msg::dds_::Float64MultiArray_/" + STORE.hash_rihs01("std_msgs/msg/Float64MultiArray")
    Msg = STORE.types["std_msgs/msg/Float64MultiArray"]
    Layout = STORE.types["std_msgs/msg/MultiArrayLayout"]
    Dim = STORE.types["std_msgs/msg/MultiArrayDimension"]
    import numpy

    target = Msg(layout=Layout(dim=[Dim(label="features", size=len(features), stride=len(features))], data_offset=0), data=numpy.array(features, dtype=numpy.float64))
    payload = bytes(STORE.serialize_cdr(target, "std_msgs/msg/Float64MultiArray"))
    publisher = session.declare_publisher(target_key)
    print(json.dumps({"ready": True}), flush=True)

    closed = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
    reported, sequence = False, 0
    while not closed.is_set():
        sequence += 1
        attachment = struct.pack("<qq", sequence, time.time_ns()) + bytes([16]) + bytes(range(16))
        publisher.put(payload, attachment=attachment)
        with lock:
            publishers = {t for t in tokens if "/MP/" in t}
            done = all(t in got for t in topics) and all(any(t.replace("/", "%") + "/" in p for p in publishers) for t in topics)
            if done and not reported:
                print(json.dumps({"messages": list(got.values()), "tokens": sorted(tokens), "failures": failures}), flush=True)
                reported = True
        closed.wait(0.02)
    subscriber.undeclare()
    liveliness.undeclare()
    session.close()
    if not reported:
        failures.append("stdin closed before every topic arrived")
    # The last line: every failure, those after the report included.
    return {"failures": failures}


def main():
    if len(sys.argv) >= 3 and sys.argv[1] == "mcap":
        report = check_mcap(sys.argv[2])
    elif len(sys.argv) >= 5 and sys.argv[1] == "zenoh":
        report = check_zenoh(sys.argv[2], sys.argv[3], sys.argv[4:])
    else:
        print(__doc__, file=sys.stderr)
        return 2
    print(json.dumps(report))
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
