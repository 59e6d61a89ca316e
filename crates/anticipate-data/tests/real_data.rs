//! Core math and importers on real recordings from `../shared/data`; on a fresh clone without
//! `../shared`, the same checks run on the embedded mocap take.

use anticipate_core::normalise::{denormalise, normalise};
use anticipate_data::dataset::{Dataset, Filter};
use anticipate_data::recording::Track;
use anticipate_data::resample::{resample, DEFAULT_MAX_GAP_S};
use anticipate_data::{embedded, DataError};
use std::path::{Path, PathBuf};

fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    p.join("README.md").exists().then_some(p)
}

/// A few tracks of each 9-joint dataset, or the embedded take.
fn real_tracks() -> Vec<Track> {
    let Some(root) = shared_data() else {
        eprintln!("../shared/data not found: checking the embedded fixture only");
        return embedded::recording("mocapbank-bend").unwrap().tracks;
    };
    let mut out = embedded::recording("mocapbank-bend").unwrap().tracks;
    for name in ["nite-interaction", "zed-handover", "msr-action3d"] {
        let ds = Dataset::open(&root.join(name)).unwrap();
        for row in ds.select(&Filter::default()).step_by(97).take(4) {
            out.push(ds.load(row).unwrap_or_else(|e| panic!("{e}")));
        }
    }
    out
}

#[test]
fn inverse_of_normalise_reproduces_real_frames() {
    let mut checked = 0;
    for track in real_tracks() {
        for f in &track.frames {
            let n = match normalise(f) {
                Ok(n) => n,
                // A collapsed joint in a noisy source is reported, not silently "fixed".
                Err(e) => panic!("{} ({}): {e}", track.name, track.layout),
            };
            let back = denormalise(&n.root_m, &n.unit, &n.bones);
            for j in 0..9 {
                let err = (back[j] - f[j]).norm();
                assert!(err < 1e-6, "{}: joint {j} off by {err} m", track.name);
            }
            checked += 1;
        }
    }
    assert!(checked > 400, "only {checked} frames checked");
}

#[test]
fn irregular_nite_resamples_to_the_model_rate() {
    let Some(root) = shared_data() else { return };
    let ds = Dataset::open(&root.join("nite-interaction")).unwrap();
    let row = ds.rows.iter().find(|r| r.fps < 31.5 && r.fps > 31.0).unwrap();
    let track = ds.load(row).unwrap();
    let segs = resample(&track, 30.0, DEFAULT_MAX_GAP_S);
    assert_eq!(segs.len(), 1, "NiTE has no gap over 54 ms");
    let expect = (track.duration_s() * 30.0).floor() as usize + 1;
    assert!((segs[0].len() as i64 - expect as i64).abs() <= 1);
    for w in segs[0].t_s.windows(2) {
        assert!((w[1] - w[0] - 1.0 / 30.0).abs() < 1e-9);
    }
}

/// Mean of (hand midpoint − root) · ((R_SHOULDER − L_SHOULDER) × (NECK − ROOT)): in a
/// right-handed frame right × up points behind the person, so hands held in front give < 0.
fn hands_behind_score(t: &Track) -> f64 {
    let s: f64 = t
        .frames
        .iter()
        .map(|f| {
            let back = (f[3] - f[4]).cross(&(f[2] - f[0]));
            let hands = (f[7] + f[8]) * 0.5 - f[0];
            hands.dot(&back.normalize())
        })
        .sum();
    s / t.frames.len() as f64
}

#[test]
fn every_layout_comes_out_right_handed() {
    let Some(root) = shared_data() else { return };
    for (name, action) in [("nite-interaction", "shaking"), ("zed-handover", "handover"), ("msr-action3d", "5")] {
        let ds = Dataset::open(&root.join(name)).unwrap();
        for row in ds.rows.iter().filter(|r| r.action == action).take(6) {
            let t = ds.load(row).unwrap();
            let score = hands_behind_score(&t);
            assert!(score < 0.0, "{name}/{}: hands behind the body ({score:.3} m): frame is left-handed", row.file);
        }
    }
}

#[test]
fn dataset_filters_by_split_and_subject() {
    let Some(root) = shared_data() else { return };
    let ds = Dataset::open(&root.join("msr-action3d")).unwrap();
    let f = Filter { subjects: vec!["s01".into()], actions: vec!["1".into()], ..Default::default() };
    let rows: Vec<_> = ds.select(&f).collect();
    assert!(!rows.is_empty());
    assert!(rows.iter().all(|r| r.subject == "s01" && r.action == "1"));
    let rec = ds.recording(&rows[0].recording).unwrap();
    assert_eq!(rec.tracks.len(), 1);
    // MSR has per-joint confidence columns: they reach the track.
    assert!(rec.tracks[0].confidence.iter().any(|c| c.iter().any(|&v| v < 1.0)));
}

#[test]
fn malformed_csv_file_error_names_file_and_line() {
    let dir = std::env::temp_dir().join(format!("anticipate-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("broken.csv");
    let mut text = anticipate_data::layout::model_header();
    text.push('\n');
    let row = |t: f64| format!("{t}{}\n", ",0.1".repeat(27));
    text.push_str(&row(0.0));
    text.push_str(&row(0.033));
    text.push_str("0.066,0.1,oops\n");
    std::fs::write(&path, text).unwrap();
    let e = anticipate_data::recording::load_track(&path).unwrap_err();
    assert!(matches!(e, DataError::Parse { line: 4, .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("broken.csv:4:"), "{msg}");
    std::fs::remove_dir_all(&dir).ok();
}
