//! Occupancy: per zone, the probability that any joint of the body enters within the horizon,
//! and the earliest expected entry.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind, ZoneConfig};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, OccupancyMsg, SceneRobotMsg, ZoneOccupancy};
use anticipate_core::safety::{separation_m, Capsule};
use anticipate_core::skeleton::{skeleton_from_fn, Skeleton};
use anticipate_core::zones::{zone_entry, zone_entry_sampled, Zone};
use nalgebra::Vector3;
use std::collections::BTreeSet;

pub struct OccupancyStage {
    zones: Vec<(String, Zone)>,
    entry_probability: f64,
    body_radius_m: f64,
    robot: Vec<Capsule>,
    seen: BTreeSet<Source>,
}

impl OccupancyStage {
    pub fn new(zones: Vec<(String, Zone)>, entry_probability: f64, body_radius_m: f64, robot: Vec<Capsule>) -> Self {
        Self { zones, entry_probability, body_radius_m, robot, seen: BTreeSet::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let zones = cfg.zones.iter().map(|z: &ZoneConfig| (z.id().to_string(), z.zone())).collect();
        Self::new(zones, cfg.occupancy.entry_probability, cfg.safety.body_radius_m, cfg.safety.robot.clone())
    }
}

impl Stage for OccupancyStage {
    type In = ForecastMsg;
    type Out = OccupancyMsg;
    const KIND: StageKind = StageKind::Occupancy;

    fn process(&mut self, f: ForecastMsg) -> Result<Option<OccupancyMsg>, String> {
        if f.frame != WORLD {
            return Err(format!("forecast in frame `{}`, zones are in `{WORLD}`", f.frame));
        }
        self.seen.insert(Source { sensor: f.sensor.clone(), body: f.body.clone() });
        // With sampled futures: the body's bone capsules swept over every sample. Without: the
        // forecast's Gaussian per joint.
        let samples: Vec<Vec<Skeleton>> = (0..f.samples_m.len())
            .map(|s| (0..f.frames).map(|k| skeleton_from_fn(|j| Vector3::from(f.sample_at(s, k, j.index())))).collect())
            .collect();
        let sigma: Vec<f64> = (0..f.frames)
            .map(|k| {
                (0..anticipate_core::JOINT_COUNT)
                    .map(|j| f.variance_at(k, j).iter().fold(0.0f64, |m, v| m.max(*v)).sqrt())
                    .fold(0.0, f64::max)
            })
            .collect();
        let zones = self
            .zones
            .iter()
            .map(|(id, zone)| {
                let (probability, first) = if samples.is_empty() {
                    let mean = |k, j| f.mean_at(k, j);
                    let var = |k, j| f.variance_at(k, j);
                    let (p, first) = zone_entry(zone, f.frames, mean, var, self.entry_probability);
                    (p, first.map(|k| k as f64))
                } else {
                    // Capsules grown by two standard deviations of the forecast's most uncertain
                    // joint at each frame: the samples' spread plus the model's own uncertainty
                    // (99.6 % recall of the true future occupancy on validation windows).
                    let r = self.body_radius_m;
                    zone_entry_sampled(zone, &samples, |k| r + 2.0 * sigma[k])
                };
                ZoneOccupancy { id: id.clone(), probability, earliest_entry_s: first.map(|k| (k + 1.0) * f.dt_s) }
            })
            .collect();
        let mean: Vec<Skeleton> =
            (0..f.frames).map(|k| skeleton_from_fn(|j| Vector3::from(f.mean_at(k, j.index())))).collect();
        let paths: Vec<&Vec<Skeleton>> = if samples.is_empty() { vec![&mean] } else { samples.iter().collect() };
        let min_robot_distance_m = (!self.robot.is_empty()).then(|| {
            paths
                .iter()
                .flat_map(|p| p.iter())
                .map(|b| separation_m(b, self.body_radius_m, &self.robot))
                .fold(f64::INFINITY, f64::min)
        });
        Ok(Some(OccupancyMsg {
            min_robot_distance_m,
            stamp_s: f.stamp_s,
            seq: f.seq,
            horizon_s: f.horizon_s(),
            sensor: f.sensor,
            body: f.body,
            frame: WORLD.into(),
            method: f.method,
            zones,
        }))
    }

    fn bodies(&self) -> Vec<String> {
        self.seen.iter().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }

    const SCENE: Option<&'static str> = Some("robot");

    /// The robot side's capsules replace the configured ones.
    fn on_scene(&mut self, payload: &[u8]) -> Result<(), (&'static str, String)> {
        let m = SceneRobotMsg::decode(payload).map_err(|e| (e.kind(), e.to_string()))?;
        self.robot = m.capsules;
        Ok(())
    }
}
