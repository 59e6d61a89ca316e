//! The model's 9-joint upper-body layout (paper Fig. 3, ARCHITECTURE.md).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub const JOINT_COUNT: usize = 9;

/// Joints of the model skeleton, in the model's index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Joint {
    Root = 0,
    Spine = 1,
    Neck = 2,
    RShoulder = 3,
    LShoulder = 4,
    RElbow = 5,
    LElbow = 6,
    RHand = 7,
    LHand = 8,
}

impl Joint {
    pub const ALL: [Joint; JOINT_COUNT] = [
        Joint::Root,
        Joint::Spine,
        Joint::Neck,
        Joint::RShoulder,
        Joint::LShoulder,
        Joint::RElbow,
        Joint::LElbow,
        Joint::RHand,
        Joint::LHand,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    /// The name used in data files and config (`R_HAND`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Joint::Root => "ROOT",
            Joint::Spine => "SPINE",
            Joint::Neck => "NECK",
            Joint::RShoulder => "R_SHOULDER",
            Joint::LShoulder => "L_SHOULDER",
            Joint::RElbow => "R_ELBOW",
            Joint::LElbow => "L_ELBOW",
            Joint::RHand => "R_HAND",
            Joint::LHand => "L_HAND",
        }
    }

    pub fn from_name(name: &str) -> Option<Joint> {
        Joint::ALL.into_iter().find(|j| j.name() == name)
    }

    /// Parent in the kinematic tree; `None` for the root. Shoulders hang from the neck
    /// (Kinect's shoulder centre), so each arm is a chain neck → shoulder → elbow → hand.
    pub fn parent(self) -> Option<Joint> {
        match self {
            Joint::Root => None,
            Joint::Spine => Some(Joint::Root),
            Joint::Neck => Some(Joint::Spine),
            Joint::RShoulder | Joint::LShoulder => Some(Joint::Neck),
            Joint::RElbow => Some(Joint::RShoulder),
            Joint::LElbow => Some(Joint::LShoulder),
            Joint::RHand => Some(Joint::RElbow),
            Joint::LHand => Some(Joint::LElbow),
        }
    }
}

/// One frame of the 9-joint skeleton: joint positions in metres, in whatever frame the
/// owner of the value names (the message or variable says which).
pub type Skeleton = [Vector3<f64>; JOINT_COUNT];

/// The limb groups of the paper (Sec. IV-A): the joints each limb model predicts.
/// Combined torso → right → left; later limbs overwrite shared joints.
/// Whether an arm (z-up frame) is a tracker's stand-in rather than a measurement: NiTE, when
/// it cannot see an arm, puts shoulder, elbow and hand on one vertical line (same x and y to the
/// millimetre, fixed segment lengths). A measured arm is never exactly vertical in both bones.
pub fn arm_standin(frame: &Skeleton, arm: [Joint; 3]) -> bool {
    const TOL_M: f64 = 1e-3;
    let [s, e, h] = arm.map(|j| frame[j.index()]);
    let vertical = |a: &Vector3<f64>, b: &Vector3<f64>| (a.x - b.x).abs() <= TOL_M && (a.y - b.y).abs() <= TOL_M;
    vertical(&s, &e) && vertical(&e, &h)
}

/// The arms (0 right, 1 left) whose elbow or hand is among `joints`: the arms a stand-in pose
/// would fake for a model or metric over those joints.
pub fn arms_among(joints: &[Joint]) -> Vec<usize> {
    [(0, Joint::RElbow, Joint::RHand), (1, Joint::LElbow, Joint::LHand)]
        .into_iter()
        .filter(|(_, e, h)| joints.contains(e) || joints.contains(h))
        .map(|(a, ..)| a)
        .collect()
}

pub const TORSO: [Joint; 4] = [Joint::Spine, Joint::Neck, Joint::RShoulder, Joint::LShoulder];
pub const RIGHT_ARM: [Joint; 3] = [Joint::RShoulder, Joint::RElbow, Joint::RHand];
pub const LEFT_ARM: [Joint; 3] = [Joint::LShoulder, Joint::LElbow, Joint::LHand];

pub fn skeleton_from_fn(mut f: impl FnMut(Joint) -> Vector3<f64>) -> Skeleton {
    std::array::from_fn(|i| f(Joint::ALL[i]))
}

pub fn skeleton_to_arrays(s: &Skeleton) -> [[f64; 3]; JOINT_COUNT] {
    std::array::from_fn(|i| [s[i].x, s[i].y, s[i].z])
}

pub fn skeleton_from_arrays(a: &[[f64; 3]; JOINT_COUNT]) -> Skeleton {
    std::array::from_fn(|i| Vector3::new(a[i][0], a[i][1], a[i][2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_parents_precede_children() {
        for j in Joint::ALL {
            assert_eq!(Joint::from_name(j.name()), Some(j));
            if let Some(p) = j.parent() {
                assert!(p.index() < j.index(), "{j:?} must come after its parent");
            }
        }
        assert_eq!(Joint::from_name("HEAD"), None);
    }
}
