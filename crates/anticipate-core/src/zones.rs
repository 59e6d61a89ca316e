//! Zone occupancy from a Gaussian forecast (per joint, per frame, diagonal covariance).

use crate::bounds::{Bounds, SKIP_MARGIN_M};
use crate::gauss::interval_probability;
use crate::skeleton::JOINT_COUNT;

#[derive(Debug, Clone, PartialEq)]
pub enum Zone {
    /// Axis-aligned box in the world frame.
    Box {
        min_world_m: [f64; 3],
        max_world_m: [f64; 3],
    },
    /// Vertical cylinder (axis along z) in the world frame.
    Cylinder {
        center_world_m: [f64; 2],
        radius_m: f64,
        z_min_m: f64,
        z_max_m: f64,
    },
    Sphere {
        center_world_m: [f64; 3],
        radius_m: f64,
    },
}

impl Zone {
    /// Probability that a point distributed N(mean, diag(var)) lies inside. Exact for boxes
    /// (per-axis CDFs); for cylinders and spheres, the mean point decides (sampled futures
    /// give them their spread).
    pub fn probability_inside(&self, mean_m: &[f64; 3], var_m2: &[f64; 3]) -> f64 {
        match self {
            Zone::Box { min_world_m, max_world_m } => {
                (0..3).map(|k| interval_probability(mean_m[k], var_m2[k], min_world_m[k], max_world_m[k])).product()
            }
            _ => f64::from(self.distance_m(mean_m) <= 0.0),
        }
    }

    /// Distance from a point to the zone, metres (0 inside).
    pub fn distance_m(&self, p: &[f64; 3]) -> f64 {
        match self {
            Zone::Box { min_world_m, max_world_m } => {
                (0..3).map(|k| (min_world_m[k] - p[k]).max(p[k] - max_world_m[k]).max(0.0).powi(2)).sum::<f64>().sqrt()
            }
            Zone::Cylinder { center_world_m, radius_m, z_min_m, z_max_m } => {
                let radial = ((p[0] - center_world_m[0]).hypot(p[1] - center_world_m[1]) - radius_m).max(0.0);
                let vertical = (z_min_m - p[2]).max(p[2] - z_max_m).max(0.0);
                radial.hypot(vertical)
            }
            Zone::Sphere { center_world_m, radius_m } => {
                let d = (0..3).map(|k| (p[k] - center_world_m[k]).powi(2)).sum::<f64>().sqrt();
                (d - radius_m).max(0.0)
            }
        }
    }

    /// A lower bound on [`Zone::distance_m`] over every point inside `b`: a zone this far from
    /// a body's box is out of reach of all its bones.
    pub fn distance_lower_bound_m(&self, b: &Bounds) -> f64 {
        match self {
            Zone::Box { min_world_m, max_world_m } => {
                b.distance_m(&Bounds { min_m: *min_world_m, max_m: *max_world_m })
            }
            Zone::Cylinder { center_world_m, radius_m, z_min_m, z_max_m } => {
                let radial = (b.horizontal_distance_to_m(center_world_m) - radius_m).max(0.0);
                radial.hypot(b.vertical_gap_m(*z_min_m, *z_max_m))
            }
            Zone::Sphere { center_world_m, radius_m } => (b.distance_to_point_m(center_world_m) - radius_m).max(0.0),
        }
    }

    /// Whether a capsule (segment a–b, `radius_m`) reaches into the zone: points along the axis
    /// every 2 cm, each within its radius of the zone.
    ///
    /// The distance to a zone changes by at most the distance moved, so a point at d > radius
    /// proves the next ⌊(d − radius)/step⌋ − 1 points outside too: they are skipped, not
    /// tested. The answer is the same as testing every point, and a bone far from a zone costs
    /// one test instead of ~20 (this was the occupancy stage's hot loop).
    pub fn capsule_inside(&self, a: &[f64; 3], b: &[f64; 3], radius_m: f64) -> bool {
        let len = (0..3).map(|k| (b[k] - a[k]).powi(2)).sum::<f64>().sqrt();
        let steps = ((len / 0.02).ceil() as usize).max(1);
        let step_m = len / steps as f64;
        let mut i = 0;
        while i <= steps {
            let t = i as f64 / steps as f64;
            let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])];
            let d = self.distance_m(&p);
            if d <= radius_m {
                return true;
            }
            // Points i + k with k·step < d − radius are provably outside (less a hair for
            // rounding, so a point that could touch is always tested).
            let clear = if step_m > 0.0 { ((d - radius_m) / step_m * (1.0 - 1e-9)).floor() } else { 0.0 };
            i += (clear as usize).max(1);
        }
        false
    }
}

/// Over sampled futures (each a list of frames of 9 joints): the fraction of samples in which
/// some bone capsule (bone i of [`BONES`](crate::safety::BONES) at frame k: radius
/// `radius_m(k, i)`) enters the zone within the horizon, and the mean over those samples of the
/// first entry frame.
pub fn zone_entry_sampled(
    zone: &Zone,
    samples: &[Vec<crate::skeleton::Skeleton>],
    radius_m: impl Fn(usize, usize) -> f64,
) -> (f64, Option<f64>) {
    let mut entering = 0usize;
    let mut first_sum = 0.0;
    // A bone's points lie within its joints' box, so a sample (then a frame) whose box is
    // further from the zone than the largest radius is skipped whole: most bodies are far from
    // most zones, and the answer is that of testing every bone (tested).
    let bones = crate::safety::BONES.len();
    let radii: Vec<f64> = (0..samples.iter().map(Vec::len).max().unwrap_or(0))
        .map(|k| (0..bones).map(|i| radius_m(k, i)).fold(0.0, f64::max))
        .collect();
    let largest_m = radii.iter().copied().fold(0.0, f64::max);
    for s in samples {
        if zone.distance_lower_bound_m(&Bounds::of(s.iter().flatten())) > largest_m + SKIP_MARGIN_M {
            continue;
        }
        let first = s.iter().enumerate().position(|(k, f)| {
            if zone.distance_lower_bound_m(&Bounds::of(f)) > radii[k] + SKIP_MARGIN_M {
                return false;
            }
            crate::safety::BONES.iter().enumerate().any(|(i, (a, b))| {
                let (pa, pb) = (f[a.index()], f[b.index()]);
                zone.capsule_inside(&[pa.x, pa.y, pa.z], &[pb.x, pb.y, pb.z], radius_m(k, i))
            })
        });
        if let Some(k) = first {
            entering += 1;
            first_sum += k as f64;
        }
    }
    let n = samples.len().max(1) as f64;
    (entering as f64 / n, (entering > 0).then(|| first_sum / entering as f64))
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
pub(crate) mod tests {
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

    #[test]
    fn shapes_distances_and_capsules() {
        let cyl = Zone::Cylinder { center_world_m: [1.0, 0.0], radius_m: 0.5, z_min_m: 0.0, z_max_m: 2.0 };
        assert_eq!(cyl.distance_m(&[1.2, 0.1, 1.0]), 0.0);
        assert!((cyl.distance_m(&[2.0, 0.0, 1.0]) - 0.5).abs() < 1e-12);
        assert!((cyl.distance_m(&[1.0, 0.0, 3.0]) - 1.0).abs() < 1e-12);
        let sph = Zone::Sphere { center_world_m: [0.0, 0.0, 1.0], radius_m: 0.3 };
        assert!((sph.distance_m(&[0.0, 0.0, 2.0]) - 0.7).abs() < 1e-12);
        // A capsule whose axis passes 0.1 m outside the sphere reaches in with radius 0.12 m.
        assert!(sph.capsule_inside(&[-1.0, 0.4, 1.0], &[1.0, 0.4, 1.0], 0.12));
        assert!(!sph.capsule_inside(&[-1.0, 0.4, 1.0], &[1.0, 0.4, 1.0], 0.08));
    }

    #[test]
    fn sampled_entry_is_the_fraction_of_entering_samples() {
        use nalgebra::Vector3;
        let zone = Zone::Sphere { center_world_m: [2.0, 0.0, 1.0], radius_m: 0.2 };
        // A body along x at height 1 m; in half the samples it walks into the sphere by frame 5.
        let body = |x: f64| -> crate::skeleton::Skeleton {
            std::array::from_fn(|j| Vector3::new(x, 0.0, 0.6 + 0.1 * j as f64))
        };
        let walk: Vec<_> = (0..10).map(|k| body(1.0 + 0.2 * k as f64)).collect();
        let still: Vec<_> = (0..10).map(|_| body(0.0)).collect();
        let (p, first) = zone_entry_sampled(&zone, &[walk.clone(), still.clone(), walk, still], |_, _| 0.05);
        assert!((p - 0.5).abs() < 1e-12);
        assert_eq!(first, Some(4.0));
    }

    /// Random bodies (a skeleton's spread, wandering over a few metres) for the skipping tests.
    pub(crate) fn wandering_samples(seed: u64, samples: usize, frames: usize) -> Vec<Vec<crate::skeleton::Skeleton>> {
        let mut state = seed;
        let mut u = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..samples)
            .map(|_| {
                let (mut x, mut y, z) = (u() * 4.0 - 2.0, u() * 4.0 - 2.0, u() * 0.8);
                (0..frames)
                    .map(|_| {
                        (x, y) = (x + 0.1 * (u() - 0.5), y + 0.1 * (u() - 0.5));
                        std::array::from_fn(|_| {
                            nalgebra::Vector3::new(x + 0.6 * u() - 0.3, y + 0.6 * u() - 0.3, z + u())
                        })
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn skipping_far_samples_and_frames_answers_as_testing_every_bone() {
        let every = |zone: &Zone, samples: &[Vec<crate::skeleton::Skeleton>], r: &dyn Fn(usize, usize) -> f64| {
            let firsts: Vec<usize> = samples
                .iter()
                .filter_map(|s| {
                    s.iter().enumerate().position(|(k, f)| {
                        crate::safety::BONES.iter().enumerate().any(|(i, (a, b))| {
                            let (pa, pb) = (f[a.index()], f[b.index()]);
                            zone.capsule_inside(&[pa.x, pa.y, pa.z], &[pb.x, pb.y, pb.z], r(k, i))
                        })
                    })
                })
                .collect();
            let n = samples.len().max(1) as f64;
            let mean = (!firsts.is_empty()).then(|| firsts.iter().sum::<usize>() as f64 / firsts.len() as f64);
            (firsts.len() as f64 / n, mean)
        };
        let zones = [
            Zone::Box { min_world_m: [0.0, -0.5, 0.0], max_world_m: [0.6, 0.5, 0.35] },
            Zone::Cylinder { center_world_m: [1.3, 0.0], radius_m: 0.4, z_min_m: 0.0, z_max_m: 2.0 },
            Zone::Sphere { center_world_m: [-1.0, 1.0, 1.0], radius_m: 0.3 },
        ];
        let (mut partial, mut runs) = (0, 0);
        for seed in 0..60 {
            let samples = wandering_samples(seed, 10, 30);
            // Radii by frame and bone, so a bone's own radius is what decides.
            let r = |k: usize, i: usize| 0.05 + 0.004 * k as f64 + 0.03 * i as f64;
            for z in &zones {
                let got = zone_entry_sampled(z, &samples, r);
                assert_eq!(got, every(z, &samples, &r), "seed {seed}, {z:?}");
                partial += (got.0 > 0.0 && got.0 < 1.0) as usize;
                runs += 1;
            }
        }
        assert!(partial > runs / 10, "{partial} of {runs} runs with some samples entering and some not");
    }

    #[test]
    fn skipping_along_a_capsule_answers_as_testing_every_point() {
        let every = |z: &Zone, a: &[f64; 3], b: &[f64; 3], r: f64| {
            let len = (0..3).map(|k| (b[k] - a[k]).powi(2)).sum::<f64>().sqrt();
            let steps = ((len / 0.02).ceil() as usize).max(1);
            (0..=steps).any(|i| {
                let t = i as f64 / steps as f64;
                z.distance_m(&[a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])]) <= r
            })
        };
        let zones = [
            Zone::Box { min_world_m: [0.0, 0.0, 0.0], max_world_m: [0.4, 0.3, 0.9] },
            Zone::Cylinder { center_world_m: [1.0, 0.0], radius_m: 0.2, z_min_m: 0.0, z_max_m: 1.5 },
            Zone::Sphere { center_world_m: [0.5, 0.5, 1.0], radius_m: 0.1 },
        ];
        let mut state = 12345u64;
        let mut u = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut hits, mut n) = (0, 0);
        for _ in 0..20000 {
            let a = [u() * 3.0 - 1.0, u() * 3.0 - 1.0, u() * 2.0];
            let d = [u() - 0.5, u() - 0.5, u() - 0.5];
            let b = [a[0] + d[0], a[1] + d[1], a[2] + d[2]];
            let r = u() * 0.3;
            for z in &zones {
                let want = every(z, &a, &b, r);
                assert_eq!(z.capsule_inside(&a, &b, r), want, "{z:?} {a:?} {b:?} {r}");
                hits += want as usize;
                n += 1;
            }
        }
        assert!(hits > n / 50 && hits < n / 2, "{hits} of {n}: the cases do not cover both answers");
    }
}
