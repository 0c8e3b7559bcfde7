//! Run-time dispatch of plain Rust kernels to AVX-512 / AVX2 code paths.
//!
//! Kernels are written as ordinary loops over fixed-width lane arrays, which LLVM vectorises;
//! [`multiversion!`] compiles each one three times (AVX-512F, AVX2+FMA, baseline) and picks the
//! best the CPU has. No `mul_add` is used, so every path computes the same rounded results.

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

fn detect() -> u8 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("AIM_NO_AVX512").is_none() && is_x86_feature_detected!("avx512f") {
            return 4;
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return 3;
        }
    }
    1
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
