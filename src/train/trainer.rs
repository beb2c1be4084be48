//! The training loop, top to bottom: data, model, optimizer, epochs
//! (subsample -> batches -> Adam steps), validation, checkpoints, metrics.
//! Every random draw comes from the seed (and the epoch and batch), so a run
//! resumed from `OUT/last` continues exactly as an uninterrupted one would.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use super::config::Experiment;
use super::metrics::{self, Convergence};
use crate::plot::{Curve, loss_plot};
use crate::checkpoint;
use crate::fsutil::write_atomic;
use crate::models::{ModelConfig, Net};
use crate::runs::dataset::Dataset;
use crate::runs::loader::Loader;
use crate::runs::split::{Split, epoch_samples};
use crate::facts::splitmix;
use crate::topics::TopicMap;

pub use super::data::open_data;
use super::data::scoring;
pub use super::state::EpochRow;
use super::state::{MidEpoch, OPTIM, State, experiment_to_run, save};
pub use super::state::{SavedRun, saved_progress};
use super::validate::{mean_baseline, validate};
pub use super::options::Options;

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
    (metrics::beat_the_mean(Some(loss), baseline) && history.len() >= best + p).then_some((best, p))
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

fn write_metrics(out: &Path, history: &[EpochRow]) -> Result<()> {
    let mut csv = String::from("epoch,train_loss,val_loss,val_rmse_steering,val_rmse_motor,samples,samples_per_s,wall_s,lr\n");
    let mut jsonl = String::new();
    for r in history {
        csv += &format!(
            "{},{},{:.6e},{:.6e},{:.6e},{},{:.2},{:.2},{}\n",
            r.epoch,
            r.train_loss.map_or(String::new(), |l| format!("{l:.6e}")),
            r.val_loss, r.val_rmse_steering, r.val_rmse_motor, r.samples, r.samples_per_s, r.wall_s,
            r.lr.map_or(String::new(), |l| format!("{l:.6e}"))
        );
        jsonl += &(serde_json::to_string(r)? + "\n");
    }
    write_atomic(&out.join("metrics.csv"), csv.as_bytes())?;
    write_atomic(&out.join("metrics.jsonl"), jsonl.as_bytes())
}

/// Validation and training loss by epoch, and the line a net must get
/// under: the validation loss of always predicting the training mean.
fn plot(out: &Path, model: &str, history: &[EpochRow], mean_baseline: f64) -> Result<()> {
    let val = Curve { name: "validation", points: history.iter().map(|r| (r.epoch as f64, r.val_loss)).collect(), dashed: false };
    let train = Curve { name: "training", points: history.iter().filter_map(|r| Some((r.epoch as f64, r.train_loss?))).collect(), dashed: true };
    let last = history.last().map_or(1.0, |r| r.epoch as f64).max(2.0);
    let mean = Curve { name: "predicting the training mean", points: vec![(1.0, mean_baseline), (last, mean_baseline)], dashed: true };
    loss_plot(&out.join("loss"), &format!("{model}: loss by epoch"), &[val, train, mean])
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
    if exp.data.intervention_weight != 1.0 && map.intervention.is_none() {
        bail!("--intervention-weight {} needs a topic map with an [intervention] signal (configs/topics-interventions.toml shows one)", exp.data.intervention_weight);
    }
    let (data_dir, ds, sp) = open_data(&exp, &map, opts.progress)?;
    if opts.progress && exp.data.intervention_weight != 1.0 {
        let near = sp.train_pool.iter().filter(|s| ds.weight(**s) != 1.0).count();
        eprintln!(
            "drive: {near} of {} training windows lie in or within {} s after an intervention; they weigh {} in the loss",
            sp.train_pool.len(),
            exp.data.intervention_span_s,
            exp.data.intervention_weight
        );
    }
    if opts.progress {
        eprintln!("drive: split: {}", sp.describe);
    }
    let trainer = Trainer {
        opts,
        scoring: scoring(&exp, &ds, &sp),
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
        if state.mid_epoch.is_none()
            && let Some(hit) = out_of_patience(&state.history, trainer.exp.train.patience, state.mean_baseline_loss)
        {
            end = End::Patience(hit);
            break;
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
    if matches!(end, End::Cap)
        && let Some(hit) = out_of_patience(&state.history, trainer.exp.train.patience, state.mean_baseline_loss)
    {
        end = End::Patience(hit);
    }
    let min_loss = state.history.iter().map(|r| r.val_loss).min_by(f64::total_cmp);
    let learned = metrics::beat_the_mean(min_loss, state.mean_baseline_loss);
    let stopped = end.describe(trainer.exp.train.epochs, trainer.exp.train.patience.is_some() && !learned);
    if let (true, End::Patience((best, _))) = (opts.progress, &end) {
        eprintln!("drive: stopped: {stopped}; best/ holds epoch {best}");
    }
    let summary = trainer.summary(&state, params, &data_dir, matches!(end, End::Interrupted), stopped);
    write_atomic(&out.join("summary.json"), (serde_json::to_string_pretty(&summary)? + "\n").as_bytes())?;
    Ok(summary)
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
    scoring: checkpoint::Scoring,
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
        let net = match &self.exp.init_from {
            Some(dir) => {
                let (net, meta) = checkpoint::load(dir, &self.train_dev)?;
                if meta.model != cfg {
                    bail!("{}: holds a {} net ({:?}), not the {} this training is for", dir.display(), meta.model.kind, meta.model.fcn_activation, cfg.kind);
                }
                net
            }
            None => cfg.init(&self.train_dev),
        };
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
        if let Some(last) = state.history.last() {
            let best = state.best.map_or(String::new(), |(e, v)| format!(", best validation loss {v:.5} at epoch {e}"));
            let within = state.mid_epoch.as_ref().map_or(String::new(), |_| " (part-way through it)".into());
            eprintln!(
                "drive: resuming at epoch {} of {}{within}: {} epochs done in {:.1} min{best}",
                last.epoch + 1,
                self.exp.train.epochs,
                state.history.len(),
                state.elapsed_s / 60.0
            );
        }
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
                // Dropout's masks: from the batch's seed, the same on every device.
                crate::fast::seed_dropout(Some(batch_seed(seed, epoch, bi)));
                let weights = (exp.data.intervention_weight != 1.0).then(|| b.samples.iter().map(|s| self.loader.ds.weight(*s)).collect::<Vec<f32>>());
                let (x, y) = b.into_tensors(self.loader.channels(), exp.data.steps_out, &self.train_dev);
                let sq = (net.forward(x) - y).powi_scalar(2);
                let loss = match weights {
                    // The weighted mean over windows: windows around an intervention count K times.
                    Some(w) => {
                        let total: f32 = w.iter().sum::<f32>() * (exp.data.steps_out * 2) as f32;
                        let w = burn::tensor::Tensor::<3>::from_data(burn::tensor::TensorData::new(w, [n, 1, 1]), &self.train_dev);
                        (sq * w).sum().div_scalar(total)
                    }
                    None => sq.mean(),
                };
                let lv: f32 = loss.clone().into_scalar();
                if !lv.is_finite() {
                    bail!("training diverged: loss {lv} at epoch {epoch}, batch {bi}");
                }
                let grads = GradientsParams::from_grads(loss.backward(), &net);
                net = optim.step(exp.train.lr_at(epoch), net, grads);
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
                crate::fast::seed_dropout(None);
                save(&self.last, &net, exp, &self.map, &self.scoring, optim, state)?;
                pb.finish_and_clear();
                return Ok((net, None));
            }
        }
        crate::fast::seed_dropout(None);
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
            lr: Some(self.exp.train.lr_at(epoch)),
        };
        let improved = state.best.is_none_or(|(_, b)| val_loss < b);
        if improved {
            state.best = Some((epoch, val_loss));
        }
        state.history.push(row.clone());
        state.elapsed_s = self.elapsed0 + self.started.elapsed().as_secs_f64();
        let out = &self.opts.out;
        if improved {
            save(&out.join("best"), net, &self.exp, &self.map, &self.scoring, optim, state)?;
        }
        save(&self.last, net, &self.exp, &self.map, &self.scoring, optim, state)?;
        write_metrics(out, &state.history)?;
        if let Err(e) = plot(out, self.exp.model.name(), &state.history, state.mean_baseline_loss) {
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
            .map(|(i, &l)| EpochRow { epoch: i + 1, train_loss: None, val_loss: l, val_rmse_steering: 0.0, val_rmse_motor: 0.0, samples: 0, samples_per_s: 0.0, wall_s: 0.0, lr: None })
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
