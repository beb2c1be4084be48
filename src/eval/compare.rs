//! `drive eval`: the paper's experiment. Every named net is trained under
//! one protocol (same data, split, epochs and seeds) into OUT/NET/seedK, and
//! the convergence figures are laid out as the paper's Tables 1 and 2. Runs
//! already in OUT are reused (finished) or resumed (interrupted), so an
//! interrupted eval picks up where it stopped.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::device::DeviceKind;
use crate::fsutil::write_atomic;
use crate::models::ModelKind;
use crate::train::config::Experiment;
use crate::train::metrics::{self, Convergence};
use crate::train::plot::{Curve, loss_plot};
use crate::train::run::{self, EpochRow, Options, Summary};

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
}

/// One finished training run, cut to the plan's epochs.
#[derive(Clone, Debug, Serialize)]
pub struct RunResult {
    pub model: String,
    pub seed: u64,
    pub dir: String,
    pub reused: bool,
    pub conv: Convergence,
    pub authors: Convergence,
    pub params: usize,
    pub mean_baseline_loss: f64,
    pub samples_per_s: f64,
    pub wall_s: f64,
    pub train_runs: usize,
    pub val_runs: usize,
    pub train_pool: usize,
    pub val_samples: usize,
    pub val_losses: Vec<f64>,
    /// Epochs trained, and why training ended there.
    #[serde(default)]
    pub epochs_trained: usize,
    #[serde(default)]
    pub stopped: String,
}

/// A table row: how to read one figure off a run.
struct Metric {
    key: &'static str,
    label: &'static str,
    digits: usize,
    get: fn(&RunResult) -> Option<f64>,
}

const METRICS: &[Metric] = &[
    Metric { key: "r", label: "r", digits: 3, get: |r| r.conv.r },
    Metric { key: "r_div", label: "r_div", digits: 3, get: |r| r.conv.r_div },
    Metric { key: "sigma_r", label: "sigma_r", digits: 3, get: |r| r.conv.sigma_r },
    Metric { key: "sigma_r_div", label: "sigma_r,div", digits: 3, get: |r| r.conv.sigma_r_div },
    Metric { key: "min_loss", label: "min l", digits: 5, get: |r| r.conv.min_loss },
    Metric { key: "epochs", label: "epochs", digits: 0, get: |r| r.conv.min_epoch.map(|e| e as f64) },
    Metric { key: "params", label: "parameters", digits: 0, get: |r| Some(r.params as f64) },
];

/// The paper's figures (real RC-car data), for the report: FCN, SqueezeFCN, F-RFCN, Nvidia*.
const PAPER_FULL: [[f64; 4]; 6] = [
    [0.972, 0.974, 0.975, 0.984],
    [1.009, 1.015, 1.029, 1.014],
    [1.018, 1.020, 1.124, 1.014],
    [1.037, 1.055, 1.024, 1.024],
    [0.0061, 0.0062, 0.0064, 0.0076],
    [102.0, 102.0, 89.0, 96.0],
];
const PAPER_SPARSE: [[f64; 4]; 6] = [
    [0.985, 0.979, 0.825, 0.988],
    [1.048, 1.051, 1.008, 1.007],
    [1.032, 1.026, 1.096, 1.033],
    [1.136, 1.120, 1.019, 1.037],
    [0.013, 0.009, 0.0077, 0.009],
    [310.0, 229.0, 24.0, 233.0],
];

fn run_dir(out: &Path, model: ModelKind, seed: u64) -> PathBuf {
    out.join(model.name()).join(format!("seed{seed}"))
}

/// Whether a saved run can be reused or resumed: the same setup, except
/// that the epoch cap and the patience may change.
fn same_setup(a: &Experiment, b: &Experiment) -> bool {
    let mut a = a.clone();
    a.train.epochs = b.train.epochs;
    a.train.patience = b.train.patience;
    &a == b
}

/// The settings in which two setups differ (epochs aside), as `name: old -> new`.
fn differences(old: &Experiment, new: &Experiment) -> Vec<String> {
    let flat = |e: &Experiment| -> Vec<(String, String)> {
        let v = serde_json::to_value(e).unwrap_or_default();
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
fn train_or_reuse(plan: &Plan, model: ModelKind, seed: u64, k: usize, total: usize) -> Result<Option<RunResult>> {
    let mut exp = plan.base.clone();
    exp.model = model;
    exp.train.seed = seed;
    let epochs = exp.train.epochs;
    let dir = run_dir(&plan.out, model, seed);
    let saved = run::saved_progress(&dir)?;
    let (resume, reused) = match &saved {
        None => (false, false),
        Some((old, history, partial)) => {
            if !same_setup(old, &exp) {
                bail!(
                    "{} holds a {} run set up differently from this eval ({}): give another --out, or remove that folder",
                    dir.display(),
                    old.model,
                    differences(old, &exp).join(", ")
                );
            }
            let done = (history.len() >= epochs || run::out_of_patience(history, exp.train.patience).is_some()) && !partial;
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
        let s = run::train(&opts)?;
        if s.interrupted || plan.interrupt.load(Ordering::SeqCst) {
            return Ok(None);
        }
    }
    let summary: Summary = serde_json::from_str(
        &std::fs::read_to_string(dir.join("summary.json")).with_context(|| format!("reading {}/summary.json", dir.display()))?,
    )
    .with_context(|| format!("parsing {}/summary.json", dir.display()))?;
    let (_, history, _) = run::saved_progress(&dir)?.with_context(|| format!("{}: no training state", dir.display()))?;
    let rows: Vec<&EpochRow> = history.iter().take(epochs).collect();
    let losses: Vec<f64> = rows.iter().map(|r| r.val_loss).collect();
    let samples: usize = rows.iter().map(|r| r.samples).sum();
    let secs: f64 = rows.iter().map(|r| r.samples as f64 / r.samples_per_s.max(1e-12)).sum();
    Ok(Some(RunResult {
        model: model.name().to_string(),
        seed,
        dir: dir.display().to_string(),
        reused,
        conv: metrics::paper(&losses, exp.train.rate_start_k),
        authors: metrics::authors(&losses),
        params: summary.params,
        mean_baseline_loss: summary.mean_baseline_loss,
        samples_per_s: samples as f64 / secs.max(1e-9),
        wall_s: rows.iter().map(|r| r.wall_s).sum(),
        train_runs: summary.train_runs,
        val_runs: summary.val_runs,
        train_pool: summary.train_pool,
        val_samples: summary.val_samples,
        epochs_trained: losses.len(),
        stopped: summary.stopped.clone(),
        val_losses: losses,
    }))
}

/// Mean and sample standard deviation of the figures that exist, and how many do.
#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    pub mean: Option<f64>,
    pub std: Option<f64>,
    pub n: usize,
    pub of: usize,
}

pub fn cell(values: &[Option<f64>]) -> Cell {
    let v: Vec<f64> = values.iter().flatten().copied().filter(|x| x.is_finite()).collect();
    let n = v.len();
    let mean = (n > 0).then(|| v.iter().sum::<f64>() / n as f64);
    let std = (n > 1).then(|| {
        let m = mean.unwrap_or(0.0);
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    });
    Cell { mean, std, n, of: values.len() }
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
    pub paper_table: &'static str,
    pub runs: Vec<RunResult>,
    /// Table 3: the trained nets driving closed loop, if the plan asked for it.
    pub closed_loop: Option<super::closed::Table3>,
}

pub fn run(plan: &Plan) -> Result<Option<Report>> {
    if plan.models.is_empty() || plan.seeds.is_empty() {
        bail!("nothing to compare: give at least one model and one seed");
    }
    std::fs::create_dir_all(&plan.out).with_context(|| format!("creating {}", plan.out.display()))?;
    let total = plan.models.len() * plan.seeds.len();
    let mut runs = Vec::new();
    let mut k = 0;
    for &seed in &plan.seeds {
        for &m in &plan.models {
            k += 1;
            match train_or_reuse(plan, m, seed, k, total)? {
                Some(r) => runs.push(r),
                None => return Ok(None),
            }
        }
    }
    let mut report = build(plan, runs);
    if let Some(p) = &plan.closed_loop {
        match super::closed::table(&plan.out, &report.runs, &report.models, p, plan.device, &plan.interrupt, plan.progress)? {
            Some(t) => report.closed_loop = Some(t),
            None => return Ok(None),
        }
    }
    write(plan, &report)?;
    Ok(Some(report))
}

fn build(plan: &Plan, runs: Vec<RunResult>) -> Report {
    let names: Vec<String> = plan.models.iter().map(|m| m.name().to_string()).collect();
    let of = |name: &str| -> Vec<&RunResult> { runs.iter().filter(|r| r.model == name).collect() };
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
        .filter(|n| matches!((table["min_loss"][*n].mean, mean_baseline_loss[*n].mean), (Some(l), Some(b)) if l >= b))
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
    let b = &plan.base;
    Report {
        command: plan.command.clone(),
        sparse: b.data.sparse,
        epochs: b.train.epochs,
        seeds: plan.seeds.clone(),
        models: names,
        data: b.data_path.as_ref().map_or("the built-in default data".into(), |p| p.display().to_string()),
        samples_per_epoch: match b.data.samples_per_epoch {
            Some(n) => format!("{n} samples"),
            None => format!("{}% of the pool", b.data.epoch_fraction * 100.0),
        },
        table,
        best,
        mean_baseline_loss,
        not_learned,
        paper_table: if b.data.sparse.is_some() { "Table 2 (sparse sampling, 10%)" } else { "Table 1 (full sampling)" },
        runs,
        closed_loop: None,
    }
}

/// A cell times `scale`, with `digits` decimals and a unit after each figure.
pub fn fmt_scaled(c: &Cell, scale: f64, digits: usize, unit: &str) -> String {
    let Some(m) = c.mean else { return "missing".into() };
    let mut s = format!("{:.digits$}{unit}", m * scale);
    if let Some(sd) = c.std {
        let _ = write!(s, " ± {:.digits$}{unit}", sd * scale);
    }
    if c.n < c.of {
        let _ = write!(s, " ({}/{})", c.n, c.of);
    }
    s
}

fn fmt_cell(c: &Cell, digits: usize) -> String {
    let Some(m) = c.mean else { return "missing".into() };
    let mut s = format!("{m:.digits$}");
    if let Some(sd) = c.std {
        let _ = write!(s, " ± {sd:.digits$}");
    }
    if c.n < c.of {
        let _ = write!(s, " ({}/{})", c.n, c.of);
    }
    s
}

fn paper_column(name: &str) -> Option<usize> {
    ["fcn", "squeezefcn", "frfcn", "nvidia"].iter().position(|n| *n == name)
}

/// Row `m` of the report as formatted cells in model order, with the best one flagged.
fn row(r: &Report, m: &Metric) -> Vec<(String, bool)> {
    let best = r.best.get(m.key);
    r.models
        .iter()
        .map(|n| {
            let v = r.table.get(m.key).and_then(|t| t.get(n)).map_or("missing".to_string(), |c| fmt_cell(c, m.digits));
            (v, best == Some(n))
        })
        .collect()
}

/// The paper's figure for row `i` (the first six metrics) of net `n`, formatted.
fn paper_cell(r: &Report, i: usize, n: &str) -> String {
    let paper = if r.sparse.is_some() { &PAPER_SPARSE } else { &PAPER_FULL };
    let digits = match i {
        4 => 4,
        5 => 0,
        _ => 3,
    };
    paper_column(n).map_or("-".to_string(), |c| format!("{:.digits$}", paper[i][c]))
}

fn baseline_row(r: &Report) -> Vec<String> {
    r.models.iter().map(|n| r.mean_baseline_loss.get(n).map_or("missing".into(), |c| fmt_cell(c, 5))).collect()
}

fn not_learned_line(r: &Report) -> Option<String> {
    if r.not_learned.is_empty() {
        return None;
    }
    Some(format!(
        "{} never beat predicting the training mean (min l >= mean-pred. l): no learning to measure, so its epochs and rates are not marked best; train longer or on more data",
        r.not_learned.join(", ")
    ))
}

/// The comparison as plain text for the terminal; `*` marks the best (lowest) figure.
pub fn render_text(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\n{}: {} epochs of {}, seed(s) {}, on {}{}",
        r.paper_table,
        r.epochs,
        r.samples_per_epoch,
        r.seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(","),
        r.data,
        r.sparse.map_or(String::new(), |f| format!(", sparse {f}"))
    );
    let w = 22;
    let _ = write!(s, "  {:<14}", "");
    for n in &r.models {
        let _ = write!(s, " {n:>w$}");
    }
    s.push('\n');
    for m in METRICS {
        let _ = write!(s, "  {:<14}", m.label);
        for (v, best) in row(r, m) {
            let v = if best { format!("{v}*") } else { v };
            let _ = write!(s, " {v:>w$}");
        }
        s.push('\n');
    }
    let _ = write!(s, "  {:<14}", "mean-pred. l");
    for v in baseline_row(r) {
        let _ = write!(s, " {v:>w$}");
    }
    s.push('\n');
    if let Some(w) = not_learned_line(r) {
        let _ = writeln!(s, "  ! {w}");
    }
    let _ = writeln!(s, "  * lowest (best) figure. The paper's {} on real data:", r.paper_table);
    for (i, m) in METRICS.iter().take(6).enumerate() {
        let _ = write!(s, "  {:<14}", m.label);
        for n in &r.models {
            let _ = write!(s, " {:>w$}", paper_cell(r, i, n));
        }
        s.push('\n');
    }
    if let Some(t) = &r.closed_loop {
        s.push_str(&super::closed::render_text(t));
    }
    s
}

/// The comparison as Markdown, the best figure of each row in bold.
pub fn render_markdown(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# drive eval: {}\n", r.paper_table);
    let _ = writeln!(s, "Command: `{}`\n", r.command);
    let first = r.runs.first();
    let _ = writeln!(
        s,
        "Protocol: {} epochs of {} each, seed(s) {}, data: {}{}. {} training runs ({} windows with flips in the pool), {} validation runs ({} validation samples). \
         Rates follow the paper's section 6.1 (docs/train.md): r and sigma_r from the first epoch s with l_s <= 2 l* to the minimum, r_div and sigma_r,div after it.\n",
        r.epochs,
        r.samples_per_epoch,
        r.seeds.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", "),
        r.data,
        r.sparse.map_or(String::new(), |f| format!(", sparse sampling {f} (a fixed {}% of the training windows)", f * 100.0)),
        first.map_or(0, |x| x.train_runs),
        first.map_or(0, |x| x.train_pool),
        first.map_or(0, |x| x.val_runs),
        first.map_or(0, |x| x.val_samples),
    );
    let _ = writeln!(s, "| | {} |", r.models.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(r.models.len()));
    for m in METRICS {
        let vals: Vec<String> = row(r, m).into_iter().map(|(v, best)| if best { format!("**{v}**") } else { v }).collect();
        let _ = writeln!(s, "| {} | {} |", m.label, vals.join(" | "));
    }
    let _ = writeln!(s, "| mean-prediction l | {} |", baseline_row(r).join(" | "));
    if let Some(w) = not_learned_line(r) {
        let _ = writeln!(s, "\n**{w}**");
    }
    let _ = writeln!(s, "\nBold: the lowest figure of the row (lower is better for all of them). With several seeds: mean ± sample standard deviation; \"(k/n)\": only k of n seeds had that figure (a rate is missing when there are too few epochs before or after the minimum). \"mean-prediction l\" is the validation loss of always predicting the training mean.\n");
    let _ = writeln!(s, "The paper's {} (real RC-car data, 1.4 TB):\n", r.paper_table);
    let _ = writeln!(s, "| | {} |", r.models.join(" | "));
    let _ = writeln!(s, "|---|{}", "---:|".repeat(r.models.len()));
    for (i, m) in METRICS.iter().take(6).enumerate() {
        let vals: Vec<String> = r.models.iter().map(|n| paper_cell(r, i, n)).collect();
        let _ = writeln!(s, "| {} | {} |", m.label, vals.join(" | "));
    }
    if let Some(t) = &r.closed_loop {
        let _ = writeln!(s, "\n## Table 3: closed loop\n\n{}", super::closed::render_markdown(t));
    }
    let _ = writeln!(s, "\n![validation loss by epoch](loss.png)\n\n## Runs\n");
    let _ = writeln!(s, "| net | seed | folder | epochs | stopped by | wall time | training samples/s | reused |");
    let _ = writeln!(s, "|---|---:|---|---:|---|---:|---:|---|");
    for x in &r.runs {
        let _ = writeln!(
            s,
            "| {} | {} | `{}` | {} | {} | {:.1} min | {:.1} | {} |",
            x.model,
            x.seed,
            x.dir,
            x.epochs_trained,
            if x.stopped.is_empty() { "-" } else { &x.stopped },
            x.wall_s / 60.0,
            x.samples_per_s,
            if x.reused { "yes" } else { "no" }
        );
    }
    s
}

/// The report of `drive eval --tables`: the claims' verdicts first, then
/// the full-sampling report (Tables 1 and 3) and the sparse one (Table 2),
/// their headings one level down and their plots linked in their folders.
pub fn render_tables_markdown(command: &str, full: &Report, sparse: &Report, claims: &[super::claims::Claim]) -> String {
    let demote = |md: String, dir: &str| -> String {
        md.lines()
            .filter(|l| !l.starts_with("Command: "))
            .map(|l| if l.starts_with('#') { format!("#{l}") } else { l.replace("](loss.png)", &format!("]({dir}/loss.png)")) })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let mut s = String::new();
    let _ = writeln!(s, "# drive eval: the paper's Tables 1, 2 and 3\n\nCommand: `{command}`\n\n## The paper's claims\n");
    s.push_str(&super::claims::render_markdown(claims));
    let _ = writeln!(s, "\n{}\n\n{}", demote(render_markdown(full), "full"), demote(render_markdown(sparse), "sparse"));
    s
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

    #[test]
    fn cells_average_what_exists_and_say_how_much_does() {
        // Hand-computed: mean of 1, 2, 4 = 7/3; sample variance = ((4/3)^2 + (1/3)^2 + (5/3)^2) / 2 = 7/3.
        let c = cell(&[Some(1.0), None, Some(2.0), Some(4.0)]);
        assert!((c.mean.unwrap() - 7.0 / 3.0).abs() < 1e-12);
        assert!((c.std.unwrap() - (7.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!((c.n, c.of), (3, 4));
        assert_eq!(fmt_cell(&c, 2), "2.33 ± 1.53 (3/4)");
        let one = cell(&[Some(0.5)]);
        assert_eq!((one.std, fmt_cell(&one, 3)), (None, "0.500".to_string()));
        assert_eq!(fmt_cell(&cell(&[None, None]), 3), "missing");
    }

    fn fake(model: &str, params: usize, losses: &[f64]) -> RunResult {
        RunResult {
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

    #[test]
    fn a_net_that_never_beats_the_mean_is_not_marked_best() {
        let plan = Plan {
            models: vec![ModelKind::Fcn, ModelKind::Nvidia],
            seeds: vec![1],
            base: Experiment { model: ModelKind::Fcn, train: Default::default(), data: Default::default(), data_path: None, val_data_path: None },
            out: PathBuf::new(),
            device: DeviceKind::Flex,
            interrupt: Arc::new(AtomicBool::new(false)),
            progress: false,
            command: String::new(),
            closed_loop: None,
        };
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
}
