//! Two host threads for one engine: a [`Kernels`] implementation that splits every
//! int8 and f32 2D/3D convolution into two halves of its output channels, runs one half on a
//! scoped helper thread and the other on the caller's thread, each with the best single-thread
//! kernels (`kernels::select()`).
//!
//! The core stays single-threaded and `no_std`: the engine calls the `Kernels` trait, and this
//! host-side implementation decides how to run each call. The split is exact: an output channel
//! depends only on its own weights, bias and multiplier, so both halves produce exactly the
//! bits the single-threaded kernel would (tested against it on a real frame). Convs with
//! fewer than [`MIN_SPLIT_COUT`] (f32) output channels, the f32 pointwise kernels and the adds
//! run on the caller's thread.
//!
//! int8 3D convs with fewer than [`MIN_SPLIT_COUT_I8`] output channels (the 8-channel L1 convs
//! e1 and hd: half the frame's MACs), whose halves by channel would run the 8-channel kernels
//! at half efficiency, are split by output x-planes instead (`split_by_planes`): each thread
//! runs the unchanged kernel on a copy of the input slab its planes read (with the halo planes,
//! so that only the true volume border is padding) and the caller copies the planes back. With
//! the FoV row window the cut balances the computed rows, not the planes. Also exact: a kept
//! output plane reads exactly the input it reads in the whole conv.
//!
//! The int8 pointwise kernels — the 1x1x1 fusions f1/f2 and the class conv with its argmax —
//! are split by voxels (each thread gets a copy of its voxels of the
//! `[c][voxels]` inputs, a gathered warp input gathered into a dense copy of its voxels), bit
//! for bit the same per voxel.

use slcf_core::config::Dims3;
use slcf_core::kernels::{
    self, Conv2dShape, Conv3dShape, ConvF32, ConvI8, KernelError, Kernels, RowWindow,
};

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

/// Parameters that split into the first `lo` output channels' share and the rest.
trait SplitParams: Sized {
    /// `None` when a slice is too short (the unsplit kernel then reports the length error).
    fn halves(&self, lo: usize, weights_per_out: usize) -> Option<(Self, Self)>;
}

/// `v` split after `n` elements, or `None` when it is shorter.
fn cut<T>(v: &[T], n: usize) -> Option<(&[T], &[T])> {
    (v.len() >= n).then(|| v.split_at(n))
}

impl SplitParams for ConvI8<'_> {
    fn halves(&self, lo: usize, per: usize) -> Option<(Self, Self)> {
        let (w0, w1) = cut(self.weights, lo * per)?;
        let (b0, b1) = cut(self.bias, lo)?;
        let (m0, m1) = cut(self.mult, lo)?;
        let (s0, s1) = cut(self.shift, lo)?;
        let half = |weights, bias, mult, shift| ConvI8 {
            weights,
            bias,
            mult,
            shift,
            ..*self
        };
        Some((half(w0, b0, m0, s0), half(w1, b1, m1, s1)))
    }
}

impl SplitParams for ConvF32<'_> {
    fn halves(&self, lo: usize, per: usize) -> Option<(Self, Self)> {
        let (w0, w1) = cut(self.weights, lo * per)?;
        let (b0, b1) = cut(self.bias, lo)?;
        let half = |weights, bias| ConvF32 {
            weights,
            bias,
            ..*self
        };
        Some((half(w0, b0), half(w1, b1)))
    }
}

/// A conv shape that can be rebuilt with another number of output channels.
trait CoutShape: Sized {
    fn cout(&self) -> usize;
    fn output_len(&self) -> usize;
    fn weights_per_out(&self) -> usize;
    fn with_cout(&self, cout: usize) -> Result<Self, KernelError>;
}

/// [`CoutShape`] of a conv shape type from its own methods (the 2D and 3D shapes have the same
/// ones).
macro_rules! cout_shape {
    ($($shape:ident),*) => {$(
        impl CoutShape for $shape {
            fn cout(&self) -> usize {
                $shape::cout(self)
            }
            fn output_len(&self) -> usize {
                $shape::output_len(self)
            }
            fn weights_per_out(&self) -> usize {
                $shape::weights_per_out(self)
            }
            fn with_cout(&self, cout: usize) -> Result<Self, KernelError> {
                let s = self;
                $shape::new(s.cin(), cout, s.input(), s.k(), s.stride(), s.pad(), s.dil())
            }
        }
    )*};
}

cout_shape!(Conv3dShape, Conv2dShape);

/// Runs `lo` on a scoped helper thread and `hi` on this one; both results, the first error
/// (a panicking helper counts as [`KernelError::BadShape`]).
fn on_two_threads<A: Send, B>(
    lo: impl FnOnce() -> Result<A, KernelError> + Send,
    hi: impl FnOnce() -> Result<B, KernelError>,
) -> Result<(A, B), KernelError> {
    std::thread::scope(|sc| {
        let h = sc.spawn(lo);
        let b = hi();
        let a = h.join().unwrap_or(Err(KernelError::BadShape));
        Ok((a?, b?))
    })
}

/// Copies `len` values of each channel: from `src` (channels of `src_chan` values, starting
/// at `src_at`) into `dst` (channels of `dst_chan`, at `dst_at`). How the halves of a split
/// go back into the whole output.
fn copy_channels(
    dst: &mut [i8],
    (dst_chan, dst_at): (usize, usize),
    src: &[i8],
    (src_chan, src_at): (usize, usize),
    len: usize,
) -> Result<(), KernelError> {
    for (d, s) in dst
        .chunks_exact_mut(dst_chan.max(1))
        .zip(src.chunks_exact(src_chan.max(1)))
    {
        match (d.get_mut(dst_at..dst_at + len), s.get(src_at..src_at + len)) {
            (Some(d), Some(s)) => d.copy_from_slice(s),
            _ => return Err(KernelError::BadShape),
        }
    }
    Ok(())
}

/// Runs `run(first output channel, shape, params, out)` on the two output-channel halves of a
/// conv, the first on a scoped helper thread and the second here; unsplit (on this thread) below `min` output channels or when the
/// arguments do not split (the kernel then reports the error).
fn split_by_cout<S, P, T>(
    min: usize,
    shape: &S,
    p: &P,
    out: &mut [T],
    run: impl Fn(usize, &S, &P, &mut [T]) -> Result<(), KernelError> + Sync,
) -> Result<(), KernelError>
where
    S: CoutShape + Sync,
    P: SplitParams + Sync,
    T: Send,
{
    let cout = shape.cout();
    if cout < min || out.len() != shape.output_len() {
        return run(0, shape, p, out);
    }
    let lo = cout / 2;
    let Some((p0, p1)) = p.halves(lo, shape.weights_per_out()) else {
        return run(0, shape, p, out);
    };
    let (s0, s1) = (shape.with_cout(lo)?, shape.with_cout(cout - lo)?);
    let (o0, o1) = out.split_at_mut(lo * (shape.output_len() / cout));
    on_two_threads(|| run(0, &s0, &p0, o0), || run(lo, &s1, &p1, o1)).map(|_| ())
}

/// Fewest output x-planes a conv must have to be split by planes.
const MIN_SPLIT_PLANES: usize = 8;

/// One thread's slab of a conv split by x-planes: input planes `ia..ib` (copied), output
/// planes `xa..xb` kept, and the slab conv's output (its plane `j` is output plane `ia + j`).
struct Slab {
    ia: usize,
    xa: usize,
    xb: usize,
    out: Vec<i8>,
}

/// Runs the stride-1 int8 conv `shape` on the input planes that output planes `xa..xb` read
/// (`rows`: the whole conv's window, or `None` for every row).
fn run_slab(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: Option<&RowWindow>,
    (xa, xb): (usize, usize),
) -> Result<Slab, KernelError> {
    let (d_in, (k, pad, dil)) = (shape.input(), (shape.k(), shape.pad(), shape.dil()));
    let plane = d_in.y * d_in.z;
    let ia = xa.saturating_sub(pad);
    let ib = (xb + (k - 1) * dil).saturating_sub(pad).min(d_in.x);
    if ia >= ib {
        return Err(KernelError::BadShape);
    }
    let mut sub_in = Vec::with_capacity(shape.cin() * (ib - ia) * plane);
    for ch in input.chunks_exact(d_in.x * plane).take(shape.cin()) {
        sub_in.extend_from_slice(
            ch.get(ia * plane..ib * plane)
                .ok_or(KernelError::BadShape)?,
        );
    }
    let sub = Conv3dShape::new(
        shape.cin(),
        shape.cout(),
        Dims3 { x: ib - ia, ..d_in },
        k,
        1,
        pad,
        dil,
    )?;
    let mut out = vec![0i8; sub.output_len()];
    let k = kernels::select();
    match rows {
        Some(w) => {
            let w = w.planes(ia, sub.output().x).ok_or(KernelError::BadRange)?;
            k.conv3d_i8_rows(&sub, &sub_in, p, &w, &mut out)?;
        }
        None => k.conv3d_i8(&sub, &sub_in, p, &mut out)?,
    }
    Ok(Slab { ia, xa, xb, out })
}

/// Splits a stride-1 int8 3D conv by output x-planes over two threads (see the module docs);
/// `None` when it does not apply (stride, too few planes, lengths that do not match — the
/// caller then runs it unsplit and the kernel reports any error).
fn split_by_planes(
    shape: &Conv3dShape,
    input: &[i8],
    p: &ConvI8<'_>,
    rows: Option<&RowWindow>,
    out: &mut [i8],
) -> Option<Result<(), KernelError>> {
    let d_out = shape.output();
    if shape.stride() != 1
        || d_out.x < MIN_SPLIT_PLANES
        || input.len() != shape.input_len()
        || out.len() != shape.output_len()
    {
        return None;
    }
    // Balance the rows the window computes (every row without one).
    let work: Vec<usize> = (0..d_out.x)
        .map(|o| match rows {
            Some(w) => w.computed_in(o, d_out.y),
            None => d_out.y,
        })
        .collect();
    let total: usize = work.iter().sum();
    let mut acc = 0;
    let mut mid = d_out.x / 2;
    for (o, &n) in work.iter().enumerate() {
        acc += n;
        if 2 * acc >= total {
            mid = o + 1;
            break;
        }
    }
    let mid = mid.clamp(1, d_out.x - 1);
    let halves = on_two_threads(
        || run_slab(shape, input, p, rows, (0, mid)),
        || run_slab(shape, input, p, rows, (mid, d_out.x)),
    );
    let oplane = d_out.y * d_out.z;
    Some(halves.and_then(|(lo, hi)| {
        for slab in [lo, hi] {
            let sub_chan = slab.out.len() / shape.cout().max(1);
            copy_channels(
                out,
                (d_out.x * oplane, slab.xa * oplane),
                &slab.out,
                (sub_chan, (slab.xa - slab.ia) * oplane),
                (slab.xb - slab.xa) * oplane,
            )?;
        }
        Ok(())
    }))
}

/// Fewest voxels a pointwise kernel must have to be split by voxels.
const MIN_SPLIT_VOXELS: usize = 4096;

/// Voxels `v0..v1` of every channel of a `[c][voxels]` tensor, as a dense `[c][v1 - v0]` copy.
fn voxel_slab(t: &[i8], voxels: usize, (v0, v1): (usize, usize)) -> Option<Vec<i8>> {
    let mut out = Vec::with_capacity((t.len() / voxels.max(1)) * v1.saturating_sub(v0));
    for ch in t.chunks_exact(voxels.max(1)) {
        out.extend_from_slice(ch.get(v0..v1)?);
    }
    Some(out)
}

impl Kernels for TwoThreads {
    fn name(&self) -> &'static str {
        "two-threads"
    }

    slcf_core::kernel_methods! {
        // GDP and the warp maps run on one thread, on the best kernels of this target.
        fn gdp_int8(&self, cfg, q, lat, depth, vox_pix, vox_depth, out) {
            kernels::select().gdp_int8(cfg, q, lat, depth, vox_pix, vox_depth, out)
        }

        fn warp_map(&self, x, out) {
            kernels::select().warp_map(x, out)
        }

        fn conv3d_i8(&self, shape, input, p, out) {
            if shape.cout() < MIN_SPLIT_COUT_I8 {
                if let Some(r) = split_by_planes(shape, input, p, None, out) {
                    return r;
                }
            }
            let k = kernels::select();
            split_by_cout(MIN_SPLIT_COUT_I8, shape, p, out, |_, s, p, o| {
                k.conv3d_i8(s, input, p, o)
            })
        }

        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            if shape.cout() < MIN_SPLIT_COUT_I8 {
                if let Some(r) = split_by_planes(shape, input, p, Some(rows), out) {
                    return r;
                }
            }
            // The rows are the same for every output channel; each half takes its channels'
            // part of the skipped rows' value.
            let k = kernels::select();
            split_by_cout(MIN_SPLIT_COUT_I8, shape, p, out, |c0, s, p, o| {
                let part = rows.channels(c0, s.cout()).ok_or(KernelError::BadRange)?;
                k.conv3d_i8_rows(s, input, p, &part, o)
            })
        }

        fn conv2d_i8(&self, shape, input, p, out) {
            let k = kernels::select();
            split_by_cout(MIN_SPLIT_COUT_I8, shape, p, out, |_, s, p, o| {
                k.conv2d_i8(s, input, p, o)
            })
        }

        fn conv3d_f32(&self, shape, input, p, out) {
            let k = kernels::select();
            split_by_cout(MIN_SPLIT_COUT, shape, p, out, |_, s, p, o| {
                k.conv3d_f32(s, input, p, o)
            })
        }

        fn conv2d_f32(&self, shape, input, p, out) {
            let k = kernels::select();
            split_by_cout(MIN_SPLIT_COUT, shape, p, out, |_, s, p, o| {
                k.conv2d_f32(s, input, p, o)
            })
        }

        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            use kernels::FusionInput;
            let k = kernels::select();
            let v = shape.voxels();
            if v < MIN_SPLIT_VOXELS
                || a.len() != shape.ca() * v
                || out.len() != shape.cout() * v
                || matches!(b, FusionInput::Dense(d) if d.len() != shape.cb() * v)
                || matches!(b, FusionInput::Gather { src, map }
                    if map.len() != v || src.len() != shape.cb() * v
                        || map.iter().any(|&m| m != kernels::OUTSIDE && m as usize >= v))
            {
                return k.fusion1x1_i8(shape, a, b, p, out);
            }
            let half = |v0: usize, v1: usize| {
                let sub = kernels::FusionShape::new(shape.ca(), shape.cb(), shape.cout(), v1 - v0)?;
                let sa = voxel_slab(a, v, (v0, v1)).ok_or(KernelError::BadShape)?;
                let dense;
                let sb = match b {
                    FusionInput::Dense(d) => {
                        dense = voxel_slab(d, v, (v0, v1)).ok_or(KernelError::BadShape)?;
                        FusionInput::Dense(&dense[..])
                    }
                    FusionInput::Gather { src, map } => {
                        // The kernel wants the source on the output grid: gather this half's
                        // voxels here (outside = the zero point, a real zero, as in the kernel).
                        let part = map.get(v0..v1).ok_or(KernelError::BadShape)?;
                        let zp = p.zp_in.clamp(-128, 127) as i8;
                        dense = src
                            .chunks_exact(v)
                            .flat_map(|ch| {
                                part.iter()
                                    .map(move |&m| ch.get(m as usize).copied().unwrap_or(zp))
                            })
                            .collect::<Vec<i8>>();
                        FusionInput::Dense(&dense[..])
                    }
                    FusionInput::Broadcast(c) => FusionInput::Broadcast(c),
                };
                let mut o = vec![0i8; shape.cout() * (v1 - v0)];
                k.fusion1x1_i8(&sub, &sa, sb, p, &mut o)?;
                Ok(o)
            };
            let mid = v / 2;
            let (lo, hi) = on_two_threads(|| half(0, mid), || half(mid, v))?;
            copy_channels(out, (v, 0), &lo, (mid, 0), mid)?;
            copy_channels(out, (v, mid), &hi, (v - mid, 0), v - mid)
        }

        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            kernels::select().add_upsampled_i8(channels, fine, acc, src, q)
        }

        fn class_argmax_i8(&self, shape, input, p, labels) {
            let k = kernels::select();
            let v = shape.voxels();
            if v < MIN_SPLIT_VOXELS || input.len() != shape.cin() * v || labels.len() != v {
                return k.class_argmax_i8(shape, input, p, labels);
            }
            let mid = v / 2;
            let half = |v0: usize, v1: usize, part: &mut [u8]| {
                let sub = kernels::PointwiseShape::new(shape.cin(), shape.cout(), v1 - v0)?;
                let si = voxel_slab(input, v, (v0, v1)).ok_or(KernelError::BadShape)?;
                k.class_argmax_i8(&sub, &si, p, part)
            };
            let (l0, l1) = labels.split_at_mut(mid);
            on_two_threads(|| half(0, mid, l0), || half(mid, v, l1)).map(|_| ())
        }

        fn fusion1x1_f32(&self, shape, a, b, p, out) {
            kernels::select().fusion1x1_f32(shape, a, b, p, out)
        }

        fn add_upsampled_f32(&self, channels, fine, acc, src) {
            kernels::select().add_upsampled_f32(channels, fine, acc, src)
        }

        fn class_argmax_f32(&self, shape, input, p, labels) {
            kernels::select().class_argmax_f32(shape, input, p, labels)
        }
    }
}
