//! BVH (Biovision hierarchy) import with forward kinematics, mapped into the model joints.
//!
//! Each joint's local transform is its OFFSET plus position channels, then its rotation channels
//! composed in the order they are listed (`Zrotation Xrotation Yrotation` → Rz·Rx·Ry); a joint's
//! world transform is its parent's times its own. BVH carries no unit: centimetres are assumed
//! (the common mocap convention, and the stated unit of the shipped demo take).

use crate::recording::Track;
use crate::DataError;
use anticipate_core::skeleton::{Joint, JOINT_COUNT};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;

pub const CM_TO_M: f64 = 0.01;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Channel {
    Pos(usize),
    Rot(usize),
}

#[derive(Debug, Clone)]
struct BvhJoint {
    name: String,
    parent: Option<usize>,
    offset: Vector3<f64>,
    channels: Vec<Channel>,
}

/// A parsed BVH file.
#[derive(Debug, Clone)]
pub struct Bvh {
    joints: Vec<BvhJoint>,
    pub frame_time_s: f64,
    /// One row of channel values per frame.
    motion: Vec<Vec<f64>>,
}

/// Model joint ← BVH joint names tried in order.
const NAMES: [&[&str]; JOINT_COUNT] = [
    &["Hips", "Hip", "Pelvis"],
    &["Chest2", "Chest", "Spine1", "Spine"],
    &["Neck", "Neck1", "Head"],
    &["RightShoulder", "RightArm"],
    &["LeftShoulder", "LeftArm"],
    &["RightElbow", "RightForeArm"],
    &["LeftElbow", "LeftForeArm"],
    &["RightWrist", "RightHand"],
    &["LeftWrist", "LeftHand"],
];

struct Tokens<'a> {
    items: Vec<(usize, &'a str)>,
    at: usize,
    path: &'a Path,
}

impl<'a> Tokens<'a> {
    fn next(&mut self, what: &str) -> Result<(usize, &'a str), DataError> {
        let t = self.items.get(self.at).copied().ok_or_else(|| {
            let line = self.items.last().map_or(1, |t| t.0);
            DataError::parse(self.path, line, format!("unexpected end of file, expected {what}"))
        })?;
        self.at += 1;
        Ok(t)
    }
    fn expect(&mut self, word: &str) -> Result<usize, DataError> {
        let (line, t) = self.next(word)?;
        if t != word {
            return Err(DataError::parse(self.path, line, format!("expected `{word}`, found `{t}`")));
        }
        Ok(line)
    }
    fn number(&mut self, what: &str) -> Result<f64, DataError> {
        let (line, t) = self.next(what)?;
        t.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| DataError::parse(self.path, line, format!("{what}: `{t}` is not a number")))
    }
}

impl Bvh {
    pub fn parse(text: &str, path: &Path) -> Result<Bvh, DataError> {
        let items: Vec<(usize, &str)> =
            text.lines().enumerate().flat_map(|(i, l)| l.split_whitespace().map(move |w| (i + 1, w))).collect();
        let mut tk = Tokens { items, at: 0, path };
        tk.expect("HIERARCHY")?;
        tk.expect("ROOT")?;
        let mut joints = Vec::new();
        parse_joint(&mut tk, &mut joints, None, 0)?;
        tk.expect("MOTION")?;
        tk.expect("Frames:")?;
        let frames = tk.number("frame count")?;
        if !(frames >= 0.0 && frames.fract() == 0.0) {
            return Err(DataError::content(path, format!("frame count {frames} is not a whole number")));
        }
        let frames = frames as usize;
        tk.expect("Frame")?;
        tk.expect("Time:")?;
        let frame_time_s = tk.number("frame time")?;
        if frame_time_s <= 0.0 {
            return Err(DataError::content(path, "frame time must be positive"));
        }
        let n_channels: usize = joints.iter().map(|j: &BvhJoint| j.channels.len()).sum();
        // The header's count is a claim: never reserve more rows than the tokens left can fill.
        let mut motion = Vec::with_capacity(frames.min(tk.items.len().saturating_sub(tk.at) / n_channels.max(1)));
        for f in 0..frames {
            let mut row = Vec::with_capacity(n_channels);
            for _ in 0..n_channels {
                row.push(tk.number(&format!("frame {f} channel value"))?);
            }
            motion.push(row);
        }
        if let Ok((line, t)) = tk.next("") {
            return Err(DataError::parse(path, line, format!("`{t}` after the {frames} frames the header announces")));
        }
        Ok(Bvh { joints, frame_time_s, motion })
    }

    pub fn frames(&self) -> usize {
        self.motion.len()
    }

    fn joint_index(&self, names: &[&str]) -> Option<usize> {
        names.iter().find_map(|n| self.joints.iter().position(|j| j.name == *n))
    }

    /// World positions of every BVH joint at one frame, in the file's unit.
    fn positions(&self, frame: usize) -> Vec<Vector3<f64>> {
        let row = &self.motion[frame];
        let mut world: Vec<Isometry3<f64>> = Vec::with_capacity(self.joints.len());
        let mut c = 0;
        for j in &self.joints {
            let mut t = j.offset;
            let mut r = UnitQuaternion::identity();
            for ch in &j.channels {
                let v = row[c];
                c += 1;
                match *ch {
                    Channel::Pos(a) => t[a] += v,
                    Channel::Rot(a) => r *= UnitQuaternion::from_axis_angle(&Vector3::ith_axis(a), v.to_radians()),
                }
            }
            let local = Isometry3::from_parts(Translation3::from(t), r);
            world.push(match j.parent {
                Some(p) => world[p] * local,
                None => local,
            });
        }
        world.iter().map(|w| w.translation.vector).collect()
    }
}

/// Deeper nesting than any skeleton has is refused, not recursed into until the stack ends.
const MAX_JOINT_DEPTH: usize = 128;

fn parse_joint(
    tk: &mut Tokens,
    joints: &mut Vec<BvhJoint>,
    parent: Option<usize>,
    depth: usize,
) -> Result<(), DataError> {
    let (line, name) = tk.next("joint name")?;
    if depth > MAX_JOINT_DEPTH {
        return Err(DataError::parse(tk.path, line, format!("joints nested deeper than {MAX_JOINT_DEPTH}")));
    }
    tk.expect("{")?;
    let offset_line = tk.expect("OFFSET")?;
    let _ = offset_line;
    let offset = Vector3::new(tk.number("OFFSET x")?, tk.number("OFFSET y")?, tk.number("OFFSET z")?);
    tk.expect("CHANNELS")?;
    let (line, _) = tk.items.get(tk.at).copied().unwrap_or((0, ""));
    let n = tk.number("channel count")?;
    // Three positions and three rotations at most.
    if !(0.0..=6.0).contains(&n) || n.fract() != 0.0 {
        return Err(DataError::parse(tk.path, line, format!("channel count {n} is not 0 to 6")));
    }
    let n = n as usize;
    let mut channels = Vec::with_capacity(n);
    for _ in 0..n {
        let (line, c) = tk.next("channel")?;
        channels.push(match c {
            "Xposition" => Channel::Pos(0),
            "Yposition" => Channel::Pos(1),
            "Zposition" => Channel::Pos(2),
            "Xrotation" => Channel::Rot(0),
            "Yrotation" => Channel::Rot(1),
            "Zrotation" => Channel::Rot(2),
            other => return Err(DataError::parse(tk.path, line, format!("unknown channel `{other}`"))),
        });
    }
    let me = joints.len();
    joints.push(BvhJoint { name: name.to_string(), parent, offset, channels });
    loop {
        let (line, t) = tk.next("JOINT, End or }")?;
        match t {
            "JOINT" => parse_joint(tk, joints, Some(me), depth + 1)?,
            "End" => {
                tk.expect("Site")?;
                tk.expect("{")?;
                tk.expect("OFFSET")?;
                for a in ["x", "y", "z"] {
                    tk.number(&format!("End Site OFFSET {a}"))?;
                }
                tk.expect("}")?;
            }
            "}" => return Ok(()),
            other => {
                return Err(DataError::parse(tk.path, line, format!("expected JOINT, End or `}}`, found `{other}`")))
            }
        }
    }
}

/// Imports a BVH take as one track in metres (the BVH frame: y up).
pub fn track_from_bvh(text: &str, path: &Path, name: &str) -> Result<Track, DataError> {
    let bvh = Bvh::parse(text, path)?;
    let mut idx = [0usize; JOINT_COUNT];
    for (k, names) in NAMES.iter().enumerate() {
        idx[k] = bvh.joint_index(names).ok_or_else(|| {
            DataError::content(path, format!("no joint for {} (looked for {})", Joint::ALL[k].name(), names.join(", ")))
        })?;
    }
    let frames = (0..bvh.frames())
        .map(|f| {
            let p = bvh.positions(f);
            std::array::from_fn(|k| p[idx[k]] * CM_TO_M)
        })
        .collect::<Vec<_>>();
    let n = frames.len();
    if n == 0 {
        return Err(DataError::content(path, "no frames"));
    }
    Ok(Track {
        name: name.to_string(),
        layout: "bvh".into(),
        up: crate::layout::UpAxis::Y,
        t_s: (0..n).map(|f| f as f64 * bvh.frame_time_s).collect(),
        frames,
        confidence: vec![[1.0; JOINT_COUNT]; n],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_BONES: &str = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n JOINT Arm\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 5 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n1 2 3 0 0 0 0 0 0\n0 0 0 90 0 0 0 0 0\n";

    #[test]
    fn forward_kinematics_rotates_children() {
        let b = Bvh::parse(TWO_BONES, Path::new("t.bvh")).unwrap();
        assert_eq!(b.frames(), 2);
        let p0 = b.positions(0);
        assert!((p0[1] - Vector3::new(1.0, 12.0, 3.0)).norm() < 1e-12);
        // 90° about z at the root turns the +y arm to -x.
        let p1 = b.positions(1);
        assert!((p1[1] - Vector3::new(-10.0, 0.0, 0.0)).norm() < 1e-9, "{:?}", p1[1]);
    }

    #[test]
    fn truncated_motion_names_the_line() {
        let cut = TWO_BONES.trim_end().rsplit_once(' ').unwrap().0;
        let e = Bvh::parse(cut, Path::new("t.bvh")).unwrap_err().to_string();
        assert!(e.starts_with("t.bvh:20:") && e.contains("end of file"), "{e}");
    }
}
