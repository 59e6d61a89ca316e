//! The thin Zenoh adapter: subscribe to the stage's input stream, decode, drop what is stale,
//! step, publish; count every problem, say so in the log and on the stage's health key, and keep
//! serving. Also declares the stage's liveliness token.

use crate::capture::CaptureStage;
use crate::Stage;
use anticipate_bus::{
    declare_liveliness, now_s, put, put_on, put_raw, put_variant, subscribe_stream, BusError, Received, RouterLink,
    Session,
};
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::keys::{Keys, Source, Stream};
use anticipate_core::messages::{Counters, HealthMsg, Port, SkeletonMsg, StageInfoMsg, WireMessage};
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
    /// Bounds on what one stage holds and takes in.
    pub limits: Limits,
    /// A shadow candidate's variant: its outputs go to `…/<stream>/<variant>` (predict).
    pub output_variant: Option<String>,
    /// The forecast variant a forecast-consuming stage starts on (None: the live key).
    pub forecast_variant: Option<String>,
}

/// What bounds a stage's memory whatever arrives: bodies held, how long a silent one is kept,
/// and the largest message decoded (`[stages]`).
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub max_bodies: usize,
    pub forget_after_s: f64,
    pub max_message_bytes: usize,
}

impl Limits {
    pub fn from_config(cfg: &PipelineConfig) -> Self {
        Self {
            max_bodies: cfg.stages.max_bodies,
            forget_after_s: cfg.stages.forget_after_s,
            max_message_bytes: cfg.stages.max_message_bytes,
        }
    }

    /// A payload larger than `max_message_bytes` is refused before it is decoded.
    pub fn check_size(&self, key: &str, payload: &[u8]) -> Result<(), (&'static str, String)> {
        if payload.len() > self.max_message_bytes {
            return Err((
                "oversize",
                format!(
                    "on `{key}`: {} bytes (bound stages.max_message_bytes = {})",
                    payload.len(),
                    self.max_message_bytes
                ),
            ));
        }
        Ok(())
    }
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
            limits: Limits::from_config(cfg),
            output_variant: None,
            forecast_variant: cfg.stages.forecast_variant.clone(),
        }
    }
}

/// Counters and the last problem of each kind, for the health key and the log.
pub struct Health {
    /// The stage's name in logs and on the health key (a tool such as compare has its own).
    stage: &'static str,
    instance: String,
    started: Instant,
    pub counters: Counters,
    last_problem: BTreeMap<String, String>,
}

impl Health {
    pub fn new(stage: StageKind, instance: &str) -> Self {
        Self::named(stage.as_str(), instance)
    }

    /// Health of a process that is not a pipeline stage (`anticipate compare`).
    pub fn named(stage: &'static str, instance: &str) -> Self {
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
            "overload" => &mut self.counters.overload,
            "oversize" => &mut self.counters.oversize,
            "refused_bodies" => &mut self.counters.refused_bodies,
            "superseded" => &mut self.counters.superseded,
            _ => &mut self.counters.rejected,
        };
        *c += 1;
        let n = *c;
        if n <= 3 || is_power_of_ten(n) {
            tracing::warn!(stage = self.stage, count = n, "{kind}: {detail}");
        }
        self.last_problem.insert(kind.to_string(), detail);
    }

    /// Counts the inputs a stage that is behind did not serve, a newer one of their body being
    /// queued ([`crate::Stage::supersede`]).
    pub fn superseded(&mut self, n: u64) {
        if n > 0 {
            self.counters.superseded += n - 1;
            self.problem(
                "superseded",
                format!("{n} queued inputs not served: a newer one of each body was queued (behind)"),
            );
        }
    }

    /// Counts the items a full queue dropped (a subscription's or a queryable's, taken from its
    /// [`anticipate_bus::Handoff`]).
    pub fn overflow(&mut self, dropped: u64) {
        if dropped > 0 {
            self.counters.overload += dropped - 1;
            self.problem("overload", format!("{dropped} dropped: a queue was full"));
        }
    }

    /// Bodies forgotten (their state freed) after `forget_after_s` without a message.
    pub fn forgot(&mut self, sources: &[Source], idle_s: f64) {
        if sources.is_empty() {
            return;
        }
        let before = self.counters.forgotten;
        self.counters.forgotten += sources.len() as u64;
        // Logged like problems: the first few, then at powers of ten.
        if before < 3 || (before + 1..=self.counters.forgotten).any(is_power_of_ten) {
            let s = &sources[0];
            tracing::info!(
                stage = self.stage,
                count = self.counters.forgotten,
                "forgot {} bod{} silent for over {idle_s} s (e.g. {}/{})",
                sources.len(),
                if sources.len() == 1 { "y" } else { "ies" },
                s.sensor,
                s.body
            );
        }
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
            stage: self.stage.into(),
            instance: self.instance.clone(),
            stamp_s: now_s(),
            uptime_s: self.started.elapsed().as_secs_f64(),
            counters: self.counters.clone(),
            bodies,
            last_problem: self.last_problem.clone(),
        }
    }

    pub async fn publish(&self, session: &Session, keys: &Keys, bodies: Vec<String>) {
        let key = keys.health(self.stage, &self.instance);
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

/// Decodes and checks one sample: bounded in size, key and payload must agree, the message must
/// be fresh, and a new body must fit under the body bound.
pub struct Intake {
    keys: Keys,
    max_age_s: f64,
    limits: Limits,
    last_stamp: HashMap<Source, f64>,
}

impl Intake {
    pub fn new(keys: Keys, max_age_s: f64, limits: Limits) -> Self {
        Self { keys, max_age_s, limits, last_stamp: HashMap::new() }
    }

    pub fn accept<M: WireMessage>(&mut self, r: &Received, now_s: f64) -> Result<M, (&'static str, String)> {
        self.limits.check_size(&r.key, &r.payload)?;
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
        match self.last_stamp.get(&src) {
            Some(&last) if stamp <= last => {
                return Err(("stale", format!("on `{}`: stamp {stamp:.6} is not newer than {last:.6}", r.key)));
            }
            None if self.last_stamp.len() >= self.limits.max_bodies => {
                return Err((
                    "refused_bodies",
                    format!(
                        "on `{}`: a new body while {} are held (stages.max_bodies); bodies are forgotten after {} s without a message",
                        r.key, self.limits.max_bodies, self.limits.forget_after_s
                    ),
                ));
            }
            _ => {}
        }
        self.last_stamp.insert(src, stamp);
        Ok(m)
    }

    /// Every body seen, with the stamp of its latest accepted message.
    pub fn last_stamps(&self) -> impl Iterator<Item = (&Source, f64)> {
        self.last_stamp.iter().map(|(s, t)| (s, *t))
    }

    /// Forgets the bodies whose latest message is older than `forget_after_s` (or whose stamp
    /// is in the future by more than that: a clock that jumped) and returns them, for the stage
    /// to free their state.
    pub fn forget_idle(&mut self, now_s: f64) -> Vec<Source> {
        let bound = self.limits.forget_after_s;
        let idle: Vec<Source> =
            self.last_stamp.iter().filter(|(_, t)| (now_s - **t).abs() > bound).map(|(s, _)| s.clone()).collect();
        for s in &idle {
            self.last_stamp.remove(s);
        }
        idle
    }
}

/// What a stage says it is on its `@stages` key: the answer `anticipate status` lists.
#[derive(Debug, Clone)]
pub struct About {
    pub inputs: Vec<Port>,
    pub scenes: Vec<Port>,
    pub outputs: Vec<Port>,
    pub predictor: Option<String>,
    pub model_hash: Option<String>,
    pub variant: Option<String>,
}

impl About {
    pub fn new(inputs: Vec<Port>, outputs: Vec<Port>) -> Self {
        Self { inputs, scenes: vec![], outputs, predictor: None, model_hash: None, variant: None }
    }
    pub fn port<M: WireMessage>(key: String) -> Port {
        Port { key, schema: M::SCHEMA.to_string(), version: M::VERSION }
    }
    /// A scene key and the message on it.
    pub fn scene(keys: &Keys, name: &str) -> Port {
        use anticipate_core::messages::{SceneRobotMsg, SceneTargetsMsg, SceneVariantMsg, SceneZonesMsg};
        let (schema, version) = match name {
            "targets" => (SceneTargetsMsg::SCHEMA, SceneTargetsMsg::VERSION),
            "zones" => (SceneZonesMsg::SCHEMA, SceneZonesMsg::VERSION),
            "robot" => (SceneRobotMsg::SCHEMA, SceneRobotMsg::VERSION),
            _ => (SceneVariantMsg::SCHEMA, SceneVariantMsg::VERSION),
        };
        Port { key: keys.scene(name), schema: schema.to_string(), version }
    }
}

/// Answers queries on the stage's `@stages` key (the same key as its liveliness token, in the
/// data space) with a [`StageInfoMsg`].
pub struct Discovery {
    key: String,
    stage: StageKind,
    about: About,
    host: String,
    queries: anticipate_bus::Queries,
}

impl Discovery {
    pub async fn declare(
        session: &Session,
        opts: &ServeOptions,
        stage: StageKind,
        about: About,
    ) -> Result<Self, BusError> {
        let key = opts.keys.liveliness(stage.as_str(), &opts.instance);
        let queries = anticipate_bus::queryable(session, &key).await?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        Ok(Self { key, stage, about, host, queries })
    }

    pub fn info(&self, health: &Health, consuming: Option<&str>) -> StageInfoMsg {
        let a = &self.about;
        let h = health.message(vec![]);
        StageInfoMsg {
            stage: self.stage.as_str().to_string(),
            instance: h.instance,
            version: env!("CARGO_PKG_VERSION").to_string(),
            host: self.host.clone(),
            pid: std::process::id(),
            uptime_s: h.uptime_s,
            inputs: a.inputs.clone(),
            scenes: a.scenes.clone(),
            outputs: a.outputs.clone(),
            predictor: a.predictor.clone(),
            model_hash: a.model_hash.clone(),
            variant: a.variant.clone(),
            consuming: consuming.map(str::to_string),
            counters: h.counters,
        }
    }

    /// The next query (pending forever once the queryable is gone).
    pub async fn next(&self) -> Option<zenoh::query::Query> {
        self.queries.recv_async().await.ok()
    }

    pub async fn answer(&self, q: Option<zenoh::query::Query>, health: &mut Health, consuming: Option<&str>) {
        let Some(q) = q else { return };
        health.overflow(self.queries.take_overflowed());
        let m = self.info(health, consuming);
        if let Err(e) = anticipate_bus::reply(&q, &self.key, m.encode(), &StageInfoMsg::encoding()).await {
            tracing::warn!("{e}");
        }
    }
}

/// A stage's input subscription, switchable at run time between the live key and a shadow
/// variant's (`scene/variant`, `anticipate promote`). The old subscription is kept, and served,
/// until the first sample arrives on the new one, so the switch waits neither for the new
/// declaration to reach the router nor for anything else; a frame that comes on both is taken
/// once (the intake refuses a stamp that is not newer).
pub struct Feed {
    stream: Stream,
    variant: Option<String>,
    sub: anticipate_bus::Subscription,
    /// The subscription being switched to, and its variant.
    next: Option<(anticipate_bus::Subscription, Option<String>)>,
    /// What the subscription replaced by a switch had dropped and not yet been counted.
    dropped: u64,
}

impl Feed {
    pub async fn open(
        session: &Session,
        keys: &Keys,
        stream: Stream,
        variant: Option<String>,
    ) -> Result<Self, BusError> {
        let sub = anticipate_bus::subscribe(session, &keys.all_variant(stream, variant.as_deref())).await?;
        Ok(Self { stream, variant, sub, next: None, dropped: 0 })
    }

    /// Starts switching to `variant`; false when it is already the one consumed (or coming).
    pub async fn select(&mut self, session: &Session, keys: &Keys, variant: Option<String>) -> Result<bool, BusError> {
        let coming = self.next.as_ref().map(|(_, v)| v);
        if coming.map_or(variant == self.variant, |v| *v == variant) {
            return Ok(false);
        }
        if variant == self.variant {
            // Back before the switch completed.
            self.next = None;
            return Ok(true);
        }
        let sub = anticipate_bus::subscribe(session, &keys.all_variant(self.stream, variant.as_deref())).await?;
        tracing::info!(
            "switching {} from variant {} to {}",
            self.stream,
            self.variant.as_deref().unwrap_or("live"),
            variant.as_deref().unwrap_or("live")
        );
        self.next = Some((sub, variant));
        Ok(true)
    }

    /// The variant consumed now.
    pub fn variant(&self) -> Option<&str> {
        self.variant.as_deref()
    }

    /// The switch completes with the new subscription's first sample.
    fn complete(&mut self) {
        if let Some((sub, variant)) = self.next.take() {
            tracing::info!("now consuming {} variant {}", self.stream, variant.as_deref().unwrap_or("live"));
            self.dropped += self.sub.take_overflowed();
            self.sub = sub;
            self.variant = variant;
        }
    }

    pub async fn recv(&mut self) -> Result<anticipate_bus::BusSample, flume::RecvError> {
        let got_next = match &self.next {
            Some((next, _)) => tokio::select! {
                biased;
                r = next.recv_async() => Some(r),
                r = self.sub.recv_async() => return r,
            },
            None => None,
        };
        match got_next {
            Some(r) => {
                self.complete();
                r
            }
            None => self.sub.recv_async().await,
        }
    }

    pub fn try_recv(&mut self) -> Option<anticipate_bus::BusSample> {
        if let Some(s) = self.next.as_ref().and_then(|(n, _)| n.try_recv().ok()) {
            self.complete();
            return Some(s);
        }
        self.sub.try_recv().ok()
    }

    /// What the queues dropped: the current one, the one switched to, the one replaced.
    pub fn take_overflowed(&mut self) -> u64 {
        let next = self.next.as_ref().map_or(0, |(n, _)| n.take_overflowed());
        self.sub.take_overflowed() + next + std::mem::take(&mut self.dropped)
    }
}

/// The forecast variant a starting stage takes up: the one its running neighbours consume, when
/// every forecast consumer that answers on `@stages` agrees (a promotion outlives a restart);
/// otherwise `configured` (`stages.forecast_variant`).
pub async fn neighbours_variant(session: &Session, keys: &Keys, configured: Option<String>) -> Option<String> {
    let asked = session.get(keys.all_liveliness()).timeout(Duration::from_millis(500)).await;
    let Ok(replies) = asked else { return configured };
    let mut seen: std::collections::BTreeSet<Option<String>> = Default::default();
    while let Ok(r) = replies.recv_async().await {
        let Ok(sample) = r.result() else { continue };
        let Ok(info) = StageInfoMsg::decode(&sample.payload().to_bytes()) else { continue };
        if info.inputs.iter().any(|p| p.schema == anticipate_core::messages::ForecastMsg::SCHEMA) {
            seen.insert(info.consuming);
        }
    }
    match seen.len() {
        1 => {
            let v = seen.into_iter().next().flatten();
            if v != configured {
                tracing::info!(
                    "starting on forecast variant {} as the running stages do (stages.forecast_variant: {})",
                    v.as_deref().unwrap_or("live"),
                    configured.as_deref().unwrap_or("live")
                );
            }
            v
        }
        0 => configured,
        _ => {
            tracing::warn!(
                "running stages consume different forecast variants {seen:?}; starting on stages.forecast_variant"
            );
            configured
        }
    }
}

/// A `scene/variant` message: switches the feed, or counts why not.
pub async fn on_variant(
    session: &Session,
    keys: &Keys,
    feed: &mut Feed,
    health: &mut Health,
    payload: &[u8],
) -> Result<(), BusError> {
    match anticipate_core::messages::SceneVariantMsg::decode(payload) {
        Ok(m) => {
            feed.select(session, keys, m.forecast).await?;
        }
        Err(e) => health.problem(e.kind(), format!("on `{}`: {e}", keys.scene("variant"))),
    }
    Ok(())
}

/// The most queued inputs taken at once: a tick of 60 people with room to catch up…
const MAX_BATCH: usize = 256;
/// …served in steps of this many.
pub const STEP_BATCH: usize = 8;
/// With the means sent ahead, a sampled step no longer holds back intent, only the means of
/// the poses that arrive during it: shorter steps (their sample rows still fill the kernel's
/// tiles). At 30 people, alternating with 8: capture → intent p50 16 against 18 ms, p99 27
/// against 38 ms (README, "Mean forecasts first").
pub const AHEAD_STEP_BATCH: usize = 2;

/// `first` (if any) and everything queued behind it (up to `MAX_BATCH`), decoded and checked;
/// what is refused is counted on `health`.
fn accept_queued<S: Stage>(
    first: Option<anticipate_bus::BusSample>,
    sub: &mut Feed,
    intake: &mut Intake,
    health: &mut Health,
) -> Vec<S::In> {
    let room = MAX_BATCH - usize::from(first.is_some());
    let queued: Vec<_> = first.into_iter().chain(std::iter::from_fn(|| sub.try_recv()).take(room)).collect();
    let now = now_s();
    let mut batch = Vec::with_capacity(queued.len());
    for sample in queued {
        health.counters.received += 1;
        match intake.accept::<S::In>(&Received::from(sample), now) {
            Ok(m) => batch.push(m),
            Err((k, detail)) => health.problem(k, detail),
        }
    }
    batch
}

/// Serves a stage until `stop` turns true or the session closes.
pub async fn serve<S: Stage>(
    session: Session,
    opts: ServeOptions,
    mut stage: S,
    mut stop: watch::Receiver<bool>,
) -> Result<Health, BusError> {
    let kind = S::KIND.as_str();
    // A stage that consumes forecasts can be switched to a shadow candidate's (scene/variant).
    let input = stage.input_stream();
    let switchable = matches!(input, Stream::Forecast | Stream::ForecastMean);
    let start_variant =
        if switchable { neighbours_variant(&session, &opts.keys, opts.forecast_variant.clone()).await } else { None };
    let mut sub = Feed::open(&session, &opts.keys, input, start_variant).await?;
    let scene = match S::SCENES.is_empty() && !switchable {
        false => Some(anticipate_bus::subscribe(&session, &opts.keys.scene("*")).await?),
        true => None,
    };
    let mut watchdog = tokio::time::interval(Duration::from_secs_f64(opts.deadline_s / 2.0));
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let _token = declare_liveliness(&session, &opts.keys.liveliness(kind, &opts.instance)).await?;
    let variant = opts.output_variant.as_deref();
    let outputs = std::iter::once(S::Out::STREAM).chain(stage.ahead_stream());
    let mut about = About::new(
        vec![About::port::<S::In>(opts.keys.all(input))],
        outputs.map(|o| About::port::<S::Out>(opts.keys.all_variant(o, variant))).collect(),
    );
    about.scenes = S::SCENES.iter().map(|n| About::scene(&opts.keys, n)).collect();
    if switchable {
        about.scenes.push(About::scene(&opts.keys, "variant"));
    }
    (about.predictor, about.model_hash) = stage.predictor();
    about.variant = opts.output_variant.clone();
    let discovery = Discovery::declare(&session, &opts, S::KIND, about).await?;
    let mut health = Health::new(S::KIND, &opts.instance);
    let mut intake = Intake::new(opts.keys.clone(), opts.max_age_s, opts.limits);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    tracing::info!(stage = kind, instance = opts.instance, "serving {} → {}", S::In::STREAM, S::Out::STREAM);
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => health.publish(&session, &opts.keys, stage.bodies()).await,
            q = discovery.next() => discovery.answer(q, &mut health, if switchable { sub.variant() } else { None }).await,
            r = async {
                match &scene {
                    Some(s) => s.recv_async().await,
                    None => std::future::pending().await,
                }
            } => {
                let Ok(sample) = r else { break };
                let r = Received::from(sample);
                let name = r.key.rsplit('/').next().unwrap_or_default().to_string();
                if switchable && name == "variant" {
                    health.counters.received += 1;
                    on_variant(&session, &opts.keys, &mut sub, &mut health, &r.payload).await?;
                } else if S::SCENES.contains(&name.as_str()) {
                    health.counters.received += 1;
                    let taken = opts.limits.check_size(&r.key, &r.payload).and_then(|()| {
                        stage.on_scene(&name, &r.payload).map_err(|(k, detail)| (k, format!("on `{}`: {detail}", r.key)))
                    });
                    if let Err((k, detail)) = taken {
                        health.problem(k, detail);
                    }
                }
            }
            _ = watchdog.tick() => {
                let now = now_s();
                let idle = intake.forget_idle(now);
                for src in &idle {
                    stage.forget(src);
                }
                health.forgot(&idle, opts.limits.forget_after_s);
                health.overflow(sub.take_overflowed() + scene.as_ref().map_or(0, |s| s.take_overflowed()));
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
            r = sub.recv() => {
                let Ok(first) = r else { break };
                // Everything queued behind it goes in the same step: one batched pass for all
                // bodies of a tick, and under load the queue drains in fewer, larger steps
                // instead of falling behind.
                let mut queue = accept_queued::<S>(Some(first), &mut sub, &mut intake, &mut health);
                let superseded = stage.supersede(&mut queue);
                health.superseded(superseded);
                if queue.is_empty() {
                    continue;
                }
                let ahead = stage.ahead_stream();
                if let Some(stream) = ahead {
                    for out in tokio::task::block_in_place(|| stage.ahead(&queue)) {
                        health.sent(put_on(&session, &opts.keys, &out, stream, variant).await, &opts.link);
                    }
                }
                // Steps of STEP_BATCH inputs (AHEAD_STEP_BATCH with the means sent ahead), each
                // published before the next is computed: the first bodies of a tick leave while
                // the rest are computed (one AVX-512 tile is 8 rows, so 8 bodies read each weight
                // once, as many as a whole tick would).
                let step_len = if ahead.is_some() { AHEAD_STEP_BATCH } else { STEP_BATCH };
                while !queue.is_empty() {
                    let step: Vec<S::In> = queue.drain(..step_len.min(queue.len())).collect();
                    // A step is CPU work (a forecast, a voxel grid): off the async workers, so
                    // the other stages of the process (safety above all) keep their frame rate.
                    for r in tokio::task::block_in_place(|| stage.process_batch(step)) {
                        match r {
                            Ok(Some(out)) => health.sent(
                                put_variant(&session, &opts.keys, &out, variant).await,
                                &opts.link,
                            ),
                            Ok(None) => {}
                            Err(reason) => health.problem("rejected", reason),
                        }
                    }
                    // What came in meanwhile gets its outputs ahead before the next step: a
                    // tick's bodies reach predict over a few milliseconds, and their mean
                    // forecasts must not wait behind the sampled futures of those before them.
                    let Some(stream) = ahead else { continue };
                    let fresh = accept_queued::<S>(None, &mut sub, &mut intake, &mut health);
                    if fresh.is_empty() {
                        continue;
                    }
                    let new: std::collections::HashSet<(Source, u64)> =
                        fresh.iter().map(|m| (m.source(), m.stamp_s().to_bits())).collect();
                    queue.extend(fresh);
                    health.superseded(stage.supersede(&mut queue));
                    // Superseding keeps the order, so the fresh inputs left are the queue's tail.
                    let from = queue.iter().position(|m| new.contains(&(m.source(), m.stamp_s().to_bits())));
                    let from = from.unwrap_or(queue.len());
                    for out in tokio::task::block_in_place(|| stage.ahead(&queue[from..])) {
                        health.sent(put_on(&session, &opts.keys, &out, stream, variant).await, &opts.link);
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
    let about = About::new(vec![], vec![About::port::<SkeletonMsg>(opts.keys.all(Stream::Skeleton))]);
    let discovery = Discovery::declare(&session, &opts, StageKind::Capture, about).await?;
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
            q = discovery.next() => discovery.answer(q, &mut health, None).await,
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
    let start = neighbours_variant(&session, &opts.keys, opts.forecast_variant.clone()).await;
    let mut forecasts = Feed::open(&session, &opts.keys, Stream::Forecast, start).await?;
    let variants = anticipate_bus::subscribe(&session, &opts.keys.scene("variant")).await?;
    let skeletons = subscribe_stream(&session, &opts.keys, Stream::Skeleton).await?;
    // `@health` is a verbatim chunk: `**` above it would not match it, so it is named.
    let beats = anticipate_bus::subscribe(&session, &opts.keys.all_health()).await?;
    let tokens = anticipate_bus::subscribe_liveliness(&session, &opts.keys.all_liveliness()).await?;
    let robot_key = opts.keys.scene("robot");
    let robot = anticipate_bus::subscribe(&session, &robot_key).await?;
    let _token = declare_liveliness(&session, &opts.keys.liveliness("safety", &opts.instance)).await?;
    let mut about = About::new(
        vec![
            About::port::<ForecastMsg>(opts.keys.all(Stream::Forecast)),
            About::port::<SkeletonMsg>(opts.keys.all(Stream::Skeleton)),
        ],
        vec![Port { key: opts.keys.safety(), schema: SafetyMsg::SCHEMA.into(), version: SafetyMsg::VERSION }],
    );
    about.scenes = vec![About::scene(&opts.keys, "robot"), About::scene(&opts.keys, "variant")];
    let discovery = Discovery::declare(&session, &opts, StageKind::Safety, about).await?;
    let mut health = Health::new(StageKind::Safety, &opts.instance);
    // Staleness is the stage's own business here: it turns into a stop, not a drop.
    let mut forecast_intake = Intake::new(opts.keys.clone(), f64::INFINITY, opts.limits);
    let mut skeleton_intake = Intake::new(opts.keys.clone(), f64::INFINITY, opts.limits);
    let mut frames = tokio::time::interval(Duration::from_secs_f64(frame_period_s));
    frames.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut beat = tokio::time::interval(Duration::from_secs_f64(opts.health_period_s));
    let key = opts.keys.safety();
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = beat.tick() => health.publish(&session, &opts.keys, vec![]).await,
            q = discovery.next() => discovery.answer(q, &mut health, forecasts.variant()).await,
            _ = frames.tick() => {
                let now = now_s();
                // The stage forgets its own bodies (safety.forget_after_s); the intakes theirs.
                let idle = [forecast_intake.forget_idle(now), skeleton_intake.forget_idle(now)].concat();
                health.forgot(&idle, opts.limits.forget_after_s);
                health.overflow(forecasts.take_overflowed() + skeletons.take_overflowed() + beats.take_overflowed());
                let m = stage.evaluate(now);
                health.sent(put_raw(&session, &key, m.encode(), &SafetyMsg::encoding()).await, &opts.link);
            }
            r = variants.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                on_variant(&session, &opts.keys, &mut forecasts, &mut health, &Received::from(sample).payload).await?;
            }
            r = robot.recv_async() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                let payload = Received::from(sample).payload;
                let taken = opts.limits.check_size(&robot_key, &payload).and_then(|()| {
                    stage.on_robot(&payload).map_err(|(k, detail)| (k, format!("on `{robot_key}`: {detail}")))
                });
                if let Err((k, detail)) = taken {
                    health.problem(k, detail);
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
                    Err((k, detail)) => {
                        if k == "refused_bodies" {
                            stage.refused_body(now_s());
                        }
                        health.problem(k, detail)
                    }
                }
            }
            r = forecasts.recv() => {
                let Ok(sample) = r else { break };
                health.counters.received += 1;
                match forecast_intake.accept::<ForecastMsg>(&Received::from(sample), now_s()) {
                    Ok(f) => stage.on_forecast(&f),
                    Err((k, detail)) => {
                        if k == "refused_bodies" {
                            stage.refused_body(now_s());
                        }
                        health.problem(k, detail)
                    }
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

    const LIMITS: Limits = Limits { max_bodies: 3, forget_after_s: 5.0, max_message_bytes: 4096 };

    #[test]
    fn intake_bounds_bodies_and_size_and_forgets_the_silent() {
        let keys = Keys::new("lab").unwrap();
        let mut intake = Intake::new(keys, 0.5, LIMITS);
        let key = |b: &str| format!("anticipate/lab/k0/{b}/skeleton");
        for b in ["b0", "b1", "b2"] {
            intake.accept::<SkeletonMsg>(&received(&key(b), skel(10.0, b).encode()), 10.1).unwrap();
        }
        let e = intake.accept::<SkeletonMsg>(&received(&key("b3"), skel(10.0, "b3").encode()), 10.1).unwrap_err();
        assert!(e.0 == "refused_bodies" && e.1.contains("max_bodies"), "{e:?}");
        // A body already held is still served at the bound.
        intake.accept::<SkeletonMsg>(&received(&key("b1"), skel(12.0, "b1").encode()), 12.1).unwrap();
        let mut idle = intake.forget_idle(15.5);
        idle.sort();
        assert_eq!(idle.iter().map(|s| s.body.as_str()).collect::<Vec<_>>(), ["b0", "b2"]);
        intake.accept::<SkeletonMsg>(&received(&key("b3"), skel(15.5, "b3").encode()), 15.6).unwrap();
        let e = intake.accept::<SkeletonMsg>(&received(&key("b1"), vec![b' '; 5000]), 15.6).unwrap_err();
        assert!(e.0 == "oversize" && e.1.contains("5000 bytes"), "{e:?}");
    }

    #[test]
    fn intake_sorts_problems_into_counters() {
        let keys = Keys::new("lab").unwrap();
        let mut intake = Intake::new(keys, 0.5, LIMITS);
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
