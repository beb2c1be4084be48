//! One vector type per instruction set behind one trait, so each kernel is
//! written once (generic over [`Simd`], `#[inline(always)]`) and compiled
//! three times: inside an `avx512f` function, inside an `avx2,fma` function,
//! and as portable code. [`Isa::detect`] picks one at run time.

#![allow(unsafe_op_in_unsafe_fn)]

/// Runs `$body::<V, NB, P>(args)` for `isa` and a `(NB, P)` register tile
/// chosen at run time: generates the body's per-ISA entry points, each
/// compiled with its ISA's target features so that the generic body
/// inlines into AVX code, and the match over the tiles compiled for each
/// ISA (a tile outside the lists panics, naming it). One macro for the
/// direct and the Winograd convolutions.
macro_rules! run_tile {
    (@match $isa:ident, $tile:ident, $f:ident, $v:ident, $args:tt, [$(($n:literal, $p:literal)),*]) => {
        match $tile {
            $(($n, $p) => $f::<$crate::kernels::simd::$v, $n, $p> $args,)*
            other => panic!("tile {other:?} is not compiled for {:?}", $isa),
        }
    };
    (
        $isa:expr, $tile:expr, $body:ident($($arg:ident: $ty:ty = $val:expr),* $(,)?),
        avx512: [$(($n5:literal, $p5:literal)),* $(,)?],
        avx2: [$(($n2:literal, $p2:literal)),* $(,)?] $(,)?
    ) => {{
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        unsafe fn on_avx512<V: $crate::kernels::simd::Simd, const NB: usize, const P: usize>($($arg: $ty),*) {
            unsafe { $body::<V, NB, P>($($arg),*) }
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn on_avx2<V: $crate::kernels::simd::Simd, const NB: usize, const P: usize>($($arg: $ty),*) {
            unsafe { $body::<V, NB, P>($($arg),*) }
        }
        unsafe fn on_portable<V: $crate::kernels::simd::Simd, const NB: usize, const P: usize>($($arg: $ty),*) {
            unsafe { $body::<V, NB, P>($($arg),*) }
        }
        let (isa, tile) = ($isa, $tile);
        match isa {
            #[cfg(target_arch = "x86_64")]
            $crate::kernels::simd::Isa::Avx512 => $crate::kernels::simd::run_tile!(@match isa, tile, on_avx512, Avx512, ($($val),*), [$(($n5, $p5)),*]),
            #[cfg(target_arch = "x86_64")]
            $crate::kernels::simd::Isa::Avx2 => $crate::kernels::simd::run_tile!(@match isa, tile, on_avx2, Avx2, ($($val),*), [$(($n2, $p2)),*]),
            _ => $crate::kernels::simd::run_tile!(@match isa, tile, on_portable, Portable, ($($val),*), [$(($n2, $p2)),*]),
        }
    }};
}
pub(crate) use run_tile;

/// `pub fn tile_shapes(isa)` from the same lists `run_tile!` is given, so
/// a kernel names its compiled tiles once: the kernel's own list macro
/// hands them to both (`conv_tiles!(tile_lists { .. })` and
/// `conv_tiles!(run_tile { .. })`).
macro_rules! tile_lists {
    (
        $(#[$meta:meta])*
        avx512: [$(($n5:literal, $p5:literal)),* $(,)?],
        avx2: [$(($n2:literal, $p2:literal)),* $(,)?] $(,)?
    ) => {
        $(#[$meta])*
        pub fn tile_shapes(isa: $crate::kernels::simd::Isa) -> &'static [(usize, usize)] {
            match isa {
                $crate::kernels::simd::Isa::Avx512 => &[$(($n5, $p5)),*],
                $crate::kernels::simd::Isa::Avx2 | $crate::kernels::simd::Isa::Portable => &[$(($n2, $p2)),*],
            }
        }
    };
}
pub(crate) use tile_lists;

/// The instruction set the kernels run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// 16 lanes (x86-64 with AVX-512F).
    Avx512,
    /// 8 lanes (x86-64 with AVX2 and FMA).
    Avx2,
    /// 8 lanes of plain Rust: any CPU.
    Portable,
}

impl Isa {
    /// The best this CPU has; `DRIVE_ISA=avx2|portable` forces a lower one
    /// (to test the fallbacks on a machine that has more).
    pub fn detect() -> Self {
        let best = Self::best();
        match std::env::var("DRIVE_ISA").as_deref() {
            Ok("portable") => Isa::Portable,
            Ok("avx2") if best != Isa::Portable => Isa::Avx2,
            _ => best,
        }
    }

    /// [`Isa::detect`], once per process: for code that asks per image.
    pub fn detected() -> Self {
        static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *ISA.get_or_init(Isa::detect)
    }

    fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// Every instruction set this CPU can run, lowest first (the tests run each).
    pub fn available() -> Vec<Isa> {
        #[allow(unused_mut)]
        let mut v = vec![Isa::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                v.push(Isa::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                v.push(Isa::Avx512);
            }
        }
        v
    }

    /// Lanes per vector, which is also the channel block of the activations.
    pub fn lanes(self) -> usize {
        match self {
            Isa::Avx512 => 16,
            Isa::Avx2 | Isa::Portable => 8,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Portable => "portable",
        }
    }
}

/// A vector of `L` f32 lanes. Every method is `unsafe`: pointers must be
/// valid for `L` floats, and the instruction set must be present (the
/// per-ISA entry points guarantee it). That is every method's `# Safety`.
#[allow(clippy::missing_safety_doc)]
pub trait Simd: Copy {
    const L: usize;
    unsafe fn zero() -> Self;
    unsafe fn splat(v: f32) -> Self;
    unsafe fn load(p: *const f32) -> Self;
    unsafe fn store(self, p: *mut f32);
    /// `a * b + c`.
    unsafe fn fma(a: Self, b: Self, c: Self) -> Self;
    unsafe fn add(a: Self, b: Self) -> Self;
    unsafe fn sub(a: Self, b: Self) -> Self;
    unsafe fn mul(a: Self, b: Self) -> Self;
    unsafe fn div(a: Self, b: Self) -> Self;
    unsafe fn max(a: Self, b: Self) -> Self;
    unsafe fn min(a: Self, b: Self) -> Self;
    /// Round to the nearest integer (ties to even).
    unsafe fn round(a: Self) -> Self;
    /// `a * 2^n` for integral `n` in [-126, 127].
    unsafe fn scale2(a: Self, n: Self) -> Self;
    /// Lane-wise `if mask > 0 { a } else { b }` with `mask` compared to 0.
    unsafe fn select_pos(mask: Self, a: Self, b: Self) -> Self;

    /// e^x, relative error about 2e-7 over the range the nets meet; inputs
    /// are clamped to [-87, 88] so the result never overflows.
    #[inline(always)]
    unsafe fn exp(x: Self) -> Self {
        let x = Self::min(Self::max(x, Self::splat(-87.0)), Self::splat(88.0));
        // x = n ln2 + r, |r| <= ln2 / 2; ln2 split in two for an exact n ln2.
        let n = Self::round(Self::mul(x, Self::splat(std::f32::consts::LOG2_E)));
        let r = Self::fma(n, Self::splat(-0.693_145_75), x);
        let r = Self::fma(n, Self::splat(-1.428_606_8e-6), r);
        // exp(r) by its Taylor series to r^7 (Horner).
        let mut p = Self::splat(1.0 / 5040.0);
        for c in [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
            p = Self::fma(p, r, Self::splat(c));
        }
        Self::scale2(p, n)
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::Simd;

    #[derive(Clone, Copy)]
    pub struct Avx512(__m512);

    impl Simd for Avx512 {
        const L: usize = 16;
        #[inline(always)]
        unsafe fn zero() -> Self {
            Self(_mm512_setzero_ps())
        }
        #[inline(always)]
        unsafe fn splat(v: f32) -> Self {
            Self(_mm512_set1_ps(v))
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            Self(_mm512_loadu_ps(p))
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            _mm512_storeu_ps(p, self.0)
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            Self(_mm512_fmadd_ps(a.0, b.0, c.0))
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Self(_mm512_add_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn sub(a: Self, b: Self) -> Self {
            Self(_mm512_sub_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn mul(a: Self, b: Self) -> Self {
            Self(_mm512_mul_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn div(a: Self, b: Self) -> Self {
            Self(_mm512_div_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn max(a: Self, b: Self) -> Self {
            Self(_mm512_max_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn min(a: Self, b: Self) -> Self {
            Self(_mm512_min_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn round(a: Self) -> Self {
            Self(_mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a.0))
        }
        #[inline(always)]
        unsafe fn scale2(a: Self, n: Self) -> Self {
            Self(_mm512_scalef_ps(a.0, n.0))
        }
        #[inline(always)]
        unsafe fn select_pos(mask: Self, a: Self, b: Self) -> Self {
            let m = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(mask.0, _mm512_setzero_ps());
            Self(_mm512_mask_blend_ps(m, b.0, a.0))
        }
    }

    #[derive(Clone, Copy)]
    pub struct Avx2(__m256);

    impl Simd for Avx2 {
        const L: usize = 8;
        #[inline(always)]
        unsafe fn zero() -> Self {
            Self(_mm256_setzero_ps())
        }
        #[inline(always)]
        unsafe fn splat(v: f32) -> Self {
            Self(_mm256_set1_ps(v))
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            Self(_mm256_loadu_ps(p))
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            _mm256_storeu_ps(p, self.0)
        }
        #[inline(always)]
        unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
            Self(_mm256_fmadd_ps(a.0, b.0, c.0))
        }
        #[inline(always)]
        unsafe fn add(a: Self, b: Self) -> Self {
            Self(_mm256_add_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn sub(a: Self, b: Self) -> Self {
            Self(_mm256_sub_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn mul(a: Self, b: Self) -> Self {
            Self(_mm256_mul_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn div(a: Self, b: Self) -> Self {
            Self(_mm256_div_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn max(a: Self, b: Self) -> Self {
            Self(_mm256_max_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn min(a: Self, b: Self) -> Self {
            Self(_mm256_min_ps(a.0, b.0))
        }
        #[inline(always)]
        unsafe fn round(a: Self) -> Self {
            Self(_mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a.0))
        }
        #[inline(always)]
        unsafe fn scale2(a: Self, n: Self) -> Self {
            // 2^n built in the exponent bits.
            let e = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n.0), _mm256_set1_epi32(127)));
            Self(_mm256_mul_ps(a.0, _mm256_castsi256_ps(e)))
        }
        #[inline(always)]
        unsafe fn select_pos(mask: Self, a: Self, b: Self) -> Self {
            let m = _mm256_cmp_ps::<_CMP_GT_OQ>(mask.0, _mm256_setzero_ps());
            Self(_mm256_blendv_ps(b.0, a.0, m))
        }
    }
}

/// Eight lanes of plain Rust, for CPUs without AVX2 and as the reference
/// the vector versions are tested against.
#[derive(Clone, Copy)]
pub struct Portable([f32; 8]);

impl Portable {
    #[inline(always)]
    fn map2(a: Self, b: Self, f: impl Fn(f32, f32) -> f32) -> Self {
        Self(std::array::from_fn(|i| f(a.0[i], b.0[i])))
    }
}

impl Simd for Portable {
    const L: usize = 8;
    #[inline(always)]
    unsafe fn zero() -> Self {
        Self([0.0; 8])
    }
    #[inline(always)]
    unsafe fn splat(v: f32) -> Self {
        Self([v; 8])
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        Self(std::ptr::read_unaligned(p as *const [f32; 8]))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        std::ptr::write_unaligned(p as *mut [f32; 8], self.0)
    }
    #[inline(always)]
    unsafe fn fma(a: Self, b: Self, c: Self) -> Self {
        Self(std::array::from_fn(|i| a.0[i].mul_add(b.0[i], c.0[i])))
    }
    #[inline(always)]
    unsafe fn add(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x + y)
    }
    #[inline(always)]
    unsafe fn sub(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x - y)
    }
    #[inline(always)]
    unsafe fn mul(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x * y)
    }
    #[inline(always)]
    unsafe fn div(a: Self, b: Self) -> Self {
        Self::map2(a, b, |x, y| x / y)
    }
    #[inline(always)]
    unsafe fn max(a: Self, b: Self) -> Self {
        Self::map2(a, b, f32::max)
    }
    #[inline(always)]
    unsafe fn min(a: Self, b: Self) -> Self {
        Self::map2(a, b, f32::min)
    }
    #[inline(always)]
    unsafe fn round(a: Self) -> Self {
        Self(a.0.map(f32::round_ties_even))
    }
    #[inline(always)]
    unsafe fn scale2(a: Self, n: Self) -> Self {
        Self::map2(a, n, |x, e| x * f32::from_bits(((e as i32 + 127) as u32) << 23))
    }
    #[inline(always)]
    unsafe fn select_pos(mask: Self, a: Self, b: Self) -> Self {
        Self(std::array::from_fn(|i| if mask.0[i] > 0.0 { a.0[i] } else { b.0[i] }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[inline(always)]
    unsafe fn exp_error<V: Simd>() -> f32 {
        let mut worst = 0f32;
        let mut x = -87.0f32;
        while x < 88.0 {
            let mut out = vec![0f32; V::L];
            V::exp(V::splat(x)).store(out.as_mut_ptr());
            let want = (x as f64).exp();
            worst = worst.max(((out[0] as f64 - want) / want).abs() as f32);
            x += 0.0137;
        }
        worst
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn exp_error_avx2() -> f32 {
        exp_error::<Avx2>()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn exp_error_avx512() -> f32 {
        exp_error::<Avx512>()
    }

    #[test]
    fn exp_is_accurate_on_every_isa() {
        assert!(unsafe { exp_error::<Portable>() } < 1e-6);
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                assert!(unsafe { exp_error_avx2() } < 1e-6);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                assert!(unsafe { exp_error_avx512() } < 1e-6);
            }
        }
    }
}
