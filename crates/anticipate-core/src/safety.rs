//! Speed and separation monitoring after ISO/TS 15066 (decision support, not a certified
//! safety function): protective separation distance S_p = S_h + S_r + S_s + C + Z_d + Z_r,
//! the separation between the body's capsules and the robot's, and the resulting state.

use crate::bounds::{Bounds, SKIP_MARGIN_M};
use crate::skeleton::{Joint, Skeleton};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// A capsule: the segment a–b swept by a sphere of `radius_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capsule {
    pub a_world_m: [f64; 3],
    pub b_world_m: [f64; 3],
    pub radius_m: f64,
}

/// Bones of the model skeleton as capsule axes.
pub const BONES: [(Joint, Joint); 8] = [
    (Joint::Root, Joint::Spine),
    (Joint::Spine, Joint::Neck),
    (Joint::Neck, Joint::RShoulder),
    (Joint::Neck, Joint::LShoulder),
    (Joint::RShoulder, Joint::RElbow),
    (Joint::LShoulder, Joint::LElbow),
    (Joint::RElbow, Joint::RHand),
    (Joint::LElbow, Joint::LHand),
];

/// Which standard deviation of a forecast grows a bone's capsule: its own (the larger of its two
/// joints') or the frame's most uncertain joint's (wider: a hand's σ then grows the spine too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MarginOf {
    Bone,
    Frame,
}

/// How far a forecast body's capsules reach: the body radius plus `sigmas` standard deviations
/// of the forecast at that frame (σ² the largest variance along any axis). What occupancy and
/// the voxel grid sweep over the sampled futures: the samples carry the spread of the futures,
/// the margin the model's own uncertainty about each of them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForecastMargin {
    pub sigmas: f64,
    pub of: MarginOf,
}

impl Default for ForecastMargin {
    /// Each bone's 1σ: on held-out people (`eval occupancy`) the samples so grown cover 99.2–99.8 %
    /// of the truly occupied voxels at 1/13–1/63 of the 1.6 m/s bound's volume.
    fn default() -> Self {
        Self { sigmas: 1.0, of: MarginOf::Bone }
    }
}

impl std::fmt::Display for ForecastMargin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.of {
            MarginOf::Bone => write!(f, "each bone's {}σ", self.sigmas),
            MarginOf::Frame => write!(f, "the frame's {}σ", self.sigmas),
        }
    }
}

impl ForecastMargin {
    /// Per predicted frame, each bone's (of [`BONES`]) capsule radius. `joint_var_m2(k, j)`: the
    /// largest axis variance of joint j at frame k, m².
    pub fn radii_m(
        &self,
        body_radius_m: f64,
        frames: usize,
        joint_var_m2: impl Fn(usize, usize) -> f64,
    ) -> Vec<[f64; BONES.len()]> {
        (0..frames)
            .map(|k| {
                let frame_m2 = (0..crate::skeleton::JOINT_COUNT).map(|j| joint_var_m2(k, j)).fold(0.0, f64::max);
                BONES.map(|(a, b)| {
                    let var_m2 = match self.of {
                        MarginOf::Bone => joint_var_m2(k, a.index()).max(joint_var_m2(k, b.index())),
                        MarginOf::Frame => frame_m2,
                    };
                    body_radius_m + self.sigmas * var_m2.max(0.0).sqrt()
                })
            })
            .collect()
    }
}

/// Closest distance between segments p0–p1 and q0–q1 (clamped parameters; Ericson, RTCD 5.1.9).
pub fn segment_distance(p0: &Vector3<f64>, p1: &Vector3<f64>, q0: &Vector3<f64>, q1: &Vector3<f64>) -> f64 {
    let (d1, d2, r) = (p1 - p0, q1 - q0, p0 - q0);
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let eps = 1e-12;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Surface-to-surface separation between a skeleton (bones as capsules of `body_radius_m`)
/// and the robot's capsules; negative when they overlap.
pub fn separation_m(body: &Skeleton, body_radius_m: f64, robot: &[Capsule]) -> f64 {
    separation_below_m(body, body_radius_m, &with_bounds(robot), f64::INFINITY)
}

/// Each robot capsule with its axis' box.
fn with_bounds(robot: &[Capsule]) -> Vec<(Capsule, Bounds)> {
    robot
        .iter()
        .map(|c| {
            let mut b = Bounds::EMPTY;
            b.add(&c.a_world_m);
            b.add(&c.b_world_m);
            (*c, b)
        })
        .collect()
}

/// The least of `best` and the body's separation from the robot. A bone whose box is further
/// from a capsule's box than `best` cannot lower it, and its exact distance is not computed.
fn separation_below_m(body: &Skeleton, body_radius_m: f64, robot: &[(Capsule, Bounds)], mut best: f64) -> f64 {
    for (a, b) in BONES {
        let (pa, pb) = (&body[a.index()], &body[b.index()]);
        let bone = Bounds::of([pa, pb]);
        for (c, axis) in robot {
            if bone.distance_m(axis) - body_radius_m - c.radius_m > best + SKIP_MARGIN_M {
                continue;
            }
            let (qa, qb) = (Vector3::from(c.a_world_m), Vector3::from(c.b_world_m));
            best = best.min(segment_distance(pa, pb, &qa, &qb) - body_radius_m - c.radius_m);
        }
    }
    best
}

/// The least [`separation_m`] over many skeletons (a forecast's frames, its sampled futures).
/// A skeleton (then a bone) whose box is further from every robot capsule's box than the best
/// so far cannot improve on it and is skipped: the answer is that of computing every one
/// (tested).
pub fn min_separation_m<'a>(
    bodies: impl IntoIterator<Item = &'a Skeleton>,
    body_radius_m: f64,
    robot: &[Capsule],
) -> f64 {
    let robot = with_bounds(robot);
    let mut best = f64::INFINITY;
    for body in bodies {
        let b = Bounds::of(body);
        let reach_m =
            robot.iter().map(|(c, axis)| b.distance_m(axis) - body_radius_m - c.radius_m).fold(f64::INFINITY, f64::min);
        if reach_m > best + SKIP_MARGIN_M {
            continue;
        }
        best = separation_below_m(body, body_radius_m, &robot, best);
    }
    best
}

/// The terms of S_p that do not depend on the human.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SsmParams {
    pub robot_speed_mps: f64,
    pub reaction_time_s: f64,
    pub stopping_time_s: f64,
    pub stopping_distance_m: f64,
    pub intrusion_m: f64,
    pub human_uncertainty_m: f64,
    pub robot_uncertainty_m: f64,
}

impl SsmParams {
    /// S_p for a human approaching at `human_speed_mps`: S_h = v_h (T_r + T_s), S_r = v_r T_r.
    pub fn protective_distance_m(&self, human_speed_mps: f64) -> f64 {
        human_speed_mps * (self.reaction_time_s + self.stopping_time_s)
            + self.robot_speed_mps * self.reaction_time_s
            + self.stopping_distance_m
            + self.intrusion_m
            + self.human_uncertainty_m
            + self.robot_uncertainty_m
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SafetyState {
    Clear,
    Slow,
    Stop,
}

/// Stop inside S_p, slow down linearly over the next `slow_margin_m`, clear beyond.
pub fn decide(separation_m: f64, protective_m: f64, slow_margin_m: f64) -> (SafetyState, f64) {
    let scale = ((separation_m - protective_m) / slow_margin_m.max(1e-9)).clamp(0.0, 1.0);
    let state = if separation_m < protective_m {
        SafetyState::Stop
    } else if scale < 1.0 {
        SafetyState::Slow
    } else {
        SafetyState::Clear
    };
    (state, scale)
}

/// The human's predicted speed for S_h: the largest joint displacement over the time the robot
/// needs to stop (`over_s` = T_r + T_s, or the horizon if shorter), divided by that time. Over a
/// span rather than frame to frame, so jitter in the forecast does not read as speed.
pub fn predicted_speed_mps(frames: &[Skeleton], dt_s: f64, over_s: f64) -> f64 {
    if frames.len() < 2 {
        return 0.0;
    }
    let k = ((over_s / dt_s).round() as usize).clamp(1, frames.len() - 1);
    let (a, b) = (&frames[0], &frames[k]);
    a.iter().zip(b).map(|(p, q)| (q - p).norm()).fold(0.0, f64::max) / (k as f64 * dt_s)
}

/// The rule for anyone acting on the safety key: act on every message, and treat silence for
/// longer than the deadline as a stop (a dead safety stage, router or link says nothing).
#[derive(Debug, Clone)]
pub struct SilenceWatch {
    deadline_s: f64,
    /// Arrival time (receiver's clock) and decision of the latest message.
    last: Option<(f64, SafetyState, f64)>,
}

impl SilenceWatch {
    pub fn new(deadline_s: f64) -> Self {
        Self { deadline_s, last: None }
    }

    pub fn on_message(&mut self, arrived_s: f64, state: SafetyState, speed_scale: f64) {
        self.last = Some((arrived_s, state, speed_scale));
    }

    /// The state to act on now, its speed scale, and how long the key has been silent when
    /// silence is what decided (`None` while messages arrive in time).
    pub fn decide(&self, now_s: f64) -> (SafetyState, f64, Option<f64>) {
        match self.last {
            Some((t, state, scale)) if now_s - t <= self.deadline_s => (state, scale, None),
            Some((t, ..)) => (SafetyState::Stop, 0.0, Some(now_s - t)),
            None => (SafetyState::Stop, 0.0, Some(f64::INFINITY)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bone_grows_by_its_own_joints_sigma_or_the_frames_widest() {
        // Frame 0: only the right hand uncertain (σ 0.3 m); frame 1: every joint σ 0.1 m.
        let var = |k: usize, j: usize| match (k, j == Joint::RHand.index()) {
            (0, true) => 0.09,
            (0, false) => 0.0,
            _ => 0.01,
        };
        let bone = ForecastMargin { sigmas: 2.0, of: MarginOf::Bone }.radii_m(0.08, 2, var);
        let frame = ForecastMargin { sigmas: 2.0, of: MarginOf::Frame }.radii_m(0.08, 2, var);
        let forearm = BONES.iter().position(|b| *b == (Joint::RElbow, Joint::RHand)).unwrap();
        for (i, r) in bone[0].iter().enumerate() {
            let want = if i == forearm { 0.08 + 0.6 } else { 0.08 };
            assert!((r - want).abs() < 1e-12, "bone {i}: {r} against {want}");
        }
        assert!(frame[0].iter().all(|r| (r - 0.68).abs() < 1e-12), "{:?}", frame[0]);
        assert!(bone[1].iter().chain(&frame[1]).all(|r| (r - 0.28).abs() < 1e-12));
        // Zero sigmas: the body alone.
        let none = ForecastMargin { sigmas: 0.0, of: MarginOf::Frame }.radii_m(0.08, 2, var);
        assert!(none.iter().flatten().all(|r| *r == 0.08));
    }

    #[test]
    fn segment_distances() {
        let v = |x: f64, y: f64, z: f64| Vector3::new(x, y, z);
        assert!(
            (segment_distance(&v(0., 0., 0.), &v(1., 0., 0.), &v(0.5, 1., 0.), &v(0.5, 2., 0.)) - 1.0).abs() < 1e-12
        );
        assert!((segment_distance(&v(0., 0., 0.), &v(1., 0., 0.), &v(2., 0., 0.), &v(3., 0., 0.)) - 1.0).abs() < 1e-12);
        assert!(segment_distance(&v(0., -1., 0.), &v(0., 1., 0.), &v(-1., 0., 0.), &v(1., 0., 0.)) < 1e-12);
        assert!((segment_distance(&v(0., 0., 0.), &v(0., 0., 0.), &v(0., 3., 0.), &v(0., 3., 0.)) - 3.0).abs() < 1e-12);
    }

    #[test]
    fn skipping_far_bodies_gives_the_least_separation_of_all() {
        let robot = [
            Capsule { a_world_m: [1.3, -0.2, 0.7], b_world_m: [1.3, 0.2, 1.3], radius_m: 0.1 },
            Capsule { a_world_m: [-1.0, 1.0, 0.2], b_world_m: [0.0, 1.5, 0.9], radius_m: 0.05 },
        ];
        let mut checked = 0;
        for seed in 0..40 {
            let bodies: Vec<Skeleton> = crate::zones::tests::wandering_samples(seed, 5, 30).concat();
            for robot in [&robot[..1], &robot[..]] {
                // Every bone against every capsule, nothing skipped.
                let all = |b: &Skeleton| {
                    let pairs = BONES.iter().flat_map(|(p, q)| robot.iter().map(move |c| (p, q, c)));
                    pairs
                        .map(|(p, q, c)| {
                            let (qa, qb) = (Vector3::from(c.a_world_m), Vector3::from(c.b_world_m));
                            segment_distance(&b[p.index()], &b[q.index()], &qa, &qb) - 0.05 - c.radius_m
                        })
                        .fold(f64::INFINITY, f64::min)
                };
                let every = bodies.iter().map(all).fold(f64::INFINITY, f64::min);
                assert_eq!(min_separation_m(&bodies, 0.05, robot), every, "seed {seed}");
                assert!(bodies.iter().all(|b| separation_m(b, 0.05, robot) == all(b)), "seed {seed}");
                checked += (every < 0.5) as usize;
            }
        }
        assert!(checked > 10, "{checked}: the bodies come near the robot in too few cases");
        assert_eq!(min_separation_m(&[], 0.05, &robot), f64::INFINITY);
    }

    #[test]
    fn silence_is_stop() {
        let mut w = SilenceWatch::new(0.1);
        assert_eq!(w.decide(0.0).0, SafetyState::Stop, "nothing heard yet");
        w.on_message(1.0, SafetyState::Clear, 1.0);
        assert_eq!(w.decide(1.05), (SafetyState::Clear, 1.0, None));
        let (state, scale, silent) = w.decide(1.2);
        assert_eq!((state, scale), (SafetyState::Stop, 0.0));
        assert!((silent.unwrap() - 0.2).abs() < 1e-9);
        w.on_message(1.21, SafetyState::Slow, 0.4);
        assert_eq!(w.decide(1.22), (SafetyState::Slow, 0.4, None));
    }

    #[test]
    fn ssm_states() {
        let p = SsmParams {
            robot_speed_mps: 1.0,
            reaction_time_s: 0.1,
            stopping_time_s: 0.3,
            stopping_distance_m: 0.1,
            intrusion_m: 0.0,
            human_uncertainty_m: 0.05,
            robot_uncertainty_m: 0.05,
        };
        // 1.6 · 0.4 + 1.0 · 0.1 + 0.1 + 0.1 = 0.94 m
        let sp = p.protective_distance_m(1.6);
        assert!((sp - 0.94).abs() < 1e-12);
        assert_eq!(decide(0.5, sp, 0.5).0, SafetyState::Stop);
        let (s, scale) = decide(sp + 0.25, sp, 0.5);
        assert_eq!(s, SafetyState::Slow);
        assert!((scale - 0.5).abs() < 1e-12);
        assert_eq!(decide(2.0, sp, 0.5), (SafetyState::Clear, 1.0));
    }
}
