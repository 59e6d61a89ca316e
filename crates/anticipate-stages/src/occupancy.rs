//! Occupancy: per zone, the probability that any joint of the body enters within the horizon,
//! and the earliest expected entry.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind, ZoneConfig};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, OccupancyMsg, SceneRobotMsg, SceneZonesMsg, ZoneOccupancy};
use anticipate_core::safety::{min_separation_m, Capsule, ForecastMargin};
use anticipate_core::skeleton::Skeleton;
use anticipate_core::zones::{zone_entry, zone_entry_sampled, Zone};
use std::collections::BTreeSet;

pub struct OccupancyStage {
    zones: Vec<(String, Zone)>,
    entry_probability: f64,
    body_radius_m: f64,
    margin: ForecastMargin,
    robot: Vec<Capsule>,
    seen: BTreeSet<Source>,
}

impl OccupancyStage {
    pub fn new(
        zones: Vec<(String, Zone)>,
        entry_probability: f64,
        body_radius_m: f64,
        margin: ForecastMargin,
        robot: Vec<Capsule>,
    ) -> Self {
        Self { zones, entry_probability, body_radius_m, margin, robot, seen: BTreeSet::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let zones = cfg.zones.iter().map(|z: &ZoneConfig| (z.id().to_string(), z.zone())).collect();
        let sf = &cfg.safety;
        Self::new(zones, cfg.occupancy.entry_probability, sf.body_radius_m, sf.forecast_margin, sf.robot.clone())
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
        let samples: Vec<Vec<Skeleton>> = (0..f.samples_m.len()).map(|s| f.path_m(Some(s))).collect();
        let radii = if samples.is_empty() { Vec::new() } else { f.capsule_radii_m(&self.margin, self.body_radius_m) };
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
                    // Capsules grown by the configured margin: the samples' spread plus the
                    // model's own uncertainty about each.
                    zone_entry_sampled(zone, &samples, |k, i| radii[k][i])
                };
                ZoneOccupancy { id: id.clone(), probability, earliest_entry_s: first.map(|k| (k + 1.0) * f.dt_s) }
            })
            .collect();
        let mean = f.path_m(None);
        let paths: Vec<&Vec<Skeleton>> = if samples.is_empty() { vec![&mean] } else { samples.iter().collect() };
        let min_robot_distance_m = (!self.robot.is_empty())
            .then(|| min_separation_m(paths.iter().flat_map(|p| p.iter()), self.body_radius_m, &self.robot));
        Ok(Some(OccupancyMsg {
            min_robot_distance_m,
            stale_input_age_s: None,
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

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.seen.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.seen.iter().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }

    const SCENES: &'static [&'static str] = &["robot", "zones"];

    fn stale_output(&mut self, src: &Source, now_s: f64, age_s: f64) -> Option<OccupancyMsg> {
        Some(OccupancyMsg {
            stamp_s: now_s,
            seq: 0,
            sensor: src.sensor.clone(),
            body: src.body.clone(),
            frame: WORLD.into(),
            horizon_s: 0.0,
            method: "stale".into(),
            zones: self
                .zones
                .iter()
                .map(|(id, _)| ZoneOccupancy { id: id.clone(), probability: 1.0, earliest_entry_s: Some(0.0) })
                .collect(),
            min_robot_distance_m: (!self.robot.is_empty()).then_some(0.0),
            stale_input_age_s: Some(age_s),
        })
    }

    /// The robot side's capsules, or its zone set, replace the configured ones.
    fn on_scene(&mut self, name: &str, payload: &[u8]) -> Result<(), (&'static str, String)> {
        match name {
            "robot" => {
                let m = SceneRobotMsg::decode(payload).map_err(|e| (e.kind(), e.to_string()))?;
                self.robot = m.capsules;
            }
            _ => {
                let zones = SceneZonesMsg::decode_zones(payload).map_err(|e| (e.kind(), e.to_string()))?;
                self.zones = zones.iter().map(|z| (z.id().to_string(), z.zone())).collect();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::skeleton::JOINT_COUNT;

    fn forecast(x: f32) -> ForecastMsg {
        let frames = 4;
        let mean: Vec<f32> =
            (0..frames * JOINT_COUNT).flat_map(|j| [x, 0.0, 0.5 + 0.1 * (j % JOINT_COUNT) as f32]).collect();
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
            variance_m2: vec![1e-6; mean.len()],
            samples_m: vec![mean.clone(); 2],
            mean_m: mean,
        }
    }

    /// The configured margin is what reaches a zone: the right hand uncertain (σ 0.2 m), the
    /// rest not (σ 0.01 m), a body standing 0.4 m from a column and from a ball by its hips.
    #[test]
    fn the_capsules_grow_by_the_configured_margin() {
        use anticipate_core::safety::MarginOf;
        use anticipate_core::skeleton::Joint;
        let mut f = forecast(0.0);
        for (i, v) in f.variance_m2.iter_mut().enumerate() {
            *v = if (i / 3) % JOINT_COUNT == Joint::RHand.index() { 0.04 } else { 1e-4 };
        }
        let column = Zone::Cylinder { center_world_m: [0.5, 0.0], radius_m: 0.1, z_min_m: 0.0, z_max_m: 2.0 };
        let hips = Zone::Sphere { center_world_m: [0.45, 0.0, 0.55], radius_m: 0.05 };
        let entered = |sigmas: f64, of: MarginOf| {
            let zones = vec![("column".to_string(), column.clone()), ("hips".to_string(), hips.clone())];
            let mut st = OccupancyStage::new(zones, 0.5, 0.05, ForecastMargin { sigmas, of }, vec![]);
            st.process(f.clone()).unwrap().unwrap().zones.iter().map(|z| z.probability).collect::<Vec<_>>()
        };
        assert_eq!(entered(1.0, MarginOf::Bone), [0.0, 0.0], "the forearm grown to 0.25 m reaches neither");
        assert_eq!(entered(2.0, MarginOf::Bone), [1.0, 0.0], "the forearm at 0.45 m reaches the column only");
        assert_eq!(entered(2.0, MarginOf::Frame), [1.0, 1.0], "every bone at 0.45 m reaches both");
    }

    #[test]
    fn zones_from_the_scene_key_replace_the_configured_ones_and_stale_is_explicit() {
        let mut st = OccupancyStage::new(vec![], 0.5, 0.05, ForecastMargin::default(), vec![]);
        assert!(st.process(forecast(0.0)).unwrap().unwrap().zones.is_empty());
        let zones = serde_json::json!([
            {"id": "here", "shape": "sphere", "center_world_m": [0.0, 0.0, 0.8], "radius_m": 0.3},
            {"id": "there", "shape": "cylinder", "center_world_m": [3.0, 0.0], "radius_m": 0.3, "z_min_m": 0.0, "z_max_m": 2.0}
        ]);
        let msg = SceneZonesMsg { stamp_s: 0.0, frame: WORLD.into(), zones };
        st.on_scene("zones", &msg.encode()).unwrap();
        let o = st.process(forecast(0.0)).unwrap().unwrap();
        let p: Vec<(String, f64)> = o.zones.iter().map(|z| (z.id.clone(), z.probability)).collect();
        assert_eq!(p, vec![("here".to_string(), 1.0), ("there".to_string(), 0.0)]);
        let bad = SceneZonesMsg {
            stamp_s: 0.0,
            frame: WORLD.into(),
            zones: serde_json::json!([{"id": "x", "shape": "sphere", "center_world_m": [0, 0, 0], "radius_m": -1.0}]),
        };
        let e = st.on_scene("zones", &bad.encode()).unwrap_err();
        assert!(e.1.contains("zones[0]"), "{}", e.1);
        let src = Source { sensor: "k".into(), body: "b".into() };
        let s = st.stale_output(&src, 5.0, 0.3).unwrap();
        assert_eq!(s.stale_input_age_s, Some(0.3));
        assert!(s.zones.iter().all(|z| z.probability == 1.0 && z.earliest_entry_s == Some(0.0)));
    }
}
