//! An experiment: the `[train]` and `[data]` tables of a TOML preset
//! (configs/paper.toml), with the paper's values as defaults and command-line
//! flags on top.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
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
}

#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(default)]
    train: Option<TrainConfig>,
    #[serde(default)]
    data: Option<DataConfig>,
    #[serde(default)]
    tables: Option<TablesConfig>,
}

/// `drive eval --tables` only (`drive train` reads past it).
#[derive(Deserialize, Default, Clone, Debug)]
#[serde(default, deny_unknown_fields)]
pub struct TablesConfig {
    /// The sparse half's epoch cap, where it needs more than the full half's
    /// `[train] epochs`: an epoch of sparse sampling holds a tenth of the
    /// samples, and the paper's Nvidia* took 233 such epochs to its minimum.
    pub sparse_epochs: Option<usize>,
}

/// The `[tables]` section of a config file (empty if it has none).
pub fn load_tables(path: &Path) -> Result<TablesConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let f: File = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(f.tables.unwrap_or_default())
}

/// The data defaults for `drive train` without a config: the paper's
/// protocol, except a fixed 128 samples per epoch, since 0.1% of a small
/// data set is an epoch of one or two batches.
pub fn default_data() -> DataConfig {
    DataConfig { samples_per_epoch: Some(128), ..DataConfig::default() }
}

pub fn load(path: &Path) -> Result<(TrainConfig, DataConfig)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let f: File = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let data = f.data.unwrap_or_default();
    data.check().with_context(|| format!("{}: [data]", path.display()))?;
    Ok((f.train.unwrap_or_default(), data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tables_preset_reads_in_both_loaders() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let (train, data) = load(&configs.join("tables.toml")).unwrap();
        assert_eq!((train.epochs, train.patience, data.epoch_fraction), (150, Some(20), 0.001));
        assert_eq!(load_tables(&configs.join("tables.toml")).unwrap().sparse_epochs, Some(300));
        assert_eq!(load_tables(&configs.join("paper.toml")).unwrap().sparse_epochs, None);
        // A misspelt key is an error naming the file, not a silently default cap.
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "[tables]\nsparse_epoch = 300\n").unwrap();
        let err = format!("{:#}", load_tables(&bad).unwrap_err());
        assert!(err.contains("bad.toml") && err.contains("sparse_epoch"), "{err}");
    }
}
