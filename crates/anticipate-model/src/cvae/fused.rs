//! Training's element-wise hot spots as single passes with their own gradients (a burn backend
//! extension on flex, forward and backward): the hidden layers' tanh and the decoder's Gaussian
//! negative log-likelihood. Composed from burn's primitives they were a scalar libm exp per
//! value, computed again in the backward pass, and a tensor allocated per step of the formula;
//! here the exponentials are the lean path's vector `kernel::exp`/`kernel::tanh`.

use super::kernel;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{unary, Backward, Ops, OpsKind};
use burn::backend::flex::{FlexTensor, Layout};
use burn::backend::tensor::FloatTensor;
use burn::backend::{backend_extension, Autodiff, Backend, Dispatch, Flex, TensorMetadata};
use burn::prelude::*;
use burn::tensor::{Bytes, DType, Shape};

/// The ops. Flex runs them; autodiff on flex adds their backward passes.
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// tanh, element-wise.
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Per row of `n × d` inputs, ½ Σ_j w_j (lv_j + ln 2π + (y_j − μ_j)² e^(−lv_j)) with
    /// w_j = e^(β·lv_j) held out of the gradient (β-NLL; w = 1 at β = 0): `n × 1`. `y` is data.
    fn gaussian_nll_rows(
        y: FloatTensor<Self>,
        mu: FloatTensor<Self>,
        logvar: FloatTensor<Self>,
        beta: f32,
    ) -> FloatTensor<Self>;
}

/// tanh through the extension: the same function within 3e-7 of f64 (tested), its gradient
/// 1 − tanh² from the output the forward kept.
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_tanh(x.into_dispatch()))
}

/// [`FusedOps::gaussian_nll_rows`] over tensors: `n × 1`.
pub fn gaussian_nll_rows(y: Tensor<2>, mu: Tensor<2>, logvar: Tensor<2>, beta: f32) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::gaussian_nll_rows(
        y.into_dispatch(),
        mu.into_dispatch(),
        logvar.into_dispatch(),
        beta,
    ))
}

const LN_2PI: f32 = 1.837_877_1;

/// A tensor's values in row-major order (copied only where its layout is not contiguous).
fn contiguous(t: &FlexTensor) -> FlexTensor {
    assert_eq!(t.dtype(), DType::F32, "the fused training ops run on f32 tensors");
    t.to_contiguous()
}

fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("a contiguous f32 tensor")
}

/// A tensor of `v`, which it takes over: flex's own `empty` zero-fills a byte buffer and then
/// copies it into an aligned one (a third of a training step's matrix products went there).
fn tensor(v: Vec<f32>, shape: Shape) -> FlexTensor {
    debug_assert_eq!(v.len(), shape.num_elements());
    FlexTensor::new(Bytes::from_elems(v), Layout::contiguous(shape), DType::F32)
}

/// `f` of every value, in a new buffer.
fn map(t: &FlexTensor, f: impl Fn(&[f32], &mut Vec<f32>)) -> FlexTensor {
    let t = contiguous(t);
    let mut out = Vec::with_capacity(t.shape().num_elements());
    f(values(&t), &mut out);
    tensor(out, t.shape())
}

fn flex_tanh(mut x: FlexTensor) -> FlexTensor {
    // In place where the tensor is the only holder of a buffer it spans exactly (a layer's
    // output, as in training), else into a new one.
    let whole = x.dtype() == DType::F32
        && x.layout().contiguous_offsets() == Some((0, x.shape().num_elements()))
        && x.bytes().len() == 4 * x.shape().num_elements();
    if whole {
        if let Some(v) = x.try_storage_mut::<f32>() {
            kernel::tanh(v);
            return x;
        }
    }
    map(&x, |v, out| {
        out.extend_from_slice(v);
        kernel::tanh(out);
    })
}

fn flex_tanh_backward(y: &FlexTensor, grad: FlexTensor) -> FlexTensor {
    let y = contiguous(y);
    map(&grad, |g, out| out.extend(g.iter().zip(values(&y)).map(|(g, y)| g * (1.0 - y * y))))
}

/// Rows and columns of a 2-D tensor.
fn rows_cols(t: &FlexTensor) -> (usize, usize) {
    let s = t.shape();
    assert_eq!(s.num_dims(), 2, "the likelihood's inputs are n × d");
    (s[0], s[1])
}

/// e^(−lv) and, at β ≠ 0, the weights e^(β·lv) of one row, in the scratch rows given.
fn row_exps(lv: &[f32], beta: f32, inv_var: &mut [f32], weight: &mut [f32]) {
    for (e, l) in inv_var.iter_mut().zip(lv) {
        *e = -l;
    }
    kernel::exp(inv_var);
    if beta != 0.0 {
        for (w, l) in weight.iter_mut().zip(lv) {
            *w = beta * l;
        }
        kernel::exp(weight);
    } else {
        weight.fill(1.0);
    }
}

/// Lanes of the row sums: independent partial sums, so the loop vectorises.
const LANES: usize = 16;

fn flex_nll_rows(y: FlexTensor, mu: FlexTensor, logvar: FlexTensor, beta: f32) -> FlexTensor {
    let (y, mu, lv) = (contiguous(&y), contiguous(&mu), contiguous(&logvar));
    let (n, d) = rows_cols(&mu);
    assert!(rows_cols(&y) == (n, d) && rows_cols(&lv) == (n, d), "y, μ and log σ² of one shape");
    let (ys, ms, ls) = (values(&y), values(&mu), values(&lv));
    let (mut inv_var, mut weight, mut term) = (vec![0.0; d], vec![0.0; d], vec![0.0; d]);
    let mut out = vec![0.0; n];
    for (r, o) in out.iter_mut().enumerate() {
        let row = r * d..(r + 1) * d;
        row_exps(&ls[row.clone()], beta, &mut inv_var, &mut weight);
        for ((((t, y), m), l), (e, w)) in
            term.iter_mut().zip(&ys[row.clone()]).zip(&ms[row.clone()]).zip(&ls[row]).zip(inv_var.iter().zip(&weight))
        {
            let diff = y - m;
            *t = w * (l + LN_2PI + diff * diff * e);
        }
        let mut acc = [0.0f32; LANES];
        let mut chunks = term.chunks_exact(LANES);
        for c in &mut chunks {
            for (a, t) in acc.iter_mut().zip(c) {
                *a += t;
            }
        }
        *o = 0.5 * (acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>());
    }
    tensor(out, Shape::new([n, 1]))
}

/// The gradients of [`flex_nll_rows`] with respect to μ and log σ², given the rows' gradient.
fn flex_nll_rows_backward(
    y: &FlexTensor,
    mu: &FlexTensor,
    logvar: &FlexTensor,
    beta: f32,
    grad: FlexTensor,
) -> (FlexTensor, FlexTensor) {
    let (y, mu, lv, g) = (contiguous(y), contiguous(mu), contiguous(logvar), contiguous(&grad));
    let (n, d) = rows_cols(&mu);
    let (ys, ms, ls, gs) = (values(&y), values(&mu), values(&lv), values(&g));
    assert_eq!(gs.len(), n, "one gradient per row");
    let (mut dm, mut dl) = (vec![0.0; n * d], vec![0.0; n * d]);
    let (mut inv_var, mut weight) = (vec![0.0; d], vec![0.0; d]);
    for (r, g) in gs.iter().enumerate() {
        let row = r * d..(r + 1) * d;
        row_exps(&ls[row.clone()], beta, &mut inv_var, &mut weight);
        for (((dm, dl), (y, m)), (e, w)) in dm[row.clone()]
            .iter_mut()
            .zip(&mut dl[row.clone()])
            .zip(ys[row.clone()].iter().zip(&ms[row]))
            .zip(inv_var.iter().zip(&weight))
        {
            let (diff, gw) = (m - y, g * w);
            *dm = gw * diff * e;
            *dl = 0.5 * gw * (1.0 - diff * diff * e);
        }
    }
    (tensor(dm, mu.shape()), tensor(dl, mu.shape()))
}

impl FusedOps for Flex {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        flex_tanh(x)
    }
    fn gaussian_nll_rows(
        y: FloatTensor<Self>,
        mu: FloatTensor<Self>,
        logvar: FloatTensor<Self>,
        beta: f32,
    ) -> FloatTensor<Self> {
        flex_nll_rows(y, mu, logvar, beta)
    }
}

#[derive(Debug)]
struct TanhBackward;

impl Backward<Flex, 1> for TanhBackward {
    /// The output: the gradient is 1 − y².
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let y = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |g| flex_tanh_backward(&y, g));
    }
}

#[derive(Debug)]
struct NllBackward;

impl Backward<Flex, 2> for NllBackward {
    /// y, μ, log σ² and β: the exponentials are cheaper to compute again than to keep.
    type State = (FlexTensor, FlexTensor, FlexTensor, f32);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (y, mu, lv, beta) = ops.state;
        let grad = grads.consume::<Flex>(&ops.node);
        let (d_mu, d_lv) = flex_nll_rows_backward(&y, &mu, &lv, beta, grad);
        let [mu_node, lv_node] = ops.parents;
        if let Some(node) = mu_node {
            grads.register::<Flex>(node.id, d_mu);
        }
        if let Some(node) = lv_node {
            grads.register::<Flex>(node.id, d_lv);
        }
    }
}

impl<C: CheckpointStrategy> FusedOps for Autodiff<Flex, C> {
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self> {
        // Compute bound: the output is kept for the backward pass, not recomputed.
        match TanhBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = flex_tanh(x.into_primitive());
                prep.finish(y.clone(), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_tanh(x.into_primitive())),
        }
    }

    fn gaussian_nll_rows(
        y: FloatTensor<Self>,
        mu: FloatTensor<Self>,
        logvar: FloatTensor<Self>,
        beta: f32,
    ) -> FloatTensor<Self> {
        let y = y.into_primitive();
        match NllBackward.prepare::<C>([mu.node(), logvar.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (mu, lv) = (mu.into_primitive(), logvar.into_primitive());
                let rows = flex_nll_rows(y.clone(), mu.clone(), lv.clone(), beta);
                prep.finish((y, mu, lv, beta), rows)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(flex_nll_rows(y, mu.into_primitive(), logvar.into_primitive(), beta))
            }
        }
    }
}

/// The likelihood in burn's composed ops, as the loss had it before: the tests' reference.
#[cfg(test)]
fn composed_nll_rows(y: Tensor<2>, mu: Tensor<2>, logvar: Tensor<2>, beta: f32) -> Tensor<2> {
    let sq = (y - mu).powi_scalar(2);
    let mut terms = logvar.clone().add_scalar(LN_2PI) + sq * logvar.clone().neg().exp();
    if beta != 0.0 {
        terms = terms * logvar.detach().mul_scalar(beta).exp();
    }
    terms.sum_dim(1).mul_scalar(0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn data(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// The fused likelihood's value and both gradients against burn's composed ops (the
    /// formula the loss used before), at β = 0 and 0.5, with and without autodiff.
    #[test]
    fn the_fused_likelihood_is_the_composed_one_and_so_are_its_gradients() {
        let device = Device::flex().autodiff();
        let (n, d) = (7, 37);
        let mut rng = Rng::new(11);
        let mut draw = |scale: f64| -> Vec<f32> { (0..n * d).map(|_| (rng.normal() * scale) as f32).collect() };
        let (y, mu, lv) =
            (draw(1.0), draw(1.0), draw(2.0).into_iter().map(|v| v.clamp(-12.0, 8.0)).collect::<Vec<_>>());
        let t = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [n, d]), &device);
        for beta in [0.0f32, 0.5] {
            let run = |fused: bool| {
                let (m, l) = (t(&mu).require_grad(), t(&lv).require_grad());
                let rows = if fused {
                    gaussian_nll_rows(t(&y), m.clone(), l.clone(), beta)
                } else {
                    composed_nll_rows(t(&y), m.clone(), l.clone(), beta)
                };
                // Rows weighted differently, so a gradient sent to the wrong row shows.
                let w = Tensor::<2>::from_data(TensorData::new((1..=n).map(|i| i as f32).collect(), [n, 1]), &device);
                let grads = (rows.clone() * w).sum().backward();
                let g = |x: &Tensor<2>| x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
                (data(rows), g(&m), g(&l))
            };
            let (want, got) = (run(false), run(true));
            let close = |a: &[f32], b: &[f32], what: &str| {
                assert_eq!(a.len(), b.len());
                for (i, (a, b)) in a.iter().zip(b).enumerate() {
                    assert!((a - b).abs() <= 2e-5 * (1.0 + b.abs()), "β {beta} {what}[{i}]: {a} against {b}");
                }
            };
            close(&got.0, &want.0, "rows");
            close(&got.1, &want.1, "∂μ");
            close(&got.2, &want.2, "∂lv");
            // Without autodiff: flex's own implementation, the same values.
            let plain = Device::flex();
            let p = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [n, d]), &plain);
            close(&data(gaussian_nll_rows(p(&y), p(&mu), p(&lv), beta)), &want.0, "rows without autodiff");
        }
    }

    #[test]
    fn the_fused_tanh_is_the_function_and_its_gradient_alone_or_in_a_graph() {
        let device = Device::flex().autodiff();
        let xs: Vec<f32> = (-4000..=4000).map(|i| i as f32 * 0.0025).chain([-30.0, -9.0, 1e-6, 9.0, 30.0]).collect();
        let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [1, xs.len()]), &device).require_grad();
        // Through a product, so the incoming gradient is not all ones.
        let y = tanh(x.clone());
        let grads = (y.clone() * 3.0).sum().backward();
        let g = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        for ((x, y), g) in xs.iter().zip(data(y)).zip(&g) {
            let want = (*x as f64).tanh();
            assert!((y as f64 - want).abs() < 3e-7, "tanh({x}) = {y}, not {want}");
            assert!((*g as f64 - 3.0 * (1.0 - want * want)).abs() < 3e-6, "3 tanh'({x}) = {g}");
        }
    }
}
