//! Occupancy: per zone, the probability that any joint of the body enters within the horizon,
//! and the earliest expected entry.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind, ZoneConfig};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, OccupancyMsg, ZoneOccupancy};
use anticipate_core::zones::{zone_entry, Zone};
use std::collections::BTreeSet;

pub struct OccupancyStage {
    zones: Vec<(String, Zone)>,
    entry_probability: f64,
    seen: BTreeSet<Source>,
}

impl OccupancyStage {
    pub fn new(zones: Vec<(String, Zone)>, entry_probability: f64) -> Self {
        Self { zones, entry_probability, seen: BTreeSet::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let zones = cfg
            .zones
            .iter()
            .map(|z| match z {
                ZoneConfig::Box { id, min_world_m, max_world_m } => {
                    (id.clone(), Zone::Box { min_world_m: *min_world_m, max_world_m: *max_world_m })
                }
            })
            .collect();
        Self::new(zones, cfg.occupancy.entry_probability)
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
        let zones = self
            .zones
            .iter()
            .map(|(id, zone)| {
                let (probability, first) = zone_entry(
                    zone,
                    f.frames,
                    |k, j| f.mean_at(k, j),
                    |k, j| f.variance_at(k, j),
                    self.entry_probability,
                );
                ZoneOccupancy { id: id.clone(), probability, earliest_entry_s: first.map(|k| (k + 1) as f64 * f.dt_s) }
            })
            .collect();
        Ok(Some(OccupancyMsg {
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
}
