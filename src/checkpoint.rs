//! A checkpoint is a directory: `weights.bpk` (burnpack) and `model.json`
//! naming the model kind and its config, so that every command can load a
//! checkpoint without being told what net it holds. Directories are written
//! beside the target and renamed into place, so a crash never leaves a
//! half-written checkpoint under the final name.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::models::{ModelConfig, Net};
use crate::topics::TopicMap;

const WEIGHTS: &str = "weights.bpk";
const META: &str = "model.json";
/// The training state a trainer's checkpoints (`best/`, `last/`) carry
/// beside the weights; `train::trainer` writes it.
pub const TRAINING_STATE: &str = "train.json";
const FORMAT: u32 = 1;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Meta {
    pub format: u32,
    pub drive_version: String,
    pub model: ModelConfig,
    pub params: usize,
    /// Free-form facts about how the weights came to be (training run, epoch, losses).
    #[serde(default)]
    pub info: serde_json::Value,
    /// The topic map the net was trained with: its control ranges turn the
    /// [0, 1] outputs back into steering and motor units. Absent in
    /// checkpoints written before drive saved it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topics: Option<TopicMap>,
    /// What scoring the net needs from its training (`drive eval
    /// --checkpoint`), so that it does not rebuild the training set to find
    /// it. Absent in checkpoints written before drive saved it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scoring: Option<Scoring>,
}

/// The training split's facts that scoring a checkpoint rests on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scoring {
    /// The mean training target per output (12 steps x steering, motor, on
    /// the 0..1 training scale): the baseline a net must beat.
    pub mean_targets: Vec<f64>,
    /// The split in words (as training printed it).
    pub split: String,
    /// The whole recordings held out of training, when the split held out
    /// whole runs; None for a time split (scoring then rebuilds the split).
    pub held_out: Option<HeldOutRuns>,
    /// The windows' step and the training recordings' median camera rate
    /// (absent in checkpoints before them: 0.1 s at 30 Hz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<Timing>,
}

/// When a net's input frames were taken, as its training data had them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub step_s: f64,
    pub camera_hz: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing { step_s: crate::facts::STEP_S, camera_hz: crate::facts::BUILTIN_HZ }
    }
}

impl Timing {
    /// The input frames in words, for metadata and help.
    pub fn describe(&self) -> String {
        let per = self.step_s * self.camera_hz;
        let every = if (per - per.round()).abs() < 0.05 && per.round() >= 1.0 {
            format!("every {}frame of a {:.0} Hz camera", ordinal(per.round() as usize), self.camera_hz)
        } else {
            format!("the frame nearest each step of a {:.1} Hz camera", self.camera_hz)
        };
        format!("{} s apart ({every})", self.step_s)
    }

    /// How far ahead the last of `steps` steps is, in seconds.
    pub fn horizon_s(&self, steps: usize) -> f64 {
        steps.saturating_sub(1) as f64 * self.step_s
    }
}

/// "second ", "third ", "4th ": the word before "frame" ("" for every frame).
fn ordinal(n: usize) -> String {
    match n {
        1 => String::new(),
        2 => "second ".into(),
        3 => "third ".into(),
        n => format!("{n}th "),
    }
}

/// Where the held-out recordings are found again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum HeldOutRuns {
    /// Runs of a built-in set, by file name: synthesized alone on demand
    /// (`sim::cache::builtin_runs`), so scoring never builds the whole set.
    Builtin { set: crate::runs::config::Builtin, names: Vec<String> },
    /// Recordings, as the training named them.
    Files { paths: Vec<PathBuf> },
}

impl Meta {
    pub fn new(net: &Net, model: ModelConfig, info: serde_json::Value) -> Self {
        Self {
            format: FORMAT,
            drive_version: env!("CARGO_PKG_VERSION").to_string(),
            model,
            params: net.trainable_params(),
            info,
            topics: None,
            scoring: None,
        }
    }

    pub fn with_scoring(mut self, scoring: Scoring) -> Self {
        self.scoring = Some(scoring);
        self
    }

    pub fn with_topics(mut self, map: &TopicMap) -> Self {
        self.topics = Some(map.clone());
        self
    }
}

/// Writes `net` and `meta` to `dir`, replacing any checkpoint there.
pub fn save(dir: &Path, net: &Net, meta: &Meta) -> Result<()> {
    save_with(dir, net, meta, |_| Ok(()))
}

/// As [`save`], with `extra` writing more files (optimizer state, training
/// state) into the checkpoint before it is renamed into place.
pub fn save_with(dir: &Path, net: &Net, meta: &Meta, extra: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    if meta.model.kind != net.kind() {
        bail!("checkpoint metadata says {} but the net is {}", meta.model.kind, net.kind());
    }
    let name = dir.file_name().with_context(|| format!("checkpoint path {} has no name", dir.display()))?;
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let sibling = |tag: &str| -> PathBuf {
        parent.join(format!(".{}.{tag}-{}", name.to_string_lossy(), std::process::id()))
    };
    let tmp = sibling("tmp");
    let old = sibling("old");
    let _ = fs::remove_dir_all(&tmp);
    fs::create_dir_all(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    net.clone()
        .save_file(tmp.join(WEIGHTS))
        .map_err(|e| anyhow::anyhow!("writing {}: {e:?}", tmp.join(WEIGHTS).display()))?;
    fs::write(tmp.join(META), serde_json::to_string_pretty(meta)? + "\n")
        .with_context(|| format!("writing {}", tmp.join(META).display()))?;
    extra(&tmp)?;
    if dir.exists() {
        fs::rename(dir, &old).with_context(|| format!("moving the old {} aside", dir.display()))?;
    }
    fs::rename(&tmp, dir).with_context(|| format!("renaming {} to {}", tmp.display(), dir.display()))?;
    let _ = fs::remove_dir_all(&old);
    Ok(())
}

/// The metadata of the checkpoint in `dir` (model.json), without loading its weights.
pub fn read_meta(dir: &Path) -> Result<Meta> {
    let path = dir.join(META);
    let text = fs::read_to_string(&path).with_context(|| {
        format!("{} is not a drive checkpoint: cannot read {}", dir.display(), path.display())
    })?;
    let meta: Meta = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if meta.format != FORMAT {
        bail!("{}: checkpoint format {} is not supported (this drive reads {FORMAT})", path.display(), meta.format);
    }
    Ok(meta)
}

/// Rebuilds the net `dir` names and loads its weights onto `device`.
pub fn load(dir: &Path, device: &Device) -> Result<(Net, Meta)> {
    let meta = read_meta(dir)?;
    let weights = dir.join(WEIGHTS);
    if !weights.is_file() {
        bail!("{}: missing {WEIGHTS}", dir.display());
    }
    let net = meta
        .model
        .init(device)
        .try_load_file(&weights)
        .map_err(|e| anyhow::anyhow!("loading {} as a {} net: {e:?}", weights.display(), meta.model.kind))?;
    Ok((net, meta))
}

/// The setup a checkpoint was trained under, if it carries its training
/// state (`best/` and `last/` do; a bare weights + model.json folder does not).
pub fn experiment(dir: &Path) -> Result<Option<crate::experiment::Experiment>> {
    #[derive(Deserialize)]
    struct Saved {
        experiment: crate::experiment::Experiment,
    }
    let path = dir.join(TRAINING_STATE);
    if !path.exists() {
        return Ok(None);
    }
    let text = fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut saved: Saved = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    saved.experiment.data.normalize();
    Ok(Some(saved.experiment))
}

/// The topic map whose units a checkpoint's commands are in: the one saved
/// in its model.json, else the one its training run names (train.json),
/// else the built-in map (older checkpoints trained on the default data).
pub fn topics(dir: &Path, meta: &Meta) -> Result<TopicMap> {
    if let Some(map) = &meta.topics {
        return Ok(map.clone());
    }
    match experiment(dir)?.and_then(|e| e.train.topics) {
        Some(p) => TopicMap::load(&p).with_context(|| {
            format!("{} was trained with the topic map {}; pass --topics to name it", dir.display(), p.display())
        }),
        None => Ok(TopicMap::default()),
    }
}
