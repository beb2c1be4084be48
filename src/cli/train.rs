use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use drive::device::DeviceKind;
use drive::models::ModelKind;
use drive::runs::config::{DataConfig, SplitRule};
use drive::train::config::{self, Experiment, LrSchedule, TrainConfig};
use drive::train::trainer::{self, Options};

#[derive(clap::Args, Debug)]
#[command(after_help = "Writes OUT/metrics.csv and .jsonl (one row per epoch), OUT/loss.png and .svg, \
OUT/summary.json (convergence rates r, r_div, sigma_r, sigma_r_div, min loss and its epoch), and \
checkpoints OUT/best (lowest validation loss) and OUT/last. Ctrl-C or SIGTERM (scancel, a time limit, \
kill) finishes the current batch, saves OUT/last and exits with status 130 (interrupted, resumable); \
--resume continues exactly where it stopped. Exit status 0: done; 1: an error.")]
pub struct Args {
    /// Net to train.
    #[arg(long, value_enum)]
    model: ModelKind,
    #[command(flatten)]
    protocol: ProtocolFlags,
    /// Seed for the split, the epochs' samples, initialisation and dropout.
    #[arg(long)]
    seed: Option<u64>,
    /// Clip the gradient norm (the authors used 25).
    #[arg(long, value_name = "NORM")]
    clip: Option<f32>,
    /// Output folder [default: out/MODEL].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Continue the run in OUT from OUT/last (same data, split and seed; --epochs and --patience may change).
    #[arg(long)]
    resume: bool,
    /// Start over in an OUT that already holds a run (its checkpoints are replaced).
    #[arg(long, conflicts_with = "resume")]
    force: bool,
}

/// Set by Ctrl-C (SIGINT) and by SIGTERM, which `scancel`, a job's time
/// limit, a pod eviction and `kill` send: the training in progress
/// finishes its batch, saves (mid-epoch, resumable), releases its lock and
/// the command exits with status 130, "interrupted, resumable".
pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            eprintln!("\ndrive: second interrupt, exiting without saving");
            std::process::exit(130);
        }
        eprintln!("\ndrive: interrupted (SIGINT or SIGTERM): finishing the current batch, then saving (interrupt again to quit now)");
    });
    interrupt
}

/// A flag set by SIGINT or SIGTERM, for commands that stop cleanly on their
/// own (a node publishes its stop; a replay ends); a second signal exits.
pub(crate) fn interrupt_flag_quiet() -> Arc<AtomicBool> {
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    interrupt
}

/// The data and protocol flags `drive train` and `drive eval` share.
#[derive(clap::Args, Debug)]
pub(crate) struct ProtocolFlags {
    /// Recordings: an MCAP file, a rosbag2 bag folder, or a folder of them [default: the
    /// built-in data set, synthesized once into the cache folder].
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Validate on exactly these recordings (file, bag folder or folder); nothing of --data is held out.
    #[arg(long, value_name = "DIR")]
    pub val_data: Option<PathBuf>,
    /// How validation is held out of --data: whole runs, the last 20% of every segment
    /// (time), or auto: runs when there are two usable runs, else time.
    #[arg(long, value_enum)]
    pub split: Option<SplitRule>,
    /// Experiment preset with [train] and [data] tables (configs/paper.toml,
    /// configs/paper-sparse.toml); flags override it.
    #[arg(long, value_name = "TOML")]
    pub config: Option<PathBuf>,
    /// Topic map for --data (default: configs/topics.toml, built in).
    #[arg(long, value_name = "TOML")]
    pub topics: Option<PathBuf>,
    /// Number of epochs [default: 30, or the config's]; with --patience, the cap. With --data
    /// and no --config, leaving it out trains until patience runs out (at most 30 epochs of
    /// 4,096 samples, the rate on a cosine from --lr to 2e-5: configs/ship.toml's recipe).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Stop early when the validation loss has not improved for N epochs (best/ keeps the best);
    /// counted only once it beats predicting the training mean, so a net that has not begun is not
    /// stopped [default: off, or 8 for --data without --config and --epochs].
    #[arg(long, value_name = "N")]
    pub patience: Option<usize>,
    /// Sparse sampling: only this fixed share of training windows is ever drawn (the paper's 0.1).
    #[arg(long, value_name = "F")]
    pub sparse: Option<f64>,
    /// Fixed samples per epoch instead of the config's fraction [default without --config: 128].
    #[arg(long, value_name = "N")]
    pub samples_per_epoch: Option<usize>,
    /// Adam's learning rate [default: 1e-3, the paper's, or the config's].
    #[arg(long, value_name = "RATE", allow_hyphen_values = true)]
    pub lr: Option<f64>,
    /// How the rate moves over the epochs: constant (the paper's), step (x lr_step_gamma
    /// every lr_step_epochs epochs) or cosine (down to lr_min at the --epochs cap) [default:
    /// constant, or the config's].
    #[arg(long, value_enum, value_name = "SCHEDULE")]
    pub lr_schedule: Option<LrSchedule>,
    /// Weight K of the windows in an intervention, or within 1 s after one, in the training
    /// loss (the topic map's [intervention] signal) [default: 1, no weighting].
    #[arg(long, value_name = "K", allow_hyphen_values = true)]
    pub intervention_weight: Option<f64>,
    /// Validate on about N held-out windows (all of them when there are fewer), drawn once
    /// [default with --data and no --config: about 1000, so that best/ is picked on more
    /// than noise; else the config's share, 1% and at least 64]
    #[arg(long, value_name = "N")]
    pub val_windows: Option<usize>,
}

/// Validation windows of a user's recordings by default: the best epoch is
/// picked on this sample, and 64 windows pick it on noise.
const USER_VAL_WINDOWS: usize = 1000;

/// What `drive train --data X` does without `--config` and `--epochs`:
/// configs/ship.toml's training (epochs of 4,096 samples, Adam at 1e-3 on
/// a cosine to 2e-5 at the cap of 30 epochs) stopped by a patience of 8,
/// so a user's net trains until it stops improving rather than for a
/// count that suits no data set in particular.
fn user_recipe() -> (TrainConfig, DataConfig) {
    let train = TrainConfig { epochs: 30, patience: Some(8), lr_schedule: LrSchedule::Cosine, lr_min: 2e-5, ..TrainConfig::default() };
    (train, DataConfig { samples_per_epoch: Some(4096), ..config::default_data() })
}

impl ProtocolFlags {
    /// Whether any flag that changes the protocol was given (a resumed run keeps its own).
    pub fn any(&self) -> bool {
        self.data.is_some()
            || self.val_data.is_some()
            || self.split.is_some()
            || self.config.is_some()
            || self.topics.is_some()
            || self.sparse.is_some()
            || self.samples_per_epoch.is_some()
            || self.lr.is_some()
            || self.lr_schedule.is_some()
            || self.intervention_weight.is_some()
            || self.val_windows.is_some()
    }

    /// The protocol from a preset and the flags on top of it. A user's
    /// recordings (`--data`) without a preset and without `--epochs` get
    /// the recipe the shipped nets were trained with ([`user_recipe`]).
    pub fn protocol(&self) -> Result<(TrainConfig, DataConfig)> {
        let (mut train, mut data) = match &self.config {
            Some(p) => config::load(p)?,
            None if self.data.is_some() && self.epochs.is_none() => user_recipe(),
            None => (TrainConfig::default(), config::default_data()),
        };
        if let Some(e) = self.epochs {
            anyhow::ensure!(e > 0, "--epochs must be at least 1");
            train.epochs = e;
        }
        if let Some(t) = &self.topics {
            train.topics = Some(t.clone());
        }
        if let Some(p) = self.patience {
            anyhow::ensure!(p > 0, "--patience must be at least 1");
            train.patience = Some(p);
        }
        if let Some(f) = self.sparse {
            anyhow::ensure!(f > 0.0 && f <= 1.0, "--sparse must be in (0, 1], got {f}");
            data.sparse = Some(f);
        }
        if self.samples_per_epoch.is_some() {
            data.samples_per_epoch = self.samples_per_epoch;
        }
        if let Some(r) = self.split {
            data.split = r;
        }
        if let Some(lr) = self.lr {
            train.lr = lr;
        }
        if let Some(s) = self.lr_schedule {
            train.lr_schedule = s;
        }
        if let Some(k) = self.intervention_weight {
            data.intervention_weight = k;
            data.check().context("--intervention-weight")?;
        }
        match self.val_windows {
            Some(0) => anyhow::bail!("--val-windows must be at least 1"),
            Some(n) => (data.val_min, data.val_fraction) = (n, 0.0),
            None if self.data.is_some() && self.config.is_none() => data.val_min = data.val_min.max(USER_VAL_WINDOWS),
            None => {}
        }
        train.check().context("the training flags")?;
        Ok((train, data))
    }

    /// The experiment for `model` under these flags.
    pub fn experiment(&self, model: ModelKind, train: TrainConfig, data: DataConfig) -> Experiment {
        Experiment { model, train, data, data_path: self.data.clone(), val_data_path: self.val_data.clone(), extra_train_data: Vec::new(), init_from: None }
    }
}

pub fn execute(a: Args, device: DeviceKind) -> Result<()> {
    drive::device::keep_freed_memory();
    let (mut train, data) = a.protocol.protocol()?;
    if let Some(s) = a.seed {
        train.seed = s;
    }
    if a.clip.is_some() {
        train.grad_clip_norm = a.clip;
    }
    if a.resume && (a.protocol.any() || a.seed.is_some() || a.clip.is_some()) {
        eprintln!("drive: note: --resume continues the saved run as it was set up; only --epochs and --patience are taken from the command line");
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("out").join(a.model.name()));
    let interrupt = interrupt_flag();
    let opts = Options {
        exp: a.protocol.experiment(a.model, train, data),
        out: out.clone(),
        device,
        resume: a.resume,
        resume_epochs: if a.resume { a.protocol.epochs } else { None },
        resume_patience: if a.resume { a.protocol.patience } else { None },
        force: a.force,
        progress: true,
        interrupt,
        stop_after_batches: None,
    };
    let summary = trainer::train(&opts)?;
    trainer::print_summary(&mut std::io::stdout().lock(), &summary)?;
    println!("  wrote {}/{{metrics.csv, metrics.jsonl, loss.png, loss.svg, summary.json, best/, last/}}", out.display());
    if summary.interrupted {
        return Err(super::Interrupted("drive train: interrupted and saved; the same command with --resume continues it").into());
    }
    Ok(())
}
