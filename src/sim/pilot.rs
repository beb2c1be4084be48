//! A trained net as a closed-loop [`Policy`]: every third 30 Hz tick (10 Hz)
//! it takes the newest stereo frame, and once it holds six (0.5 s) it sends
//! its step-0 prediction as the command. F-RFCN runs streaming (one CNN
//! pass per new frame, as on the car); the other nets see the window of the
//! last six frames.

use std::collections::VecDeque;

use anyhow::{Result, bail};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use super::car::Car;
use super::closed_loop::{Frames, Policy};
use super::track::Track;
use crate::models::frfcn::FrfcnStream;
use crate::models::{FRAMES, HEIGHT, Net, WIDTH};
use crate::runs::loader::{pixel_lut, write_planes};

/// Ticks between the frames a net sees: the windows' stride (30 Hz / 3 = 10 FPS).
pub const STRIDE: u64 = 3;
const STEREO: usize = 6 * HEIGHT * WIDTH;

enum Runner {
    Stream(FrfcnStream),
    Window { net: Net, frames: VecDeque<Vec<f32>> },
}

pub struct NetPilot {
    name: String,
    runner: Runner,
    device: Device,
    lut: [f32; 256],
    /// Step-0 commands sent, for reporting.
    pub decisions: usize,
}

impl NetPilot {
    pub fn new(name: &str, net: &Net, device: &Device) -> Self {
        let runner = match net {
            Net::Frfcn(m) => Runner::Stream(FrfcnStream::new(m)),
            other => Runner::Window { net: other.valid(), frames: VecDeque::with_capacity(FRAMES) },
        };
        Self { name: name.to_string(), runner, device: device.clone(), lut: pixel_lut(), decisions: 0 }
    }

    /// Any net, F-RFCN included, on the window of its last six frames:
    /// the reference the streaming pilot is tested against.
    pub fn windowed(name: &str, net: &Net, device: &Device) -> Self {
        let runner = Runner::Window { net: net.valid(), frames: VecDeque::with_capacity(FRAMES) };
        Self { name: name.to_string(), runner, device: device.clone(), lut: pixel_lut(), decisions: 0 }
    }

    fn planes(&self, f: &Frames) -> Result<Vec<f32>> {
        if f.width != WIDTH || f.height != HEIGHT {
            bail!("the nets take {WIDTH}x{HEIGHT} frames, the rig renders {}x{}", f.width, f.height);
        }
        let mut x = vec![0f32; STEREO];
        write_planes(&self.lut, &f.left, false, &mut x[..STEREO / 2]);
        write_planes(&self.lut, &f.right, false, &mut x[STEREO / 2..]);
        Ok(x)
    }
}

fn step0(pred: Tensor<3>) -> Result<(f32, f32)> {
    let v: Vec<f32> = pred.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the prediction: {e:?}"))?;
    // Targets were commands / 99.
    Ok((v[0] * 99.0, v[1] * 99.0))
}

impl Policy for NetPilot {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn looks(&self, k: u64) -> bool {
        k % STRIDE == 0
    }

    fn act(&mut self, k: u64, _: &Car, _: &Track, frames: Option<&Frames>) -> Result<Option<(f32, f32)>> {
        let Some(f) = frames.filter(|_| self.looks(k)) else { return Ok(None) };
        let x = self.planes(f)?;
        let pred = match &mut self.runner {
            Runner::Stream(s) => {
                let t = Tensor::<4>::from_data(TensorData::new(x, [1, 6, HEIGHT, WIDTH]), &self.device);
                s.push(t)
            }
            Runner::Window { net, frames } => {
                if frames.len() == FRAMES {
                    frames.pop_front();
                }
                frames.push_back(x);
                if frames.len() < FRAMES {
                    None
                } else {
                    let flat: Vec<f32> = frames.iter().flatten().copied().collect();
                    let t = Tensor::<4>::from_data(TensorData::new(flat, [1, 6 * FRAMES, HEIGHT, WIDTH]), &self.device);
                    Some(net.forward(t))
                }
            }
        };
        match pred {
            Some(p) => {
                self.decisions += 1;
                step0(p).map(Some)
            }
            None => Ok(None),
        }
    }

    fn reset(&mut self) {
        match &mut self.runner {
            Runner::Stream(s) => s.reset(),
            Runner::Window { frames, .. } => frames.clear(),
        }
    }
}
