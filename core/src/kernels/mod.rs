//! Compute kernels of the engine: one interface, a scalar reference, optimized families.
//!
//! The design follows tract-linalg: every operation the graph needs is a method of the
//! [`Kernels`] trait. [`Reference`] implements all of them with the generic scalar kernels of
//! [`reference_f32`] and [`reference_i8`] (the trait's default methods). An optimized
//! implementation (x86 AVX2 / AVX-512 VNNI in `x86`, aarch64 NEON in `neon`, the Armv7E-M DSP
//! kernels in `m7`) overrides only the methods and shapes it accelerates, falls back to the
//! reference for everything else, and is tested against the reference bit for bit on the int8
//! path by the one [`conformance`] suite. [`select`] returns the best implementation available on the build
//! target. Every int8 implementation runs the same argument checks first (`checks.rs`: same
//! errors, same order); the SIMD families share their requantization constants (`simd.rs`).
//! `unsafe` is allowed in `x86`, `neon` and `m7` only (`docs/kernels.md`).
//!
//! Conventions shared by every kernel (see `docs/contracts.md`):
//!
//! - activations are channel-major planes: volumes `[c][x][y][z]` (z fastest), images
//!   `[c][row][col]`; a 2D conv is the 3D loop nest with a trivial leading axis;
//! - weights are `[cout][cin][k...]`, bias `[cout]`;
//! - padding is zero in the real domain (for int8: the input zero point);
//! - every kernel writes into caller slices, checks all lengths once up front and returns a
//!   [`KernelError`] on a mismatch; after the checks nothing can panic and nothing allocates;
//! - int8 requantization is integer-only, gemmlowp/TFLite style ([`requant`]); the shift
//!   convention everywhere in this crate is a **right** shift (positive = right), which is what
//!   the model file stores as `L.s` (TFLite's `shift` is the negation of ours).

// `unsafe` only in the SIMD and DSP families (intrinsics, inline assembly; each `unsafe` block
// with its `// SAFETY:` argument); the scalar kernels, the checks and the suite forbid it.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
#[forbid(unsafe_code)]
mod add_lut;
#[cfg(any(target_arch = "arm", test))]
#[forbid(unsafe_code)]
mod add_terms;
#[forbid(unsafe_code)]
mod checks;
#[forbid(unsafe_code)]
pub mod conformance;
#[forbid(unsafe_code)]
mod direct;
#[cfg(any(target_arch = "arm", test))]
#[allow(unsafe_code)]
pub mod m7;
#[forbid(unsafe_code)]
mod methods;
#[cfg(any(target_arch = "aarch64", test))]
#[allow(unsafe_code)]
pub mod neon;
#[forbid(unsafe_code)]
pub mod reference_f32;
#[forbid(unsafe_code)]
pub mod reference_i8;
#[forbid(unsafe_code)]
pub mod requant;
#[forbid(unsafe_code)]
pub mod rows;
#[forbid(unsafe_code)]
pub mod shapes;
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
#[forbid(unsafe_code)]
mod simd;
#[cfg(test)]
#[forbid(unsafe_code)]
pub(crate) mod testutil;
#[forbid(unsafe_code)]
pub mod upsample;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub mod x86;

pub use requant::AddQuant;
pub use rows::{Column, RowWindow};
pub use shapes::{Conv2dShape, Conv3dShape, FusionShape, PointwiseShape};

/// The network input of the int8 path: interleaved RGB bytes `image` (3 per pixel) to three
/// planes of `n` int8 values `v - 128` in `dst` (`[c][pixel]`). Pixels beyond `image` or
/// `dst` are not written. The plane-split loop is the one the compiler turns into `ld3`
/// deinterleaving loads; `v ^ 0x80` is `v - 128` as int8.
pub fn image_to_planes_i8(image: &[u8], n: usize, dst: &mut [i8]) {
    if dst.len() == 3 * n {
        let (r, gb) = dst.split_at_mut(n);
        let (g, b) = gb.split_at_mut(n);
        for (((px, r), g), b) in image
            .chunks_exact(3)
            .zip(r.iter_mut())
            .zip(g.iter_mut())
            .zip(b.iter_mut())
        {
            *r = (px[0] ^ 0x80) as i8;
            *g = (px[1] ^ 0x80) as i8;
            *b = (px[2] ^ 0x80) as i8;
        }
        return;
    }
    for (p, px) in image.chunks_exact(3).enumerate() {
        for (c, &v) in px.iter().enumerate() {
            if let Some(d) = dst.get_mut(c * n + p) {
                *d = (i16::from(v) - 128) as i8;
            }
        }
    }
}

/// Largest kernel size along one axis the kernels accept (the network uses 1 and 3).
///
/// Bounded so that the per-axis tap tables live on the stack.
pub const MAX_K: usize = 7;

/// Largest number of taps per output (`cin * k^dims`, or `ca + cb` for the fusion conv) of an
/// int8 kernel: `MAX_I8_TAPS * 128 * 255 < 2^30`, so the i32 accumulator cannot overflow.
pub const MAX_I8_TAPS: usize = 1 << 15;

/// Gather-map entry meaning "outside the source volume": the gathered value is a real zero.
///
/// Equal to the warp map's `OUTSIDE` of `docs/contracts.md`.
pub const OUTSIDE: u32 = u32::MAX;

/// Length of the stack accumulator rows of the reference kernels (elements along the fastest
/// axis processed at once).
pub(crate) const CHUNK: usize = 64;

/// Which caller slice a [`KernelError::Len`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Buffer {
    /// The (first) input activation.
    Input,
    /// The second input of the fusion conv or of an add.
    SecondInput,
    /// The output activation (or the in-place accumulator of an add).
    Output,
    /// Conv weights.
    Weights,
    /// Conv bias.
    Bias,
    /// Per-channel requantization multipliers.
    Multipliers,
    /// Per-channel requantization shifts.
    Shifts,
    /// The gather (warp) map.
    GatherMap,
    /// The u8 label output of an argmax.
    Labels,
    /// The logits output of a class conv.
    Logits,
}

/// Errors of the kernels: a shape that cannot be computed or a slice of the wrong size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelError {
    /// A dimension, channel count, kernel size, stride or dilation is zero, the output would be
    /// empty, or a size overflows `usize`.
    BadShape,
    /// Kernel size above [`MAX_K`].
    KernelTooLarge,
    /// A [`crate::config::ConvSpec`] of the wrong dimensionality for the shape type.
    WrongDims {
        /// Dimensionality of the shape type (2 or 3).
        expected: u8,
        /// `ConvSpec::dims`.
        got: u8,
    },
    /// A caller slice has the wrong length (in elements).
    Len {
        /// Which slice.
        buffer: Buffer,
        /// Required length.
        expected: usize,
        /// Length passed.
        got: usize,
    },
    /// An int8 zero point outside `-128..=127`.
    BadZeroPoint,
    /// A negative quantized multiplier, or a real multiplier that is negative, not finite or
    /// at least 2^31 (cannot be represented as Q31 with a shift in `-31..=31`).
    BadMultiplier,
    /// A requantization shift outside `-31..=31`.
    BadShift,
    /// A gather-map entry that is neither a source voxel nor [`OUTSIDE`].
    GatherIndex {
        /// Output voxel (flat index) whose map entry is bad.
        voxel: usize,
    },
    /// An int8 conv with more than [`MAX_I8_TAPS`] taps per output.
    TooManyTaps,
    /// More than 256 classes (labels are u8).
    TooManyClasses,
    /// A voxel range that is empty-reversed or exceeds the volume.
    BadRange,
}

/// Checks one slice length.
pub(crate) fn check_len(buffer: Buffer, expected: usize, got: usize) -> Result<(), KernelError> {
    if expected == got {
        Ok(())
    } else {
        Err(KernelError::Len {
            buffer,
            expected,
            got,
        })
    }
}

/// Parameters of an f32 conv: weights `[cout][cin][k...]`, bias `[cout]`, ReLU epilogue.
#[derive(Clone, Copy, Debug)]
pub struct ConvF32<'a> {
    /// Weights `[cout][cin][k...]` (`[cout][ca + cb]` for the fusion conv).
    pub weights: &'a [f32],
    /// Bias, one per output channel.
    pub bias: &'a [f32],
    /// Apply `max(0, x)` to the output.
    pub relu: bool,
}

/// Parameters of an int8 conv (the arithmetic: `docs/kernels.md`, `docs/contracts.md`).
///
/// Real-valued model: `y = s_out * (q_y - zp_out)`, `x = s_in * (q_x - zp_in)`,
/// `w = s_w[c] * q_w` (symmetric per output channel), `b = s_in * s_w[c] * bias[c]`. The kernel
/// computes `acc = bias[c] + sum w * (x - zp_in)` in i32 over the valid taps, then
/// `q_y = clamp(mbqm(acc, mult[c], shift[c]) + zp_out)` with
/// `mult[c] * 2^(-31 - shift[c]) ~= s_in * s_w[c] / s_out` (see [`requant`]).
#[derive(Clone, Copy, Debug)]
pub struct ConvI8<'a> {
    /// Weights `[cout][cin][k...]` (`[cout][ca + cb]` for the fusion conv), zero point 0.
    pub weights: &'a [i8],
    /// Bias in units of `s_in * s_w[c]`, one per output channel.
    pub bias: &'a [i32],
    /// Q31 multipliers (`>= 0`), one per output channel.
    pub mult: &'a [i32],
    /// Right shifts in `-31..=31` (negative = left), one per output channel.
    pub shift: &'a [i32],
    /// Input zero point (`-128..=127`).
    pub zp_in: i32,
    /// Output zero point (`-128..=127`).
    pub zp_out: i32,
    /// ReLU, applied as a lower clamp at `zp_out`.
    pub relu: bool,
}

/// The second input of the concat-by-fusion 1x1x1 conv (the hidden state).
///
/// Channel `j` of this input meets weight column `ca + j`.
#[derive(Clone, Copy, Debug)]
pub enum FusionInput<'a, T> {
    /// A dense `[cb][voxels]` tensor on the output grid.
    Dense(&'a [T]),
    /// `b[j][v] = src[j][map[v]]`, or a real zero where `map[v] == OUTSIDE`; `src` is
    /// `[cb][voxels]` on the output grid (the previous hidden state), `map` has one entry per
    /// output voxel. This is how the warped hidden state enters without being materialized.
    Gather {
        /// Source tensor `[cb][src_voxels]`.
        src: &'a [T],
        /// One source voxel index per output voxel, or [`OUTSIDE`].
        map: &'a [u32],
    },
    /// `b[j][v] = values[j]` for every voxel: the learned per-channel initial state.
    Broadcast(&'a [T]),
}

/// One interface to every kernel of the engine, in f32 and int8.
///
/// The default methods are the scalar reference kernels; an optimized implementation overrides
/// what it accelerates. Errors are those of the reference functions named in each method.
pub trait Kernels: Sync {
    /// Human-readable name of the implementation (for reports).
    fn name(&self) -> &'static str;

    crate::kernel_methods! {
        /// 2D conv with fused bias + optional ReLU ([`reference_f32::conv2d`]).
        fn conv2d_f32(&self, shape, input, p, out) {
            reference_f32::conv2d(shape, input, p, out)
        }

        /// 3D conv with fused bias + optional ReLU ([`reference_f32::conv3d`]).
        fn conv3d_f32(&self, shape, input, p, out) {
            reference_f32::conv3d(shape, input, p, out)
        }

        /// Concat-by-fusion 1x1x1 conv ([`reference_f32::fusion1x1`]).
        fn fusion1x1_f32(&self, shape, a, b, p, out) {
            reference_f32::fusion1x1(shape, a, b, p, out)
        }

        /// `acc += up2(src)` in place ([`reference_f32::add_upsampled`]).
        fn add_upsampled_f32(&self, channels, fine, acc, src) {
            reference_f32::add_upsampled(channels, fine, acc, src)
        }

        /// Class 1x1x1 conv + argmax per voxel ([`reference_f32::class_argmax`]).
        fn class_argmax_f32(&self, shape, input, p, labels) {
            reference_f32::class_argmax(shape, input, p, labels)
        }

        /// 2D int8 conv ([`reference_i8::conv2d`]).
        fn conv2d_i8(&self, shape, input, p, out) {
            reference_i8::conv2d(shape, input, p, out)
        }

        /// 3D int8 conv ([`reference_i8::conv3d`]).
        fn conv3d_i8(&self, shape, input, p, out) {
            reference_i8::conv3d(shape, input, p, out)
        }

        /// 3D int8 conv that computes only the output rows of `rows` and writes the
        /// all-zero-point value `requant(bias[c])` to the others ([`reference_i8::conv3d_rows`]):
        /// bit-identical to [`Kernels::conv3d_i8`] when `rows` is [`RowWindow::active`] of this
        /// `input` (the FoV saving, see [`rows`]).
        fn conv3d_i8_rows(&self, shape, input, p, rows, out) {
            reference_i8::conv3d_rows(shape, input, p, rows, out)
        }

        /// int8 concat-by-fusion 1x1x1 conv ([`reference_i8::fusion1x1`]).
        fn fusion1x1_i8(&self, shape, a, b, p, out) {
            reference_i8::fusion1x1(shape, a, b, p, out)
        }

        /// int8 `acc = acc + up2(src)` in place, TFLite Add style
        /// ([`reference_i8::add_upsampled`]).
        fn add_upsampled_i8(&self, channels, fine, acc, src, q) {
            reference_i8::add_upsampled(channels, fine, acc, src, q)
        }

        /// int8 class 1x1x1 conv + argmax per voxel ([`reference_i8::class_argmax`]).
        fn class_argmax_i8(&self, shape, input, p, labels) {
            reference_i8::class_argmax(shape, input, p, labels)
        }

        /// The int8 Gaussian depth projection ([`crate::gdp::gdp_int8_scalar`], the reference;
        /// layouts and checks there).
        fn gdp_int8(&self, cfg, q, lat, depth, vox_pix, vox_depth, out) {
            crate::gdp::gdp_int8_scalar(cfg, q, lat, depth, vox_pix, vox_depth, out)
        }

        /// The float Gaussian depth projection ([`crate::gdp::gdp_f32`], the reference; layouts
        /// and checks there).
        fn gdp_f32(&self, cfg, lat, depth, vox_pix, vox_depth, out) {
            crate::gdp::gdp_f32(cfg, lat, depth, vox_pix, vox_depth, out)
        }

        /// The warp map of a prepared transform ([`crate::warp::warp_map_scalar`], the
        /// reference): the previous-grid voxel of every current voxel; returns how many land
        /// inside.
        fn warp_map(&self, x, out) {
            crate::warp::warp_map_scalar(x, out)
        }
    }
}

/// The scalar reference implementation: every method is the trait default.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

impl Kernels for Reference {
    fn name(&self) -> &'static str {
        "reference"
    }
}

/// The reference kernels as a static, for callers that want a `&'static dyn Kernels`.
pub static REFERENCE: Reference = Reference;

/// The best kernel implementation for the build target.
///
/// On x86-64 the CPU is probed once at run time (`cpuid`, no `std` needed) and the AVX-512
/// VNNI or AVX2 kernels of `x86` are returned when available; on aarch64 the NEON kernels of
/// `neon`; elsewhere (and on x86-64 CPUs without AVX2) [`Reference`]. Every implementation
/// gives the same int8 bits.
pub fn select() -> &'static dyn Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        x86::best()
    }
    #[cfg(target_arch = "aarch64")]
    {
        neon::best()
    }
    #[cfg(target_arch = "arm")]
    {
        m7::best()
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64", target_arch = "arm")))]
    {
        &REFERENCE
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    #[test]
    fn image_planes_match_the_pixel_loop() {
        let mut r = testutil::Rng::new(0x1a6e);
        for (n, extra) in [
            (1usize, 0usize),
            (7, 0),
            (64, 0),
            (1000, 0),
            (33, 2),
            (40, 5),
        ] {
            let image: Vec<u8> = (0..3 * n).map(|_| r.next_u64() as u8).collect();
            // `extra` shortens dst (the fallback loop).
            let len = 3 * n - extra.min(3 * n);
            let mut want = vec![9i8; len];
            for (p, px) in image.chunks_exact(3).enumerate() {
                for (c, &v) in px.iter().enumerate() {
                    if let Some(d) = want.get_mut(c * n + p) {
                        *d = (i16::from(v) - 128) as i8;
                    }
                }
            }
            let mut got = vec![9i8; len];
            image_to_planes_i8(&image, n, &mut got);
            assert_eq!(got, want, "n {n} extra {extra}");
        }
    }

    use super::conformance::{layer_input, layer_lens};
    use super::testutil::{thread_cpu_seconds, Rng};
    use super::*;
    use crate::config::{Dims3, LayerId, LAYERS, SLCF_S};

    #[test]
    fn select_returns_a_working_implementation() {
        let k = select();
        #[cfg(target_arch = "x86_64")]
        assert_eq!(k.name(), x86::best().name());
        #[cfg(target_arch = "aarch64")]
        assert_eq!(k.name(), "neon");
        #[cfg(target_arch = "arm")]
        assert_eq!(k.name(), "m7-dsp");
        #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64", target_arch = "arm")))]
        assert_eq!(k.name(), "reference");
        let shape = Conv3dShape::new(1, 1, Dims3 { x: 2, y: 2, z: 2 }, 1, 1, 0, 1).unwrap();
        let input = [1.0f32, -2.0, 3.0, -4.0, 5.0, -6.0, 7.0, -8.0];
        let mut out = [0.0f32; 8];
        let p = ConvF32 {
            weights: &[2.0],
            bias: &[0.5],
            relu: true,
        };
        k.conv3d_f32(&shape, &input, &p, &mut out).unwrap();
        assert_eq!(out, [2.5, 0.0, 6.5, 0.0, 10.5, 0.0, 14.5, 0.0]);
        let mut short = [0.0f32; 7];
        assert_eq!(
            k.conv3d_f32(&shape, &input, &p, &mut short),
            Err(KernelError::Len {
                buffer: Buffer::Output,
                expected: 8,
                got: 7
            })
        );
    }

    /// Rough single-thread CPU time of every conv of one SLCF-S frame through [`select`], in
    /// f32 and int8 (random weights). `cargo test --release -p slcf-core speed_slcf_s --
    /// --ignored --nocapture`.
    #[test]
    #[ignore]
    fn speed_slcf_s_frame_convs() {
        let k = select();
        let cfg = SLCF_S;
        let mut r = Rng::new(99);
        let (mut t_f, mut t_i) = (0.0, 0.0);
        for id in LAYERS {
            let spec = cfg.conv(id);
            let (in_len, out_len) = layer_lens(&cfg, id).unwrap();
            let mut xf = vec![0.0f32; in_len];
            r.fill_f32(&mut xf);
            let mut xi = vec![0i8; in_len];
            r.fill_i8(&mut xi, -128, 127);
            let mut wf = vec![0.0f32; spec.weight_len()];
            r.fill_f32(&mut wf);
            let mut wi = vec![0i8; spec.weight_len()];
            r.fill_i8(&mut wi, -127, 127);
            let bf = vec![0.1f32; spec.cout];
            let (bi, mi, si) = (
                vec![5i32; spec.cout],
                vec![1 << 30; spec.cout],
                vec![9; spec.cout],
            );
            let pf = ConvF32 {
                weights: &wf,
                bias: &bf,
                relu: spec.relu,
            };
            let pi = ConvI8 {
                weights: &wi,
                bias: &bi,
                mult: &mi,
                shift: &si,
                zp_in: -3,
                zp_out: 2,
                relu: spec.relu,
            };
            let mut of = vec![0.0f32; out_len];
            let mut oi = vec![0i8; out_len];
            let mut labels = vec![0u8; out_len / spec.cout.max(1)];
            let vox = in_len / spec.cin;
            let mut run = |f32_path: bool| {
                let c0 = thread_cpu_seconds().unwrap_or(0.0);
                match (layer_input(&cfg, id), id, f32_path) {
                    (_, LayerId::Cls, true) => {
                        let s = PointwiseShape::new(spec.cin, spec.cout, vox).unwrap();
                        k.class_argmax_f32(&s, &xf, &pf, &mut labels).unwrap();
                    }
                    (_, LayerId::Cls, false) => {
                        let s = PointwiseShape::new(spec.cin, spec.cout, vox).unwrap();
                        k.class_argmax_i8(&s, &xi, &pi, &mut labels).unwrap();
                    }
                    (_, LayerId::F1 | LayerId::F2, true) => {
                        let (h, rest) = xf.split_at(xf.len() / 2);
                        let s =
                            FusionShape::new(spec.cin / 2, spec.cin / 2, spec.cout, vox).unwrap();
                        k.fusion1x1_f32(&s, h, FusionInput::Dense(rest), &pf, &mut of)
                            .unwrap();
                    }
                    (_, LayerId::F1 | LayerId::F2, false) => {
                        let (h, rest) = xi.split_at(xi.len() / 2);
                        let s =
                            FusionShape::new(spec.cin / 2, spec.cin / 2, spec.cout, vox).unwrap();
                        k.fusion1x1_i8(&s, h, FusionInput::Dense(rest), &pi, &mut oi)
                            .unwrap();
                    }
                    (Ok(d), _, true) => k
                        .conv2d_f32(
                            &Conv2dShape::from_spec(&spec, d).unwrap(),
                            &xf,
                            &pf,
                            &mut of,
                        )
                        .unwrap(),
                    (Ok(d), _, false) => k
                        .conv2d_i8(
                            &Conv2dShape::from_spec(&spec, d).unwrap(),
                            &xi,
                            &pi,
                            &mut oi,
                        )
                        .unwrap(),
                    (Err(d), _, true) => k
                        .conv3d_f32(
                            &Conv3dShape::from_spec(&spec, d).unwrap(),
                            &xf,
                            &pf,
                            &mut of,
                        )
                        .unwrap(),
                    (Err(d), _, false) => k
                        .conv3d_i8(
                            &Conv3dShape::from_spec(&spec, d).unwrap(),
                            &xi,
                            &pi,
                            &mut oi,
                        )
                        .unwrap(),
                }
                thread_cpu_seconds().unwrap_or(0.0) - c0
            };
            let (tf, ti) = (run(true), run(false));
            t_f += tf;
            t_i += ti;
            let mmac = cfg.layer_macs(id) as f64 / 1e6;
            println!(
                "{:>5}: {mmac:7.1} MMAC  f32 {:7.1} ms  i8 {:7.1} ms",
                id.name(),
                tf * 1e3,
                ti * 1e3
            );
        }
        let g = cfg.frame_macs() as f64 / 1e9;
        println!(
            "frame: {g:.2} GMAC  f32 {:.0} ms ({:.2} GMAC/s)  i8 {:.0} ms ({:.2} GMAC/s)",
            t_f * 1e3,
            g / t_f,
            t_i * 1e3,
            g / t_i
        );
    }
}
