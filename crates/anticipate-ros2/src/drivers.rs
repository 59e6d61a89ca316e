//! What body-tracking drivers publish, as model skeletons: the Azure Kinect (and Orbbec Femto,
//! through the same driver) `body_tracking_data` MarkerArray.

use crate::msgs::{marker_action, MarkerArray};
use anticipate_core::skeleton::Skeleton;
use anticipate_data::layout::{layout, K4ABT_JOINTS};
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
            }),
            Ok(_) => problems.push(BodyProblem { id, reason: "non-finite joint position".into() }),
            Err(missing) => problems.push(BodyProblem { id, reason: format!("missing joints {}", missing.join(", ")) }),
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
}
