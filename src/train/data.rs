//! The recordings a training reads, indexed, and its split into training
//! and validation; and what of that split a checkpoint keeps for scoring.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Result, bail};

use super::config::Experiment;
use crate::checkpoint;
use crate::runs::config::SplitRule;
use crate::runs::dataset::{Dataset, find_runs};
use crate::runs::split::{Split, split, split_given};
use crate::sim;
use crate::topics::TopicMap;

/// The recordings an experiment trains and validates on, indexed, and its
/// split: `--val-data` if given, else [`split`] by the data config's rule.
pub fn open_data(exp: &Experiment, map: &TopicMap, progress: bool) -> Result<(PathBuf, Arc<Dataset>, Split)> {
    let data_dir = match &exp.data_path {
        Some(p) => p.clone(),
        None => sim::cache::builtin_dataset(exp.data.builtin, progress)?,
    };
    let files = find_runs(&data_dir)?;
    if files.is_empty() {
        bail!("{}: no .mcap recordings found", data_dir.display());
    }
    let val_files = match &exp.val_data_path {
        Some(v) => {
            let f = find_runs(v)?;
            if f.is_empty() {
                bail!("--val-data {}: no .mcap recordings found", v.display());
            }
            if let Some(both) = f.iter().find(|p| files.contains(p)) {
                bail!("--val-data and --data share {}: a recording cannot train and validate", both.display());
            }
            f
        }
        None => Vec::new(),
    };
    let mut extra = Vec::new();
    for p in &exp.extra_train_data {
        let f = find_runs(p)?;
        if f.is_empty() {
            bail!("{}: no .mcap recordings found (named as training-only data)", p.display());
        }
        extra.extend(f);
    }
    let all: Vec<PathBuf> = files.iter().chain(&val_files).chain(&extra).cloned().collect();
    let mut ds = Dataset::open(&all, map, &exp.data)?;
    ds.train_only = extra;
    let ds = Arc::new(ds);
    for (p, why) in &ds.rejected {
        eprintln!("drive: warning: skipping {}: {why}", p.display());
    }
    // A user's recordings say what their filters dropped (the built-in
    // sets are known to be clean).
    if exp.data_path.is_some() {
        for run in &ds.runs {
            for w in &run.index.warnings {
                eprintln!("drive: warning: {}: {w}", run.index.path.display());
            }
        }
    }
    let seed = exp.train.seed;
    let sp = if val_files.is_empty() {
        split(&ds, seed)
    } else {
        let val_ids: Vec<u32> = (0..ds.runs.len() as u32).filter(|&r| val_files.contains(&ds.runs[r as usize].index.path)).collect();
        split_given(&ds, &val_ids, seed)
    };
    if sp.train_pool.is_empty() {
        bail!("no training windows in {} ({} recordings; {}): see `drive inspect {}`", data_dir.display(), ds.runs.len(), sp.describe, data_dir.display());
    }
    if sp.val.is_empty() {
        match (&exp.val_data_path, sp.rule) {
            (Some(v), _) => bail!("no validation windows in --val-data {}: see `drive inspect {}`", v.display(), v.display()),
            (None, SplitRule::Runs) => bail!(
                "no validation windows: holding out whole runs needs at least 2 usable runs (found {}); \
                 use --split time to hold out the end of each segment, or --val-data",
                ds.runs.len()
            ),
            (None, _) => bail!(
                "no validation windows: the last {:.0}% of each segment is too short to hold a window after the gap ({}); \
                 record longer runs, or pass --val-data",
                exp.data.val_time_fraction * 100.0,
                sp.describe
            ),
        }
    }
    Ok((data_dir, ds, sp))
}

/// What scoring the trained net needs from this split, saved in every
/// checkpoint (see [`checkpoint::Scoring`]).
pub(super) fn scoring(exp: &Experiment, ds: &Dataset, sp: &Split) -> checkpoint::Scoring {
    let paths: Vec<PathBuf> = sp.val_runs.iter().map(|&r| ds.runs[r as usize].index.path.clone()).collect();
    let held_out = match (sp.rule, &exp.data_path, &exp.val_data_path) {
        (SplitRule::Time, _, None) => None,
        (_, None, None) => Some(checkpoint::HeldOutRuns::Builtin {
            set: exp.data.builtin,
            names: paths.iter().filter_map(|p| Some(p.file_name()?.to_string_lossy().to_string())).collect(),
        }),
        _ => Some(checkpoint::HeldOutRuns::Files { paths }),
    };
    let mut rates: Vec<f64> = sp.train_runs.iter().map(|&r| 1.0 / ds.runs[r as usize].index.period_s).collect();
    rates.sort_by(f64::total_cmp);
    let timing = rates.get(rates.len() / 2).map(|&camera_hz| checkpoint::Timing { step_s: exp.data.step_s, camera_hz });
    checkpoint::Scoring { mean_targets: ds.mean_targets(&sp.train_pool), split: sp.describe.clone(), held_out, timing }
}

