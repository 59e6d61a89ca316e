use crate::keys::Stream;
use crate::skeleton::JOINT_COUNT;
use serde::{Deserialize, Serialize};

/// One tracked body's 9-joint skeleton in its sensor's frame (capture → normalise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkeletonMsg {
    /// Time of validity, UNIX seconds.
    pub stamp_s: f64,
    /// Frame counter of this body at this capture, +1 per frame at the capture rate.
    pub seq: u64,
    /// Time on the source's own clock (the recording's `t` for a replay), seconds.
    pub source_t_s: f64,
    pub sensor: String,
    pub body: String,
    /// Frame the joints are in: `sensor/<sensor>`.
    pub frame: String,
    /// Joint positions in metres, model order (ROOT, SPINE, NECK, R/L_SHOULDER, R/L_ELBOW, R/L_HAND).
    pub joints_m: [[f64; 3]; JOINT_COUNT],
    /// Per-joint tracking confidence in [0, 1].
    #[serde(deserialize_with = "super::finite_f32s")]
    pub confidence: [f32; JOINT_COUNT],
}

super::json_message!(SkeletonMsg, "anticipate/skeleton", 1, Stream::Skeleton);
