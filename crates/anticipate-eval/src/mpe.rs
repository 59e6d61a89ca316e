//! Motion prediction error (paper Sec. IV-B, Eq. 8, Fig. 5) of any predictors on the windows of
//! normalised sequences: per limb and horizon frame, the squared error of the unit-limb
//! prediction summed over the limb's joints and axes (`mpe`), the predicted variance summed the
//! same way (`variance`), and the mean per-joint position error in metres in the world frame
//! (`mpjpe_m`, after mapping back with the person's bone lengths at the last observed frame).

use crate::plot::{line_panels, Panel, PlotError, Series};
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::{Joint, LEFT_ARM, RIGHT_ARM, TORSO};
use anticipate_core::window::window_starts;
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
    pub windows: usize,
}

#[derive(Default, Clone)]
struct Acc {
    mpe: f64,
    mpe2: f64,
    var: f64,
    mpjpe: f64,
}

/// Evaluates each `(name, predictor)` on every `stride`-th window of the sequences.
pub fn evaluate(
    seqs: &[&NormSequence],
    methods: &mut [(String, Box<dyn Predictor>)],
    rate_hz: f64,
    stride: usize,
    mut progress: impl FnMut(usize, usize),
) -> Vec<MpeRow> {
    let past_len = methods.iter().map(|(_, p)| p.past_frames()).max().unwrap_or(50);
    let future = methods.iter().map(|(_, p)| p.future_frames()).min().unwrap_or(50);
    let mut acc = vec![vec![vec![Acc::default(); future]; LIMBS.len()]; methods.len()];
    let mut n = 0usize;
    let windows: Vec<(usize, usize)> = seqs
        .iter()
        .enumerate()
        .flat_map(|(i, s)| window_starts(s.len(), past_len, future).step_by(stride.max(1)).map(move |t| (i, t)))
        .collect();
    for (w, &(i, t)) in windows.iter().enumerate() {
        let s = seqs[i];
        for (m, (_, pred)) in methods.iter_mut().enumerate() {
            let p = pred.past_frames();
            let past = PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
            let f = pred.predict(&past, 0);
            let world = f.to_world(&s.bones[t - 1]);
            for (li, limb) in LIMBS.iter().enumerate() {
                let joints = limb_joints(limb);
                for (k, a) in acc[m][li].iter_mut().enumerate() {
                    let (mut e, mut v, mut d) = (0.0, 0.0, 0.0);
                    for j in &joints {
                        let ji = j.index();
                        if *limb == "root" {
                            e += (f.mean.root_m[k] - s.root_m[t + k]).norm_squared();
                            v += f.root_var_m2[k].sum();
                        } else {
                            e += (f.mean.unit[k][ji] - s.unit[t + k][ji]).norm_squared();
                            v += f.unit_var[k][ji].sum();
                        }
                        d += (world.mean_m[k][ji] - s.world_m[t + k][ji]).norm();
                    }
                    a.mpe += e;
                    a.mpe2 += e * e;
                    a.var += v;
                    a.mpjpe += d / joints.len() as f64;
                }
            }
        }
        n += 1;
        progress(w + 1, windows.len());
    }
    let nf = n.max(1) as f64;
    let mut rows = Vec::new();
    for (m, (name, _)) in methods.iter().enumerate() {
        for (li, limb) in LIMBS.iter().enumerate() {
            for (k, a) in acc[m][li].iter().enumerate() {
                let mean = a.mpe / nf;
                rows.push(MpeRow {
                    method: name.clone(),
                    limb: limb.to_string(),
                    frame: k + 1,
                    horizon_ms: (k + 1) as f64 * 1000.0 / rate_hz,
                    mpe: mean,
                    mpe_std: (a.mpe2 / nf - mean * mean).max(0.0).sqrt(),
                    variance: a.var / nf,
                    mpjpe_m: a.mpjpe / nf,
                    windows: n,
                });
            }
        }
    }
    rows
}

pub fn write_csv(rows: &[MpeRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "method,limb,frame,horizon_ms,mpe,variance,mpjpe_m")?;
    for r in rows {
        writeln!(
            f,
            "{},{},{},{:.1},{:.6},{:.6},{:.5}",
            r.method, r.limb, r.frame, r.horizon_ms, r.mpe, r.variance, r.mpjpe_m
        )?;
    }
    f.flush()
}

/// Fig. 5: error per horizon frame per limb, all methods, the first method's error band
/// (± one standard deviation over windows) and its predicted variance (dashed); and the
/// world-frame error in metres.
pub fn plot(rows: &[MpeRow], stem: &Path) -> Result<(), PlotError> {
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
    let series = methods
        .iter()
        .enumerate()
        .map(|(mi, m)| {
            let rs: Vec<&MpeRow> = rows.iter().filter(|r| &r.method == m && r.limb == "all").collect();
            Series {
                name: m.clone(),
                x: rs.iter().map(|r| r.horizon_ms).collect(),
                y: rs.iter().map(|r| r.mpjpe_m).collect(),
                band: None,
                color: mi,
                dashed: false,
            }
        })
        .collect();
    panels.push(Panel {
        title: "MPJPE, all joints, world frame".into(),
        x_label: "horizon (ms)".into(),
        y_label: "m".into(),
        series,
    });
    line_panels(stem, "Motion prediction error (validation windows)", &panels, 3)
}
