//! How the kernels store an activation: channel blocks of `lanes` lanes,
//! each block `[H + 2 halo][W + 2 halo][lanes]`, blocks one after another,
//! then `SLACK` spare floats. A vector of one block's lanes at one pixel is
//! contiguous, so convolutions and pools vectorise over channels, and the
//! zero halo is the padding a 3x3 convolution reads. The net's input is one
//! block with all its channels (NHWC), which keeps the first convolution's
//! reads on few pages.
//!
//! A block may hold fewer valid lanes than it has (channel counts that are
//! not a multiple of the vector width); the others are zero and kernels do
//! not read them. Concatenated tensors (Fire's expand branches) are blocks
//! of two convolutions side by side.

/// Spare floats after the last block: a convolution computes whole pixel
/// tiles and reads up to a tile past the end of a row.
const SLACK: usize = 8192;

/// Pixel strides a tile's reads may run past a row's last pixel: the
/// widest tile (28 pixels) at stride 2, with a 5-wide kernel's taps. A
/// layout with wide pixels (a fully connected layer's input as one pixel
/// of 768 lanes) needs more than [`SLACK`]: Nvidia*'s, read by a 12-pixel
/// tile, ran 256 floats past its buffer (`PackedConv::check_extent`).
const OVERRUN_PIXELS: usize = 2 * 28 + 5;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    /// Logical channel of lane 0.
    pub first: usize,
    /// Lanes in use, from lane 0.
    pub valid: usize,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    pub lanes: usize,
    pub blocks: Vec<Block>,
    pub h: usize,
    pub w: usize,
    pub halo: usize,
}

impl Layout {
    /// `channels` in blocks of `lanes`, the last one partly used.
    pub fn blocked(channels: usize, lanes: usize, h: usize, w: usize, halo: usize) -> Self {
        let blocks = (0..channels.div_ceil(lanes))
            .map(|b| Block { first: b * lanes, valid: (channels - b * lanes).min(lanes) })
            .collect();
        Self { lanes, blocks, h, w, halo }
    }

    /// Two tensors side by side on channels, each in its own blocks.
    pub fn concat(a: &Layout, b: &Layout) -> Self {
        assert!(a.lanes == b.lanes && a.h == b.h && a.w == b.w && a.halo == b.halo, "concat of unlike layouts");
        let shift = a.channels();
        let mut blocks = a.blocks.clone();
        blocks.extend(b.blocks.iter().map(|k| Block { first: k.first + shift, valid: k.valid }));
        Self { blocks, ..a.clone() }
    }

    pub fn channels(&self) -> usize {
        self.blocks.iter().map(|b| b.valid).sum()
    }

    pub fn row(&self) -> usize {
        (self.w + 2 * self.halo) * self.lanes
    }

    pub fn block_stride(&self) -> usize {
        (self.h + 2 * self.halo) * self.row()
    }

    /// Floats a buffer for this layout needs.
    pub fn len(&self) -> usize {
        self.blocks.len() * self.block_stride() + SLACK.max(OVERRUN_PIXELS * self.lanes)
    }

    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Index of lane 0 of block `b` at interior pixel `(y, x)`.
    pub fn at(&self, b: usize, y: usize, x: usize) -> usize {
        b * self.block_stride() + (y + self.halo) * self.row() + (x + self.halo) * self.lanes
    }

    /// Block and lane of logical channel `c` (the tests check the blocking with it).
    #[cfg(test)]
    fn locate(&self, c: usize) -> (usize, usize) {
        let b = self.blocks.iter().position(|k| (k.first..k.first + k.valid).contains(&c)).expect("channel in layout");
        (b, c - self.blocks[b].first)
    }

    /// Reads logical `[C][H][W]` out of a buffer in this layout.
    pub fn to_nchw(&self, buf: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; self.channels() * self.h * self.w];
        self.to_nchw_into(buf, &mut out);
        out
    }

    /// As [`Layout::to_nchw`], into `out` (`C * H * W` floats).
    pub fn to_nchw_into(&self, buf: &[f32], out: &mut [f32]) {
        // SAFETY: `f32` and `MaybeUninit<f32>` share a layout, and
        // `to_nchw_uninit` only writes through the slice.
        let out = unsafe { &mut *(out as *mut [f32] as *mut [std::mem::MaybeUninit<f32>]) };
        self.to_nchw_uninit(buf, out);
    }

    /// As [`Layout::to_nchw_into`], into memory not yet written: it writes
    /// every one of `out`'s `C * H * W` floats, so an output vector's spare
    /// capacity can be handed here without being zeroed first.
    pub fn to_nchw_uninit(&self, buf: &[f32], out: &mut [std::mem::MaybeUninit<f32>]) {
        self.to_nchw_rows(buf, out, |_, _, _| {});
    }

    /// [`Layout::to_nchw_uninit`] that hands each channel's row to `f`
    /// (channel, row, its values) right after writing it, while it is in
    /// L1: a BatchNorm's backward sums ride on the conversion
    /// (`super::norm::Split::row`).
    pub fn to_nchw_rows(&self, buf: &[f32], out: &mut [std::mem::MaybeUninit<f32>], mut f: impl FnMut(usize, usize, &mut [f32])) {
        let (h, w) = (self.h, self.w);
        assert_eq!(out.len(), self.channels() * h * w, "output size");
        assert_eq!(self.nchw_len(), out.len(), "channels are not 0..C");
        assert!(buf.len() >= self.len(), "buffer smaller than its layout");
        let out = out.as_mut_ptr() as *mut f32;
        for (b, blk) in self.blocks.iter().enumerate() {
            for y in 0..h {
                // SAFETY: the row's reads end at `at(b, y, w-1) + valid <= len()`
                // (checked above); channel `first + l`'s row `y` lies in `out`
                // (C * H * W floats, channels 0..C), and each row handed to `f`
                // was just written whole; `Isa::detected()` is this CPU's.
                unsafe {
                    let planes = |l: usize| out.add(((blk.first + l) * h + y) * w);
                    super::interleave::deinterleave(super::simd::Isa::detected(), buf.as_ptr().add(self.at(b, y, 0)), self.lanes, blk.valid, w, planes);
                    for l in 0..blk.valid {
                        f(blk.first + l, y, std::slice::from_raw_parts_mut(planes(l), w));
                    }
                }
            }
        }
    }

    /// Writes logical `[C][H][W]` into a buffer in this layout (halo and
    /// unused lanes untouched). Each block's row is its channels' rows
    /// interleaved, by 8x8 register transposes where the CPU has them: the
    /// element-wise gather was a tenth of an FCN training step on AVX2.
    pub fn from_nchw(&self, src: &[f32], buf: &mut [f32]) {
        self.from_nchw_with(src, buf, None);
    }

    /// [`Layout::from_nchw`] of `src * s[c] + t[c]` per channel `c` (a
    /// BatchNorm applied as its next layer loads it, `super::norm::Split`),
    /// in the transposes' registers: the normalised tensor is never written.
    pub fn from_nchw_affine(&self, src: &[f32], buf: &mut [f32], s: &[f32], t: &[f32]) {
        self.from_nchw_with(src, buf, Some((s, t)));
    }

    fn from_nchw_with(&self, src: &[f32], buf: &mut [f32], affine: Option<(&[f32], &[f32])>) {
        let isa = super::simd::Isa::detected();
        assert!(src.len() >= self.nchw_len(), "source smaller than [C][H][W]");
        assert!(buf.len() >= self.len(), "buffer smaller than its layout");
        let (h, w, hw) = (self.h, self.w, self.h * self.w);
        for (b, blk) in self.blocks.iter().enumerate() {
            let chans = blk.first..blk.first + blk.valid;
            let planes: Vec<&[f32]> = chans.clone().map(|c| &src[c * hw..(c + 1) * hw]).collect();
            for y in 0..h {
                let dst = buf.as_mut_ptr().wrapping_add(self.at(b, y, 0));
                // SAFETY: the row's `w` pixels of `lanes` floats lie in the
                // buffer (`at(b, y, w - 1) + lanes <= len()`, checked above),
                // and `valid <= lanes`; `isa` was detected on this CPU.
                unsafe {
                    match affine {
                        None => super::interleave::interleave(isa, &planes, y * w, w, dst, self.lanes),
                        Some((s, t)) => super::interleave::interleave_affine(isa, &planes, y * w, w, dst, self.lanes, &s[chans.clone()], &t[chans.clone()]),
                    }
                }
            }
        }
    }

    /// Floats of the logical `[C][H][W]` tensor.
    fn nchw_len(&self) -> usize {
        self.blocks.iter().map(|b| b.first + b.valid).max().unwrap_or(0) * self.h * self.w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nchw_round_trips_through_blocks_and_concat() {
        let a = Layout::blocked(12, 8, 3, 5, 1);
        let b = Layout::blocked(5, 8, 3, 5, 1);
        let c = Layout::concat(&a, &b);
        assert_eq!(c.channels(), 17);
        assert_eq!(c.blocks, vec![Block { first: 0, valid: 8 }, Block { first: 8, valid: 4 }, Block { first: 12, valid: 5 }]);
        assert_eq!(c.locate(13), (2, 1));
        let src: Vec<f32> = (0..17 * 15).map(|v| v as f32).collect();
        let mut buf = vec![0f32; c.len()];
        c.from_nchw(&src, &mut buf);
        assert_eq!(c.to_nchw(&buf), src);
        // The halo stays zero.
        assert_eq!(buf[c.at(0, 0, 0) - c.lanes], 0.0);
        // Into memory full of NaNs, as reused heap memory may be: every float written.
        let mut raw = vec![std::mem::MaybeUninit::new(f32::NAN); src.len()];
        c.to_nchw_uninit(&buf, &mut raw);
        assert!(raw.iter().zip(&src).all(|(a, b)| unsafe { a.assume_init() }.to_bits() == b.to_bits()));
    }

    #[test]
    fn to_nchw_rows_writes_what_to_nchw_does_and_hands_over_every_row_once() {
        let l = Layout::concat(&Layout::blocked(12, 8, 3, 5, 1), &Layout::blocked(5, 8, 3, 5, 1));
        let src: Vec<f32> = (0..17 * 15).map(|v| v as f32).collect();
        let mut buf = vec![0f32; l.len()];
        l.from_nchw(&src, &mut buf);
        let mut raw = vec![std::mem::MaybeUninit::new(f32::NAN); src.len()];
        let mut seen = vec![0; 17 * 3];
        l.to_nchw_rows(&buf, &mut raw, |c, y, row| {
            assert_eq!(row, &src[(c * 3 + y) * 5..(c * 3 + y + 1) * 5]);
            seen[c * 3 + y] += 1;
            row[0] = -1.0;
        });
        assert!(seen.iter().all(|&k| k == 1), "{seen:?}");
        let got: Vec<f32> = raw.iter().map(|v| unsafe { v.assume_init() }).collect();
        assert!(got.iter().zip(&src).enumerate().all(|(i, (g, s))| if i % 5 == 0 { *g == -1.0 } else { g == s }), "the rows as f left them");
    }

    #[test]
    fn from_nchw_affine_is_from_nchw_of_the_affine_values() {
        for (channels, lanes, h, w) in [(12, 12, 3, 19), (20, 8, 2, 17), (3, 16, 4, 9)] {
            let l = Layout::blocked(channels, lanes, h, w, 1);
            let src: Vec<f32> = (0..channels * h * w).map(|v| (v % 37) as f32 * 0.25 - 3.0).collect();
            let s: Vec<f32> = (0..channels).map(|c| 0.5 + c as f32 * 0.125).collect();
            let t: Vec<f32> = (0..channels).map(|c| c as f32 * -0.75).collect();
            let moved: Vec<f32> = src.iter().enumerate().map(|(i, v)| v * s[i / (h * w)] + t[i / (h * w)]).collect();
            let (mut want, mut got) = (vec![-1f32; l.len()], vec![-1f32; l.len()]);
            l.from_nchw(&moved, &mut want);
            l.from_nchw_affine(&src, &mut got, &s, &t);
            assert!(want.iter().zip(&got).all(|(a, b)| a.to_bits() == b.to_bits()), "{channels} channels in blocks of {lanes}, {h}x{w}");
        }
    }

    #[test]
    fn from_nchw_writes_every_valid_lane_and_nothing_else() {
        // Rows of 8 and more pixels and blocks of 8 channels take the
        // transposes; 16-lane blocks hold two of them, partial blocks the rest.
        for (channels, lanes, h, w) in [(20, 8, 3, 19), (20, 16, 2, 17), (36, 8, 2, 24), (3, 16, 4, 9)] {
            let l = Layout::blocked(channels, lanes, h, w, 1);
            let src: Vec<f32> = (0..channels * h * w).map(|v| v as f32).collect();
            let mut buf = vec![-1f32; l.len()];
            l.from_nchw(&src, &mut buf);
            let mut want = vec![-1f32; l.len()];
            for c in 0..channels {
                let (b, lane) = l.locate(c);
                for y in 0..h {
                    for x in 0..w {
                        want[l.at(b, y, x) + lane] = src[(c * h + y) * w + x];
                    }
                }
            }
            assert_eq!(buf, want, "{channels} channels in blocks of {lanes}, {h}x{w}");
        }
    }
}
