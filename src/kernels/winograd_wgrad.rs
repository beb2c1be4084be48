//! The weight gradient of a 3x3 stride-1 pad-1 convolution as Winograd
//! F(2x2, 3x3), for training (Lavin and Gray, 2016).
//!
//! The forward pass of a 2x2 output tile is `Y = A^T [U . V] A`, with
//! `U = G g G^T` the transformed kernel and `V = B^T d B` the transformed
//! 4x4 input patch, so the kernel's gradient is `dg = G^T dU G` with
//! `dU = sum over tiles of (A dY A^T) . V`, per output and input channel:
//! 16 sums of products per channel pair and tile, 4 multiply-adds per
//! output pixel where the direct kernel ([`super::conv_grad::WeightGrad`])
//! does 9. Those sums are 16 matrix products, output channels by input
//! channels over a band of tiles, each run as register tiles of output
//! gradient vectors times broadcast input values. `G^T dU G` is taken once
//! per run of images, in f64, when the totals go into the weights.
//!
//! The transforms' coefficients are 0, +-1 and 1/2, so the result rounds
//! about as the direct sum does: on F-RFCN's 12->16 layer at 94x168 its
//! largest error against f64 was 4.2e-7 of the largest weight gradient,
//! the direct kernel's 4.6e-7 (2.2-2.7e-7 against 1.5-2.7e-7 on three
//! smaller layers). A weight gradient feeds nothing but Adam, so unlike a
//! forward value it cannot flip a ReLU downstream: every net's layers take
//! it where [`super::winograd::wins`], as their input gradients do. On one
//! thread it ran that layer's image 1.6x faster than the direct kernel,
//! the transforms and their stores about half its time, and lost on the
//! 6-channel first layer (`cargo bench --bench winograd`, docs/speed.md).

#![allow(unsafe_op_in_unsafe_fn)]

use super::conv::ConvShape;
use super::layout::Layout;
use super::simd::{Isa, Portable, Simd};
use super::winograd::{eligible, input_1d, scratch};

/// Transform positions of a tile (4x4).
const POS: usize = 16;

/// Floats between one transform position's run of tiles and the next
/// beyond the run itself: with runs of 32, 64 or 128 tiles the 16
/// positions' stores fell 2-8 KB apart, on the same cache sets, and the
/// kernel ran 2x slower than with 84 (`cargo bench --bench winograd`).
const SKEW: usize = 16;

/// Tiles a band holds at most: a band's transformed input and gradient
/// (16 positions of both channel runs, 2 KB a tile for 16 + 16 channels)
/// stay in L2 while the 16 products read them, and each register tile's
/// totals are loaded and stored once per 64 tiles' products. With the
/// skew, bands of 32 to 128 tiles timed alike.
const BAND_TILES: usize = 64;

/// The weight and bias gradients of one 3x3 stride-1 pad-1 convolution,
/// laid out once per layer shape; the same image loop as
/// [`super::conv_grad::WeightGrad`] (images into totals, totals into the
/// weights once per run of images).
#[derive(Clone, Debug)]
pub struct WinoWeightGrad {
    isa: Isa,
    shape: ConvShape,
    /// The input's layout; its size is the layer's.
    xl: Layout,
    zl: Layout,
    /// Input and output channels rounded up to whole vectors.
    ci_pad: usize,
    co_pad: usize,
}

impl WinoWeightGrad {
    /// For a convolution `shape` of `(h, w)` inputs, the input in
    /// [`WinoWeightGrad::input_layout`] and the output gradient in `zl`
    /// (blocks of the ISA's lanes, halo at least 1).
    pub fn new(isa: Isa, shape: &ConvShape, h: usize, w: usize, zl: &Layout) -> Self {
        assert!(eligible(shape), "Winograd F(2x2, 3x3) weight gradient is for 3x3 stride-1 pad-1 convolutions, not {shape:?}");
        let lanes = isa.lanes();
        assert!(
            *zl == Layout { halo: zl.halo, ..Layout::blocked(shape.cout, lanes, h, w, 0) } && zl.halo >= 1,
            "the output gradient in blocks of {lanes} lanes with a halo"
        );
        let (ci_pad, co_pad) = (shape.cin.div_ceil(lanes) * lanes, shape.cout.div_ceil(lanes) * lanes);
        Self { isa, shape: *shape, xl: Layout::blocked(shape.cin, lanes, h, w, 2), zl: zl.clone(), ci_pad, co_pad }
    }

    /// The layout [`WinoWeightGrad::add_image`] takes the input in: blocks
    /// of the ISA's lanes and a halo of 2, so a partial last tile's patch
    /// reads zeros, not past its block.
    pub fn input_layout(&self) -> &Layout {
        &self.xl
    }

    /// Floats of the totals [`WinoWeightGrad::add_image`] keeps: `[position][cin][co_pad]`.
    pub fn scratch_len(&self) -> usize {
        POS * self.shape.cin * self.co_pad
    }

    /// Adds one image's bias gradient to `db` and its weight gradient to
    /// the running `totals` (zeroed, [`WinoWeightGrad::scratch_len`]
    /// floats). `x` is the input in [`WinoWeightGrad::input_layout`], `z`
    /// the gradient at the pre-activation output in the layout given to
    /// [`WinoWeightGrad::new`], `dz` the same as plain `[cout][H][W]` (the
    /// bias gradient's sums, in the direct kernel's order).
    ///
    /// # Safety
    /// The ISA given to [`WinoWeightGrad::new`] must be supported by this CPU.
    pub unsafe fn add_image(&self, x: &[f32], z: &[f32], dz: &[f32], db: &mut [f32], totals: &mut [f32]) {
        let plane = self.xl.h * self.xl.w;
        assert!(x.len() >= self.xl.len() && z.len() >= self.zl.len(), "x and z hold their layouts");
        assert_eq!(dz.len(), self.shape.cout * plane, "dz is [cout][H][W]");
        assert_eq!(db.len(), self.shape.cout);
        assert_eq!(totals.len(), self.scratch_len(), "the totals of this layer");
        super::conv_grad::add_bias_grad(dz, plane, db);
        IMAGES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        match self.isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => image_avx512(self, x, z, totals),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => image_avx2(self, x, z, totals),
            _ => image::<Portable, 6>(self, x, z, totals),
        }
    }

    /// The images' weight gradient so far, `G^T dU G` per channel pair,
    /// added to `dw` (`[cout][cin][3][3]`), and the totals zeroed.
    // Matrix indices, as in the transform.
    #[allow(clippy::needless_range_loop)]
    pub fn finish(&self, totals: &mut [f32], dw: &mut [f32]) {
        const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];
        let ConvShape { cin, cout, .. } = self.shape;
        assert_eq!(dw.len(), cout * cin * 9);
        assert_eq!(totals.len(), self.scratch_len(), "the totals of this layer");
        for co in 0..cout {
            for ci in 0..cin {
                let du = |p: usize| totals[(p * cin + ci) * self.co_pad + co] as f64;
                // G^T dU, then (G^T dU) G.
                let mut left = [[0f64; 4]; 3];
                for k in 0..3 {
                    for j in 0..4 {
                        left[k][j] = (0..4).map(|i| G[i][k] * du(i * 4 + j)).sum();
                    }
                }
                for k in 0..3 {
                    for l in 0..3 {
                        let v: f64 = (0..4).map(|j| left[k][j] * G[j][l]).sum();
                        dw[(co * cin + ci) * 9 + k * 3 + l] += v as f32;
                    }
                }
            }
        }
        totals.fill(0.0);
    }
}

/// Images [`WinoWeightGrad::add_image`] has taken in this process: tests
/// see which layers' weight gradients ran as Winograd.
static IMAGES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// How many images' weight gradients have run as Winograd F(2x2, 3x3) in this process.
pub fn images() -> usize {
    IMAGES.load(std::sync::atomic::Ordering::Relaxed)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn image_avx512(g: &WinoWeightGrad, x: &[f32], z: &[f32], totals: &mut [f32]) {
    image::<super::simd::Avx512, 12>(g, x, z, totals)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn image_avx2(g: &WinoWeightGrad, x: &[f32], z: &[f32], totals: &mut [f32]) {
    // 2 x 6 accumulators, 2 gradient vectors and a broadcast: 15 of AVX2's 16 registers.
    image::<super::simd::Avx2, 6>(g, x, z, totals)
}

/// Every band of tiles: transforms into the scratch, then the 16
/// products into the totals. `NI` is the widest run of input channels a
/// register tile broadcasts.
#[inline(always)]
unsafe fn image<V: Simd, const NI: usize>(g: &WinoWeightGrad, x: &[f32], z: &[f32], totals: &mut [f32]) {
    debug_assert_eq!(V::L, g.isa.lanes());
    let (tiles_y, tiles_x) = (g.xl.h.div_ceil(2), g.xl.w.div_ceil(2));
    let (ci_pad, co_pad, cin) = (g.ci_pad, g.co_pad, g.shape.cin);
    // The vector code stays out of closures: one compiles without the
    // entry point's target features. The forward kernels' scratch: the
    // kernels never nest.
    let vb = scratch(POS * (BAND_TILES * (ci_pad + co_pad) + 2 * SKEW));
    let mb = vb.add(POS * (BAND_TILES * ci_pad + SKEW));
    let n_tiles = tiles_y * tiles_x;
    let mut t0 = 0;
    while t0 < n_tiles {
        let k = BAND_TILES.min(n_tiles - t0);
        // Floats from one position's run of tiles to the next.
        let (vs, ms) = (k * ci_pad + SKEW, k * co_pad + SKEW);
        for t in 0..k {
            let (ty, tx) = ((t0 + t) / tiles_x, (t0 + t) % tiles_x);
            transform_input::<V>(g, x, ty, tx, t, vs, vb);
            transform_grad::<V>(g, z, ty, tx, t, ms, mb);
        }
        for pos in 0..POS {
            let (vp, mp) = (vb.add(pos * vs), mb.add(pos * ms));
            let tot = totals.as_mut_ptr().add(pos * cin * co_pad);
            let mut c0 = 0;
            while c0 < co_pad {
                let nc = if co_pad - c0 >= 2 * V::L { 2 } else { 1 };
                let mut i0 = 0;
                while i0 < cin {
                    let ni = NI.min(cin - i0);
                    let (m, v, t) = (mp.add(c0), vp.add(i0), tot.add(i0 * co_pad + c0));
                    products_nc::<V, NI>(nc, ni, m, co_pad, v, ci_pad, k, t, co_pad);
                    i0 += ni;
                }
                c0 += nc * V::L;
            }
        }
        t0 += k;
    }
}

/// `B^T d B` of tile `(ty, tx)`'s 4x4 input patch, every channel vector,
/// to `vb[position * vs + t * ci_pad]`.
#[inline(always)]
unsafe fn transform_input<V: Simd>(g: &WinoWeightGrad, x: &[f32], ty: usize, tx: usize, t: usize, vs: usize, vb: *mut f32) {
    let xl = &g.xl;
    // Patch row 0 is input row 2 ty - 1 (the padding), inside the halo of 2.
    let o = xl.halo - 1;
    for b in 0..xl.blocks.len() {
        let base = x.as_ptr().add(b * xl.block_stride() + (2 * ty + o) * xl.row() + (2 * tx + o) * V::L);
        let mut d = [[V::zero(); 4]; 4];
        for (i, row) in d.iter_mut().enumerate() {
            for (j, e) in row.iter_mut().enumerate() {
                *e = V::load(base.add(i * xl.row() + j * V::L));
            }
        }
        let mut e = [[V::zero(); 4]; 4];
        for j in 0..4 {
            let col = input_1d::<V, 4>([d[0][j], d[1][j], d[2][j], d[3][j]]);
            for i in 0..4 {
                e[i][j] = col[i];
            }
        }
        for (i, row) in e.iter().enumerate() {
            for (j, v) in input_1d::<V, 4>(*row).iter().enumerate() {
                v.store(vb.add((i * 4 + j) * vs + t * g.ci_pad + b * V::L));
            }
        }
    }
}

/// `A dY A^T` of tile `(ty, tx)`'s 2x2 output gradient, every channel
/// vector, to `mb[position * ms + t * co_pad]`. A's rows are (1, 0), (1, 1),
/// (1, -1), (0, -1).
#[inline(always)]
unsafe fn transform_grad<V: Simd>(g: &WinoWeightGrad, z: &[f32], ty: usize, tx: usize, t: usize, ms: usize, mb: *mut f32) {
    let zl = &g.zl;
    for b in 0..zl.blocks.len() {
        // A partial last tile reads the zero halo past the last row or column.
        let base = z.as_ptr().add(b * zl.block_stride() + (2 * ty + zl.halo) * zl.row() + (2 * tx + zl.halo) * V::L);
        let (d00, d01) = (V::load(base), V::load(base.add(V::L)));
        let (d10, d11) = (V::load(base.add(zl.row())), V::load(base.add(zl.row() + V::L)));
        let (c0, c1) = (grad_1d(d00, d10), grad_1d(d01, d11));
        for i in 0..4 {
            for (j, v) in grad_1d(c0[i], c1[i]).iter().enumerate() {
                v.store(mb.add((i * 4 + j) * ms + t * g.co_pad + b * V::L));
            }
        }
    }
}

/// A (d0, d1): one column or row of a 2x2 gradient, transformed.
#[inline(always)]
unsafe fn grad_1d<V: Simd>(d0: V, d1: V) -> [V; 4] {
    [d0, V::add(d0, d1), V::sub(d0, d1), V::sub(V::zero(), d1)]
}

/// [`products`] for `nc` (1 or 2) gradient vectors and `ni` (1 to `NI`) input channels.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn products_nc<V: Simd, const NI: usize>(nc: usize, ni: usize, m: *const f32, ms: usize, v: *const f32, vs: usize, k: usize, t: *mut f32, ts: usize) {
    macro_rules! by_ni {
        ($nc:literal, $($n:literal)*) => {
            match ni {
                $($n if $n <= NI => products::<V, $nc, $n>(m, ms, v, vs, k, t, ts),)*
                _ => unreachable!("{ni} input channels in a tile of {NI}"),
            }
        };
    }
    match nc {
        2 => by_ni!(2, 1 2 3 4 5 6 7 8 9 10 11 12),
        _ => by_ni!(1, 1 2 3 4 5 6 7 8 9 10 11 12),
    }
}

/// One register tile: `NC` vectors of output channels times `NI` input
/// channels, summed over the band's `k` tiles and added to the totals
/// (`t[i * ts + c * L]`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn products<V: Simd, const NC: usize, const NI: usize>(m: *const f32, ms: usize, v: *const f32, vs: usize, k: usize, t: *mut f32, ts: usize) {
    let mut acc = [[V::zero(); NC]; NI];
    for j in 0..k {
        let mut mv = [V::zero(); NC];
        for (c, x) in mv.iter_mut().enumerate() {
            *x = V::load(m.add(j * ms + c * V::L));
        }
        for (i, a) in acc.iter_mut().enumerate() {
            let b = V::splat(*v.add(j * vs + i));
            for (ac, mc) in a.iter_mut().zip(&mv) {
                *ac = V::fma(b, *mc, *ac);
            }
        }
    }
    for (i, a) in acc.iter().enumerate() {
        for (c, ac) in a.iter().enumerate() {
            let p = t.add(i * ts + c * V::L);
            V::add(V::load(p), *ac).store(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f64 weight and bias gradients of a 3x3 pad-1 convolution of `x` (`[cin][h][w]`) for output gradient `dz`.
    fn reference(cin: usize, cout: usize, h: usize, w: usize, x: &[f32], dz: &[f32]) -> (Vec<f64>, Vec<f64>) {
        let mut dw = vec![0f64; cout * cin * 9];
        let mut db = vec![0f64; cout];
        for co in 0..cout {
            for oy in 0..h {
                for ox in 0..w {
                    let g = dz[(co * h + oy) * w + ox] as f64;
                    db[co] += g;
                    for ci in 0..cin {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) = ((oy + ky) as isize - 1, (ox + kx) as isize - 1);
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    dw[((co * cin + ci) * 3 + ky) * 3 + kx] += g * x[(ci * h + iy as usize) * w + ix as usize] as f64;
                                }
                            }
                        }
                    }
                }
            }
        }
        (dw, db)
    }

    /// Odd and even sizes (partial last tiles), channel counts that fill
    /// vectors and ones that do not, one band and several, on every ISA:
    /// two images into the totals, within 1e-5 of the f64 sums' scale.
    #[test]
    fn matches_the_f64_reference_on_every_isa() {
        let cases = [(12, 16, 9, 17), (16, 12, 8, 8), (6, 12, 11, 20), (24, 24, 11, 20), (32, 32, 5, 10), (8, 40, 23, 41), (12, 16, 30, 300)];
        for isa in [Isa::Portable, Isa::detect()] {
            for (cin, cout, h, w) in cases {
                let val = |i: usize, m: usize| ((i * 7919 + m * 31) % 1013) as f32 / 1013.0 - 0.5;
                let x: Vec<f32> = (0..cin * h * w).map(|i| val(i, 1)).collect();
                let dz: Vec<f32> = (0..cout * h * w).map(|i| val(i, 3)).collect();
                let (rdw, rdb) = reference(cin, cout, h, w, &x, &dz);
                let shape = ConvShape { cin, cout, kh: 3, kw: 3, stride: 1, pad: 1 };
                let zl = Layout::blocked(cout, isa.lanes(), h, w, 1);
                let g = WinoWeightGrad::new(isa, &shape, h, w, &zl);
                let xl = g.input_layout().clone();
                let (mut xb, mut zb) = (vec![0f32; xl.len()], vec![0f32; zl.len()]);
                xl.from_nchw(&x, &mut xb);
                zl.from_nchw(&dz, &mut zb);
                let (mut dw, mut db, mut totals) = (vec![0f32; cout * cin * 9], vec![0f32; cout], vec![0f32; g.scratch_len()]);
                let before = images();
                unsafe {
                    g.add_image(&xb, &zb, &dz, &mut db, &mut totals);
                    g.add_image(&xb, &zb, &dz, &mut db, &mut totals);
                }
                assert!(images() - before >= 2);
                g.finish(&mut totals, &mut dw);
                assert!(totals.iter().all(|t| *t == 0.0), "finish leaves the totals zeroed");
                let scale = rdw.iter().fold(0f64, |m, v| m.max(v.abs()));
                for (i, (a, b)) in dw.iter().zip(&rdw).enumerate() {
                    assert!((*a as f64 - 2.0 * b).abs() < 1e-5 * 2.0 * scale, "{isa:?} {cin}->{cout} at {h}x{w}: dw[{i}] {a} vs {}", 2.0 * b);
                }
                for (a, b) in db.iter().zip(&rdb) {
                    assert!((*a as f64 - 2.0 * b).abs() < 1e-3 * (1.0 + b.abs()));
                }
            }
        }
    }
}
