"""A stand-in for the Azure Kinect ROS 2 driver under rmw_zenoh, built only from independent
parts: rosbags (CDR of visualization_msgs/MarkerArray, ROS 2 Jazzy) and eclipse-zenoh. Like the
real driver it publishes body_tracking_data only while it sees a subscriber (an MS liveliness
token on the topic), with the 33-byte rmw_zenoh attachment.

    python3 ros2_driver.py tcp/127.0.0.1:7447 PERSON1.csv [PERSON2.csv …] [--seconds S]
    python3 ros2_driver.py --bag DIR PERSON1.csv [PERSON2.csv …]
    python3 ros2_driver.py --zed tcp/127.0.0.1:7447 PERSON1.csv [PERSON2.csv …] [--seconds S]

`--zed` plays the ZED wrapper instead: zed_msgs/ObjectsStamped (BODY_34, detection confidence
90, tracking OK) on /zed/zed_node/body_trk/skeletons, the zed_msgs types registered in rosbags
from their definitions (crates/anticipate-ros2/tests/zed_msgs).

The second form writes what the driver would publish in one pass as a rosbag2 bag in MCAP
storage (rosbags' writer), as `ros2 bag record -s mcap /body_tracking_data` would.

Each CSV is one person in the model layout (t, ROOT.x … L_HAND.z), sensor frame, at 30 fps; person
k becomes body id k + 1. Prints one line when the subscriber is seen, one at the end.
"""

import csv
import json
import os
import struct
import sys
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
TYPE = "visualization_msgs/msg/MarkerArray"
HASH = TS.hash_rihs01(TYPE)
DDS = "visualization_msgs::msg::dds_::MarkerArray_"
# Model joint → K4ABT joint index (the others sit at the pelvis).
K4ABT = {"ROOT": 0, "SPINE": 2, "NECK": 3, "L_SHOULDER": 5, "L_ELBOW": 6, "L_HAND": 8,
         "R_SHOULDER": 12, "R_ELBOW": 13, "R_HAND": 15}


def person(path):
    rows = list(csv.reader(open(path)))
    head = rows[0]
    frames = []
    for r in rows[1:]:
        joints = {}
        for name in K4ABT:
            i = head.index(f"{name}.x")
            joints[name] = [float(r[i]), float(r[i + 1]), float(r[i + 2])]
        frames.append(joints)
    return frames


def marker(body, j, p, stamp):
    sec = int(stamp)
    return T["visualization_msgs/msg/Marker"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp - sec) * 1e9)),
            frame_id="depth_camera_link"),
        ns="", id=body * 100 + j, type=2, action=0,
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=T["geometry_msgs/msg/Vector3"](x=0.05, y=0.05, z=0.05),
        color=T["std_msgs/msg/ColorRGBA"](r=0.0, g=1.0, b=0.0, a=1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=250_000_000),
        frame_locked=False, points=[], colors=[], texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
            format="", data=np.array([], dtype=np.uint8)),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.array([], dtype=np.uint8)),
        mesh_use_embedded_materials=False)


# Model joint → ZED BODY_34 keypoint index (the others sit at the pelvis).
BODY34 = {"ROOT": 0, "SPINE": 2, "NECK": 3, "L_SHOULDER": 5, "L_ELBOW": 6, "L_HAND": 8,
          "R_SHOULDER": 12, "R_ELBOW": 13, "R_HAND": 15}


def zed_payload(persons, k, stamp):
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "crates", "anticipate-ros2", "tests"))
    import rosbags_check as rc
    objects = []
    for b, frames in enumerate(persons):
        f = frames[k % len(frames)]
        kps = [f[next((n for n, i in BODY34.items() if i == j), "ROOT")] for j in range(34)]
        objects.append({"label_id": b + 1, "confidence": 90.0, "tracking_state": 1, "body_format": 1, "keypoints": kps})
    msg = rc.zed_objects({"stamp_s": stamp, "frame_id": "zed_left_camera_frame", "objects": objects})
    return bytes(rc.TS.serialize_cdr(msg, rc.ZED)), rc.TS.hash_rihs01(rc.ZED)


def frame_array(persons, k, stamp):
    markers = []
    for b, frames in enumerate(persons):
        f = frames[k % len(frames)]
        for j in range(32):
            name = next((n for n, i in K4ABT.items() if i == j), "ROOT")
            markers.append(marker(b + 1, j, f[name], stamp))
    return T[TYPE](markers=markers)


def bag(out, paths):
    from rosbags.rosbag2 import StoragePlugin, Writer

    persons = [person(p) for p in paths]
    t0 = 1_765_000_000.0
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/body_tracking_data", TYPE, typestore=TS)
        n = min(len(f) for f in persons)
        for k in range(n):
            stamp = t0 + k / 30.0
            w.write(conn, int(stamp * 1e9), bytes(TS.serialize_cdr(frame_array(persons, k, stamp), TYPE)))
    print(f"wrote {n} messages", flush=True)


def main():
    args = sys.argv[1:]
    if args[0] == "--bag":
        return bag(args[1], args[2:])
    zed = args[0] == "--zed"
    if zed:
        del args[0]
    seconds = 60.0
    if "--seconds" in args:
        i = args.index("--seconds")
        seconds = float(args[i + 1])
        del args[i:i + 2]
    endpoint, paths = args[0], args[1:]
    persons = [person(p) for p in paths]
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    topic = "zed/zed_node/body_trk/skeletons" if zed else "body_tracking_data"
    dds = "zed_msgs::msg::dds_::ObjectsStamped_" if zed else DDS
    key = f"0/{topic}/{dds}/{zed_payload(persons, 0, 0.0)[1] if zed else HASH}"
    gid = os.urandom(16)
    with zenoh.open(conf) as session:
        pub = session.declare_publisher(key)
        start = time.monotonic()
        # Like the real driver: nothing until a subscriber is counted.
        while True:
            tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok]
            if any("/MS/" in t and "%" + topic.replace("/", "%") in t for t in tokens):
                print("subscriber seen", flush=True)
                break
            if time.monotonic() - start > seconds:
                sys.exit(f"no subscriber token on {topic}")
            time.sleep(0.2)
        seq, k, t0 = 0, 0, time.time()
        while time.monotonic() - start < seconds:
            stamp = t0 + k / 30.0
            if zed:
                payload = zed_payload(persons, k, stamp)[0]
            else:
                payload = bytes(TS.serialize_cdr(frame_array(persons, k, stamp), TYPE))
            seq += 1
            attachment = struct.pack("<qqB", seq, int(time.time() * 1e9), 16) + gid
            pub.put(payload, attachment=attachment)
            k += 1
            time.sleep(max(0.0, t0 + k / 30.0 - time.time()))
        print(f"published {seq} messages", flush=True)


if __name__ == "__main__":
    main()
