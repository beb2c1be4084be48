//! The paper's convergence and divergence rates (section 6.1, restated in
//! shared/spec/protocol.md) as pure functions of the per-epoch validation
//! losses, plus the variant the authors' script computed.
//!
//! Epochs are 1-based as in the paper: `losses[0]` is l_1.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Convergence {
    /// l*, the minimum validation loss.
    pub min_loss: Option<f64>,
    /// m, the epoch of the minimum (first one on ties).
    pub min_epoch: Option<usize>,
    /// s, the first epoch with l_s <= k * l*: where the rate starts counting.
    pub start_epoch: Option<usize>,
    /// Geometric mean of r_e over e = s+1 .. m-1.
    pub r: Option<f64>,
    /// Geometric standard-deviation factor of those r_e.
    pub sigma_r: Option<f64>,
    /// The same over the epochs after the minimum, e = m+2 .. E.
    pub r_div: Option<f64>,
    pub sigma_r_div: Option<f64>,
    /// r_e skipped because their numerator or denominator was zero (ties with l*).
    pub skipped: usize,
    pub epochs: usize,
}

/// `(l_e - l*) / (l_{e-1} - l*)` for each e in `range` (1-based), skipping zero terms.
fn rates(losses: &[f64], best: f64, range: std::ops::RangeInclusive<usize>, skipped: &mut usize) -> Vec<f64> {
    let mut out = Vec::new();
    for e in range {
        if e < 2 || e > losses.len() {
            continue;
        }
        let (num, den) = (losses[e - 1] - best, losses[e - 2] - best);
        if num == 0.0 || den == 0.0 {
            *skipped += 1;
            continue;
        }
        out.push(num / den);
    }
    out
}

/// Geometric mean and geometric standard-deviation factor `exp(sd(ln x))`
/// (sample standard deviation, so it needs two values; the mean needs one).
fn geometric(xs: &[f64]) -> (Option<f64>, Option<f64>) {
    if xs.is_empty() || xs.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
        return (None, None);
    }
    let logs: Vec<f64> = xs.iter().map(|x| x.ln()).collect();
    let n = logs.len() as f64;
    let mean = logs.iter().sum::<f64>() / n;
    let sd = (logs.len() >= 2).then(|| (logs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt().exp());
    (Some(mean.exp()), sd)
}

/// The paper's definitions; `k` sets where counting starts (s).
/// Whether a training has begun to learn: its lowest validation loss beats
/// predicting the training mean. Patience, the stop reason, the tables'
/// "not learned" and the convergence claims all ask this one question.
pub fn beat_the_mean(min_loss: Option<f64>, mean_baseline_loss: f64) -> bool {
    min_loss.is_some_and(|l| l < mean_baseline_loss)
}

pub fn paper(losses: &[f64], k: f64) -> Convergence {
    let epochs = losses.len();
    let mut c = Convergence {
        min_loss: None,
        min_epoch: None,
        start_epoch: None,
        r: None,
        sigma_r: None,
        r_div: None,
        sigma_r_div: None,
        skipped: 0,
        epochs,
    };
    let Some((mi, &best)) = losses.iter().enumerate().filter(|(_, l)| l.is_finite()).min_by(|a, b| a.1.total_cmp(b.1)) else {
        return c;
    };
    let m = mi + 1;
    c.min_loss = Some(best);
    c.min_epoch = Some(m);
    let s = losses.iter().position(|&l| l <= k * best).map(|i| i + 1).unwrap_or(m);
    c.start_epoch = Some(s);
    let conv = rates(losses, best, s + 1..=m.saturating_sub(1), &mut c.skipped);
    (c.r, c.sigma_r) = geometric(&conv);
    let div = rates(losses, best, m + 2..=epochs, &mut c.skipped);
    (c.r_div, c.sigma_r_div) = geometric(&div);
    c
}

/// The authors' script: r_i = l_{i+1} / l_i, geometric mean over i < m-1
/// (before the minimum) and over i >= m (after it), every figure raised to
/// the 4th power as their tables printed it. Our reading of the script for
/// the divergence side; the convergence side is as protocol.md states it.
pub fn authors(losses: &[f64]) -> Convergence {
    let mut c = paper(losses, f64::INFINITY);
    c.start_epoch = Some(1);
    c.skipped = 0;
    let Some(m) = c.min_epoch else { return c };
    let ratio = |i: usize| losses[i] / losses[i - 1]; // l_{i+1} / l_i, i 1-based
    let before: Vec<f64> = (1..m.saturating_sub(1)).map(ratio).collect();
    let after: Vec<f64> = (m..losses.len()).map(ratio).collect();
    let pow4 = |(a, b): (Option<f64>, Option<f64>)| (a.map(|x| x.powi(4)), b.map(|x| x.powi(4)));
    (c.r, c.sigma_r) = pow4(geometric(&before));
    (c.r_div, c.sigma_r_div) = pow4(geometric(&after));
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn hand_computed_sequence() {
        // l* = 1 at m = 4. With k = 10, s = 1 (8 <= 10), so r_e for e = 2, 3:
        // r_2 = (4-1)/(8-1) = 3/7, r_3 = (2-1)/(4-1) = 1/3.
        // After: e = 6, 7: r_6 = (3-1)/(2-1) = 2, r_7 = (5-1)/(3-1) = 2.
        let l = [8.0, 4.0, 2.0, 1.0, 2.0, 3.0, 5.0];
        let c = paper(&l, 10.0);
        assert_eq!((c.min_epoch, c.min_loss, c.start_epoch), (Some(4), Some(1.0), Some(1)));
        assert!(close(c.r, (3.0f64 / 7.0 * 1.0 / 3.0).sqrt()));
        let sd = ((3.0f64 / 7.0).ln() - (1.0f64 / 3.0).ln()).abs() / 2f64.sqrt();
        assert!(close(c.sigma_r, sd.exp()));
        assert!(close(c.r_div, 2.0) && close(c.sigma_r_div, 1.0));
        assert_eq!(c.skipped, 0);
    }

    #[test]
    fn start_epoch_leaves_out_the_first_far_epochs() {
        // k = 2: s is the first epoch with l <= 2, i.e. epoch 3 (l = 2); only r_4 counts... and
        // m = 5, so e = 4 only: r_4 = (1.5-1)/(2-1) = 0.5.
        let l = [100.0, 10.0, 2.0, 1.5, 1.0];
        let c = paper(&l, 2.0);
        assert_eq!(c.start_epoch, Some(3));
        assert!(close(c.r, 0.5));
        assert_eq!(c.sigma_r, None, "one rate has no spread");
        assert_eq!((c.r_div, c.sigma_r_div), (None, None), "nothing after the minimum");
    }

    #[test]
    fn ties_are_skipped_and_counted_and_the_first_minimum_wins() {
        let l = [4.0, 2.0, 1.0, 1.0, 3.0, 5.0];
        let c = paper(&l, 10.0);
        assert_eq!(c.min_epoch, Some(3));
        // e = 2: (2-1)/(4-1) = 1/3. After m = 3: e = 5: den l_4 - l* = 0 -> skipped; e = 6: (5-1)/(3-1) = 2.
        assert!(close(c.r, 1.0 / 3.0));
        assert!(close(c.r_div, 2.0));
        assert_eq!(c.skipped, 1);
    }

    #[test]
    fn too_few_epochs_give_missing_values_not_zero_or_nan() {
        for l in [&[][..], &[1.0][..], &[2.0, 1.0][..], &[1.0, 2.0][..]] {
            let c = paper(l, 2.0);
            assert_eq!((c.r, c.sigma_r, c.r_div, c.sigma_r_div), (None, None, None, None), "{l:?}");
        }
        let c = paper(&[f64::NAN, 1.0], 2.0);
        assert_eq!(c.min_epoch, Some(2));
        // Constant losses: every term is 0/0.
        let c = paper(&[1.0, 1.0, 1.0, 1.0], 2.0);
        assert_eq!((c.r, c.r_div), (None, None));
        assert_eq!(c.skipped, 2);
    }

    #[test]
    fn authors_variant() {
        // m = 4; before: i = 1, 2: l2/l1 = 0.5, l3/l2 = 0.5 -> 0.5^4; after: i = 4..6: 2, 1.5, 5/3.
        let l = [8.0, 4.0, 2.0, 1.0, 2.0, 3.0, 5.0];
        let c = authors(&l);
        assert!(close(c.r, 0.0625));
        let g: f64 = (2.0f64 * 1.5 * (5.0 / 3.0)).powf(1.0 / 3.0);
        assert!((c.r_div.unwrap() - g.powi(4)).abs() < 1e-12);
        assert_eq!(c.sigma_r, Some(1.0));
    }
}
