//! The one place where windows become network inputs and targets, and predictions become
//! poses again: training, evaluation and inference all go through these functions.

use super::config::{CvaeConfig, LimbSpec, LimbTarget};
use crate::forecast::PastWindow;
use anticipate_core::skeleton::{Joint, Skeleton};
use nalgebra::{Rotation3, Vector3};

/// Rotation about z that turns the person to face +x at the window's last frame (identity when
/// `canonical_heading` is off or the shoulders are vertical).
pub fn heading(cfg: &CvaeConfig, last: &Skeleton) -> Rotation3<f64> {
    if !cfg.canonical_heading {
        return Rotation3::identity();
    }
    let right = last[Joint::RShoulder.index()] - last[Joint::LShoulder.index()];
    // Facing = up × right (z up, right-handed).
    let forward = Vector3::z().cross(&right);
    if forward.xy().norm() < 1e-6 {
        return Rotation3::identity();
    }
    let yaw = forward.y.atan2(forward.x);
    Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw)
}

fn limb_frame(limb: &LimbSpec, root_offset: &Vector3<f64>, unit: &Skeleton, rot: &Rotation3<f64>, out: &mut Vec<f32>) {
    match &limb.target {
        LimbTarget::Root => {
            let v = rot * root_offset;
            out.extend([v.x as f32, v.y as f32, v.z as f32]);
        }
        LimbTarget::Joints { joints } => {
            for j in joints {
                let v = rot * unit[j.index()];
                out.extend([v.x as f32, v.y as f32, v.z as f32]);
            }
        }
    }
}

/// The network input of one limb: the past window, root offsets relative to the last root,
/// rotated to the canonical heading; `past_frames · frame_dim` values.
pub fn encode_past(cfg: &CvaeConfig, limb: &LimbSpec, past: &PastWindow, rot: &Rotation3<f64>) -> Vec<f32> {
    let n = past.len();
    let last_root = past.root_m[n - 1];
    let mut out = Vec::with_capacity(n * limb.frame_dim());
    for i in n - cfg.past_frames..n {
        limb_frame(limb, &(past.root_m[i] - last_root), &past.unit[i], rot, &mut out);
    }
    out
}

/// [`encode_past`] of the window's last pose held for the whole past (no motion): its last
/// frame encoded once and repeated, the same values.
pub fn encode_held(cfg: &CvaeConfig, limb: &LimbSpec, past: &PastWindow, rot: &Rotation3<f64>) -> Vec<f32> {
    let mut frame = Vec::with_capacity(limb.frame_dim());
    limb_frame(limb, &Vector3::zeros(), &past.unit[past.len() - 1], rot, &mut frame);
    frame.repeat(cfg.past_frames)
}

/// The training target of one limb for the true future (same frame conventions as
/// `encode_past`; for `residual`, offsets from the last observed frame).
pub fn encode_future(
    cfg: &CvaeConfig,
    limb: &LimbSpec,
    past: &PastWindow,
    future_root_m: &[Vector3<f64>],
    future_unit: &[Skeleton],
    rot: &Rotation3<f64>,
) -> Vec<f32> {
    let last_root = past.root_m[past.len() - 1];
    let mut out = Vec::with_capacity(cfg.future_frames * limb.frame_dim());
    for k in 0..cfg.future_frames {
        limb_frame(limb, &(future_root_m[k] - last_root), &future_unit[k], rot, &mut out);
    }
    if cfg.residual {
        subtract_last(cfg, limb, past, rot, &mut out);
    }
    out
}

fn subtract_last(cfg: &CvaeConfig, limb: &LimbSpec, past: &PastWindow, rot: &Rotation3<f64>, out: &mut [f32]) {
    if let LimbTarget::Joints { .. } = limb.target {
        let mut last = Vec::new();
        limb_frame(limb, &Vector3::zeros(), &past.unit[past.len() - 1], rot, &mut last);
        for k in 0..cfg.future_frames {
            for (d, l) in last.iter().enumerate() {
                out[k * last.len() + d] -= l;
            }
        }
    }
}

/// Undoes `encode_future` on a network output: adds the last frame back for `residual`.
/// Returns absolute values in the canonical frame (`future_frames · frame_dim`).
pub fn decode_output(cfg: &CvaeConfig, limb: &LimbSpec, past: &PastWindow, rot: &Rotation3<f64>, y: &mut [f32]) {
    if cfg.residual {
        if let LimbTarget::Joints { .. } = limb.target {
            let mut last = Vec::new();
            limb_frame(limb, &Vector3::zeros(), &past.unit[past.len() - 1], rot, &mut last);
            for k in 0..cfg.future_frames {
                for (d, l) in last.iter().enumerate() {
                    y[k * last.len() + d] += l;
                }
            }
        }
    }
}
