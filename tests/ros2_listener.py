"""A ROS 2 listener built only from independent parts (eclipse-zenoh for the rmw_zenoh wire,
rosbags for the CDR of ROS 2 Jazzy types): what `ros2 topic echo` would see of the pipeline's
`ros2` stage. Prints one JSON object: the publisher tokens seen, and per topic the decoded
messages' summary and whether every sample carried a 33-byte attachment; and the skeleton
markers' mean future checked against the pipeline's own forecasts (decoded with the stdlib
client, clients/python/anticipate_msgs.py).

    python3 ros2_listener.py tcp/127.0.0.1:7447 [--count N]
"""

import json
import math
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "clients", "python"))
import anticipate_msgs  # noqa: E402

import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
TOPICS = {
    "anticipate/skeletons": "visualization_msgs/msg/MarkerArray",
    "anticipate/zones": "visualization_msgs/msg/MarkerArray",
    "anticipate/safety/state": "std_msgs/msg/String",
    "anticipate/safety/speed_scale": "std_msgs/msg/Float64",
}


# The model skeleton's bones (core::safety::BONES), as joint indices.
BONES = [(0, 1), (1, 2), (2, 3), (2, 4), (3, 5), (4, 6), (5, 7), (6, 8)]


def ros_time(t):
    """builtin_interfaces/Time of a stamp, as the pipeline writes it (Time::from_s)."""
    sec = math.floor(t)
    return sec, min(round((t - sec) * 1e9), 999_999_999)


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
    # Mean skeleton at the horizon of each forecast, by its stamp as a ROS time.
    futures = {}
    check = {"checked": 0, "mismatched": 0, "unmatched": 0}

    def on_forecast(sample):
        try:
            f = anticipate_msgs.decode_forecast(bytes(sample.payload))
            last = f["mean_m"][-1]
        except Exception as e:  # a callback's exception would only be logged: count it
            print(f"forecast on {sample.key_expr}: {e!r}", file=sys.stderr, flush=True)
            with lock:
                check["mismatched"] += 1
            return
        with lock:
            futures.setdefault(ros_time(f["stamp_s"]), []).append([list(last[j]) for b in BONES for j in b])

    drawn = []

    def check_future(msg):
        # Checked at the end: a marker can overtake the forecast it was made from on its way here.
        for m in msg.markers:
            if m.ns == "forecast":
                drawn.append(((m.header.stamp.sec, m.header.stamp.nanosec), [[p.x, p.y, p.z] for p in m.points]))

    def check_all():
        by_stamp = {}
        for stamp, pts in drawn:
            by_stamp.setdefault(stamp, []).append(pts)
        # Forecasts published while our subscription was still on its way to the router never
        # reach us, but their markers may: the first 0.2 s are not checked.
        first = min(futures) if futures else None
        for stamp, drawn_here in by_stamp.items():
            want = futures.get(stamp, [])
            if first is None or stamp[0] + stamp[1] * 1e-9 < first[0] + first[1] * 1e-9 + 0.2:
                check["unmatched"] += len(drawn_here)
                continue
            for pts in drawn_here:
                if pts in want:
                    check["checked"] += 1
                elif len(want) < len(drawn_here):
                    # A forecast of this moment never reached us (our subscription was still
                    # on its way to the router): nothing to check against.
                    check["unmatched"] += 1
                else:
                    check["mismatched"] += 1

    def handler(topic, ty):
        def on(sample):
            a = sample.attachment
            msg = TS.deserialize_cdr(bytes(sample.payload), ty)
            if topic == "anticipate/skeletons":
                with lock:
                    check_future(msg)
            if ty.endswith("MarkerArray"):
                summary = sorted({m.ns for m in msg.markers}), [len(m.points) for m in msg.markers], \
                    sorted({m.header.frame_id for m in msg.markers})
            else:
                summary = msg.data
            with lock:
                seen[topic].append({"attachment": 0 if a is None else len(bytes(a)), "summary": summary})
        return on

    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber("anticipate/lab/*/*/forecast", on_forecast)]
        for topic, ty in TOPICS.items():
            key = f"0/{topic}/{dds(ty)}/{TS.hash_rihs01(ty)}"
            subs.append(session.declare_subscriber(key, handler(topic, ty)))
        start = time.monotonic()
        def checkable():
            # Markers of forecasts made after our forecast subscription surely reached the router.
            if not futures:
                return 0
            first = min(futures)
            return sum(1 for stamp, _ in drawn if stamp[0] + stamp[1] * 1e-9 >= first[0] + first[1] * 1e-9 + 0.2)

        while time.monotonic() - start < 60:
            with lock:
                if all(len(v) >= count for v in seen.values()) and checkable() >= count:
                    break
            time.sleep(0.1)
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2.0) if r.ok]
        time.sleep(0.3)  # the last forecasts drawn reach us too
        with lock:
            check_all()
            print(json.dumps({"tokens": tokens, "seen": {t: v[:count] for t, v in seen.items()}, "forecast": dict(check, forecasts=sum(len(v) for v in futures.values()))}))


if __name__ == "__main__":
    main()
