//! The two DSP-extension operations the Cortex-M7 kernels are built on, as functions: on
//! `target_arch = "arm"` (Armv7E-M) one instruction each, in inline assembly (the `core::arch`
//! intrinsics are not stable); elsewhere an exact emulation, so that the kernels' algorithms
//! run (and are tested against the reference) on the development host too.
//!
//! A *pair* is a `u32` holding two i16 lanes: bits 0-15 the low lane, bits 16-31 the high one.

/// `acc + lo(a) * lo(b) + hi(a) * hi(b)` with the lanes as i16 and the sum wrapping in i32:
/// `SMLAD`. The kernels' sums stay below 2^30 in magnitude (`docs/kernels.md`), so the
/// wrap never happens in practice; it is specified only so the emulation is total.
#[inline(always)]
pub(crate) fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    #[cfg(target_arch = "arm")]
    {
        let r: i32;
        // SAFETY: SMLAD reads and writes registers only (it may set the Q flag, which
        // nothing here reads).
        unsafe {
            core::arch::asm!(
                "smlad {r}, {a}, {b}, {acc}",
                r = lateout(reg) r,
                a = in(reg) a,
                b = in(reg) b,
                acc = in(reg) acc,
                options(pure, nomem, nostack),
            );
        }
        r
    }
    #[cfg(not(target_arch = "arm"))]
    {
        let lo = i32::from(a as u16 as i16) * i32::from(b as u16 as i16);
        let hi = i32::from((a >> 16) as u16 as i16) * i32::from((b >> 16) as u16 as i16);
        acc.wrapping_add(lo).wrapping_add(hi)
    }
}

/// The pair `(lo, hi)`. Plain integer code: the compiler emits `PKHBT` (or `ORR` with a
/// shift) on Armv7E-M.
#[inline(always)]
pub(crate) fn pair(lo: i16, hi: i16) -> u32 {
    u32::from(lo as u16) | (u32::from(hi as u16) << 16)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn smlad_sums_both_lane_products() {
        let a = pair(-255, 255);
        let b = pair(-128, 127);
        assert_eq!(smlad(a, b, 7), 7 + 255 * 128 + 255 * 127);
        assert_eq!(smlad(pair(3, -4), pair(5, 6), -1), -1 + 15 - 24);
        // The lanes are independent: a pair with one zero lane is one product.
        assert_eq!(smlad(pair(0, -9), pair(100, 11), 0), -99);
    }
}
