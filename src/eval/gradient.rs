//! Input gradient x input, the cross-check beside VisualBackProp: how much
//! each pixel of the newest frame, as it differs from grey, moves the
//! step-0 steering to first order. It follows the weights by construction
//! (Adebayo et al. 2018 found gradient x input among the methods that pass
//! their randomisation check better than the activation-based ones), so
//! where the two methods disagree about the edges, this one says what the
//! steering itself depends on.

use anyhow::{Context, Result};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::facts::{CHANNELS, FRAMES, HEIGHT, WIDTH};
use crate::models::Net;

/// A net in inference mode (BatchNorm's running statistics, no dropout)
/// on an autodiff device, so that its input can take a gradient.
pub struct InputGradient {
    net: Net,
    device: Device,
}

impl InputGradient {
    pub fn new(net: &Net) -> Self {
        let device = Device::flex().autodiff();
        Self { net: net.valid().to_device(&device), device }
    }

    /// d(step-0 steering)/d(input) of one window `[36][94][168]`, and the steering.
    pub fn gradient(&self, x: &[f32]) -> Result<(Vec<f32>, f32)> {
        anyhow::ensure!(x.len() == CHANNELS * HEIGHT * WIDTH, "a window is {} values, not {}", CHANNELS * HEIGHT * WIDTH, x.len());
        let input = Tensor::<4>::from_data(TensorData::new(x.to_vec(), [1, CHANNELS, HEIGHT, WIDTH]), &self.device).require_grad();
        let y = self.net.forward(input.clone());
        let steer = y.slice([0..1, 0..1, 0..1]).sum();
        let value: f32 = steer.clone().into_scalar();
        let grads = steer.backward();
        let g = input.grad(&grads).context("the input took no gradient")?;
        let g = g.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the gradient: {e:?}"))?;
        Ok((g, value))
    }

    /// Per camera, `|sum over the newest frame's colours of gradient x input|`
    /// at each pixel, scaled to [0, 1] (all zeros for a flat gradient).
    pub fn maps(&self, x: &[f32]) -> Result<[Vec<f32>; 2]> {
        let (g, _) = self.gradient(x)?;
        Ok(maps_of(&g, x))
    }
}

/// The newest frame's gradient x input per camera (channels `(5 * 6 + 3 * cam) + colour`).
pub fn maps_of(g: &[f32], x: &[f32]) -> [Vec<f32>; 2] {
    let hw = HEIGHT * WIDTH;
    std::array::from_fn(|cam| {
        let mut m = vec![0f32; hw];
        for c in 0..3 {
            let plane = ((FRAMES - 1) * 6 + cam * 3 + c) * hw;
            for (o, (gv, xv)) in m.iter_mut().zip(g[plane..plane + hw].iter().zip(&x[plane..plane + hw])) {
                *o += gv * xv;
            }
        }
        for v in m.iter_mut() {
            *v = v.abs();
        }
        let max = m.iter().copied().fold(0f32, f32::max);
        if max > 0.0 {
            for v in m.iter_mut() {
                *v /= max;
            }
        }
        m
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{ModelConfig, ModelKind};
    use burn::tensor::Distribution;

    /// The gradient against central differences of the inference forward
    /// pass along a random direction over the whole window.
    #[test]
    fn the_input_gradient_is_the_steerings_derivative() {
        let device = Device::flex();
        device.seed(11);
        for kind in [ModelKind::Fcn, ModelKind::Frfcn] {
            let net = ModelConfig::new(kind).init(&device);
            let n = CHANNELS * HEIGHT * WIDTH;
            let rand = |lo: f64, hi: f64| Tensor::<1>::random([n], Distribution::Uniform(lo, hi), &device).into_data().try_to_vec::<f32>().unwrap();
            let (x, v) = (rand(-0.5, 0.5), rand(-1.0, 1.0));
            let (g, steer) = InputGradient::new(&net).gradient(&x).unwrap();
            let plain = net.valid();
            let f = |d: f32| {
                let y: Vec<f32> = x.iter().zip(&v).map(|(a, b)| a + d * b).collect();
                plain.forward(Tensor::<4>::from_data(TensorData::new(y, [1, CHANNELS, HEIGHT, WIDTH]), &device)).into_data().try_to_vec::<f32>().unwrap()[0] as f64
            };
            assert!((f(0.0) - steer as f64).abs() < 1e-5, "{kind:?}: the autodiff pass steers as the plain one");
            let h = 1e-3f32;
            let numeric = (f(h) - f(-h)) / (2.0 * h as f64);
            let analytic: f64 = g.iter().zip(&v).map(|(a, b)| (*a as f64) * (*b as f64)).sum();
            assert!((numeric - analytic).abs() < 0.05 * analytic.abs().max(1e-3), "{kind:?}: along v, {analytic} analytic vs {numeric} numeric");
            let maps = maps_of(&g, &x);
            for m in &maps {
                assert_eq!(m.len(), HEIGHT * WIDTH);
                assert!(m.iter().all(|v| (0.0..=1.0).contains(v)) && m.iter().any(|v| *v == 1.0), "{kind:?}: scaled to [0, 1]");
            }
        }
    }
}
