use crate::keys::Stream;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetProbability {
    pub id: String,
    pub probability: f64,
}

/// Reaching-target posterior of one body (intent → robot). JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntentMsg {
    /// Time of validity of the forecast it was computed from, UNIX seconds.
    pub stamp_s: f64,
    pub seq: u64,
    pub sensor: String,
    pub body: String,
    /// Frame of the targets' positions: `world`.
    pub frame: String,
    /// The joint scored against the targets (e.g. `R_HAND`).
    pub joint: String,
    /// Predictor that made the forecast.
    pub method: String,
    /// Posterior over targets, sums to 1 (empty when no target is declared).
    pub targets: Vec<TargetProbability>,
    /// The most likely target.
    pub top: Option<TargetProbability>,
    /// Since when (UNIX seconds) `top` has stayed above the confidence threshold; None if not.
    pub confident_since_s: Option<f64>,
    /// Set when the stage has had no fresh forecast for this body past its deadline: an explicit
    /// "do not rely on me" (no targets, no top) instead of silence.
    #[serde(default)]
    pub stale_input_age_s: Option<f64>,
}

super::json_message!(IntentMsg, "anticipate/intent", 1, Stream::Intent);
