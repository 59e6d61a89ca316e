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

/// Values per frame of a flat normalised path: the root (m), then every joint's unit-limb
/// position (the root's own is zero).
pub const PATH_VALUES: usize = 3 * (1 + JOINT_COUNT);

/// One normalised pose as a flat frame: the root (m), then every joint's unit limb.
pub fn flat_pose(root_m: &Vector3<f64>, unit: &Skeleton) -> [f32; PATH_VALUES] {
    let mut frame = [0f32; PATH_VALUES];
    for (q, v) in std::iter::once(root_m).chain(unit.iter()).enumerate() {
        frame[3 * q..3 * q + 3].copy_from_slice(&[v.x as f32, v.y as f32, v.z as f32]);
    }
    frame
}

/// Sampled futures in the normalised space, flat f32 — what the network computes and the wire
/// carries; fifty futures as `NormPath`s of f64 vectors cost more to fill and map back than the
/// network costs to sample. Sample-major, then frame, then [`PATH_VALUES`] values.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NormSamples {
    pub frames: usize,
    pub data: Vec<f32>,
}

impl NormSamples {
    /// `count` copies of one path.
    pub fn repeat(path: &NormPath, count: usize) -> Self {
        let frames = path.root_m.len();
        if count == 0 {
            // The mean-only forecast: nothing to fill (a nested flat_map here was half of the
            // constant-velocity baseline's time).
            return Self { frames, data: Vec::new() };
        }
        let mut one = Vec::with_capacity(frames * PATH_VALUES);
        for (r, u) in path.root_m.iter().zip(&path.unit) {
            one.extend_from_slice(&flat_pose(r, u));
        }
        Self { frames, data: one.repeat(count) }
    }

    pub fn len(&self) -> usize {
        if self.frames == 0 {
            0
        } else {
            self.data.len() / (self.frames * PATH_VALUES)
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `i`'s values (`frames · PATH_VALUES`).
    pub fn sample(&self, i: usize) -> &[f32] {
        let n = self.frames * PATH_VALUES;
        &self.data[i * n..(i + 1) * n]
    }

    /// Sample `i` as a path of f64 vectors.
    pub fn path(&self, i: usize) -> NormPath {
        let s = self.sample(i);
        let v = |f: usize, q: usize| {
            let o = f * PATH_VALUES + 3 * q;
            Vector3::new(s[o] as f64, s[o + 1] as f64, s[o + 2] as f64)
        };
        NormPath {
            root_m: (0..self.frames).map(|f| v(f, 0)).collect(),
            unit: (0..self.frames).map(|f| std::array::from_fn(|j| v(f, 1 + j))).collect(),
        }
    }

    /// Every sample in the world frame with the person's bone lengths, flat (`frames ·
    /// JOINT_COUNT · 3` per sample, the wire's layout): [`denormalise`] in f32.
    pub fn to_world_m(&self, bones: &BoneLengths) -> Vec<Vec<f32>> {
        let bone_m: [f32; JOINT_COUNT] = std::array::from_fn(|j| bones.0[j] as f32);
        (0..self.len())
            .map(|i| {
                let mut out = vec![0f32; self.frames * JOINT_COUNT * 3];
                crate::cvae::kernel::denormalise(self.sample(i), &bone_m, &mut out);
                out
            })
            .collect()
    }
}

/// A forecast in the normalised space: mean and per-axis variance of the root (m, m²) and of
/// the unit-limb joints (unitless), plus sampled futures.
#[derive(Debug, Clone, PartialEq)]
pub struct NormForecast {
    pub mean: NormPath,
    pub root_var_m2: Vec<Vector3<f64>>,
    pub unit_var: Vec<[Vector3<f64>; JOINT_COUNT]>,
    pub samples: NormSamples,
}

/// A forecast in the world frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldForecast {
    pub mean_m: Vec<Skeleton>,
    pub var_m2: Vec<[Vector3<f64>; JOINT_COUNT]>,
    /// Sampled futures, flat: `frames · JOINT_COUNT · 3` values each (the wire's layout).
    pub samples_m: Vec<Vec<f32>>,
}

impl WorldForecast {
    /// Sample `i` as skeletons.
    pub fn sample_path_m(&self, i: usize) -> Vec<Skeleton> {
        self.samples_m[i]
            .chunks_exact(JOINT_COUNT * 3)
            .map(|f| std::array::from_fn(|j| Vector3::new(f[3 * j] as f64, f[3 * j + 1] as f64, f[3 * j + 2] as f64)))
            .collect()
    }

    /// Every sample as skeletons.
    pub fn sample_paths_m(&self) -> Vec<Vec<Skeleton>> {
        (0..self.samples_m.len()).map(|i| self.sample_path_m(i)).collect()
    }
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
        WorldForecast { mean_m: path_to_world(&self.mean, bones), var_m2, samples_m: self.samples.to_world_m(bones) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The flat f32 samples hold the paths they were made from, and map to the world as the f64
    /// inverse of the normalisation does (to f32 rounding).
    #[test]
    fn flat_samples_map_back_like_the_f64_path() {
        let mut rng = Rng::new(3);
        let mut v = |s: f64| Vector3::new(rng.normal() * s, rng.normal() * s, 1.0 + rng.normal() * s);
        let frames = 7;
        let path = NormPath {
            root_m: (0..frames).map(|_| v(1.0)).collect(),
            unit: (0..frames)
                .map(|_| std::array::from_fn(|j| if j == 0 { Vector3::zeros() } else { v(0.5) }))
                .collect(),
        };
        let bones = BoneLengths(std::array::from_fn(|j| 0.1 + 0.03 * j as f64));
        let samples = NormSamples::repeat(&path, 3);
        assert_eq!((samples.len(), samples.frames), (3, frames));
        let back = samples.path(2);
        for (a, b) in back
            .root_m
            .iter()
            .chain(back.unit.iter().flatten())
            .zip(path.root_m.iter().chain(path.unit.iter().flatten()))
        {
            assert!((a - b).norm() < 1e-6, "{a} vs {b}");
        }
        let want = path_to_world(&path, &bones);
        let f = NormForecast {
            mean: path.clone(),
            root_var_m2: vec![Vector3::zeros(); frames],
            unit_var: vec![[Vector3::zeros(); JOINT_COUNT]; frames],
            samples,
        };
        let w = f.to_world(&bones);
        assert_eq!(w.samples_m.len(), 3);
        for i in 0..3 {
            for (got, want) in w.sample_path_m(i).iter().zip(&want) {
                for j in 0..JOINT_COUNT {
                    assert!((got[j] - want[j]).norm() < 1e-5, "sample {i} joint {j}: {} vs {}", got[j], want[j]);
                }
            }
        }
    }
}
