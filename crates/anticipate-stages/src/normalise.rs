//! Normalise: sensor frame → world frame (`world_from_sensor`), root frame and unit limbs, with
//! each body's bone lengths estimated online and carried on the pose.

use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::frames::{Rigid, WORLD};
use anticipate_core::keys::Source;
use anticipate_core::messages::{PoseMsg, SkeletonMsg};
use anticipate_core::normalise::{normalise, OnlineBoneLengths};
use anticipate_core::skeleton::{skeleton_from_arrays, skeleton_to_arrays};
use std::collections::{BTreeMap, HashMap};

pub struct NormaliseStage {
    world_from_sensor: BTreeMap<String, Rigid>,
    bone_window: usize,
    bones: HashMap<Source, OnlineBoneLengths>,
}

impl NormaliseStage {
    pub fn new(world_from_sensor: BTreeMap<String, Rigid>, bone_window: usize) -> Self {
        Self { world_from_sensor, bone_window, bones: HashMap::new() }
    }

    pub fn from_config(cfg: &PipelineConfig) -> Self {
        let map = cfg.sensors.iter().map(|(k, s)| (k.clone(), s.world_from_sensor.to_rigid())).collect();
        Self::new(map, cfg.normalise.bone_length_frames)
    }
}

impl Stage for NormaliseStage {
    type In = SkeletonMsg;
    type Out = PoseMsg;
    const KIND: StageKind = StageKind::Normalise;

    fn process(&mut self, m: SkeletonMsg) -> Result<Option<PoseMsg>, String> {
        let world_from_sensor = self
            .world_from_sensor
            .get(&m.sensor)
            .ok_or_else(|| format!("no world_from_sensor for sensor `{}` (add [sensors.{}])", m.sensor, m.sensor))?;
        let sensor_joints = skeleton_from_arrays(&m.joints_m);
        let world = world_from_sensor.apply_skeleton(&sensor_joints);
        let n = normalise(&world).map_err(|e| format!("body {}: {e}", m.body))?;
        let src = Source { sensor: m.sensor.clone(), body: m.body.clone() };
        let window = self.bone_window;
        let bones = self.bones.entry(src).or_insert_with(|| OnlineBoneLengths::new(window)).update(n.bones);
        Ok(Some(PoseMsg {
            stamp_s: m.stamp_s,
            seq: m.seq,
            source_t_s: m.source_t_s,
            sensor: m.sensor,
            body: m.body,
            frame: WORLD.into(),
            root_world_m: [n.root_m.x, n.root_m.y, n.root_m.z],
            unit_joints: skeleton_to_arrays(&n.unit),
            bone_lengths_m: bones.0,
            confidence: m.confidence,
        }))
    }

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.bones.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.bones.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }
}
