//! The inner loops of inference, each with a portable version and, on x86_64, AVX-512 and
//! AVX2 + FMA ones chosen at run time; the tests hold every version to the plain definition.
//!
//! * [`affine`]: y = b + x·W for a batch of rows (samples, or bodies), W row-major `k × m`.
//!   The vector kernels keep a tile of rows × outputs in registers and stream W once per tile
//!   (AVX-512: up to 8 rows × 48 outputs in 24 of 32 registers, one row × 192 or two × 64;
//!   AVX2: up to 6 rows × 16 outputs in 12 of 16, one row × 64), so a batch of n rows reads the
//!   weights once per tile instead of once per row; at n = 1 it is one pass over W, the
//!   memory-bound minimum, with eight FMA chains so their latency does not bound it.
//!   [`affine_half`] is the same over half-precision W (converted exactly as it is loaded).
//! * [`tanh`]: tanh through a range-reduced exponential (Taylor to degree 6 on
//!   |r| ≤ ln2/2, error < 2e-7), written so the compiler vectorises it; std's tanh is a scalar
//!   libm call and was a third of the sampled-futures time. [`exp`] (the variances from
//!   log-variances) is the same exponential.
//!
//! * [`denormalise`]: flat unit-limb poses back to metres with a person's bone lengths (the
//!   sampled futures' world frame). AVX-512 holds a frame's 27 values in two registers, two
//!   frames' bones in one for the square roots and divisions, and builds each joint from the
//!   root with permuted offsets; the same operations in the same order as the scalar loop, so
//!   the same bits (2.2× the scalar loop on a Zen 5).
//! * [`place_frames`]: a body's sampled futures of every limb decoded, moved by the
//!   calibration's sample map and written over the held pose into their joints' slots of the
//!   flat frames (AVX-512: frame by frame, each limb's decoding terms in registers for every
//!   sample, its ≤ 15 values merged into the frame's two registers by masked permutes, each
//!   frame stored once), each value's multiplies and adds unfused, as the scalar loop does
//!   them.
//!
//! Every kernel computes each output the same way whatever the batch (the bias, then the
//! inputs' terms in order), so a body's forecast does not depend on who shared its batch. The
//! vector kernels fuse each multiply-add and agree bit for bit with each other; the portable
//! one fuses where the build targets FMA and otherwise rounds twice (within 1e-6 relative).

use crate::forecast::PATH_VALUES as PATH; // a flat normalised pose: root, then unit-limb joints
use anticipate_core::skeleton::{Joint, JOINT_COUNT};

static PORTABLE_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The instruction sets the kernels can use, best first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    /// AVX2 with FMA and F16C (the half-precision conversions).
    Avx2Fma,
    Portable,
}

impl Isa {
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "AVX-512",
            Isa::Avx2Fma => "AVX2 + FMA",
            Isa::Portable => "portable",
        }
    }
}

/// What the CPU offers, unless `ANTICIPATE_PORTABLE_KERNELS` is set.
fn detected() -> Isa {
    static HAS: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        if std::env::var_os("ANTICIPATE_PORTABLE_KERNELS").is_some() {
            return Isa::Portable;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
                && std::arch::is_x86_feature_detected!("f16c")
            {
                return Isa::Avx2Fma;
            }
        }
        Isa::Portable
    })
}

/// Whether the CPU has what the AVX2 half-precision kernel needs.
fn half_vector() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        return std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("f16c");
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// The kernels that run: the best the CPU has, or the portable ones if
/// `ANTICIPATE_PORTABLE_KERNELS` is set or [`set_portable_only`] was asked for (the bench
/// compares both in one run).
pub fn isa() -> Isa {
    if PORTABLE_ONLY.load(std::sync::atomic::Ordering::Relaxed) {
        Isa::Portable
    } else {
        detected()
    }
}

/// Runs the portable kernels only (true) or the best the CPU has (false).
pub fn set_portable_only(on: bool) {
    PORTABLE_ONLY.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// y (n × m) = b + x (n × k) · w (k × m); every slice row-major, y overwritten.
pub fn affine(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32], y: &mut [f32]) {
    assert!(x.len() == n * k && w.len() == k * m && b.len() == m && y.len() == n * m, "affine: shapes");
    match isa() {
        // SAFETY: the CPU has the instructions each kernel is compiled for (`detected`); the
        // shapes were checked above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::affine_avx512(x, n, k, w, m, b, y) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => unsafe { avx2::affine_avx2(x, n, k, w, m, b, y) },
        _ => affine_portable(x, n, k, w, m, b, y),
    }
}

/// a·b + c in one rounding where the build targets FMA (as the vector kernels compute it), else
/// in two: without the instruction `mul_add` is a library call per term, 50× slower.
#[inline(always)]
fn fused(a: f32, b: f32, c: f32) -> f32 {
    if cfg!(target_feature = "fma") {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The definition, in an order that vectorises: each weight row is used for four rows of x
/// while their outputs stay in L1. Inlined, so a caller compiled for AVX2 gets AVX2 code.
#[inline(always)]
pub fn affine_portable(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32], y: &mut [f32]) {
    for r in 0..n {
        y[r * m..(r + 1) * m].copy_from_slice(b);
    }
    for r0 in (0..n).step_by(4) {
        let rows = (n - r0).min(4);
        for i in 0..k {
            let wi = &w[i * m..(i + 1) * m];
            for r in r0..r0 + rows {
                let xi = x[r * k + i];
                for (yo, wo) in y[r * m..(r + 1) * m].iter_mut().zip(wi) {
                    *yo = fused(xi, *wo, *yo);
                }
            }
        }
    }
}

/// One instruction set's entry points, compiled for its features: `affine` over f32 and over
/// half-precision W (rows `ws` apart, a multiple of [`HALF_ROW_ALIGN`], ≥ m) from the module's
/// generic `affine`, and the portable tanh and exp, which the compiler vectorises for them.
#[cfg(target_arch = "x86_64")]
macro_rules! entry_points {
    ($features:literal, $half_features:literal, $affine:ident, $affine_half:ident, $tanh:ident, $exp:ident) => {
        #[target_feature(enable = $features)]
        pub unsafe fn $affine(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32], y: &mut [f32]) {
            let o = Operands { x: x.as_ptr(), k, w: w.as_ptr(), ws: m, m, b: b.as_ptr(), y: y.as_mut_ptr() };
            affine(n, o)
        }

        #[target_feature(enable = $half_features)]
        #[allow(clippy::too_many_arguments)]
        pub unsafe fn $affine_half(
            x: &[f32],
            n: usize,
            k: usize,
            w: &[u16],
            ws: usize,
            m: usize,
            b: &[f32],
            y: &mut [f32],
        ) {
            let o = Operands { x: x.as_ptr(), k, w: w.as_ptr(), ws, m, b: b.as_ptr(), y: y.as_mut_ptr() };
            affine(n, o)
        }

        #[target_feature(enable = $features)]
        pub unsafe fn $tanh(v: &mut [f32]) {
            super::tanh_portable(v)
        }

        #[target_feature(enable = $features)]
        pub unsafe fn $exp(v: &mut [f32]) {
            super::exp_portable(v)
        }
    };
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// A weight element the kernel loads 16 of into f32 lanes: f32, or half-precision bits
    /// (AVX-512F's exact conversion) whose rows are padded with zeros to a multiple of 16, so
    /// a load never leaves its row and never needs a mask (the padding lanes are not stored).
    pub trait Weight: Copy {
        unsafe fn load16(p: *const Self, mask: __mmask16) -> __m512;
    }

    impl Weight for f32 {
        #[inline(always)]
        unsafe fn load16(p: *const f32, mask: __mmask16) -> __m512 {
            _mm512_maskz_loadu_ps(mask, p)
        }
    }

    impl Weight for u16 {
        #[inline(always)]
        unsafe fn load16(p: *const u16, _mask: __mmask16) -> __m512 {
            _mm512_cvtph_ps(_mm256_loadu_si256(p.cast()))
        }
    }

    /// Where a call's operands are: x (`k` per row), W (`k` rows `ws` apart), b, y (`m` per row).
    #[derive(Clone, Copy)]
    struct Operands<T> {
        x: *const f32,
        k: usize,
        w: *const T,
        ws: usize,
        m: usize,
        b: *const f32,
        y: *mut f32,
    }

    /// One tile: `R` rows (≤ 8) × `V` vectors of 16 outputs (≤ 12) starting at column `c`;
    /// the last vector masked by `tail` (all ones unless it is the row's end). 8 × 3 is 24
    /// accumulators, 3 weight vectors and a broadcast: 28 of the 32 registers, and 24 FMAs per
    /// 192 bytes of W read (L2 keeps up). 2 × 4 is eight accumulators: eight independent FMA
    /// chains, what the two FMA units need to hide their latency. 1 × 12 (24 registers) reads
    /// 192 outputs' weights of each W row in one run: a one-row product only streams W, and
    /// fewer, longer runs per row stream it faster than 1 × 8 did.
    #[inline(always)]
    unsafe fn tile<T: Weight, const R: usize, const V: usize>(o: Operands<T>, c: usize, tail: __mmask16) {
        let mask = |v: usize| if v + 1 == V { tail } else { 0xffff };
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        for v in 0..V {
            let bv = _mm512_maskz_loadu_ps(mask(v), o.b.add(c + 16 * v));
            for row in acc.iter_mut() {
                row[v] = bv;
            }
        }
        for i in 0..o.k {
            let wi = o.w.add(i * o.ws + c);
            let mut wv = [_mm512_setzero_ps(); V];
            for (v, slot) in wv.iter_mut().enumerate() {
                *slot = T::load16(wi.add(16 * v), mask(v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xr = _mm512_set1_ps(*o.x.add(r * o.k + i));
                for v in 0..V {
                    row[v] = _mm512_fmadd_ps(xr, wv[v], row[v]);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, a) in row.iter().enumerate() {
                _mm512_mask_storeu_ps(o.y.add(r * o.m + c + 16 * v), mask(v), *a);
            }
        }
    }

    /// `R` rows, every column: tiles of `16 · V` (≤ 192) outputs and one narrower (masked)
    /// last tile.
    #[inline(always)]
    unsafe fn rows<T: Weight, const R: usize, const V: usize>(o: Operands<T>) {
        let mut c = 0;
        while c + 16 * V <= o.m {
            tile::<T, R, V>(o, c, 0xffff);
            c += 16 * V;
        }
        let left = o.m - c;
        if left == 0 {
            return;
        }
        let tail: __mmask16 = if left.is_multiple_of(16) { 0xffff } else { (1u16 << (left % 16)) - 1 };
        match left.div_ceil(16) {
            1 => tile::<T, R, 1>(o, c, tail),
            2 => tile::<T, R, 2>(o, c, tail),
            3 => tile::<T, R, 3>(o, c, tail),
            4 => tile::<T, R, 4>(o, c, tail),
            5 => tile::<T, R, 5>(o, c, tail),
            6 => tile::<T, R, 6>(o, c, tail),
            7 => tile::<T, R, 7>(o, c, tail),
            8 => tile::<T, R, 8>(o, c, tail),
            9 => tile::<T, R, 9>(o, c, tail),
            10 => tile::<T, R, 10>(o, c, tail),
            11 => tile::<T, R, 11>(o, c, tail),
            _ => tile::<T, R, 12>(o, c, tail),
        }
    }

    #[inline(always)]
    unsafe fn affine<T: Weight>(n: usize, o: Operands<T>) {
        // The rows spread evenly over ⌈n/8⌉ tiles (50 samples: 8 + 6 × 7, not 6 × 8 + 2): a
        // tile of few rows waits on its few accumulators' FMA latency, so it costs nearly what
        // a full one does; one or two rows take wider tiles (eight or more accumulators), which
        // at matrix-vector took 8-16 % off the mean's networks against 1 × 48 (three chains). A
        // row's sums run in the same order whatever its tile: the result does not depend on the
        // batch.
        let tiles = n.div_ceil(8);
        let mut r = 0;
        for t in 0..tiles {
            let count = n / tiles + usize::from(t < n % tiles);
            let o = Operands { x: o.x.add(r * o.k), y: o.y.add(r * o.m), ..o };
            match count {
                1 => rows::<T, 1, 12>(o),
                2 => rows::<T, 2, 4>(o),
                3 => rows::<T, 3, 3>(o),
                4 => rows::<T, 4, 3>(o),
                5 => rows::<T, 5, 3>(o),
                6 => rows::<T, 6, 3>(o),
                7 => rows::<T, 7, 3>(o),
                _ => rows::<T, 8, 3>(o),
            }
            r += count;
        }
    }

    entry_points!("avx512f", "avx512f", affine_avx512, affine_half_avx512, tanh_avx512, exp_avx512);

    /// [`super::denormalise`] two frames at a time: lane 3j + a of a frame's two registers
    /// holds joint j's axis a (27 of 32 lanes). A permute brings each joint's parent beside
    /// it; each bone's squared length is summed over its three lanes in the scalar order
    /// (lane shifts); the two frames' sixteen bones share one register for one square root
    /// and one division, spread back to their lanes; each joint is then the root plus its
    /// ancestors' offsets, added root side first as the scalar loop adds them, the offsets
    /// permuted into place off that chain of additions.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn denormalise_avx512(src: &[f32], bone_m: &[f32; super::JOINT_COUNT], dst: &mut [f32]) {
        use super::{PoseLanes, BONES, PATH, POSE};
        let t = PoseLanes::get();
        let ints = |v: &[i32; 16]| _mm512_loadu_si512(v.as_ptr().cast());
        let pair = |v: &[[i32; 16]; 2]| [ints(&v[0]), ints(&v[1])];
        let (par, pack, second) = (pair(&t.parent), ints(&t.pack), ints(&t.second));
        let spreads = [pair(&t.spread[0]), pair(&t.spread[1])];
        // At most one level per bone: a fixed array, no allocation per call.
        let mut anc = [[_mm512_setzero_si512(); 2]; BONES];
        for (a, v) in anc.iter_mut().zip(&t.ancestor) {
            *a = pair(v);
        }
        let root_axis = pair(&t.root_axis);
        let bone = {
            let v: [f32; 16] = std::array::from_fn(|i| bone_m[1 + i % BONES]);
            _mm512_loadu_ps(v.as_ptr())
        };
        let tail: __mmask16 = (1u32 << (POSE - 16)) as u16 - 1;
        let floor = _mm512_set1_ps(1e-12);
        let zero = _mm512_setzero_ps();
        let frames = src.len() / PATH;
        // Macros, not closures: a closure over vectors was not inlined and spilled them.
        macro_rules! perm {
            ($v:expr, $idx:expr) => {
                [_mm512_permutex2var_ps($v[0], $idx[0], $v[1]), _mm512_permutex2var_ps($v[0], $idx[1], $v[1])]
            };
        }
        // One frame's unit-limb directions, and its bones' squared lengths packed in lanes 0..8.
        macro_rules! front {
            ($f:expr) => {{
                let s = src.as_ptr().add($f * PATH);
                let u = [_mm512_loadu_ps(s.add(3)), _mm512_maskz_loadu_ps(tail, s.add(19))];
                let p = perm!(u, par);
                let d = [_mm512_sub_ps(u[0], p[0]), _mm512_sub_ps(u[1], p[1])];
                let lo = _mm512_castps_si512(_mm512_mul_ps(d[0], d[0]));
                let hi = _mm512_castps_si512(_mm512_mul_ps(d[1], d[1]));
                let (z, f) = (_mm512_castps_si512(zero), _mm512_castsi512_ps);
                // Lane 3j: (x² + y²) + z² of bone j, as the scalar loop sums it.
                let n0 = _mm512_add_ps(
                    _mm512_add_ps(f(lo), f(_mm512_alignr_epi32::<1>(hi, lo))),
                    f(_mm512_alignr_epi32::<2>(hi, lo)),
                );
                let n1 = _mm512_add_ps(
                    _mm512_add_ps(f(hi), f(_mm512_alignr_epi32::<1>(z, hi))),
                    f(_mm512_alignr_epi32::<2>(z, hi)),
                );
                (d, _mm512_permutex2var_ps(n0, pack, n1))
            }};
        }
        // A frame's offsets: each joint's direction times its bone's scale (the root's zero).
        macro_rules! step {
            ($d:expr, $k:expr, $scale:expr) => {
                [
                    _mm512_mul_ps($d[0], _mm512_maskz_permutexvar_ps(t.jointed[0], spreads[$k][0], $scale)),
                    _mm512_mul_ps($d[1], _mm512_maskz_permutexvar_ps(t.jointed[1], spreads[$k][1], $scale)),
                ]
            };
        }
        macro_rules! root {
            ($f:expr) => {{
                let r = _mm512_loadu_ps(src.as_ptr().add($f * PATH));
                [_mm512_permutexvar_ps(root_axis[0], r), _mm512_permutexvar_ps(root_axis[1], r)]
            }};
        }
        let mut f = 0;
        while f < frames {
            // The last frame of an odd count is paired with itself (stored twice, the same).
            let g = (f + 1).min(frames - 1);
            let ((da, na), (db, nb)) = (front!(f), front!(g));
            let n = _mm512_sqrt_ps(_mm512_mask_permutexvar_ps(na, 0xFF00, second, nb));
            let scale = _mm512_maskz_div_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(n, floor), bone, n);
            let (sa, sb) = (step!(da, 0, scale), step!(db, 1, scale));
            let (mut xa, mut xb) = (root!(f), root!(g));
            // `deep` has one entry per level: the zip stops at the deepest.
            for (idx, m) in anc.iter().zip(&t.deep) {
                let (pa, pb) = (perm!(sa, idx), perm!(sb, idx));
                xa = [_mm512_mask_add_ps(xa[0], m[0], xa[0], pa[0]), _mm512_mask_add_ps(xa[1], m[1], xa[1], pa[1])];
                xb = [_mm512_mask_add_ps(xb[0], m[0], xb[0], pb[0]), _mm512_mask_add_ps(xb[1], m[1], xb[1], pb[1])];
            }
            let (oa, ob) = (dst.as_mut_ptr().add(f * POSE), dst.as_mut_ptr().add(g * POSE));
            _mm512_storeu_ps(oa, xa[0]);
            _mm512_mask_storeu_ps(oa.add(16), tail, xa[1]);
            _mm512_storeu_ps(ob, xb[0]);
            _mm512_mask_storeu_ps(ob.add(16), tail, xb[1]);
            f += 2;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod place_x86 {
    use super::{Placement, PATH};
    use std::arch::x86_64::*;

    /// One limb's placement in registers: where each of a frame's two registers takes its
    /// lanes from (`lo`, `hi`) and which lanes are the limb's (`keep`).
    struct Lanes<'a> {
        p: &'a Placement<'a>,
        lo: __m512i,
        hi: __m512i,
        keep: [u16; 2],
        mask: __mmask16,
        add: Option<__m512>,
    }

    impl<'a> Lanes<'a> {
        #[inline(always)]
        unsafe fn new(p: &'a Placement<'a>) -> Self {
            let (mut idx, mut keep) = ([[0i32; 16]; 2], [0u16; 2]);
            for (q, slot) in p.slots.iter().enumerate() {
                for a in 0..3 {
                    let l = slot + a;
                    idx[l / 16][l % 16] = (3 * q + a) as i32;
                    keep[l / 16] |= 1 << (l % 16);
                }
            }
            let ints = |v: &[i32; 16]| _mm512_loadu_si512(v.as_ptr().cast());
            let add = p.add.map(|r| {
                let lanes: [f32; 16] = std::array::from_fn(|i| r[i % 3]);
                _mm512_loadu_ps(lanes.as_ptr())
            });
            let mask = ((1u32 << p.frame_dim) - 1) as u16;
            Self { p, lo: ints(&idx[0]), hi: ints(&idx[1]), keep, mask, add }
        }
    }

    /// [`super::place_frames`]: frame by frame, each limb's decoding terms of the frame held in
    /// registers for every sample (a missing map or root is a multiply by 1 and an add of
    /// −0.0, which change no bits), each sample's frame built in two registers from the held
    /// frame with every limb's lanes merged in by masked permutes in the limbs' order, then
    /// stored once.
    ///
    /// # Safety
    /// AVX-512F; `out` has room for `samples · frames · PATH` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn place_frames_avx512(
        limbs: &[(&[f32], Placement)],
        hold: &[f32; PATH],
        frames: usize,
        samples: usize,
        out: *mut f32,
    ) {
        match limbs.len() {
            0 => frames_of::<0>(limbs, hold, frames, samples, out),
            1 => frames_of::<1>(limbs, hold, frames, samples, out),
            2 => frames_of::<2>(limbs, hold, frames, samples, out),
            3 => frames_of::<3>(limbs, hold, frames, samples, out),
            4 => frames_of::<4>(limbs, hold, frames, samples, out),
            _ => unreachable!("`place_frames` takes the portable loop for more than four limbs"),
        }
    }

    #[inline(always)]
    unsafe fn frames_of<const N: usize>(
        limbs: &[(&[f32], Placement)],
        hold: &[f32; PATH],
        frames: usize,
        samples: usize,
        out: *mut f32,
    ) {
        let lanes: [Lanes; N] = std::array::from_fn(|i| Lanes::new(&limbs[i].1));
        let tail: __mmask16 = ((1u32 << (PATH - 16)) - 1) as u16;
        let (h0, h1) = (_mm512_loadu_ps(hold.as_ptr()), _mm512_maskz_loadu_ps(tail, hold.as_ptr().add(16)));
        let (one, minus_zero) = (_mm512_set1_ps(1.0), _mm512_set1_ps(-0.0));
        for k in 0..frames {
            // [scale, offset, gain, shift, add] of each limb at frame k.
            let terms: [[__m512; 5]; N] = std::array::from_fn(|i| {
                let l = &lanes[i];
                let at = k * l.p.frame_dim;
                let load = |base: *const f32| _mm512_maskz_loadu_ps(l.mask, base.add(at));
                let (g, h) = match l.p.map {
                    Some((g, h)) => (load(g.as_ptr()), load(h.as_ptr())),
                    None => (one, minus_zero),
                };
                [load(l.p.scale.as_ptr()), load(l.p.offset.as_ptr()), g, h, l.add.unwrap_or(minus_zero)]
            });
            for r in 0..samples {
                let (mut a, mut b) = (h0, h1);
                for i in 0..N {
                    let (l, t) = (&lanes[i], &terms[i]);
                    let fd = l.p.frame_dim;
                    let y = _mm512_maskz_loadu_ps(l.mask, limbs[i].0.as_ptr().add((r * frames + k) * fd));
                    let v = _mm512_add_ps(_mm512_mul_ps(y, t[0]), t[1]);
                    let v = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(v, t[2]), t[3]), t[4]);
                    a = _mm512_mask_permutexvar_ps(a, l.keep[0], l.lo, v);
                    b = _mm512_mask_permutexvar_ps(b, l.keep[1], l.hi, v);
                }
                let frame = out.add((r * frames + k) * PATH);
                _mm512_storeu_ps(frame, a);
                _mm512_mask_storeu_ps(frame.add(16), tail, b);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// The first `n` (1..=8) lanes set.
    #[inline(always)]
    unsafe fn lanes(n: usize) -> __m256i {
        _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))
    }

    /// A weight element the kernel loads 8 of into f32 lanes: f32, or half-precision bits
    /// (F16C's exact conversion), whose rows are padded to a multiple of 8 with zeros so a
    /// load never needs a mask.
    pub trait Weight: Copy {
        /// 8 weights from `p`, of which the first `tail` lanes count when `masked`.
        unsafe fn load8(p: *const Self, masked: bool, tail: __m256i) -> __m256;
    }

    impl Weight for f32 {
        #[inline(always)]
        unsafe fn load8(p: *const f32, masked: bool, tail: __m256i) -> __m256 {
            if masked {
                _mm256_maskload_ps(p, tail)
            } else {
                _mm256_loadu_ps(p)
            }
        }
    }

    impl Weight for u16 {
        #[inline(always)]
        unsafe fn load8(p: *const u16, _masked: bool, _tail: __m256i) -> __m256 {
            _mm256_cvtph_ps(_mm_loadu_si128(p.cast()))
        }
    }

    /// Where a call's operands are: x (`k` per row), W (`k` rows `ws` apart), b, y (`m` per row).
    #[derive(Clone, Copy)]
    struct Operands<T> {
        x: *const f32,
        k: usize,
        w: *const T,
        ws: usize,
        m: usize,
        b: *const f32,
        y: *mut f32,
    }

    /// One tile: `R` rows × `V` vectors of 8 outputs starting at column `c`, the last vector
    /// `tail` lanes wide (masked loads and stores only if `MASKED`). 6 × 2 is 12 accumulators,
    /// 2 weight vectors and a broadcast of the 16 registers; 1 × 8 is eight independent FMA
    /// chains, enough to hide the FMA latency at matrix-vector.
    #[inline(always)]
    unsafe fn tile<T: Weight, const R: usize, const V: usize, const MASKED: bool>(
        o: Operands<T>,
        c: usize,
        tail: usize,
    ) {
        let tail = lanes(tail);
        let last = |v: usize| MASKED && v + 1 == V;
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        for v in 0..V {
            let bv = f32::load8(o.b.add(c + 8 * v), last(v), tail);
            for row in acc.iter_mut() {
                row[v] = bv;
            }
        }
        for i in 0..o.k {
            let wi = o.w.add(i * o.ws + c);
            let mut wv = [_mm256_setzero_ps(); V];
            for (v, slot) in wv.iter_mut().enumerate() {
                *slot = T::load8(wi.add(8 * v), last(v), tail);
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xr = _mm256_broadcast_ss(&*o.x.add(r * o.k + i));
                for v in 0..V {
                    row[v] = _mm256_fmadd_ps(xr, wv[v], row[v]);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, a) in row.iter().enumerate() {
                let p = o.y.add(r * o.m + c + 8 * v);
                if last(v) {
                    _mm256_maskstore_ps(p, tail, *a);
                } else {
                    _mm256_storeu_ps(p, *a);
                }
            }
        }
    }

    /// One row, every column: tiles of 64 and one narrower (masked) last tile.
    #[inline(always)]
    unsafe fn row<T: Weight>(o: Operands<T>) {
        let mut c = 0;
        while c + 64 <= o.m {
            tile::<T, 1, 8, false>(o, c, 8);
            c += 64;
        }
        let left = o.m - c;
        if left == 0 {
            return;
        }
        let (v, tail) = (left.div_ceil(8), left - 8 * (left.div_ceil(8) - 1));
        match v {
            1 => tile::<T, 1, 1, true>(o, c, tail),
            2 => tile::<T, 1, 2, true>(o, c, tail),
            3 => tile::<T, 1, 3, true>(o, c, tail),
            4 => tile::<T, 1, 4, true>(o, c, tail),
            5 => tile::<T, 1, 5, true>(o, c, tail),
            6 => tile::<T, 1, 6, true>(o, c, tail),
            7 => tile::<T, 1, 7, true>(o, c, tail),
            _ => tile::<T, 1, 8, true>(o, c, tail),
        }
    }

    /// `R` rows × the `width` (≤ 16) columns from `c`.
    #[inline(always)]
    unsafe fn strip<T: Weight, const R: usize>(o: Operands<T>, c: usize, width: usize) {
        match width {
            16 => tile::<T, R, 2, false>(o, c, 8),
            9.. => tile::<T, R, 2, true>(o, c, width - 8),
            _ => tile::<T, R, 1, true>(o, c, width),
        }
    }

    #[inline(always)]
    unsafe fn affine<T: Weight>(n: usize, o: Operands<T>) {
        if n == 1 {
            return row(o);
        }
        // The rows spread evenly over ⌈n/6⌉ tiles, as the AVX-512 kernel does over ⌈n/8⌉;
        // columns outer, so a strip of W (k × 16) stays in L1 while every tile of rows uses it.
        let tiles = n.div_ceil(6);
        let mut c = 0;
        while c < o.m {
            let width = (o.m - c).min(16);
            let mut r = 0;
            for t in 0..tiles {
                let count = n / tiles + usize::from(t < n % tiles);
                let o = Operands { x: o.x.add(r * o.k), y: o.y.add(r * o.m), ..o };
                match count {
                    1 => strip::<T, 1>(o, c, width),
                    2 => strip::<T, 2>(o, c, width),
                    3 => strip::<T, 3>(o, c, width),
                    4 => strip::<T, 4>(o, c, width),
                    5 => strip::<T, 5>(o, c, width),
                    _ => strip::<T, 6>(o, c, width),
                }
                r += count;
            }
            c += width;
        }
    }

    entry_points!("avx2,fma", "avx2,fma,f16c", affine_avx2, affine_half_avx2, tanh_avx2, exp_avx2);
}

/// Rows of half-precision weights are padded to this many values (one AVX-512 load, two AVX2
/// ones).
pub const HALF_ROW_ALIGN: usize = 16;

/// y (n × m) = b + x (n × k) · w (k × m), W as IEEE half-precision bits in rows `ws` apart
/// (`ws` a multiple of [`HALF_ROW_ALIGN`], ≥ m, the padding zeros); every weight converted
/// exactly to f32, so the result is bit for bit [`affine`]'s on the converted weights.
#[allow(clippy::too_many_arguments)]
pub fn affine_half(x: &[f32], n: usize, k: usize, w: &[u16], ws: usize, m: usize, b: &[f32], y: &mut [f32]) {
    assert!(
        x.len() == n * k
            && ws >= m
            && ws.is_multiple_of(HALF_ROW_ALIGN)
            && w.len() == k * ws
            && b.len() == m
            && y.len() == n * m,
        "affine_half: shapes"
    );
    #[cfg(target_arch = "x86_64")]
    if isa() == Isa::Avx512 {
        // SAFETY: the CPU has AVX-512F (`isa`); the shapes were checked above, and rows a
        // multiple of 16 apart keep every unmasked load inside its row.
        unsafe { x86::affine_half_avx512(x, n, k, w, ws, m, b, y) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa() != Isa::Portable && half_vector() {
        // SAFETY: the CPU has AVX2, FMA and F16C (`half_vector`); the shapes were checked above.
        unsafe { avx2::affine_half_avx2(x, n, k, w, ws, m, b, y) };
        return;
    }
    affine_half_portable(x, n, k, w, ws, m, b, y)
}

/// IEEE half-precision bits to f32, exactly, in integer arithmetic that vectorises (the `half`
/// crate's scalar conversion took 2.4 ns a weight here without F16C): the exponent rebiased,
/// zeros and subnormals through one float subtraction, infinities and NaN kept.
#[inline(always)]
pub fn half_to_f32(h: u16) -> f32 {
    const SHIFTED_EXP: u32 = 0x7c00 << 13;
    let mut o = (u32::from(h) & 0x7fff) << 13;
    let exp = o & SHIFTED_EXP;
    o += (127 - 15) << 23;
    if exp == SHIFTED_EXP {
        o += (128 - 16) << 23;
    } else if exp == 0 {
        o += 1 << 23;
        o = (f32::from_bits(o) - f32::from_bits(113 << 23)).to_bits();
    }
    f32::from_bits(o | (u32::from(h) & 0x8000) << 16)
}

/// [`affine_half`]'s definition: each weight row converted, then [`affine_portable`]'s order.
#[allow(clippy::too_many_arguments)]
pub fn affine_half_portable(x: &[f32], n: usize, k: usize, w: &[u16], ws: usize, m: usize, b: &[f32], y: &mut [f32]) {
    for r in 0..n {
        y[r * m..(r + 1) * m].copy_from_slice(b);
    }
    let mut wi = vec![0.0f32; m];
    for i in 0..k {
        for (d, s) in wi.iter_mut().zip(&w[i * ws..i * ws + m]) {
            *d = half_to_f32(*s);
        }
        for r in 0..n {
            let xi = x[r * k + i];
            for (yo, wo) in y[r * m..(r + 1) * m].iter_mut().zip(&wi) {
                *yo = fused(xi, *wo, *yo);
            }
        }
    }
}

/// tanh in place, |error| < 2e-7 against f64.
pub fn tanh(v: &mut [f32]) {
    match isa() {
        // SAFETY: the CPU has the instructions each version is compiled for.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::tanh_avx512(v) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => unsafe { avx2::tanh_avx2(v) },
        _ => tanh_portable(v),
    }
}

/// e^x in place for x in [-20, 20] (log-variances clamped to [-12, 8], and halves of them),
/// relative error < 4e-7; std's exp is a scalar libm call per value.
pub fn exp(v: &mut [f32]) {
    match isa() {
        // SAFETY: the CPU has the instructions each version is compiled for.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::exp_avx512(v) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2Fma => unsafe { avx2::exp_avx2(v) },
        _ => exp_portable(v),
    }
}

#[inline(always)]
pub fn exp_portable(v: &mut [f32]) {
    for x in v.iter_mut() {
        *x = exp_reduced(*x);
    }
}

/// e^x for x in [-20, 20]: x = n·ln2 + r with |r| ≤ ln2/2, e^r by Taylor to degree 6, 2^n by
/// building the exponent bits. Integer n comes from the 1.5·2²³ trick (adding it leaves n in
/// the low mantissa bits), so there is no float-to-int conversion and the loop vectorises.
#[inline(always)]
fn exp_reduced(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const SHIFTER: f32 = 12_582_912.0; // 1.5·2²³
                                       // ln 2 in two parts, so r = x − n·ln2 keeps its low bits.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let t = fused(x, LOG2_E, SHIFTER);
    let n = t - SHIFTER;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p =
        1.0 + r * (1.0 + r * (1.0 / 2.0 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // t's bits are SHIFTER's plus n: move n + 127 into the exponent field.
    let pow2 = f32::from_bits(t.to_bits().wrapping_sub(SHIFTER.to_bits()).wrapping_add(127) << 23);
    p * pow2
}

#[inline(always)]
pub fn tanh_portable(v: &mut [f32]) {
    for x in v.iter_mut() {
        // tanh(±9) is ±1 in f32; the clamp keeps e^(2x) finite.
        let e = exp_reduced(2.0 * x.clamp(-9.0, 9.0));
        *x = 1.0 - 2.0 / (e + 1.0);
    }
}

/// Values per frame of a pose in metres: every joint.
const POSE: usize = 3 * JOINT_COUNT;
const _: () = assert!(POSE <= 32, "a pose fits two AVX-512 registers");
const _: () = assert!(PATH > 16 && PATH <= 32, "a flat frame fills one AVX-512 register and part of a second");

/// Bones of the skeleton: every joint but the root.
const BONES: usize = JOINT_COUNT - 1;

/// The skeleton as lane tables for the vector [`denormalise`] (a pose's 27 values over two
/// registers' 32 lanes, lane 3j + a for joint j's axis a), made once.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
struct PoseLanes {
    /// Each lane's joint's parent's lane (the root and unused lanes: their own).
    parent: [[i32; 16]; 2],
    /// Lane q < 8: bone q (joint q + 1)'s first lane, from a frame's two registers.
    pack: [i32; 16],
    /// Lanes 8.. take the second frame's packed bones (lanes 0..8 of its register).
    second: [i32; 16],
    /// Per frame of a pair, each lane's bone in the packed register.
    spread: [[[i32; 16]; 2]; 2],
    /// The lanes of a joint other than the root.
    jointed: [u16; 2],
    /// Per depth t ≥ 1: each lane's ancestor at depth t (its lane of the same axis) ...
    ancestor: Vec<[[i32; 16]; 2]>,
    /// ... for the lanes of joints at depth ≥ t.
    deep: Vec<[u16; 2]>,
    /// Each lane's axis: the root position broadcast from a frame's first three values.
    root_axis: [[i32; 16]; 2],
}

#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
impl PoseLanes {
    fn get() -> &'static Self {
        static LANES: std::sync::OnceLock<PoseLanes> = std::sync::OnceLock::new();
        LANES.get_or_init(|| {
            let depth = |j: Joint| std::iter::successors(j.parent(), |p| p.parent()).count();
            let joint = |l: usize| (l < POSE).then(|| Joint::ALL[l / 3]);
            let ints = |f: &dyn Fn(usize) -> usize| -> [[i32; 16]; 2] {
                std::array::from_fn(|h| std::array::from_fn(|i| f(16 * h + i) as i32))
            };
            let mask = |f: &dyn Fn(usize) -> bool| -> [u16; 2] {
                std::array::from_fn(|h| (0..16).filter(|i| f(16 * h + i)).fold(0, |m, i| m | (1 << i)))
            };
            let levels = Joint::ALL.iter().map(|j| depth(*j)).max().unwrap_or(0);
            let ancestor = |l: usize, t: usize| {
                let j = joint(l).expect("a pose lane");
                let a = std::iter::successors(Some(j), |p| p.parent()).find(|a| depth(*a) == t).expect("an ancestor");
                3 * a.index() + l % 3
            };
            let deep_enough = |l: usize, t: usize| joint(l).is_some_and(|j| depth(j) >= t);
            Self {
                parent: ints(&|l| match joint(l).and_then(|j| j.parent()) {
                    Some(p) => 3 * p.index() + l % 3,
                    None => l,
                }),
                pack: std::array::from_fn(|i| (3 * (1 + i % BONES)) as i32),
                second: std::array::from_fn(|i| i.saturating_sub(BONES) as i32),
                spread: std::array::from_fn(|k| ints(&|l| BONES * k + (l / 3).clamp(1, JOINT_COUNT) - 1)),
                jointed: mask(&|l| (3..POSE).contains(&l)),
                ancestor: (1..=levels).map(|t| ints(&|l| if deep_enough(l, t) { ancestor(l, t) } else { 0 })).collect(),
                deep: (1..=levels).map(|t| mask(&|l| deep_enough(l, t))).collect(),
                root_axis: ints(&|l| l % 3),
            }
        })
    }
}

/// Frames of flat normalised poses (`src`: `PATH` values each, the root in metres then the
/// unit-limb joints) to poses in metres (`dst`: `3 · JOINT_COUNT` each) with the person's bone
/// lengths: each joint at its parent plus the unit direction scaled to its bone (a bone of
/// length ≤ 1e-12 puts the joint on its parent) — `normalise::denormalise` in f32.
pub fn denormalise(src: &[f32], bone_m: &[f32; JOINT_COUNT], dst: &mut [f32]) {
    assert!(src.len().is_multiple_of(PATH) && dst.len() == src.len() / PATH * POSE, "denormalise: shapes");
    match isa() {
        // SAFETY: the CPU has AVX-512F; the shapes were checked above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::denormalise_avx512(src, bone_m, dst) },
        _ => denormalise_portable(src, bone_m, dst),
    }
}

/// [`denormalise`] joint by joint.
pub fn denormalise_portable(src: &[f32], bone_m: &[f32; JOINT_COUNT], dst: &mut [f32]) {
    let parents: [Option<usize>; JOINT_COUNT] = std::array::from_fn(|j| Joint::ALL[j].parent().map(|p| p.index()));
    for (src, dst) in src.chunks_exact(PATH).zip(dst.chunks_exact_mut(POSE)) {
        let (root, unit) = src.split_at(3);
        dst[..3].copy_from_slice(root);
        // Joint::ALL lists every parent before its children.
        for (j, parent) in parents.iter().enumerate() {
            let Some(p) = *parent else { continue };
            let d: [f32; 3] = std::array::from_fn(|a| unit[3 * j + a] - unit[3 * p + a]);
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let s = if n > 1e-12 { bone_m[j] / n } else { 0.0 };
            for a in 0..3 {
                dst[3 * j + a] = dst[3 * p + a] + d[a] * s;
            }
        }
    }
}

/// How one limb's sampled futures land in flat normalised frames ([`place_frames`]).
#[derive(Debug, Clone, Copy)]
pub struct Placement<'a> {
    /// The limb's values per frame: 3 per joint, at most 15 for the vector kernel.
    pub frame_dim: usize,
    /// Each joint's first value in a flat frame (`PATH_VALUES` long): the root's 0, joint j's
    /// 3 + 3j.
    pub slots: &'a [usize],
    /// A standardised value decodes as `y · scale + offset` (`frames · frame_dim` each) ...
    pub scale: &'a [f32],
    pub offset: &'a [f32],
    /// ... then the calibration's sample map moves it, `v · gain + shift` ...
    pub map: Option<(&'a [f32], &'a [f32])>,
    /// ... then per axis `add` (the root's last position) is added.
    pub add: Option<[f32; 3]>,
}

/// Every limb's sampled futures of one body at once: `out` becomes `samples` futures of
/// `frames` flat frames, each frame `hold` with the limbs' slots written over it in the
/// limbs' order (a later limb's slot wins) — what filling `out` with `hold` and
/// [`place_portable`]-ing each limb gives, the same bits, each frame stored once (the
/// placement per limb, over a held copy, took a fifth more time).
/// Each limb's rows are `samples · frames · frame_dim` values.
pub fn place_frames(
    limbs: &[(&[f32], Placement)],
    hold: &[f32; PATH],
    frames: usize,
    samples: usize,
    out: &mut Vec<f32>,
) {
    for (rows, p) in limbs {
        let n = frames * p.frame_dim;
        assert!(
            p.slots.len() * 3 == p.frame_dim
                && p.slots.iter().all(|s| s + 3 <= PATH)
                && p.scale.len() == n
                && p.offset.len() == n
                && p.map.is_none_or(|(g, h)| g.len() == n && h.len() == n)
                && rows.len() == samples * n,
            "place_frames: shapes"
        );
    }
    out.clear();
    match isa() {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 if limbs.len() <= 4 && limbs.iter().all(|(_, p)| p.frame_dim <= 15) => {
            let len = samples * frames * PATH;
            out.reserve(len);
            // SAFETY: the CPU has AVX-512F; the shapes were checked above; every masked load
            // stays within a frame's `frame_dim` values; each frame's two stores write all of
            // its `PATH` values (16, then 14 under the mask), so the `len` values are set.
            unsafe {
                place_x86::place_frames_avx512(limbs, hold, frames, samples, out.as_mut_ptr());
                out.set_len(len);
            }
        }
        _ => place_frames_portable(limbs, hold, frames, samples, out),
    }
}

/// [`place_frames`] as its definition: `hold` repeated, then each limb [`place_portable`]d.
pub fn place_frames_portable(
    limbs: &[(&[f32], Placement)],
    hold: &[f32; PATH],
    frames: usize,
    samples: usize,
    out: &mut Vec<f32>,
) {
    out.clear();
    for _ in 0..samples * frames {
        out.extend_from_slice(hold);
    }
    for (rows, p) in limbs {
        place_portable(rows, frames, p, out);
    }
}

/// One limb's sampled futures (`rows`: `frames · frame_dim` values each) decoded, mapped and
/// written into their joints' slots of flat frames (`dst`: `frames · PATH_VALUES` values per
/// row, the other slots untouched), value by value: a multiply then an add per step, in the
/// order of [`Placement`]'s fields.
pub fn place_portable(rows: &[f32], frames: usize, p: &Placement, dst: &mut [f32]) {
    let fd = p.frame_dim;
    if frames == 0 || fd == 0 {
        return;
    }
    for (y, out) in rows.chunks_exact(frames * fd).zip(dst.chunks_exact_mut(frames * PATH)) {
        for k in 0..frames {
            for (q, slot) in p.slots.iter().enumerate() {
                for a in 0..3 {
                    let i = k * fd + 3 * q + a;
                    let mut v = y[i] * p.scale[i] + p.offset[i];
                    if let Some((g, h)) = p.map {
                        v = v * g[i] + h[i];
                    }
                    if let Some(r) = p.add {
                        v += r[a];
                    }
                    out[k * PATH + slot + a] = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Placing: the vector kernel writes the scalar loop's bits into the limb's slots and
    /// nothing else, for every limb shape of the shipped models (the root with its position
    /// added, the torso's four joints, an arm's three spread out), with and without a map,
    /// signed zeros included (an add of 0 must not turn −0 into +0 where the loop keeps it).
    #[test]
    fn placing_every_limb_at_once_is_holding_then_placing_each_in_turn() {
        let mut rng = Rng::new(23);
        let (frames, samples) = (6, 5);
        let v = |rng: &mut Rng, len: usize| -> Vec<f32> {
            (0..len).map(|_| if rng.next_u64().is_multiple_of(7) { -0.0 } else { rng.normal() as f32 }).collect()
        };
        // The shipped limbs (the shoulders in the torso and in an arm: the later limb's win),
        // then one limb alone and none.
        let shapes: [&[Vec<usize>]; 3] =
            [&[vec![0], vec![6, 9, 12, 15], vec![12, 18, 24], vec![15, 21, 27]], &[vec![3, 27]], &[]];
        for shape in shapes {
            for (mapped, added) in [(false, false), (true, true), (true, false)] {
                let data: Vec<_> = shape
                    .iter()
                    .map(|slots| {
                        let n = frames * 3 * slots.len();
                        (v(&mut rng, samples * n), v(&mut rng, n), v(&mut rng, n), v(&mut rng, n), v(&mut rng, n))
                    })
                    .collect();
                let limbs: Vec<(&[f32], Placement)> = shape
                    .iter()
                    .zip(&data)
                    .enumerate()
                    .map(|(i, (slots, (rows, sc, of, g, h)))| {
                        let p = Placement {
                            frame_dim: 3 * slots.len(),
                            slots,
                            scale: sc,
                            offset: of,
                            map: mapped.then_some((&g[..], &h[..])),
                            add: (added && i == 0).then_some([0.25, -0.0, 1.5]),
                        };
                        (&rows[..], p)
                    })
                    .collect();
                let hold: [f32; PATH] = std::array::from_fn(|i| i as f32 * 0.5 - 3.0);
                let mut want = Vec::new();
                for _ in 0..samples * frames {
                    want.extend_from_slice(&hold);
                }
                for (rows, p) in &limbs {
                    place_portable(rows, frames, p, &mut want);
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                let (mut best, mut portable) = (vec![7.0; 3], vec![7.0; 11]);
                place_frames(&limbs, &hold, frames, samples, &mut best);
                place_frames_portable(&limbs, &hold, frames, samples, &mut portable);
                assert_eq!(bits(&portable), bits(&want), "portable, {} limbs", limbs.len());
                assert_eq!(
                    bits(&best),
                    bits(&want),
                    "{}, {} limbs map {mapped} add {added}",
                    isa().name(),
                    limbs.len()
                );
            }
        }
    }

    #[test]
    fn placing_is_the_scalar_loop_bit_for_bit_and_touches_only_the_limbs_slots() {
        let mut rng = Rng::new(17);
        let frames = 7;
        let value = |rng: &mut Rng| match rng.next_u64() % 9 {
            0 => -0.0,
            1 => 0.0,
            _ => rng.normal() as f32,
        };
        for slots in [vec![0], vec![6, 9, 12, 15], vec![12, 18, 24], vec![3, 27]] {
            let fd = 3 * slots.len();
            let n = frames * fd;
            for (mapped, added) in [(false, false), (true, false), (false, true), (true, true)] {
                let v = |rng: &mut Rng, len: usize| -> Vec<f32> { (0..len).map(|_| value(rng)).collect() };
                let (scale, offset, gain, shift) = (v(&mut rng, n), v(&mut rng, n), v(&mut rng, n), v(&mut rng, n));
                let rows = v(&mut rng, 3 * n);
                let p = Placement {
                    frame_dim: fd,
                    slots: &slots,
                    scale: &scale,
                    offset: &offset,
                    map: mapped.then_some((&gain[..], &shift[..])),
                    add: added.then_some([0.0, -0.0, 1.5]),
                };
                let sentinel = f32::from_bits(0x7fc0_1234);
                let mut want = vec![sentinel; 3 * frames * PATH];
                place_portable(&rows, frames, &p, &mut want);
                for r in 0..3 {
                    for k in 0..frames {
                        for l in 0..PATH {
                            let got = want[(r * frames + k) * PATH + l];
                            match slots.iter().position(|s| (*s..s + 3).contains(&l)) {
                                Some(q) => {
                                    let a = l - slots[q];
                                    let i = k * fd + 3 * q + a;
                                    let mut x = rows[r * n + i] * scale[i] + offset[i];
                                    if mapped {
                                        x = x * gain[i] + shift[i];
                                    }
                                    if added {
                                        x += [0.0, -0.0, 1.5][a];
                                    }
                                    assert_eq!(got.to_bits(), x.to_bits(), "row {r} frame {k} lane {l}");
                                }
                                None => assert_eq!(got.to_bits(), sentinel.to_bits(), "lane {l} is not the limb's"),
                            }
                        }
                    }
                }
            }
        }
    }

    /// The vector denormalisation gives the scalar loop's bits, degenerate bones (zero and
    /// below the floor) included, and the scalar loop is the f64 inverse of the normalisation.
    #[test]
    fn denormalise_is_the_scalar_loop_bit_for_bit_and_the_definition() {
        let mut rng = Rng::new(12);
        let frames = 37;
        let mut src: Vec<f32> = (0..frames * PATH).map(|_| rng.normal() as f32 * 0.7).collect();
        // Frame 3: every joint on the root (zero bones); frame 5: the right elbow 1e-13 from
        // its shoulder; frame 6: a NaN joint.
        src[3 * PATH + 3..4 * PATH].fill(0.25);
        let (sh, el) = (3 + 3 * Joint::RShoulder.index(), 3 + 3 * Joint::RElbow.index());
        for a in 0..3 {
            src[5 * PATH + el + a] = src[5 * PATH + sh + a] + if a == 0 { 1e-13 } else { 0.0 };
        }
        src[6 * PATH + 3 + 3 * Joint::LHand.index()] = f32::NAN;
        let bone_m: [f32; JOINT_COUNT] = std::array::from_fn(|j| 0.1 + 0.05 * j as f32);
        let mut scalar = vec![0f32; frames * POSE];
        denormalise_portable(&src, &bone_m, &mut scalar);
        let mut best = vec![0f32; frames * POSE];
        denormalise(&src, &bone_m, &mut best);
        for (i, (a, b)) in best.iter().zip(&scalar).enumerate() {
            assert!(
                a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                "{} value {i}: {a} against {b}",
                isa().name()
            );
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            let mut v = vec![0f32; frames * POSE];
            // SAFETY: the CPU has AVX-512F.
            unsafe { x86::denormalise_avx512(&src, &bone_m, &mut v) };
            assert!(v.iter().zip(&scalar).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));
        }
        // Against the definition in f64, where the frame is not degenerate.
        let bones = anticipate_core::normalise::BoneLengths(std::array::from_fn(|j| bone_m[j] as f64));
        for f in (0..frames).filter(|f| ![3, 5, 6].contains(f)) {
            let v = |q: usize| {
                let o = f * PATH + 3 * q;
                nalgebra::Vector3::new(src[o] as f64, src[o + 1] as f64, src[o + 2] as f64)
            };
            let want = anticipate_core::normalise::denormalise(&v(0), &std::array::from_fn(|j| v(1 + j)), &bones);
            for (j, w) in want.iter().enumerate() {
                for a in 0..3 {
                    let got = scalar[f * POSE + 3 * j + a] as f64;
                    assert!((got - w[a]).abs() < 1e-5, "frame {f} joint {j} axis {a}: {got} against {}", w[a]);
                }
            }
        }
        // A zero bone puts the joint on its parent.
        let root = &src[3 * PATH..3 * PATH + 3];
        for j in 0..JOINT_COUNT {
            assert_eq!(&scalar[3 * POSE + 3 * j..3 * POSE + 3 * j + 3], root, "joint {j} of the collapsed frame");
        }
    }

    fn definition(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32]) -> Vec<f32> {
        let mut y = vec![0.0; n * m];
        for r in 0..n {
            for o in 0..m {
                let s: f64 = (0..k).map(|i| x[r * k + i] as f64 * w[i * m + o] as f64).sum();
                y[r * m + o] = (s + b[o] as f64) as f32;
            }
        }
        y
    }

    /// The bias, then each input's term fused in order: what every vector kernel computes.
    fn fused_definition(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32]) -> Vec<f32> {
        let mut y = vec![0.0; n * m];
        for r in 0..n {
            for o in 0..m {
                y[r * m + o] = (0..k).fold(b[o], |acc, i| x[r * k + i].mul_add(w[i * m + o], acc));
            }
        }
        y
    }

    type Kernel = fn(&[f32], usize, usize, &[f32], usize, &[f32], &mut [f32]);

    /// The vector kernels the CPU running the tests has.
    fn vector_kernels() -> Vec<(&'static str, Kernel)> {
        #[allow(unused_mut)]
        let mut out: Vec<(&'static str, Kernel)> = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: checked just above.
                out.push(("AVX-512", |x, n, k, w, m, b, y| unsafe { x86::affine_avx512(x, n, k, w, m, b, y) }));
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: checked just above.
                out.push(("AVX2", |x, n, k, w, m, b, y| unsafe { avx2::affine_avx2(x, n, k, w, m, b, y) }));
            }
        }
        out
    }

    #[test]
    fn affine_kernels_match_the_definition_on_every_shape_edge() {
        let mut rng = Rng::new(11);
        // Rows: tiles of 4 and every remainder; columns: whole 64-wide tiles, masked tails,
        // fewer than 16, exactly 16.
        for (n, k, m) in [
            (1, 450, 200),
            (50, 20, 30),
            (7, 200, 450),
            (3, 30, 20),
            (4, 5, 16),
            (9, 13, 64),
            (2, 1, 1),
            (5, 200, 150),
            (8, 7, 48),
            (17, 9, 97),
            (6, 3, 33),
            (1, 20, 30),
            (1, 200, 600),
            (1, 9, 70),
            // One row's tiles of 12 vectors and their last tile of 9-12 (the mean's layers).
            (1, 6, 140),
            (1, 5, 150),
            (1, 7, 176),
            (1, 3, 190),
            (1, 4, 192),
            (1, 8, 400),
            (13, 30, 20),
            (50, 200, 450),
            // One row × 128 and two × 64: whole tiles, a last tile of every width up to 8
            // vectors, masked or not.
            (1, 11, 128),
            (1, 11, 250),
            (1, 5, 255),
            (1, 3, 257),
            (2, 40, 200),
            (2, 9, 64),
            (2, 9, 127),
            (1, 7, 100),
        ] {
            let x: Vec<f32> = (0..n * k).map(|_| rng.normal() as f32).collect();
            let w: Vec<f32> = (0..k * m).map(|_| rng.normal() as f32 * 0.1).collect();
            let b: Vec<f32> = (0..m).map(|_| rng.normal() as f32).collect();
            let want = definition(&x, n, k, &w, m, &b);
            let mut y = vec![f32::NAN; n * m];
            affine(&x, n, k, &w, m, &b, &mut y);
            let mut p = vec![f32::NAN; n * m];
            affine_portable(&x, n, k, &w, m, &b, &mut p);
            for i in 0..n * m {
                assert!((y[i] - want[i]).abs() < 1e-4, "dispatched ({n}, {k}, {m}) at {i}: {} vs {}", y[i], want[i]);
                assert!((p[i] - want[i]).abs() < 1e-4, "portable ({n}, {k}, {m}) at {i}: {} vs {}", p[i], want[i]);
            }
            // Every vector kernel this CPU has, bit for bit the fused definition.
            let fused_want = fused_definition(&x, n, k, &w, m, &b);
            for (name, kernel) in vector_kernels() {
                let mut v = vec![f32::NAN; n * m];
                kernel(&x, n, k, &w, m, &b, &mut v);
                assert_eq!(v, fused_want, "{name} ({n}, {k}, {m})");
            }
        }
    }

    #[test]
    fn half_kernels_are_the_f32_kernel_on_the_converted_weights() {
        let mut rng = Rng::new(12);
        for (n, k, m) in [
            (1usize, 450usize, 200usize),
            (1, 20, 30),
            (1, 200, 450),
            (50, 200, 450),
            (7, 13, 9),
            (6, 5, 16),
            (13, 30, 20),
            (1, 11, 250),
            (1, 9, 150),
            (1, 6, 190),
            (2, 40, 200),
        ] {
            let ws = m.div_ceil(HALF_ROW_ALIGN) * HALF_ROW_ALIGN;
            let mut bits = vec![0u16; k * ws];
            let mut w = vec![0.0f32; k * m];
            for i in 0..k {
                for o in 0..m {
                    let h = half::f16::from_f32(rng.normal() as f32 * 0.1);
                    bits[i * ws + o] = h.to_bits();
                    w[i * m + o] = h.to_f32();
                }
            }
            let x: Vec<f32> = (0..n * k).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..m).map(|_| rng.normal() as f32).collect();
            // Each half kernel is its f32 counterpart on the converted weights, bit for bit.
            let mut want = vec![f32::NAN; n * m];
            affine(&x, n, k, &w, m, &b, &mut want);
            let mut y = vec![f32::NAN; n * m];
            affine_half(&x, n, k, &bits, ws, m, &b, &mut y);
            assert_eq!(y, want, "dispatched ({n}, {k}, {m})");
            let mut p = vec![f32::NAN; n * m];
            affine_half_portable(&x, n, k, &bits, ws, m, &b, &mut p);
            let mut pw = vec![f32::NAN; n * m];
            affine_portable(&x, n, k, &w, m, &b, &mut pw);
            assert_eq!(p, pw, "portable ({n}, {k}, {m})");
            #[cfg(target_arch = "x86_64")]
            if half_vector() {
                let mut v = vec![f32::NAN; n * m];
                // SAFETY: the CPU has AVX2, FMA and F16C.
                unsafe { avx2::affine_half_avx2(&x, n, k, &bits, ws, m, &b, &mut v) };
                assert_eq!(v, fused_definition(&x, n, k, &w, m, &b), "AVX2 ({n}, {k}, {m})");
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                let mut v = vec![f32::NAN; n * m];
                // SAFETY: the CPU has AVX-512F.
                unsafe { x86::affine_half_avx512(&x, n, k, &bits, ws, m, &b, &mut v) };
                assert_eq!(v, fused_definition(&x, n, k, &w, m, &b), "AVX-512 ({n}, {k}, {m})");
            }
        }
    }

    #[test]
    fn half_to_f32_is_exact_for_every_half() {
        for h in 0..=u16::MAX {
            let (want, got) = (half::f16::from_bits(h).to_f32(), half_to_f32(h));
            assert!(want.to_bits() == got.to_bits() || (want.is_nan() && got.is_nan()), "{h:#06x}: {got} vs {want}");
        }
    }

    #[test]
    fn exp_is_within_4e7_relative_over_its_range() {
        let xs: Vec<f32> = (-200_000..=200_000).map(|i| i as f32 * 1e-4).collect();
        let mut a = xs.clone();
        exp(&mut a);
        let mut p = xs.clone();
        exp_portable(&mut p);
        for ((x, a), p) in xs.iter().zip(&a).zip(&p) {
            let want = (*x as f64).exp();
            assert!(((*a as f64 - want) / want).abs() < 4e-7, "exp({x}) = {a}, want {want}");
            assert!(((*p as f64 - want) / want).abs() < 4e-7, "portable exp({x}) = {p}, want {want}");
        }
    }

    #[test]
    fn tanh_is_within_2e7_everywhere() {
        let mut xs: Vec<f32> = (-40_000..=40_000).map(|i| i as f32 * 3e-4).collect();
        xs.extend([0.0, -0.0, 1e-8, -1e-8, 30.0, -30.0, 1e30, -1e30]);
        let mut a = xs.clone();
        tanh(&mut a);
        let mut p = xs.clone();
        tanh_portable(&mut p);
        for ((x, a), p) in xs.iter().zip(&a).zip(&p) {
            let want = (*x as f64).tanh();
            assert!((*a as f64 - want).abs() < 2e-7, "tanh({x}) = {a}, want {want}");
            assert!((*p as f64 - want).abs() < 2e-7, "portable tanh({x}) = {p}, want {want}");
        }
    }
}
