//! An experiment: the `[train]` and `[data]` tables of a TOML preset
//! (configs/paper.toml), with the paper's values as defaults and command-line
//! flags on top.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Deserialize;

use crate::runs::config::DataConfig;

pub use crate::experiment::{Experiment, LrSchedule, TrainConfig};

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
    let train = f.train.unwrap_or_default();
    train.check().with_context(|| format!("{}: [train]", path.display()))?;
    Ok((train, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_follow_their_formulas() {
        let c = TrainConfig { lr: 1e-3, epochs: 11, ..TrainConfig::default() };
        assert!((1..=11).all(|e| c.lr_at(e) == 1e-3), "constant is the paper's");
        let cos = TrainConfig { lr_schedule: LrSchedule::Cosine, lr_min: 1e-5, ..c.clone() };
        assert!((cos.lr_at(1) - 1e-3).abs() < 1e-15);
        // Halfway (epoch 6 of 11): the mean of lr and lr_min.
        assert!((cos.lr_at(6) - 0.5 * (1e-3 + 1e-5)).abs() < 1e-15);
        assert!((cos.lr_at(11) - 1e-5).abs() < 1e-15);
        assert!((cos.lr_at(50) - 1e-5).abs() < 1e-15, "past the cap it stays at lr_min");
        let step = TrainConfig { lr_schedule: LrSchedule::Step, lr_step_epochs: 4, lr_step_gamma: 0.5, ..c };
        let got: Vec<f64> = (1..=9).map(|e| step.lr_at(e) * 1e3).collect();
        assert_eq!(got, [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.25]);
    }

    #[test]
    fn a_bad_schedule_or_rate_is_an_error_naming_the_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            ("[train]\nlr_schedule = \"linear\"\n", "lr_schedule"),
            ("[train]\nlr = -0.001\n", "lr must be a positive number"),
            ("[train]\nlr_schedule = \"cosine\"\nlr_min = -1e-5\n", "lr_min"),
            ("[train]\nlr_schedule = \"step\"\nlr_step_gamma = 0\n", "lr_step_gamma"),
        ];
        for (i, (text, key)) in cases.iter().enumerate() {
            let p = dir.path().join(format!("bad{i}.toml"));
            std::fs::write(&p, text).unwrap();
            let err = format!("{:#}", load(&p).unwrap_err());
            assert!(err.contains(&format!("bad{i}.toml")) && err.contains(key), "{text}: {err}");
        }
        let ship = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/ship.toml");
        let (train, data) = load(&ship).unwrap();
        assert_eq!(train.lr_schedule, LrSchedule::Cosine);
        assert_eq!(data.builtin, crate::runs::config::Builtin::Large);
    }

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
