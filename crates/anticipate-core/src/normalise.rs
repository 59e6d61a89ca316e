//! Root-frame translation and unit-limb normalisation (paper Sec. IV-A), and its exact inverse.
//!
//! Joints 1–8 are expressed relative to the root (translation only, the axes stay those of the
//! input frame) and every bone is rescaled to length one, walking the tree from the root. The
//! inverse rebuilds the skeleton from a root position, the unit-limb pose and the person's own
//! bone lengths.

use crate::skeleton::{Joint, Skeleton, JOINT_COUNT};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Shorter bones than this are treated as degenerate (a joint collapsed onto its parent).
pub const MIN_BONE_M: f64 = 1e-4;

/// Length in metres of the bone ending at each joint (index = child joint; index 0, the root,
/// has no bone and holds 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoneLengths(pub [f64; JOINT_COUNT]);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NormaliseError {
    #[error("bone {parent}→{child} has length {length_m:.6} m (below {MIN_BONE_M} m): joints collapsed")]
    DegenerateBone { parent: &'static str, child: &'static str, length_m: f64 },
    #[error("joint {joint} is not finite")]
    NotFinite { joint: &'static str },
}

/// A skeleton frame after normalisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalised {
    /// The root joint's position in the input frame, metres.
    pub root_m: Vector3<f64>,
    /// Unit-limb joint positions relative to the root (root = 0); unitless.
    pub unit: Skeleton,
    /// This frame's own bone lengths.
    pub bones: BoneLengths,
}

pub fn bone_lengths(frame: &Skeleton) -> BoneLengths {
    let mut b = [0.0; JOINT_COUNT];
    for j in Joint::ALL {
        if let Some(p) = j.parent() {
            b[j.index()] = (frame[j.index()] - frame[p.index()]).norm();
        }
    }
    BoneLengths(b)
}

pub fn normalise(frame: &Skeleton) -> Result<Normalised, NormaliseError> {
    for j in Joint::ALL {
        let v = frame[j.index()];
        if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
            return Err(NormaliseError::NotFinite { joint: j.name() });
        }
    }
    let bones = bone_lengths(frame);
    let mut unit = [Vector3::zeros(); JOINT_COUNT];
    for j in Joint::ALL {
        let Some(p) = j.parent() else { continue };
        let len = bones.0[j.index()];
        if len < MIN_BONE_M {
            return Err(NormaliseError::DegenerateBone { parent: p.name(), child: j.name(), length_m: len });
        }
        unit[j.index()] = unit[p.index()] + (frame[j.index()] - frame[p.index()]) / len;
    }
    Ok(Normalised { root_m: frame[0], unit, bones })
}

/// Rebuilds a skeleton from a root position, a unit-limb pose and bone lengths.
///
/// Each bone's direction is taken from the unit pose and renormalised, so a predicted pose whose
/// bones drifted from unit length still maps to a skeleton with the person's own bone lengths.
/// For a pose from [`normalise`] this is its exact inverse (up to float rounding).
pub fn denormalise(root_m: &Vector3<f64>, unit: &Skeleton, bones: &BoneLengths) -> Skeleton {
    let mut out = [Vector3::zeros(); JOINT_COUNT];
    out[0] = *root_m;
    for j in Joint::ALL {
        let Some(p) = j.parent() else { continue };
        let d = unit[j.index()] - unit[p.index()];
        let n = d.norm();
        let dir = if n > 1e-12 { d / n } else { Vector3::zeros() };
        out[j.index()] = out[p.index()] + dir * bones.0[j.index()];
    }
    out
}

/// Mean bone length along the chain from the root to each joint: the first-order factor that
/// turns a variance of a unit-limb coordinate into one in metres (see `denormalise_variance`).
pub fn chain_scale_m(bones: &BoneLengths) -> [f64; JOINT_COUNT] {
    let mut sum = [0.0; JOINT_COUNT];
    let mut count = [0usize; JOINT_COUNT];
    for j in Joint::ALL {
        if let Some(p) = j.parent() {
            sum[j.index()] = sum[p.index()] + bones.0[j.index()];
            count[j.index()] = count[p.index()] + 1;
        }
    }
    std::array::from_fn(|i| if count[i] == 0 { 0.0 } else { sum[i] / count[i] as f64 })
}

/// Per-body bone lengths estimated online: the median of each bone over the last `window`
/// frames, so a single mistracked frame does not change the person's skeleton.
#[derive(Debug, Clone)]
pub struct OnlineBoneLengths {
    window: usize,
    history: std::collections::VecDeque<BoneLengths>,
}

impl OnlineBoneLengths {
    pub fn new(window: usize) -> Self {
        Self { window: window.max(1), history: Default::default() }
    }

    pub fn update(&mut self, frame_bones: BoneLengths) -> BoneLengths {
        if self.history.len() == self.window {
            self.history.pop_front();
        }
        self.history.push_back(frame_bones);
        let mut out = [0.0; JOINT_COUNT];
        let mut column = Vec::with_capacity(self.history.len());
        for (i, o) in out.iter_mut().enumerate() {
            column.clear();
            column.extend(self.history.iter().map(|b| b.0[i]));
            column.sort_by(f64::total_cmp);
            let n = column.len();
            *o = if n % 2 == 1 { column[n / 2] } else { 0.5 * (column[n / 2 - 1] + column[n / 2]) };
        }
        BoneLengths(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn toy() -> Skeleton {
        [
            Vector3::new(0.1, 0.9, 2.0),
            Vector3::new(0.1, 1.2, 2.0),
            Vector3::new(0.1, 1.5, 2.05),
            Vector3::new(-0.1, 1.45, 2.0),
            Vector3::new(0.3, 1.45, 2.0),
            Vector3::new(-0.15, 1.2, 2.0),
            Vector3::new(0.35, 1.2, 2.0),
            Vector3::new(-0.15, 0.95, 1.9),
            Vector3::new(0.4, 0.95, 2.1),
        ]
    }

    #[test]
    fn unit_limbs_and_exact_inverse() {
        let f = toy();
        let n = normalise(&f).unwrap();
        for j in Joint::ALL.iter().skip(1) {
            let p = j.parent().unwrap();
            let len = (n.unit[j.index()] - n.unit[p.index()]).norm();
            assert!((len - 1.0).abs() < 1e-12);
        }
        let back = denormalise(&n.root_m, &n.unit, &n.bones);
        for i in 0..JOINT_COUNT {
            assert!((back[i] - f[i]).norm() < 1e-9);
        }
    }

    #[test]
    fn collapsed_joint_is_an_error_naming_the_bone() {
        let mut f = toy();
        f[7] = f[5];
        let e = normalise(&f).unwrap_err();
        assert!(e.to_string().contains("R_ELBOW→R_HAND"), "{e}");
    }

    #[test]
    fn online_bone_lengths_ignore_one_outlier() {
        let mut est = OnlineBoneLengths::new(5);
        let good = bone_lengths(&toy());
        for _ in 0..4 {
            est.update(good);
        }
        let mut bad = good;
        bad.0[7] = 5.0;
        let got = est.update(bad);
        assert!((got.0[7] - good.0[7]).abs() < 1e-12);
    }
}
