//! `drive eval --checkpoint`: how far one trained net's predictions are from
//! what the driver did, on runs it was not trained on, next to the trivial
//! baseline of always predicting the training mean (without it an RMSE
//! means little). Optionally a Donkeycar-style "tubplot" of one run.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, bail};
use burn::module::Module;
use serde::Serialize;

use crate::checkpoint;
use crate::device::DeviceKind;
use crate::fsutil::write_atomic;
use crate::plan::batch::Inference;
use crate::runs::config::DataConfig;
use crate::runs::dataset::{Dataset, Sample, find_runs};
use crate::runs::loader::Loader;
use crate::sim;
use crate::topics::TopicMap;
use crate::train::config::Experiment;
use crate::train::trainer::open_data;

pub struct Options {
    pub checkpoint: PathBuf,
    pub data: Option<PathBuf>,
    pub topics: Option<PathBuf>,
    pub max_windows: usize,
    pub plot: Option<PathBuf>,
    pub device: DeviceKind,
    pub progress: bool,
}

/// Errors of one output step on the training scale (0..1; see [`Units`]).
#[derive(Clone, Debug, Serialize)]
pub struct StepErr {
    pub step: usize,
    pub rmse_steering: f64,
    pub mae_steering: f64,
    pub rmse_motor: f64,
    pub mae_motor: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Errors {
    /// MSE over all 12 x 2 outputs (the training loss).
    pub mse: f64,
    pub step0: StepErr,
    pub per_step: Vec<StepErr>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub checkpoint: String,
    pub model: String,
    pub params: usize,
    pub data: String,
    /// Which runs count as held out, and why.
    pub held_out: String,
    pub runs: Vec<String>,
    pub windows: usize,
    pub net: Errors,
    pub mean_baseline: Errors,
    pub baseline_from: String,
    /// The topic map's controls, whose ranges turn the 0..1 errors above
    /// into the recording's own units (radians, m/s, 0..99, ...).
    pub steering: Units,
    pub motor: Units,
    /// Seconds between the prediction steps (the windows' step of the checkpoint's training).
    pub step_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Units {
    /// `field` of `topic`, as the topic map names it.
    pub what: String,
    pub min: f64,
    pub max: f64,
}

impl Units {
    fn of(c: &crate::topics::ControlTopic) -> Self {
        Units { what: format!("{} of {}", c.field, c.topic), min: c.min, max: c.max }
    }
    /// An error on the 0..1 training scale, in recorded units.
    pub fn span(&self) -> f64 {
        self.max - self.min
    }
    /// A 0..1 value in recorded units.
    pub fn value(&self, v: f64) -> f64 {
        self.min + v * self.span()
    }
}

fn resolve_data(p: Option<&PathBuf>, builtin: crate::runs::config::Builtin, progress: bool) -> Result<PathBuf> {
    match p {
        Some(p) => Ok(p.clone()),
        None => sim::cache::builtin_dataset(builtin, progress),
    }
}

fn same_path(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}



/// Accumulates squared and absolute errors per output.
struct ErrorSums {
    se: Vec<f64>,
    ae: Vec<f64>,
    rows: usize,
}

impl ErrorSums {
    fn new(n: usize) -> Self {
        Self { se: vec![0.0; n], ae: vec![0.0; n], rows: 0 }
    }
    fn add(&mut self, pred: &[f32], want: &[f32]) {
        for (i, (p, w)) in pred.iter().zip(want).enumerate() {
            let d = (*p - *w) as f64;
            self.se[i] += d * d;
            self.ae[i] += d.abs();
        }
        self.rows += 1;
    }
    fn errors(&self) -> Errors {
        let r = self.rows.max(1) as f64;
        let per_step: Vec<StepErr> = (0..self.se.len() / 2)
            .map(|j| StepErr {
                step: j,
                rmse_steering: (self.se[2 * j] / r).sqrt(),
                mae_steering: self.ae[2 * j] / r,
                rmse_motor: (self.se[2 * j + 1] / r).sqrt(),
                mae_motor: self.ae[2 * j + 1] / r,
            })
            .collect();
        Errors { mse: self.se.iter().sum::<f64>() / (r * self.se.len() as f64), step0: per_step[0].clone(), per_step }
    }
}

fn predict(inference: &mut Inference, loader: &Loader, samples: &[Sample], pb: &indicatif::ProgressBar) -> Result<Vec<(Sample, Vec<f32>)>> {
    let steps = loader.steps();
    let mut out = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(32) {
        let b = loader.batch(chunk);
        for (s, why) in &b.skipped {
            pb.suspend(|| eprintln!("drive: warning: skipped window (run {}, frame {}): {why}", s.run, s.end));
        }
        if b.is_empty() {
            continue;
        }
        let kept = b.samples.clone();
        let p = inference.forward(b.x)?;
        for (i, s) in kept.into_iter().enumerate() {
            out.push((s, p[i * steps * 2..(i + 1) * steps * 2].to_vec()));
        }
        pb.inc(chunk.len() as u64);
    }
    Ok(out)
}

/// The windows a checkpoint is scored on, and the training mean it is compared with.
struct HeldOut {
    ds: Arc<Dataset>,
    /// Unmirrored held-out windows, in run order.
    held: Vec<Sample>,
    /// What they are, in words.
    what: String,
    mean: Vec<f64>,
    baseline_from: String,
}

/// The held-out windows of the checkpoint's own training split (whole
/// runs, time blocks or --val-data, as it was trained).
fn held_out_of_split(e: &Experiment, cfg: &DataConfig, map: &TopicMap, data: &Path, progress: bool) -> Result<HeldOut> {
    let exp = Experiment { data: cfg.clone(), ..e.clone() };
    let (_, ds, sp) = open_data(&exp, map, progress)?;
    if sp.held_out.is_empty() {
        bail!("{}: the training split holds nothing out to evaluate on ({})", data.display(), sp.describe);
    }
    let mean = ds.mean_targets(&sp.train_pool);
    let held: Vec<Sample> = sp.held_out.iter().copied().filter(|s| !s.flip).collect();
    let what = match (e.val_data_path.is_some(), sp.rule) {
        (true, _) => "the --val-data recordings",
        (false, crate::runs::config::SplitRule::Time) => "the held-out time blocks",
        _ => "the validation runs",
    };
    let what = format!("{what} of the checkpoint's training split (seed {}; {})", e.train.seed, sp.describe);
    Ok(HeldOut { ds, held, what, mean, baseline_from: "the training windows of that split".to_string() })
}

/// Every window of other data, beside the mean of the checkpoint's
/// training windows when they can be found.
fn held_out_of_other_data(trained: Option<&Experiment>, train_data: Option<&PathBuf>, cfg: &DataConfig, map: &TopicMap, data: &Path) -> Result<HeldOut> {
    let files = find_runs(data)?;
    if files.is_empty() {
        bail!("{}: no .mcap recordings found", data.display());
    }
    let ds = Arc::new(Dataset::open(&files, map, cfg)?);
    for (p, why) in &ds.rejected {
        eprintln!("drive: warning: skipping {}: {why}", p.display());
    }
    let all: Vec<u32> = (0..ds.runs.len() as u32).collect();
    let (mean, baseline_from) = match (trained, train_data) {
        (Some(e), Some(t)) if find_runs(t).is_ok_and(|f| !f.is_empty()) => {
            let exp = Experiment { data: cfg.clone(), ..e.clone() };
            let (_, tds, sp) = open_data(&exp, map, false)?;
            (tds.mean_targets(&sp.train_pool), format!("the checkpoint's training windows in {}", t.display()))
        }
        _ => (
            ds.mean_targets(&ds.samples_of(&all)),
            "these runs themselves (the checkpoint does not say what it was trained on; this baseline is optimistic)".to_string(),
        ),
    };
    let held = ds.samples_of(&all).into_iter().filter(|s| !s.flip).collect();
    Ok(HeldOut { ds, held, what: "every run in the data".to_string(), mean, baseline_from })
}

/// The held-out runs as the checkpoint names them (model.json's `scoring`),
/// with its saved training mean: only those runs are read or, for a
/// built-in set, synthesized, so scoring a net never rebuilds its training set.
fn held_out_saved(e: &Experiment, sc: &checkpoint::Scoring, runs: &checkpoint::HeldOutRuns, cfg: &DataConfig, map: &TopicMap, progress: bool) -> Result<(PathBuf, HeldOut)> {
    let (dir, files) = match runs {
        checkpoint::HeldOutRuns::Builtin { set, names } => {
            let dir = sim::cache::builtin_runs(*set, names, progress)?;
            let files = names.iter().map(|n| dir.join(n)).collect();
            (dir, files)
        }
        checkpoint::HeldOutRuns::Files { paths } => {
            for p in paths {
                if !p.exists() {
                    bail!("{}: the held-out recording {} the checkpoint names is not there; pass --data", e.data_path.as_ref().map_or("?".into(), |d| d.display().to_string()), p.display());
                }
            }
            let dir = paths.first().and_then(|p| p.parent()).map_or_else(|| PathBuf::from("."), Path::to_path_buf);
            (dir, paths.clone())
        }
    };
    let ds = Arc::new(Dataset::open(&files, map, cfg)?);
    for (p, why) in &ds.rejected {
        eprintln!("drive: warning: skipping {}: {why}", p.display());
    }
    let all: Vec<u32> = (0..ds.runs.len() as u32).collect();
    let held = ds.samples_of(&all).into_iter().filter(|s| !s.flip).collect();
    let what = if e.val_data_path.is_some() { "the --val-data recordings" } else { "the validation runs" };
    let what = format!("{what} of the checkpoint's training split (seed {}; {})", e.train.seed, sc.split);
    let h = HeldOut { ds, held, what, mean: sc.mean_targets.clone(), baseline_from: "the training windows of that split (their mean, saved in the checkpoint)".to_string() };
    Ok((dir, h))
}

/// Unmirrored windows one step apart (every third of a 30 Hz run's), thinned evenly to at most `max`.
fn one_per_step(ds: &Dataset, held: &[Sample], max: usize) -> Vec<Sample> {
    let mut samples: Vec<Sample> = Vec::new();
    for chunk in held.chunk_by(|a, b| a.run == b.run) {
        samples.extend(chunk.iter().step_by(ds.runs[chunk[0].run as usize].index.frames_per_step()).copied());
    }
    let max = max.max(1);
    if samples.len() > max {
        let k = samples.len() as f64 / max as f64;
        samples = (0..max).map(|i| samples[(i as f64 * k) as usize]).collect();
    }
    samples
}

/// The held-out windows by rebuilding the training split (a checkpoint
/// without saved scoring facts, or `--data` other than what it trained on).
fn slow_held_out(o: &Options, trained: Option<&Experiment>, scoring: Option<&checkpoint::Scoring>, cfg: &DataConfig, map: &TopicMap) -> Result<(PathBuf, HeldOut)> {
    // With --data other than the training data and a saved mean, the training data is not needed at all.
    let trained_on = trained.map(|e| e.data_path.clone().unwrap_or_else(|| sim::cache::builtin_dir(e.data.builtin)));
    let other = o.data.as_ref().filter(|d| scoring.is_some() && !trained_on.as_ref().is_some_and(|t| same_path(t, d)));
    let train_data = match (trained, other) {
        (Some(e), None) => Some(resolve_data(e.data_path.as_ref(), e.data.builtin, o.progress)?),
        _ => None,
    };
    let data = match (&o.data, &train_data) {
        (Some(d), _) => d.clone(),
        (None, Some(t)) => t.clone(),
        (None, None) => resolve_data(None, Default::default(), o.progress)?,
    };
    let mut h = match trained {
        Some(e) if train_data.as_ref().is_some_and(|t| same_path(t, &data)) => held_out_of_split(e, cfg, map, &data, o.progress)?,
        _ => held_out_of_other_data(trained, train_data.as_ref(), cfg, map, &data)?,
    };
    if let (Some(sc), Some(_)) = (scoring, other) {
        h.mean = sc.mean_targets.clone();
        h.baseline_from = "the checkpoint's training windows (their mean, saved in the checkpoint)".to_string();
    }
    Ok((data, h))
}

pub fn score(o: &Options) -> Result<Report> {
    let dev = o.device.device();
    let (net, meta) = checkpoint::load(&o.checkpoint, &dev)?;
    let net = net.valid();
    let trained = checkpoint::experiment(&o.checkpoint)?;
    let cfg: DataConfig = trained.as_ref().map_or_else(DataConfig::default, |e| DataConfig { samples_per_epoch: None, ..e.data.clone() });
    let map = match &o.topics {
        Some(p) => TopicMap::load(p)?,
        None => checkpoint::topics(&o.checkpoint, &meta)?,
    };
    let saved = meta.scoring.as_ref().and_then(|sc| Some((sc, sc.held_out.as_ref()?)));
    let (data, h) = match (&trained, saved, &o.data) {
        (Some(e), Some((sc, runs)), None) => held_out_saved(e, sc, runs, &cfg, &map, o.progress)?,
        _ => {
            if let (Some(e), None, None) = (&trained, &meta.scoring, &o.data) {
                eprintln!(
                    "drive: note: {} predates the scoring facts drive now saves in model.json (the held-out runs and the \
                     training mean), so its whole training data ({}) is read{} to find them; a checkpoint trained by this \
                     drive scores from its held-out runs alone",
                    o.checkpoint.display(),
                    e.data_path.as_ref().map_or_else(|| format!("the built-in {} set", e.data.builtin.name()), |p| p.display().to_string()),
                    if e.data_path.is_none() { " and, if not in the cache, synthesized" } else { "" }
                );
            }
            slow_held_out(o, trained.as_ref(), meta.scoring.as_ref(), &cfg, &map)?
        }
    };
    let samples = one_per_step(&h.ds, &h.held, o.max_windows);
    if samples.is_empty() {
        bail!("no windows in the held-out runs of {}: see `drive inspect`", data.display());
    }
    let ds = &h.ds;
    let loader = Loader::new(ds.clone());
    let pb = if o.progress { indicatif::ProgressBar::new(samples.len() as u64) } else { indicatif::ProgressBar::hidden() };
    pb.set_style(indicatif::ProgressStyle::with_template("predicting [{bar:25}] {pos}/{len} windows eta {eta}").expect("valid template").progress_chars("=> "));
    let mut inference = Inference::new(&net, o.device, crate::device::init_threads(None))?;
    let preds = predict(&mut inference, &loader, &samples, &pb)?;
    pb.finish_and_clear();
    if preds.is_empty() {
        bail!("no held-out window could be read");
    }
    let n = ds.cfg.steps_out * 2;
    let (mut errs, mut base) = (ErrorSums::new(n), ErrorSums::new(n));
    let mean32: Vec<f32> = h.mean.iter().map(|&v| v as f32).collect();
    for (s, p) in &preds {
        let want = ds.targets(*s);
        errs.add(p, &want);
        base.add(&mean32, &want);
    }
    if let Some(png) = &o.plot {
        plot_run(png, &mut inference, &loader, ds, h.held[0].run, [&Units::of(&map.steering), &Units::of(&map.motor)])?;
    }
    let mut runs: Vec<u32> = h.held.iter().map(|s| s.run).collect();
    runs.dedup();
    Ok(Report {
        checkpoint: o.checkpoint.display().to_string(),
        model: meta.model.kind.name().to_string(),
        params: meta.params,
        data: data.display().to_string(),
        held_out: h.what.clone(),
        runs: runs.iter().map(|&r| ds.runs[r as usize].index.path.display().to_string()).collect(),
        windows: preds.len(),
        net: errs.errors(),
        mean_baseline: base.errors(),
        baseline_from: h.baseline_from.clone(),
        steering: Units::of(&map.steering),
        motor: Units::of(&map.motor),
        step_s: cfg.step_s,
    })
}

/// Predicted vs recorded step-0 steering and motor over one run, in recorded units.
fn plot_run(png: &Path, inference: &mut Inference, loader: &Loader, ds: &Dataset, run: u32, [su, mu]: [&Units; 2]) -> Result<()> {
    let idx = &ds.runs[run as usize].index;
    let samples: Vec<Sample> = idx.windows.iter().step_by(idx.frames_per_step()).map(|&end| Sample { run, end, flip: false }).collect();
    let preds = predict(inference, loader, &samples, &indicatif::ProgressBar::hidden())?;
    let t0 = idx.frames.first().map_or(0, |f| f.t_ns);
    let pts: Vec<(f64, [f64; 4])> = preds
        .iter()
        .map(|(s, p)| {
            let f = &idx.frames[s.end as usize];
            ((f.t_ns - t0) as f64 / 1e9, [su.value(f.steering as f64), su.value(p[0] as f64), mu.value(f.motor as f64), mu.value(p[1] as f64)])
        })
        .collect();
    let name = idx.path.file_name().map_or("run".into(), |n| n.to_string_lossy().to_string());
    let titles = [format!("steering: {}", su.what), format!("motor: {}", mu.what)];
    crate::plot::tubplot(png, &name, &titles, &pts)
}

/// Writes the report as JSON, atomically.
pub fn write_json(path: &Path, r: &Report) -> Result<()> {
    write_atomic(path, (serde_json::to_string_pretty(r)? + "\n").as_bytes())
}
