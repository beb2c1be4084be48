//! Fast CPU kernels for the nets' layers: f32 slices in, f32 slices out,
//! no burn types. Written once over the [`simd::Simd`] trait and compiled
//! for AVX-512, AVX2 and portable Rust, chosen at run time
//! ([`simd::Isa::detect`]). The inference plan (`crate::plan`) runs the
//! nets on them.

/// A function of plain loops, compiled twice: for AVX2 where the CPU has
/// it (the loops then vectorise 8 wide) and for the baseline (SSE2's 4).
/// The operations are the same, so the results are the same bits; Rust
/// never fuses a multiply and an add into an FMA on its own.
macro_rules! widened {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) $body:block) => {
        widened! { $(#[$m])* $vis fn $name($($a: $t),*) -> () $body }
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty $body:block) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) -> $r {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body($($a: $t),*) -> $r $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide($($a: $t),*) -> $r {
                    body($($a),*)
                }
                if matches!($crate::kernels::simd::Isa::detected(), $crate::kernels::simd::Isa::Avx2 | $crate::kernels::simd::Isa::Avx512) {
                    // SAFETY: the CPU has AVX2.
                    return unsafe { wide($($a),*) };
                }
            }
            body($($a),*)
        }
    };
}

pub mod conv;
pub mod conv_grad;
pub mod dropout;
pub mod interleave;
pub mod layout;
pub mod lstm;
pub mod norm;
pub mod peak;
pub mod pool;
pub mod simd;
pub mod winograd;
pub mod winograd_wgrad;

pub use conv::{Act, ConvIo, ConvShape, PackedConv};
pub use layout::{Block, Layout};
pub use pool::{Pool, PoolKind};
pub use simd::Isa;
pub use winograd::WinoConv;

/// A vector of `n` floats that `fill` writes whole, without zeroing it
/// first: zeroing outputs that a kernel overwrites (what `vec![0f32; n]`
/// costs once the allocator reuses freed memory) was 6% of an FCN
/// training step. `fill` sees the memory as `MaybeUninit`, so nothing
/// reads it before it is written.
///
/// # Safety
/// `fill` must write every element.
pub unsafe fn written_vec(n: usize, fill: impl FnOnce(&mut [std::mem::MaybeUninit<f32>])) -> Vec<f32> {
    let mut v = Vec::with_capacity(n);
    fill(&mut v.spare_capacity_mut()[..n]);
    // SAFETY: the capacity is `n`, and the caller's `fill` wrote all of it.
    unsafe { v.set_len(n) };
    v
}
