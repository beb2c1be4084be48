//! Direct 2-d convolution over [`Layout`] buffers, with the bias, the
//! activation and the BatchNorm affine that follows it fused into the
//! store, so a "conv -> act -> BN" group is one pass over memory.
//!
//! The inner tile holds `P` output pixels of one row times `NB` blocks of
//! output channels in registers; each input value is broadcast once per
//! tap and meets `NB` weight vectors. Weights are packed once, in exactly
//! the order the tile reads them. No im2col buffer, no per-call repacking.

#![allow(unsafe_op_in_unsafe_fn)]

use std::ops::Range;

use super::layout::{Block, Layout};
use super::simd::{Isa, Simd, run_tile, tile_lists};

/// What a convolution applies after its bias (then the optional affine).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    None,
    Relu,
    Elu,
    Sigmoid,
}

/// Applies `act` to one vector.
#[inline(always)]
pub(crate) unsafe fn activate<V: Simd>(act: Act, v: V) -> V {
    match act {
        Act::None => v,
        Act::Relu => V::max(v, V::zero()),
        // relu(x) + exp(min(x, 0)) - 1, as the nets' ELU.
        Act::Elu => V::select_pos(v, v, V::sub(V::exp(V::min(v, V::zero())), V::splat(1.0))),
        Act::Sigmoid => V::div(V::splat(1.0), V::add(V::splat(1.0), V::exp(V::sub(V::zero(), v)))),
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    pub cin: usize,
    pub cout: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvShape {
    pub fn out(&self, h: usize, w: usize) -> (usize, usize) {
        ((h + 2 * self.pad - self.kh) / self.stride + 1, (w + 2 * self.pad - self.kw) / self.stride + 1)
    }
}

/// A convolution ready to run: weights packed for one input layout, one
/// output lane width and one tile shape.
#[derive(Clone, Debug)]
pub struct PackedConv {
    pub shape: ConvShape,
    pub act: Act,
    /// Output lanes per block (the vector width).
    pub lanes: usize,
    /// Output blocks per tile and pixels per tile.
    pub nb: usize,
    pub p: usize,
    pub out_blocks: usize,
    in_blocks: Vec<Block>,
    weights: Vec<f32>,
    bias: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
    /// The logical weights, bias and affine, to repack for another tile shape.
    source: std::sync::Arc<Source>,
}

#[derive(Debug)]
struct Source {
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
    affine: Option<(Vec<f32>, Vec<f32>)>,
}

/// Where a convolution reads and writes, as strides in floats, so the same
/// kernel serves the forward pass (rows and pixels of a layout) and the
/// phases of a strided convolution's input gradient (every `s`-th row and
/// pixel). Pointers, because the threads of one layer write disjoint rows
/// of the same buffer.
#[derive(Clone, Copy)]
pub struct ConvIo {
    /// Lane 0 of input block 0 under output pixel (0, 0) and tap (0, 0).
    pub x: *const f32,
    pub x_oy: usize,
    pub x_ox: usize,
    pub x_ky: usize,
    pub x_kx: usize,
    pub x_block: usize,
    /// Lane 0 of the first output block at output pixel (0, 0).
    pub y: *mut f32,
    pub y_oy: usize,
    pub y_ox: usize,
    pub y_block: usize,
    pub oh: usize,
    pub ow: usize,
    /// Floats readable from `x` and writable from `y`: the kernels check
    /// once per call that every tile they will run stays inside them.
    pub x_len: usize,
    pub y_len: usize,
}

// SAFETY: the plan hands each thread disjoint work items (output rows and
// channel tiles), so the raw pointers are never written from two threads
// at the same place.
unsafe impl Send for ConvIo {}
unsafe impl Sync for ConvIo {}

impl ConvIo {
    /// A convolution of `shape` from a buffer of layout `xl` into block
    /// `y_block0` onwards of a buffer of layout `yl` (the input's halo holds the padding).
    ///
    /// # Safety
    /// `x` and `y` must point at live buffers of at least `xl.len()` and `yl.len()` floats.
    pub unsafe fn from_ptrs(shape: &ConvShape, x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, y_block0: usize) -> Self {
        assert!(shape.pad <= xl.halo, "padding {} needs a halo of at least that", shape.pad);
        let (oh, ow) = shape.out(xl.h, xl.w);
        let o = xl.halo - shape.pad;
        let (x_off, y_off) = (o * xl.row() + o * xl.lanes, yl.at(y_block0, 0, 0));
        Self {
            x_len: xl.len() - x_off,
            y_len: yl.len() - y_off,
            x: x.add(x_off),
            x_oy: shape.stride * xl.row(),
            x_ox: shape.stride * xl.lanes,
            x_ky: xl.row(),
            x_kx: xl.lanes,
            x_block: xl.block_stride(),
            y: y.add(y_off),
            y_oy: yl.row(),
            y_ox: yl.lanes,
            y_block: yl.block_stride(),
            oh,
            ow,
        }
    }

    pub fn new(shape: &ConvShape, x: &[f32], xl: &Layout, y: &mut [f32], yl: &Layout, y_block0: usize) -> Self {
        assert!(x.len() >= xl.len() && y.len() >= yl.len(), "buffers smaller than their layouts");
        // SAFETY: the lengths were just checked.
        unsafe { Self::from_ptrs(shape, x.as_ptr(), xl, y.as_mut_ptr(), yl, y_block0) }
    }
}

/// The direct convolution's register tiles, (blocks per tile, pixels per
/// tile), per ISA: handed to `$m!` after the tokens given.
macro_rules! conv_tiles {
    ($m:ident { $($pre:tt)* }) => {
        $m! {
            $($pre)*
            avx512: [(1, 8), (1, 12), (1, 14), (1, 16), (1, 24), (1, 28), (2, 6), (2, 8), (2, 12), (2, 14)],
            avx2: [(1, 4), (1, 6), (1, 8), (1, 12), (2, 4), (2, 6), (3, 3), (3, 4), (5, 2)],
        }
    };
}

conv_tiles!(tile_lists { #[doc = "The (blocks per tile, pixels per tile) shapes compiled for an ISA."] });

/// The tile shapes for kernels of `lanes` lanes (16: AVX-512; 8: AVX2 and portable share theirs).
pub fn tile_shapes_for_lanes(lanes: usize) -> &'static [(usize, usize)] {
    tile_shapes(if lanes == 16 { Isa::Avx512 } else { Isa::Avx2 })
}

/// The blocks per tile for callers that do not time tiles (training), for
/// `blocks` output vectors: 2 where they pair up, else 3 or 5 where those
/// are compiled and divide them (24 and 36 channels on AVX2), else 1. A
/// wider tile uses each broadcast input for more FMAs; the sums are the
/// same bits whatever the tile.
pub fn untimed_blocks(lanes: usize, blocks: usize) -> usize {
    let shapes = tile_shapes_for_lanes(lanes);
    [2, 3, 5].into_iter().find(|&nb| blocks.is_multiple_of(nb) && shapes.iter().any(|t| t.0 == nb)).unwrap_or(1)
}

impl PackedConv {
    /// `weight` is `[cout][cin][kh][kw]`; `affine` the BatchNorm after the
    /// activation as per-channel (scale, shift).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        shape: ConvShape,
        weight: &[f32],
        bias: Option<&[f32]>,
        act: Act,
        affine: Option<(&[f32], &[f32])>,
        input: &Layout,
        lanes: usize,
        (nb, p): (usize, usize),
    ) -> Self {
        let ConvShape { cin, cout, kh, kw, .. } = shape;
        assert_eq!(weight.len(), cout * cin * kh * kw, "weight size");
        assert_eq!(input.channels(), cin, "input channels");
        assert!(shape.pad <= input.halo, "padding {} needs a halo of at least that", shape.pad);
        let out_blocks = cout.div_ceil(lanes).div_ceil(nb) * nb;
        let ct = nb * lanes;
        let mut weights = Vec::with_capacity(out_blocks * lanes * cin * kh * kw);
        for t in 0..out_blocks / nb {
            for blk in &input.blocks {
                for ky in 0..kh {
                    for kx in 0..kw {
                        for l in 0..blk.valid {
                            let ci = blk.first + l;
                            for j in 0..ct {
                                let co = t * ct + j;
                                weights.push(if co < cout { weight[((co * cin + ci) * kh + ky) * kw + kx] } else { 0.0 });
                            }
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
        let source = std::sync::Arc::new(Source {
            weight: weight.to_vec(),
            bias: bias.map(<[f32]>::to_vec),
            affine: affine.map(|(s, h)| (s.to_vec(), h.to_vec())),
        });
        Self { shape, act, lanes, nb, p, out_blocks, in_blocks: input.blocks.clone(), weights, bias: per(bias, 0.0), scale, shift, source }
    }

    /// The same convolution packed for another tile shape.
    pub fn repack(&self, input: &Layout, tile: (usize, usize)) -> Self {
        let s = &self.source;
        let aff = s.affine.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice()));
        Self::new(self.shape, &s.weight, s.bias.as_deref(), self.act, aff, input, self.lanes, tile)
    }

    /// The logical weights `[cout][cin][kh][kw]`, bias and affine it was packed from.
    #[allow(clippy::type_complexity)]
    pub fn source(&self) -> (&[f32], Option<&[f32]>, Option<(&[f32], &[f32])>) {
        let s = &self.source;
        (&s.weight, s.bias.as_deref(), s.affine.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())))
    }

    /// The layout this convolution's output needs (before any concat).
    pub fn out_layout(&self, h: usize, w: usize, halo: usize) -> Layout {
        let (oh, ow) = self.shape.out(h, w);
        let mut l = Layout::blocked(self.shape.cout, self.lanes, oh, ow, halo);
        // Extra blocks of a tile that runs past cout hold zeros.
        while l.blocks.len() < self.out_blocks {
            l.blocks.push(Block { first: self.shape.cout, valid: 0 });
        }
        l
    }

    /// Work items: (output row, channel tile) pairs.
    pub fn items(&self, oh: usize) -> usize {
        oh * (self.out_blocks / self.nb)
    }

    /// Runs work items `items` on `isa`.
    ///
    /// # Safety
    /// `io` must describe live buffers of the layouts this convolution was
    /// packed for; `isa` must be supported by the CPU (from [`Isa::detect`]).
    pub unsafe fn run(&self, isa: Isa, io: &ConvIo, items: Range<usize>) {
        self.check_extent(io, &items);
        conv_tiles!(run_tile { isa, (self.nb, self.p), rows(c: &PackedConv = self, io: &ConvIo = io, items: Range<usize> = items), })
    }
}

impl PackedConv {
    /// Panics unless the tiles of `items` read and write inside `io`'s
    /// buffers. A tile computes `p` pixels even where a row has fewer left,
    /// so its reads run past the row's end by up to `p - 1` pixel strides:
    /// into the next row, or on the last row into the layout's slack.
    fn check_extent(&self, io: &ConvIo, items: &Range<usize>) {
        if items.is_empty() || io.ow == 0 {
            return;
        }
        let s = self.shape;
        let oy = (items.end - 1) / (self.out_blocks / self.nb);
        let last_tile = (io.ow - 1) / self.p * self.p;
        let lanes = self.in_blocks.iter().map(|b| b.valid).max().unwrap_or(0);
        let reads = oy * io.x_oy
            + (last_tile + self.p - 1) * io.x_ox
            + (self.in_blocks.len() - 1) * io.x_block
            + (s.kh - 1) * io.x_ky
            + (s.kw - 1) * io.x_kx
            + lanes;
        let writes = (self.out_blocks - 1) * io.y_block + oy * io.y_oy + (io.ow - 1) * io.y_ox + self.lanes;
        assert!(
            reads <= io.x_len && writes <= io.y_len,
            "convolution {s:?} with tile ({}, {}) at {}x{} would read {reads} of {} floats and write {writes} of {}",
            self.nb,
            self.p,
            io.oh,
            io.ow,
            io.x_len,
            io.y_len
        );
    }
}

#[inline(always)]
unsafe fn rows<V: Simd, const NB: usize, const P: usize>(c: &PackedConv, io: &ConvIo, items: Range<usize>) {
    debug_assert_eq!(V::L, c.lanes);
    let s = c.shape;
    let tiles = c.out_blocks / NB;
    let per_tile: usize = c.in_blocks.iter().map(|b| b.valid).sum::<usize>() * s.kh * s.kw * NB * V::L;
    for item in items {
        let (oy, t) = (item / tiles, item % tiles);
        let w = c.weights.as_ptr().add(t * per_tile);
        let ch = t * NB * V::L;
        let mut bias = [V::zero(); NB];
        let mut scale = [V::zero(); NB];
        let mut shift = [V::zero(); NB];
        for b in 0..NB {
            bias[b] = V::load(c.bias.as_ptr().add(ch + b * V::L));
            scale[b] = V::load(c.scale.as_ptr().add(ch + b * V::L));
            shift[b] = V::load(c.shift.as_ptr().add(ch + b * V::L));
        }
        let mut ox = 0;
        while ox < io.ow {
            let x = io.x.add(oy * io.x_oy + ox * io.x_ox);
            let acc = tile::<V, NB, P>(c, io, x, w, bias);
            let valid = P.min(io.ow - ox);
            for b in 0..NB {
                let yb = io.y.add((t * NB + b) * io.y_block + oy * io.y_oy + ox * io.y_ox);
                for (p, a) in acc.iter().enumerate().take(valid) {
                    let v = V::fma(activate(c.act, a[b]), scale[b], shift[b]);
                    v.store(yb.add(p * io.y_ox));
                }
            }
            ox += P;
        }
    }
}

/// One tile: `P` pixels from `x` (the input at the first pixel's first tap)
/// times `NB` output blocks, accumulated over every input channel and tap.
#[inline(always)]
unsafe fn tile<V: Simd, const NB: usize, const P: usize>(c: &PackedConv, io: &ConvIo, x: *const f32, w: *const f32, bias: [V; NB]) -> [[V; NB]; P] {
    let s = c.shape;
    let mut acc = [bias; P];
    let mut wp = w;
    for (bi, blk) in c.in_blocks.iter().enumerate() {
        let xb = x.add(bi * io.x_block);
        for ky in 0..s.kh {
            let xr = xb.add(ky * io.x_ky);
            for kx in 0..s.kw {
                let xk = xr.add(kx * io.x_kx);
                for l in 0..blk.valid {
                    let mut wv = [V::zero(); NB];
                    for (b, v) in wv.iter_mut().enumerate() {
                        *v = V::load(wp.add(b * V::L));
                    }
                    wp = wp.add(NB * V::L);
                    let xl = xk.add(l);
                    for (p, a) in acc.iter_mut().enumerate() {
                        let xv = V::splat(*xl.add(p * io.x_ox));
                        for b in 0..NB {
                            a[b] = V::fma(xv, wv[b], a[b]);
                        }
                    }
                }
            }
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plain nested loops over logical NCHW, the reference.
    // The reference takes what the kernel takes, spelled out.
    #[allow(clippy::too_many_arguments)]
    fn reference(s: ConvShape, x: &[f32], h: usize, w: usize, wt: &[f32], bias: &[f32], act: Act, aff: (&[f32], &[f32])) -> Vec<f32> {
        let (oh, ow) = s.out(h, w);
        let mut out = vec![0f32; s.cout * oh * ow];
        for co in 0..s.cout {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut v = bias[co] as f64;
                    for ci in 0..s.cin {
                        for ky in 0..s.kh {
                            for kx in 0..s.kw {
                                let (iy, ix) = ((oy * s.stride + ky) as isize - s.pad as isize, (ox * s.stride + kx) as isize - s.pad as isize);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    v += (x[(ci * h + iy as usize) * w + ix as usize] * wt[((co * s.cin + ci) * s.kh + ky) * s.kw + kx]) as f64;
                                }
                            }
                        }
                    }
                    let v = v as f32;
                    let a = match act {
                        Act::None => v,
                        Act::Relu => v.max(0.0),
                        Act::Elu => if v > 0.0 { v } else { v.exp() - 1.0 },
                        Act::Sigmoid => 1.0 / (1.0 + (-v).exp()),
                    };
                    out[(co * oh + oy) * ow + ox] = a * aff.0[co] + aff.1[co];
                }
            }
        }
        out
    }

    fn check(isa: Isa, s: ConvShape, h: usize, w: usize, act: Act, nhwc_input: bool) {
        check_with_halo(isa, s, h, w, act, nhwc_input, 1);
    }

    fn check_with_halo(isa: Isa, s: ConvShape, h: usize, w: usize, act: Act, nhwc_input: bool, halo: usize) {
        let lanes = isa.lanes();
        let val = |i: usize, m: usize| ((i * 7919 + m) % 1013) as f32 / 1013.0 - 0.5;
        let x: Vec<f32> = (0..s.cin * h * w).map(|i| val(i, 1)).collect();
        let wt: Vec<f32> = (0..s.cout * s.cin * s.kh * s.kw).map(|i| val(i, 2) * 0.3).collect();
        let bias: Vec<f32> = (0..s.cout).map(|i| val(i, 3)).collect();
        let sc: Vec<f32> = (0..s.cout).map(|i| 1.0 + val(i, 4)).collect();
        let sh: Vec<f32> = (0..s.cout).map(|i| val(i, 5)).collect();
        let want = reference(s, &x, h, w, &wt, &bias, act, (&sc, &sh));
        let xl = if nhwc_input { Layout::blocked(s.cin, s.cin, h, w, halo) } else { Layout::blocked(s.cin, lanes, h, w, halo) };
        let mut xb = vec![0f32; xl.len()];
        xl.from_nchw(&x, &mut xb);
        for &shape in tile_shapes(isa) {
            let c = PackedConv::new(s, &wt, Some(&bias), act, Some((&sc, &sh)), &xl, lanes, shape);
            let yl = c.out_layout(h, w, 1);
            let mut y = vec![0f32; yl.len()];
            let (oh, _) = s.shape_out(h, w);
            let io = ConvIo::new(&s, &xb, &xl, &mut y, &yl, 0);
            // In two halves, as two threads would.
            let n = c.items(oh);
            unsafe {
                c.run(isa, &io, 0..n / 2);
                c.run(isa, &io, n / 2..n);
            }
            let got = yl.to_nchw(&y);
            let got = &got[..want.len()];
            for (i, (g, e)) in got.iter().zip(&want).enumerate() {
                assert!((g - e).abs() <= 1e-4 * (1.0 + e.abs()), "{isa:?} {s:?} tile {shape:?} at {i}: {g} vs {e}");
            }
            // Halo untouched.
            assert_eq!(y[yl.at(0, 0, 0) - yl.lanes], 0.0);
        }
    }

    impl ConvShape {
        fn shape_out(&self, h: usize, w: usize) -> (usize, usize) {
            self.out(h, w)
        }
    }

    fn shapes() -> Vec<(ConvShape, usize, usize, Act, bool)> {
        let sh = |cin, cout, k, stride, pad| ConvShape { cin, cout, kh: k, kw: k, stride, pad };
        vec![
            (sh(36, 16, 3, 2, 0), 13, 21, Act::Relu, true),
            (sh(12, 16, 3, 1, 1), 9, 17, Act::Elu, false),
            (sh(6, 12, 3, 1, 1), 7, 11, Act::Elu, true),
            (sh(24, 36, 5, 2, 0), 15, 19, Act::Relu, false),
            (sh(36, 24, 5, 2, 0), 13, 23, Act::Relu, true),
            (sh(16, 48, 3, 1, 1), 7, 9, Act::Elu, false),
            (sh(20, 12, 3, 2, 1), 5, 5, Act::Sigmoid, false),
            (sh(16, 4, 1, 1, 0), 6, 9, Act::Elu, false),
            (sh(64, 64, 3, 1, 0), 4, 8, Act::None, false),
        ]
    }

    /// A fully connected layer as a 1x1 convolution of one pixel of 768
    /// lanes (Nvidia*'s first one in the plan): every tile computes its
    /// 12 or 28 pixels from the one there is, so its reads run 11 to 27
    /// pixels of 768 floats past it. The layout's slack must hold them
    /// (the kernel checks before it runs); before, one tile read 1 KB past
    /// the buffer, and CI crashed where that memory was not mapped.
    #[test]
    fn a_one_pixel_layout_of_many_lanes_holds_every_tiles_reads() {
        let s = ConvShape { cin: 768, cout: 250, kh: 1, kw: 1, stride: 1, pad: 0 };
        for isa in Isa::available() {
            check_with_halo(isa, s, 1, 1, Act::Elu, true, 0);
        }
    }

    #[test]
    fn every_tile_matches_the_reference_on_every_isa() {
        for isa in Isa::available() {
            for (s, h, w, act, nhwc) in shapes() {
                check(isa, s, h, w, act, nhwc);
            }
        }
    }
}
