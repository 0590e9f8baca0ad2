//! The vector operations of the NEON kernels, in two implementations with the same names and
//! semantics: NEON intrinsics on aarch64 (`aarch64.rs`), and a portable lane-by-lane emulation
//! used to test the kernels' algorithm bit for bit on any host (`emulated.rs`, `cfg(test)` on
//! other architectures).
//! `smull_lo`, `smlal_hi`, `smull_hi`, `sadalp`, `addp`, `ext8` and `ld16n` exist only in
//! the emulation: on aarch64 the loops that use them are assembly (`chans.rs`), of which the
//! emulated code is the tested twin.
//!
//! `X` is 8 lanes of i16 (activations minus the zero point), `W` 8 lanes of i16 (one weight
//! per output channel of a block), `A` 4 lanes of i32 (accumulators), `B` 8 lanes of i8 (raw
//! activations, for the edge-aware row loads).
//!
//! The requantization follows gemmlowp's NEON code: `vqshlq_s32` (saturating left shift),
//! `vqrdmulhq_s32` (exactly `saturating_rounding_doubling_high_mul`), and the rounding
//! right shift as `vrshlq_s32(x + fixup, -e)` with `fixup = -1` for negative `x` (ties away
//! from zero, as `rounding_divide_by_pot`).

/// `ld1 {{vN.$t}}, [{p}], {pl}` for every register `N` of the list (one row each,
/// post-incremented by the row pitch `{pl}`), then the `$last` register without the increment:
/// the row loads of the transposes, as one `asm!` template string.
#[cfg(target_arch = "aarch64")]
macro_rules! ld1_rows {
    ($t:literal; $($n:literal),*; $last:literal) => {
        concat!(
            $("ld1 {{v", $n, ".", $t, "}}, [{p}], {pl}\n",)*
            "ld1 {{v", $last, ".", $t, "}}, [{p}]"
        )
    };
}

/// The 32 lane loads of the 32 x 4 transpose: `ld1 {{vN.s}}[L], [{p}], {pl}` for lanes
/// `L = 0..4` of every register `N` of the list and of `$last`, the very last load without the
/// increment.
#[cfg(target_arch = "aarch64")]
macro_rules! ld1_lanes {
    ($($n:literal),*; $last:literal) => {
        concat!(
            $(
                "ld1 {{v", $n, ".s}}[0], [{p}], {pl}\n",
                "ld1 {{v", $n, ".s}}[1], [{p}], {pl}\n",
                "ld1 {{v", $n, ".s}}[2], [{p}], {pl}\n",
                "ld1 {{v", $n, ".s}}[3], [{p}], {pl}\n",
            )*
            "ld1 {{v", $last, ".s}}[0], [{p}], {pl}\n",
            "ld1 {{v", $last, ".s}}[1], [{p}], {pl}\n",
            "ld1 {{v", $last, ".s}}[2], [{p}], {pl}\n",
            "ld1 {{v", $last, ".s}}[3], [{p}]"
        )
    };
}

/// `tbl vN.16b, {{vN.16b}}, v16.16b` for every register `N` of the list: the same byte
/// shuffle (indices in `v16`) of each register in place.
#[cfg(target_arch = "aarch64")]
macro_rules! tbl_each {
    ($first:literal $(, $n:literal)*) => {
        concat!(
            "tbl v", $first, ".16b, {{v", $first, ".16b}}, v16.16b",
            $("\n", "tbl v", $n, ".16b, {{v", $n, ".16b}}, v16.16b",)*
        )
    };
}

#[cfg(target_arch = "aarch64")]
mod aarch64;
#[cfg(target_arch = "aarch64")]
use aarch64 as imp;
#[cfg(not(target_arch = "aarch64"))]
mod emulated;
#[cfg(not(target_arch = "aarch64"))]
use emulated as imp;

pub use imp::*;

/// True when the 8 lanes `start + j * stride` (`j < 8`) all lie inside a slice of `len`
/// elements (and the last index does not overflow): the bounds check of `gather8` and
/// `scatter8` in both implementations.
#[inline(always)]
fn strided8_fits(len: usize, start: usize, stride: usize) -> bool {
    stride
        .checked_mul(7)
        .and_then(|x| x.checked_add(start))
        .is_some_and(|last| last < len)
}

/// [`copy_bytes`] for int8 slices.
#[inline(always)]
pub fn copy_i8(dst: &mut [i8], src: &[i8]) {
    copy_bytes(bytemuck::cast_slice_mut(dst), bytemuck::cast_slice(src));
}

/// [`copy_bytes`] for u16 slices (whole elements: the byte lengths are even).
#[inline(always)]
pub fn copy_u16(dst: &mut [u16], src: &[u16]) {
    copy_bytes(bytemuck::cast_slice_mut(dst), bytemuck::cast_slice(src));
}
