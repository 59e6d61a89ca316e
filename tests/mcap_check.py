"""Reads an anticipate MCAP file with the independent readers (PyPI `mcap` and
`mcap-ros2-support`) and prints what it found as one JSON object: messages per channel
encoding and schema, ROS 2 messages decoded from their `ros2msg` schema, and checks of their
content. Exits 1 with the reason on anything a viewer would choke on."""

import json
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    factory = DecoderFactory()
    decoders = {}
    counts = Counter()
    ros = Counter()
    markers = Counter()
    states = Counter()
    scales = []
    json_schemas = Counter()
    profile = None
    with open(path, "rb") as f:
        reader = make_reader(f)
        profile = reader.get_header().profile
        for schema, channel, message in reader.iter_messages():
            counts[channel.message_encoding] += 1
            if channel.message_encoding == "cdr":
                if schema is None or schema.encoding != "ros2msg":
                    sys.exit(f"{channel.topic}: a cdr channel without a ros2msg schema")
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for("cdr", schema)
                msg = decoders[channel.id](message.data)
                ros[schema.name] += 1
                if schema.name == "visualization_msgs/msg/MarkerArray":
                    for m in msg.markers:
                        if m.header.frame_id == "":
                            sys.exit(f"{channel.topic}: a marker without a frame")
                        markers[f"{channel.topic}:{m.ns}"] += 1
                elif schema.name == "std_msgs/msg/String":
                    states[msg.data] += 1
                elif schema.name == "std_msgs/msg/Float64":
                    if not 0.0 <= msg.data <= 1.0:
                        sys.exit(f"{channel.topic}: speed scale {msg.data} outside [0, 1]")
                    scales.append(msg.data)
            elif channel.message_encoding == "json":
                body = json.loads(message.data)
                # The schema's name says what the message says it is.
                if not schema.name.startswith(body["schema"] + "/v"):
                    sys.exit(f"{channel.topic}: schema {schema.name} but the message says {body['schema']}")
                json_schemas[schema.name] += 1
    print(
        json.dumps(
            {
                "profile": profile,
                "encodings": counts,
                "ros2": ros,
                "markers": markers,
                "states": states,
                "scales": len(scales),
                "json": json_schemas,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
