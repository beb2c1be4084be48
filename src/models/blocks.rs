//! Layer groups the four nets share: "conv -> activation -> BatchNorm" is the
//! unit every table in `shared/spec/models.md` is written in, so it is one type
//! here and the nets' `forward`s read like those tables.

use burn::module::{Flag, Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AvgPool2d, AvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::trace::Trace;
pub use crate::fast::Feature;

/// ELU written so that its gradient stays finite: burn's `nn::Elu` computes
/// `exp(x)` on the whole input and its backward pass turns NaN above ~88.
/// `exp(min(x, 0))` never overflows and the value is identical.
pub fn elu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    relu(x.clone()) + x.clamp_max(0.0).exp() - 1.0
}

/// The activation a layer group applies before its BatchNorm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Act {
    #[default]
    Relu,
    Elu,
    /// Output layers: no BatchNorm follows (see [`ConvAct::out`]).
    Sigmoid,
}

impl Act {
    pub fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Act::Relu => relu(x),
            Act::Elu => elu(x),
            Act::Sigmoid => sigmoid(x),
        }
    }

    /// The same activation as the kernels name it.
    pub fn kernel(self) -> crate::kernels::Act {
        match self {
            Act::Relu => crate::kernels::Act::Relu,
            Act::Elu => crate::kernels::Act::Elu,
            Act::Sigmoid => crate::kernels::Act::Sigmoid,
        }
    }
}

/// `act(conv(x))`: one fused operation on drive's kernels (flex), burn's
/// convolution and activation otherwise.
pub fn conv_act(conv: &Conv2d, act: Act, x: Tensor<4>) -> Tensor<4> {
    match crate::fast::conv2d_act(x, conv, act.kernel()) {
        Ok(y) => y,
        Err(x) => act.apply(conv.forward(x)),
    }
}

/// `conv(k, s, p) in->out, act[, BN]`.
#[derive(Module, Debug)]
pub struct ConvAct {
    pub conv: Conv2d,
    pub bn: Option<BatchNorm>,
    #[module(skip)]
    pub act: Act,
}

impl ConvAct {
    /// conv(k, s, p) followed by `act` and a BatchNorm.
    pub fn new(cin: usize, cout: usize, k: usize, s: usize, p: usize, act: Act, device: &Device) -> Self {
        Self::build(cin, cout, k, s, p, act, true, device)
    }

    /// The spec's default conv: 3x3, stride 1, padding 1, act, BN.
    pub fn same(cin: usize, cout: usize, act: Act, device: &Device) -> Self {
        Self::new(cin, cout, 3, 1, 1, act, device)
    }

    /// A conv and its activation with no BatchNorm (Nvidia* layer 2, output layers).
    pub fn without_bn(cin: usize, cout: usize, k: usize, s: usize, p: usize, act: Act, device: &Device) -> Self {
        Self::build(cin, cout, k, s, p, act, false, device)
    }

    #[allow(clippy::too_many_arguments)]
    fn build(cin: usize, cout: usize, k: usize, s: usize, p: usize, act: Act, bn: bool, device: &Device) -> Self {
        let conv = Conv2dConfig::new([cin, cout], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(device);
        let bn = bn.then(|| BatchNormConfig::new(cout).init(device));
        Self { conv, bn, act }
    }

    pub fn forward(&self, x: Tensor<4>, trace: &mut Trace, name: &str) -> Tensor<4> {
        let [_, cin, _, _] = x.dims();
        let fused = match &self.bn {
            Some(bn) => crate::fast::conv_act_bn(x, &self.conv, self.act.kernel(), bn),
            None => Err(x),
        };
        let y = match fused {
            Ok(y) => y,
            Err(x) => {
                let y = conv_act(&self.conv, self.act, x);
                match &self.bn {
                    Some(bn) => crate::fast::batch_norm(bn, y),
                    None => y,
                }
            }
        };
        self.record(trace, name, cin, y.dims());
        y
    }

    /// [`ConvAct::forward`] on a layer's output that may be a pending
    /// BatchNorm's, leaving this layer's BatchNorm pending in turn where
    /// drive's kernels train ([`crate::fast::conv_act_pending`]): a chain
    /// of these never writes its BatchNorms' outputs. The values are those
    /// of [`ConvAct::forward`] on [`Feature::into_tensor`].
    pub fn forward_feature(&self, x: Feature, trace: &mut Trace, name: &str) -> Feature {
        let [_, cin, _, _] = x.dims();
        match crate::fast::conv_act_pending(x, &self.conv, self.act.kernel(), self.bn.as_ref()) {
            Ok(y) => {
                self.record(trace, name, cin, y.dims());
                y
            }
            Err(x) => Feature::Plain(self.forward(x.into_tensor(), trace, name)),
        }
    }

    fn record(&self, trace: &mut Trace, name: &str, cin: usize, [b, cout, h, w]: [usize; 4]) {
        if trace.enabled() {
            let [k0, k1] = self.conv.kernel_size;
            trace.record(name, &[cout, h, w], (b * cout * h * w * cin * k0 * k1) as u64);
        }
    }
}

/// `Linear in->out, act[, BN1d]`, the fully connected counterpart of [`ConvAct`].
#[derive(Module, Debug)]
pub struct LinearAct {
    pub linear: Linear,
    pub bn: Option<BatchNorm>,
    #[module(skip)]
    pub act: Act,
}

impl LinearAct {
    pub fn new(din: usize, dout: usize, act: Act, bn: bool, device: &Device) -> Self {
        Self {
            linear: LinearConfig::new(din, dout).init(device),
            bn: bn.then(|| BatchNormConfig::new(dout).init(device)),
            act,
        }
    }

    pub fn forward(&self, x: Tensor<2>, trace: &mut Trace, name: &str) -> Tensor<2> {
        let [rows, din] = x.dims();
        let y = self.act.apply(self.linear.forward(x));
        let [_, dout] = y.dims();
        trace.record(name, &[dout], (rows * din * dout) as u64);
        match &self.bn {
            Some(bn) => crate::fast::batch_norm(bn, y),
            None => y,
        }
    }
}

/// 3x3 window, stride 2, ceil-mode output size: the spec's `pool`.
#[derive(Module, Debug)]
pub enum Pool {
    Max(MaxPool2d),
    Avg(AvgPool2d),
}

impl Pool {
    pub fn max() -> Self {
        Pool::Max(MaxPool2dConfig::new([3, 3]).with_strides([2, 2]).with_ceil_mode(true).init())
    }

    pub fn avg() -> Self {
        Pool::Avg(AvgPool2dConfig::new([3, 3]).with_strides([2, 2]).with_ceil_mode(true).init())
    }

    pub fn forward(&self, x: Tensor<4>, trace: &mut Trace, name: &str) -> Tensor<4> {
        use crate::kernels::PoolKind;
        let (kind, k, s, ceil, pad) = match self {
            Pool::Max(p) => (PoolKind::Max, p.kernel_size, p.stride, p.ceil_mode, &p.padding),
            Pool::Avg(p) => (PoolKind::Avg, p.kernel_size, p.stride, p.ceil_mode, &p.padding),
        };
        let plain = ceil && k[0] == k[1] && s[0] == s[1] && matches!(pad, PaddingConfig2d::Valid);
        let fast = if plain { crate::fast::pool2d(x, kind, k[0], s[0]) } else { Err(x) };
        let y = match (fast, self) {
            (Ok(y), _) => y,
            (Err(x), Pool::Max(p)) => p.forward(x),
            (Err(x), Pool::Avg(p)) => p.forward(x),
        };
        let [_, c, h, w] = y.dims();
        trace.record(name, &[c, h, w], 0);
        y
    }
}

/// burn's element-wise `Dropout` module on drive's masks (one pass and no
/// generator call per element on flex); active, like burn's, only on an
/// autodiff device in training mode.
pub fn dropout<const D: usize>(d: &Dropout, x: Tensor<D>) -> Tensor<D> {
    if !d.training.is_enabled() || !x.device().is_autodiff() || d.prob == 0.0 {
        return x;
    }
    crate::fast::dropout(x, d.prob, false)
}

/// Channel dropout (PyTorch's `Dropout2d`): burn has only element-wise
/// dropout. Whole feature maps are zeroed, which is what the authors used
/// after the pooling stages. Active only on an autodiff device in training
/// mode, like burn's own `Dropout`.
#[derive(Module, Debug)]
pub struct Dropout2d {
    pub prob: f64,
    pub training: Param<Flag>,
}

impl Dropout2d {
    pub fn new(prob: f64) -> Self {
        assert!((0.0..1.0).contains(&prob), "dropout probability must be in [0, 1)");
        Self { prob, training: Param::from_bool(true) }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        if !self.training.is_enabled() || !x.device().is_autodiff() || self.prob == 0.0 {
            return x;
        }
        crate::fast::dropout(x, self.prob, true)
    }
}
