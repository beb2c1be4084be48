//! `drive eval`: the paper's experiment. Every named net is trained under
//! one protocol (same data, split, epochs and seeds) into OUT/NET/seedK, and
//! the figures are collected per net over seeds (laid out by `report`).
//! Runs already in OUT are reused (finished) or resumed (interrupted), so an
//! interrupted eval picks up where it stopped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::device::DeviceKind;
use crate::fsutil::{Held, ProcessLock, write_atomic};
use crate::models::ModelKind;
use crate::train::config::Experiment;
use crate::train::metrics;
use crate::plot::{Curve, loss_plot};
use crate::train::trainer::{self, EpochRow, Options, Summary};

pub use super::report::{render_markdown, render_tables_markdown, render_text};
pub use super::result::TrainingResult;
use super::stats::{Cell, cell};

pub struct Plan {
    pub models: Vec<ModelKind>,
    pub seeds: Vec<u64>,
    /// The protocol; `model` and `train.seed` are set per run.
    pub base: Experiment,
    pub out: PathBuf,
    pub device: DeviceKind,
    pub interrupt: Arc<AtomicBool>,
    pub progress: bool,
    /// The command line, for the report.
    pub command: String,
    /// Drive every trained net closed loop (Table 3) under this protocol.
    pub closed_loop: Option<super::closed::Protocol>,
    /// Train only the trainings whose global index i (from `first_index`,
    /// seeds outer, nets inner) has i % N == K - 1, for `Shard { k: K, n: N }`.
    pub shard: Option<Shard>,
    /// The global index of this plan's first training (the sparse half of
    /// `--tables` follows the full half's).
    pub first_index: usize,
    /// `--report`: train and drive nothing; the report if every training and
    /// drive is done, else the list of what is not.
    pub report_only: bool,
}

/// The K-th of N slices of a comparison's trainings (`--shard K/N`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub k: usize,
    pub n: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (k, n) = s.split_once('/').ok_or_else(|| format!("'{s}' is not K/N (e.g. 2/8)"))?;
        let (k, n): (usize, usize) = (k.trim().parse().map_err(|_| format!("'{k}' is not a number"))?, n.trim().parse().map_err(|_| format!("'{n}' is not a number"))?);
        if n == 0 || k == 0 || k > n {
            return Err(format!("{s}: K must be in 1..=N and N at least 1"));
        }
        Ok(Shard { k, n })
    }
}

impl Shard {
    pub fn takes(&self, i: usize) -> bool {
        i % self.n == self.k - 1
    }
}

/// How a comparison ended.
// One value per comparison: boxing the report buys nothing.
#[allow(clippy::large_enum_variant)]
pub enum Outcome {
    Report(Report),
    Interrupted,
    /// A shard went through its slice: `trained` of them finished (or found
    /// finished), `held` skipped because another live process is training them.
    Shard { trained: usize, of: usize, held: usize },
    /// `--report` found work not done: one line per training or drive.
    Missing(Vec<String>),
}

/// One training of a comparison, as [`train_or_reuse`] left it.
enum Step {
    Done(Box<TrainingResult>),
    Interrupted,
    /// Another live process holds its lock (only under `--shard`, where a
    /// second process on the same slice takes the next training instead).
    Held,
}

/// A training folder in use: its `.lock` ([`ProcessLock`]) makes a second
/// process (another shard run twice, an unsharded run beside the shards)
/// refuse instead of interleaving writes.
fn take_training_lock(dir: &Path) -> Result<std::result::Result<ProcessLock, Held>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    ProcessLock::take(&dir.join(".lock"))
}

/// A table row: how to read one figure off a run.
pub(super) struct Metric {
    pub key: &'static str,
    pub label: &'static str,
    pub digits: usize,
    pub get: fn(&TrainingResult) -> Option<f64>,
}

pub(super) const METRICS: &[Metric] = &[
    Metric { key: "r", label: "r", digits: 3, get: |r| r.conv.r },
    Metric { key: "r_div", label: "r_div", digits: 3, get: |r| r.conv.r_div },
    Metric { key: "sigma_r", label: "sigma_r", digits: 3, get: |r| r.conv.sigma_r },
    Metric { key: "sigma_r_div", label: "sigma_r,div", digits: 3, get: |r| r.conv.sigma_r_div },
    Metric { key: "min_loss", label: "min l", digits: 5, get: |r| r.conv.min_loss },
    Metric { key: "epochs", label: "epochs", digits: 0, get: |r| r.conv.min_epoch.map(|e| e as f64) },
    Metric { key: "params", label: "parameters", digits: 0, get: |r| Some(r.params as f64) },
];

fn training_dir(out: &Path, model: ModelKind, seed: u64) -> PathBuf {
    out.join(model.name()).join(format!("seed{seed}"))
}

/// Whether a saved run can be reused or resumed: the same setup, except
/// that the epoch cap and the patience may change.
fn same_setup(a: &Experiment, b: &Experiment) -> bool {
    let (mut a, b) = (comparable(a), comparable(b));
    a.train.epochs = b.train.epochs;
    a.train.patience = b.train.patience;
    a == b
}

/// A setup as compared for reuse: the legacy stride folded into the step,
/// and its paths as the files they name (`data` and `/abs/data` are one).
fn comparable(e: &Experiment) -> Experiment {
    let mut e = e.clone();
    e.data.normalize();
    let real = |p: &mut PathBuf| {
        if let Ok(c) = std::fs::canonicalize(&*p) {
            *p = c;
        }
    };
    e.data_path.iter_mut().chain(e.val_data_path.iter_mut()).chain(e.init_from.iter_mut()).chain(e.extra_train_data.iter_mut()).for_each(real);
    e
}

/// The settings in which two setups differ (epochs aside), as `name: old -> new`.
fn differences(old: &Experiment, new: &Experiment) -> Vec<String> {
    let flat = |e: &Experiment| -> Vec<(String, String)> {
        let e = comparable(e);
        let v = serde_json::to_value(&e).unwrap_or_default();
        let mut out = Vec::new();
        for (table, inner) in v.as_object().into_iter().flatten() {
            match inner.as_object() {
                Some(o) => out.extend(o.iter().map(|(k, x)| (format!("{table}.{k}"), x.to_string()))),
                None => out.push((table.clone(), inner.to_string())),
            }
        }
        out
    };
    let (a, b) = (flat(old), flat(new));
    let mut d: Vec<String> = a
        .iter()
        .zip(&b)
        .filter(|((k, x), (_, y))| x != y && k != "train.epochs" && k != "train.patience")
        .map(|((k, x), (_, y))| format!("{k}: {x} -> {y}"))
        .collect();
    if d.is_empty() {
        d.push("settings differ".into());
    }
    d
}

/// Trains (or reuses) one run and reads its figures over the first `epochs` epochs.
fn train_or_reuse(plan: &Plan, model: ModelKind, seed: u64, k: usize, total: usize) -> Result<Step> {
    let mut exp = plan.base.clone();
    exp.model = model;
    exp.train.seed = seed;
    let epochs = exp.train.epochs;
    let dir = training_dir(&plan.out, model, seed);
    let _lock = match take_training_lock(&dir)? {
        Ok(lock) => lock,
        Err(held) if plan.shard.is_some() => {
            if plan.progress {
                eprintln!("\ndrive eval [{k}/{total}]: {model} seed {seed}: skipped, another process holds it ({} pid {})", held.host, held.pid);
            }
            return Ok(Step::Held);
        }
        Err(held) => bail!("{} is being trained by another drive ({held})", dir.display()),
    };
    let saved = trainer::saved_progress(&dir)?;
    let (resume, reused) = match &saved {
        None => (false, false),
        Some(run) => {
            let old = &run.experiment;
            if !same_setup(old, &exp) {
                bail!(
                    "{} holds a {} run set up differently from this eval ({}): give another --out, or remove that folder",
                    dir.display(),
                    old.model,
                    differences(old, &exp).join(", ")
                );
            }
            let done = (run.history.len() >= epochs || trainer::out_of_patience(&run.history, exp.train.patience, run.mean_baseline_loss).is_some()) && !run.partial;
            (!done, done && dir.join("summary.json").exists())
        }
    };
    if plan.progress {
        let what = if reused { "reusing the finished run in" } else if resume { "resuming" } else { "training" };
        eprintln!("\ndrive eval [{k}/{total}]: {model} seed {seed}: {what} {}", dir.display());
    }
    if !reused {
        let opts = Options {
            exp: exp.clone(),
            out: dir.clone(),
            device: plan.device,
            resume,
            resume_epochs: Some(epochs),
            resume_patience: exp.train.patience,
            force: false,
            progress: plan.progress,
            interrupt: plan.interrupt.clone(),
            stop_after_batches: None,
        };
        let s = trainer::train(&opts)?;
        if s.interrupted || plan.interrupt.load(Ordering::SeqCst) {
            return Ok(Step::Interrupted);
        }
    }
    finished(plan, model, seed, &dir, reused).map(|r| Step::Done(Box::new(r)))
}

/// What `--report` finds of one training: its figures if it is finished
/// under this plan's setup, else why not (not started, stopped part-way,
/// being trained, by whom).
fn report_state(plan: &Plan, model: ModelKind, seed: u64) -> Result<std::result::Result<TrainingResult, String>> {
    let mut exp = plan.base.clone();
    exp.model = model;
    exp.train.seed = seed;
    let dir = training_dir(&plan.out, model, seed);
    let holder = crate::fsutil::lock_holder(&dir.join(".lock")).filter(|(_, stale)| !stale).map(|(h, _)| format!(", being trained now ({})", h));
    let holder = holder.unwrap_or_default();
    let Some(run) = trainer::saved_progress(&dir)? else { return Ok(Err(format!("not started{holder}"))) };
    if !same_setup(&run.experiment, &exp) {
        return Ok(Err(format!("holds a run set up differently ({})", differences(&run.experiment, &exp).join(", "))));
    }
    let epochs = exp.train.epochs;
    let done = (run.history.len() >= epochs || trainer::out_of_patience(&run.history, exp.train.patience, run.mean_baseline_loss).is_some()) && !run.partial;
    if !done || !dir.join("summary.json").exists() {
        return Ok(Err(format!("{} of at most {epochs} epochs done{holder}", run.history.len())));
    }
    finished(plan, model, seed, &dir, true).map(Ok)
}

/// The figures of a finished training in `dir`, over the plan's first `epochs` epochs.
fn finished(plan: &Plan, model: ModelKind, seed: u64, dir: &Path, reused: bool) -> Result<TrainingResult> {
    let epochs = plan.base.train.epochs;
    let summary: Summary = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).with_context(|| format!("reading {}/summary.json", dir.display()))?,
    )
    .with_context(|| format!("parsing {}/summary.json", dir.display()))?;
    let history = trainer::saved_progress(&dir)?.with_context(|| format!("{}: no training state", dir.display()))?.history;
    let rows: Vec<&EpochRow> = history.iter().take(epochs).collect();
    let losses: Vec<f64> = rows.iter().map(|r| r.val_loss).collect();
    Ok(TrainingResult {
        model: model.name().to_string(),
        seed,
        dir: dir.display().to_string(),
        reused,
        conv: metrics::paper(&losses, plan.base.train.rate_start_k),
        authors: metrics::authors(&losses),
        params: summary.params,
        mean_baseline_loss: summary.mean_baseline_loss,
        samples_per_s: super::stats::median(&rows.iter().map(|r| r.samples_per_s).collect::<Vec<_>>()),
        wall_s: rows.iter().map(|r| r.wall_s).sum(),
        train_runs: summary.train_runs,
        val_runs: summary.val_runs,
        train_pool: summary.train_pool,
        val_samples: summary.val_samples,
        epochs_trained: losses.len(),
        stopped: summary.stopped.clone(),
        val_losses: losses,
    })
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub command: String,
    pub sparse: Option<f64>,
    pub epochs: usize,
    pub seeds: Vec<u64>,
    pub models: Vec<String>,
    pub data: String,
    pub samples_per_epoch: String,
    /// metric key -> model -> cell.
    pub table: BTreeMap<String, BTreeMap<String, Cell>>,
    /// metric key -> the model with the lowest mean (lower is better for every figure).
    pub best: BTreeMap<String, String>,
    pub mean_baseline_loss: BTreeMap<String, Cell>,
    /// Nets whose lowest validation loss is no better than predicting the
    /// training mean; they are never marked best except for their size.
    pub not_learned: Vec<String>,
    /// Per net, the seed whose minimum validation loss is closest to the
    /// mean over seeds: the run to ship as that net's reference checkpoint.
    pub representative: BTreeMap<String, u64>,
    pub paper_table: &'static str,
    pub runs: Vec<TrainingResult>,
    /// Table 3: the trained nets driving closed loop, if the plan asked for it.
    pub closed_loop: Option<super::closed::Table3>,
}

pub fn execute(plan: &Plan) -> Result<Outcome> {
    if plan.models.is_empty() || plan.seeds.is_empty() {
        bail!("nothing to compare: give at least one model and one seed");
    }
    std::fs::create_dir_all(&plan.out).with_context(|| format!("creating {}", plan.out.display()))?;
    if plan.report_only {
        return report_only(plan);
    }
    let total = plan.models.len() * plan.seeds.len();
    let mut runs = Vec::new();
    let mut held = 0;
    let mut k = 0;
    for &seed in &plan.seeds {
        for &m in &plan.models {
            k += 1;
            if plan.shard.is_some_and(|s| !s.takes(plan.first_index + k - 1)) {
                continue;
            }
            match train_or_reuse(plan, m, seed, k, total)? {
                Step::Done(r) => runs.push(*r),
                Step::Held => held += 1,
                Step::Interrupted => return Ok(Outcome::Interrupted),
            }
        }
    }
    if plan.shard.is_some() {
        // A shard also drives its finished runs for Table 3: each drive is
        // cached per run (closed::table), so the final run without --shard
        // only reads them, and the closed loop is spread like the trainings.
        if let Some(p) = &plan.closed_loop {
            let order: Vec<String> = plan.models.iter().map(|m| m.name().to_string()).collect();
            if super::closed::table(&plan.out, &runs, &order, p, plan.device, &plan.interrupt, plan.progress)?.is_none() {
                return Ok(Outcome::Interrupted);
            }
        }
        return Ok(Outcome::Shard { trained: runs.len(), of: total, held });
    }
    let mut report = build(plan, runs);
    if let Some(p) = &plan.closed_loop {
        match super::closed::table(&plan.out, &report.runs, &report.models, p, plan.device, &plan.interrupt, plan.progress)? {
            Some(t) => report.closed_loop = Some(t),
            None => return Ok(Outcome::Interrupted),
        }
    }
    write(plan, &report)?;
    Ok(Outcome::Report(report))
}

/// `--report`: reads every training and drive, and writes the report only
/// if all are done.
fn report_only(plan: &Plan) -> Result<Outcome> {
    let mut runs = Vec::new();
    let mut missing = Vec::new();
    for &seed in &plan.seeds {
        for &m in &plan.models {
            match report_state(plan, m, seed)? {
                Ok(r) => runs.push(r),
                Err(why) => missing.push(format!("{}: {why}", training_dir(&plan.out, m, seed).display())),
            }
        }
    }
    let mut report = build(plan, runs);
    if let Some(p) = &plan.closed_loop {
        missing.extend(super::closed::missing_drives(&plan.out, &report.runs, p)?);
        if missing.is_empty() {
            report.closed_loop = super::closed::table(&plan.out, &report.runs, &report.models, p, plan.device, &plan.interrupt, plan.progress)?;
        }
    }
    if !missing.is_empty() {
        return Ok(Outcome::Missing(missing));
    }
    write(plan, &report)?;
    Ok(Outcome::Report(report))
}

fn build(plan: &Plan, runs: Vec<TrainingResult>) -> Report {
    let names: Vec<String> = plan.models.iter().map(|m| m.name().to_string()).collect();
    let of = |name: &str| -> Vec<&TrainingResult> { runs.iter().filter(|r| r.model == name).collect() };
    let mean_baseline_loss: BTreeMap<String, Cell> =
        names.iter().map(|n| (n.clone(), cell(&of(n).iter().map(|r| Some(r.mean_baseline_loss)).collect::<Vec<_>>()))).collect();
    let table: BTreeMap<String, BTreeMap<String, Cell>> = METRICS
        .iter()
        .map(|m| (m.key.to_string(), names.iter().map(|n| (n.clone(), cell(&of(n).iter().map(|r| (m.get)(r)).collect::<Vec<_>>()))).collect()))
        .collect();
    // A net whose lowest validation loss never beat predicting the training
    // mean has not learned: its "epoch of the minimum" (often 1) and rates
    // would otherwise win their rows.
    let not_learned: Vec<String> = names
        .iter()
        .filter(|n| matches!((table["min_loss"][*n].mean, mean_baseline_loss[*n].mean), (l @ Some(_), Some(b)) if !metrics::beat_the_mean(l, b)))
        .cloned()
        .collect();
    let mut best = BTreeMap::new();
    if names.len() > 1 {
        for (key, cells) in &table {
            let eligible = |n: &String| key == "params" || !not_learned.contains(n);
            if let Some((n, _)) = cells.iter().filter(|(n, _)| eligible(n)).filter_map(|(n, c)| c.mean.map(|v| (n, v))).min_by(|a, b| a.1.total_cmp(&b.1)) {
                best.insert(key.clone(), n.clone());
            }
        }
    }
    let representative = names
        .iter()
        .filter_map(|n| {
            let mean = table["min_loss"][n].mean?;
            let closest = of(n).into_iter().filter_map(|r| Some((r.seed, (r.conv.min_loss? - mean).abs()))).min_by(|a, b| a.1.total_cmp(&b.1))?;
            Some((n.clone(), closest.0))
        })
        .collect();
    let b = &plan.base;
    Report {
        command: plan.command.clone(),
        sparse: b.data.sparse,
        epochs: b.train.epochs,
        seeds: plan.seeds.clone(),
        models: names,
        data: b.data_path.as_ref().map_or_else(
            || format!("the built-in {} data set", if b.data.builtin == crate::runs::config::Builtin::Large { "large" } else { "default" }),
            |p| p.display().to_string(),
        ),
        samples_per_epoch: match b.data.samples_per_epoch {
            Some(n) => format!("{n} samples"),
            None => format!("{}% of the pool", b.data.epoch_fraction * 100.0),
        },
        table,
        best,
        mean_baseline_loss,
        not_learned,
        representative,
        paper_table: if b.data.sparse.is_some() { "Table 2 (sparse sampling, 10%)" } else { "Table 1 (full sampling)" },
        runs,
        closed_loop: None,
    }
}

fn write(plan: &Plan, r: &Report) -> Result<()> {
    write_atomic(&plan.out.join("report.md"), render_markdown(r).as_bytes())?;
    write_atomic(&plan.out.join("report.json"), (serde_json::to_string_pretty(r)? + "\n").as_bytes())?;
    let names: Vec<String> = r.runs.iter().map(|x| if plan.seeds.len() > 1 { format!("{} seed {}", x.model, x.seed) } else { x.model.clone() }).collect();
    let curves: Vec<Curve> = r
        .runs
        .iter()
        .zip(&names)
        .map(|(x, n)| Curve {
            name: n,
            points: x.val_losses.iter().enumerate().map(|(i, l)| ((i + 1) as f64, *l)).collect(),
            dashed: x.seed != plan.seeds[0],
        })
        .collect();
    loss_plot(&plan.out.join("loss"), &format!("validation loss by epoch: {}", r.paper_table), &curves)
}

#[cfg(test)]
mod tests {
    use super::*;


    fn fake(model: &str, params: usize, losses: &[f64]) -> TrainingResult {
        TrainingResult {
            model: model.into(),
            seed: 1,
            dir: String::new(),
            reused: true,
            conv: metrics::paper(losses, 2.0),
            authors: metrics::authors(losses),
            params,
            mean_baseline_loss: 0.003,
            samples_per_s: 1.0,
            wall_s: 1.0,
            train_runs: 1,
            val_runs: 1,
            train_pool: 1,
            val_samples: 1,
            val_losses: losses.to_vec(),
            epochs_trained: losses.len(),
            stopped: String::new(),
        }
    }

    fn test_plan(models: Vec<ModelKind>, seeds: Vec<u64>) -> Plan {
        Plan {
            models,
            seeds,
            base: Experiment { model: ModelKind::Fcn, train: Default::default(), data: Default::default(), data_path: None, val_data_path: None, extra_train_data: Vec::new(), init_from: None },
            out: PathBuf::new(),
            device: DeviceKind::Flex,
            interrupt: Arc::new(AtomicBool::new(false)),
            progress: false,
            command: String::new(),
            closed_loop: None,
            shard: None,
            first_index: 0,
            report_only: false,
        }
    }

    #[test]
    fn the_protocol_line_gives_the_range_when_the_seeds_splits_differ() {
        let plan = test_plan(vec![ModelKind::Fcn], vec![1, 2]);
        let runs = vec![
            TrainingResult { seed: 1, val_samples: 942, ..fake("fcn", 10, &[0.009, 0.002]) },
            TrainingResult { seed: 2, val_samples: 895, ..fake("fcn", 10, &[0.009, 0.002]) },
        ];
        let md = render_markdown(&build(&plan, runs));
        assert!(md.contains("1 validation runs (895-942 validation samples)"), "{md}");
        assert!(md.contains("1 training runs (1 windows with flips in the pool)"), "{md}");
    }

    #[test]
    fn the_representative_seed_is_the_one_closest_to_the_mean() {
        let plan = test_plan(vec![ModelKind::Fcn], vec![1, 2, 3]);
        // Minimum losses 0.001, 0.002 and 0.006: the mean is 0.003, closest is seed 2's.
        let runs: Vec<TrainingResult> = [(1, 0.001), (2, 0.002), (3, 0.006)]
            .into_iter()
            .map(|(seed, l)| TrainingResult { seed, ..fake("fcn", 10, &[0.009, l, 0.01]) })
            .collect();
        let r = build(&plan, runs);
        assert_eq!(r.representative["fcn"], 2);
        assert!(render_markdown(&r).contains("fcn seed 2"));
    }

    #[test]
    fn a_net_that_never_beats_the_mean_is_not_marked_best() {
        let plan = test_plan(vec![ModelKind::Fcn, ModelKind::Nvidia], vec![1]);
        // nvidia's loss only rises from epoch 1 and stays above the mean predictor's 0.003;
        // fcn's falls below it and bottoms out at epoch 4.
        let runs = vec![fake("fcn", 10, &[0.009, 0.005, 0.002, 0.001, 0.0015, 0.0012]), fake("nvidia", 20, &[0.008, 0.009, 0.0095, 0.01, 0.011, 0.012])];
        let r = build(&plan, runs);
        assert_eq!(r.not_learned, vec!["nvidia".to_string()]);
        assert_eq!(r.table["epochs"]["nvidia"].mean, Some(1.0));
        assert_eq!(r.best["epochs"], "fcn", "epoch 1 of a net that never learned is not the fastest convergence");
        assert_eq!(r.best["min_loss"], "fcn");
        assert_eq!(r.best["params"], "fcn");
        assert!(render_text(&r).contains("nvidia never beat predicting the training mean"));
        assert!(render_markdown(&r).contains("nvidia never beat predicting the training mean"));
        // Once both learn, the plain lowest figure wins again.
        let runs = vec![fake("fcn", 30, &[0.009, 0.005, 0.002, 0.001, 0.0015, 0.0012]), fake("nvidia", 20, &[0.008, 0.002, 0.0019, 0.0021, 0.0022, 0.0023])];
        let r = build(&plan, runs);
        assert!(r.not_learned.is_empty());
        assert_eq!((r.best["epochs"].as_str(), r.best["params"].as_str()), ("nvidia", "nvidia"));
        assert!(!render_text(&r).contains("never beat"));
    }

    #[test]
    fn epochs_to_the_minimum_leave_out_the_seeds_that_never_learned() {
        use crate::eval::claims::{check, Verdict};
        let plan = test_plan(vec![ModelKind::Frfcn, ModelKind::Nvidia], vec![1, 2, 3]);
        // F-RFCN's minimum comes at epoch 2 at every seed; Nvidia*'s at 4 and 5 at
        // seeds 2 and 3, but at seed 1 it never gets below the mean predictor's 0.003,
        // so its "minimum" there (epoch 1) must not count as fast convergence.
        let frfcn = |seed| TrainingResult { seed, ..fake("frfcn", 10, &[0.004, 0.001, 0.002, 0.002, 0.002]) };
        let nv = |seed, l: &[f64]| TrainingResult { seed, ..fake("nvidia", 20, l) };
        let runs = vec![
            frfcn(1),
            frfcn(2),
            frfcn(3),
            nv(1, &[0.004, 0.005, 0.005, 0.005, 0.005]),
            nv(2, &[0.009, 0.008, 0.007, 0.002, 0.003]),
            nv(3, &[0.009, 0.008, 0.007, 0.006, 0.002]),
        ];
        let claims = check(Some(&build(&plan, runs.clone())), None);
        let c = claims.iter().find(|c| c.claim.contains("fewer epochs")).expect("the epochs claim");
        assert!(c.here.contains("Nvidia* 4.5 ± 0.7 (3 and 2 seeds)"), "{}", c.here);
        assert_eq!(c.note, "Nvidia* never beat predicting the training mean at seed 1, left out");
        assert!(c.test.is_some(), "3 and 2 seeds still give a (Welch) t");
        // Under sparse sampling the ratio uses the kept seeds only: 4.5 / 2 = 2.2x.
        let claims = check(None, Some(&build(&plan, runs.clone())));
        let c = claims.iter().find(|c| c.claim.contains("order of magnitude")).expect("the sparse epochs claim");
        assert!(c.note.starts_with("Nvidia* / F-RFCN epochs: 2.2x"), "{}", c.note);
        // With no seed left for Nvidia*, there is nothing to compare.
        let runs: Vec<_> = runs.into_iter().take(3).chain([1, 2, 3].map(|s| nv(s, &[0.004, 0.005, 0.005, 0.005, 0.005]))).collect();
        let claims = check(Some(&build(&plan, runs)), None);
        let c = claims.iter().find(|c| c.claim.contains("fewer epochs")).unwrap();
        assert_eq!((c.verdict, c.t), (Verdict::NotDistinguishable, None));
        assert!(c.here.contains("Nvidia* missing (3 and 0 seeds)") && c.note.contains("at seed 1, 2, 3, left out"), "{c:?}");
    }
}
