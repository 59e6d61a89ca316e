//! What a running stage says it is, in answer to a query on its `@stages` key
//! (`anticipate/<site>/@stages/<stage>/<instance>`): JSON, v1. `anticipate status` lists the
//! pipeline from these answers and checks that each stage's input versions fit its neighbours'.

use super::Counters;
use serde::{Deserialize, Serialize};

/// One input or output: the key expression and the message schema and version on it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Port {
    pub key: String,
    pub schema: String,
    pub version: u16,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageInfoMsg {
    pub stage: String,
    pub instance: String,
    /// The anticipate build (crate version).
    pub version: String,
    pub host: String,
    pub pid: u32,
    pub uptime_s: f64,
    /// Data it consumes (pipeline streams), and the scene keys it listens to.
    pub inputs: Vec<Port>,
    pub scenes: Vec<Port>,
    pub outputs: Vec<Port>,
    /// Predict: the predictor's id (`cvae:<model>`, `constant_velocity`), and a hash of the
    /// model's files (`model.json` and the weights), to tell two models of one name apart.
    pub predictor: Option<String>,
    pub model_hash: Option<String>,
    /// Predict in shadow: the variant it publishes (`…/forecast/<variant>`).
    pub variant: Option<String>,
    /// Forecast-consuming stages: the variant they consume now (None: the live key).
    pub consuming: Option<String>,
    pub counters: Counters,
}

super::json_envelope!(StageInfoMsg, "anticipate/stage-info", 1, decode);
