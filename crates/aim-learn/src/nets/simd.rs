//! Run-time dispatch of plain Rust kernels to AVX-512 / AVX2 code paths.
//!
//! Kernels are written as ordinary loops over fixed-width lane arrays, which LLVM vectorises;
//! [`multiversion!`] compiles each one three times (AVX-512F, AVX2+FMA, baseline) and picks the
//! best the CPU has. No `mul_add` is used, so every path computes the same rounded results.

// Kernels index several arrays with the same loop counter; iterators would hide that.
#![allow(clippy::needless_range_loop)]

use std::sync::atomic::{AtomicU8, Ordering};

static LEVEL: AtomicU8 = AtomicU8::new(0);

/// 4: AVX-512F, 3: AVX2 + FMA, 1: baseline x86-64 / other architectures.
#[inline]
pub(crate) fn level() -> u8 {
    let l = LEVEL.load(Ordering::Relaxed);
    if l != 0 {
        return l;
    }
    let l = detect();
    LEVEL.store(l, Ordering::Relaxed);
    l
}

/// The CPU's level, capped by the environment variable `AIM_SIMD` (`avx512`, `avx2` or `scalar`),
/// which exists to test and time the narrower paths.
fn detect() -> u8 {
    let cap = match std::env::var("AIM_SIMD").as_deref() {
        Ok("scalar") => 1,
        Ok("avx2") => 3,
        _ => 4,
    };
    #[allow(unused_mut)]
    let mut l = 1;
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx2")
            && is_x86_feature_detected!("fma")
        {
            l = 4;
        } else if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            l = 3;
        }
    }
    l.min(cap)
}

/// Defines `fn name(args) -> ret` that dispatches to a copy compiled with wider SIMD.
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn inner($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? { inner($($arg),*) }
                let l = $crate::nets::simd::level();
                if l >= 4 {
                    // SAFETY: the CPU has AVX-512F (checked at run time).
                    return unsafe { v4($($arg),*) };
                }
                if l >= 3 {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    return unsafe { v3($($arg),*) };
                }
            }
            inner($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// Sixteen f32 lanes: one AVX-512 register, two AVX2 registers, or a plain array.
///
/// Kernels generic over `V16` are instantiated inside `#[target_feature]` entry points, where
/// the `#[inline(always)]` methods and the intrinsics they call are inlined.
pub(crate) trait V16: Copy {
    fn zero() -> Self;
    fn splat(v: f32) -> Self;
    fn load(p: &[f32; 16]) -> Self;
    fn store(self, p: &mut [f32; 16]);
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    /// `self * b + c` (fused on the SIMD paths).
    fn fma(self, b: Self, c: Self) -> Self;
    fn max(self, o: Self) -> Self;
    /// 1.0 where `self == o`, else 0.0.
    fn eq01(self, o: Self) -> Self;
    /// 1.0 where `self > 0`, else 0.0.
    fn gt0_01(self) -> Self;

    /// Lane sum in a fixed order.
    #[inline(always)]
    fn hsum(self) -> f32 {
        let mut a = [0.0f32; 16];
        self.store(&mut a);
        for w in [8usize, 4, 2, 1] {
            for l in 0..w {
                a[l] += a[l + w];
            }
        }
        a[0]
    }

    /// Loads the first 16 values of a slice.
    #[inline(always)]
    fn ld(s: &[f32]) -> Self {
        Self::load(s[..16].try_into().unwrap())
    }

    /// `dst += self` on the first 16 values of a slice.
    #[inline(always)]
    fn add_to(self, dst: &mut [f32]) {
        let d: &mut [f32; 16] = (&mut dst[..16]).try_into().unwrap();
        Self::load(d).add(self).store(d);
    }
}

/// Portable fallback.
#[derive(Clone, Copy)]
pub(crate) struct Scalar16([f32; 16]);

impl V16 for Scalar16 {
    #[inline(always)]
    fn zero() -> Self {
        Self([0.0; 16])
    }
    #[inline(always)]
    fn splat(v: f32) -> Self {
        Self([v; 16])
    }
    #[inline(always)]
    fn load(p: &[f32; 16]) -> Self {
        Self(*p)
    }
    #[inline(always)]
    fn store(self, p: &mut [f32; 16]) {
        *p = self.0;
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] + o.0[l]))
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] - o.0[l]))
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] * o.0[l]))
    }
    #[inline(always)]
    fn fma(self, b: Self, c: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] * b.0[l] + c.0[l]))
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l].max(o.0[l])))
    }
    #[inline(always)]
    fn eq01(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| if self.0[l] == o.0[l] { 1.0 } else { 0.0 }))
    }
    #[inline(always)]
    fn gt0_01(self) -> Self {
        Self(std::array::from_fn(|l| if self.0[l] > 0.0 { 1.0 } else { 0.0 }))
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2x2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::V16;
    use std::arch::x86_64::*;

    /// Two AVX2 registers. Only used inside `#[target_feature(enable = "avx2,fma")]` code.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx2x2(__m256, __m256);

    // SAFETY (all methods): instantiated only in functions compiled with AVX2 and FMA, which
    // run only after run-time detection of those features; pointers come from `&[f32; 16]`.
    impl V16 for Avx2x2 {
        #[inline(always)]
        fn zero() -> Self {
            unsafe { Self(_mm256_setzero_ps(), _mm256_setzero_ps()) }
        }
        #[inline(always)]
        fn splat(v: f32) -> Self {
            unsafe { Self(_mm256_set1_ps(v), _mm256_set1_ps(v)) }
        }
        #[inline(always)]
        fn load(p: &[f32; 16]) -> Self {
            unsafe { Self(_mm256_loadu_ps(p.as_ptr()), _mm256_loadu_ps(p.as_ptr().add(8))) }
        }
        #[inline(always)]
        fn store(self, p: &mut [f32; 16]) {
            unsafe {
                _mm256_storeu_ps(p.as_mut_ptr(), self.0);
                _mm256_storeu_ps(p.as_mut_ptr().add(8), self.1);
            }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            unsafe { Self(_mm256_add_ps(self.0, o.0), _mm256_add_ps(self.1, o.1)) }
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            unsafe { Self(_mm256_sub_ps(self.0, o.0), _mm256_sub_ps(self.1, o.1)) }
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            unsafe { Self(_mm256_mul_ps(self.0, o.0), _mm256_mul_ps(self.1, o.1)) }
        }
        #[inline(always)]
        fn fma(self, b: Self, c: Self) -> Self {
            unsafe { Self(_mm256_fmadd_ps(self.0, b.0, c.0), _mm256_fmadd_ps(self.1, b.1, c.1)) }
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            unsafe { Self(_mm256_max_ps(self.0, o.0), _mm256_max_ps(self.1, o.1)) }
        }
        #[inline(always)]
        fn eq01(self, o: Self) -> Self {
            unsafe {
                let one = _mm256_set1_ps(1.0);
                Self(
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(self.0, o.0), one),
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(self.1, o.1), one),
                )
            }
        }
        #[inline(always)]
        fn gt0_01(self) -> Self {
            unsafe {
                let one = _mm256_set1_ps(1.0);
                let z = _mm256_setzero_ps();
                Self(
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(self.0, z), one),
                    _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(self.1, z), one),
                )
            }
        }
    }

    /// One AVX-512 register. Only used inside `#[target_feature(enable = "avx512f")]` code.
    #[derive(Clone, Copy)]
    pub(crate) struct Avx512(__m512);

    // SAFETY: as for Avx2x2, with AVX-512F.
    impl V16 for Avx512 {
        #[inline(always)]
        fn zero() -> Self {
            unsafe { Self(_mm512_setzero_ps()) }
        }
        #[inline(always)]
        fn splat(v: f32) -> Self {
            unsafe { Self(_mm512_set1_ps(v)) }
        }
        #[inline(always)]
        fn load(p: &[f32; 16]) -> Self {
            unsafe { Self(_mm512_loadu_ps(p.as_ptr())) }
        }
        #[inline(always)]
        fn store(self, p: &mut [f32; 16]) {
            unsafe { _mm512_storeu_ps(p.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            unsafe { Self(_mm512_add_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            unsafe { Self(_mm512_sub_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            unsafe { Self(_mm512_mul_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn fma(self, b: Self, c: Self) -> Self {
            unsafe { Self(_mm512_fmadd_ps(self.0, b.0, c.0)) }
        }
        #[inline(always)]
        fn max(self, o: Self) -> Self {
            unsafe { Self(_mm512_max_ps(self.0, o.0)) }
        }
        #[inline(always)]
        fn eq01(self, o: Self) -> Self {
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(self.0, o.0);
                Self(_mm512_maskz_mov_ps(m, _mm512_set1_ps(1.0)))
            }
        }
        #[inline(always)]
        fn gt0_01(self) -> Self {
            unsafe {
                let m = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(self.0, _mm512_setzero_ps());
                Self(_mm512_maskz_mov_ps(m, _mm512_set1_ps(1.0)))
            }
        }
    }
}

/// Defines `fn name(args) -> ret` calling `generic::<V>(args)` with the widest `V16` the CPU has.
macro_rules! dispatch_v16 {
    ($(#[$m:meta])* $vis:vis fn $name:ident => $generic:ident ($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)?) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? {
                    $generic::<$crate::nets::simd::Avx512>($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? {
                    $generic::<$crate::nets::simd::Avx2x2>($($arg),*)
                }
                let l = $crate::nets::simd::level();
                if l >= 4 {
                    // SAFETY: the CPU has AVX-512F (checked at run time).
                    return unsafe { v4($($arg),*) };
                }
                if l >= 3 {
                    // SAFETY: the CPU has AVX2 and FMA (checked at run time).
                    return unsafe { v3($($arg),*) };
                }
            }
            $generic::<$crate::nets::simd::Scalar16>($($arg),*)
        }
    };
}
pub(crate) use dispatch_v16;
