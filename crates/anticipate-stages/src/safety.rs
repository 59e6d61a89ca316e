//! Safety: speed and separation monitoring over every body in view, with a fail-safe that never
//! says "go" blindly.
//!
//! Who is in view comes from the skeleton stream, not from forecasts: a person is there from
//! their first skeleton on, long before predict has filled its window. Per body:
//! - a fresh forecast (within `safety.deadline_s`, and not older than the body's latest skeleton
//!   by more than that) gives the human's predicted speed;
//! - a body seen within the deadline without one is judged from its last seen pose with the
//!   standard's 1.6 m/s bound, and never at full speed (`safety.bound_max_speed_scale`);
//! - a body with no usable pose, or whose inputs are all older than the deadline, is a stop.
//!
//! A missing upstream stage (no liveliness token), or one whose heartbeat (its health message)
//! is older than `safety.heartbeat_timeout_s` — a hung process keeps its token until the lease —
//! is a stop for everyone.

use anticipate_core::config::{PipelineConfig, SafetyConfig};
use anticipate_core::frames::Rigid;
use anticipate_core::keys::Source;
use anticipate_core::messages::{BodySafety, ForecastMsg, SafetyMsg, SkeletonMsg, SpeedSource, WireMessage};
use anticipate_core::safety::{decide, predicted_speed_mps, separation_m, SafetyState};
use anticipate_core::skeleton::{skeleton_from_arrays, Skeleton};
use std::collections::{BTreeMap, BTreeSet};

/// Upstream stages whose tokens (and heartbeats) must be up for anything but a stop.
pub const UPSTREAM: [&str; 3] = ["capture", "normalise", "predict"];

struct Seen {
    stamp_s: f64,
    /// In the world frame; `None` when the skeleton cannot be placed (unknown sensor, NaN).
    world_m: Option<Skeleton>,
}

struct Predicted {
    /// Time of validity of the forecast's input skeleton.
    stamp_s: f64,
    now_m: Skeleton,
    speed_mps: f64,
}

#[derive(Default)]
struct Body {
    seen: Option<Seen>,
    predicted: Option<Predicted>,
}

impl Body {
    fn last_s(&self) -> f64 {
        let a = self.seen.as_ref().map_or(f64::NEG_INFINITY, |s| s.stamp_s);
        let b = self.predicted.as_ref().map_or(f64::NEG_INFINITY, |p| p.stamp_s);
        a.max(b)
    }
}

/// One body's verdict before the worst is taken.
struct Verdict {
    report: BodySafety,
    state: SafetyState,
    scale: f64,
    protective_m: f64,
    speed_mps: f64,
    reason: String,
}

pub struct SafetyStage {
    cfg: SafetyConfig,
    world_from_sensor: BTreeMap<String, Rigid>,
    bodies: BTreeMap<Source, Body>,
    /// Live tokens: (stage, instance).
    alive: BTreeSet<(String, String)>,
    /// Last heartbeat (health message, or the token's appearance) per (stage, instance).
    beats: BTreeMap<(String, String), f64>,
    /// When a body was last refused at the body bound: someone may be in view untracked.
    refused_s: Option<f64>,
}

impl SafetyStage {
    pub fn new(cfg: SafetyConfig, world_from_sensor: BTreeMap<String, Rigid>) -> Self {
        Self {
            cfg,
            world_from_sensor,
            bodies: BTreeMap::new(),
            alive: BTreeSet::new(),
            beats: BTreeMap::new(),
            refused_s: None,
        }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let w = cfg.sensors.iter().map(|(k, s)| (k.clone(), s.world_from_sensor.to_rigid())).collect();
        Self::new(cfg.safety.clone(), w)
    }

    pub fn on_skeleton(&mut self, m: &SkeletonMsg) {
        let world_m = self.world_from_sensor.get(&m.sensor).and_then(|w| {
            let s = w.apply_skeleton(&skeleton_from_arrays(&m.joints_m));
            s.iter().all(|p| p.iter().all(|v| v.is_finite())).then_some(s)
        });
        let src = m.source();
        self.bodies.entry(src).or_default().seen = Some(Seen { stamp_s: m.stamp_s, world_m });
    }

    pub fn on_forecast(&mut self, f: &ForecastMsg) {
        let frames = f.path_m(None);
        let Some(now_m) = frames.first().copied() else { return };
        let speed_mps = predicted_speed_mps(&frames, f.dt_s, self.cfg.reaction_time_s + self.cfg.stopping_time_s);
        self.bodies.entry(f.source()).or_default().predicted = Some(Predicted { stamp_s: f.stamp_s, now_m, speed_mps });
    }

    /// The robot side's state: its speed and capsules replace the configured ones.
    pub fn on_robot(&mut self, payload: &[u8]) -> Result<(), (&'static str, String)> {
        let m = anticipate_core::messages::SceneRobotMsg::decode(payload).map_err(|e| (e.kind(), e.to_string()))?;
        self.cfg.robot_speed_mps = m.speed_mps;
        self.cfg.robot = m.capsules;
        Ok(())
    }

    /// A liveliness token appeared (`alive`) or went away. Its appearance counts as a heartbeat,
    /// so a stage is not called hung before its first health message.
    pub fn token(&mut self, stage: &str, instance: &str, alive: bool, now_s: f64) {
        let k = (stage.to_string(), instance.to_string());
        if alive {
            let beat = self.beats.entry(k.clone()).or_insert(now_s);
            *beat = beat.max(now_s);
            self.alive.insert(k);
        } else {
            self.beats.remove(&k);
            self.alive.remove(&k);
        }
    }

    /// A body's message was refused at `stages.max_bodies`: a person may be in view that this
    /// stage does not track, so it says stop until `forget_after_s` after the last refusal.
    pub fn refused_body(&mut self, now_s: f64) {
        self.refused_s = Some(now_s);
    }

    /// A stage's health message arrived (the heartbeat of its serving loop).
    pub fn heartbeat(&mut self, stage: &str, instance: &str, now_s: f64) {
        self.beats.insert((stage.to_string(), instance.to_string()), now_s);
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
            human_speed_source: SpeedSource::Bound,
            bodies,
        }
    }

    /// Why the upstream is not fit to serve, if it is not: a stage without a token, or whose
    /// every instance's heartbeat is late.
    fn upstream_problem(&self, now_s: f64) -> Option<String> {
        let timeout = self.cfg.heartbeat_timeout_s;
        let mut missing = Vec::new();
        let mut hung = Vec::new();
        for u in UPSTREAM {
            let instances: Vec<&(String, String)> = self.alive.iter().filter(|(s, _)| s == u).collect();
            if instances.is_empty() {
                missing.push(u.to_string());
                continue;
            }
            let late = |k: &&(String, String)| self.beats.get(*k).is_none_or(|t| now_s - t > timeout);
            if instances.iter().all(late) {
                let worst = instances.iter().filter_map(|k| self.beats.get(*k)).fold(f64::INFINITY, |a, t| a.min(*t));
                hung.push(format!("{u} ({:.2} s without a heartbeat)", now_s - worst));
            }
        }
        match (missing.is_empty(), hung.is_empty()) {
            (true, true) => None,
            (false, _) => Some(format!("upstream stage not running: {}", missing.join(", "))),
            (true, false) => Some(format!("upstream stage not responding: {}", hung.join(", "))),
        }
    }

    fn judge(&self, src: &Source, b: &Body, now_s: f64) -> Verdict {
        let deadline = self.cfg.deadline_s;
        let ssm = self.cfg.ssm();
        let skeleton_age_s = b.seen.as_ref().map(|s| now_s - s.stamp_s);
        let forecast_age_s = b.predicted.as_ref().map(|p| now_s - p.stamp_s);
        let name = format!("{}/{}", src.sensor, src.body);
        // A forecast is fresh when it is young and not lagging behind what the sensor sees now.
        let fresh = b.predicted.as_ref().filter(|p| {
            now_s - p.stamp_s <= deadline && b.seen.as_ref().is_none_or(|s| s.stamp_s - p.stamp_s <= deadline)
        });
        let seen_now = b.seen.as_ref().filter(|s| now_s - s.stamp_s <= deadline);
        let report = |separation_m, source| BodySafety {
            sensor: src.sensor.clone(),
            body: src.body.clone(),
            separation_m,
            human_speed_source: source,
            forecast_age_s,
            skeleton_age_s,
        };
        let stop = |separation_m, reason: String| Verdict {
            report: report(separation_m, SpeedSource::Bound),
            state: SafetyState::Stop,
            scale: 0.0,
            protective_m: ssm.protective_distance_m(self.cfg.human_speed_bound_mps),
            speed_mps: self.cfg.human_speed_bound_mps,
            reason,
        };
        let fmt_age = |a: Option<f64>| a.map_or("none".to_string(), |a| format!("{a:.3} s old"));
        if let Some(p) = fresh {
            let sep = separation_m(&p.now_m, self.cfg.body_radius_m, &self.cfg.robot);
            let sp = ssm.protective_distance_m(p.speed_mps);
            let (state, scale) = decide(sep, sp, self.cfg.slow_margin_m);
            return Verdict {
                report: report(Some(sep), SpeedSource::Forecast),
                state,
                scale,
                protective_m: sp,
                speed_mps: p.speed_mps,
                reason: format!("{name}: separation {sep:.2} m, S_p {sp:.2} m at {:.2} m/s", p.speed_mps),
            };
        }
        match seen_now {
            Some(Seen { world_m: Some(pose), .. }) => {
                let v = self.cfg.human_speed_bound_mps;
                let sep = separation_m(pose, self.cfg.body_radius_m, &self.cfg.robot);
                let sp = ssm.protective_distance_m(v);
                let (state, scale) = decide(sep, sp, self.cfg.slow_margin_m);
                // In view without a forecast: never full speed, whatever the distance.
                let scale = scale.min(self.cfg.bound_max_speed_scale);
                let state = if state == SafetyState::Clear { SafetyState::Slow } else { state };
                Verdict {
                    report: report(Some(sep), SpeedSource::Bound),
                    state: if scale <= 0.0 { SafetyState::Stop } else { state },
                    scale,
                    protective_m: sp,
                    speed_mps: v,
                    reason: format!(
                        "{name}: in view without a fresh forecast ({}): separation {sep:.2} m, S_p {sp:.2} m at the {v} m/s bound",
                        fmt_age(forecast_age_s)
                    ),
                }
            }
            Some(Seen { world_m: None, .. }) => stop(
                None,
                format!("{name}: in view without a usable pose (no world_from_sensor, or non-finite joints)"),
            ),
            None => stop(
                None,
                format!(
                    "stale inputs for {name}: skeleton {}, forecast {} (deadline {deadline} s)",
                    fmt_age(skeleton_age_s),
                    fmt_age(forecast_age_s)
                ),
            ),
        }
    }

    /// The state now: the worst over the bodies, or a stop when an upstream stage is missing.
    pub fn evaluate(&mut self, now_s: f64) -> SafetyMsg {
        let forget = self.cfg.forget_after_s;
        self.bodies.retain(|_, b| now_s - b.last_s() <= forget);
        let verdicts: Vec<Verdict> = self.bodies.iter().map(|(s, b)| self.judge(s, b, now_s)).collect();
        let ssm = self.cfg.ssm();
        let mut out = SafetyMsg {
            stamp_s: now_s,
            state: SafetyState::Clear,
            speed_scale: 1.0,
            reason: "no body in view".into(),
            min_separation_m: None,
            protective_distance_m: ssm.protective_distance_m(0.0),
            human_speed_mps: 0.0,
            human_speed_source: SpeedSource::Forecast,
            bodies: Vec::new(),
        };
        let mut first = true;
        for v in &verdicts {
            if first || v.scale < out.speed_scale {
                out.state = v.state;
                out.speed_scale = v.scale;
                out.protective_distance_m = v.protective_m;
                out.human_speed_mps = v.speed_mps;
                out.human_speed_source = v.report.human_speed_source;
                out.reason = v.reason.clone();
                first = false;
            }
            if let Some(s) = v.report.separation_m {
                out.min_separation_m = Some(out.min_separation_m.map_or(s, |m: f64| m.min(s)));
            }
        }
        out.bodies = verdicts.into_iter().map(|v| v.report).collect();
        if let Some(reason) = self.upstream_problem(now_s) {
            return self.stop(now_s, reason, out.bodies);
        }
        if let Some(t) = self.refused_s.filter(|t| now_s - t <= forget) {
            let reason =
                format!("bodies refused at stages.max_bodies {:.2} s ago: someone may be in view untracked", now_s - t);
            return self.stop(now_s, reason, out.bodies);
        }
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

    fn skeleton(stamp_s: f64, sensor: &str, x: f64) -> SkeletonMsg {
        let mut joints_m = [[0.0; 3]; JOINT_COUNT];
        for (j, p) in joints_m.iter_mut().enumerate() {
            *p = [x, 0.0, 0.5 + 0.1 * j as f64];
        }
        SkeletonMsg {
            stamp_s,
            seq: 0,
            source_t_s: 0.0,
            sensor: sensor.into(),
            body: "b".into(),
            frame: format!("sensor/{sensor}"),
            joints_m,
            confidence: [1.0; JOINT_COUNT],
        }
    }

    fn stage() -> SafetyStage {
        let cfg = SafetyConfig {
            robot: vec![Capsule { a_world_m: [3.0, 0.0, 0.0], b_world_m: [3.0, 0.0, 2.0], radius_m: 0.1 }],
            ..Default::default()
        };
        let mut s = SafetyStage::new(cfg, BTreeMap::from([("k".to_string(), Rigid::identity())]));
        for u in UPSTREAM {
            s.token(u, "i", true, 0.0);
        }
        s
    }

    /// Heartbeats of every upstream stage at `now_s`.
    fn beat(s: &mut SafetyStage, now_s: f64) {
        for u in UPSTREAM {
            s.heartbeat(u, "i", now_s);
        }
    }

    #[test]
    fn a_body_refused_at_the_bound_is_a_stop_until_forgotten() {
        let mut s = stage();
        beat(&mut s, 10.0);
        assert_eq!(s.evaluate(10.0).state, SafetyState::Clear);
        s.refused_body(10.0);
        let m = s.evaluate(10.05);
        assert!(m.state == SafetyState::Stop && m.reason.contains("max_bodies"), "{}", m.reason);
        beat(&mut s, 12.5);
        let m = s.evaluate(12.5);
        assert_eq!(m.state, SafetyState::Clear, "{}", m.reason);
    }

    #[test]
    fn far_clear_near_stop_approaching_slows() {
        let mut s = stage();
        beat(&mut s, 10.0);
        s.on_forecast(&forecast(10.0, 0.0, 0.0));
        let m = s.evaluate(10.05);
        assert_eq!(m.state, SafetyState::Clear, "{}", m.reason);
        assert_eq!(m.human_speed_source, SpeedSource::Forecast);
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
        beat(&mut s, 10.0);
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
        beat(&mut s, 10.0);
        s.on_forecast(&forecast(10.0, 0.0, 0.0));
        let m = s.evaluate(10.2);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("stale"), "{}", m.reason);
        beat(&mut s, 10.25);
        s.on_forecast(&forecast(10.25, 0.0, 0.0));
        assert_eq!(s.evaluate(10.26).state, SafetyState::Clear);
        s.token("predict", "i", false, 10.265);
        let m = s.evaluate(10.27);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("predict"), "{}", m.reason);
    }

    #[test]
    fn a_person_in_view_without_a_forecast_is_never_full_speed() {
        let mut s = stage();
        beat(&mut s, 10.0);
        // Far from the robot (3 m): the bound says clear, the cap says slow.
        s.on_skeleton(&skeleton(10.0, "k", 0.0));
        let m = s.evaluate(10.03);
        assert_eq!(m.state, SafetyState::Slow, "{}", m.reason);
        assert!(m.speed_scale <= s.cfg.bound_max_speed_scale + 1e-12, "{}", m.speed_scale);
        assert_eq!(m.human_speed_source, SpeedSource::Bound);
        assert_eq!(m.bodies[0].human_speed_source, SpeedSource::Bound);
        assert!((m.human_speed_mps - 1.6).abs() < 1e-12);
        // Within reach of the robot at 1.6 m/s (0.6 m; S_p 0.88 m): a stop.
        s.on_skeleton(&skeleton(10.04, "k", 2.2));
        assert_eq!(s.evaluate(10.05).state, SafetyState::Stop);
        // A fresh forecast takes over.
        s.on_skeleton(&skeleton(10.06, "k", 0.0));
        s.on_forecast(&forecast(10.06, 0.0, 0.0));
        let m = s.evaluate(10.07);
        assert_eq!((m.state, m.human_speed_source), (SafetyState::Clear, SpeedSource::Forecast), "{}", m.reason);
        // The forecast falls behind the sensor by more than the deadline (predict lagging or
        // restarting): the bound again — also when this host's clock runs behind the capture
        // host's, so the forecast itself looks young (0.06 s).
        s.on_skeleton(&skeleton(10.17, "k", 0.0));
        let m = s.evaluate(10.12);
        assert_eq!((m.state, m.human_speed_source), (SafetyState::Slow, SpeedSource::Bound), "{}", m.reason);
        assert!(m.reason.contains("without a fresh forecast"), "{}", m.reason);
    }

    #[test]
    fn a_body_without_a_usable_pose_or_fresh_input_is_a_stop() {
        let mut s = stage();
        beat(&mut s, 10.0);
        // A sensor without world_from_sensor: the body cannot be placed.
        s.on_skeleton(&skeleton(10.0, "unknown", 0.0));
        let m = s.evaluate(10.01);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("usable pose"), "{}", m.reason);
        let mut s = stage();
        beat(&mut s, 10.0);
        let mut nan = skeleton(10.0, "k", 0.0);
        nan.joints_m[7][0] = f64::NAN;
        s.on_skeleton(&nan);
        assert_eq!(s.evaluate(10.01).state, SafetyState::Stop);
        // Every input of a known body older than the deadline: a stop until it is forgotten.
        let mut s = stage();
        beat(&mut s, 10.0);
        s.on_skeleton(&skeleton(10.0, "k", 0.0));
        beat(&mut s, 10.5);
        let m = s.evaluate(10.5);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("stale inputs"), "{}", m.reason);
        beat(&mut s, 12.5);
        let m = s.evaluate(12.5);
        assert_eq!((m.state, m.bodies.len()), (SafetyState::Clear, 0), "{}", m.reason);
    }

    #[test]
    fn a_hung_upstream_stage_is_a_stop_until_its_heartbeat_returns() {
        let mut s = stage();
        let timeout = s.cfg.heartbeat_timeout_s;
        beat(&mut s, 10.0);
        s.on_forecast(&forecast(10.0, 0.0, 0.0));
        assert_eq!(s.evaluate(10.05).state, SafetyState::Clear);
        // Capture and predict beat on, normalise does not (stopped: its token stays).
        for t in [10.0 + timeout / 2.0, 10.0 + timeout] {
            s.heartbeat("capture", "i", t);
            s.heartbeat("predict", "i", t);
        }
        let now = 10.0 + timeout + 0.01;
        s.on_forecast(&forecast(now, 0.0, 0.0));
        let m = s.evaluate(now);
        assert_eq!(m.state, SafetyState::Stop);
        assert!(m.reason.contains("not responding: normalise"), "{}", m.reason);
        // A second, healthy instance of normalise is enough.
        s.token("normalise", "j", true, now);
        assert_eq!(s.evaluate(now + 0.01).state, SafetyState::Clear);
        s.token("normalise", "j", false, now + 0.02);
        s.heartbeat("normalise", "i", now + 0.02);
        s.on_forecast(&forecast(now + 0.02, 0.0, 0.0));
        assert_eq!(s.evaluate(now + 0.03).state, SafetyState::Clear);
    }
}
