use crate::safety::SafetyState;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodySafety {
    pub sensor: String,
    pub body: String,
    /// Surface separation between the body's capsules and the robot's, metres.
    pub separation_m: f64,
    /// Age of the body's latest forecast, seconds.
    pub age_s: f64,
}

/// Speed and separation monitoring for the robot, on `anticipate/<site>/safety`: decision
/// support after ISO/TS 15066, not a certified safety function. JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyMsg {
    pub stamp_s: f64,
    pub state: SafetyState,
    /// Recommended robot speed scale in [0, 1].
    pub speed_scale: f64,
    /// Why: the body and distances that decided, or the missing/stale input.
    pub reason: String,
    pub min_separation_m: Option<f64>,
    pub protective_distance_m: f64,
    pub human_speed_mps: f64,
    /// `forecast` (predicted joint speed) or `bound` (the standard 1.6 m/s).
    pub human_speed_source: String,
    pub bodies: Vec<BodySafety>,
}

super::json_envelope!(SafetyMsg, "anticipate/safety", 1, decode);
