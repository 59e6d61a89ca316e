//! The inner loops of inference, each with a portable version and, on x86_64, AVX-512 and
//! AVX2 + FMA ones chosen at run time; the tests hold every version to the plain definition.
//!
//! * [`affine`]: y = b + x·W for a batch of rows (samples, or bodies), W row-major `k × m`.
//!   The vector kernels keep a tile of rows × outputs in registers and stream W once per tile
//!   (AVX-512: up to 8 rows × 48 outputs in 24 of 32 registers; AVX2: up to 4 rows × 24
//!   outputs in 12 of 16, one row × 64), so a batch of n rows reads the weights once per tile
//!   instead of once per row; at n = 1 it is one pass over W, the memory-bound minimum.
//! * [`tanh`]: tanh through a range-reduced exponential (Taylor to degree 6 on
//!   |r| ≤ ln2/2, error < 2e-7), written so the compiler vectorises it; std's tanh is a scalar
//!   libm call and was a third of the sampled-futures time.
//!
//! Every kernel computes each output the same way (the bias, then the inputs' terms in order,
//! each one fused multiply-add), so they agree bit for bit with each other and whatever the
//! batch: a body's forecast does not depend on the CPU's kernel or on who shared its batch.

static PORTABLE_ONLY: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The instruction sets the kernels can use, best first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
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
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2Fma;
            }
        }
        Isa::Portable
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
                    *yo = xi.mul_add(*wo, *yo);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// One tile: `R` rows (≤ 8) × `V` vectors of 16 outputs (≤ 3) starting at column `c`;
    /// the last vector masked by `tail` (all ones unless it is the row's end). 8 × 3 is 24
    /// accumulators, 3 weight vectors and a broadcast: 28 of the 32 registers, and 24 FMAs per
    /// 192 bytes of W read (L2 keeps up).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const V: usize>(
        x: *const f32,
        k: usize,
        w: *const f32,
        m: usize,
        b: *const f32,
        y: *mut f32,
        c: usize,
        tail: __mmask16,
    ) {
        let mask = |v: usize| if v + 1 == V { tail } else { 0xffff };
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        for v in 0..V {
            let bv = _mm512_maskz_loadu_ps(mask(v), b.add(c + 16 * v));
            for row in acc.iter_mut() {
                row[v] = bv;
            }
        }
        for i in 0..k {
            let wi = w.add(i * m + c);
            let mut wv = [_mm512_setzero_ps(); V];
            for (v, slot) in wv.iter_mut().enumerate() {
                *slot = _mm512_maskz_loadu_ps(mask(v), wi.add(16 * v));
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xr = _mm512_set1_ps(*x.add(r * k + i));
                for v in 0..V {
                    row[v] = _mm512_fmadd_ps(xr, wv[v], row[v]);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, a) in row.iter().enumerate() {
                _mm512_mask_storeu_ps(y.add(r * m + c + 16 * v), mask(v), *a);
            }
        }
    }

    #[inline(always)]
    unsafe fn rows<const R: usize>(x: *const f32, k: usize, w: *const f32, m: usize, b: *const f32, y: *mut f32) {
        let mut c = 0;
        while c + 48 <= m {
            tile::<R, 3>(x, k, w, m, b, y, c, 0xffff);
            c += 48;
        }
        let left = m - c;
        if left == 0 {
            return;
        }
        let tail: __mmask16 = if left.is_multiple_of(16) { 0xffff } else { (1u16 << (left % 16)) - 1 };
        match left.div_ceil(16) {
            1 => tile::<R, 1>(x, k, w, m, b, y, c, tail),
            2 => tile::<R, 2>(x, k, w, m, b, y, c, tail),
            _ => tile::<R, 3>(x, k, w, m, b, y, c, tail),
        }
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn affine_avx512(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32], y: &mut [f32]) {
        let (xp, wp, bp, yp) = (x.as_ptr(), w.as_ptr(), b.as_ptr(), y.as_mut_ptr());
        // The rows spread evenly over ⌈n/8⌉ tiles (50 samples: 8 + 6 × 7, not 6 × 8 + 2): a
        // tile of few rows waits on its few accumulators' FMA latency, so it costs nearly what
        // a full one does. A row's sums run in the same order whatever its tile: the result
        // does not depend on the batch.
        let tiles = n.div_ceil(8);
        let mut r = 0;
        for t in 0..tiles {
            let count = n / tiles + usize::from(t < n % tiles);
            let (x, y) = (xp.add(r * k), yp.add(r * m));
            match count {
                1 => rows::<1>(x, k, wp, m, bp, y),
                2 => rows::<2>(x, k, wp, m, bp, y),
                3 => rows::<3>(x, k, wp, m, bp, y),
                4 => rows::<4>(x, k, wp, m, bp, y),
                5 => rows::<5>(x, k, wp, m, bp, y),
                6 => rows::<6>(x, k, wp, m, bp, y),
                7 => rows::<7>(x, k, wp, m, bp, y),
                _ => rows::<8>(x, k, wp, m, bp, y),
            }
            r += count;
        }
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn tanh_avx512(v: &mut [f32]) {
        super::tanh_portable(v)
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

    /// One tile: `R` rows × `V` vectors of 8 outputs starting at column `c`, the last vector
    /// `tail` lanes wide (masked loads and stores only if `MASKED`). 4 × 3 is 12 accumulators,
    /// 3 weight vectors and a broadcast: all 16 registers; 1 × 8 is eight independent FMA
    /// chains, enough to hide the FMA latency at matrix-vector.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const V: usize, const MASKED: bool>(
        x: *const f32,
        k: usize,
        w: *const f32,
        m: usize,
        b: *const f32,
        y: *mut f32,
        c: usize,
        tail: usize,
    ) {
        let tail = lanes(tail);
        let load = |p: *const f32, v: usize| {
            if MASKED && v + 1 == V {
                _mm256_maskload_ps(p, tail)
            } else {
                _mm256_loadu_ps(p)
            }
        };
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        for v in 0..V {
            let bv = load(b.add(c + 8 * v), v);
            for row in acc.iter_mut() {
                row[v] = bv;
            }
        }
        for i in 0..k {
            let wi = w.add(i * m + c);
            let mut wv = [_mm256_setzero_ps(); V];
            for (v, slot) in wv.iter_mut().enumerate() {
                *slot = load(wi.add(8 * v), v);
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let xr = _mm256_broadcast_ss(&*x.add(r * k + i));
                for v in 0..V {
                    row[v] = _mm256_fmadd_ps(xr, wv[v], row[v]);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (v, a) in row.iter().enumerate() {
                let p = y.add(r * m + c + 8 * v);
                if MASKED && v + 1 == V {
                    _mm256_maskstore_ps(p, tail, *a);
                } else {
                    _mm256_storeu_ps(p, *a);
                }
            }
        }
    }

    /// Every column of `R` rows, in tiles of `W` vectors and one narrower (masked) last tile.
    #[inline(always)]
    unsafe fn rows<const R: usize, const W: usize>(
        x: *const f32,
        k: usize,
        w: *const f32,
        m: usize,
        b: *const f32,
        y: *mut f32,
    ) {
        let mut c = 0;
        while c + 8 * W <= m {
            tile::<R, W, false>(x, k, w, m, b, y, c, 8);
            c += 8 * W;
        }
        let left = m - c;
        if left == 0 {
            return;
        }
        let (v, tail) = (left.div_ceil(8), left - 8 * (left.div_ceil(8) - 1));
        // v ≤ W: left < 8·W.
        match v {
            1 => tile::<R, 1, true>(x, k, w, m, b, y, c, tail),
            2 => tile::<R, 2, true>(x, k, w, m, b, y, c, tail),
            3 => tile::<R, 3, true>(x, k, w, m, b, y, c, tail),
            4 => tile::<R, 4, true>(x, k, w, m, b, y, c, tail),
            5 => tile::<R, 5, true>(x, k, w, m, b, y, c, tail),
            6 => tile::<R, 6, true>(x, k, w, m, b, y, c, tail),
            7 => tile::<R, 7, true>(x, k, w, m, b, y, c, tail),
            _ => tile::<R, 8, true>(x, k, w, m, b, y, c, tail),
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn affine_avx2(x: &[f32], n: usize, k: usize, w: &[f32], m: usize, b: &[f32], y: &mut [f32]) {
        let (xp, wp, bp, yp) = (x.as_ptr(), w.as_ptr(), b.as_ptr(), y.as_mut_ptr());
        if n == 1 {
            return rows::<1, 8>(xp, k, wp, m, bp, yp);
        }
        // The rows spread evenly over ⌈n/6⌉ tiles, as the AVX-512 kernel does over ⌈n/8⌉;
        // columns outer, so a strip of W (k × 16) stays in L1 while every tile of rows uses it.
        let tiles = n.div_ceil(6);
        let mut c = 0;
        while c < m {
            let width = (m - c).min(16);
            let mut r = 0;
            for t in 0..tiles {
                let count = n / tiles + usize::from(t < n % tiles);
                let (x, y) = (xp.add(r * k), yp.add(r * m));
                match count {
                    1 => strip::<1>(x, k, wp, m, bp, y, c, width),
                    2 => strip::<2>(x, k, wp, m, bp, y, c, width),
                    3 => strip::<3>(x, k, wp, m, bp, y, c, width),
                    4 => strip::<4>(x, k, wp, m, bp, y, c, width),
                    5 => strip::<5>(x, k, wp, m, bp, y, c, width),
                    _ => strip::<6>(x, k, wp, m, bp, y, c, width),
                }
                r += count;
            }
            c += width;
        }
    }

    /// `R` rows × the `width` (≤ 16) columns from `c`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn strip<const R: usize>(
        x: *const f32,
        k: usize,
        w: *const f32,
        m: usize,
        b: *const f32,
        y: *mut f32,
        c: usize,
        width: usize,
    ) {
        match width {
            16 => tile::<R, 2, false>(x, k, w, m, b, y, c, 8),
            9.. => tile::<R, 2, true>(x, k, w, m, b, y, c, width - 8),
            _ => tile::<R, 1, true>(x, k, w, m, b, y, c, width),
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn tanh_avx2(v: &mut [f32]) {
        super::tanh_portable(v)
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
    let t = x.mul_add(LOG2_E, SHIFTER);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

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
            (13, 30, 20),
            (50, 200, 450),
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
            // Every kernel this CPU has, bit for bit the portable one.
            for (name, kernel) in vector_kernels() {
                let mut v = vec![f32::NAN; n * m];
                kernel(&x, n, k, &w, m, &b, &mut v);
                assert_eq!(v, p, "{name} ({n}, {k}, {m})");
            }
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
