//! SqueezeNet's Fire module as the spec defines it: squeeze 1x1, then a 1x1
//! and a 3x3 expand side by side, ELU after each conv and one BatchNorm over
//! the concatenation (not one per branch, which would change the count).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use super::blocks::{Act, conv_act};
use super::trace::Trace;

#[derive(Module, Debug)]
pub struct Fire {
    pub squeeze: Conv2d,
    pub expand1: Conv2d,
    pub expand3: Conv2d,
    pub bn: BatchNorm,
}

impl Fire {
    /// `Fire(in, s, e1, e3)`.
    pub fn new(cin: usize, s: usize, e1: usize, e3: usize, device: &Device) -> Self {
        Self {
            squeeze: Conv2dConfig::new([cin, s], [1, 1]).init(device),
            expand1: Conv2dConfig::new([s, e1], [1, 1]).init(device),
            expand3: Conv2dConfig::new([s, e3], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device),
            bn: BatchNormConfig::new(e1 + e3).init(device),
        }
    }

    pub fn forward(&self, x: Tensor<4>, t: &mut Trace, name: &str) -> Tensor<4> {
        let [b, cin, h, w] = x.dims();
        let s = conv_act(&self.squeeze, Act::Elu, x);
        let [_, cs, _, _] = s.dims();
        let (e1, e3) = (self.expand1.weight.lazy_shape()[0], self.expand3.weight.lazy_shape()[0]);
        let y = match crate::fast::expand_cat_bn(s, &self.expand1, &self.expand3, Act::Elu.kernel(), &self.bn) {
            Ok(y) => y,
            Err(s) => {
                let a = conv_act(&self.expand1, Act::Elu, s.clone());
                let c = conv_act(&self.expand3, Act::Elu, s);
                crate::fast::batch_norm(&self.bn, Tensor::cat(vec![a, c], 1))
            }
        };
        t.record(name, &[e1 + e3, h, w], (b * h * w * (cin * cs + cs * e1 + cs * e3 * 9)) as u64);
        y
    }
}
