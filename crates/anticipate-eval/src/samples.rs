//! Many futures (paper Sec. IV-D, Fig. 7): over N sampled futures per window, best-of-N ADE and
//! FDE (metres, world frame, all joints), APD (mean pairwise distance between samples, the
//! diversity), and the same errors for the mean forecast and the baselines.

use crate::plot::{figures, Figure, PlotError};
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::Skeleton;
use anticipate_core::window::window_starts;
use anticipate_model::{PastWindow, Predictor};
use std::io::Write;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
pub struct SampleRow {
    pub method: String,
    pub ade_m: f64,
    pub fde_m: f64,
    pub apd_m: f64,
    pub samples: usize,
    pub windows: usize,
}

fn dist(a: &Skeleton, b: &Skeleton) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f64>() / a.len() as f64
}

fn ade(path: &[Skeleton], truth: &[Skeleton]) -> f64 {
    path.iter().zip(truth).map(|(a, b)| dist(a, b)).sum::<f64>() / path.len() as f64
}

fn fde(path: &[Skeleton], truth: &[Skeleton]) -> f64 {
    dist(path.last().unwrap(), truth.last().unwrap())
}

/// The window drawn in the figure: the one whose samples spread the most.
pub struct Shown {
    pub past_m: Vec<Skeleton>,
    pub samples_m: Vec<Vec<Skeleton>>,
    pub truth_m: Vec<Skeleton>,
    pub apd_m: f64,
}

pub fn evaluate(
    seqs: &[&NormSequence],
    cvae: &mut dyn Predictor,
    baselines: &mut [(String, Box<dyn Predictor>)],
    samples: usize,
    stride: usize,
    mut progress: impl FnMut(usize, usize),
) -> (Vec<SampleRow>, Option<Shown>) {
    let (p, f) = (cvae.past_frames(), cvae.future_frames());
    let windows: Vec<(usize, usize)> = seqs
        .iter()
        .enumerate()
        .flat_map(|(i, s)| window_starts(s.len(), p, f).step_by(stride.max(1)).map(move |t| (i, t)))
        .collect();
    let (mut best_ade, mut best_fde, mut apd, mut mean_ade, mut mean_fde) = (0.0, 0.0, 0.0, 0.0, 0.0);
    // The error of one sampled future alone (the mean over the samples): what best-of-N
    // improves on by having many.
    let (mut one_ade, mut one_fde) = (0.0, 0.0);
    let mut base = vec![(0.0, 0.0); baselines.len()];
    let mut shown: Option<Shown> = None;
    for (w, &(i, t)) in windows.iter().enumerate() {
        let s = seqs[i];
        let past = PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
        let truth = &s.world_m[t..t + f];
        let fc = cvae.predict(&past, samples).to_world(&s.bones[t - 1]);
        let paths = fc.sample_paths_m();
        let ades: Vec<f64> = paths.iter().map(|x| ade(x, truth)).collect();
        let fdes: Vec<f64> = paths.iter().map(|x| fde(x, truth)).collect();
        best_ade += ades.iter().copied().fold(f64::INFINITY, f64::min);
        best_fde += fdes.iter().copied().fold(f64::INFINITY, f64::min);
        let k = fc.samples_m.len().max(1) as f64;
        one_ade += ades.iter().sum::<f64>() / k;
        one_fde += fdes.iter().sum::<f64>() / k;
        let mut pair = 0.0;
        let mut pairs = 0;
        for a in 0..fc.samples_m.len() {
            for b in a + 1..fc.samples_m.len() {
                pair += ade(&paths[a], &paths[b]);
                pairs += 1;
            }
        }
        let window_apd = if pairs > 0 { pair / pairs as f64 } else { 0.0 };
        apd += window_apd;
        mean_ade += ade(&fc.mean_m, truth);
        mean_fde += fde(&fc.mean_m, truth);
        for (k, (_, b)) in baselines.iter_mut().enumerate() {
            let bf = b.predict(&past, 0).to_world(&s.bones[t - 1]);
            base[k].0 += ade(&bf.mean_m, truth);
            base[k].1 += fde(&bf.mean_m, truth);
        }
        if shown.as_ref().is_none_or(|sh| window_apd > sh.apd_m) {
            shown = Some(Shown {
                past_m: s.world_m[t - p..t].to_vec(),
                samples_m: paths.clone(),
                truth_m: truth.to_vec(),
                apd_m: window_apd,
            });
        }
        progress(w + 1, windows.len());
    }
    let n = windows.len().max(1) as f64;
    let mut rows = vec![
        SampleRow {
            method: format!("cvae_best_of_{samples}"),
            ade_m: best_ade / n,
            fde_m: best_fde / n,
            apd_m: apd / n,
            samples,
            windows: windows.len(),
        },
        SampleRow {
            method: "cvae_mean".into(),
            ade_m: mean_ade / n,
            fde_m: mean_fde / n,
            apd_m: 0.0,
            samples: 1,
            windows: windows.len(),
        },
        SampleRow {
            method: "cvae_one_sample".into(),
            ade_m: one_ade / n,
            fde_m: one_fde / n,
            apd_m: 0.0,
            samples: 1,
            windows: windows.len(),
        },
    ];
    for (k, (name, _)) in baselines.iter().enumerate() {
        rows.push(SampleRow {
            method: name.clone(),
            ade_m: base[k].0 / n,
            fde_m: base[k].1 / n,
            apd_m: 0.0,
            samples: 1,
            windows: windows.len(),
        });
    }
    (rows, shown)
}

pub fn write_csv(rows: &[SampleRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "method,ade_m,fde_m,apd_m,samples,windows")?;
    for r in rows {
        writeln!(f, "{},{:.5},{:.5},{:.5},{},{}", r.method, r.ade_m, r.fde_m, r.apd_m, r.samples, r.windows)?;
    }
    f.flush()
}

use anticipate_core::safety::BONES;

/// Side view (x horizontal, z up) of a skeleton, shifted along x by `dx` so frames in time
/// stand side by side, as in the paper's Fig. 7.
fn stick(s: &Skeleton, dx: f64) -> Vec<((f64, f64), (f64, f64))> {
    BONES.iter().map(|(a, b)| ((s[a.index()].x + dx, s[a.index()].z), (s[b.index()].x + dx, s[b.index()].z))).collect()
}

/// Fig. 7: the past 800 ms (every 8th frame, grey) and five sampled futures over the next
/// 800 ms (one colour each), plus the recorded future (black, thin).
pub fn plot(shown: &Shown, stem: &Path, rate_hz: f64) -> Result<(), PlotError> {
    let step = 8usize;
    let span = (0.8 * rate_hz).round() as usize;
    let spacing = 0.6;
    let mut figs = Vec::new();
    let past_frames: Vec<usize> = (0..=span).step_by(step).map(|k| shown.past_m.len() - 1 - (span - k)).collect();
    for (slot, &k) in past_frames.iter().enumerate() {
        figs.push(Figure { segments: stick(&shown.past_m[k], slot as f64 * spacing), color: 5, alpha: 0.8 });
    }
    let first_future_slot = past_frames.len();
    for (si, sample) in shown.samples_m.iter().take(5).enumerate() {
        for (j, k) in (step - 1..span.min(sample.len())).step_by(step).enumerate() {
            figs.push(Figure {
                segments: stick(&sample[k], (first_future_slot + j) as f64 * spacing),
                color: si,
                alpha: 0.7,
            });
        }
    }
    let legend: Vec<(String, usize)> = std::iter::once(("past".to_string(), 5))
        .chain((0..shown.samples_m.len().min(5)).map(|i| (format!("sample {}", i + 1), i)))
        .collect();
    figures(
        stem,
        &format!("Past 800 ms and five sampled futures of the next 800 ms (APD {:.3} m)", shown.apd_m),
        "x (m, frames spread out in time)",
        "z (m)",
        &figs,
        &legend,
    )
}
