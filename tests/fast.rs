//! drive's fast operations (src/fast, on src/kernels) against burn's stock
//! operations on the same inputs and weights: the fused convolution and
//! BatchNorm, values and gradients; each whole net's output and one
//! training step's gradients; and a 100-step training run.
//!
//! Rounding sets the tolerances, measured: burn's two stock backends
//! (flex and ndarray) give Nvidia*'s gradients 1.2e-2 apart at batch 4
//! (a BatchNorm1d over four samples amplifies rounding) and 2.8e-3 at
//! batch 8, where the fast path is 1.6e-5 from stock flex. And training
//! is chaotic: jittering the stock path's input by 1e-6 moves FCN's loss
//! after 100 steps by about 25%, so the long run is checked against the
//! spread of jittered stock runs, not against one of them.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use burn::module::{Module, ModuleVisitor, Param};
use burn::nn::conv::Conv2dConfig;
use burn::nn::{BatchNormConfig, LstmConfig, LstmState, PaddingConfig2d};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Gradients;
use burn::tensor::{Device, Distribution, Tensor};
use drive::fast;
use drive::kernels::ConvShape;
use drive::kernels::{winograd, winograd_wgrad};
use drive::models::{Act, ModelConfig, ModelKind, Net};
use drive::models::Trace;
use drive::models::blocks::{ConvAct, Dropout2d, Pool, conv_act};
use drive::models::fire::Fire;
use drive::runs::config::DataConfig;
use drive::runs::dataset::Dataset;
use drive::runs::loader::Loader;
use drive::topics::TopicMap;

/// The fast/stock switch and burn's random generator are process-wide:
/// each test holds this for its whole body, so no other test's random
/// draws land between its seeding and its use.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// `f` on the fast path, then on the stock path.
fn both<T>(mut f: impl FnMut() -> T) -> (T, T) {
    fast::set_enabled(true);
    let a = f();
    fast::set_enabled(false);
    let b = f();
    fast::set_enabled(true);
    (a, b)
}

fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// Largest difference relative to the largest reference value.
fn rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "sizes differ");
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

#[test]
fn fused_convolution_matches_burn_in_values_and_gradients() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    // (batch, cin, h, w, cout, k, stride, pad, act): odd sizes, stride 2, padding, batch 1 and 32.
    let cases = [
        (1, 36, 13, 21, 16, 3, 2, 0, Act::Relu),
        (32, 6, 9, 11, 12, 3, 1, 1, Act::Elu),
        (2, 24, 15, 19, 36, 5, 2, 0, Act::Relu),
        (3, 20, 5, 5, 12, 3, 2, 1, Act::Sigmoid),
        (4, 16, 6, 9, 4, 1, 1, 0, Act::Elu),
        (32, 16, 7, 10, 24, 3, 1, 1, Act::Elu),
        // Big enough for Winograd F(2x2, 3x3) forward, in the input gradient and the weight gradient.
        (8, 12, 19, 26, 16, 3, 1, 1, Act::Elu),
        (4, 16, 20, 23, 24, 3, 1, 1, Act::Relu),
        (4, 24, 11, 20, 32, 3, 1, 1, Act::Relu),
    ];
    for (i, (n, cin, h, w, cout, k, s, p, act)) in cases.into_iter().enumerate() {
        dev.seed(i as u64);
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(&dev);
        let x0 = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev);
        let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        let r = Tensor::<4>::random([n, cout, oh, ow], Distribution::Uniform(-1.0, 1.0), &dev);
        let run = || {
            let x = x0.clone().detach().require_grad();
            let y = conv_act(&conv, act, x.clone());
            let g = (y.clone() * r.clone()).sum().backward();
            let grad = |t: Tensor<4>| vals(t.grad(&g).unwrap());
            (vals(y), grad(x), vals(conv.weight.val().grad(&g).unwrap()), vals(conv.bias.as_ref().unwrap().val().grad(&g).unwrap()))
        };
        let (before, before_wgrad) = (winograd::f2_runs(), winograd_wgrad::images());
        let (f, st) = both(run);
        // F(2x2, 3x3) ran once per image in the forward pass where the
        // layer is 3x3 stride-1 pad-1, big enough, and not ReLU, and once per
        // image in the input gradient where its transpose is big enough.
        let shape = ConvShape { cin, cout, kh: k, kw: k, stride: s, pad: p };
        let forward = winograd::wins(&shape, oh, ow) && act != Act::Relu;
        let input_grad = s == 1 && p == 1 && winograd::wins(&ConvShape { cin: cout, cout: cin, ..shape }, h, w);
        assert_eq!(winograd::f2_runs() - before, n * (forward as usize + input_grad as usize), "case {i}: F(2x2, 3x3) runs");
        // And its weight gradient once per image wherever the layer itself is big enough.
        assert_eq!(winograd_wgrad::images() - before_wgrad, n * winograd::wins(&shape, oh, ow) as usize, "case {i}: F(2x2, 3x3) weight gradients");
        for (what, a, b) in [("output", &f.0, &st.0), ("dx", &f.1, &st.1), ("dweight", &f.2, &st.2), ("dbias", &f.3, &st.3)] {
            let e = rel(a, b);
            assert!(e < 1e-4, "case {i} ({n}x{cin}x{h}x{w} -> {cout}, k{k} s{s} p{p} {act:?}): {what} off by {e:e}");
        }
    }
}

/// Every tensor of `a` the same bits as `b`'s; `what` names them in order.
fn assert_same_bits(a: &[Vec<f32>], b: &[Vec<f32>], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: as many tensors");
    for (k, (a, b)) in a.iter().zip(b).enumerate() {
        let differ = a.iter().zip(b).filter(|(x, y)| x.to_bits() != y.to_bits()).count();
        assert!(a.len() == b.len() && differ == 0, "{what} #{k}: {differ} of {} values differ", a.len());
    }
}

/// The fused convolution + BatchNorm (`fast::conv_act_bn`) is the two
/// operations in one: it takes BatchNorm's statistics and input gradient
/// inside the convolution's image loop but does the same arithmetic, so
/// every value, gradient and running statistic is the same bits.
#[test]
fn convolution_and_batch_norm_fused_give_the_two_operations_bits() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    // (batch, cin, h, w, cout, k, stride, pad, act, whether x takes a gradient)
    let cases = [
        (3, 36, 13, 21, 16, 3, 2, 0, Act::Elu, false),
        (32, 6, 9, 11, 12, 3, 1, 1, Act::Elu, true),
        (2, 24, 15, 19, 36, 5, 2, 0, Act::Relu, true),
        (4, 16, 6, 9, 4, 1, 1, 0, Act::Elu, true),
    ];
    for (i, (n, cin, h, w, cout, k, s, p, act, need_dx)) in cases.into_iter().enumerate() {
        dev.seed(20 + i as u64);
        let x0 = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev);
        let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        let r = Tensor::<4>::random([n, cout, oh, ow], Distribution::Uniform(-1.0, 1.0), &dev);
        let run = |fused: bool| {
            fast::set_fused(fused);
            dev.seed(30 + i as u64);
            let layer = ConvAct::new(cin, cout, k, s, p, act, &dev);
            let x = if need_dx { x0.clone().detach().require_grad() } else { x0.clone().detach() };
            let y = layer.forward(x.clone(), &mut Trace::off(), "c");
            let g = (y.clone() * r.clone()).sum().backward();
            let bn = layer.bn.as_ref().unwrap();
            let mut out = vec![vals(y)];
            if need_dx {
                out.push(vals(x.grad(&g).unwrap()));
            }
            out.push(vals(layer.conv.weight.val().grad(&g).unwrap()));
            out.push(vals(layer.conv.bias.as_ref().unwrap().val().grad(&g).unwrap()));
            out.push(vals(bn.gamma.val().grad(&g).unwrap()));
            out.push(vals(bn.beta.val().grad(&g).unwrap()));
            let bn = bn.clone().valid();
            out.push(vals(bn.running_mean.value()));
            out.push(vals(bn.running_var.value()));
            out
        };
        // The profiler's log shows which operations ran: BatchNorm's input
        // gradient inside a convolution's call only when fused.
        let fused_ran = |on: bool| {
            fast::profile::start();
            let out = run(on);
            let log = fast::profile::stop();
            let inside = log.iter().any(|e| e.layer.starts_with("conv") && e.part == fast::profile::Part::NormGrad);
            assert_eq!(inside, on, "case {i}: fused {on}, but the log says otherwise");
            out
        };
        let (fused, apart) = (fused_ran(true), fused_ran(false));
        fast::set_fused(true);
        assert_same_bits(&fused, &apart, &format!("case {i}: tensor (output, [dx,] dw, db, dgamma, dbeta, running mean, var)"));
    }
}

/// Fire's BatchNorm over its two expand branches, fused branch by branch
/// with the halves of its parameters: the same bits as the concatenation
/// and one BatchNorm.
#[test]
fn fires_expand_branches_fused_give_one_batch_norms_bits() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    dev.seed(50);
    let x0 = Tensor::<4>::random([6, 16, 11, 20], Distribution::Uniform(-1.0, 1.0), &dev);
    let r = Tensor::<4>::random([6, 24, 11, 20], Distribution::Uniform(-1.0, 1.0), &dev);
    let run = |on: bool| {
        fast::set_fused(on);
        dev.seed(51);
        let fire = Fire::new(16, 8, 12, 12, &dev);
        let x = x0.clone().detach().require_grad();
        fast::profile::start();
        let y = fire.forward(x.clone(), &mut Trace::off(), "fire");
        let g = (y.clone() * r.clone()).sum().backward();
        let log = fast::profile::stop();
        let inside = log.iter().any(|e| e.layer.starts_with("conv") && e.part == fast::profile::Part::NormGrad);
        assert_eq!(inside, on, "fused {on}, but the log says otherwise");
        let mut out = vec![vals(y), vals(x.grad(&g).unwrap())];
        for conv in [&fire.squeeze, &fire.expand1, &fire.expand3] {
            out.push(vals(conv.weight.val().grad(&g).unwrap()));
            out.push(vals(conv.bias.as_ref().unwrap().val().grad(&g).unwrap()));
        }
        out.push(vals(fire.bn.gamma.val().grad(&g).unwrap()));
        out.push(vals(fire.bn.beta.val().grad(&g).unwrap()));
        let bn = fire.bn.clone().valid();
        out.push(vals(bn.running_mean.value()));
        out.push(vals(bn.running_var.value()));
        out
    };
    let (fused, apart) = (run(true), run(false));
    fast::set_fused(true);
    assert_same_bits(&fused, &apart, "tensor (output, dx, the three convolutions' dw and db, dgamma, dbeta, running mean, var)");
}

/// A chain of convolutions whose BatchNorms stay pending (each applied
/// as the next convolution loads it, `fast::conv_act_pending`) gives the
/// values, gradients and running statistics of the same layers one by one
/// (`ConvAct::forward`), to rounding: F-RFCN's and SqueezeFCN's first
/// three layers at a small size, a stride-2 layer last as theirs is,
/// ReLU and ELU, and one chain whose first layer has no BatchNorm.
#[test]
fn batch_norms_left_pending_between_convolutions_give_the_layers_values_and_gradients() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    // (batch, channels in, h, w, [(cout, k, stride, pad, act, bn)])
    type Layer = (usize, usize, usize, usize, Act, bool);
    let cases: [(usize, usize, usize, usize, [Layer; 3]); 3] = [
        (6, 6, 19, 33, [(12, 3, 1, 1, Act::Elu, true), (16, 3, 1, 1, Act::Elu, true), (16, 3, 2, 0, Act::Elu, true)]),
        (4, 5, 17, 16, [(8, 3, 1, 1, Act::Relu, true), (9, 1, 1, 0, Act::Relu, true), (7, 3, 2, 1, Act::Relu, true)]),
        (3, 4, 12, 14, [(8, 3, 1, 1, Act::Elu, false), (8, 3, 1, 1, Act::Elu, true), (6, 3, 1, 1, Act::Elu, true)]),
    ];
    for (i, (n, cin, h, w, layers)) in cases.into_iter().enumerate() {
        dev.seed(70 + i as u64);
        let x0 = Tensor::<4>::random([n, cin, h, w], Distribution::Uniform(-1.0, 1.0), &dev);
        let run = |pending: bool| {
            dev.seed(80 + i as u64);
            let mut c = cin;
            let net: Vec<ConvAct> = layers
                .iter()
                .map(|&(cout, k, s, p, act, bn)| {
                    let l = if bn { ConvAct::new(c, cout, k, s, p, act, &dev) } else { ConvAct::without_bn(c, cout, k, s, p, act, &dev) };
                    c = cout;
                    l
                })
                .collect();
            let x = x0.clone().detach().require_grad();
            fast::profile::start();
            let y = if pending {
                let mut f = fast::Feature::Plain(x.clone());
                for l in &net {
                    f = l.forward_feature(f, &mut Trace::off(), "c");
                }
                f.into_tensor()
            } else {
                net.iter().fold(x.clone(), |t, l| l.forward(t, &mut Trace::off(), "c"))
            };
            dev.seed(90 + i as u64);
            let r = Tensor::<4>::random(y.dims(), Distribution::Uniform(-1.0, 1.0), &dev);
            let g = (y.clone() * r).sum().backward();
            let log = fast::profile::stop();
            let mut out = vec![vals(y), vals(x.grad(&g).unwrap())];
            for l in &net {
                out.push(vals(l.conv.weight.val().grad(&g).unwrap()));
                out.push(vals(l.conv.bias.as_ref().unwrap().val().grad(&g).unwrap()));
                if let Some(bn) = &l.bn {
                    out.push(vals(bn.gamma.val().grad(&g).unwrap()));
                    out.push(vals(bn.beta.val().grad(&g).unwrap()));
                    let bn = bn.clone().valid();
                    out.push(vals(bn.running_mean.value()));
                    out.push(vals(bn.running_var.value()));
                }
            }
            // BatchNorm operations of their own: one per BatchNorm apart, only the last one's normalisation pending.
            let norms = log.iter().filter(|e| e.layer.starts_with("batchnorm") && e.part == fast::profile::Part::Norm).count();
            (out, norms)
        };
        let ((pending, norms_pending), (apart, norms_apart)) = (run(true), run(false));
        let bns = layers.iter().filter(|l| l.5).count();
        assert_eq!((norms_pending, norms_apart), (1, bns), "case {i}: BatchNorm passes, pending and apart");
        assert_eq!(pending.len(), apart.len());
        for (k, (a, b)) in pending.iter().zip(&apart).enumerate() {
            let e = rel(a, b);
            assert!(e < 1e-4, "case {i}: tensor {k} (output, dx, then per layer dw, db[, dgamma, dbeta, running mean, var]) off by {e:e}");
        }
    }
}

#[test]
fn batch_norm_matches_burn_in_values_gradients_and_running_statistics() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    for (i, shape) in [[1usize, 5, 7, 9], [32, 12, 3, 5], [6, 24, 1, 1]].into_iter().enumerate() {
        dev.seed(10 + i as u64);
        let c = shape[1];
        let x0 = Tensor::<4>::random(shape, Distribution::Uniform(-2.0, 3.0), &dev);
        let r = Tensor::<4>::random(shape, Distribution::Uniform(-1.0, 1.0), &dev);
        let run = || {
            let bn = BatchNormConfig::new(c).init(&dev);
            let bn = bn.clone();
            let x = x0.clone().detach().require_grad();
            let y = fast::batch_norm(&bn, x.clone());
            let g = (y.clone() * r.clone()).sum().backward();
            let bn = bn.valid();
            (vals(y), vals(x.grad(&g).unwrap()), vals(bn.running_mean.value()), vals(bn.running_var.value()))
        };
        let (f, st) = both(run);
        for (what, a, b) in [("output", &f.0, &st.0), ("dx", &f.1, &st.1), ("running mean", &f.2, &st.2), ("running var", &f.3, &st.3)] {
            let e = rel(a, b);
            assert!(e < 1e-4, "shape {shape:?}: {what} off by {e:e}");
        }
    }
}

#[test]
fn ceil_mode_pools_and_dropout_match_burn() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    // Odd sizes put the ceil-mode windows over the edge; batch 1 and 32.
    for (i, shape) in [[1usize, 3, 23, 41], [32, 5, 46, 83], [2, 4, 11, 20]].into_iter().enumerate() {
        for pool in [Pool::max(), Pool::avg()] {
            dev.seed(20 + i as u64);
            let x0 = Tensor::<4>::random(shape, Distribution::Uniform(-1.0, 1.0), &dev);
            let run = || {
                let x = x0.clone().detach().require_grad();
                let y = pool.forward(x.clone(), &mut Trace::off(), "pool");
                let r = Tensor::<4>::ones(y.dims(), &dev).mul_scalar(0.5) + y.clone();
                let g = (y.clone() * r).sum().backward();
                (vals(y), vals(x.grad(&g).unwrap()))
            };
            let (f, st) = both(run);
            assert!(rel(&f.0, &st.0) < 1e-6, "{shape:?} {pool:?}: output off by {:e}", rel(&f.0, &st.0));
            assert!(rel(&f.1, &st.1) < 1e-5, "{shape:?} {pool:?}: dx off by {:e}", rel(&f.1, &st.1));
        }
    }
    // Dropout: the same units dropped on both paths for a seeded generator,
    // its gradient the same mask, and about the right share kept.
    let d = Dropout2d::new(0.5);
    let x0 = Tensor::<4>::random([8, 16, 5, 7], Distribution::Uniform(0.5, 1.0), &dev);
    let run = || {
        dev.seed(99);
        let x = x0.clone().detach().require_grad();
        let y = d.forward(x.clone());
        let g = y.clone().sum().backward();
        (vals(y), vals(x.grad(&g).unwrap()))
    };
    let (f, st) = both(run);
    assert_eq!(rel(&f.0, &st.0), 0.0);
    assert_eq!(rel(&f.1, &st.1), 0.0);
    let kept = f.1.chunks(35).filter(|c| c.iter().all(|v| *v == 2.0)).count();
    assert!(f.1.chunks(35).all(|c| c.iter().all(|v| *v == c[0])), "whole channels");
    assert!((40..=88).contains(&kept), "{kept} of 128 channels kept");
}

#[test]
fn lstm_matches_burn_in_values_and_gradients() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    for (i, (b, t, din, h, with_state)) in [(3usize, 6usize, 32usize, 64usize, false), (32, 12, 1, 64, true), (1, 5, 7, 9, true)].into_iter().enumerate() {
        dev.seed(30 + i as u64);
        let l = LstmConfig::new(din, h, true).init(&dev);
        let x0 = Tensor::<3>::random([b, t, din], Distribution::Uniform(-1.0, 1.0), &dev);
        let s0 = (
            Tensor::<2>::random([b, h], Distribution::Uniform(-1.0, 1.0), &dev),
            Tensor::<2>::random([b, h], Distribution::Uniform(-1.0, 1.0), &dev),
        );
        let r = Tensor::<3>::random([b, t, h], Distribution::Uniform(-1.0, 1.0), &dev);
        let run = || {
            let x = x0.clone().detach().require_grad();
            let (c, hh) = (s0.0.clone().detach().require_grad(), s0.1.clone().detach().require_grad());
            let state = with_state.then(|| LstmState::new(c.clone(), hh.clone()));
            let (y, st) = match fast::lstm(&l, x.clone(), state) {
                Ok(v) => v,
                Err((x, s)) => l.forward(x, s),
            };
            let loss = (y.clone() * r.clone()).sum() + st.hidden.clone().sum() * 0.5 + st.cell.clone().sum() * 0.25;
            let g = loss.backward();
            let mut v = GradsOf { grads: &g, out: Vec::new(), path: Vec::new() };
            l.visit(&mut v);
            let mut all = vec![vals(y), vals(st.cell), vals(x.grad(&g).unwrap())];
            if with_state {
                all.push(vals(c.grad(&g).unwrap()));
                all.push(vals(hh.grad(&g).unwrap()));
            }
            all.extend(v.out.into_iter().map(|p| p.1));
            all
        };
        let (f, st) = both(run);
        assert_eq!(f.len(), st.len());
        for (k, (a, bb)) in f.iter().zip(&st).enumerate() {
            let e = rel(a, bb);
            assert!(e < 1e-4, "case {i}: tensor {k} (outputs, input and state gradients, then weights) off by {e:e}");
        }
    }
}

/// Every parameter's gradient, flattened, in module order.
struct GradsOf<'a> {
    grads: &'a Gradients,
    out: Vec<(String, Vec<f32>)>,
    path: Vec<String>,
}

impl ModuleVisitor for GradsOf<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = param.val().grad(self.grads) {
            self.out.push((self.path.join("."), vals(g)));
        }
    }
}

#[test]
fn every_net_gives_burns_outputs_and_training_gradients() {
    let _serial = serial();
    let dev = Device::flex().autodiff();
    for kind in ModelKind::ALL {
        let batch = if kind == ModelKind::Frfcn { 2 } else { 8 };
        dev.seed(41);
        let x = Tensor::<4>::random([batch, 36, 94, 168], Distribution::Uniform(-0.5, 0.5), &dev);
        let y = Tensor::<3>::random([batch, 12, 2], Distribution::Uniform(0.0, 1.0), &dev);
        let step = || {
            // The same weights and dropout masks on both paths (a fresh net,
            // whose BatchNorm statistics this step then updates once).
            dev.seed(42);
            let net = ModelConfig::new(kind).init(&dev);
            dev.seed(7);
            let loss = (net.forward(x.clone()) - y.clone()).powi_scalar(2).mean();
            let g = loss.backward();
            let mut v = GradsOf { grads: &g, out: Vec::new(), path: Vec::new() };
            net.visit(&mut v);
            let infer = vals(net.valid().forward(x.clone().inner()));
            (v.out, infer)
        };
        let ((gf, of), (gs, os)) = both(step);
        assert!(rel(&of, &os) < 1e-4, "{kind}: inference outputs off by {:e}", rel(&of, &os));
        assert_eq!(gf.len(), gs.len(), "{kind}: the same parameters get gradients");
        for ((name, a), (_, b)) in gf.iter().zip(&gs) {
            let e = rel(a, b);
            assert!(e < 1e-3, "{kind}: gradient of {name} off by {e:e}");
        }
    }
}

#[test]
fn a_hundred_training_steps_end_where_the_stock_path_ends() {
    let _serial = serial();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let files = vec![root.join("data-fixtures/run-000-day-ccw.mcap"), root.join("data-fixtures/run-001-night-cw.mcap")];
    let ds = Arc::new(Dataset::open(&files, &TopicMap::default(), &DataConfig::default()).unwrap());
    let samples = ds.samples_of(&[0, 1]);
    let loader = Loader::new(ds);
    let dev = Device::flex().autodiff();
    let (steps, batch) = (100, 8);
    let batches: Vec<_> = (0..steps)
        .map(|s| {
            let picked: Vec<_> = (0..batch).map(|j| samples[(s * 37 + j * 101) % samples.len()]).collect();
            loader.batch(&picked)
        })
        .collect();
    // Where training ends: the final net's loss on 64 fixed windows, in
    // inference mode (a single batch's training loss is too noisy to compare).
    let eval: Vec<_> = (0..64).map(|j| samples[(j * 53 + 11) % samples.len()]).collect();
    let eval = loader.batch(&eval);
    let infer = Device::flex();
    let ex = Tensor::<4>::from_data(burn::tensor::TensorData::new(eval.x.clone(), [eval.len(), 36, 94, 168]), &infer);
    let ey = Tensor::<3>::from_data(burn::tensor::TensorData::new(eval.y.clone(), [eval.len(), 12, 2]), &infer);
    let train = |jitter: f32| {
        dev.seed(3);
        let mut net: Net = ModelConfig::new(ModelKind::Fcn).init(&dev);
        let mut opt = AdamConfig::new().with_epsilon(1e-8).init();
        let mut losses = Vec::new();
        for (s, b) in batches.iter().enumerate() {
            dev.seed(1000 + s as u64);
            let n = b.len();
            let xs: Vec<f32> = b.x.iter().map(|v| v + jitter).collect();
            let x = Tensor::<4>::from_data(burn::tensor::TensorData::new(xs, [n, 36, 94, 168]), &dev);
            let y = Tensor::<3>::from_data(burn::tensor::TensorData::new(b.y.clone(), [n, 12, 2]), &dev);
            let loss = (net.forward(x) - y).powi_scalar(2).mean();
            losses.push(loss.clone().into_scalar::<f32>());
            let g = GradientsParams::from_grads(loss.backward(), &net);
            net = opt.step(1e-3, net, g);
        }
        let end = (net.valid().forward(ex.clone()) - ey.clone()).powi_scalar(2).mean().into_scalar::<f32>();
        (losses, end)
    };
    let (fast_run, stock_run) = both(|| train(0.0));
    let jitters = [1e-6f32, -1e-6];
    fast::set_enabled(false);
    let stock_jittered: Vec<f32> = jitters.iter().map(|&j| train(j).1).collect();
    fast::set_enabled(true);
    let fast_jittered: Vec<f32> = jitters.iter().map(|&j| train(j).1).collect();
    let (f, s) = (&fast_run.0, &stock_run.0);
    assert!((f[0] - s[0]).abs() < 1e-5 * s[0], "the first step sees the same loss: {} vs {}", f[0], s[0]);
    // One Adam step later, still the same; from the third step on, a 1e-6
    // jitter of the input alone moves the stock path's batch losses by 1-8%.
    assert!((f[1] - s[1]).abs() < 1e-3 * s[1], "after one step: fast {} vs stock {}", f[1], s[1]);
    // Where 100 steps end is chaotic: five jitters of each path ended at
    // 0.0048-0.0053 (stock) and 0.0032-0.0054 (fast), so the fast path's
    // median of three is held to the stock runs' range, 20% each way.
    let stock_ends: Vec<f32> = stock_jittered.iter().copied().chain([stock_run.1]).collect();
    let mut fast_ends: Vec<f32> = fast_jittered.iter().copied().chain([fast_run.1]).collect();
    fast_ends.sort_by(f32::total_cmp);
    let (lo, hi) = stock_ends.iter().fold((f32::MAX, 0f32), |(a, b), &v| (a.min(v), b.max(v)));
    let end = fast_ends[1];
    assert!(fast_ends.iter().all(|e| e.is_finite()) && end < 0.5 * f[0], "the fast path learns: first batch {} -> {fast_ends:?} on 64 held windows", f[0]);
    assert!((0.8 * lo..=1.2 * hi).contains(&end), "after {steps} steps the fast path's median end {end} ({fast_ends:?}) is outside the stock runs' {stock_ends:?} (+-20%)");
}
