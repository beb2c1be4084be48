//! Planes to pixels: a window arrives as one plane per channel, and the
//! first convolution reads a pixel's channels together (one block of all
//! 36, or 6 for F-RFCN's frames). Copied one element at a time, with a
//! stride of 36 floats between stores, that gather was about a tenth of
//! a batch-1 pass on AVX2 (`perf record` of `drive bench --model nvidia`);
//! 8x8 register transposes move 64 values in 16 vector loads and stores.

#![allow(unsafe_op_in_unsafe_fn)]

use super::simd::Isa;

/// `dst[px * stride + c] = planes[c][first + px]` for every channel
/// `c < planes.len()` and pixel `px < n` (one image row of every plane).
///
/// # Safety
/// `dst` must be writable at every index above; `isa` must be supported
/// by this CPU.
pub unsafe fn interleave(isa: Isa, planes: &[&[f32]], first: usize, n: usize, dst: *mut f32, stride: usize) {
    assert!(planes.iter().all(|p| p.len() >= first + n), "every plane holds pixels {first}..{}", first + n);
    let src = |c: usize| planes[c].as_ptr().add(first);
    #[cfg(target_arch = "x86_64")]
    if isa != Isa::Portable {
        // Every CPU with AVX-512F the kernels run on has AVX2 as well.
        return avx2::<false>(planes.len(), src, n, dst, stride, &[], &[]);
    }
    let _ = isa;
    scalar::<false>(planes.len(), src, 0, 0, n, dst, stride, &[], &[]);
}

/// [`interleave`] of `plane_c * s[c] + t[c]` (multiplied, then added, as
/// a plain loop rounds it): a BatchNorm applied in the transposes'
/// registers as a convolution loads its input.
///
/// # Safety
/// As [`interleave`].
#[allow(clippy::too_many_arguments)]
pub unsafe fn interleave_affine(isa: Isa, planes: &[&[f32]], first: usize, n: usize, dst: *mut f32, stride: usize, s: &[f32], t: &[f32]) {
    assert!(planes.iter().all(|p| p.len() >= first + n), "every plane holds pixels {first}..{}", first + n);
    assert!(s.len() >= planes.len() && t.len() >= planes.len(), "a scale and shift per plane");
    let src = |c: usize| planes[c].as_ptr().add(first);
    #[cfg(target_arch = "x86_64")]
    if isa != Isa::Portable {
        return avx2::<true>(planes.len(), src, n, dst, stride, s, t);
    }
    let _ = isa;
    scalar::<true>(planes.len(), src, 0, 0, n, dst, stride, s, t);
}

/// [`interleave`] from planes stored one after another in `block`, `plane`
/// floats apart: `dst[px * stride + c] = block[c * plane + px]` for
/// `c < channels`, `px < n`.
///
/// # Safety
/// As [`interleave`].
pub unsafe fn interleave_block(isa: Isa, block: &[f32], plane: usize, channels: usize, n: usize, dst: *mut f32, stride: usize) {
    assert!(n <= plane && block.len() >= channels.saturating_sub(1) * plane + n, "{channels} planes of {n} pixels, {plane} apart");
    let src = |c: usize| block.as_ptr().add(c * plane);
    #[cfg(target_arch = "x86_64")]
    if isa != Isa::Portable {
        return avx2::<false>(channels, src, n, dst, stride, &[], &[]);
    }
    let _ = isa;
    scalar::<false>(channels, src, 0, 0, n, dst, stride, &[], &[]);
}

/// `src`'s even cells into `even`, its odd cells into `odd` (a pixel row
/// split into its two phases). Inlined, so that a caller compiled for AVX2
/// (a `widened!` body, as the pools are) runs the loop at that width.
#[inline(always)]
pub fn split_phases(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    assert!(even.len() == src.len().div_ceil(2) && odd.len() == src.len() / 2, "the phases of {} cells", src.len());
    for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(src.chunks_exact(2)) {
        (*e, *o) = (pair[0], pair[1]);
    }
    if src.len() % 2 == 1 {
        even[src.len() / 2] = src[src.len() - 1];
    }
}

/// [`split_phases`] with AVX2's shuffles where the CPU has them: compiled
/// from the plain loop, the split was 9% of Nvidia*'s batch-1 pass (`perf
/// record` of `drive bench --model nvidia`), more than the transposes after it.
pub fn split_phases_wide(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    assert!(even.len() == src.len().div_ceil(2) && odd.len() == src.len() / 2, "the phases of {} cells", src.len());
    #[cfg(target_arch = "x86_64")]
    if Isa::detected() != Isa::Portable {
        // SAFETY: the CPU has AVX2 (every CPU with AVX-512F the kernels run on has it too).
        return unsafe { split_avx2(src, even, odd) };
    }
    split_phases(src, even, odd)
}

/// Sixteen cells at a time: two loads, two shuffles, two lane permutes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn split_avx2(src: &[f32], even: &mut [f32], odd: &mut [f32]) {
    use std::arch::x86_64::*;
    let n16 = src.len() / 16;
    let (s, e, o) = (src.as_ptr(), even.as_mut_ptr(), odd.as_mut_ptr());
    for i in 0..n16 {
        let (a, b) = (_mm256_loadu_ps(s.add(16 * i)), _mm256_loadu_ps(s.add(16 * i + 8)));
        // Per 128-bit lane: a0 a2 b0 b2 and a1 a3 b1 b3; the 64-bit pairs
        // then go from (a0 a2)(b0 b2)(a4 a6)(b4 b6) to (a0 a2)(a4 a6)(b0 b2)(b4 b6).
        let ev = _mm256_shuffle_ps::<0b10_00_10_00>(a, b);
        let od = _mm256_shuffle_ps::<0b11_01_11_01>(a, b);
        _mm256_storeu_ps(e.add(8 * i), _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(ev))));
        _mm256_storeu_ps(o.add(8 * i), _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(od))));
    }
    split_phases(&src[16 * n16..], &mut even[8 * n16..], &mut odd[8 * n16..]);
}

/// The way back from [`split_phases`]: `even` and `odd` interleaved into
/// `dst` (inlined, as that is).
#[inline(always)]
pub fn merge_phases(even: &[f32], odd: &[f32], dst: &mut [f32]) {
    assert!(even.len() == dst.len().div_ceil(2) && odd.len() == dst.len() / 2, "the phases of {} cells", dst.len());
    for ((e, o), pair) in even.iter().zip(odd).zip(dst.chunks_exact_mut(2)) {
        (pair[0], pair[1]) = (*e, *o);
    }
    if dst.len() % 2 == 1 {
        dst[dst.len() - 1] = even[dst.len() / 2];
    }
}

/// Channels from `c0`, and of the channels below it the pixels from `p0`;
/// with `AFFINE`, each value times `sc[c]` plus `tc[c]`.
#[allow(clippy::too_many_arguments)]
unsafe fn scalar<const AFFINE: bool>(channels: usize, src: impl Fn(usize) -> *const f32, c0: usize, p0: usize, n: usize, dst: *mut f32, stride: usize, sc: &[f32], tc: &[f32]) {
    for c in 0..channels {
        let s = src(c);
        let from = if c < c0 { p0 } else { 0 };
        for px in from..n {
            let v = *s.add(px);
            *dst.add(px * stride + c) = if AFFINE { v * sc[c] + tc[c] } else { v };
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn avx2<const AFFINE: bool>(channels: usize, src: impl Fn(usize) -> *const f32, n: usize, dst: *mut f32, stride: usize, sc: &[f32], tc: &[f32]) {
    use std::arch::x86_64::*;
    let (c8, n8) = (channels / 8 * 8, n / 8 * 8);
    for c0 in (0..c8).step_by(8) {
        let s: [*const f32; 8] = std::array::from_fn(|i| src(c0 + i));
        let mut scale = [_mm256_setzero_ps(); 8];
        let mut shift = [_mm256_setzero_ps(); 8];
        if AFFINE {
            for i in 0..8 {
                scale[i] = _mm256_set1_ps(sc[c0 + i]);
                shift[i] = _mm256_set1_ps(tc[c0 + i]);
            }
        }
        for p0 in (0..n8).step_by(8) {
            // Rows are channels, columns pixels; the transpose makes rows pixels.
            let mut r = [_mm256_setzero_ps(); 8];
            for i in 0..8 {
                r[i] = _mm256_loadu_ps(s[i].add(p0));
                if AFFINE {
                    r[i] = _mm256_add_ps(_mm256_mul_ps(r[i], scale[i]), shift[i]);
                }
            }
            let out = transpose8(r);
            for (i, v) in out.into_iter().enumerate() {
                _mm256_storeu_ps(dst.add((p0 + i) * stride + c0), v);
            }
        }
    }
    scalar::<AFFINE>(channels, src, c8, n8, n, dst, stride, sc, tc);
}

/// The 8x8 transpose of `r` (row i, lane j to row j, lane i).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn transpose8(r: [std::arch::x86_64::__m256; 8]) -> [std::arch::x86_64::__m256; 8] {
    use std::arch::x86_64::*;
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

/// The way back, pixels to planes: `planes(c)[px] = src[px * stride + c]`
/// for every channel `c < channels` and pixel `px < n`, where `planes(c)`
/// points at channel `c`'s row. A layer's output leaves the kernels' layout
/// this way for burn's NCHW tensors (training).
///
/// # Safety
/// `src` must be readable at every index above, each `planes(c)` writable
/// for `n` floats; `isa` must be supported by this CPU.
pub unsafe fn deinterleave(isa: Isa, src: *const f32, stride: usize, channels: usize, n: usize, planes: impl Fn(usize) -> *mut f32) {
    #[cfg(target_arch = "x86_64")]
    if isa != Isa::Portable {
        return deinterleave_avx2(src, stride, channels, n, planes);
    }
    let _ = isa;
    deinterleave_scalar(src, stride, channels, 0, 0, n, planes);
}

/// Channels from `c0`, and of the channels below it the pixels from `p0`.
unsafe fn deinterleave_scalar(src: *const f32, stride: usize, channels: usize, c0: usize, p0: usize, n: usize, planes: impl Fn(usize) -> *mut f32) {
    for c in 0..channels {
        let d = planes(c);
        let from = if c < c0 { p0 } else { 0 };
        for px in from..n {
            *d.add(px) = *src.add(px * stride + c);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn deinterleave_avx2(src: *const f32, stride: usize, channels: usize, n: usize, planes: impl Fn(usize) -> *mut f32) {
    use std::arch::x86_64::*;
    let (c8, n8) = (channels / 8 * 8, n / 8 * 8);
    for c0 in (0..c8).step_by(8) {
        let d: [*mut f32; 8] = std::array::from_fn(|i| planes(c0 + i));
        for p0 in (0..n8).step_by(8) {
            // Rows are pixels, columns channels; the transpose makes rows channels.
            let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add((p0 + i) * stride + c0)));
            for (i, v) in transpose8(r).into_iter().enumerate() {
                _mm256_storeu_ps(d[i].add(p0), v);
            }
        }
    }
    deinterleave_scalar(src, stride, channels, c8, n8, n, planes);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_isa_interleaves_as_the_plain_loop_does() {
        for isa in Isa::available() {
            for (channels, n, stride, first) in [(36, 168, 36, 0), (6, 168, 8, 3), (12, 13, 16, 0), (5, 7, 5, 2), (17, 9, 20, 9), (8, 8, 8, 0)] {
                let planes: Vec<Vec<f32>> = (0..channels).map(|c| (0..first + n).map(|p| (c * 1000 + p) as f32).collect()).collect();
                let refs: Vec<&[f32]> = planes.iter().map(|p| p.as_slice()).collect();
                let mut got = vec![-1f32; n * stride];
                unsafe { interleave(isa, &refs, first, n, got.as_mut_ptr(), stride) };
                for px in 0..n {
                    for l in 0..stride {
                        let want = if l < channels { (l * 1000 + first + px) as f32 } else { -1.0 };
                        assert_eq!(got[px * stride + l], want, "{isa:?} {channels} channels, {n} pixels: pixel {px} lane {l}");
                    }
                }
                // The same planes one after another, from pixel `first`.
                let block: Vec<f32> = planes.iter().flatten().copied().collect();
                let mut from_block = vec![-1f32; n * stride];
                unsafe { interleave_block(isa, &block[first..], first + n, channels, n, from_block.as_mut_ptr(), stride) };
                assert_eq!(from_block, got, "{isa:?} {channels} channels, {n} pixels: from a block");
                // With a scale and shift per channel: the plain loop's `v * s + t`, to the bit.
                let (sc, tc): (Vec<f32>, Vec<f32>) = (0..channels).map(|c| (0.3 + c as f32 * 0.01, -1.7 + c as f32 * 0.1)).unzip();
                let mut moved = vec![-1f32; n * stride];
                unsafe { interleave_affine(isa, &refs, first, n, moved.as_mut_ptr(), stride, &sc, &tc) };
                for (i, (m, g)) in moved.iter().zip(&got).enumerate() {
                    let l = i % stride;
                    let want = if l < channels { g * sc[l] + tc[l] } else { -1.0 };
                    assert_eq!(m.to_bits(), want.to_bits(), "{isa:?} {channels} channels, {n} pixels: affine at {i}");
                }
            }
        }
    }

    #[test]
    fn the_wide_split_is_the_plain_one() {
        for w in [0usize, 1, 15, 16, 17, 31, 32, 33, 168, 169] {
            let row: Vec<f32> = (0..w).map(|v| v as f32 * 0.5 - 3.0).collect();
            let (mut even, mut odd) = (vec![0f32; w.div_ceil(2)], vec![0f32; w / 2]);
            split_phases(&row, &mut even, &mut odd);
            let (mut e2, mut o2) = (vec![-1f32; w.div_ceil(2)], vec![-1f32; w / 2]);
            split_phases_wide(&row, &mut e2, &mut o2);
            assert_eq!((e2, o2), (even, odd), "{w} cells");
        }
    }

    #[test]
    fn merging_the_phases_undoes_splitting_them() {
        for w in [0usize, 1, 2, 7, 8, 168] {
            let row: Vec<f32> = (0..w).map(|v| v as f32).collect();
            let (mut even, mut odd) = (vec![0f32; w.div_ceil(2)], vec![0f32; w / 2]);
            split_phases(&row, &mut even, &mut odd);
            assert!(even.iter().enumerate().all(|(j, v)| *v == (2 * j) as f32) && odd.iter().enumerate().all(|(j, v)| *v == (2 * j + 1) as f32), "{w}");
            let mut back = vec![-1f32; w];
            merge_phases(&even, &odd, &mut back);
            assert_eq!(back, row, "{w}");
        }
    }

    #[test]
    fn every_isa_deinterleaves_as_the_plain_loop_does() {
        for isa in Isa::available() {
            for (channels, n, stride) in [(8, 168, 8), (16, 24, 16), (5, 19, 8), (13, 17, 16), (8, 8, 8)] {
                let src: Vec<f32> = (0..n * stride).map(|v| v as f32).collect();
                let mut got = vec![vec![-1f32; n + 3]; channels];
                let rows: Vec<usize> = got.iter_mut().map(|r| r.as_mut_ptr() as usize).collect();
                unsafe { deinterleave(isa, src.as_ptr(), stride, channels, n, |c| rows[c] as *mut f32) };
                for (c, row) in got.iter().enumerate() {
                    let want: Vec<f32> = (0..n + 3).map(|px| if px < n { src[px * stride + c] } else { -1.0 }).collect();
                    assert_eq!(row, &want, "{isa:?} {channels} channels, {n} pixels, stride {stride}: channel {c}");
                }
            }
        }
    }
}
