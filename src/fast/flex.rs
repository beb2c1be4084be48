//! The operations on burn's flex backend: tensors in, f32 slices to the
//! kernels, tensors out. Batches are split over rayon's pool (the
//! `--threads` pool burn runs on), one image at a time per thread.

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::backend::TensorMetadata;
use burn::tensor::{Shape, TensorData};
use rayon::prelude::*;

use super::profile::{Op, Part};
use super::{DriveOps, kernel_act};
use crate::kernels::conv_grad::{ConvWeightGrad, InputGrad};
use crate::kernels::pool::{pool_planes, pool_planes_backward};
use crate::kernels::{ConvIo, ConvShape, Isa, Layout, PackedConv, Pool, PoolKind, WinoConv, lstm, norm, winograd};

fn isa() -> Isa {
    Isa::detected()
}

/// Which Winograd transform, if any, a forward convolution with
/// activation `act` takes in training where [`winograd::wins`]: F(2x2,
/// 3x3) by default where the activation is not ReLU
/// ([`winograd::ConvAlgo::in_training_forward`]).
fn winograd_forward(act: u8) -> Option<winograd::Tiling> {
    winograd::ConvAlgo::in_training_forward(kernel_act(act) != crate::kernels::Act::Relu)
}

const F32: usize = std::mem::size_of::<f32>();

/// A tensor's values, contiguous (copied only if it is a strided view).
fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(t.to_contiguous().as_slice::<f32>().expect("contiguous f32 tensor").to_vec()),
    }
}

fn tensor(v: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape.into()))
}

fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.shape();
    [s[0], s[1], s[2], s[3]]
}

/// The tile the training convolutions use: the most output blocks that
/// divide the layer's; with 1 or 2 of them the most pixels, with 3 or 5
/// (AVX2) the fewest, (3, 3) and (5, 2). (3, 4) needs all 16 of AVX2's
/// vector registers: with it Nvidia* trained at 0.88x the old tiles' rate,
/// with (3, 3) at 1.06-1.42x (docs/speed.md).
fn tile(cout: usize, lanes: usize) -> (usize, usize) {
    let nb = crate::kernels::conv::untimed_blocks(lanes, cout.div_ceil(lanes));
    let mut shapes = crate::kernels::conv::tile_shapes_for_lanes(lanes).iter().filter(|t| t.0 == nb);
    *if nb > 2 { shapes.next() } else { shapes.next_back() }.expect("tile")
}

/// An image's `[C][H][W]` in the kernels' input layout: all channels of a
/// pixel together (one block), with a zero halo for the padding.
fn input_layout(c: usize, h: usize, w: usize, halo: usize) -> Layout {
    Layout::blocked(c, c, h, w, halo)
}

impl DriveOps for Flex {
    fn drive_conv2d(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, stride: usize, pad: usize, act: u8) -> FlexTensor {
        let (out, dims, _) = conv_forward(&x, &weight, &bias, stride, pad, act, false);
        tensor(out, dims)
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        stride: usize,
        pad: usize,
        act: u8,
        epsilon: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor) {
        let (z, dims, parts) = conv_forward(&x, &weight, &bias, stride, pad, act, true);
        let [n, c, oh, ow] = dims;
        let hw = oh * ow;
        let (mean, var): (Vec<f32>, Vec<f32>) = (0..c)
            .map(|ch| norm::combine_stats(&(0..n).map(|i| parts[i * c + ch]).collect::<Vec<_>>(), hw))
            .unzip();
        let prof = Op::begin(false);
        let y = norm::normalize(&z, n, c, hw, &mean, &var, &values(&gamma), &values(&beta), epsilon);
        // The statistics came from the convolution's output while in cache: the normalisation reads z and writes y.
        end_whole(prof, || format!("batchnorm {c} at {oh}x{ow}"), Part::Norm, 2 * z.len() * F32);
        (tensor(y, dims), tensor(z, dims), tensor(mean, [c]), tensor(var, [c]))
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_bn_backward(
        x: FlexTensor,
        weight: FlexTensor,
        z: FlexTensor,
        gamma: FlexTensor,
        mean: FlexTensor,
        variance: FlexTensor,
        dy: FlexTensor,
        stride: usize,
        pad: usize,
        act: u8,
        epsilon: f64,
        need_dx: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor) {
        let [n, c, oh, ow] = dims4(&z);
        let (zs, ds) = (values(&z), values(&dy));
        let prof = Op::begin(true);
        let grad = norm::Grad::new(&zs, &ds, n, c, oh * ow, &values(&mean), &values(&variance), &values(&gamma), epsilon);
        // The sums read dy twice (the second time maybe from cache) and z once.
        end_whole(prof, || format!("batchnorm {c} at {oh}x{ow}"), Part::NormGrad, 3 * zs.len() * F32);
        let (dx, dw, db) = conv_backward(&x, &weight, &zs, &ds, stride, pad, act, need_dx, Some(&grad));
        (dx, dw, db, tensor(grad.dgamma(), [c]), tensor(grad.dbeta(), [c]))
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed(
        x: FlexTensor,
        in_gamma: FlexTensor,
        in_beta: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        n: usize,
        h: usize,
        w: usize,
        stride: usize,
        pad: usize,
        act: u8,
        in_norm: bool,
        stats: bool,
        in_eps: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let xv = values(&x);
        let (c, split) = packed_input(&xv, &in_gamma, &in_beta, n, h, w, in_norm, in_eps);
        let cout = dims4(&weight)[0];
        let (out, dims, parts) = conv_forward_on(&xv[..n * c * h * w], [n, c, h, w], split.as_ref(), &weight, &bias, stride, pad, act, stats, 2 * cout);
        if !stats {
            return (tensor(out, dims), tensor(Vec::new(), [0]), tensor(Vec::new(), [0]));
        }
        let hw = dims[2] * dims[3];
        let (mean, var): (Vec<f32>, Vec<f32>) = (0..cout).map(|ch| norm::combine_stats(&(0..n).map(|i| parts[i * cout + ch]).collect::<Vec<_>>(), hw)).unzip();
        (pack_bn(out, &mean, &var), tensor(mean, [cout]), tensor(var, [cout]))
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_conv_packed_backward(
        x: FlexTensor,
        in_gamma: FlexTensor,
        in_beta: FlexTensor,
        weight: FlexTensor,
        out: FlexTensor,
        dout: FlexTensor,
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
    ) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor) {
        let xv = values(&x);
        let (c, split) = packed_input(&xv, &in_gamma, &in_beta, n, h, w, in_norm, in_eps);
        let [cout, _, k, _] = dims4(&weight);
        let (oh, ow) = ConvShape { cin: c, cout, kh: k, kw: k, stride, pad }.out(h, w);
        let (ov, dv) = (values(&out), values(&dout));
        let (ys, gs, grad) = if stats {
            // A packed output's gradient: at the values, then at the means and the variances.
            let ((ys, mean, _), (gs, dmean, dvar)) = (unpack_bn(&ov, cout), unpack_bn(&dv, cout));
            (ys, gs, Some(norm::Grad::from_split(mean, dmean, dvar, n, oh * ow)))
        } else {
            (&ov[..], &dv[..], None)
        };
        let (dx, dw, db, sums) = conv_backward_on(&xv[..n * c * h * w], [n, c, h, w], split.as_ref(), &weight, ys, gs, stride, pad, act, need_dx || in_norm, grad.as_ref());
        let empty = || tensor(Vec::new(), [0]);
        match split {
            Some(sp) => {
                let [dmean, dvar, dgamma, dbeta] = sp.finish(&sums);
                (pack_bn(dx, &dmean, &dvar), dw, db, tensor(dgamma, [c]), tensor(dbeta, [c]))
            }
            None if need_dx => (tensor(dx, [n, c, h, w]), dw, db, empty(), empty()),
            None => (empty(), dw, db, empty(), empty()),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_bn_apply(packed: FlexTensor, gamma: FlexTensor, beta: FlexTensor, n: usize, h: usize, w: usize, eps: f64) -> FlexTensor {
        let (pv, g) = (values(&packed), values(&gamma));
        let (c, hw) = (g.len(), h * w);
        let (z, mean, var) = unpack_bn(&pv, c);
        let prof = Op::begin(false);
        let y = norm::normalize(z, n, c, hw, mean, var, &g, &values(&beta), eps);
        end_whole(prof, || format!("batchnorm {c} at {h}x{w}"), Part::Norm, 2 * z.len() * F32);
        tensor(y, [n, c, h, w])
    }

    #[allow(clippy::too_many_arguments)]
    fn drive_bn_apply_backward(packed: FlexTensor, gamma: FlexTensor, dy: FlexTensor, n: usize, h: usize, w: usize, eps: f64) -> (FlexTensor, FlexTensor, FlexTensor) {
        let (pv, g) = (values(&packed), values(&gamma));
        let (c, hw) = (g.len(), h * w);
        let (z, mean, var) = unpack_bn(&pv, c);
        let prof = Op::begin(true);
        let (dx, [dmean, dvar, dgamma, dbeta]) = norm::backward_split(z, &values(&dy), n, c, hw, mean, var, &g, eps);
        // dy and x read, dx written, image by image.
        end_whole(prof, || format!("batchnorm {c} at {h}x{w}"), Part::NormGrad, 3 * z.len() * F32);
        (pack_bn(dx, &dmean, &dvar), tensor(dgamma, [c]), tensor(dbeta, [c]))
    }

    fn drive_conv2d_backward(
        x: FlexTensor,
        weight: FlexTensor,
        y: FlexTensor,
        dy: FlexTensor,
        stride: usize,
        pad: usize,
        act: u8,
        need_dx: bool,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        conv_backward(&x, &weight, &values(&y), &values(&dy), stride, pad, act, need_dx, None)
    }

    fn drive_batch_norm(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, epsilon: f64) -> (FlexTensor, FlexTensor, FlexTensor) {
        let shape = x.shape();
        let (n, c) = (shape[0], shape[1]);
        let hw = shape.num_elements() / (n * c).max(1);
        let (xs, g, b) = (values(&x), values(&gamma), values(&beta));
        let prof = Op::begin(false);
        let (mean, var) = norm::batch_stats(&xs, n, c, hw);
        let y = norm::normalize(&xs, n, c, hw, &mean, &var, &g, &b, epsilon);
        // The statistics read x once, the normalisation reads it and writes y.
        end_whole(prof, || format!("batchnorm {c} at {}", planes(&shape)), Part::Norm, 3 * xs.len() * F32);
        (tensor(y, shape), tensor(mean, [c]), tensor(var, [c]))
    }

    fn drive_pool2d(x: FlexTensor, kind: u8, k: usize, stride: usize) -> FlexTensor {
        let [n, c, h, w] = dims4(&x);
        let p = pool_of(kind, k, stride);
        let (oh, ow) = p.out(h, w);
        let prof = Op::begin(false);
        let y = pool_planes(&p, &values(&x), n * c, h, w);
        end_whole(prof, || pool_label(&p, c, h, w), Part::Pool, (n * c * (h * w + oh * ow)) * F32);
        tensor(y, [n, c, oh, ow])
    }

    fn drive_pool2d_backward(x: FlexTensor, y: FlexTensor, dy: FlexTensor, kind: u8, k: usize, stride: usize) -> FlexTensor {
        let [n, c, h, w] = dims4(&x);
        let p = pool_of(kind, k, stride);
        let prof = Op::begin(true);
        let dx = pool_planes_backward(&p, &values(&x), &values(&y), &values(&dy), n * c, h, w);
        // dy read and dx written; max pooling reads x and y too, to find each window's maximum.
        let (xn, yn) = (x.shape().num_elements(), dy.shape().num_elements());
        let bytes = if p.kind == PoolKind::Max { 2 * (xn + yn) } else { xn + yn } * F32;
        end_whole(prof, || pool_label(&p, c, h, w), Part::PoolGrad, bytes);
        tensor(dx, [n, c, h, w])
    }

    fn drive_dropout(x: FlexTensor, keep: f64, seed: u64, group: usize) -> FlexTensor {
        let shape = x.shape();
        let prof = Op::begin(false);
        let y = crate::kernels::dropout::apply(&values(&x), keep, seed, group);
        end_whole(prof, || format!("dropout at {}", planes(&shape)), Part::Dropout, 2 * shape.num_elements() * F32);
        tensor(y, shape)
    }

    fn drive_dropout_backward(y: FlexTensor, dy: FlexTensor, keep: f64, seed: u64, group: usize) -> FlexTensor {
        let shape = dy.shape();
        let prof = Op::begin(true);
        let dx = crate::kernels::dropout::backward(&values(&y), &values(&dy), keep, seed, group);
        // y (the mask) and dy read, dx written; whole-channel dropout reads dy only.
        end_whole(prof, || format!("dropout at {}", planes(&shape)), Part::DropoutGrad, (if group > 1 { 2 } else { 3 }) * shape.num_elements() * F32);
        tensor(dx, shape)
    }

    fn drive_lstm(x: FlexTensor, h0: FlexTensor, c0: FlexTensor, w_ih: FlexTensor, w_hh: FlexTensor, b: FlexTensor) -> (FlexTensor, FlexTensor) {
        let (sx, sh) = (x.shape(), h0.shape());
        let (batch, t, din, hid) = (sx[0], sx[1], sx[2], sh[1]);
        let prof = Op::begin(false);
        let f = lstm::forward(&values(&x), &values(&h0), &values(&c0), &values(&w_ih), &values(&w_hh), &values(&b), batch, t, din, hid);
        if let Some(op) = prof {
            op.end(format!("lstm {din}->{hid}, {t} steps"), Part::Lstm, |_| ((batch * t * 4 * hid * (din + hid)) as u64, 0));
        }
        let mut out = Vec::with_capacity(batch * (t + 2) * hid);
        for bi in 0..batch {
            out.extend_from_slice(&f.y[bi * t * hid..(bi + 1) * t * hid]);
            out.extend_from_slice(&f.h[bi * hid..(bi + 1) * hid]);
            out.extend_from_slice(&f.c[bi * hid..(bi + 1) * hid]);
        }
        let cache_len = f.cache.len();
        (tensor(out, [batch, t + 2, hid]), tensor(f.cache, [cache_len]))
    }

    fn drive_lstm_backward(
        x: FlexTensor,
        h0: FlexTensor,
        c0: FlexTensor,
        w_ih: FlexTensor,
        w_hh: FlexTensor,
        out: FlexTensor,
        cache: FlexTensor,
        dout: FlexTensor,
    ) -> (FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor, FlexTensor) {
        let (sx, sh) = (x.shape(), h0.shape());
        let (batch, t, din, hid) = (sx[0], sx[1], sx[2], sh[1]);
        let (o, d) = (values(&out), values(&dout));
        // Unpack [B, T + 2, H]: the hidden states, then the final h and c.
        let unpack = |v: &[f32]| {
            let (mut y, mut hh, mut cc) = (Vec::with_capacity(batch * t * hid), Vec::new(), Vec::new());
            for r in v.chunks((t + 2) * hid) {
                y.extend_from_slice(&r[..t * hid]);
                hh.extend_from_slice(&r[t * hid..(t + 1) * hid]);
                cc.extend_from_slice(&r[(t + 1) * hid..]);
            }
            (y, hh, cc)
        };
        let prof = Op::begin(true);
        let ((y, hn, cn), (dy, dh, dc)) = (unpack(&o), unpack(&d));
        let f = lstm::Forward { y, h: hn, c: cn, cache: values(&cache).into_owned() };
        let (wi, wh) = (values(&w_ih), values(&w_hh));
        let g = lstm::backward(&values(&x), &values(&h0), &values(&c0), &wi, &wh, &f, &dy, &dh, &dc, batch, t, din, hid);
        if let Some(op) = prof {
            // The input and hidden gradients and the two weight gradients: twice the forward's.
            op.end(format!("lstm {din}->{hid}, {t} steps"), Part::LstmGrad, |_| ((2 * batch * t * 4 * hid * (din + hid)) as u64, 0));
        }
        (
            tensor(g.dx, [batch, t, din]),
            tensor(g.dh0, [batch, hid]),
            tensor(g.dc0, [batch, hid]),
            tensor(g.dw_ih, [din, 4 * hid]),
            tensor(g.dw_hh, [hid, 4 * hid]),
            tensor(g.db, [4 * hid]),
        )
    }

    fn drive_batch_norm_backward(
        x: FlexTensor,
        gamma: FlexTensor,
        mean: FlexTensor,
        variance: FlexTensor,
        dy: FlexTensor,
        epsilon: f64,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let shape = x.shape();
        let (n, c) = (shape[0], shape[1]);
        let hw = shape.num_elements() / (n * c).max(1);
        let (xs, g, m, v, d) = (values(&x), values(&gamma), values(&mean), values(&variance), values(&dy));
        let prof = Op::begin(true);
        let (dx, dg, db) = norm::backward(&xs, &d, n, c, hw, &m, &v, &g, epsilon);
        // The sums read dy twice and x once, dx reads both and writes: six passes as written (a channel's
        // planes, a few MB, may still be in the last-level cache for the second read of dy).
        end_whole(prof, || format!("batchnorm {c} at {}", planes(&shape)), Part::NormGrad, 6 * xs.len() * F32);
        (tensor(dx, shape), tensor(dg, [c]), tensor(db, [c]))
    }
}

/// The channels of a [`DriveOps::drive_conv_packed`] input of `n` images
/// of `h` x `w`, and, when `in_norm`, the BatchNorm its loads apply.
#[allow(clippy::too_many_arguments)]
fn packed_input(xv: &[f32], gamma: &FlexTensor, beta: &FlexTensor, n: usize, h: usize, w: usize, in_norm: bool, eps: f64) -> (usize, Option<norm::Split>) {
    if !in_norm {
        return (xv.len() / (n * h * w).max(1), None);
    }
    let g = values(gamma);
    let c = g.len();
    assert_eq!(xv.len(), (n * h * w + 2) * c, "a packed input: values, means, variances");
    let (_, mean, var) = unpack_bn(xv, c);
    (c, Some(norm::Split::new(mean, var, &g, &values(beta), eps)))
}

/// A packed tensor's values, means and variances ([`DriveOps::drive_conv_packed`]), `c` channels.
fn unpack_bn(v: &[f32], c: usize) -> (&[f32], &[f32], &[f32]) {
    let len = v.len() - 2 * c;
    (&v[..len], &v[len..len + c], &v[len + c..])
}

/// `values` with the per-channel `a` and `b` after them, as one packed tensor.
fn pack_bn(mut values: Vec<f32>, a: &[f32], b: &[f32]) -> FlexTensor {
    values.extend_from_slice(a);
    values.extend_from_slice(b);
    let len = values.len();
    tensor(values, [len])
}

/// `act(conv(x) + bias)` as NCHW values and their dimensions, with each
/// output plane's [`norm::plane_stats`] (`[N][C]`) when `stats`: taken
/// image by image right after the output is written, while it is still in
/// cache, which saves the BatchNorm that follows one read of it.
fn conv_forward(x: &FlexTensor, weight: &FlexTensor, bias: &FlexTensor, stride: usize, pad: usize, act: u8, stats: bool) -> (Vec<f32>, [usize; 4], Vec<(f64, f64)>) {
    conv_forward_on(&values(x), dims4(x), None, weight, bias, stride, pad, act, stats, 0)
}

/// [`conv_forward`] on an input of dimensions `[n, cin, h, w]` given as
/// values, normalised image by image as it is loaded where `input` says
/// (a BatchNorm whose output was never written, [`norm::Split`]), the
/// output vector with room for `spare` more floats after it.
#[allow(clippy::too_many_arguments)]
fn conv_forward_on(
    xs: &[f32],
    [n, cin, h, w]: [usize; 4],
    input: Option<&norm::Split>,
    weight: &FlexTensor,
    bias: &FlexTensor,
    stride: usize,
    pad: usize,
    act: u8,
    stats: bool,
    spare: usize,
) -> (Vec<f32>, [usize; 4], Vec<(f64, f64)>) {
    let [cout, _, kh, kw] = dims4(weight);
    let shape = ConvShape { cin, cout, kh, kw, stride, pad };
    let (oh, ow) = shape.out(h, w);
    let (ws, bs) = (values(weight), values(bias));
    let lanes = isa().lanes();
    let xl = input_layout(cin, h, w, pad);
    let conv = PackedConv::new(shape, &ws, Some(&bs), kernel_act(act), None, &xl, lanes, tile(cout, lanes));
    let yl = conv.out_layout(h, w, 0);
    let wino = winograd_forward(act).filter(|_| winograd::wins(&shape, oh, ow)).map(|t| {
        WinoConv::new(t, shape, &ws, Some(&bs), kernel_act(act), None, &xl, lanes, winograd::default_tile(lanes, conv.out_blocks), conv.out_blocks)
    });
    let img_y = cout * oh * ow;
    let prof = Op::begin(false);
    let p = prof.as_ref();
    // Written whole by `to_nchw_uninit`: not zeroed first.
    let mut out: Vec<f32> = Vec::with_capacity(n * img_y + spare);
    // One slot per image when no statistics are wanted (the zip needs a chunk each).
    let per_image = if stats { cout } else { 1 };
    let mut stats_out = vec![(0f64, 0f64); n * per_image];
    let img_x = cin * h * w;
    out.spare_capacity_mut()[..n * img_y].par_chunks_mut(img_y).zip(stats_out.par_chunks_mut(per_image)).enumerate().for_each_init(
        || (vec![0f32; xl.len()], vec![0f32; yl.len()]),
        |(xb, yb), (i, (o, st))| {
            let xi = &xs[i * img_x..(i + 1) * img_x];
            Op::time(p, Part::Layout, || match input {
                Some(sp) => xl.from_nchw_affine(xi, xb, &sp.s, &sp.t),
                None => xl.from_nchw(xi, xb),
            });
            let io = ConvIo::new(&shape, xb, &xl, yb, &yl, 0);
            // SAFETY: buffers of the layouts the conv was packed for; ISA detected.
            Op::time(p, Part::Forward, || unsafe {
                match &wino {
                    Some(w) => w.run(isa(), &io, 0..w.items(oh, ow)),
                    None => conv.run(isa(), &io, 0..conv.items(oh)),
                }
            });
            Op::time(p, Part::Layout, || yl.to_nchw_uninit(yb, o));
            if stats {
                // SAFETY: `to_nchw_uninit` wrote the chunk whole.
                let o = unsafe { &*(o as *const [std::mem::MaybeUninit<f32>] as *const [f32]) };
                Op::time(p, Part::Norm, || {
                    for (s, plane) in st.iter_mut().zip(o.chunks_exact(oh * ow)) {
                        *s = norm::plane_stats(plane);
                    }
                });
            }
        },
    );
    // SAFETY: `to_nchw_uninit` wrote every image's chunk whole.
    unsafe { out.set_len(n * img_y) };
    if let Some(op) = prof {
        let macs = (n * img_y * cin * kh * kw) as u64;
        // The conversions read the batch's input and write its output; the kernel works in per-image scratch.
        let bytes = ((n * cin * h * w + n * img_y) * F32) as u64;
        op.end(conv_label(&shape, h, w), Part::Forward, |part| match part {
            Part::Forward => (macs, 0),
            Part::Layout => (0, bytes),
            _ => (0, 0),
        });
    }
    (out, [n, cout, oh, ow], stats_out)
}

/// Gradients `(dx, dweight, dbias)` of [`conv_forward`] from its output
/// `y` and the gradient `dy` there, or, with `bn`, from the gradient
/// after the BatchNorm that took `y`: each image's BatchNorm input
/// gradient is then computed into the scratch the activation's derivative
/// works in, instead of a whole tensor written and read back.
#[allow(clippy::too_many_arguments)]
fn conv_backward(x: &FlexTensor, weight: &FlexTensor, ys: &[f32], gs: &[f32], stride: usize, pad: usize, act: u8, need_dx: bool, bn: Option<&norm::Grad>) -> (FlexTensor, FlexTensor, FlexTensor) {
    let dims = dims4(x);
    let (dx, dw, db, _) = conv_backward_on(&values(x), dims, None, weight, ys, gs, stride, pad, act, need_dx, bn);
    let [n, cin, h, w] = dims;
    (if need_dx { tensor(dx, [n, cin, h, w]) } else { tensor(dx, [0, cin, h, w]) }, dw, db)
}

/// [`conv_backward`] on an input given as values of dimensions `[n, cin,
/// h, w]`, normalised as it is loaded where `input` says (as
/// [`conv_forward_on`] took it): then `dx` is handed back split, as
/// [`norm::Split::row`] leaves it, with each image's sums. `dx` is empty
/// unless `need_dx`.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn conv_backward_on(
    xs: &[f32],
    [n, cin, h, w]: [usize; 4],
    input: Option<&norm::Split>,
    weight: &FlexTensor,
    ys: &[f32],
    gs: &[f32],
    stride: usize,
    pad: usize,
    act: u8,
    need_dx: bool,
    bn: Option<&norm::Grad>,
) -> (Vec<f32>, FlexTensor, FlexTensor, Vec<Vec<(f64, f64)>>) {
    let [cout, _, kh, kw] = dims4(weight);
    let shape = ConvShape { cin, cout, kh, kw, stride, pad };
    let (oh, ow) = shape.out(h, w);
    let ws = values(weight);
    let isa = isa();
    let lanes = isa.lanes();
    let zl = Layout::blocked(cout, lanes, oh, ow, InputGrad::halo_needed(&shape, h, w));
    let dxl = Layout::blocked(cin, lanes, h, w, 0);
    let ig = need_dx.then(|| InputGrad::new(&shape, &ws, &zl, lanes, h, w, winograd::ConvAlgo::in_training_input_grads()));
    let wg = ConvWeightGrad::new(isa, &shape, h, w, &zl, &input_layout(cin, h, w, pad), winograd::ConvAlgo::in_training_weight_grads());
    // Winograd's weight gradient reads the output gradient blocked, as the input gradient does.
    let need_z = need_dx || wg.reads_blocked();
    let xl = wg.input_layout();
    let (img_x, img_y) = (cin * h * w, cout * oh * ow);
    // Written whole by `to_nchw_uninit`: not zeroed first.
    let mut dx: Vec<f32> = Vec::with_capacity(if need_dx { n * img_x } else { 0 });
    let nw = cout * cin * kh * kw;
    let prof = Op::begin(true);
    let p = prof.as_ref();
    // Each image's sums for a BatchNorm before the input, in its own slot: added in image order after.
    let input_sums: Vec<std::sync::OnceLock<Vec<(f64, f64)>>> = (0..if input.is_some() && need_dx { n } else { 0 }).map(|_| std::sync::OnceLock::new()).collect();
    let per_image = |i: usize, (zb, xb, dxb, dzn, totals): &mut (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>), acc: &mut (Vec<f32>, Vec<f32>), dx_out: Option<&mut [std::mem::MaybeUninit<f32>]>| {
        // dz = dy * act'(y), then the weight gradient from it and, blocked, the input gradient.
        let (yi, gi) = (&ys[i * img_y..(i + 1) * img_y], &gs[i * img_y..(i + 1) * img_y]);
        match bn {
            None => Op::time(p, Part::ActGrad, || grad_through_act(act, yi, gi, dzn)),
            Some(g) => {
                let ohw = oh * ow;
                Op::time(p, Part::NormGrad, || {
                    for (ch, d) in dzn.chunks_exact_mut(ohw).enumerate() {
                        // SAFETY: f32 as MaybeUninit<f32>, only written with f32s.
                        let d = unsafe { &mut *(d as *mut [f32] as *mut [std::mem::MaybeUninit<f32>]) };
                        g.plane(ch, d, &gi[ch * ohw..(ch + 1) * ohw], &yi[ch * ohw..(ch + 1) * ohw]);
                    }
                });
                Op::time(p, Part::ActGrad, || grad_through_act_in_place(act, yi, dzn));
            }
        }
        let xi = &xs[i * img_x..(i + 1) * img_x];
        Op::time(p, Part::Layout, || match input {
            Some(sp) => xl.from_nchw_affine(xi, xb, &sp.s, &sp.t),
            None => xl.from_nchw(xi, xb),
        });
        if need_z {
            Op::time(p, Part::Layout, || zl.from_nchw(dzn, zb));
        }
        // SAFETY: buffers of the layouts the kernels were built for; ISA detected.
        Op::time(p, Part::WeightGrad, || unsafe { wg.add_image(xb, zb, dzn, &mut acc.1, totals) });
        if let (Some(ig), Some(o)) = (&ig, dx_out) {
            Op::time(p, Part::InputGrad, || unsafe { ig.run(isa, zb, &zl, dxb, &dxl) });
            match input {
                None => Op::time(p, Part::Layout, || dxl.to_nchw_uninit(dxb, o)),
                Some(sp) => {
                    // The BatchNorm's sums on each row as it leaves the blocks, in L1.
                    let mut acc = norm::RowSums::new(cin);
                    Op::time(p, Part::Layout, || dxl.to_nchw_rows(dxb, o, |c, y, row| sp.row(&mut acc, c, row, &xi[(c * h + y) * w..(c * h + y + 1) * w])));
                    input_sums[i].set(acc.finish()).expect("each image once");
                }
            }
        }
    };
    let scratch = || {
        let bufs = (vec![0f32; if need_z { zl.len() } else { 0 }], vec![0f32; xl.len()], vec![0f32; if need_dx { dxl.len() } else { 0 }], vec![0f32; img_y], vec![0f32; wg.scratch_len()]);
        (bufs, (vec![0f32; nw], vec![0f32; cout]))
    };
    let leaf = |images: std::ops::Range<usize>, mut out: Option<&mut [std::mem::MaybeUninit<f32>]>| {
        let (mut bufs, mut acc) = scratch();
        for i in images.clone() {
            let o = out.as_deref_mut().map(|o| &mut o[(i - images.start) * img_x..(i - images.start + 1) * img_x]);
            per_image(i, &mut bufs, &mut acc, o);
        }
        Op::time(p, Part::WeightGrad, || wg.finish(&mut bufs.4, &mut acc.0));
        acc
    };
    let out = need_dx.then(|| &mut dx.spare_capacity_mut()[..n * img_x]);
    let (dw, db) = image_tree(0..n, tree_depth(rayon::current_num_threads()), img_x, out, &leaf);
    if let Some(op) = prof {
        let macs = (n * img_y * cin * kh * kw) as u64;
        // From memory: y and dy into the derivative, x (and dx out) through the conversions.
        // With a BatchNorm after it, its input gradient reads them and the derivative works in cache.
        let act_bytes = (2 * n * img_y * F32) as u64;
        // A pending BatchNorm's sums on dx read x once more.
        let layout_bytes = ((1 + need_dx as usize + input.is_some() as usize) * n * img_x * F32) as u64;
        op.end(conv_label(&shape, h, w), Part::WeightGrad, |part| match part {
            Part::WeightGrad | Part::InputGrad => (macs, 0),
            Part::ActGrad if bn.is_none() => (0, act_bytes),
            Part::NormGrad => (0, act_bytes),
            Part::Layout => (0, layout_bytes),
            _ => (0, 0),
        });
    }
    if need_dx {
        // SAFETY: `to_nchw_uninit` wrote every image's chunk whole.
        unsafe { dx.set_len(n * img_x) };
    }
    let sums = input_sums.into_iter().map(|s| s.into_inner().expect("every image ran")).collect();
    (dx, tensor(dw, [cout, cin, kh, kw]), tensor(db, [cout]), sums)
}

/// A layer named by its geometry, the same in its forward and backward rows.
fn conv_label(s: &ConvShape, h: usize, w: usize) -> String {
    format!("conv {}->{} {}x{}/{} at {h}x{w}", s.cin, s.cout, s.kh, s.kw, s.stride)
}

fn pool_label(p: &Pool, c: usize, h: usize, w: usize) -> String {
    let kind = if p.kind == PoolKind::Max { "maxpool" } else { "avgpool" };
    format!("{kind} {}x{}/{} {c} at {h}x{w}", p.k, p.k, p.stride)
}

/// `[N, C, H, W]` -> "HxW"; other ranks: the dimensions after the batch.
fn planes(shape: &Shape) -> String {
    let d: Vec<String> = (2..shape.num_dims()).map(|i| shape[i].to_string()).collect();
    if d.is_empty() { (1..shape.num_dims()).map(|i| shape[i].to_string()).collect::<Vec<_>>().join("x") } else { d.join("x") }
}

/// Logs an operation timed as a whole, which moved `bytes` to or from memory.
fn end_whole(op: Option<Op>, label: impl FnOnce() -> String, part: Part, bytes: usize) {
    if let Some(op) = op {
        op.end(label(), part, |_| (0, bytes as u64));
    }
}

/// The gradient before the activation, into `out`, from its output `y`
/// and the gradient `dy` after it: ReLU passes it where y > 0, ELU scales
/// it by y + 1 where y <= 0, sigmoid by y (1 - y).
fn grad_through_act(act: u8, y: &[f32], dy: &[f32], out: &mut [f32]) {
    assert!(y.len() == dy.len() && out.len() == dy.len());
    // Selects over values loaded unconditionally, so the loops vectorise (a
    // load inside the branch kept ReLU's scalar and branchy: 14% of an FCN
    // training step).
    match act {
        1 => map2(y, dy, out, relu_grad),
        2 => map2(y, dy, out, elu_grad),
        3 => map2(y, dy, out, sigmoid_grad),
        _ => out.copy_from_slice(dy),
    }
}

// Each derivative written once, for both loops: the fused BatchNorm path
// gives the same bits as the two operations apart only while they agree.
#[inline(always)]
fn relu_grad(y: f32, d: f32) -> f32 {
    if y > 0.0 { d } else { 0.0 }
}

#[inline(always)]
fn elu_grad(y: f32, d: f32) -> f32 {
    d * if y > 0.0 { 1.0 } else { y + 1.0 }
}

#[inline(always)]
fn sigmoid_grad(y: f32, d: f32) -> f32 {
    d * y * (1.0 - y)
}

/// [`grad_through_act`] with the gradient in `d` replaced by its value
/// before the activation (the same arithmetic, so the same bits).
fn grad_through_act_in_place(act: u8, y: &[f32], d: &mut [f32]) {
    assert_eq!(y.len(), d.len());
    match act {
        1 => map_in_place(y, d, relu_grad),
        2 => map_in_place(y, d, elu_grad),
        3 => map_in_place(y, d, sigmoid_grad),
        _ => {}
    }
}

#[inline(always)]
fn map_in_place(y: &[f32], d: &mut [f32], f: impl Fn(f32, f32) -> f32) {
    for (o, &y) in d.iter_mut().zip(y) {
        *o = f(y, *o);
    }
}

#[inline(always)]
fn map2(y: &[f32], dy: &[f32], out: &mut [f32], f: impl Fn(f32, f32) -> f32) {
    for ((o, &y), &d) in out.iter_mut().zip(y).zip(dy) {
        *o = f(y, d);
    }
}

fn pool_of(kind: u8, k: usize, stride: usize) -> Pool {
    Pool { kind: if kind == 0 { PoolKind::Max } else { PoolKind::Avg }, k, stride }
}

/// Images split in halves `depth` times, the halves run in parallel and
/// their weight and bias gradients added left + right: the same sums in
/// the same order on every run, where a rayon fold's partition follows
/// work stealing (two runs of F-RFCN at two threads trained different
/// weights). One thread and two share a depth, so they train the same bits.
#[allow(clippy::type_complexity)]
fn image_tree<L>(images: std::ops::Range<usize>, depth: u32, img_x: usize, out: Option<&mut [std::mem::MaybeUninit<f32>]>, leaf: &L) -> (Vec<f32>, Vec<f32>)
where
    L: Fn(std::ops::Range<usize>, Option<&mut [std::mem::MaybeUninit<f32>]>) -> (Vec<f32>, Vec<f32>) + Sync,
{
    if depth == 0 || images.len() < 2 {
        return leaf(images, out);
    }
    // Split where rayon's splitter does (half the length, rounded down).
    let mid = images.start + images.len() / 2;
    let (lo, hi) = match out {
        Some(o) => {
            let (a, b) = o.split_at_mut((mid - images.start) * img_x);
            (Some(a), Some(b))
        }
        None => (None, None),
    };
    let (a, b) = rayon::join(|| image_tree(images.start..mid, depth - 1, img_x, lo, leaf), || image_tree(mid..images.end, depth - 1, img_x, hi, leaf));
    add_pair(a, b)
}

/// Halvings that give every one of `threads` threads a part, at least one.
fn tree_depth(threads: usize) -> u32 {
    threads.max(2).next_power_of_two().trailing_zeros()
}

fn add_pair(mut a: (Vec<f32>, Vec<f32>), b: (Vec<f32>, Vec<f32>)) -> (Vec<f32>, Vec<f32>) {
    for (x, y) in a.0.iter_mut().zip(&b.0) {
        *x += y;
    }
    for (x, y) in a.1.iter_mut().zip(&b.1) {
        *x += y;
    }
    a
}

