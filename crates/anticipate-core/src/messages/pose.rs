use crate::keys::Stream;
use crate::skeleton::JOINT_COUNT;
use serde::{Deserialize, Serialize};

/// A normalised pose (normalise → predict): root position in the world frame, unit-limb joints
/// relative to the root with world-frame axes, and the body's bone lengths estimated online.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    pub stamp_s: f64,
    pub seq: u64,
    pub source_t_s: f64,
    pub sensor: String,
    pub body: String,
    /// Frame of `root_world_m` and of the axes of `unit_joints`: `world`.
    pub frame: String,
    pub root_world_m: [f64; 3],
    /// Root-relative joints with every bone of length one (unitless); ROOT is (0, 0, 0).
    pub unit_joints: [[f64; 3]; JOINT_COUNT],
    /// Length of the bone ending at each joint, metres (index 0, the root, is 0).
    pub bone_lengths_m: [f64; JOINT_COUNT],
    #[serde(deserialize_with = "super::finite_f32s")]
    pub confidence: [f32; JOINT_COUNT],
}

super::json_message!(PoseMsg, "anticipate/pose", 1, Stream::Pose);
