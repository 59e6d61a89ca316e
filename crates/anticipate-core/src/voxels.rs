//! Voxel occupancy: an axis-aligned grid in the world frame, marked by capsules.

use crate::safety::BONES;
use crate::skeleton::Skeleton;
use nalgebra::Vector3;

/// floor and ceil without a libm call (the baseline x86-64 target has no rounding instruction,
/// and these run per grid column); exact for |x| < 2⁵³, which grid indices are.
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

fn ceil(x: f64) -> f64 {
    -floor(-x)
}

/// Squared distance from the point a + c to the segment a + t·d, t in [0, 1] (dd = d·d).
fn segment_d2(c: Vector3<f64>, d: &Vector3<f64>, dd: f64) -> f64 {
    let t = if dd > 1e-12 { (c.dot(d) / dd).clamp(0.0, 1.0) } else { 0.0 };
    (c - d * t).norm_squared()
}

/// Squared distance from p to the segment a–b.
fn point_segment_d2(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let d = b - a;
    segment_d2(p - a, &d, d.dot(&d))
}

/// A capsule's footprint in x-y, row by row: a column's nearest approach to a segment is its
/// distance in x-y, its z free, so a column holds voxels of the capsule only within `r` of the
/// segment's shadow. Relative to the segment's start; `(dx, dy)` its step in x-y.
struct Footprint {
    dx: f64,
    dy: f64,
    r: f64,
    r2: f64,
    /// |(dx, dy)| and its square; 1/dx and 1/dy where they are not tiny.
    e: f64,
    e2: f64,
    inv_dx: Option<f64>,
    inv_dy: Option<f64>,
}

impl Footprint {
    /// Relative to the magnitudes of each bound's terms: thousands of roundings' worth.
    const REL: f64 = 1e-12;
    const WIDEN_M: f64 = 1e-6;
    /// Below this a coefficient is taken as nothing (its reciprocal could overflow).
    const TINY: f64 = 1e-150;

    fn new(dx: f64, dy: f64, r: f64) -> Self {
        let e2 = dx * dx + dy * dy;
        let inv = |c: f64| (c.abs() >= Self::TINY).then(|| 1.0 / c);
        Self { dx, dy, r, r2: r * r, e: e2.sqrt(), e2, inv_dx: inv(dx), inv_dy: inv(dy) }
    }

    /// The y-interval of the row of columns at x = `cx` that passes within `r` of the
    /// segment: the union of the two end discs and the band along the segment, all convex, so
    /// one interval. Widened past rounding: the exact test decides per voxel, and a column
    /// outside this interval cannot hold a voxel centre within `r` however it rounds.
    fn row(&self, cx: f64) -> Option<(f64, f64)> {
        let Self { dx, dy, r, r2, e, e2, .. } = *self;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (ex, ey) in [(0.0, 0.0), (dx, dy)] {
            let q = r2 - (cx - ex) * (cx - ex);
            if q >= -Self::REL * (r2 + (cx - ex) * (cx - ex)) - Self::WIDEN_M * Self::WIDEN_M {
                let s = q.max(0.0).sqrt();
                (lo, hi) = (lo.min(ey - s), hi.max(ey + s));
            }
        }
        if e2 > 0.0 {
            // Within r of the line: |cx·dy − y·dx| ≤ r·e; beside the segment: 0 ≤ cx·dx + y·dy ≤ e².
            let (mut b0, mut b1) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut within = |inv: Option<f64>, l: f64, h: f64, scale: f64| {
                let pad = Self::REL * scale;
                match inv {
                    // Multiplied by the reciprocal: one rounding more than dividing, in the pad.
                    Some(inv) => {
                        let (u, v) = (l * inv, h * inv);
                        let pad = pad * inv.abs();
                        (b0, b1) = (b0.max(u.min(v) - pad), b1.min(u.max(v) + pad));
                    }
                    // y·coef is within ±1e-140 for any y of a grid: the bound holds or none can.
                    None if l > pad + 1e-140 || h < -(pad + 1e-140) => (b0, b1) = (f64::INFINITY, f64::NEG_INFINITY),
                    None => {}
                }
            };
            within(self.inv_dx, cx * dy - r * e, cx * dy + r * e, (cx * dy).abs() + r * e);
            within(self.inv_dy, -cx * dx, e2 - cx * dx, (cx * dx).abs() + e2);
            if b0 <= b1 {
                (lo, hi) = (lo.min(b0), hi.max(b1));
            }
        }
        (lo <= hi).then_some((lo - Self::WIDEN_M, hi + Self::WIDEN_M))
    }
}

#[cfg(target_arch = "x86_64")]
mod x86;

/// Where a voxel centre's index falls within this of an integer, the exact centre test
/// settles the run's end.
const TIE: f64 = 1e-6;

/// A column grazes a capsule where a discriminant of its interval is within this (relative to
/// its terms' size) of zero: thousands of roundings, far below any real clearance.
const GRAZE: f64 = 1e-12;

/// Whether the capsules' columns go through the AVX-512 lanes: where the CPU has it, unless
/// `ANTICIPATE_PORTABLE_KERNELS` is set (as for the model's kernels).
fn vector_kernel() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        if std::env::var_os("ANTICIPATE_PORTABLE_KERNELS").is_none() {
            return std::arch::is_x86_feature_detected!("avx512f");
        }
        false
    })
}

/// A capsule's per-column constants, relative to its segment's start `a` (to `a + d`): the
/// quadratic's leading term and the reciprocals, computed once per capsule.
#[derive(Clone, Copy)]
struct Cols {
    a: Vector3<f64>,
    d: Vector3<f64>,
    dd: f64,
    r2: f64,
    /// The grid's resolution, its reciprocal, and its lower y and z bounds.
    res: f64,
    inv_res: f64,
    y_min: f64,
    z_min: f64,
    line: bool,
    inv_dd: f64,
    aa: f64,
    inv_2aa: f64,
    inv_dz: f64,
}

impl Cols {
    fn new(grid: &Grid, a: &Vector3<f64>, b: &Vector3<f64>, radius_m: f64) -> Self {
        let d = b - a;
        let dd = d.dot(&d);
        let line = dd > 1e-12;
        let inv_dd = if line { 1.0 / dd } else { 0.0 };
        let aa = 1.0 - d.z * d.z * inv_dd;
        Self {
            a: *a,
            d,
            dd,
            r2: radius_m * radius_m,
            res: grid.resolution_m,
            inv_res: 1.0 / grid.resolution_m,
            y_min: grid.min_world_m[1],
            z_min: grid.min_world_m[2],
            line,
            inv_dd,
            aa,
            inv_2aa: if aa > 1e-12 { 0.5 / aa } else { 0.0 },
            inv_dz: if d.z.abs() > 1e-12 { 1.0 / d.z } else { 0.0 },
        }
    }

    /// A segment neither short nor parallel to z nor to the x-y plane: every column's interval
    /// is the two end spheres' and the cylinder's, clipped to the segment, with no special case.
    fn general(&self) -> bool {
        self.line && self.aa > 1e-12 && self.inv_dz != 0.0
    }
}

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

    #[inline]
    fn index_range(&self, lo: f64, hi: f64, axis: usize) -> std::ops::Range<usize> {
        let inv = 1.0 / self.resolution_m;
        let a = floor((lo - self.min_world_m[axis]) * inv).max(0.0) as usize;
        let b = (ceil((hi - self.min_world_m[axis]) * inv).max(0.0) as usize).min(self.dims[axis]);
        a.min(b)..b
    }

    /// Calls `f` with the flat index of every voxel whose centre lies within `radius_m` of the
    /// segment a–b.
    pub fn capsule_voxels(&self, a: &Vector3<f64>, b: &Vector3<f64>, radius_m: f64, mut f: impl FnMut(usize)) {
        self.capsule_spans(a, b, radius_m, |v0, v1| (v0..v1).for_each(&mut f))
    }

    /// Whether the voxel centre (i, j, k) lies within `r2` (squared) of the segment a + t·d.
    fn inside(&self, a: &Vector3<f64>, d: &Vector3<f64>, dd: f64, r2: f64, [i, j, k]: [usize; 3]) -> bool {
        segment_d2(self.centre(i, j, k) - a, d, dd) <= r2
    }

    /// The voxels of a capsule as runs along z: for each (x, y) column, the centres within
    /// `radius_m` of the segment a–b are one interval (a line meets a convex set in one piece),
    /// found from the two end spheres and the cylinder between them in closed form, then its
    /// ends settled by the exact centre test — so the set is the definition's, at a cost per
    /// column instead of per voxel (a capsule grown by σ at the horizon spans thousands).
    /// `f(v0, v1)`: flat indices v0..v1 (contiguous: z is the fastest axis).
    fn capsule_spans(&self, a: &Vector3<f64>, b: &Vector3<f64>, radius_m: f64, f: impl FnMut(usize, usize)) {
        self.capsule_spans_unless(a, b, radius_m, |_, _| false, f)
    }

    /// [`Grid::capsule_spans`], skipping each column where `covered(v0, v1)` says the capsule's
    /// whole z-range v0..v1 there is marked already (its run would add nothing).
    fn capsule_spans_unless(
        &self,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius_m: f64,
        covered: impl Fn(usize, usize) -> bool,
        f: impl FnMut(usize, usize),
    ) {
        self.capsule_spans_with(true, a, b, radius_m, covered, f)
    }

    /// [`Grid::capsule_spans_unless`], its columns' intervals eight at a time in AVX-512 lanes
    /// where `vector` and [`vector_kernel`] allow, else one by one: the same runs either way.
    fn capsule_spans_with(
        &self,
        vector: bool,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius_m: f64,
        covered: impl Fn(usize, usize) -> bool,
        f: impl FnMut(usize, usize),
    ) {
        #[cfg(target_arch = "x86_64")]
        if vector && vector_kernel() {
            // SAFETY: `vector_kernel` holds only where the CPU has AVX-512F.
            return unsafe { self.capsule_spans_avx512(a, b, radius_m, covered, f) };
        }
        self.capsule_spans_in(false, a, b, radius_m, covered, f)
    }

    /// [`Grid::capsule_spans_in`] compiled for AVX-512 (its loops around the lanes too).
    ///
    /// # Safety
    /// The CPU must have AVX-512F.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn capsule_spans_avx512(
        &self,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius_m: f64,
        covered: impl Fn(usize, usize) -> bool,
        f: impl FnMut(usize, usize),
    ) {
        self.capsule_spans_in(true, a, b, radius_m, covered, f)
    }

    /// The body of [`Grid::capsule_spans_with`]: `vector` only where the CPU has AVX-512F.
    #[inline(always)]
    fn capsule_spans_in(
        &self,
        vector: bool,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius_m: f64,
        covered: impl Fn(usize, usize) -> bool,
        mut f: impl FnMut(usize, usize),
    ) {
        if radius_m.is_nan() || radius_m < 0.0 {
            return;
        }
        let (lo, hi) = (a.inf(b).add_scalar(-radius_m), a.sup(b).add_scalar(radius_m));
        let c = Cols::new(self, a, b, radius_m);
        let zr = self.index_range(lo.z, hi.z, 2);
        if zr.is_empty() {
            return;
        }
        let nz = self.dims[2];
        let yr = self.index_range(lo.y, hi.y, 1);
        let (x_min, y_min) = (self.min_world_m[0], self.min_world_m[1]);
        let footprint = Footprint::new(c.d.x, c.d.y, radius_m);
        // The vector lanes do the general case only; a capsule parallel to an axis plane, or
        // with a coordinate that is not finite, goes column by column.
        let lanes = vector && c.general() && a.iter().chain(b.iter()).all(|v| v.is_finite()) && radius_m.is_finite();
        for i in self.index_range(lo.x, hi.x, 0) {
            // Only the columns the capsule's footprint reaches: the rest of its bounding box
            // (~40 % of it on a forecast's slanted capsules) has no voxel inside.
            let cx = x_min + (i as f64 + 0.5) * self.resolution_m - a.x;
            let Some((y0, y1)) = footprint.row(cx) else {
                continue;
            };
            let to_j = |y: f64| (y + a.y - y_min) * c.inv_res - 0.5;
            let clamp = |j: f64| j.clamp(yr.start as f64, yr.end as f64) as usize;
            let (j0, j1) = (clamp(ceil(to_j(y0))), clamp(floor(to_j(y1)) + 1.0));
            let column = |j: usize| (i * self.dims[1] + j) * nz;
            #[cfg(target_arch = "x86_64")]
            if lanes {
                let mut j = j0;
                while j < j1 {
                    let n = (j1 - j).min(8);
                    // The columns marked whole already first: where all are, nothing to compute.
                    let open = (0..n).fold(0u8, |m, l| {
                        let base = column(j + l);
                        m | (u8::from(!covered(base + zr.start, base + zr.end)) << l)
                    });
                    if open == 0 {
                        j += n;
                        continue;
                    }
                    // SAFETY: `lanes` holds only where the CPU has AVX-512F (`vector`).
                    let runs = unsafe { x86::column_runs(&c, cx, j, zr.start, zr.end) };
                    for l in (0..n).filter(|l| open & (1 << l) != 0) {
                        let (base, bit) = (column(j + l), 1u8 << l);
                        let run = if runs.tie & bit != 0 {
                            // Near a voxel centre, or grazing: the exact test, as one by one.
                            self.column_run(&c, &zr, i, j + l)
                        } else if runs.some & bit != 0 {
                            Some((runs.k0[l] as usize, runs.k1[l] as usize))
                        } else {
                            None
                        };
                        if let Some((k0, k1)) = run {
                            f(base + k0, base + k1);
                        }
                    }
                    j += n;
                }
                continue;
            }
            let _ = lanes;
            for j in j0..j1.max(j0) {
                let base = column(j);
                if covered(base + zr.start, base + zr.end) {
                    continue;
                }
                if let Some((k0, k1)) = self.column_run(&c, &zr, i, j) {
                    f(base + k0, base + k1);
                }
            }
        }
    }

    /// The voxels k0..k1 (k0 < k1) of column (i, j) whose centres lie within the capsule.
    fn column_run(&self, c: &Cols, zr: &std::ops::Range<usize>, i: usize, j: usize) -> Option<(usize, usize)> {
        let Cols { a, d, dd, r2, inv_res, z_min, line, inv_dd, aa, inv_2aa, inv_dz, .. } = *c;
        let centre = self.centre(i, j, 0);
        let (x, y) = (centre.x - a.x, centre.y - a.y);
        // z-interval (relative to a.z) where the column is within r of the segment.
        let mut span = (f64::INFINITY, f64::NEG_INFINITY);
        let mut add = |z0: f64, z1: f64| {
            if z0 <= z1 {
                span = (span.0.min(z0), span.1.max(z1));
            }
        };
        // A column that grazes the capsule (a sphere's or the cylinder's discriminant within
        // rounding of zero) has its run from the exact test alone, voxel by voxel.
        let mut grazes = false;
        for (ex, ey, ez) in [(0.0, 0.0, 0.0), (d.x, d.y, d.z)] {
            let (xx, yy) = ((x - ex) * (x - ex), (y - ey) * (y - ey));
            let q = r2 - xx - yy;
            grazes |= q.abs() < GRAZE * (r2 + xx + yy);
            if q >= 0.0 {
                add(ez - q.sqrt(), ez + q.sqrt());
            }
        }
        if line {
            // w(z) = (x, y, z): |w|² − (w·d)²/dd ≤ r² is A z² + B z + C ≤ 0; t = (w·d)/dd in [0, 1].
            let wd0 = x * d.x + y * d.y;
            let (bb, cc) = (-2.0 * wd0 * d.z * inv_dd, x * x + y * y - wd0 * wd0 * inv_dd - r2);
            let cyl = if aa > 1e-12 {
                let disc = bb * bb - 4.0 * aa * cc;
                grazes |= disc.abs() < GRAZE * (bb * bb + (4.0 * aa * cc).abs());
                (disc >= 0.0).then(|| ((-bb - disc.sqrt()) * inv_2aa, (-bb + disc.sqrt()) * inv_2aa))
            } else {
                // Parallel to z: the distance does not depend on z.
                (cc <= 0.0).then_some((f64::NEG_INFINITY, f64::INFINITY))
            };
            if let Some((z0, z1)) = cyl {
                let t_range = if inv_dz != 0.0 {
                    let (u, v) = (-wd0 * inv_dz, (dd - wd0) * inv_dz);
                    (u.min(v), u.max(v))
                } else if (0.0..=dd).contains(&wd0) {
                    (f64::NEG_INFINITY, f64::INFINITY)
                } else {
                    (f64::INFINITY, f64::NEG_INFINITY)
                };
                add(z0.max(t_range.0), z1.min(t_range.1));
            }
        }
        let test = |k: usize| self.inside(&a, &d, dd, r2, [i, j, k]);
        if grazes {
            let k0 = zr.clone().find(|k| test(*k))?;
            let k1 = zr.clone().rev().find(|k| test(*k)).map_or(k0, |k| k + 1);
            return Some((k0, k1));
        }
        if span.0 > span.1 {
            return None;
        }
        // Centres z_k = z_min + (k + ½)·res inside [a.z + span]. Where an end falls within
        // rounding of a centre, the exact test decides, as the definition would.
        let to_k = |z: f64| (z + a.z - z_min) * inv_res - 0.5;
        let (f0, f1) = (to_k(span.0), to_k(span.1));
        let clamp = |k: f64| k.clamp(zr.start as f64, zr.end as f64) as usize;
        let (mut k0, mut k1) = (clamp(ceil(f0)), clamp(floor(f1) + 1.0));
        k0 = k0.min(k1);
        if (f0 - floor(f0 + 0.5)).abs() < TIE {
            while k0 > zr.start && test(k0 - 1) {
                k0 -= 1;
            }
            while k0 < k1 && !test(k0) {
                k0 += 1;
            }
        }
        if (f1 - floor(f1 + 0.5)).abs() < TIE {
            while k1 < zr.end && test(k1) {
                k1 += 1;
            }
            while k1 > k0 && !test(k1 - 1) {
                k1 -= 1;
            }
        }
        (k0 < k1).then_some((k0, k1))
    }

    /// Marks every voxel a body's bone capsules touch.
    pub fn mark_body(&self, body: &Skeleton, radius_m: f64, marks: &mut [bool]) {
        self.body_spans(body, radius_m, |v0, v1| marks[v0..v1].fill(true));
    }

    /// The voxels a body's path passes through, frame k's bone capsules grown to `radii[k]`, as
    /// runs `v0..v1` of flat indices (runs overlap); see [`Grid::path_spans_by_bone`].
    pub fn path_spans(&self, path: &[Skeleton], radii: &[f64], f: impl FnMut(usize, usize)) {
        let frames = path.len().min(radii.len());
        self.path_spans_by_bone(&path[..frames], |k, _| radii[k], f);
    }

    /// The voxels a body's path passes through, frame k's capsule of bone i (of [`BONES`])
    /// grown to `radius(k, i)`, as runs `v0..v1` of flat indices (runs overlap). A capsule
    /// inside one already marked adds nothing and is skipped: inside means both its ends lie
    /// within the other's radius less its own of the other's segment (distance to a segment is
    /// convex, so the ends bound the whole), with a margin rounding cannot cross. The widest
    /// frame's bones are marked first (with σ grown over the horizon, its capsules hold most of
    /// the earlier frames'), then each bone from the horizon back, checked against those and its
    /// own latest.
    pub fn path_spans_by_bone(
        &self,
        path: &[Skeleton],
        radius: impl Fn(usize, usize) -> f64,
        f: impl FnMut(usize, usize),
    ) {
        self.path_spans_by_bone_unless(path, radius, |_, _| false, f)
    }

    /// [`Grid::path_spans_by_bone`], skipping a capsule's column where `covered(v0, v1)` says
    /// all its voxels there (v0..v1, the capsule's z-range) are marked already: a future's
    /// capsules overlap so much that most of a capsule's columns are.
    pub fn path_spans_by_bone_unless(
        &self,
        path: &[Skeleton],
        radius: impl Fn(usize, usize) -> f64,
        covered: impl Fn(usize, usize) -> bool,
        mut f: impl FnMut(usize, usize),
    ) {
        /// A bone's latest kept capsules a new one is also checked against, and the radius
        /// below which a capsule is cheaper to mark than to check.
        const LATEST: usize = 2;
        let worth_checking = 4.0 * self.resolution_m;
        let widths: Vec<f64> =
            (0..path.len()).map(|k| (0..BONES.len()).map(|i| radius(k, i)).fold(f64::NEG_INFINITY, f64::max)).collect();
        let Some(widest) = (0..path.len()).max_by(|a, b| widths[*a].total_cmp(&widths[*b])) else {
            return;
        };
        let capsule = |k: usize, i: usize| {
            let (a, b) = BONES[i];
            (path[k][a.index()], path[k][b.index()], radius(k, i))
        };
        let holds = |(c0, c1, rc): &(Vector3<f64>, Vector3<f64>, f64), p: &Vector3<f64>, q: &Vector3<f64>, r: f64| {
            let m = rc - r - 1e-9;
            m >= 0.0 && point_segment_d2(p, c0, c1) <= m * m && point_segment_d2(q, c0, c1) <= m * m
        };
        let anchors: Vec<_> = (0..BONES.len()).map(|i| capsule(widest, i)).collect();
        for (p, q, r) in &anchors {
            self.capsule_spans_unless(p, q, *r, &covered, &mut f);
        }
        let mut kept: Vec<(Vector3<f64>, Vector3<f64>, f64)> = Vec::with_capacity(path.len());
        for i in 0..BONES.len() {
            kept.clear();
            for k in (0..path.len()).rev().filter(|k| *k != widest) {
                let (p, q, r) = capsule(k, i);
                let inside = r >= worth_checking
                    && (anchors.iter().any(|c| holds(c, &p, &q, r))
                        || kept.iter().rev().take(LATEST).any(|c| holds(c, &p, &q, r)));
                if !inside {
                    self.capsule_spans_unless(&p, &q, r, &covered, &mut f);
                    kept.push((p, q, r));
                }
            }
        }
    }

    /// The voxels a body's bone capsules touch, as runs `v0..v1` of flat indices (runs of
    /// different bones overlap).
    pub fn body_spans(&self, body: &Skeleton, radius_m: f64, mut f: impl FnMut(usize, usize)) {
        for (a, b) in BONES {
            self.capsule_spans(&body[a.index()], &body[b.index()], radius_m, &mut f);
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

    /// Capsules of every kind: vertical, horizontal, zero-length, reaching out of the grid, and
    /// `n` random ones (seeded), every `snap`-th of them on the voxel centres' lattice of a
    /// 0.1 m grid (ends on centres or halfway between, radii of whole half-steps: intervals
    /// whose ends fall on centres).
    fn capsules(seed: u64, n: usize, snap: Option<usize>) -> Vec<(Vector3<f64>, Vector3<f64>, f64)> {
        let mut seed = seed;
        let mut u = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut cases: Vec<(Vector3<f64>, Vector3<f64>, f64)> = vec![
            (Vector3::new(0.0, 0.0, 0.2), Vector3::new(0.0, 0.0, 1.2), 0.23),
            (Vector3::new(-0.5, 0.1, 0.7), Vector3::new(0.5, 0.1, 0.7), 0.3),
            (Vector3::new(0.3, 0.3, 0.3), Vector3::new(0.3, 0.3, 0.3), 0.25),
            (Vector3::new(0.95, 0.95, 1.45), Vector3::new(1.6, 1.4, 2.0), 0.4),
            (Vector3::new(0.05, 0.05, 0.05), Vector3::new(0.05, 0.05, 0.95), 0.05),
            (Vector3::new(0.05, 0.05, 0.05), Vector3::new(0.25, 0.15, 0.95), 0.1),
        ];
        for i in 0..n {
            let p = |u: &mut dyn FnMut() -> f64| Vector3::new(3.0 * u() - 1.5, 3.0 * u() - 1.5, 2.2 * u() - 0.3);
            let (mut a, mut b) = (p(&mut u), p(&mut u));
            let mut r = 0.6 * u();
            if snap.is_some_and(|k| i % k == 0) {
                let on = |v: f64| (v * 20.0).round() / 20.0;
                (a, b, r) = (a.map(on), b.map(on), on(r));
            }
            cases.push((a, b, r));
        }
        cases
    }

    /// The runs along z against the per-voxel definition, on capsules of every kind: random
    /// directions and radii, vertical, horizontal, zero-length, reaching out of the grid.
    #[test]
    fn capsule_spans_are_the_definition() {
        let g = Grid::new([-1.0, -1.2, 0.0], [1.0, 1.0, 1.5], 0.1);
        let cases = capsules(7, 300, Some(3));
        for (a, b, r) in cases {
            let mut got = vec![false; g.len()];
            g.capsule_voxels(&a, &b, r, |v| got[v] = true);
            let d = b - a;
            for i in 0..g.dims[0] {
                for j in 0..g.dims[1] {
                    for k in 0..g.dims[2] {
                        let want = g.inside(&a, &d, d.dot(&d), r * r, [i, j, k]);
                        let v = (i * g.dims[1] + j) * g.dims[2] + k;
                        assert_eq!(got[v], want, "capsule {a:?}–{b:?} r {r}: voxel ({i}, {j}, {k})");
                    }
                }
            }
        }
    }

    /// The AVX-512 lanes give the runs column by column gives, in the same order: on random
    /// capsules, on capsules whose ends sit on voxel centres or halfway between them (the
    /// intervals' ends then fall on centres, where the exact test decides), and on the axis-
    /// parallel and degenerate ones the lanes leave to the scalar loop.
    #[test]
    fn the_vector_lanes_give_the_scalar_runs() {
        if !vector_kernel() {
            eprintln!("no AVX-512 here: nothing to compare");
            return;
        }
        let g = Grid::new([-1.0, -1.2, 0.0], [1.0, 1.0, 1.5], 0.1);
        let cases = capsules(11, 2000, Some(4));
        let mut general = 0;
        for (a, b, r) in cases {
            let runs = |vector: bool| {
                let mut out = Vec::new();
                g.capsule_spans_with(vector, &a, &b, r, |_, _| false, |v0, v1| out.push((v0, v1)));
                out
            };
            let scalar = runs(false);
            assert_eq!(runs(true), scalar, "capsule {a:?}–{b:?} r {r}");
            general += usize::from(Cols::new(&g, &a, &b, r).general() && !scalar.is_empty());
        }
        assert!(general > 1000, "{general} general capsules with runs");
    }

    /// Skipping contained capsules changes nothing: a path marks what its frames mark one by
    /// one, with radii growing, shrinking and flat.
    #[test]
    fn a_path_marks_what_its_frames_mark() {
        let g = Grid::new([-1.0, -1.0, 0.0], [1.5, 1.0, 2.0], 0.05);
        let body = |t: f64| -> Skeleton {
            std::array::from_fn(|j| {
                let j = j as f64;
                Vector3::new(0.02 * j + 0.3 * t, 0.04 * (j + 3.0 * t).sin(), 0.3 + 0.14 * j + 0.05 * t)
            })
        };
        let path: Vec<Skeleton> = (0..50).map(|k| body(k as f64 / 50.0)).collect();
        for radii in [
            (0..50).map(|k| 0.08 + 0.012 * k as f64).collect::<Vec<f64>>(),
            (0..50).map(|k| 0.7 - 0.012 * k as f64).collect(),
            vec![0.2; 50],
        ] {
            let mut want = vec![false; g.len()];
            for (b, r) in path.iter().zip(&radii) {
                g.mark_body(b, *r, &mut want);
            }
            let mut got = vec![false; g.len()];
            g.path_spans(&path, &radii, |v0, v1| got[v0..v1].fill(true));
            assert_eq!(got, want);
            assert!(want.iter().any(|m| *m));
        }
    }

    /// The same with a radius per bone: each bone's capsules, marked alone at their radii.
    #[test]
    fn a_path_marks_each_bone_at_its_own_radius() {
        let g = Grid::new([-1.0, -1.0, 0.0], [1.5, 1.0, 2.0], 0.05);
        let path: Vec<Skeleton> = (0..40)
            .map(|k| {
                let t = k as f64 / 40.0;
                std::array::from_fn(|j| {
                    let j = j as f64;
                    Vector3::new(0.03 * j - 0.2 * t, 0.05 * (j - 2.0 * t).cos(), 0.2 + 0.13 * j + 0.1 * t)
                })
            })
            .collect();
        let radius = |k: usize, i: usize| 0.04 + 0.01 * k as f64 * (1.0 + (i % 3) as f64);
        let mut want = vec![false; g.len()];
        for (k, body) in path.iter().enumerate() {
            for (i, (a, b)) in BONES.iter().enumerate() {
                g.capsule_spans(&body[a.index()], &body[b.index()], radius(k, i), |v0, v1| want[v0..v1].fill(true));
            }
        }
        let mut got = vec![false; g.len()];
        g.path_spans_by_bone(&path, radius, |v0, v1| got[v0..v1].fill(true));
        assert_eq!(got, want);
        let mut widest = vec![false; g.len()];
        g.path_spans(&path, &(0..40).map(|k| radius(k, 2)).collect::<Vec<_>>(), |v0, v1| widest[v0..v1].fill(true));
        assert!(got.iter().filter(|m| **m).count() < widest.iter().filter(|m| **m).count(), "thinner bones mark less");
        // Skipping the columns already marked whole marks the same set, and skips some.
        let marked = std::cell::RefCell::new(vec![false; g.len()]);
        let (asked, skipped) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
        let covered = |v0: usize, v1: usize| {
            asked.set(asked.get() + 1);
            let all = marked.borrow()[v0..v1].iter().all(|m| *m);
            skipped.set(skipped.get() + all as usize);
            all
        };
        g.path_spans_by_bone_unless(&path, radius, covered, |v0, v1| marked.borrow_mut()[v0..v1].fill(true));
        assert_eq!(marked.into_inner(), want);
        assert!(skipped.get() > asked.get() / 10, "{} of {} columns skipped", skipped.get(), asked.get());
    }
}
