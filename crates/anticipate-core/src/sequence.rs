//! A normalised motion sequence: what training and evaluation windows are cut from.

use crate::normalise::BoneLengths;
use crate::skeleton::{Joint, Skeleton};
use nalgebra::Vector3;

/// One continuous run of frames at the model rate, in a z-up world frame, normalised.
#[derive(Debug, Clone)]
pub struct NormSequence {
    /// File (or track) it came from, for reports.
    pub name: String,
    /// Index columns used for splits and labels.
    pub subject: String,
    pub recording: String,
    pub action: String,
    pub root_m: Vec<Vector3<f64>>,
    pub unit: Vec<Skeleton>,
    /// Per-frame bone lengths (the inverse of the normalisation of each frame).
    pub bones: Vec<BoneLengths>,
    /// The frames themselves, world frame, metres.
    pub world_m: Vec<Skeleton>,
    /// Limb models this sequence must not train (e.g. a stand-in arm in NiTE).
    pub exclude_limbs: Vec<String>,
    /// Per frame, whether (right arm, left arm) is a tracker's stand-in pose rather than a
    /// measurement (see [`crate::skeleton::arm_standin`]); empty: none known.
    pub arm_standin: Vec<[bool; 2]>,
}

/// The dataset folder of a qualified name (`<folder>/<recording or subject>`).
pub fn dataset_of(qualified: &str) -> &str {
    qualified.split('/').next().unwrap_or_default()
}

impl NormSequence {
    /// The dataset folder this sequence comes from (its qualified recording's prefix).
    pub fn dataset(&self) -> &str {
        dataset_of(&self.recording)
    }

    /// Whether an arm (0 right, 1 left) is a stand-in anywhere in frames `range`.
    pub fn arm_standin_in(&self, arm: usize, range: std::ops::Range<usize>) -> bool {
        self.arm_standin.get(range).is_some_and(|f| f.iter().any(|a| a[arm]))
    }

    pub fn len(&self) -> usize {
        self.root_m.len()
    }
    pub fn is_empty(&self) -> bool {
        self.root_m.is_empty()
    }
}

/// Left/right joint pairs (a mirror image swaps them).
const MIRROR_PAIRS: [(Joint, Joint); 3] =
    [(Joint::RShoulder, Joint::LShoulder), (Joint::RElbow, Joint::LElbow), (Joint::RHand, Joint::LHand)];

fn mirror_index(j: usize) -> usize {
    for (r, l) in MIRROR_PAIRS {
        if j == r.index() {
            return l.index();
        }
        if j == l.index() {
            return r.index();
        }
    }
    j
}

fn mirror_frame(f: &Skeleton) -> Skeleton {
    std::array::from_fn(|j| {
        let p = f[mirror_index(j)];
        Vector3::new(p.x, -p.y, p.z)
    })
}

impl NormSequence {
    /// The mirror image (the world's y axis negated, the person's left and right swapped): a
    /// right-handed person's motion becomes a left-handed one's, with every label kept true.
    pub fn mirrored(&self) -> NormSequence {
        let swap_limb = |l: &String| match l.as_str() {
            "right_arm" => "left_arm".to_string(),
            "left_arm" => "right_arm".to_string(),
            other => other.to_string(),
        };
        NormSequence {
            name: format!("{} (mirrored)", self.name),
            root_m: self.root_m.iter().map(|r| Vector3::new(r.x, -r.y, r.z)).collect(),
            unit: self.unit.iter().map(mirror_frame).collect(),
            bones: self.bones.iter().map(|b| BoneLengths(std::array::from_fn(|j| b.0[mirror_index(j)]))).collect(),
            world_m: self.world_m.iter().map(mirror_frame).collect(),
            exclude_limbs: self.exclude_limbs.iter().map(swap_limb).collect(),
            arm_standin: self.arm_standin.iter().map(|[r, l]| [*l, *r]).collect(),
            ..self.clone()
        }
    }

    /// The same motion turned by `yaw_rad` about the vertical (z) axis through the origin.
    pub fn rotated(&self, yaw_rad: f64) -> NormSequence {
        self.rotated_about(Vector3::z_axis(), yaw_rad)
    }

    /// The same motion scaled by `factor` about its first root position (a longer or shorter
    /// reach of the same shape; unit limbs are scale-free and stay).
    pub fn scaled(&self, factor: f64) -> NormSequence {
        let Some(&o) = self.root_m.first() else { return self.clone() };
        NormSequence {
            name: format!("{} (×{factor:.2} size)", self.name),
            root_m: self.root_m.iter().map(|p| o + (p - o) * factor).collect(),
            world_m: self.world_m.iter().map(|f| f.map(|p| o + (p - o) * factor)).collect(),
            ..self.clone()
        }
    }

    /// The same motion turned by `angle_rad` about `up` through the origin (data whose
    /// vertical is not z, e.g. a camera frame with y up).
    pub fn rotated_about(&self, up: nalgebra::Unit<Vector3<f64>>, yaw_rad: f64) -> NormSequence {
        let r = nalgebra::Rotation3::from_axis_angle(&up, yaw_rad);
        let turn = |f: &Skeleton| -> Skeleton { f.map(|p| r * p) };
        NormSequence {
            name: format!("{} (yaw {:.0}°)", self.name, yaw_rad.to_degrees()),
            root_m: self.root_m.iter().map(|p| r * p).collect(),
            unit: self.unit.iter().map(turn).collect(),
            world_m: self.world_m.iter().map(turn).collect(),
            ..self.clone()
        }
    }

    /// The same motion played `speed` times as fast, resampled on the same frame grid (linear
    /// interpolation; a stand-in arm in either neighbour frame stays a stand-in).
    pub fn time_scaled(&self, speed: f64) -> NormSequence {
        let n = self.len();
        if n < 2 || speed.is_nan() || speed <= 0.0 {
            return self.clone();
        }
        let m = ((n - 1) as f64 / speed).floor() as usize + 1;
        let at = |i: usize| {
            let t = i as f64 * speed;
            let k = (t.floor() as usize).min(n - 2);
            (k, t - k as f64)
        };
        let lerp3 = |a: &Vector3<f64>, b: &Vector3<f64>, w: f64| a + (b - a) * w;
        let frames = |v: &[Skeleton]| -> Vec<Skeleton> {
            (0..m)
                .map(|i| {
                    let (k, w) = at(i);
                    std::array::from_fn(|j| lerp3(&v[k][j], &v[k + 1][j], w))
                })
                .collect()
        };
        NormSequence {
            name: format!("{} (×{speed:.2})", self.name),
            root_m: (0..m)
                .map(|i| {
                    let (k, w) = at(i);
                    lerp3(&self.root_m[k], &self.root_m[k + 1], w)
                })
                .collect(),
            unit: frames(&self.unit),
            world_m: frames(&self.world_m),
            bones: (0..m)
                .map(|i| {
                    let (k, w) = at(i);
                    BoneLengths(std::array::from_fn(|j| self.bones[k].0[j] * (1.0 - w) + self.bones[k + 1].0[j] * w))
                })
                .collect(),
            arm_standin: if self.arm_standin.len() == n {
                (0..m)
                    .map(|i| {
                        let (k, _) = at(i);
                        let (a, b) = (self.arm_standin[k], self.arm_standin[k + 1]);
                        [a[0] || b[0], a[1] || b[1]]
                    })
                    .collect()
            } else {
                vec![]
            },
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(n: usize) -> NormSequence {
        let frame =
            |i: usize| -> Skeleton { std::array::from_fn(|j| Vector3::new(i as f64, 0.1 * j as f64 + 0.05, 1.0)) };
        NormSequence {
            name: "s".into(),
            subject: "d/p".into(),
            recording: "d/r".into(),
            action: String::new(),
            root_m: (0..n).map(|i| Vector3::new(0.01 * i as f64, 0.5, 1.0)).collect(),
            unit: (0..n).map(frame).collect(),
            bones: vec![BoneLengths(std::array::from_fn(|j| j as f64)); n],
            world_m: (0..n).map(frame).collect(),
            exclude_limbs: vec!["left_arm".into()],
            arm_standin: (0..n).map(|i| [i == 3, false]).collect(),
        }
    }

    #[test]
    fn a_mirror_swaps_sides_and_is_its_own_inverse() {
        let s = seq(5);
        let m = s.mirrored();
        assert_eq!(m.exclude_limbs, ["right_arm"]);
        assert_eq!(m.arm_standin[3], [false, true]);
        let (r, l) = (Joint::RHand.index(), Joint::LHand.index());
        assert_eq!(m.unit[2][r], Vector3::new(s.unit[2][l].x, -s.unit[2][l].y, s.unit[2][l].z));
        assert_eq!(m.bones[0].0[r], s.bones[0].0[l]);
        assert_eq!(m.root_m[1].y, -0.5);
        let back = m.mirrored();
        assert_eq!((back.unit, back.root_m, back.exclude_limbs), (s.unit, s.root_m, s.exclude_limbs));
    }

    #[test]
    fn time_scaling_resamples_the_motion() {
        let s = seq(11);
        let fast = s.time_scaled(1.25);
        assert_eq!(fast.len(), 9);
        assert!((fast.root_m[4].x - 0.05).abs() < 1e-12, "{}", fast.root_m[4].x);
        let slow = s.time_scaled(0.8);
        assert_eq!(slow.len(), 13);
        assert!((slow.unit[5][0].x - 4.0).abs() < 1e-12);
        // Frame 3 of the source is a stand-in: so is every frame that interpolates it.
        assert!(slow.arm_standin.iter().enumerate().all(|(i, a)| a[0] == ((i as f64 * 0.8 - 3.0).abs() < 1.0)));
    }
}
