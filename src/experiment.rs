//! An experiment as trained: the `[train]` table's settings, the `[data]`
//! table's, the net and the data paths. It sits below both `train` (which
//! runs it) and `checkpoint` (which records it beside the weights), so that
//! neither reaches into the other.

use std::path::PathBuf;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::models::{Act, ModelKind};
use crate::runs::config::DataConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    pub beta1: f32,
    pub beta2: f32,
    /// The paper's 1e-8 (burn's default would be 1e-5).
    pub epsilon: f32,
    /// Clip the gradient norm (the authors' code used 25); off in the paper.
    pub grad_clip_norm: Option<f32>,
    pub seed: u64,
    /// FCN only: relu (paper) or elu (the authors' later code).
    pub fcn_activation: Act,
    /// k in the convergence rate's start epoch s: the first l_s <= k * l*.
    pub rate_start_k: f64,
    /// Topic map for --data (default: configs/topics.toml, built in).
    pub topics: Option<PathBuf>,
    /// Stop when the validation loss has not improved for this many epochs
    /// (`epochs` stays the cap). None: always train `epochs` epochs.
    pub patience: Option<usize>,
    /// How the learning rate moves over the epochs: `constant` (the paper),
    /// `step` or `cosine`. A function of the epoch alone, so a resumed run
    /// continues on the same curve.
    pub lr_schedule: LrSchedule,
    /// `cosine`: the rate it decays to at the epoch cap.
    pub lr_min: f64,
    /// `step`: multiply the rate by `lr_step_gamma` every this many epochs.
    pub lr_step_epochs: usize,
    pub lr_step_gamma: f64,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// The paper's: `lr` throughout.
    #[default]
    Constant,
    /// `lr` times `lr_step_gamma` after every `lr_step_epochs` epochs.
    Step,
    /// From `lr` at the first epoch down to `lr_min` at the epoch cap, along half a cosine.
    Cosine,
}

impl LrSchedule {
    pub fn name(self) -> &'static str {
        match self {
            LrSchedule::Constant => "constant",
            LrSchedule::Step => "step",
            LrSchedule::Cosine => "cosine",
        }
    }
}

impl TrainConfig {
    /// The learning rate of epoch `epoch` (1-based) under the schedule. The
    /// cosine runs over `epochs` (the cap): a resumed run given a new cap
    /// continues on the new cap's curve.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        match self.lr_schedule {
            LrSchedule::Constant => self.lr,
            LrSchedule::Step => {
                let k = epoch.saturating_sub(1) / self.lr_step_epochs.max(1);
                self.lr * self.lr_step_gamma.powi(k.min(i32::MAX as usize) as i32)
            }
            LrSchedule::Cosine => {
                let span = self.epochs.saturating_sub(1).max(1) as f64;
                let x = (epoch.saturating_sub(1) as f64 / span).min(1.0);
                self.lr_min + 0.5 * (self.lr - self.lr_min) * (1.0 + (std::f64::consts::PI * x).cos())
            }
        }
    }

    /// Values no training can use: each error names its key, for the caller to prefix with the file or flag.
    pub fn check(&self) -> Result<()> {
        let positive = |v: f64, key: &str| -> Result<()> {
            anyhow::ensure!(v.is_finite() && v > 0.0, "{key} must be a positive number, got {v}");
            Ok(())
        };
        positive(self.lr, "lr")?;
        anyhow::ensure!(self.batch > 0, "batch must be at least 1");
        anyhow::ensure!(self.epochs > 0, "epochs must be at least 1");
        anyhow::ensure!(self.epsilon > 0.0, "epsilon must be positive, got {}", self.epsilon);
        anyhow::ensure!((0.0..1.0).contains(&self.beta1) && (0.0..1.0).contains(&self.beta2), "beta1 and beta2 must be in [0, 1)");
        anyhow::ensure!(self.patience != Some(0), "patience must be at least 1");
        match self.lr_schedule {
            LrSchedule::Constant => {}
            LrSchedule::Cosine => {
                anyhow::ensure!(self.lr_min.is_finite() && self.lr_min >= 0.0, "lr_min must be zero or positive, got {}", self.lr_min);
                anyhow::ensure!(self.lr_min <= self.lr, "lr_min ({}) is above lr ({})", self.lr_min, self.lr);
            }
            LrSchedule::Step => {
                anyhow::ensure!(self.lr_step_epochs > 0, "lr_step_epochs must be at least 1");
                positive(self.lr_step_gamma, "lr_step_gamma")?;
            }
        }
        Ok(())
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 30,
            batch: 32,
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            grad_clip_norm: None,
            seed: 1,
            fcn_activation: Act::Relu,
            rate_start_k: 2.0,
            topics: None,
            patience: None,
            lr_schedule: LrSchedule::Constant,
            lr_min: 1e-5,
            lr_step_epochs: 100,
            lr_step_gamma: 0.3,
        }
    }
}

/// Everything a training run is, as saved in its checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Experiment {
    pub model: ModelKind,
    pub train: TrainConfig,
    pub data: DataConfig,
    /// Recorded runs (a folder or file); None = the built-in default data set.
    pub data_path: Option<PathBuf>,
    /// Validation on exactly these recordings instead of holding some of `data_path` out.
    #[serde(default)]
    pub val_data_path: Option<PathBuf>,
    /// Recordings that only train, beside `data_path` (DAgger's rounds): the
    /// split is drawn among `data_path`'s runs alone.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_train_data: Vec<PathBuf>,
    /// Start from this checkpoint's weights instead of the seed's
    /// initialisation (a fine-tune; the optimizer starts afresh).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
}

