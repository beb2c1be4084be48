//! The training loop, top to bottom: data, model, optimizer, epochs
//! (subsample -> batches -> Adam steps), validation, checkpoints, metrics.
//! Every random draw comes from the seed (and the epoch and batch), so a run
//! resumed from `OUT/last` continues exactly as an uninterrupted one would.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::config::Experiment;
use super::metrics::{self, Convergence};
use crate::plot::{Curve, loss_plot};
use crate::checkpoint::{self, Meta};
use crate::device::DeviceKind;
use crate::fsutil::write_atomic;
use crate::models::{ModelConfig, Net};
use crate::plan::batch::Inference;
use crate::runs::config::SplitRule;
use crate::runs::dataset::{Dataset, Sample, find_runs};
use crate::runs::loader::Loader;
use crate::runs::split::{Split, epoch_samples, split, split_given};
use crate::facts::splitmix;
use crate::sim;
use crate::topics::TopicMap;

const OPTIM: &str = "optimizer.bpk";
const STATE: &str = "train.json";

pub struct Options {
    pub exp: Experiment,
    pub out: PathBuf,
    pub device: DeviceKind,
    pub resume: bool,
    /// With `resume`: a new epoch budget (otherwise the saved run's).
    pub resume_epochs: Option<usize>,
    /// With `resume`: a new patience (otherwise the saved run's).
    pub resume_patience: Option<usize>,
    /// Start over even if OUT already holds a training trainer.
    pub force: bool,
    pub progress: bool,
    /// Set by Ctrl-C: finish the batch, save, stop.
    pub interrupt: Arc<AtomicBool>,
    /// Tests: behave as if interrupted after this many batches in total.
    pub stop_after_batches: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRow {
    pub epoch: usize,
    /// None for an epoch that drew no samples (a small or sparse pool at 0.1%
    /// per epoch draws none about 1% of the time at 4.5 expected samples).
    pub train_loss: Option<f64>,
    pub val_loss: f64,
    pub val_rmse_steering: f64,
    pub val_rmse_motor: f64,
    pub samples: usize,
    pub samples_per_s: f64,
    pub wall_s: f64,
}

/// Where a run interrupted inside an epoch stopped, so that it resumes there.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct MidEpoch {
    epoch: usize,
    next_batch: usize,
    loss_sum: f64,
    count: usize,
    train_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    experiment: Experiment,
    history: Vec<EpochRow>,
    best: Option<(usize, f64)>,
    mean_baseline_loss: f64,
    elapsed_s: f64,
    batches_done: usize,
    #[serde(rename = "partial")]
    mid_epoch: Option<MidEpoch>,
}

impl State {
    /// The training state saved in a checkpoint folder (`best/`, `last/`).
    fn load(dir: &Path) -> Result<State> {
        let path = dir.join(STATE);
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    pub model: String,
    pub params: usize,
    pub epochs: usize,
    pub min_loss: Option<f64>,
    pub min_epoch: Option<usize>,
    pub r: Option<f64>,
    pub r_div: Option<f64>,
    pub sigma_r: Option<f64>,
    pub sigma_r_div: Option<f64>,
    pub rate_start_epoch: Option<usize>,
    pub rate_start_k: f64,
    pub rates_skipped: usize,
    /// The authors' formula (ratios of consecutive losses, 4th power).
    pub authors: Convergence,
    pub samples_per_s: f64,
    /// Validation loss of always predicting the training set's mean targets.
    pub mean_baseline_loss: f64,
    pub final_val_loss: Option<f64>,
    pub train_runs: usize,
    pub val_runs: usize,
    pub train_pool: usize,
    pub val_samples: usize,
    pub seed: u64,
    pub wall_s: f64,
    pub interrupted: bool,
    /// Why training ended: the epoch cap, patience, or an interruption.
    #[serde(default)]
    pub stopped: String,
    pub data: String,
}

/// Whether patience `p` has run out: no improvement in the `p` epochs since
/// the best. It starts only once the best beats `baseline` (predicting the
/// training mean): a net still on its first plateau has not converged, it
/// has not begun, and with epochs of a few dozen samples (sparse sampling)
/// that plateau can outlast any sensible patience. The epoch cap bounds a
/// net that never learns.
pub fn out_of_patience(history: &[EpochRow], p: Option<usize>, baseline: f64) -> Option<(usize, usize)> {
    let p = p?;
    let (best, loss) = history.iter().map(|r| (r.epoch, r.val_loss)).min_by(|a, b| a.1.total_cmp(&b.1))?;
    (loss < baseline && history.len() >= best + p).then_some((best, p))
}

/// A run saved in an output folder, as far as it got.
pub struct SavedRun {
    pub experiment: Experiment,
    /// The epochs it finished.
    pub history: Vec<EpochRow>,
    /// Whether it stopped inside an epoch.
    pub partial: bool,
    /// The validation loss of predicting the training mean.
    pub mean_baseline_loss: f64,
}

/// How far the run saved in `out` got. None if `out` holds no trainer.
pub fn saved_progress(out: &Path) -> Result<Option<SavedRun>> {
    let last = out.join("last");
    if !last.join(STATE).exists() {
        return Ok(None);
    }
    let s = State::load(&last)?;
    Ok(Some(SavedRun { partial: s.mid_epoch.is_some(), experiment: s.experiment, history: s.history, mean_baseline_loss: s.mean_baseline_loss }))
}

/// The setup a checkpoint was trained under, if it carries its training
/// state (`best/` and `last/` do; a bare weights + model.json folder does not).
pub fn checkpoint_experiment(dir: &Path) -> Result<Option<Experiment>> {
    if !dir.join(STATE).exists() {
        return Ok(None);
    }
    Ok(Some(State::load(dir)?.experiment))
}

fn adam(exp: &Experiment) -> ModuleOptimizer {
    let t = &exp.train;
    AdamConfig::new()
        .with_beta_1(t.beta1)
        .with_beta_2(t.beta2)
        .with_epsilon(t.epsilon)
        .with_grad_clipping(t.grad_clip_norm.map(GradientClippingConfig::Norm))
        .init()
}

/// Validation loss (MSE over all outputs) and step-0 RMSE of steering and
/// motor. On flex the windows go through
/// the inference plan, burn's forward elsewhere: the same outputs to about
/// 1e-6, and on 2 cores several times faster (validation was half of an
/// F-RFCN epoch of 339 samples against 942 validation windows).
fn validate(net: &Net, loader: &Arc<Loader>, val: &[Sample], batch: usize, device: DeviceKind) -> Result<(f64, f64, f64)> {
    let (mut se, mut se_s, mut se_m, mut n, mut rows) = (0f64, 0f64, 0f64, 0usize, 0usize);
    let steps = loader.steps();
    let mut inference = Inference::new(net, device, crate::device::init_threads(None))?;
    for b in loader.batches(val.to_vec(), batch) {
        if b.is_empty() {
            continue;
        }
        let k = b.len();
        let pred = inference.forward(b.x).context("validation")?;
        let want = b.y;
        for (i, (p, w)) in pred.iter().zip(&want).enumerate() {
            let d = (*p - *w) as f64;
            se += d * d;
            if i % (steps * 2) == 0 {
                se_s += d * d;
            } else if i % (steps * 2) == 1 {
                se_m += d * d;
            }
        }
        n += pred.len();
        rows += k;
    }
    if rows == 0 {
        bail!("no validation sample could be read");
    }
    Ok((se / n as f64, (se_s / rows as f64).sqrt(), (se_m / rows as f64).sqrt()))
}

/// MSE on the validation sample of predicting the mean training target, per output.
fn mean_baseline(ds: &Dataset, split: &Split) -> f64 {
    let steps = ds.cfg.steps_out;
    let mean = ds.mean_targets(&split.train_pool);
    let mut se = 0.0;
    for s in &split.val {
        se += ds.targets(*s).iter().zip(&mean).map(|(v, m)| (*v as f64 - m).powi(2)).sum::<f64>();
    }
    se / (split.val.len().max(1) * steps * 2) as f64
}

fn write_metrics(out: &Path, history: &[EpochRow]) -> Result<()> {
    let mut csv = String::from("epoch,train_loss,val_loss,val_rmse_steering,val_rmse_motor,samples,samples_per_s,wall_s\n");
    let mut jsonl = String::new();
    for r in history {
        csv += &format!(
            "{},{},{:.6e},{:.6e},{:.6e},{},{:.2},{:.2}\n",
            r.epoch,
            r.train_loss.map_or(String::new(), |l| format!("{l:.6e}")),
            r.val_loss, r.val_rmse_steering, r.val_rmse_motor, r.samples, r.samples_per_s, r.wall_s
        );
        jsonl += &(serde_json::to_string(r)? + "\n");
    }
    write_atomic(&out.join("metrics.csv"), csv.as_bytes())?;
    write_atomic(&out.join("metrics.jsonl"), jsonl.as_bytes())
}

fn plot(out: &Path, model: &str, history: &[EpochRow]) -> Result<()> {
    let val = Curve { name: "validation", points: history.iter().map(|r| (r.epoch as f64, r.val_loss)).collect(), dashed: false };
    let train = Curve { name: "training", points: history.iter().filter_map(|r| Some((r.epoch as f64, r.train_loss?))).collect(), dashed: true };
    loss_plot(&out.join("loss"), &format!("{model}: loss by epoch"), &[val, train])
}

fn save(dir: &Path, net: &Net, exp: &Experiment, map: &TopicMap, optim: &ModuleOptimizer, state: &State) -> Result<()> {
    // BatchNorm's running statistics hold their latest update in a per-thread
    // buffer until something syncs them; saving (a module visit) does not, and
    // `valid()` does. Without this a checkpoint taken right after training
    // steps would carry statistics one update old.
    let _ = net.valid();
    let cfg = ModelConfig { kind: exp.model, fcn_activation: exp.train.fcn_activation };
    let info = serde_json::json!({
        "epochs_done": state.history.len(),
        "best": state.best,
        "seed": exp.train.seed,
        "data": exp.data_path.as_ref().map_or_else(|| format!("the built-in {} data set", exp.data.builtin.name()), |p| p.display().to_string()),
    });
    let meta = Meta::new(net, cfg, info).with_topics(map);
    checkpoint::save_with(dir, net, &meta, |tmp| {
        optim.save(tmp.join(OPTIM)).map_err(|e| anyhow::anyhow!("saving the optimizer state: {e:?}"))?;
        std::fs::write(tmp.join(STATE), serde_json::to_string_pretty(state)?)?;
        Ok(())
    })
}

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
    let all: Vec<PathBuf> = files.iter().chain(&val_files).cloned().collect();
    let ds = Arc::new(Dataset::open(&all, map, &exp.data)?);
    for (p, why) in &ds.rejected {
        eprintln!("drive: warning: skipping {}: {why}", p.display());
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

fn batch_seed(seed: u64, epoch: usize, batch: usize) -> u64 {
    splitmix(seed ^ splitmix(((epoch as u64) << 32) | batch as u64))
}

pub fn train(opts: &Options) -> Result<Summary> {
    let (exp, resumed) = experiment_to_run(opts)?;
    let out = &opts.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let map = match &exp.train.topics {
        Some(p) => TopicMap::load(p)?,
        None => TopicMap::default(),
    };
    let (data_dir, ds, sp) = open_data(&exp, &map, opts.progress)?;
    if opts.progress {
        eprintln!("drive: split: {}", sp.describe);
    }
    let trainer = Trainer {
        opts,
        loader: Arc::new(Loader::new(ds.clone())),
        train_dev: opts.device.device().autodiff(),
        last: out.join("last"),
        started: Instant::now(),
        elapsed0: resumed.as_ref().map_or(0.0, |s| s.elapsed_s),
        exp,
        map,
        sp,
    };
    let (mut net, mut optim, mut state) = trainer.start(resumed, &ds)?;
    let params = net.trainable_params();
    trainer.announce(params, &data_dir, &state);

    let first = state.mid_epoch.as_ref().map_or(state.history.len() + 1, |p| p.epoch);
    let mut end = End::Cap;
    for epoch in first..=trainer.exp.train.epochs {
        if state.mid_epoch.is_none() {
            if let Some(hit) = out_of_patience(&state.history, trainer.exp.train.patience, state.mean_baseline_loss) {
                end = End::Patience(hit);
                break;
            }
        }
        let (n, stats) = trainer.train_epoch(net, &mut optim, &mut state, epoch)?;
        net = n;
        let Some(stats) = stats else {
            end = End::Interrupted;
            break;
        };
        trainer.end_epoch(&net, &optim, &mut state, epoch, stats)?;
        if trainer.should_stop(&state) && epoch < trainer.exp.train.epochs {
            end = End::Interrupted;
            break;
        }
    }
    if matches!(end, End::Cap) {
        if let Some(hit) = out_of_patience(&state.history, trainer.exp.train.patience, state.mean_baseline_loss) {
            end = End::Patience(hit);
        }
    }
    let learned = state.history.iter().any(|r| r.val_loss < state.mean_baseline_loss);
    let stopped = end.describe(trainer.exp.train.epochs, trainer.exp.train.patience.is_some() && !learned);
    if let (true, End::Patience((best, _))) = (opts.progress, &end) {
        eprintln!("drive: stopped: {stopped}; best/ holds epoch {best}");
    }
    let summary = trainer.summary(&state, params, &data_dir, matches!(end, End::Interrupted), stopped);
    write_atomic(&out.join("summary.json"), (serde_json::to_string_pretty(&summary)? + "\n").as_bytes())?;
    Ok(summary)
}

/// The experiment `train` runs: the options' own, or with `--resume` the
/// saved run's (only the epoch budget and patience may change), with the
/// saved state.
fn experiment_to_run(opts: &Options) -> Result<(Experiment, Option<State>)> {
    let last = opts.out.join("last");
    let saved = last.join(STATE).exists();
    if !opts.resume {
        if saved && !opts.force {
            bail!("{} already holds a training run: --resume continues it, --force starts over (and replaces it)", opts.out.display());
        }
        return Ok((opts.exp.clone(), None));
    }
    if !saved {
        bail!("--resume: {} has no checkpoint to resume from", last.display());
    }
    let state = State::load(&last)?;
    let mut exp = state.experiment.clone();
    if let Some(e) = opts.resume_epochs {
        exp.train.epochs = e.max(state.history.len());
    }
    if opts.resume_patience.is_some() {
        exp.train.patience = opts.resume_patience;
    }
    Ok((exp, Some(state)))
}

/// How the epoch loop ended.
enum End {
    Cap,
    /// (best epoch, patience)
    Patience((usize, usize)),
    Interrupted,
}

impl End {
    /// `unlearned`: patience was set but never started (no epoch beat the mean predictor).
    fn describe(&self, epochs: usize, unlearned: bool) -> String {
        match self {
            End::Interrupted => "interrupted".to_string(),
            End::Patience((best, p)) => format!("patience: no improvement in the {p} epochs after epoch {best}"),
            End::Cap if unlearned => {
                format!("the epoch cap ({epochs}); patience never started, as no epoch beat predicting the training mean")
            }
            End::Cap => format!("the epoch cap ({epochs})"),
        }
    }
}

/// One epoch's training figures, before validation.
struct EpochStats {
    loss_sum: f64,
    count: usize,
    train_s: f64,
}

/// What a training run holds fixed from its first epoch to its last.
struct Trainer<'a> {
    opts: &'a Options,
    exp: Experiment,
    map: TopicMap,
    sp: Split,
    loader: Arc<Loader>,
    train_dev: Device,
    last: PathBuf,
    started: Instant,
    /// Training time before this process (a resumed run's).
    elapsed0: f64,
}

impl Trainer<'_> {
    /// The net, optimizer and state: fresh from the seed, or as saved in `last/`.
    fn start(&self, resumed: Option<State>, ds: &Dataset) -> Result<(Net, ModuleOptimizer, State)> {
        if let Some(state) = resumed {
            let (net, _) = checkpoint::load(&self.last, &self.train_dev)?;
            let path = self.last.join(OPTIM);
            let optim = adam(&self.exp).load(&path).map_err(|e| anyhow::anyhow!("loading {}: {e:?}", path.display()))?;
            return Ok((net, optim, state));
        }
        self.train_dev.seed(self.exp.train.seed);
        let cfg = ModelConfig { kind: self.exp.model, fcn_activation: self.exp.train.fcn_activation };
        let net = cfg.init(&self.train_dev);
        let state = State {
            experiment: self.exp.clone(),
            history: Vec::new(),
            best: None,
            mean_baseline_loss: mean_baseline(ds, &self.sp),
            elapsed_s: 0.0,
            batches_done: 0,
            mid_epoch: None,
        };
        Ok((net, adam(&self.exp), state))
    }

    fn announce(&self, params: usize, data_dir: &Path, state: &State) {
        if !self.opts.progress {
            return;
        }
        let sp = &self.sp;
        eprintln!(
            "drive: training {} ({params} params) on {}: {} train runs ({} samples in the pool), {} validation runs ({} samples); \
             predicting the training mean scores {:.5}",
            self.exp.model,
            data_dir.display(),
            sp.train_runs.len(),
            sp.train_pool.len(),
            sp.val_runs.len(),
            sp.val.len(),
            state.mean_baseline_loss
        );
    }

    fn should_stop(&self, state: &State) -> bool {
        self.opts.interrupt.load(Ordering::SeqCst) || self.opts.stop_after_batches.is_some_and(|k| state.batches_done >= k)
    }

    fn progress_bar(&self, epoch: usize, n_batches: usize, start_batch: usize) -> ProgressBar {
        let pb = if self.opts.progress { ProgressBar::new(n_batches as u64) } else { ProgressBar::hidden() };
        pb.set_style(
            ProgressStyle::with_template("epoch {prefix} [{bar:25}] {pos}/{len} batches {msg} eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb.set_prefix(format!("{epoch}/{}", self.exp.train.epochs));
        pb.set_position(start_batch as u64);
        pb
    }

    /// The Adam steps of one epoch, from where a saved run stopped inside
    /// it if it did. None for the figures: interrupted, and `last/` saved
    /// mid-epoch.
    fn train_epoch(&self, mut net: Net, optim: &mut ModuleOptimizer, state: &mut State, epoch: usize) -> Result<(Net, Option<EpochStats>)> {
        let (exp, seed) = (&self.exp, self.exp.train.seed);
        let samples = epoch_samples(&self.sp, &exp.data, seed, epoch);
        let batch = exp.train.batch.max(1);
        let n_batches = samples.len().div_ceil(batch);
        let (start_batch, mut s) = match state.mid_epoch.take() {
            Some(p) if p.epoch == epoch => (p.next_batch, EpochStats { loss_sum: p.loss_sum, count: p.count, train_s: p.train_s }),
            _ => (0, EpochStats { loss_sum: 0.0, count: 0, train_s: 0.0 }),
        };
        let pb = self.progress_bar(epoch, n_batches, start_batch);
        let t_epoch = Instant::now();
        let rest = samples.get(start_batch * batch..).unwrap_or(&[]).to_vec();
        for (i, b) in self.loader.batches(rest, batch).into_iter().enumerate() {
            let bi = start_batch + i;
            for (w, why) in &b.skipped {
                pb.suspend(|| eprintln!("drive: warning: skipped window (run {}, frame {}): {why}", w.run, w.end));
            }
            if !b.is_empty() {
                let n = b.len();
                self.train_dev.seed(batch_seed(seed, epoch, bi));
                let (x, y) = b.into_tensors(self.loader.channels(), exp.data.steps_out, &self.train_dev);
                let loss = (net.forward(x) - y).powi_scalar(2).mean();
                let lv: f32 = loss.clone().into_scalar();
                if !lv.is_finite() {
                    bail!("training diverged: loss {lv} at epoch {epoch}, batch {bi}");
                }
                let grads = GradientsParams::from_grads(loss.backward(), &net);
                net = optim.step(exp.train.lr, net, grads);
                s.loss_sum += lv as f64 * n as f64;
                s.count += n;
                pb.set_message(format!("loss {:.5}", s.loss_sum / s.count as f64));
            }
            pb.inc(1);
            state.batches_done += 1;
            if self.should_stop(state) && bi + 1 < n_batches {
                s.train_s += t_epoch.elapsed().as_secs_f64();
                state.mid_epoch = Some(MidEpoch { epoch, next_batch: bi + 1, loss_sum: s.loss_sum, count: s.count, train_s: s.train_s });
                state.elapsed_s = self.elapsed0 + self.started.elapsed().as_secs_f64();
                save(&self.last, &net, exp, &self.map, optim, state)?;
                pb.finish_and_clear();
                return Ok((net, None));
            }
        }
        s.train_s += t_epoch.elapsed().as_secs_f64();
        pb.finish_and_clear();
        Ok((net, Some(s)))
    }

    /// Validation, the epoch's row, checkpoints (best/ when it improved,
    /// last/ always), metrics files and the loss plot.
    fn end_epoch(&self, net: &Net, optim: &ModuleOptimizer, state: &mut State, epoch: usize, s: EpochStats) -> Result<()> {
        let t_val = Instant::now();
        let (val_loss, rmse_s, rmse_m) = validate(net, &self.loader, &self.sp.val, self.exp.train.batch.max(1), self.opts.device)?;
        let row = EpochRow {
            epoch,
            train_loss: (s.count > 0).then(|| s.loss_sum / s.count as f64),
            val_loss,
            val_rmse_steering: rmse_s,
            val_rmse_motor: rmse_m,
            samples: s.count,
            samples_per_s: s.count as f64 / s.train_s.max(1e-9),
            wall_s: s.train_s + t_val.elapsed().as_secs_f64(),
        };
        let improved = state.best.is_none_or(|(_, b)| val_loss < b);
        if improved {
            state.best = Some((epoch, val_loss));
        }
        state.history.push(row.clone());
        state.elapsed_s = self.elapsed0 + self.started.elapsed().as_secs_f64();
        let out = &self.opts.out;
        if improved {
            save(&out.join("best"), net, &self.exp, &self.map, optim, state)?;
        }
        save(&self.last, net, &self.exp, &self.map, optim, state)?;
        write_metrics(out, &state.history)?;
        if let Err(e) = plot(out, self.exp.model.name(), &state.history) {
            eprintln!("drive: warning: could not draw {}: {e:#}", out.join("loss.png").display());
        }
        if self.opts.progress {
            eprintln!(
                "epoch {epoch:>4}  train {}  val {:.5}{}  rmse steering {:.4} motor {:.4}  {:.1} samples/s  {:.1} s",
                row.train_loss.map_or("   none".to_string(), |l| format!("{l:.5}")),
                row.val_loss,
                if improved { "*" } else { " " },
                rmse_s,
                rmse_m,
                row.samples_per_s,
                row.wall_s
            );
        }
        Ok(())
    }

    fn summary(&self, state: &State, params: usize, data_dir: &Path, interrupted: bool, stopped: String) -> Summary {
        let exp = &self.exp;
        let losses: Vec<f64> = state.history.iter().map(|r| r.val_loss).collect();
        let c = metrics::paper(&losses, exp.train.rate_start_k);
        let total_samples: usize = state.history.iter().map(|r| r.samples).sum();
        let train_secs: f64 = state.history.iter().map(|r| r.samples as f64 / r.samples_per_s.max(1e-12)).sum();
        Summary {
            model: exp.model.name().to_string(),
            params,
            epochs: state.history.len(),
            min_loss: c.min_loss,
            min_epoch: c.min_epoch,
            r: c.r,
            r_div: c.r_div,
            sigma_r: c.sigma_r,
            sigma_r_div: c.sigma_r_div,
            rate_start_epoch: c.start_epoch,
            rate_start_k: exp.train.rate_start_k,
            rates_skipped: c.skipped,
            authors: metrics::authors(&losses),
            samples_per_s: total_samples as f64 / train_secs.max(1e-9),
            mean_baseline_loss: state.mean_baseline_loss,
            final_val_loss: losses.last().copied(),
            train_runs: self.sp.train_runs.len(),
            val_runs: self.sp.val_runs.len(),
            train_pool: self.sp.train_pool.len(),
            val_samples: self.sp.val.len(),
            seed: exp.train.seed,
            wall_s: state.elapsed_s,
            interrupted,
            stopped,
            data: data_dir.display().to_string(),
        }
    }
}

/// The end-of-run table: the paper's metrics and, beside them, the authors' variant.
pub fn print_summary(w: &mut impl Write, s: &Summary) -> std::io::Result<()> {
    let f = |v: Option<f64>, p: usize| v.map_or("missing".to_string(), |x| format!("{x:.p$}"));
    writeln!(w, "\n{} ({} params), {} epochs, seed {}", s.model, s.params, s.epochs, s.seed)?;
    writeln!(w, "  {:<24} {:>12} {:>14}", "", "paper", "authors' code")?;
    writeln!(w, "  {:<24} {:>12} {:>14}", "r", f(s.r, 4), f(s.authors.r, 4))?;
    writeln!(w, "  {:<24} {:>12} {:>14}", "r_div", f(s.r_div, 4), f(s.authors.r_div, 4))?;
    writeln!(w, "  {:<24} {:>12} {:>14}", "sigma_r", f(s.sigma_r, 4), f(s.authors.sigma_r, 4))?;
    writeln!(w, "  {:<24} {:>12} {:>14}", "sigma_r,div", f(s.sigma_r_div, 4), f(s.authors.sigma_r_div, 4))?;
    writeln!(w, "  {:<24} {:>12}", "min validation loss", f(s.min_loss, 6))?;
    writeln!(w, "  {:<24} {:>12}", "epoch of the minimum", s.min_epoch.map_or("missing".into(), |e| e.to_string()))?;
    writeln!(w, "  {:<24} {:>12.6}", "mean-prediction loss", s.mean_baseline_loss)?;
    writeln!(w, "  {:<24} {:>12.1}", "samples/s", s.samples_per_s)?;
    writeln!(
        w,
        "  rates count from epoch s = {} (first l_s <= {} l*); {} zero term(s) skipped",
        s.rate_start_epoch.map_or("-".into(), |e| e.to_string()),
        s.rate_start_k,
        s.rates_skipped
    )?;
    if s.interrupted {
        writeln!(w, "  interrupted: continue with --resume")?;
    } else if !s.stopped.is_empty() {
        writeln!(w, "  stopped by {}", s.stopped)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(losses: &[f64]) -> Vec<EpochRow> {
        losses
            .iter()
            .enumerate()
            .map(|(i, &l)| EpochRow { epoch: i + 1, train_loss: None, val_loss: l, val_rmse_steering: 0.0, val_rmse_motor: 0.0, samples: 0, samples_per_s: 0.0, wall_s: 0.0 })
            .collect()
    }

    #[test]
    fn patience_runs_out_p_epochs_after_the_first_best() {
        // Best at epoch 2 (the first of two equal minima); epochs 3 and 4 do not improve.
        let h = rows(&[0.5, 0.2, 0.3, 0.2]);
        assert_eq!(out_of_patience(&h, Some(2), 0.4), Some((2, 2)));
        assert_eq!(out_of_patience(&h, Some(3), 0.4), None);
        assert_eq!(out_of_patience(&h, None, 0.4), None);
        assert_eq!(out_of_patience(&rows(&[]), Some(1), 0.4), None);
    }

    #[test]
    fn patience_starts_only_once_the_net_beats_the_mean_predictor() {
        // A first plateau above the mean predictor's 0.2: no stop, however long.
        let plateau = rows(&[0.7, 0.5, 0.6, 0.6, 0.6, 0.6]);
        assert_eq!(out_of_patience(&plateau, Some(2), 0.2), None);
        // Equal to the mean predictor is not beating it.
        assert_eq!(out_of_patience(&rows(&[0.2, 0.3, 0.3]), Some(2), 0.2), None);
        // Once it beats it (epoch 7), patience counts from the best as usual.
        let learned = rows(&[0.7, 0.5, 0.6, 0.6, 0.6, 0.6, 0.15, 0.16, 0.17]);
        assert_eq!(out_of_patience(&learned[..8], Some(2), 0.2), None);
        assert_eq!(out_of_patience(&learned, Some(2), 0.2), Some((7, 2)));
    }
}
