use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, bail};
use drive::device::DeviceKind;
use drive::eval::saliency::{CheckOptions, Figures, check};

#[derive(clap::Args, Debug)]
#[command(long_about = "Check that a net's saliency (VisualBackProp on its feature maps) means something, on \
    the built-in world, whose renderer knows which pixels show the path's edges.\n\n\
    The expert drives held-out tracks (the closed-loop protocol's seeds, day and night); for each window \
    the check reports the saliency mass on the edge pixels against their share of the image (1 is a map \
    blind to the edges), the same for the net with freshly initialised weights (a map that does not \
    change with the weights shows the image, not the net), and how far the step-0 steering moves when \
    the most salient 5% of pixels are set to grey against 5% chosen at random. The same figures follow \
    for a cross-check, input gradient x input on the newest frame (autodiff through the net in \
    inference mode).")]
pub struct Args {
    /// Checkpoint folder(s): OUT/best, OUT/last, or a shipped models/NET; repeat for several.
    #[arg(long, required = true, value_name = "DIR")]
    checkpoint: Vec<PathBuf>,
    /// Windows scored per net (each its newest frame, both cameras).
    #[arg(long, default_value_t = 200)]
    frames: usize,
    /// Picks the tracks and the random pixels of the deletion check.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Share of each camera's pixels the deletion check blanks.
    #[arg(long, default_value_t = 0.05)]
    blank: f64,
    /// Also write the first 8 windows' left camera with its saliency, and
    /// with the edge pixels the check counts in red, as PNGs into DIR.
    #[arg(long, value_name = "DIR")]
    png: Option<PathBuf>,
    /// Print JSON (an array, one object per checkpoint).
    #[arg(long)]
    json: bool,
}

pub fn execute(args: Args, device: DeviceKind, threads: usize) -> Result<()> {
    if device != DeviceKind::Flex {
        bail!("drive saliency runs on the inference plan (--device flex)");
    }
    if !(0.0..1.0).contains(&args.blank) || args.blank == 0.0 {
        bail!("--blank {} is not a share of the pixels in (0, 1)", args.blank);
    }
    let o = CheckOptions { frames: args.frames, seed: args.seed, blank: args.blank, threads, png: args.png.clone() };
    let mut all: Vec<Figures> = Vec::new();
    for ck in &args.checkpoint {
        let (net, meta) = drive::checkpoint::load(ck, &device.device())?;
        eprintln!("drive: saliency of {} ({}) on {} windows of held-out tracks", ck.display(), meta.model.kind, o.frames);
        all.push(check(&net, &meta.model, &ck.display().to_string(), &o)?);
    }
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&all)?)?;
        return Ok(());
    }
    writeln!(out, "{:<22} {:>6} {:>10} {:>10} {:>8} {:>11} {:>12} {:>11} {:>10} {:>12}", "checkpoint", "frames", "edge share", "edge mass", "ratio", "random init", "del salient", "del random", "fwd ms", "saliency ms")?;
    for f in &all {
        writeln!(
            out,
            "{:<22} {:>6} {:>9.1}% {:>9.1}% {:>7.2}x {:>10.2}x {:>12.4} {:>11.4} {:>10.2} {:>12.2}",
            f.net,
            f.frames,
            f.edge_share * 100.0,
            f.edge_mass * 100.0,
            f.edge_ratio,
            f.random_init_edge_ratio,
            f.deletion_salient,
            f.deletion_random,
            f.forward_ms,
            f.saliency_ms
        )?;
    }
    writeln!(out, "\ncross-check, input gradient x input (newest frame):")?;
    writeln!(out, "{:<22} {:>8} {:>11} {:>12}", "checkpoint", "ratio", "random init", "del salient")?;
    for f in &all {
        writeln!(out, "{:<22} {:>7.2}x {:>10.2}x {:>12.4}", f.net, f.gradient_edge_ratio, f.gradient_random_init_edge_ratio, f.gradient_deletion_salient)?;
    }
    writeln!(out, "\nratio: saliency mass on path-edge pixels / their share of the image (1 = blind to the edges); random init: the same net, fresh weights.")?;
    writeln!(out, "del: mean |change of step-0 steering| (0..1) with the most salient / random {:.0}% of each camera's pixels grey in all six frames.", o.blank * 100.0)?;
    Ok(())
}
