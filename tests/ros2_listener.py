"""A ROS 2 listener built only from independent parts (eclipse-zenoh for the rmw_zenoh wire,
rosbags for the CDR of ROS 2 Jazzy types): what `ros2 topic echo` would see of the pipeline's
`ros2` stage. Prints one JSON object: the publisher tokens seen, and per topic the decoded
messages' summary and whether every sample carried a 33-byte attachment.

    python3 ros2_listener.py tcp/127.0.0.1:7447 [--count N]
"""

import json
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
TOPICS = {
    "anticipate/skeletons": "visualization_msgs/msg/MarkerArray",
    "anticipate/zones": "visualization_msgs/msg/MarkerArray",
    "anticipate/safety/state": "std_msgs/msg/String",
    "anticipate/safety/speed_scale": "std_msgs/msg/Float64",
}


def dds(t):
    pkg, kind, name = t.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def main():
    args = sys.argv[1:]
    count = 20
    if "--count" in args:
        i = args.index("--count")
        count = int(args[i + 1])
        del args[i:i + 2]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args[0]]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    seen = {t: [] for t in TOPICS}
    lock = threading.Lock()

    def handler(topic, ty):
        def on(sample):
            a = sample.attachment
            msg = TS.deserialize_cdr(bytes(sample.payload), ty)
            if ty.endswith("MarkerArray"):
                summary = sorted({m.ns for m in msg.markers}), [len(m.points) for m in msg.markers], \
                    sorted({m.header.frame_id for m in msg.markers})
            else:
                summary = msg.data
            with lock:
                seen[topic].append({"attachment": 0 if a is None else len(bytes(a)), "summary": summary})
        return on

    with zenoh.open(conf) as session:
        subs = []
        for topic, ty in TOPICS.items():
            key = f"0/{topic}/{dds(ty)}/{TS.hash_rihs01(ty)}"
            subs.append(session.declare_subscriber(key, handler(topic, ty)))
        start = time.monotonic()
        while time.monotonic() - start < 60:
            with lock:
                if all(len(v) >= count for v in seen.values()):
                    break
            time.sleep(0.1)
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        with lock:
            print(json.dumps({"tokens": tokens, "seen": {t: v[:count] for t, v in seen.items()}}))


if __name__ == "__main__":
    main()
