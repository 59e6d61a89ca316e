use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Running counters of one stage.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub received: u64,
    pub published: u64,
    /// Not decodable, or of the wrong schema.
    pub malformed: u64,
    /// A schema version this build does not read.
    pub unsupported_version: u64,
    /// Older than the staleness bound, or not newer than the last message of its body.
    pub stale: u64,
    /// Decoded but refused by the stage's step (e.g. a degenerate skeleton).
    pub rejected: u64,
    /// Published while this client had no router: zenoh accepts the put and drops it.
    #[serde(default)]
    pub undelivered: u64,
    /// Dropped on arrival because the stage's queue was full (it is overloaded).
    #[serde(default)]
    pub overload: u64,
    /// Larger than `stages.max_message_bytes`: refused before decoding.
    #[serde(default)]
    pub oversize: u64,
    /// Of a new body while the stage held `stages.max_bodies` bodies: refused.
    #[serde(default)]
    pub refused_bodies: u64,
    /// Bodies forgotten after `stages.forget_after_s` without a message (state freed).
    #[serde(default)]
    pub forgotten: u64,
    /// Inputs taken in but not served because a newer one of the same body was queued behind
    /// them: the stage was behind (predict: their poses still fill the window).
    #[serde(default)]
    pub superseded: u64,
}

/// What a stage says about itself on `anticipate/<site>/@health/<stage>/<instance>`. JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HealthMsg {
    pub stage: String,
    pub instance: String,
    pub stamp_s: f64,
    pub uptime_s: f64,
    pub counters: Counters,
    /// Bodies currently served.
    pub bodies: Vec<String>,
    /// Most recent problem per counter name.
    pub last_problem: BTreeMap<String, String>,
}

super::json_envelope!(HealthMsg, "anticipate/health", 1, decode);
