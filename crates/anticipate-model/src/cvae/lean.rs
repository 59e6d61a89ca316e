//! Inference over the trained weights in plain matrix-vector code: burn's per-call overhead is
//! larger than this model's arithmetic at batch 1 (see `anticipate bench`).

use super::net::LimbNet;
use crate::rng::Rng;
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// y = x·W + b. W is kept twice: row-major [d_in][d_out] (burn's Linear layout, for the
/// batched GEMM of sampled futures) and transposed [d_out][d_in] (contiguous dot products for
/// batch 1).
#[derive(Debug, Clone)]
pub struct Dense {
    pub d_in: usize,
    pub d_out: usize,
    pub w: Vec<f32>,
    wt: Vec<f32>,
    pub b: Vec<f32>,
}

fn tensor_vec<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 data")
}

/// Batches at least this large go through GEMM (packing costs more than it saves below).
const GEMM_ROWS: usize = 4;

/// Dot product with 16 independent accumulators, so it vectorises without reassociation.
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut ca = a.chunks_exact(16);
    let mut cb = b.chunks_exact(16);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        s += x * y;
    }
    s
}

#[inline(always)]
fn rows_dot(d: &Dense, x: &[f32], n: usize, y: &mut [f32]) {
    for r in 0..n {
        let xr = &x[r * d.d_in..(r + 1) * d.d_in];
        for o in 0..d.d_out {
            y[r * d.d_out + o] = d.b[o] + dot(xr, &d.wt[o * d.d_in..(o + 1) * d.d_in]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_dot_avx2(d: &Dense, x: &[f32], n: usize, y: &mut [f32]) {
    rows_dot(d, x, n, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn rows_axpy_avx2(d: &Dense, x: &[f32], n: usize, y: &mut [f32]) {
    super::kernel::affine_portable(x, n, d.d_in, &d.w, d.d_out, &d.b, y)
}

impl Dense {
    pub fn from_linear(l: &Linear) -> Self {
        let dims = l.weight.val().dims();
        let w = tensor_vec(&l.weight);
        let b = l.bias.as_ref().map(tensor_vec).unwrap_or_else(|| vec![0.0; dims[1]]);
        Self::new(dims[0], dims[1], w, b)
    }

    pub fn new(d_in: usize, d_out: usize, w: Vec<f32>, b: Vec<f32>) -> Self {
        let mut wt = vec![0.0; w.len()];
        for i in 0..d_in {
            for o in 0..d_out {
                wt[o * d_in + i] = w[i * d_out + o];
            }
        }
        Self { d_in, d_out, w, wt, b }
    }

    /// `x` is `n × d_in`, `y` becomes `n × d_out`.
    pub fn forward(&self, x: &[f32], n: usize, y: &mut Vec<f32>) {
        assert_eq!(x.len(), n * self.d_in, "input size");
        y.clear();
        y.resize(n * self.d_out, 0.0);
        if super::kernel::avx512() {
            super::kernel::affine(x, n, self.d_in, &self.w, self.d_out, &self.b, y);
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if n >= GEMM_ROWS && std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for.
            unsafe { rows_axpy_avx2(self, x, n, y) };
            return;
        }
        if n >= GEMM_ROWS {
            for r in 0..n {
                y[r * self.d_out..(r + 1) * self.d_out].copy_from_slice(&self.b);
            }
            // SAFETY: the pointers and strides describe `x` (n × d_in), `w` (d_in × d_out) and
            // `y` (n × d_out), all row-major and of exactly those sizes (checked above).
            unsafe {
                matrixmultiply::sgemm(
                    n,
                    self.d_in,
                    self.d_out,
                    1.0,
                    x.as_ptr(),
                    self.d_in as isize,
                    1,
                    self.w.as_ptr(),
                    self.d_out as isize,
                    1,
                    1.0,
                    y.as_mut_ptr(),
                    self.d_out as isize,
                    1,
                );
            }
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for.
            unsafe { rows_dot_avx2(self, x, n, y) };
            return;
        }
        rows_dot(self, x, n, y)
    }
}

fn tanh_in_place(v: &mut [f32]) {
    super::kernel::tanh(v)
}

/// Per-dimension standardisation of inputs and targets, fitted on the training windows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardiser {
    pub x_mean: Vec<f32>,
    pub x_std: Vec<f32>,
    pub y_mean: Vec<f32>,
    pub y_std: Vec<f32>,
}

impl Standardiser {
    pub fn x(&self, x: &mut [f32]) {
        for ((v, m), s) in x.iter_mut().zip(&self.x_mean).zip(&self.x_std) {
            *v = (*v - m) / s;
        }
    }
    pub fn y_back(&self, y: &mut [f32]) {
        for ((v, m), s) in y.iter_mut().zip(&self.y_mean).zip(&self.y_std) {
            *v = *v * s + m;
        }
    }
    /// Variance from a standardised log-variance.
    pub fn var_back(&self, logvar: &mut [f32]) {
        for (v, s) in logvar.iter_mut().zip(&self.y_std) {
            *v = v.exp() * s * s;
        }
    }
}

/// One limb's network as plain dense layers.
#[derive(Debug, Clone)]
pub struct LeanNet {
    pub enc: Dense,
    pub enc_mu: Dense,
    pub enc_logvar: Dense,
    pub tr: Dense,
    pub tr_mu: Dense,
    pub tr_logvar: Dense,
    pub dec: Dense,
    pub dec_mu: Dense,
    pub dec_logvar: Dense,
}

/// Scratch buffers, reused across calls.
#[derive(Debug, Default)]
pub struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    z: Vec<f32>,
    mu1: Vec<f32>,
    lv1: Vec<f32>,
}

impl LeanNet {
    pub fn from_burn(n: &LimbNet) -> Self {
        Self {
            enc: Dense::from_linear(&n.enc),
            enc_mu: Dense::from_linear(&n.enc_mu),
            enc_logvar: Dense::from_linear(&n.enc_logvar),
            tr: Dense::from_linear(&n.tr),
            tr_mu: Dense::from_linear(&n.tr_mu),
            tr_logvar: Dense::from_linear(&n.tr_logvar),
            dec: Dense::from_linear(&n.dec),
            dec_mu: Dense::from_linear(&n.dec_mu),
            dec_logvar: Dense::from_linear(&n.dec_logvar),
        }
    }

    pub fn in_dim(&self) -> usize {
        self.enc.d_in
    }
    pub fn out_dim(&self) -> usize {
        self.dec_mu.d_out
    }

    fn encode(&self, x: &[f32], s: &mut Scratch) {
        self.enc.forward(x, 1, &mut s.a);
        tanh_in_place(&mut s.a);
        self.enc_mu.forward(&s.a, 1, &mut s.mu1);
        self.enc_logvar.forward(&s.a, 1, &mut s.lv1);
    }

    /// The encoder's Gaussian mean μ₁ (the latent code of a past window, Sec. IV-E).
    pub fn latent_mean(&self, x: &[f32], s: &mut Scratch) -> Vec<f32> {
        self.encode(x, s);
        s.mu1.clone()
    }

    /// Means everywhere: the prediction's mean and log-variance (standardised space).
    pub fn mean(&self, x: &[f32], s: &mut Scratch) -> (Vec<f32>, Vec<f32>) {
        self.encode(x, s);
        self.mean_encoded(s)
    }

    fn mean_encoded(&self, s: &mut Scratch) -> (Vec<f32>, Vec<f32>) {
        self.tr.forward(&s.mu1, 1, &mut s.a);
        tanh_in_place(&mut s.a);
        self.tr_mu.forward(&s.a, 1, &mut s.z);
        self.dec.forward(&s.z, 1, &mut s.a);
        tanh_in_place(&mut s.a);
        let (mut mu, mut lv) = (Vec::new(), Vec::new());
        self.dec_mu.forward(&s.a, 1, &mut mu);
        self.dec_logvar.forward(&s.a, 1, &mut lv);
        for v in lv.iter_mut() {
            *v = v.clamp(-12.0, 8.0);
        }
        (mu, lv)
    }

    /// [`LeanNet::mean`] and Alg. 1's `n` samples over one run of the encoder (the largest
    /// layer at batch 1): per sample draw z₁ and z₂ and decode the mean, the samples through the
    /// transitioner and decoder as one batch. The samples are `n × out_dim`.
    pub fn mean_and_samples(
        &self,
        x: &[f32],
        n: usize,
        rng: &mut Rng,
        s: &mut Scratch,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        self.encode(x, s);
        let (mu, lv) = self.mean_encoded(s);
        let ys = if n > 0 { self.samples_encoded(n, rng, s) } else { Vec::new() };
        (mu, lv, ys)
    }

    fn samples_encoded(&self, n: usize, rng: &mut Rng, s: &mut Scratch) -> Vec<f32> {
        let zd = s.mu1.len();
        let mut z1 = Vec::with_capacity(n * zd);
        for _ in 0..n {
            for (m, lv) in s.mu1.iter().zip(&s.lv1) {
                z1.push(m + (0.5 * lv.clamp(-12.0, 8.0)).exp() * rng.normal() as f32);
            }
        }
        self.tr.forward(&z1, n, &mut s.a);
        tanh_in_place(&mut s.a);
        self.tr_mu.forward(&s.a, n, &mut s.z);
        self.tr_logvar.forward(&s.a, n, &mut s.b);
        for (z, lv) in s.z.iter_mut().zip(&s.b) {
            *z += (0.5 * lv.clamp(-12.0, 8.0)).exp() * rng.normal() as f32;
        }
        self.dec.forward(&s.z, n, &mut s.a);
        tanh_in_place(&mut s.a);
        let mut y = Vec::new();
        self.dec_mu.forward(&s.a, n, &mut y);
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_and_dot_paths_agree_with_the_definition() {
        let mut rng = Rng::new(4);
        let (d_in, d_out) = (37, 45);
        let w: Vec<f32> = (0..d_in * d_out).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..d_out).map(|_| rng.normal() as f32).collect();
        let d = Dense::new(d_in, d_out, w.clone(), b.clone());
        for n in [1, 3, 4, 7, 9] {
            let x: Vec<f32> = (0..n * d_in).map(|_| rng.normal() as f32).collect();
            let mut y = Vec::new();
            d.forward(&x, n, &mut y);
            for r in 0..n {
                for o in 0..d_out {
                    let want: f32 = b[o] + (0..d_in).map(|i| x[r * d_in + i] * w[i * d_out + o]).sum::<f32>();
                    assert!((y[r * d_out + o] - want).abs() < 1e-4, "n {n} row {r} out {o}");
                }
            }
        }
    }
}
