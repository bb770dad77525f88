//! Runs an element-wise kernel compiled for the widest vector instructions the CPU has (AVX-512 or
//! AVX2 on x86-64, checked at run time), so the build stays portable while the loops use 16 or 8
//! lanes instead of SSE2's 4.
//!
//! A kernel is a [`Kernel`] whose `run` (and every helper it calls) is `#[inline(always)]`: it is
//! then compiled inside each `#[target_feature]` function below, where the compiler vectorizes its
//! scalar loops for that instruction set. (A closure would not do: it stays a function of its own,
//! compiled for the baseline.) No float operation is fused or reordered by this, so every
//! instruction set gives the same bits.

/// An element-wise kernel for [`vectorized`].
pub(crate) trait Kernel {
    /// What the kernel returns.
    type Output;
    /// The kernel's work; implementations are `#[inline(always)]`.
    fn run(self) -> Self::Output;
}

/// Runs `kernel`, compiled for AVX-512 or AVX2 when the CPU has them.
#[allow(unsafe_code)]
pub(crate) fn vectorized<K: Kernel>(kernel: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            // SAFETY: the CPU has the features `avx512` is compiled for.
            return unsafe { avx512(kernel) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has the features `avx2` is compiled for.
            return unsafe { avx2(kernel) };
        }
    }
    kernel.run()
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2")]
unsafe fn avx512<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[target_feature(enable = "avx2")]
unsafe fn avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}
