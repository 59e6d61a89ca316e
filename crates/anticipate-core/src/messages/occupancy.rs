use crate::keys::Stream;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneOccupancy {
    pub id: String,
    /// Probability that some joint of the body is inside the zone within the horizon.
    pub probability: f64,
    /// Earliest predicted entry, seconds after `stamp_s`; None if not expected within the horizon.
    pub earliest_entry_s: Option<f64>,
}

/// Predicted zone occupancy of one body (occupancy → robot). JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OccupancyMsg {
    pub stamp_s: f64,
    pub seq: u64,
    pub sensor: String,
    pub body: String,
    /// Frame of the zones: `world`.
    pub frame: String,
    pub horizon_s: f64,
    pub method: String,
    pub zones: Vec<ZoneOccupancy>,
    /// Smallest predicted surface distance between the body's capsules and the robot's over
    /// the horizon (all sampled futures, or the mean), metres; None without a robot.
    #[serde(default)]
    pub min_robot_distance_m: Option<f64>,
    /// Set when there has been no fresh forecast for this body past the deadline: every zone is
    /// then reported as entered now (probability 1, entry 0 s), the fail-safe reading.
    #[serde(default)]
    pub stale_input_age_s: Option<f64>,
}

super::json_message!(OccupancyMsg, "anticipate/occupancy", 1, Stream::Occupancy);
