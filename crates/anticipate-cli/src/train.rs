//! `anticipate train`: windows the recordings of dataset folders, holds out people (by the
//! index's subject; by a block of recordings where a folder has no identities), trains every
//! limb model with burn, early-stopping on the held-out people, and writes the model directory
//! and its card.

use crate::progress::Progress;
use anticipate_core::sequence::NormSequence;
use anticipate_data::dataset::Filter;
use anticipate_data::sequences::{dataset_name, load_datasets};
use anticipate_data::split::{dataset_of, k_folds, HeldOut};
use anticipate_model::cvae::calibration::{Source, Span, MIN_CLASS_WINDOWS};
use anticipate_model::cvae::config::CvaeConfig;
use anticipate_model::cvae::file::{save_model, LimbEntry, LimbFigures, ModelCard, ModelFile, FORMAT, FORMAT_VERSION};
use anticipate_model::cvae::net::LimbNet;
use anticipate_model::cvae::train::{limb_windows, train_limb, Progress as TrainProgress, TrainOptions};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// Dataset folders (each with an index.csv).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Output model directory.
    #[arg(long)]
    pub out: PathBuf,
    /// `improved` (residual targets), `paper`, `right_hand` (one point), or a JSON CvaeConfig file.
    #[arg(long = "config", default_value = "improved")]
    pub preset: String,
    /// Seed of the split (who is held out) and, unless `--init-seed` is given, of the
    /// networks' training (initial weights, batch order, latent noise, dropout masks).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seed of the networks' training alone (initial weights, batch order, latent noise,
    /// dropout masks; default: `--seed`): another network on the same people.
    #[arg(long)]
    pub init_seed: Option<u64>,
    #[arg(long, default_value_t = 200)]
    pub max_epochs: usize,
    /// Epochs without a better validation log-likelihood before stopping.
    #[arg(long, default_value_t = 8)]
    pub patience: usize,
    /// Fraction of each folder's people held out for validation (of its recordings, where the
    /// folder names no people).
    #[arg(long, default_value_t = 0.2)]
    pub valid_fraction: f64,
    /// Take every n-th window (1 = all, sliding by one frame).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Train only these limbs (default: all of the configuration).
    #[arg(long, value_delimiter = ',')]
    pub limbs: Vec<String>,
    /// Limb models trained at once.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// One-joint datasets (kinect2-card-reach): train on this column (e.g. WRIST_RIGHT), with `--config right_hand`.
    #[arg(long)]
    pub point: Option<String>,
    /// With --point: frames of padding before and after each trajectory (rest, hold).
    #[arg(long, default_value_t = 49)]
    pub pad: usize,
    /// Only files of this split (the index's `split` column); the validation recordings are held out of it.
    #[arg(long)]
    pub split: Option<String>,
    /// Leave out the post-hoc blend with the baselines and the uncertainty scales fit on the
    /// held-out people (the network as trained).
    #[arg(long)]
    pub no_calibration: bool,
    /// Round every weight to the nearest half-precision number before the calibration is fit
    /// and the model written: forecasts stream half the bytes (see `anticipate bench`).
    #[arg(long)]
    pub half_weights: bool,
    /// Even out the dataset folders in each epoch: a folder of n windows is drawn with
    /// probability ∝ n^(1 − balance) (0: every window once; 1: every folder equally likely).
    #[arg(long, default_value_t = 0.0)]
    pub balance: f64,
    /// Augmentations of the training people (comma separated): `mirror` (left/right, joints
    /// swapped), `time` (played at 0.8× and 1.25×), `yaw` (two copies turned by random angles
    /// about the vertical, `--up`), `scale` (0.8× and 1.25× the size of the motion).
    #[arg(long, value_delimiter = ',')]
    pub augment: Vec<String>,
    /// The data's vertical axis for `--augment yaw`: `z` (the model's world frame), or `y`
    /// (one-joint data in a camera frame, e.g. kinect2-card-reach).
    #[arg(long, default_value = "z", value_parser = ["x", "y", "z"])]
    pub up: String,
    /// `--augment yaw` turns by angles drawn from ±this (degrees): 180 for any heading, less
    /// for a person standing a little differently at the same table.
    #[arg(long, default_value_t = 180.0)]
    pub yaw_deg: f64,
    /// Leave these recordings (the index's `recording`, comma separated) out of training
    /// altogether, e.g. a whole session to test on (`eval reach --recordings`).
    #[arg(long, value_delimiter = ',')]
    pub exclude_recordings: Vec<String>,
    /// Gaussian noise on the standardised inputs during training (standard deviations).
    #[arg(long, default_value_t = 0.0)]
    pub input_noise: f64,
    /// Decoupled weight decay (AdamW: each step shrinks the weights by learning rate × this);
    /// 0 trains with plain Adam.
    #[arg(long, default_value_t = 0.0)]
    pub weight_decay: f64,
    /// Validate, keep and ship a running average of the weights (Polyak averaging): each
    /// optimiser step keeps this share of the average (0: the last step's weights).
    #[arg(long, default_value_t = 0.0)]
    pub average: f64,
    /// β-NLL: weight each dimension's training loss by its forecast variance to this power
    /// (0: the plain Gaussian likelihood; 0.5 and 1 give the mean more of the squared error's
    /// pull on the windows the network finds hard).
    #[arg(long, default_value_t = 0.0)]
    pub nll_beta: f64,
    /// Dropout: each hidden unit of the encoder and the decoder is zeroed with this
    /// probability in each training step (the others scaled up to keep the expectation).
    #[arg(long, default_value_t = 0.0)]
    pub dropout: f64,
    /// Fit the calibration out of fold instead of on the held-out people: the training people
    /// dealt into this many folds (a recording's people together), a network trained without
    /// each fold forecasts it, and the calibration is fit on those forecasts (folders without
    /// identities: on the held-out recordings, as without folds). The held-out people then stay
    /// unseen by everything but early stopping, and the blend learns from many more new
    /// people. 0: fit on the held-out people.
    #[arg(long, default_value_t = 0)]
    pub calibration_folds: usize,
    /// The calibration's onset in horizon frames: a standing person's forecast starts from
    /// stillness and takes the blend's motion in over this many frames (README, "Motion
    /// prediction": for people the model has not seen). 0: none.
    #[arg(long, default_value_t = 0)]
    pub onset_frames: usize,
    /// Past frames over which the root must also be faster than 0.25 m/s for the calibration's
    /// walking classes (a walk is sustained; a step or a lunge at a task is not: README, "Motion
    /// prediction"). By default the whole past window (`past_frames − 1`); 0: over the
    /// velocity's 20 frames alone, as models fit before it.
    #[arg(long)]
    pub walking_frames: Option<usize>,
    /// Share of the network's forecast for a standing person's last pose held still that is
    /// taken out of their forecast, in [0, 1] (a drift of the network's own for poses it has not
    /// seen much of: README, "Motion prediction"). 0: none, as models fit before it.
    #[arg(long, default_value_t = HELD_POSE_WEIGHT)]
    pub held_pose: f64,
}

/// `train --held-pose`'s default: trained on two datasets and tested on the third, half of
/// it halved the harm at a table and cost the known datasets' new people nothing.
pub const HELD_POSE_WEIGHT: f64 = 0.5;

/// `--held-pose` is a share.
pub fn check_held_pose(w: f64) -> Result<f64> {
    anyhow::ensure!((0.0..=1.0).contains(&w), "`--held-pose {w}`: must be a share in [0, 1]");
    Ok(w)
}

/// The training people's sequences with the requested augmentations added.
fn augmented(
    train: &[&NormSequence],
    kinds: &[String],
    up: &str,
    yaw_deg: f64,
    seed: u64,
) -> Result<Vec<NormSequence>> {
    let up = match up {
        "x" => nalgebra::Vector3::x_axis(),
        "y" => nalgebra::Vector3::y_axis(),
        _ => nalgebra::Vector3::z_axis(),
    };
    let mut out: Vec<NormSequence> = train.iter().map(|s| (*s).clone()).collect();
    for k in kinds {
        let base = out.clone();
        match k.as_str() {
            "mirror" => out.extend(base.iter().map(NormSequence::mirrored)),
            "time" => {
                out.extend(base.iter().map(|s| s.time_scaled(0.8)));
                out.extend(base.iter().map(|s| s.time_scaled(1.25)));
            }
            "yaw" => {
                let mut rng = anticipate_model::rng::Rng::new(seed ^ 0x9a3);
                for _ in 0..2 {
                    out.extend(
                        base.iter().map(|s| s.rotated_about(up, (rng.uniform() * 2.0 - 1.0) * yaw_deg.to_radians())),
                    );
                }
            }
            "scale" => {
                out.extend(base.iter().map(|s| s.scaled(0.8)));
                out.extend(base.iter().map(|s| s.scaled(1.25)));
            }
            other => anyhow::bail!("`--augment {other}`: not one of mirror, time, yaw, scale"),
        }
    }
    Ok(out)
}

/// One-joint sequences of every selected file, padded, recordings qualified by their folder.
pub fn load_point_sequences(
    dirs: &[PathBuf],
    filter: &Filter,
    column: &str,
    rate_hz: f64,
    pad: usize,
) -> Result<Vec<NormSequence>> {
    let mut out = Vec::new();
    for dir in dirs {
        let ds = anticipate_data::dataset::Dataset::open(dir)?;
        let name = dataset_name(dir);
        let rows: Vec<_> = ds.select(filter).collect();
        let mut bar = Progress::new(&format!("reading {name}"));
        for (i, row) in rows.iter().enumerate() {
            let mut s =
                anticipate_data::sequences::point_sequence(&ds.dir.join(&row.file), row, column, rate_hz, pad, pad)?;
            s.recording = format!("{name}/{}", s.recording);
            s.subject = format!("{name}/{}", s.subject);
            out.push(s);
            bar.update(i + 1, rows.len());
        }
        bar.finish();
    }
    Ok(out)
}

/// Loads dataset folders with a progress line per folder.
pub fn load_sequences(dirs: &[PathBuf], rate_hz: f64, filter: &Filter) -> Result<Vec<NormSequence>> {
    let mut bars: BTreeMap<String, Progress> = BTreeMap::new();
    let seqs = load_datasets(dirs, filter, rate_hz, |name, done, total| {
        let bar = bars.entry(name.to_string()).or_insert_with(|| Progress::new(&format!("reading {name}")));
        bar.update(done, total);
        if done == total {
            bar.finish();
        }
    })?;
    Ok(seqs)
}

pub fn preset(name: &str) -> Result<CvaeConfig> {
    match name {
        "paper" => Ok(CvaeConfig::paper()),
        "improved" => Ok(CvaeConfig::improved()),
        "right_hand" => Ok(CvaeConfig::right_hand()),
        other => {
            let text = std::fs::read_to_string(other)
                .with_context(|| format!("`--config {other}`: not `paper`, `improved` or a readable JSON file"))?;
            let c: CvaeConfig =
                serde_json::from_str(&text).with_context(|| format!("{other}: not a CVAE configuration"))?;
            c.validate().map_err(|e| anyhow::anyhow!("{other}: {e}"))?;
            Ok(c)
        }
    }
}

/// Keeps freed memory in the process instead of handing it back to the kernel. Every step of
/// burn's training allocates its activations and gradients afresh (megabytes each at batch
/// 1000); glibc's defaults return them to the kernel and fault them in zeroed again the next
/// step (perf: ~10 % of a step in `clear_page_erms`, `exc_page_fault`; a single-limb run's
/// epochs went 3.3–3.9 → 2.3–2.7 s). No effect on the numbers trained. Process-wide, so only
/// commands that train call it.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before training's threads
    // allocate, and a rejected value (return 0) leaves glibc's defaults in place.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

pub fn train(a: TrainArgs, command_line: String) -> Result<()> {
    let started = Instant::now();
    keep_freed_memory();
    anyhow::ensure!(
        (0.0..1.0).contains(&a.average),
        "`--average {}`: the share kept per step must be in [0, 1)",
        a.average
    );
    anyhow::ensure!((0.0..=2.0).contains(&a.nll_beta), "`--nll-beta {}`: β must be in [0, 2]", a.nll_beta);
    anyhow::ensure!((0.0..1.0).contains(&a.dropout), "`--dropout {}`: the probability must be in [0, 1)", a.dropout);
    let mut cfg = preset(&a.preset)?;
    if !a.limbs.is_empty() {
        for l in &a.limbs {
            anyhow::ensure!(cfg.limb(l).is_some(), "`--limbs`: no limb `{l}` in the configuration");
        }
        cfg.limbs.retain(|l| a.limbs.contains(&l.name));
    }
    let filter = Filter {
        splits: a.split.iter().cloned().collect(),
        exclude_recordings: a.exclude_recordings.clone(),
        ..Default::default()
    };
    let seqs = match &a.point {
        Some(column) => load_point_sequences(&a.data, &filter, column, cfg.rate_hz, a.pad)?,
        None => load_sequences(&a.data, cfg.rate_hz, &filter)?,
    };
    let held = HeldOut::choose(&seqs, a.seed, a.valid_fraction);
    let (valid, train): (Vec<&NormSequence>, Vec<&NormSequence>) = seqs.iter().partition(|s| held.holds(s));
    let mut valid_recordings: Vec<String> = valid.iter().map(|s| s.recording.clone()).collect();
    valid_recordings.sort();
    valid_recordings.dedup();
    for (dataset, rule) in &held.rule {
        let people: Vec<&str> = held.subjects.iter().filter(|s| dataset_of(s) == dataset).map(String::as_str).collect();
        eprintln!(
            "held out of {dataset}: {rule}{}",
            if people.is_empty() { String::new() } else { format!(": {}", people.join(", ")) }
        );
    }
    eprintln!(
        "{} train sequences, {} validation sequences in {} recordings (seed {})",
        train.len(),
        valid.len(),
        valid_recordings.len(),
        a.seed
    );
    anyhow::ensure!(
        a.calibration_folds == 0 || (a.calibration_folds >= 2 && a.augment.is_empty() && !a.no_calibration),
        "`--calibration-folds {}`: needs at least 2 folds, a calibration (not `--no-calibration`) and no `--augment` (a fold's forecasts are of recorded people)",
        a.calibration_folds
    );
    anyhow::ensure!(
        a.onset_frames == 0 || !a.no_calibration,
        "`--onset-frames {}`: the onset is the calibration's, and `--no-calibration` fits none",
        a.onset_frames
    );
    let choice = Choice {
        onset_frames: a.onset_frames,
        walking_frames: a.walking_frames.unwrap_or(cfg.past_frames.saturating_sub(1)),
        held_pose_weight: check_held_pose(a.held_pose)?,
    };
    let augmented_train = augmented(&train, &a.augment, &a.up, a.yaw_deg, a.seed)?;
    if !a.augment.is_empty() {
        eprintln!("augmented ({}): {} train sequences", a.augment.join(", "), augmented_train.len());
    }
    let train: Vec<&NormSequence> = augmented_train.iter().collect();
    let opts = TrainOptions {
        max_epochs: a.max_epochs,
        patience: a.patience,
        seed: a.init_seed.unwrap_or(a.seed),
        balance: a.balance,
        input_noise: a.input_noise,
        weight_decay: a.weight_decay,
        average: a.average,
        nll_beta: a.nll_beta,
        dropout: a.dropout,
        ..Default::default()
    };
    let (entries, mut nets, figures) = train_networks(&a, &cfg, &opts, &train, &valid, "");
    let data: Vec<String> = a.data.iter().map(|d| dataset_name(d)).collect();
    let id = format!(
        "{}-{}-s{}",
        a.preset.rsplit('/').next().unwrap_or("custom").trim_end_matches(".json"),
        data.join("+"),
        a.seed
    );
    let file = ModelFile {
        format: FORMAT.into(),
        version: FORMAT_VERSION,
        id,
        config: cfg.clone(),
        limbs: entries,
        card: ModelCard {
            data,
            split: format!(
                "by person: {:.0} % of each folder's subjects held out (folders without identities: the last recordings)",
                a.valid_fraction * 100.0
            ),
            valid_recordings,
            valid_subjects: held.subjects.iter().cloned().collect(),
            split_rules: held.rule.clone(),
            command: command_line,
            seed: a.seed,
            wall_time_s: started.elapsed().as_secs_f64(),
            limbs: figures,
            notes: vec![
                "World frame z up; inputs are root offsets and unit-limb joints (see anticipate-model::cvae::features)."
                    .into(),
            ],
            calibration_fit: String::new(),
            calibration_folds: 0,
        },
    };
    let mut file = file;
    if a.half_weights {
        nets = round_to_half(&mut file, nets);
    }
    if !a.no_calibration && a.calibration_folds >= 2 {
        // One network per fold, trained without it, forecasts it: the calibration's new people.
        let k = a.calibration_folds;
        let folds = k_folds(&train, k);
        let mut parts = Vec::new();
        for fold in 0..k {
            let (inside, outside): (Vec<_>, Vec<_>) = train.iter().zip(&folds).partition(|(_, f)| **f == Some(fold));
            let inside: Vec<&NormSequence> = inside.into_iter().map(|(s, _)| *s).collect();
            let outside: Vec<&NormSequence> = outside.into_iter().map(|(s, _)| *s).collect();
            let label = format!("fold {}/{k}: ", fold + 1);
            let mut people: Vec<&str> = inside.iter().map(|s| s.subject.as_str()).collect();
            people.sort();
            people.dedup();
            eprintln!(
                "{label}{} sequences of {} subject values forecast by a network trained on the other {}",
                inside.len(),
                people.len(),
                outside.len()
            );
            let (entries, fold_nets, _) = train_networks(&a, &cfg, &opts, &outside, &valid, &label);
            // Saved as a model whose held-out recordings are the model's and the fold's, so
            // `calibrate --from <out>/folds/fold-*` refits the same calibration.
            let mut fold_file = ModelFile { limbs: entries, ..file.clone() };
            fold_file.id = format!("{}-fold{}of{k}", file.id, fold + 1);
            fold_file.card.valid_recordings.extend(inside.iter().map(|s| s.recording.clone()));
            fold_file.card.valid_recordings.sort();
            fold_file.card.valid_recordings.dedup();
            fold_file.card.split = format!(
                "{}; and fold {} of {k} of the training people (a recording's people together), forecast for the calibration of {}",
                file.card.split,
                fold + 1,
                a.out.display()
            );
            fold_file.card.wall_time_s = started.elapsed().as_secs_f64();
            let fold_nets =
                if a.half_weights { fold_nets.into_iter().map(LimbNet::round_to_half).collect() } else { fold_nets };
            let pred = lean_predictor(&fold_file, &fold_nets, a.seed);
            let dir = fold_dir(&a.out, fold, k);
            save_model(&dir, &fold_file, fold_nets)?;
            std::fs::write(dir.join("CARD.md"), card_markdown(&fold_file))
                .with_context(|| format!("writing {}", dir.join("CARD.md").display()))?;
            parts.push((pred, inside));
        }
        // Folders without identities (in no fold): the model's own network on their held-out
        // recordings, as without folds. A fold network trained on part of them forecast the
        // walking handovers worse than the model does, and a blend fit to it under-trusted the
        // model there (43.9 → 31.7 % below the better baseline at 1 s).
        let unfolded: std::collections::BTreeSet<&str> =
            train.iter().zip(&folds).filter(|(_, f)| f.is_none()).map(|(s, _)| s.dataset()).collect();
        let own_held: Vec<&NormSequence> = valid.iter().copied().filter(|s| unfolded.contains(s.dataset())).collect();
        let mut own = (!own_held.is_empty()).then(|| lean_predictor(&file, &nets, a.seed));
        let mut sources: Vec<Source> =
            parts.iter_mut().map(|(pred, seqs)| Source { pred, seqs: std::mem::take(seqs) }).collect();
        if let Some(pred) = own.as_mut() {
            sources.push(Source { pred, seqs: own_held });
        }
        let folded: std::collections::BTreeSet<&str> =
            train.iter().zip(&folds).filter(|(_, f)| f.is_some()).map(|(s, _)| s.dataset()).collect();
        let fit_on = out_of_fold(k, &folded, &unfolded);
        calibrate_into(&mut file, &mut sources, &fit_on, choice)?;
        file.card.calibration_folds = k;
        file.card.wall_time_s = started.elapsed().as_secs_f64();
    } else if !a.no_calibration {
        let mut pred = lean_predictor(&file, &nets, a.seed);
        calibrate_into(&mut file, &mut [Source { pred: &mut pred, seqs: valid.clone() }], OWN_HELD_OUT, choice)?;
    }
    save_model(&a.out, &file, nets)?;
    let card_md = a.out.join("CARD.md");
    std::fs::write(&card_md, card_markdown(&file)).with_context(|| format!("writing {}", card_md.display()))?;
    eprintln!("wrote {} ({:.0} s)", a.out.display(), started.elapsed().as_secs_f64());
    for (limb, f) in &file.card.limbs {
        eprintln!(
            "{limb:>10}: best epoch {}/{}, valid ll {:.2}, mse {:.4}",
            f.best_epoch, f.epochs, f.valid_log_likelihood, f.valid_mse
        );
    }
    Ok(())
}

/// The lean inference path over `nets` as `file` describes them (standardisers, calibration).
pub fn lean_predictor(file: &ModelFile, nets: &[LimbNet], seed: u64) -> anticipate_model::cvae::CvaePredictor {
    anticipate_model::cvae::CvaePredictor::from_parts(
        file,
        nets.iter().map(anticipate_model::cvae::lean::LeanNet::from_burn).collect(),
        seed,
    )
}

/// Where `train --calibration-folds k` saves the network of fold `fold` (0-based).
pub fn fold_dir(out: &std::path::Path, fold: usize, k: usize) -> PathBuf {
    out.join("folds").join(format!("fold-{}-of-{k}", fold + 1))
}

/// Every limb's network of `cfg` trained on `train`, early-stopped on `valid`, `a.threads` at
/// once, with progress (`label` before each line): the model file's entries (standardisers,
/// no calibration), the networks and the card's figures.
fn train_networks(
    a: &TrainArgs,
    cfg: &CvaeConfig,
    opts: &TrainOptions,
    train: &[&NormSequence],
    valid: &[&NormSequence],
    label: &str,
) -> (Vec<LimbEntry>, Vec<LimbNet>, BTreeMap<String, LimbFigures>) {
    let results = Arc::new(Mutex::new(BTreeMap::new()));
    let queue = Arc::new(Mutex::new(cfg.limbs.clone()));
    let status = Arc::new(Mutex::new(BTreeMap::<String, String>::new()));
    std::thread::scope(|scope| {
        let mut workers = Vec::new();
        for _ in 0..a.threads.max(1) {
            let (queue, results, status, cfg, opts, train, valid) =
                (&queue, &results, &status, &cfg, &opts, &train, &valid);
            workers.push(scope.spawn(move || loop {
                let Some(limb) = queue.lock().unwrap().pop() else { break };
                let tw = limb_windows(cfg, &limb, train, a.stride);
                let vw = limb_windows(cfg, &limb, valid, a.stride);
                eprintln!(
                    "{label}{}: {} train windows, {} validation windows, {} → {}",
                    limb.name, tw.n, vw.n, tw.in_dim, tw.out_dim
                );
                let mut report = |p: TrainProgress| match p {
                    TrainProgress::Batch { limb, epoch, done, total } => {
                        status.lock().unwrap().insert(limb.to_string(), format!("{limb} epoch {epoch} {}", bar(done, total)));
                    }
                    TrainProgress::Epoch(r) => eprintln!(
                        "{label}{:>10} epoch {:3}: train nll {:9.2} kl {:6.2} {:6.2} | valid ll {:9.2} kl {:6.2} {:6.2} mse {:8.4} | {:5.1} s{}",
                        r.limb, r.epoch, r.train_nll, r.train_kl1, r.train_kl2, r.valid_log_likelihood, r.valid_kl1,
                        r.valid_kl2, r.valid_mse, r.seconds, if r.improved { " *" } else { "" }
                    ),
                };
                let out = train_limb(cfg, &limb, &tw, &vw, opts, &mut report);
                status.lock().unwrap().remove(&limb.name);
                results.lock().unwrap().insert(limb.name.clone(), out);
            }));
        }
        // The progress line: what each worker is doing, once a second.
        let mut ticker = Progress::new(&format!("{label}training"));
        while workers.iter().any(|w| !w.is_finished()) {
            std::thread::sleep(std::time::Duration::from_millis(1000));
            let line = status.lock().unwrap().values().cloned().collect::<Vec<_>>().join(" | ");
            ticker.message(&line);
        }
        ticker.finish();
    });
    let mut results = Arc::try_unwrap(results).expect("workers done").into_inner().unwrap();
    let mut entries = Vec::new();
    let mut nets = Vec::new();
    let mut figures = BTreeMap::new();
    for limb in &cfg.limbs {
        let (net, st, fig, _) = results.remove(&limb.name).expect("every limb trained");
        entries.push(LimbEntry {
            name: limb.name.clone(),
            file: format!("{}.bpk", limb.name),
            in_dim: limb.frame_dim() * cfg.past_frames,
            out_dim: limb.frame_dim() * cfg.future_frames,
            standardiser: st,
            calibration: None,
        });
        nets.push(net);
        figures.insert(limb.name.clone(), fig);
    }
    (entries, nets, figures)
}

/// Rounds every network's weights to half precision and says so in the model card.
pub fn round_to_half(file: &mut ModelFile, nets: Vec<LimbNet>) -> Vec<LimbNet> {
    let note = HALF_WEIGHTS_NOTE.to_string();
    if !file.card.notes.contains(&note) {
        file.card.notes.push(note);
    }
    // `train … --half-weights` makes the same model (the calibration is fit after rounding
    // either way): the card's command keeps reproducing it.
    if file.card.command.starts_with("anticipate train") && !file.card.command.contains("--half-weights") {
        file.card.command.push_str(" --half-weights");
    }
    nets.into_iter().map(LimbNet::round_to_half).collect()
}

const HALF_WEIGHTS_NOTE: &str = "Weights rounded to the nearest half-precision number (`--half-weights`); the lean path stores them as half precision, and burn computes the same network on the f32 copies in the weight files.";

/// The model card's words for a calibration fit out of fold on the training people of the
/// `folded` folders, and on the held-out recordings of the `unfolded` ones.
pub fn out_of_fold(
    k: usize,
    folded: &std::collections::BTreeSet<&str>,
    unfolded: &std::collections::BTreeSet<&str>,
) -> String {
    let join = |s: &std::collections::BTreeSet<&str>| s.iter().copied().collect::<Vec<_>>().join(", ");
    format!(
        "the training people of {} out of fold ({k} folds, each forecast by a network trained on the others; their held-out people unseen by it){}",
        join(folded),
        if unfolded.is_empty() {
            String::new()
        } else {
            format!(" and the held-out recordings of {} (no people to keep apart)", join(unfolded))
        }
    )
}

/// Where the calibration of `train` is fit (the model card's note).
pub const OWN_HELD_OUT: &str = "the held-out people";

/// Sampled futures per window for the spread of the calibration.
const CALIBRATION_SAMPLES: usize = 10;

/// What a fit of the calibration is told besides its fixed spans (`calibration::Span`): the
/// onset, the walking span and the held pose's share, all recorded in the model file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    pub onset_frames: usize,
    pub walking_frames: usize,
    pub held_pose_weight: f64,
}

/// The calibration's spans (`calibration.rs`): velocity over 20 frames, centring over 25
/// (0.83 s), and the onset and walking span the caller asks for.
fn calibration_span(choice: Choice) -> Span {
    Span {
        velocity_frames: 20,
        centre_frames: 25,
        onset_frames: choice.onset_frames,
        walking_frames: choice.walking_frames,
        held_pose_weight: choice.held_pose_weight,
        min_class_windows: MIN_CLASS_WINDOWS,
    }
}

/// The onset, walking span and held pose's share a model's calibration was fit with (0: none,
/// or no calibration), which a refit keeps.
pub fn recorded_choice(file: &ModelFile) -> Choice {
    file.limbs.iter().find_map(|e| e.calibration.as_ref()).map_or(
        Choice { onset_frames: 0, walking_frames: 0, held_pose_weight: 0.0 },
        |c| Choice {
            onset_frames: c.onset_frames,
            walking_frames: c.walking_frames,
            held_pose_weight: c.held_pose_weight,
        },
    )
}

/// The choices `calibrate` was given; the ones it was not are the model's own.
#[derive(Debug, Clone, Copy, Default)]
pub struct GivenChoice {
    pub onset_frames: Option<usize>,
    pub walking_frames: Option<usize>,
    pub held_pose_weight: Option<f64>,
}

impl GivenChoice {
    pub fn or_recorded(self, file: &ModelFile) -> Choice {
        let own = recorded_choice(file);
        Choice {
            onset_frames: self.onset_frames.unwrap_or(own.onset_frames),
            walking_frames: self.walking_frames.unwrap_or(own.walking_frames),
            held_pose_weight: self.held_pose_weight.unwrap_or(own.held_pose_weight),
        }
    }
}

/// Fits every limb's calibration on the windows of `sources` (each network forecasting people
/// it did not train on), with a progress bar per limb (`label` before each).
pub fn fit_calibration(
    sources: &mut [Source<'_>],
    label: &str,
    choice: Choice,
) -> Result<Vec<anticipate_model::cvae::calibration::LimbCalibration>> {
    anyhow::ensure!(sources.iter().any(|s| !s.seqs.is_empty()), "no held-out windows to fit the calibration on");
    let mut bars: BTreeMap<String, Progress> = BTreeMap::new();
    Ok(anticipate_model::cvae::calibration::fit_sources(
        sources,
        1,
        CALIBRATION_SAMPLES,
        calibration_span(choice),
        |limb, d, t| {
            let bar =
                bars.entry(limb.to_string()).or_insert_with(|| Progress::new(&format!("{label}calibrating {limb}")));
            bar.update(d, t);
            if d == t {
                bar.finish();
            }
        },
    ))
}

/// Fits the calibration of every limb on the held-out windows into the model file.
pub fn calibrate_into(file: &mut ModelFile, sources: &mut [Source<'_>], fit_on: &str, choice: Choice) -> Result<()> {
    let cals = fit_calibration(sources, "", choice)?;
    file.card.calibration_fit = fit_on.to_string();
    for (e, c) in file.limbs.iter_mut().zip(cals) {
        let at = |v: &[f64], ms: f64| v[((ms / 1000.0 * file.config.rate_hz).round() as usize).clamp(1, v.len()) - 1];
        for (i, b) in c.bins.iter().enumerate() {
            eprintln!(
                "{:>10} class {i}: network {:.2}/{:.2}/{:.2}, velocity {:.2}/{:.2}/{:.2}, smoothing {:.2}/{:.2}/{:.2}, centring {:.2}/{:.2}/{:.2}, variance ×{:.2}/{:.2}/{:.2}, samples ×{:.2}/{:.2}/{:.2} at 100/560/1660 ms",
                e.name,
                at(&b.model_weight, 100.0), at(&b.model_weight, 560.0), at(&b.model_weight, 1660.0),
                at(&b.velocity_weight, 100.0), at(&b.velocity_weight, 560.0), at(&b.velocity_weight, 1660.0),
                at(&b.smooth_weight, 100.0), at(&b.smooth_weight, 560.0), at(&b.smooth_weight, 1660.0),
                at(&b.centre_weight, 100.0), at(&b.centre_weight, 560.0), at(&b.centre_weight, 1660.0),
                at(&b.variance_scale, 100.0), at(&b.variance_scale, 560.0), at(&b.variance_scale, 1660.0),
                at(&b.sample_scale, 100.0), at(&b.sample_scale, 560.0), at(&b.sample_scale, 1660.0),
            );
        }
        e.calibration = Some(c);
    }
    file.card.notes.retain(|n| !n.starts_with("Calibration:"));
    let onset = match choice.onset_frames {
        0 => String::new(),
        r => format!(", in a standing class taken in over an onset (at horizon frame k the weights scaled by min(1, k/{r}), the rest zero velocity's)"),
    };
    let walking = match choice.walking_frames {
        0 => "walking (the root faster than 0.25 m/s over the last 20 frames) or not".to_string(),
        w => format!("walking (the root faster than 0.25 m/s over the last 20 frames and over the last {w}) or not"),
    };
    let held = match choice.held_pose_weight {
        w if w > 0.0 => format!("; in a standing window (not walking), {w} of the network's forecast for the last pose held still (its motion, from the last frame) is taken out of the network's, mean and samples alike, before the blend"),
        _ => String::new(),
    };
    file.card.notes.push(format!(
        "Calibration: per limb, class of the recent motion ({walking} × the limb's speed × roughness) and horizon frame, the mean's motion is a·(network) + b·(constant velocity) + c·(mean of the last 4 frames − last frame) + d·(mean of the last 25 frames − last frame), a convex blend (a, b, c, d ≥ 0, a + b + c + d ≤ 1, the rest zero velocity) fit to the per-joint error with each dataset relative to its own zero-velocity error and reweighted by how much worse than zero velocity the blend does on it (in a walking class no dataset's window weighing more than one of the dataset with the most windows there){onset}, a class of fewer than {MIN_CLASS_WINDOWS} windows left as an empty one (the network as trained, the root's walking classes at constant velocity); the variance is scaled so 73.9 % of true joints fall inside 2σ and the samples' spread to the error — all fit on {fit_on}{held} (anticipate-model::cvae::calibration)."
    ));
    Ok(())
}

fn bar(done: usize, total: usize) -> String {
    let w = 20;
    let filled = (done * w).checked_div(total).unwrap_or(0);
    format!("[{}{}] {done}/{total}", "#".repeat(filled), "-".repeat(w - filled))
}

/// The model card for people: what `model.json` holds, as a page.
pub(crate) fn card_markdown(f: &ModelFile) -> String {
    let c = &f.card;
    let cfg = &f.config;
    let mut s = format!("# Model card: `{}`\n\n", f.id);
    s += &format!(
        "Temporal CVAE (Bütepage et al., ICRA 2018), one network per limb: encoder {} → z₁ ({}), transitioner {} → z₂ ({}), decoder {} → Gaussian over {} future frames from {} past frames at {} fps. Residual targets: {}; canonical heading: {}; KL weight {}.\n\n",
        cfg.encoder_units, cfg.latent, cfg.transitioner_units, cfg.latent, cfg.decoder_units, cfg.future_frames,
        cfg.past_frames, cfg.rate_hz, cfg.residual, cfg.canonical_heading, cfg.kl_weight
    );
    s += &format!(
        "* Data: {}\n* Split: {} ({} validation recordings, listed in model.json)\n",
        c.data.join(", "),
        c.split,
        c.valid_recordings.len()
    );
    for (dataset, rule) in &c.split_rules {
        let people: Vec<&str> =
            c.valid_subjects.iter().filter(|s| dataset_of(s) == dataset).map(String::as_str).collect();
        s += &format!(
            "  * held out of {dataset}: {rule}{}\n",
            if people.is_empty() { String::new() } else { format!(": {}", people.join(", ")) }
        );
    }
    s += &format!("* Command: `{}`\n* Seed: {}\n* Wall time: {:.0} s\n\n", c.command, c.seed, c.wall_time_s);
    s += "| limb | epochs | best epoch | train windows | validation windows | valid log-likelihood | valid KL z₁ | valid KL z₂ | valid MSE |\n|---|---|---|---|---|---|---|---|---|\n";
    for (limb, l) in &c.limbs {
        s += &format!(
            "| {limb} | {} | {}{} | {} | {} | {:.2} | {:.2} | {:.2} | {:.4} |\n",
            l.epochs,
            l.best_epoch,
            if l.averaged_weights { " (averaged weights)" } else { "" },
            l.train_windows,
            l.valid_windows,
            l.valid_log_likelihood,
            l.valid_kl1,
            l.valid_kl2,
            l.valid_mse
        );
    }
    for n in &c.notes {
        s += &format!("\n{n}\n");
    }
    s
}
