//! How runs become windows and windows become epochs. Defaults are the
//! paper's (shared/spec/protocol.md); every threshold can be set in the
//! `[data]` table of an experiment config (configs/paper.toml).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataConfig {
    /// Input frames per window (oldest first). The nets take exactly
    /// `facts::FRAMES` (6): a config may state it, not change it.
    pub frames_in: usize,
    /// Target steps per window; step 0 is the command at the newest frame.
    /// The nets predict exactly `facts::STEPS` (12).
    pub steps_out: usize,
    /// Seconds between a window's frames, and between its target steps
    /// (0.1: 10 FPS in, commands 0 to 1.1 s ahead). Frames are picked by
    /// their stamps, so this holds at any camera rate.
    pub step_s: f64,
    /// The same in frames of a 30 Hz recording (3 = 0.1 s), as configs and
    /// checkpoints before `step_s` said it; read and folded into `step_s`
    /// ([`DataConfig::normalize`]), never written.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stride: Option<usize>,
    /// Segments must be longer than this many frames of a 30 Hz recording
    /// (110: 3.7 s); at another camera rate, as many frames as that time
    /// holds ([`DataConfig::min_segment_frames_at`]).
    pub min_segment_frames: usize,
    /// A gap between consecutive camera frames longer than this ends a segment.
    pub max_gap_s: f64,
    /// Frames with the scaled motor at or below this are "not moving" (unless
    /// the topic map's `[motor] moving_above` says otherwise, in recorded units).
    pub min_motor: f64,
    /// Right frame must be within this fraction of a frame period of the left one.
    pub max_stereo_offset: f64,
    /// Scaled controls may stray this far outside [0, 1] before the frame is rejected.
    pub control_tolerance: f64,
    /// Mirror twin of every window (mirror images, swap cameras, steering s -> 1 - s).
    pub flip: bool,
    /// Number of whole runs held out for validation (at least one when there are two or more runs).
    pub val_runs: Option<usize>,
    /// Share of runs held out when `val_runs` is not set.
    pub val_run_fraction: f64,
    /// How validation is held out: whole runs (`runs`), the last part of
    /// every segment (`time`), or `auto`: runs when there are enough (two
    /// usable runs), else time blocks, so a single recording trains.
    pub split: SplitRule,
    /// `time` split: the share of each segment, at its end, held out.
    pub val_time_fraction: f64,
    /// Share of the validation runs' windows in the fixed validation sample.
    pub val_fraction: f64,
    /// At least this many validation windows (small data sets), if there are that many.
    pub val_min: usize,
    /// Balance the validation sample over a 16x16 steering x motor grid (the authors' code).
    pub val_balanced: bool,
    /// Per-epoch subsample of the training pool (the paper: 0.1%).
    pub epoch_fraction: f64,
    /// Fixed samples per epoch instead of `epoch_fraction` (for small data sets).
    pub samples_per_epoch: Option<usize>,
    /// Sparse sampling: only this fixed share of training windows may ever be drawn.
    pub sparse: Option<f64>,
    /// Decoded frames kept in memory by the loader.
    pub cache_frames: usize,
    /// Batches prepared ahead of the one training.
    pub prefetch: usize,
    /// The built-in data set used when no recordings are given: `default`
    /// (quick) or `large` (for the tables: epochs of a few hundred windows).
    pub builtin: Builtin,
    /// Training loss weight of the windows in an intervention or within
    /// `intervention_span_s` after one (the topic map's `[intervention]`
    /// signal); 1: no weighting.
    pub intervention_weight: f64,
    pub intervention_span_s: f64,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            frames_in: crate::facts::FRAMES,
            steps_out: crate::facts::STEPS,
            step_s: crate::facts::STEP_S,
            stride: None,
            min_segment_frames: 110,
            max_gap_s: 0.3,
            min_motor: 0.53,
            max_stereo_offset: 0.5,
            control_tolerance: 0.01,
            flip: true,
            val_runs: None,
            val_run_fraction: 0.2,
            split: SplitRule::Auto,
            val_time_fraction: 0.2,
            val_fraction: 0.01,
            val_min: 64,
            val_balanced: false,
            epoch_fraction: 0.001,
            samples_per_epoch: None,
            sparse: None,
            cache_frames: 4096,
            prefetch: 2,
            builtin: Builtin::Default,
            intervention_weight: 1.0,
            intervention_span_s: 1.0,
        }
    }
}

/// The built-in data sets (`src/sim/cache.rs`, `builtin_options`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Builtin {
    /// 16 runs x 60 s (182 MB): quick; 0.1% of its training windows is 45.
    #[default]
    Default,
    /// 24 runs x 300 s: 0.1% of its training windows is a few hundred.
    Large,
}

impl Builtin {
    /// Its name in configs (`[data] builtin = "large"`).
    pub fn name(self) -> &'static str {
        match self {
            Builtin::Default => "default",
            Builtin::Large => "large",
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SplitRule {
    /// Whole runs when there are at least two usable runs, else time blocks.
    #[default]
    Auto,
    /// Whole runs held out, as the paper does.
    Runs,
    /// The last part of every segment held out, one window span apart from training.
    Time,
}

impl DataConfig {
    /// What the nets fix: windows of `facts::FRAMES` frames in and
    /// `facts::STEPS` steps out, a stride of at least one frame.
    pub fn check(&self) -> anyhow::Result<()> {
        use crate::facts::{FRAMES, STEPS};
        anyhow::ensure!(
            self.frames_in == FRAMES && self.steps_out == STEPS,
            "frames_in = {}, steps_out = {}: the four nets take {FRAMES} frames and predict {STEPS} steps; \
             leave both out or set them to {FRAMES} and {STEPS}",
            self.frames_in,
            self.steps_out
        );
        anyhow::ensure!(self.stride != Some(0), "stride = 0: the frames of a window must be at least one recorded frame apart");
        anyhow::ensure!(
            self.step_s.is_finite() && (0.01..=1.0).contains(&self.step_s),
            "step_s = {}: the seconds between a window's frames must lie in 0.01..1 (the nets were designed for 0.1)",
            self.step_s
        );
        anyhow::ensure!(
            self.intervention_weight.is_finite() && self.intervention_weight > 0.0,
            "intervention_weight must be a positive number, got {}",
            self.intervention_weight
        );
        anyhow::ensure!(self.intervention_span_s.is_finite() && self.intervention_span_s >= 0.0, "intervention_span_s must be zero or positive");
        Ok(())
    }

    /// Folds the legacy `stride` (frames at 30 Hz) into `step_s`, so that
    /// a setup written either way compares equal.
    pub fn normalize(&mut self) {
        if let Some(n) = self.stride.take() {
            self.step_s = n as f64 / crate::facts::BUILTIN_HZ;
        }
    }

    /// `min_segment_frames` at a camera whose frames are `period_ns` apart.
    pub fn min_segment_frames_at(&self, period_ns: u64) -> usize {
        (self.min_segment_frames as f64 * 1e9 / crate::facts::BUILTIN_HZ / period_ns.max(1) as f64).round() as usize
    }

    /// `step_s` in nanoseconds.
    pub fn step_ns(&self) -> u64 {
        (self.step_s * 1e9).round() as u64
    }
}

/// Reads the `[data]` table of an experiment config (other tables are for
/// other commands); a missing table means the defaults.
pub fn load_data_config(path: &std::path::Path) -> anyhow::Result<DataConfig> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut cfg: DataConfig = match table.get("data") {
        Some(v) => v.clone().try_into().with_context(|| format!("{}: [data]", path.display()))?,
        None => DataConfig::default(),
    };
    cfg.check().with_context(|| format!("{}: [data]", path.display()))?;
    cfg.normalize();
    Ok(cfg)
}
