//! A post-hoc layer per limb, fit on the windows of held-out people: the "stay" prior and the
//! calibration of the forecast's uncertainty.
//!
//! On people a network has not seen, its predicted motion is partly noise: holding the last pose
//! (zero velocity) is a strong forecast for someone standing at a task, and constant velocity
//! for the next few frames. Per class of the recent motion (the person walking or not × the
//! limb's speed × its roughness) and per horizon frame k, the mean forecast's motion (offset from the last observed frame, in the
//! limb's encoded space) becomes
//!
//!   Δ̂_k = a_k · Δ_network,k + b_k · Δ_constant-velocity,k + c_k · (mean of the last 4 − last)
//!         + d_k · (mean of the last `centre_frames` − last)
//!
//! a convex blend (a, b, c, d ≥ 0, a + b + c + d ≤ 1: the rest is zero velocity's) fit on
//! held-out windows to the mean per-joint error (a robust, iteratively reweighted least-squares
//! fit of the joints' error norms: the metric people are judged by, and one a few wild frames
//! do not dominate), every dataset's errors counted relative to its own zero-velocity error (so
//! people standing at a task weigh as much as people walking past), and each dataset reweighted
//! by how much worse than zero velocity the blend does on it (so no dataset pays for another's
//! gain).
//! All zero is zero velocity, b = 1 constant velocity, a = 1 the network: the fit only
//! keeps the network's motion where it helps on people it has not seen. With an onset
//! ([`Span::onset_frames`]) a standing person's blend is taken in over the first frames, from
//! stillness. Then the variance is
//! scaled per frame so that 73.9 % of true joint positions fall inside the 2σ ellipsoid (what
//! occupancy and safety grow capsules by), and the sampled futures' spread around the mean so
//! it matches the blended mean's error (the raw samples are far narrower than the truth).
//!
//! Fit on every held-out person, the layer's score on them is in-sample: `eval mpe --cross-fit`
//! refits it on half of them and scores the other half, the figure to quote for new people.

use super::features::{decode_output, encode_future, heading};
use super::predictor::CvaePredictor;
use super::train::limb_may_train;
use crate::forecast::PastWindow;
use anticipate_core::sequence::NormSequence;
use anticipate_core::window::window_starts;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Classes of the blend: by the limb's recent speed (how much it moved over the last
/// `velocity_frames`) and roughness (how much of that motion is jitter rather than a movement:
/// a tracker's noise around a still pose is rough, a reach or a walk is smooth).
pub const SPEED_BINS: usize = 3;
pub const ROUGHNESS_BINS: usize = 3;
/// Whether the person is walking: the root's horizontal speed over the last `velocity_frames`
/// (and, in a calibration with `walking_frames`, over that longer span too), split at
/// `WALKING_M_S`. Someone walking past and someone standing at a task can move a limb
/// alike and still call for different blends (at a table, stillness; walking, the network).
pub const WALKING_M_S: f64 = 0.25;
const WALKING_BINS: usize = 2;
const CLASSES: usize = SPEED_BINS * ROUGHNESS_BINS * WALKING_BINS;

/// A model's `Span::min_class_windows`: fewer windows than this in a class and the fit treats
/// it as empty (`fill_empty`). A class of a few windows is one or two people's moment, and a
/// blend fit to it is noise. A model calibrated without walkers had 53 and 7 windows of people
/// stepping at a table in its root's walking classes; fit to them, the root of the handovers'
/// walkers went 0.62 m astray at 1 s, against 0.23 m at constant velocity.
pub const MIN_CLASS_WINDOWS: usize = 100;

/// P(χ²₃ ≤ 4): a calibrated 3-D Gaussian's mass inside its 2σ ellipsoid.
const INSIDE_2SIGMA_3D: f64 = 0.738536;

/// The blend and the scales of one class (walking × speed × roughness).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlendBin {
    /// Per horizon frame: weight of the network's predicted motion.
    pub model_weight: Vec<f64>,
    /// Per horizon frame: weight of constant-velocity motion.
    pub velocity_weight: Vec<f64>,
    /// Per horizon frame: weight of the smoothing offset (the mean of the last
    /// `SMOOTH_FRAMES` observed frames minus the last): a noisy tracker's last frame is a worse
    /// guess of a still pose than its recent mean.
    #[serde(default)]
    pub smooth_weight: Vec<f64>,
    /// Per horizon frame: weight of the centring offset (the mean of the last `centre_frames`
    /// observed frames minus the last): a gesture that swings back and forth (waving, a
    /// handshake) is, a second later, nearer the middle of its recent swing than its last frame.
    #[serde(default)]
    pub centre_weight: Vec<f64>,
    /// Per horizon frame: factor on the predicted variance.
    pub variance_scale: Vec<f64>,
    /// Per horizon frame: factor on the sampled futures' offsets from the mean.
    pub sample_scale: Vec<f64>,
}

impl BlendBin {
    fn identity(frames: usize) -> Self {
        Self {
            model_weight: vec![1.0; frames],
            velocity_weight: vec![0.0; frames],
            smooth_weight: vec![0.0; frames],
            centre_weight: vec![0.0; frames],
            variance_scale: vec![1.0; frames],
            sample_scale: vec![1.0; frames],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LimbCalibration {
    /// Frames the velocity (of the constant-velocity term and of the classes) is taken over.
    pub velocity_frames: usize,
    /// Upper edges of the speed classes but the last (encoded units per frame), ascending.
    pub speed_edges: Vec<f64>,
    /// Upper edges of the roughness classes but the last, ascending.
    #[serde(default)]
    pub roughness_edges: Vec<f64>,
    /// Upper edges of the walking classes but the last (root speed, m/s); empty in files from
    /// before them.
    #[serde(default)]
    pub root_speed_edges_m_s: Vec<f64>,
    /// Frames the centring offset averages (0: a file from before the term, which has none).
    #[serde(default)]
    pub centre_frames: usize,
    /// Horizon frames over which a standing class's blended motion grows in (see [`Span`]); 0:
    /// none (a file from before the onset). Recorded only: the bins hold the weights damped.
    #[serde(default)]
    pub onset_frames: usize,
    /// Past frames over which the root must also be walking for a walking class
    /// ([`Span::walking_frames`]); 0: over `velocity_frames` alone (a file from before it).
    #[serde(default)]
    pub walking_frames: usize,
    /// Share of the network's forecast for the pose held still that comes out of a standing
    /// window's forecast ([`HeldPose`]); 0: none (a file from before it).
    #[serde(default)]
    pub held_pose_weight: f64,
    /// One blend per class, walking-major, then speed-major
    /// (`(root_speed_edges + 1) · (speed_edges + 1) · (roughness_edges + 1)`).
    pub bins: Vec<BlendBin>,
}

/// Frames averaged by the smoothing term.
pub const SMOOTH_FRAMES: usize = 4;

/// The spans the blend's terms are taken over, and how many windows a class needs to be fit;
/// chosen by the caller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    /// Frames of the constant-velocity term and of the speed classes.
    pub velocity_frames: usize,
    /// Frames the centring term averages.
    pub centre_frames: usize,
    /// The onset: in a standing class the blend's weights at horizon frame k (1-based) are
    /// scaled by min(1, k / `onset_frames`), the rest going to zero velocity (0: no onset). For
    /// people at a task the motion of the next few frames is small next to how a forecast fit
    /// on other people errs on them: per frame the fit cannot tell the two apart (between
    /// folds of people its gains there are noise), so the forecast starts from stillness and
    /// takes the blend's motion in over the onset.
    pub onset_frames: usize,
    /// A walk is sustained: the walking classes take a root faster than [`WALKING_M_S`] over
    /// the last `velocity_frames` and over the last `walking_frames` (0: the first alone). At a
    /// task a person's root can move that fast for a moment (a lunge, a step to one side, a
    /// bend, a tracker's jump) and come back: continued at constant velocity as a walker's
    /// is, such a window's forecast is off by half a metre at 1 s. A walker has been walking
    /// for the past window's span as well.
    pub walking_frames: usize,
    /// See [`HeldPose`]: the share fit and forecast with (0: none).
    pub held_pose_weight: f64,
    /// Fewer windows than this in a class and the fit leaves it as an empty one
    /// ([`MIN_CLASS_WINDOWS`] for a model).
    pub min_class_windows: usize,
}

/// The onset's factor on a standing class's weights at 0-based horizon frame `k`
/// ([`Span::onset_frames`]).
pub fn onset_factor(onset_frames: usize, k: usize) -> f64 {
    if onset_frames == 0 {
        1.0
    } else {
        ((k + 1) as f64 / onset_frames as f64).min(1.0)
    }
}

/// The smoothing offset of an encoded past window: the mean of its last `SMOOTH_FRAMES` frames
/// minus its last frame, into `out` (`fd` values).
pub fn smoothing_offset(x: &[f32], fd: usize, out: &mut [f32]) {
    mean_offset(x, fd, SMOOTH_FRAMES, out)
}

/// The mean of the last `frames` frames of an encoded past minus its last frame, into `out`
/// (zeros for `frames` 0).
pub fn mean_offset(x: &[f32], fd: usize, frames: usize, out: &mut [f32]) {
    let p = x.len() / fd;
    let n = frames.min(p);
    if n == 0 {
        out.fill(0.0);
        return;
    }
    for d in 0..fd {
        let mean = (p - n..p).map(|i| x[i * fd + d]).sum::<f32>() / n as f32;
        out[d] = mean - x[(p - 1) * fd + d];
    }
}

/// The constant-velocity motion of an encoded past window (`past_frames · fd` values, oldest
/// first) at horizon frame `k` (0-based: one frame ahead is k = 0), into `out` (`fd` values).
pub fn velocity_motion(x: &[f32], fd: usize, velocity_frames: usize, k: usize, out: &mut [f32]) {
    let step = velocity_span(x, fd, velocity_frames, out)(k);
    for o in out.iter_mut().take(fd) {
        *o *= step;
    }
}

/// The last frame of an encoded past minus the frame `velocity_frames` before it, into `out`,
/// and the factor that turns it into [`velocity_motion`] at horizon frame k.
fn velocity_span(x: &[f32], fd: usize, velocity_frames: usize, out: &mut [f32]) -> impl Fn(usize) -> f32 {
    let p = x.len() / fd;
    let n = velocity_frames.min(p - 1).max(1);
    let (last, first) = (&x[(p - 1) * fd..p * fd], &x[(p - 1 - n) * fd..(p - n) * fd]);
    for d in 0..fd {
        out[d] = last[d] - first[d];
    }
    move |k| (k + 1) as f32 / n as f32
}

/// The limb's recent speed: the mean absolute displacement per frame and value over the last
/// `velocity_frames` of the encoded past.
pub fn recent_speed(x: &[f32], fd: usize, velocity_frames: usize) -> f64 {
    let p = x.len() / fd;
    let n = velocity_frames.min(p - 1).max(1);
    let mut sum = 0.0;
    for i in p - n..p {
        for d in 0..fd {
            sum += ((x[i * fd + d] - x[(i - 1) * fd + d]) as f64).abs();
        }
    }
    sum / (n * fd) as f64
}

/// The limb's recent roughness: mean absolute second difference over mean absolute first
/// difference (0 for a smooth movement, about 1.4 and more for white jitter around a pose).
pub fn recent_roughness(x: &[f32], fd: usize, velocity_frames: usize) -> f64 {
    let p = x.len() / fd;
    let n = velocity_frames.min(p - 2).max(1);
    let (mut d1, mut d2) = (0.0, 0.0);
    for i in p - n..p {
        for d in 0..fd {
            let (a, b, c) = (x[i * fd + d] as f64, x[(i - 1) * fd + d] as f64, x[(i - 2) * fd + d] as f64);
            d1 += (a - b).abs();
            d2 += (a - 2.0 * b + c).abs();
        }
    }
    d2 / d1.max(1e-12)
}

/// The root's horizontal speed (m/s) over the last `velocity_frames` of a past window, z up.
pub fn root_speed_m_s(past: &PastWindow, velocity_frames: usize, rate_hz: f64) -> f64 {
    let n = past.len();
    let k = velocity_frames.min(n.saturating_sub(1));
    if k == 0 {
        return 0.0;
    }
    (past.root_m[n - 1] - past.root_m[n - 1 - k]).xy().norm() * rate_hz / k as f64
}

/// The speed the walking classes split at: the root's over the last `velocity_frames`, or
/// with `walking_frames` the lower of that and its speed over the last `walking_frames`
/// ([`Span::walking_frames`]).
pub fn walking_speed_m_s(past: &PastWindow, velocity_frames: usize, walking_frames: usize, rate_hz: f64) -> f64 {
    let recent = root_speed_m_s(past, velocity_frames, rate_hz);
    if walking_frames == 0 {
        recent
    } else {
        recent.min(root_speed_m_s(past, walking_frames, rate_hz))
    }
}

/// The network's forecast for a person's pose held still, taken out of a standing window's
/// forecast in part: its motion is measured against what the network predicts for the same
/// pose without motion. Trained on some sensors and tasks, the network has a drift of its own
/// for a pose it has not seen much of (another tracker's skeleton, another task's stance):
/// for a still person of a new lab it forecasts that drift as motion. Trained on two datasets
/// and tested on the third, taking half of it out halved the harm at a table (README, "Motion
/// prediction"); all of it took the rest but also what the held pose does say (an arm held up
/// comes down) on the people of the known datasets. Walking windows keep their forecast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldPose {
    /// The share taken out, in (0, 1].
    pub weight: f32,
    velocity_frames: usize,
    walking_frames: usize,
}

impl HeldPose {
    /// `None` for a weight of 0 (nothing taken out).
    pub fn new(weight: f64, velocity_frames: usize, walking_frames: usize) -> Option<Self> {
        (weight > 0.0).then_some(Self { weight: weight as f32, velocity_frames, walking_frames })
    }

    /// Whether a window's forecast is corrected: the person is not walking (the walking
    /// classes' rule).
    pub fn applies(&self, past: &PastWindow, rate_hz: f64) -> bool {
        walking_speed_m_s(past, self.velocity_frames, self.walking_frames, rate_hz) <= WALKING_M_S
    }
}

impl Span {
    /// What a fit with this span forecasts with ([`HeldPose`]).
    pub fn held_pose(&self) -> Option<HeldPose> {
        HeldPose::new(self.held_pose_weight, self.velocity_frames, self.walking_frames)
    }
}

/// The class (speed-major within a walking class) of an encoded past window.
fn class_of(x: &[f32], fd: usize, root_speed_m_s: f64, cal: &LimbCalibration) -> usize {
    let (v, r) = (recent_speed(x, fd, cal.velocity_frames), recent_roughness(x, fd, cal.velocity_frames));
    let s = cal.speed_edges.iter().take_while(|e| v > **e).count();
    let q = cal.roughness_edges.iter().take_while(|e| r > **e).count();
    let w = cal.root_speed_edges_m_s.iter().take_while(|e| root_speed_m_s > **e).count();
    w * cal.standing_classes() + s * (cal.roughness_edges.len() + 1) + q
}

/// How a calibration moves one limb's sampled futures: `s ← s·gain + shift` per value
/// (`frames · fd`), the same for every sample of a forecast.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleMap {
    pub gain: Vec<f32>,
    pub shift: Vec<f32>,
}

impl SampleMap {
    /// Moves one sample (`gain.len()` values) in place.
    pub fn apply(&self, sample: &mut [f32]) {
        for ((v, g), h) in sample.iter_mut().zip(&self.gain).zip(&self.shift) {
            *v = *v * g + h;
        }
    }

    /// Moves every sample of `samples` (rows of `gain.len()` values) in place.
    pub fn apply_rows(&self, samples: &mut [f32]) {
        for s in samples.chunks_exact_mut(self.gain.len()) {
            self.apply(s);
        }
    }
}

impl LimbCalibration {
    /// Identity: the network as trained, variance and samples as predicted.
    pub fn identity(frames: usize) -> Self {
        Self {
            velocity_frames: 20,
            speed_edges: vec![],
            roughness_edges: vec![],
            root_speed_edges_m_s: vec![],
            centre_frames: 0,
            onset_frames: 0,
            walking_frames: 0,
            held_pose_weight: 0.0,
            bins: vec![BlendBin::identity(frames)],
        }
    }

    /// What this calibration takes out of a standing window's forecast, if anything.
    pub fn held_pose(&self) -> Option<HeldPose> {
        HeldPose::new(self.held_pose_weight, self.velocity_frames, self.walking_frames)
    }

    /// The speed this calibration's walking classes split at ([`walking_speed_m_s`]).
    pub fn walking_speed_m_s(&self, past: &PastWindow, rate_hz: f64) -> f64 {
        walking_speed_m_s(past, self.velocity_frames, self.walking_frames, rate_hz)
    }

    pub fn frames(&self) -> usize {
        self.bins.first().map_or(0, |b| b.model_weight.len())
    }

    /// How many blends the edges call for.
    pub fn classes(&self) -> usize {
        (self.root_speed_edges_m_s.len() + 1) * self.standing_classes()
    }

    /// Classes of people not walking: the walking classes follow them (`class_of`).
    fn standing_classes(&self) -> usize {
        (self.speed_edges.len() + 1) * (self.roughness_edges.len() + 1)
    }

    fn bin_of(&self, x: &[f32], fd: usize, root_speed_m_s: f64) -> usize {
        class_of(x, fd, root_speed_m_s, self).min(self.bins.len() - 1)
    }

    /// Applies the blend to one mean forecast. `x` is the encoded past (unstandardised),
    /// `root_speed_m_s` the person's walking speed (see [`root_speed_m_s`]), `last`
    /// the limb's encoded last frame (what `Δ` is measured from), `mean` the decoded forecast
    /// (absolute, `frames · fd`), `var` its variance. With `samples`, it returns the map that
    /// moves the forecast's sampled futures with it (each keeps its offset from the old mean,
    /// scaled, around the new one): a predictor applies it in the pass that decodes and places
    /// each sample.
    pub fn apply(
        &self,
        x: &[f32],
        root_speed_m_s: f64,
        last: &[f32],
        mean: &mut [f32],
        var: &mut [f32],
        samples: bool,
    ) -> Option<SampleMap> {
        let fd = last.len();
        let bin = &self.bins[self.bin_of(x, fd, root_speed_m_s)];
        let frames = (mean.len() / fd).min(bin.model_weight.len());
        // The smoothing and centring offsets, and the span constant velocity scales per frame.
        let mut terms = vec![0f32; 3 * fd];
        let (sm, rest) = terms.split_at_mut(fd);
        let (ce, span) = rest.split_at_mut(fd);
        smoothing_offset(x, fd, sm);
        mean_offset(x, fd, self.centre_frames, ce);
        let steps = velocity_span(x, fd, self.velocity_frames, span);
        // Samples move as s ← g·s + (new mean − g·old mean): a gain and a shift per value, so
        // each sample is one contiguous pass. A mean-only forecast needs neither.
        let mut map = samples.then(|| SampleMap { gain: vec![1f32; mean.len()], shift: vec![0f32; mean.len()] });
        let weight = |w: &[f64], k: usize| w.get(k).copied().unwrap_or(0.0) as f32;
        for (k, (m, v)) in mean.chunks_exact_mut(fd).zip(var.chunks_exact_mut(fd)).take(frames).enumerate() {
            let step = steps(k);
            let (a, b) = (bin.model_weight[k] as f32, bin.velocity_weight[k] as f32);
            let (e, h) = (weight(&bin.smooth_weight, k), weight(&bin.centre_weight, k));
            let (c, g) = (bin.variance_scale[k] as f32, bin.sample_scale[k] as f32);
            for (d, (m, v)) in m.iter_mut().zip(v.iter_mut()).enumerate() {
                let old = *m;
                // span·step is `velocity_motion` at frame k, the same bits.
                *m = last[d] + a * (old - last[d]) + b * (span[d] * step) + e * sm[d] + h * ce[d];
                *v *= c;
                if let Some(map) = &mut map {
                    (map.gain[k * fd + d], map.shift[k * fd + d]) = (g, *m - g * old);
                }
            }
        }
        map
    }

    /// Every term as one flat list (for checks).
    pub fn values(&self) -> impl Iterator<Item = f64> + '_ {
        self.speed_edges.iter().chain(&self.roughness_edges).chain(&self.root_speed_edges_m_s).copied().chain(
            self.bins.iter().flat_map(|b| {
                b.model_weight
                    .iter()
                    .chain(&b.velocity_weight)
                    .chain(&b.smooth_weight)
                    .chain(&b.centre_weight)
                    .chain(&b.variance_scale)
                    .chain(&b.sample_scale)
                    .copied()
            }),
        )
    }
}

/// One joint of one window at one horizon frame: the network's motion, constant velocity's, and
/// the true motion (encoded units), with the window's weight.
#[derive(Debug, Clone, Copy)]
struct Obs {
    w: f32,
    /// The window's dataset (index in order of appearance).
    g: u16,
    /// The motions the blend weighs: network, constant velocity, smoothing, centring.
    terms: [[f32; 3]; TERMS],
    r: [f32; 3],
}

/// Terms of the blend: network, constant velocity, smoothing, centring.
const TERMS: usize = 4;

/// Iterations of the reweighted fit; errors below `IRLS_FLOOR` (encoded units) count as that.
const IRLS_ITERATIONS: usize = 12;
const IRLS_FLOOR: f64 = 1e-3;

/// Minimises Σ w·‖r − Σ_i a_i·term_i‖ (the mean per-joint error) over a ≥ 0 by iteratively
/// reweighted least squares, starting from the least-squares fit. `scale[g]` is dataset g's mean
/// true motion at this frame: each dataset's errors count relative to its own zero-velocity
/// error, so people standing at a task (small motions, small errors) weigh as much as people
/// walking past. In a walking class (`walking`) no dataset's window weighs more than one of the
/// dataset with the most windows there: a few standing people's windows that fall in it (a
/// tracker's jitter read as a walk) must not outweigh the walkers who make it.
fn robust_weights(obs: &[Obs], scale: &[f64], walking: bool) -> [f64; TERMS] {
    let groups = scale.len();
    let mut share = vec![0.0f64; groups];
    for o in obs {
        share[o.g as usize] += o.w as f64;
    }
    let owner = (0..groups).max_by(|a, b| share[*a].total_cmp(&share[*b])).unwrap_or(0);
    // Each dataset's weight per window: lambda over its scale, capped at the owner's.
    let per_window = |lambda: &[f64]| -> Vec<f64> {
        let cap = if walking { lambda[owner] / scale[owner].max(1e-9) } else { f64::INFINITY };
        (0..groups).map(|g| (lambda[g] / scale[g].max(1e-9)).min(cap)).collect()
    };
    let normal = |mult: &[f64], weight: &dyn Fn(&Obs) -> f64| {
        let mut g = [[0.0f64; TERMS]; TERMS];
        let mut h = [0.0f64; TERMS];
        for o in obs {
            let w = weight(o) * mult[o.g as usize];
            for d in 0..3 {
                for (i, (gi, hi)) in g.iter_mut().zip(h.iter_mut()).enumerate() {
                    let ti = o.terms[i][d] as f64;
                    *hi += w * ti * o.r[d] as f64;
                    for (gij, tj) in gi.iter_mut().zip(&o.terms) {
                        *gij += w * ti * tj[d] as f64;
                    }
                }
            }
        }
        (g, h)
    };
    let mut lambda = vec![1.0f64; groups];
    let (g, h) = normal(&per_window(&lambda), &|o| o.w as f64);
    let mut a = convex_ls(&g, &h);
    // λ[g]: dataset g's weight, multiplied each round by the blend's error on it over zero
    // velocity's (in this class and frame): raised while the blend does worse than holding the
    // pose there, lowered while it does better, so that a dataset where motion is predictable
    // (walking) does not buy its gain with the error of one where it is not (people at a task).
    for _ in 0..IRLS_ITERATIONS {
        let norm = |o: &Obs| {
            (0..3)
                .map(|d| (o.r[d] as f64 - (0..TERMS).map(|i| a[i] * o.terms[i][d] as f64).sum::<f64>()).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let mut ratio = vec![(0.0f64, 0.0f64); groups];
        for o in obs {
            let zero = o.r.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let e = &mut ratio[o.g as usize];
            e.0 += o.w as f64 * norm(o);
            e.1 += o.w as f64 * zero;
        }
        for (l, (e, z)) in lambda.iter_mut().zip(&ratio) {
            // A blend exact on a dataset (a ratio of 0) must not zero its weight for good.
            if *z > 0.0 {
                *l *= (e / z).max(1e-3);
            }
        }
        let mean = lambda.iter().sum::<f64>() / groups as f64;
        lambda.iter_mut().for_each(|l| *l /= mean);
        let (g, h) = normal(&per_window(&lambda), &|o| o.w as f64 / norm(o).max(IRLS_FLOOR));
        a = convex_ls(&g, &h);
    }
    a
}

/// Solves the square system `m` (rows with the right-hand side appended) by Gaussian
/// elimination with partial pivoting; `None` when it is singular.
fn solve(mut m: Vec<Vec<f64>>) -> Option<Vec<f64>> {
    let n = m.len();
    for c in 0..n {
        let piv = (c..n).max_by(|a, b| m[*a][c].abs().total_cmp(&m[*b][c].abs()))?;
        if m[piv][c].abs() < 1e-30 {
            return None;
        }
        m.swap(c, piv);
        let pivot_row = m[c].clone();
        for (r, row) in m.iter_mut().enumerate() {
            if r != c {
                let f = row[c] / pivot_row[c];
                for (x, p) in row.iter_mut().zip(&pivot_row).skip(c) {
                    *x -= f * p;
                }
            }
        }
    }
    Some((0..n).map(|r| m[r][n] / m[r][r]).collect())
}

/// Least squares from the normal equations G a = h of a few terms, over weights that are a
/// convex blend: a ≥ 0 (a negative weight would reverse a motion) and Σa ≤ 1 (the rest is
/// zero velocity's weight). A blend of forecasts cannot amplify one of them: a weight above 1
/// fit on some people (a network that under-predicts their walking) is what fails on the next.
/// The optimum of this small convex problem lies on a face of the feasible set, so it is the
/// best feasible point among every subset's solution with the sum free or held at 1. A tiny
/// ridge keeps collinear terms defined.
fn convex_ls(g: &[[f64; TERMS]; TERMS], h: &[f64; TERMS]) -> [f64; TERMS] {
    let sse = |a: &[f64; TERMS]| -> f64 {
        let mut v = 0.0;
        for i in 0..TERMS {
            v -= 2.0 * a[i] * h[i];
            for j in 0..TERMS {
                v += a[i] * a[j] * g[i][j];
            }
        }
        v
    };
    let mut best = ([0.0; TERMS], 0.0);
    for mask in 1u32..(1 << TERMS) {
        let idx: Vec<usize> = (0..TERMS).filter(|i| mask & (1 << i) != 0).collect();
        for sum_at_one in [false, true] {
            let mut m: Vec<Vec<f64>> = idx
                .iter()
                .map(|&i| {
                    let mut row: Vec<f64> = idx.iter().map(|&j| g[i][j]).collect();
                    row[idx.iter().position(|&j| j == i).unwrap()] += 1e-9 * (g[i][i].abs() + 1e-30);
                    if sum_at_one {
                        row.push(1.0); // the multiplier of Σa = 1
                    }
                    row.push(h[i]);
                    row
                })
                .collect();
            if sum_at_one {
                let mut row = vec![1.0; idx.len()];
                row.extend([0.0, 1.0]);
                m.push(row);
            }
            let Some(x) = solve(m) else { continue };
            let mut a = [0.0; TERMS];
            for (r, &i) in idx.iter().enumerate() {
                a[i] = x[r];
            }
            let feasible = a.iter().all(|v| *v >= 0.0) && a.iter().sum::<f64>() <= 1.0 + 1e-9;
            if feasible && sse(&a) < best.1 {
                best = (a, sse(&a));
            }
        }
    }
    best.0
}

/// Sums for one limb's fit, accumulated window by window in three passes: the speeds (for the
/// class edges), the blend's normal equations, then the blended errors against the variance
/// and the samples' spread.
#[derive(Debug, Clone)]
pub struct CalibrationFit {
    root: bool,
    /// See [`Span::min_class_windows`].
    min_class_windows: usize,
    fd: usize,
    frames: usize,
    /// Pass 0: (speed, roughness) per window.
    features: Vec<(f64, f64)>,
    /// The calibration's frames and class edges (no blends yet); the edges set after pass 0.
    edges: LimbCalibration,
    /// [bin][frame]: every joint of every window.
    obs: Vec<Vec<Vec<Obs>>>,
    /// [bin][frame]: (weight, Σ over a joint's axes of e²/var) per window and joint.
    d2: Vec<Vec<Vec<(f64, f64)>>>,
    /// [bin][frame]: Σw e², Σw spread².
    spread: Vec<Vec<[f64; 2]>>,
}

impl CalibrationFit {
    /// `root`: the fit is the root translation's (see `fill_empty`).
    pub fn new(frames: usize, fd: usize, span: Span, root: bool) -> Self {
        let Span { velocity_frames, centre_frames, onset_frames, walking_frames, held_pose_weight, min_class_windows } =
            span;
        Self {
            root,
            min_class_windows,
            fd,
            frames,
            features: vec![],
            edges: LimbCalibration {
                velocity_frames,
                speed_edges: vec![],
                roughness_edges: vec![],
                root_speed_edges_m_s: vec![WALKING_M_S],
                centre_frames,
                onset_frames,
                walking_frames,
                held_pose_weight,
                bins: vec![],
            },
            obs: vec![vec![vec![]; frames]; CLASSES],
            d2: vec![vec![vec![]; frames]; CLASSES],
            spread: vec![vec![[0.0; 2]; frames]; CLASSES],
        }
    }

    /// Pass 0: one window's past.
    pub fn add_features(&mut self, x: &[f32]) {
        self.features.push((
            recent_speed(x, self.fd, self.edges.velocity_frames),
            recent_roughness(x, self.fd, self.edges.velocity_frames),
        ));
    }

    /// After pass 0: the class edges at the features' quantiles.
    pub fn set_edges(&mut self) {
        let quantiles = |mut v: Vec<f64>, bins: usize| -> Vec<f64> {
            v.sort_by(f64::total_cmp);
            (1..bins).map(|q| v.get(q * v.len() / bins).copied().unwrap_or(f64::INFINITY)).collect()
        };
        self.edges.speed_edges = quantiles(self.features.iter().map(|f| f.0).collect(), SPEED_BINS);
        self.edges.roughness_edges = quantiles(self.features.iter().map(|f| f.1).collect(), ROUGHNESS_BINS);
    }

    fn bin(&self, x: &[f32], root_speed_m_s: f64) -> usize {
        class_of(x, self.fd, root_speed_m_s, &self.edges)
    }

    /// Pass 1: one window with weight `w`. `truth` is the encoded true future (absolute).
    #[allow(clippy::too_many_arguments)]
    pub fn add_blend(
        &mut self,
        w: f64,
        group: usize,
        x: &[f32],
        root_speed_m_s: f64,
        last: &[f32],
        mean: &[f32],
        truth: &[f32],
    ) {
        let fd = self.fd;
        let bin = self.bin(x, root_speed_m_s);
        let mut cv = vec![0f32; fd];
        let (mut sm, mut ce) = (vec![0f32; fd], vec![0f32; fd]);
        smoothing_offset(x, fd, &mut sm);
        mean_offset(x, fd, self.edges.centre_frames, &mut ce);
        for (k, ok) in self.obs[bin].iter_mut().enumerate() {
            velocity_motion(x, fd, self.edges.velocity_frames, k, &mut cv);
            for j in 0..fd / 3 {
                let at = |v: &[f32], base: usize| std::array::from_fn(|a| v[base + 3 * j + a]);
                let (m, r): ([f32; 3], [f32; 3]) = (at(mean, k * fd), at(truth, k * fd));
                let l: [f32; 3] = at(last, 0);
                ok.push(Obs {
                    w: w as f32,
                    g: group as u16,
                    terms: [std::array::from_fn(|a| m[a] - l[a]), at(&cv, 0), at(&sm, 0), at(&ce, 0)],
                    r: std::array::from_fn(|a| r[a] - l[a]),
                });
            }
        }
    }

    /// The blend of pass 1 (a standing class's weights damped over the onset), with unit scales.
    pub fn blend(&self) -> LimbCalibration {
        // scale[k][g]: dataset g's mean true motion at frame k, over every class.
        let groups = self.obs.iter().flatten().flatten().map(|o| o.g as usize + 1).max().unwrap_or(1);
        let mut scale = vec![vec![(0.0f64, 0.0f64); groups]; self.frames];
        for ob in &self.obs {
            for (k, o) in ob.iter().enumerate() {
                for x in o {
                    let r = x.r.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
                    let e = &mut scale[k][x.g as usize];
                    e.0 += x.w as f64 * r;
                    e.1 += x.w as f64;
                }
            }
        }
        let scale: Vec<Vec<f64>> = scale
            .into_iter()
            .map(|v| v.into_iter().map(|(s, w)| if w > 0.0 { s / w } else { 1.0 }).collect())
            .collect();
        let bins = self
            .obs
            .iter()
            .enumerate()
            .map(|(bin, ob)| {
                let walking = bin >= self.edges.standing_classes();
                let (mut b, sparse) = (BlendBin::identity(self.frames), self.sparse(bin));
                for (k, o) in ob.iter().enumerate() {
                    if !sparse && !o.is_empty() {
                        [b.model_weight[k], b.velocity_weight[k], b.smooth_weight[k], b.centre_weight[k]] =
                            robust_weights(o, &scale[k], walking);
                    }
                }
                // A walker's next frames are predictable: no onset there. An empty standing
                // class (the network as trained) takes it too.
                if !walking {
                    for k in 0..self.frames {
                        let f = onset_factor(self.edges.onset_frames, k);
                        for w in
                            [&mut b.model_weight, &mut b.velocity_weight, &mut b.smooth_weight, &mut b.centre_weight]
                        {
                            w[k] *= f;
                        }
                    }
                }
                b
            })
            .collect();
        let mut cal = LimbCalibration { bins, ..self.edges.clone() };
        self.fill_empty(&mut cal);
        cal
    }

    /// Whether class `bin` holds fewer than `Span::min_class_windows` windows (every window adds
    /// one observation per joint at every frame): the fit leaves it as it leaves an empty one.
    fn sparse(&self, bin: usize) -> bool {
        let joints = (self.fd / 3).max(1);
        self.obs.get(bin).and_then(|o| o.first()).is_none_or(|o| o.len() / joints < self.min_class_windows)
    }

    /// Pass 2: one window under the blend (`mean`, `var`, `samples` blended with unit scales).
    #[allow(clippy::too_many_arguments)]
    pub fn add_spread(
        &mut self,
        w: f64,
        x: &[f32],
        root_speed_m_s: f64,
        mean: &[f32],
        var: &[f32],
        samples: &[f32],
        truth: &[f32],
    ) {
        let (fd, bin) = (self.fd, self.bin(x, root_speed_m_s));
        for k in 0..self.frames {
            let sk = &mut self.spread[bin][k];
            for j in 0..fd / 3 {
                let mut d2 = 0.0;
                for a in 0..3 {
                    let i = k * fd + 3 * j + a;
                    let e = (truth[i] - mean[i]) as f64;
                    d2 += e * e / (var[i] as f64).max(1e-12);
                    sk[0] += w * e * e;
                    if !samples.is_empty() {
                        let rows = samples.chunks_exact(mean.len());
                        let n = rows.len() as f64;
                        sk[1] += w * rows.map(|s| ((s[i] - mean[i]) as f64).powi(2)).sum::<f64>() / n;
                    }
                }
                self.d2[bin][k].push((w, d2));
            }
        }
    }

    /// The whole calibration: the blend; the variance scaled so that 73.9 % of true joint
    /// positions fall inside the 2σ ellipsoid (a quantile, not a mean: errors are heavy-tailed,
    /// and σ is what occupancy and the voxel grid grow capsules by); the samples' spread matched to
    /// the root-mean-square error.
    pub fn finish(&self) -> LimbCalibration {
        let mut cal = self.blend();
        for (bin, b) in cal.bins.iter_mut().enumerate() {
            if self.sparse(bin) {
                continue;
            }
            for k in 0..self.frames {
                let mut d2 = self.d2[bin][k].clone();
                if d2.is_empty() {
                    continue;
                }
                d2.sort_by(|a, b| a.1.total_cmp(&b.1));
                let total: f64 = d2.iter().map(|(w, _)| w).sum();
                let mut acc = 0.0;
                let q = d2.iter().find(|(w, _)| {
                    acc += w;
                    acc >= INSIDE_2SIGMA_3D * total
                });
                b.variance_scale[k] = q.map_or(1.0, |(_, v)| (v / 4.0).max(1e-6));
                let [e2, s2] = self.spread[bin][k];
                b.sample_scale[k] = if s2 > 0.0 { (e2 / s2).sqrt() } else { 1.0 };
            }
        }
        cal
    }

    /// A walking class of the root no window fell in, or too few (`Span::min_class_windows`:
    /// nobody the fit saw walked, a model calibrated on people at a table) continues at
    /// constant velocity: a body moving across the room keeps moving. Every other empty class
    /// keeps the network as trained: constant velocity in a standing root's empty classes cost
    /// the interactions 1.9 points at 1 s, and holding still in the other limbs' gained nothing
    /// (`eval mpe --cross-fit`, whose halves leave classes empty). Copying the other walking
    /// class's blend instead pulled walkers back (its centring term) and did worse than the
    /// network.
    fn fill_empty(&self, cal: &mut LimbCalibration) {
        if !self.root {
            return;
        }
        let standing = cal.standing_classes();
        for (b, bin) in cal.bins.iter_mut().enumerate().skip(standing) {
            if self.sparse(b) {
                bin.model_weight.fill(0.0);
                bin.velocity_weight.fill(1.0);
            }
        }
    }
}

/// Fits every limb's calibration on the windows of `seqs` (held-out people; every `stride`-th
/// window), each dataset folder weighted equally, with `samples` sampled futures per window for
/// the spread, and sets it on `pred`. `progress(limb, done, total)`.
pub fn fit(
    pred: &mut CvaePredictor,
    seqs: &[&NormSequence],
    stride: usize,
    samples: usize,
    span: Span,
    progress: impl FnMut(&str, usize, usize),
) -> Vec<LimbCalibration> {
    let mut sources = [Source { pred: &mut *pred, seqs: seqs.to_vec() }];
    let out = fit_sources(&mut sources, stride, samples, span, progress);
    pred.set_calibration(Some(out.clone()));
    out
}

/// Windows of people one network has not seen, forecast by that network.
pub struct Source<'a> {
    pub pred: &'a mut CvaePredictor,
    pub seqs: Vec<&'a NormSequence>,
}

/// [`fit`] over several sources: each network forecasts the windows of the people it did not
/// train on (out-of-fold networks of one configuration: the same limbs, past and future
/// frames), and one calibration is fit on them all. The caller checks the configurations
/// agree; the first source's decides the windows.
pub fn fit_sources(
    sources: &mut [Source<'_>],
    stride: usize,
    samples: usize,
    span: Span,
    mut progress: impl FnMut(&str, usize, usize),
) -> Vec<LimbCalibration> {
    let Some(first) = sources.first() else { return vec![] };
    let cfg = first.pred.cfg.clone();
    let (p, f) = (cfg.past_frames, cfg.future_frames);
    let mut out = Vec::new();
    for s in sources.iter_mut() {
        s.pred.set_calibration(None);
    }
    for li in 0..sources[0].pred.limbs.len() {
        let spec = sources[0].pred.limbs[li].spec.clone();
        let fd = spec.frame_dim();
        // (source, sequence, window start)
        let windows: Vec<(usize, &NormSequence, usize)> = sources
            .iter()
            .enumerate()
            .flat_map(|(i, src)| {
                src.seqs
                    .iter()
                    .flat_map(move |s| window_starts(s.len(), p, f).step_by(stride.max(1)).map(move |t| (i, *s, t)))
            })
            .filter(|(_, s, t)| limb_may_train(&spec, s, t - p..t + f))
            .collect();
        let mut per_dataset: BTreeMap<&str, usize> = BTreeMap::new();
        for (_, s, _) in &windows {
            *per_dataset.entry(s.dataset()).or_default() += 1;
        }
        let weight = |s: &NormSequence| 1.0 / per_dataset[s.dataset()] as f64;
        let group = |s: &NormSequence| per_dataset.keys().position(|d| *d == s.dataset()).unwrap_or(0);
        let root = matches!(spec.target, super::config::LimbTarget::Root);
        let mut fit = CalibrationFit::new(f, fd, span, root);
        for (_, s, t) in &windows {
            let past = PastWindow { root_m: &s.root_m[t - p..*t], unit: &s.unit[t - p..*t] };
            let rot = heading(&cfg, &s.unit[t - 1]);
            fit.add_features(&super::features::encode_past(&cfg, &spec, &past, &rot));
        }
        fit.set_edges();
        let total = 2 * windows.len();
        let truth = |s: &NormSequence, t: usize, past: &PastWindow, rot: &nalgebra::Rotation3<f64>| -> Vec<f32> {
            let mut y = encode_future(&cfg, &spec, past, &s.root_m[t..t + f], &s.unit[t..t + f], rot);
            decode_output(&cfg, &spec, past, rot, &mut y);
            y
        };
        for (i, (src, s, t)) in windows.iter().enumerate() {
            let past = PastWindow { root_m: &s.root_m[t - p..*t], unit: &s.unit[t - p..*t] };
            let rot = heading(&cfg, &s.unit[t - 1]);
            let o = sources[*src].pred.limb_output(li, &past, &rot, 0, span.held_pose());
            let walk = walking_speed_m_s(&past, span.velocity_frames, span.walking_frames, cfg.rate_hz);
            fit.add_blend(weight(s), group(s), &o.x, walk, o.last(fd), &o.mean, &truth(s, *t, &past, &rot));
            progress(&spec.name, i + 1, total);
        }
        let blend = fit.blend();
        for (i, (src, s, t)) in windows.iter().enumerate() {
            let past = PastWindow { root_m: &s.root_m[t - p..*t], unit: &s.unit[t - p..*t] };
            let rot = heading(&cfg, &s.unit[t - 1]);
            let mut o = sources[*src].pred.limb_output(li, &past, &rot, samples, span.held_pose());
            let last = o.last(fd).to_vec();
            let walk = walking_speed_m_s(&past, span.velocity_frames, span.walking_frames, cfg.rate_hz);
            if let Some(map) = blend.apply(&o.x, walk, &last, &mut o.mean, &mut o.var, !o.samples.is_empty()) {
                map.apply_rows(&mut o.samples);
            }
            fit.add_spread(weight(s), &o.x, walk, &o.mean, &o.var, &o.samples, &truth(s, *t, &past, &rot));
            progress(&spec.name, windows.len() + i + 1, total);
        }
        out.push(fit.finish());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tests' spans: velocity over 3 frames, no centring, no walking span.
    fn test_span(onset_frames: usize) -> Span {
        Span {
            velocity_frames: 3,
            centre_frames: 0,
            onset_frames,
            walking_frames: 0,
            held_pose_weight: 0.0,
            min_class_windows: MIN_CLASS_WINDOWS,
        }
    }

    #[test]
    fn least_squares_weights_stay_a_convex_blend() {
        // r = 0.5 m exactly (terms orthogonal).
        let g = [[4.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let a = convex_ls(&g, &[2.0, 0.0, 0.0, 0.0]);
        assert!((a[0] - 0.5).abs() < 1e-6 && a[1..].iter().all(|v| v.abs() < 1e-9), "{a:?}");
        // The unconstrained optimum has a negative weight: a subset wins, all weights ≥ 0.
        let g = [[1.0, 0.9, 0.0, 0.0], [0.9, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let a = convex_ls(&g, &[1.0, 0.5, -1.0, 0.0]);
        assert!(a.iter().all(|v| *v >= 0.0) && a[2] == 0.0, "{a:?}");
        // The unconstrained optimum amplifies (r = 1.5 × term 0): the blend stops at weight 1.
        let g = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let a = convex_ls(&g, &[1.5, 0.0, 0.0, 0.0]);
        assert!((a[0] - 1.0).abs() < 1e-6 && a[1..].iter().all(|v| v.abs() < 1e-9), "{a:?}");
        // Two helpful terms whose best weights sum past 1: held at Σ = 1, split by their gain.
        let a = convex_ls(&g, &[0.9, 0.5, 0.0, 0.0]);
        assert!((a[0] - 0.7).abs() < 1e-6 && (a[1] - 0.3).abs() < 1e-6, "{a:?}");
    }

    /// Two datasets in one class: on the first the network is exact, on the second it invents
    /// motion five times the true one. Pooled, the first dataset's gain would buy the second's
    /// loss (weight 1 on the network); weighed by their error ratios, the second is not sacrificed.
    #[test]
    fn a_dataset_the_network_fails_is_not_sacrificed_to_another() {
        let obs = |g: u16, t: [f32; 3], r: [f32; 3]| {
            let mut terms = [[0.0; 3]; TERMS];
            terms[0] = t;
            Obs { w: 1.0, g, terms, r }
        };
        let exact: Vec<Obs> = (0..200).map(|_| obs(0, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0])).collect();
        let inventing: Vec<Obs> =
            (0..200).map(|i| obs(1, [0.0, if i % 2 == 0 { 0.5 } else { -0.5 }, 0.0], [0.1, 0.0, 0.0])).collect();
        assert!((robust_weights(&exact, &[1.0], false)[0] - 1.0).abs() < 1e-6);
        let both: Vec<Obs> = exact.iter().chain(&inventing).copied().collect();
        let a = robust_weights(&both, &[1.0, 1.0], false);
        assert!(a[0] < 0.2, "the network's weight {a:?} costs the second dataset its stillness");
    }

    /// A walking class made by walkers (the network exact on them) with a few standing people's
    /// windows in it, whose small motions the network overshoots. Weighed by their own scale and
    /// reweighted, those few would pull the walkers' forecast to stillness; capped at the
    /// walkers' weight per window, the walkers keep the network.
    #[test]
    fn a_few_standing_windows_do_not_decide_a_walking_class() {
        let obs = |g: u16, t: [f32; 3], r: [f32; 3]| {
            let mut terms = [[0.0; 3]; TERMS];
            terms[0] = t;
            Obs { w: 1e-3, g, terms, r }
        };
        let walkers = (0..1000).map(|_| obs(0, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]));
        let standing = (0..40).map(|i| obs(1, [0.0, if i % 2 == 0 { 0.5 } else { -0.5 }, 0.0], [0.02, 0.0, 0.0]));
        let both: Vec<Obs> = walkers.chain(standing).collect();
        let scale = [1.0, 0.02];
        let (capped, free) = (robust_weights(&both, &scale, true), robust_weights(&both, &scale, false));
        assert!(capped[0] > 0.9, "walkers' network weight {capped:?}");
        assert!(free[0] < 0.5, "uncapped, the standing windows should decide: {free:?}");
    }

    #[test]
    fn walking_people_fall_in_classes_of_their_own() {
        use anticipate_core::skeleton::JOINT_COUNT;
        use nalgebra::Vector3;
        // 1 m/s along x (and a vertical bob, which does not count) at 30 fps.
        let root_m: Vec<Vector3<f64>> =
            (0..30).map(|t| Vector3::new(t as f64 / 30.0, 0.0, 0.05 * (t as f64).sin())).collect();
        let unit = vec![[Vector3::zeros(); JOINT_COUNT]; 30];
        let past = PastWindow { root_m: &root_m, unit: &unit };
        assert!((root_speed_m_s(&past, 20, 30.0) - 1.0).abs() < 1e-9);
        let cal = LimbCalibration {
            speed_edges: vec![0.1],
            roughness_edges: vec![0.5],
            root_speed_edges_m_s: vec![WALKING_M_S],
            ..LimbCalibration::identity(1)
        };
        assert_eq!(cal.classes(), 8);
        let x = vec![0.0f32; 3 * 30];
        assert_eq!(class_of(&x, 3, 0.0, &cal), 0);
        assert_eq!(class_of(&x, 3, 1.0, &cal), 4, "a walker's still limb: the first walking class");
    }

    /// A walk is sustained: with a walking span, a root that stood for most of the past and
    /// moved fast only at its end (a lunge at a table) is not walking, while one that kept
    /// walking is; without one (a file from before it) both are, as they were.
    #[test]
    fn a_lunge_at_a_table_is_not_a_walk() {
        use anticipate_core::skeleton::JOINT_COUNT;
        use nalgebra::Vector3;
        let walk: Vec<Vector3<f64>> = (0..50).map(|t| Vector3::new(0.8 * t as f64 / 30.0, 0.0, 0.0)).collect();
        // Still for 40 frames, then 0.9 m/s for the last 10: 0.3 m.
        let lunge: Vec<Vector3<f64>> =
            (0..50).map(|t| Vector3::new(0.9 * (t.max(39) - 39) as f64 / 30.0, 0.0, 0.0)).collect();
        let unit = vec![[Vector3::zeros(); JOINT_COUNT]; 50];
        let (walk, lunge) = (PastWindow { root_m: &walk, unit: &unit }, PastWindow { root_m: &lunge, unit: &unit });
        let speed = |past: &PastWindow, walking_frames: usize| {
            LimbCalibration { walking_frames, ..LimbCalibration::identity(1) }.walking_speed_m_s(past, 30.0)
        };
        assert!((speed(&walk, 49) - 0.8).abs() < 1e-9 && (speed(&walk, 0) - 0.8).abs() < 1e-9);
        assert!((speed(&lunge, 0) - 0.45).abs() < 1e-9, "over the velocity's 20 frames alone: {}", speed(&lunge, 0));
        let sustained = speed(&lunge, 49);
        assert!((sustained - 0.3 * 30.0 / 49.0).abs() < 1e-9, "{sustained}");
        assert!(speed(&lunge, 0) > WALKING_M_S && sustained < WALKING_M_S);
        // A file from before the walking span reads as 0: the rule it was fit with.
        let mut v =
            serde_json::to_value(LimbCalibration { walking_frames: 49, ..LimbCalibration::identity(1) }).unwrap();
        v.as_object_mut().unwrap().remove("walking_frames");
        assert_eq!(serde_json::from_value::<LimbCalibration>(v).unwrap().walking_frames, 0);
    }

    /// Calibrated on people who never walk, the root's walking classes continue at constant
    /// velocity (a walker keeps walking); another limb's empty classes keep the network.
    #[test]
    fn a_walk_nobody_was_fit_on_continues_at_constant_velocity() {
        let (fd, p, frames) = (3, 6, 2);
        let windows: Vec<Vec<f32>> =
            (0..50).map(|i| (0..p * fd).map(|t| ((i * 7 + t) % 5) as f32 * 0.01).collect()).collect();
        for root in [true, false] {
            let mut fit = CalibrationFit::new(frames, fd, test_span(0), root);
            windows.iter().for_each(|x| fit.add_features(x));
            fit.set_edges();
            for x in &windows {
                let last = &x[(p - 1) * fd..];
                let m: Vec<f32> = (0..frames).flat_map(|_| last.to_vec()).collect();
                fit.add_blend(1.0, 0, x, 0.0, last, &m, &m);
            }
            let cal = fit.finish();
            let standing = cal.bins.len() / WALKING_BINS;
            for b in &cal.bins[standing..] {
                let want = if root { (0.0, 1.0) } else { (1.0, 0.0) };
                assert!(
                    b.model_weight.iter().zip(&b.velocity_weight).all(|(a, v)| (*a, *v) == want),
                    "root {root}: {b:?}"
                );
            }
        }
    }

    /// A walking class that only a few windows reach (people stepping at a table, where the
    /// network and constant velocity both overshoot) is left as an empty one: the root
    /// continues at constant velocity. With enough windows the class is fit.
    #[test]
    fn a_class_of_a_few_windows_is_left_as_an_empty_one() {
        let (fd, p, frames) = (3, 6, 2);
        let standing: Vec<Vec<f32>> =
            (0..400).map(|i| (0..p * fd).map(|t| ((i * 7 + t) % 5) as f32 * 0.01).collect()).collect();
        let walking_weights = |steppers: usize| {
            let mut fit = CalibrationFit::new(frames, fd, test_span(0), true);
            let stepping: Vec<Vec<f32>> =
                (0..steppers).map(|_| (0..p).flat_map(|t| [0.05 * t as f32, 0.0, 0.0]).collect()).collect();
            standing.iter().chain(&stepping).for_each(|x| fit.add_features(x));
            fit.set_edges();
            for x in &standing {
                let last = &x[(p - 1) * fd..];
                let m: Vec<f32> = (0..frames).flat_map(|_| last.to_vec()).collect();
                fit.add_blend(1.0, 0, x, 0.0, last, &m, &m);
            }
            for x in &stepping {
                // Walking speed, but the step ends: the truth holds still, the network goes on.
                let last = &x[(p - 1) * fd..];
                let m: Vec<f32> = (0..frames).flat_map(|k| [last[0] + 0.05 * (k + 1) as f32, 0.0, 0.0]).collect();
                fit.add_blend(1.0, 0, x, 1.0, last, &m, &[last, last].concat());
            }
            let cal = fit.finish();
            let class = cal.bin_of(&stepping[0], fd, 1.0);
            assert!(class >= cal.standing_classes(), "the steppers fall in a walking class");
            (cal.bins[class].model_weight.clone(), cal.bins[class].velocity_weight.clone())
        };
        let (model, velocity) = walking_weights(MIN_CLASS_WINDOWS / 3);
        assert!(model.iter().all(|w| *w == 0.0) && velocity.iter().all(|w| *w == 1.0), "few: {model:?} {velocity:?}");
        let (model, velocity) = walking_weights(MIN_CLASS_WINDOWS + 50);
        assert!(velocity.iter().all(|w| *w < 0.9), "enough windows: fit, not constant velocity {model:?} {velocity:?}");
    }

    /// The onset scales a standing class's whole blend frame by frame (the rest to holding
    /// still) and leaves a walker's as fit.
    #[test]
    fn a_standing_forecast_takes_the_blend_in_over_the_onset() {
        let (fd, p, frames, onset) = (3, 6, 4, 4);
        // Limbs moving at five speeds, half of the people walking; the network exact.
        let rows: Vec<(Vec<f32>, f64)> = (0..400)
            .map(|i| {
                let v = 0.02 * (1 + i % 5) as f32;
                ((0..p).flat_map(|t| [v * t as f32, 0.0, 0.0]).collect(), if i % 2 == 0 { 0.0 } else { 1.0 })
            })
            .collect();
        let fit_with = |onset_frames| {
            let span = test_span(onset_frames);
            let mut fit = CalibrationFit::new(frames, fd, span, false);
            rows.iter().for_each(|(x, _)| fit.add_features(x));
            fit.set_edges();
            for (x, walk) in &rows {
                let (last, v) = (&x[(p - 1) * fd..], x[fd] - x[0]);
                let truth: Vec<f32> = (0..frames).flat_map(|k| [last[0] + v * (k + 1) as f32, 0.0, 0.0]).collect();
                fit.add_blend(1.0, 0, x, *walk, last, &truth, &truth);
            }
            fit.blend()
        };
        let (free, damped) = (fit_with(0), fit_with(onset));
        assert_eq!((free.onset_frames, damped.onset_frames), (0, onset));
        let standing = free.standing_classes();
        for (b, (f, d)) in free.bins.iter().zip(&damped.bins).enumerate() {
            let terms = |x: &BlendBin| {
                [x.model_weight.clone(), x.velocity_weight.clone(), x.smooth_weight.clone(), x.centre_weight.clone()]
            };
            for (wf, wd) in terms(f).iter().zip(&terms(d)) {
                for k in 0..frames {
                    let want = if b < standing { wf[k] * (k + 1) as f64 / onset as f64 } else { wf[k] };
                    assert!((wd[k] - want).abs() < 1e-12, "class {b} frame {k}: {} against {want}", wd[k]);
                }
            }
        }
        // The fit trusted the exact network in a standing and in a walking class.
        let trusted = |r: std::ops::Range<usize>| free.bins[r].iter().any(|b| b.model_weight.iter().all(|w| *w > 0.9));
        assert!(trusted(0..standing) && trusted(standing..free.bins.len()), "{free:?}");
        // Damped, the first frame of a standing class moves a quarter of the network's motion.
        assert!(damped.bins[..standing].iter().all(|b| b.model_weight[0] <= 0.25 + 1e-12));
    }

    /// Windows of one dimension-triple limb: still people whose "model" invents motion, and
    /// walkers whose model is right. The slow class must learn stillness, the fast one trust.
    #[test]
    fn still_people_get_stillness_and_movers_the_model() {
        let (fd, p, frames) = (3, 6, 4);
        let mut fit = CalibrationFit::new(frames, fd, test_span(0), false);
        let mut rng = crate::rng::Rng::new(5);
        let mut rows = Vec::new();
        for i in 0..4000 {
            let moving = i % 2 == 0;
            let v = if moving { 0.1 } else { 0.0 };
            let x: Vec<f32> = (0..p).flat_map(|t| [v * t as f32, 0.0, 0.0]).collect();
            let last = x[(p - 1) * fd..].to_vec();
            let truth: Vec<f32> = (0..frames).flat_map(|k| [last[0] + v * (k + 1) as f32, 0.0, 0.0]).collect();
            let mean: Vec<f32> = (0..frames)
                .flat_map(|k| {
                    let noise = if moving { 0.0 } else { rng.normal() as f32 * 0.1 };
                    [last[0] + v * (k + 1) as f32 + noise, noise, 0.0]
                })
                .collect();
            rows.push((x, last, mean, truth));
        }
        for (x, ..) in &rows {
            fit.add_features(x);
        }
        fit.set_edges();
        for (x, last, mean, truth) in &rows {
            fit.add_blend(1.0, 0, x, 0.0, last, mean, truth);
        }
        let blend = fit.blend();
        let still = &blend.bins[0];
        // The class the moving windows fall in (rows[0] moves; nobody here walks).
        let moving = blend.bin_of(&rows[0].0, fd, 0.0);
        let fast = &blend.bins[moving];
        assert!(fit.obs[moving].iter().all(|o| !o.is_empty()));
        assert!(still.model_weight.iter().all(|a| *a < 0.05), "{still:?}");
        assert!(
            fast.model_weight.iter().zip(&fast.velocity_weight).all(|(a, b)| (a + b - 1.0).abs() < 0.05),
            "{fast:?}"
        );
        for (x, last, mean, truth) in &rows {
            let (mut m, mut var, mut samples) = (mean.clone(), vec![0.01f32; mean.len()], mean.clone());
            if let Some(map) = blend.apply(x, 0.0, last, &mut m, &mut var, true) {
                map.apply_rows(&mut samples);
            }
            fit.add_spread(1.0, x, 0.0, &m, &var, &samples, truth);
        }
        let cal = fit.finish();
        // Applying the whole calibration to a still window holds the last pose.
        let (x, last, mean, truth) = &rows[1];
        let mut m = mean.clone();
        let mut var = vec![1.0; m.len()];
        assert!(cal.apply(x, 0.0, last, &mut m, &mut var, false).is_none(), "no samples, no map");
        assert!(m.iter().zip(truth).all(|(a, b)| (a - b).abs() < 0.02), "{m:?} vs {truth:?}");
        // A mean-only forecast gets the same mean and variance as one with samples, and a
        // sample on the old mean lands on the new one.
        let (mut m2, mut var2, mut on_mean) = (mean.clone(), vec![1.0; m.len()], mean.clone());
        cal.apply(x, 0.0, last, &mut m2, &mut var2, true).expect("a map for the samples").apply_rows(&mut on_mean);
        assert_eq!((&m, &var), (&m2, &var2));
        assert!(on_mean.iter().zip(&m2).all(|(s, m)| (s - m).abs() < 1e-6), "{on_mean:?} vs {m2:?}");
    }
}
