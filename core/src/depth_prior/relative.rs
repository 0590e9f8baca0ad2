//! Robust scale-and-shift fit of a relative inverse-depth map (e.g. a monocular network's
//! disparity-like output) to the sparse LiDAR depth, in inverse-depth space, all in fixed point.
//!
//! Fixed-point formats:
//! - relative map `rel`: `u16` per pixel, arbitrary affine units, larger = nearer (the usual
//!   output of relative-depth networks, normalised to 0..=65535 by the caller); every value is
//!   valid.
//! - metric inverse depth `y`: `i64` in **Q16 per metre** (`y = 2^16 / depth_m`); from a depth in
//!   units of 1/256 m, `y = round(2^24 / d)` (so `d = 1` gives `2^24`, 1 m gives 65536).
//! - fit `y = scale * rel + shift`: [`ScaleShift::scale_q32`] is `scale` in Q32 (`y` Q16 units
//!   per `rel` unit, times `2^32`), [`ScaleShift::shift_q16`] is `shift` in Q16 per metre.
//!
//! The least-squares sums are exact `i64` (the pixel count is bounded by [`MAX_PIXELS`], so
//! `sum(rel * y) < 2^23 * 2^16 * 2^24 = 2^63`), the normal equations are solved in `i128` with
//! round-half-away-from-zero divisions, and medians are exact radix selections (four passes of
//! a 256-bin histogram on the stack, no buffer). The whole fit is integer-only and bit-exact.

use super::{check_len, DepthError, MAX_PIXELS};

/// Parameters of the robust fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FitParams {
    /// Reject-and-refit rounds after the first least-squares fit.
    pub iterations: u8,
    /// Inlier threshold in MADs, Q8: a LiDAR pixel is kept when
    /// `|r - median(r)| <= k_mad_q8 * MAD / 256` (residuals `r` in Q16 per metre).
    pub k_mad_q8: u32,
    /// Fewest LiDAR pixels (and inliers) a fit may use.
    pub min_points: u32,
}

impl Default for FitParams {
    /// Three rounds, threshold 3 robust sigmas (`3 * 1.4826 * MAD`), at least 16 points.
    fn default() -> Self {
        FitParams {
            iterations: 3,
            k_mad_q8: 1139,
            min_points: 16,
        }
    }
}

/// A fitted affine map from relative to metric inverse depth (see the module formats).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScaleShift {
    /// Scale, Q32: `y_q16 = (scale_q32 * rel) / 2^32 + shift_q16`.
    pub scale_q32: i64,
    /// Shift in Q16 per metre.
    pub shift_q16: i64,
    /// LiDAR pixels the final fit used (the inliers).
    pub inliers: u32,
    /// LiDAR pixels available (non-zero sparse depth).
    pub points: u32,
}

/// `round(a / b)` with halves away from zero; `None` when `b == 0`.
fn div_round(a: i128, b: i128) -> Option<i128> {
    if b == 0 {
        return None;
    }
    let (a, b) = if b < 0 {
        (a.checked_neg()?, b.checked_neg()?)
    } else {
        (a, b)
    };
    let half = b / 2;
    Some(if a >= 0 {
        (a + half) / b
    } else {
        -((half - a) / b)
    })
}

/// Metric inverse depth in Q16 per metre of a depth `d` in 1/256 m (`d > 0`).
fn inv_q16(d: u16) -> i64 {
    let d = i64::from(d.max(1));
    ((1i64 << 24) + d / 2) / d
}

impl ScaleShift {
    /// The fitted inverse depth (Q16 per metre) of a relative value, rounded to nearest.
    pub fn predict_q16(&self, rel: u16) -> i64 {
        let p = i128::from(self.scale_q32) * i128::from(rel) + (i128::from(self.shift_q16) << 32);
        let y = (p + (1i128 << 31)) >> 32;
        i64::try_from(y).unwrap_or(if y < 0 { i64::MIN } else { i64::MAX })
    }

    /// The fitted metric depth of a relative value in 1/256 m: `round(2^24 / y)` clamped to
    /// `1..=65535`, or 0 ("no depth") where the fitted inverse depth is not positive.
    pub fn depth(&self, rel: u16) -> u16 {
        let y = self.predict_q16(rel);
        if y <= 0 {
            return 0;
        }
        let d = ((1i64 << 24) + y / 2) / y;
        u16::try_from(d.clamp(1, i64::from(u16::MAX))).unwrap_or(u16::MAX)
    }
}

/// Least-squares sums of the selected points.
#[derive(Default)]
struct Sums {
    n: i64,
    sx: i64,
    sy: i64,
    sxx: i64,
    sxy: i64,
}

impl Sums {
    fn add(&mut self, x: u16, y: i64) {
        let x = i64::from(x);
        self.n += 1;
        self.sx += x;
        self.sy += y;
        self.sxx += x * x;
        self.sxy += x * y;
    }

    /// Solves the normal equations; `None` when degenerate (all `rel` equal, or a scale that does
    /// not fit the format).
    fn solve(&self, inliers: u32, points: u32) -> Option<ScaleShift> {
        let (n, sx, sy) = (i128::from(self.n), i128::from(self.sx), i128::from(self.sy));
        let den = n * i128::from(self.sxx) - sx * sx;
        let num = n * i128::from(self.sxy) - sx * sy;
        if den <= 0 {
            return None;
        }
        let scale = i64::try_from(div_round(num.checked_shl(32)?, den)?).ok()?;
        // shift = (sy - scale * sx) / n, computed in Q32 then rounded to Q16-per-metre units.
        let t = (sy << 32).checked_sub(i128::from(scale).checked_mul(sx)?)?;
        let shift = i64::try_from(div_round(t, n << 32)?).ok()?;
        Some(ScaleShift {
            scale_q32: scale,
            shift_q16: shift,
            inliers,
            points,
        })
    }
}

/// Exact `k`-th smallest (0-based) of the values `value(i)` over `i in 0..len` that are `Some`,
/// by a four-pass radix selection (8 bits per pass); `None` when fewer than `k + 1` values.
fn select_kth(len: usize, k: u32, value: impl Fn(usize) -> Option<u32>) -> Option<u32> {
    let mut prefix = 0u32;
    let mut k = k;
    for pass in 0..4u32 {
        let shift = 24 - 8 * pass;
        let hi_mask = if pass == 0 {
            0
        } else {
            u32::MAX << (shift + 8)
        };
        let mut hist = [0u32; 256];
        for v in (0..len).filter_map(&value) {
            if v & hi_mask == prefix {
                if let Some(c) = hist.get_mut(((v >> shift) & 0xff) as usize) {
                    *c += 1;
                }
            }
        }
        let mut below = 0u32;
        let mut bin = None;
        for (b, &c) in hist.iter().enumerate() {
            if k < below + c {
                bin = Some(b as u32);
                break;
            }
            below += c;
        }
        prefix |= bin? << shift;
        k -= below;
    }
    Some(prefix)
}

/// Residual `y - fit(rel)` in Q16 per metre, saturated to `i32` (monotone, so medians commute).
fn residual(fit: &ScaleShift, rel: u16, d: u16) -> i32 {
    let r = inv_q16(d).saturating_sub(fit.predict_q16(rel));
    i32::try_from(r).unwrap_or(if r < 0 { i32::MIN } else { i32::MAX })
}

/// Fits `rel` (relative inverse depth) to the LiDAR depth `sparse` (1/256 m, 0 = none) in
/// inverse-depth space: least squares on every LiDAR pixel, then `params.iterations` rounds of
/// "reject residuals beyond `k` MADs of the median, refit on the rest" (each round judges every
/// LiDAR pixel against the previous fit, so a wrongly rejected pixel can come back).
pub fn fit_relative(
    rel: &[u16],
    sparse: &[u16],
    w: usize,
    h: usize,
    params: &FitParams,
) -> Result<ScaleShift, DepthError> {
    let len = check_len(w, h)?;
    if len > MAX_PIXELS {
        return Err(DepthError::TooLarge { pixels: len });
    }
    if rel.len() != len {
        return Err(DepthError::BadInput {
            expected: len,
            got: rel.len(),
        });
    }
    if sparse.len() != len {
        return Err(DepthError::BadInput {
            expected: len,
            got: sparse.len(),
        });
    }
    let min = params.min_points.max(2);
    let pairs = || rel.iter().zip(sparse.iter()).filter(|(_, &d)| d != 0);
    let mut sums = Sums::default();
    for (&x, &d) in pairs() {
        sums.add(x, inv_q16(d));
    }
    let points = u32::try_from(sums.n).unwrap_or(u32::MAX);
    if points < min {
        return Err(DepthError::TooFewPoints {
            got: points,
            need: min,
        });
    }
    let mut fit = sums.solve(points, points).ok_or(DepthError::Degenerate)?;
    for _ in 0..params.iterations {
        let res = |i: usize| -> Option<i32> {
            let d = *sparse.get(i)?;
            (d != 0).then(|| residual(&fit, *rel.get(i).unwrap_or(&0), d))
        };
        // Median of the signed residuals via the order-preserving offset-binary map.
        let med_u = select_kth(len, (points - 1) / 2, |i| {
            res(i).map(|r| (r as u32) ^ 0x8000_0000)
        })
        .ok_or(DepthError::Degenerate)?;
        let med = (med_u ^ 0x8000_0000) as i32;
        let dev = |i: usize| {
            res(i).map(|r| {
                (i64::from(r) - i64::from(med))
                    .unsigned_abs()
                    .min(u64::from(u32::MAX)) as u32
            })
        };
        let mad = select_kth(len, (points - 1) / 2, dev).ok_or(DepthError::Degenerate)?;
        let thr = ((u64::from(params.k_mad_q8) * u64::from(mad) + 128) >> 8).max(1);
        let mut s = Sums::default();
        for (i, (&x, &d)) in rel.iter().zip(sparse.iter()).enumerate() {
            if d != 0 && dev(i).is_some_and(|e| u64::from(e) <= thr) {
                s.add(x, inv_q16(d));
            }
        }
        let inliers = u32::try_from(s.n).unwrap_or(u32::MAX);
        if inliers < min {
            break;
        }
        let Some(next) = s.solve(inliers, points) else {
            break;
        };
        let done = next == fit;
        fit = next;
        if done {
            break;
        }
    }
    Ok(fit)
}

/// Metric depth (1/256 m) of every pixel of `rel` under `fit` (see [`ScaleShift::depth`]).
pub fn apply_relative(fit: &ScaleShift, rel: &[u16], out: &mut [u16]) -> Result<(), DepthError> {
    if out.len() != rel.len() {
        return Err(DepthError::BadOutput {
            expected: rel.len(),
            got: out.len(),
        });
    }
    for (o, &x) in out.iter_mut().zip(rel.iter()) {
        *o = fit.depth(x);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn select_kth_matches_sorting() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        // Under Miri 97 values (997 take more than a minute there).
        let vals: Vec<Option<u32>> = (0..if cfg!(miri) { 97 } else { 997 })
            .map(|_| {
                if rng.gen_bool(0.7) {
                    Some(rng.gen::<u32>() >> rng.gen_range(0..32))
                } else {
                    None
                }
            })
            .collect();
        let mut sorted: Vec<u32> = vals.iter().flatten().copied().collect();
        sorted.sort_unstable();
        for k in [0, 1, sorted.len() / 2, sorted.len() - 1] {
            assert_eq!(
                select_kth(vals.len(), k as u32, |i| vals[i]),
                Some(sorted[k])
            );
        }
        assert_eq!(
            select_kth(vals.len(), sorted.len() as u32, |i| vals[i]),
            None
        );
    }

    #[test]
    fn div_round_is_half_away_from_zero() {
        assert_eq!(div_round(5, 2), Some(3));
        assert_eq!(div_round(-5, 2), Some(-3));
        assert_eq!(div_round(4, -3), Some(-1));
        assert_eq!(div_round(7, 0), None);
    }

    /// A synthetic scene: depth `d(px)`, relative = `a / d + b` (exact affine inverse depth),
    /// 20% of the LiDAR pixels replaced by gross outliers.
    #[test]
    fn recovers_scale_and_shift_despite_outliers() {
        // Under Miri a quarter of the pixels (the robust fit takes minutes on 64x40 there).
        let (w, h) = if cfg!(miri) { (32, 20) } else { (64, 40) };
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (a, b) = (150_000.0f64, 300.0f64); // rel = a * (1/m) + b
        let mut rel = vec![0u16; w * h];
        let mut sparse = vec![0u16; w * h];
        for i in 0..w * h {
            let dm = 3.0 + 60.0 * (i % w) as f64 / w as f64 + 5.0 * (i / w) as f64 / h as f64;
            rel[i] = (a / dm + b).round() as u16;
            if rng.gen_bool(0.3) {
                sparse[i] = if rng.gen_bool(0.2) {
                    rng.gen_range(200..20000)
                } else {
                    (dm * 256.0).round() as u16
                };
            }
        }
        let fit = fit_relative(&rel, &sparse, w, h, &FitParams::default()).unwrap();
        // y = (rel - b) / a in 1/m, Q16: scale = 2^16 / a, shift = -b * 2^16 / a.
        let scale = fit.scale_q32 as f64 / 2f64.powi(32);
        let shift = fit.shift_q16 as f64;
        assert!(
            (scale - 65536.0 / a).abs() < 0.01 * 65536.0 / a,
            "scale {scale}"
        );
        assert!(
            (shift + b * 65536.0 / a).abs() < 0.01 * b * 65536.0 / a,
            "shift {shift}"
        );
        assert!(
            fit.inliers < fit.points && fit.inliers as f64 > 0.7 * fit.points as f64,
            "{fit:?}"
        );
        let mut out = vec![0u16; w * h];
        apply_relative(&fit, &rel, &mut out).unwrap();
        for (i, &o) in out.iter().enumerate() {
            let dm = 3.0 + 60.0 * (i % w) as f64 / w as f64 + 5.0 * (i / w) as f64 / h as f64;
            let got = o as f64 / 256.0;
            // Rounding of rel (0.5 / a per metre) and of the Q16 inverse depth, plus the fit.
            let tol = 0.002 * dm + dm * dm * (0.5 / a + 1.0 / 65536.0) + 0.01;
            assert!((got - dm).abs() < tol, "pixel {i}: {got} vs {dm}");
        }
    }

    #[test]
    fn degenerate_and_bad_sizes_are_errors() {
        let rel = vec![100u16; 30];
        let sparse = vec![1000u16; 30];
        assert_eq!(
            fit_relative(&rel, &sparse, 6, 5, &FitParams::default()),
            Err(DepthError::Degenerate)
        );
        assert_eq!(
            fit_relative(&rel, &sparse[..29], 6, 5, &FitParams::default()),
            Err(DepthError::BadInput {
                expected: 30,
                got: 29
            })
        );
        let few = vec![0u16; 30];
        assert_eq!(
            fit_relative(&rel, &few, 6, 5, &FitParams::default()),
            Err(DepthError::TooFewPoints { got: 0, need: 16 })
        );
        let fit = ScaleShift {
            scale_q32: 1 << 32,
            shift_q16: 0,
            inliers: 0,
            points: 0,
        };
        assert_eq!(
            apply_relative(&fit, &rel, &mut [0; 3]),
            Err(DepthError::BadOutput {
                expected: 30,
                got: 3
            })
        );
    }

    #[test]
    fn non_positive_inverse_depth_gives_no_depth() {
        let fit = ScaleShift {
            scale_q32: 1 << 32,
            shift_q16: -1000,
            inliers: 0,
            points: 0,
        };
        assert_eq!(fit.depth(1000), 0);
        assert_eq!(fit.depth(999), 0);
        // y = 65535 - 1000 = 64535 (Q16 per metre) -> 2^24 / 64535 = 259.97 -> 260 units.
        assert_eq!(fit.depth(65535), 260);
        let near = ScaleShift {
            scale_q32: 0,
            shift_q16: 1 << 30,
            inliers: 0,
            points: 0,
        };
        assert_eq!(near.depth(0), 1);
    }
}
