//! The two gradients of a convolution, for training.
//!
//! Input gradient: a transposed convolution, computed as `stride x stride`
//! ordinary stride-1 convolutions of the output gradient, one per phase
//! of the input grid (the input pixels whose row and column leave the same
//! remainders), each with the taps that reach that phase, flipped. Every
//! input pixel belongs to exactly one phase, so the phases write disjoint
//! pixels and reuse the forward kernel unchanged ([`super::conv`]).
//!
//! Weight gradient: for each output-channel block, tap and group of input
//! lanes, a register tile accumulates output-gradient vectors times
//! broadcast input values over every output pixel; no im2col.

#![allow(unsafe_op_in_unsafe_fn)]

use std::ops::Range;

use super::conv::{Act, ConvIo, ConvShape, PackedConv};
use super::winograd::{self, Tiling, WinoConv};
use super::winograd_wgrad::WinoWeightGrad;
use super::layout::Layout;
use super::simd::{Isa, Portable, Simd};

/// One phase of the input gradient.
#[derive(Clone, Debug)]
struct Phase {
    conv: PackedConv,
    /// A stride-1 3x3 phase as Winograd F(4x4, 3x3), where its shape says it wins.
    wino: Option<WinoConv>,
    /// Rows/columns of the output gradient the phase's first pixel reads (may be negative: halo).
    row0: isize,
    col0: isize,
    /// First input pixel of the phase and the phase's size.
    iy0: usize,
    ix0: usize,
    n_y: usize,
    n_x: usize,
}

/// Taps of a `k`-wide kernel with stride `s` that reach input phase `a`
/// (ky = a + s j), and the phase's range of grid indices q (input pixel
/// `s q + a - pad`) inside an input of size `n`.
fn phase_extent(k: usize, s: usize, pad: usize, a: usize, n: usize) -> Option<(usize, usize, usize)> {
    let taps = k.saturating_sub(a).div_ceil(s);
    let q0 = pad.saturating_sub(a).div_ceil(s);
    let last = (n + pad).checked_sub(1 + a)? / s; // largest q with s q + a - pad <= n - 1
    (taps > 0 && last >= q0).then_some((taps, q0, last + 1 - q0))
}

/// The input gradient of one convolution, packed for its current weights.
#[derive(Clone, Debug)]
pub struct InputGrad {
    phases: Vec<Phase>,
    stride: usize,
    /// Halo the output-gradient buffer needs.
    pub dz_halo: usize,
}

impl InputGrad {
    /// `shape` is the forward convolution, `weight` its `[cout][cin][kh][kw]`
    /// weights, `dz` the layout of the output gradient (cout channels), and
    /// `(h, w)` the input size. The output gradient's halo must be at least
    /// [`InputGrad::halo_needed`]. With `winograd`, a 3x3 stride-1 pad-1
    /// convolution's gradient runs as that Winograd transform where
    /// [`winograd::wins`].
    pub fn new(shape: &ConvShape, weight: &[f32], dz: &Layout, lanes: usize, h: usize, w: usize, winograd: Option<Tiling>) -> Self {
        let ConvShape { cin, cout, kh, kw, stride: s, pad } = *shape;
        let mut phases = Vec::new();
        for a in 0..s {
            let Some((ja, qy0, n_y)) = phase_extent(kh, s, pad, a, h) else { continue };
            for b in 0..s {
                let Some((ib, qx0, n_x)) = phase_extent(kw, s, pad, b, w) else { continue };
                // w'[ci][co][j'][i'] = w[co][ci][a + s (ja-1-j')][b + s (ib-1-i')]
                let mut wt = vec![0f32; cin * cout * ja * ib];
                for ci in 0..cin {
                    for co in 0..cout {
                        for j in 0..ja {
                            for i in 0..ib {
                                let (ky, kx) = (a + s * (ja - 1 - j), b + s * (ib - 1 - i));
                                wt[((ci * cout + co) * ja + j) * ib + i] = weight[((co * cin + ci) * kh + ky) * kw + kx];
                            }
                        }
                    }
                }
                let sh = ConvShape { cin: cout, cout: cin, kh: ja, kw: ib, stride: 1, pad: 0 };
                let nb = super::conv::untimed_blocks(lanes, cin.div_ceil(lanes));
                let tile = super::conv::tile_shapes_for_lanes(lanes).iter().copied().find(|t| t.0 == nb).expect("tile");
                let conv = PackedConv::new(sh, &wt, None, Act::None, None, dz, lanes, tile);
                // Stride 1, pad 1: one phase, a pad-1 3x3 convolution of dz (its halo is the padding).
                let padded = ConvShape { pad: 1, ..sh };
                let wino = winograd.filter(|_| s == 1 && pad == 1 && winograd::wins(&padded, h, w)).map(|t| {
                    WinoConv::new(t, padded, &wt, None, Act::None, None, dz, lanes, winograd::default_tile(lanes, conv.out_blocks), conv.out_blocks)
                });
                phases.push(Phase {
                    conv,
                    wino,
                    row0: qy0 as isize - (ja as isize - 1),
                    col0: qx0 as isize - (ib as isize - 1),
                    iy0: s * qy0 + a - pad,
                    ix0: s * qx0 + b - pad,
                    n_y,
                    n_x,
                });
            }
        }
        let dz_halo = Self::halo_needed(shape, h, w);
        Self { phases, stride: s, dz_halo }
    }

    /// The halo the output gradient needs so every phase reads inside its buffer.
    pub fn halo_needed(shape: &ConvShape, h: usize, w: usize) -> usize {
        let (oh, ow) = shape.out(h, w);
        let mut need = 0usize;
        for (k, n, o) in [(shape.kh, h, oh), (shape.kw, w, ow)] {
            for a in 0..shape.stride {
                if let Some((taps, q0, nq)) = phase_extent(k, shape.stride, shape.pad, a, n) {
                    need = need.max((taps - 1).saturating_sub(q0));
                    need = need.max((q0 + nq).saturating_sub(o));
                }
            }
        }
        need
    }

    /// Writes the input gradient of one image into `dx` (layout `dxl`,
    /// cin channels) from the output gradient `dz` (layout `dzl`).
    ///
    /// # Safety
    /// Live buffers of the given layouts; `isa` supported by the CPU.
    pub unsafe fn run(&self, isa: Isa, dz: &[f32], dzl: &Layout, dx: &mut [f32], dxl: &Layout) {
        assert!(dzl.halo >= self.dz_halo, "output gradient halo {} < {}", dzl.halo, self.dz_halo);
        assert!(dz.len() >= dzl.len() && dx.len() >= dxl.len());
        let stride = self.stride;
        for p in &self.phases {
            let off = (p.row0 + dzl.halo as isize) as usize * dzl.row() + (p.col0 + dzl.halo as isize) as usize * dzl.lanes;
            let y_off = dxl.at(0, p.iy0, p.ix0);
            let io = ConvIo {
                x_len: dz.len() - off,
                y_len: dx.len() - y_off,
                x: dz.as_ptr().add(off),
                x_oy: dzl.row(),
                x_ox: dzl.lanes,
                x_ky: dzl.row(),
                x_kx: dzl.lanes,
                x_block: dzl.block_stride(),
                y: dx.as_mut_ptr().add(y_off),
                y_oy: stride * dxl.row(),
                y_ox: stride * dxl.lanes,
                y_block: dxl.block_stride(),
                oh: p.n_y,
                ow: p.n_x,
            };
            match &p.wino {
                Some(w) => w.run(isa, &io, 0..w.items(p.n_y, p.n_x)),
                None => p.conv.run(isa, &io, 0..p.conv.items(p.n_y)),
            }
        }
    }
}

/// A convolution's weight and bias gradients by the kernel its shape
/// takes: Winograd F(2x2, 3x3) for the 3x3 stride-1 pad-1 layers where
/// [`winograd::wins`] (2.25x fewer multiply-adds), else the direct one.
#[derive(Clone, Debug)]
pub enum ConvWeightGrad {
    Direct(WeightGrad),
    Winograd(WinoWeightGrad),
}

impl ConvWeightGrad {
    /// `zl` is the output gradient's blocked layout, `direct_xl` the input
    /// layout the direct kernel would read ([`WeightGrad::new`]); with
    /// `winograd`, eligible shapes take Winograd, which reads its own
    /// ([`ConvWeightGrad::input_layout`]).
    pub fn new(isa: Isa, shape: &ConvShape, h: usize, w: usize, zl: &Layout, direct_xl: &Layout, winograd: bool) -> Self {
        let (oh, ow) = shape.out(h, w);
        if winograd && winograd::wins(shape, oh, ow) {
            ConvWeightGrad::Winograd(WinoWeightGrad::new(isa, shape, h, w, zl))
        } else {
            ConvWeightGrad::Direct(WeightGrad::new(isa, shape, direct_xl))
        }
    }

    /// The layout the input must be in.
    pub fn input_layout(&self) -> &Layout {
        match self {
            ConvWeightGrad::Direct(g) => &g.xl,
            ConvWeightGrad::Winograd(g) => g.input_layout(),
        }
    }

    /// Whether [`ConvWeightGrad::add_image`] reads the blocked output gradient.
    pub fn reads_blocked(&self) -> bool {
        matches!(self, ConvWeightGrad::Winograd(_))
    }

    pub fn scratch_len(&self) -> usize {
        match self {
            ConvWeightGrad::Direct(g) => g.scratch_len(),
            ConvWeightGrad::Winograd(g) => g.scratch_len(),
        }
    }

    /// One image's gradients into `db` and the totals: `x` in
    /// [`ConvWeightGrad::input_layout`], the output gradient blocked as `z`
    /// (read only where [`ConvWeightGrad::reads_blocked`]) and plain as `dz`.
    ///
    /// # Safety
    /// As [`WeightGrad::add_image`].
    pub unsafe fn add_image(&self, x: &[f32], z: &[f32], dz: &[f32], db: &mut [f32], totals: &mut [f32]) {
        match self {
            ConvWeightGrad::Direct(g) => g.add_image(x, dz, db, totals),
            ConvWeightGrad::Winograd(g) => g.add_image(x, z, dz, db, totals),
        }
    }

    /// The totals into `dw`, zeroed for the next run of images.
    pub fn finish(&self, totals: &mut [f32], dw: &mut [f32]) {
        match self {
            ConvWeightGrad::Direct(g) => g.finish(totals, dw),
            ConvWeightGrad::Winograd(g) => g.finish(totals, dw),
        }
    }
}

/// The weight and bias gradients of one convolution, laid out once per
/// layer shape and input layout: its columns, register tiles and band of
/// rows serve every image of a batch.
///
/// A register tile is an outer product per output pixel: `CT` output
/// channels (broadcast gradient values) times up to `CV` (at most 3) input
/// vectors (chunks of a pixel's channels, or the taps of a kernel row when
/// the channels fit one vector), so each load feeds several FMAs. Every
/// tile sums each weight's products in the same order (pixels along a
/// row, then rows), so the tile shape never changes the bits.
#[derive(Clone, Debug)]
pub struct WeightGrad {
    isa: Isa,
    shape: ConvShape,
    xl: Layout,
    cols: Vec<Column>,
    tiles: Vec<Tile>,
    /// Output rows per band.
    band: usize,
}

/// One register tile: output channels `co0..co0 + ct` times columns `j..j + cv`.
#[derive(Clone, Copy, Debug)]
struct Tile {
    co0: usize,
    ct: usize,
    j: usize,
    cv: usize,
}

/// Lanes, output channels and columns of a register tile on `isa`.
fn tile_dims(isa: Isa) -> (usize, usize, usize) {
    match isa {
        Isa::Avx512 => (16, 8, 3),
        // 4 x 3 accumulators, 3 input vectors and a broadcast are all 16 of
        // AVX2's registers: LLVM kept one accumulator on the stack, and the
        // store-to-load round trip on every pixel bound the loop. 4 x 2 fits
        // (F-RFCN trained 1.25-1.40x faster, docs/speed.md).
        Isa::Avx2 => (8, 4, 2),
        _ => (Portable::L, 4, 3),
    }
}

impl WeightGrad {
    /// For inputs of layout `xl`: all channels of a pixel together (one
    /// block), halo at least the padding.
    pub fn new(isa: Isa, shape: &ConvShape, xl: &Layout) -> Self {
        assert!(xl.halo >= shape.pad && xl.blocks.len() == 1 && xl.lanes >= shape.cin, "one block of every channel, halo at least the padding");
        let ConvShape { cin, cout, kh, kw, stride, .. } = *shape;
        let (lanes, ct_max, cv_max) = tile_dims(isa);
        // Columns: every (tap, chunk of `lanes` channels).
        let chunks = cin.div_ceil(lanes);
        let mut cols = Vec::with_capacity(kh * kw * chunks);
        for ky in 0..kh {
            for kx in 0..kw {
                for c in 0..chunks {
                    cols.push(Column { offset: ky * xl.row() + kx * xl.lanes + c * lanes, ci0: c * lanes, ky, kx });
                }
            }
        }
        let mut tiles = Vec::new();
        let mut co0 = 0;
        while co0 < cout {
            // Tiles of the widest channel count, then of 4, 2 and 1 for what is left.
            let ct = [ct_max, 4, 2, 1].into_iter().find(|&c| c <= ct_max && c <= cout - co0).expect("1 fits");
            let mut j = 0;
            while j < cols.len() {
                let cv = cv_max.min(cols.len() - j);
                tiles.push(Tile { co0, ct, j, cv });
                j += cv;
            }
            co0 += ct;
        }
        // Bands of output rows whose input rows stay in the core's L2 while
        // every tile passes over them: a tile reads only a few of each input
        // pixel's channels, so tile after tile over the whole image streamed
        // the image from memory once per tile. Each tile's row sums are added
        // to its total in row order, as before: the band never changes the bits.
        let band = (L2_BUDGET / (xl.row() * 4)).saturating_sub(kh) / stride + 1;
        WeightGrad { isa, shape: *shape, xl: xl.clone(), cols, tiles, band }
    }

    /// Floats of the per-tile totals [`WeightGrad::add_image`] keeps.
    pub fn scratch_len(&self) -> usize {
        let (lanes, ct, _) = tile_dims(self.isa);
        self.tiles.len() * ct * 3 * lanes
    }

    /// Adds one image's bias gradient to `db` (`[cout]`) and its weight
    /// gradient to the tiles' running `totals` (scratch of
    /// [`WeightGrad::scratch_len`] floats, zeroed, between calls of
    /// [`WeightGrad::finish`]). `x` is the convolution's input in the layout
    /// given to [`WeightGrad::new`], `dz` the gradient at its pre-activation
    /// output as plain `[cout][OH][OW]`. The totals are added into the
    /// weights once per run of images, not per image: scattered over a
    /// `[cout][cin][kh][kw]` array, those adds were 5% of Nvidia*'s
    /// training step (`perf record`).
    ///
    /// # Safety
    /// The ISA given to [`WeightGrad::new`] must be supported by this CPU.
    pub unsafe fn add_image(&self, x: &[f32], dz: &[f32], db: &mut [f32], totals: &mut [f32]) {
        let s = &self.shape;
        let (oh, ow) = s.out(self.xl.h, self.xl.w);
        assert!(x.len() >= self.xl.len(), "x holds the layout");
        assert_eq!(dz.len(), s.cout * oh * ow, "dz is [cout][OH][OW]");
        assert_eq!(db.len(), s.cout);
        assert_eq!(totals.len(), self.scratch_len(), "the totals of this layer's tiles");
        add_bias_grad(dz, oh * ow, db);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => wgrad_avx512(self, x, dz, totals),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => wgrad_avx2(self, x, dz, totals),
            _ => wgrad::<Portable, 4>(self, x, dz, totals),
        }
    }

    /// The images' weight gradient so far added to `dw` (`[cout][cin][kh][kw]`),
    /// and the totals zeroed for the next run of images.
    pub fn finish(&self, totals: &mut [f32], dw: &mut [f32]) {
        let s = &self.shape;
        assert_eq!(dw.len(), s.cout * s.cin * s.kh * s.kw);
        assert_eq!(totals.len(), self.scratch_len(), "the totals of this layer's tiles");
        self.add_totals(totals, dw);
        totals.fill(0.0);
    }

    /// Each tile's totals (`[CT][3][lanes]`) added to its weights.
    fn add_totals(&self, totals: &[f32], dw: &mut [f32]) {
        let (lanes, ct_max, _) = tile_dims(self.isa);
        let ConvShape { cin, kh, kw, .. } = self.shape;
        for (t, total) in self.tiles.iter().zip(totals.chunks(ct_max * 3 * lanes)) {
            for (i, row) in total.chunks(3 * lanes).enumerate().take(t.ct) {
                for (col, v) in self.cols[t.j..t.j + t.cv].iter().zip(row.chunks(lanes)) {
                    for (l, v) in v.iter().enumerate().take(cin.saturating_sub(col.ci0).min(lanes)) {
                        dw[(((t.co0 + i) * cin + col.ci0 + l) * kh + col.ky) * kw + col.kx] += v;
                    }
                }
            }
        }
    }
}

/// Each output channel's plane of `dz` (`plane` floats) summed into its
/// bias gradient, the same order whichever weight-gradient kernel runs.
pub(super) fn add_bias_grad(dz: &[f32], plane: usize, db: &mut [f32]) {
    for (co, d) in db.iter_mut().enumerate() {
        *d += super::norm::sum(&dz[co * plane..(co + 1) * plane]) as f32;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn wgrad_avx512(g: &WeightGrad, x: &[f32], dz: &[f32], totals: &mut [f32]) {
    wgrad::<super::simd::Avx512, 8>(g, x, dz, totals)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn wgrad_avx2(g: &WeightGrad, x: &[f32], dz: &[f32], totals: &mut [f32]) {
    wgrad::<super::simd::Avx2, 4>(g, x, dz, totals)
}

/// One column of a weight-gradient tile: the input vector at `offset`
/// (floats from the tap-(0, 0) pixel), for channels `ci0..` and tap `(ky, kx)`.
#[derive(Clone, Copy, Debug)]
struct Column {
    offset: usize,
    ci0: usize,
    ky: usize,
    kx: usize,
}

/// Every tile over every band of rows; `CT` is the widest tile's channels.
#[inline(always)]
unsafe fn wgrad<V: Simd, const CT: usize>(g: &WeightGrad, x: &[f32], dz: &[f32], totals: &mut [f32]) {
    // The tiles were laid out for `tile_dims`'s widths: the entry points must pass the same.
    let (lanes, ct, _) = tile_dims(g.isa);
    assert_eq!((lanes, ct), (V::L, CT), "tile widths of {:?}", g.isa);
    let (xl, stride, pad) = (&g.xl, g.shape.stride, g.shape.pad);
    let (oh, ow) = g.shape.out(xl.h, xl.w);
    let o = xl.halo - pad;
    let x0 = x.as_ptr().add(o * xl.row() + o * xl.lanes);
    let (x_oy, x_ox) = (stride * xl.row(), stride * xl.lanes);
    let per_tile = CT * 3 * V::L;
    let mut r0 = 0;
    while r0 < oh {
        let rows = r0..(r0 + g.band).min(oh);
        for (t, total) in g.tiles.iter().zip(totals.chunks_exact_mut(per_tile)) {
            let tile = pad3(&g.cols[t.j..t.j + t.cv]);
            let total = total.as_mut_ptr();
            match t.ct {
                c if c == CT => tile_sum::<V, CT>(x0, x_oy, x_ox, dz, t.co0, oh * ow, rows.clone(), ow, &tile, t.cv, total),
                4 => tile_sum::<V, 4>(x0, x_oy, x_ox, dz, t.co0, oh * ow, rows.clone(), ow, &tile, t.cv, total),
                2 => tile_sum::<V, 2>(x0, x_oy, x_ox, dz, t.co0, oh * ow, rows.clone(), ow, &tile, t.cv, total),
                _ => tile_sum::<V, 1>(x0, x_oy, x_ox, dz, t.co0, oh * ow, rows.clone(), ow, &tile, t.cv, total),
            }
        }
        r0 = rows.end;
    }
}

/// Bytes of input rows a band of output rows may span (half of a 512 KB L2).
const L2_BUDGET: usize = 256 << 10;

/// A tile of up to three columns, padded to three with repeats of the first.
fn pad3(t: &[Column]) -> [Column; 3] {
    std::array::from_fn(|i| t[i.min(t.len() - 1)])
}

/// `CT` output channels from `co0` times `cv` (1 to 3) columns, summed
/// over the output pixels of `rows` into `total` (row sums first, then
/// their total: short addition chains).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn tile_sum<V: Simd, const CT: usize>(
    x0: *const f32,
    x_oy: usize,
    x_ox: usize,
    dz: &[f32],
    co0: usize,
    plane: usize,
    rows: Range<usize>,
    ow: usize,
    cols: &[Column; 3],
    cv: usize,
    total: *mut f32,
) {
    match cv {
        3 => tile_cv::<V, CT, 3>(x0, x_oy, x_ox, dz, co0, plane, rows, ow, cols, total),
        2 => tile_cv::<V, CT, 2>(x0, x_oy, x_ox, dz, co0, plane, rows, ow, cols, total),
        _ => tile_cv::<V, CT, 1>(x0, x_oy, x_ox, dz, co0, plane, rows, ow, cols, total),
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn tile_cv<V: Simd, const CT: usize, const CV: usize>(
    x0: *const f32,
    x_oy: usize,
    x_ox: usize,
    dz: &[f32],
    co0: usize,
    plane: usize,
    rows: Range<usize>,
    ow: usize,
    cols: &[Column; 3],
    total: *mut f32,
) {
    let dzp = dz.as_ptr().add(co0 * plane);
    let mut offs = [0usize; CV];
    for (o, c) in offs.iter_mut().zip(cols) {
        *o = c.offset;
    }
    for oy in rows {
        let mut acc = [[V::zero(); CV]; CT];
        let xr = x0.add(oy * x_oy);
        let zr = dzp.add(oy * ow);
        for ox in 0..ow {
            let xp = xr.add(ox * x_ox);
            let mut xv = [V::zero(); CV];
            for (v, o) in xv.iter_mut().zip(&offs) {
                *v = V::load(xp.add(*o));
            }
            for (i, a) in acc.iter_mut().enumerate() {
                let d = V::splat(*zr.add(i * plane + ox));
                for (av, xvv) in a.iter_mut().zip(&xv) {
                    *av = V::fma(d, *xvv, *av);
                }
            }
        }
        // Totals are `[CT][3][L]` floats (rows of a narrower tile first).
        for (i, a) in acc.iter().enumerate() {
            for (c, av) in a.iter().enumerate() {
                let t = total.add((i * 3 + c) * V::L);
                V::add(V::load(t), *av).store(t);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference gradients of y = conv(x) (no activation) for upstream `g`.
    #[allow(clippy::type_complexity)]
    fn reference(s: &ConvShape, x: &[f32], h: usize, w: usize, wt: &[f32], g: &[f32]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (oh, ow) = s.out(h, w);
        let mut dx = vec![0f64; s.cin * h * w];
        let mut dw = vec![0f64; wt.len()];
        let mut db = vec![0f64; s.cout];
        for co in 0..s.cout {
            for oy in 0..oh {
                for ox in 0..ow {
                    let gv = g[(co * oh + oy) * ow + ox] as f64;
                    db[co] += gv;
                    for ci in 0..s.cin {
                        for ky in 0..s.kh {
                            for kx in 0..s.kw {
                                let (iy, ix) = ((oy * s.stride + ky) as isize - s.pad as isize, (ox * s.stride + kx) as isize - s.pad as isize);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    let xi = (ci * h + iy as usize) * w + ix as usize;
                                    let wi = ((co * s.cin + ci) * s.kh + ky) * s.kw + kx;
                                    dx[xi] += gv * wt[wi] as f64;
                                    dw[wi] += gv * x[xi] as f64;
                                }
                            }
                        }
                    }
                }
            }
        }
        (dx, dw, db)
    }

    fn check(isa: Isa, s: ConvShape, h: usize, w: usize, nhwc: bool) {
        let lanes = isa.lanes();
        let val = |i: usize, m: usize| ((i * 7919 + m * 31) % 1013) as f32 / 1013.0 - 0.5;
        let x: Vec<f32> = (0..s.cin * h * w).map(|i| val(i, 1)).collect();
        let wt: Vec<f32> = (0..s.cout * s.cin * s.kh * s.kw).map(|i| val(i, 2)).collect();
        let (oh, ow) = s.out(h, w);
        let g: Vec<f32> = (0..s.cout * oh * ow).map(|i| val(i, 3)).collect();
        let (rdx, rdw, rdb) = reference(&s, &x, h, w, &wt, &g);
        // Input gradient.
        let halo = InputGrad::halo_needed(&s, h, w).max(1);
        let gl = Layout::blocked(s.cout, lanes, oh, ow, halo);
        let mut gb = vec![0f32; gl.len()];
        gl.from_nchw(&g, &mut gb);
        for winograd in [None, Some(Tiling::F4), Some(Tiling::F2)] {
            let ig = InputGrad::new(&s, &wt, &gl, lanes, h, w, winograd);
            let dxl = Layout::blocked(s.cin, lanes, h, w, 1);
            let mut dxb = vec![0f32; dxl.len()];
            unsafe { ig.run(isa, &gb, &gl, &mut dxb, &dxl) };
            let dx = dxl.to_nchw(&dxb);
            for (i, (a, b)) in dx.iter().zip(&rdx).enumerate() {
                assert!((*a as f64 - b).abs() < 1e-4 * (1.0 + b.abs()), "{isa:?} {s:?} winograd {winograd:?}: dx[{i}] {a} vs {b}");
            }
            let used = ig.phases.iter().any(|p| p.wino.is_some());
            let (oh, ow) = s.out(h, w);
            let wins = winograd::wins(&ConvShape { cin: s.cout, cout: s.cin, ..s }, oh, ow);
            assert_eq!(used, winograd.is_some() && wins, "{s:?} {winograd:?}");
        }
        // Weight and bias gradients, from the input with a pixel's channels together.
        let _ = nhwc;
        let xl = Layout::blocked(s.cin, s.cin, h, w, s.pad.max(1));
        let mut xb = vec![0f32; xl.len()];
        xl.from_nchw(&x, &mut xb);
        let mut dw = vec![0f32; wt.len()];
        let mut db = vec![0f32; s.cout];
        let wg = WeightGrad::new(isa, &s, &xl);
        let mut totals = vec![0f32; wg.scratch_len()];
        // Two images' worth (the same one twice) into the totals, then the weights.
        unsafe {
            wg.add_image(&xb, &g, &mut db, &mut totals);
            wg.add_image(&xb, &g, &mut db, &mut totals);
        }
        wg.finish(&mut totals, &mut dw);
        assert!(totals.iter().all(|t| *t == 0.0), "finish leaves the totals zeroed");
        let (rdw, rdb): (Vec<f64>, Vec<f64>) = (rdw.iter().map(|v| 2.0 * v).collect(), rdb.iter().map(|v| 2.0 * v).collect());
        for (i, (a, b)) in dw.iter().zip(&rdw).enumerate() {
            assert!((*a as f64 - b).abs() < 1e-3 * (1.0 + b.abs()), "{isa:?} {s:?} dw[{i}] {a} vs {b}");
        }
        for (a, b) in db.iter().zip(&rdb) {
            assert!((*a as f64 - b).abs() < 1e-3 * (1.0 + b.abs()));
        }
    }

    #[test]
    fn gradients_match_the_reference_on_every_isa() {
        let sh = |cin, cout, k, stride, pad| ConvShape { cin, cout, kh: k, kw: k, stride, pad };
        let cases = [
            (sh(36, 16, 3, 2, 0), 13, 21, true),
            (sh(12, 16, 3, 1, 1), 9, 17, false),
            (sh(16, 12, 3, 2, 1), 11, 10, false),
            (sh(24, 36, 5, 2, 0), 15, 19, false),
            (sh(16, 4, 1, 1, 0), 6, 9, false),
            (sh(6, 12, 3, 1, 1), 7, 11, true),
            (sh(20, 20, 3, 1, 0), 6, 8, false),
            (sh(16, 24, 3, 1, 1), 13, 22, false),
        ];
        for isa in [Isa::Portable, Isa::detect()] {
            for (s, h, w, nhwc) in cases {
                check(isa, s, h, w, nhwc);
            }
        }
    }
}
