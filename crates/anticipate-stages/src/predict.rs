//! Predict: a window of each body's last `past_frames` poses → a forecast of `future_frames`
//! (mean, variance, samples) in the world frame, by any [`Predictor`].
//!
//! The window must be a run at the model rate. A short gap (frames lost on a link or router
//! failover, up to `predict.max_gap_s`, on the source clock's grid) is bridged by linear
//! interpolation, so a hiccup does not blank the forecast for a whole window; anything else — a
//! longer gap, a step off the grid (a replay that looped, a lost track) — starts the window
//! afresh, so a forecast never extrapolates across a jump.

use crate::Stage;
use anticipate_core::config::{PredictConfig, PredictMethod, StageKind};
use anticipate_core::frames::WORLD;
use anticipate_core::keys::{Source, Stream};
use anticipate_core::messages::{ForecastMsg, PoseMsg, WireMessage};
use anticipate_core::normalise::BoneLengths;
use anticipate_core::skeleton::{skeleton_from_arrays, Skeleton, JOINT_COUNT};
use anticipate_core::window::SlidingWindow;
use anticipate_model::cvae::CvaePredictor;
use anticipate_model::{Extrapolation, Job, PastWindow, Predictor};
use nalgebra::Vector3;
use std::collections::HashMap;

#[derive(Clone)]
struct BodyState {
    root: SlidingWindow<Vector3<f64>>,
    unit: SlidingWindow<Skeleton>,
    last_seq: u64,
    last_source_t_s: f64,
}

pub struct PredictStage {
    predictor: Box<dyn Predictor>,
    dt_s: f64,
    samples: usize,
    bodies: HashMap<Source, BodyState>,
    max_gap_s: f64,
    seed: u64,
    /// Windows restarted because of a discontinuity.
    pub restarts: u64,
    /// Short gaps bridged by interpolation.
    pub bridged: u64,
    /// FNV-1a of the model's files (`model.json`, the weights), for discovery.
    model_hash: Option<String>,
    /// Publish each queue's mean forecasts on `forecast_mean` before its sampled ones.
    mean_first: bool,
}

/// The predictor `predict.method` names; a CVAE model that is missing, truncated or does not
/// fit the configured windows is an error naming the file or key.
pub fn predictor_from_config(p: &PredictConfig) -> Result<Box<dyn Predictor>, String> {
    Ok(match p.method {
        PredictMethod::Cvae => {
            let m = CvaePredictor::load(&p.model_dir, p.seed).map_err(|e| format!("predict.model_dir: {e}"))?;
            let (mp, mf, mr) = (m.cfg.past_frames, m.cfg.future_frames, m.cfg.rate_hz);
            if mp != p.past_frames || mf != p.future_frames || (mr - p.rate_hz).abs() > 1e-9 {
                return Err(format!(
                    "key `predict`: the model in {} predicts {mf} frames from {mp} at {mr} Hz, the configuration asks {} from {} at {} Hz",
                    p.model_dir.display(), p.future_frames, p.past_frames, p.rate_hz
                ));
            }
            Box::new(m)
        }
        PredictMethod::ConstantVelocity => {
            Box::new(Extrapolation::constant_velocity(p.past_frames, p.future_frames, p.velocity_frames))
        }
        PredictMethod::ZeroVelocity => {
            Box::new(Extrapolation::zero_velocity(p.past_frames, p.future_frames, p.velocity_frames))
        }
    })
}

impl PredictStage {
    pub fn new(predictor: Box<dyn Predictor>, rate_hz: f64, samples: usize) -> Self {
        Self {
            predictor,
            dt_s: 1.0 / rate_hz,
            samples,
            bodies: HashMap::new(),
            max_gap_s: 0.0,
            seed: 0,
            restarts: 0,
            bridged: 0,
            model_hash: None,
            mean_first: false,
        }
    }

    /// Publishes every queue's mean forecasts (no samples) on `forecast_mean` ahead of the
    /// sampled ones (see [`Stage::ahead`]).
    pub fn with_mean_first(mut self, on: bool) -> Self {
        self.mean_first = on;
        self
    }

    /// Bridges gaps of missing frames up to `max_gap_s` (0: never).
    pub fn with_max_gap_s(mut self, max_gap_s: f64) -> Self {
        self.max_gap_s = max_gap_s;
        self
    }

    /// Seeds each forecast's samples from this, the body and the frame's source time, so
    /// replaying a recording gives bit-identical forecasts whatever came before each window.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    pub fn from_config(p: &PredictConfig) -> Result<Self, String> {
        let mut s =
            Self::new(predictor_from_config(p)?, p.rate_hz, p.samples).with_max_gap_s(p.max_gap_s).with_seed(p.seed);
        s.mean_first = p.mean_first;
        if p.method == PredictMethod::Cvae {
            s.model_hash = Some(model_hash(&p.model_dir).map_err(|e| format!("predict.model_dir: {e}"))?);
        }
        Ok(s)
    }
}

/// FNV-1a (64 bit, hex) over the names and bytes of a model directory's files, in name order:
/// two models of one name but other weights differ here.
pub fn model_hash(dir: &std::path::Path) -> Result<String, String> {
    let mut names: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "json" || x == "bpk"))
        .collect();
    names.sort();
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for p in names {
        let bytes = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        for b in name.as_bytes().iter().chain(&bytes) {
            h = (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    Ok(format!("{h:016x}"))
}

/// FNV-1a over the seed, the source and the frame's source time: stable across runs, builds
/// and platforms (std's hasher promises none of that).
fn frame_seed(seed: u64, src: &Source, source_t_s: f64) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let parts: [&[u8]; 5] =
        [&seed.to_le_bytes(), src.sensor.as_bytes(), b"/", src.body.as_bytes(), &source_t_s.to_bits().to_le_bytes()];
    for b in parts.iter().flat_map(|p| p.iter()) {
        h = (h ^ *b as u64).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn flat(frames: &[Skeleton]) -> Vec<f32> {
    frames.iter().flat_map(|f| f.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])).collect()
}

impl PredictStage {
    /// Adds a pose to its body's window; the window when it is full (what a forecast is made
    /// of), with the seed of its samples.
    fn push(&mut self, m: &PoseMsg) -> Option<(Vec<Vector3<f64>>, Vec<Skeleton>, u64)> {
        let past_len = self.predictor.past_frames();
        let src = Source { sensor: m.sensor.clone(), body: m.body.clone() };
        let seed = frame_seed(self.seed, &src, m.source_t_s);
        let dt = self.dt_s;
        let state = self.bodies.entry(src).or_insert_with(|| BodyState {
            root: SlidingWindow::new(past_len),
            unit: SlidingWindow::new(past_len),
            last_seq: m.seq.wrapping_sub(1),
            last_source_t_s: m.source_t_s - dt,
        });
        // Frames since the last one, by seq and by the source clock; both must agree.
        let steps = m.seq.wrapping_sub(state.last_seq);
        let on_grid = steps >= 1 && ((m.source_t_s - state.last_source_t_s) - steps as f64 * dt).abs() < 0.5 * dt;
        let root = Vector3::from(m.root_world_m);
        let unit = skeleton_from_arrays(&m.unit_joints);
        if let (Some(&r0), Some(&u0)) = (state.root.last(), state.unit.last()) {
            if !on_grid || (steps - 1) as f64 * dt > self.max_gap_s + 1e-9 {
                state.root.clear();
                state.unit.clear();
                self.restarts += 1;
            } else if steps > 1 {
                for k in 1..steps {
                    let a = k as f64 / steps as f64;
                    state.root.push(r0.lerp(&root, a));
                    state.unit.push(std::array::from_fn(|j| u0[j].lerp(&unit[j], a)));
                }
                self.bridged += 1;
            }
        }
        state.last_seq = m.seq;
        state.last_source_t_s = m.source_t_s;
        state.root.push(root);
        state.unit.push(unit);
        state.root.is_full().then(|| (state.root.iter().copied().collect(), state.unit.iter().copied().collect(), seed))
    }

    /// Pushes each pose into its body's window and forecasts every window that is full, in one
    /// pass of the predictor: (index of the input, its forecast), in input order.
    fn forecast(&mut self, inputs: &[PoseMsg], samples: usize) -> Vec<(usize, anticipate_model::NormForecast)> {
        let windows: Vec<_> = inputs.iter().enumerate().filter_map(|(i, m)| Some((i, self.push(m)?))).collect();
        let jobs: Vec<Job> = windows
            .iter()
            .map(|(_, (root, unit, seed))| Job { past: PastWindow { root_m: root, unit }, seed: *seed })
            .collect();
        let forecasts = self.predictor.predict_batch(&jobs, samples);
        windows.iter().map(|(i, _)| *i).zip(forecasts).collect()
    }

    fn message(&self, m: PoseMsg, f: &anticipate_model::NormForecast) -> ForecastMsg {
        let mut w = f.to_world(&BoneLengths(m.bone_lengths_m));
        let frames = w.mean_m.len();
        let variance_m2 =
            w.var_m2.iter().flat_map(|f| f.iter().flat_map(|v| [v.x as f32, v.y as f32, v.z as f32])).collect();
        debug_assert!(w.var_m2.iter().all(|f| f.len() == JOINT_COUNT));
        ForecastMsg {
            stamp_s: m.stamp_s,
            seq: m.seq,
            source_t_s: m.source_t_s,
            sensor: m.sensor,
            body: m.body,
            frame: WORLD.into(),
            method: self.predictor.id().to_string(),
            dt_s: self.dt_s,
            frames,
            mean_m: flat(&w.mean_m),
            variance_m2,
            samples_m: std::mem::take(&mut w.samples_m),
        }
    }
}

impl Stage for PredictStage {
    type In = PoseMsg;
    type Out = ForecastMsg;
    const KIND: StageKind = StageKind::Predict;

    fn process(&mut self, m: PoseMsg) -> Result<Option<ForecastMsg>, String> {
        self.process_batch(vec![m]).pop().expect("one input, one result")
    }

    /// Every full window of the batch in one pass of the predictor: the forecast of 30 people
    /// costs one read of the weights, not 30. Windows are taken in arrival order, so two frames
    /// of one body in a batch each get the window they would have got one at a time.
    fn process_batch(&mut self, inputs: Vec<PoseMsg>) -> Vec<Result<Option<ForecastMsg>, String>> {
        let mut forecasts = self.forecast(&inputs, self.samples).into_iter().peekable();
        let mut out = Vec::with_capacity(inputs.len());
        for (i, m) in inputs.into_iter().enumerate() {
            match forecasts.next_if(|(at, _)| *at == i) {
                Some((_, f)) => out.push(Ok(Some(self.message(m, &f)))),
                None => out.push(Ok(None)),
            }
        }
        out
    }

    fn ahead_stream(&self) -> Option<Stream> {
        self.mean_first.then_some(Stream::ForecastMean)
    }

    /// The queue's mean forecasts, each the sampled forecast's mean and variance bit for bit
    /// (the predictors compute a body's mean alike with or without samples; tested), made on
    /// copies of the bodies' windows: the steps then push the same poses for real. Costs a
    /// forecast without samples per body (~1/5 of one with the layout's 10), for an intent that
    /// does not wait for every body's sampled futures.
    fn ahead(&mut self, queued: &[PoseMsg]) -> Vec<ForecastMsg> {
        if !self.mean_first {
            return vec![];
        }
        let saved: Vec<(Source, Option<BodyState>)> = queued
            .iter()
            .map(|m| {
                let src = m.source();
                let state = self.bodies.get(&src).cloned();
                (src, state)
            })
            .collect();
        let counts = (self.restarts, self.bridged);
        let forecasts = self.forecast(queued, 0);
        for (src, state) in saved {
            match state {
                Some(state) => self.bodies.insert(src, state),
                None => self.bodies.remove(&src),
            };
        }
        (self.restarts, self.bridged) = counts;
        forecasts.into_iter().map(|(i, f)| self.message(queued[i].clone(), &f)).collect()
    }

    /// A body's older poses in the queue go into its window, but only its newest is forecast:
    /// when the stage is behind, the forecasts keep up with the people instead of the queue
    /// (and every later stage with them), at a lower rate. The newest forecast is the one it
    /// would have been (tested).
    fn supersede(&mut self, queued: &mut Vec<PoseMsg>) -> u64 {
        let mut superseded = 0;
        crate::keep_newest_per_body(queued, |m| superseded += u64::from(self.push(&m).is_some()));
        superseded
    }

    fn predictor(&self) -> (Option<String>, Option<String>) {
        (Some(self.predictor.id().to_string()), self.model_hash.clone())
    }

    fn forget(&mut self, source: &anticipate_core::keys::Source) {
        self.bodies.remove(source);
    }

    fn bodies(&self) -> Vec<String> {
        self.bodies.keys().map(|s| format!("{}/{}", s.sensor, s.body)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(seq: u64, source_t_s: f64, x: f64) -> PoseMsg {
        let mut unit_joints = [[0.0; 3]; JOINT_COUNT];
        for (j, u) in unit_joints.iter_mut().enumerate() {
            *u = [0.0, 0.0, j as f64];
        }
        PoseMsg {
            stamp_s: 100.0 + seq as f64,
            seq,
            source_t_s,
            sensor: "k".into(),
            body: "b".into(),
            frame: WORLD.into(),
            root_world_m: [x, 0.0, 1.0],
            unit_joints,
            bone_lengths_m: [0.3; JOINT_COUNT],
            confidence: [1.0; JOINT_COUNT],
        }
    }

    #[test]
    fn short_gaps_are_bridged_long_ones_and_jumps_restart_the_window() {
        let dt = 1.0 / 30.0;
        let mut p = PredictStage::new(Box::new(Extrapolation::constant_velocity(5, 3, 2)), 30.0, 0).with_max_gap_s(0.1);
        for k in 0..4 {
            assert!(p.process(pose(k, k as f64 * dt, 0.0)).unwrap().is_none(), "window not full at {k}");
        }
        assert!(p.process(pose(4, 4.0 * dt, 0.0)).unwrap().is_some());
        // Two frames lost (0.067 s ≤ 0.1 s): interpolated, a forecast at once; the velocity over
        // the bridged frames is the step's.
        let f = p.process(pose(7, 7.0 * dt, 0.3)).unwrap().expect("bridged");
        assert_eq!((p.bridged, p.restarts), (1, 0));
        let v_mps = (f.mean_at(1, 0)[0] - f.mean_at(0, 0)[0]) / dt;
        assert!((v_mps - 0.1 / dt).abs() < 1e-3, "{v_mps}");
        // Five lost (0.167 s): restarted.
        assert!(p.process(pose(13, 13.0 * dt, 0.3)).unwrap().is_none());
        assert_eq!(p.restarts, 1);
        for k in 14..18 {
            p.process(pose(k, k as f64 * dt, 0.3)).unwrap();
        }
        // The next seq but the source clock jumped back (a looped replay): restarted.
        assert!(p.process(pose(18, 0.0, 0.3)).unwrap().is_none());
        assert_eq!(p.restarts, 2);
    }

    #[test]
    fn a_batch_gives_every_input_what_it_would_get_alone() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
        let stage = || {
            let m = CvaePredictor::load(&dir, 1).unwrap();
            PredictStage::new(Box::new(m), 30.0, 4).with_seed(7)
        };
        let dt = 1.0 / 30.0;
        // Three bodies on one grid, moving differently; body b lags a frame behind the others.
        let msg = |body: &str, k: u64, speed: f64| {
            let mut m = pose(k, k as f64 * dt, speed * k as f64 * dt);
            m.body = body.into();
            m
        };
        let mut inputs = Vec::new();
        for k in 0..60u64 {
            inputs.push(msg("a", k, 0.5));
            inputs.push(msg("c", k, -0.2));
            if k > 0 {
                inputs.push(msg("b", k - 1, 1.0));
            }
        }
        let mut alone = stage();
        let want: Vec<Option<ForecastMsg>> = inputs.iter().map(|m| alone.process(m.clone()).unwrap()).collect();
        // Batches of every size up to 7, so some hold two frames of one body.
        let mut batched = stage();
        let mut got = Vec::new();
        let mut rest = inputs.as_slice();
        let mut size = 1;
        while !rest.is_empty() {
            let (head, tail) = rest.split_at(size.min(rest.len()));
            got.extend(batched.process_batch(head.to_vec()).into_iter().map(|r| r.unwrap()));
            rest = tail;
            size = size % 7 + 1;
        }
        assert_eq!(got.len(), want.len());
        assert!(want.iter().filter(|f| f.is_some()).count() > 20, "windows never filled");
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g, w, "input {i} ({})", inputs[i].body);
        }

        // Queued in runs of 9 (three frames of each body): each body's newest is served, the
        // older ones only fill windows, and what is served is what it would be one at a time.
        let mut behind = stage();
        let (mut served, mut superseded) = (0, 0);
        for (run, chunk) in inputs.chunks(9).enumerate() {
            let mut queued = chunk.to_vec();
            let skipped = behind.supersede(&mut queued);
            let bodies: std::collections::BTreeSet<&str> = chunk.iter().map(|m| m.body.as_str()).collect();
            assert_eq!(queued.len(), bodies.len(), "run {run}: one input per body is left");
            for (m, f) in queued.iter().zip(behind.process_batch(queued.clone())) {
                let i = inputs.iter().position(|x| x == m).unwrap();
                assert_eq!(f.unwrap(), want[i], "run {run}, input {i} ({})", m.body);
                served += usize::from(want[i].is_some());
            }
            superseded += skipped;
        }
        let made = want.iter().filter(|f| f.is_some()).count();
        assert!(served > 5 && superseded > served as u64, "{served} served, {superseded} superseded");
        assert_eq!(served as u64 + superseded, made as u64, "every full window is served or counted");
    }

    /// The mean forecasts sent ahead are the sampled forecasts' mean and variance bit for bit,
    /// without samples, and leave the stage as they found it: the forecasts after them are the
    /// ones a stage that never sent any makes (windows, gaps bridged and restarts alike).
    #[test]
    fn the_means_sent_ahead_are_the_forecasts_means_and_change_nothing() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/cvae");
        let stage = |mean_first: bool| {
            let m = CvaePredictor::load(&dir, 1).unwrap();
            PredictStage::new(Box::new(m), 30.0, 4).with_seed(3).with_max_gap_s(0.1).with_mean_first(mean_first)
        };
        let dt = 1.0 / 30.0;
        let msg = |body: &str, k: u64, speed: f64| {
            let mut m = pose(k, k as f64 * dt, speed * k as f64 * dt);
            m.body = body.into();
            m
        };
        // Two bodies; a's frames 70–71 lost (bridged), b's source clock jumps back (restarted).
        let mut queues: Vec<Vec<PoseMsg>> = Vec::new();
        for k in 0..90u64 {
            let mut q = vec![msg("b", if k == 60 { 5 } else { k }, -0.3)];
            if !(70..72).contains(&k) {
                q.insert(0, msg("a", k, 0.4));
            }
            queues.push(q);
        }
        queues.push(vec![msg("a", 90, 0.4), msg("a", 91, 0.4), msg("b", 90, -0.3)]);
        let (mut plain, mut ahead) = (stage(false), stage(true));
        assert_eq!((plain.ahead_stream(), ahead.ahead_stream()), (None, Some(Stream::ForecastMean)));
        let mut compared = 0;
        for q in queues {
            assert!(plain.ahead(&q).is_empty());
            let means = ahead.ahead(&q);
            let want: Vec<ForecastMsg> =
                plain.process_batch(q.clone()).into_iter().filter_map(|r| r.unwrap()).collect();
            let got: Vec<ForecastMsg> = ahead.process_batch(q).into_iter().filter_map(|r| r.unwrap()).collect();
            assert_eq!(got, want, "a stage that sent means ahead forecasts otherwise");
            assert_eq!(means.len(), want.len(), "a mean ahead for each forecast");
            for (m, f) in means.iter().zip(&want) {
                assert!(m.samples_m.is_empty() && f.samples_m.len() == 4, "means without samples, forecasts with");
                assert_eq!((&m.mean_m, &m.variance_m2, m.seq, &m.body), (&f.mean_m, &f.variance_m2, f.seq, &f.body));
                compared += 1;
            }
        }
        assert!(compared > 45, "{compared} forecasts compared");
        assert_eq!((ahead.bridged, ahead.restarts), (plain.bridged, plain.restarts));
        assert!(plain.bridged >= 1 && plain.restarts >= 1, "bridged {} restarts {}", plain.bridged, plain.restarts);
    }
}
