//! Train/validation split by whole run, the fixed validation sample, sparse
//! pools and per-epoch subsamples. Everything is drawn from the seed (and
//! the epoch), so two runs with the same seed see the same samples.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::{DataConfig, SplitRule};
use super::dataset::{Dataset, Sample};
use crate::facts::splitmix;

fn rng(seed: u64, tag: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix(seed ^ splitmix(tag)))
}

#[derive(Clone, Debug)]
pub struct Split {
    /// The rule that made it and, in words, what it held out.
    pub rule: SplitRule,
    pub describe: String,
    pub train_runs: Vec<u32>,
    /// Runs validation draws from (whole runs, or the runs whose ends were held out).
    pub val_runs: Vec<u32>,
    /// What epochs may draw from (all training samples, or the sparse pool).
    pub train_pool: Vec<Sample>,
    /// Every held-out window (with mirrored twins when flips are on).
    pub held_out: Vec<Sample>,
    /// The fixed validation sample.
    pub val: Vec<Sample>,
}

/// Runs with at least one window that the split may put on either side
/// (all but the train-only ones).
fn usable(ds: &Dataset) -> Vec<u32> {
    (0..ds.runs.len() as u32).filter(|&r| !ds.runs[r as usize].index.windows.is_empty() && !ds.is_train_only(r)).collect()
}

/// The train/validation split `ds.cfg.split` asks for (see [`SplitRule`]),
/// with the train-only recordings added to the training side.
pub fn split(ds: &Dataset, seed: u64) -> Split {
    let sp = match ds.cfg.split {
        SplitRule::Runs => split_runs(ds, seed),
        SplitRule::Time => split_time(ds, seed),
        SplitRule::Auto if usable(ds).len() >= 2 => split_runs(ds, seed),
        SplitRule::Auto => split_time(ds, seed),
    };
    with_train_only(ds, sp)
}

/// Every window of the train-only runs joins the training pool (sparse
/// sampling, a protocol of the paper's tables, does not apply to them).
fn with_train_only(ds: &Dataset, mut sp: Split) -> Split {
    let extra: Vec<u32> = (0..ds.runs.len() as u32).filter(|&r| ds.is_train_only(r) && !ds.runs[r as usize].index.windows.is_empty()).collect();
    if extra.is_empty() {
        return sp;
    }
    sp.train_pool.extend(ds.samples_of(&extra));
    sp.train_pool.sort();
    sp.train_runs.extend(&extra);
    sp.train_runs.sort();
    sp.describe += &format!("; plus {} training-only recording(s)", extra.len());
    sp
}

/// Validation on given recordings (`--val-data`): runs `val_runs` of `ds`
/// validate, every window of the others trains.
pub fn split_given(ds: &Dataset, val_runs: &[u32], seed: u64) -> Split {
    let all = usable(ds);
    let val_runs: Vec<u32> = all.iter().copied().filter(|r| val_runs.contains(r)).collect();
    let train_runs: Vec<u32> = all.iter().copied().filter(|r| !val_runs.contains(r)).collect();
    let describe = format!("--val-data: {} recording(s) for training, {} given for validation", train_runs.len(), val_runs.len());
    with_train_only(ds, by_runs(ds, seed, train_runs, val_runs, describe))
}

/// The split once the runs are chosen: every window of the training runs in
/// the pool (the fixed sparse share of them with `sparse`), and the fixed
/// validation sample of the validation runs' windows.
fn by_runs(ds: &Dataset, seed: u64, train_runs: Vec<u32>, val_runs: Vec<u32>, describe: String) -> Split {
    let cfg = &ds.cfg;
    let mut train_pool = ds.samples_of(&train_runs);
    if let Some(f) = cfg.sparse {
        let mut r = rng(seed, 2);
        train_pool.retain(|_| r.random_bool(f.clamp(0.0, 1.0)));
    }
    let held_out = ds.samples_of(&val_runs);
    let val = validation_sample(ds, &held_out, cfg, seed);
    Split { rule: SplitRule::Runs, describe, train_runs, val_runs, train_pool, held_out, val }
}

fn split_runs(ds: &Dataset, seed: u64) -> Split {
    let cfg = &ds.cfg;
    let mut order = usable(ds);
    let n = order.len();
    order.shuffle(&mut rng(seed, 1));
    let k = match cfg.val_runs {
        Some(k) => k.min(n.saturating_sub(1)),
        None if n >= 2 => ((n as f64 * cfg.val_run_fraction).round() as usize).clamp(1, n - 1),
        None => 0,
    };
    let mut val_runs = order[..k].to_vec();
    let mut train_runs = order[k..].to_vec();
    val_runs.sort();
    train_runs.sort();
    let describe = format!("whole runs held out: {} for training, {} for validation", train_runs.len(), val_runs.len());
    by_runs(ds, seed, train_runs, val_runs, describe)
}

/// Time blocks: the last `val_time_fraction` of every segment validates,
/// the rest trains, and a full window span (inputs and targets) of unused
/// frames lies between the two, so no training window shares a frame or a
/// target with a validation window, nor comes right up to one.
fn split_time(ds: &Dataset, seed: u64) -> Split {
    let cfg = &ds.cfg;
    let flips: &[bool] = if cfg.flip { &[false, true] } else { &[false] };
    let (mut train, mut held) = (Vec::new(), Vec::new());
    let runs = usable(ds);
    let mut spans = Vec::new();
    for &r in &runs {
        let index = &ds.runs[r as usize].index;
        let (back, ahead) = index.reach();
        let span = back + ahead + 1;
        spans.push((span, span as f64 * index.period_s));
        for seg in &index.segments {
            let cut = seg.end + 1 - ((seg.len() as f64 * cfg.val_time_fraction).round() as usize).min(seg.len());
            for &end in &index.windows {
                let e = end as usize;
                if e < seg.start || e > seg.end {
                    continue;
                }
                let target = if e + ahead < cut {
                    Some(&mut train)
                } else if e >= cut + span + back {
                    Some(&mut held)
                } else {
                    None
                };
                if let Some(v) = target {
                    v.extend(flips.iter().map(|&flip| Sample { run: r, end, flip }));
                }
            }
        }
    }
    train.sort();
    held.sort();
    if let Some(f) = cfg.sparse {
        let mut rr = rng(seed, 2);
        train.retain(|_| rr.random_bool(f.clamp(0.0, 1.0)));
    }
    let val = validation_sample(ds, &held, cfg, seed);
    let mut val_runs: Vec<u32> = held.iter().map(|s| s.run).collect();
    val_runs.dedup();
    // One window's span of frames (inputs and targets) apart: 49 at 30 Hz.
    spans.dedup_by_key(|s| s.0);
    let apart = match spans.as_slice() {
        [(n, s)] => format!("{n} frames ({s:.1} s)"),
        _ => "one window's span of frames".to_string(),
    };
    let describe = format!(
        "time blocks held out: the last {:.0}% of every segment of {} run(s) validates, {apart} apart from training",
        cfg.val_time_fraction * 100.0,
        runs.len(),
    );
    Split { rule: SplitRule::Time, describe, train_runs: runs, val_runs, train_pool: train, held_out: held, val }
}

/// `val_fraction` of the candidates, at least `val_min`; balanced over a
/// 16x16 steering x motor grid if asked: a window is kept with probability
/// proportional to min-bin-count / its-bin-count, scaled so the expected
/// size stays `val_fraction` of the candidates.
fn validation_sample(ds: &Dataset, cand: &[Sample], cfg: &DataConfig, seed: u64) -> Vec<Sample> {
    if cand.is_empty() {
        return Vec::new();
    }
    let bin = |s: &Sample| {
        let (st, mo) = ds.step0(*s);
        let b = |v: f32| ((v * 16.0) as usize).min(15);
        b(st) * 16 + b(mo)
    };
    let weights: Vec<f64> = if cfg.val_balanced {
        let mut counts = [0usize; 256];
        for s in cand {
            counts[bin(s)] += 1;
        }
        let min = counts.iter().copied().filter(|&c| c > 0).min().unwrap_or(1) as f64;
        cand.iter().map(|s| min / counts[bin(s)] as f64).collect()
    } else {
        vec![1.0; cand.len()]
    };
    let target = (cand.len() as f64 * cfg.val_fraction).max(cfg.val_min.min(cand.len()) as f64);
    let scale = target / weights.iter().sum::<f64>();
    let mut r = rng(seed, 3);
    let mut keep: Vec<Sample> = cand.iter().zip(&weights).filter(|(_, w)| r.random_bool((*w * scale).min(1.0))).map(|(s, _)| *s).collect();
    keep.sort();
    keep
}

/// The samples of epoch `epoch` (1-based): each pool sample kept with
/// probability `epoch_fraction`, or exactly `samples_per_epoch` of them.
pub fn epoch_samples(split: &Split, cfg: &DataConfig, seed: u64, epoch: usize) -> Vec<Sample> {
    let mut r = rng(seed, 1000 + epoch as u64);
    let pool = &split.train_pool;
    let mut out: Vec<Sample> = match cfg.samples_per_epoch {
        Some(n) if !pool.is_empty() => {
            let mut v = Vec::with_capacity(n);
            while v.len() < n {
                let mut p = pool.clone();
                p.shuffle(&mut r);
                v.extend(p.into_iter().take(n - v.len()));
            }
            v
        }
        Some(_) => Vec::new(),
        None => pool.iter().copied().filter(|_| r.random_bool(cfg.epoch_fraction.clamp(0.0, 1.0))).collect(),
    };
    out.shuffle(&mut r);
    out
}
