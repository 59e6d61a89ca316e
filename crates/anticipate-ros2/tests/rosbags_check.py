"""The independent side of the ROS 2 tests: rosbags (PyPI) computes RIHS01 type hashes and
encodes/decodes CDR of ROS 2 Jazzy types, so the Rust codec is checked against code it shares
nothing with.

    python3 rosbags_check.py hashes             -> {"std_msgs/msg/String": "RIHS01_…", …}
    python3 rosbags_check.py encode < spec.json -> hex CDR of a MarkerArray
    python3 rosbags_check.py decode < cdr.hex   -> JSON of a MarkerArray
"""

import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


def marker(m):
    t = m["stamp_s"]
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t - int(t)) * 1e9))),
        frame_id=m["frame_id"],
    )
    return T["visualization_msgs/msg/Marker"](
        header=header,
        ns=m["ns"],
        id=m["id"],
        type=m["type"],
        action=m["action"],
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=m["position"][0], y=m["position"][1], z=m["position"][2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        scale=T["geometry_msgs/msg/Vector3"](x=0.05, y=0.05, z=0.05),
        color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=0.5, b=0.25, a=1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=250_000_000),
        frame_locked=False,
        points=[T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]) for p in m.get("points", [])],
        colors=[],
        texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
            format="",
            data=np.array([], dtype=np.uint8),
        ),
        uv_coordinates=[],
        text=m.get("text", ""),
        mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.array([], dtype=np.uint8)),
        mesh_use_embedded_materials=False,
    )


def main():
    cmd = sys.argv[1]
    if cmd == "hashes":
        names = ["std_msgs/msg/String", "std_msgs/msg/Float64", "visualization_msgs/msg/MarkerArray"]
        print(json.dumps({n: TS.hash_rihs01(n) for n in names}))
    elif cmd == "msgdefs":
        names = ["std_msgs/msg/String", "std_msgs/msg/Float64", "visualization_msgs/msg/MarkerArray"]
        print(json.dumps({n: TS.generate_msgdef(n, ros_version=2)[0] for n in names}))
    elif cmd == "encode":
        spec = json.load(sys.stdin)
        msg = T["visualization_msgs/msg/MarkerArray"](markers=[marker(m) for m in spec])
        print(bytes(TS.serialize_cdr(msg, "visualization_msgs/msg/MarkerArray")).hex())
    elif cmd == "decode":
        raw = bytes.fromhex(sys.stdin.read().strip())
        msg = TS.deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray")
        out = []
        for m in msg.markers:
            p = m.pose.position
            out.append({
                "id": m.id, "ns": m.ns, "type": m.type, "action": m.action, "frame_id": m.header.frame_id,
                "stamp_s": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                "position": [p.x, p.y, p.z], "points": [[q.x, q.y, q.z] for q in m.points],
                "color": [m.color.r, m.color.g, m.color.b, m.color.a], "text": m.text,
            })
        print(json.dumps(out))
    else:
        sys.exit(f"unknown command {cmd}")


if __name__ == "__main__":
    main()
