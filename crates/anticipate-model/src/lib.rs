//! Motion predictors behind one trait, working on normalised windows (root translation in
//! metres, unit-limb joints): the paper's temporal CVAE, its constant-velocity baseline and a
//! zero-velocity baseline.

pub mod baselines;
pub mod cvae;
pub mod forecast;
pub mod rng;

pub use baselines::{ConstantVelocity, Extrapolation, ZeroVelocity};
pub use forecast::{NormForecast, PastWindow, WorldForecast};

/// A motion predictor: `past_frames` normalised frames in, `future_frames` out, with variance.
pub trait Predictor: Send {
    /// Short id carried on forecast messages (`constant_velocity`, `cvae:<model id>`).
    fn id(&self) -> &str;
    fn past_frames(&self) -> usize;
    fn future_frames(&self) -> usize;
    /// Predicts the mean and variance and draws `samples` sampled futures.
    fn predict(&mut self, past: &PastWindow, samples: usize) -> NormForecast;
    /// Restarts the sample generator, so a forecast's samples can be made a function of its
    /// inputs alone (deterministic replay, whatever was dropped or reordered before it).
    /// Deterministic predictors ignore it.
    fn reseed(&mut self, _seed: u64) {}
}
