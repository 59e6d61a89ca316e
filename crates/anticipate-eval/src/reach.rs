//! Reaching-target inference early in the movement (paper Sec. IV-C, Table I, Fig. 6).
//!
//! Every reach-and-take trajectory of a split is cut at a percentage of its length (onset to
//! end); the past window is padded with the first frame (the hand resting before onset). Each
//! method forecasts the hand's next frames; the targets' posterior (Eq. 6–7) picks the most
//! likely target, which is right when it is the trajectory's own. The CVAE uses its predicted
//! variance; the baselines (linear extrapolation of the last 20 frames, and the current
//! position) use identity covariance, as in the paper.

use crate::plot::{line_panels, Panel, PlotError, Series};
use anticipate_core::intent::{log_scores, posterior, Target};
use anticipate_core::sequence::NormSequence;
use anticipate_model::{PastWindow, Predictor};
use nalgebra::Vector3;
use std::io::Write;
use std::path::Path;

pub const PERCENTS: [f64; 5] = [20.0, 43.0, 60.0, 80.0, 100.0];

/// A trajectory to classify: the unpadded frames (model rate) and its label.
pub struct Reach<'a> {
    pub seq: &'a NormSequence,
    /// Padding at either end of `seq` (frames).
    pub pad: usize,
    pub label: String,
}

impl Reach<'_> {
    fn frames(&self) -> &[Vector3<f64>] {
        &self.seq.root_m[self.pad..self.seq.len() - self.pad]
    }
}

/// Each label's target: the mean end point of its trajectories, with the isotropic standard
/// deviation sqrt((SDx² + SDy² + SDz²) / 3) (floored at 5 mm).
pub fn targets_from(reaches: &[Reach]) -> Vec<Target> {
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
            Target { id: l, position_world_m: [mean.x, mean.y, mean.z], sigma_m: (var.sum() / 3.0).sqrt().max(0.005) }
        })
        .collect()
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReachRow {
    pub method: String,
    pub percent: f64,
    pub rate: f64,
    pub n: usize,
    /// Mean time after onset at this percentage of the trajectories, milliseconds.
    pub time_after_onset_ms: f64,
}

/// The past window at `percent` of the trajectory, padded with its first frame.
fn past_at(r: &Reach, percent: f64, past: usize) -> Vec<Vector3<f64>> {
    let f = r.frames();
    let seen = seen_frames(r, percent);
    let mut w: Vec<Vector3<f64>> = std::iter::repeat_n(f[0], past.saturating_sub(seen)).collect();
    w.extend_from_slice(&f[seen.saturating_sub(past)..seen]);
    w
}

fn seen_frames(r: &Reach, percent: f64) -> usize {
    let n = r.frames().len();
    ((percent / 100.0 * n as f64).round() as usize).clamp(1, n)
}

/// `(name, predictor, use its variance)`: identity covariance when the flag is off.
pub fn evaluate(
    reaches: &[Reach],
    targets: &[Target],
    methods: &mut [(String, Box<dyn Predictor>, bool)],
    rate_hz: f64,
    mut progress: impl FnMut(usize, usize),
) -> Vec<ReachRow> {
    let mut correct = vec![vec![0usize; PERCENTS.len()]; methods.len()];
    for (i, r) in reaches.iter().enumerate() {
        for (m, (_, pred, own_var)) in methods.iter_mut().enumerate() {
            let p = pred.past_frames();
            let zeros = vec![[Vector3::zeros(); anticipate_core::JOINT_COUNT]; p];
            for (k, &pc) in PERCENTS.iter().enumerate() {
                let root = past_at(r, pc, p);
                let f = pred.predict(&PastWindow { root_m: &root, unit: &zeros }, 0);
                let mean: Vec<[f64; 3]> = f.mean.root_m.iter().map(|v| [v.x, v.y, v.z]).collect();
                let var: Vec<[f64; 3]> = if *own_var {
                    f.root_var_m2.iter().map(|v| [v.x, v.y, v.z]).collect()
                } else {
                    vec![[1.0; 3]; mean.len()]
                };
                let post = posterior(&log_scores(&mean, &var, targets));
                let best = post.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i);
                if best.is_some_and(|b| targets[b].id == r.label) {
                    correct[m][k] += 1;
                }
            }
        }
        progress(i + 1, reaches.len());
    }
    let n = reaches.len();
    let mut rows = Vec::new();
    for (m, (name, _, _)) in methods.iter().enumerate() {
        for (k, &pc) in PERCENTS.iter().enumerate() {
            // Frame 1 is the onset: the time after it is (seen − 1) frames.
            let time_after_onset_ms =
                reaches.iter().map(|r| (seen_frames(r, pc) - 1) as f64).sum::<f64>() / n.max(1) as f64 * 1000.0
                    / rate_hz;
            rows.push(ReachRow {
                method: name.clone(),
                percent: pc,
                rate: correct[m][k] as f64 / n.max(1) as f64,
                n,
                time_after_onset_ms,
            });
        }
    }
    rows
}

pub fn write_csv(rows: &[ReachRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "method,percent,rate,n")?;
    for r in rows {
        writeln!(f, "{},{},{:.4},{}", r.method, r.percent, r.rate, r.n)?;
    }
    f.flush()
}

/// Table I's layout: one row per method, classification rate (%) per percentage.
pub fn table(rows: &[ReachRow]) -> String {
    let mut methods: Vec<&str> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let mut s = String::from("| method | 20 % | 43 % | 60 % | 80 % | 100 % |\n|---|---|---|---|---|---|\n");
    for m in methods {
        s += &format!("| {m} |");
        for pc in PERCENTS {
            let r = rows.iter().find(|r| r.method == m && r.percent == pc).map_or(f64::NAN, |r| r.rate * 100.0);
            s += &format!(" {r:.2} |");
        }
        s += "\n";
    }
    let times: Vec<String> = PERCENTS
        .iter()
        .filter_map(|pc| rows.iter().find(|r| r.percent == *pc).map(|r| format!("{:.0}", r.time_after_onset_ms)))
        .collect();
    s += &format!("\nMean time after onset at these percentages: {} ms.\n", times.join(" / "));
    s
}

/// Fig. 6: classification rate against the (mean) time after movement onset.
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
                band: None,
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
