//! BatchNorm in training mode over `[N][C][H*W]` slices: batch statistics
//! (mean and biased variance, as burn's `batch_norm_train` returns them)
//! in one pass over memory, the normalisation in one, and the backward
//! pass in two (its two sums apart: fused, they ran slower).
//! Parallel over channels; each plane is a contiguous run, summed in
//! 16 independent lanes (which vectorises) and combined in f64.

use std::mem::MaybeUninit;

use rayon::prelude::*;

widened! {
/// Sum of a slice in 16 lanes, combined in f64.
pub fn sum(v: &[f32]) -> f64 {
    let mut acc = [0f32; 16];
    let chunks = v.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x;
        }
    }
    acc.iter().map(|&a| a as f64).sum::<f64>() + rest.iter().map(|&x| x as f64).sum::<f64>()
}
}

widened! {
fn sum_sq_dev(v: &[f32], mean: f32) -> f64 {
    let mut acc = [0f32; 16];
    let chunks = v.chunks_exact(16);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            let d = x - mean;
            *a += d * d;
        }
    }
    acc.iter().map(|&a| a as f64).sum::<f64>() + rest.iter().map(|&x| ((x - mean) * (x - mean)) as f64).sum::<f64>()
}
}

widened! {
fn dot_dev(dy: &[f32], x: &[f32], mean: f32) -> f64 {
    let mut acc = [0f32; 16];
    let (dc, xc) = (dy.chunks_exact(16), x.chunks_exact(16));
    let (dr, xr) = (dc.remainder(), xc.remainder());
    for (d, x) in dc.zip(xc) {
        for ((a, g), v) in acc.iter_mut().zip(d).zip(x) {
            *a += g * (v - mean);
        }
    }
    acc.iter().map(|&a| a as f64).sum::<f64>() + dr.iter().zip(xr).map(|(g, v)| (g * (v - mean)) as f64).sum::<f64>()
}
}

widened! {
/// `x * s + t` into `y`.
fn affine(y: &mut [MaybeUninit<f32>], x: &[f32], s: f32, t: f32) {
    for (o, v) in y.iter_mut().zip(x) {
        o.write(v * s + t);
    }
}
}

widened! {
/// `sum(dy)` and `sum(dy (x - mean))` added into `acc`'s lanes, then
/// `dy *= s`, in one pass (a row's last cells into the first lanes).
fn sums_then_scale(acc: &mut [[f32; 16]; 2], dy: &mut [f32], x: &[f32], mean: f32, s: f32) {
    let [a, b] = acc;
    let (dc, xc) = (dy.chunks_exact_mut(16), x.chunks_exact(16));
    let rest = dc.len() * 16;
    for (d, v) in dc.zip(xc) {
        for (((d, v), a), b) in d.iter_mut().zip(v).zip(a.iter_mut()).zip(b.iter_mut()) {
            *a += *d;
            *b += *d * (v - mean);
            *d *= s;
        }
    }
    for (((d, v), a), b) in dy[rest..].iter_mut().zip(&x[rest..]).zip(a.iter_mut()).zip(b.iter_mut()) {
        *a += *d;
        *b += *d * (v - mean);
        *d *= s;
    }
}
}

widened! {
/// [`sums_then_scale`] from `dy` into `out`, leaving `dy` as it is.
fn sums_scale_into(acc: &mut [[f32; 16]; 2], out: &mut [MaybeUninit<f32>], dy: &[f32], x: &[f32], mean: f32, s: f32) {
    let [a, b] = acc;
    let (oc, dc, xc) = (out.chunks_exact_mut(16), dy.chunks_exact(16), x.chunks_exact(16));
    let rest = dc.len() * 16;
    for ((o, d), v) in oc.zip(dc).zip(xc) {
        for ((((o, d), v), a), b) in o.iter_mut().zip(d).zip(v).zip(a.iter_mut()).zip(b.iter_mut()) {
            *a += *d;
            *b += *d * (v - mean);
            o.write(*d * s);
        }
    }
    for ((((o, d), v), a), b) in out[rest..].iter_mut().zip(&dy[rest..]).zip(&x[rest..]).zip(a.iter_mut()).zip(b.iter_mut()) {
        *a += *d;
        *b += *d * (v - mean);
        o.write(*d * s);
    }
}
}

widened! {
/// BatchNorm's input gradient of one plane: `k * (dy - mean_dy - (x - mu) * proj)`.
fn input_grad(dx: &mut [MaybeUninit<f32>], dy: &[f32], x: &[f32], k: f32, mean_dy: f32, mu: f32, proj: f32) {
    for ((o, g), xv) in dx.iter_mut().zip(dy).zip(x) {
        o.write(k * (g - mean_dy - (xv - mu) * proj));
    }
}
}

/// The planes of channel `c`.
fn planes(x: &[f32], n: usize, c: usize, hw: usize, ch: usize) -> impl Iterator<Item = &[f32]> {
    (0..n).map(move |i| &x[(i * c + ch) * hw..(i * c + ch + 1) * hw])
}

/// Per-channel mean and biased variance of `x` (`[n][c][hw]`). Each plane
/// (one image's channel, a few tens of KB) is summed and then its squared
/// deviations from its own mean taken while it is still in cache; the
/// planes combine exactly as Chan et al.'s parallel variance does, in f64.
/// One read of `x` from memory, where a mean over all planes first and
/// the deviations after took two (BatchNorm on F-RFCN's full-resolution
/// layers is memory-bound).
pub fn batch_stats(x: &[f32], n: usize, c: usize, hw: usize) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), n * c * hw);
    let stats: Vec<(f32, f32)> = (0..c)
        .into_par_iter()
        .map(|ch| {
            let parts: Vec<(f64, f64)> = planes(x, n, c, hw, ch).map(plane_stats).collect();
            combine_stats(&parts, hw)
        })
        .collect();
    stats.into_iter().unzip()
}

/// One plane's mean and sum of squared deviations from it, the part of
/// [`batch_stats`] a convolution can take while its output is in cache.
pub fn plane_stats(p: &[f32]) -> (f64, f64) {
    let mean_p = sum(p) / p.len().max(1) as f64;
    (mean_p, sum_sq_dev(p, mean_p as f32))
}

/// A channel's mean and biased variance from its planes' [`plane_stats`]
/// in image order (each of `hw` elements), combined as Chan et al.'s
/// parallel variance does.
pub fn combine_stats(parts: &[(f64, f64)], hw: usize) -> (f32, f32) {
    let n = parts.len();
    let m = (n * hw) as f64;
    let mean = parts.iter().map(|p| p.0).sum::<f64>() / n.max(1) as f64;
    // Within the planes, plus between their means and the mean.
    let m2: f64 = parts.iter().map(|&(mp, m2p)| m2p + hw as f64 * (mp - mean) * (mp - mean)).sum();
    (mean as f32, (m2 / m) as f32)
}

/// `(x - mean) / sqrt(var + eps) * gamma + beta`.
#[allow(clippy::too_many_arguments)]
pub fn normalize(x: &[f32], n: usize, c: usize, hw: usize, mean: &[f32], var: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> Vec<f32> {
    let fill = |y: &mut [MaybeUninit<f32>]| {
        y.par_chunks_mut(hw).zip(x.par_chunks(hw)).enumerate().for_each(|(i, (yo, xi))| {
            let ch = i % c;
            let s = gamma[ch] / (var[ch] as f64 + eps).sqrt() as f32;
            let t = beta[ch] - mean[ch] * s;
            affine(yo, xi, s, t);
        });
    };
    let _ = n;
    // SAFETY: the planes cover the output, and each writes all of its elements.
    unsafe { super::written_vec(x.len(), fill) }
}

/// Gradients `(dx, dgamma, dbeta)` of [`normalize`] with batch statistics.
#[allow(clippy::too_many_arguments)]
pub fn backward(x: &[f32], dy: &[f32], n: usize, c: usize, hw: usize, mean: &[f32], var: &[f32], gamma: &[f32], eps: f64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let g = Grad::new(x, dy, n, c, hw, mean, var, gamma, eps);
    let fill = |dx: &mut [MaybeUninit<f32>]| {
        dx.par_chunks_mut(hw).zip(dy.par_chunks(hw).zip(x.par_chunks(hw))).enumerate().for_each(|(i, (o, (d, v)))| g.plane(i % c, o, d, v));
    };
    // SAFETY: the planes cover the output, and each writes all of its elements.
    let dx = unsafe { super::written_vec(x.len(), fill) };
    (dx, g.dgamma(), g.dbeta())
}

/// BatchNorm's backward pass split where a convolution can take its second
/// half: the per-channel sums over the whole batch first ([`Grad::new`]),
/// then each plane's input gradient ([`Grad::plane`]), which the producing
/// convolution's backward pass computes image by image into its scratch,
/// so the gradient never makes a round trip through memory.
pub struct Grad {
    /// Per channel: `dx = k * (dy - mean_dy - (x - mu) * proj)`.
    coef: Vec<[f32; 4]>,
    dgamma: Vec<f32>,
    dbeta: Vec<f32>,
}

impl Grad {
    #[allow(clippy::too_many_arguments)]
    pub fn new(x: &[f32], dy: &[f32], n: usize, c: usize, hw: usize, mean: &[f32], var: &[f32], gamma: &[f32], eps: f64) -> Grad {
        assert!(x.len() == n * c * hw && dy.len() == x.len());
        let sums: Vec<(f64, f64)> = (0..c)
            .into_par_iter()
            .map(|ch| {
                let sd: f64 = planes(dy, n, c, hw, ch).map(sum).sum();
                let sdx: f64 = planes(dy, n, c, hw, ch).zip(planes(x, n, c, hw, ch)).map(|(d, v)| dot_dev(d, v, mean[ch])).sum();
                (sd, sdx)
            })
            .collect();
        let m = (n * hw) as f64;
        let inv: Vec<f64> = var.iter().map(|v| 1.0 / (*v as f64 + eps).sqrt()).collect();
        // dx = gamma * inv / m * (m dy - sum(dy) - xhat * sum(dy xhat)).
        let coef = (0..c)
            .map(|ch| {
                let k = (gamma[ch] as f64 * inv[ch]) as f32;
                let mean_dy = (sums[ch].0 / m) as f32;
                let proj = (sums[ch].1 * inv[ch] * inv[ch] / m) as f32; // mean(dy xhat) / std
                [k, mean_dy, mean[ch], proj]
            })
            .collect();
        Grad { coef, dbeta: sums.iter().map(|s| s.0 as f32).collect(), dgamma: sums.iter().zip(&inv).map(|(s, i)| (s.1 * i) as f32).collect() }
    }

    /// The gradient at a BatchNorm's input `x` (`[n][c][hw]`, mean `mean`)
    /// when its output's gradient arrives split ([`Split`]): `dx` there, plus
    /// the gradients of the batch mean and variance, which reach each
    /// element as `dmean / m + dvar * 2 (x - mean) / m`.
    pub fn from_split(mean: &[f32], dmean: &[f32], dvar: &[f32], n: usize, hw: usize) -> Grad {
        let m = (n * hw) as f64;
        let coef = mean.iter().zip(dmean.iter().zip(dvar)).map(|(&mu, (&dm, &dv))| [1.0, (-dm as f64 / m) as f32, mu, (-2.0 * dv as f64 / m) as f32]).collect();
        Grad { coef, dgamma: Vec::new(), dbeta: Vec::new() }
    }

    pub fn dbeta(&self) -> Vec<f32> {
        self.dbeta.clone()
    }

    pub fn dgamma(&self) -> Vec<f32> {
        self.dgamma.clone()
    }

    /// Channel `ch`'s input gradient over one plane, from its `dy` and `x`.
    pub fn plane(&self, ch: usize, dx: &mut [MaybeUninit<f32>], dy: &[f32], x: &[f32]) {
        let [k, mean_dy, mu, proj] = self.coef[ch];
        input_grad(dx, dy, x, k, mean_dy, mu, proj);
    }
}

/// A BatchNorm whose output is never written: the next layer applies
/// `x * s + t` where it loads its input (`Layout::from_nchw_affine`), and its backward
/// pass hands the gradient back split, as the gradient at the input
/// through that affine map (`s * dy`) and the gradients of the batch
/// statistics, from two sums it takes over each image's `dy` while that
/// is in cache ([`Split::row`], [`Split::finish`]). The producing
/// convolution then takes the rest ([`Grad::from_split`]): BatchNorm's
/// normalisation pass and its backward pass's sums over the batch are gone.
pub struct Split {
    pub s: Vec<f32>,
    pub t: Vec<f32>,
    mean: Vec<f32>,
    gamma: Vec<f32>,
    inv: Vec<f64>,
}

impl Split {
    pub fn new(mean: &[f32], var: &[f32], gamma: &[f32], beta: &[f32], eps: f64) -> Split {
        let inv: Vec<f64> = var.iter().map(|v| 1.0 / (*v as f64 + eps).sqrt()).collect();
        // As `normalize` computes them, so the values are its bits.
        let s: Vec<f32> = gamma.iter().zip(var).map(|(g, v)| g / (*v as f64 + eps).sqrt() as f32).collect();
        let t = beta.iter().zip(mean.iter().zip(&s)).map(|(b, (m, s))| b - m * s).collect();
        Split { s, t, mean: mean.to_vec(), gamma: gamma.to_vec(), inv }
    }

    /// One row of channel `ch`'s output gradient `dy` (at the normalised
    /// values) with the same row of the input `x`: `sum(dy)` and `sum(dy
    /// (x - mean))` added into one image's `acc`, then `dy` made the
    /// gradient at `x` through the affine map, `s * dy`. Image by image,
    /// so the totals do not depend on how images are spread over threads.
    pub fn row(&self, acc: &mut RowSums, ch: usize, dy: &mut [f32], x: &[f32]) {
        sums_then_scale(&mut acc.lanes[ch], dy, x, self.mean[ch], self.s[ch]);
    }

    /// `(dmean, dvar, dgamma, dbeta)` from every image's [`Split::row`] sums in image order.
    pub fn finish(&self, images: &[Vec<(f64, f64)>]) -> [Vec<f32>; 4] {
        let c = self.s.len();
        let (mut dmean, mut dvar, mut dgamma, mut dbeta) = (Vec::with_capacity(c), Vec::with_capacity(c), Vec::with_capacity(c), Vec::with_capacity(c));
        for ch in 0..c {
            let (sd, sdx) = images.iter().fold((0f64, 0f64), |(a, b), im| (a + im[ch].0, b + im[ch].1));
            let (inv, g) = (self.inv[ch], self.gamma[ch] as f64);
            // y = (x - mean) * gamma * inv + beta, inv = (var + eps)^-1/2.
            dmean.push((-g * inv * sd) as f32);
            dvar.push((-0.5 * g * inv * inv * inv * sdx) as f32);
            dgamma.push((sdx * inv) as f32);
            dbeta.push(sd as f32);
        }
        [dmean, dvar, dgamma, dbeta]
    }
}

/// One image's [`Split::row`] sums per channel, in 16 f32 lanes each for
/// both sums across its rows (as [`sum`] keeps a plane's), combined in
/// f64 at the end.
pub struct RowSums {
    lanes: Vec<[[f32; 16]; 2]>,
}

impl RowSums {
    pub fn new(channels: usize) -> RowSums {
        RowSums { lanes: vec![[[0f32; 16]; 2]; channels] }
    }

    pub fn finish(&self) -> Vec<(f64, f64)> {
        let total = |l: &[f32; 16]| l.iter().map(|&v| v as f64).sum::<f64>();
        self.lanes.iter().map(|[a, b]| (total(a), total(b))).collect()
    }
}

/// Gradients of [`normalize`] (batch statistics `mean`, `var`) handed back
/// split, as [`Split`] describes: `(s * dy, dmean, dvar, dgamma, dbeta)`.
#[allow(clippy::too_many_arguments)]
pub fn backward_split(x: &[f32], dy: &[f32], n: usize, c: usize, hw: usize, mean: &[f32], var: &[f32], gamma: &[f32], eps: f64) -> (Vec<f32>, [Vec<f32>; 4]) {
    assert!(x.len() == n * c * hw && dy.len() == x.len());
    let sp = Split::new(mean, var, gamma, &vec![0.0; c], eps);
    let img = c * hw;
    let mut dx: Vec<f32> = Vec::with_capacity(dy.len());
    // Image by image, in one pass over each: the sums and `s * dy` written.
    let sums: Vec<Vec<(f64, f64)>> = dx.spare_capacity_mut()[..dy.len()]
        .par_chunks_mut(img)
        .zip(dy.par_chunks(img).zip(x.par_chunks(img)))
        .map(|(o, (d, v))| {
            let mut acc = RowSums::new(c);
            for (ch, ((o, d), v)) in o.chunks_exact_mut(hw).zip(d.chunks_exact(hw)).zip(v.chunks_exact(hw)).enumerate() {
                sums_scale_into(&mut acc.lanes[ch], o, d, v, sp.mean[ch], sp.s[ch]);
            }
            acc.finish()
        })
        .collect();
    // SAFETY: the images cover the output, each written whole above.
    unsafe { dx.set_len(dy.len()) };
    (dx, sp.finish(&sums))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The split backward pass ([`backward_split`] at the output, then
    /// [`Grad::from_split`] at the input) is the whole one ([`backward`]).
    #[test]
    fn the_split_backward_pass_is_the_whole_one() {
        let (n, c, hw) = (4, 3, 53);
        let x: Vec<f32> = (0..n * c * hw).map(|i| ((i * 7919) % 1009) as f32 / 200.0 - 2.0).collect();
        let dy: Vec<f32> = (0..n * c * hw).map(|i| ((i * 104729) % 997) as f32 / 997.0 - 0.5).collect();
        let (gamma, beta) = (vec![0.7f32, 1.3, -0.4], vec![0.1f32, -0.2, 0.3]);
        let eps = 1e-5;
        let (mean, var) = batch_stats(&x, n, c, hw);
        let (dx, dg, db) = backward(&x, &dy, n, c, hw, &mean, &var, &gamma, eps);
        let (direct, [dmean, dvar, dg2, db2]) = backward_split(&x, &dy, n, c, hw, &mean, &var, &gamma, eps);
        let g = Grad::from_split(&mean, &dmean, &dvar, n, hw);
        let mut dx2 = vec![MaybeUninit::new(0f32); x.len()];
        for (i, (o, (d, v))) in dx2.chunks_exact_mut(hw).zip(direct.chunks_exact(hw).zip(x.chunks_exact(hw))).enumerate() {
            g.plane(i % c, o, d, v);
        }
        let scale = dx.iter().fold(0f32, |m, v| m.max(v.abs()));
        for (i, (a, b)) in dx.iter().zip(&dx2).enumerate() {
            let b = unsafe { b.assume_init() };
            assert!((a - b).abs() < 1e-5 * scale, "dx[{i}]: {a} vs {b}");
        }
        for ch in 0..c {
            assert!((dg[ch] - dg2[ch]).abs() < 1e-4 * dg[ch].abs().max(1.0) && (db[ch] - db2[ch]).abs() < 1e-4 * db[ch].abs().max(1.0), "channel {ch}");
        }
        // The normalised values a convolution loads are `normalize`'s bits.
        let sp = Split::new(&mean, &var, &gamma, &beta, eps);
        let y = normalize(&x, n, c, hw, &mean, &var, &gamma, &beta, eps);
        assert!(x.iter().zip(&y).enumerate().all(|(i, (v, y))| (v * sp.s[(i / hw) % c] + sp.t[(i / hw) % c]).to_bits() == y.to_bits()));
    }

    #[test]
    fn statistics_normalisation_and_gradients_match_plain_formulas() {
        let (n, c, hw) = (3, 5, 37);
        let x: Vec<f32> = (0..n * c * hw).map(|i| ((i * 7919) % 1009) as f32 / 100.0 - 4.0).collect();
        let dy: Vec<f32> = (0..n * c * hw).map(|i| ((i * 104729) % 997) as f32 / 997.0 - 0.5).collect();
        let gamma: Vec<f32> = (0..c).map(|i| 0.5 + i as f32 * 0.3).collect();
        let beta: Vec<f32> = (0..c).map(|i| i as f32 * 0.1 - 0.2).collect();
        let eps = 1e-5;
        let (mean, var) = batch_stats(&x, n, c, hw);
        let y = normalize(&x, n, c, hw, &mean, &var, &gamma, &beta, eps);
        let (dx, dg, db) = backward(&x, &dy, n, c, hw, &mean, &var, &gamma, eps);
        let m = (n * hw) as f64;
        for ch in 0..c {
            let vals: Vec<f64> = (0..n).flat_map(|i| (0..hw).map(move |k| (i, k))).map(|(i, k)| x[(i * c + ch) * hw + k] as f64).collect();
            let mu = vals.iter().sum::<f64>() / m;
            let var_ = vals.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / m;
            assert!((mean[ch] as f64 - mu).abs() < 1e-5 && (var[ch] as f64 - var_).abs() < 1e-4 * var_.max(1.0));
            let sd = (var_ + eps).sqrt();
            // Finite differences of L = sum(dy * y) with respect to one x and gamma.
            let loss = |xs: &[f32], g: &[f32]| -> f64 {
                let (mn, vr) = batch_stats(xs, n, c, hw);
                normalize(xs, n, c, hw, &mn, &vr, g, &beta, eps).iter().zip(&dy).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
            };
            let idx = (n - 1) * c * hw + ch * hw + 3;
            let h = 1e-2f32;
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[idx] += h;
            xm[idx] -= h;
            let num = (loss(&xp, &gamma) - loss(&xm, &gamma)) / (2.0 * h as f64);
            assert!((dx[idx] as f64 - num).abs() < 2e-3 * (1.0 + num.abs()), "dx {} vs {num}", dx[idx]);
            let (mut gp, mut gm) = (gamma.clone(), gamma.clone());
            gp[ch] += h;
            gm[ch] -= h;
            let num = (loss(&x, &gp) - loss(&x, &gm)) / (2.0 * h as f64);
            assert!((dg[ch] as f64 - num).abs() < 2e-3 * (1.0 + num.abs()), "dgamma {} vs {num}", dg[ch]);
            let want_db: f64 = (0..n).flat_map(|i| (0..hw).map(move |k| (i * c + ch) * hw + k)).map(|j| dy[j] as f64).sum();
            assert!((db[ch] as f64 - want_db).abs() < 1e-4);
            let yi = y[idx] as f64;
            assert!((yi - ((x[idx] as f64 - mu) / sd * gamma[ch] as f64 + beta[ch] as f64)).abs() < 1e-4);
        }
    }
}
