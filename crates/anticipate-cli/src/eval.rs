//! `anticipate eval …`: the paper's experiments on dataset folders.

use crate::progress::Progress;
use crate::train::load_sequences;
use anticipate_core::sequence::NormSequence;
use anticipate_data::dataset::Filter;
use anticipate_eval::mpe;
use anticipate_model::cvae::file::ModelFile;
use anticipate_model::cvae::{CvaeConfig, CvaePredictor};
use anticipate_model::{Extrapolation, Predictor};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Sequences of a split: `valid`/`train` as the model card holds them out (every recording of a
/// dataset folder the model was not trained on counts as held out), `all`, or a value of the
/// datasets' own `split` column.
pub fn split_sequences(data: &[PathBuf], split: &str, card: &ModelFile, rate_hz: f64) -> Result<Vec<NormSequence>> {
    let filter = match split {
        "valid" | "train" | "all" => Filter::default(),
        other => Filter { splits: vec![other.to_string()], ..Default::default() },
    };
    let seqs = load_sequences(data, rate_hz, &filter)?;
    let held = |recording: &str| {
        let dataset = recording.split('/').next().unwrap_or_default();
        !card.card.data.iter().any(|d| d == dataset) || card.card.valid_recordings.iter().any(|r| r == recording)
    };
    let out: Vec<NormSequence> = seqs
        .into_iter()
        .filter(|s| match split {
            "valid" => held(&s.recording),
            "train" => !held(&s.recording),
            _ => true,
        })
        .collect();
    anyhow::ensure!(!out.is_empty(), "split `{split}` selects no recording of {:?}", data);
    Ok(out)
}

pub fn load_cvae(models: &Path, seed: u64) -> Result<CvaePredictor> {
    CvaePredictor::load(models, seed).with_context(|| format!("loading the CVAE from {}", models.display()))
}

/// The CVAE, its configuration, and the sequences of `split` (held out by its model card).
fn cvae_and_split(
    models: &Path,
    data: &[PathBuf],
    split: &str,
) -> Result<(CvaePredictor, CvaeConfig, Vec<NormSequence>)> {
    let cvae = load_cvae(models, 1)?;
    let card = anticipate_model::cvae::file::load_model(models, &burn::prelude::Device::flex())?.0;
    let cfg = cvae.cfg.clone();
    let seqs = split_sequences(data, split, &card, cfg.rate_hz)?;
    Ok((cvae, cfg, seqs))
}

pub fn eval_mpe(data: &[PathBuf], split: &str, models: &Path, out: &Path, stride: usize) -> Result<()> {
    let (cvae, cfg, seqs) = cvae_and_split(models, data, split)?;
    let refs: Vec<&NormSequence> = seqs.iter().collect();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut methods: Vec<(String, Box<dyn Predictor>)> = vec![
        ("cvae".into(), Box::new(cvae)),
        ("constant_velocity".into(), Box::new(Extrapolation::constant_velocity(p, f, 20))),
        ("zero_velocity".into(), Box::new(Extrapolation::zero_velocity(p, f, 20))),
    ];
    let mut bar = Progress::new("evaluating windows");
    let rows = mpe::evaluate(&refs, &mut methods, cfg.rate_hz, stride, |d, t| bar.update(d, t));
    bar.finish();
    let csv = out.join("mpe.csv");
    mpe::write_csv(&rows, &csv).with_context(|| format!("writing {}", csv.display()))?;
    mpe::plot(&rows, &out.join("mpe"))?;
    println!(
        "{} windows of {} sequences (split `{split}`); mpjpe_m, all joints, world frame:",
        rows[0].windows,
        seqs.len()
    );
    println!("{:>18} {:>9} {:>9} {:>9} {:>9} {:>9}", "method", "100 ms", "300 ms", "560 ms", "1000 ms", "1660 ms");
    for (name, _) in &methods {
        let at = |ms: f64| {
            rows.iter()
                .filter(|r| &r.method == name && r.limb == "all")
                .min_by(|a, b| (a.horizon_ms - ms).abs().total_cmp(&(b.horizon_ms - ms).abs()))
                .map_or(f64::NAN, |r| r.mpjpe_m)
        };
        println!(
            "{name:>18} {:9.4} {:9.4} {:9.4} {:9.4} {:9.4}",
            at(100.0),
            at(300.0),
            at(560.0),
            at(1000.0),
            at(1660.0)
        );
    }
    // The bar: the CVAE below both baselines at every frame past 100 ms, ≥ 30 % below constant
    // velocity at 1 s (mpjpe_m, all joints).
    let all = |m: &str| -> Vec<&mpe::MpeRow> { rows.iter().filter(|r| r.method == m && r.limb == "all").collect() };
    let (c, v, z) = (all("cvae"), all("constant_velocity"), all("zero_velocity"));
    let losing: Vec<f64> = c
        .iter()
        .zip(&v)
        .zip(&z)
        .filter(|((c, v), z)| c.horizon_ms > 100.0 && c.mpjpe_m >= v.mpjpe_m.min(z.mpjpe_m))
        .map(|((c, _), _)| c.horizon_ms)
        .collect();
    let at_1s =
        c.iter().zip(&v).min_by(|a, b| (a.0.horizon_ms - 1000.0).abs().total_cmp(&(b.0.horizon_ms - 1000.0).abs()));
    if let Some((c1, v1)) = at_1s {
        println!(
            "cvae vs constant velocity at {:.0} ms: {:.1} % lower; frames past 100 ms where cvae is not below both baselines: {}",
            c1.horizon_ms,
            100.0 * (1.0 - c1.mpjpe_m / v1.mpjpe_m),
            if losing.is_empty() { "none".to_string() } else { format!("{losing:?} ms") }
        );
    }
    println!("wrote {}, {}, {}", csv.display(), out.join("mpe.png").display(), out.join("mpe.svg").display());
    Ok(())
}

/// `eval reach`: reach-and-take trajectories of `split` classified early (Table I, Fig. 6).
pub fn eval_reach(data: &Path, split: &str, models: &Path, column: &str, out: &Path) -> Result<()> {
    use anticipate_data::dataset::Dataset;
    use anticipate_data::sequences::point_sequence;
    use anticipate_eval::reach;
    let cvae = load_cvae(models, 1)?;
    let cfg = cvae.cfg.clone();
    let ds = Dataset::open(data)?;
    let reach_rows = |s: &str| -> Vec<&anticipate_data::dataset::IndexRow> {
        ds.rows.iter().filter(|r| r.split == s && r.get("reach_and_take") == Some("1")).collect()
    };
    let load = |rows: &[&anticipate_data::dataset::IndexRow]| -> Result<Vec<NormSequence>> {
        rows.iter().map(|r| Ok(point_sequence(&ds.dir.join(&r.file), r, column, cfg.rate_hz, 0, 0)?)).collect()
    };
    let (train_rows, eval_rows) = (reach_rows("train"), reach_rows(split));
    anyhow::ensure!(!eval_rows.is_empty(), "{}: no reach-and-take rows in split `{split}`", ds.dir.display());
    let train_seqs = load(&train_rows)?;
    let eval_seqs = load(&eval_rows)?;
    fn as_reaches(seqs: &[NormSequence]) -> Vec<anticipate_eval::reach::Reach<'_>> {
        seqs.iter().map(|s| anticipate_eval::reach::Reach { seq: s, pad: 0, label: s.action.clone() }).collect()
    }
    // Targets from the train split's end points: the split evaluated never defines them.
    let targets = reach::targets_from(&as_reaches(&train_seqs));
    let reaches = as_reaches(&eval_seqs);
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut methods: Vec<(String, Box<dyn Predictor>, bool)> = vec![
        ("cvae".into(), Box::new(cvae), true),
        ("linear_extrapolation".into(), Box::new(Extrapolation::constant_velocity(p, f, 20)), false),
        ("current_position".into(), Box::new(Extrapolation::zero_velocity(p, f, 20)), false),
    ];
    let mut bar = Progress::new("classifying reaches");
    let rows = reach::evaluate(&reaches, &targets, &mut methods, cfg.rate_hz, |d, t| bar.update(d, t));
    bar.finish();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    reach::write_csv(&rows, &out.join("reach.csv"))?;
    reach::plot(&rows, &out.join("reach"))?;
    let table = reach::table(&rows);
    std::fs::write(out.join("reach.md"), &table)?;
    println!(
        "{} reach-and-take trajectories of split `{split}`, {} targets from the train split:",
        reaches.len(),
        targets.len()
    );
    for t in &targets {
        println!(
            "  target {}: ({:.3}, {:.3}, {:.3}) m, σ {:.3} m",
            t.id, t.position_world_m[0], t.position_world_m[1], t.position_world_m[2], t.sigma_m
        );
    }
    print!("{table}");
    println!("wrote {}/reach.csv, reach.png, reach.svg, reach.md", out.display());
    Ok(())
}

/// `eval samples`: best-of-N and diversity of sampled futures; samples.csv and samples.png (Fig. 7).
pub fn eval_samples(
    data: &[PathBuf],
    split: &str,
    models: &Path,
    out: &Path,
    samples: usize,
    stride: usize,
) -> Result<()> {
    use anticipate_eval::samples;
    let (mut cvae, cfg, seqs) = cvae_and_split(models, data, split)?;
    let refs: Vec<&NormSequence> = seqs.iter().collect();
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut baselines: Vec<(String, Box<dyn Predictor>)> = vec![
        ("constant_velocity".into(), Box::new(Extrapolation::constant_velocity(p, f, 20))),
        ("zero_velocity".into(), Box::new(Extrapolation::zero_velocity(p, f, 20))),
    ];
    let mut bar = Progress::new("sampling futures");
    let (rows, shown) = samples::evaluate(&refs, &mut cvae, &mut baselines, samples, stride, |d, t| bar.update(d, t));
    bar.finish();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    samples::write_csv(&rows, &out.join("samples.csv"))?;
    if let Some(s) = &shown {
        samples::plot(s, &out.join("samples"), cfg.rate_hz)?;
    }
    println!("{} windows (split `{split}`), {samples} samples each; world frame, all joints:", rows[0].windows);
    println!("{:>22} {:>9} {:>9} {:>9}", "method", "ADE (m)", "FDE (m)", "APD (m)");
    for r in &rows {
        println!("{:>22} {:9.4} {:9.4} {:9.4}", r.method, r.ade_m, r.fde_m, r.apd_m);
    }
    println!("wrote {}/samples.csv, samples.png, samples.svg", out.display());
    Ok(())
}

/// `latent`: one limb's encoder means on their first two principal components, by a label.
pub fn latent(data: &[PathBuf], label: &str, limb: &str, models: &Path, out: &Path, stride: usize) -> Result<()> {
    use anticipate_data::dataset::Dataset;
    use anticipate_eval::latent;
    let cvae = load_cvae(models, 1)?;
    let cfg = cvae.cfg.clone();
    anyhow::ensure!(
        cfg.limb(limb).is_some(),
        "`--limb {limb}`: the model has {:?}",
        cfg.limbs.iter().map(|l| &l.name).collect::<Vec<_>>()
    );
    // Labels come from any index column, looked up by file.
    let mut by_file = std::collections::HashMap::new();
    for d in data {
        let ds = Dataset::open(d)?;
        for r in &ds.rows {
            let v = r
                .get(label)
                .with_context(|| format!("{}: no index column `{label}`", ds.dir.join("index.csv").display()))?;
            by_file.insert(r.file.trim_end_matches(".gz").trim_end_matches(".csv").to_string(), v.to_string());
        }
    }
    let seqs = load_sequences(data, cfg.rate_hz, &Filter::default())?;
    let p = cfg.past_frames;
    let mut codes = Vec::new();
    let mut meta = Vec::new();
    for s in &seqs {
        if s.len() < p {
            continue;
        }
        for t in (p..=s.len()).step_by(stride.max(1)) {
            let past = anticipate_model::PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
            codes.push(cvae.latent(limb, &past).expect("limb checked"));
            meta.push((by_file.get(&s.name).cloned().unwrap_or_default(), s.name.clone(), t));
        }
    }
    anyhow::ensure!(!codes.is_empty(), "no window of {p} frames in {:?}", data);
    let (mean, axes) = latent::pca2(&codes);
    let points: Vec<latent::Point> = codes
        .iter()
        .zip(meta)
        .map(|(c, (label, sequence, frame))| latent::Point {
            label,
            sequence,
            frame,
            pc: latent::project(c, &mean, &axes),
        })
        .collect();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    latent::write_csv(&points, &out.join("latent.csv"))?;
    let names: Vec<String> = data.iter().map(|d| anticipate_data::sequences::dataset_name(d)).collect();
    latent::plot(
        &points,
        &out.join("latent"),
        &format!("{limb} encoder μ₁, first two principal components ({}, by {label})", names.join(", ")),
    )?;
    println!("{} windows projected; wrote {}/latent.csv, latent.png, latent.svg", points.len(), out.display());
    Ok(())
}

/// `eval occupancy`: recall of the true future occupancy and predicted volume (occupancy.csv, occupancy.png).
pub fn eval_occupancy(
    data: &[PathBuf],
    split: &str,
    models: &Path,
    out: &Path,
    samples: usize,
    stride: usize,
    resolution_m: f64,
) -> Result<()> {
    use anticipate_eval::occupancy;
    let (mut cvae, cfg, seqs) = cvae_and_split(models, data, split)?;
    let refs: Vec<&NormSequence> = seqs.iter().collect();
    let mut cv = Extrapolation::constant_velocity(cfg.past_frames, cfg.future_frames, 20);
    let safety = anticipate_core::config::SafetyConfig::default();
    let o = occupancy::Options {
        resolution_m,
        body_radius_m: safety.body_radius_m,
        human_speed_bound_mps: safety.human_speed_bound_mps,
        samples,
        stride,
    };
    let mut bar = Progress::new("voxelising futures");
    let rows = occupancy::evaluate(&refs, &mut cvae, &mut cv, &o, |d, t| bar.update(d, t));
    bar.finish();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    occupancy::write_csv(&rows, &out.join("occupancy.csv"))?;
    occupancy::plot(&rows, &out.join("occupancy"))?;
    println!(
        "{} windows (split `{split}`), voxels of {resolution_m} m, body capsules of {} m:",
        rows[0].windows, o.body_radius_m
    );
    println!("{:>26} {:>9} {:>14} {:>14}", "method", "recall", "volume (m³)", "true (m³)");
    for r in &rows {
        println!("{:>26} {:>8.2}% {:>14.3} {:>14.3}", r.method, r.recall * 100.0, r.volume_m3, r.true_volume_m3);
    }
    println!("wrote {}/occupancy.csv, occupancy.png, occupancy.svg", out.display());
    Ok(())
}
