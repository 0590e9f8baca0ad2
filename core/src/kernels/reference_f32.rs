//! Scalar f32 reference kernels: the core's float path and the yardstick of every optimized
//! f32 kernel.
//!
//! Arithmetic: each product `w * x` is rounded to f32 and added to an f32 accumulator that
//! starts at the bias, in the order input channel, then kernel taps (slowest axis first); no
//! fused multiply-add. Outputs equal a float64 evaluation within
//! `(taps + 2) * f32::EPSILON * sum |terms|`. ReLU is `max(0, x)` (NaN becomes 0).

use core::ops::Range;

use super::checks::{check_add_lens, check_fusion};
use super::direct::{self, nz, sub_mut, Mac};
use super::shapes::{Conv2dShape, Conv3dShape, FusionShape, Geom, PointwiseShape};
use super::upsample::for_each_up_pair;
use super::{check_len, Buffer, ConvF32, FusionInput, KernelError, CHUNK};
use crate::config::Dims3;

/// The f32 arithmetic of the generic loop nests.
struct F32Mac<'a> {
    bias: &'a [f32],
    relu: bool,
}

impl Mac for F32Mac<'_> {
    type In = f32;
    type W = f32;
    type Acc = f32;
    type Out = f32;

    #[inline(always)]
    fn init(&self, co: usize) -> f32 {
        self.bias.get(co).copied().unwrap_or(0.0)
    }

    #[inline(always)]
    fn axpy(&self, acc: &mut [f32], x: &[f32], stride: usize, w: f32) {
        if stride == 1 {
            for (a, &v) in acc.iter_mut().zip(x) {
                *a += w * v;
            }
        } else {
            for (a, &v) in acc.iter_mut().zip(x.iter().step_by(nz(stride))) {
                *a += w * v;
            }
        }
    }

    #[inline(always)]
    fn gather_axpy(&self, acc: &mut [f32], src: &[f32], map: &[u32], w: f32) {
        for (a, &i) in acc.iter_mut().zip(map) {
            *a += w * src.get(i as usize).copied().unwrap_or(0.0);
        }
    }

    #[inline(always)]
    fn axpy_const(&self, acc: &mut [f32], x: f32, w: f32) {
        let p = w * x;
        for a in acc {
            *a += p;
        }
    }

    #[inline(always)]
    fn store(&self, _co: usize, out: &mut [f32], acc: &[f32]) {
        if self.relu {
            for (o, &a) in out.iter_mut().zip(acc) {
                *o = a.max(0.0);
            }
        } else {
            for (o, &a) in out.iter_mut().zip(acc) {
                *o = a;
            }
        }
    }
}

fn check_conv(g: &Geom, input: &[f32], p: &ConvF32<'_>, out: &[f32]) -> Result<(), KernelError> {
    check_len(Buffer::Input, g.cin * g.in_vox(), input.len())?;
    check_len(Buffer::Weights, g.cout * g.cin * g.kk(), p.weights.len())?;
    check_len(Buffer::Bias, g.cout, p.bias.len())?;
    check_len(Buffer::Output, g.cout * g.out_vox(), out.len())
}

fn conv(g: &Geom, input: &[f32], p: &ConvF32<'_>, out: &mut [f32]) -> Result<(), KernelError> {
    check_conv(g, input, p, out)?;
    direct::conv(
        &F32Mac {
            bias: p.bias,
            relu: p.relu,
        },
        g,
        input,
        p.weights,
        out,
    );
    Ok(())
}

/// 3D conv over `[cin][x][y][z]` into `[cout][x'][y'][z']` with weights `[cout][cin][kx][ky][kz]`,
/// zero padding, fused bias and optional ReLU. A 1x1x1 stride-1 unpadded conv takes the
/// per-voxel fast path (same arithmetic, same bits).
///
/// Errors: [`KernelError::Len`] for any slice of the wrong length.
pub fn conv3d(
    shape: &Conv3dShape,
    input: &[f32],
    p: &ConvF32<'_>,
    out: &mut [f32],
) -> Result<(), KernelError> {
    conv(shape.geom(), input, p, out)
}

/// 2D conv over `[cin][row][col]` into `[cout][row'][col']` with weights `[cout][cin][kh][kw]`;
/// otherwise as [`conv3d`].
pub fn conv2d(
    shape: &Conv2dShape,
    input: &[f32],
    p: &ConvF32<'_>,
    out: &mut [f32],
) -> Result<(), KernelError> {
    conv(shape.geom(), input, p, out)
}

/// Concat-by-fusion 1x1x1 conv: `out = act(W [a; b] + bias)` without materializing the
/// concatenation; `a` is `[ca][voxels]`, `b` a [`FusionInput`] (dense, gathered through the
/// warp map with [`super::OUTSIDE`] as zero, or a per-channel broadcast), weights
/// `[cout][ca + cb]`. A `Gather` source is `[cb][voxels]` (the previous hidden state on the
/// same grid). Bit-identical to [`conv3d`] 1x1x1 over the materialized concatenation.
///
/// Errors: [`KernelError::Len`]; [`KernelError::GatherIndex`] for a map entry `>= voxels`
/// other than `OUTSIDE`.
pub fn fusion1x1(
    shape: &FusionShape,
    a: &[f32],
    b: FusionInput<'_, f32>,
    p: &ConvF32<'_>,
    out: &mut [f32],
) -> Result<(), KernelError> {
    check_fusion(shape, a.len(), &b, p.weights.len(), out.len())?;
    check_len(Buffer::Bias, shape.cout(), p.bias.len())?;
    direct::fusion(
        &F32Mac {
            bias: p.bias,
            relu: p.relu,
        },
        shape,
        a,
        b,
        p.weights,
        out,
    );
    Ok(())
}

/// In-place fused upsample + add: `acc[c][x][y][z] += src[c][x/2][y/2][z/2]`, `acc` of size
/// `fine`, `src` of size [`super::upsample::coarse_dims`]`(fine)`; no intermediate buffer.
///
/// Errors: [`KernelError::Len`] (`Output` for `acc`, `SecondInput` for `src`),
/// [`KernelError::BadShape`] for an empty or overflowing size.
pub fn add_upsampled(
    channels: usize,
    fine: Dims3,
    acc: &mut [f32],
    src: &[f32],
) -> Result<(), KernelError> {
    check_add_lens(channels, fine, acc.len(), src.len())?;
    for_each_up_pair(fine, acc, src, |a, s| *a += s);
    Ok(())
}

fn check_class(shape: &PointwiseShape, input: &[f32], p: &ConvF32<'_>) -> Result<(), KernelError> {
    if shape.cout() > 256 {
        return Err(KernelError::TooManyClasses);
    }
    check_len(Buffer::Input, shape.cin() * shape.voxels(), input.len())?;
    check_len(Buffer::Weights, shape.cout() * shape.cin(), p.weights.len())?;
    check_len(Buffer::Bias, shape.cout(), p.bias.len())
}

/// Class 1x1x1 conv fused with the per-voxel argmax: `labels[v] = argmax_c logit[c][v]`, the
/// logits (`[classes][cin]` weights, bias, ReLU if `p.relu`) never stored. Ties go to the
/// smallest class index (a later class must be strictly greater); a NaN logit never wins
/// against an earlier class.
///
/// Errors: [`KernelError::TooManyClasses`] above 256 classes, [`KernelError::Len`].
pub fn class_argmax(
    shape: &PointwiseShape,
    input: &[f32],
    p: &ConvF32<'_>,
    labels: &mut [u8],
) -> Result<(), KernelError> {
    check_class(shape, input, p)?;
    let (cin, vox) = (shape.cin(), shape.voxels());
    check_len(Buffer::Labels, vox, labels.len())?;
    let m = F32Mac {
        bias: p.bias,
        relu: p.relu,
    };
    let mut acc = [0.0f32; CHUNK];
    let mut best = [0.0f32; CHUNK];
    let mut arg = [0u8; CHUNK];
    for (v0, lab) in (0..vox).step_by(CHUNK).zip(labels.chunks_mut(CHUNK)) {
        let n = lab.len();
        let (acc, best, arg) = (&mut acc[..n], &mut best[..n], &mut arg[..n]);
        for (co, w_co) in p.weights.chunks_exact(nz(cin)).enumerate() {
            direct::pointwise_chunk(&m, co, v0, vox, input, w_co, acc);
            if p.relu {
                acc.iter_mut().for_each(|a| *a = a.max(0.0));
            }
            if co == 0 {
                best.copy_from_slice(acc);
                arg.fill(0);
            } else {
                for ((b, l), &a) in best.iter_mut().zip(arg.iter_mut()).zip(acc.iter()) {
                    if a > *b {
                        *b = a;
                        *l = co as u8;
                    }
                }
            }
        }
        lab.copy_from_slice(arg);
    }
    Ok(())
}

/// The logits of the class conv for the voxels `range`, written `[class][v - range.start]`
/// into `logits` (for tests and debugging; same arithmetic as [`class_argmax`]).
///
/// Errors: [`KernelError::BadRange`] if `range` is reversed or exceeds the voxels,
/// [`KernelError::Len`] unless `logits.len() == classes * range.len()`.
pub fn class_logits(
    shape: &PointwiseShape,
    input: &[f32],
    p: &ConvF32<'_>,
    range: Range<usize>,
    logits: &mut [f32],
) -> Result<(), KernelError> {
    check_class(shape, input, p)?;
    let (cin, vox) = (shape.cin(), shape.voxels());
    if range.start > range.end || range.end > vox {
        return Err(KernelError::BadRange);
    }
    let len = range.end - range.start;
    check_len(Buffer::Logits, shape.cout() * len, logits.len())?;
    let m = F32Mac {
        bias: p.bias,
        relu: p.relu,
    };
    let mut acc = [0.0f32; CHUNK];
    for (co, w_co) in p.weights.chunks_exact(nz(cin)).enumerate() {
        for v0 in range.clone().step_by(CHUNK) {
            let n = CHUNK.min(range.end - v0);
            let acc = &mut acc[..n];
            direct::pointwise_chunk(&m, co, v0, vox, input, w_co, acc);
            m.store(co, sub_mut(logits, co * len + (v0 - range.start), n), acc);
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests;
