//! `anticipate eval …`: the paper's experiments on dataset folders.

use crate::progress::Progress;
use crate::train::load_sequences;
use anticipate_core::sequence::NormSequence;
use anticipate_data::dataset::Filter;
use anticipate_eval::mpe;
use anticipate_model::cvae::calibration::Source;
use anticipate_model::cvae::file::{ModelCard, ModelFile};
use anticipate_model::cvae::{CvaeConfig, CvaePredictor};
use anticipate_model::{Extrapolation, Predictor};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Sequences of a split: `valid`/`train` as the model card holds them out (every recording of a
/// person the model did not train on: a held-out person, or anyone in a folder the model was not
/// trained on), `all`, or a value of the datasets' own `split` column.
pub fn split_sequences(data: &[PathBuf], split: &str, card: &ModelFile, rate_hz: f64) -> Result<Vec<NormSequence>> {
    let filter = match split {
        "valid" | "train" | "all" => Filter::default(),
        other => Filter { splits: vec![other.to_string()], ..Default::default() },
    };
    let seqs = load_sequences(data, rate_hz, &filter)?;
    let out: Vec<NormSequence> = seqs
        .into_iter()
        .filter(|s| match split {
            "valid" => held_out(card, s),
            "train" => !held_out(card, s),
            _ => true,
        })
        .collect();
    anyhow::ensure!(!out.is_empty(), "split `{split}` selects no recording of {:?}", data);
    Ok(out)
}

/// Held out by a model: a folder it did not train on, a held-out person, a held-out recording.
fn held_out(file: &ModelFile, s: &NormSequence) -> bool {
    let c = &file.card;
    !c.data.iter().any(|d| d == s.dataset())
        || c.valid_subjects.contains(&s.subject)
        || c.valid_recordings.contains(&s.recording)
}

/// The sequences of each dataset folder, then all of them (`pooled`; with one folder, just it):
/// no dataset hides behind another in a report. The last group is the whole.
fn by_dataset<'a>(seqs: &[&'a NormSequence]) -> Vec<(String, Vec<&'a NormSequence>)> {
    let mut out: Vec<(String, Vec<&NormSequence>)> = Vec::new();
    for s in seqs {
        match out.iter_mut().find(|(d, _)| d == s.dataset()) {
            Some((_, v)) => v.push(s),
            None => out.push((s.dataset().to_string(), vec![s])),
        }
    }
    if out.len() > 1 {
        out.push(("pooled".into(), seqs.to_vec()));
    }
    out
}

pub fn load_cvae(models: &Path, seed: u64) -> Result<CvaePredictor> {
    CvaePredictor::load(models, seed).with_context(|| format!("loading the CVAE from {}", models.display()))
}

/// Networks of `file`'s configuration (`dirs`: fold networks, or models of other held-out
/// people), each with those of `all` it held out that `file`'s model trained on (its own
/// held-out people stay unseen).
fn other_networks<'a>(
    file: &ModelFile,
    models: &Path,
    all: &'a [NormSequence],
    dirs: &[PathBuf],
) -> Result<(Vec<CvaePredictor>, Vec<Vec<&'a NormSequence>>)> {
    let (mut preds, mut held) = (Vec::new(), Vec::new());
    for dir in dirs {
        let other = anticipate_model::cvae::file::load_model(dir, &burn::prelude::Device::flex())?.0;
        anyhow::ensure!(
            other.config == file.config,
            "`{}`: its configuration differs from {}'s (the calibration is one network's)",
            dir.display(),
            models.display()
        );
        let theirs: Vec<&NormSequence> = all.iter().filter(|s| held_out(&other, s)).collect();
        anyhow::ensure!(!theirs.is_empty(), "`{}`: its held-out split selects no recording of the data", dir.display());
        let unseen_here = |s: &NormSequence| {
            file.card.valid_subjects.contains(&s.subject) || file.card.valid_recordings.contains(&s.recording)
        };
        let seqs: Vec<&NormSequence> = theirs.into_iter().filter(|s| !unseen_here(s)).collect();
        eprintln!("{}: {} held-out sequences {} trained on", dir.display(), seqs.len(), models.display());
        preds.push(load_cvae(dir, file.card.seed)?);
        held.push(seqs);
    }
    Ok((preds, held))
}

/// The model's held-out sequences of `all` in the folders it trained on that none of `forecast`
/// holds (folders without identities, which `train --calibration-folds` leaves to the model
/// itself).
fn unforecast_held_out<'a>(
    file: &ModelFile,
    all: &'a [NormSequence],
    forecast: &[Vec<&NormSequence>],
) -> Vec<&'a NormSequence> {
    let covered: std::collections::BTreeSet<&str> = forecast.iter().flatten().map(|s| s.dataset()).collect();
    all.iter()
        .filter(|s| {
            held_out(file, s) && !covered.contains(s.dataset()) && file.card.data.iter().any(|d| d == s.dataset())
        })
        .collect()
}

/// The fold networks of a model trained with `--calibration-folds` (none for others), checked
/// to be there: its calibration cannot be refit without them.
fn fold_networks(models: &Path, card: &ModelCard) -> Result<Vec<PathBuf>> {
    let k = card.calibration_folds;
    let dirs: Vec<PathBuf> = (0..k).map(|f| crate::train::fold_dir(models, f, k)).collect();
    for d in &dirs {
        anyhow::ensure!(
            d.join("model.json").is_file(),
            "{}: the model's calibration is fit out of fold, and its fold network {} is missing (`anticipate train --calibration-folds {k}` writes it)",
            models.display(),
            d.display()
        );
    }
    Ok(dirs)
}

/// `anticipate calibrate`: the calibration of a trained model fit again on its held-out people,
/// or (`from`) on other networks of its configuration, each on the people it held out that
/// this model trained on.
pub fn calibrate(
    models: &Path,
    data: &[PathBuf],
    out: &Path,
    remove: bool,
    half_weights: bool,
    from: &[PathBuf],
    given: crate::train::GivenChoice,
) -> Result<()> {
    let (mut file, mut nets) = anticipate_model::cvae::file::load_model(models, &burn::prelude::Device::flex())?;
    let choice = given.or_recorded(&file);
    if half_weights {
        nets = crate::train::round_to_half(&mut file, nets);
    }
    for e in &mut file.limbs {
        e.calibration = None;
    }
    file.card.calibration_fit.clear();
    // Still out of fold only when refit from exactly its own fold networks.
    let k = from.len();
    let own_folds = k > 0 && from.iter().enumerate().all(|(f, d)| *d == crate::train::fold_dir(models, f, k));
    file.card.calibration_folds = if own_folds && !remove { k } else { 0 };
    if !remove {
        if from.is_empty() {
            let seqs = split_sequences(data, "valid", &file, file.config.rate_hz)?;
            let refs: Vec<&NormSequence> = seqs.iter().collect();
            let mut pred = crate::train::lean_predictor(&file, &nets, file.card.seed);
            let mut sources = [Source { pred: &mut pred, seqs: refs }];
            crate::train::calibrate_into(&mut file, &mut sources, crate::train::OWN_HELD_OUT, choice)?;
        } else {
            let all = load_sequences(data, file.config.rate_hz, &Filter::default())?;
            let (mut preds, mut held) = other_networks(&file, models, &all, from)?;
            let own = unforecast_held_out(&file, &all, &held);
            let folded: std::collections::BTreeSet<&str> = held.iter().flatten().map(|s| s.dataset()).collect();
            let unfolded: std::collections::BTreeSet<&str> = own.iter().map(|s| s.dataset()).collect();
            let names: Vec<String> = from.iter().map(|d| format!("`{}`", d.display())).collect();
            let fit_on = if own_folds {
                crate::train::out_of_fold(k, &folded, &unfolded)
            } else {
                format!(
                    "the held-out people of {} (this model trained on them; those networks did not)",
                    names.join(", ")
                )
            };
            if !own.is_empty() {
                preds.push(crate::train::lean_predictor(&file, &nets, file.card.seed));
                held.push(own);
            }
            let mut sources: Vec<Source> =
                preds.iter_mut().zip(held).map(|(pred, seqs)| Source { pred, seqs }).collect();
            crate::train::calibrate_into(&mut file, &mut sources, &fit_on, choice)?;
        }
    }
    anticipate_model::cvae::file::save_model(out, &file, nets)?;
    let card = out.join("CARD.md");
    std::fs::write(&card, crate::train::card_markdown(&file)).with_context(|| format!("writing {}", card.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// The CVAE, its configuration, the sequences of `split` (held out by its model card), and its
/// model file.
fn cvae_and_split(
    models: &Path,
    data: &[PathBuf],
    split: &str,
) -> Result<(CvaePredictor, CvaeConfig, Vec<NormSequence>, ModelFile)> {
    let cvae = load_cvae(models, 1)?;
    let file = anticipate_model::cvae::file::load_model(models, &burn::prelude::Device::flex())?.0;
    let cfg = cvae.cfg.clone();
    let seqs = split_sequences(data, split, &file, cfg.rate_hz)?;
    Ok((cvae, cfg, seqs, file))
}

pub fn eval_mpe(
    data: &[PathBuf],
    split: &str,
    models: &Path,
    out: &Path,
    stride: usize,
    cross_fit: bool,
) -> Result<()> {
    let (cvae, cfg, seqs, model_file) = cvae_and_split(models, data, split)?;
    let card = &model_file.card;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let methods = |cvae: CvaePredictor| -> Vec<(String, Box<dyn Predictor>)> {
        vec![
            ("cvae".into(), Box::new(cvae)),
            ("constant_velocity".into(), Box::new(Extrapolation::constant_velocity(p, f, 20))),
            ("zero_velocity".into(), Box::new(Extrapolation::zero_velocity(p, f, 20))),
        ]
    };
    let names: Vec<String> = ["cvae", "constant_velocity", "zero_velocity"].map(String::from).to_vec();
    let rows = if cross_fit {
        anyhow::ensure!(
            cvae.has_calibration(),
            "{}: --cross-fit refits a calibration, and this model has none",
            models.display()
        );
        // Split by person where the card held people out, or a folder not trained on has people.
        let mut people: BTreeMap<&str, std::collections::BTreeSet<&str>> = BTreeMap::new();
        for s in &seqs {
            people.entry(s.dataset()).or_default().insert(&s.subject);
        }
        let folds = anticipate_data::split::two_folds(&seqs, |s| {
            card.valid_subjects.contains(&s.subject)
                || (!card.data.iter().any(|d| d == s.dataset())
                    && people[s.dataset()].len() >= anticipate_data::split::MIN_PEOPLE)
        });
        let fold_dirs = fold_networks(models, card)?;
        // Each half refits with the onset and walking span the shipped calibration was fit with.
        let choice = crate::train::recorded_choice(&model_file);
        // The fold networks' held-out people are training people here: the whole data, once.
        let all = if fold_dirs.is_empty() { vec![] } else { load_sequences(data, cfg.rate_hz, &Filter::default())? };
        let mut parts = Vec::new();
        for fold in 0..2 {
            let of = |inside: bool| -> Vec<&NormSequence> {
                seqs.iter().zip(&folds).filter(|(_, f)| (**f == fold) == inside).map(|(s, _)| s).collect()
            };
            let (fit_on, score) = (of(false), of(true));
            if !fold_dirs.is_empty() && score.is_empty() {
                continue; // the fold networks fit it: nobody of this half to score
            }
            anyhow::ensure!(
                !score.is_empty() && (!fit_on.is_empty() || !fold_dirs.is_empty()),
                "--cross-fit needs held-out people in both folds"
            );
            let mut refit = load_cvae(models, 1)?;
            // Out of fold: the fold networks' forecasts as trained, and of the held-out
            // people only those of the folders they do not forecast, this half of them.
            let (mut preds, held) = other_networks(&model_file, models, &all, &fold_dirs)?;
            let covered: std::collections::BTreeSet<&str> = held.iter().flatten().map(|s| s.dataset()).collect();
            let own: Vec<&NormSequence> = fit_on.iter().copied().filter(|s| !covered.contains(s.dataset())).collect();
            let mut sources: Vec<Source> = vec![Source { pred: &mut refit, seqs: own }];
            sources.extend(preds.iter_mut().zip(held).map(|(pred, seqs)| Source { pred, seqs }));
            let cals = crate::train::fit_calibration(&mut sources, &format!("fold {}: ", fold + 1), choice)?;
            refit.set_calibration(Some(cals));
            let mut bar = Progress::new(&format!("fold {}: evaluating windows", fold + 1));
            parts.push(mpe::evaluate(&score, &mut methods(refit), cfg.rate_hz, stride, |d, t| bar.update(d, t)));
            bar.finish();
        }
        mpe::merge(&parts)
    } else {
        let refs: Vec<&NormSequence> = seqs.iter().collect();
        let mut bar = Progress::new("evaluating windows");
        let rows = mpe::evaluate(&refs, &mut methods(cvae), cfg.rate_hz, stride, |d, t| bar.update(d, t));
        bar.finish();
        rows
    };
    let csv = out.join("mpe.csv");
    mpe::write_csv(&rows, &csv).with_context(|| format!("writing {}", csv.display()))?;
    mpe::plot(&rows, &out.join("mpe"))?;
    mpe::plot_datasets(&rows, &out.join("mpe-datasets"))?;
    mpe::plot_calibration(&rows, "cvae", &out.join("calibration"))?;
    let mut report = mpe_report(&rows, &names, split, seqs.len());
    if cross_fit && card.calibration_folds > 0 {
        report.insert_str(
            0,
            &format!(
                "Calibration cross-fitted: refit on the {} fold networks' forecasts of the training people as trained, and of the held-out people only those of the folders they do not forecast, one half of them, scored on the other half, both ways.\n\n",
                card.calibration_folds
            ),
        );
    } else if cross_fit {
        report.insert_str(
            0,
            "Calibration cross-fitted: refit on one half of the held-out people, scored on the other half, both ways.\n\n",
        );
    } else if !card.calibration_fit.is_empty() {
        report.insert_str(0, &format!("Calibration fit on {}.\n\n", card.calibration_fit));
    }
    print!("{report}");
    std::fs::write(out.join("mpe.md"), &report).with_context(|| format!("writing {}", out.join("mpe.md").display()))?;
    println!(
        "wrote {}, mpe.md, mpe.png/.svg, mpe-datasets.png/.svg, calibration.png/.svg in {}",
        csv.display(),
        out.display()
    );
    Ok(())
}

/// Per dataset (then pooled): the error table at the paper's horizons, the bar (the first method
/// never worse than the better baseline past 100 ms; its margin at 1 s) and the calibration.
fn mpe_report(rows: &[mpe::MpeRow], methods: &[String], split: &str, sequences: usize) -> String {
    use std::fmt::Write as _;
    let mut datasets: Vec<String> = rows.iter().map(|r| r.dataset.clone()).collect();
    datasets.dedup();
    datasets.retain(|d| d != "pooled");
    datasets.push("pooled".into());
    let mut s =
        format!("Held-out split `{split}`, {sequences} sequences; mpjpe_m, all counted joints, world frame.\n\n");
    let curve = |d: &str, m: &str| -> Vec<&mpe::MpeRow> {
        rows.iter().filter(|r| r.dataset == d && r.method == m && r.limb == "all").collect()
    };
    let at = |rs: &[&mpe::MpeRow], ms: f64| -> Option<mpe::MpeRow> {
        rs.iter().min_by(|a, b| (a.horizon_ms - ms).abs().total_cmp(&(b.horizon_ms - ms).abs())).map(|r| (*r).clone())
    };
    for d in &datasets {
        let c0 = curve(d, &methods[0]);
        let (w0, w1) = (at(&c0, 100.0).map_or(0, |r| r.windows), at(&c0, 1000.0).map_or(0, |r| r.windows));
        let _ = writeln!(s, "### {d} ({w0} windows at 100 ms, {w1} at 1 s)\n");
        let _ = writeln!(s, "| method | 100 ms | 300 ms | 560 ms | 1000 ms | 1660 ms |\n|---|---|---|---|---|---|");
        for m in methods {
            let rs = curve(d, m);
            let cells: Vec<String> = [100.0, 300.0, 560.0, 1000.0, 1660.0]
                .iter()
                .map(|ms| at(&rs, *ms).map_or("–".into(), |r| format!("{:.4}", r.mpjpe_m)))
                .collect();
            let _ = writeln!(s, "| {m} | {} |", cells.join(" | "));
        }
        if methods.len() >= 3 {
            let (c, v, z) = (curve(d, &methods[0]), curve(d, &methods[1]), curve(d, &methods[2]));
            let losing: Vec<String> = c
                .iter()
                .zip(&v)
                .zip(&z)
                .filter(|((c, v), z)| c.horizon_ms > 100.0 && c.mpjpe_m >= v.mpjpe_m.min(z.mpjpe_m))
                .map(|((c, _), _)| format!("{:.0}", c.horizon_ms))
                .collect();
            let best_1s = at(&v, 1000.0).zip(at(&z, 1000.0)).map(|(v, z)| v.mpjpe_m.min(z.mpjpe_m));
            let margin = at(&c, 1000.0).zip(best_1s).map_or(f64::NAN, |(c, b)| 100.0 * (1.0 - c.mpjpe_m / b));
            let _ = writeln!(
                s,
                "\n{} at 1 s: {margin:.1} % below the better baseline; frames past 100 ms where it is not below both: {}",
                methods[0],
                if losing.is_empty() { "none".into() } else { format!("{} ms", losing.join(", ")) }
            );
            if let (Some(c1), Some(c2)) = (at(&c, 1000.0), at(&c, 1660.0)) {
                if c1.inside_1sigma.is_finite() {
                    let _ = writeln!(
                        s,
                        "calibration (calibrated: 19.9 % / 73.9 %): inside 1σ / 2σ at 1 s {:.1} % / {:.1} %, at 1.66 s {:.1} % / {:.1} %",
                        100.0 * c1.inside_1sigma,
                        100.0 * c1.inside_2sigma,
                        100.0 * c2.inside_1sigma,
                        100.0 * c2.inside_2sigma
                    );
                }
            }
        }
        s.push('\n');
    }
    s
}

/// Options of `eval reach` beyond the data and model.
pub struct ReachOptions {
    pub targets: Option<PathBuf>,
    pub sigma: Option<f64>,
    pub frames: Option<String>,
    pub temperature: Option<f64>,
    pub stream: bool,
    /// Classify these recordings' reaches (any split) instead of the split's; they are then not
    /// used for targets or the temperature either.
    pub recordings: Vec<String>,
}

/// Targets from a scene-targets JSON or a CSV `id,x_m,y_m,z_m,sigma_m`; errors name the file
/// and line.
fn read_targets(path: &Path) -> Result<Vec<anticipate_core::intent::Target>> {
    use anticipate_core::intent::Target;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading targets {}", path.display()))?;
    if text.trim_start().starts_with('{') {
        return anticipate_core::messages::SceneTargetsMsg::decode_targets(text.as_bytes())
            .with_context(|| format!("{}: not a scene-targets message", path.display()));
    }
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1).filter(|(_, l)| !l.trim().is_empty()) {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        anyhow::ensure!(cells.len() == 5, "{}:{}: expected id,x_m,y_m,z_m,sigma_m", path.display(), i + 1);
        let num = |k: usize| -> Result<f64> {
            cells[k]
                .parse()
                .map_err(|_| anyhow::anyhow!("{}:{}: `{}` is not a number", path.display(), i + 1, cells[k]))
        };
        let t = Target { id: cells[0].to_string(), position_world_m: [num(1)?, num(2)?, num(3)?], sigma_m: num(4)? };
        anyhow::ensure!(t.sigma_m > 0.0, "{}:{}: sigma_m must be positive", path.display(), i + 1);
        out.push(t);
    }
    Ok(out)
}

/// `eval reach`: reach-and-take trajectories of `split` classified early (Table I, Fig. 6),
/// with the targets a deployment would have, every method scored by the same window and
/// temperature, Wilson intervals, a σ sweep, a leave-one-out figure over every reach, the
/// posterior's calibration, and (`--stream`) the decision time through the real intent stage.
pub fn eval_reach(data: &Path, split: &str, models: &Path, column: &str, out: &Path, o: &ReachOptions) -> Result<()> {
    use anticipate_core::intent::{Scoring, ScoringWindow, Target};
    use anticipate_data::dataset::Dataset;
    use anticipate_data::sequences::point_sequence;
    use anticipate_eval::reach::{self, Method, Reach};
    use std::fmt::Write as _;
    let cfg = load_cvae(models, 1)?.cfg.clone();
    let ds = Dataset::open(data)?;
    let reach_rows = |s: &str| -> Vec<&anticipate_data::dataset::IndexRow> {
        ds.rows.iter().filter(|r| r.split == s && r.get("reach_and_take") == Some("1")).collect()
    };
    let load = |rows: &[&anticipate_data::dataset::IndexRow]| -> Result<Vec<NormSequence>> {
        rows.iter().map(|r| Ok(point_sequence(&ds.dir.join(&r.file), r, column, cfg.rate_hz, 0, 0)?)).collect()
    };
    let (train_rows, eval_rows) = if o.recordings.is_empty() {
        (reach_rows("train"), reach_rows(split))
    } else {
        let chosen = |r: &&anticipate_data::dataset::IndexRow| o.recordings.contains(&r.recording);
        let rest: Vec<_> = reach_rows("train").into_iter().filter(|r| !chosen(r)).collect();
        let all: Vec<_> =
            ds.rows.iter().filter(|r| r.get("reach_and_take") == Some("1")).filter(|r| chosen(r)).collect();
        (rest, all)
    };
    anyhow::ensure!(!eval_rows.is_empty(), "{}: no reach-and-take rows in split `{split}`", ds.dir.display());
    let train_seqs = load(&train_rows)?;
    let eval_seqs = load(&eval_rows)?;
    fn as_reaches(seqs: &[NormSequence]) -> Vec<Reach<'_>> {
        seqs.iter().map(|s| Reach { seq: s, pad: 0, label: s.action.clone() }).collect()
    }
    let train_reaches = as_reaches(&train_seqs);
    let reaches = as_reaches(&eval_seqs);
    // Targets: the scene's (a file), else the train split's end points — never the split scored.
    let mut targets: Vec<Target> = match &o.targets {
        Some(f) => read_targets(f)?,
        None => reach::targets_from(&train_reaches, o.sigma),
    };
    if let Some(s) = o.sigma {
        anyhow::ensure!(s > 0.0, "`--sigma {s}`: must be positive");
        targets.iter_mut().for_each(|t| t.sigma_m = s);
    }
    anyhow::ensure!(
        !targets.is_empty(),
        "no reaching targets: {} has no `train` reach-and-take rows to take end points from, and no --targets FILE was given",
        ds.dir.display()
    );
    let unknown: Vec<&str> =
        reaches.iter().map(|r| r.label.as_str()).filter(|l| !targets.iter().any(|t| t.id == *l)).collect();
    anyhow::ensure!(unknown.is_empty(), "reaches labelled {unknown:?} have no target of that id");
    let window = match &o.frames {
        Some(f) => ScoringWindow::parse(f).map_err(|e| anyhow::anyhow!("`--frames {e}"))?,
        None => anticipate_core::config::default_scoring_window(),
    };
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let methods = |cvae: &Path| -> Result<Vec<Method>> {
        Ok(vec![
            Method {
                name: "cvae".into(),
                predictor: Box::new(load_cvae(cvae, 1)?),
                own_variance: true,
                observed_only: false,
            },
            Method {
                name: "linear_extrapolation".into(),
                predictor: Box::new(Extrapolation::constant_velocity(p, f, 20)),
                own_variance: false,
                observed_only: true,
            },
            Method {
                name: "current_position".into(),
                predictor: Box::new(Extrapolation::zero_velocity(p, f, 20)),
                own_variance: false,
                observed_only: true,
            },
        ])
    };
    let run = |rs: &[Reach],
               ts: &[Target],
               scoring: &Scoring,
               what: &str|
     -> Result<(Vec<reach::ReachRow>, Vec<Vec<reach::Decision>>)> {
        let mut ms = methods(models)?;
        let mut bar = Progress::new(what);
        let r = reach::evaluate(rs, ts, &mut ms, scoring, cfg.rate_hz, &reach::PERCENTS, |d, t| bar.update(d, t));
        bar.finish();
        Ok(r)
    };
    // The temperature: given, or the one whose posterior best predicts the train reaches' labels.
    let temperature = match (o.temperature, train_reaches.is_empty()) {
        (Some(t), _) => {
            anyhow::ensure!(t > 0.0, "`--temperature {t}`: must be positive");
            t
        }
        (None, true) => 1.0,
        (None, false) => {
            let mut ms = methods(models)?;
            let mut bar = Progress::new("fitting the temperature on the train split's reaches");
            let untempered = Scoring { window, temperature: 1.0 };
            let (_, d) = reach::evaluate(
                &train_reaches,
                &targets,
                &mut ms[..1],
                &untempered,
                cfg.rate_hz,
                &reach::FIT_PERCENTS,
                |d, t| bar.update(d, t),
            );
            bar.finish();
            reach::fit_temperature(&d[0])
        }
    };
    let scoring = Scoring { window, temperature };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (rows, _) = run(&reaches, &targets, &scoring, "classifying reaches")?;
    reach::write_csv(&rows, &out.join("reach.csv"))?;
    reach::plot(&rows, &out.join("reach"))?;
    let mut md = format!(
        "{} reach-and-take trajectories of {}, {} targets ({}); scoring: frames `{}`, temperature {:.2}.\n\n",
        reaches.len(),
        if o.recordings.is_empty() {
            format!("split `{split}`")
        } else {
            format!("{} given recordings", o.recordings.len())
        },
        targets.len(),
        o.targets.as_ref().map_or("the train split's end points".to_string(), |f| f.display().to_string()),
        window.label(),
        temperature
    );
    md += &reach::table(&rows);
    // The paper's scoring beside it, and other windows: the rule is the same for every method.
    let _ = writeln!(md, "\n### Scoring window (rate at 20 % / 43 %, every method scored the same way)\n");
    let _ = writeln!(md, "| frames | cvae | linear_extrapolation | current_position |\n|---|---|---|---|");
    for w in ["all", "last:1", "last:5", "last:10", "last:20", "range:0.5-1.0"] {
        let sw = ScoringWindow::parse(w).map_err(anyhow::Error::msg)?;
        let (r, _) = run(&reaches, &targets, &Scoring { window: sw, temperature }, &format!("frames {w}"))?;
        let _ = writeln!(md, "{}", early_rates_row(w, &r));
    }
    // σ as a stated scene uncertainty.
    let _ = writeln!(md, "\n### Target σ (rate at 20 % / 43 %)\n");
    let _ = writeln!(md, "| σ | cvae | linear_extrapolation | current_position |\n|---|---|---|---|");
    for sigma in [0.01, 0.02, 0.03, 0.04, 0.05] {
        let ts: Vec<Target> = targets.iter().map(|t| Target { sigma_m: sigma, ..t.clone() }).collect();
        let (r, _) = run(&reaches, &ts, &scoring, &format!("σ {sigma} m"))?;
        let _ = writeln!(md, "{}", early_rates_row(&format!("{sigma} m"), &r));
    }
    // Leave one out: every reach of the folder, each classified with targets from all the others.
    if !train_reaches.is_empty() {
        let all: Vec<&Reach> = train_reaches.iter().chain(&reaches).collect();
        let mut ms = methods(models)?;
        let mut correct = vec![vec![0usize; reach::PERCENTS.len()]; ms.len()];
        let mut bar = Progress::new("leave one out");
        for (i, r) in all.iter().enumerate() {
            let others: Vec<Reach> = all
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, x)| Reach { seq: x.seq, pad: x.pad, label: x.label.clone() })
                .collect();
            let ts = reach::targets_from(&others, o.sigma);
            let (rr, _) = reach::evaluate(
                std::slice::from_ref(r),
                &ts,
                &mut ms,
                &scoring,
                cfg.rate_hz,
                &reach::PERCENTS,
                |_, _| {},
            );
            for (m, c) in correct.iter_mut().enumerate() {
                for (k, ck) in c.iter_mut().enumerate() {
                    *ck += usize::from(rr[m * reach::PERCENTS.len() + k].rate > 0.5);
                }
            }
            bar.update(i + 1, all.len());
        }
        bar.finish();
        let _ = writeln!(
            md,
            "\n### Leave one out: all {} reaches of the folder, targets from the others' end points\n\n| method | 20 % | 43 % | 60 % | 80 % | 100 % |\n|---|---|---|---|---|---|",
            all.len()
        );
        for (m, c) in ms.iter().zip(&correct) {
            let cells: Vec<String> = c
                .iter()
                .map(|k| {
                    let (lo, hi) = reach::wilson(*k, all.len());
                    format!("{:.1} [{:.0}–{:.0}]", 100.0 * *k as f64 / all.len() as f64, lo * 100.0, hi * 100.0)
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", m.name, cells.join(" | "));
        }
        let _ = writeln!(
            md,
            "\n(The model saw the train split's reaches; the targets of each left-out reach are the others'.)"
        );
    }
    // Calibration of the posterior at every stage of the reach (the live stage decides at every
    // frame): the plain product against the tempered one.
    let (_, dense) = {
        let mut ms = methods(models)?;
        let mut bar = Progress::new("calibration over dense cuts");
        let r = reach::evaluate(&reaches, &targets, &mut ms, &scoring, cfg.rate_hz, &reach::FIT_PERCENTS, |d, t| {
            bar.update(d, t)
        });
        bar.finish();
        r
    };
    let decisions = dense;
    let raw: Vec<Vec<reach::Decision>> = decisions.iter().map(|d| d.iter().map(|x| x.at(1.0)).collect()).collect();
    let names = ["cvae", "linear_extrapolation", "current_position"];
    let rel: Vec<(String, Vec<reach::Decision>)> = vec![
        ("cvae, T = 1".to_string(), raw[0].clone()),
        (format!("cvae, T = {temperature:.1}"), decisions[0].clone()),
    ];
    reach::plot_reliability(&rel, &out.join("calibration"))?;
    let _ = writeln!(
        md,
        "\n### Calibration of the posterior (split `{split}`, cuts at the first frame, 5, 10, … 100 %)\n\n| method | T | ECE | mean NLL |\n|---|---|---|---|"
    );
    for (i, n) in names.iter().enumerate() {
        for (t, d) in [(1.0, &raw[i]), (temperature, &decisions[i])] {
            let _ =
                writeln!(md, "| {n} | {t:.2} | {:.1} % | {:.3} |", 100.0 * reach::reliability(d).1, reach::mean_nll(d));
        }
    }
    if o.stream {
        md += &stream_reaches(&reaches, &targets, &scoring, models, cfg.rate_hz, out)?;
    }
    std::fs::write(out.join("reach.md"), &md)?;
    for t in &targets {
        println!(
            "  target {}: ({:.3}, {:.3}, {:.3}) m, σ {:.3} m",
            t.id, t.position_world_m[0], t.position_world_m[1], t.position_world_m[2], t.sigma_m
        );
    }
    print!("{md}");
    println!(
        "wrote {}/reach.csv, reach.md, reach.png/.svg, calibration.png/.svg{}",
        out.display(),
        if o.stream { ", stream.csv, decision.png/.svg" } else { "" }
    );
    Ok(())
}

/// One table row: each method's rate at 20 % and 43 % of the reach.
fn early_rates_row(label: &str, rows: &[anticipate_eval::reach::ReachRow]) -> String {
    let cell = |m: &str| {
        let at = |pc: f64| rows.iter().find(|x| x.method == m && x.percent == pc).map_or(f64::NAN, |x| x.rate * 100.0);
        format!("{:.1} / {:.1}", at(20.0), at(43.0))
    };
    format!("| {label} | {} | {} | {} |", cell("cvae"), cell("linear_extrapolation"), cell("current_position"))
}

/// `--stream`: each reach replayed frame by frame (from its onset to its end) through the real
/// intent stage at several confidence thresholds: when the top target first holds ≥ the
/// threshold (`confident_since_s`), and whether it is the right one.
fn stream_reaches(
    reaches: &[anticipate_eval::reach::Reach],
    targets: &[anticipate_core::intent::Target],
    scoring: &anticipate_core::intent::Scoring,
    models: &Path,
    rate_hz: f64,
    out: &Path,
) -> Result<String> {
    use anticipate_core::messages::ForecastMsg;
    use anticipate_core::skeleton::{Joint, JOINT_COUNT};
    use anticipate_eval::plot::{line_panels, Panel, Series};
    use anticipate_eval::reach::{forecast_at, Method};
    use anticipate_stages::intent::IntentStage;
    use anticipate_stages::Stage;
    use std::fmt::Write as _;
    const THRESHOLDS: [f64; 7] = [0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99];
    let mut method = Method {
        name: "cvae".into(),
        predictor: Box::new(load_cvae(models, 1)?),
        own_variance: true,
        observed_only: false,
    };
    let dt = 1.0 / rate_hz;
    // Per threshold: (decided right, decided wrong, decision times of the right ones).
    let mut results = vec![(0usize, 0usize, Vec::<f64>::new()); THRESHOLDS.len()];
    let mut csv = String::from("reach,label,threshold,decided_ms,decision,correct\n");
    let mut bar = Progress::new("streaming reaches through the intent stage");
    for (i, r) in reaches.iter().enumerate() {
        let mut stages: Vec<IntentStage> =
            THRESHOLDS.iter().map(|t| IntentStage::new(targets.to_vec(), Joint::RHand, *t, *scoring)).collect();
        let mut first: Vec<Option<(f64, String)>> = vec![None; THRESHOLDS.len()];
        for seen in 1..=r.frames().len() {
            let (mean, var) = forecast_at(&mut method, r, seen);
            // Every joint of the message is the tracked point (a one-point model).
            let flat = |v: &[[f64; 3]]| -> Vec<f32> {
                v.iter().flat_map(|p| std::iter::repeat_n(p.map(|x| x as f32), JOINT_COUNT).flatten()).collect()
            };
            let stamp_s = (seen - 1) as f64 * dt;
            let msg = ForecastMsg {
                stamp_s,
                seq: seen as u64,
                source_t_s: stamp_s,
                sensor: "reach".into(),
                body: "b0".into(),
                frame: anticipate_core::frames::WORLD.into(),
                method: "cvae".into(),
                dt_s: dt,
                frames: mean.len(),
                mean_m: flat(&mean),
                variance_m2: flat(&var),
                samples_m: vec![],
            };
            for (k, st) in stages.iter_mut().enumerate() {
                let intent = st.process(msg.clone()).map_err(anyhow::Error::msg)?.expect("an intent per forecast");
                if first[k].is_none() {
                    if let (Some(since), Some(top)) = (intent.confident_since_s, &intent.top) {
                        first[k] = Some((since * 1000.0, top.id.clone()));
                    }
                }
            }
        }
        for (k, f) in first.iter().enumerate() {
            match f {
                Some((ms, id)) => {
                    let ok = *id == r.label;
                    if ok {
                        results[k].0 += 1;
                        results[k].2.push(*ms);
                    } else {
                        results[k].1 += 1;
                    }
                    let _ = writeln!(csv, "{},{},{},{ms:.0},{id},{ok}", r.seq.name, r.label, THRESHOLDS[k]);
                }
                None => {
                    let _ = writeln!(csv, "{},{},{},,,false", r.seq.name, r.label, THRESHOLDS[k]);
                }
            }
        }
        bar.update(i + 1, reaches.len());
    }
    bar.finish();
    std::fs::write(out.join("stream.csv"), csv)?;
    let n = reaches.len() as f64;
    let mut md = format!(
        "\n### Decision time through the intent stage (`--stream`, {} reaches)\n\n| threshold | decided right | decided wrong | never | median time to a right decision |\n|---|---|---|---|---|\n",
        reaches.len()
    );
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for (k, (right, wrong, times)) in results.iter().enumerate() {
        let mut t = times.clone();
        t.sort_by(f64::total_cmp);
        let median = t.get(t.len() / 2).copied().unwrap_or(f64::NAN);
        let _ = writeln!(
            md,
            "| {} | {:.1} % | {:.1} % | {:.1} % | {median:.0} ms |",
            THRESHOLDS[k],
            100.0 * *right as f64 / n,
            100.0 * *wrong as f64 / n,
            100.0 * (n - (*right + *wrong) as f64) / n
        );
        xs.push(median);
        ys.push(100.0 * *right as f64 / (*right + *wrong).max(1) as f64);
    }
    let panel = Panel {
        title: "Accuracy of the first confident decision against its time".into(),
        x_label: "median time after onset of the decision (ms)".into(),
        y_label: "decisions that were right (%)".into(),
        series: vec![Series {
            name: "cvae through the intent stage (thresholds 0.5 … 0.99)".into(),
            x: xs,
            y: ys,
            band: None,
            color: 0,
            dashed: false,
        }],
    };
    line_panels(&out.join("decision"), "When may the robot act?", &[panel], 1)?;
    Ok(md)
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
    let (mut cvae, cfg, seqs, _) = cvae_and_split(models, data, split)?;
    let refs: Vec<&NormSequence> = seqs.iter().collect();
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut baselines: Vec<(String, Box<dyn Predictor>)> = vec![
        ("constant_velocity".into(), Box::new(Extrapolation::constant_velocity(p, f, 20))),
        ("zero_velocity".into(), Box::new(Extrapolation::zero_velocity(p, f, 20))),
    ];
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let groups = by_dataset(&refs);
    let whole = groups.len() - 1;
    for (i, (dataset, group)) in groups.into_iter().enumerate() {
        let mut bar = Progress::new(&format!("sampling futures, {dataset}"));
        let (rows, shown) =
            samples::evaluate(&group, &mut cvae, &mut baselines, samples, stride, |d, t| bar.update(d, t));
        bar.finish();
        let stem = if i == whole { "samples".to_string() } else { format!("samples-{dataset}") };
        samples::write_csv(&rows, &out.join(format!("{stem}.csv")))?;
        if i == whole {
            if let Some(s) = &shown {
                samples::plot(s, &out.join("samples"), cfg.rate_hz)?;
            }
        }
        println!(
            "{dataset}: {} windows (split `{split}`), {samples} samples each; world frame, all joints:",
            rows[0].windows
        );
        println!("{:>22} {:>9} {:>9} {:>9}", "method", "ADE (m)", "FDE (m)", "APD (m)");
        for r in &rows {
            println!("{:>22} {:9.4} {:9.4} {:9.4}", r.method, r.ade_m, r.fde_m, r.apd_m);
        }
    }
    println!("wrote {}/samples[-<dataset>].csv, samples.png, samples.svg", out.display());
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
    let (mut cvae, cfg, seqs, _) = cvae_and_split(models, data, split)?;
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
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let groups = by_dataset(&refs);
    let whole = groups.len() - 1;
    for (i, (dataset, group)) in groups.into_iter().enumerate() {
        let mut bar = Progress::new(&format!("voxelising futures, {dataset}"));
        let rows = occupancy::evaluate(&group, &mut cvae, &mut cv, &o, |d, t| bar.update(d, t));
        bar.finish();
        let stem = if i == whole { "occupancy".to_string() } else { format!("occupancy-{dataset}") };
        occupancy::write_csv(&rows, &out.join(format!("{stem}.csv")))?;
        if i == whole {
            occupancy::plot(&rows, &out.join("occupancy"))?;
        }
        println!(
            "{dataset}: {} windows (split `{split}`), voxels of {resolution_m} m, body capsules of {} m:",
            rows[0].windows, o.body_radius_m
        );
        println!("{:>26} {:>9} {:>14} {:>14}", "method", "recall", "volume (m³)", "true (m³)");
        for r in &rows {
            println!("{:>26} {:>8.2}% {:>14.3} {:>14.3}", r.method, r.recall * 100.0, r.volume_m3, r.true_volume_m3);
        }
    }
    println!("wrote {}/occupancy[-<dataset>].csv, occupancy.png, occupancy.svg", out.display());
    Ok(())
}
