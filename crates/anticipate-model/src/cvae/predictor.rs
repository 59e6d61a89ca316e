//! The CVAE behind the `Predictor` trait: one network per limb, combined in configuration
//! order (torso → right arm → left arm: later limbs overwrite shared joints), the root model
//! giving the translation; samples by Alg. 1.

use super::calibration::{HeldPose, LimbCalibration, SampleMap};
use super::config::{CvaeConfig, LimbSpec, LimbTarget};
use super::features::{decode_output, encode_held, encode_past, heading};
use super::file::{load_model, ModelError, ModelFile};
use super::kernel::{self, Placement};
use super::lean::{LeanNet, Scratch, Standardiser};
use crate::forecast::{flat_pose, NormForecast, NormPath, NormSamples, PastWindow, PATH_VALUES};
use crate::rng::Rng;
use crate::{Job, Predictor};
use anticipate_core::skeleton::JOINT_COUNT;
use nalgebra::{Rotation3, Vector3};
use std::path::Path;

pub struct LimbModel {
    pub spec: LimbSpec,
    pub net: LeanNet,
    pub standardiser: Standardiser,
    /// The post-hoc blend and uncertainty scales (`None`: the network as trained).
    pub calibration: Option<LimbCalibration>,
}

/// One limb's forecast in its encoded space, decoded (absolute) but not yet calibrated.
pub struct LimbOutput {
    /// The encoded past (unstandardised), `past_frames · frame_dim`.
    pub x: Vec<f32>,
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    /// Sampled futures, decoded like the mean: rows of `mean.len()`.
    pub samples: Vec<f32>,
}

impl LimbOutput {
    /// The limb's encoded last observed frame: what the forecast's motion is measured from.
    pub fn last(&self, frame_dim: usize) -> &[f32] {
        &self.x[self.x.len() - frame_dim..]
    }
}

/// One limb's pass over a batch of windows ([`CvaePredictor::limb_pass`]).
struct LimbPass {
    /// Per window: decoded mean and variance, no samples.
    outputs: Vec<LimbOutput>,
    /// Per window: what decodes its rows (`Standardiser::decode_row`).
    offsets: Vec<Vec<f32>>,
    /// The sampled futures, standardised: rows of `out_dim`, window-major.
    rows: Vec<f32>,
}

pub struct CvaePredictor {
    id: String,
    pub cfg: CvaeConfig,
    pub limbs: Vec<LimbModel>,
    rng: Rng,
    scratch: Scratch,
    /// Per limb, its sampled futures' buffer of the last forecast (reused, not re-zeroed).
    spare_rows: Vec<Vec<f32>>,
}

/// Rotates a canonical-frame vector back, and a diagonal variance with it
/// ((R Σ Rᵀ)_ii = Σ_k R_ik² σ_k², exact for the diagonal).
fn back(rot_inv: &Rotation3<f64>, v: [f32; 3]) -> Vector3<f64> {
    rot_inv * Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

fn back_var(rot_inv: &Rotation3<f64>, v: [f32; 3]) -> Vector3<f64> {
    let m = rot_inv.matrix();
    let s = Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
    Vector3::from_fn(|i, _| (0..3).map(|k| m[(i, k)] * m[(i, k)] * s[k]).sum())
}

/// Where each of a limb's joints lands in a flat frame (`PATH_VALUES`): the root translation
/// first, then joint j's unit-limb position at 3 + 3j.
fn slots(spec: &LimbSpec) -> Vec<usize> {
    match &spec.target {
        LimbTarget::Root => vec![0],
        LimbTarget::Joints { joints } => joints.iter().map(|j| 3 * (1 + j.index())).collect(),
    }
}

impl CvaePredictor {
    pub fn load(dir: &Path, seed: u64) -> Result<Self, ModelError> {
        let device = burn::prelude::Device::flex();
        let (file, nets) = load_model(dir, &device)?;
        Ok(Self::from_parts(&file, nets.iter().map(LeanNet::from_burn).collect(), seed))
    }

    pub fn from_parts(file: &ModelFile, nets: Vec<LeanNet>, seed: u64) -> Self {
        let limbs = file
            .config
            .limbs
            .iter()
            .zip(&file.limbs)
            .zip(nets)
            .map(|((spec, e), net)| LimbModel {
                spec: spec.clone(),
                net,
                standardiser: e.standardiser.clone(),
                calibration: e.calibration.clone(),
            })
            .collect();
        Self {
            id: format!("cvae:{}", file.id),
            cfg: file.config.clone(),
            limbs,
            rng: Rng::new(seed),
            scratch: Scratch::default(),
            spare_rows: vec![Vec::new(); file.config.limbs.len()],
        }
    }

    /// Writes one limb's decoded mean and variance (absolute, canonical frame) into a path.
    #[allow(clippy::too_many_arguments)]
    fn place(
        &self,
        spec: &LimbSpec,
        y: &[f32],
        var: &[f32],
        rot_inv: &Rotation3<f64>,
        last_root: &Vector3<f64>,
        path: &mut NormPath,
        root_var: &mut [Vector3<f64>],
        unit_var: &mut [[Vector3<f64>; JOINT_COUNT]],
    ) {
        let fd = spec.frame_dim();
        // Without the canonical heading the rotation is the identity: skip its arithmetic.
        let turned = self.cfg.canonical_heading;
        let back = |r: &Rotation3<f64>, v: [f32; 3]| match turned {
            true => back(r, v),
            false => Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64),
        };
        for k in 0..self.cfg.future_frames {
            let at = |buf: &[f32], d: usize| [buf[k * fd + d], buf[k * fd + d + 1], buf[k * fd + d + 2]];
            match &spec.target {
                LimbTarget::Root => {
                    path.root_m[k] = last_root + back(rot_inv, at(y, 0));
                    root_var[k] = back_var(rot_inv, at(var, 0));
                }
                LimbTarget::Joints { joints } => {
                    for (q, j) in joints.iter().enumerate() {
                        path.unit[k][j.index()] = back(rot_inv, at(y, 3 * q));
                        unit_var[k][j.index()] = back_var(rot_inv, at(var, 3 * q));
                    }
                }
            }
        }
    }
}

impl CvaePredictor {
    /// Writes one limb's decoded sampled futures (rows of `frames · frame_dim`, absolute, in
    /// the canonical frame `rot_inv` turns back from) into flat samples (`dst`: as many rows
    /// of `frames · PATH_VALUES`), in f32: one pass per sample. Without the canonical heading
    /// [`kernel::place`] does this with the decoding and the calibration's map fused in.
    fn place_samples_turned(
        &self,
        spec: &LimbSpec,
        ys: &[f32],
        rot_inv: &Rotation3<f64>,
        last_root: &Vector3<f64>,
        dst: &mut [f32],
    ) {
        let fd = spec.frame_dim();
        let m = rot_inv.matrix();
        let r: [[f32; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|k| m[(i, k)] as f32));
        let back = |v: &[f32], o: &mut [f32]| {
            for (i, ri) in r.iter().enumerate() {
                o[i] = ri[0] * v[0] + ri[1] * v[1] + ri[2] * v[2];
            }
        };
        let root = [last_root.x as f32, last_root.y as f32, last_root.z as f32];
        let (n, slots) = (self.cfg.future_frames * PATH_VALUES, slots(spec));
        for (y, dst) in ys.chunks_exact(self.cfg.future_frames * fd).zip(dst.chunks_exact_mut(n)) {
            for k in 0..self.cfg.future_frames {
                let (src, frame) = (&y[k * fd..(k + 1) * fd], &mut dst[k * PATH_VALUES..(k + 1) * PATH_VALUES]);
                for (q, &slot) in slots.iter().enumerate() {
                    back(&src[3 * q..3 * q + 3], &mut frame[slot..slot + 3]);
                    if slot == 0 {
                        for (o, r) in frame[..3].iter_mut().zip(&root) {
                            *o += r;
                        }
                    }
                }
            }
        }
    }

    /// Limb `li`'s decoded forecast with `samples` sampled futures, before the calibration's
    /// blend, with `held` taken out ([`HeldPose`]; a forecast takes its calibration's).
    pub fn limb_output(
        &mut self,
        li: usize,
        past: &PastWindow,
        rot: &Rotation3<f64>,
        samples: usize,
        held: Option<HeldPose>,
    ) -> LimbOutput {
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut rng = std::mem::replace(&mut self.rng, Rng::new(0));
        let rngs = std::slice::from_mut(&mut rng);
        let pass = self.limb_pass(li, &[*past], std::slice::from_ref(rot), rngs, samples, held, &mut scratch);
        (self.scratch, self.rng) = (scratch, rng);
        let (mut out, offset) = (pass.outputs.into_iter().next().expect("one window, one output"), &pass.offsets[0]);
        let st = &self.limbs[li].standardiser;
        out.samples =
            pass.rows.chunks_exact(self.limbs[li].net.out_dim()).flat_map(|row| st.decode_row(row, offset)).collect();
        out
    }

    /// One limb's network over several windows: each window's decoded mean and variance, and
    /// the sampled futures as the network gives them (standardised rows, window-major) with
    /// what decodes them; with `held`, a standing window's decoding moved by its share of the
    /// network's forecast for its last pose held still (the mean and the samples alike).
    #[allow(clippy::too_many_arguments)]
    fn limb_pass(
        &self,
        li: usize,
        pasts: &[PastWindow],
        rots: &[Rotation3<f64>],
        rngs: &mut [Rng],
        samples: usize,
        held: Option<HeldPose>,
        scratch: &mut Scratch,
    ) -> LimbPass {
        let (spec, net, st) = (&self.limbs[li].spec, &self.limbs[li].net, &self.limbs[li].standardiser);
        let xs: Vec<Vec<f32>> = pasts.iter().zip(rots).map(|(p, r)| encode_past(&self.cfg, spec, p, r)).collect();
        // The windows the held pose corrects, their held poses as extra windows after them:
        // means only, in the same pass (one stream of the weights for both).
        let corrected: Vec<usize> = match held {
            Some(h) => (0..pasts.len()).filter(|b| h.applies(&pasts[*b], self.cfg.rate_hz)).collect(),
            None => Vec::new(),
        };
        let mut batch: Vec<f32> = xs.concat();
        for &b in &corrected {
            batch.extend(encode_held(&self.cfg, spec, &pasts[b], &rots[b]));
        }
        for x in batch.chunks_exact_mut(net.in_dim()) {
            st.x(x);
        }
        let rows_in = pasts.len() + corrected.len();
        let (means, lvs, rows) = net.forward_batch(&batch, rows_in, samples, &mut rngs[..pasts.len()], scratch);
        let d = net.out_dim();
        let held_means = &means[pasts.len() * d..];
        let (outputs, offsets) = xs
            .into_iter()
            .enumerate()
            .map(|(b, x)| {
                let (past, rot) = (&pasts[b], &rots[b]);
                let mut var = lvs[b * d..(b + 1) * d].to_vec();
                st.var_back(&mut var);
                // Unstandardising (y·std + y_mean) then decoding (+ the last frame) is
                // y·std + (y_mean + decode's offset): one fused pass per sample over that
                // offset, the same as the mean's.
                let mut offset = st.y_mean.clone();
                decode_output(&self.cfg, spec, past, rot, &mut offset);
                if let (Some(h), Ok(c)) = (held, corrected.binary_search(&b)) {
                    // The held pose's forecast decodes with the same offset (its last frame
                    // is the window's); its motion is that minus the last frame.
                    let fd = spec.frame_dim();
                    let last = &x[x.len() - fd..];
                    let row = &held_means[c * d..(c + 1) * d];
                    for (i, ((o, y), s)) in offset.iter_mut().zip(row).zip(&st.y_std).enumerate() {
                        *o -= h.weight * ((y * s + *o) - last[i % fd]);
                    }
                }
                let mean = st.decode_row(&means[b * d..(b + 1) * d], &offset).collect();
                (LimbOutput { x, mean, var, samples: Vec::new() }, offset)
            })
            .unzip();
        LimbPass { outputs, offsets, rows }
    }

    /// Forecasts of several windows, every limb's network run once over all of them; window
    /// b's samples drawn from `rngs[b]`.
    fn forecast_batch(&mut self, pasts: &[PastWindow], rngs: &mut [Rng], samples: usize) -> Vec<NormForecast> {
        let f = self.cfg.future_frames;
        let rots: Vec<Rotation3<f64>> = pasts.iter().map(|p| heading(&self.cfg, &p.unit[p.len() - 1])).collect();
        let rot_invs: Vec<Rotation3<f64>> = rots.iter().map(|r| r.inverse()).collect();
        let mut out: Vec<NormForecast> = pasts
            .iter()
            .map(|p| {
                // Joints no limb predicts stay where they were; the root stays put without a
                // root model.
                let n = p.len();
                let hold = NormPath { root_m: vec![p.root_m[n - 1]; f], unit: vec![p.unit[n - 1]; f] };
                NormForecast {
                    mean: hold.clone(),
                    root_var_m2: vec![Vector3::zeros(); f],
                    unit_var: vec![[Vector3::zeros(); JOINT_COUNT]; f],
                    // Without the heading's turn the futures are written whole below
                    // (`place_frames`), the held pose under every limb.
                    samples: match self.cfg.canonical_heading {
                        true => NormSamples::repeat(&hold, samples),
                        false => NormSamples { frames: f, data: Vec::new() },
                    },
                }
            })
            .collect();
        // Per limb, per body: where its futures land (the decoding offset, the calibration's
        // sample map, the root's last position).
        let mut landing: Vec<Vec<(Vec<f32>, Option<SampleMap>)>> = Vec::with_capacity(self.limbs.len());
        let mut scratch = std::mem::take(&mut self.scratch);
        let mut row = Vec::new();
        // `limbs` is public: a caller may have changed it since construction.
        self.spare_rows.resize(self.limbs.len(), Vec::new());
        for li in 0..self.limbs.len() {
            // This limb's buffer of sampled futures from the last forecast: its size again.
            scratch.give_back(std::mem::take(&mut self.spare_rows[li]));
            let held = self.limbs[li].calibration.as_ref().and_then(|c| c.held_pose());
            let pass = self.limb_pass(li, pasts, &rots, rngs, samples, held, &mut scratch);
            let (spec, st) = (&self.limbs[li].spec, &self.limbs[li].standardiser);
            let d = self.limbs[li].net.out_dim();
            let mut lands = Vec::with_capacity(pasts.len());
            for (b, (mut o, offset)) in pass.outputs.into_iter().zip(pass.offsets).enumerate() {
                let mut map = None;
                if let Some(cal) = &self.limbs[li].calibration {
                    let last = o.last(spec.frame_dim()).to_vec();
                    let walk = cal.walking_speed_m_s(&pasts[b], self.cfg.rate_hz);
                    map = cal.apply(&o.x, walk, &last, &mut o.mean, &mut o.var, samples > 0);
                }
                let (rot_inv, last_root) = (&rot_invs[b], pasts[b].root_m[pasts[b].len() - 1]);
                let fc = &mut out[b];
                self.place(
                    spec,
                    &o.mean,
                    &o.var,
                    rot_inv,
                    &last_root,
                    &mut fc.mean,
                    &mut fc.root_var_m2,
                    &mut fc.unit_var,
                );
                // Each sample decoded, moved by the calibration's map and placed in one pass:
                // the same arithmetic in the same order as `limb_output`, then the map, then
                // placing.
                let rows = &pass.rows[b * samples * d..(b + 1) * samples * d];
                if self.cfg.canonical_heading {
                    let n = self.cfg.future_frames * PATH_VALUES;
                    for (y, dst) in rows.chunks_exact(d).zip(fc.samples.data.chunks_exact_mut(n)) {
                        row.clear();
                        row.extend(st.decode_row(y, &offset));
                        if let Some(map) = &map {
                            map.apply(&mut row);
                        }
                        self.place_samples_turned(spec, &row, rot_inv, &last_root, dst);
                    }
                }
                lands.push((offset, map));
            }
            landing.push(lands);
            self.spare_rows[li] = pass.rows;
        }
        self.scratch = scratch;
        if samples > 0 && !self.cfg.canonical_heading {
            self.place_samples(pasts, &landing, samples, &mut out);
        }
        out
    }

    /// Every limb's sampled futures of each body decoded, moved by its calibration's map and
    /// written over the held pose in one pass (`kernel::place_frames`).
    fn place_samples(
        &self,
        pasts: &[PastWindow],
        landing: &[Vec<(Vec<f32>, Option<SampleMap>)>],
        samples: usize,
        out: &mut [NormForecast],
    ) {
        let f = self.cfg.future_frames;
        let limb_slots: Vec<Vec<usize>> = self.limbs.iter().map(|l| slots(&l.spec)).collect();
        for (b, (past, fc)) in pasts.iter().zip(out.iter_mut()).enumerate() {
            let n = past.len();
            let last_root = past.root_m[n - 1];
            let hold = flat_pose(&last_root, &past.unit[n - 1]);
            let limbs: Vec<(&[f32], Placement)> = self
                .limbs
                .iter()
                .enumerate()
                .map(|(li, l)| {
                    let (offset, map) = &landing[li][b];
                    let d = l.net.out_dim();
                    let placement = Placement {
                        frame_dim: l.spec.frame_dim(),
                        slots: &limb_slots[li],
                        scale: &l.standardiser.y_std,
                        offset,
                        map: map.as_ref().map(|m| (&m.gain[..], &m.shift[..])),
                        add: matches!(l.spec.target, LimbTarget::Root)
                            .then(|| [last_root.x as f32, last_root.y as f32, last_root.z as f32]),
                    };
                    (&self.spare_rows[li][b * samples * d..(b + 1) * samples * d], placement)
                })
                .collect();
            kernel::place_frames(&limbs, &hold, f, samples, &mut fc.samples.data);
        }
    }

    /// Holds every weight as f32 (the same values): what a half-precision model costs without
    /// its half-precision storage (`anticipate bench`).
    pub fn use_f32_storage(&mut self) {
        for l in &mut self.limbs {
            l.net = l.net.with_f32_storage();
        }
    }

    /// Whether any limb has a calibration.
    pub fn has_calibration(&self) -> bool {
        self.limbs.iter().any(|l| l.calibration.is_some())
    }

    /// Replaces (or removes) every limb's calibration.
    pub fn set_calibration(&mut self, cal: Option<Vec<LimbCalibration>>) {
        let cal = cal.map_or_else(|| vec![None; self.limbs.len()], |c| c.into_iter().map(Some).collect());
        for (l, c) in self.limbs.iter_mut().zip(cal) {
            l.calibration = c;
        }
    }

    /// The latent code μ₁ of one limb's encoder for a past window.
    pub fn latent(&self, limb: &str, past: &PastWindow) -> Option<Vec<f32>> {
        let m = self.limbs.iter().find(|l| l.spec.name == limb)?;
        let rot = heading(&self.cfg, &past.unit[past.len() - 1]);
        let mut x = encode_past(&self.cfg, &m.spec, past, &rot);
        m.standardiser.x(&mut x);
        Some(m.net.latent_mean(&x, &mut Scratch::default()))
    }
}

impl Predictor for CvaePredictor {
    fn id(&self) -> &str {
        &self.id
    }
    fn past_frames(&self) -> usize {
        self.cfg.past_frames
    }
    fn future_frames(&self) -> usize {
        self.cfg.future_frames
    }

    fn predict(&mut self, past: &PastWindow, samples: usize) -> NormForecast {
        let mut rng = std::mem::replace(&mut self.rng, Rng::new(0));
        let f = self.forecast_batch(&[*past], std::slice::from_mut(&mut rng), samples);
        self.rng = rng;
        f.into_iter().next().expect("one window, one forecast")
    }

    fn predict_batch(&mut self, jobs: &[Job], samples: usize) -> Vec<NormForecast> {
        let pasts: Vec<PastWindow> = jobs.iter().map(|j| j.past).collect();
        let mut rngs: Vec<Rng> = jobs.iter().map(|j| Rng::new(j.seed)).collect();
        self.forecast_batch(&pasts, &mut rngs, samples)
    }

    fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
    }
}
