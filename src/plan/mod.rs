//! Batch-1 inference for deployment (bench, sim, predict, the pilot): a
//! net compiled once into a list of kernel calls over buffers allocated
//! once, with weights packed once, tile shapes timed once per layer on
//! this CPU, and the plan's own threads kept between calls. burn's flex
//! backend repacks weights, reallocates and re-dispatches on every call,
//! which at batch 1 costs more than the arithmetic.
//!
//! `--device ndarray` keeps burn's stock path; tests check the plan
//! against it and against burn's flex forward.

pub mod batch;
mod build;
mod recurrent;
pub mod saliency;
pub mod threads;

use std::cell::RefCell;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use burn::module::Module;

use self::build::{Builder, HALO};
use self::recurrent::Recurrent;
use self::threads::{Workers, share};
use crate::kernels::conv::tile_shapes;
use crate::kernels::interleave::{interleave, interleave_block, split_phases_wide};
use crate::kernels::{ConvIo, ConvShape, Isa, Layout, PackedConv, Pool, WinoConv, winograd};
use crate::models::frfcn::EMBED;
use crate::models::lower;
use crate::models::{CHANNELS, FRAMES, HEIGHT, ModelKind, Net, STEPS, WIDTH};

// A few per plan, walked in order: unboxed keeps them together.
#[allow(clippy::large_enum_variant)]
pub enum Step {
    /// `wino`: the same convolution as Winograd F(4x4, 3x3), where [`ConvAlgo`] put it;
    /// `net`: the net's own shape where `conv` is its space-to-depth form.
    Conv { conv: PackedConv, wino: Option<Box<WinoConv>>, x: usize, y: usize, block0: usize, net: Option<ConvShape> },
    /// `x`'s four pixel phases stacked as channels ([`build::space_to_depth`]):
    /// pixel `(i, j)` of `y`'s grid (halo included), block `(2 py + px) B + b`,
    /// is block `b` of `x` at pixel `(2 i + py, 2 j + px)`, zero past `x`'s edge.
    SpaceToDepth { x: usize, y: usize },
    Pool { pool: Pool, x: usize, y: usize },
    /// Blocked `[C][H][W]` -> one pixel of `C*H*W` lanes, channel-major.
    Flatten { x: usize, y: usize },
}

impl Step {
    fn describe(&self) -> String {
        match self {
            Step::Conv { conv, wino, net, .. } => {
                let s = conv.shape;
                let how = match wino {
                    Some(w) if w.k > 1 => format!("winograd {}x{} x{}", w.nb, w.p, w.k),
                    Some(w) => format!("winograd {}x{}", w.nb, w.p),
                    None => format!("tile {}x{}", conv.nb, conv.p),
                };
                let this = format!("{}->{} {}x{} s{} p{} {how}", s.cin, s.cout, s.kh, s.kw, s.stride, s.pad);
                match net {
                    Some(o) => format!("conv {}->{} {}x{} s{} p{} as {this}", o.cin, o.cout, o.kh, o.kw, o.stride, o.pad),
                    None => format!("conv {this}"),
                }
            }
            Step::SpaceToDepth { .. } => "space-to-depth".into(),
            Step::Pool { pool, .. } => format!("{:?} pool", pool.kind),
            Step::Flatten { .. } => "flatten".into(),
        }
    }
}

/// Raw pointers to the buffers, for the workers of one step.
struct Bufs(Vec<*mut f32>);
// SAFETY: every step's work items write disjoint parts of its output buffer.
unsafe impl Sync for Bufs {}

pub struct Plan {
    kind: ModelKind,
    isa: Isa,
    workers: Workers,
    /// Shared by forks: what to run never changes after tuning.
    layouts: Arc<Vec<Layout>>,
    steps: Arc<Vec<Step>>,
    bufs: Vec<Vec<f32>>,
    out: usize,
    /// F-RFCN: the recurrent half after the per-frame CNN.
    recurrent: Option<Arc<Recurrent>>,
    /// The first layer's own shape where it reads the window space-to-depth
    /// ([`build::space_to_depth`]).
    input_s2d: Option<ConvShape>,
    /// The spatial layers' geometry, for [`Plan::saliency`].
    stages: Arc<Vec<saliency::Stage>>,
    profiling: bool,
    spent: Vec<f64>,
}

thread_local! {
    /// One input row's channels split into their even and odd cells, per
    /// plan worker (the space-to-depth load).
    static PHASES: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

fn bufs_of(layouts: &[Layout]) -> Vec<Vec<f32>> {
    layouts.iter().map(|l| vec![0f32; l.len()]).collect()
}

/// Buffers for timing the kernels, written through: a zeroed allocation
/// that is only read maps every page to the kernel's one zero page, which
/// sits in L1 and times the input reads at nothing.
fn tuning_bufs(layouts: &[Layout]) -> Vec<Vec<f32>> {
    layouts.iter().map(|l| (0..l.len()).map(|i| ((i % 251) as f32) * 1e-3).collect()).collect()
}

pub use crate::kernels::winograd::ConvAlgo;

/// A candidate kernel for one convolution step.
enum Candidate {
    Direct(PackedConv),
    Wino(WinoConv),
}

/// The tile shapes (and algorithms) that compete for one convolution.
fn candidates(isa: Isa, algo: ConvAlgo, conv: &PackedConv, xl: &Layout, oh: usize, ow: usize) -> Vec<Candidate> {
    // Which algorithms compete: one (by the rule or forced), or both (timed).
    let (direct, wino_ok) = match algo {
        ConvAlgo::Auto => {
            let w = winograd::wins(&conv.shape, oh, ow);
            (!w, w)
        }
        ConvAlgo::Timed => (true, true),
        ConvAlgo::Direct => (true, false),
        ConvAlgo::Winograd => (!winograd::eligible(&conv.shape), true),
    };
    let winos: Vec<Candidate> = if wino_ok {
        // Each tile shape with short work items, and with long ones where they can pay (bit-identical too).
        let short = winograd::tile_shapes(isa).iter().filter_map(|&t| WinoConv::from_direct(conv, xl, t));
        short.flat_map(|w| [w.long_items(), Some(w)].into_iter().flatten()).map(Candidate::Wino).collect()
    } else {
        Vec::new()
    };
    let mut candidates: Vec<Candidate> = if direct || winos.is_empty() {
        tile_shapes(isa).iter().filter(|t| conv.out_blocks % t.0 == 0).map(|&t| Candidate::Direct(PackedConv::repack(conv, xl, t))).collect()
    } else {
        Vec::new()
    };
    candidates.extend(winos);
    candidates
}

/// Picks each convolution's fastest tile shape by timing them on this CPU,
/// within the algorithm `algo` chooses (both under `Timed`). The tile
/// shapes of one algorithm give bit-identical results: the sums run in the
/// same order. Candidates are timed round-robin and each keeps its best
/// round, so a moment of interference on a shared machine does not decide.
fn tune(isa: Isa, algo: ConvAlgo, steps: &mut [Step], layouts: &[Layout], bufs: &mut [Vec<f32>]) {
    const ROUNDS: usize = 5;
    for step in steps.iter_mut() {
        let Step::Conv { conv, wino, x, y, block0, .. } = step else { continue };
        let (x, y, block0) = (*x, *y, *block0);
        let xl = &layouts[x];
        let (oh, ow) = conv.shape.out(xl.h, xl.w);
        let candidates = candidates(isa, algo, conv, xl, oh, ow);
        let mut fastest = vec![f64::MAX; candidates.len()];
        let mut ybuf = std::mem::take(&mut bufs[y]);
        let io = ConvIo::new(&conv.shape, &bufs[x], xl, &mut ybuf, &layouts[y], block0);
        for _ in 0..ROUNDS {
            for (c, best) in candidates.iter().zip(fastest.iter_mut()) {
                let t0 = Instant::now();
                // SAFETY: buffers of the layouts the conv was packed for; isa detected.
                unsafe {
                    match c {
                        Candidate::Direct(c) => c.run(isa, &io, 0..c.items(oh)),
                        Candidate::Wino(w) => w.run(isa, &io, 0..w.items(oh, ow)),
                    }
                }
                *best = best.min(t0.elapsed().as_secs_f64());
            }
        }
        bufs[y] = ybuf;
        if algo == ConvAlgo::Timed && std::env::var_os("DRIVE_PLAN_DEBUG").is_some() {
            let best = |wino: bool| {
                candidates.iter().zip(&fastest).filter(|(c, _)| matches!(c, Candidate::Wino(_)) == wino).map(|(_, t)| *t).fold(f64::MAX, f64::min)
            };
            eprintln!("plan: {:?} at {oh}x{ow}: direct {:.1} us, winograd {:.1} us", conv.shape, best(false) * 1e6, best(true) * 1e6);
        }
        let (i, t) = fastest.iter().enumerate().fold((0, f64::MAX), |a, (i, &t)| if t < a.1 { (i, t) } else { a });
        if std::env::var_os("DRIVE_PLAN_DEBUG").is_some() {
            let each: Vec<String> = candidates
                .iter()
                .zip(&fastest)
                .map(|(c, t)| match c {
                    Candidate::Direct(c) => format!("direct ({}, {}) {:.1}", c.nb, c.p, t * 1e6),
                    Candidate::Wino(w) => format!("winograd ({}, {}) x{} {:.1}", w.nb, w.p, w.k, t * 1e6),
                })
                .collect();
            eprintln!("plan: {:?} candidates, us: {}", conv.shape, each.join(", "));
        }
        if let Some(c) = candidates.into_iter().nth(i) {
            if std::env::var_os("DRIVE_PLAN_DEBUG").is_some() {
                match &c {
                    Candidate::Direct(c) => eprintln!("plan: conv {:?} tile ({}, {}) {:.1} us", c.shape, c.nb, c.p, t * 1e6),
                    Candidate::Wino(w) => eprintln!("plan: conv {:?} winograd ({}, {}) x{} {:.1} us", w.shape, w.nb, w.p, w.k, t * 1e6),
                }
            }
            match c {
                Candidate::Direct(c) => {
                    *conv = c;
                    *wino = None;
                }
                Candidate::Wino(w) => *wino = Some(Box::new(w)),
            }
        }
    }
}

impl Plan {
    /// Compiles `net` for this CPU with `threads` threads.
    pub fn new(net: &Net, threads: usize) -> Result<Self> {
        Self::with_isa(net, threads, Isa::detect())
    }

    /// As [`Plan::new`] on a given instruction set (tests of the fallbacks).
    /// It must be one this CPU has: [`Isa::detect`] or lower.
    pub fn with_isa(net: &Net, threads: usize, isa: Isa) -> Result<Self> {
        Self::with_algo(net, threads, isa, ConvAlgo::from_env()?)
    }

    /// As [`Plan::with_isa`], with the convolution algorithm chosen by the caller.
    pub fn with_algo(net: &Net, threads: usize, isa: Isa, algo: ConvAlgo) -> Result<Self> {
        let net = net.valid();
        let in_channels = if matches!(net, Net::Frfcn(_)) { 6 } else { CHANNELS };
        // The input is one block holding every channel of a pixel (NHWC).
        let input = Layout::blocked(in_channels, in_channels, HEIGHT, WIDTH, HALO);
        // Space-to-depth only where the 3x3 layer it makes may run as Winograd.
        let mut b = Builder::new(isa, input, algo != ConvAlgo::Direct);
        let (out, recurrent) = match &net {
            Net::Frfcn(m) => (lower::frame_cnn(&mut b, &0, &m.cnn)?, Some(Recurrent::new(m)?)),
            other => (lower::feed_forward(&mut b, &0, other)?.expect("feed-forward net"), None),
        };
        let bufs = b.layouts.iter().map(|l| vec![0f32; l.len()]).collect();
        let mut steps = b.steps;
        tune(isa, algo, &mut steps, &b.layouts, &mut tuning_bufs(&b.layouts));
        let spent = vec![0.0; steps.len()];
        Ok(Self {
            kind: net.kind(),
            isa,
            workers: Workers::new(threads),
            layouts: Arc::new(b.layouts),
            steps: Arc::new(steps),
            spent,
            bufs,
            out,
            recurrent: recurrent.map(Arc::new),
            input_s2d: b.input_s2d,
            stages: Arc::new(b.stages),
            profiling: std::env::var_os("DRIVE_PLAN_PROFILE").is_some(),
        })
    }

    /// Another plan of the same net with its own buffers and `threads`
    /// threads, without compiling or timing again (one per simulated trial,
    /// one per phase of a recording).
    pub fn fork(&self, threads: usize) -> Self {
        Self {
            kind: self.kind,
            isa: self.isa,
            workers: Workers::new(threads),
            layouts: self.layouts.clone(),
            steps: self.steps.clone(),
            bufs: bufs_of(&self.layouts),
            out: self.out,
            recurrent: self.recurrent.clone(),
            input_s2d: self.input_s2d,
            stages: self.stages.clone(),
            profiling: self.profiling,
            spent: vec![0.0; self.steps.len()],
        }
    }

    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    pub fn isa(&self) -> Isa {
        self.isa
    }

    pub fn threads(&self) -> usize {
        self.workers.threads()
    }

    /// How many convolutions run as Winograd F(4x4, 3x3).
    pub fn winograd_steps(&self) -> usize {
        self.steps.iter().filter(|s| matches!(s, Step::Conv { wino: Some(_), .. })).count()
    }

    /// Time spent per step since the plan was built, when `DRIVE_PLAN_PROFILE` is set
    /// (what to optimise next), as (step description, seconds).
    pub fn profile(&self) -> Vec<(String, f64)> {
        self.steps.iter().zip(&self.spent).map(|(s, t)| (s.describe(), *t)).collect()
    }

    /// Times every step from now on (`drive bench --layers`), from zero.
    pub fn start_profiling(&mut self) {
        self.profiling = true;
        self.spent.iter_mut().for_each(|t| *t = 0.0);
    }

    /// Multiply-adds of every step for one window (F-RFCN: its six frames),
    /// beside [`Plan::profile`]'s times; 0 for pools and the flatten.
    pub fn step_macs(&self) -> Vec<u64> {
        let frames = if self.recurrent.is_some() { FRAMES as u64 } else { 1 };
        self.steps
            .iter()
            .map(|s| match s {
                Step::Conv { conv, y, net, .. } => {
                    // The net's own multiply-adds, not the zero taps of a space-to-depth layer.
                    let c = net.unwrap_or(conv.shape);
                    let l = &self.layouts[*y];
                    (l.h * l.w * c.cout * c.cin * c.kh * c.kw) as u64 * frames
                }
                _ => 0,
            })
            .collect()
    }

    fn run_steps(&mut self) {
        let ptrs = Bufs(self.bufs.iter_mut().map(|b| b.as_mut_ptr()).collect());
        let threads = self.workers.threads();
        let profile = self.profiling;
        for (si, step) in self.steps.iter().enumerate() {
            let t0 = profile.then(Instant::now);
            match step {
                Step::Conv { conv, wino, x, y, block0, .. } => {
                    let (xl, yl) = (&self.layouts[*x], &self.layouts[*y]);
                    // SAFETY: the buffers were allocated for these layouts.
                    let io = unsafe { ConvIo::from_ptrs(&conv.shape, ptrs.0[*x], xl, ptrs.0[*y], yl, *block0) };
                    // SAFETY: disjoint items per thread; buffers match the packed layouts.
                    match wino {
                        Some(w) => {
                            let n = w.items(io.oh, io.ow);
                            self.workers.run(&|t| unsafe { w.run(self.isa, &io, share(n, t, threads)) });
                        }
                        None => {
                            let n = conv.items(io.oh);
                            self.workers.run(&|t| unsafe { conv.run(self.isa, &io, share(n, t, threads)) });
                        }
                    }
                }
                Step::Pool { pool, x, y } => {
                    let (xl, yl) = (&self.layouts[*x], &self.layouts[*y]);
                    let n = pool.items(xl);
                    let (xp, yp) = (ptrs.0[*x] as *const f32, ptrs.0[*y]);
                    let (xp, yp) = (xp as usize, yp as usize);
                    self.workers.run(&|t| unsafe { pool.run(self.isa, xp as *const f32, xl, yp as *mut f32, yl, share(n, t, threads)) });
                }
                Step::SpaceToDepth { x, y } => {
                    let (xl, yl) = (&self.layouts[*x], &self.layouts[*y]);
                    let n = yl.h + 2 * yl.halo;
                    let (xp, yp) = (ptrs.0[*x] as usize, ptrs.0[*y] as usize);
                    // SAFETY: disjoint rows of `y` per thread; buffers of these layouts.
                    self.workers.run(&|t| unsafe { build::space_to_depth_rows(xp as *const f32, xl, yp as *mut f32, yl, share(n, t, threads)) });
                }
                Step::Flatten { x, y } => {
                    let xl = &self.layouts[*x];
                    // SAFETY: x and y are distinct live buffers; no other thread runs.
                    let (xs, ys) = unsafe {
                        (std::slice::from_raw_parts(ptrs.0[*x], xl.len()), std::slice::from_raw_parts_mut(ptrs.0[*y], self.layouts[*y].len()))
                    };
                    let flat = xl.to_nchw(xs);
                    ys[..flat.len()].copy_from_slice(&flat);
                }
            }
            if let Some(t0) = t0 {
                self.spent[si] += t0.elapsed().as_secs_f64();
            }
        }
    }

    /// Writes one `[94][168]` plane per input channel into the input
    /// buffer, whose pixels hold all their channels together: rows split
    /// over the threads, each pixel's channels gathered from the planes
    /// and written as one contiguous run.
    fn load_input(&mut self, planes: &[&[f32]]) {
        if self.input_s2d.is_some() {
            return self.load_input_s2d(planes);
        }
        let hw = HEIGHT * WIDTH;
        let l = &self.layouts[0];
        assert_eq!(l.lanes, planes.len(), "one plane per input channel");
        assert!(planes.iter().all(|p| p.len() == hw), "planes are [94][168]");
        let (lanes, row, halo) = (l.lanes, l.row(), l.halo);
        let dst = self.bufs[0].as_mut_ptr() as usize;
        let (threads, isa) = (self.workers.threads(), self.isa);
        self.workers.run(&|t| {
            for y in share(HEIGHT, t, threads) {
                // SAFETY: rows are disjoint per thread and the buffer has
                // its layout; isa detected.
                unsafe {
                    let d = (dst as *mut f32).add((y + halo) * row + halo * lanes);
                    interleave(isa, planes, y * WIDTH, WIDTH, d, lanes);
                }
            }
        });
    }

    /// The window space-to-depth ([`build::space_to_depth`]): pixel `(i,
    /// j)` of the input buffer, halo included, holds every channel of the
    /// four input pixels `(2i + py, 2j + px)`, phase `2 py + px` from lane
    /// `(2 py + px) C`. Each input row is split into its even and odd cells,
    /// and each half interleaved as [`Plan::load_input`] does a whole row.
    fn load_input_s2d(&mut self, planes: &[&[f32]]) {
        let l = &self.layouts[0];
        let c = planes.len();
        assert_eq!(l.lanes, 4 * c, "four phases of every input channel");
        assert!(planes.iter().all(|p| p.len() == HEIGHT * WIDTH), "planes are [94][168]");
        let (lanes, row, rows) = (l.lanes, l.row(), l.h + 2 * l.halo);
        let (ne, no) = (WIDTH.div_ceil(2), WIDTH / 2);
        assert_eq!((rows, l.w + 2 * l.halo), (HEIGHT.div_ceil(2), ne), "the phases fill the buffer, halo included");
        let dst = self.bufs[0].as_mut_ptr() as usize;
        let (threads, isa) = (self.workers.threads(), self.isa);
        self.workers.run(&|t| {
            PHASES.with(|s| {
                let mut s = s.borrow_mut();
                s.resize(c * (ne + no), 0.0);
                let (even, odd) = s.split_at_mut(c * ne);
                for i in share(rows, t, threads) {
                    // An odd height's last odd-row phase stays zero, as the buffer was made.
                    for py in (0..2).filter(|py| 2 * i + py < HEIGHT) {
                        let r = 2 * i + py;
                        for (k, p) in planes.iter().enumerate() {
                            split_phases_wide(&p[r * WIDTH..(r + 1) * WIDTH], &mut even[k * ne..(k + 1) * ne], &mut odd[k * no..(k + 1) * no]);
                        }
                        // SAFETY: rows are disjoint per thread and the buffer has its layout; isa detected.
                        unsafe {
                            let d = (dst as *mut f32).add(i * row);
                            interleave_block(isa, even, ne, c, ne, d.add(2 * py * c), lanes);
                            interleave_block(isa, odd, no, c, no, d.add((2 * py + 1) * c), lanes);
                        }
                    }
                }
            })
        });
    }

    fn output(&self) -> Vec<f32> {
        self.layouts[self.out].to_nchw(&self.bufs[self.out])
    }

    /// One window `[36][94][168]` (pixels `u8 / 255 - 0.5`) -> twelve (steering, motor).
    pub fn forward(&mut self, x: &[f32]) -> [[f32; 2]; STEPS] {
        assert_eq!(x.len(), CHANNELS * HEIGHT * WIDTH, "a window is [36][94][168]");
        let frames: Vec<&[f32]> = x.chunks(crate::facts::STEREO_CHANNELS * HEIGHT * WIDTH).collect();
        self.forward_frames(&frames)
    }

    /// The same window as six stereo frames `[6][94][168]`, oldest first.
    pub fn forward_frames(&mut self, frames: &[&[f32]]) -> [[f32; 2]; STEPS] {
        assert_eq!(frames.len(), FRAMES, "a window is six frames");
        if self.recurrent.is_some() {
            let emb: Vec<[f32; EMBED]> = frames.iter().map(|f| self.embed(f)).collect();
            return self.predict(&emb);
        }
        let planes: Vec<&[f32]> = frames.iter().flat_map(|f| f.chunks(HEIGHT * WIDTH)).collect();
        self.load_input(&planes);
        self.run_steps();
        let v = self.output();
        std::array::from_fn(|k| [v[2 * k], v[2 * k + 1]])
    }

    /// F-RFCN: one stereo frame `[6][94][168]` -> its embedding.
    pub fn embed(&mut self, frame: &[f32]) -> [f32; EMBED] {
        assert!(self.recurrent.is_some(), "embed is F-RFCN's per-frame half");
        assert_eq!(frame.len(), crate::facts::STEREO_CHANNELS * HEIGHT * WIDTH, "a stereo frame is [6][94][168]");
        let planes: Vec<&[f32]> = frame.chunks(HEIGHT * WIDTH).collect();
        self.load_input(&planes);
        self.run_steps();
        let v = self.output();
        std::array::from_fn(|i| v[i])
    }

    /// VisualBackProp on the feature maps of the last pass
    /// ([`saliency`]): for the feed-forward nets the window's, for F-RFCN
    /// the last frame's per-frame CNN (the newest frame after
    /// [`Plan::forward`]).
    pub fn saliency(&self) -> saliency::Saliency {
        saliency::visual_backprop(&self.stages, &self.layouts, &self.bufs)
    }

    /// F-RFCN: the last six embeddings, oldest first -> twelve (steering, motor).
    pub fn predict(&self, emb: &[[f32; EMBED]]) -> [[f32; 2]; STEPS] {
        self.recurrent.as_ref().expect("predict is F-RFCN's recurrent half").predict(emb)
    }
}
