//! Predict: a window of each body's last `past_frames` poses → a forecast of `future_frames`
//! (mean, variance, samples) in the world frame, by any [`Predictor`].
//!
//! The window must be a continuous run at the model rate: a gap in `seq`, or a step in the
//! source clock other than one model frame (a replay that looped, a lost track) starts it afresh,
//! so a forecast never extrapolates across a jump.

use crate::Stage;
use anticipate_core::config::{PredictConfig, PredictMethod, StageKind};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::Source;
use anticipate_core::messages::{ForecastMsg, PoseMsg};
use anticipate_core::normalise::BoneLengths;
use anticipate_core::skeleton::{skeleton_from_arrays, Skeleton, JOINT_COUNT};
use anticipate_core::window::SlidingWindow;
use anticipate_model::cvae::CvaePredictor;
use anticipate_model::{Extrapolation, PastWindow, Predictor};
use nalgebra::Vector3;
use std::collections::HashMap;

struct BodyState {
    root: SlidingWindow<Vector3<f64>>,
    unit: SlidingWindow<Skeleton>,
    last_seq: u64,
    last_source_t_s: f64,
}

pub struct PredictStage {
    predictor: Box<dyn Predictor>,
    dt_s: f64,
    samples: usize,
    bodies: HashMap<Source, BodyState>,
    /// Windows restarted because of a discontinuity.
    pub restarts: u64,
}

/// The predictor `predict.method` names; a CVAE model that is missing, truncated or does not
/// fit the configured windows is an error naming the file or key.
pub fn predictor_from_config(p: &PredictConfig) -> Result<Box<dyn Predictor>, String> {
    Ok(match p.method {
        PredictMethod::Cvae => {
            let m = CvaePredictor::load(&p.model_dir, p.seed).map_err(|e| format!("predict.model_dir: {e}"))?;
            let (mp, mf, mr) = (m.cfg.past_frames, m.cfg.future_frames, m.cfg.rate_hz);
            if mp != p.past_frames || mf != p.future_frames || (mr - p.rate_hz).abs() > 1e-9 {
                return Err(format!(
                    "key `predict`: the model in {} predicts {mf} frames from {mp} at {mr} Hz, the configuration asks {} from {} at {} Hz",
                    p.model_dir.display(), p.future_frames, p.past_frames, p.rate_hz
                ));
            }
            Box::new(m)
        }
        PredictMethod::ConstantVelocity => {
            Box::new(Extrapolation::constant_velocity(p.past_frames, p.future_frames, p.velocity_frames))
        }
        PredictMethod::ZeroVelocity => {
            Box::new(Extrapolation::zero_velocity(p.past_frames, p.future_frames, p.velocity_frames))
        }
    })
}

impl PredictStage {
    pub fn new(predictor: Box<dyn Predictor>, rate_hz: f64, samples: usize) -> Self {
        Self { predictor, dt_s: 1.0 / rate_hz, samples, bodies: HashMap::new(), restarts: 0 }
    }

    pub fn from_config(p: &PredictConfig) -> Result<Self, String> {
        Ok(Self::new(predictor_from_config(p)?, p.rate_hz, p.samples))
    }
}

fn flat(frames: &[Skeleton]) -> Vec<f32> {
    frames.iter().flat_map(|f| f.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])).collect()
}

impl Stage for PredictStage {
    type In = PoseMsg;
    type Out = ForecastMsg;
    const KIND: StageKind = StageKind::Predict;

    fn process(&mut self, m: PoseMsg) -> Result<Option<ForecastMsg>, String> {
        let past_len = self.predictor.past_frames();
        let src = Source { sensor: m.sensor.clone(), body: m.body.clone() };
        let dt = self.dt_s;
        let state = self.bodies.entry(src).or_insert_with(|| BodyState {
            root: SlidingWindow::new(past_len),
            unit: SlidingWindow::new(past_len),
            last_seq: m.seq.wrapping_sub(1),
            last_source_t_s: m.source_t_s - dt,
        });
        let continuous =
            m.seq == state.last_seq.wrapping_add(1) && ((m.source_t_s - state.last_source_t_s) - dt).abs() < 0.5 * dt;
        if !continuous && !state.root.is_empty() {
            state.root.clear();
            state.unit.clear();
            self.restarts += 1;
        }
        state.last_seq = m.seq;
        state.last_source_t_s = m.source_t_s;
        state.root.push(Vector3::from(m.root_world_m));
        state.unit.push(skeleton_from_arrays(&m.unit_joints));
        if !state.root.is_full() {
            return Ok(None);
        }
        let root: Vec<_> = state.root.iter().copied().collect();
        let unit: Vec<_> = state.unit.iter().copied().collect();
        let f = self.predictor.predict(&PastWindow { root_m: &root, unit: &unit }, self.samples);
        let w = f.to_world(&BoneLengths(m.bone_lengths_m));
        let frames = w.mean_m.len();
        let variance_m2 =
            w.var_m2.iter().flat_map(|f| f.iter().flat_map(|v| [v.x as f32, v.y as f32, v.z as f32])).collect();
        debug_assert!(w.var_m2.iter().all(|f| f.len() == JOINT_COUNT));
        Ok(Some(ForecastMsg {
            stamp_s: m.stamp_s,
            seq: m.seq,
            source_t_s: m.source_t_s,
            sensor: m.sensor,
            body: m.body,
            frame: WORLD.into(),
            method: self.predictor.id().to_string(),
            dt_s: dt,
            frames,
            mean_m: flat(&w.mean_m),
            variance_m2,
            samples_m: w.samples_m.iter().map(|s| flat(s)).collect(),
        }))
    }

    fn bodies(&self) -> Vec<String> {
        self.bodies.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }
}
