//! Motion prediction error (paper Sec. IV-B, Eq. 8, Fig. 5) of any predictors on the windows of
//! normalised sequences: per limb and horizon frame, the squared error of the unit-limb
//! prediction summed over the limb's joints and axes (`mpe`), the predicted variance summed the
//! same way (`variance`), and the mean per-joint position error in metres in the world frame
//! (`mpjpe_m`, after mapping back with the person's bone lengths at the last observed frame).

use crate::plot::{line_panels, Panel, PlotError, Series};
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::{arms_among, Joint, LEFT_ARM, RIGHT_ARM, TORSO};
use anticipate_model::{PastWindow, Predictor};
use std::io::Write;
use std::path::Path;

/// The limbs reported: the paper's three, the root translation, and all nine joints.
pub const LIMBS: [&str; 5] = ["root", "torso", "right_arm", "left_arm", "all"];

fn limb_joints(limb: &str) -> Vec<Joint> {
    match limb {
        "root" => vec![Joint::Root],
        "torso" => TORSO.to_vec(),
        "right_arm" => RIGHT_ARM.to_vec(),
        "left_arm" => LEFT_ARM.to_vec(),
        _ => Joint::ALL.to_vec(),
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct MpeRow {
    /// The dataset folder of the windows, or `pooled`.
    pub dataset: String,
    pub method: String,
    pub limb: String,
    /// 1-based predicted frame.
    pub frame: usize,
    pub horizon_ms: f64,
    pub mpe: f64,
    /// Standard deviation of the squared error over the windows (the band of Fig. 5).
    pub mpe_std: f64,
    pub variance: f64,
    pub mpjpe_m: f64,
    /// Fraction of true joint positions (world frame) inside the forecast's 1σ and 2σ
    /// ellipsoids (diagonal variance); a calibrated 3-D Gaussian gives 19.9 % and 73.9 %.
    /// NaN for a method without variance.
    pub inside_1sigma: f64,
    pub inside_2sigma: f64,
    pub windows: usize,
    /// Joint positions the inside fractions count.
    pub joints: usize,
}

/// P(χ²₃ ≤ 1) and P(χ²₃ ≤ 4): a calibrated 3-D Gaussian's mass inside 1σ and 2σ.
pub const GAUSS3_INSIDE: [f64; 2] = [0.198748, 0.738536];

#[derive(Default, Clone)]
struct Acc {
    n: usize,
    mpe: f64,
    mpe2: f64,
    var: f64,
    mpjpe: f64,
    joints: usize,
    inside: [usize; 2],
}

/// The joints of a window that count for `limb`, leaving out an arm the file's stand-in arm
/// excludes (`exclude_limbs`) or that is a tracker's stand-in anywhere in the window: a fake arm
/// held still scores zero velocity as perfect. The same holds for a drawn torso or root (a
/// file that keeps those limbs out). The root counts otherwise.
fn counted_joints(limb: &str, s: &NormSequence, window: std::ops::Range<usize>) -> Vec<Joint> {
    let excluded = |arm: usize| {
        s.exclude_limbs.iter().any(|l| l == ["right_arm", "left_arm"][arm]) || s.arm_standin_in(arm, window.clone())
    };
    let joints = limb_joints(limb);
    let out_arms: Vec<usize> = arms_among(&joints).into_iter().filter(|&a| excluded(a)).collect();
    let out_body: Vec<&str> =
        ["root", "torso"].into_iter().filter(|l| s.exclude_limbs.iter().any(|e| e == l)).collect();
    if limb != "all" && (!out_arms.is_empty() || out_body.contains(&limb)) {
        return vec![];
    }
    let drop: Vec<Joint> = out_arms
        .iter()
        .flat_map(|&a| [[Joint::RElbow, Joint::RHand], [Joint::LElbow, Joint::LHand]][a])
        .chain(out_body.iter().flat_map(|l| limb_joints(l)))
        .collect();
    joints.into_iter().filter(|j| !drop.contains(j)).collect()
}

/// Evaluates each `(name, predictor)` on every `stride`-th window of the sequences, pooled
/// (`dataset` = `pooled`) and per dataset folder (the prefix of each sequence's qualified
/// recording), so no dataset hides behind another.
pub fn evaluate(
    seqs: &[&NormSequence],
    methods: &mut [(String, Box<dyn Predictor>)],
    rate_hz: f64,
    stride: usize,
    mut progress: impl FnMut(usize, usize),
) -> Vec<MpeRow> {
    let past_len = methods.iter().map(|(_, p)| p.past_frames()).max().unwrap_or(50);
    let future = methods.iter().map(|(_, p)| p.future_frames()).min().unwrap_or(50);
    let mut datasets: Vec<String> = vec!["pooled".into()];
    for s in seqs {
        let d = s.dataset().to_string();
        if !datasets.contains(&d) {
            datasets.push(d);
        }
    }
    // acc[dataset][method][limb][frame]
    let mut acc = vec![vec![vec![vec![Acc::default(); future]; LIMBS.len()]; methods.len()]; datasets.len()];
    // Every frame with a full past is a forecast the live pipeline makes; each horizon is scored
    // where the recording still has the truth (short recordings count at the horizons they reach).
    let windows: Vec<(usize, usize)> = seqs
        .iter()
        .enumerate()
        .flat_map(|(i, s)| (past_len..s.len()).step_by(stride.max(1)).map(move |t| (i, t)))
        .collect();
    for (w, &(i, t)) in windows.iter().enumerate() {
        let s = seqs[i];
        let di = datasets.iter().position(|d| d == s.dataset()).expect("listed");
        let horizon = future.min(s.len() - t);
        let counted: Vec<Vec<Joint>> =
            LIMBS.iter().map(|limb| counted_joints(limb, s, t - past_len..t + horizon)).collect();
        for (m, (_, pred)) in methods.iter_mut().enumerate() {
            let p = pred.past_frames();
            let past = PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
            let f = pred.predict(&past, 0);
            let world = f.to_world(&s.bones[t - 1]);
            for (li, limb) in LIMBS.iter().enumerate() {
                let joints = &counted[li];
                if joints.is_empty() {
                    continue;
                }
                // k indexes the forecast, the truth at t + k and the accumulators alike.
                #[allow(clippy::needless_range_loop)]
                for k in 0..horizon {
                    let (mut e, mut v, mut d) = (0.0, 0.0, 0.0);
                    let mut inside = [0usize; 2];
                    for j in joints {
                        let ji = j.index();
                        if *limb == "root" {
                            e += (f.mean.root_m[k] - s.root_m[t + k]).norm_squared();
                            v += f.root_var_m2[k].sum();
                        } else {
                            e += (f.mean.unit[k][ji] - s.unit[t + k][ji]).norm_squared();
                            v += f.unit_var[k][ji].sum();
                        }
                        let err = world.mean_m[k][ji] - s.world_m[t + k][ji];
                        d += err.norm();
                        let var = world.var_m2[k][ji];
                        let d2: f64 = (0..3).map(|a| err[a] * err[a] / var[a].max(1e-12)).sum();
                        inside[0] += usize::from(d2 <= 1.0);
                        inside[1] += usize::from(d2 <= 4.0);
                    }
                    for dd in [0, di] {
                        let a = &mut acc[dd][m][li][k];
                        a.n += 1;
                        a.mpe += e;
                        a.mpe2 += e * e;
                        a.var += v;
                        a.mpjpe += d / joints.len() as f64;
                        a.joints += joints.len();
                        a.inside[0] += inside[0];
                        a.inside[1] += inside[1];
                    }
                }
            }
        }
        progress(w + 1, windows.len());
    }
    let mut rows = Vec::new();
    for (di, dataset) in datasets.iter().enumerate() {
        for (m, (name, _)) in methods.iter().enumerate() {
            for (li, limb) in LIMBS.iter().enumerate() {
                for (k, a) in acc[di][m][li].iter().enumerate() {
                    let nf = a.n.max(1) as f64;
                    let mean = a.mpe / nf;
                    let has_var = a.var > 0.0;
                    let frac = |c: usize| if has_var { c as f64 / a.joints.max(1) as f64 } else { f64::NAN };
                    rows.push(MpeRow {
                        dataset: dataset.clone(),
                        method: name.clone(),
                        limb: limb.to_string(),
                        frame: k + 1,
                        horizon_ms: (k + 1) as f64 * 1000.0 / rate_hz,
                        mpe: if a.n == 0 { f64::NAN } else { mean },
                        mpe_std: (a.mpe2 / nf - mean * mean).max(0.0).sqrt(),
                        variance: a.var / nf,
                        mpjpe_m: if a.n == 0 { f64::NAN } else { a.mpjpe / nf },
                        inside_1sigma: frac(a.inside[0]),
                        inside_2sigma: frac(a.inside[1]),
                        windows: a.n,
                        joints: a.joints,
                    });
                }
            }
        }
    }
    rows
}

/// Rows of disjoint sets of windows evaluated apart (the folds of a cross-fit), as if evaluated
/// together: every mean weighted by its windows, the spread by its second moment, the inside
/// fractions by their joints. Rows match by (dataset, method, limb, frame); a row only one part
/// has keeps its values.
pub fn merge(parts: &[Vec<MpeRow>]) -> Vec<MpeRow> {
    let key = |r: &MpeRow| (r.dataset.clone(), r.method.clone(), r.limb.clone(), r.frame);
    let mut order = Vec::new();
    let mut groups: std::collections::HashMap<_, Vec<&MpeRow>> = std::collections::HashMap::new();
    for r in parts.iter().flatten() {
        let k = key(r);
        if !groups.contains_key(&k) {
            order.push(k.clone());
        }
        groups.entry(k).or_default().push(r);
    }
    order
        .into_iter()
        .map(|k| {
            let rs = &groups[&k];
            let n: usize = rs.iter().map(|r| r.windows).sum();
            let joints: usize = rs.iter().map(|r| r.joints).sum();
            let mean_of = |f: &dyn Fn(&MpeRow) -> f64| {
                if n == 0 {
                    f64::NAN
                } else {
                    rs.iter().filter(|r| r.windows > 0).map(|r| f(r) * r.windows as f64).sum::<f64>() / n as f64
                }
            };
            let mpe = mean_of(&|r| r.mpe);
            let second = mean_of(&|r| r.mpe_std * r.mpe_std + r.mpe * r.mpe);
            let frac = |f: &dyn Fn(&MpeRow) -> f64| {
                if joints == 0 || rs.iter().any(|r| r.joints > 0 && f(r).is_nan()) {
                    f64::NAN
                } else {
                    rs.iter().filter(|r| r.joints > 0).map(|r| f(r) * r.joints as f64).sum::<f64>() / joints as f64
                }
            };
            MpeRow {
                mpe,
                mpe_std: (second - mpe * mpe).max(0.0).sqrt(),
                variance: mean_of(&|r| r.variance),
                mpjpe_m: mean_of(&|r| r.mpjpe_m),
                inside_1sigma: frac(&|r| r.inside_1sigma),
                inside_2sigma: frac(&|r| r.inside_2sigma),
                windows: n,
                joints,
                ..rs[0].clone()
            }
        })
        .collect()
}

/// The rows of one dataset (or `pooled`).
pub fn of_dataset(rows: &[MpeRow], dataset: &str) -> Vec<MpeRow> {
    rows.iter().filter(|r| r.dataset == dataset).cloned().collect()
}

pub fn write_csv(rows: &[MpeRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "dataset,method,limb,frame,horizon_ms,mpe,variance,mpjpe_m,inside_1sigma,inside_2sigma,windows")?;
    for r in rows {
        writeln!(
            f,
            "{},{},{},{},{:.1},{:.6},{:.6},{:.5},{:.4},{:.4},{}",
            r.dataset,
            r.method,
            r.limb,
            r.frame,
            r.horizon_ms,
            r.mpe,
            r.variance,
            r.mpjpe_m,
            r.inside_1sigma,
            r.inside_2sigma,
            r.windows
        )?;
    }
    f.flush()
}

/// Fig. 5: error per horizon frame per limb, all methods, the first method's error band
/// (± one standard deviation over windows) and its predicted variance (dashed); and the
/// world-frame error in metres.
pub fn plot(rows: &[MpeRow], stem: &Path) -> Result<(), PlotError> {
    let rows = &of_dataset(rows, "pooled");
    let mut methods: Vec<String> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    let mut panels = Vec::new();
    for limb in ["torso", "right_arm", "left_arm", "root"] {
        let mut series = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            let rs: Vec<&MpeRow> = rows.iter().filter(|r| &r.method == m && r.limb == limb).collect();
            let x: Vec<f64> = rs.iter().map(|r| r.horizon_ms).collect();
            let y: Vec<f64> = rs.iter().map(|r| r.mpe).collect();
            let band = (mi == 0).then(|| {
                (
                    rs.iter().map(|r| (r.mpe - r.mpe_std).max(0.0)).collect(),
                    rs.iter().map(|r| r.mpe + r.mpe_std).collect(),
                )
            });
            series.push(Series { name: m.clone(), x: x.clone(), y, band, color: mi, dashed: false });
            if mi == 0 {
                let v = rs.iter().map(|r| r.variance).collect();
                series.push(Series {
                    name: format!("{m} predicted variance"),
                    x,
                    y: v,
                    band: None,
                    color: mi,
                    dashed: true,
                });
            }
        }
        let unit = if limb == "root" { "m²" } else { "unit limbs²" };
        panels.push(Panel {
            title: format!("MPE {limb}"),
            x_label: "horizon (ms)".into(),
            y_label: format!("squared error ({unit})"),
            series,
        });
    }
    panels.push(Panel {
        title: "MPJPE, all joints, world frame".into(),
        x_label: "horizon (ms)".into(),
        y_label: "m".into(),
        series: mpjpe_series(rows, "pooled", &methods),
    });
    line_panels(stem, "Motion prediction error (validation windows)", &panels, 3)
}

/// Each method's world-frame error of all joints against the horizon, on one dataset.
fn mpjpe_series(rows: &[MpeRow], dataset: &str, methods: &[String]) -> Vec<Series> {
    methods
        .iter()
        .enumerate()
        .map(|(mi, m)| {
            let rs: Vec<&MpeRow> =
                rows.iter().filter(|r| r.dataset == dataset && &r.method == m && r.limb == "all").collect();
            Series {
                name: m.clone(),
                x: rs.iter().map(|r| r.horizon_ms).collect(),
                y: rs.iter().map(|r| r.mpjpe_m).collect(),
                band: None,
                color: mi,
                dashed: false,
            }
        })
        .collect()
}

/// One panel per dataset (and pooled): world-frame error of all joints against the horizon, every
/// method — the figure that shows where a model beats holding still and where it does not.
pub fn plot_datasets(rows: &[MpeRow], stem: &Path) -> Result<(), PlotError> {
    let mut datasets: Vec<String> = Vec::new();
    let mut methods: Vec<String> = Vec::new();
    for r in rows {
        if !datasets.contains(&r.dataset) {
            datasets.push(r.dataset.clone());
        }
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
    }
    let panels: Vec<Panel> = datasets
        .iter()
        .map(|d| Panel {
            title: format!("{d}: MPJPE, all joints"),
            x_label: "horizon (ms)".into(),
            y_label: "m".into(),
            series: mpjpe_series(rows, d, &methods),
        })
        .collect();
    line_panels(stem, "Motion prediction error per dataset (held-out people)", &panels, 2)
}

/// Calibration of the forecast variance per dataset: the fraction of true joint positions inside
/// the 1σ and 2σ ellipsoids against the horizon, beside a calibrated Gaussian's 19.9 % and 73.9 %.
pub fn plot_calibration(rows: &[MpeRow], method: &str, stem: &Path) -> Result<(), PlotError> {
    let mut datasets: Vec<String> = Vec::new();
    for r in rows.iter().filter(|r| r.method == method) {
        if !datasets.contains(&r.dataset) {
            datasets.push(r.dataset.clone());
        }
    }
    let panels: Vec<Panel> = datasets
        .iter()
        .map(|d| {
            let rs: Vec<&MpeRow> =
                rows.iter().filter(|r| &r.dataset == d && r.method == method && r.limb == "all").collect();
            let x: Vec<f64> = rs.iter().map(|r| r.horizon_ms).collect();
            let flat = |v: f64| Series {
                name: format!("calibrated {:.1} %", 100.0 * v),
                x: x.clone(),
                y: vec![100.0 * v; x.len()],
                band: None,
                color: 5,
                dashed: true,
            };
            Panel {
                title: format!("{d}: inside the σ ellipsoids"),
                x_label: "horizon (ms)".into(),
                y_label: "% of true joint positions".into(),
                series: vec![
                    Series {
                        name: "inside 1σ".into(),
                        x: x.clone(),
                        y: rs.iter().map(|r| 100.0 * r.inside_1sigma).collect(),
                        band: None,
                        color: 0,
                        dashed: false,
                    },
                    Series {
                        name: "inside 2σ".into(),
                        x: x.clone(),
                        y: rs.iter().map(|r| 100.0 * r.inside_2sigma).collect(),
                        band: None,
                        color: 1,
                        dashed: false,
                    },
                    flat(GAUSS3_INSIDE[0]),
                    flat(GAUSS3_INSIDE[1]),
                ],
            }
        })
        .collect();
    line_panels(stem, &format!("Calibration of the {method} variance (held-out people)"), &panels, 2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::normalise::BoneLengths;
    use nalgebra::Vector3;

    fn seq(standin_right: bool, exclude: &[&str]) -> NormSequence {
        let n = 10;
        NormSequence {
            name: "s".into(),
            subject: "d/p".into(),
            recording: "d/r".into(),
            action: String::new(),
            root_m: vec![Vector3::zeros(); n],
            unit: vec![[Vector3::zeros(); 9]; n],
            bones: vec![BoneLengths([0.3; 9]); n],
            world_m: vec![[Vector3::zeros(); 9]; n],
            exclude_limbs: exclude.iter().map(|s| s.to_string()).collect(),
            arm_standin: (0..n).map(|i| [standin_right && i == 6, false]).collect(),
        }
    }

    #[test]
    fn a_stand_in_arm_is_not_scored() {
        let measured = seq(false, &[]);
        assert_eq!(counted_joints("right_arm", &measured, 0..10).len(), 3);
        assert_eq!(counted_joints("all", &measured, 0..10).len(), 9);
        // A stand-in frame inside the window: the right arm is not scored, nor its elbow and
        // hand in "all"; outside the window it does not matter.
        let faked = seq(true, &[]);
        assert!(counted_joints("right_arm", &faked, 0..10).is_empty());
        let all = counted_joints("all", &faked, 0..10);
        assert!(all.len() == 7 && !all.contains(&Joint::RHand) && !all.contains(&Joint::RElbow));
        assert_eq!(counted_joints("right_arm", &faked, 0..6).len(), 3);
        // A file that keeps the left arm out keeps it out of the metrics too.
        let excluded = seq(false, &["left_arm"]);
        assert!(counted_joints("left_arm", &excluded, 0..10).is_empty());
        assert_eq!(counted_joints("torso", &excluded, 0..10).len(), 4);
        // A drawn torso and root (arms-only data): only elbows and hands count.
        let arms_only = seq(false, &["root", "torso"]);
        assert!(
            counted_joints("torso", &arms_only, 0..10).is_empty()
                && counted_joints("root", &arms_only, 0..10).is_empty()
        );
        let all = counted_joints("all", &arms_only, 0..10);
        assert_eq!(all, [Joint::RElbow, Joint::LElbow, Joint::RHand, Joint::LHand]);
    }

    /// Evaluating two sets of sequences apart and merging gives what evaluating them together
    /// gives (the cross-fit's report relies on it).
    #[test]
    fn merged_parts_equal_one_evaluation() {
        use anticipate_model::baselines::Extrapolation;
        let moving = |name: &str, dataset: &str, speed: f64| {
            let mut s = seq(false, &[]);
            let n = 24;
            s.recording = format!("{dataset}/{name}");
            s.root_m = (0..n).map(|i| Vector3::new(speed * (i as f64).sin(), 0.01 * i as f64, 0.0)).collect();
            s.unit = (0..n).map(|i| [Vector3::new(0.0, (0.3 * i as f64 * speed).cos(), 0.1); 9]).collect();
            s.world_m = (0..n).map(|i| [Vector3::new(speed * i as f64, 0.0, (i as f64).cos()); 9]).collect();
            s.bones = vec![BoneLengths([0.3; 9]); n];
            s.arm_standin = vec![[false, false]; n];
            s
        };
        let seqs = [moving("a", "d1", 0.1), moving("b", "d1", 0.5), moving("c", "d2", 0.2)];
        let methods = || -> Vec<(String, Box<dyn Predictor>)> {
            vec![("cv".into(), Box::new(Extrapolation::constant_velocity(5, 4, 3)))]
        };
        let all = evaluate(&seqs.iter().collect::<Vec<_>>(), &mut methods(), 30.0, 1, |_, _| {});
        let one = evaluate(&[&seqs[0], &seqs[2]], &mut methods(), 30.0, 1, |_, _| {});
        let two = evaluate(&[&seqs[1]], &mut methods(), 30.0, 1, |_, _| {});
        let merged = merge(&[one, two]);
        assert_eq!(merged.len(), all.len());
        for r in &all {
            let m = merged
                .iter()
                .find(|m| (&m.dataset, &m.method, &m.limb, m.frame) == (&r.dataset, &r.method, &r.limb, r.frame))
                .unwrap_or_else(|| panic!("no merged row for {r:?}"));
            assert_eq!(m.windows, r.windows);
            for (a, b) in [(m.mpe, r.mpe), (m.mpe_std, r.mpe_std), (m.mpjpe_m, r.mpjpe_m), (m.variance, r.variance)] {
                assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()), "{m:?} vs {r:?}");
            }
        }
    }
}
