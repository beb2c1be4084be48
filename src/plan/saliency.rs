//! VisualBackProp (Bojarski et al. 2017) on the inference plan's own
//! feature maps: the buffers a forward pass has just written are averaged
//! over channels per layer, and from the deepest layer down each average
//! is scaled up to the layer below by a deconvolution with an all-ones
//! kernel of the layer's size and stride and multiplied in pointwise. It
//! costs a pass over the feature maps, not a backward pass.
//!
//! Two choices the paper leaves open for these nets. Every layer stores
//! BatchNorm's output (the plan folds BN into the convolution's store), so
//! the activation is recovered per channel as `(y - shift) / scale`, and
//! the map averages its positive part (ReLU's output; ELU's where it
//! fires). And the cameras share every layer (their channels are stacked
//! at the input), so the last step, to the input's 94x168, deconvolves
//! with the first layer's kernel magnitudes on each camera's channels
//! instead of ones: one map per camera, both scaled by the larger's peak.

use crate::kernels::{ConvShape, Layout};
use crate::models::{HEIGHT, WIDTH};

/// One resolution step of the spatial part of a net, in the net's own
/// geometry (not a space-to-depth rewrite).
#[derive(Clone, Debug)]
pub struct Stage {
    /// The buffer it reads and the one it writes.
    pub x: usize,
    pub y: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    /// For a layer whose output is a feature map (a convolution, not a
    /// pool): the per-channel affine its store applied, to undo.
    pub affine: Option<Affine>,
    /// The first layer only: per camera, the mean over output channels of
    /// the kernel magnitudes summed over the camera's input channels, `[k][k]`.
    pub camera_kernels: Option<[Vec<f32>; 2]>,
}

#[derive(Clone, Debug)]
pub struct Affine {
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
}

impl Affine {
    pub fn identity(channels: usize) -> Self {
        Self { scale: vec![1.0; channels], shift: vec![0.0; channels] }
    }
}

/// A first layer's camera kernels from its weights `[cout][cin][k][k]`,
/// input channel `c` from camera `(c / 3) % 2` (both the 36-channel window
/// and F-RFCN's 6-channel frame stack left RGB, then right RGB).
pub fn camera_kernels(shape: &ConvShape, w: &[f32]) -> [Vec<f32>; 2] {
    let kk = shape.kh * shape.kw;
    std::array::from_fn(|cam| {
        let mut k = vec![0f32; kk];
        for o in 0..shape.cout {
            for c in (0..shape.cin).filter(|c| (c / 3) % 2 == cam) {
                for (t, v) in k.iter_mut().enumerate() {
                    *v += w[(o * shape.cin + c) * kk + t].abs();
                }
            }
        }
        k.iter_mut().for_each(|v| *v /= shape.cout as f32);
        k
    })
}

/// Saliency of the last pass, one `[94][168]` map per camera (left,
/// right) in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Saliency {
    pub cameras: [Vec<f32>; 2],
}

impl Saliency {
    pub const WIDTH: usize = WIDTH;
    pub const HEIGHT: usize = HEIGHT;
}

/// The channel mean of a feature buffer's positive activations, `[h][w]`,
/// scaled to a peak of 1 (an all-zero map stays zero).
fn averaged(l: &Layout, buf: &[f32], a: &Affine) -> Vec<f32> {
    let (h, w) = (l.h, l.w);
    let mut m = vec![0f32; h * w];
    for (b, block) in l.blocks.iter().enumerate() {
        let n = block.valid;
        let ch = block.first..block.first + n;
        let inv: Vec<f32> = a.scale[ch.clone()].iter().map(|&s| if s.abs() > 1e-12 { 1.0 / s } else { 0.0 }).collect();
        let shift = &a.shift[ch];
        for y in 0..h {
            // A row's pixels sit `lanes` apart, each block's lanes together.
            let row = &buf[l.at(b, y, 0)..l.at(b, y, w - 1) + l.lanes];
            let out = &mut m[y * w..(y + 1) * w];
            if n == 8 && l.lanes == 8 {
                // Whole blocks of 8 (most of them): fixed-size, so the lanes vectorise.
                let (inv, shift): (&[f32; 8], &[f32; 8]) = (inv[..].try_into().expect("8 lanes"), shift.try_into().expect("8 lanes"));
                for (o, px) in out.iter_mut().zip(row.chunks_exact(8)) {
                    let px: &[f32; 8] = px.try_into().expect("8 lanes");
                    let v: [f32; 8] = std::array::from_fn(|k| ((px[k] - shift[k]) * inv[k]).max(0.0));
                    // Pairwise, so the halves add as vectors.
                    let h: [f32; 4] = std::array::from_fn(|k| v[k] + v[k + 4]);
                    *o += (h[0] + h[2]) + (h[1] + h[3]);
                }
                continue;
            }
            for (o, px) in out.iter_mut().zip(row.chunks_exact(l.lanes)) {
                *o += (0..n).map(|k| ((px[k] - shift[k]) * inv[k]).max(0.0)).sum::<f32>();
            }
        }
    }
    normalised(m)
}

fn normalised(mut m: Vec<f32>) -> Vec<f32> {
    let peak = m.iter().copied().fold(0f32, f32::max);
    if peak > 0.0 {
        m.iter_mut().for_each(|v| *v /= peak);
    }
    m
}

/// The transposed convolution of a one-channel `[oh][ow]` map with the
/// `[k][k]` kernel `kernel` (ones where `None`), stride `s`, padding `p`,
/// cropped to `[ih][iw]`: each output cell spreads to the input cells
/// its window read.
#[allow(clippy::too_many_arguments)]
fn deconv(m: &[f32], (oh, ow): (usize, usize), (ih, iw): (usize, usize), k: usize, s: usize, p: usize, kernel: Option<&[f32]>) -> Vec<f32> {
    let mut out = vec![0f32; ih * iw];
    for oy in 0..oh {
        let src = &m[oy * ow..(oy + 1) * ow];
        for ky in 0..k {
            let Some(iy) = (oy * s + ky).checked_sub(p).filter(|&y| y < ih) else { continue };
            let dst = &mut out[iy * iw..(iy + 1) * iw];
            for kx in 0..k {
                let wgt = kernel.map_or(1.0, |kn| kn[ky * k + kx]);
                // Input column ox * s + kx - p, for the ox that land in the row.
                let first = p.saturating_sub(kx).div_ceil(s);
                let end = ((iw + p).saturating_sub(kx)).div_ceil(s).min(ow);
                for ox in first..end {
                    dst[ox * s + kx - p] += src[ox] * wgt;
                }
            }
        }
    }
    out
}

/// VisualBackProp over `stages` (in forward order, each reading the one
/// before's output) on the feature maps in `bufs`.
pub fn visual_backprop(stages: &[Stage], layouts: &[Layout], bufs: &[Vec<f32>]) -> Saliency {
    use rayon::prelude::*;
    let hw = |b: usize| if b == 0 { (HEIGHT, WIDTH) } else { (layouts[b].h, layouts[b].w) };
    // Every layer's average at once (the channel sums are most of the work).
    let one = |s: &Stage| s.affine.as_ref().map(|a| averaged(&layouts[s.y], &bufs[s.y], a));
    let avg: Vec<Option<Vec<f32>>> = if rayon::current_num_threads() > 1 { stages.par_iter().map(one).collect() } else { stages.iter().map(one).collect() };
    let Some(mut at) = (0..stages.len()).rev().find(|&i| avg[i].is_some()) else {
        return Saliency { cameras: [vec![0.0; HEIGHT * WIDTH], vec![0.0; HEIGHT * WIDTH]] };
    };
    let mut m = avg[at].clone().expect("a feature stage");
    loop {
        let s = &stages[at];
        if let Some(kernels) = &s.camera_kernels {
            let maps: Vec<Vec<f32>> = kernels.iter().map(|kn| deconv(&m, hw(s.y), hw(s.x), s.k, s.stride, s.pad, Some(kn))).collect();
            let peak = maps.iter().flatten().copied().fold(0f32, f32::max);
            let scaled = |v: &Vec<f32>| v.iter().map(|x| if peak > 0.0 { x / peak } else { 0.0 }).collect();
            return Saliency { cameras: [scaled(&maps[0]), scaled(&maps[1])] };
        }
        let up = deconv(&m, hw(s.y), hw(s.x), s.k, s.stride, s.pad, None);
        let Some(below) = stages.iter().position(|b| b.y == s.x) else {
            // A net whose first stage has no camera kernels (not built by the plan): one map for both.
            let m = normalised(up);
            return Saliency { cameras: [m.clone(), m] };
        };
        m = match &avg[below] {
            Some(a) => normalised(up.iter().zip(a).map(|(u, f)| u * f).collect()),
            None => normalised(up),
        };
        at = below;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deconv_spreads_each_cell_over_the_window_it_read() {
        // A 3x3 stride-2 unpadded layer from 5x5 to 2x2: output (1, 0) read rows 2..5, columns 0..3.
        let mut m = vec![0f32; 4];
        m[2] = 1.0;
        let up = deconv(&m, (2, 2), (5, 5), 3, 2, 0, None);
        for y in 0..5 {
            for x in 0..5 {
                let want = if (2..5).contains(&y) && x < 3 { 1.0 } else { 0.0 };
                assert_eq!(up[y * 5 + x], want, "({y}, {x})");
            }
        }
        // Padding 1 shifts the window up and left, cropped at the edge.
        let up = deconv(&[1.0], (1, 1), (2, 2), 3, 1, 1, None);
        assert_eq!(up, vec![1.0; 4]);
    }

    #[test]
    fn the_average_undoes_the_stored_affine_and_keeps_what_fired() {
        // Two channels in one block of 4 lanes, 1x2 pixels, halo 1.
        let l = Layout::blocked(2, 4, 1, 2, 1);
        let mut buf = vec![0f32; l.len()];
        let a = Affine { scale: vec![2.0, 0.5], shift: vec![1.0, -1.0] };
        // Activations (2, -1) at pixel 0 and (0, 4) at pixel 1, stored as scale * a + shift.
        for (x, acts) in [(0, [2.0f32, -1.0]), (1, [0.0, 4.0])] {
            for (c, v) in acts.iter().enumerate() {
                buf[l.at(0, 0, x) + c] = a.scale[c] * v + a.shift[c];
            }
        }
        // Pixel 0: 2 (the negative activation dropped); pixel 1: 4; peak-scaled.
        assert_eq!(averaged(&l, &buf, &a), vec![0.5, 1.0]);
    }

    #[test]
    fn camera_kernels_split_the_channels_by_camera() {
        // Two frames of a stereo pair: channels 0-2 and 6-8 left, 3-5 and 9-11 right.
        let shape = ConvShape { cin: 12, cout: 2, kh: 1, kw: 1, stride: 1, pad: 0 };
        let w: Vec<f32> = (0..24).map(|i| if (i % 12 / 3) % 2 == 0 { -1.0 } else { 0.5 }).collect();
        let [l, r] = camera_kernels(&shape, &w);
        assert_eq!((l[0], r[0]), (6.0, 3.0));
    }
}
