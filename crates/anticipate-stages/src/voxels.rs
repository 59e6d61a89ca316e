//! Voxels: per body, the probability that it occupies each voxel of a world-frame grid within
//! the horizon — the share of sampled futures whose bone capsules (grown by the forecast's
//! margin, `safety.forecast_margin`) pass through it — for motion planners.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind, VoxelConfig};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, VoxelMsg, WireMessage};
use anticipate_core::safety::ForecastMargin;
use anticipate_core::voxels::Grid;
use std::collections::{BTreeMap, BTreeSet};

pub struct VoxelStage {
    grid: Grid,
    body_radius_m: f64,
    margin: ForecastMargin,
    every: usize,
    /// Forecasts seen per body, for the decimation.
    seen: BTreeMap<Source, usize>,
    /// Bodies whose due grid was superseded by a newer forecast queued with it: that one is
    /// due instead, whatever its count.
    owed: BTreeSet<Source>,
    /// Per voxel: sampled futures of this forecast through it, and the last future counted
    /// (one counts once however many of its frames and bones pass): the grid is touched only
    /// where the capsules are, never cleared or scanned whole per future.
    counts: Vec<u32>,
    stamp: Vec<u32>,
    forecasts: u32,
    /// Per (x, y) column, the run along z this future's capsules have covered so far: the
    /// capsules of a future overlap heavily (fifty frames, eight bones, radii grown by σ up to
    /// a metre), so their runs are merged and the voxels touched once, not once per capsule.
    pending: Vec<(u32, u32)>,
}

impl VoxelStage {
    pub fn new(cfg: &VoxelConfig, body_radius_m: f64, margin: ForecastMargin) -> Self {
        let grid = Grid::new(cfg.min_world_m, cfg.max_world_m, cfg.resolution_m);
        let (len, columns) = (grid.len(), grid.dims[0] * grid.dims[1]);
        Self {
            grid,
            body_radius_m,
            margin,
            every: cfg.every_forecasts.max(1),
            seen: BTreeMap::new(),
            owed: BTreeSet::new(),
            counts: vec![0; len],
            stamp: vec![0; len],
            forecasts: 0,
            pending: vec![(0, 0); columns],
        }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        Self::new(&cfg.voxels, cfg.safety.body_radius_m, cfg.safety.forecast_margin)
    }

    /// Whether `src`'s next forecast is due a grid: every `every`-th, from its first.
    fn next_is_due(&self, src: &Source) -> bool {
        self.seen.get(src).copied().unwrap_or(0).is_multiple_of(self.every)
    }

    /// Counts a forecast of `src`; whether it was due a grid.
    fn count_forecast(&mut self, src: &Source) -> bool {
        let due = self.next_is_due(src);
        *self.seen.entry(src.clone()).or_default() += 1;
        due
    }
}

impl Stage for VoxelStage {
    type In = ForecastMsg;
    type Out = VoxelMsg;
    const KIND: StageKind = StageKind::Voxels;

    fn process(&mut self, f: ForecastMsg) -> Result<Option<VoxelMsg>, String> {
        if f.frame != WORLD {
            return Err(format!("forecast in frame `{}`, the grid is in `{WORLD}`", f.frame));
        }
        let src = f.source();
        let due = self.count_forecast(&src);
        let owed = self.owed.remove(&src);
        if !due && !owed {
            return Ok(None);
        }
        let futures = f.samples_m.len().max(1);
        let radii = f.capsule_radii_m(&self.margin, self.body_radius_m);
        self.counts.fill(0);
        if self.forecasts > u32::MAX - futures as u32 - 1 {
            self.stamp.fill(0);
            self.forecasts = 0;
        }
        // Every column's pending run is empty between futures (each future ends by counting them).
        let nz = self.grid.dims[2];
        for s in 0..futures {
            let path = f.path_m(if f.samples_m.is_empty() { None } else { Some(s) });
            self.forecasts += 1;
            let (id, counts, stamp) = (self.forecasts, &mut self.counts, &mut self.stamp);
            // Read by the skip test while the marking updates it.
            let pending = std::cell::Cell::from_mut(&mut self.pending[..]).as_slice_of_cells();
            let mut count = |c: usize, (k0, k1): (u32, u32)| {
                let (v0, v1) = (c * nz + k0 as usize, c * nz + k1 as usize);
                for (n, t) in counts[v0..v1].iter_mut().zip(&mut stamp[v0..v1]) {
                    if *t != id {
                        (*t, *n) = (id, *n + 1);
                    }
                }
            };
            let run_of = |v0: usize, v1: usize| {
                let c = v0 / nz;
                (c, ((v0 - c * nz) as u32, (v1 - c * nz) as u32))
            };
            // A column whose pending run already holds a capsule's whole z-range there gains
            // nothing from it: skipped before its interval is computed.
            let covered = |v0, v1| {
                let (c, run) = run_of(v0, v1);
                let p = pending[c].get();
                p.0 <= run.0 && run.1 <= p.1
            };
            self.grid.path_spans_by_bone_unless(
                &path,
                |k, i| radii[k][i],
                covered,
                |v0, v1| {
                    let (c, run) = run_of(v0, v1);
                    let p = pending[c].get();
                    if p.0 == p.1 {
                        pending[c].set(run);
                    } else if run.0 <= p.1 && run.1 >= p.0 {
                        pending[c].set((p.0.min(run.0), p.1.max(run.1)));
                    } else {
                        count(c, p);
                        pending[c].set(run);
                    }
                },
            );
            for (c, p) in pending.iter().enumerate() {
                let p = p.get();
                if p.0 != p.1 {
                    count(c, p);
                    pending[c].set((0, 0));
                }
            }
        }
        let n = futures as u32;
        let d = self.grid.dims;
        Ok(Some(VoxelMsg {
            stamp_s: f.stamp_s,
            seq: f.seq,
            horizon_s: f.horizon_s(),
            sensor: f.sensor,
            body: f.body,
            frame: WORLD.into(),
            dims: [d[0] as u16, d[1] as u16, d[2] as u16],
            resolution_m: self.grid.resolution_m as f32,
            min_world_m: self.grid.min_world_m.map(|v| v as f32),
            // round(255·c/n) in integers.
            probability_u8: self.counts.iter().map(|c| ((c * 510 + n) / (2 * n)) as u8).collect(),
        }))
    }

    /// Of a body's forecasts queued together only the newest gets a grid, and it does when any
    /// of them was due: a grid of an older forecast is out of date before it is made, so when
    /// the stage is behind it keeps up with the people at a lower rate instead of going stale.
    fn supersede(&mut self, queued: &mut Vec<ForecastMsg>) -> u64 {
        let mut superseded = 0;
        crate::keep_newest_per_body(queued, |m| {
            let src = m.source();
            if self.count_forecast(&src) && !self.owed.insert(src) {
                // Already owed one: this due grid is not made at all.
                superseded += 1;
            }
        });
        // An owed grid whose newest forecast is due anyway collapses into it.
        for m in queued.iter() {
            let src = m.source();
            if self.next_is_due(&src) && self.owed.contains(&src) {
                superseded += 1;
            }
        }
        superseded
    }

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.seen.remove(source);
        self.owed.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.seen.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::skeleton::JOINT_COUNT;

    fn forecast(frames: usize, variance_m2: Vec<f32>, samples_m: Vec<Vec<f32>>) -> ForecastMsg {
        ForecastMsg {
            stamp_s: 1.0,
            seq: 1,
            source_t_s: 0.0,
            sensor: "k".into(),
            body: "b".into(),
            frame: WORLD.into(),
            method: "m".into(),
            dt_s: 0.1,
            frames,
            variance_m2,
            mean_m: samples_m[0].clone(),
            samples_m,
        }
    }

    /// A 2 m cube at 0.1 m, a grid per `every` forecasts.
    fn cube(every: usize) -> VoxelConfig {
        VoxelConfig {
            resolution_m: 0.1,
            min_world_m: [-1.0, -1.0, 0.0],
            max_world_m: [1.0, 1.0, 2.0],
            every_forecasts: every,
        }
    }

    /// Queued together, a body's forecasts give one grid, of the newest, when any was due; the
    /// grids not made are counted, and the decimation goes on from the count.
    #[test]
    fn a_body_behind_gets_one_grid_of_its_newest_forecast() {
        let cfg = VoxelConfig { resolution_m: 0.2, ..cube(2) };
        let body: Vec<f32> = (0..JOINT_COUNT).flat_map(|j| [0.0, 0.0, 0.5 + 0.1 * j as f32]).collect();
        let mean: Vec<f32> = (0..3).flat_map(|_| body.clone()).collect();
        let of = |name: &str, seq: u64| ForecastMsg {
            body: name.into(),
            seq,
            ..forecast(3, vec![0.0; mean.len()], vec![mean.clone(); 2])
        };
        let mut st = VoxelStage::new(&cfg, 0.08, ForecastMargin::default());
        // b's forecasts 0..4 (due: 0, 2, 4), then c's first.
        let mut queued: Vec<ForecastMsg> = (0..5).map(|k| of("b", k)).chain([of("c", 0)]).collect();
        assert_eq!(st.supersede(&mut queued), 2, "three due grids of b, one made");
        assert_eq!(queued.iter().map(|m| (m.body.as_str(), m.seq)).collect::<Vec<_>>(), [("b", 4), ("c", 0)]);
        let made: Vec<u64> = queued.into_iter().filter_map(|m| st.process(m).unwrap()).map(|v| v.seq).collect();
        assert_eq!(made, [4, 0]);
        assert!(st.process(of("b", 5)).unwrap().is_none(), "b's count goes on: 5 is not due");
        assert!(st.process(of("b", 6)).unwrap().is_some());
        // Every 5th: an owed grid moves to the newest forecast even when its own count is not due.
        let cfg = VoxelConfig { every_forecasts: 5, ..cfg };
        let mut st = VoxelStage::new(&cfg, 0.08, ForecastMargin::default());
        let mut queued: Vec<ForecastMsg> = (0..3).map(|k| of("b", k)).collect();
        assert_eq!(st.supersede(&mut queued), 0);
        assert_eq!(queued.len(), 1);
        assert!(st.process(queued.remove(0)).unwrap().is_some(), "forecast 0's grid, made from forecast 2");
        assert!((3..5).all(|k| st.process(of("b", k)).unwrap().is_none()));
        assert!(st.process(of("b", 5)).unwrap().is_some());
    }

    #[test]
    fn a_still_body_occupies_its_own_voxels_for_sure() {
        let cfg = cube(2);
        let mut st = VoxelStage::new(&cfg, 0.08, ForecastMargin::default());
        let frames = 5;
        let body: Vec<f32> = (0..JOINT_COUNT).flat_map(|j| [0.0, 0.0, 0.5 + 0.1 * j as f32]).collect();
        let mean: Vec<f32> = (0..frames).flat_map(|_| body.clone()).collect();
        let f = forecast(frames, vec![0.0; mean.len()], vec![mean; 3]);
        let v = st.process(f.clone()).unwrap().unwrap();
        assert!(st.process(f.clone()).unwrap().is_none(), "every second forecast");
        assert!(st.process(f).unwrap().is_some());
        assert_eq!(v.dims, [20, 20, 20]);
        let at = |x: f64, y: f64, z: f64| {
            let i = ((x + 1.0) / 0.1) as usize;
            let j = ((y + 1.0) / 0.1) as usize;
            let k = (z / 0.1) as usize;
            v.probability_u8[(i * 20 + j) * 20 + k]
        };
        assert_eq!(at(0.01, 0.01, 0.9), 255, "the body's own column");
        assert_eq!(at(0.8, 0.8, 0.9), 0, "far away");
        let decoded = VoxelMsg::decode(&v.encode()).unwrap();
        assert_eq!(decoded, v);
    }

    /// The grid is, voxel by voxel, the share of futures whose capsules (each frame's bone,
    /// grown by the margin of its joints or of its frame) reach it — counted here the plain way,
    /// one future, frame and bone at a time.
    #[test]
    fn probabilities_are_the_share_of_futures_through_each_voxel() {
        use anticipate_core::safety::{MarginOf, BONES};
        let cfg = VoxelConfig {
            resolution_m: 0.05,
            min_world_m: [-1.0, -1.0, 0.0],
            max_world_m: [1.5, 1.0, 2.0],
            every_forecasts: 1,
        };
        let frames = 20;
        let path = |s: usize| -> Vec<f32> {
            (0..frames)
                .flat_map(|k| {
                    (0..JOINT_COUNT).flat_map(move |j| {
                        let (t, j, s) = (k as f32 / frames as f32, j as f32, s as f32);
                        [0.03 * j + 0.4 * t * s, 0.05 * (j + s).sin() - 0.2 * t, 0.3 + 0.14 * j + 0.1 * t * s]
                    })
                })
                .collect()
        };
        let samples: Vec<Vec<f32>> = (0..6).map(path).collect();
        // Joints' σ differ (the later ones three times the first), so a bone's margin is not its frame's.
        let variance: Vec<f32> = (0..frames)
            .flat_map(|k| (0..JOINT_COUNT).flat_map(move |j| [(0.01 * k as f32 * (1.0 + j as f32 / 4.0)).powi(2); 3]))
            .collect();
        let f = forecast(frames, variance, samples);
        let grid = Grid::new(cfg.min_world_m, cfg.max_world_m, cfg.resolution_m);
        let mut grids = Vec::new();
        for of in [MarginOf::Bone, MarginOf::Frame] {
            let margin = ForecastMargin { sigmas: 1.5, of };
            let mut st = VoxelStage::new(&cfg, 0.08, margin);
            let v = st.process(f.clone()).unwrap().unwrap();
            let radii = f.capsule_radii_m(&margin, 0.08);
            let mut counts = vec![0u32; grid.len()];
            for s in 0..f.samples_m.len() {
                let mut marks = vec![false; grid.len()];
                for (k, body) in f.path_m(Some(s)).iter().enumerate() {
                    for (i, (a, b)) in BONES.iter().enumerate() {
                        grid.capsule_voxels(&body[a.index()], &body[b.index()], radii[k][i], |v| marks[v] = true);
                    }
                }
                for (c, m) in counts.iter_mut().zip(&marks) {
                    *c += *m as u32;
                }
            }
            let want: Vec<u8> = counts.iter().map(|c| ((*c as f64 / 6.0) * 255.0).round() as u8).collect();
            assert_eq!(v.probability_u8, want, "{of:?}");
            assert!(want.contains(&255) && want.iter().any(|p| *p > 0 && *p < 255));
            // Again: nothing carries over from one grid to the next.
            assert_eq!(st.process(f.clone()).unwrap().unwrap().probability_u8, want);
            grids.push(want.iter().filter(|p| **p > 0).count());
        }
        assert!(grids[0] < grids[1], "each bone's margin marks fewer voxels than the frame's: {grids:?}");
    }
}
