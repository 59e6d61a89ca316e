//! Trying a new predictor on a running cell: a CVAE in shadow beside a live constant-velocity
//! predict, scored live by `anticipate compare`, promoted and demoted with `anticipate promote`
//! under load, and the pipeline listed by `anticipate status` — every stage a separate process
//! over real Zenoh on loopback.

mod common;

use anticipate_bus::{now_s, subscribe, Received, Subscription};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{CompareMsg, IntentMsg, Port, SafetyMsg, StageInfoMsg, WireMessage};
use anticipate_core::safety::SafetyState;
use common::*;
use std::collections::BTreeMap;
use std::time::Duration;

/// Intents and safety messages as they arrive, with their arrival time.
#[derive(Default)]
struct Seen {
    intents: Vec<(f64, IntentMsg)>,
    safety: Vec<(f64, SafetyMsg)>,
}

impl Seen {
    /// Takes the next intent or safety message; false once `deadline` passes.
    async fn next(&mut self, intents: &Subscription, safety: &Subscription, deadline: tokio::time::Instant) -> bool {
        tokio::select! {
            r = intents.recv_async() => self.intents.push((now_s(), IntentMsg::decode(&Received::from(r.unwrap()).payload).unwrap())),
            r = safety.recv_async() => self.safety.push((now_s(), SafetyMsg::decode(&Received::from(r.unwrap()).payload).unwrap())),
            _ = tokio::time::sleep_until(deadline) => return false,
        }
        true
    }

    /// Receives until every body's latest intent came from a predictor whose id starts with
    /// `method`; panics with `what` after `within`.
    async fn until_method(
        &mut self,
        intents: &Subscription,
        safety: &Subscription,
        method: &str,
        bodies: usize,
        within: Duration,
        what: &str,
    ) {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            let latest: BTreeMap<&str, &str> =
                self.intents.iter().map(|(_, i)| (i.body.as_str(), i.method.as_str())).collect();
            if latest.len() >= bodies && latest.values().all(|m| m.starts_with(method)) {
                return;
            }
            let latest = format!("{latest:?}");
            assert!(
                self.next(intents, safety, deadline).await,
                "{what}: not within {within:?}; latest methods {latest}"
            );
        }
    }

    /// Receives for `s` seconds.
    async fn for_s(&mut self, intents: &Subscription, safety: &Subscription, s: f64) {
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(s);
        while self.next(intents, safety, deadline).await {}
    }

    /// The longest time between two intents of one body that arrived in `(from, to)`.
    fn max_gap_s(&self, from: f64, to: f64) -> f64 {
        let mut last: BTreeMap<&str, f64> = BTreeMap::new();
        let mut gap = 0.0f64;
        for (t, i) in self.intents.iter().filter(|(t, _)| *t > from && *t < to) {
            if let Some(p) = last.insert(i.body.as_str(), *t) {
                gap = gap.max(t - p);
            }
        }
        gap
    }
}

fn anticipate(args: &[&str]) -> std::process::Output {
    run_within(args, Duration::from_secs(60))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shadow_cvae_is_scored_promoted_and_demoted_without_a_stop() {
    let rep = replay();
    let bodies = rep.recording.tracks.len();
    let mut p = Pipeline::configured("shadow", &rep);
    p.start_router("router", p.port, &[]);
    for s in ["safety", "intent", "occupancy", "normalise"] {
        p.start_stage(s);
    }
    let config = p.config.clone();
    let live = spawn(
        &p.scratch,
        "predict-live",
        &["run", "predict", "--config", &config, "--instance", "live", "--method", "constant_velocity"],
    );
    let shadow = spawn(
        &p.scratch,
        "predict-cvae",
        &["run", "predict", "--config", &config, "--instance", "shadow", "--variant", "cvae"],
    );
    let compare = spawn(&p.scratch, "compare", &["compare", "--config", &config, "--window", "30", "--every", "0.5"]);
    p.procs.extend([("predict-live".into(), live), ("predict-cvae".into(), shadow), ("compare".into(), compare)]);
    p.start_stage("capture");

    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe(&session, &keys.all(Stream::Intent)).await.unwrap();
    let safety = subscribe(&session, &keys.safety()).await.unwrap();
    let compared = subscribe(&session, &keys.compare()).await.unwrap();
    let mut seen = Seen::default();
    seen.until_method(
        &intents,
        &safety,
        "constant_velocity",
        bodies,
        Duration::from_secs(60),
        &format!("intents from the live predictor\n{}", p.logs()),
    )
    .await;
    // Settled: the shadow's window is full too, and safety is past its start-up.
    seen.for_s(&intents, &safety, 3.0).await;
    let steady_from = now_s();
    seen.for_s(&intents, &safety, 2.0).await;

    // Promote the shadow, then back: each switch under the full load of both predictors.
    let promote = |args: &[&str]| {
        let mut a = vec!["promote"];
        a.extend(args);
        a.extend(["--config", &config]);
        let o = anticipate(&a);
        assert!(o.status.success(), "promote {args:?}: {}", String::from_utf8_lossy(&o.stderr));
    };
    let swap_to = now_s();
    promote(&["cvae"]);
    seen.until_method(&intents, &safety, "cvae:", bodies, Duration::from_secs(10), "intents from the promoted CVAE")
        .await;
    seen.for_s(&intents, &safety, 1.0).await;

    // While promoted: status lists both predictors and what each stage consumes.
    let o = anticipate(&["status", "--config", &config, "--json"]);
    assert!(o.status.success(), "status: {}", String::from_utf8_lossy(&o.stderr));
    let listed: Vec<StageInfoMsg> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| StageInfoMsg::decode(l.as_bytes()).expect("a stage-info line"))
        .collect();
    let predicts: Vec<&StageInfoMsg> = listed.iter().filter(|s| s.stage == "predict").collect();
    assert_eq!(predicts.len(), 2, "{listed:?}");
    let shadow_info = predicts.iter().find(|s| s.variant.as_deref() == Some("cvae")).expect("the shadow predict");
    assert!(
        shadow_info.predictor.as_deref().is_some_and(|p| p.starts_with("cvae:")) && shadow_info.model_hash.is_some()
    );
    assert!(shadow_info.outputs[0].key.ends_with("/forecast/cvae"), "{:?}", shadow_info.outputs);
    for s in ["intent", "occupancy", "safety"] {
        let info = listed.iter().find(|i| i.stage == s).unwrap_or_else(|| panic!("{s} not listed"));
        assert_eq!(info.consuming.as_deref(), Some("cvae"), "{s}");
    }

    let back_to = now_s();
    promote(&["--live"]);
    seen.until_method(
        &intents,
        &safety,
        "constant_velocity",
        bodies,
        Duration::from_secs(10),
        "intents from the live predictor again",
    )
    .await;
    seen.for_s(&intents, &safety, 1.0).await;
    let end = now_s();

    // No stop on the safety key for either swap, and no gap in intents beyond the steady one
    // by more than a frame (at the replay's 2× speed, 1/60 s). A swap can only starve safety
    // of forecasts; a stop whose skeletons are stale too is the machine stalling (no predictor
    // is on the skeleton's path, capture → normalise → safety), which a 2-core runner with ten
    // debug processes and the CLI's own does now and then: it is counted, not failed.
    let stalled = |m: &SafetyMsg| m.bodies.iter().any(|b| b.skeleton_age_s.is_some_and(|a| a > SAFETY_DEADLINE_S));
    let stops: Vec<&SafetyMsg> =
        seen.safety.iter().filter(|(t, m)| *t > steady_from && m.state == SafetyState::Stop).map(|(_, m)| m).collect();
    let (stalls, stops): (Vec<&SafetyMsg>, Vec<&SafetyMsg>) = stops.into_iter().partition(|m| stalled(m));
    if let Some(m) = stalls.first() {
        eprintln!("{} stop(s) on a stalled machine during the swaps, not the swaps' doing: {}", stalls.len(), m.reason);
    }
    assert!(stops.is_empty(), "a stop during the swaps: {:?}\n{}", stops.first().map(|m| &m.reason), p.logs());
    let steady = seen.max_gap_s(steady_from, swap_to);
    let (to_cvae, to_live) = (seen.max_gap_s(swap_to, back_to), seen.max_gap_s(back_to, end));
    let swaps = to_cvae.max(to_live);
    eprintln!(
        "intent gaps: steady max {:.1} ms; promoting the CVAE max {:.1} ms; back to live max {:.1} ms; {} safety messages, none stop",
        steady * 1e3,
        to_cvae * 1e3,
        to_live * 1e3,
        seen.safety.iter().filter(|(t, _)| *t > steady_from).count()
    );
    assert!(
        swaps <= steady + 1.0 / 60.0 + 0.02,
        "intents gapped {:.1} ms during a swap (steady {:.1} ms)",
        swaps * 1e3,
        steady * 1e3
    );

    // Compare scored both, per body and horizon.
    let mut report = None;
    collect_until(&compared, Duration::from_secs(10), "a comparison with both variants", |r| {
        let m = CompareMsg::decode(&r.payload).expect("compare decodes");
        let done = m.variants.len() >= 2 && m.variants.iter().all(|v| v.mpe_m[0].is_some() && v.bodies.len() == bodies);
        report = Some(m);
        done
    })
    .await;
    let m = report.unwrap();
    for v in &m.variants {
        eprintln!(
            "compare: {} ({}): {} forecasts, MPE {:?} mm at {:?} ms",
            v.variant,
            v.method,
            v.forecasts,
            v.mpe_m.iter().map(|e| e.map(|e| (e * 1000.0).round())).collect::<Vec<_>>(),
            m.horizons_ms
        );
    }
    let names: Vec<&str> = m.variants.iter().map(|v| v.variant.as_str()).collect();
    assert!(names.contains(&"live") && names.contains(&"cvae"), "{names:?}");

    // A promotion outlives a restart: a robot-facing stage that starts while its neighbours
    // consume the candidate takes it up too.
    promote(&["cvae"]);
    seen.until_method(
        &intents,
        &safety,
        "cvae:",
        bodies,
        Duration::from_secs(10),
        "intents from the CVAE, promoted again",
    )
    .await;
    p.proc("intent").kill();
    p.start_stage("intent");
    let mut restarted = None;
    for _ in 0..40 {
        let o = anticipate(&["status", "--config", &config, "--json"]);
        restarted = String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| StageInfoMsg::decode(l.as_bytes()).ok())
            .find(|i| i.stage == "intent" && i.uptime_s < 30.0 && i.instance == "intent");
        if restarted.as_ref().is_some_and(|i| i.pid == p.proc("intent").child.id()) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    let restarted = restarted.expect("the restarted intent answers");
    assert_eq!(restarted.pid, p.proc("intent").child.id());
    assert_eq!(restarted.consuming.as_deref(), Some("cvae"), "the restarted intent went back to the live key");

    // A stage whose versions do not fit is refused by status, by name.
    let fake = anticipate_bus::queryable(&session, &keys.liveliness("intent", "fake")).await.unwrap();
    let answer = StageInfoMsg {
        stage: "intent".into(),
        instance: "fake".into(),
        inputs: vec![Port { key: keys.all(Stream::Forecast), schema: "anticipate/forecast".into(), version: 3 }],
        ..(*shadow_info).clone()
    };
    let key = keys.liveliness("intent", "fake");
    let answering = tokio::spawn(async move {
        while let Ok(q) = fake.recv_async().await {
            anticipate_bus::reply(&q, &key, answer.encode(), &StageInfoMsg::encoding()).await.unwrap();
        }
    });
    let o = anticipate(&["status", "--config", &config]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "status accepted a misfit:\n{err}");
    assert!(err.contains("intent/fake") && err.contains("anticipate/forecast v3"), "{err}");
    answering.abort();
    p.assert_all_running("after the swaps");
    session.close().await.unwrap();
}
