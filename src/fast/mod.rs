//! drive's kernels ([`crate::kernels`]) as burn operations, for training
//! and batched evaluation on the flex backend: convolution fused with its
//! activation, and BatchNorm with batch statistics, each with a
//! hand-written backward pass. Registered through burn's backend extension
//! (`#[backend_extension(Flex, Autodiff)]`); the nets call [`conv2d_act`],
//! [`batch_norm`] and, for a convolution followed by a BatchNorm in
//! training, [`conv_act_bn`] (the two in one pass over each image) or,
//! where another convolution takes that BatchNorm's output,
//! [`conv_act_pending`] (the BatchNorm applied as the next convolution
//! loads its input, never written), which
//! fall back to burn's stock ops on any other
//! device (`--device ndarray` is the cross-check) or when
//! [`set_enabled(false)`](set_enabled) (the tests' stock path).
//!
//! Inside an operation tensors are burn's NCHW; each image is converted to
//! the kernels' layout in thread-local scratch, so a layer never holds a
//! second copy of the whole batch.

// `Err` hands the input tensor back for the stock path: no error to shrink.
#![allow(clippy::result_large_err)]

mod autodiff;
mod flex;
pub mod profile;

use std::sync::atomic::{AtomicBool, Ordering};

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, backend_extension};
use burn::nn::conv::Conv2d;
use burn::nn::activation::Activation;
use burn::nn::{BatchNorm, Lstm, LstmState, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use crate::kernels::Act;

#[backend_extension(Flex, Autodiff)]
// The operations return the tuples of tensors their backward passes need.
#[allow(clippy::type_complexity)]
pub trait DriveOps: Backend {
    /// `act(conv(x, weight) + bias)`: `[N, cin, H, W]` -> `[N, cout, OH, OW]`,
    /// square kernel, equal strides and padding. `act`: see [`act_code`].
    fn drive_conv2d(x: FloatTensor<Self>, weight: FloatTensor<Self>, bias: FloatTensor<Self>, stride: usize, pad: usize, act: u8) -> FloatTensor<Self>;

    /// Gradients `(dx, dweight, dbias)` of [`DriveOps::drive_conv2d`] given
    /// its output `y` and the gradient `dy` there; `dx` is empty unless `need_dx`.
    #[allow(clippy::too_many_arguments)]
    fn drive_conv2d_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        y: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        act: u8,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// [`DriveOps::drive_conv2d`] and then [`DriveOps::drive_batch_norm`] on
    /// its output `z`, in one operation so that BatchNorm's statistics come
    /// from each image's output while it is in cache and, in the backward
    /// pass, its input gradient goes straight into the convolution's:
    /// `(output, z, mean, biased variance)`, the same values as the two
    /// operations give.
    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        act: u8,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Gradients `(dx, dweight, dbias, dgamma, dbeta)` of [`DriveOps::drive_conv_bn`]
    /// given `z` and the batch statistics it returned and the gradient `dy`
    /// of its output; `dx` is empty unless `need_dx`.
    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        z: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        variance: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        stride: usize,
        pad: usize,
        act: u8,
        epsilon: f64,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// [`DriveOps::drive_conv2d`] on `[n, c, h, w]` values held, when
    /// `in_norm`, as a BatchNorm's input with its batch statistics after
    /// them (the packed form: the `n * c * h * w` values, then `c` means,
    /// then `c` biased variances), normalised with `in_gamma`, `in_beta`
    /// and `in_eps` as each image is loaded, so that BatchNorm's output is
    /// never written. With `stats`, the output is packed the same way
    /// (its batch statistics after it), for the next layer to normalise.
    /// Returns `(output, mean, variance)`, the last two empty without `stats`.
    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed(
        x: FloatTensor<Self>,
        in_gamma: FloatTensor<Self>,
        in_beta: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        n: usize,
        h: usize,
        w: usize,
        stride: usize,
        pad: usize,
        act: u8,
        in_norm: bool,
        stats: bool,
        in_eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Gradients `(dx, dweight, dbias, din_gamma, din_beta)` of
    /// [`DriveOps::drive_conv_packed`] from its output and the gradient
    /// there; packed gradients (of a packed input or output) are the
    /// gradient at the values through the affine map, then those of the
    /// means and the variances. `dx` is empty unless `need_dx` or `in_norm`.
    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed_backward(
        x: FloatTensor<Self>,
        in_gamma: FloatTensor<Self>,
        in_beta: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        out: FloatTensor<Self>,
        dout: FloatTensor<Self>,
        n: usize,
        h: usize,
        w: usize,
        stride: usize,
        pad: usize,
        act: u8,
        in_norm: bool,
        stats: bool,
        in_eps: f64,
        need_dx: bool,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// A packed BatchNorm input ([`DriveOps::drive_conv_packed`]) normalised: `[n, c, h, w]`.
    #[allow(clippy::too_many_arguments)]
    fn drive_bn_apply(packed: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, n: usize, h: usize, w: usize, eps: f64) -> FloatTensor<Self>;

    /// Gradients `(dpacked, dgamma, dbeta)` of [`DriveOps::drive_bn_apply`].
    #[allow(clippy::too_many_arguments)]
    fn drive_bn_apply_backward(
        packed: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        n: usize,
        h: usize,
        w: usize,
        eps: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// BatchNorm with the batch's statistics: `(output, mean, biased variance)`.
    fn drive_batch_norm(x: FloatTensor<Self>, gamma: FloatTensor<Self>, beta: FloatTensor<Self>, epsilon: f64) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// A `k` x `k` pool with stride `stride`, no padding, ceil-mode output
    /// size, over `[N, C, H, W]`: `kind` 0 max, 1 average (over the cells inside).
    fn drive_pool2d(x: FloatTensor<Self>, kind: u8, k: usize, stride: usize) -> FloatTensor<Self>;

    /// The input gradient of [`DriveOps::drive_pool2d`] given its input, output and output gradient.
    fn drive_pool2d_backward(x: FloatTensor<Self>, y: FloatTensor<Self>, dy: FloatTensor<Self>, kind: u8, k: usize, stride: usize) -> FloatTensor<Self>;

    /// `x * mask / keep` with the mask a function of `seed` and the index of
    /// each run of `group` elements (1: element-wise, H*W: whole channels).
    fn drive_dropout(x: FloatTensor<Self>, keep: f64, seed: u64, group: usize) -> FloatTensor<Self>;

    /// The input gradient of [`DriveOps::drive_dropout`] given its output `y`.
    fn drive_dropout_backward(y: FloatTensor<Self>, dy: FloatTensor<Self>, keep: f64, seed: u64, group: usize) -> FloatTensor<Self>;

    /// A one-layer LSTM, `x [B, T, In]` from `(h0, c0) [B, H]`, weights
    /// stacked i, f, g, o (`w_ih [In, 4H]`, `w_hh [H, 4H]`, `b [4H]`).
    /// Returns `[B, T + 2, H]` (the T hidden states, then the final hidden
    /// and cell state) and the gates and cells the backward pass needs.
    #[allow(clippy::too_many_arguments)]
    fn drive_lstm(
        x: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        b: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);

    /// Gradients `(dx, dh0, dc0, dw_ih, dw_hh, db)` of [`DriveOps::drive_lstm`]
    /// given its output, cache and the gradient of its output.
    #[allow(clippy::too_many_arguments)]
    fn drive_lstm_backward(
        x: FloatTensor<Self>,
        h0: FloatTensor<Self>,
        c0: FloatTensor<Self>,
        w_ih: FloatTensor<Self>,
        w_hh: FloatTensor<Self>,
        out: FloatTensor<Self>,
        cache: FloatTensor<Self>,
        dout: FloatTensor<Self>,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// Gradients `(dx, dgamma, dbeta)` of [`DriveOps::drive_batch_norm`].
    fn drive_batch_norm_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        mean: FloatTensor<Self>,
        variance: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        epsilon: f64,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

static ENABLED: AtomicBool = AtomicBool::new(true);

static FUSED: AtomicBool = AtomicBool::new(true);

/// Turns the fused convolution + BatchNorm operation ([`conv_act_bn`]) on
/// or off for the whole process, leaving the two operations apart (the
/// tests compare the two bit for bit). `DRIVE_FUSE_BN=0` starts with it off,
/// for measuring what the fusion buys.
pub fn set_fused(on: bool) {
    FUSED.store(on, Ordering::SeqCst);
}

fn fused() -> bool {
    static ENV: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let env_off = *ENV.get_or_init(|| std::env::var_os("DRIVE_FUSE_BN").is_some_and(|v| v == "0"));
    !env_off && FUSED.load(Ordering::SeqCst)
}

/// Whether BatchNorms between convolutions stay [`Pending`]: with the
/// fusion, unless `DRIVE_PENDING_BN=0` (this one alone off, for A/B runs).
fn pending() -> bool {
    static ENV: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let env_off = *ENV.get_or_init(|| std::env::var_os("DRIVE_PENDING_BN").is_some_and(|v| v == "0"));
    !env_off && fused()
}

/// Turns drive's fast operations on or off for the whole process (tests
/// compare the two paths on the same weights). `DRIVE_STOCK_OPS=1` starts
/// with them off.
pub fn set_enabled(on: bool) {
    ENABLED.store(on, Ordering::SeqCst);
}

/// Whether tensors on `device` take drive's operations.
pub fn enabled(device: &Device) -> bool {
    static ENV: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let env_off = *ENV.get_or_init(|| std::env::var_os("DRIVE_STOCK_OPS").is_some_and(|v| v != "0"));
    !env_off && ENABLED.load(Ordering::SeqCst) && *device == Device::flex()
}

/// The activation as the operations encode it.
fn act_code(a: Act) -> u8 {
    match a {
        Act::None => 0,
        Act::Relu => 1,
        Act::Elu => 2,
        Act::Sigmoid => 3,
    }
}

fn kernel_act(code: u8) -> Act {
    match code {
        1 => Act::Relu,
        2 => Act::Elu,
        3 => Act::Sigmoid,
        _ => Act::None,
    }
}

/// `conv`'s stride and padding if the fast operation covers it.
fn conv_geometry(conv: &Conv2d) -> Option<(usize, usize)> {
    let [kh, kw] = conv.kernel_size;
    let pad = match conv.padding {
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
        PaddingConfig2d::Valid => 0,
        _ => return None,
    };
    let ok = kh == kw && conv.stride[0] == conv.stride[1] && conv.dilation == [1, 1] && conv.groups == 1 && conv.bias.is_some();
    ok.then_some((conv.stride[0], pad))
}

/// `act(conv(x))` on drive's kernels, or `Err(x)` back where they do not
/// apply (another device, the stock path, a convolution they do not cover).
pub fn conv2d_act(x: Tensor<4>, conv: &Conv2d, act: Act) -> Result<Tensor<4>, Tensor<4>> {
    let (Some((stride, pad)), Some(bias)) = (conv_geometry(conv), conv.bias.as_ref()) else { return Err(x) };
    if !enabled(&x.device()) {
        return Err(x);
    }
    let y = Dispatch::drive_conv2d(x.into_dispatch(), conv.weight.val().into_dispatch(), bias.val().into_dispatch(), stride, pad, act_code(act));
    Ok(Tensor::from_dispatch(y))
}

/// `bn(act(conv(x)))` in training, as one operation on drive's kernels
/// ([`DriveOps::drive_conv_bn`]), updating the running statistics as
/// [`batch_norm`] does; `Err(x)` back where it does not apply (not
/// training, another device, the stock path, the fusion turned off, a
/// convolution the kernels do not cover), for the two operations apart.
pub fn conv_act_bn(x: Tensor<4>, conv: &Conv2d, act: Act, bn: &BatchNorm) -> Result<Tensor<4>, Tensor<4>> {
    let Some(geometry) = conv_geometry(conv) else { return Err(x) };
    if !fusable(&x, bn) {
        return Err(x);
    }
    // Parameters in the order the two operations first touch them (burn initialises them lazily).
    let (w, b) = conv_params(conv);
    let (y, mean, var) = conv_bn(x, w, b, geometry, act, bn.gamma.val(), bn.beta.val(), bn.epsilon);
    update_running(bn, mean, var);
    Ok(y)
}

/// A BatchNorm's output not yet computed, in training on drive's kernels:
/// its input and batch statistics packed in one tensor
/// ([`DriveOps::drive_conv_packed`]) with the parameters to apply. A
/// convolution that takes it normalises each image as it loads it
/// ([`conv_act_pending`]), so the normalised tensor is never written and
/// the BatchNorm's backward pass needs no sums over the batch of its own.
pub struct Pending {
    packed: Tensor<1>,
    dims: [usize; 4],
    gamma: Tensor<1>,
    beta: Tensor<1>,
    eps: f64,
}

/// A layer's output: a tensor, or a BatchNorm's [`Pending`] one.
// One at a time through a forward pass, moved, never stored in bulk: boxing a variant buys nothing.
#[allow(clippy::large_enum_variant)]
pub enum Feature {
    Plain(Tensor<4>),
    Pending(Pending),
}

impl Feature {
    /// The tensor, normalised if it is pending.
    pub fn into_tensor(self) -> Tensor<4> {
        match self {
            Feature::Plain(t) => t,
            Feature::Pending(p) => {
                let [n, _, h, w] = p.dims;
                let y = Dispatch::drive_bn_apply(p.packed.into_dispatch(), p.gamma.into_dispatch(), p.beta.into_dispatch(), n, h, w, p.eps);
                Tensor::from_dispatch(y)
            }
        }
    }

    pub fn dims(&self) -> [usize; 4] {
        match self {
            Feature::Plain(t) => t.dims(),
            Feature::Pending(p) => p.dims,
        }
    }
}

/// `act(conv(x))`, then `bn` if given, on drive's kernels with `bn`'s
/// output left [`Pending`] and a pending input normalised as it is
/// loaded; `Err(x)` back where that does not apply: nothing pending in or
/// out, or where [`conv_act_bn`]'s fusion would not apply.
pub fn conv_act_pending(x: Feature, conv: &Conv2d, act: Act, bn: Option<&BatchNorm>) -> Result<Feature, Feature> {
    let Some((stride, pad)) = conv_geometry(conv) else { return Err(x) };
    let device = match &x {
        Feature::Plain(t) => t.device(),
        Feature::Pending(p) => p.packed.device(),
    };
    let training = |bn: &BatchNorm| pending() && device.is_autodiff() && bn.training.is_enabled() && enabled(&device);
    match (&x, bn) {
        (Feature::Plain(_), None) => return Err(x),
        (_, Some(bn)) if !training(bn) => return Err(x),
        _ => {}
    }
    let [n, cin, h, w] = x.dims();
    // Parameters in the order the two operations apart first touch them (burn initialises them lazily).
    let (cw, cb) = conv_params(conv);
    let out_bn = bn.map(|bn| (bn, bn.gamma.val(), bn.beta.val()));
    let (input, in_gamma, in_beta, in_norm, in_eps) = match x {
        Feature::Plain(t) => (t.into_dispatch(), Tensor::<1>::zeros([1], &device), Tensor::<1>::zeros([1], &device), false, 0.0),
        Feature::Pending(p) => (p.packed.into_dispatch(), p.gamma, p.beta, true, p.eps),
    };
    let stats = out_bn.is_some();
    let (out, mean, var) = Dispatch::drive_conv_packed(
        input,
        in_gamma.into_dispatch(),
        in_beta.into_dispatch(),
        cw.into_dispatch(),
        cb.into_dispatch(),
        n,
        h,
        w,
        stride,
        pad,
        act_code(act),
        in_norm,
        stats,
        in_eps,
    );
    Ok(match out_bn {
        Some((bn, gamma, beta)) => {
            update_running(bn, Tensor::from_dispatch(mean), Tensor::from_dispatch(var));
            let [kh, kw] = conv.kernel_size;
            let cout = conv.weight.lazy_shape()[0];
            let (oh, ow) = crate::kernels::ConvShape { cin, cout, kh, kw, stride, pad }.out(h, w);
            Feature::Pending(Pending { packed: Tensor::from_dispatch(out), dims: [n, cout, oh, ow], gamma, beta, eps: bn.epsilon })
        }
        None => Feature::Plain(Tensor::from_dispatch(out)),
    })
}

/// Fire's expand branches and the BatchNorm over their concatenation,
/// `bn(cat(act(e1(s)), act(e3(s))))`, as two fused operations, one per
/// branch, each with its slice of the BatchNorm's parameters: BatchNorm
/// is per channel, so the halves' statistics and gradients are the whole
/// one's. `Err(s)` back where [`conv_act_bn`] would not apply.
pub fn expand_cat_bn(s: Tensor<4>, e1: &Conv2d, e3: &Conv2d, act: Act, bn: &BatchNorm) -> Result<Tensor<4>, Tensor<4>> {
    let (Some(g1), Some(g3)) = (conv_geometry(e1), conv_geometry(e3)) else { return Err(s) };
    if !fusable(&s, bn) {
        return Err(s);
    }
    // Both convolutions' parameters before the BatchNorm's, as apart.
    let ((w1, b1), (w3, b3)) = (conv_params(e1), conv_params(e3));
    let (gamma, beta) = (bn.gamma.val(), bn.beta.val());
    let (c1, c3) = (w1.dims()[0], w3.dims()[0]);
    let half = |t: &Tensor<1>, first: bool| if first { t.clone().slice([0..c1]) } else { t.clone().slice([c1..c1 + c3]) };
    let (y1, m1, v1) = conv_bn(s.clone(), w1, b1, g1, act, half(&gamma, true), half(&beta, true), bn.epsilon);
    let (y3, m3, v3) = conv_bn(s, w3, b3, g3, act, half(&gamma, false), half(&beta, false), bn.epsilon);
    update_running(bn, Tensor::cat(vec![m1, m3], 0), Tensor::cat(vec![v1, v3], 0));
    Ok(Tensor::cat(vec![y1, y3], 1))
}

/// Whether [`conv_act_bn`]'s fusion applies to `x` and `bn`.
fn fusable(x: &Tensor<4>, bn: &BatchNorm) -> bool {
    let device = x.device();
    fused() && device.is_autodiff() && bn.training.is_enabled() && enabled(&device)
}

/// A convolution's weight and bias, touched in that order (the bias is
/// there: [`conv_geometry`] checked).
fn conv_params(conv: &Conv2d) -> (Tensor<4>, Tensor<1>) {
    let w = conv.weight.val();
    let b = conv.bias.as_ref().map(|b| b.val()).expect("conv_geometry checked the bias");
    (w, b)
}

/// [`DriveOps::drive_conv_bn`]: `(output, batch mean, batch variance)`.
#[allow(clippy::too_many_arguments)]
fn conv_bn(x: Tensor<4>, w: Tensor<4>, b: Tensor<1>, (stride, pad): (usize, usize), act: Act, gamma: Tensor<1>, beta: Tensor<1>, eps: f64) -> (Tensor<4>, Tensor<1>, Tensor<1>) {
    let (x, w, b, g, beta) = (x.into_dispatch(), w.into_dispatch(), b.into_dispatch(), gamma.into_dispatch(), beta.into_dispatch());
    let (y, _z, mean, var) = Dispatch::drive_conv_bn(x, w, b, g, beta, stride, pad, act_code(act), eps);
    (Tensor::from_dispatch(y), Tensor::from_dispatch(mean), Tensor::from_dispatch(var))
}

/// A ceil-mode pool on drive's kernels, or `Err(x)` back where they do not apply.
pub fn pool2d(x: Tensor<4>, kind: crate::kernels::PoolKind, k: usize, stride: usize) -> Result<Tensor<4>, Tensor<4>> {
    if !enabled(&x.device()) {
        return Err(x);
    }
    let code = match kind {
        crate::kernels::PoolKind::Max => 0,
        crate::kernels::PoolKind::Avg => 1,
    };
    Ok(Tensor::from_dispatch(Dispatch::drive_pool2d(x.into_dispatch(), code, k, stride)))
}

thread_local! {
    /// `(seed, masks drawn)` while a trainer owns this thread's dropout masks.
    static DROPOUT_STREAM: std::cell::Cell<Option<(u64, u64)>> = const { std::cell::Cell::new(None) };
}

/// From here until the next call on this thread, dropout masks are functions
/// of `seed` and their order alone (`None`: drawn from flex's generator
/// again). The trainer sets one per batch, so masks neither depend on the
/// device nor on other threads drawing from burn's process-wide generator
/// (two trainings in one process, as in the tests, would otherwise take
/// each other's draws).
pub fn seed_dropout(seed: Option<u64>) {
    DROPOUT_STREAM.with(|c| c.set(seed.map(|s| (s, 0))));
}

fn dropout_seed() -> u64 {
    let next = DROPOUT_STREAM.with(|c| {
        c.get().map(|(s, n)| {
            c.set(Some((s, n + 1)));
            crate::facts::splitmix(s ^ crate::facts::splitmix(n + 1))
        })
    });
    if let Some(seed) = next {
        return seed;
    }
    let draw = Tensor::<1>::random([2], burn::tensor::Distribution::Uniform(0.0, 16_777_216.0), &Device::flex());
    let v = draw.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
    v.iter().fold(0u64, |s, r| (s << 24) ^ *r as u64)
}

/// Dropout with probability `prob` (whole channels of an `[N, C, H, W]`
/// tensor when `channels`), on drive's hashed masks everywhere: one fused
/// operation on flex, burn's ops with the same mask elsewhere (and on the
/// stock path), so both paths drop the same units for a seeded generator.
/// Only called in training; the mask's seed comes from the trainer's
/// per-batch stream ([`seed_dropout`]) whatever the tensor's device, so a
/// training drops the same units on a GPU as on the CPU (outside a
/// trainer, from flex's generator).
pub fn dropout<const D: usize>(x: Tensor<D>, prob: f64, channels: bool) -> Tensor<D> {
    let device = x.device();
    let seed = dropout_seed();
    let dims = x.dims();
    let group: usize = if channels { dims[2..].iter().product() } else { 1 };
    let keep = 1.0 - prob;
    if enabled(&device) {
        return Tensor::from_dispatch(Dispatch::drive_dropout(x.into_dispatch(), keep, seed, group));
    }
    let n = dims.iter().product::<usize>();
    let mask = crate::kernels::dropout::apply(&vec![1f32; n], keep, seed, group);
    // A constant on the input's device: no gradient flows into the mask.
    x * Tensor::<D>::from_data(burn::tensor::TensorData::new(mask, dims), &device)
}

/// A one-layer, batch-first LSTM of burn's on drive's kernels (all four
/// gates in one product per step, the input projection of every step in
/// one), or `Err` with the arguments back where they do not apply (off
/// flex, clipping, reversed input, coupled gates).
#[allow(clippy::type_complexity)]
pub fn lstm(l: &Lstm, x: Tensor<3>, state: Option<LstmState<2>>) -> Result<(Tensor<3>, LstmState<2>), (Tensor<3>, Option<LstmState<2>>)> {
    let Some(forget) = l.forget_gate.as_ref() else { return Err((x, state)) };
    let standard = matches!(
        (&l.gate_activation, &l.cell_activation, &l.hidden_activation),
        (Activation::Sigmoid(_), Activation::Tanh(_), Activation::Tanh(_))
    );
    if !enabled(&x.device()) || !l.batch_first || l.reverse || l.clip.is_some() || !standard {
        return Err((x, state));
    }
    let [b, t, _] = x.dims();
    let h = l.d_hidden;
    let device = x.device();
    let (c0, h0) = match state {
        Some(s) => (s.cell, s.hidden),
        None => (Tensor::zeros([b, h], &device), Tensor::zeros([b, h], &device)),
    };
    // burn initialises parameters lazily, on first use, from one generator:
    // touch them in the order burn's own LSTM does (input, forget, output,
    // cell gate; input then hidden transform; weight then bias), so both
    // paths start from the same weights.
    for g in [&l.input_gate, forget, &l.output_gate, &l.cell_gate] {
        for lin in [&g.input_transform, &g.hidden_transform] {
            let _ = lin.weight.val();
            if let Some(b) = &lin.bias {
                let _ = b.val();
            }
        }
    }
    let gates = [&l.input_gate, forget, &l.cell_gate, &l.output_gate];
    let w_ih = Tensor::cat(gates.iter().map(|g| g.input_transform.weight.val()).collect(), 1);
    let w_hh = Tensor::cat(gates.iter().map(|g| g.hidden_transform.weight.val()).collect(), 1);
    let bias = |lin: &burn::nn::Linear| lin.bias.as_ref().map_or_else(|| Tensor::zeros([h], &device), |p| p.val());
    let bs = Tensor::cat(gates.iter().map(|g| bias(&g.input_transform) + bias(&g.hidden_transform)).collect(), 0);
    let (out, _cache) = Dispatch::drive_lstm(x.into_dispatch(), h0.into_dispatch(), c0.into_dispatch(), w_ih.into_dispatch(), w_hh.into_dispatch(), bs.into_dispatch());
    let out = Tensor::<3>::from_dispatch(out);
    let y = out.clone().slice([0..b, 0..t, 0..h]);
    let hn = out.clone().slice([0..b, t..t + 1, 0..h]).reshape([b, h]);
    let cn = out.slice([0..b, t + 1..t + 2, 0..h]).reshape([b, h]);
    Ok((y, LstmState::new(cn, hn)))
}

/// Whether `device` is one of the CPU backends (flex, ndarray).
fn cpu(device: &Device) -> bool {
    let bare = device.clone().inner();
    bare == Device::flex() || bare == crate::device::DeviceKind::Ndarray.device()
}

/// Training-mode BatchNorm out of plain tensor operations, the statistics
/// reduced one dimension at a time, for the GPU backends: burn 0.22.1's
/// `batch_norm_train` (which reduces a `[C, N*H*W]` reshape of the input in
/// one pass) returned wrong outputs on wgpu for SqueezeFCN's first layer
/// (`[8, 12, 94, 168]`: values up to 161 where flex gives at most 7.0, on
/// lavapipe, 2026-12-16), while these reductions agree with flex to 1e-7.
/// Autodiff differentiates the operations; the running statistics are
/// updated as burn's module does.
fn batch_norm_by_dims<const D: usize>(bn: &BatchNorm, x: Tensor<D>) -> Tensor<D> {
    let dims = x.dims();
    let c = dims[1];
    let reduce = |t: Tensor<D>| (0..D).filter(|d| *d != 1).fold(t, |t, d| t.mean_dim(d));
    let mean = reduce(x.clone());
    let centered = x - mean.clone();
    let var = reduce(centered.clone().powi_scalar(2));
    let mut per_channel = [1usize; D];
    per_channel[1] = c;
    let y = centered / var.clone().add_scalar(bn.epsilon).sqrt() * bn.gamma.val().reshape(per_channel) + bn.beta.val().reshape(per_channel);
    update_running(bn, mean.reshape([c]), var.reshape([c]));
    y
}

/// Running statistics after a training batch with `mean` and (biased) `var`, as burn's BatchNorm does it.
fn update_running(bn: &BatchNorm, mean: Tensor<1>, var: Tensor<1>) {
    let (device, m) = (mean.device(), bn.momentum);
    let running_mean = bn.running_mean.value_sync().to_device(&device).mul_scalar(1.0 - m).add(mean.detach().mul_scalar(m));
    let running_var = bn.running_var.value_sync().to_device(&device).mul_scalar(1.0 - m).add(var.detach().mul_scalar(m));
    bn.running_mean.update(running_mean.detach());
    bn.running_var.update(running_var.detach());
}

/// `bn` on `x`: in training (an autodiff device and a layer in training
/// mode) with the batch's statistics on drive's kernels (on a GPU backend,
/// [`batch_norm_by_dims`]), updating the running statistics exactly as
/// burn's BatchNorm does; otherwise burn's own.
pub fn batch_norm<const D: usize>(bn: &BatchNorm, x: Tensor<D>) -> Tensor<D> {
    let device = x.device();
    if !(device.is_autodiff() && bn.training.is_enabled()) {
        return bn.forward(x);
    }
    if !enabled(&device) {
        return if cpu(&device) { bn.forward(x) } else { batch_norm_by_dims(bn, x) };
    }
    let (y, mean, var) = Dispatch::drive_batch_norm(x.into_dispatch(), bn.gamma.val().into_dispatch(), bn.beta.val().into_dispatch(), bn.epsilon);
    update_running(bn, Tensor::from_dispatch(mean), Tensor::from_dispatch(var));
    Tensor::from_dispatch(y)
}
