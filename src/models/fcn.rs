//! FCN (91,044 trainable parameters): a plain fully convolutional net whose
//! last conv emits one channel per future time step and two columns
//! (steering, motor), so no fully connected layer is needed.

use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig};
use burn::tensor::{Device, Tensor};

use super::blocks::{Act, ConvAct, Dropout2d, Pool, dropout};
use super::trace::Trace;

#[derive(Module, Debug)]
pub struct Fcn {
    pub c1: ConvAct,
    pub drop1: Dropout,
    pub c2: ConvAct,
    pub c3: ConvAct,
    pub pool3: Pool,
    pub c4: ConvAct,
    pub c5: ConvAct,
    pub pool5: Pool,
    pub drop5: Dropout2d,
    pub c6: ConvAct,
    pub c7: ConvAct,
    pub pool7: Pool,
    pub c8: ConvAct,
    pub drop8: Dropout2d,
    pub c9: ConvAct,
    pub c10: ConvAct,
    pub c11: ConvAct,
}

impl Fcn {
    /// `act` is ReLU with max pooling as in the paper, or ELU with average
    /// pooling as in the authors' later code; the parameter count is the same.
    pub fn new(act: Act, device: &Device) -> Self {
        let pool = || if act == Act::Elu { Pool::avg() } else { Pool::max() };
        Self {
            c1: ConvAct::new(crate::facts::CHANNELS, 16, 3, 2, 0, act, device),
            drop1: DropoutConfig::new(0.1).init(),
            c2: ConvAct::same(16, 16, act, device),
            c3: ConvAct::same(16, 24, act, device),
            pool3: pool(),
            c4: ConvAct::same(24, 24, act, device),
            c5: ConvAct::same(24, 32, act, device),
            pool5: pool(),
            drop5: Dropout2d::new(0.5),
            c6: ConvAct::same(32, 32, act, device),
            c7: ConvAct::same(32, 48, act, device),
            pool7: pool(),
            c8: ConvAct::same(48, 48, act, device),
            drop8: Dropout2d::new(0.5),
            c9: ConvAct::new(48, 32, 3, 2, 1, act, device),
            c10: ConvAct::new(32, 24, 3, 2, 1, act, device),
            c11: ConvAct::without_bn(24, 12, 3, 2, 1, Act::Sigmoid, device),
        }
    }

    /// `[B, 36, 94, 168]` -> `[B, 12, 2]`.
    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<3> {
        let x = dropout(&self.drop1, self.c1.forward(x, t, "c1")); // 16 x 46 x 83
        let x = self.c2.forward(x, t, "c2"); // 16 x 46 x 83
        let x = self.pool3.forward(self.c3.forward(x, t, "c3"), t, "pool3"); // 24 x 23 x 41
        let x = self.c4.forward(x, t, "c4"); // 24 x 23 x 41
        let x = self.pool5.forward(self.c5.forward(x, t, "c5"), t, "pool5"); // 32 x 11 x 20
        let x = self.drop5.forward(x);
        let x = self.c6.forward(x, t, "c6"); // 32 x 11 x 20
        let x = self.pool7.forward(self.c7.forward(x, t, "c7"), t, "pool7"); // 48 x 5 x 10
        let x = self.drop8.forward(self.c8.forward(x, t, "c8")); // 48 x 5 x 10
        let x = self.c9.forward(x, t, "c9"); // 32 x 3 x 5
        let x = self.c10.forward(x, t, "c10"); // 24 x 2 x 3
        let x = self.c11.forward(x, t, "c11"); // 12 x 1 x 2
        let [b, steps, _, _] = x.dims();
        x.reshape([b, steps, 2])
    }
}
