//! Occupancy evaluation: over held-out windows, how much of the body's true future occupancy
//! (the voxels its bone capsules pass through within the horizon) each prediction covers
//! (recall), and at what predicted volume: the CVAE's sampled futures, a constant-velocity
//! sweep, and the reachability bound (the current body dilated by 1.6 m/s × horizon).

use anticipate_core::safety::{ForecastMargin, MarginOf};
use anticipate_core::sequence::NormSequence;
use anticipate_core::skeleton::Skeleton;
use anticipate_core::voxels::Grid;
use anticipate_core::window::window_starts;
use anticipate_model::{PastWindow, Predictor};
use std::io::Write;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyRow {
    pub method: String,
    /// Truly occupied voxels the prediction covers, over all windows.
    pub recall: f64,
    /// Mean predicted volume per window, m³.
    pub volume_m3: f64,
    /// Mean true volume per window, m³.
    pub true_volume_m3: f64,
    pub windows: usize,
}

pub struct Options {
    pub resolution_m: f64,
    pub body_radius_m: f64,
    pub human_speed_bound_mps: f64,
    pub samples: usize,
    pub stride: usize,
}

fn grid_around(root: &nalgebra::Vector3<f64>, reach_m: f64, res: f64) -> Grid {
    let r = reach_m + 1.0;
    Grid::new([root.x - r, root.y - r, root.z - r - 1.0], [root.x + r, root.y + r, root.z + r + 1.0], res)
}

fn mark_paths(grid: &Grid, paths: &[&[Skeleton]], radius: impl Fn(usize) -> f64) -> Vec<bool> {
    mark_paths_by_bone(grid, paths, |k, _| radius(k))
}

/// Frame k's capsule of bone i grown to `radius(k, i)`.
fn mark_paths_by_bone(grid: &Grid, paths: &[&[Skeleton]], radius: impl Fn(usize, usize) -> f64) -> Vec<bool> {
    let mut m = vec![false; grid.len()];
    for p in paths {
        grid.path_spans_by_bone(p, &radius, |v0, v1| m[v0..v1].fill(true));
    }
    m
}

/// The rows of [`evaluate`], in the order its predictions are marked.
const METHODS: [&str; 7] = [
    "cvae_samples",
    "cvae_samples_2sigma",
    "cvae_samples_1sigma_per_bone",
    "cvae_samples_1.5sigma_per_bone",
    "cvae_samples_2sigma_per_bone",
    "constant_velocity_sweep",
    "reachability_bound",
];

pub fn evaluate(
    seqs: &[&NormSequence],
    cvae: &mut dyn Predictor,
    cv: &mut dyn Predictor,
    o: &Options,
    mut progress: impl FnMut(usize, usize),
) -> Vec<OccupancyRow> {
    let (p, f) = (cvae.past_frames(), cvae.future_frames());
    let dt = 1.0 / 30.0;
    let horizon_s = f as f64 * dt;
    let windows: Vec<(usize, usize)> = seqs
        .iter()
        .enumerate()
        .flat_map(|(i, s)| window_starts(s.len(), p, f).step_by(o.stride.max(1)).map(move |t| (i, t)))
        .collect();
    let mut hit = [0usize; METHODS.len()];
    let mut vol = [0usize; METHODS.len()];
    let (mut truth_total, mut n) = (0usize, 0usize);
    let mut voxel_m3 = 0.0;
    for (w, &(i, t)) in windows.iter().enumerate() {
        let s = seqs[i];
        let past = PastWindow { root_m: &s.root_m[t - p..t], unit: &s.unit[t - p..t] };
        let reach = o.human_speed_bound_mps * horizon_s;
        let grid = grid_around(&s.root_m[t - 1], reach, o.resolution_m);
        voxel_m3 = grid.voxel_volume_m3();
        let r = o.body_radius_m;
        let truth = mark_paths(&grid, &[&s.world_m[t..t + f]], |_| r);
        let fc = cvae.predict(&past, o.samples).to_world(&s.bones[t - 1]);
        let paths = fc.sample_paths_m();
        let sample_paths: Vec<&[Skeleton]> = paths.iter().map(|v| v.as_slice()).collect();
        let cvf = cv.predict(&past, 0).to_world(&s.bones[t - 1]);
        // The model's own uncertainty as a margin: two standard deviations of its most uncertain
        // joint at each predicted frame, or k of each bone's own (the recall a smaller margin
        // keeps, and the volume it saves) — as the occupancy and voxel stages grow them.
        let by = |sigmas: f64, of: MarginOf| {
            let radii = ForecastMargin { sigmas, of }.radii_m(r, fc.var_m2.len(), |k, j| fc.var_m2[k][j].max());
            mark_paths_by_bone(&grid, &sample_paths, |k, i| radii[k][i])
        };
        let preds: [Vec<bool>; METHODS.len()] = [
            mark_paths(&grid, &sample_paths, |_| r),
            by(2.0, MarginOf::Frame),
            by(1.0, MarginOf::Bone),
            by(1.5, MarginOf::Bone),
            by(2.0, MarginOf::Bone),
            mark_paths(&grid, &[&cvf.mean_m], |_| r),
            mark_paths(&grid, &[&s.world_m[t - 1..t]], |_| r + reach),
        ];
        let truth_n = truth.iter().filter(|v| **v).count();
        truth_total += truth_n;
        for (m, pred) in preds.iter().enumerate() {
            hit[m] += truth.iter().zip(pred).filter(|(a, b)| **a && **b).count();
            vol[m] += pred.iter().filter(|v| **v).count();
        }
        n += 1;
        progress(w + 1, windows.len());
    }
    let nf = n.max(1) as f64;
    METHODS
        .iter()
        .enumerate()
        .map(|(m, name)| OccupancyRow {
            method: name.to_string(),
            recall: hit[m] as f64 / truth_total.max(1) as f64,
            volume_m3: vol[m] as f64 * voxel_m3 / nf,
            true_volume_m3: truth_total as f64 * voxel_m3 / nf,
            windows: n,
        })
        .collect()
}

pub fn write_csv(rows: &[OccupancyRow], path: &Path) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "method,recall,volume_m3,true_volume_m3,windows")?;
    for r in rows {
        writeln!(f, "{},{:.4},{:.4},{:.4},{}", r.method, r.recall, r.volume_m3, r.true_volume_m3, r.windows)?;
    }
    f.flush()
}

/// Recall against predicted volume, one point per method.
pub fn plot(rows: &[OccupancyRow], stem: &Path) -> Result<(), crate::plot::PlotError> {
    let groups: Vec<(String, Vec<(f64, f64)>)> =
        rows.iter().map(|r| (r.method.clone(), vec![(r.volume_m3, r.recall * 100.0)])).collect();
    crate::plot::scatter(
        stem,
        "Future occupancy: recall against predicted volume",
        "predicted volume per window (m³)",
        "recall of truly occupied voxels (%)",
        &groups,
    )
}
