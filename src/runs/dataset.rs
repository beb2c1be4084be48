//! A set of indexed runs and the samples they offer. A sample is a window
//! (run, newest frame) and whether it is the mirrored twin.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Result, bail};
use rayon::prelude::*;

use super::config::DataConfig;
use super::index::RunIndex;
use super::recording::{self, RecordingReader};
use crate::topics::TopicMap;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Sample {
    pub run: u32,
    /// Index (in the run's frames) of the window's newest frame.
    pub end: u32,
    pub flip: bool,
}

pub struct Run {
    pub index: RunIndex,
    pub reader: Mutex<RecordingReader>,
}

pub struct Dataset {
    pub runs: Vec<Run>,
    pub cfg: DataConfig,
    /// Files that could not be used, with the reason.
    pub rejected: Vec<(PathBuf, String)>,
    /// Recordings that only ever train, never validate (DAgger's rounds):
    /// the split is drawn among the others, so it stays the one the net
    /// was first trained and validated under.
    pub train_only: Vec<PathBuf>,
}

/// The recordings at `path`: a file, a rosbag2 bag folder, or every
/// `.mcap` file and bag folder below a folder (see [`recording::find`]).
pub fn find_runs(path: &Path) -> Result<Vec<PathBuf>> {
    recording::find(path)
}

impl Dataset {
    /// Indexes every run (in parallel). Runs that cannot be read are kept in
    /// `rejected` with the reason; it is an error only if none is usable.
    pub fn open(paths: &[PathBuf], map: &TopicMap, cfg: &DataConfig) -> Result<Self> {
        let built: Vec<(PathBuf, Result<RunIndex>)> =
            paths.par_iter().map(|p| (p.clone(), RunIndex::build(p, map, cfg))).collect();
        let mut runs = Vec::new();
        let mut rejected = Vec::new();
        for (p, r) in built {
            match r.and_then(|index| {
                let reader = RecordingReader::open(&index.scans, 4)?;
                Ok(Run { index, reader: Mutex::new(reader) })
            }) {
                Ok(run) => runs.push(run),
                Err(e) => rejected.push((p, format!("{e:#}"))),
            }
        }
        if runs.is_empty() {
            let why: Vec<String> = rejected.iter().map(|(p, e)| format!("  {}: {e}", p.display())).collect();
            bail!("no usable run among {} file(s):\n{}", paths.len(), why.join("\n"));
        }
        Ok(Self { runs, cfg: cfg.clone(), rejected, train_only: Vec::new() })
    }

    /// The training loss weight of sample `s`: `intervention_weight` for a
    /// window in or just after an intervention, else 1.
    pub fn weight(&self, s: Sample) -> f32 {
        let w = self.cfg.intervention_weight;
        if w == 1.0 || !self.runs[s.run as usize].index.near_intervention(s.end as usize, self.cfg.intervention_span_s) {
            return 1.0;
        }
        w as f32
    }

    /// Whether run `r` is one of [`Dataset::train_only`].
    pub fn is_train_only(&self, r: u32) -> bool {
        self.train_only.contains(&self.runs[r as usize].index.path)
    }

    /// Every sample of the given runs (with mirrored twins when `flip` is on).
    pub fn samples_of(&self, runs: &[u32]) -> Vec<Sample> {
        let flips: &[bool] = if self.cfg.flip { &[false, true] } else { &[false] };
        let mut out = Vec::new();
        for &r in runs {
            for &end in &self.runs[r as usize].index.windows {
                for &flip in flips {
                    out.push(Sample { run: r, end, flip });
                }
            }
        }
        out
    }

    /// Step-0 (steering, motor) of a sample, flip applied.
    pub fn step0(&self, s: Sample) -> (f32, f32) {
        let [st, mo] = command(&self.runs[s.run as usize].index.frames[s.end as usize], s.flip);
        (st, mo)
    }

    /// The sample's targets, (steering, motor) per step, flip applied:
    /// what the nets learn to predict.
    pub fn targets(&self, s: Sample) -> Vec<f32> {
        let mut out = vec![0f32; self.cfg.steps_out * 2];
        self.targets_into(s, &mut out);
        out
    }

    /// The mean of the samples' targets, per output: the prediction every
    /// net's loss is measured against.
    pub fn mean_targets(&self, samples: &[Sample]) -> Vec<f64> {
        let mut m = vec![0f64; self.cfg.steps_out * 2];
        for &s in samples {
            for (a, v) in m.iter_mut().zip(self.targets(s)) {
                *a += v as f64;
            }
        }
        m.iter().map(|v| v / samples.len().max(1) as f64).collect()
    }

    /// As [`Dataset::targets`], into `out` (`steps_out * 2` floats).
    /// Samples are made of windows only, so a window is there to read;
    /// a frame that ends none (a bug) gets the newest frame's command at
    /// every step rather than a panic mid-training.
    pub fn targets_into(&self, s: Sample, out: &mut [f32]) {
        let index = &self.runs[s.run as usize].index;
        match index.window(s.end) {
            Some(w) => self.commands_into(s, &w, out),
            None => {
                let c = command(&index.frames[s.end as usize], s.flip);
                out.chunks_exact_mut(2).for_each(|o| o.copy_from_slice(&c));
            }
        }
    }

    /// The targets of a window already picked (the loader's), flip applied.
    pub fn commands_into(&self, s: Sample, w: &super::index::Window, out: &mut [f32]) {
        let steps = self.runs[s.run as usize].index.targets_of(w);
        for (o, [st, mo]) in out.chunks_exact_mut(2).zip(steps) {
            o.copy_from_slice(&[if s.flip { 1.0 - st } else { st }, mo]);
        }
    }
}

/// A frame's (steering, motor); its mirrored twin steers the other way
/// (steering s -> 1 - s), at the same speed.
fn command(f: &super::index::Frame, flip: bool) -> [f32; 2] {
    [if flip { 1.0 - f.steering } else { f.steering }, f.motor]
}
