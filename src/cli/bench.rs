use std::io::Write;

use anyhow::Result;
use drive::bench::{self, BenchOptions};
use drive::device::DeviceKind;
use drive::models::ModelKind;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Net to measure; repeat or comma-separate for several (default: all four).
    #[arg(long, value_enum, value_delimiter = ',')]
    model: Vec<ModelKind>,
    /// Timed iterations; the figure is their median.
    #[arg(long, default_value_t = 30)]
    iters: usize,
    /// Untimed iterations first (allocator, caches, thread pool start-up).
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Print JSON (one object for one net, an array for several).
    #[arg(long)]
    json: bool,
    /// Measure training instead: samples per second of Adam steps at --batch.
    #[arg(long)]
    train: bool,
    /// Batch size for --train (the paper's: 32).
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Batch-1 inference on burn's own ops instead of drive's inference plan (the default on flex).
    #[arg(long)]
    stock: bool,
    /// Per layer of drive's inference plan: time, multiply-adds, GMAC/s and the share of this
    /// CPU's FMA peak (measured first by a microbenchmark on this machine), then the whole pass.
    /// With --train: a training step taken apart, per layer (forward, input gradient, weight
    /// gradient, the rest) and per kind of work (kernels, layout conversions, BatchNorm, pooling,
    /// dropout, LSTMs, burn's ops, Adam, the loader's hand-off), at one thread and at --threads.
    #[arg(long, conflicts_with = "stock")]
    layers: bool,
    /// Also write the results as a JSON array to FILE (the table still prints).
    #[arg(long, value_name = "FILE")]
    json_out: Option<std::path::PathBuf>,
}

pub fn execute(args: Args, device: DeviceKind, threads: usize) -> Result<()> {
    let kinds = if args.model.is_empty() { ModelKind::ALL.to_vec() } else { args.model.clone() };
    let opts = BenchOptions {
        iters: args.iters,
        warmup: args.warmup,
        device: device.device(),
        device_name: device.name().to_string(),
        plan: device == DeviceKind::Flex && !args.stock,
        threads,
    };
    let mut out = std::io::stdout().lock();
    if args.layers {
        anyhow::ensure!(opts.plan, "--layers times drive's own kernels, which run on --device flex");
        if args.train {
            drive::device::keep_freed_memory();
            return run_train_layers(&args, kinds, &opts, threads, &mut out);
        }
        return run_layers(&args, kinds, &opts, threads, &mut out);
    }
    if args.train {
        drive::device::keep_freed_memory();
        return run_train(&args, kinds, &opts, threads, &mut out);
    }
    if !args.json {
        let engine = if opts.plan { "drive's inference plan" } else { "burn's ops" };
        writeln!(out, "batch-1 inference, {engine}, device {}, {threads} threads, median of {} iterations", device.name(), args.iters)?;
        writeln!(out, "{:<11} {:>10} {:>10} {:>14} {:>14} {:>12} {:>11}", "model", "fps", "ms", "streaming fps", "streaming ms", "saliency ms", "of a pass")?;
    }
    let mut results = Vec::new();
    for kind in kinds {
        let r = bench::measure(kind, &opts)?;
        if !args.json {
            let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
            writeln!(
                out,
                "{:<11} {:>10.1} {:>10.2} {:>14} {:>14} {:>12} {:>11}",
                r.model,
                r.fps,
                r.median_ms,
                opt(r.streaming_fps, 1),
                opt(r.streaming_median_ms, 2),
                opt(r.saliency_median_ms, 2),
                r.saliency_share.map_or("-".to_string(), |s| format!("{:.0}%", s * 100.0))
            )?;
        }
        results.push(r);
    }
    if !args.json && opts.plan {
        writeln!(out, "saliency: VisualBackProp on the plan's feature maps after a pass (F-RFCN: the streamed frame's); `of a pass`: its time over that pass's.")?;
    }
    emit(&args, &results, &mut out)
}

fn run_train(args: &Args, kinds: Vec<ModelKind>, opts: &BenchOptions, threads: usize, out: &mut impl Write) -> Result<()> {
    if !args.json {
        writeln!(out, "training steps (Adam, batch {}), device {}, {threads} threads, median of {} steps", args.batch, opts.device_name, opts.iters)?;
        writeln!(out, "{:<11} {:>12} {:>10} {:>14}", "model", "samples/s", "ms/step", "peak RSS MB")?;
    }
    let mut results = Vec::new();
    for kind in kinds {
        let r = bench::train_step(kind, args.batch.max(1), opts);
        if !args.json {
            let rss = r.peak_rss_mb.map_or("-".to_string(), |m| format!("{m:.0}"));
            writeln!(out, "{:<11} {:>12.1} {:>10.1} {:>14}", r.model, r.samples_per_s, r.median_step_ms, rss)?;
        }
        results.push(r);
    }
    emit(args, &results, out)
}

fn run_layers(args: &Args, kinds: Vec<ModelKind>, opts: &BenchOptions, threads: usize, out: &mut impl Write) -> Result<()> {
    let peak = measure_peak(args, threads, out)?;
    let mut results = Vec::new();
    for kind in kinds {
        let r = bench::layers(kind, opts, peak)?;
        if !args.json {
            writeln!(out, "
{} ({} threads, {}), mean of {} passes per layer:", r.model, r.threads, r.isa, opts.iters)?;
            writeln!(out, "  {:<44} {:>8} {:>9} {:>8} {:>7}", "step", "ms", "MMAC", "GMAC/s", "peak")?;
            for l in &r.layers {
                let g = l.gmacs.map_or("-".to_string(), |g| format!("{g:.1}"));
                let p = l.peak_share.map_or("-".to_string(), |p| format!("{:.0}%", p * 100.0));
                writeln!(out, "  {:<44} {:>8.3} {:>9.1} {:>8} {:>7}", l.step, l.ms, l.mmacs, g, p)?;
            }
            writeln!(out, "  {:<44} {:>8.3}", "rest (input; F-RFCN: LSTMs and head)", r.rest_ms)?;
            writeln!(
                out,
                "  whole pass (median): {:.3} ms, {:.1} MMAC, {:.1} GMAC/s, {:.0}% of the {}-thread peak",
                r.pass_ms,
                r.pass_mmacs,
                r.pass_gmacs,
                r.pass_peak_share * 100.0,
                r.peak.threads
            )?;
        }
        results.push(r);
    }
    emit(args, &results, out)
}

/// Each net at one thread, then at `threads` if more. The one-thread
/// figures come from a child `drive --threads 1`: a training step must run
/// on the process's main thread with its own pool, as in `drive train`
/// (run inside a second rayon pool, F-RFCN's 200 MB activations came from
/// a worker thread's malloc arena and page-faulted anew every step, which
/// cost it 1.7x).
fn run_train_layers(args: &Args, kinds: Vec<ModelKind>, opts: &BenchOptions, threads: usize, out: &mut impl Write) -> Result<()> {
    let peak = measure_peak(args, threads, out)?;
    let mut results = Vec::new();
    for kind in kinds {
        if threads > 1 {
            let r = one_thread_child(args, kind, &peak)?;
            if !args.json {
                print_train_layers(&r, out)?;
            }
            results.push(r);
        }
        let (peak_gmacs, gbs) = if threads == 1 { (peak.gmacs_one, peak.gbs_one) } else { (peak.gmacs_all, peak.gbs_all) };
        let r = bench::train_layers::measure(kind, args.batch.max(1), opts, peak_gmacs, gbs, peak.isa);
        if !args.json {
            print_train_layers(&r, out)?;
        }
        results.push(r);
    }
    emit(args, &results, out)
}

/// The child is handed the one-thread peak and bandwidth the parent
/// measured ([`PEAK_ENV`], [`BANDWIDTH_ENV`]), so both report against the
/// same figures and the child spends no time measuring them again.
fn one_thread_child(args: &Args, kind: ModelKind, peak: &drive::kernels::peak::Peak) -> Result<bench::train_layers::TrainLayersReport> {
    let exe = std::env::current_exe()?;
    let (batch, iters, warmup) = (args.batch.to_string(), args.iters.to_string(), args.warmup.to_string());
    let argv = ["--threads", "1", "bench", "--train", "--layers", "--json", "--model", kind.name(), "--batch", &batch, "--iters", &iters, "--warmup", &warmup];
    let child = std::process::Command::new(&exe)
        .args(argv)
        .env(PEAK_ENV, peak.gmacs_one.to_string())
        .env(BANDWIDTH_ENV, peak.gbs_one.to_string())
        .stderr(std::process::Stdio::inherit())
        .output()?;
    anyhow::ensure!(child.status.success(), "the one-thread measurement (`{} {}`) failed: {}", exe.display(), argv.join(" "), child.status);
    Ok(serde_json::from_slice(&child.stdout)?)
}

fn print_train_layers(r: &bench::train_layers::TrainLayersReport, out: &mut impl Write) -> Result<()> {
    let pct = |v: Option<f64>| v.map_or("-".to_string(), |p| format!("{:.0}%", p * 100.0));
    let num = |v: Option<f64>| v.map_or("-".to_string(), |g| format!("{g:.1}"));
    writeln!(
        out,
        "\n{} training step, batch {}, {} thread{} ({}): median {:.1} ms, {:.1} samples/s; {:.1} MMAC a sample, {:.1} GMAC/s, {:.0}% of the {:.1} GMAC/s peak",
        r.model,
        r.batch,
        r.threads,
        if r.threads == 1 { "" } else { "s" },
        r.isa,
        r.median_step_ms,
        r.samples_per_s,
        r.mmacs_per_sample,
        r.gmacs,
        r.peak_share * 100.0,
        r.peak_gmacs
    )?;
    writeln!(out, "  per layer, mean ms of {} steps ({:.1} ms):", r.iters, r.mean_step_ms)?;
    writeln!(out, "  {:<38} {:>8} {:>8} {:>8} {:>8} {:>6} {:>8} {:>6}", "layer", "forward", "dinput", "dweight", "other", "step", "GMAC/s", "peak")?;
    for l in &r.layers {
        writeln!(
            out,
            "  {:<38} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>5.1}% {:>8} {:>6}",
            l.layer,
            l.forward_ms,
            l.input_grad_ms,
            l.weight_grad_ms,
            l.other_ms,
            l.share * 100.0,
            num(l.gmacs),
            pct(l.peak_share)
        )?;
    }
    writeln!(out, "  by kind of work:{:>62} {:>6} {:>8} {:>6} {:>8} {:>6} {:>9}", "ms", "step", "GMAC/s", "peak", "GB/s", "bandw.", "MB moved")?;
    for p in &r.parts {
        let mb = if p.mb > 0.0 { format!("{:.0}", p.mb) } else { "-".to_string() };
        writeln!(
            out,
            "  {:<68} {:>8.2} {:>5.1}% {:>8} {:>6} {:>8} {:>6} {:>9}",
            p.part,
            p.ms,
            p.share * 100.0,
            num(p.gmacs),
            pct(p.peak_share),
            num(p.gbs),
            pct(p.bandwidth_share),
            mb
        )?;
    }
    writeln!(
        out,
        "  floors: {:.1} ms of multiply-adds at the {:.1} GMAC/s peak, {:.1} ms of drive's tensor passes at the {:.1} GB/s bandwidth (sum {:.1} ms; the median step {:.1} ms)",
        r.compute_floor_ms,
        r.peak_gmacs,
        r.memory_floor_ms,
        r.bandwidth_gbs,
        r.compute_floor_ms + r.memory_floor_ms,
        r.median_step_ms
    )?;
    writeln!(
        out,
        "  kernels alone: {:.1} ms a step at their measured rates; with every other pass free the step would be at {:.0}% of the peak",
        r.kernel_ms,
        r.kernel_bound_share * 100.0
    )?;
    writeln!(out, "  (BatchNorm, pooling, dropout and LSTM rows: their whole backward op under dinput; other: layout conversions and the activation's derivative,")?;
    writeln!(out, "   and in a convolution with its BatchNorm fused, that BatchNorm's statistics and input gradient; the batchnorm row below it: the rest of that BatchNorm;")?;
    writeln!(out, "   a BatchNorm left pending between two convolutions has no row: the next one normalises as it loads and takes its backward sums on its dx conversion;")?;
    writeln!(out, "   a layer's GMAC/s: its kernels' multiply-adds over their time; the step's: 3 x the net's forward pass less its first convolution, over the median step;")?;
    writeln!(out, "   GB/s: the bytes a part's passes over whole tensors move to or from memory, over its time, and its share of the measured bandwidth)")?;
    Ok(())
}

/// The one-thread FMA peak (GMAC/s) and memory bandwidth (GB/s) a parent
/// `drive bench --train --layers` measured, for its one-thread child.
const PEAK_ENV: &str = "DRIVE_BENCH_ONE_THREAD_PEAK";
const BANDWIDTH_ENV: &str = "DRIVE_BENCH_ONE_THREAD_BANDWIDTH";

/// This CPU's FMA peak and memory bandwidth (microbenchmarks, or the
/// parent's one-thread figures in a child at one thread), printed unless --json.
fn measure_peak(args: &Args, threads: usize, out: &mut impl Write) -> Result<drive::kernels::peak::Peak> {
    let isa = drive::kernels::Isa::detect();
    let handed = |var: &str| std::env::var(var).ok().and_then(|v| v.parse::<f64>().ok()).filter(|g| *g > 0.0 && threads == 1);
    let peak = match (handed(PEAK_ENV), handed(BANDWIDTH_ENV)) {
        (Some(g), Some(gbs)) => drive::kernels::peak::Peak { isa: isa.name(), threads: 1, gmacs_one: g, gmacs_all: g, gbs_one: gbs, gbs_all: gbs },
        _ => drive::kernels::peak::measure(isa, threads),
    };
    if !args.json {
        writeln!(
            out,
            "FMA peak on this CPU ({}, measured): {:.1} GMAC/s on one thread, {:.1} on {} at once; memory bandwidth (y = a x + b over 64 MB a thread): {:.1} GB/s on one thread, {:.1} on {}",
            peak.isa, peak.gmacs_one, peak.gmacs_all, peak.threads, peak.gbs_one, peak.gbs_all, peak.threads
        )?;
    }
    Ok(peak)
}

/// `--json-out` keeps the array; `--json` prints one object for one net, an array for several.
fn emit<T: serde::Serialize>(args: &Args, results: &[T], out: &mut impl Write) -> Result<()> {
    if let Some(path) = &args.json_out {
        drive::fsutil::write_atomic(path, (serde_json::to_string_pretty(results)? + "\n").as_bytes())?;
    }
    if args.json {
        let text = match results {
            [one] => serde_json::to_string_pretty(one)?,
            many => serde_json::to_string_pretty(many)?,
        };
        writeln!(out, "{text}")?;
    }
    Ok(())
}
