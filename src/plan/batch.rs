//! Many windows through the batch-1 plan at once: one single-threaded plan
//! per core, each taking its share of the windows. Validation and offline
//! scoring run thousands of windows through a net in inference mode; burn's
//! batched forward pays for its dispatch and repacking on every call, and
//! the plan is several times faster per window (docs/speed.md), with the
//! same outputs to about 1e-6.

use anyhow::Result;

use super::Plan;
use crate::models::{CHANNELS, HEIGHT, Net, STEPS, WIDTH};

pub struct Batched {
    plans: Vec<Plan>,
}

impl Batched {
    /// `net` compiled once and forked for `threads` workers.
    pub fn new(net: &Net, threads: usize) -> Result<Self> {
        let first = Plan::new(net, 1)?;
        let mut plans: Vec<Plan> = (1..threads.max(1)).map(|_| first.fork(1)).collect();
        plans.insert(0, first);
        Ok(Self { plans })
    }

    /// `n` windows `[n][36][94][168]` -> `[n][12][2]`, the layout of
    /// `Net::forward`'s output.
    pub fn forward(&mut self, x: &[f32]) -> Vec<f32> {
        let window = CHANNELS * HEIGHT * WIDTH;
        assert_eq!(x.len() % window, 0, "windows are [36][94][168]");
        let n = x.len() / window;
        let mut out = vec![0f32; n * STEPS * 2];
        let per = n.div_ceil(self.plans.len()).max(1);
        std::thread::scope(|s| {
            for ((plan, xs), ys) in self.plans.iter_mut().zip(x.chunks(per * window)).zip(out.chunks_mut(per * STEPS * 2)) {
                s.spawn(move || {
                    for (w, y) in xs.chunks(window).zip(ys.chunks_mut(STEPS * 2)) {
                        for (k, [steer, motor]) in plan.forward(w).into_iter().enumerate() {
                            y[2 * k] = steer;
                            y[2 * k + 1] = motor;
                        }
                    }
                });
            }
        });
        out
    }
}

/// What runs a scoring pass's windows: the plan on flex, burn's own ops on
/// any other device (the cross-check, and devices the plan does not cover).
// One per scoring pass.
#[allow(clippy::large_enum_variant)]
pub enum Inference {
    Plan(Batched),
    Burn(Net, burn::tensor::Device),
}

impl Inference {
    /// For the inference model of `net` on `kind`, with `threads` workers on the plan.
    pub fn new(net: &Net, kind: crate::device::DeviceKind, threads: usize) -> Result<Self> {
        use burn::module::Module;
        Ok(match kind {
            crate::device::DeviceKind::Flex => Inference::Plan(Batched::new(net, threads)?),
            other => {
                let dev = other.device();
                Inference::Burn(net.valid().to_device(&dev), dev)
            }
        })
    }

    /// `[n][36][94][168]` -> `[n][12][2]`.
    pub fn forward(&mut self, x: Vec<f32>) -> Result<Vec<f32>> {
        match self {
            Inference::Plan(p) => Ok(p.forward(&x)),
            Inference::Burn(net, dev) => {
                let n = x.len() / (CHANNELS * HEIGHT * WIDTH);
                let x = burn::tensor::Tensor::<4>::from_data(burn::tensor::TensorData::new(x, [n, CHANNELS, HEIGHT, WIDTH]), &*dev);
                net.forward(x).into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading predictions: {e:?}"))
            }
        }
    }
}
