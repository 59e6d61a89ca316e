//! The forecast (predict → intent, occupancy): binary, because it is ~50× heavier than the rest.
//!
//! Little-endian layout, version 2 (see `docs/messages.md` for a Python decoder):
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `ANFC` |
//! | 4 | u16 | version (2) |
//! | 6 | u16 | joints J (9) |
//! | 8 | u16 | frames F |
//! | 10 | u16 | samples S |
//! | 12 | f64 | stamp_s |
//! | 20 | f64 | source_t_s |
//! | 28 | u64 | seq |
//! | 36 | f64 | dt_s |
//! | 44 | 4 × (u16 length + UTF-8) | sensor, body, frame, method |
//! | … | f32 × F·J·3 | mean, metres, frame-major then joint then x, y, z |
//! | … | f32 × F·J·3 | variance per axis, m² |
//! | … | f16 × S·F·J·3 | sampled futures, each as its offset from the mean, metres |
//!
//! Version 2 carries the samples as half-precision offsets from the mean: a sample's spread is
//! centimetres to a metre, which half precision holds to 2⁻¹¹ of itself (0.25 mm at 0.5 m), and
//! the forecast of the layout's 10 samples is 38 kB instead of 65 kB, which every hop of a
//! multi-process layout copies (the router once per subscriber). Version 1 (samples as f32
//! positions) still decodes.

use super::binary::{put_str, Reader};
use super::{DecodeError, WireMessage};
use crate::keys::{Source, Stream};
use crate::skeleton::JOINT_COUNT;

pub const MAGIC: &[u8; 4] = b"ANFC";
const SCHEMA: &str = "anticipate/forecast";

#[derive(Debug, Clone, PartialEq)]
pub struct ForecastMsg {
    /// Time of validity of the last observed frame, UNIX seconds; predicted frame k (0-based)
    /// is valid at `stamp_s + (k + 1) · dt_s`.
    pub stamp_s: f64,
    pub seq: u64,
    pub source_t_s: f64,
    pub sensor: String,
    pub body: String,
    /// Frame of all positions: `world`.
    pub frame: String,
    pub method: String,
    pub dt_s: f64,
    pub frames: usize,
    /// `frames · 9 · 3` values, metres.
    pub mean_m: Vec<f32>,
    /// `frames · 9 · 3` values, m² (diagonal covariance per axis).
    pub variance_m2: Vec<f32>,
    /// Sampled futures, each `frames · 9 · 3` values, metres.
    pub samples_m: Vec<Vec<f32>>,
}

impl ForecastMsg {
    pub fn mean_at(&self, frame: usize, joint: usize) -> [f64; 3] {
        at(&self.mean_m, frame, joint)
    }
    pub fn variance_at(&self, frame: usize, joint: usize) -> [f64; 3] {
        at(&self.variance_m2, frame, joint)
    }
    pub fn sample_at(&self, sample: usize, frame: usize, joint: usize) -> [f64; 3] {
        at(&self.samples_m[sample], frame, joint)
    }
    /// The mean path (`None`) or sampled future `Some(i)` as skeletons, world frame.
    pub fn path_m(&self, sample: Option<usize>) -> Vec<crate::skeleton::Skeleton> {
        (0..self.frames)
            .map(|k| {
                crate::skeleton::skeleton_from_fn(|j| {
                    let v = match sample {
                        Some(s) => self.sample_at(s, k, j.index()),
                        None => self.mean_at(k, j.index()),
                    };
                    nalgebra::Vector3::from(v)
                })
            })
            .collect()
    }

    /// Per predicted frame, each bone's capsule radius: the body's grown by `margin`.
    pub fn capsule_radii_m(
        &self,
        margin: &crate::safety::ForecastMargin,
        body_radius_m: f64,
    ) -> Vec<[f64; crate::safety::BONES.len()]> {
        margin.radii_m(body_radius_m, self.frames, |k, j| self.variance_at(k, j).into_iter().fold(0.0, f64::max))
    }

    pub fn horizon_s(&self) -> f64 {
        self.frames as f64 * self.dt_s
    }
}

fn at(v: &[f32], frame: usize, joint: usize) -> [f64; 3] {
    let i = (frame * JOINT_COUNT + joint) * 3;
    [v[i] as f64, v[i + 1] as f64, v[i + 2] as f64]
}

impl WireMessage for ForecastMsg {
    const SCHEMA: &'static str = SCHEMA;
    const VERSION: u16 = 2;
    const STREAM: Stream = Stream::Forecast;

    fn encode(&self) -> Vec<u8> {
        let n = self.frames * JOINT_COUNT * 3;
        let mut out = Vec::with_capacity(64 + 4 * n * 2 + 2 * n * self.samples_m.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&Self::VERSION.to_le_bytes());
        out.extend_from_slice(&(JOINT_COUNT as u16).to_le_bytes());
        out.extend_from_slice(&(self.frames as u16).to_le_bytes());
        out.extend_from_slice(&(self.samples_m.len() as u16).to_le_bytes());
        out.extend_from_slice(&self.stamp_s.to_le_bytes());
        out.extend_from_slice(&self.source_t_s.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.dt_s.to_le_bytes());
        for s in [&self.sensor, &self.body, &self.frame, &self.method] {
            put_str(&mut out, s);
        }
        // Sized first, then filled in place (value by value through `extend` was a tenth of
        // the predict stage's time).
        let grow = |out: &mut Vec<u8>, bytes: usize| {
            let at = out.len();
            out.resize(at + bytes, 0);
            at
        };
        for v in [&self.mean_m, &self.variance_m2] {
            debug_assert_eq!(v.len(), n);
            let at = grow(&mut out, 4 * v.len());
            out[at..].chunks_exact_mut(4).zip(v).for_each(|(b, x)| b.copy_from_slice(&x.to_le_bytes()));
        }
        let (mut offsets, mut halves) = (vec![0.0f32; n], vec![half::f16::ZERO; n]);
        for s in &self.samples_m {
            debug_assert_eq!(s.len(), n);
            offsets.iter_mut().zip(s.iter().zip(&self.mean_m)).for_each(|(o, (x, m))| *o = x - m);
            // Rounded to nearest, ties to even, as `f16::from_f32` (F16C where the CPU has it).
            half::slice::HalfFloatSliceExt::convert_from_f32_slice(&mut halves[..], &offsets);
            let at = grow(&mut out, 2 * n);
            out[at..].chunks_exact_mut(2).zip(&halves).for_each(|(b, h)| b.copy_from_slice(&h.to_bits().to_le_bytes()));
        }
        out
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(SCHEMA, bytes);
        let version = r.header_from(MAGIC, 1, Self::VERSION)?;
        let joints = r.u16("joints")? as usize;
        if joints != JOINT_COUNT {
            return Err(DecodeError::Malformed {
                schema: SCHEMA,
                reason: format!("{joints} joints, expected {JOINT_COUNT}"),
            });
        }
        let frames = r.u16("frames")? as usize;
        let samples = r.u16("samples")? as usize;
        let stamp_s = r.f64("stamp_s")?;
        let source_t_s = r.f64("source_t_s")?;
        let seq = r.u64("seq")?;
        let dt_s = r.f64("dt_s")?;
        let sensor = r.string("sensor")?;
        let body = r.string("body")?;
        let frame = r.string("frame")?;
        let method = r.string("method")?;
        let n = frames * JOINT_COUNT * 3;
        // The header's counts must account for exactly the bytes that follow, checked before
        // anything is allocated for them (65535 empty samples would be 1.5 MB of vectors).
        if frames == 0 {
            return Err(r.malformed("a forecast of 0 frames".into()));
        }
        let sample_bytes = if version == 1 { 4 } else { 2 };
        let expected = 2 * n * 4 + samples * n * sample_bytes;
        if r.bytes.len() - r.at != expected {
            return Err(r.malformed(format!(
                "{frames} frames and {samples} samples need {expected} bytes of values, {} follow",
                r.bytes.len() - r.at
            )));
        }
        let mean_m = r.f32s(n, "mean")?;
        let variance_m2 = r.f32s(n, "variance")?;
        let samples_m = (0..samples)
            .map(|i| match version {
                1 => r.f32s(n, &format!("sample {i}")),
                _ => r.half_offsets(&mean_m, &format!("sample {i}")),
            })
            .collect::<Result<Vec<_>, _>>()?;
        r.finish()?;
        Ok(Self { stamp_s, seq, source_t_s, sensor, body, frame, method, dt_s, frames, mean_m, variance_m2, samples_m })
    }

    fn encoding() -> String {
        format!("application/octet-stream;{SCHEMA}/v{}", Self::VERSION)
    }
    fn source(&self) -> Source {
        Source { sensor: self.sensor.clone(), body: self.body.clone() }
    }
    fn stamp_s(&self) -> f64 {
        self.stamp_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ForecastMsg {
        let frames = 3;
        let n = frames * JOINT_COUNT * 3;
        ForecastMsg {
            stamp_s: 10.0,
            seq: 42,
            source_t_s: 1.4,
            sensor: "k0".into(),
            body: "b0".into(),
            frame: "world".into(),
            method: "constant_velocity".into(),
            dt_s: 1.0 / 30.0,
            frames,
            mean_m: (0..n).map(|i| i as f32 * 0.01).collect(),
            variance_m2: vec![0.001; n],
            samples_m: vec![vec![0.5; n]; 2],
        }
    }

    /// Version 1's encoding (samples as f32 positions), as an older predictor wrote it.
    fn encode_v1(m: &ForecastMsg) -> Vec<u8> {
        let mut b = m.encode();
        b[4..6].copy_from_slice(&1u16.to_le_bytes());
        let n = m.frames * JOINT_COUNT * 3;
        b.truncate(b.len() - 2 * n * m.samples_m.len());
        for s in &m.samples_m {
            s.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
        }
        b
    }

    #[test]
    fn round_trip() {
        let mut m = sample();
        let b = m.encode();
        assert_eq!(&b[..4], MAGIC);
        let n = m.frames * JOINT_COUNT * 3;
        assert_eq!(b.len(), 44 + 4 * 2 + "k0b0worldconstant_velocity".len() + 4 * n * 2 + 2 * n * 2);
        let d = ForecastMsg::decode(&b).unwrap();
        // The samples come back within half precision of their offset from the mean…
        for (s, t) in d.samples_m.iter().zip(&m.samples_m) {
            for ((x, y), mean) in s.iter().zip(t).zip(&m.mean_m) {
                assert!((x - y).abs() <= (y - mean).abs() * 2f32.powi(-11) + 1e-7, "{x} for {y}");
            }
        }
        // …and the rest exactly; a version 1 payload decodes to its f32 samples as they were.
        m.samples_m.clone_from(&d.samples_m);
        assert_eq!(d, m);
        let old = sample();
        assert_eq!(ForecastMsg::decode(&encode_v1(&old)).unwrap(), old);
        // Samples equal to the mean (a body held still) come back exactly.
        let mut still = sample();
        still.samples_m = vec![still.mean_m.clone(); 3];
        assert_eq!(ForecastMsg::decode(&still.encode()).unwrap(), still);
        assert_eq!(m.mean_at(1, 2), [33, 34, 35].map(|i| (i as f32 * 0.01) as f64));
    }

    #[test]
    fn truncated_newer_and_garbage_rejected() {
        let b = sample().encode();
        for cut in [0, 3, 10, 50, b.len() - 1] {
            let e = ForecastMsg::decode(&b[..cut]).unwrap_err();
            assert_eq!(e.kind(), "malformed", "cut {cut}: {e}");
        }
        for version in [0u8, 3] {
            let mut other = b.clone();
            other[4] = version;
            assert_eq!(ForecastMsg::decode(&other).unwrap_err().kind(), "unsupported_version", "v{version}");
        }
        // A version 1 header on a version 2 body: the counts do not account for the bytes.
        let mut relabelled = b.clone();
        relabelled[4] = 1;
        assert_eq!(ForecastMsg::decode(&relabelled).unwrap_err().kind(), "malformed");
        let mut longer = b;
        longer.push(0);
        let e = ForecastMsg::decode(&longer).unwrap_err().to_string();
        assert!(e.contains("bytes of values") && e.contains("follow"), "{e}");
    }
}
