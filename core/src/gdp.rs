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
/// On aarch64 the 8-channel case (SLCF-S) computes each voxel's channels with NEON
/// (`kernels::neon::gdp`); elsewhere, and for other channel counts, [`gdp_int8_scalar`]'s
/// loop. Both give the same bits (tested through the lane emulation).
pub fn gdp_int8(
    cfg: &Config,
    q: &GdpQuant<'_>,
    lat: [&[i8]; 3],
    depth: &[u16],
    vox_pix: &[u32],
    vox_depth: &[u16],
    out: &mut [i8],
) -> Result<(), GdpError> {
    let io = (lat, depth, vox_pix, vox_depth);
    gdp_int8_impl(cfg, q, io, out, cfg!(target_arch = "aarch64"))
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
mod tests {
    use super::*;
    use crate::config::{MIRI_TINY, SLCF_S, SLCF_T};

    /// SLCF-T, or under Miri (minutes per SLCF-T world there) the tiny configuration.
    fn small() -> Config {
        if cfg!(miri) {
            MIRI_TINY
        } else {
            SLCF_T
        }
    }

    /// A small world: all voxels look at pixel `p_of(v)` or are outside.
    struct World {
        cfg: Config,
        lat: [Vec<f32>; 3],
        depth: Vec<u16>,
        pix: Vec<u32>,
        vd: Vec<u16>,
    }

    fn world(cfg: Config, lat_value: impl Fn(usize, usize, usize) -> f32) -> World {
        let img = cfg.image();
        let n = cfg.grid(0).len();
        let c = cfg.lat as usize;
        let lat = [0, 1, 2].map(|s| {
            let d = cfg.lateral_dims(s);
            (0..c * d.len())
                .map(|i| lat_value(s, i / d.len(), i % d.len()))
                .collect::<Vec<_>>()
        });
        let depth: Vec<u16> = (0..img.len())
            .map(|p| {
                if p % 11 == 0 {
                    0
                } else {
                    1000 + (p % 5000) as u16
                }
            })
            .collect();
        // Under Miri 1 voxel in 8 sees a pixel (natively 2 in 3): GDP's time goes to those.
        let outside = |v: usize| {
            if cfg!(miri) {
                v % 8 != 1
            } else {
                v.is_multiple_of(3)
            }
        };
        let pix: Vec<u32> = (0..n)
            .map(|v| {
                if outside(v) {
                    NO_PIXEL
                } else {
                    ((v * 7919) % img.len()) as u32
                }
            })
            .collect();
        let vd: Vec<u16> = (0..n)
            .map(|v| {
                if outside(v) {
                    0
                } else {
                    500 + (v % 6000) as u16
                }
            })
            .collect();
        World {
            cfg,
            lat,
            depth,
            pix,
            vd,
        }
    }

    fn run_f32(w: &World) -> Vec<f32> {
        let mut out = vec![f32::NAN; w.cfg.lat as usize * w.pix.len()];
        gdp_f32(
            &w.cfg,
            [&w.lat[0], &w.lat[1], &w.lat[2]],
            &w.depth,
            &w.pix,
            &w.vd,
            &mut out,
        )
        .unwrap();
        out
    }

    #[test]
    fn constant_lateral_maps_give_three_times_the_weighted_value() {
        let w = world(small(), |_, c, _| 0.5 + c as f32);
        let out = run_f32(&w);
        let n = w.pix.len();
        for v in 0..n {
            for c in 0..w.cfg.lat as usize {
                let got = out[c * n + v];
                if w.pix[v] == NO_PIXEL {
                    assert_eq!(got.to_bits(), 0, "outside FoV is exactly +0");
                } else {
                    let wt = weight_f32(&w.cfg, w.vd[v], w.depth[w.pix[v] as usize]);
                    assert_eq!(got, wt * (3.0 * (0.5 + c as f32)), "voxel {v} channel {c}");
                }
            }
        }
    }

    #[test]
    fn weight_is_one_at_the_prior_and_no_prior_weight_without() {
        let mut cfg = SLCF_T;
        assert_eq!(weight_f32(&cfg, 2560, 2560), 1.0);
        cfg.no_prior_weight = 0.25;
        assert_eq!(weight_f32(&cfg, 2560, 0), 0.25);
        // 819 units = 3.199 m, about one sigma.
        let one_sigma = weight_f32(&cfg, 2560 + 819, 2560) as f64;
        let want = (-(819.0f64 / 256.0).powi(2) / (2.0 * 3.2f64 * 3.2)).exp();
        assert!((one_sigma - want).abs() < 1e-6, "{one_sigma} vs {want}");
        assert_eq!(
            weight_f32(&cfg, 2560 - 819, 2560),
            weight_f32(&cfg, 2560 + 819, 2560)
        );
    }

    #[test]
    // Twelve GDP passes over SLCF-S's full image and 1:2 grid (hours interpreted); the same
    // gather code runs under Miri in the other tests of this module.
    #[cfg_attr(miri, ignore)]
    fn gather_uses_floor_of_the_pixel_over_the_stride() {
        // Lateral value encodes its own (row, col): check the gathered coordinates.
        let cfg = SLCF_S;
        let img = cfg.image();
        let dims = [0, 1, 2].map(|s| cfg.lateral_dims(s));
        let mut w = world(cfg, |_, _, _| 0.0);
        // Only one scale non-zero at a time, so the sum identifies the gathered cell.
        let n = w.pix.len();
        let v = 1usize;
        for (row, col) in [(0usize, 0usize), (5, 7), (369, 1219), (100, 613)] {
            w.pix[v] = (row * img.w + col) as u32;
            w.vd[v] = 1000;
            w.depth[row * img.w + col] = 1000;
            for s in 0..3 {
                for (t, l) in w.lat.iter_mut().enumerate() {
                    let d = dims[t];
                    for (i, x) in l.iter_mut().enumerate() {
                        let j = i % d.len();
                        *x = if t == s {
                            ((j / d.w) * 1000 + j % d.w) as f32
                        } else {
                            0.0
                        };
                    }
                }
                let out = run_f32(&w);
                let st = Config::lateral_stride(s);
                let (r, c) = ((row / st).min(dims[s].h - 1), (col / st).min(dims[s].w - 1));
                assert_eq!(
                    out[v],
                    (r * 1000 + c) as f32,
                    "pixel ({row},{col}) scale {s}"
                );
                assert_eq!(out[n + v], (r * 1000 + c) as f32, "channel 1");
            }
        }
    }

    fn quantized(
        w: &World,
        lat_scale: f32,
        lat_zp: i32,
        out_scale: f32,
        out_zp: i32,
    ) -> (Vec<i8>, Vec<f32>) {
        let lut_v = {
            let mut t = vec![0; lut_len(w.cfg.sigma_m).unwrap()];
            build_lut(w.cfg.sigma_m, w.cfg.no_prior_weight, &mut t).unwrap();
            t
        };
        let (multiplier, shift) = multiplier_for(lat_scale, out_scale).unwrap();
        let q = GdpQuant {
            lut: &lut_v,
            lat_zp,
            out_zp,
            multiplier,
            shift,
        };
        let lq = [0, 1, 2].map(|s| {
            w.lat[s]
                .iter()
                .map(|&x| ((x / lat_scale).round() as i32 + lat_zp).clamp(-128, 127) as i8)
                .collect::<Vec<_>>()
        });
        let mut out = vec![0i8; w.cfg.lat as usize * w.pix.len()];
        gdp_int8(
            &w.cfg,
            &q,
            [&lq[0], &lq[1], &lq[2]],
            &w.depth,
            &w.pix,
            &w.vd,
            &mut out,
        )
        .unwrap();
        let deq = out
            .iter()
            .map(|&v| (v as i32 - out_zp) as f32 * out_scale)
            .collect();
        (out, deq)
    }

    #[test]
    fn int8_matches_f32_on_a_synthetic_world() {
        // Laterals on the int8 grid exactly, so only the LUT and output rounding differ.
        let (ls, zp) = (0.05f32, 3);
        let mut w = world(small(), |s, c, i| {
            ((((i * 31 + c * 7 + s * 13) % 255) as i32 - 127 - zp) as f32) * ls
        });
        for l in w.lat.iter_mut() {
            for x in l.iter_mut() {
                *x = ((*x / ls)
                    .round()
                    .clamp(-128.0 - zp as f32, 127.0 - zp as f32))
                    * ls;
            }
        }
        let f = run_f32(&w);
        let max = f.iter().fold(0f32, |m, &x| m.max(x.abs()));
        let (os, ozp) = (max / 127.0, -2);
        let (q, deq) = quantized(&w, ls, zp, os, ozp);
        let n = w.pix.len();
        let (mut sig, mut err) = (0f64, 0f64);
        for i in 0..f.len() {
            if w.pix[i % n] == NO_PIXEL {
                assert_eq!(q[i] as i32, ozp);
            }
            sig += (f[i] as f64).powi(2);
            err += ((f[i] - deq[i]) as f64).powi(2);
            // Output rounding (half a step) plus the LUT's weight error (< 0.4 % of 3 * 128 steps).
            assert!(
                (f[i] - deq[i]).abs() <= 0.5 * os + 0.004 * 3.0 * 128.0 * ls + 1e-4,
                "{i}: {} vs {}",
                f[i],
                deq[i]
            );
        }
        let sqnr = 10.0 * (sig / err).log10();
        assert!(sqnr > 35.0, "{sqnr}");
    }

    #[test]
    fn bad_sizes_and_parameters_are_errors() {
        let w = world(small(), |_, _, _| 1.0);
        let lat = [&w.lat[0][..], &w.lat[1][..], &w.lat[2][..]];
        let n = w.pix.len();
        let c = w.cfg.lat as usize;
        let mut out = vec![0f32; c * n];
        let short = &w.lat[1][1..];
        assert!(matches!(
            gdp_f32(
                &w.cfg,
                [lat[0], short, lat[2]],
                &w.depth,
                &w.pix,
                &w.vd,
                &mut out
            ),
            Err(GdpError::BadLateral { scale: 1, .. })
        ));
        assert!(matches!(
            gdp_f32(&w.cfg, lat, &w.depth[1..], &w.pix, &w.vd, &mut out),
            Err(GdpError::BadDepth { .. })
        ));
        assert!(matches!(
            gdp_f32(&w.cfg, lat, &w.depth, &w.pix[1..], &w.vd, &mut out),
            Err(GdpError::BadTable { .. })
        ));
        assert!(matches!(
            gdp_f32(&w.cfg, lat, &w.depth, &w.pix, &w.vd[1..], &mut out),
            Err(GdpError::BadTable { .. })
        ));
        assert!(matches!(
            gdp_f32(&w.cfg, lat, &w.depth, &w.pix, &w.vd, &mut out[1..]),
            Err(GdpError::BadOutput { .. })
        ));
        let mut pix = w.pix.clone();
        pix[5] = w.depth.len() as u32;
        assert_eq!(
            gdp_f32(&w.cfg, lat, &w.depth, &pix, &w.vd, &mut out),
            Err(GdpError::PixelOutOfRange { voxel: 5 })
        );
        let mut bad = w.cfg;
        bad.sigma_m = -1.0;
        assert_eq!(
            gdp_f32(&bad, lat, &w.depth, &w.pix, &w.vd, &mut out),
            Err(GdpError::BadConfig)
        );
        let mut t = vec![0; lut_len(3.2).unwrap()];
        build_lut(3.2, 1.0, &mut t).unwrap();
        let ok = GdpQuant {
            lut: &t,
            lat_zp: 0,
            out_zp: 0,
            multiplier: 1 << 30,
            shift: 10,
        };
        ok.validate().unwrap();
        for q in [
            GdpQuant { lat_zp: 128, ..ok },
            GdpQuant { out_zp: -129, ..ok },
            GdpQuant {
                multiplier: -5,
                ..ok
            },
            GdpQuant { shift: 32, ..ok },
            GdpQuant { lut: &t[..1], ..ok },
        ] {
            assert!(q.validate().is_err(), "{q:?}");
        }
        assert_eq!(multiplier_for(0.0, 1.0), Err(GdpError::BadQuant));
        assert_eq!(multiplier_for(1.0, f32::INFINITY), Err(GdpError::BadQuant));
        let (m, sh) = multiplier_for(0.05, 0.1).unwrap();
        let back = m as f64 * 2f64.powi(-31 - sh);
        assert!((back / (0.5 / 32767.0) - 1.0).abs() < 1e-9, "{back}");
    }
    #[test]
    // One SLCF-S world (262,144 voxels) per case: minutes interpreted.
    #[cfg_attr(miri, ignore)]
    fn vector_body_matches_the_scalar_loop() {
        use crate::kernels::testutil::Rng;
        let mut r = Rng::new(0x6d9);
        let mut w = world(SLCF_S, |_, _, _| 0.0);
        // Some voxels right at their pixel's prior (large weights), some without a prior.
        for v in (0..w.pix.len()).step_by(5) {
            if let Some(&p) = w.pix.get(v) {
                if p != NO_PIXEL {
                    w.vd[v] = w.depth[p as usize];
                }
            }
        }
        let mut lut_v = vec![0; lut_len(w.cfg.sigma_m).unwrap()];
        build_lut(w.cfg.sigma_m, 0.75, &mut lut_v).unwrap();
        let n = w.pix.len();
        for case in 0..4 {
            let lq: Vec<Vec<i8>> = w
                .lat
                .iter()
                .map(|l| l.iter().map(|_| r.next_u64() as i8).collect())
                .collect();
            let lat = [&lq[0][..], &lq[1][..], &lq[2][..]];
            // Right shifts, and (case 3) a left shift that saturates large sums.
            let (multiplier, shift) = match case {
                0 => multiplier_for(0.05, 0.1).unwrap(),
                1 => multiplier_for(0.3, 0.02).unwrap(),
                2 => (r.i32_in(1 << 30, i32::MAX), r.i32_in(4, 12)),
                _ => (r.i32_in(1 << 30, i32::MAX), -3),
            };
            let q = GdpQuant {
                lut: &lut_v,
                lat_zp: r.i32_in(-128, 127),
                out_zp: r.i32_in(-128, 127),
                multiplier,
                shift,
            };
            let mut want = vec![0i8; 8 * n];
            gdp_int8_scalar(&w.cfg, &q, lat, &w.depth, &w.pix, &w.vd, &mut want).unwrap();
            let mut got = vec![0x55i8; 8 * n];
            let io = (lat, &w.depth[..], &w.pix[..], &w.vd[..]);
            gdp_int8_impl(&w.cfg, &q, io, &mut got, true).unwrap();
            assert!(got == want, "case {case}");
            // A bad pixel index: the same error, after the same writes.
            let mut pix = w.pix.clone();
            let bad = n / 2 + case;
            pix[bad] = w.depth.len() as u32;
            let mut want_bad = vec![1i8; 8 * n];
            let e1 = gdp_int8_scalar(&w.cfg, &q, lat, &w.depth, &pix, &w.vd, &mut want_bad);
            let mut got_bad = vec![2i8; 8 * n];
            let io = (lat, &w.depth[..], &pix[..], &w.vd[..]);
            let e2 = gdp_int8_impl(&w.cfg, &q, io, &mut got_bad, true);
            assert_eq!(e1, Err(GdpError::PixelOutOfRange { voxel: bad }));
            assert_eq!(e2, e1);
            assert!(got_bad == want_bad, "case {case} (bad pixel)");
            let moved = want.iter().filter(|&&x| x as i32 != q.out_zp).count();
            assert!(
                moved > n / 10,
                "case {case}: only {moved} values differ from the zp"
            );
        }
    }
}
