//! Voxel occupancy over the horizon (voxels → planners): binary, like the forecast.
//!
//! Little-endian layout, version 1:
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | 4 bytes | magic `ANVX` |
//! | 4 | u16 | version (1) |
//! | 6 | u16 × 3 | dims nx, ny, nz |
//! | 12 | f32 | resolution_m |
//! | 16 | f32 × 3 | min corner, world frame, metres |
//! | 28 | f64 | stamp_s |
//! | 36 | u64 | seq |
//! | 44 | f64 | horizon_s |
//! | 52 | 3 × (u16 length + UTF-8) | sensor, body, frame |
//! | … | u8 × nx·ny·nz | probability × 255 that the body occupies the voxel within the horizon; index (ix·ny + iy)·nz + iz |

use super::binary::{put_str, Reader};
use super::{DecodeError, WireMessage};
use crate::keys::{Source, Stream};

pub const MAGIC: &[u8; 4] = b"ANVX";
const SCHEMA: &str = "anticipate/voxels";

#[derive(Debug, Clone, PartialEq)]
pub struct VoxelMsg {
    pub stamp_s: f64,
    pub seq: u64,
    pub sensor: String,
    pub body: String,
    pub frame: String,
    pub horizon_s: f64,
    pub dims: [u16; 3],
    pub resolution_m: f32,
    pub min_world_m: [f32; 3],
    /// Probability × 255 per voxel.
    pub probability_u8: Vec<u8>,
}

impl WireMessage for VoxelMsg {
    const SCHEMA: &'static str = SCHEMA;
    const VERSION: u16 = 1;
    const STREAM: Stream = Stream::Voxels;

    fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(64 + self.probability_u8.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&Self::VERSION.to_le_bytes());
        for d in self.dims {
            out.extend_from_slice(&d.to_le_bytes());
        }
        out.extend_from_slice(&self.resolution_m.to_le_bytes());
        for m in self.min_world_m {
            out.extend_from_slice(&m.to_le_bytes());
        }
        out.extend_from_slice(&self.stamp_s.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.horizon_s.to_le_bytes());
        for s in [&self.sensor, &self.body, &self.frame] {
            put_str(&mut out, s);
        }
        out.extend_from_slice(&self.probability_u8);
        out
    }

    fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        let mut r = Reader::new(SCHEMA, bytes);
        r.header(MAGIC, Self::VERSION)?;
        let dims = [r.u16("nx")?, r.u16("ny")?, r.u16("nz")?];
        let resolution_m = r.f32("resolution_m")?;
        let min_world_m = [r.f32("min x")?, r.f32("min y")?, r.f32("min z")?];
        let stamp_s = r.f64("stamp_s")?;
        let seq = r.u64("seq")?;
        let horizon_s = r.f64("horizon_s")?;
        let sensor = r.string("sensor")?;
        let body = r.string("body")?;
        let frame = r.string("frame")?;
        let n = dims.iter().map(|d| *d as usize).product::<usize>();
        let probability_u8 = r.take(n, "probabilities")?.to_vec();
        r.finish()?;
        Ok(Self { stamp_s, seq, sensor, body, frame, horizon_s, dims, resolution_m, min_world_m, probability_u8 })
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

    #[test]
    fn round_trip_and_rejections() {
        let m = VoxelMsg {
            stamp_s: 3.0,
            seq: 9,
            sensor: "k".into(),
            body: "b".into(),
            frame: "world".into(),
            horizon_s: 1.6,
            dims: [2, 3, 4],
            resolution_m: 0.1,
            min_world_m: [-1.0, -1.0, 0.0],
            probability_u8: (0..24).collect(),
        };
        let b = m.encode();
        assert_eq!(VoxelMsg::decode(&b).unwrap(), m);
        assert_eq!(VoxelMsg::decode(&b[..b.len() - 1]).unwrap_err().kind(), "malformed");
        let mut newer = b.clone();
        newer[4] = 2;
        assert_eq!(VoxelMsg::decode(&newer).unwrap_err().kind(), "unsupported_version");
    }
}
