//! A trained net in a car's control loop: push each new stereo frame (JPEG
//! bytes or RGB pixels, any size), get the command to send now in the
//! topic map's units once six frames are in. Frames are resized and scaled
//! exactly as training did; F-RFCN runs streaming (one CNN pass per frame,
//! [`FrfcnStream`]), the other nets on the window of their last six frames.
//!
//! A car's loop pushes every frame its camera gives with the frame's stamp
//! (`push_jpeg_at` and its siblings). The pilot keeps the last 0.6 s of
//! frames (F-RFCN: their embeddings, one CNN pass per frame) and answers
//! with a command whenever one is due on its own 0.1 s grid ([`Spacing`]:
//! ten a second), from the frames nearest 0.1, 0.2, ... 0.5 s before it,
//! exactly as training picked a window's frames, so any camera rate works
//! and a command equals `drive predict`'s for that frame. The stamp-less
//! `push_*` take every frame given as the next step, for a caller that
//! spaces frames itself (`drive sim` at 30 Hz looks at every third tick).
//!
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! let engine = drive::pilot::Engine::all_cores();
//! let mut pilot = drive::pilot::Pilot::load(std::path::Path::new("models/frfcn"), &engine)?;
//! # let (stamp_ns, left_jpeg, right_jpeg): (u64, Vec<u8>, Vec<u8>) = (0, vec![], vec![]);
//! if let Some(cmd) = pilot.push_jpeg_at(stamp_ns, &left_jpeg, &right_jpeg)? {
//!     println!("steering {} motor {}", cmd.steering, cmd.motor);
//! }
//! # Ok(()) }
//! ```

use std::collections::VecDeque;
use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use image::RgbImage;

use crate::checkpoint;
use crate::device::DeviceKind;
use crate::models::frfcn::{EMBED, FrfcnStream};
use crate::models::{CHANNELS, FRAMES, HEIGHT, ModelKind, Net, STEPS, WIDTH};
use crate::plan::Plan;
use crate::runs::decode;
use crate::runs::loader::{pixel_lut, write_planes};
use crate::topics::TopicMap;

/// Floats in one stereo frame as the nets take it: left RGB planes, then right.
const STEREO: usize = crate::facts::STEREO_CHANNELS * HEIGHT * WIDTH;

/// What the net says once it has six frames.
#[derive(Clone, Debug, PartialEq)]
pub struct Command {
    /// Step-0 steering and motor in the topic map's recorded units.
    pub steering: f64,
    pub motor: f64,
    /// The same in the nets' [0, 1] scale.
    pub scaled: [f32; 2],
    /// All twelve steps, `[0, 1]` scale, 0.1 s apart; step 0 first.
    pub steps: Vec<[f32; 2]>,
}

/// What runs the net: drive's batch-1 inference plan (the fast path on
/// the CPU) or burn's own ops on a device (the cross-check, and any device
/// the plan does not cover).
#[derive(Clone, Debug)]
pub enum Engine {
    Plan { threads: usize },
    Burn(Device),
}

impl Engine {
    /// The plan for `flex` (with `threads` threads), burn's ops otherwise.
    pub fn for_device(kind: DeviceKind, threads: usize) -> Self {
        match kind {
            DeviceKind::Flex => Engine::Plan { threads },
            other => Engine::Burn(other.device()),
        }
    }

    /// The plan on every core.
    pub fn all_cores() -> Self {
        Engine::Plan { threads: std::thread::available_parallelism().map_or(1, |n| n.get()) }
    }

    /// The device checkpoints are loaded onto.
    pub fn device(&self) -> Device {
        match self {
            Engine::Plan { .. } => Device::flex(),
            Engine::Burn(d) => d.clone(),
        }
    }
}

enum Runner {
    /// Windowed nets keep their last six frames; F-RFCN its last six embeddings.
    Plan { plan: Plan, frames: VecDeque<Vec<f32>>, embeddings: VecDeque<[f32; EMBED]>, windowed: bool },
    Stream(FrfcnStream, Device),
    Window { net: Net, frames: VecDeque<Vec<f32>>, device: Device },
}

pub struct Pilot {
    runner: Runner,
    lut: [f32; 256],
    map: TopicMap,
    spacing: Spacing,
    /// Stamped frames of the last 0.6 s, oldest first (the `push_*_at` calls).
    history: VecDeque<(u64, Work)>,
}

/// What the pilot keeps of a stamped frame: F-RFCN's embedding on the
/// plan (its per-frame half, run once), else the frame's input planes.
enum Work {
    Embedding([f32; EMBED]),
    Planes(Vec<f32>),
}

/// Which stamped frames a pilot keeps: the first at or after each point
/// of a grid `step` apart, less half a frame period (so of two frames
/// equally near a point the earlier, as the training windows pick them),
/// the grid anchored at the first frame kept. A frame later than half a
/// period past its point (one was dropped) anchors the grid anew; a gap
/// longer than `max_gap` also forgets the frames before it, as a
/// training segment would end there.
#[derive(Clone, Debug)]
pub struct Spacing {
    step_ns: u64,
    max_gap_ns: u64,
    due: Option<u64>,
    last: Option<u64>,
    last_kept: Option<u64>,
    /// The last few frame intervals, for the period's median.
    intervals: VecDeque<u64>,
}

/// What [`Spacing::offer`] says of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keep {
    /// Between grid points, or not newer than the last frame: ignored.
    Skip,
    Keep,
    /// Kept after a gap: the frames before it no longer make a window with it.
    KeepAfterGap,
}

impl Spacing {
    pub fn new(step_s: f64, max_gap_s: f64) -> Self {
        Self { step_ns: (step_s * 1e9).round() as u64, max_gap_ns: (max_gap_s * 1e9) as u64, due: None, last: None, last_kept: None, intervals: VecDeque::new() }
    }

    /// Half the median interval of the frames offered so far.
    pub fn tolerance(&self) -> u64 {
        let mut v: Vec<u64> = self.intervals.iter().copied().collect();
        v.sort_unstable();
        v.get(v.len() / 2).map_or(0, |m| m / 2)
    }

    /// Whether the frame stamped `t_ns` is one to keep.
    pub fn offer(&mut self, t_ns: u64) -> Keep {
        if let Some(last) = self.last {
            if t_ns <= last {
                return Keep::Skip;
            }
            if self.intervals.len() == 9 {
                self.intervals.pop_front();
            }
            self.intervals.push_back(t_ns - last);
        }
        self.last = Some(t_ns);
        let tol = self.tolerance();
        let keep = match self.due {
            Some(due) if t_ns + tol < due => return Keep::Skip,
            Some(due) if t_ns <= due + tol => {
                self.due = Some(due + self.step_ns);
                Keep::Keep
            }
            _ => {
                self.due = Some(t_ns + self.step_ns);
                Keep::Keep
            }
        };
        let gap = self.last_kept.is_some_and(|k| t_ns - k > self.max_gap_ns.max(self.step_ns + tol));
        self.last_kept = Some(t_ns);
        if gap { Keep::KeepAfterGap } else { keep }
    }

    pub fn reset(&mut self) {
        (self.due, self.last, self.last_kept) = (None, None, None);
        self.intervals.clear();
    }
}

impl Pilot {
    /// F-RFCN streaming, the others windowed; commands in `map`'s units.
    pub fn new(net: &Net, map: TopicMap, engine: &Engine) -> Result<Self> {
        match engine {
            Engine::Plan { threads } => Ok(Self::with_plan(Plan::new(net, *threads)?, map)),
            Engine::Burn(d) => Ok(Self::burn(net, map, d)),
        }
    }

    /// On burn's ops on `device` (F-RFCN streaming through [`FrfcnStream`]).
    pub fn burn(net: &Net, map: TopicMap, device: &Device) -> Self {
        let runner = match net {
            Net::Frfcn(m) => Runner::Stream(FrfcnStream::new(m), device.clone()),
            other => Runner::Window { net: other.valid(), frames: VecDeque::with_capacity(FRAMES), device: device.clone() },
        };
        Self { runner, lut: pixel_lut(), map, spacing: default_spacing(), history: VecDeque::new() }
    }

    /// A pilot on a plan built before (e.g. `plan.fork(1)` per simulated trial).
    pub fn with_plan(plan: Plan, map: TopicMap) -> Self {
        let runner = Runner::Plan { plan, frames: VecDeque::with_capacity(FRAMES), embeddings: VecDeque::with_capacity(FRAMES), windowed: false };
        Self { runner, lut: pixel_lut(), map, spacing: default_spacing(), history: VecDeque::new() }
    }

    /// Any net, F-RFCN included, on the window of its last six frames: the
    /// reference the streaming pilot is tested against.
    pub fn windowed(net: &Net, map: TopicMap, engine: &Engine) -> Result<Self> {
        let runner = match engine {
            Engine::Plan { threads } => Runner::Plan {
                plan: Plan::new(net, *threads)?,
                frames: VecDeque::with_capacity(FRAMES),
                embeddings: VecDeque::new(),
                windowed: true,
            },
            Engine::Burn(d) => Runner::Window { net: net.valid(), frames: VecDeque::with_capacity(FRAMES), device: d.clone() },
        };
        Ok(Self { runner, lut: pixel_lut(), map, spacing: default_spacing(), history: VecDeque::new() })
    }

    /// Loads a checkpoint; commands come out in the units of the topic map
    /// it was trained with ([`crate::checkpoint::topics`]).
    pub fn load(dir: &Path, engine: &Engine) -> Result<Self> {
        let (net, meta) = checkpoint::load(dir, &engine.device())?;
        let map = crate::checkpoint::topics(dir, &meta)?;
        let mut pilot = Self::new(&net, map, engine)?;
        if let Some(e) = checkpoint::experiment(dir)? {
            pilot.set_step(e.data.step_s, e.data.max_gap_s);
        }
        Ok(pilot)
    }

    /// Keeps stamped frames `step_s` apart (the checkpoint's windows' step;
    /// 0.1 s unless it was trained otherwise).
    pub fn set_step(&mut self, step_s: f64, max_gap_s: f64) {
        self.spacing = Spacing::new(step_s, max_gap_s);
    }

    /// VisualBackProp saliency of the pass behind the last command (the
    /// window's; F-RFCN: its newest frame's), on drive's inference plan
    /// only (None on burn's ops). Meaningful once a command came back.
    pub fn saliency(&self) -> Option<crate::plan::saliency::Saliency> {
        match &self.runner {
            Runner::Plan { plan, .. } => Some(plan.saliency()),
            _ => None,
        }
    }

    pub fn topics(&self) -> &TopicMap {
        &self.map
    }

    /// Frames held (at most six); a command comes once there are six.
    pub fn frames_seen(&self) -> usize {
        match &self.runner {
            Runner::Plan { frames, embeddings, .. } => frames.len().max(embeddings.len()),
            Runner::Stream(s, _) => s.frames_seen(),
            Runner::Window { frames, .. } => frames.len(),
        }
    }

    /// Forgets all frames, e.g. after the car was put back on the track.
    pub fn reset(&mut self) {
        self.spacing.reset();
        self.forget();
    }

    fn forget(&mut self) {
        self.history.clear();
        match &mut self.runner {
            Runner::Plan { frames, embeddings, .. } => {
                frames.clear();
                embeddings.clear();
            }
            Runner::Stream(s, _) => s.reset(),
            Runner::Window { frames, .. } => frames.clear(),
        }
    }

    /// Whether the frame stamped `t_ns` is one to push ([`Spacing`]);
    /// after a gap the frames before it are forgotten. The `push_*_at`
    /// calls ask this first; a caller that renders or decodes frames only
    /// when needed asks it itself and pushes the kept ones stamp-less.
    pub fn takes(&mut self, t_ns: u64) -> bool {
        match self.spacing.offer(t_ns) {
            Keep::Skip => false,
            Keep::Keep => true,
            Keep::KeepAfterGap => {
                self.forget();
                true
            }
        }
    }

    /// A camera frame stamped `t_ns` (the left image's header stamp): kept
    /// for 0.6 s; a command when one is due ([`Spacing`]) and the frames
    /// nearest each of its window's steps are there.
    pub fn push_jpeg_at(&mut self, t_ns: u64, left: &[u8], right: &[u8]) -> Result<Option<Command>> {
        let l = decode::compressed(left, "").context("left camera image")?;
        let r = decode::compressed(right, "").context("right camera image")?;
        self.push_image_at(t_ns, l, r)
    }

    /// As [`Pilot::push_jpeg_at`], RGB8 pixels.
    pub fn push_rgb_at(&mut self, t_ns: u64, left: &[u8], right: &[u8], width: usize, height: usize) -> Result<Option<Command>> {
        let (l, r) = (rgb_image(left, width, height, "left")?, rgb_image(right, width, height, "right")?);
        self.push_image_at(t_ns, l, r)
    }

    /// As [`Pilot::push_jpeg_at`], decoded images.
    pub fn push_image_at(&mut self, t_ns: u64, left: RgbImage, right: RgbImage) -> Result<Option<Command>> {
        if self.history.back().is_some_and(|(t, _)| *t >= t_ns) {
            return Ok(None); // not newer than the last frame: a duplicate or a stamp going back
        }
        let due = self.takes(t_ns);
        let x = stereo_planes(&self.lut, left, right);
        let work = match &mut self.runner {
            Runner::Plan { plan, windowed: false, .. } if plan.kind() == ModelKind::Frfcn => Work::Embedding(plan.embed(&x)),
            _ => Work::Planes(x),
        };
        self.history.push_back((t_ns, work));
        let step = self.spacing.step_ns;
        let keep_from = t_ns.saturating_sub((FRAMES as u64 - 1) * step + step);
        while self.history.front().is_some_and(|(t, _)| *t < keep_from) {
            self.history.pop_front();
        }
        if !due {
            return Ok(None);
        }
        let Some(picks) = self.window_at(t_ns) else { return Ok(None) };
        let steps = self.run_window(&picks)?;
        Ok(Some(self.command(steps)))
    }

    /// The history's frames nearest each of the six steps ending at `t_ns`
    /// (of two equally near the earlier), each within half a frame period.
    fn window_at(&self, t_ns: u64) -> Option<[usize; FRAMES]> {
        let tol = self.spacing.tolerance() as i128;
        let mut picks = [0usize; FRAMES];
        for (k, slot) in picks.iter_mut().enumerate() {
            let want = t_ns as i128 - (FRAMES - 1 - k) as i128 * self.spacing.step_ns as i128;
            let (i, d) = self.history.iter().enumerate().map(|(i, (t, _))| (i, (*t as i128 - want).abs())).min_by_key(|&(i, d)| (d, i))?;
            if d > tol {
                return None;
            }
            *slot = i;
        }
        Some(picks)
    }

    /// The twelve steps from the history's frames `picks`.
    fn run_window(&mut self, picks: &[usize; FRAMES]) -> Result<Vec<[f32; 2]>> {
        let works: Vec<&Work> = picks.iter().map(|&i| &self.history[i].1).collect();
        if let Work::Embedding(_) = works[0] {
            let emb: Vec<[f32; EMBED]> = works.iter().map(|w| if let Work::Embedding(e) = w { *e } else { [0.0; EMBED] }).collect();
            let Runner::Plan { plan, .. } = &self.runner else { bail!("embeddings come from the plan") };
            return Ok(plan.predict(&emb).to_vec());
        }
        let planes: Vec<&[f32]> = works.iter().map(|w| if let Work::Planes(p) = w { p.as_slice() } else { &[] }).collect();
        match &mut self.runner {
            Runner::Plan { plan, .. } => Ok(plan.forward_frames(&planes).to_vec()),
            Runner::Window { net, device, .. } => {
                let flat: Vec<f32> = planes.iter().flat_map(|p| p.iter().copied()).collect();
                read_steps(net.forward(Tensor::<4>::from_data(TensorData::new(flat, [1, CHANNELS, HEIGHT, WIDTH]), &*device)))
            }
            Runner::Stream(s, device) => {
                let emb = planes.iter().map(|p| s.embed(Tensor::<4>::from_data(TensorData::new(p.to_vec(), [1, 6, HEIGHT, WIDTH]), &*device))).collect();
                read_steps(s.predict(emb))
            }
        }
    }

    /// One stereo frame as compressed images (JPEG or PNG, any size), taken as the next step.
    pub fn push_jpeg(&mut self, left: &[u8], right: &[u8]) -> Result<Option<Command>> {
        let l = decode::compressed(left, "").context("left camera image")?;
        let r = decode::compressed(right, "").context("right camera image")?;
        self.push_image(l, r)
    }

    /// One stereo frame as RGB8 pixels, row-major, `width * height * 3` bytes each.
    pub fn push_rgb(&mut self, left: &[u8], right: &[u8], width: usize, height: usize) -> Result<Option<Command>> {
        let (l, r) = (rgb_image(left, width, height, "left")?, rgb_image(right, width, height, "right")?);
        if width == WIDTH && height == HEIGHT {
            return self.push_planes(l.as_raw(), r.as_raw());
        }
        self.push_image(l, r)
    }

    /// One stereo frame as decoded images, any size.
    pub fn push_image(&mut self, left: RgbImage, right: RgbImage) -> Result<Option<Command>> {
        let l = decode::to_net_size(left, WIDTH as u32, HEIGHT as u32);
        let r = decode::to_net_size(right, WIDTH as u32, HEIGHT as u32);
        self.push_planes(l.as_raw(), r.as_raw())
    }

    /// Both cameras already at the nets' 168x94.
    fn push_planes(&mut self, left: &[u8], right: &[u8]) -> Result<Option<Command>> {
        let x = planes_of(&self.lut, left, right);
        let keep = |q: &mut VecDeque<Vec<f32>>, x: Vec<f32>| {
            if q.len() == FRAMES {
                q.pop_front();
            }
            q.push_back(x);
            q.len() == FRAMES
        };
        let steps: Option<Vec<[f32; 2]>> = match &mut self.runner {
            Runner::Plan { plan, frames, embeddings, windowed } => {
                if plan.kind() == ModelKind::Frfcn && !*windowed {
                    if embeddings.len() == FRAMES {
                        embeddings.pop_front();
                    }
                    embeddings.push_back(plan.embed(&x));
                    (embeddings.len() == FRAMES).then(|| plan.predict(embeddings.make_contiguous()).to_vec())
                } else if keep(frames, x) {
                    let f: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
                    Some(plan.forward_frames(&f).to_vec())
                } else {
                    None
                }
            }
            Runner::Stream(s, device) => {
                s.push(Tensor::<4>::from_data(TensorData::new(x, [1, 6, HEIGHT, WIDTH]), &*device)).map(read_steps).transpose()?
            }
            Runner::Window { net, frames, device } => {
                if keep(frames, x) {
                    let flat: Vec<f32> = frames.iter().flatten().copied().collect();
                    Some(read_steps(net.forward(Tensor::<4>::from_data(TensorData::new(flat, [1, CHANNELS, HEIGHT, WIDTH]), &*device)))?)
                } else {
                    None
                }
            }
        };
        Ok(steps.map(|steps| self.command(steps)))
    }

    fn command(&self, steps: Vec<[f32; 2]>) -> Command {
        let [s, m] = steps[0];
        Command { steering: self.map.steering.unscale(s as f64), motor: self.map.motor.unscale(m as f64), scaled: [s, m], steps }
    }
}

/// RGB8 pixels as an image, or an error naming the camera if the bytes are not `width x height`.
fn rgb_image(px: &[u8], width: usize, height: usize, side: &str) -> Result<RgbImage> {
    if px.len() != width * height * 3 {
        bail!("{side} camera: {} bytes is not {width}x{height} RGB8 ({} bytes)", px.len(), width * height * 3);
    }
    RgbImage::from_raw(width as u32, height as u32, px.to_vec()).context("RGB8 frame")
}

/// Both cameras at the nets' size as one stereo frame's input planes.
fn planes_of(lut: &[f32; 256], left: &[u8], right: &[u8]) -> Vec<f32> {
    let mut x = vec![0f32; STEREO];
    write_planes(lut, left, false, &mut x[..STEREO / 2]);
    write_planes(lut, right, false, &mut x[STEREO / 2..]);
    x
}

/// One stereo frame, any size, as the nets take it (`[6][94][168]`): resized and scaled as training does.
pub fn stereo_planes(lut: &[f32; 256], left: RgbImage, right: RgbImage) -> Vec<f32> {
    let l = decode::to_net_size(left, WIDTH as u32, HEIGHT as u32);
    let r = decode::to_net_size(right, WIDTH as u32, HEIGHT as u32);
    planes_of(lut, l.as_raw(), r.as_raw())
}

fn default_spacing() -> Spacing {
    let d = crate::runs::config::DataConfig::default();
    Spacing::new(d.step_s, d.max_gap_s)
}

fn read_steps(pred: Tensor<3>) -> Result<Vec<[f32; 2]>> {
    let v = pred.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading the prediction: {e:?}"))?;
    Ok(v.chunks_exact(2).take(STEPS).map(|c| [c[0], c[1]]).collect())
}
