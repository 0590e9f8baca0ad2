//! Fast f32 kernels for the host's float engines (f32 and f16 models): a [`Kernels`]
//! implementation whose f32 convolutions, fusion convs and class conv run the trainer's
//! SIMD conv kernels ([`crate::train::fast`]: the AVX2 + FMA direct "shift" kernel for every
//! conv with a kernel larger than 1, a GEMM — the `gemm` crate, which picks AVX2 / AVX-512 at
//! run time — for the pointwise ones), on rayon's pool. The int8 kernels, GDP and the warp
//! maps are the core's best ones for this CPU (`kernels::select()`), so one object serves
//! every precision.
//!
//! Why on the host and not in `slcf-core`: these kernels need scratch memory (the padded,
//! parity-split input of the shift layout; the GEMM's packed panels; the logits of the class
//! conv) and threads, which the `no_std`, heap-free core does not have; the float engines are
//! accuracy tools that only run on a desktop (the firmware runs int8), so the core keeps its
//! scalar f32 reference and the host plugs these in through the same interface.
//!
//! Numerics (docs/kernels.md, "Fast f32 kernels"): fused multiply-adds and another order of
//! summation than the reference's, so the results are not bit-identical to
//! [`reference_f32`] — the bar is a relative L2 error of at
//! most 1e-5 per layer and labels at least 99.99 % equal on real frames (tests:
//! `host/tests/float_kernels.rs`). ReLU is `max(0, x)`; ties of the class argmax go to the
//! smallest class, as in the reference.
//!
//! Bad input is never a panic here: any slice whose length does not fit the shape, or a gather
//! map with an entry outside the source, is handed to the reference kernel, which returns the
//! typed error.

use slcf_core::kernels::{
    self, reference_f32, Conv2dShape, Conv3dShape, ConvF32, FusionInput, Kernels, OUTSIDE,
};

use crate::train::fast::conv::{forward_parts, matmul, ConvGeom};
use crate::train::fast::conv_op::forward_kernel;

/// The kernels the host runs `model` with: [`FAST_FLOAT`] for an f32 or f16 model, the
/// core's best kernels for this CPU for an int8 one (they are the same for int8).
pub fn for_model(model: &slcf_core::model::ModelFile<'_>) -> &'static dyn Kernels {
    if model.config().precision == slcf_core::config::Precision::Int8 {
        kernels::select()
    } else {
        &FAST_FLOAT
    }
}

/// Runs `f` with the fast float kernels limited to `threads` threads (a rayon pool of that
/// size, installed for the call): how `slcf bench` times them on one or two threads.
pub fn with_threads<R: Send>(
    threads: usize,
    f: impl FnOnce() -> R + Send,
) -> Result<R, rayon::ThreadPoolBuildError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()?;
    Ok(pool.install(f))
}

/// The fast float kernels (see the module docs).
#[derive(Clone, Copy, Debug, Default)]
pub struct FastFloat;

/// The fast float kernels as a static (`Engine::set_kernels` takes `&'static dyn Kernels`).
pub static FAST_FLOAT: FastFloat = FastFloat;

/// The trainer's geometry of a core 3D conv shape (`None` when it does not describe the same
/// output, which the reference then reports).
fn geom3(s: &Conv3dShape) -> Option<ConvGeom> {
    let i = s.input();
    let g = ConvGeom::new(
        s.cin(),
        s.cout(),
        [i.x, i.y, i.z],
        [s.k(); 3],
        [s.stride(); 3],
        [s.pad(); 3],
        [s.dil(); 3],
    )
    .ok()?;
    let o = s.output();
    (g.out == [o.x, o.y, o.z]).then_some(g)
}

/// The trainer's geometry of a core 2D conv shape, as a 3D one over `[1, rows, cols]`.
fn geom2(s: &Conv2dShape) -> Option<ConvGeom> {
    let i = s.input();
    let g = ConvGeom::new(
        s.cin(),
        s.cout(),
        [1, i.h, i.w],
        [1, s.k(), s.k()],
        [1, s.stride(), s.stride()],
        [0, s.pad(), s.pad()],
        [1, s.dil(), s.dil()],
    )
    .ok()?;
    let o = s.output();
    (g.out == [1, o.h, o.w]).then_some(g)
}

/// Whether the slices fit `g` (input, weights, bias, output lengths).
fn fits(g: &ConvGeom, input: &[f32], p: &ConvF32<'_>, out: &[f32]) -> bool {
    input.len() == g.cin * g.in_len()
        && p.weights.len() == g.weight_len()
        && p.bias.len() == g.cout
        && out.len() == g.cout * g.out_len()
}

/// The second input of a fusion conv as a dense `[cb][voxels]` tensor (`None` when a slice
/// or a map entry does not fit, which the reference then reports).
fn dense_b(b: &FusionInput<'_, f32>, cb: usize, voxels: usize) -> Option<Vec<f32>> {
    match *b {
        FusionInput::Dense(v) => (v.len() == cb * voxels).then(|| v.to_vec()),
        FusionInput::Broadcast(values) => (values.len() == cb).then(|| {
            values
                .iter()
                .flat_map(|&v| std::iter::repeat_n(v, voxels))
                .collect()
        }),
        FusionInput::Gather { src, map } => {
            if src.len() != cb * voxels || map.len() != voxels {
                return None;
            }
            if map.iter().any(|&i| i != OUTSIDE && i as usize >= voxels) {
                return None;
            }
            let mut out = vec![0f32; cb * voxels];
            for (o, s) in out.chunks_exact_mut(voxels).zip(src.chunks_exact(voxels)) {
                for (o, &i) in o.iter_mut().zip(map) {
                    if i != OUTSIDE {
                        *o = s[i as usize];
                    }
                }
            }
            Some(out)
        }
    }
}

/// The per-voxel half of the float GDP, computed once for all channels: each FoV voxel's
/// weight (`gdp::weight_f32`, the reference's formula) and its cell in each lateral map.
struct GdpPlan {
    /// Lateral channels.
    c: usize,
    /// `(voxel, weight, [cell in map 0, 1, 2])` of every voxel inside the FoV.
    inside: Vec<(u32, f32, [u32; 3])>,
    /// Floats per channel plane of each lateral map.
    planes: [usize; 3],
    /// L1 voxels.
    voxels: usize,
}

/// The [`GdpPlan`] of one frame, or `None` where anything does not fit the configuration (a
/// length, a pixel index), which the reference then reports as its typed error.
fn gdp_plan(
    cfg: &slcf_core::config::Config,
    lat: [&[f32]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: usize,
) -> Option<GdpPlan> {
    cfg.validate().ok()?;
    let c = usize::from(cfg.lat);
    let img = cfg.image();
    let voxels = cfg.grid(0).len();
    let dims = [0, 1, 2].map(|s| cfg.lateral_dims(s));
    let fits = (0..3).all(|s| lat[s].len() == c * dims[s].len())
        && depth.len() == img.len()
        && vox_pix.len() == voxels
        && vox_depth.len() == voxels
        && out == c * voxels;
    if !fits {
        return None;
    }
    let mut inside = Vec::with_capacity(voxels);
    for (v, (&p, &z)) in vox_pix.iter().zip(vox_depth).enumerate() {
        if p == slcf_core::gdp::NO_PIXEL {
            continue;
        }
        let p = p as usize;
        let d = *depth.get(p)?;
        let (row, col) = (p / img.w, p % img.w);
        let cell = [0, 1, 2].map(|s| {
            let (ld, stride) = (dims[s], slcf_core::config::Config::lateral_stride(s));
            ((row / stride).min(ld.h - 1) * ld.w + (col / stride).min(ld.w - 1)) as u32
        });
        inside.push((v as u32, slcf_core::gdp::weight_f32(cfg, z, d), cell));
    }
    Some(GdpPlan {
        c,
        inside,
        planes: dims.map(|d| d.len()),
        voxels,
    })
}

/// The float GDP from its plan, one output channel per rayon task: `out[ch][v] = w(v) *
/// (lat0 + lat1 + lat2)` at the voxel's cells, summed in the reference's order (bit for bit
/// the reference's value), 0 outside the FoV.
fn gdp_run(plan: &GdpPlan, lat: [&[f32]; 3], out: &mut [f32]) {
    use rayon::prelude::*;
    out.par_chunks_mut(plan.voxels)
        .enumerate()
        .take(plan.c)
        .for_each(|(ch, o)| {
            o.fill(0.0);
            let maps = [0, 1, 2].map(|s| &lat[s][ch * plan.planes[s]..(ch + 1) * plan.planes[s]]);
            for &(v, w, cell) in &plan.inside {
                let mut sum = 0.0f32;
                for s in 0..3 {
                    sum += maps[s].get(cell[s] as usize).copied().unwrap_or(0.0);
                }
                if let Some(o) = o.get_mut(v as usize) {
                    *o = w * sum;
                }
            }
        });
}

/// Voxels per task of the class conv: its logits (`classes x CLASS_CHUNK` floats, 320 KiB for
/// 20 classes) stay in cache between the GEMM and the argmax.
const CLASS_CHUNK: usize = 4096;

/// The class conv + argmax over chunks of voxels in parallel: per chunk, the logits by GEMM,
/// then bias, ReLU and the argmax (strictly greater wins: ties to the smaller class, a NaN
/// never wins). The slices were checked against `g` by the caller.
fn class_argmax_chunks(g: &ConvGeom, input: &[f32], p: &ConvF32<'_>, labels: &mut [u8]) {
    use rayon::prelude::*;
    let (cin, classes, vox) = (g.cin, g.cout, g.out_len());
    labels
        .par_chunks_mut(CLASS_CHUNK)
        .enumerate()
        .for_each(|(i, lab)| {
            let (v0, n) = (i * CLASS_CHUNK, lab.len());
            let mut logits = vec![0f32; classes * n];
            matmul(
                (classes, n, cin),
                &mut logits,
                (n, 1),
                false,
                p.weights,
                (cin, 1),
                &input[v0..],
                (vox, 1),
            );
            for (row, &b) in logits.chunks_exact_mut(n).zip(p.bias) {
                for v in row.iter_mut() {
                    *v += b;
                    if p.relu {
                        *v = v.max(0.0);
                    }
                }
            }
            lab.fill(0);
            let (first, rest) = logits.split_at(n);
            let mut best = first.to_vec();
            for (c, row) in rest.chunks_exact(n).enumerate() {
                for ((b, l), &v) in best.iter_mut().zip(lab.iter_mut()).zip(row) {
                    if v > *b {
                        *b = v;
                        *l = (c + 1) as u8;
                    }
                }
            }
        });
}

/// A pointwise geometry of `cin -> cout` over `voxels` positions.
fn pointwise(cin: usize, cout: usize, voxels: usize) -> Option<ConvGeom> {
    ConvGeom::new(cin, cout, [1, 1, voxels], [1; 3], [1; 3], [0; 3], [1; 3]).ok()
}

impl Kernels for FastFloat {
    fn name(&self) -> &'static str {
        "fast-float"
    }

    slcf_core::kernel_methods! {
        fn conv2d_f32(&self, shape, input, p, out) {
            match geom2(shape) {
                Some(g) if fits(&g, input, p, out) => {
                    forward_kernel(&g, input, p.weights, p.bias, p.relu, out);
                    Ok(())
                }
                _ => reference_f32::conv2d(shape, input, p, out),
            }
        }

        fn conv3d_f32(&self, shape, input, p, out) {
            match geom3(shape) {
                Some(g) if fits(&g, input, p, out) => {
                    forward_kernel(&g, input, p.weights, p.bias, p.relu, out);
                    Ok(())
                }
                _ => reference_f32::conv3d(shape, input, p, out),
            }
        }

        fn fusion1x1_f32(&self, shape, a, b, p, out) {
            let (ca, cb, cout, vox) = (shape.ca(), shape.cb(), shape.cout(), shape.voxels());
            let g = pointwise(ca + cb, cout, vox);
            let dense = dense_b(&b, cb, vox);
            match (g, dense) {
                (Some(g), Some(bd))
                    if a.len() == ca * vox
                        && p.weights.len() == shape.weight_len()
                        && p.bias.len() == cout
                        && out.len() == cout * vox =>
                {
                    forward_parts(&g, &[a, &bd], p.weights, p.bias, p.relu, out);
                    Ok(())
                }
                _ => reference_f32::fusion1x1(shape, a, b, p, out),
            }
        }

        fn class_argmax_f32(&self, shape, input, p, labels) {
            let (cin, classes, vox) = (shape.cin(), shape.cout(), shape.voxels());
            match pointwise(cin, classes, vox) {
                Some(g)
                    if classes <= 256
                        && input.len() == cin * vox
                        && p.weights.len() == classes * cin
                        && p.bias.len() == classes
                        && labels.len() == vox =>
                {
                    class_argmax_chunks(&g, input, p, labels);
                    Ok(())
                }
                _ => reference_f32::class_argmax(shape, input, p, labels),
            }
        }

        fn gdp_f32(&self, cfg, lat, depth, vox_pix, vox_depth, out) {
            match gdp_plan(cfg, lat, depth, vox_pix, vox_depth, out.len()) {
                Some(plan) => {
                    gdp_run(&plan, lat, out);
                    Ok(())
                }
                None => slcf_core::gdp::gdp_f32(cfg, lat, depth, vox_pix, vox_depth, out),
            }
        }

        // Everything else: the core's best kernels for this CPU.

        fn conv2d_i8(&self, shape, input, p, out) {
            kernels::select().conv2d_i8(shape, input, p, out)
        }

        fn conv3d_i8(&self, shape, input, p, out) {
            kernels::select().conv3d_i8(shape, input, p, out)
        }

        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            kernels::select().conv3d_i8_rows(shape, input, p, rows, out)
        }

        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            kernels::select().fusion1x1_i8(shape, a, b, p, out)
        }

        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            kernels::select().add_upsampled_i8(channels, fine, acc, src, q)
        }

        fn class_argmax_i8(&self, shape, input, p, labels) {
            kernels::select().class_argmax_i8(shape, input, p, labels)
        }

        fn gdp_int8(&self, cfg, q, lat, depth, vox_pix, vox_depth, out) {
            kernels::select().gdp_int8(cfg, q, lat, depth, vox_pix, vox_depth, out)
        }

        fn warp_map(&self, x, out) {
            kernels::select().warp_map(x, out)
        }
    }
}
