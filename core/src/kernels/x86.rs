//! x86-64 SIMD int8 kernels: AVX-512 VNNI and AVX2, selected at run time.
//!
//! [`X86Kernels`] implements [`Kernels`]: it overrides the int8 conv (2D and 3D), the fusion
//! conv, the class conv + argmax and the upsample-add, and keeps the scalar reference for the
//! f32 path (an FMA kernel would change the rounding of the documented f32 reference) and for
//! every shape or parameter set it does not accelerate. Each int8 method runs exactly the
//! argument checks of its reference twin first (same errors, same order), then the optimized
//! kernel; the optimized result is bit-identical to the reference (tests in `x86/tests.rs`
//! and `tests/tests/kernels_bitexact.rs`).
//!
//! The features are detected once with `cpuid`/`xgetbv` ([`detect`]); an [`X86Kernels`] of a
//! level exists only when the CPU supports it ([`avx512_vnni`], [`avx2`]). The drivers
//! (`x86/driver.rs`: tiling, weight packing, fallbacks) are written once, generic over a small
//! `Isa` trait that each level implements (`x86/avx2.rs`, `x86/vnni.rs`: staging, dot
//! products, requantization) on a token that only detection can make, which is what makes
//! the `#[target_feature]` calls behind it sound.
//!
//! How the convs work (details in `x86/plan.rs`): the input is staged, one x slice at a time,
//! into a stack tile of 32-bit words holding 4 (VNNI: u8 `x + 128`) or 2 (AVX2: i16
//! `x - zp`) input channels of a voxel, with the padding written out as the zero point and
//! strides removed by a polyphase split; every output vector is then a sum of
//! `vpdpbusd`/`vpmaddwd` of consecutive tile words times broadcast packed weights, for blocks
//! of 8 output channels held in registers, followed by a vectorized gemmlowp requantization.
//! No buffer is taken from the arena: the tile (96 KiB), the packed weights (64 KiB) and a
//! row buffer (16 KiB) live on the stack, so a conv call needs about 200 KiB of stack (the
//! default 2 MiB of a spawned Rust thread is plenty; a caller with a small custom stack
//! should use the reference kernels).

mod avx2;
mod channels;
pub mod detect;
mod driver;
mod plan;
#[cfg(test)]
mod tests;
mod vnni;

use super::add_lut;
use super::checks::{check_add, check_argmax, check_conv_rows, check_fusion_i8};
use super::direct::ALL_ROWS;
use super::requant::AddQuant;
use super::rows::{fill_outside, RowWindow};
use super::shapes::{ConvCall, FusionShape, Geom, PointwiseShape};
use super::{reference_i8, ConvI8, FusionInput, KernelError, Kernels, REFERENCE};
use crate::config::Dims3;
use avx2::Avx2;
use channels::Channels;
use vnni::Vnni;

/// Runs `$e` with `$isa` bound to the token of `$level` (`false` when the CPU lacks it).
macro_rules! on_level {
    ($level:expr, $isa:ident => $e:expr) => {
        match $level {
            Level::Avx512Vnni => Vnni::new().is_some_and(|$isa| $e),
            Level::Avx2 => Avx2::new().is_some_and(|$isa| $e),
        }
    };
}

/// Instruction-set level of an [`X86Kernels`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// AVX2 (`vpmaddwd` on 8 lanes of i16 pairs).
    Avx2,
    /// AVX-512 F/BW/VL with VNNI (`vpdpbusd` on 16 lanes of u8 x s8 quads).
    Avx512Vnni,
}

/// The x86-64 SIMD kernels of one [`Level`]; only obtainable when the CPU supports it.
#[derive(Debug)]
pub struct X86Kernels {
    level: Level,
}

static AVX2_KERNELS: X86Kernels = X86Kernels { level: Level::Avx2 };
static VNNI_KERNELS: X86Kernels = X86Kernels {
    level: Level::Avx512Vnni,
};

/// The AVX-512 VNNI kernels, if this CPU (and OS) supports AVX-512 F/BW/VL and VNNI.
pub fn avx512_vnni() -> Option<&'static X86Kernels> {
    Vnni::new().map(|_| &VNNI_KERNELS)
}

/// The AVX2 kernels, if this CPU (and OS) supports AVX2.
pub fn avx2() -> Option<&'static X86Kernels> {
    Avx2::new().map(|_| &AVX2_KERNELS)
}

/// The fastest implementation this CPU supports (AVX-512 VNNI, AVX2, or the reference).
pub fn best() -> &'static dyn Kernels {
    if let Some(k) = avx512_vnni() {
        k
    } else if let Some(k) = avx2() {
        k
    } else {
        &REFERENCE
    }
}

impl X86Kernels {
    /// The instruction-set level.
    pub fn level(&self) -> Level {
        self.level
    }

    /// True when the level's features are present (always, by construction; re-checked
    /// before every SIMD call as defense in depth, by making the level's token: one relaxed
    /// atomic load).
    fn usable(&self) -> bool {
        on_level!(self.level, _isa => true)
    }

    /// Checked conv: `Ok(true)` when the SIMD kernel ran, `Ok(false)` when `reference` (the
    /// reference kernel of the same shape) did.
    pub(crate) fn conv_i8(
        &self,
        g: &Geom,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
        reference: impl FnOnce(&mut [i8]) -> Result<(), KernelError>,
    ) -> Result<bool, KernelError> {
        self.conv_i8_rows(g, input, p, &ALL_ROWS, out, reference)
    }

    /// [`Self::conv_i8`] computing only the rows of `rows` (the SIMD kernels skip the others
    /// and [`fill_outside`] writes their constant; `reference` must do the same).
    pub(crate) fn conv_i8_rows(
        &self,
        g: &Geom,
        input: &[i8],
        p: &ConvI8<'_>,
        rows: &RowWindow,
        out: &mut [i8],
        reference: impl FnOnce(&mut [i8]) -> Result<(), KernelError>,
    ) -> Result<bool, KernelError> {
        check_conv_rows(g, input, p, rows, out)?;
        let c = ConvCall { g, input, p, rows };
        let done = on_level!(self.level, isa => driver::conv(isa, &c, out));
        if !done {
            reference(out)?;
        } else if !g.is_pointwise() {
            fill_outside(g, rows, out);
        }
        Ok(done)
    }

    /// Checked fusion conv: `Ok(true)` when the SIMD kernel ran.
    pub(crate) fn fusion_i8(
        &self,
        shape: &FusionShape,
        a: &[i8],
        b: FusionInput<'_, i8>,
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<bool, KernelError> {
        check_fusion_i8(shape, a, &b, p, out)?;
        let ch = Channels {
            a,
            ca: shape.ca(),
            b: Some(b),
            cb: shape.cb(),
            voxels: shape.voxels(),
        };
        let done = on_level!(self.level, isa => driver::pointwise(isa, &ch, shape.cout(), p, out));
        if !done {
            reference_i8::fusion1x1(shape, a, b, p, out)?;
        }
        Ok(done)
    }

    /// Checked class conv + argmax: `Ok(true)` when the SIMD kernel ran.
    pub(crate) fn class_i8(
        &self,
        shape: &PointwiseShape,
        input: &[i8],
        p: &ConvI8<'_>,
        labels: &mut [u8],
    ) -> Result<bool, KernelError> {
        check_argmax(shape, input, p, labels)?;
        let dims = (shape.cin(), shape.cout(), shape.voxels());
        let done = on_level!(self.level, isa => driver::class_argmax(isa, input, dims, p, labels));
        if !done {
            reference_i8::class_argmax(shape, input, p, labels)?;
        }
        Ok(done)
    }

    /// Checked upsample-add: `Ok(true)` when the SIMD kernel ran.
    pub(crate) fn add_i8(
        &self,
        channels: usize,
        fine: Dims3,
        acc: &mut [i8],
        src: &[i8],
        q: &AddQuant,
    ) -> Result<bool, KernelError> {
        check_add(channels, fine, acc, src, q)?;
        // Large adds (the L1 and L2 adds of SLCF-S): one table lookup per element.
        if self.usable() && add_lut::add_if_large(fine, acc, src, q) {
            return Ok(true);
        }
        let done = on_level!(self.level, isa => {
            driver::add_upsampled(isa, channels, fine, acc, src, q)
        });
        if !done {
            reference_i8::add_upsampled(channels, fine, acc, src, q)?;
        }
        Ok(done)
    }
}

impl Kernels for X86Kernels {
    fn name(&self) -> &'static str {
        match self.level {
            Level::Avx2 => "x86-avx2",
            Level::Avx512Vnni => "x86-avx512vnni",
        }
    }

    crate::kernel_methods! {
        fn conv2d_i8(&self, shape, input, p, out) {
            let reference = |o: &mut [i8]| reference_i8::conv2d(shape, input, p, o);
            self.conv_i8(shape.geom(), input, p, out, reference).map(|_| ())
        }

        fn conv3d_i8(&self, shape, input, p, out) {
            let reference = |o: &mut [i8]| reference_i8::conv3d(shape, input, p, o);
            self.conv_i8(shape.geom(), input, p, out, reference).map(|_| ())
        }

        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            let reference = |o: &mut [i8]| reference_i8::conv3d_rows(shape, input, p, rows, o);
            self.conv_i8_rows(shape.geom(), input, p, rows, out, reference).map(|_| ())
        }

        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            self.fusion_i8(shape, a, b, p, out).map(|_| ())
        }

        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            self.add_i8(channels, fine, acc, src, q).map(|_| ())
        }

        fn class_argmax_i8(&self, shape, input, p, labels) {
            self.class_i8(shape, input, p, labels).map(|_| ())
        }
    }
}
