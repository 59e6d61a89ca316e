//! The paper's experiments, reproducible by command: each writes a CSV table and a plot.

pub mod latent;
pub mod mpe;
pub mod occupancy;
pub mod plot;
pub mod reach;
pub mod samples;
pub mod scene;
