//! Real burn training of a small CVAE on the embedded recording, the lean inference path against
//! burn's forward, model files and their refusal when broken, and sampled futures.

use anticipate_core::sequence::NormSequence;
use anticipate_data::sequences::track_sequences;
use anticipate_model::cvae::config::CvaeConfig;
use anticipate_model::cvae::file::{load_model, save_model, LimbEntry, ModelCard, ModelFile, FORMAT, FORMAT_VERSION};
use anticipate_model::cvae::lean::{LeanNet, Scratch};
use anticipate_model::cvae::net::LimbNet;
use anticipate_model::cvae::train::{limb_windows, train_limb, TrainOptions};
use anticipate_model::cvae::CvaePredictor;
use anticipate_model::{PastWindow, Predictor};
use burn::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn small_config() -> CvaeConfig {
    CvaeConfig {
        past_frames: 20,
        future_frames: 10,
        encoder_units: 32,
        transitioner_units: 12,
        decoder_units: 32,
        latent: 6,
        ..CvaeConfig::improved()
    }
}

/// The embedded take, split in time: the first 70 % trains, the rest validates.
fn sequences() -> (NormSequence, NormSequence) {
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let s = track_sequences(&rec.tracks[0], None, 30.0).remove(0);
    let cut = s.len() * 7 / 10;
    let part = |a: usize, b: usize| NormSequence {
        root_m: s.root_m[a..b].to_vec(),
        unit: s.unit[a..b].to_vec(),
        bones: s.bones[a..b].to_vec(),
        world_m: s.world_m[a..b].to_vec(),
        arm_standin: s.arm_standin[a..b].to_vec(),
        ..s.clone()
    };
    (part(0, cut), part(cut, s.len()))
}

fn scratch_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("anticipate-model-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

struct Trained {
    cfg: CvaeConfig,
    file: ModelFile,
    nets: Vec<anticipate_model::cvae::net::LimbNet>,
    first_ll: f64,
    best_ll: f64,
}

fn train_small(seed: u64) -> Trained {
    let cfg = small_config();
    let (tr, va) = sequences();
    let opts =
        TrainOptions { max_epochs: 25, patience: 25, batch: 64, learning_rate: 3e-3, seed, ..Default::default() };
    let mut entries = Vec::new();
    let mut nets = Vec::new();
    let (mut first_ll, mut best_ll) = (0.0, 0.0);
    for limb in &cfg.limbs {
        let tw = limb_windows(&cfg, limb, &[&tr], 1);
        let vw = limb_windows(&cfg, limb, &[&va], 1);
        assert!(tw.n > 200 && vw.n > 50, "{} {}", tw.n, vw.n);
        let (net, st, fig, reports) = train_limb(&cfg, limb, &tw, &vw, &opts, &mut |_| {});
        if limb.name == "right_arm" {
            first_ll = reports[0].valid_log_likelihood;
            best_ll = fig.valid_log_likelihood;
        }
        entries.push(LimbEntry {
            name: limb.name.clone(),
            file: format!("{}.bpk", limb.name),
            in_dim: tw.in_dim,
            out_dim: tw.out_dim,
            standardiser: st,
            calibration: None,
        });
        nets.push(net);
    }
    let file = ModelFile {
        format: FORMAT.into(),
        version: FORMAT_VERSION,
        id: "test".into(),
        config: cfg.clone(),
        limbs: entries,
        card: ModelCard {
            data: vec!["embedded".into()],
            split: "time".into(),
            valid_recordings: vec![],
            valid_subjects: vec![],
            split_rules: Default::default(),
            command: "test".into(),
            seed,
            wall_time_s: 0.0,
            limbs: BTreeMap::new(),
            notes: vec![],
            calibration_fit: String::new(),
            calibration_folds: 0,
        },
    };
    Trained { cfg, file, nets, first_ll, best_ll }
}

/// The lean path's means of the standardised window `x` beside burn's forward of the same
/// network, held within 1e-4; the lean mean.
fn lean_matches_burn(lean: &LeanNet, net: &LimbNet, x: &[f32], device: &Device, what: &str) -> Vec<f32> {
    let (mu, lv) = lean.mean(x, &mut Scratch::default());
    let out = net.forward(Tensor::<2>::from_data(TensorData::new(x.to_vec(), [1, x.len()]), device), None);
    let bmu = out.y_mu.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    let blv = out.y_logvar.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    for (a, b) in mu.iter().zip(&bmu).chain(lv.iter().zip(&blv)) {
        assert!((a - b).abs() < 1e-4, "{what}: lean {a} vs burn {b}");
    }
    mu
}

#[test]
fn training_learns_round_trips_through_files_and_matches_the_lean_path() {
    let t = train_small(5);
    assert!(t.best_ll > t.first_ll + 1.0, "validation log-likelihood {} → {}", t.first_ll, t.best_ll);

    let dir = scratch_dir("roundtrip");
    save_model(&dir, &t.file, t.nets.clone()).unwrap();
    let device = Device::flex();
    let (file, nets) = load_model(&dir, &device).unwrap();
    assert_eq!(file, t.file);

    // The lean path computes what burn computes, from the same loaded weights.
    let (seq, _) = sequences();
    let past = PastWindow { root_m: &seq.root_m[..t.cfg.past_frames], unit: &seq.unit[..t.cfg.past_frames] };
    let limb = &t.cfg.limbs[2];
    let rot = anticipate_model::cvae::features::heading(&t.cfg, &past.unit[past.len() - 1]);
    let mut x = anticipate_model::cvae::features::encode_past(&t.cfg, limb, &past, &rot);
    file.limbs[2].standardiser.x(&mut x);
    let lean = LeanNet::from_burn(&nets[2]);
    let mu = lean_matches_burn(&lean, &nets[2], &x, &device, "f32");
    assert!(!lean.is_half(), "trained weights are f32 numbers");

    // Rounded to half precision and written: the lean path stores half the bytes and still
    // computes what burn computes on the loaded (rounded) weights.
    let half_dir = scratch_dir("roundtrip-half");
    save_model(&half_dir, &t.file, t.nets.iter().map(|n| n.clone().round_to_half()).collect()).unwrap();
    let (_, half_nets) = load_model(&half_dir, &device).unwrap();
    let half = LeanNet::from_burn(&half_nets[2]);
    assert!(half.is_half(), "rounded weights load as half precision");
    let hmu = lean_matches_burn(&half, &half_nets[2], &x, &device, "half");
    // Rounding moved the forecast, but by far less than its own scale.
    let moved = hmu.iter().zip(&mu).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 0.0 && moved < 1e-2, "rounding moved the mean by {moved}");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&half_dir).ok();
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let a = train_small(9);
    let b = train_small(9);
    let wa = LeanNet::from_burn(&a.nets[1]);
    let wb = LeanNet::from_burn(&b.nets[1]);
    assert_eq!(wa.dec_mu.w, wb.dec_mu.w);
    assert_eq!(wa.enc.w, wb.enc.w);
}

fn saved(name: &str) -> (PathBuf, Trained) {
    let t = train_small(3);
    let dir = scratch_dir(name);
    save_model(&dir, &t.file, t.nets.clone()).unwrap();
    (dir, t)
}

fn load_err(dir: &Path) -> String {
    match CvaePredictor::load(dir, 1) {
        Ok(_) => panic!("{} loaded", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn broken_model_directories_are_refused_naming_the_file() {
    let (dir, t) = saved("broken");
    assert!(CvaePredictor::load(&dir, 1).is_ok());

    // Missing weights.
    let torso = dir.join("torso.bpk");
    let bytes = std::fs::read(&torso).unwrap();
    std::fs::remove_file(&torso).unwrap();
    let e = load_err(&dir);
    assert!(e.contains("torso.bpk") && e.contains("missing"), "{e}");

    // Truncated weights.
    std::fs::write(&torso, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_err(&dir);
    assert!(e.contains("torso.bpk") && e.contains("do not load"), "{e}");
    std::fs::write(&torso, &bytes).unwrap();

    // A configuration with other sizes than the weights.
    let mut other = t.file.clone();
    other.config.encoder_units = 40;
    std::fs::write(dir.join("model.json"), serde_json::to_string(&other).unwrap()).unwrap();
    let e = load_err(&dir);
    assert!(e.contains(".bpk"), "{e}");

    // Other windows than the entries say.
    let mut other = t.file.clone();
    other.config.past_frames = 30;
    std::fs::write(dir.join("model.json"), serde_json::to_string(&other).unwrap()).unwrap();
    let e = load_err(&dir);
    assert!(e.contains("model.json") && e.contains("the configuration gives"), "{e}");

    // A held pose's share outside [0, 1].
    let mut other = t.file.clone();
    let cal = anticipate_model::cvae::calibration::LimbCalibration {
        held_pose_weight: 2.0,
        ..anticipate_model::cvae::calibration::LimbCalibration::identity(t.cfg.future_frames)
    };
    other.limbs[1].calibration = Some(cal);
    std::fs::write(dir.join("model.json"), serde_json::to_string(&other).unwrap()).unwrap();
    let e = load_err(&dir);
    assert!(e.contains("model.json") && e.contains("held_pose_weight 2"), "{e}");

    // A newer format version; not a model at all.
    let mut v = serde_json::to_value(&t.file).unwrap();
    v["version"] = 2.into();
    std::fs::write(dir.join("model.json"), serde_json::to_string(&v).unwrap()).unwrap();
    assert!(load_err(&dir).contains("format version 2"));
    std::fs::write(dir.join("model.json"), "{\"hello\": 1}").unwrap();
    assert!(load_err(&dir).contains("not an anticipate-cvae model"));
    std::fs::remove_dir_all(&dir).ok();
    assert!(load_err(&dir).contains("model.json"));
}

#[test]
fn sampled_futures_differ_and_repeat_for_a_seed() {
    let (dir, t) = saved("samples");
    let (seq, _) = sequences();
    let p = t.cfg.past_frames;
    let past = PastWindow { root_m: &seq.root_m[100..100 + p], unit: &seq.unit[100..100 + p] };
    let mut a = CvaePredictor::load(&dir, 11).unwrap();
    let mut b = CvaePredictor::load(&dir, 11).unwrap();
    let fa = a.predict(&past, 5);
    let fb = b.predict(&past, 5);
    assert_eq!(fa, fb, "same seed, same futures");
    assert_eq!(fa.samples.len(), 5);
    assert_eq!(fa.mean.unit.len(), t.cfg.future_frames);
    let last = t.cfg.future_frames - 1;
    let hand = |path: &anticipate_model::forecast::NormPath| path.unit[last][7];
    assert!((hand(&fa.samples.path(0)) - hand(&fa.samples.path(1))).norm() > 1e-6, "samples are all the same");
    assert!(fa.unit_var[last][7].iter().all(|v| *v > 0.0));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_batch_of_bodies_gives_each_the_forecast_it_would_get_alone() {
    // The shipped model (calibration included): what predict serves.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
    let mut m = CvaePredictor::load(&dir, 1).unwrap();
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let seq = track_sequences(&rec.tracks[0], None, 30.0).remove(0);
    let p = m.past_frames();
    let starts = [p, p + 37, p + 90, p + 91, p + 200, p + 333, p + 7, p + 150, p + 151, p + 260];
    let jobs: Vec<anticipate_model::Job> = starts
        .iter()
        .enumerate()
        .map(|(i, &s)| anticipate_model::Job {
            past: PastWindow { root_m: &seq.root_m[s - p..s], unit: &seq.unit[s - p..s] },
            seed: 1000 + i as u64 % 3,
        })
        .collect();
    let batch = m.predict_batch(&jobs, 12);
    assert_eq!(batch.len(), jobs.len());
    for (j, f) in jobs.iter().zip(&batch) {
        m.reseed(j.seed);
        assert_eq!(*f, m.predict(&j.past, 12), "seed {}: batched and alone differ", j.seed);
    }
    // Different windows give different forecasts (the batch did not repeat one).
    assert_ne!(batch[0].mean, batch[4].mean);
    assert_ne!(batch[0].samples.sample(0), batch[3].samples.sample(0), "same seed, other window");
}

/// The held pose ([`HeldPose`]): with all of the network's forecast for the pose held still
/// taken out, a person standing perfectly still is forecast to stay exactly where they are,
/// whatever the network drifts to (and the shipped network does drift: without it the forecast
/// moves); half of it moves it half as far; a walker's forecast is left as it was.
///
/// [`HeldPose`]: anticipate_model::cvae::calibration::HeldPose
#[test]
fn a_still_person_is_measured_against_the_held_pose() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let seq = track_sequences(&rec.tracks[0], None, 30.0).remove(0);
    let with_share = |w: f64| {
        let mut m = CvaePredictor::load(&dir, 1).unwrap();
        for l in &mut m.limbs {
            l.calibration.as_mut().expect("the shipped model is calibrated").held_pose_weight = w;
        }
        m
    };
    let (mut none, mut half, mut all) = (with_share(0.0), with_share(0.5), with_share(1.0));
    let p = none.past_frames();
    let t = 180;
    // Perfectly still: one recorded pose held for the whole past.
    let (root_m, unit) = (vec![seq.root_m[t]; p], vec![seq.unit[t]; p]);
    let still = PastWindow { root_m: &root_m, unit: &unit };
    let drift = |m: &mut CvaePredictor| {
        let f = m.predict(&still, 0);
        let last = f.mean.root_m.len() - 1;
        (f.mean.root_m[last] - seq.root_m[t]).norm()
            + (0..anticipate_core::skeleton::JOINT_COUNT)
                .map(|j| (f.mean.unit[last][j] - seq.unit[t][j]).norm())
                .sum::<f64>()
    };
    let (d0, d_half, d1) = (drift(&mut none), drift(&mut half), drift(&mut all));
    assert!(d0 > 1e-3, "the shipped network forecasts a still pose to drift ({d0})");
    assert!(d1 < 1e-4, "all of the held pose's forecast out: the pose stays ({d1} against {d0})");
    assert!((d_half - 0.5 * d0).abs() < 0.05 * d0, "half of it out: half the drift ({d_half} against {d0})");
    // Walking (the root at 1 m/s for the whole past, the limbs as recorded): unchanged.
    let walk: Vec<_> = (0..p).map(|i| seq.root_m[t] + nalgebra::Vector3::new(i as f64 / 30.0, 0.0, 0.0)).collect();
    let walker = PastWindow { root_m: &walk, unit: &seq.unit[t - p..t] };
    assert_eq!(none.predict(&walker, 3), all.predict(&walker, 3), "a walker's forecast is not corrected");
}

/// The forecast's sampled futures are each limb's decoded samples moved by its calibration
/// (`limb_output`, then the calibration's `apply` and its sample map) and placed, bit for bit: the predictor does those steps in one
/// pass per sample.
#[test]
fn a_forecasts_samples_are_its_limbs_calibrated_samples_placed() {
    use anticipate_model::cvae::LimbTarget;
    use anticipate_model::forecast::PATH_VALUES;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
    let mut m = CvaePredictor::load(&dir, 1).unwrap();
    assert!(m.has_calibration(), "the shipped model carries its calibration");
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let seq = track_sequences(&rec.tracks[0], None, 30.0).remove(0);
    let (p, f, k) = (m.past_frames(), m.future_frames(), 7);
    for s in [p, p + 151, p + 260] {
        let past = PastWindow { root_m: &seq.root_m[s - p..s], unit: &seq.unit[s - p..s] };
        m.reseed(5);
        let fc = m.predict(&past, k);
        // The same draws, limb by limb in the predictor's order.
        m.reseed(5);
        let rot = anticipate_model::cvae::features::heading(&m.cfg, &past.unit[p - 1]);
        let held: Vec<_> = m.limbs.iter().map(|l| l.calibration.as_ref().and_then(|c| c.held_pose())).collect();
        let outputs: Vec<_> = (0..m.limbs.len()).map(|li| m.limb_output(li, &past, &rot, k, held[li])).collect();
        let mut written: Vec<Option<(usize, Vec<f32>, usize)>> = vec![None; 1 + anticipate_core::skeleton::JOINT_COUNT];
        for (li, mut o) in outputs.into_iter().enumerate() {
            let (spec, cal) = (&m.limbs[li].spec, m.limbs[li].calibration.as_ref().unwrap());
            let last = o.last(spec.frame_dim()).to_vec();
            let walk = cal.walking_speed_m_s(&past, m.cfg.rate_hz);
            if let Some(map) = cal.apply(&o.x, walk, &last, &mut o.mean, &mut o.var, !o.samples.is_empty()) {
                map.apply_rows(&mut o.samples);
            }
            match &spec.target {
                LimbTarget::Root => written[0] = Some((li, o.samples, 0)),
                LimbTarget::Joints { joints } => {
                    for (q, j) in joints.iter().enumerate() {
                        written[1 + j.index()] = Some((li, o.samples.clone(), 3 * q));
                    }
                }
            }
        }
        let root = past.root_m[p - 1];
        let fd = |li: usize| m.limbs[li].spec.frame_dim();
        for (slot, w) in written.iter().enumerate() {
            let Some((li, samples, at)) = w else { continue };
            for i in 0..k {
                for t in 0..f {
                    for a in 0..3 {
                        let mut want = samples[(i * f + t) * fd(*li) + at + a];
                        if slot == 0 {
                            want += root[a] as f32;
                        }
                        let got = fc.samples.data[(i * f + t) * PATH_VALUES + 3 * slot + a];
                        assert_eq!(
                            got.to_bits(),
                            want.to_bits(),
                            "window {s} sample {i} frame {t} slot {slot} axis {a}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn the_shipped_model_streams_half_precision_and_computes_what_burn_computes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
    let device = Device::flex();
    let (file, nets) = load_model(&dir, &device).unwrap();
    let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
    let seq = track_sequences(&rec.tracks[0], None, 30.0).remove(0);
    let p = file.config.past_frames;
    for (k, (limb, net)) in file.config.limbs.iter().zip(&nets).enumerate() {
        let lean = LeanNet::from_burn(net);
        assert!(lean.is_half(), "limb {}: the shipped weights are half-precision numbers", limb.name);
        for s in [p, p + 120, p + 260] {
            let past = PastWindow { root_m: &seq.root_m[s - p..s], unit: &seq.unit[s - p..s] };
            let rot = anticipate_model::cvae::features::heading(&file.config, &past.unit[p - 1]);
            let mut x = anticipate_model::cvae::features::encode_past(&file.config, limb, &past, &rot);
            file.limbs[k].standardiser.x(&mut x);
            lean_matches_burn(&lean, net, &x, &device, &format!("limb {} window {s}", limb.name));
        }
    }
}

/// The calibration fit over several networks (out-of-fold forecasts): each window forecast by
/// its own source's network. The same network in two sources that share out the windows fits
/// the blend and the variance scales of one source holding them all (the samples' spread is
/// not compared: each source draws them from its own generator); another network in one of
/// the sources changes the fit.
#[test]
fn a_calibration_fit_over_several_networks_forecasts_each_window_with_its_own() {
    use anticipate_model::cvae::calibration::{fit, fit_sources, Source, Span};
    // A class of one window is fit: a few hundred windows here, not a model's thousands.
    let span = Span {
        velocity_frames: 10,
        centre_frames: 8,
        onset_frames: 0,
        walking_frames: 0,
        held_pose_weight: 0.0,
        min_class_windows: 1,
    };
    let (a, b) = (train_small(3), train_small(4));
    let pred = |t: &Trained| CvaePredictor::from_parts(&t.file, t.nets.iter().map(LeanNet::from_burn).collect(), 1);
    let (tr, va) = sequences();
    let whole = fit(&mut pred(&a), &[&tr, &va], 1, 4, span, |_, _, _| {});
    let (mut p, mut q) = (pred(&a), pred(&a));
    let mut sources = [Source { pred: &mut p, seqs: vec![&tr] }, Source { pred: &mut q, seqs: vec![&va] }];
    let shared = fit_sources(&mut sources, 1, 4, span, |_, _, _| {});
    assert_eq!(whole.len(), shared.len());
    for (w, s) in whole.iter().zip(&shared) {
        assert_eq!((&w.speed_edges, &w.roughness_edges), (&s.speed_edges, &s.roughness_edges));
        for (bw, bs) in w.bins.iter().zip(&s.bins) {
            assert_eq!(bw.model_weight, bs.model_weight);
            assert_eq!(bw.velocity_weight, bs.velocity_weight);
            assert_eq!(bw.centre_weight, bs.centre_weight);
            assert_eq!(bw.variance_scale, bs.variance_scale);
        }
    }
    let (mut p, mut q) = (pred(&b), pred(&a));
    let mut sources = [Source { pred: &mut p, seqs: vec![&tr] }, Source { pred: &mut q, seqs: vec![&va] }];
    let mixed = fit_sources(&mut sources, 1, 4, span, |_, _, _| {});
    let weights = |c: &[anticipate_model::cvae::calibration::LimbCalibration]| -> Vec<f64> {
        // The blend and the variance scales: what the samples' generator does not touch.
        c.iter()
            .flat_map(|l| l.bins.iter().flat_map(|b| b.model_weight.iter().chain(&b.variance_scale).copied()))
            .collect()
    };
    assert_ne!(weights(&mixed), weights(&whole), "the first source's windows were not forecast by its network");
}
