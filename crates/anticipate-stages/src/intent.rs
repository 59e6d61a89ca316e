//! Intent: the reaching-target posterior of each body from its forecast (Eq. 6–7).

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::frames::WORLD;
use anticipate_core::intent::{ConfidenceTracker, Scoring, Target};
use anticipate_core::keys::{Source, Stream};
use anticipate_core::messages::{ForecastMsg, IntentMsg, SceneTargetsMsg, TargetProbability};
use anticipate_core::skeleton::Joint;
use std::collections::HashMap;

pub struct IntentStage {
    targets: Vec<Target>,
    joint: Joint,
    threshold: f64,
    scoring: Scoring,
    confidence: HashMap<Source, ConfidenceTracker>,
    input: Stream,
}

impl IntentStage {
    pub fn new(targets: Vec<Target>, joint: Joint, threshold: f64, scoring: Scoring) -> Self {
        Self { targets, joint, threshold, scoring, confidence: HashMap::new(), input: Stream::Forecast }
    }

    /// Reads `forecast_mean` (the mean forecasts predict sends ahead) instead of `forecast`:
    /// the same mean and variance, without waiting for every body's sampled futures.
    pub fn reading(mut self, input: Stream) -> Self {
        self.input = input;
        self
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let targets = cfg
            .targets
            .iter()
            .map(|t| Target { id: t.id.clone(), position_world_m: t.position_world_m, sigma_m: t.sigma_m })
            .collect();
        Self::new(targets, cfg.intent.joint, cfg.intent.confidence_threshold, cfg.intent.scoring())
            .reading(cfg.intent.input.stream())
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
        let p = self.scoring.posterior(&mean, &var, f.dt_s, &self.targets);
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
            stale_input_age_s: None,
        }))
    }

    fn input_stream(&self) -> Stream {
        self.input
    }

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.confidence.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.confidence.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }

    const SCENES: &'static [&'static str] = &["targets"];

    fn stale_output(&mut self, src: &Source, now_s: f64, age_s: f64) -> Option<IntentMsg> {
        self.confidence.remove(src);
        Some(IntentMsg {
            stamp_s: now_s,
            seq: 0,
            sensor: src.sensor.clone(),
            body: src.body.clone(),
            frame: WORLD.into(),
            joint: self.joint.name().into(),
            method: "stale".into(),
            targets: vec![],
            top: None,
            confident_since_s: None,
            stale_input_age_s: Some(age_s),
        })
    }

    /// A new target set replaces the old one; confidence restarts, since the posterior's
    /// alternatives changed.
    fn on_scene(&mut self, _name: &str, payload: &[u8]) -> Result<(), (&'static str, String)> {
        let targets = SceneTargetsMsg::decode_targets(payload).map_err(|e| (e.kind(), e.to_string()))?;
        tracing::info!(targets = ?targets.iter().map(|t| t.id.as_str()).collect::<Vec<_>>(), "scene targets");
        self.targets = targets;
        self.confidence.clear();
        Ok(())
    }
}

use anticipate_core::messages::WireMessage as _;

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::messages::{SceneTarget, SceneTargetsMsg};
    use anticipate_core::skeleton::JOINT_COUNT;

    fn forecast(x: f32) -> ForecastMsg {
        let n = 10 * JOINT_COUNT * 3;
        ForecastMsg {
            stamp_s: 1.0,
            seq: 1,
            source_t_s: 0.0,
            sensor: "k".into(),
            body: "b".into(),
            frame: WORLD.into(),
            method: "m".into(),
            dt_s: 0.1,
            frames: 10,
            mean_m: (0..n).map(|i| if i % 3 == 0 { x } else { 0.0 }).collect(),
            variance_m2: vec![0.01; n],
            samples_m: vec![],
        }
    }

    fn scene(targets: &[(&str, f64, f64)]) -> Vec<u8> {
        SceneTargetsMsg {
            stamp_s: 0.0,
            frame: WORLD.into(),
            targets: targets
                .iter()
                .map(|(id, x, s)| SceneTarget { id: id.to_string(), position_world_m: [*x, 0.0, 0.0], sigma_m: *s })
                .collect(),
        }
        .encode()
    }

    #[test]
    fn scene_sets_replace_targets_and_bad_sets_are_refused() {
        let mut st = IntentStage::new(
            vec![Target { id: "old".into(), position_world_m: [0.0; 3], sigma_m: 0.1 }],
            Joint::RHand,
            0.8,
            anticipate_core::intent::Scoring::PAPER,
        );
        assert_eq!(st.process(forecast(1.0)).unwrap().unwrap().targets.len(), 1);
        st.on_scene("targets", &scene(&[("a", -1.0, 0.1), ("b", 1.0, 0.1)])).unwrap();
        let i = st.process(forecast(1.0)).unwrap().unwrap();
        assert_eq!(i.top.unwrap().id, "b");
        let e = st.on_scene("targets", &scene(&[("a", -1.0, 0.1), ("a", 1.0, 0.1)])).unwrap_err();
        assert!(e.1.contains("used twice"), "{}", e.1);
        assert!(st.on_scene("targets", &scene(&[("c", 0.0, -1.0)])).is_err());
        assert_eq!(st.process(forecast(-1.0)).unwrap().unwrap().top.unwrap().id, "a", "the last good set stays");
        st.on_scene("targets", &scene(&[])).unwrap();
        assert!(st.process(forecast(0.0)).unwrap().unwrap().targets.is_empty(), "all targets gone");
    }
}
