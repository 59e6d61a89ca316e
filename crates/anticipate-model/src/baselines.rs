//! The paper's baselines (Sec. IV-A).
//!
//! Constant velocity: v = mean velocity over the last `k` frames (k = 20), f̂(t+τ) = f(t) + τ·v,
//! per coordinate of the normalised window. Its variance is a heuristic the paper does not give:
//! the spread σ_d² of the per-frame displacements over the same k frames, growing as τ² (an
//! unknown constant velocity), plus a floor. Zero velocity: f̂(t+τ) = f(t), variance growing as τ
//! (a random walk with the same step spread). Both are deterministic: every sample is the mean.

use crate::forecast::{NormForecast, NormPath, NormSamples, PastWindow};
use crate::Predictor;
use anticipate_core::skeleton::JOINT_COUNT;
use nalgebra::Vector3;

/// Variance floors: (1 cm)² for the root, 1e-4 (≈ 1 cm on a 1 m bone) for unit coordinates.
const ROOT_VAR_FLOOR_M2: f64 = 1e-4;
const UNIT_VAR_FLOOR: f64 = 1e-4;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Constant,
    Zero,
}

/// Mean displacement and displacement variance per frame of one coordinate series.
fn velocity_stats(series: impl Iterator<Item = Vector3<f64>> + Clone, k: usize) -> (Vector3<f64>, Vector3<f64>) {
    let v: Vec<Vector3<f64>> = series.collect();
    let n = v.len();
    let k = k.min(n.saturating_sub(1)).max(1);
    if n < 2 {
        return (Vector3::zeros(), Vector3::zeros());
    }
    let d: Vec<Vector3<f64>> = (n - k..n).map(|i| v[i] - v[i - 1]).collect();
    let mean = d.iter().sum::<Vector3<f64>>() / d.len() as f64;
    let var = d.iter().map(|x| (x - mean).component_mul(&(x - mean))).sum::<Vector3<f64>>() / d.len() as f64;
    (mean, var)
}

fn extrapolate(kind: Kind, past: &PastWindow, future: usize, k: usize) -> NormForecast {
    let last = past.len() - 1;
    let (root_v, root_dv) = velocity_stats(past.root_m.iter().copied(), k);
    let mut joint_v = [Vector3::zeros(); JOINT_COUNT];
    let mut joint_dv = [Vector3::zeros(); JOINT_COUNT];
    for j in 1..JOINT_COUNT {
        (joint_v[j], joint_dv[j]) = velocity_stats(past.unit.iter().map(|f| f[j]), k);
    }
    let (vel_gain, growth): (f64, fn(f64) -> f64) = match kind {
        Kind::Constant => (1.0, |tau| tau * tau),
        Kind::Zero => (0.0, |tau| tau),
    };
    let mut mean = NormPath { root_m: Vec::with_capacity(future), unit: Vec::with_capacity(future) };
    let mut root_var_m2 = Vec::with_capacity(future);
    let mut unit_var = Vec::with_capacity(future);
    for step in 1..=future {
        let tau = step as f64;
        mean.root_m.push(past.root_m[last] + root_v * (tau * vel_gain));
        let g = growth(tau);
        root_var_m2.push(root_dv * g + Vector3::repeat(ROOT_VAR_FLOOR_M2));
        let unit: [Vector3<f64>; JOINT_COUNT] = std::array::from_fn(|j| {
            if j == 0 {
                Vector3::zeros()
            } else {
                past.unit[last][j] + joint_v[j] * (tau * vel_gain)
            }
        });
        mean.unit.push(unit);
        unit_var.push(std::array::from_fn(|j| {
            if j == 0 {
                Vector3::zeros()
            } else {
                joint_dv[j] * g + Vector3::repeat(UNIT_VAR_FLOOR)
            }
        }));
    }
    NormForecast { mean, root_var_m2, unit_var, samples: NormSamples::default() }
}

/// A baseline extrapolation: constant or zero velocity, over the same window statistics.
#[derive(Debug, Clone)]
pub struct Extrapolation {
    kind: Kind,
    pub past_frames: usize,
    pub future_frames: usize,
    /// Frames over which the velocity (and the displacement spread) is taken (paper: 20).
    pub velocity_frames: usize,
}

/// The paper's linear model: constant velocity from the mean of the last `velocity_frames`.
pub type ConstantVelocity = Extrapolation;
/// The last observed frame, held.
pub type ZeroVelocity = Extrapolation;

impl Extrapolation {
    pub fn constant_velocity(past_frames: usize, future_frames: usize, velocity_frames: usize) -> Self {
        Self { kind: Kind::Constant, past_frames, future_frames, velocity_frames }
    }
    pub fn zero_velocity(past_frames: usize, future_frames: usize, velocity_frames: usize) -> Self {
        Self { kind: Kind::Zero, past_frames, future_frames, velocity_frames }
    }
}

impl Predictor for Extrapolation {
    fn id(&self) -> &str {
        match self.kind {
            Kind::Constant => "constant_velocity",
            Kind::Zero => "zero_velocity",
        }
    }
    fn past_frames(&self) -> usize {
        self.past_frames
    }
    fn future_frames(&self) -> usize {
        self.future_frames
    }
    fn predict(&mut self, past: &PastWindow, samples: usize) -> NormForecast {
        let mut f = extrapolate(self.kind, past, self.future_frames, self.velocity_frames);
        // Deterministic: every sample is the mean.
        f.samples = NormSamples::repeat(&f.mean, samples);
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::normalise::normalise;
    use anticipate_core::skeleton::Skeleton;

    fn body(x: f64) -> Skeleton {
        [
            Vector3::new(x, 0.0, 1.0),
            Vector3::new(x, 0.0, 1.3),
            Vector3::new(x, 0.0, 1.6),
            Vector3::new(x, -0.2, 1.5),
            Vector3::new(x, 0.2, 1.5),
            Vector3::new(x, -0.25, 1.2),
            Vector3::new(x, 0.25, 1.2),
            Vector3::new(x + 0.1, -0.25, 0.95),
            Vector3::new(x + 0.1, 0.25, 0.95),
        ]
    }

    #[test]
    fn constant_velocity_continues_a_walk_in_the_world_frame() {
        // Walks +x at 1 cm per frame.
        let frames: Vec<Skeleton> = (0..50).map(|i| body(0.01 * i as f64)).collect();
        let norm: Vec<_> = frames.iter().map(|f| normalise(f).unwrap()).collect();
        let root: Vec<_> = norm.iter().map(|n| n.root_m).collect();
        let unit: Vec<_> = norm.iter().map(|n| n.unit).collect();
        let past = PastWindow { root_m: &root, unit: &unit };
        let mut cv = Extrapolation::constant_velocity(50, 10, 20);
        let f = cv.predict(&past, 3).to_world(&norm[49].bones);
        assert_eq!(f.mean_m.len(), 10);
        assert_eq!(f.samples_m.len(), 3);
        for (k, fr) in f.mean_m.iter().enumerate() {
            let truth = body(0.01 * (50 + k) as f64);
            for j in 0..JOINT_COUNT {
                assert!((fr[j] - truth[j]).norm() < 1e-9, "frame {k} joint {j}");
            }
        }
        // No velocity spread: only the floor; it never shrinks with the horizon.
        assert!(f.var_m2.windows(2).all(|w| w[1][7].x >= w[0][7].x));

        let mut zv = Extrapolation::zero_velocity(50, 10, 20);
        let z = zv.predict(&past, 0).to_world(&norm[49].bones);
        assert!((z.mean_m[9][0] - frames[49][0]).norm() < 1e-12);
    }
}
