//! Gaussian-decay Depth-prior Projection (GDP, docs/conventions.md "Network" and "Numerics"): lifts the three
//! lateral 2D feature maps into the L1 voxel grid.
//!
//! For each L1 voxel `v` with pixel `p = vox_pix[v] != NO_PIXEL` (image space, `row * W + col`):
//!
//! ```text
//! G[c][v] = w(v) * sum_{s = 0, 1, 2} lat_s[c][min(row / stride_s, h_s - 1)][min(col / stride_s, w_s - 1)]
//! w(v)    = exp(-(z_v - d(p))^2 / (2 sigma^2))     z_v = vox_depth[v], d = the dense prior
//! w(v)    = no_prior_weight                        where d(p) == 0 (no prior at that pixel)
//! ```
//!
//! with `stride_s = Config::lateral_stride(s)` (4, 8, 16: the floor of the pixel coordinate
//! divided by the stride, the same gather as the float reference of the trainer) and
//! `(h_s, w_s) = Config::lateral_dims(s)`. Voxels outside the FoV (`NO_PIXEL`) get exactly 0.
//! Depths are in 1/256 m (docs/contracts.md), `sigma` in metres (`Config::sigma_m`).
//!
//! Layouts: laterals `[c][row][col]`, output `[c][voxel]` (flat voxel index of L1).
//!
//! Two implementations: [`gdp_f32`] (the float reference, weight by `expf`) and [`gdp_int8`]
//! (integer only: Q0.15 weight from the [`lut`] table, requantized with a Q31 multiplier).

pub mod lut;
#[cfg(any(target_arch = "aarch64", test))]
mod neon;

pub use lut::{build_lut, check_lut, lut_len, weight_q15, LUT_SHIFT, Q15_ONE};

use crate::config::Config;
pub use crate::fov::NO_PIXEL;
use crate::kernels::requant::{
    check_multiplier, check_zero_point, multiply_by_quantized_multiplier, quantize_multiplier,
};

/// Depth units per metre (1/256 m, docs/contracts.md).
const UNITS_PER_M: f32 = 256.0;

/// Errors of GDP: wrong buffer sizes, invalid parameters, or a pixel index outside the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GdpError {
    /// The configuration does not validate (`Config::validate`).
    BadConfig,
    /// `sigma_m` is not finite and positive, or so large the table exceeds `lut::MAX_LUT_LEN`.
    BadSigma,
    /// `no_prior_weight` is not in `0..=1`.
    BadNoPriorWeight,
    /// The lookup table has the wrong length.
    BadLut {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The lookup table is not a Q0.15 Gaussian (see [`check_lut`]).
    BadLutContent,
    /// A zero point outside `-128..=127`, a multiplier/shift outside their ranges, or a scale
    /// that is not finite and positive.
    BadQuant,
    /// A lateral map (`scale` 0..3) does not have `lat * lateral_dims(scale)` elements.
    BadLateral {
        /// Which lateral map.
        scale: usize,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The dense depth prior does not have one element per image pixel.
    BadDepth {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The voxel-pixel or voxel-depth table does not have one element per L1 voxel.
    BadTable {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The output does not have `lat * L1` elements.
    BadOutput {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// A voxel-pixel entry is neither `NO_PIXEL` nor inside the image.
    PixelOutOfRange {
        /// Flat L1 voxel index.
        voxel: usize,
    },
}

/// Integer parameters of the int8 GDP, as stored in the int8 model file.
///
/// The three laterals share one `(scale, zero point)` (docs/contracts.md). With `S_lat`,
/// `S_out` the real scales, the output is
/// `q_out = out_zp + round(sum_s (q_s - lat_zp) * w_q15 * M)`, `M = S_lat / (32767 * S_out)`,
/// `M = multiplier * 2^-31 * 2^-shift` (see [`multiplier_for`]), saturated to int8; the
/// rounding is gemmlowp's, as in every conv epilogue ([`crate::kernels::requant`]).
///
/// In the model file: `lut` is the tensor `gdp.lut`, `multiplier`/`shift` are
/// `GdpParams::{mult, shift}`, the zero points those of the `lat` and `gdp` activations. The
/// table is indexed with [`LUT_SHIFT`] (the file's `GdpParams::lut_shift` must equal it) and
/// its last entry is the no-prior weight (`GdpParams::no_prior_q15` holds the same value).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GdpQuant<'a> {
    /// `gdp.lut`: the Q0.15 weight table (format in [`lut`]).
    pub lut: &'a [u16],
    /// Zero point shared by `lat1`, `lat2`, `lat3`.
    pub lat_zp: i32,
    /// Zero point of the GDP output (the quantized value of 0, written outside the FoV).
    pub out_zp: i32,
    /// Q31 multiplier (`>= 0`).
    pub multiplier: i32,
    /// Right shift after the Q31 multiply, `-31..=31` (negative = left shift before it).
    pub shift: i32,
}

impl GdpQuant<'_> {
    /// Checks every field (run once when the model file is opened).
    pub fn validate(&self) -> Result<(), GdpError> {
        check_lut(self.lut)?;
        check_zero_point(self.lat_zp).map_err(|_| GdpError::BadQuant)?;
        check_zero_point(self.out_zp).map_err(|_| GdpError::BadQuant)?;
        check_multiplier(self.multiplier, self.shift).map_err(|_| GdpError::BadQuant)
    }
}

/// The `(multiplier, shift)` of [`GdpQuant`] for real lateral and output scales (host side,
/// at quantization time): `M = lat_scale / (32767 * out_scale)` as `multiplier * 2^-(31+shift)`
/// ([`crate::kernels::requant::quantize_multiplier`]).
pub fn multiplier_for(lat_scale: f32, out_scale: f32) -> Result<(i32, i32), GdpError> {
    let ok = |s: f32| s.is_finite() && s > 0.0;
    if !ok(lat_scale) || !ok(out_scale) {
        return Err(GdpError::BadQuant);
    }
    let m = f64::from(lat_scale) / (f64::from(Q15_ONE) * f64::from(out_scale));
    quantize_multiplier(m).map_err(|_| GdpError::BadQuant)
}

/// Sizes shared by both implementations, validated up front.
struct Shapes {
    c: usize,
    n_vox: usize,
    img_w: usize,
    img_len: usize,
    /// Per lateral map: height, width, log2 of its stride in image pixels.
    lat: [(usize, usize, u32); 3],
}

impl Shapes {
    fn check(
        cfg: &Config,
        lat_lens: [usize; 3],
        depth: usize,
        pix: usize,
        vd: usize,
        out: usize,
    ) -> Result<Shapes, GdpError> {
        cfg.validate().map_err(|_| GdpError::BadConfig)?;
        let c = usize::from(cfg.lat);
        let img = cfg.image();
        let n_vox = cfg.grid(0).len();
        let mut lat = [(0, 0, 0u32); 3];
        for (s, (l, &got)) in lat.iter_mut().zip(lat_lens.iter()).enumerate() {
            let d = cfg.lateral_dims(s);
            if got != c * d.len() {
                return Err(GdpError::BadLateral {
                    scale: s,
                    expected: c * d.len(),
                    got,
                });
            }
            // Strides are 4 << s: the pixel-to-lateral division is a shift.
            debug_assert!(Config::lateral_stride(s).is_power_of_two());
            *l = (d.h, d.w, Config::lateral_stride(s).trailing_zeros());
        }
        if depth != img.len() {
            return Err(GdpError::BadDepth {
                expected: img.len(),
                got: depth,
            });
        }
        for got in [pix, vd] {
            if got != n_vox {
                return Err(GdpError::BadTable {
                    expected: n_vox,
                    got,
                });
            }
        }
        if out != c * n_vox {
            return Err(GdpError::BadOutput {
                expected: c * n_vox,
                got: out,
            });
        }
        Ok(Shapes {
            c,
            n_vox,
            img_w: img.w,
            img_len: img.len(),
            lat,
        })
    }

    /// Offsets of pixel `p` inside one channel plane of each lateral map.
    #[inline]
    fn offsets(&self, p: usize) -> [usize; 3] {
        let (row, col) = (p / self.img_w, p % self.img_w);
        self.lat.map(|(h, w, sh)| {
            (row >> sh).min(h.saturating_sub(1)) * w + (col >> sh).min(w.saturating_sub(1))
        })
    }
}

/// Float weight of a voxel at depth `z_voxel` seen through a pixel with prior `d_prior` (both in
/// 1/256 m, `d_prior == 0` = no prior).
#[inline]
pub fn weight_f32(cfg: &Config, z_voxel: u16, d_prior: u16) -> f32 {
    if d_prior == 0 {
        return cfg.no_prior_weight;
    }
    let dz = (f32::from(z_voxel) - f32::from(d_prior)) / UNITS_PER_M;
    libm::expf(-(dz * dz) / (2.0 * cfg.sigma_m * cfg.sigma_m))
}

/// Shared voxel loop: for every in-FoV voxel, `inside(v, pixel)` (which computes the lateral
/// offsets with [`Shapes::offsets`] only when it needs them); `outside(v)` otherwise.
fn for_each_voxel(
    sh: &Shapes,
    vox_pix: &[u32],
    mut inside: impl FnMut(usize, usize),
    mut outside: impl FnMut(usize),
) -> Result<(), GdpError> {
    for (v, &p) in vox_pix.iter().enumerate() {
        if p == NO_PIXEL {
            outside(v);
            continue;
        }
        let p = p as usize;
        if p >= sh.img_len {
            return Err(GdpError::PixelOutOfRange { voxel: v });
        }
        inside(v, p);
    }
    Ok(())
}

/// The float GDP (reference): `lat` = the three lateral maps `[c][h_s][w_s]`, `depth` = the
/// dense prior (image space, 1/256 m), `vox_pix`/`vox_depth` = the L1 tables, `out` =
/// `[c][voxel]` (`lat * L1` values).
pub fn gdp_f32(
    cfg: &Config,
    lat: [&[f32]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [f32],
) -> Result<(), GdpError> {
    let sh = Shapes::check(
        cfg,
        lat.map(<[f32]>::len),
        depth.len(),
        vox_pix.len(),
        vox_depth.len(),
        out.len(),
    )?;
    let planes = [0, 1, 2].map(|s| lat[s].len() / sh.c);
    let (c, n) = (sh.c, sh.n_vox);
    // Only the rare bad pixel index can fail below; clear first so a failure leaves no stale data.
    out.fill(0.0);
    for_each_voxel(
        &sh,
        vox_pix,
        |v, p| {
            let off = sh.offsets(p);
            let w = weight_f32(
                cfg,
                vox_depth.get(v).copied().unwrap_or(0),
                depth.get(p).copied().unwrap_or(0),
            );
            for ch in 0..c {
                let mut sum = 0.0f32;
                for s in 0..3 {
                    sum += lat[s].get(ch * planes[s] + off[s]).copied().unwrap_or(0.0);
                }
                if let Some(o) = out.get_mut(ch * n + v) {
                    *o = w * sum;
                }
            }
        },
        |_| {},
    )
}

/// The int8 GDP: laterals int8 sharing `q.lat_zp`, output int8 with zero point `q.out_zp`
/// (written outside the FoV), integer only (see [`GdpQuant`]). Same layouts as [`gdp_f32`].
///
/// Runs on the best kernels of this target (`Kernels::gdp_int8` of [`crate::kernels::select`]):
/// the NEON kernels compute the 8-channel case (SLCF-S) with vectors (`gdp_int8_neon`, built for aarch64), every
/// other target and channel count [`gdp_int8_scalar`]'s loop. Both give the same bits.
pub fn gdp_int8(
    cfg: &Config,
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [i8],
) -> Result<(), GdpError> {
    crate::kernels::select().gdp_int8(cfg, q, lat, depth, vox_pix, vox_depth, out)
}

/// [`gdp_int8_scalar`] with each voxel's channels computed by the NEON lanes in the 8-channel
/// case (`kernels::neon`'s `Kernels::gdp_int8`; on the host the lane emulation, in tests).
#[cfg(any(target_arch = "aarch64", test))]
pub fn gdp_int8_neon(
    cfg: &Config,
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [i8],
) -> Result<(), GdpError> {
    gdp_int8_impl(cfg, q, (lat, depth, vox_pix, vox_depth), out, true)
}

/// The scalar twin of [`gdp_int8`] (the reference its vector path is tested against).
pub fn gdp_int8_scalar(
    cfg: &Config,
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [i8],
) -> Result<(), GdpError> {
    gdp_int8_impl(cfg, q, (lat, depth, vox_pix, vox_depth), out, false)
}

/// The inputs of the int8 GDP: laterals, dense prior, voxel-pixel and voxel-depth tables.
type GdpIn<'a> = ([&'a [i8]; 3], &'a [u16], &'a [u32], &'a [u16]);

/// [`gdp_int8`] with the vector body on (`vector`, only where the NEON code is compiled) or
/// off.
fn gdp_int8_impl(
    cfg: &Config,
    q: &GdpQuant<'_>,
    (lat, depth, vox_pix, vox_depth): GdpIn<'_>,
    out: &mut [i8],
    vector: bool,
) -> Result<(), GdpError> {
    q.validate()?;
    let sh = Shapes::check(
        cfg,
        lat.map(<[i8]>::len),
        depth.len(),
        vox_pix.len(),
        vox_depth.len(),
        out.len(),
    )?;
    let planes = [0, 1, 2].map(|s| lat[s].len() / sh.c);
    let n = sh.n_vox;
    let zp_out = q.out_zp as i8; // validated to -128..=127
    out.fill(zp_out);
    #[cfg(any(target_arch = "aarch64", test))]
    if vector && sh.c == neon::C {
        return neon::run8(&sh, q, lat, depth, vox_pix, vox_depth, out);
    }
    #[cfg(not(any(target_arch = "aarch64", test)))]
    let _ = vector;
    for_each_voxel(
        &sh,
        vox_pix,
        |v, p| {
            let wq = i32::from(weight_q15(
                q.lut,
                vox_depth.get(v).copied().unwrap_or(0),
                depth.get(p).copied().unwrap_or(0),
            ));
            // A zero weight (the voxel is beyond the LUT's range from the prior depth) gives
            // `acc * 0 = 0`, which requantizes to exactly `out_zp`, the value already there:
            // skipping it is exact, and it is most of the FoV voxels.
            if wq == 0 {
                return;
            }
            let off = sh.offsets(p);
            voxel_scalar(q, lat, planes, off, wq as u16, &mut out[..], n, v);
        },
        |_| {},
    )
}

/// The `out.len() / n` output channels of voxel `v` from the lateral cells at `off` and
/// weight `wq` (the scalar loop's body).
#[allow(clippy::too_many_arguments)]
#[inline]
fn voxel_scalar(
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    planes: [usize; 3],
    off: [usize; 3],
    wq: u16,
    out: &mut [i8],
    n: usize,
    v: usize,
) {
    let wq = i32::from(wq);
    for ch in 0..out.len() / n.max(1) {
        let mut acc = 0i32;
        for s in 0..3 {
            acc += i32::from(lat[s].get(ch * planes[s] + off[s]).copied().unwrap_or(0)) - q.lat_zp;
        }
        // |acc| <= 765, wq <= 32767: the product fits i32 (< 2^25).
        let y = multiply_by_quantized_multiplier(acc * wq, q.multiplier, q.shift)
            .saturating_add(q.out_zp);
        if let Some(o) = out.get_mut(ch * n + v) {
            *o = y.clamp(-128, 127) as i8;
        }
    }
}

#[cfg(test)]
mod tests;
