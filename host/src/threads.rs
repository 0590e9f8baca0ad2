//! Two host threads for one engine (issue 7): a [`Kernels`] implementation that splits every
//! int8 and f32 2D/3D convolution into two halves of its output channels, runs one half on a
//! scoped helper thread and the other on the caller's thread, each with the best single-thread
//! kernels (`kernels::select()`).
//!
//! The core stays single-threaded and `no_std`: the engine calls the `Kernels` trait, and this
//! host-side implementation decides how to run each call. The split is exact: an output channel
//! depends only on its own weights, bias and multiplier, so both halves produce exactly the
//! bits the single-threaded kernel would (tested against it on a real frame). Convs with
//! fewer than [`MIN_SPLIT_COUT`] (f32) or [`MIN_SPLIT_COUT_I8`] (int8) output channels, the
//! 1x1x1 fusion, the adds and the class argmax run on the caller's thread. For int8 that leaves
//! the two 8-channel L1 convs (e1, hd: half the frame's MACs) on one thread; splitting them by
//! voxels instead of channels is the next step.

use slcf_core::kernels::{self, Conv2dShape, Conv3dShape, ConvF32, ConvI8, KernelError, Kernels};

/// f32 convs with fewer output channels than this are not split.
pub const MIN_SPLIT_COUT: usize = 8;

/// int8 convs with fewer output channels than this are not split: the VNNI kernels work on
/// blocks of 8 output channels, so halves of an 8-channel layer would run at half efficiency
/// (measured: splitting e1/hd 8 -> 4 + 4 made the whole frame slower than one thread).
pub const MIN_SPLIT_COUT_I8: usize = 16;

/// Splits convs over two threads; see the module docs.
#[derive(Clone, Copy, Debug, Default)]
pub struct TwoThreads;

/// The two-thread kernels as a static (`Engine::set_kernels` takes `&'static dyn Kernels`).
pub static TWO_THREADS: TwoThreads = TwoThreads;

/// The first `lo` output channels' share of per-channel parameters, and the rest.
fn halves<T>(v: &[T], lo: usize, per: usize) -> Result<(&[T], &[T]), KernelError> {
    if v.len() < lo * per {
        // Let the kernel report the length error with the full arguments.
        return Err(KernelError::BadShape);
    }
    Ok(v.split_at(lo * per))
}

/// Runs `f(lo_params, lo_out)` on a helper thread and `f(hi_params, hi_out)` here.
fn both<P: Send, O: Send>(
    lo: (P, O),
    hi: (P, O),
    f: impl Fn(P, O) -> Result<(), KernelError> + Sync,
) -> Result<(), KernelError> {
    std::thread::scope(|s| {
        let h = s.spawn(|| f(lo.0, lo.1));
        let r_hi = f(hi.0, hi.1);
        let r_lo = h.join().unwrap_or(Err(KernelError::BadShape));
        r_lo.and(r_hi)
    })
}

macro_rules! split_conv {
    ($min:expr, $shape:ident, $input:ident, $p:ident, $out:ident, $Shape:ident, $Params:ident, $method:ident, $mk:expr) => {{
        let k = kernels::select();
        let cout = $shape.cout();
        let out_vox = $shape.output_len() / cout.max(1);
        if cout < $min || $out.len() != $shape.output_len() {
            return k.$method($shape, $input, $p, $out);
        }
        let lo = cout / 2;
        let per_w = $shape.weights_per_out();
        let (Ok((w0, w1)), Ok((b0, b1))) = (halves($p.weights, lo, per_w), halves($p.bias, lo, 1))
        else {
            return k.$method($shape, $input, $p, $out);
        };
        let mk: fn(&$Shape, usize) -> Result<$Shape, KernelError> = $mk;
        let (s0, s1) = (mk($shape, lo)?, mk($shape, cout - lo)?);
        let (o0, o1) = $out.split_at_mut(lo * out_vox);
        let mut p0 = *$p;
        let mut p1 = *$p;
        p0.weights = w0;
        p1.weights = w1;
        p0.bias = b0;
        p1.bias = b1;
        if !split_conv!(@extra $Params, $p, p0, p1, lo) {
            return k.$method($shape, $input, $p, $out);
        }
        both(((s0, p0), o0), ((s1, p1), o1), |(s, p): ($Shape, $Params<'_>), o| {
            k.$method(&s, $input, &p, o)
        })
    }};
    // Splits the int8 multipliers and shifts too; false when they are too short (the
    // unsplit kernel then reports the length error).
    (@extra ConvI8, $p:ident, $p0:ident, $p1:ident, $lo:ident) => {
        match (halves($p.mult, $lo, 1), halves($p.shift, $lo, 1)) {
            (Ok((m0, m1)), Ok((h0, h1))) => {
                $p0.mult = m0;
                $p1.mult = m1;
                $p0.shift = h0;
                $p1.shift = h1;
                true
            }
            _ => false,
        }
    };
    (@extra ConvF32, $p:ident, $p0:ident, $p1:ident, $lo:ident) => {
        true
    };
}

fn shape3(s: &Conv3dShape, cout: usize) -> Result<Conv3dShape, KernelError> {
    Conv3dShape::new(
        s.cin(),
        cout,
        s.input(),
        s.k(),
        s.stride(),
        s.pad(),
        s.dil(),
    )
}

fn shape2(s: &Conv2dShape, cout: usize) -> Result<Conv2dShape, KernelError> {
    Conv2dShape::new(
        s.cin(),
        cout,
        s.input(),
        s.k(),
        s.stride(),
        s.pad(),
        s.dil(),
    )
}

impl Kernels for TwoThreads {
    fn name(&self) -> &'static str {
        "two-threads"
    }

    fn conv3d_i8(
        &self,
        shape: &Conv3dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        split_conv!(
            MIN_SPLIT_COUT_I8,
            shape,
            input,
            p,
            out,
            Conv3dShape,
            ConvI8,
            conv3d_i8,
            shape3
        )
    }

    fn conv2d_i8(
        &self,
        shape: &Conv2dShape,
        input: &[i8],
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        split_conv!(
            MIN_SPLIT_COUT_I8,
            shape,
            input,
            p,
            out,
            Conv2dShape,
            ConvI8,
            conv2d_i8,
            shape2
        )
    }

    fn conv3d_f32(
        &self,
        shape: &Conv3dShape,
        input: &[f32],
        p: &ConvF32<'_>,
        out: &mut [f32],
    ) -> Result<(), KernelError> {
        split_conv!(
            MIN_SPLIT_COUT,
            shape,
            input,
            p,
            out,
            Conv3dShape,
            ConvF32,
            conv3d_f32,
            shape3
        )
    }

    fn conv2d_f32(
        &self,
        shape: &Conv2dShape,
        input: &[f32],
        p: &ConvF32<'_>,
        out: &mut [f32],
    ) -> Result<(), KernelError> {
        split_conv!(
            MIN_SPLIT_COUT,
            shape,
            input,
            p,
            out,
            Conv2dShape,
            ConvF32,
            conv2d_f32,
            shape2
        )
    }

    fn fusion1x1_i8(
        &self,
        shape: &kernels::FusionShape,
        a: &[i8],
        b: kernels::FusionInput<'_, i8>,
        p: &ConvI8<'_>,
        out: &mut [i8],
    ) -> Result<(), KernelError> {
        kernels::select().fusion1x1_i8(shape, a, b, p, out)
    }

    fn add_upsampled_i8(
        &self,
        channels: usize,
        fine: slcf_core::config::Dims3,
        acc: &mut [i8],
        src: &[i8],
        q: &kernels::requant::AddQuant,
    ) -> Result<(), KernelError> {
        kernels::select().add_upsampled_i8(channels, fine, acc, src, q)
    }

    fn class_argmax_i8(
        &self,
        shape: &kernels::PointwiseShape,
        input: &[i8],
        p: &ConvI8<'_>,
        labels: &mut [u8],
    ) -> Result<(), KernelError> {
        kernels::select().class_argmax_i8(shape, input, p, labels)
    }

    fn fusion1x1_f32(
        &self,
        shape: &kernels::FusionShape,
        a: &[f32],
        b: kernels::FusionInput<'_, f32>,
        p: &ConvF32<'_>,
        out: &mut [f32],
    ) -> Result<(), KernelError> {
        kernels::select().fusion1x1_f32(shape, a, b, p, out)
    }

    fn add_upsampled_f32(
        &self,
        channels: usize,
        fine: slcf_core::config::Dims3,
        acc: &mut [f32],
        src: &[f32],
    ) -> Result<(), KernelError> {
        kernels::select().add_upsampled_f32(channels, fine, acc, src)
    }

    fn class_argmax_f32(
        &self,
        shape: &kernels::PointwiseShape,
        input: &[f32],
        p: &ConvF32<'_>,
        labels: &mut [u8],
    ) -> Result<(), KernelError> {
        kernels::select().class_argmax_f32(shape, input, p, labels)
    }
}
