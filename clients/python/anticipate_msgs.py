"""Decoders for anticipate's wire messages, standard library only.

JSON messages (skeleton, pose, intent, occupancy, health) are plain JSON objects with a
`schema` and a version `v`; the forecast is a little-endian binary layout (docs/messages.md).

    python3 anticipate_msgs.py FILE     # decode a forecast payload saved to FILE, print a summary
"""

import json
import struct
import sys

FORECAST_MAGIC = b"ANFC"
FORECAST_VERSION = 2  # and 1, the older layout (samples as f32 positions)
_HEADER = struct.Struct("<4sHHHHddQd")  # magic, version, joints, frames, samples, stamp_s, source_t_s, seq, dt_s
SUPPORTED_JSON = {
    "anticipate/skeleton": 1,
    "anticipate/pose": 1,
    "anticipate/intent": 1,
    "anticipate/occupancy": 1,
    "anticipate/health": 1,
    "anticipate/scene-targets": 1,
    "anticipate/safety": 2,
    "anticipate/scene-robot": 1,
    "anticipate/scene-zones": 1,
}


class DecodeError(ValueError):
    pass


def decode_json(payload: bytes) -> dict:
    msg = json.loads(payload)
    schema, v = msg.get("schema"), msg.get("v")
    if schema not in SUPPORTED_JSON:
        raise DecodeError(f"unknown schema {schema!r}")
    if v != SUPPORTED_JSON[schema]:
        raise DecodeError(f"{schema} version {v} is not supported (this decoder reads {SUPPORTED_JSON[schema]})")
    return msg


def decode_forecast(payload: bytes) -> dict:
    """Returns a dict; mean/variance are lists [frame][joint] of (x, y, z), samples [sample][frame][joint]."""
    if len(payload) < _HEADER.size:
        raise DecodeError(f"truncated forecast: {len(payload)} bytes")
    magic, version, joints, frames, samples, stamp_s, source_t_s, seq, dt_s = _HEADER.unpack_from(payload, 0)
    if magic != FORECAST_MAGIC:
        raise DecodeError(f"bad magic {magic!r}")
    if version not in (1, FORECAST_VERSION):
        raise DecodeError(f"forecast version {version} is not supported (this decoder reads 1 to {FORECAST_VERSION})")
    at = _HEADER.size
    strings = []
    for _ in range(4):
        (n,) = struct.unpack_from("<H", payload, at)
        at += 2
        strings.append(payload[at : at + n].decode("utf-8"))
        at += n
    n = frames * joints * 3

    def values(code, size):
        nonlocal at
        if at + size * n > len(payload):
            raise DecodeError("truncated forecast body")
        vals = struct.unpack_from(f"<{n}{code}", payload, at)
        at += size * n
        return vals

    def nest(vals):
        return [[tuple(vals[(f * joints + j) * 3 : (f * joints + j) * 3 + 3]) for j in range(joints)] for f in range(frames)]

    mean_flat = values("f", 4)
    variance = nest(values("f", 4))
    if version == 1:
        sampled = [nest(values("f", 4)) for _ in range(samples)]
    else:
        # Version 2: each sample as half-precision offsets from the mean (the sum in f32, as
        # the Rust decoder computes it).
        f32 = struct.Struct("<f")
        rounded = lambda x: f32.unpack(f32.pack(x))[0]
        sampled = [nest([rounded(m + d) for m, d in zip(mean_flat, values("e", 2))]) for _ in range(samples)]
    mean = nest(mean_flat)
    if at != len(payload):
        raise DecodeError(f"{len(payload) - at} trailing bytes")
    sensor, body, frame, method = strings
    return {
        "schema": "anticipate/forecast",
        "v": version,
        "stamp_s": stamp_s,
        "source_t_s": source_t_s,
        "seq": seq,
        "dt_s": dt_s,
        "sensor": sensor,
        "body": body,
        "frame": frame,
        "method": method,
        "mean_m": mean,
        "variance_m2": variance,
        "samples_m": sampled,
    }


if __name__ == "__main__":
    f = decode_forecast(open(sys.argv[1], "rb").read())
    print(
        json.dumps(
            {
                "body": f["body"],
                "seq": f["seq"],
                "method": f["method"],
                "frames": len(f["mean_m"]),
                "samples": len(f["samples_m"]),
                "first_r_hand_m": f["mean_m"][0][7],
                "sample_last_r_hand_m": f["samples_m"][-1][-1][7] if f["samples_m"] else None,
                "last_r_hand_var_m2": f["variance_m2"][-1][7],
            }
        )
    )
