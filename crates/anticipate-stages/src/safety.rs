//! Safety: speed and separation monitoring over every body's latest forecast, with a fail-safe:
//! a stale forecast, or an upstream stage (capture, normalise, predict) whose liveliness token is
//! gone, gives an explicit stop instead of silence.

use anticipate_core::config::{PipelineConfig, SafetyConfig};
use anticipate_core::keys::Source;
use anticipate_core::messages::{BodySafety, ForecastMsg, SafetyMsg, WireMessage};
use anticipate_core::safety::{decide, predicted_speed_mps, separation_m, SafetyState};
use anticipate_core::skeleton::Skeleton;
use std::collections::{BTreeMap, BTreeSet};

/// Upstream stages whose tokens must be up for anything but a stop.
pub const UPSTREAM: [&str; 3] = ["capture", "normalise", "predict"];

struct Latest {
    stamp_s: f64,
    now_m: Skeleton,
    speed_mps: f64,
}

pub struct SafetyStage {
    cfg: SafetyConfig,
    bodies: BTreeMap<Source, Latest>,
    /// Live tokens: (stage, instance).
    alive: BTreeSet<(String, String)>,
}

impl SafetyStage {
    pub fn new(cfg: SafetyConfig) -> Self {
        Self { cfg, bodies: BTreeMap::new(), alive: BTreeSet::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        Self::new(cfg.safety.clone())
    }

    pub fn on_forecast(&mut self, f: &ForecastMsg) {
        let frames = f.path_m(None);
        let Some(now_m) = frames.first().copied() else { return };
        let speed_mps = predicted_speed_mps(&frames, f.dt_s, self.cfg.reaction_time_s + self.cfg.stopping_time_s);
        self.bodies.insert(f.source(), Latest { stamp_s: f.stamp_s, now_m, speed_mps });
    }

    /// The robot side's state: its speed and capsules replace the configured ones.
    pub fn on_robot(&mut self, payload: &[u8]) -> Result<(), (&'static str, String)> {
        let m = anticipate_core::messages::SceneRobotMsg::decode(payload).map_err(|e| (e.kind(), e.to_string()))?;
        self.cfg.robot_speed_mps = m.speed_mps;
        self.cfg.robot = m.capsules;
        Ok(())
    }

    pub fn token(&mut self, stage: &str, instance: &str, alive: bool) {
        let k = (stage.to_string(), instance.to_string());
        if alive {
            self.alive.insert(k);
        } else {
            self.alive.remove(&k);
        }
    }

    fn stop(&self, now_s: f64, reason: String, bodies: Vec<BodySafety>) -> SafetyMsg {
        let v = self.cfg.human_speed_bound_mps;
        SafetyMsg {
            stamp_s: now_s,
            state: SafetyState::Stop,
            speed_scale: 0.0,
            reason,
            min_separation_m: None,
            protective_distance_m: self.cfg.ssm().protective_distance_m(v),
            human_speed_mps: v,
            human_speed_source: "bound".into(),
            bodies,
        }
    }

    /// The state now: the worst over the bodies, or a stop when an input is missing or stale.
    pub fn evaluate(&mut self, now_s: f64) -> SafetyMsg {
        let forget = self.cfg.forget_after_s;
        self.bodies.retain(|_, l| now_s - l.stamp_s <= forget);
        let report: Vec<BodySafety> = self
            .bodies
            .iter()
            .map(|(s, l)| BodySafety {
                sensor: s.sensor.clone(),
                body: s.body.clone(),
                separation_m: separation_m(&l.now_m, self.cfg.body_radius_m, &self.cfg.robot),
                age_s: now_s - l.stamp_s,
            })
            .collect();
        let missing: Vec<&str> = UPSTREAM.into_iter().filter(|u| !self.alive.iter().any(|(s, _)| s == u)).collect();
        if !missing.is_empty() {
            return self.stop(now_s, format!("upstream stage not running: {}", missing.join(", ")), report);
        }
        if let Some(b) = report.iter().find(|b| b.age_s > self.cfg.deadline_s) {
            let reason = format!(
                "stale forecast for {}/{}: {:.3} s old (deadline {} s)",
                b.sensor, b.body, b.age_s, self.cfg.deadline_s
            );
            return self.stop(now_s, reason, report);
        }
        let ssm = self.cfg.ssm();
        let mut out = SafetyMsg {
            stamp_s: now_s,
            state: SafetyState::Clear,
            speed_scale: 1.0,
            reason: "no body tracked".into(),
            min_separation_m: None,
            protective_distance_m: ssm.protective_distance_m(0.0),
            human_speed_mps: 0.0,
            human_speed_source: "forecast".into(),
            bodies: Vec::new(),
        };
        for (b, l) in report.iter().zip(self.bodies.values()) {
            // A fresh forecast gives the human's speed; the 1.6 m/s bound is the fallback (stops).
            let v = l.speed_mps;
            let sp = ssm.protective_distance_m(v);
            let (state, scale) = decide(b.separation_m, sp, self.cfg.slow_margin_m);
            if scale < out.speed_scale || out.min_separation_m.is_none() {
                out.state = state;
                out.speed_scale = scale;
                out.protective_distance_m = sp;
                out.human_speed_mps = v;
                out.min_separation_m = Some(b.separation_m);
                out.reason = format!(
                    "{}/{}: separation {:.2} m, S_p {:.2} m at {:.2} m/s",
                    b.sensor, b.body, b.separation_m, sp, v
                );
            }
        }
        out.bodies = report;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::safety::Capsule;
    use anticipate_core::skeleton::JOINT_COUNT;

    fn forecast(stamp_s: f64, x: f32, vx: f32) -> ForecastMsg {
        let frames = 10;
        let mut mean = Vec::new();
        for k in 0..frames {
            for j in 0..JOINT_COUNT {
                mean.extend([x + vx * 0.1 * k as f32, 0.0, 0.5 + 0.1 * j as f32]);
            }
        }
        ForecastMsg {
            stamp_s,
            seq: 0,
            source_t_s: 0.0,
            sensor: "k".into(),
            body: "b".into(),
            frame: "world".into(),
            method: "t".into(),
            dt_s: 0.1,
            frames,
            variance_m2: vec![0.0; mean.len()],
            mean_m: mean,
            samples_m: vec![],
        }
    }

    fn stage() -> SafetyStage {
        let cfg = SafetyConfig {
            robot: vec![Capsule { a_world_m: [3.0, 0.0, 0.0], b_world_m: [3.0, 0.0, 2.0], radius_m: 0.1 }],
            ..Default::default()
        };
        let mut s = SafetyStage::new(cfg);
        for u in UPSTREAM {
            s.token(u, "i", true);
        }
        s
    }

    #[test]
    fn far_clear_near_stop_approaching_slows() {
        let mut s = stage();
        s.on_forecast(&forecast(10.0, 0.0, 0.0));
        let m = s.evaluate(10.05);
        assert_eq!(m.state, SafetyState::Clear, "{}", m.reason);
        s.on_forecast(&forecast(10.06, 2.5, 0.0));
        assert_eq!(s.evaluate(10.07).state, SafetyState::Stop);
        // 0.82 m from the robot: clear while still (S_p 0.32 m), a stop when predicted to walk
        // towards it at 1.5 m/s (S_p 0.92 m).
        s.on_forecast(&forecast(10.08, 2.0, 0.0));
        assert_eq!(s.evaluate(10.09).state, SafetyState::Clear);
        s.on_forecast(&forecast(10.10, 2.0, 1.5));
        let m = s.evaluate(10.11);
        assert_eq!(m.state, SafetyState::Stop, "{}", m.reason);
        assert!((m.human_speed_mps - 1.5).abs() < 1e-3);
        // 0.52 m, still: inside the slow-down margin.
        s.on_forecast(&forecast(10.12, 2.3, 0.0));
        let m = s.evaluate(10.13);
        assert_eq!(m.state, SafetyState::Slow, "{}", m.reason);
        assert!(m.speed_scale > 0.0 && m.speed_scale < 1.0);
    }

    #[test]
    fn the_robot_state_key_moves_and_speeds_up_the_robot() {
        use anticipate_core::messages::SceneRobotMsg;
        let mut s = stage();
        s.on_forecast(&forecast(10.0, 2.0, 0.0));
        assert_eq!(s.evaluate(10.01).state, SafetyState::Clear);
        // The same robot, now moving at 2 m/s: S_r = 0.2 m more, inside the slow-down margin.
        let fast =
            SceneRobotMsg { stamp_s: 10.0, frame: "world".into(), speed_mps: 2.0, capsules: s.cfg.robot.clone() };
        s.on_robot(&fast.encode()).unwrap();
        assert_eq!(s.evaluate(10.02).state, SafetyState::Slow);
        // Moved next to the person: a stop.
        let near = SceneRobotMsg {
            capsules: vec![Capsule { a_world_m: [2.2, 0.0, 0.0], b_world_m: [2.2, 0.0, 2.0], radius_m: 0.1 }],
            ..fast.clone()
        };
        s.on_robot(&near.encode()).unwrap();
        assert_eq!(s.evaluate(10.03).state, SafetyState::Stop);
        let bad = SceneRobotMsg { speed_mps: -1.0, ..fast };
        assert!(s.on_robot(&bad.encode()).is_err());
    }

    #[test]
    fn stale_input_or_missing_upstream_is_an_explicit_stop() {
        let mut s = stage();
        s.on_forecast(&forecast(10.0, 0.0, 0.0));
        let m = s.evaluate(10.2);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("stale"), "{}", m.reason);
        s.on_forecast(&forecast(10.25, 0.0, 0.0));
        assert_eq!(s.evaluate(10.26).state, SafetyState::Clear);
        s.token("predict", "i", false);
        let m = s.evaluate(10.27);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("predict"), "{}", m.reason);
    }
}
