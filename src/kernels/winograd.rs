//! Winograd F(4x4, 3x3) for the 3x3 stride-1 convolutions of the
//! inference plan, and F(2x2, 3x3) for training's ([`Tiling`]; Lavin and
//! Gray, 2016). F(4x4, 3x3): each 4x4 tile of output pixels
//! comes from a 6x6 patch of input, transformed once per input channel,
//! multiplied per transform position by pre-transformed weights (36
//! small matrix products instead of the direct method's 144 multiply-adds
//! per input and output channel per tile, 2.25 instead of 9 per pixel),
//! and transformed back. The transforms are additions over whole vectors
//! of channels, so they vectorise over the same lanes as the direct
//! convolution, on the same [`Layout`] buffers, with the same fused bias,
//! activation and BatchNorm affine on the store.
//!
//! F(2x2, 3x3) does the same with 4x4 patches, 16 products and 4
//! multiply-adds per pixel, and transform coefficients of 0, +-1 and 1/2.
//!
//! Neither is exact: the results differ from the direct convolution's by
//! rounding (F(4x4, 3x3) about 1e-6 relative on the nets' activations,
//! F(2x2, 3x3) no more than the direct kernel's own; the tests hold both
//! to 1e-4). Which layers take which is decided by shape, not the clock
//! ([`ConvAlgo`]).

#![allow(unsafe_op_in_unsafe_fn)]

use std::cell::RefCell;
use std::ops::Range;

use super::conv::{Act, ConvIo, ConvShape, activate};
use super::layout::Layout;
use super::simd::{Isa, Simd, run_tile, tile_lists};

/// Which algorithm 3x3 stride-1 convolutions use: the inference plan's
/// (`crate::plan`) and, forced, training's (`crate::fast`).
///
/// The default, `Auto`, decides by the layer's shape ([`wins`]),
/// not by the clock: Winograd's results differ from the direct kernel's by
/// rounding (about 1e-6), and a choice that followed a noisy timer would
/// make two processes (a resumed training's validation, two `drive sim`
/// runs) disagree in the last digits. The tile shapes within either
/// algorithm give bit-identical results, so those are still timed.
/// `DRIVE_CONV=timed|direct|winograd` overrides it: `timed` lets the clock
/// pick per layer (the fastest plan, not reproducible to the bit),
/// `direct` and `winograd` force one (comparisons, tests); `winograd`
/// also turns it on in training's convolutions (`crate::fast`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvAlgo {
    Auto,
    Timed,
    Direct,
    Winograd,
}

impl ConvAlgo {
    pub fn from_env() -> anyhow::Result<Self> {
        match std::env::var("DRIVE_CONV").as_deref() {
            Err(_) | Ok("") | Ok("auto") => Ok(ConvAlgo::Auto),
            Ok("timed") => Ok(ConvAlgo::Timed),
            Ok("direct") => Ok(ConvAlgo::Direct),
            Ok("winograd") => Ok(ConvAlgo::Winograd),
            Ok(other) => anyhow::bail!("DRIVE_CONV={other}: expected auto, timed, direct or winograd"),
        }
    }

    /// The Winograd transform the input gradients of training's 3x3
    /// stride-1 convolutions take where [`wins`] says, read
    /// once per process: F(2x2, 3x3) by default (as accurate as the direct
    /// kernel: 2.1e-7 of the largest output against f64 where the direct
    /// kernel is at 3.1e-7, docs/speed.md); F(4x4, 3x3) when forced
    /// (`DRIVE_CONV=winograd`); none with `DRIVE_CONV=direct`.
    pub fn in_training_input_grads() -> Option<Tiling> {
        static ON: std::sync::OnceLock<Option<Tiling>> = std::sync::OnceLock::new();
        *ON.get_or_init(|| match ConvAlgo::from_env() {
            Ok(ConvAlgo::Direct) => None,
            Ok(ConvAlgo::Winograd) => Some(Tiling::F4),
            _ => Some(Tiling::F2),
        })
    }

    /// Whether training's 3x3 stride-1 convolutions take their weight
    /// gradients as Winograd F(2x2, 3x3) where [`wins`] says
    /// (`super::winograd_wgrad`): unless `DRIVE_CONV=direct`, or
    /// `DRIVE_WINOGRAD_WGRAD=0` (this one alone off, for A/B runs). A
    /// weight gradient changes no forward value either; there is no
    /// F(4x4, 3x3) weight gradient, so `DRIVE_CONV=winograd` keeps F(2x2, 3x3) there.
    pub fn in_training_weight_grads() -> bool {
        static OFF: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        let off = *OFF.get_or_init(|| std::env::var_os("DRIVE_WINOGRAD_WGRAD").is_some_and(|v| v == "0"));
        Self::in_training_input_grads().is_some() && !off
    }

    /// The same for a forward convolution in training, whose activation
    /// is `smooth` (not ReLU): F(2x2, 3x3) by default only then. In a ReLU
    /// layer a forward value that rounds differently can cross zero and
    /// switch a unit's gradient on or off: either transform moved a fresh
    /// FCN's gradients (ReLU, max pooling) by 1.3e-3 relative to burn's
    /// stock ops where the direct kernel stays under 1e-4
    /// (tests/fast.rs), and 1e-6 of noise on FCN's input alone moves one
    /// by 1%, while F-RFCN and SqueezeFCN (ELU) moved by 4e-4 under ten
    /// times that noise (docs/speed.md). The input gradients change no
    /// forward value, so they take it everywhere.
    pub fn in_training_forward(smooth: bool) -> Option<Tiling> {
        Self::in_training_input_grads().filter(|&t| t == Tiling::F4 || smooth)
    }
}

/// Which Winograd transform: output tiles of 4x4 (F(4x4, 3x3), 2.25
/// multiply-adds per output pixel and channel pair, the inference plan's)
/// or of 2x2 (F(2x2, 3x3), 4 of them: every transform coefficient is 0,
/// +-1 or 1/2, so it rounds about as the direct sum does, which is what
/// lets training use it, `crate::fast`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tiling {
    F4,
    F2,
}

impl Tiling {
    /// Output pixels per tile side.
    pub fn m(self) -> usize {
        match self {
            Tiling::F4 => 4,
            Tiling::F2 => 2,
        }
    }

    /// Transform positions per tile ((m + 2)^2).
    pub fn positions(self) -> usize {
        (self.m() + 2) * (self.m() + 2)
    }
}

/// Whether a convolution can run as Winograd (either [`Tiling`]).
pub fn eligible(s: &ConvShape) -> bool {
    s.kh == 3 && s.kw == 3 && s.stride == 1 && s.pad == 1
}

/// Where Winograd F(4x4, 3x3) beats the direct kernel, from both timed on
/// every eligible layer of the four nets (docs/speed.md): by 1.1-2.1x
/// wherever the output is at least 8 pixels on each side and there are at
/// least 8 input channels. On 5x10 outputs half of each 4x4 tile is
/// padding, and 4-6 input channels leave the products too shallow to pay
/// for the transforms. Training's F(2x2, 3x3) follows the same rule
/// (forward, or an input gradient as a convolution of the output
/// gradient): timed alone on one thread it ran F-RFCN's 12->16 layer at
/// 94x168 and its 16->12 input gradient faster than the direct kernel,
/// its 6-channel first layer slower (docs/speed.md). Its weight gradient
/// (`super::winograd_wgrad`) the same: 1.6x on that 12->16 layer, slower
/// on the 6-channel one.
pub fn wins(shape: &ConvShape, oh: usize, ow: usize) -> bool {
    eligible(shape) && oh.min(ow) >= 8 && shape.cin >= 8
}

/// A tile shape for callers that do not time them (training), for kernels
/// of `lanes` lanes: two output blocks per product when the blocks pair up.
pub fn default_tile(lanes: usize, out_blocks: usize) -> (usize, usize) {
    (if out_blocks.is_multiple_of(2) { 2 } else { 1 }, if lanes == 16 { 6 } else { 4 })
}

/// Winograd's register tiles, (output blocks per product, tiles per
/// product), per ISA: handed to `$m!` after the tokens given.
macro_rules! wino_tiles {
    ($m:ident { $($pre:tt)* }) => {
        $m! {
            $($pre)*
            avx512: [(1, 6), (1, 12), (2, 4), (2, 6), (2, 8)],
            avx2: [(1, 4), (1, 6), (1, 8), (1, 12), (2, 4), (3, 3), (3, 4)],
        }
    };
}

wino_tiles!(tile_lists { #[doc = "The (output blocks per product, tiles per product) shapes compiled for an ISA."] });

/// Tiles a long work item transforms before its products: Nvidia*'s
/// 144-channel first layer ran 1.08x faster with 12 than with one
/// product's 3 tiles (6: 1.04x, 24: 1.01x), its transformed weights (498
/// KB) no longer streamed from L3 once per 3 tiles. Where the weights fit
/// in L2, a short item's transformed input stays in L1 instead: timed
/// alone, long items tied there, but SqueezeFCN's pass ran about 3% slower
/// with them, so they are offered only past [`LONG_ITEMS_FROM`].
pub const TILES_PER_ITEM: usize = 12;

/// Bytes of transformed weights per run of output blocks (a quarter of a
/// 512 KB L2) above which long work items are worth timing.
const LONG_ITEMS_FROM: usize = 128 << 10;

/// A run of input lanes one vector load reads at a pixel: one channel
/// block of a blocked layout, or one vector's share of the net's input
/// (one block holding all channels of a pixel).
#[derive(Clone, Copy, Debug)]
struct Group {
    /// Floats from the pixel's address to lane 0.
    offset: usize,
    /// Lanes that hold channels (the others are never read after the transform).
    valid: usize,
    /// Logical channel of lane 0.
    first: usize,
}

/// A 3x3 stride-1 convolution packed for Winograd F(4x4, 3x3) on one input layout.
#[derive(Clone, Debug)]
pub struct WinoConv {
    pub shape: ConvShape,
    pub tiling: Tiling,
    pub act: Act,
    pub lanes: usize,
    /// Output blocks per matrix product and tiles per product (what the plan tunes).
    pub nb: usize,
    pub p: usize,
    /// Products of `p` tiles per work item: each position's weights are
    /// read from L1 `k` times over, not streamed again for every `p` tiles.
    pub k: usize,
    pub out_blocks: usize,
    groups: Vec<Group>,
    /// Valid input lanes over all groups: the products' depth.
    depth: usize,
    /// `[out tile][position][input lane][nb * lanes]`, the transformed weights G g G^T.
    weights: Vec<f32>,
    bias: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
}

/// G g G^T for one 3x3 kernel: (m + 2)^2 values, position `i * (m + 2) + j`
/// (F(2x2, 3x3) fills the first 16).
fn transform_kernel(tiling: Tiling, g: &[f64; 9]) -> [f64; 36] {
    const G4: [[f64; 3]; 6] = [
        [0.25, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    const G2: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
    let gm: &[[f64; 3]] = match tiling {
        Tiling::F4 => &G4,
        Tiling::F2 => &G2,
    };
    let t = gm.len();
    let gg: [[f64; 3]; 6] = std::array::from_fn(|i| std::array::from_fn(|c| gm.get(i).map_or(0.0, |gi| (0..3).map(|k| gi[k] * g[k * 3 + c]).sum())));
    let mut u = [0f64; 36];
    for i in 0..t {
        for j in 0..t {
            u[i * t + j] = (0..3).map(|k| gg[i][k] * gm[j][k]).sum();
        }
    }
    u
}

impl WinoConv {
    /// `weight` is `[cout][cin][3][3]`, the rest as [`super::PackedConv::new`].
    /// `out_blocks` is the output layout's block count (a multiple of `nb`).
    #[allow(clippy::too_many_arguments)]
    // Matrix indices, as in the transforms they implement.
    #[allow(clippy::needless_range_loop)]
    pub fn new(
        tiling: Tiling,
        shape: ConvShape,
        weight: &[f32],
        bias: Option<&[f32]>,
        act: Act,
        affine: Option<(&[f32], &[f32])>,
        input: &Layout,
        lanes: usize,
        (nb, p): (usize, usize),
        out_blocks: usize,
    ) -> Self {
        let ConvShape { cin, cout, .. } = shape;
        assert!(eligible(&shape), "Winograd {tiling:?} is for 3x3 stride-1 pad-1 convolutions, not {shape:?}");
        assert_eq!(weight.len(), cout * cin * 9, "weight size");
        assert_eq!(input.channels(), cin, "input channels");
        assert!(out_blocks.is_multiple_of(nb) && out_blocks * lanes >= cout, "{out_blocks} output blocks for {cout} channels in tiles of {nb}");
        assert!(input.halo >= 1, "the input needs a halo for the padding");
        let mut groups = Vec::new();
        for (b, blk) in input.blocks.iter().enumerate() {
            // A block wider than a vector (the net's input) is read a vector at a time.
            for k in 0..blk.valid.div_ceil(lanes).max(1) {
                let valid = blk.valid.saturating_sub(k * lanes).min(lanes);
                if valid > 0 {
                    groups.push(Group { offset: b * input.block_stride() + k * lanes, valid, first: blk.first + k * lanes });
                }
            }
        }
        let depth: usize = groups.iter().map(|g| g.valid).sum();
        let ct = nb * lanes;
        // Every (output, input) channel pair's transformed kernel, once.
        let pos_n = tiling.positions();
        let mut u = vec![[0f64; 36]; cout * cin];
        for co in 0..cout {
            for ci in 0..cin {
                let mut g = [0f64; 9];
                for (k, v) in g.iter_mut().enumerate() {
                    *v = weight[(co * cin + ci) * 9 + k] as f64;
                }
                u[co * cin + ci] = transform_kernel(tiling, &g);
            }
        }
        let mut weights = Vec::with_capacity(out_blocks * lanes * pos_n * depth);
        for t in 0..out_blocks / nb {
            for pos in 0..pos_n {
                for g in &groups {
                    for ci in g.first..g.first + g.valid {
                        for j in 0..ct {
                            let co = t * ct + j;
                            weights.push(if co < cout { u[co * cin + ci][pos] as f32 } else { 0.0 });
                        }
                    }
                }
            }
        }
        let per = |v: Option<&[f32]>, default: f32| -> Vec<f32> {
            (0..out_blocks * lanes).map(|c| if c < cout { v.map_or(default, |v| v[c]) } else { 0.0 }).collect()
        };
        let (scale, shift) = match affine {
            Some((s, h)) => (per(Some(s), 1.0), per(Some(h), 0.0)),
            None => (per(None, 1.0), per(None, 0.0)),
        };
        Self { shape, tiling, act, lanes, nb, p, k: 1, out_blocks, groups, depth, weights, bias: per(bias, 0.0), scale, shift }
    }

    /// The same with runs of `p` tiles enough for [`TILES_PER_ITEM`] per
    /// work item (one run is the default), where that can pay: None when the
    /// weights a run of output blocks reads fit in L2, or one run is as long.
    pub fn long_items(&self) -> Option<Self> {
        let weights = self.tiling.positions() * self.depth * self.nb * self.lanes * 4;
        let k = TILES_PER_ITEM / self.p;
        (weights > LONG_ITEMS_FROM && k > 1).then(|| Self { k, ..self.clone() })
    }

    /// The same convolution as a direct one, for its output layout, with tile `tile`;
    /// None where F(4x4, 3x3) does not apply or the tile does not divide its output blocks.
    pub fn from_direct(conv: &super::PackedConv, input: &Layout, tile: (usize, usize)) -> Option<Self> {
        if !eligible(&conv.shape) || !conv.out_blocks.is_multiple_of(tile.0) {
            return None;
        }
        let (w, b, aff) = conv.source();
        Some(Self::new(Tiling::F4, conv.shape, w, b, conv.act, aff, input, conv.lanes, tile, conv.out_blocks))
    }

    fn tiles_x(&self, ow: usize) -> usize {
        ow.div_ceil(self.tiling.m())
    }

    /// Work items: (tile row, `k` runs of `p` tiles along it) pairs.
    pub fn items(&self, oh: usize, ow: usize) -> usize {
        oh.div_ceil(self.tiling.m()) * self.tiles_x(ow).div_ceil(self.k * self.p)
    }

    /// Runs work items `items` on `isa`.
    ///
    /// # Safety
    /// As [`super::PackedConv::run`]: `io` describes live buffers of the
    /// layouts this convolution was packed for, and `isa` is this CPU's.
    pub unsafe fn run(&self, isa: Isa, io: &ConvIo, items: Range<usize>) {
        if self.tiling == Tiling::F2 {
            F2_RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        wino_tiles!(run_tile { isa, (self.nb, self.p), with_scratch(c: &WinoConv = self, io: &ConvIo = io, items: Range<usize> = items), })
    }
}

/// Calls of [`WinoConv::run`] with F(2x2, 3x3) in this process: training
/// is its only user, so tests can see which convolutions took it.
static F2_RUNS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// How many times an F(2x2, 3x3) convolution has run in this process.
pub fn f2_runs() -> usize {
    F2_RUNS.load(std::sync::atomic::Ordering::Relaxed)
}

thread_local! {
    /// The transformed input and the products of one work item, kept per
    /// thread so that a forward pass allocates nothing after its first.
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// This thread's scratch, at least `len` floats. The pointer is valid
/// until the next call on this thread (the kernels never nest; the
/// Winograd weight gradient, `super::winograd_wgrad`, shares it).
pub(super) fn scratch(len: usize) -> *mut f32 {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < len {
            s.resize(len, 0.0);
        }
        s.as_mut_ptr()
    })
}

/// The work items' loop, inlined into each ISA's entry point: the vector
/// code must not sit in a closure, which would compile without the
/// entry point's target features.
#[inline(always)]
unsafe fn with_scratch<V: Simd, const NB: usize, const P: usize>(c: &WinoConv, io: &ConvIo, items: Range<usize>) {
    match c.tiling {
        Tiling::F4 => tiled::<V, NB, P, 4, 6>(c, io, items),
        Tiling::F2 => tiled::<V, NB, P, 2, 4>(c, io, items),
    }
}

/// [`with_scratch`] for output tiles of `M`x`M` from `T`x`T` patches (T = M + 2).
#[inline(always)]
unsafe fn tiled<V: Simd, const NB: usize, const P: usize, const M: usize, const T: usize>(c: &WinoConv, io: &ConvIo, items: Range<usize>) {
    debug_assert_eq!(V::L, c.lanes);
    debug_assert_eq!((M, T), (c.tiling.m(), c.tiling.m() + 2));
    let pos = T * T;
    let vlen = pos * c.k * P * c.groups.len() * V::L;
    let mlen = c.k * P * pos * NB * V::L;
    let v = scratch(vlen + mlen);
    for item in items {
        run_item::<V, NB, P, M, T>(c, io, item, v, v.add(vlen));
    }
}

/// B^T d for one column or row of a patch (`T` = 6 or 4 vectors).
#[inline(always)]
pub(super) unsafe fn input_1d<V: Simd, const T: usize>(d: [V; T]) -> [V; T] {
    // A slice, so the branch for the other size indexes nothing at compile time.
    let d: &[V] = &d;
    if T == 4 {
        // B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]
        let r = [V::sub(d[0], d[2]), V::add(d[1], d[2]), V::sub(d[2], d[1]), V::sub(d[1], d[3])];
        return std::array::from_fn(|i| r[i]);
    }
    let r = input_6(std::array::from_fn(|i| d[i]));
    std::array::from_fn(|i| r[i])
}

/// A^T m for one column or row of products (`T` = 6 or 4 vectors, `M` = T - 2 out).
#[inline(always)]
unsafe fn output_1d<V: Simd, const T: usize, const M: usize>(m: [V; T]) -> [V; M] {
    let m: &[V] = &m;
    if T == 4 {
        // A^T = [1 1 1 0; 0 1 -1 -1]
        let r = [V::add(V::add(m[0], m[1]), m[2]), V::sub(V::sub(m[1], m[2]), m[3])];
        return std::array::from_fn(|i| r[i]);
    }
    let r = output_6(std::array::from_fn(|i| m[i]));
    std::array::from_fn(|i| r[i])
}

/// B^T d for six vectors (one column or row of a 6x6 patch).
#[inline(always)]
unsafe fn input_6<V: Simd>(d: [V; 6]) -> [V; 6] {
    let (four, m4, m5, two) = (V::splat(4.0), V::splat(-4.0), V::splat(-5.0), V::splat(2.0));
    let t0 = V::fma(d[2], m4, d[4]);
    let t1 = V::fma(d[1], m4, d[3]);
    let t2 = V::sub(d[4], d[2]);
    let t3 = V::mul(V::sub(d[3], d[1]), two);
    [
        V::fma(d[0], four, V::fma(d[2], m5, d[4])),
        V::add(t0, t1),
        V::sub(t0, t1),
        V::add(t2, t3),
        V::sub(t2, t3),
        V::fma(d[1], four, V::fma(d[3], m5, d[5])),
    ]
}

/// A^T m for six vectors.
#[inline(always)]
unsafe fn output_6<V: Simd>(m: [V; 6]) -> [V; 4] {
    let a = V::add(m[1], m[2]);
    let b = V::sub(m[1], m[2]);
    let c = V::add(m[3], m[4]);
    let d = V::sub(m[3], m[4]);
    [V::add(V::add(m[0], a), c), V::fma(d, V::splat(2.0), b), V::fma(c, V::splat(4.0), a), V::add(V::fma(d, V::splat(8.0), b), m[5])]
}

/// One work item: `P` tiles of one tile row, every output block.
#[inline(always)]
unsafe fn run_item<V: Simd, const NB: usize, const P: usize, const M: usize, const T: usize>(c: &WinoConv, io: &ConvIo, item: usize, v: *mut f32, m: *mut f32) {
    let tiles_x = c.tiles_x(io.ow);
    let per = c.k * P;
    let runs = tiles_x.div_ceil(per);
    let (ty, tx0) = (item / runs, (item % runs) * per);
    transform_inputs::<V, M, T>(c, io, ty, tx0, per, v);
    for ct in 0..c.out_blocks / NB {
        products::<V, NB, P>(c, T * T, ct, (tiles_x - tx0).div_ceil(P).min(c.k), per, v, m);
        store_outputs::<V, NB, M, T>(c, io, ct, ty, tx0, per.min(tiles_x - tx0), m);
    }
}

/// B^T d B for the item's `per` tiles, every input group, into `v`
/// (position-major, so each of the 36 products reads one run).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
unsafe fn transform_inputs<V: Simd, const M: usize, const T: usize>(c: &WinoConv, io: &ConvIo, ty: usize, tx0: usize, per: usize, v: *mut f32) {
    let tiles_x = c.tiles_x(io.ow);
    let ng = c.groups.len();
    // The padded input: rows and columns 0..oh + 2, 0..ow + 2 from `io.x`.
    let (rows, cols) = (io.oh + 2, io.ow + 2);
    for t in 0..per {
        let tx = tx0 + t;
        for (gi, g) in c.groups.iter().enumerate() {
            let mut d = [[V::zero(); T]; T];
            if tx < tiles_x {
                let (r0, c0) = (ty * M, tx * M);
                let interior = r0 + T <= rows && c0 + T <= cols;
                let base = io.x.add(g.offset + r0 * io.x_ky + c0 * io.x_kx);
                for (i, row) in d.iter_mut().enumerate() {
                    if !interior && r0 + i >= rows {
                        break;
                    }
                    for (j, e) in row.iter_mut().enumerate() {
                        if interior || c0 + j < cols {
                            *e = V::load(base.add(i * io.x_ky + j * io.x_kx));
                        }
                    }
                }
            }
            // Columns, then rows.
            let mut e = [[V::zero(); T]; T];
            for j in 0..T {
                let col = input_1d::<V, T>(std::array::from_fn(|i| d[i][j]));
                for i in 0..T {
                    e[i][j] = col[i];
                }
            }
            for (i, row) in e.iter().enumerate() {
                let r = input_1d::<V, T>(*row);
                for (j, x) in r.iter().enumerate() {
                    x.store(v.add(((i * T + j) * per + t) * ng * V::L + gi * V::L));
                }
            }
        }
    }
}

/// The 36 products of output block `ct`: [P tiles] x [depth] times
/// [depth] x [NB vectors], for each run of P tiles while the position's
/// weights are in L1, into `m`.
#[inline(always)]
unsafe fn products<V: Simd, const NB: usize, const P: usize>(c: &WinoConv, npos: usize, ct: usize, runs_here: usize, per: usize, v: *const f32, m: *mut f32) {
    let ng = c.groups.len();
    let lanes_ct = NB * V::L;
    for pos in 0..npos {
        let w0 = c.weights.as_ptr().add((ct * npos + pos) * c.depth * lanes_ct);
        for run in 0..runs_here {
            let mut acc = [[V::zero(); NB]; P];
            let mut wp = w0;
            let vp = v.add((pos * per + run * P) * ng * V::L);
            for (gi, g) in c.groups.iter().enumerate() {
                for l in 0..g.valid {
                    let mut wv = [V::zero(); NB];
                    for (b, w) in wv.iter_mut().enumerate() {
                        *w = V::load(wp.add(b * V::L));
                    }
                    wp = wp.add(lanes_ct);
                    for (p, a) in acc.iter_mut().enumerate() {
                        let xv = V::splat(*vp.add((p * ng + gi) * V::L + l));
                        for b in 0..NB {
                            a[b] = V::fma(xv, wv[b], a[b]);
                        }
                    }
                }
            }
            for (p, a) in acc.iter().enumerate() {
                for (b, x) in a.iter().enumerate() {
                    x.store(m.add((((run * P + p) * npos + pos) * NB + b) * V::L));
                }
            }
        }
    }
}

/// A^T M A for the item's `tiles` tiles of output block `ct`, then bias,
/// activation and affine on the store.
#[inline(always)]
#[allow(clippy::needless_range_loop, clippy::too_many_arguments)]
unsafe fn store_outputs<V: Simd, const NB: usize, const M: usize, const T: usize>(c: &WinoConv, io: &ConvIo, ct: usize, ty: usize, tx0: usize, tiles: usize, m: *const f32) {
    let ch = ct * NB * V::L;
    for t in 0..tiles {
        let tx = tx0 + t;
        for b in 0..NB {
            let cb = ch + b * V::L;
            let (bias, scale, shift) = (V::load(c.bias.as_ptr().add(cb)), V::load(c.scale.as_ptr().add(cb)), V::load(c.shift.as_ptr().add(cb)));
            let mt = m.add((t * T * T * NB + b) * V::L);
            let mut f = [[V::zero(); T]; M];
            for j in 0..T {
                let col = output_1d::<V, T, M>(std::array::from_fn(|i| V::load(mt.add((i * T + j) * NB * V::L))));
                for i in 0..M {
                    f[i][j] = col[i];
                }
            }
            let yb = io.y.add((ct * NB + b) * io.y_block);
            for (r, row) in f.iter().enumerate() {
                let oy = ty * M + r;
                if oy >= io.oh {
                    break;
                }
                let out = output_1d::<V, T, M>(*row);
                for (k, o) in out.iter().enumerate() {
                    let ox = tx * M + k;
                    if ox >= io.ow {
                        break;
                    }
                    let y = V::fma(activate(c.act, V::add(*o, bias)), scale, shift);
                    y.store(yb.add(oy * io.y_oy + ox * io.y_ox));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::PackedConv;
    use crate::kernels::layout::Block;

    /// Winograd against the direct kernel on the same buffers: every tile
    /// shape, sizes that are not multiples of 4, the net's one-block input,
    /// concatenated blocks with unused lanes, and a write at a later block.
    fn check(isa: Isa, cin: usize, cout: usize, h: usize, w: usize, act: Act, input: &str) {
        for tiling in [Tiling::F4, Tiling::F2] {
            check_tiling(isa, tiling, cin, cout, h, w, act, input);
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn check_tiling(isa: Isa, tiling: Tiling, cin: usize, cout: usize, h: usize, w: usize, act: Act, input: &str) {
        let lanes = isa.lanes();
        let s = ConvShape { cin, cout, kh: 3, kw: 3, stride: 1, pad: 1 };
        let val = |i: usize, m: usize| ((i * 7919 + m) % 1013) as f32 / 1013.0 - 0.5;
        let x: Vec<f32> = (0..cin * h * w).map(|i| val(i, 1)).collect();
        let wt: Vec<f32> = (0..cout * cin * 9).map(|i| val(i, 2) * 0.3).collect();
        let bias: Vec<f32> = (0..cout).map(|i| val(i, 3)).collect();
        let sc: Vec<f32> = (0..cout).map(|i| 1.0 + val(i, 4)).collect();
        let sh: Vec<f32> = (0..cout).map(|i| val(i, 5)).collect();
        let xl = match input {
            "nhwc" => Layout::blocked(cin, cin, h, w, 1),
            "concat" => {
                let (a, b) = (cin / 2, cin - cin / 2);
                Layout::concat(&Layout::blocked(a, lanes, h, w, 1), &Layout::blocked(b, lanes, h, w, 1))
            }
            _ => Layout::blocked(cin, lanes, h, w, 1),
        };
        let mut xb = vec![0f32; xl.len()];
        xl.from_nchw(&x, &mut xb);
        // The output at block 1 of a wider buffer, as Fire's second branch is.
        let direct = PackedConv::new(s, &wt, Some(&bias), act, Some((&sc, &sh)), &xl, lanes, crate::kernels::conv::tile_shapes(isa)[0]);
        let one = direct.out_layout(h, w, 1);
        let mut yl = Layout::blocked(lanes, lanes, h, w, 1);
        yl.blocks.extend(one.blocks.iter().map(|b| Block { first: b.first + lanes, valid: b.valid }));
        let mut want = vec![0f32; yl.len()];
        let io = ConvIo::new(&s, &xb, &xl, &mut want, &yl, 1);
        unsafe { direct.run(isa, &io, 0..direct.items(h)) };
        for &shape in tile_shapes(isa) {
            let out_blocks = cout.div_ceil(lanes).div_ceil(shape.0) * shape.0;
            let mut yl = yl.clone();
            while yl.blocks.len() < 1 + out_blocks {
                yl.blocks.push(Block { first: lanes + cout, valid: 0 });
            }
            let short = WinoConv::new(tiling, s, &wt, Some(&bias), act, Some((&sc, &sh)), &xl, lanes, shape, out_blocks);
            // Work items of one run of tiles and of several: the same sums, the same bits.
            let mut first: Option<Vec<f32>> = None;
            for k in [1, 2, 5] {
                let wino = WinoConv { k, ..short.clone() };
                let mut got = vec![0f32; yl.len()];
                let io = ConvIo::new(&s, &xb, &xl, &mut got, &yl, 1);
                let n = wino.items(h, w);
                // In two halves, as two threads would.
                unsafe {
                    wino.run(isa, &io, 0..n / 2);
                    wino.run(isa, &io, n / 2..n);
                }
                match &first {
                    None => first = Some(got.clone()),
                    Some(f) => assert!(f == &got, "{isa:?} {tiling:?} {s:?} {input} tile {shape:?}: {k} runs per item changed the bits"),
                }
                for bi in 0..one.blocks.len() {
                    for y in 0..h {
                        for xx in 0..w {
                            for l in 0..lanes {
                                let i = yl.at(1 + bi, y, xx) + l;
                                let (g, e) = (got[i], want[i]);
                                assert!((g - e).abs() <= 1e-4 * (1.0 + e.abs()), "{isa:?} {tiling:?} {s:?} {input} tile {shape:?} at block {bi} ({y}, {xx}) lane {l}: {g} vs {e}");
                            }
                        }
                    }
                }
                // Block 0, the halo and everything outside the interior stay untouched.
                let interior: std::collections::HashSet<usize> = (0..one.blocks.len())
                    .flat_map(|bi| (0..h).flat_map(move |y| (0..w).map(move |x| (bi, y, x))))
                    .flat_map(|(bi, y, x)| (0..lanes).map(move |l| (bi, y, x, l)))
                    .map(|(bi, y, x, l)| yl.at(1 + bi, y, x) + l)
                    .collect();
                assert!(got.iter().enumerate().all(|(i, v)| interior.contains(&i) || *v == 0.0), "{isa:?} {s:?} {input}: wrote outside its output");
            }
        }
    }

    #[test]
    fn winograd_matches_the_direct_convolution_on_every_isa_and_tile() {
        for isa in Isa::available() {
            check(isa, 16, 16, 13, 22, Act::Relu, "blocked");
            check(isa, 24, 36, 9, 17, Act::Elu, "blocked");
            check(isa, 16, 24, 9, 13, Act::Relu, "blocked");
            check(isa, 24, 48, 8, 10, Act::Elu, "blocked");
            check(isa, 6, 12, 10, 11, Act::Elu, "nhwc");
            check(isa, 36, 12, 7, 9, Act::None, "nhwc");
            check(isa, 24, 16, 8, 8, Act::Sigmoid, "concat");
            check(isa, 5, 3, 3, 2, Act::Elu, "blocked");
        }
    }

    #[test]
    fn long_work_items_are_offered_where_the_weights_outgrow_l2() {
        let make = |cin: usize, cout: usize| {
            let s = ConvShape { cin, cout, kh: 3, kw: 3, stride: 1, pad: 1 };
            let xl = Layout::blocked(cin, cin, 16, 16, 1);
            WinoConv::new(Tiling::F4, s, &vec![0.1; cin * cout * 9], None, Act::None, None, &xl, 8, (3, 3), cout.div_ceil(8))
        };
        // Nvidia*'s first layer, space-to-depth: 36 x 144 x 24 floats of weights.
        let long = make(144, 24).long_items().expect("498 KB of weights");
        assert_eq!((long.k, long.items(45, 82)), (4, 12 * 2));
        assert!(make(36, 24).long_items().is_none(), "124 KB fit");
    }

    #[test]
    fn the_kernel_transform_is_exact_on_a_delta() {
        // A delta at the centre tap: the 4x4 output equals the 6x6 patch's centre.
        const M: usize = 4;
        const T: usize = 6;
        const POS: usize = T * T;
        let mut g = [0f64; 9];
        g[4] = 1.0;
        let u = transform_kernel(Tiling::F4, &g);
        let d: Vec<f64> = (0..POS).map(|i| (i * 37 % 11) as f64).collect();
        let bt = |v: [f64; T]| -> [f64; T] {
            [4.0 * v[0] - 5.0 * v[2] + v[4], -4.0 * v[1] - 4.0 * v[2] + v[3] + v[4], 4.0 * v[1] - 4.0 * v[2] - v[3] + v[4], -2.0 * v[1] - v[2] + 2.0 * v[3] + v[4], 2.0 * v[1] - v[2] - 2.0 * v[3] + v[4], 4.0 * v[1] - 5.0 * v[3] + v[5]]
        };
        let at = |v: [f64; T]| -> [f64; M] { [v[0] + v[1] + v[2] + v[3] + v[4], v[1] - v[2] + 2.0 * v[3] - 2.0 * v[4], v[1] + v[2] + 4.0 * v[3] + 4.0 * v[4], v[1] - v[2] + 8.0 * v[3] - 8.0 * v[4] + v[5]] };
        let mut e = [[0f64; T]; T];
        for j in 0..T {
            let c = bt(std::array::from_fn(|i| d[i * T + j]));
            for i in 0..T {
                e[i][j] = c[i];
            }
        }
        let vv: Vec<[f64; T]> = e.iter().map(|r| bt(*r)).collect();
        let mm: Vec<[f64; T]> = (0..T).map(|i| std::array::from_fn(|j| vv[i][j] * u[i * T + j])).collect();
        let mut f = [[0f64; T]; M];
        for j in 0..T {
            let c = at(std::array::from_fn(|i| mm[i][j]));
            for i in 0..M {
                f[i][j] = c[i];
            }
        }
        for i in 0..M {
            let y = at(f[i]);
            for j in 0..M {
                assert!((y[j] - d[(i + 1) * T + j + 1]).abs() < 1e-9, "({i}, {j}): {} vs {}", y[j], d[(i + 1) * T + j + 1]);
            }
        }
    }
}

#[cfg(test)]
mod f2_tests {
    use super::*;

    /// F(2x2, 3x3) against the direct 3x3 correlation in f64 on one 4x4
    /// patch, for a random kernel: the transforms are exact in exact arithmetic.
    #[test]
    fn f2_transforms_compute_the_correlation() {
        let g: [f64; 9] = std::array::from_fn(|i| ((i * 13 + 5) % 7) as f64 - 3.0);
        let d: [f64; 16] = std::array::from_fn(|i| ((i * 37 + 3) % 11) as f64 - 5.0);
        let u = transform_kernel(Tiling::F2, &g);
        let bt = |v: [f64; 4]| [v[0] - v[2], v[1] + v[2], v[2] - v[1], v[1] - v[3]];
        let at = |v: [f64; 4]| [v[0] + v[1] + v[2], v[1] - v[2] - v[3]];
        let mut e = [[0f64; 4]; 4];
        for j in 0..4 {
            let c = bt(std::array::from_fn(|i| d[i * 4 + j]));
            for i in 0..4 {
                e[i][j] = c[i];
            }
        }
        let vv: Vec<[f64; 4]> = e.iter().map(|r| bt(*r)).collect();
        let mm: Vec<[f64; 4]> = (0..4).map(|i| std::array::from_fn(|j| vv[i][j] * u[i * 4 + j])).collect();
        let mut f = [[0f64; 4]; 2];
        for j in 0..4 {
            let c = at(std::array::from_fn(|i| mm[i][j]));
            for i in 0..2 {
                f[i][j] = c[i];
            }
        }
        for (i, row) in f.iter().enumerate() {
            let y = at(*row);
            for (j, got) in y.iter().enumerate() {
                let want: f64 = (0..3).flat_map(|ky| (0..3).map(move |kx| (ky, kx))).map(|(ky, kx)| g[ky * 3 + kx] * d[(i + ky) * 4 + j + kx]).sum();
                assert!((got - want).abs() < 1e-9, "({i}, {j}): {got} vs {want}");
            }
        }
    }
}
