//! One limb's temporal CVAE in burn (paper Sec. III-C, IV-A): encoder → Gaussian z₁,
//! transitioner → Gaussian z₂, decoder → Gaussian over the future window (diagonal variance).
//! tanh layers and a log-variance head for every Gaussian, as the authors' released code.

use super::config::CvaeConfig;
use super::fused::{clamp, tanh};
use crate::rng::Rng;
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;

/// Log-variances are clamped to keep exp() finite early in training.
const LOGVAR_MIN: f32 = -12.0;
const LOGVAR_MAX: f32 = 8.0;

#[derive(Module, Debug)]
pub struct LimbNet {
    pub enc: Linear,
    pub enc_mu: Linear,
    pub enc_logvar: Linear,
    pub tr: Linear,
    pub tr_mu: Linear,
    pub tr_logvar: Linear,
    pub dec: Linear,
    pub dec_mu: Linear,
    pub dec_logvar: Linear,
}

/// Everything the loss needs from one forward pass.
pub struct Outputs {
    pub mu1: Tensor<2>,
    pub logvar1: Tensor<2>,
    pub mu2: Tensor<2>,
    pub logvar2: Tensor<2>,
    pub y_mu: Tensor<2>,
    pub y_logvar: Tensor<2>,
}

/// Per-batch mean of each loss term.
pub struct Loss {
    pub nll: Tensor<1>,
    pub kl1: Tensor<1>,
    pub kl2: Tensor<1>,
}

/// burn's default initialisation, U(−k, k) with k = 1/√d_in, drawn from our own seeded
/// generator: burn's backend RNG is one global stream, shared by limbs trained in parallel.
fn linear(d_in: usize, d_out: usize, rng: &mut Rng, device: &Device) -> Linear {
    let k = 1.0 / (d_in as f64).sqrt();
    let mut u = |n: usize| -> Vec<f32> { (0..n).map(|_| ((rng.uniform() * 2.0 - 1.0) * k) as f32).collect() };
    let w = Tensor::<2>::from_data(TensorData::new(u(d_in * d_out), [d_in, d_out]), device);
    let b = Tensor::<1>::from_data(TensorData::new(u(d_out), [d_out]), device);
    Linear { weight: Param::from_tensor(w), bias: Some(Param::from_tensor(b)) }
}

/// Standard normal noise for the two latents of a batch, from a seeded generator.
pub struct Noise {
    pub eps1: Tensor<2>,
    pub eps2: Tensor<2>,
    /// Dropout of the encoder's and decoder's hidden units (training only): each unit kept
    /// with its scale 1/(1 − p), or zeroed.
    pub keep_enc: Option<Tensor<2>>,
    pub keep_dec: Option<Tensor<2>>,
}

impl Noise {
    pub fn draw(rows: usize, latent: usize, rng: &mut Rng, device: &Device) -> Self {
        let mut n = || {
            let v: Vec<f32> = (0..rows * latent).map(|_| rng.normal_f32()).collect();
            Tensor::<2>::from_data(TensorData::new(v, [rows, latent]), device)
        };
        let eps1 = n();
        let eps2 = n();
        Self { eps1, eps2, keep_enc: None, keep_dec: None }
    }

    /// With dropout of probability `p` on the `enc` encoder and `dec` decoder hidden units,
    /// the masks from the same seeded generator (burn's own is shared by parallel limbs).
    pub fn with_dropout(mut self, p: f64, enc: usize, dec: usize, rng: &mut Rng, device: &Device) -> Self {
        if p > 0.0 {
            let rows = self.eps1.dims()[0];
            let mut mask = |units: usize| {
                let v: Vec<f32> =
                    (0..rows * units).map(|_| if rng.uniform() < p { 0.0 } else { (1.0 / (1.0 - p)) as f32 }).collect();
                Tensor::<2>::from_data(TensorData::new(v, [rows, units]), device)
            };
            self.keep_enc = Some(mask(enc));
            self.keep_dec = Some(mask(dec));
        }
        self
    }
}

impl LimbNet {
    pub fn new(cfg: &CvaeConfig, in_dim: usize, out_dim: usize, seed: u64, device: &Device) -> Self {
        let (e, t, d, z) = (cfg.encoder_units, cfg.transitioner_units, cfg.decoder_units, cfg.latent);
        let mut rng = Rng::new(seed);
        let r = &mut rng;
        Self {
            enc: linear(in_dim, e, r, device),
            enc_mu: linear(e, z, r, device),
            enc_logvar: linear(e, z, r, device),
            tr: linear(z, t, r, device),
            tr_mu: linear(t, z, r, device),
            tr_logvar: linear(t, z, r, device),
            dec: linear(z, d, r, device),
            dec_mu: linear(d, out_dim, r, device),
            dec_logvar: linear(d, out_dim, r, device),
        }
    }

    /// Every weight rounded to the nearest half-precision number (biases kept): the network
    /// `--half-weights` ships, whose lean path then streams half the bytes
    /// (`lean::Weights::Half`) and still computes what burn computes on these weights.
    pub fn round_to_half(self) -> Self {
        let round = |l: Linear| {
            let w = l.weight.val();
            let (dims, device) = (w.dims(), w.device());
            let v: Vec<f32> = w.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 weights");
            let v: Vec<f32> = v.into_iter().map(super::lean::round_to_half).collect();
            Linear { weight: Param::from_tensor(Tensor::<2>::from_data(TensorData::new(v, dims), &device)), ..l }
        };
        Self {
            enc: round(self.enc),
            enc_mu: round(self.enc_mu),
            enc_logvar: round(self.enc_logvar),
            tr: round(self.tr),
            tr_mu: round(self.tr_mu),
            tr_logvar: round(self.tr_logvar),
            dec: round(self.dec),
            dec_mu: round(self.dec_mu),
            dec_logvar: round(self.dec_logvar),
        }
    }

    /// The running average of the weights one step on: `keep` of `self`, the rest of `cur`
    /// (Polyak averaging, `--average`): an average of the last steps' weights sits nearer the
    /// middle of the valley the optimiser wanders in than any one step does.
    pub fn averaged_towards(self, cur: &LimbNet, keep: f32) -> Self {
        fn mix<const D: usize>(x: Tensor<D>, y: Tensor<D>, keep: f32) -> Param<Tensor<D>> {
            Param::from_tensor(x.mul_scalar(keep) + y.mul_scalar(1.0 - keep))
        }
        let lerp = |a: Linear, b: &Linear| Linear {
            weight: mix(a.weight.val(), b.weight.val(), keep),
            bias: match (a.bias, &b.bias) {
                (Some(x), Some(y)) => Some(mix(x.val(), y.val(), keep)),
                (x, _) => x,
            },
        };
        Self {
            enc: lerp(self.enc, &cur.enc),
            enc_mu: lerp(self.enc_mu, &cur.enc_mu),
            enc_logvar: lerp(self.enc_logvar, &cur.enc_logvar),
            tr: lerp(self.tr, &cur.tr),
            tr_mu: lerp(self.tr_mu, &cur.tr_mu),
            tr_logvar: lerp(self.tr_logvar, &cur.tr_logvar),
            dec: lerp(self.dec, &cur.dec),
            dec_mu: lerp(self.dec_mu, &cur.dec_mu),
            dec_logvar: lerp(self.dec_logvar, &cur.dec_logvar),
        }
    }

    fn sample(mu: Tensor<2>, logvar: Tensor<2>, eps: Tensor<2>) -> Tensor<2> {
        mu + logvar.mul_scalar(0.5).exp() * eps
    }

    /// With `noise`, z₁ and z₂ are drawn (training, sampled futures); else means everywhere.
    pub fn forward(&self, x: Tensor<2>, noise: Option<Noise>) -> Outputs {
        let (eps1, eps2, keep_enc, keep_dec) = match noise {
            Some(n) => (Some(n.eps1), Some(n.eps2), n.keep_enc, n.keep_dec),
            None => (None, None, None, None),
        };
        // Training's layers through the fused op with its own backward pass; burn's `Linear`
        // where nothing is tracked (the inference reference the lean path is tested against).
        let layer = |l: &Linear, x: Tensor<2>| {
            if l.weight.val().is_require_grad() {
                super::fused::linear(l, x)
            } else {
                l.forward(x)
            }
        };
        let drop = |h: Tensor<2>, keep: Option<Tensor<2>>| match keep {
            Some(k) => h * k,
            None => h,
        };
        let h = drop(tanh(layer(&self.enc, x)), keep_enc);
        let mu1 = layer(&self.enc_mu, h.clone());
        let logvar1 = clamp(layer(&self.enc_logvar, h), LOGVAR_MIN, LOGVAR_MAX);
        let z1 = match eps1 {
            Some(e) => Self::sample(mu1.clone(), logvar1.clone(), e),
            None => mu1.clone(),
        };
        let h = tanh(layer(&self.tr, z1));
        let mu2 = layer(&self.tr_mu, h.clone());
        let logvar2 = clamp(layer(&self.tr_logvar, h), LOGVAR_MIN, LOGVAR_MAX);
        let z2 = match eps2 {
            Some(e) => Self::sample(mu2.clone(), logvar2.clone(), e),
            None => mu2.clone(),
        };
        let h = drop(tanh(layer(&self.dec, z2)), keep_dec);
        let y_mu = layer(&self.dec_mu, h.clone());
        let y_logvar = clamp(layer(&self.dec_logvar, h), LOGVAR_MIN, LOGVAR_MAX);
        Outputs { mu1, logvar1, mu2, logvar2, y_mu, y_logvar }
    }
}

fn kl_to_standard(mu: Tensor<2>, logvar: Tensor<2>) -> Tensor<1> {
    // KL(N(μ, σ²) ‖ N(0, I)) = -½ Σ (1 + log σ² − μ² − σ²), summed over dimensions.
    (logvar.clone().add_scalar(1.0) - mu.powi_scalar(2) - logvar.exp()).sum_dim(1).mul_scalar(-0.5).mean()
}

impl Outputs {
    /// Negative log-likelihood of `y` under the decoder's Gaussian (summed over dimensions) and
    /// both KL terms, each averaged over the batch.
    pub fn loss(&self, y: Tensor<2>) -> Loss {
        self.loss_beta(y, 0.0)
    }

    /// [`Outputs::loss`] with each dimension's negative log-likelihood weighted by its
    /// variance to the power `beta`, the weight held out of the gradient (β-NLL, Seitzer et
    /// al., ICLR 2022): plain NLL (β = 0) lets a window the network calls uncertain teach its
    /// mean almost nothing, so the mean fits the easy windows; β = 1 gives the mean the
    /// squared error's gradient. The optimum of μ and σ² per window is the same for every β.
    pub fn loss_beta(&self, y: Tensor<2>, beta: f32) -> Loss {
        // One pass per row and its own gradient: the composed formula allocated a tensor per
        // step and took a scalar exp per value, twice (`fused::gaussian_nll_rows`).
        let nll = super::fused::gaussian_nll_rows(y, self.y_mu.clone(), self.y_logvar.clone(), beta).mean();
        Loss {
            nll,
            kl1: kl_to_standard(self.mu1.clone(), self.logvar1.clone()),
            kl2: kl_to_standard(self.mu2.clone(), self.logvar2.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(l: &Linear) -> Vec<f32> {
        let mut v: Vec<f32> = l.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        v.extend(l.bias.as_ref().unwrap().val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap());
        v
    }

    /// The gradients of β-NLL at two windows with different variances: β = 1 gives the mean
    /// the squared error's pull whatever the variance, β = 0 the plain likelihood's (scaled
    /// down by the variance), and for every β the log-variance's gradient vanishes where
    /// σ² is the squared error.
    #[test]
    fn beta_nll_gives_the_mean_the_squared_errors_gradient_and_keeps_the_variances_optimum() {
        let device = Device::flex().autodiff();
        let t = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [2, 1]), &device);
        let (mu, y) = ([0.5f32, -1.0], [1.5f32, 1.0]);
        // Row 0 at its optimum (σ² = 1 = the squared error), row 1 not (σ² = e² ≠ 4).
        let lv = [0.0f32, 2.0];
        // The decoder's outputs alone (the latents' terms are not under test).
        let outputs = |y_mu: Tensor<2>, y_logvar: Tensor<2>| {
            let zeros = Tensor::<2>::zeros([2, 1], &device);
            Outputs { mu1: zeros.clone(), logvar1: zeros.clone(), mu2: zeros.clone(), logvar2: zeros, y_mu, y_logvar }
        };
        for beta in [0.0f32, 0.5, 1.0] {
            let (y_mu, y_logvar) = (t(mu.to_vec()).require_grad(), t(lv.to_vec()).require_grad());
            let out = outputs(y_mu.clone(), y_logvar.clone());
            let grads = out.loss_beta(t(y.to_vec()), beta).nll.backward();
            let g = |x: &Tensor<2>| x.grad(&grads).expect("a gradient").into_data().try_to_vec::<f32>().unwrap();
            let (g_mu, g_lv) = (g(&y_mu), g(&y_logvar));
            for r in 0..2 {
                // ∂/∂μ = (μ − y) e^{(β − 1) lv} / rows.
                let want = (mu[r] - y[r]) * ((beta - 1.0) * lv[r]).exp() / 2.0;
                assert!((g_mu[r] - want).abs() < 1e-5, "β {beta} row {r}: ∂μ {} against {want}", g_mu[r]);
            }
            assert!(g_lv[0].abs() < 1e-6, "β {beta}: σ² at the squared error is the optimum ({})", g_lv[0]);
            assert!(g_lv[1] > 1e-3, "β {beta}: σ² above the squared error is pushed down ({})", g_lv[1]);
        }
        let out = outputs(t(mu.to_vec()), t(lv.to_vec()));
        let plain = out.loss(t(y.to_vec())).nll.into_scalar::<f32>();
        assert_eq!(plain, out.loss_beta(t(y.to_vec()), 0.0).nll.into_scalar::<f32>(), "β = 0 is the plain loss");
    }

    /// Dropout masks: p = 0 draws nothing (training bit for bit as before); otherwise about p
    /// of the units are zeroed and the rest scaled by 1/(1 − p), so each unit's expectation
    /// is kept; the forward pass applies them (an encoder with every unit dropped gives z₁'s
    /// mean as the bias alone).
    #[test]
    fn dropout_zeroes_about_p_of_the_hidden_units_keeps_their_expectation_and_reaches_the_forward() {
        let device = Device::flex();
        let (rows, cfg) = (400, CvaeConfig { encoder_units: 50, decoder_units: 30, ..CvaeConfig::improved() });
        let mut rng = Rng::new(3);
        let n0 = Noise::draw(rows, cfg.latent, &mut rng, &device).with_dropout(0.0, 50, 30, &mut rng, &device);
        assert!(n0.keep_enc.is_none() && n0.keep_dec.is_none(), "p = 0 draws no mask");
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        let _ = Noise::draw(rows, cfg.latent, &mut a, &device).with_dropout(0.0, 50, 30, &mut a, &device);
        let _ = Noise::draw(rows, cfg.latent, &mut b, &device);
        assert_eq!(a.uniform(), b.uniform(), "p = 0 leaves the generator where it was");

        let n = Noise::draw(rows, cfg.latent, &mut rng, &device).with_dropout(0.25, 50, 30, &mut rng, &device);
        for (mask, units) in [(n.keep_enc.unwrap(), 50), (n.keep_dec.unwrap(), 30)] {
            assert_eq!(mask.dims(), [rows, units]);
            let v = mask.into_data().try_to_vec::<f32>().unwrap();
            let zeros = v.iter().filter(|x| **x == 0.0).count() as f64 / v.len() as f64;
            assert!((zeros - 0.25).abs() < 0.02, "{zeros} of the units dropped");
            assert!(v.iter().all(|x| *x == 0.0 || (*x - 1.0 / 0.75).abs() < 1e-6), "kept units scaled by 1/(1 − p)");
            let mean = v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
            assert!((mean - 1.0).abs() < 0.03, "expectation {mean}");
        }

        let net = LimbNet::new(&cfg, 12, 9, 1, &device);
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; rows * 12], [rows, 12]), &device);
        let all = Noise::draw(rows, cfg.latent, &mut rng, &device).with_dropout(0.999, 50, 30, &mut rng, &device);
        let dropped_rows = {
            let m = all.keep_enc.clone().unwrap().into_data().try_to_vec::<f32>().unwrap();
            m.chunks_exact(50).map(|r| r.iter().all(|x| *x == 0.0)).collect::<Vec<_>>()
        };
        let mu1 = net.forward(x, Some(all)).mu1.into_data().try_to_vec::<f32>().unwrap();
        let bias = net.enc_mu.bias.as_ref().unwrap().val().into_data().try_to_vec::<f32>().unwrap();
        let kept = net.forward(Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 12], [1, 12]), &device), None);
        let undropped = kept.mu1.into_data().try_to_vec::<f32>().unwrap();
        assert!(dropped_rows.iter().filter(|d| **d).count() > rows / 2, "most rows lose every unit at p = 0.999");
        for (r, dropped) in dropped_rows.iter().enumerate() {
            let row = &mu1[r * cfg.latent..(r + 1) * cfg.latent];
            if *dropped {
                assert_eq!(row, &bias[..], "row {r}: no unit left, z₁'s mean is the bias");
            }
        }
        assert_ne!(&undropped[..], &bias[..], "without dropout the units reach z₁");
    }

    #[test]
    fn the_running_average_keeps_its_share_of_every_layer() {
        let (cfg, device) = (CvaeConfig::improved(), Device::flex());
        let (a, b) = (LimbNet::new(&cfg, 12, 9, 1, &device), LimbNet::new(&cfg, 12, 9, 2, &device));
        let (wa, wb) = ([values(&a.enc), values(&a.dec_logvar)], [values(&b.enc), values(&b.dec_logvar)]);
        let avg = a.averaged_towards(&b, 0.75);
        for (got, (x, y)) in [values(&avg.enc), values(&avg.dec_logvar)].iter().zip(wa.iter().zip(&wb)) {
            assert_ne!(x, y, "two seeds, two networks");
            for ((g, x), y) in got.iter().zip(x).zip(y) {
                assert!((g - (0.75 * x + 0.25 * y)).abs() < 1e-6, "{g} against {x} and {y}");
            }
        }
    }
}
