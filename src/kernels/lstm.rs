//! A one-layer LSTM over a batch, for training: the input projection of
//! every time step in one matrix product, then per step one product for
//! all four gates (stacked i, f, g, o), and backpropagation through time
//! from the gates and cells the forward pass kept.
//!
//! Shapes: `x [B][T][In]`, `h0, c0 [B][H]`, `w_ih [In][4H]`, `w_hh [H][4H]`,
//! `b [4H]` (the input and hidden biases summed).

use rayon::prelude::*;

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// `out[r][:] += a[r][:] * w` for `a [rows][k]`, `w [k][n]`, `out [rows][n]`,
/// rows in parallel; the inner loop is an axpy over `n`, which vectorises.
fn matmul_add(a: &[f32], w: &[f32], out: &mut [f32], k: usize, n: usize) {
    out.par_chunks_mut(n).zip(a.par_chunks(k)).for_each(|(o, ar)| {
        for (kk, &av) in ar.iter().enumerate() {
            if av != 0.0 {
                for (ov, wv) in o.iter_mut().zip(&w[kk * n..(kk + 1) * n]) {
                    *ov += av * wv;
                }
            }
        }
    });
}

/// `out += a^T g` for `a [rows][k]`, `g [rows][n]`, `out [k][n]`.
fn at_g_add(a: &[f32], g: &[f32], out: &mut [f32], k: usize, n: usize) {
    out.par_chunks_mut(n).enumerate().for_each(|(kk, o)| {
        for (ar, gr) in a.chunks(k).zip(g.chunks(n)) {
            let av = ar[kk];
            if av != 0.0 {
                for (ov, gv) in o.iter_mut().zip(gr) {
                    *ov += av * gv;
                }
            }
        }
    });
}

/// `out = g w^T` for `g [rows][n]`, `w [k][n]`, `out [rows][k]`.
fn g_wt(g: &[f32], w: &[f32], out: &mut [f32], k: usize, n: usize) {
    out.par_chunks_mut(k).zip(g.par_chunks(n)).for_each(|(o, gr)| {
        for (kk, ov) in o.iter_mut().enumerate() {
            let wr = &w[kk * n..(kk + 1) * n];
            let mut acc = [0f32; 16];
            let (gc, wc) = (gr.chunks_exact(16), wr.chunks_exact(16));
            let (grr, wrr) = (gc.remainder(), wc.remainder());
            for (a, b) in gc.zip(wc) {
                for ((s, x), y) in acc.iter_mut().zip(a).zip(b) {
                    *s += x * y;
                }
            }
            *ov = acc.iter().sum::<f32>() + grr.iter().zip(wrr).map(|(x, y)| x * y).sum::<f32>();
        }
    });
}

pub struct Forward {
    /// `[B][T][H]` hidden states.
    pub y: Vec<f32>,
    pub h: Vec<f32>,
    pub c: Vec<f32>,
    /// What the backward pass needs: per step the four gate activations
    /// and the cell, `[T][B][5H]`.
    pub cache: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
pub fn forward(x: &[f32], h0: &[f32], c0: &[f32], w_ih: &[f32], w_hh: &[f32], b: &[f32], batch: usize, t: usize, din: usize, hid: usize) -> Forward {
    let g4 = 4 * hid;
    assert!(x.len() == batch * t * din && h0.len() == batch * hid && c0.len() == batch * hid);
    assert!(w_ih.len() == din * g4 && w_hh.len() == hid * g4 && b.len() == g4);
    // Input projection of all steps at once, bias included.
    let mut xp = vec![0f32; batch * t * g4];
    xp.par_chunks_mut(g4).for_each(|r| r.copy_from_slice(b));
    matmul_add(x, w_ih, &mut xp, din, g4);
    let (mut h, mut c) = (h0.to_vec(), c0.to_vec());
    let mut y = vec![0f32; batch * t * hid];
    let mut cache = vec![0f32; t * batch * 5 * hid];
    let mut z = vec![0f32; batch * g4];
    for s in 0..t {
        for bi in 0..batch {
            z[bi * g4..(bi + 1) * g4].copy_from_slice(&xp[(bi * t + s) * g4..(bi * t + s + 1) * g4]);
        }
        matmul_add(&h, w_hh, &mut z, hid, g4);
        let cs = &mut cache[s * batch * 5 * hid..(s + 1) * batch * 5 * hid];
        for bi in 0..batch {
            let zr = &z[bi * g4..(bi + 1) * g4];
            let cr = &mut cs[bi * 5 * hid..(bi + 1) * 5 * hid];
            for k in 0..hid {
                let (i, f, g, o) = (sigmoid(zr[k]), sigmoid(zr[hid + k]), zr[2 * hid + k].tanh(), sigmoid(zr[3 * hid + k]));
                let cn = f * c[bi * hid + k] + i * g;
                let hn = o * cn.tanh();
                c[bi * hid + k] = cn;
                h[bi * hid + k] = hn;
                y[(bi * t + s) * hid + k] = hn;
                cr[k] = i;
                cr[hid + k] = f;
                cr[2 * hid + k] = g;
                cr[3 * hid + k] = o;
                cr[4 * hid + k] = cn;
            }
        }
    }
    Forward { y, h, c, cache }
}

pub struct Grads {
    pub dx: Vec<f32>,
    pub dh0: Vec<f32>,
    pub dc0: Vec<f32>,
    pub dw_ih: Vec<f32>,
    pub dw_hh: Vec<f32>,
    pub db: Vec<f32>,
}

/// Gradients of [`forward`] given `dy [B][T][H]` and the gradients at the
/// final state `dh_t`, `dc_t`.
#[allow(clippy::too_many_arguments)]
pub fn backward(
    x: &[f32],
    h0: &[f32],
    c0: &[f32],
    w_ih: &[f32],
    w_hh: &[f32],
    f: &Forward,
    dy: &[f32],
    dh_t: &[f32],
    dc_t: &[f32],
    batch: usize,
    t: usize,
    din: usize,
    hid: usize,
) -> Grads {
    let g4 = 4 * hid;
    let (mut dh, mut dc) = (dh_t.to_vec(), dc_t.to_vec());
    let mut dz_all = vec![0f32; batch * t * g4];
    let mut dw_hh = vec![0f32; hid * g4];
    let mut h_prev = vec![0f32; batch * hid];
    let mut dz = vec![0f32; batch * g4];
    for s in (0..t).rev() {
        let cs = &f.cache[s * batch * 5 * hid..(s + 1) * batch * 5 * hid];
        for bi in 0..batch {
            let cr = &cs[bi * 5 * hid..(bi + 1) * 5 * hid];
            for k in 0..hid {
                let (i, fg, g, o, cn) = (cr[k], cr[hid + k], cr[2 * hid + k], cr[3 * hid + k], cr[4 * hid + k]);
                let cp = if s == 0 { c0[bi * hid + k] } else { f.cache[((s - 1) * batch + bi) * 5 * hid + 4 * hid + k] };
                let th = cn.tanh();
                let dhv = dh[bi * hid + k] + dy[(bi * t + s) * hid + k];
                let dcv = dc[bi * hid + k] + dhv * o * (1.0 - th * th);
                let zr = &mut dz[bi * g4..(bi + 1) * g4];
                zr[k] = dcv * g * i * (1.0 - i);
                zr[hid + k] = dcv * cp * fg * (1.0 - fg);
                zr[2 * hid + k] = dcv * i * (1.0 - g * g);
                zr[3 * hid + k] = dhv * th * o * (1.0 - o);
                dc[bi * hid + k] = dcv * fg;
                h_prev[bi * hid + k] = if s == 0 { h0[bi * hid + k] } else { f.y[(bi * t + s - 1) * hid + k] };
            }
        }
        at_g_add(&h_prev, &dz, &mut dw_hh, hid, g4);
        g_wt(&dz, w_hh, &mut dh, hid, g4);
        for bi in 0..batch {
            dz_all[(bi * t + s) * g4..(bi * t + s + 1) * g4].copy_from_slice(&dz[bi * g4..(bi + 1) * g4]);
        }
    }
    let mut dw_ih = vec![0f32; din * g4];
    at_g_add(x, &dz_all, &mut dw_ih, din, g4);
    let mut dx = vec![0f32; batch * t * din];
    g_wt(&dz_all, w_ih, &mut dx, din, g4);
    let db = (0..g4).map(|j| dz_all.chunks(g4).map(|r| r[j] as f64).sum::<f64>() as f32).collect();
    Grads { dx, dh0: dh, dc0: dc, dw_ih, dw_hh, db }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradients_match_finite_differences() {
        let (b, t, din, hid) = (2, 3, 4, 5);
        let val = |i: usize, m: usize| ((i * 7919 + m * 131) % 997) as f32 / 997.0 - 0.5;
        let x: Vec<f32> = (0..b * t * din).map(|i| val(i, 1)).collect();
        let h0: Vec<f32> = (0..b * hid).map(|i| val(i, 2)).collect();
        let c0: Vec<f32> = (0..b * hid).map(|i| val(i, 3)).collect();
        let wi: Vec<f32> = (0..din * 4 * hid).map(|i| val(i, 4)).collect();
        let wh: Vec<f32> = (0..hid * 4 * hid).map(|i| val(i, 5)).collect();
        let bs: Vec<f32> = (0..4 * hid).map(|i| val(i, 6)).collect();
        let ry: Vec<f32> = (0..b * t * hid).map(|i| val(i, 7)).collect();
        let (rh, rc): (Vec<f32>, Vec<f32>) = ((0..b * hid).map(|i| val(i, 8)).collect(), (0..b * hid).map(|i| val(i, 9)).collect());
        let loss = |x: &[f32], h0: &[f32], c0: &[f32], wi: &[f32], wh: &[f32], bs: &[f32]| -> f64 {
            let f = forward(x, h0, c0, wi, wh, bs, b, t, din, hid);
            let dot = |a: &[f32], r: &[f32]| a.iter().zip(r).map(|(p, q)| (*p as f64) * (*q as f64)).sum::<f64>();
            dot(&f.y, &ry) + dot(&f.h, &rh) + dot(&f.c, &rc)
        };
        let f = forward(&x, &h0, &c0, &wi, &wh, &bs, b, t, din, hid);
        let g = backward(&x, &h0, &c0, &wi, &wh, &f, &ry, &rh, &rc, b, t, din, hid);
        let eps = 1e-3f32;
        let check = |name: &str, v: &[f32], grad: &[f32], which: usize| {
            for idx in [0, v.len() / 2, v.len() - 1] {
                let (mut p, mut m) = (v.to_vec(), v.to_vec());
                p[idx] += eps;
                m[idx] -= eps;
                let args = |w: &[f32]| -> f64 {
                    match which {
                        0 => loss(w, &h0, &c0, &wi, &wh, &bs),
                        1 => loss(&x, w, &c0, &wi, &wh, &bs),
                        2 => loss(&x, &h0, w, &wi, &wh, &bs),
                        3 => loss(&x, &h0, &c0, w, &wh, &bs),
                        4 => loss(&x, &h0, &c0, &wi, w, &bs),
                        _ => loss(&x, &h0, &c0, &wi, &wh, w),
                    }
                };
                let num = (args(&p) - args(&m)) / (2.0 * eps as f64);
                assert!((grad[idx] as f64 - num).abs() < 2e-3 * (1.0 + num.abs()), "{name}[{idx}]: {} vs {num}", grad[idx]);
            }
        };
        check("dx", &x, &g.dx, 0);
        check("dh0", &h0, &g.dh0, 1);
        check("dc0", &c0, &g.dc0, 2);
        check("dw_ih", &wi, &g.dw_ih, 3);
        check("dw_hh", &wh, &g.dw_hh, 4);
        check("db", &bs, &g.db, 5);
    }
}
