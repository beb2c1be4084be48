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

/// [`kept`]'s test in integers: for `m < 2^53`, `m * 2^-53 < keep` exactly
/// when `m < ceil(keep * 2^53)` (scaling by a power of two is exact).
#[inline]
fn threshold(keep: f64) -> u64 {
    (keep.clamp(0.0, 1.0) * (1u64 << 53) as f64).ceil() as u64
}

/// Elements per parallel work item: enough to hide the scheduling, few
/// enough to spread a batch's tensors over the threads.
const CHUNK: usize = 1 << 14;

/// `x * mask / keep`, the mask shared by runs of `group` consecutive elements.
pub fn apply(x: &[f32], keep: f64, seed: u64, group: usize) -> Vec<f32> {
    let group = group.max(1);
    let scale = (1.0 / keep) as f32;
    let t = threshold(keep);
    let fill = |y: &mut [std::mem::MaybeUninit<f32>]| {
        y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).enumerate().for_each(|(c, (o, i))| {
            let start = c * CHUNK;
            if group == 1 {
                for (j, (o, v)) in o.iter_mut().zip(i).enumerate() {
                    let on = (splitmix(seed ^ splitmix((start + j) as u64)) >> 11) < t;
                    o.write(if on { v * scale } else { 0.0 });
                }
            } else {
                // Runs of one unit: where a run crosses the chunk's edges, both chunks hash it.
                let mut j = 0;
                while j < o.len() {
                    let u = (start + j) / group;
                    let end = ((u + 1) * group - start).min(o.len());
                    let m = if (splitmix(seed ^ splitmix(u as u64)) >> 11) < t { scale } else { 0.0 };
                    for (o, v) in o[j..end].iter_mut().zip(&i[j..end]) {
                        o.write(v * m);
                    }
                    j = end;
                }
            }
        });
    };
    // SAFETY: the chunks cover the output, and each writes all of its elements.
    unsafe { super::written_vec(x.len(), fill) }
}

/// The gradient of [`apply`] given its output `y`: the same mask on `dy`.
/// A non-zero output was kept (a dropped one is exactly 0, and scaling by
/// `1 / keep > 1` sends no non-zero input to 0), so only the zeros, mostly
/// the dropped units, hash their mask again: the mask stays bit for bit
/// [`apply`]'s at a fraction of its hashing.
pub fn backward(y: &[f32], dy: &[f32], keep: f64, seed: u64, group: usize) -> Vec<f32> {
    if group > 1 {
        return apply(dy, keep, seed, group);
    }
    let scale = (1.0 / keep) as f32;
    let t = threshold(keep);
    let fill = |dx: &mut [std::mem::MaybeUninit<f32>]| {
        dx.par_chunks_mut(CHUNK).zip(y.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK))).enumerate().for_each(|(c, (o, (yc, gc)))| {
            let start = c * CHUNK;
            for (j, ((o, yv), g)) in o.iter_mut().zip(yc).zip(gc).enumerate() {
                let on = *yv != 0.0 || (splitmix(seed ^ splitmix((start + j) as u64)) >> 11) < t;
                o.write(if on { g * scale } else { 0.0 });
            }
        });
    };
    // SAFETY: the chunks cover the output, and each writes all of its elements.
    unsafe { super::written_vec(dy.len(), fill) }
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

    #[test]
    fn the_backward_pass_applies_the_forward_mask() {
        // Inputs with exact zeros (kept zeros must still pass their gradient), across work items.
        for (n, group, keep) in [(2 * CHUNK + 9, 1, 0.9), (CHUNK + 5, 1, 0.5), (3000, 10, 0.5)] {
            let x: Vec<f32> = (0..n).map(|i| if i % 7 == 0 { 0.0 } else { (i % 13) as f32 - 6.5 }).collect();
            let dy: Vec<f32> = (0..n).map(|i| 1.0 + (i % 5) as f32).collect();
            let y = apply(&x, keep, 21, group);
            assert_eq!(backward(&y, &dy, keep, 21, group), apply(&dy, keep, 21, group), "n {n}, group {group}, keep {keep}");
        }
    }

    #[test]
    fn chunked_masks_equal_the_per_unit_rule() {
        // Groups that straddle work items, odd lengths, and the integer threshold against `kept`.
        for (n, group, keep) in [(3 * CHUNK + 5, 1, 0.9), (2 * CHUNK + 77, 1000, 0.5), (CHUNK + 3, 7, 0.3), (10, 1, 1.0)] {
            let x: Vec<f32> = (0..n).map(|i| 1.0 + i as f32 * 1e-3).collect();
            let y = apply(&x, keep, 11, group);
            let scale = (1.0 / keep) as f32;
            for i in 0..n {
                let want = if kept(11, (i / group) as u64, keep) { x[i] * scale } else { 0.0 };
                assert_eq!(y[i], want, "element {i} of {n}, group {group}, keep {keep}");
            }
        }
        for keep in [0.0, 1e-9, 0.1, 0.5, 0.75, 0.9, 1.0 - 1e-12, 1.0] {
            for m in [0u64, 1, (1 << 52) - 1, 1 << 52, (1 << 53) - 1] {
                assert_eq!(m < threshold(keep), (m as f64 * (1.0 / (1u64 << 53) as f64)) < keep, "m {m}, keep {keep}");
            }
        }
    }
}
