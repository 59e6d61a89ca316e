"""What a robot controller would subscribe to, from Python: intents, zones and the safety state.

    pip install eclipse-zenoh==1.10.*
    python3 examples/robot.py tcp/127.0.0.1:7447 [site] [--count N]

With --count N it exits after N intents (the integration test runs it that way).

Intent and occupancy are plain JSON (docs/messages.md); clients/python/anticipate_msgs.py checks
their schema and version.
"""

import json
import sys
import time

import zenoh

sys.path.insert(0, __file__.rsplit("/examples/", 1)[0] + "/clients/python")
from anticipate_msgs import DecodeError, decode_json  # noqa: E402


def main():
    args = sys.argv[1:]
    count = None
    if "--count" in args:
        i = args.index("--count")
        count = int(args[i + 1])
        del args[i : i + 2]
    endpoint = args[0] if len(args) > 0 else "tcp/127.0.0.1:7447"
    site = args[1] if len(args) > 1 else "lab"
    seen = [0]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")

    def on_intent(sample):
        try:
            m = decode_json(bytes(sample.payload))
        except (DecodeError, ValueError) as e:
            print(f"intent not understood: {e}", file=sys.stderr)
            return
        seen[0] += 1
        top = m.get("top")
        if m.get("stale_input_age_s") is not None:
            print(f"{m['sensor']}/{m['body']}: intent stale ({m['stale_input_age_s']:.2f} s without a forecast), do not rely on it")
        elif top is None:
            print(f"{m['sensor']}/{m['body']}: no targets declared")
        elif m.get("confident_since_s") is not None:
            print(f"{m['sensor']}/{m['body']}: reaching for {top['id']} (p {top['probability']:.2f}), prepare hand-over there")
        else:
            print(f"{m['sensor']}/{m['body']}: maybe {top['id']} (p {top['probability']:.2f}), keep watching")
        sys.stdout.flush()

    def on_zones(sample):
        try:
            m = decode_json(bytes(sample.payload))
        except (DecodeError, ValueError) as e:
            print(f"occupancy not understood: {e}", file=sys.stderr)
            return
        for z in m["zones"]:
            if z["probability"] > 0.5:
                when = "the horizon" if z["earliest_entry_s"] is None else f"{z['earliest_entry_s']:.2f} s"
                print(f"{m['sensor']}/{m['body']}: zone {z['id']} likely entered (p {z['probability']:.2f}) in {when}")

    last_state = [None]

    def on_safety(sample):
        try:
            m = decode_json(bytes(sample.payload))
        except (DecodeError, ValueError) as e:
            print(f"safety not understood: {e}", file=sys.stderr)
            return
        # Act on every message; print when the decision changes.
        if m["state"] != last_state[0]:
            print(f"safety: {m['state']}, speed scale {m['speed_scale']:.2f} ({m['reason']})")
            sys.stdout.flush()
            last_state[0] = m["state"]

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"anticipate/{site}/safety", on_safety)
        session.declare_subscriber(f"anticipate/{site}/*/*/intent", on_intent)
        session.declare_subscriber(f"anticipate/{site}/*/*/occupancy", on_zones)
        while count is None or seen[0] < count:
            time.sleep(0.05)


if __name__ == "__main__":
    main()
