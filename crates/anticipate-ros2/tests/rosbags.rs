//! The ROS 2 codec and type hashes against an independent implementation: PyPI `rosbags`
//! (installed by `.ci/run`; skipped with a message elsewhere when it is missing).

use anticipate_ros2::msgs::{Color, Header, Marker, MarkerArray, Time};
use anticipate_ros2::msgs::{ObjectsStamped, ZedObject};
use anticipate_ros2::rmw::{FLOAT64, MARKER_ARRAY, STRING, ZED_OBJECTS};
use std::io::Write;
use std::process::{Command, Stdio};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/rosbags_check.py");

fn have_rosbags() -> bool {
    let ok = Command::new("python3").args(["-c", "import rosbags, numpy"]).status().is_ok_and(|s| s.success());
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "CI must have rosbags installed (.ci/run)");
        eprintln!("skipped: python3 -m pip install rosbags");
    }
    ok
}

fn rosbags(cmd: &str, input: &str) -> String {
    let mut child = Command::new("python3")
        .args([SCRIPT, cmd])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3");
    child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "rosbags_check.py {cmd}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

#[test]
fn every_published_type_hash_is_the_one_rosbags_computes() {
    if !have_rosbags() {
        return;
    }
    let v: serde_json::Value = serde_json::from_str(&rosbags("hashes", "")).unwrap();
    for t in [STRING, FLOAT64, MARKER_ARRAY, ZED_OBJECTS] {
        assert_eq!(v[t.name].as_str(), Some(t.hash), "{}", t.name);
    }
    // The definitions MCAP's ROS 2 profile stores are rosbags' own.
    let d: serde_json::Value = serde_json::from_str(&rosbags("msgdefs", "")).unwrap();
    for t in [STRING, FLOAT64, MARKER_ARRAY, ZED_OBJECTS] {
        assert_eq!(d[t.name].as_str(), Some(t.msgdef), "{}", t.name);
    }
}

#[test]
fn marker_arrays_cross_decode_with_rosbags() {
    if !have_rosbags() {
        return;
    }
    // rosbags encodes, we decode.
    let spec = r#"[{"stamp_s": 12.25, "frame_id": "depth_camera_link", "ns": "body", "id": 107, "type": 2,
                   "action": 0, "position": [0.1, -0.2, 1.5], "points": [[1, 2, 3], [4, 5, 6]], "text": "hand"},
                  {"stamp_s": 12.25, "frame_id": "depth_camera_link", "ns": "", "id": 3, "type": 4,
                   "action": 0, "position": [0, 0, 0]}]"#;
    let ours = MarkerArray::decode(&unhex(rosbags("encode", spec).trim())).expect("rosbags' CDR decodes");
    assert_eq!(ours.markers.len(), 2);
    let m = &ours.markers[0];
    assert_eq!((m.id, m.kind, m.ns.as_str(), m.text.as_str()), (107, 2, "body", "hand"));
    assert_eq!((m.position, m.points.clone()), ([0.1, -0.2, 1.5], vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]));
    assert_eq!(m.header.frame_id, "depth_camera_link");
    assert!((m.header.stamp.as_s() - 12.25).abs() < 1e-9 && (m.lifetime.as_s() - 0.25).abs() < 1e-9);
    assert_eq!(m.color, Color { r: 1.0, g: 0.5, b: 0.25, a: 1.0 });
    // We encode, rosbags decodes.
    let mine = MarkerArray {
        markers: vec![Marker {
            header: Header { stamp: Time::from_s(3.5), frame_id: "world".into() },
            ns: "forecast".into(),
            id: 42,
            kind: 4,
            points: vec![[0.5, 0.25, 1.0]],
            color: Color { r: 0.0, g: 1.0, b: 0.0, a: 0.5 },
            text: "b0".into(),
            ..Default::default()
        }],
    };
    let v: serde_json::Value = serde_json::from_str(&rosbags("decode", &hex(&mine.encode()))).unwrap();
    let r = &v[0];
    assert_eq!((r["id"].as_i64(), r["ns"].as_str(), r["text"].as_str()), (Some(42), Some("forecast"), Some("b0")));
    assert_eq!(r["points"][0][1].as_f64(), Some(0.25));
    assert_eq!(r["color"][3].as_f64(), Some(0.5));
    assert_eq!(r["frame_id"].as_str(), Some("world"));
}

#[test]
fn zed_objects_cross_decode_with_rosbags() {
    if !have_rosbags() {
        return;
    }
    // rosbags encodes a BODY_38 person and a BODY_34 one, with NaN keypoints; we decode.
    let spec = r#"{"stamp_s": 100.5, "frame_id": "zed_left_camera_frame", "objects": [
        {"label_id": 12, "confidence": 87.5, "tracking_state": 1, "body_format": 2,
         "keypoints": [[0.1, 0.2, 0.3], null, [1.5, -2.0, 0.25]]},
        {"label_id": -3, "confidence": 40.0, "tracking_state": 2, "body_format": 1, "keypoints": []}]}"#;
    let m = ObjectsStamped::decode(&unhex(rosbags("encode_zed", spec).trim())).expect("rosbags' CDR decodes");
    assert_eq!(m.header.frame_id, "zed_left_camera_frame");
    assert!((m.header.stamp.as_s() - 100.5).abs() < 1e-9);
    assert_eq!(m.objects.len(), 2);
    let o = &m.objects[0];
    assert_eq!((o.label_id, o.confidence, o.tracking_state, o.body_format), (12, 87.5, 1, 2));
    assert_eq!((o.label.as_str(), o.skeleton_available, o.keypoints_3d.len()), ("Person", true, 70));
    assert_eq!((o.keypoints_3d[0], o.keypoints_3d[2]), ([0.1, 0.2, 0.3], [1.5, -2.0, 0.25]));
    assert!(o.keypoints_3d[1][0].is_nan() && o.keypoints_3d[69][2].is_nan());
    assert_eq!((m.objects[1].label_id, m.objects[1].tracking_state), (-3, 2));
    // We encode, rosbags decodes.
    let mut kp = vec![[f32::NAN; 3]; 70];
    kp[15] = [0.5, 0.25, 2.0];
    let mine = ObjectsStamped {
        header: Header { stamp: Time::from_s(3.25), frame_id: "cam".into() },
        objects: vec![ZedObject {
            label_id: 9,
            confidence: 55.0,
            tracking_state: 1,
            body_format: 1,
            keypoints_3d: kp,
            ..Default::default()
        }],
    };
    let v: serde_json::Value = serde_json::from_str(&rosbags("decode_zed", &hex(&mine.encode()))).unwrap();
    let o = &v["objects"][0];
    assert_eq!(
        (o["label_id"].as_i64(), o["confidence"].as_f64(), o["body_format"].as_i64()),
        (Some(9), Some(55.0), Some(1))
    );
    assert_eq!(o["keypoints"][15], serde_json::json!([0.5, 0.25, 2.0]));
    assert!(o["keypoints"][0][0].is_null());
    assert_eq!(v["frame_id"], "cam");
}
