//! Model directories: `model.json` (format version, configuration, standardisers, model card)
//! and one burnpack weight file per limb. Anything missing, truncated or of other sizes than
//! the configuration says is refused with an error naming the file.

use super::config::CvaeConfig;
use super::lean::Standardiser;
use super::net::LimbNet;
use burn::module::Module;
use burn::prelude::Device;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "anticipate-cvae";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

fn invalid(path: &Path, reason: impl Into<String>) -> ModelError {
    ModelError::Invalid { path: path.to_path_buf(), reason: reason.into() }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LimbEntry {
    pub name: String,
    pub file: String,
    pub in_dim: usize,
    pub out_dim: usize,
    pub standardiser: Standardiser,
    /// The post-hoc blend with the baselines and the uncertainty scales, fit on the held-out
    /// people (see `calibration.rs`); absent in models trained without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<super::calibration::LimbCalibration>,
}

/// Validation figures of one limb at the kept epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LimbFigures {
    pub epochs: usize,
    pub best_epoch: usize,
    pub train_windows: usize,
    pub valid_windows: usize,
    /// Mean log-likelihood per window of the validation targets (means everywhere), nats.
    pub valid_log_likelihood: f64,
    pub valid_kl1: f64,
    pub valid_kl2: f64,
    /// Mean squared error of the mean prediction on the validation windows (limb units²,
    /// summed over the window's dimensions).
    pub valid_mse: f64,
    /// The kept weights are the running average of the optimiser's steps (`train --average`),
    /// not one step's.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub averaged_weights: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub data: Vec<String>,
    pub split: String,
    /// Held-out recordings (`<dataset folder>/<recording>`): with `valid_subjects`, the `valid`
    /// split of `anticipate eval` (as is every folder the model did not train on).
    pub valid_recordings: Vec<String>,
    /// Held-out people (`<dataset folder>/<subject>`): every recording of theirs is held out.
    #[serde(default)]
    pub valid_subjects: Vec<String>,
    /// Per dataset folder, how its held-out part was chosen.
    #[serde(default)]
    pub split_rules: BTreeMap<String, String>,
    pub command: String,
    pub seed: u64,
    pub wall_time_s: f64,
    pub limbs: BTreeMap<String, LimbFigures>,
    pub notes: Vec<String>,
    /// Whose forecasts the calibration was fit on (empty: none, or a file from before this
    /// field, whose calibration was fit on its held-out people).
    #[serde(default)]
    pub calibration_fit: String,
    /// `train --calibration-folds k`: the calibration was fit on the forecasts of the k fold
    /// networks in `folds/` beside the model (0: no fold networks).
    #[serde(default)]
    pub calibration_folds: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    pub format: String,
    pub version: u32,
    pub id: String,
    pub config: CvaeConfig,
    pub limbs: Vec<LimbEntry>,
    pub card: ModelCard,
}

pub const MODEL_JSON: &str = "model.json";

pub fn save_model(dir: &Path, file: &ModelFile, nets: Vec<LimbNet>) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Io { path: dir.to_path_buf(), source })?;
    for (entry, net) in file.limbs.iter().zip(nets) {
        let p = dir.join(&entry.file);
        net.save_file(&p).map_err(|e| invalid(&p, format!("saving weights: {e}")))?;
    }
    let p = dir.join(MODEL_JSON);
    let text = serde_json::to_string_pretty(file).expect("model file serialises");
    std::fs::write(&p, text).map_err(|source| ModelError::Io { path: p, source })
}

/// Loads and checks a model directory; returns its description and one burn network per limb.
pub fn load_model(dir: &Path, device: &Device) -> Result<(ModelFile, Vec<LimbNet>), ModelError> {
    let p = dir.join(MODEL_JSON);
    let text = std::fs::read_to_string(&p).map_err(|source| ModelError::Io { path: p.clone(), source })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| invalid(&p, format!("not JSON: {e}")))?;
    match (v.get("format").and_then(|f| f.as_str()), v.get("version").and_then(|f| f.as_u64())) {
        (Some(FORMAT), Some(ver)) if ver == FORMAT_VERSION as u64 => {}
        (Some(FORMAT), Some(ver)) => {
            return Err(invalid(&p, format!("model format version {ver}, this build reads {FORMAT_VERSION}")))
        }
        _ => return Err(invalid(&p, format!("not an {FORMAT} model (missing `format`/`version`)"))),
    }
    let file: ModelFile = serde_json::from_value(v).map_err(|e| invalid(&p, format!("field error: {e}")))?;
    file.config.validate().map_err(|e| invalid(&p, format!("config: {e}")))?;
    if file.limbs.len() != file.config.limbs.len() {
        return Err(invalid(&p, format!("{} weight entries for {} limbs", file.limbs.len(), file.config.limbs.len())));
    }
    let mut nets = Vec::new();
    for (spec, entry) in file.config.limbs.iter().zip(&file.limbs) {
        let in_dim = spec.frame_dim() * file.config.past_frames;
        let out_dim = spec.frame_dim() * file.config.future_frames;
        if entry.name != spec.name || entry.in_dim != in_dim || entry.out_dim != out_dim {
            return Err(invalid(
                &p,
                format!(
                    "limb `{}`: entry says `{}` {}→{}, the configuration gives {in_dim}→{out_dim}",
                    spec.name, entry.name, entry.in_dim, entry.out_dim
                ),
            ));
        }
        let s = &entry.standardiser;
        if s.x_mean.len() != in_dim || s.x_std.len() != in_dim || s.y_mean.len() != out_dim || s.y_std.len() != out_dim
        {
            return Err(invalid(
                &p,
                format!("limb `{}`: standardiser sizes do not match {in_dim}→{out_dim}", spec.name),
            ));
        }
        if s.x_std.iter().chain(&s.y_std).any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(invalid(&p, format!("limb `{}`: standardiser has a non-positive scale", spec.name)));
        }
        if let Some(c) = &entry.calibration {
            let f = file.config.future_frames;
            let sizes_ok = c.bins.len() == c.classes()
                && c.bins.iter().all(|b| {
                    [b.model_weight.len(), b.velocity_weight.len(), b.variance_scale.len(), b.sample_scale.len()]
                        .iter()
                        .all(|l| *l == f)
                });
            if !sizes_ok || !c.values().all(|x| x.is_finite() && x >= 0.0) || c.velocity_frames == 0 {
                return Err(invalid(
                    &p,
                    format!(
                        "limb `{}`: calibration must have one blend more than speed edges, {f} finite non-negative values per term",
                        spec.name
                    ),
                ));
            }
            if !(0.0..=1.0).contains(&c.held_pose_weight) {
                return Err(invalid(
                    &p,
                    format!(
                        "limb `{}`: calibration's held_pose_weight {} must be a share in [0, 1]",
                        spec.name, c.held_pose_weight
                    ),
                ));
            }
        }
        let wp = dir.join(&entry.file);
        if !wp.exists() {
            return Err(invalid(&wp, format!("weights of limb `{}` missing", spec.name)));
        }
        let net = LimbNet::new(&file.config, in_dim, out_dim, 0, device)
            .try_load_file(&wp)
            .map_err(|e| invalid(&wp, format!("weights of limb `{}` do not load: {e}", spec.name)))?;
        // Belt and braces: the loaded tensors must have the configured sizes.
        let lean = super::lean::LeanNet::from_burn(&net);
        if lean.in_dim() != in_dim || lean.out_dim() != out_dim || lean.enc.d_out != file.config.encoder_units {
            return Err(invalid(
                &wp,
                format!("weights of limb `{}` have other sizes than the configuration", spec.name),
            ));
        }
        nets.push(net);
    }
    Ok((file, nets))
}
