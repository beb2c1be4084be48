//! `drive bench --train --layers`: a training step taken apart, per layer
//! and per kind of work, with each convolution's rate against the
//! machine's measured FMA peak. It answers "where does a step go and how
//! far is each part from the machine" on the user's own CPU, which a
//! `perf` profile answers only for those who can read one.
//!
//! The step is the trainer's: the batch handed over by a loader thread,
//! forward and MSE, backward, the gradients collected, Adam. drive's own
//! operations time themselves ([`crate::fast::profile`]); what is left of
//! the forward and backward passes is burn's ops (fully connected layers,
//! the loss, reshapes and concatenations, the autodiff graph).

use std::collections::HashMap;
use std::sync::mpsc::sync_channel;
use std::time::{Duration, Instant};

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::{BenchOptions, median};
use crate::fast::profile::{self, Entry, Part};
use crate::models::{CHANNELS, HEIGHT, ModelConfig, ModelKind, Net, STEPS, WIDTH};

/// One layer's share of a step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LayerRow {
    pub layer: String,
    /// Mean ms per step: the forward kernel (or the whole forward op), the
    /// input and weight gradient kernels (or the whole backward op), and
    /// the rest of the layer's work (layout conversions, activation derivative).
    pub forward_ms: f64,
    pub input_grad_ms: f64,
    pub weight_grad_ms: f64,
    pub other_ms: f64,
    pub share: f64,
    /// Convolutions: multiply-adds of the three kernels per step, their rate over the kernels' time and its share of the peak.
    pub mmacs: f64,
    pub gmacs: Option<f64>,
    pub peak_share: Option<f64>,
}

/// One kind of work over the whole step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PartRow {
    pub part: String,
    pub ms: f64,
    pub share: f64,
    pub gmacs: Option<f64>,
    pub peak_share: Option<f64>,
    /// Work that moves tensors rather than multiplying them: the bytes it
    /// moves per step (MB), their rate (GB/s) and its share of the measured bandwidth.
    #[serde(default)]
    pub mb: f64,
    #[serde(default)]
    pub gbs: Option<f64>,
    #[serde(default)]
    pub bandwidth_share: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainLayersReport {
    pub model: String,
    pub isa: String,
    pub threads: usize,
    pub batch: usize,
    pub iters: usize,
    /// The FMA peak of this many threads on this CPU (GMAC/s, measured).
    pub peak_gmacs: f64,
    /// The memory bandwidth of this many threads (GB/s, measured: `kernels::peak::bandwidth`).
    #[serde(default)]
    pub bandwidth_gbs: f64,
    pub median_step_ms: f64,
    pub samples_per_s: f64,
    /// Multiply-adds per sample by docs/speed.md's count (3 x the net's
    /// forward pass less its first convolution, whose input gradient
    /// training skips), their rate over the median step and its share of the peak.
    pub mmacs_per_sample: f64,
    pub gmacs: f64,
    pub peak_share: f64,
    /// The multiply-adds drive's kernels did (convolutions, LSTMs; not burn's fully connected layers).
    pub kernel_mmacs_per_sample: f64,
    /// Mean ms per step, which the rows share (the median is above).
    pub mean_step_ms: f64,
    /// What the step could take at best by each yardstick (ms): its
    /// counted multiply-adds at the FMA peak, and the bytes drive's
    /// operations move at the measured bandwidth. A step nearer the sum
    /// than the larger of the two has work that waits for memory.
    #[serde(default)]
    pub compute_floor_ms: f64,
    #[serde(default)]
    pub memory_floor_ms: f64,
    /// Mean ms per step in drive's multiply-add kernels alone (the
    /// convolutions' three passes and the LSTMs), and the share of the peak
    /// the step would reach were every other pass free: the counted
    /// multiply-adds over that time. A bound on what fusing the passes
    /// between kernels can give without the kernels themselves running faster.
    #[serde(default)]
    pub kernel_ms: f64,
    #[serde(default)]
    pub kernel_bound_share: f64,
    pub layers: Vec<LayerRow>,
    pub parts: Vec<PartRow>,
}

/// Per-step phase times of the timed steps.
#[derive(Default)]
struct Phases {
    handoff: Vec<Duration>,
    forward: Vec<Duration>,
    backward: Vec<Duration>,
    collect: Vec<Duration>,
    adam: Vec<Duration>,
}

fn mean_ms(v: &[Duration]) -> f64 {
    v.iter().map(Duration::as_secs_f64).sum::<f64>() * 1e3 / v.len().max(1) as f64
}

/// Trains `iters` steps after `warmup` on random data, on the calling
/// thread (the main one: see the CLI) and rayon's pool, drive's operations
/// timing themselves.
pub fn measure(kind: ModelKind, batch: usize, opts: &BenchOptions, peak_gmacs: f64, bandwidth_gbs: f64, isa: &str) -> TrainLayersReport {
    let device = opts.device.clone().autodiff();
    let mut net: Option<Net> = Some(ModelConfig::new(kind).init(&device));
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let xlen = batch * CHANNELS * HEIGHT * WIDTH;
    let host_x: Vec<f32> = Tensor::<1>::random([xlen], Distribution::Uniform(-0.5, 0.5), &opts.device).into_data().try_to_vec::<f32>().unwrap_or_default();
    let host_y: Vec<f32> = vec![0.1; batch * STEPS * 2];
    let steps = opts.warmup + opts.iters.max(1);
    // The trainer's hand-off: a batch that a loader thread filled waits in a
    // bounded channel; the step takes it and moves it into tensors. Filled
    // here before the clock starts, so no thread competes with the step
    // (the loader's own work is the loader's, not the step's).
    let (tx, rx) = sync_channel::<(Vec<f32>, Vec<f32>)>(1);
    let mut ph = Phases::default();
    let mut log: Vec<Entry> = Vec::new();
    for i in 0..steps {
        let timed = i >= opts.warmup;
        tx.send((host_x.clone(), host_y.clone())).expect("the receiver lives here");
        if timed {
            profile::start();
        }
        let t0 = Instant::now();
        let (xv, yv) = rx.recv().expect("a batch was sent");
        let x = Tensor::<4>::from_data(TensorData::new(xv, [batch, CHANNELS, HEIGHT, WIDTH]), &device);
        let y = Tensor::<3>::from_data(TensorData::new(yv, [batch, STEPS, 2]), &device);
        let t1 = Instant::now();
        let model = net.take().expect("model present between steps");
        let loss = (model.forward(x) - y).powi_scalar(2).mean();
        let t2 = Instant::now();
        let raw = loss.backward();
        let t3 = Instant::now();
        let grads = GradientsParams::from_grads(raw, &model);
        let t4 = Instant::now();
        net = Some(optim.step(1e-3, model, grads));
        let t5 = Instant::now();
        if timed {
            let mut step = profile::stop();
            profile::number_repeats(&mut step);
            log.extend(step);
            ph.handoff.push(t1 - t0);
            ph.forward.push(t2 - t1);
            ph.backward.push(t3 - t2);
            ph.collect.push(t4 - t3);
            ph.adam.push(t5 - t4);
        }
    }
    report(kind, batch, peak_gmacs, bandwidth_gbs, isa, &ph, &log)
}

fn report(kind: ModelKind, batch: usize, peak_gmacs: f64, bandwidth_gbs: f64, isa: &str, ph: &Phases, log: &[Entry]) -> TrainLayersReport {
    let n = ph.forward.len().max(1) as f64;
    let mut totals: Vec<Duration> = (0..ph.forward.len()).map(|i| ph.handoff[i] + ph.forward[i] + ph.backward[i] + ph.collect[i] + ph.adam[i]).collect();
    let mean_step = mean_ms(&totals);
    let median_step = median(&mut totals).as_secs_f64() * 1e3;
    let per_step = |secs: f64| secs * 1e3 / n;
    let rate = |macs: u64, ms: f64| (macs > 0 && ms > 0.0).then(|| macs as f64 / n / (ms * 1e-3) / 1e9);
    let share_of = |ms: f64| ms / mean_step.max(1e-12);
    let peak = |g: Option<f64>| g.map(|g| g / peak_gmacs.max(1e-9));
    let layers = layer_rows(log, n, per_step, &rate, &share_of, &peak);
    let mut parts = part_rows(log, n, bandwidth_gbs, per_step, &rate, &share_of, &peak);
    let (fwd_ops, bwd_ops): (f64, f64) = log.iter().fold((0.0, 0.0), |(f, b), e| if e.backward { (f, b + e.secs) } else { (f + e.secs, b) });
    let mut push = |name: &str, ms: f64| parts.push(PartRow { part: name.to_string(), ms, share: share_of(ms), gmacs: None, peak_share: None, mb: 0.0, gbs: None, bandwidth_share: None });
    push("burn's ops, forward (fully connected, loss, reshapes, concatenation)", (mean_ms(&ph.forward) - per_step(fwd_ops)).max(0.0));
    push("burn's ops, backward (their gradients, the autodiff graph)", (mean_ms(&ph.backward) - per_step(bwd_ops)).max(0.0));
    push("gradients collected per parameter", mean_ms(&ph.collect));
    push("Adam", mean_ms(&ph.adam));
    push("loader hand-off (channel receive, tensors)", mean_ms(&ph.handoff));
    // docs/speed.md's count: the forward pass, as many for the weight
    // gradients, and the input gradients of all but the first convolution.
    let first_conv = log.iter().find(|e| e.part == Part::Forward).map_or(0, |e| e.macs) as f64 / batch as f64;
    let mmacs_per_sample = (3.0 * crate::models::ModelInfo::of(kind, &Device::flex()).macs as f64 - first_conv) / 1e6;
    let gmacs = mmacs_per_sample * batch as f64 / median_step;
    let bytes_per_step = log.iter().map(|e| e.bytes).sum::<u64>() as f64 / n;
    let kernel_ms = per_step(log.iter().filter(|e| e.part.is_kernel()).map(|e| e.secs).sum());
    TrainLayersReport {
        model: kind.name().to_string(),
        isa: isa.to_string(),
        threads: rayon::current_num_threads(),
        batch,
        iters: ph.forward.len(),
        peak_gmacs,
        bandwidth_gbs,
        median_step_ms: median_step,
        samples_per_s: batch as f64 / (median_step * 1e-3),
        mmacs_per_sample,
        gmacs,
        peak_share: gmacs / peak_gmacs.max(1e-9),
        kernel_mmacs_per_sample: log.iter().map(|e| e.macs).sum::<u64>() as f64 / n / batch as f64 / 1e6,
        mean_step_ms: mean_step,
        compute_floor_ms: mmacs_per_sample * batch as f64 / peak_gmacs.max(1e-9),
        memory_floor_ms: bytes_per_step / (bandwidth_gbs.max(1e-9) * 1e9) * 1e3,
        kernel_ms,
        kernel_bound_share: mmacs_per_sample * batch as f64 / kernel_ms.max(1e-9) / peak_gmacs.max(1e-9),
        layers,
        parts,
    }
}

type Rate<'a> = &'a dyn Fn(u64, f64) -> Option<f64>;
type Frac<'a> = &'a dyn Fn(f64) -> f64;
type Peak<'a> = &'a dyn Fn(Option<f64>) -> Option<f64>;

/// Rows in the order the forward pass first met each layer.
fn layer_rows(log: &[Entry], steps: f64, per_step: impl Fn(f64) -> f64, rate: Rate, share_of: Frac, peak: Peak) -> Vec<LayerRow> {
    let mut order: Vec<String> = Vec::new();
    let mut by: HashMap<&str, [f64; 4]> = HashMap::new();
    let mut kernel_macs: HashMap<&str, (u64, f64)> = HashMap::new();
    for e in log {
        if !by.contains_key(e.layer.as_str()) {
            order.push(e.layer.clone());
        }
        let slot = match e.part {
            // BatchNorm's statistics and input gradient inside a convolution's image loop (the fused operation).
            Part::Norm | Part::NormGrad if e.layer.starts_with("conv") => 3,
            Part::Forward | Part::Norm | Part::Pool | Part::Dropout | Part::Lstm => 0,
            Part::InputGrad | Part::NormGrad | Part::PoolGrad | Part::DropoutGrad | Part::LstmGrad => 1,
            Part::WeightGrad => 2,
            Part::ActGrad | Part::Layout => 3,
        };
        by.entry(&e.layer).or_default()[slot] += e.secs;
        if e.macs > 0 {
            let k = kernel_macs.entry(&e.layer).or_default();
            k.0 += e.macs;
            k.1 += e.secs;
        }
    }
    order
        .iter()
        .map(|layer| {
            let t = by[layer.as_str()].map(&per_step);
            let (macs, kernel_secs) = kernel_macs.get(layer.as_str()).copied().unwrap_or((0, 0.0));
            let g = rate(macs, per_step(kernel_secs));
            LayerRow {
                layer: layer.clone(),
                forward_ms: t[0],
                input_grad_ms: t[1],
                weight_grad_ms: t[2],
                other_ms: t[3],
                share: share_of(t.iter().sum()),
                mmacs: macs as f64 / 1e6 / steps,
                gmacs: g,
                peak_share: peak(g),
            }
        })
        .collect()
}

fn part_name(p: Part, backward: bool) -> &'static str {
    match (p, backward) {
        (Part::Forward, _) => "convolutions, forward kernels",
        (Part::InputGrad, _) => "convolutions, input gradient kernels",
        (Part::WeightGrad, _) => "convolutions, weight gradient kernels and their sums",
        (Part::ActGrad, _) => "fused activations' derivatives",
        (Part::Layout, false) => "layout conversions, forward",
        (Part::Layout, true) => "layout conversions, backward",
        (Part::Norm, _) => "BatchNorm, forward",
        (Part::NormGrad, _) => "BatchNorm, backward",
        (Part::Pool, _) => "pooling, forward",
        (Part::PoolGrad, _) => "pooling, backward",
        (Part::Dropout, _) => "dropout, forward",
        (Part::DropoutGrad, _) => "dropout, backward",
        (Part::Lstm, _) => "LSTMs, forward",
        (Part::LstmGrad, _) => "LSTMs, backward",
    }
}

#[allow(clippy::too_many_arguments)]
fn part_rows(log: &[Entry], steps: f64, bandwidth_gbs: f64, per_step: impl Fn(f64) -> f64, rate: Rate, share_of: Frac, peak: Peak) -> Vec<PartRow> {
    let mut order: Vec<&'static str> = Vec::new();
    let mut by: HashMap<&'static str, (f64, u64, u64)> = HashMap::new();
    let mut sorted: Vec<&Entry> = log.iter().collect();
    sorted.sort_by_key(|e| (e.part, e.backward));
    for e in sorted {
        let name = part_name(e.part, e.backward);
        if !by.contains_key(name) {
            order.push(name);
        }
        let s = by.entry(name).or_default();
        s.0 += e.secs;
        s.1 += e.macs;
        s.2 += e.bytes;
    }
    order
        .into_iter()
        .map(|name| {
            let (secs, macs, bytes) = by[name];
            let ms = per_step(secs);
            let g = rate(macs, ms);
            let mb = bytes as f64 / steps / 1e6;
            let gbs = (bytes > 0 && ms > 0.0).then(|| mb / ms);
            let bandwidth_share = gbs.filter(|_| bandwidth_gbs > 0.0).map(|b| b / bandwidth_gbs);
            PartRow { part: name.to_string(), ms, share: share_of(ms), gmacs: g, peak_share: peak(g), mb, gbs, bandwidth_share }
        })
        .collect()
}
