//! Live capture from a ROS 2 body-tracking driver over rmw_zenoh, without ROS: an independent
//! stand-in for the Azure Kinect driver (`tests/ros2_driver.py`: PyPI rosbags for the CDR,
//! eclipse-zenoh for the wire) plays a real recording; the pipeline's processes deliver intents.

mod common;

use anticipate_bus::{subscribe, subscribe_stream};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, HealthMsg, IntentMsg, SkeletonMsg, WireMessage};
use anticipate_data::resample::{resample, DEFAULT_MAX_GAP_S};
use common::*;
use std::collections::BTreeSet;
use std::time::Duration;

/// The recording's persons, in the sensor frame at 30 fps, as the driver stand-in's input: one
/// model-layout CSV each.
fn person_csvs(rep: &Replay, scratch: &Scratch) -> Vec<String> {
    let mut files = Vec::new();
    for (i, t) in rep.recording.tracks.iter().enumerate() {
        let seg = resample(t, 30.0, DEFAULT_MAX_GAP_S).into_iter().max_by_key(|s| s.len()).unwrap();
        let mut csv = anticipate_data::layout::model_header();
        for (k, f) in seg.frames.iter().enumerate() {
            csv.push_str(&format!("\n{:.4}", k as f64 / 30.0));
            for j in f {
                csv.push_str(&format!(",{:.4},{:.4},{:.4}", j.x, j.y, j.z));
            }
        }
        let path = scratch.path(&format!("person{i}.csv"));
        std::fs::write(&path, csv).unwrap();
        files.push(path.display().to_string());
    }
    files
}

/// `ros2 bag record -s mcap` of the driver's topic (written by rosbags), replayed: every person
/// of it forecast, as if live.
#[test]
fn a_rosbag2_mcap_of_the_driver_replays_through_the_pipeline() {
    if !python_has("rosbags, numpy", ROS2_PY) {
        return;
    }
    let rep = replay();
    let p = Pipeline::configured("ros2bag", &rep);
    let files = person_csvs(&rep, &p.scratch);
    let bag = p.scratch.path("bag");
    let o = std::process::Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2_driver.py"))
        .arg("--bag")
        .arg(&bag)
        .args(&files)
        .output()
        .unwrap();
    assert!(o.status.success(), "writing the bag: {}", String::from_utf8_lossy(&o.stderr));
    let out = p.replay_file(&bag.join("bag.mcap"), "replay.mcap");
    let keys = Keys::new("lab").unwrap();
    // Per body, (sampled forecasts, means sent ahead): the two share the encoding, not the key.
    let mut per_body = std::collections::BTreeMap::<String, (usize, usize)>::new();
    for m in anticipate_record::read(&out).unwrap() {
        if m.message_encoding == ForecastMsg::encoding() {
            let f = ForecastMsg::decode(&m.data).unwrap();
            let counts = per_body.entry(f.body).or_default();
            match keys.parse(m.key.as_deref().unwrap_or(&m.topic)).is_ok_and(|(_, s)| s == Stream::ForecastMean) {
                true => counts.1 += usize::from(f.samples_m.is_empty()),
                false => counts.0 += usize::from(!f.samples_m.is_empty()),
            }
        }
    }
    let frames = |t: &anticipate_data::recording::Track| {
        resample(t, 30.0, DEFAULT_MAX_GAP_S).into_iter().map(|s| s.len()).max().unwrap()
    };
    let n = rep.recording.tracks.iter().map(frames).min().unwrap();
    assert_eq!(per_body.len(), rep.recording.tracks.len(), "{per_body:?}");
    for (body, count) in &per_body {
        assert_eq!(
            *count,
            (n - 49, n - 49),
            "{body}: a forecast and a mean per frame once the 50-frame window is full"
        );
    }
}

/// A driver stand-in (`tests/ros2_driver.py`, `--zed` for the ZED wrapper) plays the test's
/// recording on `key_prefix`'s topic; the pipeline's processes deliver an intent for every body
/// (`<prefix><n>`); garbage on the topic is counted while intents go on.
async fn a_live_driver_feeds_the_pipeline(
    name: &str,
    source: &str,
    driver_flag: Option<&str>,
    garbage_key: &str,
    prefix: &str,
) {
    if !python_has("zenoh, rosbags, numpy", ROS2_PY) {
        return;
    }
    let rep = replay();
    let mut p = Pipeline::configured(name, &rep);
    // The capture listens to the driver's topic instead of replaying.
    let text = std::fs::read_to_string(&p.config).unwrap();
    let text = text
        .lines()
        .map(|l| if l.starts_with("source = ") { format!("source = {source}") } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&p.config, text).unwrap();
    let files = person_csvs(&rep, &p.scratch);
    p.start_router("router", p.port, &[]);
    for s in ["intent", "predict", "normalise", "capture"] {
        p.start_stage(s);
    }
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let intents = subscribe_stream(&session, &keys, Stream::Intent).await.unwrap();
    let health = subscribe(&session, &keys.health("capture", "capture")).await.unwrap();
    let skeletons = subscribe_stream(&session, &keys, Stream::Skeleton).await.unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2_driver.py");
    let log = p.scratch.path("driver.log");
    let mut driver = std::process::Command::new("python3")
        .arg(script)
        .args(driver_flag)
        .arg(format!("tcp/127.0.0.1:{}", p.port))
        .args(&files)
        .args(["--seconds", "40"])
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(std::process::Stdio::inherit())
        .spawn()
        .expect("python3");
    let mut bodies = BTreeSet::new();
    let what = format!("intents of every body from the ROS 2 driver\n{}", p.logs());
    collect_until(&intents, Duration::from_secs(60), &what, |r| {
        let i = IntentMsg::decode(&r.payload).expect("intent decodes");
        assert_eq!(i.sensor, "cam0");
        if i.stale_input_age_s.is_none() {
            bodies.insert(i.body);
        }
        bodies.len() == rep.recording.tracks.len()
    })
    .await;
    let want: BTreeSet<String> = (1..=rep.recording.tracks.len()).map(|b| format!("{prefix}{b}")).collect();
    assert_eq!(bodies, want);
    // The driver's confidence reaches the skeletons (the ZED stand-in says 90 %, tracking OK;
    // the Azure Kinect driver says nothing: 1).
    let want_conf = if driver_flag.is_some() { 0.9 } else { 1.0 };
    collect_until(&skeletons, Duration::from_secs(10), "a skeleton from the driver", |r| {
        let s = SkeletonMsg::decode(&r.payload).expect("skeleton decodes");
        assert!(s.confidence.iter().all(|c| (c - want_conf).abs() < 1e-6), "{:?}", s.confidence);
        true
    })
    .await;
    let driver_said = std::fs::read_to_string(&log).unwrap();
    assert!(driver_said.contains("subscriber seen"), "the driver never counted our subscription token: {driver_said}");
    // Garbage on the driver's key is counted; capture keeps serving.
    for _ in 0..5 {
        anticipate_bus::put_raw(&session, garbage_key, b"\x00\x01\x00\x00\xff\xff\xff\x7f".to_vec(), "").await.unwrap();
    }
    collect_until(&health, Duration::from_secs(20), &format!("capture counting the garbage\n{}", p.logs()), |r| {
        HealthMsg::decode(&r.payload).is_ok_and(|h| h.counters.malformed >= 5)
    })
    .await;
    collect_until(&intents, Duration::from_secs(10), "intents after the garbage", |r| {
        IntentMsg::decode(&r.payload).is_ok_and(|i| i.stale_input_age_s.is_none())
    })
    .await;
    p.assert_all_running("after the ROS 2 run");
    let _ = driver.kill();
    let _ = driver.wait();
    session.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_azure_kinect_driver_over_rmw_zenoh_feeds_the_pipeline() {
    a_live_driver_feeds_the_pipeline(
        "ros2",
        r#"{ kind = "ros2", driver = "azure_kinect", frame_id = "depth_camera_link" }"#,
        None,
        "0/body_tracking_data/visualization_msgs::msg::dds_::MarkerArray_/RIHS01_bad",
        "k",
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_zed_wrapper_over_rmw_zenoh_feeds_the_pipeline() {
    a_live_driver_feeds_the_pipeline(
        "ros2zed",
        r#"{ kind = "ros2", driver = "zed", frame_id = "zed_left_camera_frame" }"#,
        Some("--zed"),
        "0/zed/zed_node/body_trk/skeletons/zed_msgs::msg::dds_::ObjectsStamped_/RIHS01_bad",
        "z",
    )
    .await;
}

/// The `ros2` stage's topics as a ROS 2 listener sees them: decoded by rosbags, with the
/// attachment, under the publisher tokens `ros2 topic list` reads.
#[test]
fn the_ros2_stage_publishes_real_ros2_topics() {
    if !python_has("zenoh, rosbags, numpy", ROS2_PY) {
        return;
    }
    let rep = replay();
    let p =
        Pipeline::start("ros2out", &rep, &["ros2", "safety", "intent", "occupancy", "predict", "normalise", "capture"]);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2_listener.py");
    let out = std::process::Command::new("timeout")
        .args(["90", "python3", script, &format!("tcp/127.0.0.1:{}", p.port), "--count", "10"])
        .output()
        .expect("python3");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "listener failed: {}\n{}", String::from_utf8_lossy(&out.stderr), p.logs());
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"));
    for topic in
        ["anticipate/skeletons", "anticipate/zones", "anticipate/safety/state", "anticipate/safety/speed_scale"]
    {
        let msgs = v["seen"][topic].as_array().unwrap();
        assert!(msgs.len() >= 10, "{topic}: {} messages\n{}", msgs.len(), p.logs());
        assert!(msgs.iter().all(|m| m["attachment"] == 33), "{topic}: a sample without rmw_zenoh's attachment");
    }
    let skel = &v["seen"]["anticipate/skeletons"][0]["summary"];
    assert_eq!(skel[0], serde_json::json!(["forecast", "observed", "paths", "samples"]), "{skel}");
    assert_eq!(skel[1][0], 16, "the observed skeleton is 8 bones: {skel}");
    assert_eq!(skel[2], serde_json::json!(["world"]));
    // The mean future drawn is the forecast's, to the bit, for every one the listener also saw.
    let check = &v["forecast"];
    eprintln!("skeleton markers against the forecasts they came from: {check}");
    assert!(check["checked"].as_u64() >= Some(5) && check["mismatched"] == 0, "markers against forecasts: {check}");
    for m in v["seen"]["anticipate/safety/state"].as_array().unwrap() {
        assert!(["clear", "slow", "stop"].contains(&m["summary"].as_str().unwrap()), "{m}");
    }
    for m in v["seen"]["anticipate/safety/speed_scale"].as_array().unwrap() {
        assert!((0.0..=1.0).contains(&m["summary"].as_f64().unwrap()), "{m}");
    }
    let tokens: Vec<&str> = v["tokens"].as_array().unwrap().iter().filter_map(|t| t.as_str()).collect();
    for topic in ["%anticipate%skeletons", "%anticipate%safety%state"] {
        assert!(
            tokens.iter().any(|t| t.contains("/MP/") && t.contains(topic)),
            "no publisher token for {topic}: {tokens:?}"
        );
    }
    assert!(tokens.iter().any(|t| t.contains("/NN/") && t.ends_with("/anticipate")), "no node token: {tokens:?}");
}
