//! Nvidia* (372,022 trainable parameters): PilotNet (DAVE-2) widened to the
//! 36-channel window and 24 outputs, the paper's baseline. Most of its
//! parameters sit in the first fully connected layer.

use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig};
use burn::tensor::{Device, Tensor};

use super::STEPS;
use super::blocks::{Act, ConvAct, Dropout2d, LinearAct, dropout};
use super::trace::Trace;

#[derive(Module, Debug)]
pub struct Nvidia {
    pub c1: ConvAct,
    pub c2: ConvAct,
    pub c3: ConvAct,
    pub drop3: Dropout2d,
    pub c4: ConvAct,
    pub c5: ConvAct,
    pub drop_fc1: Dropout,
    pub fc1: LinearAct,
    pub drop_fc2: Dropout,
    pub fc2: LinearAct,
    pub drop_fc3: Dropout,
    pub fc3: LinearAct,
}

impl Nvidia {
    pub fn new(device: &Device) -> Self {
        let relu = Act::Relu;
        Self {
            c1: ConvAct::new(crate::facts::CHANNELS, 24, 5, 2, 0, relu, device),
            c2: ConvAct::without_bn(24, 36, 5, 2, 0, relu, device),
            c3: ConvAct::new(36, 48, 5, 2, 0, relu, device),
            drop3: Dropout2d::new(0.5),
            c4: ConvAct::new(48, 64, 3, 2, 0, relu, device),
            c5: ConvAct::new(64, 64, 3, 1, 0, relu, device),
            drop_fc1: DropoutConfig::new(0.5).init(),
            fc1: LinearAct::new(768, 250, relu, true, device),
            drop_fc2: DropoutConfig::new(0.5).init(),
            fc2: LinearAct::new(250, 100, relu, true, device),
            drop_fc3: DropoutConfig::new(0.5).init(),
            fc3: LinearAct::new(100, STEPS * 2, Act::Sigmoid, false, device),
        }
    }

    /// `[B, 36, 94, 168]` -> `[B, 12, 2]`.
    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<3> {
        let x = self.c1.forward(x, t, "c1"); // 24 x 45 x 82
        let x = self.c2.forward(x, t, "c2"); // 36 x 21 x 39
        let x = self.drop3.forward(self.c3.forward(x, t, "c3")); // 48 x 9 x 18
        let x = self.c4.forward(x, t, "c4"); // 64 x 4 x 8
        let x = self.c5.forward(x, t, "c5"); // 64 x 2 x 6
        let [b, c, h, w] = x.dims();
        let x = x.reshape([b, c * h * w]); // 768, channel-major
        let x = self.fc1.forward(dropout(&self.drop_fc1, x), t, "fc1"); // 250
        let x = self.fc2.forward(dropout(&self.drop_fc2, x), t, "fc2"); // 100
        let x = self.fc3.forward(dropout(&self.drop_fc3, x), t, "fc3"); // 24
        x.reshape([b, STEPS, 2])
    }
}
