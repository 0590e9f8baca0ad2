//! The GDP weight curve in fixed point: the Gaussian `exp(-dz^2 / (2 sigma^2))` as a `u16`
//! lookup table in Q0.15, built on the host at quantization time (it needs `exp`), stored in the
//! int8 model file as `gdp.lut`, and read on the target with integer indexing only.
//!
//! # Format
//!
//! - Value scale: Q0.15 with **32767 = 1.0** (so the peak is exactly representable; the engine
//!   divides by 32767 when it folds the weight into the requantization multiplier, see
//!   [`super::multiplier_for`]).
//! - Index: `i = (|dz| + 2^(LUT_SHIFT - 1)) >> LUT_SHIFT` with `dz = z_voxel - d_prior` in depth
//!   units (1/256 m); with [`LUT_SHIFT`] = 3 an entry covers 1/32 m and entry `i` holds
//!   `round(32767 * exp(-(i / 32 m)^2 / (2 sigma^2)))`. Rounding the index (rather than
//!   truncating) keeps the weight error below half a step's slope, at most
//!   `(1/64 m) / (sigma sqrt(e))` (0.3 % of full scale for sigma = 3.2 m).
//! - Length: the Gaussian part has `n` entries, `n` = the first index whose rounded value is 0,
//!   so every index `>= n` has weight exactly 0 (the tail is below half an LSB; the table is
//!   truncated there, not approximated). For sigma = 3.2 m, `n` = 483 (about 15.1 m).
//! - One extra entry at the end, `lut[n]`, holds the weight of pixels **without** a depth prior
//!   (`no_prior_weight` in Q0.15).
//!
//! Total length [`lut_len`]`(sigma) = n + 1`.

use super::GdpError;

/// Right shift from |dz| in depth units (1/256 m) to the table index: steps of 1/32 m.
pub const LUT_SHIFT: u32 = 3;

/// The Q0.15 value of weight 1.0.
pub const Q15_ONE: u16 = 32767;

/// Longest table accepted (Gaussian part + 1); covers sigma up to about 300 m.
pub const MAX_LUT_LEN: usize = 1 << 16;

/// Depth units (1/256 m) per table step.
const STEP_UNITS: f64 = (1u32 << LUT_SHIFT) as f64;

/// Q0.15 value of a weight in `0..=1`, rounded to nearest.
fn q15(w: f64) -> u16 {
    let v = libm::round(w * f64::from(Q15_ONE));
    if v >= f64::from(Q15_ONE) {
        Q15_ONE
    } else if v > 0.0 {
        v as u16
    } else {
        0
    }
}

/// Gaussian entry `i` for width `sigma_m`.
fn entry(i: usize, sigma_m: f64) -> u16 {
    let dz_m = i as f64 * STEP_UNITS / 256.0;
    q15(libm::exp(-(dz_m * dz_m) / (2.0 * sigma_m * sigma_m)))
}

fn check_sigma(sigma_m: f32) -> Result<f64, GdpError> {
    if sigma_m.is_finite() && sigma_m > 0.0 {
        Ok(f64::from(sigma_m))
    } else {
        Err(GdpError::BadSigma)
    }
}

/// Length of the table for `sigma_m` (Gaussian entries up to the first zero, plus the
/// no-prior entry).
pub fn lut_len(sigma_m: f32) -> Result<usize, GdpError> {
    let s = check_sigma(sigma_m)?;
    // The rounded Gaussian is non-increasing in i: the first 0 ends the table.
    (1..MAX_LUT_LEN)
        .find(|&i| entry(i, s) == 0)
        .map(|n| n + 1)
        .ok_or(GdpError::BadSigma)
}

/// Writes the table for `sigma_m` (metres) and `no_prior_weight` (0..=1) into `out`, which must
/// have exactly [`lut_len`]`(sigma_m)` entries. Host-side (uses `exp`).
pub fn build_lut(sigma_m: f32, no_prior_weight: f32, out: &mut [u16]) -> Result<(), GdpError> {
    let n = lut_len(sigma_m)?;
    if !(no_prior_weight.is_finite() && (0.0..=1.0).contains(&no_prior_weight)) {
        return Err(GdpError::BadNoPriorWeight);
    }
    if out.len() != n {
        return Err(GdpError::BadLut {
            expected: n,
            got: out.len(),
        });
    }
    let s = check_sigma(sigma_m)?;
    let (gauss, last) = out.split_at_mut(n - 1);
    for (i, v) in gauss.iter_mut().enumerate() {
        *v = entry(i, s);
    }
    for v in last {
        *v = q15(f64::from(no_prior_weight));
    }
    Ok(())
}

/// Checks the structure of a stored table: at least one Gaussian entry, starting at
/// [`Q15_ONE`], non-increasing, every value in `0..=32767`. Run once when a model file is opened.
pub fn check_lut(lut: &[u16]) -> Result<(), GdpError> {
    let bad = GdpError::BadLut {
        expected: 2,
        got: lut.len(),
    };
    if lut.len() < 2 || lut.len() > MAX_LUT_LEN {
        return Err(bad);
    }
    let gauss = lut.get(..lut.len() - 1).ok_or(bad)?;
    let ok = gauss.first() == Some(&Q15_ONE)
        && gauss.windows(2).all(|p| p.first() >= p.get(1))
        && lut.iter().all(|&v| v <= Q15_ONE);
    if ok {
        Ok(())
    } else {
        Err(GdpError::BadLutContent)
    }
}

/// Q0.15 weight of a voxel at depth `z_voxel` seen through a pixel with prior `d_prior` (both in
/// 1/256 m; `d_prior == 0` = no prior): integer-only, for the target.
#[inline]
pub fn weight_q15(lut: &[u16], z_voxel: u16, d_prior: u16) -> u16 {
    let n = lut.len().saturating_sub(1);
    if d_prior == 0 {
        return lut.get(n).copied().unwrap_or(0);
    }
    let dz = u32::from(z_voxel.abs_diff(d_prior));
    let i = ((dz + (1 << (LUT_SHIFT - 1))) >> LUT_SHIFT) as usize;
    if i < n {
        lut.get(i).copied().unwrap_or(0)
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lut(sigma: f32, np: f32) -> Vec<u16> {
        let mut t = vec![0; lut_len(sigma).unwrap()];
        build_lut(sigma, np, &mut t).unwrap();
        t
    }

    #[test]
    fn lut_is_monotonic_starts_at_one_and_ends_in_the_no_prior_weight() {
        let t = lut(3.2, 1.0);
        assert_eq!(t.len(), 484);
        assert_eq!(t[0], 32767);
        assert_eq!(*t.last().unwrap(), 32767);
        let g = &t[..t.len() - 1];
        assert!(g.windows(2).all(|p| p[0] >= p[1]));
        assert!(*g.last().unwrap() > 0, "the table stops at the first zero");
        check_lut(&t).unwrap();
        assert_eq!(lut(3.2, 0.25).last(), Some(&8192));
    }

    #[test]
    fn tail_beyond_the_table_is_below_half_an_lsb() {
        for sigma in [0.2f32, 1.0, 3.2, 10.0] {
            let t = lut(sigma, 1.0);
            let n = t.len() - 1;
            let dz_m = n as f64 / 32.0;
            let g = (-(dz_m * dz_m) / (2.0 * (sigma as f64).powi(2))).exp();
            assert!(g * 32767.0 < 0.5, "sigma {sigma}: {g}");
        }
    }

    #[test]
    fn weight_lookup_rounds_the_index_and_handles_no_prior() {
        let t = lut(3.2, 0.5);
        assert_eq!(weight_q15(&t, 2560, 2560), 32767);
        assert_eq!(weight_q15(&t, 2560 + 3, 2560), t[0]);
        assert_eq!(weight_q15(&t, 2560 + 4, 2560), t[1]);
        assert_eq!(weight_q15(&t, 2560, 2560 + 12), t[2]);
        assert_eq!(weight_q15(&t, 2560, 0), 16384);
        assert_eq!(weight_q15(&t, 60000, 100), 0);
        // 3.2 m (one sigma) -> exp(-1/2).
        let w = weight_q15(&t, 2560 + 819, 2560) as f64 / 32767.0;
        assert!((w - (-0.5f64).exp()).abs() < 3e-3, "{w}");
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert_eq!(lut_len(0.0), Err(GdpError::BadSigma));
        assert_eq!(lut_len(f32::NAN), Err(GdpError::BadSigma));
        // 65535 evaluations of exp before the table is found too long: minutes under Miri.
        if !cfg!(miri) {
            assert_eq!(lut_len(1e6), Err(GdpError::BadSigma));
        }
        let mut t = vec![0; 10];
        assert_eq!(
            build_lut(3.2, 1.0, &mut t),
            Err(GdpError::BadLut {
                expected: 484,
                got: 10
            })
        );
        let mut t = vec![0; 484];
        assert_eq!(build_lut(3.2, 1.5, &mut t), Err(GdpError::BadNoPriorWeight));
        assert_eq!(
            check_lut(&[32767]),
            Err(GdpError::BadLut {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(check_lut(&[32767, 5, 6, 0]), Err(GdpError::BadLutContent));
        assert_eq!(check_lut(&[30000, 5, 0]), Err(GdpError::BadLutContent));
        assert_eq!(check_lut(&[32767, 40000]), Err(GdpError::BadLutContent));
    }
}
