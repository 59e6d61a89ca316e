"""The independent side of the ROS 2 tests: rosbags (PyPI) computes RIHS01 type hashes and
encodes/decodes CDR of ROS 2 Jazzy types, so the Rust codec is checked against code it shares
nothing with.

    python3 rosbags_check.py hashes             -> {"std_msgs/msg/String": "RIHS01_…", …}
    python3 rosbags_check.py encode < spec.json -> hex CDR of a MarkerArray
    python3 rosbags_check.py decode < cdr.hex   -> JSON of a MarkerArray
    python3 rosbags_check.py encode_zed < spec.json -> hex CDR of a zed_msgs/ObjectsStamped
    python3 rosbags_check.py decode_zed < cdr.hex   -> JSON of one

zed_msgs is not in rosbags' stores: its definitions (zed_msgs/*.msg beside this file) are
registered from text.
"""

import glob
import json
import os
import sys

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
_ZED = {}
for _p in sorted(glob.glob(os.path.join(os.path.dirname(os.path.abspath(__file__)), "zed_msgs", "*.msg"))):
    _ZED.update(get_types_from_msg(open(_p).read(), "zed_msgs/msg/" + os.path.basename(_p)[:-4]))
TS.register(_ZED)
T = TS.types
ZED = "zed_msgs/msg/ObjectsStamped"
NAMES = ["std_msgs/msg/String", "std_msgs/msg/Float64", "visualization_msgs/msg/MarkerArray", ZED]


def zed_objects(spec):
    """spec: {"stamp_s", "frame_id", "objects": [{"label_id", "confidence", "tracking_state",
    "body_format", "keypoints": [[x, y, z] | null, ...]}]} (null: NaN, the SDK's "not placed")."""
    f32 = lambda v: np.array(v, dtype=np.float32)
    kp3 = lambda p: T["zed_msgs/msg/Keypoint3D"](kp=f32(p))
    objs = []
    for o in spec["objects"]:
        pts = [p if p is not None else [float("nan")] * 3 for p in o["keypoints"]]
        pts += [[float("nan")] * 3] * (70 - len(pts))
        objs.append(T["zed_msgs/msg/Object"](
            label="Person", label_id=o["label_id"], sublabel="", confidence=o["confidence"],
            position=f32([0, 0, 0]), position_covariance=f32([0] * 6), velocity=f32([0, 0, 0]),
            tracking_available=True, tracking_state=o["tracking_state"], action_state=0,
            bounding_box_2d=T["zed_msgs/msg/BoundingBox2Di"](
                corners=[T["zed_msgs/msg/Keypoint2Di"](kp=np.array([1, 2], dtype=np.uint32))] * 4),
            bounding_box_3d=T["zed_msgs/msg/BoundingBox3D"](corners=[kp3([0.5, 0.5, 0.5])] * 8),
            dimensions_3d=f32([0.5, 0.4, 1.7]), skeleton_available=True, body_format=o["body_format"],
            head_bounding_box_2d=T["zed_msgs/msg/BoundingBox2Df"](
                corners=[T["zed_msgs/msg/Keypoint2Df"](kp=f32([3, 4]))] * 4),
            head_bounding_box_3d=T["zed_msgs/msg/BoundingBox3D"](corners=[kp3([0.1, 0.2, 0.3])] * 8),
            head_position=f32([0, 0, 1.6]),
            skeleton_2d=T["zed_msgs/msg/Skeleton2D"](keypoints=[T["zed_msgs/msg/Keypoint2Df"](kp=f32([5, 6]))] * 70),
            skeleton_3d=T["zed_msgs/msg/Skeleton3D"](keypoints=[kp3(p) for p in pts])))
    t = spec["stamp_s"]
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t - int(t)) * 1e9))),
        frame_id=spec["frame_id"])
    return T[ZED](header=header, objects=objs)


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
        print(json.dumps({n: TS.hash_rihs01(n) for n in NAMES}))
    elif cmd == "msgdefs":
        print(json.dumps({n: TS.generate_msgdef(n, ros_version=2)[0] for n in NAMES}))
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
    elif cmd == "encode_zed":
        print(bytes(TS.serialize_cdr(zed_objects(json.load(sys.stdin)), ZED)).hex())
    elif cmd == "decode_zed":
        msg = TS.deserialize_cdr(bytes.fromhex(sys.stdin.read().strip()), ZED)
        nan = lambda v: None if v != v else float(v)
        print(json.dumps({
            "frame_id": msg.header.frame_id,
            "objects": [{"label_id": int(o.label_id), "confidence": float(o.confidence),
                         "tracking_state": int(o.tracking_state), "body_format": int(o.body_format),
                         "keypoints": [[nan(v) for v in k.kp] for k in o.skeleton_3d.keypoints]}
                        for o in msg.objects]}))
    else:
        sys.exit(f"unknown command {cmd}")


if __name__ == "__main__":
    main()
