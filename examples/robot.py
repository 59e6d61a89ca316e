"""What a robot controller would subscribe to, from Python: intents, zones and the safety state.

    pip install eclipse-zenoh==1.10.*
    python3 examples/robot.py tcp/127.0.0.1:7447[,tcp/OTHER:7447] [site] [--count N]
        [--duration SECONDS] [--deadline SECONDS]

With --count N it exits after N intents, with --duration after that many seconds (the
integration tests run it that way). Silence on the safety key for longer than the deadline
(default 0.1 s, `safety.deadline_s`) is a stop: a dead safety stage, router or link says
nothing, so nothing heard is never "go".

Intent and occupancy are plain JSON (docs/messages.md); clients/python/anticipate_msgs.py checks
their schema and version.
"""

import json
import sys
import threading
import time

import zenoh

sys.path.insert(0, __file__.rsplit("/examples/", 1)[0] + "/clients/python")
from anticipate_msgs import DecodeError, decode_json  # noqa: E402


def main():
    args = sys.argv[1:]

    def option(name, parse):
        if name not in args:
            return None
        i = args.index(name)
        value = parse(args[i + 1])
        del args[i : i + 2]
        return value

    count = option("--count", int)
    duration = option("--duration", float)
    deadline = option("--deadline", float) or 0.1
    endpoints = (args[0] if len(args) > 0 else "tcp/127.0.0.1:7447").split(",")
    site = args[1] if len(args) > 1 else "lab"
    seen = [0]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Wait for a router and retry a lost one quickly, as the pipeline's own clients do.
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    conf.insert_json5("connect/retry", "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2.0 }")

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

    # (state, decided by silence) the controller acts on, and when the last message arrived.
    acting = [None]
    last_heard = [None]
    lock = threading.Lock()  # zenoh calls back on its own threads

    def on_safety(sample):
        try:
            m = decode_json(bytes(sample.payload))
        except (DecodeError, ValueError) as e:
            print(f"safety not understood: {e}", file=sys.stderr)
            return
        with lock:
            last_heard[0] = time.monotonic()
            # Act on every message; print when the decision changes.
            if acting[0] != (m["state"], False):
                print(f"safety: {m['state']}, speed scale {m['speed_scale']:.2f} ({m['reason']})")
                sys.stdout.flush()
                acting[0] = (m["state"], False)

    def check_silence():
        with lock:
            heard = last_heard[0]
            silent = None if heard is None else time.monotonic() - heard
            if (silent is None or silent > deadline) and acting[0] != ("stop", True):
                what = "ever" if silent is None else f"{silent:.2f} s"
                print(f"safety: stop, speed scale 0.00 (no safety message for {what}: silence is stop)")
                sys.stdout.flush()
                acting[0] = ("stop", True)

    with zenoh.open(conf) as session:
        session.declare_subscriber(f"anticipate/{site}/safety", on_safety)
        session.declare_subscriber(f"anticipate/{site}/*/*/intent", on_intent)
        session.declare_subscriber(f"anticipate/{site}/*/*/occupancy", on_zones)
        start = time.monotonic()
        while count is None or seen[0] < count:
            if duration is not None and time.monotonic() - start > duration:
                break
            check_silence()
            time.sleep(deadline / 4)


if __name__ == "__main__":
    main()
