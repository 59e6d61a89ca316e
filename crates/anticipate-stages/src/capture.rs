//! Capture: replays a recording (one body id per person) as skeleton messages at the model rate.

use anticipate_core::frames::sensor_frame;
use anticipate_core::messages::SkeletonMsg;
use anticipate_core::skeleton::skeleton_to_arrays;
use anticipate_data::resample::{resample, Segment, DEFAULT_MAX_GAP_S};
use anticipate_data::Recording;

struct Person {
    body: String,
    segments: Vec<Segment>,
}

pub struct CaptureStage {
    sensor: String,
    frame: String,
    rate_hz: f64,
    looping: bool,
    persons: Vec<Person>,
    first_index: i64,
    /// Grid frames in one pass of the recording.
    length: u64,
    tick: u64,
}

impl CaptureStage {
    /// Person `i` of the recording becomes body `b<i>`.
    pub fn new(recording: &Recording, sensor: &str, rate_hz: f64, looping: bool) -> Result<Self, String> {
        let persons: Vec<Person> = recording
            .tracks
            .iter()
            .enumerate()
            .map(|(i, t)| Person { body: format!("b{i}"), segments: resample(t, rate_hz, DEFAULT_MAX_GAP_S) })
            .collect();
        let indices = persons
            .iter()
            .flat_map(|p| p.segments.iter())
            .flat_map(|s| [s.start_index, s.start_index + s.len() as i64]);
        let (first, end) = indices.fold((i64::MAX, i64::MIN), |(a, b), i| (a.min(i), b.max(i)));
        if first >= end {
            return Err(format!("recording `{}` has no frames at {rate_hz} Hz", recording.name));
        }
        Ok(Self {
            sensor: sensor.to_string(),
            frame: sensor_frame(sensor),
            rate_hz,
            looping,
            persons,
            first_index: first,
            length: (end - first) as u64,
            tick: 0,
        })
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    pub fn bodies(&self) -> Vec<String> {
        self.persons.iter().map(|p| p.body.clone()).collect()
    }

    /// Frames in one pass.
    pub fn length(&self) -> u64 {
        self.length
    }

    /// The next tick's skeletons (one per person visible at that frame), stamped `now_s`;
    /// `None` once a non-looping recording has ended.
    pub fn step(&mut self, now_s: f64) -> Option<Vec<SkeletonMsg>> {
        if !self.looping && self.tick >= self.length {
            return None;
        }
        let k = self.first_index + (self.tick % self.length) as i64;
        let seq = self.tick;
        self.tick += 1;
        let mut out = Vec::new();
        for p in &self.persons {
            let Some(seg) = p.segments.iter().find(|s| k >= s.start_index && k < s.start_index + s.len() as i64) else {
                continue;
            };
            let i = (k - seg.start_index) as usize;
            out.push(SkeletonMsg {
                stamp_s: now_s,
                seq,
                source_t_s: seg.t_s[i],
                sensor: self.sensor.clone(),
                body: p.body.clone(),
                frame: self.frame.clone(),
                joints_m: skeleton_to_arrays(&seg.frames[i]),
                confidence: seg.confidence[i],
            });
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replays_every_frame_then_loops_or_stops() {
        let rec = anticipate_data::embedded::recording("mocapbank-bend").unwrap();
        let mut c = CaptureStage::new(&rec, "k0", 30.0, false).unwrap();
        let n = c.length();
        assert!((454..=456).contains(&n), "{n}");
        let first = c.step(1.0).unwrap();
        assert_eq!(first.len(), 1);
        assert_eq!((first[0].seq, first[0].body.as_str(), first[0].frame.as_str()), (0, "b0", "sensor/k0"));
        for _ in 1..n {
            assert!(c.step(1.0).is_some());
        }
        assert!(c.step(1.0).is_none());
        let mut l = CaptureStage::new(&rec, "k0", 30.0, true).unwrap();
        for _ in 0..n {
            l.step(0.0);
        }
        let again = l.step(0.0).unwrap();
        assert_eq!(again[0].seq, n);
        assert_eq!(again[0].source_t_s, first[0].source_t_s);
    }
}
