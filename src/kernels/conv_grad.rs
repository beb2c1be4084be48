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

use super::conv::{Act, ConvIo, ConvShape, PackedConv};
use super::layout::Layout;
use super::simd::{Isa, Portable, Simd};

/// One phase of the input gradient.
#[derive(Clone, Debug)]
struct Phase {
    conv: PackedConv,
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
    /// [`InputGrad::halo_needed`].
    pub fn new(shape: &ConvShape, weight: &[f32], dz: &Layout, lanes: usize, h: usize, w: usize) -> Self {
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
                let nb = if cin.div_ceil(lanes) % 2 == 0 { 2 } else { 1 };
                let tile = super::conv::tile_shapes_for_lanes(lanes).iter().copied().find(|t| t.0 == nb).expect("tile");
                let conv = PackedConv::new(sh, &wt, None, Act::None, None, dz, lanes, tile);
                phases.push(Phase {
                    conv,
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
            let io = ConvIo {
                x: dz.as_ptr().add(off),
                x_oy: dzl.row(),
                x_ox: dzl.lanes,
                x_ky: dzl.row(),
                x_kx: dzl.lanes,
                x_block: dzl.block_stride(),
                y: dx.as_mut_ptr().add(dxl.at(0, p.iy0, p.ix0)),
                y_oy: stride * dxl.row(),
                y_ox: stride * dxl.lanes,
                y_block: dxl.block_stride(),
                oh: p.n_y,
                ow: p.n_x,
            };
            p.conv.run(isa, &io, 0..p.conv.items(p.n_y));
        }
    }
}

/// Adds one image's weight and bias gradients to `dw` (`[cout][cin][kh][kw]`)
/// and `db` (`[cout]`): `x` is the convolution's input (layout `xl`, halo
/// at least the padding), `dz` the gradient at its pre-activation output
/// (layout `dzl`, blocks of the ISA's lanes).
///
/// # Safety
/// Live buffers of the given layouts; `isa` supported by the CPU.
pub unsafe fn weight_grad(isa: Isa, shape: &ConvShape, x: &[f32], xl: &Layout, dz: &[f32], dzl: &Layout, dw: &mut [f32], db: &mut [f32]) {
    assert!(xl.halo >= shape.pad && x.len() >= xl.len() && dz.len() >= dzl.len());
    assert_eq!(dw.len(), shape.cout * shape.cin * shape.kh * shape.kw);
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => wgrad_avx512(shape, x, xl, dz, dzl, dw, db),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => wgrad_avx2(shape, x, xl, dz, dzl, dw, db),
        _ => wgrad::<Portable>(shape, x, xl, dz, dzl, dw, db),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn wgrad_avx512(shape: &ConvShape, x: &[f32], xl: &Layout, dz: &[f32], dzl: &Layout, dw: &mut [f32], db: &mut [f32]) {
    wgrad::<super::simd::Avx512>(shape, x, xl, dz, dzl, dw, db)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn wgrad_avx2(shape: &ConvShape, x: &[f32], xl: &Layout, dz: &[f32], dzl: &Layout, dw: &mut [f32], db: &mut [f32]) {
    wgrad::<super::simd::Avx2>(shape, x, xl, dz, dzl, dw, db)
}

/// Input lanes per register tile.
const Q: usize = 12;

#[inline(always)]
unsafe fn wgrad<V: Simd>(shape: &ConvShape, x: &[f32], xl: &Layout, dz: &[f32], dzl: &Layout, dw: &mut [f32], db: &mut [f32]) {
    debug_assert_eq!(dzl.lanes, V::L);
    let ConvShape { cin, kh, kw, stride, pad, .. } = *shape;
    let (oh, ow) = shape.out(xl.h, xl.w);
    let o = xl.halo - pad;
    let xp = x.as_ptr();
    let dzp = dz.as_ptr();
    for (cb, cblk) in dzl.blocks.iter().enumerate() {
        if cblk.valid == 0 {
            continue;
        }
        // Bias: the sum of the block's gradient vectors.
        let mut bsum = V::zero();
        for oy in 0..oh {
            let row = dzp.add(dzl.at(cb, oy, 0));
            for ox in 0..ow {
                bsum = V::add(bsum, V::load(row.add(ox * V::L)));
            }
        }
        let mut lanes = vec![0f32; V::L];
        bsum.store(lanes.as_mut_ptr());
        for l in 0..cblk.valid {
            db[cblk.first + l] += lanes[l];
        }
        for (xb, xblk) in xl.blocks.iter().enumerate() {
            for ky in 0..kh {
                for kx in 0..kw {
                    let mut l0 = 0;
                    while l0 < xblk.valid {
                        // Row sums first, then the image's total: two short
                        // chains of additions instead of one of OH * OW.
                        let mut total = [V::zero(); Q];
                        for oy in 0..oh {
                            let zrow = dzp.add(dzl.at(cb, oy, 0));
                            let xrow = xp.add(xb * xl.block_stride() + (oy * stride + ky + o) * xl.row() + (kx + o) * xl.lanes + l0);
                            let mut acc = [V::zero(); Q];
                            for ox in 0..ow {
                                let g = V::load(zrow.add(ox * V::L));
                                let xv = xrow.add(ox * stride * xl.lanes);
                                for (q, a) in acc.iter_mut().enumerate() {
                                    *a = V::fma(V::splat(*xv.add(q)), g, *a);
                                }
                            }
                            for (t, a) in total.iter_mut().zip(&acc) {
                                *t = V::add(*t, *a);
                            }
                        }
                        for (q, a) in total.iter().enumerate().take(xblk.valid - l0) {
                            a.store(lanes.as_mut_ptr());
                            let ci = xblk.first + l0 + q;
                            for l in 0..cblk.valid {
                                let co = cblk.first + l;
                                dw[((co * cin + ci) * kh + ky) * kw + kx] += lanes[l];
                            }
                        }
                        l0 += Q;
                    }
                }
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
        let ig = InputGrad::new(&s, &wt, &gl, lanes, h, w);
        let dxl = Layout::blocked(s.cin, lanes, h, w, 1);
        let mut dxb = vec![0f32; dxl.len()];
        unsafe { ig.run(isa, &gb, &gl, &mut dxb, &dxl) };
        let dx = dxl.to_nchw(&dxb);
        for (i, (a, b)) in dx.iter().zip(&rdx).enumerate() {
            assert!((*a as f64 - b).abs() < 1e-4 * (1.0 + b.abs()), "{isa:?} {s:?} dx[{i}] {a} vs {b}");
        }
        // Weight and bias gradients.
        let xl = if nhwc { Layout::blocked(s.cin, s.cin, h, w, s.pad.max(1)) } else { Layout::blocked(s.cin, lanes, h, w, s.pad.max(1)) };
        let mut xb = vec![0f32; xl.len()];
        xl.from_nchw(&x, &mut xb);
        let zl = Layout::blocked(s.cout, lanes, oh, ow, 0);
        let mut zb = vec![0f32; zl.len()];
        zl.from_nchw(&g, &mut zb);
        let mut dw = vec![0f32; wt.len()];
        let mut db = vec![0f32; s.cout];
        unsafe { weight_grad(isa, &s, &xb, &xl, &zb, &zl, &mut dw, &mut db) };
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
        ];
        for isa in [Isa::Portable, Isa::detect()] {
            for (s, h, w, nhwc) in cases {
                check(isa, s, h, w, nhwc);
            }
        }
    }
}
