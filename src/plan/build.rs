//! Lowers a net's layer groups ([`crate::models::lower`]) to plan steps:
//! weights read once from the burn modules and packed for the kernels,
//! BatchNorm folded into the per-channel affine of the convolution that
//! precedes it, one buffer per activation.

use anyhow::{Result, bail};
use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::tensor::Tensor;

use super::Step;
use super::saliency::{Affine, Stage, camera_kernels};
use crate::kernels::{Act, ConvShape, Isa, Layout, PackedConv, Pool, PoolKind};
use crate::models::Act as ModelAct;
use crate::models::blocks::{ConvAct, LinearAct, Pool as ModelPool};
use crate::models::fire::Fire;
use crate::models::lower::Lower;

/// The halo every activation buffer carries: the largest padding of any conv.
pub const HALO: usize = 1;

pub fn values<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("reading a weight: {e:?}"))
}

/// BatchNorm in inference form as `y = x * scale + shift`.
pub fn affine(bn: &BatchNorm) -> Result<(Vec<f32>, Vec<f32>)> {
    let (g, b) = (values(bn.gamma.val())?, values(bn.beta.val())?);
    let (m, v) = (values(bn.running_mean.value())?, values(bn.running_var.value())?);
    let scale: Vec<f32> = g.iter().zip(&v).map(|(g, v)| g / (v + bn.epsilon as f32).sqrt()).collect();
    let shift = b.iter().zip(&m).zip(&scale).map(|((b, m), s)| b - m * s).collect();
    Ok((scale, shift))
}

fn act(a: ModelAct) -> Act {
    match a {
        ModelAct::Relu => Act::Relu,
        ModelAct::Elu => Act::Elu,
        ModelAct::Sigmoid => Act::Sigmoid,
    }
}

/// The first tile shape an ISA offers for `nb` blocks; the plan times the others later.
fn default_tile(isa: Isa, out_blocks: usize) -> (usize, usize) {
    let nb = if out_blocks.is_multiple_of(2) { 2 } else { 1 };
    *crate::kernels::conv::tile_shapes(isa).iter().find(|t| t.0 == nb).expect("a tile for 1 and 2 blocks")
}

pub struct Builder {
    pub isa: Isa,
    pub layouts: Vec<Layout>,
    pub steps: Vec<Step>,
    /// Whether a 5x5 stride-2 first layer may read its input space-to-depth.
    pub space_to_depth: bool,
    /// The first layer's own shape where it does ([`space_to_depth`]): the
    /// input buffer then holds the window's four phases.
    pub input_s2d: Option<ConvShape>,
    /// The spatial layers in the net's own geometry, for saliency.
    pub stages: Vec<Stage>,
}

/// A 5x5, stride-2, unpadded convolution of an `H x W` input is a 3x3,
/// stride-1 one of its space-to-depth rearrangement: the four phases of
/// the pixel grid (the pixels of even or odd rows and columns, `ceil(H/2)
/// x ceil(W/2)` each) stacked as `4 cin` channels, phase `2 py + px` from
/// channel `(2 py + px) cin`. Tap `(ky, kx)` becomes tap `(ky / 2, kx / 2)`
/// of phase `(ky % 2, kx % 2)`; the taps past the 5x5 kernel are zero. The
/// 3x3 layer can then run as Winograd F(4x4, 3x3): 2.25 multiplies per
/// output and input channel, 9 x 36 = 324 per output and output channel
/// against the direct 5x5's 25 x 36 = 900. It is declared padded by 1 on
/// an `OH x OW` image whose halo holds the phases' outer rows and columns
/// (`OH + 2 = ceil(H/2)`), so the padded 3x3 convolution reads exactly the
/// unpadded one's cells. Returns the new shape and weights.
pub fn space_to_depth(shape: &ConvShape, w: &[f32]) -> (ConvShape, Vec<f32>) {
    let ConvShape { cin, cout, kh, kw, .. } = *shape;
    assert!(kh == 5 && kw == 5 && shape.stride == 2 && shape.pad == 0, "space-to-depth is for 5x5 stride-2 unpadded layers");
    let c4 = 4 * cin;
    let mut out = vec![0f32; cout * c4 * 9];
    for o in 0..cout {
        for c in 0..cin {
            for ky in 0..5 {
                for kx in 0..5 {
                    let ch = (ky % 2 * 2 + kx % 2) * cin + c;
                    out[((o * c4 + ch) * 3 + ky / 2) * 3 + kx / 2] = w[((o * cin + c) * 5 + ky) * 5 + kx];
                }
            }
        }
    }
    (ConvShape { cin: c4, cout, kh: 3, kw: 3, stride: 1, pad: 1 }, out)
}

/// Rows `rows` of the space-to-depth buffer `y` (its grid, halo included)
/// from `x` ([`Step::SpaceToDepth`]).
///
/// # Safety
/// `x` and `y` live buffers of their layouts; no other thread writes those rows.
pub unsafe fn space_to_depth_rows(x: *const f32, xl: &Layout, y: *mut f32, yl: &Layout, rows: std::ops::Range<usize>) {
    let (nb, lanes) = (xl.blocks.len(), xl.lanes);
    debug_assert!(yl.lanes == lanes && yl.blocks.len() == 4 * nb && yl.halo == 1);
    for i in rows {
        for j in 0..yl.w + 2 {
            for phase in 0..4 {
                let (sy, sx) = (2 * i + phase / 2, 2 * j + phase % 2);
                for b in 0..nb {
                    // SAFETY: in both buffers, as the caller promised.
                    unsafe {
                        let d = y.add((phase * nb + b) * yl.block_stride() + i * yl.row() + j * lanes);
                        if sy < xl.h && sx < xl.w {
                            std::ptr::copy_nonoverlapping(x.add(xl.at(b, sy, sx)), d, lanes);
                        } else {
                            std::ptr::write_bytes(d, 0, lanes);
                        }
                    }
                }
            }
        }
    }
}

impl Builder {
    pub fn new(isa: Isa, input: Layout, space_to_depth: bool) -> Self {
        Self { isa, layouts: vec![input], steps: Vec::new(), space_to_depth, input_s2d: None, stages: Vec::new() }
    }

    fn add(&mut self, l: Layout) -> usize {
        self.layouts.push(l);
        self.layouts.len() - 1
    }

    /// A conv (weights `[cout][cin][kh][kw]`) from buffer `x`. Returns the
    /// buffer it reads (a space-to-depth copy of `x` where it takes one),
    /// the packed conv, and the net's own shape where that differs.
    #[allow(clippy::too_many_arguments)]
    fn conv(&mut self, x: usize, shape: ConvShape, w: &[f32], bias: Option<&[f32]>, a: Act, aff: Option<(&[f32], &[f32])>) -> (usize, PackedConv, Option<ConvShape>) {
        let lanes = self.isa.lanes();
        if self.space_to_depth && (shape.kh, shape.kw, shape.stride, shape.pad) == (5, 5, 2, 0) {
            let xl = &self.layouts[x];
            let (oh, ow) = shape.out(xl.h, xl.w);
            debug_assert_eq!((oh + 2, ow + 2), (xl.h.div_ceil(2), xl.w.div_ceil(2)));
            let first = x == 0 && self.steps.is_empty() && xl.blocks.len() == 1;
            // Inside the net: a copy step, where `x`'s blocks are whole
            // (each block's phases move as vectors).
            let whole = xl.lanes == lanes && xl.blocks.iter().enumerate().all(|(b, k)| k.first == b * lanes && k.valid == lanes);
            if first || whole {
                let (s2d, w2) = space_to_depth(&shape, w);
                let x = if first {
                    self.layouts[0] = Layout::blocked(s2d.cin, s2d.cin, oh, ow, 1);
                    self.input_s2d = Some(shape);
                    x
                } else {
                    let y = self.add(Layout::blocked(s2d.cin, lanes, oh, ow, 1));
                    self.steps.push(Step::SpaceToDepth { x, y });
                    y
                };
                let blocks = s2d.cout.div_ceil(lanes);
                let conv = PackedConv::new(s2d, &w2, bias, a, aff, &self.layouts[x], lanes, default_tile(self.isa, blocks));
                return (x, conv, Some(shape));
            }
        }
        let xl = &self.layouts[x];
        let blocks = shape.cout.div_ceil(lanes);
        (x, PackedConv::new(shape, w, bias, a, aff, xl, lanes, default_tile(self.isa, blocks)), None)
    }

    fn push_conv(&mut self, (x, conv, net): (usize, PackedConv, Option<ConvShape>), y: Option<(usize, usize)>) -> usize {
        let xl = &self.layouts[x];
        let (h, w) = (xl.h, xl.w);
        let (y, block0) = match y {
            Some(v) => v,
            None => {
                let l = conv.out_layout(h, w, HALO);
                (self.add(l), 0)
            }
        };
        self.steps.push(Step::Conv { conv, wino: None, x, y, block0, net });
        y
    }

    fn burn_conv(&mut self, x: usize, c: &Conv2d, a: Act, bn: Option<&BatchNorm>, name: &str) -> Result<(usize, PackedConv, Option<ConvShape>)> {
        let w = c.weight.val();
        let [cout, cin, kh, kw] = w.dims();
        if c.groups != 1 || c.dilation != [1, 1] {
            bail!("{name}: grouped or dilated convolutions are not planned");
        }
        let pad = match c.padding {
            PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
            PaddingConfig2d::Valid => 0,
            ref p => bail!("{name}: padding {p:?} is not planned"),
        };
        if c.stride[0] != c.stride[1] {
            bail!("{name}: unequal strides are not planned");
        }
        let shape = ConvShape { cin, cout, kh, kw, stride: c.stride[0], pad };
        let w = values(w)?;
        let b = c.bias.as_ref().map(|b| values(b.val())).transpose()?;
        let aff = bn.map(affine).transpose()?;
        Ok(self.conv(x, shape, &w, b.as_deref(), a, aff.as_ref().map(|(s, t)| (s.as_slice(), t.as_slice()))))
    }
}

impl Lower for Builder {
    type V = usize;

    fn conv_act(&mut self, x: &usize, m: &ConvAct, name: &str) -> Result<usize> {
        let c = self.burn_conv(*x, &m.conv, act(m.act), m.bn.as_ref(), name)?;
        let shape = c.2.unwrap_or(c.1.shape);
        let y = self.push_conv(c, None);
        // The sigmoid output layer is a prediction, not a feature map.
        let affine = match (m.act, &m.bn) {
            (ModelAct::Sigmoid, _) => None,
            (_, Some(bn)) => Some(affine(bn).map(|(scale, shift)| Affine { scale, shift })?),
            (_, None) => Some(Affine::identity(shape.cout)),
        };
        let camera_kernels = self.stages.is_empty().then(|| values(m.conv.weight.val()).map(|w| camera_kernels(&shape, &w))).transpose()?;
        self.stages.push(Stage { x: *x, y, k: shape.kh, stride: shape.stride, pad: shape.pad, affine, camera_kernels });
        Ok(y)
    }

    fn pool(&mut self, x: &usize, p: &ModelPool, _name: &str) -> Result<usize> {
        let (kind, k, s, ceil) = match p {
            ModelPool::Max(m) => (PoolKind::Max, m.kernel_size, m.stride, m.ceil_mode),
            ModelPool::Avg(m) => (PoolKind::Avg, m.kernel_size, m.stride, m.ceil_mode),
        };
        if !ceil || k[0] != k[1] || s[0] != s[1] {
            bail!("only square ceil-mode pools are planned");
        }
        let pool = Pool { kind, k: k[0], stride: s[0] };
        let xl = &self.layouts[*x];
        let (oh, ow) = pool.out(xl.h, xl.w);
        let yl = Layout { h: oh, w: ow, ..xl.clone() };
        let y = self.add(yl);
        self.steps.push(Step::Pool { pool, x: *x, y });
        self.stages.push(Stage { x: *x, y, k: pool.k, stride: pool.stride, pad: 0, affine: None, camera_kernels: None });
        Ok(y)
    }

    fn fire(&mut self, x: &usize, m: &Fire, name: &str) -> Result<usize> {
        let sq = self.burn_conv(*x, &m.squeeze, Act::Elu, None, &format!("{name}.squeeze"))?;
        let squeezed = sq.1.shape.cout;
        let s = self.push_conv(sq, None);
        // BatchNorm over the concatenation is per channel: each branch takes its share.
        let (scale, shift) = affine(&m.bn)?;
        let e1 = m.expand1.weight.val().dims()[0];
        let part = |r: std::ops::Range<usize>| (scale[r.clone()].to_vec(), shift[r].to_vec());
        let (a_aff, c_aff) = (part(0..e1), part(e1..scale.len()));
        let conv_part = |b: &mut Self, c: &Conv2d, aff: &(Vec<f32>, Vec<f32>), n: &str| -> Result<(usize, PackedConv, Option<ConvShape>)> {
            let w = c.weight.val();
            let [cout, cin, kh, kw] = w.dims();
            let pad = if kh == 3 { 1 } else { 0 };
            let shape = ConvShape { cin, cout, kh, kw, stride: 1, pad };
            let bias = c.bias.as_ref().map(|b| values(b.val())).transpose()?;
            let w = values(w).map_err(|e| e.context(n.to_string()))?;
            Ok(b.conv(s, shape, &w, bias.as_deref(), Act::Elu, Some((&aff.0, &aff.1))))
        };
        let a = conv_part(self, &m.expand1, &a_aff, name)?;
        let c = conv_part(self, &m.expand3, &c_aff, name)?;
        let sl = &self.layouts[s];
        let (al, cl) = (a.1.out_layout(sl.h, sl.w, HALO), c.1.out_layout(sl.h, sl.w, HALO));
        let a_blocks = al.blocks.len();
        let y = self.add(Layout::concat(&al, &cl));
        self.push_conv(a, Some((y, 0)));
        self.push_conv(c, Some((y, a_blocks)));
        // The squeeze, then both expands as one 3x3 layer (the larger window).
        self.stages.push(Stage { x: *x, y: s, k: 1, stride: 1, pad: 0, affine: Some(Affine::identity(squeezed)), camera_kernels: None });
        self.stages.push(Stage { x: s, y, k: 3, stride: 1, pad: 1, affine: Some(Affine { scale, shift }), camera_kernels: None });
        Ok(y)
    }

    fn flatten(&mut self, x: &usize, _name: &str) -> Result<usize> {
        let n = {
            let l = &self.layouts[*x];
            l.channels() * l.h * l.w
        };
        // One pixel whose n lanes are the channel-major flattening.
        let y = self.add(Layout::blocked(n, n, 1, 1, 0));
        self.steps.push(Step::Flatten { x: *x, y });
        Ok(y)
    }

    fn linear_act(&mut self, x: &usize, m: &LinearAct, _name: &str) -> Result<usize> {
        // A Linear is a 1x1 convolution on a 1x1 image; burn keeps [in, out].
        let w = m.linear.weight.val();
        let [din, dout] = w.dims();
        let w = values(w)?;
        let mut wt = vec![0f32; din * dout];
        for i in 0..din {
            for o in 0..dout {
                wt[o * din + i] = w[i * dout + o];
            }
        }
        let b = m.linear.bias.as_ref().map(|b| values(b.val())).transpose()?;
        let aff = m.bn.as_ref().map(affine).transpose()?;
        let shape = ConvShape { cin: din, cout: dout, kh: 1, kw: 1, stride: 1, pad: 0 };
        let (x, c, net) = self.conv(*x, shape, &wt, b.as_deref(), act(m.act), aff.as_ref().map(|(s, t)| (s.as_slice(), t.as_slice())));
        let l = c.out_layout(1, 1, 0);
        let y = self.add(l);
        self.steps.push(Step::Conv { conv: c, wino: None, x, y, block0: 0, net });
        Ok(y)
    }

    fn steps(&mut self, x: &usize) -> Result<usize> {
        Ok(*x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn space_to_depth_is_the_same_convolution() {
        // Odd and even sides; the phases as the plan's input load lays them out.
        for (cin, cout, h, w) in [(3, 2, 11, 13), (2, 3, 12, 10)] {
            let shape = ConvShape { cin, cout, kh: 5, kw: 5, stride: 2, pad: 0 };
            let x: Vec<f32> = (0..cin * h * w).map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0).collect();
            let wt: Vec<f32> = (0..cout * cin * 25).map(|i| ((i * 53) % 89) as f32 / 44.0 - 1.0).collect();
            let (oh, ow) = shape.out(h, w);
            let (s2d, w2) = space_to_depth(&shape, &wt);
            assert_eq!((s2d.cin, s2d.kh, s2d.stride, s2d.pad), (4 * cin, 3, 1, 1));
            let (ph, pw) = (h.div_ceil(2), w.div_ceil(2));
            assert_eq!((oh + 2, ow + 2), (ph, pw));
            let phase = |ch: usize, i: usize, j: usize| {
                let (p, c) = (ch / cin, ch % cin);
                let (r, q) = (2 * i + p / 2, 2 * j + p % 2);
                if r < h && q < w { x[(c * h + r) * w + q] } else { 0.0 }
            };
            for o in 0..cout {
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut want = 0f64;
                        for c in 0..cin {
                            for ky in 0..5 {
                                for kx in 0..5 {
                                    want += (wt[((o * cin + c) * 5 + ky) * 5 + kx] * x[(c * h + 2 * oy + ky) * w + 2 * ox + kx]) as f64;
                                }
                            }
                        }
                        // The padded 3x3 at (oy, ox) of the OH x OW image reads phase cells (oy..oy + 3, ox..ox + 3).
                        let mut got = 0f64;
                        for ch in 0..4 * cin {
                            for a in 0..3 {
                                for b in 0..3 {
                                    got += (w2[((o * 4 * cin + ch) * 3 + a) * 3 + b] * phase(ch, oy + a, ox + b)) as f64;
                                }
                            }
                        }
                        assert!((got - want).abs() < 1e-4, "{cin}x{h}x{w} out {o} ({oy}, {ox}): {got} vs {want}");
                    }
                }
            }
        }
    }
}
