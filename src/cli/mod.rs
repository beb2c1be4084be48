//! Command-line definition: every flag once, with its help text beside it.

mod bench;
mod dagger;
mod eval;
mod export;
mod inspect;
mod models;
mod pilot;
mod predict;
mod replay;
mod saliency;
mod sim;
mod synth;
mod train;

/// A long job stopped by Ctrl-C after saving its progress: not a failure,
/// but not done either, so main exits with 130 as a shell expects.
#[derive(Debug)]
pub struct Interrupted(pub &'static str);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl std::error::Error for Interrupted {}

use anyhow::Result;
use clap::{Parser, Subcommand};
use drive::device::{DeviceKind, init_threads};

#[derive(Parser, Debug)]
#[command(
    name = "drive",
    version,
    about = "Train, compare and deploy end-to-end driving nets for RC cars",
    long_about = "Train, compare and deploy end-to-end driving nets for RC cars.\n\n\
        Recorded runs (MCAP: ROS 2 CDR or Foxglove JSON) in, steering and motor commands out. \
        Implements FCN, SqueezeFCN and the recurrent F-RFCN of Hou, Hornauer and Zipser, \
        against an Nvidia PilotNet baseline."
)]
pub struct Cli {
    /// CPU threads for tensor kernels (default: all cores).
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,

    /// Compute backend: flex (burn's CPU backend with drive's kernels), ndarray (a CPU
    /// cross-check), wgpu or wgpu:N (a GPU through burn's wgpu backend, in a build with
    /// `--features wgpu`; N picks an adapter).
    #[arg(long, global = true, value_name = "DEVICE", default_value_t = DeviceKind::Flex)]
    pub device: DeviceKind,

    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// List the four nets: trainable parameters, multiply-adds, input and output shapes.
    Models(models::Args),
    /// Measure batch-1 inference speed (frames per second), or training throughput with --train.
    Bench(bench::Args),
    /// Record runs on the built-in simulated track as MCAP files.
    Synth(synth::Args),
    /// Report what an MCAP run holds: topics, rates, cameras, controls, usable windows.
    Inspect(inspect::Args),
    /// Train a net on recorded runs (or on the built-in default data).
    Train(train::Args),
    /// Compare nets as the paper's Tables 1, 2 and 3, or score one checkpoint offline.
    Eval(eval::Args),
    /// Let a trained net drive the built-in track in closed loop (the paper's Table 3).
    Sim(sim::Args),
    /// Teach a net to recover from its own mistakes: it drives, the expert labels, it fine-tunes (DAgger).
    Dagger(dagger::Args),
    /// Export a checkpoint for the car: ONNX (one graph, or F-RFCN's streaming halves) and PyTorch safetensors.
    Export(export::Args),
    /// Run a checkpoint over a recording as the car would; write the predictions as MCAP (Foxglove) or JSON.
    Predict(predict::Args),
    /// Drive a ROS 2 car: a node over DDS (no ROS install) from its cameras to its command topics.
    Pilot(pilot::Args),
    /// Publish a recording's ROS 2 topics into DDS at their recorded timing (as `ros2 bag play`).
    Replay(replay::Args),
    /// Where a net looks: VisualBackProp saliency checked against the path's edges on held-out tracks.
    Saliency(saliency::Args),
}

pub fn execute(cli: Cli) -> Result<()> {
    // The node shares its cores with the camera driver and DDS's own threads:
    // one kernel thread answered in 2.4 ms p50 where two took 10 ms (docs/deploy.md).
    let threads = init_threads(cli.threads.or(matches!(cli.command, Command::Pilot(_)).then_some(1)));
    let device = cli.device;
    if !matches!(cli.command, Command::Synth(_) | Command::Inspect(_) | Command::Replay(_)) {
        device.check()?;
    }
    match cli.command {
        Command::Models(a) => models::execute(a, device),
        Command::Bench(a) => bench::execute(a, device, threads),
        Command::Synth(a) => synth::execute(a),
        Command::Inspect(a) => inspect::execute(a),
        Command::Train(a) => train::execute(a, device),
        Command::Eval(a) => eval::execute(a, device),
        Command::Sim(a) => sim::execute(a, device),
        Command::Dagger(a) => dagger::execute(a, device),
        Command::Export(a) => export::execute(a, device),
        Command::Predict(a) => predict::execute(a, device, threads),
        Command::Pilot(a) => pilot::execute(a, device, threads),
        Command::Replay(a) => replay::execute(a),
        Command::Saliency(a) => saliency::execute(a, device, threads),
    }
}
