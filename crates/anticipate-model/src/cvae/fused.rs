//! Training's hot spots as single passes with their own gradients (a burn backend extension on
//! flex, forward and backward): the linear layers, their tanh, the log-variances' clamp and the
//! decoder's Gaussian negative log-likelihood. Composed from burn's primitives they were a
//! scalar libm exp per value, computed again in the backward pass, and a tensor allocated per
//! step of a formula; here the exponentials are the lean path's vector `kernel::exp` and
//! `kernel::tanh`, and every output is built in a buffer of its own.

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
    /// x·W + b: `x` n × i, `weight` i × o (burn's `Linear` layout), `bias` o; n × o.
    fn fused_linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Each value clamped to [lo, hi]; the gradient passes where the value was inside.
    fn fused_clamp(x: FloatTensor<Self>, lo: f32, hi: f32) -> FloatTensor<Self>;
    /// tanh, element-wise.
    fn fused_tanh(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Per row of `n × d` inputs, ½ Σ_j w_j (lv_j + ln 2π + (y_j − μ_j)² e^(−lv_j)) with
    /// w_j = e^(β·lv_j) held out of the gradient (β-NLL; w = 1 at β = 0): `n × 1`. `y` is data;
    /// −lv and β·lv within [−20, 20] (the network clamps lv to [−12, 8]).
    fn gaussian_nll_rows(
        y: FloatTensor<Self>,
        mu: FloatTensor<Self>,
        logvar: FloatTensor<Self>,
        beta: f32,
    ) -> FloatTensor<Self>;
}

/// A linear layer through the extension: the bias is the product's starting value and the
/// output buffer is the product's own, where burn's `Linear` allocates a product (zero-filled,
/// then copied into an aligned buffer) and then a second tensor for the bias' sum.
pub fn linear(l: &burn::nn::Linear, x: Tensor<2>) -> Tensor<2> {
    let w = l.weight.val();
    let b = match &l.bias {
        Some(b) => b.val(),
        None => Tensor::zeros([w.dims()[1]], &w.device()),
    };
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_linear(x.into_dispatch(), w.into_dispatch(), b.into_dispatch()))
}

/// `x` clamped to [lo, hi] in one pass, where burn's clamp is two comparisons and two masked
/// fills forward and two more fills backward. The gradient passes where the output is strictly
/// inside (burn's also at exactly a bound, a case of measure zero).
pub fn clamp(x: Tensor<2>, lo: f32, hi: f32) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as FusedOps>::fused_clamp(x.into_dispatch(), lo, hi))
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
/// copies it into an aligned one (a quarter of the matrix products' time in a training step).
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

/// `f` over the values: in place where the tensor is the only holder of a buffer it spans
/// exactly (a layer's output, as in training), else into a new buffer.
fn in_place(mut x: FlexTensor, f: impl Fn(&mut [f32])) -> FlexTensor {
    let n = x.shape().num_elements();
    let whole = x.dtype() == DType::F32 && x.layout().contiguous_offsets() == Some((0, n)) && x.bytes().len() == 4 * n;
    if whole {
        if let Some(v) = x.try_storage_mut::<f32>() {
            f(v);
            return x;
        }
    }
    map(&x, |v, out| {
        out.extend_from_slice(v);
        f(out);
    })
}

fn flex_tanh(x: FlexTensor) -> FlexTensor {
    in_place(x, kernel::tanh)
}

fn flex_clamp(x: FlexTensor, lo: f32, hi: f32) -> FlexTensor {
    in_place(x, |v| v.iter_mut().for_each(|x| *x = x.clamp(lo, hi)))
}

fn flex_clamp_backward(y: &FlexTensor, lo: f32, hi: f32, grad: FlexTensor) -> FlexTensor {
    let y = contiguous(y);
    map(&grad, |g, out| out.extend(g.iter().zip(values(&y)).map(|(g, y)| if lo < *y && *y < hi { *g } else { 0.0 })))
}

fn flex_tanh_backward(y: &FlexTensor, grad: FlexTensor) -> FlexTensor {
    let y = contiguous(y);
    map(&grad, |g, out| out.extend(g.iter().zip(values(&y)).map(|(g, y)| g * (1.0 - y * y))))
}

/// `dst = lhs · rhs` (`into`: + dst's values) over row-major operands given as (pointer,
/// column stride, row stride): gemm's single-threaded product, as flex runs it.
///
/// # Safety
/// Each operand spans `rows × cols` at its strides; `dst` is written in full (read too when
/// `into`).
#[allow(clippy::too_many_arguments)]
unsafe fn product(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    into: bool,
    lhs: (*const f32, isize, isize),
    rhs: (*const f32, isize, isize),
) {
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        n as isize,
        into,
        lhs.0,
        lhs.1,
        lhs.2,
        rhs.0,
        rhs.1,
        rhs.2,
        1.0,
        1.0,
        false,
        false,
        false,
        gemm::Parallelism::None,
    )
}

/// A buffer of `len` values that `fill` writes in full (a product without `into`).
fn written(len: usize, fill: impl FnOnce(*mut f32)) -> Vec<f32> {
    let mut v = Vec::with_capacity(len);
    fill(v.as_mut_ptr());
    // SAFETY: `fill` wrote all `len` values (the products' destinations are written in full).
    unsafe { v.set_len(len) };
    v
}

fn flex_linear(x: &FlexTensor, w: &FlexTensor, b: &FlexTensor) -> FlexTensor {
    let (x, w, b) = (contiguous(x), contiguous(w), contiguous(b));
    let ((n, i), (wi, o)) = (rows_cols(&x), rows_cols(&w));
    assert!(wi == i && b.shape().num_elements() == o, "a linear layer of {i} → {o} on rows of {wi}");
    let bias = values(&b);
    let mut y: Vec<f32> = Vec::with_capacity(n * o);
    for _ in 0..n {
        y.extend_from_slice(bias);
    }
    // SAFETY: x is n × i, W i × o, y n × o, all contiguous row-major.
    unsafe {
        product(
            (n, o, i),
            y.as_mut_ptr(),
            true,
            (values(&x).as_ptr(), 1, i as isize),
            (values(&w).as_ptr(), 1, o as isize),
        )
    };
    tensor(y, Shape::new([n, o]))
}

/// The gradients of [`flex_linear`] the parents need: g·Wᵀ, xᵀ·g and g's column sums.
fn flex_linear_backward(x: &FlexTensor, w: &FlexTensor, grad: FlexTensor, need: [bool; 3]) -> [Option<FlexTensor>; 3] {
    let (g, x, w) = (contiguous(&grad), contiguous(x), contiguous(w));
    let ((n, i), (_, o)) = (rows_cols(&x), rows_cols(&w));
    let (gs, xs, ws) = (values(&g), values(&x), values(&w));
    assert_eq!(gs.len(), n * o, "the output's gradient is n × o");
    // SAFETY (both products): g is n × o, W i × o, x n × i, contiguous; Wᵀ and xᵀ are the same
    // buffers with the strides swapped; each destination is written in full.
    let dx = need[0].then(|| {
        let v = written(n * i, |d| unsafe {
            product((n, i, o), d, false, (gs.as_ptr(), 1, o as isize), (ws.as_ptr(), o as isize, 1))
        });
        tensor(v, Shape::new([n, i]))
    });
    let dw = need[1].then(|| {
        let v = written(i * o, |d| unsafe {
            product((i, o, n), d, false, (xs.as_ptr(), i as isize, 1), (gs.as_ptr(), 1, o as isize))
        });
        tensor(v, Shape::new([i, o]))
    });
    let db = need[2].then(|| {
        let mut sums = vec![0.0f32; o];
        for row in gs.chunks_exact(o) {
            for (s, g) in sums.iter_mut().zip(row) {
                *s += g;
            }
        }
        tensor(sums, Shape::new([o]))
    });
    [dx, dw, db]
}

/// Rows and columns of a 2-D tensor.
fn rows_cols(t: &FlexTensor) -> (usize, usize) {
    let s = t.shape();
    assert_eq!(s.num_dims(), 2, "the fused ops take n × d tensors");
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
    fn fused_linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        flex_linear(&x, &weight, &bias)
    }
    fn fused_clamp(x: FloatTensor<Self>, lo: f32, hi: f32) -> FloatTensor<Self> {
        flex_clamp(x, lo, hi)
    }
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
struct LinearBackward;

impl Backward<Flex, 3> for LinearBackward {
    /// The input and the weights.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (x, w) = ops.state;
        let grad = grads.consume::<Flex>(&ops.node);
        let need = ops.parents.each_ref().map(|p| p.is_some());
        let parts = flex_linear_backward(&x, &w, grad, need);
        for (parent, part) in ops.parents.into_iter().zip(parts) {
            if let (Some(node), Some(part)) = (parent, part) {
                grads.register::<Flex>(node.id, part);
            }
        }
    }
}

#[derive(Debug)]
struct ClampBackward;

impl Backward<Flex, 1> for ClampBackward {
    /// The output and the bounds.
    type State = (FlexTensor, f32, f32);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let (y, lo, hi) = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |g| flex_clamp_backward(&y, lo, hi, g));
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
    fn fused_linear(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>) -> FloatTensor<Self> {
        match LinearBackward.prepare::<C>([x.node(), weight.node(), bias.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (x, w) = (x.into_primitive(), weight.into_primitive());
                let y = flex_linear(&x, &w, bias.primitive());
                prep.finish((x, w), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_linear(x.primitive(), weight.primitive(), bias.primitive())),
        }
    }

    fn fused_clamp(x: FloatTensor<Self>, lo: f32, hi: f32) -> FloatTensor<Self> {
        match ClampBackward.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = flex_clamp(x.into_primitive(), lo, hi);
                prep.finish((y.clone(), lo, hi), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(flex_clamp(x.into_primitive(), lo, hi)),
        }
    }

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

    /// The fused layer's output and its three gradients against burn's `Linear` (product, then
    /// the bias broadcast), with the input tracked too (a hidden layer) and not (the data).
    #[test]
    fn the_fused_linear_layer_is_burns_and_so_are_its_gradients() {
        let device = Device::flex().autodiff();
        let (n, i, o) = (9, 23, 17);
        let mut rng = Rng::new(5);
        let mut draw = |len: usize| -> Vec<f32> { (0..len).map(|_| rng.normal() as f32).collect() };
        let (xs, ws, bs) = (draw(n * i), draw(i * o), draw(o));
        let upstream = Tensor::<2>::from_data(TensorData::new(draw(n * o), [n, o]), &device);
        for track_x in [true, false] {
            let run = |fused: bool| {
                let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [n, i]), &device);
                let x = if track_x { x.require_grad() } else { x };
                let l = burn::nn::Linear {
                    weight: burn::module::Param::from_tensor(Tensor::from_data(
                        TensorData::new(ws.clone(), [i, o]),
                        &device,
                    )),
                    bias: Some(burn::module::Param::from_tensor(Tensor::from_data(
                        TensorData::new(bs.clone(), [o]),
                        &device,
                    ))),
                };
                let y = if fused { linear(&l, x.clone()) } else { l.forward(x.clone()) };
                let grads = (y.clone() * upstream.clone()).sum().backward();
                let dx = x.grad(&grads).map(|g| g.into_data().try_to_vec::<f32>().unwrap());
                let dw = l.weight.val().grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
                let db = l.bias.as_ref().unwrap().val().grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
                (data(y), dx, dw, db)
            };
            let (want, got) = (run(false), run(true));
            let close = |a: &[f32], b: &[f32], what: &str| {
                assert_eq!(a.len(), b.len(), "{what}");
                for (k, (a, b)) in a.iter().zip(b).enumerate() {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{what}[{k}]: {a} against {b}");
                }
            };
            close(&got.0, &want.0, "y");
            assert_eq!(got.1.is_some(), track_x, "∂x exactly where x is tracked");
            if let (Some(a), Some(b)) = (&got.1, &want.1) {
                close(a, b, "∂x");
            }
            close(&got.2, &want.2, "∂W");
            close(&got.3, &want.3, "∂b");
        }
    }

    /// Clamped values bit for bit burn's; the gradient zero outside the bounds, passed inside.
    #[test]
    fn the_fused_clamp_is_burns_and_stops_the_gradient_outside() {
        let device = Device::flex().autodiff();
        let xs: Vec<f32> = vec![-20.0, -12.5, -11.9, 0.0, 3.0, 7.99, 8.01, 30.0, f32::NAN];
        let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [1, xs.len()]), &device).require_grad();
        let y = clamp(x.clone(), -12.0, 8.0);
        let want = data(x.clone().clamp(-12.0, 8.0));
        let grads = (y.clone() * 2.0).sum().backward();
        let g = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        for (k, ((got, want), x)) in data(y).iter().zip(&want).zip(&xs).enumerate() {
            assert!(got.to_bits() == want.to_bits(), "clamp({x}) = {got}, burn's {want}");
            let inside = (-12.0..=8.0).contains(x);
            assert_eq!(g[k], if inside { 2.0 } else { 0.0 }, "gradient at {x}");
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
