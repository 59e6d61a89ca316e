//! Inference over the trained weights in plain matrix-vector code: burn's per-call overhead is
//! larger than this model's arithmetic at batch 1 (see `anticipate bench`).

use super::kernel;
use super::net::LimbNet;
use crate::rng::Rng;
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// y = x·W + b, W row-major [d_in][d_out] (burn's Linear layout).
#[derive(Debug, Clone)]
pub struct Dense {
    pub d_in: usize,
    pub d_out: usize,
    pub w: Weights,
    pub b: Vec<f32>,
}

/// A layer's weights: f32, or, when every weight is exactly a half-precision number (a model
/// written with `--half-weights`), those numbers' half-precision bits: the same values in half
/// the bytes, which is what a forecast of one body waits on (it streams every weight once).
#[derive(Debug, Clone, PartialEq)]
pub enum Weights {
    F32(Vec<f32>),
    /// Rows `stride` apart (padded with zeros to a multiple of [`kernel::HALF_ROW_ALIGN`]).
    Half {
        bits: Vec<u16>,
        stride: usize,
    },
}

/// `v` rounded to the nearest half-precision number (ties to even), as f32. Values beyond
/// half precision's range (|v| > 65504) are kept as they are: such a layer stays f32.
pub fn round_to_half(v: f32) -> f32 {
    let h = half::f16::from_f32(v);
    if h.is_finite() {
        h.to_f32()
    } else {
        v
    }
}

impl Weights {
    /// Half-precision storage if every weight of `w` (`d_in × d_out`) is exactly one, else f32.
    pub fn new(w: Vec<f32>, d_in: usize, d_out: usize) -> Self {
        let halves: Option<Vec<half::f16>> = w
            .iter()
            .map(|v| {
                let h = half::f16::from_f32(*v);
                (h.is_finite() && h.to_f32() == *v).then_some(h)
            })
            .collect();
        let Some(halves) = halves else { return Weights::F32(w) };
        let stride = d_out.div_ceil(kernel::HALF_ROW_ALIGN) * kernel::HALF_ROW_ALIGN;
        let mut bits = vec![0u16; d_in * stride];
        for (row, src) in bits.chunks_exact_mut(stride).zip(halves.chunks_exact(d_out.max(1))) {
            for (d, s) in row.iter_mut().zip(src) {
                *d = s.to_bits();
            }
        }
        Weights::Half { bits, stride }
    }

    pub fn is_half(&self) -> bool {
        matches!(self, Weights::Half { .. })
    }

    /// The weights as f32, `d_in × d_out` row-major.
    pub fn to_f32(&self, d_in: usize, d_out: usize) -> Vec<f32> {
        match self {
            Weights::F32(w) => w.clone(),
            Weights::Half { bits, stride } => (0..d_in)
                .flat_map(|i| bits[i * stride..i * stride + d_out].iter().map(|b| kernel::half_to_f32(*b)))
                .collect(),
        }
    }

    /// Bytes the weights take.
    pub fn bytes(&self) -> usize {
        match self {
            Weights::F32(w) => 4 * w.len(),
            Weights::Half { bits, .. } => 2 * bits.len(),
        }
    }
}

fn tensor_vec<const D: usize>(p: &Param<Tensor<D>>) -> Vec<f32> {
    p.val().into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 data")
}

impl Dense {
    pub fn from_linear(l: &Linear) -> Self {
        let dims = l.weight.val().dims();
        let w = tensor_vec(&l.weight);
        let b = l.bias.as_ref().map(tensor_vec).unwrap_or_else(|| vec![0.0; dims[1]]);
        Self::new(dims[0], dims[1], w, b)
    }

    /// Half-precision storage where it is exact ([`Weights::new`]).
    pub fn new(d_in: usize, d_out: usize, w: Vec<f32>, b: Vec<f32>) -> Self {
        assert_eq!(w.len(), d_in * d_out, "weights of {d_in} × {d_out}");
        Self { d_in, d_out, w: Weights::new(w, d_in, d_out), b }
    }

    /// `x` is `n × d_in`, `y` becomes `n × d_out`. Every kernel computes a row the same way
    /// whatever `n` is (bias, then the inputs' terms in order, fused), so a body's forecast
    /// does not depend on which other bodies shared its batch.
    pub fn forward(&self, x: &[f32], n: usize, y: &mut Vec<f32>) {
        // Every kernel writes every output (bias first): a reused buffer needs no zeroing.
        y.resize(n * self.d_out, 0.0);
        self.forward_into(x, n, y)
    }

    /// [`Dense::forward`] into a slice of exactly `n × d_out`.
    pub fn forward_into(&self, x: &[f32], n: usize, y: &mut [f32]) {
        assert!(x.len() == n * self.d_in && y.len() == n * self.d_out, "affine sizes");
        match &self.w {
            Weights::F32(w) => kernel::affine(x, n, self.d_in, w, self.d_out, &self.b, y),
            Weights::Half { bits, stride } => {
                kernel::affine_half(x, n, self.d_in, bits, *stride, self.d_out, &self.b, y)
            }
        }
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
    /// One standardised output row decoded: `y·std + offset` per value, the offset being the
    /// target mean plus what the representation adds back (the last frame, for residuals).
    pub fn decode_row<'a>(&'a self, y: &'a [f32], offset: &'a [f32]) -> impl Iterator<Item = f32> + 'a {
        y.iter().zip(&self.y_std).zip(offset).map(|((v, s), o)| v * s + o)
    }
    /// Variance from a standardised log-variance.
    pub fn var_back(&self, logvar: &mut [f32]) {
        kernel::exp(logvar);
        for (v, s) in logvar.iter_mut().zip(&self.y_std) {
            *v *= s * s;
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
    /// The sampled futures' buffer of the last call, handed back ([`Scratch::give_back`]).
    rows: Vec<f32>,
    /// The decoder's hidden units of the mean rows.
    hidden: Vec<f32>,
}

impl Scratch {
    /// Takes back a buffer [`LeanNet::forward_batch`] returned (its sampled futures), so the
    /// next call of the same size writes into it instead of zeroing a fresh one.
    pub fn give_back(&mut self, rows: Vec<f32>) {
        self.rows = rows;
    }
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

    pub fn layers(&self) -> [&Dense; 9] {
        [
            &self.enc,
            &self.enc_mu,
            &self.enc_logvar,
            &self.tr,
            &self.tr_mu,
            &self.tr_logvar,
            &self.dec,
            &self.dec_mu,
            &self.dec_logvar,
        ]
    }

    /// The same network with every layer's weights held as f32 (the bench's comparison).
    pub fn with_f32_storage(&self) -> Self {
        let f = |d: &Dense| Dense { w: Weights::F32(d.w.to_f32(d.d_in, d.d_out)), ..d.clone() };
        Self {
            enc: f(&self.enc),
            enc_mu: f(&self.enc_mu),
            enc_logvar: f(&self.enc_logvar),
            tr: f(&self.tr),
            tr_mu: f(&self.tr_mu),
            tr_logvar: f(&self.tr_logvar),
            dec: f(&self.dec),
            dec_mu: f(&self.dec_mu),
            dec_logvar: f(&self.dec_logvar),
        }
    }

    /// Bytes of all weights.
    pub fn weight_bytes(&self) -> usize {
        self.layers().iter().map(|d| d.w.bytes()).sum()
    }

    /// Multiply-adds of [`LeanNet::forward_batch`] for one window: the means' path, then per
    /// sampled future the transitioner (mean and log-variance) and the decoder's mean.
    pub fn multiply_adds(&self, samples: usize) -> usize {
        let macs = |layers: &[&Dense]| layers.iter().map(|d| d.d_in * d.d_out).sum::<usize>();
        let mean = macs(&[
            &self.enc,
            &self.enc_mu,
            &self.enc_logvar,
            &self.tr,
            &self.tr_mu,
            &self.dec,
            &self.dec_mu,
            &self.dec_logvar,
        ]);
        mean + samples * macs(&[&self.tr, &self.tr_mu, &self.tr_logvar, &self.dec, &self.dec_mu])
    }

    /// Whether every layer holds its weights in half precision.
    pub fn is_half(&self) -> bool {
        self.layers().iter().all(|d| d.w.is_half())
    }
    pub fn out_dim(&self) -> usize {
        self.dec_mu.d_out
    }

    fn encode(&self, x: &[f32], n: usize, s: &mut Scratch) {
        self.enc.forward(x, n, &mut s.a);
        tanh_in_place(&mut s.a);
        self.enc_mu.forward(&s.a, n, &mut s.mu1);
        self.enc_logvar.forward(&s.a, n, &mut s.lv1);
    }

    /// The encoder's Gaussian mean μ₁ (the latent code of a past window, Sec. IV-E).
    pub fn latent_mean(&self, x: &[f32], s: &mut Scratch) -> Vec<f32> {
        self.encode(x, 1, s);
        s.mu1.clone()
    }

    /// Means everywhere: the prediction's mean and log-variance (standardised space).
    pub fn mean(&self, x: &[f32], s: &mut Scratch) -> (Vec<f32>, Vec<f32>) {
        let (mu, lv, _) = self.forward_batch(x, 1, 0, &mut [], s);
        (mu, lv)
    }

    /// `bodies` windows (`x`: `bodies × in_dim`) in one pass through every layer: the means
    /// (mean and log-variance of the prediction, `bodies × out_dim` each, means everywhere)
    /// and Alg. 1's `samples` sampled futures per window (`bodies · samples × out_dim`, body
    /// major): per sample z₁ and z₂ drawn and the decoder's mean, window b's noise from
    /// `rngs[b]` in the order a batch of one would draw it. With samples, the windows past
    /// `rngs.len()` get their means only (no samples rows): a caller's extra mean-only rows
    /// ride in the same pass. The encoder runs once per window, for the means and the samples
    /// alike.
    pub fn forward_batch(
        &self,
        x: &[f32],
        bodies: usize,
        samples: usize,
        rngs: &mut [Rng],
        s: &mut Scratch,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        self.encode(x, bodies, s);
        let (mut mu, mut lv) = (Vec::new(), Vec::new());
        if samples > 0 {
            // The means ride in the samples' pass (rows after them, without noise): the
            // transitioner's and the decoder's weights stream once for both.
            let (mut ys, hidden) = self.samples_encoded(bodies, samples, rngs, s);
            mu = ys.split_off(rngs.len() * samples * self.out_dim());
            self.dec_logvar.forward(&hidden, bodies, &mut lv);
            s.hidden = hidden;
            for v in lv.iter_mut() {
                *v = v.clamp(-12.0, 8.0);
            }
            return (mu, lv, ys);
        }
        self.tr.forward(&s.mu1, bodies, &mut s.a);
        tanh_in_place(&mut s.a);
        self.tr_mu.forward(&s.a, bodies, &mut s.z);
        self.dec.forward(&s.z, bodies, &mut s.a);
        tanh_in_place(&mut s.a);
        self.dec_mu.forward(&s.a, bodies, &mut mu);
        self.dec_logvar.forward(&s.a, bodies, &mut lv);
        for v in lv.iter_mut() {
            *v = v.clamp(-12.0, 8.0);
        }
        (mu, lv, Vec::new())
    }

    /// The sampled futures (`rngs.len() · n` rows, body major: the first bodies') and after
    /// them each body's mean
    /// (z₁ = μ₁, z₂ the transitioner's mean: the means path's values, as every kernel
    /// computes a row alike in any batch), with the decoder's hidden units of the mean rows
    /// (`bodies × dec`, for the log-variance).
    fn samples_encoded(&self, bodies: usize, n: usize, rngs: &mut [Rng], s: &mut Scratch) -> (Vec<f32>, Vec<f32>) {
        assert!(rngs.len() <= bodies, "one generator per sampled window");
        let zd = self.enc_mu.d_out;
        // z₁ of a body's samples in one draw: its μ₁ and σ₁ repeated per sample.
        let mut z1: Vec<f32> = Vec::with_capacity((bodies * n + bodies) * zd);
        let mut sd1 = Vec::with_capacity(n * zd);
        for (b, rng) in rngs.iter_mut().enumerate() {
            let at = z1.len();
            let mu1 = &s.mu1[b * zd..(b + 1) * zd];
            let sd: Vec<f32> =
                s.lv1[b * zd..(b + 1) * zd].iter().map(|lv| (0.5 * lv.clamp(-12.0, 8.0)).exp()).collect();
            sd1.clear();
            for _ in 0..n {
                z1.extend_from_slice(mu1);
                sd1.extend_from_slice(&sd);
            }
            rng.add_normals_f32(&sd1, &mut z1[at..]);
        }
        let sampled = rngs.len() * n;
        z1.extend_from_slice(&s.mu1[..bodies * zd]);
        // The rows in chunks, so the activations of a chunk stay in L2 beside the decoder's
        // weights: one pass over 30 bodies' 1500 rows would spill megabytes per layer.
        let (rows, z2d, out, hd) = (sampled + bodies, self.tr_mu.d_out, self.dec_mu.d_out, self.dec.d_out);
        let mut hidden = std::mem::take(&mut s.hidden);
        hidden.clear();
        // Every value is written below (`forward_into`): a handed-back buffer of the same size
        // needs no zeroing.
        let mut y = std::mem::take(&mut s.rows);
        y.truncate(rows * out);
        y.resize(rows * out, 0.0);
        for r0 in (0..rows).step_by(SAMPLE_CHUNK) {
            let r1 = (r0 + SAMPLE_CHUNK).min(rows);
            self.tr.forward(&z1[r0 * zd..r1 * zd], r1 - r0, &mut s.a);
            tanh_in_place(&mut s.a);
            self.tr_mu.forward(&s.a, r1 - r0, &mut s.z);
            self.tr_logvar.forward(&s.a, r1 - r0, &mut s.b);
            // z₂'s noise: each body's rows of the chunk in one draw from its generator, in the
            // order a batch of one draws them.
            for lv in s.b.iter_mut() {
                *lv = 0.5 * lv.clamp(-12.0, 8.0);
            }
            kernel::exp(&mut s.b);
            let mut r = r0;
            while r < r1.min(sampled) {
                let end = ((r / n + 1) * n).min(r1);
                let (a, e) = ((r - r0) * z2d, (end - r0) * z2d);
                rngs[r / n].add_normals_f32(&s.b[a..e], &mut s.z[a..e]);
                r = end;
            }
            self.dec.forward(&s.z, r1 - r0, &mut s.a);
            tanh_in_place(&mut s.a);
            if r1 > sampled {
                hidden.extend_from_slice(&s.a[(r0.max(sampled) - r0) * hd..]);
            }
            self.dec_mu.forward_into(&s.a, r1 - r0, &mut y[r0 * out..r1 * out]);
        }
        (y, hidden)
    }
}

/// Sample rows per pass of the transitioner and decoder.
const SAMPLE_CHUNK: usize = 64;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kernel_agrees_with_the_definition_whatever_the_batch() {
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

    #[test]
    fn half_storage_only_where_exact_and_the_same_bits_as_f32() {
        let mut rng = Rng::new(5);
        let (d_in, d_out) = (41, 67);
        let w: Vec<f32> = (0..d_in * d_out).map(|_| rng.normal() as f32 * 0.3).collect();
        let b: Vec<f32> = (0..d_out).map(|_| rng.normal() as f32).collect();
        assert!(!Dense::new(d_in, d_out, w.clone(), b.clone()).w.is_half(), "f32 weights are not half numbers");
        let rounded: Vec<f32> = w.iter().map(|v| round_to_half(*v)).collect();
        let half = Dense::new(d_in, d_out, rounded.clone(), b.clone());
        assert!(half.w.is_half(), "rounded weights are stored as half");
        assert!(half.w.bytes() < 4 * d_in * d_out * 6 / 10, "{} bytes", half.w.bytes());
        // The same numbers as f32 storage computes, bit for bit, alone and batched.
        let f32_layer = Dense { w: Weights::F32(rounded.clone()), ..half.clone() };
        assert_eq!(half.w.to_f32(d_in, d_out), rounded, "half storage holds the rounded values");
        for n in [1, 2, 7, 13] {
            let x: Vec<f32> = (0..n * d_in).map(|_| rng.normal() as f32).collect();
            let (mut a, mut c) = (Vec::new(), Vec::new());
            half.forward(&x, n, &mut a);
            f32_layer.forward(&x, n, &mut c);
            assert_eq!(a, c, "n {n}");
        }
        // Beyond half precision's range the layer stays f32.
        let mut big = w.iter().map(|v| round_to_half(*v)).collect::<Vec<_>>();
        big[3] = 1e6;
        assert_eq!(round_to_half(1e6), 1e6);
        assert!(!Dense::new(d_in, d_out, big, b).w.is_half());
    }

    /// The bench's arithmetic: the means' layers once (the encoder's log-variance too: z₁'s
    /// spread), then the transitioner and the decoder's mean per sample.
    #[test]
    fn multiply_adds_count_the_layers_each_path_runs() {
        let d = |i: usize, o: usize| Dense::new(i, o, vec![0.0; i * o], vec![0.0; o]);
        let net = LeanNet {
            enc: d(5, 4),
            enc_mu: d(4, 2),
            enc_logvar: d(4, 2),
            tr: d(2, 3),
            tr_mu: d(3, 2),
            tr_logvar: d(3, 2),
            dec: d(2, 4),
            dec_mu: d(4, 5),
            dec_logvar: d(4, 5),
        };
        let mean = 20 + 8 + 8 + 6 + 6 + 8 + 20 + 20;
        assert_eq!(net.multiply_adds(0), mean);
        assert_eq!(net.multiply_adds(3), mean + 3 * (6 + 6 + 6 + 8 + 20));
    }

    /// The means ride in the samples' pass when there are samples: the same bits as the means
    /// path alone, for one body and for bodies whose rows span several chunks; the samples the
    /// same whether or not the means share their pass (each body's noise drawn as before).
    #[test]
    fn the_means_are_the_same_bits_with_or_without_samples() {
        let mut rng = Rng::new(12);
        let mut d = |i: usize, o: usize| {
            let w: Vec<f32> = (0..i * o).map(|_| rng.normal() as f32 * 0.3).collect();
            let b: Vec<f32> = (0..o).map(|_| rng.normal() as f32 * 0.1).collect();
            Dense::new(i, o, w, b)
        };
        let (x_dim, h, z, t, out) = (21, 17, 5, 7, 27);
        let net = LeanNet {
            enc: d(x_dim, h),
            enc_mu: d(h, z),
            enc_logvar: d(h, z),
            tr: d(z, t),
            tr_mu: d(t, z),
            tr_logvar: d(t, z),
            dec: d(z, h),
            dec_mu: d(h, out),
            dec_logvar: d(h, out),
        };
        // 5 × 12: 60 sampled rows, so the means fall 4 in the first chunk of 64 and 1 in the next.
        for (bodies, samples) in [(1, 1), (1, 50), (3, 50), (2, 63), (5, 7), (5, 12)] {
            let x: Vec<f32> = (0..bodies * x_dim).map(|i| ((i * 37) % 11) as f32 * 0.2 - 1.0).collect();
            let mut s = Scratch::default();
            let (mu0, lv0, none) = net.forward_batch(&x, bodies, 0, &mut [], &mut s);
            assert!(none.is_empty());
            let mut rngs: Vec<Rng> = (0..bodies as u64).map(Rng::new).collect();
            let (mu, lv, ys) = net.forward_batch(&x, bodies, samples, &mut rngs, &mut s);
            assert_eq!((mu, lv), (mu0, lv0), "{bodies} bodies, {samples} samples");
            assert_eq!(ys.len(), bodies * samples * out);
            // Each body's samples are the ones it gets alone.
            for b in 0..bodies {
                let mut one = [Rng::new(b as u64)];
                let (_, _, alone) =
                    net.forward_batch(&x[b * x_dim..(b + 1) * x_dim], 1, samples, &mut one, &mut Scratch::default());
                assert_eq!(alone, ys[b * samples * out..(b + 1) * samples * out], "body {b}");
            }
        }
    }

    #[test]
    fn a_row_is_the_same_bits_alone_or_in_any_batch() {
        let mut rng = Rng::new(9);
        let (d_in, d_out) = (53, 70);
        let w: Vec<f32> = (0..d_in * d_out).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..d_out).map(|_| rng.normal() as f32).collect();
        let d = Dense::new(d_in, d_out, w.clone(), b.clone());
        let n = 19;
        let x: Vec<f32> = (0..n * d_in).map(|_| rng.normal() as f32).collect();
        let (mut all, mut one) = (Vec::new(), Vec::new());
        d.forward(&x, n, &mut all);
        let mut portable = vec![0.0; n * d_out];
        super::super::kernel::affine_portable(&x, n, d_in, &w, d_out, &b, &mut portable);
        for r in 0..n {
            d.forward(&x[r * d_in..(r + 1) * d_in], 1, &mut one);
            assert_eq!(one, all[r * d_out..(r + 1) * d_out], "row {r}, best kernel");
            let mut alone = vec![0.0; d_out];
            super::super::kernel::affine_portable(&x[r * d_in..(r + 1) * d_in], 1, d_in, &w, d_out, &b, &mut alone);
            assert_eq!(alone, portable[r * d_out..(r + 1) * d_out], "row {r}, portable kernel");
        }
    }
}
