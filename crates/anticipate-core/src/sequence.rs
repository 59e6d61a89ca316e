//! A normalised motion sequence: what training and evaluation windows are cut from.

use crate::normalise::BoneLengths;
use crate::skeleton::Skeleton;
use nalgebra::Vector3;

/// One continuous run of frames at the model rate, in a z-up world frame, normalised.
#[derive(Debug, Clone)]
pub struct NormSequence {
    /// File (or track) it came from, for reports.
    pub name: String,
    /// Index columns used for splits and labels.
    pub subject: String,
    pub recording: String,
    pub action: String,
    pub root_m: Vec<Vector3<f64>>,
    pub unit: Vec<Skeleton>,
    /// Per-frame bone lengths (the inverse of the normalisation of each frame).
    pub bones: Vec<BoneLengths>,
    /// The frames themselves, world frame, metres.
    pub world_m: Vec<Skeleton>,
    /// Limb models this sequence must not train (e.g. a stand-in arm in NiTE).
    pub exclude_limbs: Vec<String>,
}

impl NormSequence {
    pub fn len(&self) -> usize {
        self.root_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.root_m.is_empty()
    }
}
