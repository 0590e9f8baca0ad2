//! Cortex-M7 int8 kernels on the Armv7E-M DSP extension, bit-exact with the scalar reference
//! (`docs/kernels.md`, "Cortex-M7 DSP kernels").
//!
//! The M7 has no vector unit; its DSP extension multiplies two pairs of i16 lanes and adds both
//! products to an accumulator in one instruction (`SMLAD`), the operation CMSIS-NN is built
//! on. These kernels widen the activations to i16 once (zero point subtracted, padding as real
//! zeros), pack two input channels per 32-bit word, pack the weights the same way once per
//! call, and run blocks of 2 output channels x 2 outputs from registers:
//!
//! - [`conv`]: every conv with 3 taps along the fastest axis (the 3x3 image convs, the 3x3x3
//!   volume convs, strided and dilated), through a per-row band of packed input rows;
//! - [`pointwise`]: the 1x1 laterals, the fusion convs and the class conv + argmax;
//! - the upsample-add with two 256-entry term tables (`add_terms`) instead of
//!   three fixed-point multiplies per element.
//!
//! Everything else (and any shape beyond the stack buffers) is the reference. The sums are the
//! reference's exact i32 sums and the requantization is `requant::requantize_i8` itself, so
//! the outputs are the reference's bits. On `target_arch = "arm"` the two DSP operations are
//! inline assembly ([`dsp`]), so this backend needs an Armv7E-M core (Cortex-M4/M7,
//! `thumbv7em-*`); on the host they are emulated exactly, so the conformance suite proves the
//! algorithms here, and the firmware binary `kernels-m7` proves the instructions in QEMU's
//! Cortex-M7. The buffers live on the stack (at most about 20 KiB per call) and nothing
//! allocates.

mod conv;
pub mod dsp;
mod pointwise;

use super::add_terms;
use super::checks::{check_add, check_argmax, check_conv, check_conv_rows, check_fusion_i8};
use super::direct::ALL_ROWS;
use super::rows::fill_outside;
use super::shapes::{ConvCall, Geom};
use super::{reference_i8, ConvI8, KernelError, Kernels};
use pointwise::Inputs;

/// The Cortex-M7 DSP kernels: int8 convs, fusion, class argmax and upsample-add accelerated,
/// everything else the reference.
#[derive(Clone, Copy, Debug, Default)]
pub struct M7Kernels {
    /// Swap the lanes of some packed weights: a deliberately wrong variant, for showing that
    /// the conformance suite catches a broken kernel (never selected).
    broken: bool,
}

/// The M7 DSP kernels as a static.
pub static M7: M7Kernels = M7Kernels { broken: false };

/// A deliberately broken copy of [`M7`] (some weight pairs with their lanes swapped): the
/// conformance run on the target shows that it fails. Never selected by `select()`.
#[doc(hidden)]
pub static M7_BROKEN: M7Kernels = M7Kernels { broken: true };

/// The best implementation on this target: the M7 DSP kernels.
pub fn best() -> &'static dyn Kernels {
    &M7
}

impl M7Kernels {
    /// The conv over a checked geometry (only the rows of `c.rows` for a windowed call);
    /// `false` when no M7 kernel takes the shape.
    fn conv(&self, c: &ConvCall<'_>, out: &mut [i8]) -> bool {
        if c.g.is_pointwise() {
            let inp = Inputs::single(c.input, c.g.cin, c.g.out_vox(), c.p.zp_in);
            return pointwise::conv(&inp, c.p, self.broken, out);
        }
        conv::conv_rows(c, out, self.broken)
    }

    /// A whole conv: the reference's checks, then the M7 kernel, or `reference` when no M7
    /// kernel takes the shape.
    fn conv_all_rows(
        &self,
        g: &Geom,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
        reference: impl FnOnce(&mut [i8]) -> Result<(), KernelError>,
    ) -> Result<(), KernelError> {
        check_conv(g, input, p, out)?;
        let rows = &ALL_ROWS;
        if self.conv(&ConvCall { g, input, p, rows }, out) {
            Ok(())
        } else {
            reference(out)
        }
    }
}

impl Kernels for M7Kernels {
    fn name(&self) -> &'static str {
        if self.broken {
            "m7-dsp-broken"
        } else {
            "m7-dsp"
        }
    }

    crate::kernel_methods! {
        fn conv2d_i8(&self, shape, input, p, out) {
            self.conv_all_rows(shape.geom(), input, p, out, |out| {
                reference_i8::conv2d(shape, input, p, out)
            })
        }

        fn conv3d_i8(&self, shape, input, p, out) {
            self.conv_all_rows(shape.geom(), input, p, out, |out| {
                reference_i8::conv3d(shape, input, p, out)
            })
        }

        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            let g = shape.geom();
            check_conv_rows(g, input, p, rows, out)?;
            if g.is_pointwise() {
                // A 1x1x1 conv ignores the window (as the reference does).
                let rows = &ALL_ROWS;
                if self.conv(&ConvCall { g, input, p, rows }, out) {
                    return Ok(());
                }
            } else if self.conv(&ConvCall { g, input, p, rows }, out) {
                fill_outside(g, rows, out);
                return Ok(());
            }
            reference_i8::conv3d_rows(shape, input, p, rows, out)
        }

        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            check_fusion_i8(shape, a, &b, p, out)?;
            let inp = Inputs {
                a,
                ca: shape.ca(),
                b,
                cb: shape.cb(),
                vox: shape.voxels(),
                zp: p.zp_in,
            };
            if pointwise::conv(&inp, p, self.broken, out) {
                Ok(())
            } else {
                reference_i8::fusion1x1(shape, a, b, p, out)
            }
        }

        fn class_argmax_i8(&self, shape, input, p, labels) {
            check_argmax(shape, input, p, labels)?;
            let inp = Inputs::single(input, shape.cin(), shape.voxels(), p.zp_in);
            if pointwise::class_argmax(&inp, p, self.broken, labels) {
                Ok(())
            } else {
                reference_i8::class_argmax(shape, input, p, labels)
            }
        }

        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            check_add(channels, fine, acc, src, q)?;
            add_terms::add_upsampled(fine, acc, src, q);
            Ok(())
        }
    }
}
