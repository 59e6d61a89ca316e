//! Mappings from each source skeleton layout in `../shared/data` into the model's 9 joints.
//!
//! | layout | ROOT | SPINE | NECK | shoulders, elbows, hands | frame fix |
//! |---|---|---|---|---|---|
//! | `model` (ours) | ROOT | SPINE | NECK | R_/L_SHOULDER, R_/L_ELBOW, R_/L_HAND | none |
//! | `nite` (Kinect v1 + NiTE) | TORSO | derived: ½·TORSO + ¼·(R+L shoulder) | HEAD | RIGHT_/LEFT_* | x negated (source is left-handed) |
//! | `zed_body34` | PELVIS | CHEST_SPINE | NECK | RIGHT_/LEFT_SHOULDER, _ELBOW, _HAND | none |
//! | `kinect_v1` (MSR Action3D) | HIP_CENTER | SPINE | SHOULDER_CENTER | SHOULDER_/ELBOW_/HAND_RIGHT/LEFT | none |
//! | `zed_body38` (ZED SDK 4+) | PELVIS | SPINE_3 (nearest BODY_34's CHEST_SPINE) | NECK | RIGHT_/LEFT_SHOULDER, _ELBOW; hand: ⅓·(WRIST + HAND_INDEX_1 + HAND_PINKY_1) | none |
//! | `k4abt` (Azure Kinect / Orbbec Femto body tracking, 32 joints) | PELVIS | SPINE_CHEST | NECK | SHOULDER_/ELBOW_/HAND_RIGHT/LEFT | none |
//! | `openpose_arms` (realsense-assembly) | drawn: 0.5 m below the shoulders' midpoint | drawn: 0.25 m below | drawn: 0.1 m above | R_/L_SHOULDER, _ELBOW, _WRIST | y, z negated (y down); arms only |
//!
//! NiTE has no spine joint; reusing TORSO would give a zero-length root–spine bone, so SPINE is
//! the midpoint of TORSO and the shoulder midpoint. NiTE's real-world frame is left-handed, so x
//! is negated to make it right-handed with the same left/right labels (data README).

use crate::csv::Table;
use crate::DataError;
use anticipate_core::skeleton::{Joint, Skeleton, JOINT_COUNT};
use nalgebra::Vector3;
use std::path::Path;

/// Where one model joint comes from: a weighted sum of source joints (weights sum to 1).
type JointSource = &'static [(&'static str, f64)];

pub struct Layout {
    pub name: &'static str,
    joints: [JointSource; JOINT_COUNT],
    /// Added to each model joint, in the source frame (metres), before `axis_sign`: where a
    /// source has no torso, one is drawn at fixed offsets below its shoulders.
    offset_m: [[f64; 3]; JOINT_COUNT],
    /// The torso (root, spine, neck) is drawn, not measured: such files train and score the
    /// arm models only.
    pub synthetic_torso: bool,
    /// Multiply source coordinates by this (handedness fix), per axis.
    axis_sign: [f64; 3],
    /// Which source axis points up (for training data in a z-up world).
    pub up: UpAxis,
}

/// The vertical axis of a source frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpAxis {
    Y,
    Z,
}

impl UpAxis {
    /// Rotation into a z-up frame that keeps handedness: y up → roll +90° (y → z, z → −y).
    pub fn z_up_from_source(self) -> anticipate_core::frames::Rigid {
        match self {
            UpAxis::Y => anticipate_core::frames::Rigid::from_translation_rpy_deg([0.0; 3], [90.0, 0.0, 0.0]),
            UpAxis::Z => anticipate_core::frames::Rigid::identity(),
        }
    }
}

/// Azure Kinect Body Tracking (K4ABT) joints, in the SDK's index order: the Azure Kinect ROS
/// driver's marker `id` is `body · 100 + index`.
/// The ZED SDK's BODY_34 keypoints, in `skeleton_3d.keypoints` order.
pub const ZED_BODY34_JOINTS: [&str; 34] = [
    "PELVIS",
    "NAVAL_SPINE",
    "CHEST_SPINE",
    "NECK",
    "LEFT_CLAVICLE",
    "LEFT_SHOULDER",
    "LEFT_ELBOW",
    "LEFT_WRIST",
    "LEFT_HAND",
    "LEFT_HANDTIP",
    "LEFT_THUMB",
    "RIGHT_CLAVICLE",
    "RIGHT_SHOULDER",
    "RIGHT_ELBOW",
    "RIGHT_WRIST",
    "RIGHT_HAND",
    "RIGHT_HANDTIP",
    "RIGHT_THUMB",
    "LEFT_HIP",
    "LEFT_KNEE",
    "LEFT_ANKLE",
    "LEFT_FOOT",
    "RIGHT_HIP",
    "RIGHT_KNEE",
    "RIGHT_ANKLE",
    "RIGHT_FOOT",
    "HEAD",
    "NOSE",
    "LEFT_EYE",
    "LEFT_EAR",
    "RIGHT_EYE",
    "RIGHT_EAR",
    "LEFT_HEEL",
    "RIGHT_HEEL",
];

/// The ZED SDK's BODY_38 keypoints, in `skeleton_3d.keypoints` order (no HAND keypoint: the
/// hand is the palm, the mean of the wrist and the index and pinky knuckles).
pub const ZED_BODY38_JOINTS: [&str; 38] = [
    "PELVIS",
    "SPINE_1",
    "SPINE_2",
    "SPINE_3",
    "NECK",
    "NOSE",
    "LEFT_EYE",
    "RIGHT_EYE",
    "LEFT_EAR",
    "RIGHT_EAR",
    "LEFT_CLAVICLE",
    "RIGHT_CLAVICLE",
    "LEFT_SHOULDER",
    "RIGHT_SHOULDER",
    "LEFT_ELBOW",
    "RIGHT_ELBOW",
    "LEFT_WRIST",
    "RIGHT_WRIST",
    "LEFT_HIP",
    "RIGHT_HIP",
    "LEFT_KNEE",
    "RIGHT_KNEE",
    "LEFT_ANKLE",
    "RIGHT_ANKLE",
    "LEFT_BIG_TOE",
    "RIGHT_BIG_TOE",
    "LEFT_SMALL_TOE",
    "RIGHT_SMALL_TOE",
    "LEFT_HEEL",
    "RIGHT_HEEL",
    "LEFT_HAND_THUMB_4",
    "RIGHT_HAND_THUMB_4",
    "LEFT_HAND_INDEX_1",
    "RIGHT_HAND_INDEX_1",
    "LEFT_HAND_MIDDLE_4",
    "RIGHT_HAND_MIDDLE_4",
    "LEFT_HAND_PINKY_1",
    "RIGHT_HAND_PINKY_1",
];

pub const K4ABT_JOINTS: [&str; 32] = [
    "PELVIS",
    "SPINE_NAVEL",
    "SPINE_CHEST",
    "NECK",
    "CLAVICLE_LEFT",
    "SHOULDER_LEFT",
    "ELBOW_LEFT",
    "WRIST_LEFT",
    "HAND_LEFT",
    "HANDTIP_LEFT",
    "THUMB_LEFT",
    "CLAVICLE_RIGHT",
    "SHOULDER_RIGHT",
    "ELBOW_RIGHT",
    "WRIST_RIGHT",
    "HAND_RIGHT",
    "HANDTIP_RIGHT",
    "THUMB_RIGHT",
    "HIP_LEFT",
    "KNEE_LEFT",
    "ANKLE_LEFT",
    "FOOT_LEFT",
    "HIP_RIGHT",
    "KNEE_RIGHT",
    "ANKLE_RIGHT",
    "FOOT_RIGHT",
    "HEAD",
    "NOSE",
    "EYE_LEFT",
    "EAR_LEFT",
    "EYE_RIGHT",
    "EAR_RIGHT",
];

pub const LAYOUTS: [Layout; 7] = [
    Layout {
        name: "model",
        joints: [
            &[("ROOT", 1.0)],
            &[("SPINE", 1.0)],
            &[("NECK", 1.0)],
            &[("R_SHOULDER", 1.0)],
            &[("L_SHOULDER", 1.0)],
            &[("R_ELBOW", 1.0)],
            &[("L_ELBOW", 1.0)],
            &[("R_HAND", 1.0)],
            &[("L_HAND", 1.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [1.0, 1.0, 1.0],
        up: UpAxis::Z,
    },
    Layout {
        name: "nite",
        joints: [
            &[("TORSO", 1.0)],
            &[("TORSO", 0.5), ("RIGHT_SHOULDER", 0.25), ("LEFT_SHOULDER", 0.25)],
            &[("HEAD", 1.0)],
            &[("RIGHT_SHOULDER", 1.0)],
            &[("LEFT_SHOULDER", 1.0)],
            &[("RIGHT_ELBOW", 1.0)],
            &[("LEFT_ELBOW", 1.0)],
            &[("RIGHT_HAND", 1.0)],
            &[("LEFT_HAND", 1.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [-1.0, 1.0, 1.0],
        up: UpAxis::Y,
    },
    Layout {
        name: "zed_body34",
        joints: [
            &[("PELVIS", 1.0)],
            &[("CHEST_SPINE", 1.0)],
            &[("NECK", 1.0)],
            &[("RIGHT_SHOULDER", 1.0)],
            &[("LEFT_SHOULDER", 1.0)],
            &[("RIGHT_ELBOW", 1.0)],
            &[("LEFT_ELBOW", 1.0)],
            &[("RIGHT_HAND", 1.0)],
            &[("LEFT_HAND", 1.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [1.0, 1.0, 1.0],
        up: UpAxis::Z,
    },
    Layout {
        name: "kinect_v1",
        joints: [
            &[("HIP_CENTER", 1.0)],
            &[("SPINE", 1.0)],
            &[("SHOULDER_CENTER", 1.0)],
            &[("SHOULDER_RIGHT", 1.0)],
            &[("SHOULDER_LEFT", 1.0)],
            &[("ELBOW_RIGHT", 1.0)],
            &[("ELBOW_LEFT", 1.0)],
            &[("HAND_RIGHT", 1.0)],
            &[("HAND_LEFT", 1.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [1.0, 1.0, 1.0],
        up: UpAxis::Y,
    },
    Layout {
        name: "zed_body38",
        joints: [
            &[("PELVIS", 1.0)],
            &[("SPINE_3", 1.0)],
            &[("NECK", 1.0)],
            &[("RIGHT_SHOULDER", 1.0)],
            &[("LEFT_SHOULDER", 1.0)],
            &[("RIGHT_ELBOW", 1.0)],
            &[("LEFT_ELBOW", 1.0)],
            &[("RIGHT_WRIST", 1.0 / 3.0), ("RIGHT_HAND_INDEX_1", 1.0 / 3.0), ("RIGHT_HAND_PINKY_1", 1.0 / 3.0)],
            &[("LEFT_WRIST", 1.0 / 3.0), ("LEFT_HAND_INDEX_1", 1.0 / 3.0), ("LEFT_HAND_PINKY_1", 1.0 / 3.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [1.0, 1.0, 1.0],
        up: UpAxis::Z,
    },
    Layout {
        name: "k4abt",
        joints: [
            &[("PELVIS", 1.0)],
            &[("SPINE_CHEST", 1.0)],
            &[("NECK", 1.0)],
            &[("SHOULDER_RIGHT", 1.0)],
            &[("SHOULDER_LEFT", 1.0)],
            &[("ELBOW_RIGHT", 1.0)],
            &[("ELBOW_LEFT", 1.0)],
            &[("HAND_RIGHT", 1.0)],
            &[("HAND_LEFT", 1.0)],
        ],
        offset_m: [[0.0; 3]; JOINT_COUNT],
        synthetic_torso: false,
        axis_sign: [1.0, 1.0, 1.0],
        // The depth camera's frame (x right, y down, z forward): live data goes through
        // `world_from_sensor`; y is the vertical for training on recordings of it.
        up: UpAxis::Y,
    },
    Layout {
        // OpenPose arms lifted to 3-D (realsense-assembly: wrists, elbows, shoulders; camera
        // frame x right, y down, z forward). No torso: the neck is drawn 0.1 m above the
        // shoulders' midpoint, the spine 0.25 m and the root 0.5 m below it, so the arm models
        // see unit limbs shaped like everyone else's; the root and torso models never train on it.
        name: "openpose_arms",
        joints: [
            &[("R_SHOULDER", 0.5), ("L_SHOULDER", 0.5)],
            &[("R_SHOULDER", 0.5), ("L_SHOULDER", 0.5)],
            &[("R_SHOULDER", 0.5), ("L_SHOULDER", 0.5)],
            &[("R_SHOULDER", 1.0)],
            &[("L_SHOULDER", 1.0)],
            &[("R_ELBOW", 1.0)],
            &[("L_ELBOW", 1.0)],
            &[("R_WRIST", 1.0)],
            &[("L_WRIST", 1.0)],
        ],
        offset_m: [
            [0.0, 0.5, 0.0],
            [0.0, 0.25, 0.0],
            [0.0, -0.1, 0.0],
            [0.0; 3],
            [0.0; 3],
            [0.0; 3],
            [0.0; 3],
            [0.0; 3],
            [0.0; 3],
        ],
        synthetic_torso: true,
        // y down and z forward, turned 180° about x: y up (then to z up as any y-up source).
        axis_sign: [1.0, -1.0, -1.0],
        up: UpAxis::Y,
    },
];

/// The layout of this name.
pub fn layout(name: &str) -> Option<&'static Layout> {
    LAYOUTS.iter().find(|l| l.name == name)
}

/// Column indices resolved for one table.
struct Resolved {
    joints: Vec<Vec<(usize, f64)>>,
    confidence: Vec<Option<usize>>,
}

impl Layout {
    /// One frame from joints looked up by name (a live sensor's message): the model joints,
    /// or the names of the source joints it lacks.
    pub fn map_named(&self, point: impl Fn(&str) -> Option<[f64; 3]>) -> Result<Skeleton, Vec<String>> {
        let mut missing = Vec::new();
        let mut out = [Vector3::zeros(); JOINT_COUNT];
        for (j, src) in self.joints.iter().enumerate() {
            for (name, w) in src.iter() {
                match point(name) {
                    Some(p) => out[j] += Vector3::from(p) * *w,
                    None => missing.push(name.to_string()),
                }
            }
            out[j] = (out[j] + Vector3::from(self.offset_m[j])).component_mul(&Vector3::from(self.axis_sign));
        }
        if missing.is_empty() {
            Ok(out)
        } else {
            Err(missing)
        }
    }

    fn resolve(&self, table: &Table) -> Result<Resolved, Vec<String>> {
        let mut missing = Vec::new();
        let mut joints = Vec::new();
        let mut confidence = Vec::new();
        for src in &self.joints {
            let mut parts = Vec::new();
            for (name, w) in src.iter() {
                for axis in ["x", "y", "z"] {
                    let col = format!("{name}.{axis}");
                    match table.column(&col) {
                        Some(i) => parts.push((i, *w)),
                        // Name the joint once, not each of its axes.
                        None if !missing.contains(&name.to_string()) => missing.push(name.to_string()),
                        None => {}
                    }
                }
            }
            joints.push(parts);
            // Confidence comes from the joint's main source, when the file has one.
            confidence.push(table.column(&format!("{}.conf", src[0].0)));
        }
        if missing.is_empty() {
            Ok(Resolved { joints, confidence })
        } else {
            Err(missing)
        }
    }
}

/// Model-layout frames of a table, with per-joint confidence (1 where the source has none).
pub struct Mapped {
    pub layout: &'static str,
    pub up: UpAxis,
    pub t_s: Vec<f64>,
    pub frames: Vec<Skeleton>,
    pub confidence: Vec<[f32; JOINT_COUNT]>,
}

/// Maps a table into the model joints with the first layout whose columns it has.
pub fn map_table(table: &Table, path: &Path) -> Result<Mapped, DataError> {
    // The nearest layout: the one the file has most source joints of, then the fewest missing.
    let mut nearest: Option<(usize, &str, Vec<String>)> = None;
    for layout in &LAYOUTS {
        match layout.resolve(table) {
            Ok(r) => return Ok(apply(layout, &r, table)),
            Err(missing) => {
                let mut names: Vec<&str> = layout.joints.iter().flat_map(|j| j.iter().map(|(n, _)| *n)).collect();
                names.sort_unstable();
                names.dedup();
                let found = names.len() - missing.len();
                if nearest.as_ref().is_none_or(|(f, _, m)| {
                    (found, std::cmp::Reverse(missing.len())) > (*f, std::cmp::Reverse(m.len()))
                }) {
                    nearest = Some((found, layout.name, missing));
                }
            }
        }
    }
    let (_, name, missing) = nearest.expect("at least one layout");
    Err(DataError::content(
        path,
        format!(
            "no 9-joint layout fits its columns (nearest: `{name}`, which lacks {})",
            missing.iter().take(8).cloned().collect::<Vec<_>>().join(", ")
        ),
    ))
}

fn apply(layout: &Layout, r: &Resolved, table: &Table) -> Mapped {
    let mut frames = Vec::with_capacity(table.rows.len());
    let mut confidence = Vec::with_capacity(table.rows.len());
    for row in &table.rows {
        let f: Skeleton = std::array::from_fn(|j| {
            let mut p = Vector3::<f64>::zeros();
            for (k, (col, w)) in r.joints[j].iter().enumerate() {
                p[k % 3] += w * row[*col];
            }
            (p + Vector3::from(layout.offset_m[j])).component_mul(&Vector3::from(layout.axis_sign))
        });
        frames.push(f);
        confidence.push(std::array::from_fn(|j| r.confidence[j].map_or(1.0, |c| row[c].clamp(0.0, 1.0) as f32)));
    }
    Mapped { layout: layout.name, up: layout.up, t_s: table.rows.iter().map(|r| r[0]).collect(), frames, confidence }
}

/// Names of the model joints, for the `model` layout's CSV header.
pub fn model_header() -> String {
    let mut h = String::from("t");
    for j in Joint::ALL {
        for a in ["x", "y", "z"] {
            h.push_str(&format!(",{}.{a}", j.name()));
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::csv::parse_table;

    #[test]
    fn missing_joint_names_the_nearest_layout_and_column() {
        let text = "t,TORSO.x,TORSO.y,TORSO.z\n0,0,0,0\n";
        let t = parse_table(text, Path::new("x.csv")).unwrap();
        let e = map_table(&t, Path::new("x.csv")).err().unwrap().to_string();
        assert!(e.starts_with("x.csv: no 9-joint layout"), "{e}");
        assert!(e.contains("nite") && e.contains("lacks RIGHT_SHOULDER, LEFT_SHOULDER, HEAD"), "{e}");
    }

    /// A realsense-assembly row (camera frame, y down, z forward; the person faces the camera):
    /// in the z-up world the drawn torso stands under the shoulders, the neck above them, the
    /// wrists below, and the person's left shoulder is on their left.
    #[test]
    fn openpose_arms_get_a_torso_under_their_shoulders_in_a_z_up_world() {
        let text = "t,L_WRIST.x,L_WRIST.y,L_WRIST.z,R_WRIST.x,R_WRIST.y,R_WRIST.z,L_ELBOW.x,L_ELBOW.y,L_ELBOW.z,\
R_ELBOW.x,R_ELBOW.y,R_ELBOW.z,L_SHOULDER.x,L_SHOULDER.y,L_SHOULDER.z,R_SHOULDER.x,R_SHOULDER.y,R_SHOULDER.z\n\
0,0.2655,0.0857,0.7279,-0.1545,0.0928,0.7213,0.3442,-0.0625,0.8707,-0.2282,-0.0706,0.8495,0.2334,-0.2455,0.8650,\
-0.1171,-0.2533,0.8410\n";
        let t = parse_table(text, Path::new("rs.csv")).unwrap();
        let m = map_table(&t, Path::new("rs.csv")).unwrap();
        assert_eq!(m.layout, "openpose_arms");
        assert!(layout(m.layout).unwrap().synthetic_torso);
        let w = m.up.z_up_from_source().apply_skeleton(&m.frames[0]);
        let z = |j: Joint| w[j.index()].z;
        let shoulders = (z(Joint::RShoulder) + z(Joint::LShoulder)) / 2.0;
        assert!((shoulders - z(Joint::Root) - 0.5).abs() < 1e-9 && (shoulders - z(Joint::Spine) - 0.25).abs() < 1e-9);
        assert!((z(Joint::Neck) - shoulders - 0.1).abs() < 1e-9);
        assert!(z(Joint::RHand) < z(Joint::RElbow) && z(Joint::RElbow) < z(Joint::RShoulder));
        // Facing = up × right, right = right shoulder − left shoulder: towards the camera (−y
        // after the turn, the camera at the origin and the person 0.85 m in front of it).
        let right = w[Joint::RShoulder.index()] - w[Joint::LShoulder.index()];
        let facing = Vector3::z().cross(&right);
        assert!(facing.y < -0.9 * facing.norm() && w[Joint::Root.index()].y > 0.5, "{facing:?}, {w:?}");
    }
}
