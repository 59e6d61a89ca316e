//! Limits, tried from outside: a flood of skeletons with new body ids and an oversize message,
//! sent to real stage processes through a real router. Each stage's memory must stay bounded,
//! every message must be counted (received, or dropped by a full queue), and the real person
//! in view must keep being served.

mod common;

use anticipate_bus::{now_s, subscribe, subscribe_stream};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{ForecastMsg, HealthMsg, SkeletonMsg, WireMessage};
use anticipate_core::skeleton::skeleton_to_arrays;
use common::*;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

const FLOOD: usize = 200_000;
const FLOOD_S: f64 = 10.0;

/// Resident memory of a process, MB.
fn rss_mb(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_new_bodies_leaves_memory_bounded_and_the_real_person_served() {
    let rep = embedded_replay();
    let mut p = Pipeline::configured("flood", &rep);
    // Forget silent bodies sooner than the default, so the test sees it happen.
    let cfg = std::fs::read_to_string(&p.config).unwrap().replace(
        "max_age_s = 0.5",
        "max_age_s = 0.5\nmax_bodies = 32\nforget_after_s = 2.0\nmax_message_bytes = 1048576",
    );
    std::fs::write(&p.config, cfg).unwrap();
    p.start_router("router", p.port, &[]);
    for s in ["predict", "normalise", "capture"] {
        p.start_stage(s);
    }
    let session = client(p.port).await;
    let keys = Keys::new("lab").unwrap();
    let forecasts = subscribe_stream(&session, &keys, Stream::Forecast).await.unwrap();
    let health = subscribe(&session, &keys.all_health()).await.unwrap();
    // The one person of the replay.
    let mut real = String::new();
    collect_until(&forecasts, Duration::from_secs(60), &format!("the real person's forecasts\n{}", p.logs()), |r| {
        real = ForecastMsg::decode(&r.payload).expect("forecast decodes").body;
        true
    })
    .await;
    // Settled: windows full, the model loaded.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let pids: BTreeMap<String, u32> =
        ["normalise", "predict"].iter().map(|s| (s.to_string(), p.proc(s).child.id())).collect();
    let before: BTreeMap<String, f64> = pids.iter().map(|(s, pid)| (s.clone(), rss_mb(*pid))).collect();
    drain_for(&forecasts, Duration::from_millis(10)).await;

    // The flood: new body ids at 20 000 a second, paced in bursts, the put blocking rather than
    // dropping at this end (so every one reaches the router), plus one 2 MB message.
    let template = SkeletonMsg {
        stamp_s: 0.0,
        seq: 0,
        source_t_s: 0.0,
        sensor: "cam0".into(),
        body: String::new(),
        frame: "sensor/cam0".into(),
        joints_m: skeleton_to_arrays(&rep.recording.tracks[0].frames[0]),
        confidence: [1.0; anticipate_core::skeleton::JOINT_COUNT],
    };
    let flooder = {
        let (session, keys, template) = (session.clone(), keys.clone(), template.clone());
        tokio::spawn(async move {
            let start = Instant::now();
            let burst = 1000;
            for i in 0..FLOOD {
                if i % burst == 0 {
                    let due = Duration::from_secs_f64(FLOOD_S * i as f64 / FLOOD as f64);
                    tokio::time::sleep(due.saturating_sub(start.elapsed())).await;
                }
                let m = SkeletonMsg { stamp_s: now_s(), body: format!("f{i}"), ..template.clone() };
                session
                    .put(keys.data(&m.source(), Stream::Skeleton), m.encode())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .await
                    .unwrap();
            }
            let big = vec![b'{'; 2 << 20];
            session.put("anticipate/lab/cam0/huge/skeleton", big).await.unwrap();
            start.elapsed().as_secs_f64()
        })
    };
    // Meanwhile: the stages' memory, and the real person's forecasts.
    let mut peak = before.clone();
    let mut served = 0usize;
    let t0 = Instant::now();
    while !flooder.is_finished() {
        for r in drain_for(&forecasts, Duration::from_millis(250)).await {
            served += usize::from(ForecastMsg::decode(&r.payload).is_ok_and(|f| f.body == real));
        }
        for (s, pid) in &pids {
            let m = peak.get_mut(s).unwrap();
            *m = m.max(rss_mb(*pid));
        }
    }
    let flood_s = flooder.await.unwrap();
    let during_s = t0.elapsed().as_secs_f64();
    p.assert_all_running("after the flood");
    eprintln!(
        "flood: {FLOOD} new bodies in {flood_s:.1} s; the real person's forecasts meanwhile: {served} ({:.1}/s)",
        served as f64 / during_s
    );
    for (s, b) in &before {
        eprintln!("{s}: resident {b:.1} MB before, peak {:.1} MB during the flood", peak[s]);
    }

    // Counted: every flood message received or dropped by a full queue, the body bound and the
    // oversize message refused, the flood's bodies forgotten once silent.
    let mut last: BTreeMap<String, HealthMsg> = BTreeMap::new();
    collect_until(&health, Duration::from_secs(20), &format!("the flood counted and forgotten\n{}", p.logs()), |r| {
        let h = HealthMsg::decode(&r.payload).expect("health decodes");
        last.insert(h.stage.clone(), h);
        last.get("normalise").is_some_and(|h| {
            let c = &h.counters;
            c.received + c.overload > FLOOD as u64 && c.oversize == 1 && c.forgotten >= 31
        })
    })
    .await;
    let n = &last["normalise"];
    eprintln!("normalise: {:?}, {} bodies held", n.counters, n.bodies.len());
    let c = &n.counters;
    assert!(c.refused_bodies > 0, "{c:?}");
    assert!(n.bodies.len() <= 32, "normalise holds {} bodies", n.bodies.len());

    // Bounded: the issue saw +343 MB in predict and +74 MB in normalise, still growing.
    for (s, b) in &before {
        assert!(peak[s] - b < 40.0, "{s} grew from {b:.1} MB to {:.1} MB", peak[s]);
    }
    // Served: the real person kept its forecasts through the flood, and after it.
    assert!(served as f64 / during_s > 3.0, "the real person got {served} forecasts in {during_s:.1} s of flood");
    collect_until(
        &forecasts,
        Duration::from_secs(10),
        &format!("the real person after the flood\n{}", p.logs()),
        |r| ForecastMsg::decode(&r.payload).is_ok_and(|f| f.body == real),
    )
    .await;
    session.close().await.unwrap();
}
