//! Reaching-target inference early in the movement (paper Sec. IV-C, Table I, Fig. 6), scored
//! the way a deployment needs it.
//!
//! Every reach-and-take trajectory is cut at a percentage of its length (onset to end). The CVAE
//! sees a full past window, padded with the first frame (the hand resting before onset); the
//! baselines see the observed frames only — linear extrapolation takes its velocity from them
//! (the padding's zeros would dilute it), the current position holds the last of them. Every
//! method's forecast is scored by the same [`Scoring`] (window of frames, temperature), the CVAE
//! with its predicted variance, the baselines with identity covariance, as in the paper. Rates
//! come with 95 % Wilson intervals (a few dozen reaches: one reach is several points).

use crate::plot::{line_panels, Panel, PlotError, Series};
use anticipate_core::intent::{posterior, Scoring, Target};
use anticipate_core::sequence::NormSequence;
use anticipate_model::{PastWindow, Predictor};
use nalgebra::Vector3;
use std::io::Write;
use std::path::Path;

pub const PERCENTS: [f64; 5] = [20.0, 43.0, 60.0, 80.0, 100.0];

/// Cuts for fitting the temperature: from the first frame (the hand still at rest, where a
/// robot must not be told anything for sure) to the end, densely — the live stage decides at
/// every frame, not only at Table I's cuts.
pub const FIT_PERCENTS: [f64; 12] = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 43.0, 50.0, 60.0, 80.0, 100.0];

/// A trajectory to classify: the unpadded frames (model rate) and its label.
pub struct Reach<'a> {
    pub seq: &'a NormSequence,
    /// Padding at either end of `seq` (frames).
    pub pad: usize,
    pub label: String,
}

impl Reach<'_> {
    pub fn frames(&self) -> &[Vector3<f64>] {
        &self.seq.root_m[self.pad..self.seq.len() - self.pad]
    }
}

/// Each label's target: the mean end point of its trajectories, with `sigma_m` as the stated
/// scene uncertainty, or (None) the isotropic spread of the end points (floored at 5 mm).
pub fn targets_from(reaches: &[Reach], sigma_m: Option<f64>) -> Vec<Target> {
    let mut labels: Vec<String> = reaches.iter().map(|r| r.label.clone()).collect();
    labels.sort();
    labels.dedup();
    labels
        .into_iter()
        .map(|l| {
            let ends: Vec<Vector3<f64>> =
                reaches.iter().filter(|r| r.label == l).map(|r| *r.frames().last().unwrap()).collect();
            let n = ends.len() as f64;
            let mean = ends.iter().sum::<Vector3<f64>>() / n;
            let var = ends.iter().map(|e| (e - mean).component_mul(&(e - mean))).sum::<Vector3<f64>>() / n;
            let spread = (var.sum() / 3.0).sqrt().max(0.005);
            Target { id: l, position_world_m: [mean.x, mean.y, mean.z], sigma_m: sigma_m.unwrap_or(spread) }
        })
        .collect()
}

/// A method of the comparison.
pub struct Method {
    pub name: String,
    pub predictor: Box<dyn Predictor>,
    /// Score with the forecast's own variance (else identity covariance).
    pub own_variance: bool,
    /// Give the predictor only the observed frames (else a full window padded with the first).
    pub observed_only: bool,
}

/// The hand's forecast at `seen` observed frames: mean and variance per future frame.
pub fn forecast_at(m: &mut Method, r: &Reach, seen: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let f = r.frames();
    let p = m.predictor.past_frames();
    let root: Vec<Vector3<f64>> = if m.observed_only {
        f[seen.saturating_sub(p)..seen].to_vec()
    } else {
        let mut w: Vec<Vector3<f64>> = std::iter::repeat_n(f[0], p.saturating_sub(seen)).collect();
        w.extend_from_slice(&f[seen.saturating_sub(p)..seen]);
        w
    };
    let zeros = vec![[Vector3::zeros(); anticipate_core::JOINT_COUNT]; root.len()];
    let out = m.predictor.predict(&PastWindow { root_m: &root, unit: &zeros }, 0);
    let mean: Vec<[f64; 3]> = out.mean.root_m.iter().map(|v| [v.x, v.y, v.z]).collect();
    let var = if m.own_variance {
        out.root_var_m2.iter().map(|v| [v.x, v.y, v.z]).collect()
    } else {
        vec![[1.0; 3]; mean.len()]
    };
    (mean, var)
}

pub fn seen_frames(r: &Reach, percent: f64) -> usize {
    let n = r.frames().len();
    ((percent / 100.0 * n as f64).round() as usize).clamp(1, n)
}

/// One classification: the targets' untempered log scores, the index of the true one, and the
/// temperature the decision used.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub log_scores: Vec<f64>,
    pub truth: Option<usize>,
    pub temperature: f64,
}

impl Decision {
    pub fn posterior_at(&self, temperature: f64) -> Vec<f64> {
        posterior(&self.log_scores.iter().map(|s| s / temperature).collect::<Vec<_>>())
    }
    fn top(&self, post: &[f64]) -> Option<usize> {
        post.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i)
    }
    pub fn top_p(&self) -> f64 {
        let p = self.posterior_at(self.temperature);
        self.top(&p).map_or(0.0, |b| p[b])
    }
    pub fn true_p_at(&self, temperature: f64) -> f64 {
        let p = self.posterior_at(temperature);
        self.truth.map_or(0.0, |t| p[t])
    }
    pub fn correct(&self) -> bool {
        let p = self.posterior_at(self.temperature);
        self.truth.is_some() && self.top(&p) == self.truth
    }
    /// The same decision at another temperature (the order of the targets does not change).
    pub fn at(&self, temperature: f64) -> Decision {
        Decision { temperature, ..self.clone() }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReachRow {
    pub method: String,
    pub percent: f64,
    pub rate: f64,
    /// 95 % Wilson interval of the rate.
    pub low: f64,
    pub high: f64,
    pub n: usize,
    /// Mean time after onset at this percentage of the trajectories, milliseconds.
    pub time_after_onset_ms: f64,
}

/// The 95 % Wilson score interval of `k` successes in `n`.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, nf) = (1.959964, n as f64);
    let p = k as f64 / nf;
    let d = 1.0 + z * z / nf;
    let c = (p + z * z / (2.0 * nf)) / d;
    let h = z * ((p * (1.0 - p) / nf) + z * z / (4.0 * nf * nf)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

/// Classifies every reach at each of `percents` (0 = the first frame); returns the rows and,
/// per method, the decisions (for the calibration of the posterior).
pub fn evaluate(
    reaches: &[Reach],
    targets: &[Target],
    methods: &mut [Method],
    scoring: &Scoring,
    rate_hz: f64,
    percents: &[f64],
    mut progress: impl FnMut(usize, usize),
) -> (Vec<ReachRow>, Vec<Vec<Decision>>) {
    let dt = 1.0 / rate_hz;
    let mut correct = vec![vec![0usize; percents.len()]; methods.len()];
    let mut decisions = vec![Vec::new(); methods.len()];
    for (i, r) in reaches.iter().enumerate() {
        for (m, method) in methods.iter_mut().enumerate() {
            for (k, &pc) in percents.iter().enumerate() {
                let (mean, var) = forecast_at(method, r, seen_frames(r, pc));
                let untempered = Scoring { temperature: 1.0, ..*scoring };
                let d = Decision {
                    log_scores: untempered.log_scores(&mean, &var, dt, targets),
                    truth: targets.iter().position(|t| t.id == r.label),
                    temperature: scoring.temperature,
                };
                correct[m][k] += usize::from(d.correct());
                decisions[m].push(d);
            }
        }
        progress(i + 1, reaches.len());
    }
    let n = reaches.len();
    let mut rows = Vec::new();
    for (m, method) in methods.iter().enumerate() {
        for (k, &pc) in percents.iter().enumerate() {
            // Frame 1 is the onset: the time after it is (seen − 1) frames.
            let time_after_onset_ms =
                reaches.iter().map(|r| (seen_frames(r, pc) - 1) as f64).sum::<f64>() / n.max(1) as f64 * 1000.0
                    / rate_hz;
            let (low, high) = wilson(correct[m][k], n);
            rows.push(ReachRow {
                method: method.name.clone(),
                percent: pc,
                rate: correct[m][k] as f64 / n.max(1) as f64,
                low,
                high,
                n,
                time_after_onset_ms,
            });
        }
    }
    (rows, decisions)
}

/// Reliability of the top probability: per bin of width 0.1, (mean confidence, accuracy,
/// count), and the expected calibration error (count-weighted |confidence − accuracy|).
pub fn reliability(decisions: &[Decision]) -> (Vec<(f64, f64, usize)>, f64) {
    let mut bins = vec![(0.0, 0.0, 0usize); 10];
    for d in decisions {
        let top_p = d.top_p();
        let b = ((top_p * 10.0) as usize).min(9);
        bins[b].0 += top_p;
        bins[b].1 += f64::from(u8::from(d.correct()));
        bins[b].2 += 1;
    }
    let n = decisions.len().max(1) as f64;
    let mut ece = 0.0;
    let out = bins
        .into_iter()
        .map(|(c, a, k)| {
            if k == 0 {
                return (f64::NAN, f64::NAN, 0);
            }
            let (c, a) = (c / k as f64, a / k as f64);
            ece += k as f64 / n * (c - a).abs();
            (c, a, k)
        })
        .collect();
    (out, ece)
}

/// Mean negative log-probability of the true target at each decision's temperature.
pub fn mean_nll(decisions: &[Decision]) -> f64 {
    decisions.iter().map(|d| -(d.true_p_at(d.temperature).max(1e-300)).ln()).sum::<f64>()
        / decisions.len().max(1) as f64
}

/// The temperature (log grid 1…1000) whose posterior best predicts the true targets (least
/// mean negative log-probability): fit on training reaches, it makes a probability of 0.8 mean
/// right four times in five.
pub fn fit_temperature(decisions: &[Decision]) -> f64 {
    let nll = |t: f64| mean_nll(&decisions.iter().map(|d| d.at(t)).collect::<Vec<_>>());
    (0..=60).map(|i| 10f64.powf(i as f64 / 20.0)).min_by(|a, b| nll(*a).total_cmp(&nll(*b))).unwrap_or(1.0)
}

pub fn write_csv(rows: &[ReachRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "method,percent,time_after_onset_ms,rate,wilson_low,wilson_high,n")?;
    for r in rows {
        writeln!(
            f,
            "{},{},{:.0},{:.4},{:.4},{:.4},{}",
            r.method, r.percent, r.time_after_onset_ms, r.rate, r.low, r.high, r.n
        )?;
    }
    f.flush()
}

/// Table I's layout: one row per method, classification rate (%) per percentage with its 95 %
/// Wilson interval; the mean time after onset of each column in its header.
pub fn table(rows: &[ReachRow]) -> String {
    let mut methods: Vec<&str> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let head: Vec<String> = PERCENTS
        .iter()
        .map(|pc| {
            let ms = rows.iter().find(|r| r.percent == *pc).map_or(f64::NAN, |r| r.time_after_onset_ms);
            format!("{pc:.0} % ({ms:.0} ms)")
        })
        .collect();
    let mut s = format!("| method | {} |\n|---|---|---|---|---|---|\n", head.join(" | "));
    for m in methods {
        s += &format!("| {m} |");
        for pc in PERCENTS {
            match rows.iter().find(|r| r.method == m && r.percent == pc) {
                Some(r) => s += &format!(" {:.1} [{:.0}–{:.0}] |", r.rate * 100.0, r.low * 100.0, r.high * 100.0),
                None => s += " – |",
            }
        }
        s += "\n";
    }
    let n = rows.first().map_or(0, |r| r.n);
    s += &format!("\n{n} reaches; rate % [95 % Wilson interval]; ms = mean time after movement onset.\n");
    s
}

/// Fig. 6: classification rate against the (mean) time after movement onset, with the Wilson
/// band of the first method.
pub fn plot(rows: &[ReachRow], stem: &Path) -> Result<(), PlotError> {
    let mut methods: Vec<String> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    let series = methods
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let rs: Vec<&ReachRow> = rows.iter().filter(|r| &r.method == m).collect();
            Series {
                name: m.clone(),
                x: rs.iter().map(|r| r.time_after_onset_ms).collect(),
                y: rs.iter().map(|r| r.rate * 100.0).collect(),
                band: (i == 0)
                    .then(|| (rs.iter().map(|r| r.low * 100.0).collect(), rs.iter().map(|r| r.high * 100.0).collect())),
                color: i,
                dashed: false,
            }
        })
        .collect();
    let panel = Panel {
        title: "End-point classification after movement onset".into(),
        x_label: "time after onset (ms; mean at 20/43/60/80/100 % of the trajectories)".into(),
        y_label: "classification rate (%)".into(),
        series,
    };
    line_panels(stem, "Reaching-target inference", &[panel], 1)
}

/// The reliability diagram of each method's posterior (confidence against accuracy).
pub fn plot_reliability(methods: &[(String, Vec<Decision>)], stem: &Path) -> Result<(), PlotError> {
    let mut series = vec![Series {
        name: "calibrated".into(),
        x: vec![0.0, 100.0],
        y: vec![0.0, 100.0],
        band: None,
        color: 5,
        dashed: true,
    }];
    for (i, (name, d)) in methods.iter().enumerate() {
        let (bins, ece) = reliability(d);
        let pts: Vec<(f64, f64)> = bins.iter().filter(|b| b.2 > 0).map(|b| (b.0 * 100.0, b.1 * 100.0)).collect();
        series.push(Series {
            name: format!("{name} (ECE {:.1} %)", ece * 100.0),
            x: pts.iter().map(|p| p.0).collect(),
            y: pts.iter().map(|p| p.1).collect(),
            band: None,
            color: i,
            dashed: false,
        });
    }
    let panel = Panel {
        title: "Reliability of the top target's probability (all cuts)".into(),
        x_label: "confidence (%)".into(),
        y_label: "accuracy (%)".into(),
        series,
    };
    line_panels(stem, "Calibration of the intent posterior", &[panel], 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_intervals() {
        let (lo, hi) = wilson(37, 37);
        assert!(hi == 1.0 && (lo - 0.906).abs() < 0.002, "{lo}");
        let (lo, hi) = wilson(16, 37);
        assert!((lo - 0.285).abs() < 0.005 && (hi - 0.589).abs() < 0.005, "{lo} {hi}");
        assert_eq!(wilson(0, 0), (0.0, 1.0));
    }

    #[test]
    fn reliability_of_a_calibrated_and_an_overconfident_posterior() {
        // Two targets, log scores giving 0.8 to the top one. Right four times in five: calibrated
        // at T = 1. At T = 0.25 the same decisions claim 0.9961: overconfident, and the fitted
        // temperature brings them back to about 1.
        let top = 0.8f64.ln() - 0.2f64.ln();
        let d: Vec<Decision> = (0..100)
            .map(|i| Decision {
                log_scores: vec![top, 0.0],
                truth: Some(if i % 5 != 0 { 0 } else { 1 }),
                temperature: 1.0,
            })
            .collect();
        assert!(reliability(&d).1 < 1e-9, "{}", reliability(&d).1);
        let sure: Vec<Decision> = d.iter().map(|x| x.at(0.25)).collect();
        assert!((reliability(&sure).1 - (0.8f64.powi(4) / (0.8f64.powi(4) + 0.2f64.powi(4)) - 0.8)).abs() < 1e-9);
        let t = fit_temperature(&sure);
        assert!((0.7..1.5).contains(&t), "{t}");
    }
}
