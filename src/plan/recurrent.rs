//! F-RFCN's recurrent half in plain Rust: the encoder LSTM over six
//! embeddings, the decoder LSTM unrolled over twelve zero inputs, and the
//! per-step head. About 0.3 M multiply-adds; written as axpy loops over
//! transposed weights so they vectorise without reordering sums.

use anyhow::Result;
use burn::nn::{BatchNorm, GateController, Linear, Lstm};

use super::build::{affine, values};
use crate::models::frfcn::{EMBED, Frfcn, HIDDEN};
use crate::models::{FRAMES, STEPS};

const H: usize = HIDDEN;

/// One LSTM's weights, gates stacked i, f, g, o, transposed to `[in][4H]`.
struct LstmWeights {
    input: usize,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
}

impl LstmWeights {
    fn new(l: &Lstm) -> Result<Self> {
        let forget = l.forget_gate.as_ref().ok_or_else(|| anyhow::anyhow!("coupled-gate LSTMs are not supported"))?;
        let gates: [&GateController; 4] = [&l.input_gate, forget, &l.cell_gate, &l.output_gate];
        // burn keeps each gate's Linear as [in, H]; stack the gates along H.
        let stack = |pick: fn(&GateController) -> &Linear| -> Result<(usize, Vec<f32>, Vec<f32>)> {
            let mut parts = Vec::new();
            let mut biases = Vec::new();
            let mut din = 0;
            for g in gates {
                let lin = pick(g);
                let w = values(lin.weight.val())?;
                din = w.len() / H;
                parts.push(w);
                biases.push(match &lin.bias {
                    Some(b) => values(b.val())?,
                    None => vec![0.0; H],
                });
            }
            let mut t = vec![0f32; din * 4 * H];
            for (gi, w) in parts.iter().enumerate() {
                for i in 0..din {
                    t[i * 4 * H + gi * H..i * 4 * H + (gi + 1) * H].copy_from_slice(&w[i * H..(i + 1) * H]);
                }
            }
            Ok((din, t, biases.concat()))
        };
        let (input, w_ih, b_ih) = stack(|g| &g.input_transform)?;
        let (_, w_hh, b_hh) = stack(|g| &g.hidden_transform)?;
        Ok(Self { input, w_ih, w_hh, bias: b_ih.iter().zip(&b_hh).map(|(a, b)| a + b).collect() })
    }

    /// One step from `x` (None: zeros), updating `h` and `c`.
    fn step(&self, x: Option<&[f32]>, h: &mut [f32; H], c: &mut [f32; H]) {
        let mut g = [0f32; 4 * H];
        g.copy_from_slice(&self.bias);
        if let Some(x) = x {
            axpy_rows(&mut g, &self.w_ih, x, self.input);
        }
        axpy_rows(&mut g, &self.w_hh, h, H);
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        for k in 0..H {
            let (i, f, gg, o) = (sig(g[k]), sig(g[H + k]), g[2 * H + k].tanh(), sig(g[3 * H + k]));
            c[k] = f * c[k] + i * gg;
            h[k] = o * c[k].tanh();
        }
    }
}

/// `g += W^T x` with `W` stored `[n][len(g)]`.
fn axpy_rows(g: &mut [f32], w: &[f32], x: &[f32], n: usize) {
    let m = g.len();
    for (i, xi) in x.iter().enumerate().take(n) {
        let row = &w[i * m..(i + 1) * m];
        for (gv, wv) in g.iter_mut().zip(row) {
            *gv += wv * xi;
        }
    }
}

struct Dense {
    din: usize,
    /// `[din][dout]`, burn's own layout.
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Dense {
    fn new(l: &Linear) -> Result<Self> {
        let [din, dout] = l.weight.val().dims();
        let b = match &l.bias {
            Some(b) => values(b.val())?,
            None => vec![0.0; dout],
        };
        Ok(Self { din, w: values(l.weight.val())?, b })
    }

    fn apply(&self, x: &[f32]) -> Vec<f32> {
        let mut y = self.b.clone();
        axpy_rows(&mut y, &self.w, x, self.din);
        y
    }
}

pub struct Recurrent {
    encoder: LstmWeights,
    decoder: LstmWeights,
    bn1: (Vec<f32>, Vec<f32>),
    fc1: Dense,
    bn2: (Vec<f32>, Vec<f32>),
    fc2: Dense,
}

fn bn(b: &BatchNorm) -> Result<(Vec<f32>, Vec<f32>)> {
    affine(b)
}

impl Recurrent {
    pub fn new(m: &Frfcn) -> Result<Self> {
        Ok(Self {
            encoder: LstmWeights::new(&m.encoder)?,
            decoder: LstmWeights::new(&m.decoder)?,
            bn1: bn(&m.head.bn1)?,
            fc1: Dense::new(&m.head.fc1)?,
            bn2: bn(&m.head.bn2)?,
            fc2: Dense::new(&m.head.fc2)?,
        })
    }

    /// Six embeddings, oldest first -> twelve (steering, motor).
    pub fn predict(&self, emb: &[[f32; EMBED]]) -> [[f32; 2]; STEPS] {
        debug_assert_eq!(emb.len(), FRAMES);
        let (mut h, mut c) = ([0f32; H], [0f32; H]);
        for e in emb {
            self.encoder.step(Some(e), &mut h, &mut c);
        }
        let mut out = [[0f32; 2]; STEPS];
        for o in out.iter_mut() {
            self.decoder.step(None, &mut h, &mut c);
            let x: Vec<f32> = h.iter().zip(self.bn1.0.iter().zip(&self.bn1.1)).map(|(v, (s, t))| v * s + t).collect();
            let y = self.fc1.apply(&x);
            let elu = |v: f32| if v > 0.0 { v } else { v.min(0.0).exp() - 1.0 };
            let y: Vec<f32> = y.iter().zip(self.bn2.0.iter().zip(&self.bn2.1)).map(|(v, (s, t))| elu(*v) * s + t).collect();
            let z = self.fc2.apply(&y);
            *o = [1.0 / (1.0 + (-z[0]).exp()), 1.0 / (1.0 + (-z[1]).exp())];
        }
        out
    }
}
