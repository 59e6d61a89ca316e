//! Coordinate frames. Transforms are named by the frames they map: `world_from_sensor` takes a
//! point in the sensor frame to the world frame.

use crate::skeleton::Skeleton;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The frame id of the shared world frame (z up by the default scene's convention).
pub const WORLD: &str = "world";

/// Frame id of a sensor's own frame.
pub fn sensor_frame(sensor: &str) -> String {
    format!("sensor/{sensor}")
}

/// A rigid transform from frame B into frame A, as `a_from_b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid(pub Isometry3<f64>);

impl Rigid {
    pub fn identity() -> Self {
        Self(Isometry3::identity())
    }

    /// From a translation in metres and roll/pitch/yaw in degrees (R = Rz(yaw)·Ry(pitch)·Rx(roll)).
    pub fn from_translation_rpy_deg(translation_m: [f64; 3], rpy_deg: [f64; 3]) -> Self {
        let [r, p, y] = rpy_deg.map(f64::to_radians);
        Self(Isometry3::from_parts(
            Translation3::new(translation_m[0], translation_m[1], translation_m[2]),
            UnitQuaternion::from_euler_angles(r, p, y),
        ))
    }

    pub fn apply_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        (self.0 * nalgebra::Point3::from(*p)).coords
    }

    pub fn apply_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.0.rotation * v
    }

    pub fn apply_skeleton(&self, s: &Skeleton) -> Skeleton {
        s.map(|p| self.apply_point(&p))
    }

    pub fn inverse(&self) -> Self {
        Self(self.0.inverse())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y_up_sensor_to_z_up_world() {
        let world_from_sensor = Rigid::from_translation_rpy_deg([1.0, 0.0, 0.0], [90.0, 0.0, 0.0]);
        let up_in_sensor = Vector3::new(0.0, 1.0, 0.0);
        let w = world_from_sensor.apply_point(&up_in_sensor);
        assert!((w - Vector3::new(1.0, 0.0, 1.0)).norm() < 1e-12);
        let back = world_from_sensor.inverse().apply_point(&w);
        assert!((back - up_in_sensor).norm() < 1e-12);
    }
}
