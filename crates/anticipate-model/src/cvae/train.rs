//! Training with burn: windows from normalised sequences, standardised; Adam on the negative
//! ELBO (decoder NLL + both KL terms) with sampled latents; early stopping on the validation
//! log-likelihood of the mean prediction; deterministic for a seed (single-threaded flex).

use super::config::{CvaeConfig, LimbSpec, LimbTarget};
use super::features::{encode_future, encode_past, heading};
use super::file::LimbFigures;
use super::lean::Standardiser;
use super::net::{LimbNet, Noise};
use crate::forecast::PastWindow;
use crate::rng::Rng;
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::arms_among;
use anticipate_core::window::window_starts;
use burn::module::Module;
use burn::optim::{AdamConfig, AdamWConfig, GradientsParams};
use burn::prelude::*;
use std::time::Instant;

/// Input/target pairs of one limb, row-major.
#[derive(Debug, Clone, Default)]
pub struct Windows {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub n: usize,
    pub in_dim: usize,
    pub out_dim: usize,
    /// Per window, the index of its dataset folder (in order of appearance).
    pub group: Vec<u32>,
    pub groups: Vec<String>,
}

/// Whether a limb may learn from (or be fit or scored on) frames `range` of a sequence: not
/// when the file keeps it out (`exclude_limbs`), nor when one of its arms is a tracker's stand-in
/// there — a stand-in arm held still would teach stillness.
pub fn limb_may_train(limb: &LimbSpec, s: &NormSequence, range: std::ops::Range<usize>) -> bool {
    let arms = match &limb.target {
        LimbTarget::Joints { joints } => arms_among(joints),
        LimbTarget::Root => vec![],
    };
    !s.exclude_limbs.contains(&limb.name) && !arms.iter().any(|&a| s.arm_standin_in(a, range.clone()))
}

/// Every window (sliding by `stride` frames) of the sequences this limb may train on.
pub fn limb_windows(cfg: &CvaeConfig, limb: &LimbSpec, seqs: &[&NormSequence], stride: usize) -> Windows {
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut w = Windows { in_dim: p * limb.frame_dim(), out_dim: f * limb.frame_dim(), ..Default::default() };
    for s in seqs {
        for t in window_starts(s.len(), p, f).step_by(stride.max(1)) {
            if !limb_may_train(limb, s, t - p..t + f) {
                continue;
            }
            let past = PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
            let rot = heading(cfg, &s.unit[t - 1]);
            w.x.extend(encode_past(cfg, limb, &past, &rot));
            w.y.extend(encode_future(cfg, limb, &past, &s.root_m[t..t + f], &s.unit[t..t + f], &rot));
            w.n += 1;
            let g = match w.groups.iter().position(|d| d == s.dataset()) {
                Some(g) => g,
                None => {
                    w.groups.push(s.dataset().to_string());
                    w.groups.len() - 1
                }
            };
            w.group.push(g as u32);
        }
    }
    w
}

fn mean_std(v: &[f32], n: usize, d: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mean = vec![0.0f64; d];
    let mut sq = vec![0.0f64; d];
    for r in 0..n {
        for k in 0..d {
            let x = v[r * d + k] as f64;
            mean[k] += x;
            sq[k] += x * x;
        }
    }
    let nf = n.max(1) as f64;
    let m: Vec<f32> = mean.iter().map(|s| (s / nf) as f32).collect();
    let s = sq.iter().zip(&mean).map(|(q, s)| ((q / nf - (s / nf).powi(2)).max(0.0).sqrt().max(1e-3)) as f32).collect();
    (m, s)
}

pub fn fit_standardiser(w: &Windows) -> Standardiser {
    let (x_mean, x_std) = mean_std(&w.x, w.n, w.in_dim);
    let (y_mean, y_std) = mean_std(&w.y, w.n, w.out_dim);
    Standardiser { x_mean, x_std, y_mean, y_std }
}

fn standardised(w: &Windows, st: &Standardiser) -> Windows {
    let mut out = w.clone();
    for r in 0..w.n {
        st.x(&mut out.x[r * w.in_dim..(r + 1) * w.in_dim]);
        let y = &mut out.y[r * w.out_dim..(r + 1) * w.out_dim];
        for ((v, m), s) in y.iter_mut().zip(&st.y_mean).zip(&st.y_std) {
            *v = (*v - m) / s;
        }
    }
    out
}

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub max_epochs: usize,
    /// Stop after this many epochs without a better validation log-likelihood.
    pub patience: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub seed: u64,
    /// How far each epoch evens out the dataset folders: it draws as many windows as there are,
    /// a folder of n windows with probability ∝ n^(1 − balance): 0 takes every window once (the
    /// largest folder makes the model), 1 makes every folder equally likely.
    pub balance: f64,
    /// Gaussian noise on the (standardised) inputs during training, in standard deviations.
    pub input_noise: f64,
    /// Decoupled weight decay (AdamW) per unit of learning rate; 0 is plain Adam.
    pub weight_decay: f64,
    /// Validate and keep a running average of the weights instead of the last step's: each
    /// step keeps this much of the average (0: off; 0.99 averages over about 100 steps).
    pub average: f64,
    /// β of the training loss (β-NLL: each dimension's term weighted by its variance to this
    /// power, out of the gradient); 0 is the plain Gaussian likelihood. Validation always
    /// scores the plain likelihood.
    pub nll_beta: f64,
    /// Dropout probability of the encoder's and decoder's hidden units during training.
    pub dropout: f64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            max_epochs: 200,
            patience: 8,
            batch: 1000,
            learning_rate: 1e-3,
            seed: 1,
            balance: 0.0,
            input_noise: 0.0,
            weight_decay: 0.0,
            average: 0.0,
            nll_beta: 0.0,
            dropout: 0.0,
        }
    }
}

/// One epoch's window order: a shuffle of all, or dataset-balanced draws with replacement.
fn epoch_order(w: &Windows, balance: f64, rng: &mut Rng, order: &mut Vec<usize>) {
    if balance <= 0.0 || w.groups.len() < 2 {
        if order.len() != w.n {
            *order = (0..w.n).collect();
        }
        rng.shuffle(order);
        return;
    }
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); w.groups.len()];
    for (i, g) in w.group.iter().enumerate() {
        members[*g as usize].push(i);
    }
    members.retain(|m| !m.is_empty());
    let p: Vec<f64> = members.iter().map(|m| (m.len() as f64).powf(1.0 - balance)).collect();
    let total: f64 = p.iter().sum();
    order.clear();
    for _ in 0..w.n {
        let mut u = rng.uniform() * total;
        let gi = p.iter().position(|pi| {
            u -= pi;
            u < 0.0
        });
        let g = &members[gi.unwrap_or(members.len() - 1)];
        order.push(g[(rng.uniform() * g.len() as f64) as usize % g.len()]);
    }
}

#[derive(Debug, Clone)]
pub struct EpochReport {
    pub limb: String,
    pub epoch: usize,
    pub train_nll: f64,
    pub train_kl1: f64,
    pub train_kl2: f64,
    pub valid_log_likelihood: f64,
    pub valid_kl1: f64,
    pub valid_kl2: f64,
    pub valid_mse: f64,
    pub seconds: f64,
    pub improved: bool,
}

pub enum Progress<'a> {
    Batch { limb: &'a str, epoch: usize, done: usize, total: usize },
    Epoch(&'a EpochReport),
}

fn batch_tensor(v: &[f32], rows: &[usize], d: usize, device: &Device) -> Tensor<2> {
    let mut buf = Vec::with_capacity(rows.len() * d);
    for &r in rows {
        buf.extend_from_slice(&v[r * d..(r + 1) * d]);
    }
    Tensor::from_data(TensorData::new(buf, [rows.len(), d]), device)
}

struct ValidFigures {
    ll: f64,
    kl1: f64,
    kl2: f64,
    mse: f64,
}

/// Means everywhere on the validation windows: log-likelihood in the targets' own units.
fn validate(net: &LimbNet, v: &Windows, st: &Standardiser, batch: usize) -> ValidFigures {
    let device = Device::flex();
    let log_std: f64 = st.y_std.iter().map(|s| (*s as f64).ln()).sum();
    let (mut nll, mut kl1, mut kl2, mut mse) = (0.0, 0.0, 0.0, 0.0);
    let rows: Vec<usize> = (0..v.n).collect();
    for chunk in rows.chunks(batch) {
        let x = batch_tensor(&v.x, chunk, v.in_dim, &device);
        let y = batch_tensor(&v.y, chunk, v.out_dim, &device);
        let out = net.forward(x, None);
        let l = out.loss(y.clone());
        let w = chunk.len() as f64;
        nll += l.nll.into_scalar::<f32>() as f64 * w;
        kl1 += l.kl1.into_scalar::<f32>() as f64 * w;
        kl2 += l.kl2.into_scalar::<f32>() as f64 * w;
        let scale = Tensor::<1>::from_data(TensorData::new(st.y_std.clone(), [v.out_dim]), &device).unsqueeze::<2>();
        let err = ((out.y_mu - y) * scale).powi_scalar(2).sum_dim(1).mean();
        mse += err.into_scalar::<f32>() as f64 * w;
    }
    let n = v.n.max(1) as f64;
    ValidFigures { ll: -(nll / n) - log_std, kl1: kl1 / n, kl2: kl2 / n, mse: mse / n }
}

/// Trains one limb; returns the network of the best validation epoch (inference device),
/// its standardiser, its figures, and every epoch's report.
pub fn train_limb(
    cfg: &CvaeConfig,
    limb: &LimbSpec,
    train: &Windows,
    valid: &Windows,
    opts: &TrainOptions,
    progress: &mut dyn FnMut(Progress),
) -> (LimbNet, Standardiser, LimbFigures, Vec<EpochReport>) {
    let st = fit_standardiser(train);
    let tr = standardised(train, &st);
    let va = standardised(valid, &st);
    let device = Device::flex().autodiff();
    let mut model = LimbNet::new(cfg, train.in_dim, train.out_dim, opts.seed, &device);
    // Plain Adam without decay keeps the shipped models reproducible bit for bit.
    let mut optim = if opts.weight_decay > 0.0 {
        AdamWConfig::new().with_weight_decay(opts.weight_decay as f32).init()
    } else {
        AdamConfig::new().init()
    };
    let mut rng = Rng::new(opts.seed);
    let mut order: Vec<usize> = Vec::new();
    let mut best: Option<(f64, usize, LimbNet, ValidFigures)> = None;
    let mut reports = Vec::new();
    let batches = tr.n.div_ceil(opts.batch.max(1));
    let mut averaged: Option<LimbNet> = None;
    let mut steps = 0usize;
    for epoch in 1..=opts.max_epochs {
        let t0 = Instant::now();
        epoch_order(&tr, opts.balance, &mut rng, &mut order);
        let (mut nll, mut kl1, mut kl2) = (0.0, 0.0, 0.0);
        for (b, rows) in order.chunks(opts.batch.max(1)).enumerate() {
            let mut x = batch_tensor(&tr.x, rows, tr.in_dim, &device);
            if opts.input_noise > 0.0 {
                let noise: Vec<f32> =
                    (0..rows.len() * tr.in_dim).map(|_| (rng.normal() * opts.input_noise) as f32).collect();
                x = x + Tensor::<2>::from_data(TensorData::new(noise, [rows.len(), tr.in_dim]), &device);
            }
            let y = batch_tensor(&tr.y, rows, tr.out_dim, &device);
            let noise = Noise::draw(rows.len(), cfg.latent, &mut rng, &device).with_dropout(
                opts.dropout,
                cfg.encoder_units,
                cfg.decoder_units,
                &mut rng,
                &device,
            );
            let l = model.forward(x, Some(noise)).loss_beta(y, opts.nll_beta as f32);
            let total = l.nll.clone() + (l.kl1.clone() + l.kl2.clone()).mul_scalar(cfg.kl_weight);
            let grads = GradientsParams::from_grads(total.backward(), &model);
            model = optim.step(opts.learning_rate, model, grads);
            if opts.average > 0.0 {
                // The first steps' weights would weigh too much in a plain running average
                // started from the initialisation: the kept share grows to `average`.
                steps += 1;
                let keep = opts.average.min((1 + steps) as f64 / (10 + steps) as f64) as f32;
                let cur = model.valid();
                averaged = Some(match averaged.take() {
                    Some(avg) => avg.averaged_towards(&cur, keep),
                    None => cur,
                });
            }
            let w = rows.len() as f64 / tr.n as f64;
            nll += l.nll.into_scalar::<f32>() as f64 * w;
            kl1 += l.kl1.into_scalar::<f32>() as f64 * w;
            kl2 += l.kl2.into_scalar::<f32>() as f64 * w;
            progress(Progress::Batch { limb: &limb.name, epoch, done: b + 1, total: batches });
        }
        let inference = averaged.clone().unwrap_or_else(|| model.valid());
        let v = validate(&inference, &va, &st, opts.batch.max(1));
        let improved = best.as_ref().is_none_or(|(ll, ..)| v.ll > *ll + 1e-3 * ll.abs().max(1.0));
        let report = EpochReport {
            limb: limb.name.clone(),
            epoch,
            train_nll: nll,
            train_kl1: kl1,
            train_kl2: kl2,
            valid_log_likelihood: v.ll,
            valid_kl1: v.kl1,
            valid_kl2: v.kl2,
            valid_mse: v.mse,
            seconds: t0.elapsed().as_secs_f64(),
            improved,
        };
        progress(Progress::Epoch(&report));
        reports.push(report);
        if improved {
            best = Some((v.ll, epoch, inference, v));
        } else if epoch - best.as_ref().map_or(0, |b| b.1) >= opts.patience {
            break;
        }
    }
    let (_, best_epoch, net, v) = best.expect("at least one epoch");
    let figures = LimbFigures {
        epochs: reports.len(),
        best_epoch,
        train_windows: train.n,
        valid_windows: valid.n,
        valid_log_likelihood: v.ll,
        valid_kl1: v.kl1,
        valid_kl2: v.kl2,
        valid_mse: v.mse,
        averaged_weights: opts.average > 0.0,
    };
    (net, st, figures, reports)
}
