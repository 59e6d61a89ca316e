//! Record and replay: `anticipate record` captures a running pipeline's keys (ours and the ROS 2
//! output's) into MCAP, independent readers (PyPI `mcap`, `mcap-ros2-support`) read it, and
//! `anticipate replay` of that file gives the forecasts the live pipeline made, bit for bit, and
//! the same file every time.

mod common;

use anticipate_bus::subscribe_stream;
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, WireMessage};
use common::*;
use std::collections::BTreeMap;
use std::process::Command;
use std::time::{Duration, Instant};

/// Forecasts of a recording by (body, source time in ns), the stamp left out (wall clock live).
fn forecasts(path: &std::path::Path, keys: &Keys, stream: Stream) -> BTreeMap<(String, i64), ForecastMsg> {
    let mut out = BTreeMap::new();
    for m in anticipate_record::read(path).unwrap_or_else(|e| panic!("{e}")) {
        // The sampled forecasts and the means sent ahead share the encoding; the key tells them apart.
        let on_stream = keys.parse(m.key.as_deref().unwrap_or(&m.topic)).is_ok_and(|(_, s)| s == stream);
        if m.message_encoding == ForecastMsg::encoding() && on_stream {
            let mut f = ForecastMsg::decode(&m.data).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            f.stamp_s = 0.0;
            out.insert((f.body.clone(), (f.source_t_s * 1e9).round() as i64), f);
        }
    }
    out
}

fn wait_exit(p: &mut Proc, within: Duration, what: &str) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = p.child.try_wait().unwrap() {
            return s;
        }
        assert!(start.elapsed() < within, "{what}: still running after {within:?}\n{}", p.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_pipeline_replays_to_bit_identical_forecasts() {
    let rep = common::replay();
    let mut p = Pipeline::configured("record", &rep);
    // One pass, so the recording holds every frame exactly once.
    let text = std::fs::read_to_string(&p.config).unwrap().replace("loop = true", "loop = false");
    std::fs::write(&p.config, text).unwrap();
    p.start_router("router", p.port, &[]);
    for s in ["ros2", "safety", "intent", "occupancy", "predict", "normalise"] {
        p.start_stage(s);
    }
    let rec_path = p.scratch.path("live.mcap");
    let rec_arg = rec_path.display().to_string();
    let mut recorder = spawn(&p.scratch, "record", &["record", "--config", &p.config, "--out", &rec_arg]);
    let start = Instant::now();
    while !recorder.log_text().contains("recording ") {
        assert!(start.elapsed() < Duration::from_secs(30), "the recorder never subscribed\n{}", recorder.log_text());
        assert!(recorder.is_running(), "the recorder stopped\n{}", recorder.log_text());
        std::thread::sleep(Duration::from_millis(50));
    }
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let live = subscribe_stream(&session, &keys, Stream::Forecast).await.unwrap();
    let skeletons = subscribe_stream(&session, &keys, Stream::Skeleton).await.unwrap();
    p.start_stage("capture");
    // The capture ends after one pass; then the pipeline drains.
    let status = wait_exit(p.proc("capture"), Duration::from_secs(90), "the capture's one pass");
    assert!(status.success(), "capture failed\n{}", p.logs());
    p.proc("capture").killed = true; // ended as it should, not a crash
    let _ = drain_for(&live, Duration::from_secs(2)).await;
    let seen_skeletons = drain_for(&skeletons, Duration::from_millis(100)).await.len();
    // Ctrl-C ends a recording cleanly.
    assert!(Command::new("kill").args(["-INT", &recorder.child.id().to_string()]).status().unwrap().success());
    let status = wait_exit(&mut recorder, Duration::from_secs(30), "the recorder after SIGINT");
    let said = recorder.log_text();
    assert!(status.success() && said.contains("wrote "), "the recorder did not finish: {said}");
    assert!(said.contains(" 0 dropped"), "the recorder dropped messages: {said}");
    p.assert_all_running("after recording");

    let live_forecasts = forecasts(&rec_path, &keys, Stream::Forecast);
    let live_means = forecasts(&rec_path, &keys, Stream::ForecastMean);
    assert!(live_forecasts.len() > 50, "{} forecasts recorded\n{said}", live_forecasts.len());
    assert!(live_means.len() >= live_forecasts.len(), "{} means recorded\n{said}", live_means.len());

    // Independent readers: the file is what a viewer expects.
    if python_has("mcap, mcap_ros2", "mcap mcap-ros2-support") {
        let o = Command::new("python3")
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/mcap_check.py"))
            .arg(&rec_path)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "mcap_check: {}{text}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"));
        assert_eq!(v["profile"], "ros2");
        let both = live_forecasts.len() + live_means.len();
        assert_eq!(v["encodings"][ForecastMsg::encoding()].as_u64(), Some(both as u64), "forecasts and means: {v}");
        assert_eq!(
            v["json"]["anticipate/skeleton/v1"].as_u64(),
            Some(seen_skeletons as u64),
            "every skeleton the test saw is in the file: {v}"
        );
        assert!(v["json"]["anticipate/intent/v1"].as_u64() > Some(50), "{v}");
        let markers = v["ros2"]["visualization_msgs/msg/MarkerArray"].as_u64().unwrap_or(0);
        assert!(markers > 100, "the ROS 2 output's markers are in the file, decoded from their schema: {v}");
        assert!(v["markers"]["/anticipate/skeletons:samples"].as_u64() > Some(0), "{v}");
        assert!(v["states"].as_object().is_some_and(|s| !s.is_empty()) && v["scales"].as_u64() > Some(0), "{v}");
    }

    // Replaying the recording: the forecasts the live pipeline made, bit for bit (their samples
    // are seeded by body and frame, so nothing the live run did before a window matters).
    let a = p.replay_file(&rec_path, "replay-a.mcap");
    let b = p.replay_file(&rec_path, "replay-b.mcap");
    assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(), "two replays of one file differ");
    let replayed = forecasts(&a, &keys, Stream::Forecast);
    let mut same = 0;
    for (k, f) in &live_forecasts {
        let r = replayed.get(k).unwrap_or_else(|| panic!("live forecast {k:?} is not in the replay"));
        assert_eq!((r.seq, &r.method, r.frames), (f.seq, &f.method, f.frames), "{k:?}");
        assert!(r.mean_m == f.mean_m, "{k:?}: the mean differs");
        assert!(r.variance_m2 == f.variance_m2, "{k:?}: the variance differs");
        assert!(r.samples_m == f.samples_m && !r.samples_m.is_empty(), "{k:?}: the samples differ");
        same += 1;
    }
    eprintln!("{same} live forecasts replayed bit-identically ({} in the replay)", replayed.len());
    let replayed_means = forecasts(&a, &keys, Stream::ForecastMean);
    for (k, f) in &live_means {
        let r = replayed_means.get(k).unwrap_or_else(|| panic!("live mean forecast {k:?} is not in the replay"));
        assert!(
            r.mean_m == f.mean_m && r.variance_m2 == f.variance_m2 && r.samples_m.is_empty(),
            "{k:?}: the means differ"
        );
    }

    // A picture of one moment; a moment outside the file is refused, saying its span.
    let png = p.scratch.path("view.png");
    let render = |at: &str| {
        Command::new(BIN)
            .args(["render", "--config", &p.config])
            .arg(&a)
            .args(["--at", at, "--out"])
            .arg(&png)
            .output()
            .unwrap()
    };
    let o = render("3");
    assert!(o.status.success(), "render: {}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000, "{} bytes of PNG", bytes.len());
    assert!(p.scratch.path("view.svg").exists());
    let o = render("1000");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("replay-a.mcap") && e.contains("spans 0 to"), "{e}");
    session.close().await.unwrap();
}
