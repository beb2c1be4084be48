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
        }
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

fn read_meta(dir: &Path) -> Result<Meta> {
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
