//! Train/validation split by whole run, the fixed validation sample, sparse
//! pools and per-epoch subsamples. Everything is drawn from the seed (and
//! the epoch), so two runs with the same seed see the same samples.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::config::DataConfig;
use super::dataset::{Dataset, Sample};
use crate::sim::synth::splitmix;

fn rng(seed: u64, tag: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(splitmix(seed ^ splitmix(tag)))
}

#[derive(Clone, Debug)]
pub struct Split {
    pub train_runs: Vec<u32>,
    pub val_runs: Vec<u32>,
    /// What epochs may draw from (all training samples, or the sparse pool).
    pub train_pool: Vec<Sample>,
    /// The fixed validation sample.
    pub val: Vec<Sample>,
}

pub fn split(ds: &Dataset, seed: u64) -> Split {
    let cfg = &ds.cfg;
    // Runs without a single window can serve neither side.
    let mut order: Vec<u32> = (0..ds.runs.len() as u32).filter(|&r| !ds.runs[r as usize].index.windows.is_empty()).collect();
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

    let mut train_pool = ds.samples_of(&train_runs);
    if let Some(f) = cfg.sparse {
        let mut r = rng(seed, 2);
        train_pool.retain(|_| r.random_bool(f.clamp(0.0, 1.0)));
    }
    let val = validation_sample(ds, &ds.samples_of(&val_runs), cfg, seed);
    Split { train_runs, val_runs, train_pool, val }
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
