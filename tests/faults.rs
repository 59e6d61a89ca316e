//! The fault story, seen from the robot: stage, router and link faults with the stages as
//! separate OS processes over real Zenoh on loopback. Every wait has a deadline and says what it
//! waited for; every test has its own ports. The tests run one at a time: they measure reaction
//! times, and two pipelines on two cores would measure each other.

mod common;

use anticipate_bus::{now_s, subscribe, subscribe_stream, Received, Subscription};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, HealthMsg, IntentMsg, SafetyMsg, SkeletonMsg, SpeedSource, WireMessage};
use anticipate_core::safety::SafetyState;
use common::proxy::{Fault, FaultProxy};
use common::*;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

const DEADLINE_S: f64 = 0.1;
const HEARTBEAT_TIMEOUT_S: f64 = 0.5;
const FRAME_S: f64 = 1.0 / 30.0;
/// Loopback transport and scheduling on a loaded two-core machine.
const TRANSPORT_ALLOWANCE_S: f64 = 0.15;
/// Everything downstream of the router that the safety stage watches, and the robot-facing rest.
const STAGES: [&str; 6] = ["safety", "intent", "occupancy", "predict", "normalise", "capture"];

static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn safety_msg(r: &Received) -> SafetyMsg {
    SafetyMsg::decode(&r.payload).unwrap_or_else(|e| panic!("a safety message that does not decode: {e}"))
}

/// Normal operation: a decision from fresh forecasts with every body in it.
fn normal(m: &SafetyMsg) -> bool {
    m.state != SafetyState::Stop
        && !m.bodies.is_empty()
        && m.bodies.iter().all(|b| b.human_speed_source == SpeedSource::Forecast)
}

/// Nothing unsafe: a decision that is not a stop rests on a fresh forecast of every body, or on
/// the speed bound below full speed.
fn assert_safe(m: &SafetyMsg, what: &str) {
    if m.state == SafetyState::Stop {
        return;
    }
    for b in &m.bodies {
        match b.human_speed_source {
            SpeedSource::Forecast => assert!(
                b.forecast_age_s.is_some_and(|a| a <= DEADLINE_S + 1e-9),
                "{what}: {:?} at scale {} on a forecast {:?} s old: {m:?}",
                m.state,
                m.speed_scale,
                b.forecast_age_s
            ),
            SpeedSource::Bound => assert!(m.speed_scale < 1.0, "{what}: full speed on the bound: {m:?}"),
        }
    }
}

/// The `stale` counter of the next health message on `sub`.
async fn stale_count(sub: &Subscription) -> u64 {
    let mut n = 0;
    collect_until(sub, Duration::from_secs(10), "a health message", |r| {
        n = HealthMsg::decode(&r.payload).expect("health decodes").counters.stale;
        true
    })
    .await;
    n
}

/// Waits for normal operation on the safety key; returns how long it took.
async fn until_normal(safety: &Subscription, within: Duration, what: &str, p: &Pipeline) -> f64 {
    let t0 = Instant::now();
    collect_until(safety, within, &format!("{what}\n{}", p.logs()), |r| normal(&safety_msg(&r))).await;
    t0.elapsed().as_secs_f64()
}

/// Waits for a stop on the safety key; returns how long it took and its reason.
async fn until_stop(safety: &Subscription, within: Duration, what: &str, p: &Pipeline) -> (f64, String) {
    let t0 = Instant::now();
    let mut reason = String::new();
    collect_until(safety, within, &format!("{what}\n{}", p.logs()), |r| {
        let m = safety_msg(&r);
        reason = m.reason;
        m.state == SafetyState::Stop
    })
    .await;
    (t0.elapsed().as_secs_f64(), reason)
}

/// Safety messages stamped in `(from_s, to_s)` that let the robot go at full speed.
fn full_speed_in(msgs: &[SafetyMsg], from_s: f64, to_s: f64) -> (usize, usize) {
    let inside: Vec<&SafetyMsg> = msgs.iter().filter(|m| m.stamp_s > from_s && m.stamp_s < to_s).collect();
    (inside.iter().filter(|m| m.speed_scale >= 1.0).count(), inside.len())
}

/// Per body, the stamp of its first message on `sub`, until every body in `bodies` has one.
async fn first_stamps<M: WireMessage>(
    sub: &Subscription,
    bodies: usize,
    what: &str,
    p: &Pipeline,
) -> BTreeMap<String, f64> {
    let mut first = BTreeMap::new();
    collect_until(sub, Duration::from_secs(60), &format!("{what}\n{}", p.logs()), |r| {
        let m = M::decode(&r.payload).expect("decodes");
        first.entry(m.source().body).or_insert(m.stamp_s());
        first.len() >= bodies
    })
    .await;
    first
}

/// Every safety message until half a second after the last body's first forecast.
async fn safety_until_settled(safety: &Subscription, first_forecast: &BTreeMap<String, f64>) -> Vec<SafetyMsg> {
    let settle = first_forecast.values().fold(0.0f64, |a, b| a.max(*b)) + 0.5;
    let mut out = Vec::new();
    collect_until(safety, Duration::from_secs(20), "safety messages after the first forecasts", |r| {
        let m = safety_msg(&r);
        let done = m.stamp_s > settle;
        out.push(m);
        done
    })
    .await;
    out
}

/// Item 1 of the fault story: a person in view without a forecast (capture just started, or
/// predict restarting and refilling its window) never gets a full-speed message; killing predict
/// is a stop within the deadline.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_person_in_view_without_a_forecast_never_gets_full_speed() {
    let _serial = SERIAL.lock().await;
    let rep = replay();
    let persons = rep.recording.tracks.len();
    let mut p = Pipeline::configured("noblindgo", &rep);
    p.start_router("router", p.port, &[]);
    for s in ["safety", "normalise", "predict"] {
        p.start_stage(s);
    }
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let safety = subscribe(&session, &keys.safety()).await.unwrap();
    let skeletons = subscribe_stream(&session, &keys, Stream::Skeleton).await.unwrap();
    let forecasts = subscribe_stream(&session, &keys, Stream::Forecast).await.unwrap();
    let (_, reason) = until_stop(&safety, Duration::from_secs(60), "a stop while capture is not running", &p).await;
    assert!(reason.contains("capture"), "{reason}");

    // Start-up: skeletons flow at once, forecasts only once predict's window is full.
    p.start_stage("capture");
    let first_skeleton = first_stamps::<SkeletonMsg>(&skeletons, persons, "every person's first skeleton", &p).await;
    // A full queue would hold up the session's other subscriptions: drop what is not read.
    drop(skeletons);
    let first_forecast = first_stamps::<ForecastMsg>(&forecasts, persons, "every person's first forecast", &p).await;
    drop(forecasts);
    let startup = safety_until_settled(&safety, &first_forecast).await;
    for (body, t_skel) in &first_skeleton {
        // The safety stage has one deadline to see the skeleton; the forecast's own stamp is
        // that of its input skeleton, so nothing before it can have used it.
        let (full, n) = full_speed_in(&startup, t_skel + DEADLINE_S, first_forecast[body]);
        eprintln!(
            "start-up, {body}: {n} safety messages with the person in view and no forecast, {full} at full speed"
        );
        assert!(n >= 5, "{body}: only {n} safety messages between its first skeleton and first forecast");
        assert_eq!(full, 0, "{body}: full speed with a person in view and no forecast\n{startup:?}");
        let bound = startup.iter().filter(|m| m.stamp_s > t_skel + DEADLINE_S && m.stamp_s < first_forecast[body]);
        assert!(
            bound.clone().all(|m| m.state == SafetyState::Stop || m.human_speed_source == SpeedSource::Bound),
            "{body}: a decision on a forecast before the first forecast"
        );
    }
    startup.iter().for_each(|m| assert_safe(m, "start-up"));
    until_normal(&safety, Duration::from_secs(30), "normal operation after start-up", &p).await;

    // Killing predict: its token goes, a stop.
    p.proc("predict").kill();
    let (took, reason) = until_stop(&safety, Duration::from_secs(5), "a stop after predict died", &p).await;
    eprintln!("stop {took:.3} s after predict was killed: {reason}");
    assert!(took <= DEADLINE_S + FRAME_S + TRANSPORT_ALLOWANCE_S, "stop came {took:.3} s after the kill ({reason})");
    let during = drain_for(&safety, Duration::from_millis(500)).await;
    assert!(during.len() > 5, "the safety key went quiet");
    assert!(during.iter().all(|r| safety_msg(r).state == SafetyState::Stop));

    // Restart: its window refills while skeletons flow all along — never full speed meanwhile.
    let forecasts = subscribe_stream(&session, &keys, Stream::Forecast).await.unwrap();
    let restarted_s = now_s();
    p.start_stage("predict");
    let first_forecast =
        first_stamps::<ForecastMsg>(&forecasts, persons, "every person's first forecast after the restart", &p).await;
    drop(forecasts);
    let refill = safety_until_settled(&safety, &first_forecast).await;
    for (body, t_fc) in &first_forecast {
        let (full, n) = full_speed_in(&refill, restarted_s, *t_fc);
        eprintln!("predict restart, {body}: {n} safety messages while its window refilled, {full} at full speed");
        assert!(n >= 5, "{body}: only {n} safety messages while predict refilled its window");
        assert_eq!(full, 0, "{body}: full speed while predict refilled its window\n{refill:?}");
    }
    assert!(
        refill.iter().any(|m| m.state == SafetyState::Slow && m.human_speed_source == SpeedSource::Bound),
        "the speed bound never decided while predict refilled its window"
    );
    refill.iter().for_each(|m| assert_safe(m, "predict restart"));
    until_normal(&safety, Duration::from_secs(30), "normal operation after the restart", &p).await;
    session.close().await.unwrap();
}

/// A hung stage (SIGSTOP) keeps its liveliness token until the lease (10 s); its heartbeat stops
/// at once, and that is a stop within the heartbeat timeout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hung_stage_is_a_stop_within_the_heartbeat_timeout() {
    let _serial = SERIAL.lock().await;
    let rep = replay();
    let mut p = Pipeline::start("sigstop", &rep, &STAGES);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let safety = subscribe(&session, &keys.safety()).await.unwrap();
    until_normal(&safety, Duration::from_secs(60), "normal operation", &p).await;
    for stage in ["predict", "normalise"] {
        signal(p.proc(stage), "-STOP");
        let (took, reason) =
            until_stop(&safety, Duration::from_secs(5), &format!("a stop with {stage} stopped"), &p).await;
        eprintln!("stop {took:.3} s after SIGSTOP of {stage}: {reason}");
        assert!(
            took <= HEARTBEAT_TIMEOUT_S + FRAME_S + TRANSPORT_ALLOWANCE_S,
            "stop came {took:.3} s after SIGSTOP of {stage} ({reason})"
        );
        // It stays a stop, for the heartbeat's reason (the token is still there).
        let (_, reason) = until_stop(&safety, Duration::from_secs(2), "a stop", &p).await;
        let later = drain_for(&safety, Duration::from_millis(700)).await;
        assert!(later.iter().all(|r| safety_msg(r).state == SafetyState::Stop), "{stage} stopped, but not a stop");
        let last = safety_msg(later.last().expect("the safety key went quiet"));
        assert!(last.reason.contains(&format!("not responding: {stage}")), "{} / {reason}", last.reason);
        signal(p.proc(stage), "-CONT");
        let t =
            until_normal(&safety, Duration::from_secs(15), &format!("normal again after SIGCONT of {stage}"), &p).await;
        eprintln!("normal {t:.3} s after SIGCONT of {stage}");
    }
    p.assert_all_running("after SIGSTOP/SIGCONT");
    session.close().await.unwrap();
}

fn signal(proc: &mut Proc, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &proc.child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "kill {sig} {}", proc.name);
}

/// The router dies under a running pipeline: every stage stays up and says so, the robot side
/// sees silence (a stop), and the pipeline resumes by itself once the router is back. Stages
/// started before any router wait for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_pipeline_survives_its_router_and_waits_for_it() {
    let _serial = SERIAL.lock().await;
    let rep = replay();
    let mut p = Pipeline::configured("router-restart", &rep);
    for s in STAGES {
        p.start_stage(s);
    }
    std::thread::sleep(Duration::from_secs(2));
    p.assert_all_running("stages started before the router");
    for s in STAGES {
        assert!(p.procs[s].log_text().contains("connecting to a router"), "{s} does not say it waits\n{}", p.logs());
    }
    p.start_router("router", p.port, &[]);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    let fresh = |r: Received| IntentMsg::decode(&r.payload).is_ok_and(|i| i.stale_input_age_s.is_none());
    collect_until(&intents, Duration::from_secs(60), &format!("fresh intents\n{}", p.logs()), fresh).await;
    let mut robot = python_robot(p.port);

    p.proc("router").kill();
    std::thread::sleep(Duration::from_secs(3));
    p.assert_all_running("3 s after the router was killed");
    for s in STAGES {
        assert!(p.procs[s].log_text().contains("lost the router"), "{s} does not say it lost the router\n{}", p.logs());
    }
    // What the queue still holds was published before the kill.
    drain_for(&intents, Duration::from_millis(100)).await;
    // From the moment the new router process is started (it takes part of the time to bind).
    let restarted = Instant::now();
    let restarted_s = now_s();
    p.start_router("router", p.port, &[]);
    let what = format!("fresh intents within 10 s of the restart\n{}", p.logs());
    collect_until(&intents, Duration::from_secs(10), &what, |r| {
        IntentMsg::decode(&r.payload).is_ok_and(|i| i.stale_input_age_s.is_none() && i.stamp_s > restarted_s)
    })
    .await;
    let recovery = restarted.elapsed().as_secs_f64();
    eprintln!("fresh intents {recovery:.2} s after the router restarted");
    std::thread::sleep(Duration::from_secs(1));
    p.assert_all_running("after the router restart");
    for s in STAGES {
        assert!(
            p.procs[s].log_text().contains("router link back"),
            "{s} does not say the router is back\n{}",
            p.logs()
        );
    }
    if let Some(robot) = robot.as_mut() {
        let out = robot.stop_and_read();
        let silence =
            out.find("silence is stop").unwrap_or_else(|| panic!("the robot never saw silence as stop:\n{out}"));
        assert!(
            out[silence..].lines().skip(1).any(|l| l.starts_with("safety: ")),
            "no safety state after the outage:\n{out}"
        );
    }
    session.close().await.unwrap();
}

/// `examples/robot.py` (official eclipse-zenoh) as the robot, when python3 has the package
/// (CI installs it; a developer machine may not).
fn python_robot(port: u16) -> Option<PyRobot> {
    let has = std::process::Command::new("python3").args(["-c", "import zenoh"]).status().is_ok_and(|s| s.success());
    if !has {
        assert!(std::env::var_os("CI").is_none(), "CI must have eclipse-zenoh installed for the Python robot");
        eprintln!("skipped the Python robot: python3 -m pip install 'eclipse-zenoh==1.10.*'");
        return None;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/robot.py");
    let child = std::process::Command::new("python3")
        .args([script, &format!("tcp/127.0.0.1:{port}"), "lab", "--duration", "60"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("python3");
    std::thread::sleep(Duration::from_secs(2));
    Some(PyRobot(child))
}

struct PyRobot(std::process::Child);

impl PyRobot {
    fn stop_and_read(&mut self) -> String {
        let _ = self.0.kill();
        let mut out = String::new();
        if let Some(mut s) = self.0.stdout.take() {
            use std::io::Read;
            let _ = s.read_to_string(&mut out);
        }
        let _ = self.0.wait();
        out
    }
}

impl Drop for PyRobot {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Two routers linked to each other, every client listing both: killing the one they use
/// fails them over to the other with intents flowing on, and nothing unsafe on the safety key.
/// On the embedded 15 s take, killed just after a loop of the replay (a loop restarts predict's
/// window, which is not what is measured here).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_redundant_router_takes_over_without_a_gap() {
    let _serial = SERIAL.lock().await;
    let rep = embedded_replay();
    let mut p = Pipeline::configured("redundant", &rep);
    let (a, b) = (p.port, free_port());
    p.start_router("router-a", a, &[b]);
    p.start_router("router-b", b, &[a]);
    for s in STAGES {
        p.start_stage_via(s, &[a, b]);
    }
    let session = clients(&[a, b]).await;
    let keys = Keys::new("lab").unwrap();
    let safety = subscribe(&session, &keys.safety()).await.unwrap();
    until_normal(&safety, Duration::from_secs(60), "normal operation through the pair", &p).await;
    let skeletons = subscribe_stream(&session, &keys, Stream::Skeleton).await.unwrap();
    let mut last_t = f64::NEG_INFINITY;
    collect_until(&skeletons, Duration::from_secs(30), "the replay looping", |r| {
        let t = SkeletonMsg::decode(&r.payload).unwrap().source_t_s;
        let wrapped = t < last_t;
        last_t = t;
        wrapped
    })
    .await;
    drop(skeletons);
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    // Predict's window refills in 0.83 s at 2×; the next loop is 7 s away.
    let mut before = Vec::new();
    let end = tokio::time::Instant::now() + Duration::from_millis(1500);
    while let Ok(Ok(s)) = tokio::time::timeout_at(end, intents.recv_async()).await {
        let i = IntentMsg::decode(&Received::from(s).payload).unwrap();
        if i.stale_input_age_s.is_none() {
            before.push(now_s());
        }
    }
    let last_before = *before.last().unwrap_or_else(|| panic!("no fresh intents before the failover\n{}", p.logs()));
    drain_for(&safety, Duration::from_millis(10)).await;
    let killed_s = now_s();
    p.proc("router-a").kill();
    // Arrival times of fresh intents per body, and every safety message, for 3 s.
    let mut arrivals: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let end = tokio::time::Instant::now() + Duration::from_secs(3);
    let mut safety_msgs = Vec::new();
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(end) => break,
            r = intents.recv_async() => {
                let i = IntentMsg::decode(&Received::from(r.unwrap()).payload).unwrap();
                if i.stale_input_age_s.is_none() {
                    arrivals.entry(i.body).or_default().push(now_s());
                }
            }
            r = safety.recv_async() => safety_msgs.push(safety_msg(&Received::from(r.unwrap()))),
        }
    }
    assert!(!arrivals.is_empty(), "no fresh intent in 3 s after router A died\n{}", p.logs());
    for (body, t) in &arrivals {
        let times: Vec<f64> = std::iter::once(last_before).chain(t.iter().copied()).collect();
        let worst = times.windows(2).map(|w| w[1] - w[0]).fold(0.0f64, f64::max);
        eprintln!(
            "failover, {body}: first fresh intent {:.3} s after the kill, longest gap {worst:.3} s, {} in 3 s",
            t[0] - killed_s,
            t.len()
        );
        assert!(worst < 1.0, "{body}: {worst:.3} s without a fresh intent around the failover\n{}", p.logs());
        assert!(t.last().is_some_and(|l| *l > killed_s + 2.5), "{body}: intents stopped after the failover");
    }
    assert!(!safety_msgs.is_empty(), "the safety key went quiet after the failover");
    safety_msgs.iter().for_each(|m| assert_safe(m, "failover"));
    let silent = std::iter::once(killed_s)
        .chain(safety_msgs.iter().map(|m| m.stamp_s))
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(0.0f64, f64::max);
    let stops = safety_msgs.iter().filter(|m| m.state == SafetyState::Stop).count();
    eprintln!(
        "failover: {} safety messages in 3 s, {stops} stops, longest silence {silent:.3} s (the robot stops on > {DEADLINE_S} s)",
        safety_msgs.len()
    );
    p.assert_all_running("after the failover");
    // Every stage was on router A and moved (RouterLink logs each change of router).
    for s in STAGES {
        let log = p.procs[s].log_text();
        assert!(
            log.contains("failed over from router") || log.contains("router link back"),
            "{s} did not move to router B\n{log}"
        );
    }
    session.close().await.unwrap();
}

/// The pipeline's stages reach the router through a fault-injecting TCP proxy (the safety
/// stage and the robot directly): a delay beyond the deadline is a stop, never clear on old data;
/// cut connections and a blackhole are survived; everything recovers when the fault ends; and
/// what arrived too late is counted as stale.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_links_are_a_stop_and_are_survived() {
    let _serial = SERIAL.lock().await;
    let rep = replay();
    let mut p = Pipeline::configured("badlinks", &rep);
    p.start_router("router", p.port, &[]);
    let proxy = FaultProxy::start(p.port).await;
    p.start_stage("safety");
    for s in &STAGES[1..] {
        p.start_stage_via(s, &[proxy.port]);
    }
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let safety = subscribe(&session, &keys.safety()).await.unwrap();
    let health = subscribe(&session, &keys.health("normalise", "normalise")).await.unwrap();
    until_normal(&safety, Duration::from_secs(60), "normal operation through the proxy", &p).await;

    for (name, fault, hold) in [
        ("delay 400 ms", Fault::Delay(Duration::from_millis(400)), Duration::from_secs(3)),
        ("blackhole 3 s", Fault::Blackhole, Duration::from_secs(3)),
    ] {
        drain_for(&health, Duration::from_millis(50)).await;
        let stale_before = stale_count(&health).await;
        proxy.set(fault);
        let (took, reason) = until_stop(&safety, Duration::from_secs(2), &format!("a stop under {name}"), &p).await;
        eprintln!("{name}: stop {took:.3} s after the fault began: {reason}");
        assert!(took <= DEADLINE_S + FRAME_S + TRANSPORT_ALLOWANCE_S, "{name}: stop after {took:.3} s");
        let during = drain_for(&safety, hold - Duration::from_secs_f64(took)).await;
        assert!(!during.is_empty(), "{name}: the safety key went quiet");
        let not_stop: Vec<SafetyMsg> = during.iter().map(safety_msg).filter(|m| m.state != SafetyState::Stop).collect();
        assert!(not_stop.is_empty(), "{name}: not a stop under the fault: {not_stop:?}");
        proxy.set(Fault::Pass);
        let t = until_normal(&safety, Duration::from_secs(10), &format!("normal again after {name}"), &p).await;
        eprintln!("{name}: normal {t:.3} s after the fault ended");
        drain_for(&health, Duration::from_millis(300)).await;
        let stale_after = stale_count(&health).await;
        eprintln!("{name}: normalise counted {} stale skeletons", stale_after - stale_before);
        assert!(stale_after > stale_before, "{name}: late skeletons were dropped without being counted as stale");
    }

    // A cut: the clients reconnect through the proxy at once. That may be too quick to be a
    // stop at all; what must hold is that nothing unsafe is said, and all comes back.
    let accepted = *proxy.accepted.lock().unwrap();
    drain_for(&safety, Duration::from_millis(10)).await;
    proxy.cut();
    let cut_s = now_s();
    let after = drain_for(&safety, Duration::from_secs(2)).await;
    let after: Vec<SafetyMsg> = after.iter().map(safety_msg).collect();
    after.iter().for_each(|m| assert_safe(m, "cut links"));
    let stops = after.iter().filter(|m| m.state == SafetyState::Stop).count();
    let odd = after.iter().filter(|m| !normal(m)).count();
    until_normal(&safety, Duration::from_secs(10), "normal again after the cut", &p).await;
    let last_odd = after.iter().filter(|m| !normal(m)).map(|m| m.stamp_s - cut_s).fold(0.0f64, f64::max);
    eprintln!(
        "cut links: of {} safety messages in the 2 s after the cut, {odd} not normal ({stops} stops), the last {last_odd:.3} s after the cut",
        after.len(),
    );
    assert!(*proxy.accepted.lock().unwrap() > accepted, "the stages did not reconnect through the proxy");
    p.assert_all_running("after the link faults");
    session.close().await.unwrap();
}

/// A network namespace of the test's own with packet loss on its loopback (nftables; netem is
/// not in this kernel), the router and every stage inside it. Skipped where namespaces or nft
/// are not available, except in CI (root, and `.ci/run` installs nftables).
struct Netns(String);

impl Netns {
    fn create(name: &str) -> Option<Netns> {
        let run = |args: &[&str]| std::process::Command::new(args[0]).args(&args[1..]).output();
        let ok = |args: &[&str]| run(args).is_ok_and(|o| o.status.success());
        if !ok(&["nft", "--version"]) || !ok(&["ip", "netns", "add", name]) {
            return None;
        }
        let ns = Netns(name.to_string());
        assert!(ok(&["ip", "-n", name, "link", "set", "lo", "up"]), "loopback up in {name}");
        assert!(ns.nft(&["add", "table", "inet", "loss"]), "nft table in {name}");
        assert!(ns.nft(&["add chain inet loss input { type filter hook input priority 0; }"]), "nft chain in {name}");
        Some(ns)
    }

    fn nft(&self, args: &[&str]) -> bool {
        let mut a = vec!["netns", "exec", &self.0, "nft"];
        a.extend(args);
        std::process::Command::new("ip").args(&a).status().is_ok_and(|s| s.success())
    }

    fn loss_percent(&self, percent: u32) {
        assert!(self.nft(&["flush", "chain", "inet", "loss", "input"]));
        if percent > 0 {
            let rule = format!("add rule inet loss input iif lo numgen random mod 100 < {percent} counter drop");
            assert!(self.nft(&[&rule]), "nft rule {rule}");
        }
    }

    /// Packets the loss rule has dropped (its counter).
    fn dropped_packets(&self) -> u64 {
        let out = std::process::Command::new("ip")
            .args(["netns", "exec", &self.0, "nft", "list", "chain", "inet", "loss", "input"])
            .output()
            .expect("nft list");
        let text = String::from_utf8_lossy(&out.stdout);
        text.split("packets ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    }

    /// `anticipate ARGS` inside the namespace, its stderr in the scratch folder.
    fn spawn(&self, scratch: &Scratch, name: &str, args: &[&str]) -> Proc {
        let log = scratch.path(&format!("{name}.log"));
        let child = std::process::Command::new("ip")
            .args(["netns", "exec", &self.0, BIN])
            .args(args)
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .env("RUST_LOG", "info,zenoh=warn")
            .spawn()
            .expect("ip netns exec");
        Proc { name: name.into(), child, log, killed: false }
    }

    /// The next `count` messages of `stream` as `anticipate inspect` prints them, within 60 s.
    fn inspect(&self, config: &str, stream: &str, count: usize) -> Vec<String> {
        let child = std::process::Command::new("ip")
            .args(["netns", "exec", &self.0, BIN, "inspect", stream, "--config", config, "--count", &count.to_string()])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("ip netns exec anticipate inspect");
        let pid = child.id();
        // Read while it runs (a full pipe would block it), on a thread, with a deadline.
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(child.wait_with_output()));
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(out) => String::from_utf8_lossy(&out.unwrap().stdout).lines().map(str::to_string).collect(),
            Err(_) => {
                let _ = std::process::Command::new("kill").arg(pid.to_string()).status();
                panic!("inspect {stream}: {count} messages not seen within 60 s in the namespace");
            }
        }
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = std::process::Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

/// The JSON payload of an `inspect` line (`KEY [ENCODING] JSON`).
fn inspected_json(line: &str) -> &[u8] {
    line.find("] {").map_or(line.as_bytes(), |i| &line.as_bytes()[i + 2..])
}

#[test]
fn packet_loss_in_a_network_namespace_is_survived() {
    let _serial = SERIAL.blocking_lock();
    let Some(ns) = Netns::create(&format!("anticipate-loss-{}", std::process::id())) else {
        assert!(std::env::var_os("CI").is_none(), "CI runs as root with nftables installed: the namespace must work");
        eprintln!("skipped: needs root, `ip netns` and nft (apt-get install nftables)");
        return;
    };
    let rep = replay();
    let p = Pipeline::configured("netns", &rep);
    let mut procs = vec![ns.spawn(&p.scratch, "router", &["run", "router", "--config", &p.config])];
    for s in STAGES {
        procs.push(ns.spawn(&p.scratch, s, &["run", s, "--config", &p.config, "--instance", s]));
    }
    let logs =
        |procs: &[Proc]| procs.iter().map(|p| format!("--- {} ---\n{}", p.name, p.log_text())).collect::<String>();
    // Normal first, then 5 % loss.
    let normal_seen =
        |lines: &[String]| lines.iter().any(|l| SafetyMsg::decode(inspected_json(l)).is_ok_and(|m| normal(&m)));
    let warm = ns.inspect(&p.config, "safety", 300);
    assert!(normal_seen(&warm), "never normal in the namespace without loss\n{}", logs(&procs));
    for percent in [5, 20] {
        ns.loss_percent(percent);
        let lossy = ns.inspect(&p.config, "safety", 150);
        let msgs: Vec<SafetyMsg> =
            lossy.iter().map(|l| SafetyMsg::decode(inspected_json(l)).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
        msgs.iter().for_each(|m| assert_safe(m, &format!("{percent} % packet loss")));
        let stops = msgs.iter().filter(|m| m.state == SafetyState::Stop).count();
        let span = msgs.last().unwrap().stamp_s - msgs[0].stamp_s;
        let health = ns.inspect(&p.config, "health", 40);
        let stale: u64 =
            health.iter().filter_map(|l| HealthMsg::decode(inspected_json(l)).ok()).map(|h| h.counters.stale).sum();
        let dropped = ns.dropped_packets();
        eprintln!(
            "{percent} % loss: the rule dropped {dropped} packets; {} safety messages over {span:.1} s, {stops} stops, nothing unsafe; stale counters on health sum to {stale}",
            msgs.len()
        );
        assert!(dropped > 0, "the nft rule dropped nothing");
    }
    ns.loss_percent(0);
    let start = Instant::now();
    // After 20 % loss the TCP backlog drains and predict refills its window (1.7 s of source
    // time): allow 5 s of safety messages.
    let after = ns.inspect(&p.config, "safety", 150);
    let reasons: Vec<String> = after
        .iter()
        .filter_map(|l| SafetyMsg::decode(inspected_json(l)).ok())
        .map(|m| format!("{:?} {}", m.state, m.reason))
        .collect();
    assert!(normal_seen(&after), "not normal again after the loss ended: {reasons:?}\n{}", logs(&procs));
    let first = after.iter().position(|l| SafetyMsg::decode(inspected_json(l)).is_ok_and(|m| normal(&m))).unwrap_or(0);
    eprintln!(
        "loss ended: normal at safety message {first} of {} (collected in {:.1} s)",
        after.len(),
        start.elapsed().as_secs_f64()
    );
    let stopped: Vec<String> = procs.iter_mut().filter_map(|p| (!p.is_running()).then(|| p.name.clone())).collect();
    assert!(stopped.is_empty(), "{stopped:?} stopped under packet loss\n{}", logs(&procs));
}
