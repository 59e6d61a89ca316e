//! Voxels: per body, the probability that it occupies each voxel of a world-frame grid within
//! the horizon — the share of sampled futures whose bone capsules (grown by 2σ of the forecast)
//! pass through it — for motion planners.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind, VoxelConfig};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, VoxelMsg, WireMessage};
use anticipate_core::skeleton::Skeleton;
use anticipate_core::voxels::Grid;
use std::collections::BTreeMap;

pub struct VoxelStage {
    grid: Grid,
    body_radius_m: f64,
    every: usize,
    /// Forecasts seen per body, for the decimation.
    seen: BTreeMap<Source, usize>,
}

impl VoxelStage {
    pub fn new(cfg: &VoxelConfig, body_radius_m: f64) -> Self {
        Self {
            grid: Grid::new(cfg.min_world_m, cfg.max_world_m, cfg.resolution_m),
            body_radius_m,
            every: cfg.every_forecasts.max(1),
            seen: BTreeMap::new(),
        }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        Self::new(&cfg.voxels, cfg.safety.body_radius_m)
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
        let n = self.seen.entry(f.source()).or_default();
        *n += 1;
        if !(*n - 1).is_multiple_of(self.every) {
            return Ok(None);
        }
        let paths: Vec<Vec<Skeleton>> = if f.samples_m.is_empty() {
            vec![f.path_m(None)]
        } else {
            (0..f.samples_m.len()).map(|s| f.path_m(Some(s))).collect()
        };
        let sigma = f.max_sigma_m();
        let mut counts = vec![0u32; self.grid.len()];
        let mut marks = vec![false; self.grid.len()];
        for p in &paths {
            marks.iter_mut().for_each(|m| *m = false);
            for (k, body) in p.iter().enumerate() {
                self.grid.mark_body(body, self.body_radius_m + 2.0 * sigma[k], &mut marks);
            }
            for (c, m) in counts.iter_mut().zip(&marks) {
                *c += *m as u32;
            }
        }
        let n = paths.len() as f64;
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
            probability_u8: counts.iter().map(|c| ((*c as f64 / n) * 255.0).round() as u8).collect(),
        }))
    }

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.seen.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.seen.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::skeleton::JOINT_COUNT;

    #[test]
    fn a_still_body_occupies_its_own_voxels_for_sure() {
        let cfg = VoxelConfig {
            resolution_m: 0.1,
            min_world_m: [-1.0, -1.0, 0.0],
            max_world_m: [1.0, 1.0, 2.0],
            every_forecasts: 2,
        };
        let mut st = VoxelStage::new(&cfg, 0.08);
        let frames = 5;
        let body: Vec<f32> = (0..JOINT_COUNT).flat_map(|j| [0.0, 0.0, 0.5 + 0.1 * j as f32]).collect();
        let mean: Vec<f32> = (0..frames).flat_map(|_| body.clone()).collect();
        let f = ForecastMsg {
            stamp_s: 1.0,
            seq: 1,
            source_t_s: 0.0,
            sensor: "k".into(),
            body: "b".into(),
            frame: WORLD.into(),
            method: "m".into(),
            dt_s: 0.1,
            frames,
            variance_m2: vec![0.0; mean.len()],
            samples_m: vec![mean.clone(); 3],
            mean_m: mean,
        };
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
}
