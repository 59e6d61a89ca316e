//! Voxel occupancy: an axis-aligned grid in the world frame, marked by capsules.

use crate::safety::BONES;
use crate::skeleton::Skeleton;
use nalgebra::Vector3;

#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub min_world_m: [f64; 3],
    pub resolution_m: f64,
    pub dims: [usize; 3],
}

impl Grid {
    /// The grid covering `min..max` at `resolution_m`.
    pub fn new(min_world_m: [f64; 3], max_world_m: [f64; 3], resolution_m: f64) -> Self {
        let dims =
            std::array::from_fn(|k| (((max_world_m[k] - min_world_m[k]) / resolution_m).ceil().max(1.0)) as usize);
        Self { min_world_m, resolution_m, dims }
    }

    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn voxel_volume_m3(&self) -> f64 {
        self.resolution_m.powi(3)
    }

    fn centre(&self, i: usize, j: usize, k: usize) -> Vector3<f64> {
        let r = self.resolution_m;
        Vector3::new(
            self.min_world_m[0] + (i as f64 + 0.5) * r,
            self.min_world_m[1] + (j as f64 + 0.5) * r,
            self.min_world_m[2] + (k as f64 + 0.5) * r,
        )
    }

    fn index_range(&self, lo: f64, hi: f64, axis: usize) -> std::ops::Range<usize> {
        let r = self.resolution_m;
        let a = ((lo - self.min_world_m[axis]) / r).floor().max(0.0) as usize;
        let b = (((hi - self.min_world_m[axis]) / r).ceil().max(0.0) as usize).min(self.dims[axis]);
        a.min(b)..b
    }

    /// Calls `f` with the flat index of every voxel whose centre lies within `radius_m` of the
    /// segment a–b.
    pub fn capsule_voxels(&self, a: &Vector3<f64>, b: &Vector3<f64>, radius_m: f64, f: impl FnMut(usize)) {
        self.capsule_voxels_unmarked(a, b, radius_m, &[], f)
    }

    /// [`Grid::capsule_voxels`], leaving out voxels already `true` in `marked` (untested: a
    /// body's consecutive frames and bones overlap, so most of a capsule is marked already).
    /// The test is the point–segment distance, squared: no square root per voxel.
    fn capsule_voxels_unmarked(
        &self,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius_m: f64,
        marked: &[bool],
        mut f: impl FnMut(usize),
    ) {
        let (lo, hi) = (a.inf(b).add_scalar(-radius_m), a.sup(b).add_scalar(radius_m));
        let d = b - a;
        let dd = d.dot(&d);
        let r2 = radius_m * radius_m;
        for i in self.index_range(lo.x, hi.x, 0) {
            for j in self.index_range(lo.y, hi.y, 1) {
                for k in self.index_range(lo.z, hi.z, 2) {
                    let v = (i * self.dims[1] + j) * self.dims[2] + k;
                    if marked.get(v).copied().unwrap_or(false) {
                        continue;
                    }
                    let c = self.centre(i, j, k) - a;
                    let t = if dd > 1e-12 { (c.dot(&d) / dd).clamp(0.0, 1.0) } else { 0.0 };
                    if (c - d * t).norm_squared() <= r2 {
                        f(v);
                    }
                }
            }
        }
    }

    /// Marks every voxel a body's bone capsules touch.
    pub fn mark_body(&self, body: &Skeleton, radius_m: f64, marks: &mut [bool]) {
        let mut hit = Vec::new();
        for (a, b) in BONES {
            let (pa, pb) = (body[a.index()], body[b.index()]);
            self.capsule_voxels_unmarked(&pa, &pb, radius_m, marks, |v| hit.push(v));
            for v in hit.drain(..) {
                marks[v] = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsule_marks_a_cylinder_of_voxels() {
        let g = Grid::new([0.0; 3], [1.0; 3], 0.1);
        assert_eq!(g.len(), 1000);
        let mut n = 0;
        g.capsule_voxels(&Vector3::new(0.05, 0.55, 0.55), &Vector3::new(0.95, 0.55, 0.55), 0.05, |_| n += 1);
        assert_eq!(n, 10, "one row of voxel centres along x");
        let mut m = 0;
        g.capsule_voxels(&Vector3::new(0.5, 0.5, 0.5), &Vector3::new(0.5, 0.5, 0.5), 0.2, |_| m += 1);
        // Centres within 0.2 of (0.5,0.5,0.5): offsets ±0.05, ±0.15 per axis with |d| ≤ 0.2.
        assert_eq!(m, 32);
    }

    #[test]
    fn marking_skips_nothing_it_should_mark() {
        use crate::safety::segment_distance;
        // Against the definition: every voxel centre within the radius of any bone.
        let g = Grid::new([-1.0, -1.0, 0.0], [1.0, 1.0, 2.0], 0.1);
        let mut body = [Vector3::zeros(); crate::skeleton::JOINT_COUNT];
        for (j, p) in body.iter_mut().enumerate() {
            *p = Vector3::new(0.07 * j as f64 - 0.3, 0.05 * (j as f64).sin(), 0.3 + 0.15 * j as f64);
        }
        for radius in [0.0, 0.04, 0.13, 0.5] {
            let mut marks = vec![false; g.len()];
            g.mark_body(&body, radius, &mut marks);
            let mut want = vec![false; g.len()];
            for (a, b) in BONES {
                for i in 0..g.dims[0] {
                    for j in 0..g.dims[1] {
                        for k in 0..g.dims[2] {
                            let c = g.centre(i, j, k);
                            if segment_distance(&body[a.index()], &body[b.index()], &c, &c) <= radius + 1e-12 {
                                want[(i * g.dims[1] + j) * g.dims[2] + k] = true;
                            }
                        }
                    }
                }
            }
            let differ = marks.iter().zip(&want).filter(|(m, w)| m != w).count();
            assert_eq!(differ, 0, "radius {radius}: {differ} voxels differ");
            assert!(radius == 0.0 || marks.iter().any(|m| *m));
        }
    }
}
