//! Batch-1 inference speed, the figure that decides what runs on the car.
//! Medians, not means: the machines are shared and a single preempted
//! iteration should not move the number.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use serde::Serialize;

use crate::models::{CHANNELS, FRAMES, FrfcnStream, HEIGHT, ModelConfig, ModelKind, Net, WIDTH};

#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub model: String,
    pub device: String,
    /// `plan` (drive's batch-1 inference plan) or `burn` (burn's own ops on the device).
    pub engine: String,
    /// Instruction set the plan's kernels ran on.
    pub isa: Option<String>,
    pub threads: usize,
    pub iters: usize,
    /// Windowed forward passes per second (one full 6-frame window each).
    pub fps: f64,
    pub median_ms: f64,
    /// F-RFCN only: control steps per second with the streaming predictor
    /// (one new stereo frame per step, five cached embeddings).
    pub streaming_fps: Option<f64>,
    pub streaming_median_ms: Option<f64>,
}

pub struct BenchOptions {
    pub iters: usize,
    pub warmup: usize,
    pub device: Device,
    pub device_name: String,
    /// Batch-1 inference on drive's plan (the default on flex) instead of burn's ops.
    pub plan: bool,
    pub threads: usize,
}

pub fn median(samples: &mut [Duration]) -> Duration {
    assert!(!samples.is_empty(), "median of no samples");
    samples.sort();
    let n = samples.len();
    if n % 2 == 1 { samples[n / 2] } else { (samples[n / 2 - 1] + samples[n / 2]) / 2 }
}

fn time<F: FnMut()>(iters: usize, warmup: usize, mut f: F) -> Duration {
    for _ in 0..warmup {
        f();
    }
    let mut samples: Vec<Duration> = (0..iters.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    median(&mut samples)
}

/// Random pixels in the nets' input range, `u8 / 255 - 0.5`.
pub fn random_window(batch: usize, device: &Device) -> Tensor<4> {
    Tensor::random([batch, CHANNELS, HEIGHT, WIDTH], Distribution::Uniform(-0.5, 0.5), device)
}

pub fn measure(kind: ModelKind, opts: &BenchOptions) -> anyhow::Result<BenchResult> {
    if opts.plan {
        return run_plan(kind, opts);
    }
    let net: Net = ModelConfig::new(kind).init(&opts.device).valid();
    let x = random_window(1, &opts.device);
    // Reading the result back forces the work to finish on lazy backends.
    let windowed = time(opts.iters, opts.warmup, || {
        let _ = net.forward(x.clone()).into_data();
    });
    let streaming = match &net {
        Net::Frfcn(m) => {
            let mut stream = FrfcnStream::new(m);
            let frame = Tensor::<4>::random([1, 6, HEIGHT, WIDTH], Distribution::Uniform(-0.5, 0.5), &opts.device);
            for _ in 0..FRAMES - 1 {
                let _ = stream.push(frame.clone());
            }
            Some(time(opts.iters, opts.warmup, || {
                let y = stream.push(frame.clone()).expect("six frames were pushed");
                let _ = y.into_data();
            }))
        }
        _ => None,
    };
    Ok(result(kind, opts, "burn", None, rayon::current_num_threads(), windowed, streaming))
}

fn result(kind: ModelKind, opts: &BenchOptions, engine: &str, isa: Option<String>, threads: usize, windowed: Duration, streaming: Option<Duration>) -> BenchResult {
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    BenchResult {
        model: kind.name().to_string(),
        device: opts.device_name.clone(),
        engine: engine.to_string(),
        isa,
        threads,
        iters: opts.iters,
        fps: 1.0 / windowed.as_secs_f64(),
        median_ms: ms(windowed),
        streaming_fps: streaming.map(|d| 1.0 / d.as_secs_f64()),
        streaming_median_ms: streaming.map(ms),
    }
}

/// The same on drive's inference plan: a window in, twelve steps out;
/// F-RFCN streaming is one `embed` of the new frame and one `predict`.
fn run_plan(kind: ModelKind, opts: &BenchOptions) -> anyhow::Result<BenchResult> {
    use crate::plan::Plan;
    let net: Net = ModelConfig::new(kind).init(&opts.device);
    let mut plan = Plan::new(&net, opts.threads)?;
    let x: Vec<f32> = random_window(1, &opts.device).into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let windowed = time(opts.iters, opts.warmup, || {
        std::hint::black_box(plan.forward(&x));
    });
    let streaming = (kind == ModelKind::Frfcn).then(|| {
        let frame = &x[..crate::facts::STEREO_CHANNELS * HEIGHT * WIDTH];
        let mut emb: Vec<[f32; 32]> = (0..FRAMES).map(|_| plan.embed(frame)).collect();
        time(opts.iters, opts.warmup, || {
            emb.remove(0);
            emb.push(plan.embed(frame));
            std::hint::black_box(plan.predict(&emb));
        })
    });
    if std::env::var_os("DRIVE_PLAN_PROFILE").is_some() {
        let prof = plan.profile();
        let total: f64 = prof.iter().map(|p| p.1).sum();
        for (what, t) in prof {
            eprintln!("{kind} {:5.1}% {what}", 100.0 * t / total);
        }
    }
    Ok(result(kind, opts, "plan", Some(plan.isa().name().to_string()), plan.threads(), windowed, streaming))
}

#[derive(Clone, Debug, Serialize)]
pub struct TrainBenchResult {
    pub model: String,
    pub device: String,
    pub threads: usize,
    pub batch: usize,
    pub iters: usize,
    /// Training samples per second: batch / median step time.
    pub samples_per_s: f64,
    pub median_step_ms: f64,
    /// Peak resident memory while this net trained (Linux; None elsewhere).
    pub peak_rss_mb: Option<f64>,
}

/// Starts a new peak-RSS measurement (Linux: resets the process's high-water mark).
fn reset_peak_rss() {
    #[cfg(target_os = "linux")]
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The process's peak resident memory since the last reset, in MB.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// One Adam step (the paper's: lr 1e-3, epsilon 1e-8) on a random batch of
/// `batch` windows, timed: forward, MSE, backward, update.
pub fn train_step(kind: ModelKind, batch: usize, opts: &BenchOptions) -> TrainBenchResult {
    use burn::optim::{AdamConfig, GradientsParams};
    reset_peak_rss();
    let device = opts.device.clone().autodiff();
    let mut net: Option<Net> = Some(ModelConfig::new(kind).init(&device));
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let x = random_window(batch, &device);
    let y = Tensor::<3>::random([batch, crate::models::STEPS, 2], Distribution::Uniform(0.0, 1.0), &device);
    let step = time(opts.iters, opts.warmup, || {
        let model = net.take().expect("model present between steps");
        let loss = (model.forward(x.clone()) - y.clone()).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        net = Some(optim.step(1e-3, model, grads));
    });
    TrainBenchResult {
        model: kind.name().to_string(),
        device: opts.device_name.clone(),
        threads: rayon::current_num_threads(),
        batch,
        iters: opts.iters,
        samples_per_s: batch as f64 / step.as_secs_f64(),
        median_step_ms: step.as_secs_f64() * 1e3,
        peak_rss_mb: peak_rss_mb(),
    }
}
