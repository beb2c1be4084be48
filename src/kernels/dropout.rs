//! Dropout masks from a counter-based hash: the mask of element `i` is a
//! function of `(seed, i / group)` alone, so the forward and backward
//! passes regenerate the same mask and nothing is stored between them, and
//! any split of the work over threads gives the same mask.

use rayon::prelude::*;

use crate::facts::splitmix;

/// Whether unit `u` (an element, or a channel when `group` elements share it) is kept.
#[inline]
pub fn kept(seed: u64, u: u64, keep: f64) -> bool {
    // The top 53 bits as a uniform number in [0, 1).
    ((splitmix(seed ^ splitmix(u)) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) < keep
}

/// `x * mask / keep`, the mask shared by runs of `group` consecutive elements.
pub fn apply(x: &[f32], keep: f64, seed: u64, group: usize) -> Vec<f32> {
    let group = group.max(1);
    let scale = (1.0 / keep) as f32;
    let mut y = vec![0f32; x.len()];
    y.par_chunks_mut(group).zip(x.par_chunks(group)).enumerate().for_each(|(u, (o, i))| {
        if kept(seed, u as u64, keep) {
            for (o, v) in o.iter_mut().zip(i) {
                *o = v * scale;
            }
        }
    });
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masks_keep_the_right_share_and_repeat_for_a_seed() {
        let x = vec![1f32; 100_000];
        let y = apply(&x, 0.9, 7, 1);
        let kept_share = y.iter().filter(|v| **v > 0.0).count() as f64 / x.len() as f64;
        assert!((kept_share - 0.9).abs() < 0.005, "{kept_share}");
        assert!(y.iter().all(|v| *v == 0.0 || (*v - 1.0 / 0.9).abs() < 1e-6));
        assert_eq!(y, apply(&x, 0.9, 7, 1), "same seed, same mask");
        assert_ne!(y, apply(&x, 0.9, 8, 1), "another seed, another mask");
        // Channel masks: whole groups kept or dropped.
        let z = apply(&x, 0.5, 3, 100);
        assert!(z.chunks(100).all(|c| c.iter().all(|v| *v == c[0])));
    }
}
