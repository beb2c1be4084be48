//! What a training leaves in its output folder and resumes from: the
//! per-epoch rows, the training state (train.json: the experiment, the
//! history, the best epoch, where an interrupted epoch stopped), and the
//! checkpoints that carry it beside the weights and the optimizer state.

use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};

use super::config::Experiment;
use super::options::Options;
use crate::checkpoint::{self, Meta};
use crate::models::{ModelConfig, Net};
use crate::topics::TopicMap;

pub(super) const OPTIM: &str = "optimizer.bpk";
const STATE: &str = checkpoint::TRAINING_STATE;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    pub epoch: usize,
    /// None for an epoch that drew no samples (a small or sparse pool at 0.1%
    /// per epoch draws none about 1% of the time at 4.5 expected samples).
    pub train_loss: Option<f64>,
    pub val_loss: f64,
    pub val_rmse_steering: f64,
    pub val_rmse_motor: f64,
    pub samples: usize,
    pub samples_per_s: f64,
    pub wall_s: f64,
    /// The learning rate the epoch trained at (absent in runs from before schedules: their constant lr).
    #[serde(default)]
    pub lr: Option<f64>,
}

/// Where a run interrupted inside an epoch stopped, so that it resumes there.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(super) struct MidEpoch {
    pub(super) epoch: usize,
    pub(super) next_batch: usize,
    pub(super) loss_sum: f64,
    pub(super) count: usize,
    pub(super) train_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub(super) struct State {
    pub(super) experiment: Experiment,
    pub(super) history: Vec<EpochRow>,
    pub(super) best: Option<(usize, f64)>,
    pub(super) mean_baseline_loss: f64,
    pub(super) elapsed_s: f64,
    pub(super) batches_done: usize,
    #[serde(rename = "partial")]
    pub(super) mid_epoch: Option<MidEpoch>,
}

impl State {
    /// The training state saved in a checkpoint folder (`best/`, `last/`).
    pub(super) fn load(dir: &Path) -> Result<State> {
        let path = dir.join(STATE);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let mut s: State = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        s.experiment.data.normalize();
        Ok(s)
    }
}

/// A run saved in an output folder, as far as it got.
pub struct SavedRun {
    pub experiment: Experiment,
    /// The epochs it finished.
    pub history: Vec<EpochRow>,
    /// Whether it stopped inside an epoch.
    pub partial: bool,
    /// The validation loss of predicting the training mean.
    pub mean_baseline_loss: f64,
}

/// How far the run saved in `out` got. None if `out` holds no trainer.
pub fn saved_progress(out: &Path) -> Result<Option<SavedRun>> {
    let last = out.join("last");
    if !last.join(STATE).exists() {
        return Ok(None);
    }
    let s = State::load(&last)?;
    Ok(Some(SavedRun { partial: s.mid_epoch.is_some(), experiment: s.experiment, history: s.history, mean_baseline_loss: s.mean_baseline_loss }))
}

/// Writes checkpoint `dir`: the weights and model.json (with the topic map
/// and the scoring facts), the optimizer state and the training state, so
/// that a run resumed from it continues exactly.
pub(super) fn save(dir: &Path, net: &Net, exp: &Experiment, map: &TopicMap, scoring: &checkpoint::Scoring, optim: &ModuleOptimizer, state: &State) -> Result<()> {
    // BatchNorm's running statistics hold their latest update in a per-thread
    // buffer until something syncs them; saving (a module visit) does not, and
    // `valid()` does. Without this a checkpoint taken right after training
    // steps would carry statistics one update old.
    let _ = net.valid();
    let cfg = ModelConfig { kind: exp.model, fcn_activation: exp.train.fcn_activation };
    let info = serde_json::json!({
        "epochs_done": state.history.len(),
        "best": state.best,
        "seed": exp.train.seed,
        "data": exp.data_path.as_ref().map_or_else(|| format!("the built-in {} data set", exp.data.builtin.name()), |p| p.display().to_string()),
    });
    let meta = Meta::new(net, cfg, info).with_topics(map).with_scoring(scoring.clone());
    checkpoint::save_with(dir, net, &meta, |tmp| {
        optim.save(tmp.join(OPTIM)).map_err(|e| anyhow::anyhow!("saving the optimizer state: {e:?}"))?;
        std::fs::write(tmp.join(STATE), serde_json::to_string_pretty(state)?)?;
        Ok(())
    })
}

/// The experiment `train` runs: the options' own, or with `--resume` the
/// saved run's (only the epoch budget and patience may change), with the
/// saved state.
pub(super) fn experiment_to_run(opts: &Options) -> Result<(Experiment, Option<State>)> {
    let last = opts.out.join("last");
    let saved = last.join(STATE).exists();
    if !opts.resume {
        if saved && !opts.force {
            bail!("{} already holds a training run: --resume continues it, --force starts over (and replaces it)", opts.out.display());
        }
        return Ok((opts.exp.clone(), None));
    }
    if !saved {
        bail!("--resume: {} has no checkpoint to resume from", last.display());
    }
    let state = State::load(&last)?;
    let mut exp = state.experiment.clone();
    if let Some(e) = opts.resume_epochs {
        exp.train.epochs = e.max(state.history.len());
    }
    if opts.resume_patience.is_some() {
        exp.train.patience = opts.resume_patience;
    }
    Ok((exp, Some(state)))
}

