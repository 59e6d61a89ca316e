//! The thin Zenoh adapter: subscribe to the stage's input stream, decode, drop what is stale,
//! step, publish; count every problem, say so in the log and on the stage's health key, and keep
//! serving. Also declares the stage's liveliness token.

use crate::capture::CaptureStage;
use crate::Stage;
use anticipate_bus::{
    declare_liveliness, now_s, put, put_raw, subscribe_stream, BusError, Received, RouterLink, Session,
};
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::keys::{Keys, Source};
use anticipate_core::messages::{Counters, HealthMsg, SkeletonMsg, WireMessage};
use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};
use tokio::sync::watch;

#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub keys: Keys,
    /// Distinguishes several processes serving the same stage.
    pub instance: String,
    pub max_age_s: f64,
    pub health_period_s: f64,
    /// Robot-facing stages report a body as stale past this (safety.deadline_s)…
    pub deadline_s: f64,
    /// …until it is forgotten (safety.forget_after_s).
    pub forget_after_s: f64,
    /// Whether the session has a router: puts without one are counted as undelivered.
    pub link: RouterLink,
}

impl ServeOptions {
    pub fn from_config(cfg: &PipelineConfig, instance: &str) -> Self {
        Self {
            keys: Keys::new(&cfg.site).expect("site validated with the config"),
            instance: instance.to_string(),
            max_age_s: cfg.stages.max_age_s,
            health_period_s: cfg.stages.health_period_s,
            deadline_s: cfg.safety.deadline_s,
            forget_after_s: cfg.safety.forget_after_s,
            link: RouterLink::always(),
        }
    }
}

/// Counters and the last problem of each kind, for the health key and the log.
pub struct Health {
    stage: StageKind,
    instance: String,
    started: Instant,
    pub counters: Counters,
    last_problem: BTreeMap<String, String>,
}

impl Health {
    pub fn new(stage: StageKind, instance: &str) -> Self {
        Self {
            stage,
            instance: instance.to_string(),
            started: Instant::now(),
            counters: Counters::default(),
            last_problem: BTreeMap::new(),
        }
    }

    /// Counts a problem and logs it: the first three of a kind, then at every power of ten,
    /// so a flood of garbage is visible without drowning the log.
    pub fn problem(&mut self, kind: &'static str, detail: String) {
        let c = match kind {
            "malformed" => &mut self.counters.malformed,
            "unsupported_version" => &mut self.counters.unsupported_version,
            "stale" => &mut self.counters.stale,
            _ => &mut self.counters.rejected,
        };
        *c += 1;
        let n = *c;
        if n <= 3 || is_power_of_ten(n) {
            tracing::warn!(stage = self.stage.as_str(), count = n, "{kind}: {detail}");
        }
        self.last_problem.insert(kind.to_string(), detail);
    }

    /// Counts the outcome of one put: published, undelivered (no router), or a failed put.
    pub fn sent(&mut self, r: Result<(), BusError>, link: &RouterLink) {
        match r {
            Ok(()) if link.is_up() => self.counters.published += 1,
            Ok(()) => self.counters.undelivered += 1,
            Err(e) => self.problem("rejected", e.to_string()),
        }
    }

    pub fn message(&self, bodies: Vec<String>) -> HealthMsg {
        HealthMsg {
            stage: self.stage.as_str().into(),
            instance: self.instance.clone(),
            stamp_s: now_s(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            counters: self.counters.clone(),
            bodies,
            last_problem: self.last_problem.clone(),
        }
    }

    pub async fn publish(&self, session: &Session, keys: &Keys, bodies: Vec<String>) {
        let key = keys.health(self.stage.as_str(), &self.instance);
        if let Err(e) = put_raw(session, &key, self.message(bodies).encode(), &HealthMsg::encoding()).await {
            tracing::warn!("{e}");
        }
    }
}

fn is_power_of_ten(mut n: u64) -> bool {
    while n >= 10 && n.is_multiple_of(10) {
        n /= 10;
    }
    n == 1
}

/// Decodes and checks one sample: key and payload must agree, and the message must be fresh.
pub struct Intake {
    keys: Keys,
    max_age_s: f64,
    last_stamp: HashMap<Source, f64>,
}

impl Intake {
    pub fn new(keys: Keys, max_age_s: f64) -> Self {
        Self { keys, max_age_s, last_stamp: HashMap::new() }
    }

    pub fn accept<M: WireMessage>(&mut self, r: &Received, now_s: f64) -> Result<M, (&'static str, String)> {
        let (key_src, _) = self.keys.parse(&r.key).map_err(|e| ("malformed", e))?;
        let m = M::decode(&r.payload).map_err(|e| (e.kind(), format!("on `{}`: {e}", r.key)))?;
        let src = m.source();
        if src != key_src {
            return Err(("malformed", format!("on `{}`: message says {}/{}", r.key, src.sensor, src.body)));
        }
        let stamp = m.stamp_s();
        let age = now_s - stamp;
        if !stamp.is_finite() || age > self.max_age_s {
            return Err(("stale", format!("on `{}`: {age:.3} s old (bound {} s)", r.key, self.max_age_s)));
        }
        if let Some(&last) = self.last_stamp.get(&src) {
            if stamp <= last {
                return Err(("stale", format!("on `{}`: stamp {stamp:.6} is not newer than {last:.6}", r.key)));
            }
        }
        self.last_stamp.insert(src, stamp);
        Ok(m)
    }

    /// Every body seen, with the stamp of its latest accepted message.
    pub fn last_stamps(&self) -> impl Iterator<Item = (&Source, f64)> {
        self.last_stamp.iter().map(|(s, t)| (s, *t))
    }
}

/// The most queued inputs taken at once: a tick of 60 people with room to catch up…
const MAX_BATCH: usize = 256;
/// …served in steps of this many.
pub const STEP_BATCH: usize = 8;

/// Serves a stage until `stop` turns true or the session closes.
pub async fn serve<S: Stage>(
    session: Session,
    opts: ServeOptions,
    mut stage: S,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    let kind = S::KIND.as_str();
    let sub = subscribe_stream(&session, &opts.keys, S::In::STREAM).await?;
    let scene = match S::SCENES.is_empty() {
        false => Some(anticipate_bus::subscribe(&session, &opts.keys.scene("*")).await?),
        true => None,
    };
    let mut watchdog = tokio::time::interval(Duration::from_secs_f64(opts.deadline_s / 2.0));
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let _token = declare_liveliness(&session, &opts.keys.liveliness(kind, &opts.instance)).await?;
    let mut health = Health::new(S::KIND, &opts.instance);
    let mut intake = Intake::new(opts.keys.clone(), opts.max_age_s);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    tracing::info!(stage = kind, instance = opts.instance, "serving {} → {}", S::In::STREAM, S::Out::STREAM);
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => health.publish(&session, &opts.keys, stage.bodies()).await,
            r = async {
                match &scene {
                    Some(s) => s.recv_async().await,
                    None => std::future::pending().await,
                }
            } => {
                let Ok(sample) = r else { break };
                let r = Received::from(sample);
                let name = r.key.rsplit('/').next().unwrap_or_default().to_string();
                if S::SCENES.contains(&name.as_str()) {
                    health.counters.received += 1;
                    if let Err((k, detail)) = stage.on_scene(&name, &r.payload) {
                        health.problem(k, format!("on `{}`: {detail}", r.key));
                    }
                }
            }
            _ = watchdog.tick() => {
                let now = now_s();
                let stale: Vec<(Source, f64)> = intake
                    .last_stamps()
                    .map(|(s, t)| (s.clone(), now - t))
                    .filter(|(_, age)| *age > opts.deadline_s && *age <= opts.forget_after_s)
                    .collect();
                for (src, age) in stale {
                    if let Some(out) = stage.stale_output(&src, now, age) {
                        health.sent(put(&session, &opts.keys, &out).await, &opts.link);
                    }
                }
            }
            r = sub.recv_async() => {
                let Ok(first) = r else { break };
                // Everything queued behind it goes in the same step: one batched pass for all
                // bodies of a tick, and under load the queue drains in fewer, larger steps
                // instead of falling behind.
                let queued = std::iter::from_fn(|| sub.try_recv().ok()).take(MAX_BATCH - 1);
                let mut batch = Vec::new();
                let now = now_s();
                for sample in std::iter::once(first).chain(queued) {
                    health.counters.received += 1;
                    match intake.accept::<S::In>(&Received::from(sample), now) {
                        Ok(m) => batch.push(m),
                        Err((k, detail)) => health.problem(k, detail),
                    }
                }
                if batch.is_empty() {
                    continue;
                }
                // Steps of STEP_BATCH inputs, each published before the next is computed: the
                // first bodies of a tick leave while the rest are computed (one AVX-512 tile is
                // 8 rows, so 8 bodies read each weight once, as many as a whole tick would).
                let mut batch = batch.into_iter().peekable();
                while batch.peek().is_some() {
                    let step: Vec<S::In> = batch.by_ref().take(STEP_BATCH).collect();
                    // A step is CPU work (a forecast, a voxel grid): off the async workers, so
                    // the other stages of the process (safety above all) keep their frame rate.
                    for r in tokio::task::block_in_place(|| stage.process_batch(step)) {
                        match r {
                            Ok(Some(out)) => health.sent(put(&session, &opts.keys, &out).await, &opts.link),
                            Ok(None) => {}
                            Err(reason) => health.problem("rejected", reason),
                        }
                    }
                }
            }
        }
    }
    health.publish(&session, &opts.keys, stage.bodies()).await;
    Ok(health)
}

/// Plays a capture source onto the skeleton keys at `speed` × its rate, until it ends (not
/// looping) or `stop` turns true.
pub async fn serve_capture(
    session: Session,
    opts: ServeOptions,
    mut stage: CaptureStage,
    speed: f64,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    let _token = declare_liveliness(&session, &opts.keys.liveliness("capture", &opts.instance)).await?;
    let mut health = Health::new(StageKind::Capture, &opts.instance);
    let mut frames = tokio::time::interval(Duration::from_secs_f64(stage.period_s() / speed));
    // A late tick is published late, not in a burst: a burst would look like a fast motion.
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    tracing::info!(stage = "capture", bodies = ?stage.bodies(), frames = stage.length(), speed, "replaying");
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => health.publish(&session, &opts.keys, stage.bodies()).await,
            _ = frames.tick() => {
                let Some(msgs) = stage.step(now_s()) else { break };
                for m in &msgs {
                    health.sent(put::<SkeletonMsg>(&session, &opts.keys, m).await, &opts.link);
                }
            }
        }
    }
    health.publish(&session, &opts.keys, stage.bodies()).await;
    Ok(health)
}

/// Serves the safety stage: skeletons (who is in view), forecasts, upstream liveliness and
/// heartbeats in, the site's safety state out once a frame — a stop when inputs are stale or an
/// upstream stage is gone or hung, never silence, never a blind "go".
pub async fn serve_safety(
    session: Session,
    opts: ServeOptions,
    mut stage: crate::safety::SafetyStage,
    frame_period_s: f64,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    use anticipate_core::keys::Stream;
    use anticipate_core::messages::{ForecastMsg, SafetyMsg};
    let forecasts = subscribe_stream(&session, &opts.keys, Stream::Forecast).await?;
    let skeletons = subscribe_stream(&session, &opts.keys, Stream::Skeleton).await?;
    // `@health` is a verbatim chunk: `**` above it would not match it, so it is named.
    let beats = anticipate_bus::subscribe(&session, &opts.keys.all_health()).await?;
    let tokens = anticipate_bus::subscribe_liveliness(&session, &opts.keys.all_liveliness()).await?;
    let robot_key = opts.keys.scene("robot");
    let robot = anticipate_bus::subscribe(&session, &robot_key).await?;
    let _token = declare_liveliness(&session, &opts.keys.liveliness("safety", &opts.instance)).await?;
    let mut health = Health::new(StageKind::Safety, &opts.instance);
    // Staleness is the stage's own business here: it turns into a stop, not a drop.
    let mut forecast_intake = Intake::new(opts.keys.clone(), f64::INFINITY);
    let mut skeleton_intake = Intake::new(opts.keys.clone(), f64::INFINITY);
    let mut frames = tokio::time::interval(Duration::from_secs_f64(frame_period_s));
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    let key = opts.keys.safety();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => health.publish(&session, &opts.keys, vec![]).await,
            _ = frames.tick() => {
                let m = stage.evaluate(now_s());
                health.sent(put_raw(&session, &key, m.encode(), &SafetyMsg::encoding()).await, &opts.link);
            }
            r = robot.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                if let Err((k, detail)) = stage.on_robot(&Received::from(sample).payload) {
                    health.problem(k, format!("on `{robot_key}`: {detail}"));
                }
            }
            r = tokens.recv_async() => {
                let Ok(sample) = r else { break };
                let k = sample.key_expr().as_str().to_string();
                match opts.keys.stage_instance(&k) {
                    Some((st, inst)) => {
                        let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                        tracing::info!(stage = st, instance = inst, alive, "upstream liveliness");
                        stage.token(&st, &inst, alive, now_s());
                    }
                    None => health.problem("malformed", format!("liveliness key `{k}`")),
                }
            }
            r = beats.recv_async() => {
                let Ok(sample) = r else { break };
                let k = sample.key_expr().as_str().to_string();
                // Arrival time, not the sender's stamp: a hung stage's last stamp is old on
                // any clock, and this needs no clock sync.
                match opts.keys.stage_instance(&k) {
                    Some((st, inst)) => stage.heartbeat(&st, &inst, now_s()),
                    None => health.problem("malformed", format!("health key `{k}`")),
                }
            }
            r = skeletons.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                match skeleton_intake.accept::<SkeletonMsg>(&Received::from(sample), now_s()) {
                    Ok(m) => stage.on_skeleton(&m),
                    Err((k, detail)) => health.problem(k, detail),
                }
            }
            r = forecasts.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                match forecast_intake.accept::<ForecastMsg>(&Received::from(sample), now_s()) {
                    Ok(f) => stage.on_forecast(&f),
                    Err((k, detail)) => health.problem(k, detail),
                }
            }
        }
    }
    health.publish(&session, &opts.keys, vec![]).await;
    Ok(health)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::skeleton::JOINT_COUNT;

    fn received(key: &str, payload: Vec<u8>) -> Received {
        Received { key: key.into(), encoding: String::new(), payload }
    }

    fn skel(stamp_s: f64, body: &str) -> SkeletonMsg {
        SkeletonMsg {
            stamp_s,
            seq: 0,
            source_t_s: 0.0,
            sensor: "k0".into(),
            body: body.into(),
            frame: "sensor/k0".into(),
            joints_m: [[0.0; 3]; JOINT_COUNT],
            confidence: [1.0; JOINT_COUNT],
        }
    }

    #[test]
    fn intake_sorts_problems_into_counters() {
        let keys = Keys::new("lab").unwrap();
        let mut intake = Intake::new(keys, 0.5);
        let key = "anticipate/lab/k0/b0/skeleton";
        assert!(intake.accept::<SkeletonMsg>(&received(key, skel(10.0, "b0").encode()), 10.1).is_ok());
        let e = intake.accept::<SkeletonMsg>(&received(key, b"garbage".to_vec()), 10.1).unwrap_err();
        assert_eq!(e.0, "malformed");
        let e = intake.accept::<SkeletonMsg>(&received(key, skel(10.05, "b0").encode()), 11.0).unwrap_err();
        assert_eq!(e.0, "stale", "{}", e.1);
        let e = intake.accept::<SkeletonMsg>(&received(key, skel(9.9, "b0").encode()), 10.1).unwrap_err();
        assert!(e.0 == "stale" && e.1.contains("not newer"), "{}", e.1);
        let e = intake.accept::<SkeletonMsg>(&received(key, skel(10.2, "b1").encode()), 10.3).unwrap_err();
        assert!(e.0 == "malformed" && e.1.contains("message says k0/b1"), "{}", e.1);
    }

    #[test]
    fn health_counts_every_problem() {
        let mut h = Health::new(StageKind::Normalise, "t");
        for _ in 0..12 {
            h.problem("malformed", "x".into());
        }
        h.problem("unsupported_version", "v2".into());
        assert_eq!(h.counters.malformed, 12);
        assert_eq!(h.counters.unsupported_version, 1);
        assert!(is_power_of_ten(100) && !is_power_of_ten(12));
    }
}
