use crate::safety::SafetyState;
use serde::{Deserialize, Serialize};

/// Where the human speed behind a body's S_p comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedSource {
    /// The predicted joint speed of a fresh forecast.
    Forecast,
    /// The standard's bound (`safety.human_speed_bound_mps`, 1.6 m/s): no fresh forecast.
    Bound,
}

impl SpeedSource {
    pub fn as_str(self) -> &'static str {
        match self {
            SpeedSource::Forecast => "forecast",
            SpeedSource::Bound => "bound",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodySafety {
    pub sensor: String,
    pub body: String,
    /// Surface separation between the body's capsules and the robot's, metres (null: no usable
    /// pose of the body, which is a stop).
    pub separation_m: Option<f64>,
    pub human_speed_source: SpeedSource,
    /// Age of the body's latest forecast (time of validity of its input skeleton), seconds.
    pub forecast_age_s: Option<f64>,
    /// Age of the body's latest skeleton, seconds.
    pub skeleton_age_s: Option<f64>,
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
    /// Of the body that decided (`bound` also for a stop on a missing or stale input).
    pub human_speed_source: SpeedSource,
    pub bodies: Vec<BodySafety>,
}

// v2: per-body speed source and the ages of both inputs (v1 had one forecast age per body).
super::json_envelope!(SafetyMsg, "anticipate/safety", 2, decode);
