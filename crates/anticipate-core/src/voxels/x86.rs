//! AVX-512 lanes for a capsule's columns: eight columns of one grid row (consecutive y) at a
//! time, each lane the scalar [`Grid::column_run`](super::Grid) in the same operations and
//! order (no fused multiply-adds), so the same interval bits and the same voxel indices.

use super::{Cols, GRAZE, TIE};
use std::arch::x86_64::*;

/// Eight columns' runs: voxels `k0[l]..k1[l]` of lane l where bit l of `some` is set (k0 < k1),
/// and in `tie` the lanes whose interval ends fall within rounding of a voxel centre or that
/// graze the capsule (their runs are the exact test's, not these).
pub(super) struct Runs {
    pub k0: [i32; 8],
    pub k1: [i32; 8],
    pub some: u8,
    pub tie: u8,
}

/// The runs of columns j0..j0 + 8 at x = `x` (relative to the segment's start) of a capsule
/// whose [`Cols::general`] holds, clamped to the capsule's voxels zs..ze.
///
/// # Safety
/// The CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn column_runs(c: &Cols, x: f64, j0: usize, zs: usize, ze: usize) -> Runs {
    let v = _mm512_set1_pd;
    let neg = |a: __m512d| _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(a), _mm512_set1_epi64(i64::MIN)));
    let (d, r2) = (c.d, c.r2);
    // y of each lane's column centre, relative to the segment's start, as `Grid::centre` has it.
    let j = _mm512_add_pd(v(j0 as f64), _mm512_set_pd(7.0, 6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0));
    let y = _mm512_sub_pd(_mm512_add_pd(v(c.y_min), _mm512_mul_pd(_mm512_add_pd(j, v(0.5)), v(c.res))), v(c.a.y));
    let (mut lo, mut hi) = (v(f64::INFINITY), v(f64::NEG_INFINITY));
    // `add(z0, z1)`: where z0 ≤ z1 (and `m`), the span grows to hold [z0, z1].
    let mut add = |m: __mmask8, z0: __m512d, z1: __m512d| {
        let m = m & _mm512_cmp_pd_mask::<_CMP_LE_OQ>(z0, z1);
        lo = _mm512_mask_min_pd(lo, m, lo, z0);
        hi = _mm512_mask_max_pd(hi, m, hi, z1);
    };
    let abs = |a: __m512d| _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(a), _mm512_set1_epi64(i64::MAX)));
    // Lanes that graze the capsule, as `Grid::column_run` finds them: left to it.
    let mut grazes: __mmask8 = 0;
    for (ex, ey, ez) in [(0.0, 0.0, 0.0), (d.x, d.y, d.z)] {
        let yy = _mm512_sub_pd(y, v(ey));
        let (xx, yy) = ((x - ex) * (x - ex), _mm512_mul_pd(yy, yy));
        let q = _mm512_sub_pd(v(r2 - xx), yy);
        grazes |= _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(q), _mm512_mul_pd(v(GRAZE), _mm512_add_pd(v(r2 + xx), yy)));
        let m = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(q, v(0.0));
        let s = _mm512_sqrt_pd(_mm512_max_pd(q, v(0.0)));
        add(m, _mm512_sub_pd(v(ez), s), _mm512_add_pd(v(ez), s));
    }
    // The cylinder: A z² + B z + C ≤ 0, clipped to t = (w·d)/dd in [0, 1].
    let wd0 = _mm512_add_pd(v(x * d.x), _mm512_mul_pd(y, v(d.y)));
    let bb = _mm512_mul_pd(_mm512_mul_pd(_mm512_mul_pd(v(-2.0), wd0), v(d.z)), v(c.inv_dd));
    let cc = _mm512_sub_pd(
        _mm512_sub_pd(
            _mm512_add_pd(v(x * x), _mm512_mul_pd(y, y)),
            _mm512_mul_pd(_mm512_mul_pd(wd0, wd0), v(c.inv_dd)),
        ),
        v(r2),
    );
    let (b2, ac4) = (_mm512_mul_pd(bb, bb), _mm512_mul_pd(v(4.0 * c.aa), cc));
    let disc = _mm512_sub_pd(b2, ac4);
    grazes |= _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(disc), _mm512_mul_pd(v(GRAZE), _mm512_add_pd(b2, abs(ac4))));
    let m = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(disc, v(0.0));
    let sd = _mm512_sqrt_pd(_mm512_max_pd(disc, v(0.0)));
    let nb = neg(bb);
    let z0 = _mm512_mul_pd(_mm512_sub_pd(nb, sd), v(c.inv_2aa));
    let z1 = _mm512_mul_pd(_mm512_add_pd(nb, sd), v(c.inv_2aa));
    let u = _mm512_mul_pd(neg(wd0), v(c.inv_dz));
    let w = _mm512_mul_pd(_mm512_sub_pd(v(c.dd), wd0), v(c.inv_dz));
    let (t0, t1) = (_mm512_min_pd(u, w), _mm512_max_pd(u, w));
    add(m, _mm512_max_pd(z0, t0), _mm512_min_pd(z1, t1));
    let some = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(lo, hi);
    // Voxel indices: centres z_k = z_min + (k + ½)·res inside [a.z + span].
    let to_k = |z: __m512d| {
        _mm512_sub_pd(_mm512_mul_pd(_mm512_sub_pd(_mm512_add_pd(z, v(c.a.z)), v(c.z_min)), v(c.inv_res)), v(0.5))
    };
    let (f0, f1) = (to_k(lo), to_k(hi));
    const FLOOR: i32 = _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC;
    const CEIL: i32 = _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC;
    let clamp = |k: __m512d| _mm512_min_pd(_mm512_max_pd(k, v(zs as f64)), v(ze as f64));
    let k0 = clamp(_mm512_roundscale_pd::<CEIL>(f0));
    let k1 = clamp(_mm512_add_pd(_mm512_roundscale_pd::<FLOOR>(f1), v(1.0)));
    let near = |f: __m512d| {
        let off = _mm512_sub_pd(f, _mm512_roundscale_pd::<FLOOR>(_mm512_add_pd(f, v(0.5))));
        _mm512_cmp_pd_mask::<_CMP_LT_OQ>(abs(off), v(TIE))
    };
    let tie = grazes | (some & (near(f0) | near(f1)));
    let k0 = _mm512_min_pd(k0, k1);
    let mut out = Runs { k0: [0; 8], k1: [0; 8], some: some & !tie & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(k0, k1), tie };
    // Whole numbers within the column's 0..nz: converted exactly.
    _mm256_storeu_si256(out.k0.as_mut_ptr().cast(), _mm512_cvttpd_epi32(k0));
    _mm256_storeu_si256(out.k1.as_mut_ptr().cast(), _mm512_cvttpd_epi32(k1));
    out
}
