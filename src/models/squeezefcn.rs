//! SqueezeFCN (99,912 trainable parameters): FCN's idea with Fire modules in
//! the body. Its head and body are shared with F-RFCN's per-frame CNN, which
//! runs the same stack on one stereo frame (6 channels) instead of 36.

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::blocks::{Act, ConvAct, Dropout2d, Feature, Pool};
use super::fire::Fire;
use super::trace::Trace;

/// `conv in->12, conv 12->16, conv(3,2,0) 16->16, pool`, all ELU + BN.
#[derive(Module, Debug)]
pub struct SqueezeHead {
    pub h1: ConvAct,
    pub h2: ConvAct,
    pub h3: ConvAct,
    pub pool: Pool,
}

impl SqueezeHead {
    pub fn new(cin: usize, device: &Device) -> Self {
        Self {
            h1: ConvAct::same(cin, 12, Act::Elu, device),
            h2: ConvAct::same(12, 16, Act::Elu, device),
            h3: ConvAct::new(16, 16, 3, 2, 0, Act::Elu, device),
            pool: Pool::avg(),
        }
    }

    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<4> {
        // The BatchNorms between the three stay pending: each is applied as the next convolution loads it.
        let x = self.h1.forward_feature(Feature::Plain(x), t, "head1"); // 12 x 94 x 168
        let x = self.h2.forward_feature(x, t, "head2"); // 16 x 94 x 168
        let x = self.h3.forward_feature(x, t, "head3"); // 16 x 46 x 83
        self.pool.forward(x.into_tensor(), t, "head_pool") // 16 x 23 x 41
    }
}

/// Bodies 1-3 of the SqueezeFCN table: eight Fire modules, two pools.
#[derive(Module, Debug)]
pub struct FireBody {
    pub f1: Fire,
    pub f2: Fire,
    pub f3: Fire,
    pub pool1: Pool,
    pub f4: Fire,
    pub f5: Fire,
    pub drop: Dropout2d,
    pub f6: Fire,
    pub f7: Fire,
    pub pool2: Pool,
    pub f8: Fire,
}

impl FireBody {
    pub fn new(device: &Device) -> Self {
        Self {
            f1: Fire::new(16, 4, 8, 8, device),
            f2: Fire::new(16, 12, 12, 12, device),
            f3: Fire::new(24, 16, 16, 16, device),
            pool1: Pool::avg(),
            f4: Fire::new(32, 16, 16, 16, device),
            f5: Fire::new(32, 24, 24, 24, device),
            drop: Dropout2d::new(0.5),
            f6: Fire::new(48, 24, 24, 24, device),
            f7: Fire::new(48, 32, 32, 32, device),
            pool2: Pool::avg(),
            f8: Fire::new(64, 32, 32, 32, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<4> {
        // body 1
        let x = self.f1.forward(x, t, "fire1"); // 16 x 23 x 41
        let x = self.f2.forward(x, t, "fire2"); // 24 x 23 x 41
        let x = self.f3.forward(x, t, "fire3"); // 32 x 23 x 41
        let x = self.pool1.forward(x, t, "body1_pool"); // 32 x 11 x 20
        // body 2
        let x = self.f4.forward(x, t, "fire4"); // 32 x 11 x 20
        let x = self.f5.forward(x, t, "fire5"); // 48 x 11 x 20
        let x = self.drop.forward(x);
        let x = self.f6.forward(x, t, "fire6"); // 48 x 11 x 20
        let x = self.f7.forward(x, t, "fire7"); // 64 x 11 x 20
        let x = self.pool2.forward(x, t, "body2_pool"); // 64 x 5 x 10
        // body 3
        self.f8.forward(x, t, "fire8") // 64 x 5 x 10
    }
}

#[derive(Module, Debug)]
pub struct SqueezeFcn {
    pub head: SqueezeHead,
    pub body: FireBody,
    pub t1: ConvAct,
    pub t2: ConvAct,
    pub t3: ConvAct,
}

impl SqueezeFcn {
    pub fn new(device: &Device) -> Self {
        Self {
            head: SqueezeHead::new(crate::facts::CHANNELS, device),
            body: FireBody::new(device),
            t1: ConvAct::new(64, 48, 3, 2, 1, Act::Elu, device),
            t2: ConvAct::new(48, 32, 3, 2, 1, Act::Elu, device),
            t3: ConvAct::without_bn(32, 12, 3, 2, 1, Act::Sigmoid, device),
        }
    }

    /// `[B, 36, 94, 168]` -> `[B, 12, 2]`.
    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<3> {
        let x = self.body.forward(self.head.forward(x, t), t); // 64 x 5 x 10
        let x = self.t1.forward(x, t, "tail1"); // 48 x 3 x 5
        let x = self.t2.forward(x, t, "tail2"); // 32 x 2 x 3
        let x = self.t3.forward(x, t, "tail3"); // 12 x 1 x 2
        let [b, steps, _, _] = x.dims();
        x.reshape([b, steps, 2])
    }
}
