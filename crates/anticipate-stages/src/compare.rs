//! Compare: scores every forecast variant live, the way Fig. 5 scores them offline. Each
//! forecast is held until the true future has arrived on the pose stream (1.67 s later); then
//! its mean per-joint position error at each horizon joins a rolling window per variant and
//! body. The live key is variant `live`; a shadow candidate's is its own name.
//!
//! Forecast frames are matched to poses by the source clock (`source_t_s`), so a replay at any
//! speed and any wall-clock jitter score the same.

use anticipate_core::keys::Source;
use anticipate_core::messages::{CompareBody, CompareMsg, CompareVariant, ForecastMsg, PoseMsg, WireMessage};
use anticipate_core::normalise::{denormalise, BoneLengths};
use anticipate_core::skeleton::{skeleton_from_arrays, Skeleton, JOINT_COUNT};
use nalgebra::Vector3;
use std::collections::{BTreeMap, VecDeque};

/// The horizons reported, milliseconds (Fig. 5 runs to 1660 ms).
pub const HORIZONS_MS: [f64; 6] = [100.0, 200.0, 400.0, 600.0, 1000.0, 1660.0];

/// A forecast waiting for its future: the mean path only.
struct Pending {
    stamp_s: f64,
    source_t_s: f64,
    dt_s: f64,
    frames: usize,
    mean_m: Vec<f32>,
}

/// Scored forecasts of one (variant, body): (stamp, error per horizon, None where the truth
/// was missing).
type Scores = VecDeque<(f64, [Option<f64>; HORIZONS_MS.len()])>;

pub struct Compare {
    window_s: f64,
    /// Each body's recent true poses, world frame, by source time.
    truth: BTreeMap<Source, VecDeque<(f64, Skeleton)>>,
    pending: BTreeMap<(String, Source), VecDeque<Pending>>,
    scores: BTreeMap<(String, Source), Scores>,
    /// The method each variant last reported (its predictor id).
    methods: BTreeMap<String, String>,
    /// Bodies held at most (the stages' bound); a new one past it is not scored.
    max_bodies: usize,
}

/// The variant name of the live key.
pub const LIVE: &str = "live";

impl Compare {
    pub fn new(window_s: f64, max_bodies: usize) -> Self {
        Self {
            window_s,
            truth: BTreeMap::new(),
            pending: BTreeMap::new(),
            scores: BTreeMap::new(),
            methods: BTreeMap::new(),
            max_bodies,
        }
    }

    pub fn on_forecast(&mut self, variant: Option<&str>, f: &ForecastMsg) {
        let variant = variant.unwrap_or(LIVE).to_string();
        let src = f.source();
        if !self.truth.contains_key(&src) && self.truth.len() >= self.max_bodies {
            return;
        }
        self.methods.insert(variant.clone(), f.method.clone());
        let queue = self.pending.entry((variant, src)).or_default();
        queue.push_back(Pending {
            stamp_s: f.stamp_s,
            source_t_s: f.source_t_s,
            dt_s: f.dt_s,
            frames: f.frames,
            mean_m: f.mean_m.clone(),
        });
        // A body whose poses stopped: keep at most two horizons of forecasts.
        while queue.len() > 2 * f.frames.max(1) + 10 {
            queue.pop_front();
        }
    }

    /// A true pose: kept for the forecasts that cover it, and every forecast whose whole
    /// future has now arrived is scored.
    pub fn on_pose(&mut self, p: &PoseMsg) {
        let src = p.source();
        if !self.truth.contains_key(&src) && self.truth.len() >= self.max_bodies {
            return;
        }
        let world = denormalise(
            &Vector3::from(p.root_world_m),
            &skeleton_from_arrays(&p.unit_joints),
            &BoneLengths(p.bone_lengths_m),
        );
        let truth = self.truth.entry(src.clone()).or_default();
        if truth.back().is_some_and(|(t, _)| *t >= p.source_t_s) {
            // A replay that looped (or a repeat): the old future no longer applies.
            truth.clear();
        }
        truth.push_back((p.source_t_s, world));
        while truth.front().is_some_and(|(t, _)| p.source_t_s - t > 4.0) {
            truth.pop_front();
        }
        let truth = &self.truth[&src];
        for ((variant, s), queue) in self.pending.iter_mut().filter(|((_, s), _)| *s == src) {
            while let Some(f) = queue.front() {
                let end_t = f.source_t_s + f.frames as f64 * f.dt_s;
                if end_t > p.source_t_s + 0.5 * f.dt_s {
                    break;
                }
                let f = queue.pop_front().expect("front exists");
                let errors = score(&f, truth);
                self.scores.entry((variant.clone(), s.clone())).or_default().push_back((f.stamp_s, errors));
            }
        }
    }

    /// Drops what is older than the window (scores) or than any future could still be
    /// (bodies gone).
    fn expire(&mut self, now_s: f64) {
        let window = self.window_s;
        for q in self.scores.values_mut() {
            while q.front().is_some_and(|(t, _)| now_s - t > window) {
                q.pop_front();
            }
        }
        self.scores.retain(|_, q| !q.is_empty());
        self.pending.retain(|_, q| q.back().is_some_and(|f| now_s - f.stamp_s < window + 5.0));
        let live: std::collections::BTreeSet<Source> =
            self.pending.keys().map(|(_, s)| s.clone()).chain(self.scores.keys().map(|(_, s)| s.clone())).collect();
        self.truth.retain(|s, _| live.contains(s));
    }

    /// The rolling errors now, per variant and body.
    pub fn report(&mut self, now_s: f64) -> CompareMsg {
        self.expire(now_s);
        let mut variants: BTreeMap<String, CompareVariant> = BTreeMap::new();
        for ((variant, src), q) in &self.scores {
            let v = variants.entry(variant.clone()).or_insert_with(|| CompareVariant {
                variant: variant.clone(),
                method: self.methods.get(variant).cloned().unwrap_or_default(),
                forecasts: 0,
                mpe_m: vec![None; HORIZONS_MS.len()],
                bodies: vec![],
            });
            let mpe = mean_per_horizon(q.iter());
            v.forecasts += q.len();
            v.bodies.push(CompareBody {
                sensor: src.sensor.clone(),
                body: src.body.clone(),
                forecasts: q.len(),
                mpe_m: mpe,
            });
        }
        for v in variants.values_mut() {
            let all = self.scores.iter().filter(|((n, _), _)| *n == v.variant).flat_map(|(_, q)| q.iter());
            v.mpe_m = mean_per_horizon(all);
        }
        CompareMsg {
            stamp_s: now_s,
            window_s: self.window_s,
            horizons_ms: HORIZONS_MS.to_vec(),
            variants: variants.into_values().collect(),
        }
    }
}

fn mean_per_horizon<'a>(rows: impl Iterator<Item = &'a (f64, [Option<f64>; HORIZONS_MS.len()])>) -> Vec<Option<f64>> {
    let mut sum = [0.0; HORIZONS_MS.len()];
    let mut n = [0usize; HORIZONS_MS.len()];
    for (_, e) in rows {
        for (h, v) in e.iter().enumerate() {
            if let Some(v) = v {
                sum[h] += v;
                n[h] += 1;
            }
        }
    }
    (0..HORIZONS_MS.len()).map(|h| (n[h] > 0).then(|| sum[h] / n[h] as f64)).collect()
}

/// Mean per-joint position error of the forecast's mean at each reported horizon, against the
/// true pose at that source time (within half a frame), metres.
fn score(f: &Pending, truth: &VecDeque<(f64, Skeleton)>) -> [Option<f64>; HORIZONS_MS.len()] {
    let mut out = [None; HORIZONS_MS.len()];
    for (h, ms) in HORIZONS_MS.iter().enumerate() {
        let k = ((ms / 1000.0 / f.dt_s).round() as usize).clamp(1, f.frames.max(1)) - 1;
        if k >= f.frames {
            continue;
        }
        let t = f.source_t_s + (k + 1) as f64 * f.dt_s;
        let i = truth.partition_point(|(s, _)| *s < t - 0.5 * f.dt_s);
        let Some((s, pose)) = truth.get(i) else { continue };
        if (s - t).abs() > 0.5 * f.dt_s {
            continue;
        }
        let e: f64 = (0..JOINT_COUNT)
            .map(|j| {
                let at = (k * JOINT_COUNT + j) * 3;
                let m = Vector3::new(f.mean_m[at] as f64, f.mean_m[at + 1] as f64, f.mean_m[at + 2] as f64);
                (m - pose[j]).norm()
            })
            .sum::<f64>()
            / JOINT_COUNT as f64;
        out[h] = Some(e);
    }
    out
}

/// The report as a table, millimetres: one row per variant, then one per variant and body.
pub fn table(m: &CompareMsg) -> String {
    let mut s = format!("MPE (mm) over the last {:.0} s at", m.window_s);
    for h in &m.horizons_ms {
        s.push_str(&format!(" {h:>6.0}"));
    }
    s.push_str(" ms   forecasts\n");
    let cells = |mpe: &[Option<f64>]| -> String {
        mpe.iter().map(|v| v.map_or(format!(" {:>6}", "–"), |v| format!(" {:>6.1}", v * 1000.0))).collect()
    };
    for v in &m.variants {
        let name = format!("{} ({})", v.variant, v.method);
        s.push_str(&format!("{name:<36}{} {:>11}\n", cells(&v.mpe_m), v.forecasts));
        for b in &v.bodies {
            let name = format!("  {}/{}", b.sensor, b.body);
            s.push_str(&format!("{name:<36}{} {:>11}\n", cells(&b.mpe_m), b.forecasts));
        }
    }
    s
}

/// Serves `anticipate compare`: every forecast variant and the poses in, a report every
/// `every_s` printed and published on `anticipate/<site>/compare`, until `stop`.
pub async fn serve_compare(
    session: anticipate_bus::Session,
    keys: anticipate_core::keys::Keys,
    limits: crate::adapter::Limits,
    window_s: f64,
    every_s: f64,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> Result<(), anticipate_bus::BusError> {
    use anticipate_bus::{now_s, put_raw, subscribe, Received};
    use anticipate_core::keys::Stream;

    let forecasts = subscribe(&session, &keys.all_variants(Stream::Forecast)).await?;
    let poses = subscribe(&session, &keys.all(Stream::Pose)).await?;
    let mut c = Compare::new(window_s, limits.max_bodies);
    let mut health = crate::adapter::Health::named("compare", "compare");
    let mut intake_p = crate::adapter::Intake::new(keys.clone(), f64::INFINITY, limits);
    // One intake per variant, the live key's being `None`: each variant's stamps rise on their
    // own (the same frame comes once per variant). Variants past the body bound are not scored.
    let mut intakes: BTreeMap<Option<String>, crate::adapter::Intake> = BTreeMap::new();
    let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(every_s));
    tick.tick().await;
    loop {
        tokio::select! {
            _ = stop.changed() => break,
            _ = tick.tick() => {
                let m = c.report(now_s());
                println!("{}", table(&m));
                if let Err(e) = put_raw(&session, &keys.compare(), m.encode(), &CompareMsg::encoding()).await {
                    tracing::warn!("{e}");
                }
                let idle = intake_p.forget_idle(now_s());
                health.forgot(&idle, limits.forget_after_s);
            }
            r = forecasts.recv_async() => {
                let Ok(s) = r else { break };
                let r = Received::from(s);
                let variant = keys.variant(&r.key).map(str::to_string);
                let shadows = intakes.len() - usize::from(intakes.contains_key(&None));
                if variant.is_some() && !intakes.contains_key(&variant) && shadows >= limits.max_bodies {
                    continue;
                }
                let intake = intakes
                    .entry(variant.clone())
                    .or_insert_with(|| crate::adapter::Intake::new(keys.clone(), f64::INFINITY, limits));
                match intake.accept::<ForecastMsg>(&r, now_s()) {
                    Ok(f) => c.on_forecast(variant.as_deref(), &f),
                    Err((k, detail)) => health.problem(k, detail),
                }
            }
            r = poses.recv_async() => {
                let Ok(s) = r else { break };
                match intake_p.accept::<PoseMsg>(&Received::from(s), now_s()) {
                    Ok(p) => c.on_pose(&p),
                    Err((k, detail)) => health.problem(k, detail),
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use anticipate_core::normalise::normalise;

    /// A body walking along x at 1 m/s: poses and a forecast that is exact (variant a) or
    /// 10 cm off (variant b).
    fn pose(k: u64, dt: f64) -> PoseMsg {
        let x = k as f64 * dt;
        let skel: Skeleton =
            std::array::from_fn(|j| Vector3::new(x + 0.05 * j as f64, 0.1 * j as f64, 1.0 + 0.07 * j as f64));
        let n = normalise(&skel).unwrap();
        PoseMsg {
            stamp_s: 100.0 + x,
            seq: k,
            source_t_s: x,
            sensor: "k".into(),
            body: "b".into(),
            frame: "world".into(),
            root_world_m: [n.root_m.x, n.root_m.y, n.root_m.z],
            unit_joints: std::array::from_fn(|j| [n.unit[j].x, n.unit[j].y, n.unit[j].z]),
            bone_lengths_m: anticipate_core::normalise::bone_lengths(&skel).0,
            confidence: [1.0; JOINT_COUNT],
        }
    }

    fn forecast(k: u64, dt: f64, off_m: f32) -> ForecastMsg {
        let frames = 50;
        let mut mean = Vec::new();
        for f in 0..frames {
            let x = (k + f as u64 + 1) as f64 * dt;
            for j in 0..JOINT_COUNT {
                mean.extend([
                    (x + 0.05 * j as f64) as f32 + off_m,
                    (0.1 * j as f64) as f32,
                    (1.0 + 0.07 * j as f64) as f32,
                ]);
            }
        }
        ForecastMsg {
            stamp_s: 100.0 + k as f64 * dt,
            seq: k,
            source_t_s: k as f64 * dt,
            sensor: "k".into(),
            body: "b".into(),
            frame: "world".into(),
            method: "m".into(),
            dt_s: dt,
            frames,
            mean_m: mean,
            variance_m2: vec![0.0; frames * JOINT_COUNT * 3],
            samples_m: vec![],
        }
    }

    #[test]
    fn each_variant_is_scored_against_the_future_that_arrived() {
        let dt = 1.0 / 30.0;
        let mut c = Compare::new(10.0, 8);
        for k in 0..120 {
            c.on_pose(&pose(k, dt));
            c.on_forecast(None, &forecast(k, dt, 0.0));
            c.on_forecast(Some("b"), &forecast(k, dt, 0.1));
        }
        let m = c.report(100.0 + 120.0 * dt);
        let by: BTreeMap<&str, &CompareVariant> = m.variants.iter().map(|v| (v.variant.as_str(), v)).collect();
        // 120 poses cover the whole future of the first 70 forecasts.
        assert_eq!(by["live"].forecasts, 70, "{m:?}");
        for h in 0..HORIZONS_MS.len() {
            let (a, b) = (by["live"].mpe_m[h].unwrap(), by["b"].mpe_m[h].unwrap());
            assert!(a < 1e-5, "exact forecast scored {a}");
            assert!((b - 0.1).abs() < 1e-5, "10 cm off scored {b}");
        }
        assert_eq!(by["b"].bodies.len(), 1);
        assert!(table(&m).contains("live (m)"));
    }
}
