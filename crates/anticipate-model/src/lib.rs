//! Motion predictors behind one trait, working on normalised windows (root translation in
//! metres, unit-limb joints): the paper's temporal CVAE, its constant-velocity baseline and a
//! zero-velocity baseline.

pub mod baselines;
pub mod cvae;
pub mod forecast;
pub mod rng;

pub use baselines::{ConstantVelocity, Extrapolation, ZeroVelocity};
pub use forecast::{NormForecast, NormSamples, PastWindow, WorldForecast};

/// One body's request in a batch: its window and the seed its sampled futures are drawn from.
#[derive(Debug, Clone, Copy)]
pub struct Job<'a> {
    pub past: PastWindow<'a>,
    pub seed: u64,
}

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
    /// Forecasts of several bodies (everything a tick brought), each as `reseed(job.seed)`
    /// then `predict` would give it, bit for bit. Predictors that can serve them in one
    /// batched pass (the CVAE: every layer once over all bodies' rows) override this.
    fn predict_batch(&mut self, jobs: &[Job], samples: usize) -> Vec<NormForecast> {
        jobs.iter()
            .map(|j| {
                self.reseed(j.seed);
                self.predict(&j.past, samples)
            })
            .collect()
    }
}
