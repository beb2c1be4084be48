//! The four nets of the paper behind one type, [`Net`], so that training,
//! checkpoints, benchmarks and the simulator never care which one they hold.
//! Layer by layer they follow `shared/spec/models.md`; the tests in
//! `tests/models.rs` pin its parameter counts and spatial sizes.

pub mod blocks;
pub mod fcn;
pub mod fire;
pub mod frfcn;
pub mod lower;
pub mod nvidia;
pub mod squeezefcn;
pub mod trace;

use std::fmt;
use std::str::FromStr;

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

pub use blocks::Act;
pub use fcn::Fcn;
pub use frfcn::{Frfcn, FrfcnStream};
pub use nvidia::Nvidia;
pub use squeezefcn::SqueezeFcn;
pub use trace::Trace;

pub use crate::facts::{CHANNELS, FRAMES, HEIGHT, STEPS, WIDTH};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    Fcn,
    #[value(name = "squeezefcn")]
    #[serde(rename = "squeezefcn")]
    SqueezeFcn,
    Frfcn,
    Nvidia,
}

impl ModelKind {
    pub const ALL: [ModelKind; 4] = [ModelKind::Fcn, ModelKind::SqueezeFcn, ModelKind::Frfcn, ModelKind::Nvidia];

    /// The name used on the command line and in checkpoints.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Fcn => "fcn",
            ModelKind::SqueezeFcn => "squeezefcn",
            ModelKind::Frfcn => "frfcn",
            ModelKind::Nvidia => "nvidia",
        }
    }

    /// The name the paper's tables use.
    pub fn paper_name(self) -> &'static str {
        match self {
            ModelKind::Fcn => "FCN",
            ModelKind::SqueezeFcn => "SqueezeFCN",
            ModelKind::Frfcn => "F-RFCN",
            ModelKind::Nvidia => "Nvidia*",
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ModelKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown model '{s}': expected one of fcn, squeezefcn, frfcn, nvidia"))
    }
}

/// Everything needed to rebuild a net's structure; stored beside its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// FCN only: `relu` (the paper: ReLU + max pooling) or `elu` (the
    /// authors' later code: ELU + average pooling). Same parameter count.
    #[serde(default)]
    pub fcn_activation: Act,
}

impl ModelConfig {
    pub fn new(kind: ModelKind) -> Self {
        Self { kind, fcn_activation: Act::Relu }
    }

    pub fn init(&self, device: &Device) -> Net {
        match self.kind {
            ModelKind::Fcn => Net::Fcn(Fcn::new(self.fcn_activation, device)),
            ModelKind::SqueezeFcn => Net::SqueezeFcn(SqueezeFcn::new(device)),
            ModelKind::Frfcn => Net::Frfcn(Frfcn::new(device)),
            ModelKind::Nvidia => Net::Nvidia(Nvidia::new(device)),
        }
    }
}

#[derive(Module, Debug)]
// One net per value, and `#[derive(Module)]` wants the nets unboxed.
#[allow(clippy::large_enum_variant)]
pub enum Net {
    Fcn(Fcn),
    SqueezeFcn(SqueezeFcn),
    Frfcn(Frfcn),
    Nvidia(Nvidia),
}

impl Net {
    pub fn kind(&self) -> ModelKind {
        match self {
            Net::Fcn(_) => ModelKind::Fcn,
            Net::SqueezeFcn(_) => ModelKind::SqueezeFcn,
            Net::Frfcn(_) => ModelKind::Frfcn,
            Net::Nvidia(_) => ModelKind::Nvidia,
        }
    }

    /// `[B, 36, 94, 168]` (pixels as `u8 / 255 - 0.5`) -> `[B, 12, 2]` in [0, 1].
    pub fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        self.forward_traced(x, &mut Trace::off())
    }

    fn forward_traced(&self, x: Tensor<4>, t: &mut Trace) -> Tensor<3> {
        match self {
            Net::Fcn(m) => m.forward(x, t),
            Net::SqueezeFcn(m) => m.forward(x, t),
            Net::Frfcn(m) => m.forward(x, t),
            Net::Nvidia(m) => m.forward(x, t),
        }
    }

    /// The count the spec and the paper give: weights and biases that the
    /// optimiser updates. burn's `num_params` also counts BatchNorm's running
    /// mean and variance, which are statistics, not parameters.
    pub fn trainable_params(&self) -> usize {
        let mut v = TrainableCounter::default();
        self.visit(&mut v);
        v.count
    }

    /// Runs one batch-1 forward pass on `device` and reports every layer's
    /// output size and multiply-adds.
    pub fn trace(&self, device: &Device) -> Trace {
        let x = Tensor::<4>::zeros([1, CHANNELS, HEIGHT, WIDTH], device);
        let mut t = Trace::on();
        let _ = self.valid().forward_traced(x, &mut t);
        t
    }
}

#[derive(Default)]
struct TrainableCounter {
    path: Vec<String>,
    count: usize,
}

impl ModuleVisitor for TrainableCounter {
    fn enter_module(&mut self, name: &str, _container: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let running = self.path.last().is_some_and(|n| n.starts_with("running_"));
        if !running {
            self.count += param.lazy_shape().num_elements();
        }
    }
}

/// What `drive models` prints for one net.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelInfo {
    pub name: String,
    pub paper_name: String,
    pub params: usize,
    /// Multiply-adds of one batch-1 forward pass over a whole window.
    pub macs: u64,
    /// F-RFCN only: multiply-adds per control step when the embeddings of
    /// the five older frames are cached (one CNN pass + the LSTMs).
    pub streaming_macs: Option<u64>,
    pub input: Vec<usize>,
    pub output: Vec<usize>,
}

impl ModelInfo {
    pub fn of(kind: ModelKind, device: &Device) -> Self {
        let net = ModelConfig::new(kind).init(device);
        let trace = net.trace(device);
        let macs = trace.total_macs();
        let streaming_macs = (kind == ModelKind::Frfcn).then(|| {
            let lstm_and_head: u64 = trace
                .layers
                .iter()
                .filter(|l| matches!(l.name.as_str(), "encoder" | "decoder" | "step_head"))
                .map(|l| l.macs)
                .sum();
            (macs - lstm_and_head) / FRAMES as u64 + lstm_and_head
        });
        Self {
            name: kind.name().to_string(),
            paper_name: kind.paper_name().to_string(),
            params: net.trainable_params(),
            macs,
            streaming_macs,
            input: vec![1, CHANNELS, HEIGHT, WIDTH],
            output: vec![1, STEPS, 2],
        }
    }
}
