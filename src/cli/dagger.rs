use std::path::PathBuf;

use anyhow::{Context, Result};
use drive::checkpoint;
use drive::dagger::{self, Driver, Options};
use drive::device::DeviceKind;
use drive::train::config::{self, LrSchedule};

#[derive(clap::Args, Debug)]
#[command(after_help = "Each round: the net drives --tracks new tracks of the built-in world (the training set's \
lighting conditions), the expert labels every tick with what it would command in that state, the frames and \
labels are written as runs in the synth layout (OUT/round-NN/runs/, readable by drive inspect, Foxglove and \
training), and the net is fine-tuned from the previous round's on the original training runs plus every round's \
(OUT/round-NN/train/, validated on the original validation runs). Every round, and round 0 (the starting net), is \
scored on drive sim's default protocol by day and at night. OUT/dagger.json has the curve and OUT/autonomy.png \
plots it. Rerunning the same command continues an interrupted loop at the step it was in; more --rounds extend it.")]
pub struct Args {
    /// The trained net to start from (a trainer's best/ or last/, or a shipped models/NET).
    #[arg(long, value_name = "DIR")]
    checkpoint: PathBuf,
    /// Rounds of driving, labelling and fine-tuning.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Output folder.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Tracks recorded per round (directions alternate).
    #[arg(long, default_value_t = 8)]
    tracks: usize,
    /// Seconds per recorded track.
    #[arg(long, default_value_t = 60.0)]
    seconds: f32,
    /// Who drives while a round records: the net (DAgger; the default), the expert (more
    /// expert data, the baseline), or a mix (the expert takes over with probability beta^round).
    #[arg(long, value_enum, default_value_t = Driver::Net)]
    driver: Driver,
    /// --driver mix: the expert's share in round 1 (beta^round after).
    #[arg(long, default_value_t = 0.5)]
    beta: f64,
    /// [train] table for the fine-tunes (epochs, lr, lr_schedule, ...) [default: the
    /// checkpoint's own training, at the flags' epochs and rate].
    #[arg(long, value_name = "TOML")]
    config: Option<PathBuf>,
    /// Fine-tune epochs per round.
    #[arg(long, default_value_t = 5)]
    epochs: usize,
    /// Fine-tune learning rate (cosine down to lr_min over each round's epochs).
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Samples per fine-tune epoch [default: the checkpoint's training's].
    #[arg(long, value_name = "N")]
    samples_per_epoch: Option<usize>,
    /// Closed-loop scoring: tracks per direction and seconds per track (drive sim's defaults).
    #[arg(long, default_value_t = 10)]
    sim_trials: usize,
    #[arg(long, default_value_t = 60.0)]
    sim_seconds: f32,
}

pub fn execute(a: Args, device: DeviceKind) -> Result<()> {
    anyhow::ensure!(a.epochs > 0, "--epochs must be at least 1");
    anyhow::ensure!((0.0..=1.0).contains(&a.beta), "--beta must be in [0, 1], got {}", a.beta);
    anyhow::ensure!(a.seconds >= 5.0 && a.sim_seconds >= 1.0, "--seconds must be at least 5 and --sim-seconds at least 1");
    let fine_tune = match &a.config {
        Some(p) => config::load(p)?.0,
        None => {
            let base = checkpoint::experiment(&a.checkpoint)?.map(|e| e.train).unwrap_or_default();
            config::TrainConfig { epochs: a.epochs, lr: a.lr, lr_schedule: LrSchedule::Cosine, lr_min: 1e-5, patience: None, ..base }
        }
    };
    fine_tune.check().context("the fine-tune's settings")?;
    let opts = Options {
        checkpoint: a.checkpoint,
        rounds: a.rounds,
        out: a.out.clone(),
        tracks: a.tracks,
        seconds: a.seconds,
        driver: a.driver,
        beta: a.beta,
        fine_tune,
        samples_per_epoch: a.samples_per_epoch,
        sim_trials: a.sim_trials,
        sim_seconds: a.sim_seconds,
        device,
        progress: true,
        interrupt: super::train::interrupt_flag(),
    };
    let s = dagger::run(&opts)?;
    println!("\n{:>5} {:>8} {:>9} {:>10} {:>12} {:>12} {:>10}", "round", "runs", "windows", "samples", "day", "night", "minutes");
    for r in &s.rounds {
        println!(
            "{:>5} {:>8} {:>9} {:>10} {:>11.1}% {:>11.1}% {:>10.1}",
            r.round,
            r.runs,
            r.windows_added,
            r.samples_trained,
            r.scored.day.autonomy * 100.0,
            r.scored.night.autonomy * 100.0,
            (r.collect_s + r.train_s + r.scored.wall_s) / 60.0
        );
    }
    println!("  autonomy on {}; wrote {}/{{dagger.json, autonomy.png, round-NN/}}", s.protocol, a.out.display());
    if s.interrupted {
        return Err(super::Interrupted("interrupted: rerun the same command to continue").into());
    }
    Ok(())
}
