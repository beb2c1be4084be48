//! Batch-1 inference speed, the figure that decides what runs on the car.
//! Medians, not means: the machines are shared and a single preempted
//! iteration should not move the number.

use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use serde::Serialize;

use crate::models::{CHANNELS, FRAMES, FrfcnStream, HEIGHT, ModelConfig, ModelKind, Net, WIDTH};

pub mod train_layers;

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
    /// The plan only: VisualBackProp saliency after a pass (F-RFCN: after
    /// the streamed frame's CNN pass), median ms, and as a share of that pass.
    pub saliency_median_ms: Option<f64>,
    pub saliency_share: Option<f64>,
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
        saliency_median_ms: None,
        saliency_share: None,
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
    // After the pass it explains: the window's, or F-RFCN's newest frame's.
    if kind == ModelKind::Frfcn {
        plan.embed(&x[..crate::facts::STEREO_CHANNELS * HEIGHT * WIDTH]);
    } else {
        plan.forward(&x);
    }
    let saliency = time(opts.iters, opts.warmup, || {
        std::hint::black_box(plan.saliency());
    });
    let mut r = result(kind, opts, "plan", Some(plan.isa().name().to_string()), plan.threads(), windowed, streaming);
    r.saliency_median_ms = Some(saliency.as_secs_f64() * 1e3);
    r.saliency_share = Some(saliency.as_secs_f64() / streaming.unwrap_or(windowed).as_secs_f64());
    Ok(r)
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

/// One step of the plan in `drive bench --layers`.
#[derive(Clone, Debug, Serialize)]
pub struct LayerTime {
    pub step: String,
    /// Mean over the timed passes (each step is timed inside every pass).
    pub ms: f64,
    /// Multiply-adds per window, their rate and its share of the measured FMA peak (convolutions only).
    pub mmacs: f64,
    pub gmacs: Option<f64>,
    pub peak_share: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct LayersReport {
    pub model: String,
    pub isa: String,
    pub threads: usize,
    pub peak: crate::kernels::peak::Peak,
    pub layers: Vec<LayerTime>,
    /// The whole windowed pass: median time, the net's multiply-adds (`drive models`), their rate and share of peak.
    pub pass_ms: f64,
    pub pass_mmacs: f64,
    pub pass_gmacs: f64,
    pub pass_peak_share: f64,
    /// Time outside the plan's steps: loading the input and, for F-RFCN, the LSTMs and head.
    pub rest_ms: f64,
}

/// Per step of the plan: time, multiply-adds, GMAC/s and share of `peak`
/// (this CPU's, measured: [`crate::kernels::peak::measure`]).
pub fn layers(kind: ModelKind, opts: &BenchOptions, peak: crate::kernels::peak::Peak) -> anyhow::Result<LayersReport> {
    use crate::plan::Plan;
    let net: Net = ModelConfig::new(kind).init(&opts.device);
    let mut plan = Plan::new(&net, opts.threads)?;
    let x: Vec<f32> = random_window(1, &opts.device).into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    for _ in 0..opts.warmup {
        std::hint::black_box(plan.forward(&x));
    }
    let pass = time(opts.iters, 0, || {
        std::hint::black_box(plan.forward(&x));
    });
    plan.start_profiling();
    let n = opts.iters.max(1);
    for _ in 0..n {
        std::hint::black_box(plan.forward(&x));
    }
    let share = |gmacs: f64| gmacs / peak.gmacs_all.max(1e-9);
    let macs = plan.step_macs();
    let layers: Vec<LayerTime> = plan
        .profile()
        .into_iter()
        .zip(macs)
        .map(|((step, secs), m)| {
            let s = secs / n as f64;
            let g = (m > 0).then(|| m as f64 / s.max(1e-12) / 1e9);
            LayerTime { step, ms: s * 1e3, mmacs: m as f64 / 1e6, gmacs: g, peak_share: g.map(share) }
        })
        .collect();
    let total_macs = crate::models::ModelInfo::of(kind, &opts.device).macs as f64;
    let pass_s = pass.as_secs_f64();
    let steps_ms: f64 = layers.iter().map(|l| l.ms).sum();
    Ok(LayersReport {
        model: kind.name().to_string(),
        isa: plan.isa().name().to_string(),
        threads: plan.threads(),
        peak,
        pass_ms: pass_s * 1e3,
        pass_mmacs: total_macs / 1e6,
        pass_gmacs: total_macs / pass_s / 1e9,
        pass_peak_share: share(total_macs / pass_s / 1e9),
        rest_ms: (pass_s * 1e3 - steps_ms).max(0.0),
        layers,
    })
}
