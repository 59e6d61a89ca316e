//! Reaching-target inference (paper Sec. III-D, Eq. 6–7).
//!
//! Each target g is a Gaussian N(μ_g, σ_g² I) in the world frame; the forecast gives the joint's
//! predictive N(μ_d,τ, Σ_d,τ) per future frame τ. The score of g is
//! ∏_τ ∫ N(f | μ_g, Σ_g) N(f | μ_d,τ, Σ_d,τ) df = ∏_τ N(μ_g | μ_d,τ, Σ_g + Σ_d,τ),
//! normalised over the targets (equally likely a priori).
//!
//! Which frames τ enter the product is a choice ([`ScoringWindow`]). The paper multiplies all of
//! them, but early in a reach the first ten or so (the next ~330 ms) still sit at the hand's
//! start with a variance of millimetres: they outweigh everything after them, so the target
//! nearest the hand *now* wins. The end of the forecast is where the hand is going; scoring only
//! its last frames is what `anticipate eval reach` picked (see the README's reach results). A
//! product of many frames is also far too sure of itself (a posterior of 1.00 that flips): the
//! log score is divided by a temperature (`intent.temperature`), fit on training reaches so
//! that the probabilities mean what they say.

use crate::gauss::log_normal_diag;
use serde::{Deserialize, Serialize};

/// The forecast frames the posterior scores.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ScoringWindow {
    /// Every frame: the paper's product over the whole horizon.
    All,
    /// The last `frames` frames of the forecast.
    Last { frames: usize },
    /// The frames whose horizon (time after the last observed frame) is in [from_s, to_s].
    Range { from_s: f64, to_s: f64 },
}

impl ScoringWindow {
    /// The frame indices (0-based, frame k is k+1 steps ahead) of a forecast of `n` frames.
    pub fn frames(&self, n: usize, dt_s: f64) -> std::ops::Range<usize> {
        match *self {
            ScoringWindow::All => 0..n,
            ScoringWindow::Last { frames } => n.saturating_sub(frames.max(1))..n,
            ScoringWindow::Range { from_s, to_s } => {
                let first = ((from_s / dt_s).ceil() as usize).saturating_sub(1).min(n);
                let end = ((to_s / dt_s).floor() as usize).min(n).max(first);
                first..end
            }
        }
    }

    /// Parses `all`, `last:K` or `range:FROM-TO` (seconds), the command-line form.
    pub fn parse(s: &str) -> Result<ScoringWindow, String> {
        let bad = || format!("`{s}`: expected `all`, `last:K` (frames) or `range:FROM-TO` (seconds)");
        if s == "all" {
            return Ok(ScoringWindow::All);
        }
        if let Some(k) = s.strip_prefix("last:") {
            let frames: usize = k.parse().map_err(|_| bad())?;
            return if frames == 0 { Err(bad()) } else { Ok(ScoringWindow::Last { frames }) };
        }
        if let Some(r) = s.strip_prefix("range:") {
            let (a, b) = r.split_once('-').ok_or_else(bad)?;
            let (from_s, to_s): (f64, f64) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
            return if from_s >= 0.0 && to_s > from_s { Ok(ScoringWindow::Range { from_s, to_s }) } else { Err(bad()) };
        }
        Err(bad())
    }

    pub fn label(&self) -> String {
        match self {
            ScoringWindow::All => "all".into(),
            ScoringWindow::Last { frames } => format!("last:{frames}"),
            ScoringWindow::Range { from_s, to_s } => format!("range:{from_s}-{to_s}"),
        }
    }
}

/// The window and temperature of the intent posterior (`[intent]` in `pipeline.toml`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scoring {
    pub window: ScoringWindow,
    /// Log scores are divided by this (1: the plain product of Eq. 7).
    pub temperature: f64,
}

impl Scoring {
    /// The paper as written: every frame, no tempering.
    pub const PAPER: Scoring = Scoring { window: ScoringWindow::All, temperature: 1.0 };

    /// Log scores of the targets over this window of a forecast (`dt_s` per frame), tempered.
    pub fn log_scores(&self, mean_m: &[[f64; 3]], var_m2: &[[f64; 3]], dt_s: f64, targets: &[Target]) -> Vec<f64> {
        let r = self.window.frames(mean_m.len(), dt_s);
        let r = if r.is_empty() { mean_m.len().saturating_sub(1)..mean_m.len() } else { r };
        log_scores(&mean_m[r.clone()], &var_m2[r], targets).into_iter().map(|s| s / self.temperature).collect()
    }

    /// The posterior over the targets.
    pub fn posterior(&self, mean_m: &[[f64; 3]], var_m2: &[[f64; 3]], dt_s: f64, targets: &[Target]) -> Vec<f64> {
        posterior(&self.log_scores(mean_m, var_m2, dt_s, targets))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Target {
    pub id: String,
    pub position_world_m: [f64; 3],
    pub sigma_m: f64,
}

/// Log score of each target (unnormalised).
pub fn log_scores(mean_m: &[[f64; 3]], var_m2: &[[f64; 3]], targets: &[Target]) -> Vec<f64> {
    targets
        .iter()
        .map(|g| {
            let s2 = g.sigma_m * g.sigma_m;
            mean_m
                .iter()
                .zip(var_m2)
                .map(|(mu, var)| log_normal_diag(&g.position_world_m, mu, &var.map(|v| v + s2)))
                .sum()
        })
        .collect()
}

/// Normalises log scores into probabilities (log-sum-exp, so long horizons do not underflow).
pub fn posterior(log_scores: &[f64]) -> Vec<f64> {
    let max = log_scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        let n = log_scores.len().max(1) as f64;
        return vec![1.0 / n; log_scores.len()];
    }
    let exps: Vec<f64> = log_scores.iter().map(|s| (s - max).exp()).collect();
    let z: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / z).collect()
}

/// When the most likely target first passed the threshold and has stayed above it since.
#[derive(Debug, Clone, Default)]
pub struct ConfidenceTracker {
    since: Option<(String, f64)>,
}

impl ConfidenceTracker {
    pub fn update(&mut self, top: Option<(&str, f64)>, threshold: f64, stamp_s: f64) -> Option<f64> {
        match top {
            Some((id, p)) if p >= threshold => match &self.since {
                Some((held, t)) if held == id => Some(*t),
                _ => {
                    self.since = Some((id.to_string(), stamp_s));
                    Some(stamp_s)
                }
            },
            _ => {
                self.since = None;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn targets() -> Vec<Target> {
        vec![
            Target { id: "left".into(), position_world_m: [-0.5, 0.0, 1.0], sigma_m: 0.1 },
            Target { id: "right".into(), position_world_m: [0.5, 0.0, 1.0], sigma_m: 0.1 },
        ]
    }

    #[test]
    fn path_towards_a_target_makes_it_likely_and_sums_to_one() {
        let mean: Vec<[f64; 3]> = (0..50).map(|k| [0.01 * k as f64, 0.0, 1.0]).collect();
        let var = vec![[0.01; 3]; 50];
        let p = posterior(&log_scores(&mean, &var, &targets()));
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(p[1] > 0.99, "{p:?}");
    }

    #[test]
    fn wider_forecast_variance_is_less_certain() {
        let mean: Vec<[f64; 3]> = (0..10).map(|_| [0.1, 0.0, 1.0]).collect();
        let sharp = posterior(&log_scores(&mean, &vec![[0.001; 3]; 10], &targets()));
        let wide = posterior(&log_scores(&mean, &vec![[1.0; 3]; 10], &targets()));
        assert!(sharp[1] > wide[1] && wide[1] > 0.5);
    }

    #[test]
    fn far_away_forecast_does_not_underflow() {
        let mean = vec![[100.0, 0.0, 1.0]; 50];
        let p = posterior(&log_scores(&mean, &vec![[1e-4; 3]; 50], &targets()));
        assert!(p.iter().all(|v| v.is_finite()));
        assert!(p[1] > 0.99);
    }

    #[test]
    fn scoring_windows_pick_their_frames() {
        let dt = 1.0 / 30.0;
        assert_eq!(ScoringWindow::All.frames(50, dt), 0..50);
        assert_eq!(ScoringWindow::Last { frames: 10 }.frames(50, dt), 40..50);
        assert_eq!(ScoringWindow::Last { frames: 80 }.frames(50, dt), 0..50);
        // Horizons 1.0..=1.5 s: frames 30..=45 ahead, indices 29..45.
        assert_eq!(ScoringWindow::Range { from_s: 1.0, to_s: 1.5 }.frames(50, dt), 29..45);
        for s in ["all", "last:12", "range:0.5-1.2"] {
            assert_eq!(ScoringWindow::parse(s).unwrap().label(), s);
        }
        assert!(ScoringWindow::parse("last:0").is_err() && ScoringWindow::parse("first:3").is_err());
        assert!(ScoringWindow::parse("range:1.2-0.5").unwrap_err().contains("expected"));
    }

    #[test]
    fn the_end_of_the_forecast_decides_where_the_start_does_not() {
        // The hand rests beside "left" and the forecast leaves for "right" only in its last
        // second: the many early frames (millimetre variance near the start) win the all-frames
        // product for "left"; the end of the forecast says "right". A temperature softens
        // without changing the order.
        let mean: Vec<[f64; 3]> = (0..50).map(|k| [-0.4 + 0.7 * (k as f64 - 30.0).max(0.0) / 19.0, 0.0, 1.0]).collect();
        let var: Vec<[f64; 3]> = (0..50).map(|k| [1e-6 + 1e-4 * k as f64; 3]).collect();
        let dt = 1.0 / 30.0;
        let all = Scoring::PAPER.posterior(&mean, &var, dt, &targets());
        let end = Scoring { window: ScoringWindow::Last { frames: 10 }, temperature: 1.0 };
        let p = end.posterior(&mean, &var, dt, &targets());
        assert!(all[0] > 0.99 && p[1] > 0.99, "{all:?} {p:?}");
        let soft = Scoring { temperature: 20.0, ..end }.posterior(&mean, &var, dt, &targets());
        assert!(soft[1] > 0.5 && soft[1] < p[1], "{soft:?}");
    }

    #[test]
    fn confidence_time_is_kept_while_above_threshold() {
        let mut c = ConfidenceTracker::default();
        assert_eq!(c.update(Some(("a", 0.5)), 0.8, 1.0), None);
        assert_eq!(c.update(Some(("a", 0.9)), 0.8, 2.0), Some(2.0));
        assert_eq!(c.update(Some(("a", 0.95)), 0.8, 3.0), Some(2.0));
        assert_eq!(c.update(Some(("b", 0.95)), 0.8, 4.0), Some(4.0));
        assert_eq!(c.update(Some(("b", 0.2)), 0.8, 5.0), None);
    }
}
