use std::path::PathBuf;

use anyhow::{Result, bail};
use drive::device::DeviceKind;
use drive::eval::{claims, closed, compare, offline};
use drive::models::ModelKind;
use drive::train::config::TrainConfig;

use super::train::{ProtocolFlags, interrupt_flag};

#[derive(clap::Args, Debug)]
#[command(after_help = "Without --checkpoint: the paper's experiment. Each net is trained under the same \
protocol (data, split, epochs, seeds) into OUT/NET/seedK, then the convergence figures are printed as the \
paper's Table 1 (full sampling) or Table 2 (--sparse 0.1), each net's best checkpoint of each seed drives \
the closed-loop protocol of `drive sim` (a day pass and a mixed-lighting pass: Table 3, unless --no-sim), and \
all is written to OUT/report.md, OUT/report.json and OUT/loss.png (every net's validation curve). With \
--tables: Tables 1 and 3 in OUT/full, Table 2 in OUT/sparse, and OUT/report.md with all three and a verdict \
on each of the paper's claims. Finished runs and drives in OUT are reused and interrupted ones resumed, \
so Ctrl-C and rerunning the same command picks up where it stopped. configs/tables.toml is the preset \
for the full comparison (the large built-in data set, --patience, an epoch cap).\n\n\
With --checkpoint: offline errors of that net on held-out runs (the validation runs of its training split, \
or every run of --data if it was trained on other data): MSE over all 12x2 outputs, RMSE and MAE of \
steering and motor at step 0 and per step, next to always predicting the training mean.")]
pub struct Args {
    /// Score this trained checkpoint offline instead of training nets.
    #[arg(long, value_name = "DIR")]
    checkpoint: Option<PathBuf>,
    /// Nets to compare.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fcn,squeezefcn,frfcn,nvidia")]
    models: Vec<ModelKind>,
    #[command(flatten)]
    protocol: ProtocolFlags,
    /// Train every net with seeds 1..=N and report mean and spread.
    #[arg(long, default_value_t = 1, value_name = "N")]
    seeds: u64,
    /// Output folder [default: out/eval, out/eval-sparse with --sparse, out/tables with --tables].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// All three tables in one run: full sampling (Table 1) and its nets driving (Table 3) in
    /// OUT/full, sparse sampling (Table 2, --sparse or 0.1) in OUT/sparse, and the paper's claims checked.
    #[arg(long, conflicts_with = "checkpoint")]
    tables: bool,
    /// With --tables: the sparse half's epoch cap [default: the config's [tables] sparse_epochs, or --epochs].
    #[arg(long, value_name = "N", requires = "tables")]
    sparse_epochs: Option<usize>,
    /// Skip the closed-loop drives (Table 3).
    #[arg(long)]
    no_sim: bool,
    /// Closed loop: tracks per direction (both directions are driven).
    #[arg(long, default_value_t = 10, value_name = "N")]
    sim_trials: usize,
    /// Closed loop: seconds per trial.
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    sim_seconds: f32,
    /// With --checkpoint: write predicted vs recorded steering and motor over a held-out run to this PNG.
    #[arg(long, value_name = "PNG", requires = "checkpoint")]
    plot: Option<PathBuf>,
    /// With --checkpoint: at most this many held-out windows (evenly spaced, at 10 Hz).
    #[arg(long, default_value_t = 1500, value_name = "N")]
    max_windows: usize,
    /// Print JSON instead of tables.
    #[arg(long)]
    json: bool,
    /// Train only the K-th of N slices of the trainings (nets x seeds, and with --tables both
    /// samplings: 24 for the preset) into OUT and drive them for Table 3, for a job array over
    /// machines; a final run without --shard finds them done and writes the report. A training another
    /// live process holds is skipped, so two processes on one slice share it.
    #[arg(long, value_name = "K/N", conflicts_with = "checkpoint")]
    shard: Option<compare::Shard>,
    /// Train and drive nothing: write the report if every training and drive of the comparison is
    /// done, else list what is not (not started, part-way, being trained and by whom) and exit 1. The
    /// last job of a scheduler's array (after the shards, `afterok`).
    #[arg(long, conflicts_with_all = ["checkpoint", "shard"])]
    report: bool,
}

pub fn execute(a: Args, device: DeviceKind) -> Result<()> {
    drive::device::keep_freed_memory();
    if let Some(ck) = &a.checkpoint {
        return run_offline(&a, ck.clone(), device);
    }
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let (train, data) = a.protocol.protocol()?;
    let mut models: Vec<ModelKind> = Vec::new();
    for m in &a.models {
        if !models.contains(m) {
            models.push(*m);
        }
    }
    if a.sim_trials == 0 || a.sim_seconds.is_nan() || a.sim_seconds < 1.0 {
        bail!("--sim-trials must be at least 1 and --sim-seconds at least 1");
    }
    let closed_loop = (!a.no_sim).then_some(closed::Protocol { trials: a.sim_trials, seconds: a.sim_seconds, seed: 1 });
    let command = std::env::args().collect::<Vec<_>>().join(" ");
    let interrupt = interrupt_flag();
    let plan = |out: PathBuf, train: TrainConfig, data: drive::runs::config::DataConfig, closed_loop: Option<closed::Protocol>| compare::Plan {
        models: models.clone(),
        seeds: (1..=a.seeds).collect(),
        base: a.protocol.experiment(ModelKind::Frfcn, train, data),
        out,
        device,
        interrupt: interrupt.clone(),
        progress: true,
        command: command.clone(),
        closed_loop,
        shard: a.shard,
        first_index: 0,
        report_only: a.report,
    };
    if a.tables {
        let out = a.out.clone().unwrap_or_else(|| PathBuf::from("out/tables"));
        let from_config = match &a.protocol.config {
            Some(p) => drive::train::config::load_tables(p)?.sparse_epochs,
            None => None,
        };
        let sparse_epochs = a.sparse_epochs.or(from_config).unwrap_or(train.epochs);
        if sparse_epochs == 0 {
            bail!("--sparse-epochs must be at least 1");
        }
        let full = plan(out.join("full"), train.clone(), drive::runs::config::DataConfig { sparse: None, ..data.clone() }, closed_loop.clone());
        let sparse_data = drive::runs::config::DataConfig { sparse: Some(data.sparse.unwrap_or(0.1)), ..data.clone() };
        let sparse = compare::Plan {
            first_index: models.len() * a.seeds as usize,
            ..plan(out.join("sparse"), TrainConfig { epochs: sparse_epochs, ..train.clone() }, sparse_data, None)
        };
        return run_tables(&a, &full, &sparse, &out, &command);
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(if data.sparse.is_some() { "out/eval-sparse" } else { "out/eval" }));
    let p = plan(out.clone(), train.clone(), data.clone(), closed_loop);
    let report = match compare::execute(&p)? {
        compare::Outcome::Report(r) => r,
        compare::Outcome::Shard { trained, of, held } => return shard_done(trained, of, held, &out),
        compare::Outcome::Interrupted => return interrupted(),
        compare::Outcome::Missing(m) => return not_done(m),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", compare::render_text(&report));
        let cl = if report.sparse.is_some() { claims::check(None, Some(&report)) } else { claims::check(Some(&report), None) };
        if a.seeds > 1 {
            print!("{}", claims::render_text(&cl));
        }
        println!("  wrote {}/{{report.md, report.json, loss.png}}", out.display());
    }
    Ok(())
}

/// `--tables`: the full half, then the sparse half, then the claims and the report.
fn run_tables(a: &Args, full: &compare::Plan, sparse: &compare::Plan, out: &std::path::Path, command: &str) -> Result<()> {
    // An interrupted full half stops here: the sparse half would only
    // start its first training to be interrupted at once.
    let full_outcome = compare::execute(full)?;
    if matches!(full_outcome, compare::Outcome::Interrupted) {
        return interrupted();
    }
    let (rf, rs) = match (full_outcome, compare::execute(sparse)?) {
        (compare::Outcome::Report(f), compare::Outcome::Report(s)) => (f, s),
        (f, s) if a.report => {
            let lines = [f, s].into_iter().flat_map(|o| if let compare::Outcome::Missing(m) = o { m } else { Vec::new() });
            return not_done(lines.collect());
        }
        (compare::Outcome::Shard { trained: a1, of: b1, held: h1 }, compare::Outcome::Shard { trained: a2, of: b2, held: h2 }) => {
            return shard_done(a1 + a2, b1 + b2, h1 + h2, out);
        }
        _ => return interrupted(),
    };
    let cl = claims::check(Some(&rf), Some(&rs));
    // Past three seeds, the verdicts at the first three stay beside them (what more seeds changed).
    let three = (rf.seeds.len() > 3).then(|| claims::check_seeds(Some(&rf), Some(&rs), &|s| s <= 3));
    let md = compare::render_tables_markdown(command, &rf, &rs, &cl, three.as_deref().map(|c| ("seeds 1-3", c)));
    drive::fsutil::write_atomic(&out.join("report.md"), md.as_bytes())?;
    let js = serde_json::json!({ "command": command, "claims": cl, "claims_seeds_1_3": three, "full": rf, "sparse": rs });
    drive::fsutil::write_atomic(&out.join("report.json"), (serde_json::to_string_pretty(&js)? + "\n").as_bytes())?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&js)?);
    } else {
        print!("{}{}{}", compare::render_text(&rf), compare::render_text(&rs), claims::render_text(&cl));
        println!("  wrote {}/report.md and report.json (the runs in {0}/full and {0}/sparse)", out.display());
    }
    Ok(())
}

fn shard_done(trained: usize, of: usize, held: usize, out: &std::path::Path) -> Result<()> {
    let skipped = if held > 0 { format!(" ({held} more of its slice skipped: other processes are training them)") } else { String::new() };
    println!(
        "drive eval: this shard's {trained} of the {of} trainings are done in {}{skipped}; once every shard is, the same command \
         without --shard writes the report (Table 3 included)",
        out.display()
    );
    Ok(())
}

/// `--report` with work left: what is left, and a failing exit status.
fn not_done(missing: Vec<String>) -> Result<()> {
    bail!("drive eval --report: {} training(s) or drive(s) not done, so no report was written:\n  {}", missing.len(), missing.join("\n  "))
}

fn interrupted() -> Result<()> {
    Err(super::Interrupted("drive eval: interrupted; run the same command again to continue").into())
}

fn run_offline(a: &Args, checkpoint: PathBuf, device: DeviceKind) -> Result<()> {
    let p = &a.protocol;
    if p.sparse.is_some() || p.epochs.is_some() || p.patience.is_some() || a.seeds != 1 || p.config.is_some() || p.samples_per_epoch.is_some() || p.split.is_some() || p.val_data.is_some() {
        bail!("--checkpoint scores a trained net; --sparse, --epochs, --patience, --seeds, --config, --samples-per-epoch, --split and --val-data are for comparing nets");
    }
    let o = offline::Options {
        checkpoint,
        data: a.protocol.data.clone(),
        topics: a.protocol.topics.clone(),
        max_windows: a.max_windows,
        plot: a.plot.clone(),
        device,
        progress: !a.json,
    };
    let r = offline::score(&o)?;
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)?;
        offline::write_json(&out.join("offline.json"), &r)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!("\n{} ({}, {} params) on {} held-out windows from {} run(s): {}", r.checkpoint, r.model, r.params, r.windows, r.runs.len(), r.held_out);
    println!(
        "  errors in recorded units: steering = {} ({:.4}..{:.4}), motor = {} ({:.4}..{:.4})",
        r.steering.what, r.steering.min, r.steering.max, r.motor.what, r.motor.min, r.motor.max
    );
    println!("  {:<22} {:>10} {:>16}", "", "net", "training mean");
    println!("  {:<22} {:>10.6} {:>16.6}", "MSE, 12x2 (0..1 scale)", r.net.mse, r.mean_baseline.mse);
    let (us, um) = (r.steering.span(), r.motor.span());
    // Two decimals for wide scales (0..99), four for radians or m/s.
    let fmt = |v: f64, span: f64, w: usize| if span.abs() >= 10.0 { format!("{v:>w$.2}") } else { format!("{v:>w$.4}") };
    for (label, f, span) in [
        ("steering RMSE, step 0", (|e: &offline::StepErr| e.rmse_steering) as fn(&offline::StepErr) -> f64, us),
        ("steering MAE, step 0", |e| e.mae_steering, us),
        ("motor RMSE, step 0", |e| e.rmse_motor, um),
        ("motor MAE, step 0", |e| e.mae_motor, um),
    ] {
        println!("  {:<22} {} {}", label, fmt(f(&r.net.step0) * span, span, 10), fmt(f(&r.mean_baseline.step0) * span, span, 16));
    }
    let last = r.net.per_step.len().saturating_sub(1);
    println!("\n  per step (0 = now, {last} = {:.1} s ahead): RMSE steering / motor, net vs training mean", last as f64 * r.step_s);
    for (n, b) in r.net.per_step.iter().zip(&r.mean_baseline.per_step) {
        println!(
            "  step {:>2} ({:.1} s)  {} / {}   vs {} / {}",
            n.step,
            n.step as f64 * r.step_s,
            fmt(n.rmse_steering * us, us, 7),
            fmt(n.rmse_motor * um, um, 7),
            fmt(b.rmse_steering * us, us, 7),
            fmt(b.rmse_motor * um, um, 7)
        );
    }
    println!("  training mean from {}", r.baseline_from);
    if let Some(p) = &a.plot {
        println!("  wrote {}", p.display());
    }
    Ok(())
}
