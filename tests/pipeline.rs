//! The five stages as separate OS processes of the built binary, plus a router, over real Zenoh
//! on loopback (multicast scouting off, explicit endpoints).

mod common;

use anticipate_bus::{subscribe, subscribe_stream};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, HealthMsg, IntentMsg, PoseMsg, SkeletonMsg, WireMessage};
use anticipate_core::skeleton::{Skeleton, JOINT_COUNT};
use anticipate_data::resample::{resample, DEFAULT_MAX_GAP_S};
use common::*;
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

/// body → grid index → recorded frame in the world frame.
fn truth(rep: &Replay) -> HashMap<String, BTreeMap<i64, Skeleton>> {
    rep.recording
        .tracks
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let mut m = BTreeMap::new();
            for seg in resample(t, 30.0, DEFAULT_MAX_GAP_S) {
                for (k, f) in seg.frames.iter().enumerate() {
                    m.insert(seg.start_index + k as i64, rep.rigid.apply_skeleton(f));
                }
            }
            (format!("b{i}"), m)
        })
        .collect()
}

const ALL: [&str; 5] = ["intent", "occupancy", "predict", "normalise", "capture"];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn five_processes_deliver_intents_and_accurate_forecasts_for_every_body() {
    let rep = replay();
    let truth = truth(&rep);
    let p = Pipeline::start("five", &rep, &ALL);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    let forecasts = subscribe_stream(&session, &keys, Stream::Forecast).await.unwrap();
    let means = subscribe_stream(&session, &keys, Stream::ForecastMean).await.unwrap();

    let bodies: Vec<String> = truth.keys().cloned().collect();
    let mut first_frame_err_m: Vec<f64> = Vec::new();
    let mut n_forecasts: HashMap<String, usize> = HashMap::new();
    // (body, seq) → the sampled forecast's mean and variance, to hold the mean forecasts to.
    let mut sampled: HashMap<(String, u64), (Vec<f32>, Vec<f32>)> = HashMap::new();
    collect_until(&forecasts, Duration::from_secs(60), &format!("40 forecasts per body\n{}", p.logs()), |r| {
        let f = ForecastMsg::decode(&r.payload).expect("forecast decodes");
        sampled.insert((f.body.clone(), f.seq), (f.mean_m.clone(), f.variance_m2.clone()));
        assert_eq!((f.frame.as_str(), f.frames, f.samples_m.len()), ("world", 50, 4));
        assert!(f.method.starts_with("cvae:"), "{}", f.method);
        let k = (f.source_t_s * 30.0).round() as i64;
        if let Some(next) = truth[&f.body].get(&(k + 1)) {
            for (j, truth_j) in next.iter().enumerate() {
                first_frame_err_m.push((nalgebra::Vector3::from(f.mean_at(0, j)) - truth_j).norm());
            }
        }
        *n_forecasts.entry(f.body).or_default() += 1;
        bodies.iter().all(|b| n_forecasts.get(b).copied().unwrap_or(0) >= 40)
    })
    .await;
    first_frame_err_m.sort_by(f64::total_cmp);
    let median = first_frame_err_m[first_frame_err_m.len() / 2];
    let p95 = first_frame_err_m[first_frame_err_m.len() * 95 / 100];
    eprintln!(
        "first predicted frame vs recorded next frame: median {:.4} m, p95 {:.4} m over {} joints",
        median,
        p95,
        first_frame_err_m.len()
    );
    assert!(median < 0.04, "median first-frame error {median:.3} m");
    assert!(p95 < 0.10, "95th percentile first-frame error {p95:.3} m");

    // predict.mean_first: each forecast's mean and variance went out ahead on `forecast_mean`,
    // bit for bit, without samples (what intent reads in this layout).
    let ahead = drain_for(&means, Duration::from_millis(100)).await;
    let mut matched = 0;
    for r in &ahead {
        let m = ForecastMsg::decode(&r.payload).expect("mean forecast decodes");
        assert!(m.samples_m.is_empty(), "a mean forecast with {} sample values", m.samples_m.len());
        if let Some((mean, var)) = sampled.get(&(m.body.clone(), m.seq)) {
            assert!(m.mean_m == *mean && m.variance_m2 == *var, "{}/{}: the mean forecast differs", m.body, m.seq);
            matched += 1;
        }
    }
    assert!(matched >= 40, "{matched} mean forecasts matched to sampled ones of {} seen", ahead.len());

    let mut n_intents: HashMap<String, usize> = HashMap::new();
    collect_until(&intents, Duration::from_secs(30), &format!("20 intents per body\n{}", p.logs()), |r| {
        let i = IntentMsg::decode(&r.payload).expect("intent decodes");
        if i.stale_input_age_s.is_some() {
            // The replay loops: predict restarts its window, intent says so meanwhile.
            assert!(i.targets.is_empty() && i.top.is_none());
            return false;
        }
        let sum: f64 = i.targets.iter().map(|t| t.probability).sum();
        assert_eq!(i.targets.len(), 2);
        assert!((sum - 1.0).abs() < 1e-9, "probabilities sum to {sum}");
        assert!(i.targets.iter().all(|t| (0.0..=1.0).contains(&t.probability)));
        *n_intents.entry(i.body).or_default() += 1;
        bodies.iter().all(|b| n_intents.get(b).copied().unwrap_or(0) >= 20)
    })
    .await;
    session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killing_predict_mid_stream_and_restarting_it_resumes_the_pipeline() {
    let rep = replay();
    let mut p = Pipeline::start("restart", &rep, &ALL);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    let poses = subscribe_stream(&session, &keys, Stream::Pose).await.unwrap();
    collect_until(&intents, Duration::from_secs(60), &format!("first intents\n{}", p.logs()), |_| true).await;

    p.proc("predict").kill();
    // In-flight messages drain; then every intent says its input is stale (not silence, not
    // old news) while poses keep flowing.
    drain_for(&intents, Duration::from_millis(500)).await;
    let outage = drain_for(&intents, Duration::from_secs(1)).await;
    assert!(!outage.is_empty(), "the intent key went quiet with predict killed");
    for r in &outage {
        let i = IntentMsg::decode(&r.payload).unwrap();
        assert!(
            i.stale_input_age_s.is_some_and(|a| a > 0.1) && i.top.is_none(),
            "a non-stale intent with predict killed: {i:?}"
        );
    }
    let during = drain_for(&poses, Duration::from_millis(500)).await;
    assert!(during.len() > 10, "poses must keep flowing while predict is down ({} seen)", during.len());

    p.start_stage("predict");
    collect_until(&intents, Duration::from_secs(60), &format!("fresh intents after the restart\n{}", p.logs()), |r| {
        IntentMsg::decode(&r.payload).is_ok_and(|i| i.stale_input_age_s.is_none())
    })
    .await;
    for name in ["router", "capture", "normalise", "intent", "occupancy"] {
        assert!(p.proc(name).is_running(), "{name} stopped\n{}", p.logs());
    }
    session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_wrong_version_skeletons_are_counted_and_normalise_keeps_serving() {
    let rep = replay();
    let p = Pipeline::start("garbage", &rep, &["normalise", "capture"]);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let poses = subscribe_stream(&session, &keys, Stream::Pose).await.unwrap();
    let health = subscribe(&session, &keys.health("normalise", "normalise")).await.unwrap();
    collect_until(&poses, Duration::from_secs(60), &format!("first poses\n{}", p.logs()), |_| true).await;

    let key = "anticipate/lab/cam0/b0/skeleton";
    for i in 0..20u8 {
        anticipate_bus::put_raw(&session, key, vec![0xff, i, 0x00, 0x13], "application/octet-stream").await.unwrap();
    }
    let good = SkeletonMsg {
        stamp_s: anticipate_bus::now_s(),
        seq: 0,
        source_t_s: 0.0,
        sensor: "cam0".into(),
        body: "b9".into(),
        frame: "sensor/cam0".into(),
        joints_m: [[0.0; 3]; JOINT_COUNT],
        confidence: [1.0; JOINT_COUNT],
    };
    let mut v: serde_json::Value = serde_json::from_slice(&good.encode()).unwrap();
    v["v"] = 2.into();
    for _ in 0..5 {
        let bytes = serde_json::to_vec(&v).unwrap();
        anticipate_bus::put_raw(&session, "anticipate/lab/cam0/b9/skeleton", bytes, "application/json").await.unwrap();
    }

    collect_until(&health, Duration::from_secs(20), &format!("health counting the bad messages\n{}", p.logs()), |r| {
        let h = HealthMsg::decode(&r.payload).expect("health decodes");
        h.counters.malformed >= 20 && h.counters.unsupported_version >= 5
    })
    .await;
    let after = drain_for(&poses, Duration::from_millis(800)).await;
    let decoded: Vec<PoseMsg> = after.iter().filter_map(|r| PoseMsg::decode(&r.payload).ok()).collect();
    assert!(decoded.len() > 10, "normalise stopped serving: {} poses after the garbage", decoded.len());
    let log = p.procs["normalise"].log_text();
    assert!(log.contains("malformed") && log.contains("unsupported_version"), "normalise log does not say so:\n{log}");
    assert!(log.contains("version 2 is not supported"), "{log}");
    session.close().await.unwrap();
}

#[test]
fn malformed_csv_recording_fails_with_file_and_line() {
    let scratch = Scratch::new("badcsv");
    let bad = scratch.path("broken.csv");
    let mut text = anticipate_data::layout::model_header();
    text.push_str(&format!("\n0{}\n0.033{}\n", ",0.1".repeat(27), ",0.1".repeat(26)));
    std::fs::write(&bad, text).unwrap();
    let out = std::process::Command::new(BIN)
        .args([
            "run",
            "capture",
            "--recording",
            bad.to_str().unwrap(),
            "--mode",
            "peer",
            "--listen",
            &format!("tcp/127.0.0.1:{}", free_port()),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("broken.csv:3: 27 fields, the header has 28"), "{err}");
}

#[test]
fn bad_config_fails_at_start_naming_the_key() {
    let scratch = Scratch::new("badcfg");
    let cfg = scratch.path("bad.toml");
    let text = multi_process_config(
        free_port(),
        "{ kind = \"embedded\", name = \"mocapbank-bend\" }",
        "{ translation_m = [0, 0, 0] }",
    )
    .replace("sigma_m = 0.15\n[[targets]]", "sigma_m = 0.0\n[[targets]]");
    std::fs::write(&cfg, text).unwrap();
    let out = std::process::Command::new(BIN)
        .args(["up", "--config", cfg.to_str().unwrap(), "--duration", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("key `targets[0].sigma_m`"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_side_scene_targets_replace_the_configured_ones() {
    use anticipate_core::messages::{SceneTarget, SceneTargetsMsg};
    let rep = replay();
    let p = Pipeline::start("scene", &rep, &ALL);
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    let health = subscribe(&session, &keys.health("intent", "intent")).await.unwrap();
    collect_until(&intents, Duration::from_secs(60), &format!("first intents\n{}", p.logs()), |r| {
        let i = IntentMsg::decode(&r.payload).unwrap();
        i.targets.iter().map(|t| t.id.as_str()).collect::<Vec<_>>() == ["near", "far"]
    })
    .await;
    let target = |id: &str, x: f64| SceneTarget { id: id.into(), position_world_m: [x, 0.0, 1.0], sigma_m: 0.2 };
    let scene = SceneTargetsMsg {
        stamp_s: anticipate_bus::now_s(),
        frame: "world".into(),
        targets: vec![target("bin", 0.5), target("shelf", -0.5), target("press", 2.0)],
    };
    let key = keys.scene("targets");
    anticipate_bus::put_raw(&session, &key, scene.encode(), &SceneTargetsMsg::encoding()).await.unwrap();
    collect_until(&intents, Duration::from_secs(20), &format!("intents over the new targets\n{}", p.logs()), |r| {
        let i = IntentMsg::decode(&r.payload).unwrap();
        let sum: f64 = i.targets.iter().map(|t| t.probability).sum();
        i.targets.iter().map(|t| t.id.as_str()).collect::<Vec<_>>() == ["bin", "shelf", "press"]
            && (sum - 1.0).abs() < 1e-9
    })
    .await;
    // A broken set is refused and counted; the last good one stays.
    let mut bad = scene.clone();
    bad.targets[0].sigma_m = 0.0;
    anticipate_bus::put_raw(&session, &key, bad.encode(), &SceneTargetsMsg::encoding()).await.unwrap();
    collect_until(&health, Duration::from_secs(20), &format!("health counting the bad scene\n{}", p.logs()), |r| {
        HealthMsg::decode(&r.payload).unwrap().counters.malformed >= 1
    })
    .await;
    let later = drain_for(&intents, Duration::from_millis(500)).await;
    assert!(!later.is_empty());
    for r in later {
        let i = IntentMsg::decode(&r.payload).unwrap();
        if i.stale_input_age_s.is_none() {
            assert_eq!(i.targets.len(), 3, "the refused set replaced the good one");
        }
    }
    session.close().await.unwrap();
}

#[test]
fn a_missing_model_stops_predict_at_start_naming_the_file() {
    let scratch = Scratch::new("nomodel");
    let cfg = scratch.path("p.toml");
    let text = multi_process_config(
        free_port(),
        "{ kind = \"embedded\", name = \"mocapbank-bend\" }",
        "{ translation_m = [0, 0, 0] }",
    )
    .replace(&models_dir(), "/nonexistent/cvae");
    std::fs::write(&cfg, text).unwrap();
    let out = std::process::Command::new(BIN)
        .args([
            "run",
            "predict",
            "--config",
            cfg.to_str().unwrap(),
            "--mode",
            "peer",
            "--listen",
            &format!("tcp/127.0.0.1:{}", free_port()),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("predict.model_dir") && err.contains("/nonexistent/cvae/model.json"), "{err}");
}

/// The Python robot client (official `eclipse-zenoh` package, installed by `.ci/run`) against
/// the running pipeline.
#[test]
fn python_robot_client_receives_intents() {
    let has_zenoh =
        std::process::Command::new("python3").args(["-c", "import zenoh"]).status().is_ok_and(|s| s.success());
    if !has_zenoh {
        // CI installs it (.ci/run); a developer's fresh machine may not have it yet.
        assert!(std::env::var_os("CI").is_none(), "CI must have eclipse-zenoh installed for the Python client test");
        eprintln!("skipped: python3 -m pip install 'eclipse-zenoh==1.10.*' to run the Python robot client test");
        return;
    }
    let rep = replay();
    let p = Pipeline::start("pyrobot", &rep, &["safety", "intent", "occupancy", "predict", "normalise", "capture"]);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/robot.py");
    let endpoint = format!("tcp/127.0.0.1:{}", p.port);
    let mut child = std::process::Command::new("python3")
        .args([script, &endpoint, "lab", "--count", "10"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 must be installed (.ci/run installs it and eclipse-zenoh)");
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!("the Python client got no 10 intents in 90 s\n{}", p.logs());
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        status.success(),
        "python client failed (is eclipse-zenoh installed? pip install eclipse-zenoh==1.10.*):\n{stderr}"
    );
    // The client counts every intent it receives; one whose forecast is late (a loaded 2-core
    // runner) arrives as a stale notice, which the client must print as such.
    let intents: Vec<&str> = stdout.lines().filter(|l| l.starts_with("cam0/b") && !l.contains(": zone ")).collect();
    let targets: Vec<&str> =
        intents.iter().copied().filter(|l| l.contains(": reaching for ") || l.contains(": maybe ")).collect();
    let stale = intents.iter().filter(|l| l.contains(": intent stale (")).count();
    assert!(intents.len() >= 10 && targets.len() + stale == intents.len(), "{stdout}\n{stderr}");
    assert!(!targets.is_empty(), "no intent named a target:\n{stdout}");
    assert!(targets.iter().all(|l| l.contains("near") || l.contains("far")), "{stdout}");
    assert!(stdout.lines().any(|l| l.starts_with("safety: ")), "no safety state printed:\n{stdout}");
}
