//! F-RFCN (121,054 trainable parameters): a per-frame fully convolutional
//! encoder shared by all six frames, an LSTM over the six frame embeddings,
//! and an LSTM decoder that unrolls twelve future steps from the encoder's
//! final state. Because the CNN never mixes frames, a car can cache the
//! embeddings of earlier frames: see [`FrfcnStream`].
//!
//! LSTM parameters follow PyTorch's two-bias convention (burn's gate
//! controllers have an input and a hidden Linear, each with a bias):
//! 4*(in*h + h*h + 2h).

use std::collections::VecDeque;

use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig, Lstm, LstmConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use super::blocks::{Act, ConvAct, dropout, elu};
use super::squeezefcn::{FireBody, SqueezeHead};
use super::trace::Trace;
use super::{FRAMES, STEPS};

/// Per-frame embedding: the CNN's 16 x 1 x 2 output, flattened channel-major.
pub const EMBED: usize = 32;
/// Hidden size of both LSTMs.
pub const HIDDEN: usize = 64;

/// One stereo frame `[N, 6, 94, 168]` -> its 32-d embedding `[N, 32]`.
#[derive(Module, Debug)]
pub struct FrameCnn {
    pub head: SqueezeHead,
    pub body: FireBody,
    pub t1: ConvAct,
    pub t2: ConvAct,
    pub t3: ConvAct,
}

impl FrameCnn {
    fn new(device: &Device) -> Self {
        Self {
            head: SqueezeHead::new(crate::facts::STEREO_CHANNELS, device),
            body: FireBody::new(device),
            t1: ConvAct::new(64, 32, 3, 2, 1, Act::Elu, device),
            t2: ConvAct::new(32, 16, 3, 2, 1, Act::Elu, device),
            t3: ConvAct::new(16, 16, 3, 2, 1, Act::Elu, device),
        }
    }

    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<2> {
        let x = self.body.forward(self.head.forward(x, t), t); // 64 x 5 x 10
        let x = self.t1.forward(x, t, "tail1"); // 32 x 3 x 5
        let x = self.t2.forward(x, t, "tail2"); // 16 x 2 x 3
        let x = self.t3.forward(x, t, "tail3"); // 16 x 1 x 2
        let [n, c, h, w] = x.dims();
        x.reshape([n, c * h * w]) // 32: channel-major, as PyTorch's view
    }
}

/// The per-step output head, shared across the 12 decoder steps.
#[derive(Module, Debug)]
pub struct StepHead {
    pub bn1: BatchNorm,
    pub drop: Dropout,
    pub fc1: Linear,
    pub bn2: BatchNorm,
    pub fc2: Linear,
}

impl StepHead {
    fn new(device: &Device) -> Self {
        Self {
            bn1: BatchNormConfig::new(HIDDEN).init(device),
            drop: DropoutConfig::new(0.25).init(),
            fc1: LinearConfig::new(HIDDEN, 24).init(device),
            bn2: BatchNormConfig::new(24).init(device),
            fc2: LinearConfig::new(24, 2).init(device),
        }
    }

    /// `[R, 64]` -> `[R, 2]`.
    pub fn forward(&self, x: Tensor<2>, t: &mut Trace) -> Tensor<2> {
        let [rows, _] = x.dims();
        let x = dropout(&self.drop, crate::fast::batch_norm(&self.bn1, x));
        let x = crate::fast::batch_norm(&self.bn2, elu(self.fc1.forward(x)));
        t.record("step_head", &[2], (rows * (HIDDEN * 24 + 24 * 2)) as u64);
        sigmoid(self.fc2.forward(x))
    }
}

#[derive(Module, Debug)]
pub struct Frfcn {
    pub cnn: FrameCnn,
    pub encoder: Lstm,
    pub decoder: Lstm,
    pub head: StepHead,
}

impl Frfcn {
    pub fn new(device: &Device) -> Self {
        Self {
            cnn: FrameCnn::new(device),
            encoder: LstmConfig::new(EMBED, HIDDEN, true).init(device),
            decoder: LstmConfig::new(1, HIDDEN, true).init(device),
            head: StepHead::new(device),
        }
    }

    /// `[B, 36, 94, 168]` -> `[B, 12, 2]`: each frame through the CNN, then the LSTMs.
    pub fn forward(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<3> {
        let [b, c, h, w] = x.dims();
        let per_frame = c / FRAMES;
        let frames = x.reshape([b * FRAMES, per_frame, h, w]);
        let emb = self.cnn.forward(frames, t).reshape([b, FRAMES, EMBED]);
        self.predict(emb, t)
    }

    /// Six embeddings `[B, 6, 32]`, oldest first -> `[B, 12, 2]`.
    pub fn predict(&self, emb: Tensor<3>, t: &mut Trace) -> Tensor<3> {
        let [b, frames, din] = emb.dims();
        let device = emb.device();
        let (_, state) = crate::fast::lstm(&self.encoder, emb, None).unwrap_or_else(|(x, s)| self.encoder.forward(x, s));
        t.record("encoder", &[HIDDEN], (b * frames * 4 * (din * HIDDEN + HIDDEN * HIDDEN)) as u64);
        let zeros = Tensor::<3>::zeros([b, STEPS, 1], &device);
        let (out, _) = crate::fast::lstm(&self.decoder, zeros, Some(state)).unwrap_or_else(|(x, s)| self.decoder.forward(x, s));
        t.record("decoder", &[STEPS, HIDDEN], (b * STEPS * 4 * (HIDDEN + HIDDEN * HIDDEN)) as u64);
        self.head
            .forward(out.reshape([b * STEPS, HIDDEN]), t)
            .reshape([b, STEPS, 2])
    }
}

/// F-RFCN on a car: one CNN pass per new stereo frame instead of six. Keeps
/// the embeddings of the last six frames; once it has six, every `push`
/// returns the same prediction the windowed [`Frfcn::forward`] gives on
/// those six frames.
pub struct FrfcnStream {
    model: Frfcn,
    window: VecDeque<Tensor<2>>,
}

impl FrfcnStream {
    /// Puts `model` in inference mode (`valid`): dropout off, BatchNorm on its running statistics.
    pub fn new(model: &Frfcn) -> Self {
        Self { model: model.valid(), window: VecDeque::with_capacity(FRAMES) }
    }

    /// `frame`: `[N, 6, 94, 168]`, the newest stereo frame of N independent streams.
    /// Returns `[N, 12, 2]` once six frames have been seen.
    pub fn push(&mut self, frame: Tensor<4>) -> Option<Tensor<3>> {
        let emb = self.model.cnn.forward(frame, &mut Trace::off());
        if self.window.len() == FRAMES {
            self.window.pop_front();
        }
        self.window.push_back(emb);
        (self.window.len() == FRAMES).then(|| {
            let emb = Tensor::stack::<3>(self.window.iter().cloned().collect(), 1);
            self.model.predict(emb, &mut Trace::off())
        })
    }

    /// Forgets all frames, e.g. after the car was put back on the track.
    pub fn reset(&mut self) {
        self.window.clear();
    }

    /// One stereo frame `[N, 6, 94, 168]` -> its embedding `[N, 32]`, outside the stream's window.
    pub fn embed(&self, frame: Tensor<4>) -> Tensor<2> {
        self.model.cnn.forward(frame, &mut Trace::off())
    }

    /// Six embeddings `[N, 32]`, oldest first -> `[N, 12, 2]`, outside the stream's window.
    pub fn predict(&self, embeddings: Vec<Tensor<2>>) -> Tensor<3> {
        self.model.predict(Tensor::stack::<3>(embeddings, 1), &mut Trace::off())
    }

    pub fn frames_seen(&self) -> usize {
        self.window.len()
    }
}
