//! The paper's temporal CVAE: one model per limb, trained with burn, run through a lean
//! matrix-vector path over the same weights at inference.

pub mod calibration;
pub mod config;
pub mod features;
pub mod file;
pub mod fused;
pub mod kernel;
pub mod lean;
pub mod net;
pub mod predictor;
pub mod train;

pub use config::{CvaeConfig, LimbSpec, LimbTarget};
pub use file::{load_model, ModelError, ModelFile};
pub use predictor::CvaePredictor;
