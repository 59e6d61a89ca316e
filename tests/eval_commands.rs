//! The experiment commands on a dataset folder they have never seen: one written here in the
//! shared CSV format from the embedded recording (so this runs on a fresh clone too).

mod common;

use common::*;
use std::process::Command;

fn run(args: &[&str]) -> String {
    let out = Command::new(BIN).args(args).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{args:?}:\n{text}");
    text
}

fn non_empty(p: &std::path::Path) {
    let len = std::fs::metadata(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).len();
    assert!(len > 1000, "{} is only {len} bytes", p.display());
}

#[test]
fn mpe_samples_and_latent_run_on_an_unseen_folder() {
    let scratch = Scratch::new("evalcmds");
    let data = write_unseen_folder(&scratch);
    let models = models_dir();
    let (d, m) = (data.to_str().unwrap(), models.as_str());
    let out = scratch.path("mpe");
    let text = run(&["eval", "mpe", "--data", d, "--models", m, "--out", out.to_str().unwrap(), "--stride", "3"]);
    assert!(text.contains("mpjpe_m"), "{text}");
    let csv = std::fs::read_to_string(out.join("mpe.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("dataset,method,limb,frame,horizon_ms,mpe,variance,mpjpe_m,inside_1sigma,inside_2sigma,windows")
    );
    // The folder and pooled × 3 methods × 5 limbs × 50 frames, every value a finite number.
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2 * 3 * 5 * 50);
    for r in &rows {
        let f: Vec<&str> = r.split(',').collect();
        assert!(f[3..].iter().all(|v| v.parse::<f64>().is_ok_and(f64::is_finite)), "{r}");
    }
    // Every recording of the folder is of a person the model never saw: all of it is held out.
    assert!(rows.iter().all(|r| r.starts_with("pooled,") || r.starts_with("unseen,")), "{}", rows[0]);
    non_empty(&out.join("mpe.png"));

    // Cross-fitted: the calibration refit on one recording, scored on the other, both ways. The
    // baselines have nothing to refit: their rows are those of the plain run (to the last
    // printed digit: the merge sums the folds in another order).
    let cross = scratch.path("mpe-cross");
    let text = run(&[
        "eval",
        "mpe",
        "--data",
        d,
        "--models",
        m,
        "--out",
        cross.to_str().unwrap(),
        "--stride",
        "3",
        "--cross-fit",
    ]);
    assert!(text.contains("Calibration cross-fitted"), "{text}");
    let cross_csv = std::fs::read_to_string(cross.join("mpe.csv")).unwrap();
    let baseline_rows = |csv: &str| -> Vec<String> {
        csv.lines()
            .filter(|l| l.contains(",constant_velocity,") || l.contains(",zero_velocity,"))
            .map(String::from)
            .collect()
    };
    let (a, b) = (baseline_rows(&cross_csv), baseline_rows(&csv));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        let (fx, fy): (Vec<&str>, Vec<&str>) = (x.split(',').collect(), y.split(',').collect());
        assert_eq!(fx[..5], fy[..5]);
        for (u, v) in fx[5..].iter().zip(&fy[5..]) {
            let (u, v): (f64, f64) = (u.parse().unwrap(), v.parse().unwrap());
            assert!((u - v).abs() <= 2e-6 || (u.is_nan() && v.is_nan()), "{x} vs {y}");
        }
    }
    assert_eq!(cross_csv.lines().count(), csv.lines().count());
    let cvae_rows =
        |csv: &str| -> Vec<String> { csv.lines().filter(|l| l.contains(",cvae,")).map(String::from).collect() };
    assert_ne!(cvae_rows(&cross_csv), cvae_rows(&csv), "the refit calibration changed nothing");

    let out = scratch.path("samples");
    run(&[
        "eval",
        "samples",
        "--data",
        d,
        "--models",
        m,
        "--out",
        out.to_str().unwrap(),
        "--samples",
        "8",
        "--stride",
        "20",
    ]);
    let csv = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    assert!(csv.starts_with("method,ade_m,fde_m,apd_m,samples,windows\ncvae_best_of_8,"), "{csv}");
    let row = |name: &str| -> Vec<f64> {
        let line =
            csv.lines().find(|l| l.starts_with(&format!("{name},"))).unwrap_or_else(|| panic!("no {name}: {csv}"));
        line.split(',').skip(1).take(3).map(|v| v.parse().unwrap()).collect()
    };
    let (best, one, mean) = (row("cvae_best_of_8"), row("cvae_one_sample"), row("cvae_mean"));
    assert!(best[2] > 0.0, "sampled futures do not differ");
    // Many futures are worth having: the best of 8 is well below what one sample alone scores
    // (the samples spread where the truth goes, not in one direction).
    assert!(best[0] < 0.9 * one[0], "best-of-8 ADE {} not below one sample's {}", best[0], one[0]);
    assert!(
        mean[0] > 0.0 && mean[0] < one[0],
        "the mean ({}) should be a better single guess than one sample ({})",
        mean[0],
        one[0]
    );
    non_empty(&out.join("samples.png"));

    let out = scratch.path("latent");
    run(&["latent", "--data", d, "--label", "action", "--models", m, "--out", out.to_str().unwrap()]);
    let csv = std::fs::read_to_string(out.join("latent.csv")).unwrap();
    assert!(
        csv.lines().skip(1).any(|l| l.starts_with("bend,")) && csv.lines().skip(1).any(|l| l.starts_with("unbend,"))
    );
    non_empty(&out.join("latent.png"));
}

#[test]
fn reach_classification_runs_on_the_card_reach_data() {
    let Some(root) = shared_data() else {
        eprintln!("../shared/data not found: the reach folder is not in the repository (no licence stated)");
        return;
    };
    let scratch = Scratch::new("reach");
    let out = scratch.path("reach");
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/right_hand");
    let data = root.join("kinect2-card-reach");
    let text = run(&[
        "eval",
        "reach",
        "--data",
        data.to_str().unwrap(),
        "--models",
        models.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(text.contains("| cvae |"), "{text}");
    let csv = std::fs::read_to_string(out.join("reach.csv")).unwrap();
    let rate = |m: &str, p: &str| -> f64 {
        csv.lines().find(|l| l.starts_with(&format!("{m},{p},"))).unwrap().split(',').nth(3).unwrap().parse().unwrap()
    };
    // Holding the hand where it is, and the CVAE, are right once the hand is at the target;
    // linear extrapolation carries the hand's last velocity on past it (the end of its forecast
    // is scored), so it misses some; the rates are rates.
    for m in ["cvae", "current_position"] {
        assert!(rate(m, "100") > 0.9, "{m} at 100 %: {}", rate(m, "100"));
    }
    assert!(rate("linear_extrapolation", "100") > 0.8, "{}", rate("linear_extrapolation", "100"));
    for m in ["cvae", "linear_extrapolation", "current_position"] {
        assert!((0.0..=1.0).contains(&rate(m, "20")));
    }
    // The CVAE decides early (Table I's 20 %), well above both baselines.
    assert!(rate("cvae", "20") > rate("linear_extrapolation", "20") + 0.2, "{}", rate("cvae", "20"));
    let md = std::fs::read_to_string(out.join("reach.md")).unwrap();
    assert!(md.contains("| all |") && md.contains("Wilson"), "{md}");
    non_empty(&out.join("reach.png"));
}

/// `train --calibration-folds 2` on a folder of four people: the calibration is fit on the
/// training people's out-of-fold forecasts (the card says so), each fold's network is saved
/// holding out the model's people and its fold's, the folds share out the training people,
/// and `calibrate --from` the fold networks refits the same calibration value for value.
#[test]
fn train_fits_the_calibration_out_of_fold_and_calibrate_from_the_folds_repeats_it() {
    let scratch = Scratch::new("oof");
    let data = write_take_folder(&scratch, "people", &[("a", false), ("b", true), ("c", false), ("d", true)]);
    let out = scratch.path("model");
    let (d, o) = (data.to_str().unwrap(), out.to_str().unwrap());
    let common = ["--data", d, "--max-epochs", "2", "--patience", "1", "--stride", "4"];
    let refused =
        Command::new(BIN).args(["train", "--out", o, "--calibration-folds", "1"]).args(common).output().unwrap();
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && text.contains("--calibration-folds 1"), "{text}");
    let refused = Command::new(BIN)
        .args(["train", "--out", o, "--onset-frames", "5", "--no-calibration"])
        .args(common)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && text.contains("--onset-frames 5"), "{text}");

    let text = run(&[
        &["train", "--out", o, "--calibration-folds", "2", "--half-weights", "--onset-frames", "10"][..],
        &common[..],
    ]
    .concat());
    assert!(text.contains("fold 2/2:"), "{text}");
    let json = |dir: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("model.json")).unwrap()).unwrap()
    };
    let model = json(&out);
    let fit_on = model["card"]["calibration_fit"].as_str().unwrap();
    assert!(fit_on.contains("out of fold"), "{fit_on}");
    let recordings = |v: &serde_json::Value| -> std::collections::BTreeSet<String> {
        v["card"]["valid_recordings"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().to_string()).collect()
    };
    let held = recordings(&model);
    assert_eq!(held.len(), 1, "one of four people held out: {held:?}");
    let folds: Vec<std::path::PathBuf> = (1..=2).map(|f| out.join("folds").join(format!("fold-{f}-of-2"))).collect();
    let own: Vec<std::collections::BTreeSet<String>> =
        folds.iter().map(|f| recordings(&json(f)).difference(&held).cloned().collect()).collect();
    for (f, r) in folds.iter().zip(&own) {
        assert!(recordings(&json(f)).is_superset(&held), "{} trained on the model's held-out person", f.display());
        assert!(!r.is_empty(), "{} forecasts nobody", f.display());
    }
    assert!(own[0].is_disjoint(&own[1]), "{own:?}");
    assert_eq!(own[0].len() + own[1].len(), 3, "the folds share out the three training people: {own:?}");

    let again = scratch.path("again");
    let fold_args: Vec<&str> = folds.iter().map(|f| f.to_str().unwrap()).collect();
    run(&[&["calibrate", "--models", o, "--data", d, "--out", again.to_str().unwrap(), "--from"][..], &fold_args[..]]
        .concat());
    let cal = |v: &serde_json::Value| -> Vec<serde_json::Value> {
        v["limbs"].as_array().unwrap().iter().map(|l| l["calibration"].clone()).collect()
    };
    let (first, second) = (cal(&model), cal(&json(&again)));
    assert!(first.iter().all(|c| c.is_object()), "a limb without calibration");
    assert!(first.iter().all(|c| c["onset_frames"] == 10), "the onset asked for is not recorded");
    assert_eq!(first, second, "calibrate --from the fold networks (keeping the model's onset) fit another calibration");
    assert_eq!(json(&again)["card"]["calibration_folds"], 2);
    // Without the onset the standing classes' first frames keep the blend's motion.
    let without = scratch.path("without-onset");
    run(&[
        &["calibrate", "--models", o, "--data", d, "--out", without.to_str().unwrap(), "--onset-frames", "0", "--from"]
            [..],
        &fold_args[..],
    ]
    .concat());
    let third = cal(&json(&without));
    assert!(third.iter().all(|c| c["onset_frames"] == 0));
    assert_ne!(first, third, "the onset changed nothing");

    // Cross-fitted, the fold networks' forecasts stay in each refit; without them it refuses.
    let cross = scratch.path("cross");
    run(&["eval", "mpe", "--data", d, "--models", o, "--out", cross.to_str().unwrap(), "--cross-fit"]);
    std::fs::remove_dir_all(&folds[1]).unwrap();
    let refused = Command::new(BIN)
        .args(["eval", "mpe", "--data", d, "--models", o, "--out", cross.to_str().unwrap(), "--cross-fit"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && text.contains("fold-2-of-2") && text.contains("missing"), "{text}");
}
