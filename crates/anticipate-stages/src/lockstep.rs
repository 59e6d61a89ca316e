//! The pipeline in lockstep, with no bus: each skeleton goes through normalise, predict, intent
//! and occupancy before the next one is taken. It is how a recording is replayed as fast as
//! the CPU allows without losing a frame (a bus has no back-pressure from a slow consumer, so a
//! fast replay over it drops frames as stale), and what makes a replay bit-identical: the steps
//! are the stages' own, fed in the same order, with stamps from the source clock. The ROS 2
//! output's markers are made too, so the replay opens as a 3D scene in a viewer.

use crate::intent::IntentStage;
use crate::normalise::NormaliseStage;
use crate::occupancy::OccupancyStage;
use crate::predict::PredictStage;
use crate::ros2_out::{topic_key, Ros2Output};
use crate::Stage;
use anticipate_core::config::{PipelineConfig, StageKind};
use anticipate_core::keys::{Keys, Stream};
use anticipate_core::messages::{SkeletonMsg, WireMessage};
use std::collections::BTreeMap;

/// Zenoh carries ROS 2 payloads without an encoding of their own; the recorder keys on the topic.
const CDR: &str = "application/cdr";

/// One message as a stage would have published it.
#[derive(Debug, Clone, PartialEq)]
pub struct Published {
    pub key: String,
    pub encoding: String,
    pub payload: Vec<u8>,
    pub stamp_s: f64,
}

impl Published {
    fn of<M: WireMessage>(keys: &Keys, m: &M) -> Published {
        Self::on(keys, m, M::STREAM)
    }

    fn on<M: WireMessage>(keys: &Keys, m: &M, stream: Stream) -> Published {
        Published {
            key: keys.data(&m.source(), stream),
            encoding: M::encoding(),
            payload: m.encode(),
            stamp_s: m.stamp_s(),
        }
    }
}

pub struct Lockstep {
    keys: Keys,
    normalise: NormaliseStage,
    predict: PredictStage,
    intent: IntentStage,
    occupancy: OccupancyStage,
    /// The ROS 2 output's markers too, so the file opens as a 3D scene in Foxglove/Lichtblick.
    ros2: Ros2Output,
    ros2_keys: [String; 3],
    /// Inputs a stage refused, by stage, with the last reason: counted, never silently lost.
    pub rejected: BTreeMap<&'static str, (u64, String)>,
}

impl Lockstep {
    pub fn from_config(cfg: &PipelineConfig) -> Result<Self, String> {
        Ok(Self {
            keys: Keys::new(&cfg.site)?,
            normalise: NormaliseStage::from_config(cfg),
            predict: PredictStage::from_config(&cfg.predict)?,
            intent: IntentStage::from_config(cfg),
            occupancy: OccupancyStage::from_config(cfg),
            ros2: Ros2Output::from_config(cfg),
            ros2_keys: std::array::from_fn(|i| topic_key(&cfg.ros2, i).1),
            rejected: BTreeMap::new(),
        })
    }

    fn step<S: Stage>(rejected: &mut BTreeMap<&'static str, (u64, String)>, stage: &mut S, m: S::In) -> Option<S::Out> {
        stage.process(m).unwrap_or_else(|why| {
            let e = rejected.entry(S::KIND.as_str()).or_insert((0, String::new()));
            *e = (e.0 + 1, why);
            None
        })
    }

    /// One skeleton through every stage: what each published, in pipeline order.
    pub fn push(&mut self, skeleton: SkeletonMsg) -> Vec<Published> {
        let mut out = vec![Published::of(&self.keys, &skeleton)];
        self.ros2.observe(&skeleton);
        let r = &mut self.rejected;
        let Some(pose) = Self::step(r, &mut self.normalise, skeleton) else { return out };
        out.push(Published::of(&self.keys, &pose));
        // The mean forecast first, as the live predict sends it ahead (`predict.mean_first`).
        // One pose, so at most one mean.
        let ahead =
            self.predict.ahead_stream().and_then(|s| Some((s, self.predict.ahead(std::slice::from_ref(&pose)).pop()?)));
        let Some(forecast) = Self::step(r, &mut self.predict, pose) else { return out };
        if let Some((stream, mean)) = &ahead {
            out.push(Published::on(&self.keys, mean, *stream));
        }
        out.push(Published::of(&self.keys, &forecast));
        let stamp_s = forecast.stamp_s;
        let marker = |i: usize, payload: Vec<u8>, keys: &[String; 3]| Published {
            key: keys[i].clone(),
            encoding: CDR.into(),
            payload,
            stamp_s,
        };
        out.push(marker(0, self.ros2.skeletons(&forecast).encode(), &self.ros2_keys));
        let for_intent = match ahead {
            Some((stream, mean)) if self.intent.input_stream() == stream => mean,
            _ => forecast.clone(),
        };
        if let Some(intent) = Self::step(r, &mut self.intent, for_intent) {
            out.push(Published::of(&self.keys, &intent));
            out.push(marker(1, self.ros2.targets(&intent).encode(), &self.ros2_keys));
        }
        if let Some(occ) = Self::step(r, &mut self.occupancy, forecast) {
            out.push(Published::of(&self.keys, &occ));
            out.push(marker(2, self.ros2.zones(&occ).encode(), &self.ros2_keys));
        }
        out
    }

    /// The stages in the order [`Lockstep::push`] runs them.
    pub const STAGES: [StageKind; 4] =
        [StageKind::Normalise, StageKind::Predict, StageKind::Intent, StageKind::Occupancy];
}
