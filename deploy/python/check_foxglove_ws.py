"""A Foxglove WebSocket client that checks `shapeservo foxglove`.

    check_foxglove_ws.py URL TOPIC...

Connects with the `websockets` package offering the subprotocol `foxglove.sdk.v1`, reads
the server info, subscribes to every channel as it is advertised, and decodes each
Message Data frame (opcode 1, subscription id, timestamp, payload): JSON payloads are
validated against their channel's JSON Schema and, for Foxglove's types, against
Foxglove's own definition (as `check_recording.py` does); `x-postcard` payloads are
counted. It also sends a request that is not JSON and expects an error status back.
Once every TOPIC has a message that decodes (or after 60 s) it unsubscribes from
everything, reads until the server falls quiet, closes, and prints one JSON report.
Exits 1 when a check fails.
"""

import json
import os
import struct
import sys
import time

import jsonschema
from websockets.sync.client import connect

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from check_recording import check_message, check_point_cloud, foxglove_descriptor  # noqa: E402


def main(url, topics):
    failures, statuses, channels, subscriptions = [], [], {}, {}
    deadline = time.monotonic() + 60
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        info = json.loads(ws.recv(timeout=10))
        if info.get("op") != "serverInfo":
            failures.append(f"the first message is {info.get('op')!r}, not serverInfo")
        ws.send("this is not JSON")
        while time.monotonic() < deadline:
            done = all(channels.get(subscriptions.get(t), {}).get("decoded", 0) > 0 for t in topics)
            if done and statuses:
                break
            try:
                message = ws.recv(timeout=1)
            except TimeoutError:
                continue
            if isinstance(message, str):
                request = json.loads(message)
                if request["op"] == "advertise":
                    for c in request["channels"]:
                        entry = {**c, "messages": 0, "decoded": 0, "validator": None}
                        if c["schemaEncoding"] == "jsonschema":
                            schema = json.loads(c["schema"])
                            cls = jsonschema.validators.validator_for(schema)
                            cls.check_schema(schema)
                            entry["validator"] = cls(schema)
                        channels[c["id"]] = entry
                        subscriptions[c["topic"]] = c["id"]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in request["channels"]]}))
                elif request["op"] == "status":
                    statuses.append(request)
                continue
            opcode, subscription, _stamp = struct.unpack_from("<BIQ", message)
            payload = message[13:]
            if opcode != 1 or subscription not in channels:
                failures.append(f"a frame of opcode {opcode} on subscription {subscription}")
                continue
            channel = channels[subscription]
            channel["messages"] += 1
            errors = []
            if channel["encoding"] == "json":
                value = json.loads(payload)
                errors += [e.message for e in channel["validator"].iter_errors(value)]
                if channel["schemaName"].startswith("foxglove."):
                    check_message(foxglove_descriptor(channel["schemaName"]), value, channel["schemaName"], errors)
                    if channel["schemaName"] == "foxglove.PointCloud" and not errors:
                        check_point_cloud(value, errors)
            elif channel["encoding"] != "x-postcard" or not payload:
                errors.append(f"encoding {channel['encoding']!r} with {len(payload)} bytes")
            if errors:
                failures.append({"topic": channel["topic"], "errors": errors[:5]})
            else:
                channel["decoded"] += 1
        # Unsubscribe, then read what is still in flight until the server falls quiet, so
        # that the closing handshake is not stuck behind data frames.
        ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": sorted(channels)}))
        after = 0
        try:
            while True:
                ws.recv(timeout=0.5)
                after += 1
        except TimeoutError:
            pass
    for t in topics:
        if channels.get(subscriptions.get(t), {}).get("decoded", 0) == 0:
            failures.append(f"no message decoded on {t}")
    if not any(s["level"] == 2 for s in statuses):
        failures.append("a request that is not JSON got no error status")
    report = {
        "subprotocol": ws.subprotocol,
        "server": info.get("name"),
        "channels": sorted(
            ({k: c[k] for k in ("topic", "encoding", "schemaName", "schemaEncoding", "messages", "decoded")} for c in channels.values()),
            key=lambda c: c["topic"],
        ),
        "statuses": statuses,
        "failures": failures[:20],
    }
    print(json.dumps(report))
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2:]))
