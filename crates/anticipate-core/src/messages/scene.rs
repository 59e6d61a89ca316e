use crate::intent::Target;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTarget {
    pub id: String,
    pub position_world_m: [f64; 3],
    /// Isotropic standard deviation, metres.
    pub sigma_m: f64,
}

/// The robot side's current reaching targets, on `anticipate/<site>/scene/targets`: the whole
/// set each time (targets appear, move and disappear by publishing a new set). JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTargetsMsg {
    pub stamp_s: f64,
    /// Frame of the positions: `world`.
    pub frame: String,
    pub targets: Vec<SceneTarget>,
}

super::json_envelope!(SceneTargetsMsg, "anticipate/scene-targets", 1);

impl SceneTargetsMsg {
    /// Decodes and checks the set: world frame, unique ids, finite positions, positive σ.
    pub fn decode_targets(bytes: &[u8]) -> Result<Vec<Target>, super::DecodeError> {
        let m = Self::parse(bytes)?;
        let bad = |reason: String| super::DecodeError::Malformed { schema: Self::SCHEMA, reason };
        if m.frame != crate::frames::WORLD {
            return Err(bad(format!("frame `{}`, targets must be in `world`", m.frame)));
        }
        let mut out: Vec<Target> = Vec::new();
        for (i, t) in m.targets.into_iter().enumerate() {
            if out.iter().any(|o| o.id == t.id) {
                return Err(bad(format!("targets[{i}].id `{}` is used twice", t.id)));
            }
            if !(t.position_world_m.iter().all(|v| v.is_finite()) && t.sigma_m.is_finite() && t.sigma_m > 0.0) {
                return Err(bad(format!("targets[{i}] (`{}`): position must be finite and sigma_m positive", t.id)));
            }
            out.push(Target { id: t.id, position_world_m: t.position_world_m, sigma_m: t.sigma_m });
        }
        Ok(out)
    }
}

/// The robot's state, on `anticipate/<site>/scene/robot`: its current speed and its body as
/// capsules in the world frame (replaces the configured ones). JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneRobotMsg {
    pub stamp_s: f64,
    pub frame: String,
    pub speed_mps: f64,
    pub capsules: Vec<crate::safety::Capsule>,
}

super::json_envelope!(SceneRobotMsg, "anticipate/scene-robot", 1);

impl SceneRobotMsg {
    /// Decodes and checks: world frame, finite non-negative speed, finite capsules.
    pub fn decode(bytes: &[u8]) -> Result<Self, super::DecodeError> {
        let m = Self::parse(bytes)?;
        let bad = |reason: String| super::DecodeError::Malformed { schema: Self::SCHEMA, reason };
        if m.frame != crate::frames::WORLD {
            return Err(bad(format!("frame `{}`, the robot must be in `world`", m.frame)));
        }
        if !(m.speed_mps.is_finite() && m.speed_mps >= 0.0) {
            return Err(bad(format!("speed_mps {} must be finite and ≥ 0", m.speed_mps)));
        }
        for (i, c) in m.capsules.iter().enumerate() {
            if !(c.a_world_m.iter().chain(&c.b_world_m).all(|v| v.is_finite())
                && c.radius_m.is_finite()
                && c.radius_m >= 0.0)
            {
                return Err(bad(format!("capsules[{i}]: ends must be finite and radius_m ≥ 0")));
            }
        }
        Ok(m)
    }
}

/// The robot side's zones, on `anticipate/<site>/scene/zones`: the whole set each time, in the
/// same form as `[[zones]]` of `pipeline.toml`. JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SceneZonesMsg {
    pub stamp_s: f64,
    pub frame: String,
    pub zones: serde_json::Value,
}

super::json_envelope!(SceneZonesMsg, "anticipate/scene-zones", 1);

impl SceneZonesMsg {
    /// Decodes and checks the set with the configuration's own validation.
    pub fn decode_zones(bytes: &[u8]) -> Result<Vec<crate::config::ZoneConfig>, super::DecodeError> {
        let m = Self::parse(bytes)?;
        let bad = |reason: String| super::DecodeError::Malformed { schema: Self::SCHEMA, reason };
        if m.frame != crate::frames::WORLD {
            return Err(bad(format!("frame `{}`, zones must be in `world`", m.frame)));
        }
        let zones: Vec<crate::config::ZoneConfig> =
            serde_json::from_value(m.zones).map_err(|e| bad(format!("zones: {e}")))?;
        crate::config::validate_zones(&zones).map_err(|(key, reason)| bad(format!("{key}: {reason}")))?;
        Ok(zones)
    }
}

/// Which predict variant the robot-facing stages consume, on `anticipate/<site>/scene/variant`
/// (`anticipate promote`): `forecast` names a shadow candidate's variant
/// (`…/forecast/<variant>`), or is null for the live key (`…/forecast`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneVariantMsg {
    pub stamp_s: f64,
    pub forecast: Option<String>,
}

super::json_envelope!(SceneVariantMsg, "anticipate/scene-variant", 1);

impl SceneVariantMsg {
    /// Decodes and checks that the variant is a key chunk.
    pub fn decode(bytes: &[u8]) -> Result<Self, super::DecodeError> {
        let m = Self::parse(bytes)?;
        if let Some(v) = &m.forecast {
            crate::keys::check_chunk(v).map_err(|r| super::DecodeError::Malformed {
                schema: Self::SCHEMA,
                reason: format!("forecast: {r}"),
            })?;
        }
        Ok(m)
    }
}
