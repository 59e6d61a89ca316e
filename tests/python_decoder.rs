//! The binary forecast is decodable from Python with the standard library alone.

mod common;

use anticipate_core::messages::{ForecastMsg, WireMessage};

#[test]
fn python_decoder_reads_a_rust_forecast() {
    let frames = 50;
    let n = frames * 9 * 3;
    let f = ForecastMsg {
        stamp_s: 1.7e9,
        seq: 77,
        source_t_s: 3.25,
        sensor: "cam0".into(),
        body: "b1".into(),
        frame: "world".into(),
        method: "constant_velocity".into(),
        dt_s: 1.0 / 30.0,
        frames,
        mean_m: (0..n).map(|i| i as f32 * 0.001).collect(),
        variance_m2: (0..n).map(|i| 1e-4 + i as f32 * 1e-6).collect(),
        samples_m: (0..3).map(|s| (0..n).map(|i| 0.25 + 0.1 * s as f32 + i as f32 * 0.0007).collect()).collect(),
    };
    let scratch = common::Scratch::new("pydecode");
    let path = scratch.path("forecast.bin");
    std::fs::write(&path, f.encode()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/clients/python/anticipate_msgs.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(&path)
        .output()
        .expect("python3 must be installed for this test (.ci/run checks it)");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["body"], "b1");
    assert_eq!(v["seq"], 77);
    assert_eq!(v["frames"], 50);
    assert_eq!(v["samples"], 3);
    let hand = f.mean_at(0, 7);
    for k in 0..3 {
        assert!((v["first_r_hand_m"][k].as_f64().unwrap() - hand[k]).abs() < 1e-9);
    }
    // The sample as the Rust decoder reads it back: the same f32 numbers.
    let back = ForecastMsg::decode(&f.encode()).unwrap();
    let sample = back.sample_at(2, 49, 7);
    for k in 0..3 {
        assert_eq!(v["sample_last_r_hand_m"][k].as_f64().unwrap(), sample[k], "axis {k}");
    }
    let var = f.variance_at(49, 7);
    assert!((v["last_r_hand_var_m2"][2].as_f64().unwrap() - var[2]).abs() < 1e-9);
}
