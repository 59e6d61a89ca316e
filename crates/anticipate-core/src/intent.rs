//! Reaching-target inference (paper Sec. III-D, Eq. 6–7).
//!
//! Each target g is a Gaussian N(μ_g, σ_g² I) in the world frame; the forecast gives the joint's
//! predictive N(μ_d,τ, Σ_d,τ) per future frame τ. The score of g is
//! ∏_τ ∫ N(f | μ_g, Σ_g) N(f | μ_d,τ, Σ_d,τ) df = ∏_τ N(μ_g | μ_d,τ, Σ_g + Σ_d,τ),
//! normalised over the targets (equally likely a priori).

use crate::gauss::log_normal_diag;
use serde::Serialize;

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
    fn confidence_time_is_kept_while_above_threshold() {
        let mut c = ConfidenceTracker::default();
        assert_eq!(c.update(Some(("a", 0.5)), 0.8, 1.0), None);
        assert_eq!(c.update(Some(("a", 0.9)), 0.8, 2.0), Some(2.0));
        assert_eq!(c.update(Some(("a", 0.95)), 0.8, 3.0), Some(2.0));
        assert_eq!(c.update(Some(("b", 0.95)), 0.8, 4.0), Some(4.0));
        assert_eq!(c.update(Some(("b", 0.2)), 0.8, 5.0), None);
    }
}
