//! Versioned wire messages, one file per message.
//!
//! Robot-facing and light messages are JSON objects with a `schema` and a version `v` beside
//! their fields, so any Zenoh client can read them; the heavy forecast is a compact
//! little-endian binary layout (see `forecast.rs` and `docs/messages.md`). A message of an
//! unknown schema or a version this build does not read is rejected with [`DecodeError`].

mod binary;
mod compare;
mod forecast;
mod health;
mod intent;
mod occupancy;
mod pose;
mod safety;
mod scene;
mod skeleton;
mod stage_info;
mod voxels;

pub use compare::{CompareBody, CompareMsg, CompareVariant};
pub use forecast::ForecastMsg;
pub use health::{Counters, HealthMsg};
pub use intent::{IntentMsg, TargetProbability};
pub use occupancy::{OccupancyMsg, ZoneOccupancy};
pub use pose::PoseMsg;
pub use safety::{BodySafety, SafetyMsg, SpeedSource};
pub use scene::{SceneRobotMsg, SceneTarget, SceneTargetsMsg, SceneVariantMsg, SceneZonesMsg};
pub use skeleton::SkeletonMsg;
pub use stage_info::{Port, StageInfoMsg};
pub use voxels::VoxelMsg;

use crate::keys::{Source, Stream};
use serde::{de::DeserializeOwned, Serialize};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("malformed {schema} message: {reason}")]
    Malformed { schema: &'static str, reason: String },
    #[error("expected a {expected} message, got schema `{found}`")]
    WrongSchema { expected: &'static str, found: String },
    #[error("{schema} version {found} is not supported (this build reads version {supported})")]
    UnsupportedVersion { schema: &'static str, found: u64, supported: u16 },
}

impl DecodeError {
    /// Counter name for health reports.
    pub fn kind(&self) -> &'static str {
        match self {
            DecodeError::Malformed { .. } | DecodeError::WrongSchema { .. } => "malformed",
            DecodeError::UnsupportedVersion { .. } => "unsupported_version",
        }
    }
}

/// A message that travels on one data stream.
pub trait WireMessage: Sized + Clone + Send + 'static {
    const SCHEMA: &'static str;
    const VERSION: u16;
    const STREAM: Stream;
    fn encode(&self) -> Vec<u8>;
    fn decode(bytes: &[u8]) -> Result<Self, DecodeError>;
    /// Zenoh encoding: MIME type with the schema and version as its suffix.
    fn encoding() -> String;
    fn source(&self) -> Source;
    /// Time of validity, seconds since the UNIX epoch (wall clock of the stage that made it).
    fn stamp_s(&self) -> f64;
}

/// An `[f32; N]` field read as JSON numbers that must fit an f32: a larger one would become
/// infinity, which JSON cannot carry back (it encodes as `null`), so it is refused instead.
pub(crate) fn finite_f32s<'de, D: serde::Deserializer<'de>, const N: usize>(d: D) -> Result<[f32; N], D::Error> {
    let wide: Vec<f64> = serde::Deserialize::deserialize(d)?;
    let values: Vec<f32> = wide
        .iter()
        .map(|&x| {
            let y = x as f32;
            if y.is_finite() {
                Ok(y)
            } else {
                Err(serde::de::Error::custom(format!("{x} does not fit a 32-bit float")))
            }
        })
        .collect::<Result<_, _>>()?;
    let n = values.len();
    values.try_into().map_err(|_| serde::de::Error::invalid_length(n, &format!("{N} values").as_str()))
}

pub(crate) fn json_encoding(schema: &str, version: u16) -> String {
    format!("application/json;{schema}/v{version}")
}

pub(crate) fn encode_json<T: Serialize>(schema: &str, version: u16, body: &T) -> Vec<u8> {
    let mut v = serde_json::to_value(body).expect("message types serialise to JSON objects");
    let obj = v.as_object_mut().expect("message types are structs");
    obj.insert("schema".into(), schema.into());
    obj.insert("v".into(), version.into());
    serde_json::to_vec(&v).expect("JSON values serialise")
}

pub(crate) fn decode_json<T: DeserializeOwned>(
    bytes: &[u8],
    schema: &'static str,
    version: u16,
) -> Result<T, DecodeError> {
    let malformed = |reason: String| DecodeError::Malformed { schema, reason };
    let mut v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| malformed(e.to_string()))?;
    let obj = v.as_object_mut().ok_or_else(|| malformed("not a JSON object".into()))?;
    match obj.remove("schema") {
        Some(serde_json::Value::String(s)) if s == schema => {}
        Some(serde_json::Value::String(s)) => return Err(DecodeError::WrongSchema { expected: schema, found: s }),
        _ => return Err(malformed("missing string field `schema`".into())),
    }
    let found =
        obj.remove("v").and_then(|v| v.as_u64()).ok_or_else(|| malformed("missing integer field `v`".into()))?;
    if found != version as u64 {
        return Err(DecodeError::UnsupportedVersion { schema, found, supported: version });
    }
    serde_json::from_value(v).map_err(|e| malformed(e.to_string()))
}

/// Implements [`WireMessage`] for a JSON message struct with `sensor`, `body`, `stamp_s` fields.
macro_rules! json_message {
    ($ty:ty, $schema:literal, $version:literal, $stream:expr) => {
        impl $crate::messages::WireMessage for $ty {
            const SCHEMA: &'static str = $schema;
            const VERSION: u16 = $version;
            const STREAM: $crate::keys::Stream = $stream;
            fn encode(&self) -> Vec<u8> {
                $crate::messages::encode_json(Self::SCHEMA, Self::VERSION, self)
            }
            fn decode(bytes: &[u8]) -> Result<Self, $crate::messages::DecodeError> {
                $crate::messages::decode_json(bytes, Self::SCHEMA, Self::VERSION)
            }
            fn encoding() -> String {
                $crate::messages::json_encoding(Self::SCHEMA, Self::VERSION)
            }
            fn source(&self) -> $crate::keys::Source {
                $crate::keys::Source { sensor: self.sensor.clone(), body: self.body.clone() }
            }
            fn stamp_s(&self) -> f64 {
                self.stamp_s
            }
        }
    };
}
pub(crate) use json_message;

/// The JSON envelope of a message that is not on a data stream (health, safety, scene): its
/// schema and version, `encode`, `encoding` and `parse` (decoding with the version check; the
/// message's own `decode` adds its checks, or is `parse` itself with `decode`).
macro_rules! json_envelope {
    ($ty:ty, $schema:literal, $version:literal) => {
        impl $ty {
            pub const SCHEMA: &'static str = $schema;
            pub const VERSION: u16 = $version;
            pub fn encode(&self) -> Vec<u8> {
                $crate::messages::encode_json(Self::SCHEMA, Self::VERSION, self)
            }
            pub fn encoding() -> String {
                $crate::messages::json_encoding(Self::SCHEMA, Self::VERSION)
            }
            fn parse(bytes: &[u8]) -> Result<Self, $crate::messages::DecodeError> {
                $crate::messages::decode_json(bytes, Self::SCHEMA, Self::VERSION)
            }
        }
    };
    ($ty:ty, $schema:literal, $version:literal, decode) => {
        $crate::messages::json_envelope!($ty, $schema, $version);
        impl $ty {
            pub fn decode(bytes: &[u8]) -> Result<Self, $crate::messages::DecodeError> {
                Self::parse(bytes)
            }
        }
    };
}
pub(crate) use json_envelope;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::JOINT_COUNT;

    fn skeleton() -> SkeletonMsg {
        SkeletonMsg {
            stamp_s: 1.5,
            seq: 7,
            source_t_s: 0.25,
            sensor: "k0".into(),
            body: "b0".into(),
            frame: "sensor/k0".into(),
            joints_m: [[0.1, 0.2, 0.3]; JOINT_COUNT],
            confidence: [1.0; JOINT_COUNT],
        }
    }

    #[test]
    fn json_round_trip_carries_schema_and_version() {
        let m = skeleton();
        let bytes = m.encode();
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(v["schema"], "anticipate/skeleton");
        assert_eq!(v["v"], 1);
        assert_eq!(SkeletonMsg::decode(&bytes).unwrap(), m);
        assert_eq!(SkeletonMsg::encoding(), "application/json;anticipate/skeleton/v1");
    }

    #[test]
    fn newer_version_wrong_schema_and_garbage_are_rejected() {
        let mut v: serde_json::Value = serde_json::from_slice(&skeleton().encode()).unwrap();
        v["v"] = 2.into();
        let e = SkeletonMsg::decode(&serde_json::to_vec(&v).unwrap()).unwrap_err();
        assert_eq!(e.kind(), "unsupported_version");
        assert!(e.to_string().contains("version 2"), "{e}");
        v["v"] = 1.into();
        v["schema"] = "anticipate/pose".into();
        let e = SkeletonMsg::decode(&serde_json::to_vec(&v).unwrap()).unwrap_err();
        assert!(matches!(e, DecodeError::WrongSchema { .. }));
        let e = SkeletonMsg::decode(b"\x00\xffgarbage").unwrap_err();
        assert_eq!(e.kind(), "malformed");
        let e = SkeletonMsg::decode(br#"{"schema":"anticipate/skeleton","v":1,"seq":"x"}"#).unwrap_err();
        assert_eq!(e.kind(), "malformed");
    }
}
