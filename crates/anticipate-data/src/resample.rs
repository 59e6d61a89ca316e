//! Resampling irregular recordings onto the model's frame grid.
//!
//! Grid times are `k / rate_hz` on the recording's clock, so tracks of one recording stay aligned
//! frame by frame. Positions are interpolated linearly between the two nearest source frames;
//! a gap longer than `max_gap_s` (tracking lost) is never bridged: it splits the track into
//! segments.

use crate::recording::Track;
use anticipate_core::skeleton::{Skeleton, JOINT_COUNT};

/// Default longest gap to interpolate across: covers NiTE jitter (≤ 54 ms) and a dropped frame
/// at 15 fps (133 ms), not a lost track.
pub const DEFAULT_MAX_GAP_S: f64 = 0.25;

/// A run of frames on the grid: frame `i` is at grid index `start_index + i`.
#[derive(Debug, Clone)]
pub struct Segment {
    pub start_index: i64,
    pub frames: Vec<Skeleton>,
    pub confidence: Vec<[f32; JOINT_COUNT]>,
    /// Source time of each frame, seconds.
    pub t_s: Vec<f64>,
}

impl Segment {
    pub fn len(&self) -> usize {
        self.frames.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

pub fn resample(track: &Track, rate_hz: f64, max_gap_s: f64) -> Vec<Segment> {
    let mut out = Vec::new();
    let n = track.t_s.len();
    let mut run_start = 0;
    for i in 1..=n {
        let split = i == n || track.t_s[i] - track.t_s[i - 1] > max_gap_s;
        if split {
            if let Some(s) = resample_run(track, run_start, i, rate_hz) {
                out.push(s);
            }
            run_start = i;
        }
    }
    out
}

fn resample_run(track: &Track, a: usize, b: usize, rate_hz: f64) -> Option<Segment> {
    let t = &track.t_s[a..b];
    let first = (t[0] * rate_hz - 1e-9).ceil() as i64;
    let last = (t[t.len() - 1] * rate_hz + 1e-9).floor() as i64;
    if last < first {
        return None;
    }
    let mut seg = Segment { start_index: first, frames: vec![], confidence: vec![], t_s: vec![] };
    let mut j = 0; // t[j] <= tk < t[j+1]
    for k in first..=last {
        let tk = k as f64 / rate_hz;
        while j + 1 < t.len() && t[j + 1] <= tk {
            j += 1;
        }
        let (i0, i1) = (a + j, a + (j + 1).min(t.len() - 1));
        let w = if i1 == i0 { 0.0 } else { ((tk - track.t_s[i0]) / (track.t_s[i1] - track.t_s[i0])).clamp(0.0, 1.0) };
        let f0 = &track.frames[i0];
        let f1 = &track.frames[i1];
        seg.frames.push(std::array::from_fn(|q| f0[q] * (1.0 - w) + f1[q] * w));
        let (c0, c1) = (track.confidence[i0], track.confidence[i1]);
        seg.confidence.push(std::array::from_fn(|q| c0[q].min(c1[q])));
        seg.t_s.push(tk);
    }
    Some(seg)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn track(ts: &[f64]) -> Track {
        Track {
            name: "t".into(),
            layout: "model".into(),
            up: crate::layout::UpAxis::Z,
            t_s: ts.to_vec(),
            frames: ts.iter().map(|&t| [Vector3::new(t, 2.0 * t, 0.0); JOINT_COUNT]).collect(),
            confidence: vec![[1.0; JOINT_COUNT]; ts.len()],
        }
    }

    #[test]
    fn irregular_track_is_interpolated_on_the_grid() {
        let tr = track(&[0.0, 0.031, 0.065, 0.094, 0.13]);
        let segs = resample(&tr, 30.0, 0.25);
        assert_eq!(segs.len(), 1);
        let s = &segs[0];
        assert_eq!(s.start_index, 0);
        assert_eq!(s.len(), 4); // 0, 1/30, 2/30, 3/30 (0.1 ≤ 0.13)
        for (i, f) in s.frames.iter().enumerate() {
            let t = i as f64 / 30.0;
            assert!((f[0].x - t).abs() < 1e-12 && (f[0].y - 2.0 * t).abs() < 1e-12);
        }
    }

    #[test]
    fn long_gap_splits_the_track() {
        let tr = track(&[0.0, 0.1, 0.2, 1.0, 1.1]);
        let segs = resample(&tr, 10.0, 0.25);
        assert_eq!(segs.len(), 2);
        assert_eq!((segs[0].start_index, segs[0].len()), (0, 3));
        assert_eq!((segs[1].start_index, segs[1].len()), (10, 2));
    }
}
