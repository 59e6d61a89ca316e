//! Zone occupancy from a Gaussian forecast (per joint, per frame, diagonal covariance).

use crate::gauss::interval_probability;
use crate::skeleton::JOINT_COUNT;

#[derive(Debug, Clone, PartialEq)]
pub enum Zone {
    /// Axis-aligned box in the world frame.
    Box { min_world_m: [f64; 3], max_world_m: [f64; 3] },
}

impl Zone {
    /// Probability that a point distributed N(mean, diag(var)) lies inside.
    pub fn probability_inside(&self, mean_m: &[f64; 3], var_m2: &[f64; 3]) -> f64 {
        match self {
            Zone::Box { min_world_m, max_world_m } => {
                (0..3).map(|k| interval_probability(mean_m[k], var_m2[k], min_world_m[k], max_world_m[k])).product()
            }
        }
    }
}

/// Per-frame probability that any joint is inside (joints taken as independent within a frame),
/// then over the horizon the largest of those (a frame-wise bound: consecutive frames are
/// strongly correlated, so multiplying across frames would overstate the risk).
/// Returns (probability, earliest frame index whose probability reaches `entry_probability`).
pub fn zone_entry(
    zone: &Zone,
    frames: usize,
    mean_at: impl Fn(usize, usize) -> [f64; 3],
    var_at: impl Fn(usize, usize) -> [f64; 3],
    entry_probability: f64,
) -> (f64, Option<usize>) {
    let mut best = 0.0f64;
    let mut earliest = None;
    for f in 0..frames {
        let none_inside: f64 =
            (0..JOINT_COUNT).map(|j| 1.0 - zone.probability_inside(&mean_at(f, j), &var_at(f, j))).product();
        let p = 1.0 - none_inside;
        best = best.max(p);
        if earliest.is_none() && p >= entry_probability {
            earliest = Some(f);
        }
    }
    (best, earliest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_walking_into_a_box_enters_at_the_right_frame() {
        let zone = Zone::Box { min_world_m: [1.0, -1.0, -1.0], max_world_m: [2.0, 1.0, 1.0] };
        // Joint 7 moves +0.1 m per frame from x = 0; it crosses x = 1 at frame 10.
        let mean = |f: usize, j: usize| if j == 7 { [0.1 * f as f64, 0.0, 0.0] } else { [-5.0, 0.0, 0.0] };
        let (p, first) = zone_entry(&zone, 30, mean, |_, _| [1e-6; 3], 0.5);
        assert!(p > 0.99);
        assert_eq!(first, Some(10));
        let (p, first) = zone_entry(&zone, 5, mean, |_, _| [1e-6; 3], 0.5);
        assert!(p < 1e-6 && first.is_none());
    }
}
