//! Forecast values in the normalised space and their mapping back into the world frame.

use anticipate_core::normalise::{chain_scale_m, denormalise, BoneLengths};
use anticipate_core::skeleton::{Skeleton, JOINT_COUNT};
use nalgebra::Vector3;

/// The observed past of one body, oldest first.
#[derive(Debug, Clone, Copy)]
pub struct PastWindow<'a> {
    /// Root joint, world frame, metres.
    pub root_m: &'a [Vector3<f64>],
    /// Unit-limb joints relative to the root, world-frame axes.
    pub unit: &'a [Skeleton],
}

impl PastWindow<'_> {
    pub fn len(&self) -> usize {
        self.root_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.root_m.is_empty()
    }
}

/// One predicted future in the normalised space.
#[derive(Debug, Clone, PartialEq)]
pub struct NormPath {
    pub root_m: Vec<Vector3<f64>>,
    pub unit: Vec<Skeleton>,
}

/// A forecast in the normalised space: mean and per-axis variance of the root (m, m²) and of
/// the unit-limb joints (unitless), plus sampled futures.
#[derive(Debug, Clone, PartialEq)]
pub struct NormForecast {
    pub mean: NormPath,
    pub root_var_m2: Vec<Vector3<f64>>,
    pub unit_var: Vec<[Vector3<f64>; JOINT_COUNT]>,
    pub samples: Vec<NormPath>,
}

/// A forecast in the world frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldForecast {
    pub mean_m: Vec<Skeleton>,
    pub var_m2: Vec<[Vector3<f64>; JOINT_COUNT]>,
    pub samples_m: Vec<Vec<Skeleton>>,
}

fn path_to_world(p: &NormPath, bones: &BoneLengths) -> Vec<Skeleton> {
    p.root_m.iter().zip(&p.unit).map(|(r, u)| denormalise(r, u, bones)).collect()
}

impl NormForecast {
    /// Maps back with the person's bone lengths. Means and samples go through the exact inverse
    /// of the normalisation; a joint's variance becomes root variance + s²·(unit variance),
    /// with s the mean bone length on its chain (first order: the unit pose scaled to metres).
    pub fn to_world(&self, bones: &BoneLengths) -> WorldForecast {
        let scale = chain_scale_m(bones);
        let var_m2 = self
            .root_var_m2
            .iter()
            .zip(&self.unit_var)
            .map(|(rv, uv)| std::array::from_fn(|j| rv + uv[j] * (scale[j] * scale[j])))
            .collect();
        WorldForecast {
            mean_m: path_to_world(&self.mean, bones),
            var_m2,
            samples_m: self.samples.iter().map(|s| path_to_world(s, bones)).collect(),
        }
    }
}
