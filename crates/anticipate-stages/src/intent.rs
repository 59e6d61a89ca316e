//! Intent: the reaching-target posterior of each body from its forecast (Eq. 6–7).

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::frames::WORLD;
use anticipate_core::intent::{log_scores, posterior, ConfidenceTracker, Target};
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, IntentMsg, SceneTargetsMsg, TargetProbability};
use anticipate_core::skeleton::Joint;
use std::collections::HashMap;

pub struct IntentStage {
    targets: Vec<Target>,
    joint: Joint,
    threshold: f64,
    confidence: HashMap<Source, ConfidenceTracker>,
}

impl IntentStage {
    pub fn new(targets: Vec<Target>, joint: Joint, threshold: f64) -> Self {
        Self { targets, joint, threshold, confidence: HashMap::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let targets = cfg
            .targets
            .iter()
            .map(|t| Target { id: t.id.clone(), position_world_m: t.position_world_m, sigma_m: t.sigma_m })
            .collect();
        Self::new(targets, cfg.intent.joint, cfg.intent.confidence_threshold)
    }
}

impl Stage for IntentStage {
    type In = ForecastMsg;
    type Out = IntentMsg;
    const KIND: StageKind = StageKind::Intent;

    fn process(&mut self, f: ForecastMsg) -> Result<Option<IntentMsg>, String> {
        if f.frame != WORLD {
            return Err(format!("forecast in frame `{}`, targets are in `{WORLD}`", f.frame));
        }
        let j = self.joint.index();
        let mean: Vec<[f64; 3]> = (0..f.frames).map(|k| f.mean_at(k, j)).collect();
        let var: Vec<[f64; 3]> = (0..f.frames).map(|k| f.variance_at(k, j)).collect();
        let p = posterior(&log_scores(&mean, &var, &self.targets));
        let targets: Vec<TargetProbability> = self
            .targets
            .iter()
            .zip(&p)
            .map(|(t, &probability)| TargetProbability { id: t.id.clone(), probability })
            .collect();
        let top = targets.iter().max_by(|a, b| a.probability.total_cmp(&b.probability)).cloned();
        let src = f.source();
        let confident_since_s = self.confidence.entry(src).or_default().update(
            top.as_ref().map(|t| (t.id.as_str(), t.probability)),
            self.threshold,
            f.stamp_s,
        );
        Ok(Some(IntentMsg {
            stamp_s: f.stamp_s,
            seq: f.seq,
            sensor: f.sensor,
            body: f.body,
            frame: WORLD.into(),
            joint: self.joint.name().into(),
            method: f.method,
            targets,
            top,
            confident_since_s,
        }))
    }

    fn bodies(&self) -> Vec<String> {
        self.confidence.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }

    const SCENE: Option<&'static str> = Some("targets");

    /// A new target set replaces the old one; confidence restarts, since the posterior's
    /// alternatives changed.
    fn on_scene(&mut self, payload: &[u8]) -> Result<(), (&'static str, String)> {
        let targets = SceneTargetsMsg::decode_targets(payload).map_err(|e| (e.kind(), e.to_string()))?;
        tracing::info!(targets = ?targets.iter().map(|t| t.id.as_str()).collect::<Vec<_>>(), "scene targets");
        self.targets = targets;
        self.confidence.clear();
        Ok(())
    }
}

use anticipate_core::messages::WireMessage as _;
