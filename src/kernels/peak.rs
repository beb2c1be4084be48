//! This CPU's multiply-add peak, measured rather than assumed: the same
//! machine type ran at 4x different speeds within days here, and a
//! constant from a data sheet would say nothing about the core a benchmark
//! actually got. Each thread runs independent fused multiply-adds on
//! enough vector registers to hide the FMA latency (12 chains), which is
//! what any kernel's inner loop can at best reach.

#![allow(unsafe_op_in_unsafe_fn)]

use std::time::Instant;

use super::simd::Isa;

/// Multiply-adds (one FMA lane = one MAC) per second.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct Peak {
    pub isa: &'static str,
    pub threads: usize,
    /// Per thread alone, and all threads at once (GMAC/s).
    pub gmacs_one: f64,
    pub gmacs_all: f64,
    /// Memory bandwidth, one thread alone and all at once (GB/s, [`bandwidth`]).
    pub gbs_one: f64,
    pub gbs_all: f64,
}

const CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_avx512(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(0.0); CHAINS];
    let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for v in acc {
        s = _mm512_add_ps(s, v);
    }
    _mm512_reduce_add_ps(s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_avx2(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_set1_ps(0.0); CHAINS];
    let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut out = [0f32; 8];
    let mut s = _mm256_setzero_ps();
    for v in acc {
        s = _mm256_add_ps(s, v);
    }
    _mm256_storeu_ps(out.as_mut_ptr(), s);
    out.iter().sum()
}

fn fma_portable(iters: usize) -> f32 {
    let mut acc = [[0f32; 8]; CHAINS];
    for _ in 0..iters {
        for v in acc.iter_mut() {
            for x in v.iter_mut() {
                *x = x.mul_add(0.999_999, 1e-7);
            }
        }
    }
    acc.iter().flatten().sum()
}

/// Multiply-adds that `iters` rounds of [`run`] perform.
fn macs(isa: Isa, iters: usize) -> f64 {
    (iters * CHAINS * isa.lanes()) as f64
}

fn run(isa: Isa, iters: usize) -> f32 {
    match isa {
        // SAFETY: `isa` is one this CPU has (Isa::detect or lower).
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { fma_avx512(iters) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { fma_avx2(iters) },
        _ => fma_portable(iters),
    }
}

/// GMAC/s of one thread: the best of `rounds` timed rounds of about `secs` each.
fn one(isa: Isa, secs: f64, rounds: usize) -> f64 {
    let mut iters = 1 << 16;
    loop {
        let t = Instant::now();
        std::hint::black_box(run(isa, iters));
        if t.elapsed().as_secs_f64() > secs / 4.0 || iters > 1 << 30 {
            break;
        }
        iters *= 2;
    }
    (0..rounds.max(1))
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(run(isa, iters));
            macs(isa, iters) / t.elapsed().as_secs_f64() / 1e9
        })
        .fold(0.0, f64::max)
}

/// The peak on `isa`, one thread alone and `threads` at once (best of 5
/// rounds of ~0.1 s), and the memory bandwidth beside it.
pub fn measure(isa: Isa, threads: usize) -> Peak {
    let gmacs_one = one(isa, 0.1, 5);
    let threads = threads.max(1);
    let gmacs_all = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads).map(|_| s.spawn(move || one(isa, 0.1, 5))).collect();
        hs.into_iter().map(|h| h.join().expect("peak thread")).sum()
    });
    let gbs_one = bandwidth(1, 10);
    let gbs_all = if threads == 1 { gbs_one } else { bandwidth(threads, 10) };
    Peak { isa: isa.name(), threads, gmacs_one, gmacs_all, gbs_one, gbs_all }
}

/// Floats per thread in each of the bandwidth pass's two buffers: 64 MB,
/// far past any cache these machines have (32 MB of L3 on the EPYCs), as
/// F-RFCN's full-resolution activations (100-200 MB a layer) are.
const STREAM_FLOATS: usize = 16 << 20;

/// `y = a x + b`, the pass BatchNorm's normalisation, dropout and the
/// activation derivatives make: one read and one write per float.
fn affine_pass(y: &mut [f32], x: &[f32], a: f32, b: f32) {
    for (o, v) in y.iter_mut().zip(x) {
        *o = v * a + b;
    }
}

/// Memory bandwidth of `threads` threads at once (GB/s, bytes read plus
/// bytes written, the best of `rounds`): each thread runs
/// [`affine_pass`] over its own two buffers. It is the yardstick for the
/// operations that do next to no arithmetic per float (BatchNorm, pooling,
/// dropout, layout conversions), whose time is set by the bytes they move,
/// as [`measure`]'s is for the multiply-adds of the convolutions.
pub fn bandwidth(threads: usize, rounds: usize) -> f64 {
    let threads = threads.max(1);
    let barrier = std::sync::Barrier::new(threads);
    let bytes = (2 * STREAM_FLOATS * std::mem::size_of::<f32>()) as f64;
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let x: Vec<f32> = (0..STREAM_FLOATS).map(|i| (i % 1024) as f32).collect();
                    let mut y = vec![0f32; STREAM_FLOATS];
                    affine_pass(&mut y, &x, 0.5, 1.0);
                    (0..rounds.max(1))
                        .map(|r| {
                            barrier.wait();
                            let t = Instant::now();
                            affine_pass(&mut y, std::hint::black_box(&x), 0.5 + r as f32, 1.0);
                            std::hint::black_box(&y);
                            t.elapsed().as_secs_f64()
                        })
                        .collect::<Vec<f64>>()
                })
            })
            .collect();
        let times: Vec<Vec<f64>> = hs.into_iter().map(|h| h.join().expect("bandwidth thread")).collect();
        // A round's rate: all threads' bytes over the slowest thread's time.
        (0..rounds.max(1))
            .map(|r| threads as f64 * bytes / times.iter().map(|t| t[r]).fold(0.0, f64::max) / 1e9)
            .fold(0.0, f64::max)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_isa_computes_the_same_chain_and_the_peak_is_positive() {
        // The chains converge to the same fixed point whatever the width: x = a x + b.
        let want = fma_portable(1000) / (8 * CHAINS) as f32;
        for isa in [Isa::detect(), Isa::Portable] {
            let got = run(isa, 1000) / (isa.lanes() * CHAINS) as f32;
            assert!((got - want).abs() < 1e-5 * want.abs().max(1e-6), "{isa:?}: {got} vs {want}");
        }
        let p = measure(Isa::detect(), 1);
        assert!(p.gmacs_one > 0.1 && p.gmacs_all > 0.1, "{p:?}");
    }

    #[test]
    fn the_bandwidth_pass_computes_its_affine_map_and_is_positive() {
        let x = [1.0f32, 2.0, -4.0];
        let mut y = [0f32; 3];
        affine_pass(&mut y, &x, 0.5, 1.0);
        assert_eq!(y, [1.5, 2.0, -1.0]);
        let gbs = bandwidth(2, 1);
        assert!(gbs > 0.1 && gbs.is_finite(), "{gbs}");
    }
}
