//! Run-time CPU feature detection without `std`: `cpuid` and `xgetbv`, cached in an atomic.
//!
//! A feature counts only when the CPU reports it *and* the OS saves the register state it
//! needs (XCR0: YMM for AVX2, opmask/ZMM for AVX-512), as `std::is_x86_feature_detected!`
//! does.

#[cfg(not(miri))]
use core::arch::x86_64::{__cpuid_count, _xgetbv, CpuidResult};
use core::sync::atomic::{AtomicU32, Ordering};

/// AVX2 usable.
pub const AVX2: u32 = 1 << 0;
/// AVX-512 F, BW and VL usable.
pub const AVX512: u32 = 1 << 1;
/// AVX-512 VNNI usable (with [`AVX512`]).
pub const AVX512_VNNI: u32 = 1 << 2;
const DONE: u32 = 1 << 31;

static CACHE: AtomicU32 = AtomicU32::new(0);

#[cfg(not(miri))]
fn cpuid(leaf: u32, sub: u32) -> CpuidResult {
    // `cpuid` exists on every x86-64 CPU; it only reads identification registers.
    #[allow(unused_unsafe)]
    // SAFETY: `cpuid` is part of the x86-64 baseline and has no preconditions.
    unsafe {
        __cpuid_count(leaf, sub)
    }
}

#[cfg(not(miri))]
fn probe() -> u32 {
    let max_leaf = cpuid(0, 0).eax;
    if max_leaf < 7 {
        return 0;
    }
    let l1 = cpuid(1, 0);
    let osxsave = l1.ecx & (1 << 27) != 0;
    let avx = l1.ecx & (1 << 28) != 0;
    if !(osxsave && avx) {
        return 0;
    }
    // SAFETY: OSXSAVE (CPUID.1:ECX.27) is set, so `xgetbv` is enabled by the OS and register
    // 0 (XCR0) exists.
    let xcr0 = unsafe { xcr0() };
    let ymm = xcr0 & 0b110 == 0b110;
    let zmm = xcr0 & 0xe6 == 0xe6;
    let l7 = cpuid(7, 0);
    let bit = |r: u32, b: u32| r & (1 << b) != 0;
    let mut f = 0;
    if ymm && bit(l7.ebx, 5) {
        f |= AVX2;
    }
    if zmm && bit(l7.ebx, 16) && bit(l7.ebx, 30) && bit(l7.ebx, 31) && f & AVX2 != 0 {
        f |= AVX512;
        if bit(l7.ecx, 11) {
            f |= AVX512_VNNI;
        }
    }
    f
}

/// Under Miri, which cannot run `cpuid`/`xgetbv` (inline assembly): the features enabled at
/// compile time (`-C target-feature=+avx2`, ...), which is also what `std`'s
/// `is_x86_feature_detected!` reports under Miri. This lets Miri interpret the SIMD kernels
/// whose intrinsics it supports (`tools/miri.sh`).
#[cfg(miri)]
fn probe() -> u32 {
    let mut f = 0;
    if cfg!(target_feature = "avx2") {
        f |= AVX2;
    }
    if cfg!(all(
        target_feature = "avx512f",
        target_feature = "avx512bw",
        target_feature = "avx512vl"
    )) && f & AVX2 != 0
    {
        f |= AVX512;
        if cfg!(target_feature = "avx512vnni") {
            f |= AVX512_VNNI;
        }
    }
    f
}

#[cfg(not(miri))]
#[target_feature(enable = "xsave")]
unsafe fn xcr0() -> u64 {
    _xgetbv(0)
}

/// The usable feature bits ([`AVX2`], [`AVX512`], [`AVX512_VNNI`]), detected once.
pub fn features() -> u32 {
    let c = CACHE.load(Ordering::Relaxed);
    if c & DONE != 0 {
        return c & !DONE;
    }
    let f = probe();
    CACHE.store(f | DONE, Ordering::Relaxed);
    f
}

/// True when every bit of `want` is usable.
pub fn has(want: u32) -> bool {
    features() & want == want
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detection_agrees_with_std() {
        let f = features();
        assert_eq!(f & AVX2 != 0, std::is_x86_feature_detected!("avx2"));
        let avx512 = std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vl");
        assert_eq!(f & AVX512 != 0, avx512);
        assert_eq!(
            f & AVX512_VNNI != 0,
            avx512 && std::is_x86_feature_detected!("avx512vnni")
        );
        // Cached: a second call returns the same bits.
        assert_eq!(features(), f);
    }
}
