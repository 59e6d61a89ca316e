//! The CVAE's configuration, as data: layer sizes, windows, latent size, rate, limb groups and
//! the input representation. The paper's values are the default; `paper()` and `improved()`
//! name the two representations reported in the results.

use anticipate_core::skeleton::Joint;
use serde::{Deserialize, Serialize};

/// What one model predicts: the root translation, or a set of (unit-limb) joints.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LimbTarget {
    Root,
    Joints { joints: Vec<Joint> },
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LimbSpec {
    pub name: String,
    pub target: LimbTarget,
}

impl LimbSpec {
    pub fn joints(name: &str, joints: &[Joint]) -> Self {
        Self { name: name.into(), target: LimbTarget::Joints { joints: joints.to_vec() } }
    }
    /// Values per frame in this limb's window.
    pub fn frame_dim(&self) -> usize {
        match &self.target {
            LimbTarget::Root => 3,
            LimbTarget::Joints { joints } => 3 * joints.len(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CvaeConfig {
    pub past_frames: usize,
    pub future_frames: usize,
    pub rate_hz: f64,
    pub encoder_units: usize,
    pub transitioner_units: usize,
    pub decoder_units: usize,
    /// Size of both latents z₁ and z₂.
    pub latent: usize,
    /// Predict the future as an offset from the last observed frame (else absolute, as the paper).
    pub residual: bool,
    /// Rotate each window about the vertical (z) so the person faces +x at its last frame, and
    /// the prediction back (else translation only, as the paper).
    pub canonical_heading: bool,
    /// Weight of the two KL terms in the loss (1 = the ELBO).
    pub kl_weight: f64,
    /// Models, combined in this order; later ones overwrite shared joints.
    pub limbs: Vec<LimbSpec>,
}

impl CvaeConfig {
    /// The paper's model and representation (Sec. IV-A): four models, 200/30/200 units, 20
    /// latents, 50 → 50 frames at 30 fps, absolute unit-limb targets, translation only.
    pub fn paper() -> Self {
        use anticipate_core::skeleton::{LEFT_ARM, RIGHT_ARM, TORSO};
        Self {
            past_frames: 50,
            future_frames: 50,
            rate_hz: 30.0,
            encoder_units: 200,
            transitioner_units: 30,
            decoder_units: 200,
            latent: 20,
            residual: false,
            canonical_heading: false,
            kl_weight: 1.0,
            limbs: vec![
                LimbSpec { name: "root".into(), target: LimbTarget::Root },
                LimbSpec::joints("torso", &TORSO),
                LimbSpec::joints("right_arm", &RIGHT_ARM),
                LimbSpec::joints("left_arm", &LEFT_ARM),
            ],
        }
    }

    /// The paper's network with one change to the representation: residual targets (the future
    /// as offsets from the last observed frame). The canonical heading is kept as an option; on
    /// our validation split it made the 1 s error worse (0.126 m against 0.114 m without).
    pub fn improved() -> Self {
        Self { residual: true, ..Self::paper() }
    }

    /// A one-point model (the paper's right-hand model of Sec. IV-C): the network of the paper,
    /// one limb predicting the translation of the tracked point (the sequence's root).
    pub fn right_hand() -> Self {
        Self {
            residual: true,
            limbs: vec![LimbSpec { name: "right_hand".into(), target: LimbTarget::Root }],
            ..Self::paper()
        }
    }

    pub fn limb(&self, name: &str) -> Option<&LimbSpec> {
        self.limbs.iter().find(|l| l.name == name)
    }

    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("past_frames", self.past_frames),
            ("future_frames", self.future_frames),
            ("encoder_units", self.encoder_units),
            ("transitioner_units", self.transitioner_units),
            ("decoder_units", self.decoder_units),
            ("latent", self.latent),
        ];
        for (k, v) in positive {
            if v == 0 {
                return Err(format!("`{k}` must be at least 1"));
            }
        }
        if self.rate_hz.is_nan() || self.rate_hz <= 0.0 {
            return Err("`rate_hz` must be positive".into());
        }
        if self.limbs.is_empty() {
            return Err("`limbs` is empty".into());
        }
        for l in &self.limbs {
            if let LimbTarget::Joints { joints } = &l.target {
                if joints.is_empty() || joints.contains(&Joint::Root) {
                    return Err(format!("limb `{}`: joints must be non-empty and exclude ROOT", l.name));
                }
            }
        }
        Ok(())
    }
}
