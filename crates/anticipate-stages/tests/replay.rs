//! The stages chained by their pure steps, without Zenoh: replaying a recording gives the same
//! output every time, and the outputs make sense for the scene.

use anticipate_core::config::{PipelineConfig, PredictMethod};
use anticipate_core::messages::{ForecastMsg, IntentMsg, OccupancyMsg, WireMessage};
use anticipate_stages::capture::CaptureStage;
use anticipate_stages::intent::IntentStage;
use anticipate_stages::normalise::NormaliseStage;
use anticipate_stages::occupancy::OccupancyStage;
use anticipate_stages::predict::PredictStage;
use anticipate_stages::Stage;

const CONFIG: &str = include_str!("../../../pipeline.toml");

struct Run {
    frames: u64,
    forecasts: Vec<ForecastMsg>,
    intents: Vec<IntentMsg>,
    occupancy: Vec<OccupancyMsg>,
}

fn replay_once(method: PredictMethod) -> Run {
    let mut cfg = PipelineConfig::from_toml_str(CONFIG, "pipeline.toml").unwrap();
    cfg.predict.method = method;
    // The shipped model, wherever the test runs from.
    cfg.predict.model_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(&cfg.predict.model_dir);
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let mut capture = CaptureStage::new(&rec, &cfg.capture.sensor, cfg.capture.rate_hz, false).unwrap();
    let mut normalise = NormaliseStage::from_config(&cfg);
    let mut predict = PredictStage::from_config(&cfg.predict).unwrap();
    let mut intent = IntentStage::from_config(&cfg);
    let mut occupancy = OccupancyStage::from_config(&cfg);
    let mut run = Run { frames: capture.length(), forecasts: vec![], intents: vec![], occupancy: vec![] };
    let mut t = 1000.0;
    while let Some(skeletons) = capture.step(t) {
        t += 1.0 / 30.0;
        for s in skeletons {
            // Through the wire format, as on the bus.
            let s = WireMessage::decode(&s.encode()).unwrap();
            let Some(pose) = normalise.process(s).unwrap() else { continue };
            let Some(f) = predict.process(pose).unwrap() else { continue };
            let f = ForecastMsg::decode(&f.encode()).unwrap();
            run.intents.push(intent.process(f.clone()).unwrap().unwrap());
            run.occupancy.push(occupancy.process(f.clone()).unwrap().unwrap());
            run.forecasts.push(f);
        }
    }
    run
}

#[test]
fn replaying_a_recording_gives_the_same_output() {
    // The CVAE with sampled futures: seeded, so a replay repeats exactly.
    let a = replay_once(PredictMethod::Cvae);
    let b = replay_once(PredictMethod::Cvae);
    assert!(a.forecasts.iter().all(|f| f.samples_m.len() == 10 && f.method.starts_with("cvae:")));
    // One forecast per frame once the first 50-frame window is full.
    assert_eq!(a.forecasts.len() as u64, a.frames - 49);
    assert_eq!(a.forecasts, b.forecasts);
    assert_eq!(a.intents, b.intents);
    assert_eq!(a.occupancy, b.occupancy);
}

#[test]
fn the_bend_is_anticipated_before_the_hand_gets_there() {
    // The stages' logic on the demo scene, with the baseline that extrapolates the bend (the
    // shipped CVAE saw no crouching in training, and predicts the entry only as it happens).
    let run = replay_once(PredictMethod::ConstantVelocity);
    // The hand reaches the floor bin (z < 0.35 m) around frame 140; the intent must have
    // switched to `floor` before, and the zone must have been predicted to be entered.
    let floor_first = run.intents.iter().position(|i| i.top.as_ref().unwrap().id == "floor").expect("floor never top");
    let entered = run
        .forecasts
        .iter()
        .position(|f| (0..9).any(|j| f.mean_at(0, j)[2] < 0.35 && f.mean_at(0, j)[0] > 0.0))
        .expect("no joint ever near the floor bin");
    assert!(floor_first < entered, "intent `floor` at forecast {floor_first}, hand at the floor at {entered}");
    let zone_first = run
        .occupancy
        .iter()
        .position(|o| o.zones.iter().any(|z| z.id == "floor_bin" && z.probability > 0.5))
        .expect("floor_bin never predicted");
    assert!(zone_first < entered, "floor_bin predicted at {zone_first}, entered at {entered}");
    for i in &run.intents {
        let s: f64 = i.targets.iter().map(|t| t.probability).sum();
        assert!((s - 1.0).abs() < 1e-9);
    }
}
