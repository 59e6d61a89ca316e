//! The live comparison of forecast variants (`anticipate compare`), JSON, on
//! `anticipate/<site>/compare`.

use serde::{Deserialize, Serialize};

/// One body's rolling error under one variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareBody {
    pub sensor: String,
    pub body: String,
    /// Forecasts scored in the window.
    pub forecasts: usize,
    /// Mean per-joint position error of the forecast mean at each of `horizons_ms`, metres
    /// (null where no forecast in the window had the truth at that horizon).
    pub mpe_m: Vec<Option<f64>>,
}

/// One variant: `live` (the key the robot-facing stages consume unless promoted) or a shadow
/// candidate's name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareVariant {
    pub variant: String,
    /// The predictor id its forecasts carry.
    pub method: String,
    pub forecasts: usize,
    /// Over all its bodies.
    pub mpe_m: Vec<Option<f64>>,
    pub bodies: Vec<CompareBody>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareMsg {
    pub stamp_s: f64,
    /// Forecasts scored in the last `window_s` seconds.
    pub window_s: f64,
    pub horizons_ms: Vec<f64>,
    pub variants: Vec<CompareVariant>,
}

super::json_envelope!(CompareMsg, "anticipate/compare", 1, decode);
