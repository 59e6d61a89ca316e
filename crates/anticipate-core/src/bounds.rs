//! Axis-aligned bounds of point sets, world frame: cheap lower bounds on distances, so that the
//! occupancy and separation tests skip whole frames or whole sampled futures that cannot reach a
//! zone or the robot, and still give exactly the answers of testing everything.

use nalgebra::Vector3;

/// The smallest axis-aligned box holding a set of points, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

/// What a lower bound must clear before a test is skipped: a point interpolated along a segment
/// may lie a rounding error outside its end points' box, and the margin covers it many times
/// over (an ulp of 10 m is 2e-15 m).
pub const SKIP_MARGIN_M: f64 = 1e-9;

impl Bounds {
    /// Empty: holds nothing, so the first point added sets it.
    pub const EMPTY: Bounds = Bounds { min_m: [f64::INFINITY; 3], max_m: [f64::NEG_INFINITY; 3] };

    #[inline]
    pub fn of<'a>(points: impl IntoIterator<Item = &'a Vector3<f64>>) -> Self {
        let mut b = Self::EMPTY;
        for p in points {
            b.add(&[p.x, p.y, p.z]);
        }
        b
    }

    #[inline]
    pub fn add(&mut self, p: &[f64; 3]) {
        for ((lo, hi), v) in self.min_m.iter_mut().zip(&mut self.max_m).zip(p) {
            *lo = lo.min(*v);
            *hi = hi.max(*v);
        }
    }

    /// Per axis, how far the two intervals are apart (0 where they overlap).
    #[inline]
    fn gaps_m(&self, other: &Bounds) -> [f64; 3] {
        std::array::from_fn(|k| (other.min_m[k] - self.max_m[k]).max(self.min_m[k] - other.max_m[k]).max(0.0))
    }

    /// The distance between the closest points of two boxes (0 when they overlap): no point of
    /// one is nearer than this to any point of the other.
    #[inline]
    pub fn distance_m(&self, other: &Bounds) -> f64 {
        let g = self.gaps_m(other);
        (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt()
    }

    /// The distance from a point to the box (0 inside).
    pub fn distance_to_point_m(&self, p: &[f64; 3]) -> f64 {
        self.distance_m(&Bounds { min_m: *p, max_m: *p })
    }

    /// In the horizontal plane only (x, y): the distance from a point to the box's footprint.
    pub fn horizontal_distance_to_m(&self, p: &[f64; 2]) -> f64 {
        let g = |k: usize| (self.min_m[k] - p[k]).max(p[k] - self.max_m[k]).max(0.0);
        g(0).hypot(g(1))
    }

    /// How far the box's z interval is from [z_min, z_max] (0 where they overlap).
    pub fn vertical_gap_m(&self, z_min_m: f64, z_max_m: f64) -> f64 {
        (z_min_m - self.max_m[2]).max(self.min_m[2] - z_max_m).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_and_their_distances() {
        let b = Bounds::of(&[Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 2.0, -1.0)]);
        assert_eq!(b, Bounds { min_m: [0.0, 0.0, -1.0], max_m: [1.0, 2.0, 0.0] });
        assert_eq!(b.distance_to_point_m(&[0.5, 1.0, -0.5]), 0.0);
        assert!((b.distance_to_point_m(&[4.0, 6.0, 0.0]) - 5.0).abs() < 1e-12);
        let c = Bounds { min_m: [2.0, 0.0, 1.0], max_m: [3.0, 1.0, 2.0] };
        assert!((b.distance_m(&c) - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(b.distance_m(&c), c.distance_m(&b));
        assert!((b.horizontal_distance_to_m(&[1.0, 5.0]) - 3.0).abs() < 1e-12);
        assert_eq!(b.vertical_gap_m(-3.0, -2.0), 1.0);
        assert_eq!(b.vertical_gap_m(-0.5, 4.0), 0.0);
    }
}
