//! What body-tracking drivers publish, as model skeletons: the Azure Kinect (and Orbbec Femto,
//! through the same driver) `body_tracking_data` MarkerArray, and the ZED wrapper's
//! `body_trk/skeletons` ObjectsStamped.

use crate::msgs::{marker_action, zed_tracking_state, MarkerArray, ObjectsStamped};
use anticipate_core::skeleton::{Skeleton, JOINT_COUNT};
use anticipate_data::layout::{layout, K4ABT_JOINTS, ZED_BODY34_JOINTS, ZED_BODY38_JOINTS};
use std::collections::BTreeMap;

/// One tracked person of a message.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedBody {
    /// The driver's body id.
    pub id: i32,
    /// In the sensor frame (`frame_id`), metres.
    pub joints_m: Skeleton,
    pub frame_id: String,
    pub stamp_s: f64,
    /// Per model joint, in [0, 1] (1 where the driver says nothing).
    pub confidence: [f32; JOINT_COUNT],
}

/// Why a body of a message could not be used (counted by the capture stage).
#[derive(Debug, Clone, PartialEq)]
pub struct BodyProblem {
    pub id: i32,
    pub reason: String,
}

/// The bodies of one `body_tracking_data` message. One SPHERE marker per joint, `id = body ·
/// 100 + K4ABT joint`; DELETE / DELETEALL markers and ids outside 0..32 of a body are ignored.
/// A body lacking a model joint, or with a non-finite one, is a problem, not a skeleton.
pub fn azure_kinect_bodies(m: &MarkerArray) -> (Vec<TrackedBody>, Vec<BodyProblem>) {
    let k4abt = layout("k4abt").expect("the k4abt layout exists");
    let mut by_body: BTreeMap<i32, Vec<&crate::msgs::Marker>> = BTreeMap::new();
    for mk in m.markers.iter().filter(|mk| mk.action == marker_action::ADD && mk.id >= 0) {
        by_body.entry(mk.id / 100).or_default().push(mk);
    }
    let (mut bodies, mut problems) = (Vec::new(), Vec::new());
    for (id, markers) in by_body {
        let point = |name: &str| {
            let j = K4ABT_JOINTS.iter().position(|n| *n == name)? as i32;
            markers.iter().find(|mk| mk.id % 100 == j).map(|mk| mk.position)
        };
        match k4abt.map_named(point) {
            Ok(joints_m) if joints_m.iter().all(|p| p.iter().all(|v| v.is_finite())) => bodies.push(TrackedBody {
                id,
                joints_m,
                frame_id: markers[0].header.frame_id.clone(),
                stamp_s: markers[0].header.stamp.as_s(),
                // The driver gives no confidence.
                confidence: [1.0; JOINT_COUNT],
            }),
            Ok(_) => problems.push(BodyProblem { id, reason: "non-finite joint position".into() }),
            Err(missing) => problems.push(BodyProblem { id, reason: format!("missing joints {}", missing.join(", ")) }),
        }
    }
    (bodies, problems)
}

/// A searching track (occluded; the SDK estimates its trajectory) counts half as much.
const SEARCHING_WEIGHT: f32 = 0.5;

/// The bodies of one ZED `ObjectsStamped` message, BODY_34 or BODY_38, in the message's frame.
/// Each joint's confidence is the detection's (1–99, as a fraction) times 1 for a track that
/// is OK and [`SEARCHING_WEIGHT`] for one that is searching (zed_msgs has no confidence per
/// keypoint; a keypoint the SDK could not place is NaN). A track that is terminating is left out
/// quietly (it is gone next frame); one that is OFF, has no skeleton, is BODY_18 (no pelvis or
/// spine) or lacks a model joint is a problem. A BODY_38 hand missing its knuckles falls back to
/// the wrist.
pub fn zed_bodies(m: &ObjectsStamped) -> (Vec<TrackedBody>, Vec<BodyProblem>) {
    let (mut bodies, mut problems) = (Vec::new(), Vec::new());
    for o in &m.objects {
        let id = o.label_id as i32;
        let problem = |reason: String| BodyProblem { id, reason };
        let weight = match o.tracking_state {
            zed_tracking_state::OK => 1.0,
            zed_tracking_state::SEARCHING => SEARCHING_WEIGHT,
            zed_tracking_state::TERMINATE => continue,
            s => {
                problems.push(problem(format!("tracking state {s} (OFF: not a valid object)")));
                continue;
            }
        };
        if !o.skeleton_available {
            problems.push(problem("no skeleton (skeleton_available false)".into()));
            continue;
        }
        let (names, layout_name): (&[&str], _) = match o.body_format {
            1 => (&ZED_BODY34_JOINTS, "zed_body34"),
            2 => (&ZED_BODY38_JOINTS, "zed_body38"),
            f => {
                problems.push(problem(format!(
                    "body format {f}: only BODY_34 (1) and BODY_38 (2) carry the pelvis and spine the model needs"
                )));
                continue;
            }
        };
        let at = |name: &str| -> Option<[f64; 3]> {
            let k = names.iter().position(|n| *n == name)?;
            let p = o.keypoints_3d.get(k)?;
            p.iter().all(|v| v.is_finite()).then(|| p.map(|v| v as f64))
        };
        let point = |name: &str| {
            at(name).or_else(|| {
                // BODY_38's palm: without its knuckles, the wrist.
                let side = name.strip_suffix("_HAND_INDEX_1").or_else(|| name.strip_suffix("_HAND_PINKY_1"))?;
                (layout_name == "zed_body38").then(|| at(&format!("{side}_WRIST"))).flatten()
            })
        };
        let layout = layout(layout_name).expect("the ZED layouts exist");
        match layout.map_named(point) {
            Ok(joints_m) => bodies.push(TrackedBody {
                id,
                joints_m,
                frame_id: m.header.frame_id.clone(),
                stamp_s: m.header.stamp.as_s(),
                confidence: [(o.confidence / 100.0).clamp(0.0, 1.0) * weight; JOINT_COUNT],
            }),
            Err(missing) => {
                problems.push(problem(format!("keypoints not placed (NaN or absent): {}", missing.join(", "))))
            }
        }
    }
    (bodies, problems)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, Marker, Time};

    /// A driver message of `bodies` persons, every joint of person b at (b, j/100, 1).
    pub fn driver_message(bodies: &[i32], stamp_s: f64) -> MarkerArray {
        let mut markers = Vec::new();
        for &b in bodies {
            for j in 0..32 {
                markers.push(Marker {
                    header: Header { stamp: Time::from_s(stamp_s), frame_id: "depth_camera_link".into() },
                    id: b * 100 + j,
                    position: [b as f64, j as f64 / 100.0, 1.0],
                    ..Default::default()
                });
            }
        }
        MarkerArray { markers }
    }

    #[test]
    fn markers_become_bodies_and_broken_bodies_problems() {
        let mut m = driver_message(&[1, 2], 5.5);
        let (b, p) = azure_kinect_bodies(&m);
        assert!(p.is_empty(), "{p:?}");
        assert_eq!(b.len(), 2);
        assert_eq!((b[0].id, b[0].frame_id.as_str()), (1, "depth_camera_link"));
        // ROOT is PELVIS (joint 0), R_HAND is HAND_RIGHT (joint 15).
        assert_eq!(b[1].joints_m[0].y, 0.0);
        assert!((b[1].joints_m[7].y - 0.15).abs() < 1e-12 && b[1].joints_m[7].x == 2.0);
        assert!((b[0].stamp_s - 5.5).abs() < 1e-9);
        // Body 2 loses its right hand; body 1 gets a NaN.
        m.markers.retain(|mk| mk.id != 215);
        m.markers[3].position[0] = f64::NAN;
        let (b, p) = azure_kinect_bodies(&m);
        assert!(b.is_empty());
        assert_eq!(p.len(), 2);
        assert!(p[0].reason.contains("non-finite") && p[1].reason.contains("HAND_RIGHT"), "{p:?}");
        // A DELETEALL marker is not a body.
        let del = MarkerArray { markers: vec![Marker { action: marker_action::DELETEALL, ..Default::default() }] };
        assert_eq!(azure_kinect_bodies(&del), (vec![], vec![]));
    }

    fn zed_object(id: i16, format: i8, state: i8) -> crate::msgs::ZedObject {
        let names: &[&str] = if format == 2 { &ZED_BODY38_JOINTS } else { &ZED_BODY34_JOINTS };
        let mut keypoints_3d = vec![[f32::NAN; 3]; crate::msgs::ZED_KEYPOINTS];
        for (k, _) in names.iter().enumerate() {
            keypoints_3d[k] = [id as f32, k as f32 / 100.0, 1.0];
        }
        crate::msgs::ZedObject {
            label: "Person".into(),
            label_id: id,
            confidence: 80.0,
            tracking_available: true,
            tracking_state: state,
            skeleton_available: true,
            body_format: format,
            keypoints_3d,
            ..Default::default()
        }
    }

    #[test]
    fn zed_objects_become_bodies_with_their_confidence() {
        use crate::msgs::{zed_tracking_state as st, ObjectsStamped};
        let header = Header { stamp: Time::from_s(7.25), frame_id: "zed_left_camera_frame".into() };
        let mut b38 = zed_object(4, 2, st::SEARCHING);
        // Knuckles not placed: the palm falls back to the wrist.
        b38.keypoints_3d[33] = [f32::NAN; 3];
        b38.keypoints_3d[37] = [f32::NAN; 3];
        let mut nan_neck = zed_object(5, 1, st::OK);
        nan_neck.keypoints_3d[3] = [f32::NAN; 3];
        let objects = vec![
            zed_object(3, 1, st::OK),
            b38,
            nan_neck,
            zed_object(6, 0, st::OK),
            zed_object(7, 1, st::TERMINATE),
            zed_object(8, 1, st::OFF),
        ];
        // Through CDR first: what a driver sends is what we read.
        let m = ObjectsStamped::decode(&ObjectsStamped { header, objects }.encode()).unwrap();
        let (b, p) = zed_bodies(&m);
        assert_eq!(b.iter().map(|b| b.id).collect::<Vec<_>>(), vec![3, 4]);
        // BODY_34: SPINE is CHEST_SPINE (2), R_HAND is RIGHT_HAND (15).
        assert!((b[0].joints_m[1].y - 0.02).abs() < 1e-6 && (b[0].joints_m[7].y - 0.15).abs() < 1e-6);
        assert_eq!(b[0].frame_id, "zed_left_camera_frame");
        assert!((b[0].stamp_s - 7.25).abs() < 1e-9);
        assert!((b[0].confidence[0] - 0.8).abs() < 1e-6);
        // BODY_38: SPINE is SPINE_3 (3); R_HAND all wrist (17), L_HAND ⅓ of 16, 32 and 36;
        // searching halves the confidence.
        assert!((b[1].joints_m[1].y - 0.03).abs() < 1e-6);
        assert!((b[1].joints_m[7].y - 0.17).abs() < 1e-6, "{:?}", b[1].joints_m[7]);
        assert!((b[1].joints_m[8].y - (0.16 + 0.32 + 0.36) / 3.0).abs() < 1e-6);
        assert!((b[1].confidence[3] - 0.4).abs() < 1e-6);
        // NaN neck, BODY_18 and OFF are problems; TERMINATE is quietly the end of a track.
        assert_eq!(p.iter().map(|p| p.id).collect::<Vec<_>>(), vec![5, 6, 8], "{p:?}");
        assert!(p[0].reason.contains("NECK") && p[1].reason.contains("BODY_34") && p[2].reason.contains("OFF"));
        // Truncated: an error, not a panic.
        let bytes = ObjectsStamped { header: Header::default(), objects: vec![zed_object(1, 1, 1)] }.encode();
        assert!(ObjectsStamped::decode(&bytes[..bytes.len() - 5]).is_err());
    }
}
