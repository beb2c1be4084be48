//! The nets' pooling: 3x3 windows, stride 2, no padding, ceil-mode output
//! size, max or average (over the window's cells inside the input, as
//! burn and PyTorch do), vectorised over a block's lanes.

#![allow(unsafe_op_in_unsafe_fn)]

use std::ops::Range;

use super::interleave::{merge_phases, split_phases};
use super::layout::Layout;
use super::simd::{Isa, Portable, Simd};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoolKind {
    Max,
    Avg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pool {
    pub kind: PoolKind,
    pub k: usize,
    pub stride: usize,
}

impl Pool {
    /// Ceil-mode output size (a last window that starts inside the input counts).
    pub fn out(&self, h: usize, w: usize) -> (usize, usize) {
        let o = |n: usize| (n.saturating_sub(self.k)).div_ceil(self.stride) + 1;
        (o(h), o(w))
    }

    /// The nets' pools, which the training passes run on split rows.
    fn is_3x3_s2(&self) -> bool {
        self.k == 3 && self.stride == 2
    }

    /// Work items: (block, output row) pairs.
    pub fn items(&self, x: &Layout) -> usize {
        x.blocks.len() * self.out(x.h, x.w).0
    }

    /// # Safety
    /// `x` and `y` must be live buffers of layouts `xl` and `yl` (same blocks,
    /// lanes = the ISA's width), `isa` supported by the CPU; threads must run
    /// disjoint `items`.
    pub unsafe fn run(&self, isa: Isa, x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, items: Range<usize>) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => run_avx512(self, x, xl, y, yl, items),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => run_avx2(self, x, xl, y, yl, items),
            _ => rows::<Portable>(self, x, xl, y, yl, items),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512(p: &Pool, x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, items: Range<usize>) {
    rows::<super::simd::Avx512>(p, x, xl, y, yl, items)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2(p: &Pool, x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, items: Range<usize>) {
    rows::<super::simd::Avx2>(p, x, xl, y, yl, items)
}

#[inline(always)]
unsafe fn rows<V: Simd>(p: &Pool, x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, items: Range<usize>) {
    debug_assert!(xl.lanes == V::L && yl.lanes == V::L);
    let (oh, ow) = p.out(xl.h, xl.w);
    for item in items {
        let (b, oy) = (item / oh, item % oh);
        let (y0, y1) = (oy * p.stride, (oy * p.stride + p.k).min(xl.h));
        for ox in 0..ow {
            let (x0, x1) = (ox * p.stride, (ox * p.stride + p.k).min(xl.w));
            let mut acc = match p.kind {
                PoolKind::Max => V::splat(f32::NEG_INFINITY),
                PoolKind::Avg => V::zero(),
            };
            for iy in y0..y1 {
                for ix in x0..x1 {
                    let v = V::load(x.add(xl.at(b, iy, ix)));
                    acc = match p.kind {
                        PoolKind::Max => V::max(acc, v),
                        PoolKind::Avg => V::add(acc, v),
                    };
                }
            }
            if p.kind == PoolKind::Avg {
                acc = V::mul(acc, V::splat(1.0 / ((y1 - y0) * (x1 - x0)) as f32));
            }
            acc.store(y.add(yl.at(b, oy, ox)));
        }
    }
}

/// `f32::max` as it compiles here (`maxss`, NaN fix-up aside): the
/// greater, else the running value; a select the compiler vectorises. A
/// running maximum starts at -inf and never becomes NaN, so both agree.
#[inline(always)]
fn max(m: f32, v: f32) -> f32 {
    if v > m { v } else { m }
}

/// No cell found yet.
const NONE: u32 = u32::MAX;

/// One input row split into its even and odd cells, so that the three
/// cells of each 3-wide, stride-2 window come as three contiguous slices
/// (window `ox`'s cells are `even[ox]`, `odd[ox]`, `even[ox + 1]`): the
/// loops over a row of outputs then vectorise.
#[derive(Default)]
struct RowSplit {
    even: Vec<f32>,
    odd: Vec<f32>,
}

impl RowSplit {
    /// The windows' first, second and third cells for `ow` outputs; a
    /// slice is shorter where the last windows stop at the row's end.
    #[inline(always)]
    fn split(&mut self, row: &[f32], ow: usize) -> [&[f32]; 3] {
        let w = row.len();
        // Every cell is overwritten: resized (zeroed) only when the width changes.
        self.even.resize(w.div_ceil(2), 0.0);
        self.odd.resize(w / 2, 0.0);
        split_phases(row, &mut self.even, &mut self.odd);
        let (n1, n2) = tails(ow, w);
        [&self.even[..ow], &self.odd[..n1], &self.even[1..1 + n2]]
    }

    /// The split row put back together into `row`.
    #[inline(always)]
    fn merge(&self, row: &mut [f32]) {
        merge_phases(&self.even, &self.odd, row);
    }
}

/// How many of `ow` windows in a row of `w` have a second and a third cell.
#[inline(always)]
fn tails(ow: usize, w: usize) -> (usize, usize) {
    (ow.min(w / 2), ow.min(w.saturating_sub(1) / 2))
}

/// Cells of window `ox` in a row of `w` (3 wide, stride 2, cut at the end).
#[inline(always)]
fn width(ox: usize, w: usize) -> usize {
    (2 * ox + 3).min(w) - 2 * ox
}

widened! {
/// One `[H][W]` plane of the 3x3, stride-2 pool into `yo` (`[OH][OW]`),
/// each window's cells taken in row-major order, as the general loop does
/// (so sums round as they did).
fn plane(kind: PoolKind, s: &mut RowSplit, xi: &[f32], yo: &mut [f32], h: usize, w: usize, ow: usize) {
    for (oy, o) in yo.chunks_mut(ow).enumerate() {
        let rows = oy * 2..(oy * 2 + 3).min(h);
        o.fill(if kind == PoolKind::Max { f32::NEG_INFINITY } else { 0.0 });
        for iy in rows.clone() {
            for c in s.split(&xi[iy * w..(iy + 1) * w], ow) {
                match kind {
                    PoolKind::Max => o.iter_mut().zip(c).for_each(|(o, v)| *o = max(*o, *v)),
                    PoolKind::Avg => o.iter_mut().zip(c).for_each(|(o, v)| *o += v),
                }
            }
        }
        if kind == PoolKind::Avg {
            for (ox, o) in o.iter_mut().enumerate() {
                *o /= (rows.len() * width(ox, w)) as f32;
            }
        }
    }
}
}

widened! {
/// The gradient of [`plane`]'s max pool, added into the zeroed plane `d`.
fn max_backward(s: &mut RowSplit, sel: &mut [u32], xi: &[f32], yo: &[f32], g: &[f32], d: &mut [f32], h: usize, w: usize) {
    let ow = sel.len();
    for (oy, (m, g)) in yo.chunks(ow).zip(g.chunks(ow)).enumerate() {
        // Each output's first cell equal to it in the window's row-major
        // order, found for the whole row at once: a cell's index in the
        // plane grows in that order, so the first is the least index among
        // the equal cells ...
        sel.fill(NONE);
        for iy in oy * 2..(oy * 2 + 3).min(h) {
            let cells = s.split(&xi[iy * w..(iy + 1) * w], ow);
            for (dxi, c) in cells.into_iter().enumerate() {
                let first = (iy * w + dxi) as u32;
                for (ox, ((sl, v), m)) in sel.iter_mut().zip(c).zip(m).enumerate() {
                    let at = if *v == *m { first + 2 * ox as u32 } else { NONE };
                    *sl = (*sl).min(at);
                }
            }
        }
        // ... then the gradients added in the outputs' order, as the general loop does.
        for (sl, gv) in sel.iter().zip(g) {
            if *sl != NONE {
                d[*sl as usize] += gv;
            }
        }
    }
}
}

widened! {
/// The gradient of [`plane`]'s average pool, added into the zeroed plane
/// `d`: each output's share added to its cells in the outputs' order, as
/// the general loop does. An even cell `2j` of a row takes window `j - 1`'s
/// share (as its third cell) before window `j`'s (as its first), so the
/// third cells go first.
fn avg_backward(s: &mut RowSplit, share: &mut [f32], g: &[f32], d: &mut [f32], h: usize, w: usize) {
    let ow = share.len();
    for (oy, g) in g.chunks(ow).enumerate() {
        let rows = oy * 2..(oy * 2 + 3).min(h);
        for (ox, (sh, gv)) in share.iter_mut().zip(g).enumerate() {
            *sh = gv / (rows.len() * width(ox, w)) as f32;
        }
        for iy in rows {
            let row = &mut d[iy * w..(iy + 1) * w];
            let (n1, n2) = tails(ow, w);
            s.split(row, ow);
            s.even[1..1 + n2].iter_mut().zip(&*share).for_each(|(c, v)| *c += v);
            s.even[..ow].iter_mut().zip(&*share).for_each(|(c, v)| *c += v);
            s.odd[..n1].iter_mut().zip(&*share).for_each(|(c, v)| *c += v);
            s.merge(row);
        }
    }
}
}

/// Training: the same pool over plain `[planes][H][W]` (burn's NCHW), one
/// plane at a time. Returns the `[planes][OH][OW]` output.
pub fn pool_planes(p: &Pool, x: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let (oh, ow) = p.out(h, w);
    let mut y = vec![0f32; planes * oh * ow];
    if p.is_3x3_s2() {
        y.par_chunks_mut(oh * ow).zip(x.par_chunks(h * w)).for_each_init(RowSplit::default, |s, (yo, xi)| plane(p.kind, s, xi, yo, h, w, ow));
        return y;
    }
    general_planes(p, x, &mut y, h, w);
    y
}

/// [`pool_planes`] for any window, stride and kind.
fn general_planes(p: &Pool, x: &[f32], y: &mut [f32], h: usize, w: usize) {
    use rayon::prelude::*;
    let (oh, ow) = p.out(h, w);
    y.par_chunks_mut(oh * ow).zip(x.par_chunks(h * w)).for_each(|(yo, xi)| {
        for oy in 0..oh {
            let (y0, y1) = (oy * p.stride, (oy * p.stride + p.k).min(h));
            let o = &mut yo[oy * ow..(oy + 1) * ow];
            // Window rows one at a time, the cells in the order of a
            // row-major walk of each window (so sums round as they did).
            o.fill(match p.kind {
                PoolKind::Max => f32::NEG_INFINITY,
                PoolKind::Avg => 0.0,
            });
            for iy in y0..y1 {
                let row = &xi[iy * w..(iy + 1) * w];
                for (ox, o) in o.iter_mut().enumerate() {
                    let (x0, x1) = (ox * p.stride, (ox * p.stride + p.k).min(w));
                    match p.kind {
                        PoolKind::Max => *o = row[x0..x1].iter().fold(*o, |m, v| m.max(*v)),
                        PoolKind::Avg => *o = row[x0..x1].iter().fold(*o, |m, v| m + v),
                    }
                }
            }
            if p.kind == PoolKind::Avg {
                for (ox, o) in o.iter_mut().enumerate() {
                    let (x0, x1) = (ox * p.stride, (ox * p.stride + p.k).min(w));
                    *o /= ((y1 - y0) * (x1 - x0)) as f32;
                }
            }
        }
    });
}

/// The gradient of [`pool_planes`]: average pooling spreads each output's
/// gradient over its window; max pooling sends it to the window's first
/// cell equal to the output (recomputed from `x` and `y`, so no indices
/// are kept between the passes; ties only occur among ReLU zeros, whose
/// gradient the ReLU stops anyway).
pub fn pool_planes_backward(p: &Pool, x: &[f32], y: &[f32], dy: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let (oh, ow) = p.out(h, w);
    let mut dx = vec![0f32; planes * h * w];
    if p.is_3x3_s2() {
        dx.par_chunks_mut(h * w).enumerate().for_each_init(
            || (RowSplit::default(), vec![0u32; ow], vec![0f32; ow]),
            |(s, sel, share), (pl, d)| {
                let (xi, yo, g) = (&x[pl * h * w..(pl + 1) * h * w], &y[pl * oh * ow..(pl + 1) * oh * ow], &dy[pl * oh * ow..(pl + 1) * oh * ow]);
                match p.kind {
                    PoolKind::Max => max_backward(s, sel, xi, yo, g, d, h, w),
                    PoolKind::Avg => avg_backward(s, share, g, d, h, w),
                }
            },
        );
        return dx;
    }
    general_planes_backward(p, x, y, dy, &mut dx, h, w);
    dx
}

/// [`pool_planes_backward`] for any window, stride and kind, into a zeroed `dx`.
fn general_planes_backward(p: &Pool, x: &[f32], y: &[f32], dy: &[f32], dx: &mut [f32], h: usize, w: usize) {
    use rayon::prelude::*;
    let (oh, ow) = p.out(h, w);
    dx.par_chunks_mut(h * w).enumerate().for_each(|(pl, d)| {
        let (xi, yo, g) = (&x[pl * h * w..(pl + 1) * h * w], &y[pl * oh * ow..(pl + 1) * oh * ow], &dy[pl * oh * ow..(pl + 1) * oh * ow]);
        for oy in 0..oh {
            let (y0, y1) = (oy * p.stride, (oy * p.stride + p.k).min(h));
            for ox in 0..ow {
                let (x0, x1) = (ox * p.stride, (ox * p.stride + p.k).min(w));
                let gv = g[oy * ow + ox];
                match p.kind {
                    PoolKind::Avg => {
                        let share = gv / ((y1 - y0) * (x1 - x0)) as f32;
                        for iy in y0..y1 {
                            for v in &mut d[iy * w + x0..iy * w + x1] {
                                *v += share;
                            }
                        }
                    }
                    PoolKind::Max => {
                        let m = yo[oy * ow + ox];
                        'window: for iy in y0..y1 {
                            for ix in x0..x1 {
                                if xi[iy * w + ix] == m {
                                    d[iy * w + ix] += gv;
                                    break 'window;
                                }
                            }
                        }
                    }
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_row_pools_equal_the_general_loops_bit_for_bit() {
        for kind in [PoolKind::Max, PoolKind::Avg] {
            split_row_pool_equals_the_general_loops(Pool { kind, k: 3, stride: 2 });
        }
    }

    fn split_row_pool_equals_the_general_loops(p: Pool) {
        // Odd and even sizes (windows cut at the edges).
        for (planes, h, w) in [(3, 46, 83), (2, 11, 20), (2, 5, 10), (1, 7, 1), (1, 2, 2), (2, 9, 4)] {
            // Max: few distinct values, so windows tie; average: values whose sums round.
            let x: Vec<f32> = match p.kind {
                PoolKind::Max => (0..planes * h * w).map(|i| ((i * 7919) % 13) as f32 - 6.0).collect(),
                PoolKind::Avg => (0..planes * h * w).map(|i| ((i * 7919) % 997) as f32 / 97.0 - 5.1).collect(),
            };
            let (oh, ow) = p.out(h, w);
            let y = pool_planes(&p, &x, planes, h, w);
            let mut want = vec![0f32; planes * oh * ow];
            general_planes(&p, &x, &mut want, h, w);
            assert_eq!(y, want, "{:?} forward, {planes} x {h} x {w}", p.kind);
            let dy: Vec<f32> = (0..y.len()).map(|i| 0.1 + (i % 17) as f32 * 0.37).collect();
            let dx = pool_planes_backward(&p, &x, &y, &dy, planes, h, w);
            let mut want = vec![0f32; planes * h * w];
            general_planes_backward(&p, &x, &y, &dy, &mut want, h, w);
            assert_eq!(dx, want, "{:?} backward, {planes} x {h} x {w}", p.kind);
        }
    }

    #[test]
    fn ceil_mode_pools_match_the_reference() {
        let (c, h, w) = (11, 23, 41);
        let x: Vec<f32> = (0..c * h * w).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
        for isa in [Isa::Portable, Isa::detect()] {
            for kind in [PoolKind::Max, PoolKind::Avg] {
                let p = Pool { kind, k: 3, stride: 2 };
                let (oh, ow) = p.out(h, w);
                assert_eq!((oh, ow), (11, 20), "ceil mode: 23 -> 11, 41 -> 20");
                let xl = Layout::blocked(c, isa.lanes(), h, w, 1);
                let yl = Layout::blocked(c, isa.lanes(), oh, ow, 1);
                let mut xb = vec![0f32; xl.len()];
                xl.from_nchw(&x, &mut xb);
                let mut yb = vec![0f32; yl.len()];
                unsafe { p.run(isa, xb.as_ptr(), &xl, yb.as_mut_ptr(), &yl, 0..p.items(&xl)) };
                let got = yl.to_nchw(&yb);
                for ch in 0..c {
                    for oy in 0..oh {
                        for ox in 0..ow {
                            let cells: Vec<f32> = (oy * 2..(oy * 2 + 3).min(h))
                                .flat_map(|iy| (ox * 2..(ox * 2 + 3).min(w)).map(move |ix| (iy, ix)))
                                .map(|(iy, ix)| x[(ch * h + iy) * w + ix])
                                .collect();
                            let want = match kind {
                                PoolKind::Max => cells.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                                PoolKind::Avg => cells.iter().sum::<f32>() / cells.len() as f32,
                            };
                            let g = got[(ch * oh + oy) * ow + ox];
                            assert!((g - want).abs() < 1e-6, "{isa:?} {kind:?} ({ch},{oy},{ox}): {g} vs {want}");
                        }
                    }
                }
            }
        }
    }
}
